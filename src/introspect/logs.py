"""Reading, validating, resampling and writing logs: CSV/Parquet files or folders ↔ Trajectories.

This is the edge of the library where the input contract (design §2, and
``docs/input-format.md``) is enforced: a log is a long table with a ``trajectory`` column
(run id), a ``t`` column (seconds), numeric raw feature columns, and optional ``label``
(the observer's sparse marks) and ``truth`` (ground truth for evaluation) columns.
Anything that breaks the contract raises :class:`~introspect.errors.InputError` with a
message naming the file, the trajectory, the row and the column; anything accepted
with a change (a skipped short run, a resampled irregular run, an ignored text column)
issues a :class:`~introspect.errors.DataWarning`.

Row numbers in messages count data rows from 1, the header not counted (row N of a CSV
file is on line N + 1), and always point at the row as it stands in the file, whatever
the order the rows of a trajectory come in.

Three layers live here: the public functions (:func:`load_logs`,
:func:`trajectories_from_frame`, :func:`write_logs`), the validation that turns a
table into runs, and the pure resampling kernels (:func:`is_regular`,
:func:`regular_grid`, :func:`interpolate_linear`, :func:`place_marks`,
:func:`hold_previous`), which take arrays and do no validation. Nothing here computes
features or knows the navigation task beyond the default label set.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd
import pyarrow
import pyarrow.parquet

from ._io import atomic_path
from .errors import ConfigError, DataWarning, InputError
from .labels import NAVIGATION_LABELS, NOMARK, LabelSet
from .trajectories import Trajectories, Trajectory

__all__ = [
    "RATE_TOLERANCE",
    "RESERVED_COLUMNS",
    "STEP_TOLERANCE",
    "hold_previous",
    "interpolate_linear",
    "is_regular",
    "load_logs",
    "place_marks",
    "regular_grid",
    "trajectories_from_frame",
    "write_logs",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
StrArray = npt.NDArray[np.str_]

RESERVED_COLUMNS: tuple[str, ...] = ("trajectory", "t", "label", "truth")
"""Columns with a fixed meaning; every other numeric column is a raw feature."""

STEP_TOLERANCE = 0.10
"""A run is regular only if every time step is within this fraction of ``1 / rate_hz``."""

RATE_TOLERANCE = 0.01
"""... and its mean time step is within this fraction of ``1 / rate_hz``."""

_SUFFIXES = (".csv", ".parquet")
_GRID_EPS = 1e-6  # fraction of a step: times this close to a grid sample are on it
_MAX_LISTED = 10  # trajectories named one by one in a warning


# ---------------------------------------------------------------------------------------
# Pure kernels: arrays in, arrays out, no validation.
# ---------------------------------------------------------------------------------------


def is_regular(t: FloatArray, rate_hz: float) -> bool:
    """Whether sample times ``t`` already follow a steady ``rate_hz`` rate.

    Parameters
    ----------
    t : array of shape (n,)
        Strictly increasing sample times in seconds.
    rate_hz : float
        The configured rate.

    Returns
    -------
    bool
        True if every step ``t[i+1] - t[i]`` is within :data:`STEP_TOLERANCE` of
        ``1 / rate_hz`` and the mean step is within :data:`RATE_TOLERANCE` of it. A run
        of fewer than two samples is regular.
    """
    if t.shape[0] < 2:
        return True
    step = 1.0 / rate_hz
    steps = np.diff(t)
    if np.any(np.abs(steps - step) > STEP_TOLERANCE * step):
        return False
    mean = (t[-1] - t[0]) / (t.shape[0] - 1)
    return bool(abs(mean - step) <= RATE_TOLERANCE * step)


def regular_grid(t0: float, t_last: float, rate_hz: float) -> FloatArray:
    """The grid ``t0 + k / rate_hz`` for k = 0, 1, ... up to ``t_last`` (never beyond it).

    Returns
    -------
    array of shape (m,)
        Grid times; ``m = floor((t_last - t0) * rate_hz) + 1``, with times within a
        millionth of a step below ``t_last`` counted as reaching it.
    """
    m = math.floor((t_last - t0) * rate_hz + _GRID_EPS) + 1
    grid: FloatArray = t0 + np.arange(m, dtype=np.float64) / rate_hz
    return grid


def interpolate_linear(t: FloatArray, values: FloatArray, grid: FloatArray) -> FloatArray:
    """Linear interpolation of every column of ``values`` at the ``grid`` times.

    Parameters
    ----------
    t : array of shape (n,)
        Strictly increasing sample times, n >= 2.
    values : array of shape (n, k)
        Values at those times.
    grid : array of shape (m,)
        Times within ``[t[0], t[-1]]``.

    Returns
    -------
    array of shape (m, k)
        Same as ``numpy.interp`` column by column; a grid time equal to a sample time
        returns that sample's values exactly.
    """
    left = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, t.shape[0] - 2)
    weight = ((grid - t[left]) / (t[left + 1] - t[left]))[:, None]
    out: FloatArray = values[left] * (1.0 - weight) + values[left + 1] * weight
    return out


def place_marks(
    t: FloatArray, labels: StrArray, grid: FloatArray, rate_hz: float
) -> tuple[StrArray, int]:
    """Move each label mark to the nearest grid sample at or after it.

    A label is a sparse mark (the observer saying "this is happening now"), so it is
    neither interpolated nor held: each non-``nomark`` label at time τ lands on the
    first grid sample at or after τ (the last grid sample if τ is past it); every
    other grid sample is ``nomark``. When several marks land on the same grid sample
    the latest one is kept.

    Parameters
    ----------
    t : array of shape (n,)
        Sample times.
    labels : array of shape (n,) of str
        Labels, ``"nomark"`` where unmarked.
    grid : array of shape (m,)
        Regular grid starting at ``t[0]``.
    rate_hz : float
        The grid's rate.

    Returns
    -------
    marks : array of shape (m,) of str
        The labels on the grid.
    n_merged : int
        Marks that shared a grid sample with a later mark and were dropped.
    """
    width = np.result_type(labels.dtype, np.array(NOMARK).dtype)  # room for "nomark"
    out = np.full(grid.shape[0], NOMARK, dtype=width)
    marked = np.flatnonzero(labels != NOMARK)
    if marked.size == 0:
        return out, 0
    position = np.ceil((t[marked] - grid[0]) * rate_hz - _GRID_EPS).astype(np.int64)
    position = np.clip(position, 0, grid.shape[0] - 1)
    # Keep the latest mark of each grid sample: unique over the reversed positions.
    unique, first_reversed = np.unique(position[::-1], return_index=True)
    keep = marked[marked.size - 1 - first_reversed]
    out[unique] = labels[keep]
    return out, int(marked.size - unique.size)


def hold_previous(t: FloatArray, values: StrArray, grid: FloatArray, rate_hz: float) -> StrArray:
    """Zero-order hold: each grid sample takes the value of the latest sample at or before it.

    Parameters
    ----------
    t : array of shape (n,)
        Sample times; ``grid[0] == t[0]``.
    values : array of shape (n,)
        Values at those times.
    grid : array of shape (m,)
        Grid times.
    rate_hz : float
        The grid's rate (sets the tolerance for a time to count as on a grid sample).

    Returns
    -------
    array of shape (m,)
    """
    index = np.searchsorted(t, grid + _GRID_EPS / rate_hz, side="right") - 1
    out: StrArray = values[np.clip(index, 0, t.shape[0] - 1)]
    return out


# ---------------------------------------------------------------------------------------
# Validation of one table.
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Resampled:
    """What resampling did to one run (for the warning)."""

    id: str
    n_before: int
    n_after: int
    mean_rate_hz: float
    max_step: float
    n_merged: int


@dataclass(frozen=True)
class _Parsed:
    """The validated content of one table, before warnings are issued."""

    source: str
    runs: tuple[Trajectory, ...]
    columns: tuple[str, ...]
    skipped: tuple[tuple[str, int], ...]
    resampled: tuple[_Resampled, ...]
    ignored: tuple[str, ...]
    unnamed: tuple[int, ...]
    longest: tuple[str, int]


def _short(value: object, limit: int = 60) -> str:
    """``repr(value)``, a long string cut to ``limit`` characters (binary files make huge cells)."""
    if isinstance(value, str):
        return repr(value) if len(value) <= limit else repr(value[:limit]) + "…"
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "…"


def _show(names: Sequence[str], limit: int = 30) -> str:
    """A list of names as ``['a', 'b']``, each and the list cut to a readable size."""
    shown = [_short(n, 40) for n in names[:limit]]
    more = f", … {len(names) - limit} more" if len(names) > limit else ""
    return "[" + ", ".join(shown) + more + "]"


def _where(source: str, row: int, column: str, trajectory: str | None = None) -> str:
    place = f"row {row}, column {_short(column, 40)}"
    if trajectory is not None:
        place = f"trajectory {_short(trajectory, 40)}, {place}"
    return f"{source}: {place}"


def _to_float(values: npt.NDArray[Any]) -> FloatArray:
    """Parse an object array to float64; cells that are not real numbers become NaN."""
    try:
        parsed = np.asarray(pd.to_numeric(values, errors="coerce"))
    except (TypeError, ValueError, OverflowError):  # e.g. an int too large for a float
        parsed = np.empty(0, dtype=object)
    if parsed.shape == values.shape and parsed.dtype.kind in "biuf":
        return parsed.astype(np.float64)
    out = np.full(values.shape[0], np.nan)  # exotic cells (complex, huge ints): one by one
    for i, v in enumerate(values):
        if isinstance(v, str | int | float | np.integer | np.floating):
            with contextlib.suppress(TypeError, ValueError, OverflowError):
                out[i] = float(v)
    return out


def _describe_bad(value: Any, number: float, missing: bool) -> str:
    """Describe a cell that is not a finite number."""
    if (
        missing
        or (isinstance(value, float | np.floating) and math.isnan(value))
        or (isinstance(value, str) and not value.strip())
    ):
        return "missing value (empty or NaN)"
    if isinstance(value, float | np.floating):
        return f"infinite value {float(value)!r}"
    if math.isinf(number):
        return f"infinite value {_short(value)}"
    if isinstance(value, str) and value.strip().lower() in {"nan", "+nan", "-nan"}:
        return f"NaN value {_short(value)}"
    return f"non-numeric value {_short(value)}"


def _numeric(series: pd.Series[Any]) -> tuple[FloatArray, int | None, str]:
    """Parse one column as float64.

    Returns
    -------
    values : array of shape (n,)
    first_bad : int or None
        Position of the first cell that is not a finite number.
    problem : str
        Description of that cell ("" if none).
    """
    kind = series.dtype.kind
    if kind in "biuf":
        values = series.to_numpy(dtype=np.float64, na_value=np.nan)
        bad = ~np.isfinite(values)
        if not bad.any():
            return values, None, ""
        i = int(np.argmax(bad))
        return values, i, _describe_bad(float(values[i]), float(values[i]), missing=False)
    cells = series.to_numpy(dtype=object)
    if kind in "mMc":  # dates, durations, complex: never raw numbers
        i = int(np.argmax(~pd.isna(cells))) if cells.size else 0
        return np.full(cells.shape[0], np.nan), i, f"non-numeric value {_short(cells[i])}"
    values = _to_float(cells)
    missing = pd.isna(cells)
    bad = missing | ~np.isfinite(values)
    if not bad.any():
        return values, None, ""
    i = int(np.argmax(bad))
    return values, i, _describe_bad(cells[i], float(values[i]), missing=bool(missing[i]))


def _holds_numbers(series: pd.Series[Any]) -> bool:
    """Whether a column counts as numeric: numeric dtype, all-empty, or any number in it."""
    kind = series.dtype.kind
    if kind in "biuf":
        return True
    if kind in "mMc":
        return False
    cells = series.to_numpy(dtype=object)
    missing = pd.isna(cells)
    return bool(missing.all() or (~np.isnan(_to_float(cells[~missing]))).any())


def _as_str(cells: npt.NDArray[Any]) -> StrArray:
    """An object array as str, missing cells as ``""``."""
    blanked = np.where(pd.isna(cells), "", cells)
    try:
        return blanked.astype(np.str_)
    except (TypeError, ValueError):  # cells holding sequences: convert one by one
        return np.array([str(c) for c in blanked], dtype=np.str_)


def _text(series: pd.Series[Any]) -> StrArray:
    """A label-like column as str, with missing and empty cells as ``nomark``."""
    out = _as_str(series.to_numpy(dtype=object))
    marked: StrArray = np.where(out == "", NOMARK, out)  # np.where widens the str dtype
    return marked


def _ids(series: pd.Series[Any], source: str, rows: IntArray) -> StrArray:
    """The ``trajectory`` column as str; integral floats (a pandas upcast) print as ints."""
    kind = series.dtype.kind
    if kind in "iub":
        return series.to_numpy().astype(np.str_)
    if kind == "f":
        values = series.to_numpy(dtype=np.float64)
        missing = np.isnan(values)
        if not missing.any() and np.all(np.abs(values) < 2.0**53) and np.all(values % 1 == 0):
            return values.astype(np.int64).astype(np.str_)
        out = values.astype(np.str_)
    else:
        out = _as_str(series.to_numpy(dtype=object))
        missing = out == ""
    if missing.any():
        i = int(np.argmax(missing))
        raise InputError(
            f"{_where(source, int(rows[i]), 'trajectory')}: missing run id; every row needs "
            "the id of the trajectory (run) it belongs to"
        )
    return out


def _check_labels(
    values: StrArray,
    column: str,
    label_set: LabelSet,
    source: str,
    rows: IntArray,
    ids: StrArray,
) -> None:
    allowed = label_set.all
    unknown = ~np.isin(values, allowed)
    if not unknown.any():
        return
    i = int(np.argmax(unknown))
    names = [str(v) for v in pd.unique(values[unknown])]
    raise InputError(
        f"{source}: column {column!r} has value(s) outside the label set: {_show(names)} "
        f"(first at row {int(rows[i])}, trajectory {_short(str(ids[i]), 40)}); allowed: "
        f"{list(allowed)}, or empty for {NOMARK!r}. Fix the log, or declare these labels "
        "in the [labels] table of the config"
    )


def _missing_columns_message(source: str, frame: pd.DataFrame, missing: list[str]) -> str:
    found = [str(c) for c in frame.columns]
    hints = []
    for name in missing:
        close = [c for c in found if c.strip().lower() == name]
        if close:
            hints.append(f"found {close[0]!r}: names are case- and space-sensitive")
        elif name in [str(n) for n in frame.index.names if n is not None]:
            hints.append(f"{name!r} is the table's index: call reset_index() first")
    if len(found) == 1 and any(sep in found[0] for sep in ";\t|"):
        hints.append("the file seems not to be comma-separated")
    hint = f" ({'; '.join(hints)})" if hints else ""
    names = ", ".join(repr(m) for m in missing)
    return (
        f"{source}: missing required column(s) {names}; found columns {_show(found)}{hint}. "
        "A log needs a 'trajectory' column (run id) and a 't' column (time in seconds)"
    )


def _choose_columns(
    frame: pd.DataFrame, source: str, columns: tuple[str, ...] | None
) -> tuple[list[str], list[str]]:
    """The raw feature columns (file order) and the ignored non-numeric ones."""
    found = [str(c) for c in frame.columns]
    if columns is not None:
        absent = [c for c in columns if c not in found]
        if absent:
            raise InputError(
                f"{source}: columns= names column(s) {_show(absent)} that the log does not have; "
                f"found columns {_show(found)}"
            )
        wanted = set(columns)
        return [c for c in found if c in wanted], []
    candidates = [c for c in found if c not in RESERVED_COLUMNS]
    raw = [c for c in candidates if _holds_numbers(frame[c])]
    ignored = [c for c in candidates if c not in raw]
    if not raw:
        text = f"; non-numeric: {_show(ignored)}" if ignored else ""
        raise InputError(
            f"{source}: no raw feature columns: found columns {_show(found)} (reserved: "
            f"{list(RESERVED_COLUMNS)}{text}). Add numeric feature columns to the log"
        )
    return raw, ignored


def _check_time_order(
    t: FloatArray,
    codes: IntArray,
    order: IntArray,
    ids: StrArray,
    source: str,
    rows: IntArray,
) -> None:
    """Raise on the first sample (in file order) whose time is not after its run's previous."""
    codes_s = codes[order]
    backwards = np.flatnonzero((codes_s[1:] == codes_s[:-1]) & (np.diff(t[order]) <= 0))
    if not backwards.size:
        return
    k = int(backwards[np.argmin(order[backwards + 1])])
    prev, cur = int(order[k]), int(order[k + 1])
    before, now = float(t[prev]), float(t[cur])
    what = (
        f"duplicated time {now!r} (also at row {int(rows[prev])})"
        if now == before
        else f"time {now!r} is before the previous sample's time {before!r} (row {int(rows[prev])})"
    )
    raise InputError(
        f"{_where(source, int(rows[cur]), 't', str(ids[cur]))}: {what}; t must be strictly "
        "increasing within a trajectory (a run's rows may be interleaved with other runs' "
        "rows, but must come in time order)"
    )


