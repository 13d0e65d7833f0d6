"""Visited starts (envs/humanoid_stones/visited.py): a reset that restores a snapshot continues
exactly as the episode it was taken from."""

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO

from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv
from chunkrl.envs.humanoid_stones.visited import VisitedStarts, VisitedStartsConfig
from chunkrl.shipped import shipped_expert_dir


def _mean_action(model, obs):
    with torch.no_grad():
        return model.policy.get_distribution(torch.as_tensor(obs)).distribution.mean.numpy()


def test_a_restored_row_continues_as_the_episode_it_was_taken_from():
    """The shipped expert walks two envs at level 0 until one arrives at stone 2 (the snapshot);
    restored into the other row, that row observes what the source observed and, given the same
    action, steps to the same observation and reward as the source; it keeps its own level."""
    from chunkrl.runtime.build import policy_env_kwargs

    model = PPO.load(shipped_expert_dir("humanoid") / "model.zip", device="cpu")
    env = HumanoidStonesVecEnv(2, seed=3, curriculum_level=0, threads=1,
                               visited=VisitedStartsConfig(share=0.5, min_target=2),
                               **policy_env_kwargs("humanoid", shipped_expert_dir("humanoid")))
    obs = env.reset()
    for _ in range(200):
        obs, _, dones, _ = env.step(_mean_action(model, obs))
        assert not dones.any()
        if env.visited.offered:
            break
    assert env.visited.offered >= 1, "no arrival at stone 2 in 200 steps"
    src = int(np.flatnonzero(env.task.target == 2)[0])
    other = 1 - src
    phys, row = env.visited.snapshots[-1]
    assert row["target"] == 2 and np.array_equal(phys["state"], env.physics.state[src])
    # only that snapshot to draw, and a level that differs from the snapshot's
    env.visited.snapshots = [(phys, row)]
    env.task.level[other] = 4
    while not env.visited.maybe_restore(env.physics, env.task, other):
        pass
    assert env.task.level[other] == 4
    assert env.get_attr("visited_counts")[0] == (env.visited.offered, 1)  # what train_log.jsonl records
    assert env.task.target[other] == 2 and env.task.steps[other] == env.task.steps[src]
    np.testing.assert_array_equal(env.task.observe(env.physics, np.array([other]))[0], obs[src])
    a = _mean_action(model, obs[src][None])[0]
    obs2, reward, _, _ = env.step(np.stack([a, a]))
    np.testing.assert_array_equal(obs2[other], obs2[src])
    assert reward[other] == reward[src]


def test_resets_restore_about_their_share_and_nothing_without_snapshots():
    env = HumanoidStonesVecEnv(1, seed=0, curriculum_level=0, threads=1,
                               visited=VisitedStartsConfig(share=0.3, min_target=2))
    env.reset()
    assert not env.visited.maybe_restore(env.physics, env.task, 0)  # empty buffer: an ordinary reset
    env.visited.snapshots = [(env.physics.get_row(0), env.task.get_row(0))]
    hits = sum(env.visited.maybe_restore(env.physics, env.task, 0) for _ in range(2000))
    assert 0.26 < hits / 2000 < 0.34
    assert HumanoidStonesVecEnv(1, seed=0, threads=1, visited=VisitedStartsConfig(share=0.0)).visited is None


def test_the_ring_keeps_the_newest_snapshots():
    env = HumanoidStonesVecEnv(1, seed=0, curriculum_level=0, threads=1)
    env.reset()
    ring = VisitedStarts(VisitedStartsConfig(share=0.5, min_target=2, capacity=3), seed=0)
    ring.offer(env.physics, env.task, np.array([0]))  # target 1 < min_target: not kept
    assert ring.snapshots == []
    for steps in range(5):
        env.task.target[0], env.task.steps[0] = 2, steps
        ring.offer(env.physics, env.task, np.array([0]))
    assert sorted(int(row["steps"]) for _, row in ring.snapshots) == [2, 3, 4]


@pytest.mark.parametrize("kwargs", [dict(share=1.0), dict(share=-0.1), dict(min_target=1), dict(capacity=0)])
def test_bad_visited_settings_are_refused(kwargs):
    with pytest.raises(ValueError):
        VisitedStartsConfig(**kwargs)


def test_visited_starts_are_a_humanoid_setting():
    from dataclasses import replace

    from chunkrl.experts.ppo import preset

    with pytest.raises(ValueError, match="humanoid"):
        replace(preset("pendulum"), visited_starts=0.2)
    assert replace(preset("humanoid"), visited_starts=0.5).visited_config().share == 0.5
