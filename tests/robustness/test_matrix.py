"""Every command that reads a log or a file, against every kind of bad input.

Each case runs through the real entry point (`amr_tool.cli.main.main`) and must end in a
documented exit code with one error paragraph, or in results whose warning counts what was
skipped; never a traceback. The outcome (exit code and first line) is compared with
tests/robustness/outcomes.json, from which tests/robustness/make_table.py generates
docs/ROBUSTNESS.md: a behaviour change fails here until the outcomes are re-recorded with
`AMR_RECORD_OUTCOMES=1 pytest tests/robustness` and the table regenerated.
"""

from __future__ import annotations

import json
import os
import re
import stat
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import run_metadata
from amr_tool.datasets.robot import thesis_robot

HERE = Path(__file__).resolve().parent
OUTCOMES = HERE / "outcomes.json"
RECORD = os.environ.get("AMR_RECORD_OUTCOMES") == "1"

# --- inputs --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Env:
    """Where a case builds its inputs, and the session's base logs (bytes)."""

    tmp: Path
    kit: ModuleType
    base: dict[str, bytes]
    demo_key: str = "demo"
    log_duration_s: float = 0.3  # of the logs `log` writes (calibrate needs more than 2 s)

    @property
    def demo(self) -> bytes:
        """The log the byte-level cases damage (a simulated one for replay)."""
        return self.base[self.demo_key]

    def put(self, name: str, data: bytes) -> Path:
        path = self.tmp / "in" / name
        path.parent.mkdir(exist_ok=True)
        path.write_bytes(data)
        return path

    def log(self, name: str, **kwargs: object) -> Path:
        path = self.tmp / "in" / name
        path.parent.mkdir(exist_ok=True)
        kwargs.setdefault("duration_s", self.log_duration_s)
        return self.kit.write_log(path, **kwargs)  # type: ignore[no-any-return]


def _missing(env: Env) -> Path:
    return env.tmp / "in" / "no_such.mcap"


def _directory(env: Env) -> Path:
    d = env.tmp / "in" / "a_directory.mcap"
    d.mkdir()
    return d


def _fifo(env: Env) -> Path:
    # Root ignores permission bits, so "cannot be read" is exercised with a path that is no
    # regular file: opening a FIFO for reading would block until someone writes to it.
    path = env.tmp / "in" / "fifo.mcap"
    path.parent.mkdir(exist_ok=True)
    os.mkfifo(path)
    return path


def _unreadable(env: Env) -> Path:
    if os.geteuid() == 0:
        pytest.skip("runs as root, which ignores permission bits (the FIFO case covers open)")
    path = env.put("unreadable.mcap", env.demo)
    path.chmod(0)
    return path


def _meta(**changes: dict[str, str] | None) -> dict[str, dict[str, str]]:
    meta = {
        topics.META_RUN: run_metadata(seed=0, created_by="tests/robustness"),
        topics.META_ROBOT: {"toml": thesis_robot().source},
    }
    for name, value in changes.items():
        key = getattr(topics, name)
        if value is None:
            meta.pop(key, None)
        else:
            meta[key] = value
    return meta


def _newer_format(env: Env) -> Path:
    run = run_metadata(seed=0, created_by="tests/robustness")
    run["log_format_version"] = str(topics.LOG_FORMAT_VERSION + 98)
    return env.log("newer.mcap", metadata=_meta(META_RUN=run))


def _bad_format_version(env: Env) -> Path:
    run = run_metadata(seed=0, created_by="tests/robustness")
    run["log_format_version"] = "one point five"
    return env.log("bad_version.mcap", metadata=_meta(META_RUN=run))


