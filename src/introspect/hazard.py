"""A failure hazard learned on top of the monitor: P(failure within the next T seconds).

The behaviour model's own forecast (P(an undesired state within k windows)) stays at its
base rate until the robot is already failing: EM enters the failure states from the
ordinary ones with a small constant probability (docs/monitoring.md). The hazard here is
a discriminative model of "a failure within the next ``horizon_s`` seconds", fitted on
training runs whose failures the observer marked, from what the monitor has at each
update:

* the filtered belief, summed by interpreted label, and the model's forecast
  P(failure label within k windows) for a few ``k``;
* the window's z-scored feature vector (the model's feature spec) and the step and
  recent log-likelihoods;
* history the monitor keeps online in O(1) per update: seconds since the run started,
  since the belief's interpreted label was last each label, and since a raw column last
  reached a new minimum (a *stall timer*, e.g. no progress towards the goal), each with
  a hinge basis so a linear model can learn a deadline;
* optional raw-signal fields of a hazard-specific spec (:class:`HazardSpec`): window
  aggregations of raw columns, including slopes and contact rates (speed over range,
  the inverse of a time to contact).

The classifier is a logistic regression on the standardised features (scikit-learn).
Training targets come from the observer's labels alone: a window is positive when a
failure label is marked within the next ``horizon_s`` seconds; never the simulator's
truth.

What lives here:

* pure kernels (no validation): :data:`HAZARD_AGGREGATIONS`, :func:`stall_timer`,
  :func:`label_timers`, :func:`hinge_basis`, :func:`failure_targets` (the fields and the
  feature rows are computed by the compiled kernels of :mod:`introspect._hazard_kernels`,
  which the numpy aggregations define and test);
* the values :class:`HazardField`, :class:`StallTimer`, :class:`HazardSpec` and the
  navigation task's :func:`navigation_hazard_spec`;
* the estimator :class:`FailureHazard` (``fit(model, runs)``; batch
  :meth:`~FailureHazard.features` and :meth:`~FailureHazard.predict`) and its online state
  :class:`HazardTracker`, which :class:`~introspect.monitor.FleetMonitor` drives;
* persistence :func:`save_hazard` / :func:`load_hazard` (JSON + npz, never pickle).

Nothing here prints.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
from numpy.lib.stride_tricks import sliding_window_view
from scipy.special import expit

from . import _hazard_kernels
from ._io import atomic_path, read_npz
from ._version import __version__
from .alarms import (
    CALIBRATION_HOLDS_S,
    CALIBRATION_MAX_WARNING_SHARE,
    AlarmChoice,
    JointChoice,
    choose_threshold,
    choose_thresholds,
)
from .codebook import wrap_histories
from .errors import ConfigError, ConvergenceWarning, InputError, ModelFileError, NotFittedError
from .features import AGGREGATIONS, FeatureSpec, check_aggregation, window_features
from .hmm import _kernels
from .hmm.inference import one_blas_thread
from .labels import LabelSet
from .model import BehaviourModel
from .monitor import absorbing_transmat, recent_means
from .trajectories import Trajectories, Trajectory
from .trees import TreeEnsemble, from_histgradientboosting

__all__ = [
    "HAZARD_AGGREGATIONS",
    "RING_AGGREGATIONS",
    "SLIDE_AGGREGATIONS",
    "FailureHazard",
    "HazardField",
    "HazardSpec",
    "HazardTracker",
    "LabelCount",
    "StallTimer",
    "calibrate_hazards",
    "failure_targets",
    "ground_closing",
    "hinge_basis",
    "label_entries",
    "label_timers",
    "load_hazard",
    "model_digest",
    "navigation_hazard_spec",
    "ring_excess",
    "ring_field",
    "save_hazard",
    "slide_excess",
    "slide_field",
    "stall_timer",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
HazardAggregation = Callable[..., FloatArray]

RANGE_FLOOR = 0.05
"""Ranges below this (metres, or the column's unit) count as this in contact rates."""

STEADY_TOLERANCE = 1e-3
"""A turn rate whose standard deviation over the window is at most this is steady."""

RESPONSE_TOLERANCE = 3e-3
"""A response (e.g. the measured turn rate) whose standard deviation over the window is at
most this has not moved (``unfollowed``)."""

LOG_STD_FLOOR = 1e-6
"""Added to a standard deviation before its logarithm (``log_std``)."""

STEP_LOG_LIKELIHOOD_FLOOR = -50.0
"""Step log-likelihoods are clipped at this (an impossible window counts about -708)."""

ENDED_KEY = "s_end"
"""Name of the belief column "the run has ended" (the supplementary end state)."""

FORMAT = "introspect-failure-hazard"
SCHEMA_VERSION = 2
"""Version 2 (session 23) adds the classifier and the trees' hyperparameters."""
CLASSIFIERS = ("logistic", "trees")
"""What :class:`FailureHazard` can turn its feature vector into a hazard with."""
JSON_NAME = "hazard.json"
NPZ_NAME = "hazard.npz"


# --------------------------------------------------------------------------- kernels


def _speed(vx: FloatArray, vy: FloatArray) -> FloatArray:
    return np.asarray(np.hypot(vx[:, -1], vy[:, -1]), dtype=np.float64)


def _slope(a: FloatArray) -> FloatArray:
    """Least-squares slope per sample of each row (0 for a window of one sample)."""
    w = a.shape[-1]
    if w < 2:
        return np.zeros(a.shape[0])
    x = np.arange(w, dtype=np.float64) - (w - 1) / 2.0
    return np.asarray(a @ x / float(x @ x), dtype=np.float64)


def _contact_rate(r: FloatArray, vx: FloatArray, vy: FloatArray) -> FloatArray:
    return _speed(vx, vy) / np.maximum(r[:, -1], RANGE_FLOOR)


def _steady_contact_rate(
    r: FloatArray, vx: FloatArray, vy: FloatArray, omega: FloatArray
) -> FloatArray:
    steady = omega.std(axis=-1) <= STEADY_TOLERANCE
    return np.where(steady, _contact_rate(r, vx, vy), 0.0)


def _log_std(a: FloatArray) -> FloatArray:
    return np.asarray(np.log10(a.std(axis=-1) + LOG_STD_FLOOR), dtype=np.float64)


def _unfollowed(command: FloatArray, response: FloatArray) -> FloatArray:
    gap = np.abs(command - response).mean(axis=-1)
    return np.where(response.std(axis=-1) <= RESPONSE_TOLERANCE, gap, 0.0)


def _overspeed(command: FloatArray, vx: FloatArray, vy: FloatArray) -> FloatArray:
    return np.asarray((np.hypot(vx, vy) - command).min(axis=-1), dtype=np.float64)


def _speed_gap(speed: FloatArray, vx: FloatArray, vy: FloatArray) -> FloatArray:
    return np.asarray(np.abs(np.hypot(vx, vy) - speed).mean(axis=-1), dtype=np.float64)


def _excess_contact(r: FloatArray, speed: FloatArray, vx: FloatArray, vy: FloatArray) -> FloatArray:
    beyond = np.maximum(speed - np.hypot(vx, vy), 0.0) / np.maximum(r, RANGE_FLOOR)
    return np.asarray(beyond.min(axis=-1), dtype=np.float64)


def _closing_excess(r: FloatArray, travelled: FloatArray) -> FloatArray:
    if r.shape[-1] < 2:
        return np.zeros(r.shape[0])
    fall = r[:, :-1] - r[:, 1:] - travelled[:, 1:]
    return np.asarray(fall.min(axis=-1), dtype=np.float64)


def ring_excess(
    x: FloatArray,
    y: FloatArray,
    theta: FloatArray,
    rings: FloatArray,
    bearings: FloatArray,
    jump: float = math.inf,
) -> FloatArray:
    """Each sector's fall of range per step beyond what the robot's own motion explains.

    For a still obstacle at bearing ``φ`` in the robot frame, the range falls in one step
    by the robot's displacement projected on that bearing, ``dx cos(θ + φ) + dy sin(θ +
    φ)`` (a turn on the spot changes no range to a point); anything beyond it is the
    obstacle moving at the robot.

    Parameters
    ----------
    x, y, theta : arrays of shape (R, w)
        The robot's position and heading (radians) over ``w`` samples of ``R`` windows,
        in one fixed frame (e.g. odometry).
    rings : array of shape (R, n, w)
        The range of each of ``n`` sectors (e.g. the sector minima of a range ring).
    bearings : array of shape (n,)
        Each sector's bearing in the robot frame (radians, 0 ahead, to the left positive).
    jump : float
        An excess above this is a sector's minimum switching from one obstacle to
        another (nothing walks that fast), not motion: it counts as 0.

    Returns
    -------
    array of shape (R, n, w - 1)
        ``r[k, i-1] - r[k, i] - (x_i - x_{i-1}) cos(θ̄ + φ_k) - (y_i - y_{i-1}) sin(θ̄ +
        φ_k)``, with ``θ̄`` the step's mean heading; units of the range per sample.
    """
    dx = (x[:, 1:] - x[:, :-1])[:, None, :]
    dy = (y[:, 1:] - y[:, :-1])[:, None, :]
    turn = (theta[:, 1:] - theta[:, :-1] + math.pi) % (2.0 * math.pi) - math.pi
    heading = (theta[:, :-1] + 0.5 * turn)[:, None, :] + bearings[None, :, None]
    fall = rings[:, :, :-1] - rings[:, :, 1:]
    excess = fall - dx * np.cos(heading) - dy * np.sin(heading)
    return np.asarray(np.where(excess > jump, 0.0, excess), dtype=np.float64)


def _ring_nearest(excess: FloatArray, rings: FloatArray) -> FloatArray:
    return np.asarray(rings[:, :, -1].min(axis=1), dtype=np.float64)


def _ring_closing(excess: FloatArray, rings: FloatArray) -> FloatArray:
    return np.asarray(excess.min(axis=2).max(axis=1), dtype=np.float64)


def _ring_closing_median(excess: FloatArray, rings: FloatArray) -> FloatArray:
    return np.asarray(np.median(excess, axis=2).max(axis=1), dtype=np.float64)


def _ring_closing_any(excess: FloatArray, rings: FloatArray) -> FloatArray:
    return np.asarray(excess.max(axis=1).min(axis=1), dtype=np.float64)


def _ring_contact(excess: FloatArray, rings: FloatArray) -> FloatArray:
    held = np.maximum(np.median(excess, axis=2), 0.0)
    return np.asarray((held / np.maximum(rings[:, :, -1], RANGE_FLOOR)).max(axis=1))


RING_AGGREGATIONS: dict[str, Callable[[FloatArray, FloatArray], FloatArray]] = {
    "ring_closing": _ring_closing,
    "ring_closing_median": _ring_closing_median,
    "ring_closing_any": _ring_closing_any,
    "ring_contact": _ring_contact,
    "ring_nearest": _ring_nearest,
}
"""Aggregation name → function for fields over a ring of range sectors.

A ring field's columns are the robot's ``x``, ``y``, heading, then one range column per
sector; its :attr:`HazardField.bearings` are the sectors' bearings in the robot frame and
:attr:`HazardField.jump` the largest excess that counts as motion. Each function takes
the per-step excess ``e`` of :func:`ring_excess`, shape ``(R, n, w - 1)`` (the fall of
sector k's range beyond the robot's own motion, units of the range per sample), and the
ranges ``(R, n, w)``, and returns ``(R,)``; :func:`ring_field` gives 0 for a window of
one sample:

``ring_closing``
    ``max_k min_i e[k, i]``: some sector closing in faster than the motion explains at
    every step of the window (a person walking at the robot, held);
``ring_closing_median``
    ``max_k median_i e[k, i]``: the same, robust to a step or two of jumps;
``ring_closing_any``
    ``min_i max_k e[k, i]``: at every step some sector closes in (the obstacle may move
    from sector to sector as the robot turns);
``ring_contact``
    ``max_k max(median_i e[k, i], 0) / max(r[k, -1], RANGE_FLOOR)``: the inverse of the
    time to contact (in samples) at the held excess;
``ring_nearest``
    ``min_k r[k, -1]``: the nearest range all round at the window's last sample.
"""


def ring_field(
    agg: str,
    x: FloatArray,
    y: FloatArray,
    theta: FloatArray,
    rings: FloatArray,
    bearings: FloatArray,
    jump: float = math.inf,
) -> FloatArray:
    """A ring aggregation of :data:`RING_AGGREGATIONS` on ``R`` windows.

    Parameters
    ----------
    agg : str
    x, y, theta : arrays of shape (R, w)
    rings : array of shape (R, n, w)
    bearings : array of shape (n,)
    jump : float
        As in :func:`ring_excess`.

    Returns
    -------
    array of shape (R,)
    """
    if agg == "ring_nearest" or rings.shape[-1] < 2:
        return _ring_value(agg, np.zeros((rings.shape[0], rings.shape[1], 0)), rings)
    return _ring_value(agg, ring_excess(x, y, theta, rings, bearings, jump), rings)


def _ring_value(agg: str, excess: FloatArray, rings: FloatArray) -> FloatArray:
    """A ring aggregation from the window's excess (R, n, w - 1) and ranges (R, n, w)."""
    if agg == "ring_nearest":
        return _ring_nearest(excess, rings)
    if excess.shape[-1] == 0:
        return np.zeros(rings.shape[0])
    return RING_AGGREGATIONS[agg](excess, rings)


def slide_excess(
    vx: FloatArray,
    vy: FloatArray,
    theta: FloatArray,
    forward: FloatArray,
    left: FloatArray,
    bearings: FloatArray,
) -> FloatArray:
    """How much faster the base closes on each sector's bearing than its wheels say.

    A ground-velocity sensor fixed to the base (``forward``, ``left``: its velocity over
    the floor in the robot frame) closes on a still obstacle at bearing ``φ`` at
    ``forward cos φ + left sin φ``; the wheel odometry (``vx``, ``vy`` in its own frame,
    heading ``θ``) says ``vx cos(θ + φ) + vy sin(θ + φ)``. The difference is the gap of
    the two velocities in the robot frame projected on the bearing. They agree until the
    wheels slip; then a base that has turned while sliding on closes on what lies beside
    or behind it, which no speed tells.

    Parameters
    ----------
    vx, vy, theta, forward, left : arrays of shape (R, w)
        ``w`` samples of ``R`` windows.
    bearings : array of shape (n,)
        The sectors' bearings in the robot frame (radians, 0 ahead, to the left positive).

    Returns
    -------
    array of shape (R, n, w)
        The ground's closing speed minus the wheels', per sector and sample (units of the
        velocities).
    """
    c, s = np.cos(theta), np.sin(theta)
    ahead_gap = (forward - (vx * c + vy * s))[:, None, :]
    left_gap = (left - (vy * c - vx * s))[:, None, :]
    phi = bearings[None, :, None]
    return np.asarray(ahead_gap * np.cos(phi) + left_gap * np.sin(phi), dtype=np.float64)


def ground_closing(forward: FloatArray, left: FloatArray, bearings: FloatArray) -> FloatArray:
    """The speed at which the base closes on each sector's bearing over the floor.

    Parameters
    ----------
    forward, left : arrays of shape (R, w)
        A ground-velocity sensor's two axes in the robot frame.
    bearings : array of shape (n,)

    Returns
    -------
    array of shape (R, n, w)
        ``forward cos φ + left sin φ`` per sector and sample.
    """
    phi = bearings[None, :, None]
    return np.asarray(forward[:, None, :] * np.cos(phi) + left[:, None, :] * np.sin(phi))


def _slide_contact(excess: FloatArray, closing: FloatArray, rings: FloatArray) -> FloatArray:
    held = np.maximum(np.median(excess, axis=2), 0.0)
    return np.asarray((held / np.maximum(rings[:, :, -1], RANGE_FLOOR)).max(axis=1))


def _slide_braking(excess: FloatArray, closing: FloatArray, rings: FloatArray) -> FloatArray:
    held = np.maximum(np.median(closing, axis=2), 0.0)
    return np.asarray((held * held / (2.0 * np.maximum(rings[:, :, -1], RANGE_FLOOR))).max(axis=1))


SLIDE_AGGREGATIONS: dict[str, Callable[[FloatArray, FloatArray, FloatArray], FloatArray]] = {
    "slide_contact": _slide_contact,
    "slide_braking": _slide_braking,
}
"""Aggregation name → function for fields of a sliding base over a ring of range sectors.

A slide field's columns are the odometry's ``vx``, ``vy`` and heading, a ground-velocity
sensor's two axes in the robot frame (ahead, to the left), then one range column per
sector; its :attr:`HazardField.bearings` are the sectors' bearings. Each function takes
the per-sample excess ``e`` of :func:`slide_excess`, the ground's closing speed ``g`` of
:func:`ground_closing` and the ranges ``r``, each of shape ``(R, n, w)``, and returns
``(R,)``:

``slide_contact``
    ``max_k max(median_i e[k, i], 0) / max(r[k, -1], RANGE_FLOOR)``: the inverse of the
    time to contact (1/s with velocities in m/s) at the speed the base closes on sector
    ``k`` beyond what its wheels say, held over the window; a slipping base sliding on
    into something, ahead, beside or behind.
``slide_braking``
    ``max_k max(median_i g[k, i], 0)² / (2 max(r[k, -1], RANGE_FLOOR))``: the deceleration
    (m/s² with velocities in m/s and ranges in m) the base needs to stop before what lies
    on sector ``k``'s bearing, at the speed it closes on it over the floor, held. A base
    that brakes at 0.3 m/s² stops in time from most of what it meets; one whose wheels
    slip, at a tenth of that, does not.
"""


def slide_field(
    agg: str,
    vx: FloatArray,
    vy: FloatArray,
    theta: FloatArray,
    forward: FloatArray,
    left: FloatArray,
    rings: FloatArray,
    bearings: FloatArray,
) -> FloatArray:
    """A slide aggregation of :data:`SLIDE_AGGREGATIONS` on ``R`` windows.

    Parameters
    ----------
    agg : str
    vx, vy, theta, forward, left : arrays of shape (R, w)
    rings : array of shape (R, n, w)
    bearings : array of shape (n,)

    Returns
    -------
    array of shape (R,)
    """
    excess = slide_excess(vx, vy, theta, forward, left, bearings)
    return SLIDE_AGGREGATIONS[agg](excess, ground_closing(forward, left, bearings), rings)


SECTOR_LEADS = {**dict.fromkeys(RING_AGGREGATIONS, 3), **dict.fromkeys(SLIDE_AGGREGATIONS, 5)}
"""Columns before the sectors' ranges in a ring field (x, y, heading) and in a slide field
(vx, vy, heading, ahead, left)."""


def _forward_gap(
    ground: FloatArray, vx: FloatArray, vy: FloatArray, theta: FloatArray
) -> FloatArray:
    wheels = vx * np.cos(theta) + vy * np.sin(theta)
    return np.asarray(np.abs(ground - wheels).mean(axis=-1), dtype=np.float64)


def _lateral_gap(
    ground: FloatArray, vx: FloatArray, vy: FloatArray, theta: FloatArray
) -> FloatArray:
    wheels = vy * np.cos(theta) - vx * np.sin(theta)
    return np.asarray(np.abs(ground - wheels).mean(axis=-1), dtype=np.float64)


def _lift(func: Callable[[FloatArray, FloatArray | None], FloatArray], arity: int) -> Any:
    if arity == 1:
        return lambda a: func(a, None)
    return lambda a, b: func(a, b)


HAZARD_AGGREGATIONS: dict[str, tuple[int, HazardAggregation]] = {
    **{name: (arity, _lift(func, arity)) for name, (arity, func) in AGGREGATIONS.items()},
    "slope": (1, _slope),
    "log_std": (1, _log_std),
    "contact_rate": (3, _contact_rate),
    "steady_contact_rate": (4, _steady_contact_rate),
    "unfollowed": (2, _unfollowed),
    "overspeed": (3, _overspeed),
    "closing_excess": (2, _closing_excess),
    "speed_gap": (3, _speed_gap),
    "excess_contact": (4, _excess_contact),
    "forward_gap": (4, _forward_gap),
    "lateral_gap": (4, _lateral_gap),
    "last_difference": (2, lambda a, b: a[:, -1] - b[:, -1]),
}
"""Aggregation name → (number of raw columns, function) for hazard fields.

Every function takes one array of shape ``(R, w)`` per column (``w`` samples of ``R``
windows, oldest first) and returns ``(R,)``. They define the fields; the monitor and the
batch computation evaluate them with a compiled kernel that gives the same values (to
rounding; :mod:`introspect._hazard_kernels`). The feature spec's
:data:`~introspect.features.AGGREGATIONS` are all here, plus:

``slope``
    least-squares slope per sample of the column over the window;
``log_std``
    ``log10(std + 1e-6)`` of the column (how steady it is);
``contact_rate`` (range, vx, vy)
    the last speed over the last range (floored at :data:`RANGE_FLOOR`): the inverse of
    the time to contact at the current speed, in 1/s;
``steady_contact_rate`` (range, vx, vy, omega)
    ``contact_rate`` while the turn rate has been steady over the window (standard
    deviation at most :data:`STEADY_TOLERANCE`), else 0: closing in on something on a
    straight course, without turning away.
``unfollowed`` (command, response)
    the mean ``|command - response|`` over the window while the response has not moved
    (standard deviation at most :data:`RESPONSE_TOLERANCE`), else 0: a command the
    actuator ignores, e.g. a commanded turn rate against the measured one;
``overspeed`` (command speed, vx, vy)
    the smallest ``speed - command`` over the window: positive when the measured speed
    has exceeded the commanded one at every sample;
``closing_excess`` (range, travelled)
    the smallest, over the window's steps, fall of the range beyond the distance
    travelled in that step (units of the range per sample; 0 for a window of one
    sample). The range to a still obstacle falls by at most the distance travelled, so a
    positive value held over the window is something moving at the robot.
``speed_gap`` (speed, vx, vy)
    the mean ``|hypot(vx, vy) - speed|`` over the window: two measurements of the same
    speed that part, e.g. the wheel odometry's against a ground-speed sensor's when the
    wheels slip.
``excess_contact`` (range, speed, vx, vy)
    the smallest, over the window, ``max(speed - hypot(vx, vy), 0)`` over the range
    (floored at :data:`RANGE_FLOOR`): the inverse time to contact at the speed one sensor
    sees beyond another, held; a base that slides on towards something while its wheels
    say it has slowed down.
``forward_gap`` (ahead, vx, vy, heading)
    the mean ``|ahead - (vx cos θ + vy sin θ)|`` over the window: a ground-velocity
    sensor's speed ahead in the robot frame against the odometry's (``vx``, ``vy`` in
    the odometry's frame, heading ``θ``), which part when the wheels slip.
``lateral_gap`` (left, vx, vy, heading)
    the same to the left, against ``vy cos θ - vx sin θ``: a base sliding sideways.
``last_difference`` (a, b)
    the last ``a - b``: e.g. how far beyond the goal a range ahead sees, which no split
    on either column alone can tell a tree.
"""


@dataclass(frozen=True, eq=False)
class _FieldProgram:
    """The fields of a spec over no sectors as the compiled kernel's arrays.

    ``ops[i]`` is field ``i``'s aggregation (its place in
    :data:`~introspect._hazard_kernels.OPS`), ``rows[i]`` its columns as rows of the
    stacked windows (padded to four with its first), ``lengths[i]`` its window and
    ``positions[i]`` its place in the spec.
    """

    ops: IntArray
    rows: IntArray
    lengths: IntArray
    positions: IntArray

    @classmethod
    def of(cls, fields: Sequence[HazardField], row_of: Mapping[str, int]) -> _FieldProgram:
        """The program of ``fields``, whose columns are rows ``row_of`` of the windows."""
        ks = [k for k, f in enumerate(fields) if f.agg not in SECTOR_LEADS]
        rows = np.zeros((len(ks), 4), dtype=np.int64)
        for i, k in enumerate(ks):
            cols = [row_of[c] for c in fields[k].columns]
            rows[i] = cols + cols[:1] * (4 - len(cols))
        return cls(
            np.array([_hazard_kernels.OPS.index(fields[k].agg) for k in ks], dtype=np.int64),
            rows,
            np.array([fields[k].window for k in ks], dtype=np.int64),
            np.array(ks, dtype=np.int64),
        )

    def values(self, windows: FloatArray, out: FloatArray) -> None:
        """Write the fields of ``windows`` (R, n_rows, W; oldest first) into ``out`` (R, F)."""
        _hazard_kernels.field_values(
            windows, self.ops, self.rows, self.lengths, _KERNEL_CONSTANTS, out, self.positions
        )


@dataclass(frozen=True, eq=False)
class _RingGroup:
    """The ring fields over one set of sectors (the same columns, bearings and jump).

    They share one per-step excess (:func:`ring_excess`); ``rows`` are the columns (x, y,
    heading, then the sectors) as rows of the stacked windows, ``depth`` the longest of
    the fields' windows, and ``ops``, ``lengths`` and ``positions`` the fields' places in
    :data:`~introspect._hazard_kernels.RING_OPS`, windows and places in the spec.
    """

    rows: IntArray
    bearings: FloatArray
    jump: float
    depth: int
    ops: IntArray
    lengths: IntArray
    positions: IntArray

    def values(self, excess: FloatArray, windows: FloatArray, out: FloatArray) -> None:
        """Write the fields into ``out`` (R, F) from the last ``depth - 1`` steps' excess
        (R, n_sectors, depth - 1) and the stacked windows (R, n_rows, W)."""
        _hazard_kernels.ring_values(
            excess, windows, self.rows[3:], self.ops, self.lengths, RANGE_FLOOR, out, self.positions
        )


def _ring_groups(fields: Sequence[HazardField], row_of: Mapping[str, int]) -> list[_RingGroup]:
    """The ring fields of ``fields`` by sectors (first-use order)."""
    members: dict[tuple[tuple[str, ...], tuple[float, ...], float], list[int]] = {}
    for k, f in enumerate(fields):
        if f.agg in RING_AGGREGATIONS:
            members.setdefault((f.columns, f.bearings, f.jump), []).append(k)
    return [
        _RingGroup(
            np.array([row_of[c] for c in columns], dtype=np.int64),
            np.asarray(bearings, dtype=np.float64),
            float(jump),
            max(fields[k].window for k in ks),
            np.array([_hazard_kernels.RING_OPS.index(fields[k].agg) for k in ks], dtype=np.int64),
            np.array([fields[k].window for k in ks], dtype=np.int64),
            np.array(ks, dtype=np.int64),
        )
        for (columns, bearings, jump), ks in members.items()
    ]


@dataclass(frozen=True, eq=False)
class _SlideGroup:
    """The slide fields over one set of sectors (the same columns and bearings).

    ``rows`` are their columns (vx, vy, heading, ahead, left, then the sectors) as rows of
    the stacked windows; ``ops``, ``lengths`` and ``positions`` the fields' places in
    :data:`~introspect._hazard_kernels.SLIDE_OPS`, windows and places in the spec. Unlike
    a ring field's, the excess needs no step, so the kernel reads it off the windows.
    """

    rows: IntArray
    bearings: FloatArray
    ops: IntArray
    lengths: IntArray
    positions: IntArray

    def values(self, windows: FloatArray, out: FloatArray) -> None:
        """Write the fields of ``windows`` (R, n_rows, W; oldest first) into ``out`` (R, F)."""
        _hazard_kernels.slide_values(
            windows, self.rows, self.bearings, self.ops, self.lengths, RANGE_FLOOR, out,
            self.positions,
        )  # fmt: skip


def _slide_groups(fields: Sequence[HazardField], row_of: Mapping[str, int]) -> list[_SlideGroup]:
    """The slide fields of ``fields`` by sectors (first-use order)."""
    members: dict[tuple[tuple[str, ...], tuple[float, ...]], list[int]] = {}
    for k, f in enumerate(fields):
        if f.agg in SLIDE_AGGREGATIONS:
            members.setdefault((f.columns, f.bearings), []).append(k)
    return [
        _SlideGroup(
            np.array([row_of[c] for c in columns], dtype=np.int64),
            np.asarray(bearings, dtype=np.float64),
            np.array([_hazard_kernels.SLIDE_OPS.index(fields[k].agg) for k in ks], dtype=np.int64),
            np.array([fields[k].window for k in ks], dtype=np.int64),
            np.array(ks, dtype=np.int64),
        )
        for (columns, bearings), ks in members.items()
    ]


_KERNEL_CONSTANTS = np.array(
    [RANGE_FLOOR, STEADY_TOLERANCE, RESPONSE_TOLERANCE, LOG_STD_FLOOR], dtype=np.float64
)


def stall_timer(
    values: FloatArray,
    times: FloatArray,
    margin: float,
    reset: BoolArray | None = None,
) -> FloatArray:
    """Seconds since ``values`` last fell ``margin`` below its best (lowest) value so far.

    Parameters
    ----------
    values, times : arrays of shape (n,)
        One run's column and sample times.
    margin : float
        A new best needs to be at least this much below the previous best.
    reset : bool array of shape (n,), optional
        After each sample marked here, the best is forgotten: the next sample is a new
        best (progress counts afresh, as after a navigator's search).

    Returns
    -------
    array of shape (n,)
        0 at the first sample (its value is the first best).
    """
    out = np.empty(values.shape[0])
    best = math.inf
    t_best = float(times[0]) if values.shape[0] else 0.0
    for i in range(values.shape[0]):
        if values[i] < best - margin:
            best, t_best = float(values[i]), float(times[i])
        out[i] = times[i] - t_best
        if reset is not None and reset[i]:
            best = math.inf
    return out


def label_timers(labels: IntArray, times: FloatArray, n_labels: int, start: float) -> FloatArray:
    """Seconds since each label was last the current one (since ``start`` if never).

    Parameters
    ----------
    labels : int array of shape (T,)
        The current label at each step (an index below ``n_labels``).
    times : array of shape (T,)
    n_labels : int
    start : float
        The run's start time.

    Returns
    -------
    array of shape (T, n_labels)
        0 in the column of the current label.
    """
    out = np.empty((labels.shape[0], n_labels))
    for j in range(n_labels):
        last = np.maximum.accumulate(np.where(labels == j, times, start))
        out[:, j] = times - last
    return out


def label_entries(labels: IntArray, label: int, hold: int) -> IntArray:
    """How many times ``label`` has been entered so far, an entry counted after ``hold`` steps.

    Parameters
    ----------
    labels : int array of shape (T,)
        The current label at each step.
    label : int
    hold : int
        An entry counts at the step where ``label`` has been the current one for ``hold``
        steps in a row.

    Returns
    -------
    int array of shape (T,)
        The number of entries up to and including each step.
    """
    out = np.empty(labels.shape[0], dtype=np.int64)
    run = count = 0
    for i in range(labels.shape[0]):
        run = run + 1 if labels[i] == label else 0
        if run == hold:
            count += 1
        out[i] = count
    return out


def hinge_basis(x: FloatArray, knots: Sequence[float]) -> FloatArray:
    """``x`` and ``max(x - k, 0)`` for each knot ``k``: a piecewise-linear basis.

    Parameters
    ----------
    x : array of shape (n, m)
    knots : sequence of float

    Returns
    -------
    array of shape (n, m * (1 + len(knots)))
        For each column of ``x``: the column, then its hinges, in knot order.
    """
    k = np.asarray(knots, dtype=np.float64)
    out = np.empty((x.shape[0], x.shape[1], 1 + k.shape[0]))
    out[:, :, 0] = x
    np.maximum(x[:, :, None] - k, 0.0, out=out[:, :, 1:])
    return out.reshape(x.shape[0], -1)


def failure_targets(
    times: FloatArray, failed: BoolArray, horizon: float, lead: float
) -> tuple[BoolArray, BoolArray]:
    """Which samples precede a marked failure by at most ``horizon`` seconds.

    Parameters
    ----------
    times : array of shape (n,)
        One run's sample times (increasing).
    failed : bool array of shape (n,)
        The samples the observer marked with a failure label.
    horizon : float
        T: a sample is positive when a failure mark lies in ``[t, t + horizon]``.
    lead : float
        Samples with a failure mark in ``[t, t + lead)`` (failing already, or about to
        within ``lead`` seconds) are left out of training: they are neither normal nor
        early enough to be a warning.

    Returns
    -------
    positive, keep : bool arrays of shape (n,)
    """
    marks = times[failed]
    if marks.size == 0:
        return np.zeros(times.shape[0], dtype=bool), np.ones(times.shape[0], dtype=bool)
    # the first mark at or after each sample
    nxt = np.searchsorted(marks, times, side="left")
    has = nxt < marks.size
    gap = np.where(has, marks[np.minimum(nxt, marks.size - 1)] - times, np.inf)
    positive = gap <= horizon
    keep = ~(gap < lead) if lead > 0 else np.ones(times.shape[0], dtype=bool)
    return positive, keep


# --------------------------------------------------------------------------- values


@dataclass(frozen=True)
class HazardField:
    """One raw-signal field of the hazard: ``agg`` of ``columns`` over the last ``window`` samples.

    At the start of a run, before ``window`` samples have arrived, the window is padded
    with copies of the run's first sample.

    ``agg`` is a name of :data:`HAZARD_AGGREGATIONS`, or of :data:`RING_AGGREGATIONS`: then
    ``columns`` are ``x``, ``y``, heading and one range column per sector, ``bearings``
    the sectors' bearings in the robot frame (radians, one per sector) and ``jump`` the
    largest per-sample excess that counts as motion (:func:`ring_excess`); or of
    :data:`SLIDE_AGGREGATIONS`: then ``columns`` are ``vx``, ``vy``, heading, a
    ground-velocity sensor's two axes (ahead, left) and one range column per sector, with
    one bearing per sector and no jump. Other fields take no bearings.
    """

    name: str
    agg: str
    columns: tuple[str, ...]
    window: int = 1
    bearings: tuple[float, ...] = ()
    jump: float = math.inf

    def __post_init__(self) -> None:
        object.__setattr__(self, "columns", tuple(self.columns))
        object.__setattr__(self, "bearings", tuple(float(b) for b in self.bearings))
        if isinstance(self.window, bool) or not isinstance(self.window, int) or self.window < 1:
            raise ConfigError(
                f"hazard field {self.name!r}: window must be a whole number of samples >= 1; "
                f"got {self.window!r}"
            )
        if self.agg not in SECTOR_LEADS:
            check_aggregation(
                "hazard field", self.name, self.agg, self.columns, HAZARD_AGGREGATIONS
            )
            if self.bearings or self.jump != math.inf:
                raise ConfigError(
                    f"hazard field {self.name!r}: bearings and jump belong to ring "
                    f"aggregations {sorted(SECTOR_LEADS)}, not {self.agg!r}"
                )
            return
        n = len(self.columns) - SECTOR_LEADS[self.agg]
        if n < 1 or len(self.bearings) != n:
            lead = "x, y, heading" if self.agg in RING_AGGREGATIONS else (
                "vx, vy, heading, the ground velocity ahead and to the left"
            )  # fmt: skip
            raise ConfigError(
                f"hazard field {self.name!r}: ring aggregation {self.agg!r} takes {lead} "
                "and one range column per sector, with one bearing per sector; got "
                f"columns {list(self.columns)} and {len(self.bearings)} bearings"
            )
        if not all(math.isfinite(b) for b in self.bearings):
            raise ConfigError(f"hazard field {self.name!r}: bearings must be finite radians")
        if self.agg in SLIDE_AGGREGATIONS and self.jump != math.inf:
            raise ConfigError(
                f"hazard field {self.name!r}: slide aggregation {self.agg!r} takes no jump"
            )
        if not (isinstance(self.jump, int | float) and self.jump > 0):
            raise ConfigError(
                f"hazard field {self.name!r}: jump must be a positive number (or inf); "
                f"got {self.jump!r}"
            )

    def function(self) -> Callable[..., FloatArray]:
        """The field as a function of its columns' windows, each ``(R, w)``, to ``(R,)``."""
        if self.agg not in SECTOR_LEADS:
            return HAZARD_AGGREGATIONS[self.agg][1]
        agg, bearings, jump = self.agg, np.asarray(self.bearings), float(self.jump)
        if agg in SLIDE_AGGREGATIONS:

            def slide(
                vx: FloatArray,
                vy: FloatArray,
                theta: FloatArray,
                ahead: FloatArray,
                left: FloatArray,
                *sectors: FloatArray,
            ) -> Any:
                rings = np.stack(sectors, axis=1)
                return slide_field(agg, vx, vy, theta, ahead, left, rings, bearings)

            return slide

        def ring(x: FloatArray, y: FloatArray, theta: FloatArray, *sectors: FloatArray) -> Any:
            return ring_field(agg, x, y, theta, np.stack(sectors, axis=1), bearings, jump)

        return ring

    def to_mapping(self) -> dict[str, Any]:
        """JSON-ready form (``bearings`` and ``jump`` only for a ring or slide field; ``inf``
        as None)."""
        out: dict[str, Any] = {
            "name": self.name,
            "agg": self.agg,
            "columns": list(self.columns),
            "window": self.window,
        }
        if self.agg in SECTOR_LEADS:
            out["bearings"] = list(self.bearings)
            out["jump"] = None if math.isinf(self.jump) else self.jump
        return out

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any]) -> HazardField:
        """Build from :meth:`to_mapping`'s output."""
        jump = table.get("jump")
        return cls(
            str(table["name"]),
            str(table["agg"]),
            tuple(table["columns"]),
            table["window"],
            tuple(table.get("bearings", ())),
            math.inf if jump is None else float(jump),
        )


