"""Sweep H x learner at one roll-out budget, plus the action-repeat baseline; one table."""

from __future__ import annotations

import csv
import json
import time
from dataclasses import replace
from pathlib import Path

from chunkrl.errors import ChunkRLError
from chunkrl.evaluation.cells import make_cell, run_on_ray, write_cell
from chunkrl.evaluation.evaluate import run_episodes, write_eval
from chunkrl.experts.expert import load_expert
from chunkrl.nets import atomic_write_bytes
from chunkrl.runtime.executors import ActionRepeatExecutor

COLUMNS = ["H", "learner", "seed", "normalized_mean", "normalized_stderr", "mean", "stderr", "std", "episodes",
           "matches_expert", "early_stopped_at", "iterations_run", "env_steps", "label_steps", "control_hz", "wall_s"]


def run_sweep(args) -> None:
    from chunkrl.cli import _distill_config, _reference_or_none
    from chunkrl.learners.run import run_distill
    from chunkrl.runtime.build import expert_path_for

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    expert_path = expert_path_for(args, None)
    reference = _reference_or_none(args.task, expert_path)
    final_episodes = args.final_episodes or 100
    seeds = args.seeds or [args.seed]
    jobs = [(H, learner, True, seed) for seed in seeds for H in args.H for learner in args.learners]
    if args.bootstrap_ablation_H:
        jobs += [(args.bootstrap_ablation_H, "rbcss", False, seed) for seed in seeds]
    remote = []
    for H, learner, boot, seed in jobs:
        # the seed goes into the name when a sweep has several (before the learner: the figures
        # find RBCSS runs by their "-rbcss" ending)
        name = f"H{H}" + (f"-s{seed}" if len(seeds) > 1 else "") + f"-{learner}" + ("" if boot else "-nobootstrap")
        run_dir = out / name
        if (run_dir / "eval.json").is_file():
            print(f"{name}: done already, kept", flush=True)
            continue
        cfg = replace(_distill_config(args, H, learner), seed=seed)
        if not boot:
            cfg = replace(cfg, bootstrap=False)
        if args.ray is not None:  # the cluster runs the cell whole; a partial local attempt is replaced
            if run_dir.exists() and not _same_settings(run_dir, cfg, args.task, args.env_id, expert_path):
                _set_aside(run_dir)
            remote.append(make_cell(name, cfg, args.task, args.env_id, expert_path, final_episodes, reference))
            continue
        resume = _resumable(run_dir, cfg, args.task, args.env_id, expert_path)
        res = run_distill(cfg, run_dir, args.task, args.env_id, expert_path, final_episodes, reference=reference,
                          resume=resume)
        _report(name, res)
    if remote:
        print(f"{len(remote)} cells to Ray ({'local instance' if args.ray == 'local' else args.ray})", flush=True)
        for done in run_on_ray(remote, None if args.ray == "local" else args.ray):
            write_cell(out, done)
            _report(done["name"], done["result"])
    # Action-repeat baseline: the expert queried every H steps, its action held H steps.
    from chunkrl.runtime.build import make_policy_env

    env = make_policy_env(args.task, Path(expert_path), env_id=args.env_id)
    expert = load_expert(expert_path, env)
    for H in sorted(set(args.H)):
        run_dir = out / f"H{H}-repeat"
        if (run_dir / "eval.json").is_file():
            continue
        ev = run_episodes(env, ActionRepeatExecutor(expert.act, H), final_episodes, 2_000_000 + args.seed)
        write_eval(run_dir, ev.summary(reference), {"H": H, "learner": "repeat", "executor": "repeat"})
    write_table(out)
    from chunkrl.evaluation.plots import plot_sweep

    for p in plot_sweep(out):
        print(p)


def _report(name: str, res: dict) -> None:
    print(f"{name}: norm {res.get('normalized_mean', float('nan')):.3f} +- {res.get('normalized_stderr', float('nan')):.3f} "
          f"matches {res['matches_expert']} it {res['iterations_run']} {res['wall_s']:.0f}s", flush=True)


def _same_settings(run_dir: Path, cfg, task, env_id, expert_path) -> bool:
    from chunkrl.learners.run import read_distill_run

    try:
        return read_distill_run(run_dir) == (cfg, task, env_id, Path(expert_path).resolve())
    except ChunkRLError:
        return False


