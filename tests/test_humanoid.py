"""Humanoid stepping stones: physics sanity, the body as listed, reward terms, curriculum, restore."""

import math
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import chunkrl  # noqa: F401
from chunkrl.envs.humanoid_stones import stones
from chunkrl.envs.humanoid_stones.env import HumanoidStonesEnv, drop_height, landing_offset, leading_foot
from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv
from chunkrl.envs.state import get_state, set_state

RANGES = {"abdomen_z": (-35, 35), "abdomen_y": (-80, 15), "abdomen_x": (-25, 25)}
TORQUE = {"abdomen_z": 60, "abdomen_y": 80, "abdomen_x": 60}
for s in ("left", "right"):
    RANGES.update({f"{s}_hip_x": (-25, 5), f"{s}_hip_z": (-40, 35), f"{s}_hip_y": (-100, 20), f"{s}_knee": (-150, 0),
                   f"{s}_ankle": (-20, 40), f"{s}_shoulder_x": (-60, 100), f"{s}_shoulder_z": (-35, 120),
                   f"{s}_shoulder_y": (-60, 60), f"{s}_elbow": (0, 120)})
    TORQUE.update({f"{s}_hip_x": 80, f"{s}_hip_z": 60, f"{s}_hip_y": 100, f"{s}_knee": 90, f"{s}_ankle": 60,
                   f"{s}_shoulder_x": 60, f"{s}_shoulder_z": 60, f"{s}_shoulder_y": 50, f"{s}_elbow": 60})


@pytest.fixture(scope="module")
def env():
    return HumanoidStonesEnv()


def test_mass_and_height(env):
    m = env.model
    assert 59.0 <= m.body_mass.sum() <= 61.0
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    body = [g for g in range(m.ngeom) if not mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g).startswith("stone")]
    top = max(d.geom_xpos[g][2] + m.geom_rbound[g] * (m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE) for g in body)
    bottom = min(d.geom_xpos[g][2] - m.geom_size[g][0] for g in body if "foot" in mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g))
    assert 1.55 <= top - bottom <= 1.65


# Joint positions in the chest frame, rest pose (m), from ALLSTEPS's walker3d.xml (body offsets plus
# each joint's own pos): what the "allsteps" body must reproduce.
WALKER3D_JOINTS = {"abdomen_z": (0, 0, -0.175), "abdomen_x": (0, 0, -0.30), "right_hip_y": (0, -0.11, -0.38),
                   "left_hip_y": (0, 0.11, -0.38), "right_knee": (0, -0.11, -0.783), "right_ankle": (0, -0.11, -1.223),
                   "left_ankle": (0, 0.11, -1.223), "right_shoulder_x": (0, -0.23, 0.08),
                   "right_elbow": (0, -0.51, 0.08), "left_elbow": (0, 0.51, 0.08)}


# PyBullet's self-collision on walker3d.xml (URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS): its links are
# our bodies, but the chest's head and torso geoms are links of their own fixed to the chest; Bullet's
# (group, mask) come from contype/conaffinity, 3/3 unless listed.
WALKER3D_OWN_LINKS = ("head", "torso")
WALKER3D_MASKS = {"torso": (1, 1), "waist": (2, 2), "butt": (1, 1)}


def test_allsteps_self_contacts_are_pybullets_non_ancestor_pairs():
    """Every pair of the allsteps body's links neither of which is the other's ancestor, the masks
    allowing, and no other, is a contact pair (the head and torso, both fixed to the chest, left
    out); an arm hung into its own thigh touches it; no self-contact in a reset pose. v1 keeps its 16
    leg-leg pairs."""
    import itertools

    e = HumanoidStonesEnv(body="allsteps")
    m = e.model
    body = [g for g in range(m.ngeom) if not m.geom(g).name.startswith("stone")]
    link = {g: m.geom(g).name if m.geom(g).name in WALKER3D_OWN_LINKS else m.body(int(m.geom_bodyid[g])).name
            for g in body}
    parent = {m.body(b).name: m.body(int(m.body_parentid[b])).name for b in range(1, m.nbody)}
    parent.update({name: "chest" for name in WALKER3D_OWN_LINKS})

    def ancestors(name):
        out = set()
        while name in parent:
            name = parent[name]
            out.add(name)
        return out

    want = set()
    for a, b in itertools.combinations(body, 2):
        la, lb = link[a], link[b]
        (ga, ma), (gb, mb) = (WALKER3D_MASKS.get(m.geom(g).name, (3, 3)) for g in (a, b))
        if la != lb and la not in ancestors(lb) and lb not in ancestors(la) and ga & mb and gb & ma:
            want.add(frozenset((a, b)))
    want.discard(frozenset((m.geom("head").id, m.geom("torso").id)))
    got = {frozenset((int(m.pair_geom1[k]), int(m.pair_geom2[k]))) for k in range(m.npair)}
    assert got == want and len(got) == 141
    assert frozenset((m.geom("torso").id, m.geom("waist").id)) not in got  # overlapping; masked off
    d = mujoco.MjData(m)
    d.qpos[2] = 5.0  # in the air: only self-contacts
    for j, deg in (("right_shoulder_x", 90), ("right_hip_x", -25)):  # the arm down, the leg out under it
        d.qpos[m.jnt_qposadr[m.joint(j).id]] = math.radians(deg)
    mujoco.mj_forward(m, d)
    touching = {(m.geom(c.geom1).name, m.geom(c.geom2).name) for c in d.contact[:d.ncon]}
    assert ("right_hand", "right_thigh") in touching
    for seed in range(10):
        e.reset(seed=seed)
        mujoco.mj_forward(m, e.data)
        assert all(m.geom(c.geom2).name.startswith("stone") for c in e.data.contact[:e.data.ncon])
    assert HumanoidStonesEnv(body="v1").model.npair == 16