def _cut_runs(
    ids: list[str],
    bounds: IntArray,
    t: FloatArray,
    raw: FloatArray,
    labels: StrArray,
    truth: StrArray | None,
    rate_hz: float,
    min_length: int,
) -> tuple[list[Trajectory], list[tuple[str, int]], list[_Resampled], tuple[str, int]]:
    """Cut rows sorted by run into Trajectory values, resampling irregular runs.

    Returns the kept runs, the skipped ``(id, length)``, the resampling records and the
    longest run ``(id, length)``.
    """
    runs: list[Trajectory] = []
    skipped: list[tuple[str, int]] = []
    resampled: list[_Resampled] = []
    longest = ("", -1)
    for g, run_id in enumerate(ids):
        lo, hi = int(bounds[g]), int(bounds[g + 1])
        run_t, run_raw, run_labels = t[lo:hi], raw[lo:hi], labels[lo:hi]
        run_truth = truth[lo:hi] if truth is not None else None
        record = None
        if not is_regular(run_t, rate_hz):
            grid = regular_grid(float(run_t[0]), float(run_t[-1]), rate_hz)
            marks, merged = place_marks(run_t, run_labels, grid, rate_hz)
            record = _Resampled(
                id=run_id,
                n_before=hi - lo,
                n_after=grid.shape[0],
                mean_rate_hz=(hi - lo - 1) / float(run_t[-1] - run_t[0]),
                max_step=float(np.max(np.diff(run_t))),
                n_merged=merged,
            )
            run_raw = interpolate_linear(run_t, run_raw, grid)
            if run_truth is not None:
                run_truth = hold_previous(run_t, run_truth, grid, rate_hz)
            run_t, run_labels = grid, marks
        length = run_t.shape[0]
        if length > longest[1]:
            longest = (run_id, length)
        if length < min_length:
            skipped.append((run_id, length))
            continue
        if record is not None:
            resampled.append(record)
        runs.append(Trajectory(run_id, run_t, run_raw, run_labels, run_truth))
    return runs, skipped, resampled, longest


