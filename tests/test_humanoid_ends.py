"""Layouts that end (task.py ``StonesTask.end_stones``, session 54): the same episode up to the drawn last stone, no
stone after it, the target held on it without a stall, and a walk told where its layout ends observes what a walk
trained on such layouts saw there."""

from dataclasses import replace
from pathlib import Path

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
        # stood on, the last stone counts as reached, though the target never advances past it
        for i in np.flatnonzero(~done):
            assert infos[i]["stones_reached"] == (3 if env.task.bonus_paid[i] and env.task.target[i] == 3
                                                  else env.task.target[i] - 1)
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


def walk_to_first_arrivals(env, walker, obs, steps=400):
    """Step the walker until every row has arrived on stone 1 (its target is 2) or ``steps`` run out."""
    for _ in range(steps):
        obs, _, done, infos = env.step(mean_action(walker, obs))
        assert not done.any(), "the shipped walker falls at level 0 before its first arrival"
        if (env.task.target >= 2).all():
            return obs, infos
    raise AssertionError(f"no arrival on stone 1 in {steps} steps: targets {env.task.target}")


@pytest.mark.parametrize("ahead", [0, 1])
def test_a_layout_ended_mid_walk_holds_its_stone_with_no_progress_jump(ahead):
    walker = PPO.load(EXPERT, device="cpu")
    env = batch(0)
    obs, _ = walk_to_first_arrivals(env, walker, env.reset())
    rows = np.array([0, 2])
    end = env.task.target[rows] - 1 + ahead
    told = env.task.observe(env.physics, rows, last=end)  # stop_walk(ended=True, told_ahead=ahead)'s view
    np.testing.assert_array_equal(env.end_layout(rows, ahead), told)
    assert env.task.last[rows].tolist() == end.tolist() == env.task.target[rows].tolist()
    assert env.alarm_ends == 2 and (env.task.last[[1, 3]] == N_STONES - 1).all()
    obs[rows] = told
    env.task.stall_steps = 60  # the walker, never taught to stop, walks off the held stone and stalls
    progress, paid = [], np.zeros(2)
    for t in range(300):
        obs, _, done, infos = env.step(mean_action(walker, obs))
        progress.append(infos[0]["reward_terms"]["progress"])
        if t == 0:  # the stone arrived on stays reached, whichever stone the layout now ends at
            assert [infos[i]["stones_reached"] for i in rows] == [1, 1]
        paid += [infos[i]["reward_terms"]["step_bonus"] for i in rows]
        if done[rows].any():
            break
        assert (env.task.target[rows] == end).all()  # held, as on a layout drawn to end there
    # d_prev was taken afresh: measured to the stone after the target, the first step would pay ~gap / dt (~40)
    assert abs(progress[0]) < 5.0
    over = int(done[rows].sum())
    assert over > 0 and not done[[1, 3]].any()  # the rows walking on do not stall
    assert env.alarm_outcomes == [over, 0, over * (t + 1)]  # episodes over after an end, up to the limit, steps
    if ahead == 0:
        assert (paid == 0).all()  # the stone stood on paid its step bonus at the arrival
    with pytest.raises(ValueError, match="target or the stone before"):
        env.task.end_layout(env.physics, np.array([1]), env.task.target[[1]] + 1)  # beyond the target
    with pytest.raises(ValueError, match="ahead"):
        env.end_layout([1], 2)


def test_a_layout_ended_at_a_target_already_touched_passes_the_stone_before_it():
    """The pass a target's advance would have counted for the stone before it (curriculum.py "pass"), counted when an
    end makes that target a last stone, which never advances; nothing for a row ended back on the stone it stands
    on (passed at its arrival) or at a target not touched yet (its first touch counts it, as on any last stone)."""
    env = batch(5)
    env.reset()
    task = env.task
    task.target[:] = 5
    task.bonus_paid[:] = [True, True, False, False]
    assert (task.cell[:, 4] >= 0).all()  # drawn stones
    expected = task.cell_reached.copy()
    np.add.at(expected, task.cell[[0], 4], 1)
    task.end_layout(env.physics, np.array([0, 1, 2]), np.array([5, 4, 5]))
    np.testing.assert_array_equal(task.cell_reached, expected)
    assert task.stones_reached().tolist() == [5, 4, 4, 4]


