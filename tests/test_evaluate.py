"""The evaluation protocol: folds by trajectory, window scores, shared maps in a sweep."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from sklearn.metrics import accuracy_score, f1_score

from introspect.errors import ConfigError
from introspect.evaluate import _explain_with, _pieces, evaluate, kfold_runs, score_windows
from introspect.model import BehaviourModel
from introspect.simulate import simulate
from introspect.trajectories import Trajectories

SMALL = {"map_dim": 8, "tol": 1e-2}


@pytest.fixture(scope="module")
def runs() -> Trajectories:
    return simulate(n_runs=8, seed=3)


def test_folds_partition_the_runs_and_never_test_on_training_runs() -> None:
    ids = [f"run{i}" for i in range(11)]
    folds = kfold_runs(ids, 4, seed=5)
    tests = [set(test) for _, test in folds]
    assert sorted(x for t in tests for x in t) == sorted(ids)
    assert all(not (a & b) for i, a in enumerate(tests) for b in tests[i + 1 :])
    for train, test in folds:
        assert set(train) | set(test) == set(ids)
        assert not set(train) & set(test)
    assert kfold_runs(ids, 4, seed=5) == folds


def test_window_scores_match_scikit_learn() -> None:
    rng = np.random.default_rng(0)
    truth = rng.integers(0, 5, 400)
    strict = np.where(rng.random(400) < 0.6, truth, rng.integers(0, 6, 400))
    interpreted = np.where(rng.random(400) < 0.7, truth, rng.integers(0, 6, 400))
    observer = np.where(rng.random(400) < 0.5, truth, 5)
    s = score_windows(truth, strict, interpreted, observer, n_labels=6, nomark=5)
    classes = np.unique(truth)
    assert s.accuracy == pytest.approx(accuracy_score(truth, strict))
    assert s.accuracy_interpreted == pytest.approx(accuracy_score(truth, interpreted))
    assert s.macro_f1 == pytest.approx(
        f1_score(truth, strict, labels=classes, average="macro", zero_division=0)
    )
    assert s.macro_f1_interpreted == pytest.approx(
        f1_score(truth, interpreted, labels=classes, average="macro", zero_division=0)
    )
    marked = observer != 5
    assert s.observer_agreement == pytest.approx(np.mean(interpreted[marked] == observer[marked]))
    assert s.confusion.sum() == 400
    assert np.trace(s.confusion) == np.sum(interpreted == truth)


def test_refit_states_is_a_fresh_fit_that_reuses_the_map(runs: Trajectories) -> None:
    split = BehaviourModel(random_state=2, **SMALL).fit(runs)
    refit = split.refit_states(runs, split=False)
    fresh = BehaviourModel(random_state=2, split=False, **SMALL).fit(runs)
    assert refit.map_ is split.map_
    assert refit.split is False
    assert split.split is True
    assert refit.state_space_.n_states == fresh.state_space_.n_states
    for name in ("startprob", "transmat", "emissionprob"):
        np.testing.assert_array_equal(getattr(refit.params_, name), getattr(fresh.params_, name))
    np.testing.assert_array_equal(refit.interpretation_, fresh.interpretation_)
    assert refit.log_likelihoods_ == fresh.log_likelihoods_


def test_held_out_log_likelihood_is_the_models_score(runs: Trajectories) -> None:
    """The evaluation takes it from the explanation's posteriors, not a second pass."""
    train, test = runs.subset(list(runs.ids[:6])), runs.subset(list(runs.ids[6:]))
    model = BehaviourModel(random_state=4, **SMALL).fit(train)
    outcome = _explain_with(model, test)
    assert outcome.log_likelihood == pytest.approx(model.score(test), rel=1e-12)
    assert np.isfinite(outcome.log_likelihood)


class _NoNomarkCounts(BehaviourModel):
    """A study's variant: a code book that ignores unlabelled windows."""

    def _code_book_counts(self, evidence: np.ndarray, labels: np.ndarray) -> np.ndarray:
        counts = super()._code_book_counts(evidence, labels)
        counts[self.label_set_.index("nomark")] = 0
        return counts


def test_refit_states_keeps_a_subclass_and_its_code_book(runs: Trajectories) -> None:
    variant = _NoNomarkCounts(random_state=2, **SMALL).fit(runs)
    plain = BehaviourModel(random_state=2, **SMALL).fit(runs)
    refit = variant.refit_states(runs, split=False)
    assert type(refit) is _NoNomarkCounts
    nomark = runs.label_set.index("nomark")
    assert variant.state_space_.counts[nomark].sum() == 0
    assert refit.state_space_.counts[nomark].sum() == 0
    assert plain.state_space_.counts[nomark].sum() > 0


