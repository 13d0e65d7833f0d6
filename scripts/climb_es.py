"""One climb correction shared by every big step up, searched with evolution strategies (session 50).

Session 48 found 61-67 % of the shipped expert's failed big steps up passable, each by its own searched offset, and
that the state-conditional average of those passes is not a pass. This asks the other question: is there one
correction (``experts/climb_offset.py``: a constant offset per phase of the climb, approach and after, mirrored for the
leg in stance) that raises the pass rate of the climbs in general? Phase 1 collects the climbs of a deterministic
level-5 walk (``rescue.collect``: a snapshot on arriving on the stone before each step up of more than 0.3 m) on two
sets of layouts, one to search on and one held out. Phase 2 runs OpenAI-style evolution strategies over the offset:
per iteration a random subset of the search climbs, ``--pairs`` antithetic pairs of Gaussian perturbations of scale
``--sigma``, every candidate replayed deterministically from the same snapshots (``rescue.replay_offsets``), the
gradient of the pass rate estimated from the pairs' differences, and an Adam step; the current offset and no offset
are replayed on the same climbs too, so each iteration logs their paired difference. The held-out climbs are replayed
with no offset and with the final one. Written: ``--out/offset.json`` (loads as an expert: ``chunkrl evaluate
--policy DIR``), ``--out/log.jsonl`` (per iteration) and ``--out/summary.json``.

    python scripts/climb_es.py --policy src/chunkrl/shipped/humanoid/expert/model.zip --out results/humanoid/climb_es
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from chunkrl.envs.humanoid_stones.landing import BIG_STEP_DZ
from chunkrl.envs.humanoid_stones.probe import add_rollout_args, expert_batch
from chunkrl.envs.humanoid_stones.rescue import collect, replay_offsets
from chunkrl.envs.mirror import task_mirror
from chunkrl.experts.climb_offset import ClimbOffset, read_offset, write_offset
from chunkrl.experts.switch import ClimbSwitchConfig


def mean_se(d: np.ndarray) -> tuple[float, float | None]:
    """The mean of paired differences and its standard error (None for a single one)."""
    return float(d.mean()), float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else None


def paired(base: np.ndarray, new: np.ndarray) -> dict:
    """The same climbs replayed without and with the offset: pass rates, their paired difference and its s.e., and how
    many climbs flipped each way."""
    if len(base) == 0:
        return {"climbs": 0}
    diff, se = mean_se(new.astype(float) - base.astype(float))
    return {"climbs": int(len(base)), "base": float(base.mean()), "new": float(new.mean()), "diff": diff,
            "diff_se": se, "fell_to_passed": int((~base & new).sum()),
            "passed_to_fell": int((base & ~new).sum())}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_rollout_args(p, "unused (the results go to --out)")
    p.add_argument("--out", required=True, help="directory for offset.json, log.jsonl and summary.json")
    p.add_argument("--test-seed", type=int, default=4242, help="the held-out layouts' seed")
    p.add_argument("--rise", type=float, default=BIG_STEP_DZ, help="the climb window's rise (m)")
    p.add_argument("--hold", type=float, default=1.05, help="the after phase: root less than this above the stone "
                                                            "behind the target (m); <= 0: no after phase")
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--pairs", type=int, default=8, help="antithetic pairs per iteration")
    p.add_argument("--climbs", type=int, default=256, help="search climbs per iteration (a random subset)")
    p.add_argument("--sigma", type=float, default=0.04, help="perturbation scale (action units)")
    p.add_argument("--lr", type=float, default=0.01, help="Adam step (action units)")
    p.add_argument("--horizon", type=int, default=200, help="control steps a replay may take to pass")
    p.add_argument("--replay-envs", type=int, default=512, help="rows of the replay batch")
    p.add_argument("--gains", action="store_true",
                   help="also search a gain per joint and phase on the base's own action (a = mu + b + g * mu)")
    p.add_argument("--gain-sigma", type=float, default=0.3,
                   help="perturbation scale of the gains (the base's actions are ~0.15 in size, so 0.3 moves them "
                        "~0.05); their Adam step is --lr scaled alike")
    p.add_argument("--score", choices=("pass", "return"), default="pass",
                   help="fitness: the climbs' pass rate (arrival on the stone after the high one), or the mean reward "
                        "each replay collects over the whole --horizon (the walk's own measure, which also counts "
                        "harm after the pass and the effort the correction costs)")
    p.add_argument("--value-below", type=float,
                   help="gate the correction on the base's V_o: only where it is below this (experts/climb_offset.py)")
    p.add_argument("--init", help="start from this directory's offset.json (its window must be this run's)")
    a = p.parse_args(argv)
    if min(a.iterations, a.pairs, a.climbs, a.horizon, a.replay_envs) < 1 or min(a.sigma, a.gain_sigma, a.lr) <= 0:
        raise SystemExit("--iterations, --pairs, --climbs, --horizon, --replay-envs must be >= 1; --sigma, "
                         "--gain-sigma, --lr > 0")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    window = ClimbSwitchConfig(rise=a.rise, hold=a.hold if a.hold > 0 else None)
    start = None
    if a.init:  # checked before the collection, which takes minutes
        _, start = read_offset(a.init)
        if start.window != window or (start.has_gains and not a.gains):
            raise SystemExit(f"--init {a.init}: window {start.window}, gains {start.has_gains}; this run's {window}, "
                             f"{a.gains}")
        start = replace(start, value_below=a.value_below)  # the gate is this run's
    t0 = time.time()
    sets = {}
    for name, seed in (("search", a.seed), ("test", a.test_seed)):
        model, env = expert_batch(a.policy, a.level, a.envs, seed)
        sets[name] = collect(model, env, BIG_STEP_DZ, a.steps)
        env.close()
        fell = sum(c["outcome"] == "fell" for c in sets[name])
        print(f"{name} (seed {seed}): {len(sets[name])} climbs, {fell} fell; {time.time() - t0:.0f} s", flush=True)
    _, env = expert_batch(a.policy, a.level, a.replay_envs, a.seed + 1)
    env.reset()
    mirror = task_mirror("humanoid", observe_behind=True)
    nu = env.action_space.shape[0]
    rng = np.random.default_rng(a.seed)
    size = (4 if a.gains else 2) * nu
    theta, m, v = np.zeros(size), np.zeros(size), np.zeros(size)
    if start is not None:
        if start.approach.size != nu:
            raise SystemExit(f"--init {a.init}: {start.approach.size} actions, the policy {nu}")
        theta = start.to_vector(gains=a.gains)
    mask = np.ones(size)
    if window.hold is None:  # no after phase: its blocks stay 0
        mask[nu:2 * nu] = 0.0
        mask[3 * nu:] = 0.0
    scale = np.full(size, a.sigma)  # per coordinate: offsets in action units, gains as a fraction of the action
    scale[2 * nu:] = a.gain_sigma
    search = sets["search"]
    log = open(out / "log.jsonl", "w")
    for it in range(a.iterations):
        idx = rng.choice(len(search), size=min(a.climbs, len(search)), replace=False)
        climbs = [search[j] for j in idx]
        eps = rng.standard_normal((a.pairs, size)) * mask
        cands = np.concatenate([theta[None], theta + scale * eps, theta - scale * eps, np.zeros((1, size))])
        passed, ret = replay_offsets(model, env, climbs, cands, window, mirror, a.horizon, a.value_below,
                                     with_return=True)
        rate = passed.mean(axis=1) if a.score == "pass" else ret.mean(axis=1)
        plus, minus = rate[1:1 + a.pairs], rate[1 + a.pairs:1 + 2 * a.pairs]
        grad = ((plus - minus)[:, None] * eps).sum(axis=0) / (2 * a.pairs * scale)  # d pass rate / d theta
        m = 0.9 * m + 0.1 * grad  # Adam ascent (beta 0.9 / 0.999)
        v = 0.999 * v + 0.001 * grad ** 2
        step = a.lr * scale / a.sigma * (m / (1 - 0.9 ** (it + 1))) / (np.sqrt(v / (1 - 0.999 ** (it + 1))) + 1e-8)
        theta = theta + step * mask
        vs_zero = paired(passed[-1], passed[0])  # the current offset against none, on this iteration's climbs
        ret_diff, ret_diff_se = mean_se(ret[0] - ret[-1])
        rec = {"iteration": it, "center_pass_rate": float(passed[0].mean()), "zero_pass_rate": float(passed[-1].mean()),
               "center_minus_zero": vs_zero["diff"], "center_minus_zero_se": vs_zero["diff_se"],
               "center_return": float(ret[0].mean()), "zero_return": float(ret[-1].mean()),
               "return_diff": ret_diff, "return_diff_se": ret_diff_se,
               "perturbed_mean": float(rate[1:1 + 2 * a.pairs].mean()),
               "pair_diff_abs_mean": float(np.abs(plus - minus).mean()), "theta_norm": float(np.linalg.norm(theta)),
               "grad_norm": float(np.linalg.norm(grad)), "seconds": round(time.time() - t0, 1)}
        log.write(json.dumps(rec) + "\n")
        log.flush()
        print(json.dumps(rec), flush=True)
        write_offset(out, os.path.relpath(Path(a.policy).resolve().parent, out.resolve()),
                     replace(ClimbOffset.from_vector(theta, window, nu), value_below=a.value_below),
                     {"iteration": it, "args": vars(a)})
    test = sets["test"]
    res, test_ret = replay_offsets(model, env, test, np.stack([np.zeros(size), theta]), window, mirror, a.horizon,
                                   a.value_below, with_return=True)
    # the held-out climbs: no offset (which must give the walk's outcomes again) against the final offset
    truth = np.array([c["outcome"] == "passed" for c in test])
    summary = {"args": vars(a), "search_climbs": len(search), "test_climbs": len(test),
               "test_reproduced": bool((res[0] == truth).all()), "test": paired(res[0], res[1]),
               "test_failed_climbs": paired(res[0][~truth], res[1][~truth]),
               "test_passed_climbs": paired(res[0][truth], res[1][truth]),
               "test_return": dict(zip(("base", "new", "diff", "diff_se"),
                                       (float(test_ret[0].mean()), float(test_ret[1].mean()),
                                        *mean_se(test_ret[1] - test_ret[0])))),
               "theta": theta.tolist(), "seconds": round(time.time() - t0, 1)}
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps({k: summary[k] for k in ("test_reproduced", "test", "test_return", "seconds")}), flush=True)
    env.close()


if __name__ == "__main__":
    main()
