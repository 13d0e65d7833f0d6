"""Batched humanoid stepping stones: N envs sharing one MjModel, physics on a thread pool.

MuJoCo releases the GIL inside ``mj_step``, so worker threads step disjoint groups of
envs in parallel; observations and rewards are then computed in the calling thread. The
class is an SB3 ``VecEnv`` (auto-reset, ``terminal_observation`` in ``info``), so PPO
and the learners use it unchanged. ``benchmarks/humanoid_vec_env.py`` measures it
against bare ``mj_step`` on the same threads.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Any, Sequence

import mujoco
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from chunkrl.envs.humanoid_stones.env import SUBSTEPS, XML, HumanoidStonesEnv


def _physics(envs: Sequence[HumanoidStonesEnv]) -> None:
    for env in envs:
        for _ in range(SUBSTEPS):
            mujoco.mj_step(env.model, env.data)


class HumanoidStonesVecEnv(VecEnv):
    def __init__(self, num_envs: int, seed: int = 0, curriculum_level: int = 0, threads: int = 2):
        if num_envs < 1 or threads < 1:
            raise ValueError("num_envs and threads must be >= 1")
        model = mujoco.MjModel.from_xml_path(str(XML))
        self.envs = [HumanoidStonesEnv(curriculum_level, model=model) for _ in range(num_envs)]
        super().__init__(num_envs, self.envs[0].observation_space, self.envs[0].action_space)
        self._groups = [self.envs[i::threads] for i in range(threads)]
        self._pool = ThreadPoolExecutor(threads) if threads > 1 else None
        self._seed = seed
        self._actions = np.zeros((num_envs, model.nu))
        self._episode = [(0.0, 0) for _ in range(num_envs)]
        self._next_seed = [seed + i * 1_000_003 for i in range(num_envs)]

    def _reset_one(self, i: int) -> np.ndarray:
        obs, _ = self.envs[i].reset(seed=self._next_seed[i])
        self._next_seed[i] += 1
        self._episode[i] = (0.0, 0)
        return obs

    def reset(self) -> np.ndarray:
        return np.stack([self._reset_one(i) for i in range(self.num_envs)])

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.clip(np.asarray(actions, np.float64).reshape(self.num_envs, -1), -1.0, 1.0)

    def step_wait(self):
        for env, a in zip(self.envs, self._actions):
            env.data.ctrl[:] = a
        if self._pool is None:
            _physics(self.envs)
        else:
            list(self._pool.map(_physics, self._groups))
        obs = np.empty((self.num_envs,) + self.observation_space.shape, np.float32)
        rews = np.empty(self.num_envs, np.float32)
        dones = np.zeros(self.num_envs, bool)
        infos: list[dict[str, Any]] = []
        for i, env in enumerate(self.envs):
            env._steps += 1
            o, r, term, trunc, info = env._after_physics(self._actions[i])
            ret, length = self._episode[i]
            self._episode[i] = (ret + r, length + 1)
            if term or trunc:
                info = dict(info)
                info["terminal_observation"] = o
                info["TimeLimit.truncated"] = bool(trunc and not term)
                o = self._reset_one(i)
                dones[i] = True
            obs[i], rews[i] = o, r
            infos.append(info)
        return obs, rews, dones, infos

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()

    # ---- VecEnv plumbing -------------------------------------------------------------------
    def _targets(self, indices):
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else indices

    def get_attr(self, attr_name, indices=None):
        return [getattr(self.envs[i], attr_name) for i in self._targets(indices)]

    def set_attr(self, attr_name, value, indices=None):
        for i in self._targets(indices):
            setattr(self.envs[i], attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [getattr(self.envs[i], method_name)(*args, **kwargs) for i in self._targets(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._targets(indices)]

    def seed(self, seed=None):
        if seed is not None:
            self._next_seed = [seed + i * 1_000_003 for i in range(self.num_envs)]
        return [None] * self.num_envs

    def get_images(self):
        return [None] * self.num_envs
