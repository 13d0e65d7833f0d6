"""Batched humanoid control steps/s against the raw physics limit, in alternating blocks of one run.

Every control step is run five times from the same states with the same actions:
  * ``env``: HumanoidStonesVecEnv.step — physics plus sensors, observations, rewards, infos
    and resets (what PPO pays) — the block's steps back to back, as the raw runners step;
  * ``env, policy between``: the same env class driven by the policy (or the random torques),
    whose forward pass runs, untimed, between its steps (how PPO collects);
  * ``rollout``: the bare model (humanoid.xml and its stone slots, none of the task's sensors) stepped 4
    substeps by mujoco.rollout on the same native pool of ``--threads`` threads;
  * ``mj_step``: the bare model in N MjData stepped by ``mj_step`` from ``--threads``
    Python threads (what the env used before the rollout); the states are loaded untimed;
  * ``sensors`` (diagnostic): the env's own model, its task sensors included, by rollout.
The policy-driven env runs a block of ``--block`` steps, recording each step's starting states
and actions; then a second env of the same seed steps the block's actions back to back (its
observations are checked equal: one seed, one trajectory), and each raw runner replays the
block's steps back to back from those states, so all follow the same trajectories, resets
included (checked: the rollout replay ends in the env's states exactly). Why blocks: this
machine's speed drifts by up to ~25 % over seconds (the same 150 steps timed at 10k-16k
control steps/s in one process), which made ratios of runs timed one after the other
unreliable; within a block of ~0.1 s the drift is small, and the raw runs still step back to
back (interleaving single steps left the raw runners' thread pools cold and made raw look
~25 % slower than it is).

Why the env is also timed back to back (session 28): the policy's forward pass between steps
(~2.7 ms per 100-env step, untimed) leaves the caches cold for the next physics call, so the
same rollout ran ~9 % slower inside the policy loop than in the back-to-back raw replays
(physics share 0.90: 16.2k against 17.8k control steps/s of the same model); the env's own cost
is measured like the raw limit's, and the policy-driven figure is printed beside it.

Prints the ratio env / max(rollout, mj_step) (goal >= 0.8), the policy-driven env's, and env / sensors.
Run: python benchmarks/humanoid_vec_env.py [--envs 100] [--policy ZIP]
"""

import argparse
import os
import platform
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import mujoco
import numpy as np
from mujoco import rollout

from chunkrl.envs.humanoid_stones.env import SUBSTEPS, body_xml
from chunkrl.envs.humanoid_stones.physics import CONTROL, FULLPHYSICS, load_model
from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv
from chunkrl.runtime.build import policy_env_kwargs


class RawRollout:
    """One control step of ``model`` for N states by mujoco.rollout (the env's stepping rule, nothing else)."""

    def __init__(self, model, n, threads, chunk, nstate):
        self.model, self.n, self.chunk = model, n, chunk
        self.pool = threads if threads > 1 else 0
        self.roll = rollout.Rollout(nthread=self.pool)
        self.datas = [mujoco.MjData(model) for _ in range(max(self.pool, 1))]
        self.out = np.zeros((n, SUBSTEPS, nstate))
        self.sensordata = np.zeros((n, SUBSTEPS, model.nsensordata)) if model.nsensordata else None

    def step(self, state, warm, ctrl) -> float:
        t0 = time.perf_counter()
        self.roll.rollout([self.model] * self.n, self.datas, state, ctrl, control_spec=CONTROL, skip_checks=True,
                          nstep=SUBSTEPS, initial_warmstart=warm, state=self.out, sensordata=self.sensordata,
                          chunk_size=self.chunk)
        return time.perf_counter() - t0


class RawMjStep:
    """One control step of ``model`` for N MjData by mj_step from Python threads (loading untimed)."""

    def __init__(self, model, n, threads):
        self.model = model
        self.datas = [mujoco.MjData(model) for _ in range(n)]
        self.groups = [list(range(n))[k::threads] for k in range(threads)]
        self.pool = ThreadPoolExecutor(max(threads - 1, 1))

    def _group(self, group):
        for i in group:
            for _ in range(SUBSTEPS):
                mujoco.mj_step(self.model, self.datas[i])

    def step(self, state, warm, ctrl) -> float:
        for i, d in enumerate(self.datas):
            mujoco.mj_setState(self.model, d, state[i], FULLPHYSICS)
            mujoco.mj_setState(self.model, d, ctrl[i, 0], CONTROL)
            d.qacc_warmstart[:] = warm[i]
        t0 = time.perf_counter()
        pending = [self.pool.submit(self._group, g) for g in self.groups[1:]]
        self._group(self.groups[0])
        for f in pending:
            f.result()
        return time.perf_counter() - t0


