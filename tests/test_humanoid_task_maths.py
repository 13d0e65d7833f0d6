"""The humanoid task's compiled per-step maths against a plain numpy transcription of the rules.

The oracle below is the task's earlier numpy implementation (sessions 3-6), written from
allsteps.md "Observation" and "Reward and termination"; the compiled loops in task.py
replaced it for speed and must give the same numbers: observations bit for bit, reward
terms to rounding, the same targets, falls and cell counts.
"""

import mujoco
import numpy as np
import pytest

from chunkrl.envs.humanoid_stones import task as T
from chunkrl.envs.humanoid_stones.env import drop_height
from chunkrl.envs.humanoid_stones.physics import SENSOR_FEET_COM, SENSOR_FEET_POS, SENSOR_ROOT_POS, SENSOR_ROOT_QUAT
from chunkrl.envs.humanoid_stones.stones import GRID, N_STONES
from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv

FIELDS = ("top", "tilt", "cell", "target", "last", "contact_run", "bonus_paid", "prev_dist", "since_progress", "steps",
          "cell_reached", "cell_failed")


def rpy(quat):
    w, x, y, z = quat.T
    return np.stack([np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
                     np.arcsin(np.clip(2 * (w * y - z * x), -1, 1)),
                     np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))], axis=1)


def readings(task, physics):
    s, n = physics.sensordata, task.n
    counts = s[:, task.contacts].reshape(n, 2, task.n_slots) > 0
    feet = s[:, SENSOR_FEET_POS].reshape(n, 2, 3)
    root = s[:, SENSOR_ROOT_POS]
    # ALLSTEPS's points (task.TERMINATIONS): 0.08 m up the chest's own z axis, the feet's centres of mass
    w, x, y, z = s[:, SENSOR_ROOT_QUAT].T
    chest_z_axis = np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=1)
    base = root + T.TALL_ROOT_OFFSET * chest_z_axis
    com = s[:, SENSOR_FEET_COM].reshape(n, 2, 3)
    return dict(qpos=physics.qpos, qvel=physics.qvel, root=root, feet=feet, com=com, touch=counts.any(axis=2),
                ang=rpy(s[:, SENSOR_ROOT_QUAT]), height=root[:, 2] - feet[:, :, 2].min(axis=1),
                tall_height=base[:, 2] - com[:, :, 2].min(axis=1),
                scaled=2.0 * (physics.qpos[:, task.qadr] - task.lo) / (task.hi - task.lo) - 1.0,
                counts=counts)


def observe_reference(task, st, ph):
    rows = np.arange(task.n)
    yaw = ph["ang"][:, 2]
    c, s = np.cos(yaw), np.sin(yaw)
    v = ph["qvel"][:, 0:3]
    vel = np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], v[:, 2]], axis=1)
    robot = np.concatenate([ph["height"][:, None], vel, ph["ang"][:, :2], ph["scaled"],
                            0.1 * ph["qvel"][:, task.vadr], ph["touch"].astype(float)], axis=1)
    parts = [np.clip(robot, -5.0, 5.0)]
    tk = np.minimum(st["target"], st["last"])  # a layout that ends holds its target on the last stone
    stones = [np.minimum(tk + k, st["last"]) for k in range(T.OBS_TARGETS)]
    if task.observe_behind:  # the later version's extra stone, appended
        stones.append(tk - 1)
    for i in stones:
        d = st["top"][rows, i] - ph["root"]
        dist = np.hypot(d[:, 0], d[:, 1])
        angle = np.arctan2(d[:, 1], d[:, 0]) - yaw
        parts.append(np.stack([np.sin(angle) * dist, np.cos(angle) * dist, d[:, 2],
                               st["tilt"][rows, i, 0], st["tilt"][rows, i, 1]], axis=1))
    return np.concatenate(parts, axis=1).astype(np.float32)