def _parse(
    frame: pd.DataFrame,
    *,
    source: str,
    label_set: LabelSet,
    rate_hz: float,
    min_length: int,
    columns: tuple[str, ...] | None,
    rows: IntArray | None = None,
    unnamed: tuple[int, ...] = (),
) -> _Parsed:
    """Validate one table and cut it into runs; warnings are left to the caller.

    ``rows`` gives the 1-based row number in the file of each row of ``frame``
    (default: its position).
    """
    names = [str(c) for c in frame.columns]
    duplicated = sorted({c for c in names if names.count(c) > 1})
    if duplicated:
        raise InputError(
            f"{source}: duplicated column name(s) {_show(duplicated)}; each column must appear once"
        )
    missing = [c for c in ("trajectory", "t") if c not in names]
    if missing:
        raise InputError(_missing_columns_message(source, frame, missing))
    if len(frame) == 0:
        raise InputError(
            f"{source}: no data rows (columns found: {_show(names)}); expected one row per sample"
        )
    frame = frame.set_axis(names, axis=1)
    row_numbers: IntArray = np.arange(1, len(frame) + 1, dtype=np.int64) if rows is None else rows

    raw_columns, ignored = _choose_columns(frame, source, columns)
    ids = _ids(frame["trajectory"], source, row_numbers)

    t, bad, problem = _numeric(frame["t"])
    if bad is not None:
        raise InputError(
            f"{_where(source, int(row_numbers[bad]), 't', str(ids[bad]))}: {problem}; "
            "expected a finite time in seconds"
        )

    n = len(frame)
    raw = np.empty((n, len(raw_columns)), dtype=np.float64)
    first: tuple[int, str, str] | None = None
    for j, name in enumerate(raw_columns):
        raw[:, j], bad, problem = _numeric(frame[name])
        if bad is not None and (first is None or bad < first[0]):
            first = (bad, name, problem)
    if first is not None:
        bad, name, problem = first
        raise InputError(
            f"{_where(source, int(row_numbers[bad]), name, str(ids[bad]))}: {problem}; "
            "raw feature values must be finite numbers"
        )

    labels = _text(frame["label"]) if "label" in names else np.full(n, NOMARK)
    _check_labels(labels, "label", label_set, source, row_numbers, ids)
    truth: StrArray | None = None
    if "truth" in names:
        truth = _text(frame["truth"])
        _check_labels(truth, "truth", label_set, source, row_numbers, ids)

    # Group rows by run, keeping file order within each run and first appearance across.
    codes_, uniques = pd.factorize(ids, sort=False)
    codes = np.asarray(codes_, dtype=np.int64)
    order = np.argsort(codes, kind="stable")
    _check_time_order(t, codes, order, ids, source, row_numbers)
    bounds = np.concatenate([[0], np.cumsum(np.bincount(codes, minlength=len(uniques)))])
    runs, skipped, resampled, longest = _cut_runs(
        [str(u) for u in uniques],
        bounds,
        t[order],
        raw[order],
        labels[order],
        truth[order] if truth is not None else None,
        rate_hz,
        min_length,
    )
    return _Parsed(
        source=source,
        runs=tuple(runs),
        columns=tuple(raw_columns),
        skipped=tuple(skipped),
        resampled=tuple(resampled),
        ignored=tuple(ignored),
        unnamed=unnamed,
        longest=longest,
    )


