"""Model files under attack: fuzzed JSON, fuzzed arrays, flipped and cut bytes, foreign files.

The property every fuzz test checks: :func:`load_model` either raises
:class:`ModelFileError` or returns a model whose numbers are all finite and which
explains a run without NaN (or refuses it with one of the project's errors). One small
model is fitted and saved once per module; each example mutates a copy of its files.
Also here: the files are byte-identical whenever the model is (whatever the clock), and
an ``arrays.npz`` from another save is refused.
"""

from __future__ import annotations

import copy
import hashlib
import io
import json
import shutil
import tempfile
import time
import warnings
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from introspect.errors import ConvergenceWarning, IntrospectError, ModelError, ModelFileError
from introspect.model import BehaviourModel
from introspect.modelfile import load_model, save_model
from introspect.simulate import simulate
from introspect.trajectories import Trajectories

FUZZ = settings(
    max_examples=120,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


@pytest.fixture(scope="module")
def runs() -> Trajectories:
    return simulate(n_runs=3, seed=4, n_jobs=1)


def _fit(runs: Trajectories, seed: int) -> BehaviourModel:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)  # a short fit is enough here
        return BehaviourModel(map_dim=8, max_iter=3, random_state=seed).fit(runs)


@pytest.fixture(scope="module")
def model(runs: Trajectories) -> BehaviourModel:
    return _fit(runs, 0)


