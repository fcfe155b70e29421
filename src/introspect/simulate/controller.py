"""The robot's reactive navigator, a gap-based method in the spirit of the Nearness Diagram.

What lives here: the :class:`ControllerConfig` value, the pure scan kernels
(:func:`find_valleys`, :func:`path_clear`, :func:`repulsion`) and :class:`Controller`,
whose internal mode is the ground truth of the simulated data (:data:`MODES`).

Each control step the navigator reads the laser scan (merged with its own memory of dead
ends) and the odometry pose, and decides a motion direction, a speed and a turn rate:

1. If the straight corridor to the goal (robot-wide, up to ``look_ahead`` m) is free, it
   heads for the goal.
2. Otherwise it finds the *valleys* of the scan — maximal runs of beams longer than the
   free range — keeps those whose opening is wider than the robot plus a margin, and
   picks the one angularly nearest to the goal (with some hysteresis); inside it, the
   direction nearest to the goal that clears the valley's edges.
3. Obstacles closer than the safety distance push the direction away (ND's low-safety
   cases), and the speed falls with the free distance ahead.

The modes are its own decisions, not a script:

``starting``
    the first seconds: accelerating and turning to the first chosen direction.
``progress``
    moving along, close to the goal direction, unhindered.
``obstacle_avoidance``
    still progressing but the chosen direction deviates from the goal's, or obstacles
    within the safety distance bend it or slow it.
``hesitation``
    no navigable valley, or the chosen valley keeps switching: the robot creeps and
    dithers between candidate directions until one stays good.
``search``
    a dead end: after hesitating, the scan is closed all round ahead. The robot marks
    the spot in its memory (a virtual obstacle it will see from then on), turns back,
    leaves the spot and then resumes going for the goal by another route.
``finishing``
    within ``finish_distance`` of the goal with a free corridor to it: slowing to stop.
``stuck``
    the controller gives up (a failure): no progress towards the goal for
    ``stuck_time`` s since the start or the last search, more than ``max_dead_ends``
    dead ends, or more than ``timeout`` s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..errors import ConfigError
from ..scan import _free_runs
from .world import cast_rays

__all__ = [
    "MODES",
    "Controller",
    "ControllerConfig",
    "find_valleys",
    "free_distance",
    "path_clear",
    "repulsion",
]

FloatArray = npt.NDArray[np.float64]

MODES: tuple[str, ...] = (
    "starting",
    "progress",
    "obstacle_avoidance",
    "hesitation",
    "search",
    "finishing",
    "stuck",
)
"""The controller's internal modes (``collision`` is decided by the world, not here)."""


