"""Build an executor from CLI arguments (policy path + executor name)."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np

from chunkrl.errors import ChunkRLError
from chunkrl.runtime.executors import ActionRepeatExecutor, Executor, FixedChunkExecutor, SingleStepExecutor


def is_chunk_policy_dir(path: Path) -> bool:
    return Path(path).is_dir() and (Path(path) / "policy.safetensors").is_file()


def policy_obs_dim(path: Path) -> int:
    """How many values the policy at ``path`` observes: an exported bundle, a chunk-policy
    directory, an expert directory or an SB3 ``.zip``."""
    from chunkrl.experts.expert import load_expert
    from chunkrl.policies.chunk_policy import ChunkPolicy

    path = Path(path)
    if (path / "manifest.json").is_file():
        return int(json.loads((path / "manifest.json").read_text())["obs_dim"])
    if is_chunk_policy_dir(path):
        return ChunkPolicy.load(path).obs_dim
    zip_path = path / "model.zip" if path.is_dir() else path
    shape = _sb3_obs_shape(zip_path) if zip_path.suffix == ".zip" and zip_path.is_file() else None
    if shape is not None:  # read from the zip's metadata: no second load of the weights
        return int(np.prod(shape))
    return load_expert(path).obs_dim


def _sb3_obs_shape(zip_path: Path) -> list[int] | None:
    """The observation shape an SB3 zip records in its ``data`` JSON (``observation_space``'s
    ``_shape``), or None when it does not (then the caller loads the model to find out)."""
    import zipfile

    try:
        with zipfile.ZipFile(zip_path) as z:
            shape = json.loads(z.read("data")).get("observation_space", {}).get("_shape")
    except (zipfile.BadZipFile, KeyError, ValueError):
        return None
    return [int(n) for n in shape] if isinstance(shape, list) else None


def make_policy_env(task: str | None, policy: Path | None, *, env_id: str | None = None, **kwargs) -> gym.Env:
    """The task's env as ``policy`` was trained on it (``policy_env_kwargs``: the humanoid's body
    and observation), with ``kwargs`` (a level, a render mode) on top. A command that loads a
    policy or expert into one env builds it here (grid and sweep once built the task's default env,
    and a 65-value expert failed to load in it); one that builds several (an env factory) reads
    ``policy_env_kwargs`` once instead, since it may load the policy."""
    from chunkrl.envs import make_env

    return make_env(task, env_id=env_id, **{**policy_env_kwargs(task, policy), **kwargs})


def policy_env_kwargs(task: str | None, policy: Path | None) -> dict:
    """The task env's settings that give ``policy`` the observation and body it was trained on:
    the humanoid's 65-value observation (the stone behind the target) for a 65-value policy, and
    the body its run recorded (``policy_body``); {} for other tasks (the task's default env, and a
    mismatch is reported where the policy is loaded)."""
    if task != "humanoid" or policy is None or not Path(policy).exists():
        return {}
    from chunkrl.envs.humanoid_stones.task import OBS_DIM_BEHIND

    kwargs = {"observe_behind": True} if policy_obs_dim(Path(policy)) == OBS_DIM_BEHIND else {}
    body = policy_body(Path(policy))
    if body is not None:
        kwargs["body"] = body
    # the paper's target rule is another task version, so a policy trained on it walks on it; the other task rules
    # (TASK_RULES: reward and reset details) stay the task's defaults unless given
    if policy_setting(Path(policy), "advance") == "paper":
        kwargs["advance"] = "paper"
    return kwargs


def policy_body(policy: Path) -> str | None:
    """The humanoid body a policy was trained on (``policy_setting`` "body"; a run configured before the field: "v1",
    experts/ppo.py ``read_run_config``). None when nothing says (the env's default body is used)."""
    return policy_setting(policy, "body")


def policy_setting(policy: Path, name: str) -> str | None:
    """A humanoid env setting (``body``, ``advance``) a policy was trained with, from the config.json of its
    directory (or of the directory a model.zip lies in): a PPO expert run's field (read as experts/ppo.py
    ``read_run_config`` reads old configs), or a chunk policy's expert's; for an exported bundle, what its manifest
    records. None when nothing says."""
    folder = policy if policy.is_dir() else policy.parent
    if (folder / "manifest.json").is_file():
        return json.loads((folder / "manifest.json").read_text()).get("env_kwargs", {}).get(name)
    if (folder / "switch.json").is_file():  # a climb switch (experts/switch.py) walks on its base's env
        from chunkrl.experts.switch import read_switch

        return policy_setting(read_switch(folder)[0], name)
    if (folder / "offset.json").is_file():  # so does a climb offset (experts/climb_offset.py)
        from chunkrl.experts.climb_offset import read_offset

        return policy_setting(read_offset(folder)[0], name)
    path = folder / "config.json"
    if not path.is_file():
        return None
    try:
        meta = json.loads(path.read_text())
    except ValueError:
        return None
    if meta.get("kind") == "ppo-expert":
        from chunkrl.experts.ppo import read_run_config

        return getattr(read_run_config(folder), name)
    expert = meta.get("expert")
    if expert and Path(expert).exists() and Path(expert).resolve() != folder.resolve():
        return policy_setting(Path(expert), name)
    return None


def expert_path_for(args, chunk_dir: Path | None) -> Path:
    """The single-step expert: --expert, else the one a chunk policy was distilled from, else shipped."""
    from chunkrl.shipped import shipped_expert_dir

    if getattr(args, "expert", None):
        return Path(args.expert)
    if chunk_dir is not None:
        cfg = json.loads((chunk_dir / "config.json").read_text()) if (chunk_dir / "config.json").is_file() else {}
        if cfg.get("expert"):
            return Path(cfg["expert"])
    if args.task is None:
        raise ChunkRLError("give --expert (no shipped expert for an --env-id)")
    return shipped_expert_dir(args.task)


def build_executor(args, env: gym.Env) -> tuple[Executor, dict]:
    from chunkrl.experts.expert import load_expert
    from chunkrl.policies.chunk_policy import ChunkPolicy

    chunk_dir = None
    if getattr(args, "executor", None) is None:  # render's default: how the policy is meant to run
        args.executor = "fixed" if args.policy is not None and is_chunk_policy_dir(Path(args.policy)) else "single"
    if args.policy is not None:
        path = Path(args.policy)
        if not path.exists():
            raise ChunkRLError(f"no such policy: {path}")
        if (path / "manifest.json").is_file():
            return _bundle_executor(args, env, path)
        if is_chunk_policy_dir(path):
            chunk_dir = path
    if chunk_dir is None:  # a single-step expert
        path = expert_path_for(args, None) if args.policy is None else Path(args.policy)
        expert = load_expert(path, env)
        desc = {"policy": str(path), "expert": str(path)}
        if args.executor == "single":
            return SingleStepExecutor(expert.act), {**desc, "executor": "single"}
        if args.executor == "repeat":
            if args.H is None:
                raise ChunkRLError("--executor repeat needs --H")
            return ActionRepeatExecutor(expert.act, args.H), {**desc, "executor": "repeat", "H": args.H}
        raise ChunkRLError(f"executor {args.executor!r} needs a chunk policy; {path} is a single-step expert")
    policy = ChunkPolicy.load(chunk_dir)
    if env.observation_space.shape != (policy.obs_dim,) or env.action_space.shape != (policy.act_dim,):
        raise ChunkRLError(f"chunk policy {chunk_dir} has obs/act dims ({policy.obs_dim}, {policy.act_dim}); "
                           f"the env has {env.observation_space.shape}, {env.action_space.shape}")
    desc = {"policy": str(chunk_dir), "H": policy.H}
    try:
        desc["expert"] = str(expert_path_for(args, chunk_dir))  # its reference.json normalises returns
    except ChunkRLError:
        pass
    if args.H is not None and args.H != policy.H and args.executor in ("fixed",):
        raise ChunkRLError(f"--H {args.H} differs from the chunk policy's H = {policy.H}")
    if args.executor == "fixed":
        return FixedChunkExecutor(policy.predict_chunk), {**desc, "executor": "fixed"}
    if args.executor == "receding":
        k = args.n_action_steps or 1
        if k > policy.H:
            raise ChunkRLError(f"--n-action-steps {k} exceeds the chunk size H = {policy.H}")
        return FixedChunkExecutor(policy.predict_chunk, k), {**desc, "executor": "receding", "n_action_steps": k}
    if args.executor == "single":
        return SingleStepExecutor(lambda o: policy.predict_chunk(o)[:, 0]), {**desc, "executor": "single"}
    if args.executor in ("adaptive", "variable"):
        from chunkrl.value.chunked_value import ChunkedValue
        from chunkrl.value.run import make_adaptive, with_fitted_v_o

        if args.value is None or args.rho is None:
            raise ChunkRLError(f"--executor {args.executor} needs --value DIR and --rho")
        if not 0.0 < args.rho < 1.0:
            raise ChunkRLError(f"rho must be in (0, 1), got {args.rho}")
        expert = with_fitted_v_o(load_expert(expert_path_for(args, chunk_dir), env), Path(args.value))
        ex = make_adaptive(args.executor, expert, policy, ChunkedValue.load(Path(args.value)), args.rho,
                           args.H_max, args.scale)
        return ex, {**desc, "executor": args.executor, "rho": args.rho, "H_max": args.H_max, "scale": args.scale}
    if args.executor == "repeat":
        expert = load_expert(expert_path_for(args, chunk_dir), env)
        H = args.H or policy.H
        return ActionRepeatExecutor(expert.act, H), {**desc, "executor": "repeat", "H": H, "policy": "expert"}
    raise ChunkRLError(f"unknown executor {args.executor!r}")


def _bundle_executor(args, env: gym.Env, path: Path) -> tuple[Executor, dict]:
    """An exported bundle (chunkrl export) run by the torch-free ONNX runtime."""
    from chunkrl.deploy.runtime import OnnxBundle

    bundle = OnnxBundle(path)
    if env.observation_space.shape != (bundle.obs_dim,) or env.action_space.shape != (bundle.act_dim,):
        raise ChunkRLError(f"bundle {path} has obs/act dims ({bundle.obs_dim}, {bundle.act_dim}); "
                           f"the env has {env.observation_space.shape}, {env.action_space.shape}")
    opts = {k: getattr(args, k, None) for k in ("rho", "n_action_steps", "H_max")}
    opts["scale"] = getattr(args, "scale", None) or "max0"
    if args.executor in ("adaptive", "variable") and opts["rho"] is None:
        raise ChunkRLError(f"--executor {args.executor} needs --rho")
    ex = bundle.executor(args.executor, **opts)
    desc = {"policy": str(path), "runtime": "onnx", "H": bundle.H, "executor": args.executor}
    if "expert" in bundle.manifest["sources"]:
        desc["expert"] = bundle.manifest["sources"]["expert"]  # its reference.json normalises returns
    if args.executor in ("adaptive", "variable"):
        desc.update(rho=opts["rho"], H_max=opts["H_max"], scale=opts["scale"])
    return ex, desc
