"""Adaptive stone sampling: train where the policy is about to succeed (allsteps.md, "Curricula").

ALLSTEPS's second curriculum samples each new stone's grid cell with probability
proportional to softmax(-10 |V - 0.85|), V the critic's value of the state with that cell as
the stone after next, normalised by the largest |V| over the cells (its code: an 11 x 11
yaw x pitch grid, re-estimated every PPO update from 5 stone arrivals of a separate
evaluation env). Ours keeps the rule and the grid but scores a cell by what the training
episodes did there instead of by the critic: s = the smoothed fraction of its stones that
were *passed*, the robot going on from the stone to touch the next one (a fall fails both
stones in flight: the one it was going for and the one it stood on),

    s_c = (R_c + 1) / (R_c + F_c + 2),   R, F <- decay x R, F + this update's passes, falls,

and p_c = softmax(-sharpness |s_c / max_c' s_c' - target|) (``normalise``, as ALLSTEPS divides V by
its largest value over the cells; without it, p_c uses s_c itself). Why normalise (session 7):
the training policy is noisy, so even its easiest cells top out at s ~ 0.83 (101-106M steps:
flat pitch bins 0.81-0.83, +40 deg 0.57, -40 deg 0.74); against an absolute target of 0.85 every
cell lay below it and the softmax put the most weight on the *easiest* cells (pitch +40 deg
drew ~2 % of the stones, the near-flat bins ~12 % each), the opposite of a frontier. Relative
to the best cell, 0.85 falls on the cells the policy reaches ~15 % less often than its best:
the big steps up and down. Why not the critic: a counterfactual stone
after next needs the root-frame observation rebuilt per cell for every probed state, and
the critic's value of a 1000-step episode mostly counts tall bonuses, not this one step;
pass and fall counts need nothing but the episodes already run (~1,000 stones per 40k-step
update at 7 stones per episode, ~9 per cell). Unvisited cells score 0.5 and keep a small
probability, so the frontier is explored. r and the tilts still come from the
curriculum level (layouts: ``stones.make_layout(..., cell_probs=...)``).

Why "passed", not "reached" (session 14; sessions 7-13 counted a stone a success once touched
and charged a fall to the target only): at level 5 the walk (106M steps, 60 episodes, 228
drawn targets) falls on its way to the next stone 30 times in 37 after stepping *up* more than
0.3 m, against 6 in 28 after a step within +-0.1 m, because one foot on the high stone
already counted as success. Touching the big steps up looked nearly as good as any (at 106M
the per-cell "reached" rates were 0.6-0.8 in all but the +40 deg pitch bin, 0.3-0.7 there, and
the distribution's pitch marginal within 0.8-1.2 of uniform), and their falls were charged to
the stones after them. Passed, the pitch bins (-40 .. +40 deg) read 0.45 .. 0.55, then 0.32,
0.11, 0.02 for the three steepest up (116.8M).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from chunkrl.envs.humanoid_stones.stones import GRID, MAX_LEVEL


@dataclass(frozen=True)
class AdaptiveSamplingConfig:
    target: float = 0.85
    """Success rate (per stone) to train at; ALLSTEPS's threshold on the normalised value."""
    sharpness: float = 10.0
    """The softmax's slope in |s - target| (ALLSTEPS: 10)."""
    decay: float = 0.9
    """Per PPO update: the weight the counts so far keep (memory ~10 updates)."""
    normalise: bool = True
    """Score a cell by its success relative to the best cell's (ALLSTEPS: V / max |V|)."""

    def __post_init__(self):
        if not 0.0 < self.target < 1.0 or self.sharpness <= 0.0 or not 0.0 <= self.decay < 1.0:
            raise ValueError("adaptive sampling needs 0 < target < 1, sharpness > 0 and 0 <= decay < 1")


