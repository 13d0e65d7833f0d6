"""A training-only bonus for landing the foot well onto a big step up.

Why: the level-5 walk falls mostly on the stone after a big step up (> BIG_STEP_DZ), and where the
leading foot lands on that step decides it. Session 19 (``scripts/climb_torques.py``, 161.8M):
ankle behind the back edge (-0.25 m, the heel in the air) 4 of 324 climbs passed, ahead of -0.15 m
88 of 111. Session 34 (434.8M, 300 level-5 episodes, evaluate's ``big_up_landings``): landed on the
top 429 of 469 passed, at the back edge 55 of 193; 170 of the 276 failures came on the stone after
a big step up, and the mean landing was -0.19 m. ALLSTEPS's step bonus (task.py, 50 exp(-d / 0.25)
on first contact) already pays for landing near the centre, but it is one term among many, paid on
any stone, and the fall it prevents comes ~30-60 steps later, where GAE (gamma 0.995, lambda 0.95:
~0.1 after 45 steps) passes little of it back to the swing that placed the foot.

So on each arrival at a stone more than ``dz_min`` above the one before, the vector env adds
``bonus`` x clip((x - behind) / (full - behind), 0, 1) to that step's reward, x the leading ankle's
forward offset on the stone (env.landing_x, the number evaluate reports): 0 at the back edge, the
whole bonus from ``full`` on (-0.10 m: past the -0.15 m where session 19's climbs began to pass).
It is a shaping term for training only: the single env, and so ``chunkrl evaluate``, never pays
it, so evaluated returns stay comparable with every earlier run's; training returns (VecMonitor)
include it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BIG_STEP_DZ = 0.3  # m: a big step up (level 5 draws up to 0.51 m: r 0.8 m at +40 deg)
BACK_EDGE = -0.25  # m: the top's back edge on the stone's forward axis, -stones.STONE_HALF[0]


@dataclass(frozen=True)
class LandingBonusConfig:
    bonus: float = 0.0
    """Reward paid for a landing at or past ``full`` on a big step up (0: off)."""
    dz_min: float = BIG_STEP_DZ
    """Steps up higher than this (m) are paid for."""
    behind: float = BACK_EDGE
    """Forward offset (m, the stone's frame) that earns nothing."""
    full: float = -0.10
    """Forward offset (m) from which the whole bonus is paid."""

    def __post_init__(self):
        if not (np.isfinite(self.bonus) and self.bonus >= 0.0):
            raise ValueError(f"landing bonus must be finite and >= 0, got {self.bonus}")
        if not self.dz_min > 0.0:
            raise ValueError(f"landing bonus dz_min must be > 0 m, got {self.dz_min}")
        if not self.behind < self.full:
            raise ValueError(f"landing bonus needs behind < full, got {self.behind} >= {self.full}")

    def pay(self, x: np.ndarray) -> np.ndarray:
        """The bonus for landings at forward offsets ``x`` (m), (k,) -> (k,)."""
        return self.bonus * np.clip((np.asarray(x, float) - self.behind) / (self.full - self.behind), 0.0, 1.0)


class LandingBonus:
    """Pays ``config.pay`` on the big-step-up arrivals of a batched env's step, and counts them."""

    def __init__(self, config: LandingBonusConfig):
        from chunkrl.envs.humanoid_stones.env import landing_x  # env imports MuJoCo; evaluate imports BIG_STEP_DZ

        self.config, self._landing_x = config, landing_x
        self.climbs = 0
        """Big-step-up arrivals paid so far (cumulative since the env was made)."""
        self.paid = 0.0
        """Bonus paid so far."""

    def __call__(self, task, physics, rows: np.ndarray, stones: np.ndarray) -> np.ndarray:
        """Rows ``rows`` have just arrived on stones ``stones`` (the targets before the step): the
        bonus of each, (k,), 0 where the step onto the stone was not a big step up."""
        rows, stones = np.asarray(rows, int), np.asarray(stones, int)
        out = np.zeros(len(rows))
        dz = task.top[rows, stones, 2] - task.top[rows, stones - 1, 2]
        big = np.flatnonzero(dz > self.config.dz_min)
        if len(big):
            x = [self._landing_x(task, physics, int(rows[j]), int(stones[j])) for j in big]
            out[big] = self.config.pay(np.asarray(x))
            self.climbs += len(big)
            self.paid += float(out[big].sum())
        return out
