"""Humanoid stepping stones (thesis §6.1): the ALLSTEPS task ported to MuJoCo.

Facts and their sources: ``shared/reference/allsteps.md``. The body is ``humanoid.xml``
(21 torque-controlled hinges, 1.62 m, 60.0 kg; ``body="v1"``: the 59.5 kg body of sessions 1-23,
``BODIES``). Torque control at 60 Hz with 4 physics
substeps of 1/240 s; 1000-step episodes; stones float (no ground), a fall ends the
episode. Observation: the 60-value paper version (50 robot values clipped to +-5, then 5
values for each of the next two stones); ``observe_behind=True``: 65, the stone behind the
target's 5 values appended (the later version's extra stone, task.py OBS_DIM_BEHIND). Reward
terms (each in ``info["reward_terms"]``, their sum is the reward): progress, energy, step
bonus, target bonus, speed, tall, posture, joints.

Choices where the facts leave room (tested in tests/test_humanoid.py):
* A target stone counts as reached after ``CONTACT_STEPS_TO_ADVANCE`` = 2 consecutive
  control steps of foot contact with it (the later ALLSTEPS version; ``advance`` "later"), or
  after 30 steps with a foot on it, not necessarily consecutive (the paper version; "paper",
  task.py ADVANCES).
* Progress is measured to the stone after the target, as the facts say.
* "Tall" is the root height above the lowest foot, on ALLSTEPS's points (``termination``
  "allsteps", the default since session 23: the base's and the feet's centres of mass as
  PyBullet reports them; "frames": the body frames of sessions 1-22, task.py TERMINATIONS);
  a fall off the stones (root below the lower of the previous and target stones' tops + 0.35 m)
  also ends the episode with -1.
* The step bonus uses the horizontal distance of the closest foot to the stone centre, measured
  from the foot's centre of mass as ALLSTEPS's ``feet_xyz`` (``step_point`` "com", the default
  since session 25; "ankle": the foot frame of sessions 1-24, task.py STEP_POINTS).
* Resets start from ALLSTEPS's "running start" pose, each angle + U(-0.1, 0.1) rad, at rest
  (``start`` "running", the default since session 25; "rest": the rest pose + U(-0.05, 0.05) rad,
  velocities U(-0.1, 0.1), sessions 1-24; task.py STARTS). The speed penalty takes the root's
  3D speed as ALLSTEPS's code does (``speed_penalty`` "3d"; "horizontal": sessions 1-24).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from chunkrl.envs.humanoid_stones.physics import SENSOR_FEET_POS, SUBSTEPS, BatchPhysics, load_model
from chunkrl.envs.humanoid_stones.stones import MAX_LEVEL
from chunkrl.envs.humanoid_stones.task import (CONTROL_HZ, DT, FALL_CAUSES, FALL_PENALTY, OBS_ROBOT, START_CLEARANCE, TERMS,
                                               StonesTask)

BODIES = {"allsteps": Path(__file__).with_name("humanoid.xml"), "v1": Path(__file__).with_name("humanoid_v1.xml")}
"""The bodies an env can be built with (``body=``): "allsteps", ALLSTEPS's walker3d.xml placement
(the default since session 24); "v1", the body of sessions 1-23 (joints at the capsules' ends,
ankle 0.12 m above the sole, arms down), kept for the experts trained on it. A run's config and
a shipped expert record theirs (experts/ppo.py ``PPOExpertConfig.body``)."""
BODY_DEFAULT = "allsteps"
XML = BODIES[BODY_DEFAULT]
__all__ = ["BODIES", "BODY_DEFAULT", "XML", "SUBSTEPS", "HumanoidStonesEnv", "body_xml", "drop_height", "load_model",
           "step_outputs"]


def body_xml(body: str) -> Path:
    """The MJCF file of ``body`` (a key of BODIES); a clear error on any other name."""
    if body not in BODIES:
        raise ValueError(f"body must be one of {tuple(BODIES)}, got {body!r}")
    return BODIES[body]


def drop_height(model: mujoco.MjModel) -> float:
    """The chest height above a stone's top at which the body, in its rest pose, has its soles
    START_CLEARANCE up, as a reset starts it (task.py ``reset_one``): 1.278 m for the allsteps
    body, 1.33 m for v1."""
    return float(model.body("chest").pos[2]) + START_CLEARANCE


def leading_foot(task: StonesTask, physics: BatchPhysics, i: int, stone: int) -> int:
    """Row i has just arrived on ``stone``: which foot (0 or 1, SENSOR_FEET_POS order) arrived,
    the one whose ankle is nearest the top centre in the horizontal plane."""
    feet = physics.sensordata[i, SENSOR_FEET_POS].reshape(2, 3)[:, :2] - task.top[i, stone, :2]
    return int(np.argmin(np.hypot(feet[:, 0], feet[:, 1])))


def landing_offset(task: StonesTask, physics: BatchPhysics, i: int, stone: int,
                   foot: int | None = None) -> tuple[float, float]:
    """Row i has just arrived on ``stone``: the (forward, left) offset (m, the stone's frame) of the
    leading foot's ankle (``foot``, else ``leading_foot``) from the top centre; the top's back edge
    is at forward = -STONE_HALF[0] = -0.25 m."""
    foot = leading_foot(task, physics, i, stone) if foot is None else foot
    dx, dy = physics.sensordata[i, SENSOR_FEET_POS].reshape(2, 3)[foot, :2] - task.top[i, stone, :2]
    c, s = np.cos(task.stone_yaw[i, stone]), np.sin(task.stone_yaw[i, stone])
    return float(c * dx + s * dy), float(-s * dx + c * dy)


def landing_x(task: StonesTask, physics: BatchPhysics, i: int, stone: int, foot: int | None = None) -> float:
    """The forward part of ``landing_offset``.

    Why (session 19, ``scripts/climb_torques.py``): on the steps up of more than 0.3 m the walk
    (161.8M, level 5) passed 88 of the 111 climbs it landed ahead of -0.15 m and 4 of the 324 it
    landed behind -0.25 m (the heel in the air); evaluate's ``big_up_landings`` counts them."""
    return landing_offset(task, physics, i, stone, foot)[0]


def step_outputs(task: StonesTask, physics: BatchPhysics, actions: np.ndarray, data: mujoco.MjData | None = None):
    """Shared by the single and the batched env: reward, observe, flag non-finite, and move the
    stone slots of the rows whose target advanced (``data``: the single env's MjData).

    -> obs (N, task.obs_dim) float32, reward (N,), terms (N, len(TERMS)), fell, truncated, finite (N,) bool."""
    # MuJoCo resets a diverging simulation by itself (warning BADQACC) and carries on from
    # qpos0, so a NaN check alone misses it: ``physics.complete`` (the clock advanced by all
    # substeps) catches it.
    state = physics.state
    finite = physics.complete & np.isfinite(state).all(axis=1)
    target = task.target.copy()
    reward, terms, fell, truncated = task.reward(physics, actions)
    obs = task.observe(physics)
    advanced = np.flatnonzero(task.target != target)
    if advanced.size:
        physics.set_mocap(advanced, *task.recycle(advanced), data=data)
    if not finite.all():  # a non-finite state ends the episode (allsteps.md)
        bad = ~finite
        obs[bad] = 0.0
        terms[bad] = 0.0
        terms[bad, TERMS.index("tall")] = FALL_PENALTY
        reward = np.where(bad, FALL_PENALTY, reward)
        fell, truncated = fell | bad, truncated & finite
    return obs, reward, terms, fell, truncated, finite


class HumanoidStonesEnv(gym.Env):
    """ALLSTEPS stepping stones; ``curriculum_level`` 0 (flat) .. 5 (the paper's ranges)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(CONTROL_HZ)}
    dt = DT

    def __init__(self, curriculum_level: int = MAX_LEVEL, render_mode: str | None = None,
                 model: mujoco.MjModel | None = None, observe_behind: bool = False, termination: str = "allsteps",
                 body: str = BODY_DEFAULT, step_point: str = "com", speed_penalty: str = "3d", start: str = "running",
                 advance: str = "later"):
        xml = body_xml(body)  # checked even when ``model`` is given
        self.body = body
        self.model = model if model is not None else load_model(xml)
        self.data = mujoco.MjData(self.model)
        """The simulation after the last step (stepped by ``physics``; edits before a step are used)."""
        self.physics = BatchPhysics(self.model, 1, threads=1)
        self.render_mode = render_mode
        self.task = StonesTask(self.model, 1, curriculum_level, observe_behind=observe_behind, termination=termination,
                               step_point=step_point, speed_penalty=speed_penalty, start=start, advance=advance)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.model.nu,), dtype=np.float32)
        high = np.full(self.task.obs_dim, np.inf, np.float32)
        high[:OBS_ROBOT] = 5.0
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self._renderer = None

    # ---- named accessors ---------------------------------------------------------------
    @property
    def curriculum_level(self) -> int:
        return int(self.task.level[0])

    @curriculum_level.setter
    def curriculum_level(self, level: int) -> None:
        self.task.level[0] = int(level)

    @property
    def target(self) -> int:
        """Index of the stone to step on next."""
        return int(self.task.target[0])

    @property
    def stone_tops(self) -> np.ndarray:
        """(N_STONES, 3) centres of the stones' top faces."""
        return self.task.top[0]

    @property
    def stone_mocap(self) -> np.ndarray:
        return self.task.stone_mocap

    @property
    def root_pos(self) -> np.ndarray:
        return self.data.xpos[self.task.root]

    def height_above_lowest_foot(self) -> float:
        self.physics.load(0, self.data, warmstart=False)
        return float(self.task.read(self.physics).height[0])

    # ---- gymnasium API -----------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if options and "curriculum_level" in options:
            self.curriculum_level = int(options["curriculum_level"])
        self.task.reset_one(0, self.data, self.np_random)
        self.physics.load(0, self.data)
        obs = self.task.observe(self.physics)[0]
        return obs, {"curriculum_level": self.curriculum_level}

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(self.model.nu), -1.0, 1.0)
        if not np.all(np.isfinite(a)):
            raise ValueError("humanoid got a non-finite action")
        self.physics.load(0, self.data, warmstart=False)  # picks up edits of self.data since the last step
        target = self.target
        self.physics.step(a[None], data=self.data)
        self.task.steps[0] += 1
        obs, reward, terms, fell, truncated, finite = step_outputs(self.task, self.physics, a[None], self.data)
        info = {"reward_terms": dict(zip(TERMS, terms[0].tolist())),
                "stones_reached": int(self.task.stones_reached()[0]), "fell": bool(fell[0]),
                "curriculum_level": self.curriculum_level}
        if not finite[0]:
            info["nonfinite"] = True
        if self.target != target:  # arrived: which foot is on the stone (gait symmetry, evaluate's arrivals_by_foot)
            on = self.physics.sensordata[0, self.task.contacts].reshape(2, self.task.n_slots)[:, target % self.task.n_slots]
            info["arrived_with"] = ("none", "left", "right", "both")[2 * int(on[0] > 0) + int(on[1] > 0)]
            info["landing_x"] = landing_x(self.task, self.physics, 0, target)
        if fell[0]:
            # the rule that ended it (task.py FALL_CAUSES), and whether a foot had touched its target
            info["fall_cause"] = FALL_CAUSES[self.task.fall_cause[0]] if finite[0] else "nonfinite"
            info["touched_target"] = bool(self.task.bonus_paid[0])
        if fell[0] or truncated[0]:
            # Height change onto each stone the episode went for (stones 1 .. target; the last
            # is the one it was on its way to when it ended): for failure counts by step type.
            info["stone_dz"] = np.diff(self.task.top[0, :self.target + 1, 2]).tolist()
            info["stone_dy"] = np.diff(self.task.top[0, :self.target + 1, 1]).tolist()  # > 0: to the left
        return obs[0], float(reward[0]), bool(fell[0]), bool(truncated[0]), info

    # ---- exact save / restore ------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        buf = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, buf, spec)
        return {"physics": buf, "warmstart": self.physics.warmstart[0].copy(), "task": self.task.get_row(0),
                "rng": self.np_random.bit_generator.state}

    def set_state(self, s: dict[str, Any]) -> None:
        mujoco.mj_setState(self.model, self.data, np.asarray(s["physics"]), mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(self.model, self.data)
        self.physics.load(0, self.data)
        # The carried-over solver guess (physics.py); a snapshot without one restarts it from MjData's.
        self.physics.warmstart[0] = s.get("warmstart", self.data.qacc_warmstart)
        self.task.set_row(0, s["task"])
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
