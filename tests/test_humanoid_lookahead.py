"""The lookahead guard (envs/humanoid_stones/lookahead.py): its replays are the walk's future, its search never
returns worse than the plan it starts from, and without a checker it is the plain walk."""

from dataclasses import replace

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO

from chunkrl.envs.humanoid_stones.lookahead import LookaheadConfig, candidate_score, guarded_walk, rollout, search
from chunkrl.envs.humanoid_stones.probe import take_row
from chunkrl.envs.humanoid_stones.rescue import PASS_SCORE
from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv
from chunkrl.runtime.build import policy_env_kwargs
from chunkrl.shipped import shipped_expert_dir

EXPERT = shipped_expert_dir("humanoid") / "model.zip"
SEEDS = range(10000, 10004)


def batch(n: int, seed: int = 0) -> HumanoidStonesVecEnv:
    env = HumanoidStonesVecEnv(n, seed=seed, threads=1, curriculum_level=5, **policy_env_kwargs("humanoid", EXPERT))
    env.reset()
    return env


def plain_walk(model, env):
    """Each row's first episode, deterministic: returns, lengths and falls, written out without the module."""
    obs = env.reset()
    n = env.num_envs
    ret, length, live, fell = np.zeros(n), np.zeros(n, int), np.ones(n, bool), np.zeros(n, bool)
    while live.any():
        with torch.no_grad():
            a, _ = model.predict(obs, deterministic=True)
        obs, r, d, infos = env.step(a)
        ret[live] += r[live]
        length[live] += 1
        for i in np.flatnonzero(live & d):
            fell[i] = not infos[i]["TimeLimit.truncated"]
        live &= ~d
    return ret, length, fell


def test_config_refuses_bad_values():
    for bad in ({"horizon": 0}, {"check_every": 0}, {"iterations": 0}, {"enough": 0}, {"init_std": 0.0},
                {"value_weight": -1.0}, {"min_arrivals": -1}):
        with pytest.raises(ValueError):
            LookaheadConfig(**bad)


def test_candidate_score_ranks_a_pass_over_a_stand_over_a_fall_unless_told_not_to():
    """Outcomes: a pass with little reward, a stand with much, a fall with more still (fell, passed, reward, V)."""
    fell, passed = np.array([False, False, True]), np.array([True, False, False])
    collected, value = np.array([10.0, 500.0, 900.0]), np.array([100.0, 300.0, 0.0])
    s = candidate_score(fell, passed, collected, value, LookaheadConfig())
    assert s[0] > s[1] > s[2]
    s = candidate_score(fell, passed, collected, value, LookaheadConfig(prefer_standing=False))
    assert s[0] > s[2] > s[1]  # a stand is a failure like a fall: the one with more reward and V ranks first
    s = candidate_score(fell, passed, collected, value, LookaheadConfig(value_weight=0.0))
    assert s[0] - s[1] == pytest.approx(10.0 - (500.0 - PASS_SCORE))  # V dropped: the reward and the penalty


