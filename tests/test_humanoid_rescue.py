"""The climb rescue pieces (envs/humanoid_stones/rescue.py) and the actor distillation (experts/rescue_distil.py)."""

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO

from chunkrl.envs.humanoid_stones.landing import BIG_STEP_DZ
from chunkrl.envs.humanoid_stones.mirror import humanoid_mirror
from chunkrl.envs.humanoid_stones.probe import expert_batch, take_row
from chunkrl.envs.humanoid_stones.rescue import PASS_SCORE, SearchConfig, collect, replay, search
from chunkrl.envs.humanoid_stones.vec_env import HumanoidStonesVecEnv
from chunkrl.experts.rescue_distil import DistilConfig, distil, mean_action
from chunkrl.shipped import shipped_expert_dir

EXPERT = shipped_expert_dir("humanoid") / "model.zip"


class Constant:
    """A policy with SB3's predict that always answers ``value``."""

    def __init__(self, value: float, nu: int):
        self.value, self.nu = value, nu

    def predict(self, obs, deterministic=True):
        return np.full((len(obs), self.nu), self.value), None


def test_search_keeps_the_best_passes_with_the_steps_the_env_applied():
    """A climb whose goal is already reached passes on the first step in every row: the search stops
    there (enough), keeps the ``keep`` best by score, and each pass's single step holds the
    snapshot's observation and the clipped action the env was given (the mean plus the offset)."""
    env = HumanoidStonesVecEnv(2, seed=3, threads=1, curriculum_level=5)
    obs0 = env.reset()
    row = HumanoidStonesVecEnv(16, seed=4, threads=1, curriculum_level=5)
    row.reset()
    climb = {"snap": take_row(env, 0), "stone": int(env.task.target[0]) - 2}
    nu = env.action_space.shape[0]
    cfg = SearchConfig(iterations=5, horizon=30, init_std=2.0, elite=4, enough=16, keep=3)
    r = search(Constant(0.9, nu), row, climb, cfg, np.random.default_rng(0))
    assert r["passed_by_iteration"] == [16] and r["first_pass"] == 0
    assert len(r["passes"]) == 3
    scores = [p["score"] for p in r["passes"]]
    assert scores == sorted(scores, reverse=True) and min(scores) > PASS_SCORE - 50
    for p in r["passes"]:
        assert p["obs"].shape == (1, obs0.shape[1]) and p["actions"].shape == (1, nu)
        np.testing.assert_allclose(p["obs"][0], obs0[0])
        assert np.abs(p["actions"]).max() <= 1.0 and (p["actions"] == 1.0).any()  # 0.9 + N(0, 4) clipped
    with pytest.raises(ValueError, match="elite"):
        search(Constant(0.0, nu), row, climb, SearchConfig(elite=17), np.random.default_rng(0))
    for bad in ({"iterations": 0}, {"init_std": 0.0}, {"keep": 0}, {"enough": 0}):
        with pytest.raises(ValueError):
            SearchConfig(**bad)
    env.close()
    row.close()


def test_collect_and_a_deterministic_replay_agree_on_every_climb_of_the_shipped_expert():
    """collect's climbs of the shipped expert: each is more than BIG_STEP_DZ up, and replaying its
    snapshot without noise gives its outcome again (passed / fell), in a batch of another size;
    the visited steps carry the ids of the climbs their rows were in."""
    model = PPO.load(EXPERT, device="cpu")
    _, env = expert_batch(str(EXPERT), 5, 12, 999)
    visited: list = []
    climbs = collect(model, env, BIG_STEP_DZ, 500, visited)
    env.close()
    outcomes = [c["outcome"] for c in climbs]
    assert "fell" in outcomes and "passed" in outcomes, outcomes
    assert all(c["up_dz"] > BIG_STEP_DZ for c in climbs)
    assert len(visited) == 500 and visited[0][0].shape == (12, 65)
    ids = np.concatenate([v[2] for v in visited])
    assert {c["id"] for c in climbs} <= set(ids.tolist())
    _, replay_env = expert_batch(str(EXPERT), 5, 7, 1)
    replay_env.reset()
    passed = replay(model, replay_env, climbs, 1, 0.0, 300, np.random.default_rng(0))[:, 0]
    replay_env.close()
    assert passed.tolist() == [o == "passed" for o in outcomes]
    # lead 0: the snapshot is taken on landing on the high stone, so every fall comes after it, and the
    # snapshot's target is the stone after the high one; lead 2: two stones before
    for lead, target_offset in ((0, 1), (2, -1)):
        _, env = expert_batch(str(EXPERT), 5, 12, 999)
        late = collect(model, env, BIG_STEP_DZ, 500, lead=lead)
        env.close()
        assert late and all(c["fell_on_high"] for c in late if c["outcome"] == "fell") == (lead == 0)
        assert all(c["snap"][1]["target"] == c["stone"] + target_offset for c in late)
    with pytest.raises(ValueError, match="lead"):
        collect(model, env, BIG_STEP_DZ, 1, lead=-1)


def test_distil_moves_the_actor_toward_the_rescued_actions_and_leaves_the_critic():
    """distil on the shipped expert: the rescued steps' error falls, the anchor's stays small, the
    critic and the log-std do not change, the mirror doubles the rescued steps; bad input is refused."""
    model = PPO.load(EXPERT, device="cpu")
    pol = model.policy
    rng = np.random.default_rng(0)
    anchor = rng.normal(0, 0.5, (2000, 65)).astype(np.float32)
    with torch.no_grad():
        anchor_act = mean_action(pol, torch.as_tensor(anchor)).numpy()
    rescue = anchor[:100] + 0.01
    with torch.no_grad():
        rescue_act = np.clip(mean_action(pol, torch.as_tensor(rescue)).numpy() + 0.3, -1, 1)
    critic = {k: v.clone() for k, v in pol.state_dict().items() if "value" in k or k == "log_std"}
    env = HumanoidStonesVecEnv(1, threads=1, observe_behind=True)
    mirror = humanoid_mirror(env.model, observe_behind=True)
    env.close()
    out = distil(pol, rescue, rescue_act, anchor, anchor_act, DistilConfig(updates=300, lr=1e-4, batch=128), mirror)
    assert out["rescue_steps"] == 200 and out["anchor_steps"] == 2000
    assert out["before"]["anchor_mse"] < 1e-10
    assert out["after"]["rescue_mse"] < 0.5 * out["before"]["rescue_mse"]
    assert out["after"]["anchor_mse"] < 0.2 * out["before"]["rescue_mse"]
    for k, v in critic.items():
        assert torch.equal(pol.state_dict()[k], v), k
    with pytest.raises(ValueError, match="mirror"):
        distil(pol, rescue, rescue_act, anchor, anchor_act, DistilConfig(updates=1))
    with pytest.raises(ValueError, match="rows"):
        distil(pol, rescue, rescue_act[:5], anchor, anchor_act, DistilConfig(updates=1, mirror=False))
    with pytest.raises(ValueError):
        DistilConfig(lr=0.0)
