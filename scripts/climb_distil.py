"""Search the failed big steps up for passes, then distil the passes into the expert's actor (session 48).

One round: ``--steps`` deterministic steps of ``--envs`` level-5 episodes with the policy
(``rescue.collect``, which also keeps every visited state and its mean action), the cross-entropy
search from each failed climb's snapshot one stone before (``rescue.search``, up to
``--max-climbs``), then ``rescue_distil.distil``: the actor's mean regressed onto the passes found
(and their mirror images), anchored to its own mean on the visited states. Written to ``--out``:
``model.zip`` (the fine-tuned expert, with the policy's ``config.json`` beside it so the tools build
its env), ``summary.json`` (counts, searched climbs, losses) and, with ``--check-steps``, the climbs'
pass rate of the old and the new policy on fresh layouts (``--check-seed``), the same episodes.

    python scripts/climb_distil.py --policy src/chunkrl/shipped/humanoid/expert/model.zip --out /tmp/distil-r1
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np
import torch

from chunkrl.envs.humanoid_stones.landing import BIG_STEP_DZ
from chunkrl.envs.humanoid_stones.mirror import humanoid_mirror
from chunkrl.envs.humanoid_stones.probe import expert_batch
from chunkrl.envs.humanoid_stones.rescue import SearchConfig, collect, replay, search
from chunkrl.experts.rescue_distil import DistilConfig, distil


def climb_check(policy_path: str, level: int, envs: int, steps: int, seed: int) -> dict:
    """Deterministic climbs of a policy on the layouts of ``seed``: counts and the pass rate."""
    model, env = expert_batch(policy_path, level, envs, seed)
    climbs = collect(model, env, BIG_STEP_DZ, steps)
    env.close()
    passed = sum(c["outcome"] == "passed" for c in climbs)
    return {"climbs": len(climbs), "passed": passed, "pass_rate": passed / max(len(climbs), 1)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", required=True, help="SB3 .zip of a humanoid expert")
    p.add_argument("--out", required=True, help="directory for model.zip, config.json and summary.json")
    p.add_argument("--level", type=int, default=5)
    p.add_argument("--envs", type=int, default=100)
    p.add_argument("--steps", type=int, default=3000, help="control steps of the batch collecting climbs")
    p.add_argument("--seed", type=int, default=999)
    p.add_argument("--max-climbs", type=int, default=150, help="failed climbs searched")
    p.add_argument("--search-envs", type=int, default=128, help="rows of the search batch (replays per iteration)")
    p.add_argument("--iterations", type=int, default=6)
    p.add_argument("--enough", type=int, default=16,
                   help="stop a climb's search at an iteration with this many passes (0: never)")
    p.add_argument("--knot-every", type=int, default=10, help="control steps between the search offset's knots")
    p.add_argument("--search-std", type=float, default=0.2, help="the search's first std of the offset's knots")
    p.add_argument("--offset-cost", type=float, default=0.0,
                   help="the search's score minus this x the squared offsets applied (prefer small changes)")
    p.add_argument("--horizon", type=int, default=200)
    p.add_argument("--keep", type=int, default=16, help="passes per climb distilled (the best-scoring)")
    p.add_argument("--anchor-every", type=int, default=2, help="keep every n-th visited step as an anchor")
    p.add_argument("--updates", type=int, default=2000)
    p.add_argument("--lr", type=float, default=3e-5)
    p.add_argument("--anchor-weight", type=float, default=1.0)
    p.add_argument("--check-steps", type=int, default=0, help="steps of the old/new climb check (0: none)")
    p.add_argument("--check-seed", type=int, default=4242)
    p.add_argument("--in-sample", action="store_true",
                   help="replay the new policy from the round's snapshots (the climbs searched, failed, passed)")
    p.add_argument("--data", help="an earlier round's data.npz: skip the collection and the search, distil again")
    a = p.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    scfg = SearchConfig(iterations=a.iterations, horizon=a.horizon, knot_every=a.knot_every, init_std=a.search_std,
                        enough=a.enough if a.enough > 0 else None, keep=a.keep, offset_cost=a.offset_cost)
    dcfg = DistilConfig(updates=a.updates, lr=a.lr, anchor_weight=a.anchor_weight)
    t0 = time.perf_counter()
    model, env = expert_batch(a.policy, a.level, a.envs, a.seed)
    mirror = humanoid_mirror(env.model, observe_behind=env.task.observe_behind)
    visited: list | None = None if a.data else []
    climbs = collect(model, env, BIG_STEP_DZ, a.steps, visited)  # deterministic: --data's round sees the same
    env.close()
    if a.data:
        data = dict(np.load(a.data))
        summary = json.loads((Path(a.data).parent / "summary.json").read_text())
        if summary["climbs"] != len(climbs):
            raise SystemExit(f"{a.data} came from other climbs ({summary['climbs']}, here {len(climbs)}): "
                             "give the round's --policy, --envs, --steps and --seed")
        summary = {"data": a.data, "search_args": summary.get("search_args", summary["args"]),
                   **{k: summary[k] for k in ("climbs", "fell", "searched", "passable", "search_wall_s",
                                              "searched_climbs")}}
    else:
        data, summary = gather(a, scfg, model, climbs, visited)
        np.savez(out / "data.npz", **data)
    losses = distil(model.policy, data["rescue_obs"], data["rescue_actions"], data["anchor_obs"],
                    data["anchor_actions"], dcfg, mirror)
    model.save(out / "model.zip")
    src = Path(a.policy).parent / "config.json"
    if src.is_file():
        shutil.copy2(src, out / "config.json")
    summary = {"args": vars(a), **summary, "distil": losses}  # in --data mode search_args are the search's
    print(f"passable {summary['passable']} of {summary['searched']}; distil {losses}", flush=True)
    if a.in_sample:
        summary["in_sample"] = in_sample(a, model, climbs, summary["searched_climbs"])
        print(f"in sample, the distilled policy's pass rate from the snapshots: {summary['in_sample']}", flush=True)
    if a.check_steps:
        summary["check"] = {name: climb_check(path, a.level, a.envs, a.check_steps, a.check_seed)
                            for name, path in (("before", a.policy), ("after", str(out / "model.zip")))}
        print(f"check (seed {a.check_seed}): {summary['check']}")
    summary["wall_s"] = time.perf_counter() - t0
    (out / "summary.json").write_text(json.dumps(summary, indent=1))


def in_sample(a, model, climbs: list[dict], searched: list[dict], passed_max: int = 200) -> dict:
    """The new policy replayed without noise from the round's own snapshots: the searched failed
    climbs the search passed and those it did not, the failed ones not searched, and the first
    ``passed_max`` passed ones (the anchor's)."""
    fell = [c for c in climbs if c["outcome"] == "fell"]
    groups = {"searched_passable": [c for c, s in zip(fell, searched) if s["first_pass"] is not None],
              "searched_unpassable": [c for c, s in zip(fell, searched) if s["first_pass"] is None],
              "fell_not_searched": fell[len(searched):],
              "passed": [c for c in climbs if c["outcome"] == "passed"][:passed_max]}
    _, env = expert_batch(a.policy, a.level, a.search_envs, a.seed + 1)
    env.reset()
    out = {}
    for name, cs in groups.items():
        ok = replay(model, env, cs, 1, 0.0, a.horizon, np.random.default_rng(0))[:, 0] if cs else np.zeros(0, bool)
        out[name] = {"climbs": len(cs), "passed": int(ok.sum())}
    env.close()
    return out


def gather(a, scfg: SearchConfig, model, climbs: list[dict], visited: list) -> tuple[dict, dict]:
    """The search from the failed climbs: -> (the arrays distil takes, the counts and searched climbs)."""
    t0 = time.perf_counter()
    fell = [c for c in climbs if c["outcome"] == "fell"]
    print(f"{len(climbs)} climbs, {len(fell)} fell; searching {min(len(fell), a.max_climbs)}", flush=True)
    _, search_env = expert_batch(a.policy, a.level, a.search_envs, a.seed + 1)
    search_env.reset()
    rng = np.random.default_rng(a.seed)
    searched, rescue_obs, rescue_act = [], [], []
    for j, c in enumerate(fell[:a.max_climbs]):
        r = search(model, search_env, c, scfg, rng)
        passes = r.pop("passes")
        searched.append({"stone": c["stone"], "up_dz": c["up_dz"], "fell_on_high": c["fell_on_high"], **r,
                         "kept": len(passes), "kept_steps": sum(len(x["obs"]) for x in passes)})
        rescue_obs += [x["obs"] for x in passes]
        rescue_act += [x["actions"] for x in passes]
        if j % 10 == 9:
            n = sum(s["first_pass"] is not None for s in searched)
            print(f"  searched {j + 1}: {n} passable", flush=True)
    search_env.close()
    if not rescue_obs:
        raise SystemExit("the search found no pass: nothing to distil")
    # The anchor: every visited step but those of the failed climbs (there the searched passes are the target).
    failed_ids = np.array([c["id"] for c in fell])
    keep = ~np.isin(np.concatenate([ids for _, _, ids in visited]), failed_ids)
    keep[np.arange(len(keep)) % a.anchor_every != 0] = False
    data = {"rescue_obs": np.concatenate(rescue_obs), "rescue_actions": np.concatenate(rescue_act),
            "anchor_obs": np.concatenate([o for o, _, _ in visited])[keep],
            "anchor_actions": np.concatenate([x for _, x, _ in visited])[keep]}
    summary = {"climbs": len(climbs), "fell": len(fell), "searched": len(searched),
               "passable": sum(s["first_pass"] is not None for s in searched),
               "search_wall_s": time.perf_counter() - t0, "searched_climbs": searched}
    return data, summary


if __name__ == "__main__":
    main()
