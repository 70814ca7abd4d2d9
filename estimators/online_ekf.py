"""The pose-fusion EKF run online, one control step at a time, for the EKF-in-the-loop runs.

`OnlineEkf` has the `sim.record.PoseSource` shape: the simulator feeds it each encoder and gyro
sample as it arrives and asks for the pose and twist before every control step. It builds the
same measurement events as `ekf_prepare.prepare` does from a log (encoder rates at the
interval midpoints, gyro z, the same noise) and runs them through the filter kernel the batch
filter runs (`ekf_compiled.filter_range`, here through `filter_loop`), so the online estimate
at a control instant is the batch filter's state after the last event at or before that
instant on the written log. tests/estimators/test_replay.py checks it: the replay of an
EKF-in-the-loop run from the batch filter's table reproduces the logged torques exactly.
"""

from __future__ import annotations

import numpy as np

from amr_tool.datasets import topics
from amr_tool.datasets.frames import wrap_rad
from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import Robot
from amr_tool.errors import UsageError
from amr_tool.estimators import ekf_compiled
from amr_tool.estimators.ekf_compiled import Param, Sensor, State
from amr_tool.estimators.ekf_options import EkfOptions
from amr_tool.estimators.ekf_prepare import (
    encoder_measurements,
    encoder_rate_var,
    prepare,
    resolve_encoder_fusion,
)

# A measurement far outside any gate: `filter_loop` predicts from its first event's stamp, so
# each batch starts with a copy of the previous batch's last stamp carrying this value, which
# the NIS gate rejects (x and P unchanged), and the real events then predict from there.
_REJECTED = 1e150


def _stub(topic: str, msgtype: str, period_ns: int, columns: dict[str, np.ndarray]) -> TopicData:
    t = np.array([0, period_ns], dtype=np.int64)
    names = topics.DRIVE_JOINTS if "position" in columns else ()
    return TopicData(
        topic=topic, msgtype=msgtype, log_time_ns=t, stamp_ns=t, columns=columns, names=names
    )


class OnlineEkf:
    """Causal encoder + gyro EKF (`estimators.ekf`), fed sample by sample.

    robot : the description (geometry, encoder resolution, IMU noise, sensor rates).
    options : EKF tuning; the gyro's gate must be finite (probability below 1).
    """

    name = "ekf"

    def __init__(self, robot: Robot, options: EkfOptions | None = None) -> None:
        options = options or EkfOptions()
        s = robot.sensors
        enc_period = round(1e9 / s.encoders.rate_hz)
        imu_period = round(1e9 / s.imu.rate_hz)
        # The setup `prepare` would build from a log with these sensor rates.
        prep = prepare(
            robot=robot,
            joint_states=_stub(
                topics.JOINT_STATES,
                topics.JOINT_STATE_TYPE,
                enc_period,
                {"position": np.zeros((2, 2))},
            ),
            imu=_stub(topics.IMU, topics.IMU_TYPE, imu_period, {"angular_velocity.z": np.zeros(2)}),
            wheel_odom=None,
            options=options,
        )
        self.setup = prep.setup
        if not np.isfinite(self.setup.params[Param.GATE_1DOF]):  # it rejects the batch marker
            raise UsageError(
                "The online EKF needs a finite gyro NIS gate: set gyro_gate_probability (or "
                "gate_probability) below 1."
            )
        self.gyro_var = float(prep.events.r_var[prep.events.kind == Sensor.GYRO][0, 0])
        self._counts_per_rev = s.encoders.counts_per_rev
        self._slip_std = options.encoder_slip_std_radps
        self._options = resolve_encoder_fusion(options, robot)
        self.x = self.setup.x0.copy()
        self.P = self.setup.P0.copy()
        self._last_ns: int | None = None
        self._prev_enc: tuple[int, np.ndarray] | None = None
        self._pending: list[tuple[int, int, int, float, float, float, float]] = []
        self._seq = 0
        self.events = 0

    def _add(
        self, t_ns: int, order: int, kind: int, z: tuple[float, float], r: tuple[float, float]
    ) -> None:
        self._pending.append((t_ns, order, kind, z[0], z[1], r[0], r[1]))

    def encoders(self, t_s: float, position_rad: np.ndarray) -> None:
        """A quantised encoder sample (right, left) at t_s: one rate event per interval."""
        t_ns = round(t_s * 1e9)
        pos = np.asarray(position_rad, dtype=np.float64)
        if self._prev_enc is not None:
            t0, p0 = self._prev_enc
            dt = (t_ns - t0) * 1e-9
            d = pos - p0
            var = encoder_rate_var(dt, self._counts_per_rev, self._slip_std)
            # prepare() sorts encoders before the gyro at equal stamps (stable, enc first), and
            # the encoder kinds in `encoder_measurements`' order (their kind numbers ascend).
            rates = d / dt
            for kind, z, r in encoder_measurements(
                rates[:1], rates[1:], np.array([var]), self._options
            ):
                zr = (float(z[0, 0]), float(z[0, 1]))
                self._add(t0 + (t_ns - t0) // 2, 0, kind, zr, (float(r[0, 0]), float(r[0, 1])))
        self._prev_enc = (t_ns, pos)

    def gyro(self, t_s: float, rate_z_radps: float) -> None:
        """A gyro z reading at t_s."""
        self._add(round(t_s * 1e9), 1, Sensor.GYRO, (rate_z_radps, 0.0), (self.gyro_var, 0.0))

    def estimate(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Process every event so far; (x_m, y_m, yaw_rad) and (v_mps, omega_radps)."""
        if self._pending:
            ev = sorted(self._pending)
            self._pending = []
            rows = np.array([[e[3], e[4], e[5], e[6]] for e in ev])
            t = np.array([e[0] for e in ev], dtype=np.int64)
            kind = np.array([e[2] for e in ev], dtype=np.int64)
            z, r = rows[:, :2], rows[:, 2:]
            if self._last_ns is not None:
                t = np.concatenate([[self._last_ns], t])
                kind = np.concatenate([[Sensor.GYRO], kind])
                z = np.vstack([[_REJECTED, 0.0], z])
                r = np.vstack([[self.gyro_var, 0.0], r])
            s = self.setup
            xs, Ps, _, _, _ = ekf_compiled.filter_loop(
                t, kind, np.ascontiguousarray(z), np.ascontiguousarray(r), self.x, self.P,
                s.params, s.idx_radius, s.idx_track,
            )  # fmt: skip
            self.x, self.P = xs[-1].copy(), Ps[-1].copy()
            self._last_ns = int(t[-1])
            self.events += len(ev)
        x = self.x
        # wrapped as the batch tables are, so a replay from them sees the same float
        yaw = float(wrap_rad(x[State.YAW_RAD : State.YAW_RAD + 1])[0])
        return (
            np.array([x[State.X_M], x[State.Y_M], yaw]),
            np.array([x[State.V_MPS], x[State.OMEGA_RADPS]]),
        )