@dataclass(frozen=True)
class StallTimer:
    """Seconds since ``column`` last reached a new minimum by at least ``margin``.

    With ``reset_label``, the minimum is forgotten at every window the belief's most
    probable state is interpreted as that label: progress then counts afresh from the
    first sample after it (the navigator restarts its own progress clock after a search).
    With ``reset_after`` too, it is forgotten only once the belief leaves the label: the
    timer runs on through the label and restarts at the first window after it, as the
    navigator's progress clock runs on through a search (and can give up in one) and
    restarts when the search ends. With ``settle`` above 1 it restarts only at the
    ``settle``-th window in a row out of the label, so that a belief that breaks one long
    search into pieces (gaps of a few seconds) does not restart it at every gap.
    """

    column: str
    margin: float = 0.0
    reset_label: str | None = None
    reset_after: bool = False
    settle: int = 1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.margin) and self.margin >= 0):
            raise ConfigError(
                f"stall timer {self.column!r}: margin must be a finite number >= 0; "
                f"got {self.margin!r}"
            )
        if self.reset_label is not None and not (
            isinstance(self.reset_label, str) and self.reset_label
        ):
            raise ConfigError(
                f"stall timer {self.column!r}: reset_label must be a label name or None; "
                f"got {self.reset_label!r}"
            )
        if not isinstance(self.reset_after, bool) or (
            self.reset_after and self.reset_label is None
        ):
            raise ConfigError(
                f"stall timer {self.column!r}: reset_after must be true or false, and true "
                f"only with a reset_label; got {self.reset_after!r}"
            )
        if (
            isinstance(self.settle, bool)
            or not isinstance(self.settle, int)
            or self.settle < 1
            or (self.settle > 1 and not self.reset_after)
        ):
            raise ConfigError(
                f"stall timer {self.column!r}: settle must be a whole number of windows >= 1, "
                f"above 1 only with reset_after; got {self.settle!r}"
            )

    @property
    def key(self) -> str:
        """The timer's name in the hazard's feature names."""
        if self.reset_label is None:
            return self.column
        if self.reset_after:
            settle = f",settle={self.settle}" if self.settle > 1 else ""
            return f"{self.column},reset_after={self.reset_label}{settle}"
        return f"{self.column},reset={self.reset_label}"

    def resets(self, labels: IntArray, code: int) -> BoolArray:
        """The windows after which the minimum is forgotten, given each window's label.

        ``code`` is ``reset_label``'s index: every window of it, or with ``reset_after``
        the window before the ``settle``-th in a row out of it after a run of it (with
        ``settle`` 1, the last window of each run: the next is the first after it).
        """
        mark = labels == code
        if not self.reset_after:
            return np.asarray(mark)
        k = self.settle
        seen = np.concatenate([[0], np.cumsum(mark)])  # seen[i]: label windows before i
        restart = np.zeros(mark.shape[0], dtype=bool)  # the window the timer restarts at
        w = np.arange(k, mark.shape[0])
        restart[k:] = mark[w - k] & (seen[w + 1] == seen[w - k + 1])
        return np.asarray(np.append(restart[1:], False))


