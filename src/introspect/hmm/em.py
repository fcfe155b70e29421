"""Baum–Welch over many histories: the E-step statistics, the M-step, and the loop.

The paper's §3.3: scaled forward–backward (Rabiner), multiple histories summed without
a ``1/P_k`` factor (its equation 3, with the standard posteriors in the denominator;
see design §6 and :mod:`introspect.hmm._kernels`), π fixed, structural zeros kept.
Optional label-evidence weights (κ, design §6) multiply the emission likelihoods, so
the posteriors, and hence the M-step, see the observer's labels.

The E-step runs the histories in lockstep (:func:`~introspect.hmm._kernels.estep_lockstep`:
one BLAS product per step for every history still running), in blocks that run on
several threads (the compiled kernel releases the GIL; BLAS itself is held to one thread
meanwhile). The split into blocks depends only on the lengths, and the blocks' sums are
added in block order, so the result is the same bit for bit whatever the number of
threads.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import cast

import numpy as np
import numpy.typing as npt

from ..errors import ConfigError, ConvergenceWarning, InputError
from . import _kernels
from ._products import no_packing, pack_columns
from .inference import (
    Histories,
    RowWeights,
    check_histories,
    check_weight_rows,
    frames_into,
    impossible_history_error,
    one_blas_thread,
)
from .params import HMMParams

__all__ = [
    "EMResult",
    "EStepPlan",
    "baum_welch",
    "baum_welch_channels",
    "channel_log_frames",
    "default_threads",
    "em_loop",
    "expected_occupancy",
    "plan_estep",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

MAX_BLOCKS = 16
"""At most this many blocks of histories, the E-step's unit of work for threads."""

BLOCK_HISTORIES = 24
"""Histories per block at least: fewer would waste the lockstep's matrix products.

OpenBLAS's ``dgemm`` of a (rows × N) by (N × N) product runs at about 17 GMAC/s below 24
rows and about 25 at 24 or more (N = 173, one thread, docs/hmm.md), so a block starts
with at least 24 histories. 46 training runs make one block, 58 make two."""

ESTEP_GUARD = 1e-30
"""Filtered probabilities below this drop their (step, state) node from the E-step's lattice.

See :func:`~introspect.hmm._kernels.estep_lockstep` (the pruned lattice) and docs/hmm.md
for the measurements behind the value.
"""

SPARSE_BELOW = 0.3
"""The E-step runs on the lattice's support once the last one kept fewer nodes than this share."""


FrameArray = _kernels.FrameArray

PRECISIONS = ("float64", "float32")
"""The E-step's precisions: ``float32`` keeps the lattices and the matrix products in
single precision (the counts and the log-likelihood are summed in double precision, the
emission counts' γ first in float32 over :data:`~introspect.hmm._kernels.PARTIAL_STEPS`
steps)."""


def check_precision(precision: str) -> None:
    """ConfigError unless ``precision`` is one of :data:`PRECISIONS`."""
    if precision not in PRECISIONS:
        raise ConfigError(
            f"unknown E-step precision {precision!r}; valid names are " + ", ".join(PRECISIONS)
        )