@pytest.mark.parametrize("body", ["allsteps", "v1"])
def test_bodies_joint_placement_mass_and_rest_height(body):
    """The allsteps body puts every joint where walker3d.xml does and weighs 60.0 kg (allsteps.md:
    density 1000); its soles touch z = 0 at rest (chest 1.268 m). v1 (sessions 1-23) keeps its own."""
    from chunkrl.envs.humanoid_stones.env import BODIES

    e = HumanoidStonesEnv(body=body)
    m, d = e.model, mujoco.MjData(e.model)
    mujoco.mj_forward(m, d)
    chest = d.xpos[m.body("chest").id]
    joints = {n: d.xanchor[m.joint(n).id] - chest for n in WALKER3D_JOINTS}
    if body == "allsteps":
        for n, want in WALKER3D_JOINTS.items():
            np.testing.assert_allclose(joints[n], want, atol=1e-9, err_msg=n)
        assert m.body_mass.sum() == pytest.approx(60.0, abs=0.05)
    else:  # v1: the hips 0.47 m below the chest, the ankles 1.20 m
        np.testing.assert_allclose(joints["right_hip_y"], (0, -0.09, -0.47), atol=1e-9)
        np.testing.assert_allclose(joints["right_ankle"], (0, -0.09, -1.20), atol=1e-9)
    soles = [g for g in range(m.ngeom) if "foot" in (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "")]
    assert min(d.geom_xpos[g][2] - m.geom_size[g][0] for g in soles) == pytest.approx(0.0, abs=1e-9)
    assert set(BODIES) == {"allsteps", "v1"}
    with pytest.raises(ValueError, match="body"):
        HumanoidStonesEnv(body="T-1000")


def test_21_hinges_with_listed_ranges_and_torques(env):
    m = env.model
    hinges = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    assert len(hinges) == 21 and m.nu == 21
    for j in hinges:
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
        lo, hi = np.rad2deg(m.jnt_range[j])
        assert (round(lo), round(hi)) == RANGES[name], name
    for a in range(m.nu):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a)
        assert m.actuator_gear[a, 0] == TORQUE[name] and tuple(m.actuator_ctrlrange[a]) == (-1, 1)
    assert m.opt.timestep == pytest.approx(1 / 240)


def test_env_checker_and_observation(env):
    check_env(HumanoidStonesEnv(), skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (60,) and np.all(np.abs(obs[:50]) <= 5)
    assert obs[0] == pytest.approx(env.height_above_lowest_foot(), rel=1e-5)
    assert obs[48:50].tolist() in ([0, 0], [1, 1], [0, 1], [1, 0])


def test_reward_is_the_sum_of_its_terms(env):
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(30):
        _, r, term, trunc, info = env.step(rng.uniform(-0.3, 0.3, 21))
        assert r == pytest.approx(sum(info["reward_terms"].values()), abs=1e-9)
        assert set(info["reward_terms"]) == {"progress", "energy", "step_bonus", "target_bonus", "speed", "tall", "posture", "joints"}
        if term or trunc:
            break


def test_100k_random_action_steps_no_nan_no_explosion():
    env = HumanoidStonesEnv(curriculum_level=5)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    episodes, unstable = 0, 0
    for _ in range(100_000):  # control steps (400k physics steps), ~80 s
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 21))
        assert math.isfinite(r) and np.all(np.isfinite(obs))
        blown = bool(info.get("nonfinite")) or np.abs(env.data.qvel).max() >= 1e3
        unstable += blown
        if blown:
            assert term  # a diverged simulation (MuJoCo's BADQACC reset, or a blow-up) ends the episode
        if term or trunc:
            assert np.all(np.isfinite(obs)) and np.all(np.isfinite(env.data.qvel))
            episodes += 1
            env.reset(seed=episodes)
    assert np.all(np.isfinite(env.data.qpos)) and np.abs(env.data.qvel).max() < 1e3
    assert episodes > 100
    # Measured (full random torques): with the body-frame fall rule of sessions 1-22, 1 divergence
    # in 4,835 episodes (~2,000 rad/s in the arm joints, then BADQACC); with ALLSTEPS's rule
    # (session 23: episodes last 24.6 steps, not 20.7), 2 in 4,059, each the step its episode
    # fell. Caught and ended, never silently continued. More would be a regression.
    assert unstable <= 3, unstable


def run(seed, n=80):
    env = gym.make("chunkrl/HumanoidStones-v0")
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(7)
    out = [obs]
    for _ in range(n):
        obs, r, term, trunc, _ = env.step(rng.uniform(-0.3, 0.3, 21))
        out.append(np.append(obs, r))
        if term or trunc:
            break
    return out


def test_one_seed_one_trajectory():
    a, b, c = run(4), run(4), run(5)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])


def test_state_restore(env):
    env.reset(seed=2)
    for _ in range(5):
        env.step(np.zeros(21))
    snap = get_state(gym.wrappers.PassiveEnvChecker(env))
    a = [env.step(np.full(21, 0.1))[0] for _ in range(10)]
    set_state(gym.wrappers.PassiveEnvChecker(env), snap)
    b = [env.step(np.full(21, 0.1))[0] for _ in range(10)]
    np.testing.assert_array_equal(np.array(a), np.array(b))


def test_curriculum_levels_really_change_the_stones():
    rng = np.random.default_rng(0)
    flat = stones.make_layout(0, rng)
    hard = stones.make_layout(5, rng)
    assert np.allclose(flat.top[:, 2], 0.0, atol=1e-12) and np.all(flat.tilt == 0.0) and np.all(flat.yaw == 0.0)
    steps0 = np.diff(flat.top, axis=0)
    assert np.allclose(np.hypot(steps0[:, 0], steps0[:, 1])[1:], 0.725, atol=0.11)  # r fixed (x clamp aside)
    dz = np.diff(hard.top[:, 2])[stones.N_FLAT:]
    assert dz.std() > 0.15 and np.abs(dz).max() > 0.3  # variable height: up to r sin 40 deg
    assert np.abs(hard.tilt).max() > np.deg2rad(10)
    mid = [np.diff(stones.make_layout(2, np.random.default_rng(k)).top[:, 2]).std() for k in range(5)]
    assert 0.0 < np.mean(mid) < dz.std()  # the levels grow monotonically in spread
    # the first stones are flat whatever the level
    assert np.allclose(hard.top[: stones.N_FLAT, 2], 0.0, atol=1e-12)
    # and the env places the stones of its layout in the simulator
    env = HumanoidStonesEnv(curriculum_level=5)
    env.reset(seed=9)
    t = env.task
    pos, quat = stones.stone_pose(t.top[0, 7], t.tilt[0, 7], t.stone_yaw[0, 7])
    np.testing.assert_allclose(env.data.mocap_pos[env.stone_mocap[7]], pos)


