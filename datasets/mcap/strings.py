"""The text of a std_msgs/String topic (a latched `/robot_description`): its first message,
decoded through mcap_ros2, reading only the chunks that hold the topic."""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap_ros2.decoder import DecoderFactory

from amr_tool.datasets.mcap.bag import bag_files


def first_string(path: str | os.PathLike[str], topic: str) -> str | None:
    """The `data` of `topic`'s first message in the log (a file or a bag directory; the
    description may sit only in the first file), None when no message of it decodes."""
    path = Path(path)
    files = bag_files(path)[0] if path.is_dir() else [path]
    for file in files:
        text = _first_in_file(file, topic)
        if text is not None:
            return text
    return None


def _first_in_file(path: Path, topic: str) -> str | None:
    for seeking in (True, False):
        try:
            with path.open("rb") as f, contextlib.redirect_stderr(io.StringIO()):
                reader = (
                    make_reader(f, decoder_factories=[DecoderFactory()])
                    if seeking
                    else NonSeekingReader(f, decoder_factories=[DecoderFactory()])
                )
                for _, _, _, msg in reader.iter_decoded_messages(topics=[topic]):
                    data = getattr(msg, "data", None)
                    if isinstance(data, str):
                        return data
                return None
        except (McapError, OSError, ValueError, KeyError, RuntimeError):
            continue  # the indexed reader refuses a file without a summary: stream it
    return None
