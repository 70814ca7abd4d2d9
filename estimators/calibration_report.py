"""`amr-tool calibrate`'s use case around the pure fit (`estimators/calibration.py`): the
log's topics as `CalibrationInputs`, the encoder-only odometry before and after with its ATE,
calibration.json's content, the calibrated robot description and the figure (PNG bytes).

No files are written here: `cli/calibrate.py` writes what these return.
"""

from __future__ import annotations

import dataclasses
import io
import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from amr_tool.datasets import topics
from amr_tool.datasets.logdata import Log, TopicData
from amr_tool.datasets.robot import Calibration, Robot, to_toml
from amr_tool.errors import UsageError
from amr_tool.estimators.calibration import (
    PARAMS,
    CalibrationInputs,
    CalibrationResult,
    Series,
    integrate_encoders,
)
from amr_tool.estimators.deadreckoning import wheel_increments
from amr_tool.estimators.metrics import Planar, absolute_error, associate
from amr_tool.estimators.reference_pose import reference_trajectory


def reference_xy_yaw(log: Log, topic: str) -> Series:
    """The pose reference on `topic`: x_m, y_m, yaw_rad (unwrapped) at its header stamps,
    sorted, one sample per stamp. Any pose type the trajectory metrics accept
    (`reference_pose.REFERENCE_TYPES`: Odometry, PoseStamped, PoseWithCovarianceStamped) that
    carries a heading; a NavSatFix has none and is refused."""
    reference = reference_trajectory(log, topic)
    if not reference.has_yaw:
        raise UsageError(
            f"The reference topic {topic} is a {reference.msgtype}, which has no heading; "
            "calibrate needs a pose with a heading (Odometry, PoseStamped or "
            "PoseWithCovarianceStamped). Name such a topic with --reference, or leave "
            "--reference out to calibrate from the gyro and encoders alone."
        )
    planar = reference.trajectory
    keep = np.concatenate([[True], np.diff(planar.t_ns) > 0])
    values = np.column_stack([planar.x_m, planar.y_m, planar.yaw_rad])[keep]
    return Series(t_ns=planar.t_ns[keep], values=values)


@dataclass(frozen=True, slots=True, kw_only=True)
class Sources:
    """Which topics the calibration read (None where absent)."""

    joint_states: str
    imu: str | None
    reference: str | None
    odometry: str | None
    score: str | None  # the pose the ATE is scored against (the reference, or ground truth)


def calibration_inputs(
    log: Log,
    *,
    joint_states: TopicData,
    imu: TopicData | None,
    wheel_odom: TopicData | None,
    reference_topic: str | None,
    radius_m: float,
    track_m: float,
    right_joint: str | None = None,
    left_joint: str | None = None,
) -> CalibrationInputs:
    """The calibration's inputs from the log's topics; the wheel odometry only when it is not
    the reference itself."""
    inc = wheel_increments(joint_states, right_joint=right_joint, left_joint=left_joint)
    t = np.concatenate([inc.t0_ns[:1], inc.t1_ns])
    th = np.column_stack(
        [
            np.concatenate([[0.0], np.cumsum(inc.dtheta_right_rad)]),
            np.concatenate([[0.0], np.cumsum(inc.dtheta_left_rad)]),
        ]
    )
    gyro = None
    if imu is not None:
        order = np.argsort(imu.stamp_ns, kind="stable")
        tg = imu.stamp_ns[order].astype(np.int64)
        g = imu.column("angular_velocity.z")[order]
        ok = np.isfinite(g) & np.concatenate([[True], np.diff(tg) > 0])
        gyro = Series(t_ns=tg[ok], values=g[ok])
    odom = None
    if wheel_odom is not None and wheel_odom.topic != reference_topic:
        order = np.argsort(wheel_odom.stamp_ns, kind="stable")
        to = wheel_odom.stamp_ns[order].astype(np.int64)
        w = wheel_odom.column("twist.twist.angular.z")[order]
        ok = np.isfinite(w) & np.concatenate([[True], np.diff(to) > 0])
        if ok.sum() > 10:
            odom = Series(t_ns=to[ok], values=w[ok])
    reference = reference_xy_yaw(log, reference_topic) if reference_topic is not None else None
    return CalibrationInputs(
        encoders=Series(t_ns=t, values=th),
        gyro=gyro,
        reference=reference,
        odom_omega=odom,
        nominal_radius_m=radius_m,
        nominal_track_m=track_m,
    )


