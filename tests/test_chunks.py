"""Hand-computed answers: contiguous-chunk filtering, the sliding window, buffer bound B, schedule."""

import numpy as np
import pytest

from chunkrl.data.chunks import ChunkBatch, ChunkBuffer, contiguous_chunks, sliding_window
from chunkrl.learners.collectors import rbcss_perturb_probability


def test_contiguous_chunk_filtering_of_a_hand_made_trajectory():
    # 8 steps; steps 3 and 4 were perturbed (non-expert). H = 2.
    obs = np.arange(8, dtype=np.float32)[:, None]
    labels = (10 + np.arange(8, dtype=np.float32))[:, None]
    is_expert = np.array([1, 1, 1, 0, 0, 1, 1, 1], bool)
    b = contiguous_chunks(obs, labels, is_expert, H=2)
    # windows starting at 0, 1 (steps 0-1, 1-2) and 5, 6 (5-6, 6-7); 2 is cut by the perturbation at 3
    assert b.obs[:, 0].tolist() == [0, 1, 5, 6]
    assert b.actions[:, :, 0].tolist() == [[10, 11], [11, 12], [15, 16], [16, 17]]
    b3 = contiguous_chunks(obs, labels, is_expert, H=3)
    assert b3.obs[:, 0].tolist() == [0, 5] and b3.actions[1, :, 0].tolist() == [15, 16, 17]
    assert len(contiguous_chunks(obs, labels, is_expert, H=4)) == 0


def test_sliding_window_eq_4_2():
    obs = np.arange(5, dtype=np.float32)[:, None]
    acts = np.stack([np.arange(5), -np.arange(5)], axis=1).astype(np.float32)  # act_dim 2
    b = sliding_window(obs, acts, H=3)
    assert len(b) == 3 and b.actions.shape == (3, 3, 2)
    np.testing.assert_array_equal(b.actions[2], [[2, -2], [3, -3], [4, -4]])
    assert len(sliding_window(obs, acts, H=6)) == 0
    assert len(sliding_window(obs, acts, H=1)) == 5


def test_chunk_batch_checks_shapes():
    with pytest.raises(ValueError):
        ChunkBatch(np.zeros((3, 2)), np.zeros((4, 2, 1)))
    with pytest.raises(ValueError):
        ChunkBatch(np.zeros((3, 2)), np.zeros((3, 2)))


def test_buffer_keeps_the_most_recent_B():
    buf = ChunkBuffer(5)
    for k in range(3):
        buf.add(ChunkBatch(np.full((3, 1), k, np.float32), np.zeros((3, 2, 1), np.float32)))
    assert len(buf) == 5 and buf.data.obs[:, 0].tolist() == [1, 1, 2, 2, 2]


def test_schedule_probability_hand_computed():
    assert rbcss_perturb_probability(1, 0.8, 4) == pytest.approx(0.2 / 4)
    assert rbcss_perturb_probability(2, 0.8, 4) == pytest.approx((1 - 0.64) / 4)
    assert rbcss_perturb_probability(100, 0.8, 5) == pytest.approx(1 / 5)
