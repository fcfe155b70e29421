"""Sliding windows, the declarative feature spec, normalisation and sequence vectors (paper §2.2).

A trajectory of ``n`` samples gives ``n - c + 1`` windows of ``c`` consecutive samples
(stride 1, never crossing trajectories); window ``i`` covers samples ``i .. i+c-1`` and
is emitted at the time of its last sample. Each field of a feature vector is one
aggregation of one or two raw columns over the window, declared in a feature spec (a
TOML file), so nothing here knows which task the columns come from. Feature vectors are
z-scored with statistics fitted on the training set, then scaled to unit length, so a
dot product is a cosine. A sequence vector pairs a feature vector with the label of the
last labelled sample in its window (else ``nomark``); a trajectory's sequence vectors
are its *ladder* (the paper's Definition 10).
"""

from __future__ import annotations

import functools
import tomllib
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, fields, is_dataclass
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar, cast

import numpy as np
import numpy.typing as npt
from numpy.lib.stride_tricks import sliding_window_view

from .errors import ConfigError, InputError, NotFittedError
from .labels import NOMARK, LabelSet
from .trajectories import Trajectories, Trajectory

__all__ = [
    "AGGREGATIONS",
    "FeatureExtractor",
    "FeatureField",
    "FeatureSpec",
    "Ladders",
    "navigation_spec",
    "shared_value",
    "shared_windows",
    "window_features",
    "window_labels",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
Aggregation = Callable[[FloatArray, FloatArray | None], FloatArray]


def _wrapped_diff(a: FloatArray) -> FloatArray:
    d = np.diff(a, axis=-1)
    return (d + np.pi) % (2.0 * np.pi) - np.pi


def _norm(a: FloatArray, b: FloatArray | None) -> FloatArray:
    assert b is not None
    return np.hypot(a, b)


def _displacement(a: FloatArray, b: FloatArray | None) -> FloatArray:
    assert b is not None
    return np.hypot(a[:, -1] - a[:, 0], b[:, -1] - b[:, 0])


def _path_length(a: FloatArray, b: FloatArray | None) -> FloatArray:
    assert b is not None
    return np.hypot(np.diff(a, axis=-1), np.diff(b, axis=-1)).sum(axis=-1)


def _straightness(a: FloatArray, b: FloatArray | None) -> FloatArray:
    path = _path_length(a, b)
    disp = _displacement(a, b)
    # A window without motion is neither straight nor crooked; 0 keeps it finite.
    out = np.zeros_like(path)
    np.divide(disp, path, out=out, where=path > 1e-12)
    return out


AGGREGATIONS: dict[str, tuple[int, Aggregation]] = {
    "mean": (1, lambda a, _: a.mean(axis=-1)),
    "std": (1, lambda a, _: a.std(axis=-1)),
    "min": (1, lambda a, _: a.min(axis=-1)),
    "max": (1, lambda a, _: a.max(axis=-1)),
    "range": (1, lambda a, _: a.max(axis=-1) - a.min(axis=-1)),
    "first": (1, lambda a, _: a[:, 0]),
    "last": (1, lambda a, _: a[:, -1]),
    "sum": (1, lambda a, _: a.sum(axis=-1)),
    "abs_mean": (1, lambda a, _: np.abs(a).mean(axis=-1)),
    "net_change": (1, lambda a, _: a[:, -1] - a[:, 0]),
    "net_decrease": (1, lambda a, _: a[:, 0] - a[:, -1]),
    "angle_change": (1, lambda a, _: _wrapped_diff(a).sum(axis=-1)),
    "abs_angle_change": (1, lambda a, _: np.abs(_wrapped_diff(a).sum(axis=-1))),
    "norm_mean": (2, lambda a, b: _norm(a, b).mean(axis=-1)),
    "norm_std": (2, lambda a, b: _norm(a, b).std(axis=-1)),
    "displacement": (2, _displacement),
    "path_length": (2, _path_length),
    "straightness": (2, _straightness),
}
"""Aggregation name → (number of raw columns it takes, function on windows).

Each function takes arrays of shape ``(n_windows, c)`` (one per column) and returns
``(n_windows,)``. ``angle_change`` sums wrapped differences, so a heading that crosses
±π is not read as a full turn.
"""


def check_aggregation(
    kind: str,
    name: str,
    agg: str,
    columns: tuple[str, ...],
    table: Mapping[str, tuple[int, Any]],
) -> None:
    """Raise a ConfigError unless ``agg`` is in ``table`` and takes ``len(columns)`` columns."""
    if agg not in table:
        raise ConfigError(
            f"{kind} {name!r}: unknown aggregation {agg!r}; valid names are {sorted(table)}"
        )
    arity = table[agg][0]
    if len(columns) != arity:
        raise ConfigError(
            f"{kind} {name!r}: aggregation {agg!r} takes {arity} column(s), got {list(columns)}"
        )


@dataclass(frozen=True)
class FeatureField:
    """One field of the feature vector: ``agg`` applied to ``columns`` over the window."""

    name: str
    agg: str
    columns: tuple[str, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "columns", tuple(self.columns))
        check_aggregation("feature field", self.name, self.agg, self.columns, AGGREGATIONS)


@dataclass(frozen=True)
class FeatureSpec:
    """A window length ``c`` and the fields of the feature vector."""

    fields: tuple[FeatureField, ...]
    window: int = 10

    def __post_init__(self) -> None:
        object.__setattr__(self, "fields", tuple(self.fields))
        if not self.fields:
            raise ConfigError("a feature spec needs at least one field")
        if self.window < 1:
            raise ConfigError(f"the window must be at least 1 sample; got {self.window}")
        names = [f.name for f in self.fields]
        duplicated = sorted({n for n in names if names.count(n) > 1})
        if duplicated:
            raise ConfigError(f"feature field names must be unique; repeated: {duplicated}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)

    @property
    def raw_columns(self) -> tuple[str, ...]:
        """Every raw column the spec reads, in first-use order."""
        return tuple(dict.fromkeys(c for f in self.fields for c in f.columns))

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], *, source: str = "<spec>") -> FeatureSpec:
        """Build from a parsed TOML table with ``window`` and a ``[[field]]`` array."""
        unknown = set(table) - {"window", "field"}
        if unknown:
            raise ConfigError(f"{source}: unknown keys {sorted(unknown)}; expected window, field")
        rows = table.get("field")
        if not isinstance(rows, list) or not rows:
            raise ConfigError(f"{source}: needs at least one [[field]] table")
        fields = []
        for i, row in enumerate(rows, start=1):
            if not isinstance(row, Mapping) or set(row) != {"name", "agg", "columns"}:
                raise ConfigError(
                    f"{source}: field {i} must have exactly the keys name, agg, columns; "
                    f"got {sorted(row) if isinstance(row, Mapping) else row!r}"
                )
            fields.append(FeatureField(str(row["name"]), str(row["agg"]), tuple(row["columns"])))
        window = table.get("window", 10)
        if not isinstance(window, int) or isinstance(window, bool):
            raise ConfigError(f"{source}: window must be an integer; got {window!r}")
        return cls(tuple(fields), window)

    @classmethod
    def from_toml(cls, path: str | Path) -> FeatureSpec:
        """Read a feature spec file."""
        path = Path(path)
        try:
            table = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
            raise ConfigError(f"{path}: cannot read the feature spec: {err}") from err
        return cls.from_mapping(table, source=str(path))

    def to_mapping(self) -> dict[str, Any]:
        return {
            "window": self.window,
            "field": [
                {"name": f.name, "agg": f.agg, "columns": list(f.columns)} for f in self.fields
            ],
        }


