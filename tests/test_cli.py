"""CLI: help, one-line errors with non-zero exit, nothing overwritten, eval.json fields."""

import json
import subprocess
import sys

import numpy as np
import pytest

from chunkrl.cli import main
from chunkrl.errors import ChunkRLError


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "chunkrl.cli", *args], capture_output=True, text=True, timeout=300)


def one_line_error(proc):
    assert proc.returncode != 0
    lines = [l for l in proc.stderr.strip().splitlines() if l.strip()]
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    return lines[0]


def test_help_lists_subcommands_and_each_has_help():
    top = run_cli("--help")
    assert top.returncode == 0
    for name in ("train-expert", "evaluate"):
        assert name in top.stdout
        sub = run_cli(name, "--help")
        assert sub.returncode == 0 and "--out" in sub.stdout


def test_unknown_task_is_one_line_error(tmp_path):
    line = one_line_error(run_cli("evaluate", "--task", "cartwheel", "--episodes", "1", "--out", str(tmp_path / "e")))
    assert "unknown task 'cartwheel'" in line and "pendulum" in line
    line = one_line_error(run_cli("train-expert", "--task", "cartwheel", "--out", str(tmp_path / "t")))
    assert "unknown task" in line
    assert not (tmp_path / "t").exists()


def test_existing_out_without_resume_is_refused_and_untouched(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "model.zip").write_bytes(b"precious")
    line = one_line_error(run_cli("train-expert", "--task", "pendulum", "--out", str(out), "--timesteps", "64"))
    assert "--resume" in line
    assert (out / "model.zip").read_bytes() == b"precious" and len(list(out.iterdir())) == 1


def test_truncated_checkpoint_via_cli(tmp_path):
    from chunkrl.shipped import shipped_expert_dir

    bad = tmp_path / "bad.zip"
    bad.write_bytes((shipped_expert_dir("pendulum") / "model.zip").read_bytes()[:1000])
    line = one_line_error(run_cli("evaluate", "--task", "pendulum", "--policy", str(bad), "--episodes", "1",
                                  "--out", str(tmp_path / "e")))
    assert "not a readable" in line or "cannot load" in line


def test_mismatched_sb3_zip_via_cli(tmp_path):
    from chunkrl.shipped import shipped_expert_dir

    line = one_line_error(run_cli("evaluate", "--task", "pointmass", "--policy",
                                  str(shipped_expert_dir("pendulum") / "model.zip"), "--episodes", "1",
                                  "--out", str(tmp_path / "e")))
    assert "observes shape (3,)" in line


def test_evaluate_shipped_expert_writes_eval_json(tmp_path):
    assert main(["evaluate", "--task", "pendulum", "--episodes", "4", "--out", str(tmp_path)]) == 0
    ev = json.loads((tmp_path / "eval.json").read_text())
    for key in ("mean", "std", "stderr", "episodes", "percentiles", "mean_length", "normalized_mean",
                "normalized_stderr", "queries", "chunk_usage", "control_hz"):
        assert key in ev
    assert ev["episodes"] == 4 and ev["mean_length"] == 200.0
    assert len(ev["episode_returns"]) == 4 and ev["episode_lengths"] == [200] * 4
    assert np.mean(ev["episode_returns"]) == pytest.approx(ev["mean"])
    assert set(ev["percentiles"]) == {"25", "50", "75"}
    assert ev["normalization"]["reference_policy"] == "uniform random actions"
    assert ev["control_hz"] == pytest.approx(20.0) and ev["chunk_usage"] == 0.0
    # normalised value recomputed from its parts
    n = ev["normalization"]
    assert ev["normalized_mean"] == pytest.approx((ev["mean"] - n["reference_return"]) / (n["expert_return"] - n["reference_return"]))


