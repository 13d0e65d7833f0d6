"""What the humanoid diagnostic scripts share (``scripts/stone_hazard.py``, ``scripts/climb_torques.py``):
an expert with the batched env that gives it the observation it was trained on, and their options.

Both scripts roll many deterministic episodes in one ``HumanoidStonesVecEnv`` and count events per
stone; the rollout itself is theirs (each records something different)."""

from __future__ import annotations

import argparse

import numpy as np
import torch
from stable_baselines3 import PPO

from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv


def add_rollout_args(p: argparse.ArgumentParser, json_help: str) -> None:
    """The options every diagnostic takes: the policy, the level and the batch to roll."""
    p.add_argument("--policy", required=True, help="SB3 .zip of a humanoid expert")
    p.add_argument("--level", type=int, default=5, help="curriculum level 0..5 (default: the hardest)")
    p.add_argument("--envs", type=int, default=50, help="episodes run side by side")
    p.add_argument("--steps", type=int, default=4000, help="control steps of the whole batch")
    p.add_argument("--seed", type=int, default=999)
    p.add_argument("--json", help=json_help)


def expert_batch(policy: str, level: int, envs: int, seed: int) -> tuple[PPO, HumanoidStonesVecEnv]:
    """The PPO expert at ``policy`` and ``envs`` batched humanoids at ``level`` observing what it
    observes (65 values: the stone behind the target too), with the body its run trained
    (runtime/build.py ``policy_env_kwargs``; no run config: the default body)."""
    from pathlib import Path

    from chunkrl.runtime.build import policy_env_kwargs

    model = PPO.load(policy, device="cpu")
    env = HumanoidStonesVecEnv(envs, seed=seed, curriculum_level=level, **policy_env_kwargs("humanoid", Path(policy)))
    return model, env


def take_row(env: HumanoidStonesVecEnv, i: int) -> tuple[dict, dict]:
    """A copy of row ``i`` of the batch: physics (state, controls, solver guess, sensors) and task
    (layout, target, counters), as ``visited.py`` keeps its starts."""
    return env.physics.get_row(i), env.task.get_row(i)


def put_row(env: HumanoidStonesVecEnv, i: int, snap: tuple[dict, dict]) -> None:
    """Row ``i`` := a snapshot from :func:`take_row` (of this batch or another of the same body)."""
    physics, task = snap  # set_row assigns into the batch's arrays: the row gets copies, the snapshot stays
    env.physics.set_row(i, physics)
    env.task.set_row(i, task)


def slowed(env: HumanoidStonesVecEnv, snap: tuple[dict, dict], k: float) -> tuple[dict, dict]:
    """A :func:`take_row` snapshot with every velocity times ``k`` (the snapshot itself where ``k`` is 1): the same
    pose, slowed down (session 53's speed curriculum and replays)."""
    if k == 1.0:
        return snap
    physics, task = snap
    state = physics["state"].copy()
    state[env.physics._qvel] *= k
    return {**physics, "state": state}, task


def mean_action(model: PPO, obs: np.ndarray) -> np.ndarray:
    """The PPO policy's deterministic (mean) action for a batch of observations: (B, obs_dim) -> (B, act_dim)."""
    with torch.no_grad():
        mu, _ = model.predict(obs, deterministic=True)
    return mu


def values(model: PPO, obs: np.ndarray) -> np.ndarray:
    """The PPO critic's V_o for a batch of observations: (B, obs_dim) -> (B,)."""
    with torch.no_grad():
        return model.policy.predict_values(torch.as_tensor(obs, dtype=torch.float32)).numpy().ravel()
