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

Beyond the thesis, ``target="paired_regret"`` fits the regret itself. From the same saved
state (simulator *and* its RNG, so both see the same disturbances: common random numbers)
the expert is also run closed-loop for H steps, and the target is

    D^h(s) = [sum_{i<h} gamma^i r^o_i + gamma^h V_o(s^o_h)] - [the same for pi^H's chunk]

so the expert's bootstrap error (V_o(s) != E[r + gamma V_o(s')] for a fitted critic) and the
disturbance noise cancel in the difference instead of landing in R = V_o - V_c. On PointMass,
where a 4-step chunk's true regret is a few units against V_o ~ 150, those two errors were
larger than the regret itself (see the issue-4 note).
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


def _prefix_returns(env: gym.Env, obs: np.ndarray, act: Callable[[int, np.ndarray], np.ndarray], H: int,
                    gamma: float, v_o: ValueFn) -> np.ndarray:
    """Eq. 5.1's sum for every prefix h = 1..H of the actions ``act(i, obs_i)``, from env's
    current state (restored after). targets[h-1] = sum_{i<h} gamma^i r_i + gamma^h V_o(s_h)."""
    snap = get_state(env)
    targets = np.empty(H)
    acc, disc = 0.0, 1.0
    for h in range(H):
        obs, r, term, trunc, _ = env.step(act(h, obs))
        acc += disc * float(r)
        disc *= gamma
        if term or trunc:
            end_value = 0.0 if term else float(v_o(np.asarray(obs, np.float32)[None])[0])
            targets[h:] = acc + disc * end_value  # later prefixes cannot run past the episode
            break
        targets[h] = acc + disc * float(v_o(np.asarray(obs, np.float32)[None])[0])
    set_state(env, snap)
    return targets


def chunk_return_targets(env: gym.Env, chunk: np.ndarray, gamma: float, v_o: ValueFn) -> np.ndarray:
    """Eq. 5.1 for every prefix h = 1..len(chunk), from env's current state (restored after).

    chunk (H, act_dim) -> targets (H,): targets[h-1] = sum_{i<h} gamma^i r_i + gamma^h V_o(s_h).
    """
    return _prefix_returns(env, None, lambda i, _: chunk[i], len(chunk), gamma, v_o)


def expert_return_targets(env: gym.Env, obs: np.ndarray, expert_act: Callable[[np.ndarray], np.ndarray], H: int,
                          gamma: float, v_o: ValueFn) -> np.ndarray:
    """The same H-step sums for the expert run closed-loop from ``obs`` (env's current state)."""
    return _prefix_returns(env, obs, lambda _, o: expert_act(np.asarray(o, np.float32)[None])[0], H, gamma, v_o)


def paired_regret_targets(env: gym.Env, obs: np.ndarray, chunk: np.ndarray, expert_act, gamma: float,
                          v_o: ValueFn) -> np.ndarray:
    """D^h = expert's H-step return - chunk's (module docstring), both from one saved state and RNG."""
    return (expert_return_targets(env, obs, expert_act, len(chunk), gamma, v_o)
            - chunk_return_targets(env, chunk, gamma, v_o))


TARGETS = ("value", "paired_regret")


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
    target: str = "value"
    """"value": V_c^h by Eq. 5.1 (thesis); "paired_regret": the regret D^h directly (docstring)."""

    def __post_init__(self):
        if self.episodes < 1 or self.epochs < 1:
            raise ChunkRLError("episodes and epochs must be >= 1")
        if self.target not in TARGETS:
            raise ChunkRLError(f"target must be one of {', '.join(TARGETS)}; got {self.target!r}")


