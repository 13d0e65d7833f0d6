"""Run-directory provenance: what marks a recorded git commit "-dirty"."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from chunkrl.rundir import git_commit

pytestmark = pytest.mark.skipif(shutil.which("git") is None, reason="needs git")


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=repo, check=True, capture_output=True, text=True).stdout.strip()


@pytest.fixture
def repo(tmp_path: Path) -> Path:
    """A repo shaped like ours: the package under src/, a run's checkpoint under training/."""
    (tmp_path / "src" / "pkg").mkdir(parents=True)
    (tmp_path / "src" / "pkg" / "code.py").write_text("x = 1\n")
    (tmp_path / "pyproject.toml").write_text("[project]\nname = 'pkg'\n")
    (tmp_path / "training" / "run").mkdir(parents=True)
    (tmp_path / "training" / "run" / "model.zip").write_bytes(b"weights-0")
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "-c", "user.name=t", "-c", "user.email=t@t", "add", ".")
    _git(tmp_path, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "init")
    return tmp_path


def test_clean_tree_gives_bare_head(repo: Path):
    head = _git(repo, "rev-parse", "HEAD")
    assert git_commit(repo / "src" / "pkg") == head


def test_run_artefacts_do_not_mark_dirty(repo: Path):
    # A training run rewrites its own tracked checkpoint and appends to logs/ as it goes.
    (repo / "training" / "run" / "model.zip").write_bytes(b"weights-1")
    (repo / "logs").mkdir()
    (repo / "logs" / "train.log").write_text("update 1\n")
    assert not git_commit(repo / "src" / "pkg").endswith("-dirty")


@pytest.mark.parametrize("change", ["edit", "new_file", "pyproject"])
def test_code_changes_mark_dirty(repo: Path, change: str):
    if change == "edit":
        (repo / "src" / "pkg" / "code.py").write_text("x = 2\n")
    elif change == "new_file":
        (repo / "src" / "pkg" / "extra.py").write_text("y = 1\n")
    else:
        (repo / "pyproject.toml").write_text("[project]\nname = 'pkg'\nversion = '2'\n")
    assert git_commit(repo / "src" / "pkg") == _git(repo, "rev-parse", "HEAD") + "-dirty"


def test_outside_a_repo_is_unknown(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path.parent))  # even if tmp lies in a repo
    assert git_commit(tmp_path) == "unknown"
