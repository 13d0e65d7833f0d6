"""task x H x rho x seed in one command and one table (SPEC 9), locally or on Ray.

A grid cell is one (task, H, seed): distil pi^H from the task's shipped expert
(``policy/``), fit V_c for it (``value/``, Eq. 5.1), then evaluate the chunk alone and the
adaptive executors at every rho on the same episodes (``grid.json``). Locally a cell runs
in ``OUT/<task>-H<H>-s<seed>/`` and a killed grid goes on where it stopped (finished
stages are kept, a distillation resumes); on Ray each cell is one task in a temporary
directory whose files come back to the driver (``chunkrl.evaluation.cells``). All cells'
rows are merged into ``grid.csv`` / ``grid.md`` with a table over seeds.
"""

from __future__ import annotations

import csv
import io
import json
import shutil
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from chunkrl.errors import ChunkRLError
from chunkrl.evaluation.stats import over_runs
from chunkrl.nets import atomic_write_bytes, atomic_write_json

if TYPE_CHECKING:
    from chunkrl.learners.distill import DistillConfig
    from chunkrl.value.chunked_value import ChunkedValueConfig

COLUMNS = ["task", "H", "seed", "executor", "rho", "normalized_mean", "normalized_stderr", "mean", "stderr",
           "episodes", "chunk_usage", "control_hz", "scale"]


@dataclass(frozen=True)
class GridCell:
    """One (task, H, seed): how to distil, how to fit V_c, what to evaluate."""

    name: str
    task: str
    distill: "DistillConfig"
    value: "ChunkedValueConfig"
    rhos: tuple[float, ...]
    executors: tuple[str, ...]
    episodes: int
    scale: str
    expert_path: str
    reference: dict | None


def run_grid_cell(cell: GridCell, root: Path, expert_path: Path) -> list[dict]:
    """The three stages of one cell under ``root``, skipping those already finished."""
    from chunkrl.evaluation.evaluate import run_episodes
    from chunkrl.experts.expert import load_expert
    from chunkrl.learners.run import run_distill
    from chunkrl.policies.chunk_policy import ChunkPolicy
    from chunkrl.runtime.executors import FixedChunkExecutor
    from chunkrl.value.chunked_value import ChunkedValue
    from chunkrl.value.run import make_adaptive, run_fit_value, with_fitted_v_o

    root = Path(root)
    if (root / "grid.json").is_file():
        return json.loads((root / "grid.json").read_text())["rows"]
    dcfg, vcfg = cell.distill, cell.value
    if not (root / "policy" / "eval.json").is_file():
        run_distill(dcfg, root / "policy", cell.task, None, expert_path, cell.episodes, reference=cell.reference,
                    resume=True)
    if not (root / "value" / "fit.json").is_file():
        shutil.rmtree(root / "value", ignore_errors=True)  # an interrupted fit is redone (minutes at most)
        run_fit_value(root / "policy", root / "value", cell.task, None, expert_path, vcfg)
    from chunkrl.runtime.build import make_policy_env

    env = make_policy_env(cell.task, Path(expert_path))  # a 65-value expert: its observation
    policy = ChunkPolicy.load(root / "policy")
    vc = ChunkedValue.load(root / "value")
    expert = with_fitted_v_o(load_expert(expert_path, env), root / "value")
    seed = 2_000_000 + dcfg.seed  # the distillation's final evaluation seeds: one set of episodes for all rows
    base = {"task": cell.task, "H": dcfg.H, "seed": dcfg.seed, "scale": cell.scale}

    def row(executor, rho, ex):
        s = run_episodes(env, ex, cell.episodes, seed).summary(cell.reference)
        return {**base, "executor": executor, "rho": rho, **{k: s.get(k) for k in COLUMNS if k in s}}

    rows = [row("fixed", None, FixedChunkExecutor(policy.predict_chunk))]
    for kind in cell.executors:
        for rho in cell.rhos:
            rows.append(row(kind, rho, make_adaptive(kind, expert, policy, vc, rho, None, cell.scale)))
    atomic_write_json(root / "grid.json", {"cell": asdict(cell), "rows": rows})
    return rows


def run_grid_cell_isolated(cell: GridCell, expert_files: dict[str, bytes]) -> dict:
    """One grid cell on a Ray worker (see ``cells.run_isolated``)."""
    from chunkrl.evaluation.cells import run_isolated

    return run_isolated(cell, expert_files, lambda out, expert: run_grid_cell(cell, out, expert),
                        ("policy/config.json", "value/config.json"))


