"""Eq. 5.1 exactly on a toy env; regret (Eq. 5.2); Algorithm 2's decision rule; variable-length commits."""

import gymnasium as gym
import numpy as np
import pytest

from chunkrl.runtime.executors import AdaptiveExecutor, VariableLengthExecutor, regret_threshold
from chunkrl.value.chunked_value import (ChunkedValue, ChunkedValueConfig, chunk_return_targets, collect_targets,
                                         fit_chunked_value, regret)


class Counter(gym.Env):
    """obs = [t]; reward = a + t (so rewards are known); terminates at t = T."""

    observation_space = gym.spaces.Box(-1e9, 1e9, (1,), np.float32)
    action_space = gym.spaces.Box(-10, 10, (1,), np.float32)

    def __init__(self, T=100):
        self.T = T

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0], np.float32), {}

    def step(self, a):
        r = float(a[0]) + self.t
        self.t += 1
        return np.array([self.t], np.float32), r, self.t >= self.T, False, {}

    def get_state(self):
        return {"t": self.t}

    def set_state(self, s):
        self.t = s["t"]


V_O = lambda obs: 10.0 * np.asarray(obs)[:, 0]  # a known V_o


def test_eq_5_1_by_hand():
    env = Counter()
    env.reset()
    env.t = 3
    chunk = np.array([[1.0], [2.0], [-1.0]])
    g = 0.5
    got = chunk_return_targets(env, chunk, g, V_O)
    # rewards: 1+3 = 4, 2+4 = 6, -1+5 = 4; states after: t = 4, 5, 6
    expect = [4 + g * 40, 4 + g * 6 + g**2 * 50, 4 + g * 6 + g**2 * 4 + g**3 * 60]
    np.testing.assert_allclose(got, expect)
    assert env.t == 3  # restored


def test_eq_5_1_termination_inside_the_chunk_stops_the_bootstrap():
    env = Counter(T=5)
    env.reset()
    env.t = 3
    g = 0.9
    got = chunk_return_targets(env, np.array([[0.0]] * 4), g, V_O)
    # r = 3 then 4 (terminal at t = 5: no V_o); later prefixes hold the terminal value
    np.testing.assert_allclose(got, [3 + g * 40, 3 + g * 4, 3 + g * 4, 3 + g * 4])


def test_fit_recovers_exact_targets_on_a_deterministic_toy():
    env = Counter(T=20)
    X, Y = collect_targets(env, lambda o: np.zeros((len(o), 2, 1)), 0.9, V_O, episodes=1, seed=0)
    assert X.shape == (20, 1) and Y.shape == (20, 2)
    t = X[:, 0]
    np.testing.assert_allclose(Y[:-1, 0], t[:-1] + 0.9 * 10 * (t[:-1] + 1), rtol=1e-6)
    vc, m = fit_chunked_value(np.repeat(X, 20, 0), np.repeat(Y, 20, 0), 0.9,
                              ChunkedValueConfig(epochs=600, hidden=(64, 64)))
    inner = slice(2, 17)  # away from the terminal jump at t = 19
    np.testing.assert_allclose(vc.value(X[inner]), Y[inner], rtol=0.08)


def test_regret_and_threshold():
    np.testing.assert_allclose(regret(np.array([5.0, 1.0]), np.array([4.0, 2.0])), [1.0, -1.0])
    np.testing.assert_allclose(regret(np.array([5.0]), np.array([[4.0, 3.0]])), [[1.0, 2.0]])
    assert regret_threshold(10.0, 0.1) == pytest.approx(1.0)
    assert regret_threshold(-10.0, 0.1) == 0.0
    assert regret_threshold(-10.0, 0.1, "abs") == pytest.approx(1.0)


def test_algorithm_2_commits_only_under_the_threshold():
    expert = lambda o: np.full((len(o), 1), -1.0, np.float32)
    chunk = lambda o: np.full((len(o), 3, 1), 7.0, np.float32)
    v_o = lambda o: np.array([10.0])
    # regret 0.5 <= 0.1 * 10: commit to the chunk
    ex = AdaptiveExecutor(expert, v_o, chunk, lambda o: np.array([[9.5]]), rho=0.1)
    assert [float(ex.act(np.zeros(1))[0]) for _ in range(4)] == [7, 7, 7, 7]
    assert ex.stats.queries == 2 and ex.stats.chunk_usage == 1.0
    # regret 2 > 1: single expert steps
    ex = AdaptiveExecutor(expert, v_o, chunk, lambda o: np.array([[8.0]]), rho=0.1)
    assert [float(ex.act(np.zeros(1))[0]) for _ in range(3)] == [-1, -1, -1]
    assert ex.stats.queries == 3 and ex.stats.chunk_usage == 0.0
    with pytest.raises(ValueError):
        AdaptiveExecutor(expert, v_o, chunk, v_o, rho=1.5)