@dataclass(frozen=True)
class LabelCount:
    """How many times the belief has entered ``label`` since the run started.

    An entry counts once the belief's most probable state has been interpreted as
    ``label`` for ``hold`` windows in a row (a flicker shorter than that is not an
    entry). The features are the count and, for each ``k`` in ``at_least``, the
    indicator ``count >= k`` (e.g. a navigator that gives up at its fourth dead end),
    and for each label ``d`` in ``during`` that indicator times the belief in ``d`` (the
    belief summed over the states interpreted as ``d``): a linear model cannot form
    "after the third search, hesitating again" from the two alone.
    """

    label: str
    hold: int = 1
    at_least: tuple[int, ...] = ()
    during: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "at_least", tuple(self.at_least))
        object.__setattr__(self, "during", tuple(self.during))
        if not all(isinstance(d, str) and d for d in self.during):
            raise ConfigError(
                f"label count {self.label!r}: during must be label names; got {self.during!r}"
            )
        if not (isinstance(self.label, str) and self.label):
            raise ConfigError(f"label count: label must be a label name; got {self.label!r}")
        if isinstance(self.hold, bool) or not isinstance(self.hold, int) or self.hold < 1:
            raise ConfigError(
                f"label count {self.label!r}: hold must be a whole number of windows >= 1; "
                f"got {self.hold!r}"
            )
        ks = list(self.at_least)
        if any(isinstance(k, bool) or not isinstance(k, int) or k < 1 for k in ks) or ks != sorted(
            set(ks)
        ):
            raise ConfigError(
                f"label count {self.label!r}: at_least must be increasing whole numbers >= 1; "
                f"got {self.at_least!r}"
            )

    @property
    def key(self) -> str:
        """The count's name in the hazard's feature names."""
        return f"{self.label},hold={self.hold}"


