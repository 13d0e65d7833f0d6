"""ChunkPolicy pi^H (thesis §4.1): the expert's MLP with an H x d_a output, and its bootstrap.

``predict_chunk(obs (B, obs_dim)) -> (B, H, act_dim)``, clipped to the action bounds.
Bootstrapped initialisation (end of §4.2, Fig. 4.7): copy the expert's weights, add the
H-1 new action heads, and freeze the copied connections for the first iterations, so the
chunk's first action equals the expert's action before any training.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch import nn

from chunkrl.errors import ChunkRLError
from chunkrl.nets import load_state, open_weights, save_module


class ChunkPolicy(nn.Module):
    """MLP body (ReLU) + one linear head with H * act_dim outputs."""

    def __init__(self, obs_dim: int, act_dim: int, H: int, hidden: Sequence[int],
                 act_low: np.ndarray, act_high: np.ndarray):
        super().__init__()
        if H < 1:
            raise ChunkRLError(f"chunk size H must be >= 1, got {H}")
        self.obs_dim, self.act_dim, self.H, self.hidden = obs_dim, act_dim, H, tuple(hidden)
        layers: list[nn.Module] = []
        last = obs_dim
        for h in hidden:
            layers += [nn.Linear(last, h), nn.ReLU()]
            last = h
        self.body = nn.Sequential(*layers)
        self.head = nn.Linear(last, H * act_dim)
        self.register_buffer("act_low", torch.as_tensor(np.asarray(act_low, np.float32)).reshape(act_dim))
        self.register_buffer("act_high", torch.as_tensor(np.asarray(act_high, np.float32)).reshape(act_dim))
        self.frozen = False

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Raw (unclipped) chunk: (B, obs_dim) -> (B, H, act_dim)."""
        return self.head(self.body(obs)).view(-1, self.H, self.act_dim)

    @torch.no_grad()
    def predict_chunk(self, obs: np.ndarray) -> np.ndarray:
        """Clipped chunk as numpy: (B, obs_dim) -> (B, H, act_dim)."""
        x = torch.as_tensor(np.asarray(obs, np.float32)).reshape(-1, self.obs_dim)
        out = torch.maximum(torch.minimum(self(x), self.act_high), self.act_low)
        return out.numpy()

    # ---- bootstrap (Fig. 4.7) ---------------------------------------------------------
    @classmethod
    def bootstrapped(cls, actor: nn.Module, H: int, act_low, act_high) -> "ChunkPolicy":
        """A ChunkPolicy whose body and first head equal ``actor`` (Linear/ReLU stack)."""
        linears = [m for m in actor.modules() if isinstance(m, nn.Linear)]
        if not linears:
            raise ChunkRLError("expert actor has no linear layers to bootstrap from")
        hidden = [l.out_features for l in linears[:-1]]
        obs_dim, act_dim = linears[0].in_features, linears[-1].out_features
        pol = cls(obs_dim, act_dim, H, hidden, act_low, act_high)
        body_linears = [m for m in pol.body if isinstance(m, nn.Linear)]
        with torch.no_grad():
            for dst, src in zip(body_linears, linears[:-1]):
                dst.weight.copy_(src.weight)
                dst.bias.copy_(src.bias)
            # Head rows [0:act_dim] are the expert's action head; rows for steps 1..H-1 are new.
            pol.head.weight[:act_dim].copy_(linears[-1].weight)
            pol.head.bias[:act_dim].copy_(linears[-1].bias)
        pol.frozen = True
        return pol

    def mask_frozen_grads(self) -> None:
        """Zero the gradients of the copied connections while frozen (call after backward).

        With Adam, a parameter whose gradient has always been zero gets a zero step, so
        the copied weights stay exactly the expert's until unfrozen.
        """
        if not self.frozen:
            return
        for p in self.body.parameters():
            if p.grad is not None:
                p.grad.zero_()
        if self.head.weight.grad is not None:
            self.head.weight.grad[: self.act_dim].zero_()
            self.head.bias.grad[: self.act_dim].zero_()

    # ---- persistence ------------------------------------------------------------------
    def meta(self) -> dict:
        return {"obs_dim": self.obs_dim, "act_dim": self.act_dim, "H": self.H, "hidden": list(self.hidden),
                "act_low": self.act_low.tolist(), "act_high": self.act_high.tolist(), "kind": "chunk_policy"}

    def save(self, path: Path) -> None:
        save_module(self, Path(path), self.meta())

    @classmethod
    def load(cls, path: Path) -> "ChunkPolicy":
        path, meta = open_weights(path, "policy.safetensors", "chunk_policy", "chunk policy")
        pol = cls(meta["obs_dim"], meta["act_dim"], meta["H"], meta["hidden"], meta["act_low"], meta["act_high"])
        try:
            pol.load_state_dict(load_state(path))
        except RuntimeError:
            raise ChunkRLError(f"{path}: weights do not fit the stored architecture") from None
        pol.eval()
        return pol
