"""Big steps up replayed from a snapshot one stone before: with noise, or searched for a pass (session 48).

Five PPO arms from 492.8M left the big step up (> ``BIG_STEP_DZ``) failing ~0.25 per attempt
(docs/humanoid-log.md, session 47). These pieces ask whether a failed climb was lost before it
began and whether it can be passed at all, and give the passes a search finds as data:

- :func:`collect` rolls deterministic episodes in a batched env and keeps a snapshot of the row
  (``probe.take_row``: physics and task; the layout is drawn whole at reset, so the stones ahead
  are in it) at each arrival on a stone ``s - 1`` whose next stone ``s`` is a big step up. The climb
  has *passed* when the walk arrives on ``s + 1`` and *fallen* when the episode ends first; climbs
  cut by the time limit are dropped.
- :func:`replay` replays snapshots with the mean action plus independent Gaussian noise.
- :func:`search` runs the cross-entropy method over a smooth offset added to the mean action and
  returns the best pass it found, observations and actions, for ``scripts/climb_distil.py``.

The policy is anything with SB3's ``predict(obs, deterministic=True)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from chunkrl.envs.humanoid_stones.probe import put_row, take_row
from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv

PASS_SCORE = 1000.0
"""The search's score for passing (and minus it for falling), added to the reward collected: any pass
outranks any fall, and among passes the reward ranks them."""


def geometry(task, i: int, s: int) -> dict:
    """Row ``i``'s climb onto stone ``s``: the step up onto ``s`` and the step after it, each as the
    rise (m), the horizontal distance between the tops' centres (m) and the turn of the stone's yaw
    (deg); the x and y tilts (deg) of ``s - 1``, ``s`` and ``s + 1``."""
    top, yaw, tilt = task.top[i], task.stone_yaw[i], np.degrees(task.tilt[i])
    out = {}
    for name, a, b in (("up", s - 1, s), ("next", s, s + 1)):
        out[f"{name}_dz"] = float(top[b, 2] - top[a, 2])
        out[f"{name}_gap"] = float(np.hypot(*(top[b, :2] - top[a, :2])))
        out[f"{name}_turn"] = float(np.degrees(yaw[b] - yaw[a]))
    for name, j in (("low", s - 1), ("high", s), ("after", s + 1)):
        out[f"{name}_tilt_x"], out[f"{name}_tilt_y"] = (float(t) for t in tilt[j])
    return out


FEATURES = ("up_dz", "up_gap", "up_turn", "next_dz", "next_gap", "next_turn", "low_tilt_x", "low_tilt_y",
            "high_tilt_x", "high_tilt_y", "after_tilt_x", "after_tilt_y", "vx")
"""Per-climb numbers :func:`collect` records: :func:`geometry`'s and the root's forward speed (yaw frame)
at the arrival on ``s - 1``."""


def collect(model, env: HumanoidStonesVecEnv, dz_min: float, steps: int, visited: list | None = None,
            lead: int = 1) -> list[dict]:
    """``steps`` deterministic steps of the whole batch from a reset, the snapshot taken ``lead``
    stones before the high stone (1: on arriving at s - 1; 0: on arriving at s itself; 2: at s - 2).
    -> the resolved climbs, each
    {"snap", "stone" (s), "outcome" ("passed" / "fell"), "fell_on_high" (the fall came after arriving
    on s), "id" (its index in the order the climbs began), and FEATURES}. ``visited``: if a list,
    each step's (observations, mean actions, climb ids) are appended to it: float32 copies and, per
    row, the id of the climb the row is in at that step (-1: none), the states the walk visits."""
    if lead < 0:
        raise ValueError(f"lead must be >= 0, got {lead}")
    open_climb: list[dict | None] = [None] * env.num_envs
    began = 0
    done_climbs = []
    obs = env.reset()
    for _ in range(steps):
        k = env.task.target.copy()
        with torch.no_grad():
            action, _ = model.predict(obs, deterministic=True)
        if visited is not None:
            ids = np.array([-1 if c is None else c["id"] for c in open_climb])
            visited.append((obs.astype(np.float32), np.asarray(action, np.float32), ids))
        obs, _, dones, infos = env.step(action)
        for i in range(env.num_envs):
            c = open_climb[i]
            if dones[i]:
                if c is not None and not infos[i].get("TimeLimit.truncated"):
                    c["outcome"], c["fell_on_high"] = "fell", bool(k[i] > c["stone"])
                    done_climbs.append(c)
                open_climb[i] = None
                continue
            target = env.task.target[i]
            if target == k[i]:
                continue
            if c is not None and target >= c["stone"] + 2:  # arrived on the stone after the high one
                c["outcome"], c["fell_on_high"] = "passed", False
                done_climbs.append(c)
                open_climb[i] = c = None
            top, s = env.task.top[i], target + lead - 1  # arrived on target - 1: is stone s a big step up?
            if c is None and 1 <= s < len(top) - 1 and top[s, 2] - top[s - 1, 2] > dz_min:
                open_climb[i] = {"snap": take_row(env, i), "stone": int(s), "id": began, **geometry(env.task, i, s),
                                 "vx": float(obs[i, 1])}
                began += 1
    return done_climbs


def load_snapshots(env: HumanoidStonesVecEnv, snaps: list) -> np.ndarray:
    """Rows 0..len(snaps)-1 := the snapshots; -> their observations."""
    for r, snap in enumerate(snaps):
        put_row(env, r, snap)
    return env.task.observe(env.physics)


def replay(model, env: HumanoidStonesVecEnv, climbs: list[dict], rollouts: int, sigma: float, horizon: int,
           rng: np.random.Generator) -> np.ndarray:
    """(len(climbs), rollouts) bool: True where a replay from the climb's snapshot, the mean action
    plus N(0, sigma^2) per step and joint, arrived on its stone + 1 within ``horizon`` steps. The
    climbs go through the batch in groups of ``env.num_envs // rollouts``."""
    per = env.num_envs // rollouts
    if per < 1:
        raise ValueError(f"the replay batch ({env.num_envs} envs) must hold at least {rollouts} rows")
    passed = np.zeros((len(climbs), rollouts), bool)
    for g in range(0, len(climbs), per):
        group = climbs[g:g + per]
        rows = np.arange(len(group) * rollouts)
        obs = load_snapshots(env, [c["snap"] for c in group for _ in range(rollouts)])
        goal = np.repeat([c["stone"] + 2 for c in group], rollouts)
        live = np.zeros(env.num_envs, bool)
        live[rows] = True
        for _ in range(horizon):
            with torch.no_grad():
                action, _ = model.predict(obs, deterministic=True)
            if sigma > 0:
                action = action + sigma * rng.standard_normal(action.shape)
            obs, _, dones, _ = env.step(action)
            reached = live[rows] & ~dones[rows] & (env.task.target[rows] >= goal)
            passed[g + rows[reached] // rollouts, rows[reached] % rollouts] = True
            live[rows[reached | dones[rows]]] = False
            if not live.any():
                break
    return passed


@dataclass(frozen=True)
class SearchConfig:
    iterations: int = 6
    """Cross-entropy iterations, each one replay per row of the batch."""
    horizon: int = 200
    """Control steps a replay may take to pass (~100 at the walk's pace: two stones)."""
    knot_every: int = 10
    """Control steps between the offset's knots (linear in between): smooth on the body's time
    scale, where independent per-step noise averages out."""
    init_std: float = 0.2
    """The first iteration's std of every knot (actions are in [-1, 1])."""
    elite: int = 16
    """Best offsets kept per iteration for the next mean and std."""
    enough: int | None = None
    """Stop once an iteration has this many passes (None: run every iteration)."""
    keep: int = 1
    """Passes returned (the best-scoring over all iterations)."""
    offset_cost: float = 0.0
    """Minus this x the sum over steps and joints of the squared offset a replay applied, in its
    score: among passes, the smallest change to the walk ranks first (a cleaner target to distil)."""

    def __post_init__(self):
        if min(self.iterations, self.horizon, self.knot_every, self.elite) < 1 or self.init_std <= 0:
            raise ValueError("iterations, horizon, knot_every and elite must be >= 1 and init_std > 0")
        if (self.enough is not None and self.enough < 1) or self.keep < 1 or self.offset_cost < 0:
            raise ValueError("enough must be >= 1 or None, keep >= 1, offset_cost >= 0")


def search(model, env: HumanoidStonesVecEnv, climb: dict, cfg: SearchConfig, rng: np.random.Generator) -> dict:
    """The cross-entropy method over an offset added to the mean action, piecewise linear in time
    with a knot every ``cfg.knot_every`` steps (an (n_knots, nu) Gaussian, mean 0 and ``init_std``
    at first). Each iteration replays the climb's snapshot in every row of ``env`` with one offset
    per row; the score is +-PASS_SCORE for passing (arriving on stone + 1) or falling, plus the
    reward collected, minus ``offset_cost`` x the squared offsets applied; the ``elite`` best give the next mean and std (floored at 0.01).

    -> {"passed_by_iteration": [passes per iteration], "first_pass": the first iteration with a
    pass or None, "passes": the ``cfg.keep`` best-scoring passes, best first, each {"obs": (T,
    obs_dim) float32, "actions": (T, nu) float32 (clipped as the env applies them), "score"}}."""
    if env.num_envs < cfg.elite:
        raise ValueError(f"the search batch ({env.num_envs} envs) must hold at least elite={cfg.elite} rows")
    n, nu = env.num_envs, env.action_space.shape[0]
    knots = cfg.horizon // cfg.knot_every + 2
    mean, std = np.zeros((knots, nu)), np.full((knots, nu), cfg.init_std)
    t = np.arange(cfg.horizon) / cfg.knot_every
    lo = np.floor(t).astype(int)
    w = (t - lo)[None, :, None]
    passed_by_iteration, passes = [], []
    for _ in range(cfg.iterations):
        z = mean + std * rng.standard_normal((n, knots, nu))
        offset = (1 - w) * z[:, lo] + w * z[:, lo + 1]  # (n, horizon, nu)
        obs = load_snapshots(env, [climb["snap"]] * n)
        obs_hist = np.zeros((cfg.horizon, n, obs.shape[1]), np.float32)
        act_hist = np.zeros((cfg.horizon, n, nu), np.float32)
        score, live, ok = np.zeros(n), np.ones(n, bool), np.zeros(n, bool)
        length = np.zeros(n, int)
        for step in range(cfg.horizon):
            with torch.no_grad():
                mu, _ = model.predict(obs, deterministic=True)
            action = np.clip(mu + offset[:, step], -1.0, 1.0)
            obs_hist[step], act_hist[step] = obs, action
            obs, reward, dones, _ = env.step(action)
            score[live] += reward[live] - cfg.offset_cost * ((action[live] - mu[live]) ** 2).sum(axis=1)
            length[live] += 1
            reached = live & ~dones & (env.task.target >= climb["stone"] + 2)
            ok |= reached
            score[reached] += PASS_SCORE
            score[live & dones & ~reached] -= PASS_SCORE
            live &= ~(reached | dones)
            if not live.any():
                break
        passed_by_iteration.append(int(ok.sum()))
        for r in np.flatnonzero(ok)[np.argsort(-score[ok])][:cfg.keep]:
            passes.append({"obs": obs_hist[:length[r], r].copy(), "actions": act_hist[:length[r], r].copy(),
                           "score": float(score[r])})
        passes = sorted(passes, key=lambda x: -x["score"])[:cfg.keep]
        if cfg.enough is not None and ok.sum() >= cfg.enough:
            break
        elite = np.argsort(-score)[:cfg.elite]
        mean, std = z[elite].mean(axis=0), np.maximum(z[elite].std(axis=0), 0.01)
    first = next((k for k, m in enumerate(passed_by_iteration) if m), None)
    return {"passed_by_iteration": passed_by_iteration, "first_pass": first, "passes": passes}


def replay_offsets(model, env: HumanoidStonesVecEnv, climbs: list[dict], thetas: np.ndarray, window, mirror,
                   horizon: int, value_below: float | None = None, with_return: bool = False):
    """(K, len(climbs)) bool: True where the deterministic replay from the climb's snapshot, with candidate k's climb
    correction (``thetas`` (K, 2 nu) or (K, 4 nu): ``experts/climb_offset.py``'s vector) added to the mean action, arrived
    on its stone + 1 within ``horizon`` steps. Every (candidate, climb) pair is one row; the pairs go through the batch
    ``env.num_envs`` at a time, so the candidates of one search iteration meet the same climbs (paired).
    ``value_below``: the correction's gate on the model's V_o (``ClimbOffset.value_below``). ``with_return``: also
    the (K, len(climbs)) reward each replay collected over the whole ``horizon`` (to the fall, if it fell), passed or
    not: what the walk gets, where the pass stops at the next stone and misses harm that comes later."""
    from chunkrl.experts.climb_offset import correction

    thetas = np.atleast_2d(np.asarray(thetas, float))
    nu = env.action_space.shape[0]
    if thetas.shape[1] not in (2 * nu, 4 * nu):
        raise ValueError(f"thetas must be (K, {2 * nu}) or (K, {4 * nu}), got {thetas.shape}")
    k_of, c_of = np.divmod(np.arange(len(thetas) * len(climbs)), len(climbs))
    passed = np.zeros((len(thetas), len(climbs)), bool)
    collected = np.zeros((len(thetas), len(climbs)))
    lo, hi = env.action_space.low, env.action_space.high
    for g in range(0, len(k_of), env.num_envs):
        ks, cs = k_of[g:g + env.num_envs], c_of[g:g + env.num_envs]
        n = len(ks)
        obs = load_snapshots(env, [climbs[c]["snap"] for c in cs])
        cand = np.zeros((env.num_envs, thetas.shape[1]))  # the batch's spare rows: no correction
        cand[:n] = thetas[ks]
        goal = np.array([climbs[c]["stone"] + 2 for c in cs])
        live = np.zeros(env.num_envs, bool)
        live[:n] = True
        alive = live.copy()  # not fallen (the return goes on after the pass)
        for _ in range(horizon):
            with torch.no_grad():
                mu, _ = model.predict(obs, deterministic=True)
                value = None if value_below is None else \
                    model.policy.predict_values(torch.as_tensor(obs, dtype=torch.float32)).numpy().ravel()
            action = np.clip(mu + correction(obs, mu, cand, window, mirror, value, value_below), lo, hi)
            obs, reward, dones, _ = env.step(action)
            collected[ks[alive[:n]], cs[alive[:n]]] += reward[:n][alive[:n]]
            alive[:n] &= ~dones[:n]
            reached = live[:n] & ~dones[:n] & (env.task.target[:n] >= goal)
            passed[ks[reached], cs[reached]] = True
            live[:n] &= ~(reached | dones[:n])
            if not (alive if with_return else live).any():
                break
    return (passed, collected) if with_return else passed