@functools.cache
def navigation_spec() -> FeatureSpec:
    """The built-in location-independent spec of the navigation task (design §3).

    Parsed once per process: the spec is a frozen value.
    """
    text = resources.files("introspect").joinpath("data/navigation_features.toml").read_text()
    return FeatureSpec.from_mapping(tomllib.loads(text), source="navigation_features.toml")


def window_features(raw: FloatArray, column_index: Sequence[int], spec: FeatureSpec) -> FloatArray:
    """Unnormalised feature vectors of every window of one trajectory.

    Parameters
    ----------
    raw : array of shape (n, k)
        The trajectory's raw values.
    column_index : sequence of int
        For each of ``spec.raw_columns``, its column in ``raw``.
    spec : FeatureSpec

    Returns
    -------
    array of shape (n - c + 1, n_fields)
    """
    c = spec.window
    n = raw.shape[0]
    out = np.empty((max(n - c + 1, 0), len(spec.fields)))
    if n < c:
        return out
    where = dict(zip(spec.raw_columns, column_index, strict=True))
    windows = {
        name: sliding_window_view(raw[:, where[name]], c) for name in spec.raw_columns
    }  # each (n - c + 1, c), a view
    for j, f in enumerate(spec.fields):
        func = AGGREGATIONS[f.agg][1]
        a = windows[f.columns[0]]
        b = windows[f.columns[1]] if len(f.columns) > 1 else None
        out[:, j] = func(a, b)
    return out


