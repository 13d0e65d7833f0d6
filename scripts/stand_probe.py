"""Can the walker stop if told to? From its arrival on stone ``--at``, its observation says that stone is the target
and the next (every later stone moved onto it); the row is followed to its fall or the time limit (session 52).

    python scripts/stand_probe.py --out results/humanoid/stand/told-to-stop-level5-seed10000.json
"""

from __future__ import annotations

import argparse

import numpy as np

from chunkrl.envs.humanoid_stones.probe import expert_batch, mean_action
from chunkrl.envs.humanoid_stones.stand import told_observation
from chunkrl.nets import atomic_write_json


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default="src/chunkrl/shipped/humanoid/expert/model.zip")
    p.add_argument("--at", type=int, default=3, help="stop on arriving on this stone")
    p.add_argument("--level", type=int, default=5)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=10000)
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    model, env = expert_batch(a.policy, a.level, a.episodes, a.seed)
    env.seed_rows([a.seed + i for i in range(a.episodes)])
    obs, task, n = env.reset(), env.task, a.episodes
    frozen, alive = np.full(n, -1), np.ones(n, bool)
    fell, told_steps, drift, start = np.zeros(n, bool), np.zeros(n, int), np.zeros(n), np.zeros((n, 2))
    for _ in range(1000):
        obs, _, done, infos = env.step(mean_action(model, obs))
        for i in np.flatnonzero(done & alive):
            alive[i], fell[i] = False, not infos[i]["TimeLimit.truncated"]
        for i in np.flatnonzero(alive & (frozen < 0) & (task.target - 1 == a.at)):
            frozen[i], start[i] = a.at, env.physics.sensordata[i, 0:2]
        told_steps += alive & (frozen >= 0)
        rows = np.flatnonzero(alive & (frozen >= 0))
        if len(rows):  # every stone after the one it stands on, moved onto it, for the observation only
            obs[rows] = told_observation(env, rows, np.full(len(rows), a.at))
            drift[rows] = np.hypot(*(env.physics.sensordata[rows, 0:2] - start[rows]).T)
        if not alive.any():
            break
    told = frozen >= 0
    res = {"args": vars(a), "told": int(told.sum()), "fell_after": int(fell[told].sum()),
           "steps_after_mean": float(told_steps[told].mean()), "steps_after_min": int(told_steps[told].min()),
           "steps_after_max": int(told_steps[told].max()), "drift_m": drift[told].round(3).tolist()}
    print(res)
    atomic_write_json(a.out, res)


if __name__ == "__main__":
    main()
