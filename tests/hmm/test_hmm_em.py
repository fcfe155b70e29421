"""Baum–Welch against hmmlearn and brute force, and its guarantees as properties."""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hmm_helpers import brute_force, hmmlearn_model, random_params, sample, sharp_problem
from introspect.errors import ConfigError, ConvergenceWarning, InputError, ModelError
from introspect.hmm import HMMParams, RowWeights, baum_welch, score
from introspect.hmm.em import BLOCK_HISTORIES, default_threads, plan_estep


def round_off(log_likelihood: float, n_steps: int) -> float:
    """Round-off of a computed log-likelihood: a few ulps per step's log term and of the total.

    EM cannot lower the likelihood; near a fixed point the computed value may still move
    by this much between iterations. Nothing more is allowed.
    """
    return 1e-12 * (abs(log_likelihood) + n_steps)


@contextmanager
def expect_max_iter() -> Iterator[None]:
    with pytest.warns(ConvergenceWarning, match="stopped at max_iter"):
        yield


def _problem(seed: int, n_states: int, n_symbols: int, n_hist: int, max_len: int = 60):
    rng = np.random.default_rng(seed)
    params = random_params(rng, n_states, n_symbols, zero_frac=0.3)
    lengths = rng.integers(1, max_len, size=n_hist)
    return params, sample(rng, params, lengths), lengths


# --------------------------------------------------------------------------- hmmlearn


HMMLEARN_CASES = [(seed, n, m) for seed in range(3) for n, m in ((2, 3), (4, 5), (7, 6))]


@pytest.mark.parametrize(("seed", "n_states", "n_symbols"), HMMLEARN_CASES)
def test_one_em_step_equals_hmmlearn(seed: int, n_states: int, n_symbols: int) -> None:
    params, X, lengths = _problem(seed, n_states, n_symbols, n_hist=6)
    reference = hmmlearn_model(params, n_iter=1)
    reference.fit(X[:, None], lengths)
    # precondition: every state had transitions out (else hmmlearn leaves a zero row)
    np.testing.assert_allclose(reference.transmat_.sum(axis=1), 1.0)
    with expect_max_iter():
        result = baum_welch(params, X, lengths, max_iter=1)
    assert result.n_iter == 1
    assert not result.converged
    np.testing.assert_allclose(result.params.transmat, reference.transmat_, rtol=0, atol=1e-8)
    np.testing.assert_allclose(
        result.params.emissionprob, reference.emissionprob_, rtol=0, atol=1e-8
    )
    np.testing.assert_array_equal(result.params.startprob, params.startprob)
    np.testing.assert_allclose(result.log_likelihoods, reference.monitor_.history, rtol=1e-10)
    # structural zeros of the initial model stay exactly zero
    assert np.all(result.params.transmat[params.transmat == 0] == 0)
    assert np.all(result.params.emissionprob[params.emissionprob == 0] == 0)


@pytest.mark.parametrize("seed", range(2))
def test_several_em_steps_equal_hmmlearn(seed: int) -> None:
    params, X, lengths = _problem(seed, 5, 6, n_hist=8)
    reference = hmmlearn_model(params, n_iter=6, tol=-np.inf)
    reference.fit(X[:, None], lengths)
    with expect_max_iter():
        result = baum_welch(params, X, lengths, max_iter=6, tol=0.0)
    np.testing.assert_allclose(result.params.transmat, reference.transmat_, rtol=0, atol=1e-8)
    np.testing.assert_allclose(
        result.params.emissionprob, reference.emissionprob_, rtol=0, atol=1e-8
    )
    np.testing.assert_allclose(result.log_likelihoods, reference.monitor_.history, rtol=1e-10)


# --------------------------------------------------------------------------- brute force


