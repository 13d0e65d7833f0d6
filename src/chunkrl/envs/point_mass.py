"""PointMass terrain flyer (thesis §6.1, SPEC.md §1): a mass flying over a 1D landscape.

The mass moves forward at a constant 20 m/s and controls only an upward thrust
acceleration a in [0, 1] m/s^2 against gravity 0.5 m/s^2, with dt = 0.1 s. The terrain is
1000 m long, made by linearly connecting 100 heights drawn from U[0, 0.5]. A disturbance
acceleration n ~ N(0, 0.1/h) grows as the elevation h above the terrain shrinks, so
flying low (which the reward asks for) is also where open-loop control is risky — the
situation adaptive chunking (thesis ch. 5) is meant to detect.

Step reward (thesis §6.1): r = exp(-10 a - h + 1 - 1000 t), t = 1 on a crash.

Interpretations of what the thesis leaves open (each is tested in tests/test_point_mass.py):

* **Noise scale.** N(0, 0.1/h) is read as *standard deviation* 0.1/h m/s^2 (not variance).
* **Bound on small h.** The elevation in 1/h is bounded below by ``MIN_NOISE_ELEVATION``
  = 0.02 m, so the noise std never exceeds 5 m/s^2 (ten times gravity).
* **Altitude limits.** "Flies between h = 0 and 1 m" is read as absolute altitude: the
  ceiling z = 1 m stops the mass (upward velocity zeroed); touching the terrain
  (z <= terrain height) is a crash, which ends the episode with t = 1 in the reward.
* **Scan dots.** 30 terrain heights at x + k * 2 m for k = 0..29 (dot 0 is the terrain
  directly below, the rest one per control step of travel: a 58 m / 2.9 s look-ahead),
  each given *relative to the mass's altitude* (terrain height - z, so dot 0 is -h).
  Relative heights made PPO learn: with absolute heights our PPO expert was still
  crashing after ~15 steps... 70 steps at 500k steps. Beyond the terrain's end the last
  height is held.
* **Observation.** [x / 1000, z, v_x / 20, v_z, scan_0..scan_29]: position and velocity of
  the mass with x and v_x scaled to O(1) (v_x is constant, kept because the thesis lists it).
* **Episode.** 1000 m at 2 m per step = 500 steps, then truncation. Each reset draws a new
  terrain and a start altitude z0 ~ U(terrain(0) + 0.2, 0.9) with v_z ~ U(-0.1, 0.1).
* **Integration.** Semi-implicit Euler: v_z += (a - g + n) dt; z += v_z dt.
* **Reward terms.** ``info["reward_terms"]`` holds the exponent's parts (thrust -10a,
  elevation -h, alive +1, crash -1000t); the reward is exp of their sum.

Why the thesis's expert scores 500 although hovering costs exp(-4) per step: holding
altitude needs a mean thrust of g = 0.5, and exp is convex, so bang-bang thrust
(a in {0, 1}) earns about (e + e^-9)/2 * e^-h ~ 1 per step: ~500 over 500 steps.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

SPEED = 20.0  # m/s, constant forward speed (thesis §6.1)
DT = 0.1  # s, control step (thesis §6.1)
GRAVITY = 0.5  # m/s^2 (thesis §6.1)
MAX_THRUST = 1.0  # m/s^2, upper bound of the action a (thesis §6.1)
CEILING = 1.0  # m, top of the flight band (thesis §6.1: "between h = 0 and 1 m")
TERRAIN_LENGTH = 1000.0  # m (thesis §6.1)
N_KNOTS = 100  # terrain heights linearly connected (thesis §6.1)
KNOT_HEIGHT_MAX = 0.5  # m, knots ~ U[0, 0.5] (thesis §6.1)
N_SCAN = 30  # scan dots ahead (thesis §6.1)
SCAN_SPACING = SPEED * DT  # m, one dot per step of travel (our choice, see docstring)
NOISE_SCALE = 0.1  # std of the disturbance is NOISE_SCALE / h (thesis §6.1, std reading)
MIN_NOISE_ELEVATION = 0.02  # m, lower bound of h inside 1/h (our choice)
CRASH_PENALTY = 1000.0  # exponent penalty on a crash (thesis §6.1)
MAX_STEPS = int(round(TERRAIN_LENGTH / (SPEED * DT)))  # 500 steps to the terrain's end


def terrain_height(knots: np.ndarray, x: np.ndarray | float) -> np.ndarray:
    """Height of the piecewise-linear terrain through ``knots`` (N_KNOTS,) at positions x (m)."""
    knot_x = np.linspace(0.0, TERRAIN_LENGTH, len(knots))
    return np.interp(x, knot_x, knots)  # np.interp holds the end values beyond the terrain


class PointMassEnv(gym.Env):
    """The thesis's PointMass task; see the module docstring for every constant and choice."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(1 / DT)}
    dt = DT  # s per control step (read by chunkrl.envs.control_hz)

    def __init__(self, render_mode: str | None = None):
        high = np.full(4 + N_SCAN, np.inf, dtype=np.float32)
        low = -high
        low[0], high[0] = 0.0, 1.0  # x / 1000
        low[1], high[1] = -1.0, CEILING  # z (can end a crash step slightly below ground)
        low[2], high[2] = 0.0, 2.0  # v_x / 20 (always 1; a degenerate box makes gymnasium warn)
        low[4:], high[4:] = -CEILING - 1.0, KNOT_HEIGHT_MAX + 1.0  # terrain - z, z in [-1, 1]
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(0.0, MAX_THRUST, shape=(1,), dtype=np.float32)
        self.render_mode = render_mode
        self._knots = np.zeros(N_KNOTS)
        self._x = 0.0
        self._z = 0.5
        self._vz = 0.0
        self._steps = 0

    # ---- named accessors -------------------------------------------------------------
    @property
    def elevation(self) -> float:
        """h: height of the mass above the terrain directly below it (m)."""
        return float(self._z - terrain_height(self._knots, self._x))

    def noise_std(self, elevation: float) -> float:
        """Std (m/s^2) of the disturbance at elevation h (thesis §6.1, bounded 1/h)."""
        return NOISE_SCALE / max(elevation, MIN_NOISE_ELEVATION)

    def _obs(self) -> np.ndarray:
        scan_x = self._x + SCAN_SPACING * np.arange(N_SCAN)
        scan = terrain_height(self._knots, scan_x) - self._z
        head = [self._x / TERRAIN_LENGTH, self._z, 1.0, self._vz]
        return np.concatenate([head, scan]).astype(np.float32)

    # ---- gymnasium API ---------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        self._knots = rng.uniform(0.0, KNOT_HEIGHT_MAX, size=N_KNOTS)
        ground = float(terrain_height(self._knots, 0.0))
        self._x = 0.0
        self._z = float(rng.uniform(ground + 0.2, 0.9))
        self._vz = float(rng.uniform(-0.1, 0.1))
        self._steps = 0
        return self._obs(), {}

    def step(self, action):
        a = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], 0.0, MAX_THRUST))
        if not np.isfinite(a):
            raise ValueError(f"PointMass got a non-finite action {action!r}")
        noise = float(self.np_random.normal(0.0, self.noise_std(self.elevation)))
        self._vz += (a - GRAVITY + noise) * DT
        self._z += self._vz * DT
        self._x += SPEED * DT
        if self._z > CEILING:
            self._z, self._vz = CEILING, min(self._vz, 0.0)
        self._steps += 1
        h = self.elevation
        crashed = h <= 0.0
        terms = {
            "thrust": -10.0 * a,
            "elevation": -max(h, 0.0),
            "alive": 1.0,
            "crash": -CRASH_PENALTY * float(crashed),
        }
        reward = float(np.exp(sum(terms.values())))
        truncated = (not crashed) and self._steps >= MAX_STEPS
        info = {"reward_terms": terms, "elevation": h, "noise": noise, "crashed": crashed}
        return self._obs(), reward, crashed, truncated, info

    # ---- exact save / restore (DAgger labels, Eq. 5.1 roll-outs) ---------------------
    def get_state(self) -> dict[str, Any]:
        """Everything that determines the future: dynamics, terrain, step count and RNG."""
        return {
            "x": self._x, "z": self._z, "vz": self._vz, "steps": self._steps,
            "knots": self._knots.copy(),
            "rng": self.np_random.bit_generator.state,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        self._x, self._z, self._vz = float(state["x"]), float(state["z"]), float(state["vz"])
        self._steps = int(state["steps"])
        self._knots = np.array(state["knots"], dtype=np.float64)
        self.np_random.bit_generator.state = state["rng"]

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        # A 64 x 256 strip: terrain in grey, the mass as a red dot, 60 m window.
        w, hgt = 256, 64
        img = np.full((hgt, w, 3), 255, dtype=np.uint8)
        xs = self._x - 10.0 + np.linspace(0.0, 60.0, w)
        ground = terrain_height(self._knots, xs)
        rows = np.arange(hgt)[:, None]
        img[(hgt - 1 - rows) <= (ground[None, :] / CEILING * (hgt - 1)), :] = (120, 120, 120)
        col = int(10.0 / 60.0 * (w - 1))
        row = int(np.clip(hgt - 1 - self._z / CEILING * (hgt - 1), 0, hgt - 1))
        img[max(row - 2, 0): row + 3, max(col - 2, 0): col + 3] = (220, 30, 30)
        return img
