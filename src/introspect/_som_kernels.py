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
* the dot products of ``_BLOCK`` consecutive inputs with all cells are computed together,
  as tiles of four inputs × eight cells whose sums stay in registers over every
  feature (:mod:`introspect._simd`), then corrected after each step with the Gram
  matrix of the block: ``u_c·x_b' += γ_c (x_b·x_b')`` for the later inputs b';
* the sweeps ``u_c += γ_c x_b`` of a block's steps are left pending and applied after
  the block, grid rows at a time, just before those rows' dot products with the next
  block; on rows that the block's neighbourhoods fill by more than a quarter they run
  as one sweep over whole rows joined into one run, four cells at a time with the
  block's eight rows of coefficients in registers, and the other rows' sweeps go step
  by step, four cells at a time over every feature;
* the winner search keeps its running maxima and their cells in registers;
* the rate 1 / (1 + n) needs no division once it is at its floor, and no test of the
  counts once every cell's is (the counts only grow);
* each row's run of the neighbourhood is found from the last row's, without a square
  root.

Every sum of products is written as a chain of explicit fused multiply-adds
(:func:`_fma`, or :func:`~introspect._simd.vfma` lane by lane), so its rounding is fixed
by the code and the same in every compiled copy of a kernel. The one sum the earlier
kernel left to the compiler, 2 u·x + γ x·x in the new squared norm, is rounded as that
kernel's compiled loop did (see :func:`_profile`), which keeps the maps of the earlier version.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numpy as np
import numpy.typing as npt
from numba.extending import intrinsic

from introspect._simd import (
    vadd,
    vbroadcast,
    vfma,
    vindices,
    vlane,
    vload,
    vmul,
    vselect_greater,
    vsplat,
    vstore,
    vzeros,
)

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


def _jit_inline(fn: F) -> F:
    # as _jit, and inlined into the calling kernel (numba IR): a call of a compiled
    # function increments and decrements the reference count of every array it takes
    return cast(
        F,
        numba.njit(cache=True, error_model="numpy", fastmath={"contract"}, inline="always")(fn),
    )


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
_CHUNK = 256  # cells (whole grid rows) per chunk of the block sweeps
_GROUP = 64  # cells per test whether all rates are at their floor
_DENSE_ABOVE = 4  # a row's pending sweeps run as one where they fill over 1/4 of it
_LANES = 16  # running maxima of the winner search (four registers of four)
_LANES_F64 = 4  # float64 lanes of one register (introspect._simd.f64x4)