def test_vec_env_builds_without_sb3_warnings_and_reports_no_render_mode():
    # SB3's VecEnv.__init__ asks every env for render_mode and warns (once per training
    # start, logged per env) when the attribute is missing.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        venv = HumanoidStonesVecEnv(2, threads=1)
    assert venv.render_mode is None and venv.get_attr("render_mode", 1) == [None]
    with pytest.raises(AttributeError, match="no per-env attribute"):
        venv.get_attr("no_such_attribute")


def test_vec_env_matches_single_env_step_for_step():
    venv = HumanoidStonesVecEnv(3, seed=11, curriculum_level=3, threads=2)
    obs = venv.reset()
    single = HumanoidStonesEnv(curriculum_level=3)
    o1, _ = single.reset(seed=11 + 1_000_003)  # env 1's first seed
    np.testing.assert_array_equal(obs[1], o1)
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.uniform(-0.2, 0.2, (3, 21))
        obs, rew, done, info = venv.step(a)
        o1, r1, t1, tr1, _ = single.step(a[1])
        if done[1]:
            break
        np.testing.assert_allclose(obs[1], o1, atol=1e-6)
        assert rew[1] == pytest.approx(r1, abs=1e-5)


def test_stepping_onto_the_target_pays_the_bonus_once_and_advances():
    env = HumanoidStonesEnv(curriculum_level=0, start="rest")  # the rest pose: feet level under the root
    env.reset(seed=0)
    top = env.stone_tops[1]
    env.data.qpos[0:2], env.data.qpos[2] = top[:2], drop_height(env.model) + top[2]  # drop the body onto stone 1
    mujoco.mj_forward(env.model, env.data)
    bonuses, reached, arrivals = [], 0, []
    for _ in range(40):
        _, r, term, trunc, info = env.step(np.zeros(21))
        bonuses.append(info["reward_terms"]["step_bonus"])
        reached = info["stones_reached"]
        arrivals += [info["arrived_with"]] if "arrived_with" in info else []
        if "landing_x" in info:
            landing = info["landing_x"]
            # the foot nearest the top centre, forward in the stone's frame, by hand
            feet = env.physics.sensordata[0, 3:9].reshape(2, 3)[:, :2] - top[:2]
            near_foot = int(np.argmin(np.linalg.norm(feet, axis=1)))
            near = feet[near_foot]
            lead = leading_foot(env.task, env.physics, 0, 1)
            yaw = env.task.stone_yaw[0, 1]
            by_hand = near[0] * np.cos(yaw) + near[1] * np.sin(yaw)
            left_by_hand = -near[0] * np.sin(yaw) + near[1] * np.cos(yaw)
            offset = landing_offset(env.task, env.physics, 0, 1)
        if term:
            break
    paid = [b for b in bonuses if b > 0]
    assert len(paid) == 1 and 0 < paid[0] <= 50.0  # 50 exp(-d / 0.25), once
    assert reached == 1 and env.target == 2
    assert arrivals == ["both"]  # dropped level, both feet land on the stone at once
    # dropped with the root above the top centre: the ankles land within a few cm of it
    assert landing == pytest.approx(by_hand) and abs(landing) < 0.1
    assert offset == pytest.approx((by_hand, left_by_hand)) and abs(offset[1]) < 0.15
    assert lead == near_foot


