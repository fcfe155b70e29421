"""The trees' arrays and kernel against scikit-learn's own prediction, and bad arrays."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.ensemble import HistGradientBoostingClassifier

from introspect.errors import ModelFileError
from introspect.trees import TREE_ARRAYS, TreeEnsemble, from_histgradientboosting


def _data(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    x = rng.normal(size=(n, 6))
    x[::7, 2] = np.nan  # missing values in training, for the missing-left rule
    y = (x[:, 0] + np.nan_to_num(x[:, 2], nan=1.0) - 0.5 * x[:, 3] ** 2 > 0.3) ^ (
        rng.random(n) < 0.1
    )
    return x, y


@pytest.mark.parametrize(("trees", "leaves", "rate"), [(1, 2, 0.1), (40, 15, 0.1), (120, 31, 0.05)])
def test_the_kernel_equals_scikit_learns_decision(trees: int, leaves: int, rate: float) -> None:
    rng = np.random.default_rng(trees)
    x, y = _data(rng, 4000)
    clf = HistGradientBoostingClassifier(
        max_iter=trees, max_leaf_nodes=leaves, learning_rate=rate, early_stopping=False,
        random_state=3,
    ).fit(x, y)  # fmt: skip
    ensemble = from_histgradientboosting(clf)
    assert ensemble.n_trees == trees
    probe = rng.normal(size=(3000, 6)) * 2
    probe[::5, 2] = np.nan  # a feature with missing values in training
    probe[::3, 4] = np.nan  # one without: scikit-learn sends them as it decided in the fit
    probe[::11, 0] = np.inf
    probe[::13, 1] = -np.inf
    probe[:50] = x[:50]  # training rows, exactly at some thresholds' bins
    np.testing.assert_array_equal(ensemble.decision(probe), clf.decision_function(probe))


def test_a_tree_reaches_the_leaf_its_splits_say() -> None:
    # one tree by hand: x0 <= 1 (missing left) -> [x1 <= -2 -> 10 | 20], else 30
    ensemble = TreeEnsemble(
        roots=np.array([0]),
        feature=np.array([0, 1, 0, 0, 0]),
        threshold=np.array([1.0, -2.0, 0.0, 0.0, 0.0]),
        missing_left=np.array([True, False, False, False, False]),
        left=np.array([1, 3, -1, -1, -1]),
        right=np.array([2, 4, -1, -1, -1]),
        value=np.array([0.0, 0.0, 30.0, 10.0, 20.0]),
        baseline=0.5,
    )
    rows = np.array([[1.0, -2.0], [1.0, -1.9], [1.01, -5.0], [np.nan, -3.0], [0.0, np.nan]])
    np.testing.assert_array_equal(ensemble.decision(rows), [10.5, 20.5, 30.5, 10.5, 20.5])


def _fitted() -> TreeEnsemble:
    x, y = _data(np.random.default_rng(0), 2000)
    clf = HistGradientBoostingClassifier(max_iter=5, max_leaf_nodes=7, random_state=0)
    return from_histgradientboosting(clf.fit(x, y))


def test_arrays_round_trip() -> None:
    ensemble = _fitted()
    back = TreeEnsemble.from_arrays(ensemble.to_arrays(), n_features=6)
    probe = np.random.default_rng(1).normal(size=(500, 6))
    np.testing.assert_array_equal(back.decision(probe), ensemble.decision(probe))
    assert sorted(ensemble.to_arrays()) == sorted(TREE_ARRAYS)


def _broken(name: str) -> dict[str, np.ndarray]:
    arrays = {k: v.copy() for k, v in _fitted().to_arrays().items()}
    split = int(np.flatnonzero(arrays["tree_left"] != -1)[1])
    if name == "backward child":
        arrays["tree_left"][split] = 0  # a cycle: the kernel would never stop
    elif name == "child in the next tree":
        arrays["tree_right"][0] = int(arrays["tree_roots"][1])
    elif name == "feature outside":
        arrays["tree_feature"][split] = 6
    elif name == "NaN threshold":
        arrays["tree_threshold"][split] = np.nan
    elif name == "infinite leaf":
        arrays["tree_value"][int(np.flatnonzero(arrays["tree_left"] == -1)[0])] = np.inf
    elif name == "roots out of order":
        arrays["tree_roots"] = arrays["tree_roots"][::-1].copy()
    elif name == "wrong dtype":
        arrays["tree_left"] = arrays["tree_left"].astype(np.int32)
    elif name == "short array":
        arrays["tree_value"] = arrays["tree_value"][:-1]
    elif name == "missing":
        del arrays["tree_baseline"]
    return arrays


@pytest.mark.parametrize(
    "name",
    [
        "backward child",
        "child in the next tree",
        "feature outside",
        "NaN threshold",
        "infinite leaf",
        "roots out of order",
        "wrong dtype",
        "short array",
        "missing",
    ],
)
def test_bad_arrays_are_refused(name: str) -> None:
    with pytest.raises(ModelFileError):
        TreeEnsemble.from_arrays(_broken(name), n_features=6)
