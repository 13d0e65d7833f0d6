"""Episodes that start where the walk has already been: deep in earlier episodes.

Why (session 17; the 126.6M walk, deterministic, 50 batched envs, ``scripts/stone_hazard.py``): the
chance that the walk falls on its way to a stone grows with the number of drawn stones behind it.
At level 3, with 0, 1, 2, 3, 4, 5 drawn stones behind: 0.000, 0.010, 0.067, 0.21, 0.28, 0.36; at
level 5: 0.000, 0.16, 0.34, 0.54, 0.65, 0.67. With the first 8 stones flat instead of 3 the
climb starts later (1, 2, 3 behind: 0.010, 0.185, 0.31), so it follows the drawn stones more than
the clock. The foot placement is what accumulates: where the landing foot sits on the stone
(level 3, forward / sideways standard deviation) is 0.017 / 0.031 m on the flat start stones,
then 0.056 / 0.062, 0.097 / 0.090, 0.125 / 0.149, 0.146 / 0.179 m with 0 .. 3 drawn behind, and
the mean slips 0.13-0.15 m short of the centre (the top is 0.5 m long): each step's error is
carried into the next instead of corrected. A training episode averages ~4 stones, three of
them the flat start, so the states with a few drawn stones behind, where that correction is
needed, are the ones PPO sees least and the evaluation meets most. Yaw and r alone do not make
the walk fall (level 5, 50 episodes: 0.002 per stone); pitch alone does (0.16), the tilts alone
too (0.12; fore-aft 0.10, sideways 0.04).

So a share of the resets restore a snapshot taken when some episode arrived at a stone with
``min_target`` or more stones behind it: the whole row (physics state, controls with the stone
poses, solver guess, sensors, and the task row: layout, target, counters, step count, so the
episode still ends at 1000 steps in all). The idea is DeepMimic's reference state initialisation
(Peng et al. 2018: episodes start at states along the reference motion, so later phases train
before the policy can reach them), with the policy's own visited states as the reference.
The snapshots are on-policy states of recent policies; everything after a restore is an
ordinary on-policy roll-out. The buffer is not checkpointed: a resumed run starts with it
empty and fills it from its own roll-outs (train_log.jsonl counts the snapshots taken and the
resets restored).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chunkrl.envs.humanoid_stones.landing import BIG_STEP_DZ


@dataclass(frozen=True)
class VisitedStartsConfig:
    share: float = 0.0
    """Fraction of resets that restore a visited state (0: every episode starts on stone 0)."""
    min_target: int = 5
    """Snapshots are taken on arrival when the new target has this index or more (stones 0-2
    are the flat start, so 5: two drawn stones behind)."""
    capacity: int = 2048
    """Snapshots kept (a ring: the newest replace the oldest; ~8 kB each)."""
    failed_climbs: bool = False
    """Keep only the snapshots taken on arrival one stone before a big step up (> BIG_STEP_DZ)
    that the training walk then failed (fell before arriving on the stone after the high one).
    Why (session 48, ``scripts/climb_rescue.py``): a failed climb is settled a stone ahead, and
    from there the walk's own noise passes it one replay in 20, so these are the states whose
    outcome PPO can still change and rarely meets."""

    def __post_init__(self):
        if not 0.0 <= self.share < 1.0:
            raise ValueError(f"visited-start share must be in [0, 1), got {self.share}")
        if self.min_target < 2 or self.capacity < 1:
            raise ValueError("visited starts need min_target >= 2 and capacity >= 1")


class VisitedStarts:
    """A ring of row snapshots (physics + task) and the draw that decides a reset's start."""

    def __init__(self, config: VisitedStartsConfig, seed: int):
        self.config = config
        self.rng = np.random.default_rng([seed, 17])  # its own stream: the layouts' seeds stay as they were
        self.snapshots: list[tuple[dict, dict]] = []
        self._next = 0
        self.offered = self.restored = 0
        self.pending: dict[int, tuple[int, tuple[dict, dict]]] = {}
        """failed_climbs: per row, (the high stone, the snapshot) of the climb it is on."""

    def _keep(self, snap: tuple[dict, dict]) -> None:
        if len(self.snapshots) < self.config.capacity:
            self.snapshots.append(snap)
        else:
            self.snapshots[self._next] = snap
        self._next = (self._next + 1) % self.config.capacity
        self.offered += 1

    def offer(self, physics, task, rows: np.ndarray) -> None:
        """Keep a copy of each row in ``rows`` (rows that have just arrived at a stone); with
        ``failed_climbs``, hold it as the row's pending climb when the next stone is a big step up
        (kept by :meth:`resolve` if the row then falls) and drop a pending climb passed."""
        for i in rows:
            i = int(i)
            s = int(task.target[i])
            if self.config.failed_climbs:
                if i in self.pending and s >= self.pending[i][0] + 2:  # arrived on the stone after the high one
                    del self.pending[i]
                top = task.top[i]
                if (i not in self.pending and s >= self.config.min_target and s < len(top) - 1
                        and top[s, 2] - top[s - 1, 2] > BIG_STEP_DZ):
                    self.pending[i] = (s, (physics.get_row(i), task.get_row(i)))
                continue
            if s < self.config.min_target:
                continue
            self._keep((physics.get_row(i), task.get_row(i)))

    def resolve(self, rows: np.ndarray, fell: np.ndarray) -> None:
        """Rows ``rows`` have just ended their episodes (before their resets), ``fell`` (same
        length, bool) where by a fall: a failed pending climb is kept, every pending one dropped."""
        for i, f in zip(rows, fell):
            climb = self.pending.pop(int(i), None)
            if climb is not None and f:
                self._keep(climb[1])

    def maybe_restore(self, physics, task, i: int) -> bool:
        """With probability ``share`` (and a snapshot to draw), make row ``i`` a copy of a random
        snapshot and return True; else leave it for an ordinary reset."""
        if not self.snapshots or self.config.share <= 0.0 or self.rng.random() >= self.config.share:
            return False
        phys, row = self.snapshots[self.rng.integers(len(self.snapshots))]
        physics.set_row(i, phys)
        level = task.level[i]  # the row keeps its curriculum level for its later resets
        task.set_row(i, row)
        task.level[i] = level
        self.restored += 1
        return True
