"""Held-out explanation quality: current defaults vs recommended settings vs baselines.

Runs :func:`introspect.evaluate.evaluate` (k-fold by trajectory, never scored on
training runs) on the default simulated set ``simulate(n_runs=58, seed=1)`` and prints
one table: interpreted and strict accuracy and macro-F1 against truth (mean ± sd over
seeds of the fold means), |ξ| and |Ψ|. The measurements and the reasoning behind the
recommended settings are in ``docs/quality.md``.

Options the library does not have yet (per-field weights in a spec, a bias component
before the unit scaling, extra window aggregations, the Kohonen-map options that
``BehaviourModel`` does not pass through) are added here by subclassing, for
measurement only; ``docs/quality.md`` gives the code changes they stand for.

Usage::

    python benchmarks/quality_sweep.py                 # 5 folds x 5 seeds (slow)
    python benchmarks/quality_sweep.py --folds 3 --seeds 0 1
"""

from __future__ import annotations

import argparse
import importlib
import time
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from introspect.errors import ConfigError
from introspect.evaluate import EvaluationResult, evaluate
from introspect.features import (
    AGGREGATIONS,
    FeatureExtractor,
    FeatureField,
    FeatureSpec,
    Ladders,
    window_labels,
)
from introspect.labels import NOMARK
from introspect.model import BehaviourModel, _Stopwatch
from introspect.som import EvidenceMap, KohonenMap
from introspect.trajectories import Trajectories

# ``introspect.evaluate`` is also the name of the exported function: take the module.
ev = importlib.import_module("introspect.evaluate")

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

SPECS = Path(__file__).resolve().parent / "specs"

# ------------------------------------------------------------------------ aggregations


def _speed(a: FloatArray, b: FloatArray | None) -> FloatArray:
    assert b is not None
    return np.hypot(a, b)


def _ratio_decrease(a: FloatArray, b: FloatArray | None) -> FloatArray:
    # (a_first - a_last) / sum(b): e.g. goal-distance decrease per metre travelled,
    # the cosine between the motion and the goal direction; 0 without motion.
    assert b is not None
    path = b[:, 1:].sum(axis=-1)
    out = np.zeros_like(path)
    np.divide(a[:, 0] - a[:, -1], path, out=out, where=path > 1e-3)
    return out


EXTRA_AGGREGATIONS: dict[str, tuple[int, Any]] = {
    "norm_net_change": (2, lambda a, b: _speed(a, b)[:, -1] - _speed(a, b)[:, 0]),
    "norm_min": (2, lambda a, b: _speed(a, b).min(axis=-1)),
    "norm_max": (2, lambda a, b: _speed(a, b).max(axis=-1)),
    "diff_mean": (2, lambda a, b: (a - b).mean(axis=-1)),
    "abs_diff_mean": (2, lambda a, b: np.abs((a - b).mean(axis=-1))),
    "min_mean": (2, lambda a, b: np.minimum(a, b).mean(axis=-1)),
    "ratio_decrease": (2, _ratio_decrease),
    "log_mean": (1, lambda a, _: np.log(np.maximum(a, 1e-3)).mean(axis=-1)),
    "abs_sum": (1, lambda a, _: np.abs(a).sum(axis=-1)),
    "abs_angle_diff_sum": (
        1,
        lambda a, _: np.abs((np.diff(a, axis=-1) + np.pi) % (2 * np.pi) - np.pi).sum(axis=-1),
    ),
}


def install_aggregations() -> None:
    """Add the extra aggregations (idempotent; needed in every worker process)."""
    for name, entry in EXTRA_AGGREGATIONS.items():
        AGGREGATIONS.setdefault(name, entry)


install_aggregations()


def load_spec(path: str | Path) -> tuple[FeatureSpec, tuple[float, ...]]:
    """A spec file whose ``[[field]]`` tables may carry a ``weight`` (default 1)."""
    table = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    weights = []
    rows = []
    for row in table.get("field", []):
        row = dict(row)
        weights.append(float(row.pop("weight", 1.0)))
        rows.append(row)
    spec = FeatureSpec.from_mapping({**table, "field": rows}, source=str(path))
    return spec, tuple(weights)


