"""Left-right mirror maps of a task's observations and actions (for the mirror-symmetry loss,
experts/mirror_ppo.py). The humanoid's are derived from its model (humanoid_stones/mirror.py)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chunkrl.errors import ChunkRLError


@dataclass(frozen=True)
class Mirror:
    """``x'[..., i] = sign[i] * x[..., perm[i]]`` for observations and for actions (an involution)."""

    obs_perm: np.ndarray
    obs_sign: np.ndarray
    act_perm: np.ndarray
    act_sign: np.ndarray

    def obs(self, x):
        """Mirrored observations (..., OBS_DIM): numpy arrays or torch tensors."""
        return x[..., self.obs_perm] * _like(self.obs_sign, x)

    def act(self, a):
        """Mirrored actions (..., nu): numpy arrays or torch tensors."""
        return a[..., self.act_perm] * _like(self.act_sign, a)


def _like(sign: np.ndarray, x):
    if isinstance(x, np.ndarray):
        return sign.astype(x.dtype)
    import torch

    return torch.as_tensor(sign, dtype=x.dtype, device=x.device)


def task_mirror(task: str, observe_behind: bool = False) -> Mirror:
    """The mirror maps of a task chunkrl ships that has a left-right (or sign) symmetry
    (``observe_behind``: the humanoid's 65-value observation)."""
    if task == "humanoid":
        from chunkrl.envs.humanoid_stones.env import XML, load_model
        from chunkrl.envs.humanoid_stones.mirror import humanoid_mirror

        return humanoid_mirror(load_model(XML), observe_behind)
    if task == "pendulum":  # theta -> -theta: obs (cos, sin, thetadot) -> (cos, -sin, -thetadot), torque -> -torque
        return Mirror(np.arange(3), np.array([1.0, -1.0, -1.0]), np.arange(1), np.array([-1.0]))
    raise ChunkRLError(f"no mirror maps for task {task!r} (known: humanoid, pendulum)")