@pytest.mark.parametrize("seed", range(6))
def test_weighted_em_step_equals_brute_force(seed: int) -> None:
    """One update with label-evidence weights, from expected counts over all paths."""
    rng = np.random.default_rng(100 + seed)
    n_states, n_symbols = int(rng.integers(2, 4)), 3
    params = random_params(rng, n_states, n_symbols, zero_frac=0.2)
    lengths = rng.integers(1, 6, size=3)
    X = sample(rng, params, lengths)
    weights = np.where(rng.random((X.shape[0], n_states)) < 0.3, 0.1, 1.0)
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    trans = np.zeros((n_states, n_states))
    obs = np.zeros((n_states, n_symbols))
    log_likelihood = 0.0
    for a, b in itertools.pairwise(offsets):
        frameprob = params.emissionprob.T[X[a:b]] * weights[a:b]
        exact = brute_force(params.startprob, params.transmat, frameprob)
        log_likelihood += np.log(exact.likelihood)
        trans += exact.xi.sum(axis=0)
        for t in range(b - a):
            obs[:, X[a + t]] += exact.gamma[t]
    with expect_max_iter():
        result = baum_welch(params, X, lengths, weights=weights, max_iter=1)
    np.testing.assert_allclose(result.log_likelihoods[0], log_likelihood, rtol=1e-12)
    has_exit = trans.sum(axis=1) > 0
    expected_trans = np.where(
        has_exit[:, None], trans / np.maximum(trans.sum(axis=1, keepdims=True), 1e-300),
        params.transmat,
    )  # fmt: skip
    occupied = obs.sum(axis=1) > 0
    expected_obs = np.where(
        occupied[:, None], obs / np.maximum(obs.sum(axis=1, keepdims=True), 1e-300),
        params.emissionprob,
    )  # fmt: skip
    np.testing.assert_allclose(result.params.transmat, expected_trans, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(result.params.emissionprob, expected_obs, rtol=1e-10, atol=1e-14)


def test_hard_label_weights_forbid_states() -> None:
    """κ = 0 at a labelled step: the update gives the forbidden state nothing from it."""
    params = HMMParams(
        np.array([0.5, 0.5]), np.full((2, 2), 0.5), np.array([[0.5, 0.5], [0.5, 0.5]])
    )
    X = np.array([0, 1, 1, 0])
    weights = np.ones((4, 2))
    weights[:, 1] = [0.0, 1.0, 1.0, 0.0]  # state 1 may not explain steps 0 and 3
    weights[1:3, 0] = 0.0  # state 0 may not explain steps 1 and 2
    with expect_max_iter():
        result = baum_welch(params, X, weights=weights, max_iter=1)
    np.testing.assert_allclose(result.params.emissionprob, [[1.0, 0.0], [0.0, 1.0]], atol=1e-15)
    np.testing.assert_allclose(result.params.transmat, [[0.0, 1.0], [0.5, 0.5]], atol=1e-15)
    np.testing.assert_allclose(result.log_likelihoods[0], np.log(0.5**8))


# --------------------------------------------------------------------------- guarantees


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_states=st.integers(1, 5),
    n_symbols=st.integers(1, 5),
    n_hist=st.integers(1, 4),
    use_weights=st.booleans(),
)
def test_em_properties(
    seed: int, n_states: int, n_symbols: int, n_hist: int, use_weights: bool
) -> None:
    params, X, lengths = _problem(seed, n_states, n_symbols, n_hist, max_len=25)
    rng = np.random.default_rng(seed + 1)
    weights = rng.uniform(0.05, 1.0, (X.shape[0], n_states)) if use_weights else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)  # we only look at the path taken
        result = baum_welch(params, X, lengths, weights=weights, max_iter=15, tol=1e-9)
    lls = result.log_likelihoods
    assert lls.shape == (result.n_iter,)
    assert np.all(np.isfinite(lls))
    for before, after in itertools.pairwise(lls):
        assert after >= before - round_off(before, X.shape[0])
    final = score(result.params, X, lengths, weights).log_likelihood
    assert final >= lls[-1] - round_off(lls[-1], X.shape[0])
    new = result.params
    np.testing.assert_allclose(new.transmat.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(new.emissionprob.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(new.transmat[params.transmat == 0] == 0)
    assert np.all(new.emissionprob[params.emissionprob == 0] == 0)
    np.testing.assert_array_equal(new.startprob, params.startprob)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_states=st.integers(1, 5))
def test_all_ones_weights_equal_no_weights(seed: int, n_states: int) -> None:
    params, X, lengths = _problem(seed, n_states, 4, n_hist=3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        plain = baum_welch(params, X, lengths, max_iter=4)
        ones = baum_welch(params, X, lengths, weights=np.ones((X.shape[0], n_states)), max_iter=4)
    assert plain.params.equals(ones.params)
    np.testing.assert_array_equal(plain.log_likelihoods, ones.log_likelihoods)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_results_are_bit_identical_whatever_the_threads(seed: int) -> None:
    params, X, lengths = _problem(seed, 4, 5, n_hist=3 * BLOCK_HISTORIES + 4, max_len=40)
    assert len(plan_estep(np.concatenate([[0], np.cumsum(lengths)])).blocks) == 3
    runs = []
    for threads in (1, 2, 3, 1):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            runs.append(baum_welch(params, X, lengths, max_iter=5, n_threads=threads))
    for other in runs[1:]:
        assert other.params.equals(runs[0].params)
        np.testing.assert_array_equal(other.log_likelihoods, runs[0].log_likelihoods)


def test_sparse_estep_gives_the_dense_result_once_the_lattice_thins(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from introspect.hmm import em

    initial, X, lengths = sharp_problem(0)
    assert len(plan_estep(np.concatenate([[0], np.cumsum(lengths)])).blocks) == 2  # threads run
    sparse_calls = []
    kernel = em._kernels.estep_sparse

    def counted(*args: object) -> int:
        sparse_calls.append(1)
        return int(kernel(*args))

    monkeypatch.setattr(em._kernels, "estep_sparse", counted)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        mixed = baum_welch(initial, X, lengths, max_iter=20, tol=0.0, n_threads=1)
        assert sparse_calls  # the lattice thinned and the sparse kernel ran
        threaded = baum_welch(initial, X, lengths, max_iter=20, tol=0.0, n_threads=2)
        monkeypatch.setattr(em, "SPARSE_BELOW", 0.0)
        sparse_calls.clear()
        dense = baum_welch(initial, X, lengths, max_iter=20, tol=0.0, n_threads=1)
        assert not sparse_calls
    assert threaded.params.equals(mixed.params)
    np.testing.assert_allclose(mixed.log_likelihoods, dense.log_likelihoods, rtol=1e-12)
    np.testing.assert_allclose(mixed.params.transmat, dense.params.transmat, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(
        mixed.params.emissionprob, dense.params.emissionprob, rtol=1e-9, atol=1e-14
    )


# --------------------------------------------------------------------------- edge cases


def _one_way_params() -> HMMParams:
    """Two states, each emitting its own item; state 1 never goes back to state 0."""
    return HMMParams(
        np.array([1.0, 0.0]),
        np.array([[0.5, 0.5], [0.0, 1.0]]),
        np.array([[1.0, 0.0], [0.0, 1.0]]),
    )


def test_zero_probability_history_names_it() -> None:
    params = _one_way_params()
    X = np.array([0, 0, 1, 0, 1, 1, 0, 1, 0])  # history 2 = [0, 1, 0]: 1 cannot go back
    lengths = np.array([3, 3, 3])
    with pytest.raises(ModelError, match=r"history 2 has zero probability.*at step 2"):
        baum_welch(params, X, lengths)
    X = np.array([0, 0, 1, 1, 1, 1, 0, 1, 0])  # history 1 starts in state 1 (π = 0), 2 too
    with pytest.raises(ModelError, match=r"history 1 has zero probability.*in all: \[1, 2\]"):
        baum_welch(params, X, lengths)
    from introspect.hmm.em import expected_occupancy

    with pytest.raises(ModelError, match=r"^interpretation: history 1 has zero probability"):
        expected_occupancy(params, X, lengths, np.zeros(9, dtype=np.int64), 1)


def test_unreached_state_keeps_its_rows_and_is_reported() -> None:
    transmat = np.array([[0.6, 0.4, 0.0], [0.3, 0.7, 0.0], [0.2, 0.2, 0.6]])
    emissionprob = np.array([[0.7, 0.3], [0.2, 0.8], [0.5, 0.5]])
    params = HMMParams(np.array([0.5, 0.5, 0.0]), transmat, emissionprob)
    rng = np.random.default_rng(0)
    X = rng.integers(0, 2, 40)
    with expect_max_iter():
        result = baum_welch(params, X, np.array([20, 20]), max_iter=2)
    assert result.empty_states == (2,)
    np.testing.assert_array_equal(result.params.transmat[2], transmat[2])
    np.testing.assert_array_equal(result.params.emissionprob[2], emissionprob[2])
    assert not np.array_equal(result.params.transmat[0], transmat[0])


def test_absorbing_end_state_seen_only_last_keeps_its_row() -> None:
    """s_end emits e_end at the last step only: no transitions out, row stays [0, .., 1]."""
    transmat = np.array([[0.0, 0.9, 0.1], [0.0, 0.8, 0.2], [0.0, 0.0, 1.0]])
    emissionprob = np.array([[1.0, 0.0, 0.0], [0.0, 0.95, 0.05], [0.0, 0.0, 1.0]])
    params = HMMParams(np.array([1.0, 0.0, 0.0]), transmat, emissionprob)
    X = np.array([0, 1, 1, 2, 0, 1, 2])
    with expect_max_iter():
        result = baum_welch(params, X, np.array([4, 3]), max_iter=3)
    np.testing.assert_array_equal(result.params.transmat[2], [0.0, 0.0, 1.0])
    assert result.empty_states == ()
    assert result.params.transmat[0, 0] == 0.0
    assert result.params.transmat[1, 0] == 0.0


def test_convergence_progress_and_result() -> None:
    params, X, lengths = _problem(4, 3, 4, n_hist=5)
    seen: list[tuple[int, float]] = []
    result = baum_welch(
        params, X, lengths, max_iter=500, tol=1e-6, progress=lambda i, ll: seen.append((i, ll))
    )
    assert result.converged
    assert 2 <= result.n_iter < 500
    assert [i for i, _ in seen] == list(range(1, result.n_iter + 1))
    np.testing.assert_array_equal([ll for _, ll in seen], result.log_likelihoods)
    gains = np.diff(result.log_likelihoods) / np.abs(result.log_likelihoods[:-1])
    assert gains[-1] <= 1e-6
    assert np.all(gains[:-1] > 1e-6)
    assert not result.log_likelihoods.flags.writeable
    assert score(params, X, lengths).log_likelihood == result.log_likelihoods[0]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"max_iter": 0}, "max_iter must be an integer >= 1; got 0"),
        ({"max_iter": 2.5}, "max_iter must be an integer"),
        ({"tol": -1.0}, "tol must be a finite number >= 0; got -1.0"),
        ({"tol": float("nan")}, "tol must be a finite number"),
        ({"n_threads": 0}, "n_threads must be an integer >= 1 or None; got 0"),
    ],
)
def test_bad_settings_raise_config_error(kwargs: dict[str, float], match: str) -> None:
    params, X, lengths = _problem(0, 2, 2, n_hist=2)
    with pytest.raises(ConfigError, match=match):
        baum_welch(params, X, lengths, **kwargs)  # type: ignore[arg-type]


