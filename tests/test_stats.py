"""Return statistics, normalisation, the early-stop rule and the over-seeds summary (evaluation/stats.py)."""

import numpy as np
import pytest

from chunkrl.evaluation.stats import ReturnStats, matches_expert, normalise


def test_over_runs_groups_rows_and_takes_the_spread_between_runs():
    from chunkrl.evaluation.stats import over_runs
    rows = [{"H": 4, "x": 0.2}, {"H": 8, "x": 0.5}, {"H": 4, "x": 0.4}, {"H": 4, "x": None}, {"H": 4, "x": 0.9}]
    (k4, rs4, s4), (k8, rs8, s8) = over_runs(rows, ("H",), value="x")
    assert k4 == (4,) and len(rs4) == 4 and s4["runs"] == 4
    assert s4["mean"] == pytest.approx(0.5)  # (0.2 + 0.4 + 0.9) / 3: a missing value is a run, not a value
    assert s4["seed_stderr"] == pytest.approx(np.std([0.2, 0.4, 0.9], ddof=1) / np.sqrt(3))
    assert k8 == (8,) and s8 == {"runs": 1, "mean": 0.5, "seed_stderr": None}



def test_return_stats_normalise_and_the_early_stop_rule():
    s = ReturnStats.of([1.0, 2.0, 3.0, 6.0])
    assert s.mean == 3.0 and s.episodes == 4
    assert s.std == pytest.approx(np.std([1, 2, 3, 6], ddof=1)) and s.stderr == pytest.approx(s.std / 2)
    assert s.percentiles["50"] == 2.5
    assert normalise(-36.4, -36.4, 595.0) == 0.0 and normalise(595.0, -36.4, 595.0) == 1.0
    expert = ReturnStats.of([10.0, 12.0, 14.0])  # mean 12, s.e. 1.155
    assert matches_expert(ReturnStats.of([12.0, 12.5, 13.0]), expert)  # >= mean, s.e. 0.29 <= 1.155
    assert not matches_expert(ReturnStats.of([11.0, 11.9, 12.2]), expert)  # mean below the expert's
    assert not matches_expert(ReturnStats.of([0.0, 13.0, 30.0]), expert)  # mean 14.3 but s.e. 8.7 too wide


def test_paired_difference_takes_the_standard_error_of_the_episode_differences():
    from chunkrl.evaluation.stats import PairedDifference
    before, after = [10.0, 20.0, 30.0, 40.0], [12.0, 21.0, 33.0, 44.0]  # differences 2, 1, 3, 4
    p = PairedDifference.of(before, after)
    assert p.episodes == 4 and p.before_mean == 25.0 and p.after_mean == 27.5 and p.diff_mean == 2.5
    assert p.diff_stderr == pytest.approx(np.std([2, 1, 3, 4], ddof=1) / 2)  # 0.645, not the unpaired 6.7
    assert p.correlation == pytest.approx(np.corrcoef(before, after)[0, 1]) and p.after_better_fraction == 1.0
    assert p.unpaired_diff_stderr == pytest.approx(np.hypot(p.before_stderr, p.after_stderr))
    assert p.before_stderr == pytest.approx(np.std(before, ddof=1) / 2)
    assert PairedDifference.of([1.0, 2.0], [2.0, 1.0]).after_better_fraction == 0.5
    with pytest.raises(ValueError):
        PairedDifference.of([1.0, 2.0, 3.0], [1.0, 2.0])  # not the same episodes
