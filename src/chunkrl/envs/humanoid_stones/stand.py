"""Stopping on a stone: a stander trained from the walk's hard arrivals, and a walk that hands over to it (session 52).

Why: session 51's lookahead guard, with the simulator as a perfect model 150 steps ahead, stopped the level-5 falls
(0.95 -> 0.10 over 20 episodes) only by standing still, and the task's return pays for a stand (the tall bonus, about
+0.9 a step net of effort) while the stones reached hardly moved (13.5 -> 13.3). Session 50 found the walker's critic
foresees its failed climbs at the arrival before them (AUC 0.956). So: stop where the critic expects a fall. The
walker cannot stop by itself (told that the stone it stands on is the target and the next, 20 of 20 level-5 episodes
fell, 84-127 steps later; ``scripts/stand_probe.py``), so a *stander* is fine-tuned from it with PPO:

- :func:`collect_arrivals`: snapshots (``probe.take_row``) of a deterministic walk at every arrival on a stone, with
  the walker's V_o there;
- :class:`StandVecEnv`: an SB3 vector env whose episodes start from those snapshots (the hard ones: V_o below a
  quantile) and pay the task's reward without the terms that pay for walking on (progress, step and target bonus),
  so the return is staying up for the least effort; an episode ends at a fall or after ``horizon`` steps (a time
  limit, bootstrapped);
- :func:`stop_walk`: the walker, and on the first arrival whose V_o falls below ``threshold`` the stander for the
  rest of the episode. The hand-over is sticky, so this is a runtime of two experts, not an obs -> action
  :class:`~chunkrl.experts.expert.Expert`;
- :class:`ScaleReward`: PPO's rewards scaled by a constant, for a stander trained from new weights (session 53).

Result (docs/humanoid-log.md, session 52): the alarm works (``scripts/value_gate.py``: a stop below V_o 150 would
come before 159 of 176 level-5 falls, 61 steps ahead), the stop does not: five PPO runs of 1.6-3.8M steps (with and
without ``speed_cost``, lr 3e-5 and 1e-5, std 0.06 and 0.15, from the hard arrivals or from rest) left the training
falls flat or worse, and handed over to in the walk the standers walked on (fall 0.85-0.95 over 20 episodes, plain
0.95). From the alarm states PPO's white noise (std 0.06) keeps 21 % of the replays up and the walker alone 20 %
(``scripts/stand_noise.py``): what separates them is chaos, not a direction a policy could learn; even searched
survivals keep 45 % under 0.01 of noise (``scripts/stand_robust.py``). Kept as the harness for a stander that is
trained otherwise.

Session 53 (docs/humanoid-log.md): a stander from new weights (``stand_train.py --init fresh``) learned to stand from
rest (5 of 100 level-5 rests fell in 400 steps) but not to stop from the walk's arrivals, even with their velocities
set to zero (0.97-0.99 fell; ``scripts/stand_starts.py``). The arrival pose is a split stance across two stones, and a
stop needs a step onto the same stone. A fine-tune of the walker that is told the stone is its last
(:func:`told_observation`) did not learn it either.

Sessions 54-55: a fork of the walker trained on layouts that end (``StonesTask.end_stones``,
``training/humanoid-ends/``) learned to stop on the last stone of 11 of 20 level-2 layouts, none at level 5 yet;
``stop_walk(ended=True)`` hands over to it told that the layout ends at the alarm's stone (level 5: fall 0.95, as
plain). Session 56 trained that fork at level 5 with the layout ended at the alarm (``PPOExpertConfig.alarm_end``):
18.2M steps, and the hand-over still falls 0.85-0.95.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from chunkrl.envs.humanoid_stones.probe import expert_batch, mean_action, put_row, slowed, take_row, values
from chunkrl.envs.humanoid_stones.task import TERMS
from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv
from chunkrl.runtime.build import policy_env_kwargs

WALK_TERMS = ("progress", "step_bonus", "target_bonus")
"""The reward terms that pay for walking on; the stander's reward is the task's without them."""


@dataclass
class Arrivals:
    """Snapshots of a walk at its arrivals: ``snaps[j]`` (take_row) with V_o ``value[j]`` and the stone reached."""

    snaps: list
    value: np.ndarray  # (J,)
    stone: np.ndarray  # (J,) the stone arrived on (target - 1 after the arrival)
    row: np.ndarray  # (J,) the batch row (episode) of each arrival
    step: np.ndarray  # (J,) the control step of each arrival
    fell_at: np.ndarray  # (N,) per row, the step its episode fell at (inf: it did not fall)


def collect_arrivals(model, env: HumanoidStonesVecEnv, steps: int = 1000, critic=None) -> Arrivals:
    """One deterministic episode per row (from ``env``'s next reset), a snapshot at every arrival on a stone, its V_o
    under ``critic``'s value net (default ``model``'s)."""
    critic = model if critic is None else critic
    obs = env.reset()
    n = env.num_envs
    alive, fell_at = np.ones(n, bool), np.full(n, np.inf)
    snaps, vals, stones, rows, at = [], [], [], [], []
    for t in range(steps):
        before = env.task.target.copy()
        obs, _, done, infos = env.step(mean_action(model, obs))
        for i in np.flatnonzero(done & alive):
            if not infos[i]["TimeLimit.truncated"]:
                fell_at[i] = t
        alive &= ~done
        arrived = np.flatnonzero(alive & (env.task.target != before))
        if len(arrived):
            snaps += [take_row(env, int(i)) for i in arrived]
            vals += values(critic, obs[arrived]).tolist()
            stones += (env.task.target[arrived] - 1).tolist()
            rows += arrived.tolist()
            at += [t] * len(arrived)
        if not alive.any():
            break
    return Arrivals(snaps, np.array(vals), np.array(stones, int), np.array(rows, int), np.array(at, int), fell_at)


def told_observation(env: HumanoidStonesVecEnv, rows: np.ndarray, stones: np.ndarray) -> np.ndarray:
    """(len(rows), obs_dim) observations of ``rows`` as if stone ``stones[j]`` were the last of row ``rows[j]``'s
    layout: every later stone moved onto it, for the observation only (the physics and the task are left as they
    were). The walk's own view of an end (the task repeats its last stone as target and next)."""
    task = env.task
    top, tilt = task.top[rows].copy(), task.tilt[rows].copy()
    try:
        for i, k in zip(rows, stones):
            task.top[i, k + 1:] = task.top[i, k]
            task.tilt[i, k + 1:] = task.tilt[i, k]
        return task.observe(env.physics, rows)
    finally:
        task.top[rows], task.tilt[rows] = top, tilt


