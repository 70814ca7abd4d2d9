"""The rerun recording, read back with rerun's own reader (`rerun.chunk.RrdReader`).

Inputs are closed forms built here; values are checked against those closed forms (not against
what the module computed), geometry against scipy's rotations and chi-square quantiles.
Positions, vectors and quaternions are stored by rerun as float32, scalars as float64.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from amr_tool.datasets import rerun_recording as rrec
from amr_tool.datasets.recording_inputs import (
    RecordingInputs,
    RecordingSummary,
    caster_column,
    dissipative_columns,
    load_column,
)
from amr_tool.datasets.robot import CASTERS, WHEELS, Payload, Wheel, thesis_robot

F32 = {"rtol": 2e-7, "atol": 2e-7}  # float32 storage: 2^-23 relative, ~1e-7 m near zero
T0_NS = 1_700_000_000_123_456_789  # an epoch-like start: the timeline must stay exact
RATE_HZ = 100.0
N = 500
RADIUS_M, OMEGA_RADPS = 2.0, 0.5
PAYLOAD = Payload(mass_kg=20.0, position_m=(0.4, 0.2), size_m=(0.3, 0.3, 0.2))


def _scene(n: int = N) -> np.ndarray:
    """Rows the 3D views keep at the default 30 Hz: sample i (at i x 10 ms) opens the k-th
    1/30 s interval when i = ceil(k x 100 / 30), i.e. ceil(10 k / 3) (VIEWER.md)."""
    kept = -(-np.arange(n) * 10 // 3)
    return kept[kept < n]


def _s(t_ns: np.ndarray) -> np.ndarray:
    return (t_ns - T0_NS) * 1e-9


def _t_ns(n: int = N) -> np.ndarray:
    return T0_NS + np.arange(n, dtype=np.int64) * int(1e9 / RATE_HZ)


def _circle(t_ns: np.ndarray, phase: float = 0.0) -> pd.DataFrame:
    """Counter-clockwise circle from the origin along x: x = R sin wt, y = R (1 - cos wt)."""
    wt = OMEGA_RADPS * _s(t_ns) + phase
    return pd.DataFrame(
        {
            "t_ns": t_ns,
            "x_m": RADIUS_M * np.sin(wt),
            "y_m": RADIUS_M * (1 - np.cos(wt)),
            "yaw_rad": wt,
        }
    )


def _straight_caster_rad(t_ns: np.ndarray, psi0_rad: float, speed_mps: float) -> np.ndarray:
    """Caster swivel angle in straight motion: tan(psi/2) = tan(psi0/2) exp(-s/e)
    (docs/PHYSICS_NOTES.md, "Caster kinematics")."""
    s_m = speed_mps * _s(t_ns)
    e_m = thesis_robot().geometry.caster_trail_m
    return 2 * np.arctan(np.tan(psi0_rad / 2) * np.exp(-s_m / e_m))


@dataclass
class Decoded:
    """One entity as read back: static or over `time` (ns since t0), components -> arrays."""

    static: bool = False
    time_ns: list[np.ndarray] = field(default_factory=list)
    components: dict[str, list[list[object]]] = field(default_factory=dict)
    static_components: dict[str, list[list[object]]] = field(default_factory=dict)

    def values(self, component: str, *, static: bool = False) -> np.ndarray:
        parts = (self.static_components if static else self.components)[component]
        rows = [row for part in parts for row in part]
        return np.array([r[0] if len(r) == 1 else r for r in rows], dtype=float)

    def times(self) -> np.ndarray:
        return np.concatenate(self.time_ns)


def _read(path: Path) -> dict[str, Decoded]:
    entities: dict[str, Decoded] = {}
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        entity = entities.setdefault(chunk.entity_path.lstrip("/"), Decoded())
        entity.static = entity.static or chunk.is_static
        for name in batch.schema.names:
            column = batch.column(name)
            if name == rrec.TIMELINE:
                entity.time_ns.append(column.cast(pa.int64()).to_numpy())
            elif ":" in name:
                store = entity.static_components if chunk.is_static else entity.components
                store.setdefault(name, []).append(column.to_pylist())
    return entities


def _inputs(n: int = N) -> RecordingInputs:
    t = _t_ns(n)
    s = _s(t)
    robot = thesis_robot().with_payload(PAYLOAD)
    casters = {
        "measured": pd.DataFrame(
            {"t_ns": t}
            | {
                caster_column(w): _straight_caster_rad(t, 0.5 + 0.5 * k, 1.0)
                for k, w in enumerate(CASTERS)
            }
        ),
        "thesis": pd.DataFrame({"t_ns": t, caster_column(Wheel.FRONT_RIGHT_CASTER): 0.1 * s}),
    }
    loads = pd.DataFrame(
        {"t_ns": t} | {load_column(w): 100.0 + 10 * k + np.sin(s) for k, w in enumerate(WHEELS)}
    )
    diss = pd.DataFrame(
        {"t_ns": t}
        | {c: (k + 1) * np.cos(s) for k, w in enumerate(WHEELS) for c in dissipative_columns(w)}
    )
    com = pd.DataFrame(
        {
            "t_ns": t,
            "x_m": 0.1 + 0 * s,
            "y_m": 0.05 * s,
            "cov_xx_m2": 4e-4 + 0 * s,
            "cov_xy_m2": 0 * s,
            "cov_yy_m2": 1e-4 + 0 * s,
        }
    )
    nees = pd.DataFrame(
        {"t_ns": t, "nees": 3 + np.sin(s), "nees_lower": 0 * s + 0.2, "nees_upper": 0 * s + 9.3}
    )
    return RecordingInputs(
        robot=robot,
        trajectories={"reference": _circle(t, 0.01), "truth": _circle(t), "ekf": _circle(t, -0.01)},
        wheel_angles=pd.DataFrame({"t_ns": t, "right_drive_rad": 3 * s, "left_drive_rad": 2 * s}),
        caster_angles=casters,
        com_estimate=com,
        wheel_loads_n=loads,
        dissipative_n=diss,
        series={"ekf/nees_nis": nees, "tracking": pd.DataFrame({"t_ns": t, "x_m": 0.01 * s})},
    )


@pytest.fixture(scope="module")
def recording(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[RecordingSummary, dict[str, Decoded], Path]:
    path = tmp_path_factory.mktemp("rrd") / "run.rrd"
    summary = rrec.write_recording(path, _inputs(), recording_id="test-run")
    return summary, _read(path), path


def test_entity_tree_is_the_documented_one(
    recording: tuple[RecordingSummary, dict[str, Decoded], Path],
) -> None:
    summary, entities, _ = recording
    expected = {
        "world",
        "world/floor",
        "world/robot",
        "world/robot/chassis",
        "world/robot/payload",
        "support",
        "support/polygon",
        "support/contacts",
        "support/com/true",
        "support/com/estimate",
        "support/com/ellipse",
        "world/robot/com/true",
        "world/robot/com/estimate",
        "plots/ekf/nees_nis",
        "plots/tracking/tracking",
        "world/robot/loads",
        "world/robot/dissipative",
        "plots/forces/vertical_loads",
        "plots/forces/dissipative",
        *(
            f"world/{kind}/{name}"
            for kind in ("trajectories", "poses")
            for name in ("reference", "truth", "ekf")
        ),
        *(
            f"world/robot/{w.label}{part}"
            for w in WHEELS[:2]
            for part in ("", "/spin/tire", "/spin/spoke", "/spin")
        ),
        *(
            f"world/robot/{w.label}{part}"
            for w in CASTERS
            for part in ("", "/swivel", "/swivel/fork", "/swivel/wheel")
        ),
        *(f"plots/casters/{w.label}/measured_deg" for w in CASTERS),
        "plots/casters/front_right_caster/thesis_deg",
    }
    assert set(summary.entities) == expected
    assert expected <= set(entities)  # the file holds them (plus rerun's own __properties)
    assert entities["world/floor"].static and entities["world/robot/chassis"].static
    assert not entities["world/robot"].static


def test_timeline_is_exact_nanoseconds_from_t0(
    recording: tuple[RecordingSummary, dict[str, Decoded], Path],
) -> None:
    summary, entities, _ = recording
    assert summary.t0_ns == T0_NS
    expected = np.arange(N, dtype=np.int64) * 10_000_000
    np.testing.assert_array_equal(
        entities["plots/casters/front_right_caster/measured_deg"].times(), expected
    )
    # The 3D views at 30 Hz: 150 of the 500 samples, still exact to the nanosecond.
    assert _scene().size == 150
    for entity in ("world/robot", "support/com/ellipse", "world/robot/loads"):
        np.testing.assert_array_equal(entities[entity].times(), expected[_scene()])


def test_trajectory_and_chassis_pose_match_the_circle(
    recording: tuple[RecordingSummary, dict[str, Decoded], Path],
) -> None:
    _, entities, _ = recording
    truth = _circle(_t_ns())
    x, y, yaw = truth["x_m"].to_numpy(), truth["y_m"].to_numpy(), truth["yaw_rad"].to_numpy()
    strip = np.array(
        entities["world/trajectories/truth"].static_components["LineStrips3D:strips"][0][0][0]
    )
    np.testing.assert_allclose(strip[:, :2], np.c_[x, y], **F32)  # the static strip: every sample
    x, y, yaw = x[_scene()], y[_scene()], yaw[_scene()]
    n = _scene().size
    origins = entities["world/poses/truth"].values("Arrows3D:origins")
    np.testing.assert_allclose(origins[:, :2], np.c_[x, y], **F32)
    # The chassis: base_link at axle height, rotated by yaw; check with scipy's quaternions.
    translation = entities["world/robot"].values("Transform3D:translation")
    np.testing.assert_allclose(translation, np.c_[x, y, np.full(n, 0.100)], **F32)
    quat_xyzw = entities["world/robot"].values("Transform3D:quaternion")
    heading = Rotation.from_quat(quat_xyzw).apply([1.0, 0.0, 0.0])
    np.testing.assert_allclose(heading, np.c_[np.cos(yaw), np.sin(yaw), np.zeros(n)], atol=1e-6)


def test_wheels_spin_about_the_axle_and_casters_swivel_about_z(
    recording: tuple[RecordingSummary, dict[str, Decoded], Path],
) -> None:
    _, entities, _ = recording
    s = _s(_t_ns())[_scene()]
    n = s.size
    spin = Rotation.from_quat(
        entities["world/robot/right_drive/spin"].values("Transform3D:quaternion")
    )
    # Rolling forward turns about +y: the wheel's top point moves forward (+x).
    top = spin.apply([0.0, 0.0, 1.0])
    np.testing.assert_allclose(top, np.c_[np.sin(3 * s), np.zeros(n), np.cos(3 * s)], atol=1e-6)
    swivel = Rotation.from_quat(
        entities["world/robot/rear_left_caster/swivel"].values("Transform3D:quaternion")
    )
    psi = _straight_caster_rad(_t_ns()[_scene()], 0.5 + 0.5 * 3, 1.0)
    np.testing.assert_allclose(swivel.as_rotvec(), np.c_[np.zeros(n), np.zeros(n), psi], atol=1e-6)


def test_caster_series_in_degrees_predicted_against_measured(
    recording: tuple[RecordingSummary, dict[str, Decoded], Path],
) -> None:
    _, entities, _ = recording
    t = _t_ns()
    measured = entities["plots/casters/front_left_caster/measured_deg"].values("Scalars:scalars")
    np.testing.assert_array_equal(measured, np.rad2deg(_straight_caster_rad(t, 1.0, 1.0)))
    thesis = entities["plots/casters/front_right_caster/thesis_deg"].values("Scalars:scalars")
    np.testing.assert_array_equal(thesis, np.rad2deg(0.1 * _s(t)))
    names = entities["plots/casters/front_right_caster/thesis_deg"].static_components[
        "SeriesLines:names"
    ]
    assert names == [[["thesis (deg)"]]]


def test_force_arrows_scale_the_loads_and_start_at_the_contacts(
    recording: tuple[RecordingSummary, dict[str, Decoded], Path],
) -> None:
    _, entities, _ = recording
    s = _s(_t_ns())
    inputs = _inputs()
    g = inputs.robot.geometry
    # One entity per kind, instance k = the k-th wheel in Wheel order (all six present here).
    load = entities["world/robot/loads"]
    k = WHEELS.index(Wheel.FRONT_LEFT_CASTER)
    scene = s[_scene()]  # arrows at the scene rate, plots at every sample
    np.testing.assert_allclose(
        load.values("Arrows3D:vectors")[:, k, 2], 2e-3 * (130.0 + np.sin(scene)), **F32
    )
    # A trailing caster's contact: pivot minus the trail along x, on the floor (A.1: a, d, e).
    origin = load.values("Arrows3D:origins", static=True)
    np.testing.assert_allclose(origin[0, k], [0.631 - 0.034, 0.250, -g.drive_wheel_radius_m], **F32)
    diss = entities["world/robot/dissipative"].values("Arrows3D:vectors")
    np.testing.assert_allclose(
        diss[:, WHEELS.index(Wheel.LEFT_DRIVE)],
        2e-2 * np.c_[2 * np.cos(scene), 2 * np.cos(scene), np.zeros(scene.size)],
        **F32,
    )
    series = entities["plots/forces/vertical_loads"].values("Scalars:scalars")
    np.testing.assert_array_equal(
        series[:, WHEELS.index(Wheel.REAR_RIGHT_CASTER)], 140.0 + np.sin(s)
    )
    names = entities["plots/forces/dissipative"].static_components["SeriesLines:names"][0][0]
    assert names == [c for w in WHEELS for c in dissipative_columns(w)]


def test_series_frames_keep_their_columns_and_bounds_are_grey(
    recording: tuple[RecordingSummary, dict[str, Decoded], Path],
) -> None:
    _, entities, _ = recording
    s = _s(_t_ns())
    nees = entities["plots/ekf/nees_nis"]
    np.testing.assert_array_equal(nees.values("Scalars:scalars")[:, 0], 3 + np.sin(s))
    np.testing.assert_array_equal(nees.values("Scalars:scalars")[:, 2], 9.3)
    assert nees.static_components["SeriesLines:names"][0][0] == ["nees", "nees_lower", "nees_upper"]
    colors = nees.static_components["SeriesLines:colors"][0][0]
    assert colors[1] == colors[2] != colors[0]


def test_com_ellipse_is_the_95_percent_chi_square_contour(
    recording: tuple[RecordingSummary, dict[str, Decoded], Path],
) -> None:
    _, entities, _ = recording
    k = np.sqrt(chi2.ppf(0.95, df=2))
    half = entities["support/com/ellipse"].values("Ellipsoids3D:half_sizes")
    n = _scene().size
    np.testing.assert_allclose(half[:, :2], np.tile([k * 0.02, k * 0.01], (n, 1)), rtol=1e-6)
    centers = entities["support/com/ellipse"].values("Ellipsoids3D:centers")
    np.testing.assert_allclose(centers[:, 1], 0.05 * _s(_t_ns())[_scene()], **F32)
    true = entities["support/com/true"].values("Points3D:positions", static=True)
    # Whole-robot CoM by hand from the TOML masses: casters trailing, payload 20 kg at (0.4, 0.2).
    mass_kg = 60 + 2 * 3 + 4 * (0.5 + 0.3) + 20
    x_moment = 20 * 0.4 + 0.5 * 2 * (0.631 - 0.562) + 0.3 * 2 * ((0.631 - 0.034) - (0.562 + 0.034))
    np.testing.assert_allclose(true[0, :2], [x_moment / mass_kg, 20 * 0.2 / mass_kg], rtol=1e-6)


def test_blueprint_lays_out_3d_map_support_and_tabs(
    recording: tuple[RecordingSummary, dict[str, Decoded], Path],
) -> None:
    summary, _, path = recording
    reader = RrdReader(path)
    assert [r.recording_id for r in reader.recordings()] == ["test-run"]
    (blueprint,) = reader.blueprints()
    views: dict[str, str] = {}
    for chunk in reader.stream(store=blueprint):
        batch = chunk.to_record_batch()
        if "ViewBlueprint:class_identifier" in batch.schema.names:
            kind = batch.column("ViewBlueprint:class_identifier").to_pylist()[0][0]
            origin = batch.column("ViewBlueprint:space_origin").to_pylist()[0][0]
            views[origin] = views.get(origin, "") + kind
    assert views["world"] == "3D3D"  # the scene and the top-down map
    assert views["support"] == "3D"
    panels = {o.removeprefix("plots/") for o, kind in views.items() if kind == "TimeSeries"}
    assert panels == set(summary.panels)
    assert "ekf/nees_nis" in panels and "casters/front_right_caster" in panels


def test_write_is_atomic_and_replaces(tmp_path: Path) -> None:
    path = tmp_path / "out.rrd"
    path.write_bytes(b"old")
    rrec.write_recording(path, _inputs(20))
    assert path.read_bytes()[:4] == b"RRF2"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.rrd"]


def test_an_empty_recording_still_has_the_robot(tmp_path: Path) -> None:
    summary = rrec.write_recording(tmp_path / "empty.rrd", RecordingInputs(robot=thesis_robot()))
    entities = _read(tmp_path / "empty.rrd")
    assert {"world/robot", "world/robot/chassis", "support/polygon"} <= set(entities)
    assert summary.values_logged == 0 and summary.panels == ()


def test_export_throughput_on_a_tenth_of_an_hour(tmp_path: Path) -> None:
    """36 k samples of everything (a tenth of an hour at 100 Hz): over 2 M values per CPU second.

    CPU time (all threads, rerun encodes in its own) rather than wall time, so that a loaded
    machine does not fail it; about 8 M values per CPU second were measured here.
    """
    inputs = dataclasses.replace(_inputs(36_000), scene_rate_hz=None)  # every sample
    cpu = time.process_time()
    summary = rrec.write_recording(tmp_path / "big.rrd", inputs)
    cpu = time.process_time() - cpu
    assert summary.values_logged > 2_000_000
    assert summary.values_logged / cpu > 2e6, f"{summary.values_logged / cpu:.3g} values/CPU s"


def test_non_finite_poses_are_left_out_and_counted(tmp_path: Path) -> None:
    t = _t_ns(50)
    truth = _circle(t)
    truth.loc[[3, 10, 11], "x_m"] = np.nan
    casters = pd.DataFrame(
        {"t_ns": t, caster_column(Wheel.REAR_RIGHT_CASTER): np.r_[np.nan, np.zeros(49)]}
    )
    inputs = RecordingInputs(
        robot=thesis_robot(), trajectories={"truth": truth}, caster_angles={"measured": casters}
    )
    summary = rrec.write_recording(tmp_path / "nan.rrd", inputs)
    assert summary.dropped == {
        "world/poses/truth": 3,
        "world/robot": 3,
        "world/robot/rear_right_caster/swivel": 1,
    }
    entities = _read(tmp_path / "nan.rrd")
    # The finite rows, then the first in each 1/30 s: 0, 4, 7, then 12 (10 and 11 are NaN), ...
    keep = np.r_[0, 4, 7, 12, 14, 17, 20, 24, 27, 30, 34, 37, 40, 44, 47]
    np.testing.assert_array_equal(entities["world/robot"].times(), (t - T0_NS)[keep])
    # The series keeps its NaN (a gap in the plot): 50 rows.
    assert len(entities["plots/casters/rear_right_caster/measured_deg"].times()) == 50


def test_scene_rate_none_keeps_every_sample_and_other_rates_bucket_the_timeline(
    tmp_path: Path,
) -> None:
    full = dataclasses.replace(_inputs(60), scene_rate_hz=None)
    rrec.write_recording(tmp_path / "full.rrd", full)
    entities = _read(tmp_path / "full.rrd")
    expected = np.arange(60, dtype=np.int64) * 10_000_000
    for entity in ("world/robot", "world/robot/front_left_caster/swivel", "world/robot/loads"):
        np.testing.assert_array_equal(entities[entity].times(), expected)
    # 7 Hz: intervals of 142 857 143 ns; at 10 ms the first sample of each is 0, 15, 29, 43, 58.
    slow = dataclasses.replace(_inputs(60), scene_rate_hz=7.0)
    rrec.write_recording(tmp_path / "slow.rrd", slow)
    times = _read(tmp_path / "slow.rrd")["world/robot"].times()
    np.testing.assert_array_equal(times, expected[[0, 15, 29, 43, 58]])
    with pytest.raises(ValueError, match="scene_rate_hz"):
        dataclasses.replace(_inputs(5), scene_rate_hz=0.0)


def test_plots_above_100_hz_keep_the_first_sample_of_each_10_ms(tmp_path: Path) -> None:
    t = T0_NS + np.arange(40, dtype=np.int64) * 5_000_000  # 200 Hz
    series = pd.DataFrame({"t_ns": t, "nis": np.arange(40.0)})
    inputs = RecordingInputs(robot=thesis_robot(), series={"ekf/nis_gyro": series})
    rrec.write_recording(tmp_path / "p.rrd", inputs)
    got = _read(tmp_path / "p.rrd")["plots/ekf/nis_gyro"]
    np.testing.assert_array_equal(got.times(), np.arange(20, dtype=np.int64) * 10_000_000)
    np.testing.assert_array_equal(got.values("Scalars:scalars"), np.arange(0.0, 40.0, 2.0))
    full = dataclasses.replace(inputs, plot_rate_hz=None)
    rrec.write_recording(tmp_path / "f.rrd", full)
    assert len(_read(tmp_path / "f.rrd")["plots/ekf/nis_gyro"].times()) == 40


# --- how the recording opens (issue 18) ----------------------------------------------------


def _vec(batch: Any) -> np.ndarray:
    """A blueprint property's one 3-vector (a rerun component batch) as a numpy array."""
    return np.asarray(batch.as_arrow_array().to_pylist()[0], dtype=float)


