"""Field levels: the bins, the wrapped codes, the frames the model decodes with, the file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from introspect.codebook import wrap_histories
from introspect.errors import ConfigError, ModelFileError
from introspect.hmm import HMMParams
from introspect.hmm import _kernels as K
from introspect.hmm.em import channel_log_frames
from introspect.levels import FieldLevels, level_codes, level_edges, wrap_codes
from introspect.model import BehaviourModel
from introspect.modelfile import load_model, save_model
from introspect.monitor import model_novelty_reference
from introspect.trajectories import Trajectories


def test_levels_hold_equal_shares_and_cover_the_line() -> None:
    rng = np.random.default_rng(0)
    z = rng.normal(size=(1600, 3))
    edges = level_edges(z, 16)
    assert edges.shape == (3, 15)
    codes = level_codes(z, edges)
    for f in range(3):
        counts = np.bincount(codes[:, f], minlength=16)
        assert counts.min() >= 99
        assert counts.max() <= 101
    far = level_codes(np.array([[-1e9, 0.0, 1e9]]), edges)
    assert far[0, 0] == 0
    assert far[0, 2] == 15
    with pytest.raises(ConfigError, match="field_levels"):
        level_edges(z, 1)


def test_wrapped_codes_mark_e_start_and_e_end() -> None:
    codes = np.arange(10).reshape(5, 2)
    out = wrap_codes(codes, np.array([2, 3]))
    assert out.shape == (9, 2)
    np.testing.assert_array_equal(out[[0, 3, 4, 8]], -1)
    np.testing.assert_array_equal(out[[1, 2, 5, 6, 7]], codes)


@pytest.mark.parametrize("item_weight", [0.0, 0.5, 1.0])
def test_frame_weights_turn_theta_into_the_em_frames(item_weight: float) -> None:
    rng = np.random.default_rng(2)
    n, m, n_levels = 4, 5, 3
    emission = rng.dirichlet(np.ones(m), n)
    emission[1, :2] = 0.0
    emission /= emission.sum(axis=1, keepdims=True)
    params = HMMParams(np.full(n, 1 / n), rng.dirichlet(np.ones(n), n), emission)
    phi = rng.dirichlet(np.ones(n_levels), (2, n))
    symbols = rng.integers(0, m, 30)
    codes = rng.integers(0, n_levels, (30, 2))
    codes[[0, 7]] = -1
    levels = FieldLevels(np.zeros((2, n_levels - 1)), phi, 0.3, item_weight)
    frames = emission.T[symbols] * levels.frame_weights(emission.T, symbols, codes)
    expected = np.exp(channel_log_frames(params, symbols, codes, phi, 0.3, item_weight))
    np.testing.assert_allclose(frames, expected, rtol=1e-12, atol=0)
    assert np.all(frames[symbols < 2, 1] == 0.0)  # structural zeros stay zeros
    cached = levels.frame_weights(emission.T, symbols, codes, levels.item_factors(emission.T))
    np.testing.assert_array_equal(cached, levels.frame_weights(emission.T, symbols, codes))


def test_explain_and_score_use_the_levels_frames(
    default_set: Trajectories, default_model: BehaviourModel
) -> None:
    model = default_model
    levels = model.levels_
    assert levels is not None
    assert levels.n_levels == model.field_levels
    runs = default_set.subset([5, 6])
    ladders = model.ladders(runs)
    X, lengths = wrap_histories(
        model.evidence_items(ladders), ladders.lengths, model.map_.n_evidence
    )
    codes = wrap_codes(level_codes(ladders.zscores, levels.edges), ladders.lengths)
    log_f = channel_log_frames(
        model.params_, X, codes, levels.emissionprob, levels.weight, levels.item_weight
    )
    p = model.params_
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    total = 0.0
    with np.errstate(divide="ignore"):
        log_a, log_pi = np.log(p.transmat), np.log(p.startprob)
    for k, explanation in enumerate(model.explain(runs)):
        rows = slice(offsets[k], offsets[k + 1])
        _, path = K.viterbi(log_pi, log_a, log_f[rows])
        np.testing.assert_array_equal(explanation.states, path[1:-1])
        log_prob, _, _ = K.forward(p.startprob, p.transmat, np.exp(log_f[rows]))
        assert explanation.log_likelihood == pytest.approx(log_prob, rel=1e-10)
        total += log_prob
    assert model.score(runs) == pytest.approx(total / ladders.lengths.sum(), rel=1e-10)


def test_levels_raise_held_out_accuracy(default_set: Trajectories) -> None:
    """The reason they are on by default (docs/quality.md §7), on a small split."""
    train, test = default_set.subset(range(30)), default_set.subset(range(30, 40))
    accuracy = {}
    for n_levels in (0, 16):
        model = BehaviourModel(map_dim=20, field_levels=n_levels, random_state=0).fit(train)
        assert (model.levels_ is None) == (n_levels == 0)
        truth = np.array(test.label_set.all)[model.ladders(test).truth]
        predicted = np.concatenate([e.interpreted_labels for e in model.explain(test)])
        accuracy[n_levels] = float(np.mean(predicted == truth))
    assert accuracy[16] >= accuracy[0] + 0.05


@pytest.mark.parametrize(
    ("setting", "value"),
    [
        ("field_levels", 1),
        ("field_levels", -2),
        ("level_weight", 0.0),
        ("item_weight", 1.5),
        ("level_prior", 0.0),
    ],
)
def test_bad_level_settings_are_refused(
    default_set: Trajectories, setting: str, value: float
) -> None:
    with pytest.raises(ConfigError, match=setting):
        BehaviourModel(map_dim=6, **{setting: value}).fit(default_set.subset([0, 1]))


def test_model_file_levels_are_validated(tmp_path: Path, default_model: BehaviourModel) -> None:
    folder = save_model(default_model, tmp_path / "m")
    loaded = load_model(folder)
    assert loaded.levels_ is not None
    np.testing.assert_array_equal(loaded.levels_.emissionprob, default_model.levels_.emissionprob)
    with np.load(folder / "arrays.npz") as data:
        arrays = dict(data)
    arrays["level_emissionprob"] = arrays["level_emissionprob"] * 1.5
    bad = tmp_path / "bad"
    bad.mkdir()
    np.savez(bad / "arrays.npz", **arrays)
    meta = json.loads((folder / "model.json").read_text())
    meta.pop("arrays_sha256")
    (bad / "model.json").write_text(json.dumps(meta))
    with pytest.raises(ModelFileError, match="level_emissionprob"):
        load_model(bad)


def test_files_without_levels_load_as_the_items_model(
    tmp_path: Path, default_set: Trajectories
) -> None:
    runs = default_set.subset(range(6))
    items = BehaviourModel(map_dim=8, field_levels=0, random_state=2).fit(runs)
    folder = save_model(items, tmp_path / "m")
    meta = json.loads((folder / "model.json").read_text())
    del meta["hyperparameters"]["field_levels"]  # as an earlier version wrote it
    (folder / "model.json").write_text(json.dumps(meta))
    loaded = load_model(folder)
    assert loaded.field_levels == 0
    assert loaded.levels_ is None
    two = runs.subset([0, 1])
    a, b = items.explain(two), loaded.explain(two)
    np.testing.assert_array_equal(a[0].states, b[0].states)


def test_novelty_reference_sampled_from_a_model_with_levels(
    default_model: BehaviourModel,
) -> None:
    reference = model_novelty_reference(default_model, window=10, n_histories=20)
    assert np.all(np.isfinite(reference.quantiles))
    # the sampled levels count: the same draw without them gives another distribution
    items_only = BehaviourModel(**{**default_model.get_params(), "field_levels": 0})
    for name in ("features_", "map_", "state_space_", "params_", "interpretation_"):
        setattr(items_only, name, getattr(default_model, name))
    items_only.levels_ = None
    other = model_novelty_reference(items_only, window=10, n_histories=20)
    assert not np.allclose(reference.quantiles, other.quantiles)


def test_few_and_many_rows_give_the_same_codes_and_factors() -> None:
    """The monitor's whole-array codes (few rows) equal the field-by-field ones."""
    rng = np.random.default_rng(5)
    edges = np.sort(rng.normal(size=(4, 7)), axis=1)
    z = rng.normal(size=(300, 4))
    z[0, 1] = edges[1, 2]  # on an edge: the level above it, as searchsorted(side="right")
    expected = np.stack(
        [np.searchsorted(edges[f], z[:, f], side="right") for f in range(4)], axis=1
    )
    np.testing.assert_array_equal(level_codes(z[:10], edges), expected[:10])
    np.testing.assert_array_equal(level_codes(z, edges), expected)
    levels = FieldLevels(edges, rng.dirichlet(np.ones(8), (4, 5)), 0.2, 1.0)
    theta_t = rng.random((6, 5))
    theta_t[:, 2] = 0.0
    symbols = rng.integers(0, 6, 300)
    many = levels.frame_weights(theta_t, symbols, expected)
    few = levels.frame_weights(theta_t, symbols[:10], expected[:10])
    np.testing.assert_array_equal(few, many[:10])
    by_hand = np.where(theta_t > 0, theta_t, 1.0)[symbols] ** -0.8 * np.prod(
        [levels.emissionprob[f].T[expected[:, f]] ** 0.2 for f in range(4)], axis=0
    )
    by_hand[:, 2] = np.prod(
        [levels.emissionprob[f, 2][expected[:, f]] ** 0.2 for f in range(4)], axis=0
    )
    np.testing.assert_allclose(many, by_hand, rtol=1e-13)
