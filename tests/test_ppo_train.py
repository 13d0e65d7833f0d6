"""PPO expert training: a run survives a kill and resumes from its atomic checkpoint."""

import json
import signal
import subprocess
import sys
import time

import pytest


SCRIPT = r"""
import sys
from dataclasses import replace
from chunkrl.experts.ppo import preset, train_expert
cfg = replace(preset("pendulum"), hidden=(16, 16), total_timesteps=int(sys.argv[2]), n_steps=256,
              checkpoint_every=1024, eval_episodes=2)
train_expert(cfg, sys.argv[1], resume=sys.argv[3] == "1", progress=False, total_timesteps=int(sys.argv[2]))
"""


def test_kill_then_resume_continues_from_checkpoint(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT, str(out), "200000", "0"])
    deadline = time.time() + 120
    while not (out / "model.zip").exists() and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(0.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert (out / "model.zip").exists(), "no checkpoint before the kill"
    before = [json.loads(l) for l in (out / "train_log.jsonl").read_text().splitlines()]
    assert before and before[-1]["timesteps"] < 200000
    from stable_baselines3 import PPO

    done_at_kill = PPO.load(out / "model.zip").num_timesteps
    assert done_at_kill >= 1024
    subprocess.run([sys.executable, "-c", SCRIPT, str(out), str(done_at_kill + 2048), "1"], check=True, timeout=300)
    after = [json.loads(l) for l in (out / "train_log.jsonl").read_text().splitlines()]
    assert after[: len(before)] == before  # nothing lost
    assert PPO.load(out / "model.zip").num_timesteps == done_at_kill + 2048
    assert all(r["timesteps"] > done_at_kill for r in after[len(before):])
    for name in ("actor.safetensors", "critic.safetensors", "reference.json", "config.json"):
        assert (out / name).exists()
    assert len(list((out / "sb3_log").glob("segment-*"))) == 2


def test_curriculum_steps_up_when_the_mean_return_passes_the_threshold(tmp_path):
    from collections import deque
    from dataclasses import replace
    from types import SimpleNamespace

    from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv
    from chunkrl.experts.ppo import _curriculum_callback, preset

    cfg = replace(preset("humanoid"), curriculum_threshold=1000.0)
    venv = HumanoidStonesVecEnv(2, threads=1, curriculum_level=0)
    cb = _curriculum_callback(tmp_path, cfg)
    model = SimpleNamespace(ep_info_buffer=deque([{"r": 900.0, "l": 10, "stones_reached": 8}] * 30, maxlen=100), num_timesteps=0,
                            get_env=lambda: venv, logger=None)
    cb.init_callback(model)
    cb.on_rollout_end()
    assert venv.get_attr("curriculum_level") == [0, 0]  # 900 < 1000: stay
    model.ep_info_buffer.extend([{"r": 2000.0, "l": 1000, "stones_reached": 0}] * 100)  # standing still
    cb.on_rollout_end()
    assert venv.get_attr("curriculum_level") == [0, 0]  # high return, no stones: stay
    model.ep_info_buffer.extend([{"r": 1500.0, "l": 10, "stones_reached": 6}] * 100)
    cb.on_rollout_end()
    assert venv.get_attr("curriculum_level") == [1, 1] and len(model.ep_info_buffer) == 0
    assert json.loads((tmp_path / "curriculum.json").read_text())["level"] == 1
    venv.reset()
    assert venv.task.level.tolist() == [1, 1]


def test_a_resume_may_raise_the_curriculum_floor(tmp_path):
    """--curriculum-floor on --resume: recorded, the envs train at the floor from the first roll-out
    on (curriculum.json and train_log say so), and a floor outside 0..5 is refused."""
    from dataclasses import replace

    import pytest

    from chunkrl.experts.ppo import preset, read_run_config, train_expert

    run = tmp_path / "run"
    cfg = replace(preset("humanoid"), hidden=(16,) * 5, n_envs=2, n_steps=64, batch_size=64, n_epochs=1,
                  total_timesteps=128, checkpoint_every=128, eval_episodes=1, progress_eval_every=0, bf16_trunks=False)
    train_expert(cfg, run, progress=False)
    assert json.loads((run / "curriculum.json").read_text())["level"] == 0
    train_expert(cfg, run, resume=True, progress=False, total_timesteps=256, curriculum_floor=4)
    assert read_run_config(run).curriculum_floor == 4
    assert json.loads((run / "config.json").read_text())["changed"][-1]["curriculum_floor"] == [0, 4]
    assert json.loads((run / "curriculum.json").read_text())["level"] == 4
    levels = [json.loads(x)["curriculum_level"] for x in (run / "train_log.jsonl").read_text().splitlines()]
    assert levels == [0, 4]  # one roll-out (2 envs x 64 steps) before the resume, one after
    for bad in (-1, 6):
        with pytest.raises(ValueError, match="curriculum_floor"):
            replace(cfg, curriculum_floor=bad)


def test_a_resume_may_reset_the_curriculum_level_once(tmp_path, train_expert_overrides):
    """--reset-level on --resume: recorded, the envs train at that level from the first roll-out on (below the level
    the run had reached), a later resume goes on from where the curriculum is rather than resetting again (and may
    raise the floor above it), a new run refuses it, and a level outside 0..5 is refused."""
    from dataclasses import replace

    import pytest

    from chunkrl.errors import ChunkRLError
    from chunkrl.experts.ppo import preset, read_run_config, train_expert

    run = tmp_path / "run"
    cfg = replace(preset("humanoid"), hidden=(16,) * 5, n_envs=2, n_steps=64, batch_size=64, n_epochs=1,
                  total_timesteps=128, checkpoint_every=128, eval_episodes=1, progress_eval_every=0, bf16_trunks=False)
    with pytest.raises(ChunkRLError, match="resumed run"):
        train_expert(cfg, run, progress=False, curriculum_reset=1)
    assert not run.exists()
    train_expert(cfg, run, progress=False, curriculum_floor=4)
    train_expert(cfg, run, resume=True, progress=False, total_timesteps=256, curriculum_floor=0, curriculum_reset=1)
    assert read_run_config(run).curriculum_reset == 1
    change = json.loads((run / "config.json").read_text())["changed"][-1]
    assert change["curriculum_reset"] == [None, 1] and change["curriculum_floor"] == [4, 0]
    assert json.loads((run / "curriculum.json").read_text())["level"] == 1
    (run / "curriculum.json").write_text(json.dumps({"level": 3, "timesteps": 256}))  # as if the curriculum climbed
    train_expert(cfg, run, resume=True, progress=False, total_timesteps=384)
    assert "curriculum_reset" not in json.loads((run / "config.json").read_text())["changed"][-1]
    levels = [json.loads(x)["curriculum_level"] for x in (run / "train_log.jsonl").read_text().splitlines()]
    assert levels == [4, 1, 3]  # one roll-out per segment
    for bad in (-1, 6):
        with pytest.raises(ValueError, match="curriculum_reset"):
            replace(cfg, curriculum_reset=bad)
    # the saved reset does not bind later resumes: a floor above it applies, as to any level
    train_expert(cfg, run, resume=True, progress=False, total_timesteps=512, curriculum_floor=4)
    assert json.loads((run / "curriculum.json").read_text())["level"] == 4
    with pytest.raises(ValueError, match="curriculum_reset"):
        replace(preset("pendulum"), curriculum_reset=0)
    got = train_expert_overrides(["train-expert", "--task", "humanoid", "--out", "unused", "--resume",
                                  "--reset-level", "1"])
    assert got["curriculum_reset"] == 1


def test_a_resume_may_hold_the_run_at_a_lower_level_without_adaptive_sampling(tmp_path):
    """--curriculum-floor 2 --curriculum-ceiling 2 --no-adaptive-sampling on --resume of a run at
    level 4: recorded, the envs train at level 2 from the first roll-out on, and the callback does
    not step above the ceiling however high the return; a ceiling below the floor is refused."""
    from collections import deque
    from dataclasses import replace
    from types import SimpleNamespace

    import pytest

    from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv
    from chunkrl.experts.ppo import _curriculum_callback, preset, read_run_config, train_expert

    run = tmp_path / "run"
    cfg = replace(preset("humanoid"), hidden=(16,) * 5, n_envs=2, n_steps=64, batch_size=64, n_epochs=1,
                  total_timesteps=128, checkpoint_every=128, eval_episodes=1, progress_eval_every=0,
                  bf16_trunks=False, adaptive_sampling=True, curriculum_floor=4)
    train_expert(cfg, run, progress=False)
    assert json.loads((run / "curriculum.json").read_text())["level"] == 4
    train_expert(cfg, run, resume=True, progress=False, total_timesteps=256, curriculum_floor=2,
                 curriculum_ceiling=2, adaptive_sampling=False, curriculum_threshold=3000.0)
    saved = read_run_config(run)
    assert (saved.curriculum_floor, saved.curriculum_ceiling, saved.adaptive_sampling) == (2, 2, False)
    change = json.loads((run / "config.json").read_text())["changed"][-1]
    assert change["curriculum_ceiling"] == [5, 2] and change["adaptive_sampling"] == [True, False]
    assert change["curriculum_threshold"] == [2500.0, 3000.0]
    assert json.loads((run / "curriculum.json").read_text())["level"] == 2
    levels = [json.loads(x)["curriculum_level"] for x in (run / "train_log.jsonl").read_text().splitlines()]
    assert levels == [4, 2]

    venv = HumanoidStonesVecEnv(2, threads=1, curriculum_level=2)
    cb = _curriculum_callback(tmp_path, replace(preset("humanoid"), curriculum_floor=2, curriculum_ceiling=2))
    model = SimpleNamespace(ep_info_buffer=deque([{"r": 3000.0, "l": 1000, "stones_reached": 25}] * 30, maxlen=100),
                            num_timesteps=0, get_env=lambda: venv, logger=None)
    cb.init_callback(model)
    cb.on_rollout_end()
    assert venv.get_attr("curriculum_level") == [2, 2]  # at the ceiling: stay
    cb = _curriculum_callback(tmp_path, replace(preset("humanoid"), curriculum_floor=2, curriculum_ceiling=3))
    cb.init_callback(model)
    cb.on_rollout_end()
    assert venv.get_attr("curriculum_level") == [3, 3]  # below it: the usual rule
    for floor, ceiling in ((3, 2), (0, 6)):
        with pytest.raises(ValueError, match="curriculum_ceiling"):
            replace(cfg, curriculum_floor=floor, curriculum_ceiling=ceiling)
    with pytest.raises(ValueError, match="curriculum_threshold"):
        replace(cfg, curriculum_threshold=0.0)


def test_humanoid_preset_carries_the_allsteps_ppo_settings():
    # allsteps.md: Adam eps 1e-5, gradient-norm clip 2.0, no entropy bonus, value coefficient 1,
    # log-std -1.5, gamma 0.99, lambda 0.95, minibatch ~1024 (40 of 1000 per 40k), 10 epochs, 5 x 256.
    # (A comment once swallowed four of these and the run trained with SB3's defaults.)
    from chunkrl.experts.ppo import preset

    cfg = preset("humanoid")
    assert (cfg.adam_eps, cfg.max_grad_norm, cfg.ent_coef, cfg.vf_coef) == (1e-5, 2.0, 0.0, 1.0)
    assert (cfg.log_std_init, cfg.gamma, cfg.gae_lambda, cfg.batch_size, cfg.n_epochs) == (-1.5, 0.99, 0.95, 1000, 10)
    assert cfg.hidden == (256,) * 5 and cfg.lr_min == 3e-5 and cfg.learning_rate == 3e-4
    assert cfg.actor == "allsteps" and cfg.n_envs * cfg.n_steps == 40_000 and cfg.lr_decay_per_update == 0.99
    assert cfg.bf16_trunks and cfg.fused_adam


def test_fused_adam_takes_the_same_steps_as_the_default(tmp_path, monkeypatch):
    import copy
    import json

    import torch
    from dataclasses import replace

    from stable_baselines3 import PPO

    from chunkrl.experts.ppo import preset, train_expert

    cfg = replace(preset("pendulum"), hidden=(32, 32), total_timesteps=512, n_steps=256, checkpoint_every=512,
                  eval_episodes=1, fused_adam=True)
    import torch.optim.adam as adam_module

    calls = []
    real = adam_module._fused_adam
    monkeypatch.setattr(adam_module, "_fused_adam", lambda *a, **k: calls.append(1) or real(*a, **k))
    train_expert(cfg, tmp_path / "run", progress=False)
    assert len(calls) > 0  # the training's steps went through the fused kernel
    monkeypatch.undo()
    assert json.loads((tmp_path / "run" / "config.json").read_text())["config"]["fused_adam"] is True
    model = PPO.load(tmp_path / "run" / "model.zip", device="cpu")  # with its Adam moments
    pol, opt = model.policy, model.policy.optimizer
    params0, state0 = copy.deepcopy(pol.state_dict()), copy.deepcopy(opt.state_dict())
    g = torch.Generator().manual_seed(0)
    grads = [[torch.randn(p.shape, generator=g) for p in pol.parameters()] for _ in range(20)]
    after = {}
    for fused in (None, True):
        pol.load_state_dict(params0)
        opt.load_state_dict(copy.deepcopy(state0))  # load_state_dict aliases the moments it is given
        for group in opt.param_groups:
            group["fused"], group["lr"] = fused, 1e-3  # the run's linear schedule ended at lr 0
        for step in grads:
            for p, grad in zip(pol.parameters(), step):
                p.grad = grad.clone()
            opt.step()
        after[fused] = copy.deepcopy(pol.state_dict())
    moved = max((after[None][k] - params0[k]).abs().max() for k in params0 if params0[k].is_floating_point())
    gap = max((after[None][k] - after[True][k]).abs().max() for k in params0 if params0[k].is_floating_point())
    assert moved > 1e-3 and gap < 1e-4 * moved  # rounding apart, not a different step


@pytest.mark.filterwarnings("ignore:bf16_trunks:RuntimeWarning")  # CPUs without bf16 hardware
def test_allsteps_actor_bounds_the_mean_and_survives_save_and_load(tmp_path):
    import numpy as np
    import torch
    from dataclasses import replace

    from stable_baselines3 import PPO

    from chunkrl.experts.ppo import preset, train_expert

    cfg = replace(preset("pendulum"), hidden=(16,) * 5, actor="allsteps", total_timesteps=1024, n_steps=256,
                  checkpoint_every=512, eval_episodes=2, use_sde=False, log_std_init=-1.5, bf16_trunks=True)
    train_expert(cfg, tmp_path / "run", progress=False)
    model = PPO.load(tmp_path / "run" / "model.zip", device="cpu")
    pol = model.policy
    acts = [type(m).__name__ for m in pol.mlp_extractor.policy_net if not isinstance(m, torch.nn.Linear)]
    assert acts == ["Softsign"] * 3 + ["ReLU"] * 2
    assert {type(m).__name__ for m in pol.mlp_extractor.value_net if not isinstance(m, torch.nn.Linear)} == {"ReLU"}
    assert type(pol.action_net[-1]).__name__ == "Tanh"
    np.testing.assert_allclose(pol.log_std.detach().numpy(), -1.5, atol=0.05)  # trained 1024 steps only
    # Push the last layer far out: an unbounded mean would follow, the tanh keeps it in (-1, 1).
    with torch.no_grad():
        pol.action_net[0].weight.mul_(1e4)
        obs = torch.as_tensor(np.random.default_rng(0).normal(size=(64, 3)) * 10, dtype=torch.float32)
        mean = pol.get_distribution(obs).distribution.mean
        raw = pol.action_net[0](pol.mlp_extractor.forward_actor(pol.extract_features(obs)))
    assert raw.abs().max() > 10 and mean.abs().max() <= 1.0
    # save / load round trip gives the same actions (the class path in the checkpoint resolves)
    model.save(tmp_path / "again.zip")
    again = PPO.load(tmp_path / "again.zip", device="cpu")
    o = np.random.default_rng(1).normal(size=(5, 3)).astype(np.float32)
    np.testing.assert_array_equal(model.predict(o, deterministic=True)[0], again.predict(o, deterministic=True)[0])
    assert (tmp_path / "run" / "actor.safetensors").exists()
    # bf16_trunks=True ran in bf16 exactly where this CPU has bf16 hardware, and the log says so
    from chunkrl.experts.allsteps_policy import native_bf16

    records = [json.loads(line) for line in (tmp_path / "run" / "train_log.jsonl").read_text().splitlines()]
    assert records and all(r["bf16_trunks"] is native_bf16() for r in records)


def test_bf16_trunks_stay_close_to_float32_train_and_do_not_depend_on_the_batch():
    import torch

    from chunkrl.experts.allsteps_policy import AllstepsExtractor

    torch.manual_seed(0)
    ex = AllstepsExtractor(60, (256,) * 5)
    x = torch.randn(1000, 60)
    ref_pi, ref_vf = ex(x)
    ex.bf16 = True
    pi, vf = ex(x)
    for out, ref in ((pi, ref_pi), (vf, ref_vf)):
        assert out.dtype == torch.float32
        assert not torch.equal(out, ref)  # the switch really changes the arithmetic ...
        assert (out - ref).abs().max() < 0.05 * ref.abs().max()  # ... by bf16's rounding only
    # PPO's ratios start at 1 only if a row's value does not depend on its batch (collection
    # runs batches of n_envs, the update shuffled minibatches).
    with torch.no_grad():
        small = torch.cat([ex.forward_actor(x[i:i + 100]) for i in range(0, 1000, 100)])
        perm = torch.randperm(1000)
        shuffled = torch.empty_like(small)
        shuffled[perm] = ex.forward_actor(x[perm])
    assert torch.equal(small, pi.detach()) and torch.equal(shuffled, pi.detach())
    (pi.sum() + vf.sum()).backward()
    grads = [p.grad for p in ex.parameters()]
    assert all(g is not None and g.dtype == torch.float32 and torch.isfinite(g).all() for g in grads)
    assert all(p.dtype == torch.float32 for p in ex.parameters())


def test_thread_chooser_times_both_settings_and_keeps_the_faster():
    from chunkrl.experts.ppo import ThreadChooser

    tc = ThreadChooser(2, explore_every=5)
    speed = {1: 3.0, 2: 1.0}  # idle machine: two threads faster
    picks = []
    for _ in range(12):
        k = tc.choose()
        picks.append(k)
        tc.record(speed[k])
    assert set(picks[:2]) == {1, 2} and picks[2:4] == [2, 2]
    assert picks.count(1) <= 4  # re-timed now and then, otherwise 2
    speed = {1: 3.0, 2: 20.0}  # another process holds a core: two threads 7x slower
    picks = []
    for _ in range(10):
        k = tc.choose()
        picks.append(k)
        tc.record(speed[k])
    # the median of the last 3 turns after two slow updates (the third pick here is the every-5th
    # re-timing of the slower setting, which is now two threads)
    assert picks[:4] == [2, 2, 2, 1]
    assert picks[4:].count(1) >= 5  # only the every-5th re-timing goes back to two
    assert ThreadChooser(1).choose() == 1


def test_thread_chooser_is_not_thrown_by_one_stalled_update():
    from chunkrl.experts.ppo import ThreadChooser

    tc = ThreadChooser(2, explore_every=20)
    speed = {1: 7.0, 2: 5.0}
    picks = []
    for step in range(12):
        k = tc.choose()
        picks.append(k)
        tc.record(64.0 if step == 4 else speed[k])  # the trainer paused for a minute in one update
    assert picks[2:] == [2] * 10  # an average would have held it on one thread after the stall


def test_thread_chooser_takes_two_threads_back_at_the_first_good_re_timing():
    from chunkrl.experts.ppo import ThreadChooser

    tc = ThreadChooser(2, explore_every=5)
    speed = {1: 3.0, 2: 20.0}  # another process holds a core
    for _ in range(12):
        tc.record(speed[tc.choose()])
    assert tc.current == 1
    speed = {1: 3.0, 2: 1.0}  # it has gone
    picks = []
    for _ in range(8):
        k = tc.choose()
        picks.append(k)
        tc.record(speed[k])
    first = picks.index(2)  # the next every-5th re-timing
    assert first < 5 and picks[first:first + 4] == [2] * 4  # kept (old times: back to 1 at once)


def test_reward_normalised_expert_gives_v_o_in_return_units(tmp_path):
    # The critic learns V / scale; load_expert must hand Eq. 5.1 the value in return units.
    from dataclasses import replace

    import numpy as np

    from chunkrl.envs import make_env
    from chunkrl.experts.expert import load_expert, load_sb3
    from chunkrl.experts.ppo import preset, train_expert

    cfg = replace(preset("pendulum"), hidden=(16, 16), total_timesteps=2048, n_steps=256, checkpoint_every=1024,
                  eval_episodes=1, normalize_reward=True)
    train_expert(cfg, tmp_path / "e", progress=False)
    scale = json.loads((tmp_path / "e" / "value_scale.json").read_text())["value_scale"]
    assert (tmp_path / "e" / "vecnormalize.pkl").is_file() and scale > 1.0  # Pendulum returns are O(100)
    env = make_env("pendulum")
    obs = np.stack([env.reset(seed=s)[0] for s in range(4)]).astype(np.float32)
    raw = load_sb3(tmp_path / "e" / "model.zip", env).value(obs)
    np.testing.assert_allclose(load_expert(tmp_path / "e", env).value(obs), scale * raw, rtol=1e-5)
    # and the run resumes with its return statistics; extending the budget keeps the run's history
    meta = json.loads((tmp_path / "e" / "config.json").read_text())
    first = {"from_timesteps": 1024, "why": "an earlier hand-recorded change"}
    (tmp_path / "e" / "config.json").write_text(json.dumps({**meta, "changed": [first]}))
    train_expert(replace(cfg, total_timesteps=3072), tmp_path / "e", resume=True, progress=False, total_timesteps=3072)
    assert json.loads((tmp_path / "e" / "value_scale.json").read_text())["value_scale"] != scale
    after = json.loads((tmp_path / "e" / "config.json").read_text())
    assert after["config"]["total_timesteps"] == 3072 and after["kind"] == "ppo-expert"
    assert after["created"] == {"git_commit": meta["git_commit"], "written_at": meta["written_at"]}
    assert after["changed"][0] == first
    assert after["changed"][1]["from_timesteps"] == 2048 and after["changed"][1]["total_timesteps"] == [2048, 3072]


def test_ship_run_makes_a_smaller_expert_dir_that_acts_like_the_checkpoint(tmp_path):
    import numpy as np
    import pytest
    from dataclasses import replace

    from chunkrl.envs import make_env
    from chunkrl.errors import ChunkRLError
    from chunkrl.experts.expert import load_expert
    from chunkrl.experts.ppo import preset, ship_run, train_expert

    run, dest = tmp_path / "run", tmp_path / "shipped" / "expert"
    cfg = replace(preset("pendulum"), hidden=(16, 16), total_timesteps=2048, n_steps=256, eval_episodes=2)
    train_expert(cfg, run, progress=False, total_timesteps=2048)
    # An unfinished run (total raised after the fact) ships too, and says so.
    meta = json.loads((run / "config.json").read_text())
    meta["config"]["total_timesteps"] = 10_000
    (run / "config.json").write_text(json.dumps(meta))
    (dest).mkdir(parents=True)
    (dest / "stale.txt").write_text("old expert")
    ref = ship_run(run, dest, episodes=3)
    assert ref["expert"]["episodes"] == 3 and ref["reference"]["episodes"] == 3
    assert not (dest / "stale.txt").exists()  # replaced whole, not merged
    assert not list(dest.parent.glob(".expert*"))  # no temporaries left beside it
    for name in ("model.zip", "actor.safetensors", "critic.safetensors", "reference.json", "config.json"):
        assert (dest / name).is_file()
    shipped = json.loads((dest / "shipped.json").read_text())
    assert shipped["timesteps"] == 2048 and shipped["finished"] is False and shipped["train_segments_wall_s"] > 0
    assert (dest / "model.zip").stat().st_size < 0.8 * (run / "model.zip").stat().st_size  # no Adam moments
    # The training log ships gzipped and reads back as the run's own history.
    from chunkrl.evaluation.plots import read_train_log

    assert not (dest / "train_log.jsonl").exists() and (dest / "train_log.jsonl.gz").is_file()
    assert read_train_log(dest) == read_train_log(run) and len(read_train_log(run)) > 0
    from chunkrl.evaluation.plots import plot_training

    assert plot_training(dest, tmp_path / "shipped.png").stat().st_size > 0
    env = make_env("pendulum")
    a, b = load_expert(run, env), load_expert(dest, env)
    obs = np.random.default_rng(0).uniform(-1, 1, (32, env.observation_space.shape[0])).astype(np.float32)
    np.testing.assert_array_equal(a.act(obs), b.act(obs))
    np.testing.assert_array_equal(a.value(obs), b.value(obs))
    with pytest.raises(ChunkRLError, match="not a training run"):
        ship_run(tmp_path / "nothing", tmp_path / "x", episodes=1)


def test_training_log_reads_as_one_history_and_plots(tmp_path):
    import json

    from chunkrl.cli import main
    from chunkrl.evaluation.plots import curriculum_levels, plot_training, read_train_log

    run = tmp_path / "run"
    run.mkdir()
    rec = lambda t, r, **k: json.dumps({"timesteps": t, "ep_rew_mean": r, "ep_len_mean": 10.0, **k})
    # 300 is logged, the run is killed before its checkpoint at 400, resumes from 200 and logs 300 again
    lines = [rec(100, 1.0), rec(200, None), rec(300, 5.0), rec(300, 6.0), rec(400, 7.0, curriculum_level=1)]
    (run / "train_log.jsonl").write_text("\n".join(lines) + "\n")
    (run / "config.json").write_text(json.dumps({"config": {"curriculum": True}, "changed": [{"from_timesteps": 300}]}))
    hist = read_train_log(run)
    assert [r["timesteps"] for r in hist] == [100, 200, 300, 400] and hist[2]["ep_rew_mean"] == 6.0
    assert plot_training(run, tmp_path / "c.png").stat().st_size > 10_000
    assert curriculum_levels(hist) == [0, 1, 1, 1]  # the empty record marks a promotion
    ev = lambda t, *levels: json.dumps({"timesteps": t, "evals": [{"level": lv, "mean": 3.0 + lv, "stderr": 0.5}
                                                                  for lv in levels]})
    (run / "eval_log.jsonl").write_text("\n".join([ev(200, 0, 5), ev(400, 1, 5)]) + "\n")
    assert plot_training(run, tmp_path / "d.png").stat().st_size > 10_000  # with the progress evaluations
    assert main(["plot", "--training", str(tmp_path), "--out", str(tmp_path / "x.png")]) == 2  # not a run


def test_runs_compare_with_their_gait(tmp_path):
    import json

    from chunkrl.cli import main
    from chunkrl.evaluation.plots import gait_points, plot_runs

    rec = lambda t, r: json.dumps({"timesteps": t, "ep_rew_mean": r, "ep_len_mean": 10.0, "stones_mean": r / 10})
    runs = []
    for name, feet in (("gallop", {"right": 9, "left": 0, "both": 1}), ("walk", {"right": 5, "left": 4, "both": 0})):
        run = tmp_path / name
        run.mkdir()
        (run / "train_log.jsonl").write_text("\n".join(rec(t, t / 10) for t in (100, 200, 300)) + "\n")
        alt = {"pairs": 8, "alternating": 0 if name == "gallop" else 7, "rate": None}
        ev = [{"level": 0, "mean": 1.0, "stderr": 0.1, "arrivals_by_foot": feet, "foot_alternation": alt},
              {"level": 5, "mean": 1.0, "stderr": 0.1}]  # an evaluation from before the foot counts
        (run / "eval_log.jsonl").write_text(json.dumps({"timesteps": 200, "evals": ev}) + "\n")
        runs.append(run)
    assert gait_points(runs[1]) == [(200, 0, {"right": 5, "left": 4, "both": 0, "pairs": 8, "alternating": 7})]
    assert gait_points(runs[0])[0][2]["alternating"] == 0
    assert plot_runs(runs, tmp_path / "runs.png").stat().st_size > 10_000
    assert main(["plot", "--training", *map(str, runs), "--out", str(tmp_path / "cli.png")]) == 0
    assert (tmp_path / "cli.png").stat().st_size > 10_000
    assert main(["plot", "--training", str(runs[0]), str(tmp_path), "--out", str(tmp_path / "x.png")]) == 2  # not a run
    assert not (tmp_path / "x.png").exists()


def test_target_kl_stops_an_updates_epochs_early(tmp_path):
    import csv
    from dataclasses import replace

    from chunkrl.experts.ppo import preset, train_expert

    def updates(target_kl, name):
        cfg = replace(preset("pendulum"), hidden=(16, 16), total_timesteps=2048, n_steps=256, eval_episodes=1,
                      n_epochs=5, target_kl=target_kl)
        train_expert(cfg, tmp_path / name, progress=False)
        rows = list(csv.DictReader(open(tmp_path / name / "sb3_log" / "segment-0" / "progress.csv")))
        return int(float([r for r in rows if r.get("train/n_updates")][0]["train/n_updates"]))

    assert updates(None, "all") == 5  # the first PPO update (4 envs x 256 steps): 5 epochs
    assert updates(1e-9, "early") == 1  # the first minibatch after a step is over the KL: one epoch


def test_a_resumed_run_takes_changed_settings_from_its_config(tmp_path):
    """record_change + --resume: the checkpoint's saved target_kl / ent_coef give way to the config's."""
    import csv
    import json
    from dataclasses import replace

    from chunkrl.experts.ppo import preset, read_run_config, train_expert
    from chunkrl.rundir import record_change

    run = tmp_path / "run"
    cfg = replace(preset("pendulum"), hidden=(16, 16), total_timesteps=2048, n_steps=256, eval_episodes=1, n_epochs=5)
    train_expert(cfg, run, progress=False)
    record_change(run, replace(read_run_config(run), target_kl=1e-9, ent_coef=0.01), 2048, target_kl=1e-9)
    train_expert(cfg, run, resume=True, progress=False, total_timesteps=4096)
    assert json.loads((run / "config.json").read_text())["config"]["ent_coef"] == 0.01
    rows = [r for r in csv.DictReader(open(run / "sb3_log" / "segment-1" / "progress.csv")) if r.get("train/n_updates")]
    assert int(float(rows[0]["train/n_updates"])) == 2 * 5 + 1  # one early-stopped epoch after the resume, not 5


def test_a_resume_may_change_the_epochs_per_update(tmp_path):
    """--n-epochs on --resume: recorded as a change, and the resumed updates run that many epochs
    (the checkpoint's saved n_epochs gives way), counted by SB3's n_updates."""
    import csv
    import json
    from dataclasses import replace

    from chunkrl.experts.ppo import preset, read_run_config, train_expert

    run = tmp_path / "run"
    cfg = replace(preset("pendulum"), hidden=(16, 16), total_timesteps=2048, n_steps=256, eval_episodes=1, n_epochs=5)
    train_expert(cfg, run, progress=False)  # 4 envs x 256 steps: 2 updates x 5 epochs
    train_expert(cfg, run, resume=True, progress=False, total_timesteps=4096, n_epochs=2)  # 2 more updates
    changed = json.loads((run / "config.json").read_text())["changed"]
    assert changed[-1]["n_epochs"] == [5, 2] and changed[-1]["from_timesteps"] == 2048
    assert read_run_config(run).n_epochs == 2
    rows = [r for r in csv.DictReader(open(run / "sb3_log" / "segment-1" / "progress.csv")) if r.get("train/n_updates")]
    # SB3 logs an update's numbers at the next roll-out's end: the first resumed update's, 2 epochs (not 5)
    assert [int(float(r["train/n_updates"])) for r in rows] == [2 * 5 + 2]


def test_a_resume_may_change_the_discount(tmp_path, monkeypatch):
    """--gamma and --gae-lambda on --resume: recorded as changes, and every roll-out after the
    resume uses them: gamma both in GAE (the rollout buffer) and in PPO's bootstrap of truncated
    episodes, lambda in GAE (the checkpoint's saved values give way in each place)."""
    import json
    from dataclasses import replace

    from stable_baselines3 import PPO

    from chunkrl.experts.ppo import preset, read_run_config, train_expert

    seen = []
    collect = PPO.collect_rollouts

    def spy(self, *args, **kwargs):
        seen.append((self.gamma, self.rollout_buffer.gamma, self.gae_lambda, self.rollout_buffer.gae_lambda))
        return collect(self, *args, **kwargs)

    monkeypatch.setattr(PPO, "collect_rollouts", spy)
    run = tmp_path / "run"
    cfg = replace(preset("pendulum"), hidden=(16, 16), total_timesteps=2048, n_steps=256, eval_episodes=1, n_epochs=1)
    assert cfg.gamma == 0.9
    train_expert(cfg, run, progress=False)  # 4 envs x 256 steps: 2 roll-outs
    train_expert(cfg, run, resume=True, progress=False, total_timesteps=4096, gamma=0.97, gae_lambda=0.98)
    assert seen == [(0.9, 0.9, 0.95, 0.95)] * 2 + [(0.97, 0.97, 0.98, 0.98)] * 2
    changed = json.loads((run / "config.json").read_text())["changed"]
    assert changed[-1]["gamma"] == [0.9, 0.97] and changed[-1]["gae_lambda"] == [0.95, 0.98]
    assert changed[-1]["from_timesteps"] == 2048
    assert (read_run_config(run).gamma, read_run_config(run).gae_lambda) == (0.97, 0.98)


def test_progress_evaluations_are_logged_on_schedule_and_switched_on_by_a_resume(tmp_path):
    """eval_log.jsonl: deterministic episodes every progress_eval_every steps, the same numbers
    as evaluating that policy's checkpoint afterwards (fixed seeds); a resume may switch it on."""
    import json
    import shutil
    from dataclasses import replace

    import numpy as np
    from stable_baselines3 import PPO

    from chunkrl.envs import make_env
    from chunkrl.evaluation.evaluate import run_episodes
    from chunkrl.experts.ppo import PROGRESS_EVAL_SEED, preset, read_run_config, train_expert
    from chunkrl.runtime.executors import SingleStepExecutor

    run = tmp_path / "run"
    cfg = replace(preset("pendulum"), hidden=(16, 16), total_timesteps=2048, n_steps=256, eval_episodes=1,
                  checkpoint_every=1024, progress_eval_episodes=2)
    assert cfg.progress_eval_every == 0 and preset("humanoid").progress_eval_every == 2_000_000
    train_expert(cfg, run, progress=False)
    assert not (run / "eval_log.jsonl").exists()  # off by default
    shutil.copy(run / "model.zip", tmp_path / "at2048.zip")
    train_expert(cfg, run, resume=True, progress=False, total_timesteps=2048 + 4 * 1024, progress_eval_every=2048,
                 ent_coef=0.01)
    log = [json.loads(x) for x in (run / "eval_log.jsonl").read_text().splitlines()]
    # 4 envs x 256 steps per roll-out: at the first roll-out's end (none logged yet), then every 2048 steps
    assert [r["timesteps"] for r in log] == [3072, 5120]
    e = log[0]["evals"][0]
    assert e["level"] is None and e["episodes"] == 2 and "fall_rate" not in e
    # the first evaluation ran before the resumed run's first update: the policy of the 2048 checkpoint
    model = PPO.load(tmp_path / "at2048.zip", device="cpu")
    again = run_episodes(make_env("pendulum"), SingleStepExecutor(lambda o: model.predict(o, deterministic=True)[0]),
                         2, PROGRESS_EVAL_SEED).summary()
    assert again["mean"] == e["mean"] and np.isfinite(e["mean"])
    assert log[1]["evals"][0]["mean"] != e["mean"]  # a later policy
    changed = json.loads((run / "config.json").read_text())["changed"]
    assert changed[-1]["progress_eval_every"] == [0, 2048] and changed[-1]["from_timesteps"] == 2048
    assert changed[-1]["ent_coef"] == [0.0, 0.01] and read_run_config(run).ent_coef == 0.01


def test_adaptive_sampling_moves_the_stones_to_the_cells_the_policy_is_learning(tmp_path):
    """The curriculum callback with adaptive_sampling: the env's arrival / fall counts per
    (yaw, pitch) cell -> the sampler -> the cells new layouts are drawn from; resumable."""
    from collections import deque
    from dataclasses import replace
    from types import SimpleNamespace

    import numpy as np
    import pytest

    from chunkrl.envs.humanoid_stones.stones import GRID, N_FLAT
    from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv
    from chunkrl.experts.ppo import _curriculum_callback, preset

    with pytest.raises(ValueError):
        replace(preset("pendulum"), adaptive_sampling=True)  # no curriculum to go with
    for bad in (dict(gamma=0.0), dict(gae_lambda=1.5), dict(adaptive_target=1.0), dict(progress_eval_episodes=0),
                dict(ent_coef=-0.1)):
        with pytest.raises(ValueError):
            replace(preset("humanoid"), **bad)
    cfg = replace(preset("humanoid"), adaptive_sampling=True)
    venv = HumanoidStonesVecEnv(2, threads=1, curriculum_level=0)
    venv.reset()
    model = SimpleNamespace(ep_info_buffer=deque(maxlen=100), num_timesteps=0, get_env=lambda: venv, logger=None)
    cb = _curriculum_callback(tmp_path, cfg)
    cb.init_callback(model)
    cb.on_training_start(locals(), globals())
    assert np.allclose(venv.task.cell_probs, 1 / GRID ** 2)  # nothing seen yet: uniform over the full grid
    easy, hard, mid = 5 * GRID + 5, 5 * GRID + 0, 5 * GRID + 8  # (yaw, pitch) bins; pitch bin 0 = -40 deg
    venv.task.cell_reached[[easy, mid]] = [200, 85]
    venv.task.cell_failed[[hard, mid]] = [200, 15]
    cb.on_rollout_end()
    p = venv.task.cell_probs.ravel()
    assert p[mid] > p[easy] > p[hard]  # 0.85 success is where the samples go; 0.0 success almost never
    best = 201 / 202  # the preset scores each cell over the best cell's success (the easy one here)
    assert p[mid] / p[easy] == pytest.approx(np.exp(10 * (abs(1 - 0.85) - abs(86 / 102 / best - 0.85))))
    venv.reset()  # layouts from the new distribution: the cells' shares follow p
    cells = venv.task.cell[:, N_FLAT:].ravel()
    assert np.all(cells >= 0) and (cells == mid).mean() > 0.1  # p[mid] ~ 0.2 (uniform: 0.008)
    saved = json.loads((tmp_path / "curriculum.json").read_text())["adaptive"]
    cb2 = _curriculum_callback(tmp_path, cfg)  # a resumed run starts from the saved counts
    assert np.array_equal(cb2.sampler.probs(), cb.sampler.probs()) and len(saved["reached"]) == GRID ** 2
    from chunkrl.evaluation.plots import plot_stone_cells
    from chunkrl.rundir import write_config
    write_config(tmp_path, cfg, kind="ppo-expert")
    assert plot_stone_cells(tmp_path, tmp_path / "cells.png").stat().st_size > 10_000


def test_adaptive_sampler_normalised_score_aims_at_the_frontier_below_the_best_cell():
    """Every cell below the 0.85 target (a noisy training policy): scored as is, the easiest
    cells draw the most stones; relative to the best cell (ALLSTEPS: V / max |V|), the cell
    at 85 % of the best does."""
    import numpy as np

    from chunkrl.envs.humanoid_stones.curriculum import AdaptiveSampler, AdaptiveSamplingConfig
    from chunkrl.envs.humanoid_stones.stones import GRID

    def sampler(normalise):
        s = AdaptiveSampler(AdaptiveSamplingConfig(normalise=normalise))
        s.reached[:], s.failed[:] = 798.0, 199.0  # success (798 + 1) / (997 + 2) = 0.80
        s.reached[7], s.failed[7] = 678.0, 321.0  # 0.68 = 0.85 x 0.80: the frontier
        return s

    plain, relative = sampler(False).probs().ravel(), sampler(True).probs().ravel()
    assert plain[7] < plain[0] and np.argmax(plain) != 7
    assert np.argmax(relative) == 7 and relative[7] > 3 * relative[0]
    np.testing.assert_allclose(sampler(True).score().max(), 1.0)
    assert plain.shape == (GRID * GRID,) and np.isclose(relative.sum(), 1.0)


def test_bf16_trunks_fall_back_to_float32_where_the_cpu_lacks_bf16(monkeypatch):
    # Emulated bf16 made both trunks 14.6x slower on an AVX2-only CPU: the setting must then
    # give float32 and say so, and keep bf16 where the hardware has it.
    from dataclasses import replace

    from chunkrl.experts import allsteps_policy
    from chunkrl.experts.ppo import bf16_trunks, preset

    cfg = preset("humanoid")
    monkeypatch.setattr(allsteps_policy, "native_bf16", lambda: False)
    with pytest.warns(RuntimeWarning, match="no bfloat16 hardware"):
        assert bf16_trunks(cfg) is False
    monkeypatch.setattr(allsteps_policy, "native_bf16", lambda: True)
    assert bf16_trunks(cfg) is True
    assert bf16_trunks(replace(cfg, bf16_trunks=False)) is False


def test_native_bf16_needs_the_cpus_bf16_instructions_not_only_onednns_word(tmp_path):
    # oneDNN says bf16 is supported on any AVX-512 CPU and then emulates it: on an AVX-512 Xeon
    # without AVX512-BF16 that made the update 2.5x slower (allsteps_policy.native_bf16). Only
    # the CPU's flags decide against it; with them, oneDNN still has the last word.
    import torch

    from chunkrl.experts.allsteps_policy import cpu_flags, cpuinfo_field, native_bf16

    xeon = "fpu sse2 avx avx2 fma avx512f avx512dq avx512cd avx512bw avx512vl"
    info = tmp_path / "cpuinfo"
    info.write_text(f"processor\t: 0\nmodel name\t: Xeon\nflags\t\t: {xeon}\n\nprocessor\t: 1\nflags\t\t: fpu\n")
    assert cpu_flags(info) == frozenset(xeon.split())
    assert cpuinfo_field("model name", info) == "Xeon" and cpuinfo_field("bogomips", info) is None
    assert cpu_flags(tmp_path / "absent") is None
    assert cpu_flags(tmp_path) is None  # a directory: unreadable as a file
    assert native_bf16(frozenset(xeon.split())) is False
    assert native_bf16(frozenset()) is False
    onednn = bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())
    assert native_bf16(frozenset(xeon.split()) | {"avx512_bf16"}) is onednn
    assert native_bf16(frozenset({"amx_bf16", "amx_tile"})) is onednn
    here = cpu_flags()
    assert native_bf16() is (bool(here and here & {"avx512_bf16", "amx_bf16"}) and onednn)


