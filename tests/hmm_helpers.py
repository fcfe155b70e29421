"""Shared test helpers for the HMM tests: random models, sampled histories, brute force.

The brute-force oracle enumerates every one of the N^T state paths of a tiny problem
(dynamax's ``inference_test.py`` does the same), so it shares no code or recursion with
the kernels it checks.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from hmmlearn.hmm import CategoricalHMM

from introspect.hmm import HMMParams
from introspect.hmm.em import BLOCK_HISTORIES

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


def random_stochastic(
    rng: np.random.Generator, shape: tuple[int, int], zero_frac: float
) -> FloatArray:
    """Random rows summing to 1, with about ``zero_frac`` structural zeros (never a zero row)."""
    values = rng.random(shape) + 0.05
    mask = rng.random(shape) < zero_frac
    keep = rng.integers(0, shape[1], size=shape[0])
    mask[np.arange(shape[0]), keep] = False
    values[mask] = 0.0
    return values / values.sum(axis=1, keepdims=True)


def random_params(
    rng: np.random.Generator, n_states: int, n_symbols: int, zero_frac: float = 0.3
) -> HMMParams:
    """A random model with structural zeros in δ and θ (π dense)."""
    startprob = rng.random(n_states) + 0.05
    return HMMParams(
        startprob / startprob.sum(),
        random_stochastic(rng, (n_states, n_states), zero_frac),
        random_stochastic(rng, (n_states, n_symbols), zero_frac),
    )


def sample(rng: np.random.Generator, params: HMMParams, lengths: IntArray) -> IntArray:
    """Histories drawn from the model (so each has positive probability), concatenated."""
    # cdf[-1] is exactly 1 and u < 1, so "cdf entries <= u" never picks a zero-probability
    # entry (each index i drawn has cdf[i - 1] <= u < cdf[i]).
    start_cdf = np.cumsum(params.startprob)
    start_cdf /= start_cdf[-1]
    trans_cdf = np.cumsum(params.transmat, axis=1)
    trans_cdf /= trans_cdf[:, -1:]
    emit_cdf = np.cumsum(params.emissionprob, axis=1)
    emit_cdf /= emit_cdf[:, -1:]
    uniforms = rng.random((int(np.sum(lengths)), 2)).tolist()
    out = []
    t = 0
    for length in lengths:
        state = int(np.searchsorted(start_cdf, rng.random(), side="right"))
        for _ in range(int(length)):
            u_emit, u_next = uniforms[t]
            t += 1
            out.append(int(np.searchsorted(emit_cdf[state], u_emit, side="right")))
            state = int(np.searchsorted(trans_cdf[state], u_next, side="right"))
    return np.array(out, dtype=np.int64)


@dataclass(frozen=True)
class BruteForce:
    """Exact quantities of one sequence by enumerating all paths."""

    likelihood: float
    gamma: FloatArray  # (T, N)
    xi: FloatArray  # (T-1, N, N)
    filtered: FloatArray  # (T, N)
    best_prob: float
    best_path: tuple[int, ...]


def brute_force(startprob: FloatArray, transmat: FloatArray, frameprob: FloatArray) -> BruteForce:
    """Enumerate all N^T paths of ``P(q, e) = π(q_0) f_0(q_0) Π_t A(q_{t-1}, q_t) f_t(q_t)``."""
    n_steps, n_states = frameprob.shape
    gamma = np.zeros((n_steps, n_states))
    xi = np.zeros((max(n_steps - 1, 0), n_states, n_states))
    prefix = np.zeros((n_steps, n_states))  # Σ over paths of P(q_0..q_t, e_0..e_t), by q_t
    total = 0.0
    best_prob, best_path = -1.0, ()
    for path in itertools.product(range(n_states), repeat=n_steps):
        p = startprob[path[0]] * frameprob[0, path[0]]
        joint_prefix = [p]
        for t in range(1, n_steps):
            p *= transmat[path[t - 1], path[t]] * frameprob[t, path[t]]
            joint_prefix.append(p)
        total += p
        if p > best_prob:
            best_prob, best_path = p, path
        for t in range(n_steps):
            gamma[t, path[t]] += p
            # each prefix is counted once per completion; divide it out below
            prefix[t, path[t]] += joint_prefix[t]
        for t in range(n_steps - 1):
            xi[t, path[t], path[t + 1]] += p
    completions = np.array([n_states ** (n_steps - 1 - t) for t in range(n_steps)], dtype=float)
    prefix /= completions[:, None]
    filtered = prefix / prefix.sum(axis=1, keepdims=True)
    return BruteForce(total, gamma / total, xi / total, filtered, best_prob, best_path)


def hmmlearn_model(params: HMMParams, n_iter: int = 1, tol: float = 1e-2) -> CategoricalHMM:
    """hmmlearn's CategoricalHMM with π fixed and the given parameters set by hand.

    (hmmlearn 0.3 raises no Python warnings on these calls; it only logs, so the tests
    need no warning filter around them.)
    """
    model = CategoricalHMM(
        n_components=params.n_states,
        n_features=params.n_symbols,
        implementation="scaling",
        params="te",
        init_params="",
        n_iter=n_iter,
        tol=tol,
    )
    model.startprob_ = np.array(params.startprob)
    model.transmat_ = np.array(params.transmat)
    model.emissionprob_ = np.array(params.emissionprob)
    return model


def sharp_problem(seed: int) -> tuple[HMMParams, IntArray, IntArray]:
    """λ0 near a model whose filtered beliefs concentrate on few states, and its histories.

    EM from it soon prunes most of its lattice, so the sparse E-step takes over.
    """
    rng = np.random.default_rng(seed)
    n = 40
    transmat = 0.02 * rng.random((n, n)) * (rng.random((n, n)) < 0.2)
    transmat[np.arange(n), np.arange(n)] = 0.8
    transmat[np.arange(n), (np.arange(n) + 1) % n] = 0.2
    emissionprob = 0.9 * np.eye(n) + 0.1 * rng.random((n, n)) / n
    true = HMMParams(
        np.full(n, 1.0 / n),
        transmat / transmat.sum(axis=1, keepdims=True),
        emissionprob / emissionprob.sum(axis=1, keepdims=True),
    )
    lengths = rng.integers(40, 90, size=2 * BLOCK_HISTORIES + 8)  # two blocks
    X = sample(rng, true, lengths)
    noise = random_params(rng, n, n, zero_frac=0.0)
    initial = HMMParams(
        true.startprob,
        0.85 * true.transmat + 0.15 * noise.transmat,
        0.85 * true.emissionprob + 0.15 * noise.emissionprob,
    )
    return initial, X, lengths
