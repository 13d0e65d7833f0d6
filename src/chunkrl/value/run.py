"""fit-value and the rho sweep (thesis §6.3, Figs. 6.8-6.9)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from chunkrl.envs import make_env
from chunkrl.errors import ChunkRLError
from chunkrl.evaluation.evaluate import run_episodes
from chunkrl.experts.expert import load_expert
from chunkrl.nets import atomic_write_bytes, atomic_write_json
from chunkrl.policies.chunk_policy import ChunkPolicy
from chunkrl.rundir import prepare_out, write_config
from chunkrl.runtime.executors import AdaptiveExecutor, FixedChunkExecutor, SingleStepExecutor, VariableLengthExecutor
from chunkrl.value.chunked_value import ChunkedValue, ChunkedValueConfig, collect_targets, fit_chunked_value


def run_fit_value(policy_dir: Path, out: Path, task, env_id, expert_path: Path, cfg: ChunkedValueConfig) -> dict:
    out = Path(out)
    prepare_out(out)
    from chunkrl.runtime.build import policy_env_kwargs

    # a 65-value humanoid policy: its observation; read once for the two envs (it loads the policy)
    kwargs = policy_env_kwargs(task, policy_dir)
    env = make_env(task, env_id=env_id, **kwargs)
    policy = ChunkPolicy.load(policy_dir)
    expert = load_expert(expert_path, env)
    if not expert.has_value:
        # No V_o (a callable, TD3 without... or a bare actor): fit it from the expert's own
        # roll-outs (Monte Carlo returns) and keep it beside V_c.
        from chunkrl.experts.value_fit import ValueFitConfig, fit_value, save_value

        vcfg = ValueFitConfig(gamma=expert.gamma)
        net = fit_value(expert, make_env(task, env_id=env_id, **kwargs), vcfg, np.random.default_rng(cfg.seed))
        save_value(net, out, expert.obs_dim, vcfg)
        expert = expert.with_critic(net, vcfg.gamma)
    X, Y = collect_targets(env, policy.predict_chunk, expert.gamma, expert.value, cfg.episodes, seed=3_000_000 + cfg.seed,
                           expert_act=expert.act if cfg.target == "paired_regret" else None)
    vc, metrics = fit_chunked_value(X, Y, expert.gamma, cfg)
    vc.save(out)
    write_config(out, cfg, kind="chunked-value", task=task, env_id=env_id, policy=str(Path(policy_dir).resolve()),
                 expert=str(Path(expert_path).resolve()), gamma=expert.gamma, H=policy.H)
    atomic_write_json(out / "fit.json", metrics)
    return metrics


def with_fitted_v_o(expert, value_dir: Path):
    """Attach the V_o that fit-value fitted beside V_c when the expert brought none."""
    if expert.has_value or not (Path(value_dir) / "value.safetensors").is_file():
        return expert
    from chunkrl.experts.value_fit import load_value

    net, gamma = load_value(Path(value_dir))
    return expert.with_critic(net, gamma)


def make_adaptive(kind: str, expert, policy: ChunkPolicy, vc: ChunkedValue, rho: float, H_max: int | None, scale: str):
    if vc.H != policy.H:
        raise ChunkRLError(f"chunked value has H = {vc.H} but the policy has H = {policy.H}")
    if kind == "adaptive":
        return AdaptiveExecutor(expert.act, expert.value, policy.predict_chunk, vc.as_v_c(expert.value), rho, scale)
    if H_max is not None and H_max > policy.H:
        raise ChunkRLError(f"--H-max {H_max} exceeds the policy's H = {policy.H}")
    return VariableLengthExecutor(expert.act, expert.value, policy.predict_chunk, vc.as_v_c(expert.value), rho, H_max, scale)


def run_rho_sweep(args) -> list[Path]:
    from chunkrl.cli import _reference_or_none
    from chunkrl.runtime.build import expert_path_for, make_policy_env

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = make_policy_env(args.task, Path(args.policy), env_id=args.env_id)
    policy = ChunkPolicy.load(Path(args.policy))
    vc = ChunkedValue.load(Path(args.value))
    expert_path = expert_path_for(args, Path(args.policy))
    expert = with_fitted_v_o(load_expert(expert_path, env), Path(args.value))
    reference = _reference_or_none(args.task, expert_path)
    seed = args.seed
    rows = []
    base = {"fixed": FixedChunkExecutor(policy.predict_chunk), "expert": SingleStepExecutor(expert.act)}
    for name, ex in base.items():
        s = run_episodes(env, ex, args.episodes, seed).summary(reference)
        rows.append({"executor": name, "rho": None, "H": policy.H if name == "fixed" else 1, **_pick(s)})
    for kind in args.executors:
        for rho in args.rhos:
            ex = make_adaptive(kind, expert, policy, vc, rho, args.H_max, args.scale)
            s = run_episodes(env, ex, args.episodes, seed).summary(reference)
            lengths = [d["h"] for d in ex.stats.decisions]
            rows.append({"executor": kind, "rho": rho, "H": policy.H, **_pick(s),
                         "mean_commit": float(np.mean(lengths))})
            print(f"{kind} rho={rho}: norm {rows[-1].get('normalized_mean', float('nan')):.3f} usage {s['chunk_usage']:.2f} "
                  f"{s['control_hz']:.2f} Hz", flush=True)
    atomic_write_json(out / "rho_sweep.json", {"policy": args.policy, "value": args.value, "episodes": args.episodes,
                                              "scale": args.scale, "rows": rows})
    # Fig. 6.8: regret along one episode.
    trace = _regret_trace(env, expert, policy, vc, args.rhos[len(args.rhos) // 2], args.scale, seed)
    atomic_write_json(out / "regret_trace.json", trace)
    from chunkrl.evaluation.plots import plot_rho_sweep

    return plot_rho_sweep(out)


def _pick(s: dict) -> dict:
    keys = ("mean", "stderr", "std", "episodes", "normalized_mean", "normalized_stderr", "chunk_usage", "control_hz",
            "mean_length", "terminations", "queries")
    return {k: s[k] for k in keys if k in s}


def _regret_trace(env, expert, policy, vc, rho, scale, seed, pooled_episodes: int = 20) -> dict:
    """One episode's regret decisions (Fig. 6.8) and, pooled over ``pooled_episodes``
    episodes, how regret relates to the elevation (PointMass: the disturbance grows as 1/h,
    so regret should rise near the ground). One episode holds ~50-150 decisions, too few
    for a stable rank correlation, hence the pool."""
    # Episode 0 of the pool is the traced one: regret at every decision state with the elevation
    # of that state (the decision at step t is taken in the state reached after step t - 1).
    out, h_all, r_all = {"rho": rho}, [], []
    for ep in range(pooled_episodes):
        ex = AdaptiveExecutor(expert.act, expert.value, policy.predict_chunk, vc.as_v_c(expert.value), rho, scale)
        elev = []
        run_episodes(env, ex, 1, seed + ep, on_step=lambda i, obs, r, info: elev.append(info.get("elevation")))
        if ep == 0:
            out.update({"decisions": ex.stats.decisions, "elevation": elev})
        if not elev or elev[0] is None:
            return out  # no elevation in this task's info: the trace alone
        for d in ex.stats.decisions:
            if d["t"] >= 1:
                h_all.append(elev[d["t"] - 1])
                r_all.append(d["regret"])
    h, r = np.array(h_all), np.array(r_all)
    rank = lambda x: np.argsort(np.argsort(x))
    lo = h < np.median(h)
    out.update({"pooled_episodes": pooled_episodes, "pooled_decisions": int(len(h)),
                "spearman_regret_vs_elevation": float(np.corrcoef(rank(h), rank(r))[0, 1]),
                "mean_regret_low_half": float(r[lo].mean()), "mean_regret_high_half": float(r[~lo].mean()),
                "median_elevation": float(np.median(h))})
    return out


def lowest_rate_lines(rows: list[dict], level: float = 0.95) -> list[str]:
    """Per executor, the lowest effective control rate among the rows at normalised return >= level."""
    lines = []
    for kind in dict.fromkeys(r["executor"] for r in rows):
        ok = [r for r in rows if r["executor"] == kind and r.get("normalized_mean", -np.inf) >= level]
        if ok:
            best = min(ok, key=lambda r: r["control_hz"])
            at = "" if best["rho"] is None else f" (rho {best['rho']:g})"
            lines.append(f"- {kind}: lowest control rate at normalised >= {level:g}: {best['control_hz']:.2f} Hz{at}, "
                         f"{best['normalized_mean']:.3f} +- {best['normalized_stderr']:.3f}")
        else:
            lines.append(f"- {kind}: no row reaches normalised {level:g}")
    return lines


def write_rho_table(out: Path) -> Path:
    data = json.loads((Path(out) / "rho_sweep.json").read_text())
    fmt = lambda v, p=3: "-" if v is None else f"{v:.{p}f}"
    lines = ["| executor | rho | normalised return +- s.e. | return +- s.e. | chunk usage | control Hz |",
             "|---|---|---|---|---|---|"]
    for r in data["rows"]:
        rho = "-" if r["rho"] is None else f"{r['rho']:g}"
        lines.append(f"| {r['executor']} | {rho} | {fmt(r.get('normalized_mean'))} +- {fmt(r.get('normalized_stderr'))} | "
                     f"{fmt(r['mean'], 1)} +- {fmt(r['stderr'], 1)} | {fmt(r['chunk_usage'], 2)} | {fmt(r['control_hz'], 2)} |")
    lines += ["", *lowest_rate_lines(data["rows"])]
    path = Path(out) / "rho_sweep.md"
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())
    return path