def test_a_resume_may_aim_adaptive_sampling_at_the_hardest_cells(monkeypatch, tmp_path):
    """--adaptive-target / --adaptive-sharpness / --no-adaptive-normalise reach train_expert as
    resume overrides, and such a sampler (target ~0, success scored as is) draws the cell passed
    least the most, in proportion exp(-sharpness x success)."""
    from dataclasses import replace

    import numpy as np

    from chunkrl.cli import main
    from chunkrl.envs.humanoid_stones.curriculum import AdaptiveSampler
    from chunkrl.experts import ppo

    got = {}

    class Called(Exception):
        pass

    def fake(cfg, out, resume=False, progress=True, total_timesteps=None, **overrides):
        got.update(resume=resume, **{k: v for k, v in overrides.items() if v is not None})
        raise Called

    monkeypatch.setattr(ppo, "train_expert", fake)
    with pytest.raises(Called):
        main(["train-expert", "--task", "humanoid", "--out", str(tmp_path / "run"), "--resume", "--no-progress",
              "--no-adaptive-normalise", "--adaptive-target", "0.05", "--adaptive-sharpness", "2"])
    assert got == dict(resume=True, adaptive_normalise=False, adaptive_target=0.05, adaptive_sharpness=2.0)
    assert {"adaptive_normalise", "adaptive_target", "adaptive_sharpness"} <= set(ppo.RESUME_OVERRIDES)
    cfg = replace(ppo.preset("humanoid"), adaptive_sampling=True, adaptive_normalise=False, adaptive_target=0.05,
                  adaptive_sharpness=2.0)
    s = AdaptiveSampler(cfg.sampling_config())
    s.reached[:], s.failed[:] = 799.0, 199.0  # passed (799 + 1) / (998 + 2) = 0.80
    s.reached[7], s.failed[7] = 149.0, 849.0  # 0.15: a big step up
    p = s.probs().ravel()
    assert np.argmax(p) == 7 and p[7] / p[0] == pytest.approx(np.exp(2.0 * (0.80 - 0.15)))


