"""Reports of `amr-tool experiment`: tables, matplotlib figures (Agg) and rerun recordings
from the runs of `sim.experiments` (their records, read without loading the simulator); the
caster report sets the runs beside `estimators.caster`'s models."""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from amr_tool.datasets.frames import wrap_rad, yaw_from_quat_xyzw
from amr_tool.datasets.outputs import OutputDirectory
from amr_tool.datasets.robot import CASTERS, Robot, thesis_robot
from amr_tool.sim import experiments as ex
from amr_tool.sim.record import EPOCH_NS, SimRecord


def _figure() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(directory: OutputDirectory, name: str, fig: Any) -> str:
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    _figure().close(fig)
    directory.write_bytes(name, buf.getvalue())
    return name


def _md_table(df: pd.DataFrame, floatfmt: str = ".3f") -> str:
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, row in df.iterrows():
        cells = [format(v, floatfmt) if isinstance(v, float) else str(v) for v in row]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _traj(t_s: np.ndarray, xy_yaw: np.ndarray) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "t_ns": EPOCH_NS + np.round(t_s * 1e9).astype(np.int64),
            "x_m": xy_yaw[:, 0],
            "y_m": xy_yaw[:, 1],
            "yaw_rad": xy_yaw[:, 2],
        }
    )


def _errors(record: SimRecord) -> np.ndarray:
    """The tracking error (n, 3) at every control instant, as `sim.experiments` defines it:
    reference minus true pose, world-frame x and y, wrapped yaw."""
    e = record.ref[:, :3] - ex.record_pose_xy_yaw(record)
    e[:, 2] = wrap_rad(e[:, 2])
    return e


# --- thesis ------------------------------------------------------------------------------------