LOG_CASES: dict[str, tuple[str, Callable[[Env], Path]]] = {
    "missing": ("the path does not exist", _missing),
    "directory": ("the path is a directory", _directory),
    "fifo": ("a FIFO, not a regular file (open would block)", _fifo),
    "unreadable": ("no read permission", _unreadable),
    "empty": ("an empty file", lambda env: env.put("empty.mcap", b"")),
    "not_mcap": (
        "a text file",
        lambda env: env.put("notes.mcap", b"time,x,y\n0,0,0\n1,1,1\n" * 20),
    ),
    "magic_only": ("only the 8 magic bytes", lambda env: env.put("magic.mcap", env.kit.MAGIC)),
    "foreign_mcap": (
        "an MCAP of another profile (JSON channel)",
        lambda env: env.kit.write_foreign_mcap(env.tmp / "in" / "foreign.mcap"),
    ),
    "no_channels": (
        "a valid ROS 2 MCAP without channels",
        lambda env: env.kit.write_empty_mcap(env.tmp / "in" / "nothing.mcap"),
    ),
    "truncated": (
        "cut off at 60 % of its bytes",
        lambda env: env.put("cut.mcap", env.kit.truncated(env.demo)),
    ),
    "crc_field": (
        "a chunk whose stored CRC does not match",
        lambda env: env.put("crc.mcap", env.kit.flip_crc(env.demo)),
    ),
    "crc_data": (
        "a flipped byte inside an uncompressed chunk",
        lambda env: env.put("crc_data.mcap", env.kit.corrupt_chunk_payload(env.base["plain"])),
    ),
    "huge_record": (
        "a record whose length claims 2**62 bytes",
        lambda env: env.put("huge.mcap", env.kit.huge_record_length(env.demo)),
    ),
    "huge_uncompressed": (
        "chunks claiming 1 TiB uncompressed",
        lambda env: env.put("huge_unc.mcap", env.kit.huge_uncompressed_size(env.demo)),
    ),
    "huge_inner": (
        "a message inside a chunk claiming 2**62 bytes",
        lambda env: env.put("huge_inner.mcap", env.kit.huge_inner_length(env.base["plain"])),
    ),
    "unknown_compression": (
        "chunks compressed with 'lzma'",
        lambda env: env.put("lzma.mcap", env.kit.unknown_compression(env.demo)),
    ),
    "schema_mismatch": (
        "Imu schema, payloads that are not Imu",
        lambda env: env.kit.write_schema_mismatch(env.tmp / "in" / "mismatch.mcap"),
    ),
    "nan_inf": (
        "7 NaN gyro samples and 4 inf wheel speeds",
        lambda env: env.log("nan.mcap", edit=env.kit.nan_inf_edit(7, 4)),
    ),
    "stamps_backwards": (
        "IMU header stamps go backwards (log times in order)",
        lambda env: env.log("back.mcap", edit=env.kit.stamps_backwards),
    ),
    "log_time_backwards": (
        "IMU log times jump back mid-file",
        lambda env: env.log("back_log.mcap", edit=env.kit.log_time_backwards),
    ),
    "duplicated": (
        "every IMU and joint-state message twice",
        lambda env: env.log("dup.mcap", edit=env.kit.duplicated),
    ),
    "clock_jump": (
        "every clock jumps +1 h half-way",
        lambda env: env.log("jump.mcap", edit=env.kit.clock_jump),
    ),
    "ten_times_rate": (
        "joint states at 10x their rate",
        lambda env: env.log("fast.mcap", edit=env.kit.ten_times_rate),
    ),
    "sensor_stops": (
        "the IMU stops for 5 s of a 7 s log",
        lambda env: env.put("stops.mcap", env.base["stops"]),
    ),
    "no_metadata": ("no metadata records", lambda env: env.log("nometa.mcap", metadata={})),
    "bad_robot_metadata": (
        "the robot record is not TOML",
        lambda env: env.log(
            "badrobot.mcap", metadata=_meta(META_ROBOT={"toml": "name = [unclosed"})
        ),
    ),
    "bad_scenario_metadata": (
        "scenario/controller records are not JSON",
        lambda env: env.log(
            "badjson.mcap",
            metadata=_meta(META_SCENARIO={"json": "{oops"}, META_CONTROLLER={"json": "[1,"}),
        ),
    ),
    "newer_format": ("log_format_version 99", _newer_format),
    "bad_format_version": ("log_format_version not a number", _bad_format_version),
}

LOG_COMMANDS: dict[str, Callable[[Path, Env], list[str]]] = {
    "info": lambda p, env: ["info", str(p)],
    "analyze": lambda p, env: ["analyze", str(p), "-o", str(env.tmp / "out")],
    "view": lambda p, env: ["view", str(p), "--no-open", "-o", str(env.tmp / "out.rrd")],
    "check": lambda p, env: ["check", str(p), "--expect", str(_expect(env))],
    "calibrate": lambda p, env: ["calibrate", str(p), "-o", str(env.tmp / "cal")],
}


LOG_COMMAND_ARGV = {**LOG_COMMANDS, "replay": lambda p, env: ["replay", str(p)]}


def _expect(env: Env) -> Path:
    path = env.tmp / "expect.toml"
    path.write_text(
        'format_version = 1\n[[check]]\nkind = "rate"\ntopic = "/imu/data"\n'
        "expected_hz = 200\ntolerance_rel = 0.5\n",
        encoding="utf-8",
    )
    return path


# --- robot files and options ---------------------------------------------------------------

ROBOT_TEXT = thesis_robot().source


def _robot_edit(pattern: str, replacement: str) -> str:
    text, n = re.subn(pattern, replacement, ROBOT_TEXT, count=1, flags=re.M)
    assert n == 1, pattern
    return text


