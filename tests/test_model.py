"""The whole pipeline on the default simulated set, and the model file round trip."""

from __future__ import annotations

import dataclasses
import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from introspect.codebook import wrap_histories
from introspect.errors import (
    ConfigError,
    ConvergenceWarning,
    DataWarning,
    ModelFileError,
    NotFittedError,
)
from introspect.hmm import posteriors
from introspect.labels import NOMARK
from introspect.levels import wrap_codes
from introspect.model import MAP_UPDATES_PER_CELL, BehaviourModel, posterior_interpretation
from introspect.modelfile import load_model, save_model
from introspect.trajectories import Trajectories


def test_pipeline_finds_tens_of_items_and_splits_labels(default_model: BehaviourModel) -> None:
    m = default_model
    assert 10 <= m.map_.n_evidence <= 99  # "tens" of evidence items
    space = m.state_space_
    split = [lab for lab in space.label_set.all if len(space.substates(lab)) > 1]
    assert split, "state splitting split no label"
    assert m.converged_
    # EM never lowered the training log-likelihood
    assert np.all(np.diff(m.log_likelihoods_) >= -1e-6 * np.abs(m.log_likelihoods_[:-1]))
    assert np.all(np.isfinite(m.params_.transmat))
    # supplementary structure survives EM: nothing enters s_start, s_end is absorbing
    assert np.all(m.params_.transmat[:, 0] == 0.0)
    assert m.params_.transmat[-1, -1] == 1.0


def test_explanations_cover_every_window(
    default_set: Trajectories, default_model: BehaviourModel
) -> None:
    runs = default_set.subset([0, 1, 2])
    explained = default_model.explain(runs)
    assert [e.id for e in explained] == list(runs.ids)
    c = default_model.features_.spec_.window
    allowed = set(default_set.label_set.all)
    for e, run in zip(explained, runs, strict=True):
        assert len(e) == len(run) - c + 1
        np.testing.assert_array_equal(e.times, run.t[c - 1 :])
        assert set(e.labels) <= allowed
        # every nomark substate is read as some observer label
        assert NOMARK not in set(e.interpreted_labels)
        assert np.all((e.filtered_probability > 0) & (e.filtered_probability <= 1 + 1e-12))
        assert np.all((e.smoothed_probability > 0) & (e.smoothed_probability <= 1 + 1e-12))
        # ab of the Viterbi state is the explanation
        ab = default_model.state_space_.ab[e.states]
        np.testing.assert_array_equal(e.labels, np.array(default_set.label_set.all)[ab])
        assert e.log_probability <= e.log_likelihood + 1e-9


def test_window_states_are_the_explanations_states_and_log_likelihood(
    default_set: Trajectories, default_model: BehaviourModel
) -> None:
    runs = default_set.subset([3, 4, 5, 6])
    explained = default_model.explain(runs)
    decoded = default_model.window_states(runs)
    np.testing.assert_array_equal(decoded.states, np.concatenate([e.states for e in explained]))
    assert decoded.states.dtype == np.int64
    np.testing.assert_array_equal(decoded.evidence, np.concatenate([e.evidence for e in explained]))
    # the same forward pass, summed in the same order: equal, not just close
    assert decoded.log_likelihood == sum(e.log_likelihood for e in explained)
    windows = decoded.states.shape[0]
    assert decoded.log_likelihood / windows == pytest.approx(default_model.score(runs), rel=1e-12)
    empty = default_model.window_states(default_set.subset([]))
    assert empty.states.shape == empty.evidence.shape == (0,)
    assert empty.log_likelihood == 0.0


