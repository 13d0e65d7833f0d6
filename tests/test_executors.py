"""Executors count queries, chunk actions and control rate exactly."""

import numpy as np
import pytest

from chunkrl.envs import make_env
from chunkrl.evaluation.evaluate import run_episodes
from chunkrl.runtime.executors import ActionRepeatExecutor, FixedChunkExecutor, SingleStepExecutor


def chunk_fn(H):
    return lambda obs: np.tile(np.arange(H, dtype=np.float32)[None, :, None] * 0.1, (len(obs), 1, 1))


def test_fixed_chunk_runs_open_loop_and_counts():
    ex = FixedChunkExecutor(chunk_fn(4))
    acts = [ex.act(np.zeros(3)) for _ in range(10)]
    assert [float(a[0]) for a in acts] == pytest.approx([0, .1, .2, .3, 0, .1, .2, .3, 0, .1])
    assert ex.stats.queries == 3 and ex.stats.actions == 10 and ex.stats.chunk_usage == 1.0


def test_receding_horizon_runs_first_k():
    ex = FixedChunkExecutor(chunk_fn(4), n_action_steps=2)
    acts = [float(ex.act(np.zeros(3))[0]) for _ in range(6)]
    assert acts == pytest.approx([0, .1, 0, .1, 0, .1]) and ex.stats.queries == 3


def test_repeat_and_single():
    calls = []
    fn = lambda o: (calls.append(1), np.full((len(o), 1), len(calls), np.float32))[1]
    ex = ActionRepeatExecutor(fn, 3)
    assert [float(ex.act(np.zeros(3))[0]) for _ in range(7)] == [1, 1, 1, 2, 2, 2, 3]
    s = SingleStepExecutor(lambda o: np.zeros((len(o), 1), np.float32))
    for _ in range(5):
        s.act(np.zeros(3))
    assert s.stats.queries == 5 and s.stats.chunk_usage == 0.0


def test_control_hz_in_eval_summary():
    env = make_env("pendulum")
    res = run_episodes(env, FixedChunkExecutor(chunk_fn(5)), 2, seed=0).summary()
    assert res["queries"] == 80 and res["control_hz"] == pytest.approx(4.0) and res["mean_length"] == 200
