"""How each learner gathers data (thesis §4.2, Figs. 4.4-4.6, Algorithm 1).

Each collector is ``collect(cursor, expert, student, steps, rng) -> ChunkBatch`` over
``steps`` roll-out environment steps:

* ``bc`` - expert roll-outs, sliding windows (Eq. 4.2).
* ``dagger`` - the student pi^H runs as deployed (fixed chunks, open loop); at every
  visited state the env is saved, the expert is rolled out H steps from it for the
  H-step labels, and the env restored (Fig. 4.5; needs exact state restore).
* ``dass`` - the stochastic expert runs; each visited state is labelled with the
  deterministic expert action; chunks are contiguous windows of those labels along the
  stochastic trajectory ("contiguous chunks only": no restore).
* ``rbcss`` - Algorithm 1 (see :func:`collect_rbcss`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from chunkrl.data.chunks import ChunkBatch, contiguous_chunks
from chunkrl.data.rollouts import EnvCursor, Segment, SegmentRecorder
from chunkrl.envs.state import get_state, set_state
from chunkrl.experts.expert import Expert
from chunkrl.policies.chunk_policy import ChunkPolicy

NOISE_CHOICES = ("repeat", "student", "stochastic")


@dataclass
class CollectStats:
    rollout_steps: int = 0
    label_steps: int = 0
    """Extra simulator steps spent on multi-step labels from restored states (DAgger)."""
    perturbed_steps: int = 0
    """RBCSS roll-out steps that applied the non-expert action."""


def _chunks(segments: list[Segment], H: int, obs_dim: int, act_dim: int) -> ChunkBatch:
    parts = [contiguous_chunks(s.obs, s.labels, s.is_expert, H) for s in segments]
    parts = [p for p in parts if len(p)]
    return ChunkBatch.concat(parts) if parts else ChunkBatch.empty(obs_dim, H, act_dim)


def collect_bc(cursor: EnvCursor, expert: Expert, student: ChunkPolicy, steps: int,
               rng: np.random.Generator, stats: CollectStats) -> ChunkBatch:
    rec = SegmentRecorder()
    for _ in range(steps):
        obs = cursor.obs
        a, label = (x[0] for x in expert.act_and_label(obs[None]))
        r, done = cursor.step(a)
        rec.add(obs, a, label, True, r)
        if done:
            rec.cut()
    stats.rollout_steps += steps
    return _chunks(rec.finish(), student.H, expert.obs_dim, expert.act_dim)


def collect_dass(cursor: EnvCursor, expert: Expert, student: ChunkPolicy, steps: int,
                 rng: np.random.Generator, stats: CollectStats) -> ChunkBatch:
    rec = SegmentRecorder()
    for _ in range(steps):
        obs = cursor.obs
        a = expert.sample(obs[None], rng)[0]  # stochastic states ...
        label = expert.label(obs[None])[0]  # ... deterministic actions
        r, done = cursor.step(a)
        rec.add(obs, a, label, True, r)  # every step is labelled: windows are label chunks
        if done:
            rec.cut()
    stats.rollout_steps += steps
    return _chunks(rec.finish(), student.H, expert.obs_dim, expert.act_dim)


def expert_labels_from(cursor: EnvCursor, expert: Expert, H: int, stats: CollectStats) -> np.ndarray:
    """H-step expert labels from the cursor's current state, restoring it afterwards.

    If the expert's episode ends before H steps, the last label is repeated (the chunk's
    tail is never executed in that episode anyway).
    """
    env = cursor.env
    snap = get_state(env)
    obs = cursor.obs
    labels = []
    for h in range(H):
        a, label = (x[0] for x in expert.act_and_label(obs[None]))
        labels.append(label)
        if h == H - 1:
            break
        o, _, term, trunc, _ = env.step(a)
        stats.label_steps += 1
        if term or trunc:
            labels.extend([label] * (H - 1 - h))
            break
        obs = np.asarray(o, np.float32)
    set_state(env, snap)
    return np.array(labels, np.float32)


def collect_dagger(cursor: EnvCursor, expert: Expert, student: ChunkPolicy, steps: int,
                   rng: np.random.Generator, stats: CollectStats) -> ChunkBatch:
    H = student.H
    obs_l, lab_l = [], []
    plan: list[np.ndarray] = []
    for _ in range(steps):
        obs = cursor.obs
        obs_l.append(obs)
        lab_l.append(expert_labels_from(cursor, expert, H, stats))
        if not plan:
            plan = list(student.predict_chunk(obs[None])[0])
        _, done = cursor.step(plan.pop(0))
        if done:
            plan = []
    stats.rollout_steps += steps
    return ChunkBatch(np.array(obs_l, np.float32), np.array(lab_l, np.float32))


def rbcss_perturb_probability(j: int, p: float, H: int) -> float:
    """Algorithm 1, line 10: the chance that a block starting at step j is perturbed."""
    return (1.0 - p ** j) / H


def collect_rbcss(cursor: EnvCursor, expert: Expert, student: ChunkPolicy, steps: int,
                  rng: np.random.Generator, stats: CollectStats, *, p: float = 0.8,
                  segment_length: int = 32, noise: str = "repeat") -> ChunkBatch:
    """Algorithm 1, lines 8-20: the scheduled roll-out, then contiguous expert chunks (line 20)."""
    segments = rbcss_rollout(cursor, expert, student, steps, rng, stats, p=p,
                             segment_length=segment_length, noise=noise)
    return _chunks(segments, student.H, expert.obs_dim, expert.act_dim)


def rbcss_rollout(cursor: EnvCursor, expert: Expert, student: ChunkPolicy, steps: int,
                  rng: np.random.Generator, stats: CollectStats, *, p: float = 0.8,
                  segment_length: int = 32, noise: str = "repeat") -> list[Segment]:
    """Algorithm 1, lines 8-19.

    Reading of the pseudo-code: the inner loop runs over n = ``segment_length`` steps
    (Table 6.2: 32) and restarts its step counter j every n steps, so that one iteration
    of ``steps`` environment steps is steps/n such loops (§6.2: 10,000 steps per
    iteration for the humanoid). j advances by the steps each block executes. At each
    block start, with probability (1 - p^j)/H (line 10) a burst of U{1..H} non-expert
    steps follows (lines 11-12), otherwise H expert steps (lines 15-16). Non-expert
    choice (line 6): ``repeat`` repeats the last executed action (default, §6.2),
    ``student`` runs pi^H's chunk open-loop, ``stochastic`` samples the expert's
    stochastic policy. Contiguous expert chunks are filtered afterwards (line 20).
    """
    if noise not in NOISE_CHOICES:
        raise ValueError(f"noise must be one of {NOISE_CHOICES}, got {noise!r}")
    H = student.H
    rec = SegmentRecorder()
    last_action = expert.act(cursor.obs[None])[0]
    done_steps = 0
    j = 1
    while done_steps < steps:
        perturb = rng.uniform() < rbcss_perturb_probability(j, p, H)  # line 10
        length = int(rng.integers(1, H + 1)) if perturb else H  # U(1, H) burst, or H expert steps
        length = min(length, steps - done_steps)  # the iteration's step budget is exact
        plan = list(student.predict_chunk(cursor.obs[None])[0]) if perturb and noise == "student" else []
        executed = 0
        for k in range(length):
            obs = cursor.obs
            if not perturb:
                a, label = (x[0] for x in expert.act_and_label(obs[None]))  # line 16
            elif noise == "repeat":
                a, label = last_action, np.full_like(last_action, np.nan)  # line 12
            elif noise == "student":
                a, label = plan[k], np.full_like(last_action, np.nan)
            else:
                a, label = expert.sample(obs[None], rng)[0], np.full_like(last_action, np.nan)
            ended = _step(cursor, rec, obs, a, label, not perturb)
            executed += 1
            stats.perturbed_steps += int(perturb)
            last_action = a
            if ended:
                last_action = expert.act(cursor.obs[None])[0]
                break
        done_steps += executed
        j += executed
        if j > segment_length:  # a new n-step loop: the schedule restarts
            j = 1
    stats.rollout_steps += done_steps
    return rec.finish()


def _step(cursor: EnvCursor, rec: SegmentRecorder, obs, a, label, is_expert: bool) -> bool:
    r, done = cursor.step(a)
    rec.add(obs, a, label, is_expert, r)
    if done:
        rec.cut()
    return done


COLLECTORS: dict[str, Callable] = {
    "bc": collect_bc, "dagger": collect_dagger, "dass": collect_dass, "rbcss": collect_rbcss,
}
