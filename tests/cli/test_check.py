"""`amr-tool check`: expectation parsing and evaluation on synthetic metrics, JUnit XML,
GitHub annotations, exit codes, and a directory of logs."""

from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from amr_tool.cli.main import main
from amr_tool.datasets.robot import thesis_robot
from amr_tool.datasets.synthetic import SyntheticConfig, write_synthetic_log
from amr_tool.errors import ExitCode
from amr_tool.estimators.checks import (
    ExpectationFileError,
    LogOutcome,
    Status,
    check_context,
    evaluate,
    github_annotations,
    junit_xml,
    lookup,
    parse_expectations,
)

REPORT = {
    "warning_count": 2,
    "log": {"damaged": False},
    "estimators": {
        "ekf": {"nees": {"smoother": {"mean": 5.02, "mean_bounds_95": [4.89, 5.11]}}},
        "com": {"com_m": [0.085, 0.041, 0.2], "total_mass_kg": 80.4},
    },
}
RUN = {"tracking": {"rmse_m": 0.031}, "caster_flips": 0}
RATES = {"/imu/data": 199.0, "/joint_states": 95.0}


def _outcomes(text: str) -> list[tuple[str, Status]]:
    exp = parse_expectations(text, "test.toml")
    return [(o.check.name, o.status) for o in evaluate(exp, check_context(REPORT, RUN), RATES)]


def test_lookup_paths() -> None:
    ctx = check_context(REPORT, RUN)
    assert lookup(ctx, "com.com_m[1]") == 0.041
    assert lookup(ctx, "com.com_m.1") == 0.041
    assert lookup(ctx, "estimators.com.total_mass_kg") == 80.4
    assert lookup(ctx, "run.tracking.rmse_m") == 0.031
    assert lookup(ctx, "log.damaged") is False
    assert lookup(ctx, "com.com_m[3]") is not None  # the sentinel, not an element
    assert lookup(ctx, "com.com_m[3]") is lookup(ctx, "nope.nothing")


@pytest.mark.parametrize(
    ("body", "status"),
    [
        ('metric = "run.tracking.rmse_m"\nmax = 0.05', Status.PASS),
        ('metric = "run.tracking.rmse_m"\nmax = 0.03', Status.FAIL),
        ('metric = "run.tracking.rmse_m"\nmin = 0.01\nmax = 0.04', Status.PASS),
        ('metric = "run.tracking.rmse_m"\nmin = 0.032', Status.FAIL),
        ('metric = "com.com_m[0]"\nvalue = 0.09\ntolerance = 0.01', Status.PASS),  # 5 mm off
        ('metric = "com.com_m[0]"\nvalue = 0.1\ntolerance = 0.01', Status.FAIL),  # 15 mm off
        ('metric = "com.total_mass_kg"\nvalue = 80.0\ntolerance_rel = 0.01', Status.PASS),
        ('metric = "com.total_mass_kg"\nvalue = 79.0\ntolerance_rel = 0.01', Status.FAIL),
        (
            'metric = "ekf.nees.smoother.mean"\nbounds = "ekf.nees.smoother.mean_bounds_95"',
            Status.PASS,
        ),
        ('metric = "ekf.nees.smoother.mean"\nbounds = [4.0, 5.0]', Status.FAIL),
        ('metric = "run.caster_flips"\nequals = 0', Status.PASS),
        ('metric = "log.damaged"\nequals = true', Status.FAIL),
        ('metric = "warning_count"\nequals = 0', Status.FAIL),
        ('metric = "replay.torque_max_abs_error_nm"\nmax = 1e-9', Status.FAIL),
        ('metric = "replay.torque_max_abs_error_nm"\nmax = 1e-9\nrequired = false', Status.SKIP),
        ('metric = "log.damaged"\nmax = 1', Status.FAIL),  # not a number
        (
            'kind = "rate"\ntopic = "/imu/data"\nexpected_hz = 200\ntolerance_rel = 0.02',
            Status.PASS,
        ),
        (
            'kind = "rate"\ntopic = "/joint_states"\nexpected_hz = 100\ntolerance_rel = 0.02',
            Status.FAIL,
        ),
        ('kind = "rate"\ntopic = "/odom"\nexpected_hz = 50\ntolerance_rel = 0.02', Status.FAIL),
    ],
)
def test_each_condition(body: str, status: Status) -> None:
    [(_, got)] = _outcomes(f"[[check]]\n{body}\n")
    assert got == status


