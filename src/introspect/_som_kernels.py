"""Compiled kernels of the Kohonen map: spread initial cells and one online training pass.

Pure numba functions on arrays, no validation and no randomness of their own: the
orchestration (parameter checks, the random generator, passes, peaks) lives in
:mod:`introspect.som`. Every kernel is compiled with ``cache=True``; the only fast-math
flag is ``contract`` (fused multiply-add), sums are never reordered, so a given seed
gives the same map bit for bit on a given machine.

How the training pass is made fast (each point keeps the update rule exact):

* the code book is stored transposed, ``ut`` of shape ``(n_features, n_cells)``, so the
  dot products and the neighbourhood update run along contiguous cells and vectorise;
* a cell is stored as a positive multiple ``u_c`` of its unit vector ``w_c`` with its
  squared norm tracked, so an update is one sweep ``u_c += γ x`` (no norm sweep, no
  rescaling sweep);
* the dot products of ``_BLOCK`` consecutive inputs with all cells are computed together
  (the cells are read once per block), then corrected after each step with the Gram
  matrix of the block: ``u_c·x_b' += γ_c (x_b·x_b')`` for the later inputs b'.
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
    # lets the loops vectorise (no check per element). fastmath={"contract"} only fuses
    # a*b + c into one FMA instruction; sums are never reordered, so results stay
    # deterministic on a given machine.
    return cast(F, numba.njit(cache=True, error_model="numpy", fastmath={"contract"})(fn))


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
_BLOCK = 8  # steps whose dot products with all cells are computed together
_CHUNK = 256  # cells per chunk of the block dot products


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
def _dots_block(
    ut: npt.NDArray[np.float64], xb: npt.NDArray[np.float64], nb: int, out: npt.NDArray[np.float64]
) -> None:
    # out[b, c] = Σ_k ut[k, c] xb[b, k] for b < nb, summed in k order exactly as _dots
    # does; cells go in chunks whose eight rows of ut stay in L1 across the nb samples
    m, n = ut.shape
    for c0 in range(0, n, _CHUNK):
        w = min(_CHUNK, n - c0)
        r0 = ut[0, c0 : c0 + w]
        for b in range(nb):
            a0 = xb[b, 0]
            d = out[b, c0 : c0 + w]
            for j in range(w):
                d[j] = r0[j] * a0
        k = 1
        while k + 8 <= m:
            r0, r1 = ut[k, c0 : c0 + w], ut[k + 1, c0 : c0 + w]
            r2, r3 = ut[k + 2, c0 : c0 + w], ut[k + 3, c0 : c0 + w]
            r4, r5 = ut[k + 4, c0 : c0 + w], ut[k + 5, c0 : c0 + w]
            r6, r7 = ut[k + 6, c0 : c0 + w], ut[k + 7, c0 : c0 + w]
            for b in range(nb):
                a0, a1, a2, a3 = xb[b, k], xb[b, k + 1], xb[b, k + 2], xb[b, k + 3]
                a4, a5, a6, a7 = xb[b, k + 4], xb[b, k + 5], xb[b, k + 6], xb[b, k + 7]
                d = out[b, c0 : c0 + w]
                for j in range(w):
                    d[j] = (
                        d[j]
                        + r0[j] * a0
                        + r1[j] * a1
                        + r2[j] * a2
                        + r3[j] * a3
                        + r4[j] * a4
                        + r5[j] * a5
                        + r6[j] * a6
                        + r7[j] * a7
                    )
            k += 8
        while k < m:
            r0 = ut[k, c0 : c0 + w]
            for b in range(nb):
                a0 = xb[b, k]
                d = out[b, c0 : c0 + w]
                for j in range(w):
                    d[j] += r0[j] * a0
            k += 1


# The neighbourhood of a step is a run of cells seg_lo[i] .. seg_hi[i]-1 on each grid row
# i0..i1. The loops below index with unsigned integers: numba then emits no negative-index
# wraparound and LLVM vectorises the runs.


@_jit
def _coefficients(
    i0: int,
    i1: int,
    wi: int,
    dim: int,
    seg_lo: npt.NDArray[np.int64],
    seg_hi: npt.NDArray[np.int64],
    g: npt.NDArray[np.float64],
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
    # γ = a h ‖u‖ for every cell of the neighbourhood, the counts and the new norms;
    # returns how many norms must be recomputed exactly (flagged by sqnorm = -1)
    n_bad = 0
    for i in range(i0, i1 + 1):
        gdi = g[abs(i - wi)]
        base = np.uint64(i * dim)
        for c in range(np.uint64(seg_lo[i]), np.uint64(seg_hi[i])):
            h = gdi * gcol[c - base]
            rate = 1.0 / (1.0 + counts[c])
            rate = rate if rate > rate_floor else rate_floor
            counts[c] += h * count_share
            gamma = rate * h * nrm[c]
            old = sqnorm[c]
            sq = old + gamma * (2.0 * dots[c] + gamma * xx)
            ok = sq > 1e-6 * (old + gamma * gamma * xx) and sq < _RESCALE_ABOVE
            n_bad += 0 if ok else 1
            sqnorm[c] = sq if ok else -1.0
            nn = math.sqrt(sq if ok else 1.0)
            nrm[c] = nn
            inv[c] = 1.0 / nn
            coef[c] = gamma
    return n_bad


@_jit
def _add_scaled(
    ut: npt.NDArray[np.float64],
    x: npt.NDArray[np.float64],
    coef: npt.NDArray[np.float64],
    i0: int,
    i1: int,
    seg_lo: npt.NDArray[np.int64],
    seg_hi: npt.NDArray[np.int64],
) -> None:
    # u_c += γ_c x on the neighbourhood
    for k in range(ut.shape[0]):
        xk = x[k]
        row = ut[k]
        for i in range(i0, i1 + 1):
            for c in range(np.uint64(seg_lo[i]), np.uint64(seg_hi[i])):
                row[c] += coef[c] * xk


@_jit
def _correct_later_dots(
    out: npt.NDArray[np.float64],
    gram: npt.NDArray[np.float64],
    coef: npt.NDArray[np.float64],
    b: int,
    nb: int,
    i0: int,
    i1: int,
    seg_lo: npt.NDArray[np.int64],
    seg_hi: npt.NDArray[np.int64],
) -> None:
    # after u_c += γ_c x_b on the neighbourhood: out[b', c] += γ_c (x_b · x_b') for b' > b
    for later in range(b + 1, nb):
        gv = gram[b, later]
        d = out[later]
        for i in range(i0, i1 + 1):
            for c in range(np.uint64(seg_lo[i]), np.uint64(seg_hi[i])):
                d[c] += coef[c] * gv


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
def _step(
    ut: npt.NDArray[np.float64],
    sqnorm: npt.NDArray[np.float64],
    counts: npt.NDArray[np.float64],
    nrm: npt.NDArray[np.float64],
    inv: npt.NDArray[np.float64],
    coef: npt.NDArray[np.float64],
    score: npt.NDArray[np.float64],
    lanes: npt.NDArray[np.float64],
    g: npt.NDArray[np.float64],
    gcol: npt.NDArray[np.float64],
    seg_lo: npt.NDArray[np.int64],
    seg_hi: npt.NDArray[np.int64],
    xb: npt.NDArray[np.float64],
    gram: npt.NDArray[np.float64],
    block_dots: npt.NDArray[np.float64],
    b: int,
    nb: int,
    t: int,
    sigma0: float,
    log_ratio: float,
    denom: float,
    kind: int,
    dim: int,
    rate_floor: float,
    count_mode: int,
    count_share: float,
) -> None:
    # one training step: sample b of the current block, at global step t
    m, n_cells = ut.shape
    x = xb[b]
    xx = gram[b, b]
    dots = block_dots[b]
    # winner: the first cell of largest cosine u_c·x / ‖u_c‖
    for c in range(n_cells):
        score[c] = dots[c] * inv[c]
    best = _argmax(score, lanes)
    wi = best // dim
    wj = best - wi * dim

    # neighbourhood: radius, reach, profile h(d) along one axis
    sigma = sigma0 * math.exp(log_ratio * t / denom)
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
        seg_lo[i] = i * dim + max(0, wj - hw)
        seg_hi[i] = i * dim + min(dim - 1, wj + hw) + 1
    # coefficients γ = a h ‖u_c‖ and the new norms
    n_bad = _coefficients(
        i0,
        i1,
        wi,
        dim,
        seg_lo,
        seg_hi,
        g,
        gcol,
        counts,
        sqnorm,
        nrm,
        inv,
        dots,
        coef,
        xx,
        rate_floor,
        count_share,
    )
    if count_mode == COUNT_WINNER:
        counts[best] += 1.0

    # the update u_c ← u_c + γ x, and its effect on the later samples' dot products
    _add_scaled(ut, x, coef, i0, i1, seg_lo, seg_hi)
    _correct_later_dots(block_dots, gram, coef, b, nb, i0, i1, seg_lo, seg_hi)

    # rare: a norm that nearly cancelled or grew past _RESCALE_ABOVE is recomputed
    if n_bad > 0:
        for i in range(i0, i1 + 1):
            for c in range(seg_lo[i], seg_hi[i]):
                if sqnorm[c] < 0.0:
                    sq = _renormalise_column(ut, c)
                    if not sq > 0.0:  # u + γx = 0 exactly: restart the cell at x
                        for k in range(m):
                            ut[k, c] = x[k]
                        sq = _renormalise_column(ut, c)
                    sqnorm[c] = sq
                    nrm[c] = math.sqrt(sq)
                    inv[c] = 1.0 / nrm[c]
                    for later in range(b + 1, nb):
                        v = 0.0
                        for k in range(m):
                            v += ut[k, c] * xb[later, k]
                        block_dots[later, c] = v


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
        Each cell's MacQueen count n (see ``count_mode``).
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
    whose ‖u_c‖² exceeds 1e30 (or whose update nearly cancels) is rescaled exactly; the
    caller rescales all cells at the end of a pass (:func:`renormalise_all`), which also
    resets the rounding drift of the incremental norms (about 1e-13 relative).

    The dot products u_c·x of ``_BLOCK`` consecutive inputs are computed together and
    kept current through the block by the Gram correction u_c·x_b' += γ_c x_b·x_b'.
    """
    m, n_cells = ut.shape
    xb = np.empty((_BLOCK, m))
    gram = np.empty((_BLOCK, _BLOCK))
    block_dots = np.empty((_BLOCK, n_cells))
    score = np.empty(n_cells)
    nrm = np.empty(n_cells)
    inv = np.empty(n_cells)
    coef = np.empty(n_cells)
    lanes = np.empty(8)
    g = np.empty(dim)
    gcol = np.empty(dim)
    seg_lo = np.empty(dim, dtype=np.int64)
    seg_hi = np.empty(dim, dtype=np.int64)
    for c in range(n_cells):
        nrm[c] = math.sqrt(sqnorm[c])
        inv[c] = 1.0 / nrm[c]
    count_share = 1.0 if count_mode == COUNT_NEIGHBOURHOOD else 0.0
    log_ratio = math.log(sigma_final / sigma0)
    denom = float(max(total_steps - 1, 1))
    n_steps = order.shape[0]
    for s_block in range(0, n_steps, _BLOCK):
        nb = min(_BLOCK, n_steps - s_block)
        for b in range(nb):
            xb[b] = x_all[order[s_block + b]]
        for b in range(nb):
            for later in range(b, nb):
                v = 0.0
                for k in range(m):
                    v += xb[b, k] * xb[later, k]
                gram[b, later] = v
        _dots_block(ut, xb, nb, block_dots)
        for b in range(nb):
            _step(
                ut,
                sqnorm,
                counts,
                nrm,
                inv,
                coef,
                score,
                lanes,
                g,
                gcol,
                seg_lo,
                seg_hi,
                xb,
                gram,
                block_dots,
                b,
                nb,
                step0 + s_block + b,
                sigma0,
                log_ratio,
                denom,
                kind,
                dim,
                rate_floor,
                count_mode,
                count_share,
            )
