"""Compiled kernel of the hazard's raw-signal fields: every field of every window in one call.

Pure numba code on arrays, no validation. :data:`introspect.hazard.HAZARD_AGGREGATIONS`
defines each aggregation with numpy; this kernel computes the same values (to rounding:
its sums run in sample order) without numpy's per-call overhead, which is what a single
robot's update pays for 27 small fields. The live tracker and the batch computation both
use it, so the live hazard equals the batch one.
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
)
"""The aggregations the kernel computes; a field's op code is its place here."""

N_CONSTANTS = 4
"""``constants`` of :func:`field_values`: range floor, steady tolerance, response
tolerance, log-std floor (:mod:`introspect.hazard`'s constants of the same names)."""


@_jit_inline
def _mean(x: FloatArray) -> float:
    total = 0.0
    for v in x:
        total += v
    return total / x.shape[0]


@_jit_inline
def _std(x: FloatArray) -> float:
    m = _mean(x)
    total = 0.0
    for v in x:
        total += (v - m) * (v - m)
    return math.sqrt(total / x.shape[0])


@_jit_inline
def _wrapped_sum(x: FloatArray) -> float:
    total = 0.0
    for i in range(1, x.shape[0]):
        total += (x[i] - x[i - 1] + math.pi) % (2.0 * math.pi) - math.pi
    return total


@_jit_inline
def _norms(a: FloatArray, b: FloatArray) -> FloatArray:
    out = np.empty(a.shape[0])
    for i in range(a.shape[0]):
        out[i] = math.hypot(a[i], b[i])
    return out


@_jit_inline
def _path_length(a: FloatArray, b: FloatArray) -> float:
    total = 0.0
    for i in range(1, a.shape[0]):
        total += math.hypot(a[i] - a[i - 1], b[i] - b[i - 1])
    return total


@_jit_inline
def _slope(a: FloatArray) -> float:
    w = a.shape[0]
    if w < 2:
        return 0.0
    centre = (w - 1) / 2.0
    num = 0.0
    den = 0.0
    for i in range(w):
        x = i - centre
        num += a[i] * x
        den += x * x
    return num / den


@_jit_inline
def _contact(r: FloatArray, vx: FloatArray, vy: FloatArray, floor: float) -> float:
    w = r.shape[0]
    return math.hypot(vx[w - 1], vy[w - 1]) / max(r[w - 1], floor)


@_jit_inline
def _value(
    op: int, x: FloatArray, y: FloatArray, u: FloatArray, v: FloatArray, k: FloatArray
) -> float:
    """Op ``op`` of :data:`OPS` on the window's columns ``x, y, u, v`` (unused ones ignored)."""
    w = x.shape[0]
    if op == 0:
        return _mean(x)
    if op == 1:
        return _std(x)
    if op == 2:
        return x.min()
    if op == 3:
        return x.max()
    if op == 4:
        return x.max() - x.min()
    if op == 5:
        return x[0]
    if op == 6:
        return x[w - 1]
    if op == 7:
        total = 0.0
        for a in x:
            total += a
        return total
    if op == 8:
        return _mean(np.abs(x))
    if op == 9:
        return x[w - 1] - x[0]
    if op == 10:
        return x[0] - x[w - 1]
    if op == 11:
        return _wrapped_sum(x)
    if op == 12:
        return abs(_wrapped_sum(x))
    if op == 13:
        return _mean(_norms(x, y))
    if op == 14:
        return _std(_norms(x, y))
    if op == 15:
        return math.hypot(x[w - 1] - x[0], y[w - 1] - y[0])
    if op == 16:
        return _path_length(x, y)
    if op == 17:
        path = _path_length(x, y)
        if path > 1e-12:
            return math.hypot(x[w - 1] - x[0], y[w - 1] - y[0]) / path
        return 0.0
    if op == 18:
        return _slope(x)
    if op == 19:
        return math.log10(_std(x) + k[3])
    if op == 20:
        return _contact(x, y, u, k[0])
    if op == 21:
        return _contact(x, y, u, k[0]) if _std(v) <= k[1] else 0.0
    if op == 22:
        return _mean(np.abs(x - y)) if _std(y) <= k[2] else 0.0
    if op == 23:
        low = math.inf
        for i in range(w):
            low = min(low, math.hypot(y[i], u[i]) - x[i])
        return low
    # op == 24, closing_excess
    low = math.inf if w > 1 else 0.0
    for i in range(1, w):
        low = min(low, x[i - 1] - x[i] - y[i])
    return low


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
            cut = last - lengths[f]
            window = windows[r]
            out[r, positions[f]] = _value(
                ops[f],
                window[rows[f, 0], cut:],
                window[rows[f, 1], cut:],
                window[rows[f, 2], cut:],
                window[rows[f, 3], cut:],
                constants,
            )
