"""The ``chunkrl`` command line: one subcommand per job, each with its own --help."""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")  # headless offscreen rendering; set before mujoco loads GL
from pathlib import Path

from chunkrl.errors import ChunkRLError


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


# The humanoid's task rules (envs/humanoid_stones/task.py): a run records its own, evaluate takes
# ALLSTEPS's unless told. (flag, choices as in task.py's constant -- ALLSTEPS's first --, what it
# sets, when the other choice held). tests/test_cli.py checks the choices against task.py.
TASK_RULES = (
    ("--termination", ("allsteps", "frames"), "TERMINATIONS", "the points the fall rule measures height on",
     "sessions 1-22"),
    ("--step-point", ("com", "ankle"), "STEP_POINTS", "the point of each foot the step bonus measures "
     "(com: the foot's centre of mass; ankle: its frame)", "sessions 1-24"),
    ("--speed-penalty", ("3d", "horizontal"), "SPEED_PENALTIES", "the speed the speed penalty measures",
     "sessions 1-24"),
    ("--start", ("running", "rest"), "STARTS", "the reset pose (running: ALLSTEPS's running start)", "sessions 1-24"),
    ("--advance", ("later", "paper"), "ADVANCES", "when the target stone advances (later: after 2 steps of unbroken "
     "contact, the later version)", "after 30 steps with a foot on it, the paper version"),
)


def _add_task_rule_args(parser, recorded: bool) -> None:
    for flag, choices, const, what, before in TASK_RULES:
        tail = "; on --resume, recorded as a change" if recorded else ""
        parser.add_argument(flag, choices=list(choices),
                            help=f"humanoid: {what} (task.py {const}; default {choices[0]}, ALLSTEPS's code; "
                                 f"{choices[1]}: {before}){tail}")


def _rule_dest(flag: str) -> str:
    return flag[2:].replace("-", "_")  # "--step-point" -> step_point: the env, task and config name


def _task_rules(args) -> dict:
    """The task-rule flags given ({dest: value}); an error if given for another task than the humanoid."""
    given = {}
    for flag, *_ in TASK_RULES:
        dest = _rule_dest(flag)
        if getattr(args, dest, None) is not None:
            if args.task != "humanoid":
                raise ChunkRLError(f"{flag} is a humanoid task rule; other tasks have none")
            given[dest] = getattr(args, dest)
    return given


def _number_or_off(text: str):
    """A float, or "off" (experts/ppo.py OFF: a resume switches the setting off)."""
    from chunkrl.experts.ppo import OFF

    if text == OFF:
        return OFF
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or {OFF!r}, got {text!r}") from None


def cmd_train_expert(args) -> int:
    from dataclasses import replace

    from chunkrl.envs import task_spec
    from chunkrl.experts.ppo import preset, train_expert

    task_spec(args.task)
    cfg = preset(args.task)
    if args.seed is not None:
        cfg = replace(cfg, seed=args.seed)
    if args.normalize_reward:
        cfg = replace(cfg, normalize_reward=True)
    ref = train_expert(cfg, Path(args.out), resume=args.resume, progress=not args.no_progress,
                       total_timesteps=args.timesteps, progress_eval_every=args.progress_eval_every,
                       progress_eval_levels=tuple(args.progress_eval_levels) if args.progress_eval_levels else None,
                       adaptive_sampling=args.adaptive_sampling,
                       adaptive_normalise=args.adaptive_normalise, adaptive_target=args.adaptive_target,
                       adaptive_sharpness=args.adaptive_sharpness, ent_coef=args.ent_coef,
                       mirror_coef=args.mirror_coef, mirror_fraction=args.mirror_fraction,
                       n_epochs=args.n_epochs, curriculum_floor=args.curriculum_floor, gamma=args.gamma,
                       gae_lambda=args.gae_lambda,
                       observe_behind=True if args.observe_behind else None,
                       learning_rate=args.learning_rate, lr_min=args.lr_min,
                       action_std_reset=args.reset_action_std, curriculum_reset=args.reset_level,
                       visited_starts=args.visited_starts,
                       visited_min_target=args.visited_min_target,
                       visited_failed_climbs=args.visited_failed_climbs,
                       curriculum_ceiling=args.curriculum_ceiling,
                       curriculum_threshold=args.curriculum_threshold, climb_mix=args.climb_mix,
                       climb_reach=args.climb_reach, body=args.body, landing_bonus=args.landing_bonus,
                       tilt_level=args.tilt_level, end_stones=tuple(args.end_stones) if args.end_stones else None,
                       alarm_end=args.alarm_end, alarm_end_ahead=args.alarm_end_ahead,
                       alarm_end_share=args.alarm_end_share, alarm_critic=args.alarm_critic,
                       **{_rule_dest(flag): getattr(args, _rule_dest(flag)) for flag, *_ in TASK_RULES})
    e = ref["expert"]
    print(f"expert {args.task}: mean {e['mean']:.1f} +- {e['stderr']:.1f} (std {e['std']:.1f}) over "
          f"{e['episodes']} episodes; reference ({ref['reference_policy']}) {ref['reference']['mean']:.1f}; "
          f"{ref['train']['timesteps']} env steps -> {args.out}")
    return 0


def cmd_ship_expert(args) -> int:
    from chunkrl.envs import task_spec
    from chunkrl.experts.ppo import ship_run
    from chunkrl.shipped import SHIPPED

    task_spec(args.task)
    dest = Path(args.dest) if args.dest else SHIPPED / args.task / "expert"
    ref = ship_run(Path(args.run), dest, args.episodes)
    e, r = ref["expert"], ref["reference"]
    print(f"shipped {args.run} -> {dest}: expert {e['mean']:.1f} +- {e['stderr']:.1f} (std {e['std']:.1f}) over "
          f"{e['episodes']} episodes; reference ({ref['reference_policy']}) {r['mean']:.1f} +- {r['stderr']:.1f}")
    return 0


# What two evaluations must share for their episodes to be the same episodes.
PAIRED_KEYS = ("task", "env_id", "seed", "episodes", "curriculum_level", "body",
               *(_rule_dest(flag) for flag, *_ in TASK_RULES))