def test_compare_pairs_two_evaluations_episode_by_episode_and_refuses_other_episodes(tmp_path, capsys):
    ev = {}
    for name, extra in (("single", []), ("repeat", ["--executor", "repeat", "--H", "4"]),
                        ("other-seed", ["--seed", "500"])):
        assert main(["evaluate", "--task", "pendulum", "--episodes", "5", "--out", str(tmp_path / name), *extra]) == 0
        ev[name] = json.loads((tmp_path / name / "eval.json").read_text())
    out = tmp_path / "cmp.json"
    assert main(["compare", "--before", str(tmp_path / "single"), "--after", str(tmp_path / "repeat" / "eval.json"),
                 "--out", str(out)]) == 0
    c = json.loads(out.read_text())
    d = np.subtract(ev["repeat"]["episode_returns"], ev["single"]["episode_returns"])
    assert c["episodes"] == 5 and c["diff_mean"] == pytest.approx(ev["repeat"]["mean"] - ev["single"]["mean"])
    assert c["diff_stderr"] == pytest.approx(d.std(ddof=1) / np.sqrt(5))
    assert c["unpaired_diff_stderr"] == pytest.approx(np.hypot(ev["single"]["stderr"], ev["repeat"]["stderr"]))
    assert f"{c['diff_mean']:+.2f}" in capsys.readouterr().out
    # Another seed is other episodes; an eval.json from before episode returns were kept cannot pair.
    assert main(["compare", "--before", str(tmp_path / "single"), "--after", str(tmp_path / "other-seed")]) == 2
    assert "seed 10000 vs 500" in capsys.readouterr().err
    old = tmp_path / "old"
    old.mkdir()
    (old / "eval.json").write_text(json.dumps({k: v for k, v in ev["single"].items() if k != "episode_returns"}))
    assert main(["compare", "--before", str(old), "--after", str(tmp_path / "repeat")]) == 2
    assert "no episode_returns" in capsys.readouterr().err
    assert main(["compare", "--before", str(tmp_path / "single"), "--after", str(tmp_path / "repeat"),
                 str(tmp_path / "other-seed")]) == 2
    for name in ("one-a", "one-b"):  # one episode each: no standard error, a one-line error
        assert main(["evaluate", "--task", "pendulum", "--episodes", "1", "--out", str(tmp_path / name)]) == 0
    assert main(["compare", "--before", str(tmp_path / "one-a"), "--after", str(tmp_path / "one-b")]) == 2
    assert ">= 2 episodes" in capsys.readouterr().err


def test_compare_pools_the_humanoid_stone_failures_over_the_seed_sets(tmp_path, capsys):
    """Two seed sets per side: ``compare`` sums ``failures_by_last_step`` kind by kind and gives the
    per-stone rate without the start's fixed flat stones."""
    def ev(name, seed, returns, big_up, up, start):
        d = tmp_path / name
        d.mkdir()
        table = {"big_up": {"attempts": big_up[1], "failures": big_up[0]}, "up": {"attempts": up[1], "failures": up[0]},
                 "start": {"attempts": start, "failures": 0}}
        (d / "eval.json").write_text(json.dumps({
            "task": "humanoid", "env_id": None, "seed": seed, "episodes": len(returns), "curriculum_level": 5,
            "executor": "single", "episode_returns": returns, "failures_by_last_step": table}))
        return str(d)

    before = [ev("b1", 1, [1.0, 2.0, 4.0], (3, 10), (1, 20), 9), ev("b2", 2, [5.0, 1.0], (2, 5), (0, 8), 6)]
    after = [ev("a1", 1, [2.0, 2.0, 5.0], (1, 10), (2, 25), 9), ev("a2", 2, [6.0, 3.0], (4, 6), (1, 9), 6)]
    out = tmp_path / "c.json"
    assert main(["compare", "--before", *before, "--after", *after, "--out", str(out)]) == 0
    c = json.loads(out.read_text())
    b, a = c["before_failures_by_last_step"], c["after_failures_by_last_step"]
    assert b["big_up"] == {"attempts": 15, "failures": 5, "rate": pytest.approx(1 / 3)}
    assert a["up"] == {"attempts": 34, "failures": 3, "rate": pytest.approx(3 / 34)}
    assert b["start"]["attempts"] == 15 and b["stones"] == {"attempts": 43, "failures": 6, "rate": pytest.approx(6 / 43)}
    assert a["stones"]["attempts"] == 50 and a["stones"]["failures"] == 8
    assert "stones 6/43 -> 8/50" in capsys.readouterr().out


