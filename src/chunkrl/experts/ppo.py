"""Expert training with Stable-Baselines3 PPO (thesis §3.1, §6.1): checkpoints and resume.

A run directory holds ``model.zip`` (the latest checkpoint, written atomically), the
resolved ``config.json`` with the git commit, ``train_log.jsonl`` (appended across
resumes), and at the end ``actor.safetensors``/``critic.safetensors`` (V_o) and
``reference.json`` (expert and reference-policy returns used for normalisation).
"""

from __future__ import annotations

import json
import os
import time
import warnings
from collections import deque
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from chunkrl.envs import make_env
from chunkrl.envs.humanoid_stones.stones import GRID, MAX_LEVEL, tilt_caps
from chunkrl.errors import ChunkRLError
from chunkrl.rundir import prepare_out, record_change, write_config


@dataclass(frozen=True)
class PPOExpertConfig:
    """PPO hyper-parameters for one task's expert (SB3 names)."""

    task: str
    hidden: tuple[int, ...]
    """Hidden widths of actor and critic (thesis §6.1: pendulum 128-128-64, pointmass 256x3)."""
    total_timesteps: int
    actor: str = "mlp"
    """"mlp": SB3's MlpPolicy, ReLU, unbounded Gaussian mean. "allsteps": ALLSTEPS's actor
    (softsign on the first three hidden layers, ReLU on the rest, tanh-bounded mean) beside
    a ReLU critic; see :mod:`chunkrl.experts.allsteps_policy`."""
    n_envs: int = 4
    n_steps: int = 1024
    batch_size: int = 64
    n_epochs: int = 10
    """PPO epochs per update (ALLSTEPS: 10). A resume may change it (``--n-epochs``). Why the
    walk went to 5 at 80.4M steps (session 12): on a CPU without bf16 (AMD EPYC, AVX2, 2 cores) an
    update of 10 epochs took 32-40 s against a 6 s roll-out; one update of that run's
    80.2M checkpoint, full-batch approx. KL / clip fraction after each epoch: 0.0074 / 0.10,
    0.0106, 0.0115, 0.0175 / 0.27 at epoch 4, then 0.016, 0.014, 0.020, 0.016, 0.020, 0.020 / 0.30:
    the clip holds the policy from epoch ~4, and epochs 5-10 cost half the update."""
    gamma: float = 0.99
    gae_lambda: float = 0.95
    learning_rate: float = 3e-4
    lr_decay: bool = False
    """Decay the learning rate linearly to 0 over total_timesteps (stabilises the final policy)."""
    lr_decay_per_update: float | None = None
    """ALLSTEPS schedule instead: lr x this factor per PPO update, floored at lr_min."""
    lr_min: float = 0.0
    adam_eps: float = 1e-8
    curriculum: bool = False
    """Humanoid: start at level 0, step up when the mean training return exceeds curriculum_threshold."""
    curriculum_threshold: float = 1000.0
    """ALLSTEPS's 1000; the humanoid preset 2500 (session 18: a walk held at level 2 from 126.6M
    took its deterministic level-2 fall rate from 0.95 to 0.1 in 5.4M steps, its training return
    1270 -> 2400; README, session 18)."""
    stall_steps: int | None = None
    """Humanoid training only: end an episode (as a fall, no bootstrap) after this many steps
    without a new stone. 300 steps was too weak a push off the standing optimum: at gamma 0.99
    the lost tail is worth 0.99^300 x 2/(1-0.99) ~ 10 from the first step; 120 steps (2 s,
    a slow 0.4 m/s walk to the next stone) costs a stander ~60 of its ~200."""
    curriculum_min_stones: float = 5.0
    """...and when the mean number of stones reached per training episode is at least this.
    Return alone is met by standing still (tall bonus 2 x 1000 steps): our first humanoid run
    climbed to level 5 in 3.7M steps while reaching 0 stones."""
    curriculum_floor: int = 0
    """The lowest level the curriculum trains at (a resume may raise it, ``--curriculum-floor``).
    Why: with ``adaptive_sampling`` the stones follow the policy's success (~85 % of its best
    cell's), so the training return stays near ~700 and never meets ``curriculum_threshold``:
    the walk stayed at level 3 from 47.5M to 81.6M steps, its r and tilts (+-12 deg) short of the
    level-5 ranges (+-20 deg) it is judged at, while adaptive sampling already draws yaw and
    pitch from their full ranges. The floor trains r and tilts where the expert is judged."""
    curriculum_ceiling: int = MAX_LEVEL
    """The highest level the curriculum trains at; a resume may lower it (``--curriculum-ceiling``)
    and the envs train at min(level, ceiling) from the first roll-out on. With the floor it holds a
    run at one level: a walk can master an easy level before ``curriculum_threshold`` moves it
    on. Why (session 18): the curriculum stepped up at a training return of 1000 (~300 steps of
    tall bonus), long before the walk was robust, and from 81.6M the floor held it at level 5, where
    it falls within ~4 drawn stones; at 126.6M it fell in 55 % of 1000-step level-1 episodes
    (yaw, pitch, tilts within one bin of flat) and never at level 0."""
    curriculum_reset: int | None = None
    """Resumed humanoid runs only: set the curriculum level to this once, at the resume that changes it
    (``--reset-level``), then the curriculum goes on from there (clamped to floor..ceiling as any level is). Why: a fork
    that changes the task (session 57's paper target rule) starts over at an easy level, and before this field its
    level was set by editing curriculum.json by hand, which config.json's "changed" did not record."""
    normalize_reward: bool = False
    """Train on rewards divided by the running std of the discounted return (SB3 VecNormalize,
    no observation normalisation). The critic then learns V / scale; ``value_scale.json`` holds
    the final scale and load_expert multiplies V_o back to return units (Eq. 5.1 needs them)."""
    update_threads: int = 1
    """torch threads during the PPO update (collection always uses 1). Humanoid 5 x 256 nets,
    minibatch 1024: 34.2 ms per step on one thread, 20.8 ms on two (this machine, idle)."""
    bf16_trunks: bool = False
    """actor="allsteps" only: actor and critic trunks in bfloat16 autocast (see AllstepsExtractor.bf16)."""
    fused_adam: bool = False
    """Adam's single fused CPU kernel instead of its per-parameter loop (same maths: 1.5e-8 apart
    after 40 steps from the humanoid checkpoint's moments). Humanoid, SB3's update, minibatch 1000,
    2 threads, alternating 6 x 1 epoch each: 15.3 -> 13.7 ms per minibatch (median)."""
    clip_range: float = 0.2
    target_kl: float | None = None
    """SB3's early stop of an update's epochs once a minibatch's approx. KL to the roll-out
    policy exceeds 1.5 x this (None: all n_epochs). Humanoid at 44.1M steps (action std 0.092),
    one update's mean KL by epoch: 0.023, 0.028, 0.032, 0.035, 0.039, ... 0.045 at epoch 10, clip
    fraction 0.31 -> 0.49: the policy moves mostly in epoch 1, and epochs 2-10 cost 60 % of the
    wall time."""
    ent_coef: float = 0.0
    mirror_coef: float = 0.0
    """Weight of the mirror-symmetry loss on the mean action (experts/mirror_ppo.py; Yu et al.
    2018 used 4); 0: SB3's PPO. Needs the task's mirror maps (envs/mirror.py)."""
    mirror_fraction: float = 1.0
    """Share of each minibatch the mirror loss is evaluated on (its first rows: the minibatch is a
    random draw, so the loss stays unbiased, with more variance). Why: the mirrored actor pass is
    the update's largest extra cost. Humanoid actor and critic 5 x 256, minibatch 1000, forward +
    backward on 2 threads of an AMD EPYC (AVX2, float32), session 12: 79.6 ms with the loss on
    the whole minibatch, 60.5 ms on a quarter, 51.6 ms without it. The walk's update per 40k
    steps on that CPU: 32-40 s (10 epochs, whole minibatch), 12.7 s from 81.0M (5 epochs, a
    quarter), beside a ~5.6 s roll-out: ~0.95k -> ~2.1k env steps/s."""
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    use_sde: bool = False
    sde_sample_freq: int = -1
    log_std_init: float = 0.0
    action_std_reset: float | None = None
    """Resumed runs only: set every action dimension's std to this once, at the resume that
    changes it (``--reset-action-std``). Why: PPO without an entropy bonus shrinks the walk's std
    to 0.036-0.078 by 126M steps (from 0.22), too little to find a new motion such as a 0.45 m
    step up (session 16: 1% of those stones passed, unchanged over 5M steps of drawing them most).
    A reset to 0.12 did not find it either in 5.8M more steps (level 5: 714.5 +- 15.2, 100 episodes)."""
    seed: int = 0
    checkpoint_every: int = 20_000
    """Environment steps between atomic checkpoints."""
    eval_episodes: int = 100
    """Episodes for the final expert and reference-policy evaluation (reference.json)."""
    progress_eval_every: int = 0
    """Environment steps between deterministic progress evaluations during training, appended
    to ``eval_log.jsonl`` (0: none). The training return is of the noisy policy at the current
    curriculum level; this is the deterministic policy on fixed seeds (paired over time), at
    the current level and the hardest, the numbers an expert is judged by."""
    progress_eval_episodes: int = 10
    progress_eval_levels: tuple[int, ...] = ()
    """Curriculum levels evaluated besides the current one and the hardest."""
    adaptive_sampling: bool = False
    """Humanoid: each stone's (yaw, pitch) cell from the adaptive distribution over the full
    grid (envs/humanoid_stones/curriculum.py), r and the tilts from the curriculum level."""
    adaptive_target: float = 0.85
    adaptive_sharpness: float = 10.0
    adaptive_decay: float = 0.9
    adaptive_normalise: bool = False
    """Adaptive sampling scores a cell by its success over the best cell's (curriculum.py, why);
    False, the success itself, is what runs configured before this field meant (the humanoid
    preset sets True)."""
    observe_behind: bool = False
    """Humanoid: observe the stone behind the target too (65 values, task.py OBS_DIM_BEHIND). A
    resumed 60-value run switched on gets its first layers widened by zero columns
    (``widen_observation``), so it acts as before until it learns to use them."""

    visited_starts: float = 0.0
    """Humanoid: the share of episode resets that restore a state an earlier episode reached with
    ``visited_min_target`` stones or more behind it (envs/humanoid_stones/visited.py, why: the walk's
    hazard per stone grows with the drawn stones behind it, the states training sees least)."""
    visited_min_target: int = 5
    visited_failed_climbs: bool = False
    """Humanoid, with ``visited_starts``: restore only states one stone before a big step up that the
    training walk then failed (visited.py ``VisitedStartsConfig.failed_climbs``, why there)."""
    climb_mix: float = 0.0
    """Humanoid: the share of stones (after the flat start) whose pitch comes from the bins steeper
    up than the curriculum level reaches (envs/humanoid_stones/curriculum.py ``climb_mix_probs``,
    why); the rest are drawn as the level draws them. 0: the level's own stones."""
    climb_reach: int = 0
    """How many pitch bins beyond the level the climbs come from (0: all, up to +40 deg)."""
    termination: str = "allsteps"
    """Humanoid: the points the "tall" fall rule measures height on (task.py TERMINATIONS).
    A config.json without the field was written before session 23 and trained on "frames"
    (``read_run_config`` reads it so)."""
    body: str = "allsteps"
    """Humanoid: the body trained (envs/humanoid_stones/env.py BODIES). A config.json without the
    field was written before session 24 and trained the "v1" body (``read_run_config`` reads it so)."""
    step_point: str = "com"
    """Humanoid: the point of each foot the step bonus measures (task.py STEP_POINTS). A config.json
    without the field was written before session 25 and trained on "ankle" (``read_run_config``)."""
    speed_penalty: str = "3d"
    """Humanoid: what the speed penalty measures (task.py SPEED_PENALTIES); before session 25: "horizontal"."""
    start: str = "running"
    """Humanoid: how resets pose the body (task.py STARTS); before session 25: "rest"."""
    advance: str = "later"
    """Humanoid: when the target stone advances (task.py ADVANCES): "later", 2 steps of unbroken contact (every run
    before session 57, so a config.json without the field reads it), or "paper", 30 steps with a foot on it."""
    landing_bonus: float = 0.0
    """Humanoid, training only: reward for landing the leading ankle well onto a step up of more
    than 0.3 m, ramped from the back edge to -0.10 m (envs/humanoid_stones/landing.py, why);
    0: off. Evaluations never pay it."""
    tilt_level: int = MAX_LEVEL
    """Humanoid, training only: the highest curriculum level the stones' x and y tilts are drawn
    at (``stones.make_layout`` ``caps``); yaw, pitch and r keep the row's level. MAX_LEVEL: no cap.
    Why (session 38's decomposition of the 412.8M walk, deterministic, ``scripts/stone_hazard.py``,
    per drawn stone): at level 5 the heights alone fail 0.019, the tilts alone 0.0008, both 0.074,
    and 59 % of the falls come on the stone after a step up of more than 0.3 m. The tilts multiply
    the heights' hazard ~4x, so the full grid trains the climbs mostly where they fail for both
    reasons at once; with the tilts held lower the climbs are trained where they can pass, and
    the tilts raised again after. Session 39 (446.2M -> 457.8M at tilt level 3): on its own stones
    the ordinary stones' hazard fell 26 %, the stone after a big climb's 5 %; level 5 +36.6 +- 35.0
    paired over 300 episodes. Session 40 (457.8M -> 470.8M at tilt level 4): flat on its own
    stones (hazard 0.0599 -> 0.0598), level 5 +12.3 +- 32.7 paired. Session 41's control (the
    same 11.6M steps from 446.2M on the full grid): at tilt level 3 the ordinary stones' hazard
    0.0195 against the fork's 0.0170 (71 and 62 of 3,647), the stone after a big climb's 0.163
    against 0.166; level 5 -47.1 +- 34.6 against the fork. So most of the fork's gain was the
    extra training, not the tilt cap (docs/humanoid-log.md)."""
    end_stones: tuple[int, int] | None = None
    """Humanoid, training only: each layout's last stone drawn uniformly from (low, high), inclusive
    (task.py ``StonesTask.end_stones``, why); None: the task's own 40 stones. Evaluations never end early."""
    alarm_end: float | None = None
    """Humanoid, training only: at an arrival where the critic's V_o (of the observation after it) is below this,
    the row's layout ends at the stone arrived on, or ``alarm_end_ahead`` 1: at the new target
    (``HumanoidStonesVecEnv.end_layout``), as ``stop_walk(ended=True, told_ahead=)`` tells a walk at its alarm;
    None: off. Why (session 56): a walk trained on layouts that end stops on a last stone it has seen coming from
    ordinary arrivals (level 2, 11 of 20, session 55), and also when told at an arrival (10 of 20), but not at
    level 5 from the alarm's hard arrivals, which ``end_stones`` layouts rarely end on."""
    alarm_end_ahead: int = 0
    """With ``alarm_end``: 0, the layout ends on the stone arrived on; 1, on the next (one stride to plan the stop)."""
    alarm_end_share: float = 1.0
    """With ``alarm_end``: the share of the alarms that end their layout (the others walk on), drawn per alarm."""
    alarm_critic: str | None = None
    """With ``alarm_end``: an SB3 .zip whose critic's V_o decides the alarms (None: the trained model's own). A frozen
    critic keeps the alarm where an evaluation puts it (``stop_walk``: the walker's, e.g. the shipped expert's); the
    trained critic would move it as the stop is learned (the value of an arrival that ends rises, so it ends less)."""

    def __post_init__(self):
        if self.actor not in ("mlp", "allsteps"):
            raise ValueError(f"actor must be 'mlp' or 'allsteps', got {self.actor!r}")
        if self.bf16_trunks and self.actor != "allsteps":
            raise ValueError("bf16_trunks needs actor='allsteps'")
        if self.total_timesteps < 1 or self.n_envs < 1 or self.checkpoint_every < 1:
            raise ValueError("total_timesteps, n_envs and checkpoint_every must be >= 1")
        if self.progress_eval_every < 0 or self.progress_eval_episodes < 1:
            raise ValueError("progress_eval_every must be >= 0 and progress_eval_episodes >= 1")
        if self.adaptive_sampling and not self.curriculum:
            raise ValueError("adaptive_sampling needs the humanoid's curriculum (curriculum=True)")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        if not 0 <= self.gae_lambda <= 1:
            raise ValueError(f"gae_lambda must be in [0, 1], got {self.gae_lambda}")
        if not self.ent_coef >= 0:
            raise ValueError(f"ent_coef must be >= 0, got {self.ent_coef}")
        if not self.mirror_coef >= 0:
            raise ValueError(f"mirror_coef must be >= 0, got {self.mirror_coef}")
        if self.mirror_coef > 0 and self.task not in ("humanoid", "pendulum"):
            raise ValueError(f"mirror_coef needs a task with mirror maps (humanoid, pendulum), not {self.task!r}")
        if self.mirror_coef > 0 and self.use_sde:
            raise ValueError("mirror_coef needs use_sde=False (the loss is on a plain Gaussian's mean)")
        if not 0 <= self.curriculum_floor <= MAX_LEVEL:
            raise ValueError(f"curriculum_floor must be in 0..{MAX_LEVEL}, got {self.curriculum_floor}")
        if self.curriculum_floor and not self.curriculum:
            raise ValueError("curriculum_floor needs the humanoid's curriculum (curriculum=True)")
        if not self.curriculum_floor <= self.curriculum_ceiling <= MAX_LEVEL:
            raise ValueError(f"curriculum_ceiling must be in curriculum_floor..{MAX_LEVEL} "
                             f"({self.curriculum_floor}..{MAX_LEVEL}), got {self.curriculum_ceiling}")
        if self.curriculum_ceiling != MAX_LEVEL and not self.curriculum:
            raise ValueError("curriculum_ceiling needs the humanoid's curriculum (curriculum=True)")
        if not self.curriculum_threshold > 0:
            raise ValueError(f"curriculum_threshold must be > 0, got {self.curriculum_threshold}")
        if self.curriculum_reset is not None:
            if not self.curriculum:
                raise ValueError("curriculum_reset needs the humanoid's curriculum (curriculum=True)")
            # not against floor..ceiling: the saved value stays in config.json, and a later resume may move them
            if not 0 <= self.curriculum_reset <= MAX_LEVEL:
                raise ValueError(f"curriculum_reset must be in 0..{MAX_LEVEL}, got {self.curriculum_reset}")
        if not 0 < self.mirror_fraction <= 1:
            raise ValueError(f"mirror_fraction must be in (0, 1], got {self.mirror_fraction}")
        if not (self.learning_rate > 0 and 0 <= self.lr_min <= self.learning_rate):
            raise ValueError(f"need learning_rate > 0 and 0 <= lr_min <= learning_rate, got {self.learning_rate}, "
                             f"{self.lr_min}")
        if self.action_std_reset is not None and not (self.action_std_reset > 0 and not self.use_sde):
            raise ValueError(f"action_std_reset must be > 0 and needs use_sde=False, got {self.action_std_reset}")
        if self.observe_behind and self.task != "humanoid":
            raise ValueError(f"observe_behind is a humanoid setting, not {self.task!r}'s")
        self.sampling_config()  # validates the adaptive settings
        if self.visited_starts and self.task != "humanoid":
            raise ValueError(f"visited_starts is a humanoid setting, not {self.task!r}'s")
        self.visited_config()  # validates the visited-start settings
        if self.visited_failed_climbs and not self.visited_starts:
            raise ValueError("visited_failed_climbs selects visited starts: it needs visited_starts > 0")
        if tilt_caps(self.tilt_level) and not (self.task == "humanoid" and self.curriculum):
            raise ValueError("tilt_level needs the humanoid's curriculum (curriculum=True)")
        if self.landing_bonus and self.task != "humanoid":
            raise ValueError(f"landing_bonus is a humanoid setting, not {self.task!r}'s")
        self.landing_config()  # validates the landing bonus
        if self.end_stones is not None:
            from chunkrl.envs.humanoid_stones.task import check_end_stones

            if self.task != "humanoid":
                raise ValueError(f"end_stones is a humanoid setting, not {self.task!r}'s")
            check_end_stones(self.end_stones)
        if self.alarm_end is not None and self.task != "humanoid":
            raise ValueError(f"alarm_end is a humanoid setting, not {self.task!r}'s")
        if self.alarm_end_ahead not in (0, 1):
            raise ValueError(f"alarm_end_ahead must be 0 or 1, got {self.alarm_end_ahead}")
        if not 0.0 < self.alarm_end_share <= 1.0:
            raise ValueError(f"alarm_end_share must be in (0, 1], got {self.alarm_end_share}")
        if self.alarm_critic is not None and self.alarm_end is None:
            raise ValueError("alarm_critic decides alarm_end's alarms: it needs alarm_end")
        if not 0.0 <= self.climb_mix < 1.0:
            raise ValueError(f"climb_mix must be in [0, 1), got {self.climb_mix}")
        if self.climb_mix and not self.curriculum:
            raise ValueError("climb_mix needs the humanoid's curriculum (curriculum=True)")
        if self.climb_reach < 0:
            raise ValueError(f"climb_reach must be >= 0, got {self.climb_reach}")
        if self.climb_mix and self.adaptive_sampling:
            raise ValueError("climb_mix and adaptive_sampling both set the stones' (yaw, pitch) cells; choose one")
        from chunkrl.envs.humanoid_stones.task import TERMINATIONS

        if self.termination not in TERMINATIONS:
            raise ValueError(f"termination must be one of {TERMINATIONS}, got {self.termination!r}")
        from chunkrl.envs.humanoid_stones.env import BODIES

        if self.body not in BODIES:
            raise ValueError(f"body must be one of {tuple(BODIES)}, got {self.body!r}")
        if self.task != "humanoid" and self.body != "allsteps":
            raise ValueError(f"body is a humanoid setting, not {self.task!r}'s")
        from chunkrl.envs.humanoid_stones.task import ADVANCES, SPEED_PENALTIES, STARTS, STEP_POINTS

        for name, value, allowed, default in (("step_point", self.step_point, STEP_POINTS, "com"),
                                              ("speed_penalty", self.speed_penalty, SPEED_PENALTIES, "3d"),
                                              ("start", self.start, STARTS, "running"),
                                              ("advance", self.advance, ADVANCES, "later")):
            if value not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
            if self.task != "humanoid" and value != default:
                raise ValueError(f"{name} is a humanoid setting, not {self.task!r}'s")

    def env_kwargs(self) -> dict:
        """The task env's settings this run trains and evaluates with (make_env's kwargs)."""
        if self.task != "humanoid":
            return {}
        return {"termination": self.termination, "body": self.body, "step_point": self.step_point,
                "speed_penalty": self.speed_penalty, "start": self.start,
                **({"observe_behind": True} if self.observe_behind else {}),
                **({"advance": self.advance} if self.advance != "later" else {})}

    def sampling_config(self):
        from chunkrl.envs.humanoid_stones.curriculum import AdaptiveSamplingConfig

        return AdaptiveSamplingConfig(self.adaptive_target, self.adaptive_sharpness, self.adaptive_decay,
                                      self.adaptive_normalise)

    def visited_config(self):
        from chunkrl.envs.humanoid_stones.visited import VisitedStartsConfig

        return VisitedStartsConfig(self.visited_starts, self.visited_min_target,
                                   failed_climbs=self.visited_failed_climbs)

    def landing_config(self):
        from chunkrl.envs.humanoid_stones.landing import LandingBonusConfig

        return LandingBonusConfig(self.landing_bonus)


