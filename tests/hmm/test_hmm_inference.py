"""score, decode and posteriors over many histories, against hmmlearn; input errors."""

from __future__ import annotations

import numpy as np
import pytest

from hmm_helpers import hmmlearn_model, random_params, sample
from introspect.errors import InputError, ModelError
from introspect.hmm import HMMParams, RowWeights, decode, posteriors, score


def _path_log_prob(params: HMMParams, path: np.ndarray, X: np.ndarray) -> float:
    """log P(path, X) by direct multiplication along the path."""
    with np.errstate(divide="ignore"):
        log_prob = np.log(params.startprob[path[0]]) + np.log(params.emissionprob[path[0], X[0]])
        for t in range(1, len(X)):
            log_prob += np.log(params.transmat[path[t - 1], path[t]])
            log_prob += np.log(params.emissionprob[path[t], X[t]])
    return float(log_prob)


def _problem(seed: int, n_states: int = 5, n_symbols: int = 6):
    rng = np.random.default_rng(seed)
    params = random_params(rng, n_states, n_symbols, zero_frac=0.3)
    lengths = rng.integers(1, 80, size=7)
    return params, sample(rng, params, lengths), lengths


@pytest.mark.parametrize("seed", range(4))
def test_score_decode_posteriors_equal_hmmlearn(seed: int) -> None:
    params, X, lengths = _problem(seed)
    reference = hmmlearn_model(params)
    ref_total = reference.score(X[:, None], lengths)
    ref_viterbi, ref_path = reference.decode(X[:, None], lengths, algorithm="viterbi")
    ref_post = reference.predict_proba(X[:, None], lengths)
    per_history = [
        reference.score(X[a:b, None])
        for a, b in zip(np.r_[0, np.cumsum(lengths)[:-1]], np.cumsum(lengths), strict=True)
    ]
    total, ours = score(params, X, lengths)
    np.testing.assert_allclose(total, ref_total, rtol=1e-10)
    np.testing.assert_allclose(ours, per_history, rtol=1e-10)
    decoding = decode(params, X, lengths)
    np.testing.assert_allclose(decoding.log_prob, ref_viterbi, rtol=1e-10)
    # Sampled data with structural zeros can hold exact ties (the same factors in
    # another order), where either path is right: check both reach the maximum.
    offsets = decoding.offsets
    for k in range(len(lengths)):
        a, b = offsets[k], offsets[k + 1]
        ours_k = _path_log_prob(params, decoding.path[a:b], X[a:b])
        np.testing.assert_allclose(ours_k, decoding.log_probs[k], rtol=1e-12)
        np.testing.assert_allclose(
            ours_k, _path_log_prob(params, ref_path[a:b], X[a:b]), rtol=1e-12
        )
    post = posteriors(params, X, lengths)
    np.testing.assert_allclose(post.smoothed, ref_post, rtol=0, atol=1e-10)
    np.testing.assert_allclose(post.log_likelihoods, per_history, rtol=1e-10)
    np.testing.assert_allclose(post.filtered.sum(axis=1), 1.0, rtol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_score_is_the_forward_pass_of_posteriors_bit_for_bit(seed: int) -> None:
    """score runs posteriors' lockstep forward pass alone: the same log-likelihoods.

    hmmlearn checks the values above; this checks that a held-out score and an
    explanation's log-likelihood never disagree, with weights and an impossible history.
    """
    params, X, lengths = _problem(10 + seed, n_states=9, n_symbols=7)
    rng = np.random.default_rng(seed)
    weights = rng.uniform(0.1, 1.0, size=(X.shape[0], params.n_states))
    for w in (None, weights):
        _, per_history = score(params, X, lengths, weights=w, allow_zero=True)
        post = posteriors(params, X, lengths, weights=w, allow_zero=True)
        assert np.array_equal(per_history, post.log_likelihoods)
    impossible = weights.copy()
    # a step of the second history that no state can emit
    impossible[int(lengths[0]) + min(2, int(lengths[1]) - 1)] = 0.0
    _, per_history = score(params, X, lengths, weights=impossible, allow_zero=True)
    post = posteriors(params, X, lengths, weights=impossible, allow_zero=True)
    assert per_history[1] == -np.inf
    assert np.array_equal(per_history, post.log_likelihoods)
    with pytest.raises(ModelError, match="history 1"):
        score(params, X, lengths, weights=impossible)


@pytest.mark.parametrize("seed", range(4))
def test_viterbi_path_equals_hmmlearn_without_ties(seed: int) -> None:
    """No evidence item repeats within a history, so no two paths share their factors.

    (With repeats, swapping two states that saw the same item between the same
    neighbours gives an exact tie, which either implementation may break its own way.)
    """
    rng = np.random.default_rng(50 + seed)
    n_symbols = 120
    params = random_params(rng, 6, n_symbols, zero_frac=0.0)
    lengths = rng.integers(1, 100, size=6)
    X = np.concatenate([rng.choice(n_symbols, size=n, replace=False) for n in lengths])
    ref_log_prob, ref_path = hmmlearn_model(params).decode(X[:, None], lengths, algorithm="viterbi")
    decoding = decode(params, X, lengths)
    np.testing.assert_array_equal(decoding.path, ref_path)
    np.testing.assert_allclose(decoding.log_prob, ref_log_prob, rtol=1e-12)


def test_filtered_is_the_prefix_posterior() -> None:
    """filtered[t] equals the last smoothed row of the history cut after step t."""
    params, X, _ = _problem(9)
    X = X[:12]
    full = posteriors(params, X)
    for t in range(12):
        prefix = posteriors(params, X[: t + 1])
        np.testing.assert_allclose(full.filtered[t], prefix.smoothed[-1], rtol=1e-10, atol=1e-15)


def test_decoding_splits_per_history() -> None:
    params, X, lengths = _problem(1)
    decoding = decode(params, X, lengths)
    paths = decoding.paths()
    assert [len(p) for p in paths] == lengths.tolist()
    for k, path in enumerate(paths):
        alone = decode(params, X[decoding.offsets[k] : decoding.offsets[k + 1]])
        np.testing.assert_array_equal(path, alone.path)
        assert alone.log_prob == decoding.log_probs[k]
    assert not decoding.path.flags.writeable


def _impossible() -> tuple[HMMParams, np.ndarray, np.ndarray]:
    params = HMMParams(
        np.array([1.0, 0.0]), np.array([[0.5, 0.5], [0.0, 1.0]]), np.eye(2)
    )  # fmt: skip
    return params, np.array([0, 1, 1, 1, 0]), np.array([3, 2])


def test_zero_probability_raises_or_is_reported() -> None:
    params, X, lengths = _impossible()
    for function in (score, decode, posteriors):
        with pytest.raises(ModelError, match=r"history 1 has zero probability.*at step 0"):
            function(params, X, lengths)
    total, per_history = score(params, X, lengths, allow_zero=True)
    assert total == -np.inf
    assert np.isfinite(per_history[0])
    assert per_history[1] == -np.inf
    decoding = decode(params, X, lengths, allow_zero=True)
    assert decoding.path[3:].tolist() == [-1, -1]
    assert decoding.log_probs[1] == -np.inf
    assert decoding.path[:3].tolist() == [0, 1, 1]
    post = posteriors(params, X, lengths, allow_zero=True)
    assert not np.any(np.isnan(post.smoothed))
    assert np.all(post.smoothed[3:] == 0)


@pytest.mark.parametrize(
    ("X", "lengths", "match"),
    [
        (np.zeros((4, 1), dtype=int), None, r"X must be a 1-D array .* shape \(4, 1\)"),
        (np.array([0.0, 1.0]), None, "integer evidence-item indices; got dtype float64"),
        (np.array([0, 6, 1]), None, r"indices in \[0, 6\) .* got 6 at position 1"),
        (np.array([0, -1]), None, r"got -1 at position 1"),
        (np.array([], dtype=int), None, "X is empty"),
        (np.array([0, 1, 2]), np.array([1, 1]), "lengths must sum to len.X. = 3; they sum to 2"),
        (np.array([0, 1, 2]), np.array([3, 0]), "history 1 has 0"),
        (np.array([0, 1, 2]), np.array([1.5, 1.5]), "lengths must be a non-empty 1-D array"),
    ],
)
def test_bad_histories_raise_input_error(
    X: np.ndarray, lengths: np.ndarray | None, match: str
) -> None:
    params, _, _ = _problem(0)
    with pytest.raises(InputError, match=match):
        score(params, X, lengths)


def test_bad_weights_raise_input_error() -> None:
    params, X, lengths = _problem(0)
    with pytest.raises(InputError, match=r"weights must have shape .* = \(\d+, 5\); got \(3, 5\)"):
        score(params, X, lengths, np.ones((3, 5)))
    bad = np.ones((X.shape[0], 5))
    bad[0, 0] = -0.5
    with pytest.raises(InputError, match="finite and non-negative"):
        score(params, X, lengths, bad)


def test_posteriors_and_scores_take_weights_as_rows_of_a_table() -> None:
    params, X, lengths = _problem(0)
    rng = np.random.default_rng(4)
    table = rng.random((4, 5)) + 0.01
    index = rng.integers(0, 4, size=X.shape[0])
    dense, rows = (
        posteriors(params, X, lengths, table[index]),
        posteriors(params, X, lengths, RowWeights(table, index)),
    )
    np.testing.assert_array_equal(rows.smoothed, dense.smoothed)
    np.testing.assert_array_equal(rows.log_likelihoods, dense.log_likelihoods)
    total, _ = score(params, X, lengths, RowWeights(table, index))
    assert total == score(params, X, lengths, table[index]).log_likelihood


def test_one_blas_thread_holds_every_blas_library_to_one_thread() -> None:
    """numpy's and SciPy's BLAS (numba's matrix products use SciPy's) are both held."""
    from threadpoolctl import threadpool_info

    from introspect.hmm.inference import one_blas_thread

    with one_blas_thread():
        inside = [i for i in threadpool_info() if i["user_api"] == "blas"]
    assert any("scipy" in i["filepath"] for i in inside)
    assert all(i["num_threads"] == 1 for i in inside)
