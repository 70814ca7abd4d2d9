"""The estimator graph and the runner that walks it.

    ekf --motion--+--------------------> dissipative <-- com
                  +--------------------> caster
                  +--(pose="ekf" only)--> replay

The EKF is the graph's root: its smoothed motion (`Motion`) is what dissipative and the
caster take, so it runs even when `only` leaves it out. Every other estimator is an object
satisfying `Estimator`: its name, the `AnalysisInputs` fields it reads, the upstream results
it takes, and `run(inputs, upstream)`.

The runner (`run_graph`) keeps an hour-long analysis within two cores and about 1.5 GB
(docs/PERFORMANCE.md "Memory"):
- the root runs on a worker thread (its compiled loops release the GIL and use a second thread
  of their own) while the calling thread does `on_start` (the recording's part from the log)
  and every estimator's `prepare`;
- the others run after it, in `ORDER`, on the calling thread: beside it they bought no time
  (the EKF keeps both cores busy) and raised the peak memory;
- it holds the only reference to the inputs and, before each estimator, lets go of every
  topic that neither it nor a later one reads (the caster reads three of fourteen: an hour's
  mount and contact wrenches alone are 0.26 GB); the root gets its own topics only, so the
  ones no estimator reads (the true contact wrenches, the reference) go once `on_start` has
  taken its part, before the root's peak;
- `on_result` sees each result as soon as it exists and returns the one to keep (analyze
  queues the tables for writing and keeps the result without them).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from amr_tool.estimators import caster, com, dissipative, ekf, ekf_options, replay
from amr_tool.estimators.analysis.config import AnalysisConfig, EstimatorName
from amr_tool.estimators.base import AnalysisInputs, EstimatorResult, Motion

# Metadata records are small: they stay for every estimator.
METADATA_FIELDS = frozenset({"robot", "urdf", "scenario", "controller", "run"})
# The order the estimators after the root run in. replay reads topics (the truth, the mount
# torques) that dissipative and the caster do not: run before them, those go before they run.
ORDER = (EstimatorName.COM, EstimatorName.REPLAY, EstimatorName.DISSIPATIVE, EstimatorName.CASTER)

Progress = Callable[[str], None]
OnResult = Callable[[EstimatorResult, Motion | None], EstimatorResult]


@dataclass(frozen=True, slots=True, kw_only=True)
class Upstream:
    """What an estimator gets from those before it: the root's motion (None when the root
    was skipped or the estimator takes none) and the results it `needs` or `uses`."""

    motion: Motion | None = None
    results: Mapping[EstimatorName, EstimatorResult] = field(default_factory=dict)


class Estimator(Protocol):
    """One node of the graph.

    name : its `EstimatorName`. reads : the `AnalysisInputs` fields `run` reads (the runner
    lets go of the others once no later estimator reads them).
    needs : upstream estimators it cannot run without: when one of them was skipped, this one
    is skipped with that reason (`skip`), without running.
    uses : upstream estimators it takes when they ran, skipped or not (it decides what a skip
    means; the root among them gives it the motion).
    prepare(inputs) : work that needs nothing upstream, done while the root runs.
    """

    @property
    def name(self) -> EstimatorName: ...

    @property
    def reads(self) -> frozenset[str]: ...

    @property
    def needs(self) -> tuple[EstimatorName, ...]: ...

    @property
    def uses(self) -> tuple[EstimatorName, ...]: ...

    def prepare(self, inputs: AnalysisInputs) -> None: ...

    def run(self, inputs: AnalysisInputs, upstream: Upstream) -> EstimatorResult: ...

    def skip(self, reason: str) -> EstimatorResult: ...


class MotionSource(Estimator, Protocol):
    """The graph's root: runs first, on a worker thread; its motion goes to the others.

    activity : what it does, for the progress line while it runs. motion(result) : the motion
    it hands on (None when skipped). summary(result) : a few words once it ran.
    """

    @property
    def activity(self) -> str: ...

    def motion(self, result: EstimatorResult) -> Motion | None: ...

    def summary(self, result: EstimatorResult) -> str: ...


@dataclass(frozen=True, slots=True, kw_only=True)
class Graph:
    """root first; then `estimators` in order. report_root : whether the root's result is
    reported (it runs in any case)."""

    root: MotionSource
    estimators: tuple[Estimator, ...]
    report_root: bool = True


@dataclass(frozen=True, slots=True, kw_only=True)
class GraphRun:
    """results : the reported results by name, in `EstimatorName` order; timing_s : seconds
    per estimator that ran; motion : the root's motion (None when it was skipped)."""

    results: dict[EstimatorName, EstimatorResult]
    timing_s: dict[str, float]
    motion: Motion | None


