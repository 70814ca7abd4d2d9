"""Fixtures several test folders share."""

from __future__ import annotations

from collections.abc import Callable

import pytest

# TurtleBot3 Waffle's published figures (its README and e-manual): wheel radius 0.033 m,
# wheel separation 0.287 m.
TB3_RADIUS_M, TB3_SEPARATION_M = 0.033, 0.287


def _turtlebot3_urdf(imu_bracket: str = "") -> str:
    """A URDF shaped like the TurtleBot3 Waffle's (root base_footprint, wheels on base_link,
    casters as fixed spheres, imu_link on a fixed joint), with its published wheel figures."""
    half = TB3_SEPARATION_M / 2
    wheel = """
  <link name="wheel_{side}_link">
    <visual><origin xyz="0 0 0" rpy="1.57 0 0"/><geometry><mesh filename="tire.stl"/></geometry>
    </visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder length="0.018" radius="{r}"/></geometry></collision>
  </link>
  <joint name="wheel_{side}_joint" type="continuous">
    <parent link="base_link"/><child link="wheel_{side}_link"/>
    <origin xyz="0.0 {y} 0.023" rpy="-1.57 0 0"/><axis xyz="0 0 1"/>
  </joint>"""
    imu = (
        imu_bracket
        or """
  <joint name="imu_joint" type="fixed">
    <parent link="base_link"/><child link="imu_link"/><origin xyz="-0.032 0 0.068" rpy="0 0 0"/>
  </joint>
  <link name="imu_link"/>"""
    )
    return f"""<?xml version="1.0" ?>
<robot name="turtlebot3_waffle">
  <link name="base_footprint"/>
  <joint name="base_joint" type="fixed">
    <parent link="base_footprint"/><child link="base_link"/>
    <origin xyz="0 0 0.010" rpy="0 0 0"/>
  </joint>
  <link name="base_link">
    <visual><origin xyz="-0.064 0 0.0" rpy="0 0 0"/>
      <geometry><box size="0.266 0.266 0.094"/></geometry></visual>
  </link>
  {wheel.format(side="left", y=half, r=TB3_RADIUS_M)}
  {wheel.format(side="right", y=-half, r=TB3_RADIUS_M)}
  <joint name="caster_back_right_joint" type="fixed">
    <parent link="base_link"/><child link="caster_back_right_link"/>
    <origin xyz="-0.177 -0.064 -0.004" rpy="-1.57 0 0"/>
  </joint>
  <link name="caster_back_right_link">
    <collision><geometry><sphere radius="0.005"/></geometry></collision>
  </link>
  {imu}
</robot>
"""


@pytest.fixture
def turtlebot3_urdf() -> Callable[..., str]:
    """`_turtlebot3_urdf`: the URDF text, optionally with another IMU mount."""
    return _turtlebot3_urdf
