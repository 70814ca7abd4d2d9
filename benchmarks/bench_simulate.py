"""Steps per second of `simulate` against bare stepping of the same world, in one process.

    .venv/bin/python benchmarks/bench_simulate.py [--scenario NAME] [--duration S] [--repeat N]

The bare run replays the simulated run's drive commands (one motor call per control period,
then `stepSimulation` for each step), so both worlds move alike: pybullet's cost depends on
the motion (a robot at rest steps about 3x faster than one driving). Target ratio >= 0.9,
median of 5 runs (issue 18; issue 9 asked for 0.8).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from amr_tool.datasets.robot import thesis_robot
from amr_tool.sim.run import SETTLE_S, simulate
from amr_tool.sim.scenarios import scenario as make_scenario
from amr_tool.sim.world import World
from amr_tool.sim.world_types import WorldConfig


def _controller_config():  # type: ignore[no-untyped-def]
    try:
        from amr_tool.sim.control import ControllerConfig
    except ImportError:
        return None
    return ControllerConfig()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="circle")
    parser.add_argument("--duration", type=float, default=10.0)
    # Best of 7: with best of 3 a run's ratio carried +-0.05 of noise (the bare rate alone moved
    # 12 % between runs on a quiet machine); with 7 five runs gave 0.79-0.84.
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    robot = thesis_robot()
    scen = make_scenario(args.scenario)
    config = _controller_config()
    if config is None and not scen.open_loop:
        print("sim/control.py is not available: benchmarking the open-loop caster_turn_s344")
        scen = make_scenario("caster_turn_s344")
    # The same world, bare: build, settle, and step with the run's commands.
    from amr_tool.sim.run import run_world

    record = run_world(
        scen,
        robot,
        None if config is None else _closed_loop(config, robot),
        duration_s=args.duration,
        seed=0,
    )
    sim_walls, bare_walls, sim_cpus, bare_cpus = [], [], [], []
    engine_walls, engine_cpus = [], []
    # Alternate and keep the best of each: other processes on a 2-core machine add noise.
    # CPU time (this process; pybullet steps in this thread) is that noise's complement: a
    # busy machine stretches the wall time of both runs unevenly.
    for _ in range(args.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "bench.mcap"
            t0, c0 = time.perf_counter(), time.process_time()
            summary = simulate(scen, robot, config, duration_s=args.duration, seed=0, out_path=out)
            sim_walls.append(time.perf_counter() - t0)
            sim_cpus.append(time.process_time() - c0)
            size_mb = out.stat().st_size / 1e6
        t0, c0 = time.perf_counter(), time.process_time()
        bare_steps = _bare(scen, robot, record, config is None)
        bare_walls.append(time.perf_counter() - t0)
        bare_cpus.append(time.process_time() - c0)
        if not (scen.open_loop or config is None):
            t0, c0 = time.perf_counter(), time.process_time()
            _engine_only(scen, robot, record)
            engine_walls.append(time.perf_counter() - t0)
            engine_cpus.append(time.process_time() - c0)
    sim_steps = summary.steps + round(SETTLE_S / 1e-3)
    sim_rate, bare_rate = sim_steps / min(sim_walls), bare_steps / min(bare_walls)
    sim_cpu_rate, bare_cpu_rate = sim_steps / min(sim_cpus), bare_steps / min(bare_cpus)
    print(
        f"scenario {scen.name}, {args.duration:.0f} s at 1 ms, log {size_mb:.1f} MB, "
        f"{summary.messages} messages, load average {os.getloadavg()[0]:.1f}"
    )
    print(
        f"simulate (world, sensors, controller, log): {sim_rate:8.0f} steps/s wall, "
        f"{sim_cpu_rate:8.0f} per CPU s"
    )
    print(
        f"bare stepSimulation, same world and commands: {bare_rate:8.0f} steps/s wall, "
        f"{bare_cpu_rate:8.0f} per CPU s"
    )
    print(
        f"ratio {sim_rate / bare_rate:.2f} wall, {sim_cpu_rate / bare_cpu_rate:.2f} CPU "
        "(target >= 0.9, median of 5 runs)"
    )
    if engine_walls:
        engine_rate = bare_steps / min(engine_walls)
        engine_cpu_rate = bare_steps / min(engine_cpus)
        print(
            f"engine only (torque command + stepSimulation, no readouts): {engine_rate:8.0f} "
            f"steps/s wall, {engine_cpu_rate:8.0f} per CPU s; simulate / engine "
            f"{sim_rate / engine_rate:.2f} wall, {sim_cpu_rate / engine_cpu_rate:.2f} CPU"
        )


def _bare(scen, robot, record, open_loop: bool) -> int:  # type: ignore[no-untyped-def]
    per = round(0.01 / 1e-3)
    g = robot.geometry
    with World(robot, WorldConfig(start_xy_yaw=scen.start_pose_xy_yaw)) as world:
        world.settle(SETTLE_S)
        for i in range(record.ctrl_t_s.shape[0] - 1):
            if scen.open_loop or open_loop:
                v, w = record.ref[i, 3], record.ref[i, 4]
                target = np.array([v + g.half_track_m * w, v - g.half_track_m * w])
                world.step_velocity(target / g.drive_wheel_radius_m, per)
            else:
                world.step(record.torque_nm[i], per)
        return world.steps + round(SETTLE_S / 1e-3)


def _engine_only(scen, robot, record) -> int:  # type: ignore[no-untyped-def]
    """The run's torques through `World.step_bare`: the engine and the command, nothing the
    readouts need (`World.step` also keeps the assemblies' motion before each call's last
    step, about 2 % of a control period)."""
    per = round(0.01 / 1e-3)
    with World(robot, WorldConfig(start_xy_yaw=scen.start_pose_xy_yaw)) as world:
        world.settle(SETTLE_S)
        for i in range(record.ctrl_t_s.shape[0] - 1):
            world.step_bare(per, record.torque_nm[i])
        return world.steps + round(SETTLE_S / 1e-3)


def _closed_loop(config, robot):  # type: ignore[no-untyped-def]
    from amr_tool.sim.run import ClosedLoop

    return ClosedLoop(config, robot)


if __name__ == "__main__":
    main()
