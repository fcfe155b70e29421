"""Running the navigation simulation: one run, a set of runs, and their summary.

What lives here: the :class:`SimConfig` value (world, robot, controller and observer
settings plus the failure rate), :func:`generate_run` (one run, with its world and true
path, for inspection and figures), :func:`simulate` (a set of runs as
:class:`~introspect.trajectories.Trajectories`) and :func:`summarise` (a
:class:`SimSummary` of a simulated set).

Randomness: run ``i`` of seed ``s`` uses ``numpy.random.SeedSequence(s).spawn(n)[i]``,
and from it four independent streams (hazard, world, sensors and controller, observer),
so a run does not depend on how many runs are generated, nor on their order or
parallelism. Injected faults draw from a fifth stream and the optional range ring's noise
from a sixth, so turning either on leaves the other columns of a run unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import pandas as pd

from ..errors import ConfigError, InputError
from ..labels import NAVIGATION_LABELS, NOMARK
from ..scan import (
    HEALTH_VARIABLES,
    NAVIGATION_VARIABLES,
    SCAN_VARIABLES,
    no_return_share,
    summarise_scan,
)
from ..trajectories import Trajectories, Trajectory
from .controller import Controller, ControllerConfig
from .faults import (
    FaultConfig,
    degrade_scan,
    in_the_open,
    move_person,
    runaway_velocity,
    slide,
    spawn_person,
)
from .observer import ObserverConfig, observe
from .robot import (
    Odometry,
    RobotConfig,
    beam_angles,
    limit_command,
    measure_scan,
    ring_angles,
    ring_sector_minima,
)
from .world import Crowd, World, WorldConfig, clearance, generate_world

__all__ = [
    "BEHAVIOURS",
    "COMMAND_COLUMNS",
    "GROUND_COLUMNS",
    "GROUND_VELOCITY_COLUMNS",
    "NO_RETURN_COLUMNS",
    "RAW_COLUMNS",
    "SimConfig",
    "SimRun",
    "SimSummary",
    "generate_run",
    "ring_columns",
    "simulate",
    "summarise",
]

FloatArray = npt.NDArray[np.float64]
StrArray = npt.NDArray[np.str_]

RAW_COLUMNS: tuple[str, ...] = NAVIGATION_VARIABLES
"""The 16 raw variables the simulator records, in order."""

COMMAND_COLUMNS: tuple[str, ...] = ("cmd_v", "cmd_omega")
"""The velocity commands logged after :data:`RAW_COLUMNS` with ``SimConfig(log_commands=True)``.

``cmd_v`` is the navigator's commanded translational speed (m/s, the norm of the robot-frame
command, as ROS ``/cmd_vel`` linear x and y), ``cmd_omega`` its commanded turn rate (rad/s),
both as decided at the sample's control step; 0 once the run has ended.
"""

GROUND_COLUMNS: tuple[str, ...] = ("ground_speed",)
"""The ground-speed sensor's column, logged last with ``SimConfig(log_ground_speed=True)``:
the base's speed over the floor (m/s) during the step before the sample, as an optical-flow
sensor looking at the floor measures it. The odometry's ``vx``, ``vy`` count the wheels'
turns instead, so the two part when the wheels slip."""

NO_RETURN_COLUMNS: tuple[str, ...] = HEALTH_VARIABLES
"""The laser's health column, logged last with ``SimConfig(log_no_return=True)``: the
share of the sample's scan beams (0 to 1) that returned nothing (``inf``: nothing within
range, a random dropout, or a failing laser's lost beam)."""

GROUND_SPEED_NOISE = 0.02
"""Standard deviation (m/s) of the ground-speed sensor's noise (of each axis of the
ground-velocity sensor's)."""

GROUND_VELOCITY_COLUMNS: tuple[str, ...] = ("ground_forward", "ground_left")
"""The two-axis ground-velocity sensor's columns, logged last with
``SimConfig(log_ground_velocity=True)``: the base's velocity over the floor (m/s) during the
step before the sample in the robot frame, ahead and to the left, as an optical-flow sensor
fixed to the base measures it. A slipping base that has turned while sliding on moves
sideways or backwards, which no speed tells."""


