import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import chunkrl  # noqa: F401
from chunkrl.envs.state import get_state, set_state


def test_pendulum_is_gymnasium_pendulum_with_terms():
    env = gym.make("chunkrl/Pendulum-v1")
    check_env(env.unwrapped, skip_render_check=True)
    ref = gym.make("Pendulum-v1")
    o1, _ = env.reset(seed=4)
    o2, _ = ref.reset(seed=4)
    np.testing.assert_array_equal(o1, o2)
    for a in np.linspace(-2, 2, 30):
        s1 = env.step(np.array([a], np.float32))
        s2 = ref.step(np.array([a], np.float32))
        np.testing.assert_array_equal(s1[0], s2[0])
        assert s1[1] == s2[1]
        assert s1[1] == pytest.approx(sum(s1[4]["reward_terms"].values()), abs=1e-9)


def test_pendulum_state_restore_including_time_limit():
    env = gym.make("chunkrl/Pendulum-v1")
    env.reset(seed=1)
    for _ in range(150):
        env.step(np.array([0.3], np.float32))
    snap = get_state(env)
    run = lambda: [env.step(np.array([1.0], np.float32)) for _ in range(50)]
    a = run()
    set_state(env, snap)
    b = run()
    assert [x[3] for x in a] == [x[3] for x in b] and a[49][3]  # truncates at the same step
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x[0], y[0])


def test_generic_state_fallback_on_a_foreign_env():
    env = gym.make("MountainCarContinuous-v0")
    env.reset(seed=0)
    snap = get_state(env)
    assert snap.kind == "copy"
    a = [env.step(np.array([0.7], np.float32))[0] for _ in range(10)]
    set_state(env, snap)
    b = [env.step(np.array([0.7], np.float32))[0] for _ in range(10)]
    np.testing.assert_array_equal(np.array(a), np.array(b))