def thesis_tables(runs: Sequence[ex.ThesisRun]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(errors in mm / mrad per run, growth table)."""
    err = ex.errors_table(runs)
    shown = pd.DataFrame(
        {
            "tuning": err["tuning"],
            "pose": err["pose"],
            "load": err["load"],
            "controller": err["controller"],
            "rmse_x_mm": err["rmse_x_m"] * 1e3,
            "rmse_y_mm": err["rmse_y_m"] * 1e3,
            "rmse_yaw_mrad": err["rmse_yaw_rad"] * 1e3,
            "max_x_mm": err["max_x_m"] * 1e3,
            "max_y_mm": err["max_y_m"] * 1e3,
            "max_yaw_mrad": err["max_yaw_rad"] * 1e3,
            "stable": err["stable"],
        }
    )
    return shown, ex.growth_table(runs)


def thesis_markdown(runs: Sequence[ex.ThesisRun]) -> str:
    """The section 5.2 tables as markdown, one section per tuning (Table 5.2's first, then
    "our gains, not the thesis's"): tracking errors, growth beside the thesis's figures, and
    the measurements that explain them (`sim.experiments.run_measurements`)."""
    shown, growth = thesis_tables(runs)
    measured = ex.measurements_table(runs)
    out: list[str] = []
    for tuning in dict.fromkeys(r.tuning for r in runs):
        label = ex.TUNING_LABELS.get(tuning, tuning)
        sel = shown["tuning"] == tuning
        out += [
            f"### {label}: tracking errors",
            "",
            _md_table(shown[sel].drop(columns="tuning"), ".2f"),
            "",
            f"### {label}: growth of the RMSE to the off-centre load, beside the thesis",
            "",
            _md_table(growth[growth["tuning"] == tuning].drop(columns="tuning"), ".1f"),
            "",
            f"### {label}: measured on the runs",
            "",
            _md_table(measured[measured["tuning"] == tuning].drop(columns="tuning"), ".2f"),
            "",
        ]
    return "\n".join(out)


def write_thesis_report(
    directory: OutputDirectory,
    runs: Sequence[ex.ThesisRun],
    *,
    duration_s: float,
    seed: int,
    scenario_text: str,
    command: str = "",
) -> dict[str, Any]:
    """report.md, errors/growth/measurement tables, figures, and a recording; returns the
    metrics."""
    from amr_tool.datasets.recording_inputs import RecordingInputs
    from amr_tool.datasets.rerun_recording import write_recording

    shown, growth = thesis_tables(runs)
    measured = ex.measurements_table(runs)
    directory.write_table("thesis_errors", shown)
    directory.write_table("thesis_growth", growth)
    directory.write_table("thesis_measurements", measured)
    plt = _figure()
    figures = []
    for tuning, pose in dict.fromkeys((r.tuning, r.pose) for r in runs):
        sel = [r for r in runs if r.pose == pose and r.tuning == tuning]
        suffix = pose if tuning == "thesis" else f"{pose}_{tuning}"
        what = f"{pose} pose in the loop, {ex.TUNING_LABELS.get(tuning, tuning)}"
        fig, ax = plt.subplots(figsize=(6, 6))
        ref = sel[0].record.ref
        ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1, label="reference")
        for r in sel:
            p = ex.record_pose_xy_yaw(r.record)
            ax.plot(p[:, 0], p[:, 1], lw=1, label=f"{r.load} {r.controller}")
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(f"section 5.2 paths\n({what})")
        ax.legend(fontsize=8)
        figures.append(_png(directory, f"paths_{suffix}.png", fig))
        fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        for r in sel:
            e = _errors(r.record)
            t = r.record.ctrl_t_s
            for i, scale in enumerate((1e3, 1e3, 1e3)):
                axes[i].plot(t, e[:, i] * scale, lw=1, label=f"{r.load} {r.controller}")
        for ax, lab in zip(axes, ("e_x [mm]", "e_y [mm]", "e_yaw [mrad]"), strict=True):
            ax.set_ylabel(lab)
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8, ncol=3)
        axes[-1].set_xlabel("t [s]")
        axes[0].set_title(f"tracking errors, world frame ({what})")
        figures.append(_png(directory, f"errors_{suffix}.png", fig))

    robot = ex.thesis_robots()["offcentre"]
    first = runs[0].record
    trajectories = {"reference": _traj(first.ctrl_t_s, first.ref[:, :3])}
    series: dict[str, pd.DataFrame] = {}
    for r in runs:
        trajectories[r.label] = _traj(r.record.ctrl_t_s, ex.record_pose_xy_yaw(r.record))
        e = _errors(r.record)
        t_ns = EPOCH_NS + np.round(r.record.ctrl_t_s * 1e9).astype(np.int64)
        series[f"tracking/{r.label}"] = pd.DataFrame(
            {"t_ns": t_ns, "e_x_m": e[:, 0], "e_y_m": e[:, 1], "e_yaw_rad": e[:, 2]}
        )
    shown_run = next((r.label for r in runs if r.load == "offcentre"), runs[0].label)
    rec = write_recording(
        directory.path / "thesis.rrd",
        RecordingInputs(
            robot=robot, trajectories=trajectories, pose_source=shown_run, series=series
        ),
        application_id="amr_tool_experiment_thesis",
    )
    directory.written.append(rec.path)

    off, central = ex.THESIS_PAYLOAD, ex.THESIS_CENTRAL_PAYLOAD
    lines = [
        "# Section 5.2 reproduced: tracking with and without force feedback",
        "",
        *([f"Command: `{command}`", ""] if command else []),
        f"Scenario: {scenario_text}; {duration_s:.1f} s per run, seed {seed}.",
        f"Loads: baseline {central.mass_kg:g} kg centred on o' (the thesis's central load); "
        f"off-centre {off.mass_kg:g} kg at ({off.position_m[0]:g}, {off.position_m[1]:g}) m "
        "in base_link (400 mm ahead of o', 200 mm to the left); unloaded as an extra row.",
        "Tracking error: reference minus the true pose of o' at each control instant, in the "
        "world frame (x, y) and wrapped yaw; RMSE and max |e| over the whole run. "
        f"stable: the position error stayed below {ex.STABLE_MAX_POSITION_M} m. "
        "Growth: RMSE off-centre / RMSE baseline - 1; the headline baseline is the central "
        "load, rows with baseline `unloaded` are the extra comparison.",
        "",
        "The thesis (Simscape, true pose, Table 5.2 gains): without FF +60 % in x and +48 % in "
        "y, with FF +12.8 % and +7 %; no figure for orientation (without FF it 'fluctuates', "
        "with FF it 'remains closer to zero'). Its text gives no absolute errors (they are in "
        "its figures 5.2 and 5.3). See docs/EXPERIMENTS.md for why ours differ.",
        "",
        thesis_markdown(runs),
        "## Figures",
        "",
        *[f"![{f}]({f})" for f in figures],
        "",
        "Rerun recording: `thesis.rrd` (`amr-tool view thesis.rrd`).",
        "",
    ]
    directory.write_bytes("report.md", "\n".join(lines).encode())
    return {
        "errors": shown.to_dict(orient="records"),
        "growth": growth.to_dict(orient="records"),
        "measurements": measured.to_dict(orient="records"),
        "duration_s": duration_s,
        "seed": seed,
        "command": command,
    }


# --- casters -----------------------------------------------------------------------------------


def caster_scenario_runs(runs: Sequence[ex.CasterRun]) -> tuple[Robot, list[Any]]:
    """`estimators.caster.ScenarioRun`s from the simulated runs (ground-truth motion)."""
    from amr_tool.estimators import caster

    by_name = {s.name: s for s in caster.SCENARIOS}
    out = []
    for r in runs:
        rec = r.record
        t_ns = np.round(rec.gt_t_s * 1e9).astype(np.int64)
        q = rec.gt_quat_xyzw
        yaw = yaw_from_quat_xyzw(q[:, 0], q[:, 1], q[:, 2], q[:, 3])
        motion = pd.DataFrame(
            {
                "t_ns": t_ns,
                "x_m": rec.gt_position_m[:, 0],
                "y_m": rec.gt_position_m[:, 1],
                "yaw_rad": yaw,
                "v_mps": rec.gt_linear_velocity_mps[:, 0],
                "omega_radps": rec.gt_angular_velocity_radps[:, 2],
            }
        )
        out.append(
            caster.ScenarioRun(
                scenario=by_name[r.name],
                motion=motion,
                t_change_ns=round(r.t_change_s * 1e9),
                measured_rad=rec.gt_swivel_rad,
            )
        )
    return thesis_robot().with_payload(None), out


def write_caster_report(directory: OutputDirectory, runs: Sequence[ex.CasterRun]) -> dict[str, Any]:
    from amr_tool.datasets.recording_inputs import RecordingInputs, caster_column
    from amr_tool.datasets.rerun_recording import write_recording
    from amr_tool.estimators import caster

    robot, sruns = caster_scenario_runs(runs)
    table = caster.caster_scenario_table(robot, sruns)
    deg = table.copy()
    for c in [c for c in deg.columns if c.endswith("_rad")]:
        deg[c.removesuffix("_rad") + "_deg"] = np.degrees(deg.pop(c))
    directory.write_table("caster_scenarios", deg)
    plt = _figure()
    fig, axes = plt.subplots(len(sruns), 1, figsize=(9, 3 * len(sruns)), sharex=False)
    summary_rows = []
    for ax, sr in zip(np.atleast_1d(axes), sruns, strict=True):
        thesis, exact = caster.predict_angles(sr.motion, robot, sr.measured_rad[0])
        t = (sr.motion["t_ns"].to_numpy() - sr.motion["t_ns"].iloc[0]) * 1e-9
        for j, wheel in enumerate(CASTERS):
            (line,) = ax.plot(
                t, np.degrees(np.unwrap(sr.measured_rad[:, j])), lw=1.5, label=f"{wheel.label} sim"
            )
            ax.plot(t, np.degrees(np.unwrap(exact[:, j])), "--", color=line.get_color(), lw=1)
            ax.plot(t, np.degrees(np.unwrap(thesis[:, j])), ":", color=line.get_color(), lw=1)
        ax.axvline(sr.t_change_ns * 1e-9, color="grey", lw=0.8)
        ax.set_title(
            f"{sr.scenario.name}: sim (solid), exact model (dashed), thesis model (dotted)"
        )
        ax.set_ylabel("swivel [deg]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=4)
        rows = table[table["scenario"] == sr.scenario.name]
        summary_rows.append(
            {
                "scenario": sr.scenario.name,
                "rmse_thesis_deg": float(np.degrees(rows["rmse_thesis_rad"]).mean()),
                "rmse_exact_deg": float(np.degrees(rows["rmse_exact_rad"]).mean()),
                "worst_final_thesis_err_deg": float(
                    np.degrees(
                        np.abs(wrap_rad(rows["final_thesis_rad"] - rows["final_measured_rad"]))
                    ).max()
                ),
                "worst_final_exact_err_deg": float(
                    np.degrees(
                        np.abs(wrap_rad(rows["final_exact_rad"] - rows["final_measured_rad"]))
                    ).max()
                ),
            }
        )
        sources = {"measured": sr.measured_rad, "exact": exact, "thesis": thesis}
        frames = {
            name: pd.DataFrame(
                {
                    "t_ns": EPOCH_NS + sr.motion["t_ns"].to_numpy(),
                    **{caster_column(w): a[:, j] for j, w in enumerate(CASTERS)},
                }
            )
            for name, a in sources.items()
        }
        traj = sr.motion[["t_ns", "x_m", "y_m", "yaw_rad"]].copy()
        traj["t_ns"] = traj["t_ns"] + EPOCH_NS
        rec = write_recording(
            directory.path / f"casters_{sr.scenario.name}.rrd",
            RecordingInputs(
                robot=robot,
                trajectories={"truth": traj},
                caster_angles=frames,
                caster_source="measured",
            ),
            application_id="amr_tool_experiment_casters",
        )
        directory.written.append(rec.path)
    axes_last = np.atleast_1d(axes)[-1]
    axes_last.set_xlabel("t [s]")
    figure = _png(directory, "casters.png", fig)
    summary = pd.DataFrame(summary_rows)
    shown = deg[
        ["scenario", "caster", "at_change_measured_deg", "final_measured_deg", "final_thesis_deg",
         "final_exact_deg", "rmse_thesis_deg", "rmse_exact_deg", "t90_measured_s", "t90_thesis_s",
         "t90_exact_s"]
    ]  # fmt: skip
    lines = [
        "# Section 3.3.3 reproduced: caster swivel angles, models against the simulation",
        "",
        "Four open-loop scenarios (wheel-speed servo, thesis robot unloaded): 1a/1b start "
        "turning at 0.5 rad/s from neutral about an ICR at s = 0 and s = 344 mm; 2c/2d turn to "
        "steady state, then drive straight at 0.2 m/s. Both models are integrated over the "
        "simulated (ground-truth) motion from the measured angle at the first sample; errors "
        "are over the phase after the change (grey line).",
        "",
        "## Summary (mean RMSE over the four casters, worst final-angle error)",
        "",
        _md_table(summary, ".2f"),
        "",
        "## Per caster",
        "",
        _md_table(shown, ".2f"),
        "",
        f"![{figure}]({figure})",
        "",
        "Rerun recordings: `casters_<scenario>.rrd`.",
        "",
    ]
    directory.write_bytes("report.md", "\n".join(lines).encode())
    return {"summary": summary.to_dict(orient="records"), "table": deg.to_dict(orient="records")}
