"""The online monitor: live beliefs equal batch filtering, fleet equals one robot at a time,
forecasts against brute force, novelty, robustness, and the JSON-lines command."""

from __future__ import annotations

import argparse
import copy
import io
import itertools
import json
import math
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
from rich.console import Console

from introspect import _cli_monitor
from introspect.codebook import wrap_histories
from introspect.errors import ConfigError, InputError
from introspect.hmm import HMMParams, posteriors
from introspect.logs import write_logs
from introspect.model import BehaviourModel
from introspect.modelfile import save_model
from introspect.monitor import (
    ENDED,
    IMPOSSIBLE_LOG_LIKELIHOOD,
    Belief,
    FleetMonitor,
    Monitor,
    NoveltyReference,
    absorbing_transmat,
    expected_steps_to_absorption,
    model_novelty_reference,
    most_probable_paths,
    novelty_reference,
    recent_means,
)
from introspect.simulate import RAW_COLUMNS, FaultConfig, SimConfig, generate_run, simulate
from introspect.trajectories import Trajectories, Trajectory


@pytest.fixture(scope="module")
def runs() -> Trajectories:
    return simulate(n_runs=12, seed=5, n_jobs=2)


@pytest.fixture(scope="module")
def model(runs: Trajectories) -> BehaviourModel:
    return BehaviourModel(map_dim=12, random_state=0).fit(runs.subset(range(9)))


@pytest.fixture(scope="module")
def reference(model: BehaviourModel, runs: Trajectories) -> NoveltyReference:
    return novelty_reference(model, runs.subset(range(9)), window=25)


def _raw(runs: Trajectories, run: Trajectory, columns: tuple[str, ...]) -> np.ndarray:
    return run.raw[:, [runs.column(c) for c in columns]]


def _feed(monitor: Monitor, runs: Trajectories, run: Trajectory) -> list[Belief]:
    raw = _raw(runs, run, monitor.columns)
    return [monitor.update(raw[i], float(run.t[i])) for i in range(len(run))]


def _numbers(belief: Belief) -> list[float]:
    values = [
        belief.probability,
        belief.undesired_probability,
        belief.path_probability,
        belief.log_likelihood_step,
        belief.log_likelihood,
        belief.recent_log_likelihood,
        belief.novelty,
        *belief.probabilities,
        *belief.forecast.values(),
        *belief.forecast_interpreted.values(),
    ]
    return [float(v) for v in values]


def _assert_same(a: Belief, b: Belief) -> None:
    da, db = a.to_dict(), b.to_dict()
    assert da.keys() == db.keys()
    for key, va in da.items():
        vb = db[key]
        if isinstance(va, dict):
            assert va.keys() == vb.keys()
            np.testing.assert_allclose(list(va.values()), list(vb.values()), rtol=0, atol=1e-12)
        elif isinstance(va, float):
            assert va == pytest.approx(vb, rel=1e-12, abs=1e-12), key
        else:
            assert va == vb, key


# ------------------------------------------------------------------ live == batch


def test_live_beliefs_equal_the_batch_explanation(
    model: BehaviourModel, runs: Trajectories, reference: NoveltyReference
) -> None:
    held_out = runs.subset([9, 10, 11])
    explained = model.explain(held_out)
    c = model.features_.spec_.window
    for run, ex in zip(held_out, explained, strict=True):
        monitor = Monitor(model, reference=reference)
        beliefs = _feed(monitor, runs, run)
        assert all(b.warming_up for b in beliefs[: c - 1])
        live = beliefs[c - 1 :]
        assert not any(b.warming_up for b in live)
        assert len(live) == len(ex)
        np.testing.assert_array_equal([b.t for b in live], ex.times)
        np.testing.assert_array_equal([b.evidence for b in live], ex.evidence)
        np.testing.assert_array_equal([b.window for b in live], np.arange(len(ex)))
        probs = np.array([b.probabilities for b in live])
        np.testing.assert_allclose(
            probs[np.arange(len(ex)), ex.states], ex.filtered_probability, rtol=0, atol=1e-10
        )
        # the wrapped history's log-likelihood, e_end folded in at the end
        assert monitor.finish() == pytest.approx(ex.log_likelihood, rel=1e-10)


