"""The learning loop: collect with a learner's collector, aggregate into D, fit pi^H, evaluate.

One loop for BC, DAgger, DASS and RBCSS (thesis §4.2, Algorithm 1); the learners differ
only in how they collect (``chunkrl.learners.collectors``). Every iteration logs env
steps, dataset size, loss and the chunk-only evaluation (mean, std err, percentiles) to
``log.jsonl``, and checkpoints ``policy.safetensors`` and the loop's state atomically
(a killed run resumes exactly). Early stop (§6.2):
student mean >= expert mean with standard error <= the expert's.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np
import torch

from chunkrl.data.chunks import ChunkBatch, ChunkBuffer
from chunkrl.data.rollouts import EnvCursor
from chunkrl.errors import ChunkRLError
from chunkrl.evaluation.evaluate import run_episodes
from chunkrl.evaluation.stats import ReturnStats, matches_expert
from chunkrl.experts.expert import Expert
from chunkrl.learners.collectors import COLLECTORS, NOISE_CHOICES, CollectStats, collect_bc, collect_rbcss
from chunkrl.learners.regression import ChunkRegression
from chunkrl.nets import atomic_write_bytes
from chunkrl.policies.chunk_policy import ChunkPolicy, actor_architecture
from chunkrl.runtime.executors import FixedChunkExecutor, SingleStepExecutor

LEARNERS = tuple(COLLECTORS)


@dataclass(frozen=True)
class DistillConfig:
    """Chunk-policy learning; defaults are the thesis's Table 6.2."""

    H: int
    """Chunk size: actions per policy query."""
    learner: str = "rbcss"
    """bc | dagger | dass | rbcss."""
    iterations: int = 30
    """Maximum learning iterations N."""
    steps_per_iteration: int = 1000
    """Roll-out environment steps per iteration (the equal budget across learners)."""
    p: float = 0.8
    """RBCSS mixture probability p of the schedule (1 - p^j)/H (Table 6.2)."""
    segment_length: int = 32
    """RBCSS n: steps per scheduled-sampling loop, j restarts after it (Table 6.2: 32)."""
    noise: str = "repeat"
    """RBCSS non-expert: repeat (action repeat) | student | stochastic (Alg. 1, line 6)."""
    buffer_size: int = 100_000
    """Maximum dataset size B (Table 6.2)."""
    epochs: int = 50
    """Training epochs over D per iteration (Table 6.2)."""
    max_updates: int | None = 2000
    """Cap on gradient steps per iteration (CPU budget); None = the full epochs."""
    lr: float = 1e-3
    batch_size: int = 128
    bootstrap: bool = True
    """Initialise from the expert's actor and add H-1 heads (Fig. 4.7)."""
    freeze_iterations: int = 2
    """k: iterations the copied connections stay frozen."""
    demo_steps: int = 1000
    """Expert demonstration steps D is initialised with (Alg. 1, line 2)."""
    eval_episodes: int = 20
    """Chunk-only evaluation episodes per iteration (and the expert's, for early stop)."""
    early_stop: bool = True
    seed: int = 0
    hidden: tuple[int, ...] = (256, 256, 256)
    """Widths when the expert has no actor to copy (otherwise the expert's own)."""

    def __post_init__(self):
        if self.H < 1:
            raise ChunkRLError(f"H must be >= 1, got {self.H}")
        if self.learner not in LEARNERS:
            raise ChunkRLError(f"unknown learner {self.learner!r}; known: {', '.join(LEARNERS)}")
        if self.noise not in NOISE_CHOICES:
            raise ChunkRLError(f"unknown noise {self.noise!r}; known: {', '.join(NOISE_CHOICES)}")
        if not 0.0 < self.p < 1.0:
            raise ChunkRLError(f"p must be in (0, 1), got {self.p}")
        for name in ("iterations", "steps_per_iteration", "buffer_size", "epochs", "batch_size", "eval_episodes", "segment_length"):
            if getattr(self, name) < 1:
                raise ChunkRLError(f"{name} must be >= 1")


def make_student(expert: Expert, cfg: DistillConfig) -> ChunkPolicy:
    if cfg.bootstrap:
        if expert.actor is None:
            raise ChunkRLError("bootstrap needs an expert with a torch actor; pass --no-bootstrap")
        return ChunkPolicy.bootstrapped(expert.actor, cfg.H, expert.act_low, expert.act_high)
    if expert.actor is not None:  # the expert's depth, width and activations (thesis ch. 6), fresh weights
        linears, activations, squash = actor_architecture(expert.actor)
        return ChunkPolicy(expert.obs_dim, expert.act_dim, cfg.H, [m.out_features for m in linears[:-1]],
                           expert.act_low, expert.act_high, activations, squash)
    return ChunkPolicy(expert.obs_dim, expert.act_dim, cfg.H, cfg.hidden, expert.act_low, expert.act_high)


def evaluate_chunk_policy(policy: ChunkPolicy, env: gym.Env, episodes: int, seed: int):
    return run_episodes(env, FixedChunkExecutor(policy.predict_chunk), episodes, seed)


CHECKPOINT = "resume.pt"
"""The loop's full state after each iteration (policy, Adam moments, rng, env mid-episode,
dataset D, log records): what ``--resume`` continues from. Local only, never shipped (D is
tens of MB for the humanoid); deleted once the run's final evaluation is written."""