def reward_reference(task, st, ph, actions):
    """One control step's terms; updates the task arrays ``st`` as the task does."""
    rows = np.arange(task.n)
    tgt = st["target"]
    touch_target = ph["counts"][rows, :, tgt % task.n_slots].any(axis=1)
    last = st["last"]
    nxt = lambda k: np.minimum(k + 1, last)
    dist = np.hypot(*(st["top"][rows, nxt(tgt), :2] - ph["root"][:, :2]).T)
    terms = {"progress": (st["prev_dist"] - dist) / T.DT}
    qdot = ph["qvel"][:, task.model.jnt_dofadr[task.model.actuator_trnid[:, 0]]]  # the joint each actuator drives
    terms["energy"] = -(T.ENERGY_VEL_COEF * np.abs(actions * 0.1 * qdot).mean(axis=1)
                        + T.ENERGY_ACT_COEF * (actions ** 2).mean(axis=1))
    centre = st["top"][rows, tgt, :2]
    point = ph["com"] if task.step_point == "com" else ph["feet"]  # T.STEP_POINTS: 0.07 m apart
    fd = np.hypot(*(point[:, :, :2] - centre[:, None, :]).transpose(2, 0, 1)).min(axis=1)
    pay = touch_target & ~st["bonus_paid"]
    terms["step_bonus"] = np.where(pay, T.STEP_BONUS * np.exp(-fd / T.STEP_BONUS_SCALE), 0.0)
    st["bonus_paid"] |= pay
    # nothing comes after the last stone to pass it: its first touch passes the stone before
    st["last_touched"] = pay & (tgt == last)
    c = st["cell"][rows, tgt - 1]
    np.add.at(st["cell_reached"], c[st["last_touched"] & (c >= 0)], 1)
    # T.ADVANCES: "later" needs unbroken contact, "paper" counts every step with a foot on the target
    over_breaks = task.advance == "paper"
    broke = ~touch_target & (st["contact_run"] > 0)
    st["broken"] = st.get("broken", np.zeros(task.n, bool)) | (broke if over_breaks else False)
    st["contact_run"] = np.where(touch_target, st["contact_run"] + 1, st["contact_run"] if over_breaks else 0)
    need = T.PAPER_CONTACT_FRAMES if over_breaks else T.CONTACT_STEPS_TO_ADVANCE
    reached = touch_target & (st["contact_run"] >= need) & (tgt < last)
    st["advanced_after_break"] = reached & st["broken"]
    st["broken"] &= ~reached
    near = np.hypot(*(ph["root"][:, :2] - centre).T) < T.TARGET_BONUS_RADIUS
    terms["target_bonus"] = np.where((tgt == last) & near, T.TARGET_BONUS, 0.0)
    v = ph["qvel"][:, 0:3] if task.speed_penalty == "3d" else ph["qvel"][:, 0:2]  # T.SPEED_PENALTIES
    terms["speed"] = -np.maximum(np.linalg.norm(v, axis=1) - T.SPEED_LIMIT, 0.0)
    floor = np.minimum(st["top"][rows, tgt - 1, 2], st["top"][rows, tgt, 2]) + T.FELL_MARGIN
    tall = ph["tall_height"] if task.termination == "allsteps" else ph["height"]
    fell = (tall <= T.TALL_HEIGHT) | (ph["root"][:, 2] < floor)
    terms["tall"] = np.where(fell, T.FALL_PENALTY, T.TALL_BONUS)
    roll, pitch = ph["ang"][:, 0], ph["ang"][:, 1]
    bad_pitch = ~((T.PITCH_OK[0] < pitch) & (pitch < T.PITCH_OK[1]))
    bad_roll = ~((T.ROLL_OK[0] < roll) & (roll < T.ROLL_OK[1]))
    terms["posture"] = -(np.where(bad_pitch, np.abs(pitch), 0.0) + np.where(bad_roll, np.abs(roll), 0.0))
    terms["joints"] = -T.JOINT_LIMIT_COST * (np.abs(ph["scaled"]) > T.JOINT_LIMIT_FRACTION).sum(axis=1)
    st["target"] = np.where(reached, tgt + 1, tgt)
    st["contact_run"] = np.where(reached, 0, st["contact_run"])
    st["bonus_paid"] &= ~reached
    after = np.hypot(*(st["top"][rows, nxt(st["target"]), :2] - ph["root"][:, :2]).T)
    st["prev_dist"] = np.where(reached, after, dist)
    # standing on the last stone is the walk's end, not a stall
    st["since_progress"] = np.where(reached | ((tgt == last) & touch_target), 0, st["since_progress"] + 1)
    if task.stall_steps is not None:
        fell = fell | (st["since_progress"] >= task.stall_steps)
    c = st["cell"][rows, np.maximum(st["target"] - 2, 0)]  # reaching k passes k - 1
    np.add.at(st["cell_reached"], c[reached & (st["target"] >= 2) & (c >= 0)], 1)
    # a fall fails the target and the stone stood on, but for a last stone touched (the one before it is passed)
    on_last = (st["target"] == last) & st["bonus_paid"]
    st["fell_on_last"] = fell & on_last
    for back in (0, 1):
        c = st["cell"][rows, np.maximum(st["target"] - back, 0)]
        np.add.at(st["cell_failed"], c[fell & (st["target"] >= back) & (c >= 0) & ~(on_last & (back == 1))], 1)
    truncated = ~fell & (st["steps"] >= T.MAX_STEPS)
    return np.stack([terms[k] for k in T.TERMS], axis=1), fell, truncated


