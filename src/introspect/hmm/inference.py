"""Inference over many histories: log-likelihood, Viterbi paths, filtered and smoothed posteriors.

The friendly layer over :mod:`introspect.hmm._kernels`: it checks the histories (a 1-D
array of evidence-item indices, concatenated, with their lengths, as hmmlearn takes
them), builds ``frameprob`` from the emission matrix and the optional label-evidence
weights, runs the one-sequence kernels, and turns an impossible history into a
:class:`~introspect.errors.ModelError` that names it. Learning lives in
:mod:`introspect.hmm.em`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, NamedTuple, TypeVar

import numpy as np
import numpy.typing as npt
from threadpoolctl import ThreadpoolController

from ..errors import InputError, ModelError
from . import _kernels
from .params import HMMParams

__all__ = ["Decoding", "Posteriors", "RowWeights", "Score", "decode", "posteriors", "score"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


_A = TypeVar("_A", bound=npt.NDArray[Any])


@functools.cache
def _blas() -> ThreadpoolController:
    # Inspecting the loaded libraries costs 0.8 ms, and EM limits BLAS once per
    # iteration; numba's matrix products use SciPy's BLAS, so it must be loaded first.
    import scipy.linalg.cython_blas  # noqa: F401

    return ThreadpoolController()


def one_blas_thread() -> Any:
    """A context in which BLAS runs on one thread (our kernels' threads are the parallelism)."""
    return _blas().limit(limits=1, user_api="blas")


def _frozen(array: _A) -> _A:
    array.flags.writeable = False
    return array


@dataclass(frozen=True)
class Histories:
    """Checked histories ready for the kernels: evidence items, boundaries, frame likelihoods."""

    symbols: IntArray  # (T,)
    offsets: IntArray  # (K + 1,)
    frameprob: FloatArray  # (T, N)

    @property
    def n_histories(self) -> int:
        return int(self.offsets.shape[0] - 1)


def check_histories(
    n_symbols: int, X: npt.ArrayLike, lengths: npt.ArrayLike | None
) -> tuple[IntArray, IntArray]:
    """Check concatenated histories; return ``(symbols, offsets)``.

    Parameters
    ----------
    n_symbols : int
        The model's number of evidence items M.
    X : array-like of int, shape (sum(lengths),)
        Evidence-item index of every step of every history, histories back to back.
    lengths : array-like of int, shape (K,), or None
        Length of each history (each at least 1); ``None`` means one history.

    Returns
    -------
    symbols : int64 array of shape (sum(lengths),)
    offsets : int64 array of shape (K + 1,)
        History ``k`` is ``symbols[offsets[k]:offsets[k + 1]]``.

    Raises
    ------
    InputError
        If ``X`` is not a 1-D integer array of indices in ``[0, n_symbols)``, or the
        lengths are not positive integers summing to ``len(X)``.
    """
    x = np.asarray(X)
    if x.ndim != 1:
        raise InputError(
            f"X must be a 1-D array of evidence-item indices; got shape {x.shape}. "
            "Concatenate the histories and pass their lengths."
        )
    if x.shape[0] == 0:
        raise InputError("X is empty; at least one history of at least one step is needed")
    if not np.issubdtype(x.dtype, np.integer):
        raise InputError(f"X must hold integer evidence-item indices; got dtype {x.dtype}")
    bad = (x < 0) | (x >= n_symbols)
    if np.any(bad):
        at = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"X must hold indices in [0, {n_symbols}) (the model's evidence items); "
            f"got {int(x[at])} at position {at}"
        )
    if lengths is None:
        lens = np.array([x.shape[0]], dtype=np.int64)
    else:
        raw = np.asarray(lengths)
        if raw.ndim != 1 or raw.shape[0] == 0 or not np.issubdtype(raw.dtype, np.integer):
            raise InputError(
                f"lengths must be a non-empty 1-D array of integers; got {raw.dtype} array "
                f"of shape {raw.shape}"
            )
        lens = raw.astype(np.int64)
        if np.any(lens < 1):
            k = int(np.flatnonzero(lens < 1)[0])
            raise InputError(f"every history needs at least one step; history {k} has {lens[k]}")
        if int(lens.sum()) != x.shape[0]:
            raise InputError(
                f"lengths must sum to len(X) = {x.shape[0]}; they sum to {int(lens.sum())}"
            )
    offsets = np.zeros(lens.shape[0] + 1, dtype=np.int64)
    np.cumsum(lens, out=offsets[1:])
    return np.ascontiguousarray(x, dtype=np.int64), offsets