def cpu_model() -> str:
    """The CPU's model name (Linux /proc/cpuinfo; elsewhere what platform says)."""
    from chunkrl.experts.allsteps_policy import cpuinfo_field

    return cpuinfo_field("model name") or platform.processor() or platform.machine()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=600, help="control steps per env")
    ap.add_argument("--block", type=int, default=10, help="control steps per env block and per raw replay block")
    ap.add_argument("--policy", help="SB3 .zip whose deterministic actions drive the bodies (untimed) instead of "
                                     "random torques: a policy falls far less often, so resets weigh less")
    ap.add_argument("--compare-slots", type=int, metavar="K",
                    help="also step, block by block, an env whose model has K stone bodies (40: one per stone, "
                         "the env before stone slots) on the same actions, and print env / that env")
    args = ap.parse_args()
    n, rng = args.envs, np.random.default_rng(0)
    # the observation the policy reads (a 65-value policy: the stone behind the target too)
    kw = policy_env_kwargs("humanoid", Path(args.policy)) if args.policy else {}
    venv = HumanoidStonesVecEnv(n, threads=args.threads, curriculum_level=5, **kw)  # driven by the policy
    back = HumanoidStonesVecEnv(n, threads=args.threads, curriculum_level=5, **kw)  # its actions, back to back
    other = None
    if args.compare_slots:
        other = HumanoidStonesVecEnv(n, threads=args.threads, curriculum_level=5, n_slots=args.compare_slots, **kw)
        other.reset()
    ph = venv.physics
    bare = load_model(body_xml(venv.body), sensors=False)  # the env's body and stone slots, none of its sensors
    nstate = ph.state.shape[1]
    assert mujoco.mj_stateSize(bare, FULLPHYSICS) == nstate and bare.nsensordata == 0
    policy = None
    if args.policy:
        import torch
        from stable_baselines3 import PPO

        # One torch thread, as the trainer collects (experts/ppo.py): with torch's default of one
        # thread per core, its OpenMP worker keeps spinning on the second core after each
        # predict and slows the env's next physics step (measured, 100 envs: ratio 0.63-0.64
        # against 0.79-0.81 with one thread; the raw replays run no policy in between).
        torch.set_num_threads(1)
        policy = PPO.load(args.policy, device="cpu")
    raws = {"rollout": RawRollout(bare, n, args.threads, ph.chunk, nstate),
            "mj_step": RawMjStep(bare, n, args.threads),
            "sensors": RawRollout(venv.model, n, args.threads, ph.chunk, nstate)}
    seconds = {k: 0.0 for k in ("env", "env_policy", *raws, "other")}
    venv.physics_seconds, back.physics_seconds, resets = 0.0, 0.0, 0
    obs = venv.reset()
    assert np.array_equal(back.reset(), obs)
    for block in range(0, args.steps, args.block):
        starts = []  # each step's pre-step states and controls, for the replays
        for t in range(block, min(block + args.block, args.steps)):
            if policy is not None:  # untimed: the policy's forward pass is not the env's cost
                a = np.clip(policy.predict(obs, deterministic=True)[0], -1, 1)
            else:  # small random torques keep the bodies in contact with the stones for a while
                a = rng.uniform(-0.2, 0.2, (n, bare.nu))
            ctrl = ph.control.copy()
            ctrl[:, :, :bare.nu] = a[:, None]
            starts.append((ph.state.copy(), ph.warmstart.copy(), ctrl))
            t0 = time.perf_counter()
            obs, _, dones, _ = venv.step(a)
            seconds["env_policy"] += time.perf_counter() - t0
            resets += int(dones.sum())
            starts[-1] += (ph.state.copy(), dones, a, obs.copy())
        for *_, a, obs_env in starts:  # the same env class on the block's actions, back to back
            t0 = time.perf_counter()
            obs_back = back.step(a)[0]
            seconds["env"] += time.perf_counter() - t0
            assert np.array_equal(obs_back, obs_env), "the back-to-back env left the policy-driven one's trajectory"
        if other is not None:  # the same steps in the other slot count: the same trajectories, bit for bit
            for *_, a, obs_env in starts:
                t0 = time.perf_counter()
                obs_other = other.step(a)[0]
                seconds["other"] += time.perf_counter() - t0
                assert np.array_equal(obs_other, obs_env), "the other slot count changed the trajectories"
        for k, raw in raws.items():  # the same steps back to back, from the env's own states
            for state, warm, ctrl, after, dones, *_ in starts:
                seconds[k] += raw.step(state.copy(), warm.copy(), ctrl)
                if k == "rollout":  # the replays reproduce the env's physics exactly (rows not reset)
                    assert np.array_equal(raw.out[~dones, -1], after[~dones]), "raw and env physics differ"
    rate = {k: args.steps * n / s for k, s in seconds.items() if s > 0}
    raw = max(rate["rollout"], rate["mj_step"])
    print(f"envs {n}, threads {args.threads}, {args.steps} control steps in blocks of {args.block}: raw physics rollout "
          f"{rate['rollout']:,.0f} / mj_step threads {rate['mj_step']:,.0f} control steps/s "
          f"({raw * SUBSTEPS:,.0f} physics steps/s at best); batched env {rate['env']:,.0f} control steps/s; "
          f"ratio {rate['env'] / raw:.2f} against the faster raw (goal >= 0.8)")
    print(f"  policy-driven env (its forward pass untimed between steps, as PPO collects): {rate['env_policy']:,.0f} "
          f"control steps/s, ratio {rate['env_policy'] / raw:.2f}")
    print(f"  against the env's own model (its task sensors included) rolled out bare, {rate['sensors']:,.0f} "
          f"control steps/s: ratio {rate['env'] / rate['sensors']:.2f}")
    print(f"  physics share of the batched env's step time: {back.physics_seconds / seconds['env']:.2f} back to back, "
          f"{venv.physics_seconds / seconds['env_policy']:.2f} policy-driven; "
          f"actions: {'policy ' + args.policy if args.policy else 'random'}, "
          f"one reset per {args.steps * n / max(resets, 1):.0f} env steps")
    print(f"  machine: {cpu_model()}, {os.cpu_count()} cores (speeds differ by CPU: compare ratios, not rates)")
    if other is not None:
        print(f"  env with {other.task.n_slots} stone bodies on the same steps: {rate['other']:,.0f} control steps/s; "
              f"env ({venv.task.n_slots} slots) / it: {rate['env'] / rate['other']:.2f}")


if __name__ == "__main__":
    main()
