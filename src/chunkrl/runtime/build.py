"""Build an executor from CLI arguments (policy path + executor name)."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym

from chunkrl.errors import ChunkRLError
from chunkrl.runtime.executors import ActionRepeatExecutor, Executor, SingleStepExecutor


def build_executor(args, env: gym.Env) -> tuple[Executor, dict]:
    from chunkrl.experts.expert import load_expert
    from chunkrl.shipped import shipped_expert_dir

    if args.policy is None:
        if args.task is None:
            raise ChunkRLError("--env-id needs --policy (there is no shipped expert for it)")
        path = shipped_expert_dir(args.task)
    else:
        path = Path(args.policy)
        if not path.exists():
            raise ChunkRLError(f"no such policy: {path}")
    expert = load_expert(path, env)
    expert.check_env(env)
    if args.executor == "single":
        return SingleStepExecutor(expert.act), {"policy": str(path), "executor": "single"}
    if args.executor == "repeat":
        if args.H is None:
            raise ChunkRLError("--executor repeat needs --H")
        return ActionRepeatExecutor(expert.act, args.H), {"policy": str(path), "executor": "repeat", "H": args.H}
    raise ChunkRLError(f"executor {args.executor!r} needs a chunk policy; {path} is a single-step expert")
