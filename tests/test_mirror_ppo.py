"""MirrorPPO: SB3's update when the mirror weight is 0; a more symmetric policy when it is not."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO

from chunkrl.envs.mirror import task_mirror
from chunkrl.experts.mirror_ppo import MirrorPPO


def _make(cls, **kw):
    return cls("MlpPolicy", gym.make("Pendulum-v1"), n_steps=256, batch_size=64, n_epochs=3, seed=0, device="cpu",
               policy_kwargs=dict(net_arch=[32, 32]), **kw)


def test_zero_weight_is_sb3_ppo():
    torch.set_num_threads(1)
    ref = _make(PPO)  # each made and trained in turn: seeding at construction sets the global RNGs
    ref.learn(512)
    ours = _make(MirrorPPO)
    ours.learn(512)
    for (name, p), q in zip(ref.policy.state_dict().items(), ours.policy.state_dict().values()):
        assert torch.equal(p, q), name
    assert ref._n_updates == ours._n_updates == 6


def test_mirror_loss_makes_the_policy_symmetric():
    """Also with the loss on a quarter of each minibatch (mirror_fraction): a different update
    (it is applied), and still a symmetric policy."""
    torch.set_num_threads(1)
    states = torch.as_tensor(np.random.default_rng(0).uniform(-1, 1, (512, 3)), dtype=torch.float32)
    states[:, :2] /= states[:, :2].norm(dim=1, keepdim=True)  # on the circle, as Pendulum's (cos, sin)
    losses, params = {}, {}
    for coef, fraction in ((0.0, 1.0), (10.0, 1.0), (10.0, 0.25)):
        model = _make(MirrorPPO)
        model.mirror, model.mirror_coef = task_mirror("pendulum"), coef  # theta -> -theta
        model.mirror_fraction = fraction
        model.learn(1024)
        with torch.no_grad():
            losses[coef, fraction] = model.mirror_loss(states).item()
        params[coef, fraction] = torch.cat([p.flatten() for p in model.policy.parameters()])
    assert losses[10.0, 1.0] < 0.2 * losses[0.0, 1.0], losses
    assert losses[10.0, 0.25] < 0.2 * losses[0.0, 1.0], losses
    assert not torch.equal(params[10.0, 1.0], params[10.0, 0.25])


def test_weight_without_maps_is_an_error():
    model = _make(MirrorPPO)
    model.mirror_coef = 1.0
    with pytest.raises(RuntimeError, match="mirror maps"):
        model.learn(256)


def test_train_expert_with_a_mirror_weight_resumes_and_loads_as_ppo(tmp_path, monkeypatch):
    """A run with mirror_coef: logged mirror loss; a resume may change the weight (recorded);
    its checkpoint loads with plain PPO (evaluate, ship) and acts the same."""
    import csv
    import json
    from dataclasses import replace

    from chunkrl.errors import ChunkRLError
    from chunkrl.experts.ppo import preset, read_run_config, train_expert

    run = tmp_path / "run"
    cfg = replace(preset("pendulum"), hidden=(16, 16), total_timesteps=2048, n_steps=256, eval_episodes=1,
                  use_sde=False, mirror_coef=4.0)
    train_expert(cfg, run, progress=False)
    rows = [r for r in csv.DictReader(open(run / "sb3_log" / "segment-0" / "progress.csv")) if r.get("train/n_updates")]
    assert float(rows[0]["train/mirror_loss"]) > 0
    rows_seen = []  # the rows each minibatch's mirror loss saw, in the resumed run
    loss = MirrorPPO.mirror_loss
    monkeypatch.setattr(MirrorPPO, "mirror_loss",
                        lambda self, obs, mu=None: rows_seen.append(len(obs)) or loss(self, obs, mu))
    train_expert(cfg, run, resume=True, progress=False, total_timesteps=3072, mirror_coef=1.0, mirror_fraction=0.5)
    assert rows_seen and set(rows_seen) == {cfg.batch_size // 2}
    assert (read_run_config(run).mirror_coef, read_run_config(run).mirror_fraction) == (1.0, 0.5)
    changed = json.loads((run / "config.json").read_text())["changed"][-1]
    assert changed["mirror_coef"] == [4.0, 1.0] and changed["mirror_fraction"] == [1.0, 0.5]
    obs = np.zeros((1, 3), np.float32)
    assert np.array_equal(PPO.load(run / "model.zip", device="cpu").predict(obs, deterministic=True)[0],
                          MirrorPPO.load(run / "model.zip", device="cpu").predict(obs, deterministic=True)[0])
    with pytest.raises(ValueError, match="use_sde"):  # the loss is on a plain Gaussian's mean
        replace(preset("pendulum"), mirror_coef=1.0)
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match="mirror_fraction"):
            replace(cfg, mirror_fraction=bad)
    with pytest.raises(ValueError, match="mirror_coef"):  # PointMass has no mirror maps
        replace(preset("pointmass"), mirror_coef=1.0)
    with pytest.raises(ChunkRLError, match="mirror_coef"):  # as the CLI passes it: one line, no run dir
        train_expert(preset("pointmass"), tmp_path / "pm", progress=False, mirror_coef=1.0)
    assert not (tmp_path / "pm").exists()


@pytest.mark.parametrize("actor", ["mlp", "allsteps"])
def test_evaluate_with_mean_is_sb3s_evaluation_plus_the_mean(actor):
    from chunkrl.experts.allsteps_policy import AllstepsPolicy

    policy = "MlpPolicy" if actor == "mlp" else AllstepsPolicy
    model = MirrorPPO(policy, gym.make("Pendulum-v1"), n_steps=64, batch_size=64, seed=0, device="cpu",
                      policy_kwargs=dict(net_arch=dict(pi=[16, 16], vf=[16, 16])))
    obs = torch.randn(32, 3)
    actions = torch.rand(32, 1) * 4 - 2
    v, lp, ent = model.policy.evaluate_actions(obs, actions)
    v2, lp2, ent2, mu = model.evaluate_with_mean(obs, actions)
    assert torch.equal(v, v2) and torch.equal(lp, lp2) and torch.equal(ent, ent2)
    assert torch.equal(mu, model.mean_actions(obs))
    model.mirror = task_mirror("pendulum")
    assert torch.allclose(model.mirror_loss(obs, mu), model.mirror_loss(obs))