def _paired_returns(before: Path, after: Path):
    """The two evaluations' episode returns, after checking they ran the same episodes."""
    import json

    runs = []
    for d in (before, after):
        path = d / "eval.json" if d.is_dir() else d
        if not path.is_file():
            raise ChunkRLError(f"{d}: no eval.json (write one with chunkrl evaluate)")
        r = json.loads(path.read_text())
        if "episode_returns" not in r:
            raise ChunkRLError(f"{path}: no episode_returns (written before they were recorded); evaluate again")
        runs.append(r)
    b, a = runs
    differ = [f"{k} {b.get(k)!r} vs {a.get(k)!r}" for k in PAIRED_KEYS if b.get(k) != a.get(k)]
    if differ:
        raise ChunkRLError(f"{before} and {after} did not run the same episodes: " + "; ".join(differ))
    return b, a


def cmd_compare(args) -> int:
    from chunkrl.evaluation.stats import PairedDifference
    from chunkrl.nets import atomic_write_json

    if len(args.before) != len(args.after):
        raise ChunkRLError(f"--before has {len(args.before)} evaluations, --after {len(args.after)}: pair them one to one")
    pairs = [_paired_returns(Path(b), Path(a)) for b, a in zip(args.before, args.after)]
    if len({(b["task"], b["env_id"], b.get("curriculum_level")) for b, _ in pairs}) > 1:
        raise ChunkRLError("the pairs are of different tasks or levels; compare one task and level at a time")
    before = [x for b, _ in pairs for x in b["episode_returns"]]
    after = [x for _, a in pairs for x in a["episode_returns"]]
    try:
        p = PairedDifference.of(before, after)
    except ValueError as exc:  # e.g. one-episode evaluations: no standard error
        raise ChunkRLError(str(exc)) from None
    out = {"before": [str(b) for b in args.before], "after": [str(a) for a in args.after],
           "seeds": [b["seed"] for b, _ in pairs], "task": pairs[0][0]["task"],
           "curriculum_level": pairs[0][0].get("curriculum_level"), **vars(p)}
    for key in ("fall_rate", "mean_stones_reached"):
        if all(key in r for pair in pairs for r in pair):
            out[f"before_{key}"] = sum(b[key] * b["episodes"] for b, _ in pairs) / p.episodes
            out[f"after_{key}"] = sum(a[key] * a["episodes"] for _, a in pairs) / p.episodes
    if all("failures_by_last_step" in r for pair in pairs for r in pair):
        for side, i in (("before", 0), ("after", 1)):
            out[f"{side}_failures_by_last_step"] = _pooled_failures([pair[i]["failures_by_last_step"] for pair in pairs])
    if args.out:
        atomic_write_json(Path(args.out), out)
    print(f"after - before over {p.episodes} paired episodes ({len(pairs)} seed(s)): {p.diff_mean:+.2f} +- "
          f"{p.diff_stderr:.2f} (paired s.e.; unpaired {p.unpaired_diff_stderr:.2f}); before {p.before_mean:.2f}, "
          f"after {p.after_mean:.2f}; correlation {p.correlation:.3f}; after better in {p.after_better_fraction:.1%}"
          + (f"; -> {args.out}" if args.out else ""))
    if "before_failures_by_last_step" in out:
        b, a = out["before_failures_by_last_step"], out["after_failures_by_last_step"]
        print("  failed / attempted stones by the step just taken, before -> after: " + "; ".join(
            f"{k} {b[k]['failures']}/{b[k]['attempts']} -> {a[k]['failures']}/{a[k]['attempts']}" for k in b))
    return 0


def _pooled_failures(tables: list[dict]) -> dict:
    """``failures_by_last_step`` tables of several evaluations summed kind by kind, plus ``stones``: every
    kind but the start's fixed flat stones, the per-stone failure rate (sessions 40-47 summed these by hand)."""
    kinds = sorted({k for t in tables for k in t})
    pooled = {k: {n: sum(t[k][n] for t in tables if k in t) for n in ("attempts", "failures")} for k in kinds}
    pooled["stones"] = {n: sum(v[n] for k, v in pooled.items() if k != "start") for n in ("attempts", "failures")}
    for v in pooled.values():
        v["rate"] = v["failures"] / v["attempts"] if v["attempts"] else None
    return pooled


def cmd_evaluate(args) -> int:
    from chunkrl.envs import make_env
    from chunkrl.evaluation.evaluate import run_episodes, write_eval
    from chunkrl.runtime.build import build_executor

    env = make_env(args.task, env_id=args.env_id, **{**_policy_env_kwargs(args), **_level_kwargs(args)})
    executor, desc = build_executor(args, env)
    result = run_episodes(env, executor, args.episodes, args.seed)
    reference = _reference_or_none(args.task, desc.get("expert"))
    summary = result.summary(reference)
    extra = {"task": args.task, "env_id": args.env_id, "seed": args.seed, **desc,
             # Episode i has seed + i, so two policies evaluated on one seed can be compared
             # episode by episode (a paired standard error) from these.
             "episode_returns": result.returns.tolist(),
             "episode_lengths": [e.length for e in result.episodes]}
    if args.level is not None:
        extra["curriculum_level"] = args.level  # the normalisation's reference is at the hardest level
    if args.task == "humanoid":
        extra["body"] = env.unwrapped.body
        extra.update({_rule_dest(flag): getattr(env.unwrapped.task, _rule_dest(flag)) for flag, *_ in TASK_RULES})
    path = write_eval(Path(args.out), summary, extra)
    norm = f", normalised {summary['normalized_mean']:.3f} +- {summary['normalized_stderr']:.3f}" if "normalized_mean" in summary else ""
    print(f"{desc['policy']} [{desc['executor']}]: return {summary['mean']:.2f} +- {summary['stderr']:.2f} "
          f"over {summary['episodes']} episodes{norm}; {summary['control_hz']:.2f} Hz; -> {path}")
    if "fall_rate" in summary:
        from chunkrl.envs.humanoid_stones.stones import N_FLAT

        def failed(by: dict) -> str:  # "kind failures/attempts; ..." of a failures_by_* table
            return "; ".join(f"{k} {v['failures']}/{v['attempts']}" for k, v in by.items())

        steps = failed(summary.get("failures_by_step", {}))
        print(f"  fall rate {summary['fall_rate']:.2f}, {summary['mean_stones_reached']:.2f} stones per episode, "
              f"{summary['mean_length']:.0f} steps; failed / attempted stones by step (> 5 cm up, down, flat; start: the "
              f"fixed flat stones 1-{N_FLAT - 1}): {steps}")
        if "failures_by_last_step" in summary:
            print(f"  ... by the step just taken, onto the stone stood on (big_up: > 0.3 m): "
                  f"{failed(summary['failures_by_last_step'])}")
        if summary.get("big_up_landings", {}).get("mean_landing_x") is not None:
            b = summary["big_up_landings"]
            print(f"  climbs onto the big steps up passed / resolved: foot on the top {b['on']['passed']}/"
                  f"{b['on']['passed'] + b['on']['failed']}, ankle behind the back edge {b['edge']['passed']}/"
                  f"{b['edge']['passed'] + b['edge']['failed']}; landed {b['mean_landing_x']:+.3f} m from the top centre")
        if "failures_by_side" in summary:
            print(f"  failed / attempted stones by the side of the zig-zag: {failed(summary['failures_by_side'])}")
        if "falls_by_cause" in summary:
            causes = "; ".join(f"{k} {v['falls']} ({v['touched_target']} after touching the target)"
                               for k, v in summary["falls_by_cause"].items())
            print(f"  falls by cause: {causes}")
        if "arrivals_by_foot" in summary:
            feet = summary["arrivals_by_foot"]
            alt = summary["foot_alternation"]
            rate = f" ({alt['rate']:.2f})" if alt["rate"] is not None else ""
            print(f"  stones arrived at with: the right foot {feet['right']}, the left foot {feet['left']}, "
                  f"both feet {feet['both']}; consecutive one-foot arrivals that changed foot: "
                  f"{alt['alternating']} of {alt['pairs']}{rate}")
    return 0


