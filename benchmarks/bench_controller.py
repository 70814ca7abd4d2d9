"""Time one `controller_step` (median of many), against a 5x5 numpy block timed in the same run.

Run: .venv/bin/python benchmarks/bench_controller.py [--repeats N]. Target: <= 20 us a step.
The baseline is the "small 5x5 numpy block" the target was set against (an EKF-sized
predict: F P F^T + Q), so the ratio stays meaningful on a faster or slower machine.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

from amr_tool.datasets.robot import Payload, thesis_robot
from amr_tool.sim import reference as ref
from amr_tool.sim.control import ControllerConfig, controller_step, initial_state
from amr_tool.sim.model import ModelParams

TARGET_US = 20.0


def median_us(fn: Callable[[], object], repeats: int, batch: int = 1000) -> float:
    """Median over `repeats` batches of the per-call time, microseconds.

    Thread CPU time, not wall time, so that other processes on a busy machine (parallel test
    runs) do not count; the baseline ratio absorbs the machine's speed.
    """
    for _ in range(batch):  # warm up
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.thread_time()
        for _ in range(batch):
            fn()
        times.append((time.thread_time() - t0) / batch * 1e6)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()

    robot = thesis_robot().with_payload(
        Payload(mass_kg=20.0, position_m=(0.4, 0.2), size_m=(0.3, 0.3, 0.2))
    )
    params = ModelParams.from_robot(robot)
    sample = ref.circle(radius_m=2.0, speed_mps=1.0).at(3.0)
    rng = np.random.default_rng(0)
    forces = rng.normal(0.0, 5.0, (6, 3))
    forces[:, 2] += 130.0

    f, p, q = rng.normal(size=(5, 5)), np.eye(5), np.eye(5) * 1e-3

    def baseline() -> object:
        return f @ p @ f.T + q

    rows = [("5x5 numpy F P F^T + Q (baseline)", median_us(baseline, args.repeats))]
    for label, config, meas in (
        ("controller_step, FF, fuzzy k5", ControllerConfig(), forces),
        ("controller_step, no-FF, fuzzy k5", ControllerConfig(force_feedback=False), None),
        ("controller_step, FF, fixed k5", ControllerConfig(k5=5.0), forces),
    ):
        state = initial_state(config)
        _, state, _ = controller_step(
            2.99, (2.0, 0.1, 1.4), (1.0, 0.5), meas, sample, state, config, params
        )

        def step(config=config, state=state, meas=meas) -> object:
            return controller_step(
                3.0, (2.0, 0.1, 1.4), (1.0, 0.5), meas, sample, state, config, params
            )

        rows.append((label, median_us(step, args.repeats)))

    base = rows[0][1]
    worst = max(us for _, us in rows[1:])
    for label, us in rows:
        print(f"{label:40s} {us:7.2f} us   {us / base:5.2f} x baseline")
    verdict = "meets" if worst <= TARGET_US else "MISSES"
    print(f"slowest controller step {worst:.2f} us: {verdict} the {TARGET_US:.0f} us target")


if __name__ == "__main__":
    main()