ROBOT_CASES: dict[str, tuple[str, str | None]] = {
    "missing_file": ("the file does not exist", None),
    "empty_file": ("an empty file", ""),
    "not_toml": ("TOML syntax error", "name = \n[geometry\n"),
    "binary": ("binary bytes", "\x00\x01\x02MCAP"),
    "unknown_key": ("an unknown key", _robot_edit(r"^name = .*$", 'name = "x"\ncolour = "red"')),
    "missing_key": ("a required key missing", _robot_edit(r"^half_track_m = .*$", "")),
    "wrong_type": (
        "a string where a number goes",
        _robot_edit(r"^chassis_kg = .*$", 'chassis_kg = "60"'),
    ),
    "negative": ("a negative mass", _robot_edit(r"^chassis_kg = .*$", "chassis_kg = -60.0")),
    "nan": ("a NaN torque limit", _robot_edit(r"^max_torque_nm = .*$", "max_torque_nm = nan")),
    "inf": (
        "an infinite radius",
        _robot_edit(r"^drive_wheel_radius_m = .*$", "drive_wheel_radius_m = inf"),
    ),
    "wrong_length": (
        "a 2-vector where 3 go",
        _robot_edit(r"^chassis_size_m = .*$", "chassis_size_m = [1.4, 0.6]"),
    ),
    "impossible": (
        "caster pivot below its axle",
        _robot_edit(r"^caster_pivot_height_m = .*$", "caster_pivot_height_m = 0.03"),
    ),
    "table_as_number": (
        "a table given as a number",
        _robot_edit(r"^\[motors\]\nmax_torque_nm = .*\nmax_wheel_speed_radps = .*$", "").replace(
            'name = "thesis_amr"', 'name = "thesis_amr"\nmotors = 3'
        ),
    ),
    "newer_format": (
        "format_version 99",
        _robot_edit(r"^format_version = .*$", "format_version = 99"),
    ),
}

ROBOT_COMMANDS: dict[str, Callable[[Path, Path, Env], list[str]]] = {
    "analyze --robot": lambda r, log, env: [
        "analyze",
        str(log),
        "--robot",
        str(r),
        "-o",
        str(env.tmp / "out"),
    ],
    "view --robot": lambda r, log, env: [
        "view",
        str(log),
        "--no-open",
        "--robot",
        str(r),
        "-o",
        str(env.tmp / "o.rrd"),
    ],
    "simulate --robot": lambda r, log, env: [
        "simulate",
        "--scenario",
        "straight",
        "--duration",
        "0.05",
        "--robot",
        str(r),
        "-o",
        str(env.tmp / "sim.mcap"),
    ],
    "calibrate --robot": lambda r, log, env: [
        "calibrate",
        str(log),
        "--robot",
        str(r),
        "-o",
        str(env.tmp / "cal"),
    ],
    "demo-log --robot": lambda r, log, env: [
        "demo-log",
        "--duration",
        "0.1",
        "--robot",
        str(r),
        "-o",
        str(env.tmp / "d.mcap"),
    ],
}


RATE_FAIL = (
    b'format_version = 1\n[[check]]\nkind = "rate"\ntopic = "/imu/data"\n'
    b"expected_hz = 50\ntolerance_rel = 0.01\n"
)