def window_labels(labels: IntArray, window: int, nomark: int) -> IntArray:
    """Label of each window: that of the last labelled sample inside it, else ``nomark``.

    Parameters
    ----------
    labels : array of shape (n,) of int
        Label index per sample.
    window : int
    nomark : int
        The index meaning "unlabelled".

    Returns
    -------
    array of shape (n - window + 1,) of int
    """
    n = labels.shape[0]
    if n < window:
        return np.empty(0, dtype=np.int64)
    pos = np.where(labels != nomark, np.arange(n), -1)
    last = np.maximum.accumulate(pos)[window - 1 :]  # last labelled position up to window end
    start = np.arange(n - window + 1)
    return np.where(last >= start, labels[np.maximum(last, 0)], nomark).astype(np.int64)


@dataclass(frozen=True, eq=False)
class Ladders:
    """The sequence vectors of a set of trajectories, concatenated in run order.

    Attributes
    ----------
    vectors : array of shape (n_windows, n_fields)
        Normalised feature vectors (unit length).
    zscores : array of shape (n_windows, n_fields)
        The same windows' fields z-scored, before the unit scaling (what the field
        levels read, :mod:`introspect.levels`).
    labels : array of shape (n_windows,) of int
        Index into ``label_set.all`` of each window's sequence-vector label.
    truth : array of shape (n_windows,) of int, or None
        Index into ``label_set.all`` of the truth at each window's last sample, or -1 for
        a truth value outside the label set.
    times : array of shape (n_windows,)
        Time of each window's last sample.
    lengths : array of shape (n_runs,) of int
        Windows per run; runs shorter than the window have none and are left out.
    ids : tuple of str
        The run of each entry of ``lengths``.
    label_set : LabelSet
    """

    vectors: FloatArray
    zscores: FloatArray
    labels: IntArray
    truth: IntArray | None
    times: FloatArray
    lengths: IntArray
    ids: tuple[str, ...]
    label_set: LabelSet

    def __post_init__(self) -> None:
        n = self.vectors.shape[0]
        if (
            int(self.lengths.sum()) != n
            or self.labels.shape != (n,)
            or self.times.shape != (n,)
            or self.zscores.shape != self.vectors.shape
        ):
            raise ValueError("ladder arrays disagree in length")
        if len(self.ids) != self.lengths.shape[0]:
            raise ValueError("one id per run is needed")

    @property
    def offsets(self) -> IntArray:
        """Start of each run's windows in the concatenated arrays, shape (n_runs + 1,)."""
        return np.concatenate([[0], np.cumsum(self.lengths)]).astype(np.int64)

    def run_slice(self, i: int) -> slice:
        o = self.offsets
        return slice(int(o[i]), int(o[i + 1]))


def _label_indices(values: npt.NDArray[np.str_], label_set: LabelSet) -> IntArray:
    """Index of each value in ``label_set.all``, -1 for names not in it."""
    lookup = {name: i for i, name in enumerate(label_set.all)}
    names, inverse = np.unique(values, return_inverse=True)
    codes = np.array([lookup.get(str(v), -1) for v in names], dtype=np.int64)
    return codes[inverse.reshape(-1)]


_SharedKey = tuple[Any, ...]  # what is shared, its source's id(), then what it depends on
_shared: ContextVar[dict[_SharedKey, tuple[object, Any]] | None] = ContextVar(
    "introspect_shared_windows", default=None
)
_T = TypeVar("_T")


