"""Can the humanoid hold itself still on one bent leg? The static torques of a one-foot stance.

A diagnostic for the big steps up (sessions 14-18): a step of pitch +40 deg at r 0.65-0.8 m
lifts the next stone 0.42-0.51 m, and when the trailing foot leaves the low stone the
leading hip is at most ~0.4-0.5 m above the high stone's top (``climb_hip_height``). Holding
that deep one-leg squat needs joint torques that may exceed the limits (knee 90 N m, hip_y
100 N m, allsteps.md); if so, the climb cannot be done quasi-statically and needs the
momentum of a push-off.

The statics: with qvel = qacc = 0 and no constraints, ``mj_inverse`` gives the generalised force
``qfrc_inverse`` (27 = 6 root + 21 hinges) that holds the pose against gravity. The root has no
actuator, so its 6 rows must come from the contact wrench w = (F, M) at the support sole's
centre p: J_p[:, root]^T w = qfrc_inverse[root], J_p = (jacp; jacr) of the foot at p (a 6 x 6
solve). The hinges carry the rest, tau = qfrc_inverse[hinges] - J_p[:, hinges]^T w. The wrench
is feasible if its centre of pressure lies within the sole (the two foot capsules' lines, x
-0.04..0.18 m and y +-0.025 m in the foot frame, humanoid.xml); F is the body's weight, vertical.

``hold_capacity`` searches the poses (root roll and pitch, the 21 hinges within their ranges)
with the support foot flat and its hip joint at a given height above the sole for the least
peak torque ratio max_i |tau_i| / limit_i (SLSQP on the epigraph form, random restarts). SLSQP
finds local optima: a ratio found <= 1 shows a pose that holds, and the least over all poses may
be lower still. The body must not overlap itself where the simulator would push it apart (its
self-contact pairs, distances by ``mj_geomDistance``: on the allsteps body PyBullet's set, on v1
the legs alone); other geoms may, as they may in the simulator (humanoid.xml).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.optimize import minimize

from chunkrl.envs.humanoid_stones.physics import load_model

# The sole in the foot body's frame (humanoid.xml): two capsules r 0.045 from x -0.04 to 0.18,
# y +-0.02..0.03 (v1: +-0.025), so a flat foot touches the ground along those two lines. Their
# height in the foot frame is the body's (0: on the ankle's axis; v1 -0.075): ``sole_centre``.
SOLE_X = (-0.04, 0.18)
SOLE_Y = (-0.025, 0.025)


def sole_centre(model: mujoco.MjModel, foot: int) -> np.ndarray:
    """(3,) the sole's centre in body ``foot``'s frame: x mid-sole, y 0, z the lowest point of its
    capsules (their axes' height less the radius; the capsules lie flat in the foot frame)."""
    geoms = np.flatnonzero(model.geom_bodyid == foot)
    if geoms.size == 0:
        raise ValueError(f"body {foot} has no geoms")
    z = float(np.min(model.geom_pos[geoms, 2] - model.geom_size[geoms, 0]))
    return np.array([0.5 * (SOLE_X[0] + SOLE_X[1]), 0.0, z])


@dataclass(frozen=True)
class StaticLoad:
    """The one-foot static load of a pose: hinge torques by actuator, the wrench, the centre of pressure."""

    torque: np.ndarray      # (21,) N m, actuator order
    ratio: np.ndarray       # (21,) torque / the actuator's limit (gear)
    force: np.ndarray       # (3,) N, world frame, at the sole centre
    moment: np.ndarray      # (3,) N m, world frame, about the sole centre
    cop: np.ndarray         # (2,) m, centre of pressure in the foot frame (x forward, y left), sole plane
    hip_height: float       # m, the support hip joint above the sole
    foot_tilt: np.ndarray   # (2,) the foot z axis' world x and y components (0 when the foot is flat)
    free_foot: np.ndarray   # (3,) m, the free foot's sole centre in the support foot's frame, from its sole centre
    self_gap: float         # m, the least distance over the simulator's self-contact pairs; < 0: overlap

    @property
    def peak(self) -> float:
        return float(np.abs(self.ratio).max())

    def cop_inside(self, tol: float = 1e-6) -> bool:
        return bool(SOLE_X[0] - tol <= self.cop[0] <= SOLE_X[1] + tol and SOLE_Y[0] - tol <= self.cop[1] <= SOLE_Y[1] + tol)


class OneFootStatics:
    """Static loads of poses standing on ``foot`` ("right" or "left"); one MjModel, one MjData."""

    def __init__(self, xml_path, foot: str = "right"):
        if foot not in ("right", "left"):
            raise ValueError(f"foot must be 'right' or 'left', got {foot!r}")
        self.model = load_model(xml_path, n_slots=1, sensors=False)
        # Every constraint off: the limits and contacts must not carry load; the actuators
        # and the one foot wrench below do.
        self.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.foot = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{foot}_foot")
        self.thigh = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{foot}_thigh")
        other = "left" if foot == "right" else "right"
        self.free_foot = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{other}_foot")
        self.sole_centre = sole_centre(m, self.foot)  # the same for both feet (mirror images)
        hinges = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        self.hinge_qpos = np.array([m.jnt_qposadr[j] for j in hinges])
        self.hinge_dof = np.array([m.jnt_dofadr[j] for j in hinges])
        self.hinge_range = m.jnt_range[hinges].copy()
        self.act_dof = np.array([m.jnt_dofadr[m.actuator_trnid[a, 0]] for a in range(m.nu)])
        self.gear = m.actuator_gear[:, 0].copy()
        self.actuator_names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in range(m.nu)]
        self.mass = float(m.body_subtreemass[0])
        # The body's self-contact pairs (humanoid.xml): a pose must not overlap them (the simulator would push apart).
        self.self_pairs = list(zip(m.pair_geom1.tolist(), m.pair_geom2.tolist()))
        self._fromto = np.zeros(6)
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))

    def hip_height_flat(self) -> float:
        """The support hip joint's height above the sole with every hinge at 0, the foot flat (m):
        the straight leg's reach (0.888 for the allsteps body, 0.85 for v1)."""
        return self.load(self.pose(0.0, 0.0, np.zeros(len(self.hinge_qpos)))).hip_height

    def pose(self, roll: float, pitch: float, hinges: np.ndarray) -> np.ndarray:
        """qpos with the root at the origin, yaw 0, the given roll and pitch, and the hinge angles (rad)."""
        q = np.zeros(self.model.nq)
        cr, sr, cp, sp = np.cos(roll / 2), np.sin(roll / 2), np.cos(pitch / 2), np.sin(pitch / 2)
        q[3:7] = (cr * cp, sr * cp, cr * sp, -sr * sp)  # R = Ry(pitch) Rx(roll), as (w, x, y, z)
        q[self.hinge_qpos] = hinges
        return q

    def load(self, qpos: np.ndarray) -> StaticLoad:
        m, d = self.model, self.data
        d.qpos[:] = qpos
        d.qvel[:] = 0.0
        d.qacc[:] = 0.0
        mujoco.mj_inverse(m, d)
        R = d.xmat[self.foot].reshape(3, 3)
        p = d.xpos[self.foot] + R @ self.sole_centre
        mujoco.mj_jac(m, d, self._jacp, self._jacr, p, self.foot)
        J = np.vstack([self._jacp, self._jacr])  # (6, nv): generalised force of a wrench = J^T w
        w = np.linalg.solve(J[:, :6].T, d.qfrc_inverse[:6])
        tau_dof = d.qfrc_inverse - J.T @ w
        torque = tau_dof[self.act_dof]
        F, M = w[:3], w[3:]
        # Moment about a point c on the sole plane: M - (c - p) x F has no horizontal part at the CoP.
        offset_world = np.array([-M[1] / F[2], M[0] / F[2], 0.0]) if F[2] > 0 else np.full(3, np.inf)
        cop = (R.T @ offset_world)[:2] + self.sole_centre[:2]
        hip = d.xpos[self.thigh][2] - p[2]
        free = d.xpos[self.free_foot] + d.xmat[self.free_foot].reshape(3, 3) @ self.sole_centre
        gap = min(mujoco.mj_geomDistance(m, d, g1, g2, 1.0, self._fromto) for g1, g2 in self.self_pairs)
        return StaticLoad(torque=torque, ratio=torque / self.gear, force=F.copy(), moment=M.copy(), cop=cop,
                          hip_height=float(hip), foot_tilt=R[:2, 2].copy(), free_foot=R.T @ (free - p),
                          self_gap=float(gap))

    def hold_capacity(self, hip_height: float, restarts: int = 8, rng: np.random.Generator | None = None,
                      maxiter: int = 300, trailing: float | None = None
                      ) -> tuple[float, StaticLoad | None, np.ndarray | None]:
        """The least peak torque ratio found over flat-foot poses with the support hip ``hip_height`` above the sole.

        ``trailing`` (m): the free foot must trail, its sole centre at least this far behind the
        support sole's centre and not above it, as when the trailing leg has just left a lower
        stone; None lets the free leg go anywhere (a counterweight in front, say). Returns (ratio,
        its StaticLoad, its qpos); (inf, None, None) if no restart met the constraints. SLSQP finds
        local optima, so the ratio is what the best pose found needs: the least over all poses
        may be lower.
        """
        if not 0.0 < hip_height < 1.0:
            raise ValueError(f"hip_height must lie in (0, 1) m, got {hip_height}")
        rng = np.random.default_rng(0) if rng is None else rng
        # x = (root roll, root pitch, 21 hinges, t); jnt_range is in radians once compiled.
        lo = np.concatenate([[-np.pi / 2, -np.pi / 2], self.hinge_range[:, 0], [0.0]])
        hi = np.concatenate([[np.pi / 2, np.pi / 2], self.hinge_range[:, 1], [20.0]])
        cache: dict[bytes, StaticLoad] = {}

        def at(x):
            key = x[:-1].tobytes()
            if key not in cache:
                if len(cache) > 4096:
                    cache.clear()
                cache[key] = self.load(self.pose(x[0], x[1], x[2:-1]))
            return cache[key]

        constraints = [
            {"type": "eq", "fun": lambda x: np.append(at(x).foot_tilt, at(x).hip_height - hip_height)},
            {"type": "ineq", "fun": lambda x: np.concatenate([x[-1] - at(x).ratio, x[-1] + at(x).ratio])},
            {"type": "ineq", "fun": lambda x: np.array([at(x).cop[0] - SOLE_X[0], SOLE_X[1] - at(x).cop[0],
                                                        at(x).cop[1] - SOLE_Y[0], SOLE_Y[1] - at(x).cop[1],
                                                        at(x).force[2], at(x).self_gap])},
        ]
        if trailing is not None:
            constraints.append({"type": "ineq", "fun": lambda x: np.array([-trailing - at(x).free_foot[0],
                                                                           -at(x).free_foot[2]])})
        best = (np.inf, None, None)
        for _ in range(restarts):
            x0 = rng.uniform(lo, hi)
            x0[-1] = 5.0
            res = minimize(lambda x: x[-1], x0, method="SLSQP", bounds=list(zip(lo, hi)), constraints=constraints,
                           options={"maxiter": maxiter, "ftol": 1e-9})
            load = self.load(self.pose(res.x[0], res.x[1], res.x[2:-1]))
            ok = (abs(load.hip_height - hip_height) < 1e-4 and np.abs(load.foot_tilt).max() < 1e-4
                  and load.cop_inside(1e-4) and load.force[2] > 0 and load.self_gap >= -1e-4
                  and (trailing is None or (load.free_foot[0] <= -trailing + 1e-4 and load.free_foot[2] <= 1e-4)))
            if ok and load.peak < best[0]:
                best = (load.peak, load, self.pose(res.x[0], res.x[1], res.x[2:-1]))
        return best


def climb_hip_height(dz: float, foot_gap: float, reach: float) -> float:
    """The leading hip's height above the high stone when the trailing foot can last push.

    The hips sit at about one height; the trailing hip is at most ``reach`` (hip joint to sole,
    leg straight: 0.888 m flat-footed (v1 body 0.85), more on the toes) from the trailing sole, which lies
    ``foot_gap`` m behind the leading foot (the hip is above the leading foot, where its weight
    must go) and ``dz`` m below it.
    """
    if reach <= foot_gap:
        raise ValueError(f"reach {reach} must exceed foot_gap {foot_gap}")
    return float(np.sqrt(reach ** 2 - foot_gap ** 2) - dz)
