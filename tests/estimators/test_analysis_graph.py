"""The estimator graph: skips propagate, topics are let go of once no later estimator reads
them, and every estimator reads no more than it declares."""

from __future__ import annotations

import ast
import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import read_log
from amr_tool.datasets.robot import WHEELS, thesis_robot
from amr_tool.estimators import caster, com, dissipative, ekf, replay
from amr_tool.estimators.analysis import AnalysisConfig, EstimatorName
from amr_tool.estimators.analysis.graph import (
    METADATA_FIELDS,
    DissipativeEstimator,
    Graph,
    Upstream,
    estimator_graph,
    release,
    run_graph,
)
from amr_tool.estimators.base import AnalysisInputs, EstimatorResult, Motion
from amr_tool.estimators.inputs import UNREAD_FIELDS, canonical_topics, inputs_from_log

REVERSE_LOG = Path(__file__).resolve().parents[2] / "datasets" / "reference" / "reverse.mcap"
TOPIC_FIELDS = tuple(
    f.name for f in dataclasses.fields(AnalysisInputs) if f.name not in METADATA_FIELDS
)


# --- fakes: estimators that record what they were given ---------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class _Result:
    name: str
    skipped: str | None = None
    warnings: tuple[str, ...] = ()
    frames: dict[str, pd.DataFrame] = field(default_factory=dict)

    def to_metrics(self) -> dict[str, object]:
        return {}

    def tables(self) -> dict[str, pd.DataFrame]:
        return dict(self.frames)

    def without_tables(self) -> _Result:
        return dataclasses.replace(self, frames={})


@dataclass(frozen=True, slots=True, kw_only=True)
class _Fake:
    name: EstimatorName
    reads: frozenset[str] = frozenset()
    needs: tuple[EstimatorName, ...] = ()
    uses: tuple[EstimatorName, ...] = ()
    skips_with: str | None = None
    seen: list[tuple[frozenset[str], Upstream]] = field(default_factory=list)

    def prepare(self, inputs: AnalysisInputs) -> None:
        del inputs

    def run(self, inputs: AnalysisInputs, upstream: Upstream) -> EstimatorResult:
        present = frozenset(n for n in TOPIC_FIELDS if getattr(inputs, n) not in (None, {}))
        self.seen.append((present, upstream))
        return _Result(name=self.name, skipped=self.skips_with, frames={"t": pd.DataFrame()})

    def skip(self, reason: str) -> EstimatorResult:
        return _Result(name=self.name, skipped=reason)


@dataclass(frozen=True, slots=True, kw_only=True)
class _FakeRoot(_Fake):
    activity: str = "faking"
    motion_given: Motion | None = None

    def motion(self, result: EstimatorResult) -> Motion | None:
        return None if result.skipped is not None else self.motion_given

    def summary(self, result: EstimatorResult) -> str:
        return "done"


def _full_inputs() -> AnalysisInputs:
    """Every topic field present (the fakes only look at presence)."""
    some = object()
    values: dict[str, object] = {n: some for n in TOPIC_FIELDS}
    values["mount_wrenches"] = dict.fromkeys(WHEELS, some)
    values["true_contacts"] = dict.fromkeys(WHEELS, some)
    return AnalysisInputs(robot=thesis_robot(), **values)  # type: ignore[arg-type]


def _motion() -> Motion:
    t = np.arange(3, dtype=np.int64)
    z = np.zeros(3)
    return Motion(t_ns=t, x_m=z, y_m=z, yaw_rad=z, v_mps=z, omega_radps=z)


def test_an_estimator_whose_needed_upstream_was_skipped_is_skipped_with_the_reason() -> None:
    root = _FakeRoot(name=EstimatorName.EKF, skips_with="needs /joint_states")
    needy = _Fake(name=EstimatorName.REPLAY, needs=(EstimatorName.EKF,))
    tolerant = _Fake(name=EstimatorName.CASTER, uses=(EstimatorName.EKF,))
    ran = run_graph(_full_inputs, Graph(root=root, estimators=(needy, tolerant)))
    assert not needy.seen  # never ran
    assert ran.results[EstimatorName.REPLAY].skipped == (
        "needs ekf, which was skipped: needs /joint_states"
    )
    # one that only uses the skipped one runs, and gets its (skipped) result and no motion
    ((_, upstream),) = tolerant.seen
    assert upstream.motion is None
    assert upstream.results[EstimatorName.EKF].skipped == "needs /joint_states"
    assert ran.results[EstimatorName.CASTER].skipped is None
    assert ran.motion is None
    assert "replay" not in ran.timing_s


