"""The simulated robot: a holonomic base with acceleration limits, a 2-D laser, odometry.

What lives here: the :class:`RobotConfig` value, :func:`beam_angles`, the laser model
:func:`measure_scan` (true ranges from :func:`~introspect.simulate.world.cast_rays`, plus
range noise and dropouts), :func:`limit_command` (the base's speed and acceleration
limits) and :class:`Odometry` (dead reckoning with drift). The world uses the robot's
true pose; everything the robot records or decides on comes from odometry and the laser.

The robot mirrors the paper's Nomadic XR4000: holonomic (it moves in any direction
whatever its heading), ~0.4 m/s, a SICK-like laser over the front 180°.

An optional all-round range ring (a rear laser, a sonar ring: what real bases carry
besides the front laser) is modelled by :func:`ring_angles` and
:func:`ring_sector_minima`: beams spread over 360° with the laser's noise model
(:func:`measure_scan`), summarised as the minimum range of each of ``n`` equal sectors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..errors import ConfigError
from .world import cast_rays

__all__ = [
    "Odometry",
    "RobotConfig",
    "beam_angles",
    "limit_command",
    "measure_scan",
    "ring_angles",
    "ring_sector_centres",
    "ring_sector_minima",
]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class RobotConfig:
    """The robot's body, base and sensors.

    Parameters
    ----------
    radius : float
        Body radius, metres.
    max_speed : float
        Top translational speed, m/s.
    max_accel : float
        Translational acceleration limit, m/s².
    max_omega : float
        Top turning rate, rad/s.
    max_alpha : float
        Angular acceleration limit, rad/s².
    n_beams : int
        Laser beams, spread evenly over ``fov`` (both ends included).
    fov : float
        Laser field of view, radians, centred ahead.
    max_range : float
        Laser range, metres; farther returns are "no return" (``inf``).
    range_noise : float
        Standard deviation of the range noise at 1 m, metres; it grows as
        ``range_noise * (1 + range / 4)``.
    dropout : float
        Probability that a beam returns nothing.
    odo_scale_sd : float
        Per-run standard deviation of the odometry's distance scale error.
    odo_heading_sd : float
        Per-run standard deviation of the odometry's heading drift, radians per metre.
    odo_noise : float
        Per-step relative noise of the odometry increments.
    """

    radius: float = 0.3
    max_speed: float = 0.4
    max_accel: float = 0.3
    max_omega: float = 1.2
    max_alpha: float = 2.5
    n_beams: int = 181
    fov: float = math.pi
    max_range: float = 8.0
    range_noise: float = 0.01
    dropout: float = 0.002
    odo_scale_sd: float = 0.01
    odo_heading_sd: float = 0.004
    odo_noise: float = 0.02

    def __post_init__(self) -> None:
        for name in (
            "radius",
            "max_speed",
            "max_accel",
            "max_omega",
            "max_alpha",
            "fov",
            "max_range",
        ):
            if not getattr(self, name) > 0:
                raise ConfigError(f"robot.{name} must be positive; got {getattr(self, name)}")
        if self.n_beams < 180:
            raise ConfigError(f"robot.n_beams must be at least 180; got {self.n_beams}")
        if self.fov < math.pi - 1e-9 or self.fov > 2 * math.pi:
            raise ConfigError(f"robot.fov must lie in [π, 2π] radians; got {self.fov}")
        for name in ("range_noise", "odo_scale_sd", "odo_heading_sd", "odo_noise"):
            if getattr(self, name) < 0:
                raise ConfigError(f"robot.{name} must be >= 0; got {getattr(self, name)}")
        if not 0 <= self.dropout < 1:
            raise ConfigError(f"robot.dropout must be a probability below 1; got {self.dropout}")


def beam_angles(config: RobotConfig) -> FloatArray:
    """Beam angles in the robot frame, shape (n_beams,), 0 ahead, increasing to the left."""
    if config.fov >= 2 * math.pi - 1e-9:
        return np.linspace(-math.pi, math.pi, config.n_beams, endpoint=False)
    return np.linspace(-config.fov / 2, config.fov / 2, config.n_beams)


def ring_angles(n_beams: int) -> FloatArray:
    """Beam angles of an all-round ring, shape (n_beams,): evenly over 360°, half a step off 0.

    Beam ``j`` points at ``-π + (j + 1/2) · 2π / n_beams`` in the robot frame (0 ahead,
    increasing to the left); no beam lies on the boundary of a sector of
    :func:`ring_sector_minima` when ``n_beams`` is a multiple of the sector count.
    """
    step = 2.0 * math.pi / n_beams
    return -math.pi + (np.arange(n_beams, dtype=np.float64) + 0.5) * step


def ring_sector_centres(n_sectors: int) -> FloatArray:
    """Bearing of each ring sector's centre in the robot frame, shape (n_sectors,).

    Sector ``k`` is centred at ``2πk / n_sectors`` wrapped to ``[-π, π)``: sector 0 ahead,
    then counter-clockwise (to the left), sector ``n/2`` behind for even ``n``.
    """
    centres = 2.0 * math.pi * np.arange(n_sectors, dtype=np.float64) / n_sectors
    return (centres + math.pi) % (2.0 * math.pi) - math.pi


def ring_sector_minima(
    ranges: FloatArray, angles: FloatArray, n_sectors: int, max_range: float
) -> FloatArray:
    """The smallest range in each of ``n_sectors`` equal sectors over 360°.

    Parameters
    ----------
    ranges : array of shape (n_beams,)
        One ring scan; ``inf`` (or anything ``>= max_range``) for no return.
    angles : array of shape (n_beams,)
        The beams' bearings in the robot frame.
    n_sectors : int
        Sector ``k`` holds the bearings within ``π / n_sectors`` of
        ``2πk / n_sectors`` (:func:`ring_sector_centres`).
    max_range : float
        What a sector without a return reads.

    Returns
    -------
    array of shape (n_sectors,)
    """
    width = 2.0 * math.pi / n_sectors
    sector = np.floor(((angles + width / 2.0) % (2.0 * math.pi)) / width).astype(np.int64)
    sector = np.minimum(sector, n_sectors - 1)
    r = np.where(np.isfinite(ranges), np.minimum(ranges, max_range), max_range)
    out = np.full(n_sectors, float(max_range))
    np.minimum.at(out, sector, r)
    return out


def measure_scan(
    rng: np.random.Generator,
    config: RobotConfig,
    pose: FloatArray,
    angles: FloatArray,
    discs: FloatArray,
    segments: FloatArray,
) -> FloatArray:
    """One noisy laser scan from the true ``pose`` (x, y, heading).

    Returns
    -------
    array of shape (n_beams,)
        Ranges in metres; ``inf`` for no return (nothing within range, or a dropout).
    """
    true = cast_rays(pose[:2], angles + pose[2], discs, segments, config.max_range)
    sd = config.range_noise * (1.0 + np.where(np.isfinite(true), true, 0.0) / 4.0)
    noisy = true + rng.normal(0.0, 1.0, size=true.shape) * sd
    noisy = np.where(rng.random(true.shape) < config.dropout, np.inf, noisy)
    noisy = np.where(noisy >= config.max_range, np.inf, np.maximum(noisy, 0.02))
    return np.asarray(noisy, dtype=np.float64)


def limit_command(
    config: RobotConfig,
    current: FloatArray,
    wanted: FloatArray,
    dt: float,
) -> FloatArray:
    """Apply speed and acceleration limits to a velocity command.

    Parameters
    ----------
    current, wanted : array of shape (3,)
        ``(vx, vy, omega)`` in the world frame.
    dt : float

    Returns
    -------
    array of shape (3,)
        The velocity the base reaches after ``dt``.
    """
    v = wanted[:2].copy()
    speed = float(np.hypot(*v))
    if speed > config.max_speed:
        v *= config.max_speed / speed
    dv = v - current[:2]
    step = float(np.hypot(*dv))
    if step > config.max_accel * dt:
        dv *= config.max_accel * dt / step
    w = float(np.clip(wanted[2], -config.max_omega, config.max_omega))
    dw = float(np.clip(w - current[2], -config.max_alpha * dt, config.max_alpha * dt))
    return np.array([current[0] + dv[0], current[1] + dv[1], current[2] + dw])


class Odometry:
    """Dead reckoning from wheel increments with a per-run scale error and heading drift.

    The odometry frame is the robot's start pose: the robot starts at (0, 0, 0) there.

    Parameters
    ----------
    rng : numpy.random.Generator
    config : RobotConfig
    """

    def __init__(self, rng: np.random.Generator, config: RobotConfig) -> None:
        self._rng = rng
        self._noise = config.odo_noise
        self._scale = 1.0 + float(rng.normal(0.0, config.odo_scale_sd))
        self._drift = float(rng.normal(0.0, config.odo_heading_sd))
        self.pose = np.zeros(3)

    def update(self, true_before: FloatArray, true_after: FloatArray) -> FloatArray:
        """Integrate one step of true motion; return the new odometry pose (3,)."""
        d = true_after[:2] - true_before[:2]
        c, s = math.cos(true_before[2]), math.sin(true_before[2])
        local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])  # robot frame
        dist = float(np.hypot(*local))
        dtheta = float(true_after[2] - true_before[2])
        n = self._rng.normal(0.0, 1.0, size=3)
        local = local * self._scale * (1.0 + self._noise * n[:2])
        dtheta = dtheta * (1.0 + self._noise * n[2]) + self._drift * dist
        x, y, th = self.pose
        c, s = math.cos(th), math.sin(th)
        self.pose = np.array(
            [x + c * local[0] - s * local[1], y + s * local[0] + c * local[1], th + dtheta]
        )
        return self.pose
