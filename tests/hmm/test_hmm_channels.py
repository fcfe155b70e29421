"""Baum–Welch over the evidence item and further discrete channels (``baum_welch_channels``).

Two independent references: the product alphabet (a channel folded into the symbol,
fitted by the plain ``baum_welch``: the same first iteration), and a brute-force EM that
enumerates every state path of tiny histories with the tempered frames written out.
"""

from __future__ import annotations

import numpy as np
import pytest

from hmm_helpers import brute_force, random_params
from introspect.errors import ConfigError, ConvergenceWarning, InputError, ModelError
from introspect.hmm import HMMParams, RowWeights, baum_welch
from introspect.hmm.em import baum_welch_channels, channel_log_frames


def _problem(seed: int, n_states: int = 3, n_symbols: int = 3, n_levels: int = 2):
    rng = np.random.default_rng(seed)
    params = random_params(rng, n_states, n_symbols, zero_frac=0.2)
    lengths = np.array([5, 4, 6])
    X = rng.integers(0, n_symbols, lengths.sum())
    # keep the histories possible: every step's item must be emittable by some state
    possible = params.emissionprob[:, X].sum(axis=0) > 0
    X[~possible] = int(np.argmax(params.emissionprob.sum(axis=0)))
    codes = rng.integers(0, n_levels, (lengths.sum(), 2))
    codes[0] = -1  # a step the channels do not observe
    phi = rng.dirichlet(np.ones(n_levels), (2, n_states))
    return params, X, lengths, codes, phi


def test_one_iteration_equals_the_product_alphabet() -> None:
    rng = np.random.default_rng(4)
    n, m, levels = 4, 3, 2
    params = HMMParams(
        np.full(n, 1 / n), rng.dirichlet(np.ones(n), n), rng.dirichlet(np.ones(m), n)
    )
    phi = rng.dirichlet(np.ones(levels), (1, n))
    X = rng.integers(0, m, 60)
    codes = rng.integers(0, levels, (60, 1))
    lengths = [20, 25, 15]
    with pytest.warns(ConvergenceWarning):
        ours, phi_new = baum_welch_channels(
            params, X, lengths, codes, levels, channel_prob=phi, prior=1e-300, max_iter=1, tol=0
        )
    joint = (params.emissionprob[:, :, None] * phi[0][:, None, :]).reshape(n, m * levels)
    with pytest.warns(ConvergenceWarning):
        ref = baum_welch(
            HMMParams(params.startprob, params.transmat, joint),
            X * levels + codes[:, 0],
            lengths,
            max_iter=1,
            tol=0,
        )
    np.testing.assert_allclose(ours.log_likelihoods, ref.log_likelihoods, rtol=1e-13)
    np.testing.assert_allclose(ours.params.transmat, ref.params.transmat, atol=1e-13)
    counts = ref.params.emissionprob.reshape(n, m, levels)
    np.testing.assert_allclose(ours.params.emissionprob, counts.sum(axis=2), atol=1e-13)
    np.testing.assert_allclose(phi_new[0], counts.sum(axis=1), atol=1e-13)


def _brute_force_em(params, X, lengths, codes, phi, weight, item_weight, prior, kappa_rows, n_iter):
    """EM by enumerating paths, frames ``(θ^a Π φ)^w · κ`` written out directly."""
    start, trans, emit, phi = (
        params.startprob,
        params.transmat.copy(),
        params.emissionprob.copy(),
        phi.copy(),
    )
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    history = []
    for _ in range(n_iter):
        xi_sum = np.zeros_like(trans)
        emit_counts = np.zeros_like(emit)
        phi_counts = np.zeros_like(phi)
        total = 0.0
        for k in range(len(lengths)):
            frames = np.empty((lengths[k], trans.shape[0]))
            for t, row in enumerate(range(offsets[k], offsets[k + 1])):
                f = emit[:, X[row]] ** item_weight * (emit[:, X[row]] > 0)
                for c in range(codes.shape[1]):
                    if codes[row, c] >= 0:
                        f = f * phi[c][:, codes[row, c]]
                frames[t] = f**weight * kappa_rows[row]
            bf = brute_force(start, trans, frames)
            total += np.log(bf.likelihood)
            xi_sum += bf.xi.sum(axis=0)
            for t, row in enumerate(range(offsets[k], offsets[k + 1])):
                emit_counts[:, X[row]] += bf.gamma[t]
                for c in range(codes.shape[1]):
                    if codes[row, c] >= 0:
                        phi_counts[c][:, codes[row, c]] += bf.gamma[t]
        history.append(total)
        live = xi_sum.sum(axis=1) > 0
        trans[live] = xi_sum[live] / xi_sum[live].sum(axis=1, keepdims=True)
        live = emit_counts.sum(axis=1) > 0
        emit[live] = emit_counts[live] / emit_counts[live].sum(axis=1, keepdims=True)
        phi = (phi_counts + prior) / (phi_counts + prior).sum(axis=2, keepdims=True)
    return trans, emit, phi, np.array(history)


