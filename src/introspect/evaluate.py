"""Held-out evaluation of explanations (design §7; the paper's lost §6), with baselines.

The protocol: k-fold cross-validation *by trajectory*, so a model is only ever scored on
runs it did not see. For each fold and seed a method is fitted on the training runs and
explains the test runs; its per-window explanation is compared with the ground truth
(accuracy, macro-F1, confusion matrix; strict and interpreted, design §7) and with the
observer's labels where present. Methods:

``introspect``   our defaults (the paper's pipeline with the project's decisions)
``paper``        the paper's literal recipe: ν = 1 (radius ⌈H/C⌉), κ = 1 (unsupervised EM)
``no_split``     our defaults without state splitting
``kmeans``       evidence items by k-means with the same |ξ| as the map found in that fold
``gaussian_hmm`` hmmlearn's diagonal GaussianHMM on the feature vectors with |Ψ| states,
                 each state mapped to its majority observer label on the training runs
``ceiling``      a supervised HMM whose states are the truth labels, counted from the
                 training runs' truth over the same evidence items

Nothing here knows the task: labels come from the data's label set.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from .codebook import wrap_histories
from .errors import ConfigError, InputError
from .features import Ladders, shared_windows
from .hmm import HMMParams, decode
from .labels import NOMARK
from .levels import FieldLevels, wrap_codes
from .model import BehaviourModel
from .trajectories import Trajectories

__all__ = [
    "METHODS",
    "EvaluationResult",
    "WindowScores",
    "evaluate",
    "kfold_runs",
    "merge_results",
    "score_windows",
    "seed_stability",
]

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

METHODS = ("introspect", "items", "paper", "no_split", "kmeans", "gaussian_hmm", "ceiling")
"""``items`` is the pipeline with the paper's observation model, the evidence item alone
(``field_levels = 0``) on the same map; ``paper`` is the paper's literal recipe."""


def kfold_runs(ids: Sequence[str], k: int, seed: int) -> list[tuple[list[str], list[str]]]:
    """Split run ids into ``k`` folds (shuffled by ``seed``); returns (train, test) pairs."""
    if k < 2:
        raise ConfigError(f"cross-validation needs at least 2 folds; got {k}")
    if len(ids) < k:
        raise InputError(f"{len(ids)} runs cannot be split into {k} folds; use fewer folds")
    order = np.random.default_rng(seed).permutation(len(ids))
    folds = np.array_split(order, k)
    out = []
    for f in folds:
        test = [ids[i] for i in sorted(f)]
        train = [ids[i] for i in sorted(set(order) - set(f))]
        out.append((train, test))
    return out


@dataclass(frozen=True)
class WindowScores:
    """Agreement of one method's per-window explanation with truth and observer labels."""

    accuracy: float
    macro_f1: float
    accuracy_interpreted: float
    macro_f1_interpreted: float
    observer_agreement: float
    n_windows: int
    confusion: IntArray  # (n_labels, n_labels): rows truth, columns interpreted label


def _macro_f1(truth: IntArray, predicted: IntArray, classes: IntArray) -> float:
    scores = []
    for c in classes:
        tp = np.sum((truth == c) & (predicted == c))
        fp = np.sum((truth != c) & (predicted == c))
        fn = np.sum((truth == c) & (predicted != c))
        denom = 2 * tp + fp + fn
        scores.append(2 * tp / denom if denom else 0.0)
    return float(np.mean(scores)) if scores else float("nan")


def score_windows(
    truth: IntArray,
    strict: IntArray,
    interpreted: IntArray,
    observer: IntArray,
    n_labels: int,
    nomark: int,
) -> WindowScores:
    """Scores of one explanation; every argument is a label index per window.

    Macro-F1 averages over the truth classes present in ``truth``; the observer
    agreement is over windows whose sequence-vector label is not ``nomark``.
    """
    classes = np.unique(truth[truth >= 0])
    marked = observer != nomark
    confusion = np.zeros((n_labels, n_labels), dtype=np.int64)
    valid = (truth >= 0) & (interpreted >= 0)
    np.add.at(confusion, (truth[valid], interpreted[valid]), 1)
    return WindowScores(
        accuracy=float(np.mean(strict == truth)),
        macro_f1=_macro_f1(truth, strict, classes),
        accuracy_interpreted=float(np.mean(interpreted == truth)),
        macro_f1_interpreted=_macro_f1(truth, interpreted, classes),
        observer_agreement=float(np.mean(interpreted[marked] == observer[marked]))
        if marked.any()
        else float("nan"),
        n_windows=int(truth.shape[0]),
        confusion=confusion,
    )


