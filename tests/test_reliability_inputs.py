"""Unusual but legal inputs, and damaged ones, from the loaders to an explained run.

Loaders: columns mixing ints, floats, numeric strings and garbage; the extremes of the
float range; a one-sample run; bags with damaged bytes (fuzzed). Learning: no labels,
labels all ``nomark``, one label only, a label set with no start or end label, fewer
windows than map cells, identical feature vectors, huge raw values, runs shorter than
the window. Each either gives a valid model (finite, stochastic, explaining every
window) or a project error that says what to do.
"""

from __future__ import annotations

import re
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from introspect.errors import ConvergenceWarning, DataWarning, InputError
from introspect.features import FeatureField, FeatureSpec
from introspect.labels import NOMARK, LabelSet
from introspect.logs import load_logs, trajectories_from_frame, write_logs
from introspect.model import BehaviourModel
from introspect.modelfile import load_model, save_model
from introspect.rosbag import read_bag, write_bag
from introspect.simulate import simulate
from introspect.trajectories import Trajectories, Trajectory


@pytest.fixture(scope="module")
def runs() -> Trajectories:
    return simulate(n_runs=4, seed=4, n_jobs=1)


def _fit(runs: Trajectories, **options: Any) -> BehaviourModel:
    settings = {"map_dim": 8, "max_iter": 20, "random_state": 0, **options}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)  # short fits; not what is tested
        return BehaviourModel(**settings).fit(runs)


def _relabel(runs: Trajectories, labels: Any, label_set: LabelSet | None = None) -> Trajectories:
    out = [Trajectory(r.id, r.t, r.raw, labels(r), r.truth) for r in runs]
    return Trajectories(tuple(out), runs.columns, label_set or runs.label_set, runs.rate_hz)


def _assert_valid(model: BehaviourModel, runs: Trajectories) -> None:
    """Finite, stochastic parameters, and an explanation of every window of every run."""
    for array in (model.params_.transmat, model.params_.emissionprob):
        assert np.all(np.isfinite(array))
        np.testing.assert_allclose(array.sum(axis=1), 1.0, atol=1e-9)
    c = model.features_.spec_.window
    explained = model.explain(runs)
    assert [len(e) for e in explained] == [len(r) - c + 1 for r in runs if len(r) >= c]
    for e in explained:
        assert np.all(np.isfinite(e.filtered_probability))
        assert np.all((e.smoothed_probability > 0) & (e.smoothed_probability <= 1 + 1e-12))
        assert np.isfinite(e.log_likelihood)


def _real_labels(model: BehaviourModel) -> set[str]:
    space = model.state_space_
    return {space.label_set.all[a] for a in space.ab[1:-1]}


# ------------------------------------------------------------------ labels


def test_no_labels_and_labels_all_nomark_give_the_same_model(
    runs: Trajectories, tmp_path: Path
) -> None:
    frame = runs.to_frame().drop(columns=["label", "truth"])
    frame.to_csv(tmp_path / "none.csv", index=False)
    frame.assign(label="").to_csv(tmp_path / "empty.csv", index=False)
    frame.assign(label=NOMARK).to_csv(tmp_path / "nomark.csv", index=False)
    models = []
    for name in ("none", "empty", "nomark"):
        runs_read = load_logs(tmp_path / f"{name}.csv")
        with pytest.warns(DataWarning, match="no training window carries an observer label"):
            models.append(_fit(runs_read))
    for other in models[1:]:
        assert other.state_space_.names == models[0].state_space_.names
        assert other.params_.equals(models[0].params_)
    model = models[0]
    assert _real_labels(model) == {NOMARK}
    _assert_valid(model, runs)
    assert {label for e in model.explain(runs) for label in e.labels} == {NOMARK}


def test_one_label_only(runs: Trajectories) -> None:
    model = _fit(_relabel(runs, lambda r: np.full(len(r), "progress")))
    assert _real_labels(model) == {"progress"}
    _assert_valid(model, runs)
    assert {label for e in model.explain(runs) for label in e.labels} == {"progress"}


