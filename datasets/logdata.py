"""In-memory, columnar form of a log: the contract between the MCAP reader and its users.

`datasets/mcap/` produces these; estimators and commands consume them. Columns are
named by the ROS message field path (`angular_velocity.z`, `pose.pose.position.x`,
`wrench.force.z`); JointState's `position`, `velocity` and `effort` are (N, n_joints).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from amr_tool.errors import AmrToolError


class MissingFieldError(AmrToolError):
    def __init__(self, topic: str, path: str, available: list[str]) -> None:
        super().__init__(
            f"Topic {topic} has no field '{path}' (it has: {', '.join(available) or 'none'}). "
            "The topic may be of another message type than expected; check it with `amr-tool info`."
        )


@dataclass(frozen=True, slots=True, kw_only=True)
class TopicData:
    """All messages of one topic, as columns.

    log_time_ns, stamp_ns : int64 (N,), the MCAP log time and the header stamp
        (stamp_ns equals log_time_ns for types without a header).
    columns : field path -> float64 (N,) or (N, k) arrays.
    names : JointState joint names, in column order (from the first message).
    """

    topic: str
    msgtype: str
    log_time_ns: np.ndarray
    stamp_ns: np.ndarray
    frame_id: str = ""
    child_frame_id: str = ""
    columns: dict[str, np.ndarray] = field(default_factory=dict)
    names: tuple[str, ...] = ()

    def __len__(self) -> int:
        return int(self.log_time_ns.shape[0])

    def column(self, path: str) -> np.ndarray:
        try:
            return self.columns[path]
        except KeyError:
            raise MissingFieldError(self.topic, path, sorted(self.columns)) from None

    def joint(self, path: str, name: str) -> np.ndarray:
        """One joint's column of a JointState topic (`path` is position, velocity or effort)."""
        if name not in self.names:
            raise MissingFieldError(self.topic, f"{path}[{name}]", list(self.names))
        return self.column(path)[:, self.names.index(name)]

    @property
    def t_s(self) -> np.ndarray:
        """Header stamps in seconds relative to nothing: use `stamp_ns` for exact arithmetic."""
        return self.stamp_ns.astype(np.float64) * 1e-9


@dataclass(frozen=True, slots=True, kw_only=True)
class TopicSummary:
    """What `amr-tool info` shows per topic, from a scan that decodes nothing."""

    topic: str
    msgtype: str
    message_count: int
    first_ns: int
    last_ns: int
    rate_hz: float
    max_gap_s: float
    gaps_over_5x_period: int


@dataclass(frozen=True, slots=True, kw_only=True)
class Log:
    """A log as read: the selected topics, the file's channel types, metadata and attachments.

    warnings counts, in words, everything that was skipped (damaged chunks, bad messages).
    damaged is True when part of the file could not be read.
    """

    path: str
    topics: dict[str, TopicData]
    topic_types: dict[str, str]
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    damaged: bool = False

    def get(self, topic: str) -> TopicData | None:
        data = self.topics.get(topic)
        return data if data is not None and len(data) > 0 else None