def test_explanation_beats_chance_on_held_out_runs(default_set: Trajectories) -> None:
    """Trained on 40 runs, the explanation of 18 others agrees with truth far above the
    majority-class rate (a broken pipeline, e.g. shuffled states, sits at or below it)."""
    train, test = default_set.subset(range(40)), default_set.subset(range(40, 58))
    model = BehaviourModel(random_state=3).fit(train)
    c = model.features_.spec_.window
    explained = model.explain(test)
    truth = np.concatenate([run.truth[c - 1 :] for run in test])  # type: ignore[index]
    labels = np.concatenate([e.interpreted_labels for e in explained])
    _, counts = np.unique(truth, return_counts=True)
    majority = counts.max() / counts.sum()
    assert np.mean(labels == truth) > majority + 0.15


def test_same_seed_same_model(default_set: Trajectories, default_model: BehaviourModel) -> None:
    again = BehaviourModel(random_state=1).fit(default_set)
    np.testing.assert_array_equal(again.map_.weights, default_model.map_.weights)
    np.testing.assert_array_equal(again.params_.transmat, default_model.params_.transmat)
    np.testing.assert_array_equal(again.params_.emissionprob, default_model.params_.emissionprob)
    with pytest.warns(ConvergenceWarning, match="stopped at max_iter=1"):
        other = BehaviourModel(random_state=2, max_iter=1).fit(default_set)
    assert not np.array_equal(other.map_.weights, default_model.map_.weights)


def test_save_load_gives_identical_explanations(
    tmp_path: Path, default_set: Trajectories, default_model: BehaviourModel
) -> None:
    folder = save_model(default_model, tmp_path / "model")
    assert sorted(p.name for p in folder.iterdir()) == ["arrays.npz", "model.json"]
    loaded = load_model(folder)
    runs = default_set.subset([3, 4])
    for a, b in zip(default_model.explain(runs), loaded.explain(runs), strict=True):
        np.testing.assert_array_equal(a.states, b.states)
        np.testing.assert_array_equal(a.labels, b.labels)
        np.testing.assert_array_equal(a.interpreted_labels, b.interpreted_labels)
        np.testing.assert_array_equal(a.filtered_probability, b.filtered_probability)
        assert a.log_likelihood == b.log_likelihood
    assert loaded.score(runs) == default_model.score(runs)
    # saving the loaded model gives the same files
    again = save_model(loaded, tmp_path / "again")
    assert (again / "model.json").read_text() == (folder / "model.json").read_text()


def _saved(tmp_path: Path, model: BehaviourModel) -> Path:
    return save_model(model, tmp_path / "m")


