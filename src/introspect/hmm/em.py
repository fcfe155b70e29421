"""Baum–Welch over many histories: the E-step statistics, the M-step, and the loop.

The paper's §3.3: scaled forward–backward (Rabiner), multiple histories summed without
a ``1/P_k`` factor (its equation 3, with the standard posteriors in the denominator;
see design §6 and :mod:`introspect.hmm._kernels`), π fixed, structural zeros kept.
Optional label-evidence weights (κ, design §6) multiply the emission likelihoods, so
the posteriors, and hence the M-step, see the observer's labels.

The E-step runs blocks of histories on several threads (the compiled block kernel
releases the GIL). The split into blocks depends only on the lengths, and the blocks'
sums are added in block order, so the result is the same bit for bit whatever the
number of threads.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from ..errors import ConfigError, ConvergenceWarning
from . import _kernels
from .inference import Histories, impossible_history_error, prepare
from .params import HMMParams

__all__ = ["N_BLOCKS", "EMResult", "baum_welch", "default_threads", "em_loop"]

FloatArray = npt.NDArray[np.float64]

N_BLOCKS = 16
"""Blocks of histories the E-step splits the work into (fixed: results never depend on threads)."""


def default_threads() -> int:
    """The number of CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


@dataclass(frozen=True, eq=False)
class EMResult:
    """The outcome of :func:`baum_welch`.

    Attributes
    ----------
    params : HMMParams
        The model after the last update.
    log_likelihoods : array of shape (n_iter,)
        The log-likelihood of all histories (with the weights, if any) computed in the
        E-step of each iteration, before that iteration's update (as hmmlearn's
        ``monitor_.history``). Non-decreasing up to round-off.
    n_iter : int
        Iterations done (E-step + M-step each).
    converged : bool
        Whether the relative gain fell to ``tol`` or below before ``max_iter``.
    empty_states : tuple of int
        States that received no posterior mass in some iteration; their transition
        and emission rows were left as they were.
    """

    params: HMMParams
    log_likelihoods: FloatArray
    n_iter: int
    converged: bool
    empty_states: tuple[int, ...]