def _policy_env_kwargs(args) -> dict:
    """The env settings the policy run was trained with (the humanoid's 65-value observation):
    --policy, else the expert build_executor falls back to (--expert, else the shipped one)."""
    from chunkrl.runtime.build import expert_path_for, policy_env_kwargs

    if args.policy:
        return policy_env_kwargs(args.task, Path(args.policy))
    try:
        return policy_env_kwargs(args.task, expert_path_for(args, None))
    except ChunkRLError:  # no expert to be had: build_executor says so
        return {}


def _level_kwargs(args) -> dict:
    """--level: the humanoid's curriculum level (default: the hardest, 5); the task-rule flags
    (TASK_RULES; default ALLSTEPS's); --body: the body, over the one the policy's run recorded
    (runtime/build.py ``policy_body``)."""
    kwargs = {}
    if getattr(args, "body", None) is not None:
        if args.task != "humanoid":
            raise ChunkRLError("--body picks the humanoid's body; other tasks have only one")
        kwargs["body"] = args.body
    kwargs.update(_task_rules(args))
    if getattr(args, "level", None) is None:
        return kwargs
    if args.task != "humanoid":
        raise ChunkRLError("--level is the humanoid's curriculum level; other tasks have none")
    from chunkrl.envs.humanoid_stones.stones import MAX_LEVEL

    if not 0 <= args.level <= MAX_LEVEL:
        raise ChunkRLError(f"--level must be in 0..{MAX_LEVEL}, got {args.level}")
    return {"curriculum_level": args.level, **kwargs}


def _distill_config(args, H: int, learner: str):
    from chunkrl.learners.distill import DistillConfig

    fields = dict(H=H, learner=learner, iterations=args.iterations, steps_per_iteration=args.steps_per_iteration,
                  noise=args.noise, bootstrap=not args.no_bootstrap, freeze_iterations=args.freeze_iterations,
                  eval_episodes=args.eval_episodes, seed=args.seed, early_stop=not args.no_early_stop)
    if args.max_updates is not None:
        fields["max_updates"] = args.max_updates
    return DistillConfig(**fields)


def _reference_or_none(task, expert_path: Path | None = None):
    """reference.json for normalisation: the given expert directory's own (an expert trained with
    train-expert has one), else the task's shipped one; None (no normalised fields) if neither."""
    from chunkrl.shipped import read_reference, shipped_reference

    if expert_path is not None and (ref := read_reference(expert_path)) is not None:
        return ref
    if not task:
        return None
    try:
        return shipped_reference(task)
    except ChunkRLError:
        return None


def cmd_distill(args) -> int:
    from chunkrl.envs import task_spec
    from chunkrl.learners.run import run_distill
    from chunkrl.runtime.build import expert_path_for

    if args.resume and (Path(args.out) / "config.json").is_file():  # the run's own settings win
        from chunkrl.learners.run import read_distill_run

        cfg, task, env_id, expert_path = read_distill_run(Path(args.out))
        args.task, args.env_id = task, env_id
        print(f"resuming {args.out}: H={cfg.H} {cfg.learner} on {task or env_id} from {expert_path}", flush=True)
    else:
        if args.H is None or (args.task is None and args.env_id is None):
            raise ChunkRLError("distill needs --H and --task or --env-id (or --resume with an existing --out)")
        if args.task:
            task_spec(args.task)
        cfg = _distill_config(args, args.H, args.learner)
        expert_path = expert_path_for(args, None)
    show = (lambda r: print(f"it {r['iteration']:3d} steps {r['env_steps']:7d} D {r['dataset_size']:6d} "
                            f"loss {r['loss']:.4f} eval {r['eval_mean']:9.2f} +- {r['eval_stderr']:6.2f} "
                            f"(expert {r['expert_mean']:.2f} +- {r['expert_stderr']:.2f})", flush=True))
    res = run_distill(cfg, Path(args.out), args.task, args.env_id, expert_path, args.final_episodes,
                      progress=None if args.quiet else show, reference=_reference_or_none(args.task, expert_path),
                      resume=args.resume)
    norm = f" normalised {res['normalized_mean']:.3f} +- {res['normalized_stderr']:.3f}" if "normalized_mean" in res else ""
    print(f"H={cfg.H} {cfg.learner}: return {res['mean']:.2f} +- {res['stderr']:.2f} over {res['episodes']} episodes"
          f"{norm}; expert {res['expert_same_seeds']['mean']:.2f} +- {res['expert_same_seeds']['stderr']:.2f}; "
          f"matches expert: {res['matches_expert']}; {res['control_hz']:.2f} Hz; -> {args.out}")
    return 0