def _set_aside(run_dir: Path) -> None:
    aside = run_dir.with_name(f"{run_dir.name}.stale-{time.strftime('%Y%m%d-%H%M%S')}")
    run_dir.rename(aside)
    print(f"{run_dir.name}: interrupted under other settings, moved to {aside.name}; starting over", flush=True)


def _resumable(run_dir: Path, cfg, task, env_id, expert_path) -> bool:
    """An interrupted cell goes on where it stopped if it was started with these settings;
    one started with others is set aside (renamed, not deleted) and the cell starts over."""
    if not run_dir.exists() or not any(run_dir.iterdir()):
        return False
    if _same_settings(run_dir, cfg, task, env_id, expert_path):
        print(f"{run_dir.name}: interrupted, resuming", flush=True)
        return True
    _set_aside(run_dir)
    return False


def collect_rows(sweep: Path) -> list[dict]:
    rows = []
    for ev_path in sorted(Path(sweep).glob("*/eval.json")):
        ev = json.loads(ev_path.read_text())
        learner = ev.get("learner", "?")
        cfg_path = ev_path.parent / "config.json"
        cfg = json.loads(cfg_path.read_text())["config"] if cfg_path.is_file() else {}
        if not cfg.get("bootstrap", True):
            learner += "-nobootstrap"
        row = {**{k: ev.get(k) for k in COLUMNS}, "learner": learner, "run": ev_path.parent.name}
        if row["seed"] is None and "seed" in cfg:  # runs from before eval.json recorded it
            row["seed"] = cfg["seed"]
        rows.append(row)
    rows.sort(key=lambda r: (r["H"], r["learner"], r["seed"] if r["seed"] is not None else -1))
    return rows


def merge_seeds(rows: list[dict]) -> list[dict]:
    """One row per (H, learner) over its seeds: the mean of the runs' normalised returns and
    the standard error across runs (the spread between seeds, not within an evaluation)."""
    from chunkrl.evaluation.stats import over_runs

    merged = []
    for (H, learner), rs, s in over_runs(rows, ("H", "learner")):
        merged.append({"H": H, "learner": learner, "runs": s["runs"], "normalized_mean": s["mean"],
                       "seed_stderr": s["seed_stderr"], "matches_expert": sum(bool(r["matches_expert"]) for r in rs),
                       "control_hz": rs[0]["control_hz"]})
    return merged


def write_table(sweep: Path) -> tuple[Path, Path]:
    rows = collect_rows(sweep)
    if not rows:
        raise ChunkRLError(f"no finished runs under {sweep}")
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS + ["run"])
    w.writeheader()
    w.writerows(rows)
    csv_path = Path(sweep) / "results.csv"
    atomic_write_bytes(csv_path, buf.getvalue().encode())
    fmt = lambda v, p=3: "-" if v is None else (f"{v:.{p}f}" if isinstance(v, float) else str(v))
    lines = ["| H | learner | seed | normalised return +- s.e. | return +- s.e. | matches expert | stopped at it. | env steps | control Hz |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['H']} | {r['learner']} | {fmt(r['seed'])} | {fmt(r['normalized_mean'])} +- {fmt(r['normalized_stderr'])} | "
                     f"{fmt(r['mean'], 1)} +- {fmt(r['stderr'], 1)} | {fmt(r['matches_expert'])} | "
                     f"{fmt(r['early_stopped_at'])} | {fmt(r['env_steps'])} | {fmt(r['control_hz'], 2)} |")
    merged = merge_seeds(rows)
    if any(m["runs"] > 1 for m in merged):
        lines += ["", "Over seeds (normalised return: mean of the runs +- s.e. across runs):", "",
                  "| H | learner | runs | normalised return +- s.e. (seeds) | runs matching the expert | control Hz |",
                  "|---|---|---|---|---|---|"]
        for m in merged:
            lines.append(f"| {m['H']} | {m['learner']} | {m['runs']} | {fmt(m['normalized_mean'])} +- "
                         f"{fmt(m['seed_stderr'])} | {m['matches_expert']} | {fmt(m['control_hz'], 2)} |")
    md_path = Path(sweep) / "results.md"
    atomic_write_bytes(md_path, ("\n".join(lines) + "\n").encode())
    return csv_path, md_path
