"""The one-foot statics (envs/humanoid_stones/statics.py): the torques it finds must hold the pose; and the
analysis scripts in scripts/ (climb torques, stone hazard, training pass rates, the fork evaluation)."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from chunkrl.envs.humanoid_stones.env import XML
from chunkrl.envs.humanoid_stones.physics import load_model
from chunkrl.envs.humanoid_stones.statics import OneFootStatics, climb_hip_height


@pytest.fixture(scope="module")
def statics():
    return OneFootStatics(XML)


def test_the_foot_carries_the_weight_and_the_t_pose_centre_of_pressure_is_the_body_midline(statics):
    load = statics.load(statics.pose(0.0, 0.0, np.zeros(21)))
    np.testing.assert_allclose(load.force, [0.0, 0.0, statics.mass * 9.81], atol=1e-6)
    assert load.hip_height == pytest.approx(0.403 + 0.44 + 0.045) == statics.hip_height_flat()  # walker3d.xml
    # Upright and symmetric, the weight acts on the midline, 0.11 m left of the right hip
    # (humanoid.xml), and a little ahead of the sole centre's x; not a pose one foot holds.
    assert load.cop[1] == pytest.approx(0.11, abs=1e-6)
    assert not load.cop_inside()


@pytest.fixture(scope="module")
def held(statics):
    return statics.hold_capacity(0.6, restarts=2, rng=np.random.default_rng(1))


def test_the_pose_found_meets_its_constraints(held):
    ratio, load, _ = held
    assert ratio <= 1.0 and load.peak == ratio
    assert abs(load.hip_height - 0.6) < 1e-4 and np.abs(load.foot_tilt).max() < 1e-4
    assert load.cop_inside(1e-4) and load.self_gap >= -1e-4


def test_the_torques_and_the_foot_wrench_give_zero_acceleration(statics, held):
    """Exact: the hinge torques as controls, the foot wrench as an applied force, no constraints."""
    _, load, qpos = held
    m = statics.model  # constraints disabled
    accel = {}
    for scale in (1.0, 0.9):
        d = mujoco.MjData(m)
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        p = d.xpos[statics.foot] + d.xmat[statics.foot].reshape(3, 3) @ statics.sole_centre
        mujoco.mj_comPos(m, d)
        # xfrc_applied acts at the body's centre of mass: move the moment there from the sole.
        d.xfrc_applied[statics.foot, :3] = load.force
        d.xfrc_applied[statics.foot, 3:] = load.moment + np.cross(p - d.xipos[statics.foot], load.force)
        d.ctrl[:] = scale * load.ratio
        mujoco.mj_forward(m, d)
        accel[scale] = np.abs(d.qacc).max()
    assert accel[1.0] < 1e-6 < 1.0 < accel[0.9], accel


def test_the_torques_found_hold_the_pose_on_a_stone_and_none_do_not(statics, held):
    """Coarse: in the simulator, with contacts; soft contact settles by ~1 deg in 0.125 s."""
    _, load, qpos = held
    model = load_model(XML, n_slots=1, sensors=False)
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    sole = data.xpos[statics.foot] + data.xmat[statics.foot].reshape(3, 3) @ statics.sole_centre
    change = {}
    for scale in (1.0, 0.0):
        d = mujoco.MjData(model)
        d.qpos[:] = qpos
        d.mocap_pos[0] = sole - [0.0, 0.0, 0.125]  # a flat stone's top at the sole
        d.ctrl[:] = scale * load.ratio  # torque = gear x ctrl
        for _ in range(30):  # 0.125 s
            mujoco.mj_step(model, d)
        change[scale] = np.degrees(np.abs(d.qpos[statics.hinge_qpos] - qpos[statics.hinge_qpos]).max())
    assert change[1.0] < 3.0 and change[0.0] > 4 * change[1.0], change


def test_climb_hip_height_and_bad_input(statics):
    assert climb_hip_height(0.51, 0.3, 0.95) == pytest.approx(np.sqrt(0.95 ** 2 - 0.09) - 0.51)
    with pytest.raises(ValueError):
        climb_hip_height(0.5, 1.0, 0.9)
    with pytest.raises(ValueError):
        statics.hold_capacity(1.2)
    with pytest.raises(ValueError):
        OneFootStatics(XML, foot="middle")


def test_climb_torques_summary_counts_by_outcome_and_band(script):
    ct = script("climb_torques")

    def climb(dz, outcome, knee, landing_x=-0.1):
        series = {f"{r}_{j}": list(knee) for r in ("lead", "trail") for j in ct.JOINTS}
        return {"dz": dz, "outcome": outcome, "landing_x": landing_x, "vx": 1.0, "landing_z": 0.12, "trail_x": 0.1,
                "root_above": [0.9, 0.8], **series}

    done = [climb(0.32, "passed", [0.5, 0.96]), climb(0.34, "fell", [0.2, 0.3], -0.3),
            climb(0.45, "fell", [-0.96, 0.85], -0.25)]
    s = ct.summary(done)
    assert s["passed"]["climbs"] == 1 and s["fell"]["climbs"] == 2
    assert s["passed"]["lead_knee"]["saturated"] == 0.5 and s["passed"]["lead_knee"]["peak_over_0.8"] == 1.0
    assert s["fell"]["lead_knee"]["saturated_negative"] == 0.25
    assert s["fell"]["lead_knee"]["peak_mean"] == pytest.approx((0.3 + 0.85) / 2)
    assert s["fell"]["landing_x_mean"] == pytest.approx(-0.275)
    low = ct.summary(done, (0.30, 0.38))
    assert low["fell"]["climbs"] == 1 and low["fell"]["lead_knee"]["peak_over_0.8"] == 0.0
    assert "passed" not in ct.summary(done, (0.38, 0.52))


def test_climb_pass_rate_by_landing(script):
    ct = script("climb_torques")
    done = [{"landing_x": x, "outcome": o} for x, o in
            [(-0.35, "fell"), (-0.32, "fell"), (-0.31, "passed"), (-0.12, "passed"), (-0.11, "fell"), (0.05, "passed")]]
    rows = ct.pass_rate_by_landing(done)
    assert [r["climbs"] for r in rows] == [3, 2, 1]
    assert [r["rate"] for r in rows] == pytest.approx([1 / 3, 0.5, 1.0])
    assert rows[0]["landing_x"] == [-0.6, -0.3]


def test_climb_landings_by_gap_count_the_back_edge_share_per_bin(script):
    ct = script("climb_torques")
    done = [{"gap": g, "dz": 0.35, "landing_x": x, "vx": v, "outcome": o} for g, x, v, o in
            [(0.62, -0.30, 0.9, "fell"), (0.64, -0.10, 1.5, "passed"), (0.66, -0.25, 1.2, "passed"),
             (0.90, -0.26, 1.0, "fell")]]
    rows = ct.landing_by(done)
    assert [r["gap"] for r in rows] == [[0.6, 0.65], [0.65, 0.7], [0.8, 1.6]]
    assert [r["climbs"] for r in rows] == [2, 1, 1]
    # -0.25 m is at the edge (evaluate's big_up_landings: x <= the back edge)
    assert [r["edge_share"] for r in rows] == [0.5, 1.0, 1.0]
    assert [r["rate"] for r in rows] == [0.5, 1.0, 0.0]
    assert rows[0]["landing_x_mean"] == pytest.approx(-0.20) and rows[0]["vx_mean"] == pytest.approx(1.2)
    assert [r["climbs"] for r in ct.landing_by(done, ct.DZ_EDGES, "dz")] == [4]


def test_stone_hazard_shape_reads_the_target_and_the_stance_stone(script):
    """by_shape: the step onto the target and its larger tilt, the same for the stone before it,
    each outcome counted in its (step, tilt) bin."""
    from types import SimpleNamespace

    sh = script("stone_hazard")
    top = np.zeros((2, 6, 3))
    top[0, :, 2] = [0.0, 0.0, 0.0, 0.4, 0.2, 0.2]  # row 0 stands on stone 3 (0.4 up) going for 4 (0.2 down)
    tilt = np.zeros((2, 6, 2))
    tilt[0, 4] = np.radians([-10.0, 18.0])
    tilt[0, 3] = np.radians([3.0, -2.0])
    task = SimpleNamespace(target=np.array([4, 3]), top=top, tilt=tilt)
    shape = sh._shape(task, np.arange(2))
    np.testing.assert_allclose(shape[0], [-0.2, 18.0, 0.4, 3.0], atol=1e-9)
    np.testing.assert_allclose(shape[1], [0.0, 0.0, 0.0, 0.0], atol=1e-9)
    table = sh.shape_table(shape, np.array([True, False]), 0, 1)
    assert table["-0.3..-0.1"]["14..21"] == {"attempts": 1, "failures": 1}
    assert table["-0.1..+0.1"]["0..6"] == {"attempts": 1, "failures": 0}
    assert sum(c["attempts"] for row in table.values() for c in row.values()) == 2
    stance = sh.shape_table(shape, np.array([True, False]), 2, 3)
    assert stance["+0.3..+0.6"]["0..6"] == {"attempts": 1, "failures": 1}


def test_pass_rates_take_differences_of_the_cumulative_counts_and_restart_with_a_new_env(script):
    """Each row's counters are cumulative since its env was made: a window sums row-to-row
    differences, and a new process (wall_s falls, or a count falls) starts from its own counts."""
    pr = script("pass_rates")

    def row(t, wall, passed_top, failed_top):
        p, f = [10] * 11, [0] * 11
        p[-1], f[-1] = passed_top, failed_top
        return {"timesteps": t, "wall_s": wall, "ep_rew_mean": 1000.0, "stones_mean": 10.0,
                "pitch_passed": p, "pitch_failed": f}

    rows = [{"timesteps": 100, "wall_s": 1.0},  # before climb_mix: no counters, skipped
            row(200, 2.0, 4, 6),  # first process: its own update 4 / 6 at +40 deg
            row(300, 3.0, 5, 15),  # + 1 / 9
            row(400, 1.0, 6, 2),  # a resumed process (wall_s restarts): its own 6 / 2
            row(500, 2.0, 8, 4)]  # + 2 / 2
    counts = pr.update_counts(rows)
    assert [r["timesteps"] for r, _, _ in counts] == [200, 300, 400, 500]
    assert [(p[-1], f[-1]) for _, p, f in counts] == [(4, 6), (1, 9), (6, 2), (2, 2)]
    assert [p[0] for _, p, _ in counts] == [10, 0, 10, 0]  # the other bins: 10 passes in each process
    ws = pr.windows(rows, 100, 200)  # (100, 300], (300, 500]
    assert [w["updates"] for w in ws] == [2, 2]
    assert [w["pass_rate_by_pitch"][-1] for w in ws] == [5 / 20, 8 / 12]
    assert ws[0]["pass_rate_by_pitch"][0] == 1.0 and ws[0]["stones"] == 10 * 10 + 20
    assert ws[1]["pass_rate"] == (100 + 8) / (100 + 12)
    # summing the rows themselves would count the first process's first update twice
    assert ws[0]["pass_rate_by_pitch"][-1] != (4 + 5) / (4 + 6 + 5 + 15)
    # a count that falls with wall_s still rising is also a new env
    assert [(p[-1], f[-1]) for _, p, f in pr.update_counts([row(1, 1.0, 9, 9), row(2, 2.0, 1, 1)])] == [(9, 9), (1, 1)]
    with pytest.raises(ValueError, match="window"):
        pr.windows(rows, 0, 0)


def test_fork_eval_names_the_shipped_experts_committed_evaluations_and_refuses_a_missing_baseline(script, tmp_path,
                                                                                                   monkeypatch):
    from pathlib import Path

    fe = script("fork_eval")
    repo = Path(__file__).resolve().parents[1]
    # The driver pairs against these by name: every one must be a committed evaluation with the seed and the episode
    # count the name promises, or the comparison pairs the wrong episodes.
    for lv in (1, 2, 3, 4, 5):
        ev = json.loads((repo / fe.level_dir("std045-492.8M", lv) / "eval.json").read_text())
        assert (ev["curriculum_level"], ev["seed"], ev["episodes"]) == (lv, fe.LEVEL_SEED, fe.LEVEL_EPISODES)
    for s in fe.L5_SEEDS:
        ev = json.loads((repo / fe.l5_dir("std045-492.8M", s) / "eval.json").read_text())
        assert (ev["curriculum_level"], ev["seed"], ev["episodes"]) == (5, s, fe.L5_EPISODES)
    monkeypatch.chdir(repo)
    with pytest.raises(SystemExit, match="no policy"):
        fe.main(["--policy", str(tmp_path / "none.zip"), "--name", "x"])
    with pytest.raises(SystemExit, match="lacks"):
        fe.main(["--policy", str(repo / "README.md"), "--name", "x", "--base", "no-such-run"])


def test_climb_es_runs_end_to_end_and_writes_an_offset_that_loads_as_an_expert(script, tmp_path):
    """A tiny run: two sets of climbs, one iteration; the zero offset reproduces the held-out climbs' outcomes, the
    log and the summary are written, offset.json loads as an expert; --init refuses another window."""
    from chunkrl.experts.climb_offset import read_offset
    from chunkrl.experts.expert import load_expert
    from chunkrl.shipped import shipped_expert_dir

    es = script("climb_es")
    policy = str(shipped_expert_dir("humanoid") / "model.zip")
    out = tmp_path / "es"
    es.main(["--policy", policy, "--out", str(out), "--envs", "8", "--steps", "400", "--iterations", "1",
             "--pairs", "1", "--climbs", "16", "--replay-envs", "64", "--gains"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["test_reproduced"] and summary["test"]["climbs"] == summary["test_climbs"] > 0
    assert len(summary["theta"]) == 4 * 21  # the last iterate is the one written
    np.testing.assert_array_equal(read_offset(out)[1].to_vector(gains=True), summary["theta"])
    assert len((out / "log.jsonl").read_text().splitlines()) == 1
    expert = load_expert(out)
    assert expert.obs_dim == 65 and "climb_offset" in expert.meta
    with pytest.raises(SystemExit, match="window"):
        es.main(["--policy", policy, "--out", str(tmp_path / "b"), "--init", str(out), "--hold", "0"])
