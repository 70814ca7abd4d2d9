"""Fixed transforms of a log (tf2's /tf_static, and /tf transforms that never change), and
the chain between two frames resolved through them. Pure functions over `TopicData`.

A transform parent <- child (tf2's header.frame_id <- child_frame_id) maps a point p of the
child frame to R p + t in the parent frame; its rotation is the child frame's orientation in
the parent frame (quaternion xyzw).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from amr_tool.datasets import frames, topics
from amr_tool.datasets.logdata import Log, TopicData
from amr_tool.datasets.mcap.tf import TF_COLUMNS


@dataclass(frozen=True, slots=True, kw_only=True)
class Transform:
    """parent <- child: translation_m (3,), rotation_xyzw (4,); source says where it came from
    ("/tf_static", "/tf", or a chain's sources joined by "+")."""

    parent: str
    child: str
    translation_m: tuple[float, float, float]
    rotation_xyzw: tuple[float, float, float, float]
    source: str

    def rpy_rad(self) -> np.ndarray:
        """(roll, pitch, yaw) rad of the rotation (fixed axes x, y, z)."""
        return frames.rpy_from_quat_xyzw(self.rotation_xyzw)


def _rows(data: TopicData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(parent index, child index) int arrays and the (N, 7) values of a TF topic's rows."""
    parent = data.column("parent_frame").astype(np.int64)
    child = data.column("child_frame").astype(np.int64)
    values = np.column_stack([data.column(c) for c in TF_COLUMNS])
    return parent, child, values


def fixed_transforms(tf_static: TopicData | None, tf: TopicData | None) -> dict[str, Transform]:
    """child frame -> its fixed transform from its parent.

    /tf_static: the last transform of each child wins (a latched topic may be re-sent, or
    several publishers each send their own message). /tf: a child whose every transform has
    the same parent and the same values is fixed too; /tf_static wins over /tf.
    """
    out: dict[str, Transform] = {}
    for data, name, moving in ((tf, topics.TF, True), (tf_static, topics.TF_STATIC, False)):
        if data is None or len(data) == 0 or "parent_frame" not in data.columns:
            continue
        parent, child, values = _rows(data)
        order = np.lexsort((data.log_time_ns, child))  # by child, then log time
        parent, child, values = parent[order], child[order], values[order]
        cuts = np.flatnonzero(np.diff(child)) + 1
        starts = np.r_[0, cuts]
        ends = np.r_[cuts, len(child)]
        if moving:
            # A child is fixed when all its rows equal its first row (parent and values).
            same = (parent == np.repeat(parent[starts], ends - starts)) & np.all(
                values == np.repeat(values[starts], ends - starts, axis=0), axis=1
            )
            fixed = np.logical_and.reduceat(same, starts)
            picks = starts[fixed]
        else:
            picks = ends - 1
        for i in picks.tolist():
            v = values[i]
            out[data.names[child[i]]] = Transform(
                parent=data.names[parent[i]],
                child=data.names[child[i]],
                translation_m=(float(v[0]), float(v[1]), float(v[2])),
                rotation_xyzw=(float(v[3]), float(v[4]), float(v[5]), float(v[6])),
                source=name,
            )
    return out


def log_fixed_transforms(log: Log) -> dict[str, Transform]:
    """`fixed_transforms` of a log's /tf_static and /tf (absent topics: none)."""
    return fixed_transforms(log.get(topics.TF_STATIC), log.get(topics.TF))


def _compose(a: Transform, b: Transform) -> Transform:
    """a.parent <- b.child from a: a.parent <- a.child and b: a.child <- b.child."""
    qa = np.asarray(a.rotation_xyzw)
    t = np.asarray(a.translation_m) + frames.matrix_from_quat_xyzw(qa) @ np.asarray(b.translation_m)
    q = frames.quat_xyzw_multiply(qa, b.rotation_xyzw)
    sources = list(dict.fromkeys((*a.source.split("+"), *b.source.split("+"))))
    return Transform(
        parent=a.parent,
        child=b.child,
        translation_m=(float(t[0]), float(t[1]), float(t[2])),
        rotation_xyzw=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
        source="+".join(s for s in sources if s),
    )


def _inverse(a: Transform) -> Transform:
    q = frames.quat_xyzw_conjugate(a.rotation_xyzw)
    t = -(frames.matrix_from_quat_xyzw(q) @ np.asarray(a.translation_m))
    return Transform(
        parent=a.child,
        child=a.parent,
        translation_m=(float(t[0]), float(t[1]), float(t[2])),
        rotation_xyzw=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
        source=a.source,
    )


def _identity(frame: str) -> Transform:
    return Transform(
        parent=frame, child=frame, translation_m=(0.0, 0.0, 0.0),
        rotation_xyzw=(0.0, 0.0, 0.0, 1.0), source="",
    )  # fmt: skip


def _to_root(frame: str, tree: Mapping[str, Transform]) -> list[Transform]:
    """The transforms from `frame` up to its tree's root: [parent <- frame, ...]."""
    chain: list[Transform] = []
    seen = {frame}
    while frame in tree:
        step = tree[frame]
        chain.append(step)
        frame = step.parent
        if frame in seen:  # a loop in the tree: stop at the repeat
            break
        seen.add(frame)
    return chain


def resolve(tree: Mapping[str, Transform], target: str, source: str) -> Transform | None:
    """The fixed transform target <- source through the tree (child -> transform from its
    parent), up from both frames to their common ancestor; None when they are not connected.
    target == source gives the identity."""
    if target == source:
        return _identity(target)
    up_source = _to_root(source, tree)
    up_target = _to_root(target, tree)
    ancestors_s = [source, *(t.parent for t in up_source)]
    ancestors_t = [target, *(t.parent for t in up_target)]
    common = next((f for f in ancestors_s if f in ancestors_t), None)
    if common is None:
        return None
    # common <- source, composed from the top down
    common_from_source = _identity(common)
    for step in reversed(up_source[: ancestors_s.index(common)]):
        common_from_source = _compose(common_from_source, step)
    common_from_target = _identity(common)
    for step in reversed(up_target[: ancestors_t.index(common)]):
        common_from_target = _compose(common_from_target, step)
    out = _compose(_inverse(common_from_target), common_from_source)
    return Transform(
        parent=target,
        child=source,
        translation_m=out.translation_m,
        rotation_xyzw=out.rotation_xyzw,
        source=out.source,
    )


def frames_named(tree: Mapping[str, Transform]) -> Iterable[str]:
    """Every frame the tree names, sorted."""
    return sorted({*tree, *(t.parent for t in tree.values())})
