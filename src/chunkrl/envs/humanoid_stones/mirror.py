"""Left-right mirror of the humanoid task: observations, actions and simulator states.

Reflecting the world in its x-z plane (y -> -y) maps a humanoid on a stone layout to the
humanoid's mirror image on the mirrored layout. The body is left-right symmetric (the
right and left limbs have mirrored joint axes and equal ranges, humanoid.xml), so under the
reflection

* a limb joint's angle becomes its partner's angle (``right_knee`` <-> ``left_knee``, same
  sign), and the trunk's roll and yaw hinges (``abdomen_x``, ``abdomen_z``) change sign;
  ``abdomen_y`` (pitch) stays;
* in the observation (task.py ``_observe``): the yaw-frame lateral velocity, the roll, each
  target's lateral offset sin(angle) d and its x tilt change sign; the foot contacts swap;
* an action (torque per actuator, actuator order) maps like the joint it drives.

Used by the mirror-symmetry loss (experts/mirror_ppo.py, Yu, Turk & Liu 2018): the policy's
mean action at a state and the mirror of its mean action at the mirrored state should agree.
``tests/test_humanoid_mirror.py`` checks the maps against the simulator: the observation of
the physically mirrored state is the mirrored observation, and mirrored actions give mirrored
trajectories.
"""

from __future__ import annotations

import mujoco
import numpy as np

from chunkrl.envs.humanoid_stones.physics import hinge_joints
from chunkrl.envs.humanoid_stones.task import OBS_DIM, OBS_DIM_BEHIND, OBS_ROBOT
from chunkrl.envs.mirror import Mirror

NEGATED_JOINTS = ("abdomen_x", "abdomen_z")  # rotations about x or z of the trunk: roll and yaw


def partner(name: str) -> str:
    """The mirror joint's name: right_* <-> left_*, a trunk joint is its own partner."""
    for a, b in (("right_", "left_"), ("left_", "right_")):
        if name.startswith(a):
            return b + name[len(a):]
    return name


def _joint_map(model: mujoco.MjModel, joints: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """(perm, sign) over ``joints`` (hinge ids, in the order they are laid out)."""
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in joints]
    index = {n: k for k, n in enumerate(names)}
    perm, sign = np.empty(len(names), np.int64), np.ones(len(names))
    for k, n in enumerate(names):
        p = partner(n)
        if p not in index:
            raise ValueError(f"joint {n!r} has no mirror partner {p!r} in the model")
        lo, hi = model.jnt_range[joints[k]]
        plo, phi = model.jnt_range[joints[index[p]]]
        negated = n in NEGATED_JOINTS
        if negated and not np.isclose(lo, -hi):
            raise ValueError(f"joint {n!r} changes sign under the mirror but its range {lo}..{hi} is not symmetric")
        if not negated and not np.allclose((lo, hi), (plo, phi)):
            raise ValueError(f"joints {n!r} and {p!r} are mirror partners with different ranges")
        perm[k], sign[k] = index[p], -1.0 if negated else 1.0
    return perm, sign


def humanoid_mirror(model: mujoco.MjModel, observe_behind: bool = False) -> Mirror:
    """The mirror maps of the stepping-stone task's observation (60 values, or 65 observing the
    stone behind) and action for ``model``."""
    hinges = hinge_joints(model)
    jperm, jsign = _joint_map(model, hinges)
    nh = len(hinges)
    dim = OBS_DIM_BEHIND if observe_behind else OBS_DIM
    perm, sign = np.arange(dim), np.ones(dim)
    sign[2] = sign[4] = -1.0  # yaw-frame lateral velocity; roll
    for block in (6, 6 + nh):  # scaled joint angles, then 0.1 x joint velocities (task.py _observe)
        perm[block:block + nh], sign[block:block + nh] = block + jperm, jsign
    c = 6 + 2 * nh  # foot contacts (right, left)
    perm[c], perm[c + 1] = c + 1, c
    if c + 2 != OBS_ROBOT:
        raise ValueError(f"the model has {nh} hinges; the task's observation is laid out for {(OBS_ROBOT - 8) // 2}")
    for k in range((dim - OBS_ROBOT) // 5):  # per stone: sin(angle) d, cos(angle) d, dz, x tilt, y tilt
        o = OBS_ROBOT + 5 * k
        sign[o] = sign[o + 3] = -1.0
    actuated = [int(model.actuator_trnid[u, 0]) for u in range(model.nu)]
    aperm, asign = _joint_map(model, actuated)
    return Mirror(perm, sign, aperm, asign)


def mirror_qpos_qvel(model: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mirror image's generalised positions and velocities (free root, then hinges).

    Root: position and linear velocity (world frame) y -> -y; orientation (w, x, y, z) ->
    (w, -x, y, -z) (R -> M R M, M = diag(1, -1, 1)); angular velocity (body frame, a pseudo-
    vector) (wx, wy, wz) -> (-wx, wy, -wz). Hinges as :func:`_joint_map`.
    """
    if model.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE:
        raise ValueError("expects the free root joint first")
    hinges = hinge_joints(model)
    perm, sign = _joint_map(model, hinges)
    qadr, vadr = model.jnt_qposadr[hinges], model.jnt_dofadr[hinges]
    q, v = np.array(qpos, float), np.array(qvel, float)
    q[1] *= -1
    q[3:7] *= (1, -1, 1, -1)
    v[1] *= -1
    v[3:6] *= (-1, 1, -1)
    q[qadr] = sign * np.asarray(qpos)[qadr[perm]]
    v[vadr] = sign * np.asarray(qvel)[vadr[perm]]
    return q, v
