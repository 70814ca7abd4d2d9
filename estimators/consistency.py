"""Chi-square consistency statistics (NEES, NIS) and their bounds."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True, slots=True, kw_only=True)
class ChiSquareStat:
    """Consistency of a chi-square distributed statistic with `dof` degrees of freedom.

    mean and its two-sided 95 % bounds for the mean of `count` independent samples
    (chi2(count*dof)/count: valid for NIS, whose innovations are white when the filter is
    consistent; too tight for NEES, whose errors are correlated over time);
    fraction_inside: share of steps inside the per-step two-sided 95 % bounds (expect 0.95).
    """

    dof: int
    count: int
    mean: float
    mean_bounds_95: tuple[float, float]
    step_bounds_95: tuple[float, float]
    fraction_inside: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "dof": self.dof,
            "count": self.count,
            "mean": self.mean,
            "mean_bounds_95": list(self.mean_bounds_95),
            "step_bounds_95": list(self.step_bounds_95),
            "fraction_inside_step_bounds_95": self.fraction_inside,
        }


def chi2_ppf(p: float | np.ndarray, dof: float | np.ndarray) -> np.ndarray:
    """Chi-square quantile via the inverse regularised gamma function.

    The same numbers as scipy.stats.chi2.ppf, without importing scipy.stats (about 1 s).
    """
    from scipy.special import gammaincinv

    return np.asarray(2.0 * gammaincinv(np.asarray(dof, dtype=float) / 2.0, p))


def chi_square_stat(values: np.ndarray, dof: int) -> ChiSquareStat:
    v = values[np.isfinite(values)]
    n = int(v.size)
    lo, hi = (float(b) for b in chi2_ppf(np.array([0.025, 0.975]), dof))
    if n == 0:
        return ChiSquareStat(
            dof=dof,
            count=0,
            mean=float("nan"),
            mean_bounds_95=(float("nan"), float("nan")),
            step_bounds_95=(lo, hi),
            fraction_inside=float("nan"),
        )
    mlo, mhi = (float(b) / n for b in chi2_ppf(np.array([0.025, 0.975]), n * dof))
    return ChiSquareStat(
        dof=dof,
        count=n,
        mean=float(v.mean()),
        mean_bounds_95=(mlo, mhi),
        step_bounds_95=(lo, hi),
        fraction_inside=float(((v >= lo) & (v <= hi)).mean()),
    )
