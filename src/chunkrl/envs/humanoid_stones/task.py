"""The stepping-stone task's state, observation and reward, vectorised over N humanoids.

One implementation serves the single env (N = 1) and the batched vector env (N envs),
so both compute exactly the same numbers. Per step it takes the state and sensor arrays
of :class:`~chunkrl.envs.humanoid_stones.physics.BatchPhysics` and does the observation
and reward maths in two compiled loops over the rows (numba; ``_observe``, ``_reward``):
the per-env Python version spent ~0.3 ms per control step outside MuJoCo, against ~0.06 ms
of physics (profiled, 16 envs); numpy array code over all rows, ~0.6 ms per 100-env step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from numba import njit

from chunkrl.envs.humanoid_stones.physics import (FEET, SENSOR_FEET_COM, SENSOR_FEET_POS, SENSOR_ROOT_POS,
                                                  SENSOR_ROOT_QUAT, BatchPhysics, hinge_joints, lowest_point,
                                                  sensor_contacts)
from chunkrl.envs.humanoid_stones.stones import BEHIND, GRID, N_FLAT, N_STONES, PARKED, make_layout, stone_poses

CONTROL_HZ = 60.0
MAX_STEPS = 1000
DT = 1.0 / CONTROL_HZ
OBS_ROBOT = 50
OBS_TARGETS = 2  # next two stones, 5 values each
OBS_DIM = OBS_ROBOT + 5 * OBS_TARGETS
"""The paper version's observation (allsteps.md, "Observation")."""
OBS_DIM_BEHIND = OBS_DIM + 5
"""The later version's: the same 60 values, then the stone behind the target, 5 values like a
target's (``observe_behind``). Last, not first as a fresh layout would put it, so a network
trained on the 60 values widens by zero input columns and acts as before (ppo.widen_observation)."""
CONTACT_STEPS_TO_ADVANCE = 2
"""ADVANCES "later": control steps of unbroken foot contact with the target before it advances."""
PAPER_CONTACT_FRAMES = 30
"""ADVANCES "paper": control steps with a foot on the target, counted over breaks, before it advances."""
STEP_BONUS = 50.0
STEP_BONUS_SCALE = 0.25  # m
TARGET_BONUS = 2.0
TARGET_BONUS_RADIUS = 0.15  # m
SPEED_LIMIT = 1.6  # m/s
TALL_HEIGHT = 0.7  # m
TALL_ROOT_OFFSET = 0.08  # m, along the chest's z axis
TERMINATIONS = ("allsteps", "frames")
"""How the "tall" rule measures the height it compares with TALL_HEIGHT (``StonesTask(termination=...)``).

"allsteps" (from session 23): ALLSTEPS's ``body_xyz[2] - min(feet_xyz[:, 2])`` read on the same
points of our body. PyBullet reports a link's (and the base's) position as its centre of mass:
the feet's are the two sole capsules' centre (SENSOR_FEET_COM), and the base's, with head and
torso imported as separate fixed links, is the centre of the shoulder spheres, 0.08 m above the
chest's centre in the chest frame (belinghy/SteppingStone walker3d.xml; TALL_ROOT_OFFSET).
"frames" (sessions 1-22): the chest's and the feet's body frames; on the v1 body (env.py BODIES) the
ankle frame is 0.075 m above the capsules' axis and the chest point 0.08 m lower, so the rule ended an episode
~0.15 m of chest height sooner than ALLSTEPS's (0.152 m in the reset pose; 75-80 % of the level-5 falls of the
209.6M and 219.2M checkpoints were this rule, 100 episodes each). The observation's height
(obs[0]) keeps the frames' measure: a constant shift for a flat foot, and the trained
policies read it so. On the allsteps body (session 24) the ankle frame lies on the capsules' axis,
so the two rules differ by the 0.08 m only."""
STEP_POINTS = ("com", "ankle")
"""Which point of each foot the step bonus measures to the stone's centre (``StonesTask(step_point=...)``).

"com" (from session 25): ALLSTEPS's ``feet_xyz``, the foot's centre of mass (SENSOR_FEET_COM; PyBullet
reports a link's position as its centre of mass), 0.07 m ahead of the ankle on both bodies.
"ankle" (sessions 1-24): the foot body's frame, the ankle joint, so the bonus peaked with the heel
0.07 m further forward on the stone than ALLSTEPS's; kept for the runs that trained on it."""
SPEED_PENALTIES = ("3d", "horizontal")
"""What the speed penalty max(|v| - SPEED_LIMIT, 0) measures (``StonesTask(speed_penalty=...)``):
"3d" (from session 25): the root's whole linear velocity, as ALLSTEPS's code
(belinghy/SteppingStone walker3d_envs.py ``calc_base_reward``: the norm of ``body_vel``'s three
components), so a fast climb or drop counts too; "horizontal" (sessions 1-24): its x, y part."""
ADVANCES = ("later", "paper")
"""When the target stone advances to the next (``StonesTask(advance=...)``; allsteps.md "Stones and curriculum").

"later" (sessions 1-56): after CONTACT_STEPS_TO_ADVANCE = 2 consecutive control steps with a foot on the target, the
later ALLSTEPS version's count; a break in contact restarts it. "paper": after PAPER_CONTACT_FRAMES = 30 control steps
with a foot on the target's cover, the paper version's (belinghy/SteppingStone walker3d_envs.py: its
``target_reached_count`` grows on every step with a foot on the cover and is zeroed only when the target advances, so
the steps need not be consecutive). The paper's walker must dwell half a second on every stone, seeing it as the
target and progress pulling towards the one stone after; the later one sees the stone it lands on vanish from the
targets two steps after landing (session 15) and is pulled two stones ahead."""
STARTS = ("running", "rest")
"""How a reset poses the body (``StonesTask(start=...)``).

"running" (from session 25): ALLSTEPS's, whose stepper env sets ``set_base_pose("running_start")``
and whose robots.py ``reset(random_pose=True)`` adds U(-RUNNING_NOISE, RUNNING_NOISE) rad to each
angle, clips it to RUNNING_CLIP of its range in the [-1, 1] scale (so a joint at a limit in the pose,
a knee or elbow at 0, starts just inside it) and zeroes every velocity; the body is then dropped
so its lowest sole point is START_CLEARANCE above stone 0. "rest" (sessions 1-24): the rest pose
(all angles 0: the T pose on the allsteps body, arms down on v1) + U(-0.05, 0.05) rad clipped to
the ranges, velocities U(-0.1, 0.1), the chest START_CLEARANCE above its rest height."""
RUNNING_START = {"right_hip_y": -math.pi / 8, "right_knee": -math.pi / 8, "left_hip_y": math.pi / 10,
                 "right_shoulder_x": math.pi / 3, "left_shoulder_x": math.pi / 3, "right_shoulder_z": -math.pi / 6,
                 "left_shoulder_z": math.pi / 6, "right_elbow": math.pi / 3, "left_elbow": math.pi / 3}
