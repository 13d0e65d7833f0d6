"""One expert interface for everything later: deterministic action, stochastic action, V_o.

Adapters build an :class:`Expert` from an SB3 ``.zip`` (PPO, SAC, TD3, A2C), a chunkrl
expert directory, a torch module, or any ``obs -> action`` callable. Every function works
on batches: ``obs (B, obs_dim) -> actions (B, act_dim)``, ``values (B,)``.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from chunkrl.errors import ChunkRLError

ActFn = Callable[[np.ndarray], np.ndarray]
StochasticFn = Callable[[np.ndarray, np.random.Generator], np.ndarray]
ValueFn = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Expert:
    """A single-step expert pi* with its optional stochastic policy and value V_o.

    ``actor``, when present, is the torch network whose output (before clipping to the
    action bounds) is the deterministic action; ChunkPolicy's bootstrap copies it
    (thesis §4.2, Fig. 4.7).
    """

    obs_dim: int
    act_dim: int
    act_low: np.ndarray
    act_high: np.ndarray
    deterministic_fn: ActFn
    stochastic_fn: StochasticFn | None = None
    value_fn: ValueFn | None = None
    actor: nn.Module | None = None
    critic: nn.Module | None = None
    """When present, the torch network with V_o(s) = critic(s) (B, 1): what ONNX export writes."""
    gamma: float = 0.99
    """Discount that V_o was trained with; Eq. 5.1 must use the same."""
    source: str = "callable"
    meta: dict = field(default_factory=dict)

    def _check(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"expert wants obs (B, {self.obs_dim}); got {obs.shape}")
        return obs

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic action pi*(s), clipped to the bounds: (B, obs_dim) -> (B, act_dim)."""
        a = np.asarray(self.deterministic_fn(self._check(obs)), dtype=np.float32)
        return np.clip(a.reshape(len(obs), self.act_dim), self.act_low, self.act_high)

    def label(self, obs: np.ndarray) -> np.ndarray:
        """The training label for pi^H: the actor's pre-clip action where there is an actor.

        Clipping happens at execution, so a bang-bang expert whose mean sits far outside
        the bounds keeps that margin in the student; regressing on clipped labels left the
        student's outputs at the bound +- its error, and PointMass's exp(-10 a) reward
        punishes a = 0.05 where the expert gives exactly 0 by a factor of 0.6. Measured
        (PointMass, RBCSS H = 4, 6 iterations of 2000 steps, 30 evaluation episodes): raw
        labels 326 +- 29 against 300 for clipped labels at H = 2; a loss that is met beyond
        the bound (tried instead) gave 270 +- 22.
        """
        if self.actor is None:
            return self.act(obs)
        with torch.no_grad():
            out = self.actor(torch.as_tensor(self._check(obs))).numpy()
        return out.reshape(len(obs), self.act_dim).astype(np.float32)

    def act_and_label(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(executed action = clipped label, label), from one forward pass when possible."""
        lab = self.label(obs)
        return np.clip(lab, self.act_low, self.act_high), lab

    def sample(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A stochastic action (DASS roll-outs, RBCSS noise); error if the expert has none."""
        if self.stochastic_fn is None:
            raise ChunkRLError(f"expert from {self.source} has no stochastic policy")
        a = np.asarray(self.stochastic_fn(self._check(obs), rng), dtype=np.float32)
        return np.clip(a.reshape(len(obs), self.act_dim), self.act_low, self.act_high)

    def value(self, obs: np.ndarray) -> np.ndarray:
        """V_o(s): (B, obs_dim) -> (B,); error if the expert has no value function."""
        if self.value_fn is None:
            raise ChunkRLError(f"expert from {self.source} has no value function; fit one (fit_value)")
        return np.asarray(self.value_fn(self._check(obs)), dtype=np.float32).reshape(len(obs))

    @property
    def has_value(self) -> bool:
        return self.value_fn is not None

    def with_value(self, value_fn: ValueFn, gamma: float) -> "Expert":
        """V_o from a function (no network to export)."""
        from dataclasses import replace

        return replace(self, value_fn=value_fn, critic=None, gamma=gamma)

    def with_critic(self, net: nn.Module, gamma: float) -> "Expert":
        """V_o(s) = net(s): a torch network (B, obs_dim) -> (B, 1)."""
        from dataclasses import replace

        net.eval()

        def value_fn(obs):
            with torch.no_grad():
                return net(torch.as_tensor(obs, dtype=torch.float32)).numpy().reshape(-1)

        return replace(self, value_fn=value_fn, critic=net, gamma=gamma)

    def check_env(self, env: gym.Env) -> None:
        """One-line error when this expert's shapes do not fit ``env``."""
        obs_shape = env.observation_space.shape
        act_shape = env.action_space.shape
        if obs_shape != (self.obs_dim,):
            raise ChunkRLError(
                f"expert ({self.source}) observes shape ({self.obs_dim},) but the env gives {obs_shape}")
        if act_shape != (self.act_dim,):
            raise ChunkRLError(
                f"expert ({self.source}) acts with shape ({self.act_dim},) but the env wants {act_shape}")


def _bounds(space: gym.spaces.Box) -> tuple[np.ndarray, np.ndarray]:
    return space.low.astype(np.float32), space.high.astype(np.float32)


# ---- SB3 ------------------------------------------------------------------------------

_SB3_ALGOS = ("PPO", "SAC", "TD3", "A2C", "DDPG")


def _sb3_algo_name(path: Path) -> str:
    """Read the algorithm class from the zip's ``data`` json (SB3 stores the policy class)."""
    try:
        with zipfile.ZipFile(path) as zf:
            data = json.loads(zf.read("data"))
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, OSError) as exc:
        raise ChunkRLError(f"{path} is not a readable Stable-Baselines3 .zip ({exc.__class__.__name__})") from None
    policy_cls = data.get("policy_class", {}).get(":serialized:", "")
    module = data.get("policy_class", {}).get("__module__", "")
    text = f"{module} {policy_cls}".lower()
    for name in ("sac", "td3", "ddpg"):
        if f".{name}." in text or f"{name}.policies" in text:
            return name.upper()
    if "a2c" in str(data.get("algo", "")).lower():
        return "A2C"
    return "PPO"  # ActorCriticPolicy: PPO or A2C share the same loading path


