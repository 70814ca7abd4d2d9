"""EKF tuning: `EkfOptions`, the modes it selects among (StrEnums), and its KEY=VALUE form.

The options are what a user sets (analyze's --ekf-option, the `[ekf]` table of an analysis
file); None fields are resolved from the robot description by `ekf_prepare.prepare`, which
reports the resolved values and the `FusionMode` it chose in metrics.json.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import StrEnum
from typing import Any

from amr_tool.errors import UsageError
from amr_tool.estimators.tilt import TiltSource


class RadiusScale(StrEnum):
    """How the wheel-radius (travel) scale enters the filter (`EkfOptions.radius_scale`)."""

    OFF = "off"
    UNOBSERVED = "unobserved"
    ESTIMATE = "estimate"


class OdomTwistUse(StrEnum):
    """When the odometry twist is fused (`EkfOptions.use_odom_twist`)."""

    AUTO = "auto"  # only when the encoders cannot be used
    NEVER = "never"
    ALWAYS = "always"


class EncoderFusion(StrEnum):
    """How the two wheel rates enter the filter (`EkfOptions.encoder_fusion`)."""

    AUTO = "auto"  # joint with a robot description, components without one
    COMPONENTS = "components"  # speed and yaw-rate components, each 1 dof with its own gate
    JOINT = "joint"  # both rates as one 2-dof measurement, gated together


class CovarianceSource(StrEnum):
    """Where measurement variances come from (`EkfOptions.covariance`)."""

    MESSAGE = "message"  # the messages' covariances, robot_localization's conventions
    OPTIONS = "options"  # the options' values only, as before the messages were read


class ImuOrientation(StrEnum):
    """How a published IMU orientation's yaw is fused (`EkfOptions.imu_orientation`)."""

    ABSOLUTE = "absolute"  # REP 103 ENU: the odom frame's initial yaw is the IMU's first yaw
    RELATIVE = "relative"  # the first orientation is yaw zero
    OFF = "off"  # not fused (the gyro rate only)


class FusionMode(StrEnum):
    """What measures the wheel motion: the encoders or the odometry twist."""

    ENCODERS = "encoders"
    ODOM_TWIST = "odom_twist"


def _one_of(mode: type[StrEnum]) -> str:
    values = [m.value for m in mode]
    return f"{', '.join(values[:-1])} or {values[-1]}"


