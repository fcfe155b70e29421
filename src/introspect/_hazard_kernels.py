"""Compiled kernels of the failure hazard: its raw-signal fields and its feature rows.

Pure numba code on arrays, no validation. :data:`introspect.hazard.HAZARD_AGGREGATIONS`,
:data:`~introspect.hazard.RING_AGGREGATIONS` and :data:`~introspect.hazard.SLIDE_AGGREGATIONS`
define each field with numpy; these kernels compute the same values (to rounding: their
sums run in sample order) without
numpy's per-call overhead, which is what a single robot's update pays for 27 small
fields, 7 ring fields and a 125-column feature row:

* :func:`field_values`: every field over no sectors of every window in one call;
* :func:`ring_values`: the ring aggregations from each sector's per-step excess;
* :func:`slide_values`: the slide aggregations straight from the windows;
* :func:`assemble_into`: the feature rows from the z-scores on.

The live tracker and the batch computation both use them, so the live hazard equals the
batch one.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from .hmm._kernels import _jit, _jit_inline

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

OPS: tuple[str, ...] = (
    "mean",
    "std",
    "min",
    "max",
    "range",
    "first",
    "last",
    "sum",
    "abs_mean",
    "net_change",
    "net_decrease",
    "angle_change",
    "abs_angle_change",
    "norm_mean",
    "norm_std",
    "displacement",
    "path_length",
    "straightness",
    "slope",
    "log_std",
    "contact_rate",
    "steady_contact_rate",
    "unfollowed",
    "overspeed",
    "closing_excess",
    "speed_gap",
    "excess_contact",
    "forward_gap",
    "lateral_gap",
    "last_difference",
)
"""The aggregations the kernel computes; a field's op code is its place here."""

N_CONSTANTS = 4
"""``constants`` of :func:`field_values`: range floor, steady tolerance, response
tolerance, log-std floor (:mod:`introspect.hazard`'s constants of the same names)."""


# Each helper reads a column's window as a[r, j, s:] of the stacked windows a (R, rows, W),
# by index: a slice per field and column would cost a reference count each.


@_jit_inline
def _sum(a: FloatArray, r: int, j: int, s: int) -> float:
    total = 0.0
    for i in range(s, a.shape[2]):
        total += a[r, j, i]
    return total


@_jit_inline
def _mean(a: FloatArray, r: int, j: int, s: int) -> float:
    return _sum(a, r, j, s) / (a.shape[2] - s)


@_jit_inline
def _std(a: FloatArray, r: int, j: int, s: int) -> float:
    m = _mean(a, r, j, s)
    total = 0.0
    for i in range(s, a.shape[2]):
        d = a[r, j, i] - m
        total += d * d
    return math.sqrt(total / (a.shape[2] - s))


@_jit_inline
def _bounds(a: FloatArray, r: int, j: int, s: int) -> tuple[float, float]:
    """The smallest and the largest of the window, in one pass."""
    low = high = a[r, j, s]
    for i in range(s + 1, a.shape[2]):
        low = min(low, a[r, j, i])
        high = max(high, a[r, j, i])
    return low, high


@_jit_inline
def _wrapped_sum(a: FloatArray, r: int, j: int, s: int) -> float:
    total = 0.0
    for i in range(s + 1, a.shape[2]):
        total += (a[r, j, i] - a[r, j, i - 1] + math.pi) % (2.0 * math.pi) - math.pi
    return total


@_jit_inline
def _norm_mean(a: FloatArray, r: int, j: int, k: int, s: int) -> float:
    total = 0.0
    for i in range(s, a.shape[2]):
        total += math.hypot(a[r, j, i], a[r, k, i])
    return total / (a.shape[2] - s)


@_jit_inline
def _norm_std(a: FloatArray, r: int, j: int, k: int, s: int) -> float:
    m = _norm_mean(a, r, j, k, s)
    total = 0.0
    for i in range(s, a.shape[2]):
        d = math.hypot(a[r, j, i], a[r, k, i]) - m
        total += d * d
    return math.sqrt(total / (a.shape[2] - s))


@_jit_inline
def _displacement(a: FloatArray, r: int, j: int, k: int, s: int) -> float:
    e = a.shape[2] - 1
    return math.hypot(a[r, j, e] - a[r, j, s], a[r, k, e] - a[r, k, s])


@_jit_inline
def _path_length(a: FloatArray, r: int, j: int, k: int, s: int) -> float:
    total = 0.0
    for i in range(s + 1, a.shape[2]):
        total += math.hypot(a[r, j, i] - a[r, j, i - 1], a[r, k, i] - a[r, k, i - 1])
    return total


