"""Gradient-boosted trees as plain arrays: the failure hazard's second classifier.

scikit-learn's ``HistGradientBoostingClassifier`` fits the trees; this module keeps
what they learned as a frozen :class:`TreeEnsemble` of arrays, so that a hazard file
stays data (npz, no pickle) and the live monitor evaluates the trees with one compiled
kernel (:func:`tree_decision`) instead of a scikit-learn call per update. The kernel
follows scikit-learn's own rule at every split node: a missing value (NaN) goes where
the fit sent the training windows' missing values, any other value goes left when it is
at most the node's threshold. Tests hold the two equal.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from .errors import ModelFileError
from .hmm._kernels import _jit

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

TREE_ARRAYS: tuple[str, ...] = (
    "tree_roots",
    "tree_feature",
    "tree_threshold",
    "tree_missing_left",
    "tree_left",
    "tree_right",
    "tree_value",
    "tree_baseline",
)
"""The arrays of a :class:`TreeEnsemble` in a hazard's npz file."""


@dataclass(frozen=True, eq=False)
class TreeEnsemble:
    """The nodes of every tree, end to end; node ``i`` of the whole ensemble.

    ``roots[k]`` is tree ``k``'s first node; a node is a leaf when ``left[i] == -1``.
    A split node sends a row to ``left[i]`` when its ``feature[i]`` is at most
    ``threshold[i]`` (or is NaN and ``missing_left[i]``), else to ``right[i]``; the
    children are later nodes of the same tree. The decision of a row is ``baseline``
    plus the ``value`` of the leaf it reaches in each tree (log-odds).
    """

    roots: IntArray
    feature: IntArray
    threshold: FloatArray
    missing_left: BoolArray
    left: IntArray
    right: IntArray
    value: FloatArray
    baseline: float

    @property
    def n_trees(self) -> int:
        return int(self.roots.shape[0])

    def decision(self, rows: FloatArray) -> FloatArray:
        """The log-odds of feature rows of shape (R, n_features)."""
        x = np.ascontiguousarray(rows, dtype=np.float64)
        out = np.empty(x.shape[0])
        tree_decision(
            x, self.roots, self.feature, self.threshold, self.missing_left, self.left,
            self.right, self.value, self.baseline, out,
        )  # fmt: skip
        return out

    def to_arrays(self) -> dict[str, npt.NDArray[Any]]:
        """The arrays to save, by their :data:`TREE_ARRAYS` names."""
        return {
            "tree_roots": self.roots,
            "tree_feature": self.feature,
            "tree_threshold": self.threshold,
            "tree_missing_left": self.missing_left,
            "tree_left": self.left,
            "tree_right": self.right,
            "tree_value": self.value,
            "tree_baseline": np.array([self.baseline]),
        }

    @classmethod
    def from_arrays(cls, arrays: Any, n_features: int) -> TreeEnsemble:
        """Read and check what :meth:`to_arrays` gave.

        Raises
        ------
        ModelFileError
            A missing array, a wrong type or shape, a feature outside ``n_features``, a
            child that is not a later node of its own tree, or a non-finite value.
        """
        for name in TREE_ARRAYS:
            if name not in arrays:
                raise ModelFileError(f"missing array {name!r}")
        roots = _typed(arrays, "tree_roots", np.int64)
        feature = _typed(arrays, "tree_feature", np.int64)
        n = feature.shape[0]
        threshold = _typed(arrays, "tree_threshold", np.float64, n)
        missing_left = _typed(arrays, "tree_missing_left", np.bool_, n)
        left = _typed(arrays, "tree_left", np.int64, n)
        right = _typed(arrays, "tree_right", np.int64, n)
        value = _typed(arrays, "tree_value", np.float64, n)
        baseline = _typed(arrays, "tree_baseline", np.float64, 1)
        ensemble = cls(
            roots, feature, threshold, missing_left, left, right, value, float(baseline[0])
        )
        ensemble._check(n_features)
        return ensemble

    def _check(self, n_features: int) -> None:
        n = self.feature.shape[0]
        roots = self.roots
        if roots.shape[0] == 0 or roots[0] != 0 or np.any(np.diff(roots) <= 0) or roots[-1] >= n:
            raise ModelFileError("tree_roots must start at 0 and increase within the nodes")
        ends = np.append(roots[1:], n)
        tree_end = np.repeat(ends, ends - roots)
        split = self.left != -1
        index = np.arange(n)
        for name, child in (("tree_left", self.left), ("tree_right", self.right)):
            inside = (child[split] > index[split]) & (child[split] < tree_end[split])
            if not np.all(inside):
                raise ModelFileError(f"{name} must point to later nodes of the same tree")
        if np.any(self.right[~split] != -1):
            raise ModelFileError("a leaf (tree_left -1) must have tree_right -1 too")
        if np.any((self.feature[split] < 0) | (self.feature[split] >= n_features)):
            raise ModelFileError(f"tree_feature must index the {n_features} features")
        if np.any(np.isnan(self.threshold[split])):
            raise ModelFileError("tree_threshold holds NaN at a split node")
        if not (np.all(np.isfinite(self.value)) and np.isfinite(self.baseline)):
            raise ModelFileError("tree_value and tree_baseline must be finite")


