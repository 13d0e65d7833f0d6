"""The stander's environment and the walk that hands over to it (envs/humanoid_stones/stand.py): a snapshot start is
the walk's own state, the reward is the task's without the walking terms, and a hand-over to the walker itself is the
plain walk to the bit."""

import numpy as np
import pytest
from stable_baselines3 import PPO

from chunkrl.envs.humanoid_stones.probe import mean_action, put_row, take_row
from chunkrl.envs.humanoid_stones.stand import (WALK_TERMS, ScaleReward, StandVecEnv, collect_arrivals, stop_walk,
                                                told_observation)
from chunkrl.envs.humanoid_stones.task import TERMS
from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv
from chunkrl.runtime.build import policy_env_kwargs
from chunkrl.shipped import shipped_expert_dir

EXPERT = shipped_expert_dir("humanoid") / "model.zip"
ROWS = [10000 + i for i in range(4)]


@pytest.fixture(scope="module")
def walker():
    return PPO.load(EXPERT, device="cpu")


def batch(n: int) -> HumanoidStonesVecEnv:
    env = HumanoidStonesVecEnv(n, threads=1, curriculum_level=5, **policy_env_kwargs("humanoid", EXPERT))
    env.seed_rows(ROWS[:n])
    return env


def test_arrival_snapshots_restart_the_walk_where_it_was(walker):
    env = batch(4)
    arr = collect_arrivals(walker, env, steps=200)
    assert len(arr.snaps) >= 4 and arr.value.shape == arr.stone.shape == (len(arr.snaps),)
    assert (arr.stone >= 1).all()
    for r in range(4):  # each row's arrivals in order, one stone each, all before its fall (if it fell)
        mine = arr.row == r
        assert (np.diff(arr.step[mine]) > 0).all() and (np.diff(arr.stone[mine]) == 1).all()
        assert (arr.step[mine] < arr.fell_at[r]).all()
    # the walk goes on from a snapshot as it went on in the collection: replay the first row's walk to its second
    # arrival and compare the state with the snapshot taken there
    env.seed_rows(ROWS[:4])
    obs = env.reset()
    seen = 0
    for _ in range(200):
        before = env.task.target[0]
        obs, *_ = env.step(mean_action(walker, obs))
        if env.task.target[0] != before:
            seen += 1
            if seen == 2:
                break
    row0 = [s for s in arr.snaps if s[1]["steps"] == env.task.steps[0] and s[1]["target"] == env.task.target[0]]
    assert row0, "the second arrival of row 0 is among the snapshots"
    np.testing.assert_array_equal(row0[0][0]["state"], env.physics.get_row(0)["state"])


