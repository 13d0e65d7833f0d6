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


def read_reference(expert_dir: Path) -> dict | None:
    """An expert directory's reference.json (expert and reference-policy returns), or None."""
    import json

    path = Path(expert_dir) / "reference.json"
    return json.loads(path.read_text()) if path.is_file() else None


def shipped_reference(task: str) -> dict:
    ref = read_reference(shipped_expert_dir(task))
    if ref is None:
        raise ChunkRLError(f"shipped expert for {task!r} has no reference.json")
    return ref
