"""The climb switch (experts/switch.py): its window is the task's big step up, read off one observation; the
composite acts as the climb expert inside it and as the base elsewhere; a switch.json directory loads as an expert."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from chunkrl.envs.humanoid_stones.landing import BIG_STEP_DZ
from chunkrl.envs.humanoid_stones.task import OBS_DIM, OBS_DIM_BEHIND
from chunkrl.errors import ChunkRLError
from chunkrl.experts.expert import Expert, load_expert
from chunkrl.experts.switch import BEHIND_DZ, TARGET_DZ, ClimbSwitchConfig, climb_window, switching_expert

ACT = 21


def _const_expert(value: float, obs_dim: int = OBS_DIM_BEHIND, high: float = 1.0, stochastic: bool = True) -> Expert:
    low = np.full(ACT, -high, np.float32)

    def det(obs):
        return np.full((len(obs), ACT), value, np.float32)

    def sto(obs, rng):
        return det(obs) + 0.01 * rng.standard_normal((len(obs), ACT))

    return Expert(obs_dim, ACT, low, -low, det, sto if stochastic else None, source=f"const{value}")


def test_the_window_is_the_rise_of_the_target_over_the_stone_behind():
    obs = np.zeros((4, OBS_DIM_BEHIND), np.float32)
    # dz values relative to the root (negative: stones below it); the rise is their difference
    obs[:, TARGET_DZ] = [-0.60, -0.60, -0.95, -0.40]
    obs[:, BEHIND_DZ] = [-0.95, -0.89, -0.60, -0.95]
    np.testing.assert_array_equal(climb_window(obs, ClimbSwitchConfig()), [True, False, False, True])
    np.testing.assert_array_equal(climb_window(obs, ClimbSwitchConfig(rise=0.5)), [False, False, False, True])
    # hold: also while the root is still low over the stone behind (rows 1 and 2: 0.89 and 0.60 m above it)
    np.testing.assert_array_equal(climb_window(obs, ClimbSwitchConfig(hold=0.9)), [True, True, True, True])
    np.testing.assert_array_equal(climb_window(obs, ClimbSwitchConfig(hold=0.7)), [True, False, True, True])
    with pytest.raises(ValueError, match="hold"):
        ClimbSwitchConfig(hold=-1.0)
    with pytest.raises(ValueError, match="65"):
        climb_window(np.zeros((2, OBS_DIM)), ClimbSwitchConfig())
    with pytest.raises(ValueError):
        ClimbSwitchConfig(rise=0.0)


def test_the_window_matches_the_tasks_big_steps_up_on_a_level_5_walk():
    """Along a real walk (the shipped expert, level 5), the window read off the observation is exactly 'the target
    stone's top is more than BIG_STEP_DZ above the top of the stone before it' in the task's own state."""
    from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv
    from chunkrl.shipped import shipped_expert_dir

    expert = load_expert(shipped_expert_dir("humanoid"))
    venv = HumanoidStonesVecEnv(6, seed=5, curriculum_level=5, threads=2, observe_behind=True)
    obs = venv.reset()
    cfg = ClimbSwitchConfig()
    seen = 0
    for _ in range(400):
        task = venv.task
        rows = np.arange(venv.num_envs)
        k = task.target
        truth = task.top[rows, k, 2] - task.top[rows, k - 1, 2] > BIG_STEP_DZ
        np.testing.assert_array_equal(climb_window(obs, cfg), truth)
        seen += int(truth.sum())
        obs, _, _, _ = venv.step(expert.act(obs))
    assert seen > 50  # the walk did meet big steps up, so the check compared both outcomes


