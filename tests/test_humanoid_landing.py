"""The training-only landing bonus (envs/humanoid_stones/landing.py): its ramp, its checks, and that
the batched env pays it on big-step-up arrivals only, on top of an otherwise unchanged reward."""

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO

from chunkrl.envs.humanoid_stones.env import landing_x
from chunkrl.envs.humanoid_stones.landing import BACK_EDGE, BIG_STEP_DZ, LandingBonusConfig
from chunkrl.envs.humanoid_stones.stones import STONE_HALF
from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv
from chunkrl.shipped import shipped_expert_dir


def test_the_bonus_ramps_from_the_back_edge_to_full():
    assert BACK_EDGE == -STONE_HALF[0]
    cfg = LandingBonusConfig(bonus=40.0)  # behind -0.25, full -0.10
    np.testing.assert_allclose(cfg.pay([-0.40, -0.25, -0.22, -0.175, -0.10, 0.0, 0.2]),
                               [0.0, 0.0, 8.0, 20.0, 40.0, 40.0, 40.0])
    assert LandingBonusConfig().pay([0.0])[0] == 0.0  # off by default


@pytest.mark.parametrize("kwargs", [dict(bonus=-1.0), dict(bonus=float("nan")), dict(bonus=1.0, dz_min=0.0),
                                    dict(bonus=1.0, behind=-0.1, full=-0.2)])
def test_bad_settings_are_refused(kwargs):
    with pytest.raises(ValueError):
        LandingBonusConfig(**kwargs)


def test_the_batched_env_pays_it_on_big_steps_up_only():
    """Two batched envs with the same seed, one paying the bonus: the shipped expert (mean actions)
    walks both at level 5, so the trajectories are the same; the rewards differ by exactly the
    bonus in info, paid on arrivals at stones more than BIG_STEP_DZ above the one before and equal
    to the ramp of where the leading ankle landed (env.landing_x, what evaluate reports)."""
    from chunkrl.runtime.build import policy_env_kwargs

    shipped = shipped_expert_dir("humanoid")
    model = PPO.load(shipped / "model.zip", device="cpu")
    kw = dict(seed=7, curriculum_level=5, threads=1, **policy_env_kwargs("humanoid", shipped))
    cfg = LandingBonusConfig(bonus=50.0)
    paid, plain = HumanoidStonesVecEnv(8, landing=cfg, **kw), HumanoidStonesVecEnv(8, **kw)
    obs = paid.reset()
    np.testing.assert_array_equal(obs, plain.reset())
    arrivals = big = 0
    for _ in range(600):
        with torch.no_grad():
            a = model.policy.get_distribution(torch.as_tensor(obs)).distribution.mean.numpy()
        before = paid.task.target.copy()
        obs, r_paid, done, infos = paid.step(a)
        obs_plain, r_plain, _, _ = plain.step(a)
        np.testing.assert_array_equal(obs, obs_plain)
        extra = np.array([i.get("landing_bonus", 0.0) for i in infos])
        np.testing.assert_allclose(r_paid - r_plain, extra, atol=1e-4)
        for i in np.flatnonzero((paid.task.target != before) & ~done):
            arrivals += 1
            k = before[i]
            dz = paid.task.top[i, k, 2] - paid.task.top[i, k - 1, 2]
            if dz > BIG_STEP_DZ:
                big += 1
                want = cfg.pay([landing_x(paid.task, paid.physics, int(i), int(k))])[0]
                assert extra[i] == pytest.approx(want, abs=1e-6)
            else:
                assert extra[i] == 0.0
        if big >= 3:
            break
    assert big >= 3, f"only {big} big steps up among {arrivals} arrivals in 600 steps"
    assert paid.get_attr("landing_counts")[0][0] == big  # what train_log.jsonl records
    assert plain.get_attr("landing_counts")[0] == (0, 0.0)


def test_it_is_a_humanoid_training_setting_that_a_resume_may_change(train_expert_overrides):
    from dataclasses import replace

    from chunkrl.experts import ppo

    cfg = replace(ppo.preset("humanoid"), landing_bonus=30.0, n_envs=2)
    assert cfg.landing_config().bonus == 30.0 and ppo.preset("humanoid").landing_bonus == 0.0
    venv = ppo.make_vec(cfg, level=5)
    assert venv.venv.landing.config.bonus == 30.0  # the training env pays it (VecMonitor around it)
    assert ppo.make_vec(replace(cfg, landing_bonus=0.0), level=5).venv.landing is None
    with pytest.raises(ValueError, match="humanoid setting"):
        replace(ppo.preset("pendulum"), landing_bonus=10.0)
    with pytest.raises(ValueError, match="landing bonus"):
        replace(ppo.preset("humanoid"), landing_bonus=-1.0)

    got = train_expert_overrides(["train-expert", "--task", "humanoid", "--out", "unused", "--resume",
                                  "--landing-bonus", "25"])
    assert got.get("landing_bonus") == 25.0 and "landing_bonus" in ppo.RESUME_OVERRIDES