# Pendulum: rl-zoo3's tuned PPO settings (gamma 0.9, gSDE), thesis network 128-128-64 ReLU.
# PointMass: thesis network 256x3 ReLU.
PRESETS: dict[str, PPOExpertConfig] = {
    "pendulum": PPOExpertConfig(
        task="pendulum", hidden=(128, 128, 64), n_envs=4, n_steps=1024,
        batch_size=64, gamma=0.9, gae_lambda=0.95, learning_rate=1e-3, lr_decay=True, use_sde=True,
        sde_sample_freq=4, total_timesteps=300_000),
    # ALLSTEPS's PPO (allsteps.md): 5 x 256, 10 epochs, minibatch 1024, clip 0.2, gamma 0.99,
    # lambda 0.95, lr 3e-4 x0.99 per update down to 3e-5, Adam eps 1e-5, grad clip 2, no entropy
    # bonus, value coefficient 1, log-std -1.5, and its batch: 100 envs x 400 steps = 40k per
    # update. (Session 2 ran 16 x 512 = 8k per update, lr decay rescaled per step: 5x more
    # policy updates per sample, each allowed to move up to the clip range; the action std fell
    # 0.22 -> 0.14 in 3.3M steps and 0.08 by 15M, and the return plateaued at ~610 from 12M to
    # 16M steps, crouch-walking 3 stones: training/humanoid-expert.) Actor as ALLSTEPS's
    # (softsign/ReLU trunk, tanh-bounded mean). Budget 60M steps as in the ALLSTEPS logs.
    "humanoid": PPOExpertConfig(
        task="humanoid", hidden=(256,) * 5, actor="allsteps", total_timesteps=60_000_000, n_envs=100,
        # 40 minibatches of 1000 (ALLSTEPS: 40000 // 1024 = 39 minibatches of 1025; SB3 would
        # add a 40th of 64 samples after 39 of 1024, a full, noisy Adam step).
        n_steps=400, batch_size=1000, n_epochs=10, gamma=0.99, gae_lambda=0.95, learning_rate=3e-4,
        lr_decay_per_update=0.99, lr_min=3e-5,
        adam_eps=1e-5, max_grad_norm=2.0, ent_coef=0.0, vf_coef=1.0,
        log_std_init=-1.5, curriculum=True, stall_steps=120, checkpoint_every=200_000, eval_episodes=20,
        progress_eval_every=2_000_000, adaptive_normalise=True,
        # step up once a level is nearly mastered, not at ALLSTEPS's 1000 (curriculum_ceiling, why)
        curriculum_threshold=2500.0,
        update_threads=2, bf16_trunks=True, fused_adam=True),
    "pointmass": PPOExpertConfig(
        task="pointmass", hidden=(256, 256, 256), total_timesteps=2_000_000, n_envs=8, n_steps=1024,
        batch_size=512, gamma=0.995, gae_lambda=0.95, learning_rate=3e-4, lr_decay=True, log_std_init=-1.0),
}