@dataclass
class AdaptiveSampler:
    """Smoothed per-cell pass and fall counts (``reached``: the stones passed) -> the (GRID, GRID)
    cell distribution."""

    config: AdaptiveSamplingConfig = field(default_factory=AdaptiveSamplingConfig)
    reached: np.ndarray = field(default_factory=lambda: np.zeros(GRID * GRID))
    failed: np.ndarray = field(default_factory=lambda: np.zeros(GRID * GRID))
    seen_reached: np.ndarray = field(default_factory=lambda: np.zeros(GRID * GRID))
    """The env's cumulative counters at the last update (the env's counts never reset)."""
    seen_failed: np.ndarray = field(default_factory=lambda: np.zeros(GRID * GRID))

    def update(self, cell_reached: np.ndarray, cell_failed: np.ndarray) -> np.ndarray:
        """Fold in the env's cumulative counters; -> the new (GRID, GRID) probabilities."""
        cell_reached, cell_failed = np.asarray(cell_reached, float), np.asarray(cell_failed, float)
        new_r, new_f = cell_reached - self.seen_reached, cell_failed - self.seen_failed
        if np.any(new_r < 0) or np.any(new_f < 0):  # a new env (a resumed run): its counters start at 0
            new_r, new_f = cell_reached, cell_failed
        d = self.config.decay
        self.reached, self.failed = d * self.reached + new_r, d * self.failed + new_f
        self.seen_reached, self.seen_failed = cell_reached.copy(), cell_failed.copy()
        return self.probs()

    def success(self) -> np.ndarray:
        """(GRID, GRID) smoothed success rate per (yaw bin, pitch bin)."""
        return ((self.reached + 1.0) / (self.reached + self.failed + 2.0)).reshape(GRID, GRID)

    def score(self) -> np.ndarray:
        """(GRID, GRID) what the target is compared with: the success rate, or (``normalise``)
        the success rate over the best cell's."""
        s = self.success()
        return s / s.max() if self.config.normalise else s

    def probs(self) -> np.ndarray:
        logits = -self.config.sharpness * np.abs(self.score() - self.config.target)
        w = np.exp(logits - logits.max())
        return w / w.sum()

    def state(self) -> dict:
        return {"reached": self.reached.tolist(), "failed": self.failed.tolist()}

    @classmethod
    def from_state(cls, config: AdaptiveSamplingConfig, state: dict | None) -> "AdaptiveSampler":
        s = cls(config)
        if state:
            s.reached, s.failed = np.asarray(state["reached"], float), np.asarray(state["failed"], float)
            if s.reached.shape != (GRID * GRID,) or s.failed.shape != (GRID * GRID,):
                raise ValueError("adaptive sampler state does not match the grid")
        return s


def climb_mix_probs(level: int, mix: float, reach: int = 0) -> np.ndarray:
    """(GRID, GRID) (yaw bin, pitch bin) distribution: the level's own, except that a share
    ``mix`` of the stones take their pitch from the bins *steeper up* than the level reaches,
    uniformly: the next ``reach`` of them (0: all, up to the full +40 deg); yaw stays uniform
    over the level's bins.

    Why (session 21): at level 5, 60 of 100 falls of the 178.2M walk came after a step up of
    more than 0.3 m (climbs of 0.38-0.52 m passed 20 of 340 times), and at level 3 (pitch up
    to +24 deg, steps up to ~0.33 m) training never drew one. Level 4 would bring the
    steeper ups, but with them the wider yaw, r, tilts and steep downs at once; the walk
    mastered level 2 and improved level 3 (hazard per stone 0.085 -> 0.055) while level 5
    stood still, so the climbs are mixed into the level it trains at instead.

    Why ``reach`` (session 21): mixed in at level 3 with reach 0 (0.1 of the stones, 183.0M-188.2M
    steps), the training policy passed ~0.31 of the +32 deg climbs and ~0.01 of the +40 deg ones
    (~1,000 of each per 1M steps), with no trend; each +40 deg stone ended its episode and taught
    little, so reach 1 trains at the frontier, one bin beyond the level.
    """
    if not 0 <= level <= MAX_LEVEL or not 0.0 <= mix < 1.0 or reach < 0:
        raise ValueError(f"climb_mix_probs needs level in 0..{MAX_LEVEL}, 0 <= mix < 1 and reach >= 0, "
                         f"got {level}, {mix}, {reach}")
    c = GRID // 2
    last = GRID if reach == 0 else min(GRID, c + level + 1 + reach)
    steep = np.arange(c + level + 1, last)  # pitch bins up beyond the level's
    yaw = np.zeros(GRID)
    yaw[c - level:c + level + 1] = 1.0 / (2 * level + 1)
    pitch = np.zeros(GRID)
    share = mix if len(steep) else 0.0  # level 5 already draws every pitch bin
    if mix and not len(steep):
        # Session 46: the main run kept climb_mix 0.1 recorded for ~180M steps at level 5 (314M-493M),
        # where it did nothing; say so at run time rather than only in --help.
        warnings.warn(f"climb_mix {mix} has no effect at level {level}: it already draws every pitch bin",
                      RuntimeWarning, stacklevel=2)
    pitch[c - level:c + level + 1] = (1.0 - share) / (2 * level + 1)
    if len(steep):
        pitch[steep] = share / len(steep)
    return np.outer(yaw, pitch)
