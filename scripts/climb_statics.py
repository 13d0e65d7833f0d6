"""How much of its torque the humanoid needs to hold a one-leg squat, by hip height (session 19).

For each support-hip height h above the sole: the least peak ratio |torque| / limit over
flat-foot poses whose centre of pressure lies within the sole (``statics.OneFootStatics.
hold_capacity``, SLSQP from random restarts: the best pose found; ``--trailing D`` keeps the
free foot D m behind the support sole and not above it, as just after it left the low stone). Then, for the big steps
up (pitch +32 / +40 deg at r 0.65 / 0.8 m), how high the leading hip can be above the high
stone while the trailing foot still touches the low one (``statics.climb_hip_height``), flat-
footed (reach: hip joint to sole, 0.888 m; the v1 body 0.85) and on the toes (ankle at +40 deg).

    python scripts/climb_statics.py --body v1 --json results/humanoid/climb_statics.json
    python scripts/climb_statics.py --body v1 --trailing 0.2 --json results/humanoid/climb_statics_trailing.json
"""

from __future__ import annotations

import argparse
import json

import mujoco
import numpy as np

from chunkrl.envs.humanoid_stones.env import BODIES, BODY_DEFAULT, body_xml
from chunkrl.envs.humanoid_stones.physics import lowest_point
from chunkrl.envs.humanoid_stones.statics import OneFootStatics, climb_hip_height


def toe_reach(st: OneFootStatics) -> float:
    """Hip joint to the lowest point of the foot, the leg straight, the ankle pointed (+40 deg)."""
    m, d = st.model, st.data
    d.qpos[:] = st.pose(0.0, 0.0, np.zeros(len(st.hinge_qpos)))
    ankle = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "right_ankle")
    d.qpos[m.jnt_qposadr[ankle]] = m.jnt_range[ankle, 1]
    mujoco.mj_kinematics(m, d)
    lowest = lowest_point(m, d, np.flatnonzero(m.geom_bodyid == st.foot))
    return float(d.xpos[st.thigh][2] - lowest)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--heights", type=float, nargs="+", default=[0.35, 0.40, 0.45, 0.50, 0.55, 0.60, 0.70, 0.80])
    ap.add_argument("--restarts", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trailing", type=float, default=None,
                    help="the free foot at least this far (m) behind the support sole and not above it")
    ap.add_argument("--body", choices=list(BODIES), default=BODY_DEFAULT, help="the body (env.py BODIES)")
    ap.add_argument("--json", help="write the numbers here")
    args = ap.parse_args()
    st = OneFootStatics(body_xml(args.body))
    rng = np.random.default_rng(args.seed)
    rows = []
    print(f"mass {st.mass:.2f} kg; one-foot hold, least peak torque ratio over {args.restarts} restarts")
    for h in args.heights:
        ratio, load, qpos = st.hold_capacity(h, restarts=args.restarts, rng=rng, trailing=args.trailing)
        row = {"hip_height": h, "peak_ratio": ratio}
        if load is not None:
            top = np.argsort(-np.abs(load.ratio))[:4]
            row["binding"] = {st.actuator_names[k]: round(float(load.ratio[k]), 3) for k in top}
            row["cop"] = [round(float(c), 4) for c in load.cop]
            row["free_foot"] = [round(float(c), 3) for c in load.free_foot]
            row["self_gap"] = round(load.self_gap, 4)
            row["qpos"] = [round(float(c), 5) for c in qpos]
        rows.append(row)
        print(f"  hip {h:.2f} m: peak {ratio:.3f}  {row.get('binding', 'no feasible pose found')}"
              f"  free foot {row.get('free_foot')}  self gap {row.get('self_gap')}")
    reach_flat = st.hip_height_flat()
    reach_toes = toe_reach(st)
    climbs = []
    for pitch in (32.0, 40.0):
        for r in (0.65, 0.8):
            dz = r * np.sin(np.radians(pitch))
            for gap in (0.2, 0.3, 0.4):
                climbs.append({"pitch_deg": pitch, "r": r, "dz": round(float(dz), 3), "foot_gap": gap,
                               "hip_flat": round(climb_hip_height(dz, gap, reach_flat), 3),
                               "hip_toes": round(climb_hip_height(dz, gap, reach_toes), 3)})
    print(f"leading hip above the high stone as the trailing foot leaves (reach {reach_flat:.3f} m flat, "
          f"{reach_toes:.3f} m on the toes):")
    for c in climbs:
        print(f"  pitch {c['pitch_deg']:+.0f} r {c['r']:.2f} (dz {c['dz']:.2f} m), feet {c['foot_gap']:.1f} m apart: "
              f"{c['hip_flat']:.2f} m flat, {c['hip_toes']:.2f} m on the toes")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"body": args.body, "mass": st.mass, "restarts": args.restarts, "seed": args.seed, "trailing": args.trailing,
                       "hold": rows,
                       "reach_flat": reach_flat, "reach_toes": reach_toes, "climbs": climbs}, f, indent=1)


if __name__ == "__main__":
    main()