# ---------------------------------------------------------------------------------------
# Warnings and the assembly of parsed tables.
# ---------------------------------------------------------------------------------------


def _listing(items: Sequence[str]) -> str:
    shown = ", ".join(items[:_MAX_LISTED])
    if len(items) > _MAX_LISTED:
        shown += f", and {len(items) - _MAX_LISTED} more"
    return shown


def _plural(count: int, word: str) -> str:
    if count == 1:
        return f"{count} {word}"
    return f"{count} {word[:-1]}ies" if word.endswith("y") else f"{count} {word}s"


def _warn(parsed: _Parsed, rate_hz: float, min_length: int, stacklevel: int) -> None:
    source = parsed.source
    if parsed.unnamed or parsed.ignored:
        parts = []
        if parsed.unnamed:
            parts.append(
                f"unnamed column(s) at position(s) {list(parsed.unnamed)} (an index saved "
                "with the data? write it with index=False)"
            )
        if parsed.ignored:
            parts.append(f"column(s) {_show(parsed.ignored)} holding no numbers")
        warnings.warn(
            f"{source}: ignored {' and '.join(parts)}; they are not raw features. Pass "
            "columns=[...] to choose the raw columns explicitly",
            DataWarning,
            stacklevel=stacklevel,
        )
    if parsed.skipped:
        listed = [f"{_short(i, 40)} ({_plural(n, 'sample')})" for i, n in parsed.skipped]
        warnings.warn(
            f"{source}: skipped {_plural(len(parsed.skipped), 'trajectory')} shorter than "
            f"min_length = {min_length} samples: {_listing(listed)}",
            DataWarning,
            stacklevel=stacklevel,
        )
    if parsed.resampled:
        listed = []
        for r in parsed.resampled:
            merged = f", {_plural(r.n_merged, 'mark')} merged" if r.n_merged else ""
            listed.append(
                f"{_short(r.id, 40)} (mean rate {r.mean_rate_hz:.4g} Hz, largest step "
                f"{r.max_step:.4g} s, {r.n_before} → {r.n_after} samples{merged})"
            )
        count = len(parsed.resampled)
        warnings.warn(
            f"{source}: resampled {_plural(count, 'trajectory')} with irregular sampling "
            f"onto a regular {rate_hz:g} Hz grid: {_listing(listed)}. Raw columns are "
            "linearly interpolated, each label mark moves to the next grid sample, truth "
            "is held from the previous sample; if the log's steady rate is another, pass "
            "it as rate_hz",
            DataWarning,
            stacklevel=stacklevel,
        )


