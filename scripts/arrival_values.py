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

from chunkrl.envs.humanoid_stones.probe import expert_batch, mean_action, values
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
    critic = walker if a.critic is None else PPO.load(a.critic, device="cpu")
    env.seed_rows([a.seed + i for i in range(a.episodes)])
    obs = env.reset()
    n = env.num_envs
    alive, fall_t = np.ones(n, bool), np.full(n, np.inf)
    arrivals = []  # (row, step, stone, V_o)
    for t in range(a.steps):
        before = env.task.target.copy()
        obs, _, done, infos = env.step(mean_action(walker, obs))
        for i in np.flatnonzero(done & alive):
            alive[i] = False
            if not infos[i]["TimeLimit.truncated"]:
                fall_t[i] = t
        got = np.flatnonzero(alive & (env.task.target != before))
        if len(got):
            arrivals += zip(got.tolist(), [t] * len(got), (env.task.target[got] - 1).tolist(),
                            values(critic, obs[got]).tolist())
        if not alive.any():
            break
    row, step, _, value = (np.array(c) for c in zip(*arrivals))
    table = bands(value, fall_t[row] - step)
    print(f"{len(arrivals)} arrivals, {int(np.isfinite(fall_t).sum())} of {n} episodes fell")
    for b in table:
        print(b)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(a.out, {"args": vars(a), "bands": table, "falls": int(np.isfinite(fall_t).sum()),
                              "arrivals": [dict(zip(("row", "step", "stone", "value"), x)) for x in arrivals]})


if __name__ == "__main__":
    main()