def cmd_sweep(args) -> int:
    from chunkrl.evaluation.sweep import run_sweep

    run_sweep(args)
    return 0


def cmd_grid(args) -> int:
    from chunkrl.evaluation.grid import run_grid

    for path in run_grid(args):
        print(path)
    return 0


def cmd_plot(args) -> int:
    from chunkrl.evaluation.plots import plot_rate_tradeoff, plot_runs, plot_stone_cells, plot_sweep, plot_training

    if args.training:
        if args.out is None:
            raise ChunkRLError("--training needs --out FILE.png")
        if len(args.training) > 1:  # several runs: side by side at equal steps
            print(plot_runs([Path(r) for r in args.training], Path(args.out)))
            return 0
        print(plot_training(Path(args.training[0]), Path(args.out)))
        cells = plot_stone_cells(Path(args.training[0]), Path(args.out).with_name(Path(args.out).stem + "-cells.png"))
        if cells is not None:
            print(cells)
        return 0
    if args.tradeoff:
        if args.out is None:
            raise ChunkRLError("--tradeoff needs --out FILE.png")
        for d in args.tradeoff:
            if not (Path(d) / "rho_sweep.json").is_file():
                raise ChunkRLError(f"{d} holds no rho_sweep.json (run chunkrl rho-sweep first)")
        print(plot_rate_tradeoff([Path(d) for d in args.tradeoff], Path(args.out),
                                 Path(args.sweep) if args.sweep else None))
        return 0
    if args.sweep is None:
        raise ChunkRLError("plot needs --sweep DIR, --tradeoff DIR [DIR ...] --out FILE or --training RUN --out FILE")
    for path in plot_sweep(Path(args.sweep)):
        print(path)
    return 0


def cmd_quickstart(args) -> int:
    """The README's main job: evaluate the shipped expert, then learn chunk policies."""
    from chunkrl.envs import task_spec
    from chunkrl.evaluation.evaluate import run_episodes, write_eval
    from chunkrl.experts.expert import load_expert
    from chunkrl.learners.distill import DistillConfig
    from chunkrl.learners.run import run_distill
    from chunkrl.rundir import prepare_out
    from chunkrl.runtime.build import make_policy_env
    from chunkrl.runtime.executors import SingleStepExecutor
    from chunkrl.shipped import shipped_expert_dir, shipped_reference

    spec = task_spec(args.task)
    out = Path(args.out)
    prepare_out(out, resume=False)
    expert_dir = shipped_expert_dir(args.task)
    env = make_policy_env(args.task, expert_dir)
    reference = shipped_reference(args.task)
    ex = run_episodes(env, SingleStepExecutor(load_expert(expert_dir, env).act), args.episodes, 10_000)
    s = ex.summary(reference)
    write_eval(out / "expert", s, {"task": args.task, "policy": str(expert_dir), "executor": "single"})
    rows = [("1 (expert)", "ppo", s)]
    print(f"shipped expert: return {s['mean']:.1f} +- {s['stderr']:.1f} over {s['episodes']} episodes", flush=True)
    for H in args.H:
        cfg = DistillConfig(H=H, learner="rbcss", iterations=args.iterations, eval_episodes=20)
        print(f"learning pi^H with RBCSS, H = {H} ...", flush=True)
        res = run_distill(cfg, out / f"H{H}-rbcss", args.task, None, expert_dir, args.episodes, reference=reference)
        rows.append((str(H), "rbcss", res))
    print(f"\n{'H':>11} | {'learner':7} | {'normalised return':>22} | control Hz")
    for H, learner, r in rows:
        print(f"{H:>11} | {learner:7} | {r['normalized_mean']:9.3f} +- {r['normalized_stderr']:.3f}    | "
              f"{r['control_hz']:6.2f} (of {spec.control_hz:.0f})")
    print(f"\nruns in {out}; normalised: 0 = uniform random actions, 1 = the shipped expert")
    return 0


def cmd_export(args) -> int:
    from chunkrl.deploy.export import export_bundle
    from chunkrl.envs import make_env
    from chunkrl.runtime.build import expert_path_for, is_chunk_policy_dir

    policy = Path(args.policy)
    if not is_chunk_policy_dir(policy):
        raise ChunkRLError(f"{policy} is not a chunk-policy directory (from chunkrl distill)")
    env_kwargs = _policy_env_kwargs(args)  # the humanoid's body and observation, kept in the manifest
    env = make_env(args.task, env_id=args.env_id, **env_kwargs) if (args.task or args.env_id) else None
    try:
        expert = expert_path_for(args, policy)
    except ChunkRLError:
        expert = None  # no expert known: the bundle holds pi^H alone
    m = export_bundle(Path(args.out), policy, expert, Path(args.value) if args.value else None, env,
                      env_kwargs=env_kwargs)
    diffs = ", ".join(f"{k} {v:.1e}" for k, v in m["max_abs_diff_vs_torch"].items())
    print(f"exported {', '.join(m['files'])} (H = {m['H']}) -> {args.out}; max |onnx - torch|: {diffs}")
    return 0


def cmd_render(args) -> int:
    from chunkrl.envs import make_env
    from chunkrl.evaluation.render import filmstrip, record_frames, write_mp4
    from chunkrl.runtime.build import build_executor

    out = Path(args.out)
    if out.suffix not in (".png", ".mp4"):
        raise ChunkRLError(f"--out must end in .png (filmstrip) or .mp4, got {out.name}")
    if out.exists():
        raise ChunkRLError(f"{out} exists; choose another --out")
    env = make_env(args.task, env_id=args.env_id, render_mode="rgb_array",
                   **{**_policy_env_kwargs(args), **_level_kwargs(args)})
    executor, desc = build_executor(args, env)
    frames = record_frames(env, executor, args.steps, args.seed, every=args.every, last=args.last)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix == ".png":
        filmstrip(frames, args.columns or desc.get("H", 6), out)
    else:
        write_mp4(frames, max(1, round(env.metadata.get("render_fps", 30) / args.every)), out)  # real time
    print(f"{len(frames)} frames of {desc['policy']} [{desc['executor']}] -> {out}")
    return 0