def ring_columns(n_sectors: int) -> tuple[str, ...]:
    """The range ring's columns ``ring_0 … ring_{n-1}`` (``SimConfig(ring_sectors=n)``).

    ``ring_k`` is the smallest range (metres, ``max_range`` without a return) over the
    bearings within ``180° / n`` of ``360° · k / n`` in the robot frame: ``ring_0`` ahead,
    then counter-clockwise, ``ring_{n/2}`` behind
    (:func:`~introspect.simulate.robot.ring_sector_centres`).
    """
    return tuple(f"ring_{k}" for k in range(n_sectors))


BEHAVIOURS: tuple[str, ...] = (
    "starting",
    "progress",
    "obstacle_avoidance",
    "hesitation",
    "search",
    "finishing",
)
"""The six behaviours of a run (the failures ``collision`` and ``stuck`` come last)."""

OUTCOMES: tuple[str, ...] = ("success", "collision", "stuck")


@dataclass(frozen=True)
class SimConfig:
    """Everything that shapes a simulated data set.

    Parameters
    ----------
    world : WorldConfig
    robot : RobotConfig
    controller : ControllerConfig
    observer : ObserverConfig
    failure_rate : float
        Target share of runs that end in failure (``collision`` or ``stuck``). Ordinary
        runs already fail at about ``natural_failure_rate`` (the navigator times out or
        gives up in traps and heavy clutter); the rest comes from failure hazards — a
        hurried walker who runs into the robot from behind, or a barrier that closes the
        way — drawn per run with probability ``(failure_rate - natural_failure_rate) /
        (1 - natural_failure_rate)`` (0 if the target is below the baseline). Hazard
        runs nearly always fail.
    natural_failure_rate : float
        The share of ordinary runs that fail, measured on the default world (see
        docs/simulator.md); set it to 0 to make ``failure_rate`` the hazard probability.
    collision_share : float
        Share of the hazards that are collision hazards (the rest are stuck hazards).
    dt : float
        Control and physics step, seconds; ``1 / (rate_hz * dt)`` must be a whole number.
    rate_hz : float
        Recording rate (paper: 5 Hz).
    failure_window : float
        Seconds before a failure whose samples take the failure as their truth.
    faults : FaultConfig
        Injected faults (:mod:`introspect.simulate.faults`); off by default.
    log_commands : bool
        Also log the navigator's velocity commands, :data:`COMMAND_COLUMNS`, after the 16
        raw variables (off by default). They are computed from the same steps and draw no
        random numbers, so the other columns do not change.
    ring_sectors : int
        With ``n > 0``, also log an all-round range ring, :func:`ring_columns` ``(n)``, last:
        the minimum range in each of ``n`` equal sectors over 360° around the robot (a rear
        laser or a sonar ring besides the front laser). Default 0: no ring. It sees what
        the laser sees (furniture, walls, people) with the laser's range and noise model,
        its noise drawn from a random stream of its own, so the other columns do not
        change; the navigator does not read it, and a laser fault does not touch it.
    ring_beams : int
        Beams of the ring, evenly over 360°; a multiple of ``ring_sectors``.
    log_ground_speed : bool
        Also log :data:`GROUND_COLUMNS`, last: the base's speed over the floor as a
        downward-looking optical-flow sensor measures it (the true speed plus Gaussian
        noise of :data:`GROUND_SPEED_NOISE` m/s, floored at 0), which a wheel slip does
        not fool as it fools the odometry. Its noise comes from a random stream of its own,
        so the other columns do not change. Default off.
    log_ground_velocity : bool
        Also log :data:`GROUND_VELOCITY_COLUMNS`, last: the base's velocity over the floor
        in the robot frame, each axis with Gaussian noise of :data:`GROUND_SPEED_NOISE` m/s
        from a random stream of its own (the other columns do not change). Default off.
    log_no_return : bool
        Also log :data:`NO_RETURN_COLUMNS`, last: the share of the laser's beams that
        returned nothing, the health a laser driver can report with every scan. A failing
        laser raises it from its first lost beams, long before the minima of the seven
        summaries move. Computed from the same scans, it draws no random numbers, so the
        other columns do not change. Default off.
    """

    world: WorldConfig = field(default_factory=WorldConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    observer: ObserverConfig = field(default_factory=ObserverConfig)
    failure_rate: float = 0.15
    natural_failure_rate: float = 0.12
    collision_share: float = 0.6
    dt: float = 0.1
    rate_hz: float = 5.0
    failure_window: float = 1.0
    faults: FaultConfig = field(default_factory=FaultConfig)
    log_commands: bool = False
    ring_sectors: int = 0
    ring_beams: int = 360
    log_ground_speed: bool = False
    log_ground_velocity: bool = False
    log_no_return: bool = False

    def __post_init__(self) -> None:
        for name in ("ring_sectors", "ring_beams"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ConfigError(f"{name} must be a whole number >= 0; got {value!r}")
        if self.ring_sectors and (
            self.ring_beams < self.ring_sectors or self.ring_beams % self.ring_sectors
        ):
            raise ConfigError(
                f"ring_beams must be a positive multiple of ring_sectors; got ring_beams="
                f"{self.ring_beams}, ring_sectors={self.ring_sectors} (e.g. 360 beams for 12 "
                "sectors)"
            )
        for name in ("failure_rate", "natural_failure_rate", "collision_share"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ConfigError(f"{name} must be a probability in [0, 1]; got {p}")
        if not (self.dt > 0 and self.rate_hz > 0):
            raise ConfigError(f"dt and rate_hz must be positive; got {self.dt}, {self.rate_hz}")
        ratio = 1.0 / (self.rate_hz * self.dt)
        if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            raise ConfigError(
                f"1 / (rate_hz * dt) must be a whole number of steps per sample; got "
                f"rate_hz={self.rate_hz}, dt={self.dt} (ratio {ratio:.4g}); e.g. dt=0.1 at 5 Hz"
            )
        if self.natural_failure_rate >= 1.0:
            raise ConfigError(
                f"natural_failure_rate must be below 1; got {self.natural_failure_rate}"
            )
        if self.failure_window < 0:
            raise ConfigError(f"failure_window must be >= 0; got {self.failure_window}")

    @property
    def columns(self) -> tuple[str, ...]:
        """The raw columns of the runs this configuration makes."""
        commands = COMMAND_COLUMNS if self.log_commands else ()
        ground = GROUND_COLUMNS if self.log_ground_speed else ()
        velocity = GROUND_VELOCITY_COLUMNS if self.log_ground_velocity else ()
        no_return = NO_RETURN_COLUMNS if self.log_no_return else ()
        return (
            *RAW_COLUMNS,
            *commands,
            *ring_columns(self.ring_sectors),
            *ground,
            *velocity,
            *no_return,
        )

    @property
    def steps_per_sample(self) -> int:
        """Control steps per recorded sample."""
        return round(1.0 / (self.rate_hz * self.dt))

    @property
    def hazard_probability(self) -> float:
        """Probability that a run carries a failure hazard."""
        base = self.natural_failure_rate
        return max(0.0, (self.failure_rate - base) / (1.0 - base))


@dataclass(frozen=True, eq=False)
class SimRun:
    """One simulated run with what only a simulator knows.

    Attributes
    ----------
    trajectory : Trajectory
        The recorded run (16 raw variables, and the commands with ``log_commands``;
        observer labels, truth).
    world : World
        Its layout.
    path : array of shape (n, 3)
        True pose (x, y, heading) at each sample, world frame.
    outcome : str
        ``"success"``, ``"collision"`` or ``"stuck"``.
    memory : array of shape (n_dead_ends, 3)
        Every dead end the controller marked, ``(x, y, r)`` in the odometry frame.
    fault : str
        The injected fault (:data:`~introspect.simulate.faults.FAULT_KINDS`), or
        ``"none"``; a fault whose onset came after the run's end is ``"none"`` too.
    fault_onset : float
        When the fault began, seconds (``inf`` without a fault).
    people : array of shape (n, n_people, 2)
        True position (x, y) of every person at each sample, world frame: the lane
        walkers in the world's lane order, then the hurried walker, then the fault's
        person; ``nan`` where that person is not there yet. What a perfect people tracker
        would report; the logs never carry it.
    """

    trajectory: Trajectory
    world: World
    path: FloatArray
    outcome: str
    memory: FloatArray
    fault: str = "none"
    fault_onset: float = math.inf
    people: FloatArray = field(default_factory=lambda: np.zeros((0, 0, 2)))


def _stream(seed_seq: np.random.SeedSequence, k: int) -> np.random.Generator:
    """The run's ``k``-th random stream: a child of ``seed_seq`` that no other stream shares."""
    keys = tuple(seed_seq.spawn_key)
    return np.random.default_rng(np.random.SeedSequence(seed_seq.entropy, spawn_key=(*keys, k)))


def _streams(seed_seq: np.random.SeedSequence) -> list[np.random.Generator]:
    """The four streams of every run: hazard, world, robot, observer."""
    return [_stream(seed_seq, k) for k in range(4)]


FAULT_STREAM, RING_STREAM, GROUND_STREAM, VELOCITY_STREAM = 4, 5, 6, 7
"""The optional parts' own streams (injected faults, the range ring's noise, the ground
speed's noise, the ground velocity's), so that switching one on changes none of the
others' numbers."""


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _draw_fault(fault_rng: np.random.Generator, fcfg: FaultConfig) -> tuple[str, float]:
    """The run's injected fault and its onset in seconds (``"none"`` and ``inf``: no fault)."""
    if fcfg.rate > 0.0 and fault_rng.random() < fcfg.rate:
        fault = fcfg.kinds[int(fault_rng.integers(len(fcfg.kinds)))]
        return fault, float(fault_rng.uniform(*fcfg.onset))
    return "none", math.inf


def _odometry_row(
    odo_pose: FloatArray, odo_vel: FloatArray, dist: float, goal_odo: FloatArray
) -> list[float]:
    """A logged sample's odometry fields: pose, velocities, distance, goal distance, bearing."""
    rel = goal_odo - odo_pose[:2]
    return [
        float(odo_pose[0]),
        float(odo_pose[1]),
        _wrap(float(odo_pose[2])),
        float(odo_vel[0]),
        float(odo_vel[1]),
        float(odo_vel[2]),
        dist,
        float(np.hypot(*rel)),
        _wrap(math.atan2(rel[1], rel[0]) - float(odo_pose[2])),
    ]


def _copy(position: FloatArray | None) -> FloatArray | None:
    return None if position is None else position.copy()


def _people_array(
    seen: list[tuple[FloatArray, FloatArray | None, FloatArray | None]],
) -> FloatArray:
    """Per sample: lane walkers, hurried walker, fault person, (n, n_people, 2), NaN-padded.

    The hurried walker and the fault's person get a column only in runs where they
    appear at some sample.
    """
    walker = any(w is not None for _, w, _ in seen)
    fault_person = any(p is not None for _, _, p in seen)
    n_lane = seen[0][0].shape[0] if seen else 0
    out = np.full((len(seen), n_lane + walker + fault_person, 2), np.nan)
    for i, (lanes, w, p) in enumerate(seen):
        out[i, :n_lane] = lanes
        if w is not None:
            out[i, n_lane] = w
        if p is not None:
            out[i, -1] = p
    return out


def _truth(modes: list[str], outcome: str, config: SimConfig) -> StrArray:
    """The samples' true behaviour: the controller's modes, and a failure's last window."""
    truth = np.array(modes, dtype="<U18")
    if outcome in ("collision", "stuck"):
        n_fail = max(1, round(config.failure_window * config.rate_hz))
        truth[-n_fail:] = outcome
    return truth


def _run(index: int, seed_seq: np.random.SeedSequence, config: SimConfig) -> SimRun:
    """Simulate run ``index`` (kernel of :func:`simulate`)."""
    hazard_rng, world_rng, robot_rng, observer_rng = _streams(seed_seq)
    rcfg, ccfg = config.robot, config.controller
    hazard = "none"
    if hazard_rng.random() < config.hazard_probability:
        hazard = "walker" if hazard_rng.random() < config.collision_share else "barrier"
    world = generate_world(world_rng, config.world, hazard=hazard, robot_radius=rcfg.radius)
    fcfg = config.faults
    fault_rng = _stream(seed_seq, FAULT_STREAM)
    fault, onset = _draw_fault(fault_rng, fcfg)
    person: FloatArray | None = None  # the fault's person (pusher, blocker), world frame
    runaway: FloatArray | None = None  # the velocity a runaway drive heads for
    person_disc = np.zeros((0, 3))
    crowd = Crowd(world, config.world.people_radius, config.world.walker_speed)
    angles = beam_angles(rcfg)
    n_ring = config.ring_sectors
    ring_rng = _stream(seed_seq, RING_STREAM) if n_ring else None
    ring_beam_angles = ring_angles(config.ring_beams) if n_ring else np.zeros(0)
    rings: list[FloatArray] = []
    ground_rng = _stream(seed_seq, GROUND_STREAM) if config.log_ground_speed else None
    ground: list[float] = []
    velocity_rng = _stream(seed_seq, VELOCITY_STREAM) if config.log_ground_velocity else None
    velocities: list[FloatArray] = []
    odometry = Odometry(robot_rng, rcfg)
    controller = Controller(ccfg, rcfg.radius, rcfg.max_speed, rcfg.max_range, robot_rng)

    # goal in the odometry (start) frame
    h0 = world.start_heading
    c0, s0 = math.cos(h0), math.sin(h0)
    g = world.goal - world.start
    goal_odo = np.array([c0 * g[0] + s0 * g[1], -s0 * g[0] + c0 * g[1]])

    pose = np.array([world.start[0], world.start[1], h0])
    vel = np.zeros(3)  # world-frame (vx, vy, omega)
    wheels = vel  # the velocity the wheels turn at: the base's, unless they slip
    odo_pose = np.zeros(3)
    odo_vel = np.zeros(3)
    crumbs: list[FloatArray] = [pose[:2].copy()]
    sps = config.steps_per_sample
    dt = config.dt
    rows: list[list[float]] = []
    commands: list[tuple[float, float]] = []  # (cmd_v, cmd_omega) per sample
    command = (0.0, 0.0)
    modes: list[str] = []
    path: list[FloatArray] = []
    scans: list[FloatArray] = []
    seen: list[tuple[FloatArray, FloatArray | None, FloatArray | None]] = []
    outcome: str | None = None
    last_odo = np.zeros(2)
    step = 0
    while True:
        t = step * dt
        if person is None and fault in ("pusher", "blocker") and t >= onset:
            candidate = spawn_person(pose, fcfg)
            radius = config.world.people_radius
            if in_the_open(pose[:2], candidate, radius, world.discs, world.segments):
                person = candidate
        if person is not None:
            person_disc = np.array([[person[0], person[1], config.world.people_radius]])
        people = np.vstack((crowd.discs(), person_disc))
        obstacles = np.vstack((world.discs, people)) if people.shape[0] else world.discs
        scan = measure_scan(robot_rng, rcfg, pose, angles, obstacles, world.segments)
        if fault == "laser" and t >= onset:
            scan = degrade_scan(fault_rng, scan, t - onset, fcfg)
        if outcome is None:
            cmd = controller.step(
                t, odo_pose, float(np.hypot(*odo_vel[:2])), scan, angles, goal_odo
            )
            mode = cmd.mode
            if cmd.done:
                outcome = "stuck" if cmd.mode == "stuck" else "success"
                wanted = np.zeros(3)
                command = (0.0, 0.0)
            else:
                ch, sh = math.cos(pose[2]), math.sin(pose[2])
                wanted = np.array([ch * cmd.vx - sh * cmd.vy, sh * cmd.vx + ch * cmd.vy, cmd.omega])
                command = (math.hypot(cmd.vx, cmd.vy), float(cmd.omega))
        else:
            wanted = np.zeros(3)
            command = (0.0, 0.0)
        if step % sps == 0:
            dist = float(np.hypot(*(odo_pose[:2] - last_odo))) if rows else 0.0
            last_odo = odo_pose[:2].copy()
            rows.append(_odometry_row(odo_pose, odo_vel, dist, goal_odo))
            commands.append(command)
            modes.append(mode)
            path.append(pose.copy())
            scans.append(scan)
            seen.append((crowd.positions.copy(), _copy(crowd.walker), _copy(person)))
            if ring_rng is not None:
                ring_scan = measure_scan(
                    ring_rng, rcfg, pose, ring_beam_angles, obstacles, world.segments
                )
                rings.append(
                    ring_sector_minima(ring_scan, ring_beam_angles, n_ring, rcfg.max_range)
                )
            if ground_rng is not None:
                measured = math.hypot(vel[0], vel[1]) + ground_rng.normal(0.0, GROUND_SPEED_NOISE)
                ground.append(max(0.0, measured))
            if velocity_rng is not None:
                ch, sh = math.cos(pose[2]), math.sin(pose[2])
                along = np.array([ch * vel[0] + sh * vel[1], -sh * vel[0] + ch * vel[1]])
                velocities.append(along + velocity_rng.normal(0.0, GROUND_SPEED_NOISE, 2))
            if outcome is not None:
                break
        if fault == "runaway" and t >= onset:
            if runaway is None:
                runaway = runaway_velocity(float(pose[2]), fcfg)
            wanted = runaway
        if fault == "slip" and t >= onset:
            wheels = limit_command(rcfg, wheels, wanted, dt)
            vel = slide(vel, wheels, fcfg, dt)
        else:
            vel = wheels = limit_command(rcfg, vel, wanted, dt)
        if outcome is not None:
            vel = wheels = np.zeros(3)
        new_pose = pose + vel * dt
        # the odometry counts the wheels' turns, which only a slip tells from the base's
        new_odo = odometry.update(pose, pose + wheels * dt).copy()
        odo_vel = (new_odo - odo_pose) / dt
        odo_pose = new_odo
        pose = new_pose
        crumbs.append(pose[:2].copy())
        crowd.step(t, dt, pose[:2], rcfg.radius, crumbs)
        if person is not None:
            person = move_person(
                fault, person, pose[:2], world.goal, dt, fcfg,
                config.world.people_radius, world.discs, world.segments,
            )  # fmt: skip
            person_disc = np.array([[person[0], person[1], config.world.people_radius]])
        if outcome is None:
            people = np.vstack((crowd.discs(), person_disc))
            obstacles = np.vstack((world.discs, people)) if people.shape[0] else world.discs
            if clearance(pose[:2], obstacles, world.segments) < rcfg.radius:
                outcome = "collision"
                mode = "collision"
        step += 1

    assert outcome is not None
    summary = summarise_scan(np.array(scans), angles, max_range=rcfg.max_range)
    raw = np.column_stack([np.array(rows), *(summary[k] for k in SCAN_VARIABLES)])
    if config.log_commands:
        raw = np.column_stack([raw, np.array(commands, dtype=np.float64)])
    if n_ring:
        raw = np.column_stack([raw, np.array(rings, dtype=np.float64)])
    if ground_rng is not None:
        raw = np.column_stack([raw, np.array(ground, dtype=np.float64)])
    if velocity_rng is not None:
        raw = np.column_stack([raw, np.array(velocities, dtype=np.float64)])
    if config.log_no_return:
        raw = np.column_stack([raw, no_return_share(np.array(scans), max_range=rcfg.max_range)])
    truth = _truth(modes, outcome, config)
    labels = observe(truth, observer_rng, config.observer, config.rate_hz)
    t_axis = np.arange(raw.shape[0]) / config.rate_hz
    trajectory = Trajectory(f"run{index:03d}", t_axis, raw, labels, truth)
    return SimRun(
        trajectory=trajectory,
        world=world,
        path=np.array(path),
        outcome=outcome,
        memory=np.array(controller.dead_ends, dtype=np.float64).reshape(-1, 3),
        fault=fault if onset <= float(t_axis[-1]) else "none",
        fault_onset=onset if onset <= float(t_axis[-1]) else math.inf,
        people=_people_array(seen),
    )


def generate_run(index: int, seed: int = 1, config: SimConfig | None = None) -> SimRun:
    """Run ``index`` of the set :func:`simulate` makes with ``seed``, with its world.

    Parameters
    ----------
    index : int
        Position of the run in the set (0-based); the same run as in any set of
        ``seed`` with more than ``index`` runs.
    seed : int
    config : SimConfig, optional

    Returns
    -------
    SimRun
    """
    if index < 0:
        raise ConfigError(f"run index must be >= 0; got {index}")
    cfg = SimConfig() if config is None else config
    return _run(index, np.random.SeedSequence(seed, spawn_key=(index,)), cfg)


def simulate(
    n_runs: int = 58,
    seed: int = 1,
    config: SimConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
    *,
    n_jobs: int = 1,
) -> Trajectories:
    """Simulate ``n_runs`` navigation runs of the paper's robot task.

    Parameters
    ----------
    n_runs : int
        Number of runs (the paper recorded 58).
    seed : int
        Seed of the whole set; the same seed gives identical arrays.
    config : SimConfig, optional
        World, robot, controller and observer settings and the failure rate.
    progress : callable (done_runs, total_runs) -> None, optional
        Called after each run.
    n_jobs : int
        Worker processes (joblib); the result does not depend on it.

    Returns
    -------
    Trajectories
        Columns :data:`RAW_COLUMNS` (then :data:`COMMAND_COLUMNS` with
        ``config.log_commands``, then the ring's :func:`ring_columns` with
        ``config.ring_sectors``), label set
        :data:`~introspect.labels.NAVIGATION_LABELS`, observer labels (``"nomark"``
        where unmarked) and the controller's modes as truth; ids ``run000``, ...
    """
    if n_runs < 1:
        raise ConfigError(f"n_runs must be at least 1; got {n_runs}")
    if n_jobs < 1:
        raise ConfigError(f"n_jobs must be at least 1; got {n_jobs}")
    cfg = SimConfig() if config is None else config
    seeds = np.random.SeedSequence(seed).spawn(n_runs)
    runs: list[Trajectory] = []
    if n_jobs == 1:
        for i, ss in enumerate(seeds):
            runs.append(_run(i, ss, cfg).trajectory)
            if progress is not None:
                progress(i + 1, n_runs)
    else:
        from joblib import Parallel, delayed

        parallel = Parallel(n_jobs=n_jobs, return_as="generator")
        results = parallel(delayed(_run)(i, ss, cfg) for i, ss in enumerate(seeds))
        for i, run in enumerate(results):
            runs.append(run.trajectory)
            if progress is not None:
                progress(i + 1, n_runs)
    return Trajectories(tuple(runs), cfg.columns, NAVIGATION_LABELS, cfg.rate_hz)


@dataclass(frozen=True)
class SimSummary:
    """What a simulated set looks like.

    Attributes
    ----------
    runs, samples : int
    duration_min, duration_median, duration_max : float
        Run durations, seconds.
    outcomes : tuple of (str, int)
        Runs per outcome: success, collision, stuck.
    truth_shares : tuple of (str, float)
        Share of samples per truth label, in the label set's order.
    label_coverage : float
        Share of samples the observer marked.
    """

    runs: int
    samples: int
    duration_min: float
    duration_median: float
    duration_max: float
    outcomes: tuple[tuple[str, int], ...]
    truth_shares: tuple[tuple[str, float], ...]
    label_coverage: float

    def rows(self) -> list[tuple[str, str]]:
        """(quantity, value) pairs, ready to print as a two-column table."""
        out = [
            ("runs", str(self.runs)),
            ("samples", str(self.samples)),
            (
                "duration min / median / max (s)",
                f"{self.duration_min:.1f} / {self.duration_median:.1f} / {self.duration_max:.1f}",
            ),
        ]
        out += [(f"outcome {name}", str(count)) for name, count in self.outcomes]
        out += [(f"truth {name}", f"{share:.1%}") for name, share in self.truth_shares]
        out.append(("observer label coverage", f"{self.label_coverage:.1%}"))
        return out

    def to_frame(self) -> pd.DataFrame:
        """The rows as a DataFrame with columns ``quantity`` and ``value``."""
        return pd.DataFrame(self.rows(), columns=["quantity", "value"])


def summarise(trajectories: Trajectories) -> SimSummary:
    """Summarise a simulated set: durations, outcomes, truth shares, label coverage.

    Parameters
    ----------
    trajectories : Trajectories
        Runs with truth (e.g. from :func:`simulate`).

    Returns
    -------
    SimSummary

    Raises
    ------
    InputError
        If the set is empty or a run has no truth.
    """
    if len(trajectories) == 0:
        raise InputError("cannot summarise an empty set of trajectories; simulate some runs")
    if not trajectories.has_truth:
        missing = [r.id for r in trajectories if r.truth is None]
        raise InputError(
            f"summarise needs the truth of every run; trajectories {missing[:5]} have none"
        )
    durations = np.array([r.duration for r in trajectories])
    truth = np.concatenate([np.asarray(r.truth) for r in trajectories])
    labels = np.concatenate([r.labels for r in trajectories])
    outcomes = dict.fromkeys(OUTCOMES, 0)
    for run in trajectories:
        assert run.truth is not None
        last = str(run.truth[-1])
        outcomes[last if last in ("collision", "stuck") else "success"] += 1
    names = list(trajectories.label_set.names)
    extra = sorted(set(truth.tolist()) - set(names))
    shares = tuple((n, float(np.mean(truth == n))) for n in [*names, *extra])
    return SimSummary(
        runs=len(trajectories),
        samples=int(truth.shape[0]),
        duration_min=float(durations.min()),
        duration_median=float(np.median(durations)),
        duration_max=float(durations.max()),
        outcomes=tuple(outcomes.items()),
        truth_shares=shares,
        label_coverage=float(np.mean(labels != NOMARK)),
    )
