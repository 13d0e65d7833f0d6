"""Return statistics and normalisation (SPEC.md §7) and the early-stop rule (§4, thesis §6.2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ReturnStats:
    mean: float
    std: float
    stderr: float
    episodes: int
    percentiles: dict[str, float]

    @classmethod
    def of(cls, returns) -> "ReturnStats":
        r = np.asarray(returns, dtype=np.float64)
        if r.size == 0:
            raise ValueError("no returns")
        std = float(r.std(ddof=1)) if r.size > 1 else 0.0
        p = np.percentile(r, [25, 50, 75])
        return cls(float(r.mean()), std, std / np.sqrt(r.size), int(r.size),
                   {"25": float(p[0]), "50": float(p[1]), "75": float(p[2])})


def normalise(value: float, ref_return: float, expert_return: float) -> float:
    """(R - R_ref) / (R_expert - R_ref): 0 = reference policy, 1 = expert (SPEC.md §7)."""
    span = expert_return - ref_return
    if span == 0:
        raise ValueError("expert and reference returns are equal; normalisation undefined")
    return (value - ref_return) / span


def matches_expert(student: ReturnStats, expert: ReturnStats) -> bool:
    """Thesis §6.2 early stop: student mean >= expert mean with std err <= the expert's."""
    return bool(student.mean >= expert.mean and student.stderr <= expert.stderr)


def over_runs(rows: list[dict], keys: tuple[str, ...], value: str = "normalized_mean") -> list[tuple[tuple, list[dict], dict]]:
    """Group result rows by ``keys`` (first-seen order) and summarise ``value`` across each
    group's runs: -> (key values, rows, {"runs", "mean", "seed_stderr"}). The standard error is
    the spread between runs (seeds), not within one evaluation; None below two values.
    Rows whose ``value`` is None still count as runs but not in the mean."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    out = []
    for key, rs in groups.items():
        v = np.array([r[value] for r in rs if r.get(value) is not None], float)
        out.append((key, rs, {"runs": len(rs), "mean": float(v.mean()) if len(v) else None,
                              "seed_stderr": float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else None}))
    return out


@dataclass(frozen=True)
class PairedDifference:
    """after - before on the same episodes (same env seeds): the mean difference, its paired
    standard error and how much the pairing helped (the returns' correlation; the unpaired
    standard error is what independent episodes would have given)."""
    episodes: int
    before_mean: float
    after_mean: float
    before_stderr: float
    after_stderr: float
    diff_mean: float
    diff_stderr: float
    unpaired_diff_stderr: float
    correlation: float
    after_better_fraction: float

    @classmethod
    def of(cls, before, after) -> "PairedDifference":
        b, a = np.asarray(before, np.float64), np.asarray(after, np.float64)
        if b.shape != a.shape or b.ndim != 1 or b.size < 2:
            raise ValueError(f"need two equal-length 1-D return vectors of >= 2 episodes, got {b.shape} and {a.shape}")
        d = a - b
        # The pairs share each episode's stones and start, so var(a - b) = var a + var b - 2 cov,
        # below the unpaired var a + var b whenever the correlation is positive.
        n = np.sqrt(d.size)
        se_b, se_a = b.std(ddof=1) / n, a.std(ddof=1) / n
        both = se_b > 0 and se_a > 0
        return cls(int(d.size), float(b.mean()), float(a.mean()), float(se_b), float(se_a), float(d.mean()),
                   float(d.std(ddof=1) / n), float(np.hypot(se_b, se_a)),
                   float(np.corrcoef(b, a)[0, 1]) if both else float("nan"), float((d > 0).mean()))
