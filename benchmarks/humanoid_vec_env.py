"""Batched humanoid control steps/s against the raw physics limit, side by side in one run.

Raw limit: the same model and the same N MjData stepped with bare mj_step, 4 substeps per
control step, on the same thread pool (both cores), with random controls. Batched: the
HumanoidStonesVecEnv doing the same plus observations, rewards, contacts and resets.
Prints the ratio (goal >= 0.8). Run: python benchmarks/humanoid_vec_env.py [--envs 16]
"""

import argparse
import time
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np

from chunkrl.envs.humanoid_stones.env import SUBSTEPS
from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=300, help="control steps per env per measurement")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    venv = HumanoidStonesVecEnv(args.envs, threads=args.threads, curriculum_level=5)
    venv.reset()
    model = venv.model
    datas = [mujoco.MjData(model) for _ in range(args.envs)]
    groups = [datas[i::args.threads] for i in range(args.threads)]
    pool = ThreadPoolExecutor(args.threads)
    # Small random torques keep the bodies in contact with the stones for a while, like a policy.
    acts = rng.uniform(-0.2, 0.2, (args.steps, args.envs, model.nu))

    index = {id(d): i for i, d in enumerate(datas)}

    def raw_group(group, t):
        for d in group:
            d.ctrl[:] = acts[t, index[id(d)]]
            for _ in range(SUBSTEPS):
                mujoco.mj_step(model, d)

    raw_rates, vec_rates = [], []
    for _ in range(args.repeats):
        venv.reset()
        for d, e in zip(datas, venv.datas):  # the raw copies start from the same standing states
            mujoco.mj_resetData(model, d)
            d.qpos[:], d.qvel[:], d.mocap_pos[:], d.mocap_quat[:] = e.qpos, e.qvel, e.mocap_pos, e.mocap_quat
        t0 = time.perf_counter()
        for t in range(args.steps):
            list(pool.map(lambda g: raw_group(g, t), groups))
        raw_rates.append(args.steps * args.envs / (time.perf_counter() - t0))
        venv.reset()
        t0 = time.perf_counter()
        for t in range(args.steps):
            venv.step(acts[t])
        vec_rates.append(args.steps * args.envs / (time.perf_counter() - t0))
    raw, vec = np.median(raw_rates), np.median(vec_rates)
    print(f"envs {args.envs}, threads {args.threads}: raw physics {raw:,.0f} control steps/s "
          f"({raw * SUBSTEPS:,.0f} mj_step/s); batched env {vec:,.0f} control steps/s; ratio {vec / raw:.2f} (goal >= 0.8)")


if __name__ == "__main__":
    main()