def test_a_label_set_without_start_or_end_labels(runs: Trajectories, tmp_path: Path) -> None:
    tasks = LabelSet(names=("move", "turn"))
    turning = _relabel(
        runs,
        lambda r: np.where(np.abs(r.raw[:, runs.column("omega")]) > 0.3, "turn", "move"),
        tasks,
    )
    model = _fit(turning)
    initial = model.state_space_.transmat
    n = initial.shape[0]
    # s_start leads to every real state alike, and every real state to s_end alike
    np.testing.assert_allclose(initial[0, 1:-1], 1.0 / (n - 2))
    np.testing.assert_allclose(initial[1:-1, -1], 1.0 / (n - 1))
    _assert_valid(model, turning)
    loaded = load_model(save_model(model, tmp_path / "model"))
    assert loaded.label_set_ == tasks
    for a, b in zip(model.explain(turning), loaded.explain(turning), strict=True):
        np.testing.assert_array_equal(a.labels, b.labels)


# ------------------------------------------------------------------ tiny and flat data


@pytest.mark.parametrize("n_samples", [10, 11, 16, 25])
def test_fewer_windows_than_map_cells(runs: Trajectories, n_samples: int) -> None:
    first = runs[0]
    tiny = Trajectories(
        (Trajectory("tiny", first.t[:n_samples], first.raw[:n_samples], first.labels[:n_samples]),),
        runs.columns,
        runs.label_set,
    )
    model = _fit(tiny)
    n_windows = n_samples - 9
    assert n_windows < 8 * 8
    assert 1 <= model.map_.n_evidence <= n_windows
    # every evidence item is the nearest characteristic vector of some window
    counts = np.bincount(model.evidence_items(model.ladders(tiny)), minlength=model.map_.n_evidence)
    assert np.all(counts >= 1)
    _assert_valid(model, tiny)


def test_identical_feature_vectors_give_one_evidence_item(runs: Trajectories) -> None:
    flat = Trajectories(
        tuple(Trajectory(r.id, r.t, np.ones_like(r.raw), r.labels) for r in runs),
        runs.columns,
        runs.label_set,
    )
    model = _fit(flat)
    ladders = model.ladders(flat)
    assert np.all(np.isfinite(ladders.vectors))
    assert model.map_.n_evidence == 1
    assert np.all(model.evidence_items(ladders) == 0)
    _assert_valid(model, flat)


def test_runs_shorter_than_the_window(runs: Trajectories) -> None:
    first = runs[0]
    one = Trajectory("one-sample", first.t[:1], first.raw[:1], first.labels[:1])
    nine = Trajectory("nine", first.t[:9], first.raw[:9], first.labels[:9])
    short = Trajectories((one, nine), runs.columns, runs.label_set)
    with pytest.raises(InputError, match="no run is at least 10 samples long"):
        BehaviourModel(map_dim=8).fit(short)
    # among longer runs, the short ones are left out of the explanation
    model = _fit(runs)
    mixed = Trajectories((one, *runs.runs[:2], nine), runs.columns, runs.label_set)
    assert [e.id for e in model.explain(mixed)] == list(runs.ids[:2])


def test_a_one_sample_run_loads_with_min_length_1(tmp_path: Path) -> None:
    (tmp_path / "one.csv").write_text("trajectory,t,x\nsolo,3.5,1.25\n")
    logs = load_logs(tmp_path / "one.csv", min_length=1)
    assert len(logs[0]) == 1
    assert logs[0].duration == 0.0
    np.testing.assert_array_equal(logs[0].raw, [[1.25]])
    with pytest.raises(InputError, match=r"shorter than min_length = 10 .*'solo', has 1"):
        load_logs(tmp_path / "one.csv")


