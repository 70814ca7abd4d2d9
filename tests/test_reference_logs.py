"""The reference logs in datasets/reference/: sizes, coverage, expectation files, and
deterministic regeneration (same scenario and seed -> the same decoded messages)."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import read_log, scan_log
from amr_tool.estimators.checks import parse_expectations
from amr_tool.estimators.reference_results import (
    decoded_differences,
    expect_toml,
    results_differences,
)
from amr_tool.sim.reference_logs import (
    MAX_LOG_BYTES,
    MAX_TOTAL_BYTES,
    REFERENCE_DIR,
    load_manifest,
    log_path,
    simulate_run,
)

RUNS = load_manifest()


def test_sizes_within_limits() -> None:
    sizes = {name: log_path(name).stat().st_size for name in RUNS}
    assert all(size <= MAX_LOG_BYTES for size in sizes.values()), sizes
    assert sum(sizes.values()) <= MAX_TOTAL_BYTES
    assert MAX_LOG_BYTES == 3_000_000 and MAX_TOTAL_BYTES == 15_000_000  # issue 8's limits


def test_manifest_covers_the_issue() -> None:
    circles = {
        (run.payload is not None, run.controller)
        for run in RUNS.values()
        if run.scenario == "circle"
    }
    assert circles == {(False, "ff"), (False, "noff"), (True, "ff"), (True, "noff")}
    scenarios = {run.scenario for run in RUNS.values()}
    assert {"stop_and_go", "reverse"} <= scenarios
    assert {"caster_straight_after_s0", "caster_straight_after_s344"} <= scenarios
    # The loaded circles carry the thesis's section 5.2 load.
    loaded = [r.payload for r in RUNS.values() if r.scenario == "circle" and r.payload]
    assert all(p == (20.0, (0.40, 0.20)) for p in loaded)
    # No stray logs without a manifest entry.
    assert {p.stem for p in REFERENCE_DIR.glob("*.mcap")} == set(RUNS)


@pytest.mark.parametrize("name", sorted(RUNS))
def test_each_log_matches_its_manifest_entry(name: str) -> None:
    run = RUNS[name]
    scan = scan_log(log_path(name))
    assert not scan.damaged
    assert scan.metadata[topics.META_RUN]["seed"] == str(run.seed)
    scenario = json.loads(scan.metadata[topics.META_SCENARIO]["json"])
    assert scenario["name"] == run.scenario
    robot = tomllib.loads(scan.metadata[topics.META_ROBOT]["toml"])
    if run.payload is None:
        assert "payload" not in robot
    else:
        assert robot["payload"]["mass_kg"] == run.payload[0]
        assert tuple(robot["payload"]["position_m"]) == run.payload[1]
    controller = json.loads(scan.metadata[topics.META_CONTROLLER]["json"])
    if run.controller == "open_loop":
        assert controller == {"kind": "open_loop"}
    else:
        assert controller["force_feedback"] is (run.controller == "ff")
    odom = next(t for t in scan.topics if t.topic == topics.TRUE_ODOM)
    assert (odom.last_ns - odom.first_ns) * 1e-9 == pytest.approx(run.duration_s, abs=1e-9)


@pytest.mark.parametrize("name", sorted(RUNS))
def test_expectations_parse_and_agree_with_expected_results(name: str) -> None:
    """Each expect.toml parses, and every `value` it holds is the expected.json value."""
    text = (REFERENCE_DIR / f"{name}.expect.toml").read_text()
    exp = parse_expectations(text, name)
    expected = json.loads((REFERENCE_DIR / f"{name}.expected.json").read_text())
    assert "timing_s" not in expected and "path" not in expected["log"]
    assert {"run", "rates_hz", "estimators"} <= set(expected)
    kinds = {c.kind for c in exp.checks}
    assert kinds == {"metric", "rate"}
    from amr_tool.estimators.checks import check_context, lookup

    context = check_context(expected, expected["run"])
    for c in exp.checks:
        if c.value is not None:
            assert lookup(context, c.metric or "") == c.value, c.name


@pytest.mark.parametrize("name", sorted(RUNS))
def test_expect_toml_is_written_from_the_expected_results(name: str) -> None:
    """`make reference` writes NAME.expect.toml from NAME.expected.json and the manifest
    entry alone: the stored pair agrees, so --check need not compare the .toml."""
    expected = json.loads((REFERENCE_DIR / f"{name}.expected.json").read_text())
    stored = (REFERENCE_DIR / f"{name}.expect.toml").read_text()
    assert expect_toml(name, expected, RUNS[name].description) == stored


def test_reverse_flips_casters_and_circles_do_not() -> None:
    """Physics the summary must see: reversing turns the trailing casters round."""
    for name, run in RUNS.items():
        expected = json.loads((REFERENCE_DIR / f"{name}.expected.json").read_text())
        flips = expected["run"]["caster_flips"]
        if run.scenario == "reverse":
            assert flips == 4
        elif run.scenario == "circle":
            assert flips == 0


def test_results_differences() -> None:
    old = {"a": {"b": 1.0, "c": [1.0, 2.0]}, "d": "x", "n": float("nan")}
    new = {"a": {"b": 1.5, "c": [1.0, 2.0]}, "e": True, "n": float("nan")}
    assert results_differences(old, new) == [
        "  ~ a.b: 1.0 -> 1.5  (change +0.5)",
        "  - d = 'x'",
        "  + e = True",
    ]


@pytest.mark.slow
@pytest.mark.sim
def test_regeneration_reproduces_decoded_messages(tmp_path: Path) -> None:
    """Re-simulate the shortest reference log from its manifest entry: every decoded message
    (stamps, fields, frame ids), the metadata and the URDF equal the stored log's."""
    name = min(RUNS, key=lambda n: (RUNS[n].duration_s, n))
    new = tmp_path / f"{name}.mcap"
    simulate_run(RUNS[name], new)
    differences = decoded_differences(log_path(name), new)
    assert differences == [], (
        "the simulator no longer reproduces the stored reference log; if the change is "
        "intended, run `make reference`, review its diff and commit the new logs:\n"
        + "\n".join(differences[:20])
    )
    # and the comparison is not vacuous: the logs hold data
    log = read_log(new, [topics.IMU])
    assert len(log.topics[topics.IMU]) == round(RUNS[name].duration_s * 200)


@pytest.mark.parametrize("name", sorted(RUNS))
def test_expected_centre_of_mass_is_the_closed_form(name: str) -> None:
    """The stored CoM expectations are physics, not just today's output: within 1 cm (the
    check's tolerance) of the whole robot's CoM from its description's rigid bodies."""
    from amr_tool.datasets.robot import com_in_base_m, parse_robot, total_mass_kg

    scan = scan_log(log_path(name))
    robot = parse_robot(scan.metadata[topics.META_ROBOT]["toml"], name)
    expected = json.loads((REFERENCE_DIR / f"{name}.expected.json").read_text())["estimators"]
    truth = com_in_base_m(robot)
    assert expected["com"]["com_m"][0] == pytest.approx(truth[0], abs=0.01)
    assert expected["com"]["com_m"][1] == pytest.approx(truth[1], abs=0.01)
    assert expected["com"]["total_mass_kg"] == pytest.approx(total_mass_kg(robot), abs=2.0)
