"""The compiled kernels against brute force, published examples and each other."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from hmm_helpers import brute_force, random_params, random_stochastic
from introspect.hmm import _kernels as k
from introspect.hmm import filter_start, filter_step
from introspect.hmm._products import no_packing, pack_columns


def _log(a: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(a)


def _tiny_problem(seed: int, n_states: int, n_steps: int, zero_frac: float = 0.3):
    """A tiny model and an arbitrary non-negative frameprob (weights included), possibly zero."""
    rng = np.random.default_rng(seed)
    params = random_params(rng, n_states, 4, zero_frac)
    frameprob = rng.random((n_steps, n_states))
    frameprob[rng.random(frameprob.shape) < zero_frac] = 0.0
    frameprob[np.arange(n_steps), rng.integers(0, n_states, n_steps)] += 0.1  # never a zero row
    return params.startprob, params.transmat, frameprob


# --------------------------------------------------------------------------- brute force

TINY = [(seed, n, t) for seed in range(4) for n in (2, 3) for t in (1, 2, 4, 6)]


@pytest.mark.parametrize(("seed", "n_states", "n_steps"), TINY)
def test_forward_backward_equal_brute_force(seed: int, n_states: int, n_steps: int) -> None:
    startprob, transmat, frameprob = _tiny_problem(seed, n_states, n_steps)
    exact = brute_force(startprob, transmat, frameprob)
    if exact.likelihood == 0.0:
        pytest.skip("impossible draw")  # covered by the zero-probability tests
    symbols = np.arange(n_steps, dtype=np.int64) % 3
    log_prob, trans, obs, gamma = k.sufficient_statistics(
        startprob, transmat, frameprob, symbols, 3
    )
    np.testing.assert_allclose(log_prob, np.log(exact.likelihood), rtol=1e-12)
    np.testing.assert_allclose(gamma, exact.gamma, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(trans, exact.xi.sum(axis=0), rtol=1e-10, atol=1e-14)
    expected_obs = np.zeros((n_states, 3))
    for t in range(n_steps):
        expected_obs[:, symbols[t]] += exact.gamma[t]
    np.testing.assert_allclose(obs, expected_obs, rtol=1e-10, atol=1e-14)
    lp2, filtered, smoothed = k.posteriors(startprob, transmat, frameprob)
    assert lp2 == log_prob
    np.testing.assert_allclose(filtered, exact.filtered, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(smoothed, exact.gamma, rtol=1e-10, atol=1e-14)
    # ξ_t itself, from the lattices: α̂_t(i) A(i, j) f_{t+1}(j) β̂_{t+1}(j)
    _, alpha, scaling = k.forward(startprob, transmat, frameprob)
    beta = k.backward(transmat, frameprob, scaling)
    for t in range(n_steps - 1):
        xi_t = alpha[t][:, None] * transmat * (frameprob[t + 1] * beta[t + 1])[None, :]
        np.testing.assert_allclose(xi_t, exact.xi[t], rtol=1e-10, atol=1e-14)
    # the seed's eq. 3 remark: α̂_t β̂_t = c_t γ_t
    np.testing.assert_allclose(alpha * beta, scaling[:, None] * exact.gamma, rtol=1e-10, atol=1e-14)


@pytest.mark.parametrize(("seed", "n_states", "n_steps"), TINY)
def test_viterbi_equals_brute_force(seed: int, n_states: int, n_steps: int) -> None:
    startprob, transmat, frameprob = _tiny_problem(seed, n_states, n_steps)
    exact = brute_force(startprob, transmat, frameprob)
    log_prob, path = k.viterbi(_log(startprob), _log(transmat), _log(frameprob))
    if exact.best_prob == 0.0:
        assert log_prob == -np.inf
        return
    np.testing.assert_allclose(log_prob, np.log(exact.best_prob), rtol=1e-12)
    assert tuple(path) == exact.best_path


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("n_states", [9, 16, 37])
def test_viterbi_breaks_ties_to_the_lowest_state_as_numpy_argmax(seed: int, n_states: int) -> None:
    """Log-probabilities on a coarse grid tie often; the kernel must pick what argmax picks.

    9 states: the plain loop only; 16 and 37: the 16-state register tiles, and the
    5 states after two of them.
    """
    rng = np.random.default_rng(seed)
    n_steps = 30
    log_start = -rng.integers(0, 3, n_states).astype(float)
    log_trans = -rng.integers(0, 3, (n_states, n_states)).astype(float)
    log_trans[rng.random(log_trans.shape) < 0.2] = -np.inf
    log_frame = -rng.integers(0, 2, (n_steps, n_states)).astype(float)
    delta, back = log_start + log_frame[0], []
    for t in range(1, n_steps):  # the recursion written with numpy's argmax
        scores = delta[:, None] + log_trans
        back.append(np.argmax(scores, axis=0))
        delta = scores[back[-1], np.arange(n_states)] + log_frame[t]
    path = [int(np.argmax(delta))]
    for pointers in reversed(back):
        path.append(int(pointers[path[-1]]))
    log_prob, got = k.viterbi(log_start, log_trans, log_frame)
    assert log_prob == delta.max()
    assert got.tolist() == path[::-1]


def test_impossible_sequence_gives_minus_inf_not_nan() -> None:
    startprob = np.array([1.0, 0.0])
    transmat = np.array([[1.0, 0.0], [0.0, 1.0]])
    frameprob = np.array([[0.5, 0.5], [0.0, 1.0], [0.5, 0.5]])  # state 0 cannot see step 1
    log_prob, alpha, scaling = k.forward(startprob, transmat, frameprob)
    assert log_prob == -np.inf
    assert not np.any(np.isnan(alpha))
    assert np.all(alpha[1:] == 0.0)
    assert np.isinf(scaling[1])
    lp, trans, obs, gamma = k.sufficient_statistics(
        startprob, transmat, frameprob, np.zeros(3, dtype=np.int64), 1
    )
    assert lp == -np.inf
    assert not np.any(trans)
    assert not np.any(obs)
    assert not np.any(gamma)
    assert k.viterbi(_log(startprob), _log(transmat), _log(frameprob))[0] == -np.inf


# --------------------------------------------------------------------------- published examples


def test_viterbi_wikipedia_healthy_fever() -> None:
    # Wikipedia, "Viterbi algorithm", example: states Healthy, Fever; observations
    # normal, cold, dizzy. "The most likely sequence ... is Healthy, Healthy, Fever"
    # with probability 0.01512 (= 0.6·0.5 · 0.7·0.4 · 0.3·0.6).
    startprob = np.array([0.6, 0.4])
    transmat = np.array([[0.7, 0.3], [0.4, 0.6]])
    emissionprob = np.array([[0.5, 0.4, 0.1], [0.1, 0.3, 0.6]])
    observations = np.array([0, 1, 2])
    log_prob, path = k.viterbi(
        np.log(startprob), np.log(transmat), np.log(emissionprob.T[observations])
    )
    assert np.exp(log_prob) == pytest.approx(0.01512, rel=1e-12)
    assert path.tolist() == [0, 0, 1]


def test_viterbi_hmmlearn_rainy_sunny() -> None:
    # hmmlearn tests/test_categorical_hmm.py, TestCategoricalAgainstWikipedia (from
    # Wikipedia "Viterbi algorithm"): observations walk, shop, clean "were most likely
    # generated by states ['Sunny', 'Rainy', 'Rainy'], with probability 0.01344."
    startprob = np.array([0.6, 0.4])  # Rainy, Sunny
    transmat = np.array([[0.7, 0.3], [0.4, 0.6]])
    emissionprob = np.array([[0.1, 0.4, 0.5], [0.6, 0.3, 0.1]])  # walk, shop, clean
    observations = np.array([0, 1, 2])
    log_prob, path = k.viterbi(
        np.log(startprob), np.log(transmat), np.log(emissionprob.T[observations])
    )
    assert np.exp(log_prob) == pytest.approx(0.01344, rel=1e-12)
    assert path.tolist() == [1, 0, 0]


# --------------------------------------------------------------------------- filter step


@pytest.mark.parametrize("seed", range(3))
def test_forward_is_filter_start_then_filter_steps(seed: int) -> None:
    rng = np.random.default_rng(seed)
    params = random_params(rng, 6, 5)
    frameprob = rng.random((50, 6))
    log_prob, alpha, scaling = k.forward(params.startprob, params.transmat, frameprob)
    belief, total = filter_start(params.startprob, frameprob[0])
    np.testing.assert_array_equal(belief, alpha[0])
    for t in range(1, 50):
        belief, log_norm = filter_step(belief, params.transmat, frameprob[t])
        np.testing.assert_allclose(belief, alpha[t], rtol=1e-12, atol=0)
        np.testing.assert_allclose(log_norm, -np.log(scaling[t]), rtol=1e-12)
        total += log_norm
    np.testing.assert_allclose(total, log_prob, rtol=1e-12)


def test_filter_step_many_robots_equals_one_at_a_time() -> None:
    rng = np.random.default_rng(7)
    n_runs, n_states = 5, 6
    transmat = random_stochastic(rng, (n_states, n_states), 0.3)
    belief = rng.random((n_runs, n_states))
    belief /= belief.sum(axis=1, keepdims=True)
    frame = rng.random((n_runs, n_states))
    frame[2] = 0.0  # robot 2 sees something impossible
    new, log_norm = filter_step(belief, transmat, frame)
    assert new.shape == (n_runs, n_states)
    assert log_norm.shape == (n_runs,)
    for r in range(n_runs):
        one, one_norm = filter_step(belief[r], transmat, frame[r])
        np.testing.assert_array_equal(new[r], one)
        assert log_norm[r] == one_norm
    assert log_norm[2] == -np.inf
    assert np.all(new[2] == 0.0)
    expected = belief[0] @ transmat * frame[0]
    np.testing.assert_allclose(new[0], expected / expected.sum(), rtol=1e-13)
    np.testing.assert_allclose(log_norm[0], np.log(expected.sum()), rtol=1e-13)
    starts, start_norms = filter_start(belief[0], frame)
    for r in range(n_runs):
        one, one_norm = filter_start(belief[0], frame[r])
        np.testing.assert_array_equal(starts[r], one)
        assert start_norms[r] == one_norm


# --------------------------------------------------------------------------- long histories


def test_long_history_does_not_underflow() -> None:
    rng = np.random.default_rng(3)
    n_steps = 100_000
    params = random_params(rng, 5, 7)
    symbols = rng.integers(0, 7, n_steps)
    frameprob = np.ascontiguousarray(params.emissionprob.T[symbols])
    frameprob += 1e-3  # every step possible; per-step probability ~ 1/7 ⇒ P ~ 1e-84000
    log_prob, alpha, scaling = k.forward(params.startprob, params.transmat, frameprob)
    assert np.isfinite(log_prob)
    assert log_prob < -50_000
    np.testing.assert_allclose(log_prob, np.log(1.0 / scaling).sum(), rtol=1e-12)
    np.testing.assert_allclose(alpha.sum(axis=1), 1.0, rtol=1e-12)
    _, _, smoothed = k.posteriors(params.startprob, params.transmat, frameprob)
    assert np.all(np.isfinite(smoothed))
    np.testing.assert_allclose(smoothed.sum(axis=1), 1.0, rtol=1e-10)
    vit, _ = k.viterbi(_log(params.startprob), _log(params.transmat), _log(frameprob))
    assert np.isfinite(vit)
    assert vit <= log_prob


def _log_space_posteriors(
    startprob: np.ndarray, transmat: np.ndarray, frameprob: np.ndarray
) -> tuple[float, np.ndarray]:
    """Log-space forward-backward (logsumexp), an independent reference with no scaling."""
    from scipy.special import logsumexp

    with np.errstate(divide="ignore"):
        la, lt, lf = np.log(startprob), np.log(transmat), np.log(frameprob)
    n_steps, n_states = frameprob.shape
    fwd = np.empty((n_steps, n_states))
    bwd = np.zeros((n_steps, n_states))
    fwd[0] = la + lf[0]
    for t in range(1, n_steps):
        fwd[t] = logsumexp(fwd[t - 1][:, None] + lt, axis=0) + lf[t]
    for t in range(n_steps - 2, -1, -1):
        bwd[t] = logsumexp(lt + (lf[t + 1] + bwd[t + 1])[None, :], axis=1)
    log_prob = float(logsumexp(fwd[-1]))
    return log_prob, np.exp(fwd + bwd - log_prob)


def test_underflow_guard_flushes_implausible_states_without_changing_results() -> None:
    # State 2 explains the evidence 1e-200 times worse than the others: its belief would
    # sink into the subnormal range within a few steps, and the kernels flush it to 0.
    rng = np.random.default_rng(11)
    params = random_params(rng, 4, 3)
    frameprob = rng.random((400, 4)) + 0.1
    frameprob[:, 2] *= 1e-200
    log_prob, filtered, smoothed = k.posteriors(params.startprob, params.transmat, frameprob)
    reference_lp, reference_smoothed = _log_space_posteriors(
        params.startprob, params.transmat, frameprob
    )
    for lattice in (filtered, smoothed):
        assert not np.any((lattice > 0.0) & (lattice < k.UNDERFLOW_GUARD))
    assert np.all(filtered[1:, 2] == 0.0)  # the guard did act
    np.testing.assert_allclose(log_prob, reference_lp, rtol=1e-12)
    np.testing.assert_allclose(smoothed, reference_smoothed, atol=1e-12)
    lp_stats, trans_counts, _, gamma = k.sufficient_statistics(
        params.startprob, params.transmat, frameprob, rng.integers(0, 3, 400), 3
    )
    assert lp_stats == log_prob
    np.testing.assert_allclose(gamma, reference_smoothed, atol=1e-12)
    assert np.all(np.isfinite(trans_counts))
    np.testing.assert_allclose(trans_counts.sum(), 399.0, rtol=1e-12)


# --------------------------------------------------------------------------- properties


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_states=st.integers(1, 5),
    n_steps=st.integers(1, 30),
)
def test_posteriors_sum_to_one(seed: int, n_states: int, n_steps: int) -> None:
    rng = np.random.default_rng(seed)
    params = random_params(rng, n_states, 3)
    frameprob = rng.random((n_steps, n_states)) + 1e-3
    log_prob, filtered, smoothed = k.posteriors(params.startprob, params.transmat, frameprob)
    assert np.isfinite(log_prob)
    np.testing.assert_allclose(filtered.sum(axis=1), 1.0, rtol=1e-12)
    np.testing.assert_allclose(smoothed.sum(axis=1), 1.0, rtol=1e-10)
    assert np.all(filtered >= 0)
    assert np.all(smoothed >= 0)


def test_block_bounds_split_by_length_not_threads() -> None:
    equal = np.arange(0, 34, 3, dtype=np.int64)  # 11 histories of 3 steps
    assert k.block_bounds(equal, 11).tolist() == list(range(12))
    assert k.block_bounds(equal, 100).tolist() == list(range(12))
    assert k.block_bounds(equal, 1).tolist() == [0, 11]
    lengths = [5, 1, 1, 30, 2, 2, 2, 40]
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    bounds = k.block_bounds(offsets, 4)
    assert bounds[0] == 0
    assert bounds[-1] == 8
    assert np.all(np.diff(bounds) > 0)
    assert len(bounds) - 1 <= 4
    steps = np.diff(offsets[bounds])
    assert steps.max() <= 83 / 4 + 40  # a block is at most its share plus one history
    assert k.block_bounds(offsets[:2], 16).tolist() == [0, 1]


# --------------------------------------------------------------------------- lockstep E-step


@settings(max_examples=40, deadline=None)
@given(lengths=st.lists(st.integers(1, 12), min_size=1, max_size=9), data=st.data())
def test_lockstep_layout_visits_every_step_of_running_histories_in_order(
    lengths: list[int], data: st.DataObject
) -> None:
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    first = data.draw(st.integers(0, len(lengths) - 1))
    stop = data.draw(st.integers(first + 1, len(lengths)))
    rows, active, history = k.lockstep_layout(offsets, first, stop)
    ranked = sorted(range(first, stop), key=lambda h: -lengths[h])  # stable: ties in order
    expected_rows, expected_history, expected_active = [], [], []
    for t in range(max(lengths[first:stop])):
        running = [h for h in ranked if lengths[h] > t]
        expected_active.append(len(running))
        expected_rows += [int(offsets[h]) + t for h in running]
        expected_history += running
    assert rows.tolist() == expected_rows
    assert history.tolist() == expected_history
    assert active.tolist() == expected_active


def _lockstep_statistics(
    startprob, transmat, frameprob, symbols, offsets, n_symbols, sparse=False, guard=None
):
    """``estep_lockstep`` (or ``estep_sparse``) on all histories as one block.

    ``symbols`` is (T,) or (T, K): K count rows per step (targets, -1: none).
    """
    symbols = symbols.reshape(symbols.shape[0], -1)
    rows, active, history = k.lockstep_layout(offsets, 0, offsets.shape[0] - 1)
    n = transmat.shape[0]
    guard = k.UNDERFLOW_GUARD if guard is None else guard
    log_probs = np.full(offsets.shape[0] - 1, np.nan)
    acc, obs_t = np.zeros((n, n)), np.zeros((n_symbols, n))
    alpha, g_lattice = np.empty((rows.size, n)), np.empty((rows.size, n))
    scaling = np.empty(rows.size)
    if sparse:
        support = k.estep_sparse(
            startprob, transmat, frameprob[rows], symbols[rows], active, history, alpha,
            g_lattice.view(np.int32), scaling, log_probs, acc, obs_t, guard,
        )  # fmt: skip
        return log_probs, transmat * acc, obs_t.T, support
    support = k.estep_lockstep(
        startprob, transmat, np.ascontiguousarray(transmat.T), frameprob[rows], symbols[rows],
        active, history, alpha, scaling, g_lattice, log_probs, acc, obs_t, guard,
        no_packing(n), no_packing(n),
    )  # fmt: skip
    return log_probs, transmat * acc.T, obs_t.T, support


def _pruned_reference(startprob, transmat, frameprob, symbols, n_symbols, guard):
    """The pruned lattice of one history in plain numpy, from its definition.

    Filtered beliefs below ``guard`` are dropped, and a dropped (step, state) node gets
    no backward mass either: ``g_t = f_t ∘ β̂_t`` on the kept nodes only.
    """
    n_steps, n = frameprob.shape
    alpha, scaling = np.zeros((n_steps, n)), np.zeros(n_steps)
    log_prob, predicted = 0.0, startprob
    for t in range(n_steps):
        joint = predicted * frameprob[t]
        norm = joint.sum()
        if not norm >= k.TINY:  # a guard above 1/N can drop every state, then this
            return -np.inf, np.zeros((n, n)), np.zeros((n, n_symbols)), int((alpha > 0).sum())
        a = joint / norm
        alpha[t] = np.where(a >= guard, a, 0.0)
        scaling[t], log_prob = 1.0 / norm, log_prob + np.log(norm)
        predicted = alpha[t] @ transmat
    trans, obs = np.zeros((n, n)), np.zeros((n, n_symbols))
    beta = np.full(n, scaling[-1])
    obs[:, symbols[-1]] += alpha[-1]
    for t in range(n_steps - 2, -1, -1):
        g = np.where(alpha[t + 1] > 0, frameprob[t + 1] * beta, 0.0)
        g[g < k.UNDERFLOW_GUARD] = 0.0
        trans += alpha[t][:, None] * transmat * g[None, :]
        ag = transmat @ g
        obs[:, symbols[t]] += alpha[t] * ag
        beta = ag * scaling[t]
    return log_prob, trans, obs, int((alpha > 0).sum())


@pytest.mark.parametrize("sparse", [False, True])
@pytest.mark.parametrize("seed", range(12))
def test_lockstep_estep_equals_the_per_history_statistics(seed: int, sparse: bool) -> None:
    """Histories of unequal lengths (1 included) run together give each one's own sums.

    The per-history kernel does not prune; with the underflow guard as the pruning
    threshold nothing above 1e-150 is dropped, so both E-step kernels must agree with it.
    """
    rng = np.random.default_rng(seed)
    n_states, n_symbols = int(rng.integers(2, 7)), 3
    lengths = rng.integers(1, 15, size=int(rng.integers(1, 8)))
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    startprob, transmat, frameprob = _tiny_problem(seed, n_states, int(offsets[-1]))
    symbols = rng.integers(0, n_symbols, size=int(offsets[-1])).astype(np.int64)
    log_probs, trans, obs, _ = _lockstep_statistics(
        startprob, transmat, frameprob, symbols, offsets, n_symbols, sparse
    )
    expected_trans, expected_obs = np.zeros((n_states, n_states)), np.zeros((n_states, n_symbols))
    for h in range(lengths.size):
        lo, hi = offsets[h], offsets[h + 1]
        lp, tr, ob, _ = k.sufficient_statistics(
            startprob, transmat, frameprob[lo:hi], symbols[lo:hi], n_symbols
        )
        assert log_probs[h] == pytest.approx(lp, rel=1e-12, abs=1e-12)
        if np.isfinite(lp):
            expected_trans += tr
            expected_obs += ob
    np.testing.assert_allclose(trans, expected_trans, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(obs, expected_obs, rtol=1e-12, atol=1e-15)


def _lockstep_packed(startprob, transmat, frameprob, symbols, offsets, n_symbols, packed):
    """``estep_lockstep`` of all histories, step products packed or not: (log_probs, acc, obs)."""
    layout, active, history = k.lockstep_layout(offsets, 0, offsets.shape[0] - 1)
    n = transmat.shape[0]
    transmat_t = np.ascontiguousarray(transmat.T)
    pair = (pack_columns(transmat), pack_columns(transmat_t)) if packed else (no_packing(n),) * 2
    log_probs = np.full(offsets.shape[0] - 1, np.nan)
    acc, obs_t = np.zeros((n, n)), np.zeros((n_symbols, n))
    alpha = np.empty((layout.size, n), dtype=frameprob.dtype)
    g_lattice = np.empty_like(alpha)
    k.estep_lockstep(
        startprob, transmat, transmat_t, frameprob[layout], symbols[layout].reshape(-1, 1),
        active, history, alpha, np.empty(layout.size), g_lattice, log_probs, acc, obs_t,
        k.UNDERFLOW_GUARD, *pair,
    )  # fmt: skip
    return log_probs, acc, obs_t


def test_single_precision_estep_with_packed_products_equals_double_precision() -> None:
    """Steps of 1 to 70 rows (over 64 go to BLAS), N = 201: 12 panels and one column.

    The packed products' sums differ from BLAS's by float32 rounding only; a row or a
    panel left out, or a product made twice, would change the statistics by far more.
    """
    rng = np.random.default_rng(5)
    n_states, n_symbols = 201, 4
    lengths = rng.integers(2, 12, size=70)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    startprob, transmat, frameprob = _tiny_problem(5, n_states, int(offsets[-1]), zero_frac=0.0)
    symbols = rng.integers(0, n_symbols, size=int(offsets[-1])).astype(np.int64)
    double = _lockstep_packed(startprob, transmat, frameprob, symbols, offsets, n_symbols, False)
    f32 = [a.astype(np.float32) for a in (startprob, transmat, frameprob)]
    for packed in (False, True):
        single = _lockstep_packed(*f32, symbols, offsets, n_symbols, packed)
        for a, b in zip(double, single, strict=True):
            np.testing.assert_allclose(b, a, rtol=2e-4)


def test_single_precision_emission_counts_keep_every_step_of_their_float32_partial_sums() -> None:
    """Histories of 1 to 90 steps, three targets a row (some none), N = 37.

    The float32 E-step sums γ over groups of ``PARTIAL_STEPS`` steps before the float64
    counts take them; each sum is within a few hundred float32 roundings. A group left
    out, added twice or added to the wrong row would move the counts by percents.
    """
    rng = np.random.default_rng(11)
    n_states, n_codes = 37, 9
    lengths = rng.integers(1, 91, size=40)
    assert lengths.max() > 4 * k.PARTIAL_STEPS
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    n_steps = int(offsets[-1])
    startprob, transmat, frameprob = _tiny_problem(11, n_states, n_steps, zero_frac=0.0)
    targets = rng.integers(-1, n_codes, size=(n_steps, 3))  # -1: no target
    layout, active, history = k.lockstep_layout(offsets, 0, offsets.shape[0] - 1)

    def run(dtype: type) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a, pi, f = (x.astype(dtype) for x in (transmat, startprob, frameprob))
        a_t = np.ascontiguousarray(a.T)
        packing = (
            (pack_columns(a), pack_columns(a_t))
            if dtype == np.float32
            else (no_packing(n_states),) * 2
        )
        log_probs = np.full(lengths.size, np.nan)
        acc, obs_t = np.zeros((n_states, n_states)), np.zeros((n_codes, n_states))
        alpha = np.empty((n_steps, n_states), dtype=dtype)
        k.estep_lockstep(
            pi, a, a_t, f[layout], targets[layout], active, history, alpha, np.empty(n_steps),
            np.empty_like(alpha), log_probs, acc, obs_t, k.UNDERFLOW_GUARD, *packing,
        )  # fmt: skip
        return log_probs, acc, obs_t

    double, single = run(np.float64), run(np.float32)
    np.testing.assert_allclose(single[2], double[2], rtol=5e-5)
    np.testing.assert_allclose(single[1], double[1], rtol=5e-5)
    np.testing.assert_allclose(single[0], double[0], rtol=1e-6)
    # every row's γ sums to 1: each code's counts total the rows that name it
    per_code = np.bincount(targets[targets >= 0], minlength=n_codes)
    np.testing.assert_allclose(single[2].sum(axis=1), per_code, rtol=1e-5)


@pytest.mark.parametrize("sparse", [False, True])
def test_lockstep_impossible_history_adds_nothing_and_spares_the_others(sparse: bool) -> None:
    startprob, transmat, frameprob = _tiny_problem(3, 3, 17, zero_frac=0.0)
    symbols = (np.arange(17) % 3).astype(np.int64)
    offsets = np.array([0, 6, 13, 17], dtype=np.int64)
    clean = _lockstep_statistics(startprob, transmat, frameprob, symbols, offsets, 3, sparse)
    broken = frameprob.copy()
    broken[9] = 0.0  # step 3 of history 1 explained by no state
    log_probs, trans, obs, _ = _lockstep_statistics(
        startprob, transmat, broken, symbols, offsets, 3, sparse
    )
    assert log_probs[1] == -np.inf
    assert np.all(np.isfinite(trans))
    assert np.all(np.isfinite(obs))
    np.testing.assert_array_equal(log_probs[[0, 2]], clean[0][[0, 2]])
    alone = [
        k.sufficient_statistics(startprob, transmat, frameprob[lo:hi], symbols[lo:hi], 3)
        for lo, hi in ((0, 6), (13, 17))
    ]
    np.testing.assert_allclose(trans, alone[0][1] + alone[1][1], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(obs, alone[0][2] + alone[1][2], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("guard", [0.02, 0.1, 0.3])
@pytest.mark.parametrize("seed", range(6))
def test_both_estep_kernels_compute_the_pruned_lattice(seed: int, guard: float) -> None:
    """With a guard that drops many nodes, dense and sparse E-steps give the reference's sums."""
    rng = np.random.default_rng(100 + seed)
    n_states, n_symbols = int(rng.integers(4, 9)), 3
    lengths = rng.integers(1, 25, size=int(rng.integers(2, 8)))
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    startprob, transmat, frameprob = _tiny_problem(seed, n_states, int(offsets[-1]), 0.1)
    symbols = rng.integers(0, n_symbols, size=int(offsets[-1])).astype(np.int64)
    expected_trans, expected_obs = np.zeros((n_states, n_states)), np.zeros((n_states, n_symbols))
    expected_support, expected_lp = 0, []
    for h in range(lengths.size):
        lo, hi = offsets[h], offsets[h + 1]
        lp, tr, ob, sup = _pruned_reference(
            startprob, transmat, frameprob[lo:hi], symbols[lo:hi], n_symbols, guard
        )
        expected_lp.append(lp)
        expected_trans, expected_obs = expected_trans + tr, expected_obs + ob
        expected_support += sup
    assert 0 < expected_support < frameprob.size  # the guard really dropped nodes
    for sparse in (False, True):
        log_probs, trans, obs, support = _lockstep_statistics(
            startprob, transmat, frameprob, symbols, offsets, n_symbols, sparse, guard
        )
        np.testing.assert_allclose(log_probs, expected_lp, rtol=1e-12)
        np.testing.assert_allclose(trans, expected_trans, rtol=1e-11, atol=1e-15)
        np.testing.assert_allclose(obs, expected_obs, rtol=1e-11, atol=1e-15)
        assert support == expected_support


