"""Batched humanoid control steps/s against the raw physics limit, side by side in one run.

Raw limit: the bare model (humanoid.xml, none of the task's sensors) stepped 4 substeps per
control step from the same states with the same controls, with the env's resets replayed
at the same steps (identical trajectories: without the resets the raw bodies would drop
through the void after a fall, contact-free and cheaper than the env's). Two raw runs, and
the ratio is taken against the faster:
  * ``rollout``: mujoco.rollout on a native pool of ``--threads`` threads (the C loop, no
    Python per step), what the env uses;
  * ``mj_step``: N MjData stepped by ``mj_step`` from ``--threads`` Python threads (the
    calling thread steps one group), what the env used before.
Batched: HumanoidStonesVecEnv doing the same plus sensors, observations, rewards, infos and
resets. Prints the ratio (goal >= 0.8). Run: python benchmarks/humanoid_vec_env.py [--envs 16]
"""

import argparse
import time
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np
from mujoco import rollout

from chunkrl.envs.humanoid_stones.env import SUBSTEPS, XML
from chunkrl.envs.humanoid_stones.physics import CONTROL, FULLPHYSICS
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
    n, rng = args.envs, np.random.default_rng(0)
    venv = HumanoidStonesVecEnv(n, threads=args.threads, curriculum_level=5)
    venv.reset()
    bare = mujoco.MjModel.from_xml_path(str(XML))
    assert mujoco.mj_stateSize(bare, FULLPHYSICS) == venv.physics.state.shape[1] and bare.nsensordata == 0
    # Small random torques keep the bodies in contact with the stones for a while, like a policy.
    acts = rng.uniform(-0.2, 0.2, (args.steps, n, bare.nu))
    model_pi = None
    if args.policy:
        from stable_baselines3 import PPO

        model_pi = PPO.load(args.policy, device="cpu")

    # raw 1: the C rollout loop on a native pool
    pool_threads = args.threads if args.threads > 1 else 0
    roll = rollout.Rollout(nthread=pool_threads)
    out_state = np.zeros((n, SUBSTEPS, venv.physics.state.shape[1]))

    def raw_rollout(start, resets, model=bare):
        """``model=venv.model``: the same with the task's sensors (a diagnostic: what they cost)."""
        state, warm, ctrl = (a.copy() for a in start)
        roll_datas = [mujoco.MjData(model) for _ in range(max(pool_threads, 1))]
        sensordata = np.zeros((n, SUBSTEPS, model.nsensordata)) if model.nsensordata else None
        t0 = time.perf_counter()
        for t in range(args.steps):
            ctrl[:, :, :bare.nu] = acts[t][:, None]
            roll.rollout([model] * n, roll_datas, state, ctrl, control_spec=CONTROL, skip_checks=True, nstep=SUBSTEPS,
                         initial_warmstart=warm, state=out_state, sensordata=sensordata, chunk_size=venv.physics.chunk)
            warm[:] = (out_state[:, -1, 1 + bare.nq:] - out_state[:, -2, 1 + bare.nq:]) / bare.opt.timestep
            state[:] = out_state[:, -1]
            for i, (s, w, c) in resets.get(t, ()):
                state[i], warm[i], ctrl[i] = s, w, c
        return time.perf_counter() - t0

    # raw 2: mj_step from Python threads
    datas = [mujoco.MjData(bare) for _ in range(n)]
    groups = [list(range(n))[k::args.threads] for k in range(args.threads)]
    pool = ThreadPoolExecutor(max(args.threads - 1, 1))

    def load(i, s, w, c):
        mujoco.mj_resetData(bare, datas[i])
        mujoco.mj_setState(bare, datas[i], s, FULLPHYSICS)
        mujoco.mj_setState(bare, datas[i], c[0], CONTROL)
        datas[i].qacc_warmstart[:] = w

    def raw_group(group, t):
        for i in group:
            datas[i].ctrl[:] = acts[t, i]
            for _ in range(SUBSTEPS):
                mujoco.mj_step(bare, datas[i])

    def raw_mj_step(start, resets):
        for i in range(n):
            load(i, *(a[i] for a in start))
        t0 = time.perf_counter()
        for t in range(args.steps):
            pending = [pool.submit(raw_group, g, t) for g in groups[1:]]
            raw_group(groups[0], t)
            for f in pending:
                f.result()
            for i, (s, w, c) in resets.get(t, ()):
                load(i, s, w, c)
        return time.perf_counter() - t0

    ph = venv.physics
    snapshot = lambda rows: [(i, (ph.state[i].copy(), ph.warmstart[i].copy(), ph.control[i].copy())) for i in rows]
    resets_total = 0
    rates = {"env": [], "rollout": [], "mj_step": [], "sensors": []}
    shares = []
    for _ in range(args.repeats):
        obs = venv.reset()
        start = (ph.state.copy(), ph.warmstart.copy(), ph.control.copy())
        venv.physics_seconds, wall, resets = 0.0, 0.0, {}
        for t in range(args.steps):
            if model_pi is not None:  # untimed: the policy's forward pass is not the env's cost
                acts[t] = np.clip(model_pi.predict(obs, deterministic=True)[0], -1, 1)
            t0 = time.perf_counter()
            obs, _, dones, _ = venv.step(acts[t])
            wall += time.perf_counter() - t0
            if dones.any():  # recorded (untimed) for the raw replays
                resets[t] = snapshot(np.flatnonzero(dones))
        resets_total += sum(len(v) for v in resets.values())
        rates["env"].append(args.steps * n / wall)
        shares.append(venv.physics_seconds / wall)
        rates["rollout"].append(args.steps * n / raw_rollout(start, resets))
        rates["mj_step"].append(args.steps * n / raw_mj_step(start, resets))
        rates["sensors"].append(args.steps * n / raw_rollout(start, resets, venv.model))
    med = {k: float(np.median(v)) for k, v in rates.items()}
    raw = max(med["rollout"], med["mj_step"])
    print(f"envs {n}, threads {args.threads}: raw physics rollout {med['rollout']:,.0f} / mj_step threads "
          f"{med['mj_step']:,.0f} control steps/s ({raw * SUBSTEPS:,.0f} physics steps/s at best); "
          f"batched env {med['env']:,.0f} control steps/s; ratio {med['env'] / raw:.2f} against the faster "
          f"raw (goal >= 0.8)")
    print(f"  physics share of the batched env's own step time: {np.median(shares):.2f}; rollout of the env's "
          f"model (its sensors included) {med['sensors']:,.0f} control steps/s; "
          f"actions: {'policy ' + args.policy if args.policy else 'random'}, "
          f"one reset per {args.steps * n * args.repeats / max(resets_total, 1):.0f} env steps")


if __name__ == "__main__":
    main()
