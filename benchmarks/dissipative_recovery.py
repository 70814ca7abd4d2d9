"""The dissipative estimator on steady pushes against the robot file's rolling resistance.

    .venv/bin/python benchmarks/dissipative_recovery.py [--duration 8] [--only 0.5]

Each run: 8 s `straight` at 0.25, 0.5 and 1.0 m/s (closed loop, the thesis's gains, a 2 s
ramp), unloaded, with 20 kg at (0.2, 0.15) and with 35 kg at (0, 0.25), simulated to a log and
analysed as
`analyze` does it (the EKF smoother's motion; swivel angles predicted, no ground truth). Per
wheel: the estimated coefficient and its 95 % interval against the robot file's c (drive) or
c + axle friction / (r_c N) (casters); the issue 17 target is within 10 % and covered.
Prints a markdown table (docs/ESTIMATORS.md, "Dissipative forces").
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import read_log
from amr_tool.datasets.robot import WHEELS, Payload, thesis_robot
from amr_tool.estimators import dissipative, ekf
from amr_tool.estimators.inputs import inputs_from_log
from amr_tool.sim.control import ControllerConfig
from amr_tool.sim.run import simulate
from amr_tool.sim.scenarios import straight

SPEEDS = (0.25, 0.5, 1.0)
RAMP_S = 2.0
PAYLOADS: list[tuple[str, Payload | None]] = [
    ("unloaded", None),
    ("20 kg (0.2, 0.15)", Payload(mass_kg=20.0, position_m=(0.2, 0.15), size_m=(0.3, 0.3, 0.2))),
    ("35 kg (0, 0.25)", Payload(mass_kg=35.0, position_m=(0.0, 0.25), size_m=(0.3, 0.3, 0.2))),
]


def recover(
    speed_mps: float, payload: Payload | None, duration_s: float, seed: int = 5
) -> dissipative.DissipativeResult:
    """Simulate one steady push and run the dissipative estimator on it as analyze does."""
    robot = thesis_robot().with_payload(payload)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "push.mcap"
        # A 2 s ramp: with the default 0.5 s the unloaded drive wheels lose grip on the way
        # to 1 m/s and spin up to their speed limit (no steady window follows).
        simulate(
            dataclasses.replace(straight(speed_mps, duration_s), ramp_s=RAMP_S),
            robot,
            ControllerConfig(),
            duration_s=duration_s,
            seed=seed,
            out_path=out,
        )
        inputs = inputs_from_log(read_log(out), None, topics.TopicMap())
    motion = ekf.run(inputs).motion()
    return dissipative.run(inputs, motion=motion)


def target(c: dissipative.Coefficient) -> float:
    """The robot file's coefficient: c for the drive wheels, c + axle / (r_c N) for casters."""
    return c.configured_with_axle if "caster" in c.wheel else c.configured


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=8.0)
    parser.add_argument("--only", type=float, default=None, help="one speed, m/s")
    args = parser.parse_args()
    print(
        "| speed m/s | payload | wheel | estimate | 95 % interval | robot file | error | "
        "covered | windows |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    worst, missed = 0.0, 0
    t0 = time.perf_counter()
    for speed in SPEEDS if args.only is None else (args.only,):
        for label, payload in PAYLOADS:
            result = recover(speed, payload, args.duration)
            for c in result.coefficients:
                goal = target(c)
                err = c.mean / goal - 1
                covered = c.ci_low <= goal <= c.ci_high
                worst = max(worst, abs(err))
                missed += not covered
                interval = f"{c.ci_low:.5f}..{c.ci_high:.5f}"
                print(
                    f"| {speed} | {label} | {c.wheel} | {c.mean:.5f} | {interval} | {goal:.5f}"
                    f" | {err:+.1%} | {'yes' if covered else 'no'} | {c.n_windows} |"
                )
    assert len(WHEELS) == 6
    print(f"\nworst error {worst:.1%}; intervals missing the robot file's value: {missed}")
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