@pytest.fixture(scope="module")
def pristine(model: BehaviourModel, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_model(model, tmp_path_factory.mktemp("pristine") / "model")


class _Run:
    """One run, shown briefly in Hypothesis's reports of failing examples."""

    def __init__(self, runs: Trajectories) -> None:
        self.runs = runs

    def __repr__(self) -> str:
        return f"<run {self.runs.ids[0]}>"


@pytest.fixture(scope="module")
def one_run(runs: Trajectories) -> _Run:
    return _Run(runs.subset([0]))


@contextmanager
def _copy_of(folder: Path) -> Iterator[Path]:
    with tempfile.TemporaryDirectory() as root:
        yield Path(shutil.copytree(folder, Path(root) / "model"))


def _meta(folder: Path) -> dict[str, Any]:
    meta: dict[str, Any] = json.loads((folder / "model.json").read_text())
    return meta


def _arrays(folder: Path) -> dict[str, np.ndarray]:
    with np.load(folder / "arrays.npz") as npz:
        return {k: npz[k] for k in npz.files}


def _write_pair(folder: Path, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    """Write tampered arrays and a JSON whose digest matches them (a consistent forgery)."""
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    data = buffer.getvalue()
    (folder / "arrays.npz").write_bytes(data)
    meta = {**meta, "arrays_sha256": hashlib.sha256(data).hexdigest()}
    (folder / "model.json").write_text(json.dumps(meta))


def _usable_or_refused(folder: Path, run: _Run) -> BehaviourModel | None:
    """The fuzz property: ModelFileError, or a finite model that explains without NaN."""
    try:
        model = load_model(folder)
    except ModelFileError:
        return None
    numbers = [
        model.params_.startprob,
        model.params_.transmat,
        model.params_.emissionprob,
        model.features_.mean_,
        model.features_.scale_,
        model.map_.weights,
        model.map_.characteristic_vectors,
        np.array(model.log_likelihoods_),
        np.array(list(model.map_quality_.values())),
    ]
    for array in numbers:
        assert np.all(np.isfinite(array))
    assert np.all(model.features_.scale_ > 0)
    try:
        # Feature statistics far from the data overflow the z-scores (inf, then inf/inf)
        # with numpy warnings (features.py, an open issue in docs/reliability.md); the
        # map then refuses the vectors with an InputError. The results must be finite.
        with np.errstate(over="ignore", invalid="ignore"):
            explained = model.explain(run.runs)
    except IntrospectError:
        return model
    for e in explained:
        for values in (e.filtered_probability, e.smoothed_probability):
            assert np.all(np.isfinite(values))
            assert np.all((values >= 0) & (values <= 1 + 1e-9))
        assert not np.isnan(e.log_likelihood)
        assert not np.isnan(e.log_probability)
    return model


# ------------------------------------------------------------------ JSON fuzzing


def _paths(value: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix] if prefix else []
    if isinstance(value, dict):
        for k, v in value.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out += _paths(v, (*prefix, i))
    return out


TOKENS = ("NaN", "Infinity", "-Infinity", "1e400", "-1e400", "1" + "0" * 400)
"""Raw JSON numbers Python reads as NaN, ±inf or a huge int; a value marks where one goes."""

leaves = (
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=8)
    | st.sampled_from([0, -1, 1, 2, 10**30, 1e308, -1e-308, "", "nomark", [], {}])
    | st.sampled_from([f"__token_{i}__" for i in range(len(TOKENS))])
)
json_values = st.recursive(
    leaves,
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=6,
)


def _edit(meta: dict[str, Any], path: tuple[Any, ...], op: str, value: Any) -> dict[str, Any]:
    meta = copy.deepcopy(meta)
    parent: Any = meta
    for key in path[:-1]:
        parent = parent[key]
    key = path[-1]
    if op == "replace":
        parent[key] = value
    elif op == "delete":
        del parent[key]
    elif op == "duplicate" and isinstance(parent, list):
        parent.append(copy.deepcopy(parent[key]))
    elif op == "wrap":
        parent[key] = [parent[key]]
    return meta


def _dump(meta: dict[str, Any]) -> str:
    text = json.dumps(meta)
    for i, token in enumerate(TOKENS):
        text = text.replace(f'"__token_{i}__"', token)
    return text


@FUZZ
@given(
    data=st.data(),
    op=st.sampled_from(["replace", "replace", "delete", "duplicate", "wrap"]),
    value=json_values,
)
def test_fuzzed_model_json_is_refused_or_harmless(
    pristine: Path, one_run: _Run, data: st.DataObject, op: str, value: Any
) -> None:
    meta = _meta(pristine)
    path = data.draw(st.sampled_from(_paths(meta)), label="path")
    with _copy_of(pristine) as folder:
        (folder / "model.json").write_text(_dump(_edit(meta, path, op, value)))
        _usable_or_refused(folder, one_run)


@pytest.mark.parametrize("token", TOKENS)
def test_non_finite_numbers_anywhere_in_the_json_are_refused(pristine: Path, token: str) -> None:
    meta = _meta(pristine)
    for path in (("map_quality", "quantization_error"), ("training", "log_likelihoods", 0),
                 ("hyperparameters", "rho"), ("map", "dim")):  # fmt: skip
        with _copy_of(pristine) as folder:
            marker = f"__token_{TOKENS.index(token)}__"
            (folder / "model.json").write_text(_dump(_edit(meta, path, "replace", marker)))
            with pytest.raises(ModelFileError):
                load_model(folder)


# ------------------------------------------------------------------ array fuzzing


def _mutate(a: np.ndarray, op: str, where: float, value: float) -> np.ndarray | None:
    if op == "delete":
        return None
    if op.startswith("dtype:"):
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")  # casts that lose information, on purpose
            if a.dtype.kind in "iu" and op[6:] in ("int8", "uint8"):
                wide = a.astype(np.int64)  # wrap around as C would
                wrapped = (wide + 128) % 256 - 128 if op[6:] == "int8" else wide % 256
                return wrapped.astype(op[6:])
            try:
                return a.astype(op[6:])
            except (ValueError, OverflowError, TypeError):  # e.g. text that is no number
                return a
    if op == "flatten":
        return a.ravel()
    if op == "add_axis":
        return a[None]
    if op == "drop_last":
        return a[:-1]
    if op == "empty":
        return a[:0]
    if op == "transpose":
        return a.T.copy()
    if op == "reverse":
        return a[::-1].copy()
    if op == "zeros":
        return np.zeros_like(a)
    out = np.array(a, copy=True)
    if out.size == 0:
        return out
    i = min(int(where * out.size), out.size - 1)
    flat = out.reshape(-1)
    if op == "set":
        if out.dtype.kind in "fc":
            flat[i] = value
        elif out.dtype.kind in "iu":
            info = np.iinfo(out.dtype)
            number = int(value) if np.isfinite(value) else 0 if np.isnan(value) else info.max
            flat[i] = min(max(number, int(info.min)), int(info.max))
        else:  # bool, str
            flat[i] = flat[i] if out.dtype.kind == "U" else not flat[i]
    elif op == "scale" and out.dtype.kind in "biufc":
        with np.errstate(all="ignore"):
            out = (out * value).astype(out.dtype)
    return out


ARRAY_OPS = [
    "delete", "flatten", "add_axis", "drop_last", "empty", "transpose", "reverse", "zeros",
    "set", "set", "set", "scale",
    "dtype:complex128", "dtype:float32", "dtype:int8", "dtype:uint8", "dtype:bool",
    "dtype:<U4", "dtype:float64", "dtype:int64",
]  # fmt: skip
special = st.sampled_from([np.nan, np.inf, -np.inf, -1.0, 0.0, 1.0, 2.0, 1e308, -1e-300, 1e12])


@FUZZ
@given(
    data=st.data(),
    ops=st.lists(
        st.tuples(st.sampled_from(ARRAY_OPS), st.floats(0, 1), special | st.floats(-10, 10)),
        min_size=1,
        max_size=3,
    ),
)
def test_fuzzed_arrays_with_a_matching_digest_are_refused_or_harmless(
    pristine: Path,
    one_run: _Run,
    data: st.DataObject,
    ops: list[tuple[str, float, float]],
) -> None:
    meta, arrays = _meta(pristine), _arrays(pristine)
    for op, where, value in ops:
        name = data.draw(st.sampled_from(sorted(arrays)), label="array")
        changed = _mutate(arrays[name], op, where, value)
        if changed is None:
            del arrays[name]
        else:
            arrays[name] = changed
    with _copy_of(pristine) as folder:
        _write_pair(folder, meta, arrays)
        _usable_or_refused(folder, one_run)


def test_every_kind_of_tampered_array_is_refused(pristine: Path) -> None:
    """The checks the fuzzing relies on, one by one (each would load wrongly without it)."""
    cases = [
        ("transmat", "dtype:complex128", 0.0, "dtype complex128; expected real numbers"),
        ("ab", "dtype:float64", 0.0, "array 'ab' has dtype float64; expected integers"),
        ("counts", "set", -1.0, "counts must be non-negative"),
        ("map_hits", "dtype:float64", 0.0, "array 'map_hits' has dtype float64"),
        ("emissionprob", "scale", 3.0, "rows"),
        ("transmat", "set", 1e308, r"outside \[0, 1\]"),  # before a row sum overflows
        ("feature_scale", "zeros", 0.0, "feature_scale must be positive"),
        ("feature_scale", "set", 1e-300, "at least 1e-12"),
        ("interpretation", "delete", 0.0, "missing array 'interpretation'"),
        ("map_weights", "set", np.nan, "holds NaN"),
        ("map_weights", "set", 1e308, "beyond ±1; cells are unit vectors"),
    ]
    for name, op, value, message in cases:
        meta, arrays = _meta(pristine), _arrays(pristine)
        changed = _mutate(arrays[name], op, 0.5, value)
        if changed is None:
            del arrays[name]
        else:
            arrays[name] = changed
        with _copy_of(pristine) as folder:
            _write_pair(folder, meta, arrays)
            with pytest.raises(ModelFileError, match=message):
                load_model(folder)


def test_evidence_items_out_of_range_and_bad_training_records_are_refused(pristine: Path) -> None:
    meta = _meta(pristine)
    m = len(_arrays(pristine)["map_peaks"])
    edits = {
        ("states", "ev", 1, 0): (m, "beyond the map's"),
        ("training", "empty_states"): ([99], "empty_states must list states"),
        ("training", "timings"): ([1, 2], "'training.timings' must be an object"),
        ("training", "n_iter"): (-3, "n_iter must be an integer >= 0"),
        ("hyperparameters", "map_dim"): ("30", "hyperparameter map_dim has the wrong type"),
        ("map", "dim"): (10**400, "invalid model file|corrupt evidence map|map.dim"),
    }
    for path, (value, message) in edits.items():
        with _copy_of(pristine) as folder:
            (folder / "model.json").write_text(_dump(_edit(meta, path, "replace", value)))
            with pytest.raises(ModelFileError, match=message):
                load_model(folder)


# ------------------------------------------------------------------ bytes


@FUZZ
@given(
    name=st.sampled_from(["model.json", "arrays.npz"]),
    cut=st.none() | st.floats(0, 1, exclude_max=True),
    flips=st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(0, 255)), max_size=4),
)
def test_flipped_or_cut_bytes_are_refused_or_harmless(
    pristine: Path,
    one_run: _Run,
    name: str,
    cut: float | None,
    flips: list[tuple[float, int]],
) -> None:
    original = (pristine / name).read_bytes()
    data = bytearray(original)
    for where, byte in flips:
        data[int(where * len(data))] = byte
    if cut is not None:
        data = data[: int(cut * len(data))]
    with _copy_of(pristine) as folder:
        (folder / name).write_bytes(bytes(data))
        if name == "arrays.npz" and bytes(data) != original:
            # any change to the npz breaks its digest: always refused, however harmless
            with pytest.raises(ModelFileError):
                load_model(folder)
        else:
            _usable_or_refused(folder, one_run)