def test_stand_env_pays_the_task_reward_without_the_walking_terms_and_ends_at_its_horizon(walker):
    arr = collect_arrivals(walker, batch(4), steps=150)
    walk = [TERMS.index(t) for t in WALK_TERMS]
    # one step from a snapshot in the stand env and in a plain batch put at the same snapshot
    stand = StandVecEnv(batch(1), arr.snaps[:1], horizon=100)
    inner = batch(1)
    inner.reset()
    put_row(inner, 0, arr.snaps[0])
    o = stand.reset()
    np.testing.assert_array_equal(o, inner.task.observe(inner.physics))
    a = mean_action(walker, o)
    _, r, _, _ = stand.step(a)
    _, r_inner, _, info = inner.step(a)
    terms = np.array([info[0]["reward_terms"][t] for t in TERMS])
    assert terms[walk].any(), "the walk is under way: progress is not 0"
    assert r[0] == pytest.approx(float(np.delete(terms, walk).sum()), abs=1e-5)
    assert r[0] == pytest.approx(float(r_inner[0] - terms[walk].sum()), abs=1e-3)
    # other dropped terms leave the rest: without the tall bonus (never 0) the reward is that much lower
    untall = StandVecEnv(batch(1), arr.snaps[:1], horizon=100, dropped=(*WALK_TERMS, "tall"))
    untall.reset()
    _, r_untall, _, _ = untall.step(a)
    assert terms[TERMS.index("tall")] == 2.0
    assert r_untall[0] == pytest.approx(float(r[0] - 2.0), abs=1e-5)
    # a speed cost charges the root's horizontal speed on top, step by step
    fast = StandVecEnv(batch(1), arr.snaps[:1], horizon=100, speed_cost=2.0)
    fast.reset()
    _, r_fast, _, _ = fast.step(a)
    v = fast.inner.physics.qvel[0, :2]
    assert np.hypot(*v) > 0.3, "the walk is under way"
    assert r_fast[0] == pytest.approx(float(r[0] - 2.0 * np.hypot(*v)), abs=1e-4)
    # every episode ends by its horizon: a fall, or a time limit (bootstrapped by PPO)
    stand = StandVecEnv(batch(4), arr.snaps, horizon=5, seed=1)
    obs, ended = stand.reset(), np.zeros(4, bool)
    for _ in range(5):
        obs, _, done, infos = stand.step(mean_action(walker, obs))
        for i in np.flatnonzero(done & ~ended):
            assert infos[i]["TimeLimit.truncated"] == (not infos[i]["fell"])
            assert infos[i]["terminal_observation"].shape == obs[i].shape
        ended |= done
    assert ended.all()
    # a scaled stand env (session 53's fresh stander) is the same env with every reward times the scale
    plain, scaled = (StandVecEnv(batch(2), arr.snaps, horizon=3, seed=7) for _ in range(2))
    scaled = ScaleReward(scaled, 0.1)
    o_plain, o_scaled = plain.reset(), scaled.reset()
    for _ in range(4):  # past the horizon: a restart from the same drawn snapshot in both
        np.testing.assert_array_equal(o_plain, o_scaled)
        a = mean_action(walker, o_plain)
        o_plain, r_plain, d_plain, _ = plain.step(a)
        o_scaled, r_scaled, d_scaled, _ = scaled.step(a)
        np.testing.assert_allclose(r_scaled, 0.1 * r_plain, rtol=1e-6)
        np.testing.assert_array_equal(d_plain, d_scaled)
    with pytest.raises(ValueError):
        ScaleReward(plain, 0.0)
    # a speed curriculum starts from a snapshot's pose with its velocities scaled by one factor in the range
    snap_qvel = arr.snaps[0][0]["state"][plain.inner.physics._qvel]
    assert np.abs(snap_qvel).max() > 0.3, "the walk is under way"
    still = StandVecEnv(batch(1), arr.snaps[:1], horizon=3, speed_scale=(0.0, 0.0))
    still.reset()
    np.testing.assert_array_equal(still.inner.physics.qvel[0], 0.0)
    np.testing.assert_array_equal(still.inner.physics.qpos[0], arr.snaps[0][0]["state"][1:1 + still.inner.physics.nq])
    half = StandVecEnv(batch(1), arr.snaps[:1], horizon=3, speed_scale=(0.2, 0.6))
    half.reset()
    k = half.inner.physics.qvel[0] / np.where(snap_qvel == 0, np.nan, snap_qvel)
    k = k[np.isfinite(k)]
    assert 0.2 <= k[0] <= 0.6 and np.allclose(k, k[0])
    with pytest.raises(ValueError, match="speed_scale"):
        StandVecEnv(batch(1), arr.snaps[:1], horizon=3, speed_scale=(0.5, 0.2))


def test_a_told_stander_sees_the_stone_it_stands_on_as_the_last(walker):
    arr = collect_arrivals(walker, batch(4), steps=150)
    stand = StandVecEnv(batch(2), arr.snaps[:1], horizon=50, told=True)
    obs = stand.reset()
    task = stand.inner.task
    top = task.top.copy()
    plain = task.observe(stand.inner.physics)
    # 65 values: the robot (50), the target, the next stone, the stone behind the target (5 each); told, the target
    # and the next are the stone stood on, which is the stone behind the target in the plain view
    np.testing.assert_array_equal(plain[:, :50], obs[:, :50])
    for o in obs:
        np.testing.assert_allclose(o[50:55], o[60:65], atol=1e-6)
        np.testing.assert_allclose(o[55:60], o[60:65], atol=1e-6)
    assert np.abs(plain[:, 50:55] - obs[:, 50:55]).max() > 0.1, "the plain target is another stone"
    np.testing.assert_array_equal(task.top, top)  # the observation only: the layout is left as it was
    o, *_ = stand.step(mean_action(walker, obs))
    rows = np.arange(2)
    np.testing.assert_array_equal(o, told_observation(stand.inner, rows, stand.stand_stone[rows]))
    # told one stone ahead: the target (the next stone) is the last, so the next-stone slot repeats the target
    ahead = StandVecEnv(batch(1), arr.snaps[:1], horizon=50, told=True, told_ahead=1)
    o = ahead.reset()[0]
    np.testing.assert_allclose(o[50:55], plain[0, 50:55], atol=1e-6)
    np.testing.assert_allclose(o[55:60], o[50:55], atol=1e-6)
    assert np.abs(plain[0, 55:60] - o[55:60]).max() > 0.1, "the plain next stone is another"
    with pytest.raises(ValueError, match="told_ahead"):
        StandVecEnv(batch(1), arr.snaps[:1], horizon=50, told=True, told_ahead=-1)