@dataclass(frozen=True)
class _Outcome:
    strict: IntArray
    interpreted: IntArray
    evidence: IntArray | None
    log_likelihood: float
    n_evidence: int
    n_states: int
    failed: bool = False  # the method gave no explanation (the peer's EM broke down)


def _explain_with(model: BehaviourModel, test: Trajectories) -> _Outcome:
    # the explanation's states and log-likelihood, without its probabilities
    decoded = model.window_states(test)
    space = model.state_space_
    return _Outcome(
        space.ab[decoded.states].astype(np.int64),
        model.interpretation_[decoded.states].astype(np.int64),
        decoded.evidence,
        decoded.log_likelihood / max(decoded.states.shape[0], 1),
        model.map_.n_evidence,
        space.n_states,
    )


def _gaussian_hmm(
    reference: BehaviourModel, train: Trajectories, test: Trajectories, seed: int
) -> _Outcome:
    from hmmlearn.hmm import GaussianHMM  # the peer library of baseline (c)

    a, b = reference.ladders(train), reference.ladders(test)
    n_states = reference.state_space_.n_states - 2
    # Unit-length feature vectors have small per-field variances; hmmlearn's default
    # min_covar (1e-3) lets components collapse and its EM then returns NaN parameters.
    # Its scaled recursions give the log-space ones' log-likelihoods (to 1e-12) in less
    # than half the time.
    hmm = GaussianHMM(
        n_components=n_states,
        covariance_type="diag",
        n_iter=50,
        min_covar=1e-2,
        random_state=seed,
        implementation="scaling",
        # A state EM stops visiting gets an all-zero row, which hmmlearn's predict then
        # refuses; a thousandth of a count per entry (a Dirichlet prior) keeps rows valid.
        startprob_prior=1.001,
        transmat_prior=1.001,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # hmmlearn warns on degenerate components
        try:
            hmm.fit(a.vectors, a.lengths)
            states_train = hmm.predict(a.vectors, a.lengths)
            states_test = hmm.predict(b.vectors, b.lengths)
            log_likelihood = float(hmm.score(b.vectors, b.lengths)) / max(b.vectors.shape[0], 1)
        except ValueError:  # the peer's EM diverged: record a failed fit, not a crash
            missing = np.full(b.vectors.shape[0], -1, dtype=np.int64)
            return _Outcome(missing, missing, None, float("nan"), 0, n_states, failed=True)
    nomark = train.label_set.index(NOMARK)
    n_labels = len(train.label_set.all)
    marked = a.labels != nomark
    fallback = (
        int(np.bincount(a.labels[marked], minlength=n_labels).argmax()) if marked.any() else nomark
    )
    mapping = np.full(n_states, fallback, dtype=np.int64)
    for s in range(n_states):
        here = marked & (states_train == s)
        if here.any():
            mapping[s] = int(np.bincount(a.labels[here], minlength=n_labels).argmax())
    predicted = mapping[states_test]
    return _Outcome(predicted, predicted, None, log_likelihood, 0, n_states)


def _ceiling(reference: BehaviourModel, train: Trajectories, test: Trajectories) -> _Outcome:
    """A supervised HMM on the same observations, states = truth labels (counted).

    The same evidence items and, if ``reference`` has them, the same field levels with
    its weights: each label's level distributions are counted like its items'.
    """
    a, b = reference.ladders(train), reference.ladders(test)
    if a.truth is None or b.truth is None:
        raise InputError("the supervised ceiling needs a 'truth' column in the logs")
    n_labels = len(train.label_set.all)
    m = reference.map_.n_evidence
    ev_a, ev_b = reference.evidence_items(a), reference.evidence_items(b)
    # states [start, labels..., end]; symbols [items..., e_start, e_end]
    n = n_labels + 2
    trans = np.full((n, n), 1e-3)
    emit = np.full((n, m + 2), 1e-3)
    trans[:, 0] = 0.0
    trans[-1] = 0.0
    trans[-1, -1] = 1.0
    trans[0, -1] = 0.0
    emit[1:-1, m:] = 0.0
    emit[0] = 0.0
    emit[0, m] = 1.0
    emit[-1] = 0.0
    emit[-1, m + 1] = 1.0
    for k in range(a.lengths.shape[0]):
        sl = a.run_slice(k)
        t, e = a.truth[sl] + 1, ev_a[sl]
        trans[0, t[0]] += 1
        np.add.at(trans, (t[:-1], t[1:]), 1)
        trans[t[-1], -1] += 1
        np.add.at(emit, (t, e), 1)
    trans /= trans.sum(axis=1, keepdims=True)
    emit /= emit.sum(axis=1, keepdims=True)
    start = np.zeros(n)
    start[0] = 1.0
    params = HMMParams(start, trans, emit)
    X, lengths = wrap_histories(ev_b, b.lengths, m)
    weights = None
    if reference.levels_ is not None:
        levels = _counted_levels(reference.levels_, a, n)
        codes = wrap_codes(levels.codes(b.zscores), b.lengths)
        weights = levels.frame_weights(emit.T, X, codes)
    decoded = decode(params, X, lengths, weights=weights)
    states = np.concatenate([p[1:-1] for p in decoded.paths()]) - 1
    return _Outcome(states, states, ev_b, float("nan"), m, n)


def _counted_levels(reference: FieldLevels, train: Ladders, n_states: int) -> FieldLevels:
    """Level distributions of states [start, labels..., end] counted from the truth."""
    assert train.truth is not None
    codes = reference.codes(train.zscores)
    n_fields, n_levels = codes.shape[1], reference.n_levels
    counts = np.full((n_fields, n_states, n_levels), 1e-3)
    for f in range(n_fields):
        np.add.at(counts[f], (train.truth + 1, codes[:, f]), 1.0)
    phi = counts / counts.sum(axis=2, keepdims=True)
    return FieldLevels(reference.edges, phi, reference.weight, reference.item_weight)


@dataclass(frozen=True)
class EvaluationResult:
    """One row per (method, grid size, splitting, seed, fold), plus summaries."""

    table: pd.DataFrame
    confusion: dict[str, IntArray]
    labels: tuple[str, ...]

    def summary(self) -> pd.DataFrame:
        """Mean and sd over seeds (of the fold-averaged metrics) per method and setting."""
        metrics = [
            "accuracy",
            "macro_f1",
            "accuracy_interpreted",
            "macro_f1_interpreted",
            "observer_agreement",
            "log_likelihood",
            "n_evidence",
            "n_states",
        ]
        keys = ["method", "map_dim", "split"]
        per_seed = self.table.groupby([*keys, "seed"], dropna=False)[metrics].mean()
        out = per_seed.groupby(keys, dropna=False).agg(["mean", "std"])
        out.columns = ["_".join(map(str, col)) for col in out.columns]
        return out.reset_index()


def _run_task(
    runs: Trajectories,
    folds: list[tuple[list[str], list[str]]],
    params: dict[str, Any],
    methods: tuple[str, ...],
    sizes: tuple[int, ...],
    splits: tuple[bool, ...],
    seed: int,
    fold: int,
) -> list[list[dict[str, Any]]]:
    """Every method at each of ``sizes`` for one (seed, fold): the rows of each size.

    The sizes share the fold's runs, so each run's window features are computed once
    (:func:`~introspect.features.shared_windows`).
    """
    train_ids, test_ids = folds[fold]
    train, test = runs.subset(train_ids), runs.subset(test_ids)
    with shared_windows():
        return [
            _run_point(train, test, params, methods, size, splits, seed, fold) for size in sizes
        ]


def _run_point(
    train: Trajectories,
    test: Trajectories,
    params: dict[str, Any],
    methods: tuple[str, ...],
    map_dim: int,
    splits: tuple[bool, ...],
    seed: int,
    fold: int,
) -> list[dict[str, Any]]:
    """Every method at one (grid size, seed, fold), for each splitting setting.

    One map serves every splitting setting and the ``no_split`` baseline, and one set of
    k-means items both ``kmeans`` rows: :meth:`BehaviourModel.refit_states` redoes only
    the stages after the evidence, which is what a fresh fit with the same seed would do.
    """
    label_set = train.label_set
    nomark = label_set.index(NOMARK)
    n_labels = len(label_set.all)
    rows: list[dict[str, Any]] = []

    base = {**params, "map_dim": map_dim, "random_state": seed}
    first = BehaviourModel(**{**base, "split": splits[0]}).fit(train)
    ladders = first.ladders(test)
    if ladders.truth is None:
        raise InputError("evaluation needs a 'truth' column in the logs")
    truth, observer = ladders.truth, ladders.labels
    by_split: dict[bool, BehaviourModel] = {splits[0]: first}
    kmeans_by_split: dict[bool, BehaviourModel] = {}
    items_by_split: dict[tuple[str, bool], BehaviourModel] = {}

    def on_map(split: bool) -> BehaviourModel:
        if split not in by_split:
            by_split[split] = first.refit_states(train, split=split)
        return by_split[split]

    def on_kmeans(split: bool) -> BehaviourModel:
        if not kmeans_by_split:
            kmeans_by_split[split] = BehaviourModel(
                **{
                    **base,
                    "split": split,
                    "evidence": "kmeans",
                    "n_evidence": first.map_.n_evidence,
                }
            ).fit(train)
        elif split not in kmeans_by_split:
            kmeans_by_split[split] = next(iter(kmeans_by_split.values())).refit_states(
                train, split=split
            )
        return kmeans_by_split[split]

    def record(method: str, split: bool, outcome: _Outcome) -> None:
        s = score_windows(truth, outcome.strict, outcome.interpreted, observer, n_labels, nomark)
        if outcome.failed:  # a failed fit has no scores, not scores of 0
            nan = float("nan")
            s = replace(s, accuracy=nan, macro_f1=nan, accuracy_interpreted=nan,
                        macro_f1_interpreted=nan, observer_agreement=nan)  # fmt: skip
        rows.append(
            {
                "method": method,
                "map_dim": map_dim,
                "split": split,
                "seed": seed,
                "fold": fold,
                "accuracy": s.accuracy,
                "macro_f1": s.macro_f1,
                "accuracy_interpreted": s.accuracy_interpreted,
                "macro_f1_interpreted": s.macro_f1_interpreted,
                "observer_agreement": s.observer_agreement,
                "log_likelihood": outcome.log_likelihood,
                "n_evidence": outcome.n_evidence,
                "n_states": outcome.n_states,
                "n_windows": s.n_windows,
                "confusion": s.confusion,
                "evidence": outcome.evidence,
            }
        )

    def outcome(method: str, split: bool) -> _Outcome:
        if method == "introspect":
            return _explain_with(on_map(split), test)
        if method == "items":
            key = ("items", split)
            if key not in items_by_split:
                items_by_split[key] = first.refit_states(train, split=split, field_levels=0)
            return _explain_with(items_by_split[key], test)
        if method == "paper":
            paper = {**base, "split": split, "peak_exponent": 1.0, "kappa": 1.0, "field_levels": 0}
            return _explain_with(BehaviourModel(**paper).fit(train), test)
        if method == "no_split":
            return _explain_with(on_map(False), test)
        if method == "kmeans":
            return _explain_with(on_kmeans(split), test)
        if method == "gaussian_hmm":
            return _gaussian_hmm(on_map(split), train, test, seed)
        return _ceiling(on_map(split), train, test)

    for split in splits:
        for method in methods:
            record(method, split, outcome(method, split))
    return rows


def _pieces(
    tasks: list[tuple[int, int]], sizes: list[int], n_workers: int
) -> list[tuple[tuple[int, int], tuple[int, ...]]]:
    """The sweep's work: (seed, fold) tasks with the indices of their grid sizes.

    A task runs all its sizes so that they share the fold's window features. The last
    ``n_workers`` tasks are cut into one piece per size, the largest maps first, so the
    workers finish together instead of one waiting out a whole task alone.
    """
    every = tuple(range(len(sizes)))
    if n_workers < 2 or len(sizes) < 2:
        return [(task, every) for task in tasks]
    split_from = max(len(tasks) - n_workers, 0)
    whole = [(task, every) for task in tasks[:split_from]]
    by_cost = sorted(every, key=lambda i: -sizes[i])
    return whole + [(task, (i,)) for i in by_cost for task in tasks[split_from:]]


def _at(sizes: list[int], piece: tuple[int, ...]) -> tuple[int, ...]:
    """The grid sizes a piece of :func:`_pieces` names by index."""
    return tuple(sizes[i] for i in piece)


def evaluate(
    runs: Trajectories,
    *,
    folds: int = 5,
    seeds: Iterable[int] = (0,),
    sizes: Iterable[int] = (30,),
    splitting: Iterable[bool] = (True,),
    methods: Sequence[str] = METHODS,
    params: dict[str, Any] | None = None,
    fold_seed: int = 0,
    n_jobs: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> EvaluationResult:
    """Cross-validate ``methods`` over grid sizes × splitting × seeds × folds.

    Parameters
    ----------
    runs : Trajectories
        Logs with a ``truth`` column.
    folds : int
        k of the k-fold split by trajectory (the same folds for every seed).
    seeds, sizes, splitting : iterables
        The sweep (the paper's Fig. 19 is sizes 15–45 × 20 seeds × splitting on/off).
    methods : sequence of str
        Any of :data:`METHODS`, each run at every point of the sweep.
    params : dict, optional
        Further ``BehaviourModel`` parameters for every method.
    n_jobs : int
        Worker processes (joblib); every task is seeded, so results do not depend on it.
    progress : callable(done, total), optional
        Called as each piece of work finishes, with the sweep's points (seed, fold, grid
        size) done so far and in all.
    """
    from joblib import Parallel, delayed, effective_n_jobs

    if not runs.has_truth:
        raise InputError("evaluation needs a 'truth' column in every run")
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ConfigError(f"unknown methods {unknown}; valid methods are {list(METHODS)}")
    params = dict(params or {})
    for fixed in ("map_dim", "split", "random_state"):
        params.pop(fixed, None)
    split_folds = kfold_runs(list(runs.ids), folds, fold_seed)
    sizes, splitting, seeds = list(sizes), list(splitting), list(seeds)
    splits = tuple(dict.fromkeys(bool(s) for s in splitting))
    tasks = [(seed, fold) for seed in seeds for fold in range(folds)]
    pieces = _pieces(tasks, sizes, effective_n_jobs(n_jobs))
    total, done = len(tasks) * len(sizes), 0
    run_task = delayed(_run_task)
    jobs = (
        run_task(runs, split_folds, params, tuple(methods), _at(sizes, piece), splits, *task)
        for task, piece in pieces
    )
    runner = Parallel(n_jobs=n_jobs, return_as="generator")
    by_point: dict[tuple[int, int, int], list[dict[str, Any]]] = {}
    for (task, piece), result in zip(pieces, runner(jobs), strict=True):
        by_point.update({(*task, i): rows for i, rows in zip(piece, result, strict=True)})
        done += len(piece)
        if progress is not None:
            progress(done, total)
    # rows by size, then seed, then fold
    rows = [row for i in range(len(sizes)) for task in tasks for row in by_point[(*task, i)]]
    table = pd.DataFrame(rows)
    confusion: dict[str, IntArray] = {}
    for method, group in table.groupby("method"):
        confusion[str(method)] = np.sum(np.stack(list(group["confusion"])), axis=0)
    return EvaluationResult(
        table=table.drop(columns=["confusion"]),
        confusion=confusion,
        labels=runs.label_set.all,
    )


def merge_results(results: Sequence[EvaluationResult]) -> EvaluationResult:
    """One result from several evaluations of the same runs (rows stacked, confusions added)."""
    if not results:
        raise ConfigError("nothing to merge: no evaluation was run")
    table = pd.concat([r.table for r in results], ignore_index=True)
    key = ["method", "map_dim", "split", "seed", "fold"]
    table = table.drop_duplicates(subset=key, keep="first").reset_index(drop=True)
    confusion: dict[str, IntArray] = {}
    for r in results:
        for method, matrix in r.confusion.items():
            confusion.setdefault(method, matrix)
    return EvaluationResult(table=table, confusion=confusion, labels=results[0].labels)


def seed_stability(table: pd.DataFrame, method: str = "introspect") -> float:
    """Mean adjusted Rand index between seeds' evidence assignments of the same windows."""
    from sklearn.metrics import adjusted_rand_score

    rows = table[(table["method"] == method) & table["evidence"].notna()]
    scores = []
    for _, group in rows.groupby(["map_dim", "split", "fold"]):
        assignments = list(group["evidence"])
        for i in range(len(assignments)):
            for j in range(i + 1, len(assignments)):
                scores.append(adjusted_rand_score(assignments[i], assignments[j]))
    return float(np.mean(scores)) if scores else float("nan")