def preset(task: str) -> PPOExpertConfig:
    if task not in PRESETS:
        raise ChunkRLError(f"no PPO expert preset for task {task!r}; known: {', '.join(sorted(PRESETS))}")
    return PRESETS[task]


class PerUpdateDecay:
    """lr_u = max(lr0 * factor^u, lr_min), u = PPO updates done (from SB3's progress_remaining)."""

    def __init__(self, lr0: float, factor: float, lr_min: float, total_timesteps: int, steps_per_update: int):
        self.lr0, self.factor, self.lr_min = lr0, factor, lr_min
        self.total, self.per_update = total_timesteps, steps_per_update

    def __call__(self, progress_remaining: float) -> float:
        updates = (1.0 - progress_remaining) * self.total / self.per_update
        return max(self.lr0 * self.factor ** updates, self.lr_min)


def _lr(cfg: PPOExpertConfig):
    if cfg.lr_decay_per_update is not None:
        return PerUpdateDecay(cfg.learning_rate, cfg.lr_decay_per_update, cfg.lr_min, cfg.total_timesteps,
                              cfg.n_envs * cfg.n_steps)
    if not cfg.lr_decay:
        return cfg.learning_rate
    from stable_baselines3.common.utils import LinearSchedule

    return LinearSchedule(cfg.learning_rate, 0.0, 1.0)