def odometry_params(result: CalibrationResult, inputs: CalibrationInputs) -> np.ndarray:
    """The radii and track the calibrated odometry uses, (3,): right, left, track.

    Without a reference the distance scale is unknown: the fitted ratios are kept and the
    mean radius is the nominal one (the track follows, with the gyro scale taken as 1)."""
    r_r, r_l, track = (result.value(n) for n in ("right_radius_m", "left_radius_m", "track_m"))
    if result.mode == "no_reference":
        k = inputs.nominal_radius_m / ((r_r + r_l) / 2)
        r_r, r_l, track = r_r * k, r_l * k, track * k
    return np.array([r_r, r_l, track])


def encoder_odometry(inputs: CalibrationInputs, geometry: np.ndarray) -> Planar:
    """Encoder-only dead reckoning with (right radius, left radius, track), from the origin."""
    d = np.diff(inputs.encoders.values, axis=0)
    x, y, psi = integrate_encoders(d[:, 0], d[:, 1], *map(float, geometry))
    return Planar(t_ns=inputs.encoders.t_ns, x_m=x, y_m=y, yaw_rad=psi)


def gyro_heading_odometry(
    inputs: CalibrationInputs,
    geometry: np.ndarray,
    gyro_scale: float,
    gyro_bias_radps: float,
    imu_time_offset_s: float,
) -> Planar | None:
    """The encoders' distance along the gyro's integrated heading (corrected for scale, bias
    and delay), from the origin; None without a gyro."""
    if inputs.gyro is None:
        return None
    t0 = inputs.encoders.t_ns[0]
    t = (inputs.encoders.t_ns - t0) * 1e-9
    tg = (inputs.gyro.t_ns - t0) * 1e-9
    g = (inputs.gyro.values - gyro_bias_radps) / gyro_scale
    heading_g = np.concatenate([[0.0], np.cumsum(0.5 * (g[1:] + g[:-1]) * np.diff(tg))])
    psi = np.interp(t + imu_time_offset_s, tg, heading_g)
    psi = psi - psi[0]
    d = np.diff(inputs.encoders.values, axis=0)
    r_r, r_l, _ = map(float, geometry)
    ds = (r_r * d[:, 0] + r_l * d[:, 1]) / 2
    mid = 0.5 * (psi[1:] + psi[:-1])
    x = np.concatenate([[0.0], np.cumsum(ds * np.cos(mid))])
    y = np.concatenate([[0.0], np.cumsum(ds * np.sin(mid))])
    return Planar(t_ns=inputs.encoders.t_ns, x_m=x, y_m=y, yaw_rad=psi)


def ate(est: Planar, truth: Series) -> dict[str, Any]:
    """ATE of `est` against the pose `truth` (origin and SE(2) alignment)."""
    ref = Planar(
        t_ns=truth.t_ns, x_m=truth.values[:, 0], y_m=truth.values[:, 1], yaw_rad=truth.values[:, 2]
    )
    assoc = associate(est, ref)
    if len(assoc.t_ns) < 2:
        return {"samples": len(assoc.t_ns)}
    return {a: absolute_error(assoc, a) for a in ("origin", "se2")}


def ate_before_after(
    inputs: CalibrationInputs, result: CalibrationResult, truth: Series
) -> dict[str, Any]:
    """Encoder-only dead reckoning's ATE with the nominal and the calibrated geometry; and the
    encoders' distance along the gyro's heading, raw (nominal radius, no bias, no delay) and
    calibrated."""
    r, b = inputs.nominal_radius_m, inputs.nominal_track_m
    before = ate(encoder_odometry(inputs, np.array([r, r, b])), truth)
    # calibrated: the reference on the encoders' clock too (its stamps less its offset)
    shift = np.int64(round(result.value("reference_time_offset_s") * 1e9))
    truth_after = Series(t_ns=truth.t_ns - shift, values=truth.values)
    after = ate(encoder_odometry(inputs, odometry_params(result, inputs)), truth_after)
    out: dict[str, Any] = {"nominal": before, "calibrated": after}
    try:
        out["ratio_origin"] = before["origin"]["rmse_m"] / max(after["origin"]["rmse_m"], 1e-12)
    except KeyError:
        pass
    gyro_before = gyro_heading_odometry(inputs, np.array([r, r, b]), 1.0, 0.0, 0.0)
    gyro_after = gyro_heading_odometry(
        inputs,
        odometry_params(result, inputs),
        result.value("gyro_scale"),
        result.value("gyro_bias_radps"),
        result.value("imu_time_offset_s"),
    )
    if gyro_before is not None and gyro_after is not None:
        out["encoder_distance_gyro_heading"] = {
            "nominal": ate(gyro_before, truth),
            "calibrated": ate(gyro_after, truth_after),
        }
    return out


