"""A lookahead guard on the expert's walk: the simulator itself as the model, ``horizon`` steps ahead (session 51).

Session 48 found a failed climb's outcome settled about a stone ahead (the walk's own noise flips one in 20), yet a
search from that state passes most of them (61-67 % of the failed big steps up) with a smooth offset of its own; no
correction learned from those passes has carried over to the walk since (sessions 48-50). This asks what the passes
are worth if the walk gets them where it needs them: an upper bound on what the shipped expert's gait can do at a
level with a perfect model, and the teacher a later distillation would copy.

:func:`guarded_walk` runs one deterministic episode per row of a batch. On each arrival on a stone (and after
``check_every`` steps without one) a row is *checked*: its snapshot (``probe.take_row``) is replayed ``horizon``
steps ahead in a second batch with the offset it is following, and if the replay falls, the cross-entropy method
(``rescue.search``'s family: an offset to the mean action, piecewise linear in time, a knot every ``knot_every``
steps) searches a third batch, from the same snapshot, for an offset under which the row is still up ``horizon``
steps later. The best candidate (survivors first, then the reward collected plus ``value_weight`` x the critic's
V at the end) becomes the row's plan. Replays are deterministic and a row's physics does not depend on its batch
(tests/test_humanoid_rescue.py), so a check that the row survives is a fact about its future unless the plan ends
first; :func:`guarded_walk` counts the checks that were wrong anyway (``mispredicted``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chunkrl.envs.humanoid_stones.probe import mean_action, take_row, values
from chunkrl.envs.humanoid_stones.rescue import PASS_SCORE, load_snapshots
from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv


@dataclass(frozen=True)
class LookaheadConfig:
    horizon: int = 150
    """Control steps each check and each search looks ahead (~3 stones at the level-5 walk's pace)."""
    check_every: int = 60
    """Also check a row that has gone this many steps without arriving on a stone (or being checked)."""
    iterations: int = 4
    """Cross-entropy iterations per search, each one replay per row of the search batch."""
    knot_every: int = 10
    """Control steps between the offset's knots (linear in between)."""
    init_std: float = 0.2
    """The first iteration's std of every knot (actions are in [-1, 1]; session 48's rescues used 0.2)."""
    elite: int = 16
    """Best candidates kept per iteration for the next mean and std."""
    enough: int = 16
    """Stop a search once an iteration has this many survivors."""
    value_weight: float = 1.0
    """Weight of the critic's V at the end of the horizon in a survivor's score: the reward beyond it."""
    min_arrivals: int = 1
    """Stones a replay must arrive on within the horizon to pass (with no fall): without it the first search's
    survivors stood still (4 episodes: all 1,000 steps long, one of them 700 steps on stone 6)."""
    prefer_standing: bool = True
    """Among the candidates that do not pass, rank one that stays up (a stand) above every fall. False: a stand
    scores as a fall, so a search without a pass keeps the walk going (the candidate with the most reward and V),
    and the row is searched again on its next arrival, from a new state. (On 20 level-5 episodes the stands won
    anyway: their V is high.)"""
    keep_plan_without_pass: bool = False
    """A search that finds no pass leaves the row's plan as it was: the walk goes on as it would have (and falls where
    it would have, unless a later search from a new state passes). The guard then only ever installs passes."""

    def __post_init__(self):
        if min(self.horizon, self.check_every, self.iterations, self.knot_every, self.elite, self.enough) < 1 \
                or self.min_arrivals < 0:
            raise ValueError("horizon, check_every, iterations, knot_every, elite and enough must be >= 1, "
                             "min_arrivals >= 0")
        if self.init_std <= 0 or self.value_weight < 0:
            raise ValueError("init_std must be > 0 and value_weight >= 0")


def rollout(model, env: HumanoidStonesVecEnv, snaps: list, offsets: np.ndarray, min_arrivals: int = 0
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Row r := ``snaps[r]``, then ``offsets.shape[1]`` deterministic steps with ``offsets[r, t]`` added to the mean
    action (clipped to the action space). -> (fell (R,) bool: the episode ended by a fall within the horizon;
    passed (R,) bool: no fall and ``min_arrivals`` stones arrived on, or the time limit reached; collected (R,)
    reward to the end or the fall; value (R,) the critic's V of the last observation, 0 where it fell).
    ``offsets``: (R, T, nu), R <= ``env.num_envs``."""
    n_rows, horizon = offsets.shape[:2]
    if n_rows > env.num_envs or len(snaps) != n_rows:
        raise ValueError(f"{len(snaps)} snapshots and {n_rows} offsets for a batch of {env.num_envs}")
    obs = load_snapshots(env, snaps)
    lo, hi = env.action_space.low, env.action_space.high
    pad = np.zeros((env.num_envs - n_rows,) + offsets.shape[2:])
    fell, ended, timed_out = np.zeros(n_rows, bool), np.zeros(n_rows, bool), np.zeros(n_rows, bool)
    collected, arrivals = np.zeros(n_rows), np.zeros(n_rows, int)
    last = obs[:n_rows].copy()
    for t in range(horizon):
        action = np.clip(mean_action(model, obs) + np.concatenate([offsets[:, t], pad]), lo, hi)
        target = env.task.target[:n_rows].copy()
        obs, reward, dones, infos = env.step(action)
        live = ~ended
        collected[live] += reward[:n_rows][live]
        arrivals[live & ~dones[:n_rows] & (env.task.target[:n_rows] != target)] += 1
        for r in np.flatnonzero(live & dones[:n_rows]):
            timed_out[r] = infos[r].get("TimeLimit.truncated", False)
            fell[r] = not timed_out[r]
            last[r] = infos[r]["terminal_observation"]
        ended |= dones[:n_rows]
        last[~ended] = obs[:n_rows][~ended]
        if ended.all():
            break
    value = np.where(fell, 0.0, values(model, last))
    passed = ~fell & ((arrivals >= min_arrivals) | timed_out)
    return fell, passed, collected, value


def candidate_score(fell: np.ndarray, passed: np.ndarray, collected: np.ndarray, value: np.ndarray,
                    cfg: LookaheadConfig) -> np.ndarray:
    """:func:`search`'s ranking of :func:`rollout`'s outcomes: the reward collected plus ``value_weight`` x V at the
    end, minus PASS_SCORE for not passing and PASS_SCORE more for a fall (``cfg.prefer_standing``; else for any
    failure to pass), so a pass outranks a stand and, by default, a stand a fall."""
    return collected + cfg.value_weight * value - PASS_SCORE * (~passed) \
        - PASS_SCORE * (fell if cfg.prefer_standing else ~passed)


def search(model, env: HumanoidStonesVecEnv, snap, base: np.ndarray, cfg: LookaheadConfig,
           rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """The cross-entropy method over an offset added to ``base`` ((horizon, nu): the plan the row follows now), every
    row of ``env`` one candidate from ``snap``, ranked by :func:`candidate_score`. -> (the best offset found, base included, as (horizon, nu); {"survivors": passes per iteration, "fell":
    whether even the best falls, "passed": whether the best passes, "row_steps": the steps simulated})."""
    n, (horizon, nu) = env.num_envs, base.shape
    if n < cfg.elite + 1:
        raise ValueError(f"the search batch ({n} envs) must hold more than elite={cfg.elite} rows")
    knots = horizon // cfg.knot_every + 2
    t = np.arange(horizon) / cfg.knot_every
    lo = np.floor(t).astype(int)
    w = (t - lo)[None, :, None]
    mean, std = np.zeros((knots, nu)), np.full((knots, nu), cfg.init_std)
    best, best_score, best_fell, best_passed = base, -np.inf, True, False
    survivors = []
    for _ in range(cfg.iterations):
        z = mean + std * rng.standard_normal((n, knots, nu))
        z[0] = 0.0  # the plan as it is, so the search never returns worse than it
        offsets = base[None] + (1 - w) * z[:, lo] + w * z[:, lo + 1]
        fell, passed, collected, value = rollout(model, env, [snap] * n, offsets, cfg.min_arrivals)
        score = candidate_score(fell, passed, collected, value, cfg)
        survivors.append(int(passed.sum()))
        k = int(np.argmax(score))
        if score[k] > best_score:
            best, best_score, best_fell, best_passed = offsets[k], float(score[k]), bool(fell[k]), bool(passed[k])
        if survivors[-1] >= cfg.enough:
            break
        elite = np.argsort(-score)[:cfg.elite]
        mean, std = z[elite].mean(axis=0), np.maximum(z[elite].std(axis=0), 0.01)
    return best, {"survivors": survivors, "fell": best_fell, "passed": best_passed,
                  "row_steps": len(survivors) * n * horizon}


def guarded_walk(model, env: HumanoidStonesVecEnv, checker: HumanoidStonesVecEnv | None,
                 searcher: HumanoidStonesVecEnv | None, cfg: LookaheadConfig, rng: np.random.Generator,
                 events: list | None = None) -> dict:
    """One deterministic episode per row of ``env`` (from its reset; set the rows' seeds first), each row's actions
    its mean action plus its plan's offset. With ``checker`` and ``searcher`` (batches of the same body; ``checker``
    at least ``env.num_envs`` rows) the rows are checked and searched as the module says; with None the plain walk.

    -> {"returns", "lengths", "stones", "fell", "last_arrival" (the step of the row's last arrival on a stone):
    per row; "checks", "searches", "searches_fell" (the best offset still fell), "searches_stood" (it stood: up but
    short of ``min_arrivals``), "mispredicted" (checks that the row survives ``horizon`` steps after which it fell
    within them), "row_steps" (steps simulated in checks and searches)}. ``events``: if a list, each check is
    appended to it as {"step", "row", "passed"} and, where it searched, the search's info and "installed"."""
    guard = checker is not None and searcher is not None
    if guard and checker.num_envs < env.num_envs:
        raise ValueError(f"the checker ({checker.num_envs} envs) must hold every row of the walk ({env.num_envs})")
    n, nu, h = env.num_envs, env.action_space.shape[0], cfg.horizon
    plan, pos = np.zeros((n, h, nu)), np.full(n, h)  # each row's offset and the next step of it (h: none left)
    ret, length, stones = np.zeros(n), np.zeros(n, int), np.zeros(n, int)
    live, fell, due = np.ones(n, bool), np.zeros(n, bool), np.ones(n, bool)
    since, last_arrival = np.zeros(n, int), np.zeros(n, int)
    safe_until = np.full(n, -1)  # the step until which the last check said the row stays up
    out = {"checks": 0, "searches": 0, "searches_fell": 0, "searches_stood": 0, "mispredicted": 0, "row_steps": 0}
    obs = env.reset()
    step = 0
    while live.any():
        rows = np.flatnonzero(live & (due | (since >= cfg.check_every))) if guard else []
        if len(rows):
            snaps = [take_row(env, i) for i in rows]
            remaining = np.zeros((len(rows), h, nu))
            for j, i in enumerate(rows):
                remaining[j, :h - pos[i]] = plan[i, pos[i]:]
            _, ok, _, _ = rollout(model, checker, snaps, remaining, cfg.min_arrivals)
            out["checks"] += len(rows)
            out["row_steps"] += checker.num_envs * h
            for j, i in enumerate(rows):
                plan[i], pos[i] = remaining[j], 0
                event = {"step": step, "row": int(i), "passed": bool(ok[j])}
                if events is not None:
                    events.append(event)
                if not ok[j]:
                    plan[i], info = search(model, searcher, snaps[j], remaining[j], cfg, rng)
                    event.update(info, installed=not (cfg.keep_plan_without_pass and not info["passed"]))
                    out["searches"] += 1
                    out["searches_fell"] += info["fell"]
                    out["searches_stood"] += not info["fell"] and not info["passed"]
                    out["row_steps"] += info["row_steps"]
                    if not info["passed"] and cfg.keep_plan_without_pass:
                        plan[i] = remaining[j]
                        continue
                    if info["fell"]:
                        continue
                safe_until[i] = step + h
            since[rows] = 0
        offset = np.zeros((n, nu))
        has = pos < h
        offset[has] = plan[has, pos[has]]
        pos[has] += 1
        target = env.task.target.copy()
        obs, reward, dones, infos = env.step(np.clip(mean_action(model, obs) + offset, env.action_space.low,
                                                     env.action_space.high))
        step += 1
        ret[live] += reward[live]
        length[live] += 1
        since += 1
        due = env.task.target != target
        last_arrival[live & due & ~dones] = step
        for i in np.flatnonzero(live & dones):
            live[i] = False
            stones[i] = infos[i]["stones_reached"]
            fell[i] = not infos[i].get("TimeLimit.truncated", False)
            out["mispredicted"] += bool(fell[i] and step <= safe_until[i])
    return {"returns": ret.tolist(), "lengths": length.tolist(), "stones": stones.tolist(), "fell": fell.tolist(),
            "last_arrival": last_arrival.tolist(), **out}