"""ALLSTEPS's "running_start" (robots.py ``set_base_pose``), rad: the right leg forward and bent,
the left back, the arms lowered 60 deg and swung opposite, the elbows bent; other angles 0."""
RUNNING_NOISE, RUNNING_CLIP = 0.1, 0.95
TALL_BONUS, FALL_PENALTY = 2.0, -1.0
ENERGY_VEL_COEF, ENERGY_ACT_COEF = 4.5, 0.225
JOINT_LIMIT_FRACTION, JOINT_LIMIT_COST = 0.99, 0.1
PITCH_OK, ROLL_OK = (-0.2, 0.4), (-0.4, 0.4)
FELL_MARGIN = 0.35  # m
INIT_QPOS_NOISE, INIT_QVEL_NOISE = 0.05, 0.1
START_CLEARANCE = 0.01  # m, the soles above stone 0's top at a reset (env.py drop_height)
TERMS = ("progress", "energy", "step_bonus", "target_bonus", "speed", "tall", "posture", "joints")
FALL_CAUSES = ("", "toppled", "off_stones", "stalled")
"""StonesTask.fall_cause codes (0: no fall): the rule that ended a row's episode at the last step."""


# ---- the per-step maths, compiled ---------------------------------------------------------------
# One loop over the rows instead of ~400 numpy calls per control step: as numpy array code
# (sessions 3-6) the task took ~0.6 ms of Python per 100-env step, the batched env's largest
# cost after the physics (benchmarks/humanoid_vec_env.py). Inputs are BatchPhysics's arrays:
# ``state`` rows (time, qpos, qvel: qpos[j] = state[1 + j], qvel[j] = state[qv0 + j]) and
# ``sensordata`` rows (physics.SENSOR_*: root xpos 0:3, feet xpos 3:9, root xquat 9:13, feet xipos
# 13:19, then the foot-major (foot, slot) contact counts from ``c0``).
_ROOT, _FEET, _QUAT, _COM = SENSOR_ROOT_POS.start, SENSOR_FEET_POS.start, SENSOR_ROOT_QUAT.start, SENSOR_FEET_COM.start
_RIGHT, _LEFT = _FEET, _FEET + 3


