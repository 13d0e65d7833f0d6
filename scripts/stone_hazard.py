"""The humanoid walk's hazard per stone, by the number of drawn stones behind it.

A diagnostic (session 17): many deterministic episodes in the batched env, each stone an episode
goes for counted once it is resolved (passed to the next, or fallen on the way; the stone in
flight at a 1000-step time-out is not counted), grouped by how many drawn stones lie behind it
(0: the first drawn stone, gone for from the flat start). ``--fixed`` holds stone dimensions at
their central bin (which of yaw, pitch, r, tilt_x, tilt_y make the walk fall), ``--n-flat``
lengthens the flat start (does the hazard follow the drawn stones or the clock). With each
count also: where the foot nearest the top centre was at arrival (2 steps of contact), relative to the top
centre in the stone's frame (x forward, the top is 0.5 m x 0.75 m): mean and standard deviation.
And the same outcomes by the stones' shape (``by_shape``): the step onto the target (its top's
height over the stone before) and the target's larger tilt, then the same two for the stance
stone (the one before the target; the step onto it), so a hazard that follows the target's own
difficulty and one that follows what the walk has just come through read apart (session 38).

    python scripts/stone_hazard.py --policy training/humanoid-behind/model.zip --level 3
    python scripts/stone_hazard.py --policy ZIP --level 5 --fixed yaw r
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from chunkrl.envs.humanoid_stones.env import landing_offset
from chunkrl.envs.humanoid_stones.landing import BIG_STEP_DZ
from chunkrl.envs.humanoid_stones.probe import add_rollout_args, expert_batch
from chunkrl.envs.humanoid_stones.stones import DIMENSIONS, MAX_LEVEL, N_FLAT, N_STONES, tilt_caps


# m, the step onto a stone (pitch +-40 deg, r <= 0.8 m: |dz| <= 0.52); +-BIG_STEP_DZ: evaluate's "big_up"
STEP_EDGES = (-0.6, -BIG_STEP_DZ, -0.1, 0.1, BIG_STEP_DZ, 0.6)
TILT_EDGES = (0.0, 6.0, 14.0, 21.0)  # deg, a stone's larger tilt (bins of 4 deg up to 20)


def _shape(task, rows: np.ndarray) -> np.ndarray:
    """(len(rows), 4): the step onto the target and its larger tilt (deg), the same for the stance stone."""
    k = task.target[rows]
    z = [task.top[rows, k - back, 2] for back in (0, 1, 2)]  # the target's top height, then the two before it
    tilt = [np.degrees(np.abs(task.tilt[rows, k - back])).max(axis=1) for back in (0, 1)]
    return np.stack([z[0] - z[1], tilt[0], z[1] - z[2], tilt[1]], axis=1)


def shape_table(shape: np.ndarray, fell: np.ndarray, step_col: int, tilt_col: int) -> dict:
    """Failures / attempts by step bin (rows) x tilt bin (columns), keys "lo..hi"."""
    table = {}
    for a, b in zip(STEP_EDGES[:-1], STEP_EDGES[1:]):
        row = {}
        for c, d in zip(TILT_EDGES[:-1], TILT_EDGES[1:]):
            m = ((shape[:, step_col] >= a) & (shape[:, step_col] < b)
                 & (shape[:, tilt_col] >= c) & (shape[:, tilt_col] < d))
            row[f"{c:g}..{d:g}"] = {"attempts": int(m.sum()), "failures": int(fell[m].sum())}
        table[f"{a:+g}..{b:+g}"] = row
    return table


def hazard(policy: str, level: int, fixed=(), n_flat: int = N_FLAT, envs: int = 50, steps: int = 4000,
           seed: int = 999, tilt_level: int = MAX_LEVEL) -> dict:
    model, env = expert_batch(policy, level, envs, seed)
    env.task.layout_options = {"fixed": tuple(fixed), "n_flat": n_flat, "caps": tilt_caps(tilt_level)}
    passed, failed = np.zeros(N_STONES, np.int64), np.zeros(N_STONES, np.int64)
    landed = [[] for _ in range(N_STONES)]  # per stone index, (x, y) of the landing foot in the stone frame
    shapes, fell = [], []  # per resolved drawn stone with two stones before it: _shape, and whether it was fallen on
    rows = np.arange(envs)
    obs = env.reset()
    for _ in range(steps):
        k = env.task.target.copy()
        shape = _shape(env.task, rows)  # before the step: a fall resets the row's stones
        with torch.no_grad():
            action, _ = model.predict(obs, deterministic=True)
        obs, _, dones, infos = env.step(action)
        for i in range(envs):
            if dones[i]:
                if not infos[i].get("TimeLimit.truncated"):
                    failed[k[i]] += 1
                    if k[i] >= n_flat:
                        shapes.append(shape[i])
                        fell.append(True)
            elif env.task.target[i] != k[i]:
                passed[k[i]] += 1
                landed[k[i]].append(landing_offset(env.task, env.physics, i, k[i]))
                if k[i] >= n_flat:
                    shapes.append(shape[i])
                    fell.append(False)
    env.close()
    out = {}
    for behind in range(N_STONES - n_flat):
        j = n_flat + behind
        n = int(passed[j] + failed[j])
        if n:
            out[str(behind)] = {"attempts": n, "failures": int(failed[j]), "rate": failed[j] / n}
            if landed[j]:
                xy = np.array(landed[j])
                out[str(behind)]["landing_mean"] = xy.mean(axis=0).round(4).tolist()
                out[str(behind)]["landing_std"] = xy.std(axis=0).round(4).tolist()
    start = slice(1, n_flat)
    out["start"] = {"attempts": int(passed[start].sum() + failed[start].sum()), "failures": int(failed[start].sum())}
    shapes, fell = np.reshape(shapes, (-1, 4)), np.array(fell, bool)
    out["by_shape"] = {"target": shape_table(shapes, fell, 0, 1), "stance": shape_table(shapes, fell, 2, 3)}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_rollout_args(p, "also write the table here")
    p.add_argument("--fixed", nargs="*", default=(), choices=DIMENSIONS, help="dimensions held at the central bin")
    p.add_argument("--n-flat", type=int, default=N_FLAT, help="stones 0 .. n-1 flat (default: the task's)")
    p.add_argument("--tilt-level", type=int, default=MAX_LEVEL,
                   help="the tilts drawn at this level or lower (a training run's --tilt-level; default: no cap)")
    a = p.parse_args()
    torch.set_num_threads(1)
    h = hazard(a.policy, a.level, a.fixed, a.n_flat, a.envs, a.steps, a.seed, a.tilt_level)
    print(f"level {a.level}, fixed {list(a.fixed) or 'none'}, tilt level {min(a.tilt_level, a.level)}, "
          f"flat start {a.n_flat}: "
          f"start {h['start']['failures']}/{h['start']['attempts']}")
    for key, v in h.items():
        if key not in ("start", "by_shape") and v["attempts"] >= 5:
            land = (f"; landed at ({v['landing_mean'][0]:+.3f}, {v['landing_mean'][1]:+.3f}) m, "
                    f"sd ({v['landing_std'][0]:.3f}, {v['landing_std'][1]:.3f})") if "landing_mean" in v else ""
            print(f"  {key:>2} drawn behind: {v['failures']:4d} / {v['attempts']:4d} = {v['rate']:.3f}{land}")
    for which, table in h["by_shape"].items():
        print(f"  by the {which} stone: step onto it (m) x its larger tilt (deg), failures / attempts")
        for step, row in table.items():
            cells = "  ".join(f"{t:>6}: {c['failures']:3d} / {c['attempts']:4d}" for t, c in row.items())
            print(f"    {step:>11}  {cells}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"args": vars(a), "hazard": h}, f, indent=1)


if __name__ == "__main__":
    main()
