"""Export pi^H, the expert (pi*, V_o) and V_c to ONNX: a bundle the torch-free runtime runs.

A bundle directory holds ``chunk_policy.onnx`` (obs (B, obs_dim) -> chunk (B, H, act_dim),
clipped to the action bounds, as ``ChunkPolicy.predict_chunk``), and when available
``expert_actor.onnx`` (-> action (B, act_dim), clipped, as ``Expert.act``),
``expert_value.onnx`` (-> V_o (B,)), ``chunked_value.onnx`` (-> V_c^h (B, H), as the
executors consume it), plus ``manifest.json``: shapes, bounds, H, gamma, where each network
came from, and the largest difference between each ONNX network and its torch original on
a probe batch, measured at export (an export that does not reproduce torch is an error).
"""

from __future__ import annotations

import hashlib
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from chunkrl.deploy.runtime import FORMAT
from chunkrl.errors import ChunkRLError
from chunkrl.nets import atomic_dir, atomic_write_json

TOLERANCE = 1e-4
"""Largest |ONNX - torch| accepted on the probe batch, relative to the largest |output| when that
is above 1 (float32 networks agree to ~1e-6 of their scale; the humanoid's V_o, ~600, to 1.2e-4)."""


class _Clipped(nn.Module):
    """``net``'s output reshaped to ``shape`` (batch first) and clipped to the action box."""

    def __init__(self, net: nn.Module, low: np.ndarray, high: np.ndarray, shape: tuple[int, ...]):
        super().__init__()
        self.net, self.shape = net, shape
        self.register_buffer("low", torch.as_tensor(np.asarray(low, np.float32)))
        self.register_buffer("high", torch.as_tensor(np.asarray(high, np.float32)))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.maximum(torch.minimum(self.net(obs).reshape(-1, *self.shape), self.high), self.low)