def spec_from_rows(
    rows: Sequence[tuple[Any, ...]], window: int = 10
) -> tuple[FeatureSpec, tuple[float, ...]]:
    """(name, agg, columns[, weight]) rows → spec and weights."""
    fields = tuple(FeatureField(r[0], r[1], tuple(r[2])) for r in rows)
    weights = tuple(float(r[3]) if len(r) > 3 else 1.0 for r in rows)
    return FeatureSpec(fields, window), weights


# ------------------------------------------------------------------------ the model


def fisher_weights(z: FloatArray, labels: IntArray, nomark: int, power: float) -> FloatArray:
    """Per-field (between-label / within-label variance) ** power over labelled windows.

    Parameters
    ----------
    z : array of shape (n_windows, n_fields)
        z-scored feature vectors (before the unit scaling).
    labels : array of shape (n_windows,) of int
        The sequence-vector labels (the observer's; ``nomark`` windows are ignored).

    Returns
    -------
    array of shape (n_fields,), root mean square 1
    """
    marked = labels != nomark
    z, y = z[marked], labels[marked]
    mu = z.mean(axis=0)
    between = np.zeros(z.shape[1])
    within = np.zeros(z.shape[1])
    for c in np.unique(y):
        share = np.mean(y == c)
        between += share * (z[y == c].mean(axis=0) - mu) ** 2
        within += share * z[y == c].var(axis=0)
    w = (between / np.maximum(within, 1e-9)) ** power
    return np.asarray(w / np.sqrt(np.mean(w**2)), dtype=np.float64)


class WeightedExtractor(FeatureExtractor):
    """z-score → multiply by per-field weights → [append a bias] → unit length."""

    def __init__(
        self,
        spec: FeatureSpec | None = None,
        weights: Sequence[float] | str | None = None,
        bias: float = 0.0,
    ) -> None:
        super().__init__(spec)
        self.weights = weights
        self.bias = bias

    def fit(self, trajectories: Trajectories) -> WeightedExtractor:
        """Fit the z-score statistics and, for ``weights="fisher:<power>"``, the weights.

        Fisher weights use only the observer's labels of the training windows: per field,
        (between-label variance / within-label variance) ** power over the labelled
        windows, scaled to a root mean square of 1.
        """
        super().fit(trajectories)
        self.weights_: FloatArray | None = None
        if isinstance(self.weights, str):
            power = float(self.weights.split(":")[1])
            blocks = self._raw_windows(trajectories)
            z = (np.concatenate(blocks) - self.mean_) / self.scale_
            labels = np.concatenate(
                [
                    window_labels(
                        np.array(
                            [trajectories.label_set.all.index(str(v)) for v in run.labels],
                            dtype=np.int64,
                        ),
                        self.spec_.window,
                        trajectories.label_set.index(NOMARK),
                    )
                    for run, block in zip(trajectories, blocks, strict=True)
                    if block.shape[0]
                ]
            )
            self.weights_ = fisher_weights(z, labels, trajectories.label_set.index(NOMARK), power)
        elif self.weights is not None:
            self.weights_ = np.asarray(self.weights, dtype=np.float64)
        return self

    def normalise(self, features: FloatArray) -> FloatArray:
        self._check_fitted()
        z = (features - self.mean_) / self.scale_
        if self.weights_ is not None:
            z = z * self.weights_[None, :]
        if self.bias:
            z = np.hstack([z, np.full((z.shape[0], 1), float(self.bias))])
        norm = np.linalg.norm(z, axis=1, keepdims=True)
        fallback = np.full(z.shape[1], 1.0 / np.sqrt(z.shape[1]))
        return np.where(norm > 1e-12, z / np.where(norm > 1e-12, norm, 1.0), fallback)