def test_a_resume_may_widen_the_observation_to_the_stone_behind(train_expert_overrides, tmp_path):
    """--observe-behind on --resume of a 60-value run: the checkpoint's input layers get zero
    columns (actions and values unchanged whatever the 5 new values), the run goes on observing
    65 values with the 65-value mirror maps, the change is recorded, and it cannot be undone."""
    from dataclasses import replace

    import numpy as np
    import torch
    from stable_baselines3 import PPO

    from chunkrl.cli import main
    from chunkrl.envs.humanoid_stones.task import OBS_DIM, OBS_DIM_BEHIND
    from chunkrl.errors import ChunkRLError
    from chunkrl.experts import ppo

    run = tmp_path / "run"
    cfg = replace(ppo.preset("humanoid"), hidden=(16,) * 5, n_envs=2, n_steps=64, batch_size=64, n_epochs=1,
                  total_timesteps=128, checkpoint_every=128, eval_episodes=1, progress_eval_every=0, bf16_trunks=False,
                  mirror_coef=4.0)
    ppo.train_expert(cfg, run, progress=False)
    before = PPO.load(run / "model.zip", device="cpu")
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(8, OBS_DIM)).astype(np.float32)
    wide = np.concatenate([obs, rng.normal(size=(8, 5)).astype(np.float32)], axis=1)
    copy = tmp_path / "copy.zip"
    copy.write_bytes((run / "model.zip").read_bytes())
    from chunkrl.envs.humanoid_stones.env import HumanoidStonesEnv

    ppo.widen_observation(copy, HumanoidStonesEnv(observe_behind=True).observation_space)
    widened = PPO.load(copy, device="cpu")
    assert widened.observation_space.shape == (OBS_DIM_BEHIND,)
    np.testing.assert_allclose(widened.predict(wide, deterministic=True)[0], before.predict(obs, deterministic=True)[0],
                               atol=1e-6)
    with torch.no_grad():
        np.testing.assert_allclose(widened.policy.predict_values(torch.as_tensor(wide)).numpy(),
                                   before.policy.predict_values(torch.as_tensor(obs)).numpy(), rtol=1e-5, atol=1e-5)
    with pytest.raises(ChunkRLError, match="cannot widen"):
        ppo.widen_observation(copy, HumanoidStonesEnv().observation_space)

    ppo.train_expert(cfg, run, resume=True, progress=False, total_timesteps=256, observe_behind=True)
    assert ppo.read_run_config(run).observe_behind
    assert json.loads((run / "config.json").read_text())["changed"][-1]["observe_behind"] == [False, True]
    after = PPO.load(run / "model.zip", device="cpu")
    assert after.observation_space.shape == (OBS_DIM_BEHIND,) and after.num_timesteps == 256
    first = after.policy.mlp_extractor.policy_net[0].weight.detach()
    assert first.shape[1] == OBS_DIM_BEHIND and first[:, OBS_DIM:].abs().max() > 0  # the new inputs learnt
    ref = json.loads((run / "reference.json").read_text())  # evaluated on the 65-value env
    assert ref["expert"]["episodes"] == 1
    with pytest.raises(ChunkRLError, match="cannot stop observing"):
        ppo.train_expert(cfg, run, resume=True, progress=False, total_timesteps=384, observe_behind=False)
    with pytest.raises(ValueError, match="humanoid setting"):
        replace(ppo.preset("pendulum"), observe_behind=True)
    # `chunkrl evaluate --policy` builds the env the policy observes (65 values)
    assert main(["evaluate", "--task", "humanoid", "--policy", str(run / "model.zip"), "--level", "5",
                 "--episodes", "1", "--out", str(tmp_path / "eval")]) == 0
    assert json.loads((tmp_path / "eval" / "eval.json").read_text())["episodes"] == 1
    # ... and so for the expert it falls back to without --policy (--expert here, else the shipped one)
    assert main(["evaluate", "--task", "humanoid", "--expert", str(run / "model.zip"), "--level", "5",
                 "--episodes", "1", "--out", str(tmp_path / "eval-expert")]) == 0

    got = train_expert_overrides(["train-expert", "--task", "humanoid", "--out", str(run), "--resume",
                                  "--observe-behind"])
    assert got.get("observe_behind") is True and "observe_behind" in ppo.RESUME_OVERRIDES