def fake_model(policy, env):
    from types import SimpleNamespace

    return SimpleNamespace(policy=policy, observation_space=env.observation_space, num_timesteps=0,
                           get_env=lambda: env, logger=None)


def walk_with_alarms(cfg, policy=None, steps=400):
    """The shipped walker at level 0 with ``alarm_end_callback(cfg)`` after each step, its model's critic
    ``policy`` (default the walker's), to every row's first arrival: each arrival checked as it comes."""
    from chunkrl.envs.humanoid_stones.probe import values
    from chunkrl.experts.ppo import alarm_end_callback

    walker = PPO.load(EXPERT, device="cpu")
    env = batch(0)
    model = fake_model(walker.policy if policy is None else policy, env)
    judge = model if cfg.alarm_critic is None else PPO.load(cfg.alarm_critic, device="cpu")
    cb = alarm_end_callback(cfg)
    cb.init_callback(model)
    obs = env.reset()
    cb.on_training_start({}, {})
    seen, ended = np.zeros(4, bool), np.zeros(4, bool)
    for _ in range(steps):
        obs, _, done, _ = env.step(mean_action(walker, obs))
        assert not done.any()
        plain = obs.copy()
        arrived = ~seen & (env.task.target == 2)
        cb.update_locals({"new_obs": obs, "dones": done})
        cb.on_step()
        if arrived.any():
            alarm = values(judge, plain[arrived]) < cfg.alarm_end
            np.testing.assert_array_equal(env.task.last[arrived] == 1, alarm)  # ended on the stone arrived on
            # the rows act next on the view of a layout that ends at stone 1 (or the plain one)
            np.testing.assert_array_equal(obs[arrived], env.task.observe(env.physics, np.flatnonzero(arrived)))
            assert np.array_equal(obs[arrived][alarm], plain[arrived][alarm]) == (not alarm.any())
            ended[arrived] = alarm
        seen |= arrived
        if seen.all():
            break
    assert seen.all() and env.alarm_ends == ended.sum()
    return ended


@pytest.mark.parametrize("threshold,ends", [(1e9, True), (-1e9, False)])
def test_the_alarm_callback_ends_a_layout_at_an_arrival_whose_value_is_below_the_threshold(threshold, ends):
    assert (walk_with_alarms(replace(preset("humanoid"), alarm_end=threshold)) == ends).all()


def test_a_frozen_alarm_critic_decides_the_alarms_not_the_trained_model():
    import torch

    class Confident:  # a trained critic that sees no danger anywhere
        def predict_values(self, obs):
            return torch.full((len(obs), 1), 1e12)

    cfg = replace(preset("humanoid"), alarm_end=1e9)
    assert not walk_with_alarms(cfg, Confident()).any()
    assert walk_with_alarms(replace(cfg, alarm_critic=str(EXPERT)), Confident()).all()


def test_alarm_end_is_a_humanoid_setting_with_a_share_in_0_1():
    with pytest.raises(ValueError, match="humanoid"):
        replace(preset("pendulum"), alarm_end=100.0)
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match="alarm_end_share"):
            replace(preset("humanoid"), alarm_end=100.0, alarm_end_share=bad)
    with pytest.raises(ValueError, match="needs alarm_end"):
        replace(preset("humanoid"), alarm_critic=str(EXPERT))
    from chunkrl.errors import ChunkRLError
    from chunkrl.experts.ppo import alarm_end_callback

    with pytest.raises(ChunkRLError, match="cannot load alarm_critic"):
        alarm_end_callback(replace(preset("humanoid"), alarm_end=100.0, alarm_critic="no/such/model.zip"))


