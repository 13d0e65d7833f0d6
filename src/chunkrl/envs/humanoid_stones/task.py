"""The stepping-stone task's state, observation and reward, vectorised over N humanoids.

One implementation serves the single env (N = 1) and the batched vector env (N envs),
so both compute exactly the same numbers. Per step it takes the state and sensor arrays
of :class:`~chunkrl.envs.humanoid_stones.physics.BatchPhysics` (:class:`Physics`) and
does all the maths as array operations: the per-env Python version spent ~0.3 ms per
control step outside MuJoCo, against ~0.06 ms of physics (profiled, 16 envs, random actions).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from chunkrl.envs.humanoid_stones.physics import (SENSOR_FEET_POS, SENSOR_ROOT_POS, SENSOR_ROOT_QUAT, BatchPhysics,
                                                  sensor_contacts)
from chunkrl.envs.humanoid_stones.stones import BEHIND, GRID, N_STONES, PARKED, make_layout, stone_poses

CONTROL_HZ = 60.0
MAX_STEPS = 1000
DT = 1.0 / CONTROL_HZ
OBS_ROBOT = 50
OBS_TARGETS = 2  # next two stones, 5 values each
OBS_DIM = OBS_ROBOT + 5 * OBS_TARGETS
CONTACT_STEPS_TO_ADVANCE = 2
STEP_BONUS = 50.0
STEP_BONUS_SCALE = 0.25  # m
TARGET_BONUS = 2.0
TARGET_BONUS_RADIUS = 0.15  # m
SPEED_LIMIT = 1.6  # m/s
TALL_HEIGHT = 0.7  # m
TALL_BONUS, FALL_PENALTY = 2.0, -1.0
ENERGY_VEL_COEF, ENERGY_ACT_COEF = 4.5, 0.225
JOINT_LIMIT_FRACTION, JOINT_LIMIT_COST = 0.99, 0.1
PITCH_OK, ROLL_OK = (-0.2, 0.4), (-0.4, 0.4)
FELL_MARGIN = 0.35  # m
INIT_QPOS_NOISE, INIT_QVEL_NOISE = 0.05, 0.1
TERMS = ("progress", "energy", "step_bonus", "target_bonus", "speed", "tall", "posture", "joints")


@dataclass(frozen=True)
class Physics:
    """Per-step readings of N simulators (shapes with a leading N), and what is derived from
    them more than once per step (computed once in :meth:`StonesTask.read`)."""

    qpos: np.ndarray  # (N, nq)
    qvel: np.ndarray  # (N, nv)
    root_pos: np.ndarray  # (N, 3)
    root_quat: np.ndarray  # (N, 4) w, x, y, z
    feet_pos: np.ndarray  # (N, 2, 3) right, left
    touch: np.ndarray  # (N, 2) bool: foot on any stone (in a slot)
    touch_target: np.ndarray  # (N,) bool: a foot on the env's target stone
    ang: np.ndarray  # (N, 3) root roll, pitch, yaw
    height: np.ndarray  # (N,) root height above the lowest foot (obs[0] and the "tall" rule)
    scaled: np.ndarray  # (N, 21) hinge angles scaled to [-1, 1] over their ranges


def rpy(quat: np.ndarray) -> np.ndarray:
    """(N, 4) w, x, y, z -> (N, 3) roll, pitch, yaw."""
    w, x, y, z = quat.T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=1)


class StonesTask:
    """Task state of N humanoids (layouts, target stone, counters) and the obs/reward maths."""

    def __init__(self, model: mujoco.MjModel, n: int, level: int, stall_steps: int | None = None):
        m = self.model = model
        self.n = n
        # Training aid, off by default (evaluation follows ALLSTEPS): end an episode after this
        # many control steps without reaching a new stone. Without it our PPO settled on
        # standing on stone 0 (2 x 1000 tall bonus), see ppo.py's curriculum_min_stones.
        self.stall_steps = stall_steps
        self.since_progress = np.zeros(n, np.int64)
        hinges = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        self.qadr, self.vadr = m.jnt_qposadr[hinges], m.jnt_dofadr[hinges]
        self.lo, self.hi = m.jnt_range[hinges, 0], m.jnt_range[hinges, 1]
        body = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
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
        self.contact_run = np.zeros(n, np.int64)
        self.bonus_paid = np.zeros(n, bool)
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
                       ang=rpy(quat), height=root[:, 2] - feet[:, :, 2].min(axis=1),
                       scaled=2.0 * (qpos[:, self.qadr] - self.lo) / (self.hi - self.lo) - 1.0)

    # ---- reset ------------------------------------------------------------------------------------
    def reset_one(self, i: int, data: mujoco.MjData, rng: np.random.Generator) -> None:
        mujoco.mj_resetData(self.model, data)
        layout = make_layout(int(self.level[i]), rng, cell_probs=self.cell_probs)
        self.top[i], self.tilt[i], self.stone_yaw[i], self.cell[i] = layout.top, layout.tilt, layout.yaw, layout.cell
        self.stone_pos[i], self.stone_quat[i] = stone_poses(layout)
        # Slot j holds stone j: the window of target 1 (stones -1..n_slots-2, slot n_slots-1
        # taking stone n_slots-1 early, as the first arrival would).
        k = np.arange(self.n_slots)
        j = np.minimum(k, N_STONES - 1)
        data.mocap_pos[self.stone_mocap] = np.where((k < N_STONES)[:, None], self.stone_pos[i, j], PARKED)
        data.mocap_quat[self.stone_mocap] = self.stone_quat[i, j]
        q = data.qpos[self.qadr] + rng.uniform(-INIT_QPOS_NOISE, INIT_QPOS_NOISE, len(self.qadr))
        data.qpos[self.qadr] = np.clip(q, self.lo, self.hi)
        data.qvel[:] = rng.uniform(-INIT_QVEL_NOISE, INIT_QVEL_NOISE, self.model.nv)
        data.qpos[2] += 0.01  # start just above stone 0
        mujoco.mj_forward(self.model, data)
        self.target[i], self.contact_run[i], self.bonus_paid[i], self.steps[i] = 1, 0, False, 0
        self.since_progress[i] = 0
        d = self.top[i, 2, :2] - data.xpos[self.root][:2]  # progress is measured to the stone after the target
        self.prev_dist[i] = float(np.hypot(d[0], d[1]))

    def recycle(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For rows whose target has just advanced: (mocap index, box centre, quaternion) of the
        slot that now takes the stone at the window's front (stones.py, "Stone slots")."""
        i = self.target[rows] - BEHIND + self.n_slots - 1
        have = i < N_STONES
        j = np.minimum(i, N_STONES - 1)
        pos = np.where(have[:, None], self.stone_pos[rows, j], PARKED)
        return self.stone_mocap[i % self.n_slots], pos, self.stone_quat[rows, j]

    # ---- maths ------------------------------------------------------------------------------------
    def _stone(self, k: np.ndarray) -> np.ndarray:
        return np.minimum(k, N_STONES - 1)

    def progress_distance(self, ph: Physics) -> np.ndarray:
        d = self.top[self._rows, self._stone(self.target + 1), :2] - ph.root_pos[:, :2]
        return np.hypot(d[:, 0], d[:, 1])

    def observe(self, ph: Physics, rows: np.ndarray | None = None) -> np.ndarray:
        """Observations of the rows ``ph`` was read for (default all)."""
        rows = self._rows if rows is None else rows
        ang = ph.ang
        yaw = ang[:, 2]
        c, s = np.cos(yaw), np.sin(yaw)
        v = ph.qvel[:, 0:3]
        vel = np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], v[:, 2]], axis=1)  # yaw frame
        robot = np.concatenate([ph.height[:, None], vel, ang[:, :2], ph.scaled,
                                0.1 * ph.qvel[:, self.vadr], ph.touch.astype(float)], axis=1)
        parts = [np.clip(robot, -5.0, 5.0)]
        for k in range(OBS_TARGETS):
            i = self._stone(self.target[rows] + k)
            d = self.top[rows, i] - ph.root_pos
            dist = np.hypot(d[:, 0], d[:, 1])
            angle = np.arctan2(d[:, 1], d[:, 0]) - yaw
            parts.append(np.stack([np.sin(angle) * dist, np.cos(angle) * dist, d[:, 2],
                                   self.tilt[rows, i, 0], self.tilt[rows, i, 1]], axis=1))
        return np.concatenate(parts, axis=1).astype(np.float32)

    def reward(self, ph: Physics, actions: np.ndarray):
        """Reward terms after a control step; advances targets. -> (reward, terms, fell, truncated)."""
        rows = self._rows
        dist = self.progress_distance(ph)
        terms = {"progress": (self.prev_dist - dist) / DT}
        qdot = ph.qvel[:, self.vadr]
        terms["energy"] = -(ENERGY_VEL_COEF * np.abs(actions * 0.1 * qdot).mean(axis=1)
                            + ENERGY_ACT_COEF * (actions ** 2).mean(axis=1))
        # Step bonus once, on first contact with the target stone.
        centre = self.top[rows, self.target, :2]
        fd = np.hypot(*(ph.feet_pos[:, :, :2] - centre[:, None, :]).transpose(2, 0, 1)).min(axis=1)
        pay = ph.touch_target & ~self.bonus_paid
        terms["step_bonus"] = np.where(pay, STEP_BONUS * np.exp(-fd / STEP_BONUS_SCALE), 0.0)
        self.bonus_paid |= pay
        self.contact_run = np.where(ph.touch_target, self.contact_run + 1, 0)
        reached = ph.touch_target & (self.contact_run >= CONTACT_STEPS_TO_ADVANCE) & (self.target < N_STONES - 1)
        last = self.target == N_STONES - 1
        near = np.hypot(*(ph.root_pos[:, :2] - centre).T) < TARGET_BONUS_RADIUS
        terms["target_bonus"] = np.where(last & near, TARGET_BONUS, 0.0)
        terms["speed"] = -np.maximum(np.hypot(ph.qvel[:, 0], ph.qvel[:, 1]) - SPEED_LIMIT, 0.0)
        floor = np.minimum(self.top[rows, self.target - 1, 2], self.top[rows, self.target, 2]) + FELL_MARGIN
        fell = (ph.height <= TALL_HEIGHT) | (ph.root_pos[:, 2] < floor)
        terms["tall"] = np.where(fell, FALL_PENALTY, TALL_BONUS)
        roll, pitch = ph.ang[:, 0], ph.ang[:, 1]
        bad_pitch = ~((PITCH_OK[0] < pitch) & (pitch < PITCH_OK[1]))
        bad_roll = ~((ROLL_OK[0] < roll) & (roll < ROLL_OK[1]))
        terms["posture"] = -(np.where(bad_pitch, np.abs(pitch), 0.0) + np.where(bad_roll, np.abs(roll), 0.0))
        terms["joints"] = -JOINT_LIMIT_COST * (np.abs(ph.scaled) > JOINT_LIMIT_FRACTION).sum(axis=1)
        self.target = np.where(reached, self.target + 1, self.target)
        self.contact_run = np.where(reached, 0, self.contact_run)
        self.bonus_paid &= ~reached
        self.prev_dist = np.where(reached, self.progress_distance(ph), dist)
        reward = sum(terms[k] for k in TERMS)
        self.since_progress = np.where(reached, 0, self.since_progress + 1)
        if self.stall_steps is not None:
            fell = fell | (self.since_progress >= self.stall_steps)  # ends like a fall, no extra penalty
        self._count_outcomes(reached, fell)
        truncated = ~fell & (self.steps >= MAX_STEPS)
        return reward, terms, fell, truncated

    def _count_outcomes(self, reached: np.ndarray, fell: np.ndarray) -> None:
        """Per (yaw, pitch) cell: arrivals, and episodes ended on the way (``reached`` is judged
        on the target before this step's advance, ``fell`` on the one after)."""
        c = self.cell[self._rows, self.target - reached]  # the stone just reached where reached
        np.add.at(self.cell_reached, c[reached & (c >= 0)], 1)
        c = self.cell[self._rows, self.target]
        np.add.at(self.cell_failed, c[fell & (c >= 0)], 1)

    # ---- snapshot of one row -----------------------------------------------------------------
    _FIELDS = ("level", "top", "tilt", "stone_yaw", "stone_pos", "stone_quat", "cell", "target", "contact_run",
               "bonus_paid", "steps", "prev_dist", "since_progress")

    def get_row(self, i: int) -> dict:
        return {k: np.copy(getattr(self, k)[i]) for k in self._FIELDS}

    def set_row(self, i: int, row: dict) -> None:
        for k in self._FIELDS:
            getattr(self, k)[i] = row[k]
