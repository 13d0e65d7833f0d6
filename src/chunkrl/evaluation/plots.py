"""Figures of thesis ch. 6 drawn only from a sweep's logged files (rerun: ``chunkrl plot``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def _logs(sweep: Path) -> dict[str, list[dict]]:
    out = {}
    for log in sorted(Path(sweep).glob("*/log.jsonl")):
        out[log.parent.name] = [json.loads(l) for l in log.read_text().splitlines() if l.strip()]
    return out


def _norm(reference: dict | None):
    if reference is None:
        return lambda v: v, "return"
    ref, exp = reference["reference"]["mean"], reference["expert"]["mean"]
    return (lambda v: (np.asarray(v) - ref) / (exp - ref)), "normalised return"


def _reference(sweep: Path) -> dict | None:
    for ev in Path(sweep).glob("*/eval.json"):
        n = json.loads(ev.read_text()).get("normalization")
        if n:
            return {"reference": {"mean": n["reference_return"]}, "expert": {"mean": n["expert_return"]}}
    return None


def plot_sweep(sweep: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from chunkrl.evaluation.sweep import collect_rows, write_table

    sweep = Path(sweep)
    write_table(sweep)
    logs = _logs(sweep)
    rows = collect_rows(sweep)
    norm, ylabel = _norm(_reference(sweep))
    paths = []

    # Fig. 6.2: RBCSS learning curves per H (mean +- s.e., 25/50/75 percentiles).
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, recs in logs.items():
        if not name.endswith("-rbcss"):
            continue
        it = [r["iteration"] for r in recs]
        m, se = norm([r["eval_mean"] for r in recs]), [r["eval_stderr"] for r in recs]
        scale = norm(1.0) - norm(0.0)
        line, = ax.plot(it, m, marker=".", label=name.split("-")[0])
        ax.fill_between(it, m - np.abs(scale) * np.array(se), m + np.abs(scale) * np.array(se), alpha=0.2, color=line.get_color())
        for q, style in (("25", ":"), ("50", "--"), ("75", ":")):
            ax.plot(it, norm([r["eval_percentiles"][q] for r in recs]), style, color=line.get_color(), lw=0.7)
    ax.set(xlabel="RBCSS iteration", ylabel=ylabel, title="Fig. 6.2: learning curves (RBCSS, chunk-only)")
    ax.legend(fontsize=7)
    paths.append(_save(fig, sweep / "fig6_2_learning_curves.png"))

    # Fig. 6.3: final normalised return against H for each learner and action repeat (+- 1 std).
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for learner in sorted({r["learner"] for r in rows}):
        sel = [r for r in rows if r["learner"] == learner and r["normalized_mean"] is not None]
        if not sel:
            continue
        span = sel[0]["normalized_stderr"] / sel[0]["stderr"] if sel[0]["stderr"] else 0.0
        Hs = sorted({r["H"] for r in sel})  # several seeds: their mean and mean std at each H
        at = lambda H, key: float(np.mean([r[key] for r in sel if r["H"] == H]))
        ax.errorbar(Hs, [at(H, "normalized_mean") for H in Hs], yerr=[at(H, "std") * span for H in Hs],
                    marker="o", capsize=3, label=learner)
    ax.axhline(1.0, color="k", lw=0.6)
    ax.set(xlabel="chunk size H", ylabel="normalised return", title="Fig. 6.3: chunk-only performance at equal env steps")
    ax.legend(fontsize=7)
    paths.append(_save(fig, sweep / "fig6_3_performance_vs_H.png"))

    # Fig. 6.4: iterations RBCSS needed to reach expert level, per H.
    fig, ax = plt.subplots(figsize=(6, 4))
    sel = [r for r in rows if r["learner"] == "rbcss"]
    several = len({r["seed"] for r in sel}) > 1
    ax.bar([f"{r['H']}" + (f" s{r['seed']}" if several else "") for r in sel], [r["early_stopped_at"] or 0 for r in sel],
           color=["C0" if r["early_stopped_at"] else "lightgrey" for r in sel])
    ax.set(xlabel="chunk size H", ylabel="iterations to expert level (grey: not reached)",
           title="Fig. 6.4: RBCSS iterations to expert level")
    paths.append(_save(fig, sweep / "fig6_4_iterations_vs_H.png"))

    # Fig. 6.7: bootstrap vs no bootstrap.
    nob = [n for n in logs if n.endswith("-nobootstrap")]
    if nob:
        fig, ax = plt.subplots(figsize=(6, 4))
        for name in nob + [n.replace("-nobootstrap", "") for n in nob]:
            if name in logs:
                recs = logs[name]
                ax.plot([r["env_steps"] for r in recs], norm([r["eval_mean"] for r in recs]), marker=".",
                        label="no bootstrap" if name.endswith("nobootstrap") else "bootstrap")
        ax.set(xlabel="environment steps", ylabel=ylabel, title=f"Fig. 6.7: bootstrap ({nob[0].split('-')[0]})")
        ax.legend()
        paths.append(_save(fig, sweep / "fig6_7_bootstrap.png"))
    return paths


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def plot_rho_sweep(out: Path) -> list[Path]:
    """Fig. 6.9 (performance and chunk usage against rho), control Hz, Fig. 6.8 (regret trace)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from chunkrl.value.run import write_rho_table

    out = Path(out)
    data = json.loads((out / "rho_sweep.json").read_text())
    rows = data["rows"]
    key = "normalized_mean" if "normalized_mean" in rows[0] else "mean"
    ekey = "normalized_stderr" if key == "normalized_mean" else "stderr"
    fixed = next(r for r in rows if r["executor"] == "fixed")
    paths = [write_rho_table(out)]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for kind, color in (("adaptive", "C2"), ("variable", "C1")):
        sel = [r for r in rows if r["executor"] == kind]
        if not sel:
            continue
        rho = np.array([r["rho"] for r in sel])
        m, e = np.array([r[key] for r in sel]), np.array([r[ekey] for r in sel])
        axes[0].plot(rho, m, marker="o", color=color, label=f"{kind}: performance")
        axes[0].fill_between(rho, m - e, m + e, color=color, alpha=0.2)
        axes[0].plot(rho, [r["chunk_usage"] for r in sel], marker="s", ls="--", color=color, alpha=0.7,
                     label=f"{kind}: chunk-action usage")
        axes[1].plot(rho, [r["control_hz"] for r in sel], marker="o", color=color, label=kind)
    axes[0].axhline(fixed[key], color="purple", ls="--", label=f"chunk-only H={fixed['H']}")
    axes[0].set(xlabel="rho", ylabel=key.replace("_", " ") + " / usage", title="Fig. 6.9: adaptive chunking vs rho")
    axes[0].legend(fontsize=7)
    axes[1].axhline(fixed["control_hz"], color="purple", ls="--", label="chunk-only")
    expert = next(r for r in rows if r["executor"] == "expert")
    axes[1].axhline(expert["control_hz"], color="k", ls=":", label="single-step expert")
    axes[1].set(xlabel="rho", ylabel="effective control frequency (Hz)", title="queries per simulated second")
    axes[1].legend(fontsize=7)
    rhos = [r["rho"] for r in rows if r["rho"] is not None]
    if rhos and min(rhos) > 0 and max(rhos) / min(rhos) > 20:  # sweeps over decades read better on a log axis
        for ax in axes:
            ax.set_xscale("log")
    paths.append(_save(fig, out / "fig6_9_rho_sweep.png"))
    trace = json.loads((out / "regret_trace.json").read_text())
    fig, ax = plt.subplots(figsize=(9, 3.8))
    d = trace["decisions"]
    ax.scatter([x["t"] for x in d], [x["regret"] for x in d], marker="x", color="red", s=14, label="regret V_o - V_c")
    ax.set(xlabel="control step", ylabel="regret", title=f"Fig. 6.8: regret along one episode (rho={trace['rho']})")
    if trace.get("elevation") and trace["elevation"][0] is not None:
        ax2 = ax.twinx()
        ax2.plot(trace["elevation"], color="grey", lw=0.8, label="elevation h")
        ax2.set_ylabel("elevation above terrain (m)")
    ax.legend(fontsize=7, loc="upper left")
    paths.append(_save(fig, out / "fig6_8_regret_trace.png"))
    return paths


