"""Where a stander stands (session 53): deterministic replays of one or more networks from three kinds of start.

The starts come from ``--episodes`` level-``--level`` layouts (evaluate's for ``--seed`` + i): each episode's first
state (the running start at rest on stone 0), and the arrivals of the walker's deterministic walk on them, of which
the ``--count`` with the lowest walker V_o ("hard": where the critic expects a fall) and the ``--count`` around the
median V_o ("median"). From each start every network in ``--actors`` (SB3 .zip, or ``walker``) runs ``--horizons``
steps (``lookahead.rollout``, no offsets). Per network, kind and horizon: the share that fell, that stayed up and
arrived on a new stone (walked on), and that stayed up without one (stood). ``--speeds`` other than 1 replay the
arrivals again with every velocity of the snapshot scaled ("hard@0": the walk's pose at rest). Written to ``--out``
(JSON).

    python scripts/stand_starts.py --actors walker training/humanoid-stander-fresh-walk/model.zip \\
        --out results/humanoid/stand/starts-level5-seed800000.json
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from stable_baselines3 import PPO

from chunkrl.envs.humanoid_stones.lookahead import rollout
from chunkrl.envs.humanoid_stones.probe import expert_batch, slowed, take_row
from chunkrl.envs.humanoid_stones.stand import collect_arrivals
from chunkrl.nets import atomic_write_json


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default="src/chunkrl/shipped/humanoid/expert/model.zip", help="the walker (SB3 .zip)")
    p.add_argument("--actors", nargs="+", required=True, help="networks replayed (SB3 .zip, or walker)")
    p.add_argument("--level", type=int, default=5)
    p.add_argument("--episodes", type=int, default=100, help="layouts (and rests); also the replay batch")
    p.add_argument("--seed", type=int, default=800000)
    p.add_argument("--count", type=int, default=100, help="hard and median arrivals each")
    p.add_argument("--horizons", type=int, nargs="+", default=[150, 400])
    p.add_argument("--speeds", type=float, nargs="+", default=[1.0], help="arrival velocity scales replayed")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    if a.count > a.episodes:
        p.error("--count must be <= --episodes (one replay batch)")
    walker, env = expert_batch(a.policy, a.level, a.episodes, a.seed)
    env.seed_rows([a.seed + i for i in range(a.episodes)])
    env.reset()
    kinds = {"rest": [take_row(env, i) for i in range(a.count)]}
    arr = collect_arrivals(walker, env)
    if len(arr.snaps) < 2 * a.count:
        raise SystemExit(f"only {len(arr.snaps)} arrivals for 2 x {a.count}: give more --episodes")
    order = np.argsort(arr.value)
    mid = len(order) // 2 - a.count // 2
    for k in a.speeds:
        tag = "" if k == 1.0 else f"@{k:g}"
        for kind, idx in (("hard", order[:a.count]), ("median", order[mid:mid + a.count])):
            kinds[kind + tag] = [slowed(env, arr.snaps[j], k) for j in idx]
    res = {"args": vars(a), "arrivals": len(arr.snaps),
           "value_hard_max": float(arr.value[order[a.count - 1]]),
           "value_median": [float(arr.value[order[mid]]), float(arr.value[order[mid + a.count - 1]])], "actors": {}}
    nu = env.action_space.shape[0]
    for path in a.actors:
        model = walker if path == "walker" else PPO.load(path, device="cpu")
        res["actors"][path] = out = {}
        for kind, snaps in kinds.items():
            for h in a.horizons:
                t0 = time.time()
                fell, walked, _, _ = rollout(model, env, snaps, np.zeros((len(snaps), h, nu)), min_arrivals=1)
                out[f"{kind}/{h}"] = row = {"fell": float(fell.mean()), "walked_on": float(walked.mean()),
                                            "stood": float((~fell & ~walked).mean()), "seconds": time.time() - t0}
                print(path, kind, h, row, flush=True)
    atomic_write_json(a.out, res)


if __name__ == "__main__":
    main()
