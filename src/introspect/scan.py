"""Raw 2-D laser scans → the seven laser summary variables of the navigation task, and the
laser's health.

Two public functions, :func:`summarise_scan` and :func:`no_return_share` (the laser's
health), shared by the built-in simulator (:mod:`introspect.simulate`) and by readers of
recorded logs (ROS bags), so simulated and real scans are summarised the same way.
:data:`SCAN_VARIABLES` names the summaries in the order the navigation task records them.

The private kernel :func:`_free_runs` (runs of consecutive free beams) is also used by
the simulator's gap-based controller. Nothing here knows about robots, goals or files.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from .errors import InputError

__all__ = [
    "HEALTH_VARIABLES",
    "NAVIGATION_VARIABLES",
    "POSE_VARIABLES",
    "SCAN_VARIABLES",
    "no_return_share",
    "summarise_scan",
]

POSE_VARIABLES: tuple[str, ...] = (
    "x",
    "y",
    "theta",
    "vx",
    "vy",
    "omega",
    "dist",
    "goal_dist",
    "goal_bearing",
)
"""The navigation task's variables from odometry and the goal, in the task's order."""

ANGLE_TOLERANCE = 1e-6
"""Radians within which a beam counts as lying on a sector edge."""

SCAN_VARIABLES: tuple[str, ...] = (
    "laser_min",
    "laser_front",
    "laser_left",
    "laser_right",
    "laser_mean",
    "obstacles_near",
    "gaps",
)
"""Names of the laser summary variables, in the order :func:`summarise_scan` returns them."""

NAVIGATION_VARIABLES: tuple[str, ...] = (*POSE_VARIABLES, *SCAN_VARIABLES)
"""The 16 raw variables of the navigation task (design §2), in order."""

HEALTH_VARIABLES: tuple[str, ...] = ("laser_no_return",)
"""The laser's health, :func:`no_return_share`: an optional column after the 16."""

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def _free_runs(free: BoolArray, *, wrap: bool = False) -> tuple[npt.NDArray[np.intp], ...]:
    """Maximal runs of consecutive ``True`` beams in one scan.

    Parameters
    ----------
    free : array of shape (n_beams,) of bool
    wrap : bool
        If the scan covers the full circle, a run touching both ends is one run.

    Returns
    -------
    starts, stops : arrays of shape (n_runs,) of int
        Run ``j`` covers beams ``starts[j] .. stops[j]`` inclusive. With ``wrap``, a run
        crossing the end has ``stops[j] < starts[j]``.
    """
    padded = np.concatenate(([False], free, [False])).astype(np.int8)
    edges = np.diff(padded)
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1) - 1
    if wrap and starts.size > 1 and free[0] and free[-1]:
        # join the last run onto the first
        starts = np.concatenate((starts[-1:], starts[1:-1]))
        stops = np.concatenate((stops[:1], stops[1:-1]))
    return starts, stops


def _count_gaps(
    free: BoolArray, angles: FloatArray, spacing: float, min_width: float, wrap: bool
) -> int:
    """Number of free runs at least ``min_width`` radians wide (kernel, no validation)."""
    if wrap and bool(free.all()):
        return 1
    starts, stops = _free_runs(free, wrap=wrap)
    widths = np.where(
        stops >= starts,
        angles[stops] - angles[starts],
        angles[stops] - angles[starts] + 2.0 * math.pi,
    )
    widths = widths + spacing
    return int(np.count_nonzero(widths >= min_width - ANGLE_TOLERANCE))