def _option_cases() -> dict[str, tuple[str, Callable[[Path, Env], list[str]]]]:
    out = str
    return {
        "analyze --only bogus": (
            "unknown estimator",
            lambda log, env: ["analyze", str(log), "--only", "bogus", "-o", out(env.tmp / "o")],
        ),
        "analyze --only ,": (
            "empty estimator list",
            lambda log, env: ["analyze", str(log), "--only", ",", "-o", out(env.tmp / "o")],
        ),
        "analyze --ekf-option novalue": (
            "KEY=VALUE without =",
            lambda log, env: [
                "analyze",
                str(log),
                "--ekf-option",
                "novalue",
                "-o",
                out(env.tmp / "o"),
            ],
        ),
        "analyze --ekf-option unknown": (
            "an unknown EKF key",
            lambda log, env: [
                "analyze",
                str(log),
                "--ekf-option",
                "no_such_key=1",
                "-o",
                out(env.tmp / "o"),
            ],
        ),
        "analyze --ekf-option not a number": (
            "a value that is not a number",
            lambda log, env: [
                "analyze",
                str(log),
                "--ekf-option",
                "gyro_std_radps=fast",
                "-o",
                out(env.tmp / "o"),
            ],
        ),
        "analyze --ekf-option nan": (
            "a NaN noise",
            lambda log, env: [
                "analyze",
                str(log),
                "--ekf-option",
                "gyro_std_radps=nan",
                "-o",
                out(env.tmp / "o"),
            ],
        ),
        "analyze --wheel-radius-m -1": (
            "negative radius",
            lambda log, env: [
                "analyze",
                str(log),
                "--wheel-radius-m",
                "-1",
                "-o",
                out(env.tmp / "o"),
            ],
        ),
        "analyze --wheel-radius-m nan": (
            "NaN radius",
            lambda log, env: [
                "analyze",
                str(log),
                "--wheel-radius-m",
                "nan",
                "-o",
                out(env.tmp / "o"),
            ],
        ),
        "analyze --half-track-m abc": (
            "not a number",
            lambda log, env: [
                "analyze",
                str(log),
                "--half-track-m",
                "abc",
                "-o",
                out(env.tmp / "o"),
            ],
        ),
        "analyze -o FILE": (
            "the output is an existing file",
            lambda log, env: ["analyze", str(log), "-o", str(env.put("a_file", b"x"))],
        ),
        "analyze -o LOG's dir with LOG name": (
            "the output directory is the log itself",
            lambda log, env: ["analyze", str(log), "-o", str(log)],
        ),
        "analyze -o locked": (
            "another run holds the output directory",
            lambda log, env: ["analyze", str(log), "-o", str(_locked(env))],
        ),
        "analyze --topics missing": (
            "topic map file missing",
            lambda log, env: [
                "analyze",
                str(log),
                "--topics",
                out(env.tmp / "nope.toml"),
                "-o",
                out(env.tmp / "o"),
            ],
        ),
        "analyze --topics not TOML": (
            "topic map not TOML",
            lambda log, env: [
                "analyze",
                str(log),
                "--topics",
                str(env.put("t.toml", b"[topics\n")),
                "-o",
                out(env.tmp / "o"),
            ],
        ),
        "analyze --topics unknown canonical": (
            "a topic map key that is no canonical topic",
            lambda log, env: [
                "analyze",
                str(log),
                "--topics",
                str(env.put("t.toml", b'[topics]\n"/nope" = "/imu"\n')),
                "-o",
                out(env.tmp / "o"),
            ],
        ),
        "analyze --topics wrong type": (
            "a topic map value that is not a string",
            lambda log, env: [
                "analyze",
                str(log),
                "--topics",
                str(env.put("t.toml", b'[topics]\n"/imu/data" = 3\n')),
                "-o",
                out(env.tmp / "o"),
            ],
        ),
        "analyze no LOG": ("no argument", lambda log, env: ["analyze"]),
        "analyze --no-such-option": (
            "an unknown option",
            lambda log, env: ["analyze", str(log), "--no-such-option"],
        ),
        "info two logs": ("one argument too many", lambda log, env: ["info", str(log), str(log)]),
        "view --port 0": (
            "port out of range",
            lambda log, env: ["view", str(log), "--no-open", "--port", "0"],
        ),
        "view --web-port 70000": (
            "port out of range",
            lambda log, env: ["view", str(log), "--no-open", "--web", "--web-port", "70000"],
        ),
        "view -o LOG": (
            "the recording would overwrite the log",
            lambda log, env: ["view", str(log), "--no-open", "-o", str(log)],
        ),
        "simulate --duration -1": (
            "negative duration",
            lambda log, env: [
                "simulate",
                "--scenario",
                "straight",
                "--duration",
                "-1",
                "-o",
                out(env.tmp / "s.mcap"),
            ],
        ),
        "simulate --duration nan": (
            "NaN duration",
            lambda log, env: [
                "simulate",
                "--scenario",
                "straight",
                "--duration",
                "nan",
                "-o",
                out(env.tmp / "s.mcap"),
            ],
        ),
        "simulate --duration inf": (
            "infinite duration",
            lambda log, env: [
                "simulate",
                "--scenario",
                "straight",
                "--duration",
                "inf",
                "-o",
                out(env.tmp / "s.mcap"),
            ],
        ),
        "simulate --scenario bogus": (
            "unknown scenario",
            lambda log, env: ["simulate", "--scenario", "bogus", "-o", out(env.tmp / "s.mcap")],
        ),
        "simulate --scenario twist:missing": (
            "missing twist file",
            lambda log, env: [
                "simulate",
                "--scenario",
                "twist:" + out(env.tmp / "no.csv"),
                "-o",
                out(env.tmp / "s.mcap"),
            ],
        ),
        "simulate --scenario twist:bad": (
            "a twist file that is not CSV numbers",
            lambda log, env: [
                "simulate",
                "--scenario",
                "twist:" + str(env.put("tw.csv", b"t_s,v_mps,omega_radps\n0,fast,0\n")),
                "-o",
                out(env.tmp / "s.mcap"),
            ],
        ),
        "simulate --payload-at only": (
            "--payload-at without --payload-kg",
            lambda log, env: [
                "simulate",
                "--scenario",
                "straight",
                "--payload-at",
                "0.1,0",
                "-o",
                out(env.tmp / "s.mcap"),
            ],
        ),
        "simulate --payload-at a,b": (
            "payload position not numbers",
            lambda log, env: [
                "simulate",
                "--scenario",
                "straight",
                "--payload-kg",
                "10",
                "--payload-at",
                "a,b",
                "-o",
                out(env.tmp / "s.mcap"),
            ],
        ),
        "simulate --payload-kg -5": (
            "negative payload",
            lambda log, env: [
                "simulate",
                "--scenario",
                "straight",
                "--payload-kg",
                "-5",
                "-o",
                out(env.tmp / "s.mcap"),
            ],
        ),
        "simulate --payload-kg nan": (
            "NaN payload",
            lambda log, env: [
                "simulate",
                "--scenario",
                "straight",
                "--payload-kg",
                "nan",
                "-o",
                out(env.tmp / "s.mcap"),
            ],
        ),
        "simulate --payload-at off tray": (
            "payload off the tray",
            lambda log, env: [
                "simulate",
                "--scenario",
                "straight",
                "--payload-kg",
                "10",
                "--payload-at",
                "5,0",
                "-o",
                out(env.tmp / "s.mcap"),
            ],
        ),
        "simulate --controller xyz": (
            "unknown controller",
            lambda log, env: [
                "simulate",
                "--scenario",
                "straight",
                "--controller",
                "xyz",
                "-o",
                out(env.tmp / "s.mcap"),
            ],
        ),
        "simulate -o existing": (
            "output exists, no --overwrite",
            lambda log, env: [
                "simulate",
                "--scenario",
                "straight",
                "--duration",
                "0.05",
                "-o",
                str(log),
            ],
        ),
        "simulate -o missing dir": (
            "output directory missing",
            lambda log, env: [
                "simulate",
                "--scenario",
                "straight",
                "--duration",
                "0.05",
                "-o",
                out(env.tmp / "no" / "s.mcap"),
            ],
        ),
        "demo-log --duration 0": (
            "zero duration",
            lambda log, env: ["demo-log", "--duration", "0", "-o", out(env.tmp / "d.mcap")],
        ),
        "demo-log --speed -1": (
            "negative speed",
            lambda log, env: ["demo-log", "--speed", "-1", "-o", out(env.tmp / "d.mcap")],
        ),
        "check --expect missing": (
            "expectation file missing",
            lambda log, env: ["check", str(log), "--expect", out(env.tmp / "no.toml")],
        ),
        "check --expect not TOML": (
            "expectation file not TOML",
            lambda log, env: ["check", str(log), "--expect", str(env.put("e.toml", b"[[check]\n"))],
        ),
        "check --expect unknown key": (
            "an unknown key in a check",
            lambda log, env: [
                "check",
                str(log),
                "--expect",
                str(
                    env.put(
                        "e.toml",
                        b'format_version = 1\n[[check]]\nmetric = "run.distance_m"\nmaximum = 3\n',
                    )
                ),
            ],
        ),
        "check no expectation beside": (
            "no X.expect.toml beside the log",
            lambda log, env: ["check", str(log)],
        ),
        "check failing": (
            "a check that fails",
            lambda log, env: [
                "check",
                str(log),
                "--expect",
                str(
                    env.put(
                        "e.toml",
                        RATE_FAIL,
                    )
                ),
            ],
        ),
        "check empty dir": (
            "a directory without logs",
            lambda log, env: ["check", str(_directory(env)), "--expect", str(_expect(env))],
        ),
    }