@dataclass(frozen=True, eq=False)
class RowWeights:
    """Weights whose row ``t`` is ``table[index[t]]``: a (T, N) matrix of few distinct rows.

    The label evidence κ (design §6) has one row per observer label plus a row of ones,
    so EM takes it in this form instead of a (T, N) matrix: nothing of size T × N is
    stored, and each iteration rebuilds its frame likelihoods from two small tables.
    Wherever ``weights`` are accepted, ``RowWeights(table, index)`` means
    ``table[index]``, with the same results bit for bit.

    Attributes
    ----------
    table : array of shape (n_rows, N)
        The distinct rows, finite and non-negative.
    index : int array of shape (T,)
        The table row of each step.
    """

    table: FloatArray
    index: IntArray

    def dense(self) -> FloatArray:
        """The (T, N) matrix ``table[index]``."""
        return np.ascontiguousarray(self.table[self.index])


def check_weight_rows(
    weights: npt.ArrayLike | RowWeights, n_steps: int, n_states: int
) -> tuple[FloatArray, IntArray]:
    """``(table, index)`` of checked weights; a (T, N) matrix is its own table."""
    if not isinstance(weights, RowWeights):
        return _checked_weights(weights, n_steps, n_states), np.arange(n_steps, dtype=np.int64)
    table = np.ascontiguousarray(weights.table, dtype=np.float64)
    index = np.ascontiguousarray(weights.index)
    if table.ndim != 2 or table.shape[1] != n_states:
        raise InputError(f"weight table must have shape (n_rows, {n_states}); got {table.shape}")
    if index.shape != (n_steps,) or not np.issubdtype(index.dtype, np.integer):
        raise InputError(
            f"weight index must be {n_steps} integers (one per step); got {index.dtype} "
            f"of shape {index.shape}"
        )
    if n_steps and (index.min() < 0 or index.max() >= table.shape[0]):
        raise InputError(f"weight index must lie in [0, {table.shape[0]}) (rows of the table)")
    if not np.all(np.isfinite(table)) or np.any(table < 0):
        raise InputError("weights must be finite and non-negative (κ in [0, 1] per state)")
    return table, index.astype(np.int64, copy=False)


def frame_probabilities(
    params: HMMParams, symbols: IntArray, weights: npt.ArrayLike | RowWeights | None
) -> FloatArray:
    """``frameprob[t, s] = emissionprob[s, symbols[t]] * weights[t, s]``.

    Parameters
    ----------
    params : HMMParams
    symbols : int array of shape (T,)
        Checked evidence-item indices.
    weights : array-like of shape (T, N), RowWeights, or None
        Non-negative label-evidence factors κ (design §6); ``None`` means all ones.

    Returns
    -------
    array of shape (T, N)

    Raises
    ------
    InputError
        If ``weights`` has the wrong shape or holds negative or non-finite values.
    """
    if weights is None:
        return np.ascontiguousarray(params.emissionprob.T[symbols])
    return frame_probabilities_in_order(
        params, symbols, weights, np.arange(symbols.shape[0], dtype=np.int64)
    )


def _checked_weights(weights: npt.ArrayLike, n_steps: int, n_states: int) -> FloatArray:
    """``weights`` as a C-contiguous float array, checked (see :func:`frame_probabilities`)."""
    w = np.ascontiguousarray(weights, dtype=np.float64)
    expected = (n_steps, n_states)
    if w.shape != expected:
        raise InputError(
            f"weights must have shape (sum(lengths), n_states) = {expected}; got {w.shape}"
        )
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise InputError("weights must be finite and non-negative (κ in [0, 1] per state)")
    return w


