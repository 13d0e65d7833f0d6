"""Run one distillation into a directory: config, log, checkpoint, final evaluation."""

from __future__ import annotations

from pathlib import Path

from chunkrl.envs import make_env
from chunkrl.errors import ChunkRLError
from chunkrl.evaluation.evaluate import run_episodes, write_eval
from chunkrl.evaluation.stats import matches_expert
from chunkrl.experts.expert import load_expert
from chunkrl.learners.distill import DistillConfig, distill, evaluate_chunk_policy
from chunkrl.rundir import prepare_out, write_config
from chunkrl.runtime.executors import SingleStepExecutor


def run_distill(cfg: DistillConfig, out: Path, task: str | None, env_id: str | None, expert_path: Path,
                final_episodes: int = 100, progress=None, reference: dict | None = None) -> dict:
    out = Path(out)
    if prepare_out(out, resume=False):
        raise ChunkRLError(f"{out} already holds a run")
    env_factory = lambda: make_env(task, env_id=env_id)
    env = env_factory()
    expert = load_expert(expert_path, env)
    write_config(out, cfg, kind="chunk-policy", task=task, env_id=env_id, expert=str(Path(expert_path).resolve()))
    policy, records = distill(cfg, expert, env_factory, out, progress=progress)
    final_seed = 2_000_000 + cfg.seed
    ev = evaluate_chunk_policy(policy, env, final_episodes, final_seed)
    ex = run_episodes(env, SingleStepExecutor(expert.act), final_episodes, final_seed)
    summary = ev.summary(reference)
    extra = {
        "task": task, "env_id": env_id, "H": cfg.H, "learner": cfg.learner, "executor": "fixed",
        "iterations_run": len(records), "env_steps": records[-1]["env_steps"] if records else 0,
        "label_steps": records[-1]["label_steps"] if records else 0,
        "wall_s": records[-1]["wall_s"] if records else 0.0,
        "expert_same_seeds": {"mean": ex.stats.mean, "stderr": ex.stats.stderr, "episodes": ex.stats.episodes},
        "matches_expert": bool(matches_expert(ev.stats, ex.stats)),
        "early_stopped_at": next((r["iteration"] for r in records if r["matches_expert"]), None),
    }
    write_eval(out, summary, extra)
    return {**summary, **extra}
