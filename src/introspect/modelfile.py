"""Model files: a folder with ``model.json`` (settings, names, labels) and ``arrays.npz`` (numbers).

Model files are data, never pickle: arrays are read with ``allow_pickle=False`` and
everything is validated on load (schema version, value types, dtypes, shapes, stochastic
rows, finite values, indices in range), so a truncated, tampered or foreign file gives a
:class:`ModelFileError`, never a wrong model.

Both files are written in full to temporary names, then renamed one after the other, so
a run killed midway leaves the previous model as it was. ``model.json`` records the
SHA-256 digest of ``arrays.npz``; a pair from two different saves (a kill between the
two renames) is refused on load rather than read as one model. The files hold no
wall-clock data (the stage timings stay in memory), so the same data and seed give
byte-identical files.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ._io import atomic_path, read_npz
from ._version import __version__
from .codebook import StateSpace
from .config import MODEL_KEYS
from .errors import ConfigError, IntrospectError, ModelError, ModelFileError
from .features import FeatureExtractor, FeatureSpec
from .hmm import HMMParams
from .labels import LabelSet
from .levels import FieldLevels
from .model import BehaviourModel
from .som import EvidenceMap

__all__ = ["SCHEMA_VERSION", "load_model", "save_model"]

SCHEMA_VERSION = 1
FORMAT = "introspect-behaviour-model"
JSON_NAME = "model.json"
NPZ_NAME = "arrays.npz"


def save_model(model: BehaviourModel, folder: str | Path) -> Path:
    """Write a fitted model to ``folder`` (created if needed); returns the folder."""
    model._check_fitted()
    if not isinstance(model.map_, EvidenceMap):
        raise ConfigError("only models whose evidence comes from the Kohonen map can be saved")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    space = model.state_space_
    hyper = model.get_params()
    hyper.pop("feature_spec")
    map_scalars, map_arrays = model.map_.to_arrays()
    meta: dict[str, Any] = {
        "format": FORMAT,
        "schema_version": SCHEMA_VERSION,
        "introspect_version": __version__,
        "numpy_version": np.__version__,
        "hyperparameters": hyper,
        "labels": model.label_set_.to_mapping(),
        "feature_spec": model.features_.spec_.to_mapping(),
        "map": map_scalars,
        "map_quality": model.map_quality_,
        "states": {"names": list(space.names), "ev": [list(e) for e in space.ev]},
        "training": {
            "log_likelihoods": list(model.log_likelihoods_),
            "n_iter": model.n_iter_,
            "converged": model.converged_,
            "empty_states": list(model.empty_states_),
            "n_windows": model.n_windows_,
        },
    }
    arrays: dict[str, npt.NDArray[Any]] = {
        "feature_mean": model.features_.mean_,
        "feature_scale": model.features_.scale_,
        "ab": space.ab,
        "interpretation": model.interpretation_,
        "counts": space.counts,
        "initial_startprob": space.startprob,
        "initial_transmat": space.transmat,
        "initial_emissionprob": space.emissionprob,
        "startprob": model.params_.startprob,
        "transmat": model.params_.transmat,
        "emissionprob": model.params_.emissionprob,
    }
    if model.levels_ is not None:
        arrays["level_edges"] = model.levels_.edges
        arrays["level_emissionprob"] = model.levels_.emissionprob
    arrays.update({f"map_{k}": v for k, v in map_arrays.items()})
    # Both files are complete before either is renamed: the npz goes to its temporary
    # name, its digest into the JSON, then the JSON is renamed, then the npz.
    with atomic_path(folder / NPZ_NAME) as npz_tmp:
        with npz_tmp.open("wb") as fh:
            np.savez(fh, allow_pickle=False, **arrays)
        meta["arrays_sha256"] = hashlib.sha256(npz_tmp.read_bytes()).hexdigest()
        try:  # a NaN or inf would make the file unreadable: refuse to write it
            text = json.dumps(meta, indent=2, sort_keys=True, allow_nan=False)
        except ValueError as err:
            raise ModelError(
                f"cannot save the model: a setting or statistic is not finite ({err})"
            ) from err
        with atomic_path(folder / JSON_NAME) as json_tmp:
            json_tmp.write_text(text + "\n", encoding="utf-8")
    return folder


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number a model file may hold")


def _check_finite(value: Any, where: str = "") -> None:
    """Raise ModelFileError on a number in a parsed JSON value that no float can hold.

    NaN and ±inf (``1e400`` parses as inf), and integers beyond the float range.
    """
    if isinstance(value, float) and not math.isfinite(value):
        raise ModelFileError(f"{JSON_NAME}: {where or 'a value'} is {value!r}; expected finite")
    if isinstance(value, int) and abs(value) > sys.float_info.max:
        raise ModelFileError(f"{JSON_NAME}: {where or 'a value'} is an integer beyond floats")
    if isinstance(value, dict):
        for k, v in value.items():
            _check_finite(v, f"{where}.{k}" if where else str(k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _check_finite(v, f"{where}[{i}]")


def _read(folder: Path) -> tuple[dict[str, Any], dict[str, npt.NDArray[Any]], bool]:
    """The parsed JSON, the arrays, and whether the npz is the one the JSON was saved with."""
    if not folder.is_dir():
        raise ModelFileError(f"{folder}: not a model folder (expected {JSON_NAME} and {NPZ_NAME})")
    try:
        text = (folder / JSON_NAME).read_text(encoding="utf-8")
        meta = json.loads(text, parse_constant=_no_constant)
    except FileNotFoundError as err:
        raise ModelFileError(f"{folder}: no {JSON_NAME}; is this an introspect model?") from err
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as err:
        raise ModelFileError(f"{folder / JSON_NAME}: not valid JSON ({err})") from err
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ModelFileError(f"{folder / JSON_NAME}: not an introspect model file")
    version = meta.get("schema_version")
    if not isinstance(version, int) or version > SCHEMA_VERSION or version < 1:
        raise ModelFileError(
            f"{folder / JSON_NAME}: schema version {version!r} is not supported by introspect "
            f"{__version__} (supports 1..{SCHEMA_VERSION}); upgrade introspect"
        )
    data, arrays = read_npz(folder / NPZ_NAME)
    _check_finite(meta)
    digest = meta.get("arrays_sha256")  # absent from files of earlier versions
    return meta, arrays, digest is None or digest == hashlib.sha256(data).hexdigest()


_KINDS = {"f": ("real numbers", "fiu"), "i": ("integers", "iu")}


def _need(
    arrays: dict[str, npt.NDArray[Any]],
    name: str,
    shape: tuple[int | None, ...],
    kind: str = "f",
) -> Any:
    """Array ``name`` checked for shape, dtype (``kind`` "f": real, "i": integer), finiteness."""
    if name not in arrays:
        raise ModelFileError(f"{NPZ_NAME}: missing array {name!r}")
    a = arrays[name]
    if a.ndim != len(shape) or any(
        s is not None and s != d for s, d in zip(shape, a.shape, strict=True)
    ):
        raise ModelFileError(f"{NPZ_NAME}: array {name!r} has shape {a.shape}, expected {shape}")
    what, kinds = _KINDS[kind]
    if a.dtype.kind not in kinds:
        raise ModelFileError(f"{NPZ_NAME}: array {name!r} has dtype {a.dtype}; expected {what}")
    if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        raise ModelFileError(f"{NPZ_NAME}: array {name!r} holds NaN or infinite values")
    return a.astype(np.float64 if kind == "f" else np.int64)


def load_model(folder: str | Path) -> BehaviourModel:
    """Read and validate a model folder written by :func:`save_model`.

    Raises
    ------
    ModelFileError
        A missing, truncated, tampered or foreign file, a schema version from a later
        introspect, or an ``arrays.npz`` that is not the one ``model.json`` was saved
        with (two different saves, e.g. after a kill between the two renames).
    """
    folder = Path(folder)
    meta, arrays, paired = _read(folder)
    mismatch = (
        f"{NPZ_NAME} is not the one {JSON_NAME} was saved with (its SHA-256 digest "
        "differs): the files come from two different saves or were altered. Save or "
        "learn the model again"
    )
    hint = "" if paired else f" ({mismatch})"
    try:
        model = _build(meta, arrays)
    except ModelFileError as err:
        raise ModelFileError(f"{folder}: {err}{hint}") from err
    except (
        IntrospectError,
        KeyError,
        TypeError,
        ValueError,
        AttributeError,
        IndexError,
        OverflowError,
    ) as err:  # a tampered value of the wrong type or size, wherever it is used
        raise ModelFileError(
            f"{folder}: invalid model file ({type(err).__name__}: {err}){hint}"
        ) from err
    if not paired:
        raise ModelFileError(f"{folder}: {mismatch}")
    return model


def _mapping(value: Any, name: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ModelFileError(f"{JSON_NAME}: {name!r} must be an object; got {value!r:.60}")
    return value


def _integer(value: Any, name: str, low: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ModelFileError(f"{JSON_NAME}: {name} must be an integer >= {low}; got {value!r:.60}")
    return value


def _hyperparameters(value: Any) -> dict[str, Any]:
    """The saved settings, each of the type a config file's [model] table would need.

    A name ``BehaviourModel`` does not take is refused when the model is built.
    """
    hyper = _mapping(value, "hyperparameters")
    for key, v in hyper.items():
        expected = MODEL_KEYS.get(key)
        if expected is None or v is None:
            continue
        if (isinstance(v, bool) and expected is not bool) or not isinstance(v, expected):
            raise ModelFileError(f"{JSON_NAME}: hyperparameter {key} has the wrong type: {v!r:.60}")
    return dict(hyper)


def _build(meta: dict[str, Any], arrays: dict[str, npt.NDArray[Any]]) -> BehaviourModel:
    """The model a file's JSON and arrays describe, every part checked as it is read."""
    label_set = LabelSet.from_mapping(_mapping(meta["labels"], "labels"))
    spec = FeatureSpec.from_mapping(_mapping(meta["feature_spec"], "feature_spec"))
    names, ev = _state_sets(meta)
    n, nf = len(names), len(spec.fields)
    evidence_map = _evidence_map(meta, arrays, ev, nf)
    m = evidence_map.n_evidence
    params, initial = _parameters(arrays, n, m)
    ab = _need(arrays, "ab", (n,), "i")
    interpretation = _need(arrays, "interpretation", (n,), "i")
    n_labels = len(label_set.all)
    for name, values in (("ab", ab), ("interpretation", interpretation)):
        if np.any(values < -1) or np.any(values >= n_labels):
            raise ModelFileError(f"{NPZ_NAME}: {name} names labels outside the label set")
    counts = _need(arrays, "counts", (n_labels, m), "i")
    if np.any(counts < 0):
        raise ModelFileError(f"{NPZ_NAME}: counts must be non-negative")

    hyper = _hyperparameters(meta["hyperparameters"])
    hyper.setdefault("field_levels", 0)  # files of earlier versions: the items alone
    model = BehaviourModel(feature_spec=spec, **hyper)
    model._check_state_settings()
    model.features_ = _features(arrays, spec)
    model.label_set_ = label_set
    model.map_ = evidence_map
    model.map_quality_ = _numbers(meta.get("map_quality", {}), "map_quality", "names to numbers")
    model.state_space_ = StateSpace(
        names=names,
        ab=ab,
        ev=ev,
        counts=counts,
        startprob=initial.startprob,
        transmat=initial.transmat,
        emissionprob=initial.emissionprob,
        label_set=label_set,
    )
    model.interpretation_ = interpretation
    model.params_ = params
    model.levels_ = _levels(model, arrays, nf, n)
    _read_training(model, _mapping(meta["training"], "training"), n)
    return model


