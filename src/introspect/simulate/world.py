"""The simulated lab floor: static obstacles, walking people, ray casting and contact tests.

What lives here: the :class:`WorldConfig` value, the :class:`World` value (one run's
layout), :func:`generate_world` (a random layout from a ``numpy.random.Generator``), the
people's motion (:class:`Crowd`), and the pure geometric kernels :func:`cast_rays`
(vectorised ray casting against discs and segments) and :func:`clearance`.

The floor is an open area between two long walls (desks and walls bounding the area,
as in the paper's Fig. 9). The robot starts near x = 0 and its goal lies about 10 m
further along +x. Obstacles are discs (bins, chairs, pillars) and rectangles (boxes,
tables) drawn as four segments; their number varies from sparse to highly cluttered
between runs. Some layouts put a U-shaped group of boxes (a concave trap, open towards
the robot) across the direct route; people walk across the area along lanes kept clear
of furniture and give way to the robot. The failure hazards (see
:mod:`introspect.simulate.runner`) add a hurried walker who follows the robot from
behind without looking, or a barrier of boxes that closes the whole area.

Nothing here knows about the controller, the observer or the recorded variables.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from ..errors import ConfigError

__all__ = ["Crowd", "World", "WorldConfig", "cast_rays", "clearance", "generate_world"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class WorldConfig:
    """Settings of the random layouts.

    Parameters
    ----------
    goal_distance : (float, float)
        Range of the straight-line start–goal distance in metres (paper: ~10 m).
    goal_lateral : float
        The goal's lateral offset from the start is uniform in ±this, metres.
    half_width : float
        Half the distance between the two bounding walls, metres.
    clutter : (float, float)
        Range of the per-run clutter level in [0, 1] (0 sparse, 1 highly cluttered).
    n_obstacles : (int, int)
        Number of free-standing obstacles at clutter 0 and at clutter 1.
    route_spread : float
        Standard deviation in metres of the obstacles' lateral position around the
        direct route (furniture concentrates where the robot must pass).
    disc_radius : (float, float)
        Range of the radius of disc obstacles, metres.
    box_size : (float, float)
        Range of the side of rectangular obstacles, metres.
    box_share : float
        Share of obstacles that are rectangles rather than discs.
    trap_probability : float
        Probability that a layout has a U-shaped trap across the direct route.
    trap_width : (float, float)
        Range of the trap's inner width, metres.
    trap_depth : (float, float)
        Range of the trap's inner depth, metres.
    people : (int, int)
        Range of the number of walking people (inclusive).
    people_speed : (float, float)
        Range of the walking speed, m/s.
    people_radius : float
        Radius of a person's disc, metres.
    walker_speed : float
        Speed of the hurried walker of a collision hazard, m/s.
    walker_delay : (float, float)
        Range of the time (s) at which the hurried walker sets off from the start.
    barrier_gap : (float, float)
        Range of the gaps between the boxes of a stuck hazard's barrier, metres (kept
        narrower than the robot).
    """

    goal_distance: tuple[float, float] = (9.0, 11.0)
    goal_lateral: float = 1.0
    half_width: float = 4.0
    clutter: tuple[float, float] = (0.0, 1.0)
    n_obstacles: tuple[int, int] = (3, 18)
    route_spread: float = 1.8
    disc_radius: tuple[float, float] = (0.15, 0.4)
    box_size: tuple[float, float] = (0.3, 1.0)
    box_share: float = 0.4
    trap_probability: float = 0.35
    trap_width: tuple[float, float] = (1.4, 2.0)
    trap_depth: tuple[float, float] = (1.6, 2.4)
    people: tuple[int, int] = (0, 3)
    people_speed: tuple[float, float] = (0.7, 1.3)
    people_radius: float = 0.25
    walker_speed: float = 1.3
    walker_delay: tuple[float, float] = (3.0, 20.0)
    barrier_gap: tuple[float, float] = (0.25, 0.5)

    def __post_init__(self) -> None:
        for name in (
            "goal_distance",
            "clutter",
            "disc_radius",
            "box_size",
            "trap_width",
            "trap_depth",
            "people_speed",
            "walker_delay",
            "barrier_gap",
        ):
            lo, hi = getattr(self, name)
            if not (0 <= lo <= hi):
                raise ConfigError(
                    f"world.{name} must be (low, high) with 0 <= low <= high; got {(lo, hi)}"
                )
        if self.goal_distance[0] < 3.0:
            raise ConfigError(
                f"world.goal_distance must start at 3 m or more; got {self.goal_distance}"
            )
        if self.clutter[1] > 1.0:
            raise ConfigError(f"world.clutter must lie in [0, 1]; got {self.clutter}")
        lo_n, hi_n = self.n_obstacles
        if not (0 <= lo_n <= hi_n):
            raise ConfigError(
                f"world.n_obstacles must be (low, high), 0 <= low <= high; got {self.n_obstacles}"
            )
        lo_p, hi_p = self.people
        if not (0 <= lo_p <= hi_p):
            raise ConfigError(
                f"world.people must be (low, high), 0 <= low <= high; got {self.people}"
            )
        for name in ("trap_probability", "box_share"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ConfigError(f"world.{name} must be a probability in [0, 1]; got {p}")
        if self.half_width < 2.0:
            raise ConfigError(f"world.half_width must be at least 2 m; got {self.half_width}")


@dataclass(frozen=True, eq=False)
class World:
    """One run's static layout and people, in the world frame (metres).

    Attributes
    ----------
    start : array of shape (2,)
    start_heading : float
        The robot's initial heading, radians.
    goal : array of shape (2,)
    discs : array of shape (n_discs, 3)
        Static disc obstacles ``(cx, cy, r)``.
    segments : array of shape (n_segments, 4)
        Static segments ``(x0, y0, x1, y1)``: walls and the sides of rectangles.
    boxes : array of shape (n_boxes, 4, 2)
        Corners of the rectangles (for drawing; their sides are in ``segments``).
    clutter : float
        The run's clutter level in [0, 1].
    trap : bool
        Whether the layout has a U-shaped trap across the route.
    hazard : str
        ``"none"``, ``"walker"`` (collision hazard) or ``"barrier"`` (stuck hazard).
    lanes : array of shape (n_people, 4)
        Each person's lane ``(x0, y0, x1, y1)``; people walk it back and forth.
    people_speed : array of shape (n_people,)
    people_phase : array of shape (n_people,)
        Initial position along the lane as a share of its length.
    walker_delay : float
        When the hurried walker sets off (``inf`` if there is none), seconds.
    """

    start: FloatArray
    start_heading: float
    goal: FloatArray
    discs: FloatArray
    segments: FloatArray
    boxes: FloatArray
    clutter: float
    trap: bool
    hazard: str
    lanes: FloatArray
    people_speed: FloatArray
    people_phase: FloatArray
    walker_delay: float = math.inf
    bounds: tuple[float, float, float, float] = field(default=(0.0, 0.0, 0.0, 0.0))


# --------------------------------------------------------------------------- kernels


def cast_rays(
    origin: FloatArray,
    angles: FloatArray,
    discs: FloatArray,
    segments: FloatArray,
    max_range: float,
) -> FloatArray:
    """Distance along each ray to the first disc or segment, ``inf`` if none within range.

    Parameters
    ----------
    origin : array of shape (2,)
    angles : array of shape (n_rays,)
        Absolute ray directions, radians.
    discs : array of shape (n_discs, 3)
        ``(cx, cy, r)``. A ray starting inside a disc hits its boundary on the way out.
    segments : array of shape (n_segments, 4)
        ``(x0, y0, x1, y1)``.
    max_range : float

    Returns
    -------
    array of shape (n_rays,)
        Hit distances ``<= max_range``, ``inf`` where nothing is hit.

    Notes
    -----
    Disc: solve ``|o + t d - c|² = r²`` for the smallest ``t >= 0``. Segment
    ``p + s e`` (``0 <= s <= 1``): ``t = ((p - o) × e) / (d × e)`` and
    ``s = ((p - o) × d) / (d × e)``, with ``×`` the 2-D cross product.
    """
    d = np.stack((np.cos(angles), np.sin(angles)), axis=1)  # (n, 2)
    best = np.full(angles.shape[0], np.inf)
    if discs.shape[0]:
        oc = origin[None, :] - discs[:, :2]  # (m, 2)
        b = d @ oc.T  # (n, m)
        c = np.einsum("ij,ij->i", oc, oc) - discs[:, 2] ** 2  # (m,)
        disc = b * b - c[None, :]
        hit = disc >= 0.0
        root = np.sqrt(np.where(hit, disc, 0.0))
        t1 = -b - root
        t = np.where(t1 >= 0.0, t1, -b + root)
        t = np.where(hit & (t >= 0.0), t, np.inf)
        best = np.minimum(best, t.min(axis=1))
    if segments.shape[0]:
        p = segments[:, :2]
        e = segments[:, 2:] - p  # (k, 2)
        po = p - origin[None, :]  # (k, 2)
        denom = d[:, 0:1] * e[None, :, 1] - d[:, 1:2] * e[None, :, 0]  # (n, k)
        num_t = po[:, 0] * e[:, 1] - po[:, 1] * e[:, 0]  # (k,)
        num_s = po[None, :, 0] * d[:, 1:2] - po[None, :, 1] * d[:, 0:1]  # (n, k)
        ok = np.abs(denom) > 1e-12
        safe = np.where(ok, denom, 1.0)
        t = num_t[None, :] / safe
        s = num_s / safe
        t = np.where(ok & (t >= 0.0) & (s >= 0.0) & (s <= 1.0), t, np.inf)
        best = np.minimum(best, t.min(axis=1))
    return np.where(best <= max_range, best, np.inf)


def clearance(point: FloatArray, discs: FloatArray, segments: FloatArray) -> float:
    """Distance from ``point`` (shape (2,)) to the nearest disc boundary or segment.

    Negative inside a disc. ``inf`` if there are no discs and no segments.
    """
    best = math.inf
    if discs.shape[0]:
        best = float(np.min(np.hypot(*(discs[:, :2] - point).T) - discs[:, 2]))
    if segments.shape[0]:
        p = segments[:, :2]
        e = segments[:, 2:] - p
        ee = np.maximum(np.einsum("ij,ij->i", e, e), 1e-18)
        s = np.clip(np.einsum("ij,ij->i", point - p, e) / ee, 0.0, 1.0)
        q = p + s[:, None] * e
        best = min(best, float(np.min(np.hypot(*(q - point).T))))
    return best


# --------------------------------------------------------------------------- layouts


def _box(centre: FloatArray, w: float, h: float, angle: float) -> FloatArray:
    """Corners (4, 2) of a w × h rectangle centred at ``centre``, rotated by ``angle``."""
    half = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2.0
    c, s = math.cos(angle), math.sin(angle)
    return np.asarray(half @ np.array([[c, s], [-s, c]]) + centre, dtype=np.float64)


def _box_segments(corners: FloatArray) -> FloatArray:
    return np.concatenate((corners, np.roll(corners, -1, axis=0)), axis=1)


def _segment_distance(points: FloatArray, seg: FloatArray) -> FloatArray:
    """Distance from each point (n, 2) to one segment (4,)."""
    p, e = seg[:2], seg[2:] - seg[:2]
    s = np.clip(((points - p) @ e) / max(float(e @ e), 1e-18), 0.0, 1.0)
    return np.asarray(np.hypot(*(p + s[:, None] * e - points).T), dtype=np.float64)


def generate_world(
    rng: np.random.Generator,
    config: WorldConfig,
    *,
    hazard: str = "none",
    robot_radius: float = 0.3,
) -> World:
    """Draw one run's layout.

    Parameters
    ----------
    rng : numpy.random.Generator
        The run's generator; the layout depends on nothing else.
    config : WorldConfig
    hazard : {"none", "walker", "barrier"}
        ``"walker"`` adds a hurried walker who sets off from the start after
        ``config.walker_delay`` and follows the robot's path without looking;
        ``"barrier"`` closes the area with a row of boxes whose gaps are narrower than
        the robot, so the goal cannot be reached.
    robot_radius : float
        Kept free of obstacles around the start and the goal.

    Returns
    -------
    World
    """
    if hazard not in ("none", "walker", "barrier"):
        raise ConfigError(f"hazard must be 'none', 'walker' or 'barrier'; got {hazard!r}")
    cfg = config
    length = float(rng.uniform(*cfg.goal_distance))
    lateral = float(rng.uniform(-cfg.goal_lateral, cfg.goal_lateral))
    start = np.zeros(2)
    goal = np.array([math.sqrt(max(length**2 - lateral**2, 1.0)), lateral])
    heading_to_goal = math.atan2(goal[1], goal[0])
    start_heading = heading_to_goal + float(rng.uniform(-1.0, 1.0)) * math.radians(100.0)
    w = cfg.half_width
    x_lo, x_hi = -1.5, float(goal[0]) + 1.5
    route_dir = (goal - start) / np.linalg.norm(goal - start)
    route_normal = np.array([-route_dir[1], route_dir[0]])

    segments: list[FloatArray] = [
        np.array([x_lo, -w, x_hi, -w]),
        np.array([x_lo, w, x_hi, w]),
        np.array([x_lo, -w, x_lo, w]),
        np.array([x_hi, -w, x_hi, w]),
    ]
    boxes: list[FloatArray] = []
    discs: list[tuple[float, float, float]] = []
    keep_out: list[tuple[float, float, float]] = [  # (x, y, radius) kept free
        (0.0, 0.0, 1.5 + robot_radius),
        (float(goal[0]), float(goal[1]), 0.9 + robot_radius),
    ]

    # the parts draw from rng in this order, which every simulated run depends on
    clutter = float(rng.uniform(*cfg.clutter))
    trap = bool(rng.random() < cfg.trap_probability) and hazard != "barrier"
    if trap:
        _add_trap(rng, cfg, length, start, route_dir, route_normal, boxes, keep_out)
    if hazard == "barrier":
        _add_barrier(rng, cfg, length, w, boxes, keep_out)
    lanes_arr = _people_lanes(rng, cfg, length, w, trap, hazard == "barrier", keep_out)
    n_lanes = int(lanes_arr.shape[0])
    people_speed = rng.uniform(*cfg.people_speed, size=n_lanes)
    people_phase = rng.uniform(0.0, 2.0, size=n_lanes)
    n_obs = round(cfg.n_obstacles[0] + clutter * (cfg.n_obstacles[1] - cfg.n_obstacles[0]))
    _add_obstacles(
        rng, cfg, n_obs, length, start, route_dir, route_normal, (x_lo, x_hi, w), lanes_arr,
        keep_out, boxes, discs,
    )  # fmt: skip

    for corners in boxes:
        segments.extend(_box_segments(corners))
    return World(
        start=start,
        start_heading=start_heading,
        goal=goal,
        discs=np.array(discs, dtype=np.float64).reshape(-1, 3),
        segments=np.array(segments, dtype=np.float64).reshape(-1, 4),
        boxes=np.array(boxes, dtype=np.float64).reshape(-1, 4, 2),
        clutter=clutter,
        trap=trap,
        hazard=hazard,
        lanes=lanes_arr,
        people_speed=people_speed,
        people_phase=people_phase,
        walker_delay=float(rng.uniform(*cfg.walker_delay)) if hazard == "walker" else math.inf,
        bounds=(x_lo, -w, x_hi, w),
    )


def _add_trap(
    rng: np.random.Generator,
    cfg: WorldConfig,
    length: float,
    start: FloatArray,
    route_dir: FloatArray,
    route_normal: FloatArray,
    boxes: list[FloatArray],
    keep_out: list[tuple[float, float, float]],
) -> None:
    """A U-shaped trap across the direct route, open towards the robot (three boxes)."""
    along = float(rng.uniform(3.5, length - 3.0))
    inner_w = float(rng.uniform(*cfg.trap_width))
    depth = float(rng.uniform(*cfg.trap_depth))
    offset = float(rng.normal(0.0, 0.15))
    thick = 0.2
    centre = start + along * route_dir + offset * route_normal  # middle of the mouth
    ang = math.atan2(route_dir[1], route_dir[0])
    back_c = centre + (depth + thick / 2) * route_dir
    side = (inner_w + thick) / 2 * route_normal
    boxes.extend(
        [
            _box(back_c, thick, inner_w + 2 * thick, ang),
            _box(centre + depth / 2 * route_dir + side, depth + thick, thick, ang),
            _box(centre + depth / 2 * route_dir - side, depth + thick, thick, ang),
        ]
    )
    mid = centre + depth / 2 * route_dir
    keep_out.append((float(mid[0]), float(mid[1]), max(inner_w, depth) / 2 + 1.0))


def _add_barrier(
    rng: np.random.Generator,
    cfg: WorldConfig,
    length: float,
    w: float,
    boxes: list[FloatArray],
    keep_out: list[tuple[float, float, float]],
) -> None:
    """The stuck hazard: a row of boxes from wall to wall, gaps narrower than the robot."""
    bx = float(rng.uniform(0.45, 0.65)) * length
    y = -w
    while y < w:
        gap = float(rng.uniform(*cfg.barrier_gap))
        side = float(rng.uniform(0.5, 1.1))
        y0, y1 = y + gap, min(y + gap + side, w)
        if y1 - y0 > 0.1:
            boxes.append(_box(np.array([bx, (y0 + y1) / 2]), 0.4, y1 - y0, 0.0))
        y = y1
    keep_out.append((bx, 0.0, 0.8))


def _people_lanes(
    rng: np.random.Generator,
    cfg: WorldConfig,
    length: float,
    w: float,
    trap: bool,
    barrier: bool,
    keep_out: list[tuple[float, float, float]],
) -> FloatArray:
    """People's lanes across the area, (n, 4) segments, kept clear of the trap and barrier."""
    n_people = int(rng.integers(cfg.people[0], cfg.people[1] + 1))
    lanes = []
    for _ in range(n_people):
        for _attempt in range(20):
            lx = float(rng.uniform(1.5, length - 1.0))
            tilt = float(rng.uniform(-1.5, 1.5))
            lane = np.array([lx - tilt, -w - 0.6, lx + tilt, w + 0.6])
            if trap:
                pts = np.array([[k[0], k[1]] for k in keep_out[2:3]])
                if _segment_distance(pts, lane)[0] < keep_out[2][2] - 0.3:
                    continue
            if barrier and abs(lx - keep_out[-1][0]) < 1.2 + abs(tilt):
                continue
            lanes.append(lane)
            break
    return np.array(lanes, dtype=np.float64).reshape(-1, 4)