@dataclass(frozen=True)
class HazardSpec:
    """The hazard's task-specific inputs: raw-signal fields, stall timers, label counts.

    ``deadlines`` are extra hinge knots (seconds) on the time since the run started,
    beyond the estimator's ``timer_knots`` (a task whose runs end at a fixed timeout).
    The empty spec (the default) uses only what the monitor has from the model.
    """

    fields: tuple[HazardField, ...] = ()
    stall: tuple[StallTimer, ...] = ()
    counts: tuple[LabelCount, ...] = ()
    deadlines: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "fields", tuple(self.fields))
        object.__setattr__(self, "stall", tuple(self.stall))
        object.__setattr__(self, "counts", tuple(self.counts))
        object.__setattr__(self, "deadlines", tuple(float(d) for d in self.deadlines))
        d = list(self.deadlines)
        if any(not math.isfinite(k) or k <= 0 for k in d) or d != sorted(set(d)):
            raise ConfigError(
                f"hazard spec: deadlines must be increasing positive seconds; got {d}"
            )
        keys = [c.key for c in self.counts]
        repeated = sorted({k for k in keys if keys.count(k) > 1})
        if repeated:
            raise ConfigError(f"label counts must differ in label or hold; repeated: {repeated}")
        names = [f.name for f in self.fields]
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise ConfigError(f"hazard field names must be unique; repeated: {repeated}")
        keys = [s.key for s in self.stall]
        repeated = sorted({k for k in keys if keys.count(k) > 1})
        if repeated:
            raise ConfigError(
                f"stall timers must differ in column or reset label; repeated: {repeated}"
            )

    @property
    def raw_columns(self) -> tuple[str, ...]:
        """Every raw column the spec reads, in first-use order."""
        used = [c for f in self.fields for c in f.columns] + [s.column for s in self.stall]
        return tuple(dict.fromkeys(used))

    @property
    def window(self) -> int:
        """The longest field window (1 without fields)."""
        return max((f.window for f in self.fields), default=1)

    def to_mapping(self) -> dict[str, Any]:
        """JSON-ready form (see :meth:`from_mapping`)."""
        return {
            "fields": [f.to_mapping() for f in self.fields],
            "stall": [
                {"column": s.column, "margin": s.margin, "reset_label": s.reset_label}
                | ({"reset_after": True} if s.reset_after else {})
                | ({"settle": s.settle} if s.settle > 1 else {})
                for s in self.stall
            ],
            "counts": [
                {
                    "label": c.label,
                    "hold": c.hold,
                    "at_least": list(c.at_least),
                    "during": list(c.during),
                }
                for c in self.counts
            ],
            "deadlines": list(self.deadlines),
        }

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any]) -> HazardSpec:
        """Build from :meth:`to_mapping`'s output (or the same table in a config file)."""
        unknown = set(table) - {"fields", "stall", "counts", "deadlines"}
        if unknown:
            raise ConfigError(
                f"hazard spec: unknown keys {sorted(unknown)}; expected fields, stall, "
                "counts, deadlines"
            )
        try:
            fields = tuple(HazardField.from_mapping(f) for f in table.get("fields", ()))
            stall = tuple(
                StallTimer(
                    str(s["column"]),
                    float(s["margin"]),
                    None if s.get("reset_label") is None else str(s["reset_label"]),
                    s.get("reset_after", False),
                    s.get("settle", 1),
                )
                for s in table.get("stall", ())
            )
            counts = tuple(
                LabelCount(
                    str(c["label"]),
                    c["hold"],
                    tuple(c["at_least"]),
                    tuple(str(d) for d in c.get("during", ())),
                )
                for c in table.get("counts", ())
            )
            deadlines = tuple(float(d) for d in table.get("deadlines", ()))
        except (KeyError, TypeError, ValueError) as err:
            raise ConfigError(
                "hazard spec: each field needs name, agg, columns, window, each stall "
                "timer column, margin and each label count label, hold, at_least "
                f"({type(err).__name__}: {err})"
            ) from err
        return cls(fields, stall, counts, deadlines)


RING_JUMP = 0.3
"""The navigation spec's ring ``jump``: 0.3 m per sample (1.5 m/s at 5 Hz), faster than any
walker (0.7–1.3 m/s) with the robot's 0.4 m/s accounted for; a larger fall is a sector's
minimum switching to another obstacle."""


def navigation_hazard_spec(
    commands: bool = True,
    ring: bool = False,
    ring_sectors: int = 12,
    stuck: bool = True,
    ground: bool = False,
    ground_velocity: bool = False,
    no_return: bool = False,
    goal_clearance: bool = False,
) -> HazardSpec:
    """Raw-signal fields of the navigation task for the hazard (docs/monitoring.md).

    Laser summaries the model's spec does not read (mean, left and right ranges), range
    slopes over 1 s, contact rates (speed over the front and minimum ranges), the same on
    a steady course, how steady the turn rate is, the fall of each sector's range beyond
    the distance travelled, held over 0.4 s and 0.8 s (something moving at the robot),
    and stall timers on the distance to the goal (no progress by 0.3 m, as the navigator
    counts it before it gives up), one of them restarted after each search as the
    navigator restarts its own.

    Parameters
    ----------
    commands : bool
        Also compare the velocity commands with the motion (``cmd_v``, ``cmd_omega``, the
        optional command columns of docs/input-format.md): a commanded turn the base does
        not follow over 1 s and 2 s, and a speed above the command over 1 s and 2 s (a
        drive that ignores its commands). Without them the spec reads only the 16 raw
        variables.
    ring : bool
        Also read an all-round range ring, ``ring_0 … ring_{n-1}`` (``n = ring_sectors``
        equal sectors, ``ring_0`` ahead, then counter-clockwise; the optional ring
        columns of docs/input-format.md): the nearest range all round, each sector's
        range falling faster than the robot's own motion explains, held over 0.4 s and
        0.8 s (per sector), its median over 2 s, held in some sector over 0.8 s, and the
        inverse time to contact at that excess over 1 s and 2 s.
    ring_sectors : int
        The ring's sector count.
    stuck : bool
        Also count the belief's entries into ``search`` (held 3 windows; indicators of a
        second and a third, alone and times the belief in ``hesitation``: the navigator
        gives up at its fourth dead end, which it finds hesitating) and hinge the elapsed
        time at 100 s and 110 s (it gives up at 120 s).
    ground : bool
        Also compare the odometry's speed with a ground-speed sensor's, ``ground_speed``
        (an optical-flow sensor looking at the floor; the optional column of
        docs/input-format.md): their mean gap over 1 s and 2 s, which a wheel slip opens,
        and the inverse time to contact at the ground speed beyond the odometry's, ahead
        (held 0.6 s and 1 s) and at the nearest range (1 s): a base sliding on into
        something.
    ground_velocity : bool
        Also compare the odometry's velocity with a two-axis ground-velocity sensor's in
        the robot frame, ``ground_forward`` and ``ground_left`` (the optional columns of
        docs/input-format.md): the mean gap ahead and to the left over 1 s and 2 s, and,
        with ``ring``, the inverse time to contact at the speed the base closes on some
        sector beyond what its wheels say, held 0.6 s and 1 s (``slide_contact``): a
        slipping base that has turned while sliding on, into what lies beside or behind
        it. (``slide_braking`` added nothing in the failure benchmark; docs/monitoring.md.)
    no_return : bool
        Also read the laser's health, ``laser_no_return`` (the share of its beams that
        returned nothing; the optional column of docs/input-format.md): its level and its
        rise over 0.6 s and 1 s. A failing laser loses beams at random, so the minima of
        the scan summaries stay true until nearly all are gone, while the share rises from
        the first lost beams.
    goal_clearance : bool
        With ``ring``, also read how far beyond the goal the ring sees straight ahead,
        ``ring_0 - goal_dist``: a navigator whose laser has gone blind heads straight for
        the goal, and reaches it when nothing stands nearer on that line.

    Raises
    ------
    ConfigError
        If ``ring_sectors`` is not a whole number >= 1, or ``goal_clearance`` is asked
        for without ``ring``.
    """
    f = HazardField
    if goal_clearance and not ring:
        raise ConfigError("goal_clearance reads the ring: ask for ring=True with it")
    fields = [
        f("laser_mean", "last", ("laser_mean",)),
        f("laser_left", "min", ("laser_left",), 5),
        f("laser_right", "min", ("laser_right",), 5),
        f("laser_min", "last", ("laser_min",)),
        f("laser_front", "last", ("laser_front",)),
        f("min_slope", "slope", ("laser_min",), 5),
        f("front_slope", "slope", ("laser_front",), 5),
        f("left_slope", "slope", ("laser_left",), 5),
        f("right_slope", "slope", ("laser_right",), 5),
        f("speed", "norm_mean", ("vx", "vy"), 1),
        f("turn_steadiness", "log_std", ("omega",), 10),
        f("front_contact", "contact_rate", ("laser_front", "vx", "vy")),
        f("min_contact", "contact_rate", ("laser_min", "vx", "vy")),
        f("front_contact_steady", "steady_contact_rate", ("laser_front", "vx", "vy", "omega"), 10),
        f("min_contact_steady", "steady_contact_rate", ("laser_min", "vx", "vy", "omega"), 10),
    ]
    for sector in ("min", "front", "left", "right"):
        for w in (3, 5):
            fields.append(
                f(f"{sector}_closing_{w}", "closing_excess", (f"laser_{sector}", "dist"), w)
            )
    if commands:
        fields += [
            f("turn_unfollowed_5", "unfollowed", ("cmd_omega", "omega"), 5),
            f("turn_unfollowed_10", "unfollowed", ("cmd_omega", "omega"), 10),
            f("overspeed_5", "overspeed", ("cmd_v", "vx", "vy"), 5),
            f("overspeed_10", "overspeed", ("cmd_v", "vx", "vy"), 10),
        ]
    if ring:
        if isinstance(ring_sectors, bool) or not isinstance(ring_sectors, int) or ring_sectors < 1:
            raise ConfigError(f"ring_sectors must be a whole number >= 1; got {ring_sectors!r}")
        sectors = tuple(f"ring_{k}" for k in range(ring_sectors))
        centres = 2.0 * math.pi * np.arange(ring_sectors) / ring_sectors
        bearings = tuple(float(b) for b in (centres + math.pi) % (2.0 * math.pi) - math.pi)
        cols = ("x", "y", "theta", *sectors)

        def ring_field_(name: str, agg: str, window: int) -> HazardField:
            return HazardField(name, agg, cols, window, bearings, RING_JUMP)

        fields += [
            ring_field_("ring_nearest", "ring_nearest", 1),
            ring_field_("ring_closing_3", "ring_closing", 3),
            ring_field_("ring_closing_5", "ring_closing", 5),
            ring_field_("ring_closing_median_10", "ring_closing_median", 10),
            ring_field_("ring_closing_any_5", "ring_closing_any", 5),
            ring_field_("ring_contact_5", "ring_contact", 5),
            ring_field_("ring_contact_10", "ring_contact", 10),
        ]
        if goal_clearance:
            fields.append(f("goal_clearance", "last_difference", ("ring_0", "goal_dist")))
    if ground:
        fields += [
            f("ground_gap_5", "speed_gap", ("ground_speed", "vx", "vy"), 5),
            f("ground_gap_10", "speed_gap", ("ground_speed", "vx", "vy"), 10),
            f("slide_front_3", "excess_contact", ("laser_front", "ground_speed", "vx", "vy"), 3),
            f("slide_front_5", "excess_contact", ("laser_front", "ground_speed", "vx", "vy"), 5),
            f("slide_min_5", "excess_contact", ("laser_min", "ground_speed", "vx", "vy"), 5),
        ]
    if ground_velocity:
        fields += [
            f(f"{axis}_gap_{w}", f"{axis}_gap", (column, "vx", "vy", "theta"), w)
            for axis, column in (("forward", "ground_forward"), ("lateral", "ground_left"))
            for w in (5, 10)
        ]
        if ring:
            slide_cols = ("vx", "vy", "theta", "ground_forward", "ground_left", *sectors)
            fields += [
                HazardField(f"slide_contact_{w}", "slide_contact", slide_cols, w, bearings)
                for w in (3, 5)
            ]
    if no_return:
        fields += [
            f("no_return", "last", ("laser_no_return",)),
            f("no_return_slope_3", "slope", ("laser_no_return",), 3),
            f("no_return_slope_5", "slope", ("laser_no_return",), 5),
        ]
    counts: tuple[LabelCount, ...] = ()
    deadlines: tuple[float, ...] = ()
    if stuck:
        counts = (LabelCount("search", hold=3, at_least=(2, 3), during=("hesitation",)),)
        deadlines = (100.0, 110.0)
    return HazardSpec(
        fields=tuple(fields),
        stall=(StallTimer("goal_dist", 0.3), StallTimer("goal_dist", 0.3, "search")),
        counts=counts,
        deadlines=deadlines,
    )


def _check_reset_labels(spec: HazardSpec, label_names: Sequence[str]) -> None:
    unknown = [s.reset_label for s in spec.stall if s.reset_label not in (None, *label_names)]
    unknown += [c.label for c in spec.counts if c.label not in label_names]
    unknown += [d for c in spec.counts for d in c.during if d not in label_names]
    if unknown:
        raise ConfigError(
            f"stall timers reset on (or label counts count) labels {unknown}, which are not "
            "in the model's label set "
            f"{list(label_names)}"
        )


# --------------------------------------------------------------------------- the model's side


def model_digest(model: BehaviourModel) -> str:
    """SHA-256 of what the hazard's features depend on in a fitted model.

    The learned parameters (the field levels' too), the feature normalisation, the
    characteristic vectors, the state labels and interpretation, the label set and the
    feature spec. A model saved and loaded again has the same digest; another model (or
    the same data refitted with another seed) has another.
    """
    model._check_fitted()
    h = hashlib.sha256()
    arrays: tuple[npt.NDArray[Any], ...] = (
        model.params_.startprob,
        model.params_.transmat,
        model.params_.emissionprob,
        model.features_.mean_,
        model.features_.scale_,
        model.map_.characteristic_vectors,
        np.asarray(model.state_space_.ab, dtype=np.int64),
        np.asarray(model.interpretation_, dtype=np.int64),
    )
    levels = getattr(model, "levels_", None)
    if levels is not None:  # a model without levels keeps the digest it always had
        arrays += (levels.edges, levels.emissionprob, np.array([levels.weight, levels.item_weight]))
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    text = json.dumps(
        [model.label_set_.to_mapping(), model.features_.spec_.to_mapping()], sort_keys=True
    )
    h.update(text.encode())
    return h.hexdigest()


@dataclass(frozen=True, eq=False)
class _ModelView:
    """The arrays of a fitted model the hazard's features need (built once)."""

    transmat: FloatArray
    startprob: FloatArray
    frames: FloatArray  # (M + 2, N): emission probability of each evidence item per state
    interpretation: IntArray  # (N,): interpreted label per state, -1 for supplementary
    beliefs: FloatArray  # (N, L + 1 + n_within): the grouping, then the forecasts
    n_groups: int  # L + 1: state -> interpreted label, s_end -> "ended"
    mean: FloatArray
    scale: FloatArray
    n_evidence: int
    window: int
    model_columns: tuple[str, ...]


def _model_view(
    model: BehaviourModel, failure_labels: Sequence[str], horizons: Sequence[int]
) -> _ModelView:
    params = model.params_
    n = params.n_states
    label_set = model.label_set_
    n_labels = len(label_set.all)
    interp = np.asarray(model.interpretation_, dtype=np.int64)
    grouping = np.zeros((n, n_labels + 1))
    for s in range(1, n - 1):
        if interp[s] >= 0:
            grouping[s, interp[s]] = 1.0
    grouping[n - 1, n_labels] = 1.0
    ab = np.asarray(model.state_space_.ab, dtype=np.int64)
    columns = []
    for label in failure_labels:
        code = label_set.index(label)
        states = np.array([s for s in range(1, n - 1) if ab[s] == code], dtype=np.int64)
        hit = np.zeros(n)
        hit[states] = 1.0
        absorbing = absorbing_transmat(params.transmat, states)
        for k in horizons:
            columns.append(np.linalg.matrix_power(absorbing, int(k)) @ hit)
    within = np.ascontiguousarray(np.column_stack(columns)) if columns else np.zeros((n, 0))
    spec = model.features_.spec_
    return _ModelView(
        transmat=params.transmat,
        startprob=params.startprob,
        frames=np.ascontiguousarray(params.emissionprob.T),
        interpretation=interp,
        beliefs=np.ascontiguousarray(np.concatenate([grouping, within], axis=1)),
        n_groups=n_labels + 1,
        mean=model.features_.mean_,
        scale=model.features_.scale_,
        n_evidence=model.map_.n_evidence,
        window=spec.window,
        model_columns=spec.raw_columns,
    )