# ------------------------------------------------------------------ pairs and foreign files


def test_arrays_from_another_save_are_refused(
    pristine: Path, runs: Trajectories, tmp_path: Path
) -> None:
    other = save_model(_fit(runs, 1), tmp_path / "other")
    with _copy_of(pristine) as folder:
        shutil.copy(other / "arrays.npz", folder / "arrays.npz")
        with pytest.raises(ModelFileError, match=r"arrays\.npz is not the one model\.json was"):
            load_model(folder)
    # the same arrays under the JSON they were saved with are fine
    assert load_model(other).n_iter_ == 3


def test_files_of_earlier_versions_load(pristine: Path, model: BehaviourModel) -> None:
    """No digest (written before it existed) and the stage timings they used to hold."""
    meta = _meta(pristine)
    del meta["arrays_sha256"]
    meta["training"]["timings"] = {"features": 0.5, "map": 2.0}
    with _copy_of(pristine) as folder:
        (folder / "model.json").write_text(json.dumps(meta))
        loaded = load_model(folder)
    assert loaded.timings_ == {"features": 0.5, "map": 2.0}
    np.testing.assert_array_equal(loaded.params_.emissionprob, model.params_.emissionprob)


def _pickled_npz() -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as zf, zf.open("transmat.npy", "w") as fh:
        np.lib.format.write_array(fh, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    return buffer.getvalue()


def _text_member(npz: bytes) -> bytes:
    """The model's npz with ``transmat.npy`` replaced by a text member ``transmat``."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(npz)) as source, zipfile.ZipFile(buffer, "w") as zf:
        for info in source.infolist():
            if info.filename != "transmat.npy":
                zf.writestr(info, source.read(info))
        zf.writestr("transmat", "not an array")
    return buffer.getvalue()


@pytest.mark.parametrize(
    ("json_text", "npz", "message"),
    [
        (None, None, "no model.json; is this an introspect model"),
        ("[1, 2, 3]", None, "not an introspect model file"),
        ('{"format": "some-other-tool", "schema_version": 1}', None, "not an introspect model"),
        ("\x00\x01binary", None, "not valid JSON"),
        ("[" * 100_000, None, "not valid JSON"),
        ("ours", _pickled_npz(), "unreadable or truncated"),
        ("ours", b"text-member", r"invalid model file \(AttributeError"),
        ("ours", b"", "unreadable or truncated"),
        ("ours-no-digest", b"PK\x05\x06" + b"\x00" * 18, "evidence map: missing entries"),
    ],
)
def test_foreign_files_are_refused(
    pristine: Path, json_text: str | None, npz: bytes | None, message: str
) -> None:
    with _copy_of(pristine) as folder:
        meta = _meta(folder)
        if json_text is None:
            (folder / "model.json").unlink()
        elif json_text.startswith("ours"):
            if json_text == "ours-no-digest":
                del meta["arrays_sha256"]
            else:
                meta["arrays_sha256"] = hashlib.sha256(npz or b"").hexdigest()
            (folder / "model.json").write_text(json.dumps(meta))
        else:
            (folder / "model.json").write_text(json_text)
        if npz == b"text-member":
            npz = _text_member((folder / "arrays.npz").read_bytes())
            meta["arrays_sha256"] = hashlib.sha256(npz).hexdigest()
            (folder / "model.json").write_text(json.dumps(meta))
        if npz is not None:
            (folder / "arrays.npz").write_bytes(npz)
        with pytest.raises(ModelFileError, match=message):
            load_model(folder)
    with pytest.raises(ModelFileError, match="not a model folder"):
        load_model(pristine / "model.json")


# ------------------------------------------------------------------ bytes of a save


def test_the_same_model_gives_the_same_bytes_whatever_the_clock(
    model: BehaviourModel, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    first = save_model(model, tmp_path / "now")
    later = time.time() + 86_400 * 400
    monkeypatch.setattr(time, "time", lambda: later)
    monkeypatch.setattr(time, "time_ns", lambda: int(later * 1e9))
    second = save_model(model, tmp_path / "next-year")
    again = save_model(load_model(first), tmp_path / "reloaded")
    for name in ("model.json", "arrays.npz"):
        assert (second / name).read_bytes() == (first / name).read_bytes(), name
        assert (again / name).read_bytes() == (first / name).read_bytes(), name
    with zipfile.ZipFile(first / "arrays.npz") as zf:
        assert {info.date_time for info in zf.infolist()} == {(1980, 1, 1, 0, 0, 0)}
    assert "timings" not in _meta(first)["training"]  # wall-clock data stays out of the file


def test_a_model_with_non_finite_statistics_is_not_saved(
    model: BehaviourModel, pristine: Path, tmp_path: Path
) -> None:
    folder = Path(shutil.copytree(pristine, tmp_path / "model"))
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    broken = copy.copy(model)
    broken.map_quality_ = {"quantization_error": float("nan")}
    with pytest.raises(ModelError, match="not finite"):
        save_model(broken, folder)
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before
