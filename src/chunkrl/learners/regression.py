"""The chunk regression update shared by all learners: L(theta) = 1/N sum_i sum_j ||pi(s_i)_j - a*_ij||^2."""

from __future__ import annotations

import numpy as np
import torch

from chunkrl.data.chunks import ChunkBatch
from chunkrl.policies.chunk_policy import ChunkPolicy


class ChunkRegression:
    """Adam on the chunk loss (thesis §4.2, Alg. 1 line 22). ``update(batch) -> metrics``."""

    def __init__(self, policy: ChunkPolicy, lr: float, batch_size: int, epochs: int,
                 max_updates: int | None, rng: np.random.Generator):
        self.policy, self.batch_size, self.epochs, self.max_updates = policy, batch_size, epochs, max_updates
        self.opt = torch.optim.Adam(policy.parameters(), lr=lr)
        self.rng = rng

    def loss(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        # Sum over the H actions and action dims, mean over the N chunks (the thesis's L).
        return ((self.policy(obs) - actions) ** 2).sum(dim=(1, 2)).mean()

    def update(self, data: ChunkBatch) -> dict[str, float]:
        """``epochs`` passes over D in minibatches (capped at ``max_updates`` steps)."""
        if len(data) == 0:
            return {"loss": float("nan"), "updates": 0}
        self.policy.train()
        obs, act = torch.as_tensor(data.obs), torch.as_tensor(data.actions)
        n, updates, losses = len(data), 0, []
        for _ in range(self.epochs):
            perm = torch.as_tensor(self.rng.permutation(n))
            for i in range(0, n, self.batch_size):
                idx = perm[i:i + self.batch_size]
                loss = self.loss(obs[idx], act[idx])
                self.opt.zero_grad()
                loss.backward()
                self.policy.mask_frozen_grads()  # bootstrap: copied connections stay fixed
                self.opt.step()
                losses.append(float(loss.detach()))
                updates += 1
                if self.max_updates is not None and updates >= self.max_updates:
                    break
            if self.max_updates is not None and updates >= self.max_updates:
                break
        self.policy.eval()
        with torch.no_grad():
            full = float(self.loss(obs, act))
        return {"loss": full, "train_loss_last_epoch": float(np.mean(losses[-max(1, n // self.batch_size):])),
                "updates": updates}
