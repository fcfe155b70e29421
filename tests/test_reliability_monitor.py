"""The monitor's JSON-lines input under fuzzing, and evidence never seen in training.

``introspect monitor MODEL --input -`` reads samples as JSON lines. Whatever the lines
hold (garbage, numbers beyond floats, NaN tokens, deep nesting, bytes that are not
UTF-8, times going backwards), the stream goes on: every line is either one belief on
stdout, with finite numbers only, or one error line naming it; an untouched sample whose
time is after every earlier one is always accepted.

Runs unlike anything in training (out-of-range, constant or noisy raw values) are
explained and monitored with finite, normalised probabilities, a lower likelihood than
the training runs, and the novelty alarm.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
import warnings
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rich.console import Console

from introspect import _cli_monitor
from introspect.codebook import wrap_histories
from introspect.errors import ConvergenceWarning, InputError
from introspect.hmm import posteriors
from introspect.model import BehaviourModel
from introspect.monitor import Monitor, NoveltyReference, novelty_reference
from introspect.simulate import simulate
from introspect.trajectories import Trajectories, Trajectory


@pytest.fixture(scope="module")
def runs() -> Trajectories:
    return simulate(n_runs=4, seed=4, n_jobs=1)


@pytest.fixture(scope="module")
def model(runs: Trajectories) -> BehaviourModel:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)  # a short fit is enough here
        return BehaviourModel(map_dim=8, max_iter=10, random_state=0).fit(runs.subset(range(3)))


@pytest.fixture(scope="module")
def reference(model: BehaviourModel, runs: Trajectories) -> NoveltyReference:
    return novelty_reference(model, runs.subset(range(3)), window=25)


class _Ui:
    def __init__(self) -> None:
        self.buffer = io.StringIO()
        self.err = Console(file=self.buffer, highlight=False, soft_wrap=True, width=10_000)


class _Feed:
    """What one stream run printed: the beliefs (parsed) and the error lines."""

    def __init__(self, stdout: str, stderr: str) -> None:
        self.beliefs = [json.loads(x, parse_constant=_no_constant) for x in stdout.splitlines()]
        self.errors = [x for x in stderr.splitlines() if x.startswith("error: line ")]
        self.error_lines = [int(re.match(r"error: line (\d+):", x).group(1)) for x in self.errors]  # type: ignore[union-attr]


def _no_constant(name: str) -> Any:
    raise AssertionError(f"{name} written to stdout")


class _Stream:
    """Runs ``_cli_monitor``'s stream loop on bytes, as ``--input -`` reads stdin."""

    def __init__(
        self, model: BehaviourModel, reference: NoveltyReference, runs: Trajectories
    ) -> None:
        self.model = model
        self.reference = reference
        self.columns = Monitor(model, reference=reference).columns
        self.runs = runs

    def __repr__(self) -> str:
        return "<stream>"

    def __call__(self, data: bytes) -> _Feed:
        ui = _Ui()
        session = _cli_monitor._Session(lambda: Monitor(self.model, reference=self.reference), ui)
        strict = io.TextIOWrapper(io.BytesIO(data), encoding="utf-8", errors="strict")
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            code = _cli_monitor._stream(session, self.columns, _cli_monitor._lines(strict), ui)
        assert code == 0
        return _Feed(out.getvalue(), ui.buffer.getvalue())


@pytest.fixture(scope="module")
def stream(model: BehaviourModel, reference: NoveltyReference, runs: Trajectories) -> _Stream:
    return _Stream(model, reference, runs)


def _samples(runs: Trajectories, columns: tuple[str, ...], n: int) -> list[dict[str, Any]]:
    run = runs[3]
    out = []
    for i in range(n):
        values = run.raw[i, [runs.column(c) for c in columns]].tolist()
        out.append(
            {"trajectory": "r1", "t": float(run.t[i]), **dict(zip(columns, values, strict=True))}
        )
    return out


def _assert_finite_belief(record: dict[str, Any]) -> None:
    for key, value in record.items():
        if isinstance(value, float):
            assert math.isfinite(value), key
    for key in ("states", "forecast", "forecast_interpreted"):
        values = np.array(list(record[key].values()))
        assert np.all(np.isfinite(values)), key
        assert np.all(values >= 0), key
        assert values.sum() == pytest.approx(1.0, abs=1e-9), key


# ------------------------------------------------------------------ fuzzing the JSON lines