def _calibrate_option_cases() -> dict[str, tuple[str, Callable[[Path, Env], list[str]]]]:
    def cal(*extra: str) -> Callable[[Path, Env], list[str]]:
        return lambda log, env: ["calibrate", str(log), *extra, "-o", str(env.tmp / "cal")]

    return {
        "calibrate --reference unknown": (
            "a reference topic the log lacks",
            cal("--reference", "/nope"),
        ),
        "calibrate --reference not a pose": (
            "a reference topic that is no pose (the IMU)",
            cal("--reference", topics.IMU),
        ),
        "calibrate --window-s 0": ("a window of 0 s", cal("--window-s", "0")),
        "calibrate --window-s nan": ("a NaN window", cal("--window-s", "nan")),
        "calibrate --wheel-radius-m -1": (
            "a negative nominal radius",
            cal("--wheel-radius-m", "-1"),
        ),
    }


OPTION_CASES = {**_option_cases(), **_calibrate_option_cases()}


def _locked(env: Env) -> Path:
    d = env.tmp / "locked"
    d.mkdir()
    (d / ".amr-tool.lock").write_text(f"{os.getpid()}\n")  # this process: alive
    return d


# --- fixtures and the outcome record ---------------------------------------------------------


@pytest.fixture(scope="session")
def base_logs(tmp_path_factory: pytest.TempPathFactory, kit: ModuleType) -> dict[str, bytes]:
    d = tmp_path_factory.mktemp("base")
    return {
        "demo": kit.write_log(d / "demo.mcap").read_bytes(),
        "plain": kit.write_log(d / "plain.mcap", compression="none").read_bytes(),
        "stops": kit.write_log(
            d / "stops.mcap", duration_s=7.0, edit=kit.sensor_stops(1.0, 6.0)
        ).read_bytes(),
    }


@pytest.fixture
def env(tmp_path: Path, kit: ModuleType, base_logs: dict[str, bytes]) -> Env:
    (tmp_path / "in").mkdir()
    return Env(tmp=tmp_path, kit=kit, base=base_logs)


def _load_outcomes() -> dict[str, dict[str, object]]:
    if not OUTCOMES.exists():
        return {}
    return json.loads(OUTCOMES.read_text(encoding="utf-8"))  # type: ignore[no-any-return]


