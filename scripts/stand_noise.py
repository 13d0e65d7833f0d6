"""What exploration could find a stop: from the walk's alarm states, how often does a random perturbation of the
walker's actions stay up for ``--horizon`` steps, by standing or by walking on? (session 52)

The alarm states are the arrivals of a deterministic level-5 walk (``--episodes`` layouts from ``--seed``) whose walker
V_o is below ``--threshold`` (``scripts/value_gate.py``: most falls follow such an arrival within ~60 steps). From each,
``--candidates`` random perturbations per noise family are replayed (``lookahead.rollout``): white noise, each step
independent (what PPO's Gaussian policy explores), and offsets piecewise linear in time with a knot every 10 steps
(what session 51's guard searched). Reported per family: the share that fell, stood (up, no new stone) and walked on.
Written to ``--out`` (JSON). ``--actor`` replays another network from the same alarm states instead of the walker
(session 53: a stander's deterministic stand, family "none", and how well it holds under noise).

    python scripts/stand_noise.py --out results/humanoid/stand/noise-level5.json
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from stable_baselines3 import PPO

from chunkrl.envs.humanoid_stones.lookahead import rollout
from chunkrl.envs.humanoid_stones.stand import add_alarm_args, alarm_states
from chunkrl.nets import atomic_write_json


def noise(kind: str, std: float, n: int, horizon: int, nu: int, rng: np.random.Generator, knot_every: int = 10):
    """(n, horizon, nu) perturbations: "white" i.i.d. per step, "knots" linear between knots every ``knot_every``."""
    if kind == "white":
        return rng.normal(0.0, std, (n, horizon, nu))
    knots = rng.normal(0.0, std, (n, horizon // knot_every + 2, nu))
    t = np.arange(horizon) / knot_every
    lo = np.floor(t).astype(int)
    w = (t - lo)[None, :, None]
    return (1 - w) * knots[:, lo] + w * knots[:, lo + 1]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_alarm_args(p, states=40)
    p.add_argument("--candidates", type=int, default=32, help="perturbations per state and family")
    p.add_argument("--horizon", type=int, default=150)
    p.add_argument("--families", nargs="+", default=["none", "white:0.06", "white:0.15", "knots:0.1", "knots:0.2"])
    p.add_argument("--actor", default=None, help="the network replayed (SB3 .zip; default: the walker)")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    model, alarm, replay = alarm_states(a)
    if a.actor is not None:
        model = PPO.load(a.actor, device="cpu")
    nu = replay.action_space.shape[0]
    rng = np.random.default_rng(a.rng)
    res = {"args": vars(a), "alarm_states": len(alarm), "families": {}}
    for fam in a.families:
        kind, _, std = fam.partition(":")
        k = 1 if kind == "none" else a.candidates
        snaps = [s for s in alarm for _ in range(k)]
        offsets = (np.zeros((len(snaps), a.horizon, nu)) if kind == "none"
                   else noise(kind, float(std), len(snaps), a.horizon, nu, rng))
        fell, passed = np.zeros(len(snaps), bool), np.zeros(len(snaps), bool)
        t0 = time.time()
        for b in range(0, len(snaps), a.batch):
            f, ps, _, _ = rollout(model, replay, snaps[b:b + a.batch], offsets[b:b + a.batch], min_arrivals=1)
            fell[b:b + a.batch], passed[b:b + a.batch] = f, ps
        stood = ~fell & ~passed
        per_state_any = (~fell).reshape(len(alarm), k).any(axis=1)
        res["families"][fam] = {"replays": len(snaps), "fell": float(fell.mean()), "stood": float(stood.mean()),
                                "walked_on": float(passed.mean()),
                                "states_with_any_survivor": float(per_state_any.mean()),
                                "seconds": time.time() - t0}
        print(fam, res["families"][fam], flush=True)
    atomic_write_json(a.out, res)


if __name__ == "__main__":
    main()
