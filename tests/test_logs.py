"""Tests of introspect.logs: loading, validation messages, resampling, writing."""

from __future__ import annotations

import re
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from introspect.errors import ConfigError, DataWarning, InputError
from introspect.labels import NAVIGATION_LABELS, NOMARK, LabelSet
from introspect.logs import (
    hold_previous,
    interpolate_linear,
    is_regular,
    load_logs,
    place_marks,
    regular_grid,
    trajectories_from_frame,
    write_logs,
)
from introspect.trajectories import Trajectories

ALLOWED = (
    "['starting', 'progress', 'obstacle_avoidance', 'hesitation', 'search', 'finishing', "
    "'collision', 'stuck', 'nomark']"
)


def exact(message: str) -> str:
    """A pattern matching exactly ``message``."""
    return "^" + re.escape(message) + "$"


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def frame(
    ids: tuple[str | int, ...] = ("a", "b"),
    n: int = 12,
    rate: float = 5.0,
    columns: tuple[str, ...] = ("z", "a", "m"),
) -> pd.DataFrame:
    """A regular long-format log: run r, sample i has column j = 100 r + 10 j + i / 8."""
    parts = []
    for r, run in enumerate(ids):
        part = pd.DataFrame(
            {c: 100.0 * r + 10.0 * j + np.arange(n) / 8 for j, c in enumerate(columns)}
        )
        part.insert(0, "t", np.arange(n) / rate)
        part.insert(0, "trajectory", run)
        part["label"] = ""
        part.loc[0, "label"] = "starting"
        part.loc[n - 1, "label"] = "finishing"
        parts.append(part)
    return pd.concat(parts, ignore_index=True)


def assert_same(a: Trajectories, b: Trajectories) -> None:
    """Identical runs, bit for bit."""
    assert a.ids == b.ids
    assert a.columns == b.columns
    assert a.rate_hz == b.rate_hz
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.t, y.t, strict=True)
        np.testing.assert_array_equal(x.raw, y.raw, strict=True)
        assert x.labels.tolist() == y.labels.tolist()
        if x.truth is None:
            assert y.truth is None
        else:
            assert y.truth is not None
            assert x.truth.tolist() == y.truth.tolist()


# ---------------------------------------------------------------------------------------
# Loading valid logs
# ---------------------------------------------------------------------------------------


def test_csv_values_ids_and_column_order(tmp_path: Path) -> None:
    source = frame()
    path = tmp_path / "log.csv"
    source.to_csv(path, index=False)
    logs = load_logs(path)
    assert logs.ids == ("a", "b")
    assert logs.columns == ("z", "a", "m")  # file order, not sorted
    assert logs.rate_hz == 5.0
    assert logs.label_set == NAVIGATION_LABELS
    for run in logs:
        rows = source[source["trajectory"] == run.id]
        np.testing.assert_array_equal(run.t, rows["t"].to_numpy())
        np.testing.assert_array_equal(run.raw, rows[["z", "a", "m"]].to_numpy())
        assert run.labels[0] == "starting"
        assert run.labels[-1] == "finishing"
        assert set(run.labels[1:-1].tolist()) == {NOMARK}
        assert run.truth is None
    assert not logs.has_truth


def test_parquet_gives_the_same_as_csv(tmp_path: Path) -> None:
    source = frame()
    source.to_csv(tmp_path / "log.csv", index=False)
    source.to_parquet(tmp_path / "log.parquet", index=False)
    assert_same(load_logs(tmp_path / "log.csv"), load_logs(tmp_path / "log.parquet"))


def test_folder_reads_csv_and_parquet_sorted_by_name(tmp_path: Path) -> None:
    frame(ids=("r3",)).to_csv(tmp_path / "b.csv", index=False)
    frame(ids=("r1", "r2")).to_parquet(tmp_path / "a.parquet", index=False)
    frame(ids=("r0",)).to_csv(tmp_path / "c.CSV", index=False)
    write(tmp_path / "notes.txt", "not a log")
    write(tmp_path / ".hidden.csv", "garbage")
    (tmp_path / "sub").mkdir()
    frame(ids=("deep",)).to_csv(tmp_path / "sub" / "d.csv", index=False)
    logs = load_logs(tmp_path)
    assert logs.ids == ("r1", "r2", "r3", "r0")


def test_folder_aligns_columns_to_the_first_file(tmp_path: Path) -> None:
    frame(ids=("r1",), columns=("x", "y")).to_csv(tmp_path / "1.csv", index=False)
    frame(ids=("r2",), columns=("y", "x")).to_csv(tmp_path / "2.csv", index=False)
    logs = load_logs(tmp_path)
    assert logs.columns == ("x", "y")
    # In 2.csv, y was written as 100 r + 0 + i / 8 with r = 0 (its first run).
    np.testing.assert_array_equal(logs["r2"].raw[:, 1], np.arange(12) / 8)
    np.testing.assert_array_equal(logs["r2"].raw[:, 0], 10.0 + np.arange(12) / 8)


