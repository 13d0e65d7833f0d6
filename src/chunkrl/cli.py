"""The ``chunkrl`` command line: one subcommand per job, each with its own --help."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from chunkrl.errors import ChunkRLError


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def cmd_train_expert(args) -> int:
    from dataclasses import replace

    from chunkrl.envs import task_spec
    from chunkrl.experts.ppo import preset, train_expert

    task_spec(args.task)
    cfg = preset(args.task)
    if args.seed is not None:
        cfg = replace(cfg, seed=args.seed)
    ref = train_expert(cfg, Path(args.out), resume=args.resume, progress=not args.no_progress,
                       total_timesteps=args.timesteps)
    e = ref["expert"]
    print(f"expert {args.task}: mean {e['mean']:.1f} +- {e['stderr']:.1f} (std {e['std']:.1f}) over "
          f"{e['episodes']} episodes; reference ({ref['reference_policy']}) {ref['reference']['mean']:.1f}; "
          f"{ref['train']['timesteps']} env steps -> {args.out}")
    return 0


def _resolve_reference(task: str | None, policy: str | None):
    """reference.json for normalisation: the task's shipped one."""
    from chunkrl.shipped import shipped_reference

    if task is None:
        return None
    return shipped_reference(task)


def cmd_evaluate(args) -> int:
    from chunkrl.envs import make_env
    from chunkrl.evaluation.evaluate import run_episodes, write_eval
    from chunkrl.runtime.build import build_executor

    env = make_env(args.task, env_id=args.env_id)
    executor, desc = build_executor(args, env)
    result = run_episodes(env, executor, args.episodes, args.seed)
    reference = _resolve_reference(args.task, args.policy) if args.task else None
    summary = result.summary(reference)
    path = write_eval(Path(args.out), summary, {"task": args.task, "env_id": args.env_id, "seed": args.seed, **desc})
    norm = f", normalised {summary['normalized_mean']:.3f} +- {summary['normalized_stderr']:.3f}" if "normalized_mean" in summary else ""
    print(f"{desc['policy']} [{desc['executor']}]: return {summary['mean']:.2f} +- {summary['stderr']:.2f} "
          f"over {summary['episodes']} episodes{norm}; {summary['control_hz']:.2f} Hz; -> {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from chunkrl.envs import TASKS

    p = argparse.ArgumentParser(prog="chunkrl", description=(
        "Learn chunk-based policies (one query, H open-loop actions) from single-step experts, "
        "and run them with fixed or adaptive chunking."))
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)
    tasks = ", ".join(sorted(TASKS))

    t = sub.add_parser("train-expert", help="train a PPO expert (actor + critic V_o) for a task",
                       description="Train a PPO expert with the thesis's network for a task; resumable.")
    t.add_argument("--task", required=True, help=f"task name ({tasks})")
    t.add_argument("--out", required=True, help="run directory (must be new unless --resume)")
    t.add_argument("--resume", action="store_true", help="continue the run in --out from its latest checkpoint")
    t.add_argument("--timesteps", type=_positive_int, help="total environment steps (default: the task preset)")
    t.add_argument("--seed", type=int, help="seed (default 0)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.set_defaults(func=cmd_train_expert)

    e = sub.add_parser("evaluate", help="evaluate a policy with an executor; writes OUT/eval.json",
                       description="Evaluate a policy for N seeded episodes and write OUT/eval.json.")
    e.add_argument("--task", help=f"task name ({tasks})")
    e.add_argument("--env-id", help="any gymnasium id instead of --task (no normalisation)")
    e.add_argument("--policy", help="expert dir, SB3 .zip or chunk-policy dir (default: the shipped expert)")
    e.add_argument("--executor", default="single", choices=["single", "fixed", "repeat", "receding"],
                   help="how the policy is queried (default single)")
    e.add_argument("--H", type=_positive_int, help="chunk length for repeat / receding executors")
    e.add_argument("--n-action-steps", type=_positive_int, help="receding horizon: actions run per query")
    e.add_argument("--episodes", type=_positive_int, default=100, help="episodes (default 100)")
    e.add_argument("--seed", type=int, default=10_000, help="episode i uses seed + i (default 10000)")
    e.add_argument("--out", required=True, help="output directory for eval.json")
    e.set_defaults(func=cmd_evaluate)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "task", None) is None and getattr(args, "env_id", None) is None and args.command == "evaluate":
        parser.error("evaluate needs --task or --env-id")
    try:
        return int(args.func(args) or 0)
    except ChunkRLError as exc:
        print(f"chunkrl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("chunkrl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