def test_evaluate_humanoid_without_policy_runs_the_shipped_expert(tmp_path):
    from chunkrl.shipped import shipped_expert_dir

    shipped = json.loads((shipped_expert_dir("humanoid") / "shipped.json").read_text())
    assert shipped["timesteps"] > 0 and isinstance(shipped["finished"], bool)
    assert main(["evaluate", "--task", "humanoid", "--episodes", "2", "--out", str(tmp_path)]) == 0
    ev = json.loads((tmp_path / "eval.json").read_text())
    assert ev["episodes"] == 2 and ev["control_hz"] == pytest.approx(60.0)
    # normalised against the shipped reference.json (expert and uniform random actions)
    n = ev["normalization"]
    assert n["expert_return"] > n["reference_return"]
    assert ev["normalized_mean"] == pytest.approx((ev["mean"] - n["reference_return"]) / (n["expert_return"] - n["reference_return"]))


def test_render_humanoid_writes_an_mp4_and_a_filmstrip(tmp_path):
    import imageio.v2 as imageio

    from chunkrl.cli import main

    assert main(["render", "--task", "humanoid", "--steps", "12", "--out", str(tmp_path / "h.mp4")]) == 0
    video = imageio.get_reader(str(tmp_path / "h.mp4"), "ffmpeg")
    frame = video.get_data(0)
    assert video.count_frames() == 12 and frame.shape == (360, 480, 3) and frame.std() > 5
    assert main(["render", "--task", "humanoid", "--steps", "12", "--out", str(tmp_path / "h.png")]) == 0
    assert (tmp_path / "h.png").stat().st_size > 10_000
    assert main(["render", "--task", "humanoid", "--steps", "12", "--out", str(tmp_path / "h.png")]) == 2  # no overwrite


class _Clock:
    """An episode of ``length`` steps whose frame is the step count (frame t: the state after t steps)."""

    def __init__(self, length):
        self.length, self.t = length, 0

    def reset(self, seed=None):
        self.t = 0
        return 0, {}

    def step(self, action):
        self.t += 1
        return self.t, 0.0, self.t == self.length, False, {}

    def render(self):
        return np.full((2, 2, 3), self.t, np.uint8)


class _Act:
    def reset(self):
        pass

    def act(self, obs):
        return 0


def test_render_frames_every_kth_step_and_the_episodes_last_steps():
    from chunkrl.evaluation.render import record_frames

    def shown(frames):
        return [int(f[0, 0, 0]) for f in frames]

    assert shown(record_frames(_Clock(50), _Act(), 5, 0)) == [0, 1, 2, 3, 4]
    assert shown(record_frames(_Clock(50), _Act(), 12, 0, every=4)) == [0, 4, 8]
    assert shown(record_frames(_Clock(7), _Act(), 12, 0, every=4)) == [0, 4]  # the episode ended at step 7
    assert shown(record_frames(_Clock(50), _Act(), 12, 0, every=4, last=True)) == [42, 46, 50]
    assert shown(record_frames(_Clock(50), _Act(), 3, 0, last=True)) == [48, 49, 50]
    assert shown(record_frames(_Clock(5), _Act(), 12, 0, every=2, last=True)) == [1, 3, 5]  # shorter than --steps

    class Unsteady(_Clock):  # ends one step later the second time: not reproducible
        def reset(self, seed=None):
            self.length += 1
            return super().reset(seed)

    with pytest.raises(ChunkRLError, match="deterministic executor"):
        record_frames(Unsteady(20), _Act(), 4, 0, last=True)
    with pytest.raises(ValueError, match="every"):
        record_frames(_Clock(5), _Act(), 4, 0, every=0)


def test_sweep_over_seeds_locally_and_on_ray_gives_one_table_and_the_same_runs(tmp_path, capsys):
    """The same sweep (2 learners x 2 seeds) run in-process and as tasks on a local Ray
    instance: the same cells, the same numbers (one seed, one result), one merged table."""
    import csv
    import json

    from chunkrl.cli import main

    small = ["sweep", "--task", "pendulum", "--H", "2", "--learners", "bc", "rbcss", "--seeds", "0", "1",
             "--iterations", "1", "--steps-per-iteration", "100", "--max-updates", "10", "--eval-episodes", "1",
             "--final-episodes", "2"]
    assert main(small + ["--out", str(tmp_path / "local")]) == 0
    assert main(small + ["--out", str(tmp_path / "ray"), "--ray"]) == 0
    assert "4 cells to Ray" in capsys.readouterr().out
    read = lambda d: {r["run"]: r for r in csv.DictReader(open(tmp_path / d / "results.csv"))}
    local, ray = read("local"), read("ray")
    cells = {"H2-s0-bc", "H2-s1-bc", "H2-s0-rbcss", "H2-s1-rbcss", "H2-repeat"}
    assert set(local) == set(ray) == cells
    for run in cells:
        assert local[run]["mean"] == ray[run]["mean"] and local[run]["seed"] == ray[run]["seed"], run
    assert local["H2-s0-rbcss"]["mean"] != local["H2-s1-rbcss"]["mean"]  # the seed matters
    md = (tmp_path / "ray" / "results.md").read_text()
    assert "Over seeds" in md and "| 2 | rbcss | 2 |" in md
    # a Ray cell records the driver's expert, so it evaluates like a local one
    cfg = json.loads((tmp_path / "ray" / "H2-s1-rbcss" / "config.json").read_text())
    assert cfg["expert"] == json.loads((tmp_path / "local" / "H2-s1-rbcss" / "config.json").read_text())["expert"]
    assert (tmp_path / "ray" / "fig6_3_performance_vs_H.png").is_file()
    assert not list((tmp_path / "ray").glob(".*partial*"))