def test_rows_of_a_run_may_be_interleaved(tmp_path: Path) -> None:
    source = frame(ids=("a", "b"), n=10)
    interleaved = source.iloc[np.argsort(np.tile(np.arange(10), 2), kind="stable")]
    path = tmp_path / "log.csv"
    interleaved.to_csv(path, index=False)
    logs = load_logs(path)
    assert logs.ids == ("a", "b")
    assert_same(logs, trajectories_from_frame(source))


def test_empty_and_missing_labels_are_nomark(tmp_path: Path) -> None:
    rows = "".join(f"r,{i / 5},{i},{'progress' if i == 2 else ''}\n" for i in range(10))
    logs = load_logs(write(tmp_path / "log.csv", "trajectory,t,x,label\n" + rows))
    expected = [NOMARK] * 10
    expected[2] = "progress"
    assert logs["r"].labels.tolist() == expected

    df = pd.DataFrame({"trajectory": 1, "t": np.arange(10) / 5, "x": 0.0})
    df["label"] = [None, np.nan, "", "nomark", "search", None, None, None, None, None]
    assert (
        trajectories_from_frame(df)["1"].labels.tolist() == [NOMARK] * 4 + ["search"] + [NOMARK] * 5
    )
    assert set(trajectories_from_frame(df.drop(columns="label"))["1"].labels) == {NOMARK}


def test_nomark_is_never_truncated_to_the_width_of_short_labels(tmp_path: Path) -> None:
    rows = "".join(f"r,{i / 5},{i},\n" for i in range(10))  # the label column is all empty
    logs = load_logs(write(tmp_path / "log.csv", "trajectory,t,x,label\n" + rows))
    assert logs["r"].labels.tolist() == [NOMARK] * 10
    short = LabelSet(names=("up", "dn"))
    df = pd.DataFrame({"trajectory": "r", "t": np.arange(10) / 5, "x": 0.0, "label": ""})
    df.loc[3, "label"] = "up"
    assert (
        trajectories_from_frame(df, label_set=short)["r"].labels.tolist()
        == [NOMARK] * 3 + ["up"] + [NOMARK] * 6
    )
    marks, _ = place_marks(np.array([0.0, 0.3]), np.array(["up", "dn"]), np.array([0, 0.2, 0.4]), 5)
    assert marks.tolist() == ["up", NOMARK, "dn"]


def test_truth_is_optional_and_validated_like_labels(tmp_path: Path) -> None:
    df = frame(ids=("a",), n=10)
    df["truth"] = ["progress"] * 5 + [""] * 5
    logs = trajectories_from_frame(df)
    assert logs.has_truth
    truth = logs["a"].truth
    assert truth is not None
    assert truth.tolist() == ["progress"] * 5 + [NOMARK] * 5
    assert not trajectories_from_frame(df.drop(columns="truth")).has_truth


def test_ids_int_or_str_are_stored_as_str(tmp_path: Path) -> None:
    text = "trajectory,t,x\n" + "".join(
        f"{r},{i / 5},{i}\n" for r in ("7", "07") for i in range(10)
    )
    assert load_logs(write(tmp_path / "ids.csv", text)).ids == ("7", "07")
    ints = frame(ids=(3, 12))
    ints.to_parquet(tmp_path / "ids.parquet", index=False)
    assert load_logs(tmp_path / "ids.parquet").ids == ("3", "12")
    floats = ints.astype({"trajectory": float})  # a pandas upcast of int ids
    assert trajectories_from_frame(floats).ids == ("3", "12")
    assert trajectories_from_frame(ints).ids == ("3", "12")


def test_columns_keeps_a_subset_in_file_order(tmp_path: Path) -> None:
    logs = trajectories_from_frame(frame(), columns=["m", "z"])
    assert logs.columns == ("z", "m")
    np.testing.assert_array_equal(logs["a"].raw[:, 1], 20.0 + np.arange(12) / 8)


def test_text_columns_are_ignored_with_a_warning() -> None:
    df = frame(ids=("a",))
    df.insert(3, "robot", "r2d2")
    message = (
        "<frame>: ignored column(s) ['robot'] holding no numbers; they are not raw "
        "features. Pass columns=[...] to choose the raw columns explicitly"
    )
    with pytest.warns(DataWarning, match=exact(message)):
        logs = trajectories_from_frame(df)
    assert logs.columns == ("z", "a", "m")
    assert trajectories_from_frame(df, columns=["z"]).columns == ("z",)  # no warning


def test_a_saved_index_column_is_ignored_with_a_warning(tmp_path: Path) -> None:
    path = tmp_path / "log.csv"
    frame(ids=("a",)).to_csv(path)  # index=True: an unnamed first column
    message = (
        f"{path}: ignored unnamed column(s) at position(s) [1] (an index saved with the "
        "data? write it with index=False); they are not raw features. Pass columns=[...] "
        "to choose the raw columns explicitly"
    )
    with pytest.warns(DataWarning, match=exact(message)):
        logs = load_logs(path)
    assert logs.columns == ("z", "a", "m")


# ---------------------------------------------------------------------------------------
# Errors, one per rule, with the exact message
# ---------------------------------------------------------------------------------------

HEADER = "trajectory,t,x,label\n"
GOOD = "".join(f"r,{i / 5},{i},\n" for i in range(10))