@pytest.mark.parametrize(("weight", "item_weight"), [(1.0, 1.0), (0.4, 1.0), (0.5, 0.0)])
def test_em_equals_brute_force(weight: float, item_weight: float) -> None:
    params, X, lengths, codes, phi = _problem(7)
    kappa = np.ones((X.shape[0], params.n_states))
    kappa[3, 1:] = 0.1  # a labelled step
    table, index = np.unique(kappa, axis=0, return_inverse=True)
    with pytest.warns(ConvergenceWarning):
        ours, phi_ours = baum_welch_channels(
            params, X, lengths, codes, 2, channel_prob=phi, weight=weight,
            item_weight=item_weight, prior=0.05, weights=RowWeights(table, index.ravel()),
            max_iter=4, tol=0,
        )  # fmt: skip
    trans, emit, phi_ref, history = _brute_force_em(
        params, X, lengths, codes, phi, weight, item_weight, 0.05, kappa, 4
    )
    np.testing.assert_allclose(ours.log_likelihoods, history, rtol=1e-11)
    np.testing.assert_allclose(ours.params.transmat, trans, atol=1e-11)
    np.testing.assert_allclose(ours.params.emissionprob, emit, atol=1e-11)
    np.testing.assert_allclose(phi_ours, phi_ref, atol=1e-11)
    assert np.all(np.diff(ours.log_likelihoods) >= -1e-10)  # EM never lowers it

    # the single-precision E-step: the same brute-force EM to float32 rounding
    with pytest.warns(ConvergenceWarning):
        single, phi_single = baum_welch_channels(
            params, X, lengths, codes, 2, channel_prob=phi, weight=weight,
            item_weight=item_weight, prior=0.05, weights=RowWeights(table, index.ravel()),
            max_iter=4, tol=0, precision="float32",
        )  # fmt: skip
    np.testing.assert_allclose(single.log_likelihoods, history, rtol=1e-6)
    np.testing.assert_allclose(single.params.transmat, trans, atol=1e-5)
    np.testing.assert_allclose(single.params.emissionprob, emit, atol=1e-5)
    np.testing.assert_allclose(phi_single, phi_ref, atol=1e-5)


def test_default_start_is_the_item_models_posteriors() -> None:
    params, X, lengths, codes, _ = _problem(3)
    # one iteration from the default φ0 = φ's M-step on the item model's posteriors
    with pytest.warns(ConvergenceWarning):
        _, phi_default = baum_welch_channels(params, X, lengths, codes, 2, max_iter=1, tol=0)
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    counts = np.zeros((2, params.n_states, 2))
    for k in range(len(lengths)):
        frames = params.emissionprob[:, X[offsets[k] : offsets[k + 1]]].T
        gamma = brute_force(params.startprob, params.transmat, frames).gamma
        for t, row in enumerate(range(offsets[k], offsets[k + 1])):
            for c in range(2):
                if codes[row, c] >= 0:
                    counts[c][:, codes[row, c]] += gamma[t]
    phi0 = (counts + 1e-2) / (counts + 1e-2).sum(axis=2, keepdims=True)
    with pytest.warns(ConvergenceWarning):
        _, phi_given = baum_welch_channels(
            params, X, lengths, codes, 2, channel_prob=phi0, max_iter=1, tol=0
        )
    np.testing.assert_allclose(phi_default, phi_given, atol=1e-12)