class CellEvidence:
    """Evidence item of a window = the item of its winner cell (cell → nearest peak)."""

    def __init__(self, base: EvidenceMap, mode: str) -> None:
        self.base = base
        cv = base.characteristic_vectors
        if mode == "cell_cosine":
            self.cell_item = np.argmax(base.weights @ cv.T, axis=1).astype(np.int64)
        elif mode == "cell_grid":
            dim = base.dim
            cells = np.arange(dim * dim)
            pr, pc = base.peaks // dim, base.peaks % dim
            d = (cells[:, None] // dim - pr[None, :]) ** 2 + (
                cells[:, None] % dim - pc[None, :]
            ) ** 2
            self.cell_item = np.argmin(d, axis=1).astype(np.int64)
        else:
            raise ConfigError(f"unknown classify mode {mode!r}")

    @property
    def n_evidence(self) -> int:
        return self.base.n_evidence

    @property
    def characteristic_vectors(self) -> FloatArray:
        return self.base.characteristic_vectors

    def classify(self, x: FloatArray) -> IntArray:
        return self.cell_item[self.base.winners(x)]


class TunedModel(BehaviourModel):
    """``BehaviourModel`` with the options measured here (see the module docstring).

    Extra parameters
    ----------------
    field_weights : sequence of float or None
        Multiplies each z-scored field before the unit scaling.
    bias : float
        A constant component appended before the unit scaling (0 = none).
    som_options : dict or None
        Further :class:`KohonenMap` keyword arguments (rate_floor, rate_counts,
        radius0, radius_final, neighbourhood, peak_metric).
    classify : {"peak", "cell_cosine", "cell_grid"}
        A window's evidence item: nearest peak (the library), or the item of its winner
        cell (cell → nearest peak by cosine, or by grid distance).
    """

    def __init__(
        self,
        *,
        field_weights: Sequence[float] | str | None = None,
        bias: float = 0.0,
        som_options: Mapping[str, Any] | None = None,
        classify: str = "peak",
        nomark_states: bool = True,
        interpret: str = "structure",
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        self.nomark_states = nomark_states
        self.interpret = interpret
        self.field_weights = field_weights
        self.bias = bias
        self.som_options = som_options
        self.classify = classify

    def get_params(self) -> dict[str, Any]:
        return {
            **super().get_params(),
            "field_weights": self.field_weights,
            "bias": self.bias,
            "som_options": self.som_options,
            "classify": self.classify,
            "nomark_states": self.nomark_states,
        }

    def fit(self, trajectories: Trajectories, progress: Any = None) -> TunedModel:
        # the library's fit with this study's features and map; the state stage is the
        # library's own (_fit_states), with the code book counts below
        self._check_state_settings()
        clock = _Stopwatch()
        self.label_set_ = trajectories.label_set
        self.features_ = WeightedExtractor(self.feature_spec, self.field_weights, self.bias).fit(
            trajectories
        )
        ladders = self.features_.transform(trajectories)
        clock.lap("features")
        if self.evidence == "kmeans":
            from introspect.baselines import fit_kmeans_evidence

            assert self.n_evidence is not None
            self.map_ = fit_kmeans_evidence(ladders.vectors, self.n_evidence, self.random_state)
        else:
            n_passes, n_updates = self._map_schedule()
            som = KohonenMap(
                dim=self.map_dim,
                n_passes=n_passes,
                n_updates=n_updates,
                min_angle="auto" if self.min_angle is None else self.min_angle,
                shuffle_every=self.shuffle_every,
                peak_exponent=self.peak_exponent,
                random_state=self.random_state,
                **dict(self.som_options or {}),
            )
            som.fit(ladders.vectors)
            self.map_ = (
                som.map_ if self.classify == "peak" else CellEvidence(som.map_, self.classify)  # type: ignore[assignment]
            )
        self.map_quality_ = {}
        evidence = self.map_.classify(ladders.vectors)
        clock.lap("map")
        self._fit_states(ladders, evidence, progress, clock)
        return self

    def _code_book_counts(self, evidence: IntArray, labels: IntArray) -> IntArray:
        counts = super()._code_book_counts(evidence, labels)
        if not self.nomark_states:
            counts[self.label_set_.index(NOMARK)] = 0
        return counts

    def evidence_items(self, ladders: Ladders) -> IntArray:
        return self.map_.classify(ladders.vectors)


# ------------------------------------------------------------------------ evaluation


def _tuned_task(*args: Any) -> list[dict[str, Any]]:
    # Runs in a joblib worker: the evaluation's own task, with TunedModel in place of
    # BehaviourModel (every method of the task is built from the same parameters).
    evaluation = importlib.import_module("introspect.evaluate")
    install_aggregations()
    original = evaluation.__dict__.get("_original_run_task", evaluation.__dict__["_run_task"])
    setattr(evaluation, "BehaviourModel", TunedModel)  # noqa: B010
    return original(*args)


def run(
    runs: Trajectories,
    params: Mapping[str, Any],
    *,
    methods: Sequence[str] = ("introspect",),
    folds: int = 3,
    seeds: Sequence[int] = (0, 1),
    sizes: Sequence[int] = (30,),
    splitting: Sequence[bool] = (True,),
    tuned: bool = True,
    n_jobs: int = 2,
) -> EvaluationResult:
    """``evaluate`` with ``TunedModel`` (``tuned=True``) or the library's own model."""
    if not tuned:
        return evaluate(
            runs,
            folds=folds,
            seeds=seeds,
            sizes=sizes,
            splitting=splitting,
            methods=methods,
            params=dict(params),
            n_jobs=n_jobs,
        )
    original = ev.__dict__["_run_task"]
    setattr(ev, "_original_run_task", original)  # noqa: B010
    setattr(ev, "_run_task", _tuned_task)  # noqa: B010
    try:
        return evaluate(
            runs,
            folds=folds,
            seeds=seeds,
            sizes=sizes,
            splitting=splitting,
            methods=methods,
            params=dict(params),
            n_jobs=n_jobs,
        )
    finally:
        setattr(ev, "_run_task", original)  # noqa: B010


COLUMNS = [
    "accuracy_interpreted",
    "macro_f1_interpreted",
    "accuracy",
    "macro_f1",
    "n_evidence",
    "n_states",
]


def tidy(result: EvaluationResult, name: str) -> pd.DataFrame:
    s = result.summary()
    out = pd.DataFrame(
        {"setting": name, "method": s["method"], "map_dim": s["map_dim"], "split": s["split"]}
    )
    for c in COLUMNS:
        out[c] = [
            f"{m:.3f} ± {sd:.3f}" if c.startswith(("acc", "macro")) else f"{m:.0f}"
            for m, sd in zip(s[f"{c}_mean"], s[f"{c}_std"].fillna(0.0), strict=True)
        ]
    return out


def simulated_set() -> Trajectories:
    from introspect.simulate import simulate

    return simulate(n_runs=58, seed=1)


SETTINGS: dict[str, tuple[bool, dict[str, Any], tuple[str, ...]]] = {
    # name: (needs TunedModel, parameters, methods)
    "current defaults": (False, {}, ("introspect", "no_split", "ceiling", "gaussian_hmm")),
    "nu=0.5": (False, {"peak_exponent": 0.5}, ("introspect",)),
    "recommended": (
        True,
        {
            "peak_exponent": 0.5,
            "som_options": {"rate_counts": "winner"},
            "interpret": "posterior",
        },
        ("introspect", "no_split", "ceiling"),
    ),
}
"""The compared settings; everything not named is the library default (κ = 0.1, 30×30)."""


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--folds", type=int, default=5)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--only", nargs="*", default=None, help="names of SETTINGS to run")
    args = parser.parse_args()
    runs = simulated_set()
    tables = []
    for name, (tuned, params, methods) in SETTINGS.items():
        if args.only and name not in args.only:
            continue
        start = time.perf_counter()
        result = run(
            runs,
            params,
            methods=methods,
            folds=args.folds,
            seeds=args.seeds,
            tuned=tuned,
            n_jobs=args.jobs,
        )
        table = tidy(result, name)
        tables.append(table)
        print(
            table.to_string(index=False),
            f"\n[{name}: {time.perf_counter() - start:.0f} s]",
            flush=True,
        )
    print()
    print(f"{args.folds} folds by trajectory x seeds {args.seeds}; mean ± sd over seeds")
    print(pd.concat(tables).to_string(index=False))


if __name__ == "__main__":
    main()