def test_a_resume_may_raise_the_learning_rate_floor(tmp_path):
    """--lr-min / --learning-rate on --resume: recorded as a change, and the resumed updates step Adam
    at the config's rate, not at the schedule pickled in the checkpoint (SB3 logs each update's lr)."""
    import csv
    import json
    from dataclasses import replace

    from chunkrl.errors import ChunkRLError
    from chunkrl.experts.ppo import preset, read_run_config, train_expert

    run = tmp_path / "run"
    cfg = replace(preset("pendulum"), hidden=(16, 16), total_timesteps=2048, n_steps=256, eval_episodes=1,
                  n_epochs=2, lr_decay=False, lr_decay_per_update=0.5, learning_rate=1e-3, lr_min=1e-4)
    train_expert(cfg, run, progress=False)  # 2 updates: 1e-3, then 5e-4
    train_expert(cfg, run, resume=True, progress=False, total_timesteps=4096, lr_min=4e-4)  # 2.5e-4 -> floor 4e-4
    assert json.loads((run / "config.json").read_text())["changed"][-1]["lr_min"] == [1e-4, 4e-4]
    assert read_run_config(run).lr_min == 4e-4
    rates = [float(r["train/learning_rate"]) for r in csv.DictReader(open(run / "sb3_log" / "segment-1" /
                                                                        "progress.csv"))
             if r.get("train/learning_rate")]
    # SB3 logs an update's numbers at the next roll-out's end: segment 1 has the second update's 5e-4
    # and the first resumed update's 4e-4 (without the override: the pickled schedule's 3.5e-4)
    assert rates[-1] == pytest.approx(4e-4), rates
    with pytest.raises(ChunkRLError, match="lr_min"):
        train_expert(cfg, run, resume=True, progress=False, total_timesteps=6144, lr_min=2e-3)