@dataclass(frozen=True)
class ControllerConfig:
    """Settings of the gap-based navigator.

    Parameters
    ----------
    free_range : float
        A beam longer than this (m) is free; valleys are runs of free beams.
    free_levels : tuple of float
        If no valley is navigable at ``free_range``, the navigator looks again with the
        free range scaled by each of these in turn (ND's nearness in tight spaces).
    passage_margin : float
        A valley is navigable if its opening exceeds the robot's diameter plus this (m).
    look_ahead : float
        Length (m) of the corridor to the goal that must be free to head straight for it.
    safety : float
        Obstacles closer than ``radius + safety`` (m) push the direction away.
    slow_range : float
        Free distance (m) beyond the body at which the robot reaches full speed.
    avoid_angle : float
        Deviation (rad) from the goal bearing above which the robot is avoiding.
    start_min, start_max : float
        Bounds (s) of the starting phase; it ends once the robot is aligned and moving.
    finish_distance : float
        Distance (m) to the goal at which finishing begins.
    goal_tolerance : float
        The run succeeds within this distance (m) of the goal.
    hesitation_speed : float
        Speed cap (m/s) while hesitating.
    dither_period : float
        Mean time (s) the robot keeps one candidate direction while hesitating.
    switch_window : float
        Two valley switches within this time (s) start hesitation.
    stable_time : float
        Time (s) a valley must stay chosen and navigable to end hesitation.
    dead_end_time : float
        While hesitating, a scan that stays closed this long (s) makes a dead end.
    enclosure : float
        The scan is "closed" if the front, left and right minima are all below this (m).
    hesitation_max : float
        Hesitation longer than this (s) is treated as a dead end (marked with half the
        radius: the way may have been blocked by people).
    dead_end_radius : float
        Radius (m) of the virtual obstacle that marks a dead end in the robot's memory.
    memory_time : float
        The robot forgets a dead end after this long (s).
    detour_time : float
        After a search, for this long (s) the robot prefers valleys on the side it
        turned to, so it goes round the dead end instead of dithering between sides.
    search_turn : float
        Heading change (rad) the robot turns through before leaving a dead end.
    search_max : float
        Longest search (s) before going for the goal again.
    stuck_time : float
        Without getting 0.3 m closer to the goal for this long (s), the robot gives up.
    timeout : float
        The robot gives up after this long (s) in any case.
    max_dead_ends : int
        The robot gives up when it has met more dead ends than this.
    mode_hold : float
        A change between progress and obstacle avoidance must hold this long (s).
    min_speed_share : float
        Share of the top speed below which the robot does not creep while it can move.
    """

    free_range: float = 2.0
    free_levels: tuple[float, ...] = (1.0, 0.75, 0.55)
    passage_margin: float = 0.2
    look_ahead: float = 2.5
    safety: float = 0.35
    slow_range: float = 1.0
    avoid_angle: float = math.radians(25.0)
    start_min: float = 3.0
    start_max: float = 8.0
    finish_distance: float = 1.5
    goal_tolerance: float = 0.15
    hesitation_speed: float = 0.08
    dither_period: float = 1.0
    switch_window: float = 4.0
    stable_time: float = 1.5
    dead_end_time: float = 2.5
    enclosure: float = 1.6
    hesitation_max: float = 10.0
    dead_end_radius: float = 1.0
    memory_time: float = 120.0
    detour_time: float = 12.0
    search_turn: float = math.radians(110.0)
    search_max: float = 30.0
    stuck_time: float = 40.0
    timeout: float = 120.0
    max_dead_ends: int = 3
    mode_hold: float = 0.6
    min_speed_share: float = 0.25

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if name == "free_levels":
                if not (value and all(0 < v <= 1 for v in value)):
                    raise ConfigError(
                        f"controller.free_levels must be fractions in (0, 1]; got {value!r}"
                    )
            elif not (isinstance(value, float | int) and value > 0):
                raise ConfigError(f"controller.{name} must be a positive number; got {value!r}")
        if self.start_min > self.start_max:
            raise ConfigError(
                f"controller.start_min ({self.start_min}) must not exceed start_max "
                f"({self.start_max})"
            )