def test_missing_path(tmp_path: Path) -> None:
    path = tmp_path / "nope.csv"
    message = (
        f"{path}: no such file or folder; expected a .csv or .parquet log file, or a folder of them"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path)


def test_unsupported_suffix(tmp_path: Path) -> None:
    path = write(tmp_path / "log.txt", HEADER + GOOD)
    message = (
        f"{path}: unsupported file type '.txt'; expected a .csv or .parquet log file, or a "
        "folder of them"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path)


def test_no_suffix(tmp_path: Path) -> None:
    path = write(tmp_path / "log", HEADER + GOOD)
    message = (
        f"{path}: unsupported file type (no suffix); expected a .csv or .parquet log file, "
        "or a folder of them"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path)


def test_folder_without_logs(tmp_path: Path) -> None:
    write(tmp_path / "notes.txt", "")
    message = (
        f"{tmp_path}: the folder holds no .csv or .parquet files; expected a log file or a "
        "folder of them"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(tmp_path)


def test_empty_file(tmp_path: Path) -> None:
    path = write(tmp_path / "log.csv", "")
    message = (
        f"{path}: the file is empty; expected a header line naming at least the columns "
        "'trajectory' and 't', then one row per sample"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path)


def test_header_without_rows(tmp_path: Path) -> None:
    path = write(tmp_path / "log.csv", HEADER)
    message = (
        f"{path}: no data rows (columns found: ['trajectory', 't', 'x', 'label']); "
        "expected one row per sample"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path)


def test_empty_parquet(tmp_path: Path) -> None:
    path = tmp_path / "log.parquet"
    frame().iloc[:0].to_parquet(path, index=False)
    message = (
        f"{path}: no data rows (columns found: ['trajectory', 't', 'z', 'a', 'm', 'label']); "
        "expected one row per sample"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path)


def test_parquet_without_columns(tmp_path: Path) -> None:
    path = tmp_path / "log.parquet"
    pd.DataFrame().to_parquet(path)
    with pytest.raises(InputError, match=exact(f"{path}: the file is empty (no columns, no rows)")):
        load_logs(path)


def test_empty_header_line(tmp_path: Path) -> None:
    path = write(tmp_path / "log.csv", "\n" + HEADER + GOOD)
    message = (
        f"{path}: the first line (the header) is empty; expected the column names, at least "
        "'trajectory' and 't'"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path)


@pytest.mark.parametrize(
    ("header", "missing", "hint"),
    [
        ("t,x,label", "'trajectory'", ""),
        ("trajectory,time,x,label", "'t'", ""),
        ("Trajectory,T,x,label", "'trajectory', 't'", ""),
    ],
)
def test_missing_required_columns(tmp_path: Path, header: str, missing: str, hint: str) -> None:
    path = write(tmp_path / "log.csv", header + "\n" + "1,2,3,\n" * 10)
    found = header.split(",")
    if header.startswith("Trajectory"):
        hint = (
            " (found 'Trajectory': names are case- and space-sensitive; found 'T': names are "
            "case- and space-sensitive)"
        )
    message = (
        f"{path}: missing required column(s) {missing}; found columns {found}{hint}. A log "
        "needs a 'trajectory' column (run id) and a 't' column (time in seconds)"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path)


def test_semicolon_separated_file_gets_a_hint(tmp_path: Path) -> None:
    path = write(tmp_path / "log.csv", "trajectory;t;x\nr;0;1\n")
    message = (
        f"{path}: missing required column(s) 'trajectory', 't'; found columns "
        "['trajectory;t;x'] (the file seems not to be comma-separated). A log needs a "
        "'trajectory' column (run id) and a 't' column (time in seconds)"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path)


def test_required_columns_in_the_index() -> None:
    df = frame().set_index(["trajectory", "t"])
    message = (
        "<frame>: missing required column(s) 'trajectory', 't'; found columns ['z', 'a', "
        "'m', 'label'] ('trajectory' is the table's index: call reset_index() first; 't' "
        "is the table's index: call reset_index() first). A log needs a 'trajectory' column "
        "(run id) and a 't' column (time in seconds)"
    )
    with pytest.raises(InputError, match=exact(message)):
        trajectories_from_frame(df)


def test_duplicated_column_names(tmp_path: Path) -> None:
    path = write(tmp_path / "log.csv", "trajectory,t,x,x\n" + "r,0,1,2\n")
    message = f"{path}: duplicated column name(s) ['x']; each column must appear once"
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path)


def test_no_raw_columns(tmp_path: Path) -> None:
    path = write(tmp_path / "log.csv", "trajectory,t,label,name\nr,0,,bob\nr,0.2,,bob\n")
    message = (
        f"{path}: no raw feature columns: found columns ['trajectory', 't', 'label', 'name'] "
        "(reserved: ['trajectory', 't', 'label', 'truth']; non-numeric: ['name']). Add "
        "numeric feature columns to the log"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path)


def test_columns_not_in_the_file(tmp_path: Path) -> None:
    path = write(tmp_path / "log.csv", HEADER + GOOD)
    message = (
        f"{path}: columns= names column(s) ['y'] that the log does not have; found columns "
        "['trajectory', 't', 'x', 'label']"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path, columns=["x", "y"])


