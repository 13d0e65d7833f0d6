"""How hard the walk pushes on the big steps up: the leading leg's torques after arriving high (session 19).

``scripts/climb_statics.py`` found that holding the body on one bent leg at the hip heights
of a big step up needs ~0.8-0.87 of the support hip_y and knee limits. This script asks whether
the walk uses that much: many deterministic episodes in the batched env; at each arrival on a
stone more than ``--dz`` m above the one before (the target advances after 2 steps of contact),
the leading foot is the one nearest the new stone's top centre, and over the next ``--window``
control steps (or until the episode ends) the script records both legs' hip_y, knee and ankle
actions (torque = limit x action; positive is hip and knee extension and pointing the toes,
humanoid.xml) and the root's height above the new stone; at arrival, the leading foot's forward
offset from the top centre, its ankle's height above the top (0.12 m flat on it; below 0, the
foot is on the stone's side), the trailing ankle's forward offset from the low stone's top centre,
the root's forward speed and the horizontal distance between the two tops' centres (``gap``). Each
climb is then resolved: passed (the next stone touched) or fallen. Printed per outcome and joint:
mean action, the shares of steps at >= 0.95 and <= -0.95 (saturated), the mean over climbs of the
window's largest action and the share of climbs where it reaches 0.8; and the lowest root height.
Then the pass rate by the landing and by the trailing ankle's place, and the landings by the gap
and by the step up.

    python scripts/climb_torques.py --policy training/humanoid-mastery/model.zip --level 5
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from chunkrl.envs.humanoid_stones.env import landing_x, leading_foot
from chunkrl.envs.humanoid_stones.landing import BACK_EDGE
from chunkrl.envs.humanoid_stones.physics import SENSOR_FEET_POS, SENSOR_ROOT_POS
from chunkrl.envs.humanoid_stones.probe import add_rollout_args, expert_batch

JOINTS = ("hip_y", "knee", "ankle")
SIDES = ("right", "left")  # the sensors' foot order


def climbs(policy: str, level: int, dz_min: float = 0.3, window: int = 45, envs: int = 50, steps: int = 4000,
           seed: int = 999) -> list[dict]:
    model, env = expert_batch(policy, level, envs, seed)
    names = [env.physics.model.actuator(a).name for a in range(env.physics.model.nu)]
    cols = {foot: [names.index(f"{side}_{j}") for j in JOINTS] for foot, side in enumerate(SIDES)}
    open_climb: list[dict | None] = [None] * envs
    done_climbs = []
    obs = env.reset()
    for _ in range(steps):
        k = env.task.target.copy()
        with torch.no_grad():
            action, _ = model.predict(obs, deterministic=True)
        for i in range(envs):
            c = open_climb[i]
            if c is not None and len(c["lead_knee"]) < window:
                for role, foot in (("lead", c["foot"]), ("trail", 1 - c["foot"])):
                    for j, col in zip(JOINTS, cols[foot]):
                        c[f"{role}_{j}"].append(float(action[i, col]))
        obs, _, dones, infos = env.step(action)
        for i in range(envs):
            c = open_climb[i]
            if dones[i]:
                if c is not None:
                    if not infos[i].get("TimeLimit.truncated"):
                        c["outcome"] = "fell"
                        done_climbs.append(c)
                    open_climb[i] = None
                continue
            if c is not None and len(c["root_above"]) < window:
                c["root_above"].append(float(env.physics.sensordata[i, SENSOR_ROOT_POS][2] - c["top_z"]))
            if env.task.target[i] != k[i]:  # arrived on stone k[i]
                if c is not None:
                    c["outcome"] = "passed"
                    done_climbs.append(c)
                    open_climb[i] = None
                s = k[i]
                top = env.task.top[i]
                if s >= 1 and top[s, 2] - top[s - 1, 2] > dz_min:
                    feet = env.physics.sensordata[i, SENSOR_FEET_POS].reshape(2, 3)
                    foot = leading_foot(env.task, env.physics, i, s)
                    tx, ty = feet[1 - foot, :2] - top[s - 1, :2]
                    yaw0 = env.task.stone_yaw[i, s - 1]
                    open_climb[i] = {"dz": float(top[s, 2] - top[s - 1, 2]), "foot": foot, "top_z": float(top[s, 2]),
                                     # the leading foot's forward offset from the top centre, the stone's frame
                                     "landing_x": landing_x(env.task, env.physics, i, s, foot),
                                     "vx": float(obs[i, 1]),  # root forward velocity (yaw frame) at arrival
                                     # the leading ankle's height above the top (flat on it: 0.12 m)
                                     "landing_z": float(feet[foot, 2] - top[s, 2]),
                                     # the trailing ankle's forward offset from the low stone's top centre
                                     "trail_x": float(np.cos(yaw0) * tx + np.sin(yaw0) * ty),
                                     # the horizontal distance between the low and the high top's centres
                                     "gap": float(np.hypot(*(top[s, :2] - top[s - 1, :2]))),
                                     "root_above": [], **{f"{r}_{j}": [] for r in ("lead", "trail") for j in JOINTS}}
    env.close()
    return done_climbs


BANDS = ((0.30, 0.38), (0.38, 0.52))  # m: pitch +24..+32 deg and +32..+40 deg at r 0.65-0.8, about


def summary(done: list[dict], band: tuple[float, float] | None = None) -> dict:
    """Per outcome, the climbs' action statistics; ``band`` (lo, hi) keeps the climbs with lo < dz <= hi."""
    if band is not None:
        done = [c for c in done if band[0] < c["dz"] <= band[1]]
    out = {}
    for outcome in ("passed", "fell"):
        cs = [c for c in done if c["outcome"] == outcome]
        if not cs:
            continue
        out[outcome] = {"climbs": len(cs), "dz_mean": float(np.mean([c["dz"] for c in cs])),
                        "steps_recorded_mean": float(np.mean([len(c["lead_knee"]) for c in cs])),
                        "root_above_min_mean": float(np.mean([min(c["root_above"]) for c in cs if c["root_above"]])),
                        "landing_x_mean": float(np.mean([c["landing_x"] for c in cs])),
                        "landing_x_std": float(np.std([c["landing_x"] for c in cs])),
                        "vx_mean": float(np.mean([c["vx"] for c in cs])),
                        "landing_z_mean": float(np.mean([c["landing_z"] for c in cs])),
                        "landing_z_below_top": float(np.mean([c["landing_z"] < 0.0 for c in cs])),
                        "trail_x_mean": float(np.mean([c["trail_x"] for c in cs]))}
        for key in (f"{r}_{j}" for r in ("lead", "trail") for j in JOINTS):
            a = np.concatenate([c[key] for c in cs])
            peak = [max(c[key]) for c in cs if c[key]]
            out[outcome][key] = {"mean": float(a.mean()), "saturated": float((a >= 0.95).mean()),
                                 "saturated_negative": float((a <= -0.95).mean()),
                                 "peak_mean": float(np.mean(peak)), "peak_over_0.8": float(np.mean(np.array(peak) >= 0.8))}
    return out