def test_a_resume_may_reset_the_action_std_once(tmp_path):
    """--reset-action-std on --resume: recorded, the resumed policy acts with that std in every
    dimension (one update at a tiny learning rate moves it by < 1e-6), a new run refuses it, and a
    later resume does not reset it again (the saved setting is not a change)."""
    import json
    import zipfile
    from dataclasses import replace

    import numpy as np
    import torch

    from chunkrl.errors import ChunkRLError
    from chunkrl.experts.ppo import preset, train_expert

    def stds(run):
        with zipfile.ZipFile(run / "model.zip") as z:
            return torch.load(z.open("policy.pth"), map_location="cpu")["log_std"].exp()

    run = tmp_path / "run"
    cfg = replace(preset("pendulum"), hidden=(16, 16), total_timesteps=1024, n_steps=256, eval_episodes=1,
                  n_epochs=1, use_sde=False, log_std_init=-1.0, lr_decay=False, learning_rate=1e-9)
    with pytest.raises(ChunkRLError, match="resumed run"):
        train_expert(cfg, run, progress=False, action_std_reset=0.5)
    assert not run.exists()
    train_expert(cfg, run, progress=False)
    assert torch.allclose(stds(run), torch.tensor(np.exp(-1.0), dtype=torch.float32), atol=1e-5)
    train_expert(cfg, run, resume=True, progress=False, total_timesteps=2048, action_std_reset=0.5)
    assert json.loads((run / "config.json").read_text())["changed"][-1]["action_std_reset"] == [None, 0.5]
    assert torch.allclose(stds(run), torch.tensor(0.5), atol=1e-5)
    train_expert(cfg, run, resume=True, progress=False, total_timesteps=3072)
    assert "action_std_reset" not in json.loads((run / "config.json").read_text())["changed"][-1]


