"""How well the walker's V_o at an arrival foresees a fall, and what a stop at the first low-V_o arrival would catch.

A deterministic walk (``--episodes`` rows at ``--level``, layouts of seeds ``--seed``+), the walker's V_o at every
arrival on a stone. Per horizon k: the share of arrivals followed by a fall within k steps and the AUC of -V_o for it.
Per threshold: in how many episodes a first arrival with V_o below it occurs, how many of those the plain walk then
lost, how many falls have no such arrival before them, the stone and the lead (steps from that arrival to the fall).
Written to ``--out`` (JSON). Session 52, for ``scripts/stand_eval.py``'s thresholds.

    python scripts/value_gate.py --out results/humanoid/stand/value-gate-seed600000.json
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.stats import rankdata

from chunkrl.envs.humanoid_stones.probe import expert_batch, mean_action, values
from chunkrl.nets import atomic_write_json


def auc(score: np.ndarray, y: np.ndarray) -> float:
    """P(score of a positive > score of a negative), ties halved (Mann-Whitney)."""
    pos, neg = int(y.sum()), int((~y).sum())
    if pos == 0 or neg == 0:
        return float("nan")
    r = rankdata(score)
    return float((r[y].sum() - pos * (pos + 1) / 2) / (pos * neg))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default="src/chunkrl/shipped/humanoid/expert/model.zip")
    p.add_argument("--level", type=int, default=5)
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--seed", type=int, default=600000)
    p.add_argument("--horizons", type=int, nargs="+", default=[40, 80, 120])
    p.add_argument("--thresholds", type=float, nargs="+", default=[50, 100, 150, 200, 250, 300])
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    model, env = expert_batch(a.policy, a.level, a.episodes, a.seed)
    env.seed_rows([a.seed + i for i in range(a.episodes)])
    obs, n = env.reset(), a.episodes
    alive, fell_t = np.ones(n, bool), np.full(n, -1)
    row, when, value, stone = [], [], [], []
    for t in range(1000):
        before = env.task.target.copy()
        obs, _, done, infos = env.step(mean_action(model, obs))
        for i in np.flatnonzero(done & alive):
            alive[i] = False
            fell_t[i] = t + 1 if not infos[i]["TimeLimit.truncated"] else -1
        arrived = np.flatnonzero(alive & (env.task.target != before))
        if len(arrived):
            row += arrived.tolist()
            when += [t + 1] * len(arrived)
            value += values(model, obs[arrived]).tolist()
            stone += (env.task.target[arrived] - 1).tolist()
        if not alive.any():
            break
    row, when, value, stone = np.array(row), np.array(when), np.array(value), np.array(stone)
    to_fall = np.where(fell_t[row] > 0, fell_t[row] - when, np.inf)
    res = {"args": vars(a), "episodes_fell": int((fell_t > 0).sum()), "arrivals": len(row),
           "value_quantiles": dict(zip(["5", "10", "25", "50", "75"],
                                       np.quantile(value, [.05, .1, .25, .5, .75]).round(1).tolist())),
           "horizons": {}, "thresholds": {}}
    for k in a.horizons:
        y = to_fall <= k
        res["horizons"][str(k)] = {"share": float(y.mean()), "auc_low_value": auc(-value, y)}
    for thr in a.thresholds:
        first = {}
        for i, t, v, s in zip(row, when, value, stone):
            if v < thr and i not in first:
                first[i] = (t, s)
        lost = [i for i in first if fell_t[i] > 0]
        res["thresholds"][f"{thr:g}"] = {
            "episodes_stopped": len(first), "stopped_then_lost": len(lost),
            "falls_never_stopped": int(sum(1 for i in range(n) if fell_t[i] > 0 and i not in first)),
            "mean_stone_at_stop": float(np.mean([s for _, s in first.values()])) if first else None,
            "median_lead_steps": float(np.median([fell_t[i] - first[i][0] for i in lost])) if lost else None}
    for key in ("horizons", "thresholds"):
        for k, v in res[key].items():
            print(key[:-1], k, v)
    atomic_write_json(a.out, res)


if __name__ == "__main__":
    main()