@_jit_inline
def _slope(a: FloatArray, r: int, j: int, s: int) -> float:
    w = a.shape[2] - s
    if w < 2:
        return 0.0
    centre = (w - 1) / 2.0
    num = 0.0
    den = 0.0
    for i in range(w):
        x = i - centre
        num += a[r, j, s + i] * x
        den += x * x
    return num / den


@_jit_inline
def _contact(a: FloatArray, r: int, j: int, k: int, m: int, floor: float) -> float:
    e = a.shape[2] - 1
    return math.hypot(a[r, k, e], a[r, m, e]) / max(a[r, j, e], floor)


@_jit_inline
def _value(op: int, a: FloatArray, r: int, rows: IntArray, f: int, s: int, k: FloatArray) -> float:
    """Op ``op`` of :data:`OPS` on window ``r`` of ``a``, columns ``rows[f]``, from ``s`` on."""
    e = a.shape[2] - 1
    x, y, u, v = rows[f, 0], rows[f, 1], rows[f, 2], rows[f, 3]
    if op == 0:
        return _mean(a, r, x, s)
    if op == 1:
        return _std(a, r, x, s)
    if 2 <= op <= 4:  # min, max, range
        low, high = _bounds(a, r, x, s)
        return low if op == 2 else high if op == 3 else high - low
    if op == 5:
        return a[r, x, s]
    if op == 6:
        return a[r, x, e]
    if op == 7:
        return _sum(a, r, x, s)
    if op == 8:
        total = 0.0
        for i in range(s, e + 1):
            total += abs(a[r, x, i])
        return total / (e + 1 - s)
    if op == 9:
        return a[r, x, e] - a[r, x, s]
    if op == 10:
        return a[r, x, s] - a[r, x, e]
    if op == 11:
        return _wrapped_sum(a, r, x, s)
    if op == 12:
        return abs(_wrapped_sum(a, r, x, s))
    if op == 13:
        return _norm_mean(a, r, x, y, s)
    if op == 14:
        return _norm_std(a, r, x, y, s)
    if op == 15:
        return _displacement(a, r, x, y, s)
    if op == 16:
        return _path_length(a, r, x, y, s)
    if op == 17:
        path = _path_length(a, r, x, y, s)
        return _displacement(a, r, x, y, s) / path if path > 1e-12 else 0.0
    if op == 18:
        return _slope(a, r, x, s)
    if op == 19:
        return math.log10(_std(a, r, x, s) + k[3])
    if op == 20:
        return _contact(a, r, x, y, u, k[0])
    if op == 21:
        return _contact(a, r, x, y, u, k[0]) if _std(a, r, v, s) <= k[1] else 0.0
    if op == 22:
        if _std(a, r, y, s) > k[2]:
            return 0.0
        total = 0.0
        for i in range(s, e + 1):
            total += abs(a[r, x, i] - a[r, y, i])
        return total / (e + 1 - s)
    if op == 23:
        low = math.inf
        for i in range(s, e + 1):
            low = min(low, math.hypot(a[r, y, i], a[r, u, i]) - a[r, x, i])
        return low
    if op == 24:  # closing_excess
        low = math.inf if e > s else 0.0
        for i in range(s + 1, e + 1):
            low = min(low, a[r, x, i - 1] - a[r, x, i] - a[r, y, i])
        return low
    if op == 25:  # speed_gap
        total = 0.0
        for i in range(s, e + 1):
            total += abs(math.hypot(a[r, y, i], a[r, u, i]) - a[r, x, i])
        return total / (e + 1 - s)
    if op == 26:  # excess_contact
        low = math.inf
        for i in range(s, e + 1):
            beyond = max(a[r, y, i] - math.hypot(a[r, u, i], a[r, v, i]), 0.0)
            low = min(low, beyond / max(a[r, x, i], k[0]))
        return low
    if op == 29:  # last_difference
        return a[r, x, e] - a[r, y, e]
    # op == 27, forward_gap, or 28, lateral_gap: the odometry's velocity in the robot frame
    total = 0.0
    for i in range(s, e + 1):
        c, h = math.cos(a[r, v, i]), math.sin(a[r, v, i])
        wheels = a[r, y, i] * c + a[r, u, i] * h if op == 27 else a[r, u, i] * c - a[r, y, i] * h
        total += abs(a[r, x, i] - wheels)
    return total / (e + 1 - s)


@_jit
def field_values(
    windows: FloatArray,
    ops: IntArray,
    rows: IntArray,
    lengths: IntArray,
    constants: FloatArray,
    out: FloatArray,
    positions: IntArray,
) -> None:
    """``out[r, positions[f]]`` = field ``f`` of window ``r``.

    Parameters
    ----------
    windows : array of shape (R, n_rows, W)
        The last ``W`` samples of each row's raw column, oldest first.
    ops : int array of shape (F,)
        Each field's op code (its aggregation's place in :data:`OPS`).
    rows : int array of shape (F, 4)
        Each field's columns as rows of ``windows`` (unused places hold any valid row).
    lengths : int array of shape (F,)
        Each field's window, at most ``W``: it reads the last ``lengths[f]`` samples.
    constants : array of shape (N_CONSTANTS,)
    out : array of shape (R, n_out)
    positions : int array of shape (F,)
    """
    last = windows.shape[2]
    for r in range(windows.shape[0]):
        for f in range(ops.shape[0]):
            out[r, positions[f]] = _value(ops[f], windows, r, rows, f, last - lengths[f], constants)


