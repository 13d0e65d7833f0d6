"""The light runtime: an exported bundle run by onnxruntime and numpy, no torch.

``OnnxBundle(dir)`` opens the networks of a bundle (``chunkrl export``) and gives the same
batched functions the torch side gives (``chunk``, ``expert_act``, ``v_o``, ``v_c``);
``OnnxBundle.executor(kind, ...)`` wraps them in the executors of
:mod:`chunkrl.runtime.executors`, whose ``act(obs) -> action`` is the per-tick API of a
control loop::

    bundle = OnnxBundle("bundle/")
    runner = bundle.executor("adaptive", rho=0.3)
    runner.reset()
    while running:
        apply(runner.act(read_sensors()))   # queries a network only when a plan runs out

The executors count queries, chunk usage and decisions exactly as in evaluation.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from chunkrl.errors import ChunkRLError
from chunkrl.runtime.executors import (AdaptiveExecutor, Executor, FixedChunkExecutor, SingleStepExecutor,
                                       VariableLengthExecutor)

FORMAT = "chunkrl-onnx-1"
KINDS = ("fixed", "receding", "single", "adaptive", "variable")


class OnnxBundle:
    """The networks of an exported bundle as numpy functions over batches (B, obs_dim)."""

    def __init__(self, path: str | Path, threads: int = 1):
        import onnxruntime as ort

        self.path = Path(path)
        try:
            self.manifest = json.loads((self.path / "manifest.json").read_text())
        except (OSError, ValueError) as exc:
            raise ChunkRLError(f"{self.path}: no readable manifest.json ({exc.__class__.__name__}); "
                               "not an exported bundle") from None
        if self.manifest.get("format") != FORMAT:
            raise ChunkRLError(f"{self.path}: bundle format {self.manifest.get('format')!r}, this runtime reads {FORMAT}")
        self.obs_dim, self.act_dim, self.H = (int(self.manifest[k]) for k in ("obs_dim", "act_dim", "H"))
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = opts.inter_op_num_threads = threads  # one small MLP per tick
        self._sessions = {}
        for name, file in self.manifest["files"].items():
            try:
                self._sessions[name] = ort.InferenceSession(str(self.path / file), opts,
                                                            providers=["CPUExecutionProvider"])
            except Exception as exc:  # onnxruntime raises its own kinds on a missing or corrupt file
                raise ChunkRLError(f"{self.path / file}: cannot open ({exc.__class__.__name__})") from None

    def has(self, name: str) -> bool:
        return name in self._sessions

    def _run(self, name: str, obs: np.ndarray) -> np.ndarray:
        if name not in self._sessions:
            raise ChunkRLError(f"bundle {self.path} has no {name} network (export it with its --expert/--value)")
        obs = np.asarray(obs, np.float32).reshape(-1, self.obs_dim)
        return self._sessions[name].run(None, {"obs": obs})[0]

    def chunk(self, obs: np.ndarray) -> np.ndarray:
        """pi^H: (B, obs_dim) -> (B, H, act_dim), clipped to the action bounds."""
        return self._run("chunk_policy", obs)

    def expert_act(self, obs: np.ndarray) -> np.ndarray:
        """pi*: (B, obs_dim) -> (B, act_dim), clipped."""
        return self._run("expert_actor", obs)

    def v_o(self, obs: np.ndarray) -> np.ndarray:
        """V_o: (B, obs_dim) -> (B,)."""
        return self._run("expert_value", obs)

    def v_c(self, obs: np.ndarray) -> np.ndarray:
        """V_c^h, h = 1..H: (B, obs_dim) -> (B, H)."""
        return self._run("chunked_value", obs)

    def executor(self, kind: str = "fixed", *, rho: float | None = None, n_action_steps: int | None = None,
                 H_max: int | None = None, scale: str = "max0") -> Executor:
        """A per-tick runner over this bundle (see the module docstring)."""
        if kind == "fixed":
            return FixedChunkExecutor(self.chunk)
        if kind == "receding":
            k = n_action_steps or 1
            if k > self.H:
                raise ChunkRLError(f"n_action_steps {k} exceeds the chunk size H = {self.H}")
            return FixedChunkExecutor(self.chunk, k)
        if kind == "single":
            return SingleStepExecutor(self.expert_act if self.has("expert_actor") else lambda o: self.chunk(o)[:, 0])
        if kind in ("adaptive", "variable"):
            if rho is None:
                raise ChunkRLError(f"the {kind} executor needs rho")
            for name in ("expert_actor", "expert_value", "chunked_value"):
                self._run(name, np.zeros((1, self.obs_dim), np.float32))  # a one-line error if one is missing
            if kind == "adaptive":
                return AdaptiveExecutor(self.expert_act, self.v_o, self.chunk, self.v_c, rho, scale)
            if H_max is not None and H_max > self.H:
                raise ChunkRLError(f"H_max {H_max} exceeds the bundle's H = {self.H}")
            return VariableLengthExecutor(self.expert_act, self.v_o, self.chunk, self.v_c, rho, H_max, scale)
        raise ChunkRLError(f"unknown executor {kind!r}; known: {', '.join(KINDS)}")