def _state_sets(meta: dict[str, Any]) -> tuple[tuple[str, ...], tuple[tuple[int, ...], ...]]:
    """The states' names and evidence sets (``states.names``, ``states.ev``)."""
    states = _mapping(meta["states"], "states")
    if not isinstance(states["names"], list) or not isinstance(states["ev"], list):
        raise ModelFileError(f"{JSON_NAME}: states.names and states.ev must be lists")
    if not all(isinstance(n, str) for n in states["names"]):
        raise ModelFileError(f"{JSON_NAME}: states.names must be strings")
    names = tuple(states["names"])
    if len(set(names)) != len(names):
        raise ModelFileError(f"{JSON_NAME}: states.names repeat a name")
    if not all(isinstance(e, list) for e in states["ev"]):
        raise ModelFileError(f"{JSON_NAME}: states.ev must be lists of evidence items")
    ev = tuple(tuple(_integer(i, "an evidence item of states.ev") for i in e) for e in states["ev"])
    if len(ev) != len(names):
        raise ModelFileError(f"{JSON_NAME}: {len(ev)} evidence sets for {len(names)} states")
    return names, ev


def _evidence_map(
    meta: dict[str, Any],
    arrays: dict[str, npt.NDArray[Any]],
    ev: tuple[tuple[int, ...], ...],
    n_fields: int,
) -> EvidenceMap:
    """The Kohonen map (``map`` and the ``map_*`` arrays), consistent with ``ev`` and the spec."""
    map_arrays = {k[4:]: v for k, v in arrays.items() if k.startswith("map_")}
    for name, kind in (("weights", "f"), ("hits", "i"), ("peaks", "i")):
        if name in map_arrays:
            map_arrays[name] = _need(arrays, f"map_{name}", (None,) * map_arrays[name].ndim, kind)
    # cells are unit vectors, so no entry exceeds 1 (nor can squaring one overflow)
    if "weights" in map_arrays and np.any(np.abs(map_arrays["weights"]) > 1.0 + 1e-6):
        raise ModelFileError(
            f"{NPZ_NAME}: map_weights holds entries beyond ±1; cells are unit vectors"
        )
    map_scalars = _mapping(meta["map"], "map")
    _integer(map_scalars.get("dim"), "map.dim", low=1)
    evidence_map = EvidenceMap.from_arrays(map_scalars, map_arrays)
    m = evidence_map.n_evidence
    if any(i >= m for e in ev for i in e):
        raise ModelFileError(f"{JSON_NAME}: states.ev names evidence items beyond the map's {m}")
    if evidence_map.characteristic_vectors.shape[1] != n_fields:
        raise ModelFileError(
            f"the map's vectors have {evidence_map.n_features} fields; the spec has {n_fields}"
        )
    return evidence_map