@contextmanager
def shared_windows() -> Iterator[None]:
    """Within the block, what the features of the same runs give is computed once.

    Every :class:`FeatureExtractor` that fits or transforms the same
    :class:`~introspect.trajectories.Trajectory` object under the same spec then reuses
    its unnormalised window features and the label indices of its windows; one that
    fits the same :class:`~introspect.trajectories.Trajectories` object reuses the
    z-score statistics, and one that transforms it with the same statistics reuses the
    ladders, whose field levels (:mod:`introspect.levels`) are then shared too. An
    evaluation fits models of seven grid sizes on the same runs, and each model
    transforms its training runs twice and the test runs three times. Shared arrays are
    read-only. The cache holds what it has seen until the block ends, so it is scoped,
    not global; the runs must not change inside it.
    """
    token = _shared.set({})
    try:
        yield
    finally:
        _shared.reset(token)


def shared_value(kind: str, source: object, key: tuple[Any, ...], make: Callable[[], _T]) -> _T:
    """``make()``, made once per ``(kind, source, key)`` within :func:`shared_windows`.

    ``source`` is the object the value is computed from, compared by identity; the
    cache entry holds it, so its ``id`` stays unique while the block lasts. ``key``
    holds the value's other (hashable) inputs. Outside the block, ``make()`` each time.
    """
    cache = _shared.get()
    if cache is None:
        return make()
    full = (kind, id(source), *key)
    if full not in cache:
        value = make()
        _read_only(value)
        cache[full] = (source, value)
    return cast(_T, cache[full][1])


def _read_only(value: object) -> None:
    """Make the arrays of a shared value read-only: itself, a tuple's, a dataclass's."""
    if isinstance(value, np.ndarray):
        value.flags.writeable = False
    elif isinstance(value, tuple):
        for item in value:
            _read_only(item)
    elif is_dataclass(value):
        for field in fields(value):
            _read_only(getattr(value, field.name))


def _window_codes(
    run: Trajectory, label_set: LabelSet, window: int, nomark: int
) -> tuple[IntArray, IntArray | None]:
    """The run's window labels (:func:`window_labels`) and window truths as label indices.

    Shared within :func:`shared_windows`, like the window features: the indices come
    from a string lookup that costs more than the windows' labels themselves.
    """

    def make() -> tuple[IntArray, IntArray | None]:
        labels = window_labels(_label_indices(run.labels, label_set), window, nomark)
        truth = None if run.truth is None else _label_indices(run.truth[window - 1 :], label_set)
        return labels, truth

    return shared_value("labels", run, (label_set, window), make)


def _check_finite_features(block: FloatArray, run_id: str, spec: FeatureSpec) -> None:
    """Raise an InputError naming the run, field and window of the first non-finite feature."""
    bad = ~np.isfinite(block)
    if not bad.any():
        return
    window, field = (int(v) for v in np.argwhere(bad)[0])
    f = spec.fields[field]
    raise InputError(
        f"run {run_id!r}: feature field {f.name!r} ({f.agg} of {list(f.columns)}) is not a "
        f"finite number in window {window + 1} (samples {window + 1}..{window + spec.window}); "
        "the raw values are too large for this aggregation (it overflows a double); "
        "rescale those raw columns"
    )