def test_an_upstream_that_did_not_run_counts_as_missing() -> None:
    root = _FakeRoot(name=EstimatorName.EKF)
    needy = _Fake(name=EstimatorName.DISSIPATIVE, needs=(EstimatorName.COM,))
    ran = run_graph(_full_inputs, Graph(root=root, estimators=(needy,)))
    assert ran.results[EstimatorName.DISSIPATIVE].skipped == "needs com, which did not run"


def test_estimators_get_the_motion_and_results_they_take_and_nothing_else() -> None:
    motion = _motion()
    root = _FakeRoot(name=EstimatorName.EKF, motion_given=motion)
    first = _Fake(name=EstimatorName.COM)
    second = _Fake(name=EstimatorName.DISSIPATIVE, uses=(EstimatorName.EKF, EstimatorName.COM))
    ran = run_graph(_full_inputs, Graph(root=root, estimators=(first, second)))
    ((_, alone),) = first.seen
    assert alone.motion is None and dict(alone.results) == {}
    ((_, given),) = second.seen
    assert given.motion is motion
    assert set(given.results) == {EstimatorName.EKF, EstimatorName.COM}
    assert ran.motion is motion
    assert list(ran.results) == [EstimatorName.EKF, EstimatorName.COM, EstimatorName.DISSIPATIVE]


def test_topics_are_let_go_of_once_no_later_estimator_reads_them() -> None:
    root = _FakeRoot(name=EstimatorName.EKF, reads=frozenset({"joint_states", "imu"}))
    a = _Fake(name=EstimatorName.COM, reads=frozenset({"imu", "mount_wrenches"}))
    b = _Fake(name=EstimatorName.REPLAY, reads=frozenset({"true_odom", "mount_wrenches"}))
    c = _Fake(name=EstimatorName.CASTER, reads=frozenset({"true_casters", "robot"}))
    run_graph(_full_inputs, Graph(root=root, estimators=(a, b, c)))
    assert a.seen[0][0] == {"imu", "mount_wrenches", "true_odom", "true_casters"}
    assert b.seen[0][0] == {"mount_wrenches", "true_odom", "true_casters"}
    assert c.seen[0][0] == {"true_casters"}


def _present(inputs: AnalysisInputs) -> frozenset[str]:
    return frozenset(n for n in TOPIC_FIELDS if getattr(inputs, n) not in (None, {}))


@dataclass(frozen=True, slots=True, kw_only=True)
class _Preparing(_Fake):
    prepared: list[frozenset[str]] = field(default_factory=list)

    def prepare(self, inputs: AnalysisInputs) -> None:
        self.prepared.append(_present(inputs))


def test_the_root_gets_its_topics_and_those_no_estimator_reads_go_after_on_start() -> None:
    """on_start (the recording) sees every topic; the root only its own; from then on, the
    runner holds only what some estimator reads (true_contacts and reference: nobody)."""
    root = _FakeRoot(name=EstimatorName.EKF, reads=frozenset({"joint_states", "imu"}))
    a = _Preparing(name=EstimatorName.COM, reads=frozenset({"imu", "mount_wrenches"}))
    started: list[frozenset[str]] = []
    run_graph(
        _full_inputs,
        Graph(root=root, estimators=(a,)),
        on_start=lambda inputs: started.append(_present(inputs)),
    )
    assert started == [frozenset(TOPIC_FIELDS)]
    assert root.seen[0][0] == {"joint_states", "imu"}
    assert a.prepared == [{"joint_states", "imu", "mount_wrenches"}]
    assert a.seen[0][0] == {"imu", "mount_wrenches"}