@pytest.mark.parametrize("level,behind,termination,step_point,speed,start,advance",
                         [(1, False, "allsteps", "com", "3d", "running", "later"),
                          (5, False, "frames", "ankle", "horizontal", "rest", "later"),
                          (5, True, "allsteps", "com", "3d", "rest", "later"),
                          (1, False, "allsteps", "com", "3d", "rest", "paper")])
def test_compiled_task_maths_match_the_numpy_rules(level, behind, termination, step_point, speed, start, advance):
    n = 24
    venv = HumanoidStonesVecEnv(n, seed=3, curriculum_level=level, stall_steps=60, observe_behind=behind,
                                termination=termination, step_point=step_point, speed_penalty=speed, start=start,
                                advance=advance)
    assert venv.observation_space.shape == ((T.OBS_DIM_BEHIND if behind else T.OBS_DIM),)
    venv.task.cell_probs = np.full((GRID, GRID), 1.0 / GRID ** 2) if level == 5 else None
    task, physics = venv.task, venv.physics
    venv.reset()
    rng = np.random.default_rng(0)
    arrivals = falls = over_3d = advances = advances_after_break = last_touches = falls_on_last = 0
    broken = np.zeros(n, bool)
    for step in range(250):
        actions = rng.uniform(-0.4, 0.4, (n, 21))
        if step % 50 == 0:  # a few rows near the end of their sequence or of the episode
            task.target[:3], task.last[:3] = N_STONES - 1 - np.arange(3) % 2, N_STONES - 1
            task.steps[3:5] = T.MAX_STEPS - 1
        if step % 50 == 25:  # a few rows dropped onto their target: arrivals and step bonuses
            task.end_layout(physics, np.array([0]), task.target[:1].copy())  # row 0's layout ends at its target
            for i in (0, 5, 6, 7):  # row 0 onto that last stone
                top = task.top[i, task.target[i]]
                physics.qpos[i, 0:2], physics.qpos[i, 2] = top[:2], drop_height(venv.model) + top[2]
                physics.qvel[i] = 0.0
            # as if they had stood on their target before: the paper's count goes on after the drop's break
            task.contact_run[5:8] = T.PAPER_CONTACT_FRAMES - 3
        physics.step(actions)
        task.steps += 1
        st = {k: np.copy(getattr(task, k)) for k in FIELDS} | {"broken": broken}
        ph = readings(task, physics)
        target_before = task.target.copy()
        terms_ref, fell_ref, trunc_ref = reward_reference(task, st, ph, actions)
        obs_ref = observe_reference(task, st, ph)
        reward, terms, fell, truncated = task.reward(physics, actions)
        np.testing.assert_allclose(terms, terms_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(reward, terms_ref.sum(axis=1), rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(fell, fell_ref)
        np.testing.assert_array_equal(truncated, trunc_ref)
        for k in FIELDS:
            np.testing.assert_array_equal(getattr(task, k), st[k], err_msg=k)
        np.testing.assert_array_equal(task.observe(physics), obs_ref)
        arrivals += int((terms[:, T.TERMS.index("step_bonus")] > 0).sum())
        advances += int((task.target > target_before).sum())
        advances_after_break += int(st["advanced_after_break"].sum())
        last_touches += int(st["last_touched"].sum())
        falls_on_last += int(st["fell_on_last"].sum())
        broken = st["broken"]
        falls += int(fell.sum())
        # the 3d rule differs from the horizontal one where the vertical speed tips the sum over the limit
        over_3d += int(((np.linalg.norm(ph["qvel"][:, 0:3], axis=1) > T.SPEED_LIMIT)
                        & (np.linalg.norm(ph["qvel"][:, 0:2], axis=1) <= T.SPEED_LIMIT)).sum())
        for i in np.flatnonzero(fell | truncated):
            venv._reset_one(i)
            broken[i] = False
        # the rows just reset, as the vec env observes them
        rows = np.flatnonzero(fell | truncated)
        if rows.size:
            full = observe_reference(task, {k: getattr(task, k) for k in FIELDS}, readings(task, physics))
            np.testing.assert_array_equal(task.observe(physics, rows), full[rows])
    # the comparison covered ends of episodes, step bonuses and speeds the two speed rules tell apart
    assert falls > 10 and arrivals > 0 and over_3d > 0 and advances > 0
    # and last stones touched, then fallen from (each passes the stone before it, which the fall then leaves alone)
    assert last_touches > 0 and falls_on_last > 0, (last_touches, falls_on_last)
    # and, for the paper's rule, targets that advanced on contact counted across a break (where "later" restarts)
    assert (advances_after_break > 0) == (advance == "paper")


def test_the_stone_behind_is_the_one_stood_on_then_the_one_just_touched():
    """65 values: the 60 of the paper version unchanged, then the stone behind the target. At a
    reset that is stone 0 under the feet (straight below the root); once the target advances, it
    is the stone just touched (the old target)."""
    from chunkrl.envs.humanoid_stones.env import HumanoidStonesEnv

    paper, later = HumanoidStonesEnv(curriculum_level=5), HumanoidStonesEnv(curriculum_level=5, observe_behind=True)
    assert later.observation_space.shape == (T.OBS_DIM_BEHIND,) and T.OBS_DIM_BEHIND == T.OBS_DIM + 5
    o60, _ = paper.reset(seed=7)
    o65, _ = later.reset(seed=7)
    np.testing.assert_array_equal(o65[:T.OBS_DIM], o60)
    root = later.root_pos
    assert o65[T.OBS_DIM:T.OBS_DIM + 2] == pytest.approx([0.0, 0.0], abs=0.02)  # below the root
    assert o65[T.OBS_DIM + 2] == pytest.approx(later.stone_tops[0, 2] - root[2])
    # the target advances (as after 2 steps of contact): the old target's values move behind
    before = later.task.observe(later.physics)[0]
    later.task.target[0] += 1
    after = later.task.observe(later.physics)[0]
    np.testing.assert_array_equal(after[T.OBS_DIM:], before[T.OBS_ROBOT:T.OBS_ROBOT + 5])
    np.testing.assert_array_equal(after[T.OBS_ROBOT:T.OBS_ROBOT + 5], before[T.OBS_ROBOT + 5:T.OBS_ROBOT + 10])


def test_the_tall_rule_measures_on_allsteps_points_or_on_the_body_frames():
    """ALLSTEPS ends an episode when its base (0.08 m above our chest's centre) is within 0.7 m of
    the lower foot's centre of mass; on the v1 body (sessions 1-23) the body frames (sessions 1-22)
    read ~0.155 m less for an upright body on flat feet, so a chest lowered to a frames height of
    0.65 m has fallen by that measure and not by ALLSTEPS's. On ALLSTEPS's body the ankle frame is on
    the sole capsules' axis, so the two differ by the base's 0.08 m only."""
    from dataclasses import replace

    from chunkrl.experts.ppo import preset

    ends = {}
    for rule in T.TERMINATIONS:
        venv = HumanoidStonesVecEnv(2, seed=0, curriculum_level=0, termination=rule, body="v1", start="rest")
        venv.reset()
        ph = venv.task.read(venv.physics)
        gap = ph.tall_height - ph.height
        assert np.all((0.14 < gap) & (gap < 0.17)), gap  # 0.08 + the ankle frame's 0.075 above the capsules' axis
        s = venv.physics.sensordata
        lower = ph.height - 0.65  # lower the chest's reading (numbers only: the rule reads these sensors)
        s[:, SENSOR_ROOT_POS.start + 2] -= lower
        assert np.allclose(venv.task.read(venv.physics).height, 0.65)
        venv.task.target[:] = 1
        _, terms, fell, _ = venv.task.reward(venv.physics, np.zeros((2, 21)))
        ends[rule] = (fell, venv.task.fall_cause.copy(), terms[:, T.TERMS.index("tall")])
    assert np.all(ends["frames"][0]) and np.all(ends["frames"][1] == T.FALL_CAUSES.index("toppled"))
    assert not np.any(ends["allsteps"][0]) and np.all(ends["allsteps"][2] == T.TALL_BONUS)
    venv = HumanoidStonesVecEnv(2, seed=0, curriculum_level=0, start="rest")  # flat feet: the frames' offset alone
    venv.reset()
    ph = venv.task.read(venv.physics)
    gap = ph.tall_height - ph.height
    assert np.all(np.abs(gap - 0.08) < 0.005), gap  # reset noise tilts the chest a little
    with pytest.raises(ValueError, match="termination"):
        T.StonesTask(venv.model, 1, 0, termination="pelvis")
    with pytest.raises(ValueError, match="step_point"):
        T.StonesTask(venv.model, 1, 0, step_point="toe")
    with pytest.raises(ValueError, match="step_point"):
        replace(preset("humanoid"), step_point="toe")
    with pytest.raises(ValueError, match="termination"):
        replace(preset("humanoid"), termination="pelvis")


def test_a_run_config_written_before_the_termination_field_reads_as_frames(tmp_path):
    import json
    from dataclasses import asdict

    from chunkrl.experts.ppo import preset, read_run_config

    cfg = asdict(preset("humanoid"))
    assert cfg["termination"] == "allsteps"  # new runs: ALLSTEPS's rule
    old = {k: v for k, v in cfg.items() if k != "termination"}
    for name, config, rule in (("old", old, "frames"), ("new", cfg, "allsteps")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "config.json").write_text(json.dumps({"kind": "ppo-expert", "config": config}))
        got = read_run_config(tmp_path / name)
        assert got.termination == rule and got.env_kwargs()["termination"] == rule


def test_a_run_config_written_before_session_25_reads_its_old_task_rules(tmp_path):
    """Runs configured before session 25 paid the step bonus on the ankle frame, penalised the
    horizontal speed and reset from the rest pose; new ones follow ALLSTEPS's code (the foot's centre
    of mass, the 3D speed, the running start), and the run's env is built so."""
    import json
    from dataclasses import asdict, replace

    from chunkrl.experts.ppo import make_vec, preset, read_run_config

    fields = ("step_point", "speed_penalty", "start")
    cfg = asdict(preset("humanoid"))
    assert tuple(cfg[f] for f in fields) == ("com", "3d", "running")
    old = {k: v for k, v in cfg.items() if k not in fields}
    for name, config, rules in (("old", old, ("ankle", "horizontal", "rest")), ("new", cfg, ("com", "3d", "running"))):
        (tmp_path / name).mkdir()
        (tmp_path / name / "config.json").write_text(json.dumps({"kind": "ppo-expert", "config": config}))
        got = read_run_config(tmp_path / name)
        assert tuple(getattr(got, f) for f in fields) == rules
        assert tuple(got.env_kwargs()[f] for f in fields) == rules
        venv = make_vec(replace(got, n_envs=1))
        assert tuple(getattr(venv.venv.task, f) for f in fields) == rules
        venv.close()
    for field in fields:
        with pytest.raises(ValueError, match=field):
            replace(preset("humanoid"), **{field: "sideways"})
        with pytest.raises(ValueError, match=field):  # a humanoid rule on another task
            replace(preset("pendulum"), **{field: dict(zip(fields, ("ankle", "horizontal", "rest")))[field]})


def test_the_paper_target_rule_is_a_run_setting_that_reaches_the_env_and_old_configs_read_later(tmp_path):
    """ADVANCES: every run before session 57 advanced its target after 2 steps of unbroken contact, so a config.json
    without the field reads "later" and its env kwargs stay as they were; "paper" is recorded, reaches the trained
    env and the single env a policy is evaluated on, and bad values are refused."""
    import json
    from dataclasses import asdict, replace

    from chunkrl.envs import make_env
    from chunkrl.experts.ppo import make_vec, preset, read_run_config
    from chunkrl.runtime.build import policy_env_kwargs, policy_setting

    cfg = asdict(preset("humanoid"))
    assert cfg["advance"] == "later"
    for name, config, rule in (("old", {k: v for k, v in cfg.items() if k != "advance"}, "later"),
                               ("paper", cfg | {"advance": "paper"}, "paper")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "config.json").write_text(json.dumps({"kind": "ppo-expert", "config": config}))
        got = read_run_config(tmp_path / name)
        assert got.advance == rule
        assert got.env_kwargs().get("advance", "later") == rule and ("advance" in got.env_kwargs()) == (rule != "later")
        venv = make_vec(replace(got, n_envs=1))
        assert venv.venv.task.advance == rule and venv.venv.task._advance_args() == (
            (T.PAPER_CONTACT_FRAMES, True) if rule == "paper" else (T.CONTACT_STEPS_TO_ADVANCE, False))
        venv.close()
        assert make_env("humanoid", **got.env_kwargs()).unwrapped.task.advance == rule
        assert policy_setting(tmp_path / name, "advance") == rule  # what evaluate and the learners build
    # an exported bundle records its env: a paper-rule policy is evaluated on the paper's rule
    for rule in ("later", "paper"):
        bundle = tmp_path / f"bundle-{rule}"
        bundle.mkdir()
        env_kwargs = {"body": "allsteps", **({"advance": "paper"} if rule == "paper" else {})}
        (bundle / "manifest.json").write_text(json.dumps({"obs_dim": T.OBS_DIM_BEHIND, "env_kwargs": env_kwargs}))
        assert policy_env_kwargs("humanoid", bundle) == {"observe_behind": True, **env_kwargs}
    with pytest.raises(ValueError, match="advance"):
        replace(preset("humanoid"), advance="sometimes")
    with pytest.raises(ValueError, match="advance"):
        replace(preset("pendulum"), advance="paper")
    with pytest.raises(ValueError, match="advance"):
        HumanoidStonesVecEnv(1, advance="30")


def test_the_running_start_is_allsteps_pose_with_its_noise_at_rest_on_stone_0():
    """STARTS "running": every angle within RUNNING_NOISE of RUNNING_START (or at RUNNING_CLIP of its
    range where that binds: the knee and elbows at 0 in the pose), all velocities 0, the lowest sole
    point START_CLEARANCE above stone 0; "rest" keeps sessions 1-24's reset."""
    from chunkrl.envs.humanoid_stones.physics import hinge_joints, lowest_point

    venv = HumanoidStonesVecEnv(16, seed=5, curriculum_level=3, start="running")
    venv.reset()
    task, physics = venv.task, venv.physics
    q, qd = physics.qpos[:, task.qadr], physics.qvel
    u = 2.0 * (q - task.lo) / (task.hi - task.lo) - 1.0
    assert np.all(np.abs(u) <= T.RUNNING_CLIP + 1e-12)
    pose_u = np.clip(2.0 * (task.running_start - task.lo) / (task.hi - task.lo) - 1.0, -T.RUNNING_CLIP, T.RUNNING_CLIP)
    inside = np.abs(u) < T.RUNNING_CLIP - 1e-9
    assert np.all(np.abs(q - task.running_start)[inside] <= T.RUNNING_NOISE + 1e-12)
    assert np.all(np.abs(u - pose_u)[~inside] <= 2 * T.RUNNING_NOISE / (task.hi - task.lo).min() + 1e-9)
    knee = list(task.model.jnt_qposadr[hinge_joints(task.model)]).index(task.model.jnt_qposadr[task.model.joint("right_knee").id])
    assert np.isclose(q[:, knee], -np.pi / 8, atol=T.RUNNING_NOISE).all()
    assert (~inside).any() and np.all(qd == 0.0)  # some angle clipped (a knee or elbow near its limit)
    data = mujoco.MjData(task.model)
    for i in range(venv.num_envs):
        data.qpos[:] = physics.qpos[i]
        mujoco.mj_kinematics(task.model, data)
        assert lowest_point(task.model, data, task.sole_geoms) == pytest.approx(task.top[i, 0, 2] + T.START_CLEARANCE,
                                                                                abs=1e-9)
    rest = HumanoidStonesVecEnv(4, seed=5, curriculum_level=3, start="rest")
    rest.reset()
    assert np.all(np.abs(rest.physics.qpos[:, rest.task.qadr]) <= T.INIT_QPOS_NOISE + 1e-12)
    assert np.any(rest.physics.qvel != 0.0)


def test_a_run_config_written_before_the_body_field_reads_as_v1_and_policies_get_their_runs_body(tmp_path):
    """A humanoid run configured before session 24 trained the v1 body; evaluate builds a policy's
    env with its run's body (runtime/build.py policy_body): a run directory, a model.zip in one, a
    chunk policy distilled from it; with no config, the default body."""
    import json
    from dataclasses import asdict, replace

    from chunkrl.envs.humanoid_stones.env import BODY_DEFAULT
    from chunkrl.experts.ppo import preset, read_run_config
    from chunkrl.runtime.build import policy_body

    cfg = asdict(preset("humanoid"))
    assert cfg["body"] == BODY_DEFAULT == "allsteps"
    old = {k: v for k, v in cfg.items() if k != "body"}
    for name, config, body in (("old", old, "v1"), ("new", cfg, "allsteps")):
        run = tmp_path / name
        run.mkdir()
        (run / "config.json").write_text(json.dumps({"kind": "ppo-expert", "config": config}))
        (run / "model.zip").write_bytes(b"")
        assert read_run_config(run).body == body and read_run_config(run).env_kwargs()["body"] == body
        assert policy_body(run) == policy_body(run / "model.zip") == body
        chunk = tmp_path / f"chunk-{name}"
        chunk.mkdir()
        (chunk / "config.json").write_text(json.dumps({"expert": str(run)}))
        assert policy_body(chunk) == body
    bare = tmp_path / "bare"
    bare.mkdir()
    assert policy_body(bare) is None
    with pytest.raises(ValueError, match="body"):
        replace(preset("humanoid"), body="mannequin")
    with pytest.raises(ValueError, match="body"):
        HumanoidStonesVecEnv(1, body="mannequin")
