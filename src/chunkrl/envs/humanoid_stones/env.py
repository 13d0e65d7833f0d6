"""Humanoid stepping stones (thesis §6.1): the ALLSTEPS task ported to MuJoCo.

Facts and their sources: ``shared/reference/allsteps.md``. The body is ``humanoid.xml``
(21 torque-controlled hinges, 1.62 m, 59.5 kg). Torque control at 60 Hz with 4 physics
substeps of 1/240 s; 1000-step episodes; stones float (no ground), a fall ends the
episode. Observation: the 60-value paper version (50 robot values clipped to +-5, then 5
values for each of the next two stones). Reward terms (each in ``info["reward_terms"]``,
their sum is the reward): progress, energy, step bonus, target bonus, speed, tall,
posture, joints.

Choices where the facts leave room (tested in tests/test_humanoid.py):
* A target stone counts as reached after ``CONTACT_STEPS_TO_ADVANCE`` = 2 consecutive
  control steps of foot contact with it (the later ALLSTEPS version; the paper used 30
  frames).
* Progress is measured to the stone after the target, as the facts say.
* "Tall" is the root height above the lowest foot; a fall off the stones (root below the
  lower of the previous and target stones' tops + 0.35 m) also ends the episode with -1.
* The step bonus uses the horizontal distance of the closest foot to the stone centre.
* Resets perturb joint angles by U(-0.05, 0.05) rad and velocities by U(-0.1, 0.1).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from chunkrl.envs.humanoid_stones.stones import MAX_LEVEL, N_STONES, make_layout, stone_pose

XML = Path(__file__).with_name("humanoid.xml")
CONTROL_HZ = 60.0
SUBSTEPS = 4  # physics steps of 1/240 s per control step
MAX_STEPS = 1000
DT = 1.0 / CONTROL_HZ
OBS_ROBOT = 50
OBS_TARGETS = 2  # next two stones, 5 values each
CONTACT_STEPS_TO_ADVANCE = 2
STEP_BONUS = 50.0
STEP_BONUS_SCALE = 0.25  # m
TARGET_BONUS = 2.0
SPEED_LIMIT = 1.6  # m/s
TALL_HEIGHT = 0.7  # m
TALL_BONUS, FALL_PENALTY = 2.0, -1.0
ENERGY_VEL_COEF, ENERGY_ACT_COEF = 4.5, 0.225
JOINT_LIMIT_FRACTION, JOINT_LIMIT_COST = 0.99, 0.1
PITCH_OK, ROLL_OK = (-0.2, 0.4), (-0.4, 0.4)
FELL_MARGIN = 0.35  # m
INIT_QPOS_NOISE, INIT_QVEL_NOISE = 0.05, 0.1


def yaw_rotation(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # world -> yaw frame


class HumanoidStonesEnv(gym.Env):
    """ALLSTEPS stepping stones; ``curriculum_level`` 0 (flat) .. 5 (the paper's ranges)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(CONTROL_HZ)}
    dt = DT

    def __init__(self, curriculum_level: int = MAX_LEVEL, render_mode: str | None = None,
                 model: mujoco.MjModel | None = None):
        self.model = model if model is not None else mujoco.MjModel.from_xml_path(str(XML))
        self.data = mujoco.MjData(self.model)
        self.render_mode = render_mode
        self.curriculum_level = int(curriculum_level)
        m = self.model
        self._hinges = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        self._qadr = m.jnt_qposadr[self._hinges]
        self._vadr = m.jnt_dofadr[self._hinges]
        self._lo, self._hi = m.jnt_range[self._hinges, 0], m.jnt_range[self._hinges, 1]
        self._gear = m.actuator_gear[:, 0].copy()
        self._root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "chest")
        self._feet = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{s}_foot") for s in ("right", "left")]
        self._foot_geoms = [{mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{s}_foot_{k}") for k in "ab"}
                            for s in ("right", "left")]
        self._foot_of = np.full(m.ngeom, -1, np.int64)
        for f, geoms in enumerate(self._foot_geoms):
            self._foot_of[list(geoms)] = f
        self._stone_geom0 = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "stone0")
        stone_ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"stone{i}") for i in range(N_STONES)]
        self._stone_of = np.full(m.ngeom, -1, np.int64)
        self._stone_of[stone_ids] = np.arange(N_STONES)
        self._stone_mocap = [m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"stone{i}")]
                             for i in range(N_STONES)]
        self.action_space = spaces.Box(-1.0, 1.0, shape=(m.nu,), dtype=np.float32)
        high = np.full(OBS_ROBOT + 5 * OBS_TARGETS, np.inf, np.float32)
        high[:OBS_ROBOT] = 5.0
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self._renderer = None
        self._reset_task_state()

    def _reset_task_state(self):
        self.layout = None
        self.target = 1
        self._contact_run = 0
        self._bonus_paid = False
        self._steps = 0
        self._prev_dist = 0.0

    # ---- named accessors ---------------------------------------------------------------
    @property
    def joint_angles(self) -> np.ndarray:
        return self.data.qpos[self._qadr]

    @property
    def joint_velocities(self) -> np.ndarray:
        return self.data.qvel[self._vadr]

    @property
    def root_pos(self) -> np.ndarray:
        return self.data.xpos[self._root]

    def root_rpy(self) -> tuple[float, float, float]:
        w, x, y, z = self.data.xquat[self._root]
        roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
        yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return float(roll), float(pitch), float(yaw)

    def foot_contacts(self) -> tuple[list[bool], set[int]]:
        """Per foot (right, left): touching any stone; and the set of stones touched.

        Vectorised with geom -> foot / geom -> stone lookup tables (a Python loop over
        contacts took 28% of a step; np.isin still took 30% of a batched step).
        """
        n = self.data.ncon
        if n == 0:
            return [False, False], set()
        g1, g2 = self.data.contact.geom1[:n], self.data.contact.geom2[:n]
        f1, f2 = self._foot_of[g1], self._foot_of[g2]
        k1, k2 = self._stone_of[g1], self._stone_of[g2]
        hit1, hit2 = (f1 >= 0) & (k2 >= 0), (f2 >= 0) & (k1 >= 0)
        feet = np.concatenate([f1[hit1], f2[hit2]])
        touch = [bool((feet == 0).any()), bool((feet == 1).any())]
        return touch, set(np.concatenate([k2[hit1], k1[hit2]]).tolist())

    def scaled_angles(self) -> np.ndarray:
        return 2.0 * (self.joint_angles - self._lo) / (self._hi - self._lo) - 1.0

    def height_above_lowest_foot(self) -> float:
        return float(self.root_pos[2] - min(self.data.xpos[f][2] for f in self._feet))

    def _target_values(self, i: int, yaw: float) -> np.ndarray:
        i = min(i, N_STONES - 1)
        d = self.layout.top[i] - self.root_pos
        dist = float(np.hypot(d[0], d[1]))
        angle = np.arctan2(d[1], d[0]) - yaw
        return np.array([np.sin(angle) * dist, np.cos(angle) * dist, d[2],
                         self.layout.tilt[i, 0], self.layout.tilt[i, 1]])

    def _obs(self, touch: list[bool] | None = None) -> np.ndarray:
        roll, pitch, yaw = self.root_rpy()
        vel = yaw_rotation(yaw) @ self.data.qvel[0:3]  # free joint linear velocity (world frame)
        if touch is None:
            touch, _ = self.foot_contacts()
        robot = np.concatenate([[self.height_above_lowest_foot()], vel, [roll, pitch], self.scaled_angles(),
                                0.1 * self.joint_velocities, np.array(touch, float)])
        robot = np.clip(robot, -5.0, 5.0)
        targets = np.concatenate([self._target_values(self.target + k, yaw) for k in range(OBS_TARGETS)])
        return np.concatenate([robot, targets]).astype(np.float32)

    def _progress_distance(self) -> float:
        d = self.layout.top[min(self.target + 1, N_STONES - 1)] - self.root_pos
        return float(np.hypot(d[0], d[1]))

    # ---- gymnasium API -----------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if options and "curriculum_level" in options:
            self.curriculum_level = int(options["curriculum_level"])
        rng = self.np_random
        mujoco.mj_resetData(self.model, self.data)
        self._reset_task_state()
        self.layout = make_layout(self.curriculum_level, rng)
        for i, mid in enumerate(self._stone_mocap):
            pos, quat = stone_pose(self.layout.top[i], self.layout.tilt[i], self.layout.yaw[i])
            self.data.mocap_pos[mid] = pos
            self.data.mocap_quat[mid] = quat
        self.data.qpos[self._qadr] += rng.uniform(-INIT_QPOS_NOISE, INIT_QPOS_NOISE, len(self._qadr))
        self.data.qpos[self._qadr] = np.clip(self.data.qpos[self._qadr], self._lo, self._hi)
        self.data.qvel[:] = rng.uniform(-INIT_QVEL_NOISE, INIT_QVEL_NOISE, self.model.nv)
        self.data.qpos[2] += 0.01  # start just above stone 0
        mujoco.mj_forward(self.model, self.data)
        self._prev_dist = self._progress_distance()
        return self._obs(), {"curriculum_level": self.curriculum_level}

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(self.model.nu), -1.0, 1.0)
        if not np.all(np.isfinite(a)):
            raise ValueError("humanoid got a non-finite action")
        self.data.ctrl[:] = a
        for _ in range(SUBSTEPS):
            mujoco.mj_step(self.model, self.data)
        self._steps += 1
        return self._after_physics(a)

    def _after_physics(self, a: np.ndarray):
        finite = bool(np.all(np.isfinite(self.data.qpos)) and np.all(np.isfinite(self.data.qvel)))
        if not finite:
            obs = np.zeros(self.observation_space.shape, np.float32)
            terms = dict.fromkeys(("progress", "energy", "step_bonus", "target_bonus", "speed", "posture", "joints"), 0.0)
            terms["tall"] = FALL_PENALTY
            return obs, float(sum(terms.values())), True, False, {"reward_terms": terms, "nonfinite": True}
        touch, stones = self.foot_contacts()
        terms: dict[str, float] = {}
        dist = self._progress_distance()
        terms["progress"] = (self._prev_dist - dist) / DT
        qdot = self.joint_velocities
        terms["energy"] = -(ENERGY_VEL_COEF * float(np.mean(np.abs(a * 0.1 * qdot))) + ENERGY_ACT_COEF * float(np.mean(a ** 2)))
        # Step bonus once, on first contact with the target stone.
        bonus = 0.0
        reached = False
        if self.target in stones:
            if not self._bonus_paid:
                centre = self.layout.top[self.target]
                fd = min(np.hypot(*(self.data.xpos[f][:2] - centre[:2])) for f in self._feet)
                bonus = STEP_BONUS * float(np.exp(-fd / STEP_BONUS_SCALE))
                self._bonus_paid = True
            self._contact_run += 1
            if self._contact_run >= CONTACT_STEPS_TO_ADVANCE and self.target < N_STONES - 1:
                reached = True
        else:
            self._contact_run = 0
        terms["step_bonus"] = bonus
        last = self.target == N_STONES - 1
        near = np.hypot(*(self.root_pos[:2] - self.layout.top[self.target][:2])) < 0.15
        terms["target_bonus"] = TARGET_BONUS if (last and near) else 0.0
        speed = float(np.hypot(*self.data.qvel[0:2]))
        terms["speed"] = -max(speed - SPEED_LIMIT, 0.0)
        height = self.height_above_lowest_foot()
        floor = min(self.layout.top[self.target - 1][2], self.layout.top[self.target][2]) + FELL_MARGIN
        fell = height <= TALL_HEIGHT or self.root_pos[2] < floor
        terms["tall"] = FALL_PENALTY if fell else TALL_BONUS
        roll, pitch, _ = self.root_rpy()
        terms["posture"] = -((abs(pitch) if not PITCH_OK[0] < pitch < PITCH_OK[1] else 0.0)
                             + (abs(roll) if not ROLL_OK[0] < roll < ROLL_OK[1] else 0.0))
        terms["joints"] = -JOINT_LIMIT_COST * float(np.sum(np.abs(self.scaled_angles()) > JOINT_LIMIT_FRACTION))
        if reached:
            self.target += 1
            self._contact_run = 0
            self._bonus_paid = False
            dist = self._progress_distance()
        self._prev_dist = dist
        reward = float(sum(terms.values()))
        truncated = (not fell) and self._steps >= MAX_STEPS
        info = {"reward_terms": terms, "stones_reached": self.target - 1, "fell": fell,
                "curriculum_level": self.curriculum_level}
        return self._obs(touch), reward, bool(fell), bool(truncated), info

    # ---- exact save / restore ------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        buf = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, buf, spec)
        return {"physics": buf, "layout": self.layout, "target": self.target, "contact_run": self._contact_run,
                "bonus_paid": self._bonus_paid, "steps": self._steps, "prev_dist": self._prev_dist,
                "level": self.curriculum_level, "rng": self.np_random.bit_generator.state}

    def set_state(self, s: dict[str, Any]) -> None:
        mujoco.mj_setState(self.model, self.data, np.asarray(s["physics"]), mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(self.model, self.data)
        self.layout, self.target, self._contact_run = s["layout"], s["target"], s["contact_run"]
        self._bonus_paid, self._steps, self._prev_dist = s["bonus_paid"], s["steps"], s["prev_dist"]
        self.curriculum_level = s["level"]
        self.np_random.bit_generator.state = s["rng"]

    # ---- rendering --------------------------------------------------------------------------
    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, 360, 480)
        self._renderer.update_scene(self.data, camera="track")
        return self._renderer.render()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