class _Flat(nn.Module):
    """(B, 1) -> (B,): V_o as ``Expert.value`` returns it."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs).reshape(-1)


def _export(module: nn.Module, obs_dim: int, path: Path, probe: np.ndarray) -> float:
    """Write ``module`` as ONNX with a dynamic batch; returns max |ONNX - torch| on ``probe``."""
    import onnxruntime as ort

    module = module.eval()
    example = torch.zeros(2, obs_dim)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with warnings.catch_warnings():  # torch.export's deprecation notices about its own internals
            warnings.simplefilter("ignore", FutureWarning)
            torch.onnx.export(module, (example,), str(tmp), input_names=["obs"], output_names=["out"],
                              dynamic_shapes=({0: torch.export.Dim("batch")},), dynamo=True, verbose=False,
                              external_data=False)  # one self-contained file per network (~1 MB for 5 x 256)
    except Exception as exc:  # torch.export / onnxscript raise many kinds, with pages of detail
        tmp.unlink(missing_ok=True)
        raise ChunkRLError(f"ONNX export of {path.name} failed: {exc.__class__.__name__}: "
                           f"{str(exc).strip().splitlines()[0][:200]}") from None
    session = ort.InferenceSession(str(tmp), providers=["CPUExecutionProvider"])
    got = session.run(None, {"obs": probe})[0]
    with torch.no_grad():
        want = module(torch.as_tensor(probe)).numpy()
    if got.shape != want.shape:
        tmp.unlink(missing_ok=True)
        raise ChunkRLError(f"ONNX export of {path.name} gives shape {got.shape}, torch {want.shape}")
    diff = float(np.abs(got - want).max())
    allowed = TOLERANCE * max(1.0, float(np.abs(want).max()))  # values run to hundreds: float32 rounding scales
    if not diff <= allowed:
        tmp.unlink(missing_ok=True)
        raise ChunkRLError(f"ONNX export of {path.name} is {diff:.2e} off torch (tolerance {allowed:.1e})")
    tmp.replace(path)
    return diff


def export_bundle(out: Path, policy_dir: Path, expert_path: Path | None = None, value_dir: Path | None = None,
                  env=None, probe_seed: int = 0, env_kwargs: dict | None = None) -> dict:
    """Write the bundle for the chunk policy in ``policy_dir`` (and its expert and V_c) to ``out``.

    ``env`` (optional) supplies probe observations from real resets and checks shapes;
    otherwise the probe is Gaussian noise. ``env_kwargs``: the task env's settings the policy
    was trained under (the humanoid's body and observation, runtime/build.py
    ``policy_env_kwargs``), recorded in the manifest so that a bundle copied away from its run
    still gets the env it was trained on. Returns the manifest.
    """
    from chunkrl.policies.chunk_policy import ChunkPolicy

    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise ChunkRLError(f"{out} is not empty; choose another --out")
    policy = ChunkPolicy.load(Path(policy_dir))
    rng = np.random.default_rng(probe_seed)
    probe = rng.standard_normal((64, policy.obs_dim)).astype(np.float32)
    if env is not None:
        if env.observation_space.shape != (policy.obs_dim,):
            raise ChunkRLError(f"the policy observes ({policy.obs_dim},), the env {env.observation_space.shape}")
        resets = [np.asarray(env.reset(seed=probe_seed + i)[0], np.float32) for i in range(32)]
        probe = np.concatenate([np.stack(resets), probe[:32]])
    with atomic_dir(out) as tmp:  # built aside, moved in whole (an empty ``out`` is replaced)
        manifest = _write_bundle(tmp, policy, Path(policy_dir), probe, expert_path, value_dir, env, env_kwargs or {})
    return manifest


def _write_bundle(out: Path, policy, policy_dir: Path, probe: np.ndarray, expert_path, value_dir, env,
                  env_kwargs: dict) -> dict:
    from chunkrl.experts.expert import load_expert

    files, diffs, sources = {}, {}, {"policy": str(policy_dir.resolve())}
    shape = (policy.H, policy.act_dim)
    pol = _Clipped(_Raw(policy), policy.act_low.numpy(), policy.act_high.numpy(), shape)
    files["chunk_policy"] = "chunk_policy.onnx"
    diffs["chunk_policy"] = _export(pol, policy.obs_dim, out / files["chunk_policy"], probe)
    gamma = None
    if expert_path is not None:
        expert = load_expert(Path(expert_path), env)
        if (expert.obs_dim, expert.act_dim) != (policy.obs_dim, policy.act_dim):
            raise ChunkRLError(f"expert {expert_path} has obs/act dims ({expert.obs_dim}, {expert.act_dim}), "
                               f"the policy ({policy.obs_dim}, {policy.act_dim})")
        sources["expert"] = str(Path(expert_path).resolve())
        if expert.actor is not None:
            files["expert_actor"] = "expert_actor.onnx"
            diffs["expert_actor"] = _export(_Clipped(expert.actor, expert.act_low, expert.act_high, (expert.act_dim,)),
                                            expert.obs_dim, out / files["expert_actor"], probe)
        if value_dir is not None:
            from chunkrl.value.run import with_fitted_v_o

            expert = with_fitted_v_o(expert, Path(value_dir))
        if expert.critic is not None:
            files["expert_value"] = "expert_value.onnx"
            diffs["expert_value"] = _export(_Flat(expert.critic), expert.obs_dim, out / files["expert_value"], probe)
            gamma = expert.gamma
    if value_dir is not None:
        from chunkrl.value.chunked_value import ChunkedValue

        vc = ChunkedValue.load(Path(value_dir))
        if vc.H != policy.H or vc.obs_dim != policy.obs_dim:
            raise ChunkRLError(f"chunked value {value_dir} has H = {vc.H}, obs {vc.obs_dim}; the policy H = {policy.H}")
        if vc.target != "value":
            raise ChunkRLError(f"chunked value {value_dir} predicts {vc.target}; export supports target=value")
        sources["chunked_value"] = str(Path(value_dir).resolve())
        files["chunked_value"] = "chunked_value.onnx"
        diffs["chunked_value"] = _export(vc.net, vc.obs_dim, out / files["chunked_value"], probe)
    manifest = {
        "format": FORMAT, "obs_dim": policy.obs_dim, "act_dim": policy.act_dim, "H": policy.H,
        "act_low": policy.act_low.tolist(), "act_high": policy.act_high.tolist(), "gamma": gamma,
        "files": files, "sha256": {k: _sha256(out / f) for k, f in files.items()},
        "max_abs_diff_vs_torch": diffs, "probe_rows": int(len(probe)), "sources": sources, "env_kwargs": env_kwargs,
        "torch": torch.__version__, "written_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    atomic_write_json(out / "manifest.json", manifest)
    return manifest


class _Raw(nn.Module):
    """ChunkPolicy.forward (squashed, not yet clipped), flat: (B, obs_dim) -> (B, H * act_dim)."""

    def __init__(self, policy):
        super().__init__()
        self.policy = policy

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.policy(obs).reshape(obs.shape[0], -1)


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