def test_long_history_em_step_equals_hmmlearn() -> None:
    """A 10^5-step history: no underflow, and the same update as hmmlearn."""
    rng = np.random.default_rng(11)
    params = random_params(rng, 6, 8, zero_frac=0.2)
    lengths = np.array([100_000, 7])
    X = sample(rng, params, lengths)
    with expect_max_iter():
        result = baum_welch(params, X, lengths, max_iter=1)
    assert np.isfinite(result.log_likelihoods[0])
    assert result.log_likelihoods[0] < -10_000
    reference = hmmlearn_model(params, n_iter=1)
    reference.fit(X[:, None], lengths)
    np.testing.assert_allclose(result.log_likelihoods, reference.monitor_.history, rtol=1e-10)
    np.testing.assert_allclose(result.params.transmat, reference.transmat_, rtol=0, atol=1e-8)
    np.testing.assert_allclose(
        result.params.emissionprob, reference.emissionprob_, rtol=0, atol=1e-8
    )


def test_default_threads_honour_omp_num_threads(monkeypatch: pytest.MonkeyPatch) -> None:
    """joblib workers get OMP_NUM_THREADS = their share of the CPUs; EM must not exceed it."""
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    cpus = default_threads()
    assert cpus >= 1
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert default_threads() == 1
    monkeypatch.setenv("OMP_NUM_THREADS", str(cpus + 5))
    assert default_threads() == cpus  # never more than the CPUs this process may use
    monkeypatch.setenv("OMP_NUM_THREADS", "many")
    assert default_threads() == cpus