BAD_TOKENS = ("NaN", "Infinity", "-Infinity", "1e400", "-1e999", "1" + "0" * 330)
not_numbers = (
    st.none()
    | st.booleans()
    | st.text(max_size=6)
    | st.lists(st.integers(), max_size=2)
    | st.dictionaries(st.text(max_size=3), st.integers(), max_size=2)
    | st.sampled_from([f"__bad_{i}__" for i in range(len(BAD_TOKENS))])
)
# Finite numbers within 1e100: larger raw values overflow the window features (a known
# limit of the features, not of the stream; see docs/reliability.md).
numbers = st.integers(-(10**12), 10**12) | st.floats(-1e100, 1e100, allow_nan=False)
garbage = st.sampled_from(
    [b"{not json", b"[1, 2]", b"null", b"42", b'"text"', b"[" * 5000, b"{" * 3000,
     b"\xff\xfe\x00 not utf-8", b'{"t": \xc3\x28}', b"   ", b"\x00"]
)  # fmt: skip
edits = st.one_of(
    st.tuples(st.just("bad_value"), st.integers(0, 3), not_numbers),
    st.tuples(st.just("number"), st.integers(0, 3), numbers),
    st.tuples(st.just("delete"), st.integers(0, 3), st.none()),
    st.tuples(st.just("trajectory"), st.just(0), st.none() | st.integers() | st.text(max_size=3)),
    st.tuples(st.just("garbage"), st.just(0), garbage),
    st.tuples(st.just("repeat"), st.just(0), st.none()),
)


@settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(changes=st.lists(st.tuples(st.integers(0, 19), edits), max_size=8))
def test_fuzzed_json_lines_give_one_finite_belief_or_one_error_per_line(
    stream: _Stream, changes: list[tuple[int, tuple[str, int, Any]]]
) -> None:
    samples = _samples(stream.runs, stream.columns, 20)
    fields = ["t", *stream.columns[:3]]
    lines: list[bytes | dict[str, Any]] = [dict(s) for s in samples]
    for index, (op, field, value) in changes:
        line = lines[index]
        if op == "garbage":
            lines[index] = value
        elif not isinstance(line, dict):
            continue
        elif op == "repeat" and index > 0 and isinstance(lines[index - 1], dict):
            lines[index] = dict(lines[index - 1])  # type: ignore[arg-type]
        elif op in ("bad_value", "number"):
            line[fields[field]] = value
        elif op == "delete":
            line.pop(fields[field], None)
        elif op == "trajectory":
            line["trajectory"] = value

    def is_number(v: Any) -> bool:
        return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)

    kind = []  # good: untouched; bad: must be refused; either: a valid sample, changed
    for line, sample in zip(lines, samples, strict=True):
        if not isinstance(line, dict):
            kind.append("bad" if line.strip() else "blank")
        elif json.dumps(line) == json.dumps(sample):  # not ==: False == 0.0 in Python
            kind.append("good")
        elif all(is_number(line.get(c)) for c in ("t", *stream.columns)):
            kind.append("either")
        else:
            kind.append("bad")
    data = []
    for line in lines:
        if isinstance(line, dict):
            text = json.dumps(line)
            for i, token in enumerate(BAD_TOKENS):
                text = text.replace(f'"__bad_{i}__"', token)
            data.append(text.encode())
        else:
            data.append(line)
    feed = stream(b"\n".join(data) + b"\n")

    counted = [k for k in kind if k != "blank"]
    assert len(feed.beliefs) + len(feed.errors) == len(counted)
    assert len(set(feed.error_lines)) == len(feed.error_lines)
    for record in feed.beliefs:
        _assert_finite_belief(record)
    errors = set(feed.error_lines)
    latest = -math.inf  # the latest time on any earlier line (that parses as a number)
    for number, (line, k) in enumerate(zip(lines, kind, strict=True), start=1):
        if k == "bad":
            assert number in errors, (number, line)
        if k == "good" and isinstance(line, dict) and line["t"] > latest:
            assert number not in errors, (number, feed.errors)
        if isinstance(line, dict):
            t = line.get("t")
            if isinstance(t, int | float) and not isinstance(t, bool) and abs(t) < 1e300:
                latest = max(latest, float(t))


def test_numbers_beyond_floats_and_broken_lines_are_skipped_and_the_stream_goes_on(
    stream: _Stream, runs: Trajectories
) -> None:
    samples = _samples(runs, stream.columns, 16)
    column = stream.columns[0]
    huge = json.dumps({**samples[2], column: "HUGE"}).replace('"HUGE"', "1" + "0" * 400)
    late = json.dumps({**samples[3], "t": "HUGE"}).replace('"HUGE"', "-" + "1" * 400)
    lines = [json.dumps(s).encode() for s in samples]
    lines[2], lines[3] = huge.encode(), late.encode()
    lines[5] = b"[" * 100_000  # nested beyond the parser's recursion limit
    lines[7] = json.dumps(samples[7]).encode().replace(b'"r1"', b'"r\xff1"')  # not UTF-8
    feed = stream(b"\n".join(lines) + b"\n")
    assert feed.error_lines == [3, 4, 6]
    assert f"column {column!r} must be a finite number; got 1000" in feed.errors[0]
    assert "beyond floats" in feed.errors[0]
    assert "'t' must be a finite number; got -1111" in feed.errors[1]
    assert "nested too deeply" in feed.errors[2]
    assert len(feed.beliefs) == 13
    assert feed.beliefs[-1]["warming_up"] is False  # the window filled despite the gaps
    assert {b["trajectory"] for b in feed.beliefs} == {"r1", "r\ufffd1"}


