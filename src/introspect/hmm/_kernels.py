"""Compiled HMM kernels: filter step, scaled forward/backward, E-step statistics, Viterbi.

Pure numerical functions on arrays, compiled with numba (``cache=True``); they do no
validation. Callers (:mod:`introspect.hmm.em`, :mod:`introspect.hmm.inference`, the
monitor) check shapes and values first. Every per-sequence kernel takes the same three
arrays, as hmmlearn's C++ core and dynamax do::

    (startprob, transmat, frameprob)   # shapes (N,), (N, N), (T, N)

where ``frameprob[t, s]`` is the likelihood of the evidence item seen at step ``t``
under state ``s`` (the code book's emission probability, times the label evidence
weight while learning). Viterbi takes the logarithms of the same three arrays.

Scaling (Rabiner 1989, §V.A; the paper's §3.3.2). With ``n_t = Σ_j (α̂_{t-1} A)_j f_t(j)``
the one-step predictive probability and ``c_t = 1 / n_t`` Rabiner's scaling factor:

* ``α̂_t = normalise((α̂_{t-1} A) ∘ f_t)``: the filtered belief ``P(q_t | e_1..e_t)``;
* ``β̂_{T-1} = c_{T-1}``, ``β̂_t = c_t · A (f_{t+1} ∘ β̂_{t+1})``;
* ``log P(h) = Σ_t log n_t``;
* ``γ_t = α̂_t ∘ β̂_t · n_t`` (note ``α̂_t β̂_t = c_t γ_t``, not ``γ_t``: the seed's
  equation 3 divides by ``Σ α̂β̂``, which we replace by the standard ``Σ γ``);
* ``ξ_t(i, j) = α̂_t(i) A(i, j) f_{t+1}(j) β̂_{t+1}(j)``, exactly, with no ``1/P`` term.

Underflow guard. Entries of a belief ``α̂_t`` or of a backward vector ``f ∘ β̂`` below
:data:`UNDERFLOW_GUARD` (1e-150) are set to 0 before they enter the next
matrix-vector product. Without it, a fitted model drives the beliefs of implausible
states through the subnormal range (< 2.2e-308), where each multiplication is 10-100
times slower: measured on the default navigation set, one EM iteration went from
0.05 s to 0.45 s as training progressed. With the factors of every product kept at or
above 1e-150 (EM keeps positive probabilities at or above the same value), no product
is subnormal. The change is below 1e-140 relative, far under any tolerance here.

A step whose predictive probability ``n_t`` is below the smallest normal double
(:data:`TINY`, about 2.2e-308) counts as impossible: the sequence gets log-probability
``-inf`` and the filter returns an all-zero belief. No kernel ever returns NaN for a
finite, non-negative input.

The online monitor must use :func:`filter_start` and :func:`filter_step`; :func:`forward`
is built from the very same compiled steps, so batch and streaming filtering cannot
drift apart.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numpy as np
import numpy.typing as npt
from numba import types
from numba.extending import overload

from introspect._simd import (
    vadd,
    vbroadcast,
    vlane,
    vload,
    vmul,
    vselect_greater,
    vsplat,
    vstore,
    vzeros,
)
from introspect.hmm._products import PANEL, F32Array, step_product_into

__all__ = [
    "TINY",
    "UNDERFLOW_GUARD",
    "backward",
    "block_bounds",
    "estep_lockstep",
    "estep_sparse",
    "filter_start",
    "filter_step",
    "forward",
    "frame_likelihoods_into",
    "lockstep_layout",
    "log_likelihoods_lockstep",
    "posteriors",
    "posteriors_lockstep",
    "sufficient_statistics",
    "viterbi",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
FrameArray = npt.NDArray[np.floating[Any]]
"""Frames and lattices of the lockstep E-step: float64, or float32 (single precision)."""

TINY = float(np.finfo(np.float64).tiny)
"""Predictive probabilities below this count as zero (hmmlearn's scaling pass does the same)."""

UNDERFLOW_GUARD = 1e-150
"""Belief and backward entries below this are set to 0 (the module's underflow guard)."""

_F = TypeVar("_F", bound=Callable[..., Any])


def _jit(fn: _F) -> _F:
    """``numba.njit(cache=True)`` that keeps the function's type for mypy."""
    return cast(_F, numba.njit(cache=True)(fn))


def _jit_inline(fn: _F) -> _F:
    """:func:`_jit`, inlined into its callers (a call costs a reference count per array)."""
    return cast(_F, numba.njit(cache=True, inline="always")(fn))


def _jit_nogil(fn: _F) -> _F:
    """``numba.njit(cache=True, nogil=True)`` that keeps the function's type for mypy."""
    return cast(_F, numba.njit(cache=True, nogil=True)(fn))


# --------------------------------------------------------------------------- frame likelihoods


@_jit
def frame_likelihoods_into(
    emission_t: FloatArray,
    symbols: IntArray,
    table: FloatArray,
    index: IntArray,
    rows: IntArray,
    out: FloatArray,
) -> None:
    """``out[i, s] = emission_t[symbols[r], s] · table[index[r], s]`` with ``r = rows[i]``.

    The weighted frame likelihoods of the steps ``rows``, in that order, in one pass:
    EM rebuilds them every iteration, and a gather followed by a multiplication would
    write and read the (T, N) array twice. ``emission_t`` is θ transposed, (M, N); the
    weights of step ``r`` are row ``index[r]`` of ``table`` (a (T, N) weight matrix is
    its own table, with ``index = arange(T)``).
    """
    n_states = out.shape[1]
    for i in range(rows.shape[0]):
        r = rows[i]
        code = symbols[r]
        w = index[r]
        for s in range(n_states):
            out[i, s] = emission_t[code, s] * table[w, s]


@_jit_inline
def _channel_offsets(level_table: FloatArray, codes: IntArray, r: int, offsets: IntArray) -> int:
    # flat offsets in level_table of step r's rows, in channel order, missing codes (-1)
    # left out; returns how many
    n_levels, n_states = level_table.shape[1], level_table.shape[2]
    n_used = 0
    for c in range(codes.shape[1]):
        if codes[r, c] >= 0:
            offsets[n_used] = (c * n_levels + codes[r, c]) * n_states
            n_used += 1
    return n_used


@_jit_inline
def _product_row_into(
    item: FloatArray,
    kappa: FloatArray,
    levels: FloatArray,
    offsets: IntArray,
    n_used: int,
    row: FloatArray,
) -> float:
    # row = item ∘ κ ∘ the level rows at `offsets` of the flat level table `levels`,
    # multiplied in channel order; returns the row's largest entry (0 if none is
    # positive). Sixteen states at a time, their running products in four registers over
    # every channel (a loop over the row per channel reloaded and stored the row each
    # time), and the maximum taken there, exactly (a compare and select per entry); then
    # four states at a time, then one
    n_states = row.shape[0]
    top0 = top1 = top2 = top3 = vzeros(row)
    tiled = n_states - n_states % 16
    for s in range(0, tiled, 16):
        a0 = vmul(vload(item, s), vload(kappa, s))
        a1 = vmul(vload(item, s + 4), vload(kappa, s + 4))
        a2 = vmul(vload(item, s + 8), vload(kappa, s + 8))
        a3 = vmul(vload(item, s + 12), vload(kappa, s + 12))
        for q in range(n_used):
            at = offsets[q] + s
            a0 = vmul(a0, vload(levels, at))
            a1 = vmul(a1, vload(levels, at + 4))
            a2 = vmul(a2, vload(levels, at + 8))
            a3 = vmul(a3, vload(levels, at + 12))
        vstore(row, s, a0)
        vstore(row, s + 4, a1)
        vstore(row, s + 8, a2)
        vstore(row, s + 12, a3)
        top0 = vselect_greater(a0, top0, a0, top0)
        top1 = vselect_greater(a1, top1, a1, top1)
        top2 = vselect_greater(a2, top2, a2, top2)
        top3 = vselect_greater(a3, top3, a3, top3)
    quads = n_states - n_states % 4
    for s in range(tiled, quads, 4):
        a0 = vmul(vload(item, s), vload(kappa, s))
        for q in range(n_used):
            a0 = vmul(a0, vload(levels, offsets[q] + s))
        vstore(row, s, a0)
        top0 = vselect_greater(a0, top0, a0, top0)
    top = 0.0
    for j in range(4):
        for v in (vlane(top0, j), vlane(top1, j), vlane(top2, j), vlane(top3, j)):
            top = v if v > top else top
    for s in range(quads, n_states):
        v = item[s] * kappa[s]
        for q in range(n_used):
            v *= levels[offsets[q] + s]
        row[s] = v
        top = v if v > top else top
    return top


@_jit
def product_frames_into(
    item_table: FloatArray,
    symbols: IntArray,
    level_table: FloatArray,
    codes: IntArray,
    table: FloatArray,
    index: IntArray,
    rows: IntArray,
    out: FloatArray,
) -> None:
    """``out[i, s] = item_table[e_r, s] · Π_c level_table[c, codes[r, c], s] · κ[r, s]``.

    With ``r = rows[i]``, ``e_r = symbols[r]`` and ``κ[r] = table[index[r]]``: the frames
    of an item and further channels as a product of table rows, in one pass. EM passes
    ``θᵀ`` raised to ``w · a`` and ``φ`` raised to ``w``, as (C, L, N), which makes the
    tempered frames of :func:`introspect.hmm.em.channel_log_frames` without an ``exp``
    or a ``log`` per entry (those were most of the cost); a code of -1 adds nothing.
    The factors are multiplied in channel order, so the result does not depend on how
    many channels one sweep over the states takes.
    """
    items = np.ascontiguousarray(item_table)
    kappas = np.ascontiguousarray(table)
    levels = np.ascontiguousarray(level_table)
    flat = levels.reshape(levels.size)
    offsets = np.empty(codes.shape[1], dtype=np.int64)
    for i in range(rows.shape[0]):
        r = rows[i]
        n_used = _channel_offsets(levels, codes, r, offsets)
        _product_row_into(items[symbols[r]], kappas[index[r]], flat, offsets, n_used, out[i])


@_jit_inline
def _rescaled_row_into(row: FloatArray, out: FrameArray, lanes: FloatArray) -> float:
    # out = row / max(row), rounded to out's precision; returns log max(row), or 0 (and
    # zeros) for a row without a positive entry. The maximum is taken over the eight
    # `lanes` (an elementwise loop, so it vectorises): exact, so the same as one running
    # maximum
    n = row.shape[0]
    lanes[:] = 0.0
    n_even = n - n % 8
    for c0 in range(0, n_even, 8):
        for j in range(8):
            v = row[c0 + j]
            lanes[j] = v if v > lanes[j] else lanes[j]
    top = 0.0
    for j in range(8):
        top = lanes[j] if lanes[j] > top else top
    for c in range(n_even, n):
        top = row[c] if row[c] > top else top
    return _scaled_row_into(row, top, out)


@_jit_inline
def _scaled_row_into(row: FloatArray, top: float, out: FrameArray) -> float:
    # out = row / top for the row's largest entry `top`, as _rescaled_row_into
    n = row.shape[0]
    if not top > 0.0:
        for c in range(n):
            out[c] = 0.0
        return 0.0
    inv = 1.0 / top
    for c in range(n):
        out[c] = row[c] * inv
    return np.log(top)


@_jit
def rescaled_rows_into(frames: FloatArray, out: FrameArray, log_scale: FloatArray) -> None:
    """``out[i] = frames[i] / max(frames[i])`` and ``log_scale[i] = log max(frames[i])``.

    For a single-precision E-step: a step's frame likelihoods can all lie below float32's
    range (θ floors, many tempered channels), which would make a possible history look
    impossible. Divided by their largest entry they lie in [0, 1] with a 1 in each row;
    the forward pass normalises every step anyway, so γ and ξ are unchanged and the
    log-likelihood is the scaled one plus ``Σ log_scale``. Entries below float32's range
    relative to the row's largest become 0, as the lattice's guard would drop them. A row
    of zeros stays zeros (``log_scale`` 0): the impossible step is still found.
    """
    lanes = np.empty(8)
    for i in range(frames.shape[0]):
        log_scale[i] = _rescaled_row_into(frames[i], out[i], lanes)


@_jit
def product_frames_rescaled_into(
    item_table: FloatArray,
    symbols: IntArray,
    level_table: FloatArray,
    codes: IntArray,
    table: FloatArray,
    index: IntArray,
    rows: IntArray,
    out: FrameArray,
    log_scale: FloatArray,
) -> None:
    """:func:`product_frames_into` then :func:`rescaled_rows_into`, row by row.

    The same numbers as the two kernels one after the other, without the (R, N) array of
    float64 frames between them: each row is made in float64 in a buffer that stays in
    cache and is written once, rescaled, in ``out``'s precision.
    """
    items = np.ascontiguousarray(item_table)
    kappas = np.ascontiguousarray(table)
    levels = np.ascontiguousarray(level_table)
    flat = levels.reshape(levels.size)
    offsets = np.empty(codes.shape[1], dtype=np.int64)
    row = np.empty(out.shape[1])
    for i in range(rows.shape[0]):
        r = rows[i]
        n_used = _channel_offsets(levels, codes, r, offsets)
        top = _product_row_into(items[symbols[r]], kappas[index[r]], flat, offsets, n_used, row)
        log_scale[i] = _scaled_row_into(row, top, out[i])


# --------------------------------------------------------------------------- filter step


@_jit
def _vecmat_into(vector: FloatArray, matrix: FloatArray, out: FloatArray) -> None:
    """``out ← vector @ matrix`` for a square matrix; ``out`` must not alias ``vector``.

    Four rows at a time, inner loop contiguous, so it vectorises and ``out`` is loaded
    and stored a quarter as often. The order of the additions is fixed by the code (no
    fast-math), so the result does not depend on where the function is called from.
    """
    n = matrix.shape[0]
    for j in range(n):
        out[j] = 0.0
    i = 0
    while i + 4 <= n:
        v0 = vector[i]
        v1 = vector[i + 1]
        v2 = vector[i + 2]
        v3 = vector[i + 3]
        r0 = matrix[i]
        r1 = matrix[i + 1]
        r2 = matrix[i + 2]
        r3 = matrix[i + 3]
        for j in range(n):
            out[j] += (v0 * r0[j] + v1 * r1[j]) + (v2 * r2[j] + v3 * r3[j])
        i += 4
    while i < n:
        v = vector[i]
        row = matrix[i]
        for j in range(n):
            out[j] += v * row[j]
        i += 1


@_jit
def _condition_into(predicted: FloatArray, frame: FloatArray, out: FloatArray) -> float:
    """``out ← normalise(predicted ∘ frame)``; returns the norm (0.0 and zeros if impossible).

    Entries of ``out`` below :data:`UNDERFLOW_GUARD` are set to 0. ``out`` may alias
    ``predicted``.
    """
    return _condition_guarded_into(predicted, frame, out, UNDERFLOW_GUARD)


@_jit
def _condition_guarded_into(
    predicted: FrameArray, frame: FrameArray, out: FrameArray, guard: float
) -> float:
    """:func:`_condition_into` with entries of ``out`` below ``guard`` set to 0.

    The norm is summed in four interleaved partial sums (a fixed order) to shorten the
    chain of dependent additions.
    """
    n = predicted.shape[0]
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    s3 = 0.0
    j = 0
    while j + 4 <= n:
        v0 = predicted[j] * frame[j]
        v1 = predicted[j + 1] * frame[j + 1]
        v2 = predicted[j + 2] * frame[j + 2]
        v3 = predicted[j + 3] * frame[j + 3]
        out[j] = v0
        out[j + 1] = v1
        out[j + 2] = v2
        out[j + 3] = v3
        s0 += v0
        s1 += v1
        s2 += v2
        s3 += v3
        j += 4
    while j < n:
        v = predicted[j] * frame[j]
        out[j] = v
        s0 += v
        j += 1
    norm = (s0 + s1) + (s2 + s3)
    if not norm >= TINY:  # also catches NaN
        for j in range(n):
            out[j] = 0.0
        return 0.0
    inv = 1.0 / norm
    for j in range(n):
        v = out[j] * inv
        out[j] = v if v >= guard else 0.0
    return norm


@_jit
def _step_into(
    belief: FloatArray, transmat: FloatArray, frame: FloatArray, out: FloatArray
) -> float:
    """One filter step, ``out ← normalise((belief @ transmat) ∘ frame)``; returns the norm.

    ``out`` must not alias ``belief``.
    """
    _vecmat_into(belief, transmat, out)
    return _condition_into(out, frame, out)


@_jit
def _filter_step_1d(
    belief: FloatArray, transmat: FloatArray, frame: FloatArray
) -> tuple[FloatArray, float]:
    out = np.empty(transmat.shape[0])
    norm = _step_into(belief, transmat, frame, out)
    return out, np.log(norm) if norm > 0.0 else -np.inf


@_jit
def _filter_step_2d(
    belief: FloatArray, transmat: FloatArray, frame: FloatArray
) -> tuple[FloatArray, FloatArray]:
    n_runs = belief.shape[0]
    out = np.empty((n_runs, transmat.shape[0]))
    log_norm = np.empty(n_runs)
    for r in range(n_runs):
        norm = _step_into(belief[r], transmat, frame[r], out[r])
        log_norm[r] = np.log(norm) if norm > 0.0 else -np.inf
    return out, log_norm


@_jit
def _filter_start_1d(startprob: FloatArray, frame: FloatArray) -> tuple[FloatArray, float]:
    out = np.empty(startprob.shape[0])
    norm = _condition_into(startprob, frame, out)
    return out, np.log(norm) if norm > 0.0 else -np.inf


@_jit
def _filter_start_2d(startprob: FloatArray, frame: FloatArray) -> tuple[FloatArray, FloatArray]:
    n_runs = frame.shape[0]
    out = np.empty((n_runs, startprob.shape[0]))
    log_norm = np.empty(n_runs)
    for r in range(n_runs):
        norm = _condition_into(startprob, frame[r], out[r])
        log_norm[r] = np.log(norm) if norm > 0.0 else -np.inf
    return out, log_norm


def filter_start(startprob: FloatArray, frame: FloatArray) -> tuple[FloatArray, Any]:
    """The filter's first belief, ``normalise(startprob ∘ frame)``, before any transition.

    Parameters
    ----------
    startprob : array of shape (N,)
    frame : array of shape (N,) or (R, N)
        Likelihood of the first evidence item under each state, for one run or ``R``.

    Returns
    -------
    belief : array of shape (N,) or (R, N)
        All zeros where the first evidence item is impossible.
    log_norm : float or array of shape (R,)
        ``log P(e_1)``; ``-inf`` where impossible.
    """
    startprob = np.ascontiguousarray(startprob, dtype=np.float64)
    frame = np.ascontiguousarray(frame, dtype=np.float64)
    if frame.ndim == 1:
        out, log_norm = _filter_start_1d(startprob, frame)
        return out, float(log_norm)
    return _filter_start_2d(startprob, frame)


def filter_step(
    belief: FloatArray, transmat: FloatArray, frame: FloatArray
) -> tuple[FloatArray, Any]:
    """One step of the normalised forward filter.

    ``new_belief = normalise((belief @ transmat) ∘ frame)``, for one run or for ``R``
    runs at once (the online monitor watching several robots).

    Parameters
    ----------
    belief : array of shape (N,) or (R, N)
        The filtered state distribution after the previous evidence item.
    transmat : array of shape (N, N)
    frame : array of shape (N,) or (R, N)
        Likelihood of the new evidence item under each state.

    Returns
    -------
    new_belief : array of shape (N,) or (R, N)
        All zeros where the new evidence item is impossible.
    log_norm : float or array of shape (R,)
        ``log P(e_t | e_1..e_{t-1})``: the log of the normaliser, ``-inf`` where the
        evidence item is impossible.
    """
    belief = np.ascontiguousarray(belief, dtype=np.float64)
    transmat = np.ascontiguousarray(transmat, dtype=np.float64)
    frame = np.ascontiguousarray(frame, dtype=np.float64)
    if belief.ndim == 1:
        out, log_norm = _filter_step_1d(belief, transmat, frame)
        return out, float(log_norm)
    return _filter_step_2d(belief, transmat, frame)


# --------------------------------------------------------------------------- forward / backward


@_jit
def _forward_into(
    startprob: FloatArray,
    transmat: FloatArray,
    frameprob: FloatArray,
    alpha: FloatArray,
    scaling: FloatArray,
) -> float:
    """Scaled forward pass into ``alpha`` (T, N) and ``scaling`` (T,); returns log P.

    Built from :func:`_step_into`, the online filter's step. Stops at the first
    impossible step, returning ``-inf`` (later rows are left unset).
    """
    n_steps = frameprob.shape[0]
    norm = _condition_into(startprob, frameprob[0], alpha[0])
    if norm == 0.0:
        return -np.inf
    scaling[0] = 1.0 / norm
    log_prob = np.log(norm)
    for t in range(1, n_steps):
        norm = _step_into(alpha[t - 1], transmat, frameprob[t], alpha[t])
        if norm == 0.0:
            return -np.inf
        scaling[t] = 1.0 / norm
        log_prob += np.log(norm)
    return log_prob


@_jit
def forward(
    startprob: FloatArray, transmat: FloatArray, frameprob: FloatArray
) -> tuple[float, FloatArray, FloatArray]:
    """Scaled forward pass of one sequence (Rabiner scaling).

    Parameters
    ----------
    startprob : array of shape (N,)
    transmat : array of shape (N, N)
    frameprob : array of shape (T, N)

    Returns
    -------
    log_prob : float
        ``log P(e_1..e_T)``; ``-inf`` if the sequence is impossible.
    alpha : array of shape (T, N)
        Scaled forward lattice ``α̂_t``, i.e. the filtered beliefs (rows sum to 1).
        Rows from the first impossible step on are zero.
    scaling : array of shape (T,)
        Rabiner's ``c_t = 1 / P(e_t | e_1..e_{t-1})`` (``inf`` from the first
        impossible step on).
    """
    n_steps, n_states = frameprob.shape
    alpha = np.zeros((n_steps, n_states))
    scaling = np.full(n_steps, np.inf)
    log_prob = _forward_into(startprob, transmat, frameprob, alpha, scaling)
    return log_prob, alpha, scaling


@_jit
def _backward_step_into(
    transmat_t: FloatArray, frame: FloatArray, beta_next: FloatArray, g: FloatArray, out: FloatArray
) -> None:
    """``g ← frame ∘ beta_next``; ``out ← transmat @ g`` (unscaled). ``transmat_t`` = Aᵀ.

    Entries of ``g`` below :data:`UNDERFLOW_GUARD` are set to 0.
    """
    for j in range(g.shape[0]):
        v = frame[j] * beta_next[j]
        g[j] = v if v >= UNDERFLOW_GUARD else 0.0
    _vecmat_into(g, transmat_t, out)


@_jit
def backward(transmat: FloatArray, frameprob: FloatArray, scaling: FloatArray) -> FloatArray:
    """Scaled backward pass of one sequence, using the forward pass's scaling factors.

    The start probabilities play no part in the backward recursion, so unlike the
    other kernels this one does not take them.

    Parameters
    ----------
    transmat : array of shape (N, N)
    frameprob : array of shape (T, N)
    scaling : array of shape (T,)
        ``c_t`` from :func:`forward` (the sequence must be possible).

    Returns
    -------
    beta : array of shape (T, N)
        ``β̂_{T-1} = c_{T-1}``, ``β̂_t = c_t · A (f_{t+1} ∘ β̂_{t+1})``; hmmlearn's
        ``backward_scaling`` convention, so ``α̂_t ∘ β̂_t = c_t γ_t``.
    """
    n_steps, n_states = frameprob.shape
    transmat_t = np.ascontiguousarray(transmat.T)
    beta = np.empty((n_steps, n_states))
    g = np.empty(n_states)
    beta[n_steps - 1, :] = scaling[n_steps - 1]
    for t in range(n_steps - 2, -1, -1):
        _backward_step_into(transmat_t, frameprob[t + 1], beta[t + 1], g, beta[t])
        c = scaling[t]
        for i in range(n_states):
            beta[t, i] *= c
    return beta


# --------------------------------------------------------------------------- posteriors


@_jit
def posteriors(
    startprob: FloatArray, transmat: FloatArray, frameprob: FloatArray
) -> tuple[float, FloatArray, FloatArray]:
    """Filtered and smoothed state probabilities of one sequence.

    Parameters
    ----------
    startprob : array of shape (N,)
    transmat : array of shape (N, N)
    frameprob : array of shape (T, N)

    Returns
    -------
    log_prob : float
        ``-inf`` if the sequence is impossible; then both lattices are zero from the
        first impossible step on (``smoothed`` entirely).
    filtered : array of shape (T, N)
        ``P(q_t | e_1..e_t)``, the online monitor's belief (``α̂_t``).
    smoothed : array of shape (T, N)
        ``P(q_t | e_1..e_T)``, Rabiner's ``γ_t``.
    """
    n_steps, n_states = frameprob.shape
    log_prob, alpha, scaling = forward(startprob, transmat, frameprob)
    smoothed = np.zeros((n_steps, n_states))
    if log_prob == -np.inf:
        return log_prob, alpha, smoothed
    transmat_t = np.ascontiguousarray(transmat.T)
    beta = np.empty(n_states)
    g = np.empty(n_states)
    ag = np.empty(n_states)
    beta[:] = scaling[n_steps - 1]
    smoothed[n_steps - 1, :] = alpha[n_steps - 1]
    for t in range(n_steps - 2, -1, -1):
        _backward_step_into(transmat_t, frameprob[t + 1], beta, g, ag)
        c = scaling[t]
        for i in range(n_states):
            smoothed[t, i] = alpha[t, i] * ag[i]
            beta[i] = ag[i] * c
    return log_prob, alpha, smoothed


# --------------------------------------------------------------------------- E-step


@_jit
def _add_outer_sum_into(g_lattice: FloatArray, alpha: FloatArray, acc: FloatArray) -> None:
    """``acc[j, i] += Σ_{t < T-1} g_lattice[t + 1, j] · alpha[t, i]`` (a GEMM, ``gᵀ α``).

    Four time steps at a time, so ``acc`` is loaded and stored a quarter as often;
    the order of the additions is fixed.
    """
    n_steps, n_states = alpha.shape
    t = 0
    while t + 5 <= n_steps:
        a0 = alpha[t]
        a1 = alpha[t + 1]
        a2 = alpha[t + 2]
        a3 = alpha[t + 3]
        for j in range(n_states):
            g0 = g_lattice[t + 1, j]
            g1 = g_lattice[t + 2, j]
            g2 = g_lattice[t + 3, j]
            g3 = g_lattice[t + 4, j]
            row = acc[j]
            for i in range(n_states):
                row[i] += (g0 * a0[i] + g1 * a1[i]) + (g2 * a2[i] + g3 * a3[i])
        t += 4
    while t + 1 < n_steps:
        a0 = alpha[t]
        for j in range(n_states):
            g0 = g_lattice[t + 1, j]
            row = acc[j]
            for i in range(n_states):
                row[i] += g0 * a0[i]
        t += 1


@_jit
def _accumulate_into(
    startprob: FloatArray,
    transmat: FloatArray,
    transmat_t: FloatArray,
    frameprob: FloatArray,
    symbols: IntArray,
    alpha: FloatArray,
    scaling: FloatArray,
    g_lattice: FloatArray,
    trans_t_acc: FloatArray,
    obs_t_acc: FloatArray,
    gamma: FloatArray,
    store_gamma: bool,
) -> float:
    """Forward pass, then a backward pass that accumulates the E-step statistics.

    Adds ``Σ_t α̂_t(i) f_{t+1}(j) β̂_{t+1}(j)`` to ``trans_t_acc[j, i]`` (transposed, not
    yet multiplied by ``A(i, j)``) and ``γ_t(s)`` to ``obs_t_acc[symbols[t], s]``.
    ``alpha``, ``scaling`` and ``g_lattice`` (rows ``f_t ∘ β̂_t``) are work space of
    the sequence's length. Returns log P; an impossible sequence adds nothing and
    returns ``-inf``.
    """
    n_steps, n_states = frameprob.shape
    log_prob = _forward_into(startprob, transmat, frameprob, alpha, scaling)
    if log_prob == -np.inf:
        return log_prob
    beta = np.empty(n_states)
    ag = np.empty(n_states)
    last = n_steps - 1
    beta[:] = scaling[last]
    row = obs_t_acc[symbols[last]]
    for i in range(n_states):
        row[i] += alpha[last, i]
        if store_gamma:
            gamma[last, i] = alpha[last, i]
    for t in range(n_steps - 2, -1, -1):
        # g_{t+1} = f_{t+1} ∘ β̂_{t+1};  ag = A g_{t+1};  β̂_t = c_t · ag;  γ_t = α̂_t ∘ ag
        _backward_step_into(transmat_t, frameprob[t + 1], beta, g_lattice[t + 1], ag)
        c = scaling[t]
        row = obs_t_acc[symbols[t]]
        for i in range(n_states):
            gam = alpha[t, i] * ag[i]
            row[i] += gam
            if store_gamma:
                gamma[t, i] = gam
            beta[i] = ag[i] * c
    _add_outer_sum_into(g_lattice, alpha, trans_t_acc)
    return log_prob


@_jit
def sufficient_statistics(
    startprob: FloatArray,
    transmat: FloatArray,
    frameprob: FloatArray,
    symbols: IntArray,
    n_symbols: int,
) -> tuple[float, FloatArray, FloatArray, FloatArray]:
    """E-step statistics of one sequence.

    Parameters
    ----------
    startprob : array of shape (N,)
    transmat : array of shape (N, N)
    frameprob : array of shape (T, N)
    symbols : int array of shape (T,)
        The evidence item seen at each step, in ``[0, n_symbols)``.
    n_symbols : int

    Returns
    -------
    log_prob : float
        ``-inf`` if impossible (then all statistics are zero).
    trans_counts : array of shape (N, N)
        Expected transition counts ``Σ_t ξ_t(i, j)``.
    obs_counts : array of shape (N, n_symbols)
        Expected emission counts ``Σ_{t: e_t = k} γ_t(j)``.
    gamma : array of shape (T, N)
        State posteriors ``γ_t``.
    """
    n_steps, n_states = frameprob.shape
    alpha = np.zeros((n_steps, n_states))
    scaling = np.full(n_steps, np.inf)
    g_lattice = np.zeros((n_steps, n_states))
    trans_t = np.zeros((n_states, n_states))
    obs_t = np.zeros((n_symbols, n_states))
    gamma = np.zeros((n_steps, n_states))
    transmat_t = np.ascontiguousarray(transmat.T)
    log_prob = _accumulate_into(
        startprob, transmat, transmat_t, frameprob, symbols, alpha, scaling, g_lattice,
        trans_t, obs_t, gamma, True,
    )  # fmt: skip
    trans_counts = transmat * trans_t.T
    return log_prob, trans_counts, np.ascontiguousarray(obs_t.T), gamma


def block_bounds(offsets: IntArray, n_blocks: int) -> IntArray:
    """Split histories into at most ``n_blocks`` contiguous blocks of similar total length.

    History ``k`` goes to block ``floor(n_blocks · m_k / T)`` where ``m_k`` is its middle
    position, so blocks cover about ``T / n_blocks`` steps each (fewer blocks when one
    history is longer than that).

    The split depends only on the lengths, never on the number of threads, so the
    per-block sums (added in block order) are the same bit for bit on any machine
    setting.

    Parameters
    ----------
    offsets : int array of shape (K + 1,)
        History ``k`` is ``[offsets[k], offsets[k + 1])``.
    n_blocks : int

    Returns
    -------
    int array of shape (B + 1,)
        Block ``b`` holds histories ``[bounds[b], bounds[b + 1])``.
    """
    n_hist = offsets.shape[0] - 1
    n_blocks = max(1, min(n_blocks, n_hist))
    start = offsets[0]
    total = max(int(offsets[-1] - start), 1)
    middles = (offsets[:-1] + offsets[1:] - 2 * start) / 2.0
    block_of = np.minimum((middles * n_blocks / total).astype(np.int64), n_blocks - 1)
    firsts = np.flatnonzero(np.diff(block_of)) + 1
    return np.concatenate([[0], firsts, [n_hist]]).astype(np.int64)


def lockstep_layout(
    offsets: IntArray, first: int, stop: int
) -> tuple[IntArray, IntArray, IntArray]:
    """The time-major order in which :func:`estep_lockstep` visits histories ``first .. stop-1``.

    Histories are ranked by decreasing length (ties in their order), so the ones still
    running at step ``t`` are always the first ``active[t]``. Row ``r`` of the layout is
    step ``t`` of the history of rank ``i`` at ``r = Σ_{u<t} active[u] + i``.

    Parameters
    ----------
    offsets : int array of shape (K + 1,)
        History ``k`` is rows ``[offsets[k], offsets[k + 1])``; lengths at least 1.
    first, stop : int
        The histories to lay out.

    Returns
    -------
    rows : int array of shape (R,)
        ``rows[r]`` is the row of the original (history-major) layout that goes to ``r``;
        ``R`` is the histories' total length.
    active : int array of shape (L,)
        Histories still running at each step; ``L`` is the longest length. Non-increasing.
    history : int array of shape (R,)
        The history (an index in ``[first, stop)``) of each row.
    """
    lengths = np.diff(offsets[first : stop + 1]).astype(np.int64)
    order = np.argsort(-lengths, kind="stable")
    ranked = lengths[order]
    active = np.searchsorted(-ranked, -np.arange(ranked[0]), side="left").astype(np.int64)
    starts = np.concatenate(([0], np.cumsum(active)))
    rank = np.repeat(np.arange(order.size), ranked)
    step = np.arange(rank.size) - np.repeat(np.cumsum(ranked) - ranked, ranked)
    rows = np.empty(rank.size, dtype=np.int64)
    history = np.empty(rank.size, dtype=np.int64)
    at = starts[step] + rank
    rows[at] = offsets[first + order[rank]] + step
    history[at] = first + order[rank]
    return rows, active, history


@_jit_nogil
def _lockstep_forward(
    startprob: FrameArray,
    transmat: FrameArray,
    frameprob: FrameArray,
    active: IntArray,
    history: IntArray,
    starts: IntArray,
    alpha: FrameArray,
    scaling: FloatArray,
    log_probs: FloatArray,
    guard: float,
    packed: F32Array,
) -> int:
    """α̂_t = normalise((α̂_{t-1} A) ∘ f_t) for every running history at once, in layout order.

    ``packed`` is ``A`` packed for the single-precision step products
    (:func:`~introspect.hmm._products.pack_columns`), or empty (BLAS).

    Entries of α̂_t below ``guard`` are set to 0; returns how many are not (the support).
    An impossible step gets ``c = 0`` (not ``inf``), which makes the backward vectors,
    hence γ and ξ, of its history zero.

    Each step's product goes to a small buffer that stays in cache, and conditioning
    writes the lattice's rows one after the other: a product written straight into the
    lattice stores to lines not yet in cache, a panel of each row at a time, which made
    the step products 20–30 % slower (docs/hmm.md).
    """
    support = 0
    for i in range(active[0]):
        log_probs[history[i]] = 0.0
    predicted_rows = np.empty((active[0], alpha.shape[1]), dtype=alpha.dtype)
    for t in range(active.shape[0]):
        lo = starts[t]
        m = active[t]
        if t > 0:
            prev = starts[t - 1]
            step_product_into(alpha[prev : prev + m], transmat, packed, predicted_rows[:m])
        for i in range(m):
            r = lo + i
            predicted = startprob if t == 0 else predicted_rows[i]
            norm = _condition_guarded_into(predicted, frameprob[r], alpha[r], guard)
            for s in range(alpha.shape[1]):  # the row is still in cache
                support += 1 if alpha[r, s] > 0.0 else 0
            if norm == 0.0:
                scaling[r] = 0.0
                log_probs[history[r]] = -np.inf
            else:
                scaling[r] = 1.0 / norm
                log_probs[history[r]] += np.log(norm)
    return support


@_jit_inline
def _gamma_beta_into(
    alpha_row: FrameArray,
    ag_row: FrameArray,
    c: float,
    has_next: bool,
    out: FrameArray,
    beta_row: FrameArray,
) -> None:
    # one backward step of one history: γ_t = α̂_t ∘ (A g_{t+1}) into `out` and
    # β̂_t = c_t (A g_{t+1}) into `beta_row`; at its last step (no next step) γ = α̂, β̂ = c
    if has_next:
        for s in range(out.shape[0]):
            out[s] = alpha_row[s] * ag_row[s]
            beta_row[s] = ag_row[s] * c
    else:
        for s in range(out.shape[0]):
            out[s] = alpha_row[s]
            beta_row[s] = c


PARTIAL_STEPS = 16
"""Steps of a single-precision backward pass whose γ are summed in float32 before the
float64 emission counts take them (:func:`gamma_partials`)."""


def gamma_partials(lattice: FrameArray, acc: FloatArray) -> FrameArray:
    """Where the backward pass sums γ before ``acc`` takes them, for ``lattice``'s dtype.

    float64: ``acc`` itself. float32: zeros shaped like ``acc``, in float32, which
    :func:`flush_partials` adds to ``acc`` every :data:`PARTIAL_STEPS` steps. Adding each
    γ_t row straight to the float64 counts made a read, a conversion, an add and a
    write of 8 bytes per entry, about a tenth of a single-precision E-step; a partial
    sum of at most ``PARTIAL_STEPS`` × (histories) float32 terms is within that many
    float32 roundings, the order of the products' own error. Compiled code only.
    """
    raise NotImplementedError("gamma_partials runs in compiled code only")


def flush_partials(partials: FrameArray, acc: FloatArray) -> None:
    """``acc += partials`` and ``partials ← 0`` for float32 partial sums; else nothing."""
    raise NotImplementedError("flush_partials runs in compiled code only")


@overload(gamma_partials, inline="always")
def _gamma_partials(lattice: Any, acc: Any) -> Any:
    if lattice.dtype == types.float32:

        def single(lattice: Any, acc: Any) -> Any:
            return np.zeros(acc.shape, dtype=np.float32)

        return single

    def double(lattice: Any, acc: Any) -> Any:
        return acc

    return double


@overload(flush_partials, inline="always")
def _flush_partials(partials: Any, acc: Any) -> Any:
    if partials.dtype == types.float32:

        def single(partials: Any, acc: Any) -> None:
            for k in range(acc.shape[0]):
                for s in range(acc.shape[1]):
                    acc[k, s] += partials[k, s]
                    partials[k, s] = 0.0

        return single

    def double(partials: Any, acc: Any) -> None:
        pass

    return double


@_jit_nogil
def _lockstep_backward(
    transmat_t: FrameArray,
    frameprob: FrameArray,
    targets: IntArray,
    active: IntArray,
    starts: IntArray,
    alpha: FrameArray,
    scaling: FloatArray,
    g_lattice: FrameArray,
    obs_t_acc: FloatArray,
    gamma: FrameArray,
    accumulate: bool,
    packed_t: F32Array,
) -> None:
    """The backward pass in layout order: γ_t into ``gamma``, or into ``obs_t_acc`` (by target).

    With ``accumulate``, ``g_lattice`` row ``r`` (step t of a history) gets
    ``f_{t+1} ∘ β̂_{t+1}`` of the same history (zero at its last step), the factor that
    pairs with ``α̂_t`` in Σξ, restricted to the states where ``α̂_{t+1}`` is not zero
    (the E-step's pruned lattice, see :func:`estep_lockstep`); otherwise ``gamma``
    (R, N) gets the smoothed probabilities, and may be ``g_lattice`` itself: a step's
    rows of ``g_lattice`` are read by its matrix product before its γ rows are written.
    With ``accumulate``, row r's γ is added to ``obs_t_acc[targets[r, k]]`` for every
    ``k`` whose target is not -1 (the first is the evidence item's).
    """
    n_states = transmat_t.shape[0]
    n_steps = active.shape[0]
    beta = np.empty((active[0], n_states), dtype=alpha.dtype)
    ag = np.empty((active[0], n_states), dtype=alpha.dtype)
    gam = np.empty(n_states, dtype=alpha.dtype)
    sums = gamma_partials(alpha, obs_t_acc)  # obs_t_acc itself in float64
    for t in range(n_steps - 1, -1, -1):
        if accumulate and t < n_steps - 1 and (n_steps - 1 - t) % PARTIAL_STEPS == 0:
            flush_partials(sums, obs_t_acc)
        lo = starts[t]
        m = active[t + 1] if t + 1 < n_steps else 0
        if m > 0:
            nxt = starts[t + 1]
            for i in range(m):  # g_{t+1} = f_{t+1} ∘ β̂_{t+1}, stored beside α̂_t
                for j in range(n_states):
                    v = frameprob[nxt + i, j] * beta[i, j]
                    keep = v >= UNDERFLOW_GUARD and (alpha[nxt + i, j] > 0.0 or not accumulate)
                    g_lattice[lo + i, j] = v if keep else 0.0
            step_product_into(g_lattice[lo : lo + m], transmat_t, packed_t, ag[:m])
        for i in range(active[t]):  # a history's last step has β̂ = c and γ = α̂
            r = lo + i
            if not accumulate:
                _gamma_beta_into(alpha[r], ag[i], scaling[r], i < m, gamma[r], beta[i])
                continue
            _gamma_beta_into(alpha[r], ag[i], scaling[r], i < m, gam, beta[i])
            if i >= m:
                g_lattice[r] = 0.0
            for k in range(targets.shape[1]):  # γ_t, made once, to each target's row
                if targets[r, k] >= 0:
                    acc = sums[targets[r, k]]
                    for s in range(n_states):
                        acc[s] += gam[s]
    if accumulate:
        flush_partials(sums, obs_t_acc)


@_jit
def _lockstep_starts(active: IntArray) -> IntArray:
    starts = np.empty(active.shape[0] + 1, dtype=np.int64)
    starts[0] = 0
    for t in range(active.shape[0]):
        starts[t + 1] = starts[t] + active[t]
    return starts


@_jit_nogil
def estep_lockstep(
    startprob: FrameArray,
    transmat: FrameArray,
    transmat_t: FrameArray,
    frameprob: FrameArray,
    targets: IntArray,
    active: IntArray,
    history: IntArray,
    alpha: FrameArray,
    scaling: FloatArray,
    g_lattice: FrameArray,
    log_probs: FloatArray,
    trans_t_acc: FloatArray,
    obs_t_acc: FloatArray,
    guard: float,
    packed: F32Array,
    packed_t: F32Array,
) -> int:
    """Add the E-step statistics of a block of histories, run in lockstep, to the accumulators.

    The histories advance together, one step at a time, in the layout of
    :func:`lockstep_layout`: each step of the forward and the backward pass is one
    matrix product ``(active × N) @ (N × N)`` over every history still running, and
    the transition statistics are one product ``(N × R) @ (R × N)`` at the end. The
    products go to BLAS, which multiplies a block of vectors by a matrix several times
    faster than the same vectors one at a time (docs/hmm.md); the recursions, the
    scaling and the underflow guard are those of the per-history kernels, and the
    statistics agree with them to rounding. Runs without the GIL.

    Parameters
    ----------
    startprob : array of shape (N,)
    transmat, transmat_t : arrays of shape (N, N)
        ``A`` and a C-contiguous copy of ``Aᵀ``.
    frameprob : array of shape (R, N)
        The block's frame likelihoods, rows in the layout's order.
    targets : int array of shape (R, K)
        The rows of ``obs_t_acc`` each row's γ is added to: its evidence item first,
        then further codes (-1: none), such as the field levels' rows
        (:func:`introspect.hmm.em.baum_welch_channels`).
    active, history : int arrays
        From :func:`lockstep_layout`.
    alpha, g_lattice : arrays of shape (R, N); scaling : array of shape (R,)
        Work space (overwritten).
    log_probs : array of shape (K,)
        Output: ``log P(h_k)`` of the block's histories (``-inf`` if impossible; an
        impossible history adds no statistics).
    trans_t_acc : array of shape (N, N), or (0, 0)
        Accumulator of the expected transition counts, transposed and not yet
        multiplied by ``A``: ``[j, i]`` gets ``Σ_t α̂_t(i) f_{t+1}(j) β̂_{t+1}(j)``.
        Turn it into ``Σ_t ξ_t(i, j)`` with ``transmat * trans_t_acc.T``. An empty one
        skips the final product, a quarter of a large E-step's time, where only the
        emission counts are wanted.
    obs_t_acc : array of shape (n_targets, N)
        Accumulator of the expected emission counts, transposed: ``[k, s]`` gets
        ``Σ_t γ_t(s)`` over the rows with target ``k``.
    guard : float
        Entries of α̂_t below it are set to 0 (see Notes).
    packed, packed_t : float32 arrays of shape (⌈N/16⌉, N, 16)
        ``A`` and ``Aᵀ`` packed for the single-precision step products
        (:func:`~introspect.hmm._products.pack_columns`), or both empty
        (:func:`~introspect.hmm._products.no_packing`): every step goes to BLAS. A
        float64 E-step ignores them.

    Returns
    -------
    int
        The number of non-zero entries of the block's α̂ lattice (its support).

    Notes
    -----
    The pruned lattice. A state whose filtered probability α̂_t falls below ``guard`` is
    dropped at step t: its α̂_t is 0, and the backward pass gives it no β̂_t either
    (``f_t ∘ β̂_t`` is 0 there). The statistics are then exactly those of the lattice
    without the dropped (state, step) nodes, so they stay consistent (Σ_j ξ_t(i, j) =
    γ_t(i)); what is lost is the mass of paths through a dropped node, at most
    ``guard`` per state and step relative to the kept mass. :func:`estep_sparse`
    computes the same statistics from the support alone.
    """
    starts = _lockstep_starts(active)
    support = _lockstep_forward(
        startprob, transmat, frameprob, active, history, starts, alpha, scaling, log_probs,
        guard, packed,
    )  # fmt: skip
    _lockstep_backward(
        transmat_t, frameprob, targets, active, starts, alpha, scaling, g_lattice, obs_t_acc,
        obs_t_acc[:0], True, packed_t,
    )  # fmt: skip
    if trans_t_acc.shape[0]:  # empty: the caller needs no transition statistics
        trans_t_acc += np.dot(g_lattice.T, alpha)
    return support


@_jit
def _sparse_vecmat_into(
    values: FloatArray, support: npt.NDArray[np.int32], k: int, matrix: FloatArray, out: FloatArray
) -> None:
    """``out ← v @ matrix`` for the sparse vector ``v[support[q]] = values[q]``, ``q < k``.

    :func:`_vecmat_into` over the support's rows only, four rows at a time.
    """
    n = matrix.shape[1]
    for j in range(n):
        out[j] = 0.0
    q = 0
    while q + 4 <= k:
        v0, v1, v2, v3 = values[q], values[q + 1], values[q + 2], values[q + 3]
        r0, r1 = matrix[support[q]], matrix[support[q + 1]]
        r2, r3 = matrix[support[q + 2]], matrix[support[q + 3]]
        for j in range(n):
            out[j] += (v0 * r0[j] + v1 * r1[j]) + (v2 * r2[j] + v3 * r3[j])
        q += 4
    while q < k:
        v = values[q]
        row = matrix[support[q]]
        for j in range(n):
            out[j] += v * row[j]
        q += 1


@_jit
def _compress_into(dense: FloatArray, values: FloatArray, support: npt.NDArray[np.int32]) -> int:
    """Non-zero entries of ``dense`` into ``values``/``support`` in state order; their count."""
    k = 0
    for j in range(dense.shape[0]):
        if dense[j] > 0.0:
            values[k] = dense[j]
            support[k] = j
            k += 1
    return k


@_jit_nogil
def _sparse_forward(
    startprob: FloatArray,
    transmat: FloatArray,
    frameprob: FloatArray,
    active: IntArray,
    history: IntArray,
    starts: IntArray,
    values: FloatArray,
    support: npt.NDArray[np.int32],
    counts: IntArray,
    scaling: FloatArray,
    log_probs: FloatArray,
    guard: float,
) -> None:
    """The pruned forward pass in layout order, α̂ kept as its support.

    Row ``r`` of ``values``/``support`` gets α̂ on its support, ``counts[r]`` entries. An
    impossible step gets ``c = 0`` and an empty support from there on.
    """
    dense = np.empty(transmat.shape[0])
    for i in range(active[0]):
        log_probs[history[i]] = 0.0
    for t in range(active.shape[0]):
        lo = starts[t]
        for i in range(active[t]):
            r = lo + i
            if t == 0:
                predicted = startprob
            else:
                p = starts[t - 1] + i
                _sparse_vecmat_into(values[p], support[p], counts[p], transmat, dense)
                predicted = dense
            norm = _condition_guarded_into(predicted, frameprob[r], dense, guard)
            counts[r] = _compress_into(dense, values[r], support[r])
            if norm == 0.0:
                scaling[r] = 0.0
                log_probs[history[r]] = -np.inf
            else:
                scaling[r] = 1.0 / norm
                log_probs[history[r]] += np.log(norm)


_GATHER_COST = 4
"""Cost of one gathered (state, next state) pair against one step of a contiguous row sweep."""


@_jit
def _backward_pairs(
    transmat: FloatArray,
    trans_acc: FloatArray,
    support: npt.NDArray[np.int32],
    values: FloatArray,
    k: int,
    next_support: npt.NDArray[np.int32],
    g: FloatArray,
    k_next: int,
    obs_row: FloatArray,
    beta: FloatArray,
    c: float,
    gam: FloatArray,
) -> None:
    # one backward step over the (support × next support) pairs, for small supports;
    # gam[q] gets γ on the support
    for q in range(k):
        s = support[q]
        a = values[q]
        trans_row = transmat[s]
        acc_row = trans_acc[s]
        total = 0.0
        for q2 in range(k_next):
            j = next_support[q2]
            total += trans_row[j] * g[q2]
            acc_row[j] += a * g[q2]
        gam[q] = a * total
        obs_row[s] += gam[q]
        beta[q] = total * c


@_jit
def _backward_rows(
    transmat_t: FloatArray,
    trans_acc: FloatArray,
    support: npt.NDArray[np.int32],
    values: FloatArray,
    k: int,
    next_support: npt.NDArray[np.int32],
    g: FloatArray,
    k_next: int,
    obs_row: FloatArray,
    beta: FloatArray,
    c: float,
    ag: FloatArray,
    g_dense: FloatArray,
    gam: FloatArray,
) -> None:
    # the same step by whole rows (contiguous, so it vectorises), for larger supports:
    # ag = A g as Σ_j g_j Aᵀ[j], ξ rows as acc[s] += α̂(s) g; g_dense is all zeros on
    # entry and on exit
    n = ag.shape[0]
    _sparse_vecmat_into(g, next_support, k_next, transmat_t, ag)
    for q2 in range(k_next):
        g_dense[next_support[q2]] = g[q2]
    for q in range(k):
        s = support[q]
        a = values[q]
        acc_row = trans_acc[s]
        for j in range(n):
            acc_row[j] += a * g_dense[j]
        total = ag[s]
        gam[q] = a * total
        obs_row[s] += gam[q]
        beta[q] = total * c
    for q2 in range(k_next):
        g_dense[next_support[q2]] = 0.0


@_jit
def _add_to_targets(
    obs_t_acc: FloatArray,
    targets: IntArray,
    r: int,
    support: npt.NDArray[np.int32],
    gam: FloatArray,
    k: int,
) -> None:
    """Add γ on the support (``gam[:k]``) to row r's targets after its first."""
    for col in range(1, targets.shape[1]):
        target = targets[r, col]
        if target >= 0:
            row = obs_t_acc[target]
            for q in range(k):
                row[support[q]] += gam[q]


@_jit_nogil
def _sparse_backward(
    transmat: FloatArray,
    frameprob: FloatArray,
    targets: IntArray,
    active: IntArray,
    starts: IntArray,
    values: FloatArray,
    support: npt.NDArray[np.int32],
    counts: IntArray,
    scaling: FloatArray,
    trans_acc: FloatArray,
    obs_t_acc: FloatArray,
) -> None:
    """The pruned backward pass in layout order, adding ξ and γ sums over the support only.

    ``trans_acc[i, j]`` gets ``Σ_t α̂_t(i) f_{t+1}(j) β̂_{t+1}(j)`` (not yet times
    ``A(i, j)``), ``obs_t_acc[k, i]`` gets ``γ_t(i)`` for each of the row's targets
    ``k`` (as :func:`estep_lockstep`); each history's β̂_t is kept on the support of its
    α̂_t only, in ``beta[rank]``.
    """
    n_states = transmat.shape[0]
    n_steps = active.shape[0]
    transmat_t = np.ascontiguousarray(transmat.T)
    beta = np.empty((active[0], n_states))
    g = np.empty(n_states)
    ag = np.empty(n_states)
    g_dense = np.zeros(n_states)
    gam = np.empty(n_states)
    for t in range(n_steps - 1, -1, -1):
        lo = starts[t]
        m = active[t + 1] if t + 1 < n_steps else 0
        for i in range(active[t]):
            r = lo + i
            c = scaling[r]
            obs_row = obs_t_acc[targets[r, 0]]
            row_support = support[r]
            row_values = values[r]
            if i >= m:  # a history's last step has β̂ = c and γ = α̂
                for q in range(counts[r]):
                    obs_row[row_support[q]] += row_values[q]
                    gam[q] = row_values[q]
                    beta[i, q] = c
                _add_to_targets(obs_t_acc, targets, r, row_support, gam, counts[r])
                continue
            nxt = starts[t + 1] + i
            k_next = counts[nxt]
            next_support = support[nxt]
            next_frame = frameprob[nxt]
            for q in range(k_next):  # g_{t+1} = f_{t+1} ∘ β̂_{t+1} on the support of α̂_{t+1}
                v = next_frame[next_support[q]] * beta[i, q]
                g[q] = v if v >= UNDERFLOW_GUARD else 0.0
            k = counts[r]
            if k * k_next * _GATHER_COST <= (k + k_next) * n_states:
                _backward_pairs(
                    transmat, trans_acc, row_support, row_values, k, next_support, g, k_next,
                    obs_row, beta[i], c, gam,
                )  # fmt: skip
            else:
                _backward_rows(
                    transmat_t, trans_acc, row_support, row_values, k, next_support, g, k_next,
                    obs_row, beta[i], c, ag, g_dense, gam,
                )  # fmt: skip
            _add_to_targets(obs_t_acc, targets, r, row_support, gam, k)


@_jit_nogil
def estep_sparse(
    startprob: FloatArray,
    transmat: FloatArray,
    frameprob: FloatArray,
    targets: IntArray,
    active: IntArray,
    history: IntArray,
    values: FloatArray,
    support: npt.NDArray[np.int32],
    scaling: FloatArray,
    log_probs: FloatArray,
    trans_acc: FloatArray,
    obs_t_acc: FloatArray,
    guard: float,
) -> int:
    """The statistics of :func:`estep_lockstep` from the pruned lattice's support alone.

    Once EM has sharpened the model, most states' filtered probabilities fall below the
    guard at most steps, and the pruned lattice (see :func:`estep_lockstep`) is sparse.
    This kernel keeps each α̂_t as its support: a forward step costs
    ``|support(α̂_{t-1})| · N`` instead of ``N²``, a backward step and its ξ sum
    ``|support(α̂_t)| · |support(α̂_{t+1})|``. It walks the rows in the same layout
    order as :func:`estep_lockstep` (so memory is read in sequence), one history after
    another within a step. The statistics are those of :func:`estep_lockstep` on the
    same block to rounding; only the order of the sums differs. Runs without the GIL.

    Parameters
    ----------
    startprob, transmat, frameprob, targets, active, history
        As in :func:`estep_lockstep` (rows in the layout's order).
    values : array of shape (R, N); support : int32 array of shape (R, N) or wider
        Work space: row ``r`` gets α̂ on its support, ``support[r, :k]`` the states.
    scaling : array of shape (R,)
        Work space.
    log_probs : array of shape (K,)
        Output, as in :func:`estep_lockstep`.
    trans_acc : array of shape (N, N)
        Accumulator, **not** transposed: ``[i, j]`` gets
        ``Σ_t α̂_t(i) f_{t+1}(j) β̂_{t+1}(j)``; ``Σ_t ξ_t(i, j)`` is
        ``transmat * trans_acc``.
    obs_t_acc : array of shape (n_symbols, N)
        As in :func:`estep_lockstep`.
    guard : float
        As in :func:`estep_lockstep`.

    Returns
    -------
    int
        The size of the block's support (non-zero entries of α̂).
    """
    starts = _lockstep_starts(active)
    counts = np.empty(frameprob.shape[0], dtype=np.int64)
    _sparse_forward(
        startprob, transmat, frameprob, active, history, starts, values, support, counts,
        scaling, log_probs, guard,
    )  # fmt: skip
    _sparse_backward(
        transmat, frameprob, targets, active, starts, values, support, counts, scaling,
        trans_acc, obs_t_acc,
    )  # fmt: skip
    return int(counts.sum())


@_jit
def posteriors_lockstep(
    startprob: FloatArray,
    transmat: FloatArray,
    frameprob: FloatArray,
    active: IntArray,
    history: IntArray,
    n_histories: int,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Filtered and smoothed probabilities of many histories, run in lockstep.

    The same as :func:`posteriors` on each history (to rounding), in the layout of
    :func:`lockstep_layout`: ``frameprob`` (R, N) in layout order; returns
    ``(log_probs (K,), filtered (R, N), smoothed (R, N))`` in layout order. An
    impossible history gets ``-inf``, zero filtered rows from its first impossible step
    on and zero smoothed rows throughout, as :func:`posteriors` gives it.
    """
    n_rows, n_states = frameprob.shape
    starts = _lockstep_starts(active)
    filtered = np.empty((n_rows, n_states))
    smoothed = np.empty((n_rows, n_states))
    scaling = np.empty(n_rows)
    log_probs = np.zeros(n_histories)
    blas = np.zeros((0, n_states, PANEL), dtype=np.float32)  # float64: BLAS products
    _lockstep_forward(
        startprob, transmat, frameprob, active, history, starts, filtered, scaling, log_probs,
        UNDERFLOW_GUARD, blas,
    )  # fmt: skip
    no_targets = np.zeros((n_rows, 1), dtype=np.int64)
    _lockstep_backward(
        np.ascontiguousarray(transmat.T), frameprob, no_targets, active, starts, filtered,
        scaling, smoothed, smoothed[:0], smoothed, False, blas,
    )  # fmt: skip
    return log_probs, filtered, smoothed


@_jit
def log_likelihoods_lockstep(
    startprob: FloatArray,
    transmat: FloatArray,
    frameprob: FloatArray,
    active: IntArray,
    history: IntArray,
    n_histories: int,
) -> FloatArray:
    """Log-likelihood of many histories, run in lockstep: the forward pass only.

    The forward pass of :func:`posteriors_lockstep`, so the same log-likelihoods bit for
    bit, without its backward pass: what a held-out score needs. ``frameprob`` (R, N) in
    the order of :func:`lockstep_layout`; returns ``log_probs`` (K,), ``-inf`` for an
    impossible history.
    """
    n_rows, n_states = frameprob.shape
    filtered = np.empty((n_rows, n_states))
    scaling = np.empty(n_rows)
    log_probs = np.zeros(n_histories)
    blas = np.zeros((0, n_states, PANEL), dtype=np.float32)  # float64: BLAS products
    _lockstep_forward(
        startprob, transmat, frameprob, active, history, _lockstep_starts(active), filtered,
        scaling, log_probs, UNDERFLOW_GUARD, blas,
    )  # fmt: skip
    return log_probs


# --------------------------------------------------------------------------- Viterbi


@_jit_inline
def _best_predecessors(
    delta: FloatArray, log_transmat: FloatArray, j0: int, new: FloatArray, best_from: FloatArray
) -> None:
    # new[j] = max_i delta[i] + log A[i, j] and best_from[j] its first i, for the 16 states
    # j0 <= j < j0 + 16: their maxima and i's in eight registers over every i, in order
    # (a sweep of whole rows per i kept both in memory, two stores per entry)
    n_states = delta.shape[0]
    b0 = b1 = b2 = b3 = vsplat(delta, -np.inf)
    w0 = w1 = w2 = w3 = vzeros(delta)
    for i in range(n_states):
        d = vbroadcast(delta, i)
        source = vsplat(delta, i)
        at = i * n_states + j0
        v0 = vadd(d, vload(log_transmat, at))
        v1 = vadd(d, vload(log_transmat, at + 4))
        v2 = vadd(d, vload(log_transmat, at + 8))
        v3 = vadd(d, vload(log_transmat, at + 12))
        w0, b0 = vselect_greater(v0, b0, source, w0), vselect_greater(v0, b0, v0, b0)
        w1, b1 = vselect_greater(v1, b1, source, w1), vselect_greater(v1, b1, v1, b1)
        w2, b2 = vselect_greater(v2, b2, source, w2), vselect_greater(v2, b2, v2, b2)
        w3, b3 = vselect_greater(v3, b3, source, w3), vselect_greater(v3, b3, v3, b3)
    vstore(new, j0, b0)
    vstore(new, j0 + 4, b1)
    vstore(new, j0 + 8, b2)
    vstore(new, j0 + 12, b3)
    vstore(best_from, j0, w0)
    vstore(best_from, j0 + 4, w1)
    vstore(best_from, j0 + 8, w2)
    vstore(best_from, j0 + 12, w3)


@_jit
def viterbi(
    log_startprob: FloatArray, log_transmat: FloatArray, log_frameprob: FloatArray
) -> tuple[float, IntArray]:
    """Most probable state path of one sequence, in log space.

    Parameters
    ----------
    log_startprob : array of shape (N,)
    log_transmat : array of shape (N, N)
    log_frameprob : array of shape (T, N)
        ``-inf`` marks impossible entries.

    Returns
    -------
    log_prob : float
        ``max_q log P(q, e_1..e_T)``; ``-inf`` if the sequence is impossible (the path
        is then meaningless).
    path : int array of shape (T,)
        Ties go to the lowest state index (as ``numpy.argmax``).
    """
    n_steps, n_states = log_frameprob.shape
    log_transmat = np.ascontiguousarray(log_transmat)
    backptr = np.zeros((n_steps, n_states), dtype=np.int64)
    delta = np.empty(n_states)
    new = np.empty(n_states)
    for j in range(n_states):
        delta[j] = log_startprob[j] + log_frameprob[0, j]
    best_from = np.empty(n_states)  # the best i of each j, as a float (exact)
    tiled = n_states - n_states % 16
    for t in range(1, n_steps):
        # new[j] = max_i delta[i] + log A[i, j], first i on ties (i in order, strict >)
        for j0 in range(0, tiled, 16):
            _best_predecessors(delta, log_transmat, j0, new, best_from)
        for j in range(tiled, n_states):
            new[j] = -np.inf
            best_from[j] = 0.0
        for i in range(n_states):
            d = delta[i]
            row = log_transmat[i]
            for j in range(tiled, n_states):
                v = d + row[j]
                better = v > new[j]
                new[j] = v if better else new[j]
                best_from[j] = i if better else best_from[j]
        for j in range(n_states):
            new[j] += log_frameprob[t, j]
            backptr[t, j] = int(best_from[j])
        delta, new = new, delta
    path = np.empty(n_steps, dtype=np.int64)
    best = -np.inf
    arg = 0
    for j in range(n_states):
        if delta[j] > best:
            best = delta[j]
            arg = j
    path[n_steps - 1] = arg
    for t in range(n_steps - 1, 0, -1):
        path[t - 1] = backptr[t, path[t]]
    return best, path
