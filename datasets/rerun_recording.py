"""Analysis results as a rerun recording (.rrd): the only module that imports rerun.

An .rrd is an output format, so it lives in the data layer. It takes plain arrays and
DataFrames in `RecordingInputs` (datasets/recording_inputs.py) and logs them in bulk
(`send_columns`, each entity in parts of `CHUNK_ROWS` rows), with a blueprint built in code
so the recording opens laid out. What needs no rerun lives beside it: the inputs, the geometry drawn
(datasets/recording_geometry.py) and the viewer program (datasets/rerun_viewer.py).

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

import os
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from amr_tool.datasets.frames import quat_xyzw_from_yaw
from amr_tool.datasets.recording_geometry import (
    PlainBody,
    confidence_scale,
    contact_points_m,
    covariance_ellipses,
    support_polygon_m,
    trajectory_bounds_m,
)
from amr_tool.datasets.recording_inputs import (
    BOUND_COLOR,
    BOUND_SUFFIXES,
    COM_COLUMNS,
    COV_COLUMNS,
    PALETTE,
    SOURCE_COLORS,
    TRAJECTORY_COLORS,
    TRAJECTORY_COLUMNS,
    RecordingInputs,
    RecordingSummary,
    caster_column,
    dissipative_columns,
    drive_column,
    load_column,
    named_color,
    rows_at_rate,
)
from amr_tool.datasets.robot import (
    CASTERS,
    DRIVE_WHEELS,
    WHEELS,
    Wheel,
    com_in_base_m,
    mount_position_m,
    payload_com_m,
)

TIMELINE = "time"
# Rows per `send_columns` call, and calls between flushes of the stream to its file: what the
# export holds beyond its inputs is one part (and a few queued), however long the log.
CHUNK_ROWS = 32_768
FLUSH_EVERY_PARTS = 16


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


# --- internals ----------------------------------------------------------------------------


def _axis_quat_xyzw(angle_rad: np.ndarray, axis: int) -> np.ndarray:
    half = 0.5 * np.asarray(angle_rad, dtype=np.float64)
    q = np.zeros((half.shape[0], 4))
    q[:, axis] = np.sin(half)
    q[:, 3] = np.cos(half)
    return q


class _Logger:
    """Sends one `RecordingInputs` into a recording stream, counting what it sent."""

    def __init__(self, inputs: RecordingInputs, t0_ns: int, rec: rr.RecordingStream) -> None:
        self.inputs = inputs
        self.t0_ns = t0_ns
        self.rec = rec
        self.entities: set[str] = set()
        self.values = 0
        self.parts = 0  # send_columns calls
        self.dropped: dict[str, int] = {}
        # the floor in base_link
        if inputs.robot is not None:
            self.floor_z = -inputs.robot.geometry.drive_wheel_radius_m
        else:
            assert inputs.body is not None
            self.floor_z = -inputs.body.axle_height_m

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
        rate = self.inputs.plot_rate_hz if plot else self.inputs.scene_rate_hz
        return rows_at_rate(t_ns, self.t0_ns, rate, ok)

    def static(self, entity: str, *archetypes: rr.AsComponents) -> None:
        # Static data wins over temporal data of the same component in rerun: static styling
        # (colours, origins) is logged with `from_fields`, never the component sent over time.
        self.rec.log(entity, *archetypes, static=True)
        self.entities.add(entity)

    def columns(
        self,
        entity: str,
        t_ns: np.ndarray,
        make: Callable[..., rr.ComponentColumnList],
        n_values: int,
        /,
        **arrays: np.ndarray,
    ) -> None:
        """`make(**arrays)` over time on `entity`, sent `CHUNK_ROWS` rows at a time.

        arrays : one row per stamp of `t_ns` (sliced together). The SDK's arrow copies, and
        its queue towards the file, then hold one part, not the whole log (`send_columns` of a
        whole hour held each entity's copy at once).
        """
        if len(t_ns) == 0:
            return
        rel = (np.asarray(t_ns, dtype=np.int64) - self.t0_ns).astype("timedelta64[ns]")
        for start in range(0, len(rel), CHUNK_ROWS):
            part = slice(start, start + CHUNK_ROWS)
            rr.send_columns(
                entity,
                indexes=[rr.TimeColumn(TIMELINE, duration=rel[part])],
                columns=make(**{name: a[part] for name, a in arrays.items()}),
                recording=self.rec,
            )
            self.parts += 1
            if self.parts % FLUSH_EVERY_PARTS == 0:
                self.rec.flush()  # the writer catches up: what is queued stays bounded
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
        self.columns(entity, t_ns, rr.Scalars.columns, values.size, scalars=values)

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
        if self.inputs.body is None:
            self.static("support", rr.ViewCoordinates.RIGHT_HAND_Z_UP)
        self.log_floor()
        self.log_trajectories()
        if self.inputs.body is not None:
            self.log_body(self.inputs.body)
        else:
            self.log_robot()
            self.log_casters()
            self.log_forces()
            self.log_com()
        self.log_series()

    def log_robot_pose(self, height_m: float) -> None:
        """world/robot: the chosen pose source's planar pose at the axle height `height_m`, or
        a static robot at the origin without one (the scene still shows it)."""
        i = self.inputs
        source = i.chosen_pose_source
        if source is None:
            self.static("world/robot", rr.Transform3D(translation=[0.0, 0.0, height_m]))
            return
        df = i.trajectories[source]
        xyz = df[list(TRAJECTORY_COLUMNS[1:])].to_numpy(dtype=float)
        ok = self.finite("world/robot", np.isfinite(xyz).all(axis=1))
        df = df.iloc[self.scene_rows(df["t_ns"].to_numpy(dtype=np.int64), ok)]
        x, y, yaw = (df[c].to_numpy(dtype=np.float64) for c in TRAJECTORY_COLUMNS[1:])
        translation = np.stack([x, y, np.full_like(x, height_m)], axis=1)
        self.columns(
            "world/robot",
            df["t_ns"].to_numpy(dtype=np.int64),
            rr.Transform3D.columns,
            3 * len(df),
            translation=translation,
            quaternion=quat_xyzw_from_yaw(yaw),
        )

    def log_drive_wheels(
        self, mounts_m: Sequence[Sequence[float]], radius_m: float, width_m: float
    ) -> None:
        """The two drive wheels (`DRIVE_WHEELS` order, axles at `mounts_m` in base_link): a
        tyre and a spoke each, spun by the encoders' angles when the log has them."""
        i = self.inputs
        wheel_q = [_axis_quat_xyzw(np.array([np.pi / 2]), 0)[0]]  # cylinder axis z -> y
        for wheel, at in zip(DRIVE_WHEELS, mounts_m, strict=True):
            base = f"world/robot/{wheel.label}"
            self.static(base, rr.Transform3D(translation=list(at)))
            self.static(
                f"{base}/spin/tire",
                rr.Cylinders3D(
                    lengths=[width_m],
                    radii=[radius_m],
                    quaternions=wheel_q,
                    colors=[(40, 40, 40)],
                    fill_mode="solid",
                ),
            )
            self.static(
                f"{base}/spin/spoke",
                rr.Boxes3D(
                    centers=[[0, 0, 0.5 * radius_m]],
                    sizes=[[0.02, 1.1 * width_m, 0.9 * radius_m]],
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
                    rr.Transform3D.columns,
                    rows.size,
                    quaternion=_axis_quat_xyzw(angle[rows], 1),  # about y
                )

    def log_body(self, body: PlainBody) -> None:
        """A robot without a six-mount description: its solids and two spinning wheels, moved
        by the pose source (no casters, forces, support polygon or true CoM to show)."""
        self.log_robot_pose(body.axle_height_m)
        for kind, plural in (("box", "boxes"), ("cylinder", "cylinders"), ("sphere", "spheres")):
            shapes = [sh for sh in body.shapes if sh.kind == kind]
            if not shapes:
                continue
            centers = [sh.position_m for sh in shapes]
            quats = [sh.quat_xyzw for sh in shapes]
            color = [(90, 100, 120)]
            entity = f"world/robot/body/{plural}"
            if kind == "box":
                sizes = [sh.size_m for sh in shapes]
                archetype: rr.AsComponents = rr.Boxes3D(
                    centers=centers, sizes=sizes, quaternions=quats, colors=color, fill_mode="solid"
                )
            elif kind == "cylinder":
                archetype = rr.Cylinders3D(
                    centers=centers,
                    radii=[sh.size_m[0] for sh in shapes],
                    lengths=[sh.size_m[1] for sh in shapes],
                    quaternions=quats,
                    colors=color,
                    fill_mode="solid",
                )
            else:
                archetype = rr.Ellipsoids3D(
                    centers=centers,
                    half_sizes=[[sh.size_m[0]] * 3 for sh in shapes],
                    colors=color,
                    fill_mode="solid",
                )
            self.static(entity, archetype)
        self.log_drive_wheels(
            (body.right_wheel_m, body.left_wheel_m), body.wheel_radius_m, body.wheel_width_m
        )

    def log_floor(self) -> None:
        low_m, high_m = trajectory_bounds_m(self.inputs.trajectories)
        lo, hi = low_m - 2.0, high_m + 2.0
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
            color = named_color(name, TRAJECTORY_COLORS, k)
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
                rr.Arrows3D.columns,
                3 * len(t),
                origins=origins,
                vectors=heading,
            )

    def log_robot(self) -> None:
        i, g = self.inputs, self.inputs.robot.geometry
        self.log_robot_pose(g.drive_wheel_radius_m)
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
        self.log_drive_wheels(
            [mount_position_m(i.robot, w) for w in DRIVE_WHEELS],
            g.drive_wheel_radius_m,
            g.drive_wheel_width_m,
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
                    rr.Transform3D.columns,
                    rows.size,
                    quaternion=quat_xyzw_from_yaw(angle[rows]),  # about z
                )
            for k, (name, frame) in enumerate(i.caster_angles.items()):
                if caster_column(wheel) in frame:
                    self.scalar(
                        f"plots/casters/{wheel.label}/{name}_deg",
                        frame["t_ns"].to_numpy(dtype=np.int64),
                        np.rad2deg(frame[caster_column(wheel)].to_numpy(dtype=np.float64)),
                        f"{name} (deg)",
                        named_color(name, SOURCE_COLORS, k),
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
                    [PALETTE[k % len(PALETTE)] for k in present],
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
                colors = [PALETTE[k % len(PALETTE)] for k in present for _ in range(2)]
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

        def make(vectors: np.ndarray) -> rr.ComponentColumnList:
            m = vectors.shape[0]
            return rr.Arrows3D.columns(vectors=vectors.reshape(m * k, 3)).partition(np.full(m, k))

        self.columns(entity, t_ns, make, n * k, vectors=vectors)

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
                labels=[support_label(w) for w in WHEELS],
            ),
        )
        true_xy = i.com_true_m if i.com_true_m is not None else tuple(com_in_base_m(i.robot)[:2])
        for entity in ("support/com/true", "world/robot/com/true"):
            support = entity.startswith("support")
            z = 0.0 if support else self.floor_z + 0.003
            self.static(
                entity,
                rr.Points3D(
                    [[true_xy[0], true_xy[1], z]],
                    radii=[0.025],
                    colors=[(40, 180, 60)],
                    # the support view says its colours in its name: a true and an estimated
                    # CoM a millimetre apart would print their labels over each other
                    labels=None if support else ["true CoM"],
                ),
            )
        scale = confidence_scale(i.com_confidence)
        if i.com_final_m is not None:
            fx, fy = i.com_final_m
            self.static(
                "support/com/final",
                rr.Points3D([[fx, fy, 0.002]], radii=[0.025], colors=[(230, 70, 50)]),
            )
            if i.com_final_cov_m2 is not None:
                xx, xy, yy = (np.array([v]) for v in i.com_final_cov_m2)
                half, angle = covariance_ellipses(xx, xy, yy, scale)
                self.static(
                    "support/com/final_ellipse",
                    rr.Ellipsoids3D(
                        centers=[[fx, fy, 0.0]],
                        half_sizes=[[half[0, 0], half[0, 1], 1e-4]],
                        quaternions=quat_xyzw_from_yaw(angle),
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
                rr.Points3D.columns,
                2 * x.size,
                positions=np.stack([x, y, np.full_like(x, z)], axis=1),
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
            rr.Ellipsoids3D.columns,
            5 * x.size,
            centers=np.stack([x, y, np.zeros_like(x)], axis=1),
            half_sizes=np.c_[half, np.full(len(half), 1e-4)],
            quaternions=quat_xyzw_from_yaw(angle),
        )

    def log_series(self) -> None:
        for panel, df in self.inputs.series.items():
            path = panel if "/" in panel else f"{panel}/{panel}"
            names = [c for c in df.columns if c != "t_ns"]
            if not names:
                continue
            bound = [c.endswith(BOUND_SUFFIXES) for c in names]
            plain = np.cumsum([not b for b in bound]) - 1
            t_ns = df["t_ns"].to_numpy(dtype=np.int64)
            rows = self.scene_rows(t_ns, plot=True)
            # the plotted rows, column by column: no float copy of the whole frame first (an
            # hour's NIS and NEES panels have a million rows; `scalars` keeps these rows)
            values = np.column_stack([df[c].to_numpy(dtype=np.float64)[rows] for c in names])
            self.scalars(
                f"plots/{path}",
                t_ns[rows],
                values,
                names,
                [
                    BOUND_COLOR if b else PALETTE[p % len(PALETTE)]
                    for b, p in zip(bound, plain, strict=True)
                ],
                [1.0 if b else 1.5 for b in bound],
            )


SUPPORT_VIEW_NAME = "Support polygon, CoM (green true, red estimate)"


def support_label(wheel: Wheel) -> str:
    """A wheel's short name in the support view: FL, FR, RL, RR for the casters, L, R for the
    drive wheels (the full names, 17 characters, overlapped at the polygon's corners)."""
    words = wheel.label.split("_")
    return (
        "".join(w[0].upper() for w in words[:-1]) if words[-1] == "caster" else words[0][0].upper()
    )


def scene_eye(low_m: np.ndarray, high_m: np.ndarray) -> rrb.EyeControls3D:
    """The 3D scene's opening camera: from behind-left and above the path's box (corners
    low_m, high_m (2,), m), looking at its centre on the floor, z up. Its distance is 1.2x the
    box's diagonal (at least 2 m): the box fits in the viewer's 3D field of view, so the view
    opens on the robot and its path rather than on the whole floor."""
    center = (low_m + high_m) / 2
    distance = max(2.0, 1.2 * float(np.hypot(*(high_m - low_m))))
    # elevation 35 deg, azimuth from -x, -y (225 deg)
    horizontal, up = distance * np.cos(np.radians(35.0)), distance * np.sin(np.radians(35.0))
    return rrb.EyeControls3D(
        position=[center[0] - horizontal / np.sqrt(2), center[1] - horizontal / np.sqrt(2), up],
        look_target=[center[0], center[1], 0.0],
        eye_up=[0.0, 0.0, 1.0],
    )


def _blueprint(inputs: RecordingInputs, panels: list[str]) -> rrb.Blueprint:
    """3D scene, top-down map and support view on the left; time series tabbed by estimator."""
    low_m, high_m = trajectory_bounds_m(inputs.trajectories)
    center = (low_m + high_m) / 2
    height = max(3.0, 1.2 * float((high_m - low_m).max()))
    scene = rrb.Spatial3DView(
        origin="world", name="Robot (3D)", eye_controls=scene_eye(low_m, high_m)
    )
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
    tabs: dict[str, list[rrb.TimeSeriesView]] = {}
    for panel in panels:
        tab, _, rest = panel.partition("/")
        tabs.setdefault(tab, []).append(
            rrb.TimeSeriesView(origin=f"plots/{panel}", name=rest.replace("/", " "))
        )
    if inputs.robot is None:  # a plain body: no support polygon or CoM to show
        spatial = rrb.Vertical(scene, top_down, row_shares=[3, 2])
    else:
        polygon = support_polygon_m(inputs.robot)
        mid = (polygon.min(axis=0) + polygon.max(axis=0)) / 2
        support = rrb.Spatial3DView(
            origin="support",
            name=SUPPORT_VIEW_NAME,
            eye_controls=rrb.EyeControls3D(
                # straight down from 1.6x the polygon's longest side (at least 1 m): the polygon
                # fills about two thirds of the panel, the wheel labels stay apart
                position=[mid[0], mid[1], max(1.0, 1.6 * float(np.ptp(polygon, axis=0).max()))],
                look_target=[mid[0], mid[1], 0.0],
                eye_up=[1.0, 0.0, 0.0],
            ),
        )
        spatial = rrb.Vertical(scene, rrb.Horizontal(top_down, support), row_shares=[3, 2])
    if not tabs:
        return rrb.Blueprint(spatial, collapse_panels=False)
    plots = rrb.Tabs(*(rrb.Vertical(*views, name=tab) for tab, views in tabs.items()))
    return rrb.Blueprint(
        rrb.Horizontal(spatial, plots, column_shares=[3, 2]), collapse_panels=False
    )
