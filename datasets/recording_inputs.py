"""What a rerun recording shows, as plain data: the column names of its frames, the colours
its known trajectories, sources and bounds get, `RecordingInputs`, the rule by which a view at a
rate keeps samples, and `RecordingSummary` (what writing one gave).

`datasets/rerun_recording.py` turns these into an .rrd; `estimators/analysis/recording.py` fills
them from a log and the estimators' results. No rerun here (docs/VIEWER.md, "Code").
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from amr_tool.datasets.recording_geometry import PlainBody
from amr_tool.datasets.robot import Robot, Wheel

TRAJECTORY_COLUMNS = ("t_ns", "x_m", "y_m", "yaw_rad")
COM_COLUMNS = ("t_ns", "x_m", "y_m")
COV_COLUMNS = ("cov_xx_m2", "cov_xy_m2", "cov_yy_m2")
TRAJECTORY_COLORS: dict[str, tuple[int, int, int]] = {
    "reference": (150, 150, 150),
    "truth": (40, 180, 60),
    "ekf": (40, 110, 230),
    "smoother": (150, 60, 200),
    "dead_reckoning": (240, 140, 20),
}
SOURCE_COLORS: dict[str, tuple[int, int, int]] = {
    "measured": (40, 180, 60),
    "truth": (40, 180, 60),
    "thesis": (230, 70, 50),
    "exact": (40, 110, 230),
}
BOUND_COLOR = (160, 160, 160)
PALETTE = (
    (230, 70, 50),
    (40, 110, 230),
    (40, 180, 60),
    (240, 140, 20),
    (150, 60, 200),
    (20, 170, 170),
    (200, 60, 150),
    (120, 120, 40),
)
BOUND_SUFFIXES = ("_lower", "_upper", "_bound", "_lo", "_hi")


def named_color(
    name: str, table: Mapping[str, tuple[int, int, int]], index: int
) -> tuple[int, int, int]:
    """`table`'s colour of `name`, else the palette's `index`-th (cycling)."""
    return table.get(name, PALETTE[index % len(PALETTE)])


def caster_column(wheel: Wheel) -> str:
    """Column of a caster's swivel angle in `caster_angles` frames (rad)."""
    return f"{wheel.label}_rad"


def drive_column(wheel: Wheel) -> str:
    """Column of a drive wheel's spin angle in `wheel_angles` (rad, positive rolls forward)."""
    return f"{wheel.label}_rad"


def load_column(wheel: Wheel) -> str:
    """Column of a wheel's vertical load in `wheel_loads_n` (N, positive pushes up)."""
    return f"{wheel.label}_n"


def dissipative_columns(wheel: Wheel) -> tuple[str, str]:
    """Columns of a wheel's dissipative force in `dissipative_n` (N, base_link x and y)."""
    return f"{wheel.label}_x_n", f"{wheel.label}_y_n"