def _all_skipped(source: str, parsed: Sequence[_Parsed], min_length: int) -> InputError:
    best = max((p.longest for p in parsed), key=lambda item: item[1])
    return InputError(
        f"{source}: every trajectory is shorter than min_length = {min_length} samples "
        f"(the longest, {_short(best[0], 40)}, has {best[1]}); nothing is left to learn from. "
        "Supply longer runs or lower min_length"
    )


def _check_parameters(
    label_set: LabelSet, rate_hz: float, min_length: int, columns: Sequence[str] | None
) -> tuple[str, ...] | None:
    if not isinstance(label_set, LabelSet):
        raise ConfigError(f"label_set must be a LabelSet; got {type(label_set).__name__}")
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, int | float):
        raise ConfigError(f"rate_hz must be a positive number of Hz; got {rate_hz!r}")
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigError(f"rate_hz must be a positive number of Hz; got {rate_hz!r}")
    if isinstance(min_length, bool) or not isinstance(min_length, int | np.integer):
        raise ConfigError(f"min_length must be an integer >= 1; got {min_length!r}")
    if min_length < 1:
        raise ConfigError(f"min_length must be an integer >= 1; got {min_length!r}")
    if columns is None:
        return None
    if isinstance(columns, str) or not all(isinstance(c, str) for c in columns):
        raise ConfigError(f"columns must be a list of column names; got {columns!r}")
    chosen = tuple(columns)
    if not chosen:
        raise ConfigError("columns must name at least one raw column; got an empty list")
    reserved = [c for c in chosen if c in RESERVED_COLUMNS]
    if reserved:
        raise ConfigError(
            f"columns must name raw feature columns only; {reserved} are reserved "
            f"({list(RESERVED_COLUMNS)})"
        )
    if len(set(chosen)) != len(chosen):
        raise ConfigError(f"columns names a column twice: {list(chosen)}")
    return chosen