def _settle(key: str, kit: ModuleType, outcome: object, env: Env, group: str) -> None:
    """Compare the outcome with the recorded one (or record it)."""
    kit.assert_clean(outcome)
    roots = [env.tmp]
    row = {
        "group": group,
        "code": outcome.code,  # type: ignore[attr-defined]
        "line": kit.normalise(outcome.first_line(), roots),  # type: ignore[attr-defined]
    }
    if RECORD:
        table = _load_outcomes()
        table[key] = row
        OUTCOMES.write_text(json.dumps(table, indent=1, sort_keys=True) + "\n", encoding="utf-8")
        return
    recorded = _load_outcomes().get(key)
    assert recorded == row, (
        f"{key}: outcome changed (recorded {recorded}, now {row}); if intended, re-record with "
        "AMR_RECORD_OUTCOMES=1 and regenerate docs/ROBUSTNESS.md (tests/robustness/make_table.py)"
    )


def _sha(path: Path) -> str | None:
    import hashlib

    if not path.is_file() or stat.S_ISFIFO(path.stat().st_mode):
        return None
    return hashlib.sha256(path.read_bytes()).hexdigest()


# Which exit codes each case may end in; everything else is a regression.
LOG_EXPECTED: dict[str, set[int]] = {
    "missing": {4},
    "directory": {4},
    "fifo": {4},
    "unreadable": {4},
    "empty": {4},
    "not_mcap": {4},
    "magic_only": {3, 4},
    "foreign_mcap": {4},
    "no_channels": {0, 4},
    "truncated": {3},
    "crc_field": {3},
    "crc_data": {3},
    "huge_record": {3},
    "huge_uncompressed": {3},
    "huge_inner": {3},
    "unknown_compression": {3},
    "schema_mismatch": {3, 4},
    "nan_inf": {0},
    "stamps_backwards": {0},
    "log_time_backwards": {0},
    "duplicated": {0},
    "clock_jump": {0},
    "ten_times_rate": {0},
    "sensor_stops": {0},
    "no_metadata": {0},
    "bad_robot_metadata": {0, 4},
    "bad_scenario_metadata": {0, 4},  # analyze refuses a malformed JSON record (inputs.py)
    "newer_format": {0},
    "bad_format_version": {0},
}


# Cases built by editing a synthetic log: it has no controller, so replay only refuses them.
SYNTHETIC_EDITS = {
    "nan_inf",
    "stamps_backwards",
    "log_time_backwards",
    "duplicated",
    "clock_jump",
    "ten_times_rate",
    "sensor_stops",
    "no_metadata",
    "bad_robot_metadata",
    "bad_scenario_metadata",
    "newer_format",
    "bad_format_version",
}
LOG_PAIRS = [(c, k) for c in LOG_COMMANDS for k in LOG_CASES]
# crc_data and huge_inner damage an uncompressed synthetic log: no closed-loop equivalent here.
LOG_PAIRS += [
    ("replay", k) for k in LOG_CASES if k not in SYNTHETIC_EDITS | {"crc_data", "huge_inner"}
]
LOG_PAIRS += [("replay", "no_controller")]
LOG_CASES["no_controller"] = (
    "a synthetic log (no controller record)",
    lambda env: env.put("synthetic.mcap", env.base["demo"]),
)
# Replay needs whole topics: when the damage took all of one, the log is unusable for it (4).
LOG_EXPECTED_REPLAY = {
    "no_controller": {4},
    "huge_record": {3, 4},
    "huge_uncompressed": {3, 4},
    "unknown_compression": {3, 4},
}


@pytest.fixture(scope="session")
def sim_log(tmp_path_factory: pytest.TempPathFactory, kit: ModuleType) -> bytes:
    """A short closed-loop simulated log (two chunks), for replay."""
    path = tmp_path_factory.mktemp("sim") / "sim.mcap"
    argv = ["simulate", "--scenario", "straight", "--duration", "1.2", "-o", str(path)]
    outcome = kit.run_cli(argv)
    assert outcome.code == 0, outcome.stderr
    return path.read_bytes()


CALIBRATE_LOG_S = 6.0


@pytest.fixture(scope="session")
def calibrate_logs(tmp_path_factory: pytest.TempPathFactory, kit: ModuleType) -> dict[str, bytes]:
    """The base logs at CALIBRATE_LOG_S (the stops log is 7 s already)."""
    d = tmp_path_factory.mktemp("calibrate_base")
    return {
        "demo": kit.write_log(d / "demo.mcap", duration_s=CALIBRATE_LOG_S).read_bytes(),
        "plain": kit.write_log(
            d / "plain.mcap", duration_s=CALIBRATE_LOG_S, compression="none"
        ).read_bytes(),
    }