def distill(cfg: DistillConfig, expert: Expert, make_env: Callable[[], gym.Env], out: Path | None = None,
            progress: Callable[[dict], None] | None = None, expert_stats: ReturnStats | None = None,
            resume: bool = False) -> tuple[ChunkPolicy, list[dict]]:
    """Run the loop; returns the final pi^H and the per-iteration log records.

    With ``out``, every iteration ends with an atomic checkpoint (``CHECKPOINT``); with
    ``resume`` the loop continues from it, and a run killed after iteration k and resumed
    gives the same weights and log as one never interrupted (a test checks bit equality).
    """
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    env, eval_env = make_env(), make_env()
    expert.check_env(env)
    student = make_student(expert, cfg)
    trainer = ChunkRegression(student, cfg.lr, cfg.batch_size, cfg.epochs, cfg.max_updates, rng)
    cursor = EnvCursor(env, seed=cfg.seed * 100_003 + 1)
    buffer = ChunkBuffer(cfg.buffer_size)
    stats = CollectStats()
    eval_seed = 1_000_000 + cfg.seed
    records: list[dict] = []
    done = False
    ckpt = None
    if out is not None:
        Path(out).mkdir(parents=True, exist_ok=True)
        ckpt = Path(out) / CHECKPOINT
    if resume and ckpt is not None and ckpt.is_file():
        state = _read_checkpoint(ckpt)
        student.load_state_dict(state["student"])
        trainer.opt.load_state_dict(state["optimizer"])
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        cursor.restore(state["cursor"])
        if state["buffer"] is not None:
            buffer.add(ChunkBatch(*state["buffer"]))
        stats = CollectStats(**state["stats"])
        expert_stats = ReturnStats(**state["expert_stats"])
        records, done = state["records"], state["done"]
        _write_log(Path(out), records)  # the log says what the checkpoint holds, no more
    else:
        if expert_stats is None:  # the expert on the same evaluation seeds, for the early stop
            expert_stats = run_episodes(eval_env, SingleStepExecutor(expert.act), cfg.eval_episodes, eval_seed).stats
        buffer.add(collect_bc(cursor, expert, student, cfg.demo_steps, rng, CollectStats()))  # Alg. 1, line 2
    collect = COLLECTORS[cfg.learner]
    t0 = time.time() - (records[-1]["wall_s"] if records else 0.0)
    for it in range(len(records) + 1, cfg.iterations + 1):
        if done:
            break
        student.frozen = cfg.bootstrap and it <= cfg.freeze_iterations
        t_collect = time.time()
        if cfg.learner == "rbcss":
            batch = collect_rbcss(cursor, expert, student, cfg.steps_per_iteration, rng, stats,
                                  p=cfg.p, segment_length=cfg.segment_length, noise=cfg.noise)
        else:
            batch = collect(cursor, expert, student, cfg.steps_per_iteration, rng, stats)
        buffer.add(batch)
        t_train = time.time()
        metrics = trainer.update(buffer.data)
        t_eval = time.time()
        ev = evaluate_chunk_policy(student, eval_env, cfg.eval_episodes, eval_seed).stats
        rec = {
            "iteration": it, "env_steps": stats.rollout_steps, "label_steps": stats.label_steps,
            "new_chunks": len(batch), "dataset_size": len(buffer), **metrics,
            "eval_mean": ev.mean, "eval_std": ev.std, "eval_stderr": ev.stderr,
            "eval_percentiles": ev.percentiles, "expert_mean": expert_stats.mean,
            "expert_stderr": expert_stats.stderr, "frozen": student.frozen,
            "collect_s": t_train - t_collect, "train_s": t_eval - t_train, "eval_s": time.time() - t_eval,
            "wall_s": time.time() - t0,
        }
        rec["matches_expert"] = bool(matches_expert(ev, expert_stats))
        records.append(rec)
        done = cfg.early_stop and rec["matches_expert"]  # §6.2 early stop
        if out is not None:
            student.save(Path(out) / "policy.safetensors")
            _write_checkpoint(ckpt, student, trainer, rng, cursor, buffer, stats, expert_stats, records, done)
            _write_log(Path(out), records)
        if progress is not None:
            progress(rec)
    student.frozen = False
    return student, records


def _write_log(out: Path, records: list[dict]) -> None:
    atomic_write_bytes(out / "log.jsonl", "".join(json.dumps(r) + "\n" for r in records).encode())


def _write_checkpoint(path: Path, student, trainer, rng, cursor, buffer, stats, expert_stats, records, done) -> None:
    state = {
        "version": 1, "student": student.state_dict(), "optimizer": trainer.opt.state_dict(),
        "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(), "cursor": cursor.snapshot(),
        "buffer": None if buffer.data is None else (buffer.data.obs, buffer.data.actions),
        "stats": dataclasses.asdict(stats), "expert_stats": dataclasses.asdict(expert_stats),
        "records": records, "done": done,
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def _read_checkpoint(path: Path) -> dict:
    try:
        # Our own file, holding pickled env snapshots and rng states: not weights-only.
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:
        raise ChunkRLError(f"{path}: cannot read the resume checkpoint ({exc.__class__.__name__}); "
                           "remove it to start the run over") from None
    if not isinstance(state, dict) or state.get("version") != 1:
        raise ChunkRLError(f"{path}: not a chunkrl distill checkpoint")
    return state
