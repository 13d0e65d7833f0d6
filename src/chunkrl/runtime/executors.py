"""Executors: how a policy is queried at run time. One per-tick API for all of them.

Every executor is called once per control step with the current observation and returns
the action to apply (``act(obs) -> (act_dim,)``). It decides by itself when to query a
policy and when to replay a committed plan open-loop, and it counts:

* ``queries`` - policy queries (one per decision point, whichever policy answers);
* ``actions`` - actions executed;
* ``chunk_actions`` - actions that were executed open-loop from a multi-step plan
  (a chunk of length > 1, or a repeated action); ``chunk_usage = chunk_actions/actions``.

The effective control frequency is queries per simulated second (SPEC.md §6).
Training never sees an executor; an executor never knows how its policy was trained
(STYLE.md principle 5).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

ActFn = Callable[[np.ndarray], np.ndarray]  # (B, obs_dim) -> (B, act_dim)
ChunkFn = Callable[[np.ndarray], np.ndarray]  # (B, obs_dim) -> (B, H, act_dim)


@dataclass
class ExecutionStats:
    queries: int = 0
    actions: int = 0
    chunk_actions: int = 0
    decisions: list[dict] = field(default_factory=list)
    """Per decision point (adaptive executors): step, chosen length, and the regret used."""

    @property
    def chunk_usage(self) -> float:
        return self.chunk_actions / self.actions if self.actions else 0.0


class Executor(Protocol):
    stats: ExecutionStats

    def reset(self) -> None: ...

    def act(self, obs: np.ndarray) -> np.ndarray: ...


class _PlanQueue:
    """The open-loop plan being executed, plus the bookkeeping shared by all executors."""

    def __init__(self):
        self.stats = ExecutionStats()
        self._plan: deque[np.ndarray] = deque()
        self._from_chunk = False

    def reset(self) -> None:
        self._plan.clear()

    def commit(self, actions: np.ndarray) -> None:
        """Queue a plan of shape (h, act_dim) decided at this tick (one query)."""
        actions = np.asarray(actions, dtype=np.float32)
        if actions.ndim != 2 or len(actions) < 1:
            raise ValueError(f"a plan must be (h >= 1, act_dim); got {actions.shape}")
        self.stats.queries += 1
        self._from_chunk = len(actions) > 1
        self._plan.extend(actions)

    @property
    def empty(self) -> bool:
        return not self._plan

    def pop(self) -> np.ndarray:
        self.stats.actions += 1
        self.stats.chunk_actions += int(self._from_chunk)
        return self._plan.popleft()


class SingleStepExecutor(_PlanQueue):
    """Closed loop: query the single-step policy every control step."""

    def __init__(self, act_fn: ActFn):
        super().__init__()
        self.act_fn = act_fn

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.empty:
            self.commit(self.act_fn(np.asarray(obs, np.float32)[None]))
        return self.pop()


class FixedChunkExecutor(_PlanQueue):
    """Query pi^H every ``n_action_steps`` steps and run its chunk open-loop.

    ``n_action_steps`` < H is receding-horizon execution (ACT/LeRobot's n_action_steps:
    run the first k of the H predicted actions, then re-plan); the default runs all H.
    """

    def __init__(self, chunk_fn: ChunkFn, n_action_steps: int | None = None):
        super().__init__()
        self.chunk_fn = chunk_fn
        if n_action_steps is not None and n_action_steps < 1:
            raise ValueError(f"n_action_steps must be >= 1, got {n_action_steps}")
        self.n_action_steps = n_action_steps

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.empty:
            chunk = np.asarray(self.chunk_fn(np.asarray(obs, np.float32)[None]))[0]
            k = len(chunk) if self.n_action_steps is None else min(self.n_action_steps, len(chunk))
            self.commit(chunk[:k])
        return self.pop()


class ActionRepeatExecutor(_PlanQueue):
    """Baseline: query the single-step expert every H steps and repeat its action H times."""

    def __init__(self, act_fn: ActFn, H: int):
        super().__init__()
        if H < 1:
            raise ValueError(f"H must be >= 1, got {H}")
        self.act_fn, self.H = act_fn, H

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.empty:
            a = np.asarray(self.act_fn(np.asarray(obs, np.float32)[None]))[0]
            self.commit(np.repeat(a[None], self.H, axis=0))
        return self.pop()


def regret_threshold(v_o: float, rho: float, scale: str = "max0") -> float:
    """Algorithm 2, line 4: rho * max(V_o, 0). ``scale="abs"`` uses rho * |V_o| instead,
    for tasks whose values are all negative (Pendulum), where max(V_o, 0) = 0 makes the
    rule independent of rho."""
    if scale == "max0":
        return rho * max(v_o, 0.0)
    if scale == "abs":
        return rho * abs(v_o)
    raise ValueError(f"scale must be 'max0' or 'abs', got {scale!r}")


class _RegretGated(_PlanQueue):
    """Shared by the adaptive executors: expert, V_o, pi^H, V_c and the threshold rho."""

    def __init__(self, expert_act: ActFn, v_o, chunk_fn: ChunkFn, v_c, rho: float, scale: str = "max0"):
        super().__init__()
        if not 0.0 < rho < 1.0:
            raise ValueError(f"rho must be in (0, 1), got {rho}")
        regret_threshold(0.0, rho, scale)  # validates scale
        self.expert_act, self.v_o, self.chunk_fn, self.v_c = expert_act, v_o, chunk_fn, v_c
        self.rho, self.scale = rho, scale
        self._t = 0

    def reset(self) -> None:
        super().reset()
        self._t = 0

    def _values(self, obs: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
        o = np.asarray(obs, np.float32)[None]
        return o, float(self.v_o(o)[0]), np.asarray(self.v_c(o)).reshape(-1)


class AdaptiveExecutor(_RegretGated):
    """Algorithm 2: one expert step when V_o(s) - V_c(s) > rho * max(V_o(s), 0), else pi^H's chunk."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.empty:
            o, v_o, v_c_all = self._values(obs)
            v_c = float(v_c_all[-1])  # V_c of the full chunk
            r = v_o - v_c  # Eq. 5.2
            commit = r <= regret_threshold(v_o, self.rho, self.scale)  # Algorithm 2, line 4
            plan = self.chunk_fn(o)[0] if commit else self.expert_act(o)
            self.stats.decisions.append({"t": self._t, "regret": r, "v_o": v_o, "v_c": v_c, "h": len(plan)})
            self.commit(plan)
        self._t += 1
        return self.pop()


