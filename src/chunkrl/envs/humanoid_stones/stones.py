"""Stepping-stone layouts and the curriculum (ALLSTEPS, paper version; allsteps.md "Stones").

Each next stone = previous + r (sin t cos p, sin t sin p, cos t), t the polar angle
(90 deg - pitch), p = sampled yaw + an alternating +-20 deg zig-zag; the forward offset
is clamped to [0.625, 1.5] m. Values are drawn from an 11^5 grid (yaw -20..20 deg,
pitch -40..40 deg, r 0.65..0.8 m, x and y tilt -20..20 deg); curriculum level c in 0..5
samples uniformly from the central 2c+1 bins of every dimension, so level 0 is flat,
untilted stones at r = 0.725 m and level 5 the paper's full ranges.

Our simplification: the whole sequence is drawn at reset from the env's RNG (one seed,
one layout) instead of redrawing "the stone after next" on each arrival; for a uniform
curriculum the distribution is the same.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_STONES = 40  # stones per episode (ALLSTEPS recycles 32; 1000 steps reach ~25)
STONE_HALF = np.array([0.25, 0.375, 0.125])  # half sizes: 0.5 x 0.75 top, 0.25 thick
GRID = 11
YAW_RANGE = (-20.0, 20.0)  # deg
PITCH_RANGE = (-40.0, 40.0)  # deg from horizontal
R_RANGE = (0.65, 0.8)  # m
TILT_RANGE = (-20.0, 20.0)  # deg, about x and y
ZIGZAG = 20.0  # deg, alternating left/right
FORWARD_CLAMP = (0.625, 1.5)  # m
MAX_LEVEL = 5
N_FLAT = 3  # stone 0 under the feet and stones 1-2 are flat


@dataclass(frozen=True)
class StoneLayout:
    top: np.ndarray
    """(N, 3) centre of each stone's top face (m)."""
    tilt: np.ndarray
    """(N, 2) x and y tilt (rad)."""
    yaw: np.ndarray
    """(N,) yaw of each stone (rad)."""


def _grid(lo: float, hi: float, level: int, rng: np.random.Generator) -> float:
    """A value from the central 2*level+1 of GRID evenly spaced bins over [lo, hi]."""
    c = GRID // 2
    k = int(rng.integers(c - level, c + level + 1))
    return lo + (hi - lo) * k / (GRID - 1)


def make_layout(level: int, rng: np.random.Generator, n: int = N_STONES) -> StoneLayout:
    if not 0 <= level <= MAX_LEVEL:
        raise ValueError(f"curriculum level must be in 0..{MAX_LEVEL}, got {level}")
    top = np.zeros((n, 3))
    tilt = np.zeros((n, 2))
    yaw = np.zeros(n)
    side = 1.0
    for i in range(1, n):
        flat = i < N_FLAT
        lv = 0 if flat else level
        p = np.deg2rad(_grid(*YAW_RANGE, lv, rng))
        pitch = np.deg2rad(_grid(*PITCH_RANGE, lv, rng))
        r = _grid(*R_RANGE, lv, rng)
        tx, ty = (np.deg2rad(_grid(*TILT_RANGE, lv, rng)) for _ in range(2))
        t = np.pi / 2 - pitch
        side = -side
        direction = p + side * np.deg2rad(ZIGZAG)
        step = r * np.array([np.sin(t) * np.cos(direction), np.sin(t) * np.sin(direction), np.cos(t)])
        step[0] = np.clip(step[0], *FORWARD_CLAMP)
        top[i] = top[i - 1] + step
        tilt[i] = (tx, ty) if not flat else (0.0, 0.0)
        yaw[i] = p
    return StoneLayout(top, tilt, yaw)


def stone_pose(top: np.ndarray, tilt: np.ndarray, yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """Box centre and quaternion (w, x, y, z) for a stone whose top face centre is ``top``."""
    import mujoco

    quat = np.zeros(4)
    qz, qy, qx = np.zeros(4), np.zeros(4), np.zeros(4)
    mujoco.mju_axisAngle2Quat(qz, np.array([0.0, 0.0, 1.0]), yaw)
    mujoco.mju_axisAngle2Quat(qy, np.array([0.0, 1.0, 0.0]), tilt[1])
    mujoco.mju_axisAngle2Quat(qx, np.array([1.0, 0.0, 0.0]), tilt[0])
    tmp = np.zeros(4)
    mujoco.mju_mulQuat(tmp, qz, qy)
    mujoco.mju_mulQuat(quat, tmp, qx)
    normal = np.zeros(3)
    mujoco.mju_rotVecQuat(normal, np.array([0.0, 0.0, 1.0]), quat)
    return top - STONE_HALF[2] * normal, quat
