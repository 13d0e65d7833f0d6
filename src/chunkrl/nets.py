"""Small MLP helpers shared by value networks and policies (safetensors on disk)."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Sequence

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from chunkrl.errors import ChunkRLError


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int) -> nn.Sequential:
    """Linear/ReLU stack: in -> hidden... -> out (ReLU between, none at the end)."""
    layers: list[nn.Module] = []
    last = in_dim
    for h in hidden:
        layers += [nn.Linear(last, h), nn.ReLU()]
        last = h
    layers.append(nn.Linear(last, out_dim))
    return nn.Sequential(*layers)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write to a temp file in the same dir, then rename: readers never see half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


@contextmanager
def atomic_dir(dest: Path) -> Iterator[Path]:
    """Build a directory beside ``dest`` (the yielded path) and move it in whole on success.

    An existing ``dest`` is replaced only once the new one is complete (moved aside, then
    deleted); on any error the partial build is removed and ``dest`` is left as it was.
    """
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=dest.parent, prefix=f".{dest.name}.partial-"))
    os.chmod(tmp, 0o755)  # mkdtemp's 0700 would become the directory's mode
    try:
        yield tmp
        old = None
        if dest.exists():
            old = Path(tempfile.mkdtemp(dir=dest.parent, prefix=f".{dest.name}.old-"))
            os.replace(dest, old)
        os.replace(tmp, dest)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def atomic_write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, default=str) + "\n").encode())


def save_module(module: nn.Module, path: Path, meta: dict) -> None:
    """Weights as safetensors (atomically) with ``meta`` (architecture) in the header."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    os.close(fd)
    try:
        state = {k: v.detach().contiguous().cpu() for k, v in module.state_dict().items()}
        save_file(state, tmp, metadata={"chunkrl": json.dumps(meta)})
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def read_meta(path: Path) -> dict:
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt") as f:
            return json.loads(f.metadata()["chunkrl"])
    except Exception as exc:
        raise ChunkRLError(f"{path} is not a readable chunkrl weights file ({exc.__class__.__name__})") from None


def load_state(path: Path) -> dict[str, torch.Tensor]:
    try:
        return load_file(str(path))
    except Exception as exc:
        raise ChunkRLError(f"{path} is not a readable weights file ({exc.__class__.__name__})") from None


def open_weights(path: Path, default_name: str, kind: str, what: str) -> tuple[Path, dict]:
    """Resolve a weights file (a directory means ``dir/default_name``) and check its kind."""
    path = Path(path)
    if path.is_dir():
        path = path / default_name
    if not path.is_file():
        raise ChunkRLError(f"no {what} at {path}")
    meta = read_meta(path)
    if meta.get("kind") != kind:
        raise ChunkRLError(f"{path} is not a {what} file")
    return path, meta