def test_sparse_estep_takes_both_backward_paths_and_agrees_with_dense() -> None:
    """Wide and narrow supports in one block: the row sweep and the pair loop both run."""
    rng = np.random.default_rng(7)
    n_states, n_symbols = 24, 5
    lengths = np.array([40, 33, 25, 9], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    startprob, transmat, frameprob = _tiny_problem(7, n_states, int(offsets[-1]), 0.0)
    sharp = rng.random(frameprob.shape[0]) < 0.5  # half the steps single out two states
    frameprob[sharp] *= 1e-3
    frameprob[sharp, rng.integers(0, n_states, int(sharp.sum()))] = 1.0
    symbols = rng.integers(0, n_symbols, size=int(offsets[-1])).astype(np.int64)
    guard = 1e-2
    kept = []
    for h in range(lengths.size):  # support sizes per step, from the reference's lattice
        lo, hi = offsets[h], offsets[h + 1]
        predicted, sizes = startprob, []
        for t in range(lo, hi):
            a = predicted * frameprob[t]
            a = np.where(a / a.sum() >= guard, a / a.sum(), 0.0)
            sizes.append(int((a > 0).sum()))
            predicted = a @ transmat
        kept.append(sizes)
    pairs = [(s[t], s[t + 1]) for s in kept for t in range(len(s) - 1)]
    gather_cost = 4  # the kernel's _GATHER_COST
    narrow = sum(a * b * gather_cost <= (a + b) * n_states for a, b in pairs)
    assert 0 < narrow < len(pairs)  # both paths are taken
    dense = _lockstep_statistics(startprob, transmat, frameprob, symbols, offsets, 5, False, guard)
    sparse = _lockstep_statistics(startprob, transmat, frameprob, symbols, offsets, 5, True, guard)
    np.testing.assert_allclose(sparse[0], dense[0], rtol=1e-12)
    np.testing.assert_allclose(sparse[1], dense[1], rtol=1e-11, atol=1e-15)
    np.testing.assert_allclose(sparse[2], dense[2], rtol=1e-11, atol=1e-15)
    assert sparse[3] == dense[3] == sum(map(sum, kept))


@pytest.mark.parametrize("sparse", [False, True])
@pytest.mark.parametrize("guard", [1e-150, 1e-2])
def test_several_count_rows_per_step_each_get_its_gamma(sparse: bool, guard: float) -> None:
    """A step with K targets adds its γ to each (-1: none): K single-target E-steps summed.

    The field levels' EM counts items and levels this way. The first column alone gives
    the same transition sums and log-likelihoods bit for bit; with the narrow guard the
    sparse kernel takes both backward paths (as in the test above).
    """
    rng = np.random.default_rng(11)
    n_states, n_codes = 24, 7
    lengths = np.array([40, 33, 25, 9, 1], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    startprob, transmat, frameprob = _tiny_problem(11, n_states, int(offsets[-1]), 0.0)
    sharp = rng.random(frameprob.shape[0]) < 0.5
    frameprob[sharp] *= 1e-3
    frameprob[sharp, rng.integers(0, n_states, int(sharp.sum()))] = 1.0
    targets = rng.integers(0, n_codes, size=(int(offsets[-1]), 3)).astype(np.int64)
    targets[rng.random(targets.shape) < 0.3] = -1
    targets[:, 0] = np.abs(targets[:, 0])  # the item column is always observed
    log_probs, trans, obs, support = _lockstep_statistics(
        startprob, transmat, frameprob, targets, offsets, n_codes, sparse, guard
    )
    first = _lockstep_statistics(
        startprob, transmat, frameprob, targets[:, 0].copy(), offsets, n_codes, sparse, guard
    )
    np.testing.assert_array_equal(log_probs, first[0])
    np.testing.assert_array_equal(trans, first[1])
    assert support == first[3]
    gamma = np.zeros((int(offsets[-1]), n_states))  # γ rows, from one-code-per-step runs
    for step in range(int(offsets[-1])):
        one_hot = np.full(int(offsets[-1]), 0, dtype=np.int64)
        one_hot[step] = 1
        gamma[step] = _lockstep_statistics(
            startprob, transmat, frameprob, one_hot, offsets, 2, sparse, guard
        )[2][:, 1]
    expected = np.zeros((n_states, n_codes))
    for col in range(3):
        for step, code in enumerate(targets[:, col]):
            if code >= 0:
                expected[:, code] += gamma[step]
    np.testing.assert_allclose(obs, expected, rtol=1e-11, atol=1e-15)


@pytest.mark.parametrize("seed", range(8))
def test_lockstep_posteriors_equal_the_per_history_kernel(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n_states = int(rng.integers(2, 7))
    lengths = rng.integers(1, 15, size=int(rng.integers(1, 8)))
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    startprob, transmat, frameprob = _tiny_problem(seed, n_states, int(offsets[-1]))
    if seed % 2:  # an impossible step in the last history
        frameprob[offsets[-2] + (lengths[-1] - 1) // 2] = 0.0
    rows, active, history = k.lockstep_layout(offsets, 0, lengths.size)
    log_probs, filtered, smoothed = k.posteriors_lockstep(
        startprob, transmat, frameprob[rows], active, history, lengths.size
    )
    for h in range(lengths.size):
        lo, hi = offsets[h], offsets[h + 1]
        lp, f, sm = k.posteriors(startprob, transmat, frameprob[lo:hi])
        mine = np.flatnonzero(history == h)  # this history's rows, in step order
        assert log_probs[h] == pytest.approx(lp, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(filtered[mine], f, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(smoothed[mine], sm, rtol=1e-10, atol=1e-15)
    if seed % 2:
        assert log_probs[-1] == -np.inf
        assert not smoothed[history == lengths.size - 1].any()


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_steps=st.integers(0, 60), n_states=st.integers(1, 9))
def test_frame_likelihoods_are_the_gathered_emissions_times_the_weights(
    seed: int, n_steps: int, n_states: int
) -> None:
    rng = np.random.default_rng(seed)
    emission_t = rng.random((5, n_states))
    symbols = rng.integers(0, 5, size=n_steps)
    weights = rng.random((n_steps, n_states)) * (rng.random((n_steps, n_states)) < 0.7)
    rows = rng.permutation(n_steps)
    out = np.full((n_steps, n_states), np.nan)
    k.frame_likelihoods_into(emission_t, symbols, weights, np.arange(n_steps), rows, out)
    # bit for bit the two-pass numpy it replaces: one product per entry
    np.testing.assert_array_equal(out, emission_t[symbols[rows]] * weights[rows])
    table = rng.random((3, n_states))  # weights given as rows of a table
    index = rng.integers(0, 3, size=n_steps)
    k.frame_likelihoods_into(emission_t, symbols, table, index, rows, out)
    np.testing.assert_array_equal(out, emission_t[symbols[rows]] * table[index[rows]])


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_steps=st.integers(0, 50),
    n_states=st.integers(1, 40),
    n_channels=st.integers(0, 9),
)
@example(seed=1255, n_steps=47, n_states=32, n_channels=1)  # numpy's log is a bit off there
def test_product_frames_are_the_table_rows_multiplied_in_channel_order(
    seed: int, n_steps: int, n_states: int, n_channels: int
) -> None:
    """Both product kernels against numpy, one channel at a time; the fused one rescaled."""
    rng = np.random.default_rng(seed)
    item_table = rng.random((4, n_states)) ** 6
    item_table[0] = 0.0  # an item no state emits: a row of zeros
    given = np.asfortranarray(item_table)  # as θᵀ comes: the kernels read its rows in C order
    symbols = rng.integers(0, 4, size=n_steps)
    level_table = rng.random((n_channels, 5, n_states)) ** 6
    codes = rng.integers(-1, 5, size=(n_steps, n_channels))  # -1: not observed
    table = rng.random((3, n_states))
    index = rng.integers(0, 3, size=n_steps)
    rows = rng.permutation(n_steps)

    expected = item_table[symbols[rows]] * table[index[rows]]
    for c in range(n_channels):  # the order the frames' products must keep
        code = codes[rows, c]
        expected = np.where(
            (code >= 0)[:, None], expected * level_table[c, np.maximum(code, 0)], expected
        )
    out = np.full((n_steps, n_states), np.nan)
    k.product_frames_into(given, symbols, level_table, codes, table, index, rows, out)
    np.testing.assert_array_equal(out, expected)

    top = expected.max(axis=1, initial=0.0)
    live = top > 0
    scaled = np.zeros((n_steps, n_states), dtype=np.float32)
    scaled[live] = (expected[live] * (1.0 / top[live])[:, None]).astype(np.float32)
    # libm's log, as the compiled kernel calls: numpy's vectorised log can differ from it
    # in the last bit (seed 1255: numpy's is the farther of the two nearest doubles)
    log_scale = np.array([math.log(t) if t > 0 else 0.0 for t in top])
    single = np.full((n_steps, n_states), np.nan, dtype=np.float32)
    logs = np.full(n_steps, np.nan)
    k.product_frames_rescaled_into(
        given, symbols, level_table, codes, table, index, rows, single, logs
    )
    np.testing.assert_array_equal(single, scaled)
    np.testing.assert_array_equal(logs, log_scale)
    again = np.full_like(single, np.nan)
    k.rescaled_rows_into(out, again, logs)  # the two-kernel path: the same numbers
    np.testing.assert_array_equal(again, single)