def calibrated_robot(base: Robot, result: CalibrationResult, inputs: CalibrationInputs) -> Robot:
    """`base` with a [calibration] table of the calibrated values (nominal where not
    identifiable); its geometry stays the physical one."""
    r_r, r_l, track = odometry_params(result, inputs)
    cal = Calibration(
        right_wheel_radius_m=float(r_r),
        left_wheel_radius_m=float(r_l),
        effective_track_m=float(track),
        gyro_scale=result.value("gyro_scale"),
        gyro_bias_radps=result.value("gyro_bias_radps"),
        imu_time_offset_s=result.value("imu_time_offset_s"),
    )
    robot = dataclasses.replace(base, calibration=cal)
    return dataclasses.replace(robot, source=to_toml(robot))


def calibrated_urdf(
    result: CalibrationResult,
    inputs: CalibrationInputs,
    *,
    robot: Robot | None,
    right_joint: str | None = None,
    left_joint: str | None = None,
) -> str:
    """A URDF snippet of the drive wheels with the calibrated values: base_link, the two
    continuous wheel joints at y = +-track / 2 (x, z from `robot`'s axle, else 0) and their
    links, a cylinder of the calibrated radius each (length: the robot's wheel width, else
    the radius / 2). Paste its joints' origins and the links' radii into the robot's URDF; the
    effective track is the joints' separation along y. Joint names: the given ones, else
    amr-tool's (right_wheel_joint, left_wheel_joint). Not a whole robot (no masses, casters)."""
    from xml.sax.saxutils import quoteattr

    from amr_tool.datasets.robot import DRIVE_WHEELS, mount_position_m

    r_r, r_l, track = (float(v) for v in odometry_params(result, inputs))
    names = {
        "right": right_joint or topics.drive_joint(DRIVE_WHEELS[0]),
        "left": left_joint or topics.drive_joint(DRIVE_WHEELS[1]),
    }
    name = robot.name if robot is not None else "calibrated"
    lines = [
        '<?xml version="1.0"?>',
        "<!-- written by amr-tool calibrate: the drive wheels with the calibrated radii and the",
        "     effective track (the joints' separation along y); merge into the robot's URDF -->",
        f"<robot name={quoteattr(name + '_calibration')}>",
        f"  <link name={quoteattr(topics.BASE_FRAME)}/>",
    ]
    for side, wheel, radius, sign in (
        ("right", DRIVE_WHEELS[0], r_r, -1.0),
        ("left", DRIVE_WHEELS[1], r_l, 1.0),
    ):
        x = z = 0.0
        width = radius / 2
        if robot is not None:
            x, _, z = (float(v) for v in mount_position_m(robot, wheel))
            width = robot.geometry.drive_wheel_width_m
        link = wheel.label
        geometry = f'<cylinder radius="{radius!r}" length="{width!r}"/>'
        shape = f'<origin xyz="0 0 0" rpy="{np.pi / 2!r} 0 0"/><geometry>{geometry}</geometry>'
        lines += [
            f"  <link name={quoteattr(link)}>",
            f"    <visual>{shape}</visual>",
            f"    <collision>{shape}</collision>",
            "  </link>",
            f'  <joint name={quoteattr(names[side])} type="continuous">'
            f'<parent link="{topics.BASE_FRAME}"/><child link={quoteattr(link)}/>'
            f'<origin xyz="{x!r} {sign * track / 2!r} {z!r}" rpy="0 0 0"/>'
            '<axis xyz="0 1 0"/></joint>',
        ]
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def analysis_config_toml(
    result: CalibrationResult, inputs: CalibrationInputs, *, reference_topic: str | None = None
) -> str:
    """An `analyze --config` file with the calibrated EKF geometry, for logs without a robot
    description (TurtleBot3): the mean radius, half the track, the gyro scale and IMU offset.
    (The wheels' radii apart need a robot description's [calibration] table.)

    With the reference topic it was calibrated against, the file also names it as analyze's
    reference with its time offset: the EKF then runs on the encoders' clock (the IMU moved
    onto it), and the reference must be moved onto that clock too to be compared."""
    r_r, r_l, track = odometry_params(result, inputs)
    lines = ["# written by amr-tool calibrate: analyze --config FILE uses the calibrated values"]
    offset = result.estimates.get("reference_time_offset_s")
    if reference_topic is not None and offset is not None and offset.value is not None:
        lines += [
            f"reference = {json.dumps(reference_topic)}",
            f"reference_time_offset_s = {offset.value!r}",
        ]
    lines += [
        "[ekf]",
        f"wheel_radius_m = {float((r_r + r_l) / 2)!r}",
        f"half_track_m = {float(track / 2)!r}",
        f"gyro_scale = {result.value('gyro_scale')!r}",
        f"imu_time_offset_s = {result.value('imu_time_offset_s')!r}",
    ]
    return "\n".join(lines) + "\n"