def test_log_frames_keep_structural_zeros_and_skip_unobserved_steps() -> None:
    params = HMMParams(
        np.array([1.0, 0.0]),
        np.array([[0.5, 0.5], [0.0, 1.0]]),
        np.array([[0.7, 0.3], [0.0, 1.0]]),
    )
    phi = np.array([[[0.2, 0.8], [0.6, 0.4]]])
    symbols = np.array([0, 1])
    codes = np.array([[1], [-1]])
    log_f = channel_log_frames(params, symbols, codes, phi, 0.5, 0.0)
    assert log_f[0, 1] == -np.inf  # θ_1(0) = 0 stays impossible with a = 0
    np.testing.assert_allclose(log_f[0, 0], 0.5 * np.log(0.8))
    np.testing.assert_allclose(log_f[1], [0.0, 0.0])  # a = 0, no channel observed
    full = channel_log_frames(params, symbols, codes, phi, 0.5, 1.0)
    np.testing.assert_allclose(full[1], 0.5 * np.log([0.3, 1.0]))


def test_bad_settings_and_codes_are_refused() -> None:
    params, X, lengths, codes, phi = _problem(1)
    with pytest.raises(ConfigError, match="weight"):
        baum_welch_channels(params, X, lengths, codes, 2, weight=0.0)
    with pytest.raises(ConfigError, match="item_weight"):
        baum_welch_channels(params, X, lengths, codes, 2, item_weight=1.5)
    with pytest.raises(InputError, match="shape"):
        baum_welch_channels(params, X, lengths, codes[:-1], 2)
    with pytest.raises(InputError, match=r"\[-1, 2\)"):
        baum_welch_channels(params, X, lengths, codes + 1, 2)
    with pytest.raises(InputError, match="channel_prob"):
        baum_welch_channels(params, X, lengths, codes, 2, channel_prob=phi[:1])


def _path_below_float32() -> tuple[HMMParams, np.ndarray, np.ndarray, np.ndarray]:
    """Histories possible only through δ(0, 1) = 1e-50, which is 0 in float32."""
    params = HMMParams(
        np.array([1.0, 0.0]),
        np.array([[1.0 - 1e-50, 1e-50], [0.5, 0.5]]),
        np.array([[1.0, 0.0], [0.0, 1.0]]),
    )
    X, lengths = np.array([0, 1, 0, 0, 1, 1]), np.array([2, 4])
    codes = np.array([[0], [1], [-1], [0], [1], [0]])
    return params, X, lengths, codes


def test_single_precision_channels_fall_back_to_double_frames() -> None:
    """The float32 channel E-step keeps no float64 frames; a fallback makes them again."""
    params, X, lengths, codes = _path_below_float32()
    phi = np.array([[[0.7, 0.3], [0.2, 0.8]]])
    kwargs = {"channel_prob": phi, "weight": 0.5, "max_iter": 2, "tol": 0.0}
    with pytest.warns(ConvergenceWarning):
        single, phi_single = baum_welch_channels(
            params, X, lengths, codes, 2, precision="float32", **kwargs
        )
    with pytest.warns(ConvergenceWarning):
        double, phi_double = baum_welch_channels(params, X, lengths, codes, 2, **kwargs)
    assert single.log_likelihoods[0] == double.log_likelihoods[0]  # redone in float64
    assert single.log_likelihoods[0] < np.log(1e-49)
    np.testing.assert_allclose(single.log_likelihoods, double.log_likelihoods, rtol=1e-6)
    np.testing.assert_allclose(single.params.transmat, double.params.transmat, atol=1e-6)
    np.testing.assert_allclose(phi_single, phi_double, atol=1e-6)


def test_single_precision_channels_name_an_impossible_history() -> None:
    """The error's frames are made in float64 when asked for: the same message as float64."""
    params, X, lengths, codes = _path_below_float32()
    params = HMMParams(params.startprob, np.array([[1.0, 0.0], [0.5, 0.5]]), params.emissionprob)
    phi = np.array([[[0.7, 0.3], [0.2, 0.8]]])
    messages = []
    for precision in ("float32", "float64"):
        with pytest.raises(ModelError) as caught:
            baum_welch_channels(params, X, lengths, codes, 2, channel_prob=phi, precision=precision)
        messages.append(str(caught.value))
    assert messages[0] == messages[1]
    # the diagnosis reads the frames: the step where history 0 becomes impossible
    assert "history 0 has zero probability" in messages[0]
    assert "evidence item 1 at step 1" in messages[0]