# ------------------------------------------------------------------ huge values


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_the_extremes_of_the_float_range_load_exactly(tmp_path: Path, suffix: str) -> None:
    extremes = [1.7976931348623157e308, -1.7976931348623157e308, 5e-324, -2.2250738585072014e-308]
    values = np.array(extremes * 3)
    frame = pd.DataFrame({"trajectory": "r", "t": np.arange(12) / 5, "x": values, "y": -values})
    logs = trajectories_from_frame(frame, min_length=1)
    write_logs(logs, tmp_path / f"log{suffix}")
    back = load_logs(tmp_path / f"log{suffix}", min_length=1)
    np.testing.assert_array_equal(back[0].raw, np.column_stack([values, -values]))


HOMOGENEOUS = FeatureSpec(
    (
        FeatureField("speed", "norm_mean", ("vx", "vy")),
        FeatureField("speed_sd", "norm_std", ("vx", "vy")),
        FeatureField("path", "sum", ("dist",)),
        FeatureField("near", "min", ("laser_min",)),
        FeatureField("front", "mean", ("laser_front",)),
    ),
    10,
)
"""Fields that scale with the raw values, so z-scores do not change when they do."""


def test_huge_raw_values_learn_the_model_of_ordinary_ones(runs: Trajectories) -> None:
    scaled = Trajectories(
        tuple(Trajectory(r.id, r.t, r.raw * 1e150, r.labels) for r in runs),
        runs.columns,
        runs.label_set,
    )
    plain = _fit(runs, feature_spec=HOMOGENEOUS)
    huge = _fit(scaled, feature_spec=HOMOGENEOUS)
    np.testing.assert_allclose(
        huge.ladders(scaled).vectors, plain.ladders(runs).vectors, rtol=0, atol=1e-9
    )
    assert huge.map_.n_evidence == plain.map_.n_evidence
    _assert_valid(huge, scaled)


# ------------------------------------------------------------------ mixed types

valid_cells = (
    st.integers(-(2**60), 2**60)
    | st.floats(-1e300, 1e300, allow_nan=False)
    | st.floats(-1e300, 1e300, allow_nan=False).map(repr)
    | st.integers(-(10**12), 10**12).map(str)
    | st.integers(-1000, 1000).map(np.int64)
    | st.floats(-1e6, 1e6, allow_nan=False).map(np.float64)
)
invalid_cells = st.sampled_from(
    [None, "", "abc", float("nan"), float("inf"), "-inf", "NaN", 10**400, "1,5", "0x1g", " "]
)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    cells=st.lists(valid_cells, min_size=12, max_size=12),
    bad=st.lists(st.tuples(st.integers(0, 11), invalid_cells), max_size=2),
)
def test_a_column_mixing_types_loads_exactly_or_names_its_first_bad_cell(
    cells: list[Any], bad: list[tuple[int, Any]]
) -> None:
    cells = list(cells)
    for row, value in bad:
        cells[row] = value
    frame = pd.DataFrame(
        {"trajectory": "r", "t": np.arange(12) / 5, "x": pd.Series(cells, dtype=object)}
    )
    first_bad = min((row for row, _ in bad), default=None)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "log.csv"
        frame.to_csv(path, index=False)
        for load, text in (
            (lambda: trajectories_from_frame(frame, min_length=1), False),
            (lambda: load_logs(path, min_length=1), True),
        ):
            if first_bad is not None:
                with pytest.raises(InputError) as info:
                    load()
                message = str(info.value)
                assert re.search(rf"\brow {first_bad + 1}\b", message), message
                assert "column 'x'" in message
                continue
            logs = load()
            raw = logs[0].raw[:, 0]
            # a CSV holds the text pandas wrote for each cell
            expected = [float(str(c)) if text else float(c) for c in cells]
            np.testing.assert_array_equal(raw, expected)


