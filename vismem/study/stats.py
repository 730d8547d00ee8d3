"""Paired ratios between methods over a batch of tasks, and the percentile bootstrap of
their median (experiment A's study: ``make compare`` and ``vismem report --study``).

A paired ratio compares two methods task by task (the same scene, path and start), so that
the spread between tasks — some tasks are twice as long as others — does not enter the
comparison; only tasks on which both runs converged (and both values are finite and the
reference is positive) are paired.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: bootstrap resamples and confidence level of the study
N_BOOT = 4000
LEVEL = 0.95


@dataclass(frozen=True)
class Estimate:
    """A median with its bootstrap confidence interval, over ``n`` values."""

    median: float
    lo: float
    hi: float
    n: int

    def finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.median, self.lo, self.hi))

    def below(self, x: float) -> bool:
        """The whole interval lies below ``x``."""
        return self.finite() and self.hi < x


NAN_ESTIMATE = Estimate(math.nan, math.nan, math.nan, 0)


def format_ci(e: Estimate, nd: int = 3) -> str:
    """``median [lo, hi]`` with ``nd`` decimals, or "–" when the estimate is not finite."""
    if not e.finite():
        return "–"
    return f"{e.median:.{nd}f} [{e.lo:.{nd}f}, {e.hi:.{nd}f}]"


def paired_ratios(values: np.ndarray, reference: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """``values / reference`` on the tasks where ``ok`` (both converged) and both are finite
    with a positive reference; the other tasks are left out."""
    a, b = np.asarray(values, float), np.asarray(reference, float)
    keep = np.asarray(ok, bool) & np.isfinite(a) & np.isfinite(b) & (b > 0)
    return a[keep] / b[keep]


def bootstrap_medians(x: np.ndarray, n_boot: int = N_BOOT, seed: int = 0) -> np.ndarray:
    """Medians of ``n_boot`` resamples of ``x`` drawn with replacement (seeded)."""
    x = np.asarray(x, float)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(x), size=(n_boot, len(x)))
    return np.median(x[idx], axis=1)


def median_ci(x: np.ndarray, level: float = LEVEL, n_boot: int = N_BOOT, seed: int = 0) -> Estimate:
    """Median of ``x`` and its percentile-bootstrap interval at ``level`` (NaN when empty)."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if not len(x):
        return NAN_ESTIMATE
    m = bootstrap_medians(x, n_boot, seed)
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(m, [a, 1.0 - a])
    return Estimate(float(np.median(x)), float(lo), float(hi), len(x))
