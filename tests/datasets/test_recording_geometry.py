"""The geometry a recording draws, against closed forms: the thesis robot's contacts (Table
A.1), hand-built covariances and chi-square quantiles."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy.stats import chi2

from amr_tool.datasets.recording_geometry import (
    confidence_scale,
    covariance_ellipses,
    support_polygon_m,
    trajectory_bounds_m,
)
from amr_tool.datasets.robot import thesis_robot


def test_covariance_ellipses_recover_a_rotated_covariance() -> None:
    rng = np.random.default_rng(7)
    angle = rng.uniform(-np.pi / 2, np.pi / 2, 50)
    sigma = np.sort(rng.uniform(0.01, 0.2, (50, 2)), axis=1)[:, ::-1]
    c, s = np.cos(angle), np.sin(angle)
    # P = R diag(sigma^2) R^T, built by hand.
    xx = c**2 * sigma[:, 0] ** 2 + s**2 * sigma[:, 1] ** 2
    yy = s**2 * sigma[:, 0] ** 2 + c**2 * sigma[:, 1] ** 2
    xy = c * s * (sigma[:, 0] ** 2 - sigma[:, 1] ** 2)
    half, got = covariance_ellipses(xx, xy, yy, 2.0)
    np.testing.assert_allclose(half, 2 * sigma, rtol=1e-9)
    np.testing.assert_allclose(np.cos(2 * (got - angle)), 1.0, atol=1e-9)  # an axis has no sign
    assert confidence_scale(0.95) == pytest.approx(np.sqrt(chi2.ppf(0.95, 2)), rel=1e-12)


def test_support_polygon_is_the_hexagon_of_the_contacts() -> None:
    polygon = support_polygon_m(thesis_robot())
    assert polygon.shape == (7, 2) and np.array_equal(polygon[0], polygon[-1])
    x, y = polygon[:, 0], polygon[:, 1]
    area = 0.5 * np.sum(x[:-1] * y[1:] - x[1:] * y[:-1])  # shoelace, positive: counter-clockwise
    # Table A.1: contacts at (a - e, +-d), (-b - e, +-d), (0, +-c): two trapezoids about x = 0.
    a, b, c, d, e = 0.631, 0.562, 0.344, 0.250, 0.034
    expected = (a - e) * (c + d) + (b + e) * (c + d)
    assert area == pytest.approx(expected, rel=1e-12)


def test_trajectory_bounds_span_the_finite_points_and_the_origin() -> None:
    a = pd.DataFrame({"x_m": [1.0, 3.0, np.nan], "y_m": [2.0, 5.0, -9.0]})
    b = pd.DataFrame({"x_m": [-1.5], "y_m": [4.0]})
    low, high = trajectory_bounds_m({"a": a, "b": b, "empty": a.iloc[:0]})
    np.testing.assert_array_equal(low, [-1.5, 0.0])  # y: the origin, the NaN row left out
    np.testing.assert_array_equal(high, [3.0, 5.0])
    low, high = trajectory_bounds_m({})
    np.testing.assert_array_equal(np.r_[low, high], np.zeros(4))