def frame_probabilities_in_order(
    params: HMMParams,
    symbols: IntArray,
    weights: npt.ArrayLike | RowWeights | None,
    rows: IntArray,
) -> FloatArray:
    """:func:`frame_probabilities` of the steps ``rows`` of the histories, in that order.

    The lockstep kernels take their steps in another order than the histories give them;
    this builds only the reordered array, not a copy in the given order as well.
    """
    weight_rows = None
    if weights is not None:
        weight_rows = check_weight_rows(weights, symbols.shape[0], params.n_states)
    out = np.empty((rows.shape[0], params.n_states))
    frames_into(params, symbols, weight_rows, np.asarray(rows, np.int64), out)
    return out


def frames_into(
    params: HMMParams,
    symbols: IntArray,
    weight_rows: tuple[FloatArray, IntArray] | None,
    rows: IntArray,
    out: FloatArray,
) -> None:
    """:func:`frame_probabilities_in_order` into ``out``, weights already checked.

    ``weight_rows`` is ``(table, index)`` from :func:`check_weight_rows`, or ``None``.
    """
    emission_t = np.ascontiguousarray(params.emissionprob.T)
    if weight_rows is None:
        np.take(emission_t, symbols[rows], axis=0, out=out)
    else:
        _kernels.frame_likelihoods_into(emission_t, symbols, *weight_rows, rows, out)


def prepare(
    params: HMMParams,
    X: npt.ArrayLike,
    lengths: npt.ArrayLike | None,
    weights: npt.ArrayLike | RowWeights | None = None,
) -> Histories:
    """Check the histories and build ``frameprob`` (see :func:`check_histories`)."""
    symbols, offsets = check_histories(params.n_symbols, X, lengths)
    return Histories(symbols, offsets, frame_probabilities(params, symbols, weights))


def impossible_history_error(
    params: HMMParams, data: Histories, log_probs: FloatArray, what: str
) -> ModelError:
    """The error for histories of zero probability, naming the first one and its step."""
    bad = np.flatnonzero(~np.isfinite(log_probs))
    k = int(bad[0])
    lo, hi = int(data.offsets[k]), int(data.offsets[k + 1])
    _, _, scaling = _kernels.forward(params.startprob, params.transmat, data.frameprob[lo:hi])
    step = int(np.flatnonzero(~np.isfinite(scaling))[0]) if np.any(~np.isfinite(scaling)) else 0
    others = (
        f" ({bad.size} impossible histories in all: {bad[:10].tolist()})" if bad.size > 1 else ""
    )
    return ModelError(
        f"{what}: history {k} has zero probability under the model{others}; its evidence "
        f"item {int(data.symbols[lo + step])} at step {step} cannot follow the steps before. "
        "Give every state a small emission floor, allow the transitions it needs, or "
        "raise kappa above 0 if label weights forbid every state there."
    )


def _log(array: FloatArray) -> FloatArray:
    with np.errstate(divide="ignore"):
        return np.log(array)


# --------------------------------------------------------------------------- values


class Score(NamedTuple):
    """Log-likelihood of many histories; unpacks as ``total, per_history = score(...)``.

    Attributes
    ----------
    log_likelihood : float
        The total, ``Σ_k log P(h_k | λ)``.
    per_history : array of shape (K,)
        ``log P(h_k | λ)`` for each history.
    """

    log_likelihood: float
    per_history: FloatArray


