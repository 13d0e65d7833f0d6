"""Run directories: refuse to clobber, record the resolved config and git commit."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import time
from pathlib import Path

from chunkrl.errors import ChunkRLError
from chunkrl.nets import atomic_write_json


_PACKAGE_DIR = Path(__file__).resolve().parent


def git_commit(package_dir: Path = _PACKAGE_DIR) -> str:
    """HEAD, with "-dirty" when the code that runs differs from it: the package's own files
    (tracked or not) and the repo's pyproject.toml. Nothing else counts, because a run writes
    its checkpoints and logs into tracked files of the same repo (training/, logs/), and those
    made every resume's record "-dirty" whatever code it ran."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=package_dir, capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", ".", ":(top)pyproject.toml"],
            cwd=package_dir, capture_output=True, text=True, timeout=5,
        )
        if out.returncode == 0:
            return out.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return "unknown"


def prepare_out(out: Path, resume: bool = False, marker: str = "config.json") -> bool:
    """Create ``out``; return True when resuming. An existing run without --resume is an error."""
    out = Path(out)
    exists = out.exists() and any(out.iterdir()) if out.exists() else False
    if exists and not resume:
        raise ChunkRLError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
    if out.exists() and not out.is_dir():
        raise ChunkRLError(f"{out} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    return exists and (out / marker).exists()


def write_config(out: Path, config, **extra) -> None:
    body = dataclasses.asdict(config) if dataclasses.is_dataclass(config) else dict(config)
    atomic_write_json(Path(out) / "config.json", {
        "config": body, "git_commit": git_commit(),
        "written_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **extra})


def record_change(out: Path, config, from_timesteps: int, **change) -> None:
    """Rewrite a run's config.json for a changed setting, keeping its history.

    The old file's extra keys stay, and ``changed`` gains one entry saying what changed,
    from which step and under which commit -- so a run resumed with a new budget still
    says how it was made (the first rewrite lost its hand-written ``changed`` list).
    """
    path = Path(out) / "config.json"
    old = json.loads(path.read_text())
    meta = {k: v for k, v in old.items() if k not in ("config", "git_commit", "written_at", "changed")}
    meta.setdefault("created", {"git_commit": old.get("git_commit"), "written_at": old.get("written_at")})
    entry = {"from_timesteps": int(from_timesteps), **change,
             "git_commit": git_commit(), "at": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    write_config(out, config, **meta, changed=[*old.get("changed", []), entry])