@njit(cache=True)
def _row_pose(sens, i, c0, n_slots, target):
    """Root roll, pitch, yaw; height above the lowest foot; (right, left) foot on any stone; a
    foot on the target stone's slot."""
    w, x, y, z = sens[i, _QUAT], sens[i, _QUAT + 1], sens[i, _QUAT + 2], sens[i, _QUAT + 3]
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(min(max(2 * (w * y - z * x), -1.0), 1.0))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    height = sens[i, _ROOT + 2] - min(sens[i, _RIGHT + 2], sens[i, _LEFT + 2])
    touch_r = touch_l = False
    for k in range(n_slots):
        touch_r |= sens[i, c0 + k] > 0
        touch_l |= sens[i, c0 + n_slots + k] > 0
    slot = target % n_slots
    touch_target = sens[i, c0 + slot] > 0 or sens[i, c0 + n_slots + slot] > 0
    return roll, pitch, yaw, height, touch_r, touch_l, touch_target


@njit(cache=True)
def _tall_height(sens, i):
    """ALLSTEPS's height for the "tall" rule (TERMINATIONS "allsteps"): the point TALL_ROOT_OFFSET
    above the chest's centre along its z axis, over the lower of the feet's centres of mass."""
    x, y = sens[i, _QUAT + 1], sens[i, _QUAT + 2]
    up = TALL_ROOT_OFFSET * (1.0 - 2.0 * (x * x + y * y))  # the chest z axis' world z, R[2, 2]
    return sens[i, _ROOT + 2] + up - min(sens[i, _COM + 2], sens[i, _COM + 5])


@njit(cache=True)
def _tall_heights(sens, rows):
    """``_tall_height`` of each row in ``rows``: (len(rows),)."""
    out = np.empty(len(rows))
    for r in range(len(rows)):
        out[r] = _tall_height(sens, rows[r])
    return out


@njit(cache=True)
def _scaled(state, i, qadr, lo, hi, j):
    """Hinge j's angle scaled to [-1, 1] over its range."""
    return 2.0 * (state[i, 1 + qadr[j]] - lo[j]) / (hi[j] - lo[j]) - 1.0


@njit(cache=True)
def _observe(rows, state, sens, qv0, qadr, vadr, lo, hi, c0, n_slots, top, tilt, target, last, behind, out):
    """The 60-value observation (allsteps.md "Observation") of each row in ``rows`` into ``out``,
    then, if ``behind``, the 5 values of the stone behind the target (OBS_DIM_BEHIND). ``last[r]``:
    row ``rows[r]``'s last stone; a target beyond it (a walk told its layout ends behind it,
    ``StonesTask.observe(last=...)``) is observed as that last stone, as the task holds it there."""
    nh = len(qadr)
    for r in range(len(rows)):
        i = rows[r]
        roll, pitch, yaw, height, touch_r, touch_l, _ = _row_pose(sens, i, c0, n_slots, target[i])
        c, s = math.cos(yaw), math.sin(yaw)
        vx, vy, vz = state[i, qv0], state[i, qv0 + 1], state[i, qv0 + 2]
        robot = np.empty(OBS_ROBOT)
        robot[0], robot[1], robot[2], robot[3] = height, c * vx + s * vy, -s * vx + c * vy, vz  # yaw frame
        robot[4], robot[5] = roll, pitch
        for j in range(nh):
            robot[6 + j] = _scaled(state, i, qadr, lo, hi, j)
            robot[6 + nh + j] = 0.1 * state[i, qv0 + vadr[j]]
        robot[6 + 2 * nh] = 1.0 if touch_r else 0.0
        robot[7 + 2 * nh] = 1.0 if touch_l else 0.0
        for j in range(OBS_ROBOT):
            out[r, j] = min(max(robot[j], -5.0), 5.0)
        # the targets, then the stone behind: with a target that advances after 2 steps of contact
        # the walk no longer sees the stone it is stepping up onto (README, session 14)
        tk = min(target[i], last[r])
        for k in range(OBS_TARGETS + (1 if behind else 0)):
            t = min(tk + k, last[r]) if k < OBS_TARGETS else tk - 1
            dx, dy, dz = (top[i, t, 0] - sens[i, _ROOT], top[i, t, 1] - sens[i, _ROOT + 1],
                          top[i, t, 2] - sens[i, _ROOT + 2])
            dist = math.hypot(dx, dy)
            angle = math.atan2(dy, dx) - yaw
            o = OBS_ROBOT + 5 * k
            out[r, o], out[r, o + 1], out[r, o + 2] = math.sin(angle) * dist, math.cos(angle) * dist, dz
            out[r, o + 3], out[r, o + 4] = tilt[i, t, 0], tilt[i, t, 1]