@pytest.mark.parametrize(
    ("body", "words"),
    [
        ('metric = "a"\nmaximum = 1', "unknown keys ['maximum']"),
        ('metric = "a"\nmax = 1\nvalue = 2\ntolerance = 1', "exactly one of"),
        ('metric = "a"\nvalue = 2', "needs one of tolerance"),
        ('metric = "a"\nmax = "big"', "'max' must be a finite number"),
        ('metric = "a"\nmin = 2\nmax = 1', "min > max"),
        ('metric = "a"\nvalue = 1\ntolerance = -1', "negative tolerance"),
        ('kind = "rate"\ntopic = "/imu"\nexpected_hz = 200', "needs 'expected_hz' and"),
        ('kind = "speed"', "use 'metric' or 'rate'"),
        ("max = 1", "needs 'metric'"),
    ],
)
def test_bad_expectation_files_name_the_check(body: str, words: str) -> None:
    with pytest.raises(ExpectationFileError) as info:
        parse_expectations(f"[[check]]\nname = 'x'\n{body}\n", "team.toml")
    assert "team.toml" in str(info.value) and "number 1" in str(info.value)
    assert words in str(info.value)
    assert info.value.exit_code == ExitCode.BAD_INPUT


def test_bad_top_level() -> None:
    for text, words in (
        ("", "no [[check]]"),
        ("checks = 1", "unknown keys ['checks']"),
        ("format_version = 2\n[[check]]\nmetric='a'\nmax=1", "version 1"),
        ("[[check]\n", "not valid TOML"),
    ):
        with pytest.raises(ExpectationFileError, match=words.replace("[", r"\[")):
            parse_expectations(text, "x.toml")


def _results() -> list[LogOutcome]:
    exp = parse_expectations(
        "[[check]]\nname = 'tracking'\nmetric = 'run.tracking.rmse_m'\nmax = 0.02\n"
        "[[check]]\nmetric = 'com.com_m[0]'\nvalue = 0.09\ntolerance = 0.01\n"
        "[[check]]\nmetric = 'replay.x'\nmax = 1\nrequired = false\n",
        "e.toml",
    )
    good = evaluate(exp, check_context(REPORT, RUN), RATES)
    return [
        LogOutcome(log="logs/a,b.mcap", outcomes=tuple(good), time_s=1.5),
        LogOutcome(log="logs/c.mcap", error="Cannot read log logs/c.mcap: not MCAP.\nFix it."),
    ]


def test_junit_xml_counts() -> None:
    root = ET.fromstring(junit_xml(_results()))
    assert root.tag == "testsuites"
    assert (root.get("tests"), root.get("failures"), root.get("errors"), root.get("skipped")) == (
        "4",
        "1",
        "1",
        "1",
    )
    a, c = root.findall("testsuite")
    assert a.get("name") == "logs/a,b.mcap" and a.get("tests") == "3" and a.get("time") == "1.500"
    cases = a.findall("testcase")
    assert [case.get("name") for case in cases] == ["tracking", "com.com_m[0]", "replay.x"]
    failure = cases[0].find("failure")
    assert failure is not None and "0.031" in (failure.get("message") or "")
    assert cases[1].find("failure") is None and cases[2].find("skipped") is not None
    assert c.get("errors") == "1" and c.find("testcase/error") is not None


def test_github_annotations_format() -> None:
    lines = github_annotations(_results())
    assert len(lines) == 2  # one failed check, one unreadable log
    assert lines[0].startswith("::error file=logs/a%2Cb.mcap,title=amr-tool check%3A tracking::")
    assert "run.tracking.rmse_m = 0.031" in lines[0]
    assert lines[1].startswith("::error file=logs/c.mcap,title=amr-tool check%3A log not checked::")
    assert "\n" not in lines[1] and "%0A" in lines[1]


# --- the command, on synthetic logs ---------------------------------------------------------

RATE_PASS = """
[[check]]
kind = "rate"
topic = "/imu/data"
expected_hz = 200
tolerance_rel = 0.02
"""
RATE_FAIL = RATE_PASS.replace("200", "250")


@pytest.fixture(scope="module")
def synthetic_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("logs") / "synthetic.mcap"
    write_synthetic_log(path, thesis_robot(), SyntheticConfig(duration_s=6.0, seed=3))
    return path


def _run(args: list[str]) -> int:
    try:
        main(args)
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