def test_offscreen_render():
    env = gym.make("chunkrl/HumanoidStones-v0", render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (360, 480, 3) and img.dtype == np.uint8 and img.std() > 5


def test_vectorised_stone_pose_matches_mujocos_quaternion_maths():
    rng = np.random.default_rng(0)
    for _ in range(10):
        top, tilt, yaw = rng.normal(size=3), rng.uniform(-0.35, 0.35, 2), rng.uniform(-0.35, 0.35)
        qz, qy, qx, tmp, q = (np.zeros(4) for _ in range(5))
        mujoco.mju_axisAngle2Quat(qz, np.array([0, 0, 1.0]), yaw)
        mujoco.mju_axisAngle2Quat(qy, np.array([0, 1.0, 0]), tilt[1])
        mujoco.mju_axisAngle2Quat(qx, np.array([1.0, 0, 0]), tilt[0])
        mujoco.mju_mulQuat(tmp, qz, qy)
        mujoco.mju_mulQuat(q, tmp, qx)
        normal = np.zeros(3)
        mujoco.mju_rotVecQuat(normal, np.array([0, 0, 1.0]), q)
        pos, quat = stones.stone_pose(top, tilt, yaw)
        np.testing.assert_allclose(quat, q, atol=1e-12)
        np.testing.assert_allclose(pos, top - stones.STONE_HALF[2] * normal, atol=1e-12)


def test_stall_time_out_is_a_training_aid_only():
    venv = HumanoidStonesVecEnv(1, seed=0, curriculum_level=0, threads=1, stall_steps=5)
    venv.reset()
    a = np.zeros((1, 21))
    dones = [venv.step(a)[2][0] for _ in range(5)]
    assert dones == [False] * 4 + [True]  # 5 steps without a new stone
    from chunkrl.envs.humanoid_stones.task import FALL_CAUSES
    assert FALL_CAUSES[venv.task.fall_cause[0]] == "stalled"  # not a fall by the stones' rules
    env = HumanoidStonesEnv(curriculum_level=0)  # evaluation env: no time-out
    env.reset(seed=0)
    assert env.task.stall_steps is None


def test_vec_env_returns_the_new_episodes_first_observation_after_a_done():
    venv = HumanoidStonesVecEnv(3, seed=5, curriculum_level=2, threads=1)
    venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(200):
        obs, _, done, info = venv.step(rng.uniform(-1, 1, (3, 21)))
        if done.any():
            break
    assert done.any()
    for i in np.flatnonzero(done):
        fresh, _ = HumanoidStonesEnv(curriculum_level=2).reset(seed=int(5 + i * 1_000_003 + 1))
        np.testing.assert_array_equal(obs[i], fresh)
        assert info[i]["terminal_observation"].shape == (60,)


def _contacts_from_mjdata(model, data, target):
    """Foot-stone contacts read straight from MjData.contact (the reference for the sensors)."""
    name = lambda g: mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
    touch, touch_target = [False, False], False
    for c in data.contact[: data.ncon]:
        for a, b in ((c.geom1, c.geom2), (c.geom2, c.geom1)):
            foot, stone = name(a), name(b)
            if "_foot_" in foot and stone.startswith("stone"):
                touch[0 if foot.startswith("right") else 1] = True
                touch_target |= int(stone[5:]) == target
    return touch, touch_target


def test_sensor_readings_match_the_simulators_own_arrays():
    env = HumanoidStonesEnv(curriculum_level=0, start="rest")  # drop_height is the rest pose's
    env.reset(seed=0)
    top = env.stone_tops[1]
    env.data.qpos[0:2], env.data.qpos[2] = top[:2], drop_height(env.model) + top[2]  # land on the target stone
    mujoco.mj_forward(env.model, env.data)
    body = lambda n: mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_BODY, n)
    seen_touch = seen_target = 0
    for _ in range(40):
        target = env.target
        _, _, term, _, _ = env.step(np.zeros(21))
        ph, d = env.task.read(env.physics), env.data
        np.testing.assert_allclose(ph.root_pos[0], d.xpos[body("chest")], atol=1e-12)
        np.testing.assert_allclose(ph.root_quat[0], d.xquat[body("chest")], atol=1e-12)
        np.testing.assert_allclose(ph.feet_pos[0], d.xpos[[body("right_foot"), body("left_foot")]], atol=1e-12)
        np.testing.assert_array_equal(ph.qpos[0], d.qpos)
        if env.target == target:  # the target did not just advance (contacts are read against it)
            touch, touch_target = _contacts_from_mjdata(env.model, d, target)
            assert ph.touch[0].tolist() == touch and bool(ph.touch_target[0]) == touch_target
            seen_touch += any(touch)
            seen_target += touch_target
        if term:
            break
    assert seen_touch > 5 and seen_target > 0  # the comparison saw contacts, not only their absence


def test_rollout_stepping_follows_continuous_mj_step():
    env = HumanoidStonesEnv(curriculum_level=3)
    env.reset(seed=1)
    ref = mujoco.MjData(env.model)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    buf = np.empty(mujoco.mj_stateSize(env.model, spec))
    mujoco.mj_getState(env.model, env.data, buf, spec)
    mujoco.mj_setState(env.model, ref, buf, spec)
    rng = np.random.default_rng(0)
    for t in range(200):
        a = rng.uniform(-0.3, 0.3, 21)
        _, _, term, _, _ = env.step(a)
        ref.ctrl[:] = a
        for _ in range(4):
            mujoco.mj_step(env.model, ref)
        # Only the solver's initial guess differs (physics.py); measured 1e-13 over this episode.
        np.testing.assert_allclose(env.data.qpos, ref.qpos, atol=1e-8)
        if term:
            break
    assert t > 10


def test_a_diverging_simulation_ends_the_episode():
    env = HumanoidStonesEnv(curriculum_level=0)
    env.reset(seed=2)
    env.data.qvel[:] = 1e9  # MuJoCo's BADQACC: it resets the simulation by itself
    obs, r, term, trunc, info = env.step(np.zeros(21))
    assert term and not trunc and info.get("nonfinite") and r == -1.0 and np.all(obs == 0.0)
    venv = HumanoidStonesVecEnv(2, seed=0, threads=2)
    venv.reset()
    venv.physics.state[1, 1 + venv.model.nq:] = 1e9  # env 1 diverges, env 0 carries on
    _, _, done, _ = venv.step(np.zeros((2, 21)))
    assert done.tolist() == [False, True]


def _hop_along(step, place, target, stones_to_reach: int, max_steps: int = 60) -> list[np.ndarray]:
    """Drop the body onto each target stone in turn (``place(top)``), stepping zero torques
    until the target advances; -> every observation on the way."""
    seen = []
    while target() <= stones_to_reach:
        k = target()
        place(k)
        for _ in range(max_steps):
            seen.append(step())
            if target() != k:
                break
        assert target() == k + 1, f"stone {k} was not reached by dropping onto it"
    return seen


def _hop_single(env, stones_to_reach):
    def place(k):
        top = env.stone_tops[k]
        env.data.qpos[0:2], env.data.qpos[2] = top[:2], drop_height(env.model) + top[2]
        env.data.qvel[:] = 0.0
        mujoco.mj_forward(env.model, env.data)
    return _hop_along(lambda: env.step(np.zeros(21))[0], place, lambda: env.target, stones_to_reach)