def test_refit_states_refuses_map_parameters(runs: Trajectories) -> None:
    model = BehaviourModel(random_state=2, **SMALL).fit(runs)
    with pytest.raises(ConfigError, match="map_dim"):
        model.refit_states(runs, map_dim=10)


def test_a_sweep_over_splitting_equals_one_run_per_setting(runs: Trajectories) -> None:
    settings = {"folds": 2, "seeds": (0,), "sizes": (8,), "params": {"tol": 1e-2}}
    methods = ("introspect", "no_split", "kmeans", "ceiling")
    both = evaluate(runs, splitting=(True, False), methods=methods, **settings).table
    for split in (True, False):
        alone = evaluate(runs, splitting=(split,), methods=methods, **settings).table
        mine = both[both["split"] == split].reset_index(drop=True)
        metrics = ["accuracy", "macro_f1", "accuracy_interpreted", "log_likelihood", "n_states"]
        assert list(mine["method"]) == list(alone["method"])
        assert list(mine["fold"]) == list(alone["fold"])
        for column in metrics:  # the ceiling has no log-likelihood (NaN)
            np.testing.assert_array_equal(mine[column], alone[column], err_msg=column)
    # the no_split baseline is the introspect model without splitting, on the same map
    no_split = both[(both["method"] == "no_split") & both["split"]]["accuracy"].to_numpy()
    plain = both[(both["method"] == "introspect") & ~both["split"]]["accuracy"].to_numpy()
    np.testing.assert_array_equal(no_split, plain)


def test_the_items_method_is_the_pipeline_without_field_levels(runs: Trajectories) -> None:
    settings = {"folds": 2, "seeds": (0,), "sizes": (8,), "splitting": (True,)}
    both = evaluate(runs, methods=("introspect", "items"), params={"tol": 1e-2}, **settings)
    items_off = evaluate(
        runs, methods=("introspect",), params={"tol": 1e-2, "field_levels": 0}, **settings
    )
    mine = both.table[both.table["method"] == "items"].reset_index(drop=True)
    for column in ["accuracy", "accuracy_interpreted", "log_likelihood", "n_states"]:
        np.testing.assert_array_equal(mine[column], items_off.table[column], err_msg=column)
    with_levels = both.table[both.table["method"] == "introspect"]["log_likelihood"]
    assert not np.array_equal(with_levels.to_numpy(), mine["log_likelihood"].to_numpy())


def test_a_sweep_over_sizes_and_seeds_equals_one_run_per_point(runs: Trajectories) -> None:
    settings = {"folds": 2, "methods": ("introspect",), "params": {"tol": 1e-2}}
    calls: list[tuple[int, int]] = []
    sweep = evaluate(
        runs, seeds=(0, 1), sizes=(6, 8), n_jobs=2, progress=lambda *c: calls.append(c), **settings
    ).table
    # the first two (seed, fold) tasks whole, the last two size by size
    assert calls == [(2, 8), (4, 8), (5, 8), (6, 8), (7, 8), (8, 8)]
    # rows by size, then seed, then fold, as if each point had been run alone
    assert list(zip(sweep["map_dim"], sweep["seed"], sweep["fold"], strict=True)) == [
        (size, seed, fold) for size in (6, 8) for seed in (0, 1) for fold in (0, 1)
    ]
    for (size, seed), mine in sweep.groupby(["map_dim", "seed"]):
        alone = evaluate(runs, seeds=(seed,), sizes=(size,), **settings).table
        for column in ["accuracy", "accuracy_interpreted", "log_likelihood", "n_evidence"]:
            np.testing.assert_array_equal(mine[column], alone[column], err_msg=column)


def test_the_last_tasks_are_cut_into_sizes_largest_first() -> None:
    tasks = [(seed, fold) for seed in range(3) for fold in range(2)]
    sizes = [20, 45, 30]
    pieces = _pieces(tasks, sizes, 2)
    assert pieces[:4] == [(task, (0, 1, 2)) for task in tasks[:4]]
    assert pieces[4:] == [
        ((2, 0), (1,)), ((2, 1), (1,)), ((2, 0), (2,)), ((2, 1), (2,)),
        ((2, 0), (0,)), ((2, 1), (0,)),
    ]  # fmt: skip
    points = [(task, i) for task, piece in pieces for i in piece]
    assert sorted(points) == sorted(itertools.product(tasks, range(3)))
    assert _pieces(tasks, sizes, 1) == [(task, (0, 1, 2)) for task in tasks]
    assert _pieces(tasks[:1], sizes, 4) == [((0, 0), (1,)), ((0, 0), (2,)), ((0, 0), (0,))]