# --- the five estimators -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class EkfEstimator:
    """Filter, smoother and dead reckoning (`estimators.ekf`); the smoother's motion goes on."""

    options: ekf_options.EkfOptions = field(default_factory=ekf_options.EkfOptions)
    implementation: ekf.EkfImplementation = ekf.EkfImplementation.COMPILED
    alignments: tuple[str, ...] = ("origin", "se2")

    @property
    def name(self) -> EstimatorName:
        return EstimatorName.EKF

    @property
    def activity(self) -> str:
        return "filter, smoother, dead reckoning"

    @property
    def reads(self) -> frozenset[str]:
        return ekf.READS

    @property
    def needs(self) -> tuple[EstimatorName, ...]:
        return ()

    @property
    def uses(self) -> tuple[EstimatorName, ...]:
        return ()

    def prepare(self, inputs: AnalysisInputs) -> None:
        del inputs

    def run(self, inputs: AnalysisInputs, upstream: Upstream) -> ekf.EkfResult:
        del upstream
        return ekf.run(
            inputs,
            options=self.options,
            implementation=self.implementation,
            alignments=self.alignments,
        )

    def skip(self, reason: str) -> ekf.EkfResult:
        return ekf.EkfResult(skipped=reason)

    def motion(self, result: EstimatorResult) -> Motion | None:
        assert isinstance(result, ekf.EkfResult)
        return None if result.skipped is not None else result.motion()

    def summary(self, result: EstimatorResult) -> str:
        assert isinstance(result, ekf.EkfResult)
        return f"{result.events} measurements"


@dataclass(frozen=True, slots=True, kw_only=True)
class ComEstimator:
    """Centre of mass and mass from the mount loads (`estimators.com`); takes no motion."""

    @property
    def name(self) -> EstimatorName:
        return EstimatorName.COM

    @property
    def reads(self) -> frozenset[str]:
        return com.READS

    @property
    def needs(self) -> tuple[EstimatorName, ...]:
        return ()

    @property
    def uses(self) -> tuple[EstimatorName, ...]:
        return ()

    def prepare(self, inputs: AnalysisInputs) -> None:
        del inputs

    def run(self, inputs: AnalysisInputs, upstream: Upstream) -> com.ComResult:
        del upstream
        return com.run(inputs)

    def skip(self, reason: str) -> com.ComResult:
        return com.ComResult(skipped=reason)


@dataclass(frozen=True, slots=True, kw_only=True)
class DissipativeEstimator:
    """Dissipative forces (`estimators.dissipative`) on the EKF's motion, with com's CoM.

    with_com : whether com runs before it and hands on its result; without, it runs com
    itself and so also reads `com.READS`.
    """

    with_com: bool = True

    @property
    def name(self) -> EstimatorName:
        return EstimatorName.DISSIPATIVE

    @property
    def needs(self) -> tuple[EstimatorName, ...]:
        return ()

    @property
    def reads(self) -> frozenset[str]:
        return dissipative.READS if self.with_com else dissipative.READS | com.READS

    @property
    def uses(self) -> tuple[EstimatorName, ...]:
        return (EstimatorName.EKF, EstimatorName.COM) if self.with_com else (EstimatorName.EKF,)

    def prepare(self, inputs: AnalysisInputs) -> None:
        del inputs

    def run(self, inputs: AnalysisInputs, upstream: Upstream) -> dissipative.DissipativeResult:
        com_result = upstream.results.get(EstimatorName.COM)
        assert com_result is None or isinstance(com_result, com.ComResult)
        return dissipative.run(inputs, motion=upstream.motion, com_result=com_result)

    def skip(self, reason: str) -> dissipative.DissipativeResult:
        return dissipative.DissipativeResult(skipped=reason)


@dataclass(frozen=True, slots=True, kw_only=True)
class CasterEstimator:
    """Caster swivel-angle models (`estimators.caster`) on the EKF's motion."""

    @property
    def name(self) -> EstimatorName:
        return EstimatorName.CASTER

    @property
    def reads(self) -> frozenset[str]:
        return caster.READS

    @property
    def needs(self) -> tuple[EstimatorName, ...]:
        return ()

    @property
    def uses(self) -> tuple[EstimatorName, ...]:
        return (EstimatorName.EKF,)

    def prepare(self, inputs: AnalysisInputs) -> None:
        del inputs

    def run(self, inputs: AnalysisInputs, upstream: Upstream) -> caster.CasterResult:
        return caster.run(inputs, motion=upstream.motion)

    def skip(self, reason: str) -> caster.CasterResult:
        return caster.CasterResult(skipped=reason)


@dataclass(frozen=True, slots=True, kw_only=True)
class ReplayEstimator:
    """The controller replayed over the logged inputs (`estimators.replay`).

    pose : "truth" (what the log's controller saw) or "ekf" (the EKF's motion: it then needs
    the EKF, and is skipped when the EKF was).
    """

    pose: str = "truth"

    @property
    def name(self) -> EstimatorName:
        return EstimatorName.REPLAY

    @property
    def reads(self) -> frozenset[str]:
        return replay.READS

    @property
    def needs(self) -> tuple[EstimatorName, ...]:
        return (EstimatorName.EKF,) if self.pose == "ekf" else ()

    @property
    def uses(self) -> tuple[EstimatorName, ...]:
        return ()

    def prepare(self, inputs: AnalysisInputs) -> None:
        replay.prepare(inputs)

    def run(self, inputs: AnalysisInputs, upstream: Upstream) -> replay.ReplayResult:
        return replay.run(inputs, motion=upstream.motion, pose=self.pose)

    def skip(self, reason: str) -> replay.ReplayResult:
        return replay.ReplayResult(skipped=reason)


