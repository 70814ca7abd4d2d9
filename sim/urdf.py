"""Generate the URDF of a robot from its description; no number in the output is hand-written.

Link tree (names from `datasets/topics.py` and `Wheel.label`)::

    base_link (chassis box, inertial at chassis_com_m)
    ├── right_wheel_joint / left_wheel_joint   continuous, axis y, at the axle centre
    │   └── right_drive / left_drive           cylinder, spin axis y
    ├── <caster>_swivel_joint                  continuous, axis z, at the pivot (mount position)
    │   └── <caster>_fork                      carries the axle caster_trail_m behind the pivot
    │       └── <caster>_wheel_joint           continuous, axis y
    │           └── <caster>_wheel             cylinder, spin axis y
    └── payload_joint (fixed)                  only when the robot carries a payload
        └── payload                            box of size_m, CoM at payload_com_m

Every wheel is drawn as a cylinder and collides as a sphere of its radius centred on its axle:
one contact point, directly below the axle and on the wheel's mid-plane, refreshed every step
(a cylinder's persistent contact points lag behind the axle and push the wheel forward; see
"Energy and dissipation" in docs/SIMULATOR.md).
"""

from __future__ import annotations

from xml.sax.saxutils import quoteattr

import numpy as np

from amr_tool.datasets.robot import (
    CASTERS,
    DRIVE_WHEELS,
    Robot,
    Wheel,
    mount_position_m,
    payload_com_m,
)
from amr_tool.datasets.topics import BASE_FRAME, caster_wheel_joint, drive_joint, swivel_joint

PAYLOAD_LINK = "payload"
PAYLOAD_JOINT = "payload_joint"

# A URDF cylinder's axis is its local z; rolling about y needs a quarter turn about x.
_CYLINDER_ALONG_Y_RPY = (np.pi / 2, 0.0, 0.0)


def fork_link(wheel: Wheel) -> str:
    return f"{wheel.label}_fork"


def caster_wheel_link(wheel: Wheel) -> str:
    return f"{wheel.label}_wheel"


def drive_link(wheel: Wheel) -> str:
    return wheel.label


def caster_axle_in_pivot_m(robot: Robot) -> np.ndarray:
    """Caster axle relative to its swivel pivot, in the fork frame at psi = 0, shape (3,).

    Trailing: the axle is caster_trail_m behind (-x) the pivot, and at the caster-wheel radius
    above the floor.
    """
    g = robot.geometry
    return np.array([-g.caster_trail_m, 0.0, g.caster_wheel_radius_m - g.caster_pivot_height_m])


def _f(x: float) -> str:
    return repr(float(x))


def _xyz(v: np.ndarray | tuple[float, ...]) -> str:
    return " ".join(_f(x) for x in v)


def _inertial(mass_kg: float, com: np.ndarray, inertia: tuple[float, float, float]) -> str:
    ixx, iyy, izz = inertia
    return (
        f'    <inertial><origin xyz="{_xyz(com)}" rpy="0 0 0"/><mass value="{_f(mass_kg)}"/>'
        f'<inertia ixx="{_f(ixx)}" ixy="0" ixz="0" iyy="{_f(iyy)}" iyz="0" izz="{_f(izz)}"/>'
        "</inertial>\n"
    )


def _shape(kind: str, xyz: np.ndarray, rpy: tuple[float, ...], geometry: str) -> str:
    return (
        f'    <{kind}><origin xyz="{_xyz(xyz)}" rpy="{_xyz(rpy)}"/>'
        f"<geometry>{geometry}</geometry></{kind}>\n"
    )


def _link(
    name: str,
    inertial: str,
    geometry: str,
    xyz: np.ndarray,
    rpy: tuple[float, ...],
    *,
    collide: bool = True,
    collision: str | None = None,
) -> str:
    """A link; it collides with `collision` (default: its visual `geometry`) if `collide`."""
    body = inertial + _shape("visual", xyz, rpy, geometry)
    if collide:
        body += _shape("collision", xyz, rpy, geometry if collision is None else collision)
    return f"  <link name={quoteattr(name)}>\n{body}  </link>\n"


def _joint(kind: str, name: str, parent: str, child: str, xyz: np.ndarray, axis: str) -> str:
    axis_tag = f'<axis xyz="{axis}"/>' if axis else ""
    return (
        f"  <joint name={quoteattr(name)} type={quoteattr(kind)}>"
        f'<parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{_xyz(xyz)}" rpy="0 0 0"/>{axis_tag}</joint>\n'
    )