def test_quickstart_the_readmes_main_job_runs_and_prints_its_table(tmp_path, capsys):
    import json

    from chunkrl.cli import main

    assert main(["quickstart", "--H", "2", "--iterations", "1", "--episodes", "2", "--out", str(tmp_path / "q")]) == 0
    out = capsys.readouterr().out
    assert "1 (expert)" in out and "rbcss" in out and "(of 20)" in out
    ev = json.loads((tmp_path / "q" / "H2-rbcss" / "eval.json").read_text())
    assert ev["H"] == 2 and ev["episodes"] == 2 and ev["control_hz"] == 10.0


def test_grid_over_tasks_H_rho_seeds_locally_and_on_ray_gives_one_table(tmp_path, capsys):
    import csv
    import json
    import shutil

    from chunkrl.cli import main

    small = ["grid", "--tasks", "pendulum", "pointmass", "--H", "2", "--rho", "0.3", "--seeds", "0", "1",
             "--executors", "adaptive", "--iterations", "1", "--steps-per-iteration", "100", "--max-updates", "10",
             "--eval-episodes", "1", "--value-episodes", "3", "--episodes", "2"]
    assert main(small + ["--out", str(tmp_path / "local")]) == 0
    assert main(small + ["--out", str(tmp_path / "ray"), "--ray"]) == 0
    assert "4 grid cells to Ray" in capsys.readouterr().out
    key = lambda r: (r["task"], r["H"], r["seed"], r["executor"], r["rho"])
    read = lambda d: {key(r): r for r in csv.DictReader(open(tmp_path / d / "grid.csv"))}
    local, ray = read("local"), read("ray")
    assert len(local) == 8 and set(local) == set(ray)  # 2 tasks x 2 seeds x (fixed + adaptive at one rho)
    for k in local:
        assert local[k]["mean"] == ray[k]["mean"] and local[k]["control_hz"] == ray[k]["control_hz"], k
    assert {r["scale"] for r in local.values() if r["task"] == "pendulum"} == {"abs"}  # negative returns
    assert {r["scale"] for r in local.values() if r["task"] == "pointmass"} == {"max0"}
    assert "Over seeds" in (tmp_path / "ray" / "grid.md").read_text()
    vcfg = json.loads((tmp_path / "ray" / "pendulum-H2-s1" / "value" / "config.json").read_text())
    assert vcfg["policy"] == str((tmp_path / "ray" / "pendulum-H2-s1" / "policy").resolve())
    # a killed grid goes on: drop one cell's evaluation and its V_c; the rerun redoes only those
    cell = tmp_path / "local" / "pointmass-H2-s1"
    before = (cell / "policy" / "policy.safetensors").read_bytes()
    (cell / "grid.json").unlink()
    shutil.rmtree(cell / "value")
    assert main(small + ["--out", str(tmp_path / "local")]) == 0
    assert "pendulum-H2-s0: done already, kept" in capsys.readouterr().out
    assert (cell / "policy" / "policy.safetensors").read_bytes() == before and read("local") == local


