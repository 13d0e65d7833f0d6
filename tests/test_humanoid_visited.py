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


def test_failed_climbs_keep_only_the_snapshots_before_a_big_step_up_that_then_fell():
    """failed_climbs: an arrival one stone before a big step up is held as the row's pending climb;
    it is kept when the row then falls, dropped when it arrives on the stone after the high one or
    ends by the time limit; arrivals before other stones are never kept. The vec env resolves its
    rows' climbs on their episodes' ends."""
    from dataclasses import replace

    from chunkrl.envs.humanoid_stones.landing import BIG_STEP_DZ
    from chunkrl.experts.ppo import preset

    env = HumanoidStonesVecEnv(2, seed=0, curriculum_level=0, threads=1)
    env.reset()
    top = env.task.top
    top[:, :, 2] = 0.0
    top[:, 6, 2] = BIG_STEP_DZ + 0.05  # stone 6 is a big step up from stone 5
    ring = VisitedStarts(VisitedStartsConfig(share=0.5, min_target=2, failed_climbs=True), seed=0)

    def arrive(i, target, steps):
        env.task.target[i], env.task.steps[i] = target, steps
        ring.offer(env.physics, env.task, np.array([i]))

    arrive(0, 5, 1)  # before stone 5, flat: nothing held
    assert not ring.pending
    arrive(0, 6, 2)  # arrived on 5, the next stone (6) is the big step up: held
    arrive(1, 6, 3)
    assert set(ring.pending) == {0, 1} and ring.snapshots == []
    arrive(0, 7, 4)  # on the high stone: still pending
    ring.resolve(np.array([0, 1]), np.array([True, False]))  # row 0 fell, row 1 ran out of time
    assert [int(row["steps"]) for _, row in ring.snapshots] == [2] and not ring.pending
    arrive(1, 6, 5)
    arrive(1, 7, 6)
    arrive(1, 8, 7)  # arrived on 7, past the climb: dropped, nothing kept
    ring.resolve(np.array([1]), np.array([True]))
    assert [int(row["steps"]) for _, row in ring.snapshots] == [2] and ring.offered == 1
    with pytest.raises(ValueError, match="visited_starts"):
        replace(preset("humanoid"), visited_failed_climbs=True)
    assert replace(preset("humanoid"), visited_starts=0.3, visited_failed_climbs=True).visited_config().failed_climbs
    # the vec env resolves on the episode end: a row forced to fall keeps its pending climb
    venv = HumanoidStonesVecEnv(1, seed=0, curriculum_level=0, threads=1,
                                visited=VisitedStartsConfig(share=0.5, min_target=2, failed_climbs=True))
    venv.reset()
    venv.visited.pending[0] = (6, (venv.physics.get_row(0), venv.task.get_row(0)))
    for _ in range(300):
        _, _, dones, infos = venv.step(np.zeros((1, venv.action_space.shape[0])))
        if dones[0]:
            break
    assert dones[0] and not infos[0]["TimeLimit.truncated"]
    assert len(venv.visited.snapshots) == 1 and not venv.visited.pending