def test_climb_mix_draws_a_share_of_steeper_steps_up_at_the_training_level(tmp_path):
    """climb_mix 0.2 at level 3: the curriculum callback sets the (yaw, pitch) cells so that ~20 %
    of the drawn stones are the steps up of pitch bins 9-10 (+32, +40 deg; beyond level 3's
    +24), the rest level 3's own (no steeper downs, yaw within the level); the climbs are higher
    than any level-3 step; a step up to level 4 keeps only bin 10; level 5 is its own mix."""
    from collections import deque
    from dataclasses import replace
    from types import SimpleNamespace

    import numpy as np
    import pytest

    from chunkrl.envs.humanoid_stones.curriculum import climb_mix_probs
    from chunkrl.envs.humanoid_stones.stones import GRID, N_FLAT, make_layout
    from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv
    from chunkrl.experts.ppo import _curriculum_callback, preset

    for bad in (dict(climb_mix=1.0), dict(climb_mix=-0.1), dict(climb_mix=0.1, adaptive_sampling=True)):
        with pytest.raises(ValueError, match="climb_mix"):
            replace(preset("humanoid"), **bad)
    with pytest.raises(ValueError, match="climb_mix"):
        replace(preset("pendulum"), climb_mix=0.1)
    uniform = np.full((GRID, GRID), 1 / GRID ** 2)
    with pytest.warns(RuntimeWarning, match="no effect at level 5"):
        assert np.allclose(climb_mix_probs(5, 0.3), uniform)  # nothing steeper than level 5
    assert np.isclose(climb_mix_probs(2, 0.3).sum(), 1.0)
    frontier = climb_mix_probs(3, 0.3, reach=1).sum(0)  # pitch marginal: bin 9 only beyond level 3
    assert frontier[9] == pytest.approx(0.3) and frontier[10] == 0 and np.allclose(frontier[2:9], 0.1)
    assert np.allclose(climb_mix_probs(3, 0.3, reach=5), climb_mix_probs(3, 0.3))
    with pytest.raises(ValueError, match="climb_reach"):
        replace(preset("humanoid"), climb_reach=-1)

    for bad in (dict(tilt_level=6), dict(tilt_level=-1), dict(tilt_level=3, curriculum=False, curriculum_floor=0)):
        with pytest.raises(ValueError, match="tilt_level"):
            replace(preset("humanoid"), **bad)
    with pytest.raises(ValueError, match="tilt_level"):
        replace(preset("pendulum"), tilt_level=3)
    cfg = replace(preset("humanoid"), climb_mix=0.2, curriculum_threshold=1000.0)
    venv = HumanoidStonesVecEnv(40, threads=1, curriculum_level=3)
    model = SimpleNamespace(ep_info_buffer=deque(maxlen=100), num_timesteps=0, get_env=lambda: venv, logger=None)
    cb = _curriculum_callback(tmp_path, cfg)
    cb.init_callback(model)
    cb.on_training_start(locals(), globals())
    venv.reset()
    cells = venv.task.cell[:, N_FLAT:].ravel()
    yaw, pitch = cells // GRID, cells % GRID
    assert yaw.min() >= 2 and yaw.max() <= 8 and pitch.min() >= 2  # level 3's yaw, no steeper downs
    steep = pitch >= 9
    assert 0.15 < steep.mean() < 0.25 and (pitch == 9).any() and (pitch == 10).any()
    rng = np.random.default_rng(0)
    plain = max(np.diff(make_layout(3, rng).top[:, 2]).max() for _ in range(20))  # level 3's highest step up
    rise = np.diff(venv.task.top[:, N_FLAT - 1:, 2], axis=1).ravel()  # stone k's height over k - 1
    assert rise[steep].min() > plain + 0.02  # > 0.665 sin 32 deg against <= 0.785 sin 24 deg

    model.ep_info_buffer.extend([{"r": 1500.0, "l": 10, "stones_reached": 6}] * 30)
    cb.on_rollout_end()  # the curriculum steps up: the mix follows the level
    assert venv.get_attr("curriculum_level")[0] == 4
    assert np.allclose(venv.task.cell_probs, climb_mix_probs(4, 0.2))
    assert venv.task.cell_probs[:, 10].sum() == pytest.approx(0.2) and venv.task.cell_probs[:, 9].sum() > 0.07


