"""Constants of the MCAP files amr-tool writes and reads (ROS 2 profile, CDR, ros2msg), and
the error a bounded read raises inside the package."""

from __future__ import annotations

import struct

MAGIC = b"\x89MCAP0\r\n"
PROFILE = "ros2"
MESSAGE_ENCODING = "cdr"
SCHEMA_ENCODING = "ros2msg"
NS = 1_000_000_000

REC = struct.Struct("<BQ")  # a record's opcode and body length
U16, U32, U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")


class Malformed(Exception):
    """A record or payload shorter than its own fields claim (never leaves the package)."""