def test_live_beliefs_equal_posteriors_on_the_wrapped_history(
    model: BehaviourModel, runs: Trajectories, reference: NoveltyReference
) -> None:
    run = runs[10]
    monitor = Monitor(model, reference=reference)
    beliefs = _feed(monitor, runs, run)
    live = [b for b in beliefs if not b.warming_up]
    ladders = model.ladders(runs.subset([10]))
    evidence = model.evidence_items(ladders)
    X, lengths = wrap_histories(evidence, ladders.lengths, model.map_.n_evidence)
    weights = model.frame_weights(ladders, X)  # the field levels' share of each frame
    post = posteriors(model.params_, X, lengths, weights=weights)
    np.testing.assert_allclose(
        np.array([b.probabilities for b in live]), post.filtered[1:-1], rtol=0, atol=1e-10
    )
    # the step log-likelihoods add up to the prefix log-likelihood, which the batch
    # forward pass gives on the truncated history
    steps = np.array([b.log_likelihood_step for b in live])
    np.testing.assert_allclose(np.cumsum(steps), [b.log_likelihood for b in live], rtol=1e-12)
    prefix = posteriors(
        model.params_, X[:40], None, weights=None if weights is None else weights[:40]
    )
    assert live[38].log_likelihood == pytest.approx(float(prefix.log_likelihoods[0]), rel=1e-10)


def test_warming_up_is_the_start_of_a_wrapped_history(
    model: BehaviourModel, reference: NoveltyReference, runs: Trajectories
) -> None:
    monitor = Monitor(model, reference=reference)
    belief = _feed(monitor, runs, runs[9])[0]
    assert belief.warming_up
    assert (belief.window, belief.evidence) == (-1, -1)
    assert belief.state == "s_start"
    assert belief.probability == 1.0
    assert belief.novelty == 0.0
    assert not belief.alarm
    assert all(math.isfinite(v) for v in _numbers(belief))
    # a whole run lies ahead: its expected length is the model's mean number of windows
    assert belief.expected_windows_left > 10
    assert belief.path[0] == "s_start"
    assert belief.path[-1] == "s_end"


def test_mapping_and_array_samples_agree(
    model: BehaviourModel, runs: Trajectories, reference: NoveltyReference
) -> None:
    run = runs[11]
    a, b = Monitor(model, reference=reference), Monitor(model, reference=reference)
    for i in range(30):
        sample = {c: float(run.raw[i, runs.column(c)]) for c in runs.columns}
        x = a.update(sample, float(run.t[i]))
        y = b.update(_raw(runs, run, b.columns)[i], float(run.t[i]))
        np.testing.assert_array_equal(x.probabilities, y.probabilities)


# ------------------------------------------------------------------ fleet


def test_fleet_equals_one_monitor_per_robot(
    model: BehaviourModel, runs: Trajectories, reference: NoveltyReference
) -> None:
    chosen = [runs[i] for i in (9, 10, 11, 3)]
    fleet = FleetMonitor(model, len(chosen), reference=reference)
    singles = [Monitor(model, reference=reference) for _ in chosen]
    raws = [_raw(runs, r, fleet.columns) for r in chosen]
    longest = max(len(r) for r in chosen)
    for i in range(longest):
        robots = [k for k, r in enumerate(chosen) if i < len(r)]
        if i % 7 == 3:  # sometimes update only some robots
            robots = robots[::2]
        if not robots:
            continue
        samples = np.array([raws[k][i] for k in robots])
        times = [float(chosen[k].t[i]) for k in robots]
        out = fleet.update(samples, times, robots=robots)
        for row, k in enumerate(robots):
            mine = fleet.belief(out, row)
            theirs = singles[k].update(raws[k][i], times[row])
            # the filter step runs row by row: the beliefs are equal bit for bit; the
            # forecasts are matrix products whose blocking may differ in the last bit
            np.testing.assert_array_equal(mine.probabilities, theirs.probabilities)
            _assert_same(mine, theirs)


# ------------------------------------------------------------------ forecasts