# --------------------------------------------------------------------------- the estimator


class FailureHazard:
    """P(a failure within the next ``horizon_s`` seconds), learned on top of the monitor.

    Parameters
    ----------
    horizon_s : float
        T: a window is a positive example when the observer marked a failure label at
        most this many seconds after it.
    lead_s : float
        Windows less than this many seconds before a marked failure (or during it) are
        left out of training: they are neither normal running nor an early warning.
    failure_labels : sequence of str, optional
        The failure labels; default the label set's ``undesired`` labels (as the monitor
        watches them).
    spec : HazardSpec, optional
        Raw-signal fields and stall timers; default none (the monitor's quantities only).
        :func:`navigation_hazard_spec` is the navigation task's.
    horizons : sequence of int
        The ``k`` (windows) of the forecast features P(failure label within k).
    timer_knots : sequence of float
        Knots (seconds) of the hinge basis of every timer.
    timer_cap : float
        Timers stop counting at this many seconds.
    z_clip : float
        The window's z-scores are clipped to ``[-z_clip, z_clip]``.
    recent_window : int
        Windows averaged in the recent log-likelihood feature.
    C : float
        Inverse L2 regularisation strength of the logistic regression.
    class_weight : {None, "balanced"}
        Passed to scikit-learn's ``LogisticRegression`` (or its gradient-boosted trees).
    max_iter : int
        Iterations of the solver (lbfgs).
    classifier : {"logistic", "trees"}
        What turns the feature vector into the hazard: logistic regression (4 arrays), or
        gradient-boosted trees (scikit-learn's ``HistGradientBoostingClassifier``, kept
        as a :class:`~introspect.trees.TreeEnsemble`), which need many failing runs but
        then flag more (docs/monitoring.md, "Gradient-boosted trees on 1,000 runs").
    n_trees, max_leaf_nodes, learning_rate, min_samples_leaf : int, int, float, int
        The trees' boosting iterations, leaves per tree, shrinkage and smallest leaf
        (windows); used with ``classifier="trees"`` only.
    random_state : int or None
        Seed; the solver's own seed is drawn from it.

    Attributes
    ----------
    coef_ : array of shape (n_features,), or None
        Logistic-regression weights on the standardised features (None with trees).
    intercept_ : float or None
    trees_ : TreeEnsemble or None
        The gradient-boosted trees on the raw feature rows (None with logistic
        regression).
    mean_, scale_ : arrays of shape (n_features,)
        The standardisation fitted on the training windows.
    feature_names_ : tuple of str
    failure_labels_ : tuple of str
    spec_ : HazardSpec
    label_names_ : tuple of str
        The model's label set (``LabelSet.all``).
    model_fields_ : tuple of str
        The model's feature-spec field names.
    model_digest_ : str
        :func:`model_digest` of the model the hazard was fitted on; the monitor refuses
        another model.
    n_features_in_ : int
    n_windows_, n_positive_ : int
        Training windows used, and how many of them were positive.
    alarm_threshold_ : float or None
        The warning threshold :meth:`calibrate` chose on held-out runs for a false-alarm
        budget (``None`` until then); ``introspect monitor`` warns at it by default.
    alarm_max_false_alarms_ : float or None
        The budget it was chosen for, false alarms per 10 minutes.
    alarm_max_warning_share_ : float or None
        The largest share of normal running the warning could be on when it was chosen.
    alarm_confidence_ : float or None
        How sure the budget had to be to hold on new runs when it was chosen
        (:meth:`~introspect.alarms.AlarmScore.false_alarm_bound`; 0.5, the rate itself).
    alarm_hold_s_ : float or None
        The hold chosen with the threshold, seconds the warning stays on after the hazard
        last reached it (:func:`~introspect.alarms.hold_alarms`; ``None`` until then).

    Notes
    -----
    The feature vector at window ``t`` of a run, in :attr:`feature_names_` order:

    1. the filtered belief summed by interpreted label (over ``LabelSet.all``), plus
       the belief in ``s_end``;
    2. ``log(P(failure label f within k windows) + 1e-6)`` for each failure label and
       each ``k`` in ``horizons``, the monitor's forecast with f's states absorbing;
    3. the model's z-scored window features, clipped to ``±z_clip``;
    4. the step log-likelihood ``log P(e_t | past)`` (clipped at
       :data:`STEP_LOG_LIKELIHOOD_FLOOR`) and its mean over the last ``recent_window``
       windows;
    5. timers in seconds, each capped at ``timer_cap`` and expanded by
       :func:`hinge_basis` over ``timer_knots``: time since the run's first sample, the
       spec's stall timers, and for each label the time since the belief's most probable
       state was last interpreted as that label (since the run's start if never);
    6. the spec's raw-signal fields.

    Each is standardised with the training statistics; the hazard is
    ``sigmoid(w · x + b)``, or with trees ``sigmoid`` of the trees' summed log-odds on the
    unstandardised row. While the monitor warms up (no window yet) the hazard is 0.
    """

    def __init__(
        self,
        horizon_s: float = 8.0,
        lead_s: float = 2.0,
        failure_labels: Sequence[str] | None = None,
        spec: HazardSpec | None = None,
        horizons: Sequence[int] = (10, 25, 50),
        timer_knots: Sequence[float] = (10.0, 20.0, 30.0, 40.0),
        timer_cap: float = 120.0,
        z_clip: float = 10.0,
        recent_window: int = 25,
        C: float = 0.1,
        class_weight: str | None = None,
        max_iter: int = 2000,
        random_state: int | None = None,
        classifier: str = "logistic",
        n_trees: int = 400,
        max_leaf_nodes: int = 31,
        learning_rate: float = 0.05,
        min_samples_leaf: int = 100,
    ) -> None:
        self.horizon_s = horizon_s
        self.lead_s = lead_s
        self.failure_labels = failure_labels
        self.spec = spec
        self.horizons = horizons
        self.timer_knots = timer_knots
        self.timer_cap = timer_cap
        self.z_clip = z_clip
        self.recent_window = recent_window
        self.C = C
        self.class_weight = class_weight
        self.max_iter = max_iter
        self.random_state = random_state
        self.classifier = classifier
        self.n_trees = n_trees
        self.max_leaf_nodes = max_leaf_nodes
        self.learning_rate = learning_rate
        self.min_samples_leaf = min_samples_leaf

    _PARAMS = (
        "horizon_s",
        "lead_s",
        "failure_labels",
        "spec",
        "horizons",
        "timer_knots",
        "timer_cap",
        "z_clip",
        "recent_window",
        "C",
        "class_weight",
        "max_iter",
        "random_state",
        "classifier",
        "n_trees",
        "max_leaf_nodes",
        "learning_rate",
        "min_samples_leaf",
    )

    def get_params(self) -> dict[str, Any]:
        """The hyperparameters, as given to ``__init__``."""
        return {name: getattr(self, name) for name in self._PARAMS}

    # ------------------------------------------------------------------ checks

    def _validate(self) -> None:
        if not (math.isfinite(self.horizon_s) and self.horizon_s > 0):
            raise ConfigError(
                f"horizon_s must be a positive number of seconds; got {self.horizon_s}"
            )
        if not (math.isfinite(self.lead_s) and 0 <= self.lead_s < self.horizon_s):
            raise ConfigError(
                f"lead_s must be in [0, horizon_s) = [0, {self.horizon_s}); got {self.lead_s}"
            )
        if not all(isinstance(k, int | np.integer) and k >= 1 for k in self.horizons):
            raise ConfigError(
                f"horizons must be whole numbers of windows >= 1; got {self.horizons}"
            )
        knots = list(self.timer_knots)
        if any(not math.isfinite(k) or k <= 0 for k in knots) or knots != sorted(set(knots)):
            raise ConfigError(
                f"timer_knots must be increasing positive seconds; got {self.timer_knots}"
            )
        if not (math.isfinite(self.timer_cap) and self.timer_cap > 0):
            raise ConfigError(f"timer_cap must be positive seconds; got {self.timer_cap}")
        if not (math.isfinite(self.z_clip) and self.z_clip > 0):
            raise ConfigError(f"z_clip must be positive; got {self.z_clip}")
        if int(self.recent_window) < 1:
            raise ConfigError(f"recent_window must be at least 1 window; got {self.recent_window}")
        if not (math.isfinite(self.C) and self.C > 0):
            raise ConfigError(f"C must be positive; got {self.C}")
        if self.class_weight not in (None, "balanced"):
            raise ConfigError(f"class_weight must be None or 'balanced'; got {self.class_weight!r}")
        if int(self.max_iter) < 1:
            raise ConfigError(f"max_iter must be at least 1; got {self.max_iter}")
        if self.classifier not in CLASSIFIERS:
            raise ConfigError(
                f"classifier must be one of {list(CLASSIFIERS)}; got {self.classifier!r}"
            )
        for name, least in (("n_trees", 1), ("max_leaf_nodes", 2), ("min_samples_leaf", 1)):
            value = getattr(self, name)
            if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < least:
                raise ConfigError(f"{name} must be a whole number >= {least}; got {value!r}")
        rate = self.learning_rate
        if not (isinstance(rate, int | float) and math.isfinite(rate) and 0 < rate <= 1):
            raise ConfigError(f"learning_rate must be in (0, 1]; got {rate!r}")

    def _check_fitted(self) -> None:
        if not hasattr(self, "model_digest_"):
            raise NotFittedError("FailureHazard is not fitted; call fit(model, runs) first")

    def _check_model(self, model: BehaviourModel) -> None:
        self._check_fitted()
        digest = model_digest(model)
        if digest != self.model_digest_:
            raise ConfigError(
                "the hazard was fitted on another behaviour model (model digest "
                f"{self.model_digest_[:12]}…, this model's is {digest[:12]}…); fit the "
                "hazard on this model, or load the model it was fitted with"
            )

    @staticmethod
    def _failure_labels(label_set: LabelSet, wanted: Sequence[str] | None) -> tuple[str, ...]:
        labels = label_set.undesired if wanted is None else tuple(wanted)
        if not labels:
            raise ConfigError(
                "the hazard needs failure labels: the label set declares no undesired "
                "labels; pass failure_labels=[...]"
            )
        unknown = [u for u in labels if u not in label_set.names]
        if unknown:
            raise ConfigError(
                f"failure labels {unknown} are not in the model's label set {list(label_set.names)}"
            )
        return labels

    # ------------------------------------------------------------------ features

    def _feature_names(self) -> tuple[str, ...]:
        names = [f"belief[{label}]" for label in self.label_names_]
        names.append(f"belief[{ENDED_KEY}]")
        names += [
            f"log_p_within[{label},k={k}]" for label in self.failure_labels_ for k in self.horizons_
        ]
        names += [f"z[{field}]" for field in self.model_fields_]
        names += ["log_likelihood_step", "log_likelihood_recent"]
        timers = ["elapsed"]
        timers += [f"stall[{s.key}]" for s in self.spec_.stall]
        timers += [f"since[{label}]" for label in self.label_names_]
        for timer in timers:
            names.append(f"{timer}")
            names += [f"{timer}>{k:g}s" for k in self.timer_knots_]
        names += [f"deadline[elapsed>{k:g}s]" for k in self.spec_.deadlines]
        for c in self.spec_.counts:
            names.append(f"count[{c.key}]")
            names += [f"count[{c.key}]>={k}" for k in c.at_least]
            names += [f"count[{c.key}]>={k}&belief[{d}]" for k in c.at_least for d in c.during]
        names += [f"field[{f.name}]" for f in self.spec_.fields]
        return tuple(names)

    def _assemble(
        self,
        view: _ModelView,
        belief: FloatArray,
        z: FloatArray,
        step_ll: FloatArray,
        recent_ll: FloatArray,
        timers: FloatArray,
        counts: FloatArray,
        fields: FloatArray,
    ) -> FloatArray:
        """The feature rows (R, n_features) from the monitor's quantities of R windows.

        ``timers`` (R, n_timers) starts with the elapsed time; ``counts`` (R, n_counts)
        holds the label counts of the spec.
        """
        out = np.empty((belief.shape[0], self.n_features_in_))

        def rows(x: npt.ArrayLike) -> FloatArray:
            return np.ascontiguousarray(x, dtype=np.float64)

        g, nb = view.n_groups, view.beliefs.shape[1]
        projected = belief @ view.beliefs
        out[:, :g] = projected[:, :g]
        np.clip(projected[:, g:], 0.0, 1.0, out=out[:, g:nb])
        out[:, g:nb] += 1e-6
        np.log(out[:, g:nb], out=out[:, g:nb])
        _hazard_kernels.assemble_into(
            out,
            nb,
            rows(z),
            float(self.z_clip),
            rows(step_ll),
            rows(recent_ll),
            rows(timers),
            float(self.timer_cap),
            self._knots,
            self._deadlines,
            rows(counts),
            self._count_levels,
            self._level_ends,
            self._count_during,
            self._during_ends,
            rows(fields),
        )
        return out

    def _decision(self, features: FloatArray) -> FloatArray:
        """The hazard of feature rows (R, n_features): ``sigmoid(w · standardised + b)``,
        or of the trees' log-odds."""
        if self.trees_ is not None:
            return np.asarray(expit(self.trees_.decision(features)), dtype=np.float64)
        return np.asarray(expit(features @ self._weights + self._bias), dtype=np.float64)

    def _prepare(self) -> None:
        """The arrays :meth:`_assemble` needs from the settings and the spec."""
        self._knots = np.asarray(self.timer_knots_, dtype=np.float64)
        self._deadlines = np.asarray(self.spec_.deadlines, dtype=np.float64)
        counts = self.spec_.counts
        # each count's levels, and the columns of the belief summed by label (the first
        # block of the features) its indicators multiply, all counts' end to end
        self._count_levels = np.array([k for c in counts for k in c.at_least], dtype=np.float64)
        self._level_ends = np.cumsum([len(c.at_least) for c in counts], dtype=np.int64)
        self._count_during = np.array(
            [self.label_names_.index(d) for c in counts for d in c.during], dtype=np.int64
        )
        self._during_ends = np.cumsum([len(c.during) for c in counts], dtype=np.int64)

    def _fold(self) -> None:
        self._prepare()
        if self.coef_ is not None and self.intercept_ is not None:
            self._weights = np.ascontiguousarray(self.coef_ / self.scale_)
            self._bias = float(self.intercept_ - self.mean_ @ self._weights)

    def _run_features(
        self,
        view: _ModelView,
        run: Trajectory,
        where: Mapping[str, int],
        belief: FloatArray,
        step_ll: FloatArray,
        model_spec: FeatureSpec,
    ) -> FloatArray:
        """Feature rows of one run's windows from its batch-filtered beliefs."""
        c = view.window
        t = run.t[c - 1 :]
        model_index = [where[name] for name in model_spec.raw_columns]
        z = (window_features(run.raw, model_index, model_spec) - view.mean) / view.scale
        step = np.maximum(step_ll, STEP_LOG_LIKELIHOOD_FLOOR)
        recent = recent_means(
            step, np.array([0, step.shape[0]], dtype=np.int64), int(self.recent_window)
        )
        t0 = float(run.t[0])
        labels = np.maximum(view.interpretation[np.argmax(belief, axis=1)], 0)
        stall = []
        for s in self.spec_.stall:
            reset = None
            if s.reset_label is not None:
                reset = np.zeros(len(run), dtype=bool)
                reset[c - 1 :] = s.resets(labels, self.label_names_.index(s.reset_label))
            stall.append(stall_timer(run.raw[:, where[s.column]], run.t, s.margin, reset)[c - 1 :])
        since = label_timers(labels, t, len(self.label_names_), t0)
        timers = np.column_stack([t - t0, *stall, since])
        counts = np.empty((t.shape[0], len(self.spec_.counts)))
        for j, count in enumerate(self.spec_.counts):
            code = self.label_names_.index(count.label)
            counts[:, j] = label_entries(labels, code, count.hold)
        fields = self._batch_fields(run, where, c)
        return self._assemble(view, belief, z, step, recent, timers, counts, fields)

    def _batch_fields(self, run: Trajectory, where: Mapping[str, int], c: int) -> FloatArray:
        """The spec's fields at each window's last sample, the run's start edge-padded."""
        spec = self.spec_
        out = np.empty((len(run) - c + 1, len(spec.fields)))
        if not spec.fields:
            return out
        w = spec.window
        columns = spec.raw_columns
        raw = run.raw[:, [where[name] for name in columns]]
        padded = np.concatenate([np.repeat(raw[:1], w - 1, axis=0), raw])
        # (n - c + 1, k, w), contiguous as the live tracker's: the kernels compile once
        windows = np.ascontiguousarray(sliding_window_view(padded, w, axis=0)[c - 1 :])
        row_of = {name: j for j, name in enumerate(columns)}
        _FieldProgram.of(spec.fields, row_of).values(windows, out)
        for group in _ring_groups(spec.fields, row_of):
            steps = group.depth - 1
            if steps == 0:  # window-one fields read no step
                group.values(np.zeros((out.shape[0], group.rows.shape[0] - 3, 0)), windows, out)
                continue
            series = padded[:, group.rows].T[None]  # (1, x y heading sectors, n + w - 1)
            excess = ring_excess(
                series[:, 0], series[:, 1], series[:, 2], series[:, 3:], group.bearings, group.jump
            )[0]
            # the window ending at sample i (i + w - 1 padded) holds the steps ending there
            first = w - 1 + (c - 1) - steps
            held = sliding_window_view(excess, steps, axis=1)[:, first : first + out.shape[0]]
            group.values(np.ascontiguousarray(held.transpose(1, 0, 2)), windows, out)
        for slide in _slide_groups(spec.fields, row_of):
            slide.values(windows, out)
        return out

    def features(self, model: BehaviourModel, trajectories: Trajectories) -> dict[str, FloatArray]:
        """The hazard's feature rows of every window of each run (batch computation).

        Parameters
        ----------
        model : BehaviourModel
            The model the hazard was fitted on.
        trajectories : Trajectories
            Runs with the model's raw columns and the spec's.

        Returns
        -------
        dict of run id to array of shape (n_windows, n_features)
            Runs shorter than the model's window have no window and are left out. Row
            ``i`` is window ``i`` (samples ``i .. i + c - 1``), as the monitor's update at
            the window's last sample sees it.
        """
        self._check_model(model)
        return self._features(model, trajectories)

    def _features(self, model: BehaviourModel, trajectories: Trajectories) -> dict[str, FloatArray]:
        # BLAS on one thread: its matrix products' last bits depend on the thread count,
        # and the fit and the chosen thresholds must not (the same seed, the same hazard)
        with one_blas_thread():
            return self._compute_features(model, trajectories)

    def _compute_features(
        self, model: BehaviourModel, trajectories: Trajectories
    ) -> dict[str, FloatArray]:
        view = _model_view(model, self.failure_labels_, self.horizons_)
        spec = model.features_.spec_
        needed = [*spec.raw_columns, *self.spec_.raw_columns]
        missing = [c for c in dict.fromkeys(needed) if c not in trajectories.columns]
        if missing:
            raise InputError(
                f"the runs lack raw columns {missing}, which the model or the hazard spec "
                f"read; the runs have {list(trajectories.columns)}"
            )
        where = {name: trajectories.column(name) for name in dict.fromkeys(needed)}
        ladders = model.ladders(trajectories)
        evidence = model.evidence_items(ladders)
        symbols, lengths = wrap_histories(evidence, ladders.lengths, view.n_evidence)
        weights = model.frame_weights(ladders, symbols)
        offsets = np.concatenate([[0], np.cumsum(lengths)])
        out: dict[str, FloatArray] = {}
        for k, run_id in enumerate(ladders.ids):
            rows = slice(int(offsets[k]), int(offsets[k + 1]))
            frame = np.ascontiguousarray(view.frames[symbols[rows]])
            if weights is not None:
                frame *= weights[rows]
            _, alpha, scaling = _kernels.forward(view.startprob, view.transmat, frame)
            belief = alpha[1:-1]
            with np.errstate(divide="ignore"):
                step_ll = -np.log(scaling[1:-1])
            step_ll = np.where(np.isfinite(step_ll), step_ll, STEP_LOG_LIKELIHOOD_FLOOR)
            out[run_id] = self._run_features(
                view, trajectories[run_id], where, belief, step_ll, spec
            )
        return out

    def predict(self, model: BehaviourModel, trajectories: Trajectories) -> dict[str, FloatArray]:
        """The hazard at every window of each run (batch; equals the monitor's live value).

        Returns
        -------
        dict of run id to array of shape (n_windows,)
            As :meth:`features`: runs shorter than the model's window are left out.
        """
        self._check_model(model)
        return {k: self._decision(v) for k, v in self._features(model, trajectories).items()}

    def targets(
        self, model: BehaviourModel, trajectories: Trajectories
    ) -> dict[str, tuple[BoolArray, BoolArray]]:
        """The training target of every window: (positive, kept in training) per run.

        From the observer's labels only (:func:`failure_targets` on the samples marked
        with a failure label), at each window's last sample.
        """
        if not hasattr(self, "failure_labels_"):
            raise NotFittedError("FailureHazard is not fitted; call fit(model, runs) first")
        return self._targets(model, trajectories)

    def _targets(
        self, model: BehaviourModel, trajectories: Trajectories
    ) -> dict[str, tuple[BoolArray, BoolArray]]:
        c = model.features_.spec_.window
        out = {}
        for run in trajectories:
            if len(run) < c:
                continue
            failed = np.isin(run.labels, self.failure_labels_)
            positive, keep = failure_targets(run.t, failed, self.horizon_s, self.lead_s)
            out[run.id] = (positive[c - 1 :], keep[c - 1 :])
        return out

    # ------------------------------------------------------------------ fit

    def fit(self, model: BehaviourModel, trajectories: Trajectories) -> FailureHazard:
        """Fit the hazard on runs the observer labelled, with a fitted behaviour model.

        Parameters
        ----------
        model : BehaviourModel
            Fitted; the monitor that uses the hazard must use this model.
        trajectories : Trajectories
            Training runs, with observer labels (failures marked where they happened).
            Runs the model was fitted on are fine; held-out runs give less optimistic
            beliefs.

        Returns
        -------
        self

        Raises
        ------
        ConfigError
            Bad hyperparameters, failure labels outside the model's label set, or runs
            with no marked failure (nothing to learn) or nothing but failures.
        """
        self._validate()
        model._check_fitted()
        rng = np.random.default_rng(self.random_state)
        label_set = model.label_set_
        if tuple(trajectories.label_set.all) != tuple(label_set.all):
            raise ConfigError(
                f"the runs' label set {list(trajectories.label_set.all)} is not the model's "
                f"{list(label_set.all)}"
            )
        self.failure_labels_ = self._failure_labels(label_set, self.failure_labels)
        self.spec_ = self.spec if self.spec is not None else HazardSpec()
        self.horizons_ = tuple(int(k) for k in self.horizons)
        self.timer_knots_ = tuple(float(k) for k in self.timer_knots)
        self.label_names_ = tuple(label_set.all)
        _check_reset_labels(self.spec_, self.label_names_)
        self.model_fields_ = model.features_.spec_.names
        self.feature_names_ = self._feature_names()
        self.n_features_in_ = len(self.feature_names_)
        self._prepare()
        rows = self._features(model, trajectories)
        targets = self._targets(model, trajectories)
        xs, ys = [], []
        for run_id, phi in rows.items():
            positive, keep = targets[run_id]
            xs.append(phi[keep])
            ys.append(positive[keep])
        x = np.concatenate(xs) if xs else np.empty((0, len(self.feature_names_)))
        y = np.concatenate(ys) if ys else np.empty(0, dtype=bool)
        n_pos = int(y.sum())
        if n_pos == 0 or n_pos == y.shape[0]:
            raise ConfigError(
                f"the training runs hold {n_pos} windows within {self.horizon_s:g} s before a "
                f"marked failure ({list(self.failure_labels_)}) out of {y.shape[0]}; the hazard "
                "needs runs that fail and runs (or stretches) that do not"
            )
        mean = x.mean(axis=0)
        std = x.std(axis=0)
        scale = np.where(std > 1e-12, std, 1.0)
        self.mean_ = mean
        self.scale_ = scale
        seed = int(rng.integers(2**31 - 1))
        if self.classifier == "trees":
            self.coef_, self.intercept_ = None, None
            self.trees_: TreeEnsemble | None = self._fit_trees(x, y, seed)
        else:
            self.coef_, self.intercept_ = self._fit_logistic((x - mean) / scale, y, seed)
            self.trees_ = None
        self.model_digest_ = model_digest(model)
        self.n_windows_ = int(y.shape[0])
        self.n_positive_ = n_pos
        self.alarm_threshold_: float | None = None
        self.alarm_max_false_alarms_: float | None = None
        self.alarm_max_warning_share_: float | None = None
        self.alarm_confidence_: float | None = None
        self.alarm_hold_s_: float | None = None
        self._fold()
        return self

    def _fit_logistic(self, z: FloatArray, y: BoolArray, seed: int) -> tuple[FloatArray, float]:
        """Weights and intercept of the logistic regression on standardised rows."""
        from sklearn.exceptions import ConvergenceWarning as SkConvergenceWarning
        from sklearn.linear_model import LogisticRegression

        clf = LogisticRegression(
            C=float(self.C),
            class_weight=self.class_weight,
            max_iter=int(self.max_iter),
            random_state=seed,
        )
        with warnings.catch_warnings(record=True) as caught, one_blas_thread():
            warnings.simplefilter("always", SkConvergenceWarning)
            clf.fit(z, y)
        for w in caught:
            if not issubclass(w.category, SkConvergenceWarning):
                warnings.warn(w.message, w.category, stacklevel=3)
        if any(issubclass(w.category, SkConvergenceWarning) for w in caught):
            warnings.warn(
                f"the hazard's logistic regression stopped at max_iter={self.max_iter} before "
                "converging; raise max_iter or lower C",
                ConvergenceWarning,
                stacklevel=3,
            )
        return np.asarray(clf.coef_[0], dtype=np.float64), float(clf.intercept_[0])

    def _fit_trees(self, x: FloatArray, y: BoolArray, seed: int) -> TreeEnsemble:
        """Gradient-boosted trees on the raw rows (trees need no standardisation)."""
        from sklearn.ensemble import HistGradientBoostingClassifier

        clf = HistGradientBoostingClassifier(
            max_iter=int(self.n_trees),
            learning_rate=float(self.learning_rate),
            max_leaf_nodes=int(self.max_leaf_nodes),
            min_samples_leaf=int(self.min_samples_leaf),
            early_stopping=False,
            class_weight=self.class_weight,
            random_state=seed,
        )
        return from_histgradientboosting(clf.fit(x, y))

    def calibrate(
        self,
        model: BehaviourModel,
        trajectories: Trajectories,
        max_false_alarms: float = 1.0,
        holds_s: Sequence[float] = CALIBRATION_HOLDS_S,
        max_warning_share: float = CALIBRATION_MAX_WARNING_SHARE,
        confidence: float = 0.5,
    ) -> AlarmChoice:
        """Choose the warning threshold on held-out labelled runs for a false-alarm budget.

        The threshold flags the most marked failures 2–10 s ahead while raising fewer
        than ``max_false_alarms`` false alarms per 10 minutes of normal running there
        (:func:`~introspect.alarms.choose_threshold`, the failure benchmark's protocol,
        docs/monitoring.md), the hazard being 0 while the monitor warms up, as live. It
        becomes :attr:`alarm_threshold_`, and the hold chosen with it among ``holds_s``
        (seconds the warning stays on after the hazard last reached the threshold;
        :func:`~introspect.alarms.hold_alarms`; default
        :data:`~introspect.alarms.CALIBRATION_HOLDS_S`, 0, 5 or 10 s; ``(0.0,)`` for no
        hold) :attr:`alarm_hold_s_`. The warning may be on for at most
        ``max_warning_share`` of normal running there (default
        :data:`~introspect.alarms.CALIBRATION_MAX_WARNING_SHARE`, 5 %; 1 for no cap),
        since false alarms are counted as episodes and a long hold makes few long ones.
        With ``confidence`` above 0.5 a threshold is under the budget only when its rate
        plus that many standard errors is (:func:`~introspect.alarms.choose_threshold`),
        so that the budget holds on new runs with about that probability. Runs the hazard
        was fitted on would make the choice optimistic: give others.

        Returns
        -------
        AlarmChoice
            The choice and every candidate's score; if no candidate stays under the
            budget, the one with the fewest false alarms, ``within_budget`` False.
        """
        choice = choose_threshold(
            self._per_sample(model, trajectories),
            trajectories,
            self.failure_labels_,
            max_false_alarms=max_false_alarms,
            max_warning_share=max_warning_share,
            holds_s=holds_s,
            confidence=confidence,
        )
        self._set_alarm(
            choice.threshold, max_false_alarms, max_warning_share, confidence, choice.hold_s
        )
        return choice

    def _set_alarm(
        self,
        threshold: float,
        max_false_alarms: float,
        max_warning_share: float,
        confidence: float,
        hold_s: float,
    ) -> None:
        """Keep a calibration's choice and the budgets it was chosen under."""
        self.alarm_threshold_ = threshold
        self.alarm_max_false_alarms_ = float(max_false_alarms)
        self.alarm_max_warning_share_ = float(max_warning_share)
        self.alarm_confidence_ = float(confidence)
        self.alarm_hold_s_ = hold_s

    def _per_sample(
        self, model: BehaviourModel, trajectories: Trajectories
    ) -> dict[str, FloatArray]:
        """The hazard at every sample of each run, 0 while the monitor warms up (as live)."""
        values = self.predict(model, trajectories)
        c = model.features_.spec_.window
        return {
            run.id: np.concatenate([np.zeros(min(c - 1, len(run))), values.get(run.id, [])])
            for run in trajectories
        }

    # ------------------------------------------------------------------ online

    def tracker(
        self, model: BehaviourModel, n_robots: int, columns: Sequence[str]
    ) -> HazardTracker:
        """The online state for ``n_robots`` robots whose samples hold ``columns`` in order."""
        self._check_model(model)
        return HazardTracker(self, model, n_robots, columns)