def test_missing_run_id(tmp_path: Path) -> None:
    path = write(tmp_path / "log.csv", HEADER + GOOD + ",2.0,3,\n")
    message = (
        f"{path}: row 11, column 'trajectory': missing run id; every row needs the id of the "
        "trajectory (run) it belongs to"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path)


@pytest.mark.parametrize(
    ("cell", "problem"),
    [
        ("abc", "non-numeric value 'abc'"),
        ("", "missing value (empty or NaN)"),
        ("NaN", "NaN value 'NaN'"),
        ("inf", "infinite value inf"),
        ("-Infinity", "infinite value -inf"),
    ],
)
def test_bad_raw_value(tmp_path: Path, cell: str, problem: str) -> None:
    rows = GOOD.splitlines(keepends=True)
    rows[6] = f"r,1.2,{cell},\n"
    path = write(tmp_path / "log.csv", HEADER + "".join(rows))
    message = (
        f"{path}: trajectory 'r', row 7, column 'x': {problem}; raw feature values must be "
        "finite numbers"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path)


def test_bad_raw_value_in_a_numeric_frame() -> None:
    df = frame(ids=("a", "b"))
    df.loc[15, "m"] = np.inf
    df.loc[20, "a"] = np.nan
    message = (
        "<frame>: trajectory 'b', row 16, column 'm': infinite value inf; raw feature values "
        "must be finite numbers"
    )
    with pytest.raises(InputError, match=exact(message)):
        trajectories_from_frame(df)


def test_rows_of_a_frame_count_by_position_not_index() -> None:
    df = frame(ids=("a",)).set_axis(np.arange(100, 112)[::-1])
    df.loc[df.index[4], "a"] = np.nan
    message = (
        "<frame>: trajectory 'a', row 5, column 'a': missing value (empty or NaN); raw "
        "feature values must be finite numbers"
    )
    with pytest.raises(InputError, match=exact(message)):
        trajectories_from_frame(df)


def test_huge_cells_and_names_are_cut_in_messages(tmp_path: Path) -> None:
    text = "trajectory,t," + "w" * 500 + "\n" + "r,0," + "9x" * 500 + "\nr,0.2,1\n"
    path = write(tmp_path / "log.csv", text)
    column = "'" + "w" * 40 + "'…"
    value = "'" + "9x" * 30 + "'…"
    message = (
        f"{path}: trajectory 'r', row 1, column {column}: non-numeric value {value}; raw "
        "feature values must be finite numbers"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path, min_length=1)


@pytest.mark.parametrize(
    ("cell", "problem"),
    [("soon", "non-numeric value 'soon'"), ("", "missing value (empty or NaN)")],
)
def test_bad_time(tmp_path: Path, cell: str, problem: str) -> None:
    rows = GOOD.splitlines(keepends=True)
    rows[3] = f"r,{cell},3,\n"
    path = write(tmp_path / "log.csv", HEADER + "".join(rows))
    message = (
        f"{path}: trajectory 'r', row 4, column 't': {problem}; expected a finite time in seconds"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path)


def test_duplicated_time(tmp_path: Path) -> None:
    rows = GOOD.splitlines(keepends=True)
    rows[5] = "r,0.8,5,\n"
    path = write(tmp_path / "log.csv", HEADER + "".join(rows))
    message = (
        f"{path}: trajectory 'r', row 6, column 't': duplicated time 0.8 (also at row 5); t "
        "must be strictly increasing within a trajectory (a run's rows may be interleaved "
        "with other runs' rows, but must come in time order)"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path)


def test_decreasing_time_names_the_original_rows_of_interleaved_runs(tmp_path: Path) -> None:
    text = HEADER + "a,0,0,\nb,0,0,\na,0.2,0,\nb,0.2,0,\nb,0.4,0,\na,0.1,0,\n"
    path = write(tmp_path / "log.csv", text)
    message = (
        f"{path}: trajectory 'a', row 6, column 't': time 0.1 is before the previous sample's "
        "time 0.2 (row 3); t must be strictly increasing within a trajectory (a run's rows "
        "may be interleaved with other runs' rows, but must come in time order)"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path, min_length=1)


def test_blank_lines_are_skipped_but_counted(tmp_path: Path) -> None:
    path = write(tmp_path / "log.csv", HEADER + "r,0,1,\n\nr,0.2,x,\n")
    message = (
        f"{path}: trajectory 'r', row 3, column 'x': non-numeric value 'x'; raw feature "
        "values must be finite numbers"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path, min_length=1)


def test_unknown_labels(tmp_path: Path) -> None:
    rows = GOOD.splitlines(keepends=True)
    rows[2] = "r,0.4,2,dancing\n"
    rows[4] = "r,0.8,4,Progress\n"
    rows[7] = "r,1.4,7,dancing\n"
    path = write(tmp_path / "log.csv", HEADER + "".join(rows))
    message = (
        f"{path}: column 'label' has value(s) outside the label set: ['dancing', 'Progress'] "
        f"(first at row 3, trajectory 'r'); allowed: {ALLOWED}, or empty for 'nomark'. Fix "
        "the log, or declare these labels in the [labels] table of the config"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path)