def _sb3_from_model(model, source: str, gamma: float | None = None) -> Expert:
    from stable_baselines3.common.policies import ActorCriticPolicy

    policy = model.policy
    policy.set_training_mode(False)
    obs_dim = int(np.prod(model.observation_space.shape))
    act_dim = int(np.prod(model.action_space.shape))
    low, high = _bounds(model.action_space)

    def det(obs):
        return model.predict(obs, deterministic=True)[0]

    def sto(obs, rng):
        # SB3 samples with torch's global RNG; fork it and seed it from our rng so the
        # draw is a pure function of (obs, rng).
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(rng.integers(0, 2**62)))
            if getattr(policy, "use_sde", False):
                policy.reset_noise(len(obs))
            return model.predict(obs, deterministic=False)[0]

    value_fn = None
    actor = critic = None
    if isinstance(policy, ActorCriticPolicy):
        def value_fn(obs):
            with torch.no_grad():
                return policy.predict_values(torch.as_tensor(obs)).numpy().reshape(-1)

        actor = _sb3_actor_module(policy)
        critic = _sb3_critic_module(policy)
    elif hasattr(policy, "critic") and hasattr(policy, "actor"):
        # SAC/TD3 have Q, not V: V_o(s) = min_i Q_i(s, pi(s)) at the deterministic action.
        def value_fn(obs):
            with torch.no_grad():
                o = torch.as_tensor(obs)
                a = policy.actor(o, deterministic=True) if "deterministic" in policy.actor.forward.__code__.co_varnames else policy.actor(o)
                qs = policy.critic(o, a)
                return torch.min(torch.cat(qs, dim=1), dim=1).values.numpy()

    return Expert(obs_dim, act_dim, low, high, det, sto, value_fn, actor, critic,
                  gamma=float(gamma if gamma is not None else getattr(model, "gamma", 0.99)),
                  source=source, meta={"algo": type(model).__name__})


def _sb3_actor_module(policy) -> nn.Module | None:
    """policy_net + action_net of an SB3 ActorCriticPolicy as one Sequential (for bootstrap)."""
    from stable_baselines3.common.torch_layers import FlattenExtractor

    if not isinstance(policy.features_extractor, FlattenExtractor) and not isinstance(
        getattr(policy, "pi_features_extractor", None), FlattenExtractor):
        return None
    layers = list(policy.mlp_extractor.policy_net) + [policy.action_net]
    if getattr(policy, "squash_output", False):
        return None
    return nn.Sequential(*layers)


def _sb3_critic_module(policy) -> nn.Module | None:
    """value_net trunk + head of an SB3 ActorCriticPolicy as one Sequential: predict_values's maths."""
    from stable_baselines3.common.torch_layers import FlattenExtractor

    extractor = getattr(policy, "vf_features_extractor", policy.features_extractor)
    if not isinstance(extractor, FlattenExtractor):
        return None
    return nn.Sequential(*policy.mlp_extractor.value_net, policy.value_net)


