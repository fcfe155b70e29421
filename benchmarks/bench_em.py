"""One Baum–Welch iteration on a paper-size problem: introspect vs hmmlearn.

The paper's data set (§4): 58 histories, about 15,000 evidence items in all; here
N = 40 states and M = 60 evidence items, a random model with some structural zeros,
and histories sampled from it (lengths 150–450). Ours runs after a JIT warm-up; both
time one EM step (E-step + M-step, π fixed), interleaved over several repeats so that
load from other processes hits both alike: hmmlearn ``CategoricalHMM(
implementation="scaling", params="te", init_params="", n_iter=1)`` against
``baum_welch(max_iter=1)`` on one thread and on all, in float64 and with the
single-precision E-step (``precision="float32"``, the model's default). Prints median
and best times, the median of the per-repeat ratios, and the largest difference between
the updated models.

Run: ``python benchmarks/bench_em.py [--repeats R] [--states N]`` (N = 40 by default; the
default navigation model has about 170).
"""

from __future__ import annotations

import argparse
import functools
import os
import platform
import statistics
import time
import warnings
from collections.abc import Callable

import numpy as np
from hmmlearn.hmm import CategoricalHMM

from introspect.errors import ConvergenceWarning
from introspect.hmm import EMResult, HMMParams, baum_welch
from introspect.hmm.em import PRECISIONS, default_threads

N_HISTORIES, N_STATES, N_SYMBOLS = 58, 40, 60  # --states changes N


def stochastic(rng: np.random.Generator, shape: tuple[int, int], zero_frac: float) -> np.ndarray:
    values = rng.random(shape)
    values[rng.random(shape) < zero_frac] = 0.0
    values[np.arange(shape[0]), rng.integers(0, shape[1], shape[0])] += 0.5  # no zero row
    return values / values.sum(axis=1, keepdims=True)


def problem(n_states: int, seed: int = 0) -> tuple[HMMParams, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    startprob = rng.random(n_states)
    params = HMMParams(
        startprob / startprob.sum(),
        stochastic(rng, (n_states, n_states), 0.2),
        stochastic(rng, (n_states, N_SYMBOLS), 0.2),
    )
    lengths = rng.integers(150, 451, size=N_HISTORIES)
    # cdfs end at exactly 1 and u < 1: "entries <= u" never picks a zero-probability entry
    start_cdf = np.cumsum(params.startprob)
    start_cdf /= start_cdf[-1]
    trans_cdf = np.cumsum(params.transmat, axis=1)
    trans_cdf /= trans_cdf[:, -1:]
    emit_cdf = np.cumsum(params.emissionprob, axis=1)
    emit_cdf /= emit_cdf[:, -1:]
    X = np.empty(int(lengths.sum()), dtype=np.int64)
    t = 0
    for length in lengths:
        state = int(np.searchsorted(start_cdf, rng.random(), side="right"))
        for _ in range(int(length)):
            X[t] = int(np.searchsorted(emit_cdf[state], rng.random(), side="right"))
            state = int(np.searchsorted(trans_cdf[state], rng.random(), side="right"))
            t += 1
    return params, X, lengths


def fit_ours(
    params: HMMParams, X: np.ndarray, lengths: np.ndarray, threads: int, precision: str
) -> EMResult:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)  # one iteration on purpose
        return baum_welch(params, X, lengths, max_iter=1, n_threads=threads, precision=precision)


def fit_hmmlearn(params: HMMParams, X: np.ndarray, lengths: np.ndarray) -> CategoricalHMM:
    model = CategoricalHMM(
        n_components=params.n_states,
        n_features=N_SYMBOLS,
        implementation="scaling",
        params="te",
        init_params="",
        n_iter=1,
    )
    model.startprob_ = np.array(params.startprob)
    model.transmat_ = np.array(params.transmat)
    model.emissionprob_ = np.array(params.emissionprob)
    return model.fit(X[:, None], lengths)


def timed(fit: Callable[[], object]) -> tuple[float, object]:
    start = time.perf_counter()
    out = fit()
    return time.perf_counter() - start, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=21)
    parser.add_argument("--states", type=int, default=N_STATES, help="N (default 40)")
    args = parser.parse_args()
    params, X, lengths = problem(args.states)
    threads = sorted({1, default_threads()})
    print(
        f"{N_HISTORIES} histories, {X.shape[0]} steps, N={args.states}, M={N_SYMBOLS}; "
        f"{platform.machine()}, {os.cpu_count()} CPUs; {args.repeats} interleaved repeats"
    )
    contenders: dict[str, Callable[[], object]] = {
        "hmmlearn CategoricalHMM (scaling)": lambda: fit_hmmlearn(params, X, lengths)
    }
    for precision in PRECISIONS:
        for n in threads:
            contenders[f"introspect {precision}, {n} thread(s)"] = functools.partial(
                fit_ours, params, X, lengths, n, precision
            )
    for fit in contenders.values():  # warm-up: JIT (cached after the first run), caches
        fit()
    times: dict[str, list[float]] = {name: [] for name in contenders}
    results: dict[str, object] = {}
    for _ in range(args.repeats):  # interleaved, so load from elsewhere hits all alike
        for name, fit in contenders.items():
            elapsed, results[name] = timed(fit)
            times[name].append(elapsed)
    reference = results.pop("hmmlearn CategoricalHMM (scaling)")
    assert isinstance(reference, CategoricalHMM)
    theirs = times["hmmlearn CategoricalHMM (scaling)"]
    print(f"{'':38s} {'median':>9s} {'min':>9s}   median ratio   max |Δparams|   |Δlog L|")
    for name, values in times.items():
        line = f"{name:38s} {statistics.median(values) * 1e3:6.2f} ms {min(values) * 1e3:6.2f} ms"
        if name in results:
            result = results[name]
            assert isinstance(result, EMResult)
            ratio = statistics.median(t / o for t, o in zip(theirs, values, strict=True))
            diff = max(
                float(np.abs(result.params.transmat - reference.transmat_).max()),
                float(np.abs(result.params.emissionprob - reference.emissionprob_).max()),
            )
            ll_diff = abs(result.log_likelihoods[0] - reference.monitor_.history[0])
            line += f"   {ratio:6.1f}x faster   {diff:13.1e}   {ll_diff:8.1e}"
        print(line)


if __name__ == "__main__":
    main()
