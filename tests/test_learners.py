"""Learners: determinism, RBCSS roll-out structure, DAgger's restored-state labels, CLI smoke."""

import json

import numpy as np
import pytest
import torch

from chunkrl.cli import main
from chunkrl.data.rollouts import EnvCursor
from chunkrl.envs import make_env
from chunkrl.errors import ChunkRLError
from chunkrl.experts.expert import load_expert
from chunkrl.learners.collectors import CollectStats, collect_rbcss, expert_labels_from
from chunkrl.learners.distill import DistillConfig, distill
from chunkrl.policies.chunk_policy import ChunkPolicy
from chunkrl.shipped import shipped_expert_dir


@pytest.fixture(scope="module")
def expert():
    return load_expert(shipped_expert_dir("pendulum"), make_env("pendulum"))


def small(H, learner="rbcss", **kw):
    return DistillConfig(H=H, learner=learner, iterations=2, steps_per_iteration=200, demo_steps=200,
                         max_updates=30, eval_episodes=2, early_stop=False, **kw)


@pytest.mark.parametrize("learner", ["bc", "dagger", "dass", "rbcss"])
def test_same_seed_same_final_weights(expert, learner):
    a, _ = distill(small(3, learner), expert, lambda: make_env("pendulum"))
    b, _ = distill(small(3, learner), expert, lambda: make_env("pendulum"))
    c, _ = distill(small(3, learner, seed=1), expert, lambda: make_env("pendulum"))
    for x, y in zip(a.state_dict().values(), b.state_dict().values()):
        assert torch.equal(x, y)
    assert any(not torch.equal(x, y) for x, y in zip(a.state_dict().values(), c.state_dict().values()))


def test_log_records_have_the_issue_fields(expert):
    _, recs = distill(small(2), expert, lambda: make_env("pendulum"))
    for key in ("env_steps", "dataset_size", "loss", "eval_mean", "eval_stderr", "eval_percentiles"):
        assert key in recs[-1]
    assert recs[-1]["env_steps"] == 400


def test_rbcss_rollout_perturbs_about_as_the_schedule_says(expert):
    """Steady state: P(perturb) = 1/H per block; bursts U{1..H} (mean (H+1)/2); expert blocks H."""
    H = 4
    student = ChunkPolicy.bootstrapped(expert.actor, H, expert.act_low, expert.act_high)
    cursor = EnvCursor(make_env("pendulum"), seed=0)
    stats = CollectStats()
    rng = np.random.default_rng(0)
    batch = collect_rbcss(cursor, expert, student, 20_000, rng, stats, p=0.01, segment_length=10**9)
    # expected fraction of steps that are non-expert: q*m / (q*m + (1-q)*H), q = 1/H, m = (H+1)/2
    q, m = 1 / H, (H + 1) / 2
    expect = q * m / (q * m + (1 - q) * H)
    assert stats.rollout_steps == 20_000
    assert stats.perturbed_steps / stats.rollout_steps == pytest.approx(expect, abs=0.02)
    # every chunk's first label is the expert's deterministic action at its start state
    np.testing.assert_allclose(np.clip(batch.actions[:, 0], -2, 2), expert.act(batch.obs), atol=1e-4)
    np.testing.assert_allclose(batch.actions[:, 0], expert.label(batch.obs), atol=1e-4)  # pre-clip labels
    assert 0 < len(batch) < stats.rollout_steps - stats.perturbed_steps


def test_rbcss_repeat_noise_repeats_the_last_action(expert):
    from chunkrl.learners.collectors import rbcss_rollout

    H = 3
    student = ChunkPolicy.bootstrapped(expert.actor, H, expert.act_low, expert.act_high)
    cursor = EnvCursor(make_env("pendulum"), seed=0)
    segs = rbcss_rollout(cursor, expert, student, 600, np.random.default_rng(3), CollectStats(), p=0.5)
    assert sum(len(s.obs) for s in segs) == 600
    n_pert = 0
    for s in segs:
        for t in range(len(s.obs)):
            if s.is_expert[t]:
                np.testing.assert_allclose(s.actions[t], expert.act(s.obs[t][None])[0], atol=1e-6)
                assert np.array_equal(np.clip(s.labels[t], -2, 2), s.actions[t])
            else:
                n_pert += 1
                assert np.isnan(s.labels[t]).all()
                if t > 0:
                    assert np.array_equal(s.actions[t], s.actions[t - 1])  # action repeat
    assert n_pert > 20


