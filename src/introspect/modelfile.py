"""Model files: a folder with ``model.json`` (settings, names, labels) and ``arrays.npz`` (numbers).

Model files are data, never pickle: arrays are read with ``allow_pickle=False`` and
everything is validated on load (schema version, shapes, stochastic rows, finite
values), so a truncated, tampered or foreign file gives a :class:`ModelFileError`,
never a wrong model. Both files are written to temporary names and renamed.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ._io import atomic_path
from ._version import __version__
from .codebook import StateSpace
from .errors import ConfigError, IntrospectError, ModelError, ModelFileError
from .features import FeatureExtractor, FeatureSpec
from .hmm import HMMParams
from .labels import LabelSet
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
            "timings": model.timings_,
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
    arrays.update({f"map_{k}": v for k, v in map_arrays.items()})
    with atomic_path(folder / NPZ_NAME) as tmp, tmp.open("wb") as fh:
        np.savez(fh, allow_pickle=False, **arrays)
    with atomic_path(folder / JSON_NAME) as tmp:
        tmp.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return folder


def _read(folder: Path) -> tuple[dict[str, Any], dict[str, npt.NDArray[Any]]]:
    if not folder.is_dir():
        raise ModelFileError(f"{folder}: not a model folder (expected {JSON_NAME} and {NPZ_NAME})")
    try:
        meta = json.loads((folder / JSON_NAME).read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise ModelFileError(f"{folder}: no {JSON_NAME}; is this an introspect model?") from err
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ModelFileError(f"{folder / JSON_NAME}: not valid JSON ({err})") from err
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ModelFileError(f"{folder / JSON_NAME}: not an introspect model file")
    version = meta.get("schema_version")
    if not isinstance(version, int) or version > SCHEMA_VERSION or version < 1:
        raise ModelFileError(
            f"{folder / JSON_NAME}: schema version {version!r} is not supported by introspect "
            f"{__version__} (supports 1..{SCHEMA_VERSION}); upgrade introspect"
        )
    try:
        # numpy leaves its own handle open when the zip is corrupt; own the handle.
        with (folder / NPZ_NAME).open("rb") as fh, np.load(fh, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except FileNotFoundError as err:
        raise ModelFileError(f"{folder}: no {NPZ_NAME}") from err
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise ModelFileError(f"{folder / NPZ_NAME}: unreadable or truncated ({err})") from err
    return meta, arrays


def _need(arrays: dict[str, npt.NDArray[Any]], name: str, shape: tuple[int | None, ...]) -> Any:
    if name not in arrays:
        raise ModelFileError(f"{NPZ_NAME}: missing array {name!r}")
    a = arrays[name]
    if a.ndim != len(shape) or any(
        s is not None and s != d for s, d in zip(shape, a.shape, strict=True)
    ):
        raise ModelFileError(f"{NPZ_NAME}: array {name!r} has shape {a.shape}, expected {shape}")
    if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        raise ModelFileError(f"{NPZ_NAME}: array {name!r} holds NaN or infinite values")
    return a


def load_model(folder: str | Path) -> BehaviourModel:
    """Read and validate a model folder written by :func:`save_model`."""
    folder = Path(folder)
    meta, arrays = _read(folder)
    try:
        return _build(meta, arrays)
    except ModelFileError as err:
        raise ModelFileError(f"{folder}: {err}") from err
    except (IntrospectError, KeyError, TypeError, ValueError) as err:
        raise ModelFileError(f"{folder}: invalid model file ({type(err).__name__}: {err})") from err


def _build(meta: dict[str, Any], arrays: dict[str, npt.NDArray[Any]]) -> BehaviourModel:
    label_set = LabelSet.from_mapping(meta["labels"])
    spec = FeatureSpec.from_mapping(meta["feature_spec"])
    names = tuple(str(n) for n in meta["states"]["names"])
    ev = tuple(tuple(int(i) for i in e) for e in meta["states"]["ev"])
    n = len(names)
    if len(ev) != n:
        raise ModelFileError(f"{JSON_NAME}: {len(ev)} evidence sets for {n} states")
    evidence_map = EvidenceMap.from_arrays(
        meta["map"], {k[4:]: v for k, v in arrays.items() if k.startswith("map_")}
    )
    m = evidence_map.n_evidence
    nf = len(spec.fields)
    if evidence_map.characteristic_vectors.shape[1] != nf:
        raise ModelFileError(
            f"the map's vectors have {evidence_map.n_features} fields; the spec has {nf}"
        )
    try:
        params = HMMParams(
            _need(arrays, "startprob", (n,)),
            _need(arrays, "transmat", (n, n)),
            _need(arrays, "emissionprob", (n, m + 2)),
        )
        initial = HMMParams(
            _need(arrays, "initial_startprob", (n,)),
            _need(arrays, "initial_transmat", (n, n)),
            _need(arrays, "initial_emissionprob", (n, m + 2)),
        )
    except ModelError as err:
        raise ModelFileError(f"{NPZ_NAME}: {err}") from err
    ab = _need(arrays, "ab", (n,)).astype(np.int64)
    interpretation = _need(arrays, "interpretation", (n,)).astype(np.int64)
    n_labels = len(label_set.all)
    for name, values in (("ab", ab), ("interpretation", interpretation)):
        if np.any(values < -1) or np.any(values >= n_labels):
            raise ModelFileError(f"{NPZ_NAME}: {name} names labels outside the label set")
    counts = _need(arrays, "counts", (n_labels, m)).astype(np.int64)

    hyper = dict(meta["hyperparameters"])
    model = BehaviourModel(feature_spec=spec, **hyper)
    features = FeatureExtractor(spec)
    features.mean_ = _need(arrays, "feature_mean", (nf,)).astype(np.float64)
    features.scale_ = _need(arrays, "feature_scale", (nf,)).astype(np.float64)
    if np.any(features.scale_ <= 0):
        raise ModelFileError(f"{NPZ_NAME}: feature_scale must be positive")
    features.columns_ = spec.raw_columns
    model.features_ = features
    model.label_set_ = label_set
    model.map_ = evidence_map
    model.map_quality_ = dict(meta.get("map_quality", {}))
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
    training = meta["training"]
    model.log_likelihoods_ = tuple(float(v) for v in training["log_likelihoods"])
    model.n_iter_ = int(training["n_iter"])
    model.converged_ = bool(training["converged"])
    model.empty_states_ = tuple(int(s) for s in training["empty_states"])
    model.n_windows_ = int(training["n_windows"])
    model.timings_ = {str(k): float(v) for k, v in training["timings"].items()}
    return model
