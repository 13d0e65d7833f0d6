"""Where the experts shipped inside the package live."""

from __future__ import annotations

from pathlib import Path

from chunkrl.errors import ChunkRLError

SHIPPED = Path(__file__).resolve().parent / "shipped"


def shipped_expert_dir(task: str) -> Path:
    path = SHIPPED / task / "expert"
    if not (path / "model.zip").is_file():
        raise ChunkRLError(f"no shipped expert for task {task!r} (looked in {path})")
    return path


def shipped_reference(task: str) -> dict:
    import json

    path = shipped_expert_dir(task) / "reference.json"
    if not path.is_file():
        raise ChunkRLError(f"shipped expert for {task!r} has no reference.json")
    return json.loads(path.read_text())