def _parameters(arrays: dict[str, npt.NDArray[Any]], n: int, m: int) -> tuple[HMMParams, HMMParams]:
    """λ and λ0 over ``n`` states and ``m`` evidence items (plus e_start, e_end)."""

    def probabilities(name: str, shape: tuple[int, ...]) -> Any:
        values = _need(arrays, name, shape)
        if np.any(values < 0) or np.any(values > 1):
            raise ModelFileError(
                f"{NPZ_NAME}: the rows of {name!r} must hold probabilities in [0, 1] that sum "
                "to 1; some values lie outside [0, 1]"
            )
        return values

    try:
        params = HMMParams(
            probabilities("startprob", (n,)),
            probabilities("transmat", (n, n)),
            probabilities("emissionprob", (n, m + 2)),
        )
        initial = HMMParams(
            probabilities("initial_startprob", (n,)),
            probabilities("initial_transmat", (n, n)),
            probabilities("initial_emissionprob", (n, m + 2)),
        )
    except ModelError as err:
        raise ModelFileError(f"{NPZ_NAME}: {err}") from err
    return params, initial


def _features(arrays: dict[str, npt.NDArray[Any]], spec: FeatureSpec) -> FeatureExtractor:
    """The fitted feature normalisation (``feature_mean``, ``feature_scale``)."""
    nf = len(spec.fields)
    features = FeatureExtractor(spec)
    features.mean_ = _need(arrays, "feature_mean", (nf,))
    features.scale_ = _need(arrays, "feature_scale", (nf,))
    if np.any(features.scale_ < 1e-12):  # fitting makes a spread below 1e-12 into 1
        raise ModelFileError(f"{NPZ_NAME}: feature_scale must be positive (at least 1e-12)")
    features.columns_ = spec.raw_columns
    return features