@dataclass(frozen=True, eq=False)
class Decoding:
    """Viterbi paths of many histories.

    Attributes
    ----------
    path : int array of shape (sum(lengths),)
        The most probable state of every step, histories back to back (``-1`` for an
        impossible history when ``allow_zero``).
    log_probs : array of shape (K,)
        ``max_q log P(q, h_k | λ)`` of each history.
    offsets : int array of shape (K + 1,)
        History ``k`` is ``path[offsets[k]:offsets[k + 1]]``.
    """

    path: IntArray
    log_probs: FloatArray
    offsets: IntArray

    @property
    def log_prob(self) -> float:
        """Total log-probability of the decoded paths."""
        return float(np.sum(self.log_probs))

    def paths(self) -> list[IntArray]:
        """The path of each history, as a list of views."""
        return [self.path[a:b] for a, b in zip(self.offsets[:-1], self.offsets[1:], strict=True)]


@dataclass(frozen=True, eq=False)
class Posteriors:
    """Filtered and smoothed state probabilities of many histories.

    Attributes
    ----------
    filtered : array of shape (sum(lengths), N)
        ``P(q_t | e_1..e_t)``: what the online monitor believes at step ``t``.
    smoothed : array of shape (sum(lengths), N)
        ``P(q_t | e_1..e_T)``: Rabiner's γ, with the whole history seen.
    log_likelihoods : array of shape (K,)
        ``log P(h_k | λ)`` of each history.
    offsets : int array of shape (K + 1,)
        History ``k`` is rows ``offsets[k]:offsets[k + 1]``.
    """

    filtered: FloatArray
    smoothed: FloatArray
    log_likelihoods: FloatArray
    offsets: IntArray


# --------------------------------------------------------------------------- functions


class _Lockstep(NamedTuple):
    """Checked histories in the lockstep layout, with their frames in its row order."""

    offsets: IntArray
    rows: IntArray
    frameprob: FloatArray
    active: IntArray
    history: IntArray
    n_histories: int


def _in_lockstep(
    params: HMMParams,
    X: npt.ArrayLike,
    lengths: npt.ArrayLike | None,
    weights: npt.ArrayLike | RowWeights | None,
) -> _Lockstep:
    """What :func:`score` and :func:`posteriors` hand the lockstep kernels.

    Both build it here, so they run the same forward pass on the same rows.
    """
    symbols, offsets = check_histories(params.n_symbols, X, lengths)
    n_histories = offsets.shape[0] - 1
    rows, active, history = _kernels.lockstep_layout(offsets, 0, n_histories)
    frameprob = frame_probabilities_in_order(params, symbols, weights, rows)
    return _Lockstep(offsets, rows, frameprob, active, history, n_histories)


def score(
    params: HMMParams,
    X: npt.ArrayLike,
    lengths: npt.ArrayLike | None = None,
    weights: npt.ArrayLike | RowWeights | None = None,
    *,
    allow_zero: bool = False,
) -> Score:
    """Log-likelihood of each history and their total.

    All histories run in lockstep, forward only
    (:func:`~introspect.hmm._kernels.log_likelihoods_lockstep`): the log-likelihoods
    :func:`posteriors` gives, bit for bit, without its backward pass. It holds two
    (T, N) arrays, the frames and the filtered probabilities (``posteriors`` holds
    three).

    Parameters
    ----------
    params : HMMParams
    X : array-like of int, shape (sum(lengths),)
        Evidence-item indices, histories back to back.
    lengths : array-like of int, shape (K,), or None
        History lengths; ``None`` means one history.
    weights : array-like of shape (sum(lengths), N), or None
        Label-evidence factors multiplied into the emission likelihoods.
    allow_zero : bool
        Return ``-inf`` for an impossible history instead of raising.

    Returns
    -------
    Score
        Unpacks as ``(log_likelihood, per_history)``.

    Raises
    ------
    ModelError
        If a history has zero probability (unless ``allow_zero``).
    InputError
        If the histories or weights are malformed.
    """
    ls = _in_lockstep(params, X, lengths, weights)
    with one_blas_thread():  # the sums of posteriors', however BLAS would split them
        per_history = _kernels.log_likelihoods_lockstep(
            params.startprob, params.transmat, ls.frameprob, ls.active, ls.history,
            ls.n_histories,
        )  # fmt: skip
    if not allow_zero and not np.all(np.isfinite(per_history)):
        data = prepare(params, X, lengths, weights)
        raise impossible_history_error(params, data, per_history, "score")
    return Score(float(np.sum(per_history)), _frozen(per_history))


