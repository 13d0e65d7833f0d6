"""Run one distillation into a directory: config, log, checkpoint, final evaluation."""

from __future__ import annotations

import json
from pathlib import Path

from chunkrl.envs import make_env
from chunkrl.errors import ChunkRLError
from chunkrl.evaluation.evaluate import run_episodes, write_eval
from chunkrl.evaluation.stats import matches_expert
from chunkrl.experts.expert import load_expert
from chunkrl.learners.distill import CHECKPOINT, DistillConfig, distill, evaluate_chunk_policy
from chunkrl.rundir import prepare_out, write_config
from chunkrl.runtime.executors import SingleStepExecutor


def read_distill_run(out: Path) -> tuple[DistillConfig, str | None, str | None, Path]:
    """The config, task, env id and expert a distill run saved in its config.json."""
    path = Path(out) / "config.json"
    try:
        meta = json.loads(path.read_text())
        saved = dict(meta["config"])
        saved["hidden"] = tuple(saved["hidden"])
        return DistillConfig(**saved), meta.get("task"), meta.get("env_id"), Path(meta["expert"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ChunkRLError(f"{path}: not a distill run's config ({exc.__class__.__name__})") from None


def run_distill(cfg: DistillConfig | None, out: Path, task: str | None, env_id: str | None, expert_path: Path | None,
                final_episodes: int | None = None, progress=None, reference: dict | None = None,
                resume: bool = False) -> dict:
    """Distil into ``out`` and evaluate on ``final_episodes`` episodes (default 100). With
    ``resume`` an existing run in ``out`` goes on from its last iteration under its own saved
    config, task, expert and final-episode count (the arguments are ignored, except an
    explicit ``final_episodes``)."""
    out = Path(out)
    resuming = prepare_out(out, resume=resume)  # an existing run without resume is an error
    if resuming:
        cfg, task, env_id, expert_path = read_distill_run(out)
        if (out / "eval.json").is_file():  # finished: nothing to continue
            return json.loads((out / "eval.json").read_text())
        if final_episodes is None:
            final_episodes = json.loads((out / "config.json").read_text()).get("final_episodes")
    elif cfg is None or expert_path is None:
        raise ChunkRLError(f"{out} holds no distill run to resume")
    final_episodes = final_episodes or 100
    from chunkrl.runtime.build import policy_env_kwargs

    kwargs = policy_env_kwargs(task, expert_path)  # a 65-value humanoid expert: its observation
    env_factory = lambda: make_env(task, env_id=env_id, **kwargs)
    env = env_factory()
    expert = load_expert(expert_path, env)
    if not resuming:
        write_config(out, cfg, kind="chunk-policy", task=task, env_id=env_id, expert=str(Path(expert_path).resolve()),
                     final_episodes=final_episodes)
    policy, records = distill(cfg, expert, env_factory, out, progress=progress, resume=resuming)
    final_seed = 2_000_000 + cfg.seed
    ev = evaluate_chunk_policy(policy, env, final_episodes, final_seed)
    ex = run_episodes(env, SingleStepExecutor(expert.act), final_episodes, final_seed)
    summary = ev.summary(reference)
    extra = {
        "task": task, "env_id": env_id, "H": cfg.H, "learner": cfg.learner, "seed": cfg.seed, "executor": "fixed",
        "iterations_run": len(records), "env_steps": records[-1]["env_steps"] if records else 0,
        "label_steps": records[-1]["label_steps"] if records else 0,
        "wall_s": records[-1]["wall_s"] if records else 0.0,
        "expert_same_seeds": {"mean": ex.stats.mean, "stderr": ex.stats.stderr, "episodes": ex.stats.episodes},
        "matches_expert": bool(matches_expert(ev.stats, ex.stats)),
        "early_stopped_at": next((r["iteration"] for r in records if r["matches_expert"]), None),
    }
    write_eval(out, summary, extra)
    (out / CHECKPOINT).unlink(missing_ok=True)  # finished: D and the optimiser state are not needed
    return {**summary, **extra}