LANDING_EDGES = (-0.6, -0.3, -0.25, -0.2, -0.15, -0.1, 0.3)  # m, the leading ankle from the top centre
TRAIL_EDGES = (-0.4, -0.1, -0.05, 0.0, 0.05, 0.1, 0.4)  # m, the trailing ankle from the low stone's top centre


def _bins(done: list[dict], edges, key: str):
    """(lo, hi, the climbs with lo <= c[key] < hi) for each non-empty bin of ``edges``."""
    for lo, hi in zip(edges[:-1], edges[1:]):
        cs = [c for c in done if lo <= c[key] < hi]
        if cs:
            yield lo, hi, cs


def _pass_row(key: str, lo: float, hi: float, cs: list[dict]) -> dict:
    passed = sum(c["outcome"] == "passed" for c in cs)
    return {key: [lo, hi], "climbs": len(cs), "passed": passed, "rate": passed / len(cs)}


def pass_rate_by_landing(done: list[dict], edges=LANDING_EDGES, key: str = "landing_x") -> list[dict]:
    """The climbs' pass rate by where the leading ankle landed (forward of the top centre; the top's
    back edge is at -0.25 m), or by another per-climb number ``key`` (``trail_x``)."""
    return [_pass_row(key, lo, hi, cs) for lo, hi, cs in _bins(done, edges, key)]


# m, the horizontal distance between the tops' centres (the forward offset is clamped to >= 0.625;
# a climb of > 0.3 m at r <= 0.8 m has r cos(pitch) <= 0.73 before the zig-zag)
GAP_EDGES = (0.6, 0.65, 0.7, 0.75, 0.8, 1.6)


def landing_by(done: list[dict], edges=GAP_EDGES, key: str = "gap", behind: float = BACK_EDGE) -> list[dict]:
    """By a per-climb number ``key`` (the tops' ``gap``, ``dz``): ``pass_rate_by_landing``'s rows
    plus where the leading ankle landed on average, the share landed ``behind`` the top's centre
    or further (the back edge, as evaluate's ``big_up_landings``) and the mean forward speed at
    arrival. Why (session 41): whether the back-edge landings follow the geometry (a reach the
    walk cannot make) or happen at any gap."""
    return [{**_pass_row(key, lo, hi, cs),
             "landing_x_mean": float(np.mean([c["landing_x"] for c in cs])),
             "edge_share": float(np.mean([c["landing_x"] <= behind for c in cs])),
             "vx_mean": float(np.mean([c["vx"] for c in cs]))} for lo, hi, cs in _bins(done, edges, key)]