def test_the_3d_scene_opens_framed_on_the_path() -> None:
    """The opening camera looks at the path box's centre, and every corner of the box is
    within 25 degrees of its line of sight (any 3D viewer's field of view of 50 degrees or more
    shows the whole path), from above the floor."""
    low, high = np.array([-1.0, -0.5]), np.array([3.0, 2.5])
    eye = rrec.scene_eye(low, high)
    position, target = _vec(eye.position), _vec(eye.look_target)
    np.testing.assert_allclose(target, [1.0, 1.0, 0.0])
    assert position[2] > 0.5
    sight = (target - position) / np.linalg.norm(target - position)
    for x in (low[0], high[0]):
        for y in (low[1], high[1]):
            ray = np.array([x, y, 0.0]) - position
            angle = np.degrees(np.arccos(ray @ sight / np.linalg.norm(ray)))
            assert angle < 25.0, (x, y, angle)
    # a 10 m path is seen from further away than a 1 m one, so it is still whole
    near = _vec(rrec.scene_eye(np.zeros(2), np.ones(2)).position)
    far = _vec(rrec.scene_eye(np.zeros(2), 10 * np.ones(2)).position)
    assert np.linalg.norm(far - [5.0, 5.0, 0.0]) > 5 * np.linalg.norm(near - [0.5, 0.5, 0.0])