@njit(cache=True)
def _reward(actions, act_dof, state, sens, qv0, qadr, vadr, lo, hi, c0, n_slots, top, cell, target, last, contact_run,
            bonus_paid, prev_dist, since_progress, steps, stall_steps, cell_reached, cell_failed,
            reward, terms, cause, truncated, allsteps_tall, step_com, speed_3d, advance_steps, advance_over_breaks):
    """Every row's reward terms (allsteps.md "Reward and termination", TERMS order) into ``terms``
    and their sum into ``reward``; advances the targets and counts arrivals and falls per cell.
    ``cause``: the FALL_CAUSES code of the rule that ended the row's episode, 0 if none. ``last``: each
    row's last stone (N_STONES - 1 but for ``StonesTask.end_stones``): the target stops there."""
    nh = len(qadr)
    for i in range(len(target)):
        k = target[i]
        roll, pitch, _, height, _, _, on_target = _row_pose(sens, i, c0, n_slots, k)
        rx, ry, rz = sens[i, _ROOT], sens[i, _ROOT + 1], sens[i, _ROOT + 2]
        # progress: toward the stone after the target, (d_prev - d_now) / dt
        nxt = min(k + 1, last[i])
        dist = math.hypot(top[i, nxt, 0] - rx, top[i, nxt, 1] - ry)
        progress = (prev_dist[i] - dist) / DT
        # energy: each actuator's action times the velocity of the joint it drives (act_dof).
        # Actuators are not in joint order; sessions 1-7 paired action u with hinge u's velocity
        # (abdomen torques with right-arm speeds, ...), a reward that was not left-right symmetric
        # (found by tests/test_humanoid_mirror.py).
        work = effort = 0.0
        nu = len(act_dof)
        for u in range(nu):
            work += abs(actions[i, u] * 0.1 * state[i, qv0 + act_dof[u]])
            effort += actions[i, u] ** 2
        energy = -(ENERGY_VEL_COEF * work / nu + ENERGY_ACT_COEF * effort / nu)
        # step bonus once, on first contact with the target stone, by the nearer foot (STEP_POINTS)
        cx, cy = top[i, k, 0], top[i, k, 1]
        r, l = (_COM, _COM + 3) if step_com else (_RIGHT, _LEFT)
        fd = min(math.hypot(sens[i, r] - cx, sens[i, r + 1] - cy), math.hypot(sens[i, l] - cx, sens[i, l + 1] - cy))
        step_bonus = 0.0
        if on_target and not bonus_paid[i]:
            step_bonus = STEP_BONUS * math.exp(-fd / STEP_BONUS_SCALE)
            bonus_paid[i] = True
            # the last stone has no stone after it to pass it: touching it passes the one before it now
            if k == last[i] and k >= 1 and cell[i, k - 1] >= 0:
                cell_reached[cell[i, k - 1]] += 1
        # ADVANCES: "later" counts unbroken contact, "paper" every step with a foot on the target
        contact_run[i] = contact_run[i] + 1 if on_target else (contact_run[i] if advance_over_breaks else 0)
        reached = on_target and contact_run[i] >= advance_steps and k < last[i]
        near = math.hypot(rx - cx, ry - cy) < TARGET_BONUS_RADIUS
        target_bonus = TARGET_BONUS if (k == last[i] and near) else 0.0
        v = math.hypot(state[i, qv0], state[i, qv0 + 1])
        if speed_3d:  # SPEED_PENALTIES
            v = math.hypot(v, state[i, qv0 + 2])
        speed = -max(v - SPEED_LIMIT, 0.0)
        # a fall: too low above the lowest foot (TERMINATIONS), or off the stones
        floor = min(top[i, k - 1, 2], top[i, k, 2]) + FELL_MARGIN
        toppled = (_tall_height(sens, i) if allsteps_tall else height) <= TALL_HEIGHT
        down = toppled or rz < floor
        code = (1 if toppled else 2) if down else 0  # FALL_CAUSES; toppled first, as both may hold
        tall = FALL_PENALTY if down else TALL_BONUS
        posture = 0.0
        if not (PITCH_OK[0] < pitch < PITCH_OK[1]):
            posture -= abs(pitch)
        if not (ROLL_OK[0] < roll < ROLL_OK[1]):
            posture -= abs(roll)
        at_limit = 0
        for j in range(nh):
            at_limit += abs(_scaled(state, i, qadr, lo, hi, j)) > JOINT_LIMIT_FRACTION
        joints = -JOINT_LIMIT_COST * at_limit
        values = (progress, energy, step_bonus, target_bonus, speed, tall, posture, joints)  # TERMS order
        total = 0.0
        for j in range(len(values)):
            terms[i, j] = values[j]
            total += values[j]
        reward[i] = total
        if reached:
            target[i] = k + 1
            contact_run[i] = 0
            bonus_paid[i] = False
            nxt = min(k + 2, last[i])
            prev_dist[i] = math.hypot(top[i, nxt, 0] - rx, top[i, nxt, 1] - ry)
            since_progress[i] = 0
            if k >= 1 and cell[i, k - 1] >= 0:  # touching stone k passes stone k - 1 (curriculum.py)
                cell_reached[cell[i, k - 1]] += 1
        else:
            prev_dist[i] = dist
            # on the last stone there is nothing left to reach: standing there is the walk's end, not a stall
            since_progress[i] = 0 if (k == last[i] and on_target) else since_progress[i] + 1
        if stall_steps >= 0 and since_progress[i] >= stall_steps and not down:
            down, code = True, 3  # the stall time-out ends like a fall, no extra penalty
        # outcomes per cell: a fall fails both stones in flight, the one the episode was going
        # for and the one it stood on (not yet passed); curriculum.py, "pass". On a last stone
        # touched, the one before is passed already (above): the fall fails the last alone.
        if down:
            k = target[i]
            if cell[i, k] >= 0:
                cell_failed[cell[i, k]] += 1
            if k >= 1 and cell[i, k - 1] >= 0 and not (k == last[i] and bonus_paid[i]):
                cell_failed[cell[i, k - 1]] += 1
        cause[i] = code
        truncated[i] = not down and steps[i] >= MAX_STEPS


