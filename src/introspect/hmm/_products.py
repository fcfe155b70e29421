"""Step products of the single-precision lockstep E-step: few rows times a packed matrix.

Each step of the lockstep forward and backward passes multiplies the rows of the
histories still running (21 on average at grid 45 of the default set, 1 to 46 in all) by
the same N × N matrix, hundreds of times per E-step. BLAS copies the whole matrix into
its packed layout at every call, then multiplies; with so few rows the copy costs about
as much as the product (OpenBLAS's AVX2 kernels: 13–56 Gflop/s at N = 257, docs/hmm.md).
Here the matrix is packed once per E-step (:func:`pack_columns`) and every step runs a
register-tiled kernel on it: 80–85 Gflop/s on one core from 8 rows up, at most of the
sizes EM meets.

Layout: panel ``p`` holds columns ``16p .. 16p + 15`` of the matrix, row after row, so a
tile reads one contiguous 64-byte line per inner index (zeros past the last column). A
tile of the result (4 rows × 16 columns, eight :data:`~introspect._simd.f32x8` sums)
stays in registers over the whole inner dimension. Three rows left over take the same
tile with their last row read twice; two or one take tiles of their own, with the
inner index split into two or four interleaved sums, as they have too few sums to hide
the latency of a fused multiply-add. Every sum is a fixed
chain of fused multiply-adds, so a given row, matrix and row count always give the same
result.

numba's cache checks only the source file of each cached kernel, and kernels of other
modules inline this one: after editing it, run ``make clean-cache``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numpy as np
import numpy.typing as npt
from numba import types
from numba.extending import overload

from introspect._simd import Lanes, vadd, vbroadcast, vfma, vlane, vload, vstore, vzeros

__all__ = ["PACKED_MAX_ROWS", "PANEL", "no_packing", "pack_columns", "step_product_into"]

F32Array = npt.NDArray[np.float32]

PANEL = 16
"""Columns per panel of a packed matrix (two eight-lane registers)."""

PACKED_MAX_ROWS = 64
"""A step with more rows goes to BLAS, which is then as fast (docs/hmm.md)."""

_F = TypeVar("_F", bound=Callable[..., Any])


def _jit_inline(fn: _F) -> _F:
    # inlined into the caller's numba IR: the tiles' sums never leave registers
    return cast(_F, numba.njit(cache=True, inline="always")(fn))


def pack_columns(matrix: npt.NDArray[Any]) -> F32Array:
    """``matrix`` (K, N) as float32 panels (⌈N/16⌉, K, 16): ``[p, k, j] = matrix[k, 16p + j]``.

    Columns past N are zero.
    """
    n_inner, n_cols = matrix.shape
    n_panels = -(-n_cols // PANEL)
    padded = np.zeros((n_inner, n_panels * PANEL), dtype=np.float32)
    padded[:, :n_cols] = matrix
    return np.ascontiguousarray(padded.reshape(n_inner, n_panels, PANEL).transpose(1, 0, 2))


def no_packing(n_inner: int) -> F32Array:
    """The empty packed matrix: :func:`step_product_into` then calls BLAS."""
    return np.zeros((0, n_inner, PANEL), dtype=np.float32)


@_jit_inline
def _put(out: F32Array, r: int, col: int, width: int, low: Lanes, high: Lanes) -> None:
    # row r, columns col .. col + min(width, 16) - 1 of out ← the lanes of (low, high)
    if width >= PANEL:
        at = r * out.shape[1] + col
        vstore(out, at, low)
        vstore(out, at + 8, high)
        return
    for j in range(min(width, 8)):
        out[r, col + j] = vlane(low, j)
    for j in range(8, width):
        out[r, col + j] = vlane(high, j - 8)


@_jit_inline
def _tile4(
    x: F32Array,
    r0: int,
    rows: int,
    packed: F32Array,
    base: int,
    out: F32Array,
    col: int,
    width: int,
) -> None:
    # rows r0 .. r0 + rows - 1 (rows = 3 or 4) of out, one panel: eight sums over the
    # inner index k. Three rows take the tile with their last row read twice and its
    # fourth row's sums dropped: as fast as a tile of their own, and the same sums.
    n_inner = x.shape[1]
    s00, s01, s10, s11 = vzeros(packed), vzeros(packed), vzeros(packed), vzeros(packed)
    s20, s21, s30, s31 = vzeros(packed), vzeros(packed), vzeros(packed), vzeros(packed)
    x0 = r0 * n_inner
    x1, x2 = x0 + n_inner, x0 + 2 * n_inner
    x3 = x0 + (rows - 1) * n_inner
    for k in range(n_inner):
        at = base + k * PANEL
        low, high = vload(packed, at), vload(packed, at + 8)
        b = vbroadcast(x, x0 + k)
        s00, s01 = vfma(b, low, s00), vfma(b, high, s01)
        b = vbroadcast(x, x1 + k)
        s10, s11 = vfma(b, low, s10), vfma(b, high, s11)
        b = vbroadcast(x, x2 + k)
        s20, s21 = vfma(b, low, s20), vfma(b, high, s21)
        b = vbroadcast(x, x3 + k)
        s30, s31 = vfma(b, low, s30), vfma(b, high, s31)
    _put(out, r0, col, width, s00, s01)
    _put(out, r0 + 1, col, width, s10, s11)
    _put(out, r0 + 2, col, width, s20, s21)
    if rows == 4:
        _put(out, r0 + 3, col, width, s30, s31)


@_jit_inline
def _tile2(
    x: F32Array, r0: int, packed: F32Array, base: int, out: F32Array, col: int, width: int
) -> None:
    # rows r0, r0 + 1 of out, one panel: the even and the odd k in separate sums, added
    # at the end
    n_inner = x.shape[1]
    s00, s01, s10, s11 = vzeros(packed), vzeros(packed), vzeros(packed), vzeros(packed)
    t00, t01, t10, t11 = vzeros(packed), vzeros(packed), vzeros(packed), vzeros(packed)
    x0 = r0 * n_inner
    x1 = x0 + n_inner
    k = 0
    while k + 2 <= n_inner:
        at = base + k * PANEL
        low, high = vload(packed, at), vload(packed, at + 8)
        low2, high2 = vload(packed, at + PANEL), vload(packed, at + PANEL + 8)
        b = vbroadcast(x, x0 + k)
        s00, s01 = vfma(b, low, s00), vfma(b, high, s01)
        b = vbroadcast(x, x1 + k)
        s10, s11 = vfma(b, low, s10), vfma(b, high, s11)
        b = vbroadcast(x, x0 + k + 1)
        t00, t01 = vfma(b, low2, t00), vfma(b, high2, t01)
        b = vbroadcast(x, x1 + k + 1)
        t10, t11 = vfma(b, low2, t10), vfma(b, high2, t11)
        k += 2
    if k < n_inner:
        at = base + k * PANEL
        low, high = vload(packed, at), vload(packed, at + 8)
        b = vbroadcast(x, x0 + k)
        s00, s01 = vfma(b, low, s00), vfma(b, high, s01)
        b = vbroadcast(x, x1 + k)
        s10, s11 = vfma(b, low, s10), vfma(b, high, s11)
    _put(out, r0, col, width, vadd(s00, t00), vadd(s01, t01))
    _put(out, r0 + 1, col, width, vadd(s10, t10), vadd(s11, t11))


@_jit_inline
def _tile1(
    x: F32Array, r0: int, packed: F32Array, base: int, out: F32Array, col: int, width: int
) -> None:
    # row r0 of out, one panel: k mod 4 in four separate sums, added pairwise at the end
    n_inner = x.shape[1]
    s0, s1, t0, t1 = vzeros(packed), vzeros(packed), vzeros(packed), vzeros(packed)
    u0, u1, v0, v1 = vzeros(packed), vzeros(packed), vzeros(packed), vzeros(packed)
    x0 = r0 * n_inner
    k = 0
    while k + 4 <= n_inner:
        at = base + k * PANEL
        b = vbroadcast(x, x0 + k)
        s0, s1 = vfma(b, vload(packed, at), s0), vfma(b, vload(packed, at + 8), s1)
        b = vbroadcast(x, x0 + k + 1)
        t0, t1 = vfma(b, vload(packed, at + 16), t0), vfma(b, vload(packed, at + 24), t1)
        b = vbroadcast(x, x0 + k + 2)
        u0, u1 = vfma(b, vload(packed, at + 32), u0), vfma(b, vload(packed, at + 40), u1)
        b = vbroadcast(x, x0 + k + 3)
        v0, v1 = vfma(b, vload(packed, at + 48), v0), vfma(b, vload(packed, at + 56), v1)
        k += 4
    while k < n_inner:
        at = base + k * PANEL
        b = vbroadcast(x, x0 + k)
        s0, s1 = vfma(b, vload(packed, at), s0), vfma(b, vload(packed, at + 8), s1)
        k += 1
    low = vadd(vadd(s0, t0), vadd(u0, v0))
    high = vadd(vadd(s1, t1), vadd(u1, v1))
    _put(out, r0, col, width, low, high)


@_jit_inline
def packed_product_into(x: F32Array, packed: F32Array, out: F32Array) -> None:
    """``out ← x @ M`` for ``x`` (m, K) and ``M`` (K, N) packed as :func:`pack_columns` makes it.

    Panel by panel (the panel, 16 K floats, stays in the first-level cache), and within
    a panel four rows at a time.
    """
    m, n_inner = x.shape
    n_cols = out.shape[1]
    for p in range(packed.shape[0]):
        base = p * n_inner * PANEL
        col = p * PANEL
        width = n_cols - col
        r0 = 0
        while r0 + 4 <= m:
            _tile4(x, r0, 4, packed, base, out, col, width)
            r0 += 4
        left = m - r0
        if left == 3:
            _tile4(x, r0, 3, packed, base, out, col, width)
        elif left == 2:
            _tile2(x, r0, packed, base, out, col, width)
        elif left == 1:
            _tile1(x, r0, packed, base, out, col, width)


def step_product_into(
    x: npt.NDArray[Any], matrix: npt.NDArray[Any], packed: F32Array, out: npt.NDArray[Any]
) -> None:
    """``out ← x @ matrix``: the packed kernel for float32 steps of at most 64 rows, else BLAS.

    ``packed`` is :func:`pack_columns` of ``matrix``, or :func:`no_packing` (BLAS
    always). Compiled code only (numba); a float64 ``x`` always goes to BLAS.
    """
    raise NotImplementedError("step_product_into runs in compiled code only")


@overload(step_product_into, inline="always")
def _step_product_into(x: Any, matrix: Any, packed: Any, out: Any) -> Any:
    if x.dtype == types.float32 and out.dtype == types.float32:

        def single(x: Any, matrix: Any, packed: Any, out: Any) -> None:
            if packed.shape[0] > 0 and x.shape[0] <= PACKED_MAX_ROWS:
                packed_product_into(x, packed, out)
            else:
                np.dot(x, matrix, out)

        return single

    def blas(x: Any, matrix: Any, packed: Any, out: Any) -> None:
        np.dot(x, matrix, out)

    return blas