def test_stone_slots_recycle_exactly_like_one_body_per_stone():
    # 8 slots recycled along the sequence (stones.py, "Stone slots") against a model with a
    # body for each of the 40 stones: bit-identical observations over 14 arrivals, and each
    # slot holds the stone the window says.
    from chunkrl.envs.humanoid_stones.env import XML, load_model
    slots = HumanoidStonesEnv(curriculum_level=5, start="rest")  # dropped in the rest pose (drop_height)
    full = HumanoidStonesEnv(curriculum_level=5, model=load_model(XML, n_slots=stones.N_STONES), start="rest")
    assert slots.task.n_slots == stones.N_SLOTS == 8 and full.task.n_slots == 40
    assert slots.model.ngeom == full.model.ngeom - 32
    slots.reset(seed=21), full.reset(seed=21)
    a = _hop_single(slots, 14)
    b = _hop_single(full, 14)
    np.testing.assert_array_equal(np.array(a), np.array(b))
    t = slots.task
    k = slots.target
    for i in range(k - stones.BEHIND, k - stones.BEHIND + stones.N_SLOTS):
        np.testing.assert_array_equal(slots.data.mocap_pos[t.stone_mocap[i % 8]], t.stone_pos[0, i])
        np.testing.assert_array_equal(slots.data.mocap_quat[t.stone_mocap[i % 8]], t.stone_quat[0, i])
    # outcomes are counted per (yaw, pitch) cell for adaptive sampling (the flat start is not):
    # reaching stone k passes stone k - 1, so stones N_FLAT..k-2 are passed
    cells = t.cell[0]
    assert cells[:stones.N_FLAT].tolist() == [-1] * stones.N_FLAT and t.cell_reached.sum() == k - 1 - stones.N_FLAT
    assert np.array_equal(np.bincount(cells[stones.N_FLAT:k - 1], minlength=121), t.cell_reached)
    while not slots.step(np.zeros(21))[2]:  # no torques: a fall on the way to the target
        pass
    # ... and a fall fails both stones in flight: the target and the stone stood on
    assert t.cell_failed.sum() == 2
    assert np.array_equal(t.cell_failed, np.bincount(cells[[k - 1, k]], minlength=121))
    # past the sequence's end a slot is parked far below, not left behind as a stale stone
    t.target[0] = stones.N_STONES - 2
    mocap, pos, _ = t.recycle(np.array([0]))
    assert mocap[0] == t.stone_mocap[(stones.N_STONES - 2 - stones.BEHIND + 7) % 8] and pos[0, 2] == -100.0


def test_vec_env_moves_the_stone_slots_like_the_single_env():
    venv = HumanoidStonesVecEnv(2, seed=5, curriculum_level=4, threads=2, start="rest")  # dropped in the rest pose
    venv.reset()

    def place(k):
        for i in range(2):
            top = venv.task.top[i, k]
            venv.physics.qpos[i, 0:2], venv.physics.qpos[i, 2] = top[:2], drop_height(venv.model) + top[2]
            venv.physics.qvel[i] = 0.0
        venv.physics.warmstart[:] = 0.0

    def step():
        obs, _, done, _ = venv.step(np.zeros((2, 21)))
        assert not done.any()
        return obs[0]

    a = _hop_along(step, place, lambda: int(venv.task.target[0]), 10)
    assert venv.task.target[1] == 11  # row 1 went along on its own stones
    ph, t = venv.physics, venv.task
    nu, nm = venv.model.nu, venv.model.nmocap
    for i in range(11 - stones.BEHIND, 11 - stones.BEHIND + 8):
        m = t.stone_mocap[i % 8]
        np.testing.assert_array_equal(ph.control[:, :, nu + 3 * m:nu + 3 * m + 3], np.repeat(t.stone_pos[:, i, None], 4, 1))
        q = nu + 3 * nm + 4 * m  # the slot's quaternion follows the pose block
        np.testing.assert_array_equal(ph.control[:, :, q:q + 4], np.repeat(t.stone_quat[:, i, None], 4, 1))
    assert len(a) > 10


def test_arrivals_by_foot_sum_over_episodes():
    from chunkrl.evaluation.evaluate import EpisodeLog, EvalResult

    from chunkrl.evaluation.evaluate import _alternation

    assert _alternation(["right", "left", "right", "right", "both", "left"]) == (3, 2)
    logs = [EpisodeLog(1.0, 10, 10, 0, True, 3, (0.0, 0.0, 0.1), (2, 1, 0), (2, 2)),
            EpisodeLog(2.0, 10, 10, 0, False, 5, (0.0,) * 5, (3, 1, 1), (3, 0))]
    s = EvalResult(logs, 60.0).summary()
    assert s["arrivals_by_foot"] == {"right": 5, "left": 2, "both": 1}
    assert s["foot_alternation"] == {"pairs": 5, "alternating": 2, "rate": 0.4}
    assert "arrivals_by_foot" not in EvalResult([EpisodeLog(1.0, 10, 10, 0, True)], 60.0).summary()