class _Frames:
    """An E-step's frame likelihoods: float64, or float32 rows each divided by its largest.

    :meth:`make` fills :attr:`used`, the E-step's input. In single precision each row is
    divided by its largest entry before it is rounded
    (:func:`~introspect.hmm._kernels.rescaled_rows_into`), and the log-likelihood that
    division removed is kept; a kernel that makes the rescaled rows directly
    (:func:`~introspect.hmm._kernels.product_frames_rescaled_into`) skips the float64
    array, which :meth:`exact` then makes only when it is asked for.
    """

    def __init__(self, n_rows: int, n_states: int, precision: str) -> None:
        self._shape = (n_rows, n_states)
        self._log_scale: FloatArray | None = None
        self._exact: FloatArray | None = None
        if precision == "float32":
            self.used: FrameArray = np.empty(self._shape, dtype=np.float32)
            self._log_scale = np.empty(n_rows)
        else:
            self.used = self._exact = np.empty(self._shape)
        self._exact_into: Callable[[FloatArray], None] | None = None
        self._exact_current = True
        self._shift = 0.0

    def make(
        self,
        exact_into: Callable[[FloatArray], None],
        rescaled_into: Callable[[FrameArray, FloatArray], None] | None = None,
    ) -> None:
        """New frames: ``exact_into(out)`` writes them in float64, in the plan's order.

        ``rescaled_into(out, log_scale)``, if given, writes the single-precision rows and
        their log scales directly, as :func:`~introspect.hmm._kernels.rescaled_rows_into`
        would from ``exact_into``'s.
        """
        self._exact_into = exact_into
        if self._log_scale is None:
            exact_into(self._exact_buffer())  # `used` itself
            return
        if rescaled_into is not None:
            rescaled_into(self.used, self._log_scale)
            self._exact_current = False
        else:
            exact = self._exact_buffer()
            exact_into(exact)
            _kernels.rescaled_rows_into(exact, self.used, self._log_scale)
            self._exact_current = True
        self._shift = float(np.sum(self._log_scale))

    def _exact_buffer(self) -> FloatArray:
        if self._exact is None:
            self._exact = np.empty(self._shape)
        return self._exact

    def exact(self) -> FloatArray:
        """The last frames in float64 (made again if :meth:`make` went straight to float32)."""
        exact = self._exact_buffer()
        if not self._exact_current and self._exact_into is not None:
            self._exact_into(exact)
            self._exact_current = True
        return exact

    def counts(
        self,
        params: HMMParams,
        targets: IntArray,
        plan: EStepPlan,
        pool: ThreadPoolExecutor | None,
        work: tuple[FrameArray, FrameArray, FloatArray],
        sparse: bool,
        n_codes: int | None = None,
        transitions: bool = True,
    ) -> tuple[ExpectedCounts, float]:
        """The E-step over the frames made last; its counts and the log-likelihood shift.

        A float32 lattice can lose a path that exists only through probabilities below
        float32's range (a transition δ(i, j) < 1e-38, say). If a history comes out
        impossible in float32, the E-step is redone in float64, so float32 never reports
        an impossible history that is possible.
        """
        counts = _expected_counts(
            params, self.used, targets, plan, pool, work, sparse, n_codes, transitions
        )
        if self._log_scale is None:
            return counts, 0.0
        if not np.all(np.isfinite(counts.log_probs)):
            counts = _expected_counts(
                params, self.exact(), targets, plan, pool, None, False, n_codes, transitions
            )
            return counts, 0.0
        return counts, self._shift


def default_threads() -> int:
    """The CPUs this process may run on, or ``OMP_NUM_THREADS`` when that is set and smaller.

    joblib sets ``OMP_NUM_THREADS`` in its worker processes to their share of the CPUs,
    so an evaluation running one fit per core does not start a thread per core in each.
    """
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cpus = os.cpu_count() or 1
    try:
        limit = int(os.environ.get("OMP_NUM_THREADS", ""))
    except ValueError:
        return cpus
    return max(1, min(cpus, limit))


@dataclass(frozen=True, eq=False)
class _Block:
    """One block's lockstep layout (:func:`~introspect.hmm._kernels.lockstep_layout`)."""

    lo: int  # the block's rows in the plan's order are [lo, hi)
    hi: int
    active: IntArray
    history: IntArray


@dataclass(frozen=True, eq=False)
class EStepPlan:
    """How the E-step walks a set of histories: blocks, and the order of their rows.

    Attributes
    ----------
    rows : int array of shape (T,)
        Row ``r`` of the E-step's frame likelihoods is row ``rows[r]`` of the histories
        as given (blocks one after the other, each in lockstep order).
    blocks : tuple of _Block
    n_histories : int
    """

    rows: IntArray
    blocks: tuple[_Block, ...]
    n_histories: int


