"""The pybullet world: the only module that imports pybullet.

One `World` is one `BulletClient` in DIRECT mode, so several worlds run in one process. The time
step is fixed (default 1 ms) and the world only advances when `step` is called: no real-time
mode. Joints and links are found by name when the URDF is loaded. This module loads, steps and
queries the engine; the readouts' arithmetic is in `sim/world_kernels.py` and their records
in `sim/world_types.py`.

Everything leaving this module is a numpy array or a small NamedTuple, in SI units, with
vectors in base_link axes unless the name says `world`.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import tempfile
from collections.abc import Iterator
from itertools import chain
from operator import itemgetter
from typing import Any

import numpy as np

from amr_tool.datasets.frames import matrix_from_quat_xyzw
from amr_tool.datasets.robot import (
    CASTERS,
    DRIVE_WHEELS,
    GRAVITY_MPS2,
    WHEELS,
    Robot,
    mount_positions_m,
)
from amr_tool.datasets.topics import caster_wheel_joint, drive_joint, swivel_joint
from amr_tool.sim.urdf import caster_wheel_link, drive_link, robot_urdf
from amr_tool.sim.world_kernels import (
    assembly_motion_kernel,
    assembly_wrench_kernel,
    base_state_kernel,
    contact_sums_kernel,
    cross,
    point_forces,
    point_rows,
    point_velocity_kernel,
    window_sums_kernel,
)
from amr_tool.sim.world_types import (
    AssemblyMotion,
    BaseState,
    Contacts,
    JointReadout,
    MountWindow,
    MountWrenches,
    ReadBaseState,
    WorldConfig,
)


@contextlib.contextmanager
def _c_output_to_devnull() -> Iterator[None]:
    """Point file descriptors 1 and 2 at /dev/null: pybullet's C code prints banners
    ("pybullet build time" on stderr at import, "argv[0]=" on stdout at connect) that are
    not the command's output."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            os.dup2(null.fileno(), 2)
            yield
            ctypes.CDLL(None).fflush(None)
    finally:
        for fd, copy in zip((1, 2), saved, strict=True):
            os.dup2(copy, fd)
            os.close(copy)


with _c_output_to_devnull():
    import pybullet
    from pybullet_utils import bullet_client


# getLinkStates fields: CoM position, CoM orientation (xyzw), linear and angular velocity
_LINK_FIELDS = itemgetter(0, 1, 6, 7)
_ZERO_6 = [0.0] * 6
# rim speed over which the explicit rolling resistance of servo-driven wheels ramps in
_RESISTANCE_RAMP_MPS = 0.005
_GRAVITY_MAP_MPS2 = np.array([0.0, 0.0, -GRAVITY_MPS2])
_GRAVITY_MAP_MPS2.setflags(write=False)


class _BoundClient:
    """A `BulletClient` whose functions are looked up once: `BulletClient.__getattr__` builds
    a new `functools.partial` on every call (about 3 us; ~50 calls a control period)."""

    def __init__(self, client: bullet_client.BulletClient) -> None:
        self._bullet = client

    def __getattr__(self, name: str) -> Any:
        attribute = getattr(self._bullet, name)
        setattr(self, name, attribute)
        return attribute


def _quiet_client() -> _BoundClient:
    """A DIRECT client, its C banner sent to /dev/null."""
    with _c_output_to_devnull():
        return _BoundClient(bullet_client.BulletClient(connection_mode=pybullet.DIRECT))