def _point_value_at_its_policy(cell_dir: Path) -> None:
    """After a Ray cell lands: value/config.json names the policy where it now lies."""
    path = cell_dir / "value" / "config.json"
    meta = json.loads(path.read_text())
    meta["policy"] = str((cell_dir / "policy").resolve())
    atomic_write_json(path, meta)


def run_grid(args) -> tuple[Path, Path]:
    from chunkrl.cli import _distill_config, _reference_or_none
    from chunkrl.envs import task_spec
    from chunkrl.evaluation.cells import run_on_ray, write_cell
    from chunkrl.shipped import shipped_expert_dir
    from chunkrl.value.chunked_value import ChunkedValueConfig

    out = Path(args.out)
    for rho in args.rho:
        if not 0.0 < rho < 1.0:
            raise ChunkRLError(f"rho must be in (0, 1), got {rho}")
    cells = []
    for task in args.tasks:
        task_spec(task)
        expert = shipped_expert_dir(task)
        reference = _reference_or_none(task, expert)
        scale = args.scale
        if scale == "auto":  # Algorithm 2's rho max(V_o, 0) is 0 for all-negative values (Pendulum)
            scale = "abs" if reference is not None and reference["expert"]["mean"] < 0 else "max0"
        for seed in args.seeds:
            for H in args.H:
                dcfg = replace(_distill_config(args, H, args.learner), seed=seed)
                vcfg = ChunkedValueConfig(episodes=args.value_episodes, seed=seed)
                cells.append(GridCell(f"{task}-H{H}-s{seed}", task, dcfg, vcfg, tuple(args.rho),
                                      tuple(args.executors), args.episodes, scale, str(expert.resolve()), reference))
    out.mkdir(parents=True, exist_ok=True)
    todo = []
    for cell in cells:
        if (out / cell.name / "grid.json").is_file():
            print(f"{cell.name}: done already, kept", flush=True)
        elif args.ray is None:
            rows = run_grid_cell(cell, out / cell.name, Path(cell.expert_path))
            print(f"{cell.name}: {_brief(rows)}", flush=True)
        else:
            todo.append(cell)
    if todo:
        print(f"{len(todo)} grid cells to Ray ({'local instance' if args.ray == 'local' else args.ray})", flush=True)
        for done in run_on_ray(todo, None if args.ray == "local" else args.ray, worker=run_grid_cell_isolated):
            _point_value_at_its_policy(write_cell(out, done))
            print(f"{done['name']}: {_brief(done['result'])}", flush=True)
    return write_grid_table(out)


def _brief(rows: list[dict]) -> str:
    parts = []
    for r in rows:
        what = r["executor"] if r["rho"] is None else f"{r['executor']} rho {r['rho']:g}"
        parts.append(f"{what} {r.get('normalized_mean', float('nan')):.3f} at {r['control_hz']:.2f} Hz")
    return "; ".join(parts)


def write_grid_table(out: Path) -> tuple[Path, Path]:
    rows = [r for g in sorted(Path(out).glob("*/grid.json")) for r in json.loads(g.read_text())["rows"]]
    if not rows:
        raise ChunkRLError(f"no finished grid cells under {out}")
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    csv_path = Path(out) / "grid.csv"
    atomic_write_bytes(csv_path, buf.getvalue().encode())
    fmt = lambda v, p=3: "-" if v is None else f"{v:.{p}f}"
    lines = ["| task | H | seed | executor | rho | normalised return +- s.e. | chunk usage | control Hz |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        rho = "-" if r["rho"] is None else f"{r['rho']:g}"
        lines.append(f"| {r['task']} | {r['H']} | {r['seed']} | {r['executor']} | {rho} | "
                     f"{fmt(r.get('normalized_mean'))} +- {fmt(r.get('normalized_stderr'))} | "
                     f"{fmt(r['chunk_usage'], 2)} | {fmt(r['control_hz'], 2)} |")
    groups = over_runs(rows, ("task", "H", "executor", "rho"))
    if any(s["runs"] > 1 for *_, s in groups):
        lines += ["", "Over seeds (mean of the runs +- s.e. across runs):", "",
                  "| task | H | executor | rho | runs | normalised return | control Hz |", "|---|---|---|---|---|---|---|"]
        for (task, H, ex, rho), g, s in groups:
            lines.append(f"| {task} | {H} | {ex} | {'-' if rho is None else f'{rho:g}'} | {s['runs']} | "
                         f"{fmt(s['mean'])} +- {fmt(s['seed_stderr'])} | "
                         f"{fmt(float(np.mean([r['control_hz'] for r in g])), 2)} |")
    md_path = Path(out) / "grid.md"
    atomic_write_bytes(md_path, ("\n".join(lines) + "\n").encode())
    return csv_path, md_path
