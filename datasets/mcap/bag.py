"""Bag directories as `ros2 bag record` writes them: split .mcap files that are one log.

The files are read in the order of metadata.yaml's `rosbag2_bagfile_information.
relative_file_paths`; without metadata.yaml, in the order of their first message's log time.
Topics are merged by name and message type (channel ids differ between files); a topic whose
type differs between files is an error. Each file's warnings keep that file's name.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import yaml

from amr_tool.datasets.logdata import Log, TopicData
from amr_tool.errors import LogReadError

METADATA_NAME = "metadata.yaml"


def is_bag_directory(path: Path) -> bool:
    """Whether `path` is a directory with a rosbag2 metadata.yaml."""
    return path.is_dir() and (path / METADATA_NAME).is_file()


def log_files(path: Path) -> list[Path]:
    """The files a log is made of: the file itself, or a bag directory's .mcap files."""
    return bag_files(path)[0] if path.is_dir() else [path]


def bag_files(directory: Path) -> tuple[list[Path], bool]:
    """The bag's .mcap files and whether their order is final (given by metadata.yaml);
    `LogReadError` when there are none or metadata.yaml names a missing file."""
    meta = directory / METADATA_NAME
    if not meta.is_file():
        files = sorted(p for p in directory.glob("*.mcap") if p.is_file())
        if not files:
            raise LogReadError(
                str(directory),
                "it is a directory with no .mcap files and no metadata.yaml",
                "Pass a .mcap file, or a bag directory as `ros2 bag record -s mcap` writes it "
                "(metadata.yaml beside the split .mcap files).",
            )
        return files, False
    try:
        doc = yaml.safe_load(meta.read_text(encoding="utf-8"))
        info = doc["rosbag2_bagfile_information"]
        names = [str(n) for n in info["relative_file_paths"]]
        storage = str(info.get("storage_identifier") or "mcap")
    except (yaml.YAMLError, OSError, UnicodeDecodeError, KeyError, TypeError) as exc:
        mark = getattr(exc, "problem_mark", None)
        detail = f"YAML error at line {mark.line + 1}" if mark else f"{type(exc).__name__}"
        raise LogReadError(
            str(meta),
            f"it is not a rosbag2 metadata file with relative_file_paths ({detail})",
            "Restore it from the recording, or delete it: the .mcap files beside it are then "
            "read in the order of their start times.",
        ) from None
    if storage != "mcap":
        raise LogReadError(
            str(directory),
            f"its metadata.yaml gives storage '{storage}', and amr-tool reads only mcap",
            f"Convert it: `ros2 bag convert -i {directory}` with an output of storage_id mcap.",
        )
    files = []
    for name in names:
        path = directory / name
        if not path.is_file():
            # rosbag2 before Humble wrote the paths with the bag directory's name in front.
            path = directory / Path(name).name
        if not path.is_file():
            raise LogReadError(
                str(directory),
                f"its metadata.yaml lists {name}, which is not in the directory",
                "Restore the file, or remove it from relative_file_paths in metadata.yaml "
                "(or delete metadata.yaml to read the .mcap files there in the order of "
                "their start times).",
            )
        files.append(path)
    if not files:
        raise LogReadError(
            str(directory),
            "its metadata.yaml lists no files in relative_file_paths",
            "Restore metadata.yaml from the recording, or delete it to read the .mcap "
            "files there in the order of their start times.",
        )
    return files, True


def check_types(directory: Path, parts: Sequence[tuple[Path, dict[str, str]]]) -> dict[str, str]:
    """The bag's topic -> message type; `LogReadError` for a topic of two types."""
    types: dict[str, str] = {}
    first: dict[str, Path] = {}
    for path, topic_types in parts:
        for topic, msgtype in topic_types.items():
            if topic not in types:
                types[topic], first[topic] = msgtype, path
            elif types[topic] != msgtype:
                raise LogReadError(
                    str(directory),
                    f"topic {topic} is {types[topic]} in {first[topic].name} but {msgtype} "
                    f"in {path.name}",
                    "A bag's files must come from one recording: move the file that does not "
                    "belong out of the directory.",
                )
    return types


def file_warnings(path: Path, warnings: Sequence[str]) -> list[str]:
    """One file's warnings, each naming the file."""
    return [f"{path.name}: {w}" for w in warnings]


def first_time_ns(log_times_ns: Iterable[np.ndarray]) -> int:
    """The earliest of a file's message log times (the largest int64 for a file with none)."""
    firsts = [int(t.min()) for t in log_times_ns if len(t)]
    return min(firsts, default=int(np.iinfo(np.int64).max))


def _concat_topic(directory: Path, parts: list[tuple[Path, TopicData]]) -> TopicData:
    """One topic's messages from several files, in log-time order (stable: file order on ties)."""
    if len(parts) == 1:
        return parts[0][1]
    first_path, first = parts[0]
    for path, d in parts[1:]:
        same = d.names == first.names and d.columns.keys() == first.columns.keys()
        if not same or any(
            d.columns[k].shape[1:] != first.columns[k].shape[1:] for k in first.columns
        ):
            raise LogReadError(
                str(directory),
                f"topic {first.topic} has other fields or joints in {path.name} than in "
                f"{first_path.name}",
                "A bag's files must come from one recording: move the file that does not "
                "belong out of the directory.",
            )
    log_t = np.concatenate([d.log_time_ns for _, d in parts])
    stamp = np.concatenate([d.stamp_ns for _, d in parts])
    columns = {k: np.concatenate([d.columns[k] for _, d in parts]) for k in first.columns}
    if len(log_t) > 1 and (np.diff(log_t) < 0).any():
        order = np.argsort(log_t, kind="stable")
        log_t, stamp = log_t[order], stamp[order]
        columns = {k: v[order] for k, v in columns.items()}
    return TopicData(
        topic=first.topic,
        msgtype=first.msgtype,
        log_time_ns=log_t,
        stamp_ns=stamp,
        frame_id=first.frame_id,
        child_frame_id=first.child_frame_id,
        columns=columns,
        names=first.names,
    )


def merge_logs(directory: Path, parts: Sequence[tuple[Path, Log]]) -> Log:
    """The files' logs, in bag order, as one log of the directory."""
    topic_types = check_types(directory, [(p, log.topic_types) for p, log in parts])
    by_topic: dict[str, list[tuple[Path, TopicData]]] = {}
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, bytes] = {}
    warnings: list[str] = []
    for path, log in parts:
        for topic, data in log.topics.items():
            by_topic.setdefault(topic, [])
            if len(data):
                by_topic[topic].append((path, data))
        for name, record in log.metadata.items():
            metadata.setdefault(name, record)
        for name, blob in log.attachments.items():
            attachments.setdefault(name, blob)
        warnings.extend(file_warnings(path, log.warnings))
    topics = {}
    for topic in sorted(by_topic):
        chunks = by_topic[topic]
        if chunks:
            topics[topic] = _concat_topic(directory, chunks)
        else:
            topics[topic] = next(log.topics[topic] for _, log in parts if topic in log.topics)
    return Log(
        path=str(directory),
        topics=topics,
        topic_types=topic_types,
        metadata=metadata,
        attachments=attachments,
        warnings=tuple(warnings),
        damaged=any(log.damaged for _, log in parts),
    )