def _numbers(value: Any, where: str, what: str) -> dict[str, float]:
    """A JSON object of numbers (not booleans) as a dict of floats; ``what`` for the error."""
    table = _mapping(value, where)
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in table.values()):
        raise ModelFileError(f"{JSON_NAME}: {where} must map {what}")
    return {str(k): float(v) for k, v in table.items()}


def _read_training(model: BehaviourModel, training: dict[str, Any], n: int) -> None:
    """The ``training`` record: log-likelihoods, iterations, convergence, empty states."""
    history = training["log_likelihoods"]
    if not isinstance(history, list) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in history
    ):
        raise ModelFileError(f"{JSON_NAME}: training.log_likelihoods must be a list of numbers")
    model.log_likelihoods_ = tuple(float(v) for v in history)
    model.n_iter_ = _integer(training["n_iter"], "training.n_iter")
    if not isinstance(training["converged"], bool):
        raise ModelFileError(f"{JSON_NAME}: training.converged must be true or false")
    model.converged_ = training["converged"]
    empty = training["empty_states"]
    if not isinstance(empty, list) or any(_integer(s, "training.empty_states") >= n for s in empty):
        raise ModelFileError(f"{JSON_NAME}: training.empty_states must list states (< {n})")
    model.empty_states_ = tuple(empty)
    model.n_windows_ = _integer(training["n_windows"], "training.n_windows")
    # Files of earlier versions hold the stage timings; they are read but no longer written.
    model.timings_ = _numbers(training.get("timings", {}), "training.timings", "stages to seconds")


def _levels(
    model: BehaviourModel, arrays: dict[str, npt.NDArray[Any]], n_fields: int, n_states: int
) -> FieldLevels | None:
    """The field levels of a model saved with ``field_levels`` > 0, checked; else None."""
    n_levels = model.field_levels
    if not n_levels:
        return None
    edges = _need(arrays, "level_edges", (n_fields, n_levels - 1))
    if np.any(np.diff(edges, axis=1) < 0):
        raise ModelFileError(f"{NPZ_NAME}: level_edges must be ascending within each field")
    phi = _need(arrays, "level_emissionprob", (n_fields, n_states, n_levels))
    if np.any(phi <= 0) or not np.allclose(phi.sum(axis=2), 1.0, rtol=0, atol=1e-9):
        raise ModelFileError(
            f"{NPZ_NAME}: each row of level_emissionprob must hold positive probabilities "
            "that sum to 1"
        )
    return FieldLevels(edges, phi, float(model.level_weight), float(model.item_weight))
