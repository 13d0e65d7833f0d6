"""The expert's walk with and without a lookahead guard on the same layouts (session 51; envs/humanoid_stones/lookahead.py).

Row i of one batch runs episode i of ``chunkrl evaluate --seed S`` (its layout: ``seed_rows``), deterministic, first
plain and then guarded: on each arrival the row's next ``--horizon`` steps are replayed in the simulator, and a
replay that falls (or stands: fewer than ``--min-arrivals`` new stones) starts a cross-entropy search for an offset
that passes. The batched walk is not evaluate's single env to the bit (the walk is chaotic and the two differ in the
last bits), so the plain walk here is the baseline, run side by side. Written to ``--out`` (JSON): both walks' returns,
stones, falls, stalls (up at the end but no stone in the last ``--horizon`` steps) per episode, the paired
difference of the returns, and what the guard did and cost (``events``: every check and search).

    python scripts/lookahead_eval.py --policy src/chunkrl/shipped/humanoid/expert/model.zip --episodes 20 \\
        --out results/humanoid/lookahead/shipped-level5-seed10000.json
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from chunkrl.envs.humanoid_stones.lookahead import LookaheadConfig, guarded_walk
from chunkrl.envs.humanoid_stones.probe import expert_batch
from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv
from chunkrl.nets import atomic_write_json
from chunkrl.runtime.build import policy_env_kwargs


def summarise(walk: dict, horizon: int) -> dict:
    r, fell = np.array(walk["returns"]), np.array(walk["fell"])
    stood = ~fell & (np.array(walk["lengths"]) - np.array(walk["last_arrival"]) > horizon)
    return {"mean": float(r.mean()), "stderr": float(r.std(ddof=1) / np.sqrt(len(r))) if len(r) > 1 else None,
            "fall_rate": float(fell.mean()), "stall_rate": float(stood.mean()),
            "mean_stones": float(np.mean(walk["stones"])), "mean_length": float(np.mean(walk["lengths"]))}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default="src/chunkrl/shipped/humanoid/expert/model.zip", help="SB3 .zip")
    p.add_argument("--level", type=int, default=5)
    p.add_argument("--episodes", type=int, default=20, help="episodes, one row each, side by side")
    p.add_argument("--seed", type=int, default=10000, help="episode i has evaluate's layout for seed + i")
    p.add_argument("--search-envs", type=int, default=128, help="rows of the search batch: candidates per iteration")
    p.add_argument("--rng", type=int, default=0, help="the search's random generator")
    for f in ("horizon", "check_every", "iterations", "knot_every", "init_std", "elite", "enough",
              "value_weight", "min_arrivals"):
        default = getattr(LookaheadConfig, f)
        p.add_argument("--" + f.replace("_", "-"), type=type(default), default=default,
                       help=f"LookaheadConfig.{f} (default {default})")
    p.add_argument("--no-prefer-standing", dest="prefer_standing", action="store_false",
                   help="LookaheadConfig.prefer_standing False: a stand scores as a fall")
    p.add_argument("--keep-plan-without-pass", action="store_true",
                   help="LookaheadConfig.keep_plan_without_pass: install passes only")
    p.add_argument("--out", required=True, help="JSON file")
    a = p.parse_args(argv)
    cfg = LookaheadConfig(**{f: getattr(a, f) for f in LookaheadConfig.__dataclass_fields__})
    if a.episodes < 1 or a.search_envs <= cfg.elite:
        raise SystemExit("--episodes must be >= 1 and --search-envs > --elite")
    torch.set_num_threads(1)
    kwargs = policy_env_kwargs("humanoid", Path(a.policy))
    walks, seconds = {}, {}
    for name in ("plain", "guarded"):
        model, env = expert_batch(a.policy, a.level, a.episodes, a.seed)
        env.seed_rows(range(a.seed, a.seed + a.episodes))
        checker = searcher = None
        if name == "guarded":
            checker = HumanoidStonesVecEnv(a.episodes, seed=a.seed + 1, curriculum_level=a.level, **kwargs)
            searcher = HumanoidStonesVecEnv(a.search_envs, seed=a.seed + 2, curriculum_level=a.level, **kwargs)
            checker.reset()
            searcher.reset()
        t0 = time.time()
        events = []
        walks[name] = guarded_walk(model, env, checker, searcher, cfg, np.random.default_rng(a.rng), events)
        walks[name]["events"] = events
        seconds[name] = round(time.time() - t0, 1)
        for e in (env, checker, searcher):
            if e is not None:
                e.close()
        print(name, json.dumps(summarise(walks[name], cfg.horizon)), f"{seconds[name]} s", flush=True)
    diff = np.array(walks["guarded"]["returns"]) - np.array(walks["plain"]["returns"])
    out = {"args": vars(a), "config": asdict(cfg), "seconds": seconds,
           **{name: {**summarise(w, cfg.horizon), "walk": w} for name, w in walks.items()},
           "paired_diff": float(diff.mean()),
           "paired_diff_se": float(diff.std(ddof=1) / np.sqrt(len(diff))) if len(diff) > 1 else None}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(Path(a.out), out)
    print(json.dumps({k: out[k] for k in ("paired_diff", "paired_diff_se", "seconds")}), flush=True)


if __name__ == "__main__":
    main()