def test_release_keeps_metadata_and_empties_topics_to_their_defaults() -> None:
    inputs = dataclasses.replace(_full_inputs(), scenario={"name": "circle"}, run={"seed": "1"})
    slim = release(inputs, frozenset({"imu"}))
    assert slim.imu is inputs.imu
    assert slim.mount_wrenches == {} and slim.true_contacts == {} and slim.joint_states is None
    assert slim.robot == inputs.robot and slim.scenario == {"name": "circle"}
    assert slim.run == {"seed": "1"}


def test_on_result_sees_every_result_and_what_it_returns_is_kept() -> None:
    root = _FakeRoot(name=EstimatorName.EKF, motion_given=_motion())
    user = _Fake(name=EstimatorName.CASTER, uses=(EstimatorName.EKF,))
    seen: list[tuple[str, bool]] = []

    def on_result(result: EstimatorResult, motion: Motion | None) -> EstimatorResult:
        seen.append((result.name, motion is not None))
        return result.without_tables()

    graph = Graph(root=root, estimators=(user,), report_root=False)
    ran = run_graph(_full_inputs, graph, on_result=on_result)
    assert seen == [("ekf", True), ("caster", True)]
    assert list(ran.results) == [EstimatorName.CASTER]  # the root ran but is not reported
    assert ran.results[EstimatorName.CASTER].tables() == {}
    ((_, upstream),) = user.seen
    assert upstream.results[EstimatorName.EKF].tables() == {}  # what on_result kept


def test_the_analysis_graph_follows_only() -> None:
    everything = estimator_graph(AnalysisConfig())
    assert everything.root.name == EstimatorName.EKF and everything.report_root
    assert [e.name for e in everything.estimators] == ["com", "replay", "dissipative", "caster"]
    some = estimator_graph(AnalysisConfig(only=(EstimatorName.DISSIPATIVE,)))
    assert not some.report_root
    (alone,) = some.estimators
    # without com's result dissipative computes it, and reads what com reads
    assert isinstance(alone, DissipativeEstimator) and not alone.with_com
    assert com.READS <= alone.reads and EstimatorName.COM not in alone.uses


# --- the real estimators read no more than they declare ------------------------------------------


@pytest.fixture(scope="module")
def log_inputs() -> AnalysisInputs:
    """A simulator log (closed loop, every topic), read as analyze reads it."""
    data = read_log(REVERSE_LOG, list(canonical_topics()), skip_fields=UNREAD_FIELDS)
    return inputs_from_log(data, None, topics.TopicMap())


def _same(a: EstimatorResult, b: EstimatorResult) -> None:
    # NaN-aware and exact: json writes NaN as NaN and floats by their shortest repr
    assert a.skipped is None and b.skipped is None
    assert json.dumps(a.to_metrics(), sort_keys=True, default=str) == json.dumps(
        b.to_metrics(), sort_keys=True, default=str
    )
    assert a.warnings == b.warnings
    assert a.tables().keys() == b.tables().keys()
    for name, table in a.tables().items():
        pd.testing.assert_frame_equal(table, b.tables()[name])


def test_the_caster_reads_only_the_inputs_it_declares() -> None:
    """The runner empties every AnalysisInputs field outside `caster.READS` before the caster
    runs (memory): the module may touch no other field, nor hand `inputs` on whole."""
    tree = ast.parse(Path(caster.__file__).read_text(encoding="utf-8"))
    read = {
        node.attr
        for node in ast.walk(tree)
        if isinstance(node, ast.Attribute)
        and isinstance(node.value, ast.Name)
        and node.value.id == "inputs"
    }
    handed_on = [
        ast.unparse(node)
        for node in ast.walk(tree)
        if isinstance(node, ast.Call)
        and any(isinstance(a, ast.Name) and a.id == "inputs" for a in node.args)
    ]
    assert read <= caster.READS, read - caster.READS
    assert not handed_on, handed_on


def test_each_estimator_on_only_what_it_reads_equals_it_on_everything(
    log_inputs: AnalysisInputs,
) -> None:
    motion = ekf.run(log_inputs).motion()
    for module in (ekf, com, caster, replay):
        slim = release(log_inputs, module.READS)
        kwargs = {} if module in (ekf, com) else {"motion": motion}
        _same(module.run(log_inputs, **kwargs), module.run(slim, **kwargs))