def test_support_view_labels_are_short_and_the_com_points_unlabelled(
    recording: tuple[RecordingSummary, dict[str, Decoded], Path],
) -> None:
    """The support view's labels cannot overlap one another: one or two letters per wheel
    contact (the 17-character names overlapped at the polygon's corners), none on the true
    and estimated CoM (a millimetre apart on a good fit); the colours are in the view's name."""
    _, entities, _ = recording
    labels = entities["support/contacts"].static_components["Points3D:labels"]
    flat = [str(v) for part in labels for row in part for v in row]
    assert flat == ["R", "L", "FR", "FL", "RR", "RL"]  # Table 4.1's order, by hand
    assert "Points3D:labels" not in entities["support/com/true"].static_components
    assert "Points3D:labels" not in entities["support/com/estimate"].components
    assert "Points3D:labels" in entities["world/robot/com/true"].static_components
    assert "green true, red estimate" in rrec.SUPPORT_VIEW_NAME


def test_parts_of_a_few_rows_show_the_same_data_as_one_part(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The export sends each entity in parts of `CHUNK_ROWS` rows (its memory then does not
    grow with the log): read back, every entity has the same stamps and values as when each
    is sent whole, only in more chunks."""
    inputs = _inputs(100)
    rrec.write_recording(tmp_path / "whole.rrd", inputs, recording_id="r")
    monkeypatch.setattr(rrec, "CHUNK_ROWS", 7)
    monkeypatch.setattr(rrec, "FLUSH_EVERY_PARTS", 3)
    rrec.write_recording(tmp_path / "parts.rrd", inputs, recording_id="r")
    whole, parts = _read(tmp_path / "whole.rrd"), _read(tmp_path / "parts.rrd")
    assert set(whole) == set(parts)
    temporal = [e for e, d in whole.items() if d.time_ns]
    assert "world/robot" in temporal and "plots/forces/vertical_loads" in temporal
    for entity in temporal:
        a, b = whole[entity], parts[entity]
        np.testing.assert_array_equal(np.sort(a.times()), np.sort(b.times()), err_msg=entity)
        assert len(b.time_ns) > len(a.time_ns), entity  # more chunks: the parts were sent
        order_a = np.argsort(a.times(), kind="stable")
        order_b = np.argsort(b.times(), kind="stable")
        assert set(a.components) == set(b.components), entity
        for component in a.components:
            va, vb = a.values(component), b.values(component)
            np.testing.assert_array_equal(va[order_a], vb[order_b], err_msg=f"{entity} {component}")
    for entity, d in whole.items():  # the static parts are sent once, as before
        if entity.startswith("__"):
            continue  # the recording's properties: its start time differs
        assert d.static_components == parts[entity].static_components, entity
