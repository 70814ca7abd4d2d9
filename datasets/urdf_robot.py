"""A robot described by a URDF (`--urdf FILE`, or a log's latched `/robot_description`):
what the estimators and the recording can take from it, parsed with xml.etree.

- the drive wheels: the two continuous (or revolute) joints whose joint or child-link name says
  "wheel" and not "caster"; right and left by name, else by the sign of y in base_link;
- each wheel's radius: its link's collision cylinder or sphere (the visual one if it has no
  collision geometry);
- the separation: the wheels' distance along base_link y (their joint origins composed along
  the tree from base_link), half of it the EKF's half track;
- the IMU mount: the pose in base_link of the one link named like "imu" (chain of joint
  origins at zero joint angles);
- the visual boxes, cylinders and spheres of every link, posed in base_link (for drawing).

base_link is the link of that name, else the tree's root. Nothing here knows the six-mount
thesis description (`datasets/robot.py`): a URDF robot has no wheel mounts, masses or casters.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from amr_tool.errors import AmrToolError

ROBOT_DESCRIPTION_TOPIC = "/robot_description"  # std_msgs/msg/String, latched
STRING_TYPE = "std_msgs/msg/String"
BASE_LINK = "base_link"


class UrdfError(AmrToolError):
    """A URDF that cannot be used."""

    def __init__(self, origin: str, problem: str) -> None:
        self.origin = origin
        self.problem = problem
        super().__init__(
            f"URDF {origin}: {problem}. Fix the URDF, or leave it out and give the drive "
            "wheels' geometry as --wheel-radius-m and --half-track-m."
        )


@dataclass(frozen=True, slots=True, kw_only=True)
class UrdfWheel:
    """A drive wheel: its joint, link, radius (m) and joint origin in base_link (3,) (m)."""

    joint: str
    link: str
    radius_m: float
    position_m: tuple[float, float, float]


@dataclass(frozen=True, slots=True, kw_only=True)
class UrdfVisual:
    """One visual shape of a link, posed in base_link.

    kind : "box" (size_m = full extents x, y, z), "cylinder" (size_m = radius, length, 0; axis
    along the shape's z) or "sphere" (size_m = radius, 0, 0). position_m (3,), quat_xyzw (4,).
    """

    link: str
    kind: str
    size_m: tuple[float, float, float]
    position_m: tuple[float, float, float]
    quat_xyzw: tuple[float, float, float, float]


@dataclass(frozen=True, slots=True, kw_only=True)
class UrdfRobot:
    """What a URDF gives: name, base link, the two drive wheels, the IMU mount, the visuals.

    imu_frame : the IMU link (None when the URDF has none); imu_position_m (3,), imu_quat_xyzw
    (4,) its pose in base_link. origin : where the URDF came from (a file, a log's topic).
    """

    name: str
    base_link: str
    right: UrdfWheel
    left: UrdfWheel
    imu_frame: str | None
    imu_position_m: tuple[float, float, float] | None
    imu_quat_xyzw: tuple[float, float, float, float] | None
    visuals: tuple[UrdfVisual, ...]
    origin: str

    @property
    def wheel_radius_m(self) -> float:
        """The mean of the two wheels' radii."""
        return 0.5 * (self.right.radius_m + self.left.radius_m)

    @property
    def wheel_separation_m(self) -> float:
        """The wheels' distance along base_link y."""
        return abs(self.left.position_m[1] - self.right.position_m[1])

    @property
    def half_track_m(self) -> float:
        return 0.5 * self.wheel_separation_m

    def to_metrics(self) -> dict[str, object]:
        """metrics.json's record of what was taken from the URDF."""
        return {
            "from": self.origin,
            "name": self.name,
            "base_link": self.base_link,
            "wheel_radius_m": self.wheel_radius_m,
            "wheel_separation_m": self.wheel_separation_m,
            "right_joint": self.right.joint,
            "left_joint": self.left.joint,
            "imu_frame": self.imu_frame,
            "imu_position_m": None if self.imu_position_m is None else list(self.imu_position_m),
            "imu_quat_xyzw": None if self.imu_quat_xyzw is None else list(self.imu_quat_xyzw),
        }


def _floats(text: str | None, n: int, what: str, origin: str) -> np.ndarray:
    if text is None:
        return np.zeros(n)
    try:
        values = np.array([float(v) for v in text.split()])
    except ValueError:
        raise UrdfError(origin, f"{what} {text!r} is not {n} numbers") from None
    if values.shape != (n,) or not np.isfinite(values).all():
        raise UrdfError(origin, f"{what} {text!r} is not {n} finite numbers")
    return values


def _rotation_rpy(rpy: np.ndarray) -> np.ndarray:
    """URDF's fixed-axis roll, pitch, yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _transform(element: ET.Element | None, what: str, origin: str) -> np.ndarray:
    """The 4x4 transform of an <origin xyz rpy> element (identity when absent)."""
    t = np.eye(4)
    if element is None:
        return t
    t[:3, :3] = _rotation_rpy(_floats(element.get("rpy"), 3, f"{what} rpy", origin))
    t[:3, 3] = _floats(element.get("xyz"), 3, f"{what} xyz", origin)
    return t


def _quat_xyzw(r: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (Shepperd's method)."""
    tr = float(np.trace(r))
    v = np.zeros(4)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        v[:] = (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        v[i] = s / 4
        v[j] = (r[j, i] + r[i, j]) / s
        v[k] = (r[k, i] + r[i, k]) / s
        v[3] = (r[k, j] - r[j, k]) / s
    out = v if v[3] >= 0 else -v
    return (float(out[0]), float(out[1]), float(out[2]), float(out[3]))


def _shape(geometry: ET.Element | None) -> tuple[str, tuple[float, float, float]] | None:
    if geometry is None:
        return None
    for child in geometry:
        if child.tag == "box":
            size = [float(v) for v in (child.get("size") or "0 0 0").split()]
            if len(size) == 3:
                return "box", (size[0], size[1], size[2])
        if child.tag == "cylinder":
            return "cylinder", (float(child.get("radius", "0")), float(child.get("length", "0")), 0)
        if child.tag == "sphere":
            return "sphere", (float(child.get("radius", "0")), 0.0, 0.0)
    return None


def _radius(link: ET.Element) -> float | None:
    for tag in ("collision", "visual"):
        for part in link.findall(tag):
            try:
                shape = _shape(part.find("geometry"))
            except ValueError:
                shape = None
            if shape is not None and shape[0] in ("cylinder", "sphere") and shape[1][0] > 0:
                return float(shape[1][0])
    return None


def parse_urdf(text: str, origin: str) -> UrdfRobot:
    """The drive wheels, IMU mount and visuals of a URDF; UrdfError when it cannot be used."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise UrdfError(origin, f"is not well-formed XML ({exc})") from None
    if root.tag != "robot":
        raise UrdfError(origin, f"the root element is <{root.tag}>, not <robot>")
    links = {el.get("name", ""): el for el in root.findall("link")}
    joints = root.findall("joint")
    parent_of: dict[str, tuple[str, np.ndarray]] = {}
    for j in joints:
        parent, child = j.find("parent"), j.find("child")
        if parent is None or child is None:
            raise UrdfError(origin, f"joint '{j.get('name')}' lacks a <parent> or <child>")
        what = f"joint '{j.get('name')}' origin"
        parent_of[child.get("link", "")] = (
            parent.get("link", ""),
            _transform(j.find("origin"), what, origin),
        )
    roots = [name for name in links if name not in parent_of]
    if not links or len(roots) != 1:
        raise UrdfError(origin, f"its links do not form one tree (roots: {roots or 'none'})")

    def in_root(link: str) -> np.ndarray:
        t, seen = np.eye(4), set()
        while link in parent_of:
            if link in seen:
                raise UrdfError(origin, f"its joints form a loop through link '{link}'")
            seen.add(link)
            parent, origin_t = parent_of[link]
            t, link = origin_t @ t, parent
        return t

    base = BASE_LINK if BASE_LINK in links else roots[0]
    base_inv = np.linalg.inv(in_root(base))

    def in_base(link: str) -> np.ndarray:
        return base_inv @ in_root(link)

    wheels = []
    for j in joints:
        name, child = j.get("name", ""), j.find("child")
        link = child.get("link", "") if child is not None else ""
        words = f"{name} {link}".lower()
        if j.get("type") in ("continuous", "revolute") and "wheel" in words:
            if "caster" not in words:
                wheels.append((name, link))
    if len(wheels) > 2:
        sided = [w for w in wheels if any(s in w[0].lower() for s in ("left", "right"))]
        wheels = sided if len(sided) == 2 else wheels
    if len(wheels) != 2:
        found = ", ".join(n for n, _ in wheels) or "none"
        raise UrdfError(
            origin,
            "amr-tool needs exactly two drive-wheel joints (continuous, named like 'wheel', not "
            f"'caster'); it found {found}",
        )
    parsed = []
    for name, link in wheels:
        if link not in links:
            raise UrdfError(origin, f"wheel joint '{name}' names a missing link '{link}'")
        radius = _radius(links[link])
        if radius is None:
            raise UrdfError(
                origin, f"wheel link '{link}' has no cylinder or sphere geometry to give a radius"
            )
        p = in_base(link)[:3, 3]
        parsed.append(
            UrdfWheel(
                joint=name,
                link=link,
                radius_m=radius,
                position_m=(float(p[0]), float(p[1]), float(p[2])),
            )
        )
    by_name = {("right" in w.joint.lower()): w for w in parsed}
    if len(by_name) == 2:
        right, left = by_name[True], by_name[False]
    else:
        right, left = sorted(parsed, key=lambda w: w.position_m[1])
    if not left.position_m[1] > right.position_m[1]:
        raise UrdfError(
            origin, f"the left wheel '{left.joint}' is not left of the right one in {base}"
        )
    imu_links = sorted(name for name in links if "imu" in name.lower())
    imu_frame = imu_position = imu_quat = None
    if imu_links:
        imu_frame = "imu_link" if "imu_link" in imu_links else imu_links[0]
        t = in_base(imu_frame)
        imu_position = (float(t[0, 3]), float(t[1, 3]), float(t[2, 3]))
        imu_quat = _quat_xyzw(t[:3, :3])
    return UrdfRobot(
        name=root.get("name", ""),
        base_link=base,
        right=right,
        left=left,
        imu_frame=imu_frame,
        imu_position_m=imu_position,
        imu_quat_xyzw=imu_quat,
        visuals=_visuals(links, in_base, origin),
        origin=origin,
    )


def _visuals(
    links: dict[str, ET.Element], in_base: Callable[[str], np.ndarray], origin: str
) -> tuple[UrdfVisual, ...]:
    out = []
    for name, link in links.items():
        for visual in link.findall("visual"):
            try:
                shape = _shape(visual.find("geometry"))
            except ValueError:
                continue  # a malformed size: drawn without that shape
            if shape is None:
                continue  # meshes are not drawn
            local = _transform(visual.find("origin"), f"link '{name}' visual", origin)
            t = in_base(name) @ local
            p = t[:3, 3]
            out.append(
                UrdfVisual(
                    link=name,
                    kind=shape[0],
                    size_m=shape[1],
                    position_m=(float(p[0]), float(p[1]), float(p[2])),
                    quat_xyzw=_quat_xyzw(t[:3, :3]),
                )
            )
    return tuple(out)


def load_urdf(path: str) -> UrdfRobot:
    """`parse_urdf` of a file; UrdfError when it cannot be read."""
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise UrdfError(path, f"cannot be read ({exc})") from None
    return parse_urdf(text, path)