def told_stone(env: HumanoidStonesVecEnv, rows: np.ndarray, ahead: int = 0) -> np.ndarray:
    """The stone a told stander observes as the last: the one each row stands on (the target's predecessor), or
    ``ahead`` stones further (a step to plan the stop), within the layout."""
    return np.minimum(np.maximum(env.task.target[rows] - 1, 0) + ahead, env.task.last[rows])


def add_alarm_args(p: argparse.ArgumentParser, states: int) -> None:
    """The options of a script that replays from the alarm states (``scripts/stand_noise.py``, ``stand_robust.py``)."""
    p.add_argument("--policy", default="src/chunkrl/shipped/humanoid/expert/model.zip", help="the walker (SB3 .zip)")
    p.add_argument("--level", type=int, default=5)
    p.add_argument("--episodes", type=int, default=100, help="walk episodes searched for alarm states")
    p.add_argument("--seed", type=int, default=700000, help="their layouts: evaluate's for seed + i")
    p.add_argument("--threshold", type=float, default=150.0, help="an alarm: an arrival with walker V_o below this")
    p.add_argument("--states", type=int, default=states, help="alarm states used (the first ones found)")
    p.add_argument("--batch", type=int, default=128, help="rows of the replay batch")
    p.add_argument("--rng", type=int, default=0)


def alarm_states(a: argparse.Namespace):
    """-> (walker, the first ``a.states`` alarm snapshots of its deterministic walk, a reset replay batch of
    ``a.batch`` rows of the same body), from :func:`add_alarm_args`'s options."""
    walker, env = expert_batch(a.policy, a.level, a.episodes, a.seed)
    env.seed_rows([a.seed + i for i in range(a.episodes)])
    arr = collect_arrivals(walker, env)
    alarm = [s for s, v in zip(arr.snaps, arr.value) if v < a.threshold][:a.states]
    replay = HumanoidStonesVecEnv(a.batch, threads=2, curriculum_level=a.level,
                                  **policy_env_kwargs("humanoid", a.policy))
    replay.reset()
    return walker, alarm, replay


