"""Fit V_o for an expert that has none, from its own roll-outs (Monte Carlo returns).

Returns are discounted with the configured gamma. A time-limit truncation would cut the
Monte-Carlo sum short, so truncated tails are bootstrapped with the previous round's fit
(two rounds), while true terminations end the sum.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from chunkrl.experts.expert import Expert
from chunkrl.nets import load_state, mlp, read_meta, save_module


@dataclass(frozen=True)
class ValueFitConfig:
    gamma: float = 0.99
    """Discount of the fitted V_o (and so of Eq. 5.1 later)."""
    episodes: int = 50
    """Expert roll-outs to fit on."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden widths of the value MLP."""
    epochs: int = 200
    lr: float = 1e-3
    batch_size: int = 256
    rounds: int = 2
    """Fitting rounds; round k bootstraps truncated tails with round k-1's fit."""

    def __post_init__(self):
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        if self.episodes < 1 or self.rounds < 1:
            raise ValueError("episodes and rounds must be >= 1")


def rollout_expert(expert: Expert, env: gym.Env, episodes: int, seed: int):
    """Deterministic expert roll-outs: lists of (obs (T, d), rewards (T,), last_obs, truncated)."""
    out = []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        obs_list, rew = [], []
        while True:
            a = expert.act(obs[None])[0]
            obs_list.append(obs)
            obs, r, term, trunc, _ = env.step(a)
            rew.append(r)
            if term or trunc:
                break
        out.append((np.array(obs_list, np.float32), np.array(rew, np.float64), obs, bool(trunc and not term)))
    return out


def discounted_returns(rewards: np.ndarray, gamma: float, tail: float = 0.0) -> np.ndarray:
    """G_t = sum_k gamma^k r_{t+k} + gamma^(T-t) * tail."""
    g = np.empty(len(rewards))
    acc = tail
    for t in range(len(rewards) - 1, -1, -1):
        acc = rewards[t] + gamma * acc
        g[t] = acc
    return g


def _regress(net: nn.Module, x: np.ndarray, y: np.ndarray, cfg: ValueFitConfig, rng: np.random.Generator) -> None:
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    xt, yt = torch.as_tensor(x), torch.as_tensor(y, dtype=torch.float32)
    n = len(x)
    for _ in range(cfg.epochs):
        perm = rng.permutation(n)
        for i in range(0, n, cfg.batch_size):
            idx = torch.as_tensor(perm[i:i + cfg.batch_size])
            loss = ((net(xt[idx]).squeeze(-1) - yt[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()


def fit_value(expert: Expert, env: gym.Env, cfg: ValueFitConfig, rng: np.random.Generator) -> nn.Module:
    """Fit V_o by regression on discounted Monte Carlo returns of the expert's roll-outs."""
    torch.manual_seed(int(rng.integers(0, 2**31)))
    trajs = rollout_expert(expert, env, cfg.episodes, seed=int(rng.integers(0, 2**31)))
    net = mlp(expert.obs_dim, cfg.hidden, 1)
    x = np.concatenate([t[0] for t in trajs])
    for round_ in range(cfg.rounds):
        ys = []
        for obs, rew, last, truncated in trajs:
            tail = 0.0
            if truncated and round_ > 0:
                with torch.no_grad():
                    tail = float(net(torch.as_tensor(last[None], dtype=torch.float32)))
            ys.append(discounted_returns(rew, cfg.gamma, tail))
        _regress(net, x, np.concatenate(ys).astype(np.float32), cfg, rng)
    net.eval()
    return net


def save_value(net: nn.Module, out_dir: Path, obs_dim: int, cfg: ValueFitConfig) -> None:
    save_module(net, Path(out_dir) / "value.safetensors",
                {"obs_dim": obs_dim, "hidden": list(cfg.hidden), "gamma": cfg.gamma})


def load_value(out_dir: Path) -> tuple[nn.Module, float]:
    """The fitted V_o network of ``out_dir/value.safetensors`` and the discount it was fitted with."""
    path = Path(out_dir) / "value.safetensors"
    meta = read_meta(path)
    net = mlp(int(meta["obs_dim"]), meta["hidden"], 1)
    net.load_state_dict(load_state(path))
    net.eval()
    return net, float(meta["gamma"])