def test_the_gaussian_hmm_baseline_explains_held_out_runs(runs: Trajectories) -> None:
    settings = {"folds": 2, "seeds": (0,), "sizes": (8,), "params": {"tol": 1e-2}}
    table = evaluate(runs, methods=("gaussian_hmm",), **settings).table
    assert table["accuracy"].notna().all()
    # better than guessing one label among the label set
    assert (table["accuracy"] > 1 / len(runs.label_set.all)).all()


def test_a_failed_peer_fit_scores_nan_not_zero(
    runs: Trajectories, monkeypatch: pytest.MonkeyPatch
) -> None:
    from hmmlearn.hmm import GaussianHMM

    def diverge(self: GaussianHMM, *args: object, **kwargs: object) -> GaussianHMM:
        raise ValueError("startprob_ must sum to 1 (got nan)")

    monkeypatch.setattr(GaussianHMM, "fit", diverge)
    settings = {"folds": 2, "seeds": (0,), "sizes": (8,), "params": {"tol": 1e-2}}
    table = evaluate(runs, methods=("introspect", "gaussian_hmm"), **settings).table
    peer = table[table["method"] == "gaussian_hmm"]
    assert peer["accuracy"].isna().all()
    assert peer["macro_f1_interpreted"].isna().all()
    assert table[table["method"] == "introspect"]["accuracy"].notna().all()


def test_the_ceiling_counts_the_field_levels_too(runs: Trajectories) -> None:
    """The ceiling's decoding, rebuilt by hand: counted δ, θ and φ, tempered frames, Viterbi."""
    from introspect.codebook import wrap_histories
    from introspect.evaluate import _ceiling
    from introspect.hmm import _kernels
    from introspect.levels import wrap_codes

    train, test = runs.subset(range(6)), runs.subset([6, 7])
    model = BehaviourModel(random_state=1, **SMALL).fit(train)
    levels = model.levels_
    assert levels is not None
    a, b = model.ladders(train), model.ladders(test)
    n_labels, m = len(train.label_set.all), model.map_.n_evidence
    n = n_labels + 2
    states_a = a.truth + 1
    trans = np.full((n, n), 1e-3)
    trans[:, 0] = 0.0
    trans[-1], trans[0, -1] = 0.0, 0.0
    trans[-1, -1] = 1.0
    emit = np.full((n, m + 2), 1e-3)
    emit[1:-1, m:] = 0.0
    emit[0], emit[-1] = 0.0, 0.0
    emit[0, m], emit[-1, m + 1] = 1.0, 1.0
    items_a = model.evidence_items(a)
    for k in range(len(a.lengths)):
        t = states_a[a.run_slice(k)]
        trans[0, t[0]] += 1
        for i, j in itertools.pairwise(t):
            trans[i, j] += 1
        trans[t[-1], -1] += 1
        for s, e in zip(t, items_a[a.run_slice(k)], strict=True):
            emit[s, e] += 1
    trans /= trans.sum(axis=1, keepdims=True)
    emit /= emit.sum(axis=1, keepdims=True)
    codes_a = levels.codes(a.zscores)
    phi = np.stack(
        [
            np.stack(
                [
                    np.bincount(codes_a[states_a == s, f], minlength=levels.n_levels) + 1e-3
                    for s in range(n)
                ]
            )
            for f in range(codes_a.shape[1])
        ]
    )
    phi /= phi.sum(axis=2, keepdims=True)
    X, lengths = wrap_histories(model.evidence_items(b), b.lengths, m)
    codes_b = wrap_codes(levels.codes(b.zscores), b.lengths)
    with np.errstate(divide="ignore"):
        log_f = levels.weight * (levels.item_weight * np.log(emit.T[X]))
        for f in range(codes_b.shape[1]):
            seen = codes_b[:, f] >= 0
            log_f[seen] += levels.weight * np.log(phi[f][:, codes_b[seen, f]].T)
        log_a, log_pi = np.log(trans), np.log(np.eye(n)[0])
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    expected = np.concatenate(
        [
            _kernels.viterbi(log_pi, log_a, log_f[offsets[k] : offsets[k + 1]])[1][1:-1] - 1
            for k in range(len(lengths))
        ]
    )
    np.testing.assert_array_equal(_ceiling(model, train, test).strict, expected)