class StandVecEnv(VecEnv):
    """Episodes from snapshots; the task's reward less the ``dropped`` terms (WALK_TERMS by default) and less
    ``speed_cost`` x the root's horizontal speed; done at a fall or after ``horizon`` steps."""

    def __init__(self, inner: HumanoidStonesVecEnv, snaps: list, horizon: int, seed: int = 0, speed_cost: float = 0.0,
                 dropped: tuple[str, ...] = WALK_TERMS, speed_scale: tuple[float, float] = (1.0, 1.0),
                 told: bool = False, told_ahead: int = 0):
        if not snaps:
            raise ValueError("StandVecEnv needs at least one snapshot")
        if horizon < 1 or speed_cost < 0:
            raise ValueError("horizon must be >= 1 and speed_cost >= 0")
        unknown = sorted(set(dropped) - set(TERMS))
        if unknown:
            raise ValueError(f"StandVecEnv cannot drop {unknown}: the task's terms are {TERMS}")
        self.inner, self.snaps, self.horizon = inner, snaps, int(horizon)
        self.dropped = tuple(dropped)
        """Why a choice (session 53): from new weights nearly every early episode falls, and while a humanoid falls
        the posture term charges it up to ~|pitch| + |roll| a step, more than the tall bonus pays, so PPO first
        learned to fall sooner (mean length 33 -> 28 steps in 12 updates); dropping posture as well leaves staying up
        paid on every step."""
        self._drop = [TERMS.index(t) for t in self.dropped]
        lo, hi = speed_scale
        if not 0.0 <= lo <= hi:
            raise ValueError(f"speed_scale needs 0 <= low <= high, got {speed_scale}")
        self.speed_scale = (float(lo), float(hi))
        """Each start's velocities (every dof) times U(low, high): a curriculum from a snapshot's pose at rest to its
        full speed (session 53: from new weights the stander learned to stand from rest, 0.08 falls in 400 steps, but
        not to stop from the walk's arrivals at ~1.3 m/s). (1, 1), the default, leaves the snapshot as it was; below
        1 the first observation's sensor values are the snapshot's (one step stale)."""
        self.speed_cost = float(speed_cost)
        """Per step, this times the root's horizontal speed (m/s) is subtracted: a reward for stopping now, not only
        for not falling later (with 0, 2.9M steps of PPO left a stander that walked on as the walker had)."""
        if told_ahead < 0:
            raise ValueError(f"told_ahead must be >= 0, got {told_ahead}")
        self.told, self.told_ahead = bool(told), int(told_ahead)
        """Observe the stone stood on at the start as the layout's last (:func:`told_observation`; session 53): the
        stand is asked for in the observation, as the walk's end would ask for it, where session 52's standers saw
        the next stones and walked on to them."""
        self.stand_stone = np.zeros(inner.num_envs, np.int64)
        self.rng = np.random.default_rng(seed)
        self.steps = np.zeros(inner.num_envs, np.int64)
        self._actions = None
        super().__init__(inner.num_envs, inner.observation_space, inner.action_space)

    def _start(self, rows: np.ndarray) -> np.ndarray:
        for i in rows:
            snap = self.snaps[self.rng.integers(len(self.snaps))]
            if self.speed_scale != (1.0, 1.0):
                snap = slowed(self.inner, snap, self.rng.uniform(*self.speed_scale))
            put_row(self.inner, int(i), snap)
        self.steps[rows] = 0
        self.stand_stone[rows] = told_stone(self.inner, rows, self.told_ahead)
        return self._observe(rows)

    def _observe(self, rows: np.ndarray) -> np.ndarray:
        if self.told:
            return told_observation(self.inner, rows, self.stand_stone[rows])
        return self.inner.task.observe(self.inner.physics, rows)

    def reset(self) -> np.ndarray:
        self.inner.reset()  # every row's physics and task exist; then each row starts from a snapshot
        return self._start(np.arange(self.num_envs))

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, _, dones, infos = self.inner.step(self._actions)
        self.steps += 1
        if self.told:  # the rows that go on; a row that fell is restarted below
            live = np.flatnonzero(~dones)
            if len(live):
                obs[live] = self._observe(live)
        terms = np.array([[info["reward_terms"][t] for t in TERMS] for info in infos])
        reward = np.delete(terms, self._drop, axis=1).sum(axis=1)
        if self.speed_cost:
            # after a fall the row has been reset: its speed is the new episode's (0 at a reset); the fall's own step
            # is charged its tall penalty
            v = self.inner.physics.qvel[:, :2]
            reward -= self.speed_cost * np.hypot(v[:, 0], v[:, 1]) * ~dones
        reward = reward.astype(np.float32)
        fell = dones & ~np.array([info.get("TimeLimit.truncated", False) for info in infos])
        ended = dones | (self.steps >= self.horizon)
        out = [{"fell": bool(fell[i])} for i in range(self.num_envs)]
        for i in np.flatnonzero(ended):
            # the inner env has already reset a row that fell: its terminal observation is in infos
            out[i]["terminal_observation"] = infos[i]["terminal_observation"] if dones[i] else obs[i].copy()
            out[i]["TimeLimit.truncated"] = not fell[i]
        rows = np.flatnonzero(ended)
        if len(rows):
            obs[rows] = self._start(rows)
        return obs, reward, ended, out

    def close(self) -> None:
        self.inner.close()

    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name)] * len(self._idx(indices))

    def set_attr(self, attr_name, value, indices=None):
        setattr(self, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [getattr(self, method_name)(*args, **kwargs) for _ in self._idx(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._idx(indices))

    def seed(self, seed=None):
        self.rng = np.random.default_rng(seed)
        return [seed] * self.num_envs

    def _idx(self, indices):
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else list(indices)


class ScaleReward(VecEnvWrapper):
    """Rewards x ``scale`` for PPO. Why: from new weights the critic starts at 0 against stand returns of up to
    ~2 / (1 - gamma) = 400, which the walker's run met with reward normalisation; a fixed scale does that job and
    keeps a resumed run the same (no running statistics to save). The log divides it out again."""

    def __init__(self, venv, scale: float):
        if not scale > 0:
            raise ValueError(f"ScaleReward needs scale > 0, got {scale}")
        super().__init__(venv)
        self.scale = float(scale)

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, reward, done, info = self.venv.step_wait()
        return obs, reward * np.float32(self.scale), done, info


def stop_walk(walker, stander, env: HumanoidStonesVecEnv, threshold: float, steps: int = 1000,
              first_stone: int = 1, told: bool = False, told_ahead: int = 0, ended: bool = False) -> dict:
    """One deterministic episode per row (from ``env``'s next reset): the walker, and from the first arrival (on
    stone >= ``first_stone``) whose walker V_o is below ``threshold`` the stander, to the episode's end.

    ``told``: the stander observes the stone of the hand-over as the layout's last (:func:`told_observation`), as
    a stander trained in ``StandVecEnv(told=True)`` did; ``told_ahead`` stones further on, as with that env's.
    ``ended``: the stander observes the layout as ending at that stone (``task.observe(last=)``: the view of a walk
    trained with ``end_stones``, session 54), the target held there as the task holds a layout's last.

    -> per episode: returns, lengths, fell, stones (reached), last_arrival (step), stopped_at (step, -1: never).
    """
    if told and ended:
        raise ValueError("told and ended are two views of the stop's stone: choose one")
    obs = env.reset()
    n = env.num_envs
    alive, standing = np.ones(n, bool), np.zeros(n, bool)
    ret, length, fell = np.zeros(n), np.zeros(n, int), np.zeros(n, bool)
    stones, last, stopped = np.zeros(n, int), np.zeros(n, int), np.full(n, -1)
    stop_stone = np.zeros(n, int)
    for t in range(steps):
        # both on every row, then chosen: a network on a subset of the rows gives other last bits (BLAS), and the
        # walk is chaotic, so only this keeps a walk that never hands over the plain walk to the bit (tested)
        act = mean_action(walker, obs)
        if standing.any():
            seen = obs
            if told or ended:
                seen = obs.copy()
                rows = np.flatnonzero(standing)
                seen[rows] = (env.task.observe(env.physics, rows, last=stop_stone[rows]) if ended
                              else told_observation(env, rows, stop_stone[rows]))
            act = np.where(standing[:, None], mean_action(stander, seen), act)
        before = env.task.target.copy()
        obs, r, done, infos = env.step(act)
        ret += r * alive
        length += alive
        for i in np.flatnonzero(done & alive):
            alive[i] = False
            fell[i] = not infos[i]["TimeLimit.truncated"]
        arrived = np.flatnonzero(alive & (env.task.target != before))
        stones[arrived] = env.task.target[arrived] - 1
        last[arrived] = t + 1
        ask = arrived[~standing[arrived] & (env.task.target[arrived] - 1 >= first_stone)]
        if len(ask):
            low = ask[values(walker, obs[ask]) < threshold]
            standing[low], stopped[low] = True, t + 1
            stop_stone[low] = told_stone(env, low, told_ahead)
        if not alive.any():
            break
    return {"returns": ret.tolist(), "lengths": length.tolist(), "fell": fell.tolist(), "stones": stones.tolist(),
            "last_arrival": last.tolist(), "stopped_at": stopped.tolist()}
