"""Layouts that end (task.py ``StonesTask.end_stones``, session 54): the same episode up to the drawn last stone, no
stone after it, the target held on it without a stall, and a walk told where its layout ends observes what a walk
trained on such layouts saw there."""

from dataclasses import replace

import numpy as np
import pytest
from stable_baselines3 import PPO

from chunkrl.envs.humanoid_stones.probe import mean_action
from chunkrl.envs.humanoid_stones.stones import N_STONES, PARKED
from chunkrl.envs.humanoid_stones.task import OBS_ROBOT, check_end_stones
from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv
from chunkrl.experts.ppo import preset
from chunkrl.runtime.build import policy_env_kwargs
from chunkrl.shipped import shipped_expert_dir

EXPERT = shipped_expert_dir("humanoid") / "model.zip"
ROWS = [10000 + i for i in range(4)]


def batch(level: int, end_stones=None) -> HumanoidStonesVecEnv:
    env = HumanoidStonesVecEnv(4, threads=1, curriculum_level=level, end_stones=end_stones,
                               **policy_env_kwargs("humanoid", EXPERT))
    env.seed_rows(ROWS)
    return env


def test_an_ending_layout_is_the_same_layout_and_start_with_no_stone_after_its_last():
    plain, ended = batch(5), batch(5, end_stones=(3, 6))
    obs_p, obs_e = plain.reset(), ended.reset()
    np.testing.assert_array_equal(plain.task.top, ended.task.top)
    np.testing.assert_array_equal(plain.physics.qpos, ended.physics.qpos)  # the start pose is drawn first
    last = ended.task.last
    assert plain.task.last.tolist() == [N_STONES - 1] * 4
    assert ((last >= 3) & (last <= 6)).all() and len(set(last.tolist())) > 1
    np.testing.assert_array_equal(obs_p[:, :OBS_ROBOT], obs_e[:, :OBS_ROBOT])
    # the slots hold stones 0..7 at a reset: those after the row's last are parked
    for i in range(4):
        nu, nm = ended.model.nu, ended.model.nmocap  # physics.py CONTROL: ctrl, then every mocap_pos
        pos = ended.physics.control[i, 0, nu:nu + 3 * nm].reshape(nm, 3)[ended.task.stone_mocap]
        held = np.arange(len(pos)) <= last[i]
        np.testing.assert_array_equal(pos[held], ended.task.stone_pos[i, :held.sum()])
        assert (pos[~held] == PARKED).all()


def test_the_target_stops_on_the_last_stone_and_standing_there_is_no_stall():
    walker = PPO.load(EXPERT, device="cpu")
    env = batch(0, end_stones=(3, 3))
    env.task.stall_steps = 120
    obs = env.reset()
    on_last, paid = np.zeros(4, int), np.zeros(4)
    for _ in range(400):
        obs, _, done, infos = env.step(mean_action(walker, obs))
        assert (env.task.target <= 3).all()
        # the walker was never told to stop: it walks off the end, but not before it has stood on stone 3
        touching = (env.task.target == 3) & (env.task.contact_run > 0)
        on_last += touching & ~done
        paid += [info["reward_terms"]["target_bonus"] for info in infos]
        assert (env.task.since_progress[touching & ~done] == 0).all()
    assert (on_last > 0).all()
    assert (paid > 0).all()  # the target bonus, which a layout pays only on its last stone
    assert on_last.max() > 5  # standing on it: the stall counter did not grow


def test_told_where_the_layout_ends_the_walk_sees_its_stone_as_target_next_and_after_the_one_behind():
    env = batch(5)
    env.reset()
    env.task.target[:] = 6
    told = env.task.observe(env.physics, np.arange(4), last=np.full(4, 5))
    env.task.target[:] = 5  # the walk of a layout that ends at 5, standing on it
    env.task.last[:] = 5
    held = env.task.observe(env.physics)
    np.testing.assert_array_equal(told, held)
    o = OBS_ROBOT
    np.testing.assert_array_equal(held[:, o:o + 5], held[:, o + 5:o + 10])  # the next stone repeats the target
    assert not np.array_equal(held[:, o:o + 5], held[:, o + 10:o + 15])  # the stone behind is stone 4
    with pytest.raises(ValueError, match="last"):
        env.task.observe(env.physics, np.arange(4), last=np.full(4, 6))  # beyond the layout's own last


def test_a_row_taken_before_layouts_could_end_runs_to_the_end():
    env = batch(5, end_stones=(3, 3))
    env.reset()
    row = env.task.get_row(0)
    assert row["last"] == 3
    del row["last"]
    env.task.set_row(1, row)
    assert env.task.last[1] == N_STONES - 1


@pytest.mark.parametrize("bad", [(2, 5), (6, 5), (3, N_STONES)])
def test_bad_end_stones_are_refused(bad):
    with pytest.raises(ValueError, match="end_stones"):
        check_end_stones(bad)
    with pytest.raises(ValueError, match="end_stones"):
        replace(preset("humanoid"), end_stones=bad)
    with pytest.raises(ValueError, match="humanoid"):
        replace(preset("pendulum"), end_stones=(3, 5))