def cmd_fit_value(args) -> int:
    from chunkrl.runtime.build import expert_path_for
    from chunkrl.value.chunked_value import ChunkedValueConfig
    from chunkrl.value.run import run_fit_value

    cfg = ChunkedValueConfig(episodes=args.episodes, epochs=args.epochs, seed=args.seed,
                             target=args.target.replace("-", "_"))
    m = run_fit_value(Path(args.policy), Path(args.out), args.task, args.env_id,
                      expert_path_for(args, Path(args.policy)), cfg)
    what = "V_c" if args.target == "value" else "paired regret D"
    print(f"{what} fitted on {m['samples']} states: held-out MSE {m['val_mse']:.4g} (target std {m['target_std']:.4g}) -> {args.out}")
    return 0


def cmd_rho_sweep(args) -> int:
    from chunkrl.value.run import run_rho_sweep

    for rho in args.rhos:
        if not 0.0 < rho < 1.0:
            raise ChunkRLError(f"rho must be in (0, 1), got {rho}")
    for p in run_rho_sweep(args):
        print(p)
    return 0


def _add_distill_args(d, single: bool) -> None:
    d.add_argument("--task", help="task name")
    d.add_argument("--env-id", help="any gymnasium id instead of --task (then --expert is required)")
    d.add_argument("--expert", help="expert dir or SB3 .zip (default: the task's shipped expert)")
    d.add_argument("--iterations", type=_positive_int, default=30, help="maximum learning iterations (default 30)")
    d.add_argument("--steps-per-iteration", type=_positive_int, default=1000, help="roll-out env steps per iteration")
    d.add_argument("--noise", default="repeat", choices=["repeat", "student", "stochastic"],
                   help="RBCSS non-expert action (default repeat)")
    d.add_argument("--no-bootstrap", action="store_true", help="random init instead of copying the expert")
    d.add_argument("--freeze-iterations", type=int, default=2, help="k: iterations the copied weights stay frozen")
    d.add_argument("--max-updates", type=_positive_int, help="cap on gradient steps per iteration (default 2000)")
    d.add_argument("--eval-episodes", type=_positive_int, default=20, help="episodes per iteration's evaluation")
    d.add_argument("--final-episodes", type=_positive_int,
                   help="episodes of the final evaluation (default 100; a resumed run keeps its own)")
    d.add_argument("--no-early-stop", action="store_true", help="run all iterations")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", required=True, help="output directory (must be new unless --resume)")
    if single:  # a sweep always keeps its finished cells and resumes interrupted ones
        d.add_argument("--resume", action="store_true",
                       help="continue the run in --out after its last finished iteration, with its saved settings")
    d.add_argument("--quiet", action="store_true", help="no per-iteration lines")


