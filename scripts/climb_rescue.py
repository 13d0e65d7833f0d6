"""Is a failed big step up passable from where the walk stood? Noisy replays from a snapshot (session 48).

Five PPO arms from 492.8M left the big step up failing ~0.25 per attempt (docs/humanoid-log.md,
session 47), and the statics (``scripts/climb_statics.py``) say a one-leg hold at those heights is
within the torque limits. This asks the dynamic question. Phase 1 rolls deterministic episodes in the
batched env and, at each arrival on a stone ``s - 1`` whose next stone ``s`` is more than ``--dz``
m higher, keeps a snapshot of the row (physics and task; the whole layout is drawn at reset, so the
stones ahead are in it). The climb has *passed* when the walk arrives on ``s + 1`` (the stone after
the high one) and *fallen* when the episode ends first; climbs cut by the 1000-step limit are
dropped (``--lead 0`` takes the snapshot on landing on ``s`` instead, ``--lead 2`` on arriving at ``s - 2``).
Phase 2 loads each snapshot into ``--rollouts`` rows and replays the same policy from it
with its mean action plus independent Gaussian noise of each ``--sigma`` (0: the deterministic walk
again, which must reproduce the phase-1 outcome), for at most ``--horizon`` control steps. Printed:
per sigma, the replays' pass rate from the failed and from the passed climbs' snapshots, and the
share of failed climbs that at least one replay passes (``rescued``): a failed climb some replay
passes is passable from the state the walk was in one stone before it. With ``--search-climbs N``, phase 3
runs the cross-entropy search for a smooth offset to the actions that passes (``rescue.search``) from the first N
failed climbs. The pieces are in ``envs/humanoid_stones/rescue.py``.

    python scripts/climb_rescue.py --policy src/chunkrl/shipped/humanoid/expert/model.zip --json out.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from chunkrl.envs.humanoid_stones.landing import BIG_STEP_DZ
from chunkrl.envs.humanoid_stones.probe import add_rollout_args, expert_batch
from chunkrl.envs.humanoid_stones.rescue import FEATURES, SearchConfig, collect, replay, search


def by_feature(climbs: list[dict], bins: int = 4) -> dict:
    """Per feature: the pass rate of the (deterministic) climbs in its quantile bins, and the
    correlation of the feature with passing."""
    ok = np.array([c["outcome"] == "passed" for c in climbs], float)
    out = {}
    for f in FEATURES:
        x = np.array([c[f] for c in climbs])
        edges = np.quantile(x, np.linspace(0, 1, bins + 1))
        k = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, bins - 1)
        out[f] = {"edges": edges.round(3).tolist(), "pass_rate": [float(ok[k == b].mean()) for b in range(bins)],
                  "correlation": float(np.corrcoef(x, ok)[0, 1])}
    return out


def summary(climbs: list[dict], passed: np.ndarray) -> dict:
    """Pass rates of the replays from the failed and the passed climbs, and the failed climbs rescued."""
    out = {}
    for outcome in ("fell", "passed"):
        idx = [j for j, c in enumerate(climbs) if c["outcome"] == outcome]
        if not idx:
            continue
        p = passed[idx]
        rate = p.mean(axis=1)
        out[outcome] = {"climbs": len(idx), "replay_pass_rate": float(rate.mean()),
                        "replay_pass_rate_se": float(rate.std(ddof=1) / np.sqrt(len(idx))) if len(idx) > 1 else None,
                        "some_replay_passed": float(p.any(axis=1).mean()),
                        "every_replay_passed": float(p.all(axis=1).mean()),
                        "climbs_by_replay_pass_rate": np.histogram(rate, bins=np.linspace(0, 1, 6))[0].tolist()}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_rollout_args(p, "also write the per-climb results and the summary here")
    p.add_argument("--dz", type=float, default=BIG_STEP_DZ, help="a climb: a stone this much (m) above the one before")
    p.add_argument("--rollouts", type=int, default=16, help="replays per climb and sigma")
    p.add_argument("--sigma", type=float, nargs="+", default=[0.0, 0.045, 0.1, 0.2],
                   help="std of the Gaussian noise added to the mean action in the replays (0: deterministic)")
    p.add_argument("--horizon", type=int, default=300, help="control steps a replay may take to pass")
    p.add_argument("--lead", type=int, default=1,
                   help="snapshot this many stones before the high one (0: on landing on it; 2: two stones before)")
    p.add_argument("--replay-envs", type=int, default=128, help="rows of the replay batch")
    p.add_argument("--max-passed", type=int, default=100, help="passed climbs replayed (the first ones), as a control")
    p.add_argument("--search-climbs", type=int, default=0, help="failed climbs searched with the CEM (phase 3)")
    p.add_argument("--search-iterations", type=int, default=6)
    p.add_argument("--search-std", type=float, default=0.2, help="the CEM's first std of the offset's knots")
    p.add_argument("--knot-every", type=int, default=10, help="control steps between the offset's knots")
    p.add_argument("--elite", type=int, default=16, help="offsets kept per CEM iteration")
    a = p.parse_args()
    if any(s < 0 for s in a.sigma) or a.rollouts < 1 or a.horizon < 1 or a.knot_every < 1:
        raise SystemExit("--sigma must be >= 0, --rollouts, --horizon and --knot-every >= 1")
    if not 1 <= a.elite <= a.replay_envs:
        raise SystemExit("--elite must be in 1..--replay-envs")
    if a.search_std <= 0:
        raise SystemExit("--search-std must be > 0")
    torch.set_num_threads(1)
    model, env = expert_batch(a.policy, a.level, a.envs, a.seed)
    climbs = collect(model, env, a.dz, a.steps, lead=a.lead)
    env.close()
    fell = [c for c in climbs if c["outcome"] == "fell"]
    kept = fell + [c for c in climbs if c["outcome"] == "passed"][:a.max_passed]
    feats = by_feature(climbs)
    out_features = feats
    print("pass rate by quantile of each feature (correlation with passing):")
    for f, v in sorted(feats.items(), key=lambda kv: -abs(kv[1]["correlation"])):
        print(f"  {f:13s} {v['correlation']:+.2f}  edges {v['edges']}  pass {[round(r, 2) for r in v['pass_rate']]}")
    print(f"level {a.level}: {len(climbs)} climbs of more than {a.dz} m in {a.envs} x {a.steps} steps, "
          f"{len(fell)} fell ({sum(c['fell_on_high'] for c in fell)} after arriving on the high stone); "
          f"replaying {len(kept)}")
    _, replay_env = expert_batch(a.policy, a.level, a.replay_envs, a.seed + 1)
    replay_env.reset()
    rng = np.random.default_rng(a.seed)
    out = {"args": vars(a), "climbs": len(climbs), "fell": len(fell), "by_feature": out_features,
           "by_sigma": {}}
    per_climb = {k: [c[k] for c in kept] for k in ("outcome", "fell_on_high", "stone", *FEATURES)}
    for sigma in a.sigma:
        n = 1 if sigma == 0 else a.rollouts
        passed = replay(model, replay_env, kept, n, sigma, a.horizon, rng)
        s = summary(kept, passed)
        out["by_sigma"][str(sigma)] = s
        per_climb[f"pass_rate_sigma_{sigma}"] = passed.mean(axis=1).tolist()
        for outcome, v in s.items():
            se = f" +- {v['replay_pass_rate_se']:.3f}" if v["replay_pass_rate_se"] else ""
            print(f"sigma {sigma}: from the {v['climbs']} {outcome} climbs' snapshots, {n} replays each: pass rate "
                  f"{v['replay_pass_rate']:.3f}{se}; some replay passed in {v['some_replay_passed']:.2f}, "
                  f"all in {v['every_replay_passed']:.2f}; "
                  f"climbs by pass rate in fifths {v['climbs_by_replay_pass_rate']}")
    if a.search_climbs:
        found = []
        cfg = SearchConfig(a.search_iterations, a.horizon, a.knot_every, a.search_std, a.elite)
        for j, c in enumerate(fell[:a.search_climbs]):
            r = search(model, replay_env, c, cfg, rng)
            passes = r.pop("passes")
            r["best_score"] = passes[0]["score"] if passes else None
            found.append({"stone": c["stone"], "up_dz": c["up_dz"], "fell_on_high": c["fell_on_high"], **r})
            print(f"search {j}: dz {c['up_dz']:.3f} m, passed per iteration {r['passed_by_iteration']}", flush=True)
        n_found = sum(r["first_pass"] is not None for r in found)
        print(f"search: {n_found} of {len(found)} failed climbs passed by some offset "
              f"({a.search_iterations} iterations of {a.replay_envs})")
        out["search"] = {"climbs": found, "passable": n_found, "searched": len(found)}
    replay_env.close()
    out["per_climb"] = per_climb
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
