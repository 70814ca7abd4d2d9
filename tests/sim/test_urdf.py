"""The generated URDF against the robot description, read back with an XML parser."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from amr_tool.datasets.robot import (
    CASTERS,
    DRIVE_WHEELS,
    Payload,
    com_in_base_m,
    mount_position_m,
    thesis_robot,
    total_mass_kg,
)
from amr_tool.datasets.topics import caster_wheel_joint, drive_joint, swivel_joint
from amr_tool.sim.urdf import robot_urdf

pytestmark = pytest.mark.sim


def _vec(text: str) -> np.ndarray:
    return np.array([float(v) for v in text.split()])


def _parse(robot):
    root = ET.fromstring(robot_urdf(robot))
    links = {link.get("name"): link for link in root.findall("link")}
    joints = {j.get("name"): j for j in root.findall("joint")}
    return links, joints


def _robot():
    payload = Payload(mass_kg=20.0, position_m=(0.4, 0.2), size_m=(0.3, 0.3, 0.2))
    return thesis_robot().with_payload(payload)


def test_joint_tree_names_and_axes():
    links, joints = _parse(_robot())
    for wheel in DRIVE_WHEELS:
        j = joints[drive_joint(wheel)]
        assert j.get("type") == "continuous"
        assert j.find("parent").get("link") == "base_link"
        np.testing.assert_array_equal(_vec(j.find("axis").get("xyz")), [0, 1, 0])
        np.testing.assert_allclose(
            _vec(j.find("origin").get("xyz")), mount_position_m(_robot(), wheel)
        )
    for wheel in CASTERS:
        sw = joints[swivel_joint(wheel)]
        assert sw.get("type") == "continuous"
        np.testing.assert_array_equal(_vec(sw.find("axis").get("xyz")), [0, 0, 1])
        np.testing.assert_allclose(
            _vec(sw.find("origin").get("xyz")), mount_position_m(_robot(), wheel)
        )
        cw = joints[caster_wheel_joint(wheel)]
        assert cw.find("parent").get("link") == sw.find("child").get("link")
        np.testing.assert_array_equal(_vec(cw.find("axis").get("xyz")), [0, 1, 0])
    assert joints["payload_joint"].get("type") == "fixed"
    assert len(joints) == 2 + 8 + 1 and len(links) == 1 + 2 + 8 + 1


def test_casters_trail_behind_the_pivot_at_the_wheel_radius():
    robot = _robot()
    g = robot.geometry
    _, joints = _parse(robot)
    for wheel in CASTERS:
        axle = _vec(joints[caster_wheel_joint(wheel)].find("origin").get("xyz"))
        pivot = mount_position_m(robot, wheel)
        # Trailing: axle behind the pivot by the trail; axle height above the floor = r_c.
        assert axle[0] == pytest.approx(-g.caster_trail_m)
        assert axle[1] == 0.0
        floor_z = -g.drive_wheel_radius_m
        assert pivot[2] + axle[2] - floor_z == pytest.approx(g.caster_wheel_radius_m)


def test_every_wheel_collides_as_a_sphere_on_its_axle_and_looks_like_a_cylinder():
    """A sphere of the wheel's radius centred on the axle touches the floor at one point below
    the axle, on the wheel's mid-plane (docs/SIMULATOR.md, "Energy and dissipation")."""
    robot = _robot()
    g = robot.geometry
    links, _ = _parse(robot)
    for name, radius, width in [
        ("right_drive", g.drive_wheel_radius_m, g.drive_wheel_width_m),
        ("left_drive", g.drive_wheel_radius_m, g.drive_wheel_width_m),
        *[(f"{w.label}_wheel", g.caster_wheel_radius_m, g.caster_wheel_width_m) for w in CASTERS],
    ]:
        sphere = links[name].find("collision/geometry/sphere")
        assert sphere is not None, name
        assert float(sphere.get("radius")) == radius
        np.testing.assert_array_equal(_vec(links[name].find("collision/origin").get("xyz")), 0)
        assert links[name].find("collision/geometry/cylinder") is None
        cyl = links[name].find("visual/geometry/cylinder")
        assert float(cyl.get("radius")) == radius and float(cyl.get("length")) == width


def test_masses_and_centre_of_mass_match_the_description():
    robot = _robot()
    links, joints = _parse(robot)
    # Link origins in base_link with every caster neutral: walk the (two-level) joint tree.
    origin = {"base_link": np.zeros(3)}
    for _ in range(3):
        for j in joints.values():
            parent, child = j.find("parent").get("link"), j.find("child").get("link")
            if parent in origin:
                origin[child] = origin[parent] + _vec(j.find("origin").get("xyz"))
    masses, coms = [], []
    for name, link in links.items():
        inertial = link.find("inertial")
        masses.append(float(inertial.find("mass").get("value")))
        coms.append(origin[name] + _vec(inertial.find("origin").get("xyz")))
    masses = np.array(masses)
    assert masses.sum() == pytest.approx(total_mass_kg(robot))
    np.testing.assert_allclose(
        masses @ np.array(coms) / masses.sum(), com_in_base_m(robot), atol=1e-12
    )
    inertia = links["base_link"].find("inertial/inertia")
    assert float(inertia.get("iyy")) == robot.mass.chassis_inertia_kgm2[1]


def test_unloaded_robot_has_no_payload_link():
    links, joints = _parse(thesis_robot())
    assert "payload" not in links and "payload_joint" not in joints