def test_failures_by_step_type_count_the_stone_each_episode_went_for():
    from chunkrl.evaluation.evaluate import EpisodeLog, failures_by_step
    from chunkrl.envs.humanoid_stones.stones import N_FLAT
    assert N_FLAT == 3  # stones 1 and 2 are the start stones below
    logs = [EpisodeLog(1.0, 10, 10, 0, True, 4, (0.0, 0.0, 0.0, 0.2, -0.3)),  # start x2, flat, up; fell on a step down
            EpisodeLog(1.0, 1000, 1000, 0, False, 3, (0.0, 0.0, 0.1, 0.0)),  # out of time on its way to a flat stone
            EpisodeLog(1.0, 5, 5, 0, True, 0, (0.0,)),  # fell before the first stone, a start stone
            EpisodeLog(1.0, 9, 9, 0, True, 2, (0.0, 0.0, 0.04))]  # fell on its way to a drawn flat one (<= 5 cm)
    f = failures_by_step(logs)
    assert f["up"] == {"attempts": 2, "failures": 0, "rate": 0.0}
    assert f["down"] == {"attempts": 1, "failures": 1, "rate": 1.0}
    assert f["flat"] == {"attempts": 2, "failures": 1, "rate": 0.5}
    assert f["start"] == {"attempts": 7, "failures": 1, "rate": 1 / 7}
    # by the step just taken: episode 1 went for stone 4 from flat stone 3 and fell going for stone 5
    # after the step up onto 4; episode 4 fell going for stone 3 from start stone 2
    from chunkrl.evaluation.evaluate import failures_by_last_step
    big = EpisodeLog(1.0, 10, 10, 0, True, 4, (0.0, 0.0, 0.0, 0.35, 0.1))  # fell after a 0.35 m step up
    g = failures_by_last_step(logs + [big])
    assert g["up"] == {"attempts": 1, "failures": 1, "rate": 1.0}
    assert g["big_up"] == {"attempts": 1, "failures": 1, "rate": 1.0}
    assert g["flat"] == {"attempts": 2, "failures": 0, "rate": 0.0}  # episodes 1 and 5 went on from flat stone 3
    assert g["down"] == {"attempts": 0, "failures": 0, "rate": None}
    assert g["start"] == {"attempts": 13, "failures": 2, "rate": 2 / 13}  # 3 + 3 + 1 + 3 + 3: stones 1-3 each
    # by the drawn stones behind: episode 1 went for stones 3 (0 behind), 4 (1) and fell going for 5 (2);
    # episode 2 ran out of time going for stone 4, which is not counted; episode 4 fell going for
    # stone 3; episode 5 as episode 1
    from chunkrl.evaluation.evaluate import failures_by_drawn_behind
    h = failures_by_drawn_behind(logs + [big])
    assert h["0"] == {"attempts": 4, "failures": 1, "rate": 0.25}
    assert h["1"] == {"attempts": 2, "failures": 0, "rate": 0.0}
    assert h["2"] == {"attempts": 2, "failures": 2, "rate": 1.0}
    assert h["start"] == {"attempts": 9, "failures": 1, "rate": 1 / 9}  # 2 + 2 + 1 + 2 + 2: stones 1-2 each
    long = EpisodeLog(1.0, 10, 10, 0, True, 9, (0.0,) * 10)  # going for stone 10: 7 drawn behind
    assert failures_by_drawn_behind([long])["5+"] == {"attempts": 3, "failures": 1, "rate": 1 / 3}
    from chunkrl.evaluation.evaluate import EvalResult, failures_by_side
    sided = [EpisodeLog(1.0, 10, 10, 0, True, 2, (0.0,) * 3, stone_dy=(-0.2, 0.25, 0.3)),  # fell going left
             EpisodeLog(1.0, 1000, 1000, 0, False, 1, (0.0,) * 2, stone_dy=(-0.2, 0.2))]  # out of time going left
    assert failures_by_side(sided) == {"left": {"attempts": 2, "failures": 1, "rate": 0.5},
                                       "right": {"attempts": 2, "failures": 0, "rate": 0.0}}
    assert "failures_by_side" in EvalResult(sided, 60.0).summary()
    assert "failures_by_side" not in EvalResult(logs, 60.0).summary()
    # the env reports the height change onto each stone it went for at the episode's end
    env = HumanoidStonesEnv(curriculum_level=5)
    env.reset(seed=3)
    while True:
        _, _, term, trunc, info = env.step(np.zeros(21))  # collapses: a fall on the way to stone 1
        if term or trunc:
            break
        assert "stone_dz" not in info
    assert term and info["stone_dz"] == [env.stone_tops[1, 2] - env.stone_tops[0, 2]]
    assert info["stone_dy"] == [env.stone_tops[1, 1] - env.stone_tops[0, 1]] and info["stone_dy"][0] < 0  # zig-zag: right first


def _run_to_fall(env, action):
    while True:
        _, _, term, trunc, info = env.step(action)
        if term or trunc:
            return term, info
        assert "fall_cause" not in info


def test_falls_are_told_apart_by_the_rule_that_ended_them():
    from chunkrl.evaluation.evaluate import EpisodeLog, EvalResult, falls_by_cause

    env = HumanoidStonesEnv(curriculum_level=0)
    env.reset(seed=3)
    term, info = _run_to_fall(env, np.zeros(21))  # limp: it sinks onto the stone
    assert term and info["fall_cause"] == "toppled" and env.height_above_lowest_foot() <= 0.7
    assert info["touched_target"] is False  # fell before stone 1
    env.reset(seed=3)
    env.data.qpos[1] = 2.0  # 2 m to the side of the stones: it drops, upright, past them
    term, info = _run_to_fall(env, np.zeros(21))
    assert term and info["fall_cause"] == "off_stones" and env.height_above_lowest_foot() > 0.7
    logs = [EpisodeLog(1.0, 10, 10, 0, True, 2, fall_cause="toppled", touched_target=True),
            EpisodeLog(1.0, 10, 10, 0, True, 0, fall_cause="toppled", touched_target=False),
            EpisodeLog(1.0, 10, 10, 0, True, 1, fall_cause="off_stones", touched_target=False),
            EpisodeLog(1.0, 1000, 1000, 0, False, 9)]
    assert falls_by_cause(logs) == {"off_stones": {"falls": 1, "touched_target": 0},
                                    "toppled": {"falls": 2, "touched_target": 1}}
    assert EvalResult(logs, 60.0).summary()["falls_by_cause"] == falls_by_cause(logs)
    assert "falls_by_cause" not in EvalResult(logs[3:], 60.0).summary()


def test_layouts_from_a_cell_distribution_and_bad_distributions():
    p = np.zeros((stones.GRID, stones.GRID))
    p[2, 9] = 1.0  # yaw bin 2 (-12 deg), pitch bin 9 (+32 deg: up)
    lay = stones.make_layout(1, np.random.default_rng(0), cell_probs=p)
    assert np.all(lay.cell[stones.N_FLAT:] == 2 * stones.GRID + 9)
    np.testing.assert_allclose(np.rad2deg(lay.yaw[stones.N_FLAT:]), -12.0)
    dz = np.diff(lay.top[:, 2])[stones.N_FLAT - 1:]
    assert np.all(dz > 0.65 * np.sin(np.deg2rad(32)) - 1e-9)  # every stone after the start steps up
    assert np.abs(np.rad2deg(lay.tilt[stones.N_FLAT:])).max() <= 4.0 + 1e-9  # tilts still from level 1
    for bad in (np.ones((3, 3)), -p, np.zeros_like(p), np.full_like(p, np.nan)):
        with pytest.raises(ValueError):
            stones.make_layout(1, np.random.default_rng(0), cell_probs=bad)