def test_tampered_model_files_are_refused(tmp_path: Path, default_model: BehaviourModel) -> None:
    folder = _saved(tmp_path, default_model)
    meta = json.loads((folder / "model.json").read_text())

    meta["schema_version"] = 99
    (folder / "model.json").write_text(json.dumps(meta))
    with pytest.raises(ModelFileError, match="schema version 99 is not supported"):
        load_model(folder)

    meta["schema_version"] = 1
    meta["format"] = "something-else"
    (folder / "model.json").write_text(json.dumps(meta))
    with pytest.raises(ModelFileError, match="not an introspect model file"):
        load_model(folder)

    folder = _saved(tmp_path, default_model)
    with np.load(folder / "arrays.npz") as npz:
        arrays = dict(npz)
    arrays["transmat"] = arrays["transmat"] * 1.5
    np.savez(folder / "arrays.npz", **arrays)
    with pytest.raises(ModelFileError, match="rows"):
        load_model(folder)

    arrays["transmat"] = arrays["transmat"][:-1]
    np.savez(folder / "arrays.npz", **arrays)
    with pytest.raises(ModelFileError, match=r"array 'transmat' has shape"):
        load_model(folder)

    folder = _saved(tmp_path, default_model)
    data = (folder / "arrays.npz").read_bytes()
    (folder / "arrays.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFileError, match="unreadable or truncated"):
        load_model(folder)

    with pytest.raises(ModelFileError, match="not a model folder"):
        load_model(tmp_path / "nowhere")


def test_nan_in_model_file_is_refused(tmp_path: Path, default_model: BehaviourModel) -> None:
    folder = _saved(tmp_path, default_model)
    with np.load(folder / "arrays.npz") as npz:
        arrays = dict(npz)
    arrays["feature_mean"] = arrays["feature_mean"].copy()
    arrays["feature_mean"][0] = np.nan
    np.savez(folder / "arrays.npz", **arrays)
    with pytest.raises(ModelFileError, match="feature_mean' holds NaN"):
        load_model(folder)


def test_unfitted_model() -> None:
    with pytest.raises(NotFittedError):
        BehaviourModel().explain(None)  # type: ignore[arg-type]


def test_partitioned_em_equals_one_piece(default_set: Trajectories) -> None:
    runs = default_set.subset(range(8))
    items = {"map_dim": 12, "random_state": 5, "field_levels": 0}
    whole = BehaviourModel(**items, em_precision="float64").fit(runs)  # as the partitions
    parts = BehaviourModel(**items, em_partition_steps=600).fit(runs)
    assert parts.n_iter_ == whole.n_iter_
    np.testing.assert_allclose(parts.params_.transmat, whole.params_.transmat, atol=1e-12)
    np.testing.assert_allclose(parts.params_.emissionprob, whole.params_.emissionprob, atol=1e-12)


def test_partitioned_em_with_the_field_levels_equals_one_piece(default_set: Trajectories) -> None:
    """The default model (levels, κ) fitted over partitions is the one-piece fit to rounding."""
    runs = default_set.subset(range(8))
    settings = {"map_dim": 12, "random_state": 5}
    whole = BehaviourModel(**settings, em_precision="float64").fit(runs)  # as the partitions
    parts = BehaviourModel(**settings, em_partition_steps=600).fit(runs)
    assert whole.levels_ is not None
    assert parts.levels_ is not None
    assert parts.n_iter_ == whole.n_iter_
    np.testing.assert_allclose(parts.log_likelihoods_, whole.log_likelihoods_, rtol=1e-12)
    np.testing.assert_allclose(parts.params_.transmat, whole.params_.transmat, atol=1e-12)
    np.testing.assert_allclose(parts.params_.emissionprob, whole.params_.emissionprob, atol=1e-12)
    np.testing.assert_allclose(parts.levels_.emissionprob, whole.levels_.emissionprob, atol=1e-12)
    np.testing.assert_array_equal(parts.levels_.edges, whole.levels_.edges)
    test = default_set.subset([9])
    assert [e.states.tolist() for e in parts.explain(test)] == [
        e.states.tolist() for e in whole.explain(test)
    ]


def test_map_trains_for_a_budget_of_updates_by_default(default_set: Trajectories) -> None:
    runs = default_set.subset(range(6))
    fast = {"map_dim": 8, "max_iter": 1, "random_state": 3}
    with pytest.warns(ConvergenceWarning):
        default = BehaviourModel(**fast).fit(runs)
    with pytest.warns(ConvergenceWarning):
        budget = BehaviourModel(**fast, map_updates=MAP_UPDATES_PER_CELL * 64).fit(runs)
    with pytest.warns(ConvergenceWarning):
        passes = BehaviourModel(**fast, map_passes=2).fit(runs)
    np.testing.assert_array_equal(default.map_.weights, budget.map_.weights)
    assert not np.array_equal(default.map_.weights, passes.map_.weights)
    with pytest.raises(ConfigError, match="map_passes or map_updates, not both"):
        BehaviourModel(map_passes=3, map_updates=100).fit(runs)


def test_posterior_interpretation_reads_nomark_substates_by_observer_labels(
    default_set: Trajectories,
) -> None:
    runs = default_set.subset(range(10))
    model = BehaviourModel(map_dim=10, tol=1e-3, random_state=2).fit(runs)
    structural = BehaviourModel(map_dim=10, tol=1e-3, random_state=2, interpret="structure").fit(
        runs
    )
    space = model.state_space_
    ladders = model.ladders(runs)
    X, lengths = wrap_histories(
        model.evidence_items(ladders), ladders.lengths, model.map_.n_evidence
    )
    # independent reading: one posterior pass over all histories, masks built per window
    weights = model.frame_weights(ladders, X)  # the field levels' share of the frames
    gamma = posteriors(model.params_, X, lengths, weights=weights).smoothed
    is_window = np.ones(X.shape[0], dtype=bool)
    is_window[np.cumsum(lengths) - 1] = False
    is_window[np.cumsum(lengths) - lengths] = False
    gamma = gamma[is_window]
    nomark = space.label_set.index(NOMARK)
    expected = structural.interpretation_.copy()
    for s in np.flatnonzero(space.ab == nomark):
        mass = [
            gamma[ladders.labels == lab, s].sum() if lab != nomark else 0.0
            for lab in range(len(space.label_set.all))
        ]
        if sum(mass) > 0:
            expected[s] = int(np.argmax(mass))
    np.testing.assert_array_equal(model.interpretation_, expected)
    assert np.any(model.interpretation_ != structural.interpretation_)
    labelled = space.ab != nomark
    np.testing.assert_array_equal(model.interpretation_[labelled], space.ab[labelled])
    chunked = posterior_interpretation(
        model.params_,
        X,
        lengths,
        ladders.labels,
        space,
        structural.interpretation_,
        100,
        weights=weights,
    )
    np.testing.assert_array_equal(chunked, model.interpretation_)
    assert model.levels_ is not None
    codes = wrap_codes(model.levels_.codes(ladders.zscores), ladders.lengths)
    by_group = posterior_interpretation(
        model.params_, X, lengths, ladders.labels, space, structural.interpretation_, 100,
        levels=model.levels_, level_codes=codes,
    )  # fmt: skip
    np.testing.assert_array_equal(by_group, model.interpretation_)
    with pytest.raises(ConfigError, match="unknown interpret 'vote'"):
        BehaviourModel(interpret="vote").fit(runs)


@pytest.mark.filterwarnings("ignore::introspect.errors.ConvergenceWarning")
def test_logs_without_observer_labels_warn_that_every_state_is_nomark(
    default_set: Trajectories,
) -> None:
    part = default_set.subset(range(6))
    unlabelled = dataclasses.replace(
        part,
        runs=tuple(
            dataclasses.replace(r, labels=np.full(r.labels.shape, NOMARK)) for r in part.runs
        ),
    )
    settings = {"random_state": 0, "map_dim": 8, "max_iter": 3}
    with pytest.warns(DataWarning, match="no training window carries an observer label"):
        model = BehaviourModel(**settings).fit(unlabelled)
    names = model.state_space_.names
    assert all(n.startswith(("nomark", "s_")) for n in names)
    with warnings.catch_warnings():
        warnings.simplefilter("error", DataWarning)
        BehaviourModel(**settings).fit(part)  # labelled: no such warning


def test_single_precision_em_gives_the_double_precision_model(default_set: Trajectories) -> None:
    """The default float32 E-step: the float64 model to float32 rounding, the same paths."""
    runs = default_set.subset(range(10))
    settings = {"map_dim": 14, "random_state": 2}
    single = BehaviourModel(**settings).fit(runs)
    double = BehaviourModel(**settings, em_precision="float64").fit(runs)
    assert single.em_precision == "float32"
    assert single.n_iter_ == double.n_iter_
    np.testing.assert_allclose(single.log_likelihoods_, double.log_likelihoods_, rtol=1e-6)
    np.testing.assert_allclose(single.params_.transmat, double.params_.transmat, atol=1e-4)
    assert single.levels_ is not None
    assert double.levels_ is not None
    np.testing.assert_allclose(single.levels_.emissionprob, double.levels_.emissionprob, atol=1e-4)
    test = default_set.subset([11, 12])
    same = [
        np.mean(a.states == b.states)
        for a, b in zip(single.explain(test), double.explain(test), strict=True)
    ]
    assert min(same) >= 0.99
    with pytest.raises(ConfigError, match="unknown E-step precision"):
        BehaviourModel(em_precision="half").fit(runs)