def load_sb3(path: str | Path, env: gym.Env | None = None) -> Expert:
    """An SB3 .zip as an Expert; with ``env``, shapes are checked against it."""
    path = Path(path)
    if not path.is_file():
        raise ChunkRLError(f"no such SB3 model file: {path}")
    algo_name = _sb3_algo_name(path)
    import stable_baselines3 as sb3

    algo = getattr(sb3, algo_name)
    try:
        model = algo.load(path, device="cpu")
    except Exception as exc:  # SB3 raises many kinds on a corrupt or foreign file
        raise ChunkRLError(f"cannot load {path} as SB3 {algo_name}: {exc.__class__.__name__}: {exc}".splitlines()[0]) from None
    expert = _sb3_from_model(model, source=str(path))
    if env is not None:
        expert.check_env(env)
    return expert


# ---- torch module and callable ------------------------------------------------------

def from_torch(actor: nn.Module, env: gym.Env, value: nn.Module | None = None,
               stochastic_std: float | None = None, gamma: float = 0.99) -> Expert:
    """A torch module ``obs -> action`` (and optional ``obs -> V``) as an Expert.

    ``stochastic_std`` adds Gaussian noise of that std for a stochastic policy.
    """
    obs_dim = int(np.prod(env.observation_space.shape))
    act_dim = int(np.prod(env.action_space.shape))
    low, high = _bounds(env.action_space)
    actor.eval()

    def det(obs):
        with torch.no_grad():
            return actor(torch.as_tensor(obs)).numpy()

    sto = None
    if stochastic_std is not None:
        def sto(obs, rng):
            a = det(obs)
            return a + stochastic_std * rng.standard_normal(a.shape)

    value_fn = None
    if value is not None:
        value.eval()

        def value_fn(obs):
            with torch.no_grad():
                return value(torch.as_tensor(obs)).numpy().reshape(-1)

    boot = actor if isinstance(actor, nn.Sequential) else None
    return Expert(obs_dim, act_dim, low, high, det, sto, value_fn, boot, gamma, source="torch")


def from_callable(fn: Callable[[np.ndarray], np.ndarray], env: gym.Env, gamma: float = 0.99) -> Expert:
    """Any ``obs -> action`` function (batched or single) as an Expert, without V_o."""
    obs_dim = int(np.prod(env.observation_space.shape))
    act_dim = int(np.prod(env.action_space.shape))
    low, high = _bounds(env.action_space)

    def det(obs):
        # Try the whole batch first; a function written for one observation gets them one by one.
        try:
            out = np.asarray(fn(obs))
            if out.shape[:1] == (len(obs),) and out.size == len(obs) * act_dim:
                return out
        except (TypeError, ValueError, IndexError):
            pass
        return np.stack([np.asarray(fn(o)).reshape(act_dim) for o in obs])

    return Expert(obs_dim, act_dim, low, high, det, None, None, None, gamma, source="callable")


# ---- chunkrl expert directories -------------------------------------------------------

def load_expert(path: str | Path, env: gym.Env | None = None) -> Expert:
    """An expert from a chunkrl expert dir (``model.zip`` + optional fitted V_o), a climb-switch dir
    (``switch.json``, experts/switch.py), a climb-offset dir (``offset.json``, experts/climb_offset.py) or a .zip."""
    path = Path(path)
    composite = None
    if path.is_dir() and (path / "switch.json").is_file():
        from chunkrl.experts.switch import load_switch

        composite = load_switch
    elif path.is_dir() and (path / "offset.json").is_file():
        from chunkrl.experts.climb_offset import load_offset

        composite = load_offset
    if composite is not None:
        expert = composite(path)
        if env is not None:
            expert.check_env(env)
        return expert
    if path.is_dir():
        zip_path = path / "model.zip"
        if not zip_path.is_file():
            raise ChunkRLError(f"{path} holds no model.zip: not an expert directory")
        expert = load_sb3(zip_path, env)
        scale_file = path / "value_scale.json"
        if expert.has_value and scale_file.is_file():
            # Trained with reward normalisation: the critic predicts V / scale.
            import json

            scale = float(json.loads(scale_file.read_text())["value_scale"])
            raw = expert.value
            if expert.critic is not None:
                expert = expert.with_critic(_scaled(expert.critic, scale), expert.gamma)
            else:
                expert = expert.with_value(lambda obs: scale * np.asarray(raw(obs)), expert.gamma)
        fitted = path / "value.safetensors"
        if not expert.has_value and fitted.is_file():
            from chunkrl.experts.value_fit import load_value

            net, gamma = load_value(path)
            expert = expert.with_critic(net, gamma)
        return expert
    if path.suffix == ".zip":
        return load_sb3(path, env)
    raise ChunkRLError(f"cannot read an expert from {path}: give an expert directory or an SB3 .zip")


def _scaled(net: nn.Module, scale: float) -> nn.Module:
    """A copy of ``net`` whose last linear layer outputs ``scale`` times as much."""
    import copy

    out = copy.deepcopy(net)
    last = [m for m in out.modules() if isinstance(m, nn.Linear)][-1]
    with torch.no_grad():
        last.weight.mul_(scale)
        last.bias.mul_(scale)
    return out