def test_unknown_truth_and_another_label_set() -> None:
    labels = LabelSet(names=("grasp", "lift"))
    df = pd.DataFrame({"trajectory": "g", "t": np.arange(10) / 5, "x": 1.0})
    df["label"] = ["grasp"] + [""] * 9
    assert trajectories_from_frame(df, label_set=labels)["g"].labels[0] == "grasp"
    df["truth"] = ["grasp"] * 5 + ["drop"] * 5
    message = (
        "<frame>: column 'truth' has value(s) outside the label set: ['drop'] (first at row "
        "6, trajectory 'g'); allowed: ['grasp', 'lift', 'nomark'], or empty for 'nomark'. "
        "Fix the log, or declare these labels in the [labels] table of the config"
    )
    with pytest.raises(InputError, match=exact(message)):
        trajectories_from_frame(df, label_set=labels)


def test_garbage_parquet(tmp_path: Path) -> None:
    path = tmp_path / "log.parquet"
    path.write_bytes(b"PAR1 this is not a parquet file PAR1")
    with pytest.raises(
        InputError, match="^" + re.escape(f"{path}: cannot read as a Parquet file (")
    ):
        load_logs(path)


def test_parquet_with_damaged_pandas_metadata(tmp_path: Path) -> None:
    # Found by the damaged-file property: a flipped byte in the schema's pandas metadata.
    table = pa.Table.from_pandas(frame(), preserve_index=False)
    meta = dict(table.schema.metadata)
    meta[b"pandas"] = meta[b"pandas"].replace(b'"float64"', b'"float?t"')
    path = tmp_path / "log.parquet"
    pq.write_table(table.replace_schema_metadata(meta), path)
    message = (
        f"{path}: cannot read as a Parquet file: its pandas metadata is damaged (TypeError: "
        "data type 'float?t' not understood)"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path)


def test_parquet_with_invalid_utf8(tmp_path: Path) -> None:
    # Found by the damaged-file property: pyarrow reads it lazily, then fails later.
    bad = pa.array([b"\xffstarting"] * 12, type=pa.binary()).view(pa.string())
    table = pa.table(
        {"trajectory": ["a"] * 12, "t": np.arange(12) / 5, "x": [1.0] * 12, "label": bad}
    )
    path = tmp_path / "log.parquet"
    pq.write_table(table, path)
    with pytest.raises(
        InputError, match="^" + re.escape(f"{path}: cannot read as a Parquet file (")
    ):
        load_logs(path)


def test_binary_file_named_csv(tmp_path: Path) -> None:
    path = tmp_path / "log.csv"
    path.write_bytes(bytes(range(256)) * 4)
    message = (
        f"{path}: cannot read as a UTF-8 CSV file ('utf-8' codec can't decode byte 0x80 in "
        "position 128: invalid start byte)"
    )
    with pytest.raises(InputError, match=exact(message)) as info:
        load_logs(path)
    assert isinstance(info.value.__cause__, UnicodeDecodeError)


def test_row_with_too_many_fields(tmp_path: Path) -> None:
    path = write(tmp_path / "log.csv", HEADER + GOOD + "r,3,4,,5\n")
    message = (
        f"{path}: cannot read as a CSV file (Error tokenizing data. C error: Expected 4 fields "
        "in line 12, saw 5)"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path)


def test_first_row_with_too_many_fields(tmp_path: Path) -> None:
    path = write(tmp_path / "log.csv", "trajectory,t,x\nr,0,1,2\n")
    message = (
        f"{path}: row 1 has more fields than the header's 3 column names; check the "
        "delimiter and the quoting, or name every column in the header"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path)


def test_run_id_in_two_files(tmp_path: Path) -> None:
    frame(ids=("a", "b")).to_csv(tmp_path / "1.csv", index=False)
    frame(ids=("c", "b")).to_parquet(tmp_path / "2.parquet", index=False)
    message = (
        f"{tmp_path / '2.parquet'}: trajectory 'b' also appears in {tmp_path / '1.csv'}; a "
        "run id must be unique across the files of a folder"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(tmp_path)


def test_files_of_a_folder_with_different_columns(tmp_path: Path) -> None:
    frame(ids=("a",), columns=("x", "y")).to_csv(tmp_path / "1.csv", index=False)
    frame(ids=("b",), columns=("x", "w")).to_csv(tmp_path / "2.csv", index=False)
    message = (
        f"{tmp_path / '2.csv'}: raw columns differ from those of {tmp_path / '1.csv'}: "
        "lacking ['y'], extra ['w']; every file of a folder needs the same raw columns (or "
        "pass columns=[...] to choose common ones)"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(tmp_path)
    assert load_logs(tmp_path, columns=["x"]).ids == ("a", "b")


def test_not_a_frame() -> None:
    with pytest.raises(InputError, match=exact("<frame>: expected a pandas DataFrame; got dict")):
        trajectories_from_frame({"trajectory": [1]})  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"rate_hz": 0.0}, "rate_hz must be a positive number of Hz; got 0.0"),
        ({"rate_hz": float("nan")}, "rate_hz must be a positive number of Hz; got nan"),
        ({"min_length": 0}, "min_length must be an integer >= 1; got 0"),
        ({"min_length": 2.5}, "min_length must be an integer >= 1; got 2.5"),
        ({"columns": "x"}, "columns must be a list of column names; got 'x'"),
        ({"columns": []}, "columns must name at least one raw column; got an empty list"),
        (
            {"columns": ["x", "t"]},
            "columns must name raw feature columns only; ['t'] are reserved "
            "(['trajectory', 't', 'label', 'truth'])",
        ),
        ({"columns": ["x", "x"]}, "columns names a column twice: ['x', 'x']"),
    ],
)
def test_bad_parameters(options: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=exact(message)):
        trajectories_from_frame(frame(), **options)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------