# ---------------------------------------------------------------------------------------
# File reading.
# ---------------------------------------------------------------------------------------


def _read_csv(path: Path) -> tuple[pd.DataFrame, IntArray, tuple[int, ...]]:
    """Read a CSV file as text-preserving columns; returns frame, row numbers, unnamed."""
    try:
        with path.open(encoding="utf-8-sig", newline="") as handle:
            header = next(csv.reader(handle), None)
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise InputError(f"{path}: cannot read as a UTF-8 CSV file ({err})") from err
    if header is None:
        raise InputError(
            f"{path}: the file is empty; expected a header line naming at least the "
            "columns 'trajectory' and 't', then one row per sample"
        )
    if not any(header):
        raise InputError(
            f"{path}: the first line (the header) is empty; expected the column names, "
            "at least 'trajectory' and 't'"
        )
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", pd.errors.ParserWarning)
            frame = pd.read_csv(
                path,
                dtype={"trajectory": str, "label": str, "truth": str},
                keep_default_na=False,
                na_values=[""],
                skip_blank_lines=False,
                index_col=False,
                encoding="utf-8",
            )
    except pd.errors.ParserWarning as err:  # pandas would take the extra field as an index
        raise InputError(
            f"{path}: row 1 has more fields than the header's {len(header)} column names; "
            "check the delimiter and the quoting, or name every column in the header"
        ) from err
    except (OSError, ValueError, csv.Error) as err:  # ParserError, UnicodeDecodeError, ...
        raise InputError(f"{path}: cannot read as a CSV file ({str(err).strip()})") from err
    if frame.shape[1] != len(header):  # pragma: no cover - pandas and csv disagree
        raise InputError(
            f"{path}: cannot read the header consistently (csv found {len(header)} "
            f"columns, pandas {frame.shape[1]}); check the quoting of the header line"
        )
    frame.columns = pd.Index(header)
    unnamed = tuple(i + 1 for i, name in enumerate(header) if name == "")
    if unnamed:
        frame = frame.iloc[:, [i for i, name in enumerate(header) if name != ""]]
    blank = frame.isna().all(axis=1).to_numpy()
    rows = np.flatnonzero(~blank).astype(np.int64) + 1
    if blank.any():
        frame = frame.iloc[~blank]
    return frame, rows, unnamed


