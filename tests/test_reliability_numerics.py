"""Numerical extremes of the HMM layer: a history of 10⁶ windows, EM from degenerate starts,
and states that lose all posterior mass during EM.

References are independent of the code under test: a closed form (a model whose
emission does not depend on the state has ``log P = Σ_t log θ(e_t)`` whatever its
transitions), the same history filtered in chunks with the belief carried across, and
hmmlearn's ``CategoricalHMM`` with π fixed.
"""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pytest
from hmmlearn.hmm import CategoricalHMM

from hmm_helpers import hmmlearn_model
from introspect.errors import ConvergenceWarning
from introspect.hmm import HMMParams, baum_welch, decode, score
from introspect.hmm import _kernels as k

N_LONG = 1_000_000


def _stochastic(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    values = rng.random(shape) + 0.05
    return values / values.sum(axis=1, keepdims=True)


@pytest.fixture(scope="module")
def long_history() -> tuple[HMMParams, np.ndarray]:
    """A 5-state model over 7 evidence items and a history of 10⁶ windows."""
    rng = np.random.default_rng(20)
    start = rng.random(5) + 0.1
    params = HMMParams(start / start.sum(), _stochastic(rng, (5, 5)), _stochastic(rng, (5, 7)))
    return params, rng.integers(0, 7, N_LONG)


def test_a_million_windows_filtered_in_one_piece_equal_the_chunks(
    long_history: tuple[HMMParams, np.ndarray],
) -> None:
    params, X = long_history
    frameprob = np.ascontiguousarray(params.emissionprob.T[X])
    log_prob, alpha, _ = k.forward(params.startprob, params.transmat, frameprob)
    assert np.isfinite(log_prob)
    assert log_prob < -(10**6)  # P itself is ~10^-800000: far below the smallest double
    assert np.all(np.isfinite(alpha))
    np.testing.assert_allclose(alpha.sum(axis=1), 1.0, rtol=1e-12)

    # the same history in 7 uneven chunks, the belief carried across each cut
    cuts = [0, 1, 999, 250_000, 250_001, 600_000, 999_998, N_LONG]
    total, belief = 0.0, None
    for a, b in itertools.pairwise(cuts):
        prior = params.startprob if belief is None else belief @ params.transmat
        part, part_alpha, _ = k.forward(prior, params.transmat, frameprob[a:b])
        total += part
        np.testing.assert_allclose(part_alpha, alpha[a:b], rtol=1e-9, atol=1e-12)
        belief = part_alpha[-1]
    assert total == pytest.approx(log_prob, rel=1e-9)

    # the public API agrees, and Viterbi's best path is at most the total probability
    assert score(params, X).log_likelihood == pytest.approx(log_prob, rel=1e-12)
    best = decode(params, X).log_probs[0]
    assert np.isfinite(best)
    assert best <= log_prob


def test_a_million_windows_match_the_closed_form(
    long_history: tuple[HMMParams, np.ndarray],
) -> None:
    """Equal emission rows: log P = Σ_t log θ(e_t), whatever the transitions (no scaling
    can fake this sum over 10⁶ steps)."""
    params, X = long_history
    row = params.emissionprob[2]
    same = HMMParams(params.startprob, params.transmat, np.tile(row, (5, 1)))
    expected = float(np.sum(np.log(row)[X]))
    assert score(same, X).log_likelihood == pytest.approx(expected, rel=1e-10)


def test_em_over_a_million_windows_stays_finite_and_never_loses_likelihood(
    long_history: tuple[HMMParams, np.ndarray],
) -> None:
    params, X = long_history
    with pytest.warns(ConvergenceWarning):
        result = baum_welch(params, X, [N_LONG // 2, N_LONG // 2], max_iter=3, tol=0.0)
    assert np.all(np.isfinite(result.log_likelihoods))
    assert np.all(np.diff(result.log_likelihoods) >= -1e-9 * abs(result.log_likelihoods[0]))
    assert result.log_likelihoods[0] == pytest.approx(
        score(params, X, [N_LONG // 2, N_LONG // 2]).log_likelihood, rel=1e-12
    )
    for array in (result.params.transmat, result.params.emissionprob):
        assert np.all(np.isfinite(array))


# ------------------------------------------------------------------ degenerate starts


def _hmmlearn(params: HMMParams, X: np.ndarray, lengths: list[int], n_iter: int) -> CategoricalHMM:
    """hmmlearn's CategoricalHMM from the same start, π fixed, exactly ``n_iter`` iterations."""
    reference = hmmlearn_model(params, n_iter=n_iter, tol=-np.inf)
    reference.fit(X[:, None], lengths)
    return reference


def _degenerate(name: str, rng: np.random.Generator) -> HMMParams:
    n, m = 4, 5
    start = np.full(n, 1.0 / n)
    if name == "identical states":  # every state the same: EM cannot tell them apart
        return HMMParams(start, np.full((n, n), 1.0 / n), np.full((n, m), 1.0 / m))
    if name == "no transitions":  # identity δ: a history never leaves its first state
        return HMMParams(start, np.eye(n), _stochastic(rng, (n, m)))
    if name == "near one-hot emissions":
        emission = np.full((n, m), 1e-12)
        emission[np.arange(n), np.arange(n)] = 1.0
        emission /= emission.sum(axis=1, keepdims=True)
        return HMMParams(start, _stochastic(rng, (n, n)), emission)
    if name == "all mass on one start":
        one = np.zeros(n)
        one[3] = 1.0
        return HMMParams(one, _stochastic(rng, (n, n)), _stochastic(rng, (n, m)))
    raise AssertionError(name)


@pytest.mark.parametrize(
    "name",
    ["identical states", "no transitions", "near one-hot emissions", "all mass on one start"],
)
def test_em_from_a_degenerate_start_equals_hmmlearn_and_stays_valid(name: str) -> None:
    rng = np.random.default_rng(7)
    params = _degenerate(name, rng)
    lengths = [40, 25, 60]
    X = rng.integers(0, 5, sum(lengths))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = baum_welch(params, X, lengths, max_iter=8, tol=0.0)
    assert all(issubclass(w.category, ConvergenceWarning) for w in caught)
    assert (len(caught) == 0) == result.converged
    reference = _hmmlearn(params, X, lengths, result.n_iter)
    np.testing.assert_allclose(result.log_likelihoods, reference.monitor_.history, rtol=1e-10)
    np.testing.assert_allclose(result.params.transmat, reference.transmat_, atol=1e-8)
    np.testing.assert_allclose(result.params.emissionprob, reference.emissionprob_, atol=1e-8)
    assert np.all(np.diff(result.log_likelihoods) >= -1e-9 * abs(result.log_likelihoods[0]))
    np.testing.assert_array_equal(result.params.startprob, params.startprob)  # π is kept
    np.testing.assert_array_equal(result.params.transmat[params.transmat == 0.0], 0.0)
    if name == "identical states":  # a fixed point: the states stay interchangeable
        np.testing.assert_allclose(
            result.params.emissionprob, result.params.emissionprob[0:1].repeat(4, 0)
        )


def test_a_state_that_explains_nothing_loses_its_mass_and_keeps_valid_rows() -> None:
    """State 2 is reachable, but emits only item 2, which no history holds: after the
    first E-step it has no posterior mass. EM keeps its rows, reports it, and the
    transitions into it drop to zero."""
    transmat = np.array([[0.5, 0.3, 0.2], [0.3, 0.5, 0.2], [0.4, 0.4, 0.2]])
    emission = np.array([[0.7, 0.3, 0.0], [0.2, 0.8, 0.0], [0.0, 0.0, 1.0]])
    params = HMMParams(np.array([0.5, 0.5, 0.0]), transmat, emission)
    X = np.random.default_rng(3).integers(0, 2, 200)
    with pytest.warns(ConvergenceWarning):
        result = baum_welch(params, X, [120, 80], max_iter=4, tol=0.0)
    assert result.empty_states == (2,)
    np.testing.assert_array_equal(result.params.emissionprob[2], emission[2])
    np.testing.assert_array_equal(result.params.transmat[2], transmat[2])
    np.testing.assert_array_equal(result.params.transmat[:2, 2], 0.0)
    np.testing.assert_allclose(result.params.transmat.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(np.diff(result.log_likelihoods) >= -1e-9 * abs(result.log_likelihoods[0]))
    assert np.all(np.isfinite(result.params.emissionprob))
    assert not np.array_equal(result.params.emissionprob[:2], emission[:2])  # the others learn