def plot_rate_tradeoff(rho_dirs: list[Path], out: Path, sweep: Path | None = None, level: float = 0.95) -> Path:
    """Normalised return against effective control rate: the adaptive and variable rows of
    each rho sweep (one curve per sweep dir, e.g. V_c of Eq. 5.1 vs the paired regret) and,
    from a chunk-only sweep, the best learner at each H (fixed chunks: rate = 1/(H dt))."""
    import csv

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.6))
    if sweep is not None:
        with open(Path(sweep) / "results.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        best: dict[int, dict] = {}
        for r in rows:
            if r.get("normalized_mean") in (None, "") or r["learner"] == "repeat":
                continue
            H = int(r["H"])
            if H not in best or float(r["normalized_mean"]) > float(best[H]["normalized_mean"]):
                best[H] = r
        Hs = sorted(best)
        ax.errorbar([float(best[H]["control_hz"]) for H in Hs], [float(best[H]["normalized_mean"]) for H in Hs],
                    yerr=[float(best[H]["normalized_stderr"]) for H in Hs], marker="s", color="purple",
                    capsize=2, label="fixed chunks, best learner per H")
    markers = iter("o^vDP*X")
    for d in rho_dirs:
        data = json.loads((Path(d) / "rho_sweep.json").read_text())
        m = next(markers)
        for kind, color in (("adaptive", "C2"), ("variable", "C1")):
            sel = sorted((r for r in data["rows"] if r["executor"] == kind), key=lambda r: r["control_hz"])
            if sel:
                ax.errorbar([r["control_hz"] for r in sel], [r["normalized_mean"] for r in sel],
                            yerr=[r["normalized_stderr"] for r in sel], marker=m, color=color, capsize=2,
                            alpha=0.85, ls="-" if m == "o" else "--", label=f"{kind}: {Path(d).name}")
    ax.axhline(level, color="k", ls=":", lw=0.8)
    ax.set_xscale("log")
    ax.set(xlabel="effective control frequency (Hz, log)", ylabel="normalised return",
           title="return against control rate")
    ax.legend(fontsize=7)
    return _save(fig, Path(out))


def read_train_log(run: Path) -> list[dict]:
    """A train-expert run's ``train_log.jsonl`` (or a shipped expert's gzipped copy) as one
    history: after a kill the run resumes from its last checkpoint and logs those steps
    again, so a record whose step count goes back supersedes the earlier records from that
    step on."""
    import gzip

    from chunkrl.errors import ChunkRLError

    run = Path(run)
    if (run / "train_log.jsonl").is_file():
        text = (run / "train_log.jsonl").read_text()
    elif (run / "train_log.jsonl.gz").is_file():
        text = gzip.decompress((run / "train_log.jsonl.gz").read_bytes()).decode()
    else:
        raise ChunkRLError(f"{run} holds no train_log.jsonl (not a train-expert run or shipped expert)")
    records: list[dict] = []
    for line in text.splitlines():
        if not line.strip():
            continue
        rec = json.loads(line)
        while records and records[-1]["timesteps"] >= rec["timesteps"]:
            records.pop()
        records.append(rec)
    return records


def curriculum_levels(records: list[dict]) -> list[int]:
    """The curriculum level at each record: logged as ``curriculum_level`` since session 5;
    before that, inferred -- a promotion empties the episode buffer, so the record written
    right after it (and only that one) has no mean return."""
    levels, level = [], 0
    for i, r in enumerate(records):
        if "curriculum_level" in r:
            level = int(r["curriculum_level"])
        elif r.get("ep_rew_mean") is None and i > 0:
            level += 1
        levels.append(level)
    return levels


def finished_history(run: Path) -> tuple[list[dict], list[int]]:
    """A run's train-log records that have a mean training return, and the curriculum level
    at each; a one-line error for a directory that is not a run or has no finished episode."""
    from chunkrl.errors import ChunkRLError

    run = Path(run)
    every = read_train_log(run)  # a one-line error where there is no log
    kept = [(r, lv) for r, lv in zip(every, curriculum_levels(every)) if r.get("ep_rew_mean") is not None]
    if not kept:
        raise ChunkRLError(f"{run}/train_log.jsonl has no finished episodes yet")
    return [r for r, _ in kept], [lv for _, lv in kept]


def _sb3_progress(run: Path) -> list[dict]:
    """SB3's per-update CSV rows over all of a run's segments (train/std, approx_kl, ...)."""
    import csv

    rows: list[dict] = []
    for seg in sorted((Path(run) / "sb3_log").glob("segment-*"), key=lambda p: int(p.name.split("-")[1])):
        path = seg / "progress.csv"
        if not path.is_file():
            continue
        with open(path) as f:
            for r in csv.DictReader(f):
                if r.get("train/std"):
                    while rows and rows[-1]["timesteps"] >= int(r["time/total_timesteps"]):
                        rows.pop()
                    rows.append({"timesteps": int(r["time/total_timesteps"]), "std": float(r["train/std"]),
                                 "approx_kl": float(r["train/approx_kl"]), "clip_fraction": float(r["train/clip_fraction"])})
    return rows


def plot_training(run: Path, out: Path) -> Path:
    """A PPO expert run's learning curves from its logged files: training return and episode
    length (and the progress evaluations of eval_log.jsonl, +- s.e.), curriculum level and stones per episode where logged, action std, KL and clip
    fraction; vertical lines where the run's config.json records a change."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = Path(run)
    recs, levels = finished_history(run)
    steps = np.array([r["timesteps"] for r in recs]) / 1e6
    fig, axes = plt.subplots(3, 1, figsize=(8, 8.5), sharex=True)
    ax = axes[0]
    ax.plot(steps, [r["ep_rew_mean"] for r in recs], lw=0.8, label="return")
    ax.set_ylabel("training return (mean of last 100)")
    evals: dict = {}  # progress evaluations (eval_log.jsonl): deterministic, fixed seeds, per level
    if (run / "eval_log.jsonl").is_file():
        for line in (run / "eval_log.jsonl").read_text().splitlines():
            rec = json.loads(line)
            for e in rec["evals"]:
                evals.setdefault(e["level"], []).append((rec["timesteps"] / 1e6, e["mean"], e["stderr"]))
    for level, pts in sorted(evals.items(), key=lambda kv: -1 if kv[0] is None else kv[0]):
        x, m, se = map(np.array, zip(*pts))
        ax.errorbar(x, m, yerr=se, fmt="o", ms=3, lw=0.8, capsize=2,
                    label="deterministic" + ("" if level is None else f", level {level}"))
    if evals:
        ax.legend(loc="upper left", fontsize=8)
    ax2 = ax.twinx()
    ax2.plot(steps, [r["ep_len_mean"] for r in recs], lw=0.6, color="tab:gray", label="episode length")
    ax2.set_ylabel("episode length", color="tab:gray")
    ax = axes[1]
    meta = json.loads((run / "config.json").read_text()) if (run / "config.json").is_file() else {}
    if meta.get("config", {}).get("curriculum"):
        ax.step(steps, levels, where="post", color="tab:red",
                label="curriculum level")
    st = [(s, r["stones_mean"]) for s, r in zip(steps, recs) if "stones_mean" in r]
    if st:
        ax.plot(*zip(*st), lw=0.8, color="tab:green", label="stones per episode")
    ax.set_ylabel("level / stones per episode")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", fontsize=8)
    rows = _sb3_progress(run)
    ax = axes[2]
    if rows:
        s2 = np.array([r["timesteps"] for r in rows]) / 1e6
        ax.plot(s2, [r["std"] for r in rows], lw=0.8, label="action std")
        ax.plot(s2, [r["approx_kl"] for r in rows], lw=0.6, label="approx KL")
        ax.plot(s2, [r["clip_fraction"] for r in rows], lw=0.6, label="clip fraction")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel("environment steps (millions)")
    for change in meta.get("changed", []):
        if isinstance(change.get("from_timesteps"), (int, float)):
            for a in axes:
                a.axvline(change["from_timesteps"] / 1e6, color="k", lw=0.5, ls=":")
    axes[0].set_title(f"{run.name}: {recs[-1]['timesteps']:,} steps (dotted: recorded config changes)", fontsize=10)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    return _save(fig, out)


def gait_points(run: Path) -> list[tuple[int, int | None, dict]]:
    """(timesteps, level, counts) of each progress evaluation in ``eval_log.jsonl`` that counted
    feet (session 8 on); counts: ``right``, ``left``, ``both`` arrivals and the consecutive
    one-foot ``pairs`` and how many of them ``alternating``."""
    path = Path(run) / "eval_log.jsonl"
    points = []
    for line in (path.read_text().splitlines() if path.is_file() else []):
        if not line.strip():
            continue
        rec = json.loads(line)
        for e in rec["evals"]:
            feet = e.get("arrivals_by_foot")
            if feet is None:
                continue
            alt = e.get("foot_alternation") or {}
            points.append((rec["timesteps"], e.get("level"), {**feet, "pairs": alt.get("pairs", 0),
                                                              "alternating": alt.get("alternating", 0)}))
    return points


def plot_runs(runs: list[Path], out: Path) -> Path:
    """Several train-expert runs side by side at equal environment steps: training return,
    stones per training episode (and curriculum level), and the gait of their progress
    evaluations -- the share of one-foot arrivals made with the right foot (0.5: both feet
    alike; the session-1..8 run lands the right foot on ~every stone) and the share of
    consecutive one-foot arrivals that change foot (1: a walk)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [Path(r) for r in runs]
    histories = [finished_history(run) for run in runs]  # every run checked before drawing
    fig, axes = plt.subplots(3, 1, figsize=(8, 8.5), sharex=True)
    for k, (run, (recs, levels)) in enumerate(zip(runs, histories)):
        color = f"C{k}"
        steps = [r["timesteps"] / 1e6 for r in recs]
        axes[0].plot(steps, [r["ep_rew_mean"] for r in recs], lw=0.8, color=color, label=run.name)
        st = [(x, r["stones_mean"]) for x, r in zip(steps, recs) if "stones_mean" in r]
        if st:
            axes[1].plot(*zip(*st), lw=0.8, color=color, label=f"{run.name}: stones")
        axes[1].step(steps, levels, where="post", lw=0.8, ls="--", color=color, label=f"{run.name}: level")
        gait = gait_points(run)
        one_foot = [(t / 1e6, c["right"] / (c["right"] + c["left"])) for t, _, c in gait if c["right"] + c["left"]]
        alternating = [(t / 1e6, c["alternating"] / c["pairs"]) for t, _, c in gait if c["pairs"]]
        if one_foot:
            axes[2].plot(*zip(*one_foot), "o", ms=3, color=color, label=f"{run.name}: right-foot share")
        if alternating:
            axes[2].plot(*zip(*alternating), "x", ms=4, color=color, label=f"{run.name}: alternation")
    axes[0].set_ylabel("training return (mean of last 100)")
    axes[1].set_ylabel("stones per episode / level")
    axes[2].set_ylabel("progress evaluations' gait")
    axes[2].set_ylim(-0.05, 1.05)
    axes[2].set_xlabel("environment steps (millions)")
    for ax, loc in zip(axes, ("upper left", "upper left", "best")):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc=loc, fontsize=7)
    axes[0].set_title("runs at equal steps (gait: deterministic progress evaluations, all levels)", fontsize=10)
    return _save(fig, Path(out))