@_jit
def assemble_into(
    out: FloatArray,
    first: int,
    z: FloatArray,
    z_clip: float,
    step_ll: FloatArray,
    recent_ll: FloatArray,
    timers: FloatArray,
    timer_cap: float,
    knots: FloatArray,
    deadlines: FloatArray,
    counts: FloatArray,
    levels: FloatArray,
    level_ends: IntArray,
    during: IntArray,
    during_ends: IntArray,
    fields: FloatArray,
) -> None:
    """The hazard's feature rows from column ``first`` on, in ``feature_names_`` order.

    The columns before ``first`` (the belief by label group, then the forecasts' logarithms,
    which numpy's vectorised logarithm computes faster) must be filled already: the count
    products read the groups.

    Parameters
    ----------
    out : array of shape (R, n_features)
    first : int
    z : array of shape (R, n_z)
        The windows' z-scores, clipped at ``±z_clip``.
    step_ll, recent_ll : arrays of shape (R,)
    timers : array of shape (R, n_timers)
        Each capped at ``timer_cap``, then hinged at ``knots``; the first (the elapsed
        time) is also hinged at ``deadlines``.
    counts : array of shape (R, n_counts)
        Count ``j`` is followed by ``count >= k`` for ``k`` in ``levels[level_ends[j-1]:
        level_ends[j]]``, then each of those times the label-group belief of each column
        in ``during[during_ends[j-1]:during_ends[j]]`` (level-major).
    fields : array of shape (R, n_fields)
        Copied last.
    """
    for r in range(z.shape[0]):
        c = first
        for j in range(z.shape[1]):
            out[r, c] = min(max(z[r, j], -z_clip), z_clip)
            c += 1
        out[r, c] = step_ll[r]
        out[r, c + 1] = recent_ll[r]
        c += 2
        for j in range(timers.shape[1]):
            x = min(timers[r, j], timer_cap)
            out[r, c] = x
            for k in range(knots.shape[0]):
                out[r, c + 1 + k] = max(x - knots[k], 0.0)
            c += 1 + knots.shape[0]
        elapsed = min(timers[r, 0], timer_cap)
        for k in range(deadlines.shape[0]):
            out[r, c] = max(elapsed - deadlines[k], 0.0)
            c += 1
        level_start = 0
        during_start = 0
        for j in range(counts.shape[1]):
            out[r, c] = counts[r, j]
            c += 1
            for k in range(level_start, level_ends[j]):
                out[r, c] = 1.0 if counts[r, j] >= levels[k] else 0.0
                c += 1
            for k in range(level_start, level_ends[j]):
                reached = 1.0 if counts[r, j] >= levels[k] else 0.0
                for d in range(during_start, during_ends[j]):
                    out[r, c] = reached * out[r, during[d]]
                    c += 1
            level_start = level_ends[j]
            during_start = during_ends[j]
        for j in range(fields.shape[1]):
            out[r, c + j] = fields[r, j]


RING_OPS: tuple[str, ...] = (
    "ring_nearest",
    "ring_closing",
    "ring_closing_median",
    "ring_closing_any",
    "ring_contact",
)
"""The ring aggregations :func:`ring_values` computes; a field's op code is its place here."""


