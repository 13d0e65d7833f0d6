"""Climb corrections replayed on held-out climbs, and how well the critic foresees a climb's outcome (session 50).

Collects the big steps up of a deterministic level-5 walk of the base expert on the held-out layouts (``--seed``,
default 4242, ``scripts/climb_es.py``'s test set) and on the search layouts (``--search-seed``), then:

- the critic's V_o at each held-out climb's snapshot (on arrival before the high stone) against its outcome: means,
  the AUC and the pass rate by quartile of V_o;
- for each offset directory given (``experts/climb_offset.py``), the held-out climbs replayed deterministically with
  no correction and with it, paired (pass rate, flips each way, and the reward collected over ``--horizon``), as the
  directory says and, with ``--gate-quantiles``, gated on V_o below each quantile of the search climbs' snapshot V_o.

    python scripts/climb_offset_test.py --policy src/chunkrl/shipped/humanoid/expert/model.zip \\
        --offsets results/humanoid/climb_es/offset-es2-approach --gate-quantiles 0.2 0.3 --json out.json
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from scipy.stats import mannwhitneyu

from chunkrl.envs.humanoid_stones.landing import BIG_STEP_DZ
from chunkrl.envs.humanoid_stones.probe import expert_batch
from chunkrl.envs.humanoid_stones.rescue import collect, load_snapshots, replay_offsets
from chunkrl.envs.mirror import task_mirror
from chunkrl.experts.climb_offset import read_offset

sys.path.insert(0, str(Path(__file__).resolve().parent))
from climb_es import mean_se, paired  # noqa: E402


def snapshot_values(model, env, climbs: list[dict]) -> np.ndarray:
    """(len(climbs),) the critic's V_o at each climb's snapshot."""
    out = []
    for g in range(0, len(climbs), env.num_envs):
        group = climbs[g:g + env.num_envs]
        obs = load_snapshots(env, [c["snap"] for c in group])[:len(group)]
        with torch.no_grad():
            out.append(model.policy.predict_values(torch.as_tensor(obs, dtype=torch.float32)).numpy().ravel())
    return np.concatenate(out)


def auc(score: np.ndarray, positive: np.ndarray) -> float:
    """P(score of a positive > score of a negative), ties counted half: the Mann-Whitney U over the pair count."""
    pos, neg = score[positive], score[~positive]
    return float(mannwhitneyu(pos, neg).statistic / (len(pos) * len(neg)))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", required=True, help="the base expert's SB3 .zip")
    p.add_argument("--offsets", nargs="*", default=[], help="offset directories (offset.json) to replay")
    p.add_argument("--gate-quantiles", type=float, nargs="*", default=[],
                   help="also replay each offset gated on V_o below these quantiles of the search climbs' V_o")
    p.add_argument("--seed", type=int, default=4242, help="the held-out layouts")
    p.add_argument("--search-seed", type=int, default=999, help="the layouts the gate's quantiles are read on")
    p.add_argument("--envs", type=int, default=100)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--horizon", type=int, default=200)
    p.add_argument("--replay-envs", type=int, default=512)
    p.add_argument("--json", help="write the results here")
    a = p.parse_args(argv)
    if any(not 0 < q < 1 for q in a.gate_quantiles):
        raise SystemExit("--gate-quantiles must lie in (0, 1)")
    offsets = {d: read_offset(d)[1] for d in a.offsets}  # fail before the collection
    torch.set_num_threads(1)
    sets = {}
    for name, seed in (("test", a.seed), ("search", a.search_seed)):
        model, env = expert_batch(a.policy, 5, a.envs, seed)
        sets[name] = collect(model, env, BIG_STEP_DZ, a.steps)
        env.close()
    _, env = expert_batch(a.policy, 5, a.replay_envs, a.seed + 1)
    env.reset()
    test = sets["test"]
    truth = np.array([c["outcome"] == "passed" for c in test])
    v = snapshot_values(model, env, test)
    edges = np.quantile(v, [0, 0.25, 0.5, 0.75, 1])
    q = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, 3)
    out = {"args": vars(a), "climbs": len(test), "fell": int((~truth).sum()),
           "snapshot_value": {"passed_mean": float(v[truth].mean()), "fell_mean": float(v[~truth].mean()),
                              "auc": auc(v, truth), "quartile_edges": edges.round(1).tolist(),
                              "pass_rate_by_quartile": [float(truth[q == k].mean()) for k in range(4)]},
           "offsets": {}}
    print(json.dumps(out["snapshot_value"]), flush=True)
    search_v = snapshot_values(model, env, sets["search"])
    mirror = task_mirror("humanoid", observe_behind=True)
    for d, off in offsets.items():
        gates = {"as given": off.value_below}
        gates |= {f"V_o below q{qq}": float(np.quantile(search_v, qq)) for qq in a.gate_quantiles}
        for label, thr in gates.items():
            o = replace(off, value_below=thr)
            theta = o.to_vector()
            res, ret = replay_offsets(model, env, test, np.stack([np.zeros_like(theta), theta]), o.window, mirror,
                                      a.horizon, o.value_below, with_return=True)
            rd, rd_se = mean_se(ret[1] - ret[0])
            r = {"value_below": thr, "reproduced": bool((res[0] == truth).all()), **paired(res[0], res[1]),
                 "return_diff": rd, "return_diff_se": rd_se}
            out["offsets"].setdefault(d, {})[label] = r
            print(d, label, json.dumps(r), flush=True)
    env.close()
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
