"""Benchmark: training the 30×30 Kohonen map on 15,000 unit vectors of dimension 20.

Ours (numba, one thread) against MiniSom's online ``train`` with the same number of
single-sample updates (10 passes in data order), and against somoclu's batch map (C++,
OpenMP on every core) when it is installed. Also times winners and hits for all vectors
and reports the quality of each map with the same measures (mean angle to the winner,
topographic error).

    python benchmarks/bench_som.py               # full run (MiniSom takes ~20 s)
    python benchmarks/bench_som.py --quick       # MiniSom on one pass, extrapolated
    python benchmarks/bench_som.py --quality     # also the learning-rate-rule table

somoclu is not a dependency; install it by hand to include it (its build needs a C++
compiler; with a CUDA ``nvcc`` on the PATH but no cuBLAS it silently installs without
its binary, so build it with ``nvcc`` off the PATH).
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import time
from collections.abc import Callable

import numpy as np
from sklearn.metrics import adjusted_rand_score

from introspect.som import KohonenMap, quantization_error, topographic_error

N, M, K, DIM, PASSES = 15_000, 20, 12, 30, 10


def clustered(
    n: int, m: int, k: int, spread: float, seed: int, run: int = 50
) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors around k random centres, in runs of ``run`` like trajectory windows."""
    rng = np.random.default_rng(seed)
    centres = rng.standard_normal((k, m))
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)
    labels = np.repeat(rng.integers(0, k, size=n // run + 1), run)[:n]
    x = centres[labels] + spread / np.sqrt(m) * rng.standard_normal((n, m))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    return x, labels


def best_of(fn: Callable[[], object], repeat: int) -> tuple[float, float, object]:
    """Smallest wall-clock and smallest CPU time (this process) of ``repeat`` runs."""
    wall, cpu, out = np.inf, np.inf, None
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        wall = min(wall, time.perf_counter() - t)
        cpu = min(cpu, time.process_time() - c)
    return wall, cpu, out


def machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    import numba

    return (
        f"{cpu}, {os.cpu_count()} logical cores, {platform.system()} {platform.release()}, "
        f"Python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}"
    )


def quality(x: np.ndarray, w: np.ndarray) -> str:
    w = w / np.linalg.norm(w, axis=1, keepdims=True)
    return f"qe {quantization_error(x, w):5.2f}°  te {topographic_error(x, w, DIM):.3f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="MiniSom on one pass only")
    parser.add_argument("--quality", action="store_true", help="learning-rate-rule table")
    args = parser.parse_args()

    print(f"# bench_som  {datetime.date.today().isoformat()}")
    print(f"# {machine()}")
    x, labels = clustered(N, M, K, 0.35, seed=0)
    updates = PASSES * N
    print(
        f"# data: {N} unit vectors, dimension {M}, {K} clusters; map {DIM}x{DIM}, {PASSES} passes"
    )

    KohonenMap(dim=4, n_passes=1, random_state=0).fit(x[:50])  # compile / load the cache

    def ours() -> KohonenMap:
        return KohonenMap(dim=DIM, n_passes=PASSES, random_state=0).fit(x)

    w_ours, c_ours, km = best_of(ours, 3)
    assert isinstance(km, KohonenMap)
    w_win, _, _ = best_of(lambda: np.bincount(km.winners(x), minlength=DIM * DIM), 5)
    w_cls, _, _ = best_of(lambda: km.classify(x), 5)

    from minisom import MiniSom

    # same radius schedule end points as ours: σ from dim/2 down to 1
    som = MiniSom(
        DIM,
        DIM,
        M,
        sigma=DIM / 2,
        learning_rate=0.5,
        activation_distance="cosine",
        sigma_decay_function="inverse_decay_to_one",
        random_seed=0,
    )
    n_mini = N if args.quick else updates
    scale = updates / n_mini
    w_mini, c_mini, _ = best_of(lambda: som.train(x, n_mini, random_order=False), 1)
    w_mini, c_mini = w_mini * scale, c_mini * scale
    w_mhits, _, _ = best_of(lambda: som.activation_response(x), 1)
    # ours once more after MiniSom, so that both saw the same background load
    w2, c2, _ = best_of(ours, 2)
    w_ours, c_ours = min(w_ours, w2), min(c_ours, c2)

    print(
        f"ours      fit (init + {updates} updates + landscape + peaks): wall {w_ours:6.2f} s, "
        f"CPU {c_ours:6.2f} s = {c_ours / updates * 1e6:5.2f} µs/update   "
        f"{quality(x, km.weights_)}  peaks {km.peaks_.size}  "
        f"ARI {adjusted_rand_score(labels, km.classify(x)):.2f}"
    )
    print(f"ours      winners + hits of all {N} vectors: wall {w_win * 1e3:6.1f} ms")
    print(
        f"ours      classify all {N} vectors ({km.peaks_.size} evidence items): "
        f"wall {w_cls * 1e3:6.1f} ms"
    )
    note = " (extrapolated from one pass)" if args.quick else ""
    print(
        f"MiniSom   train({n_mini}, random_order=False){note}: wall {w_mini:6.2f} s, "
        f"CPU {c_mini:6.2f} s = {c_mini / updates * 1e6:5.1f} µs/update   "
        f"{quality(x, som.get_weights().reshape(-1, M))}"
    )
    print(f"MiniSom   activation_response (hits) of all {N} vectors: wall {w_mhits * 1e3:6.1f} ms")
    print(
        f"ratio     MiniSom / ours: training {w_mini / w_ours:5.1f}x wall, "
        f"{c_mini / c_ours:5.1f}x CPU; hits {w_mhits / w_win:5.1f}x wall"
    )

    try:
        import somoclu
        import somoclu.somoclu_wrap  # the compiled part; missing when the C++ build failed
    except ImportError as err:
        print(f"somoclu   not available ({err.__class__.__name__}: {err})")
    else:
        data32 = x.astype(np.float32)

        def run_somoclu() -> object:
            s = somoclu.Somoclu(DIM, DIM, initialization="random", verbose=0)
            s.train(data32, epochs=PASSES, radius0=DIM / 2, radiusN=1, scale0=0.1, scaleN=0.01)
            return s

        w_soc, c_soc, s = best_of(run_somoclu, 2)
        threads = os.environ.get("OMP_NUM_THREADS", str(os.cpu_count()))
        print(
            f"somoclu   batch train, {PASSES} epochs, {threads} OpenMP threads: wall "
            f"{w_soc:6.2f} s, CPU {c_soc:6.2f} s   "
            f"{quality(x, s.codebook.reshape(-1, M).astype(np.float64))}"  # type: ignore[attr-defined]
        )
        print(f"ratio     somoclu / ours: {w_soc / w_ours:5.1f}x wall (ours on one thread)")

    if args.quality:
        rate_rule_table()
    return 0


def rate_rule_table() -> None:
    """Quality of maps by learning-rate rule (mean over 3 seeds)."""
    print("\n# learning-rate rule: qe (°), peaks (ν = 1), ARI of classify vs the clusters")
    cases = [
        ("800 x 8, 4 tight", 800, 8, 4, 0.11, 10, 5),
        ("2000 x 10, 8", 2000, 10, 8, 0.25, 15, 10),
        ("6000 x 12, 12", 6000, 12, 12, 0.28, 25, 10),
        ("15000 x 20, 12", 15000, 20, 12, 0.35, 30, 10),
    ]
    rules = [
        ("neighbourhood", 0.0),
        ("neighbourhood", 0.001),
        ("neighbourhood", 0.01),
        ("neighbourhood", 0.05),
        ("winner", 0.0),
    ]
    print("| data (n x m, k) | map | " + " | ".join(f"{r} {f:g}" for r, f in rules) + " |")
    print("|---|---|" + "---|" * len(rules))
    for name, n, m, k, spread, dim, passes in cases:
        x, y = clustered(n, m, k, spread, seed=11, run=40)
        cells = []
        for rule, floor in rules:
            res = []
            for seed in range(3):
                km = KohonenMap(
                    dim=dim, n_passes=passes, rate_counts=rule, rate_floor=floor, random_state=seed
                ).fit(x)
                res.append(
                    (km.quantization_error_, km.peaks_.size, adjusted_rand_score(y, km.classify(x)))
                )
            q, p, a = np.mean(res, axis=0)
            cells.append(f"{q:.1f}° / {p:.0f} / {a:.2f}")
        print(f"| {name} | {dim}x{dim} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    sys.exit(main())