def test_the_alarm_critic_is_recorded_relative_to_the_run_and_found_from_any_working_directory(tmp_path,
                                                                                              monkeypatch):
    import os

    from chunkrl.errors import ChunkRLError
    from chunkrl.experts import ppo

    class Written(Exception):
        pass

    def write_config(out, cfg, kind):  # train_expert stops where it would write the new run's config
        raise Written(cfg.alarm_critic)

    monkeypatch.setattr(ppo, "write_config", write_config)
    monkeypatch.chdir(EXPERT.parent.parent)  # the critic given relative to the working directory
    given = f"{EXPERT.parent.name}/{EXPERT.name}"
    run = tmp_path / "runs" / "alarm"
    cfg = replace(preset("humanoid"), total_timesteps=1)
    with pytest.raises(ChunkRLError, match="no such file"):
        ppo.train_expert(cfg, run, alarm_end=100.0, alarm_critic="expert/no-such-model.zip")
    assert not run.exists()  # refused before a run directory is made
    with pytest.raises(Written) as written:
        ppo.train_expert(cfg, run, alarm_end=100.0, alarm_critic=given)
    recorded = written.value.args[0]
    assert not os.path.isabs(recorded) and recorded != given
    monkeypatch.chdir(tmp_path)  # elsewhere: the run finds its critic
    assert ppo.alarm_critic_path(recorded, run).resolve() == EXPERT.resolve()
    # a run configured before the critic was recorded run-relative: the path as given, from where it was given
    assert ppo.alarm_critic_path(given, run) == Path(given)
    monkeypatch.chdir(EXPERT.parent.parent)
    ppo.alarm_end_callback(replace(preset("humanoid"), alarm_end=100.0, alarm_critic=given), run)  # loads


def test_the_alarm_settings_are_train_expert_flags_a_resume_may_change(train_expert_overrides):
    from chunkrl.experts.ppo import RESUME_OVERRIDES

    got = train_expert_overrides(["train-expert", "--task", "humanoid", "--out", "unused", "--resume",
                                  "--alarm-end", "300", "--alarm-end-ahead", "1", "--alarm-end-share", "0.5",
                                  "--alarm-critic", str(EXPERT)])
    want = {"alarm_end": 300.0, "alarm_end_ahead": 1, "alarm_end_share": 0.5, "alarm_critic": str(EXPERT)}
    assert {k: got.get(k) for k in want} == want and set(want) <= set(RESUME_OVERRIDES)


def test_stand_eval_summarises_how_long_the_stops_held(script):
    module = script("stand_eval")
    walk = {"returns": [3000.0, 900.0, 1500.0], "lengths": [1000, 300, 500], "stopped_at": [200, -1, 450],
            "fell": [False, True, True], "stones": [5, 9, 12]}
    s = module.summarise(walk)
    assert s["stop_rate"] == pytest.approx(2 / 3) and s["fall_rate_after_stop"] == 0.5
    assert s["median_steps_up_after_stop"] == 425.0  # 800 and 50 steps after the stops; the walk on is not one
    assert module.summarise({**walk, "stopped_at": [-1] * 3})["median_steps_up_after_stop"] is None


def test_arrival_values_bands_count_the_falls_within_60_and_150_steps(script):
    av = script("arrival_values")
    value = np.array([-5.0, 100.0, 120.0, 200.0, 500.0])
    left = np.array([10.0, 70.0, np.inf, 20.0, 149.0])
    got = {(b["v_lo"], b["v_hi"]): b for b in av.bands(value, left)}
    assert list(got) == [(-np.inf, 0.0), (0.0, 150.0), (150.0, 300.0), (450.0, 600.0)]  # no arrival in 300-450
    assert got[(0.0, 150.0)] == {"v_lo": 0.0, "v_hi": 150.0, "arrivals": 2, "fell_within_60": 0.0,
                                 "fell_within_150": 0.5}
    assert got[(450.0, 600.0)]["fell_within_150"] == 1.0 and got[(-np.inf, 0.0)]["fell_within_60"] == 1.0