def test_layout_bins_are_the_per_dimension_draws_of_earlier_sessions():
    """One seed, one layout, across sessions: make_layout draws all five dimensions' bins at once,
    and they must be the numbers the per-dimension draws gave (the committed evaluations' seeds
    name those layouts), leaving the generator where those left it."""
    c, n = stones.GRID // 2, stones.N_STONES
    for seed in range(40):
        for level in range(stones.MAX_LEVEL + 1):
            rng, ref = np.random.default_rng(seed), np.random.default_rng(seed)
            lay = stones.make_layout(level, rng)
            lv = np.where(np.arange(1, n) < stones.N_FLAT, 0, level)
            k_yaw, k_pitch, k_r, k_tx, k_ty = (ref.integers(c - lv, c + lv + 1) for _ in stones.DIMENSIONS)
            cells = np.where(np.arange(1, n) < stones.N_FLAT, -1, k_yaw * stones.GRID + k_pitch)
            np.testing.assert_array_equal(lay.cell[1:], cells)
            tilt = np.deg2rad(np.stack([k_tx, k_ty], axis=1) * 4.0 - 20.0)  # bins of 4 deg over -20..20
            np.testing.assert_allclose(lay.tilt[1:], tilt, atol=1e-12)
            # the lateral and vertical offsets are never clamped: r cos(pitch) sin(yaw -+ 20 deg), r sin(pitch)
            r, pitch = 0.65 + 0.015 * k_r, np.deg2rad(k_pitch * 8.0 - 40.0)
            side = np.where(np.arange(1, n) % 2 == 1, -1.0, 1.0)
            direction = np.deg2rad(k_yaw * 4.0 - 20.0 + 20.0 * side)
            np.testing.assert_allclose(np.diff(lay.top[:, 1]), r * np.cos(pitch) * np.sin(direction), atol=1e-9)
            np.testing.assert_allclose(np.diff(lay.top[:, 2]), r * np.sin(pitch), atol=1e-9)
            assert rng.random() == ref.random()


def test_each_kind_of_policy_gets_the_humanoid_env_it_observes(tmp_path):
    """policy_env_kwargs (evaluate, render, distill, fit-value): a 65-value chunk policy or bundle
    gets the stone-behind observation, a 60-value one the default env, another task nothing."""
    import json

    from chunkrl.envs.humanoid_stones.task import OBS_DIM, OBS_DIM_BEHIND
    from chunkrl.policies.chunk_policy import ChunkPolicy
    from chunkrl.runtime.build import make_policy_env, policy_env_kwargs, policy_obs_dim

    for dim, want in ((OBS_DIM, {}), (OBS_DIM_BEHIND, {"observe_behind": True})):
        d = tmp_path / f"chunk{dim}"
        d.mkdir()
        ChunkPolicy(dim, 21, 4, (8,), -np.ones(21), np.ones(21)).save(d / "policy.safetensors")
        assert policy_obs_dim(d) == dim and policy_env_kwargs("humanoid", d) == want
        env = HumanoidStonesEnv(**policy_env_kwargs("humanoid", d))
        assert env.observation_space.shape == (dim,)
        # make_policy_env (grid, sweep, the rho sweep, quickstart): the same env, other settings on top
        env = make_policy_env("humanoid", d, curriculum_level=4)
        assert env.observation_space.shape == (dim,) and env.unwrapped.curriculum_level == 4
        bundle = tmp_path / f"bundle{dim}"
        bundle.mkdir()
        (bundle / "manifest.json").write_text(json.dumps({"obs_dim": dim}))
        assert policy_env_kwargs("humanoid", bundle) == want
    assert policy_env_kwargs("pendulum", tmp_path / f"chunk{OBS_DIM_BEHIND}") == {}
    assert policy_env_kwargs("humanoid", None) == {}


def test_an_sb3_zip_gives_its_observation_size_without_loading_it(tmp_path, monkeypatch):
    """policy_obs_dim reads an expert's size from the zip's metadata (the shipped humanoid expert:
    the same as loading it), and falls back to loading a zip whose metadata lacks it."""
    import json
    import zipfile

    import chunkrl.experts.expert as expert_mod
    from chunkrl.runtime.build import policy_obs_dim
    from chunkrl.shipped import shipped_expert_dir

    shipped = shipped_expert_dir("humanoid")
    loaded = expert_mod.load_expert(shipped).obs_dim
    calls = []
    real = expert_mod.load_expert
    monkeypatch.setattr(expert_mod, "load_expert", lambda *a, **k: calls.append(a) or real(*a, **k))
    assert policy_obs_dim(shipped) == loaded and calls == []
    # the same zip with the shape taken out of its data JSON: policy_obs_dim must load it
    bare = tmp_path / "bare.zip"
    with zipfile.ZipFile(shipped / "model.zip") as src, zipfile.ZipFile(bare, "w") as dst:
        for item in src.infolist():
            blob = src.read(item)
            if item.filename == "data":
                data = json.loads(blob)
                del data["observation_space"]["_shape"]
                blob = json.dumps(data).encode()
            dst.writestr(item, blob)
    assert policy_obs_dim(bare) == loaded and len(calls) == 1


def test_layouts_with_fixed_dimensions_and_a_longer_flat_start():
    """scripts/stone_hazard.py's options: a fixed dimension sits at its central bin while the others
    are drawn exactly as without; n_flat moves the end of the flat start."""
    free = stones.make_layout(5, np.random.default_rng(4))
    no_pitch = stones.make_layout(5, np.random.default_rng(4), fixed=("pitch",))
    assert np.abs(no_pitch.top[:, 2]).max() < 1e-9 and np.ptp(free.top[:, 2]) > 0.5
    np.testing.assert_array_equal(no_pitch.tilt, free.tilt)
    np.testing.assert_array_equal(no_pitch.yaw, free.yaw)
    no_tilt = stones.make_layout(5, np.random.default_rng(4), fixed=("tilt_x", "tilt_y"))
    assert np.all(no_tilt.tilt == 0.0)
    np.testing.assert_array_equal(no_tilt.top, free.top)
    late = stones.make_layout(5, np.random.default_rng(4), n_flat=8)
    assert np.abs(late.top[:8, 2]).max() < 1e-9 and np.all(late.tilt[:8] == 0.0) and np.all(late.cell[:8] == -1)
    assert np.all(late.cell[8:] >= 0) and np.abs(late.top[8:, 2]).max() > 0.1
    with pytest.raises(ValueError, match="dimensions"):
        stones.make_layout(5, np.random.default_rng(4), fixed=("height",))
    with pytest.raises(ValueError, match="n_flat"):
        stones.make_layout(5, np.random.default_rng(4), n_flat=0)