def test_forecast_equals_brute_force_matrix_powers(
    model: BehaviourModel, runs: Trajectories, reference: NoveltyReference
) -> None:
    a = model.params_.transmat
    names = model.label_set_.all
    ab = model.state_space_.ab
    for k in (1, 3, 10):
        monitor = Monitor(model, horizon=k, reference=reference)
        for b in _feed(monitor, runs, runs[10])[::40]:
            ahead = np.array(b.probabilities)
            for _ in range(k):  # k explicit steps, no matrix power
                ahead = ahead @ a
            expected = dict.fromkeys((*names, ENDED), 0.0)
            for s, p in enumerate(ahead):
                if s == len(ahead) - 1:
                    expected[ENDED] += p
                elif ab[s] >= 0:
                    expected[names[ab[s]]] += p
            assert b.forecast.keys() == expected.keys()
            np.testing.assert_allclose(
                list(b.forecast.values()), list(expected.values()), atol=1e-12
            )
            assert sum(b.forecast_interpreted.values()) == pytest.approx(1.0, abs=1e-12)


def _taboo_undesired(belief: np.ndarray, a: np.ndarray, undesired: np.ndarray, k: int) -> float:
    """P(visit an undesired state within k steps) = 1 - P(avoid them k + 1 times)."""
    keep = np.ones(a.shape[0])
    keep[undesired] = 0.0
    q = belief * keep
    for _ in range(k):
        q = (q @ a) * keep
    return float(1.0 - q.sum())


def test_undesired_probability_equals_the_taboo_recursion(
    model: BehaviourModel, runs: Trajectories, reference: NoveltyReference
) -> None:
    monitor = Monitor(model, undesired=["stuck", "hesitation"], reference=reference)
    undesired = monitor.fleet.undesired_states
    assert undesired.size >= 2
    a = model.params_.transmat
    values = []
    for b in _feed(monitor, runs, runs[9]):
        exact = _taboo_undesired(np.array(b.probabilities), a, undesired, 10)
        assert b.undesired_probability == pytest.approx(exact, abs=1e-12)
        values.append(b.undesired_probability)
    assert max(values) - min(values) > 0.1  # the quantity moves with the belief