def test_exit_codes_and_junit(
    synthetic_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ok, bad = tmp_path / "ok.toml", tmp_path / "bad.toml"
    ok.write_text(RATE_PASS)
    bad.write_text(RATE_PASS + RATE_FAIL)
    junit = tmp_path / "ci" / "junit.xml"
    assert _run(["check", str(synthetic_log), "--expect", str(ok), "--junit", str(junit)]) == 0
    assert ET.parse(junit).getroot().get("failures") == "0"
    capsys.readouterr()
    assert _run(["check", str(synthetic_log), "--expect", str(bad), "--junit", str(junit)]) == 1
    out = capsys.readouterr().out
    assert "FAIL" in out and "1 failed" in out and "::error" not in out
    assert ET.parse(junit).getroot().get("failures") == "1"
    assert not [p for p in junit.parent.iterdir() if p.name.startswith(".")]  # no temp files
    assert _run(["check", str(synthetic_log), "--expect", str(bad), "--github"]) == 1
    assert capsys.readouterr().out.count("::error file=") == 1


def test_github_actions_env_turns_annotations_on(
    synthetic_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(RATE_FAIL)
    monkeypatch.setenv("GITHUB_ACTIONS", "true")
    assert _run(["check", str(synthetic_log), "--expect", str(bad)]) == 1
    assert f"::error file={synthetic_log}" in capsys.readouterr().out


def test_bad_expectation_file_exits_4(synthetic_log: Path, tmp_path: Path) -> None:
    bad = tmp_path / "broken.toml"
    bad.write_text("[[check]]\nmetric = 'a'\n")
    assert _run(["check", str(synthetic_log), "--expect", str(bad)]) == ExitCode.BAD_INPUT


def test_directory_of_logs(
    synthetic_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    logs = tmp_path / "fleet"
    logs.mkdir()
    for name, text in (("a", RATE_PASS), ("b", RATE_PASS)):
        shutil.copyfile(synthetic_log, logs / f"{name}.mcap")
        (logs / f"{name}.expect.toml").write_text(text)
    junit = tmp_path / "j.xml"
    assert _run(["check", str(logs), "--junit", str(junit)]) == 0
    assert [s.get("name") for s in ET.parse(junit).getroot()] == [
        str(logs / "a.mcap"),
        str(logs / "b.mcap"),
    ]
    (logs / "b.expect.toml").write_text(RATE_FAIL)
    assert _run(["check", str(logs)]) == 1
    # One --expect for every log overrides the files beside them.
    good = tmp_path / "all.toml"
    good.write_text(RATE_PASS)
    assert _run(["check", str(logs), "--expect", str(good)]) == 0
    # A log without expectations is a usage error; an unreadable one is reported, exit 4.
    shutil.copyfile(synthetic_log, logs / "c.mcap")
    assert _run(["check", str(logs)]) == ExitCode.USAGE
    (logs / "c.mcap").write_bytes(b"not an mcap file")
    (logs / "c.expect.toml").write_text(RATE_PASS)
    capsys.readouterr()
    assert _run(["check", str(logs), "--expect", str(good), "--junit", str(junit)]) == 4
    root = ET.parse(junit).getroot()
    assert (root.get("tests"), root.get("errors")) == ("3", "1")
    assert "ERROR" in capsys.readouterr().out


def test_metric_checks_run_the_analysis(synthetic_log: Path, tmp_path: Path) -> None:
    """The synthetic log's reference is its true trajectory (datasets/synthetic.py), so the
    tracking error is zero; an absent optional metric is skipped."""
    exp = tmp_path / "m.toml"
    exp.write_text(
        "[[check]]\nmetric = 'ekf.trajectory.smoother.ate.se2.rmse_m'\nmax = 0.05\n"
        "[[check]]\nmetric = 'run.duration_s'\nvalue = 6.0\ntolerance = 0.02\n"
        "[[check]]\nmetric = 'log.damaged'\nequals = false\n"
        "[[check]]\nmetric = 'run.tracking.rmse_m'\nmax = 1e-12\n"
        "[[check]]\nmetric = 'replay.nothing'\nmax = 1\nrequired = false\n"
    )
    junit = tmp_path / "m.xml"
    assert _run(["check", str(synthetic_log), "--expect", str(exp), "--junit", str(junit)]) == 0
    root = ET.parse(junit).getroot()
    assert (root.get("tests"), root.get("failures"), root.get("skipped")) == ("5", "0", "1")
