"""Compiled kernels of the Kohonen map: spread initial cells and one online training pass.

Pure numba functions on arrays, no validation and no randomness of their own: the
orchestration (parameter checks, the random generator, passes, peaks) lives in
:mod:`introspect.som`. Every kernel is compiled with ``cache=True`` and without
``fastmath``, so a given seed gives the same map bit for bit.

The training kernel keeps the code book transposed, ``wt`` of shape
``(n_features, n_cells)``: the winner search ``dots[c] += wt[k, c] * x[k]`` and the
neighbourhood update then run along contiguous cells and vectorise without reordering
any sum.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numpy as np
import numpy.typing as npt

__all__ = [
    "COUNT_NEIGHBOURHOOD",
    "COUNT_WINNER",
    "NEIGHBOURHOOD_BUBBLE",
    "NEIGHBOURHOOD_GAUSSIAN",
    "TRUNCATE_SIGMAS",
    "renormalise_all",
    "spread_unit_vectors",
    "train_pass",
]

F = TypeVar("F", bound=Callable[..., Any])

NEIGHBOURHOOD_GAUSSIAN = 0
"""Kernel code of the Gaussian neighbourhood h(d) = exp(-d² / 2σ²), cut at d > 3σ."""
NEIGHBOURHOOD_BUBBLE = 1
"""Kernel code of the bubble neighbourhood h(d) = 1 if d ≤ σ else 0."""
COUNT_NEIGHBOURHOOD = 0
"""Kernel code of MacQueen counts that accumulate the neighbourhood weight h."""
COUNT_WINNER = 1
"""Kernel code of MacQueen counts that count the inputs a cell won."""
TRUNCATE_SIGMAS = 3.0
"""Gaussian neighbourhoods skip cells farther than this many σ from the winner."""


def _jit(fn: F) -> F:
    # error_model="numpy": float division by zero gives inf instead of raising, which
    # lets the loops vectorise (no check per element)
    return cast(F, numba.njit(cache=True, error_model="numpy")(fn))


@_jit
def spread_unit_vectors(
    candidates: npt.NDArray[np.float64],
    cells: npt.NDArray[np.float64],
    n_placed: int,
    cos_max: float,
) -> int:
    """Accept candidates, in order, that keep every pair of cells at least an angle apart.

    Parameters
    ----------
    candidates : array of shape (n_candidates, n_features)
        Unit vectors, tried in row order.
    cells : array of shape (n_cells, n_features)
        Filled in place; rows ``0 .. n_placed-1`` are already accepted.
    n_placed : int
        Number of cells already accepted.
    cos_max : float
        Cosine of the minimum angle: a candidate whose dot product with an accepted cell
        exceeds it is rejected.

    Returns
    -------
    int
        The new number of accepted cells (at most ``n_cells``).
    """
    n_cells, m = cells.shape
    for b in range(candidates.shape[0]):
        if n_placed == n_cells:
            break
        ok = True
        for c in range(n_placed):
            d = 0.0
            for k in range(m):
                d += cells[c, k] * candidates[b, k]
            if d > cos_max:
                ok = False
                break
        if ok:
            for k in range(m):
                cells[n_placed, k] = candidates[b, k]
            n_placed += 1
    return n_placed


_RESCALE_ABOVE = 1e30  # ‖u‖² beyond which a cell's stored vector is rescaled to unit length


@_jit
def _argmax(v: npt.NDArray[np.float64], lanes: npt.NDArray[np.float64]) -> int:
    # first index of the largest value; the maximum is found in 8 independent lanes so
    # the loop vectorises, then the first index holding it is searched
    n = v.shape[0]
    for lane in range(8):
        lanes[lane] = -np.inf
    n8 = n - n % 8
    for c in range(0, n8, 8):
        for lane in range(8):
            val = v[c + lane]
            lanes[lane] = val if val > lanes[lane] else lanes[lane]
    top = lanes[0]
    for lane in range(1, 8):
        top = lanes[lane] if lanes[lane] > top else top
    for c in range(n8, n):
        top = v[c] if v[c] > top else top
    for c in range(n):
        if v[c] == top:
            return c
    return 0


@_jit
def _dots(
    ut: npt.NDArray[np.float64], x: npt.NDArray[np.float64], out: npt.NDArray[np.float64]
) -> None:
    # out[c] = Σ_k ut[k, c] x[k], summed in k order; eight k per sweep over the cells
    # (same sums, same rounding, an eighth of the loads and stores of out)
    m, n = ut.shape
    x0 = x[0]
    r0 = ut[0]
    for c in range(n):
        out[c] = r0[c] * x0
    k = 1
    while k + 8 <= m:
        a0, a1, a2, a3 = x[k], x[k + 1], x[k + 2], x[k + 3]
        a4, a5, a6, a7 = x[k + 4], x[k + 5], x[k + 6], x[k + 7]
        r0, r1, r2, r3 = ut[k], ut[k + 1], ut[k + 2], ut[k + 3]
        r4, r5, r6, r7 = ut[k + 4], ut[k + 5], ut[k + 6], ut[k + 7]
        for c in range(n):
            out[c] = (
                out[c]
                + r0[c] * a0
                + r1[c] * a1
                + r2[c] * a2
                + r3[c] * a3
                + r4[c] * a4
                + r5[c] * a5
                + r6[c] * a6
                + r7[c] * a7
            )
        k += 8
    while k < m:
        a0 = x[k]
        r0 = ut[k]
        for c in range(n):
            out[c] += r0[c] * a0
        k += 1


@_jit
def _coefficients(
    gdi: float,
    gcol: npt.NDArray[np.float64],
    counts: npt.NDArray[np.float64],
    sqnorm: npt.NDArray[np.float64],
    nrm: npt.NDArray[np.float64],
    inv: npt.NDArray[np.float64],
    dots: npt.NDArray[np.float64],
    coef: npt.NDArray[np.float64],
    xx: float,
    rate_floor: float,
    count_share: float,
) -> int:
    # one grid row's run of cells (views of equal length): γ = a h ‖u‖, the counts and
    # the new norms; returns how many norms must be recomputed exactly (sqnorm = -1).
    # Indices run from 0 so numba emits no negative-index wraparound and the loop
    # vectorises.
    n_bad = 0
    for j in range(counts.shape[0]):
        h = gdi * gcol[j]
        rate = 1.0 / (1.0 + counts[j])
        rate = rate if rate > rate_floor else rate_floor
        counts[j] += h * count_share
        gamma = rate * h * nrm[j]
        old = sqnorm[j]
        sq = old + gamma * (2.0 * dots[j] + gamma * xx)
        ok = sq > 1e-6 * (old + gamma * gamma * xx) and sq < _RESCALE_ABOVE
        n_bad += 0 if ok else 1
        sqnorm[j] = sq if ok else -1.0
        nn = math.sqrt(sq if ok else 1.0)
        nrm[j] = nn
        inv[j] = 1.0 / nn
        coef[j] = gamma
    return n_bad


@_jit
def _add_scaled(
    ut: npt.NDArray[np.float64],
    x: npt.NDArray[np.float64],
    coef: npt.NDArray[np.float64],
    lo: int,
    hi: int,
) -> None:
    # ut[k, lo:hi] += coef[lo:hi] * x[k] for every k
    cf = coef[lo:hi]
    n = hi - lo
    for k in range(ut.shape[0]):
        xk = x[k]
        row = ut[k, lo:hi]
        for j in range(n):
            row[j] += cf[j] * xk


@_jit
def _renormalise_column(ut: npt.NDArray[np.float64], c: int) -> float:
    # scale column c of ut to unit length in place; return its exact new squared norm
    m = ut.shape[0]
    sq = 0.0
    for k in range(m):
        sq += ut[k, c] * ut[k, c]
    if not sq > 0.0:
        return 0.0
    scale = 1.0 / math.sqrt(sq)
    sq = 0.0
    for k in range(m):
        ut[k, c] *= scale
        sq += ut[k, c] * ut[k, c]
    return sq


@_jit
def renormalise_all(ut: npt.NDArray[np.float64], sqnorm: npt.NDArray[np.float64]) -> None:
    """Scale every column of ``ut`` (n_features, n_cells) to unit length; set ``sqnorm``.

    ``sqnorm[c]`` becomes the exact squared norm of the rescaled column (1 up to rounding).
    """
    for c in range(ut.shape[1]):
        sqnorm[c] = _renormalise_column(ut, c)


@_jit
def train_pass(
    ut: npt.NDArray[np.float64],
    sqnorm: npt.NDArray[np.float64],
    counts: npt.NDArray[np.float64],
    x_all: npt.NDArray[np.float64],
    order: npt.NDArray[np.int64],
    step0: int,
    total_steps: int,
    sigma0: float,
    sigma_final: float,
    kind: int,
    dim: int,
    rate_floor: float,
    count_mode: int,
) -> None:
    """One online pass of the dot-product SOM over ``x_all[order]``, in place.

    Parameters
    ----------
    ut : array of shape (n_features, dim * dim)
        The code book, transposed and unnormalised: column ``c`` (cell
        ``c = row * dim + col``) is ``u_c``, a positive multiple of the cell ``w_c``.
    sqnorm : array of shape (dim * dim,)
        ‖u_c‖², kept up to date incrementally.
    counts : array of shape (dim * dim,)
        Each cell's accumulated neighbourhood-weighted update count n (MacQueen).
    x_all : array of shape (n_vectors, n_features)
        Unit feature vectors.
    order : array of shape (n_steps,) of int
        Rows of ``x_all`` to present, in this order.
    step0 : int
        Global index of the first step of this pass (for the radius schedule).
    total_steps : int
        Number of steps of the whole training.
    sigma0, sigma_final : float
        Neighbourhood radius σ at the first and at the last step of the training.
    kind : int
        :data:`NEIGHBOURHOOD_GAUSSIAN` or :data:`NEIGHBOURHOOD_BUBBLE`.
    dim : int
        Side of the square grid.
    rate_floor : float
        Lower bound of the learning rate.
    count_mode : int
        :data:`COUNT_NEIGHBOURHOOD` (n_c accumulates h) or :data:`COUNT_WINNER` (n_c
        counts the steps c won).

    Notes
    -----
    At global step t the radius is σ(t) = σ0 exp(t ln(σ_final/σ0) / (T-1)), a negative
    exponential from σ0 to σ_final. The winner is the first cell of largest cosine
    u_c·x / ‖u_c‖. Each cell c at grid distance d ≤ reach of the winner (reach = 3σ
    Gaussian, σ bubble) gets, with n_c its count before the step,

        a = max(1 / (1 + n_c), rate_floor),   w_c ← (w_c + a h(d) x) / ‖w_c + a h(d) x‖,

    then n_c ← n_c + h(d) for every such cell (``COUNT_NEIGHBOURHOOD``), or
    n_winner ← n_winner + 1 (``COUNT_WINNER``).

    The Gaussian is evaluated separably, h = exp(-di²/2σ²) exp(-dj²/2σ²).

    The unit cell w_c = u_c / ‖u_c‖ is stored through u_c so that an update is one
    sweep: u_c ← u_c + γ x with γ = a h ‖u_c‖, which is ‖u_c‖ (w_c + a h x), and
    ‖u_c‖² ← ‖u_c‖² + 2γ u_c·x + γ²‖x‖², reusing u_c·x from the winner search. A cell
    whose ‖u_c‖² exceeds 1e30 is rescaled to unit length; the caller rescales all
    cells at the end of a pass (:func:`renormalise_all`), which also resets the rounding
    drift of the incremental norms.
    """
    m, n_cells = ut.shape
    dots = np.empty(n_cells)
    score = np.empty(n_cells)
    nrm = np.empty(n_cells)
    inv = np.empty(n_cells)
    coef = np.empty(n_cells)
    lanes = np.empty(8)
    g = np.empty(dim)
    gcol = np.empty(dim)
    row_j0 = np.empty(dim, dtype=np.int64)
    row_j1 = np.empty(dim, dtype=np.int64)
    for c in range(n_cells):
        nrm[c] = math.sqrt(sqnorm[c])
        inv[c] = 1.0 / nrm[c]
    count_share = 1.0 if count_mode == COUNT_NEIGHBOURHOOD else 0.0
    log_ratio = math.log(sigma_final / sigma0)
    denom = float(max(total_steps - 1, 1))
    for s in range(order.shape[0]):
        x = x_all[order[s]]
        xx = 0.0
        for k in range(m):
            xx += x[k] * x[k]

        # winner: the first cell of largest cosine u_c·x / ‖u_c‖
        _dots(ut, x, dots)
        for c in range(n_cells):
            score[c] = dots[c] * inv[c]
        best = _argmax(score, lanes)
        wi = best // dim
        wj = best - wi * dim

        # neighbourhood: radius, reach, profile h(d) along one axis
        sigma = sigma0 * math.exp(log_ratio * (step0 + s) / denom)
        reach = TRUNCATE_SIGMAS * sigma if kind == NEIGHBOURHOOD_GAUSSIAN else sigma
        reach2 = reach * reach
        r = min(math.floor(reach), dim - 1)
        if kind == NEIGHBOURHOOD_GAUSSIAN:
            half_inv_var = 1.0 / (2.0 * sigma * sigma)
            for d in range(r + 1):
                g[d] = math.exp(-(d * d) * half_inv_var)
        else:
            for d in range(r + 1):
                g[d] = 1.0
        for j in range(dim):
            dj = abs(j - wj)
            gcol[j] = g[dj] if dj <= r else 0.0
        i0 = max(0, wi - r)
        i1 = min(dim - 1, wi + r)
        for i in range(i0, i1 + 1):  # every row within r is reached (di ≤ r ≤ reach)
            di2 = (i - wi) * (i - wi)
            hw = r
            while hw > 0 and float(hw * hw + di2) > reach2:
                hw -= 1
            row_j0[i] = max(0, wj - hw)
            row_j1[i] = min(dim - 1, wj + hw)
        # coefficients γ = a h ‖u_c‖ and the new norms
        n_bad = 0
        for i in range(i0, i1 + 1):
            a = i * dim + row_j0[i]
            b = i * dim + row_j1[i] + 1
            n_bad += _coefficients(
                g[abs(i - wi)],
                gcol[row_j0[i] : row_j1[i] + 1],
                counts[a:b],
                sqnorm[a:b],
                nrm[a:b],
                inv[a:b],
                dots[a:b],
                coef[a:b],
                xx,
                rate_floor,
                count_share,
            )
        if count_mode == COUNT_WINNER:
            counts[best] += 1.0

        # the update u_c ← u_c + γ x
        for i in range(i0, i1 + 1):
            _add_scaled(ut, x, coef, i * dim + row_j0[i], i * dim + row_j1[i] + 1)

        # rare: a norm that nearly cancelled or grew past _RESCALE_ABOVE is recomputed
        if n_bad > 0:
            for i in range(i0, i1 + 1):
                for c in range(i * dim + row_j0[i], i * dim + row_j1[i] + 1):
                    if sqnorm[c] < 0.0:
                        sq = _renormalise_column(ut, c)
                        if not sq > 0.0:  # u + γx = 0 exactly: restart the cell at x
                            for k in range(m):
                                ut[k, c] = x[k]
                            sq = _renormalise_column(ut, c)
                        sqnorm[c] = sq
                        nrm[c] = math.sqrt(sq)
                        inv[c] = 1.0 / nrm[c]