def test_weights_of_the_wrong_shape_are_an_input_error_not_an_index_error() -> None:
    params, X, lengths = _problem(5, 3, 4, n_hist=6, max_len=9)
    expected = r"weights must have shape \(sum\(lengths\), n_states\)"
    for rows in (X.shape[0] - 1, X.shape[0] + 1):
        with pytest.raises(InputError, match=expected):
            baum_welch(params, X, lengths, weights=np.ones((rows, params.n_states)))


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize(("precision", "rtol"), [("float64", 1e-11), ("float32", 2e-5)])
def test_expected_occupancy_sums_the_smoothed_posteriors_by_code(
    seed: int, precision: str, rtol: float
) -> None:
    from introspect.hmm import posteriors
    from introspect.hmm.em import expected_occupancy

    params, X, lengths = _problem(seed, 5, 4, n_hist=2 * BLOCK_HISTORIES + 5, max_len=30)
    rng = np.random.default_rng(seed)
    codes = rng.integers(0, 3, size=X.shape[0])
    smoothed = posteriors(params, X, lengths).smoothed
    expected = np.stack([smoothed[codes == c].sum(axis=0) for c in range(3)], axis=1)
    got = expected_occupancy(params, X, lengths, codes, 3, precision=precision)
    # a float32 lattice: each γ_t within a few float32 roundings of the float64 one
    np.testing.assert_allclose(got, expected, rtol=rtol, atol=1e-13)
    if precision == "float32":
        assert not np.array_equal(got, expected_occupancy(params, X, lengths, codes, 3))


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_an_estep_without_transitions_gives_the_same_emission_counts(precision: str) -> None:
    from introspect.hmm.em import _expected_counts, _Frames
    from introspect.hmm.inference import check_histories, frames_into

    params, X, lengths = _problem(4, 6, 4, n_hist=2 * BLOCK_HISTORIES + 5, max_len=30)
    symbols, offsets = check_histories(params.n_symbols, X, lengths)
    plan = plan_estep(offsets)
    frames = _Frames(plan.rows.shape[0], params.n_states, precision)
    frames.make(lambda out: frames_into(params, symbols, None, plan.rows, out))
    full, _ = frames.counts(params, symbols[plan.rows], plan, None, None, False)
    emissions, _ = frames.counts(
        params, symbols[plan.rows], plan, None, None, False, transitions=False
    )
    assert full.trans_counts.shape == (6, 6)
    assert full.trans_counts.sum() > 0
    assert emissions.trans_counts.shape == (0, 0)
    np.testing.assert_array_equal(emissions.obs_counts, full.obs_counts)
    np.testing.assert_array_equal(emissions.log_probs, full.log_probs)
    with pytest.raises(ValueError, match="sparse"):
        _expected_counts(params, frames.used, symbols[plan.rows], plan, None, None, True,
                         transitions=False)  # fmt: skip


