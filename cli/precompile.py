"""`amr-tool precompile`: fill numba's on-disk cache with the kernels `analyze` and `simulate`
run, once per install, so that the first analysis or simulation a user runs does not compile
them (docs/PERFORMANCE.md, "First run")."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import click

import amr_tool.datasets

# The bundled log analysed: a closed-loop simulated run with every topic (all estimators run).
REFERENCE_LOG = Path(amr_tool.datasets.__file__).parent / "reference" / "circle_loaded_ff.mcap"


@click.command(name="precompile")
@click.option(
    "--log",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="The log to analyse (default: the bundled reference log circle_loaded_ff.mcap).",
)
def precompile(log: Path | None) -> None:
    """Compile the numba kernels `analyze` and `simulate` run into numba's cache (about 40 s
    on 2 cores).

    Run it once after installing, or when building a container or CI image: otherwise the
    first `analyze` or `simulate` of every new install compiles them itself. It analyses a
    bundled reference log, with its recording, and simulates a tenth of a second of the
    closed-loop circle (the world's readouts and the compiled controller step), into a
    temporary directory that is then removed.

    \b
    The cache is where numba puts it: NUMBA_CACHE_DIR when set; otherwise __pycache__
    beside the installed sources; for a read-only install, numba's user cache directory
    (~/.cache/numba). A cached kernel stays valid until its source file changes or numba
    is upgraded.
    """
    from amr_tool.cli.memory import return_freed_memory_promptly
    from amr_tool.estimators.analysis import AnalysisConfig, analyze_to_directory

    return_freed_memory_promptly()
    path = REFERENCE_LOG if log is None else log
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="amr-tool-precompile-") as tmp:
        analysis = analyze_to_directory(
            path,
            Path(tmp) / "analysis",
            AnalysisConfig(),
            rrd=Path(tmp) / "recording.rrd",
            progress=lambda message: None,
        )
        _simulate_briefly(Path(tmp) / "simulate.mcap")
    ran = [name for name, result in analysis.results.items() if result.skipped is None]
    skipped = [name for name, result in analysis.results.items() if result.skipped is not None]
    click.echo(
        f"precompiled the kernels of {', '.join(ran)}, the recording and simulate in "
        f"{time.perf_counter() - t0:.1f} s ({path.name})"
        + (f"; not of {', '.join(skipped)} (skipped on this log)" if skipped else "")
    )


def _simulate_briefly(out_path: Path) -> None:
    """0.1 s of the closed-loop circle with force feedback: every kernel a `simulate` runs
    (the world's readouts, `sim.control_compiled.CompiledStep`'s specialisation, the log
    writer's), with the argument types of every run."""
    from amr_tool.datasets.robot import thesis_robot
    from amr_tool.sim.control import ControllerConfig
    from amr_tool.sim.run import simulate
    from amr_tool.sim.scenarios import scenario

    simulate(
        scenario("circle"),
        thesis_robot(),
        ControllerConfig(),
        duration_s=0.1,
        seed=0,
        out_path=out_path,
    )