@pytest.mark.parametrize(("command", "case"), LOG_PAIRS, ids=[f"{c}-{k}" for c, k in LOG_PAIRS])
def test_log_case(
    command: str, case: str, env: Env, kit: ModuleType, request: pytest.FixtureRequest
) -> None:
    if command == "replay":
        env = Env(
            tmp=env.tmp,
            kit=kit,
            base={**env.base, "sim": request.getfixturevalue("sim_log")},
            demo_key="sim",
        )
    if command == "calibrate":  # the fit needs four 0.5 s windows: the same damage, 6 s logs
        env = Env(
            tmp=env.tmp,
            kit=kit,
            base={**env.base, **request.getfixturevalue("calibrate_logs")},
            log_duration_s=CALIBRATE_LOG_S,
        )
    path = LOG_CASES[case][1](env)
    before = _sha(path)
    outcome = kit.run_cli(LOG_COMMAND_ARGV[command](path, env))
    assert _sha(path) == before  # the input is never modified
    allowed = LOG_EXPECTED_REPLAY.get(case) or LOG_EXPECTED[case]
    if command == "info" and case == "schema_mismatch":
        allowed = {0}  # info decodes no payload, by design: it cannot see this
    if command == "check":
        allowed = allowed | {1} if 0 in allowed else {4}  # check: unusable or damaged log = 4
        if case == "directory":
            allowed = {2}  # a directory is a valid target; one without logs is a usage error
        if case == "schema_mismatch":
            allowed = {0}  # a rate check reads no payload, as info
    if command == "calibrate" and case == "no_metadata":
        allowed = {2}  # no nominal geometry to calibrate: the error names --robot and its options
    assert outcome.code in allowed, (command, case, outcome.code, outcome.stderr)
    _settle(f"{command} × {case}", kit, outcome, env, "log")


ROBOT_EXPECTED = {name: {4} for name in ROBOT_CASES}


@pytest.mark.parametrize("case", list(ROBOT_CASES))
@pytest.mark.parametrize("command", list(ROBOT_COMMANDS))
def test_robot_case(command: str, case: str, env: Env, kit: ModuleType) -> None:
    text = ROBOT_CASES[case][1]
    robot = env.tmp / "robot.toml"
    if text is not None:
        robot.write_text(text, encoding="utf-8")
    log = env.put("demo.mcap", env.demo)
    before = (_sha(log), _sha(robot))
    outcome = kit.run_cli(ROBOT_COMMANDS[command](robot, log, env))
    assert (_sha(log), _sha(robot)) == before  # neither input is modified
    assert outcome.code in ROBOT_EXPECTED[case], (command, case, outcome.stderr)
    assert "robot" in outcome.error.lower() or str(robot.name) in outcome.error
    _settle(f"{command} × {case}", kit, outcome, env, "robot")


OPTION_EXPECTED: dict[str, set[int]] = {name: {2} for name in OPTION_CASES}
OPTION_EXPECTED.update(
    {
        "analyze -o locked": {5},
        "analyze --topics missing": {2, 4},
        "analyze --topics not TOML": {2, 4},
        "simulate --scenario twist:missing": {2, 4},
        "simulate --scenario twist:bad": {2, 4},
        "check --expect missing": {2, 4},
        "check --expect not TOML": {2, 4},
        "check --expect unknown key": {2, 4},
        "check no expectation beside": {2, 4},
        "check failing": {1},
        "check empty dir": {2, 4},
    }
)


@pytest.mark.parametrize("case", list(OPTION_CASES))
def test_option_case(case: str, env: Env, kit: ModuleType) -> None:
    log = env.put("demo.mcap", env.demo)
    before = _sha(log)
    outcome = kit.run_cli(OPTION_CASES[case][1](log, env))
    assert _sha(log) == before
    assert outcome.code in OPTION_EXPECTED[case], (case, outcome.code, outcome.stderr)
    _settle(case, kit, outcome, env, "option")


def _drop_counts(report: dict[str, object], topic_word: str) -> list[int]:
    """The sample counts in every warning that says samples of `topic_word` were dropped."""
    counts = []
    for lines in report["warnings"].values():  # type: ignore[attr-defined]
        for line in lines:
            if topic_word in line and "dropped" in line:
                counts += [int(n) for n in re.findall(r"\b(\d+) (?:\w+ )?samples", line)]
    return counts


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        # NaN gyro yaw rates, +inf wheel speeds
        (lambda kit: kit.nan_inf_edit(7, 4), {"imu": 7, "joint_states": 4}),
        # +inf right and NaN left wheel angles in different samples: 4 + 1 samples
        (lambda kit: kit.position_nonfinite_edit(4, 1), {"joint_states": 5}),
    ],
    ids=["nan_gyro_inf_speed", "inf_nan_wheel_angles"],
)
def test_non_finite_samples_are_counted_exactly(
    env: Env, kit: ModuleType, edit: Callable[[ModuleType], object], expected: dict[str, int]
) -> None:
    """analyze runs, and every warning about dropped samples gives the number injected."""
    log = env.log("nonfinite.mcap", edit=edit(kit))
    outcome = kit.run_cli(["analyze", str(log), "-o", str(env.tmp / "out")])
    assert outcome.code == 0, outcome.stderr
    report = json.loads((env.tmp / "out" / "metrics.json").read_text())
    for word, count in expected.items():
        counts = _drop_counts(report, word)
        assert counts and set(counts) == {count}, (word, counts, report["warnings"])