class VariableLengthExecutor(_RegretGated):
    """Beyond the thesis (ch. 7): commit to the longest prefix h <= H_max of pi^H's chunk whose
    regret V_o - V_c^h is under the threshold; an expert step when no prefix h >= 2 qualifies."""

    def __init__(self, expert_act: ActFn, v_o, chunk_fn: ChunkFn, v_c_prefixes, rho: float,
                 H_max: int | None = None, scale: str = "max0"):
        super().__init__(expert_act, v_o, chunk_fn, v_c_prefixes, rho, scale)
        self.H_max = H_max

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.empty:
            o, v_o, v_c = self._values(obs)  # V_c^h, h = 1..H
            if self.H_max is not None:
                v_c = v_c[: self.H_max]
            regrets = v_o - v_c
            ok = np.nonzero(regrets <= regret_threshold(v_o, self.rho, self.scale))[0]
            if len(ok) and ok[-1] + 1 >= 2:
                h = int(ok[-1]) + 1  # the longest qualifying prefix
                plan = self.chunk_fn(o)[0][:h]
            else:
                h, plan = 1, self.expert_act(o)
            self.stats.decisions.append({"t": self._t, "regret": float(regrets[h - 1]), "v_o": v_o, "h": h})
            self.commit(plan)
        self._t += 1
        return self.pop()