def report(
    result: CalibrationResult,
    inputs: CalibrationInputs,
    sources: Sources,
    ate_figures: dict[str, Any] | None,
    truth: dict[str, Any] | None,
) -> dict[str, Any]:
    """calibration.json: the result, the odometry geometry it implies, the topics read, the
    ATE before and after, and the simulator's truth when the log records one."""
    from amr_tool import __version__

    geometry = odometry_params(result, inputs)
    return {
        "tool_version": __version__,
        "topics": dataclasses.asdict(sources),
        "nominal": {"radius_m": inputs.nominal_radius_m, "track_m": inputs.nominal_track_m},
        **result.to_dict(),
        "odometry_geometry": {
            "right_radius_m": float(geometry[0]),
            "left_radius_m": float(geometry[1]),
            "track_m": float(geometry[2]),
        },
        "ate_encoder_odometry": ate_figures,
        "truth": truth,
        "parameters": list(PARAMS),
    }


def truth_record(log: Log) -> dict[str, Any] | None:
    """The simulator's truth (`topics.META_TRUTH`), or None."""
    record = log.metadata.get(topics.META_TRUTH)
    if record is None or "json" not in record:
        return None
    value = json.loads(record["json"])
    return value if isinstance(value, dict) else None


def figure_png(
    result: CalibrationResult, inputs: CalibrationInputs, truth_pose: Series | None
) -> bytes | None:
    """Trajectories (nominal and calibrated odometry, the reference) and the yaw rates (encoders
    at the calibrated geometry, the gyro corrected for scale, bias and delay), as PNG bytes;
    None when matplotlib is not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    r, b = inputs.nominal_radius_m, inputs.nominal_track_m
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12, 5))
    for label, geometry, style in (
        ("encoders, nominal", np.array([r, r, b]), "--"),
        ("encoders, calibrated", odometry_params(result, inputs), "-"),
    ):
        p = encoder_odometry(inputs, geometry)
        ax0.plot(p.x_m, p.y_m, style, label=label)
    if truth_pose is not None:
        v = truth_pose.values
        c, s = np.cos(-v[0, 2]), np.sin(-v[0, 2])
        dx, dy = v[:, 0] - v[0, 0], v[:, 1] - v[0, 1]
        ax0.plot(c * dx - s * dy, s * dx + c * dy, "k:", label="reference (from its first pose)")
    ax0.set_aspect("equal", adjustable="datalim")
    ax0.set_xlabel("x (m)")
    ax0.set_ylabel("y (m)")
    ax0.legend()
    ax0.set_title("encoder-only odometry")
    t0 = inputs.encoders.t_ns[0]
    t = (inputs.encoders.t_ns - t0) * 1e-9
    d = np.diff(inputs.encoders.values, axis=0)
    r_r, r_l, track = odometry_params(result, inputs)
    w_enc = (r_r * d[:, 0] - r_l * d[:, 1]) / track / np.diff(t)
    ax1.plot((t[1:] + t[:-1]) / 2, w_enc, lw=0.6, label="encoders (calibrated)")
    if inputs.gyro is not None:
        tg = (inputs.gyro.t_ns - t0) * 1e-9 - result.value("imu_time_offset_s")
        g = (inputs.gyro.values - result.value("gyro_bias_radps")) / result.value("gyro_scale")
        ax1.plot(tg, g, lw=0.6, label="gyro (corrected)")
    ax1.set_xlabel("t (s)")
    ax1.set_ylabel("yaw rate (rad/s)")
    ax1.legend()
    ax1.set_title(f"calibration ({result.mode.replace('_', ' ')})")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()