def _read_parquet(path: Path) -> pd.DataFrame:
    try:
        table = pyarrow.parquet.read_table(path)
        table.validate(full=True)  # e.g. invalid UTF-8 in a damaged string column
    except (OSError, ValueError, pyarrow.ArrowException) as err:
        raise InputError(f"{path}: cannot read as a Parquet file ({err})") from err
    try:
        frame: pd.DataFrame = table.to_pandas()
    except Exception as err:  # damaged pandas metadata in the schema fails in many ways
        raise InputError(
            f"{path}: cannot read as a Parquet file: its pandas metadata is damaged "
            f"({type(err).__name__}: {err})"
        ) from err
    return frame


def _parse_file(path: Path, **options: Any) -> _Parsed:
    suffix = path.suffix.lower()
    if suffix == ".csv":
        frame, rows, unnamed = _read_csv(path)
        return _parse(frame, source=str(path), rows=rows, unnamed=unnamed, **options)
    frame = _read_parquet(path)
    if frame.shape[1] == 0 and len(frame) == 0:
        raise InputError(f"{path}: the file is empty (no columns, no rows)")
    return _parse(frame, source=str(path), **options)


def _suffix(path: Path) -> str:
    return repr(path.suffix) if path.suffix else "(no suffix)"


def _log_files(path: Path) -> list[Path]:
    if path.is_dir():
        files = sorted(
            p
            for p in path.iterdir()
            if p.is_file() and p.suffix.lower() in _SUFFIXES and not p.name.startswith(".")
        )
        if not files:
            raise InputError(
                f"{path}: the folder holds no .csv or .parquet files; expected a log file "
                "or a folder of them"
            )
        return files
    if not path.exists():
        raise InputError(
            f"{path}: no such file or folder; expected a .csv or .parquet log file, or a "
            "folder of them"
        )
    if path.suffix.lower() not in _SUFFIXES:
        raise InputError(
            f"{path}: unsupported file type {_suffix(path)}; expected a "
            ".csv or .parquet log file, or a folder of them"
        )
    return [path]


def _merge(parsed: list[_Parsed]) -> tuple[tuple[Trajectory, ...], tuple[str, ...]]:
    """Concatenate the runs of several files, aligning their raw columns to the first's."""
    first = parsed[0]
    columns = first.columns
    runs: list[Trajectory] = list(first.runs)
    seen = {run.id: first.source for run in first.runs}
    for part in parsed[1:]:
        if set(part.columns) != set(columns):
            lacking = [c for c in columns if c not in part.columns]
            extra = [c for c in part.columns if c not in columns]
            raise InputError(
                f"{part.source}: raw columns differ from those of {first.source}: lacking "
                f"{lacking}, extra {extra}; every file of a folder needs the same raw "
                "columns (or pass columns=[...] to choose common ones)"
            )
        permutation = [part.columns.index(c) for c in columns]
        for run in part.runs:
            if run.id in seen:
                raise InputError(
                    f"{part.source}: trajectory {_short(run.id, 40)} also appears in "
                    f"{seen[run.id]}; a run id must be unique across the files of a folder"
                )
            seen[run.id] = part.source
            if permutation != list(range(len(columns))):
                run = Trajectory(run.id, run.t, run.raw[:, permutation], run.labels, run.truth)
            runs.append(run)
    return tuple(runs), columns


# ---------------------------------------------------------------------------------------
# Public functions.
# ---------------------------------------------------------------------------------------