def test_tilt_caps_hold_the_tilts_below_the_level_and_leave_the_heights_full():
    """make_layout's caps (training's tilt_level): capped at level 2 the tilts take level 2's
    central 5 bins (+-8 deg) while the heights span level 5's; a cap at the level changes
    nothing; the batched env draws its resets so; bad caps and levels are refused."""
    from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv

    free = stones.make_layout(5, np.random.default_rng(4))
    capped = [stones.make_layout(5, np.random.default_rng(s), caps={"tilt_x": 2, "tilt_y": 2}) for s in range(40)]
    tilts = np.degrees(np.concatenate([c.tilt[stones.N_FLAT:] for c in capped]))
    assert np.abs(tilts).max() == pytest.approx(8.0) and len(np.unique(tilts.round(6))) == 5
    assert np.degrees(np.abs(free.tilt)).max() > 8.5  # level 5 itself goes to +-20
    rise = np.concatenate([np.diff(c.top[:, 2]) for c in capped])
    assert rise.max() > 0.45 and rise.min() < -0.45  # the heights still the full +-40 deg
    same = stones.make_layout(5, np.random.default_rng(4), caps={"tilt_x": 5, "tilt_y": 5})
    np.testing.assert_array_equal(same.top, free.top)
    np.testing.assert_array_equal(same.tilt, free.tilt)
    for bad in ({"height": 2}, {"tilt_x": 6}, {"tilt_y": -1}):
        with pytest.raises(ValueError, match="caps"):
            stones.make_layout(5, np.random.default_rng(4), caps=bad)
    venv = HumanoidStonesVecEnv(8, threads=1, curriculum_level=5, tilt_level=1)
    venv.reset()
    drawn = venv.task.tilt[:, stones.N_FLAT:]
    assert np.degrees(np.abs(drawn)).max() == pytest.approx(4.0)
    assert np.abs(np.diff(venv.task.top[:, :, 2], axis=1)).max() > 0.3
    venv.close()
    with pytest.raises(ValueError, match="tilt_level"):
        HumanoidStonesVecEnv(2, threads=1, tilt_level=6)


def test_big_up_landings_split_the_climbs_by_where_the_foot_landed():
    from chunkrl.evaluation.evaluate import EpisodeLog, EvalResult, big_up_landings

    dz = (0.0, 0.0, 0.4, 0.1, 0.35, 0.0)  # stones 1..6; 3 and 5 are big steps up
    passed_on = EpisodeLog(1.0, 500, 500, 0, True, 5, dz, landing_x=(0.0, 0.0, -0.1, 0.0, -0.3))  # 3 passed, 5 failed
    timed_out = EpisodeLog(1.0, 1000, 1000, 0, False, 3, dz[:4], landing_x=(0.0, 0.0, -0.3))  # cut on stone 3
    b = big_up_landings([passed_on, timed_out])
    assert b["on"] == {"climbs": 1, "passed": 1, "failed": 0, "pass_rate": 1.0}
    assert b["edge"] == {"climbs": 2, "passed": 0, "failed": 1, "pass_rate": 0.0}
    assert b["mean_landing_x"] == pytest.approx((-0.1 - 0.3 - 0.3) / 3)
    summary = EvalResult([passed_on, timed_out], 60.0).summary()
    assert summary["big_up_landings"] == b
    assert "big_up_landings" not in EvalResult([EpisodeLog(1.0, 10, 10, 0, True, 3, dz[:4])], 60.0).summary()


def test_a_row_snapshot_replays_the_same_steps_in_another_row_and_another_batch():
    """probe.take_row / put_row (scripts/climb_rescue.py's premise that a replay at sigma 0 repeats the
    walk): after loading row 1's snapshot into row 0 and into a row of a fresh batch, the same actions
    give the same states, targets and rewards as row 1's own continuation; a different action does not."""
    from chunkrl.envs.humanoid_stones.probe import put_row, take_row

    venv = HumanoidStonesVecEnv(3, seed=5, threads=1, curriculum_level=5)
    venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(8):
        venv.step(rng.uniform(-0.1, 0.1, (3, venv.action_space.shape[0])))
    snap = take_row(venv, 1)
    other = HumanoidStonesVecEnv(2, seed=9, threads=1, curriculum_level=5)
    other.reset()
    put_row(venv, 0, snap)
    put_row(other, 1, snap)
    np.testing.assert_array_equal(venv.task.top[0], venv.task.top[1])
    actions = rng.uniform(-0.1, 0.1, (10, venv.action_space.shape[0]))
    for a in actions:
        _, r, done, _ = venv.step(np.stack([a, a, -a]))
        _, r2, done2, _ = other.step(np.stack([-a, a]))
        assert not done[:2].any() and r[0] == r[1] == r2[1]
    np.testing.assert_array_equal(venv.physics.state[0], venv.physics.state[1])
    np.testing.assert_array_equal(other.physics.state[1], venv.physics.state[1])
    assert venv.task.target[0] == venv.task.target[1] == other.task.target[1]
    assert not np.array_equal(other.physics.state[0], venv.physics.state[1])
    snap[0]["state"][:] = np.nan  # the rows own copies, not the snapshot's arrays
    assert np.isfinite(venv.physics.state[0]).all()
    venv.close()
    other.close()