def test_evaluate_humanoid_at_a_curriculum_level(tmp_path, capsys):
    import json

    from chunkrl.cli import main

    args = ["evaluate", "--task", "humanoid", "--episodes", "2"]
    assert main(args + ["--level", "0", "--out", str(tmp_path / "l0")]) == 0
    assert main(args + ["--out", str(tmp_path / "l5")]) == 0
    l0, l5 = (json.loads((tmp_path / d / "eval.json").read_text()) for d in ("l0", "l5"))
    assert l0["curriculum_level"] == 0 and "curriculum_level" not in l5
    assert l0["mean"] != l5["mean"]  # flat stones against the paper's ranges, same seeds
    assert main(args + ["--level", "6", "--out", str(tmp_path / "bad")]) == 2
    assert main(["evaluate", "--task", "pendulum", "--level", "1", "--episodes", "1", "--out", str(tmp_path / "p")]) == 2
    assert "curriculum level" in capsys.readouterr().err


def test_train_expert_rejects_bad_settings_in_one_line_before_making_a_run(tmp_path, capsys):
    from chunkrl.cli import main

    assert main(["train-expert", "--task", "pendulum", "--out", str(tmp_path / "r"), "--adaptive-sampling"]) == 2
    assert main(["train-expert", "--task", "pendulum", "--out", str(tmp_path / "r"), "--progress-eval-every", "-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("chunkrl: error:") for line in err)
    assert not (tmp_path / "r").exists()


def test_the_humanoid_task_rule_flags_match_the_task_and_reach_the_env(tmp_path, capsys):
    """Each TASK_RULES flag offers task.py's choices, ALLSTEPS's first (the default); evaluate builds
    the env with the ones given, records all five in eval.json, and refuses them for another task."""
    from chunkrl.cli import TASK_RULES
    from chunkrl.envs.humanoid_stones import task as T

    for flag, choices, const, *_ in TASK_RULES:
        assert tuple(choices) == getattr(T, const), flag
    args = ["evaluate", "--task", "humanoid", "--episodes", "1", "--level", "1"]
    assert main(args + ["--start", "rest", "--speed-penalty", "horizontal", "--advance", "paper",
                        "--out", str(tmp_path / "old")]) == 0
    assert main(args + ["--out", str(tmp_path / "new")]) == 0
    old, new = (json.loads((tmp_path / d / "eval.json").read_text()) for d in ("old", "new"))
    rules = ("termination", "step_point", "speed_penalty", "start", "advance")
    assert tuple(old[k] for k in rules) == ("allsteps", "com", "horizontal", "rest", "paper")
    assert tuple(new[k] for k in rules) == ("allsteps", "com", "3d", "running", "later")
    assert old["mean"] != new["mean"]  # another reset pose: another episode
    capsys.readouterr()
    assert main(["evaluate", "--task", "pendulum", "--start", "rest", "--episodes", "1", "--out", str(tmp_path / "p")]) == 2
    assert "--start is a humanoid task rule" in capsys.readouterr().err


def test_sweep_and_grid_on_the_humanoid_build_the_env_its_expert_observes(tmp_path):
    """The shipped humanoid expert observes what its run trained on (the 65-value observation
    since session 26); sweep's action-repeat baseline and grid's evaluations must build that env,
    not the task's default (a 60-value env cannot feed a 65-value expert: the load fails)."""
    import csv

    from chunkrl.cli import main
    from chunkrl.runtime.build import policy_env_kwargs
    from chunkrl.shipped import shipped_expert_dir

    kwargs = policy_env_kwargs("humanoid", shipped_expert_dir("humanoid"))
    assert kwargs.get("observe_behind") is True, "the shipped expert is expected to observe the stone behind"
    tiny = ["--H", "2", "--iterations", "1", "--steps-per-iteration", "60", "--max-updates", "5",
            "--eval-episodes", "1"]
    assert main(["sweep", "--task", "humanoid", "--learners", "bc", *tiny, "--final-episodes", "1",
                 "--out", str(tmp_path / "sweep")]) == 0
    rows = {r["run"]: r for r in csv.DictReader(open(tmp_path / "sweep" / "results.csv"))}
    assert set(rows) == {"H2-bc", "H2-repeat"}
    assert main(["grid", "--tasks", "humanoid", "--rho", "0.3", "--seeds", "0", "--executors", "adaptive", *tiny,
                 "--value-episodes", "2", "--episodes", "1", "--out", str(tmp_path / "grid")]) == 0
    grid = list(csv.DictReader(open(tmp_path / "grid" / "grid.csv")))
    assert {r["task"] for r in grid} == {"humanoid"} and len(grid) == 2