def test_every_documented_exit_code_is_produced() -> None:
    """Each exit code of errors.ExitCode / README.md comes out of at least one case."""
    from amr_tool.errors import ExitCode

    produced = {row["code"] for row in _load_outcomes().values()}
    assert {int(c) for c in ExitCode} <= produced, produced
    readme = (HERE.parents[1] / "README.md").read_text(encoding="utf-8")
    documented = {int(m) for m in re.findall(r"^\| (\d) \|", readme, flags=re.M)}
    assert documented == {int(c) for c in ExitCode}


def test_outcomes_cover_every_case() -> None:
    """The recorded table has exactly the cases defined here (no stale rows)."""
    keys = set(_load_outcomes())
    expected = {f"{c} × {k}" for c, k in LOG_PAIRS}
    expected |= {f"{c} × {k}" for c in ROBOT_COMMANDS for k in ROBOT_CASES}
    expected |= set(OPTION_CASES) | {"batch analyze × a directory of bad logs"}
    if os.geteuid() == 0:
        expected -= {f"{c} × unreadable" for c, k in LOG_PAIRS if k == "unreadable"}
    assert keys == expected, (sorted(expected - keys)[:5], sorted(keys - expected)[:5])


def test_robustness_doc_is_generated_from_the_outcomes() -> None:
    """docs/ROBUSTNESS.md is exactly what make_table.py renders from outcomes.json."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_table", HERE / "make_table.py")
    assert spec is not None and spec.loader is not None
    make_table = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make_table)
    expected = make_table.render(_load_outcomes())
    assert make_table.DOC.read_text(encoding="utf-8") == expected, (
        "docs/ROBUSTNESS.md is stale: run .venv/bin/python tests/robustness/make_table.py"
    )


def test_duplicates_and_gaps_are_counted_exactly(env: Env, kit: ModuleType) -> None:
    """Duplicated messages: the reader drops exactly the copies and says how many; a sensor
    silent for 5 s: analyze names the one gap and its length."""
    from amr_tool.datasets.mcap import read_log

    clean = read_log(env.put("clean.mcap", env.demo))
    dup = read_log(env.log("dup.mcap", edit=kit.duplicated))
    for topic in (topics.IMU, topics.JOINT_STATES):
        n = len(clean.topics[topic])
        assert len(dup.topics[topic]) == n
        assert f"topic {topic}: {n} duplicated messages" in " ".join(dup.warnings)
        np.testing.assert_array_equal(dup.topics[topic].stamp_ns, clean.topics[topic].stamp_ns)
    assert not dup.damaged  # nothing of the data was lost

    stops = env.put("stops.mcap", env.base["stops"])
    outcome = kit.run_cli(["analyze", str(stops), "-o", str(env.tmp / "out"), "--only", "ekf"])
    assert outcome.code == 0, outcome.stderr
    report = json.loads((env.tmp / "out" / "metrics.json").read_text())
    (line,) = [w for w in report["warnings"]["log"] if w.startswith(f"topic {topics.IMU}:")]
    gap_s = float(re.search(r"longest ([0-9.]+) s", line).group(1))  # type: ignore[union-attr]
    assert "1 gap(s)" in line and 5.0 <= gap_s <= 5.0 + 1 / 200 + 1e-6, line
    assert not [w for w in report["warnings"]["log"] if "gap" in w and topics.IMU not in w]


BATCH_CASES = ("empty", "not_mcap", "foreign_mcap", "truncated", "crc_field", "nan_inf")


@pytest.mark.slow
def test_batch_analyze_reports_every_bad_log(env: Env, kit: ModuleType) -> None:
    """One batch over a directory of bad logs and a good one: every row has its status, the
    batch exits 4 (some could not be analyzed), and no input changes."""
    import pandas as pd

    good = env.put("good.mcap", env.demo)
    for case in BATCH_CASES:
        built = LOG_CASES[case][1](env)
        built.rename(env.tmp / "in" / f"{case}.mcap")
    before = {p.name: _sha(p) for p in (env.tmp / "in").iterdir()}
    out = env.tmp / "batch"
    outcome = kit.run_cli(
        ["batch", "analyze", str(env.tmp / "in"), "-o", str(out), "--workers", "1"]
    )
    assert {p.name: _sha(p) for p in (env.tmp / "in").iterdir()} == before
    table = pd.read_parquet(out / "fleet.parquet")
    status = {Path(p).stem: s for p, s in zip(table["log"], table["status"], strict=True)}
    assert status == {
        good.stem: "ok",
        "empty": "error",
        "not_mcap": "error",
        "foreign_mcap": "error",
        "truncated": "damaged",
        "crc_field": "damaged",
        "nan_inf": "ok",
    }
    assert outcome.code == 4, outcome.stderr
    _settle("batch analyze × a directory of bad logs", kit, outcome, env, "log")