def _add_obstacles(
    rng: np.random.Generator,
    cfg: WorldConfig,
    n_obs: int,
    length: float,
    start: FloatArray,
    route_dir: FloatArray,
    route_normal: FloatArray,
    area: tuple[float, float, float],
    lanes: FloatArray,
    keep_out: list[tuple[float, float, float]],
    boxes: list[FloatArray],
    discs: list[tuple[float, float, float]],
) -> None:
    """Free-standing boxes and discs near the route, clear of the kept-free places and lanes.

    ``area`` is ``(x_lo, x_hi, half_width)``; at most ``50 (n_obs + 1)`` draws are tried.
    """
    x_lo, x_hi, w = area
    placed = 0
    tries = 0
    while placed < n_obs and tries < 50 * (n_obs + 1):
        tries += 1
        s_along = float(rng.uniform(1.0, length - 0.6))
        s_lat = float(rng.normal(0.0, cfg.route_spread))
        p = start + s_along * route_dir + s_lat * route_normal
        if not (x_lo + 0.5 < p[0] < x_hi - 0.5 and -w + 0.4 < p[1] < w - 0.4):
            continue
        is_box = bool(rng.random() < cfg.box_share)
        if is_box:
            bw, bh = rng.uniform(*cfg.box_size, size=2)
            size = 0.5 * math.hypot(bw, bh)
        else:
            size = float(rng.uniform(*cfg.disc_radius))
        if any(math.hypot(p[0] - kx, p[1] - ky) < kr + size for kx, ky, kr in keep_out):
            continue
        if (
            lanes.shape[0]
            and min(float(_segment_distance(p[None, :], lane)[0]) for lane in lanes) < size + 0.6
        ):
            continue
        if is_box:
            boxes.append(_box(p, float(bw), float(bh), float(rng.uniform(0, math.pi))))
        else:
            discs.append((float(p[0]), float(p[1]), size))
        placed += 1


