"""/tf_static and /tf: written by us and read by mcap_ros2, written by mcap_ros2 and read by us;
the fixed transforms and their chains against scipy's rotations."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer
from scipy.spatial.transform import Rotation

from amr_tool.datasets import frames, topics
from amr_tool.datasets.mcap import LogWriter, read_log
from amr_tool.datasets.messages import MSGDEFS
from amr_tool.datasets.transforms import fixed_transforms, log_fixed_transforms, resolve

T0 = 1_700_000_000_123_456_789


def _random_quat(rng: np.random.Generator) -> tuple[float, float, float, float]:
    q = Rotation.random(random_state=int(rng.integers(1 << 31))).as_quat()  # xyzw
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def _ros2_tf(stamp_ns: int, items: list[tuple[str, str, Any, Any]]) -> dict[str, Any]:
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return {
        "transforms": [
            {
                "header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": parent},
                "child_frame_id": child,
                "transform": {
                    "translation": dict(zip("xyz", map(float, xyz), strict=True)),
                    "rotation": dict(zip("xyzw", map(float, q), strict=True)),
                },
            }
            for parent, child, xyz, q in items
        ]
    }


def test_our_tf_static_reads_back_through_mcap_ros2_with_the_same_numbers(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    items = [
        ("base_link", "imu_link", tuple(rng.normal(size=3)), _random_quat(rng)),
        ("base_footprint", "base_link", (0.0, 0.0, 0.05), (0.0, 0.0, 0.0, 1.0)),
        ("base_link", "a_much_longer_frame_name/with_slash", tuple(rng.normal(size=3)),
         _random_quat(rng)),
    ]  # fmt: skip
    path = tmp_path / "tf.mcap"
    with LogWriter(path) as w:
        w.write_transforms(topics.TF_STATIC, T0, items)
    with open(path, "rb") as f:
        decoded = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    assert len(decoded) == 1
    schema, channel, message, msg = decoded[0]
    assert channel.topic == topics.TF_STATIC and schema.name == topics.TF_TYPE
    assert message.log_time == T0
    assert len(msg.transforms) == len(items)
    for ts, (parent, child, xyz, q) in zip(msg.transforms, items, strict=True):
        assert ts.header.stamp.sec * 1_000_000_000 + ts.header.stamp.nanosec == T0
        assert (ts.header.frame_id, ts.child_frame_id) == (parent, child)
        t, r = ts.transform.translation, ts.transform.rotation
        assert (t.x, t.y, t.z) == xyz
        assert (r.x, r.y, r.z, r.w) == q
    # ... and our reader gives the same numbers, one row per transform.
    data = read_log(path).topics[topics.TF_STATIC]
    assert len(data) == len(items)
    tree = fixed_transforms(data, None)
    for parent, child, xyz, q in items:
        assert tree[child].parent == parent
        assert tree[child].translation_m == xyz
        assert tree[child].rotation_xyzw == q
        assert tree[child].source == topics.TF_STATIC


def test_tf_written_by_mcap_ros2_is_read_latched_and_unchanging_tf_counts_as_fixed(
    tmp_path: Path,
) -> None:
    rng = np.random.default_rng(6)
    q_old, q_new, q_wheel = _random_quat(rng), _random_quat(rng), _random_quat(rng)
    path = tmp_path / "ros2.mcap"
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        schema = w.register_msgdef(topics.TF_TYPE, MSGDEFS[topics.TF_TYPE])
        # /tf_static twice (a re-sent latched topic): the later imu_link wins; the lidar stays.
        w.write_message(
            topics.TF_STATIC,
            schema,
            _ros2_tf(T0, [("base_link", "imu_link", (1, 2, 3), q_old),
                          ("base_link", "laser", (0.2, 0, 0.3), (0, 0, 0, 1))]),
            log_time=T0,
        )  # fmt: skip
        w.write_message(
            topics.TF_STATIC,
            schema,
            _ros2_tf(T0 + 5, [("base_link", "imu_link", (0.1, 0.0, 0.2), q_new)]),
            log_time=T0 + 5,
        )
        for k in range(20):  # /tf: odom -> base_link moves, base_link -> caster never changes
            t = T0 + k * 10_000_000
            moving = ("odom", "base_link", (0.01 * k, 0, 0), (0, 0, 0, 1))
            fixed = ("base_link", "caster", (-0.3, 0, 0), q_wheel)
            w.write_message(topics.TF, schema, _ros2_tf(t, [moving, fixed]), log_time=t)
        w.finish()
    log = read_log(path)
    assert not log.warnings
    assert len(log.topics[topics.TF]) == 40
    tree = log_fixed_transforms(log)
    assert sorted(tree) == ["caster", "imu_link", "laser"]
    assert tree["imu_link"].rotation_xyzw == q_new
    assert tree["imu_link"].translation_m == (0.1, 0.0, 0.2)
    assert tree["caster"].source == topics.TF and tree["caster"].rotation_xyzw == q_wheel
    assert tree["laser"].translation_m == (0.2, 0.0, 0.3)


def test_a_chain_is_resolved_as_scipy_composes_it() -> None:
    rng = np.random.default_rng(7)
    from amr_tool.datasets.transforms import Transform

    def tf(parent: str, child: str) -> Transform:
        return Transform(
            parent=parent,
            child=child,
            translation_m=tuple(float(v) for v in rng.normal(size=3)),  # type: ignore[arg-type]
            rotation_xyzw=_random_quat(rng),
            source=topics.TF_STATIC,
        )

    # base_footprint <- base_link <- plate <- imu; base_link <- laser (a sibling branch)
    tree = {t.child: t for t in (tf("base_footprint", "base_link"), tf("base_link", "plate"),
                                 tf("plate", "imu"), tf("base_link", "laser"))}  # fmt: skip

    def scipy_of(t: Transform) -> tuple[Rotation, np.ndarray]:
        return Rotation.from_quat(t.rotation_xyzw), np.asarray(t.translation_m)

    def then(a: tuple[Rotation, np.ndarray], b: tuple[Rotation, np.ndarray]) -> Any:
        return a[0] * b[0], a[0].apply(b[1]) + a[1]

    base_from_imu = then(scipy_of(tree["plate"]), scipy_of(tree["imu"]))
    got = resolve(tree, "base_link", "imu")
    assert got is not None
    np.testing.assert_allclose(got.translation_m, base_from_imu[1], atol=1e-12)
    assert Rotation.from_quat(got.rotation_xyzw).approx_equal(base_from_imu[0], atol=1e-10)
    # laser <- imu: up to base_link from both sides.
    r_l, t_l = scipy_of(tree["laser"])
    laser_from_imu = then((r_l.inv(), -r_l.inv().apply(t_l)), base_from_imu)
    got = resolve(tree, "laser", "imu")
    assert got is not None
    np.testing.assert_allclose(got.translation_m, laser_from_imu[1], atol=1e-12)
    assert Rotation.from_quat(got.rotation_xyzw).approx_equal(laser_from_imu[0], atol=1e-10)
    assert resolve(tree, "base_link", "camera") is None
    same = resolve(tree, "imu", "imu")
    assert same is not None and same.rotation_xyzw == (0.0, 0.0, 0.0, 1.0)


@pytest.mark.parametrize("rpy", [(np.pi / 2, 0.0, -np.pi / 2), (0.3, -0.4, 2.5), (0, 0, 0)])
def test_rpy_quaternions_are_scipys_fixed_axis_xyz(rpy: tuple[float, float, float]) -> None:
    q = frames.quat_xyzw_from_rpy(*rpy)
    ref = Rotation.from_euler("xyz", rpy)  # lower case: extrinsic (fixed) axes
    assert Rotation.from_quat(q).approx_equal(ref, atol=1e-12)
    np.testing.assert_allclose(frames.rpy_from_quat_xyzw(q), rpy, atol=1e-12)
    a, b = _random_quat(np.random.default_rng(1)), _random_quat(np.random.default_rng(2))
    product = Rotation.from_quat(frames.quat_xyzw_multiply(a, b))
    assert product.approx_equal(Rotation.from_quat(a) * Rotation.from_quat(b), atol=1e-12)