def calibrate_hazards(
    hazards: Sequence[FailureHazard],
    model: BehaviourModel,
    trajectories: Trajectories,
    max_false_alarms: float = 1.0,
    holds_s: Sequence[float] = CALIBRATION_HOLDS_S,
    max_warning_share: float = CALIBRATION_MAX_WARNING_SHARE,
    confidence: float = 0.5,
) -> JointChoice:
    """Choose the warning thresholds of hazards that one monitor holds, together.

    The monitor warns when any hazard reaches its own threshold, so the budget is for
    their alarms OR'd (:func:`~introspect.alarms.choose_thresholds` over the benchmark's
    14 candidates each; a run fails at its first mark of any hazard's failure labels).
    Each hazard's :attr:`~FailureHazard.alarm_threshold_` becomes its share of the choice,
    and its :attr:`~FailureHazard.alarm_hold_s_` the warning's hold chosen among
    ``holds_s`` with them (default :data:`~introspect.alarms.CALIBRATION_HOLDS_S`), the
    OR'd warning on for at most ``max_warning_share`` of normal running, and the budget
    held with ``confidence`` (both as :meth:`FailureHazard.calibrate`).

    Raises
    ------
    ConfigError
        If no hazard is given, one is not fitted on ``model``, or two watch the same
        failure labels.
    """
    if not hazards:
        raise ConfigError("calibrate_hazards needs at least one hazard")
    for hazard in hazards:
        hazard._check_model(model)
    names = [tuple(h.failure_labels_) for h in hazards]
    repeated = sorted({"+".join(n) for n in names if names.count(n) > 1})
    if repeated:
        raise ConfigError(
            f"two hazards watch the same failure labels ({', '.join(repeated)}); a monitor "
            "holds one hazard per set of labels"
        )
    labels = tuple(dict.fromkeys(label for h in hazards for label in h.failure_labels_))
    choice = choose_thresholds(
        [h._per_sample(model, trajectories) for h in hazards],
        trajectories,
        labels,
        max_false_alarms=max_false_alarms,
        max_warning_share=max_warning_share,
        holds_s=holds_s,
        confidence=confidence,
    )
    for hazard, threshold in zip(hazards, choice.thresholds, strict=True):
        hazard._set_alarm(threshold, max_false_alarms, max_warning_share, confidence, choice.hold_s)
    return choice