def test_absorbing_chain_probability_against_monte_carlo() -> None:
    a = np.array(
        [
            [0.6, 0.3, 0.1, 0.0],
            [0.2, 0.5, 0.2, 0.1],
            [0.0, 0.0, 0.7, 0.3],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
    undesired = [2]
    k = 4
    exact = np.linalg.matrix_power(absorbing_transmat(a, undesired), k)[0, 2]
    rng = np.random.default_rng(0)
    n = 200_000
    state = np.zeros(n, dtype=np.int64)
    hit = state == 2
    cum = np.cumsum(a, axis=1)
    for _ in range(k):
        state = (rng.random(n)[:, None] > cum[state]).sum(axis=1)
        hit |= state == 2
    p = hit.mean()
    assert abs(p - exact) < 4 * math.sqrt(exact * (1 - exact) / n)
    assert exact == pytest.approx(_taboo_undesired(np.eye(4)[0], a, np.array([2]), k), abs=1e-15)


def test_most_probable_paths_against_enumeration() -> None:
    rng = np.random.default_rng(3)
    n = 6
    a = rng.random((n, n)) * (rng.random((n, n)) < 0.6)
    a[-1] = 0.0
    a[-1, -1] = 1.0
    a[:-1, -1] += 0.05
    a /= a.sum(axis=1, keepdims=True)
    log_prob, successor = most_probable_paths(a, n - 1)
    graph = nx.DiGraph([(i, j) for i in range(n) for j in range(n) if i != j and a[i, j] > 0])
    for s in range(n - 1):
        best = max(
            nx.all_simple_paths(graph, s, n - 1),
            key=lambda p: np.prod([a[i, j] for i, j in itertools.pairwise(p)]),
        )
        route = [s]
        while route[-1] != n - 1:
            route.append(int(successor[route[-1]]))
        assert route == best
        assert log_prob[s] == pytest.approx(
            sum(math.log(a[i, j]) for i, j in itertools.pairwise(best))
        )


def test_belief_path_is_a_route_of_the_model(
    model: BehaviourModel, runs: Trajectories, reference: NoveltyReference
) -> None:
    names = model.state_space_.names
    a = model.params_.transmat
    monitor = Monitor(model, reference=reference)
    for b in _feed(monitor, runs, runs[9])[20::50]:
        assert b.path[0] == b.state
        assert b.path[-1] == "s_end"
        idx = [names.index(s) for s in b.path]
        assert b.path_probability == pytest.approx(
            float(np.prod([a[i, j] for i, j in itertools.pairwise(idx)])), rel=1e-9
        )
        labels = model.label_set_.all
        ab = model.state_space_.ab
        assert b.path_labels == tuple(labels[ab[i]] if ab[i] >= 0 else "supplementary" for i in idx)


def test_expected_windows_left_equals_the_tail_sum(
    model: BehaviourModel, runs: Trajectories, reference: NoveltyReference
) -> None:
    a = model.params_.transmat
    q = a[:-1, :-1]  # transient part
    monitor = Monitor(model, reference=reference)
    for b in _feed(monitor, runs, runs[11])[15::60]:
        # E[steps to s_end] = Σ_{j ≥ 0} P(not yet in s_end after j steps)
        alive = np.array(b.probabilities)[:-1]
        total = 0.0
        for _ in range(200_000):
            mass = alive.sum()
            if mass < 1e-13:
                break
            total += mass
            alive = alive @ q
        assert b.expected_windows_left == pytest.approx(total - 1.0, rel=1e-6)
        assert b.expected_seconds_left == pytest.approx(b.expected_windows_left / 5.0)


def test_expected_steps_is_infinite_where_absorption_is_uncertain() -> None:
    a = np.array([[0.5, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # state 1 never ends
    a2 = np.array([[0.5, 0.25, 0.25], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    assert np.isinf(expected_steps_to_absorption(a, 2)[:2]).all()
    assert np.isinf(expected_steps_to_absorption(a2, 2)[0])
    b = np.array([[0.5, 0.5], [0.0, 1.0]])
    assert expected_steps_to_absorption(b, 1)[0] == pytest.approx(2.0)  # geometric, p = 1/2


# ------------------------------------------------------------------ novelty and robustness


def test_recent_means_by_hand() -> None:
    values = np.array([1.0, 2.0, 3.0, 4.0, 10.0, 20.0])
    offsets = np.array([0, 4, 6])
    np.testing.assert_allclose(recent_means(values, offsets, 2), [1.0, 1.5, 2.5, 3.5, 10.0, 15.0])


def test_novelty_rises_on_shuffled_and_garbage_input(
    model: BehaviourModel, runs: Trajectories, reference: NoveltyReference
) -> None:
    run = runs[10]
    normal = [b for b in _feed(Monitor(model, reference=reference), runs, run) if not b.warming_up]
    rng = np.random.default_rng(0)
    order = rng.permutation(len(run))
    shuffled_run = Trajectory(run.id, run.t, run.raw[order], run.labels)
    shuffled = [
        b
        for b in _feed(Monitor(model, reference=reference), runs, shuffled_run)
        if not b.warming_up
    ]
    assert np.mean([b.novelty for b in shuffled]) > np.mean([b.novelty for b in normal]) + 0.3
    shuffled_alarms = np.mean([b.alarm for b in shuffled])
    normal_alarms = np.mean([b.alarm for b in normal])
    assert shuffled_alarms > 0.3
    assert shuffled_alarms > 10 * normal_alarms

    monitor = Monitor(model, reference=reference)
    k = len(monitor.columns)
    garbage = []
    for i in range(60):
        sample = rng.normal(0.0, 1.0, k) * 10.0 ** rng.integers(-3, 7, k)
        garbage.append(monitor.update(sample, 0.2 * i))
    for b in garbage:
        assert all(math.isfinite(v) for v in _numbers(b))
        assert not math.isnan(b.expected_windows_left)
        assert sum(b.probabilities) == pytest.approx(1.0)
    assert np.mean([b.unseen for b in garbage[9:]]) > 0.9
    assert not any(b.unseen for b in normal)
    assert np.mean([b.alarm for b in garbage[40:]]) == 1.0
    assert min(b.novelty for b in garbage[40:]) > 0.99


def test_impossible_window_resets_to_the_occupancy_prior(
    model: BehaviourModel, runs: Trajectories, reference: NoveltyReference
) -> None:
    run = runs[9]
    first = model.explain(runs.subset([9]))[0]
    e = int(first.evidence[30])
    # a model under which the real states never emit evidence item e
    emission = np.array(model.params_.emissionprob, copy=True)
    emission[1:-1, e] = 0.0
    emission[1:-1] /= emission[1:-1].sum(axis=1, keepdims=True)
    broken = copy.copy(model)
    broken.params_ = HMMParams(model.params_.startprob, model.params_.transmat, emission)
    monitor = Monitor(broken, reference=reference)
    beliefs = [b for b in _feed(monitor, runs, run) if not b.warming_up]
    hits = [b for b in beliefs if b.evidence == e]
    assert hits
    assert all(b.impossible for b in hits)
    assert not any(b.impossible for b in beliefs if b.evidence != e)
    prior = monitor.fleet._reset_prior
    np.testing.assert_allclose(hits[0].probabilities, prior)  # frame zero: the prior itself
    assert hits[0].log_likelihood_step == IMPOSSIBLE_LOG_LIKELIHOOD
    assert beliefs[beliefs.index(hits[0]) + 1].alarm or hits[0].alarm
    for b in beliefs:
        assert all(math.isfinite(v) for v in _numbers(b))
        assert sum(b.probabilities) == pytest.approx(1.0)


def test_bad_samples_raise_and_leave_the_monitor_unchanged(
    model: BehaviourModel, runs: Trajectories, reference: NoveltyReference
) -> None:
    run = runs[9]
    raw = _raw(runs, run, Monitor(model, reference=reference).columns)
    clean, dirty = Monitor(model, reference=reference), Monitor(model, reference=reference)
    for i in range(20):
        clean.update(raw[i], float(run.t[i]))
        dirty.update(raw[i], float(run.t[i]))
    bad = raw[20].copy()
    bad[3] = np.nan
    with pytest.raises(InputError, match="must be finite"):
        dirty.update(bad, float(run.t[20]))
    with pytest.raises(InputError, match="lacks raw columns"):
        dirty.update({"x": 1.0}, float(run.t[20]))
    with pytest.raises(InputError, match="not after its previous sample"):
        dirty.update(raw[20], float(run.t[19]))
    with pytest.raises(InputError, match="shape"):
        dirty.update(raw[20][:-1], float(run.t[20]))
    with pytest.raises(InputError, match="must be numbers"):
        dirty.update(dict.fromkeys(dirty.columns, "fast"), float(run.t[20]))
    a = clean.update(raw[20], float(run.t[20]))
    b = dirty.update(raw[20], float(run.t[20]))
    np.testing.assert_array_equal(a.probabilities, b.probabilities)
    _assert_same(a, b)


def test_novelty_reference_round_trip_and_checks(
    model: BehaviourModel, reference: NoveltyReference, runs: Trajectories
) -> None:
    back = NoveltyReference.from_mapping(json.loads(json.dumps(reference.to_mapping())))
    np.testing.assert_array_equal(back.quantiles, reference.quantiles)
    assert (back.window, back.n_windows, back.source) == (25, reference.n_windows, "trajectories")
    assert reference.n_windows == int(model.ladders(runs.subset(range(9))).lengths.sum())
    assert reference.cdf(np.array([-1e9, 1e9])).tolist() == [0.0, 1.0]
    with pytest.raises(ConfigError, match="novelty_window"):
        Monitor(model, novelty_window=10, reference=reference)
    with pytest.raises(ConfigError, match="not in the model's label set"):
        Monitor(model, undesired=["crash"], reference=reference)
    sampled = model_novelty_reference(model, window=25, n_histories=50)
    assert sampled.source == "model"
    assert np.all(np.isfinite(sampled.quantiles))
    # no reference given: drawn from the model
    assert Monitor(model).reference.source == "model"


# ------------------------------------------------------------------ command line


class _FakeUi:
    def __init__(self) -> None:
        self.buffer = io.StringIO()
        self.err = Console(file=self.buffer, highlight=False, soft_wrap=True, width=400)
        self.out = Console(file=io.StringIO())


def _args(model_dir: Path, source: str, reference: Path | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    _cli_monitor.add_parser(sub, [])
    argv = ["monitor", str(model_dir), "--input", source]
    if reference is not None:
        argv += ["--reference", str(reference)]
    return parser.parse_args(argv)


@pytest.fixture(scope="module")
def model_dir(model: BehaviourModel, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_model(model, tmp_path_factory.mktemp("monitor") / "model")


def test_cli_json_lines_skip_malformed_lines(
    model_dir: Path,
    runs: Trajectories,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    write_logs(runs.subset(range(9)), tmp_path / "train.parquet")
    run = runs[10]
    lines = []
    for i in range(15):
        row = {c: float(run.raw[i, runs.column(c)]) for c in runs.columns}
        lines.append(json.dumps({"trajectory": "r1", "t": float(run.t[i]), **row}))
    good = len(lines)
    lines.insert(3, "{not json")
    lines.insert(6, json.dumps({"trajectory": "r1", "x": 1.0}))
    broken = json.loads(lines[9])
    broken["laser_min"] = "far"
    lines.insert(9, json.dumps(broken))
    lines.insert(12, "[1, 2]")
    lines.insert(13, "")
    late = json.loads(lines[14])
    late["t"] = float(run.t[0])
    lines.insert(15, json.dumps(late))
    ui = _FakeUi()
    args = _args(model_dir, "-", tmp_path / "train.parquet")
    code = _cli_monitor.cmd(args, ui, stdin=io.StringIO("\n".join(lines) + "\n"))
    assert code == 0
    out = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert len(out) == good
    assert all(o["trajectory"] == "r1" for o in out)
    assert all(o["hazard_warnings"] is None for o in out)  # no --hazard
    assert [o["warming_up"] for o in out] == [True] * 9 + [False] * 6
    err = ui.buffer.getvalue()
    assert "line 4: not valid JSON" in err
    assert "line 7: no 't'" in err
    assert "line 10: column 'laser_min' must be a finite number; got 'far'" in err
    assert "line 13: expected a JSON object" in err
    assert (
        f"line 16: trajectory r1: t = {float(run.t[0])!r} is not after its previous sample" in err
    )
    assert "np." not in err
    assert "skipped 5 malformed lines" in err

    # the replayed log gives the same beliefs as the stream
    write_logs(runs.subset([10]), tmp_path / "run.parquet")
    ui2 = _FakeUi()
    assert (
        _cli_monitor.cmd(
            _args(model_dir, str(tmp_path / "run.parquet"), tmp_path / "train.parquet"), ui2
        )
        == 0
    )
    replay = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert len(replay) == len(run)
    for a, b in zip(out, replay, strict=False):
        assert a["states"] == pytest.approx(b["states"], abs=1e-12)


def test_cli_bad_model_path_is_a_one_line_error(tmp_path: Path) -> None:
    ui = _FakeUi()
    assert _cli_monitor.cmd(_args(tmp_path / "nowhere", "-"), ui, stdin=io.StringIO("")) == 2
    lines = ui.buffer.getvalue().strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("error: ")
    assert "nowhere" in lines[0]


# ------------------------------------------------------------------ injected faults


def test_faults_are_off_by_default_and_do_not_touch_the_other_streams() -> None:
    plain = generate_run(2, seed=8)
    # a fault rate of 0 draws nothing: the very same run
    zero = generate_run(2, seed=8, config=SimConfig(faults=FaultConfig(rate=0.0)))
    np.testing.assert_array_equal(plain.trajectory.raw, zero.trajectory.raw)
    assert (plain.fault, plain.fault_onset) == ("none", math.inf)


@pytest.mark.parametrize("kind", ["runaway", "pusher"])
def test_collision_faults_end_in_collision_after_their_onset(kind: str) -> None:
    config = SimConfig(faults=FaultConfig(rate=1.0, kinds=(kind,), onset=(6.0, 8.0)))
    run = generate_run(1, seed=8, config=config)
    plain = generate_run(1, seed=8)
    assert run.fault == kind
    assert 6.0 <= run.fault_onset <= 8.0
    assert run.outcome == "collision"
    assert run.trajectory.t[-1] > run.fault_onset
    # before the onset the run is the fault-free run, sample for sample
    n = int(run.fault_onset * 5.0)
    np.testing.assert_array_equal(run.trajectory.raw[:n], plain.trajectory.raw[:n])


def test_laser_fault_blinds_the_scan_summary() -> None:
    config = SimConfig(faults=FaultConfig(rate=1.0, kinds=("laser",), onset=(6.0, 6.0)))
    run = generate_run(0, seed=8, config=config)
    c = RAW_COLUMNS.index("laser_mean")
    after = run.trajectory.t >= 6.0 + 2.2  # past the ramp: every beam lost
    assert np.all(run.trajectory.raw[after, c] == 8.0)  # no return reads as the range
    assert np.all(run.trajectory.raw[run.trajectory.t < 6.0, c] < 8.0)