class FeatureExtractor:
    """Windows → feature vectors → z-score (fitted) → unit length, with sequence-vector labels.

    Parameters
    ----------
    spec : FeatureSpec, optional
        Default: :func:`navigation_spec`.

    Attributes
    ----------
    mean_, scale_ : array of shape (n_fields,)
        The training set's mean and standard deviation per field (a field with no
        variance gets scale 1, so it becomes 0 everywhere rather than NaN).
    columns_ : tuple of str
        The raw columns the spec reads.
    """

    def __init__(self, spec: FeatureSpec | None = None) -> None:
        self.spec = spec

    @property
    def spec_(self) -> FeatureSpec:
        return self.spec if self.spec is not None else navigation_spec()

    def _raw_windows(self, trajectories: Trajectories) -> list[FloatArray]:
        spec = self.spec_
        missing = [c for c in spec.raw_columns if c not in trajectories.columns]
        if missing:
            raise InputError(
                f"the feature spec reads raw columns {missing}, which the logs do not have; "
                f"the logs have {list(trajectories.columns)}"
            )
        index = [trajectories.column(c) for c in spec.raw_columns]

        def make(run: Trajectory) -> FloatArray:
            with np.errstate(over="ignore", invalid="ignore"):
                block = window_features(run.raw, index, spec)
            _check_finite_features(block, run.id, spec)
            return block

        return [
            shared_value("windows", run, (spec, tuple(index)), functools.partial(make, run))
            for run in trajectories
        ]

    def fit(self, trajectories: Trajectories) -> FeatureExtractor:
        """Fit the z-score statistics on the training windows."""
        mean, scale = shared_value(
            "statistics", trajectories, (self.spec_,), lambda: self._statistics(trajectories)
        )
        self.mean_: FloatArray = mean
        self.scale_: FloatArray = scale
        self.columns_ = self.spec_.raw_columns
        return self

    def _statistics(self, trajectories: Trajectories) -> tuple[FloatArray, FloatArray]:
        blocks = self._raw_windows(trajectories)
        features = np.concatenate(blocks) if blocks else np.empty((0, len(self.spec_.fields)))
        if features.shape[0] == 0:
            raise InputError(
                f"no run is at least {self.spec_.window} samples long, so there are no windows"
            )
        with np.errstate(over="ignore", invalid="ignore"):
            mean = features.mean(axis=0)
            std = features.std(axis=0)
        bad = np.flatnonzero(~(np.isfinite(mean) & np.isfinite(std)))
        if bad.size:
            names = [self.spec_.fields[i].name for i in bad]
            raise InputError(
                f"feature field(s) {names} have values too large to standardise (their "
                "mean or spread overflows a double); rescale the raw columns they read"
            )
        return mean, np.where(std > 1e-12, std, 1.0)

    def _check_fitted(self) -> None:
        if not hasattr(self, "mean_"):
            raise NotFittedError("FeatureExtractor is not fitted; call fit first")

    def normalise(self, features: FloatArray) -> FloatArray:
        """z-score with the fitted statistics, then scale each row to unit length.

        A row that is all zeros after z-scoring (every field at its training mean) has
        no direction; it is mapped to the all-equal unit vector so it stays comparable.
        """
        self._check_fitted()
        z = (features - self.mean_) / self.scale_
        norm = np.linalg.norm(z, axis=1, keepdims=True)
        fallback = np.full(z.shape[1], 1.0 / np.sqrt(z.shape[1]))
        return np.where(norm > 1e-12, z / np.where(norm > 1e-12, norm, 1.0), fallback)

    def transform(self, trajectories: Trajectories) -> Ladders:
        """The ladders (sequence vectors) of ``trajectories``."""
        self._check_fitted()
        key = (self.spec_, self.mean_.tobytes(), self.scale_.tobytes())
        return shared_value("ladders", trajectories, key, lambda: self._ladders(trajectories))

    def _ladders(self, trajectories: Trajectories) -> Ladders:
        spec = self.spec_
        blocks = self._raw_windows(trajectories)
        label_set = trajectories.label_set
        nomark = label_set.index(NOMARK)
        labels, truths, times, lengths, ids = [], [], [], [], []
        for run, block in zip(trajectories, blocks, strict=True):
            if block.shape[0] == 0:
                continue
            run_labels, run_truth = _window_codes(run, label_set, spec.window, nomark)
            labels.append(run_labels)
            if run_truth is not None:
                truths.append(run_truth)
            times.append(run.t[spec.window - 1 :])
            lengths.append(block.shape[0])
            ids.append(run.id)
        kept = [b for b in blocks if b.shape[0]]
        features = np.concatenate(kept) if kept else np.empty((0, len(spec.fields)))
        has_truth = len(truths) == len(lengths) and bool(lengths)
        return Ladders(
            vectors=self.normalise(features),
            zscores=(features - self.mean_) / self.scale_,
            labels=np.concatenate(labels) if labels else np.empty(0, dtype=np.int64),
            truth=np.concatenate(truths) if has_truth else None,
            times=np.concatenate(times) if times else np.empty(0),
            lengths=np.array(lengths, dtype=np.int64),
            ids=tuple(ids),
            label_set=label_set,
        )
