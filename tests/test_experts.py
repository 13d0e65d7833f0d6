"""The expert interface and its adapters: SB3 zip, torch module, callable, fitted V_o."""


import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO, SAC, TD3

import chunkrl  # noqa: F401
from chunkrl.envs import make_env
from chunkrl.errors import ChunkRLError
from chunkrl.experts.expert import from_callable, from_torch, load_expert, load_sb3
from chunkrl.experts.value_fit import ValueFitConfig, discounted_returns, fit_value


@pytest.fixture(scope="module")
def tiny_ppo(tmp_path_factory):
    env = make_env("pendulum")
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=32, seed=0, device="cpu",
                policy_kwargs=dict(net_arch=[16, 16]))
    path = tmp_path_factory.mktemp("m") / "ppo.zip"
    model.save(path)
    return model, path


def test_sb3_ppo_adapter_matches_sb3(tiny_ppo, rng):
    model, path = tiny_ppo
    env = make_env("pendulum")
    ex = load_sb3(path, env)
    obs = np.stack([env.observation_space.sample() for _ in range(5)]).astype(np.float32)
    np.testing.assert_allclose(ex.act(obs), model.predict(obs, deterministic=True)[0], atol=1e-6)
    with torch.no_grad():
        v = model.policy.predict_values(torch.as_tensor(obs)).numpy().ravel()
    np.testing.assert_allclose(ex.value(obs), v, atol=1e-6)
    # actor module (for bootstrap) reproduces the unclipped mean
    with torch.no_grad():
        mean = ex.actor(torch.as_tensor(obs)).numpy()
    np.testing.assert_allclose(np.clip(mean, -2, 2), ex.act(obs), atol=1e-6)
    # stochastic: a pure function of (obs, rng)
    a1 = ex.sample(obs, np.random.default_rng(1))
    a2 = ex.sample(obs, np.random.default_rng(1))
    a3 = ex.sample(obs, np.random.default_rng(2))
    np.testing.assert_array_equal(a1, a2)
    assert not np.allclose(a1, a3)
    assert ex.gamma == pytest.approx(model.gamma)


@pytest.mark.parametrize("algo", [SAC, TD3])
def test_sb3_offpolicy_adapters(tmp_path, algo):
    env = make_env("pendulum")
    model = algo("MlpPolicy", env, seed=0, device="cpu", policy_kwargs=dict(net_arch=[16, 16]))
    model.save(tmp_path / "m.zip")
    ex = load_expert(tmp_path / "m.zip", env)
    obs = np.zeros((3, 3), np.float32)
    np.testing.assert_allclose(ex.act(obs), model.predict(obs, deterministic=True)[0], atol=1e-6)
    assert ex.value(obs).shape == (3,) and ex.meta["algo"] == algo.__name__


def test_sb3_zip_with_wrong_observation_shape_is_rejected(tiny_ppo):
    _, path = tiny_ppo
    with pytest.raises(ChunkRLError, match=r"observes shape \(3,\) but the env gives \(34,\)"):
        load_sb3(path, make_env("pointmass"))


def test_truncated_checkpoint_is_a_clear_error(tiny_ppo, tmp_path):
    _, path = tiny_ppo
    bad = tmp_path / "bad.zip"
    bad.write_bytes(path.read_bytes()[: 300])
    with pytest.raises(ChunkRLError, match="not a readable"):
        load_sb3(bad)


def test_torch_and_callable_adapters():
    env = make_env("pendulum")
    net = torch.nn.Sequential(torch.nn.Linear(3, 1))
    with torch.no_grad():
        net[0].weight.fill_(1.0)
        net[0].bias.fill_(0.0)
    ex = from_torch(net, env, stochastic_std=0.1)
    obs = np.array([[0.5, 0.5, 0.5], [2.0, 2.0, 2.0]], np.float32)
    np.testing.assert_allclose(ex.act(obs), [[1.5], [2.0]])  # clipped to the torque bound
    assert ex.sample(obs, np.random.default_rng(0)).shape == (2, 1)
    cb = from_callable(lambda o: -o[..., :1], env)  # works batched
    np.testing.assert_allclose(cb.act(obs), [[-0.5], [-2.0]])
    single = from_callable(lambda o: np.array([float(o[0])]), env)  # or one obs at a time
    np.testing.assert_allclose(single.act(obs), [[0.5], [2.0]])
    with pytest.raises(ChunkRLError, match="no value function"):
        cb.value(obs)
    with pytest.raises(ChunkRLError, match="no stochastic"):
        cb.sample(obs, np.random.default_rng(0))


def test_discounted_returns_hand_computed():
    g = discounted_returns(np.array([1.0, 2.0, 3.0]), 0.5, tail=4.0)
    np.testing.assert_allclose(g, [1 + 0.5 * 2 + 0.25 * 3 + 0.125 * 4, 2 + 0.5 * 3 + 0.25 * 4, 3 + 0.5 * 4])


class ConstantRewardEnv(gym.Env):
    """Reward 1 per step, terminates after 10 steps; obs = steps remaining / 10."""

    observation_space = gym.spaces.Box(0, 1, (1,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([1.0], np.float32), {}

    def step(self, a):
        self.t += 1
        return np.array([(10 - self.t) / 10], np.float32), 1.0, self.t >= 10, False, {}


def test_fit_value_learns_monte_carlo_returns():
    env = ConstantRewardEnv()
    ex = from_callable(lambda o: np.zeros((len(o), 1)), env)
    cfg = ValueFitConfig(gamma=0.9, episodes=3, hidden=(32,), epochs=2000, lr=3e-3, rounds=1)
    v = ex.with_critic(fit_value(ex, env, cfg, np.random.default_rng(0)), cfg.gamma).value
    obs = np.array([[1.0], [0.5], [0.1]], np.float32)
    expect = [(1 - 0.9 ** k) / (1 - 0.9) for k in (10, 5, 1)]
    np.testing.assert_allclose(v(obs), expect, atol=0.15)