@dataclass(frozen=True, slots=True, kw_only=True)
class EkfOptions:
    """EKF tuning. None means: from the robot description (or a documented default).

    wheel_radius_m, half_track_m : nominal geometry (override the robot's).
    radius_scale : the wheel-radius (travel) scale k (encoder mode only). "unobserved"
        (default): encoders + gyro cannot observe k (only the ratio track/radius), so the state
        v is the speed the encoders give at the nominal radius, the distance travelled is
        k v dt, and k keeps its prior and random walk: its uncertainty grows the pose
        covariance with the distance driven, and no measurement moves it. "estimate": k in the
        encoder model (v the true speed), observable only with an independent speed source;
        with encoders + gyro its estimate drifts along the unobservable direction. "off".
    estimate_track_scale : the track-scale state (observable from encoders + gyro in turns).
    scale_initial_std, scale_psd_1ps : prior std and random-walk PSD of the track scale.
    radius_scale_initial_std, radius_scale_psd_1ps : the same for the radius scale.
    accel_psd_m2ps3, yaw_accel_psd_rad2ps3 : white-noise PSD of dv/dt and domega/dt.
    gyro_std_radps : per-sample gyro noise; None: noise density * sqrt(sample rate).
    gyro_bias_psd_rad2ps3 : bias random walk; None: from the robot (squared density).
    encoder_slip_std_radps : wheel-rate noise added to the quantisation noise.
    odom_twist_std : (m/s, rad/s) noise of an odometry twist measurement.
    gate_probability : chi-square probability of the NIS gate (per measurement).
    gyro_gate_probability : the gyro's gate (None: gate_probability). Looser by default (6.1
        sigma): when the drive wheels slip in a turn the encoders drag omega off before their
        own gate trips, and a 3.9-sigma gyro gate would then reject the one sensor that is
        right (docs/ESTIMATORS.md, "Gating").
    encoder_fusion : "components": the wheel rates' half sum (the speed) and half difference
        (the yaw rate), uncorrelated for equal wheel noise, each fused and gated on its own, so
        a skidding yaw rate does not take the speed with it; "joint": both rates as one 2-dof
        measurement (one gate); "auto" (default): joint when a robot description gives the
        encoder model (its wheels' slip is characterised), components for a robot known only
        by --wheel-radius-m/--half-track-m (a third-party log, skid unknown).
    encoder_yaw_slip_fraction : components only: the yaw-rate component's noise std grows by
        this fraction of the mean wheel rate, (|wR| + |wL|) / 2: skid and slip make the wheels'
        yaw rate wrong in proportion to how fast they turn, and the error is correlated in
        time (white noise near the measured size, 0.05, still let it pull the gyro bias: the
        TurtleBot3 log's filter ATE 1.11 m). The default 10 makes the wheels' yaw rate count only
        near rest: the gyro carries the yaw while the robot moves, the encoders calibrate the
        gyro bias when the wheels stop, and their speed is fused as before.
    encoder_wheel_fallback : joint only: when the 2-dof encoder measurement fails its gate
        (one wheel spinning past its grip or locked), fuse the wheel that passes its own
        1-dof gate alone, so the speed stays measured; the event still counts as rejected.
        On by default, limited to one wheel spinning (the conditions below): on
        circle_loaded_noff it cuts the ATE 15-fold; unlimited, it made the filter
        overconfident where both wheels spin (the reference `reverse`, NEES mean 2.9 -> 67;
        docs/ESTIMATORS.md, "One-wheel fallback"). The online EKF (`online_ekf.py`) runs each
        control step's events as their own batch, which holds no earlier events: the streak
        limit cannot see the streak there, so online the fallback is unlimited.
    wheel_fallback_gate_probability : that wheel's gate (chi-square, 1 dof). Tighter than the
        measurement gates: when both wheels spin, one passes a 3.9-sigma gate whenever its
        error crosses zero, and each such pass pulls the speed.
    wheel_fallback_max_streak_s : the fallback fires only while the streak of rejected
        encoder intervals is at most this old (s; 0: no limit). A wheel spinning alone is a
        short event at the start of a streak; after it, both wheels have usually lost grip
        (the reference `reverse` from 9.25 s), and a wheel that only crosses the prediction
        would make the filter overconfident. 0.2 s: 0.1 s is too short for
        circle_loaded_noff (ATE 0.27 m), 0.3 s lets `reverse`'s share of NEES inside its 95 %
        band drop below the no-fallback figure.
    tilt : roll and pitch for projecting the wheel (and odometry, gyro) motion onto the
        horizontal plane (`estimators/tilt.py`): "auto" (default) the IMU orientation when the
        log publishes one, else the accelerometer's gravity direction at low dynamics;
        "orientation", "accelerometer", or "off" (level floor).
    tilt_accel_tolerance_mps2, tilt_gyro_tolerance_radps : the accelerometer's low-dynamics
        samples: | |f| - g | and |gyro| at most these.
    tilt_path_tolerance_mps2 : and the wheels' acceleration along and across the path at most
        this (a pitch error of about this / g rad).
    tilt_time_constant_s : the accelerometer direction's low-pass time constant.
    tilt_min_deg : no projection when roll and pitch stay below this over the whole log (a
        level floor: 1 deg would change the speed by 0.015 %); level logs then keep their
        figures exactly, and an EKF-in-the-loop log (the online EKF has no tilt) replays.
    use_odom_twist : "auto" (twist only when there are no encoders), "never" or "always".
    odom_twist_fusion : "components": the twist's speed (linear x) and yaw rate (angular z) as
        two 1-dof measurements, each with its own variance and gate, so one not measured
        (a covariance >= 1e3) or off (a skidding yaw rate) does not take the other with it;
        "joint": one 2-dof measurement; "auto" (default): components when the messages state
        the twist's variances (`covariance` "message" and a non-zero diagonal), else joint.
    covariance : "message" (default): each measurement's variance from its message, with
        robot_localization's conventions: a covariance whose first element is -1 is absent
        and a zero variance is unknown (both: the option's value below), a variance >= 1e3
        (in the component's unit squared) means not measured (the component is not fused),
        any other is used, floored at `covariance_floor`. "options": the options' values
        only. The twist's speed and yaw rate (odom_twist_std), the gyro (gyro_std_radps) and
        the IMU orientation's yaw (imu_yaw_std_rad) are read; metrics.json's
        `config.covariance` says per sensor which source was used.
    covariance_floor : the smallest message variance used (unit^2), against a stated zero
        that is not "unknown" but a round-off (1e-9, as robot_localization's).
    imu_orientation : "absolute" (default): a published IMU orientation (its covariance's
        first element not -1) fuses its yaw, a 1-dof measurement of the heading with the
        innovation wrapped to [-pi, pi), and the filter's initial yaw is the IMU's first yaw
        (REP 103: the odom frame is ENU, so x points east); "relative": the first orientation
        is yaw zero (the heading starts at 0 as without orientation); "off": not fused.
    imu_yaw_std_rad : the yaw's noise when the message states none (a zero covariance).
    imu_yaw_correlation_s : the orientation's error is correlated over this time (an AHRS's
        offset and drift): each yaw sample's variance is multiplied by max(1, this / the
        sample period), so a correlation time of samples weighs as one. 0 (default): every
        sample independent, as robot_localization fuses them, which makes the heading
        overconfident when the error is not white (docs/ESTIMATORS.md, "IMU orientation").
    right_joint, left_joint : JointState names of the drive wheels; None: the amr-tool names, or
        the only joint names containing "right"/"left" and "wheel" (TurtleBot3 style).
    imu_time_offset_s : the IMU's stamps are this late against the encoders' (the gyro is read
        at stamp - offset); None: the robot's [calibration] table, else 0.
    gyro_scale : the gyro reads this times the yaw rate (divided out); None: the robot's
        [calibration] table, else 1.
    """

    wheel_radius_m: float | None = None
    half_track_m: float | None = None
    radius_scale: RadiusScale = RadiusScale.UNOBSERVED
    estimate_track_scale: bool = True
    accel_psd_m2ps3: float = 0.5
    yaw_accel_psd_rad2ps3: float = 1.0
    gyro_std_radps: float | None = None
    gyro_bias_psd_rad2ps3: float | None = None
    scale_psd_1ps: float = 1e-10
    radius_scale_initial_std: float = 0.03
    radius_scale_psd_1ps: float = 1e-5
    encoder_slip_std_radps: float = 0.05
    odom_twist_std: tuple[float, float] = (0.01, 0.02)
    initial_pose_std: tuple[float, float, float] = (1e-4, 1e-4, 1e-4)
    initial_rate_std: tuple[float, float] = (1.0, 1.0)
    gyro_bias_initial_std_radps: float | None = None
    scale_initial_std: float = 0.05
    gate_probability: float = 0.9999
    gyro_gate_probability: float | None = 1.0 - 1e-9
    encoder_fusion: EncoderFusion = EncoderFusion.AUTO
    encoder_yaw_slip_fraction: float = 10.0
    encoder_wheel_fallback: bool = True
    wheel_fallback_gate_probability: float = 0.99
    wheel_fallback_max_streak_s: float = 0.2
    tilt: TiltSource = TiltSource.AUTO
    tilt_accel_tolerance_mps2: float = 0.3
    tilt_gyro_tolerance_radps: float = 0.05
    tilt_time_constant_s: float = 0.5
    tilt_path_tolerance_mps2: float = 0.05
    tilt_min_deg: float = 1.0
    use_odom_twist: OdomTwistUse = OdomTwistUse.AUTO
    odom_twist_fusion: EncoderFusion = EncoderFusion.AUTO
    covariance: CovarianceSource = CovarianceSource.MESSAGE
    covariance_floor: float = 1e-9
    imu_orientation: ImuOrientation = ImuOrientation.ABSOLUTE
    imu_yaw_std_rad: float = 0.05
    imu_yaw_correlation_s: float = 0.0
    right_joint: str | None = None
    left_joint: str | None = None
    imu_time_offset_s: float | None = None
    gyro_scale: float | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "imu_time_offset_s":  # either sign
                continue
            value = getattr(self, f.name)
            numbers = value if isinstance(value, tuple) else (value,)
            floats = [v for v in numbers if isinstance(v, float)]
            if not all(math.isfinite(v) and v >= 0.0 for v in floats):
                raise UsageError(
                    f"EKF {f.name} must be a finite number, zero or positive (got {value})."
                )
        offset = self.imu_time_offset_s
        if offset is not None and not (math.isfinite(offset) and abs(offset) < 1.0):
            raise UsageError(f"EKF imu_time_offset_s must be seconds within +-1 (got {offset}).")
        if self.gyro_scale is not None and not self.gyro_scale > 0.0:
            raise UsageError(f"EKF gyro_scale must be positive (got {self.gyro_scale}).")
        for name in ("wheel_radius_m", "half_track_m"):
            value = getattr(self, name)
            if value is not None and not value > 0.0:
                raise UsageError(f"EKF {name} must be positive metres (got {value}).")
        if not 0.0 < self.wheel_fallback_gate_probability < 1.0:
            raise UsageError(
                "EKF wheel_fallback_gate_probability must be in (0, 1) (got "
                f"{self.wheel_fallback_gate_probability}); encoder_wheel_fallback=false "
                "switches the fallback off."
            )
        if not 0.0 < self.gate_probability <= 1.0:
            raise UsageError(
                f"EKF gate_probability must be in (0, 1] (got {self.gate_probability}); "
                "use 1.0 to switch the NIS gate off."
            )
        if self.gyro_gate_probability is not None and not 0.0 < self.gyro_gate_probability <= 1.0:
            raise UsageError(
                f"EKF gyro_gate_probability must be in (0, 1] or none (got "
                f"{self.gyro_gate_probability}); 1.0 switches the gyro's gate off."
            )
        # A mode given by its value (as options_from_strings does) becomes the enum member.
        mode: type[StrEnum]
        for name, mode in (
            ("radius_scale", RadiusScale),
            ("use_odom_twist", OdomTwistUse),
            ("encoder_fusion", EncoderFusion),
            ("odom_twist_fusion", EncoderFusion),
            ("covariance", CovarianceSource),
            ("imu_orientation", ImuOrientation),
            ("tilt", TiltSource),
        ):
            value = getattr(self, name)
            try:
                object.__setattr__(self, name, mode(value))
            except ValueError:
                raise UsageError(f"EKF {name} must be {_one_of(mode)} (got {value!r}).") from None