def _atomic_save(model, path: Path) -> None:
    tmp = path.with_name(path.stem + ".tmp.zip")
    model.save(tmp)
    os.replace(tmp, path)
    from stable_baselines3.common.vec_env import VecNormalize

    if isinstance(model.get_env(), VecNormalize):  # its statistics belong to the checkpoint
        _save_normalizer(model.get_env(), path.parent)


def _save_normalizer(venv, out: Path) -> None:
    """vecnormalize.pkl (to resume) and value_scale.json (V_o = critic x scale)."""
    from chunkrl.nets import atomic_write_json

    tmp = out / "vecnormalize.tmp.pkl"
    venv.save(str(tmp))
    os.replace(tmp, out / "vecnormalize.pkl")
    scale = float(np.sqrt(venv.ret_rms.var + venv.epsilon))
    atomic_write_json(out / "value_scale.json", {"value_scale": scale, "why": "critic trained on rewards / scale"})


class ThreadChooser:
    """Torch threads for each PPO update: ``n`` or 1, whichever ran faster lately.

    Two threads halve the humanoid update on an idle machine (34.2 -> 20.8 ms per
    minibatch) but make it ~7x *slower* (240 ms) while another process holds a core:
    OpenMP's spinning barriers then wait on a descheduled thread (OMP_WAIT_POLICY=PASSIVE
    avoids that but costs 42.7 ms idle). So both settings are timed as training runs: the
    faster one is used, and the other is re-tried every ``explore_every`` updates.

    Each setting's time is the lower median of its last ``window`` updates, so one stalled
    update (the trainer paused for a benchmark, a burst of other work) does not decide:
    with an average (sessions 4-6) a single 64 s update held the run on one thread, 7.2 s
    per update instead of ~5.2 s, for tens of updates after the stall (session 7). A re-timing
    starts its setting's window afresh, so one good re-timing takes it back."""

    def __init__(self, n: int, explore_every: int = 20, window: int = 3):
        self.options = sorted({1, max(1, int(n))})
        self.history: dict[int, deque] = {k: deque(maxlen=window) for k in self.options}
        self.explore_every = explore_every
        self.count, self.current = 0, self.options[-1]

    def seconds(self, k: int) -> float | None:
        h = sorted(self.history[k])
        return h[(len(h) - 1) // 2] if h else None

    def record(self, seconds: float) -> None:
        self.history[self.current].append(seconds)

    def choose(self) -> int:
        self.count += 1
        untried = [k for k in self.options if not self.history[k]]
        if untried:
            self.current = untried[0]
        elif len(self.options) > 1 and self.count % self.explore_every == 0:
            # re-time the slower one afresh: its old times are from a busier machine, and with
            # them kept a lower median of 3 needed two re-timings (40 updates, ~10 min at 2 threads
            # 6.5 s against 1 thread 11.3 s per update, session 18) to take two threads back
            self.current = max(self.options, key=self.seconds)
            self.history[self.current].clear()
        else:
            self.current = min(self.options, key=self.seconds)
        return self.current


PROGRESS_EVAL_SEED = 10_000  # `chunkrl evaluate`'s default: the same episodes (stone layouts) as its reports


def progress_eval(model, cfg: PPOExpertConfig, level: int | None) -> dict:
    """``cfg.progress_eval_episodes`` deterministic episodes of ``model``'s policy in float32
    (the bf16 trunks are for training speed) at curriculum ``level`` (None: the task's env as is)."""
    from chunkrl.evaluation.evaluate import run_episodes
    from chunkrl.runtime.executors import SingleStepExecutor

    env = make_env(cfg.task, **cfg.env_kwargs(), **({} if level is None else {"curriculum_level": level}))
    ext = model.policy.mlp_extractor
    bf16 = bool(getattr(ext, "bf16", False))
    if bf16:
        ext.bf16 = False
    t0 = time.perf_counter()
    try:
        act = SingleStepExecutor(lambda obs: model.predict(obs, deterministic=True)[0])
        s = run_episodes(env, act, cfg.progress_eval_episodes, PROGRESS_EVAL_SEED).summary()
    finally:
        if bf16:
            ext.bf16 = True
        env.close()
    keep = ("mean", "stderr", "std", "episodes", "mean_length", "terminations", "fall_rate", "mean_stones_reached",
            "failures_by_step", "failures_by_last_step", "big_up_landings", "failures_by_side", "falls_by_cause",
            "arrivals_by_foot", "foot_alternation")
    return {"level": level, **{k: s[k] for k in keep if k in s}, "seconds": time.perf_counter() - t0}


def _last_logged_step(path: Path) -> int | None:
    """The step of a JSONL log's last record (None: no log yet)."""
    lines = path.read_text().splitlines() if path.is_file() else []
    return json.loads(lines[-1])["timesteps"] if lines else None


def _make_callback(out: Path, cfg: PPOExpertConfig, start_time: float):
    from stable_baselines3.common.callbacks import BaseCallback

    class Checkpoint(BaseCallback):
        """Append one JSONL line per roll-out; checkpoint atomically every N steps."""

        def __init__(self):
            super().__init__()
            self._last_ckpt = 0
            self._t_rollout = self._t_update = None
            self._update_s = None
            self._threads = ThreadChooser(cfg.update_threads)
            self._last_eval: int | None = None

        def _on_training_start(self):
            self._last_ckpt = self.num_timesteps
            self._last_eval = _last_logged_step(out / "eval_log.jsonl")  # a resumed run goes on from its log

        def _on_rollout_start(self) -> None:
            now = time.perf_counter()
            if self._t_update is not None:
                self._update_s = now - self._t_update  # the PPO update that just ran
                self._threads.record(self._update_s)
            self._t_rollout = now
            if cfg.update_threads > 1:
                torch.set_num_threads(1)  # collection: the physics pool has the cores

        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            now = time.perf_counter()
            buf = self.model.ep_info_buffer
            rec = {
                "timesteps": int(self.num_timesteps),
                "ep_rew_mean": float(np.mean([e["r"] for e in buf])) if buf else None,
                "ep_len_mean": float(np.mean([e["l"] for e in buf])) if buf else None,
                "wall_s": time.time() - start_time,
                "rollout_s": now - self._t_rollout if self._t_rollout is not None else None,
                "previous_update_s": self._update_s,
            }
            if cfg.curriculum:  # after the curriculum callback: the level these episodes will be judged at
                rec["curriculum_level"] = int(self.training_env.get_attr("curriculum_level")[0])
            if cfg.visited_starts:  # cumulative since the env was made: snapshots taken, resets restored
                rec["visited_offered"], rec["visited_restored"] = self.training_env.get_attr("visited_counts")[0]
            if cfg.alarm_end is not None:  # cumulative since the env was made: layouts ended at an alarm; of their
                # episodes, those over, those up to the time limit, and the steps stood after the ends
                ends = self.training_env.get_attr("alarm_ends")[0]
                rec["alarm_ends"], rec["alarm_over"], rec["alarm_to_limit"], rec["alarm_steps_up"] = map(int, ends)
            if cfg.landing_bonus:  # cumulative since the env was made: big-step-up arrivals paid, bonus paid
                rec["landing_climbs"], rec["landing_paid"] = self.training_env.get_attr("landing_counts")[0]
            # cumulative since the env was made, per pitch bin (-40 .. +40 deg): the climbs' progress wherever the
            # stones' cells are sampled unevenly (scripts/pass_rates.py reads it)
            if cfg.climb_mix or cfg.adaptive_sampling:
                passed, failed = (np.asarray(c).reshape(GRID, GRID).sum(0)
                                  for c in self.training_env.get_attr("cell_outcomes")[0])
                rec["pitch_passed"], rec["pitch_failed"] = passed.tolist(), failed.tolist()
            if buf and "stones_reached" in buf[0]:
                rec["stones_mean"] = float(np.mean([e["stones_reached"] for e in buf]))
            rec["update_threads"] = self._threads.choose()
            rec["bf16_trunks"] = bool(getattr(self.model.policy.mlp_extractor, "bf16", False))  # as run
            self._t_update = now
            with open(out / "train_log.jsonl", "a") as f:
                f.write(json.dumps(rec) + "\n")
            if self.num_timesteps - self._last_ckpt >= cfg.checkpoint_every:
                _atomic_save(self.model, out / "model.zip")
                self._last_ckpt = self.num_timesteps
            if cfg.progress_eval_every and (self._last_eval is None
                                            or self.num_timesteps - self._last_eval >= cfg.progress_eval_every):
                self._progress_eval(rec.get("curriculum_level"))
                self._t_update = time.perf_counter()  # the update's timing leaves the evaluation out
            torch.set_num_threads(rec["update_threads"])

        def _progress_eval(self, level: int | None) -> None:
            torch.set_num_threads(1)
            levels = [None] if level is None else sorted({level, MAX_LEVEL, *cfg.progress_eval_levels})
            rec = {"timesteps": int(self.num_timesteps), "evals": [progress_eval(self.model, cfg, lv) for lv in levels]}
            with open(out / "eval_log.jsonl", "a") as f:
                f.write(json.dumps(rec) + "\n")
            self._last_eval = rec["timesteps"]

    return Checkpoint()


def _curriculum_callback(out: Path, cfg: PPOExpertConfig):
    from stable_baselines3.common.callbacks import BaseCallback

    from chunkrl.envs.humanoid_stones.curriculum import AdaptiveSampler, climb_mix_probs
    from chunkrl.nets import atomic_write_json

    saved = json.loads((out / "curriculum.json").read_text()) if (out / "curriculum.json").is_file() else {}

    class Curriculum(BaseCallback):
        """ALLSTEPS uniform curriculum: level c -> c+1 when the mean training return > threshold;
        with ``adaptive_sampling``, the (yaw, pitch) cell distribution re-estimated every update."""

        def __init__(self):
            super().__init__()
            self.sampler = AdaptiveSampler.from_state(cfg.sampling_config(), saved.get("adaptive")) \
                if cfg.adaptive_sampling else None

        def _on_training_start(self) -> None:
            if self.sampler is not None:
                self.training_env.set_attr("cell_probs", self.sampler.probs())
            elif cfg.climb_mix:
                self._mix_climbs(int(self.training_env.get_attr("curriculum_level")[0]))

        def _mix_climbs(self, level: int) -> None:
            """The level's stones with a share ``climb_mix`` of steeper climbs (for the next layouts)."""
            self.training_env.set_attr("cell_probs", climb_mix_probs(level, cfg.climb_mix, cfg.climb_reach))

        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            buf = self.model.ep_info_buffer
            level = int(self.training_env.get_attr("curriculum_level")[0])
            stones = np.mean([e.get("stones_reached", 0) for e in buf]) if buf else 0.0
            if (len(buf) >= 20 and np.mean([e["r"] for e in buf]) > cfg.curriculum_threshold
                    and stones >= cfg.curriculum_min_stones and level < cfg.curriculum_ceiling):
                level += 1
                self.training_env.set_attr("curriculum_level", level)
                if cfg.climb_mix:
                    self._mix_climbs(level)
                self.model.ep_info_buffer.clear()  # judge the new level on its own episodes
            state = {"level": level, "timesteps": int(self.num_timesteps), "mean_stones_reached": float(stones)}
            if self.sampler is not None:
                probs = self.sampler.update(*self.training_env.get_attr("cell_outcomes")[0])
                self.training_env.set_attr("cell_probs", probs)
                state["adaptive"] = self.sampler.state()
            atomic_write_json(out / "curriculum.json", state)

    return Curriculum()


def _humanoid_vec(venv):
    """The HumanoidStonesVecEnv under SB3's wrappers (VecMonitor, VecNormalize)."""
    from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv

    while not isinstance(venv, HumanoidStonesVecEnv):
        venv = venv.venv
    return venv


def alarm_critic_path(critic: str, run: Path | None) -> Path:
    """Where a run's ``alarm_critic`` lies: ``train_expert`` records it relative to the run directory (so the run
    resumes from any working directory); a run configured before that recorded it as given, relative to the working
    directory it was started from, which is tried when the run-relative path names no file."""
    path = Path(critic)
    if path.is_absolute() or run is None or not (Path(run) / path).is_file():
        return path
    return Path(run) / path


def alarm_end_callback(cfg: PPOExpertConfig, run: Path | None = None):
    """``cfg.alarm_end``: after each step, the rows that arrived on a stone (not yet on their layout's last) with the
    critic's V_o below ``alarm_end`` have their layouts ended (``alarm_end_ahead``), a share ``alarm_end_share`` of
    them, and the observation the rows act on next is the ended one (as ``stop_walk`` hands over: the told view at
    once). ``run``: the run directory ``cfg.alarm_critic`` is relative to (``alarm_critic_path``)."""
    from stable_baselines3.common.callbacks import BaseCallback

    from chunkrl.envs.humanoid_stones.probe import values

    critic = None
    if cfg.alarm_critic is not None:
        from stable_baselines3 import PPO

        path = alarm_critic_path(cfg.alarm_critic, run)
        try:
            critic = PPO.load(path, device="cpu")
        except Exception as exc:
            raise ChunkRLError(f"cannot load alarm_critic {path}: {exc.__class__.__name__}") from None

    class AlarmEnd(BaseCallback):
        def _on_training_start(self) -> None:
            self.env = _humanoid_vec(self.training_env)
            self.critic = self.model if critic is None else critic
            if self.critic.observation_space.shape != self.env.observation_space.shape:
                raise ChunkRLError(f"alarm_critic observes {self.critic.observation_space.shape}, the task "
                                   f"{self.env.observation_space.shape}")
            self.rng = np.random.default_rng([cfg.seed, int(self.num_timesteps)])  # a resume draws anew, seeded
            self.before = self.env.task.target.copy()

        def _on_step(self) -> bool:
            task, dones = self.env.task, np.asarray(self.locals["dones"], bool)
            # a reset row's target went back to 1: not an arrival
            arrived = np.flatnonzero((task.target != self.before) & ~dones & (task.target < task.last))
            if len(arrived):
                obs = self.locals["new_obs"]  # the array the policy acts on next (SB3 keeps it as _last_obs)
                alarm = values(self.critic, obs[arrived]) < cfg.alarm_end
                low = arrived[alarm & (self.rng.random(len(arrived)) < cfg.alarm_end_share)]
                if len(low):
                    obs[low] = self.env.end_layout(low, cfg.alarm_end_ahead)
            self.before = task.target.copy()
            return True

    return AlarmEnd()


def bf16_trunks(cfg: PPOExpertConfig) -> bool:
    """``cfg.bf16_trunks`` where this CPU has bf16 hardware, else float32 with a warning: emulated
    bf16 made the update 14.6x slower (allsteps_policy.native_bf16). Each train_log record says
    which ran."""
    if not cfg.bf16_trunks:
        return False
    from chunkrl.experts.allsteps_policy import native_bf16

    if native_bf16():
        return True
    warnings.warn("bf16_trunks: this CPU has no bfloat16 hardware (AVX512-BF16 / AMX); "
                  "the trunks run in float32", RuntimeWarning, stacklevel=2)
    return False


def make_vec(cfg: PPOExpertConfig, level: int = 0):
    """The training vector env: batched MuJoCo for the humanoid, SB3's DummyVecEnv otherwise."""
    if cfg.task == "humanoid":
        from stable_baselines3.common.vec_env import VecMonitor

        from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv

        return VecMonitor(HumanoidStonesVecEnv(cfg.n_envs, seed=cfg.seed, curriculum_level=level,
                                               stall_steps=cfg.stall_steps, observe_behind=cfg.observe_behind,
                                               visited=cfg.visited_config(), termination=cfg.termination,
                                               body=cfg.body, step_point=cfg.step_point,
                                               speed_penalty=cfg.speed_penalty, start=cfg.start,
                                               landing=cfg.landing_config(), tilt_level=cfg.tilt_level,
                                               end_stones=cfg.end_stones, advance=cfg.advance),
                          info_keywords=("stones_reached",))
    from stable_baselines3.common.env_util import make_vec_env

    return make_vec_env(lambda: make_env(cfg.task), n_envs=cfg.n_envs, seed=cfg.seed)


def export_networks(model, out: Path, cfg: PPOExpertConfig) -> None:
    """Actor (policy_net + action_net) and critic V_o (value_net) as safetensors."""
    from chunkrl.nets import save_module

    pol = model.policy
    actor = torch.nn.Sequential(*pol.mlp_extractor.policy_net, pol.action_net)
    critic = torch.nn.Sequential(*pol.mlp_extractor.value_net, pol.value_net)
    meta = {"hidden": list(cfg.hidden), "actor": cfg.actor, "obs_dim": int(model.observation_space.shape[0]),
            "act_dim": int(model.action_space.shape[0]), "gamma": cfg.gamma}
    save_module(actor, out / "actor.safetensors", {**meta, "role": "actor"})
    save_module(critic, out / "critic.safetensors", {**meta, "role": "critic V_o"})


def write_reference(out: Path, task: str, episodes: int, seed: int = 10_000, env_kwargs: dict | None = None) -> dict:
    """Evaluate the trained expert and the uniform-random reference policy (SPEC §7)."""
    from chunkrl.evaluation.evaluate import random_executor, run_episodes
    from chunkrl.experts.expert import load_expert
    from chunkrl.nets import atomic_write_json
    from chunkrl.runtime.executors import SingleStepExecutor

    env = make_env(task, **(env_kwargs or {}))
    expert = load_expert(out, env)
    exp = run_episodes(env, SingleStepExecutor(expert.act), episodes, seed).stats
    ref = run_episodes(env, random_executor(env, seed), episodes, seed).stats
    body = {"task": task, "seed": seed, **({"env": dict(env_kwargs)} if env_kwargs else {}),
            "expert": asdict(exp), "reference_policy": "uniform random actions",
            "reference": asdict(ref)}
    atomic_write_json(out / "reference.json", body)
    return body


def read_run_config(run: Path) -> PPOExpertConfig:
    """The resolved config a train-expert run saved in its config.json."""
    meta = json.loads((Path(run) / "config.json").read_text())
    if meta.get("kind") != "ppo-expert":
        raise ChunkRLError(f"{run} is not a PPO expert run (config kind {meta.get('kind')!r})")
    # JSON has no tuples: the config's sequence fields (hidden, progress_eval_levels) come back as lists
    saved = {k: tuple(v) if isinstance(v, list) else v for k, v in meta["config"].items()}
    if saved.get("task") == "humanoid":
        saved.setdefault("termination", "frames")  # what runs configured before the field trained on
        saved.setdefault("body", "v1")
        saved.setdefault("step_point", "ankle")
        saved.setdefault("speed_penalty", "horizontal")
        saved.setdefault("start", "rest")
    return PPOExpertConfig(**saved)


def ship_run(run: Path, dest: Path, episodes: int) -> dict:
    """Make the latest checkpoint of a training run (finished or not) an expert directory.

    ``dest`` gets the policy as ``model.zip`` without the optimiser's moments (a third of
    the checkpoint's size: inference never needs them), the actor and critic safetensors,
    the run's config and curriculum state, its training log gzipped (``train_log.jsonl.gz``),
    ``reference.json`` from a fresh evaluation (``episodes`` episodes of the expert and of
    uniform random actions) and ``shipped.json`` saying which checkpoint this is and whether
    the run had finished. It is built beside ``dest`` and swapped in whole, so a failure
    leaves the old one.
    """
    import gzip
    import shutil

    from stable_baselines3 import PPO

    from chunkrl.nets import atomic_dir, atomic_write_json

    run, dest = Path(run), Path(dest)
    ckpt = run / "model.zip"
    if not ckpt.is_file() or not (run / "config.json").is_file():
        raise ChunkRLError(f"{run} is not a training run (needs model.zip and config.json)")
    cfg = read_run_config(run)
    model = PPO.load(ckpt, device="cpu")
    pol = model.policy
    pol.optimizer = pol.optimizer_class(pol.parameters(), lr=model.lr_schedule(1.0), **pol.optimizer_kwargs)
    with atomic_dir(dest) as tmp:
        model.save(tmp / "model.zip")
        export_networks(model, tmp, cfg)
        for name in ("config.json", "curriculum.json"):
            if (run / name).is_file():
                shutil.copy2(run / name, tmp / name)
        raw = (run / "train_log.jsonl").read_bytes() if (run / "train_log.jsonl").is_file() else b""
        if raw:
            # Gzipped (no header timestamp, so one log is one blob): the humanoid's log is
            # 3.1 MB of JSON (0.67-0.74 MB compressed), and every re-ship commits a new copy;
            # read_train_log reads either form.
            (tmp / "train_log.jsonl.gz").write_bytes(gzip.compress(raw, mtime=0))
        ref = write_reference(tmp, cfg.task, episodes, env_kwargs=cfg.env_kwargs())
        log = [json.loads(x) for x in raw.decode().splitlines() if x.strip()]
        level = json.loads((run / "curriculum.json").read_text())["level"] if (run / "curriculum.json").is_file() else None
        atomic_write_json(tmp / "shipped.json", {
            "from_run": str(run), "timesteps": int(model.num_timesteps),
            "total_timesteps": cfg.total_timesteps, "finished": model.num_timesteps >= cfg.total_timesteps,
            "curriculum_level": level, "train_segments_wall_s": _segments_wall(log),
            "checkpoint_mtime": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(ckpt.stat().st_mtime))})
    return ref