def test_dagger_labels_are_the_experts_rollout_from_the_restored_state(expert):
    env = make_env("pendulum")
    cursor = EnvCursor(env, seed=5)
    for _ in range(7):
        cursor.step(np.array([0.5], np.float32))
    before = env.unwrapped.state.copy()
    labels = expert_labels_from(cursor, expert, 4, CollectStats())
    np.testing.assert_array_equal(env.unwrapped.state, before)  # restored
    ref = make_env("pendulum")
    ref.reset(seed=5)
    for _ in range(7):
        obs, *_ = ref.step(np.array([0.5], np.float32))
    for h in range(4):
        a = expert.act(np.asarray(obs, np.float32)[None])[0]
        np.testing.assert_allclose(np.clip(labels[h], -2, 2), a, atol=1e-6)
        np.testing.assert_allclose(labels[h], expert.label(np.asarray(obs, np.float32)[None])[0], atol=1e-6)
        obs, *_ = ref.step(a)


def test_bad_config_is_refused():
    with pytest.raises(ChunkRLError):
        DistillConfig(H=0)
    with pytest.raises(ChunkRLError):
        DistillConfig(H=2, learner="ppo")
    with pytest.raises(ChunkRLError):
        DistillConfig(H=2, p=1.5)


def test_cli_distill_then_evaluate_fixed_chunks(tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["distill", "--task", "pendulum", "--H", "2", "--iterations", "1", "--steps-per-iteration", "100",
                 "--max-updates", "20", "--eval-episodes", "2", "--final-episodes", "2", "--out", str(out), "--quiet"]) == 0
    ev = json.loads((out / "eval.json").read_text())
    assert ev["H"] == 2 and ev["control_hz"] == pytest.approx(10.0) and ev["chunk_usage"] == 1.0
    assert main(["evaluate", "--task", "pendulum", "--policy", str(out), "--executor", "fixed", "--episodes", "2",
                 "--out", str(tmp_path / "e")]) == 0
    ev2 = json.loads((tmp_path / "e" / "eval.json").read_text())
    assert ev2["queries"] == 200 and ev2["control_hz"] == pytest.approx(10.0)
    assert main(["evaluate", "--task", "pendulum", "--policy", str(out), "--executor", "repeat", "--episodes", "2",
                 "--out", str(tmp_path / "r")]) == 0
    # an existing output is never overwritten
    assert main(["distill", "--task", "pendulum", "--H", "2", "--out", str(out)]) == 2
    assert "already holds a run" in capsys.readouterr().err


def test_cli_distill_with_foreign_gym_id_and_sb3_zip(tmp_path):
    from stable_baselines3 import PPO

    env = make_env(env_id="MountainCarContinuous-v0")
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=32, device="cpu", seed=0, policy_kwargs=dict(net_arch=[8, 8]))
    model.save(tmp_path / "mc.zip")
    assert main(["distill", "--env-id", "MountainCarContinuous-v0", "--expert", str(tmp_path / "mc.zip"), "--H", "3",
                 "--learner", "dagger", "--iterations", "1", "--steps-per-iteration", "50", "--max-updates", "5",
                 "--eval-episodes", "1", "--final-episodes", "1", "--out", str(tmp_path / "o"), "--quiet"]) == 0
    ev = json.loads((tmp_path / "o" / "eval.json").read_text())
    assert ev["env_id"] == "MountainCarContinuous-v0" and "normalized_mean" not in ev


class _Killed(Exception):
    pass


def _kill_after(iteration):
    def progress(rec):
        if rec["iteration"] == iteration:
            raise _Killed  # like a kill right after the iteration's checkpoint
    return progress


_TIMING = ("collect_s", "train_s", "eval_s", "wall_s")


