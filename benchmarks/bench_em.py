"""One Baum–Welch iteration on a paper-size problem: introspect vs hmmlearn.

The paper's data set (§4): 58 histories, about 15,000 evidence items in all; here
N = 40 states and M = 60 evidence items, a random model with some structural zeros,
and histories sampled from it (lengths 150–450). Ours runs after a JIT warm-up; both
are timed as the median of several repeats of one EM step (E-step + M-step) with π
fixed: hmmlearn ``CategoricalHMM(implementation="scaling", params="te",
init_params="", n_iter=1)``. Prints both times, the ratio and the largest difference
between the two updated models.

Run: ``python benchmarks/bench_em.py [--repeats R]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
import warnings

import numpy as np
from hmmlearn.hmm import CategoricalHMM

from introspect.errors import ConvergenceWarning
from introspect.hmm import HMMParams, baum_welch
from introspect.hmm.em import default_threads

N_HISTORIES, N_STATES, N_SYMBOLS = 58, 40, 60


def stochastic(rng: np.random.Generator, shape: tuple[int, int], zero_frac: float) -> np.ndarray:
    values = rng.random(shape)
    values[rng.random(shape) < zero_frac] = 0.0
    values[np.arange(shape[0]), rng.integers(0, shape[1], shape[0])] += 0.5  # no zero row
    return values / values.sum(axis=1, keepdims=True)


def problem(seed: int = 0) -> tuple[HMMParams, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    startprob = rng.random(N_STATES)
    params = HMMParams(
        startprob / startprob.sum(),
        stochastic(rng, (N_STATES, N_STATES), 0.2),
        stochastic(rng, (N_STATES, N_SYMBOLS), 0.2),
    )
    lengths = rng.integers(150, 451, size=N_HISTORIES)
    trans_cdf = np.cumsum(params.transmat, axis=1)
    emit_cdf = np.cumsum(params.emissionprob, axis=1)
    X = np.empty(int(lengths.sum()), dtype=np.int64)
    t = 0
    for length in lengths:
        state = int(np.searchsorted(np.cumsum(params.startprob), rng.random()))
        for _ in range(int(length)):
            X[t] = min(int(np.searchsorted(emit_cdf[state], rng.random())), N_SYMBOLS - 1)
            state = min(int(np.searchsorted(trans_cdf[state], rng.random())), N_STATES - 1)
            t += 1
    return params, X, lengths


def time_ours(params: HMMParams, X: np.ndarray, lengths: np.ndarray, threads: int, repeats: int):
    times = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)  # one iteration on purpose
        result = baum_welch(params, X, lengths, max_iter=1, n_threads=threads)  # JIT warm-up
        for _ in range(repeats):
            start = time.perf_counter()
            result = baum_welch(params, X, lengths, max_iter=1, n_threads=threads)
            times.append(time.perf_counter() - start)
    return statistics.median(times), result


def time_hmmlearn(params: HMMParams, X: np.ndarray, lengths: np.ndarray, repeats: int):
    times = []
    for _ in range(repeats + 1):
        model = CategoricalHMM(
            n_components=N_STATES,
            n_features=N_SYMBOLS,
            implementation="scaling",
            params="te",
            init_params="",
            n_iter=1,
        )
        model.startprob_ = np.array(params.startprob)
        model.transmat_ = np.array(params.transmat)
        model.emissionprob_ = np.array(params.emissionprob)
        start = time.perf_counter()
        model.fit(X[:, None], lengths)
        times.append(time.perf_counter() - start)
    return statistics.median(times[1:]), model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    params, X, lengths = problem()
    print(
        f"{N_HISTORIES} histories, {X.shape[0]} steps, N={N_STATES}, M={N_SYMBOLS}; "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; "
        f"median of {args.repeats}"
    )
    theirs, reference = time_hmmlearn(params, X, lengths, args.repeats)
    print(f"hmmlearn CategoricalHMM (scaling)   {theirs * 1e3:8.2f} ms / iteration")
    threads = sorted({1, default_threads()})
    for n in threads:
        ours, result = time_ours(params, X, lengths, n, args.repeats)
        diff = max(
            float(np.abs(result.params.transmat - reference.transmat_).max()),
            float(np.abs(result.params.emissionprob - reference.emissionprob_).max()),
        )
        ll_diff = abs(result.log_likelihoods[0] - reference.monitor_.history[0])
        print(
            f"introspect baum_welch, {n} thread(s)  {ours * 1e3:8.2f} ms / iteration   "
            f"{theirs / ours:5.1f}x faster   max |Δparams| {diff:.1e}   |Δlog L| {ll_diff:.1e}"
        )


if __name__ == "__main__":
    main()
