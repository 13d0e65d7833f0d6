"""Batched humanoid stepping stones: N simulators as arrays, physics in MuJoCo's C thread pool.

:class:`~chunkrl.envs.humanoid_stones.physics.BatchPhysics` steps every env in one
``mujoco.rollout`` call on native threads and hands back states and sensor readings as
arrays; observations and rewards are then computed for all envs at once by the
vectorised task (``task.py``), the same code the single env runs with N = 1. The class is
an SB3 ``VecEnv`` (auto-reset, ``terminal_observation`` in ``info``), so PPO and the
learners use it unchanged. ``benchmarks/humanoid_vec_env.py`` measures it against bare
physics on the same threads.
"""

from __future__ import annotations

import time

import gymnasium as gym
import mujoco
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from chunkrl.envs.humanoid_stones.env import BODY_DEFAULT, HumanoidStonesEnv, body_xml, load_model, step_outputs
from chunkrl.envs.humanoid_stones.landing import LandingBonus, LandingBonusConfig
from chunkrl.envs.humanoid_stones.physics import BatchPhysics
from chunkrl.envs.humanoid_stones.stones import MAX_LEVEL, N_SLOTS, check_cell_probs, tilt_caps
from chunkrl.envs.humanoid_stones.task import TERMS, StonesTask
from chunkrl.envs.humanoid_stones.visited import VisitedStarts, VisitedStartsConfig


def _infos(columns: list[list[float]], stones: list[int]) -> list[dict]:
    """Per env {"reward_terms": {term: value} in TERMS order, "stones_reached": k} from the terms'
    columns. Written out, not ``dict(zip(TERMS, row))``: ~40 % less time, which is ~1 % of a
    100-env step (benchmarks/humanoid_vec_env.py, session 28)."""
    return [{"reward_terms": {"progress": p, "energy": e, "step_bonus": b, "target_bonus": t, "speed": v, "tall": h,
                              "posture": o, "joints": j}, "stones_reached": k}
            for p, e, b, t, v, h, o, j, k in zip(*columns, stones, strict=True)]


assert TERMS == ("progress", "energy", "step_bonus", "target_bonus", "speed", "tall", "posture", "joints"), \
    "_infos writes the terms out in TERMS order"