def robot_urdf(robot: Robot) -> str:
    """URDF text of `robot`, casters in their neutral (trailing) pose at psi = 0.

    Frames: base_link is the URDF root, origin o' (drive-axle midpoint), REP 103 axes.
    Inertias are principal, about each body's own centre of mass, from `robot.mass`.
    """
    g, m = robot.geometry, robot.mass
    zero = np.zeros(3)
    parts = [f'<?xml version="1.0"?>\n<robot name={quoteattr(robot.name)}>\n']

    sx, sy, sz = g.chassis_size_m
    parts.append(
        _link(
            BASE_FRAME,
            _inertial(m.chassis_kg, np.asarray(m.chassis_com_m), m.chassis_inertia_kgm2),
            f'<box size="{_xyz((sx, sy, sz))}"/>',
            np.asarray(g.chassis_center_m),
            (0.0, 0.0, 0.0),
        )
    )

    drive_geom = (
        f'<cylinder radius="{_f(g.drive_wheel_radius_m)}" length="{_f(g.drive_wheel_width_m)}"/>'
    )
    drive_collision = f'<sphere radius="{_f(g.drive_wheel_radius_m)}"/>'
    for wheel in DRIVE_WHEELS:
        link = drive_link(wheel)
        parts.append(
            _link(
                link,
                _inertial(m.drive_wheel_kg, zero, m.drive_wheel_inertia_kgm2),
                drive_geom,
                zero,
                _CYLINDER_ALONG_Y_RPY,
                collision=drive_collision,
            )
        )
        parts.append(
            _joint(
                "continuous",
                drive_joint(wheel),
                BASE_FRAME,
                link,
                mount_position_m(robot, wheel),
                "0 1 0",
            )
        )

    caster_geom = (
        f'<cylinder radius="{_f(g.caster_wheel_radius_m)}" length="{_f(g.caster_wheel_width_m)}"/>'
    )
    caster_collision = f'<sphere radius="{_f(g.caster_wheel_radius_m)}"/>'
    axle = caster_axle_in_pivot_m(robot)
    # The fork is drawn as a strut from pivot to axle; it has no collision shape (only wheels
    # touch the floor, and pybullet ignores collisions between links of one body anyway).
    strut_len = float(np.linalg.norm(axle))
    strut_pitch = float(np.arctan2(axle[0], axle[2]))  # tilt the z-axis strut onto the axle
    strut_geom = f'<box size="0.01 {_f(g.caster_wheel_width_m)} {_f(strut_len)}"/>'
    for wheel in CASTERS:
        fork, cwheel = fork_link(wheel), caster_wheel_link(wheel)
        parts.append(
            _link(
                fork,
                _inertial(m.caster_fork_kg, zero, m.caster_fork_inertia_kgm2),
                strut_geom,
                axle / 2,
                (0.0, strut_pitch, 0.0),
                collide=False,
            )
        )
        parts.append(
            _joint(
                "continuous",
                swivel_joint(wheel),
                BASE_FRAME,
                fork,
                mount_position_m(robot, wheel),
                "0 0 1",
            )
        )
        parts.append(
            _link(
                cwheel,
                _inertial(m.caster_wheel_kg, zero, m.caster_wheel_inertia_kgm2),
                caster_geom,
                zero,
                _CYLINDER_ALONG_Y_RPY,
                collision=caster_collision,
            )
        )
        parts.append(_joint("continuous", caster_wheel_joint(wheel), fork, cwheel, axle, "0 1 0"))

    p = robot.payload
    if p is not None:
        com = payload_com_m(robot)
        assert com is not None
        px, py, pz = p.size_m
        # Box inertia about its centre: m (b^2 + c^2) / 12 and permutations.
        inertia = (
            p.mass_kg * (py**2 + pz**2) / 12,
            p.mass_kg * (px**2 + pz**2) / 12,
            p.mass_kg * (px**2 + py**2) / 12,
        )
        parts.append(
            _link(
                PAYLOAD_LINK,
                _inertial(p.mass_kg, zero, inertia),
                f'<box size="{_xyz((px, py, pz))}"/>',
                zero,
                (0.0, 0.0, 0.0),
            )
        )
        parts.append(_joint("fixed", PAYLOAD_JOINT, BASE_FRAME, PAYLOAD_LINK, com, ""))

    parts.append("</robot>\n")
    return "".join(parts)
