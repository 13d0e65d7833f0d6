"""The walker with and without a hand-over to the stander, on the same layouts (session 52; humanoid_stones/stand.py).

Row i of each batch runs episode i of ``chunkrl evaluate --seed S`` (``seed_rows``), deterministic: first the plain
walk, then, for each ``--thresholds`` value, the walk that hands over to the stander on the first arrival whose walker
V_o is below it. Written to ``--out`` (JSON): per walk the returns, stones, falls, stops per episode, the summary and
the paired differences of return and stones against the plain walk.

    python scripts/stand_eval.py --stander training/humanoid-stander/model.zip --thresholds 150 200 250 \\
        --out results/humanoid/stand/level5-seed10000.json
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from stable_baselines3 import PPO

from chunkrl.envs.humanoid_stones.probe import expert_batch
from chunkrl.envs.humanoid_stones.stand import stop_walk
from chunkrl.evaluation.stats import PairedDifference, ReturnStats
from chunkrl.nets import atomic_write_json


def paired(before, after) -> tuple[float, float]:
    """after - before on the same episodes: (mean, paired standard error)."""
    d = PairedDifference.of(before, after)
    return d.diff_mean, d.diff_stderr


def summarise(walk: dict) -> dict:
    r = ReturnStats.of(walk["returns"])
    stopped = np.array(walk["stopped_at"]) >= 0
    # how long the stops held: a stop that fails still shows learning as it holds longer (session 56)
    up = (np.array(walk["lengths"]) - np.array(walk["stopped_at"]))[stopped]
    return {"mean": r.mean, "stderr": float(r.stderr),
            "fall_rate": float(np.mean(walk["fell"])), "stop_rate": float(stopped.mean()),
            "fall_rate_after_stop": float(np.mean(np.array(walk["fell"])[stopped])) if stopped.any() else None,
            "median_steps_up_after_stop": float(np.median(up)) if stopped.any() else None,
            "mean_stones": float(np.mean(walk["stones"])), "mean_length": float(np.mean(walk["lengths"]))}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default="src/chunkrl/shipped/humanoid/expert/model.zip", help="the walker (SB3 .zip)")
    p.add_argument("--stander", required=True, help="the stander (SB3 .zip, scripts/stand_train.py)")
    p.add_argument("--thresholds", type=float, nargs="+", required=True, help="walker V_o below which to stop")
    p.add_argument("--first-stone", type=int, default=1, help="no stop before arriving on this stone")
    p.add_argument("--told", action="store_true", help="the stander sees the stop's stone as the last (stop_walk)")
    p.add_argument("--ended", action="store_true",
                   help="the stander sees the layout end at the stop's stone (a walker trained with --end-stones)")
    p.add_argument("--told-ahead", type=int, default=0,
                   help="with --told or --ended: the last stone this many further on")
    p.add_argument("--level", type=int, default=5)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=10000, help="episode i has evaluate's layout for seed + i")
    p.add_argument("--out", required=True, help="JSON file")
    a = p.parse_args(argv)
    if a.told and a.ended:
        p.error("--told and --ended are two views of the stop's stone: choose one")
    if a.told_ahead and not (a.told or a.ended):
        p.error("--told-ahead needs --told or --ended")
    walker, env = expert_batch(a.policy, a.level, a.episodes, a.seed)
    stander = PPO.load(a.stander, device="cpu")
    rows = [a.seed + i for i in range(a.episodes)]
    res = {"args": vars(a), "walks": {}}
    t0 = time.time()
    for thr in [float("-inf"), *a.thresholds]:
        env.seed_rows(rows)
        walk = stop_walk(walker, stander, env, thr, first_stone=a.first_stone, told=a.told,
                         told_ahead=a.told_ahead, ended=a.ended)
        s = summarise(walk)
        key = "plain" if thr == float("-inf") else f"{thr:g}"
        if key != "plain":
            plain = res["walks"]["plain"]
            s["paired_return"] = paired(plain["returns"], walk["returns"])
            s["paired_stones"] = paired(plain["stones"], walk["stones"])
        res["walks"][key] = {**walk, "summary": s}
        print(key, {k: (round(v, 3) if isinstance(v, float) else v) for k, v in s.items()}, flush=True)
    res["seconds"] = time.time() - t0
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(a.out, res)


if __name__ == "__main__":
    main()
