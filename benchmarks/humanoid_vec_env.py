"""Batched humanoid control steps/s against the raw physics limit, side by side in one run.

Raw limit: the same model and the same N MjData stepped with bare mj_step, 4 substeps per
control step, on the same thread pool (both cores), with the same random controls and the
env's resets replayed at the same steps (identical trajectories). Batched: the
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
    ap.add_argument("--policy", help="SB3 .zip whose deterministic actions drive the bodies (untimed) instead of "
                                     "random torques: a policy falls far less often, so resets weigh less")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    venv = HumanoidStonesVecEnv(args.envs, threads=args.threads, curriculum_level=5)
    venv.reset()
    model = venv.model
    datas = [mujoco.MjData(model) for _ in range(args.envs)]
    groups = [datas[i::args.threads] for i in range(args.threads)]
    pool = ThreadPoolExecutor(max(args.threads - 1, 1))
    # Small random torques keep the bodies in contact with the stones for a while, like a policy.
    acts = rng.uniform(-0.2, 0.2, (args.steps, args.envs, model.nu))

    index = {id(d): i for i, d in enumerate(datas)}
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    resets: dict[int, list[tuple[int, np.ndarray]]] = {}

    def state_of(d):
        s = np.empty(mujoco.mj_stateSize(model, spec))
        mujoco.mj_getState(model, d, s, spec)
        return s

    def raw_group(group, t):
        for d in group:
            i = index[id(d)]
            d.ctrl[:] = acts[t, i]
            for _ in range(SUBSTEPS):
                mujoco.mj_step(model, d)

    model_pi = None
    if args.policy:
        from stable_baselines3 import PPO

        model_pi = PPO.load(args.policy, device="cpu")
    resets_total = 0
    raw_rates, vec_rates, shares = [], [], []
    for _ in range(args.repeats):
        obs = venv.reset()
        start = [state_of(d) for d in venv.datas]
        venv.physics_seconds = 0.0
        resets.clear()
        wall = 0.0
        for t in range(args.steps):
            if model_pi is not None:  # untimed: the policy's forward pass is not the env's cost
                acts[t] = np.clip(model_pi.predict(obs, deterministic=True)[0], -1, 1)
            t0 = time.perf_counter()
            obs, _, dones, _ = venv.step(acts[t])
            wall += time.perf_counter() - t0
            if dones.any():  # recorded (untimed) for the raw replay
                resets[t] = [(i, state_of(venv.datas[i])) for i in np.flatnonzero(dones)]
        resets_total += sum(len(v) for v in resets.values())
        vec_rates.append(args.steps * args.envs / wall)
        shares.append(venv.physics_seconds / wall)
        # Raw: the same physics from the same states with the same controls and the same
        # resets at the same steps, so both runs simulate identical trajectories (contacts
        # included: without the resets the raw bodies would drop through the void after a
        # fall, contact-free and cheaper than the env's).
        for d, s0 in zip(datas, start):
            mujoco.mj_resetData(model, d)
            mujoco.mj_setState(model, d, s0, spec)
        t0 = time.perf_counter()
        for t in range(args.steps):
            pending = [pool.submit(raw_group, g, t) for g in groups[1:]]  # as the env: the caller steps group 0
            raw_group(groups[0], t)
            for f in pending:
                f.result()
            for i, s1 in resets.get(t, ()):
                mujoco.mj_resetData(model, datas[i])
                mujoco.mj_setState(model, datas[i], s1, spec)
        raw_rates.append(args.steps * args.envs / (time.perf_counter() - t0))
    raw, vec = np.median(raw_rates), np.median(vec_rates)
    print(f"envs {args.envs}, threads {args.threads}: raw physics {raw:,.0f} control steps/s "
          f"({raw * SUBSTEPS:,.0f} mj_step/s); batched env {vec:,.0f} control steps/s; ratio {vec / raw:.2f} (goal >= 0.8)")
    print(f"  physics share of the batched env's own step time (same trajectories): {np.median(shares):.2f}; "
          f"actions: {'policy ' + args.policy if args.policy else 'random'}, "
          f"one reset per {args.steps * args.envs * args.repeats / max(resets_total, 1):.0f} env steps")


if __name__ == "__main__":
    main()
