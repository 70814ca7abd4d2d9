"""The `amr-tool` command group.

Subcommands live in their own modules and are imported only when run, so `amr-tool --help`
stays fast and a broken optional dependency affects only its own command. `AmrToolError` is
turned into a one-paragraph message and an exit code here, once, for every command.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from typing import Any

import click

from amr_tool import __version__
from amr_tool.errors import AmrToolError, ExitCode

# name -> (module, attribute, one-line help shown by `amr-tool --help`)
COMMANDS: dict[str, tuple[str, str, str]] = {
    "info": ("amr_tool.cli.info", "info", "Show a log's topics, rates, gaps and metadata."),
    "demo-log": (
        "amr_tool.cli.synth",
        "demo_log",
        "Write a short synthetic log through the log writer.",
    ),
    "simulate": ("amr_tool.cli.simulate", "simulate", "Simulate the robot and write an MCAP log."),
    "analyze": ("amr_tool.cli.analyze", "analyze", "Run the estimators over a log."),
    "view": ("amr_tool.cli.view", "view", "Open a log or recording in the rerun viewer."),
    "replay": ("amr_tool.cli.replay", "replay", "Replay the controller over a log's inputs."),
    "experiment": ("amr_tool.cli.experiment", "experiment", "Run the thesis's experiments."),
    "check": ("amr_tool.cli.check", "check", "Check logs against expectation files (CI gates)."),
    "batch": ("amr_tool.cli.batch", "batch", "Analyze many logs or run sweeps on Dask."),
    "calibrate": (
        "amr_tool.cli.calibrate",
        "calibrate",
        "Calibrate wheel radii, track, gyro and time offsets from a log.",
    ),
    "precompile": (
        "amr_tool.cli.precompile",
        "precompile",
        "Compile analyze's numba kernels into the cache (once per install).",
    ),
}


class LazyGroup(click.Group):
    """A group whose subcommands are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(name for name in COMMANDS if self._available(name))

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in COMMANDS:
            return None
        module, attr, _ = COMMANDS[cmd_name]
        try:
            command = getattr(importlib.import_module(module), attr)
        except ModuleNotFoundError as exc:
            if exc.name == module:  # that command is not built yet
                return None
            raise
        assert isinstance(command, click.Command)
        return command

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, COMMANDS[name][2]) for name in self.list_commands(ctx)]
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)

    @staticmethod
    def _available(name: str) -> bool:
        return importlib.util.find_spec(COMMANDS[name][0]) is not None


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="amr-tool")
def cli() -> None:
    """Simulate, log and analyse differential-drive AMRs with free casters.

    Exit codes: 0 ok, 1 a check failed, 2 usage error, 3 damaged input (partial results),
    4 unusable input, 5 output directory busy.
    """


def _click_exit_code(exc: click.ClickException) -> ExitCode:
    """click's own errors on the shared codes: an input file click checked (`exists=True`)
    that is missing or of the wrong kind is unusable input (4), as when the tool finds it;
    everything else click rejects is a usage error (2; click's default 1 means "check failed"
    here)."""
    param_type = getattr(getattr(exc, "param", None), "type", None)
    missing = isinstance(exc, click.MissingParameter)
    if isinstance(exc, click.BadParameter) and isinstance(param_type, click.Path) and not missing:
        if param_type.exists:
            return ExitCode.BAD_INPUT
    if isinstance(exc, click.FileError):
        return ExitCode.BAD_INPUT
    return ExitCode.USAGE


def main(argv: list[str] | None = None) -> Any:
    """Console entry point: runs the group and maps AmrToolError to its exit code."""
    try:
        return cli.main(args=argv, prog_name="amr-tool", standalone_mode=False)
    except AmrToolError as exc:
        click.echo(f"amr-tool: error: {exc.message}", err=True)
        sys.exit(int(exc.exit_code))
    except click.exceptions.Abort:
        click.echo("amr-tool: aborted", err=True)
        sys.exit(130)
    except click.ClickException as exc:
        exc.show()
        sys.exit(_click_exit_code(exc))
    except KeyboardInterrupt:
        click.echo("amr-tool: interrupted", err=True)
        sys.exit(130)
    except BrokenPipeError:
        sys.exit(0)


if __name__ == "__main__":
    main()
