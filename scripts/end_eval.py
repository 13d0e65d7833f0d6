"""Walkers on layouts that end: can each stop on its layout's last stone (session 54; StonesTask.end_stones)?

Row i of each batch is the layout of seed ``--seed + i`` at ``--level``, its last stone drawn from ``--end-stones``
(``seed_rows``: the same layouts, start poses and last stones for every policy). Each policy walks one deterministic
episode per row, up to ``--steps`` control steps. Per policy: falls, the episodes that end standing with the target on
the layout's last stone ("ended": the task holds the target there and a stand off the stones would have fallen or
stalled), the step of the arrival on the last stone's predecessor, returns (mean +- standard error) and, against the
first policy, the paired difference of return. Written to ``--out`` (JSON).

    python scripts/end_eval.py --policies src/chunkrl/shipped/humanoid/expert/model.zip \\
        training/humanoid-ends/model.zip --out results/humanoid/ends/end-level5-seed10000.json
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from stable_baselines3 import PPO

from chunkrl.envs.humanoid_stones.probe import mean_action
from chunkrl.envs.humanoid_stones.task import FALL_CAUSES, check_end_stones
from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv
from chunkrl.evaluation.stats import PairedDifference, ReturnStats
from chunkrl.nets import atomic_write_json
from chunkrl.runtime.build import policy_env_kwargs


def ended_walk(model, env: HumanoidStonesVecEnv, steps: int) -> dict:
    """One deterministic episode per row from ``env``'s next reset -> per episode: returns, lengths, fell, last (the
    layout's last stone), target (at the episode's end), ended (alive at the end, the target on the last stone),
    at_last (the step the target reached the last stone, -1: never), cause (the rule that ended a fall, FALL_CAUSES;
    "" for none)."""
    obs = env.reset()
    n = env.num_envs
    last = env.task.last.copy()
    alive, fell = np.ones(n, bool), np.zeros(n, bool)
    ret, length, at_last = np.zeros(n), np.zeros(n, int), np.full(n, -1)
    target = env.task.target.copy()
    cause = [""] * n
    for t in range(steps):
        obs, r, done, infos = env.step(mean_action(model, obs))
        ret += r * alive
        length += alive
        live = alive & ~done  # a row that is done is reset by the vec env: its target is the next episode's
        target[live] = env.task.target[live]
        at_last[live & (at_last < 0) & (target == last)] = t + 1
        for i in np.flatnonzero(done & alive):
            alive[i] = False
            fell[i] = not infos[i]["TimeLimit.truncated"]
            cause[i] = FALL_CAUSES[env.task.fall_cause[i]] if fell[i] else ""
        if not alive.any():
            break
    ended = ~fell & (target == last)
    return {"returns": ret.tolist(), "lengths": length.tolist(), "fell": fell.tolist(), "last": last.tolist(),
            "target": target.tolist(), "ended": ended.tolist(), "at_last": at_last.tolist(), "cause": cause}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policies", nargs="+", required=True, help="SB3 .zip walkers, the first the baseline")
    p.add_argument("--end-stones", type=int, nargs=2, default=[3, 12], metavar=("LOW", "HIGH"),
                   help="each layout's last stone is drawn from LOW..HIGH")
    p.add_argument("--level", type=int, default=5)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--steps", type=int, default=1000, help="control steps per episode (the task's time limit)")
    p.add_argument("--seed", type=int, default=10000, help="episode i has the layout of seed + i")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", required=True, help="JSON file")
    a = p.parse_args(argv)
    try:
        ends = check_end_stones(tuple(a.end_stones))
    except ValueError as e:
        p.error(str(e))
    if len(set(a.policies)) != len(a.policies):
        p.error("--policies: each once")
    rows = [a.seed + i for i in range(a.episodes)]
    res = {"args": vars(a), "walks": {}}
    t0 = time.time()
    for policy in a.policies:
        model = PPO.load(policy, device="cpu")
        env = HumanoidStonesVecEnv(a.episodes, threads=a.threads, curriculum_level=a.level, end_stones=ends,
                                   **policy_env_kwargs("humanoid", Path(policy)))
        env.seed_rows(rows)
        walk = ended_walk(model, env, a.steps)
        env.close()
        r = ReturnStats.of(walk["returns"])
        s = {"mean": r.mean, "stderr": float(r.stderr), "fall_rate": float(np.mean(walk["fell"])),
             "ended_rate": float(np.mean(walk["ended"])),
             "target_last_rate": float(np.mean(np.array(walk["at_last"]) >= 0)),
             "mean_length": float(np.mean(walk["lengths"])),
             "causes": {c: walk["cause"].count(c) for c in FALL_CAUSES[1:]}}
        if res["walks"]:
            base = next(iter(res["walks"].values()))
            d = PairedDifference.of(base["returns"], walk["returns"])
            s["paired_return"] = (d.diff_mean, d.diff_stderr)
        res["walks"][policy] = {**walk, "summary": s}
        print(policy, {k: (round(v, 3) if isinstance(v, float) else v) for k, v in s.items()}, flush=True)
    res["seconds"] = time.time() - t0
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(a.out, res)


if __name__ == "__main__":
    main()