def test_the_composite_acts_as_the_climb_expert_inside_the_window_and_as_the_base_elsewhere():
    base, climb = _const_expert(0.0), _const_expert(0.5)
    sw = switching_expert(base, climb)
    obs = np.zeros((5, OBS_DIM_BEHIND), np.float32)
    obs[:, BEHIND_DZ] = -0.9
    obs[:, TARGET_DZ] = [-0.9, -0.5, -0.7, -0.55, -1.2]  # rises 0, 0.4, 0.2, 0.35, -0.3
    inside = np.array([False, True, False, True, False])
    a = sw.act(obs)
    assert a.shape == (5, ACT)
    np.testing.assert_array_equal(a[inside], 0.5)
    np.testing.assert_array_equal(a[~inside], 0.0)
    s = sw.sample(obs, np.random.default_rng(0))
    np.testing.assert_allclose(s[inside], 0.5, atol=0.1)
    np.testing.assert_allclose(s[~inside], 0.0, atol=0.1)
    assert sw.actor is None and sw.meta["switch"]["rise"] == BIG_STEP_DZ
    # outside every window the composite is the base, to the bit
    obs[:, TARGET_DZ] = -0.9
    np.testing.assert_array_equal(sw.act(obs), base.act(obs))
    # no stochastic policy unless both have one
    assert switching_expert(base, _const_expert(0.5, stochastic=False)).stochastic_fn is None


def test_the_switch_refuses_experts_it_cannot_compose():
    with pytest.raises(ChunkRLError, match="observing 65"):
        switching_expert(_const_expert(0.0, obs_dim=OBS_DIM), _const_expert(0.5))
    with pytest.raises(ChunkRLError, match="act differently"):
        switching_expert(_const_expert(0.0), _const_expert(0.5, high=2.0))


class _Box65(gym.Env):
    observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM_BEHIND,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (ACT,), np.float32)

    def reset(self, *, seed=None, options=None):
        return np.zeros(OBS_DIM_BEHIND, np.float32), {}

    def step(self, action):
        return np.zeros(OBS_DIM_BEHIND, np.float32), 0.0, True, False, {}


def test_a_switch_directory_loads_as_an_expert_and_walks_on_its_bases_body(tmp_path):
    from stable_baselines3 import PPO

    from chunkrl.runtime.build import policy_body

    for name, seed in (("base", 0), ("climb", 1)):
        (tmp_path / name).mkdir()
        PPO("MlpPolicy", _Box65(), n_steps=64, seed=seed, device="cpu").save(tmp_path / name / "model.zip")
    # the base's run config: the shipped run's, with the body changed, so that only the base says "v1"
    run = json.loads((Path(__file__).resolve().parents[1] / "training/humanoid-walker3d/config.json").read_text())
    run["config"]["body"] = "v1"
    (tmp_path / "base" / "config.json").write_text(json.dumps(run))
    sw_dir = tmp_path / "sw"
    sw_dir.mkdir()
    (sw_dir / "switch.json").write_text(json.dumps({"base": "../base", "climb": str(tmp_path / "climb"), "rise": 0.4}))
    sw = load_expert(sw_dir, _Box65())
    base, climb = load_expert(tmp_path / "base"), load_expert(tmp_path / "climb")
    obs = np.random.default_rng(3).normal(size=(64, OBS_DIM_BEHIND)).astype(np.float32)
    w = climb_window(obs, ClimbSwitchConfig(rise=0.4))
    assert 0 < w.sum() < len(w)
    np.testing.assert_allclose(sw.act(obs)[w], climb.act(obs[w]), atol=1e-6)
    np.testing.assert_allclose(sw.act(obs)[~w], base.act(obs[~w]), atol=1e-6)
    np.testing.assert_allclose(sw.value(obs), base.value(obs), atol=1e-6)
    assert policy_body(sw_dir) == "v1" and policy_body(tmp_path / "climb") is None

    (sw_dir / "switch.json").write_text(json.dumps({"base": "../base"}))
    with pytest.raises(ChunkRLError, match="missing \\['climb'\\]"):
        load_expert(sw_dir)
    (sw_dir / "switch.json").write_text("{not json")
    with pytest.raises(ChunkRLError, match="cannot read"):
        load_expert(sw_dir)