def test_a_hand_over_to_the_walker_itself_is_the_plain_walk_and_stops_at_the_first_arrival(walker):
    env = batch(3)
    plain = stop_walk(walker, walker, env, float("-inf"), steps=300)
    assert plain["stopped_at"] == [-1, -1, -1]
    env.seed_rows(ROWS[:3])
    same = stop_walk(walker, walker, env, float("inf"), steps=300, first_stone=2)
    assert same["returns"] == plain["returns"] and same["stones"] == plain["stones"]
    # with an infinite threshold every row hands over on its arrival on stone 2
    assert all(s > 0 for s in same["stopped_at"])
    with pytest.raises(ValueError):
        StandVecEnv(env, [], horizon=10)
    with pytest.raises(ValueError):
        StandVecEnv(env, [take_row(env, 0)], horizon=10, speed_cost=-1.0)
    with pytest.raises(ValueError, match="cannot drop"):
        StandVecEnv(env, [take_row(env, 0)], horizon=10, dropped=("progress", "postur"))


class Recorder:
    """A stander that acts as ``model`` and keeps, at each call, the observations it was given and the plain ones of
    the same state (``env.task.observe``)."""

    def __init__(self, model, env):
        self.model, self.env, self.seen = model, env, []

    def predict(self, obs, deterministic=True):
        self.seen.append((obs.copy(), self.env.task.observe(self.env.physics)))
        return self.model.predict(obs, deterministic=deterministic)


def test_an_ended_stander_sees_the_layout_end_at_the_stone_of_the_stop(walker):
    # 65 values: the robot (50), the target, the next stone, the stone behind the target (5 each); after the
    # arrival on stone k the plain view is k+1, k+2, k
    for ahead in (0, 1):
        env = batch(2)
        rec = Recorder(walker, env)
        walk = stop_walk(walker, rec, env, float("inf"), steps=120, first_stone=2, ended=True, told_ahead=ahead)
        assert all(s > 0 for s in walk["stopped_at"]) and rec.seen
        checked = np.zeros(2, bool)
        for seen, plain in rec.seen:
            # the rows just handed over (others see the plain view), whose target is still the one after the stop's
            stood = (np.abs(seen - plain).max(axis=1) > 0) & ~checked
            checked |= stood
            if not stood.any():
                continue
            s, p = seen[stood], plain[stood]
            np.testing.assert_array_equal(s[:, :50], p[:, :50])
            np.testing.assert_allclose(s[:, 55:60], s[:, 50:55], atol=1e-6)  # the last stone: target and next
            if ahead == 0:  # ends at k: the target is k (plain behind), behind k - 1 (not told_observation's k)
                np.testing.assert_allclose(s[:, 50:55], p[:, 60:65], atol=1e-6)
                assert np.abs(s[:, 60:65] - p[:, 60:65]).max() > 0.1
            else:  # ends at k + 1: the plain target, behind k
                np.testing.assert_allclose(s[:, 50:55], p[:, 50:55], atol=1e-6)
                np.testing.assert_allclose(s[:, 60:65], p[:, 60:65], atol=1e-6)
        assert checked.all()
    with pytest.raises(ValueError, match="choose one"):
        stop_walk(walker, walker, batch(1), 0.0, steps=5, told=True, ended=True)