def plot_stone_cells(run: Path, out: Path) -> Path | None:
    """Adaptive stone sampling's state (curriculum.json "adaptive"): the smoothed success rate
    per (yaw, pitch) cell and the sampling probabilities drawn from it. None without it."""
    from chunkrl.envs.humanoid_stones.curriculum import AdaptiveSampler
    from chunkrl.envs.humanoid_stones.stones import PITCH_RANGE, YAW_RANGE
    from chunkrl.experts.ppo import read_run_config

    path = Path(run) / "curriculum.json"
    state = json.loads(path.read_text()).get("adaptive") if path.is_file() else None
    if not state:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sampler = AdaptiveSampler.from_state(read_run_config(run).sampling_config(), state)
    attempts = (sampler.reached + sampler.failed).reshape(sampler.success().shape)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    ext = [*PITCH_RANGE, *YAW_RANGE]
    for ax, grid, title in ((axes[0], sampler.success(), f"smoothed success per stone ({attempts.sum():,.0f} decayed attempts)"),
                            (axes[1], sampler.probs(), "sampling probability")):
        im = ax.imshow(grid, origin="lower", extent=ext, aspect="auto", cmap="viridis")
        fig.colorbar(im, ax=ax)
        ax.set_xlabel("pitch (deg; > 0: up)")
        ax.set_ylabel("yaw (deg)")
        ax.set_title(title, fontsize=10)
    return _save(fig, Path(out))