def estimator_graph(config: AnalysisConfig) -> Graph:
    """The graph of `config.only` (the EKF always: it is the root)."""
    selected = set(config.only)
    nodes: dict[EstimatorName, Estimator] = {
        EstimatorName.COM: ComEstimator(),
        EstimatorName.REPLAY: ReplayEstimator(),
        EstimatorName.DISSIPATIVE: DissipativeEstimator(with_com=EstimatorName.COM in selected),
        EstimatorName.CASTER: CasterEstimator(),
    }
    return Graph(
        root=EkfEstimator(
            options=config.ekf_options,
            implementation=config.ekf_implementation,
            alignments=config.alignments,
        ),
        estimators=tuple(nodes[name] for name in ORDER if name in selected),
        report_root=EstimatorName.EKF in selected,
    )


# --- the runner --------------------------------------------------------------------------------


def release(inputs: AnalysisInputs, keep: frozenset[str]) -> AnalysisInputs:
    """`inputs` with every topic field not in `keep` emptied (metadata records stay)."""
    empty: dict[str, Any] = {
        f.name: (f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        for f in dataclasses.fields(inputs)
        if f.name not in keep
        and f.name not in METADATA_FIELDS
        and getattr(inputs, f.name) not in (None, {})
    }
    return dataclasses.replace(inputs, **empty) if empty else inputs


def _timed(fn: Callable[..., Any], /, *args: Any) -> tuple[Any, float]:
    t0 = time.perf_counter()
    return fn(*args), time.perf_counter() - t0


def run_graph(
    load_inputs: Callable[[], AnalysisInputs],
    graph: Graph,
    *,
    on_start: Callable[[AnalysisInputs], None] | None = None,
    on_result: OnResult | None = None,
    progress: Progress | None = None,
) -> GraphRun:
    """Run every estimator of `graph` on the inputs `load_inputs()` gives.

    This function holds the only reference to the inputs (hence the callable), so it can let
    go of the topics the remaining estimators do not read. `on_start(inputs)` runs on the
    calling thread while the root runs on its worker; `on_result(result, motion)` is called
    on the calling thread as each result is ready (the root's too, reported or not) and
    returns the result to keep.
    """
    from concurrent.futures import ThreadPoolExecutor

    say = progress if progress is not None else (lambda _: None)
    inputs = load_inputs()
    root = graph.root
    timing: dict[str, float] = {}
    say(f"{root.name}: {root.activity} (on a worker thread) ...")
    with ThreadPoolExecutor(1, thread_name_prefix=f"amr-tool-{root.name}") as pool:
        # the root sees only its own topics, so that those read by no estimator (an hour's
        # true contact wrenches: 0.14 GB) go once `on_start` has taken its part of them
        future = pool.submit(_timed, root.run, release(inputs, root.reads), Upstream())
        if on_start is not None:
            on_start(inputs)
        inputs = release(inputs, root.reads.union(*(n.reads for n in graph.estimators)))
        for node in graph.estimators:
            node.prepare(inputs)
        root_result, timing[root.name] = future.result()
        del future  # it holds the full result (an hour's EKF tables: 0.4 GB) otherwise
    motion = root.motion(root_result)
    if root_result.skipped is None:
        say(f"{root.name}: {root.summary(root_result)} in {timing[root.name]:.2f} s")

    def keep(result: EstimatorResult) -> EstimatorResult:
        return on_result(result, motion) if on_result is not None else result

    done: dict[EstimatorName, EstimatorResult] = {root.name: keep(root_result)}
    del root_result
    for i, node in enumerate(graph.estimators):
        inputs = release(inputs, frozenset[str]().union(*(n.reads for n in graph.estimators[i:])))
        say(f"{node.name} ...")
        missing = [n for n in node.needs if n not in done or done[n].skipped is not None]
        if missing:
            first = done.get(missing[0])
            why = "did not run" if first is None else f"was skipped: {first.skipped}"
            result = node.skip(f"needs {missing[0]}, which {why}")
        else:
            takes = (*node.needs, *node.uses)
            upstream = Upstream(
                motion=motion if root.name in takes else None,
                results={n: done[n] for n in takes if n in done},
            )
            result, timing[node.name] = _timed(node.run, inputs, upstream)
        done[node.name] = keep(result)
        del result  # the full result: its tables go once written, not after the next estimator
    reported = {n: r for n, r in done.items() if n != root.name or graph.report_root}
    return GraphRun(
        results={n: reported[n] for n in EstimatorName if n in reported},
        timing_s=timing,
        motion=motion,
    )
