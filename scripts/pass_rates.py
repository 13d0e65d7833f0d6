"""Training pass rates per window of steps, from a run's ``train_log.jsonl`` (session 42).

With ``climb_mix`` set, each train_log row carries the batched env's passed and failed stones per
pitch bin (-40 .. +40 deg), *cumulative since that env was made* (ppo.py ``_on_rollout_end``).
A window's pass rate is therefore a sum of row-to-row differences, not of the rows: summing the
rows would weight each update by everything the env counted before it. A resumed run makes a new
env, so the counts start again; a row whose ``wall_s`` (seconds since the trainer started) or any
count falls below the row before's begins a new process, and its counts are its own. Updates that a
stopped trainer logged past its last checkpoint and the resumed one ran again are both counted: both
walks drew and passed those stones.

Sessions 35-41 computed these with throw-away snippets; this is the one the fork logs'
``pass_rates.txt`` now come from.

    python scripts/pass_rates.py training/humanoid-walker3d --from 470.8 --window 4
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from chunkrl.envs.humanoid_stones.stones import GRID, PITCH_RANGE


def update_counts(rows: list[dict]) -> list[tuple[dict, np.ndarray, np.ndarray]]:
    """(row, passed (GRID,), failed (GRID,)) of each row's own update, rows in log order;
    rows without the counters are skipped (and do not break the chain of one process)."""
    out, prev = [], None  # prev: (wall_s, passed, failed) of the last row with counters
    for r in rows:
        if "pitch_passed" not in r:
            continue
        p, f = np.asarray(r["pitch_passed"], float), np.asarray(r["pitch_failed"], float)
        if p.shape != (GRID,) or f.shape != (GRID,):
            raise ValueError(f"row at {r['timesteps']} steps: {GRID} pitch bins expected, got {p.shape}, {f.shape}")
        restarted = prev is None or r["wall_s"] < prev[0] or np.any(p < prev[1]) or np.any(f < prev[2])
        out.append((r, p if restarted else p - prev[1], f if restarted else f - prev[2]))
        prev = (r["wall_s"], p, f)
    return out


def windows(rows: list[dict], start: float, width: float) -> list[dict]:
    """Per window of ``width`` steps from ``start`` (steps, exclusive): updates, stones resolved, the
    pass rate overall and per pitch bin, and the rows' mean training return and stones."""
    if width <= 0:
        raise ValueError(f"window must be > 0 steps, got {width}")
    acc: dict[int, list] = {}
    for r, p, f in update_counts(rows):
        t = int(r["timesteps"])
        if t <= start:
            continue
        a = acc.setdefault(int((t - start - 1) // width), [np.zeros(GRID), np.zeros(GRID), [], []])
        a[0] += p
        a[1] += f
        a[2].append(r.get("ep_rew_mean"))  # the row itself: a resume can log the same timesteps twice
        a[3].append(r.get("stones_mean"))
    out = []
    for b in sorted(acc):
        p, f, ret, stones = acc[b]
        n = p + f
        out.append({"from": start + b * width, "to": start + (b + 1) * width, "updates": len(ret),
                    "stones": int(n.sum()), "pass_rate": float(p.sum() / n.sum()) if n.sum() else None,
                    "pass_rate_by_pitch": [float(x) if m else None for x, m in zip(p / np.maximum(n, 1), n)],
                    "return_mean": _mean(ret), "stones_mean": _mean(stones)})
    return out


def _mean(xs: list) -> float | None:
    xs = [x for x in xs if x is not None]
    return float(np.mean(xs)) if xs else None


def _fmt(x: float | None, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, help="run directory (its train_log.jsonl)")
    ap.add_argument("--from", dest="start", type=float, default=0.0, help="first window starts here (M steps)")
    ap.add_argument("--window", type=float, default=4.0, help="window width (M steps)")
    ap.add_argument("--json", type=Path, help="also write the windows here")
    args = ap.parse_args()
    log = args.run / "train_log.jsonl"
    if not log.is_file():
        raise SystemExit(f"{log} not found")
    rows = [json.loads(x) for x in log.read_text().splitlines() if x.strip()]
    ws = windows(rows, args.start * 1e6, args.window * 1e6)
    if not ws:
        raise SystemExit(f"no rows with per-pitch counts after {args.start}M steps in {log} (climb_mix off?)")
    up = np.linspace(*PITCH_RANGE, GRID)  # the bins' pitch (stones._grid_value)
    for w in ws:
        top = "  ".join(f"{up[k]:+.0f} deg {_fmt(w['pass_rate_by_pitch'][k], '.2f')}" for k in (GRID - 2, GRID - 1))
        print(f"{w['from'] / 1e6:.1f}-{w['to'] / 1e6:.1f}M  updates {w['updates']:3d}  stones {w['stones']:6d}  "
              f"pass {_fmt(w['pass_rate'], '.3f')}  {top}  return {_fmt(w['return_mean'], '.0f')}  "
              f"stones/episode {_fmt(w['stones_mean'], '.2f')}")
    if args.json:
        args.json.write_text(json.dumps(ws, indent=1))


if __name__ == "__main__":
    main()