def collect_targets(env: gym.Env, chunk_fn: Callable[[np.ndarray], np.ndarray], gamma: float, v_o: ValueFn,
                    episodes: int, seed: int, expert_act: Callable[[np.ndarray], np.ndarray] | None = None,
                    ) -> tuple[np.ndarray, np.ndarray]:
    """States visited by pi^H executed in fixed chunks, and their targets (N, H): Eq. 5.1's
    V_c^h, or with ``expert_act`` the paired regret D^h (module docstring)."""
    X, Y = [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        plan: list[np.ndarray] = []
        while True:
            obs = np.asarray(obs, np.float32)
            chunk = chunk_fn(obs[None])[0]
            X.append(obs)
            if expert_act is None:
                Y.append(chunk_return_targets(env, chunk, gamma, v_o))
            else:
                Y.append(paired_regret_targets(env, obs, chunk, expert_act, gamma, v_o))
            if not plan:
                plan = list(chunk)
            obs, _, term, trunc, _ = env.step(plan.pop(0))
            if term or trunc:
                break
    return np.array(X, np.float32), np.array(Y, np.float32)


class ChunkedValue:
    """V_c^h(s) for h = 1..H (one network, H outputs); ``value(obs) -> (B, H)``.

    With ``target="paired_regret"`` the network's outputs are the regrets D^h instead; use
    ``as_v_c(v_o)`` for what the executors take either way (for the paired fit it returns
    V_o - D^h, so that the executors' V_o - V_c is exactly the fitted D^h)."""

    def __init__(self, net: torch.nn.Module, H: int, gamma: float, obs_dim: int, hidden, target: str = "value"):
        if target not in TARGETS:
            raise ChunkRLError(f"chunked value target must be one of {', '.join(TARGETS)}; got {target!r}")
        self.net, self.H, self.gamma, self.obs_dim, self.hidden = net, H, gamma, obs_dim, tuple(hidden)
        self.target = target

    @torch.no_grad()
    def value(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, np.float32).reshape(-1, self.obs_dim)
        return self.net(torch.as_tensor(obs)).numpy()

    def as_v_c(self, v_o: ValueFn) -> ValueFn:
        """obs (B, obs_dim) -> V_c^h (B, H) as Eq. 5.2 consumes it."""
        if self.target == "value":
            return self.value
        return lambda obs: np.asarray(v_o(obs)).reshape(-1, 1) - self.value(obs)

    def save(self, out: Path) -> None:
        save_module(self.net, Path(out) / "chunked_value.safetensors",
                    {"kind": "chunked_value", "H": self.H, "gamma": self.gamma, "obs_dim": self.obs_dim,
                     "hidden": list(self.hidden), "target": self.target})

    @classmethod
    def load(cls, path: Path) -> "ChunkedValue":
        path, meta = open_weights(path, "chunked_value.safetensors", "chunked_value", "chunked value")
        net = mlp(meta["obs_dim"], meta["hidden"], meta["H"])
        net.load_state_dict(load_state(path))
        net.eval()
        return cls(net, meta["H"], meta["gamma"], meta["obs_dim"], meta["hidden"], meta.get("target", "value"))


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
    # Keep the epoch with the lowest held-out loss: single-roll-out targets are noisy and 100
    # epochs over-fitted them (PointMass H4: train MSE 15.8 vs held-out 68.6).
    best, best_state, best_epoch = float("inf"), None, 0
    for epoch in range(cfg.epochs):
        order = torch.as_tensor(rng.permutation(tr))
        for i in range(0, len(order), cfg.batch_size):
            idx = order[i:i + cfg.batch_size]
            loss = ((net(xt[idx]) - yt[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            v = float(((net(xt[val]) - yt[val]) ** 2).mean())
        if v < best:
            best, best_epoch = v, epoch + 1
            best_state = {k: t.clone() for k, t in net.state_dict().items()}
    net.load_state_dict(best_state)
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
               "train_mse": float(((pred[tr] - Y[tr]) ** 2).mean()), "target_std": float(Y.std()),
               "best_epoch": best_epoch, "target": cfg.target}
    return ChunkedValue(net, H, gamma, X.shape[1], cfg.hidden, cfg.target), metrics


def regret(v_o: np.ndarray, v_c: np.ndarray) -> np.ndarray:
    """Eq. 5.2: R = V_o - V_c (broadcast over the prefix axis of V_c^h)."""
    v_o = np.asarray(v_o)
    v_c = np.asarray(v_c)
    return (v_o[..., None] if v_c.ndim > v_o.ndim else v_o) - v_c