def test_dissipative_given_com_on_only_what_it_reads_equals_it_on_everything(
    log_inputs: AnalysisInputs,
) -> None:
    slim = release(log_inputs, dissipative.READS)
    assert slim.true_contacts == {} and slim.imu is None and slim.reference is None
    com_result = com.run(log_inputs)
    full = dissipative.run(log_inputs, com_result=com_result)
    _same(full, dissipative.run(slim, com_result=com_result))
    # without com's result it computes it, from com's inputs too
    _same(full, dissipative.run(release(log_inputs, dissipative.READS | com.READS)))


def test_dissipative_uses_coms_estimate_and_falls_back_to_the_description(
    log_inputs: AnalysisInputs,
) -> None:
    given = dissipative.run(log_inputs, com_result=com.run(log_inputs))
    assert given.com_source == "mount_loads"
    skipped = dissipative.run(log_inputs, com_result=com.ComResult(skipped="no loads"))
    assert skipped.com_source == "description"
    assert skipped.yaw_moment_casters_mean_nm != given.yaw_moment_casters_mean_nm


# --- ground truth only scores ------------------------------------------------------------------

GROUND_TRUTH_FIELDS = frozenset({"true_odom", "true_casters", "true_com", "true_contacts"})
# Which ground truth each estimator may read, and why: only to score its estimate, except the
# replay, which reproduces the simulator's controller from the pose that controller was fed.
SCORES_WITH = {
    ekf: {"true_odom"},  # NEES and trajectory errors
    com: {"true_com"},  # CoM error
    caster: {"true_casters"},  # swivel-angle RMSE
    dissipative: set(),
    replay: {"true_odom"},
}


def test_no_estimator_reads_ground_truth_except_to_score() -> None:
    """Every estimator that declares READS is listed, each with only its scoring truth; and
    no estimator module names a /ground_truth topic or field it has not declared."""
    import pkgutil

    import amr_tool.estimators as package

    declared = set()
    for info in pkgutil.iter_modules(package.__path__):
        module = __import__(f"amr_tool.estimators.{info.name}", fromlist=["READS"])
        if hasattr(module, "READS"):
            declared.add(module)
    assert declared == set(SCORES_WITH), declared ^ set(SCORES_WITH)
    for module, allowed in SCORES_WITH.items():
        assert module.READS & GROUND_TRUTH_FIELDS == allowed, module.__name__
        source = Path(module.__file__).read_text(encoding="utf-8")
        tree = ast.parse(source)
        used = {
            node.attr
            for node in ast.walk(tree)
            if isinstance(node, ast.Attribute) and node.attr in GROUND_TRUTH_FIELDS
        }
        assert used <= allowed, (module.__name__, used - allowed)
        if not allowed:
            assert "ground_truth" not in source and "TRUE_" not in source, module.__name__


def test_estimates_are_the_same_without_ground_truth(log_inputs: AnalysisInputs) -> None:
    """With every ground-truth topic removed, the estimates are unchanged (only the scores go)."""
    blind = dataclasses.replace(
        log_inputs, true_odom=None, true_casters=None, true_com=None, true_contacts={}
    )
    seen, unseen = ekf.run(log_inputs), ekf.run(blind)
    motion = seen.motion()
    pd.testing.assert_frame_equal(motion.frame(), unseen.motion().frame())
    a, b = com.run(log_inputs), com.run(blind)
    assert a.estimate is not None and b.estimate is not None
    np.testing.assert_array_equal(a.estimate.com_m, b.estimate.com_m)
    a_c, b_c = caster.run(log_inputs, motion=motion), caster.run(blind, motion=motion)
    assert a_c.angles is not None and b_c.angles is not None
    predicted = [c for c in a_c.angles.columns if not c.endswith("_measured_rad")]
    pd.testing.assert_frame_equal(a_c.angles[predicted], b_c.angles[predicted])
    _same(dissipative.run(log_inputs, motion=motion), dissipative.run(blind, motion=motion))