@_jit_inline
def _median(e: FloatArray, r: int, k: int, s: int, scratch: FloatArray) -> float:
    """The median of ``e[r, k, s:]``, as numpy's (the mean of the middle two when even)."""
    n = e.shape[2] - s
    for i in range(n):  # insertion sort: a few values
        v = e[r, k, s + i]
        j = i
        while j > 0 and scratch[j - 1] > v:
            scratch[j] = scratch[j - 1]
            j -= 1
        scratch[j] = v
    if n % 2:
        return float(scratch[n // 2])
    return float((scratch[n // 2 - 1] + scratch[n // 2]) / 2.0)


@_jit
def ring_values(
    excess: FloatArray,
    windows: FloatArray,
    sectors: IntArray,
    ops: IntArray,
    lengths: IntArray,
    floor: float,
    out: FloatArray,
    positions: IntArray,
) -> None:
    """``out[r, positions[f]]`` = ring field ``f`` of window ``r``.

    Parameters
    ----------
    excess : array of shape (R, n_sectors, E)
        Each sector's excess (``introspect.hazard.ring_excess``) over the window's last
        ``E`` steps, oldest first; ``E`` is at least every field's window minus one.
    windows : array of shape (R, n_rows, W)
        The stacked raw windows; ``sectors`` are the rows of the sectors' ranges.
    ops : int array of shape (F,)
        Each field's place in :data:`RING_OPS`.
    lengths : int array of shape (F,)
        Each field's window (samples; it reads ``lengths[f] - 1`` steps of excess).
    floor : float
        The range floor of ``ring_contact``.
    out : array of shape (R, n_out)
    positions : int array of shape (F,)
    """
    n_sectors = sectors.shape[0]
    steps = excess.shape[2]
    last = windows.shape[2] - 1
    scratch = np.empty(max(steps, 1))
    for r in range(excess.shape[0]):
        for f in range(ops.shape[0]):
            op = ops[f]
            s = steps - (lengths[f] - 1)
            if op == 0:
                value = math.inf
                for k in range(n_sectors):
                    value = min(value, windows[r, sectors[k], last])
            elif s == steps:  # a window of one sample has no step
                value = 0.0
            elif op == 3:
                value = math.inf
                for i in range(s, steps):
                    high = -math.inf
                    for k in range(n_sectors):
                        high = max(high, excess[r, k, i])
                    value = min(value, high)
            else:
                value = -math.inf
                for k in range(n_sectors):
                    if op == 1:
                        low = math.inf
                        for i in range(s, steps):
                            low = min(low, excess[r, k, i])
                        value = max(value, low)
                    elif op == 2:
                        value = max(value, _median(excess, r, k, s, scratch))
                    else:
                        held = max(_median(excess, r, k, s, scratch), 0.0)
                        value = max(value, held / max(windows[r, sectors[k], last], floor))
            out[r, positions[f]] = value


SLIDE_OPS: tuple[str, ...] = ("slide_contact", "slide_braking")
"""The slide aggregations :func:`slide_values` computes; a field's op code is its place here."""


@_jit
def slide_values(
    windows: FloatArray,
    rows: IntArray,
    bearings: FloatArray,
    ops: IntArray,
    lengths: IntArray,
    floor: float,
    out: FloatArray,
    positions: IntArray,
) -> None:
    """``out[r, positions[f]]`` = slide field ``f`` of window ``r``.

    Parameters
    ----------
    windows : array of shape (R, n_rows, W)
        The stacked raw windows, oldest first.
    rows : int array of shape (5 + n_sectors,)
        The rows of vx, vy, heading, the ground velocity ahead and to the left, then the
        sectors' ranges (``introspect.hazard.slide_excess``).
    bearings : array of shape (n_sectors,)
    ops : int array of shape (F,)
        Each field's place in :data:`SLIDE_OPS`.
    lengths : int array of shape (F,)
        Each field's window: it reads the last ``lengths[f]`` samples.
    floor : float
        The range floor.
    out : array of shape (R, n_out)
    positions : int array of shape (F,)
    """
    n_sectors = bearings.shape[0]
    width = windows.shape[2]
    last = width - 1
    cos_b, sin_b = np.cos(bearings), np.sin(bearings)
    # the gap of the ground's velocity to the wheels' in the robot frame, ahead and left
    # (slide_contact), or the ground's velocity itself (slide_braking)
    ahead_gap, left_gap = np.empty(width), np.empty(width)
    scratch = np.empty((1, 1, width))
    sorted_ = np.empty(width)
    vx, vy, theta, ahead, left = rows[0], rows[1], rows[2], rows[3], rows[4]
    first = width - lengths.max() if lengths.shape[0] else width
    for r in range(windows.shape[0]):
        for i in range(first, width):
            c, h = math.cos(windows[r, theta, i]), math.sin(windows[r, theta, i])
            wheels_ahead = windows[r, vx, i] * c + windows[r, vy, i] * h
            wheels_left = windows[r, vy, i] * c - windows[r, vx, i] * h
            ahead_gap[i] = windows[r, ahead, i] - wheels_ahead
            left_gap[i] = windows[r, left, i] - wheels_left
        for f in range(ops.shape[0]):
            s = width - lengths[f]
            value = -math.inf
            for k in range(n_sectors):
                for i in range(s, width):
                    if ops[f] == 0:
                        u, v = ahead_gap[i], left_gap[i]
                    else:
                        u, v = windows[r, ahead, i], windows[r, left, i]
                    scratch[0, 0, i] = u * cos_b[k] + v * sin_b[k]
                held = max(_median(scratch, 0, 0, s, sorted_), 0.0)
                reach = max(windows[r, rows[5 + k], last], floor)
                value = max(value, held / reach if ops[f] == 0 else held * held / (2.0 * reach))
            out[r, positions[f]] = value
