"""ChunkPolicy: shapes, bootstrap's first action equals the expert's, frozen copy, save/load."""

import numpy as np
import pytest
import torch

from chunkrl.errors import ChunkRLError
from chunkrl.nets import mlp
from chunkrl.policies.chunk_policy import ChunkPolicy


def actor():
    torch.manual_seed(0)
    return mlp(3, [16, 8], 2)


def test_shapes_and_clipping():
    pol = ChunkPolicy(3, 2, 4, [16], [-1, -1], [1, 1])
    out = pol.predict_chunk(np.random.default_rng(0).normal(size=(5, 3)) * 100)
    assert out.shape == (5, 4, 2) and out.min() >= -1 and out.max() <= 1
    with pytest.raises(ChunkRLError):
        ChunkPolicy(3, 2, 0, [16], [-1, -1], [1, 1])


def test_bootstrap_first_action_is_the_experts_before_training():
    a = actor()
    pol = ChunkPolicy.bootstrapped(a, 5, [-10, -10], [10, 10])
    assert pol.hidden == (16, 8) and pol.H == 5
    obs = np.random.default_rng(1).normal(size=(7, 3)).astype(np.float32)
    with torch.no_grad():
        expert = a(torch.as_tensor(obs)).numpy()
    np.testing.assert_allclose(pol.predict_chunk(obs)[:, 0], expert, rtol=1e-5, atol=1e-6)


def test_frozen_copy_does_not_move_but_new_heads_do():
    a = actor()
    pol = ChunkPolicy.bootstrapped(a, 3, [-10, -10], [10, 10])
    body0 = [p.detach().clone() for p in pol.body.parameters()]
    head0 = pol.head.weight.detach().clone()
    opt = torch.optim.Adam(pol.parameters(), lr=1e-2)
    x = torch.randn(32, 3)
    for _ in range(5):
        loss = (pol(x) - 1.0).pow(2).sum()
        opt.zero_grad()
        loss.backward()
        pol.mask_frozen_grads()
        opt.step()
    for p, q in zip(pol.body.parameters(), body0):
        assert torch.equal(p, q)
    assert torch.equal(pol.head.weight[:2], head0[:2])
    assert not torch.equal(pol.head.weight[2:], head0[2:])
    pol.frozen = False
    loss = (pol(x) - 1.0).pow(2).sum()
    opt.zero_grad(); loss.backward(); pol.mask_frozen_grads(); opt.step()
    assert not torch.equal(next(pol.body.parameters()), body0[0])


def test_save_load_round_trip_and_bad_file(tmp_path):
    pol = ChunkPolicy.bootstrapped(actor(), 4, [-1, -1], [1, 1])
    pol.save(tmp_path / "policy.safetensors")
    back = ChunkPolicy.load(tmp_path)
    obs = np.ones((2, 3), np.float32)
    np.testing.assert_array_equal(back.predict_chunk(obs), pol.predict_chunk(obs))
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "policy.safetensors").write_bytes(b"\x00" * 20)
    with pytest.raises(ChunkRLError):
        ChunkPolicy.load(tmp_path / "bad")


def allsteps_like_actor():
    """The ALLSTEPS actor's shape: softsign x 2, ReLU, and a tanh-bounded mean in its own Sequential."""
    torch.manual_seed(1)
    return torch.nn.Sequential(torch.nn.Linear(3, 16), torch.nn.Softsign(), torch.nn.Linear(16, 16), torch.nn.Softsign(),
                               torch.nn.Linear(16, 8), torch.nn.ReLU(),
                               torch.nn.Sequential(torch.nn.Linear(8, 2), torch.nn.Tanh()))


def test_bootstrap_keeps_the_experts_activations_and_bounded_mean(tmp_path):
    a = allsteps_like_actor()
    with torch.no_grad():  # large head weights: an unsquashed copy would leave (-1, 1)
        a[-1][0].weight.mul_(20)
    pol = ChunkPolicy.bootstrapped(a, 4, [-1, -1], [1, 1])
    assert pol.activations == ("softsign", "softsign", "relu") and pol.squash == "tanh"
    obs = np.random.default_rng(2).normal(size=(9, 3)).astype(np.float32) * 3
    with torch.no_grad():
        expert = a(torch.as_tensor(obs)).numpy()
        raw = pol(torch.as_tensor(obs)).numpy()
    np.testing.assert_allclose(pol.predict_chunk(obs)[:, 0], expert, rtol=1e-5, atol=1e-6)
    assert np.abs(raw).max() < 1.0  # every head is squashed, the new ones too
    pol.save(tmp_path / "policy.safetensors")
    back = ChunkPolicy.load(tmp_path)
    assert back.activations == pol.activations and back.squash == "tanh"
    np.testing.assert_array_equal(back.predict_chunk(obs), pol.predict_chunk(obs))


def test_bootstrap_refuses_an_actor_it_cannot_copy():
    odd = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.LayerNorm(8), torch.nn.ReLU(), torch.nn.Linear(8, 2))
    with pytest.raises(ChunkRLError, match="LayerNorm"):
        ChunkPolicy.bootstrapped(odd, 2, [-1, -1], [1, 1])
    softplus_out = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.ReLU(), torch.nn.Linear(8, 2), torch.nn.ReLU())
    with pytest.raises(ChunkRLError, match="output"):
        ChunkPolicy.bootstrapped(softplus_out, 2, [-1, -1], [1, 1])


def test_bootstrap_from_the_shipped_humanoid_expert_acts_like_it():
    from chunkrl.experts.expert import load_expert
    from chunkrl.runtime.build import make_policy_env
    from chunkrl.shipped import shipped_expert_dir

    env = make_policy_env("humanoid", shipped_expert_dir("humanoid"))
    ex = load_expert(shipped_expert_dir("humanoid"), env)
    pol = ChunkPolicy.bootstrapped(ex.actor, 6, ex.act_low, ex.act_high)
    obs = np.stack([env.reset(seed=s)[0] for s in range(4)] + [env.step(env.action_space.sample())[0]]).astype(np.float32)
    np.testing.assert_allclose(pol.predict_chunk(obs)[:, 0], ex.act(obs), atol=1e-5)