# --------------------------------------------------------------------------- people


class Crowd:
    """The people of one run: lane walkers who give way, and the hurried walker.

    Parameters
    ----------
    world : World
    radius : float
        A person's radius, metres.
    walker_speed : float
        The hurried walker's speed, m/s.

    Notes
    -----
    A lane walker goes back and forth along its lane at its own speed. When the robot is
    less than 2 m ahead and near the lane, the walker steps aside (up to ``radius +
    robot_radius + 0.5`` m off the lane, at 0.7 m/s, away from the robot) and comes back
    once past; it waits while the robot is right in front of it. The hurried walker
    appears at the start at ``world.walker_delay`` and follows the robot's true path
    (its breadcrumbs) without giving way; it is behind the robot, outside the laser's
    field of view.
    """

    def __init__(self, world: World, radius: float, walker_speed: float) -> None:
        self.world = world
        self.radius = radius
        self.walker_speed = walker_speed
        lanes = world.lanes
        self._p0 = lanes[:, :2]
        self._e = lanes[:, 2:] - lanes[:, :2]
        self._len = np.hypot(self._e[:, 0], self._e[:, 1])
        self._s = world.people_phase * self._len  # arc position along the back-and-forth loop
        self.walker: FloatArray | None = None
        self._crumb = 0
        self._offset = np.zeros(self._len.shape[0])
        self._side = np.zeros(self._len.shape[0])
        self.positions = self._lane_positions()

    def _lane_positions(self) -> FloatArray:
        length = np.maximum(self._len, 1e-9)
        s = np.mod(self._s, 2 * length)
        frac = np.where(s <= length, s, 2 * length - s) / length
        return np.asarray(self._p0 + frac[:, None] * self._e, dtype=np.float64)

    def _headings(self) -> FloatArray:
        length = np.maximum(self._len, 1e-9)
        forward = np.mod(self._s, 2 * length) <= length
        e = self._e / length[:, None]
        return np.where(forward[:, None], e, -e)

    def _normals(self) -> FloatArray:
        heading = self._headings()
        return np.column_stack((-heading[:, 1], heading[:, 0]))

    def discs(self) -> FloatArray:
        """Current people as discs, shape (n_people (+1 walker), 3)."""
        pos = self.positions
        if self.walker is not None:
            pos = np.vstack((pos, self.walker))
        return np.column_stack((pos, np.full(pos.shape[0], self.radius)))

    def step(
        self, t: float, dt: float, robot: FloatArray, robot_radius: float, path: list[FloatArray]
    ) -> None:
        """Advance the people by ``dt`` seconds; ``path`` is the robot's true path so far."""
        if self._len.size:
            heading = self._headings()
            normal = np.column_stack((-heading[:, 1], heading[:, 0]))
            rel = robot[None, :] - self.positions
            lon = np.einsum("ij,ij->i", rel, heading)
            lat = np.einsum("ij,ij->i", rel, normal)
            # a robot less than 2 m ahead and near the walker's line: step aside, away
            # from it (the side is kept until the walker is back on the lane)
            near = (lon > -0.3) & (lon < 2.0) & (np.abs(lat) < self.radius + robot_radius + 0.6)
            fresh = near & (self._side == 0)
            self._side = np.where(fresh, np.where(lat > 0, -1.0, 1.0), self._side)
            target = np.where(near, self._side * (self.radius + robot_radius + 0.5), 0.0)
            dev = np.clip(target - self._offset, -0.7 * dt, 0.7 * dt)
            self._offset = self._offset + dev
            self._side = np.where(~near & (np.abs(self._offset) < 1e-3), 0.0, self._side)
            gap = np.hypot(rel[:, 0], rel[:, 1])
            wait = (lon > 0) & (gap < self.radius + robot_radius + 0.45)
            self._s = self._s + np.where(wait, 0.0, self.world.people_speed * dt)
            self.positions = self._lane_positions() + self._offset[:, None] * self._normals()
        if t >= self.world.walker_delay:
            if self.walker is None:
                self.walker = np.array(path[0], dtype=np.float64)
            budget = self.walker_speed * dt
            while budget > 0 and self._crumb < len(path):
                target_pt = path[self._crumb]
                step = float(np.hypot(*(target_pt - self.walker)))
                if step <= budget:
                    self.walker = np.array(target_pt, dtype=np.float64)
                    budget -= step
                    self._crumb += 1
                else:
                    self.walker = self.walker + (target_pt - self.walker) * (budget / step)
                    budget = 0.0