def check_end_stones(end_stones) -> tuple[int, int] | None:
    """``StonesTask.end_stones`` checked: None, or (low, high) with N_FLAT <= low <= high < N_STONES."""
    if end_stones is None:
        return None
    lo, hi = (int(v) for v in end_stones)
    if not N_FLAT <= lo <= hi <= N_STONES - 1:
        raise ValueError(f"end_stones must be (low, high) with {N_FLAT} <= low <= high <= {N_STONES - 1}, "
                         f"got {tuple(end_stones)}")
    return lo, hi


@dataclass(frozen=True)
class Physics:
    """Named readings of N simulators (shapes with a leading N), from BatchPhysics's arrays:
    for tests and accessors; the per-step maths reads the arrays directly (``_reward``)."""

    qpos: np.ndarray  # (N, nq)
    qvel: np.ndarray  # (N, nv)
    root_pos: np.ndarray  # (N, 3)
    root_quat: np.ndarray  # (N, 4) w, x, y, z
    feet_pos: np.ndarray  # (N, 2, 3) right, left
    touch: np.ndarray  # (N, 2) bool: foot on any stone (in a slot)
    touch_target: np.ndarray  # (N,) bool: a foot on the env's target stone
    height: np.ndarray  # (N,) root height above the lowest foot, body frames (obs[0]; the "frames" tall rule)
    tall_height: np.ndarray  # (N,) the "allsteps" tall rule's height (TERMINATIONS)