FIRST_LAYERS = ("mlp_extractor.policy_net.0.weight", "mlp_extractor.value_net.0.weight")
"""The actor's and the critic's input layers (SB3's MlpExtractor and AllstepsExtractor alike)."""


def widen_observation(ckpt: Path, space) -> None:
    """Rewrite checkpoint ``ckpt`` (atomically) for a longer observation ``space`` whose first
    values are the old observation: each input layer gets zero weights for the new inputs (and
    zero Adam moments), so the policy and the critic compute what they did, and the new inputs
    start to count as the gradient finds them useful (net2net's function-preserving widening,
    Chen et al. 2016, applied to the inputs)."""
    from stable_baselines3.common.save_util import load_from_zip_file, save_to_zip_file

    data, params, variables = load_from_zip_file(ckpt, device="cpu")
    old, new = int(data["observation_space"].shape[0]), int(space.shape[0])
    if new <= old:
        raise ChunkRLError(f"{ckpt} observes {old} values; cannot widen it to {new}")
    state, opt = params["policy"], params["policy.optimizer"]
    names = list(state)  # the policy's parameters, in the optimizer's order (it has no buffers)
    ids = opt["param_groups"][0]["params"]
    if len(opt["param_groups"]) != 1 or len(ids) != len(names):
        raise ChunkRLError(f"{ckpt}: {len(names)} parameters but an optimizer over {len(ids)}; not widened")
    pad = lambda x: torch.cat([x, x.new_zeros(x.shape[0], new - old)], dim=1)  # zero columns, new inputs
    for name in FIRST_LAYERS:
        w = state[name]
        if w.ndim != 2 or w.shape[1] != old:
            raise ChunkRLError(f"{ckpt}: {name} has shape {tuple(w.shape)}, expected (*, {old})")
        state[name] = pad(w)
        moments = opt["state"].get(ids[names.index(name)], {})
        for key in ("exp_avg", "exp_avg_sq"):
            if key in moments:
                if moments[key].shape != w.shape:
                    raise ChunkRLError(f"{ckpt}: the optimizer's {key} of {name} is not shaped like it")
                moments[key] = pad(moments[key])
    data["observation_space"] = space
    data.pop("_last_obs", None)  # an old-shaped observation; learn() resets the env for a new one
    tmp = ckpt.with_name(ckpt.stem + ".tmp.zip")
    save_to_zip_file(tmp, data=data, params=params, pytorch_variables=variables)
    os.replace(tmp, ckpt)


