"""Benchmark: generating the default 58-run navigation set, and world stepping vs navground.

Prints our time for ``simulate(58, seed=1)`` on one and on two workers (target < 30 s on
a 2-core machine), and the stepping rate of our world (laser ray casting with 181 beams,
people, contact test) beside navground's (C++ core: lidar, ORCA people) on the same
scene, if navground is installed (``pip install navground``; it is not a dependency).

Run: ``python benchmarks/bench_simulate.py``
"""

from __future__ import annotations

import math
import platform
import time

import numpy as np

from introspect.simulate import SimConfig, simulate, summarise
from introspect.simulate.robot import beam_angles, measure_scan
from introspect.simulate.world import Crowd, clearance, generate_world


def time_sets() -> None:
    for n_jobs in (1, 2):
        t0 = time.perf_counter()
        runs = simulate(n_runs=58, seed=1, n_jobs=n_jobs)
        elapsed = time.perf_counter() - t0
        print(
            f"simulate(58, seed=1, n_jobs={n_jobs}): {elapsed:6.2f} s  ({runs.n_samples} samples)"
        )
    for name, value in summarise(runs).rows():
        print(f"  {name:34s} {value}")


def our_stepping(n_steps: int = 2000) -> float:
    """World steps per second: one scan, people motion and a contact test per step."""
    cfg = SimConfig()
    rng = np.random.default_rng(0)
    world = generate_world(rng, cfg.world)
    crowd = Crowd(world, cfg.world.people_radius, cfg.world.walker_speed)
    angles = beam_angles(cfg.robot)
    pose = np.array([0.0, 0.0, 0.0])
    path = [pose[:2].copy()]
    t0 = time.perf_counter()
    for k in range(n_steps):
        obstacles = np.vstack((world.discs, crowd.discs()))
        measure_scan(rng, cfg.robot, pose, angles, obstacles, world.segments)
        pose[0] = 0.02 * (k % 100)
        path.append(pose[:2].copy())
        crowd.step(k * 0.1, 0.1, pose[:2], 0.3, path)
        clearance(pose[:2], obstacles, world.segments)
    return n_steps / (time.perf_counter() - t0)


def navground_stepping(n_steps: int = 2000) -> float | None:
    """navground world steps per second on a similar scene, or None if not installed."""
    try:
        import navground.core as core
        import navground.sim as sim
    except ImportError:
        return None

    class Ours(core.Behavior, name="IntrospectBench"):  # type: ignore[misc]
        def __init__(self) -> None:
            core.Behavior.__init__(self, None, 0.0)
            self._state = core.SensingState()

        def get_environment_state(self) -> object:
            return self._state

        def compute_cmd_internal(self, time_step: float) -> object:
            buf = self._state.get_buffer("range")
            np.asarray(buf.data) if buf is not None else None
            return core.Twist2((0.3, 0.0), 0.0, frame=core.Frame.relative)

    rng = np.random.default_rng(0)
    world = sim.World()
    for _ in range(20):
        c = rng.uniform([1, -3], [9, 3])
        world.add_obstacle(sim.Obstacle(core.Disc(c, rng.uniform(0.15, 0.4))))
    for p0, p1 in [((-1, -4), (11, -4)), ((-1, 4), (11, 4))]:
        world.add_wall(sim.Wall(p0, p1))
    for _ in range(3):
        person = sim.Agent(
            radius=0.25,
            behavior=core.behaviors.ORCABehavior(),
            kinematics=core.kinematics.OmnidirectionalKinematics(max_speed=1.0),
            task=sim.tasks.WaypointsTask([(5.0, -3.0), (5.0, 3.0)], loop=True, tolerance=0.3),
            state_estimations=[sim.state_estimations.BoundedStateEstimation(range=5.0)],
        )
        person.pose = core.Pose2((rng.uniform(2, 8), rng.uniform(-3, 3)), 0.0)
        world.add_agent(person)
    lidar = sim.state_estimations.LidarStateEstimation(
        range=8.0,
        start_angle=-math.pi / 2,
        field_of_view=math.pi,
        resolution=181,
        error_std_dev=0.01,
    )
    robot = sim.Agent(
        radius=0.3,
        behavior=Ours(),
        kinematics=core.kinematics.OmnidirectionalKinematics(max_speed=0.4),
        state_estimations=[lidar],
    )
    robot.pose = core.Pose2((0.0, 0.0), 0.0)
    world.add_agent(robot)
    t0 = time.perf_counter()
    for _ in range(n_steps):
        world.update(0.1)
    return n_steps / (time.perf_counter() - t0)


def main() -> None:
    print(f"machine: {platform.platform()}, python {platform.python_version()}")
    time_sets()
    ours = our_stepping()
    peer = navground_stepping()
    print(f"world steps/s, ours (numpy, 181 beams, people, contact): {ours:9.0f}")
    if peer is None:
        print("world steps/s, navground: not installed (pip install navground to compare)")
    else:
        print(f"world steps/s, navground 0.7 (C++ lidar 181 beams, ORCA people): {peer:9.0f}")
        print(f"ratio navground / ours: {peer / ours:.1f}")


if __name__ == "__main__":
    main()