# Short runs
# ---------------------------------------------------------------------------------------


def test_short_runs_are_skipped_with_a_warning(tmp_path: Path) -> None:
    long_run, short = frame(ids=("long",), n=12), frame(ids=("s1", "s2"), n=4)
    path = tmp_path / "log.csv"
    pd.concat([short.iloc[:4], long_run, short.iloc[4:6]]).to_csv(path, index=False)
    message = (
        f"{path}: skipped 2 trajectories shorter than min_length = 10 samples: 's1' "
        "(4 samples), 's2' (2 samples)"
    )
    with pytest.warns(DataWarning, match=exact(message)):
        logs = load_logs(path)
    assert logs.ids == ("long",)


def test_every_run_too_short(tmp_path: Path) -> None:
    path = tmp_path / "log.csv"
    frame(ids=("a", "b"), n=4).to_csv(path, index=False)
    message = (
        f"{path}: every trajectory is shorter than min_length = 5 samples (the longest, 'a', "
        "has 4); nothing is left to learn from. Supply longer runs or lower min_length"
    )
    with pytest.raises(InputError, match=exact(message)):
        load_logs(path, min_length=5)


# ---------------------------------------------------------------------------------------
# Resampling
# ---------------------------------------------------------------------------------------


def irregular() -> pd.DataFrame:
    return pd.DataFrame(
        {
            "trajectory": "r",
            "t": [0.0, 0.25, 0.45, 0.7, 1.0],
            "x": [0.0, 1.0, 2.0, 3.0, 4.0],
            "y": [10.0, 0.0, 10.0, 0.0, 10.0],
            "label": ["starting", "", "progress", "", "finishing"],
            "truth": ["starting", "starting", "progress", "progress", "finishing"],
        }
    )


def test_irregular_run_is_resampled_by_hand() -> None:
    message = (
        "<frame>: resampled 1 trajectory with irregular sampling onto a regular 5 Hz grid: "
        "'r' (mean rate 4 Hz, largest step 0.3 s, 5 → 6 samples). Raw columns are linearly "
        "interpolated, each label mark moves to the next grid sample, truth is held from "
        "the previous sample; if the log's steady rate is another, pass it as rate_hz"
    )
    with pytest.warns(DataWarning, match=exact(message)):
        run = trajectories_from_frame(irregular(), min_length=3)["r"]
    np.testing.assert_allclose(run.t, [0.0, 0.2, 0.4, 0.6, 0.8, 1.0], rtol=0, atol=1e-15)
    # x between (0.25, 1) and (0.45, 2) at 0.4: 1 + 0.15 / 0.2 = 1.75, and so on.
    x = [0.0, 0.2 / 0.25, 1.0 + 0.15 / 0.2, 2.0 + 0.15 / 0.25, 3.0 + 0.1 / 0.3, 4.0]
    y = [10.0, 10.0 - 10.0 * 0.2 / 0.25, 7.5, 10.0 - 10.0 * 0.15 / 0.25, 10.0 / 3, 10.0]
    np.testing.assert_allclose(run.raw, np.column_stack([x, y]), rtol=1e-12, atol=1e-12)
    # The mark at 0.45 s lands on the next grid sample, 0.6 s; no mark is smeared.
    assert run.labels.tolist() == [
        "starting",
        NOMARK,
        NOMARK,
        "progress",
        NOMARK,
        "finishing",
    ]
    assert run.truth is not None
    # Truth is held: at 0.4 s the latest sample is the one at 0.25 s.
    assert run.truth.tolist() == [
        "starting",
        "starting",
        "starting",
        "progress",
        "progress",
        "finishing",
    ]


def test_marks_sharing_a_grid_sample_keep_the_latest() -> None:
    df = pd.DataFrame(
        {
            "trajectory": "r",
            "t": [0.0, 0.05, 0.1, 0.15, 0.3, 0.45, 1.05],
            "x": np.arange(7.0),
            "label": ["", "search", "hesitation", "", "", "", "stuck"],
        }
    )
    message = (
        "<frame>: resampled 1 trajectory with irregular sampling onto a regular 5 Hz grid: "
        "'r' (mean rate 5.714 Hz, largest step 0.6 s, 7 → 6 samples, 1 mark merged). Raw "
        "columns are linearly interpolated, each label mark moves to the next grid sample, "
        "truth is held from the previous sample; if the log's steady rate is another, pass "
        "it as rate_hz"
    )
    with pytest.warns(DataWarning, match=exact(message)):
        run = trajectories_from_frame(df, min_length=3)["r"]
    # 0.05 s and 0.1 s both go to 0.2 s (the later, hesitation, is kept); 1.05 s is past
    # the last grid sample (1.0 s) and lands on it.
    assert run.labels.tolist() == [NOMARK, "hesitation", NOMARK, NOMARK, NOMARK, "stuck"]