def plan_estep(offsets: IntArray) -> EStepPlan:
    """The E-step's blocks and row order for histories ``[offsets[k], offsets[k + 1])``.

    The number of blocks depends only on the number of histories (at least
    :data:`BLOCK_HISTORIES` in each, at most :data:`MAX_BLOCKS`), and the split only on
    their lengths, never on the number of threads.
    """
    n_histories = offsets.shape[0] - 1
    n_blocks = max(1, min(MAX_BLOCKS, n_histories // BLOCK_HISTORIES))
    bounds = _kernels.block_bounds(offsets, n_blocks)
    rows: list[IntArray] = []
    blocks: list[_Block] = []
    lo = 0
    for b in range(bounds.shape[0] - 1):
        block_rows, active, history = _kernels.lockstep_layout(
            offsets, int(bounds[b]), int(bounds[b + 1])
        )
        rows.append(block_rows)
        blocks.append(_Block(lo, lo + block_rows.shape[0], active, history))
        lo += block_rows.shape[0]
    return EStepPlan(np.concatenate(rows), tuple(blocks), n_histories)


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


def estep_workspace(frameprob: FrameArray) -> tuple[FrameArray, FrameArray, FloatArray]:
    """Work space of :func:`_expected_counts` for frame likelihoods shaped like ``frameprob``."""
    return np.empty_like(frameprob), np.empty_like(frameprob), np.empty(frameprob.shape[0])


@dataclass(frozen=True, eq=False)
class ExpectedCounts:
    """One E-step's output over all histories.

    Attributes
    ----------
    log_probs : array of shape (K,)
        ``log P(h_k)`` of each history (``-inf`` if impossible).
    trans_counts : array of shape (N, N), or (0, 0)
        ``Σ ξ_t(i, j)`` over all histories; empty if the E-step was asked for the
        emission counts only.
    obs_counts : array of shape (N, M)
        ``Σ_{t: e_t = k} γ_t(s)``.
    density : float
        Share of the pruned lattice's (step, state) nodes that were kept; it decides
        whether the next E-step runs sparse (:data:`SPARSE_BELOW`).
    """

    log_probs: FloatArray
    trans_counts: FloatArray
    obs_counts: FloatArray
    density: float


def _expected_counts(
    params: HMMParams,
    frameprob: FrameArray,
    symbols: IntArray,
    plan: EStepPlan,
    pool: ThreadPoolExecutor | None,
    work: tuple[FrameArray, FrameArray, FloatArray] | None = None,
    sparse: bool = False,
    n_codes: int | None = None,
    transitions: bool = True,
) -> ExpectedCounts:
    """E-step over all histories, dense (lockstep) or ``sparse``; the same statistics.

    ``frameprob`` and ``symbols`` are in the plan's row order; ``work`` is the kernel's
    work space (α̂ and g lattices shaped like ``frameprob``, the scaling factors), made
    here if not given: EM passes the same one every iteration, as fresh (T, N) arrays
    each time cost page faults worth a third of an E-step. The sparse kernel keeps α̂'s
    support in the g lattice's memory. Each block accumulates into its own buffers (on
    the pool's threads if given); the blocks are then added in block order. BLAS runs on
    one thread meanwhile: the blocks are the parallelism, and the sums must not depend
    on how BLAS splits its work. ``symbols`` may be other codes than the evidence items
    (``n_codes`` of them): the emission counts are then ``Σ_t γ_t(s)`` per code. A 2-D
    ``symbols`` (R, K) gives each row K codes (-1: none), and its γ_t counts for each
    (:func:`baum_welch_channels`: the item and every field's level). Without
    ``transitions`` (dense only) the transition counts are skipped and come back empty.
    """
    if sparse and not transitions:
        raise ValueError("the sparse E-step always counts transitions")
    n_blocks = len(plan.blocks)
    n_states = params.n_states
    n_symbols = params.n_symbols if n_codes is None else n_codes
    targets = symbols.reshape(symbols.shape[0], -1)
    log_probs = np.empty(plan.n_histories)
    n_trans = n_states if transitions else 0
    trans_blocks = np.zeros((n_blocks, n_trans, n_trans))
    obs_blocks = np.zeros((n_blocks, n_symbols, n_states))
    supports = np.zeros(n_blocks, dtype=np.int64)
    dtype = frameprob.dtype  # float32: the lattices and the products in single precision
    sparse = sparse and dtype == np.float64  # the support kernel is double precision only
    startprob = params.startprob.astype(dtype, copy=False)
    transmat = np.ascontiguousarray(params.transmat, dtype=dtype)
    transmat_t = np.ascontiguousarray(params.transmat.T, dtype=dtype)
    alpha, g_lattice, scaling = work if work is not None else estep_workspace(frameprob)
    # single precision: A and Aᵀ packed once for the step products (hmm/_products.py)
    single = dtype == np.float32
    packed = pack_columns(transmat) if single else no_packing(n_states)
    packed_t = pack_columns(transmat_t) if single else no_packing(n_states)

    def run(b: int) -> None:
        block = plan.blocks[b]
        rows = slice(block.lo, block.hi)
        obs = obs_blocks[b]
        if sparse:
            supports[b] = _kernels.estep_sparse(  # float64 here (see `sparse`)
                cast(FloatArray, startprob), cast(FloatArray, transmat),
                cast(FloatArray, frameprob[rows]), targets[rows], block.active, block.history,
                cast(FloatArray, alpha[rows]), g_lattice[rows].view(np.int32),
                scaling[rows], log_probs, trans_blocks[b], obs, ESTEP_GUARD,
            )  # fmt: skip
        else:
            supports[b] = _kernels.estep_lockstep(
                startprob, transmat, transmat_t, frameprob[rows], targets[rows],
                block.active, block.history, alpha[rows], scaling[rows], g_lattice[rows],
                log_probs, trans_blocks[b], obs, ESTEP_GUARD, packed, packed_t,
            )  # fmt: skip

    with one_blas_thread():
        if pool is None or n_blocks == 1:
            for b in range(n_blocks):
                run(b)
        else:
            list(pool.map(run, range(n_blocks)))
    trans = trans_blocks[0]
    obs_t = obs_blocks[0]
    for b in range(1, n_blocks):  # fixed order: bit-identical for any thread count
        trans += trans_blocks[b]
        obs_t += obs_blocks[b]
    trans_counts = params.transmat * (trans if sparse else trans.T) if transitions else trans
    density = float(supports.sum()) / max(frameprob.size, 1)
    return ExpectedCounts(log_probs, trans_counts, np.ascontiguousarray(obs_t.T), density)


def expected_occupancy(
    params: HMMParams,
    X: npt.ArrayLike,
    lengths: npt.ArrayLike | None,
    codes: npt.ArrayLike,
    n_codes: int,
    weights: npt.ArrayLike | RowWeights | None = None,
    precision: str = "float64",
) -> FloatArray:
    """``Σ_t γ_t(s)`` over the steps of each code: the E-step's emission counts, other codes.

    One dense E-step on the pruned lattice, with ``codes[t]`` in place of the evidence
    item: what the interpretation of ``nomark`` substates needs, without the (T, N)
    lattice of smoothed probabilities. (Dense: a fitted model's emission floor keeps
    about 90 % of the nodes of an unweighted lattice, where the sparse kernel is slower.)
    In ``precision`` float32 the lattices and products are single precision, as in
    :func:`baum_welch` (the counts are summed in double precision, see
    :data:`PRECISIONS`), and a history that comes out impossible is redone in float64.

    Parameters
    ----------
    params : HMMParams
    X, lengths
        Histories, as :func:`baum_welch` takes them.
    codes : int array of shape (sum(lengths),)
        A code in ``[0, n_codes)`` for every step.
    n_codes : int
    weights : array-like of shape (sum(lengths), N), RowWeights, or None
        Factors of the frame likelihoods, as :func:`baum_welch` takes them.
    precision : {"float64", "float32"}
        The E-step's precision (:data:`PRECISIONS`).

    Returns
    -------
    array of shape (N, n_codes)

    Raises
    ------
    ModelError
        If a history is impossible under ``params``.
    ConfigError
        If ``precision`` is unknown.
    """
    check_precision(precision)
    symbols, offsets = check_histories(params.n_symbols, X, lengths)
    code_array = np.asarray(codes, dtype=np.int64)
    plan = plan_estep(offsets)
    weight_rows = None
    if weights is not None:
        weight_rows = check_weight_rows(weights, symbols.shape[0], params.n_states)
    frames = _Frames(plan.rows.shape[0], params.n_states, precision)
    frames.make(lambda out: frames_into(params, symbols, weight_rows, plan.rows, out))
    work = estep_workspace(frames.used)
    targets = code_array[plan.rows]
    counts, _ = frames.counts(params, targets, plan, None, work, False, n_codes, transitions=False)
    _check_possible(
        params, symbols, offsets, frames.exact, plan, counts.log_probs, "interpretation"
    )
    return counts.obs_counts


def _check_possible(
    params: HMMParams,
    symbols: IntArray,
    offsets: IntArray,
    frameprob: Callable[[], FloatArray],
    plan: EStepPlan,
    log_probs: FloatArray,
    what: str,
) -> None:
    """Raise the ModelError naming the first impossible history, if there is one.

    ``frameprob()`` gives the frames in the plan's row order (asked for only then); the
    error needs them in the given order.
    """
    if np.all(np.isfinite(log_probs)):
        return
    in_plan_order = frameprob()
    given_order = np.empty_like(in_plan_order)
    given_order[plan.rows] = in_plan_order
    raise impossible_history_error(
        params, Histories(symbols, offsets, given_order), log_probs, what
    )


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


def _check_em_settings(max_iter: int, tol: float, n_threads: int | None) -> int:
    """Refuse bad EM limits with a ConfigError; returns the number of E-step threads."""
    if isinstance(max_iter, bool) or not isinstance(max_iter, int | np.integer) or max_iter < 1:
        raise ConfigError(f"max_iter must be an integer >= 1; got {max_iter!r}")
    if not np.isfinite(tol) or tol < 0:
        raise ConfigError(f"tol must be a finite number >= 0; got {tol!r}")
    threads = default_threads() if n_threads is None else n_threads
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ConfigError(f"n_threads must be an integer >= 1 or None; got {n_threads!r}")
    return threads


def baum_welch(
    params: HMMParams,
    X: npt.ArrayLike,
    lengths: npt.ArrayLike | None = None,
    *,
    weights: npt.ArrayLike | RowWeights | None = None,
    max_iter: int = 100,
    tol: float = 1e-4,
    progress: Callable[[int, float], object] | None = None,
    n_threads: int | None = None,
    precision: str = "float64",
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
    weights : array-like of shape (sum(lengths), N), RowWeights, or None
        Non-negative factors multiplied into the emission likelihoods,
        ``frameprob[t, s] = θ_s(X[t]) · weights[t, s]``: the label evidence κ
        (design §6). ``None`` (or all ones) is the paper's unsupervised EM.
        :class:`~introspect.hmm.inference.RowWeights` gives the same matrix as a table
        of its distinct rows, without storing it.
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
    precision : {"float64", "float32"}
        Of the E-step's lattices and matrix products (:data:`PRECISIONS`). ``float32``
        halves their memory traffic; the counts and the log-likelihood are still summed
        in float64, and each step's frame likelihoods are divided by their largest
        before they are rounded, so none underflows (docs/hmm.md).

    Returns
    -------
    EMResult

    Raises
    ------
    ModelError
        If a history has zero probability under the current model (the message names
        the history and its first impossible step).
    ConfigError
        If ``max_iter`` < 1, ``tol`` is negative or not finite, ``n_threads`` < 1, or
        ``precision`` is unknown.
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
    threads = _check_em_settings(max_iter, tol, n_threads)
    check_precision(precision)
    given_symbols, offsets = check_histories(params.n_symbols, X, lengths)
    plan = plan_estep(offsets)
    symbols = given_symbols[plan.rows]
    weight_rows = None
    if weights is not None:
        weight_rows = check_weight_rows(weights, given_symbols.shape[0], params.n_states)
    frames = _Frames(plan.rows.shape[0], params.n_states, precision)
    work = estep_workspace(frames.used)

    def estep(current: HMMParams, iteration: int) -> tuple[float, FloatArray, FloatArray]:
        # the frame likelihoods of the current parameters, in place, in the plan's order
        frames.make(lambda out: frames_into(current, given_symbols, weight_rows, plan.rows, out))
        counts, shift = frames.counts(
            current, symbols, plan, pool, work, sparse=density[0] < SPARSE_BELOW
        )
        density[0] = counts.density
        _check_possible(
            current, given_symbols, offsets, frames.exact, plan, counts.log_probs,
            f"Baum-Welch iteration {iteration}",
        )  # fmt: skip
        log_likelihood = float(np.sum(counts.log_probs)) + shift
        return log_likelihood, counts.trans_counts, counts.obs_counts

    density = [1.0]  # of the last E-step's lattice; the first one runs dense
    pool = ThreadPoolExecutor(threads) if threads > 1 and len(plan.blocks) > 1 else None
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


# --------------------------------------------------------------------------- channels


def channel_log_frames(
    params: HMMParams,
    symbols: IntArray,
    codes: IntArray,
    channel_prob: FloatArray,
    weight: float,
    item_weight: float,
) -> FloatArray:
    """``log f[t, s] = w · (a · log θ_s(X_t) + Σ_c log φ_{c,s}(codes[t, c]))``.

    The evidence item and further discrete observations (channels) of every step as one
    tempered product; ``w`` is ``weight``, ``a`` is ``item_weight``. A code of -1 (a
    step the channel does not observe, such as e_start and e_end) contributes nothing.
    Structural zeros of θ stay impossible (``-inf``) whatever ``a``, even 0.

    Parameters
    ----------
    params : HMMParams
    symbols : int array of shape (T,)
        Evidence items (checked).
    codes : int array of shape (T, C)
        One code per step and channel, in ``[0, L)`` or -1.
    channel_prob : array of shape (C, N, L)
        ``φ_{c,s}(l)``, each (c, s) row a distribution.
    weight, item_weight : float

    Returns
    -------
    array of shape (T, N)
    """
    theta = params.emissionprob.T[symbols]
    possible = theta > 0
    with np.errstate(divide="ignore"):
        log_f = np.where(possible, item_weight * np.log(np.where(possible, theta, 1.0)), -np.inf)
        log_phi = np.log(channel_prob)
    for c in range(codes.shape[1]):
        seen = codes[:, c] >= 0
        log_f[seen] += log_phi[c].T[codes[seen, c]]
    log_f *= weight
    return log_f


def check_channel_settings(weight: float, item_weight: float, prior: float, n_levels: int) -> None:
    """Raise the ConfigError of :func:`baum_welch_channels` for a bad channel setting."""
    if not 0 < weight <= 1:
        raise ConfigError(f"the channels' weight must be in (0, 1]; got {weight!r}")
    if not 0 <= item_weight <= 1:
        raise ConfigError(f"item_weight must be in [0, 1]; got {item_weight!r}")
    if not (np.isfinite(prior) and prior > 0):
        raise ConfigError(f"prior must be a positive number; got {prior!r}")
    if isinstance(n_levels, bool) or not isinstance(n_levels, int | np.integer) or n_levels < 1:
        raise ConfigError(f"n_levels must be a positive integer; got {n_levels!r}")


def _channel_targets(symbols: IntArray, codes: IntArray, n_items: int, n_levels: int) -> IntArray:
    """Each step's rows of the E-step's count table, (T, 1 + C): its item, then its levels.

    Row ``e`` counts item e; row ``M + c·L + l`` counts level l of channel c; -1 where a
    channel does not observe the step.
    """
    offsets = n_items + n_levels * np.arange(codes.shape[1], dtype=np.int64)
    targets = np.empty((codes.shape[0], 1 + codes.shape[1]), dtype=np.int64)
    targets[:, 0] = symbols
    targets[:, 1:] = np.where(codes >= 0, codes + offsets, -1)
    return targets


def _channel_tables(
    emissionprob: FloatArray, channel_prob: FloatArray, weight: float, item_weight: float
) -> tuple[FloatArray, FloatArray]:
    """The tables whose row products are the frames of :func:`channel_log_frames`.

    ``θᵀ`` raised to ``w · a``, (M, N), with θ's structural zeros kept zero whatever
    ``a``, and ``φ`` raised to ``w`` as (C, L, N), one contiguous row per (channel, code),
    for :func:`~introspect.hmm._kernels.product_frames_into`.
    """
    theta_t = emissionprob.T
    # C order: each step reads one item's row (np.where keeps θᵀ's Fortran order)
    item_table = np.ascontiguousarray(np.where(theta_t > 0, theta_t ** (weight * item_weight), 0.0))
    level_table = np.ascontiguousarray((channel_prob**weight).transpose(0, 2, 1))
    return item_table, level_table


def _phi_from_counts(
    obs_counts: FloatArray, n_items: int, n_levels: int, prior: float
) -> FloatArray:
    """φ (C, N, L) from an E-step's counts over the channel targets (N, M + C·L)."""
    n_states = obs_counts.shape[0]
    n_channels = (obs_counts.shape[1] - n_items) // n_levels
    by_level = obs_counts[:, n_items:].reshape(n_states, n_channels, n_levels)
    return _channel_m_step(np.ascontiguousarray(by_level.transpose(1, 0, 2)), prior)


def _channel_m_step(counts: FloatArray, prior: float) -> FloatArray:
    """``φ_{c,s}`` from expected counts (C, N, L) plus ``prior`` per entry, rows normalised."""
    smoothed = counts + prior
    return smoothed / smoothed.sum(axis=2, keepdims=True)


def baum_welch_channels(
    params: HMMParams,
    X: npt.ArrayLike,
    lengths: npt.ArrayLike | None,
    codes: npt.ArrayLike,
    n_levels: int,
    *,
    channel_prob: npt.ArrayLike | None = None,
    weight: float = 1.0,
    item_weight: float = 1.0,
    prior: float = 1e-2,
    weights: npt.ArrayLike | RowWeights | None = None,
    max_iter: int = 100,
    tol: float = 1e-4,
    progress: Callable[[int, float], object] | None = None,
    n_threads: int | None = None,
    precision: str = "float64",
) -> tuple[EMResult, FloatArray]:
    """Baum–Welch over the evidence item and further discrete channels of every step.

    Each step ``t`` is observed twice over: its evidence item ``X[t]`` and one code per
    channel, ``codes[t, c]`` in ``[0, n_levels)`` (or -1: not observed). Each state has
    a distribution over each channel's codes, ``φ_{c,s}``, and the frame likelihood is
    the tempered product of :func:`channel_log_frames`, times ``weights`` (κ) as in
    :func:`baum_welch`. The M-step re-estimates δ, θ and every φ from the same
    posteriors (θ and φ by their expected counts, φ with ``prior`` added per entry).
    With ``weight = item_weight = 1`` this is EM for a model whose channels are
    independent given the state; ``weight < 1`` tempers the product, for channels that
    are not (EM then maximises the tempered likelihood, which it still never lowers).

    Parameters
    ----------
    params : HMMParams
        λ0 (π is kept).
    X, lengths
        Histories, as :func:`baum_welch` takes them.
    codes : int array-like of shape (sum(lengths), C)
    n_levels : int
        Codes per channel, L.
    channel_prob : array-like of shape (C, N, L), optional
        Initial φ. Default: φ's M-step on the posteriors of ``params`` over the items
        alone (with ``weights``): λ0 sets the states' meaning, the channels follow it.
    weight, item_weight, prior : float
    weights, max_iter, tol, progress, n_threads, precision
        As in :func:`baum_welch`.

    Returns
    -------
    EMResult
        Its log-likelihoods are those of the tempered, weighted frames.
    array of shape (C, N, L)
        φ after the last update.

    Raises
    ------
    ConfigError
        For a weight outside (0, 1], an item weight outside [0, 1], a negative prior or
        a bad ``n_levels``, and as :func:`baum_welch`.
    InputError
        If ``codes`` or ``channel_prob`` have the wrong shape or values.
    ModelError
        If a history is impossible.
    """
    check_channel_settings(weight, item_weight, prior, n_levels)
    threads = _check_em_settings(max_iter, tol, n_threads)
    check_precision(precision)
    given_symbols, offsets = check_histories(params.n_symbols, X, lengths)
    n_steps, n_states = given_symbols.shape[0], params.n_states
    code_array = np.asarray(codes)
    if code_array.ndim != 2 or code_array.shape[0] != n_steps:
        raise InputError(
            f"codes must have shape (sum(lengths), n_channels) = ({n_steps}, C); "
            f"got {code_array.shape}"
        )
    if not np.issubdtype(code_array.dtype, np.integer):
        raise InputError(f"codes must be integers; got dtype {code_array.dtype}")
    code_array = code_array.astype(np.int64)
    if code_array.size and (code_array.min() < -1 or code_array.max() >= n_levels):
        raise InputError(
            f"codes must be in [-1, {n_levels}); got {code_array.min()}..{code_array.max()}"
        )
    n_channels = code_array.shape[1]
    n_items = params.n_symbols
    plan = plan_estep(offsets)
    # the frames' inputs in the plan's order, gathered once: each iteration then reads
    # them in sequence (gathered through plan.rows, every row's codes were a cache miss)
    symbols_o, codes_o = given_symbols[plan.rows], code_array[plan.rows]
    targets = _channel_targets(symbols_o, codes_o, n_items, n_levels)
    n_targets = n_items + n_channels * n_levels
    weight_rows = None
    if weights is not None:
        weight_rows = check_weight_rows(weights, n_steps, n_states)
    frames = _Frames(n_steps, n_states, precision)
    work = estep_workspace(frames.used)
    table, index = (
        weight_rows
        if weight_rows is not None
        else (np.ones((1, n_states)), np.zeros(n_steps, dtype=np.int64))
    )
    index_o, rows_o = index[plan.rows], np.arange(n_steps, dtype=np.int64)
    last = {"obs": np.zeros((n_states, n_targets))}

    if channel_prob is None:
        frames.make(lambda out: frames_into(params, given_symbols, weight_rows, plan.rows, out))
        first, _ = frames.counts(
            params, targets, plan, None, work, False, n_codes=n_targets, transitions=False
        )
        _check_possible(
            params, given_symbols, offsets, frames.exact, plan, first.log_probs, "channel start"
        )
        last["obs"] = first.obs_counts
        phi = _phi_from_counts(last["obs"], n_items, n_levels, prior)
    else:
        phi = np.array(channel_prob, dtype=np.float64)
        if phi.shape != (n_channels, n_states, n_levels):
            raise InputError(
                f"channel_prob must have shape (C, N, L) = ({n_channels}, {n_states}, "
                f"{n_levels}); got {phi.shape}"
            )
        if not np.all(np.isfinite(phi)) or np.any(phi <= 0):
            raise InputError("channel_prob must be finite and positive")
        if not np.allclose(phi.sum(axis=2), 1.0, atol=1e-8):
            raise InputError("each channel_prob[c, s] must sum to 1")
    state = {"phi": phi}

    def estep(current: HMMParams, iteration: int) -> tuple[float, FloatArray, FloatArray]:
        if iteration > 1:
            state["phi"] = _phi_from_counts(last["obs"], n_items, n_levels, prior)
        item_table, level_table = _channel_tables(
            current.emissionprob, state["phi"], weight, item_weight
        )
        tables = (item_table, symbols_o, level_table, codes_o, table, index_o, rows_o)
        frames.make(
            lambda out: _kernels.product_frames_into(*tables, out),
            lambda out, log_scale: _kernels.product_frames_rescaled_into(*tables, out, log_scale),
        )
        counts, shift = frames.counts(
            current, targets, plan, pool, work, density[0] < SPARSE_BELOW, n_codes=n_targets
        )
        density[0] = counts.density
        _check_possible(
            current, given_symbols, offsets, frames.exact, plan, counts.log_probs,
            f"Baum-Welch iteration {iteration}",
        )  # fmt: skip
        last["obs"] = counts.obs_counts
        item_counts = np.ascontiguousarray(counts.obs_counts[:, :n_items])
        log_likelihood = float(np.sum(counts.log_probs)) + shift
        return log_likelihood, counts.trans_counts, item_counts

    density = [1.0]
    pool = ThreadPoolExecutor(threads) if threads > 1 and len(plan.blocks) > 1 else None
    try:
        result = em_loop(params, estep, int(max_iter), float(tol), progress, stacklevel=3)
    finally:
        if pool is not None:
            pool.shutdown()
    return result, _phi_from_counts(last["obs"], n_items, n_levels, prior)