def decode(
    params: HMMParams,
    X: npt.ArrayLike,
    lengths: npt.ArrayLike | None = None,
    weights: npt.ArrayLike | RowWeights | None = None,
    *,
    allow_zero: bool = False,
) -> Decoding:
    """Viterbi path of each history (log space).

    Parameters
    ----------
    params : HMMParams
    X : array-like of int, shape (sum(lengths),)
    lengths : array-like of int, shape (K,), or None
    weights : array-like of shape (sum(lengths), N), or None
    allow_zero : bool
        Give an impossible history log-probability ``-inf`` and path ``-1`` instead
        of raising.

    Returns
    -------
    Decoding

    Raises
    ------
    ModelError
        If a history has zero probability (unless ``allow_zero``).
    """
    data = prepare(params, X, lengths, weights)
    log_start = _log(params.startprob)
    log_trans = _log(params.transmat)
    log_frame = _log(data.frameprob)
    path = np.empty(data.symbols.shape[0], dtype=np.int64)
    log_probs = np.empty(data.n_histories)
    for k in range(data.n_histories):
        lo, hi = int(data.offsets[k]), int(data.offsets[k + 1])
        log_probs[k], path[lo:hi] = _kernels.viterbi(log_start, log_trans, log_frame[lo:hi])
        if not np.isfinite(log_probs[k]):
            path[lo:hi] = -1
    if not allow_zero and not np.all(np.isfinite(log_probs)):
        raise impossible_history_error(params, data, log_probs, "decode")
    return Decoding(_frozen(path), _frozen(log_probs), _frozen(data.offsets))


def posteriors(
    params: HMMParams,
    X: npt.ArrayLike,
    lengths: npt.ArrayLike | None = None,
    weights: npt.ArrayLike | RowWeights | None = None,
    *,
    allow_zero: bool = False,
) -> Posteriors:
    """Filtered and smoothed state probabilities of each history.

    All histories run in lockstep (:func:`~introspect.hmm._kernels.posteriors_lockstep`):
    the same numbers as :func:`~introspect.hmm._kernels.posteriors` on each, to rounding.

    Parameters
    ----------
    params : HMMParams
    X : array-like of int, shape (sum(lengths),)
    lengths : array-like of int, shape (K,), or None
    weights : array-like of shape (sum(lengths), N), or None
    allow_zero : bool
        Leave the rows of an impossible history zero (from its first impossible step
        on; ``smoothed`` entirely) and its log-likelihood ``-inf`` instead of raising.

    Returns
    -------
    Posteriors

    Raises
    ------
    ModelError
        If a history has zero probability (unless ``allow_zero``).
    """
    ls = _in_lockstep(params, X, lengths, weights)
    offsets, rows = ls.offsets, ls.rows
    with one_blas_thread():  # the same sums however BLAS would split them
        log_probs, filtered_rows, smoothed_rows = _kernels.posteriors_lockstep(
            params.startprob, params.transmat, ls.frameprob, ls.active, ls.history,
            ls.n_histories,
        )  # fmt: skip
    del ls  # at most three (T, N) arrays at a time, as one history at a time had
    given = np.empty_like(rows)  # the inverse of the layout's order
    given[rows] = np.arange(rows.shape[0])
    filtered = filtered_rows[given]
    del filtered_rows
    smoothed = smoothed_rows[given]
    del smoothed_rows
    if not allow_zero and not np.all(np.isfinite(log_probs)):
        data = prepare(params, X, lengths, weights)
        raise impossible_history_error(params, data, log_probs, "posteriors")
    return Posteriors(_frozen(filtered), _frozen(smoothed), _frozen(log_probs), _frozen(offsets))
