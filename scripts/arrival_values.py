"""How well a critic's V_o at the walk's arrivals foretells a fall (session 56: where to put an alarm).

Runs ``--policy`` deterministic on the layouts of seeds ``--seed``.. at ``--level``, takes V_o under ``--critic``'s
value net (default the walker's own) at each arrival on a stone, and counts, per V_o band, the arrivals and the share
that fell within 60 and within 150 steps. Printed, and written to ``--out`` (JSON) with every arrival.

    python scripts/arrival_values.py --policy training/humanoid-ends/model.zip \\
        --critic src/chunkrl/shipped/humanoid/expert/model.zip --out results/humanoid/ends/arrival-values.json
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from stable_baselines3 import PPO

from chunkrl.envs.humanoid_stones.probe import expert_batch
from chunkrl.envs.humanoid_stones.stand import collect_arrivals
from chunkrl.nets import atomic_write_json

BANDS = (-np.inf, 0.0, 150.0, 300.0, 450.0, 600.0, np.inf)


def bands(value: np.ndarray, left: np.ndarray, edges=BANDS) -> list[dict]:
    """Per V_o band [lo, hi): arrivals, and the share whose episode fell within 60 and within 150 steps after
    (``left``: steps from the arrival to the fall, inf for an episode that did not fall)."""
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (value >= lo) & (value < hi)
        if m.any():
            out.append({"v_lo": float(lo), "v_hi": float(hi), "arrivals": int(m.sum()),
                        "fell_within_60": float(np.mean(left[m] < 60)),
                        "fell_within_150": float(np.mean(left[m] < 150))})
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", required=True, help="the walker (SB3 .zip)")
    p.add_argument("--critic", help="the SB3 .zip whose value net gives V_o (default: the walker's)")
    p.add_argument("--level", type=int, default=5)
    p.add_argument("--episodes", type=int, default=40)
    p.add_argument("--seed", type=int, default=20000, help="episode i has evaluate's layout for seed + i")
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--out", required=True, help="JSON file")
    a = p.parse_args(argv)
    walker, env = expert_batch(a.policy, a.level, a.episodes, a.seed)
    critic = None if a.critic is None else PPO.load(a.critic, device="cpu")
    env.seed_rows([a.seed + i for i in range(a.episodes)])
    arr = collect_arrivals(walker, env, a.steps, critic)
    table = bands(arr.value, arr.fell_at[arr.row] - arr.step)
    falls = int(np.isfinite(arr.fell_at).sum())
    print(f"{len(arr.value)} arrivals, {falls} of {env.num_envs} episodes fell")
    for b in table:
        print(b)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(a.out, {"args": vars(a), "bands": table, "falls": falls,
                              "arrivals": [{"row": int(r), "step": int(t), "stone": int(k), "value": float(v)}
                                           for r, t, k, v in zip(arr.row, arr.step, arr.stone, arr.value)]})


if __name__ == "__main__":
    main()