def _expected_counts(
    params: HMMParams,
    frameprob: FloatArray,
    data: Histories,
    bounds: npt.NDArray[np.int64],
    pool: ThreadPoolExecutor | None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """E-step over all histories: per-history log P, ``Σ ξ`` (N, N), emission counts (N, M).

    Each block of histories accumulates into its own buffers (on the pool's threads if
    given); the blocks are then added in block order.
    """
    n_blocks = bounds.shape[0] - 1
    n_states, n_symbols = params.n_states, params.n_symbols
    log_probs = np.empty(data.n_histories)
    trans_blocks = np.zeros((n_blocks, n_states, n_states))
    obs_blocks = np.zeros((n_blocks, n_symbols, n_states))

    def run(block: int) -> None:
        _kernels.estep_block(
            params.startprob,
            params.transmat,
            frameprob,
            data.symbols,
            data.offsets,
            int(bounds[block]),
            int(bounds[block + 1]),
            log_probs,
            trans_blocks[block],
            obs_blocks[block],
        )

    if pool is None:
        for block in range(n_blocks):
            run(block)
    else:
        list(pool.map(run, range(n_blocks)))
    trans_t = trans_blocks[0]
    obs_t = obs_blocks[0]
    for block in range(1, n_blocks):  # fixed order: bit-identical for any thread count
        trans_t += trans_blocks[block]
        obs_t += obs_blocks[block]
    return log_probs, params.transmat * trans_t.T, np.ascontiguousarray(obs_t.T)


PROBABILITY_FLOOR = _kernels.UNDERFLOW_GUARD
"""The smallest positive probability EM keeps in δ and θ (see :func:`_normalise_rows`)."""


def _normalise_rows(counts: FloatArray, previous: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Rows of ``counts`` normalised; rows with no mass keep ``previous``. Zeros stay zero."""
    mass = counts.sum(axis=1)
    live = mass >= _kernels.TINY
    out = np.array(previous, dtype=np.float64, copy=True)
    out[live] = counts[live] / mass[live, None]
    # Structural zeros: their counts are exactly zero already (ξ carries the factor
    # A(i, j); γ_t(s) is zero where θ_s(e_t) is); this keeps it so by construction.
    out[previous == 0.0] = 0.0
    # EM drives unused entries towards 0 through subnormal numbers (< 2.2e-308), and
    # arithmetic on subnormals is 10-100x slower: on a fitted navigation model one
    # iteration took 25x longer. Raise positive entries to PROBABILITY_FLOOR (still
    # possible, never structural zeros) and renormalise; rows move by < N * 1e-150.
    tiny = (out > 0.0) & (out < PROBABILITY_FLOOR)
    if tiny.any():
        out[tiny] = PROBABILITY_FLOOR
        out /= out.sum(axis=1, keepdims=True)
    return out, mass


def _m_step(
    params: HMMParams, trans_counts: FloatArray, obs_counts: FloatArray
) -> tuple[HMMParams, FloatArray]:
    """New δ and θ from expected counts; π is never re-estimated.

    Returns the new parameters and the occupancy ``Σ_t γ_t(s)`` of each state.
    """
    transmat, _ = _normalise_rows(trans_counts, params.transmat)
    emissionprob, occupancy = _normalise_rows(obs_counts, params.emissionprob)
    return replace(params, transmat=transmat, emissionprob=emissionprob), occupancy


def baum_welch(
    params: HMMParams,
    X: npt.ArrayLike,
    lengths: npt.ArrayLike | None = None,
    *,
    weights: npt.ArrayLike | None = None,
    max_iter: int = 100,
    tol: float = 1e-4,
    progress: Callable[[int, float], object] | None = None,
    n_threads: int | None = None,
) -> EMResult:
    """Re-estimate δ and θ from many histories by expectation maximisation.

    Parameters
    ----------
    params : HMMParams
        The initial model λ0. Its start probabilities π are kept as they are.
    X : array-like of int, shape (sum(lengths),)
        Evidence-item index of every step, histories back to back (as hmmlearn).
    lengths : array-like of int, shape (K,), or None
        Length of each history; ``None`` means one history.
    weights : array-like of shape (sum(lengths), N), or None
        Non-negative factors multiplied into the emission likelihoods,
        ``frameprob[t, s] = θ_s(X[t]) · weights[t, s]``: the label evidence κ
        (design §6). ``None`` (or all ones) is the paper's unsupervised EM.
    max_iter : int
        At most this many iterations.
    tol : float
        Stop once ``L_i - L_{i-1} <= tol · |L_{i-1}|`` (relative gain of the
        log-likelihood).
    progress : callable ``(iteration, log_likelihood)``, optional
        Called after each E-step with the 1-based iteration number and that
        iteration's log-likelihood (for a progress bar).
    n_threads : int, optional
        Threads for the E-step; default: every CPU this process may use. The result
        does not depend on it.

    Returns
    -------
    EMResult

    Raises
    ------
    ModelError
        If a history has zero probability under the current model (the message names
        the history and its first impossible step).
    ConfigError
        If ``max_iter`` < 1, ``tol`` is negative or not finite, or ``n_threads`` < 1.
    InputError
        If the histories or weights are malformed.

    Warns
    -----
    ConvergenceWarning
        If ``max_iter`` iterations did not reach ``tol``.

    Notes
    -----
    With ``ξ_t`` and ``γ_t`` the posteriors of the weighted model, summed over all
    histories:

    ``δ'(i, j) = Σ ξ_t(i, j) / Σ_j Σ ξ_t(i, j)``, ``θ'_j(k) = Σ_{t: e_t = k} γ_t(j) / Σ γ_t(j)``.

    A transition row with no expected transitions out (an absorbing end state seen
    only at the last step) and an emission row of a state with no posterior mass keep
    their previous values; the latter states are listed in ``empty_states``. The
    log-likelihood of EM never decreases; with weights it is that of the weighted
    evidence, ``log Σ_q π(q_1) Π_t δ(q_{t-1}, q_t) θ_{q_t}(e_t) w_t(q_t)``.

    References
    ----------
    Fox, Ghallab, Infantes, Long (2006), *Robot introspection through learned hidden
    Markov models*, Artificial Intelligence 170(2), §3.3. Rabiner (1989), *A tutorial
    on hidden Markov models*, Proc. IEEE 77(2), §V.
    """
    if isinstance(max_iter, bool) or not isinstance(max_iter, int | np.integer) or max_iter < 1:
        raise ConfigError(f"max_iter must be an integer >= 1; got {max_iter!r}")
    if not np.isfinite(tol) or tol < 0:
        raise ConfigError(f"tol must be a finite number >= 0; got {tol!r}")
    threads = default_threads() if n_threads is None else n_threads
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ConfigError(f"n_threads must be an integer >= 1 or None; got {n_threads!r}")
    data = prepare(params, X, lengths, weights)
    bounds = _kernels.block_bounds(data.offsets, N_BLOCKS)
    weight_array = None if weights is None else np.asarray(weights, dtype=np.float64)
    buffer: FloatArray | None = None

    def estep(current: HMMParams, iteration: int) -> tuple[float, FloatArray, FloatArray]:
        nonlocal buffer
        if iteration == 1:
            frameprob = data.frameprob
        else:  # the same product as frame_probabilities, without re-checking the weights
            # into one buffer for all iterations: a fresh (T, N) array each time cost
            # as much in page faults as a third of the E-step on 10x the default set
            if buffer is None:
                buffer = np.empty_like(data.frameprob)
            frameprob = np.take(
                current.emissionprob.T, data.symbols, axis=0, out=buffer, mode="clip"
            )
            if weight_array is not None:
                np.multiply(frameprob, weight_array, out=frameprob)
        log_probs, trans_counts, obs_counts = _expected_counts(
            current, frameprob, data, bounds, pool
        )
        if not np.all(np.isfinite(log_probs)):
            raise impossible_history_error(
                current,
                replace(data, frameprob=frameprob),
                log_probs,
                f"Baum-Welch iteration {iteration}",
            )
        return float(np.sum(log_probs)), trans_counts, obs_counts

    pool = ThreadPoolExecutor(threads) if threads > 1 and bounds.shape[0] > 2 else None
    try:
        return em_loop(params, estep, int(max_iter), float(tol), progress, stacklevel=3)
    finally:
        if pool is not None:
            pool.shutdown()


def em_loop(
    params: HMMParams,
    estep: Callable[[HMMParams, int], tuple[float, FloatArray, FloatArray]],
    max_iter: int,
    tol: float,
    progress: Callable[[int, float], object] | None,
    stacklevel: int = 3,
) -> EMResult:
    """The Baum–Welch loop around any E-step: M-step, convergence test, warning.

    Parameters
    ----------
    params : HMMParams
        λ0.
    estep : callable ``(params, iteration) -> (log_likelihood, trans_counts, obs_counts)``
        Expected counts of all histories under ``params`` (shapes (N, N) and (N, M)),
        raising if a history is impossible; ``iteration`` counts from 1. The local E-step
        of :func:`baum_welch` and the partitioned one of :mod:`introspect.distributed`.
    max_iter, tol, progress
        As in :func:`baum_welch`.
    stacklevel : int
        Of the :class:`ConvergenceWarning`, as :func:`warnings.warn` counts it from
        here (3 points at the caller of a function that calls this one).

    Returns
    -------
    EMResult
    """
    log_likelihoods: list[float] = []
    empty: set[int] = set()
    converged = False
    for iteration in range(1, max_iter + 1):
        log_likelihood, trans_counts, obs_counts = estep(params, iteration)
        log_likelihoods.append(log_likelihood)
        if progress is not None:
            progress(iteration, log_likelihood)
        params, occupancy = _m_step(params, trans_counts, obs_counts)
        empty.update(int(s) for s in np.flatnonzero(occupancy < _kernels.TINY))
        if len(log_likelihoods) >= 2:
            previous = log_likelihoods[-2]
            if log_likelihood - previous <= tol * abs(previous):
                converged = True
                break
    if not converged:
        warnings.warn(
            f"Baum-Welch stopped at max_iter={max_iter} before the relative log-likelihood "
            f"gain fell to tol={tol} (last log-likelihoods: {log_likelihoods[-2:]}). "
            "Raise max_iter or tol.",
            ConvergenceWarning,
            stacklevel=stacklevel,
        )
    history = np.array(log_likelihoods)
    history.flags.writeable = False
    return EMResult(
        params=params,
        log_likelihoods=history,
        n_iter=len(log_likelihoods),
        converged=converged,
        empty_states=tuple(sorted(empty)),
    )