def summarise_scan(
    ranges: npt.ArrayLike,
    angles: npt.ArrayLike,
    *,
    max_range: float,
    near: float = 1.0,
    front_half_width: float = math.radians(15.0),
    side_limit: float = math.radians(90.0),
    free_range: float = 2.0,
    min_gap_width: float = math.radians(10.0),
    min_range: float = 0.0,
) -> dict[str, FloatArray]:
    """Summarise raw laser scans into the seven laser variables of :data:`SCAN_VARIABLES`.

    Parameters
    ----------
    ranges : array_like of shape (n_beams,) or (n_scans, n_beams)
        Measured ranges in metres. A beam with *no return* — ``inf``, ``NaN``, a value
        ``>= max_range`` or a value ``< min_range`` — counts as ``max_range``.
    angles : array_like of shape (n_beams,)
        Beam angles in radians in the robot frame, strictly increasing, 0 = straight
        ahead, positive to the left (counter-clockwise), as in a ROS ``LaserScan``.
    max_range : float
        The scanner's maximal range in metres (> 0).
    near : float
        A beam is an obstacle "near" the robot if its range is below ``near`` metres.
    front_half_width : float
        Half-width in radians of the front sector.
    side_limit : float
        Outer limit in radians of the left and right sectors.
    free_range : float
        A beam is *free* if its range is at least ``free_range`` metres.
    min_gap_width : float
        The smallest angular width in radians of a gap.
    min_range : float
        Ranges below this are no return (default 0: only negative values).

    Returns
    -------
    dict of str to array of shape (n_scans,), or of shape () for a single scan
        Keys in the order of :data:`SCAN_VARIABLES`, all float64, all in metres except
        the two counts:

        ``laser_min``
            smallest range over all beams.
        ``laser_front``
            smallest range in the front sector ``|angle| <= front_half_width``.
        ``laser_left``
            smallest range in the left sector ``front_half_width < angle <= side_limit``.
        ``laser_right``
            smallest range in the right sector ``-side_limit <= angle < -front_half_width``.
        ``laser_mean``
            mean range over all beams.
        ``obstacles_near``
            number of beams with range ``< near``.
        ``gaps``
            number of *gaps*: maximal runs of consecutive free beams (range ``>=
            free_range``) whose angular width is at least ``min_gap_width``. The width
            of a run from beam ``i`` to beam ``j`` is ``angles[j] - angles[i] + δ``, with
            δ the median beam spacing, so a run of one beam is δ wide. If the beams
            cover the full circle, a run through the end and the start is one gap.

        A sector holding no beam reads ``max_range``. Beams behind the side limits (a
        270° or 360° scanner) count for ``laser_min``, ``laser_mean``,
        ``obstacles_near`` and ``gaps`` only.

    Raises
    ------
    InputError
        If the shapes disagree, the angles are not finite and strictly increasing, or
        ``max_range`` is not positive.

    Examples
    --------
    >>> import numpy as np
    >>> angles = np.radians([-60.0, -20.0, 0.0, 20.0, 60.0])
    >>> out = summarise_scan([3.0, np.inf, 0.5, 4.0, 2.5], angles, max_range=8.0)
    >>> float(out["laser_min"]), float(out["laser_front"]), float(out["laser_right"])
    (0.5, 0.5, 3.0)
    """
    if not (math.isfinite(max_range) and max_range > 0):
        raise InputError(f"max_range must be a positive number of metres; got {max_range!r}")
    r = np.asarray(ranges, dtype=np.float64)
    a = np.asarray(angles, dtype=np.float64)
    single = r.ndim == 1
    if r.ndim not in (1, 2):
        raise InputError(
            f"ranges must have shape (n_beams,) or (n_scans, n_beams); got shape {r.shape}"
        )
    scans = r[None, :] if single else r
    if a.ndim != 1 or a.shape[0] != scans.shape[1]:
        raise InputError(
            f"angles must have shape (n_beams,) = ({scans.shape[1]},) to match ranges; "
            f"got shape {a.shape}"
        )
    if a.shape[0] == 0:
        raise InputError("a scan needs at least one beam; got ranges with 0 beams")
    if not np.all(np.isfinite(a)) or np.any(np.diff(a) <= 0):
        raise InputError(
            "angles must be finite and strictly increasing (radians, 0 ahead, positive "
            "to the left); sort the beams or convert degrees to radians"
        )
    no_return = _no_return(scans, max_range, min_range)
    clean = np.where(no_return, max_range, scans)

    # Beams exactly on a sector edge must not switch sides when angles pass through
    # float32 (ROS LaserScan stores them so): compare with a small angular tolerance.
    tol = ANGLE_TOLERANCE
    front = np.abs(a) <= front_half_width + tol
    left = (a > front_half_width + tol) & (a <= side_limit + tol)
    right = (a < -front_half_width - tol) & (a >= -side_limit - tol)

    def sector_min(mask: BoolArray) -> FloatArray:
        if not mask.any():
            return np.full(clean.shape[0], float(max_range))
        return np.asarray(clean[:, mask].min(axis=1), dtype=np.float64)

    spacing = float(np.median(np.diff(a))) if a.shape[0] > 1 else 2.0 * math.pi
    wrap = a.shape[0] > 1 and (a[-1] - a[0] + spacing) >= 2.0 * math.pi - 1e-6
    free = clean >= free_range
    gaps = np.array(
        [_count_gaps(row, a, spacing, min_gap_width, wrap) for row in free], dtype=np.float64
    )
    out: dict[str, FloatArray] = {
        "laser_min": clean.min(axis=1),
        "laser_front": sector_min(front),
        "laser_left": sector_min(left),
        "laser_right": sector_min(right),
        "laser_mean": clean.mean(axis=1),
        "obstacles_near": np.count_nonzero(clean < near, axis=1).astype(np.float64),
        "gaps": gaps,
    }
    if single:
        return {k: np.asarray(v[0], dtype=np.float64) for k, v in out.items()}
    return out


def _no_return(scans: FloatArray, max_range: float, min_range: float) -> BoolArray:
    """The beams without a return: ``inf``, NaN, at or beyond ``max_range``, below ``min_range``."""
    return np.asarray(~np.isfinite(scans) | (scans >= max_range) | (scans < min_range))


def no_return_share(
    ranges: npt.ArrayLike, *, max_range: float, min_range: float = 0.0
) -> FloatArray:
    """The share of each scan's beams that returned nothing: the laser's health.

    A beam has no return by the rule of :func:`summarise_scan`. A laser that fails beam
    by beam raises the share from its first lost beam, while the summaries, sector minima,
    stay true until nearly all are lost (``laser_no_return``, docs/input-format.md).

    Parameters
    ----------
    ranges : array_like of shape (n_beams,) or (n_scans, n_beams)
    max_range, min_range : float
        As for :func:`summarise_scan`.

    Returns
    -------
    array of shape (n_scans,), or of shape () for a single scan
        In [0, 1].

    Examples
    --------
    >>> import numpy as np
    >>> float(no_return_share([3.0, np.inf, np.nan, 9.0], max_range=8.0))
    0.75
    """
    if not (math.isfinite(max_range) and max_range > 0):
        raise InputError(f"max_range must be a positive number of metres; got {max_range!r}")
    r = np.asarray(ranges, dtype=np.float64)
    if r.ndim not in (1, 2) or r.shape[-1] == 0:
        raise InputError(
            f"ranges must have shape (n_beams,) or (n_scans, n_beams) with at least one "
            f"beam; got shape {r.shape}"
        )
    return np.asarray(_no_return(r, max_range, min_range).mean(axis=-1), dtype=np.float64)