@intrinsic
def _fma_intrinsic(typingctx: Any, a: Any, b: Any, c: Any) -> Any:
    # a * b + c rounded once (LLVM's llvm.fma): the rounding of a sum of products is then
    # fixed by the code, not by which product the compiler chooses to fuse
    f64 = numba.types.float64
    sig = f64(f64, f64, f64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        fn = builder.module.declare_intrinsic("llvm.fma", [context.get_value_type(f64)] * 3)
        return builder.call(fn, args)

    return sig, codegen


_fma = cast(Callable[[float, float, float], float], _fma_intrinsic)


@_jit_inline
def _dots_tile(
    ut: npt.NDArray[np.float64],
    xb: npt.NDArray[np.float64],
    out: npt.NDArray[np.float64],
    c: int,
) -> None:
    # out[b, c .. c+7] for the _BLOCK samples b, four samples at a time: eight sums in
    # registers over every k, s = ut[0] xb[b, 0], then s = fma(ut[k], xb[b, k], s) in
    # k order
    m, n_cells = ut.shape
    for first in range(0, _BLOCK, 4):
        r = first * m
        u, w = vload(ut, c), vload(ut, c + 4)
        x = vbroadcast(xb, r)
        s0, t0 = vmul(u, x), vmul(w, x)
        x = vbroadcast(xb, r + m)
        s1, t1 = vmul(u, x), vmul(w, x)
        x = vbroadcast(xb, r + 2 * m)
        s2, t2 = vmul(u, x), vmul(w, x)
        x = vbroadcast(xb, r + 3 * m)
        s3, t3 = vmul(u, x), vmul(w, x)
        for k in range(1, m):
            at = k * n_cells + c
            u, w = vload(ut, at), vload(ut, at + 4)
            x = vbroadcast(xb, r + k)
            s0, t0 = vfma(u, x, s0), vfma(w, x, t0)
            x = vbroadcast(xb, r + m + k)
            s1, t1 = vfma(u, x, s1), vfma(w, x, t1)
            x = vbroadcast(xb, r + 2 * m + k)
            s2, t2 = vfma(u, x, s2), vfma(w, x, t2)
            x = vbroadcast(xb, r + 3 * m + k)
            s3, t3 = vfma(u, x, s3), vfma(w, x, t3)
        at = first * n_cells + c
        vstore(out, at, s0)
        vstore(out, at + 4, t0)
        vstore(out, at + n_cells, s1)
        vstore(out, at + n_cells + 4, t1)
        vstore(out, at + 2 * n_cells, s2)
        vstore(out, at + 2 * n_cells + 4, t2)
        vstore(out, at + 3 * n_cells, s3)
        vstore(out, at + 3 * n_cells + 4, t3)


@_jit
def _dots_cells(
    ut: npt.NDArray[np.float64],
    xb: npt.NDArray[np.float64],
    out: npt.NDArray[np.float64],
    lo: int,
    hi: int,
) -> None:
    # out[b, c] = Σ_k ut[k, c] xb[b, k] for every row b of xb (_BLOCK rows; those past a
    # short block's samples hold finite values and are ignored) and lo <= c < hi,
    # summed in k order: eight cells at a time, the rest one by one in the same order
    m = ut.shape[0]
    tail = hi - (hi - lo) % (2 * _LANES_F64)
    for c in range(lo, tail, 2 * _LANES_F64):
        _dots_tile(ut, xb, out, c)
    for c in range(tail, hi):
        for b in range(_BLOCK):
            s = ut[0, c] * xb[b, 0]
            for k in range(1, m):
                s = _fma(ut[k, c], xb[b, k], s)
            out[b, c] = s


@_jit_inline
def _winner(
    block_dots: npt.NDArray[np.float64],
    b: int,
    inv: npt.NDArray[np.float64],
    best: npt.NDArray[np.float64],
    where: npt.NDArray[np.int64],
) -> int:
    # the first cell of largest score block_dots[b, c] inv[c] (a NaN score never wins),
    # as numpy.argmax finds it: the running maximum of every 16th cell and where it
    # first occurred, in four registers of scores and four of cell numbers, then the
    # sixteen lanes compared
    n = block_dots.shape[1]
    base = b * n
    top0 = vsplat(inv, -np.inf)
    top1, top2, top3 = top0, top0, top0
    at0 = vzeros(inv)
    at1, at2, at3 = at0, at0, at0
    lanes = vindices(inv)
    n_even = n - n % _LANES
    for c0 in range(0, n_even, _LANES):
        v0 = vmul(vload(block_dots, base + c0), vload(inv, c0))
        v1 = vmul(vload(block_dots, base + c0 + 4), vload(inv, c0 + 4))
        v2 = vmul(vload(block_dots, base + c0 + 8), vload(inv, c0 + 8))
        v3 = vmul(vload(block_dots, base + c0 + 12), vload(inv, c0 + 12))
        i0 = vadd(lanes, vsplat(inv, c0))
        at0 = vselect_greater(v0, top0, i0, at0)
        top0 = vselect_greater(v0, top0, v0, top0)
        at1 = vselect_greater(v1, top1, vadd(i0, vsplat(inv, 4.0)), at1)
        top1 = vselect_greater(v1, top1, v1, top1)
        at2 = vselect_greater(v2, top2, vadd(i0, vsplat(inv, 8.0)), at2)
        top2 = vselect_greater(v2, top2, v2, top2)
        at3 = vselect_greater(v3, top3, vadd(i0, vsplat(inv, 12.0)), at3)
        top3 = vselect_greater(v3, top3, v3, top3)
    for j in range(4):
        best[j], where[j] = vlane(top0, j), int(vlane(at0, j))
        best[4 + j], where[4 + j] = vlane(top1, j), int(vlane(at1, j))
        best[8 + j], where[8 + j] = vlane(top2, j), int(vlane(at2, j))
        best[12 + j], where[12 + j] = vlane(top3, j), int(vlane(at3, j))
    top = -np.inf
    win = 0
    for j in range(_LANES):
        if best[j] > top or (best[j] == top and where[j] < win):
            top = best[j]
            win = where[j]
    for c in range(n_even, n):
        v = block_dots[b, c] * inv[c]
        if v > top:
            top = v
            win = c
    if top == -np.inf:  # no score above -inf: the first -inf, else cell 0
        for c in range(n):
            if block_dots[b, c] * inv[c] == top:
                return c
        return 0
    return win


# The neighbourhood of step s of a block is a run of cells seg_lo[s, i] .. seg_hi[s, i]-1
# on each grid row rows[s, 0] <= i <= rows[s, 1]. Where a run ends at the start of the
# next row's run (whole rows), the loops below take them as one longer run. They index
# with unsigned integers: numba then emits no negative-index wraparound and LLVM
# vectorises the runs.


@_jit_inline
def _run_end(
    seg_lo: npt.NDArray[np.int64], seg_hi: npt.NDArray[np.int64], s: int, i: int, last: int
) -> int:
    # the last grid row of step s's run that starts on row i (rows up to `last`)
    while i < last and seg_lo[s, i + 1] == seg_hi[s, i]:
        i += 1
    return i


@_jit_inline
def _profile(
    b: int,
    i0: int,
    i1: int,
    wi: int,
    dim: int,
    seg_lo: npt.NDArray[np.int64],
    seg_hi: npt.NDArray[np.int64],
    g: npt.NDArray[np.float64],
    gcol: npt.NDArray[np.float64],
    h: npt.NDArray[np.float64],
    fused: npt.NDArray[np.bool_],
) -> None:
    # h(d) of every cell of step b's neighbourhood, and where 2 u·x + γ x·x is rounded
    # with γ x·x fused into the sum: as the earlier kernel's compiled loop over a row's run
    # did, on its 8-cell vector iterations (runs of 12 cells or more); 2 u·x is fused on
    # the remaining cells
    for i in range(i0, i1 + 1):
        gdi = g[abs(i - wi)]
        base = np.uint64(i * dim)
        lo = np.uint64(seg_lo[b, i])
        hi = np.uint64(seg_hi[b, i])
        n_vec = (hi - lo) // np.uint64(8) * np.uint64(8) if hi - lo >= np.uint64(12) else 0
        for c in range(lo, hi):
            h[c] = gdi * gcol[c - base]
        for c in range(lo, lo + n_vec):  # two filled runs: a compare per cell packed
            fused[c] = True  # into bytes cost more than the h loop
        for c in range(lo + n_vec, hi):
            fused[c] = False


@_jit_inline
def _new_norm(
    c: int,
    b: int,
    rate: float,
    h: npt.NDArray[np.float64],
    fused: npt.NDArray[np.bool_],
    counts: npt.NDArray[np.float64],
    sqnorm: npt.NDArray[np.float64],
    nrm: npt.NDArray[np.float64],
    inv: npt.NDArray[np.float64],
    block_dots: npt.NDArray[np.float64],
    coef: npt.NDArray[np.float64],
    xx: float,
    count_share: float,
) -> int:
    # cell c at rate a: γ = a h ‖u‖ into coef[b, c], its count and its new norm; returns
    # 1 if the norm must be recomputed exactly (then sqnorm = -1), else 0
    counts[c] += h[c] * count_share
    gamma = rate * h[c] * nrm[c]
    old = sqnorm[c]
    dot = block_dots[b, c]
    t = _fma(gamma, xx, dot + dot) if fused[c] else _fma(2.0, dot, gamma * xx)
    sq = _fma(gamma, t, old)  # ‖u + γx‖² = ‖u‖² + γ (2 u·x + γ x·x)
    ok = sq > 1e-6 * (old + gamma * gamma * xx) and sq < _RESCALE_ABOVE
    sqnorm[c] = sq if ok else -1.0
    nn = math.sqrt(sq if ok else 1.0)
    nrm[c] = nn
    inv[c] = 1.0 / nn
    coef[b, c] = gamma
    return 0 if ok else 1


@_jit_inline
def _coefficients(
    b: int,
    i0: int,
    i1: int,
    seg_lo: npt.NDArray[np.int64],
    seg_hi: npt.NDArray[np.int64],
    h: npt.NDArray[np.float64],
    fused: npt.NDArray[np.bool_],
    counts: npt.NDArray[np.float64],
    sqnorm: npt.NDArray[np.float64],
    nrm: npt.NDArray[np.float64],
    inv: npt.NDArray[np.float64],
    block_dots: npt.NDArray[np.float64],
    coef: npt.NDArray[np.float64],
    xx: float,
    rate_floor: float,
    floored_from: float,
    count_share: float,
    all_floored: bool,
) -> int:
    # γ = a h ‖u‖ (into coef[b]) for every cell of step b's neighbourhood, the counts and
    # the new norms; returns how many norms must be recomputed exactly (sqnorm = -1).
    # Cells go in groups of _GROUP; a group whose every 1 + n_c >= floored_from has the
    # rate a = rate_floor without a division, and with all_floored (every cell's is) no
    # group is tested
    n_bad = 0
    i = i0
    while i <= i1:
        j = _run_end(seg_lo, seg_hi, b, i, i1)
        run_hi = np.uint64(seg_hi[b, j])
        for lo in range(np.uint64(seg_lo[b, i]), run_hi, np.uint64(_GROUP)):
            hi = min(lo + np.uint64(_GROUP), run_hi)
            n_low = 0
            if not all_floored:
                for c in range(lo, hi):
                    n_low += 1 if 1.0 + counts[c] < floored_from else 0
            if n_low == 0:
                for c in range(lo, hi):
                    n_bad += _new_norm(
                        c, b, rate_floor, h, fused, counts, sqnorm, nrm, inv, block_dots,
                        coef, xx, count_share,
                    )  # fmt: skip
            else:
                for c in range(lo, hi):
                    rate = 1.0 / (1.0 + counts[c])
                    rate = rate if rate > rate_floor else rate_floor
                    n_bad += _new_norm(
                        c, b, rate, h, fused, counts, sqnorm, nrm, inv, block_dots, coef, xx,
                        count_share,
                    )  # fmt: skip
        i = j + 1
    return n_bad


@_jit_inline
def _correct_later_dots(
    block_dots: npt.NDArray[np.float64],
    gram: npt.NDArray[np.float64],
    coef: npt.NDArray[np.float64],
    b: int,
    nb: int,
    i0: int,
    i1: int,
    seg_lo: npt.NDArray[np.int64],
    seg_hi: npt.NDArray[np.int64],
) -> None:
    # after u_c += γ_c x_b on step b's neighbourhood: the dot products of the later
    # samples b' > b gain γ_c (x_b · x_b'), two later samples per sweep
    for later in range(b + 1, nb, 2):
        other = min(later + 1, nb - 1)  # the last of an odd count is corrected alone
        g0 = gram[b, later]
        g1 = gram[b, other]
        i = i0
        while i <= i1:
            j = _run_end(seg_lo, seg_hi, b, i, i1)
            lo = np.uint64(seg_lo[b, i])
            hi = np.uint64(seg_hi[b, j])
            if other > later:
                for c in range(lo, hi):
                    block_dots[later, c] = _fma(coef[b, c], g0, block_dots[later, c])
                    block_dots[other, c] = _fma(coef[b, c], g1, block_dots[other, c])
            else:
                for c in range(lo, hi):
                    block_dots[later, c] = _fma(coef[b, c], g0, block_dots[later, c])
            i = j + 1


@_jit_inline
def _add_step(
    ut: npt.NDArray[np.float64],
    xst: npt.NDArray[np.float64],
    coef: npt.NDArray[np.float64],
    s: int,
    lo: int,
    hi: int,
    row_lo: int,
    row_hi: int,
) -> None:
    # u_c += γ_sc x_s on the cells lo .. hi-1 of the grid row row_lo .. row_hi-1, four
    # cells at a time over every feature. The run is first widened to a multiple of four
    # cells within its row, with γ_sc = 0 on the cells added (u + 0 x = u, as in the dense
    # sweeps; no other step reads γ_sc outside step s's neighbourhood); where it cannot
    # be, its last cells go one by one
    m, n_cells = ut.shape
    pad = (lo - hi) % _LANES_F64
    if pad > 0 and hi + pad <= row_hi:
        for c in range(hi, hi + pad):
            coef[s, c] = 0.0
        hi += pad
    elif pad > 0 and lo - pad >= row_lo:
        for c in range(lo - pad, lo):
            coef[s, c] = 0.0
        lo -= pad
    tail = hi - (hi - lo) % _LANES_F64
    for c in range(lo, tail, _LANES_F64):
        g = vload(coef, s * n_cells + c)
        for k in range(m):
            at = k * n_cells + c
            vstore(ut, at, vfma(g, vbroadcast(xst, k * _BLOCK + s), vload(ut, at)))
    for c in range(tail, hi):
        for k in range(m):
            ut[k, c] = _fma(coef[s, c], xst[k, s], ut[k, c])


@_jit_inline
def _dense_tile(
    ut: npt.NDArray[np.float64],
    xst: npt.NDArray[np.float64],
    coef: npt.NDArray[np.float64],
    c: int,
) -> None:
    # ut[k, c .. c+3] += Σ_s coef[s, c ..] xst[k, s] for every feature k, the eight steps s
    # in order, each a fused multiply-add onto the running value; the eight rows of
    # coefficients stay in registers over the features
    m, n_cells = ut.shape
    g0, g1 = vload(coef, c), vload(coef, n_cells + c)
    g2, g3 = vload(coef, 2 * n_cells + c), vload(coef, 3 * n_cells + c)
    g4, g5 = vload(coef, 4 * n_cells + c), vload(coef, 5 * n_cells + c)
    g6, g7 = vload(coef, 6 * n_cells + c), vload(coef, 7 * n_cells + c)
    for k in range(m):
        at = k * n_cells + c
        x = k * _BLOCK
        u = vload(ut, at)
        u = vfma(g1, vbroadcast(xst, x + 1), vfma(g0, vbroadcast(xst, x), u))
        u = vfma(g3, vbroadcast(xst, x + 3), vfma(g2, vbroadcast(xst, x + 2), u))
        u = vfma(g5, vbroadcast(xst, x + 5), vfma(g4, vbroadcast(xst, x + 4), u))
        u = vfma(g7, vbroadcast(xst, x + 7), vfma(g6, vbroadcast(xst, x + 6), u))
        vstore(ut, at, u)


@_jit_inline
def _dense_sweep(
    ut: npt.NDArray[np.float64],
    xst: npt.NDArray[np.float64],
    coef: npt.NDArray[np.float64],
    lo: int,
    hi: int,
) -> None:
    # a block's eight pending steps on the cells lo .. hi-1: four cells at a time, the
    # rest one by one in the same order
    m = ut.shape[0]
    tail = hi - (hi - lo) % _LANES_F64
    for c in range(lo, tail, _LANES_F64):
        _dense_tile(ut, xst, coef, c)
    for c in range(tail, hi):
        for k in range(m):
            u = ut[k, c]
            for s in range(_BLOCK):
                u = _fma(coef[s, c], xst[k, s], u)
            ut[k, c] = u


@_jit
def _apply_updates(
    ut: npt.NDArray[np.float64],
    xst: npt.NDArray[np.float64],
    coef: npt.NDArray[np.float64],
    s0: int,
    s1: int,
    rows: npt.NDArray[np.int64],
    seg_lo: npt.NDArray[np.int64],
    seg_hi: npt.NDArray[np.int64],
    dim: int,
    r_lo: int,
    r_hi: int,
    span: npt.NDArray[np.int64],
) -> None:
    # u_c += γ_sc x_s (x_s = xst[:, s]) for the steps s0 <= s < s1 of a block, in step
    # order, on the cells of grid rows r_lo .. r_hi-1 that each step's neighbourhood
    # holds. On a grid row that a whole block's neighbourhoods fill by more than
    # 1/_DENSE_ABOVE, γ_sc is set to 0 on the row's other cells and the row, joined with
    # the next such rows into one run of cells, takes the eight steps in one sweep
    # (_dense_sweep; u + 0 x = u, and for u = -0 it gives +0, a sign the training never
    # makes): a row's own runs are too short to vectorise well. Other rows go step by
    # step.
    for i in range(r_lo, r_hi):
        lo = i * dim
        hi = (i + 1) * dim
        covered = 0
        for s in range(s0, s1):
            if rows[s, 0] <= i <= rows[s, 1]:
                covered += seg_hi[s, i] - seg_lo[s, i]
        dense = s1 - s0 == _BLOCK and covered * _DENSE_ABOVE > _BLOCK * dim
        span[0, i] = lo if dense else 0
        span[1, i] = hi if dense else 0
        if dense:
            for s in range(_BLOCK):
                start = end = hi  # not reached: all of the span is zeroed
                if rows[s, 0] <= i <= rows[s, 1]:
                    start, end = seg_lo[s, i], seg_hi[s, i]
                for c in range(np.uint64(lo), np.uint64(start)):
                    coef[s, c] = 0.0
                for c in range(np.uint64(end), np.uint64(hi)):
                    coef[s, c] = 0.0
    i = r_lo
    while i < r_hi:
        if span[1, i] > 0:  # a dense row: it and the dense rows after it are one run
            lo = span[0, i]
            while i + 1 < r_hi and span[1, i + 1] > 0:
                i += 1
            hi = span[1, i]
            _dense_sweep(ut, xst, coef, lo, hi)
        i += 1
    for s in range(s0, s1):
        for i in range(max(r_lo, rows[s, 0]), min(r_hi - 1, rows[s, 1]) + 1):
            if span[1, i] == 0:
                _add_step(ut, xst, coef, s, seg_lo[s, i], seg_hi[s, i], i * dim, (i + 1) * dim)


@_jit
def _refresh_block(
    ut: npt.NDArray[np.float64],
    xst: npt.NDArray[np.float64],
    coef: npt.NDArray[np.float64],
    s0: int,
    s1: int,
    rows: npt.NDArray[np.int64],
    seg_lo: npt.NDArray[np.int64],
    seg_hi: npt.NDArray[np.int64],
    dim: int,
    xb: npt.NDArray[np.float64],
    block_dots: npt.NDArray[np.float64],
    span: npt.NDArray[np.int64],
) -> None:
    # apply the previous block's pending updates (steps s0 .. s1-1, inputs xst), then
    # compute the new block's dot products; chunk by chunk, so that a chunk's cells are
    # read once from memory for both
    per_chunk = max(1, _CHUNK // dim)
    for r_lo in range(0, dim, per_chunk):
        r_hi = min(dim, r_lo + per_chunk)
        _apply_updates(ut, xst, coef, s0, s1, rows, seg_lo, seg_hi, dim, r_lo, r_hi, span)
        _dots_cells(ut, xb, block_dots, r_lo * dim, r_hi * dim)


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
def _rescue(
    ut: npt.NDArray[np.float64],
    sqnorm: npt.NDArray[np.float64],
    nrm: npt.NDArray[np.float64],
    inv: npt.NDArray[np.float64],
    coef: npt.NDArray[np.float64],
    rows: npt.NDArray[np.int64],
    seg_lo: npt.NDArray[np.int64],
    seg_hi: npt.NDArray[np.int64],
    xb: npt.NDArray[np.float64],
    xbt: npt.NDArray[np.float64],
    block_dots: npt.NDArray[np.float64],
    b: int,
    nb: int,
    pending: int,
    dim: int,
) -> None:
    # the cells of step b flagged by sqnorm = -1 (a norm that nearly cancelled or grew
    # past _RESCALE_ABOVE) get their norm recomputed exactly, from ut brought up to date
    # (the pending steps pending .. b applied), and their later dot products anew
    m = ut.shape[0]
    span = np.empty((2, dim), dtype=np.int64)
    row0 = int(np.int64(0))  # typed int64, not a literal: one compiled kernel
    _apply_updates(ut, xbt, coef, pending, b + 1, rows, seg_lo, seg_hi, dim, row0, dim, span)
    for i in range(rows[b, 0], rows[b, 1] + 1):
        for c in range(seg_lo[b, i], seg_hi[b, i]):
            if sqnorm[c] < 0.0:
                sq = _renormalise_column(ut, c)
                if not sq > 0.0:  # u + γx = 0 exactly: restart the cell at x
                    for k in range(m):
                        ut[k, c] = xb[b, k]
                    sq = _renormalise_column(ut, c)
                sqnorm[c] = sq
                nrm[c] = math.sqrt(sq)
                inv[c] = 1.0 / nrm[c]
                for later in range(b + 1, nb):
                    v = 0.0
                    for k in range(m):
                        v += ut[k, c] * xb[later, k]
                    block_dots[later, c] = v


@_jit_inline
def _step(
    ut: npt.NDArray[np.float64],
    sqnorm: npt.NDArray[np.float64],
    counts: npt.NDArray[np.float64],
    nrm: npt.NDArray[np.float64],
    inv: npt.NDArray[np.float64],
    coef: npt.NDArray[np.float64],
    lane_best: npt.NDArray[np.float64],
    lane_where: npt.NDArray[np.int64],
    g: npt.NDArray[np.float64],
    gcol: npt.NDArray[np.float64],
    h: npt.NDArray[np.float64],
    fused: npt.NDArray[np.bool_],
    rows: npt.NDArray[np.int64],
    seg_lo: npt.NDArray[np.int64],
    seg_hi: npt.NDArray[np.int64],
    xb: npt.NDArray[np.float64],
    xbt: npt.NDArray[np.float64],
    gram: npt.NDArray[np.float64],
    block_dots: npt.NDArray[np.float64],
    b: int,
    nb: int,
    pending: int,
    sigma: float,
    kind: int,
    dim: int,
    rate_floor: float,
    floored_from: float,
    count_mode: int,
    all_floored: bool,
) -> int:
    # one training step: sample b of the current block, radius sigma. Its sweep
    # u_c += γ_c x over the neighbourhood is left pending (steps `pending` .. b of the
    # block are); returns the first step of the block still pending afterwards
    count_share = 1.0 if count_mode == COUNT_NEIGHBOURHOOD else 0.0
    xx = gram[b, b]
    # winner: the first cell of largest cosine u_c·x / ‖u_c‖
    best = _winner(block_dots, b, inv, lane_best, lane_where)
    wi = best // dim
    wj = best - wi * dim

    # neighbourhood: reach, profile h(d) along one axis, the run of cells on each row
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
    rows[b, 0] = i0
    rows[b, 1] = i1
    # the half width hw of the run on the rows di above and below the winner's: the
    # largest hw <= r with hw² + di² <= reach² (0 if none). It only shrinks as di grows,
    # so each row's starts from the last row's (r at di = 0, as r <= reach)
    hw = r
    for di in range(max(wi - i0, i1 - wi) + 1):  # every row within r is reached (di ≤ r)
        di2 = di * di
        while hw > 0 and float(hw * hw + di2) > reach2:
            hw -= 1
        for i in (wi - di, wi + di):  # at di = 0 the winner's row, twice
            if i0 <= i <= i1:
                seg_lo[b, i] = i * dim + max(0, wj - hw)
                seg_hi[b, i] = i * dim + min(dim - 1, wj + hw) + 1

    # coefficients γ = a h ‖u_c‖ and the new norms
    _profile(b, i0, i1, wi, dim, seg_lo, seg_hi, g, gcol, h, fused)
    n_bad = _coefficients(
        b,
        i0,
        i1,
        seg_lo,
        seg_hi,
        h,
        fused,
        counts,
        sqnorm,
        nrm,
        inv,
        block_dots,
        coef,
        xx,
        rate_floor,
        floored_from,
        count_share,
        all_floored,
    )
    if count_mode == COUNT_WINNER:
        counts[best] += 1.0

    # the effect of u_c ← u_c + γ x on the later samples' dot products
    _correct_later_dots(block_dots, gram, coef, b, nb, i0, i1, seg_lo, seg_hi)
    if n_bad == 0:
        return pending
    _rescue(
        ut, sqnorm, nrm, inv, coef, rows, seg_lo, seg_hi, xb, xbt, block_dots, b, nb,
        pending, dim,
    )  # fmt: skip
    return b + 1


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
    The sweeps u_c += γ_c x of a block's steps are applied after the block, in step
    order, together with the next block's dot products.
    """
    m, n_cells = ut.shape
    xb = np.zeros((_BLOCK, m))  # zeros: a spare row nb of a short block stays finite
    xbt = np.empty((m, _BLOCK))  # xb transposed, for the sweeps u_c += γ_c x
    xt_prev = np.empty((m, _BLOCK))  # the previous block's xbt
    gram = np.empty((_BLOCK, _BLOCK))
    block_dots = np.empty((_BLOCK, n_cells))
    coef = np.empty((_BLOCK, n_cells))
    rows = np.zeros((_BLOCK, 2), dtype=np.int64)
    seg_lo = np.empty((_BLOCK, dim), dtype=np.int64)
    seg_hi = np.empty((_BLOCK, dim), dtype=np.int64)
    span = np.empty((2, dim), dtype=np.int64)
    nrm = np.empty(n_cells)
    inv = np.empty(n_cells)
    lane_best = np.empty(_LANES)
    lane_where = np.empty(_LANES, dtype=np.int64)
    g = np.empty(dim)
    gcol = np.empty(dim)
    h = np.empty(n_cells)
    fused = np.empty(n_cells, dtype=np.bool_)
    for c in range(n_cells):
        nrm[c] = math.sqrt(sqnorm[c])
        inv[c] = 1.0 / nrm[c]
    # 1 + n from which the rate 1 / (1 + n) is at most rate_floor (rounding is monotone)
    floored_from = 1.0 / rate_floor if rate_floor > 0.0 else np.inf
    while floored_from < np.inf and not 1.0 / floored_from <= rate_floor:
        floored_from *= 1.0 + 2.0**-50
    log_ratio = math.log(sigma_final / sigma0)
    denom = float(max(total_steps - 1, 1))
    n_steps = order.shape[0]
    # steps pending .. n_prev-1 of the previous block are not yet in ut (zero typed int64,
    # not a literal, so that the kernels taking these compile once)
    zero = int(np.int64(0))
    pending = zero
    n_prev = zero
    all_floored = False
    for s_block in range(0, n_steps, _BLOCK):
        if not all_floored:  # counts only grow: once every rate is at its floor, it stays
            # there, and the groups' tests are skipped for the rest of the pass
            all_floored = True
            for c in range(n_cells):
                if 1.0 + counts[c] < floored_from:
                    all_floored = False
                    break
        nb = min(_BLOCK, n_steps - s_block)
        for b in range(nb):
            for k in range(m):
                xb[b, k] = x_all[order[s_block + b], k]
                xbt[k, b] = xb[b, k]
        for b in range(nb):
            for later in range(b, nb):
                v = 0.0
                for k in range(m):
                    v += xb[b, k] * xb[later, k]
                gram[b, later] = v
        _refresh_block(
            ut, xt_prev, coef, pending, n_prev, rows, seg_lo, seg_hi, dim, xb, block_dots, span,
        )  # fmt: skip
        pending = zero
        for b in range(nb):
            sigma = sigma0 * math.exp(log_ratio * (step0 + s_block + b) / denom)  # σ(t)
            pending = _step(
                ut, sqnorm, counts, nrm, inv, coef, lane_best, lane_where, g, gcol, h, fused,
                rows, seg_lo, seg_hi, xb, xbt, gram, block_dots, b, nb, pending, sigma,
                kind, dim, rate_floor, floored_from, count_mode, all_floored,
            )  # fmt: skip
        n_prev = nb
        xt_prev[:, :] = xbt
    _apply_updates(
        ut, xt_prev, coef, pending, n_prev, rows, seg_lo, seg_hi, dim, zero, dim, span,
    )  # fmt: skip