def test_variable_length_commits_to_the_longest_good_prefix():
    expert = lambda o: np.full((len(o), 1), -1.0, np.float32)
    chunk = lambda o: np.arange(4, dtype=np.float32).reshape(1, 4, 1).repeat(len(o), 0)
    v_o = lambda o: np.array([10.0])
    v_c = lambda o: np.array([[9.9, 9.5, 8.0, 9.2]])  # regrets .1 .5 2 .8; threshold 1
    ex = VariableLengthExecutor(expert, v_o, chunk, v_c, rho=0.1)
    assert [float(ex.act(np.zeros(1))[0]) for _ in range(5)] == [0, 1, 2, 3, 0]  # h = 4 qualifies
    ex = VariableLengthExecutor(expert, v_o, chunk, v_c, rho=0.1, H_max=3)
    assert [float(ex.act(np.zeros(1))[0]) for _ in range(3)] == [0, 1, 0]  # longest of first 3 is h = 2
    ex = VariableLengthExecutor(expert, v_o, chunk, lambda o: np.array([[1.0, 1.0, 1.0, 1.0]]), rho=0.1)
    assert float(ex.act(np.zeros(1))[0]) == -1 and ex.stats.decisions[0]["h"] == 1


def test_paired_regret_by_hand():
    from chunkrl.value.chunked_value import expert_return_targets, paired_regret_targets

    env = Counter()
    env.reset()
    env.t = 3
    g = 0.5
    expert = lambda o: np.full((len(o), 1), 2.0, np.float32)  # closed loop: always a = 2
    chunk = np.array([[1.0], [2.0], [-1.0]])
    # expert rewards 2+3, 2+4, 2+5 at states t = 4, 5, 6
    e = [5 + g * 40, 5 + g * 6 + g**2 * 50, 5 + g * 6 + g**2 * 7 + g**3 * 60]
    np.testing.assert_allclose(expert_return_targets(env, np.array([3.0]), expert, 3, g, V_O), e)
    c = chunk_return_targets(env, chunk, g, V_O)
    np.testing.assert_allclose(paired_regret_targets(env, np.array([3.0]), chunk, expert, g, V_O), np.array(e) - c)
    assert env.t == 3  # restored after both roll-outs


class NoisyDrift(Counter):
    """reward = a + noise, the noise from the env's own RNG (saved and restored with the state)."""

    def step(self, a):
        r = float(a[0]) + float(self.np_random.normal(0.0, 10.0))
        self.t += 1
        return np.array([self.t], np.float32), r, self.t >= self.T, False, {}

    def get_state(self):
        return {"t": self.t, "rng": self.np_random.bit_generator.state}

    def set_state(self, s):
        self.t, self.np_random.bit_generator.state = s["t"], s["rng"]


def test_paired_regret_cancels_shared_noise():
    # Both roll-outs draw the same disturbances, so D = sum gamma^i (a_expert - a_chunk) exactly
    # although each return alone has std ~10.
    from chunkrl.value.chunked_value import paired_regret_targets

    env = NoisyDrift()
    env.reset(seed=1)
    expert = lambda o: np.full((len(o), 1), 1.0, np.float32)
    chunk = np.zeros((4, 1))
    zero_v = lambda o: np.zeros(len(o))
    d = paired_regret_targets(env, np.array([0.0]), chunk, expert, 0.9, zero_v)
    np.testing.assert_allclose(d, np.cumsum(0.9 ** np.arange(4)), atol=1e-9)


def test_paired_fit_feeds_the_executor_its_regret(tmp_path):
    # as_v_c(V_o) returns V_o - D, so Algorithm 2's V_o - V_c is the fitted regret D itself.
    env = Counter(T=20)
    expert = lambda o: np.full((len(o), 1), 1.0, np.float32)
    X, Y = collect_targets(env, lambda o: np.zeros((len(o), 2, 1)), 0.9, V_O, episodes=1, seed=0, expert_act=expert)
    np.testing.assert_allclose(Y[:-1], np.tile([1.0, 1.9], (19, 1)), atol=1e-5)  # one unit of reward per step
    vc, m = fit_chunked_value(np.repeat(X, 20, 0), np.repeat(Y, 20, 0), 0.9,
                              ChunkedValueConfig(epochs=200, hidden=(32,), target="paired_regret"))
    assert vc.target == "paired_regret" and m["target"] == "paired_regret"
    v_c = vc.as_v_c(V_O)(X[2:17])
    np.testing.assert_allclose(V_O(X[2:17])[:, None] - v_c, vc.value(X[2:17]), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(vc.value(X[2:17]), Y[2:17], atol=0.15)
    vc.save(tmp_path)
    back = ChunkedValue.load(tmp_path)
    assert back.target == "paired_regret"
    np.testing.assert_allclose(back.as_v_c(V_O)(X[2:17]), v_c, rtol=1e-6)
    with pytest.raises(Exception):
        ChunkedValueConfig(target="advantage")