class _TrackedWindow(NamedTuple):
    """What a tracker's state gives the feature rows of the robots whose window is ready."""

    step: FloatArray  # (n_ready,) step log-likelihoods, floored
    recent: FloatArray  # (n_ready,) their recent mean
    timers: FloatArray  # (n_ready, n_timers): elapsed, stall timers, since each label
    counts: FloatArray  # (n_ready, n_counts)
    fields: FloatArray  # (n_ready, n_fields)


_NEVER = 2**40
"""A count of windows out of a label no settle reaches: the belief was never in it."""


class HazardTracker:
    """The hazard's online state for a fleet of robots: O(1) work per robot and update.

    Built by :meth:`FailureHazard.tracker` and driven by
    :class:`~introspect.monitor.FleetMonitor`, which calls :meth:`update` with every
    sample and the filter's results. Per robot it keeps the spec's raw columns over the
    longest field window, the stall timers' best values, the time each label was last
    the belief's, the run's start, and a ring of recent step log-likelihoods.

    Parameters
    ----------
    hazard : FailureHazard
        Fitted.
    model : BehaviourModel
        The model the hazard was fitted on.
    n_robots : int
    columns : sequence of str
        The columns of the samples :meth:`update` receives, in order; they must hold the
        spec's raw columns.
    """

    def __init__(
        self,
        hazard: FailureHazard,
        model: BehaviourModel,
        n_robots: int,
        columns: Sequence[str],
    ) -> None:
        hazard._check_model(model)
        self.hazard = hazard
        self._view = _model_view(model, hazard.failure_labels_, hazard.horizons_)
        spec = hazard.spec_
        columns = tuple(columns)
        missing = [c for c in spec.raw_columns if c not in columns]
        if missing:
            raise ConfigError(
                f"the hazard reads raw columns {missing}, which the samples do not hold "
                f"(they hold {list(columns)})"
            )
        self.columns = spec.raw_columns
        self._index = np.array([columns.index(c) for c in spec.raw_columns], dtype=np.int64)
        position = {c: i for i, c in enumerate(spec.raw_columns)}
        r = int(n_robots)
        self.n_robots = r
        # the columns some field reads, each over the longest field window, in one array
        read = [c for c in spec.raw_columns if any(c in f.columns for f in spec.fields)]
        row_of = {c: j for j, c in enumerate(read)}
        self._read = self._index[[position[c] for c in read]]
        self._window = np.zeros((r, len(read), spec.window))
        self._program = _FieldProgram.of(spec.fields, row_of)
        # ring fields over the same sectors share one buffer of per-step excesses, each
        # step's computed once, when its sample arrives (ring_excess of the last two)
        self._ring_groups = _ring_groups(spec.fields, row_of)
        self._excess = [np.zeros((r, g.rows.shape[0] - 3, g.depth - 1)) for g in self._ring_groups]
        self._slide_groups = _slide_groups(spec.fields, row_of)
        self._stall = np.array([position[s.column] for s in spec.stall], dtype=np.int64)
        self._margin = np.array([s.margin for s in spec.stall], dtype=np.float64)
        names = hazard.label_names_
        # (stall timer, label) pairs: the timer's best is forgotten after a window of label,
        # or (reset_after) at the first window after a run of it
        self._resets = [
            (k, names.index(s.reset_label))
            for k, s in enumerate(spec.stall)
            if s.reset_label is not None and not s.reset_after
        ]
        self._resets_after = [
            (k, names.index(s.reset_label))
            for k, s in enumerate(spec.stall)
            if s.reset_label is not None and s.reset_after
        ]
        self._after_timers = np.array([k for k, _ in self._resets_after], dtype=np.int64)
        self._after_codes = np.array([c for _, c in self._resets_after], dtype=np.int64)
        self._after_settle = np.array(
            [spec.stall[k].settle for k, _ in self._resets_after], dtype=np.int64
        )
        # windows in a row out of each reset_after label since a run of it (never: _NEVER)
        self._out_of = np.full((r, len(self._resets_after)), _NEVER, dtype=np.int64)
        self._stall_value = np.zeros((r, len(spec.stall)))
        self._prev_label = np.full(r, -1, dtype=np.int64)
        counts = spec.counts
        self._count_label = np.array([names.index(c.label) for c in counts], dtype=np.int64)
        self._count_hold = np.array([c.hold for c in counts], dtype=np.int64)
        self._label_run = np.zeros((r, len(counts)), dtype=np.int64)
        self._label_count = np.zeros((r, len(counts)))
        self._count = np.zeros(r, dtype=np.int64)
        self._t0 = np.zeros(r)
        self._best = np.full((r, len(spec.stall)), np.inf)
        self._t_best = np.zeros((r, len(spec.stall)))
        self._last_label = np.zeros((r, len(hazard.label_names_)))
        self._ring = np.zeros((r, int(hazard.recent_window)))
        self._windows = np.zeros(r, dtype=np.int64)
        self._all = np.arange(r, dtype=np.int64)
        self._lead: HazardTracker | None = None  # see follow()
        self._updates = 0
        self._seen = 0
        self._last: _TrackedWindow | None = None
        self._last_rows: tuple[IntArray, BoolArray] = (self._all[:0], np.zeros(0, dtype=bool))

    def reset(self, idx: IntArray) -> None:
        """Start new runs for the robots ``idx`` (a follower's state is its lead's)."""
        if self._lead is not None:
            return
        self._count[idx] = 0
        self._label_run[idx] = 0
        self._label_count[idx] = 0.0
        self._best[idx] = np.inf
        self._prev_label[idx] = -1
        self._out_of[idx] = _NEVER
        self._ring[idx] = 0.0
        self._windows[idx] = 0

    def _leave_labels(self, rows: Any, labels: IntArray, t: FloatArray) -> None:
        """Restart the ``reset_after`` timers of the robots whose belief left their label.

        The fold has already weighed this sample against the old best; forgetting the
        best first would have made this sample the new best, so it is set so here.
        """
        inside = labels[:, None] == self._after_codes[None, :]
        out_of = np.where(inside, 0, np.minimum(self._out_of[rows] + 1, _NEVER))
        self._out_of[rows] = out_of
        leaving = out_of == self._after_settle[None, :]
        cols = self._after_timers
        best, t_best = self._best[rows], self._t_best[rows]
        best[:, cols] = np.where(leaving, self._stall_value[rows][:, cols], best[:, cols])
        t_best[:, cols] = np.where(leaving, t[:, None], t_best[:, cols])
        self._best[rows], self._t_best[rows] = best, t_best
        self._prev_label[rows] = labels

    @property
    def lead(self) -> HazardTracker | None:
        """The tracker whose state this one reads (:meth:`follow`), or ``None``."""
        return self._lead

    def shares_state_with(self, other: HazardTracker) -> bool:
        """Whether ``other`` keeps the very state this tracker keeps (see :meth:`follow`).

        Two hazards of one monitor keep the same per-robot state when they were fitted on
        the same model and read the same spec from the same columns with the same
        recent-likelihood span: then the raw windows, fields, timers and counts are the
        same, and only the feature rows' use of the forecasts and the fitted coefficients
        differ.
        """
        mine, theirs = self.hazard, other.hazard
        return (
            mine.model_digest_ == theirs.model_digest_
            and mine.spec_ == theirs.spec_
            and mine.recent_window == theirs.recent_window
            and mine.label_names_ == theirs.label_names_
            and np.array_equal(self._index, other._index)
            and self.n_robots == other.n_robots
        )

    def follow(self, lead: HazardTracker) -> None:
        """Read ``lead``'s state instead of keeping a copy of it.

        Each update of this tracker then takes the fields, timers and counts ``lead``
        computed in its own update of the same step, with the same robots, which must
        come first; this tracker's raw-window buffers are dropped and its own state is no
        longer kept. It saves the second hazard's state work in a monitor holding two
        hazards of one spec (e.g. one per failure label).

        Raises
        ------
        ConfigError
            If ``lead`` keeps a different state (:meth:`shares_state_with`) or follows
            another tracker itself.
        """
        if lead is self or lead.lead is not None or not self.shares_state_with(lead):
            raise ConfigError(
                "a hazard tracker can only follow a lead tracker of the same model, spec, "
                "columns, recent window, label set and fleet size"
            )
        self._lead = lead
        self._seen = lead._updates
        self._window = np.zeros((0, 0, 0))
        self._excess = []

    def update(
        self,
        idx: IntArray,
        times: FloatArray,
        samples: FloatArray,
        ready: BoolArray,
        belief: FloatArray,
        z: FloatArray,
        step_ll: FloatArray,
    ) -> FloatArray:
        """Fold one sample per robot in; the hazard of the robots with a window.

        Parameters
        ----------
        idx : int array of shape (n,)
            The robots updated.
        times : array of shape (n,)
        samples : array of shape (n, len(columns given at construction))
        ready : bool array of shape (n,)
            Robots whose sample completed a window (the monitor filtered them).
        belief : array of shape (n_ready, N)
            Their filtered beliefs after this window.
        z : array of shape (n_ready, n_model_fields)
            Their windows' z-scored feature vectors.
        step_ll : array of shape (n_ready,)
            Their step log-likelihoods.

        Returns
        -------
        array of shape (n,)
            The hazard; 0 for robots without a window yet.

        Raises
        ------
        ConfigError
            If this tracker follows a lead (:meth:`follow`) that has not been updated
            exactly once since this tracker's last update, or was updated with other
            robots.
        """
        if self._lead is None:
            # the update counts, and followers read its result, only once it is done
            self._last = None
            window = self._fold(idx, times, samples, ready, belief, step_ll)
            self._last, self._last_rows = window, (idx, ready)
            self._updates += 1
        else:
            lead = self._lead
            if lead._updates != self._seen + 1:
                raise ConfigError(
                    "a following hazard tracker must be updated once after each update of "
                    f"its lead; the lead has had {lead._updates - self._seen} since"
                )
            lead_idx, lead_ready = lead._last_rows
            if not (np.array_equal(idx, lead_idx) and np.array_equal(ready, lead_ready)):
                raise ConfigError(
                    "a following hazard tracker must be updated with the same robots as its lead"
                )
            self._seen = lead._updates
            window = lead._last
        out = np.zeros(idx.shape[0])
        if window is None:
            return out
        step, recent, timers, counts, fields = window
        phi = self.hazard._assemble(self._view, belief, z, step, recent, timers, counts, fields)
        out[ready] = self.hazard._decision(phi)
        return out

    def _fold(
        self,
        idx: IntArray,
        times: FloatArray,
        samples: FloatArray,
        ready: BoolArray,
        belief: FloatArray,
        step_ll: FloatArray,
    ) -> _TrackedWindow | None:
        """Fold the samples into the state; the ready robots' quantities (or ``None``)."""
        n = idx.shape[0]
        everyone = n == self.n_robots and np.array_equal(idx, self._all)
        sel: Any = slice(None) if everyone else idx
        first = self._count[sel] == 0
        any_first = bool(first.any())
        window = self._window
        if window.shape[1]:
            value = samples[:, self._read]
            if everyone:
                window[:, :, :-1] = window[:, :, 1:]
                window[:, :, -1] = value
            else:
                window[idx, :, :-1] = window[idx, :, 1:]
                window[idx, :, -1] = value
            if any_first:  # a run's first sample fills its whole window
                window[idx[first]] = value[first][:, :, None]
        for group, excess in zip(self._ring_groups, self._excess, strict=True):
            if group.depth < 2:
                continue
            last = window[sel][:, group.rows, -2:]
            newest = ring_excess(
                last[:, 0], last[:, 1], last[:, 2], last[:, 3:], group.bearings, group.jump
            )
            if everyone:
                excess[:, :, :-1] = excess[:, :, 1:]
                excess[:, :, -1] = newest[:, :, 0]
            else:
                excess[idx, :, :-1] = excess[idx, :, 1:]
                excess[idx, :, -1] = newest[:, :, 0]
            if any_first:  # the padded window of a run's first sample has no excess
                excess[idx[first]] = 0.0
        if any_first:
            rows = idx[first]
            self._t0[rows] = times[first]
            self._last_label[rows] = times[first][:, None]
        if self._stall.size:
            values = samples[:, self._index[self._stall]]
            best = self._best[sel]
            better = values < best - self._margin
            self._best[sel] = np.where(better, values, best)
            self._t_best[sel] = np.where(better, times[:, None], self._t_best[sel])
            self._stall_value[sel] = values
        self._count[sel] += 1
        if not ready.any():
            return None
        all_ready = everyone and bool(ready.all())
        rows_sel: Any = slice(None) if all_ready else idx[ready]
        t = times if all_ready else times[ready]
        view = self._view
        labels = np.maximum(view.interpretation[np.argmax(belief, axis=1)], 0)
        last = self._last_label[rows_sel]
        last[np.arange(labels.shape[0]), labels] = t
        self._last_label[rows_sel] = last
        since = t[:, None] - last
        step = np.maximum(step_ll, STEP_LOG_LIKELIHOOD_FLOOR)
        span = self._ring.shape[1]
        windows = self._windows[rows_sel]
        ring = self._ring[rows_sel]
        ring[np.arange(windows.shape[0]), windows % span] = step
        self._ring[rows_sel] = ring
        windows += 1
        self._windows[rows_sel] = windows
        recent = ring.sum(axis=1) / np.minimum(windows, span)
        if self._resets_after:
            self._leave_labels(rows_sel, labels, t)
        timers = np.concatenate(
            [(t - self._t0[rows_sel])[:, None], t[:, None] - self._t_best[rows_sel], since], axis=1
        )
        if self._resets:
            best = self._best[rows_sel]
            for k, label in self._resets:
                best[labels == label, k] = np.inf
            self._best[rows_sel] = best
        counts = self._label_count[rows_sel]
        if self._count_label.size:
            run = np.where(
                labels[:, None] == self._count_label[None, :], self._label_run[rows_sel] + 1, 0
            )
            counts = counts + (run == self._count_hold[None, :])
            self._label_run[rows_sel] = run
            self._label_count[rows_sel] = counts
        fields = np.empty((t.shape[0], len(self.hazard.spec_.fields)))
        if fields.shape[1]:
            held = window[rows_sel]
            self._program.values(held, fields)
            for group, excess in zip(self._ring_groups, self._excess, strict=True):
                group.values(excess[rows_sel], held, fields)
            for slide in self._slide_groups:
                slide.values(held, fields)
        return _TrackedWindow(step, recent, timers, counts, fields)


