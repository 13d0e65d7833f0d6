"""PointMass: every constant of SPEC.md §1 and each documented interpretation."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import chunkrl  # noqa: F401  (registers the ids)
from chunkrl.envs import point_mass as pm
from chunkrl.envs.state import get_state, set_state


def make():
    return gym.make("chunkrl/PointMass-v0")


def test_constants_match_the_thesis():
    assert (pm.SPEED, pm.DT, pm.GRAVITY, pm.MAX_THRUST) == (20.0, 0.1, 0.5, 1.0)
    assert (pm.TERRAIN_LENGTH, pm.N_KNOTS, pm.KNOT_HEIGHT_MAX, pm.N_SCAN) == (1000.0, 100, 0.5, 30)
    assert pm.CEILING == 1.0 and pm.CRASH_PENALTY == 1000.0 and pm.NOISE_SCALE == 0.1
    assert pm.MAX_STEPS == 500


def test_env_checker_passes():
    check_env(make().unwrapped, skip_render_check=True)


def test_terrain_is_100_uniform_knots_linearly_connected():
    env = make()
    env.reset(seed=3)
    knots = env.unwrapped.get_state()["knots"]
    assert knots.shape == (100,) and knots.min() >= 0.0 and knots.max() <= 0.5
    spacing = 1000.0 / 99
    mid = pm.terrain_height(knots, 2.5 * spacing)
    assert mid == pytest.approx(0.5 * (knots[2] + knots[3]))


def test_scan_dots_are_30_relative_heights_two_metres_apart():
    env = make()
    obs, _ = env.reset(seed=1)
    env.step(np.array([0.5], np.float32))
    obs, *_ = env.step(np.array([0.5], np.float32))
    st = env.unwrapped.get_state()
    assert st["x"] == pytest.approx(4.0)
    expect = pm.terrain_height(st["knots"], st["x"] + 2.0 * np.arange(30)) - st["z"]
    np.testing.assert_allclose(obs[4:], expect, rtol=1e-5, atol=1e-6)
    assert obs[4] == pytest.approx(-env.unwrapped.elevation, abs=1e-6)
    assert obs[0] == pytest.approx(0.004) and obs[2] == 1.0 and obs[1] == pytest.approx(st["z"])


def test_noise_is_std_point_one_over_h_and_bounded():
    env = make().unwrapped
    env.reset(seed=0)
    assert env.noise_std(0.25) == pytest.approx(0.4)  # std, not variance: 0.1 / 0.25
    assert env.noise_std(0.001) == pytest.approx(0.1 / pm.MIN_NOISE_ELEVATION)
    assert env.noise_std(-1.0) == pytest.approx(5.0)
    # Empirical: the noise drawn at a fixed elevation has that std.
    st = env.get_state()
    st["z"] = float(pm.terrain_height(st["knots"], 0.0)) + 0.25
    draws = []
    for k in range(4000):
        s = dict(st)
        s["rng"] = np.random.default_rng(k).bit_generator.state
        env.set_state(s)
        draws.append(env.step(np.array([0.5], np.float32))[4]["noise"])
    assert np.std(draws) == pytest.approx(0.4, rel=0.05)


def test_dynamics_semi_implicit_euler_without_noise_at_high_elevation():
    env = make().unwrapped
    env.reset(seed=0)
    st = env.get_state()
    st.update(z=0.9, vz=0.0)
    st["knots"] = np.zeros(100)  # flat ground: h = 0.9
    env.set_state(st)
    _, _, _, _, info = env.step(np.array([1.0], np.float32))
    vz = (1.0 - 0.5 + info["noise"]) * 0.1
    assert env.get_state()["vz"] == pytest.approx(vz)
    assert env.get_state()["z"] == pytest.approx(0.9 + vz * 0.1)
    assert env.get_state()["x"] == pytest.approx(2.0)


def test_ceiling_stops_the_mass():
    env = make().unwrapped
    env.reset(seed=0)
    st = env.get_state()
    st.update(z=0.999, vz=2.0)
    env.set_state(st)
    env.step(np.array([1.0], np.float32))
    assert env.get_state()["z"] == 1.0 and env.get_state()["vz"] == 0.0


def test_reward_is_exp_of_its_terms_and_crash_ends_the_episode():
    env = make()
    env.reset(seed=0)
    obs, r, term, trunc, info = env.step(np.array([0.3], np.float32))
    t = info["reward_terms"]
    assert r == pytest.approx(np.exp(sum(t.values())))
    assert t["thrust"] == pytest.approx(-3.0) and t["alive"] == 1.0 and t["crash"] == 0.0
    assert t["elevation"] == pytest.approx(-info["elevation"])
    for _ in range(200):  # no thrust: gravity brings it down
        obs, r, term, trunc, info = env.step(np.array([0.0], np.float32))
        if term:
            break
    assert term and not trunc and info["crashed"]
    assert info["reward_terms"]["crash"] == -1000.0 and r < 1e-300


def test_episode_truncates_after_500_steps_at_the_terrain_end():
    env = make().unwrapped
    env.reset(seed=0)
    n = 0
    while True:
        st = env.get_state()
        st.update(z=0.9, vz=0.0)  # hold it up so it never crashes
        env.set_state(st)
        _, _, term, trunc, _ = env.step(np.array([0.5], np.float32))
        n += 1
        if term or trunc:
            break
    assert trunc and not term and n == 500


def rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        out.append(np.append(obs, r))
        if term or trunc:
            break
    return out


def test_one_seed_one_trajectory():
    actions = [np.array([0.55], np.float32)] * 60
    a, b = rollout(make(), 7, actions), rollout(make(), 7, actions)
    c = rollout(make(), 8, actions)
    assert all(np.array_equal(x, y) for x, y in zip(a, b)) and len(a) == len(b)
    assert not np.array_equal(a[0], c[0])


def test_state_restore_reproduces_the_future_exactly():
    env = make()
    env.reset(seed=5)
    for _ in range(10):
        env.step(np.array([0.6], np.float32))
    snap = get_state(env)
    first = [env.step(np.array([0.5], np.float32)) for _ in range(20)]
    set_state(env, snap)
    second = [env.step(np.array([0.5], np.float32)) for _ in range(20)]
    for x, y in zip(first, second):
        np.testing.assert_array_equal(x[0], y[0])
        assert x[1] == y[1] and x[2] == y[2]
