"""Windows, aggregations, normalisation and sequence-vector labels against brute force."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from introspect.errors import ConfigError, InputError, NotFittedError
from introspect.features import (
    FeatureExtractor,
    FeatureField,
    FeatureSpec,
    _label_indices,
    navigation_spec,
    shared_windows,
    window_features,
    window_labels,
)
from introspect.labels import LabelSet
from introspect.levels import level_codes, level_edges
from introspect.trajectories import Trajectories, Trajectory

LABELS = LabelSet(("a", "b"), start=("a",), end=("b",))


def make_runs(lengths: list[int], seed: int = 0, columns: int = 3) -> Trajectories:
    rng = np.random.default_rng(seed)
    runs = []
    for i, n in enumerate(lengths):
        labels = rng.choice(["a", "b", "nomark", "nomark", "nomark"], size=n)
        runs.append(
            Trajectory(f"r{i}", np.arange(n) * 0.2, rng.normal(size=(n, columns)), labels, labels)
        )
    return Trajectories(tuple(runs), tuple(f"c{j}" for j in range(columns)), LABELS)


def brute_window_label(labels: list[int], start: int, c: int, nomark: int) -> int:
    for p in range(start + c - 1, start - 1, -1):
        if labels[p] != nomark:
            return labels[p]
    return nomark


@given(
    st.lists(st.integers(0, 2), min_size=1, max_size=40),
    st.integers(1, 12),
)
def test_window_labels_match_brute_force(labels: list[int], c: int) -> None:
    got = window_labels(np.array(labels, dtype=np.int64), c, nomark=2)
    expected = [brute_window_label(labels, i, c, 2) for i in range(len(labels) - c + 1)]
    assert got.tolist() == expected


def test_aggregations_against_loops() -> None:
    rng = np.random.default_rng(3)
    n, c = 25, 5
    raw = np.column_stack([rng.normal(size=n), rng.normal(size=n), rng.uniform(-np.pi, np.pi, n)])
    spec = FeatureSpec(
        (
            FeatureField("m", "mean", ("x",)),
            FeatureField("s", "std", ("x",)),
            FeatureField("nd", "net_decrease", ("y",)),
            FeatureField("ang", "angle_change", ("h",)),
            FeatureField("disp", "displacement", ("x", "y")),
            FeatureField("path", "path_length", ("x", "y")),
            FeatureField("str", "straightness", ("x", "y")),
            FeatureField("speed", "norm_mean", ("x", "y")),
        ),
        window=c,
    )
    got = window_features(raw, [0, 1, 2], spec)
    assert got.shape == (n - c + 1, 8)
    for i in range(n - c + 1):
        x, y, h = raw[i : i + c, 0], raw[i : i + c, 1], raw[i : i + c, 2]
        turn = sum(np.angle(np.exp(1j * (h[k + 1] - h[k]))) for k in range(c - 1))
        disp = np.hypot(x[-1] - x[0], y[-1] - y[0])
        path = sum(np.hypot(x[k + 1] - x[k], y[k + 1] - y[k]) for k in range(c - 1))
        expected = [
            x.mean(),
            x.std(),
            y[0] - y[-1],
            turn,
            disp,
            path,
            disp / path,
            np.mean(np.hypot(x, y)),
        ]
        np.testing.assert_allclose(got[i], expected, rtol=1e-12, atol=1e-12)


def test_angle_change_does_not_count_a_wrap_as_a_turn() -> None:
    h = np.array([3.1, -3.1, -3.05])  # crosses +π → -π: a small left turn, not -6.2 rad
    spec = FeatureSpec((FeatureField("a", "angle_change", ("h",)),), window=3)
    got = window_features(h[:, None], [0], spec)[0, 0]
    assert got == pytest.approx((2 * np.pi - 6.2) + 0.05, abs=1e-9)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.integers(1, 30), min_size=1, max_size=6), st.integers(1, 8))
def test_windows_never_cross_trajectories(lengths: list[int], c: int) -> None:
    runs = make_runs(lengths)
    spec = FeatureSpec((FeatureField("m", "mean", ("c0",)), FeatureField("x", "max", ("c1",))), c)
    if all(n < c for n in lengths):
        with pytest.raises(InputError, match="no run is at least"):
            FeatureExtractor(spec).fit(runs)
        return
    ladders = FeatureExtractor(spec).fit(runs).transform(runs)
    kept = [n for n in lengths if n >= c]
    assert ladders.lengths.tolist() == [n - c + 1 for n in kept]
    # Each run's raw windows, computed alone, reappear in its slice of the ladders.
    extractor = FeatureExtractor(spec).fit(runs)
    for i, run_id in enumerate(ladders.ids):
        alone = window_features(runs[run_id].raw, [0, 1], spec)
        np.testing.assert_allclose(
            ladders.vectors[ladders.run_slice(i)], extractor.normalise(alone), atol=1e-12
        )
        np.testing.assert_array_equal(ladders.times[ladders.run_slice(i)], runs[run_id].t[c - 1 :])


def test_normalisation_is_zscore_then_unit_length() -> None:
    runs = make_runs([40, 30], seed=1)
    spec = FeatureSpec(
        (
            FeatureField("m", "mean", ("c0",)),
            FeatureField("s", "std", ("c1",)),
            FeatureField("x", "max", ("c2",)),
        ),
        window=4,
    )
    ext = FeatureExtractor(spec).fit(runs)
    raw = np.concatenate([window_features(r.raw, [0, 1, 2], spec) for r in runs])
    np.testing.assert_allclose(ext.mean_, raw.mean(axis=0))
    np.testing.assert_allclose(ext.scale_, raw.std(axis=0))
    z = (raw - raw.mean(axis=0)) / raw.std(axis=0)
    expected = z / np.linalg.norm(z, axis=1, keepdims=True)
    np.testing.assert_allclose(ext.transform(runs).vectors, expected, atol=1e-12)


def test_zero_variance_fields_give_finite_unit_vectors() -> None:
    runs = Trajectories(
        (Trajectory("r", np.arange(20.0), np.ones((20, 2)), np.array(["nomark"] * 20)),),
        ("c0", "c1"),
        LABELS,
    )
    spec = FeatureSpec((FeatureField("m", "mean", ("c0",)), FeatureField("s", "sum", ("c1",))), 5)
    vectors = FeatureExtractor(spec).fit(runs).transform(runs).vectors
    assert np.all(np.isfinite(vectors))
    np.testing.assert_allclose(np.linalg.norm(vectors, axis=1), 1.0)


def test_sequence_vector_labels_and_truth() -> None:
    labels = np.array(["nomark", "a", "nomark", "nomark", "nomark", "b", "nomark"])
    truth = np.array(["a", "a", "a", "b", "b", "b", "b"])
    run = Trajectory("r", np.arange(7.0), np.arange(14.0).reshape(7, 2), labels, truth)
    runs = Trajectories((run,), ("c0", "c1"), LABELS)
    spec = FeatureSpec((FeatureField("m", "mean", ("c0",)),), window=3)
    ladders = FeatureExtractor(spec).fit(runs).transform(runs)
    # windows end at samples 2..6; last labelled sample within [i, i+2]
    assert [LABELS.all[i] for i in ladders.labels] == ["a", "a", "nomark", "b", "b"]
    assert ladders.truth is not None
    assert [LABELS.all[i] for i in ladders.truth] == ["a", "b", "b", "b", "b"]


def test_label_indices_look_up_each_name_and_give_unknown_names_minus_one() -> None:
    values = np.array(["b", "nomark", "a", "zz", "b", "a", ""])
    lookup = {name: i for i, name in enumerate(LABELS.all)}
    expected = [lookup.get(v, -1) for v in values]
    np.testing.assert_array_equal(_label_indices(values, LABELS), expected)
    assert _label_indices(np.array([], dtype=np.str_), LABELS).shape == (0,)


def _ladders_equal(a, b) -> None:  # type: ignore[no-untyped-def]
    np.testing.assert_array_equal(a.vectors, b.vectors)
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.truth, b.truth)
    assert a.ids == b.ids


def test_shared_windows_compute_each_run_once_and_change_nothing(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from introspect import features

    runs = make_runs([30, 25, 40, 12])
    train, test = runs.subset([0, 1, 2]), runs.subset([2, 3])  # run 2 in both
    spec = FeatureSpec(
        (FeatureField("m", "mean", ("c0",)), FeatureField("s", "std", ("c1",))), window=4
    )
    plain_model = FeatureExtractor(spec).fit(train)
    plain = plain_model.transform(train), plain_model.transform(test)
    calls: list[str] = []
    compute = features.window_features

    def counted(raw, index, spec):  # type: ignore[no-untyped-def]
        calls.append("x")
        return compute(raw, index, spec)

    lookups: list[str] = []
    label_indices = features._label_indices

    def counted_lookup(values, label_set):  # type: ignore[no-untyped-def]
        lookups.append("x")
        return label_indices(values, label_set)

    monkeypatch.setattr(features, "window_features", counted)
    monkeypatch.setattr(features, "_label_indices", counted_lookup)
    with shared_windows():
        for _ in range(3):  # as three models of a sweep would
            model = FeatureExtractor(spec).fit(train)
            _ladders_equal(model.transform(train), plain[0])
            _ladders_equal(model.transform(test), plain[1])
        assert len(calls) == 4  # each of the four runs once
        assert len(lookups) == 8  # each run's labels and truth once
        other = FeatureSpec((FeatureField("m", "mean", ("c2",)),), window=4)
        FeatureExtractor(other).fit(train)
        assert len(calls) == 7  # another spec is other features
        wider = FeatureSpec((FeatureField("m", "mean", ("c0",)),), window=6)
        wide = FeatureExtractor(wider).fit(train)
        _ladders_equal(wide.transform(test), FeatureExtractor(wider).fit(train).transform(test))
        assert len(lookups) == 12  # another window is other window labels
    FeatureExtractor(spec).fit(train)
    assert len(calls) == 14  # the cache ended with the block (11 inside it)
    assert features._shared.get() is None


def test_shared_windows_share_statistics_ladders_and_field_levels() -> None:
    """Within the block, models fitted on the same runs share what they compute alike.

    The same values as outside it (compared with a computation outside), read-only, and
    made once: the second model gets the first one's very objects.
    """
    runs = make_runs([130, 125, 140, 60])
    train, test = runs.subset([0, 1, 2]), runs.subset([2, 3])
    spec = FeatureSpec(
        (FeatureField("m", "mean", ("c0",)), FeatureField("s", "std", ("c1",))), window=4
    )
    plain = FeatureExtractor(spec).fit(train)
    plain_train, plain_test = plain.transform(train), plain.transform(test)
    plain_edges = level_edges(plain_train.zscores, 4)
    plain_codes = level_codes(plain_train.zscores, plain_edges)
    assert plain_train.zscores.shape[0] > 256  # codes of many rows (the monitor's few: not shared)
    with shared_windows():
        a, b = FeatureExtractor(spec).fit(train), FeatureExtractor(spec).fit(train)
        assert a.mean_ is b.mean_
        assert a.scale_ is b.scale_
        np.testing.assert_array_equal(a.mean_, plain.mean_)
        np.testing.assert_array_equal(a.scale_, plain.scale_)
        ladders = a.transform(train)
        assert b.transform(train) is ladders
        _ladders_equal(ladders, plain_train)
        _ladders_equal(b.transform(test), plain_test)
        assert not ladders.vectors.flags.writeable
        assert not ladders.zscores.flags.writeable
        assert not a.mean_.flags.writeable
        edges = level_edges(ladders.zscores, 4)
        assert level_edges(ladders.zscores, 4) is edges
        assert level_edges(ladders.zscores, 3).shape == (2, 2)  # other levels, other edges
        np.testing.assert_array_equal(edges, plain_edges)
        codes = level_codes(ladders.zscores, edges)
        assert level_codes(ladders.zscores, edges.copy()) is codes  # equal edges
        assert not codes.flags.writeable
        np.testing.assert_array_equal(codes, plain_codes)
        shifted = edges + 0.1
        np.testing.assert_array_equal(
            level_codes(ladders.zscores, shifted), level_codes(plain_train.zscores, shifted)
        )
        other = FeatureExtractor(spec).fit(test)  # other runs: other statistics
        assert other.mean_ is not a.mean_
        assert other.transform(train) is not ladders
    assert FeatureExtractor(spec).fit(train).transform(train) is not ladders


def test_spec_errors() -> None:
    with pytest.raises(ConfigError, match=r"unknown aggregation 'median'; valid names are"):
        FeatureField("f", "median", ("x",))
    with pytest.raises(ConfigError, match=r"aggregation 'displacement' takes 2 column\(s\)"):
        FeatureField("f", "displacement", ("x",))
    with pytest.raises(ConfigError, match=r"repeated: \['f'\]"):
        FeatureSpec((FeatureField("f", "mean", ("x",)), FeatureField("f", "max", ("x",))))
    runs = make_runs([20])
    spec = FeatureSpec((FeatureField("f", "mean", ("nope",)),), 3)
    with pytest.raises(InputError, match=r"reads raw columns \['nope'\]"):
        FeatureExtractor(spec).fit(runs)
    with pytest.raises(NotFittedError):
        FeatureExtractor(spec).transform(runs)


def test_spec_toml_round_trip(tmp_path) -> None:  # type: ignore[no-untyped-def]
    spec = navigation_spec()
    assert spec.window == 10
    assert "x" not in [f.columns[0] for f in spec.fields if f.agg in {"mean", "last", "first"}]
    import tomllib

    again = FeatureSpec.from_mapping(tomllib.loads(_to_toml(spec.to_mapping())))
    assert again == spec
    bad = tmp_path / "bad.toml"
    bad.write_text("window = 3\n[[field]]\nname = 'a'\nagg = 'mean'\n")
    with pytest.raises(ConfigError, match="field 1 must have exactly the keys name, agg, columns"):
        FeatureSpec.from_toml(bad)


def _to_toml(table: dict) -> str:  # type: ignore[type-arg]
    lines = [f"window = {table['window']}"]
    for f in table["field"]:
        cols = ", ".join(f'"{c}"' for c in f["columns"])
        lines += [
            "[[field]]",
            f'name = "{f["name"]}"',
            f'agg = "{f["agg"]}"',
            f"columns = [{cols}]",
        ]
    return "\n".join(lines) + "\n"