def _segments_wall(log: list[dict]) -> float:
    """Wall seconds over a run's (re)starts: train_log's wall_s restarts from 0 at each resume."""
    total, last = 0.0, 0.0
    for rec in log:
        w = rec.get("wall_s") or 0.0
        if w < last:
            total += last
        last = w
    return total + last


RESUME_OVERRIDES = ("total_timesteps", "progress_eval_every", "progress_eval_levels", "adaptive_sampling",
                    "adaptive_normalise", "adaptive_target", "adaptive_sharpness", "ent_coef", "mirror_coef",
                    "mirror_fraction", "n_epochs", "curriculum_floor", "gamma", "gae_lambda", "observe_behind",
                    "learning_rate", "lr_min", "action_std_reset", "visited_starts", "visited_min_target",
                    "visited_failed_climbs",
                    "curriculum_ceiling", "curriculum_threshold", "climb_mix", "climb_reach", "termination", "body",
                    "step_point", "speed_penalty", "start", "landing_bonus", "tilt_level", "end_stones",
                    "alarm_end", "alarm_end_ahead", "alarm_end_share", "alarm_critic", "advance",
                    "curriculum_reset")
"""Settings a resumed run may change (each change is recorded in its config.json)."""
OFF = "off"
"""``train_expert``'s override that switches an optional setting (``alarm_end``, and with it ``alarm_critic``) back off
on a resume: an override given as None means "not given", so None cannot say it."""