def options_from_strings(pairs: dict[str, str], base: EkfOptions | None = None) -> EkfOptions:
    """EkfOptions from KEY=VALUE text (the CLI's --ekf-option); unknown keys are errors.

    Numbers as written, booleans true/false, tuples comma separated, "none" for None, modes
    by their value (radius_scale=estimate).
    """
    import dataclasses
    import typing

    base = base or EkfOptions()
    hints = typing.get_type_hints(EkfOptions)
    values: dict[str, Any] = {}
    for key, text in pairs.items():
        if key not in hints:
            raise UsageError(f"Unknown EKF option '{key}'; known: {', '.join(sorted(hints))}.")
        hint = str(hints[key])
        raw = text.strip()
        try:
            if raw.lower() == "none" and "None" in hint:
                values[key] = None
            elif "bool" in hint:
                if raw.lower() not in ("true", "false"):
                    raise ValueError(raw)
                values[key] = raw.lower() == "true"
            elif "tuple" in hint:
                values[key] = tuple(float(v) for v in raw.split(","))
            elif "float" in hint:
                values[key] = float(raw)
            else:
                values[key] = raw
        except ValueError:
            raise UsageError(
                f"EKF option {key}={text!r}: expected a value of type {hint}."
            ) from None
    return dataclasses.replace(base, **values)