def test_a_slow_mean_rate_is_resampled_even_with_small_steps() -> None:
    df = pd.DataFrame({"trajectory": "r", "t": np.arange(20) * 0.21, "x": np.arange(20.0)})
    with pytest.warns(DataWarning, match=re.escape("'r' (mean rate 4.762 Hz, largest step")):
        run = trajectories_from_frame(df)["r"]
    assert len(run) == 20  # 19 * 0.21 s = 3.99 s: grid 0, 0.2, ..., 3.8
    np.testing.assert_allclose(run.raw[:, 0], np.arange(20) * 0.2 / 0.21, rtol=1e-12)


def test_a_regular_log_with_jitter_is_kept_bit_exact(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    n = 50
    t = np.arange(n) / 5 + rng.uniform(-0.009, 0.009, n)  # steps within 0.2 ± 0.018
    df = pd.DataFrame(
        {"trajectory": "r", "t": t, "x": rng.normal(size=n), "label": ["progress"] * n}
    )
    path = tmp_path / "log.csv"
    df.to_csv(path, index=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        run = load_logs(path)["r"]
    np.testing.assert_array_equal(run.t, t, strict=True)
    np.testing.assert_array_equal(run.raw[:, 0], df["x"].to_numpy(), strict=True)
    assert run.labels.tolist() == ["progress"] * n


def test_downsampling_picks_the_samples_on_the_grid() -> None:
    n = 41
    df = pd.DataFrame({"trajectory": "r", "t": np.arange(n) / 10, "x": np.sin(np.arange(n))})
    assert_same(trajectories_from_frame(df, rate_hz=10.0), trajectories_from_frame(df, rate_hz=10))
    with pytest.warns(DataWarning, match=re.escape("'r' (mean rate 10 Hz, largest step 0.1 s")):
        run = trajectories_from_frame(df)["r"]
    np.testing.assert_array_equal(run.t, np.arange(21) / 5)
    np.testing.assert_array_equal(run.raw[:, 0], df["x"].to_numpy()[::2])


def test_kernels_agree_with_numpy_interp() -> None:
    rng = np.random.default_rng(7)
    t = np.cumsum(rng.uniform(0.05, 0.5, 60))
    values = rng.normal(size=(60, 3))
    grid = regular_grid(float(t[0]), float(t[-1]), 5.0)
    assert grid[-1] <= t[-1] < grid[-1] + 0.2
    out = interpolate_linear(t, values, grid)
    for j in range(3):
        np.testing.assert_allclose(out[:, j], np.interp(grid, t, values[:, j]), rtol=1e-12)
    assert not is_regular(t, 5.0)
    assert is_regular(np.arange(10) / 5, 5.0)
    assert is_regular(np.array([1.0]), 5.0)


def test_place_marks_and_hold_previous_by_brute_force() -> None:
    rng = np.random.default_rng(11)
    t = np.cumsum(rng.uniform(0.01, 0.6, 80))
    names = np.array([NOMARK] * 6 + ["progress", "search"])
    labels = names[rng.integers(0, names.size, 80)]
    grid = regular_grid(float(t[0]), float(t[-1]), 5.0)
    marks, merged = place_marks(t, labels, grid, 5.0)
    held = hold_previous(t, labels, grid, 5.0)
    expected = [NOMARK] * grid.size
    placed = 0
    for time, label in zip(t, labels, strict=True):
        if label != NOMARK:
            after = [k for k, g in enumerate(grid) if g >= time - 1e-9]
            expected[after[0] if after else grid.size - 1] = label  # later marks overwrite
            placed += 1
    assert marks.tolist() == expected
    assert merged == placed - sum(m != NOMARK for m in expected)
    assert held.tolist() == [labels[t <= g + 1e-9][-1] for g in grid]


# ---------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_write_then_load_is_identical(tmp_path: Path, suffix: str) -> None:
    df = frame(ids=("a", "007", "3"))
    df["truth"] = "progress"
    df.loc[4, "truth"] = ""
    df.loc[5, "m"] = 1 / 3
    original = trajectories_from_frame(df)
    path = tmp_path / f"out{suffix}"
    write_logs(original, path)
    assert_same(load_logs(path), original)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary file left


def test_write_refuses_other_suffixes(tmp_path: Path) -> None:
    path = tmp_path / "out.json"
    message = f"{path}: cannot write logs as '.json'; use a .csv or .parquet file name"
    with pytest.raises(ConfigError, match=exact(message)):
        write_logs(trajectories_from_frame(frame()), path)
    assert not path.exists()


def test_write_then_load_a_resampled_log_is_stable(tmp_path: Path) -> None:
    with pytest.warns(DataWarning):
        resampled = trajectories_from_frame(irregular(), min_length=3)
    write_logs(resampled, tmp_path / "out.csv")
    assert_same(load_logs(tmp_path / "out.csv", min_length=3), resampled)  # no new warning


# ---------------------------------------------------------------------------------------
# Properties
# ---------------------------------------------------------------------------------------

LABELS = [*NAVIGATION_LABELS.all, ""]
names = st.text(
    alphabet=st.characters(codec="utf-8", exclude_categories=("Cs", "Cc")), min_size=1, max_size=8
)


@st.composite
def valid_frames(draw: st.DrawFn) -> pd.DataFrame:
    """A valid log: 1-3 runs of 3-15 regular samples, 1-3 raw columns, optional truth."""
    ids = draw(
        st.lists(names | st.integers(-5, 10**6).map(str), min_size=1, max_size=3, unique=True)
    )
    columns = draw(
        st.lists(
            names.filter(lambda c: c not in ("trajectory", "t", "label", "truth")),
            min_size=1,
            max_size=3,
            unique=True,
        )
    )
    with_truth = draw(st.booleans())
    parts = []
    for run in ids:
        n = draw(st.integers(3, 15))
        t0 = draw(st.floats(-1e4, 1e4, allow_nan=False))
        values = {
            c: draw(
                st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=n, max_size=n)
            )
            for c in columns
        }
        part = pd.DataFrame(values, columns=columns, dtype=np.float64)
        part.insert(0, "t", t0 + np.arange(n) / 5)
        part.insert(0, "trajectory", run)
        part["label"] = draw(st.lists(st.sampled_from(LABELS), min_size=n, max_size=n))
        if with_truth:
            part["truth"] = draw(st.lists(st.sampled_from(LABELS), min_size=n, max_size=n))
        parts.append(part)
    return pd.concat(parts, ignore_index=True)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(df=valid_frames())
def test_any_valid_frame_round_trips(df: pd.DataFrame) -> None:
    logs = trajectories_from_frame(df, min_length=3)
    assert logs.columns == tuple(
        c for c in df.columns if c not in ("trajectory", "t", "label", "truth")
    )
    for run in logs:
        rows = df[df["trajectory"] == run.id]
        np.testing.assert_array_equal(run.raw, rows[list(logs.columns)].to_numpy())
        np.testing.assert_array_equal(run.t, rows["t"].to_numpy())
        assert run.labels.tolist() == [x or NOMARK for x in rows["label"]]
    with tempfile.TemporaryDirectory() as folder:
        for suffix in (".csv", ".parquet"):
            path = Path(folder) / f"log{suffix}"
            write_logs(logs, path)
            assert_same(load_logs(path, min_length=3), logs)


@st.composite
def corrupted_frames(draw: st.DrawFn) -> tuple[pd.DataFrame, int, str]:
    """A valid log (as text cells, like a CSV) with one cell made invalid; its row, column."""
    df = draw(valid_frames()).astype(object)
    row = draw(st.integers(0, len(df) - 1))
    column = draw(st.sampled_from(list(df.columns)))
    if column == "trajectory":
        bad: Any = draw(st.sampled_from(["", None, np.nan]))
    elif column == "t":
        same_run = np.flatnonzero((df["trajectory"] == df.loc[row, "trajectory"]).to_numpy())
        other = draw(st.sampled_from([int(i) for i in same_run if i != row]))
        bad = draw(st.sampled_from(["", "soon", np.nan, np.inf, df.loc[other, "t"]]))
    elif column in ("label", "truth"):
        bad = draw(st.sampled_from(["dancing", "Progress", " progress", 3]))
    else:
        bad = draw(st.sampled_from(["", "abc", "NaN", "inf", None, np.nan, -np.inf, "1,5"]))
    df.loc[row, column] = bad
    return df, row, column


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=corrupted_frames())
def test_one_corrupted_cell_is_an_input_error_naming_it(
    case: tuple[pd.DataFrame, int, str],
) -> None:
    df, row, column = case
    with pytest.raises(InputError) as from_frame:
        trajectories_from_frame(df, min_length=3)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "log.csv"
        df.to_csv(path, index=False)
        with pytest.raises(InputError) as from_csv:
            load_logs(path, min_length=3)
    for info in (from_frame, from_csv):
        text = str(info.value)
        assert re.search(rf"\brow {row + 1}\b", text), text
        assert f"column {column!r}" in text, text


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    df=valid_frames(),
    suffix=st.sampled_from([".csv", ".parquet"]),
    edits=st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(0, 255)), max_size=4),
)
def test_damaged_files_load_or_raise_input_error(
    df: pd.DataFrame, suffix: str, edits: list[tuple[float, int]]
) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"log{suffix}"
        write_logs(trajectories_from_frame(df, min_length=3), path)
        data = bytearray(path.read_bytes())
        for where, byte in edits:
            data[int(where * len(data))] = byte
        path.write_bytes(bytes(data))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                logs = load_logs(path, min_length=3)
            except InputError:
                return
        assert all(issubclass(w.category, DataWarning) for w in caught), [
            str(w.message) for w in caught
        ]
        assert isinstance(logs, Trajectories)
