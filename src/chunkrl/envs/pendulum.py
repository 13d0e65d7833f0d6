"""Pendulum swing-up (thesis §6.1): gymnasium's Pendulum-v1 with reward terms and state access.

The dynamics, reward and 200-step limit are gymnasium's own; this wrapper only reports the
three cost terms of Pendulum-v1's reward in ``info["reward_terms"]`` (their sum is the
reward) and exposes the exact simulator state for save/restore.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control.pendulum import PendulumEnv, angle_normalize


class PendulumTerms(gym.Wrapper):
    """Adds Pendulum-v1's reward terms (angle, velocity, torque) to ``info``."""

    def step(self, action):
        base: PendulumEnv = self.env.unwrapped
        th, thdot = base.state
        u = float(np.clip(np.asarray(action).reshape(-1)[0], -base.max_torque, base.max_torque))
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info["reward_terms"] = {
            "angle": -float(angle_normalize(th) ** 2),
            "velocity": -0.1 * float(thdot) ** 2,
            "torque": -0.001 * u**2,
        }
        return obs, reward, terminated, truncated, info

    def get_state(self) -> dict[str, Any]:
        base: PendulumEnv = self.env.unwrapped
        return {"state": np.array(base.state, dtype=np.float64), "last_u": base.last_u}

    def set_state(self, state: dict[str, Any]) -> None:
        base: PendulumEnv = self.env.unwrapped
        base.state = np.array(state["state"], dtype=np.float64)
        base.last_u = state["last_u"]


def make_pendulum(render_mode: str | None = None) -> gym.Env:
    """Pendulum-v1 (200 steps, 20 Hz) with the reward-terms wrapper."""
    return PendulumTerms(gym.make("Pendulum-v1", render_mode=render_mode))
