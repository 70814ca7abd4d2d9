"""The one error hierarchy of amr-tool, and the exit codes the CLI maps it to.

Every error the tool raises on purpose is an `AmrToolError`. Subclasses take structured
arguments and build their own one-paragraph message: what is wrong, where, and how to fix it.
Anything that is not an `AmrToolError` is a bug and keeps its traceback.
"""

from __future__ import annotations

from enum import IntEnum


class ExitCode(IntEnum):
    """Exit codes shared by every command (documented in README.md)."""

    OK = 0
    CHECK_FAILED = 1
    USAGE = 2
    DAMAGED_INPUT = 3  # the input was damaged; partial results were produced and counted
    BAD_INPUT = 4  # the input could not be used at all (missing, not MCAP, bad robot file)
    OUTPUT_BUSY = 5  # the output directory is unavailable: another run holds it, or a file
    # could not be written there (disk full, permissions)


class AmrToolError(Exception):
    """Base class: a message for a person and the exit code for a script."""

    exit_code: ExitCode = ExitCode.BAD_INPUT

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message

    def __str__(self) -> str:
        return self.message


class UsageError(AmrToolError):
    """A bad option value or combination."""

    exit_code = ExitCode.USAGE


class RobotDescriptionError(AmrToolError):
    """A robot description file that cannot be used."""

    def __init__(self, path: str, key: str, problem: str) -> None:
        self.path = path
        self.key = key
        self.problem = problem
        super().__init__(
            f"Robot description {path}: key '{key}' {problem}. Fix that key in the file "
            "(see datasets/robots/thesis_amr.toml for a complete, commented example)."
        )


class LogReadError(AmrToolError):
    """A log that cannot be read at all."""

    def __init__(self, path: str, problem: str, fix: str) -> None:
        self.path = path
        self.problem = problem
        super().__init__(f"Cannot read log {path}: {problem}. {fix}")


class DamagedLogError(AmrToolError):
    """A log that was only partly readable, when the caller asked for all of it."""

    exit_code = ExitCode.DAMAGED_INPUT


class MissingTopicError(AmrToolError):
    """An estimator or command needs a topic the log does not have."""

    def __init__(self, path: str, topic: str, needed_for: str) -> None:
        self.path = path
        self.topic = topic
        super().__init__(
            f"Log {path} has no topic '{topic}', which {needed_for} needs. Record it, or map "
            "your robot's topic name onto it with --topics MAP.toml."
        )


class OutputBusyError(AmrToolError):
    """Another run is writing to the same output directory."""

    exit_code = ExitCode.OUTPUT_BUSY


class OutputWriteError(AmrToolError):
    """An output file could not be written (the system refused: disk full, permissions)."""

    exit_code = ExitCode.OUTPUT_BUSY
