"""Run an executor for N seeded episodes and summarise: returns, lengths, query rate."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np

from chunkrl.envs import control_hz as env_control_hz
from chunkrl.envs.humanoid_stones.landing import BACK_EDGE, BIG_STEP_DZ
from chunkrl.evaluation.stats import ReturnStats, normalise
from chunkrl.runtime.executors import Executor


@dataclass(frozen=True)
class EpisodeLog:
    ret: float
    length: int
    queries: int
    chunk_actions: int
    terminated: bool
    stones_reached: int | None = None
    """Humanoid stepping stones: stones reached by the episode's end."""
    stone_dz: tuple[float, ...] | None = None
    """Humanoid: height change (m) onto each stone the episode went for; the last was not
    reached (it failed there if ``terminated``)."""
    arrivals: tuple[int, int, int] | None = None
    """Humanoid: stones arrived at with the right foot, the left foot, both feet on the stone."""
    alternation: tuple[int, int] | None = None
    """Humanoid: consecutive arrivals both with one foot, and how many of those changed foot
    (a walk alternates; the gallop of sessions 1-8 landed the right foot first every time)."""
    stone_dy: tuple[float, ...] | None = None
    """Humanoid: lateral offset (m, world y; > 0: to the left) of each stone the episode went for
    from the stone before it, as ``stone_dz``: the zig-zag's side."""
    fall_cause: str | None = None
    """Humanoid, an episode that fell: the rule that ended it (task.py FALL_CAUSES, or "nonfinite")."""
    touched_target: bool | None = None
    """Humanoid, an episode that fell: a foot had touched the stone it was going for."""
    landing_x: tuple[float, ...] | None = None
    """Humanoid: on each stone arrived at (stones 1, 2, ...), the forward offset (m) of the foot
    nearest its top centre, in the stone's frame (env.landing_x)."""

FEET = ("right", "left", "both")  # EpisodeLog.arrivals order; the humanoid env's info["arrived_with"]
STEP_CLASS_DZ = 0.05  # m: a step up / down is a height change of more than this


def _failures_by(episodes: list[EpisodeLog], deltas: Callable[[EpisodeLog], tuple | None],
                 classify: Callable[[np.ndarray], np.ndarray], kinds: tuple[str, ...]) -> dict:
    """Per kind of stone: stones attempted, failed (the episode ended in a fall on its way
    there) and the failure rate. An episode that ran out of time did not fail its last stone,
    nor did it finish attempting it, so that stone is not counted."""
    out = {k: {"attempts": 0, "failures": 0} for k in kinds}
    for e in episodes:
        d = deltas(e)
        if not d:
            continue
        kind = classify(np.asarray(d))
        done = kind if e.terminated else kind[:-1]
        for k in done:
            out[str(k)]["attempts"] += 1
        if e.terminated:
            out[str(kind[-1])]["failures"] += 1
    for v in out.values():
        v["rate"] = v["failures"] / v["attempts"] if v["attempts"] else None
    return out


def failures_by_step(episodes: list[EpisodeLog]) -> dict:
    """Failures per step type: up / down (height change > 5 cm), flat otherwise, of the stones the
    curriculum level drew; "start": stones 1 .. N_FLAT - 1, flat and untilted at every level.

    Why the start stones apart: at level 5 they are ~2 of the ~5 stones an episode goes for and
    almost never failed, so counted as "flat" they hid how the drawn flat stones fare (the walk at
    93.0M, 40 episodes (seeds 20000+): start 0/80 failed, the drawn stones 40/148 whatever their height change,
    flat ones included)."""
    from chunkrl.envs.humanoid_stones.stones import N_FLAT  # here: only humanoid logs carry stone_dz

    def classify(dz):
        kind = np.where(dz > STEP_CLASS_DZ, "up", np.where(dz < -STEP_CLASS_DZ, "down", "flat")).astype(object)
        kind[:N_FLAT - 1] = "start"  # entry j is stone j + 1
        return kind

    return _failures_by(episodes, lambda e: e.stone_dz, classify, ("up", "down", "flat", "start"))


def failures_by_last_step(episodes: list[EpisodeLog]) -> dict:
    """Failures per kind of the step just taken, onto the stone stood on when going for the next:
    "big_up" (> 0.3 m up), "up", "down" (> 5 cm), "flat"; "start": going from stone 0 or a start
    stone, flat and fixed at every level.

    Why: ``failures_by_step`` charges a fall to the stone the episode was going for, but one
    foot on a high stone already advances the target. At level 5 the walk (106M steps, 60
    episodes, seeds 20000+, 228 drawn targets) failed 30 of 37 times after a step up of more than
    0.3 m and 6 of 28 after a step within +-0.1 m, while the stones it went for failed 0.18-0.33
    whatever their own height change: most falls are failures to get on and off a high stone."""
    from chunkrl.envs.humanoid_stones.stones import N_FLAT

    def classify(dz):
        prev = np.concatenate([[0.0], dz[:-1]])  # entry j is stone j + 1; it is left from stone j
        kind = np.where(prev > BIG_STEP_DZ, "big_up", np.where(prev > STEP_CLASS_DZ, "up", np.where(
            prev < -STEP_CLASS_DZ, "down", "flat"))).astype(object)
        kind[:N_FLAT] = "start"
        return kind

    return _failures_by(episodes, lambda e: e.stone_dz, classify, ("big_up", "up", "down", "flat", "start"))