def _killed_pendulum_run(out, iterations=2, steps=50, episodes=1):
    """A small pendulum RBCSS run in ``out``, killed right after its first iteration's checkpoint."""
    from chunkrl.learners.run import run_distill

    cfg = DistillConfig(H=2, iterations=iterations, steps_per_iteration=steps, demo_steps=steps,
                        max_updates=max(5, steps // 10), eval_episodes=1, early_stop=False)
    with pytest.raises(_Killed):
        run_distill(cfg, out, "pendulum", None, shipped_expert_dir("pendulum"), episodes, progress=_kill_after(1))
    return cfg


@pytest.mark.parametrize("learner", ["rbcss", "dagger"])
def test_a_killed_distillation_resumes_to_the_same_weights_and_log(expert, tmp_path, learner):
    from chunkrl.learners.distill import CHECKPOINT

    cfg = DistillConfig(H=3, learner=learner, iterations=4, steps_per_iteration=150, demo_steps=100, max_updates=20,
                        eval_episodes=1, early_stop=False, freeze_iterations=1)
    whole, recs = distill(cfg, expert, lambda: make_env("pendulum"), tmp_path / "whole")
    with pytest.raises(_Killed):  # killed after iteration 2: the collection ends mid-episode there
        distill(cfg, expert, lambda: make_env("pendulum"), tmp_path / "cut", progress=_kill_after(2))
    assert len((tmp_path / "cut" / "log.jsonl").read_text().splitlines()) == 2
    assert (tmp_path / "cut" / CHECKPOINT).is_file()
    resumed, recs2 = distill(cfg, expert, lambda: make_env("pendulum"), tmp_path / "cut", resume=True)
    for (k, x), y in zip(whole.state_dict().items(), resumed.state_dict().values()):
        assert torch.equal(x, y), k
    strip = lambda rs: [{k: v for k, v in r.items() if k not in _TIMING} for r in rs]
    assert [r["iteration"] for r in recs2] == [1, 2, 3, 4]
    assert strip(recs2) == strip(recs)
    logged = [json.loads(line) for line in (tmp_path / "cut" / "log.jsonl").read_text().splitlines()]
    assert strip(logged) == strip(recs)
    assert recs2[-1]["wall_s"] >= recs2[1]["wall_s"]  # wall time goes on from the checkpoint's


def test_cli_distill_resume_finishes_the_run_with_its_saved_settings(tmp_path, capsys):
    from chunkrl.learners.distill import CHECKPOINT

    out = tmp_path / "d"
    _killed_pendulum_run(out, iterations=3, steps=100, episodes=2)
    assert not (out / "eval.json").exists()
    # the run's own H, iterations and expert win; nothing needs repeating on the command line
    assert main(["distill", "--out", str(out), "--resume", "--quiet"]) == 0
    assert "resuming" in capsys.readouterr().out
    ev = json.loads((out / "eval.json").read_text())
    assert ev["H"] == 2 and ev["iterations_run"] == 3 and ev["env_steps"] == 300
    assert ev["episodes"] == 2  # the final-episode count it was started with
    assert not (out / CHECKPOINT).exists()  # finished: the loop state is dropped, the policy kept
    assert len((out / "log.jsonl").read_text().splitlines()) == 3
    assert main(["distill", "--out", str(out), "--resume", "--quiet"]) == 0  # finished: reports, changes nothing
    assert json.loads((out / "eval.json").read_text()) == ev
    # no run and no H: a one-line error
    assert main(["distill", "--out", str(tmp_path / "none"), "--resume"]) == 2
    assert "needs --H" in capsys.readouterr().err


def test_a_corrupt_distill_checkpoint_is_a_one_line_error(tmp_path, capsys):
    from chunkrl.learners.distill import CHECKPOINT

    out = tmp_path / "d"
    _killed_pendulum_run(out)
    (out / CHECKPOINT).write_bytes(b"not a checkpoint")
    before = (out / "policy.safetensors").read_bytes()
    assert main(["distill", "--out", str(out), "--resume", "--quiet"]) == 2
    assert "cannot read the resume checkpoint" in capsys.readouterr().err
    assert (out / "policy.safetensors").read_bytes() == before and (out / CHECKPOINT).read_bytes() == b"not a checkpoint"


def test_sweep_resumes_an_interrupted_cell_and_sets_aside_one_with_other_settings(tmp_path):
    from chunkrl.evaluation.sweep import _resumable

    expert_dir = shipped_expert_dir("pendulum")
    cell = tmp_path / "sweep" / "H2-rbcss"
    cfg = _killed_pendulum_run(cell)
    assert _resumable(cell, cfg, "pendulum", None, expert_dir) is True
    assert _resumable(tmp_path / "sweep" / "H3-rbcss", cfg, "pendulum", None, expert_dir) is False  # never started
    other = DistillConfig(**{**cfg.__dict__, "iterations": 3})
    assert _resumable(cell, other, "pendulum", None, expert_dir) is False
    assert not cell.exists()
    (aside,) = (tmp_path / "sweep").glob("H2-rbcss.stale-*")
    assert (aside / "log.jsonl").is_file()  # set aside, not deleted