@dataclass(frozen=True, slots=True, kw_only=True)
class RecordingInputs:
    """Everything a recording shows, as plain data. Every DataFrame has an int64 `t_ns`.

    robot : the six-mount robot drawn (wheels, casters, support polygon, true CoM); or body :
        a plain body for a robot without that description (its solids and two wheels, no
        support view). Exactly one of the two.
    trajectories : name -> t_ns, x_m, y_m, yaw_rad (base_link in map). Known names get fixed
        colours: reference, truth, ekf, smoother, dead_reckoning.
    pose_source : trajectory that moves the 3D robot; None picks truth, then ekf, then the first.
    wheel_angles : t_ns, right_drive_rad, left_drive_rad (see `drive_column`).
    caster_angles : source ("measured", "thesis", "exact", ...) -> t_ns + `caster_column`s.
    caster_source : source that swivels the 3D casters; None picks measured, then exact, then the
        first.
    com_estimate : t_ns, x_m, y_m (base_link, plane), optionally cov_xx_m2, cov_xy_m2, cov_yy_m2
        (then drawn with its `com_confidence` ellipse over time).
    com_final_m, com_final_cov_m2 : one final estimate (x, y) and its covariance (xx, xy, yy),
        drawn static with its ellipse.
    com_true_m : true CoM (x, y) in base_link; None derives it from `robot` (its payload).
    wheel_loads_n : t_ns + `load_column`s.  dissipative_n : t_ns + `dissipative_columns`.
    series : panel path ("ekf/nees_nis"; the first part names the tab) -> t_ns + one column per
        series. Columns ending in _lower, _upper, _bound, _lo or _hi are drawn grey (bounds). A
        path nested under another ("ekf/error_x/smoother") joins that panel with its own stamps.
    t0_ns : origin of the `time` timeline; None takes the earliest t_ns of all inputs.
    scene_rate_hz : rate of everything drawn in the 3D and support views (poses, wheel and caster
        angles, force arrows, the CoM estimate and its ellipse): the first sample in each
        1/rate interval of the timeline is kept. None keeps every sample.
    plot_rate_hz : the same for every plot (`plots/**`): 100 Hz keeps every sample of a 100 Hz
        sensor and halves the 200-300 Hz EKF series. None keeps every sample.
    """

    robot: Robot | None = None
    body: PlainBody | None = None
    trajectories: Mapping[str, pd.DataFrame] = field(default_factory=dict)
    pose_source: str | None = None
    wheel_angles: pd.DataFrame | None = None
    caster_angles: Mapping[str, pd.DataFrame] = field(default_factory=dict)
    caster_source: str | None = None
    com_estimate: pd.DataFrame | None = None
    com_final_m: tuple[float, float] | None = None
    com_final_cov_m2: tuple[float, float, float] | None = None
    com_true_m: tuple[float, float] | None = None
    wheel_loads_n: pd.DataFrame | None = None
    dissipative_n: pd.DataFrame | None = None
    series: Mapping[str, pd.DataFrame] = field(default_factory=dict)
    t0_ns: int | None = None
    com_confidence: float = 0.95
    load_arrow_m_per_n: float = 2e-3
    dissipative_arrow_m_per_n: float = 2e-2
    max_strip_points: int = 20_000
    scene_rate_hz: float | None = 30.0
    plot_rate_hz: float | None = 100.0

    def __post_init__(self) -> None:
        if (self.robot is None) == (self.body is None):
            raise ValueError("a recording draws either a six-mount robot or a plain body: give one")
        for name, df in self.trajectories.items():
            _require(df, TRAJECTORY_COLUMNS, f"trajectories[{name!r}]")
        if self.pose_source is not None and self.pose_source not in self.trajectories:
            raise ValueError(f"pose_source {self.pose_source!r} is not one of the trajectories")
        if self.wheel_angles is not None:
            _require(self.wheel_angles, ("t_ns",), "wheel_angles")
        for name, df in self.caster_angles.items():
            _require(df, ("t_ns",), f"caster_angles[{name!r}]")
        if self.caster_source is not None and self.caster_source not in self.caster_angles:
            raise ValueError(f"caster_source {self.caster_source!r} is not in caster_angles")
        if self.com_estimate is not None:
            _require(self.com_estimate, COM_COLUMNS, "com_estimate")
        for df, what in (
            (self.wheel_loads_n, "wheel_loads_n"),
            (self.dissipative_n, "dissipative_n"),
        ):
            if df is not None:
                _require(df, ("t_ns",), what)
        for panel, df in self.series.items():
            _require(df, ("t_ns",), f"series[{panel!r}]")
            if not panel or panel.startswith("/") or panel.endswith("/"):
                raise ValueError(f"series panel {panel!r} must be a path like 'ekf/nees_nis'")
        if not 0.0 < self.com_confidence < 1.0:
            raise ValueError("com_confidence must be in (0, 1)")
        for rate, what in (
            (self.scene_rate_hz, "scene_rate_hz"),
            (self.plot_rate_hz, "plot_rate_hz"),
        ):
            if rate is not None and not rate > 0.0:
                raise ValueError(f"{what} must be positive or None")

    @property
    def chosen_pose_source(self) -> str | None:
        return _choose(self.pose_source, self.trajectories, ("truth", "ekf"))

    @property
    def chosen_caster_source(self) -> str | None:
        return _choose(self.caster_source, self.caster_angles, ("measured", "truth", "exact"))

    def earliest_ns(self) -> int | None:
        frames = [
            *self.trajectories.values(),
            *self.caster_angles.values(),
            *self.series.values(),
            *(
                f
                for f in (
                    self.wheel_angles,
                    self.com_estimate,
                    self.wheel_loads_n,
                    self.dissipative_n,
                )
                if f is not None
            ),
        ]
        starts = [int(f["t_ns"].min()) for f in frames if len(f) > 0]
        return min(starts) if starts else None


@dataclass(frozen=True, slots=True, kw_only=True)
class RecordingSummary:
    """What `write_recording` wrote.

    entities : every entity path logged, sorted.  panels : the time-series panels.
    values_logged : number of values sent over time (a coordinate counts one, a force arrow one).
    export_s : wall time of the export.  t0_ns : origin of the `time` timeline.
    dropped : entity -> rows left out because a pose, angle or CoM was not finite (scalar
        series keep their NaNs: the plots show gaps).
    """

    path: Path
    application_id: str
    recording_id: str
    entities: tuple[str, ...]
    panels: tuple[str, ...]
    values_logged: int
    export_s: float
    t0_ns: int
    dropped: Mapping[str, int] = field(default_factory=dict)

    @property
    def values_per_s(self) -> float:
        return self.values_logged / self.export_s if self.export_s > 0 else float("inf")


def rows_at_rate(
    t_ns: np.ndarray, t0_ns: int, rate_hz: float | None, ok: np.ndarray | None = None
) -> np.ndarray:
    """Indices of the rows of `t_ns` (where `ok`) a view at `rate_hz` keeps: the first in each
    1/rate interval of the timeline, intervals counted from `t0_ns` (docs/VIEWER.md, "Rates").
    Every row (where `ok`) if `rate_hz` is None."""
    idx = np.arange(len(t_ns)) if ok is None else np.flatnonzero(ok)
    if rate_hz is None or idx.size == 0:
        return idx
    period_ns = max(1, round(1e9 / rate_hz))
    bucket = (np.asarray(t_ns, dtype=np.int64)[idx] - t0_ns) // period_ns
    if np.all(bucket[1:] >= bucket[:-1]):  # sorted stamps: where the interval changes
        first = np.r_[True, bucket[1:] != bucket[:-1]]
        return idx[first]
    _, first_idx = np.unique(bucket, return_index=True)
    return idx[np.sort(first_idx)]


def _require(df: pd.DataFrame, columns: tuple[str, ...], what: str) -> None:
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise ValueError(f"{what} lacks columns {missing} (it has {list(df.columns)})")


def _choose(
    explicit: str | None, options: Mapping[str, object], prefer: tuple[str, ...]
) -> str | None:
    if explicit is not None:
        return explicit
    for name in prefer:
        if name in options:
            return name
    return next(iter(options), None)