def train_expert(cfg: PPOExpertConfig, out: Path, resume: bool = False, progress: bool = True,
                 total_timesteps: int | None = None, **overrides) -> dict:
    """Train (or resume) a PPO expert into ``out``; returns the reference evaluation.

    On resume the saved config wins, except the ``RESUME_OVERRIDES`` given (``total_timesteps``
    extends a run); a change is recorded in config.json.
    """
    unknown = set(overrides) - set(RESUME_OVERRIDES)
    if unknown:
        raise TypeError(f"train_expert cannot override {sorted(unknown)}")
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.utils import FloatSchedule

    from chunkrl.experts.mirror_ppo import MirrorPPO

    out = Path(out)
    given = {k: None if isinstance(v, str) and v == OFF else v
             for k, v in {"total_timesteps": total_timesteps, **overrides}.items() if v is not None}
    if "alarm_end" in given and given["alarm_end"] is None:
        given.setdefault("alarm_critic", None)  # the critic only decides alarm ends: it goes off with them
    if given.get("alarm_critic") is not None:  # found now, and recorded relative to the run (alarm_critic_path)
        critic = Path(given["alarm_critic"])
        if not critic.is_file():
            raise ChunkRLError(f"alarm_critic {critic}: no such file")
        given["alarm_critic"] = os.path.relpath(critic.resolve(), out.resolve())

    def with_given(c: PPOExpertConfig) -> PPOExpertConfig:
        try:
            return replace(c, **given)
        except ValueError as exc:  # a bad setting: one line, and nothing written
            raise ChunkRLError(str(exc)) from None

    cfg = with_given(cfg)  # checked before a run directory is made
    for name, flag, start in (("action_std_reset", "--reset-action-std", "at log_std_init"),
                              ("curriculum_reset", "--reset-level", "at its curriculum floor")):
        if getattr(cfg, name) is not None and not (resume and (out / "config.json").is_file()):
            raise ChunkRLError(f"{flag} is for a resumed run; a new run starts {start}")
    resuming = prepare_out(out, resume)
    changes = {}
    if resuming:
        old = read_run_config(out)
        cfg = with_given(old)
        changes = {k: [getattr(old, k), v] for k, v in given.items() if v != getattr(old, k)}
    else:
        write_config(out, cfg, kind="ppo-expert")
    level = 0
    if cfg.curriculum and (out / "curriculum.json").is_file():
        level = int(json.loads((out / "curriculum.json").read_text())["level"])
    if "curriculum_reset" in changes:  # once, as action_std_reset: a later resume finds it saved
        level = cfg.curriculum_reset
    if cfg.curriculum:
        level = min(max(level, cfg.curriculum_floor), cfg.curriculum_ceiling)
    venv = make_vec(cfg, level)
    ckpt = out / "model.zip"
    norm_path = out / "vecnormalize.pkl"
    if cfg.normalize_reward:
        from stable_baselines3.common.vec_env import VecNormalize

        if resuming and norm_path.is_file():
            venv = VecNormalize.load(str(norm_path), venv)  # the return statistics go on
        else:
            venv = VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=cfg.gamma)
    algo = MirrorPPO if cfg.mirror_coef > 0 else PPO  # one checkpoint format: either loads the other's
    if resuming and ckpt.is_file():
        if "observe_behind" in changes:
            if not cfg.observe_behind:
                raise ChunkRLError(f"{out} observes the stone behind; a resumed run cannot stop observing it")
            widen_observation(ckpt, venv.observation_space)
        try:
            model = algo.load(ckpt, env=venv, device="cpu")
        except Exception as exc:
            raise ChunkRLError(f"cannot resume from {ckpt}: {exc.__class__.__name__}") from None
    else:
        policy_kwargs = dict(net_arch=dict(pi=list(cfg.hidden), vf=list(cfg.hidden)),
                             activation_fn=torch.nn.ReLU, log_std_init=cfg.log_std_init,
                             optimizer_kwargs=dict(eps=cfg.adam_eps))
        if cfg.actor == "mlp":
            policy = "MlpPolicy"
        else:
            from chunkrl.experts.allsteps_policy import AllstepsPolicy as policy
        model = algo(policy, venv, n_steps=cfg.n_steps, batch_size=cfg.batch_size,
                     n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda,
                     learning_rate=_lr(cfg), clip_range=cfg.clip_range, target_kl=cfg.target_kl,
                     ent_coef=cfg.ent_coef, vf_coef=cfg.vf_coef, max_grad_norm=cfg.max_grad_norm,
                     use_sde=cfg.use_sde, sde_sample_freq=cfg.sde_sample_freq,
                     policy_kwargs=policy_kwargs, seed=cfg.seed, device="cpu", verbose=0)
        # Start the action mean at the centre of the action box. For PointMass this is
        # a = 0.5 = g (hover): a policy starting at a ~ 0 falls within ~15 steps and PPO
        # stayed in that local optimum (ep_len 13 after 150k steps in our first run).
        centre = (venv.action_space.low + venv.action_space.high) / 2
        head = model.policy.action_net
        if isinstance(head, torch.nn.Sequential):  # tanh-bounded mean: the bias sits before the tanh
            head, centre = head[0], np.arctanh(np.clip(centre, -0.99, 0.99))
        with torch.no_grad():
            head.bias.copy_(torch.as_tensor(centre, dtype=torch.float32))
    if "action_std_reset" in changes:  # once: a later resume finds it saved, so not a change
        with torch.no_grad():
            model.policy.log_std.fill_(float(np.log(cfg.action_std_reset)))
    if cfg.actor == "allsteps":  # run-time, not in the checkpoint
        model.policy.mlp_extractor.bf16 = bf16_trunks(cfg)
    # The run's config wins over the values saved in the checkpoint (a resumed run may change them).
    model.target_kl, model.ent_coef, model.n_epochs = cfg.target_kl, cfg.ent_coef, cfg.n_epochs
    # The schedule is pickled in the checkpoint; SB3 sets each update's Adam lr from it. A per-update
    # decay (ALLSTEPS: x0.99 to 3e-5) sits at its floor after ~230 updates (9.2M humanoid steps),
    # where a resumed walk learns new inputs slowly (session 15: the stone behind's actor weights
    # 0.02-0.07 after 10M steps at 3e-5), so the config's schedule wins (--learning-rate, --lr-min).
    # Not a free lunch: a floor of 1e-4 on that walk (action std ~0.06) collapsed it within 3
    # updates (approx. KL 0.08, 55, ...; results/humanoid/climb-lr1e-4-collapse).
    model.learning_rate = _lr(cfg)
    model.lr_schedule = FloatSchedule(model.learning_rate)  # as SB3's _setup_lr_schedule
    # The discount lives in three places: the truncation bootstrap (PPO.collect_rollouts), GAE
    # (the rollout buffer) and the return statistics reward normalisation divides by.
    model.gamma = model.rollout_buffer.gamma = cfg.gamma
    # GAE's lambda likewise: saved in the checkpoint and copied into the rollout buffer at setup.
    model.gae_lambda = model.rollout_buffer.gae_lambda = cfg.gae_lambda
    if cfg.normalize_reward:
        venv.gamma = cfg.gamma
    if cfg.mirror_coef > 0:
        from chunkrl.envs.mirror import task_mirror

        model.mirror, model.mirror_coef = task_mirror(cfg.task, cfg.observe_behind), cfg.mirror_coef
        model.mirror_fraction = cfg.mirror_fraction
    if cfg.fused_adam:  # run-time too: SB3 rebuilds the optimizer from its saved kwargs on load
        for group in model.policy.optimizer.param_groups:
            group["fused"], group["foreach"] = True, False
    # SB3's CSV writer truncates its file, so each (re)start logs to its own segment.
    segment = len(list((out / "sb3_log").glob("segment-*"))) if (out / "sb3_log").exists() else 0
    model.set_logger(configure(str(out / "sb3_log" / f"segment-{segment}"), ["csv"]))
    if changes:  # recorded once the checkpoint says from which step
        record_change(out, cfg, model.num_timesteps, **changes)
    remaining = cfg.total_timesteps - model.num_timesteps
    t0 = time.time()
    if remaining > 0:
        callbacks = [_make_callback(out, cfg, t0)]
        if cfg.curriculum:
            callbacks.insert(0, _curriculum_callback(out, cfg))
        if cfg.alarm_end is not None:  # after the curriculum's and the log's (no roll-out hooks): per step only
            callbacks.append(alarm_end_callback(cfg, out))
        model.learn(remaining, callback=callbacks, reset_num_timesteps=False, progress_bar=progress)
        _atomic_save(model, ckpt)
    wall = time.time() - t0
    if cfg.normalize_reward:
        _save_normalizer(model.get_env(), out)
    export_networks(model, out, cfg)
    ref = write_reference(out, cfg.task, cfg.eval_episodes, env_kwargs=cfg.env_kwargs())
    ref["train"] = {"timesteps": int(model.num_timesteps), "wall_s_this_segment": wall,
                    "steps_per_s_this_segment": remaining / wall if remaining > 0 and wall > 0 else None}
    from chunkrl.nets import atomic_write_json

    atomic_write_json(out / "train_summary.json", ref["train"])
    return ref
