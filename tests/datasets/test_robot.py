"""Robot descriptions: every kind of bad value names its key and its file; to_toml round trips."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from amr_tool.datasets.robot import (
    FORMAT_VERSION,
    Payload,
    builtin_robot_path,
    com_in_base_m,
    load_robot,
    parse_robot,
    rigid_bodies,
    thesis_robot,
    to_toml,
    total_mass_kg,
)
from amr_tool.errors import RobotDescriptionError

THESIS_TEXT = builtin_robot_path().read_text(encoding="utf-8")


def _edit(pattern: str, replacement: str, text: str = THESIS_TEXT) -> str:
    """Replace one line of the thesis robot's TOML (the pattern must match exactly once)."""
    new, n = re.subn(pattern, replacement, text, count=1, flags=re.MULTILINE)
    assert n == 1, pattern
    return new


def _error(tmp_path: Path, text: str) -> RobotDescriptionError:
    path = tmp_path / "robot.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(RobotDescriptionError) as exc:
        load_robot(path)
    assert str(path) in str(exc.value)  # every message names the file
    return exc.value


@pytest.mark.parametrize(
    ("pattern", "replacement", "key", "words"),
    [
        # unknown key
        (
            r"^tray_top_m = .*$",
            "tray_top_m = 0.05\ntray_colour = 3",
            "geometry.tray_colour",
            "not a known key",
        ),
        (r"^name = .*$", 'name = "x"\nwheels = 6', "wheels", "not a known key"),
        # missing key
        (r"^caster_trail_m = .*$", "", "geometry.caster_trail_m", "missing"),
        (r"^rate_hz = 200.0$", "", "sensors.imu.rate_hz", "missing"),
        # wrong type
        (r"^chassis_kg = .*$", 'chassis_kg = "sixty"', "mass.chassis_kg", "must be a number"),
        (
            r"^counts_per_rev = .*$",
            "counts_per_rev = 16384.5",
            "sensors.encoders.counts_per_rev",
            "whole number",
        ),
        (
            r"^static_friction = 0.40 .*$",
            "static_friction = true",
            "drive_contact.static_friction",
            "must be a number",
        ),
        (
            r"^position_m = \[0.10.*$",
            "position_m = [0.1, 0.0]",
            "sensors.imu.position_m",
            "list of 3",
        ),
        (r"^name = .*$", "name = 5", "name", "must be a string"),
        # negative or zero
        (
            r"^drive_wheel_radius_m = .*$",
            "drive_wheel_radius_m = -0.1",
            "geometry.drive_wheel_radius_m",
            "must be positive",
        ),
        (
            r"^rate_hz = 100.0\ncounts",
            "rate_hz = 0.0\ncounts",
            "sensors.encoders.rate_hz",
            "must be positive",
        ),
        (
            r"^noise_std_n = .*$",
            "noise_std_n = -0.5",
            "sensors.force.noise_std_n",
            "zero or positive",
        ),
        (
            r"^chassis_size_m = .*$",
            "chassis_size_m = [1.4, -0.6, 0.05]",
            "geometry.chassis_size_m",
            "must be positive",
        ),
        # impossible values
        (
            r"^caster_pivot_height_m = .*$",
            "caster_pivot_height_m = 0.03",
            "geometry.caster_pivot_height_m",
            "above the caster axle",
        ),
        (
            r"^kinetic_friction = 0.38 .*$",
            "kinetic_friction = 0.5",
            "drive_contact.kinetic_friction",
            "must not exceed",
        ),
        (r"^max_torque_nm = .*$", "max_torque_nm = nan", "motors.max_torque_nm", "finite"),
        # newer format
        (
            r"^format_version = .*$",
            f"format_version = {FORMAT_VERSION + 1}",
            "format_version",
            "newer",
        ),
    ],
)
def test_bad_values_name_key_and_file(
    tmp_path: Path, pattern: str, replacement: str, key: str, words: str
) -> None:
    exc = _error(tmp_path, _edit(pattern, replacement))
    assert exc.key == key
    assert f"'{key}'" in str(exc)
    assert words in str(exc)


def test_a_table_given_as_a_number_is_rejected(tmp_path: Path) -> None:
    text = _edit(r"^\[motors\]\nmax_torque_nm = .*\nmax_wheel_speed_radps = .*$", "")
    exc = _error(tmp_path, _edit(r"^name = .*$", 'name = "x"\nmotors = 3', text))
    assert exc.key == "motors" and "must be a table" in str(exc)


def test_payload_off_the_tray_is_rejected(tmp_path: Path) -> None:
    text = (
        THESIS_TEXT
        + "\n[payload]\nmass_kg = 20.0\nposition_m = [0.9, 0.0]\nsize_m = [0.3, 0.3, 0.2]\n"
    )
    exc = _error(tmp_path, text)
    assert exc.key == "payload.position_m" and "off the tray" in str(exc)


def test_missing_file_and_bad_syntax(tmp_path: Path) -> None:
    with pytest.raises(RobotDescriptionError, match="does not exist") as exc:
        load_robot(tmp_path / "nope.toml")
    assert str(tmp_path / "nope.toml") in str(exc.value)
    exc_syntax = _error(tmp_path, "name = \n")
    assert exc_syntax.key == "(syntax)"


def test_to_toml_round_trips() -> None:
    robot = thesis_robot()
    again = parse_robot(to_toml(robot))
    assert again == robot
    loaded = robot.with_payload(
        Payload(mass_kg=20.0, position_m=(0.4, 0.2), size_m=(0.3, 0.3, 0.2))
    )
    assert parse_robot(loaded.source) == loaded
    assert parse_robot(to_toml(loaded)).payload == loaded.payload
    # A string with quotes and backslashes survives too.
    odd = dataclasses.replace(robot, description='say "hi" \\ bye')
    assert parse_robot(to_toml(odd)).description == odd.description


def test_payload_moves_the_centre_of_mass_by_the_lever_rule() -> None:
    robot = thesis_robot()
    m0, c0 = total_mass_kg(robot), com_in_base_m(robot)
    payload = Payload(mass_kg=20.0, position_m=(0.4, 0.2), size_m=(0.3, 0.3, 0.2))
    loaded = robot.with_payload(payload)
    c1 = com_in_base_m(loaded)
    p = np.array([0.4, 0.2, robot.geometry.tray_top_m + 0.1])
    np.testing.assert_allclose(c1, (m0 * c0 + 20.0 * p) / (m0 + 20.0), atol=1e-12)
    assert total_mass_kg(loaded) == pytest.approx(m0 + 20.0)
    assert sum(1 for name, _, _ in rigid_bodies(loaded) if name == "payload") == 1


def test_swivel_encoders_are_optional_and_off_by_default() -> None:
    """The key may be absent (false, and then not written, so existing logs' descriptions stay
    the same text); true reads back; anything but a boolean is an error naming the key."""
    import dataclasses

    from amr_tool.datasets.robot import RobotDescriptionError, parse_robot, to_toml

    robot = thesis_robot()
    assert robot.sensors.swivel_encoders is False
    assert "swivel_encoders" not in to_toml(robot)
    with_enc = dataclasses.replace(
        robot, sensors=dataclasses.replace(robot.sensors, swivel_encoders=True)
    )
    text = to_toml(with_enc)
    assert "swivel_encoders = true" in text
    assert parse_robot(text).sensors.swivel_encoders is True
    with pytest.raises(RobotDescriptionError, match=re.escape("sensors.swivel_encoders")):
        parse_robot(text.replace("swivel_encoders = true", "swivel_encoders = 1"))
