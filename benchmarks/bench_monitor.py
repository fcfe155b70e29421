"""Speed of the online monitor: many robots updated together, and one robot sample by sample.

Model: fitted on the default simulated set (58 runs, seed 1) with ``peak_exponent=0.75``,
which gives about 50 states (|Ψ| ≈ 50). Robots replay the simulated runs (robot ``r``
replays run ``r mod 58``), so every update does the whole work: window features,
normalisation, evidence classification, the filter step, forecasts, novelty.

With the failure hazard (:mod:`introspect.hazard`, fitted on the same runs with the
navigation hazard spec) the same updates also carry its probability; the tables give the
rate with and without it, and with the ring hazard (``navigation_hazard_spec(ring=True)``,
which also reads a simulated 12-sector range ring; the runs are simulated with
``ring_sectors=12``, which leaves the other columns unchanged), and with a hazard per
failure label (two, on the ``collision`` and the ``stuck`` marks, in one monitor), and
with that pair as gradient-boosted trees (``classifier="trees"``, 400 trees of 31 leaves
each; since session 23), and as fewer trees (``FEWER_TREES``: 100 of 63 leaves; since
session 28), and those fewer trees on the slide spec (``SLIDE_SPEC``: the ring, the ground
speed and the two-axis ground velocity; the runs are simulated with both ground sensors,
which leaves the other columns unchanged; since session 29).
The fleets of a size take turns of ``BLOCK`` steps, and each rate is from the
median step, so the shared machine's changes of pace fall on all of them alike.

Peers:

* a naive per-robot numpy loop: ``window_features`` on each robot's last ``c`` samples,
  normalise, classify, ``(belief @ A) * frame`` normalised, one robot at a time;
* hmmlearn's ``CategoricalHMM.predict_proba`` on the growing prefix of one robot's
  wrapped history (its last row is the filtered belief), the HMM part only, over the
  model's own frames (items and field levels; see ``bench_hmmlearn``);
* for the hazard's raw fields alone, each field's numpy definition
  (``HazardField.function()``) against the compiled kernel the tracker uses, on 1 and
  1,000 robots' windows, with the largest difference between their values;
* for the trees alone, scikit-learn's ``HistGradientBoostingClassifier.decision_function``
  against the compiled kernel (``introspect.trees``) on the same trees and rows, 1 and
  1,000 robots' feature rows.

Run: ``python benchmarks/bench_monitor.py`` (one core: ``NUMBA_NUM_THREADS=1`` is set).
"""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import math
import platform
import time
import warnings

import numpy as np

from introspect.codebook import wrap_histories
from introspect.features import window_features
from introspect.hazard import (
    RING_AGGREGATIONS,
    FailureHazard,
    _FieldProgram,
    navigation_hazard_spec,
)
from introspect.model import BehaviourModel
from introspect.monitor import FleetMonitor, Monitor, novelty_reference
from introspect.simulate import SimConfig, simulate


