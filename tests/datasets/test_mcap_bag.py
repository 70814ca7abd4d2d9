"""Bag directories (datasets/mcap/bag.py): a log split into three .mcap files by time, as
`ros2 bag record --max-bag-duration` writes it, reads and analyzes like the single file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from amr_tool.cli.main import main
from amr_tool.datasets.mcap import read_log, scan_log
from amr_tool.datasets.robot import thesis_robot
from amr_tool.datasets.synthetic import (
    SyntheticConfig,
    TopicColumns,
    synthetic_topics,
    write_synthetic_log,
)
from amr_tool.errors import ExitCode, LogReadError

TURTLEBOT3 = Path("/work/shared/data/turtlebot3/turtlebot3.mcap")
STATIC_TOPIC = "/tf_static_like"


def split_by_time(log: Path, directory: Path, names: list[str]) -> list[Path]:
    """Write the messages of `log` into len(names) files of equal time ranges; the metadata
    records and every message of STATIC_TOPIC go only into the first file."""
    directory.mkdir(parents=True)
    with log.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        t0 = summary.statistics.message_start_time
        t1 = summary.statistics.message_end_time + 1
        metadata = list(reader.iter_metadata())
        messages = list(reader.iter_messages(log_time_order=False))
    edges = [t0 + (t1 - t0) * k // len(names) for k in range(len(names) + 1)]
    paths = []
    for k, name in enumerate(names):
        path = directory / name
        with path.open("wb") as out:
            writer = Writer(out, compression=CompressionType.ZSTD)
            writer.start(profile="ros2", library="test_mcap_bag")
            if k == 0:
                for record in metadata:
                    writer.add_metadata(record.name, record.metadata)
            schemas: dict[int, int] = {}
            channels: dict[int, int] = {}
            for schema, channel, message in messages:
                first_only = channel.topic == STATIC_TOPIC
                inside = edges[k] <= message.log_time < edges[k + 1]
                if not (k == 0 if first_only else inside):
                    continue
                if schema.id not in schemas:
                    # Another id than the source's: the reader must merge by name and type.
                    schemas[schema.id] = writer.register_schema(
                        schema.name, schema.encoding, schema.data
                    )
                if channel.id not in channels:
                    channels[channel.id] = writer.register_channel(
                        channel.topic, channel.message_encoding, schemas[schema.id]
                    )
                writer.add_message(
                    channels[channel.id],
                    message.log_time,
                    message.data,
                    message.publish_time,
                    message.sequence,
                )
            writer.finish()
        paths.append(path)
    return paths


def write_metadata_yaml(directory: Path, names: list[str]) -> None:
    lines = ["rosbag2_bagfile_information:", "  storage_identifier: mcap", "  relative_file_paths:"]
    lines += [f"  - {name}" for name in names]
    (directory / "metadata.yaml").write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def single(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("single") / "synthetic.mcap"
    robot, config = thesis_robot(), SyntheticConfig(duration_s=12.0, seed=3)
    first = next(iter(synthetic_topics(robot, config)))
    static = TopicColumns(
        topic=STATIC_TOPIC,
        msgtype=first.msgtype,
        t_ns=first.t_ns[:1],
        columns={k: v[:1] for k, v in first.columns.items()},
        frame_id=first.frame_id,
        child_frame_id=first.child_frame_id,
        names=first.names,
    )
    stream = [*synthetic_topics(robot, config), static]
    write_synthetic_log(path, robot, config, topic_stream=stream)
    return path


# Names that sort against their time order: without metadata.yaml the start times decide.
NAMES = ["c_part.mcap", "a_part.mcap", "b_part.mcap"]


@pytest.fixture(scope="module", params=["metadata", "no_metadata", "metadata_reordered"])
def bag(request: pytest.FixtureRequest, single: Path, tmp_path_factory: pytest.TempPathFactory):
    directory = tmp_path_factory.mktemp("bag") / "bag"
    split_by_time(single, directory, NAMES)
    if request.param == "metadata":
        write_metadata_yaml(directory, NAMES)
    elif request.param == "metadata_reordered":
        # Paths in rosbag2's pre-Humble spelling, with the bag directory's name in front.
        write_metadata_yaml(directory, [f"bag/{n}" for n in NAMES])
    return directory


def test_split_puts_static_topic_and_metadata_in_the_first_file_only(bag: Path) -> None:
    first, *rest = (scan_log(bag / n) for n in NAMES)
    assert STATIC_TOPIC in {t.topic for t in first.topics} and first.metadata
    for scan in rest:
        assert STATIC_TOPIC not in {t.topic for t in scan.topics} and not scan.metadata


def test_scan_counts_equal_the_single_files(single: Path, bag: Path) -> None:
    one, merged = scan_log(single), scan_log(bag)
    assert merged.topics == one.topics
    assert merged.message_count == one.message_count
    assert merged.metadata == one.metadata
    assert not merged.damaged and merged.warnings == ()


def test_read_log_columns_equal_bitwise(single: Path, bag: Path) -> None:
    one, merged = read_log(single), read_log(bag)
    assert merged.topic_types == one.topic_types
    assert merged.metadata == one.metadata
    assert sorted(merged.topics) == sorted(one.topics)
    for topic, a in one.topics.items():
        b = merged.topics[topic]
        assert (b.msgtype, b.frame_id, b.child_frame_id, b.names) == (
            a.msgtype,
            a.frame_id,
            a.child_frame_id,
            a.names,
        )
        assert b.log_time_ns.tobytes() == a.log_time_ns.tobytes(), topic
        assert b.stamp_ns.tobytes() == a.stamp_ns.tobytes(), topic
        assert b.columns.keys() == a.columns.keys()
        for key, col in a.columns.items():
            assert b.columns[key].dtype == col.dtype
            assert b.columns[key].tobytes() == col.tobytes(), (topic, key)


def _outputs(out: Path, log: Path) -> dict[str, object]:
    report = json.loads((out / "metrics.json").read_text())

    def strip(node: object) -> object:
        if isinstance(node, dict):
            return {k: strip(v) for k, v in node.items() if k != "timing_s"}
        if isinstance(node, list):
            return [strip(v) for v in node]
        return "<log>" if node == str(log) else node

    files = {p.name: p.read_bytes() for p in sorted(out.iterdir()) if p.name != "metrics.json"}
    return {"metrics": strip(report), **files}


@pytest.fixture(scope="module")
def single_analysis(single: Path, tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("a") / "single"
    main(["analyze", str(single), "-o", str(out), "--only", "ekf,dissipative"])
    return _outputs(out, single)


def test_analyze_outputs_equal_the_single_files(
    bag: Path, single_analysis: dict[str, object], tmp_path: Path
) -> None:
    out = tmp_path / "merged"
    main(["analyze", str(bag), "-o", str(out), "--only", "ekf,dissipative"])
    merged = _outputs(out, bag)
    assert merged.keys() == single_analysis.keys()
    for name, content in single_analysis.items():
        assert merged[name] == content, name


def test_info_accepts_the_directory(bag: Path, capsys: pytest.CaptureFixture[str]) -> None:
    main(["info", str(bag), "--json"])
    report = json.loads(capsys.readouterr().out)
    assert STATIC_TOPIC in json.dumps(report)


def test_a_topic_of_two_types_is_an_error(single: Path, tmp_path: Path) -> None:
    directory = tmp_path / "bag"
    split_by_time(single, directory, NAMES)
    with single.open("rb") as f:
        schema_of = {c.topic: s for s, c, _ in make_reader(f).iter_messages()}
    static_type = schema_of[STATIC_TOPIC].name
    topic = next(t for t, s in schema_of.items() if s.name != static_type)
    with (directory / "z_extra.mcap").open("wb") as out:
        writer = Writer(out)
        writer.start(profile="ros2", library="test")
        s = schema_of[STATIC_TOPIC]
        channel = writer.register_channel(
            topic, "cdr", writer.register_schema(s.name, s.encoding, s.data)
        )
        writer.add_message(channel, 2**62, b"\x00\x01\x00\x00" + bytes(64), 2**62)
        writer.finish()
    with pytest.raises(LogReadError, match=f"topic {topic} is .* in .* but .* in z_extra.mcap"):
        read_log(directory)
    with pytest.raises(LogReadError, match=r"z_extra\.mcap"):
        scan_log(directory)


def test_damage_names_the_file(single: Path, tmp_path: Path) -> None:
    directory = tmp_path / "bag"
    split_by_time(single, directory, NAMES)
    middle = directory / NAMES[1]
    data = middle.read_bytes()
    middle.write_bytes(data[: len(data) * 2 // 3])
    log = read_log(directory)
    assert log.damaged
    assert log.warnings and all(w.startswith(f"{NAMES[1]}: ") for w in log.warnings)
    scan = scan_log(directory)
    assert scan.damaged and all(w.startswith(f"{NAMES[1]}: ") for w in scan.warnings)


@pytest.mark.parametrize(
    ("setup", "words"),
    [
        (lambda d: None, "no .mcap files"),
        (lambda d: write_metadata_yaml(d, ["gone.mcap"]), "lists gone.mcap"),
        (lambda d: (d / "metadata.yaml").write_text("- [unclosed"), "not a rosbag2 metadata"),
    ],
)
def test_unusable_directory_exits_4(
    setup, words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    directory = tmp_path / "bag"
    directory.mkdir()
    setup(directory)
    with pytest.raises(SystemExit) as exc:
        main(["info", str(directory)])
    assert exc.value.code == ExitCode.BAD_INPUT
    err = capsys.readouterr().err
    assert words in err and err.count("\n") == 1


@pytest.mark.skipif(not TURTLEBOT3.is_file(), reason="the TurtleBot3 log is not on this machine")
def test_turtlebot3_split_reads_like_the_file(tmp_path: Path) -> None:
    directory = tmp_path / "tb3"
    split_by_time(TURTLEBOT3, directory, NAMES)
    one, merged = read_log(TURTLEBOT3), read_log(directory)
    assert scan_log(directory).topics == scan_log(TURTLEBOT3).topics
    for topic, a in one.topics.items():
        b = merged.topics[topic]
        assert b.log_time_ns.tobytes() == a.log_time_ns.tobytes(), topic
        for key, col in a.columns.items():
            assert np.array_equal(b.columns[key], col, equal_nan=True), (topic, key)


def test_batch_finds_a_bag_below_as_one_log(single: Path, tmp_path: Path) -> None:
    from amr_tool.estimators.batch import discover_logs, fingerprint

    split_by_time(single, tmp_path / "fleet" / "bag", NAMES)
    write_metadata_yaml(tmp_path / "fleet" / "bag", NAMES)
    (tmp_path / "fleet" / "one.mcap").write_bytes(single.read_bytes())
    fleet = tmp_path / "fleet"
    assert discover_logs(str(fleet)) == [fleet / "bag", fleet / "one.mcap"]
    assert discover_logs(str(fleet / "bag")) == [fleet / "bag"]
    sizes = sum((fleet / "bag" / n).stat().st_size for n in NAMES)
    assert fingerprint(fleet / "bag")["size_bytes"] == sizes


def test_check_takes_a_bag_as_one_log(
    bag: Path, single: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    if not (bag / "metadata.yaml").is_file():
        pytest.skip("check reads a directory without metadata.yaml as a directory of logs")
    topic = max(scan_log(single).topics, key=lambda t: t.message_count)
    expect = tmp_path / "bag.expect.toml"
    expect.write_text(
        f'[[check]]\nkind = "rate"\ntopic = "{topic.topic}"\n'
        f"expected_hz = {topic.rate_hz}\ntolerance_rel = 1e-9\n"
    )
    main(["check", str(bag), "--expect", str(expect)])
    assert topic.topic in capsys.readouterr().out  # exit 0: the check passed