class StonesTask:
    """Task state of N humanoids (layouts, target stone, counters) and the obs/reward maths."""

    def __init__(self, model: mujoco.MjModel, n: int, level: int, stall_steps: int | None = None,
                 observe_behind: bool = False, termination: str = "allsteps", step_point: str = "com",
                 speed_penalty: str = "3d", start: str = "running", end_stones: tuple[int, int] | None = None,
                 advance: str = "later"):
        for name, value, allowed in (("termination", termination, TERMINATIONS), ("step_point", step_point, STEP_POINTS),
                                     ("speed_penalty", speed_penalty, SPEED_PENALTIES), ("start", start, STARTS),
                                     ("advance", advance, ADVANCES)):
            if value not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
        m = self.model = model
        self.n = n
        self.termination = termination
        """How the "tall" rule measures height (TERMINATIONS)."""
        self.step_point = step_point
        """The point of each foot the step bonus measures (STEP_POINTS)."""
        self.speed_penalty = speed_penalty
        """What the speed penalty measures (SPEED_PENALTIES)."""
        self.start = start
        """How a reset poses the body (STARTS)."""
        self.advance = advance
        """When the target advances (ADVANCES)."""
        self.end_stones = check_end_stones(end_stones)
        """Training aid, off (None) by default: each reset draws its layout's last stone uniformly from these two,
        inclusive, after the layout and the start pose (so a row's episode is the same up to there); the stones after
        it are parked. Why (session 54): standing on the task's own last stone pays the tall and target bonus, so a
        walker trained on layouts that end can learn to stop, which no stander trained from the walk's arrivals did
        (session 53); evaluated, the walk is told where its layout ends (``observe(last=...)``)."""
        self.observe_behind = bool(observe_behind)
        self.obs_dim = OBS_DIM_BEHIND if self.observe_behind else OBS_DIM
        """60 values (the paper version) or, observing the stone behind, 65 (OBS_DIM_BEHIND)."""
        # Training aid, off by default (evaluation follows ALLSTEPS): end an episode after this
        # many control steps without reaching a new stone. Without it our PPO settled on
        # standing on stone 0 (2 x 1000 tall bonus), see ppo.py's curriculum_min_stones.
        self.stall_steps = stall_steps
        self.since_progress = np.zeros(n, np.int64)
        hinges = hinge_joints(m)
        self.qadr, self.vadr = m.jnt_qposadr[hinges], m.jnt_dofadr[hinges]
        self.act_dof = m.jnt_dofadr[m.actuator_trnid[:, 0]]
        """(nu,) velocity address of the joint each actuator drives (actuator order is not joint order)."""
        self.lo, self.hi = m.jnt_range[hinges, 0], m.jnt_range[hinges, 1]
        self.running_start = np.array([RUNNING_START.get(m.joint(j).name, 0.0) for j in hinges])
        """(n hinges,) RUNNING_START in hinge order (STARTS "running")."""
        body = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        self.sole_geoms = np.flatnonzero(np.isin(m.geom_bodyid, [body(f) for f in FEET]))
        self.root = body("chest")
        self.n_slots = 0  # stone slots (stones.py, "Stone slots"): bodies stone0, stone1, ...
        while body(f"stone{self.n_slots}") >= 0:
            self.n_slots += 1
        if self.n_slots < BEHIND + 3:
            raise ValueError(f"the task needs >= {BEHIND + 3} stone slots (behind, target, next); "
                             f"the model has {self.n_slots}: build it with physics.load_model()")
        self.contacts = sensor_contacts(self.n_slots)
        if m.nsensordata != self.contacts.stop:
            raise ValueError("the task reads the sensors of physics.load_model(); this model has "
                             f"{m.nsensordata} sensor values, expected {self.contacts.stop}")
        self.stone_mocap = np.array([m.body_mocapid[body(f"stone{j}")] for j in range(self.n_slots)])
        """(n_slots,) mocap index of each slot's body."""
        self.level = np.full(n, int(level))
        self.cell_probs: np.ndarray | None = None
        """Adaptive sampling (curriculum.py): the (yaw, pitch) cell distribution new layouts use."""
        self.layout_options: dict = {}
        """Diagnostics: more of ``stones.make_layout``'s arguments for new layouts (``fixed``, ``n_flat``)."""
        self.cell = np.full((n, N_STONES), -1)  # each stone's (yaw, pitch) cell; -1: the flat start
        self.cell_reached = np.zeros(GRID * GRID, np.int64)
        """Stones reached, per cell, since the task was made (all rows; read by the sampler)."""
        self.cell_failed = np.zeros(GRID * GRID, np.int64)
        """Episodes that fell (or stalled) on their way to a stone of the cell."""
        self.top = np.zeros((n, N_STONES, 3))
        self.tilt = np.zeros((n, N_STONES, 2))
        self.stone_yaw = np.zeros((n, N_STONES))
        self.stone_pos = np.zeros((n, N_STONES, 3))  # box centres and quaternions of the sequence
        self.stone_quat = np.zeros((n, N_STONES, 4))
        self.target = np.ones(n, np.int64)
        self.last = np.full(n, N_STONES - 1, np.int64)
        """(N,) each row's last stone: the target stops there (N_STONES - 1 unless ``end_stones``)."""
        self.contact_run = np.zeros(n, np.int64)
        self.bonus_paid = np.zeros(n, bool)
        self.fall_cause = np.zeros(n, np.int8)
        """Per row, the FALL_CAUSES code of the rule that ended its episode at the last step (0: none)."""
        self.steps = np.zeros(n, np.int64)
        self.prev_dist = np.zeros(n)
        self._rows = np.arange(n)

    # ---- reading the simulators --------------------------------------------------------------
    def read(self, physics: BatchPhysics, rows: np.ndarray | None = None) -> Physics:
        """Readings of task rows ``rows`` (default all) from the state and sensor arrays.

        Sensor layout (``physics.SENSOR_*``, written by ``load_model``): root xpos, right and left foot xpos, root
        xquat, then the (foot, stone) contact counts. As with reading an MjData after
        mj_step, qpos/qvel are after the last substep and the sensors (poses, contacts)
        from its start.
        """
        rows = self._rows if rows is None else rows
        s, n = physics.sensordata[rows], len(rows)
        counts = s[:, self.contacts].reshape(n, 2, self.n_slots) > 0  # (n, foot, slot)
        touch = counts.any(axis=2)
        touch_target = counts[np.arange(n), :, self.target[rows] % self.n_slots].any(axis=1)
        qpos, root, quat = physics.qpos[rows], s[:, SENSOR_ROOT_POS], s[:, SENSOR_ROOT_QUAT]
        feet = s[:, SENSOR_FEET_POS].reshape(n, 2, 3)
        return Physics(qpos, physics.qvel[rows], root, quat, feet, touch, touch_target,
                       height=root[:, 2] - feet[:, :, 2].min(axis=1),
                       tall_height=_tall_heights(physics.sensordata, np.asarray(rows, np.int64)))

    # ---- reset ------------------------------------------------------------------------------------
    def reset_one(self, i: int, data: mujoco.MjData, rng: np.random.Generator) -> None:
        mujoco.mj_resetData(self.model, data)
        layout = make_layout(int(self.level[i]), rng, cell_probs=self.cell_probs, **self.layout_options)
        self.top[i], self.tilt[i], self.stone_yaw[i], self.cell[i] = layout.top, layout.tilt, layout.yaw, layout.cell
        self.stone_pos[i], self.stone_quat[i] = stone_poses(layout)
        if self.start == "running":  # STARTS
            q = self.running_start + rng.uniform(-RUNNING_NOISE, RUNNING_NOISE, len(self.qadr))
            u = np.clip(2.0 * (q - self.lo) / (self.hi - self.lo) - 1.0, -RUNNING_CLIP, RUNNING_CLIP)
            data.qpos[self.qadr] = self.lo + 0.5 * (u + 1.0) * (self.hi - self.lo)
            data.qvel[:] = 0.0
            mujoco.mj_kinematics(self.model, data)
            data.qpos[2] += self.top[i, 0, 2] + START_CLEARANCE - lowest_point(self.model, data, self.sole_geoms)
        else:
            q = data.qpos[self.qadr] + rng.uniform(-INIT_QPOS_NOISE, INIT_QPOS_NOISE, len(self.qadr))
            data.qpos[self.qadr] = np.clip(q, self.lo, self.hi)
            data.qvel[:] = rng.uniform(-INIT_QVEL_NOISE, INIT_QVEL_NOISE, self.model.nv)
            data.qpos[2] += START_CLEARANCE  # start just above stone 0
        self.last[i] = N_STONES - 1 if self.end_stones is None else rng.integers(self.end_stones[0],
                                                                                 self.end_stones[1] + 1)
        # Slot j holds stone j: the window of target 1 (stones -1..n_slots-2, slot n_slots-1
        # taking stone n_slots-1 early, as the first arrival would).
        k = np.arange(self.n_slots)
        j = np.minimum(k, self.last[i])
        data.mocap_pos[self.stone_mocap] = np.where((k <= self.last[i])[:, None], self.stone_pos[i, j], PARKED)
        data.mocap_quat[self.stone_mocap] = self.stone_quat[i, j]
        mujoco.mj_forward(self.model, data)
        self.target[i], self.contact_run[i], self.bonus_paid[i], self.steps[i] = 1, 0, False, 0
        self.since_progress[i] = 0
        d = self.top[i, 2, :2] - data.xpos[self.root][:2]  # progress is measured to the stone after the target
        self.prev_dist[i] = float(np.hypot(d[0], d[1]))

    def recycle(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For rows whose target has just advanced: (mocap index, box centre, quaternion) of the
        slot that now takes the stone at the window's front (stones.py, "Stone slots")."""
        i = self.target[rows] - BEHIND + self.n_slots - 1
        have = i <= self.last[rows]
        j = np.minimum(i, self.last[rows])
        pos = np.where(have[:, None], self.stone_pos[rows, j], PARKED)
        return self.stone_mocap[i % self.n_slots], pos, self.stone_quat[rows, j]

    # ---- maths ------------------------------------------------------------------------------------
    def _kernel_args(self, physics: BatchPhysics) -> tuple:
        return (physics.state, physics.sensordata, 1 + self.model.nq, self.qadr, self.vadr, self.lo, self.hi,
                self.contacts.start, self.n_slots)

    def observe(self, physics: BatchPhysics, rows: np.ndarray | None = None,
                last: np.ndarray | None = None) -> np.ndarray:
        """(len(rows), obs_dim) float32 observations of task rows ``rows`` (default all).

        ``last`` (len(rows),): observe as if row ``rows[j]``'s layout ended at stone ``last[j]`` (default: where it
        does, ``self.last``); a target beyond it is observed as that stone, as the task would hold it. For the
        observation only: a walk trained on layouts that end (``end_stones``) told to stop there."""
        rows = self._rows if rows is None else np.asarray(rows, np.int64)
        if last is None:
            last = self.last[rows]
        else:
            last = np.asarray(last, np.int64)
            if last.shape != rows.shape or np.any(last < 1) or np.any(last > self.last[rows]):
                raise ValueError(f"last must be ({len(rows)},) stones in 1..each row's last, got {last}")
        out = np.empty((len(rows), self.obs_dim), np.float32)
        _observe(rows, *self._kernel_args(physics), self.top, self.tilt, self.target, last, self.observe_behind,
                 out)
        return out

    def end_layout(self, physics: BatchPhysics, rows: np.ndarray, stones: np.ndarray) -> None:
        """End rows ``rows``'s layouts mid-episode at ``stones`` (len(rows),): each the stone the row stands on (its
        target's predecessor) or its target. From here the task holds the target there, pays its target bonus and
        counts no stall on it, as on a layout drawn to end there (``end_stones``); on the stone stood on its step
        bonus counts as paid. Nothing moves: the stones after stay (a walk handed over at an alarm,
        ``stop_walk(ended=True)``, has them too; the observation no longer shows them), and the stone stood on keeps
        its slot (the window holds BEHIND stones behind the target). Progress, (d_prev - d_now) / dt (allsteps.md),
        is measured to the new last stone from now on, so d_prev is taken afresh: the one kept was to the stone
        after the target, and the next step would pay the gap as progress."""
        rows, stones = np.asarray(rows, np.int64), np.asarray(stones, np.int64)
        k = self.target[rows]
        bad = (stones.shape != rows.shape) or np.any((stones < k - 1) | (stones > k) | (stones < 1)
                                                     | (stones > self.last[rows]))
        if bad:
            raise ValueError(f"stones must be ({len(rows)},), each the row's target or the stone before it, in "
                             f"1..its layout's last; got {stones.tolist()} for targets {k.tolist()}")
        # a target touched already that becomes the last stone passes the stone before it now, as in _reward
        touched = rows[(stones == k) & self.bonus_paid[rows]]
        c = self.cell[touched, self.target[touched] - 1]
        np.add.at(self.cell_reached, c[c >= 0], 1)
        back = rows[stones < k]
        self.target[back], self.bonus_paid[back] = stones[stones < k], True
        self.last[rows], self.since_progress[rows] = stones, 0
        root = physics.sensordata[rows][:, SENSOR_ROOT_POS]  # as _reward reads it
        d = self.top[rows, stones, :2] - root[:, :2]
        self.prev_dist[rows] = np.hypot(d[:, 0], d[:, 1])

    def stones_reached(self) -> np.ndarray:
        """(N,) the stones each row's walk has reached: the ones its target has advanced past (target - 1), and a
        last stone once touched (nothing after it to advance to). So an end on the stone stood on (``end_layout``,
        its step bonus counted as paid), which moves the target back onto it, keeps the count."""
        return self.target - 1 + ((self.target == self.last) & self.bonus_paid)

    def reward(self, physics: BatchPhysics, actions: np.ndarray):
        """Reward terms after a control step; advances targets and counts cell outcomes.

        -> (reward (N,), terms (N, len(TERMS)) in TERMS order, fell (N,), truncated (N,)).
        """
        n = self.n
        reward, terms = np.empty(n), np.empty((n, len(TERMS)))
        truncated = np.empty(n, bool)
        stall = -1 if self.stall_steps is None else int(self.stall_steps)
        _reward(np.ascontiguousarray(actions, np.float64), self.act_dof, *self._kernel_args(physics), self.top,
                self.cell, self.target, self.last, self.contact_run, self.bonus_paid, self.prev_dist,
                self.since_progress, self.steps, stall, self.cell_reached, self.cell_failed, reward, terms,
                self.fall_cause, truncated,
                self.termination == "allsteps", self.step_point == "com", self.speed_penalty == "3d",
                *self._advance_args())
        return reward, terms, self.fall_cause > 0, truncated

    def _advance_args(self) -> tuple[int, bool]:
        """(steps of contact, counted over breaks) of the ADVANCES rule."""
        return (PAPER_CONTACT_FRAMES, True) if self.advance == "paper" else (CONTACT_STEPS_TO_ADVANCE, False)

    # ---- snapshot of one row -----------------------------------------------------------------
    _FIELDS = ("level", "top", "tilt", "stone_yaw", "stone_pos", "stone_quat", "cell", "target", "last",
               "contact_run", "bonus_paid", "steps", "prev_dist", "since_progress")

    def get_row(self, i: int) -> dict:
        return {k: np.copy(getattr(self, k)[i]) for k in self._FIELDS}

    def set_row(self, i: int, row: dict) -> None:
        for k in self._FIELDS:  # a row taken before session 54 has no "last": its layout ran to the end
            getattr(self, k)[i] = row.get(k, N_STONES - 1) if k == "last" else row[k]
