"""Step products of the single-precision E-step: our packed kernel against BLAS.

A lockstep step multiplies the rows of the running histories (1 to 46 on the default
set, 21 on average at grid 45) by the N × N transition matrix. Ours:
``introspect.hmm._products.packed_product_into`` on the matrix packed once
(``pack_columns``, not timed: once per E-step). Peer: numpy's ``np.dot`` into a
preallocated result, i.e. the BLAS numpy loads (OpenBLAS in the wheels), on one thread.
Both in float32, best of ``--repeats`` runs of ``--calls`` calls each, interleaved;
prints µs per call, Gflop/s and the ratio, and checks that both results agree within
the float32 error bound of a K-term sum.

Run: ``python benchmarks/bench_products.py [--states 173,257] [--rows 1,3,8,21,46]``
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable
from datetime import date

import numba
import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from introspect.hmm._products import pack_columns, packed_product_into


@numba.njit(cache=False)
def _ours(x: np.ndarray, packed: np.ndarray, out: np.ndarray) -> None:
    packed_product_into(x, packed, out)


def _best(fn: Callable[[], None], calls: int, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - start) / calls)
    return best


def _within_float32_bound(got: np.ndarray, x: np.ndarray, matrix: np.ndarray) -> bool:
    exact = x.astype(np.float64) @ matrix.astype(np.float64)
    bound = x.shape[1] * 2.0**-24 * (np.abs(x).astype(np.float64) @ np.abs(matrix))
    return bool(np.all(np.abs(got - exact) <= bound + 1e-30))


def _time_pair(
    x: np.ndarray, matrix: np.ndarray, packed: np.ndarray, calls: int, repeats: int
) -> tuple[float, float]:
    """Seconds per call of BLAS and of ours, best of two interleaved rounds."""
    theirs, ours = np.empty_like(x), np.empty_like(x)
    t_blas = t_ours = float("inf")
    for _ in range(2):
        t_blas = min(t_blas, _best(lambda: np.dot(x, matrix, out=theirs), calls, repeats))
        t_ours = min(t_ours, _best(lambda: _ours(x, packed, ours), calls, repeats))
    return t_blas, t_ours


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", default="173,257", help="N values, comma-separated")
    parser.add_argument("--rows", default="1,3,8,21,46", help="rows per step, comma-separated")
    parser.add_argument("--calls", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    blas = [
        f"{i.get('internal_api')} {i.get('version')} ({i.get('architecture')})"
        for i in threadpool_info()
        if i.get("user_api") == "blas"
    ]
    print(f"# bench_products  {date.today()}")
    print(
        f"# {platform.processor() or platform.machine()}, {os.cpu_count()} logical cores, "
        f"numpy {np.__version__}, numba {numba.__version__}, BLAS: {', '.join(blas)}"
    )
    head = ("N", "rows", "BLAS µs", "Gflop/s", "ours µs", "Gflop/s")
    print(" ".join(f"{h:>{w}s}" for h, w in zip(head, (5, 5, 9, 8, 9, 8), strict=True)), " ratio")
    rng = np.random.default_rng(0)
    with threadpool_limits(limits=1, user_api="blas"):
        for n in (int(v) for v in args.states.split(",")):
            matrix = rng.random((n, n), dtype=np.float32)
            packed = pack_columns(matrix)
            for rows in (int(v) for v in args.rows.split(",")):
                x = rng.random((rows, n), dtype=np.float32)
                ours = np.empty((rows, n), np.float32)
                _ours(x, packed, ours)  # compile, and check
                if not _within_float32_bound(ours, x, matrix):
                    raise SystemExit(f"packed product wrong at N={n}, rows={rows}")
                t_blas, t_ours = _time_pair(x, matrix, packed, args.calls, args.repeats)
                flops = 2.0 * rows * n * n
                print(
                    f"{n:5d} {rows:5d} {t_blas * 1e6:9.1f} {flops / t_blas / 1e9:8.0f} "
                    f"{t_ours * 1e6:9.1f} {flops / t_ours / 1e9:8.0f}  {t_blas / t_ours:5.2f}x"
                )


if __name__ == "__main__":
    main()
