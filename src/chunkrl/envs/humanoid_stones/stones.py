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

Stone slots: like ALLSTEPS (32 stones recycled), the simulator holds fewer bodies than the
sequence has stones. Stone i lives in slot i % N_SLOTS while the target k has
k - BEHIND <= i < k - BEHIND + N_SLOTS: the two stones behind the target (the trailing
foot can still be on k - 2 just after an arrival), the target and the five after it (the
observation shows two). On each arrival the slot of stone k - BEHIND - 1 takes the new
stone at the window's front. 8 slots instead of 40 stones: the env's physics, task
sensors included, 26.1 -> 21.2 us per substep (-19 %; 1500 steps of the level-3 expert
replayed on one core, trainer paused); the same bodies touched, so the same physics.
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
N_SLOTS = 8  # stone bodies in the simulator (see "Stone slots")
BEHIND = 2  # stones kept behind the target
PARKED = np.array([0.0, 0.0, -100.0])  # where a slot waits once the sequence has no stone for it


@dataclass(frozen=True)
class StoneLayout:
    top: np.ndarray
    """(N, 3) centre of each stone's top face (m)."""
    tilt: np.ndarray
    """(N, 2) x and y tilt (rad)."""
    yaw: np.ndarray
    """(N,) yaw of each stone (rad)."""
    cell: np.ndarray | None = None
    """(N,) yaw bin x GRID + pitch bin each stone was drawn from; -1 for the flat start."""


def _bins(level: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Per entry, a bin index from the central 2*level+1 of GRID evenly spaced bins."""
    c = GRID // 2
    return rng.integers(c - level, c + level + 1)


def _value(lo: float, hi: float, k: np.ndarray) -> np.ndarray:
    return lo + (hi - lo) * k / (GRID - 1)


def check_cell_probs(cell_probs) -> np.ndarray:
    """A (GRID, GRID) sampling distribution over (yaw bin, pitch bin), normalised."""
    p = np.asarray(cell_probs, np.float64)
    if p.shape != (GRID, GRID) or not np.all(np.isfinite(p)) or np.any(p < 0) or p.sum() <= 0:
        raise ValueError(f"cell_probs must be a ({GRID}, {GRID}) array of non-negative weights, not all zero")
    return p / p.sum()


def make_layout(level: int, rng: np.random.Generator, n: int = N_STONES, cell_probs=None) -> StoneLayout:
    """Draw a whole sequence at once (vectorised: a reset costs ~0.1 ms, not ~1.3 ms).

    ``cell_probs`` (adaptive sampling, curriculum.py): each stone after the flat start takes
    its (yaw, pitch) cell from this (GRID, GRID) distribution over the full ranges instead of
    the level's central bins; r and the tilts still come from ``level``. Without it the
    random numbers drawn are the same as they always were (one seed, one layout).
    """
    if not 0 <= level <= MAX_LEVEL:
        raise ValueError(f"curriculum level must be in 0..{MAX_LEVEL}, got {level}")
    idx = np.arange(1, n)
    lv = np.where(idx < N_FLAT, 0, level)  # the first stones are flat
    k_yaw, k_pitch, k_r, k_tx, k_ty = (_bins(lv, rng) for _ in range(5))
    if cell_probs is not None:
        cells = rng.choice(GRID * GRID, size=n - 1, p=check_cell_probs(cell_probs).ravel())
        k_yaw = np.where(idx < N_FLAT, k_yaw, cells // GRID)
        k_pitch = np.where(idx < N_FLAT, k_pitch, cells % GRID)
    p = np.deg2rad(_value(*YAW_RANGE, k_yaw))
    pitch = np.deg2rad(_value(*PITCH_RANGE, k_pitch))
    r = _value(*R_RANGE, k_r)
    tilt_x = np.deg2rad(_value(*TILT_RANGE, k_tx))
    tilt_y = np.deg2rad(_value(*TILT_RANGE, k_ty))
    t = np.pi / 2 - pitch
    side = np.where(idx % 2 == 1, -1.0, 1.0)  # alternating zig-zag, starting to the right
    direction = p + side * np.deg2rad(ZIGZAG)
    step = r[:, None] * np.stack([np.sin(t) * np.cos(direction), np.sin(t) * np.sin(direction), np.cos(t)], axis=1)
    step[:, 0] = np.clip(step[:, 0], *FORWARD_CLAMP)
    top = np.zeros((n, 3))
    top[1:] = np.cumsum(step, axis=0)
    tilt = np.zeros((n, 2))
    tilt[1:] = np.stack([tilt_x, tilt_y], axis=1)
    yaw = np.zeros(n)
    yaw[1:] = p
    cell = np.full(n, -1)
    cell[1:] = np.where(idx < N_FLAT, -1, k_yaw * GRID + k_pitch)
    return StoneLayout(top, tilt, yaw, cell)


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=-1)


def _axis_quat(axis: int, angle: np.ndarray) -> np.ndarray:
    q = np.zeros(np.shape(angle) + (4,))
    q[..., 0] = np.cos(angle / 2)
    q[..., 1 + axis] = np.sin(angle / 2)
    return q


def stone_poses(layout: StoneLayout) -> tuple[np.ndarray, np.ndarray]:
    """Box centres (N, 3) and quaternions (N, 4) (w, x, y, z): yaw, then y tilt, then x tilt."""
    quat = _quat_mul(_quat_mul(_axis_quat(2, layout.yaw), _axis_quat(1, layout.tilt[:, 1])),
                     _axis_quat(0, layout.tilt[:, 0]))
    w, x, y, z = quat.T
    normal = np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=1)  # R e_z
    return layout.top - STONE_HALF[2] * normal, quat


def stone_pose(top: np.ndarray, tilt: np.ndarray, yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """One stone's box centre and quaternion (see :func:`stone_poses`)."""
    pos, quat = stone_poses(StoneLayout(np.asarray(top)[None], np.asarray(tilt)[None], np.array([yaw])))
    return pos[0], quat[0]
