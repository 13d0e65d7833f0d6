"""ONNX export and the torch-free runtime: same numbers as torch, same per-tick decisions, clear errors."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from chunkrl.cli import main
from chunkrl.deploy.export import export_bundle
from chunkrl.deploy.runtime import OnnxBundle
from chunkrl.envs import make_env
from chunkrl.errors import ChunkRLError
from chunkrl.experts.expert import load_expert
from chunkrl.policies.chunk_policy import ChunkPolicy
from chunkrl.runtime.executors import AdaptiveExecutor
from chunkrl.shipped import shipped_expert_dir
from chunkrl.value.chunked_value import ChunkedValue

H = 4


@pytest.fixture(scope="module")
def pendulum_run(tmp_path_factory):
    """A chunk policy (bootstrapped from the shipped expert, heads perturbed) and a V_c, as on disk."""
    root = tmp_path_factory.mktemp("deploy")
    env = make_env("pendulum")
    expert = load_expert(shipped_expert_dir("pendulum"), env)
    torch.manual_seed(0)
    policy = ChunkPolicy.bootstrapped(expert.actor, H, expert.act_low, expert.act_high)
    with torch.no_grad():
        policy.head.weight[expert.act_dim:].normal_(0, 0.05)
    (root / "pol").mkdir()
    policy.save(root / "pol" / "policy.safetensors")
    (root / "pol" / "config.json").write_text(json.dumps({"expert": str(shipped_expert_dir("pendulum"))}))
    # a fitted V_c (Eq. 5.1), so that adaptive decisions go both ways
    assert main(["fit-value", "--task", "pendulum", "--policy", str(root / "pol"), "--episodes", "5", "--epochs", "20",
                 "--out", str(root / "val")]) == 0
    return root, env, expert, policy, ChunkedValue.load(root / "val")


def test_bundle_networks_equal_their_torch_originals(pendulum_run, tmp_path):
    root, env, expert, policy, vc = pendulum_run
    m = export_bundle(tmp_path / "b", root / "pol", shipped_expert_dir("pendulum"), root / "val", env)
    assert set(m["files"]) == {"chunk_policy", "expert_actor", "expert_value", "chunked_value"}
    assert max(m["max_abs_diff_vs_torch"].values()) < 1e-4 and m["H"] == H and m["gamma"] == expert.gamma
    b = OnnxBundle(tmp_path / "b")
    obs = np.stack([env.reset(seed=s)[0] for s in range(20)]).astype(np.float32) * np.float32(1.5)
    np.testing.assert_allclose(b.chunk(obs), policy.predict_chunk(obs), atol=1e-5)
    np.testing.assert_allclose(b.expert_act(obs), expert.act(obs), atol=1e-5)
    np.testing.assert_allclose(b.v_o(obs), expert.value(obs), rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(b.v_c(obs), vc.value(obs), rtol=1e-5, atol=1e-3)
    assert b.chunk(obs[:1]).shape == (1, H, 1)  # any batch size


def test_the_onnx_adaptive_executor_decides_and_acts_as_the_torch_one(pendulum_run, tmp_path):
    """Tick by tick on the same observations (one trajectory, driven by the ONNX runner)."""
    root, env, expert, policy, vc = pendulum_run
    export_bundle(tmp_path / "b", root / "pol", shipped_expert_dir("pendulum"), root / "val", env)
    onnx_ex = OnnxBundle(tmp_path / "b").executor("adaptive", rho=0.3, scale="abs")
    torch_ex = AdaptiveExecutor(expert.act, expert.value, policy.predict_chunk, vc.value, 0.3, "abs")
    obs, _ = env.reset(seed=123)
    for _ in range(200):
        a = onnx_ex.act(obs)
        np.testing.assert_allclose(a, torch_ex.act(obs), atol=1e-5)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            break
    hs = [d["h"] for d in onnx_ex.stats.decisions]
    assert hs == [d["h"] for d in torch_ex.stats.decisions] and 1 in hs and H in hs  # both kinds of decision
    assert onnx_ex.stats.queries == torch_ex.stats.queries < 200


def test_the_runtime_never_imports_torch(pendulum_run, tmp_path):
    root, env, *_ = pendulum_run
    export_bundle(tmp_path / "b", root / "pol", shipped_expert_dir("pendulum"), root / "val", env)
    code = (f"import sys, numpy as np; from chunkrl.deploy.runtime import OnnxBundle; "
            f"r = OnnxBundle({str(tmp_path / 'b')!r}).executor('adaptive', rho=0.5, scale='abs'); "
            "acts = [r.act(np.array([1.0, 0.0, 0.1], np.float32)) for _ in range(8)]; "
            "assert 'torch' not in sys.modules, 'torch was imported'; print(r.stats.queries)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-500:]
    assert 1 <= int(out.stdout.strip()) <= 8


def test_humanoid_expert_architecture_exports(tmp_path):
    """Softsign trunk and tanh-bounded mean (the ALLSTEPS actor) survive the export."""
    from chunkrl.runtime.build import policy_env_kwargs

    env = make_env("humanoid", **policy_env_kwargs("humanoid", shipped_expert_dir("humanoid")))
    expert = load_expert(shipped_expert_dir("humanoid"), env)
    policy = ChunkPolicy.bootstrapped(expert.actor, 6, expert.act_low, expert.act_high)
    (tmp_path / "pol").mkdir()
    policy.save(tmp_path / "pol" / "policy.safetensors")
    m = export_bundle(tmp_path / "b", tmp_path / "pol", shipped_expert_dir("humanoid"), None, env)
    assert m["max_abs_diff_vs_torch"]["chunk_policy"] < 1e-5 and m["max_abs_diff_vs_torch"]["expert_value"] < 0.05
    b = OnnxBundle(tmp_path / "b")
    obs = np.stack([env.reset(seed=s)[0] for s in range(3)]).astype(np.float32)
    np.testing.assert_allclose(b.chunk(obs)[:, 0], expert.act(obs), atol=1e-5)
    np.testing.assert_allclose(b.v_o(obs), expert.value(obs), rtol=1e-5, atol=1e-3)


def test_bad_bundles_and_outputs_are_one_line_errors(pendulum_run, tmp_path, capsys):
    root, env, *_ = pendulum_run
    export_bundle(tmp_path / "b", root / "pol", None, None, env)  # pi^H alone
    b = OnnxBundle(tmp_path / "b")
    assert b.executor("fixed").act(np.zeros(3, np.float32)).shape == (1,)
    with pytest.raises(ChunkRLError, match="no expert_actor"):
        b.executor("adaptive", rho=0.3)
    with pytest.raises(ChunkRLError, match="not empty"):
        export_bundle(tmp_path / "b", root / "pol", None, None, env)
    (tmp_path / "b" / "chunk_policy.onnx").write_bytes(b"\x00garbage")
    with pytest.raises(ChunkRLError, match="cannot open"):
        OnnxBundle(tmp_path / "b")
    with pytest.raises(ChunkRLError, match="manifest"):
        OnnxBundle(root / "pol")
    assert main(["export", "--policy", str(tmp_path / "nope"), "--out", str(tmp_path / "c")]) == 2
    assert "not a chunk-policy directory" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()


def test_cli_export_then_evaluate_through_onnx(pendulum_run, tmp_path, capsys):
    root, *_ = pendulum_run
    assert main(["export", "--task", "pendulum", "--policy", str(root / "pol"), "--value", str(root / "val"),
                 "--out", str(tmp_path / "b")]) == 0
    assert "chunked_value" in capsys.readouterr().out
    for policy, name in ((tmp_path / "b", "onnx"), (root / "pol", "torch")):
        extra = ["--value", str(root / "val")] if name == "torch" else []
        assert main(["evaluate", "--task", "pendulum", "--policy", str(policy), "--executor", "adaptive", "--rho", "0.3",
                     "--scale", "abs", "--episodes", "2", "--out", str(tmp_path / name), *extra]) == 0
    onnx, ref = (json.loads((tmp_path / n / "eval.json").read_text()) for n in ("onnx", "torch"))
    assert onnx["runtime"] == "onnx" and onnx["queries"] == ref["queries"]
    assert onnx["mean"] == pytest.approx(ref["mean"], rel=1e-4) and "normalized_mean" in onnx


def test_a_humanoid_bundle_keeps_the_body_and_observation_its_expert_trained(tmp_path):
    """The manifest records the env settings (body, observation) the policy's run trained with, so the
    bundle alone, copied away from its run, gets that env. The expert here (an untrained PPO run
    directory) trained neither default: the v1 body and the 65-value observation."""
    from stable_baselines3 import PPO

    from chunkrl.envs.humanoid_stones.env import BODY_DEFAULT
    from chunkrl.envs.humanoid_stones.task import OBS_DIM_BEHIND
    from chunkrl.runtime.build import policy_body, policy_env_kwargs

    trained = {"body": "v1", "observe_behind": True}
    assert BODY_DEFAULT != "v1"
    env = make_env("humanoid", **trained)
    expert_dir = tmp_path / "expert"
    PPO("MlpPolicy", env, n_steps=8, policy_kwargs={"net_arch": [8]}, device="cpu", seed=0).save(expert_dir / "model.zip")
    (expert_dir / "config.json").write_text(json.dumps({"kind": "ppo-expert", "config": {
        "task": "humanoid", "hidden": [8], "total_timesteps": 8, **trained}}))
    assert policy_env_kwargs("humanoid", expert_dir) == trained
    expert = load_expert(expert_dir, env)
    assert expert.obs_dim == OBS_DIM_BEHIND
    policy = ChunkPolicy.bootstrapped(expert.actor, 3, expert.act_low, expert.act_high)
    (tmp_path / "pol").mkdir()
    policy.save(tmp_path / "pol" / "policy.safetensors")
    (tmp_path / "pol" / "config.json").write_text(json.dumps({"expert": str(expert_dir)}))
    assert main(["export", "--task", "humanoid", "--policy", str(tmp_path / "pol"), "--out", str(tmp_path / "b")]) == 0
    bundle = tmp_path / "moved"
    (tmp_path / "b").rename(bundle)  # no config.json beside it: only the manifest can tell
    assert json.loads((bundle / "manifest.json").read_text())["env_kwargs"] == trained
    assert policy_body(bundle) == "v1" and policy_env_kwargs("humanoid", bundle) == trained
