"""Where the cells of a sweep or a grid run: in this process (default) or as tasks on a Ray
cluster (SPEC 9).

A sweep cell is one distillation (``run_distill``) into its own run directory (a grid cell,
``chunkrl.evaluation.grid``, adds its V_c fit and evaluations). On Ray each cell
runs in a temporary directory on whichever node takes it, with the expert's files sent
along, and returns every file it wrote; the driver writes them under the sweep's
directory (built aside, renamed in whole), so a cluster needs no shared filesystem and
the sweep directory looks the same as after a local run. A cell is then atomic: one that
did not finish is run again from its start.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Iterator

from chunkrl.errors import ChunkRLError

if TYPE_CHECKING:
    from chunkrl.learners.distill import DistillConfig


@dataclass(frozen=True)
class Cell:
    """One sweep cell: a distillation and where its inputs come from."""

    name: str
    config: "DistillConfig"
    task: str | None
    env_id: str | None
    expert_path: str
    final_episodes: int
    reference: dict | None


def pack_files(path: Path) -> dict[str, bytes]:
    """A file, or every file under a directory, as {relative path: bytes} (to ship to a worker)."""
    path = Path(path)
    if path.is_file():
        return {path.name: path.read_bytes()}
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def unpack_files(files: dict[str, bytes], root: Path) -> None:
    """Write :func:`pack_files`'s output under ``root``; paths that would leave it are refused."""
    for rel, data in files.items():
        if Path(rel).is_absolute() or ".." in Path(rel).parts:
            raise ChunkRLError(f"refusing to write {rel} outside {root}")
        dest = root / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_bytes(data)


def run_isolated(cell, expert_files: dict[str, bytes], run, configs: tuple[str, ...]) -> dict:
    """A Ray worker's shell around ``run(out_dir, expert_path) -> result``: a temporary
    directory with its own copy of the expert, every file written sent back, and the
    ``configs`` pointing at the driver's expert instead of the worker's copy."""
    import torch

    torch.set_num_threads(1)  # one cell per CPU (cli.py: one thread is fastest for these MLPs)
    with tempfile.TemporaryDirectory(prefix="chunkrl-cell-") as d:
        src = Path(cell.expert_path)
        expert = Path(d) / "expert" / src.name
        if len(expert_files) == 1 and src.suffix == ".zip":
            expert.parent.mkdir(parents=True)
            expert.write_bytes(next(iter(expert_files.values())))
        else:
            expert.mkdir(parents=True)
            unpack_files(expert_files, expert)
        result = run(Path(d) / "run", expert)
        files = pack_files(Path(d) / "run")
    for rel in configs:
        meta = json.loads(files[rel])
        meta["expert"] = str(cell.expert_path)
        files[rel] = (json.dumps(meta, indent=2) + "\n").encode()
    return {"name": cell.name, "files": files, "result": result}


def run_cell_isolated(cell: Cell, expert_files: dict[str, bytes]) -> dict:
    """One sweep cell on a Ray worker (see :func:`run_isolated`)."""
    from chunkrl.learners.run import run_distill

    return run_isolated(cell, expert_files, lambda out, expert: run_distill(
        cell.config, out, cell.task, cell.env_id, expert, cell.final_episodes, reference=cell.reference),
        ("config.json",))


def write_cell(out: Path, done: dict) -> Path:
    """Write a finished cell's files under ``out``: built beside it, renamed in whole."""
    from chunkrl.nets import atomic_dir

    dest = Path(out) / done["name"]
    with atomic_dir(dest) as tmp:  # replaces an interrupted local attempt of the same cell
        unpack_files(done["files"], tmp)
    return dest


def run_on_ray(cells: list, address: str | None, worker=None) -> Iterator[dict]:
    """Submit every cell as a Ray task (one CPU each) running ``worker(cell, expert_files)``
    (default :func:`run_cell_isolated`); yield each result as it finishes.

    ``address`` None starts a local Ray instance on this machine; otherwise it is passed to
    ``ray.init`` ("auto" joins the cluster this machine belongs to, "ray://host:10001" a
    remote one). Workers need chunkrl installed; the experts travel with the tasks.
    """
    try:
        import ray
    except ImportError:
        raise ChunkRLError("--ray needs Ray (pip install 'ray>=2.9')") from None
    started = not ray.is_initialized()
    if started:
        try:
            ray.init(address=address, include_dashboard=False, log_to_driver=False,
                     **({"object_store_memory": 200 * 2**20} if address is None else {}))
        except Exception as exc:  # ConnectionError and Ray's own kinds
            raise ChunkRLError(f"cannot start or reach Ray at {address or 'a local instance'}: "
                               f"{exc.__class__.__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from None
    try:
        task = ray.remote(num_cpus=1)(worker or run_cell_isolated)
        experts = {}
        pending = []
        for cell in cells:
            if cell.expert_path not in experts:  # each expert's files go into the object store once
                experts[cell.expert_path] = ray.put(pack_files(Path(cell.expert_path)))
            pending.append(task.remote(cell, experts[cell.expert_path]))
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            try:
                yield ray.get(ready[0])
            except ray.exceptions.RayTaskError as exc:
                cause = exc.cause if getattr(exc, "cause", None) is not None else exc
                raise ChunkRLError(f"a sweep cell failed on Ray: {cause.__class__.__name__}: "
                                   f"{str(cause).splitlines()[0] if str(cause) else ''}") from None
    finally:
        if started:
            ray.shutdown()


def make_cell(name: str, cfg: "DistillConfig", task, env_id, expert_path: Path, final_episodes: int, reference) -> Cell:
    return Cell(name, cfg, task, env_id, str(Path(expert_path).resolve()), final_episodes, reference)
