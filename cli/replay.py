"""`amr-tool replay LOG`: the controller over the log's recorded inputs vs its logged torques;
with --resimulate, the log's scenario re-simulated with another controller (counterfactual)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from amr_tool.cli.options import gains_option, output_dir_option, parse_gains
from amr_tool.errors import AmrToolError, DamagedLogError, ExitCode, LogReadError, UsageError

if TYPE_CHECKING:
    from amr_tool.datasets.logdata import Log


class ReplayMismatch(AmrToolError):
    """The replayed commands differ from the logged ones (a failed CI check)."""

    exit_code = ExitCode.CHECK_FAILED


def _overrides(ff: bool | None, gains: str | None, controller: str | None) -> dict[str, Any]:
    over = parse_gains(gains)
    if controller is not None:
        over["force_feedback"] = controller == "ff"
    if ff is not None:
        over["force_feedback"] = ff
    return over


@click.command("replay")
@click.argument("log", type=click.Path(exists=True, path_type=Path))
@click.option(
    "--pose",
    type=click.Choice(["truth", "ekf"]),
    default="truth",
    show_default=True,
    help="Pose and twist the controller is replayed on: the logged ground truth (what the "
    "simulated controller saw) or the causal EKF filter's estimate from the log's sensors.",
)
@click.option(
    "--ff/--no-ff",
    "ff",
    default=None,
    help="Force feedback on or off [default: as logged].",
)
@gains_option("Controller settings to override, e.g. k1=0.5,k4=10 (keys of ControllerConfig).")
@click.option(
    "--resimulate",
    is_flag=True,
    help="Re-simulate the log's scenario (robot, payload, seed from its metadata) with the "
    "chosen controller and compare the tracking errors side by side.",
)
@click.option(
    "--controller",
    type=click.Choice(["ff", "noff"]),
    default=None,
    help="Controller variant (same as --ff/--no-ff).",
)
@output_dir_option(
    "output_dir",
    "Write replay_torques.parquet/.csv and replay.json (and, with --resimulate, "
    "counterfactual.json and the re-simulated log) to this directory.",
)
def replay(
    log: Path,
    pose: str,
    ff: bool | None,
    gains: str | None,
    resimulate: bool,
    controller: str | None,
    output_dir: Path | None,
) -> None:
    """Replay the controller over LOG's recorded inputs and compare with the logged torques.

    Exit code 0 when every replayed torque equals the logged one bit for bit, 1 when they
    differ (the first differing time is printed), so it works as a CI check. With --ff/--no-ff
    or --gains the replay shows what another controller would have commanded on the same
    inputs (and exits 1, since it differs). --resimulate closes the loop instead: the log's
    scenario runs again in the simulator with that controller, and the tracking errors of the
    logged and the new run are printed side by side (exit 0).
    """
    from amr_tool.datasets.mcap import read_log

    overrides = _overrides(ff, gains, controller)
    data = read_log(log)
    if resimulate:
        _resimulate(data, overrides, pose, output_dir)
        return
    from amr_tool.datasets.topics import TopicMap
    from amr_tool.estimators import replay as rp
    from amr_tool.estimators.inputs import inputs_from_log

    inputs = inputs_from_log(data, None, TopicMap())
    motion = None
    if pose == "ekf":
        from amr_tool.estimators import ekf

        result = ekf.run(inputs)
        if result.skipped is not None:
            raise UsageError(f"--pose ekf: the EKF cannot run on {log} ({result.skipped}).")
        motion = result.motion(causal=True)  # as online
    t0 = time.perf_counter()
    res = rp.run(inputs, motion=motion, pose=pose, overrides=overrides)
    if res.skipped is not None:  # the log lacks what replay needs: unusable input (4)
        raise LogReadError(
            str(log),
            f"replay {res.skipped}",
            "Replay reads closed-loop logs written by `amr-tool simulate`."
            + (f" The log is also damaged: {'; '.join(data.warnings)}." if data.damaged else ""),
        )
    m = res.to_metrics()
    if output_dir is not None:
        from amr_tool.datasets.outputs import OutputDirectory

        with OutputDirectory(output_dir, protect=[log]) as out:
            out.write_table("replay_torques", res.tables()["torques"])
            out.write_json("replay.json", {"log": str(log), **m, "warnings": list(res.warnings)})
    for line in res.warnings:
        click.echo(f"warning: {line}", err=True)
    what = f"pose={pose}" + (f", overrides {overrides}" if overrides else "")
    if m["reproduced"]:
        click.echo(
            f"{log}: replay reproduces the logged torques bit for bit over {m['n_steps']} "
            f"control steps ({what}, {time.perf_counter() - t0:.2f} s)"
        )
        if data.damaged:
            raise _damaged(data, "the replay covers only its readable part.")
        return
    first = m["first_divergence"]
    click.echo(
        f"{log}: replay differs ({what}): first at t = {m['first_divergence_t_s']:.3f} s "
        f"(stamp {first['t_ns']} ns): logged {first['logged_nm']} N m, replayed "
        f"{first['replayed_nm']} N m; max |diff| {m['max_abs_diff_nm']:.6g} N m over "
        f"{m['n_steps']} steps"
    )
    if data.damaged:  # a lost chunk alone breaks the controller's state: not a mismatch
        raise _damaged(
            data,
            "the replay of its readable part differs from the logged torques, which the lost "
            "data can explain.",
        )
    raise ReplayMismatch(
        f"The replay of {log} does not reproduce its torques (first difference at "
        f"t = {m['first_divergence_t_s']:.3f} s). If the log was written by this amr-tool "
        "version with the logged controller, that is a determinism bug; with overrides it is "
        "the expected counterfactual difference."
    )


def _damaged(data: Log, finding: str) -> DamagedLogError:
    """The error for a damaged log's replay, after printing the log's warnings."""
    for line in data.warnings:
        click.echo(f"warning: {line}", err=True)
    return DamagedLogError(
        f"Log {data.path} is damaged ({len(data.warnings)} problems, listed above); {finding} "
        "Re-record it for a complete check."
    )


def _resimulate(data: Log, overrides: dict[str, Any], pose: str, output_dir: Path | None) -> None:
    from amr_tool.estimators.replay import controller_config, is_controller_config
    from amr_tool.sim.counterfactual import counterfactual
    from amr_tool.sim.experiments import setup_from_log

    setup = setup_from_log(data)
    if not is_controller_config(setup.controller):
        raise UsageError(f"{data.path} has no closed-loop controller configuration to vary.")
    config = controller_config(setup.controller, overrides)
    pose_source = None
    if pose == "ekf":
        from amr_tool.estimators.online_ekf import OnlineEkf

        pose_source = OnlineEkf(setup.robot)
    click.echo(
        f"re-simulating {setup.scenario.name} ({setup.duration_s:.2f} s, seed {setup.seed}, "
        f"payload {setup.robot.payload}) with {overrides or 'the logged controller'}, "
        f"{pose} pose ...",
        err=True,
    )
    result = counterfactual(
        data, setup, config, overrides=overrides, pose=pose, pose_source=pose_source
    )
    click.echo(f"{'tracking error':<16} {'logged':>12} {'counterfactual':>15}")
    for name, a, b in result.rows():
        click.echo(f"{name:<16} {a:>12.3f} {b:>15.3f}")
    if output_dir is not None:
        result.write(output_dir)
