"""Signal cleaning and interpolation shared by the estimators.

`clean_series` drops what no estimator can use (NaN rows, stamps that do not increase) and
counts it; `interp_columns` and `interp_angles` put cleaned columns on other stamps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from amr_tool.datasets.frames import wrap_rad


@dataclass(frozen=True, slots=True, kw_only=True)
class CleanSeries:
    """Samples kept after dropping NaNs and non-increasing stamps, with the counts dropped."""

    t_ns: np.ndarray
    values: np.ndarray
    dropped_nan: int = 0
    dropped_order: int = 0
    warnings: tuple[str, ...] = field(default=())


def clean_series(topic: str, t_ns: np.ndarray, values: np.ndarray) -> CleanSeries:
    """Drop rows with NaN values, then rows whose stamp does not increase; count both.

    When nothing is dropped the arrays are the inputs themselves (as int64 / float): do not
    write into them.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    vals = np.asarray(values, dtype=float)
    n_nan = n_order = 0
    # index (copy) only when something is dropped
    if not np.isfinite(vals).all():
        finite = np.isfinite(vals).reshape(vals.shape[0], -1).all(axis=1)
        t, vals = t[finite], vals[finite]
        n_nan = int((~finite).sum())
    if t.size > 1 and not (t[1:] > t[:-1]).all():
        keep = np.ones(t.size, dtype=bool)
        keep[1:] = t[1:] > np.maximum.accumulate(t)[:-1]
        t, vals = t[keep], vals[keep]
        n_order = int((~keep).sum())
    words = []
    if n_nan:
        words.append(f"{topic}: dropped {n_nan} samples with NaN")
    if n_order:
        words.append(f"{topic}: dropped {n_order} samples with non-increasing stamps")
    return CleanSeries(
        t_ns=t,
        values=vals,
        dropped_nan=n_nan,
        dropped_order=n_order,
        warnings=tuple(words),
    )


def interp_columns(t_ns: np.ndarray, src_t_ns: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Linear interpolation of (M, k) columns onto t_ns, NaN outside the source span.

    On the source's own stamps (a simulated log's topics share them) interpolation returns
    the values themselves, so they are returned as they are (as float, (M, k)): read only.
    """
    if np.array_equal(t_ns, src_t_ns):
        return np.asarray(values, dtype=float).reshape(len(src_t_ns), -1)
    x = (np.asarray(t_ns) - src_t_ns[0]).astype(float)
    xs = (src_t_ns - src_t_ns[0]).astype(float)
    cols = [
        np.interp(x, xs, values[:, j], left=np.nan, right=np.nan) for j in range(values.shape[1])
    ]
    return np.stack(cols, axis=1) if cols else np.empty((x.size, 0))


def interp_angles(t_ns: np.ndarray, src_t_ns: np.ndarray, src_rad: np.ndarray) -> np.ndarray:
    """Interpolate angles (N, k) through their unwrapped form; NaN outside the source span.

    Returns (len(t_ns), k) in [-pi, pi).
    """
    t = np.asarray(t_ns)
    out = np.empty((t.size, src_rad.shape[1]))
    same = np.array_equal(t, src_t_ns)
    x = (t - src_t_ns[0]).astype(float)
    xs = x if same else (src_t_ns - src_t_ns[0]).astype(float)
    # Column by column (np.unwrap along axis 0 works per column; so does np.interp): the same
    # values with an (N,) rather than (N, k) set of temporaries. At the source's own stamps
    # np.interp returns the knots' values, so it is skipped there.
    for j in range(src_rad.shape[1]):
        unwrapped = np.unwrap(src_rad[:, j])
        out[:, j] = unwrapped if same else np.interp(x, xs, unwrapped, left=np.nan, right=np.nan)
    return np.asarray(wrap_rad(out))