def test_float32_occupancy_names_an_impossible_history_and_refuses_a_bad_precision() -> None:
    from introspect.hmm.em import expected_occupancy

    params = _one_way_params()
    X = np.array([0, 0, 1, 0, 1, 1, 0, 1, 0])  # history 2 = [0, 1, 0]: 1 cannot go back
    lengths = np.array([3, 3, 3])
    codes = np.zeros(9, dtype=np.int64)
    with pytest.raises(ModelError, match=r"^interpretation: history 2 has zero probability"):
        expected_occupancy(params, X, lengths, codes, 1, precision="float32")
    with pytest.raises(ConfigError, match="unknown E-step precision 'float16'"):
        expected_occupancy(params, X, lengths, codes, 1, precision="float16")


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_weights_as_rows_of_a_table_give_the_matrix_bit_for_bit(seed: int) -> None:
    params, X, lengths = _problem(seed, 4, 5, n_hist=2 * BLOCK_HISTORIES + 3, max_len=30)
    rng = np.random.default_rng(seed)
    table = rng.random((3, 4)) * (rng.random((3, 4)) < 0.8) + 0.01
    index = rng.integers(0, 3, size=X.shape[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        dense = baum_welch(params, X, lengths, weights=table[index], max_iter=6, n_threads=2)
        rows = baum_welch(
            params, X, lengths, weights=RowWeights(table, index), max_iter=6, n_threads=2
        )
    assert rows.params.equals(dense.params)
    np.testing.assert_array_equal(rows.log_likelihoods, dense.log_likelihoods)


@pytest.mark.parametrize(
    ("table", "index", "match"),
    [
        (np.ones((2, 3)), np.zeros(9, int), r"weight table must have shape \(n_rows, 2\)"),
        (np.ones((2, 2)), np.zeros(8, int), "weight index must be 9 integers"),
        (np.ones((2, 2)), np.zeros(9), "weight index must be 9 integers"),
        (np.ones((2, 2)), np.full(9, 2), r"weight index must lie in \[0, 2\)"),
        (np.ones((2, 2)), np.full(9, -1), r"weight index must lie in \[0, 2\)"),
        (-np.ones((2, 2)), np.zeros(9, int), "weights must be finite and non-negative"),
    ],
)
def test_bad_weight_rows_are_input_errors(table: object, index: object, match: str) -> None:
    params, _, _ = _problem(0, 2, 2, n_hist=2)
    X = np.zeros(9, dtype=np.int64)
    with pytest.raises(InputError, match=match):
        baum_welch(params, X, [4, 5], weights=RowWeights(table, index))  # type: ignore[arg-type]


# --------------------------------------------------------------------------- float32 E-step


@pytest.mark.parametrize("seed", range(4))
def test_single_precision_em_equals_hmmlearn_to_float32_rounding(seed: int) -> None:
    """float32 lattices and products, float64 sums: hmmlearn's float64 EM to ~1e-6."""
    params, X, lengths = _problem(seed, 6, 5, n_hist=BLOCK_HISTORIES + 6, max_len=80)
    reference = hmmlearn_model(params, n_iter=5, tol=-np.inf)
    reference.fit(X[:, None], lengths)
    with expect_max_iter():
        result = baum_welch(params, X, lengths, max_iter=5, tol=0.0, precision="float32")
    np.testing.assert_allclose(result.params.transmat, reference.transmat_, rtol=0, atol=2e-5)
    np.testing.assert_allclose(
        result.params.emissionprob, reference.emissionprob_, rtol=0, atol=2e-5
    )
    np.testing.assert_allclose(result.log_likelihoods, reference.monitor_.history, rtol=1e-6)
    # and not equal to float64 bit for bit: the single-precision path really ran
    with expect_max_iter():
        double = baum_welch(params, X, lengths, max_iter=5, tol=0.0)
    assert not np.array_equal(result.params.transmat, double.params.transmat)


def test_single_precision_frames_far_below_float32_stay_possible() -> None:
    """Frames of 1e-60 (every step, every state) underflow float32; the rows are rescaled."""
    params, X, lengths = _problem(3, 4, 3, n_hist=5)
    n = params.n_states
    tiny = RowWeights(np.full((1, n), 1e-60), np.zeros(X.shape[0], dtype=np.int64))
    with expect_max_iter():
        single = baum_welch(params, X, lengths, weights=tiny, max_iter=3, tol=0.0,
                            precision="float32")  # fmt: skip
    with expect_max_iter():
        double = baum_welch(params, X, lengths, weights=tiny, max_iter=3, tol=0.0)
    assert np.all(np.isfinite(single.log_likelihoods))
    np.testing.assert_allclose(single.log_likelihoods, double.log_likelihoods, rtol=1e-6)
    np.testing.assert_allclose(single.params.transmat, double.params.transmat, atol=2e-5)


def test_unknown_precision_is_a_config_error() -> None:
    params, X, lengths = _problem(0, 2, 2, n_hist=2)
    with pytest.raises(ConfigError, match="unknown E-step precision 'float16'"):
        baum_welch(params, X, lengths, precision="float16")


def test_single_precision_falls_back_to_double_for_a_path_below_float32() -> None:
    """A history possible only through δ(0, 1) = 1e-50, which is 0 in float32."""
    params = HMMParams(
        np.array([1.0, 0.0]),
        np.array([[1.0 - 1e-50, 1e-50], [0.5, 0.5]]),
        np.array([[1.0, 0.0], [0.0, 1.0]]),
    )
    X, lengths = np.array([0, 1, 0, 0, 1, 1]), np.array([2, 4])
    with expect_max_iter():
        single = baum_welch(params, X, lengths, max_iter=2, tol=0.0, precision="float32")
    with expect_max_iter():
        double = baum_welch(params, X, lengths, max_iter=2, tol=0.0)
    assert single.log_likelihoods[0] == double.log_likelihoods[0]  # redone in float64
    assert single.log_likelihoods[0] < np.log(1e-49)
    np.testing.assert_allclose(single.log_likelihoods, double.log_likelihoods, rtol=1e-6)
    np.testing.assert_allclose(single.params.transmat, double.params.transmat, atol=1e-6)
