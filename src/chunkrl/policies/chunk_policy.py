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


ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "softsign": nn.Softsign, "tanh": nn.Tanh}
SQUASHES = ("none", "tanh")


class ChunkPolicy(nn.Module):
    """MLP body + one linear head with H * act_dim outputs, squashed like the expert's mean.

    ``activations`` (one per hidden layer, default ReLU) and ``squash`` (tanh on each
    output, as the ALLSTEPS actor's bounded mean, or none) follow the expert the policy is
    bootstrapped from: a ReLU copy of a softsign expert does not act like it (the humanoid
    expert's first action was 1.19 off in a [-1, 1] box before this was kept).
    """

    def __init__(self, obs_dim: int, act_dim: int, H: int, hidden: Sequence[int],
                 act_low: np.ndarray, act_high: np.ndarray, activations: Sequence[str] | None = None,
                 squash: str = "none"):
        super().__init__()
        if H < 1:
            raise ChunkRLError(f"chunk size H must be >= 1, got {H}")
        activations = tuple(activations) if activations is not None else ("relu",) * len(hidden)
        if len(activations) != len(hidden) or not set(activations) <= set(ACTIVATIONS):
            raise ChunkRLError(f"activations must be one of {sorted(ACTIVATIONS)} per hidden layer, got {activations}")
        if squash not in SQUASHES:
            raise ChunkRLError(f"squash must be one of {SQUASHES}, got {squash!r}")
        self.obs_dim, self.act_dim, self.H, self.hidden = obs_dim, act_dim, H, tuple(hidden)
        self.activations, self.squash = activations, squash
        layers: list[nn.Module] = []
        last = obs_dim
        for h, act in zip(hidden, activations):
            layers += [nn.Linear(last, h), ACTIVATIONS[act]()]
            last = h
        self.body = nn.Sequential(*layers)
        self.head = nn.Linear(last, H * act_dim)
        self.register_buffer("act_low", torch.as_tensor(np.asarray(act_low, np.float32)).reshape(act_dim))
        self.register_buffer("act_high", torch.as_tensor(np.asarray(act_high, np.float32)).reshape(act_dim))
        self.frozen = False

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Raw (unclipped) chunk: (B, obs_dim) -> (B, H, act_dim)."""
        out = self.head(self.body(obs)).view(-1, self.H, self.act_dim)
        return torch.tanh(out) if self.squash == "tanh" else out

    @torch.no_grad()
    def predict_chunk(self, obs: np.ndarray) -> np.ndarray:
        """Clipped chunk as numpy: (B, obs_dim) -> (B, H, act_dim)."""
        x = torch.as_tensor(np.asarray(obs, np.float32)).reshape(-1, self.obs_dim)
        out = torch.maximum(torch.minimum(self(x), self.act_high), self.act_low)
        return out.numpy()

    # ---- bootstrap (Fig. 4.7) ---------------------------------------------------------
    @classmethod
    def bootstrapped(cls, actor: nn.Module, H: int, act_low, act_high) -> "ChunkPolicy":
        """A ChunkPolicy whose body and first head equal ``actor`` (a Linear/activation stack)."""
        linears, activations, squash = actor_architecture(actor)
        hidden = [l.out_features for l in linears[:-1]]
        obs_dim, act_dim = linears[0].in_features, linears[-1].out_features
        pol = cls(obs_dim, act_dim, H, hidden, act_low, act_high, activations, squash)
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
                "activations": list(self.activations), "squash": self.squash,
                "act_low": self.act_low.tolist(), "act_high": self.act_high.tolist(), "kind": "chunk_policy"}

    def save(self, path: Path) -> None:
        save_module(self, Path(path), self.meta())

    @classmethod
    def load(cls, path: Path) -> "ChunkPolicy":
        path, meta = open_weights(path, "policy.safetensors", "chunk_policy", "chunk policy")
        # Policies saved before activations were recorded are ReLU, unsquashed.
        pol = cls(meta["obs_dim"], meta["act_dim"], meta["H"], meta["hidden"], meta["act_low"], meta["act_high"],
                  meta.get("activations"), meta.get("squash", "none"))
        try:
            pol.load_state_dict(load_state(path))
        except RuntimeError:
            raise ChunkRLError(f"{path}: weights do not fit the stored architecture") from None
        pol.eval()
        return pol


def actor_architecture(actor: nn.Module) -> tuple[list[nn.Linear], tuple[str, ...], str]:
    """(linears, hidden activations, output squash) of a Linear/activation stack, nested
    Sequentials flattened: SB3's policy_net + action_net, or the ALLSTEPS actor with its
    Sequential(Linear, Tanh) head. Anything else cannot be copied faithfully: an error."""
    names = {cls: name for name, cls in ACTIVATIONS.items()}
    leaves = [m for m in actor.modules() if not list(m.children()) and not isinstance(m, nn.Identity)]
    linears, acts = [], []
    for m in leaves:
        if isinstance(m, nn.Linear):
            if len(acts) < len(linears):
                raise ChunkRLError("cannot bootstrap: two linear layers without an activation between them")
            linears.append(m)
        elif type(m) in names and len(acts) < len(linears):
            acts.append(names[type(m)])
        else:
            raise ChunkRLError(f"cannot bootstrap from an actor with a {type(m).__name__} layer here; pass --no-bootstrap")
    if not linears:
        raise ChunkRLError("expert actor has no linear layers to bootstrap from")
    squash = "none"
    if len(acts) == len(linears):  # an activation after the output layer
        if acts[-1] not in SQUASHES:
            raise ChunkRLError(f"cannot bootstrap: the actor's output goes through {acts[-1]}; pass --no-bootstrap")
        squash = acts.pop()
    return linears, tuple(acts), squash
