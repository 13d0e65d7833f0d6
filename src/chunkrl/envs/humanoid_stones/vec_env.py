"""Batched humanoid stepping stones: N MjData sharing one MjModel, physics on a thread pool.

MuJoCo releases the GIL inside ``mj_step``, so worker threads step disjoint groups of
envs in parallel; observations and rewards are then computed for all envs at once by
the vectorised task (``task.py``), the same code the single env runs with N = 1. The
class is an SB3 ``VecEnv`` (auto-reset, ``terminal_observation`` in ``info``), so PPO and
the learners use it unchanged. ``benchmarks/humanoid_vec_env.py`` measures it against
bare ``mj_step`` on the same threads.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import gymnasium as gym
import mujoco
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from chunkrl.envs.humanoid_stones.env import XML, HumanoidStonesEnv, step_outputs
from chunkrl.envs.humanoid_stones.task import SUBSTEPS, TERMS, StonesTask


def _physics(model: mujoco.MjModel, datas) -> None:
    for d in datas:
        for _ in range(SUBSTEPS):
            mujoco.mj_step(model, d)


class HumanoidStonesVecEnv(VecEnv):
    def __init__(self, num_envs: int, seed: int = 0, curriculum_level: int = 0, threads: int = 2,
                 stall_steps: int | None = None):
        if num_envs < 1 or threads < 1:
            raise ValueError("num_envs and threads must be >= 1")
        self.model = mujoco.MjModel.from_xml_path(str(XML))
        self.datas = [mujoco.MjData(self.model) for _ in range(num_envs)]
        self.task = StonesTask(self.model, num_envs, curriculum_level, stall_steps)
        spaces = HumanoidStonesEnv(model=self.model)
        self.render_mode = None
        super().__init__(num_envs, spaces.observation_space, spaces.action_space)
        self._groups = [self.datas[i::threads] for i in range(threads)]
        self._pool = ThreadPoolExecutor(threads - 1) if threads > 1 else None
        self._actions = np.zeros((num_envs, self.model.nu))
        self._next_seed = [seed + i * 1_000_003 for i in range(num_envs)]
        self._rngs: list[np.random.Generator | None] = [None] * num_envs
        self.physics_seconds = 0.0
        """Wall time spent inside the physics thread pool (the rest of step() is Python)."""

    def _reset_one(self, i: int) -> None:
        # Same seeding as HumanoidStonesEnv.reset(seed=...): gymnasium's np_random.
        self._rngs[i], _ = gym.utils.seeding.np_random(self._next_seed[i])
        self._next_seed[i] += 1
        self.task.reset_one(i, self.datas[i], self._rngs[i])

    def reset(self) -> np.ndarray:
        for i in range(self.num_envs):
            self._reset_one(i)
        return self.task.observe(self.task.read(self.datas))

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.clip(np.asarray(actions, np.float64).reshape(self.num_envs, -1), -1.0, 1.0)

    def step_wait(self):
        for d, a in zip(self.datas, self._actions):
            d.ctrl[:] = a
        t0 = time.perf_counter()
        if self._pool is None:
            _physics(self.model, self.datas)
        else:
            # The calling thread steps the first group itself instead of idling on the pool
            # (16 envs, idle machine: ratio 0.57 -> see benchmarks/humanoid_vec_env.py).
            pending = [self._pool.submit(_physics, self.model, g) for g in self._groups[1:]]
            _physics(self.model, self._groups[0])
            for f in pending:
                f.result()
        self.physics_seconds += time.perf_counter() - t0  # read by benchmarks/humanoid_vec_env.py
        self.task.steps += 1
        obs, reward, terms, fell, truncated, finite, _ = step_outputs(self.task, self.datas, self._actions)
        dones = fell | truncated
        infos = []
        for i in range(self.num_envs):
            info = {"reward_terms": {k: float(terms[k][i]) for k in TERMS},
                    "stones_reached": int(self.task.target[i]) - 1}
            if dones[i]:
                info["terminal_observation"] = obs[i].copy()
                info["TimeLimit.truncated"] = bool(truncated[i] and not fell[i])
                self._reset_one(i)
            infos.append(info)
        if dones.any():  # first observations of the new episodes, for the reset rows only
            rows = np.flatnonzero(dones)
            datas = [self.datas[i] for i in rows]
            obs[rows] = self.task.observe(self.task.read(datas, rows), rows)
        return obs, reward.astype(np.float32), dones, infos

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()

    # ---- VecEnv plumbing -------------------------------------------------------------------
    def _targets(self, indices):
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)

    def get_attr(self, attr_name, indices=None):
        if attr_name == "curriculum_level":
            return [int(self.task.level[i]) for i in self._targets(indices)]
        raise AttributeError(f"HumanoidStonesVecEnv has no per-env attribute {attr_name!r}")

    def set_attr(self, attr_name, value, indices=None):
        if attr_name != "curriculum_level":
            raise AttributeError(f"cannot set {attr_name!r} on HumanoidStonesVecEnv")
        self.task.level[self._targets(indices)] = int(value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        raise AttributeError("HumanoidStonesVecEnv has no per-env methods")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._targets(indices)]

    def seed(self, seed=None):
        if seed is not None:
            self._next_seed = [seed + i * 1_000_003 for i in range(self.num_envs)]
        return [None] * self.num_envs

    def get_images(self):
        return [None] * self.num_envs
