"""Chunk datasets: the sliding window of Eq. 4.2, contiguous-expert-chunk filtering, buffer B.

Data contract: a :class:`ChunkBatch` holds ``obs (N, obs_dim)`` and ``actions (N, H,
act_dim)``: the state a chunk starts from and the H expert actions that follow it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ChunkBatch:
    obs: np.ndarray
    """(N, obs_dim) float32: the chunk's starting state s_i."""
    actions: np.ndarray
    """(N, H, act_dim) float32: expert actions a*_i .. a*_{i+H-1}."""

    def __post_init__(self):
        if self.obs.ndim != 2 or self.actions.ndim != 3 or len(self.obs) != len(self.actions):
            raise ValueError(f"ChunkBatch wants obs (N, d) and actions (N, H, a); got {self.obs.shape}, {self.actions.shape}")

    @property
    def H(self) -> int:
        return self.actions.shape[1]

    def __len__(self) -> int:
        return len(self.obs)

    @classmethod
    def empty(cls, obs_dim: int, H: int, act_dim: int) -> "ChunkBatch":
        return cls(np.zeros((0, obs_dim), np.float32), np.zeros((0, H, act_dim), np.float32))

    @classmethod
    def concat(cls, batches: list["ChunkBatch"]) -> "ChunkBatch":
        return cls(np.concatenate([b.obs for b in batches]).astype(np.float32),
                   np.concatenate([b.actions for b in batches]).astype(np.float32))


def contiguous_chunks(obs: np.ndarray, labels: np.ndarray, is_expert: np.ndarray, H: int) -> ChunkBatch:
    """Every window i of one episode segment whose H steps are all expert-labelled (Alg. 1, line 20).

    obs (T, d), labels (T, a), is_expert (T,) bool -> chunks (s_i, labels[i:i+H]).
    """
    T = len(obs)
    if not (len(labels) == len(is_expert) == T):
        raise ValueError("obs, labels and is_expert must have the same length")
    if T < H:
        return ChunkBatch.empty(obs.shape[1], H, labels.shape[1])
    flags = np.asarray(is_expert, dtype=np.int64)
    # run[i] = number of expert steps in [i, i+H): all-expert windows have run == H.
    csum = np.concatenate([[0], np.cumsum(flags)])
    run = csum[H:] - csum[:-H]
    starts = np.nonzero(run == H)[0]
    idx = starts[:, None] + np.arange(H)[None, :]
    return ChunkBatch(obs[starts].astype(np.float32), labels[idx].astype(np.float32))


def sliding_window(obs: np.ndarray, labels: np.ndarray, H: int) -> ChunkBatch:
    """Eq. 4.2: all T-H+1 windows (s_i, a*_i..a*_{i+H-1}) of one expert episode segment."""
    return contiguous_chunks(obs, labels, np.ones(len(obs), bool), H)


class ChunkBuffer:
    """Dataset D with bound B: D <- {D + T_i}[-B:] keeps the B most recent chunks (Alg. 1, line 21)."""

    def __init__(self, capacity: int):
        if capacity < 1:
            raise ValueError(f"buffer size B must be >= 1, got {capacity}")
        self.capacity = capacity
        self.data: ChunkBatch | None = None

    def add(self, batch: ChunkBatch) -> None:
        if len(batch) == 0:
            return
        merged = batch if self.data is None else ChunkBatch.concat([self.data, batch])
        self.data = ChunkBatch(merged.obs[-self.capacity:], merged.actions[-self.capacity:])

    def __len__(self) -> int:
        return 0 if self.data is None else len(self.data)