def big_up_landings(episodes: list[EpisodeLog], behind: float | None = None) -> dict:
    """The climbs onto stones more than BIG_STEP_DZ above the one before, by where the foot landed:
    "on" the top or "edge" (the ankle ``behind`` the top's centre or further; default the back
    edge, -0.25 m, where the heel is in the air). Each: climbs arrived at, passed (the next stone
    reached), failed (the episode fell going for it); a climb the time-out cut is in neither. Plus
    the mean landing.

    Why: session 19's ``scripts/climb_torques.py`` (the walk at 161.8M, level 5, 566 climbs):
    behind -0.25 m 4 of 324 passed, ahead of -0.15 m 88 of 111; the walk falls on the big steps up
    because it plants the foot on the back edge."""
    behind = BACK_EDGE if behind is None else behind
    out = {k: {"climbs": 0, "passed": 0, "failed": 0} for k in ("on", "edge")}
    xs = []
    for e in episodes:
        if e.stone_dz is None or e.landing_x is None:
            continue
        for j, x in enumerate(e.landing_x):  # arrival j is on stone j + 1, stone_dz[j] the step onto it
            if e.stone_dz[j] <= BIG_STEP_DZ:
                continue
            xs.append(x)
            v = out["edge" if x <= behind else "on"]
            v["climbs"] += 1
            if j + 1 < len(e.landing_x):
                v["passed"] += 1
            elif e.terminated:
                v["failed"] += 1
    for v in out.values():
        resolved = v["passed"] + v["failed"]
        v["pass_rate"] = v["passed"] / resolved if resolved else None
    out["mean_landing_x"] = float(np.mean(xs)) if xs else None
    return out


DRAWN_BEHIND_KINDS = ("start", "0", "1", "2", "3", "4", "5+")


def failures_by_drawn_behind(episodes: list[EpisodeLog]) -> dict:
    """Failures per number of drawn stones behind the stone gone for: "0" is the first drawn
    stone (stone N_FLAT, gone for from the flat start), "1" the next, ...; "start": stones
    1 .. N_FLAT - 1.

    Why: the walk's hazard per stone grows with the drawn stones behind it, while training
    episodes seldom get past 1 or 2 (the numbers: envs/humanoid_stones/visited.py, README
    sessions 17-18; ``scripts/stone_hazard.py`` counts the same over many batched episodes)."""
    from chunkrl.envs.humanoid_stones.stones import N_FLAT

    def classify(dz):
        behind = np.arange(1, len(dz) + 1) - N_FLAT  # entry j is stone j + 1
        return np.array([DRAWN_BEHIND_KINDS[min(b, 5) + 1] if b >= 0 else "start" for b in behind], dtype=object)

    return _failures_by(episodes, lambda e: e.stone_dz, classify, DRAWN_BEHIND_KINDS)


def failures_by_side(episodes: list[EpisodeLog]) -> dict:
    """Failures per side of the zig-zag: stones to the left (lateral offset > 0) or the right of
    the stone before. A gait that leads with one foot may fail one side more (session 9: the
    137.0M gallop at level 5, 20 episodes: right 14/88, left 6/68)."""
    return _failures_by(episodes, lambda e: e.stone_dy, lambda dy: np.where(dy > 0, "left", "right"),
                        ("left", "right"))


def falls_by_cause(episodes: list[EpisodeLog]) -> dict:
    """Falls per rule that ended them, each with how many had touched the stone they went for.
    Session 10, the walk at 44.8M, 20 episodes (seeds 70000+): level 5, 19 of 20 toppled, none
    touching the target (the swing knee lands on the tilted stone's raised edge:
    results/humanoid/mirror-44.8M-level5-fall-seed70001.png); level 2, 11 toppled, 9 off the
    stones (a foot missed the stone)."""
    causes = sorted({e.fall_cause for e in episodes if e.fall_cause is not None})
    return {c: {"falls": sum(e.fall_cause == c for e in episodes),
                "touched_target": sum(e.fall_cause == c and bool(e.touched_target) for e in episodes)}
            for c in causes}