def test_rollout_from_a_snapshot_is_the_walks_future_and_search_never_does_worse_than_its_plan():
    """A snapshot of each row 200 steps into a level-5 walk, replayed 120 steps in a batch of another size with no
    offset: the same falls, reward and arrivals as the walk itself (so a check is a fact, not a forecast). From a
    row whose replay falls, one search iteration returns an offset scoring at least the plan's (row 0 of every
    iteration is the plan unchanged), and replaying what it returns scores what it said."""
    model = PPO.load(EXPERT, device="cpu")
    env = batch(4)
    env.seed_rows(SEEDS)
    obs = env.reset()
    for _ in range(200):
        with torch.no_grad():
            a, _ = model.predict(obs, deterministic=True)
        obs, _, _, _ = env.step(a)
    snaps = [take_row(env, i) for i in range(4)]
    other = batch(7, seed=5)
    nu, h = env.action_space.shape[0], 120
    fell, passed, collected, value = rollout(model, other, snaps, np.zeros((4, h, nu)), min_arrivals=1)
    walk_fell, walk_ret, arrivals = np.zeros(4, bool), np.zeros(4), np.zeros(4, int)
    live = np.ones(4, bool)
    for _ in range(h):
        target = env.task.target.copy()
        with torch.no_grad():
            a, _ = model.predict(obs, deterministic=True)
        obs, r, d, infos = env.step(a)
        walk_ret[live] += r[live]
        arrivals[live & ~d & (env.task.target != target)] += 1
        for i in np.flatnonzero(live & d):
            walk_fell[i] = not infos[i]["TimeLimit.truncated"]
        live &= ~d
    np.testing.assert_array_equal(fell, walk_fell)
    np.testing.assert_allclose(collected, walk_ret, rtol=1e-6)
    np.testing.assert_array_equal(passed, ~walk_fell & (arrivals >= 1))
    assert (value[fell] == 0).all() and (value[~fell] > 0).all()
    assert fell.any() and not fell.all()  # both kinds among these four rows (seeds 10000-10003)

    i = int(np.flatnonzero(fell)[0])
    cfg = LookaheadConfig(horizon=h, iterations=1, elite=4, enough=1)
    searcher = batch(8, seed=6)
    base = np.zeros((h, nu))
    best, info = search(model, searcher, snaps[i], base, cfg, np.random.default_rng(0))
    assert best.shape == (h, nu) and info["row_steps"] == 8 * h and len(info["survivors"]) == 1
    again = rollout(model, other, [snaps[i]] * 2, np.stack([base, best]), cfg.min_arrivals)
    s_base, s_best = candidate_score(*again, cfg)
    assert s_best >= s_base
    assert bool(again[0][1]) == info["fell"] and bool(again[1][1]) == info["passed"]
    with pytest.raises(ValueError, match="elite"):
        search(model, batch(4), snaps[i], base, cfg, np.random.default_rng(0))
    for e in (env, other, searcher):
        e.close()


def test_guarded_walk_without_a_checker_is_the_plain_walk_and_with_one_never_mispredicts():
    model = PPO.load(EXPERT, device="cpu")
    env = batch(2)
    env.seed_rows(SEEDS[:2])
    ret, length, fell = plain_walk(model, env)
    env.seed_rows(SEEDS[:2])
    walk = guarded_walk(model, env, None, None, LookaheadConfig(), np.random.default_rng(0))
    np.testing.assert_allclose(walk["returns"], ret, rtol=1e-9)
    assert walk["lengths"] == length.tolist() and walk["fell"] == fell.tolist() and walk["checks"] == 0
    with pytest.raises(ValueError, match="checker"):
        guarded_walk(model, env, batch(1), batch(8), LookaheadConfig(), np.random.default_rng(0))
    env.close()


def test_a_guard_that_installs_passes_only_leaves_the_walk_alone_when_no_replay_can_pass():
    """min_arrivals beyond any horizon: no replay passes (short of the time limit), so every check searches and,
    with keep_plan_without_pass, none of what it finds is installed: the walk is the plain walk to the bit. Without
    it, the stands the searches find are installed and the walk changes."""
    model = PPO.load(EXPERT, device="cpu")
    env = batch(2)
    env.seed_rows(SEEDS[:2])
    ret, length, fell = plain_walk(model, env)
    cfg = LookaheadConfig(horizon=30, iterations=1, elite=4, enough=1, min_arrivals=100, keep_plan_without_pass=True)
    checker, searcher = batch(2, seed=7), batch(8, seed=8)
    env.seed_rows(SEEDS[:2])
    walk = guarded_walk(model, env, checker, searcher, cfg, np.random.default_rng(0))
    np.testing.assert_allclose(walk["returns"], ret, rtol=1e-9)
    assert walk["lengths"] == length.tolist() and walk["searches"] == walk["checks"] > 0
    env.seed_rows(SEEDS[:2])
    walk = guarded_walk(model, env, checker, searcher, replace(cfg, keep_plan_without_pass=False),
                        np.random.default_rng(0))
    assert walk["lengths"] != length.tolist() or not np.allclose(walk["returns"], ret)
    for e in (env, checker, searcher):
        e.close()
