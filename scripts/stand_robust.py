"""Would a searched survival be teachable? From the walk's alarm states, search an offset that keeps the walker up
(session 51's cross-entropy search, a perfect model), then replay the found offset with small white noise added: if
the found survivals hold only when executed to the bit, a learner copying them with any error is back to the coin flip
(scripts/stand_noise.py). Session 52.

    python scripts/stand_robust.py --out results/humanoid/stand/robust-level5-seed700000.json
"""

from __future__ import annotations

import argparse
import time
from dataclasses import asdict

import numpy as np

from chunkrl.envs.humanoid_stones.lookahead import LookaheadConfig, rollout, search
from chunkrl.envs.humanoid_stones.stand import add_alarm_args, alarm_states
from chunkrl.nets import atomic_write_json


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_alarm_args(p, states=30)
    p.add_argument("--tries", type=int, default=32, help="noisy replays of each found offset per noise level")
    p.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.01, 0.03, 0.06])
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    cfg = LookaheadConfig(min_arrivals=0)  # a pass: up after the horizon, standing or walking on
    model, alarm, batch = alarm_states(a)
    nu, h = batch.action_space.shape[0], cfg.horizon
    rng = np.random.default_rng(a.rng)
    t0 = time.time()
    found = []
    for snap in alarm:
        best, info = search(model, batch, snap, np.zeros((h, nu)), cfg, rng)
        found.append((snap, best, info))
    per_noise = {}
    for sd in a.noise:
        up = []
        for snap, best, info in found:
            if info["fell"]:
                continue
            k = 1 if sd == 0 else a.tries
            offsets = best[None] + rng.normal(0.0, sd, (k, h, nu)) if sd else best[None]
            fell, *_ = rollout(model, batch, [snap] * k, offsets, 0)
            up.append(float((~fell).mean()))
        per_noise[f"{sd:g}"] = {"mean_up": float(np.mean(up)) if up else None, "per_state": up}
        print(sd, per_noise[f"{sd:g}"]["mean_up"], flush=True)
    res = {"args": vars(a), "config": asdict(cfg), "alarm_states": len(alarm),
           "searches_up": int(sum(not i["fell"] for _, _, i in found)),
           "survivors_per_iteration": [i["survivors"] for _, _, i in found],
           "replays_up_by_noise": per_noise, "seconds": time.time() - t0}
    print("searches that found a survival:", res["searches_up"], "of", len(alarm), f"({res['seconds']:.0f} s)")
    atomic_write_json(a.out, res)


if __name__ == "__main__":
    main()