def _typed(arrays: Any, name: str, dtype: Any, size: int | None = None) -> npt.NDArray[Any]:
    a = np.asarray(arrays[name])
    if a.dtype != dtype or a.ndim != 1 or (size is not None and a.shape[0] != size):
        want = f"{np.dtype(dtype)} of shape ({size if size is not None else 'n'},)"
        raise ModelFileError(f"array {name!r} must be {want}; got {a.dtype} {a.shape}")
    return np.ascontiguousarray(a)


def from_histgradientboosting(clf: Any) -> TreeEnsemble:
    """The trees of a fitted binary ``HistGradientBoostingClassifier`` (numeric features).

    Reads its fitted predictors, which scikit-learn keeps as arrays of nodes; the pinned
    scikit-learn versions have them (tests compare :meth:`TreeEnsemble.decision` with
    the classifier's own ``decision_function``).
    """
    try:
        predictors = [tree for (tree,) in clf._predictors]
        baseline = float(np.asarray(clf._baseline_prediction).ravel()[0])
    except (AttributeError, ValueError, TypeError) as err:
        raise RuntimeError(
            "this scikit-learn's HistGradientBoostingClassifier keeps its trees otherwise; "
            "use a version within the pins of pyproject.toml"
        ) from err
    roots, pieces, offset = [], [], 0
    for tree in predictors:
        nodes = tree.nodes
        if np.any(nodes["is_categorical"][nodes["is_leaf"] == 0]):
            raise ValueError("categorical splits are not supported")
        leaf = nodes["is_leaf"].astype(bool)
        left = np.where(leaf, -1, nodes["left"].astype(np.int64) + offset)
        right = np.where(leaf, -1, nodes["right"].astype(np.int64) + offset)
        pieces.append((nodes, leaf, left, right))
        roots.append(offset)
        offset += nodes.shape[0]
    nodes = np.concatenate([p[0] for p in pieces])
    leaf = np.concatenate([p[1] for p in pieces])
    return TreeEnsemble(
        roots=np.array(roots, dtype=np.int64),
        feature=np.where(leaf, 0, nodes["feature_idx"]).astype(np.int64),
        threshold=np.where(leaf, 0.0, nodes["num_threshold"]).astype(np.float64),
        missing_left=(nodes["missing_go_to_left"] != 0) & ~leaf,
        left=np.concatenate([p[2] for p in pieces]),
        right=np.concatenate([p[3] for p in pieces]),
        value=np.where(leaf, nodes["value"], 0.0).astype(np.float64),
        baseline=baseline,
    )


ROW_BLOCK = 2048
"""Rows the kernel takes through all trees at a time: 2 MB of 125 features, the L2 cache
of a core of the benchmark machine (2 MiB). Measured (400 trees of 31 leaves, µs per
row, before and after): 11.4 and 12.0 at 1,000 rows, 12.9 and 13.2 at 3,000, 23.8 and
14.6 at 10,000, 36.8 and 12.3 at 30,000 (docs/benchmarks.md)."""


@_jit
def tree_decision(
    x: FloatArray,
    roots: IntArray,
    feature: IntArray,
    threshold: FloatArray,
    missing_left: BoolArray,
    left: IntArray,
    right: IntArray,
    value: FloatArray,
    baseline: float,
    out: FloatArray,
) -> None:  # pragma: no cover - compiled
    """``out[r]``: ``baseline`` plus the leaf value row ``r`` reaches in every tree.

    Trees outer, rows inner, as scikit-learn's own predictor: one tree's nodes stay in
    cache while every row goes down it (1.2-2.1 times faster than rows outer from 10
    rows up, within 1 µs for one row; docs/benchmarks.md). Rows go in blocks of
    :data:`ROW_BLOCK`, so that a block's rows also stay in cache while every tree goes
    over them (1.6-3 times faster from 10,000 rows). Each row still adds its leaves in
    tree order, so the sum is scikit-learn's to the last bit.
    """
    n = x.shape[0]
    for r in range(n):
        out[r] = baseline
    for start in range(0, n, ROW_BLOCK):
        stop = min(start + ROW_BLOCK, n)
        for k in range(roots.shape[0]):
            root = roots[k]
            for r in range(start, stop):
                node = root
                while left[node] != -1:
                    v = x[r, feature[node]]
                    if np.isnan(v):
                        node = left[node] if missing_left[node] else right[node]
                    elif v <= threshold[node]:
                        node = left[node]
                    else:
                        node = right[node]
                out[r] += value[node]
