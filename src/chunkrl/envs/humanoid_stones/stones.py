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

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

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


def _bins(level: np.ndarray, rng: np.random.Generator, dims: int) -> np.ndarray:
    """(dims, n): per entry of each dimension, a bin index from the central 2*level+1 of GRID
    evenly spaced bins; ``level`` (n,) for every dimension alike, or (dims, n). One draw for all
    dimensions: the same numbers as ``dims`` draws of one dimension each, in order (numpy fills
    the array row by row from one stream; checked on 18,000 seeds x levels, session 28), at half
    the time, ~35 us of a ~400 us reset."""
    low = np.broadcast_to(GRID // 2 - level, (dims, np.shape(level)[-1]))
    return rng.integers(low, low + 2 * level + 1)


def check_cell_probs(cell_probs) -> np.ndarray:
    """A (GRID, GRID) sampling distribution over (yaw bin, pitch bin), normalised."""
    p = np.asarray(cell_probs, np.float64)
    if p.shape != (GRID, GRID) or not np.all(np.isfinite(p)) or np.any(p < 0) or p.sum() <= 0:
        raise ValueError(f"cell_probs must be a ({GRID}, {GRID}) array of non-negative weights, not all zero")
    return p / p.sum()


DIMENSIONS = ("yaw", "pitch", "r", "tilt_x", "tilt_y")
"""The grid's dimensions, in the order their bins are drawn."""


def tilt_caps(tilt_level: int) -> dict[str, int]:
    """``make_layout``'s caps that hold both tilts at ``tilt_level`` or lower ({} at MAX_LEVEL: no cap)."""
    if not 0 <= tilt_level <= MAX_LEVEL:
        raise ValueError(f"tilt_level must be in 0..{MAX_LEVEL}, got {tilt_level}")
    return {} if tilt_level == MAX_LEVEL else {"tilt_x": tilt_level, "tilt_y": tilt_level}


def make_layout(level: int, rng: np.random.Generator, n: int = N_STONES, cell_probs=None,
                fixed: tuple[str, ...] = (), n_flat: int = N_FLAT,
                caps: dict[str, int] | None = None) -> StoneLayout:
    """Draw a whole sequence at once (the random draws vectorised, the arithmetic compiled).

    ``cell_probs`` (adaptive sampling, curriculum.py): each stone after the flat start takes
    its (yaw, pitch) cell from this (GRID, GRID) distribution over the full ranges instead of
    the level's central bins; r and the tilts still come from ``level``. Without it the
    random numbers drawn are the same as they always were (one seed, one layout).

    Diagnostics (``scripts/stone_hazard.py``): ``fixed`` names DIMENSIONS held at their central
    bin (the same random numbers are drawn, so the other dimensions are as without), and
    ``n_flat`` moves the end of the flat start (stones 0 .. n_flat - 1).

    ``caps`` maps DIMENSIONS to the highest level they are drawn at: a dimension so capped takes
    its bins from min(level, cap) (training: ``PPOExpertConfig.tilt_level``, why there).
    """
    if not 0 <= level <= MAX_LEVEL:
        raise ValueError(f"curriculum level must be in 0..{MAX_LEVEL}, got {level}")
    caps = dict(caps or {})
    if set(caps) - set(DIMENSIONS) or not all(0 <= int(c) <= MAX_LEVEL for c in caps.values()):
        raise ValueError(f"caps must map stone dimensions {DIMENSIONS} to levels in 0..{MAX_LEVEL}, got {caps}")
    unknown = set(fixed) - set(DIMENSIONS)
    if unknown or not 1 <= n_flat < n:
        raise ValueError(f"fixed must name stone dimensions {DIMENSIONS} (got {sorted(unknown)}) and "
                         f"1 <= n_flat < {n} (got {n_flat})")
    idx = np.arange(1, n)
    lv = np.where(idx < n_flat, 0, level)  # the first stones are flat
    if caps:  # (dims, n - 1): one level per dimension
        lv = np.stack([np.minimum(lv, int(caps.get(name, MAX_LEVEL))) for name in DIMENSIONS])
    k = list(_bins(lv, rng, len(DIMENSIONS)))
    k = [np.full_like(b, GRID // 2) if name in fixed else b for b, name in zip(k, DIMENSIONS)]
    k_yaw, k_pitch, k_r, k_tx, k_ty = k
    if cell_probs is not None:
        cells = rng.choice(GRID * GRID, size=n - 1, p=check_cell_probs(cell_probs).ravel())
        k_yaw = np.where(idx < n_flat, k_yaw, cells // GRID)
        k_pitch = np.where(idx < n_flat, k_pitch, cells % GRID)
    top, tilt, yaw = _sequence(k_yaw, k_pitch, k_r, k_tx, k_ty)
    cell = np.full(n, -1)
    cell[1:] = np.where(idx < n_flat, -1, k_yaw * GRID + k_pitch)
    return StoneLayout(top, tilt, yaw, cell)


# The arithmetic of a layout and of its boxes' poses, compiled (numba): as numpy code on
# arrays of 40 it was ~0.2 ms per reset, ~1/3 of a ms per batched-env step with 100 envs
# (benchmarks/humanoid_vec_env.py). The random draws stay in make_layout.

@njit(cache=True)
def _grid_value(lo, hi, k):
    return lo + (hi - lo) * k / (GRID - 1)


@njit(cache=True)
def _sequence(k_yaw, k_pitch, k_r, k_tx, k_ty):
    """Stone tops (N, 3), tilts (N, 2), yaws (N,) from the bins of stones 1..N-1 (stone 0 at the origin)."""
    n = len(k_yaw) + 1
    top, tilt, yaw = np.zeros((n, 3)), np.zeros((n, 2)), np.zeros(n)
    for j in range(n - 1):
        p = math.radians(_grid_value(YAW_RANGE[0], YAW_RANGE[1], k_yaw[j]))
        t = math.pi / 2 - math.radians(_grid_value(PITCH_RANGE[0], PITCH_RANGE[1], k_pitch[j]))
        r = _grid_value(R_RANGE[0], R_RANGE[1], k_r[j])
        side = -1.0 if (j + 1) % 2 == 1 else 1.0  # alternating zig-zag, starting to the right
        direction = p + side * math.radians(ZIGZAG)
        forward = min(max(r * (math.sin(t) * math.cos(direction)), FORWARD_CLAMP[0]), FORWARD_CLAMP[1])
        top[j + 1, 0] = top[j, 0] + forward
        top[j + 1, 1] = top[j, 1] + r * (math.sin(t) * math.sin(direction))
        top[j + 1, 2] = top[j, 2] + r * math.cos(t)
        tilt[j + 1, 0] = math.radians(_grid_value(TILT_RANGE[0], TILT_RANGE[1], k_tx[j]))
        tilt[j + 1, 1] = math.radians(_grid_value(TILT_RANGE[0], TILT_RANGE[1], k_ty[j]))
        yaw[j + 1] = p
    return top, tilt, yaw


@njit(cache=True)
def _poses(top, tilt, yaw):
    n = len(yaw)
    pos, quat = np.empty((n, 3)), np.empty((n, 4))
    for i in range(n):
        # yaw about z, then the y tilt, then the x tilt: q = q_z q_y q_x
        cz, sz = math.cos(yaw[i] / 2), math.sin(yaw[i] / 2)
        cy, sy = math.cos(tilt[i, 1] / 2), math.sin(tilt[i, 1] / 2)
        cx, sx = math.cos(tilt[i, 0] / 2), math.sin(tilt[i, 0] / 2)
        w1, x1, y1, z1 = cz * cy, -sz * sy, cz * sy, sz * cy  # q_z q_y
        w = w1 * cx - x1 * sx
        x = w1 * sx + x1 * cx
        y = y1 * cx + z1 * sx
        z = z1 * cx - y1 * sx
        quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3] = w, x, y, z
        # the box centre lies half a thickness below the top along the stone's normal R e_z
        pos[i, 0] = top[i, 0] - STONE_HALF[2] * (2 * (x * z + w * y))
        pos[i, 1] = top[i, 1] - STONE_HALF[2] * (2 * (y * z - w * x))
        pos[i, 2] = top[i, 2] - STONE_HALF[2] * (1 - 2 * (x * x + y * y))
    return pos, quat


def stone_poses(layout: StoneLayout) -> tuple[np.ndarray, np.ndarray]:
    """Box centres (N, 3) and quaternions (N, 4) (w, x, y, z): yaw, then y tilt, then x tilt."""
    return _poses(np.ascontiguousarray(layout.top, np.float64), np.ascontiguousarray(layout.tilt, np.float64),
                  np.ascontiguousarray(layout.yaw, np.float64))


def stone_pose(top: np.ndarray, tilt: np.ndarray, yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """One stone's box centre and quaternion (see :func:`stone_poses`)."""
    pos, quat = stone_poses(StoneLayout(np.asarray(top)[None], np.asarray(tilt)[None], np.array([yaw])))
    return pos[0], quat[0]