@dataclass(frozen=True)
class EvalResult:
    episodes: list[EpisodeLog]
    control_hz_env: float

    @property
    def returns(self) -> np.ndarray:
        return np.array([e.ret for e in self.episodes])

    @property
    def stats(self) -> ReturnStats:
        return ReturnStats.of(self.returns)

    def summary(self, reference: dict | None = None) -> dict:
        s = self.stats
        steps = sum(e.length for e in self.episodes)
        queries = sum(e.queries for e in self.episodes)
        out = {
            "mean": s.mean, "std": s.std, "stderr": s.stderr, "episodes": s.episodes,
            "percentiles": s.percentiles,
            "mean_length": steps / len(self.episodes),
            "terminations": int(sum(e.terminated for e in self.episodes)),
            "queries": queries,
            "chunk_usage": sum(e.chunk_actions for e in self.episodes) / steps if steps else 0.0,
            # Effective control frequency: policy queries per simulated second (SPEC §6).
            "control_hz": queries / (steps / self.control_hz_env) if steps else 0.0,
            "env_control_hz": self.control_hz_env,
        }
        stones = [e.stones_reached for e in self.episodes if e.stones_reached is not None]
        if stones:
            out["mean_stones_reached"] = float(np.mean(stones))
            out["fall_rate"] = out["terminations"] / len(self.episodes)
        if any(e.stone_dz is not None for e in self.episodes):
            out["failures_by_step"] = failures_by_step(self.episodes)
            out["failures_by_last_step"] = failures_by_last_step(self.episodes)
            out["failures_by_drawn_behind"] = failures_by_drawn_behind(self.episodes)
        if any(e.landing_x is not None for e in self.episodes):
            out["big_up_landings"] = big_up_landings(self.episodes)
        if any(e.stone_dy is not None for e in self.episodes):
            out["failures_by_side"] = failures_by_side(self.episodes)
        if any(e.fall_cause is not None for e in self.episodes):
            out["falls_by_cause"] = falls_by_cause(self.episodes)
        arrivals = [e.arrivals for e in self.episodes if e.arrivals is not None]
        if arrivals:  # a gait that always leads with one foot shows here (session 8: right 283 of 284)
            out["arrivals_by_foot"] = dict(zip(FEET, np.sum(arrivals, axis=0).tolist()))
            pairs, alternating = np.sum([e.alternation for e in self.episodes if e.alternation], axis=0).tolist()
            out["foot_alternation"] = {"pairs": pairs, "alternating": alternating,
                                       "rate": alternating / pairs if pairs else None}
        if reference is not None:
            ref, exp = reference["reference"]["mean"], reference["expert"]["mean"]
            out["normalized_mean"] = normalise(s.mean, ref, exp)
            out["normalized_stderr"] = s.stderr / abs(exp - ref)
            out["normalization"] = {
                "reference_policy": reference["reference_policy"], "reference_return": ref,
                "expert_return": exp, "expert_stderr": reference["expert"]["stderr"],
                "expert_episodes": reference["expert"]["episodes"],
            }
        return out


def run_episodes(env: gym.Env, executor: Executor, episodes: int, seed: int,
                 on_step: Callable[[int, np.ndarray, float, dict], None] | None = None) -> EvalResult:
    """Episode i is reset with seed + i, so one seed gives one set of trajectories."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    logs = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        executor.reset()
        q0, c0 = executor.stats.queries, executor.stats.chunk_actions
        ret, n = 0.0, 0
        landed = []  # the foot (or "both") on each stone arrived at, in order
        landing = []  # where that foot landed (env.landing_x)
        while True:
            a = executor.act(obs)
            obs, r, term, trunc, info = env.step(a)
            if on_step is not None:
                on_step(i, obs, float(r), info)
            ret += float(r)
            n += 1
            if info.get("arrived_with") in FEET:
                landed.append(info["arrived_with"])
            if "landing_x" in info:
                landing.append(info["landing_x"])
            if term or trunc:
                break
        logs.append(EpisodeLog(ret, n, executor.stats.queries - q0, executor.stats.chunk_actions - c0, bool(term),
                               info.get("stones_reached"),
                               tuple(info["stone_dz"]) if "stone_dz" in info else None,
                               tuple(landed.count(f) for f in FEET) if "stones_reached" in info else None,
                               _alternation(landed) if "stones_reached" in info else None,
                               tuple(info["stone_dy"]) if "stone_dy" in info else None,
                               info.get("fall_cause"), info.get("touched_target"),
                               tuple(landing) if "stones_reached" in info else None))
    return EvalResult(logs, env_control_hz(env))


def _alternation(landed: list[str]) -> tuple[int, int]:
    """(consecutive arrivals both with a single foot, of those the ones that changed foot)."""
    single = [(a, b) for a, b in zip(landed, landed[1:]) if a != "both" and b != "both"]
    return len(single), sum(a != b for a, b in single)


def random_executor(env: gym.Env, seed: int) -> Executor:
    """Uniform random actions: the reference policy of the normalised return (SPEC §7)."""
    from chunkrl.runtime.executors import SingleStepExecutor

    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    return SingleStepExecutor(lambda obs: rng.uniform(low, high, size=(len(obs),) + low.shape))


def write_eval(out_dir: Path, summary: dict, extra: dict | None = None) -> Path:
    from chunkrl.nets import atomic_write_json

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "eval.json"
    atomic_write_json(path, {**summary, **(extra or {})})
    return path
