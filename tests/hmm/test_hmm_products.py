"""The packed single-precision step products against numpy in double precision."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from introspect._simd import vload
from introspect.hmm._products import (
    PACKED_MAX_ROWS,
    PANEL,
    no_packing,
    pack_columns,
    packed_product_into,
    step_product_into,
)


@numba.njit(cache=False)
def _packed(x, packed, out):  # type: ignore[no-untyped-def]
    packed_product_into(x, packed, out)


@numba.njit(cache=False)
def _step(x, matrix, packed, out):  # type: ignore[no-untyped-def]
    step_product_into(x, matrix, packed, out)


def _problem(seed: int, rows: int, n_inner: int, n_cols: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.random((rows, n_inner)).astype(np.float32)
    matrix = rng.random((n_inner, n_cols)).astype(np.float32)
    return x, matrix


def _assert_float32_product(got: np.ndarray, x: np.ndarray, matrix: np.ndarray) -> None:
    """Within the float32 error bound of a K-term sum: K·2⁻²⁴·Σ|x||M| per entry."""
    exact = x.astype(np.float64) @ matrix.astype(np.float64)
    bound = x.shape[1] * 2.0**-24 * (np.abs(x).astype(np.float64) @ np.abs(matrix))
    assert got.dtype == np.float32
    assert np.all(np.abs(got - exact) <= bound + 1e-30)


def test_pack_columns_lays_out_panels_of_16_columns_with_zeros_past_the_last() -> None:
    matrix = np.arange(3 * 20, dtype=np.float64).reshape(3, 20)
    packed = pack_columns(matrix)
    assert packed.shape == (2, 3, PANEL)
    assert packed.dtype == np.float32
    assert packed.flags.c_contiguous
    np.testing.assert_array_equal(packed[0], matrix[:, :16])
    np.testing.assert_array_equal(packed[1, :, :4], matrix[:, 16:])
    np.testing.assert_array_equal(packed[1, :, 4:], 0.0)


# rows: every tile (4, 3, 2, 1) and their sums; columns: one partial panel, whole panels
# only, whole panels and a partial one (257 = 16 · 16 + 1, the default grid 45's N)
@pytest.mark.parametrize("rows", [1, 2, 3, 4, 5, 6, 7, 8, 13, 21, 46, 64])
@pytest.mark.parametrize(("n_inner", "n_cols"), [(7, 7), (16, 16), (40, 40), (257, 257), (9, 33)])
def test_packed_product_equals_the_double_precision_product(
    rows: int, n_inner: int, n_cols: int
) -> None:
    x, matrix = _problem(rows * 1000 + n_inner, rows, n_inner, n_cols)
    out = np.full((rows, n_cols), np.nan, dtype=np.float32)
    _packed(x, pack_columns(matrix), out)
    _assert_float32_product(out, x, matrix)


def test_packed_product_writes_no_column_past_the_last() -> None:
    """A partial last panel's zero columns stay out of the next row of the result."""
    x, matrix = _problem(3, 5, 20, 17)
    # rows of 17: a store of 16 lanes at column 16 of the last row would reach the next
    sentinel = np.full((6, 17), -7.0, dtype=np.float32)
    _packed(x, pack_columns(matrix), sentinel[:5])
    _assert_float32_product(sentinel[:5], x, matrix)
    np.testing.assert_array_equal(sentinel[5], -7.0)


def test_packed_product_of_a_row_is_the_same_in_every_call() -> None:
    x, matrix = _problem(4, 21, 257, 257)
    packed = pack_columns(matrix)
    first = np.empty((21, 257), dtype=np.float32)
    second = np.empty_like(first)
    _packed(x, packed, first)
    _packed(x, packed, second)
    np.testing.assert_array_equal(first, second)


@pytest.mark.parametrize("rows", [PACKED_MAX_ROWS, PACKED_MAX_ROWS + 1])
def test_step_product_takes_blas_past_the_row_bound_and_for_no_packing(rows: int) -> None:
    x, matrix = _problem(6, rows, 50, 50)
    for packed in (pack_columns(matrix), no_packing(50)):
        out = np.empty((rows, 50), dtype=np.float32)
        _step(x, matrix, packed, out)
        _assert_float32_product(out, x, matrix)
    beyond = np.empty((rows, 50), dtype=np.float32)
    _step(x, matrix, pack_columns(matrix), beyond)
    by_blas = x @ matrix
    if rows > PACKED_MAX_ROWS:
        np.testing.assert_array_equal(beyond, by_blas)


def test_step_product_in_double_precision_is_blas() -> None:
    rng = np.random.default_rng(7)
    x, matrix = rng.random((5, 30)), rng.random((30, 30))
    out = np.empty((5, 30))
    _step(x, matrix, pack_columns(matrix), out)
    np.testing.assert_array_equal(out, x @ matrix)


def test_vector_loads_refuse_an_array_of_integers() -> None:
    @numba.njit(cache=False)
    def load_first(a):  # type: ignore[no-untyped-def]
        return vload(a, 0)

    with pytest.raises(numba.TypingError):
        load_first(np.zeros(8, dtype=np.int64))
