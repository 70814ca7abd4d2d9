"""What every estimator takes and returns, so `amr-tool analyze` can run them uniformly."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import Robot, Wheel


@dataclass(frozen=True, slots=True, kw_only=True)
class AnalysisInputs:
    """A log's topics, already mapped onto canonical names; None where the log lacks them."""

    robot: Robot | None
    joint_states: TopicData | None = None
    imu: TopicData | None = None
    wheel_odom: TopicData | None = None
    mount_wrenches: dict[Wheel, TopicData] = field(default_factory=dict)
    reference: TopicData | None = None
    true_odom: TopicData | None = None
    true_casters: TopicData | None = None
    true_com: TopicData | None = None
    true_contacts: dict[Wheel, TopicData] = field(default_factory=dict)
    scenario: dict[str, Any] | None = None
    controller: dict[str, Any] | None = None
    run: dict[str, str] | None = None  # the log's `topics.META_RUN` record (seed, time step)


@dataclass(frozen=True, slots=True, kw_only=True)
class EstimatorResult:
    """One estimator's outcome.

    tables : name -> DataFrame, written as Parquet and CSV (`<estimator>_<name>`).
    metrics : JSON-serialisable figures, merged into metrics.json under the estimator name.
    skipped : None when it ran; otherwise one line naming the topic it needed.
    warnings : counts of what it dropped (NaNs, out-of-order, gated), in words.
    """

    name: str
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)
    skipped: str | None = None
    warnings: tuple[str, ...] = ()