# --------------------------------------------------------------------------- kernels


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def find_valleys(
    ranges: FloatArray, angles: FloatArray, free_range: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """The valleys of one scan: maximal runs of beams longer than ``free_range``.

    Parameters
    ----------
    ranges : array of shape (n_beams,)
        Finite ranges (no return already replaced by the maximal range).
    angles : array of shape (n_beams,)
        Increasing beam angles in the robot frame.
    free_range : float

    Returns
    -------
    lo, hi : arrays of shape (n_valleys,)
        Angles of the first and last free beam.
    width : array of shape (n_valleys,)
        Opening between the two obstacle points bounding the valley, metres; ``inf``
        where the valley reaches the edge of the field of view.
    r_lo, r_hi : arrays of shape (n_valleys,)
        Ranges of the bounding obstacle points (``inf`` where unbounded).
    """
    starts, stops = _free_runs(ranges > free_range)
    n = ranges.shape[0]
    lo, hi = angles[starts], angles[stops]
    right = starts - 1
    left = stops + 1
    has_r, has_l = right >= 0, left < n
    ri, li = np.clip(right, 0, n - 1), np.clip(left, 0, n - 1)
    r_lo = np.where(has_r, ranges[ri], np.inf)
    r_hi = np.where(has_l, ranges[li], np.inf)
    p_r = np.stack((ranges[ri] * np.cos(angles[ri]), ranges[ri] * np.sin(angles[ri])), axis=1)
    p_l = np.stack((ranges[li] * np.cos(angles[li]), ranges[li] * np.sin(angles[li])), axis=1)
    width = np.where(has_r & has_l, np.hypot(*(p_l - p_r).T), np.inf)
    return lo, hi, width, r_lo, r_hi


def path_clear(
    ranges: FloatArray, angles: FloatArray, bearing: float, length: float, half_width: float
) -> bool:
    """Whether the corridor of ``half_width`` towards ``bearing`` is free for ``length`` m.

    The corridor starts at the robot; an obstacle point (a beam's end) blocks it if its
    projection on the corridor's axis lies in ``(0, length)`` and its distance to the
    axis is below ``half_width``. Bearings outside the field of view are never clear.
    """
    if bearing < angles[0] or bearing > angles[-1]:
        return False
    rel = angles - bearing
    lon = ranges * np.cos(rel)
    lat = np.abs(ranges * np.sin(rel))
    return not bool(np.any((lon > 0.0) & (lon < length) & (lat < half_width)))


def free_distance(
    ranges: FloatArray, angles: FloatArray, directions: FloatArray, half_width: float
) -> FloatArray:
    """How far a disc of radius ``half_width`` can move along each direction.

    Parameters
    ----------
    ranges, angles : arrays of shape (n_beams,)
        The scan (finite ranges) in the robot frame.
    directions : array of shape (n_dirs,)
        Directions of motion, robot frame.
    half_width : float

    Returns
    -------
    array of shape (n_dirs,)
        Distance until the disc first touches a beam's end point; ``inf`` if none is in
        its way. An end point at lateral offset ``l < half_width`` and longitudinal
        position ``s > 0`` stops the disc after ``s - sqrt(half_width² - l²)``.
    """
    px, py = ranges * np.cos(angles), ranges * np.sin(angles)
    ux, uy = np.cos(directions)[:, None], np.sin(directions)[:, None]
    lon = px[None, :] * ux + py[None, :] * uy
    lat = np.abs(px[None, :] * uy - py[None, :] * ux)
    block = (lat < half_width) & (lon > 0.0)
    reach = lon - np.sqrt(np.maximum(half_width**2 - lat**2, 0.0))
    out = np.where(block, np.maximum(reach, 0.0), np.inf).min(axis=1)
    return np.asarray(out, dtype=np.float64)


def repulsion(
    ranges: FloatArray, angles: FloatArray, radius: float, safety: float
) -> tuple[float, float]:
    """Push away from obstacles closer than ``radius + safety``.

    Returns
    -------
    direction : float
        Angle of the push (robot frame); meaningless when the strength is 0.
    strength : float
        In [0, 1]: 0 when nothing is within the safety distance, 1 at contact.
    """
    reach = radius + safety
    close = ranges < reach
    if not close.any():
        return 0.0, 0.0
    w = np.clip((reach - ranges[close]) / safety, 0.0, 1.0) ** 2
    px = -float(np.sum(w * np.cos(angles[close])))
    py = -float(np.sum(w * np.sin(angles[close])))
    return math.atan2(py, px), float(w.max())


# --------------------------------------------------------------------------- controller


@dataclass(frozen=True)
class Command:
    """One control decision: velocity in the robot frame, and the mode it was taken in."""

    vx: float
    vy: float
    omega: float
    mode: str
    done: bool = False


class Controller:
    """The navigator's state across one run.

    Parameters
    ----------
    config : ControllerConfig
    radius : float
        The robot's radius, metres.
    max_speed : float
        The base's top speed, m/s.
    max_range : float
        The laser's range, metres (no return reads as this).
    rng : numpy.random.Generator
        Draws the dithering periods; the run's own generator.
    """

    def __init__(
        self,
        config: ControllerConfig,
        radius: float,
        max_speed: float,
        max_range: float,
        rng: np.random.Generator,
    ) -> None:
        self.cfg = config
        self.radius = radius
        self.max_speed = max_speed
        self.max_range = max_range
        self.rng = rng
        self.mode = "starting"
        self.memory: list[tuple[float, float, float, float]] = []  # dead ends (x, y, r, t)
        self.dead_ends: list[tuple[float, float, float]] = []  # every one marked
        self._t0_mode = 0.0
        self._best = math.inf
        self._t_best = 0.0
        self._prev_dir: float | None = None  # absolute direction chosen last step
        self._switches: list[float] = []
        self._stable_since = 0.0
        self._closed_since: float | None = None
        self._pending: str | None = None
        self._pending_since = 0.0
        self._dither_dir = 0.0
        self._dither_until = 0.0
        self._dead_end = np.zeros(2)
        self._search_heading0 = 0.0
        self._search_phase = "turn"
        self._turn_sign = 1.0
        self._turned = 0.0
        self._last_heading = 0.0
        self._bias = 0.0
        self._bias_until = -math.inf
        self._now = 0.0

    # ---------------------------------------------------------------- helpers
    def _set_mode(self, mode: str, t: float) -> None:
        if mode != self.mode:
            self.mode = mode
            self._t0_mode = t
            self._pending = None

    def _merge_memory(
        self, t: float, pose: FloatArray, angles: FloatArray, r: FloatArray
    ) -> FloatArray:
        self.memory = [m for m in self.memory if t - m[3] < self.cfg.memory_time]
        if not self.memory:
            return r
        mem = np.array(self.memory)[:, :3]
        outside = np.hypot(mem[:, 0] - pose[0], mem[:, 1] - pose[1]) > mem[:, 2]
        if not outside.any():
            return r
        virtual = cast_rays(
            pose[:2], angles + pose[2], mem[outside], np.zeros((0, 4)), self.max_range
        )
        return np.minimum(r, np.where(np.isfinite(virtual), virtual, self.max_range))

    def _choose_valley(
        self, r: FloatArray, a: FloatArray, bearing: float, heading: float
    ) -> tuple[float | None, float, bool]:
        """Best navigable direction (robot frame) or None; its valley width; goal inside."""
        cfg = self.cfg
        for level in cfg.free_levels:
            lo, hi, width, r_lo, r_hi = find_valleys(r, a, level * cfg.free_range)
            ok = width >= 2 * self.radius + cfg.passage_margin
            if ok.any():
                break
        else:
            return None, 0.0, False
        clear = self.radius + cfg.passage_margin
        best: tuple[float, float, float, bool] | None = None  # cost, direction, width, inside
        for k in np.flatnonzero(ok):
            a_lo = lo[k] + (math.asin(min(1.0, clear / r_lo[k])) if np.isfinite(r_lo[k]) else 0)
            a_hi = hi[k] - (math.asin(min(1.0, clear / r_hi[k])) if np.isfinite(r_hi[k]) else 0)
            if a_lo > a_hi:
                a_lo = a_hi = 0.5 * (lo[k] + hi[k])
            direction = min(max(bearing, a_lo), a_hi)
            cost = abs(direction - bearing)
            if self._bias_until > self._now and (direction - bearing) * self._bias < -0.1:
                cost += 0.8  # after a dead end, keep to the side chosen to go round it
            if self._prev_dir is not None:
                jump = abs(_wrap(direction + heading - self._prev_dir))
                if jump > math.radians(40):
                    cost += 0.35
            if best is None or cost < best[0]:
                best = (cost, direction, float(width[k]), a_lo <= bearing <= a_hi)
        assert best is not None
        return best[1], best[2], best[3]

    # ---------------------------------------------------------------- main step
    def step(
        self,
        t: float,
        pose: FloatArray,
        speed: float,
        ranges: FloatArray,
        angles: FloatArray,
        goal: FloatArray,
    ) -> Command:
        """Decide the next command.

        Parameters
        ----------
        t : float
            Time since the start, seconds.
        pose : array of shape (3,)
            Odometry pose (x, y, heading) in the start frame.
        speed : float
            Current translational speed from odometry, m/s.
        ranges : array of shape (n_beams,)
            The laser scan; ``inf`` for no return.
        angles : array of shape (n_beams,)
            Beam angles in the robot frame.
        goal : array of shape (2,)
            The goal in the odometry frame.
        """
        cfg = self.cfg
        self._now = t
        heading = float(pose[2])
        r = np.where(np.isfinite(ranges), np.minimum(ranges, self.max_range), self.max_range)
        r = self._merge_memory(t, pose, angles, r)
        rel = goal - pose[:2]
        d_goal = float(np.hypot(*rel))
        bearing = _wrap(math.atan2(rel[1], rel[0]) - heading)

        # --- terminal decisions
        if d_goal < cfg.goal_tolerance:
            return Command(0.0, 0.0, 0.0, self.mode, done=True)
        if d_goal < self._best - 0.3:
            self._best, self._t_best = d_goal, t
        if (
            t - self._t_best > cfg.stuck_time
            or t > cfg.timeout
            or len(self.dead_ends) > cfg.max_dead_ends
        ):
            self._set_mode("stuck", t)
            return Command(0.0, 0.0, 0.0, "stuck", done=True)

        front = np.abs(angles) <= math.radians(15)
        left = angles > math.radians(15)
        right = angles < -math.radians(15)
        closed = bool(
            r[front].min() < cfg.enclosure
            and r[left].min() < cfg.enclosure
            and r[right].min() < cfg.enclosure
        )
        direct = path_clear(
            r, angles, bearing, min(d_goal, cfg.look_ahead), self.radius + cfg.passage_margin / 2
        )
        if direct:
            direction: float | None = bearing
        else:
            direction, _, _inside = self._choose_valley(r, angles, bearing, heading)

        # --- search: a dead end was found; turn back, leave, then go for the goal again
        if self.mode == "search":
            return self._search(t, pose, r, angles, heading, direction, bearing)

        # --- valley switches
        if (
            direction is not None
            and self._prev_dir is not None
            and abs(_wrap(direction + heading - self._prev_dir)) > math.radians(50)
        ):
            self._switches.append(t)
        self._switches = [s for s in self._switches if t - s < cfg.switch_window]

        # --- hesitation: enter, dither, leave or escalate to search
        if self.mode != "starting" or t > cfg.start_min:
            if self.mode != "hesitation" and (
                (direction is None and not direct) or len(self._switches) >= 2
            ):
                self._set_mode("hesitation", t)
                self._stable_since = t
                self._dither_until = t
                self._closed_since = None
            if self.mode == "hesitation":
                if closed:
                    self._closed_since = t if self._closed_since is None else self._closed_since
                else:
                    self._closed_since = None
                closed_for = 0.0 if self._closed_since is None else t - self._closed_since
                dead_end = closed_for > cfg.dead_end_time
                if dead_end or t - self._t0_mode > cfg.hesitation_max:
                    # a closed scan is a dead end; endless hesitation is treated as one,
                    # marked smaller since the way may have been blocked by people
                    size = cfg.dead_end_radius if dead_end else 0.5 * cfg.dead_end_radius
                    self._enter_search(t, pose, r, angles, size)
                    return self._search(t, pose, r, angles, heading, None, bearing)
                steady = (
                    direction is not None
                    and self._prev_dir is not None
                    and abs(_wrap(direction + heading - self._prev_dir)) < math.radians(25)
                    and not self._switches[-1:]
                )
                if not steady:
                    self._stable_since = t
                if t - self._stable_since >= cfg.stable_time:
                    self._set_mode("obstacle_avoidance", t)
                    self._switches.clear()
                else:
                    return self._hesitate(t, r, angles, direction, bearing, heading)

        if direction is None:  # blocked while starting: turn towards the goal on the spot
            self._prev_dir = heading + bearing
            return Command(0.0, 0.0, float(np.clip(1.5 * bearing, -1.0, 1.0)), self.mode)

        self._prev_dir = heading + direction
        vx, vy, omega, slowed, strength, final = self._drive(r, angles, direction)
        if vx == 0.0 and vy == 0.0 and self.mode in ("progress", "obstacle_avoidance"):
            # the body cannot move along any nearby direction: hesitate
            self._set_mode("hesitation", t)
            self._stable_since = t
            self._dither_until = t
            self._closed_since = None
            return self._hesitate(t, r, angles, direction, bearing, heading)

        if d_goal < cfg.finish_distance and (direct or self.mode == "finishing"):
            cap = max(0.06, self.max_speed * d_goal / cfg.finish_distance)
            scale = min(1.0, cap / max(math.hypot(vx, vy), 1e-9))
            vx, vy = vx * scale, vy * scale
            omega = float(np.clip(1.5 * bearing, -1.0, 1.0)) if abs(bearing) < 1.4 else omega
            self._set_mode("finishing", t)
            return Command(vx, vy, omega, "finishing")

        if self.mode == "starting":
            aligned = abs(final) < math.radians(20)
            moving = speed > 0.75 * self.max_speed
            if t < cfg.start_min or (t < cfg.start_max and not (aligned and moving)):
                return Command(vx, vy, omega, "starting")
            self._set_mode("progress", t)

        avoiding = abs(_wrap(final - bearing)) > cfg.avoid_angle or strength > 0.25 or slowed < 0.7
        wanted = "obstacle_avoidance" if avoiding else "progress"
        if wanted != self.mode:
            if self._pending != wanted:
                self._pending, self._pending_since = wanted, t
            elif t - self._pending_since >= cfg.mode_hold:
                self._set_mode(wanted, t)
        else:
            self._pending = None
        return Command(vx, vy, omega, self.mode)

    def _drive(
        self, r: FloatArray, angles: FloatArray, direction: float
    ) -> tuple[float, float, float, float, float, float]:
        """Velocity towards ``direction`` with repulsion and obstacle-dependent speed."""
        cfg = self.cfg
        push_dir, strength = repulsion(r, angles, self.radius, cfg.safety)
        vx, vy = math.cos(direction), math.sin(direction)
        if strength > 0:
            vx += 1.5 * strength * math.cos(push_dir)
            vy += 1.5 * strength * math.sin(push_dir)
        # move within the seen half: obstacles behind the laser's field are unknown
        reach = max(float(angles[-1]) - math.radians(40), 0.2)
        final = float(np.clip(math.atan2(vy, vx), -reach, reach))
        body = self.radius + 0.03
        free = float(free_distance(r, angles, np.array([final]), body)[0])
        if free < 0.1:
            # blocked along the wanted direction: slide along the most open nearby one
            cand = np.linspace(angles[0], angles[-1], 37)
            room = free_distance(r, angles, cand, body)
            usable = room >= 0.3
            if usable.any():
                final = float(cand[usable][np.argmin(np.abs(cand[usable] - final))])
                free = float(room[usable][np.argmin(np.abs(cand[usable] - final))])
        slowed = float(np.clip((free - 0.05) / cfg.slow_range, 0.0, 1.0))
        near = float(np.clip((float(r.min()) - self.radius) / 0.4, 0.5, 1.0))
        turn = float(np.clip(1.3 * math.cos(final), 0.4, 1.0))
        speed = self.max_speed * max(slowed * near * turn, cfg.min_speed_share)
        if free < 0.08:
            speed = 0.0  # stop: the body would touch something along the way
        omega = float(np.clip(1.8 * final, -1.2, 1.2))
        return (
            speed * math.cos(final),
            speed * math.sin(final),
            omega,
            slowed * near,
            strength,
            final,
        )

    def _hesitate(
        self,
        t: float,
        r: FloatArray,
        angles: FloatArray,
        direction: float | None,
        bearing: float,
        heading: float,
    ) -> Command:
        """Creep and dither between candidate directions."""
        cfg = self.cfg
        if t >= self._dither_until:
            base = direction if direction is not None else float(np.clip(bearing, -1.2, 1.2))
            side = 1.0 if self.rng.random() < 0.5 else -1.0
            self._dither_dir = float(
                np.clip(base + side * self.rng.uniform(0.3, 0.8), angles[0], angles[-1])
            )
            self._dither_until = t + cfg.dither_period * float(self.rng.uniform(0.6, 1.4))
            self._dither_dir += heading  # kept absolute
        target = _wrap(self._dither_dir - heading)
        vx, vy, _, _, _, _final = self._drive(r, angles, target)
        speed = math.hypot(vx, vy)
        scale = min(1.0, cfg.hesitation_speed / max(speed, 1e-9))
        self._prev_dir = heading + (direction if direction is not None else target)
        return Command(
            vx * scale, vy * scale, float(np.clip(1.5 * target, -0.8, 0.8)), "hesitation"
        )

    def _enter_search(
        self, t: float, pose: FloatArray, r: FloatArray, angles: FloatArray, size: float
    ) -> None:
        heading = float(pose[2])
        spot = pose[:2] + 0.4 * np.array([math.cos(heading), math.sin(heading)])
        self.memory.append((float(spot[0]), float(spot[1]), size, t))
        self.dead_ends.append((float(spot[0]), float(spot[1]), size))
        self._dead_end = spot
        self._search_phase = "turn"
        left = float(r[angles > 0].mean())
        right = float(r[angles < 0].mean())
        self._turn_sign = 1.0 if left >= right else -1.0
        self._turned = 0.0
        self._last_heading = heading
        self._set_mode("search", t)
        self._switches.clear()
        self._prev_dir = None

    def _search(
        self,
        t: float,
        pose: FloatArray,
        r: FloatArray,
        angles: FloatArray,
        heading: float,
        direction: float | None,
        bearing: float,
    ) -> Command:
        cfg = self.cfg
        self._turned += abs(_wrap(heading - self._last_heading))
        self._last_heading = heading
        away = float(np.hypot(*(pose[:2] - self._dead_end)))
        if self._search_phase == "turn":
            front = np.abs(angles) <= math.radians(20)
            if self._turned >= cfg.search_turn and r[front].min() > 2 * self.radius + 0.3:
                self._search_phase = "leave"
            else:
                return Command(0.0, 0.0, 0.9 * self._turn_sign, "search")
        if away > cfg.dead_end_radius + 0.6 or t - self._t0_mode > cfg.search_max:
            self._set_mode("obstacle_avoidance", t)
            self._best, self._t_best = math.inf, t  # a new route: progress counts afresh
            self._bias, self._bias_until = self._turn_sign, t + cfg.detour_time
            self._prev_dir = None
            if direction is None:
                direction = float(np.clip(bearing, angles[0], angles[-1]))
            vx, vy, omega, *_ = self._drive(r, angles, direction)
            self._prev_dir = heading + direction
            return Command(vx, vy, omega, self.mode)
        # leave: the most open navigable valley, preferring to keep the current heading
        for level in cfg.free_levels:
            lo, hi, width, _, _ = find_valleys(r, angles, level * cfg.free_range)
            ok = width >= 2 * self.radius + cfg.passage_margin
            if ok.any():
                break
        if ok.any():
            mid = 0.5 * (lo + hi)
            k = int(np.argmin(np.where(ok, np.abs(mid), np.inf)))
            target = float(mid[k])
        else:
            target = float(angles[int(np.argmax(r))])
        vx, vy, omega, *_ = self._drive(r, angles, target)
        return Command(vx, vy, omega, "search")