# --------------------------------------------------------------------------- persistence


def _json_safe(hyper: Mapping[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in hyper.items():
        if k == "spec":
            continue
        if isinstance(v, tuple | list):
            v = list(v)
        out[k] = v
    return out


def save_hazard(hazard: FailureHazard, folder: str | Path) -> Path:
    """Write a fitted hazard to ``folder`` (``hazard.json`` + ``hazard.npz``); returns it.

    Data only (no pickle). Both files are written to temporary names and renamed; the
    JSON records the SHA-256 of the npz, so a pair from two different saves is refused
    on load.
    """
    hazard._check_fitted()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    arrays: dict[str, npt.NDArray[Any]] = {"mean": hazard.mean_, "scale": hazard.scale_}
    if hazard.trees_ is not None:
        arrays.update(hazard.trees_.to_arrays())
    else:
        assert hazard.coef_ is not None
        assert hazard.intercept_ is not None
        arrays.update(coef=hazard.coef_, intercept=np.array([hazard.intercept_]))
    np.savez(buffer, allow_pickle=False, **arrays)
    data = buffer.getvalue()
    hyper = _json_safe(hazard.get_params())
    hyper["failure_labels"] = None if hazard.failure_labels is None else list(hazard.failure_labels)
    meta = {
        "format": FORMAT,
        "schema_version": SCHEMA_VERSION,
        "introspect_version": __version__,
        "hyperparameters": hyper,
        "spec": hazard.spec_.to_mapping(),
        "spec_given": hazard.spec is not None,
        "failure_labels": list(hazard.failure_labels_),
        "label_names": list(hazard.label_names_),
        "model_fields": list(hazard.model_fields_),
        "model_digest": hazard.model_digest_,
        "feature_names": list(hazard.feature_names_),
        "n_windows": hazard.n_windows_,
        "n_positive": hazard.n_positive_,
        "npz_sha256": hashlib.sha256(data).hexdigest(),
        "alarm_threshold": getattr(hazard, "alarm_threshold_", None),
        "alarm_max_false_alarms": getattr(hazard, "alarm_max_false_alarms_", None),
        "alarm_max_warning_share": getattr(hazard, "alarm_max_warning_share_", None),
        "alarm_confidence": getattr(hazard, "alarm_confidence_", None),
        "alarm_hold_s": getattr(hazard, "alarm_hold_s_", None),
    }
    with atomic_path(folder / NPZ_NAME) as tmp:
        tmp.write_bytes(data)
    with atomic_path(folder / JSON_NAME) as tmp:
        tmp.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return folder


def load_hazard(folder: str | Path) -> FailureHazard:
    """Read and validate a hazard folder written by :func:`save_hazard`.

    Raises
    ------
    ModelFileError
        A missing, truncated, tampered or foreign file: the message says which and why.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ModelFileError(f"{folder}: not a hazard folder (expected {JSON_NAME} and {NPZ_NAME})")
    try:
        meta = json.loads((folder / JSON_NAME).read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise ModelFileError(f"{folder}: no {JSON_NAME}; is this a failure hazard?") from err
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
        raise ModelFileError(f"{folder / JSON_NAME}: not valid JSON ({err})") from err
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ModelFileError(f"{folder / JSON_NAME}: not an introspect failure-hazard file")
    version = meta.get("schema_version")
    if (
        not isinstance(version, int)
        or isinstance(version, bool)
        or not 1 <= version <= SCHEMA_VERSION
    ):
        raise ModelFileError(
            f"{folder / JSON_NAME}: schema version {version!r} is not supported by introspect "
            f"{__version__} (supports 1..{SCHEMA_VERSION}); upgrade introspect"
        )

    def same_save(data: bytes) -> None:
        if hashlib.sha256(data).hexdigest() != meta.get("npz_sha256"):
            raise ModelFileError(
                f"{folder}: {NPZ_NAME} does not match {JSON_NAME} (its SHA-256 differs from "
                "the one recorded): the files come from different saves or were changed; "
                "save the hazard again"
            )

    _, arrays = read_npz(folder / NPZ_NAME, same_save)
    try:
        return _build_hazard(meta, arrays)
    except ModelFileError as err:
        raise ModelFileError(f"{folder}: {err}") from err
    except (ConfigError, KeyError, TypeError, ValueError, AttributeError) as err:
        raise ModelFileError(
            f"{folder}: invalid hazard file ({type(err).__name__}: {err})"
        ) from err


def _strings(value: Any, what: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ModelFileError(f"{JSON_NAME}: {what} must be a list of strings; got {value!r}")
    return tuple(value)


_VERSION_1_DEFAULTS: Mapping[str, Any] = {
    "classifier": "logistic",
    "n_trees": 400,
    "max_leaf_nodes": 31,
    "learning_rate": 0.05,
    "min_samples_leaf": 100,
}
"""The hyperparameters schema version 2 added, as a version-1 file (logistic) reads."""


def _build_hazard(meta: Mapping[str, Any], arrays: Mapping[str, npt.NDArray[Any]]) -> FailureHazard:
    hyper = meta["hyperparameters"]
    if not isinstance(hyper, dict):
        raise ModelFileError(f"{JSON_NAME}: hyperparameters must be an object")
    hyper = dict(hyper)
    if meta["schema_version"] == 1:  # before the classifier: logistic regression
        hyper = {**_VERSION_1_DEFAULTS, **hyper}
    expected = sorted(set(FailureHazard._PARAMS) - {"spec"})
    if sorted(hyper) != expected:
        raise ModelFileError(f"{JSON_NAME}: hyperparameters must be exactly {expected}")
    spec = HazardSpec.from_mapping(meta["spec"])
    for key in ("horizons", "timer_knots"):
        hyper[key] = tuple(hyper[key])
    if hyper["failure_labels"] is not None:
        hyper["failure_labels"] = _strings(hyper["failure_labels"], "failure_labels")
    hazard = FailureHazard(spec=spec if meta.get("spec_given") else None, **hyper)
    hazard._validate()
    hazard.spec_ = spec
    hazard.horizons_ = tuple(int(k) for k in hazard.horizons)
    hazard.timer_knots_ = tuple(float(k) for k in hazard.timer_knots)
    hazard.failure_labels_ = _strings(meta["failure_labels"], "failure_labels")
    hazard.label_names_ = _strings(meta["label_names"], "label_names")
    hazard.model_fields_ = _strings(meta["model_fields"], "model_fields")
    _check_reset_labels(spec, hazard.label_names_)
    unknown = [f for f in hazard.failure_labels_ if f not in hazard.label_names_]
    if unknown or not hazard.failure_labels_:
        raise ModelFileError(
            f"{JSON_NAME}: failure labels {list(hazard.failure_labels_)} must be labels of "
            f"{list(hazard.label_names_)}"
        )
    names = hazard._feature_names()
    if _strings(meta["feature_names"], "feature_names") != names:
        raise ModelFileError(
            f"{JSON_NAME}: the feature names do not follow from the settings (expected "
            f"{len(names)} features starting {list(names[:3])}); the file was changed"
        )
    digest = meta["model_digest"]
    if not isinstance(digest, str) or len(digest) != 64:
        raise ModelFileError(f"{JSON_NAME}: model_digest must be a SHA-256 hex digest")
    n = len(names)
    _check_vectors(arrays, (("mean", (n,)), ("scale", (n,))))
    if np.any(arrays["scale"] <= 0):
        raise ModelFileError(f"{NPZ_NAME}: scale must be positive")
    hazard.mean_ = np.array(arrays["mean"])
    hazard.scale_ = np.array(arrays["scale"])
    if hazard.classifier == "trees":
        try:
            hazard.trees_ = TreeEnsemble.from_arrays(arrays, n)
        except ModelFileError as err:
            raise ModelFileError(f"{NPZ_NAME}: {err}") from err
        hazard.coef_, hazard.intercept_ = None, None
    else:
        _check_vectors(arrays, (("coef", (n,)), ("intercept", (1,))))
        hazard.coef_ = np.array(arrays["coef"])
        hazard.intercept_ = float(arrays["intercept"][0])
        hazard.trees_ = None
    hazard.model_digest_ = digest
    hazard.feature_names_ = names
    hazard.n_features_in_ = n
    hazard.n_windows_ = int(meta["n_windows"])
    hazard.n_positive_ = int(meta["n_positive"])
    hazard.alarm_threshold_ = _optional_unit(meta.get("alarm_threshold"), "alarm_threshold")
    budget = meta.get("alarm_max_false_alarms")
    if budget is not None and not (_is_number(budget) and budget > 0):
        raise ModelFileError(
            f"{JSON_NAME}: alarm_max_false_alarms must be a positive number or null; got {budget!r}"
        )
    hazard.alarm_max_false_alarms_ = None if budget is None else float(budget)
    share = meta.get("alarm_max_warning_share")
    if share is not None and not (_is_number(share) and 0 < share <= 1):
        raise ModelFileError(
            f"{JSON_NAME}: alarm_max_warning_share must be a share in (0, 1] or null; got {share!r}"
        )
    hazard.alarm_max_warning_share_ = None if share is None else float(share)
    confidence = meta.get("alarm_confidence")  # absent from files written before it
    if confidence is not None and not (_is_number(confidence) and 0.5 <= confidence < 1):
        raise ModelFileError(
            f"{JSON_NAME}: alarm_confidence must be a probability in [0.5, 1) or null; "
            f"got {confidence!r}"
        )
    if confidence is None and hazard.alarm_threshold_ is not None:
        confidence = 0.5  # calibrated before the option: on the rate itself
    hazard.alarm_confidence_ = None if confidence is None else float(confidence)
    hold = meta.get("alarm_hold_s")
    if hold is not None and not (_is_number(hold) and hold >= 0):
        raise ModelFileError(
            f"{JSON_NAME}: alarm_hold_s must be a number of seconds >= 0 or null; got {hold!r}"
        )
    hazard.alarm_hold_s_ = None if hold is None else float(hold)
    hazard._fold()
    return hazard


def _check_vectors(
    arrays: Mapping[str, npt.NDArray[Any]], shapes: Sequence[tuple[str, tuple[int, ...]]]
) -> None:
    """Each named array is there, float64 of its shape and finite."""
    for key, shape in shapes:
        if key not in arrays:
            raise ModelFileError(f"{NPZ_NAME}: missing array {key!r}")
        a = arrays[key]
        if a.dtype != np.float64 or a.shape != shape:
            raise ModelFileError(
                f"{NPZ_NAME}: array {key!r} must be float64 of shape {shape}; got "
                f"{a.dtype} {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ModelFileError(f"{NPZ_NAME}: array {key!r} holds NaN or infinite values")


def _is_number(value: Any) -> bool:
    """A finite JSON number (not a boolean; an integer too large for a float is not)."""
    if not isinstance(value, int | float) or isinstance(value, bool):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _optional_unit(value: Any, what: str) -> float | None:
    """``None``, or a number in [0, 1] read from the hazard file."""
    if value is None:
        return None
    if not (_is_number(value) and 0.0 <= value <= 1.0):
        raise ModelFileError(
            f"{JSON_NAME}: {what} must be a number in [0, 1] or null; got {value!r}"
        )
    return float(value)