class HumanoidStonesVecEnv(VecEnv):
    def __init__(self, num_envs: int, seed: int = 0, curriculum_level: int = 0, threads: int = 2,
                 stall_steps: int | None = None, n_slots: int = N_SLOTS, observe_behind: bool = False,
                 visited: VisitedStartsConfig | None = None, termination: str = "allsteps",
                 body: str = BODY_DEFAULT, step_point: str = "com", speed_penalty: str = "3d",
                 start: str = "running", landing: LandingBonusConfig | None = None, tilt_level: int = MAX_LEVEL,
                 end_stones: tuple[int, int] | None = None, advance: str = "later"):
        if num_envs < 1 or threads < 1:
            raise ValueError("num_envs and threads must be >= 1")
        self.body = body
        self.model = load_model(body_xml(body), n_slots)  # n_slots: stone bodies (stones.py, "Stone slots")
        self.physics = BatchPhysics(self.model, num_envs, threads)
        self._scratch = mujoco.MjData(self.model)  # resets are built here, then loaded into a row
        self.task = StonesTask(self.model, num_envs, curriculum_level, stall_steps, observe_behind, termination,
                               step_point, speed_penalty, start, end_stones, advance)
        spaces = HumanoidStonesEnv(model=self.model, observe_behind=observe_behind, body=body, advance=advance)
        super().__init__(num_envs, spaces.observation_space, spaces.action_space)
        self._actions = np.zeros((num_envs, self.model.nu))
        self._next_seed = [seed + i * 1_000_003 for i in range(num_envs)]
        self._rngs: list[np.random.Generator | None] = [None] * num_envs
        self.physics_seconds = 0.0
        """Wall time spent inside the physics rollout (the rest of step() is Python)."""
        self.visited = VisitedStarts(visited, seed) if visited is not None and visited.share > 0 else None
        """Training aid (visited.py): a share of the resets start where earlier episodes had got to."""
        self.landing = LandingBonus(landing) if landing is not None and landing.bonus > 0 else None
        """Training aid (landing.py): a bonus for landing well onto a big step up, added to the reward."""
        if caps := tilt_caps(tilt_level):  # training aid (PPOExpertConfig.tilt_level): the tilts held lower
            self.task.layout_options = {"caps": caps}
        self.alarm_ends = 0
        """Layouts ended mid-episode by :meth:`end_layout` since the env was made (a training aid's count)."""
        self.alarm_outcomes = [0, 0, 0]
        """Of those, since the env was made: episodes over, how many reached the time limit, steps stood in all
        from the end to the episode's (how the stop is learned, per roll-out)."""
        self._ended_at = np.full(num_envs, -1)  # the step of each row's end_layout, -1: none this episode

    def _reset_one(self, i: int) -> None:
        self._ended_at[i] = -1
        # Same seeding as HumanoidStonesEnv.reset(seed=...): gymnasium's np_random.
        self._rngs[i], _ = gym.utils.seeding.np_random(self._next_seed[i])
        self._next_seed[i] += 1
        if self.visited is not None and self.visited.maybe_restore(self.physics, self.task, i):
            return
        self.task.reset_one(i, self._scratch, self._rngs[i])
        self.physics.load(i, self._scratch)

    def reset(self) -> np.ndarray:
        for i in range(self.num_envs):
            self._reset_one(i)
        return self.task.observe(self.physics)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.clip(np.asarray(actions, np.float64).reshape(self.num_envs, -1), -1.0, 1.0)

    def step_wait(self):
        t0 = time.perf_counter()
        track = self.visited is not None or self.landing is not None
        target = self.task.target.copy() if track else None  # arrivals, for visited starts and the landing bonus
        self.physics.step(self._actions)
        self.physics_seconds += time.perf_counter() - t0  # read by benchmarks/humanoid_vec_env.py
        self.task.steps += 1
        obs, reward, terms, fell, truncated, finite = step_outputs(self.task, self.physics, self._actions)
        dones = fell | truncated
        arrived = np.flatnonzero((self.task.target != target) & ~dones) if track else None
        if self.visited is not None:  # after step_outputs: the stone slots already moved for the new target
            self.visited.offer(self.physics, self.task, arrived)
        infos = _infos(terms.T.tolist(), self.task.stones_reached().tolist())
        if self.landing is not None and len(arrived):  # before the resets: the rows still hold the landings
            bonus = self.landing(self.task, self.physics, arrived, target[arrived])
            reward[arrived] += bonus
            for i in np.flatnonzero(bonus):
                infos[arrived[i]]["landing_bonus"] = float(bonus[i])
        if self.visited is not None and dones.any():  # failed climbs kept before the rows reset
            self.visited.resolve(np.flatnonzero(dones), fell[dones])
        for i in np.flatnonzero(dones):
            infos[i]["terminal_observation"] = obs[i].copy()
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not fell[i])
            if self._ended_at[i] >= 0:  # an episode ended mid-walk is over: how long it stood after the end
                self.alarm_outcomes[0] += 1
                self.alarm_outcomes[1] += infos[i]["TimeLimit.truncated"]
                self.alarm_outcomes[2] += int(self.task.steps[i] - self._ended_at[i])
            self._reset_one(i)
        if dones.any():  # first observations of the new episodes, for the reset rows only
            rows = np.flatnonzero(dones)
            obs[rows] = self.task.observe(self.physics, rows)
        return obs, reward.astype(np.float32), dones, infos

    def end_layout(self, rows, ahead: int = 0) -> np.ndarray:
        """End rows ``rows``'s layouts at the stone each stands on (``ahead`` 0) or at its target (1), as
        ``stop_walk(ended=True, told_ahead=ahead)`` tells a walk (``StonesTask.end_layout``) -> their observations
        from now on, (len(rows), obs_dim), for the action the rows take next."""
        if ahead not in (0, 1):
            raise ValueError(f"ahead must be 0 (the stone stood on) or 1 (the target), got {ahead}")
        rows = np.asarray(rows, np.int64)
        self.task.end_layout(self.physics, rows, self.task.target[rows] - 1 + ahead)
        self.alarm_ends += len(rows)
        self._ended_at[rows] = self.task.steps[rows]
        return self.task.observe(self.physics, rows)

    def close(self) -> None:
        self.physics.close()

    # ---- VecEnv plumbing -------------------------------------------------------------------
    def _targets(self, indices):
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)

    def get_attr(self, attr_name, indices=None):
        if attr_name == "render_mode":  # asked by VecEnv.__init__; render with the single env (render.py)
            return [None] * len(self._targets(indices))
        if attr_name == "curriculum_level":
            return [int(self.task.level[i]) for i in self._targets(indices)]
        if attr_name == "cell_outcomes":  # shared by all envs: (stones reached, falls) per (yaw, pitch) cell
            shared = (self.task.cell_reached.copy(), self.task.cell_failed.copy())
            return [shared] * len(self._targets(indices))
        if attr_name == "visited_counts":  # shared: (snapshots offered, resets restored), visited.py
            v = self.visited
            return [(v.offered, v.restored) if v is not None else (0, 0)] * len(self._targets(indices))
        if attr_name == "alarm_ends":  # shared: layouts ended mid-episode (end_layout), and how those episodes ended
            return [(self.alarm_ends, *self.alarm_outcomes)] * len(self._targets(indices))
        if attr_name == "landing_counts":  # shared: (big-step-up arrivals paid, bonus paid), landing.py
            v = self.landing
            return [(v.climbs, v.paid) if v is not None else (0, 0.0)] * len(self._targets(indices))
        raise AttributeError(f"HumanoidStonesVecEnv has no per-env attribute {attr_name!r}")

    def set_attr(self, attr_name, value, indices=None):
        if attr_name == "curriculum_level":
            self.task.level[self._targets(indices)] = int(value)
        elif attr_name == "cell_probs":  # adaptive sampling (curriculum.py), for every env's next layouts
            if indices is not None:
                raise ValueError("cell_probs is shared by all envs of the batch")
            self.task.cell_probs = None if value is None else check_cell_probs(value)
        else:
            raise AttributeError(f"cannot set {attr_name!r} on HumanoidStonesVecEnv")

    def env_method(self, method_name, *args, indices=None, **kwargs):
        raise AttributeError("HumanoidStonesVecEnv has no per-env methods")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._targets(indices)]

    def seed(self, seed=None):
        if seed is not None:
            self._next_seed = [seed + i * 1_000_003 for i in range(self.num_envs)]
        return [None] * self.num_envs

    def seed_rows(self, seeds) -> None:
        """Row i's next reset uses ``seeds[i]`` (then ``seeds[i] + 1``, ..): episode i of ``chunkrl evaluate --seed S``
        has the layout of row i after ``seed_rows(range(S, S + n))`` and a reset."""
        seeds = [int(s) for s in seeds]
        if len(seeds) != self.num_envs:
            raise ValueError(f"seed_rows needs {self.num_envs} seeds, got {len(seeds)}")
        self._next_seed = seeds

    def get_images(self):
        return [None] * self.num_envs
