"""The measurements behind docs/EXPERIMENTS.md's account of section 5.2's deviations.

    .venv/bin/python benchmarks/thesis_deviations.py [--only lossless,seed,comtorque]

True pose in the loop, Table 5.2 gains, full thesis_circle (19.7 s), the central and the
off-centre 20 kg loads, FF and no-FF (`sim.experiments.thesis_runs`):

- lossless: the same robot with every rolling resistance and axle friction set to zero (what
  the no-FF model assumes: no dissipative forces), against the configured robot;
- seed: seeds 1 and 2 against seed 0 (the force-sensor noise FF reads; the no-FF runs with
  the true pose read no noisy sensor and must not change);
- comtorque: FF's CoM from the mount forces and torques (`com_from_mount_torques`), which
  removes the casters' trail from its estimate, against the forces-only default.

Prints each variant's tracking errors and `run_measurements` as markdown; 16 runs, some
five minutes on a free core.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from amr_tool.datasets.robot import Robot, parse_robot
from amr_tool.estimators.experiment_report import thesis_markdown
from amr_tool.sim import experiments as ex

LOADS = ("central", "offcentre")


def lossless(robot: Robot) -> Robot:
    """`robot` with zero rolling resistance and axle friction (swivel friction kept)."""
    edited = dataclasses.replace(
        robot,
        drive_contact=dataclasses.replace(
            robot.drive_contact, rolling_resistance=0.0, axle_friction_nm=0.0
        ),
        caster_contact=dataclasses.replace(
            robot.caster_contact, rolling_resistance=0.0, axle_friction_nm=0.0
        ),
    )
    return parse_robot(edited.with_payload(edited.payload).source, "lossless")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="lossless,seed,comtorque")
    only = set(ap.parse_args().only.split(","))
    started = time.perf_counter()
    if "lossless" in only:
        robots = {k: lossless(v) for k, v in ex.thesis_robots().items() if k in LOADS}
        runs = ex.thesis_runs(loads=LOADS, robots=robots)
        runs = [dataclasses.replace(r, tuning="lossless") for r in runs]
        print("## Rolling resistance and axle friction off (Table 5.2 gains, seed 0)\n")
        print(thesis_markdown(runs))
    if "seed" in only:
        for seed in (1, 2):
            runs = ex.thesis_runs(loads=LOADS, seed=seed)
            runs = [dataclasses.replace(r, tuning=f"seed {seed}") for r in runs]
            print(f"## Seed {seed} (Table 5.2 gains)\n")
            print(thesis_markdown(runs))
    if "comtorque" in only:
        runs = ex.thesis_runs(loads=LOADS, overrides={"com_from_mount_torques": True})
        runs = [dataclasses.replace(r, tuning="com from mount torques") for r in runs]
        print("## FF's CoM from mount forces and torques (Table 5.2 gains, seed 0)\n")
        print(thesis_markdown(runs))
    print(f"wall {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