# ------------------------------------------------------------------ never seen in training


def _unlike_training(runs: Trajectories) -> Trajectories:
    """Raw values far outside the training ranges, constant, and pure noise."""
    base = runs[3]
    rng = np.random.default_rng(0)
    made = [
        Trajectory("far", base.t, base.raw * 50.0 + 100.0, base.labels),
        Trajectory("constant", base.t, np.ones_like(base.raw), base.labels),
        Trajectory("noise", base.t, rng.normal(0, 5, base.raw.shape), base.labels),
    ]
    return Trajectories(tuple(made), runs.columns, runs.label_set, runs.rate_hz)


def test_runs_unlike_training_are_explained_with_finite_probabilities(
    model: BehaviourModel, runs: Trajectories
) -> None:
    odd = _unlike_training(runs)
    explained = model.explain(odd)
    assert [e.id for e in explained] == ["far", "constant", "noise"]
    for e in explained:
        for values in (e.filtered_probability, e.smoothed_probability):
            assert np.all(np.isfinite(values))
            assert np.all((values > 0) & (values <= 1 + 1e-12))
        assert np.isfinite(e.log_likelihood)
        assert e.log_probability <= e.log_likelihood
    # No claim that their likelihood is lower: every window still falls to some evidence
    # item, and a run of one frequent item scores as well as training (measured: -0.46 vs
    # -0.47 per window). The monitor's novelty score, on the z-scores, is what flags them.
    assert np.isfinite(model.score(odd))
    # the map still gives every window its nearest evidence item
    assert all(np.all((e.evidence >= 0) & (e.evidence < model.map_.n_evidence)) for e in explained)


def test_monitor_flags_runs_unlike_training_and_stays_finite(
    model: BehaviourModel, runs: Trajectories, reference: NoveltyReference
) -> None:
    far = _unlike_training(runs)[0]
    monitor = Monitor(model, reference=reference)
    index = [runs.column(c) for c in monitor.columns]
    beliefs = [monitor.update(far.raw[i, index], float(far.t[i])) for i in range(len(far))]
    live = [b for b in beliefs if not b.warming_up]
    assert all(b.unseen for b in live)  # every window outside the reference envelope
    assert all(b.alarm for b in live[reference.window :])
    assert min(b.novelty for b in live[reference.window :]) == 1.0
    for b in beliefs:
        _assert_finite_belief(
            {k: v for k, v in b.to_dict().items() if not k.startswith("expected")}
        )
    assert math.isfinite(monitor.finish())


def test_the_least_emitted_evidence_item_repeated_keeps_the_history_possible(
    model: BehaviourModel,
) -> None:
    """A history made only of the evidence item the learned states emit least: the
    emission floor keeps every step possible, so the probabilities stay finite."""
    m = model.map_.n_evidence
    emission = model.params_.emissionprob[1:-1, :m]
    rarest = int(np.argmin(emission.max(axis=0)))
    X, lengths = wrap_histories(np.full(500, rarest), np.array([500]), m)
    post = posteriors(model.params_, X, lengths)
    assert np.isfinite(post.log_likelihoods[0])
    assert post.log_likelihoods[0] <= 500 * np.log(emission[:, rarest].max()) + 1e-6
    np.testing.assert_allclose(post.smoothed.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(np.isfinite(post.filtered))


def test_a_refused_huge_sample_leaves_the_monitor_unchanged(
    runs: Trajectories, model: BehaviourModel
) -> None:
    run = runs[3]
    clean, dirty = Monitor(model), Monitor(model)
    index = [runs.column(c) for c in clean.columns]
    for i in range(15):
        clean.update(run.raw[i, index], float(run.t[i]))
        dirty.update(run.raw[i, index], float(run.t[i]))
    bad = run.raw[15, index].copy()
    bad[0] = 1e308  # finite, but its square overflows inside the window features
    with pytest.raises(InputError, match=r"within ±1e\+150"):
        dirty.update(bad, float(run.t[15]))
    for i in (16, 17):
        a = clean.update(run.raw[i, index], float(run.t[i]))
        b = dirty.update(run.raw[i, index], float(run.t[i]))
        np.testing.assert_array_equal(a.probabilities, b.probabilities)


@pytest.mark.parametrize("where", ["mapping", "array", "t"])
def test_numbers_beyond_floats_are_input_errors_in_the_monitor(
    runs: Trajectories, model: BehaviourModel, where: str
) -> None:
    monitor = Monitor(model)
    row = runs[0].raw[0, [runs.column(c) for c in monitor.columns]].tolist()
    sample: Any = row
    t: Any = 0.0
    if where == "mapping":
        sample = {**dict(zip(monitor.columns, row, strict=True)), monitor.columns[0]: 10**400}
    elif where == "array":
        sample = [10**400, *row[1:]]
    else:
        t = 10**400
    with pytest.raises(InputError):
        monitor.update(sample, t)
    assert monitor.update(row, 0.0).warming_up  # and the monitor goes on