@pytest.mark.parametrize("change", [{"climb_mix": 0.5}, {"adaptive_sampling": True}])
def test_a_climb_mix_or_adaptive_run_logs_the_passes_and_falls_per_pitch_bin(tmp_path, change):
    """--climb-mix or --adaptive-sampling on --resume: recorded as a change; each train_log row
    after it carries the env's cumulative passed / failed stones per pitch bin (11 each), none
    before it (session 46: an adaptive fork resumed with --climb-mix 0 logged none). (A 16-unit
    policy never leaves the flat start, so the counts themselves are not checked here.)"""
    from dataclasses import replace

    from chunkrl.experts.ppo import preset, read_run_config, train_expert

    run = tmp_path / "run"
    cfg = replace(preset("humanoid"), hidden=(16,) * 5, n_envs=2, n_steps=64, batch_size=64, n_epochs=1,
                  total_timesteps=128, checkpoint_every=128, eval_episodes=1, progress_eval_every=0,
                  bf16_trunks=False, curriculum_floor=3, adaptive_sampling=False)
    train_expert(cfg, run, progress=False)
    train_expert(cfg, run, resume=True, progress=False, total_timesteps=384, **change)
    (key, value), = change.items()
    assert getattr(read_run_config(run), key) == value
    assert json.loads((run / "config.json").read_text())["changed"][-1][key] == [getattr(cfg, key), value]
    rows = [json.loads(x) for x in (run / "train_log.jsonl").read_text().splitlines()]
    assert "pitch_passed" not in rows[0] and all(len(r["pitch_passed"]) == 11 == len(r["pitch_failed"]) for r in rows[1:])