def trajectories_from_frame(
    frame: pd.DataFrame,
    *,
    source: str = "<frame>",
    label_set: LabelSet = NAVIGATION_LABELS,
    rate_hz: float = 5.0,
    min_length: int = 10,
    columns: Sequence[str] | None = None,
) -> Trajectories:
    """Validate an in-memory long-format table and cut it into runs.

    Parameters
    ----------
    frame : pandas.DataFrame
        One row per sample: ``trajectory``, ``t``, raw feature columns, optional
        ``label`` and ``truth`` (design §2). Not modified.
    source : str
        What to call the table in messages (a file name, a bag, ``"<frame>"``).
    label_set : LabelSet
        The labels ``label`` and ``truth`` may hold (empty or missing = ``nomark``).
    rate_hz : float
        The steady sampling rate; irregular runs are resampled onto it.
    min_length : int
        Runs with fewer samples (after resampling) are skipped with a DataWarning.
    columns : sequence of str, optional
        Raw columns to keep; default every numeric column other than ``trajectory``,
        ``t``, ``label`` and ``truth``. Either way they keep the table's order.

    Returns
    -------
    Trajectories
        Runs in order of first appearance, ids as str, at ``rate_hz``.

    Raises
    ------
    InputError
        A table breaking the input contract (see ``docs/input-format.md``).
    ConfigError
        A bad parameter value.

    Warns
    -----
    DataWarning
        For skipped short runs, resampled irregular runs and ignored non-numeric columns.
    """
    chosen = _check_parameters(label_set, rate_hz, min_length, columns)
    if not isinstance(frame, pd.DataFrame):
        raise InputError(f"{source}: expected a pandas DataFrame; got {type(frame).__name__}")
    parsed = _parse(
        frame,
        source=source,
        label_set=label_set,
        rate_hz=float(rate_hz),
        min_length=int(min_length),
        columns=chosen,
    )
    if not parsed.runs:
        raise _all_skipped(source, [parsed], min_length)
    _warn(parsed, rate_hz, min_length, stacklevel=3)
    return Trajectories(parsed.runs, parsed.columns, label_set, float(rate_hz))


def load_logs(
    path: str | os.PathLike[str],
    *,
    label_set: LabelSet = NAVIGATION_LABELS,
    rate_hz: float = 5.0,
    min_length: int = 10,
    columns: Sequence[str] | None = None,
) -> Trajectories:
    """Read and validate logs from a CSV file, a Parquet file, or a folder of them.

    Parameters
    ----------
    path : path-like
        A ``.csv`` or ``.parquet`` file, or a folder: then every ``*.csv`` and
        ``*.parquet`` file directly inside it (not in subfolders, hidden files
        excluded), in order of name. A run id must not appear in two files, and every
        file must have the same raw columns (their order follows the first file).
    label_set, rate_hz, min_length, columns
        As in :func:`trajectories_from_frame`.

    Returns
    -------
    Trajectories

    Raises
    ------
    InputError
        A missing, unreadable or corrupt file, or a table breaking the input contract.
    ConfigError
        A bad parameter value.

    Warns
    -----
    DataWarning
        As in :func:`trajectories_from_frame`, one set per file.
    """
    chosen = _check_parameters(label_set, rate_hz, min_length, columns)
    root = Path(path)
    options: dict[str, Any] = {
        "label_set": label_set,
        "rate_hz": float(rate_hz),
        "min_length": int(min_length),
        "columns": chosen,
    }
    parsed = [_parse_file(file, **options) for file in _log_files(root)]
    runs, raw_columns = _merge(parsed)
    if not runs:
        raise _all_skipped(str(root), parsed, min_length)
    for part in parsed:
        _warn(part, rate_hz, min_length, stacklevel=3)
    return Trajectories(runs, raw_columns, label_set, float(rate_hz))


def write_logs(trajectories: Trajectories, path: str | os.PathLike[str]) -> None:
    """Write runs as a long-format log, CSV or Parquet by the suffix of ``path``.

    The file is written to a temporary name and renamed, so a failed write leaves any
    previous file untouched. Loading it back with the same ``label_set`` and
    ``rate_hz`` gives identical arrays (floats are written exactly).

    Parameters
    ----------
    trajectories : Trajectories
    path : path-like
        Ends in ``.csv`` or ``.parquet``.

    Raises
    ------
    ConfigError
        Another suffix.
    """
    target = Path(path)
    suffix = target.suffix.lower()
    if suffix not in _SUFFIXES:
        raise ConfigError(
            f"{target}: cannot write logs as {_suffix(target)}; use a .csv or .parquet file name"
        )
    frame = trajectories.to_frame()
    with atomic_path(target) as tmp:
        if suffix == ".csv":
            frame.to_csv(tmp, index=False)
        else:
            frame.to_parquet(tmp, index=False, engine="pyarrow")