# ------------------------------------------------------------------ damaged bags


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bags")
    n = 60
    t = np.arange(n) * 0.1
    arrays = {
        "t": t,
        "pose": np.column_stack([0.3 * t, 0.1 * np.sin(t), 0.05 * t]),
        "velocity": np.column_stack([np.full(n, 0.3), 0.1 * np.cos(t), np.full(n, 0.05)]),
        "ranges": np.full((n, 31), 3.0),
        "angles": np.linspace(-1.5, 1.5, 31),
        "max_range": 5.0,
        "labels": np.where(t == 1.0, "starting", NOMARK),
    }
    return {
        "ros1": write_bag(root / "run.bag", **arrays),
        "mcap": write_bag(root / "mcap", storage="mcap", **arrays),
        "sqlite3": write_bag(root / "sqlite", storage="sqlite3", **arrays),
    }


def _data_file(bag: Path) -> Path:
    if bag.is_file():
        return bag
    return next(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))


class _Bags:
    """The module's bags, shown briefly in Hypothesis's reports."""

    def __init__(self, paths: dict[str, Path]) -> None:
        self.paths = paths

    def __repr__(self) -> str:
        return "<bags>"


@pytest.fixture(scope="module")
def bag_set(bags: dict[str, Path]) -> _Bags:
    return _Bags(bags)


@settings(
    max_examples=90,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(
    kind=st.sampled_from(["ros1", "mcap", "sqlite3"]),
    target=st.sampled_from(["data", "data", "data", "metadata"]),
    cut=st.none() | st.floats(0, 1, exclude_max=True),
    flips=st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(0, 255)), max_size=6),
)
def test_damaged_bags_load_or_raise_input_error(
    bag_set: _Bags, kind: str, target: str, cut: float | None, flips: list[tuple[float, int]]
) -> None:
    with tempfile.TemporaryDirectory() as root:
        source = bag_set.paths[kind]
        bag = Path(root) / source.name
        if source.is_dir():
            shutil.copytree(source, bag)
        else:
            shutil.copy(source, bag)
        file = bag / "metadata.yaml" if target == "metadata" and bag.is_dir() else _data_file(bag)
        data = bytearray(file.read_bytes())
        for where, byte in flips:
            data[int(where * len(data))] = byte
        if cut is not None:
            data = data[: int(cut * len(data))]
        file.write_bytes(bytes(data))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                logs = read_bag(bag)
            except InputError:
                event("refused")
                return
        event("loaded")
        assert all(issubclass(w.category, DataWarning) for w in caught), [
            f"{w.category.__name__}: {w.message}" for w in caught
        ]
        for run in logs:
            assert np.all(np.isfinite(run.raw))
            assert np.all(np.diff(run.t) > 0)


def test_features_that_overflow_are_an_input_error_naming_run_and_field() -> None:
    runs = simulate(n_runs=3, seed=4, n_jobs=1)
    huge = Trajectories(
        tuple(Trajectory(r.id, r.t, r.raw * 1e300, r.labels) for r in runs),
        runs.columns,
        runs.label_set,
    )
    first = runs[0].id
    with pytest.raises(InputError, match=rf"run '{first}': feature field '\w+' .* window 1 "):
        BehaviourModel(map_dim=8, max_iter=5, random_state=0).fit(huge)
    # large but finite features whose spread overflows are refused by field
    big = Trajectories(
        tuple(Trajectory(r.id, r.t, r.raw * 1e153, r.labels) for r in runs),
        runs.columns,
        runs.label_set,
    )
    with pytest.raises(InputError, match=r"too large"):
        BehaviourModel(map_dim=8, max_iter=5, random_state=0).fit(big)


def test_explaining_only_runs_shorter_than_the_window_gives_no_explanations() -> None:
    runs = simulate(n_runs=3, seed=4, n_jobs=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model = BehaviourModel(map_dim=8, max_iter=5, random_state=0).fit(runs)
    first = runs[0]
    short = Trajectories(
        (Trajectory("short", first.t[:5], first.raw[:5], first.labels[:5]),),
        runs.columns,
        runs.label_set,
    )
    assert model.explain(short) == []
