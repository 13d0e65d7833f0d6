"""Roll-out collection for the learners: who acts at each step, and which steps carry labels.

A collector steps an :class:`EnvCursor` (an env that resets itself with fresh seeds when
an episode ends) and returns :class:`Segment`s: contiguous steps of one episode with the
executed actions, the expert labels and a per-step ``is_expert`` flag. Chunks are cut
from segments afterwards (``chunkrl.data.chunks``), never across an episode boundary.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np


@dataclass(frozen=True)
class Segment:
    obs: np.ndarray
    """(T, obs_dim) states visited."""
    actions: np.ndarray
    """(T, act_dim) actions executed."""
    labels: np.ndarray
    """(T, act_dim) expert label a*(s_t) (equal to the action on expert steps; NaN where none)."""
    is_expert: np.ndarray
    """(T,) bool: the executed action was the expert's deterministic action."""
    rewards: np.ndarray
    """(T,) rewards received."""

    def __post_init__(self):
        T = len(self.obs)
        for name in ("actions", "labels", "is_expert", "rewards"):
            if len(getattr(self, name)) != T:
                raise ValueError(f"Segment.{name} has length {len(getattr(self, name))}, obs has {T}")


class EnvCursor:
    """An env that is always mid-episode: collectors call ``step`` and never reset by hand."""

    def __init__(self, env: gym.Env, seed: int):
        self.env = env
        self._next_seed = seed
        self.env_steps = 0
        self.episodes = 0
        self.obs = self._reset()

    def _reset(self) -> np.ndarray:
        obs, _ = self.env.reset(seed=self._next_seed)
        self._next_seed += 1
        return np.asarray(obs, np.float32)

    def snapshot(self) -> dict:
        """Everything the cursor's future depends on: the env mid-episode, the seed of the next reset."""
        from chunkrl.envs.state import get_state

        return {"env": get_state(self.env), "obs": self.obs.copy(), "next_seed": self._next_seed,
                "env_steps": self.env_steps, "episodes": self.episodes}

    def restore(self, snap: dict) -> None:
        """Continue from :meth:`snapshot` (on a cursor over a fresh env of the same kind)."""
        from chunkrl.envs.state import set_state

        set_state(self.env, snap["env"])  # the env was reset by __init__, so wrappers accept steps
        self.obs = np.asarray(snap["obs"], np.float32).copy()
        self._next_seed, self.env_steps, self.episodes = snap["next_seed"], snap["env_steps"], snap["episodes"]

    def step(self, action: np.ndarray) -> tuple[float, bool]:
        """Apply ``action``; returns (reward, episode_ended). Resets after an episode ends."""
        obs, r, term, trunc, _ = self.env.step(action)
        self.env_steps += 1
        done = bool(term or trunc)
        if done:
            self.episodes += 1
            self.obs = self._reset()
        else:
            self.obs = np.asarray(obs, np.float32)
        return float(r), done


@dataclass
class SegmentRecorder:
    """Accumulates steps; ``cut()`` closes the current segment (at an episode end)."""

    segments: list[Segment] = field(default_factory=list)
    _rows: list[tuple] = field(default_factory=list)

    def add(self, obs, action, label, is_expert: bool, reward: float) -> None:
        self._rows.append((obs, action, label, is_expert, reward))

    def cut(self) -> None:
        if self._rows:
            o, a, l, e, r = zip(*self._rows)
            self.segments.append(Segment(np.array(o, np.float32), np.array(a, np.float32),
                                         np.array(l, np.float32), np.array(e, bool), np.array(r)))
            self._rows = []

    def finish(self) -> list[Segment]:
        self.cut()
        return self.segments
