"""The evaluation results folder: save and load an :class:`~introspect.evaluate.EvaluationResult`.

``introspect evaluate --out DIR`` writes it; ``introspect report --eval DIR`` reads it.
A results folder holds:

``results.csv``
    The result's table, one row per (method, map_dim, split, seed, fold), every column
    but ``evidence``: ``method, map_dim, split, seed, fold, accuracy, macro_f1,
    accuracy_interpreted, macro_f1_interpreted, observer_agreement, log_likelihood,
    n_evidence, n_states, n_windows``. Floats are written at full precision, so they
    load back bit for bit; empty cells are NaN.
``evidence.npz``
    The ``evidence`` column (each row's evidence item per test window, used by
    :func:`~introspect.evaluate.seed_stability`): arrays ``rows`` (row positions in
    ``results.csv``), ``offsets`` (``len(rows) + 1``) and ``items``, concatenated. Rows
    not listed have no evidence (the Gaussian-HMM baseline). Absent if no row has any.
``evaluation.json``
    ``format`` (``"introspect-evaluation"``), ``version``, ``labels`` (the label order of
    the confusion matrices), ``rows`` (the row count of ``results.csv``, checked on
    load) and ``confusion``: method → square matrix of counts, rows truth, columns the
    interpreted explanation, summed over seeds and folds.
``summary.csv``
    :meth:`~introspect.evaluate.EvaluationResult.summary` (mean and sd over seeds), for
    reading in a spreadsheet; derived, not read back.

Every file is written in full to a temporary name before any is renamed
(:func:`introspect._io.atomic_path`), so a failed save leaves the previous folder as it
was. ``evaluation.json`` also holds ``sha256``, the digest of each file it goes with
(``results.csv``, ``evidence.npz`` when written); on load, a file whose digest differs
(a folder mixing two saves, e.g. after a kill between the renames) is refused, and an
``evidence.npz`` the manifest does not list is ignored. Folders written before the
digests existed load with the row-count check alone. Arrays are read with
``allow_pickle=False``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from .._io import atomic_path
from ..errors import InputError
from ..evaluate import EvaluationResult

__all__ = ["RESULTS_FORMAT", "RESULTS_VERSION", "load_results", "save_results"]

RESULTS_FORMAT = "introspect-evaluation"
RESULTS_VERSION = 1
TABLE_NAME = "results.csv"
EVIDENCE_NAME = "evidence.npz"
MANIFEST_NAME = "evaluation.json"
SUMMARY_NAME = "summary.csv"

KEY_COLUMNS: dict[str, str] = {
    "method": "text",
    "map_dim": "integer",
    "split": "boolean",
    "seed": "integer",
    "fold": "integer",
}
"""The columns that identify a row, and the kind of value each holds."""
METRIC_COLUMNS: tuple[str, ...] = (
    "accuracy",
    "macro_f1",
    "accuracy_interpreted",
    "macro_f1_interpreted",
    "observer_agreement",
    "log_likelihood",
    "n_evidence",
    "n_states",
    "n_windows",
)


def save_results(result: EvaluationResult, folder: str | os.PathLike[str]) -> Path:
    """Write ``result`` to the results folder ``folder`` (created if needed); returns it.

    Parameters
    ----------
    result : EvaluationResult
    folder : path-like

    Raises
    ------
    InputError
        If the table lacks a required column.
    """
    folder = Path(folder)
    table = result.table
    missing = [c for c in (*KEY_COLUMNS, *METRIC_COLUMNS) if c not in table.columns]
    if missing:
        raise InputError(
            f"cannot save evaluation results: the table lacks columns {missing}; "
            "save the EvaluationResult that introspect.evaluate.evaluate returned"
        )
    folder.mkdir(parents=True, exist_ok=True)
    flat = table.drop(columns=["evidence"], errors="ignore").reset_index(drop=True)
    evidence_path = folder / EVIDENCE_NAME
    digests: dict[str, str] = {}
    # Every file is complete under a temporary name before any is renamed: a failure
    # leaves the previous folder as it was, and the digests in the manifest catch a
    # folder mixing two saves (a kill between the renames).
    with contextlib.ExitStack() as stack:

        def stage(name: str) -> Path:
            tmp: Path = stack.enter_context(atomic_path(folder / name))
            return tmp

        tmp = stage(TABLE_NAME)
        flat.to_csv(tmp, index=False)
        digests[TABLE_NAME] = _sha256(tmp)

        rows, parts = [], []
        if "evidence" in table.columns:
            for k, value in enumerate(table["evidence"]):
                if value is not None and not (isinstance(value, float) and math.isnan(value)):
                    rows.append(k)
                    parts.append(np.asarray(value, dtype=np.int64).ravel())
        if rows:
            lengths = [p.shape[0] for p in parts]
            tmp = stage(EVIDENCE_NAME)
            with open(tmp, "wb") as fh:
                np.savez_compressed(
                    fh,
                    rows=np.array(rows, dtype=np.int64),
                    offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
                    items=np.concatenate(parts),
                )
            digests[EVIDENCE_NAME] = _sha256(tmp)

        tmp = stage(SUMMARY_NAME)
        result.summary().to_csv(tmp, index=False)

        manifest = {
            "format": RESULTS_FORMAT,
            "version": RESULTS_VERSION,
            "labels": list(result.labels),
            "rows": len(flat),
            "confusion": {
                str(method): np.asarray(matrix, dtype=np.int64).tolist()
                for method, matrix in sorted(result.confusion.items())
            },
            "sha256": digests,
        }
        tmp = stage(MANIFEST_NAME)
        tmp.write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    if not rows and evidence_path.exists():  # a stale file; the manifest does not list it
        evidence_path.unlink()
    return folder


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _bad(path: Path, problem: str) -> InputError:
    return InputError(
        f"{path}: {problem}; this is not an intact results folder, write it again with "
        "'introspect evaluate --out DIR'"
    )


def _read_manifest(folder: Path) -> dict[str, Any]:
    path = folder / MANIFEST_NAME
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise InputError(
            f"{folder}: no {MANIFEST_NAME}; expected a results folder written by "
            "'introspect evaluate --out DIR' (results.csv, evaluation.json)"
        ) from err
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise _bad(path, f"unreadable JSON ({err})") from err
    if not isinstance(manifest, dict) or manifest.get("format") != RESULTS_FORMAT:
        raise _bad(path, f"the format is not {RESULTS_FORMAT!r}")
    if manifest.get("version") != RESULTS_VERSION:
        raise InputError(
            f"{path}: results version {manifest.get('version')!r}; this introspect reads "
            f"version {RESULTS_VERSION}. Re-run the evaluation with this version."
        )
    labels = manifest.get("labels")
    if not isinstance(labels, list) or not labels or not all(isinstance(x, str) for x in labels):
        raise _bad(path, "'labels' must be a non-empty list of strings")
    if not isinstance(manifest.get("rows"), int):
        raise _bad(path, "'rows' must be an integer")
    if not isinstance(manifest.get("confusion"), dict):
        raise _bad(path, "'confusion' must map methods to matrices")
    digests = manifest.get("sha256", {})  # absent from folders of earlier versions
    if not isinstance(digests, dict) or not all(isinstance(v, str) for v in digests.values()):
        raise _bad(path, "'sha256' must map file names to digests")
    if not set(digests) <= {TABLE_NAME, EVIDENCE_NAME}:
        raise _bad(path, f"'sha256' names files other than {TABLE_NAME} and {EVIDENCE_NAME}")
    return manifest


def _check_digests(folder: Path, manifest: dict[str, Any]) -> None:
    """Refuse files that are not the ones the manifest was written with."""
    for name, digest in manifest.get("sha256", {}).items():
        path = folder / str(name)
        if not path.is_file():
            raise _bad(path, f"missing, but {MANIFEST_NAME} lists it")
        if _sha256(path) != digest:
            raise _bad(
                path,
                f"not the file {MANIFEST_NAME} was written with (its SHA-256 digest "
                "differs): the folder mixes two saves or was altered",
            )


def _confusion(path: Path, manifest: dict[str, Any]) -> dict[str, npt.NDArray[np.int64]]:
    n = len(manifest["labels"])
    out = {}
    for method, rows in manifest["confusion"].items():
        try:
            matrix = np.array(rows, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise _bad(path, f"the confusion matrix of {method!r} is not numeric") from err
        if matrix.shape != (n, n):
            raise _bad(
                path,
                f"the confusion matrix of {method!r} has shape {matrix.shape}, "
                f"expected ({n}, {n}) for {n} labels",
            )
        if not np.all(np.isfinite(matrix)) or np.any(matrix < 0) or np.any(matrix % 1):
            raise _bad(path, f"the confusion matrix of {method!r} must hold counts")
        out[str(method)] = matrix.astype(np.int64)
    return out


def _read_table(folder: Path, n_rows: int) -> pd.DataFrame:
    path = folder / TABLE_NAME
    try:
        table = pd.read_csv(path, dtype={"method": str})
    except FileNotFoundError as err:
        raise InputError(f"{folder}: no {TABLE_NAME}; expected a results folder") from err
    except (OSError, ValueError, pd.errors.ParserError) as err:
        raise _bad(path, f"unreadable CSV ({err})") from err
    missing = [c for c in (*KEY_COLUMNS, *METRIC_COLUMNS) if c not in table.columns]
    if missing:
        raise _bad(path, f"missing columns {missing}")
    if len(table) != n_rows:
        raise _bad(path, f"{len(table)} rows, but {MANIFEST_NAME} says {n_rows}")
    checks: dict[str, Callable[[Any], bool]] = {
        "integer": pd.api.types.is_integer_dtype,
        "boolean": pd.api.types.is_bool_dtype,
        "text": lambda _: True,
    }
    for column, kind in KEY_COLUMNS.items():
        if not checks[kind](table[column]):
            raise _bad(path, f"column {column!r} must hold {kind} values only")
    for column in METRIC_COLUMNS:
        if not pd.api.types.is_numeric_dtype(table[column]):
            raise _bad(path, f"column {column!r} must be numeric")
    return table


def _read_evidence(
    folder: Path, n_rows: int, manifest: dict[str, Any]
) -> list[npt.NDArray[np.int64] | None]:
    out: list[npt.NDArray[np.int64] | None] = [None] * n_rows
    path = folder / EVIDENCE_NAME
    if not path.exists():
        return out
    if "sha256" in manifest and EVIDENCE_NAME not in manifest["sha256"]:
        return out  # a stale file the manifest does not list
    try:
        with np.load(path, allow_pickle=False) as data:
            rows, offsets, items = data["rows"], data["offsets"], data["items"]
    except (OSError, ValueError, KeyError) as err:
        raise _bad(path, f"unreadable evidence arrays ({err})") from err
    if (
        rows.ndim != 1
        or offsets.shape != (rows.shape[0] + 1,)
        or items.ndim != 1
        or offsets[0] != 0
        or offsets[-1] != items.shape[0]
        or np.any(np.diff(offsets) < 0)
        or np.any(rows < 0)
        or np.any(rows >= n_rows)
    ):
        raise _bad(path, "inconsistent evidence arrays (rows, offsets, items)")
    for k, row in enumerate(rows):
        out[int(row)] = items[offsets[k] : offsets[k + 1]].astype(np.int64)
    return out


def load_results(folder: str | os.PathLike[str]) -> EvaluationResult:
    """Read a results folder written by :func:`save_results`.

    Returns
    -------
    EvaluationResult
        The table (with its ``evidence`` column restored), the confusion matrices and
        the labels.

    Raises
    ------
    InputError
        If the folder or a file is missing, unreadable, of another format or version,
        or inconsistent.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(
            f"{folder}: not a folder; pass the results folder written by "
            "'introspect evaluate --out DIR'"
        )
    manifest = _read_manifest(folder)
    confusion = _confusion(folder / MANIFEST_NAME, manifest)
    table = _read_table(folder, manifest["rows"])
    table["evidence"] = pd.Series(_read_evidence(folder, len(table), manifest), dtype=object)
    _check_digests(folder, manifest)
    return EvaluationResult(table=table, confusion=confusion, labels=tuple(manifest["labels"]))
