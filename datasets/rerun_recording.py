"""Analysis results as a rerun recording (.rrd): the only module that imports rerun.

An .rrd is an output format, so it lives in the data layer. It takes plain arrays and
DataFrames in `RecordingInputs` and logs them in bulk (`send_columns`, one call per entity),
with a blueprint built in code so the recording opens laid out.

Entity tree (stable; documented in docs/VIEWER.md). Every 3D space is z up, metres.

    world                               map frame (REP 105), x east, y north, z up
    world/floor                         static box whose top is z = 0
    world/trajectories/<name>           static line strip of the whole path (z = 0)
    world/poses/<name>                  arrow at the current pose (position, heading)
    world/robot                         map_from_base over time (the `pose_source` trajectory)
    world/robot/chassis, .../payload    static boxes in base_link
    world/robot/<drive>                 static: the axle centre
    world/robot/<drive>/spin            wheel angle about base_link y (tire, spoke below it)
    world/robot/<caster>                static: the swivel pivot
    world/robot/<caster>/swivel         swivel angle about z (0 = trailing; fork, wheel below)
    world/robot/loads                   arrows: vertical loads, up from the contact points
    world/robot/dissipative             arrows: dissipative forces in base_link, at the contacts
    world/robot/com/{true,estimate}     centres of mass on the floor
    support                             base_link seen from above (z up, floor at z = 0)
    support/polygon, support/contacts   convex hull of the wheel contacts (casters trailing)
    support/com/true                    true centre of mass (static)
    support/com/estimate, .../ellipse   estimate over time and its confidence ellipse
    support/com/final, .../final_ellipse  the final estimate and its confidence ellipse (static)
    plots/<tab>/<panel>                 scalar time series, one instance per column of its frame
    plots/casters/<caster>/<source>_deg swivel angles, one entity per source

One timeline, `time`: a duration, `t_ns - t0_ns`, exact to the nanosecond.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import sys
import time
import uuid
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb

from amr_tool.datasets.robot import (
    CASTERS,
    DRIVE_WHEELS,
    WHEELS,
    Robot,
    Wheel,
    com_in_base_m,
    mount_position_m,
    payload_com_m,
)

TIMELINE = "time"
DEFAULT_PORT = 9876  # the viewer's gRPC port (rerun's default)
DEFAULT_WEB_PORT = 9090  # the web viewer's HTTP port (rerun's default)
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
_PALETTE = (
    (230, 70, 50),
    (40, 110, 230),
    (40, 180, 60),
    (240, 140, 20),
    (150, 60, 200),
    (20, 170, 170),
    (200, 60, 150),
    (120, 120, 40),
)
_BOUND_SUFFIXES = ("_lower", "_upper", "_bound", "_lo", "_hi")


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

    robot: Robot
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


def write_recording(
    path: str | Path,
    inputs: RecordingInputs,
    *,
    application_id: str = "amr_tool",
    recording_id: str | None = None,
) -> RecordingSummary:
    """Write `inputs` as an .rrd with its blueprint; atomic (temporary file, then rename)."""
    start = time.perf_counter()
    path = Path(path)
    recording_id = recording_id or str(uuid.uuid4())
    t0_ns = inputs.t0_ns if inputs.t0_ns is not None else (inputs.earliest_ns() or 0)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    logger = _Logger(inputs, t0_ns, rr.RecordingStream(application_id, recording_id=recording_id))
    panels = logger.panels()
    logger.rec.save(tmp, default_blueprint=_blueprint(inputs, panels))
    try:
        logger.log_all()
        logger.rec.flush()
        logger.rec.disconnect()
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return RecordingSummary(
        path=path,
        application_id=application_id,
        recording_id=recording_id,
        entities=tuple(sorted(logger.entities)),
        panels=tuple(panels),
        values_logged=logger.values,
        export_s=time.perf_counter() - start,
        t0_ns=t0_ns,
        dropped=dict(sorted(logger.dropped.items())),
    )


def rerun_executable() -> str | None:
    """The rerun viewer binary shipped with rerun-sdk (in the `rerun_cli` package), or None.

    The binary itself, not the `rerun` console script: that wrapper runs the binary as a child,
    so stopping the wrapper would leave the viewer (and its ports) running.
    """
    override = os.environ.get("RERUN_CLI_PATH")  # the wrapper's own override
    if override:
        return override
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.submodule_search_locations:
        folder = Path(next(iter(spec.submodule_search_locations)))
        for candidate in (
            folder / "Rerun.app" / "Contents" / "MacOS" / "Rerun",
            folder / "rerun",
            folder / "rerun.exe",
        ):
            if candidate.is_file():
                return str(candidate)
    beside = shutil.which("rerun", path=str(Path(sys.executable).parent))
    return beside or shutil.which("rerun")


def viewer_command(
    path: str | Path, *, web: bool = False, port: int | None = None, web_port: int | None = None
) -> list[str]:
    """Command line that opens `path` (.rrd) in the native viewer, or serves the web viewer.

    web serves on 127.0.0.1 only: `port` is the gRPC port (default 9876), `web_port` the HTTP
    port of the page (default 9090).
    """
    exe = rerun_executable()
    if exe is None:
        raise FileNotFoundError("the rerun viewer binary (installed with rerun-sdk) is not on PATH")
    cmd = [exe, str(path)]
    if web:
        cmd += ["--web-viewer", "--bind", "127.0.0.1"]
        if web_port is not None:
            cmd += ["--web-viewer-port", str(web_port)]
    if port is not None:
        cmd += ["--port", str(port)]
    return cmd


def web_viewer_url(*, port: int | None = None, web_port: int | None = None) -> str:
    """Address of the page `viewer_command(..., web=True)` serves, with its data source."""
    grpc = f"rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{port or DEFAULT_PORT}%2Fproxy"
    return f"http://127.0.0.1:{web_port or DEFAULT_WEB_PORT}/?url={grpc}"


# --- internals ----------------------------------------------------------------------------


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


def _yaw_quat_xyzw(yaw_rad: np.ndarray) -> np.ndarray:
    half = 0.5 * np.asarray(yaw_rad, dtype=np.float64)
    zeros = np.zeros_like(half)
    return np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=1)


def _axis_quat_xyzw(angle_rad: np.ndarray, axis: int) -> np.ndarray:
    half = 0.5 * np.asarray(angle_rad, dtype=np.float64)
    q = np.zeros((half.shape[0], 4))
    q[:, axis] = np.sin(half)
    q[:, 3] = np.cos(half)
    return q


def _color(
    name: str, table: Mapping[str, tuple[int, int, int]], index: int
) -> tuple[int, int, int]:
    return table.get(name, _PALETTE[index % len(_PALETTE)])


def _convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull of (N, 2) points (Andrew's monotone chain), closed."""
    pts = sorted(map(tuple, np.asarray(points, dtype=float)))

    def half(seq: list[tuple[float, float]]) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for p in seq:
            while (
                len(out) >= 2
                and (
                    (out[-1][0] - out[-2][0]) * (p[1] - out[-2][1])
                    - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])
                )
                <= 0
            ):
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    hull = lower[:-1] + upper[:-1]
    return np.array([*hull, hull[0]])


