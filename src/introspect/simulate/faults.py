"""Injected faults: opt-in failures with causes a monitor can see coming.

What lives here: the :class:`FaultConfig` value and the small pure functions the runner
(:mod:`introspect.simulate.runner`) calls each step of a faulty run. Faults are off by
default (``rate = 0``), and a run's fault is drawn from a stream of its own, so the
default data set does not change.

The kinds, each starting at an onset drawn per run:

``laser``
    the laser fails: the share of beams that return nothing ramps up to
    ``laser_dropout`` (all of them by default) over ``laser_ramp`` seconds. The
    navigator sees free space everywhere and heads straight for the goal, into whatever
    stands in the way (``collision``, or ``success`` on a clear line).
``runaway``
    the drive stops obeying: the base accelerates to ``runaway_speed`` along the
    heading it had at the onset and keeps going, whatever the navigator commands, until
    it hits something (``collision``; the walls bound the floor).
``pusher``
    a person appears ``person_distance`` metres ahead of the robot and walks into it,
    at ``pusher_speed``, without giving way (``collision``).
``blocker``
    a person appears ahead and keeps standing between the robot and its goal,
    ``blocker_gap`` metres from the robot's centre: the navigator hesitates, searches and
    finally gives up (``stuck``). To get back in front of a robot that has passed it,
    it walks round the robot, never nearer than ``blocker_gap`` (or than it already
    stands): until session 30 it walked straight through, into the robot at 0.8 m/s,
    and 5 of the 39 blockers in 240 runs ended in a collision no sensor saw coming.
``slip``
    the wheels lose their grip (a wet or dusty floor): they still turn as commanded,
    and the odometry, which counts their turns, reports the commanded motion, but the
    base's own velocity follows theirs only as friction allows, at most ``slip_accel``
    m/s² (``max_accel`` is 0.3). The robot slides on when the navigator brakes or turns
    away from something, and creeps when it starts (``collision``, or ``success``). The
    laser sees the true motion, so the scan and the odometry disagree from the onset.

A fault's person appears only where it stands clear of the furniture and walls and
the robot has a free line of sight to it (the spawn waits for such a moment), and it
never walks into furniture (a step that would is not taken). People walking through
furniture, as they first did, stepped out of a table or a wall 2–3 s before contact:
no sensor could have seen them coming (docs/simulator.md). The walkers of
:mod:`introspect.simulate.world` are unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..errors import ConfigError
from .world import cast_rays, clearance

__all__ = [
    "FAULT_KINDS",
    "FaultConfig",
    "degrade_scan",
    "in_the_open",
    "move_person",
    "round_the_robot",
    "runaway_velocity",
    "slide",
    "spawn_person",
]

FloatArray = npt.NDArray[np.float64]

FAULT_KINDS: tuple[str, ...] = ("laser", "runaway", "pusher", "blocker", "slip")
"""The injectable faults."""


@dataclass(frozen=True)
class FaultConfig:
    """Which faults are injected, how often and how hard.

    Parameters
    ----------
    rate : float
        Probability that a run has a fault (default 0: no faults).
    kinds : tuple of str
        The kinds drawn from, uniformly (:data:`FAULT_KINDS`).
    onset : (float, float)
        Range of the fault's start, seconds after the run's start (uniform). A run that
        ends before its onset is not affected.
    laser_dropout : float
        Final share of beams returning nothing under a ``laser`` fault.
    laser_ramp : float
        Seconds over which the dropout rises from 0 to ``laser_dropout``.
    runaway_speed : float
        Speed (m/s) of a ``runaway`` drive.
    person_distance : float
        Distance ahead of the robot (m) at which a fault's person appears.
    pusher_speed : float
        Walking speed (m/s) of the ``pusher``.
    blocker_speed : float
        Top speed (m/s) of the ``blocker``.
    blocker_gap : float
        Distance (m) from the robot's centre at which the ``blocker`` stands.
    slip_accel : float
        The base's translational acceleration limit (m/s²) once its wheels ``slip``.
    """

    rate: float = 0.0
    kinds: tuple[str, ...] = FAULT_KINDS
    onset: tuple[float, float] = (5.0, 35.0)
    laser_dropout: float = 1.0
    laser_ramp: float = 2.0
    runaway_speed: float = 0.4
    person_distance: float = 5.0
    pusher_speed: float = 0.7
    blocker_speed: float = 0.8
    blocker_gap: float = 0.95
    slip_accel: float = 0.03

    def __post_init__(self) -> None:
        if not 0.0 <= self.rate <= 1.0:
            raise ConfigError(f"faults.rate must be a probability in [0, 1]; got {self.rate}")
        object.__setattr__(self, "kinds", tuple(self.kinds))
        unknown = [k for k in self.kinds if k not in FAULT_KINDS]
        if unknown or not self.kinds:
            raise ConfigError(
                f"faults.kinds must be a non-empty list of {list(FAULT_KINDS)}; got "
                f"{list(self.kinds)}"
            )
        lo, hi = self.onset
        if not 0.0 <= lo <= hi:
            raise ConfigError(
                f"faults.onset must be (low, high), 0 <= low <= high; got {self.onset}"
            )
        if not 0.0 <= self.laser_dropout <= 1.0:
            raise ConfigError(f"faults.laser_dropout must be in [0, 1]; got {self.laser_dropout}")
        for name in (
            "laser_ramp",
            "runaway_speed",
            "person_distance",
            "pusher_speed",
            "blocker_speed",
            "slip_accel",
        ):
            if not getattr(self, name) > 0:
                raise ConfigError(f"faults.{name} must be positive; got {getattr(self, name)}")
        if not self.blocker_gap > 0:
            raise ConfigError(f"faults.blocker_gap must be positive; got {self.blocker_gap}")


def degrade_scan(
    rng: np.random.Generator, scan: FloatArray, since_onset: float, config: FaultConfig
) -> FloatArray:
    """A ``laser`` fault's scan: each beam lost with the probability reached so far.

    Parameters
    ----------
    rng : numpy.random.Generator
        The run's fault generator.
    scan : array of shape (n_beams,)
    since_onset : float
        Seconds since the fault began (>= 0).
    config : FaultConfig

    Returns
    -------
    array of shape (n_beams,)
        ``inf`` for the lost beams.
    """
    p = config.laser_dropout * min(1.0, since_onset / config.laser_ramp)
    return np.where(rng.random(scan.shape) < p, np.inf, scan)


def spawn_person(pose: FloatArray, config: FaultConfig) -> FloatArray:
    """Where a fault's person appears: ``person_distance`` ahead of the robot's true pose."""
    h = float(pose[2])
    d = config.person_distance
    return np.array([pose[0] + d * math.cos(h), pose[1] + d * math.sin(h)])


def in_the_open(
    robot: FloatArray, person: FloatArray, radius: float, discs: FloatArray, segments: FloatArray
) -> bool:
    """Whether a person disc at ``person`` stands clear of the furniture, in the robot's sight.

    ``discs`` and ``segments`` are the world's furniture and walls (not its people): the
    disc must not overlap them, and the ray from the robot's centre to the person's must
    reach the disc before any of them.
    """
    if clearance(person, discs, segments) < radius:
        return False
    offset = person - robot
    dist = float(np.hypot(*offset))
    if dist <= radius:
        return True
    direction = np.array([math.atan2(offset[1], offset[0])])
    return not bool(np.isfinite(cast_rays(robot, direction, discs, segments, dist - radius)[0]))


def move_person(
    kind: str,
    person: FloatArray,
    robot: FloatArray,
    goal: FloatArray,
    dt: float,
    config: FaultConfig,
    radius: float,
    discs: FloatArray,
    segments: FloatArray,
) -> FloatArray:
    """One step of a fault's person (world frame).

    The ``pusher`` walks straight at the robot's centre; the ``blocker`` heads for the
    point ``blocker_gap`` from the robot towards the goal, and so stays in the way, going
    round the robot rather than into it (:func:`round_the_robot`). A step that would
    bring the person's disc (``radius``) into the furniture or a wall (``discs``,
    ``segments``) is not taken: the person waits where it is.
    """
    if kind == "pusher":
        target, speed = robot, config.pusher_speed
    else:
        to_goal = goal - robot
        norm = float(np.hypot(*to_goal))
        ahead = to_goal / norm if norm > 1e-9 else np.array([1.0, 0.0])
        target, speed = robot + config.blocker_gap * ahead, config.blocker_speed
    step = target - person
    dist = float(np.hypot(*step))
    moved = target if dist <= speed * dt else person + step * (speed * dt / dist)
    if kind == "blocker":
        moved = round_the_robot(person, moved, robot, config.blocker_gap)
    if clearance(moved, discs, segments) < radius:
        return person
    return np.asarray(moved, dtype=np.float64)


def round_the_robot(
    person: FloatArray, moved: FloatArray, robot: FloatArray, gap: float
) -> FloatArray:
    """A blocker's step ``person → moved`` kept out of the circle round ``robot``.

    The circle's radius is ``gap``, or the person's distance now if that is less (the
    robot may have come nearer): a step that ends inside it is pushed out along the
    radius onto it, so a person whose way lies past the robot walks round it instead.
    """
    floor = min(gap, float(np.hypot(*(person - robot))))
    offset = moved - robot
    dist = float(np.hypot(*offset))
    if dist >= floor:
        return moved
    if dist < 1e-9:  # straight through the centre: no side to go round by, so wait
        return person
    return np.asarray(robot + offset * (floor / dist), dtype=np.float64)


def runaway_velocity(heading: float, config: FaultConfig) -> FloatArray:
    """The world-frame velocity ``(vx, vy, omega)`` a ``runaway`` drive heads for."""
    v = config.runaway_speed
    return np.array([v * math.cos(heading), v * math.sin(heading), 0.0])


def slide(base: FloatArray, wheels: FloatArray, config: FaultConfig, dt: float) -> FloatArray:
    """One step of a base whose wheels ``slip``: its velocity after ``dt``.

    ``base`` and ``wheels`` are world-frame ``(vx, vy, omega)``: the base's own velocity
    and the one its wheels turn at. The translation moves towards the wheels' by at most
    ``slip_accel * dt``; the turn rate is the wheels'.
    """
    dv = wheels[:2] - base[:2]
    step = float(np.hypot(*dv))
    limit = config.slip_accel * dt
    if step > limit:
        dv = dv * (limit / step)
    return np.array([base[0] + dv[0], base[1] + dv[1], wheels[2]])