def replay_arrays(runs, columns, n_steps):  # type: ignore[no-untyped-def]
    """(n_runs, n_steps, k) raw samples: each run repeated to n_steps, and times."""
    index = [runs.column(c) for c in columns]
    out = np.empty((len(runs), n_steps, len(columns)))
    for i, run in enumerate(runs):
        raw = run.raw[:, index]
        reps = -(-n_steps // len(run))
        out[i] = np.tile(raw, (reps, 1))[:n_steps]
    return out


BLOCK = 10
"""Steps each fleet takes in turn when several are timed together."""


def bench_fleets(model, reference, configurations, n_robots, n_steps):  # type: ignore[no-untyped-def]
    """Updates per second of each (data, hazard) configuration, timed in turns.

    The fleets take ``BLOCK`` steps each in turn, so a change in the shared machine's pace
    falls on all of them alike; the rate is ``n_robots`` over the median step time.
    """
    fleets = []
    for data, hazard in configurations:
        fleet = FleetMonitor(model, n_robots, reference=reference, hazard=hazard)
        rows = np.arange(n_robots) % data.shape[0]
        for s in range(fleet.window + 5):  # fill the windows (numba loads its cache here)
            fleet.update(data[rows, s], 0.2 * s)
        fleets.append((fleet, data, rows, []))
    start = fleets[0][0].window + 5
    for block in range(start, start + n_steps, BLOCK):
        for fleet, data, rows, times in fleets:
            for s in range(block, min(block + BLOCK, start + n_steps)):
                t0 = time.perf_counter()
                fleet.update(data[rows, s], 0.2 * s)
                times.append(time.perf_counter() - t0)
    return [n_robots / float(np.median(times)) for *_, times in fleets]


def bench_naive(model, data, n_robots, n_steps):  # type: ignore[no-untyped-def]
    """One robot at a time in numpy: window_features, normalise, classify, filter step."""
    spec = model.features_.spec_
    c, k = spec.window, data.shape[2]
    a = model.params_.transmat
    frames = model.params_.emissionprob.T
    m = model.map_.n_evidence
    rows = np.arange(n_robots) % data.shape[0]
    beliefs = np.tile(frames[m] * model.params_.startprob, (n_robots, 1))
    buffers = np.zeros((n_robots, c, k))
    index = range(k)
    count = 0
    start = None
    for s in range(c + 5 + n_steps):
        if s == c + 5:
            start = time.perf_counter()
        for r in range(n_robots):
            buffers[r, :-1] = buffers[r, 1:]
            buffers[r, -1] = data[rows[r], s]
            if s + 1 < c:
                continue
            f = window_features(buffers[r], index, spec)
            e = int(model.map_.classify(model.features_.normalise(f))[0])
            b = (beliefs[r] @ a) * frames[e]
            beliefs[r] = b / b.sum()
            count += 1
    assert start is not None
    return n_robots * n_steps / (time.perf_counter() - start)


PASSES = 5
"""Single-robot replays per configuration, the configurations in turns; each reports its
pass with the lowest median (the shared machine's pace changes between passes)."""


def bench_singles(model, reference, runs, configurations):  # type: ignore[no-untyped-def]
    """Per-update times of one robot for each (columns, hazard), and the run replayed."""
    run = max(runs, key=len)
    monitors = []
    for columns, hazard in configurations:
        monitor = Monitor(model, reference=reference, hazard=hazard)
        raw = run.raw[:, [runs.column(col) for col in columns]]
        for i in range(20):
            monitor.update(raw[i], float(run.t[i]))
        monitors.append((monitor, raw, []))
    for _ in range(PASSES):
        for monitor, raw, passes in monitors:
            monitor.reset()
            times = np.empty(len(run))
            for i in range(len(run)):
                t0 = time.perf_counter()
                monitor.update(raw[i], float(run.t[i]))
                times[i] = time.perf_counter() - t0
            passes.append(times)
    return [min(passes, key=np.median) for *_, passes in monitors], run


def bench_fields(hazard, runs, n_robots):  # type: ignore[no-untyped-def]
    """The hazard's raw fields of n_robots windows: the compiled kernel against numpy.

    The windows are the simulated runs' own (robot r's in run r mod 58, at a sample that
    moves with r).
    The peer evaluates each field's numpy definition (``HazardField.function()``, as the
    tracker did before the kernel). Returns (kernel s, numpy s, largest difference).
    """
    spec = hazard.spec_
    fields = [f for f in spec.fields if f.agg not in RING_AGGREGATIONS]
    read = list(dict.fromkeys(c for f in fields for c in f.columns))
    row_of = {c: j for j, c in enumerate(read)}
    w = max(f.window for f in fields)
    windows = np.empty((n_robots, len(read), w))
    for r in range(n_robots):
        run = runs[r % len(runs)]
        end = w + (7 * r) % (len(run) - w + 1)
        windows[r] = run.raw[end - w : end, [runs.column(c) for c in read]].T
    program = _FieldProgram.of(fields, row_of)
    ours = np.empty((n_robots, len(fields)))
    peer = np.empty_like(ours)
    functions = [(f.function(), [row_of[c] for c in f.columns], f.window) for f in fields]

    def kernel() -> None:
        program.values(windows, ours)

    def numpy_fields() -> None:
        for k, (func, rows, width) in enumerate(functions):
            peer[:, k] = func(*(windows[:, j, w - width :] for j in rows))

    times = [best_of_5(call, max(1, 2000 // n_robots)) for call in (kernel, numpy_fields)]
    return times[0], times[1], float(np.abs(ours - peer).max())


def best_of_5(call, reps: int) -> float:  # type: ignore[no-untyped-def]
    """Seconds per call: the fastest of 5 rounds of ``reps`` calls, after one to warm up."""
    call()
    best = math.inf
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(reps):
            call()
        best = min(best, (time.perf_counter() - start) / reps)
    return best


def bench_hmmlearn(model, runs, run):  # type: ignore[no-untyped-def]
    """hmmlearn's filter over the model's own frames (items × field levels).

    hmmlearn has no field levels, so its HMM is given our frames through its documented
    extension point (``_compute_likelihood`` / ``_compute_log_likelihood``): the
    observations are step indices and the frame of step t is row t of
    ``θ[e_t] · frame_weights``, which is what the monitor filters.
    """
    from hmmlearn.hmm import CategoricalHMM

    class FramesHMM(CategoricalHMM):  # type: ignore[misc]
        frames: np.ndarray

        def _compute_likelihood(self, X):  # type: ignore[no-untyped-def]
            return self.frames[X[:, 0]]

        def _compute_log_likelihood(self, X):  # type: ignore[no-untyped-def]
            with np.errstate(divide="ignore"):
                return np.log(self.frames[X[:, 0]])

    p = model.params_
    sub = runs.subset([run.id])
    ladders = model.ladders(sub)
    evidence = model.evidence_items(ladders)
    wrapped, _ = wrap_histories(evidence, ladders.lengths, model.map_.n_evidence)
    frames = p.emissionprob.T[wrapped]
    weights = model.frame_weights(ladders, wrapped)
    if weights is not None:
        frames = frames * weights
    hmm = FramesHMM(n_components=p.n_states, init_params="", params="")
    hmm.n_features = frames.shape[0]
    hmm.startprob_ = p.startprob
    hmm.transmat_ = p.transmat
    hmm.emissionprob_ = np.full((p.n_states, frames.shape[0]), 1.0 / frames.shape[0])
    hmm.frames = frames
    history = np.arange(frames.shape[0] - 1).reshape(-1, 1)  # e_start, e_1..e_T
    last = None
    start = time.perf_counter()
    for t in range(2, history.shape[0] + 1):
        last = hmm.predict_proba(history[:t])[-1]
    per_update = (time.perf_counter() - start) / (history.shape[0] - 1)
    return per_update, last


def main() -> None:
    print(f"machine: {platform.machine()} {platform.processor() or ''} ".strip())
    print(f"python {platform.python_version()}, numpy {np.__version__}, one thread")
    config = SimConfig(
        log_commands=True, ring_sectors=12, log_ground_speed=True, log_ground_velocity=True
    )
    runs = simulate(58, seed=1, config=config, n_jobs=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = BehaviourModel(random_state=1, peak_exponent=0.75).fit(runs)
    print(f"model: |Ψ| = {model.params_.n_states} states, |ξ| = {model.map_.n_evidence} items")
    reference = novelty_reference(model, runs)
    hazard = FailureHazard(spec=navigation_hazard_spec(), random_state=1).fit(model, runs)
    ring_hazard = FailureHazard(spec=navigation_hazard_spec(ring=True), random_state=1)
    ring_hazard.fit(model, runs)
    print(f"hazard: {hazard.n_features_in_} features; ring hazard {ring_hazard.n_features_in_}")
    pair = label_hazards(model, runs)
    tree_pair = label_hazards(model, runs, classifier="trees")
    fewer_trees = label_hazards(model, runs, classifier="trees", **FEWER_TREES)
    slide_trees = label_hazards(model, runs, SLIDE_SPEC, classifier="trees", **FEWER_TREES)
    columns = FleetMonitor(model, 1, reference=reference).columns
    data = replay_arrays(runs, columns, 260)
    hazard_columns = FleetMonitor(model, 1, reference=reference, hazard=hazard).columns
    hazard_data = replay_arrays(runs, hazard_columns, 260)
    ring_columns = FleetMonitor(model, 1, reference=reference, hazard=ring_hazard).columns
    ring_data = replay_arrays(runs, ring_columns, 260)
    pair_columns = FleetMonitor(model, 1, reference=reference, hazard=pair).columns
    pair_data = replay_arrays(runs, pair_columns, 260)
    slide_columns = FleetMonitor(model, 1, reference=reference, hazard=slide_trees).columns
    slide_data = replay_arrays(runs, slide_columns, 260)

    print(f"\nmany robots updated together (FleetMonitor.update; in turns of {BLOCK} steps)")
    print(
        f"{'robots':>8} {'ours (updates/s)':>18} {'with hazard':>12} {'ring hazard':>12} "
        f"{'two hazards':>12} {'two of trees':>13} {'fewer trees':>12} {'slide trees':>12} "
        f"{'naive loop':>12} {'ratio':>7}"
    )
    for n_robots, steps in ((100, 200), (1000, 100), (10000, 30)):
        configurations = [
            (data, None),
            (hazard_data, hazard),
            (ring_data, ring_hazard),
            (pair_data, pair),
            (pair_data, tree_pair),
            (pair_data, fewer_trees),
            (slide_data, slide_trees),
        ]
        rates = bench_fleets(model, reference, configurations, n_robots, steps)
        ours, with_hazard, with_ring, with_pair, with_trees, with_fewer, with_slide = rates
        naive_robots = min(n_robots, 200)
        naive = bench_naive(model, data, naive_robots, 10)
        print(
            f"{n_robots:>8} {ours:>18,.0f} {with_hazard:>12,.0f} {with_ring:>12,.0f} "
            f"{with_pair:>12,.0f} {with_trees:>13,.0f} {with_fewer:>12,.0f} {with_slide:>12,.0f} "
            f"{naive:>12,.0f} {ours / naive:>6.0f}x"
        )

    warm = model.features_.spec_.window
    singles = (
        ("", columns, None),
        (" with the hazard", hazard_columns, hazard),
        (" with the ring hazard", ring_columns, ring_hazard),
        (" with a hazard per failure label", pair_columns, pair),
        (" with a hazard per failure label, of trees", pair_columns, tree_pair),
        (" with a hazard per failure label, of fewer trees", pair_columns, fewer_trees),
        (" with the same on the slide spec", slide_columns, slide_trees),
    )
    all_times, run = bench_singles(model, reference, runs, [(c, h) for _, c, h in singles])
    for (name, _, _), times in zip(singles, all_times, strict=True):
        live = times[warm - 1 :]
        print(
            f"\none robot{name} (Monitor.update, a Belief per sample), run of {len(run)} "
            f"samples, the fastest of {PASSES} passes in turns"
        )
        print(
            f"  mean {live.mean() * 1e6:.0f} µs, median {np.median(live) * 1e6:.0f} µs, "
            f"p99 {np.quantile(live, 0.99) * 1e6:.0f} µs per update"
        )
    live = all_times[0][warm - 1 :]
    per_update, last = bench_hmmlearn(model, runs, run)
    monitor = Monitor(model, reference=reference)
    raw = run.raw[:, [runs.column(col) for col in columns]]
    for i in range(len(run)):
        belief = monitor.update(raw[i], float(run.t[i]))
    agree = float(np.abs(np.asarray(belief.probabilities) - last).max())
    print(
        f"\nhmmlearn predict_proba on the growing prefix: {per_update * 1e6:.0f} µs per update "
        f"(HMM only; {per_update / live.mean():.1f}x one robot without a hazard); final "
        f"beliefs differ by {agree:.1e}"
    )

    n_fields = sum(f.agg not in RING_AGGREGATIONS for f in hazard.spec_.fields)
    print(f"\nthe hazard's raw fields of a window per robot ({n_fields} fields, best of 5)")
    print(f"{'robots':>8} {'kernel':>12} {'numpy':>12} {'ratio':>7} {'largest difference':>19}")
    for n_robots in (1, 1000):
        kernel, numpy_fields, diff = bench_fields(hazard, runs, n_robots)
        print(
            f"{n_robots:>8} {kernel * 1e6:>9.1f} µs {numpy_fields * 1e6:>9.1f} µs "
            f"{numpy_fields / kernel:>6.1f}x {diff:>19.1e}"
        )

    print("\nthe trees of one hazard alone (400 trees of 31 leaves, best of 5)")
    print(
        f"{'robots':>8} {'kernel':>12} {'scikit-learn':>13} {'ratio':>7} {'largest difference':>19}"
    )
    for n_robots in (1, 1000):
        kernel, peer, diff = bench_trees(tree_pair[0], model, runs, n_robots)
        print(
            f"{n_robots:>8} {kernel * 1e6:>9.1f} µs {peer * 1e6:>10.1f} µs "
            f"{peer / kernel:>6.1f}x {diff:>19.1e}"
        )


FEWER_TREES = {"n_trees": 100, "max_leaf_nodes": 63, "learning_rate": 0.2}
"""The fleet's smaller tree pair: a quarter of the default trees, each with twice the
leaves and four times the rate, for the 100k updates/s target
(``benchmarks/failure_prediction.py --tree-settings 100 63 0.2`` measures what they
flag)."""


SLIDE_SPEC = navigation_hazard_spec(ring=True, ground=True, ground_velocity=True)
"""The spec of ``introspect hazard --spec navigation-slide``."""


def label_hazards(model, runs, spec=None, **settings):  # type: ignore[no-untyped-def]
    """A hazard per failure label (``collision``, ``stuck``) with ``spec`` (default the
    navigation spec) and ``settings`` (the library's defaults otherwise)."""
    spec = navigation_hazard_spec() if spec is None else spec
    return [
        FailureHazard(failure_labels=[label], spec=spec, random_state=1, **settings).fit(
            model, runs
        )
        for label in ("collision", "stuck")
    ]


def bench_trees(hazard, model, runs, n_robots):  # type: ignore[no-untyped-def]
    """The trees' log-odds of n_robots feature rows: our kernel against scikit-learn's.

    scikit-learn's classifier is fitted on the hazard's own training rows with the
    hazard's settings and seed, so it holds the same trees (checked: the values agree).
    """
    from sklearn.ensemble import HistGradientBoostingClassifier

    features, targets = hazard.features(model, runs), hazard.targets(model, runs)
    x = np.concatenate([features[k][targets[k][1]] for k in features])
    y = np.concatenate([targets[k][0][targets[k][1]] for k in features])
    peer = HistGradientBoostingClassifier(
        max_iter=hazard.n_trees, learning_rate=hazard.learning_rate,
        max_leaf_nodes=hazard.max_leaf_nodes, min_samples_leaf=hazard.min_samples_leaf,
        early_stopping=False, random_state=int(np.random.default_rng(1).integers(2**31 - 1)),
    ).fit(x, y)  # fmt: skip
    rows = np.concatenate(list(features.values()))
    rows = rows[(np.arange(n_robots) * 37) % rows.shape[0]]
    calls = (lambda: hazard.trees_.decision(rows), lambda: peer.decision_function(rows))
    times = [best_of_5(call, max(1, 200 // n_robots)) for call in calls]
    diff = float(np.abs(hazard.trees_.decision(rows) - peer.decision_function(rows)).max())
    return times[0], times[1], diff


if __name__ == "__main__":
    main()