def test_a_resume_may_switch_alarm_ends_on_and_off_and_the_log_counts_them(tmp_path):
    """--alarm-end on --resume: recorded as a change, the run trains with the callback, and each roll-out's record
    counts the layouts ended at an alarm (a random 16-wide net reaches few stones: the count is only read back)."""
    from dataclasses import replace

    import argparse

    from chunkrl.cli import _number_or_off
    from chunkrl.experts.ppo import OFF, preset, read_run_config, train_expert

    run = tmp_path / "run"
    cfg = replace(preset("humanoid"), hidden=(16,) * 5, n_envs=2, n_steps=64, batch_size=64, n_epochs=1,
                  total_timesteps=128, checkpoint_every=128, eval_episodes=1, progress_eval_every=0, bf16_trunks=False)
    train_expert(cfg, run, progress=False)
    train_expert(cfg, run, resume=True, progress=False, total_timesteps=256, alarm_end=1e9, alarm_end_share=0.5)
    saved = read_run_config(run)
    assert (saved.alarm_end, saved.alarm_end_share) == (1e9, 0.5)
    change = json.loads((run / "config.json").read_text())["changed"][-1]
    assert change["alarm_end"] == [None, 1e9] and change["alarm_end_share"] == [1.0, 0.5]
    recs = [json.loads(x) for x in (run / "train_log.jsonl").read_text().splitlines()]
    assert "alarm_ends" not in recs[0]
    assert {k: type(recs[1].get(k)) for k in ("alarm_ends", "alarm_over", "alarm_to_limit", "alarm_steps_up")} \
        == dict.fromkeys(("alarm_ends", "alarm_over", "alarm_to_limit", "alarm_steps_up"), int)
    # and a later resume switches them off again (None would mean "not given"); "off" reaches it from the CLI
    train_expert(cfg, run, resume=True, progress=False, total_timesteps=384, alarm_end=OFF)
    assert read_run_config(run).alarm_end is None
    assert json.loads((run / "config.json").read_text())["changed"][-1]["alarm_end"] == [1e9, None]
    recs = [json.loads(x) for x in (run / "train_log.jsonl").read_text().splitlines()]
    assert "alarm_ends" not in recs[-1]
    assert _number_or_off("off") == OFF and _number_or_off("150") == 150.0
    with pytest.raises(argparse.ArgumentTypeError, match="a number or 'off'"):
        _number_or_off("low")