def build_parser() -> argparse.ArgumentParser:
    from chunkrl.envs import TASKS

    p = argparse.ArgumentParser(prog="chunkrl", description=(
        "Learn chunk-based policies (one query, H open-loop actions) from single-step experts, "
        "and run them with fixed or adaptive chunking."))
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)
    tasks = ", ".join(sorted(TASKS))

    t = sub.add_parser("train-expert", help="train a PPO expert (actor + critic V_o) for a task",
                       description="Train a PPO expert with the thesis's network for a task; resumable.")
    t.add_argument("--task", required=True, help=f"task name ({tasks})")
    t.add_argument("--out", required=True, help="run directory (must be new unless --resume)")
    t.add_argument("--resume", action="store_true", help="continue the run in --out from its latest checkpoint")
    t.add_argument("--timesteps", type=_positive_int, help="total environment steps (default: the task preset)")
    t.add_argument("--seed", type=int, help="seed (default 0)")
    t.add_argument("--progress-eval-every", type=int, metavar="STEPS",
                   help="env steps between deterministic evaluations logged to eval_log.jsonl (0: none; "
                        "default: the task preset, humanoid 2M); on --resume, recorded as a change")
    t.add_argument("--progress-eval-levels", type=int, nargs="+", metavar="L",
                   help="humanoid: curriculum levels evaluated besides the current one and the hardest")
    t.add_argument("--adaptive-sampling", action=argparse.BooleanOptionalAction, default=None,
                   help="humanoid: draw each stone's (yaw, pitch) cell where the policy succeeds ~85%% of the time "
                        "(envs/humanoid_stones/curriculum.py); r and tilts from the curriculum level; "
                        "--no-adaptive-sampling: every dimension uniform over the level's bins; on --resume, "
                        "recorded as a change")
    t.add_argument("--adaptive-normalise", action=argparse.BooleanOptionalAction, default=None,
                   help="humanoid, adaptive sampling: score each cell by its success over the best cell's "
                        "(ALLSTEPS's normalised value; the preset's default for new runs); --no-adaptive-normalise: "
                        "by the success itself")
    t.add_argument("--adaptive-target", type=float, metavar="S",
                   help="humanoid, adaptive sampling: the per-stone success (score) to train at (default 0.85; "
                        "low: the hardest cells most); on --resume, recorded as a change")
    t.add_argument("--adaptive-sharpness", type=float, metavar="K",
                   help="humanoid, adaptive sampling: the softmax slope in |score - target| (default 10); "
                        "on --resume, recorded as a change")
    t.add_argument("--observe-behind", action="store_true",
                   help="humanoid: observe the stone behind the target too (65 values, the later ALLSTEPS "
                        "observation); on --resume of a 60-value run its input layers are widened by zero weights")
    t.add_argument("--ent-coef", type=float, metavar="C",
                   help="PPO entropy bonus (default: the task preset); on --resume, recorded as a change")
    t.add_argument("--mirror-coef", type=float, metavar="W",
                   help="weight of the mirror-symmetry loss on the mean action (humanoid, pendulum; Yu et al. "
                        "2018: 4; default 0, plain PPO); on --resume, recorded as a change")
    t.add_argument("--mirror-fraction", type=float, metavar="F",
                   help="share of each minibatch the mirror loss is evaluated on (default 1); on --resume, "
                        "recorded as a change")
    t.add_argument("--curriculum-floor", type=int, metavar="L",
                   help="humanoid: the lowest curriculum level trained at (default 0); on --resume, "
                        "recorded as a change")
    t.add_argument("--curriculum-ceiling", type=int, metavar="L",
                   help="humanoid: the highest curriculum level trained at (default 5; with --curriculum-floor L "
                        "it holds the run at level L); on --resume, recorded as a change")
    t.add_argument("--curriculum-threshold", type=float, metavar="R",
                   help="humanoid: the mean training return above which the curriculum steps up (default "
                        "2500; ALLSTEPS: 1000); on --resume, recorded as a change")
    t.add_argument("--reset-level", type=int, metavar="L",
                   help="humanoid, on --resume: set the curriculum level to L once, from where the curriculum "
                        "goes on (a fork of a changed task starting over at an easy level); recorded as a change")
    t.add_argument("--climb-mix", type=float, metavar="F",
                   help="humanoid: share of stones whose pitch is drawn from the steps up steeper than the "
                        "curriculum level reaches (default 0; no effect at level 5, which draws every pitch bin "
                        "already: use --adaptive-sampling there); on --resume, recorded as a change")
    t.add_argument("--climb-reach", type=int, metavar="K",
                   help="humanoid, --climb-mix: draw the climbs from the next K pitch bins beyond the level "
                        "(default 0: all, up to +40 deg); on --resume, recorded as a change")
    t.add_argument("--landing-bonus", type=float, metavar="B",
                   help="humanoid, training only: reward B for landing the leading ankle 0.15 m or more onto a "
                        "step up of more than 0.3 m, ramped to 0 at the back edge (default 0: off); on --resume, "
                        "recorded as a change")
    t.add_argument("--tilt-level", type=int, metavar="L",
                   help="humanoid, training only: draw the stones' tilts at curriculum level L or lower while "
                        "yaw, pitch and r keep the run's level (default 5: no cap); on --resume, recorded as "
                        "a change")
    t.add_argument("--end-stones", type=int, nargs=2, metavar=("LOW", "HIGH"),
                   help="humanoid, training only: each layout ends at a stone drawn uniformly from LOW..HIGH "
                        "(inclusive; default: the task's 40 stones), so the walk learns to stop on its last stone; "
                        "on --resume, recorded as a change")
    t.add_argument("--alarm-end", type=_number_or_off, metavar="V",
                   help="humanoid, training only: at an arrival where the critic's V_o is below V, end the layout "
                        "there (--alarm-end-ahead), as a walk is told at its alarm (default: off); on --resume, "
                        "recorded as a change, and 'off' switches it (and its --alarm-critic) off")
    t.add_argument("--alarm-end-ahead", type=int, choices=[0, 1],
                   help="with --alarm-end: end the layout on the stone arrived on (0, default) or the next (1); "
                        "on --resume, recorded as a change")
    t.add_argument("--alarm-end-share", type=float, metavar="P",
                   help="with --alarm-end: the share of the alarms that end their layout (default 1); on --resume, "
                        "recorded as a change")
    t.add_argument("--alarm-critic", metavar="ZIP",
                   help="with --alarm-end: the SB3 .zip whose critic decides the alarms (default: the trained "
                        "model's own; recorded relative to the run directory, so a resume finds it from any working "
                        "directory); on --resume, recorded as a change")
    t.add_argument("--body", choices=["allsteps", "v1"],
                   help="humanoid: the body (default allsteps, ALLSTEPS's walker3d.xml placement; v1: the body of "
                        "runs before session 24); on --resume, recorded as a change (the weights carry over)")
    _add_task_rule_args(t, recorded=True)
    t.add_argument("--n-epochs", type=_positive_int, metavar="K",
                   help="PPO epochs per update (default: the task preset, 10); on --resume, recorded as a change")
    t.add_argument("--gamma", type=float, metavar="G",
                   help="discount factor (default: the task preset, humanoid 0.99); on --resume, recorded as a change")
    t.add_argument("--gae-lambda", type=float, metavar="L",
                   help="GAE lambda (default: the task preset, 0.95); on --resume, recorded as a change")
    t.add_argument("--learning-rate", type=float, metavar="LR",
                   help="Adam learning rate (with a per-update decay, the start; default: the task preset, "
                        "3e-4); on --resume, recorded as a change")
    t.add_argument("--lr-min", type=float, metavar="LR",
                   help="floor of a per-update learning-rate decay (humanoid: 3e-5, reached after ~230 updates); "
                        "on --resume, recorded as a change")
    t.add_argument("--reset-action-std", type=float, metavar="S",
                   help="on --resume: set the policy's action std to S in every dimension, once (more "
                        "exploration for a skill the run has not found); recorded as a change")
    t.add_argument("--visited-starts", type=float, metavar="P",
                   help="humanoid: share of episode resets that start from a state an earlier episode reached "
                        "(envs/humanoid_stones/visited.py; default 0); on --resume, recorded as a change")
    t.add_argument("--visited-min-target", type=int, metavar="K",
                   help="humanoid, --visited-starts: snapshots from arrivals whose new target is stone K or "
                        "later (default 5: two drawn stones behind); on --resume, recorded as a change")
    t.add_argument("--visited-failed-climbs", action=argparse.BooleanOptionalAction, default=None,
                   help="humanoid, --visited-starts: keep only the snapshots one stone before a big step up the "
                        "training walk then failed (visited.py, why); on --resume, recorded as a change")
    t.add_argument("--normalize-reward", action="store_true",
                   help="train on rewards scaled by the running return std (V_o is scaled back on load)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.set_defaults(func=cmd_train_expert)

    se = sub.add_parser("ship-expert", help="make a training run's latest checkpoint the task's shipped expert",
                        description="Copy a PPO run's latest checkpoint (policy only), its networks and a fresh "
                                    "reference evaluation into the package's shipped expert for the task.")
    se.add_argument("--task", required=True, help=f"task name ({tasks})")
    se.add_argument("--run", required=True, help="train-expert run directory")
    se.add_argument("--episodes", type=_positive_int, default=20, help="reference episodes (expert and random)")
    se.add_argument("--dest", help="expert directory to write (default: the package's shipped/TASK/expert)")
    se.set_defaults(func=cmd_ship_expert)

    e = sub.add_parser("evaluate", help="evaluate a policy with an executor; writes OUT/eval.json",
                       description="Evaluate a policy for N seeded episodes and write OUT/eval.json.")
    e.add_argument("--task", help=f"task name ({tasks})")
    e.add_argument("--env-id", help="any gymnasium id instead of --task (no normalisation)")
    e.add_argument("--policy", help="expert dir, SB3 .zip or chunk-policy dir (default: the shipped expert)")
    e.add_argument("--executor", default="single", choices=["single", "fixed", "repeat", "receding", "adaptive", "variable"],
                   help="how the policy is queried (default single)")
    e.add_argument("--H", type=_positive_int, help="chunk length for repeat / receding executors")
    e.add_argument("--n-action-steps", type=_positive_int, help="receding horizon: actions run per query")
    e.add_argument("--episodes", type=_positive_int, default=100, help="episodes (default 100)")
    e.add_argument("--seed", type=int, default=10_000, help="episode i uses seed + i (default 10000)")
    e.add_argument("--out", required=True, help="output directory for eval.json")
    e.add_argument("--level", type=int, help="humanoid: curriculum level 0 (flat) .. 5 (default 5, the hardest)")
    e.add_argument("--body", choices=["allsteps", "v1"],
                   help="humanoid: the body (default: the one the policy's run trained, else allsteps; v1: the "
                        "body of sessions 1-23)")
    _add_task_rule_args(e, recorded=False)
    e.add_argument("--expert", help="single-step expert for repeat/adaptive/variable (default: the policy's own)")
    e.add_argument("--value", help="chunked-value dir (from fit-value) for --executor adaptive|variable")
    e.add_argument("--rho", type=float, help="regret threshold ratio in (0, 1) (Algorithm 2)")
    e.add_argument("--H-max", type=_positive_int, help="variable executor: longest prefix considered")
    e.add_argument("--scale", default="max0", choices=["max0", "abs"],
                   help="threshold rho*max(V_o,0) (Algorithm 2) or rho*|V_o| (negative-value tasks)")
    e.set_defaults(func=cmd_evaluate)

    c = sub.add_parser("compare", help="paired comparison of two policies' evaluations on the same episodes",
                       description="Pair the episodes of evaluations run with the same seeds (BEFORE_i with AFTER_i) "
                                   "and report the mean return difference with its paired standard error.")
    c.add_argument("--before", nargs="+", required=True, metavar="EVAL", help="eval dirs (or eval.json files)")
    c.add_argument("--after", nargs="+", required=True, metavar="EVAL", help="as many, same seeds, same order")
    c.add_argument("--out", help="write the comparison to this JSON file")
    c.set_defaults(func=cmd_compare)

    d = sub.add_parser("distill", help="learn a chunk policy pi^H from an expert (bc, dagger, dass, rbcss)",
                       description="Learn a chunk policy pi^H from a single-step expert; writes OUT/policy.safetensors, "
                                   "log.jsonl, config.json and eval.json.")
    d.add_argument("--H", type=_positive_int, help="chunk size (required unless --resume)")
    d.add_argument("--learner", default="rbcss", choices=["bc", "dagger", "dass", "rbcss"], help="default rbcss")
    _add_distill_args(d, single=True)
    d.set_defaults(func=cmd_distill)

    w = sub.add_parser("sweep", help="distil over H x learner, add the action-repeat baseline, write table + figures",
                       description="Sweep chunk sizes and learners at one env-step budget; writes results.csv, "
                                   "results.md and the figures (Figs. 6.2-6.4, 6.7) as PNGs.")
    w.add_argument("--H", type=_positive_int, nargs="+", required=True, help="chunk sizes")
    w.add_argument("--learners", nargs="+", default=["bc", "dagger", "dass", "rbcss"], choices=["bc", "dagger", "dass", "rbcss"])
    w.add_argument("--bootstrap-ablation-H", type=_positive_int, help="also run RBCSS without bootstrap at this H (Fig. 6.7)")
    w.add_argument("--seeds", type=int, nargs="+", help="several seeds: every cell once per seed (default: --seed)")
    w.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS",
                   help="run the cells as Ray tasks: a local Ray instance, or ADDRESS (auto, ray://host:10001)")
    _add_distill_args(w, single=False)
    w.set_defaults(func=cmd_sweep)

    g = sub.add_parser("grid", help="task x H x rho x seed: distil, fit V_c, evaluate fixed and adaptive; one table",
                       description="For every task, H and seed: learn pi^H from the task's shipped expert, fit V_c, "
                                   "and evaluate the chunk alone and the adaptive executors at every rho on the same "
                                   "episodes; writes grid.csv and grid.md (with a table over seeds). Locally a killed "
                                   "grid goes on where it stopped; --ray runs the cells as Ray tasks.")
    g.add_argument("--tasks", nargs="+", required=True, help="task names")
    g.add_argument("--H", type=_positive_int, nargs="+", required=True, help="chunk sizes")
    g.add_argument("--rho", type=float, nargs="+", required=True, help="regret thresholds in (0, 1)")
    g.add_argument("--seeds", type=int, nargs="+", default=[0])
    g.add_argument("--learner", default="rbcss", choices=["bc", "dagger", "dass", "rbcss"])
    g.add_argument("--executors", nargs="+", default=["adaptive", "variable"], choices=["adaptive", "variable"])
    g.add_argument("--value-episodes", type=_positive_int, default=100, help="pi^H roll-outs for the V_c fit")
    g.add_argument("--episodes", type=_positive_int, default=100, help="evaluation episodes per row")
    g.add_argument("--scale", default="auto", choices=["auto", "max0", "abs"],
                   help="threshold rho*max(V_o,0) or rho*|V_o|; auto: abs where the expert's returns are negative")
    g.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS", help="run the cells as Ray tasks")
    for flag, kw in (("--iterations", dict(type=_positive_int, default=30)),
                     ("--steps-per-iteration", dict(type=_positive_int, default=1000)),
                     ("--max-updates", dict(type=_positive_int)), ("--eval-episodes", dict(type=_positive_int, default=20))):
        g.add_argument(flag, **kw, help="as for distill")
    g.add_argument("--out", required=True, help="grid directory (a killed grid resumes in it)")
    g.set_defaults(func=cmd_grid, noise="repeat", no_bootstrap=False, freeze_iterations=2, no_early_stop=False, seed=0)

    q = sub.add_parser("quickstart", help="the README's main job: evaluate the expert, learn chunk policies",
                       description="Evaluate the task's shipped expert, then learn RBCSS chunk policies for a few H "
                                   "and print H, learner, normalised return +- s.e. and control frequency.")
    q.add_argument("--task", default="pendulum", help="default pendulum")
    q.add_argument("--H", type=_positive_int, nargs="+", default=[4, 10], help="chunk sizes (default 4 10)")
    q.add_argument("--iterations", type=_positive_int, default=8, help="RBCSS iterations per H (default 8)")
    q.add_argument("--episodes", type=_positive_int, default=100, help="evaluation episodes (default 100)")
    q.add_argument("--out", default="runs/quickstart", help="output directory (must be new)")
    q.set_defaults(func=cmd_quickstart)

    x = sub.add_parser("export", help="export pi^H, the expert (pi*, V_o) and V_c to ONNX for the light runtime",
                       description="Write an ONNX bundle (networks + manifest.json) that chunkrl.deploy.runtime runs "
                                   "without torch; `evaluate --policy BUNDLE` runs it through onnxruntime.")
    x.add_argument("--policy", required=True, help="chunk-policy dir (from distill)")
    x.add_argument("--expert", help="expert (default: the one the policy was distilled from)")
    x.add_argument("--value", help="chunked-value dir (from fit-value): adds V_c, and V_o if fitted there")
    x.add_argument("--task", help="task, for probe observations from real resets and a shape check")
    x.add_argument("--env-id", help="gymnasium id instead of --task")
    x.add_argument("--out", required=True, help="bundle directory (must be new or empty)")
    x.set_defaults(func=cmd_export)

    f = sub.add_parser("fit-value", help="fit the chunked value V_c^h (Eq. 5.1) for a chunk policy",
                       description="Fit V_c^h, h = 1..H, from pi^H roll-outs with the expert's V_o bootstrap (Eq. 5.1).")
    f.add_argument("--task")
    f.add_argument("--env-id")
    f.add_argument("--policy", required=True, help="chunk-policy dir (from distill)")
    f.add_argument("--expert", help="expert with V_o (default: the one the policy was distilled from)")
    f.add_argument("--episodes", type=_positive_int, default=30, help="pi^H roll-outs (default 30)")
    f.add_argument("--epochs", type=_positive_int, default=100)
    f.add_argument("--target", choices=("value", "paired-regret"), default="value",
                   help="value: V_c^h by Eq. 5.1 (thesis); paired-regret: fit the regret directly from "
                        "expert and chunk roll-outs out of one saved state (common random numbers)")
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--out", required=True)
    f.set_defaults(func=cmd_fit_value)

    r = sub.add_parser("rho-sweep", help="adaptive / variable executors over rho: table + Figs. 6.8-6.9",
                       description="Evaluate adaptive and variable-length chunking over rho; writes rho_sweep.json/.md and PNGs.")
    r.add_argument("--task")
    r.add_argument("--env-id")
    r.add_argument("--policy", required=True)
    r.add_argument("--value", required=True)
    r.add_argument("--expert")
    r.add_argument("--rhos", type=float, nargs="+", default=[0.02, 0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 0.9])
    r.add_argument("--executors", nargs="+", default=["adaptive", "variable"], choices=["adaptive", "variable"])
    r.add_argument("--H-max", type=_positive_int)
    r.add_argument("--scale", default="max0", choices=["max0", "abs"])
    r.add_argument("--episodes", type=_positive_int, default=100)
    r.add_argument("--seed", type=int, default=10_000)
    r.add_argument("--out", required=True)
    r.set_defaults(func=cmd_rho_sweep)

    rn = sub.add_parser("render", help="render an episode offscreen: MP4 or filmstrip PNG (Fig. 6.5)",
                        description="Render a policy's episode offscreen to an MP4 or a filmstrip PNG.")
    rn.add_argument("--task")
    rn.add_argument("--env-id")
    rn.add_argument("--policy", help="expert dir, SB3 .zip or chunk-policy dir (default: the shipped expert)")
    rn.add_argument("--executor", default=None, choices=["single", "fixed", "repeat", "receding", "adaptive", "variable"],
                    help="default: fixed for a chunk policy, single for an expert")
    rn.add_argument("--H", type=_positive_int)
    rn.add_argument("--n-action-steps", type=_positive_int)
    rn.add_argument("--expert")
    rn.add_argument("--value")
    rn.add_argument("--rho", type=float)
    rn.add_argument("--H-max", type=_positive_int)
    rn.add_argument("--scale", default="max0", choices=["max0", "abs"])
    rn.add_argument("--steps", type=_positive_int, default=24, help="control steps to render (default 24, as Fig. 6.5)")
    rn.add_argument("--every", type=_positive_int, default=1, help="render every K-th control step (default 1)")
    rn.add_argument("--last", action="store_true",
                    help="the episode's last --steps control steps, ending at its fall or time limit "
                         "(a deterministic executor; the episode is run twice)")
    rn.add_argument("--columns", type=_positive_int, help="filmstrip frames per row (default: the chunk size)")
    rn.add_argument("--seed", type=int, default=10_000)
    rn.add_argument("--level", type=int, help="humanoid: curriculum level 0 .. 5 (default 5)")
    rn.add_argument("--out", required=True, help="FILE.png or FILE.mp4")
    rn.set_defaults(func=cmd_render)

    pl = sub.add_parser("plot", help="redraw a sweep's figures from its logged files",
                        description="Redraw the PNG figures of a sweep directory from its log files.")
    pl.add_argument("--sweep", help="sweep directory (its figures; with --tradeoff: the fixed-chunk points)")
    pl.add_argument("--tradeoff", nargs="+", metavar="RHO_DIR",
                    help="rho-sweep dirs: draw normalised return against control rate into --out")
    pl.add_argument("--training", metavar="RUN_DIR", nargs="+",
                    help="a train-expert run: its learning curves into --out; several runs: compared at equal steps")
    pl.add_argument("--out", help="PNG path for --tradeoff or --training")
    pl.set_defaults(func=cmd_plot)
    return p


def main(argv: list[str] | None = None) -> int:
    import os

    import torch

    # Small MLPs: one thread is fastest (1.2 ms vs 5.3 ms per update with two threads
    # while another process runs, measured on this 2-core machine). CHUNKRL_THREADS overrides.
    torch.set_num_threads(int(os.environ.get("CHUNKRL_THREADS", "1")))
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "task", None) is None and getattr(args, "env_id", None) is None and args.command in ("evaluate", "sweep", "fit-value", "rho-sweep", "render"):
        parser.error(f"{args.command} needs --task or --env-id")
    try:
        return int(args.func(args) or 0)
    except ChunkRLError as exc:
        print(f"chunkrl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("chunkrl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