class World:
    """The robot on a flat floor.

    Parameters
    ----------
    robot : the description; the URDF is generated from it (`World.urdf`).
    config : engine settings.
    """

    def __init__(self, robot: Robot, config: WorldConfig | None = None) -> None:
        self.robot = robot
        self.config = config or WorldConfig()
        self.urdf = robot_urdf(robot)
        self._client = _quiet_client()
        c = self._client
        c.resetSimulation()
        c.setGravity(0.0, 0.0, -GRAVITY_MPS2)
        c.setTimeStep(self.config.time_step_s)
        c.setRealTimeSimulation(0)
        c.setPhysicsEngineParameter(numSolverIterations=self.config.solver_iterations)
        self._plane = self._make_floor()
        self._body = self._load_urdf()
        self.time_step_s = self.config.time_step_s
        self.t_s = 0.0
        self.steps = 0
        self._base_cache: BaseState | None = None
        # per physics step: every link's [CoM (3), quat_xyzw (4), v (3), w (3)] in map, and
        # the step's contact points (raw, and as rows once converted), None until read
        self._links_cache: np.ndarray | None = None
        self._last_points: tuple[tuple[Any, ...], ...] | None = None
        self._last_point_data: np.ndarray | None = None

        joints = {
            c.getJointInfo(self._body, j)[1].decode(): j for j in range(c.getNumJoints(self._body))
        }
        links = {
            c.getJointInfo(self._body, j)[12].decode(): j for j in range(c.getNumJoints(self._body))
        }
        self._drive_joints = [joints[drive_joint(w)] for w in DRIVE_WHEELS]
        self._swivel_joints = [joints[swivel_joint(w)] for w in CASTERS]
        self._caster_wheel_joints = [joints[caster_wheel_joint(w)] for w in CASTERS]
        # Mount joints in `Wheel` order: drive-wheel joints, then caster swivels.
        self._mount_joints = self._drive_joints + self._swivel_joints
        # Ground-contact links in `Wheel` order.
        self._wheel_links = [links[drive_link(w)] for w in DRIVE_WHEELS] + [
            links[caster_wheel_link(w)] for w in CASTERS
        ]
        self._wheel_row = {link: row for row, link in enumerate(self._wheel_links)}
        # the same as an array indexed by link + 1 (-1: not a wheel)
        self._row_of_link = np.full(c.getNumJoints(self._body) + 1, -1, dtype=np.int64)
        for link, row in self._wheel_row.items():
            self._row_of_link[link + 1] = row
        self._mount_pos_m = mount_positions_m(robot)
        self._all_links = list(range(c.getNumJoints(self._body)))
        self._masses = np.array(
            [c.getDynamicsInfo(self._body, j)[0] for j in [-1, *range(c.getNumJoints(self._body))]]
        )
        # pybullet's base frame is the base link's inertial frame: base_link = com - R @ offset
        # (docs/PHYSICS_NOTES.md, "pybullet").
        self._base_inertial_offset_m = np.array(c.getDynamicsInfo(self._body, -1)[3])
        # pybullet's default linearDamping/angularDamping of 0.04 is a drag on every link that
        # acts outside the mounts and contacts (about 2 N at 0.5 m/s): a robot has no such drag.
        for j in [-1, *range(c.getNumJoints(self._body))]:
            c.changeDynamics(self._body, j, linearDamping=0.0, angularDamping=0.0)
        self._set_contacts()
        self._set_joint_friction()
        self._assemblies = self._mount_assemblies()
        self._assembly_links = [link for links in self._assemblies for link in links]
        self._assembly_row = np.repeat(
            np.arange(len(self._assemblies)), [len(links) for links in self._assemblies]
        )
        self._assembly_mass = self._masses[1:][self._assembly_links]
        self._assembly_index = np.array(self._assembly_links, dtype=np.intp)
        self._total_mass_kg = self._masses.sum()
        # principal inertias (n_links + 1, 3) about each link's inertial frame, base first
        self._inertias = np.array(
            [c.getDynamicsInfo(self._body, j)[2] for j in [-1, *self._all_links]]
        )
        self._assembly_inertia = np.array(
            [c.getDynamicsInfo(self._body, j)[2] for j in self._assembly_links]
        )
        self._before_last_step: AssemblyMotion | None = None
        self._window: MountWindow | None = None
        self._servo_torque_sum = [0.0, 0.0]
        self._servo_steps = 0
        self._motion_at_reading: tuple[int, AssemblyMotion] | None = None
        self._patches = np.array(self.config.floor_patches, dtype=np.float64).reshape(-1, 5)
        self._wheel_mu = [
            (robot.caster_contact if w.is_caster else robot.drive_contact).static_friction
            for w in WHEELS
        ]
        self._default_mu = list(self._wheel_mu)
        self._set_start()

    # --- construction ----------------------------------------------------------------------

    def _make_floor(self) -> int:
        c = self._client
        shape = c.createCollisionShape(pybullet.GEOM_PLANE)
        if self.config.floor_pitch_rad:
            # a ramp: the plane turned about y by -pitch, so that it rises towards +x
            tilt = c.getQuaternionFromEuler([0.0, -self.config.floor_pitch_rad, 0.0])
            plane = c.createMultiBody(
                baseMass=0.0, baseCollisionShapeIndex=shape, baseOrientation=tilt
            )
        else:
            plane = c.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape)
        # Lateral friction combines as a product, rolling and spinning as rolling_a * mu_b +
        # rolling_b * mu_a: a floor with mu = 1 and no rolling friction leaves the wheels' values.
        c.changeDynamics(
            plane, -1, lateralFriction=1.0, rollingFriction=0.0, spinningFriction=0.0, restitution=0
        )
        return int(plane)

    def _load_urdf(self) -> int:
        c = self._client
        g = self.robot.geometry
        fd, path = tempfile.mkstemp(suffix=".urdf", prefix="amr_tool_")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(self.urdf)
            x, y, yaw = self.config.start_xy_yaw
            position = [x, y, g.drive_wheel_radius_m]
            orientation = c.getQuaternionFromEuler([0.0, 0.0, yaw])
            if self.config.floor_pitch_rad:
                # on the ramp: the level pose turned with the floor
                tilt = c.getQuaternionFromEuler([0.0, -self.config.floor_pitch_rad, 0.0])
                position = list(matrix_from_quat_xyzw(np.array(tilt)) @ np.array(position))
                orientation = c.multiplyTransforms([0, 0, 0], tilt, [0, 0, 0], orientation)[1]
            body = c.loadURDF(
                path,
                basePosition=position,
                baseOrientation=orientation,
                flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
            )
        finally:
            os.unlink(path)
        return int(body)

    def _set_contacts(self) -> None:
        c, r = self._client, self.robot
        for wheel, link in zip(WHEELS, self._wheel_links, strict=True):
            contact = r.caster_contact if wheel.is_caster else r.drive_contact
            c.changeDynamics(
                self._body,
                link,
                # pybullet has one Coulomb coefficient: the static one bounds sticking.
                lateralFriction=contact.static_friction,
                # Rolling resistance is the wheel joints' friction (`_resistance_limits_nm`):
                # Bullet's rolling friction on a caster faded to less than half within 5 s of
                # coasting while the swivel had its friction motor (docs/SIMULATOR.md).
                rollingFriction=0.0,
                spinningFriction=0.0,
                contactStiffness=contact.stiffness_n_per_m,
                contactDamping=contact.damping_n_s_per_m,
                restitution=0.0,
            )

    def _resistance_limits_nm(self, points: tuple[tuple[Any, ...], ...]) -> list[float]:
        """Friction torque limit of each wheel's spin joint, `Wheel` order: its bearing friction
        plus the rolling resistance c N r, with N the floor's normal force on the wheel in
        `points` (`getContactPoints` of the last step)."""
        normal = [0.0] * 6
        row = self._wheel_row
        for pt in points:
            i = row.get(pt[3])
            if i is not None:
                normal[i] += pt[9]
        return [
            f + a * n
            for f, a, n in zip(self._spin_friction_nm, self._rolling_arm_m, normal, strict=True)
        ]

    def _set_joint_friction(self) -> None:
        """Bearing friction as a zero-velocity motor of limited torque; this also replaces
        the default velocity motors, which would lock the passive joints. The wheel joints'
        limits are raised by the rolling resistance before every step (`_resistance_limits_nm`)."""
        c, r = self._client, self.robot
        g = r.geometry
        self._spin_joints = self._drive_joints + self._caster_wheel_joints  # `Wheel` order
        self._spin_friction_nm = [r.drive_contact.axle_friction_nm] * 2 + [
            r.caster_contact.axle_friction_nm
        ] * 4
        self._rolling_arm_m = [r.drive_contact.rolling_resistance * g.drive_wheel_radius_m] * 2 + [
            r.caster_contact.rolling_resistance * g.caster_wheel_radius_m
        ] * 4
        frictions = (
            [(j, r.drive_contact.axle_friction_nm) for j in self._drive_joints]
            + [(j, r.caster_contact.swivel_friction_nm) for j in self._swivel_joints]
            + [(j, r.caster_contact.axle_friction_nm) for j in self._caster_wheel_joints]
        )
        for j, friction in frictions:
            c.setJointMotorControl2(
                self._body, j, pybullet.VELOCITY_CONTROL, targetVelocity=0.0, force=friction
            )

    def _mount_assemblies(self) -> list[list[int]]:
        """Links carried by each mount joint (the joint's child and its descendants), `Wheel`
        order: a drive wheel, or a caster's fork and wheel."""
        c = self._client
        parent = {j: c.getJointInfo(self._body, j)[16] for j in range(c.getNumJoints(self._body))}
        out = []
        for mount in self._mount_joints:
            links = []
            for j in parent:
                k = j
                while k != -1 and k != mount:
                    k = parent[k]
                if k == mount:
                    links.append(j)
            out.append(sorted(links))
        return out

    def _set_start(self) -> None:
        c = self._client
        for j, psi in zip(self._swivel_joints, self.config.start_swivel_rad, strict=True):
            c.resetJointState(self._body, j, psi, 0.0)
        self._base_cache = None
        self._links_cache = None

    # --- stepping --------------------------------------------------------------------------

    def _apply_floor_patches(self) -> None:
        """Each wheel's friction from the floor patch under its centre (the description's off
        the patches); changed in the engine only where it changes."""
        states = self._client.getLinkStates(self._body, self._wheel_links)
        xy = np.array([s[0][:2] for s in states])
        p = self._patches
        inside = (
            (xy[:, :1] >= p[:, 0]) & (xy[:, :1] <= p[:, 1])
            & (xy[:, 1:] >= p[:, 2]) & (xy[:, 1:] <= p[:, 3])
        )  # fmt: skip
        for i, link in enumerate(self._wheel_links):
            hits = np.flatnonzero(inside[i])
            mu = float(p[hits[0], 4]) if hits.size else self._default_mu[i]
            if mu != self._wheel_mu[i]:
                self._client.changeDynamics(self._body, link, lateralFriction=mu)
                self._wheel_mu[i] = mu

    def wheel_friction(self) -> np.ndarray:
        """The Coulomb coefficient each wheel has now (6,), `Wheel` order (floor patches)."""
        return np.array(self._wheel_mu)

    def step(self, torques_nm: np.ndarray, n: int = 1) -> None:
        """Apply drive torques [right, left] (N m) for `n` steps; torque mode lasts one step."""
        if self._patches.shape[0]:
            self._apply_floor_patches()
        c = self._client
        forces = [float(torques_nm[0]), float(torques_nm[1])]
        if self._window is not None and n > 0:
            self._window_steps(n, forces)
        else:
            for i in range(n):
                c.setJointMotorControlArray(
                    self._body, self._drive_joints, pybullet.TORQUE_CONTROL, forces=forces
                )
                c.setJointMotorControlArray(
                    self._body,
                    self._spin_joints,
                    pybullet.VELOCITY_CONTROL,
                    targetVelocities=_ZERO_6,
                    forces=self._resistance_limits_nm(self._last_points or ()),
                )
                self._physics_step(last=i == n - 1)
        self.steps += n
        self.t_s = self.steps * self.time_step_s

    def _window_steps(self, n: int, forces: list[float]) -> None:
        """`n` torque-mode steps inside an open mount window: `_physics_step`'s window path
        with the pybullet functions and lists bound once (its calls, in its order)."""
        window = self._window
        assert window is not None
        c, body, plane, joints = self._client, self._body, self._plane, self._drive_joints
        spin_joints, limits = self._spin_joints, self._resistance_limits_nm
        motors, step = c.setJointMotorControlArray, c.stepSimulation
        base_pose, contact_points = c.getBasePositionAndOrientation, c.getContactPoints
        poses, steps_points = window.base_poses.append, window.points.append
        points: tuple[tuple[Any, ...], ...] = self._last_points or ()
        # the pose at which the engine evaluates the first step's contacts: the base state's,
        # when it was read since the last step (the same call's same numbers)
        pose = None if self._base_cache is None else self._base_cache.__dict__["_pose"]
        for _ in range(n):
            motors(body, joints, pybullet.TORQUE_CONTROL, forces=forces)
            motors(
                body,
                spin_joints,
                pybullet.VELOCITY_CONTROL,
                targetVelocities=_ZERO_6,
                forces=limits(points),
            )
            # the pose at which the engine evaluates this step's contacts
            poses(base_pose(body) if pose is None else pose)
            pose = None
            step()
            # (bodyA, bodyB) positional: the keywords cost 1 us a call; the same points
            points = contact_points(body, plane)
            steps_points(points)
        self._before_last_step = None  # the window supersedes it
        self._base_cache = self._links_cache = self._last_point_data = None
        self._last_points = points

    def _physics_step(self, *, last: bool) -> None:
        """One stepSimulation, keeping what the mount readouts need: the assemblies' motion
        before the last step of a `step` call, and the open averaging window's sums."""
        window = self._window
        self._last_point_data = None
        if window is None:
            if last:
                self._before_last_step = self._assembly_motion()  # reads the base: cached
            c = self._client
            c.stepSimulation()
            self._base_cache = self._links_cache = None
            # the next step's rolling resistance needs the normal forces
            self._last_points = c.getContactPoints(self._body, self._plane)
            return
        self._before_last_step = None  # the window supersedes it
        c = self._client
        # the pose at which the engine evaluates this step's contacts
        window.base_poses.append(c.getBasePositionAndOrientation(self._body))
        c.stepSimulation()
        self._base_cache = self._links_cache = None
        # (bodyA, bodyB) positional: the keywords cost 1 us a call; the same points
        self._last_points = points = c.getContactPoints(self._body, self._plane)
        window.points.append(points)

    def step_velocity(self, target_radps: np.ndarray, n: int = 1) -> None:
        """Drive the wheels [right, left] with pybullet's implicit velocity servo, torque limited
        by the motors' max_torque_nm, for `n` steps (open-loop wheel commands)."""
        if self._patches.shape[0]:
            self._apply_floor_patches()
        c = self._client
        limit = self.robot.motors.max_torque_nm
        c.setJointMotorControlArray(
            self._body,
            self._drive_joints,
            pybullet.VELOCITY_CONTROL,
            targetVelocities=[float(target_radps[0]), float(target_radps[1])],
            forces=[limit, limit],
        )
        # The servo is the drive joints' motor: their rolling resistance is an explicit torque
        # against the spin, ramped in over +-_RESISTANCE_RAMP_MPS of rim speed.
        ramp = _RESISTANCE_RAMP_MPS / self.robot.geometry.drive_wheel_radius_m
        spin = [s[1] for s in c.getJointStates(self._body, self._drive_joints)]
        for i in range(n):
            limits = self._resistance_limits_nm(self._last_points or ())
            c.setJointMotorControlArray(
                self._body,
                self._caster_wheel_joints,
                pybullet.VELOCITY_CONTROL,
                targetVelocities=_ZERO_6[:4],
                forces=limits[2:],
            )
            c.setJointMotorControlArray(
                self._body,
                self._drive_joints,
                pybullet.TORQUE_CONTROL,
                forces=[
                    -limit * max(-1.0, min(1.0, w / ramp))
                    for limit, w in zip(limits[:2], spin, strict=True)
                ],
            )
            self._physics_step(last=i == n - 1)
            states = c.getJointStates(self._body, self._drive_joints)
            spin = [states[0][1], states[1][1]]
            self._servo_torque_sum[0] += states[0][3]
            self._servo_torque_sum[1] += states[1][3]
            self._servo_steps += 1
        self.steps += n
        self.t_s = self.steps * self.time_step_s

    def mean_servo_torque_nm(self) -> np.ndarray:
        """Mean torque the velocity servo applied [right, left] over the `step_velocity` steps
        since the last call (the mount readouts' averaging, so that effort and mount torques
        describe the same interval; the servo's torque varies from step to step); then
        restarts. Before any such step: the last step's value."""
        if self._servo_steps == 0:
            return self.applied_drive_torque_nm()
        mean = np.array(self._servo_torque_sum) / self._servo_steps
        self._servo_torque_sum = [0.0, 0.0]
        self._servo_steps = 0
        return mean

    def applied_drive_torque_nm(self) -> np.ndarray:
        """Torque the velocity servo applied in the last step, [right, left] (0 in torque mode)."""
        states = self._client.getJointStates(self._body, self._drive_joints)
        return np.array([s[3] for s in states])

    def step_bare(self, n: int, torques_nm: np.ndarray | None = None) -> None:
        """`n` bare `stepSimulation` calls (benchmark reference), each after the drive torque
        command [right, left] if given (torque mode lasts one step); no readouts."""
        c = self._client
        if torques_nm is None:
            for _ in range(n):
                c.stepSimulation()
        else:
            forces = [float(torques_nm[0]), float(torques_nm[1])]
            for _ in range(n):
                c.setJointMotorControlArray(
                    self._body, self._drive_joints, pybullet.TORQUE_CONTROL, forces=forces
                )
                c.stepSimulation()
        self._base_cache = self._links_cache = self._last_points = self._last_point_data = None
        self._before_last_step = None
        self._window = None
        self.steps += n
        self.t_s = self.steps * self.time_step_s

    def settle(self, duration_s: float) -> None:
        """Let the robot sink into its compliant contacts with zero torque; time restarts at 0.
        On a ramp the drive wheels are held at zero speed instead (it would roll back)."""
        if self.config.floor_pitch_rad:
            self.step_velocity(np.zeros(2), round(duration_s / self.time_step_s))
            self._servo_torque_sum = [0.0, 0.0]
            self._servo_steps = 0
        else:
            self.step(np.zeros(2), round(duration_s / self.time_step_s))
        self._motion_at_reading = None
        self.steps = 0
        self.t_s = 0.0

    def launch(self, speed_mps: float) -> None:
        """Set the robot rolling along its x axis at `speed_mps` (a coast-down's start): every
        link moves with the base, each wheel spins at speed / radius (no slip; casters at
        psi = 0 or pi roll with it)."""
        c, g = self._client, self.robot.geometry
        _, quat = c.getBasePositionAndOrientation(self._body)
        forward = matrix_from_quat_xyzw(np.array(quat))[:, 0] * speed_mps
        c.resetBaseVelocity(self._body, forward.tolist(), [0.0, 0.0, 0.0])
        for j in self._drive_joints:
            angle = c.getJointState(self._body, j)[0]
            c.resetJointState(self._body, j, angle, speed_mps / g.drive_wheel_radius_m)
        swivels = self.joints().swivel_rad
        for j, psi in zip(self._caster_wheel_joints, swivels, strict=True):
            angle = c.getJointState(self._body, j)[0]
            rate = np.cos(psi) * speed_mps / g.caster_wheel_radius_m
            c.resetJointState(self._body, j, angle, float(rate))
        self._base_cache = self._links_cache = None

    # --- readouts --------------------------------------------------------------------------

    def base_state(self) -> BaseState:
        """The base's pose and velocity now; read once per physics step (a control period
        asks for it several times), its arrays read-only so the shared copy stays exact."""
        if self._base_cache is None:
            self._base_cache = self._read_base_state()
        return self._base_cache

    def _read_base_state(self) -> BaseState:
        c = self._client
        pose = c.getBasePositionAndOrientation(self._body)
        com, quat = pose
        v_com, w = c.getBaseVelocity(self._body)
        # one array [com, quat_xyzw, v_com, w] (13,) and one for what is computed from it
        # (`base_state_kernel`), their parts read-only views
        raw = np.array((*com, *quat, *v_com, *w))
        raw.setflags(write=False)
        out = np.empty(21)
        base_state_kernel(raw, self._base_inertial_offset_m, out)
        out.setflags(write=False)
        state = ReadBaseState(
            position_m=out[9:12],
            quat_xyzw=raw[3:7],
            linear_velocity_mps=out[15:18],
            angular_velocity_radps=out[18:21],
            linear_velocity_world_mps=out[12:15],
            angular_velocity_world_radps=raw[10:13],
        )
        # what map_from_base would compute from quat_xyzw; the whole array for the kernels
        state.__dict__["_rot"] = out[0:9].reshape(3, 3)
        state.__dict__["_packed"] = out
        # pybullet's (com, quat_xyzw) tuples (a mount window's first pose) and the raw array
        state.__dict__["_pose"] = pose
        state.__dict__["_raw"] = raw
        return state

    def point_velocity_world_mps(self, point_m: np.ndarray) -> np.ndarray:
        """Velocity (3,) in map axes of a point fixed in base_link (`point_m`, (3,)), now:
        v + w x (map_from_base @ point), as the IMU model needs it."""
        out = np.array(self.base_state().angular_velocity_world_radps)
        point_velocity_kernel(self._packed_base_state(), np.asarray(point_m, dtype=np.float64), out)
        return out

    def _packed_base_state(self) -> np.ndarray:
        """The base state now as `base_state_kernel` writes it, (21,)."""
        packed: np.ndarray = self.base_state().__dict__["_packed"]
        return packed

    def joints(self) -> JointReadout:
        states = self._client.getJointStates(self._body, self._mount_joints)
        position = np.array([s[0] for s in states])  # drive [right, left], then swivels
        velocity = np.array([s[1] for s in states])
        return JointReadout(
            drive_position_rad=position[:2],
            drive_velocity_radps=velocity[:2],
            swivel_rad=position[2:],
            swivel_velocity_radps=velocity[2:],
        )

    def _assembly_motion(self) -> AssemblyMotion:
        """Positions and momenta of the wheel-assembly links and the mount points, now."""
        n = self._assembly_index.shape[0]
        com, momentum, spin, mount = (
            np.empty((n, 3)),
            np.empty((n, 3)),
            np.empty((n, 3)),
            np.empty((6, 3)),
        )
        assembly_motion_kernel(
            self._link_states(),
            self._assembly_index,
            self._assembly_inertia,
            self._assembly_mass,
            self._packed_base_state(),
            self._mount_pos_m,
            com,
            momentum,
            spin,
            mount,
        )
        return AssemblyMotion(com_m=com, momentum_nsec=momentum, spin_nms=spin, mount_m=mount)

    def _link_states(self) -> np.ndarray:
        """Every link's [CoM (3), quat_xyzw (4), linear (3) and angular (3) velocity] in map,
        (n_links, 13), now; one `getLinkStates` a physics step for the mount readouts and the
        CoM (positions with and without computeLinkVelocity are the same numbers)."""
        if self._links_cache is None:
            # without computeForwardKinematics pybullet returns the link poses and velocities
            # from before the last step's integration, one step behind the base
            states = self._client.getLinkStates(
                self._body, self._all_links, computeLinkVelocity=1, computeForwardKinematics=1
            )
            self._links_cache = np.fromiter(
                chain.from_iterable(chain.from_iterable(map(_LINK_FIELDS, states))),
                dtype=np.float64,
                count=13 * len(states),
            ).reshape(len(states), 13)
        return self._links_cache

    def start_mount_window(self) -> None:
        """Average the next `mount_wrenches` over the physics steps from now on (a force
        sensor's anti-aliasing: 100 Hz point samples would alias whatever the contact forces
        do between them into the readings)."""
        start = self._motion_at_reading
        if start is None or start[0] != self.steps:
            start = (self.steps, self._assembly_motion())
        self._window = MountWindow(start=start[1], base_poses=[], points=[])

    def _window_contacts(self, window: MountWindow) -> tuple[np.ndarray, np.ndarray]:
        """Mean contact force (6, 3) over the window's steps, and the mean of its moment about
        each step's mount points (6, 3), map axes."""
        n_steps = len(window.points)
        force = np.zeros((6, 3))
        moment = np.zeros((6, 3))
        counts = np.fromiter(map(len, window.points), dtype=np.int64, count=n_steps)
        n_points = int(counts.sum())
        if n_points:
            data = point_rows(window.points, n_points)  # about 100-200 points
            poses = np.fromiter(  # [com, quat_xyzw] of each step
                chain.from_iterable(chain.from_iterable(window.base_poses)),
                dtype=np.float64,
                count=7 * n_steps,
            ).reshape(n_steps, 7)
            window_sums_kernel(
                data,
                counts,
                poses,
                self._base_inertial_offset_m,
                self._mount_pos_m,
                self._row_of_link,
                force,
                moment,
            )
            if window.points[-1] is self._last_points:  # the step `contacts` would read
                self._last_point_data = data[n_points - int(counts[-1]) :]
        return force / n_steps, moment / n_steps

    def mount_wrenches(self) -> MountWrenches:
        """What each wheel assembly applies to the chassis at its mount point, base_link axes.

        Newton-Euler of each assembly (drive wheel; caster fork + wheel): the floor's contact
        forces and the assemblies' weight, less the rate of change of their momentum and
        angular momentum, by finite differences of what the engine integrated (exact to the
        solver's precision). Over the last physics step, or, after `start_mount_window`, the
        mean over every step since (which closes the window). pybullet's own joint
        force/torque sensors are not used: their second ("constraint") articulated-body pass
        adds every link's velocity-product terms (m w x v, Coriolis) and damping a second
        time, so a spinning wheel's reading is off by about 0.87 m w x v (straight at 2 m/s
        the six vertical mount loads summed to 27.7 of 60 kg; docs/SIMULATOR.md). Before the
        first step the assemblies are taken as unaccelerated.
        """
        now = self._assembly_motion()
        self._motion_at_reading = (self.steps, now)  # the start of a window opened next
        window, self._window = self._window, None
        if window is not None and window.points:
            before = window.start
            duration = len(window.points) * self.time_step_s
            force, torque = self._window_contacts(window)
            # the arms change little over a window (a caster's swivel): their mean
            mean_arm = True
        else:
            before = self._before_last_step or now
            duration = self.time_step_s
            force, moment = self._contact_force_and_moment()
            # forces and moments at the start of the step, when the engine evaluated them
            torque = moment - cross(before.mount_m, force)
            mean_arm = False
        # + the assemblies' weight - their momentum's rate of change, and the moments
        assembly_wrench_kernel(
            before.com_m,
            before.mount_m,
            now.com_m,
            now.mount_m,
            mean_arm,
            before.momentum_nsec,
            now.momentum_nsec,
            before.spin_nms,
            now.spin_nms,
            duration,
            self._assembly_mass,
            self._assembly_row,
            _GRAVITY_MAP_MPS2,
            force,
            torque,
            self._packed_base_state(),
            force_base := np.empty((6, 3)),
            torque_base := np.empty((6, 3)),
        )
        return MountWrenches(force_n=force_base, torque_nm=torque_base)

    def _contact_force_and_moment(self) -> tuple[np.ndarray, np.ndarray]:
        """Floor-on-wheel force (6, 3) and its moment about the world origin (6, 3), in map
        axes, from every contact point of the last step."""
        points = self._client.getContactPoints(bodyA=self._body, bodyB=self._plane)
        force = np.zeros((6, 3))
        moment = np.zeros((6, 3))
        rows = [self._wheel_row.get(pt[3]) for pt in points]
        keep = [i for i, row in enumerate(rows) if row is not None]
        if keep:
            idx = np.array([rows[i] for i in keep])
            p, f, _ = point_forces([points[i] for i in keep])
            np.add.at(force, idx, f)
            np.add.at(moment, idx, cross(p, f))
        return force, moment

    def contacts(self) -> Contacts:
        """Floor-on-wheel forces from `getContactPoints`, summed per wheel, in base_link axes."""
        data = self._last_point_data  # converted by this step's mount reading
        if data is None:
            points = self._last_points  # the window keeps each step's points
            if points is None:
                points = self._client.getContactPoints(self._body, self._plane)
            data = point_rows((points,), len(points))
        force, point = np.empty((6, 3)), np.empty((6, 3))
        n_points = np.zeros(6, dtype=np.int64)
        contact_sums_kernel(
            data, self._row_of_link, self._packed_base_state(), force, point, n_points
        )
        return Contacts(force_n=force, point_m=point, n_points=n_points)

    def com_in_base_m(self) -> np.ndarray:
        """True centre of mass of the whole robot (every link) in base_link, shape (3,)."""
        base = self.base_state()
        # link CoMs (inertial frames) in world, one (n + 1, 3) array; the base's from the
        # base state's reading (getBasePositionAndOrientation of this step)
        com_world = np.empty((len(self._all_links) + 1, 3))
        com_world[0] = base.__dict__["_raw"][0:3]
        com_world[1:] = self._link_states()[:, 0:3]
        com = self._masses @ com_world / self._total_mass_kg
        return np.asarray(base.map_from_base.T @ (com - base.position_m))

    def energy_j(self) -> tuple[float, float]:
        """Kinetic energy of every link (translation and rotation about its CoM) and the
        potential energy m g z of their CoMs above the map origin, now, in J."""
        c = self._client
        com, quat = c.getBasePositionAndOrientation(self._body)
        v, w = c.getBaseVelocity(self._body)
        states = [(com, quat, v, w)] + [
            (row[0:3], row[3:7], row[7:10], row[10:13]) for row in self._link_states()
        ]
        kinetic = potential = 0.0
        for mass, inertia, (p, q, lin, ang) in zip(
            self._masses, self._inertias, states, strict=True
        ):
            w_body = matrix_from_quat_xyzw(np.asarray(q)).T @ np.asarray(ang)
            kinetic += 0.5 * mass * float(np.dot(lin, lin)) + 0.5 * float(inertia @ w_body**2)
            potential += mass * GRAVITY_MPS2 * float(p[2])
        return kinetic, potential

    @property
    def mount_positions_m(self) -> np.ndarray:
        """Mount points in base_link, (6, 3), `Wheel` order."""
        return self._mount_pos_m.copy()

    def close(self) -> None:
        self._client.disconnect()

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