DZ_EDGES = (0.30, 0.34, 0.38, 0.42, 0.46, 0.52)  # m, the step up


def _print_outcome(outcome: str, v: dict) -> None:
    print(f"  {outcome}: {v['climbs']} climbs (dz {v['dz_mean']:.2f} m), landed {v['landing_x_mean']:+.3f} m "
          f"(sd {v['landing_x_std']:.3f}) from the top centre, ankle {v['landing_z_mean']:+.3f} m above the top "
          f"(below it in {v['landing_z_below_top']:.0%}), the trailing ankle {v['trail_x_mean']:+.3f} m from the low "
          f"stone's centre, at {v['vx_mean']:.2f} m/s, lowest root "
          f"{v['root_above_min_mean']:.2f} m above the stone; mean action (share >= 0.95, <= -0.95):")
    for key in (f"{r}_{j}" for r in ("lead", "trail") for j in JOINTS):
        print(f"    {key:12s} {v[key]['mean']:+.2f} ({v[key]['saturated']:.0%}, {v[key]['saturated_negative']:.0%}); "
              f"peak per climb {v[key]['peak_mean']:+.2f}, >= 0.8 in {v[key]['peak_over_0.8']:.0%} of climbs")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_rollout_args(p, "also write the summary here")
    p.add_argument("--dz", type=float, default=0.3, help="a climb: a stone this much (m) above the one before")
    p.add_argument("--window", type=int, default=45, help="control steps recorded after arrival")
    a = p.parse_args()
    torch.set_num_threads(1)
    done = climbs(a.policy, a.level, a.dz, a.window, a.envs, a.steps, a.seed)
    s = {"all": summary(done), **{f"dz {lo:.2f}-{hi:.2f}": summary(done, (lo, hi)) for lo, hi in BANDS}}
    for name, part in s.items():
        print(f"level {a.level}, climbs of more than {a.dz} m ({name}), {a.window} steps after arrival:")
        for outcome, v in part.items():
            _print_outcome(outcome, v)
    by_landing = pass_rate_by_landing(done)
    print("pass rate by the leading ankle's landing (m forward of the top centre; the back edge is at -0.25):")
    for row in by_landing:
        print(f"  [{row['landing_x'][0]:+.2f}, {row['landing_x'][1]:+.2f}): {row['passed']:4d} / {row['climbs']:4d} = "
              f"{row['rate']:.2f}")
    s["pass_rate_by_landing"] = by_landing
    by_trail = pass_rate_by_landing(done, TRAIL_EDGES, "trail_x")
    print("pass rate by the trailing ankle's place (m forward of the low stone's top centre; its front edge is at +0.25):")
    for row in by_trail:
        print(f"  [{row['trail_x'][0]:+.2f}, {row['trail_x'][1]:+.2f}): {row['passed']:4d} / {row['climbs']:4d} = "
              f"{row['rate']:.2f}")
    s["pass_rate_by_trail"] = by_trail
    for key, edges, what in (("gap", GAP_EDGES, "the horizontal distance between the tops' centres (m)"),
                             ("dz", DZ_EDGES, "the step up (m)")):
        rows = landing_by(done, edges, key)
        print(f"by {what}: climbs, mean landing, share at the back edge (<= {BACK_EDGE:+.2f} m), speed at arrival, "
              "pass rate:")
        for row in rows:
            print(f"  [{row[key][0]:.2f}, {row[key][1]:.2f}): {row['climbs']:4d}, {row['landing_x_mean']:+.3f} m, "
                  f"{row['edge_share']:.2f}, {row['vx_mean']:.2f} m/s, {row['rate']:.2f}")
        s[f"landing_by_{key}"] = rows
    x, v = np.array([c["landing_x"] for c in done]), np.array([c["vx"] for c in done])
    s["landing_x_vs_vx_correlation"] = float(np.corrcoef(x, v)[0, 1]) if len(done) > 2 else None
    t = np.array([c["trail_x"] for c in done])
    s["landing_x_vs_trail_x_correlation"] = float(np.corrcoef(x, t)[0, 1]) if len(done) > 2 else None
    print(f"correlation of the landing with the forward speed at arrival: {s['landing_x_vs_vx_correlation']:+.2f}, "
          f"with the trailing ankle's place on the low stone: {s['landing_x_vs_trail_x_correlation']:+.2f}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"args": vars(a), "summary": s}, f, indent=1)


if __name__ == "__main__":
    main()
