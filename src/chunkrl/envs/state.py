"""Exact simulator save/restore for any gymnasium env (needed for multi-step expert labels).

An env (or one of its wrappers) may define ``get_state()``/``set_state(state)``; MuJoCo
envs are handled through ``mj_getState``; any other env falls back to a deep copy of its
unwrapped attributes. The TimeLimit wrapper's step counter travels with the state, so a
restored env truncates at the same step as the original.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

_SKIP_ATTRS = {"renderer", "screen", "clock", "viewer", "mujoco_renderer", "_viewers"}


@dataclass(frozen=True)
class EnvState:
    """An opaque, restorable snapshot: ``kind`` says which mechanism produced ``payload``."""

    kind: str
    payload: Any
    elapsed_steps: int | None


def _wrappers(env: gym.Env):
    while True:
        yield env
        if not isinstance(env, gym.Wrapper):
            return
        env = env.env


def _time_limit(env: gym.Env) -> gym.wrappers.TimeLimit | None:
    for w in _wrappers(env):
        if isinstance(w, gym.wrappers.TimeLimit):
            return w
    return None


def _own_state_holder(env: gym.Env):
    for w in _wrappers(env):
        if callable(getattr(type(w), "get_state", None)) and callable(getattr(type(w), "set_state", None)):
            return w
    return None


def get_state(env: gym.Env) -> EnvState:
    """Snapshot everything that determines ``env``'s future given the same actions."""
    limit = _time_limit(env)
    elapsed = None if limit is None else int(limit._elapsed_steps or 0)
    holder = _own_state_holder(env)
    if holder is not None:
        return EnvState("own", copy.deepcopy(holder.get_state()), elapsed)
    base = env.unwrapped
    if hasattr(base, "model") and hasattr(base, "data") and type(base.data).__module__.startswith("mujoco"):
        import mujoco

        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        buf = np.empty(mujoco.mj_stateSize(base.model, spec))
        mujoco.mj_getState(base.model, base.data, buf, spec)
        rng = copy.deepcopy(base.np_random.bit_generator.state)
        return EnvState("mujoco", (buf, rng), elapsed)
    attrs = {k: v for k, v in vars(base).items() if k not in _SKIP_ATTRS}
    return EnvState("copy", copy.deepcopy(attrs), elapsed)


def set_state(env: gym.Env, state: EnvState) -> None:
    """Restore a snapshot taken by :func:`get_state` on an env of the same kind."""
    if state.kind == "own":
        holder = _own_state_holder(env)
        if holder is None:
            raise ValueError("snapshot came from an env with get_state/set_state; this one has none")
        holder.set_state(copy.deepcopy(state.payload))
    elif state.kind == "mujoco":
        import mujoco

        base = env.unwrapped
        buf, rng = state.payload
        mujoco.mj_setState(base.model, base.data, buf, mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(base.model, base.data)
        base.np_random.bit_generator.state = copy.deepcopy(rng)
    elif state.kind == "copy":
        vars(env.unwrapped).update(copy.deepcopy(state.payload))
    else:
        raise ValueError(f"unknown snapshot kind {state.kind!r}")
    limit = _time_limit(env)
    if limit is not None and state.elapsed_steps is not None:
        limit._elapsed_steps = state.elapsed_steps
