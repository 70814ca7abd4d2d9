"""What every estimator takes and returns: `AnalysisInputs`, `Motion` and the result protocol."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, Self

import numpy as np
import pandas as pd

from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import Robot, Wheel
from amr_tool.datasets.urdf_robot import UrdfRobot

if TYPE_CHECKING:
    from amr_tool.estimators.reference_pose import PoseReference
from amr_tool.estimators.sensor_frames import SensorFrame

MOTION_COLUMNS = ("t_ns", "x_m", "y_m", "yaw_rad", "v_mps", "omega_radps")


@dataclass(frozen=True, slots=True, kw_only=True)
class AnalysisInputs:
    """A log's topics, already mapped onto canonical names; None where the log lacks them.

    pose_reference : the trajectory metrics' reference when a topic was named for it
    (--reference); without one they compare against true_odom.
    urdf : the drive wheels and IMU mount of a robot described by a URDF (--urdf or the log's
    /robot_description), when `robot` (the six-mount description) is None or --urdf was given.
    """

    robot: Robot | None
    joint_states: TopicData | None = None
    imu: TopicData | None = None
    wheel_odom: TopicData | None = None
    caster_joint_states: TopicData | None = None  # swivel encoders, if the robot has them
    mount_wrenches: dict[Wheel, TopicData] = field(default_factory=dict)
    reference: TopicData | None = None
    true_odom: TopicData | None = None
    true_casters: TopicData | None = None
    true_com: TopicData | None = None
    true_contacts: dict[Wheel, TopicData] = field(default_factory=dict)
    scenario: dict[str, Any] | None = None
    controller: dict[str, Any] | None = None
    run: dict[str, str] | None = None  # the log's `topics.META_RUN` record (seed, time step)
    pose_reference: PoseReference | None = None
    urdf: UrdfRobot | None = None
    # The transform each sensor topic was rotated into base_link by (`sensor_frames`).
    sensor_frames: tuple[SensorFrame, ...] = ()


def no_robot_reason(urdf: UrdfRobot | None) -> str:
    """Why an estimator that needs the six-mount robot description is skipped without one
    (`urdf`: the inputs' URDF robot, if any)."""
    if urdf is not None:
        return (
            "needs the six-mount robot description (a robot TOML, --robot); the URDF gives only "
            "the drive wheels and the IMU mount"
        )
    return "needs a robot description (log metadata or --robot)"


@dataclass(frozen=True, slots=True, kw_only=True)
class Motion:
    """The platform's motion, one row per stamp, stamps strictly increasing.

    t_ns (N,) int64; x_m, y_m, yaw_rad (N,) the pose in odom; v_mps, omega_radps (N,) the
    speed of o' along base_link x and the yaw rate. warnings : what making it dropped (NaN or
    out-of-order samples), in words.
    """

    t_ns: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    v_mps: np.ndarray
    omega_radps: np.ndarray
    warnings: tuple[str, ...] = ()

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @classmethod
    def from_frame(cls, df: pd.DataFrame) -> Motion:
        """From a DataFrame with the `MOTION_COLUMNS` (its columns, not copies)."""
        return cls(
            t_ns=df["t_ns"].to_numpy(np.int64),
            x_m=df["x_m"].to_numpy(float),
            y_m=df["y_m"].to_numpy(float),
            yaw_rad=df["yaw_rad"].to_numpy(float),
            v_mps=df["v_mps"].to_numpy(float),
            omega_radps=df["omega_radps"].to_numpy(float),
        )

    def frame(self) -> pd.DataFrame:
        """The `MOTION_COLUMNS` as a DataFrame over these arrays (no copies)."""
        return pd.DataFrame({c: getattr(self, c) for c in MOTION_COLUMNS}, copy=False)


class EstimatorResult(Protocol):
    """What every estimator's `run` returns (one frozen dataclass per estimator).

    name : the estimator's name (the prefix of its table files, its key in metrics.json).
    skipped : None when it ran; otherwise one line naming what it needed.
    warnings : counts of what it dropped (NaNs, out-of-order, gated), in words.
    to_metrics() : JSON-serialisable figures, metrics.json's entry under `name` ({} if skipped).
    tables() : name -> DataFrame, written as `<estimator>_<name>` ({} if skipped).
    without_tables() : the same result without its tables (what analyze keeps once they are
        queued for writing).
    """

    @property
    def name(self) -> str: ...

    @property
    def skipped(self) -> str | None: ...

    @property
    def warnings(self) -> tuple[str, ...]: ...

    def to_metrics(self) -> dict[str, Any]: ...

    def tables(self) -> dict[str, pd.DataFrame]: ...

    def without_tables(self) -> Self: ...