def contact_points_m(robot: Robot) -> np.ndarray:
    """Wheel ground-contact points in base_link (x, y), casters trailing, shape (6, 2)."""
    pts = _mount_xy(robot)
    for i, wheel in enumerate(WHEELS):
        if wheel.is_caster:
            pts[i, 0] -= robot.geometry.caster_trail_m
    return pts


def _mount_xy(robot: Robot) -> np.ndarray:
    return np.stack([mount_position_m(robot, w)[:2] for w in WHEELS])


def support_polygon_m(robot: Robot) -> np.ndarray:
    """Closed convex hull of `contact_points_m`, counter-clockwise, shape (M + 1, 2)."""
    return _convex_hull(contact_points_m(robot))


def confidence_scale(confidence: float) -> float:
    """Mahalanobis radius of a 2D Gaussian's `confidence` ellipse: sqrt(-2 ln(1 - p))."""
    return float(np.sqrt(-2.0 * np.log1p(-confidence)))


def covariance_ellipses(
    cov_xx: np.ndarray, cov_xy: np.ndarray, cov_yy: np.ndarray, scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """Half axes (N, 2) and orientation angle (N,) of the ellipses x^T P^-1 x = scale^2.

    The first half axis lies along the angle, measured from x towards y.
    """
    cov = np.stack([np.stack([cov_xx, cov_xy], -1), np.stack([cov_xy, cov_yy], -1)], -2)
    eigval, eigvec = np.linalg.eigh(cov)  # ascending
    half = scale * np.sqrt(np.clip(eigval[:, ::-1], 0.0, None))
    major = eigvec[:, :, 1]
    return half, np.arctan2(major[:, 1], major[:, 0])


class _Logger:
    """Sends one `RecordingInputs` into a recording stream, counting what it sent."""

    def __init__(self, inputs: RecordingInputs, t0_ns: int, rec: rr.RecordingStream) -> None:
        self.inputs = inputs
        self.t0_ns = t0_ns
        self.rec = rec
        self.entities: set[str] = set()
        self.values = 0
        self.dropped: dict[str, int] = {}
        g = inputs.robot.geometry
        self.floor_z = -g.drive_wheel_radius_m  # the floor in base_link

    # -- primitives --
    def finite(self, entity: str, ok: np.ndarray) -> np.ndarray:
        """Keep the rows `ok`; count the others as dropped (geometry cannot show NaN)."""
        dropped = int(ok.size - ok.sum())
        if dropped:
            self.dropped[entity] = self.dropped.get(entity, 0) + dropped
        return ok

    def scene_rows(
        self, t_ns: np.ndarray, ok: np.ndarray | None = None, *, plot: bool = False
    ) -> np.ndarray:
        """Indices of the rows of `t_ns` (where `ok`) drawn in the 3D views (or, with `plot`,
        the plots): the first in each 1/rate interval of the timeline (every row if None)."""
        idx = np.arange(len(t_ns)) if ok is None else np.flatnonzero(ok)
        rate = self.inputs.plot_rate_hz if plot else self.inputs.scene_rate_hz
        if rate is None or idx.size == 0:
            return idx
        period_ns = max(1, round(1e9 / rate))
        bucket = (np.asarray(t_ns, dtype=np.int64)[idx] - self.t0_ns) // period_ns
        if np.all(bucket[1:] >= bucket[:-1]):  # sorted stamps: where the interval changes
            first = np.r_[True, bucket[1:] != bucket[:-1]]
            return idx[first]
        _, first_idx = np.unique(bucket, return_index=True)
        return idx[np.sort(first_idx)]

    def static(self, entity: str, *archetypes: rr.AsComponents) -> None:
        # Static data wins over temporal data of the same component in rerun: static styling
        # (colours, origins) is logged with `from_fields`, never the component sent over time.
        self.rec.log(entity, *archetypes, static=True)
        self.entities.add(entity)

    def columns(
        self, entity: str, t_ns: np.ndarray, columns: rr.ComponentColumnList, n_values: int
    ) -> None:
        if len(t_ns) == 0:
            return
        rel = (np.asarray(t_ns, dtype=np.int64) - self.t0_ns).astype("timedelta64[ns]")
        rr.send_columns(
            entity,
            indexes=[rr.TimeColumn(TIMELINE, duration=rel)],
            columns=columns,
            recording=self.rec,
        )
        self.entities.add(entity)
        self.values += n_values

    def scalar(
        self,
        entity: str,
        t_ns: np.ndarray,
        values: np.ndarray,
        name: str,
        color: tuple[int, int, int],
        width: float = 1.5,
    ) -> None:
        self.scalars(
            entity, t_ns, np.asarray(values, dtype=np.float64)[:, None], [name], [color], [width]
        )

    def scalars(
        self,
        entity: str,
        t_ns: np.ndarray,
        values: np.ndarray,
        names: list[str],
        colors: list[tuple[int, int, int]],
        widths: list[float] | None = None,
    ) -> None:
        """k series (N, k) on one entity: one row per stamp shared by all of them."""
        rows = self.scene_rows(t_ns, plot=True)
        t_ns, values = np.asarray(t_ns), np.asarray(values, dtype=np.float64)
        if rows.size != t_ns.shape[0]:  # rows are increasing and unique: all of them or fewer
            t_ns, values = t_ns[rows], values[rows]
        lines = rr.SeriesLines(names=names, colors=colors, widths=widths or [1.5] * len(names))
        self.static(entity, lines)
        self.columns(entity, t_ns, rr.Scalars.columns(scalars=values), values.size)

    # -- the recording --
    def panels(self) -> list[str]:
        """Time-series panels, in display order: `plots/<tab>/<panel>`."""
        i = self.inputs
        panels: list[str] = []
        if i.caster_angles:
            panels += [
                f"casters/{w.label}"
                for w in CASTERS
                if any(caster_column(w) in df for df in i.caster_angles.values())
            ]
        if i.wheel_loads_n is not None:
            panels.append("forces/vertical_loads")
        if i.dissipative_n is not None:
            panels.append("forces/dissipative")
        keys = [p if "/" in p else f"{p}/{p}" for p in i.series]
        # A panel nested under another one is drawn in that one's view.
        panels += [p for p in keys if not any(p.startswith(f"{q}/") for q in keys)]
        return panels

    def log_all(self) -> None:
        self.static("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP)
        self.static("support", rr.ViewCoordinates.RIGHT_HAND_Z_UP)
        self.log_floor()
        self.log_trajectories()
        self.log_robot()
        self.log_casters()
        self.log_forces()
        self.log_com()
        self.log_series()

    def log_floor(self) -> None:
        xy = [
            df[["x_m", "y_m"]].to_numpy(dtype=float)
            for df in self.inputs.trajectories.values()
            if len(df)
        ]
        pts = np.concatenate([*xy, np.zeros((1, 2))])
        pts = pts[np.isfinite(pts).all(axis=1)]
        lo, hi = pts.min(axis=0) - 2.0, pts.max(axis=0) + 2.0
        center = np.r_[(lo + hi) / 2, -0.005]
        size = np.r_[hi - lo, 0.01]
        self.static(
            "world/floor",
            rr.Boxes3D(centers=[center], sizes=[size], colors=[(210, 210, 205)], fill_mode="solid"),
        )

    def log_trajectories(self) -> None:
        for k, (name, df) in enumerate(self.inputs.trajectories.items()):
            xyz = df[list(TRAJECTORY_COLUMNS[1:])].to_numpy(dtype=float)
            df = df[self.finite(f"world/poses/{name}", np.isfinite(xyz).all(axis=1))]
            if len(df) == 0:
                continue
            color = _color(name, TRAJECTORY_COLORS, k)
            t = df["t_ns"].to_numpy(dtype=np.int64)
            x, y, yaw = (df[c].to_numpy(dtype=np.float64) for c in TRAJECTORY_COLUMNS[1:])
            step = max(1, -(-len(df) // self.inputs.max_strip_points))
            keep = (
                np.r_[np.arange(0, len(df), step), len(df) - 1] if step > 1 else np.arange(len(df))
            )
            strip = np.stack([x[keep], y[keep], np.full(keep.size, 0.002)], axis=1)
            self.static(
                f"world/trajectories/{name}",
                rr.LineStrips3D([strip], colors=[color], radii=[0.01]),
            )
            self.static(
                f"world/poses/{name}",
                rr.Arrows3D.from_fields(colors=[color], radii=[0.015]),
            )
            rows = self.scene_rows(t)
            t, x, y, yaw = t[rows], x[rows], y[rows], yaw[rows]
            heading = 0.3 * np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=1)
            origins = np.stack([x, y, np.full_like(x, 0.004)], axis=1)
            self.columns(
                f"world/poses/{name}",
                t,
                rr.Arrows3D.columns(origins=origins, vectors=heading),
                3 * len(t),
            )

    def log_robot(self) -> None:
        i, g = self.inputs, self.inputs.robot.geometry
        source = i.chosen_pose_source
        if source is not None:
            df = i.trajectories[source]
            xyz = df[list(TRAJECTORY_COLUMNS[1:])].to_numpy(dtype=float)
            ok = self.finite("world/robot", np.isfinite(xyz).all(axis=1))
            df = df.iloc[self.scene_rows(df["t_ns"].to_numpy(dtype=np.int64), ok)]
            x, y, yaw = (df[c].to_numpy(dtype=np.float64) for c in TRAJECTORY_COLUMNS[1:])
            translation = np.stack([x, y, np.full_like(x, g.drive_wheel_radius_m)], axis=1)
            self.columns(
                "world/robot",
                df["t_ns"].to_numpy(dtype=np.int64),
                rr.Transform3D.columns(translation=translation, quaternion=_yaw_quat_xyzw(yaw)),
                3 * len(df),
            )
        else:  # a static robot at the origin, so the scene still shows it
            self.static(
                "world/robot", rr.Transform3D(translation=[0.0, 0.0, g.drive_wheel_radius_m])
            )
        self.static(
            "world/robot/chassis",
            rr.Boxes3D(
                centers=[g.chassis_center_m],
                sizes=[g.chassis_size_m],
                colors=[(90, 100, 120)],
                fill_mode="solid",
            ),
        )
        payload, com = i.robot.payload, payload_com_m(i.robot)
        if payload is not None and com is not None:
            self.static(
                "world/robot/payload",
                rr.Boxes3D(
                    centers=[com],
                    sizes=[payload.size_m],
                    colors=[(200, 150, 60)],
                    fill_mode="solid",
                    labels=[f"{payload.mass_kg:g} kg"],
                ),
            )
        wheel_q = [_axis_quat_xyzw(np.array([np.pi / 2]), 0)[0]]  # cylinder axis z -> y
        for wheel in DRIVE_WHEELS:
            base = f"world/robot/{wheel.label}"
            self.static(base, rr.Transform3D(translation=mount_position_m(i.robot, wheel)))
            self.static(
                f"{base}/spin/tire",
                rr.Cylinders3D(
                    lengths=[g.drive_wheel_width_m],
                    radii=[g.drive_wheel_radius_m],
                    quaternions=wheel_q,
                    colors=[(40, 40, 40)],
                    fill_mode="solid",
                ),
            )
            self.static(
                f"{base}/spin/spoke",
                rr.Boxes3D(
                    centers=[[0, 0, 0.5 * g.drive_wheel_radius_m]],
                    sizes=[[0.02, 1.1 * g.drive_wheel_width_m, 0.9 * g.drive_wheel_radius_m]],
                    colors=[(230, 200, 40)],
                    fill_mode="solid",
                ),
            )
            column = drive_column(wheel)
            if i.wheel_angles is not None and column in i.wheel_angles:
                angle = i.wheel_angles[column].to_numpy(dtype=np.float64)
                t = i.wheel_angles["t_ns"].to_numpy(dtype=np.int64)
                rows = self.scene_rows(t, self.finite(f"{base}/spin", np.isfinite(angle)))
                self.columns(
                    f"{base}/spin",
                    t[rows],
                    rr.Transform3D.columns(quaternion=_axis_quat_xyzw(angle[rows], 1)),  # about y
                    rows.size,
                )

    def log_casters(self) -> None:
        i, g = self.inputs, self.inputs.robot.geometry
        source = i.chosen_caster_source
        wheel_q = [_axis_quat_xyzw(np.array([np.pi / 2]), 0)[0]]
        axle_below_pivot_m = g.caster_pivot_height_m - g.caster_wheel_radius_m
        for wheel in CASTERS:
            base = f"world/robot/{wheel.label}"
            self.static(base, rr.Transform3D(translation=mount_position_m(i.robot, wheel)))
            self.static(
                f"{base}/swivel/fork",
                rr.Boxes3D(
                    centers=[[-0.5 * g.caster_trail_m, 0, -0.5 * axle_below_pivot_m]],
                    sizes=[
                        [g.caster_trail_m + 0.02, 1.6 * g.caster_wheel_width_m, axle_below_pivot_m]
                    ],
                    colors=[(120, 120, 130)],
                ),
            )
            self.static(
                f"{base}/swivel/wheel",
                rr.Cylinders3D(
                    centers=[[-g.caster_trail_m, 0, -axle_below_pivot_m]],
                    lengths=[g.caster_wheel_width_m],
                    radii=[g.caster_wheel_radius_m],
                    quaternions=wheel_q,
                    colors=[(40, 40, 40)],
                    fill_mode="solid",
                ),
            )
            if source is not None and caster_column(wheel) in i.caster_angles[source]:
                df = i.caster_angles[source]
                angle = df[caster_column(wheel)].to_numpy(dtype=np.float64)
                t = df["t_ns"].to_numpy(dtype=np.int64)
                rows = self.scene_rows(t, self.finite(f"{base}/swivel", np.isfinite(angle)))
                self.columns(
                    f"{base}/swivel",
                    t[rows],
                    rr.Transform3D.columns(quaternion=_axis_quat_xyzw(angle[rows], 2)),  # about z
                    rows.size,
                )
            for k, (name, frame) in enumerate(i.caster_angles.items()):
                if caster_column(wheel) in frame:
                    self.scalar(
                        f"plots/casters/{wheel.label}/{name}_deg",
                        frame["t_ns"].to_numpy(dtype=np.int64),
                        np.rad2deg(frame[caster_column(wheel)].to_numpy(dtype=np.float64)),
                        f"{name} (deg)",
                        _color(name, SOURCE_COLORS, k),
                    )

    def log_forces(self) -> None:
        """One entity per kind: instance k is the k-th wheel present, in `Wheel` order."""
        i = self.inputs
        contacts = np.c_[contact_points_m(i.robot), np.full(len(WHEELS), self.floor_z)]
        loads, diss = i.wheel_loads_n, i.dissipative_n
        if loads is not None:
            present = [k for k, w in enumerate(WHEELS) if load_column(w) in loads]
            if present:
                t = loads["t_ns"].to_numpy(dtype=np.int64)
                f = loads[[load_column(WHEELS[k]) for k in present]].to_numpy(dtype=np.float64)
                vec = np.zeros((*f.shape, 3))
                vec[:, :, 2] = f * i.load_arrow_m_per_n
                self.arrows("world/robot/loads", t, vec, contacts[present], (60, 160, 230), 0.01)
                self.scalars(
                    "plots/forces/vertical_loads",
                    t,
                    f,
                    [load_column(WHEELS[k]) for k in present],
                    [_PALETTE[k % len(_PALETTE)] for k in present],
                )
        if diss is not None:
            present = [k for k, w in enumerate(WHEELS) if set(dissipative_columns(w)) <= set(diss)]
            if present:
                t = diss["t_ns"].to_numpy(dtype=np.int64)
                names = [c for k in present for c in dissipative_columns(WHEELS[k])]
                f = diss[names].to_numpy(dtype=np.float64)
                vec = np.zeros((f.shape[0], len(present), 3))
                vec[:, :, :2] = i.dissipative_arrow_m_per_n * f.reshape(f.shape[0], -1, 2)
                self.arrows(
                    "world/robot/dissipative", t, vec, contacts[present], (230, 70, 50), 0.008
                )
                colors = [_PALETTE[k % len(_PALETTE)] for k in present for _ in range(2)]
                self.scalars(
                    "plots/forces/dissipative",
                    t,
                    f,
                    names,
                    colors,
                    widths=[1.5, 0.8] * len(present),
                )

    def arrows(
        self,
        entity: str,
        t_ns: np.ndarray,
        vectors: np.ndarray,
        origins: np.ndarray,
        color: tuple[int, int, int],
        radius: float,
    ) -> None:
        """Arrows (N, k, 3) over time from k static origins, at the scene rate; counts the
        forces sent as values."""
        rows = self.scene_rows(t_ns)
        t_ns, vectors = t_ns[rows], vectors[rows]
        n, k = vectors.shape[:2]
        self.static(
            entity, rr.Arrows3D.from_fields(origins=origins, colors=[color], radii=[radius])
        )
        columns = rr.Arrows3D.columns(vectors=vectors.reshape(n * k, 3)).partition(np.full(n, k))
        self.columns(entity, t_ns, columns, n * k)

    def log_com(self) -> None:
        i = self.inputs
        polygon = support_polygon_m(i.robot)
        self.static(
            "support/polygon",
            rr.LineStrips3D(
                [np.c_[polygon, np.zeros(len(polygon))]], colors=[(90, 100, 120)], radii=[0.006]
            ),
        )
        contacts = contact_points_m(i.robot)
        self.static(
            "support/contacts",
            rr.Points3D(
                np.c_[contacts, np.zeros(len(contacts))],
                radii=[0.02],
                colors=[(40, 40, 40)],
                labels=[w.label for w in WHEELS],
            ),
        )
        true_xy = i.com_true_m if i.com_true_m is not None else tuple(com_in_base_m(i.robot)[:2])
        for entity in ("support/com/true", "world/robot/com/true"):
            z = 0.0 if entity.startswith("support") else self.floor_z + 0.003
            self.static(
                entity,
                rr.Points3D(
                    [[true_xy[0], true_xy[1], z]],
                    radii=[0.025],
                    colors=[(40, 180, 60)],
                    labels=["true CoM"],
                ),
            )
        scale = confidence_scale(i.com_confidence)
        if i.com_final_m is not None:
            fx, fy = i.com_final_m
            self.static(
                "support/com/final",
                rr.Points3D(
                    [[fx, fy, 0.002]], radii=[0.025], colors=[(230, 70, 50)], labels=["estimate"]
                ),
            )
            if i.com_final_cov_m2 is not None:
                xx, xy, yy = (np.array([v]) for v in i.com_final_cov_m2)
                half, angle = covariance_ellipses(xx, xy, yy, scale)
                self.static(
                    "support/com/final_ellipse",
                    rr.Ellipsoids3D(
                        centers=[[fx, fy, 0.0]],
                        half_sizes=[[half[0, 0], half[0, 1], 1e-4]],
                        quaternions=_yaw_quat_xyzw(angle),
                        colors=[(230, 70, 50)],
                    ),
                )
        est = i.com_estimate
        if est is None:
            return
        with_cov = all(c in est.columns for c in COV_COLUMNS)
        used = [*COM_COLUMNS[1:], *(COV_COLUMNS if with_cov else ())]
        ok = self.finite("support/com/estimate", np.isfinite(est[used].to_numpy(float)).all(1))
        est = est.iloc[self.scene_rows(est["t_ns"].to_numpy(dtype=np.int64), ok)]
        t = est["t_ns"].to_numpy(dtype=np.int64)
        x, y = est["x_m"].to_numpy(dtype=np.float64), est["y_m"].to_numpy(dtype=np.float64)
        for entity, z in (
            ("support/com/estimate", 0.001),
            ("world/robot/com/estimate", self.floor_z + 0.004),
        ):
            self.static(entity, rr.Points3D.from_fields(radii=[0.02], colors=[(40, 110, 230)]))
            self.columns(
                entity,
                t,
                rr.Points3D.columns(positions=np.stack([x, y, np.full_like(x, z)], axis=1)),
                2 * x.size,
            )
        if not with_cov:
            return
        cov_xx, cov_xy, cov_yy = (est[c].to_numpy(dtype=np.float64) for c in COV_COLUMNS)
        half, angle = covariance_ellipses(cov_xx, cov_xy, cov_yy, scale)
        self.static(
            "support/com/ellipse",
            rr.Ellipsoids3D.from_fields(colors=[(40, 110, 230)]),
        )
        self.columns(
            "support/com/ellipse",
            t,
            rr.Ellipsoids3D.columns(
                centers=np.stack([x, y, np.zeros_like(x)], axis=1),
                half_sizes=np.c_[half, np.full(len(half), 1e-4)],
                quaternions=_yaw_quat_xyzw(angle),
            ),
            5 * x.size,
        )

    def log_series(self) -> None:
        for panel, df in self.inputs.series.items():
            path = panel if "/" in panel else f"{panel}/{panel}"
            names = [c for c in df.columns if c != "t_ns"]
            if not names:
                continue
            bound = [c.endswith(_BOUND_SUFFIXES) for c in names]
            plain = np.cumsum([not b for b in bound]) - 1
            self.scalars(
                f"plots/{path}",
                df["t_ns"].to_numpy(dtype=np.int64),
                df[names].to_numpy(dtype=np.float64),
                names,
                [
                    BOUND_COLOR if b else _PALETTE[p % len(_PALETTE)]
                    for b, p in zip(bound, plain, strict=True)
                ],
                [1.0 if b else 1.5 for b in bound],
            )


def _blueprint(inputs: RecordingInputs, panels: list[str]) -> rrb.Blueprint:
    """3D scene, top-down map and support view on the left; time series tabbed by estimator."""
    xy = [
        df[["x_m", "y_m"]].to_numpy(dtype=float) for df in inputs.trajectories.values() if len(df)
    ]
    pts = np.concatenate([*xy, np.zeros((1, 2))])
    pts = pts[np.isfinite(pts).all(axis=1)]
    center = (pts.min(axis=0) + pts.max(axis=0)) / 2
    height = max(3.0, 1.2 * float(np.ptp(pts, axis=0).max()))
    scene = rrb.Spatial3DView(origin="world", name="Robot (3D)")
    top_down = rrb.Spatial3DView(
        origin="world",
        contents=["+ $origin/floor", "+ $origin/trajectories/**", "+ $origin/poses/**"],
        name="Map (top-down)",
        eye_controls=rrb.EyeControls3D(
            position=[center[0], center[1], height],
            look_target=[center[0], center[1], 0.0],
            eye_up=[0.0, 1.0, 0.0],
        ),
    )
    support = rrb.Spatial3DView(
        origin="support",
        name="Support polygon and CoM",
        eye_controls=rrb.EyeControls3D(
            position=[0.0, 0.0, 2.5], look_target=[0.0, 0.0, 0.0], eye_up=[1.0, 0.0, 0.0]
        ),
    )
    tabs: dict[str, list[rrb.TimeSeriesView]] = {}
    for panel in panels:
        tab, _, rest = panel.partition("/")
        tabs.setdefault(tab, []).append(
            rrb.TimeSeriesView(origin=f"plots/{panel}", name=rest.replace("/", " "))
        )
    spatial = rrb.Vertical(scene, rrb.Horizontal(top_down, support), row_shares=[3, 2])
    if not tabs:
        return rrb.Blueprint(spatial, collapse_panels=False)
    plots = rrb.Tabs(*(rrb.Vertical(*views, name=tab) for tab, views in tabs.items()))
    return rrb.Blueprint(
        rrb.Horizontal(spatial, plots, column_shares=[3, 2]), collapse_panels=False
    )
