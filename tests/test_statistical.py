"""Statistical "it learns" checks with small budgets (marked slow: python -m pytest -m slow)."""

import pytest

from chunkrl.envs import make_env
from chunkrl.evaluation.stats import normalise
from chunkrl.experts.expert import load_expert
from chunkrl.learners.distill import DistillConfig, distill, evaluate_chunk_policy
from chunkrl.shipped import shipped_expert_dir, shipped_reference


@pytest.mark.slow
def test_rbcss_h4_pendulum_reaches_nine_tenths_of_the_expert():
    env = make_env("pendulum")
    expert = load_expert(shipped_expert_dir("pendulum"), env)
    cfg = DistillConfig(H=4, iterations=6, eval_episodes=10, early_stop=False)
    policy, _ = distill(cfg, expert, lambda: make_env("pendulum"))
    stats = evaluate_chunk_policy(policy, env, 50, seed=123).stats
    ref = shipped_reference("pendulum")
    norm = normalise(stats.mean, ref["reference"]["mean"], ref["expert"]["mean"])
    # Measured: 0.97-0.99 at this budget (README); 0.9 leaves room for seed noise.
    assert norm >= 0.9, (stats.mean, norm)

