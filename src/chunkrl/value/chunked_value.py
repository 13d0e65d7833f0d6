"""Chunked value V_c (thesis §5.1, Eq. 5.1) and regret (Eq. 5.2).

    V_c^{pi^H}(s_t) = sum_{i=0}^{H-1} gamma^i r_{t+i} + gamma^H V_o(s_{t+H})      (5.1)
    R(s_t) = V_o(s_t) - V_c(s_t)                                                  (5.2)

Targets are sampled from states visited by pi^H's own roll-outs (so V_c sees the
student's state distribution, §5.1): at each visited state the simulator is saved, pi^H's
chunk is committed open-loop, the discounted rewards are summed and the expert's V_o
bootstraps the end; then the state is restored. One roll-out of H_max steps gives the
targets of every prefix h = 1..H_max at once (V_c^h, for the variable-length executor).
A termination inside the chunk ends the sum (no bootstrap); a time-limit truncation
bootstraps with V_o at the truncation state.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np
import torch

from chunkrl.envs.state import get_state, set_state
from chunkrl.errors import ChunkRLError
from chunkrl.nets import load_state, mlp, open_weights, save_module

ValueFn = Callable[[np.ndarray], np.ndarray]


def chunk_return_targets(env: gym.Env, chunk: np.ndarray, gamma: float, v_o: ValueFn) -> np.ndarray:
    """Eq. 5.1 for every prefix h = 1..len(chunk), from env's current state (restored after).

    chunk (H, act_dim) -> targets (H,): targets[h-1] = sum_{i<h} gamma^i r_i + gamma^h V_o(s_h).
    """
    snap = get_state(env)
    H = len(chunk)
    targets = np.empty(H)
    acc, disc = 0.0, 1.0
    _ended_at, end_value = None, 0.0
    for h in range(H):
        obs, r, term, trunc, _ = env.step(chunk[h])
        acc += disc * float(r)
        disc *= gamma
        if term or trunc:
            end_value = 0.0 if term else float(v_o(np.asarray(obs, np.float32)[None])[0])
            targets[h:] = acc + disc * end_value  # later prefixes cannot run past the episode
            break
        targets[h] = acc + disc * float(v_o(np.asarray(obs, np.float32)[None])[0])
    set_state(env, snap)
    return targets


@dataclass(frozen=True)
class ChunkedValueConfig:
    episodes: int = 30
    """pi^H roll-outs whose visited states get targets."""
    hidden: tuple[int, ...] = (256, 256)
    """A light critic-like MLP (thesis §6.3)."""
    epochs: int = 100
    lr: float = 1e-3
    batch_size: int = 256
    seed: int = 0

    def __post_init__(self):
        if self.episodes < 1 or self.epochs < 1:
            raise ChunkRLError("episodes and epochs must be >= 1")


def collect_targets(env: gym.Env, chunk_fn: Callable[[np.ndarray], np.ndarray], gamma: float, v_o: ValueFn,
                    episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """States visited by pi^H executed in fixed chunks, and their Eq. 5.1 targets (N, H)."""
    X, Y = [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        plan: list[np.ndarray] = []
        while True:
            obs = np.asarray(obs, np.float32)
            chunk = chunk_fn(obs[None])[0]
            X.append(obs)
            Y.append(chunk_return_targets(env, chunk, gamma, v_o))
            if not plan:
                plan = list(chunk)
            obs, _, term, trunc, _ = env.step(plan.pop(0))
            if term or trunc:
                break
    return np.array(X, np.float32), np.array(Y, np.float32)


class ChunkedValue:
    """V_c^h(s) for h = 1..H (one network, H outputs); ``value(obs) -> (B, H)``."""

    def __init__(self, net: torch.nn.Module, H: int, gamma: float, obs_dim: int, hidden):
        self.net, self.H, self.gamma, self.obs_dim, self.hidden = net, H, gamma, obs_dim, tuple(hidden)

    @torch.no_grad()
    def value(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, np.float32).reshape(-1, self.obs_dim)
        return self.net(torch.as_tensor(obs)).numpy()

    def save(self, out: Path) -> None:
        save_module(self.net, Path(out) / "chunked_value.safetensors",
                    {"kind": "chunked_value", "H": self.H, "gamma": self.gamma, "obs_dim": self.obs_dim,
                     "hidden": list(self.hidden)})

    @classmethod
    def load(cls, path: Path) -> "ChunkedValue":
        path, meta = open_weights(path, "chunked_value.safetensors", "chunked_value", "chunked value")
        net = mlp(meta["obs_dim"], meta["hidden"], meta["H"])
        net.load_state_dict(load_state(path))
        net.eval()
        return cls(net, meta["H"], meta["gamma"], meta["obs_dim"], meta["hidden"])


def fit_chunked_value(X: np.ndarray, Y: np.ndarray, gamma: float, cfg: ChunkedValueConfig) -> tuple[ChunkedValue, dict]:
    """Regress V_c^h on the Eq. 5.1 targets; returns the value and fit metrics (held-out MSE)."""
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    n, H = Y.shape
    perm = rng.permutation(n)
    n_val = max(1, n // 10)
    val, tr = perm[:n_val], perm[n_val:]
    # Standardise targets for the fit; the scale is folded back into the last layer.
    # Inputs are standardised too; both scalings are folded into the first and last layers.
    mu, sd = float(Y[tr].mean()), float(Y[tr].std() + 1e-6)
    x_mu, x_sd = X[tr].mean(0), X[tr].std(0) + 1e-6
    net = mlp(X.shape[1], cfg.hidden, H)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    xt, yt = torch.as_tensor((X - x_mu) / x_sd), torch.as_tensor((Y - mu) / sd)
    for _ in range(cfg.epochs):
        order = torch.as_tensor(rng.permutation(tr))
        for i in range(0, len(order), cfg.batch_size):
            idx = order[i:i + cfg.batch_size]
            loss = ((net(xt[idx]) - yt[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        last, first = net[-1], net[0]
        last.weight.mul_(sd)
        last.bias.mul_(sd).add_(mu)
        w = first.weight / torch.as_tensor(x_sd, dtype=torch.float32)[None, :]
        first.bias.sub_(w @ torch.as_tensor(x_mu, dtype=torch.float32))
        first.weight.copy_(w)
        pred = net(torch.as_tensor(X)).numpy()
    net.eval()
    metrics = {"samples": int(n), "val_mse": float(((pred[val] - Y[val]) ** 2).mean()),
               "train_mse": float(((pred[tr] - Y[tr]) ** 2).mean()), "target_std": float(Y.std())}
    return ChunkedValue(net, H, gamma, X.shape[1], cfg.hidden), metrics


def regret(v_o: np.ndarray, v_c: np.ndarray) -> np.ndarray:
    """Eq. 5.2: R = V_o - V_c (broadcast over the prefix axis of V_c^h)."""
    v_o = np.asarray(v_o)
    v_c = np.asarray(v_c)
    return (v_o[..., None] if v_c.ndim > v_o.ndim else v_o) - v_c
