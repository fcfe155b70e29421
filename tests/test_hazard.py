"""The failure hazard: live equals batch, determinism, files, kernels against brute force,
and that it ranks the windows before a failure above normal running."""

from __future__ import annotations

import argparse
import copy
import io
import json
import math
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rich.console import Console
from sklearn.metrics import roc_auc_score

from introspect import _cli_monitor, _hazard_kernels
from introspect.alarms import (
    CALIBRATION_MIN_ALLOWED_FALSE_ALARMS,
    JointChoice,
    hold_alarms,
    score_alarms,
)
from introspect.errors import (
    ConfigError,
    ConvergenceWarning,
    InputError,
    ModelFileError,
    NotFittedError,
)
from introspect.hazard import (
    HAZARD_AGGREGATIONS,
    RING_AGGREGATIONS,
    SLIDE_AGGREGATIONS,
    FailureHazard,
    HazardField,
    HazardSpec,
    LabelCount,
    StallTimer,
    _FieldProgram,
    _model_view,
    _ring_groups,
    _slide_groups,
    calibrate_hazards,
    failure_targets,
    hinge_basis,
    label_entries,
    label_timers,
    load_hazard,
    model_digest,
    navigation_hazard_spec,
    ring_excess,
    ring_field,
    save_hazard,
    slide_excess,
    slide_field,
    stall_timer,
)
from introspect.labels import NOMARK
from introspect.logs import write_logs
from introspect.model import BehaviourModel
from introspect.modelfile import save_model
from introspect.monitor import FleetMonitor, Monitor, hazard_name, novelty_reference
from introspect.simulate import FaultConfig, SimConfig, simulate
from introspect.trajectories import Trajectories, Trajectory

N_TRAIN = 18


@pytest.fixture(scope="module")
def runs() -> Trajectories:
    # with the velocity commands, which the navigation hazard spec compares with the motion,
    # a 12-sector range ring, the ground speed and the ground velocity (the ring, ground and
    # slide specs read them; the others ignore them); the four fault kinds before wheel
    # slip, whose runs here hold both collisions and stuck robots
    faults = FaultConfig(rate=0.5, kinds=("laser", "runaway", "pusher", "blocker"))
    config = SimConfig(
        failure_rate=0.12,
        faults=faults,
        log_commands=True,
        ring_sectors=12,
        log_ground_speed=True,
        log_ground_velocity=True,
    )
    return simulate(n_runs=26, seed=7, config=config, n_jobs=2)


@pytest.fixture(scope="module")
def train(runs: Trajectories) -> Trajectories:
    return runs.subset(range(N_TRAIN))


@pytest.fixture(scope="module")
def held_out(runs: Trajectories) -> Trajectories:
    return runs.subset(range(N_TRAIN, len(runs)))


@pytest.fixture(scope="module")
def model(train: Trajectories) -> BehaviourModel:
    return BehaviourModel(map_dim=12, random_state=0).fit(train)


@pytest.fixture(scope="module")
def hazard(model: BehaviourModel, train: Trajectories) -> FailureHazard:
    # a small training set: stronger regularisation than the default generalises better
    return FailureHazard(spec=navigation_hazard_spec(), C=0.03, random_state=0).fit(model, train)


TREES = {"n_trees": 60, "max_leaf_nodes": 15, "min_samples_leaf": 20}
"""Trees small enough for the test's few runs."""


@pytest.fixture(scope="module")
def tree_hazard(model: BehaviourModel, train: Trajectories) -> FailureHazard:
    spec = navigation_hazard_spec()
    return FailureHazard(spec=spec, classifier="trees", random_state=0, **TREES).fit(model, train)


@pytest.fixture(scope="module")
def ground_hazard(model: BehaviourModel, train: Trajectories) -> FailureHazard:
    spec = navigation_hazard_spec(ground=True)
    return FailureHazard(spec=spec, C=0.03, random_state=0).fit(model, train)


@pytest.fixture(scope="module")
def slide_hazard(model: BehaviourModel, train: Trajectories) -> FailureHazard:
    spec = navigation_hazard_spec(ring=True, ground=True, ground_velocity=True)
    return FailureHazard(spec=spec, C=0.03, random_state=0).fit(model, train)


@pytest.fixture(scope="module")
def after_hazard(model: BehaviourModel, train: Trajectories) -> FailureHazard:
    # the navigation spec's timers and two restarted only once the belief leaves search:
    # at once, and after 15 windows (3 s) in a row out of it
    base = navigation_hazard_spec()
    after = StallTimer("goal_dist", 0.3, "search", reset_after=True)
    settled = StallTimer("goal_dist", 0.3, "search", reset_after=True, settle=15)
    spec = HazardSpec(base.fields, (*base.stall, after, settled), base.counts, base.deadlines)
    return FailureHazard(spec=spec, C=0.03, random_state=0).fit(model, train)


@pytest.fixture(scope="module")
def ring_hazard(model: BehaviourModel, train: Trajectories) -> FailureHazard:
    spec = navigation_hazard_spec(ring=True)
    return FailureHazard(spec=spec, C=0.03, random_state=0).fit(model, train)


@pytest.fixture(scope="module")
def nearest_hazard(model: BehaviourModel, train: Trajectories) -> FailureHazard:
    # ring fields of one sample only: the ring's excess has no step to hold
    nearest = HazardField(
        "ring_nearest",
        "ring_nearest",
        ("x", "y", "theta", *(f"ring_{k}" for k in range(12))),
        1,
        tuple(np.linspace(0.0, 2.0 * math.pi, 12, endpoint=False)),
    )
    spec = HazardSpec(fields=(nearest,))
    return FailureHazard(spec=spec, C=0.03, random_state=0).fit(model, train)


def _raw(runs: Trajectories, run: Trajectory, columns: tuple[str, ...]) -> np.ndarray:
    return run.raw[:, [runs.column(c) for c in columns]]


def _without_columns(runs: Trajectories, prefix: str) -> Trajectories:
    """The same runs without the raw columns whose names start with ``prefix``."""
    columns = [c for c in runs.columns if not c.startswith(prefix)]
    keep = [runs.column(c) for c in columns]
    return Trajectories(
        tuple(Trajectory(r.id, r.t, r.raw[:, keep], r.labels, r.truth) for r in runs),
        tuple(columns),
        runs.label_set,
        runs.rate_hz,
    )


# ------------------------------------------------------------------ live == batch


@pytest.mark.parametrize(
    "which",
    [
        "hazard",
        "ring_hazard",
        "nearest_hazard",
        "ground_hazard",
        "slide_hazard",
        "tree_hazard",
        "after_hazard",
    ],
)
def test_live_hazard_equals_the_batch_computation(
    model: BehaviourModel, which: str, held_out: Trajectories, request: pytest.FixtureRequest
) -> None:
    hazard = request.getfixturevalue(which)
    batch = hazard.predict(model, held_out)
    c = model.features_.spec_.window
    reference = novelty_reference(model, held_out)
    monitor = Monitor(model, reference=reference, hazard=hazard)
    assert set(hazard.spec_.raw_columns) <= set(monitor.columns)
    for run in held_out:
        raw = _raw(held_out, run, monitor.columns)
        live = [monitor.update(raw[i], float(run.t[i])) for i in range(len(run))]
        monitor.finish()  # resets, so the next run starts afresh
        assert all(b.hazard == 0.0 for b in live[: c - 1])  # warming up
        values = np.array([b.hazard for b in live[c - 1 :]], dtype=np.float64)
        assert values.shape == batch[run.id].shape
        np.testing.assert_allclose(values, batch[run.id], rtol=0, atol=1e-10)
        assert values.min() > 0.0
        assert values.max() < 1.0


@pytest.mark.parametrize(
    "which",
    ["hazard", "ring_hazard", "slide_hazard", "per_label_one_spec", "tree_hazard", "after_hazard"],
)
def test_fleet_hazard_with_interleaved_robots_equals_batch(
    model: BehaviourModel, which: str, held_out: Trajectories, request: pytest.FixtureRequest
) -> None:
    value = request.getfixturevalue(which)
    hazards = list(value) if isinstance(value, tuple) else [value]
    batch = [h.predict(model, held_out) for h in hazards]
    chosen = list(held_out)[:4]
    fleet = FleetMonitor(
        model, len(chosen), reference=novelty_reference(model, held_out), hazard=hazards
    )
    # two hazards of one spec: the second follows the first, through robot subsets too
    assert (fleet._trackers[-1].lead is not None) == (len(hazards) == 2)
    raws = [_raw(held_out, r, fleet.columns) for r in chosen]
    c = model.features_.spec_.window
    got: list[list[np.ndarray]] = [[] for _ in chosen]
    step = [0] * len(chosen)
    rng = np.random.default_rng(3)
    while any(step[j] < len(chosen[j]) for j in range(len(chosen))):
        live = [j for j in range(len(chosen)) if step[j] < len(chosen[j])]
        robots = sorted(rng.choice(live, size=rng.integers(1, len(live) + 1), replace=False))
        samples = np.array([raws[j][step[j]] for j in robots])
        times = [float(chosen[j].t[step[j]]) for j in robots]
        beliefs = fleet.update(samples, times, robots)
        assert beliefs.hazards is not None
        for row, j in enumerate(robots):
            got[j].append(beliefs.hazards[row].copy())
            step[j] += 1
    for j, run in enumerate(chosen):
        values = np.array(got[j])[c - 1 :]
        for k in range(len(hazards)):
            np.testing.assert_allclose(values[:, k], batch[k][run.id], rtol=0, atol=1e-10)


@pytest.fixture(scope="module")
def per_label(model: BehaviourModel, train: Trajectories) -> tuple[FailureHazard, FailureHazard]:
    """One hazard per failure label, each with its own horizon and spec."""
    collision = FailureHazard(
        horizon_s=5.0, lead_s=0.0, failure_labels=["collision"], spec=navigation_hazard_spec(),
        C=0.03, random_state=0,
    ).fit(model, train)  # fmt: skip
    stuck = FailureHazard(
        horizon_s=20.0, lead_s=0.0, failure_labels=["stuck"],
        spec=navigation_hazard_spec(ring=True), C=0.03, random_state=0,
    ).fit(model, train)  # fmt: skip
    return collision, stuck


@pytest.fixture(scope="module")
def per_label_one_spec(
    model: BehaviourModel, train: Trajectories, per_label: tuple[FailureHazard, FailureHazard]
) -> tuple[FailureHazard, FailureHazard]:
    """One hazard per failure label with the same spec: the second follows the first."""
    stuck = FailureHazard(
        horizon_s=20.0, lead_s=0.0, failure_labels=["stuck"], spec=navigation_hazard_spec(),
        C=0.03, random_state=0,
    ).fit(model, train)  # fmt: skip
    return per_label[0], stuck


@pytest.mark.parametrize("pair", ["per_label", "per_label_one_spec"])
def test_a_fleet_with_a_hazard_per_failure_label_reports_each_as_it_alone_would(
    model: BehaviourModel,
    pair: str,
    held_out: Trajectories,
    request: pytest.FixtureRequest,
) -> None:
    per_label: tuple[FailureHazard, FailureHazard] = request.getfixturevalue(pair)
    collision, stuck = per_label
    reference = novelty_reference(model, held_out)
    fleet = FleetMonitor(model, 3, reference=reference, hazard=[collision, stuck])
    assert fleet.hazard_names == ("collision", "stuck")
    # the ring columns only the stuck hazard reads come after the model's and the first's
    assert fleet.columns == tuple(
        dict.fromkeys(
            (*model.features_.spec_.raw_columns, *collision.spec_.raw_columns,
             *stuck.spec_.raw_columns)
        )
    )  # fmt: skip
    assert any(c.startswith("ring_") for c in fleet.columns) == (pair == "per_label")
    # a second hazard of the same spec reads the first's state instead of keeping its own
    lead, second = fleet._trackers
    assert lead.lead is None
    assert second.lead is (lead if pair == "per_label_one_spec" else None)
    chosen = list(held_out)[:3]
    batch = [h.predict(model, held_out.subset([r.id for r in chosen])) for h in per_label]
    raws = [_raw(held_out, r, fleet.columns) for r in chosen]
    c = model.features_.spec_.window
    got: list[list[np.ndarray]] = [[] for _ in chosen]
    for i in range(max(len(r) for r in chosen)):
        robots = [j for j, r in enumerate(chosen) if i < len(r)]
        beliefs = fleet.update(
            np.array([raws[j][i] for j in robots]), [float(chosen[j].t[i]) for j in robots], robots
        )
        assert beliefs.hazards is not None
        assert beliefs.hazard is not None
        assert beliefs.hazards.shape == (len(robots), 2)
        np.testing.assert_array_equal(beliefs.hazard, beliefs.hazards.max(axis=1))
        for row, j in enumerate(robots):
            got[j].append(beliefs.hazards[row])
        one = fleet.belief(beliefs, 0)
        assert one.hazards is not None
        assert list(one.hazards) == ["collision", "stuck"]
        assert one.hazard == max(one.hazards.values())
        assert one.to_dict()["hazards"] == one.hazards
    for j, run in enumerate(chosen):
        values = np.array(got[j])[c - 1 :]
        for k in range(len(fleet.hazard_names)):
            np.testing.assert_allclose(values[:, k], batch[k][run.id], rtol=0, atol=1e-10)
        # the two hazards differ, so each column is its own hazard's, not a copy
        assert np.abs(values[:, 0] - values[:, 1]).max() > 1e-3


def test_a_tracker_follows_only_a_lead_of_its_state_and_only_in_step(
    model: BehaviourModel,
    per_label: tuple[FailureHazard, FailureHazard],
    per_label_one_spec: tuple[FailureHazard, FailureHazard],
    held_out: Trajectories,
) -> None:
    collision, ring_stuck = per_label
    _, stuck = per_label_one_spec
    fleet = FleetMonitor(model, 1, hazard=[collision, ring_stuck])
    columns = fleet.columns
    lead = collision.tracker(model, 1, columns)
    with pytest.raises(ConfigError, match="only follow a lead tracker of the same model, spec"):
        ring_stuck.tracker(model, 1, columns).follow(lead)
    with pytest.raises(ConfigError, match="same model, spec"):
        stuck.tracker(model, 2, columns).follow(lead)  # another fleet size
    follower = stuck.tracker(model, 1, columns)
    follower.follow(lead)
    with pytest.raises(ConfigError, match="same model, spec"):
        stuck.tracker(model, 1, columns).follow(follower)  # a follower leads no one
    run = next(iter(held_out))
    sample = _raw(held_out, run, columns)[:1]
    idx, t = np.array([0]), np.array([0.0])
    n_states = model.params_.n_states
    args = (np.array([False]), np.zeros((0, n_states)), np.zeros((0, 0)), np.zeros(0))
    with pytest.raises(ConfigError, match="once after each update of its lead; the lead has had 0"):
        follower.update(idx, t, sample, *args)
    lead.update(idx, t, sample, *args)
    follower.update(idx, t, sample, *args)
    lead.update(idx, t, sample, *args)
    lead.update(idx, t, sample, *args)
    with pytest.raises(ConfigError, match="the lead has had 2"):
        follower.update(idx, t, sample, *args)
    # the same robots as the lead, or an error rather than another robot's state
    pair = collision.tracker(model, 2, columns)
    second = stuck.tracker(model, 2, columns)
    second.follow(pair)
    two = np.vstack([sample, sample])
    pair.update(np.array([0, 1]), np.zeros(2), two, np.array([False, False]), *args[1:])
    with pytest.raises(ConfigError, match="same robots as its lead"):
        second.update(np.array([1]), t, sample, *args)
    # an update of the lead that fails counts for nothing: the follower stays in step
    third = stuck.tracker(model, 1, columns)
    fresh = collision.tracker(model, 1, columns)
    third.follow(fresh)
    with pytest.raises(IndexError):
        fresh.update(idx, t, sample[:, :1], *args)  # too few columns
    fresh.update(idx, t, sample, *args)
    third.update(idx, t, sample, *args)
    # another model's hazard keeps another state
    other = copy.deepcopy(stuck)
    other.model_digest_ = "0" * 64
    assert follower.shares_state_with(lead)
    follower.hazard = other
    assert not follower.shares_state_with(lead)


def test_a_monitor_refuses_two_hazards_for_the_same_labels_or_a_non_hazard(
    model: BehaviourModel, hazard: FailureHazard, per_label: tuple[FailureHazard, FailureHazard]
) -> None:
    collision, _ = per_label
    assert Monitor(model, hazard=hazard).fleet.hazard_names == ("collision+stuck",)
    with pytest.raises(ConfigError, match=r"same failure labels \(collision\)"):
        Monitor(model, hazard=[collision, collision])
    with pytest.raises(ConfigError, match="must be a FailureHazard"):
        Monitor(model, hazard=[collision, "stuck"])  # type: ignore[list-item]
    with pytest.raises(NotFittedError):
        Monitor(model, hazard=[FailureHazard()])


def test_feature_columns_hold_what_their_names_say(
    model: BehaviourModel, hazard: FailureHazard, held_out: Trajectories
) -> None:
    run = max(held_out, key=len)
    rows = hazard.features(model, held_out.subset([run.id]))[run.id]
    names = hazard.feature_names_
    c = model.features_.spec_.window
    elapsed = np.minimum(run.t[c - 1 :] - run.t[0], hazard.timer_cap)
    np.testing.assert_allclose(rows[:, names.index("elapsed")], elapsed, atol=1e-12)
    for knot in hazard.timer_knots:
        np.testing.assert_allclose(
            rows[:, names.index(f"elapsed>{knot:g}s")], np.maximum(elapsed - knot, 0), atol=1e-12
        )
    mean = run.raw[c - 1 :, held_out.column("laser_mean")]
    np.testing.assert_array_equal(rows[:, names.index("field[laser_mean]")], mean)
    beliefs = [names.index(f"belief[{label}]") for label in hazard.label_names_]
    total = rows[:, beliefs].sum(axis=1) + rows[:, names.index("belief[s_end]")]
    np.testing.assert_allclose(total, 1.0, atol=1e-9)


def test_the_feature_assembly_equals_a_numpy_reference(
    model: BehaviourModel, hazard: FailureHazard
) -> None:
    # random inputs, written out block by block as feature_names_ lists them
    view = _model_view(model, hazard.failure_labels_, hazard.horizons_)
    rng = np.random.default_rng(3)
    n, spec = 40, hazard.spec_
    belief = rng.dirichlet(np.ones(model.params_.n_states), size=n)
    z = rng.normal(0.0, 8.0, size=(n, len(hazard.model_fields_)))
    step, recent = rng.normal(-5.0, 3.0, size=(2, n))
    timers = rng.uniform(0.0, 200.0, size=(n, 1 + len(spec.stall) + len(hazard.label_names_)))
    counts = rng.integers(0, 5, size=(n, len(spec.counts))).astype(float)
    fields = rng.normal(size=(n, len(spec.fields)))
    got = hazard._assemble(view, belief, z, step, recent, timers, counts, fields)

    projected = belief @ view.beliefs
    g = view.n_groups
    groups = projected[:, :g]
    blocks = [groups, np.log(np.clip(projected[:, g:], 0.0, 1.0) + 1e-6)]
    blocks += [np.clip(z, -hazard.z_clip, hazard.z_clip), step[:, None], recent[:, None]]
    capped = np.minimum(timers, hazard.timer_cap)
    blocks.append(hinge_basis(capped, hazard.timer_knots_))
    blocks.append(np.maximum(capped[:, :1] - np.asarray(spec.deadlines), 0.0))
    for j, c in enumerate(spec.counts):
        reached = [counts[:, j] >= k for k in c.at_least]
        blocks += [counts[:, j : j + 1], np.column_stack(reached)]
        labels = [hazard.label_names_.index(d) for d in c.during]
        blocks += [(r * groups[:, d])[:, None] for r in reached for d in labels]
    blocks.append(fields)
    expected = np.column_stack(blocks)
    assert expected.shape == (n, len(hazard.feature_names_))
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
    assert np.any(capped == hazard.timer_cap)  # the caps were reached
    assert np.any(np.abs(z) > hazard.z_clip)


def test_monitor_without_hazard_reports_none(model: BehaviourModel, held_out: Trajectories) -> None:
    monitor = Monitor(model, reference=novelty_reference(model, held_out))
    run = held_out[0]
    raw = _raw(held_out, run, monitor.columns)
    belief = [monitor.update(raw[i], float(run.t[i])) for i in range(12)][-1]
    assert belief.hazard is None
    assert belief.to_dict()["hazard"] is None
    assert belief.hazards is None
    assert belief.to_dict()["hazards"] is None
    assert monitor.columns == model.features_.spec_.raw_columns


def test_monitor_needs_the_hazard_columns(
    model: BehaviourModel, hazard: FailureHazard, held_out: Trajectories
) -> None:
    monitor = Monitor(model, reference=novelty_reference(model, held_out), hazard=hazard)
    run = held_out[0]
    sample = {c: float(run.raw[0, held_out.column(c)]) for c in model.features_.spec_.raw_columns}
    with pytest.raises(InputError, match="laser_mean"):
        monitor.update(sample, 0.0)


def test_a_hazard_of_another_model_is_refused(hazard: FailureHazard, train: Trajectories) -> None:
    other = BehaviourModel(map_dim=12, random_state=1).fit(train)
    assert model_digest(other) != hazard.model_digest_
    with pytest.raises(ConfigError, match="another behaviour model"):
        FleetMonitor(other, 2, hazard=hazard)
    with pytest.raises(ConfigError, match="another behaviour model"):
        hazard.predict(other, train)


# ------------------------------------------------------------------ fit


def test_fit_is_deterministic_by_seed(
    model: BehaviourModel, hazard: FailureHazard, train: Trajectories
) -> None:
    again = FailureHazard(spec=navigation_hazard_spec(), C=0.03, random_state=0).fit(model, train)
    np.testing.assert_array_equal(again.coef_, hazard.coef_)
    np.testing.assert_array_equal(again.mean_, hazard.mean_)
    assert again.intercept_ == hazard.intercept_
    assert again.feature_names_ == hazard.feature_names_
    # a different target gives a different hazard: the comparison is not vacuous
    other = FailureHazard(horizon_s=4.0, spec=navigation_hazard_spec(), C=0.03, random_state=0)
    assert not np.array_equal(other.fit(model, train).coef_, hazard.coef_)


def test_the_target_comes_from_the_observer_labels(
    model: BehaviourModel, hazard: FailureHazard, train: Trajectories
) -> None:
    """Hiding the truth changes nothing; hiding the observer's failure marks does."""
    no_truth = Trajectories(
        tuple(Trajectory(r.id, r.t, r.raw, r.labels) for r in train),
        train.columns,
        train.label_set,
        train.rate_hz,
    )
    fitted = FailureHazard(spec=navigation_hazard_spec(), C=0.03, random_state=0)
    fitted.fit(model, no_truth)
    np.testing.assert_array_equal(fitted.coef_, hazard.coef_)
    unmarked = Trajectories(
        tuple(
            Trajectory(
                r.id,
                r.t,
                r.raw,
                np.where(np.isin(r.labels, ["collision", "stuck"]), NOMARK, r.labels),
            )
            for r in train
        ),
        train.columns,
        train.label_set,
        train.rate_hz,
    )
    with pytest.raises(ConfigError, match="needs runs that fail"):
        FailureHazard(random_state=0).fit(model, unmarked)


def test_bad_settings_are_refused(model: BehaviourModel, train: Trajectories) -> None:
    for bad in (
        {"classifier": "forest"},
        {"n_trees": 0},
        {"n_trees": 2.5},
        {"max_leaf_nodes": 1},
        {"min_samples_leaf": 0},
        {"learning_rate": 0.0},
        {"learning_rate": float("nan")},
        {"learning_rate": 1.5},
    ):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            FailureHazard(**{"classifier": "trees", **bad}).fit(model, train)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="lead_s"):
        FailureHazard(horizon_s=2.0, lead_s=3.0).fit(model, train)
    with pytest.raises(ConfigError, match="timer_knots"):
        FailureHazard(timer_knots=(20.0, 10.0)).fit(model, train)
    with pytest.raises(ConfigError, match="not in the model's label set"):
        FailureHazard(failure_labels=["fall"]).fit(model, train)
    with pytest.raises(NotFittedError):
        FailureHazard().predict(model, train)
    with pytest.raises(ConfigError, match="unknown aggregation"):
        HazardField("x", "median", ("laser_min",))
    with pytest.raises(ConfigError, match="takes 3 column"):
        HazardField("x", "contact_rate", ("laser_min",))


def test_an_unfinished_solver_warns(model: BehaviourModel, train: Trajectories) -> None:
    with pytest.warns(ConvergenceWarning, match="max_iter=1"):
        FailureHazard(max_iter=1, random_state=0).fit(model, train)


# ------------------------------------------------------------------ trees


def test_the_tree_hazard_is_scikit_learns_trees_on_the_hazard_features(
    model: BehaviourModel, tree_hazard: FailureHazard, train: Trajectories, held_out: Trajectories
) -> None:
    """The same rows, targets, settings and seed given to scikit-learn directly."""
    from sklearn.ensemble import HistGradientBoostingClassifier

    features, targets = tree_hazard.features(model, train), tree_hazard.targets(model, train)
    x = np.concatenate([features[k][targets[k][1]] for k in features])
    y = np.concatenate([targets[k][0][targets[k][1]] for k in features])
    assert tree_hazard.n_windows_ == y.shape[0]
    seed = int(np.random.default_rng(0).integers(2**31 - 1))  # as fit draws it from random_state
    reference = HistGradientBoostingClassifier(
        max_iter=60, max_leaf_nodes=15, min_samples_leaf=20, learning_rate=0.05,
        early_stopping=False, random_state=seed,
    ).fit(x, y)  # fmt: skip
    assert tree_hazard.coef_ is None
    assert tree_hazard.trees_ is not None
    assert tree_hazard.trees_.n_trees == 60
    got = tree_hazard.predict(model, held_out)
    rows = tree_hazard.features(model, held_out)
    for k, values in got.items():
        np.testing.assert_allclose(
            values, reference.predict_proba(rows[k])[:, 1], rtol=0, atol=1e-14
        )


def test_the_tree_hazard_ranks_pre_failure_windows_above_normal_ones(
    model: BehaviourModel, tree_hazard: FailureHazard, held_out: Trajectories
) -> None:
    """As the logistic hazard's test: above 0.5 by 3.3 standard errors on held-out runs."""
    auc, _, positives = _auc(tree_hazard, model, held_out)
    negatives = _negatives(tree_hazard, model, held_out)
    assert auc - 3.3 * _auc_standard_error(auc, positives, negatives) > 0.5


def test_tree_fits_are_deterministic_by_seed(
    model: BehaviourModel, tree_hazard: FailureHazard, train: Trajectories, held_out: Trajectories
) -> None:
    spec = navigation_hazard_spec()
    again = FailureHazard(spec=spec, classifier="trees", random_state=0, **TREES).fit(model, train)
    assert again.trees_ is not None
    assert tree_hazard.trees_ is not None
    for name, a in again.trees_.to_arrays().items():
        np.testing.assert_array_equal(a, tree_hazard.trees_.to_arrays()[name])
    # other trees give other values: the comparison is not vacuous
    fewer = FailureHazard(spec=spec, classifier="trees", random_state=0, **{**TREES, "n_trees": 5})
    a = fewer.fit(model, train).predict(model, held_out)
    b = tree_hazard.predict(model, held_out)
    assert any(not np.array_equal(a[k], b[k]) for k in a)


def _assert_same_values_and_bytes(
    hazard: FailureHazard, loaded: FailureHazard, model: Any, runs: Any, tmp_path: Path
) -> None:
    """The loaded hazard (saved in ``tmp_path / "a"``) predicts what the fitted one does,
    and saved again it gives the same bytes."""
    a, b = hazard.predict(model, runs), loaded.predict(model, runs)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    save_hazard(loaded, tmp_path / "b")
    for name in ("hazard.json", "hazard.npz"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_a_tree_hazard_round_trips_and_a_bad_tree_is_refused(
    model: BehaviourModel, tree_hazard: FailureHazard, held_out: Trajectories, tmp_path: Path
) -> None:
    save_hazard(tree_hazard, tmp_path / "a")
    with np.load(tmp_path / "a" / "hazard.npz") as npz:
        assert "coef" not in npz.files
        assert "tree_left" in npz.files
    loaded = load_hazard(tmp_path / "a")
    assert loaded.get_params() | {"spec": None} == tree_hazard.get_params() | {"spec": None}
    _assert_same_values_and_bytes(tree_hazard, loaded, model, held_out, tmp_path)

    shutil.copytree(tmp_path / "a", tmp_path / "cycle")
    with np.load(tmp_path / "a" / "hazard.npz") as npz:
        left = npz["tree_left"].copy()
    left[int(np.flatnonzero(left != -1)[1])] = 0
    _rewrite_npz(tmp_path / "cycle", tree_left=left)
    with pytest.raises(ModelFileError, match=r"hazard\.npz: tree_left must point to later nodes"):
        load_hazard(tmp_path / "cycle")
    # the file says logistic, but holds trees: no weights to read
    shutil.copytree(tmp_path / "a", tmp_path / "said")
    _edit_json(tmp_path / "said", lambda m: m["hyperparameters"].update(classifier="logistic"))
    with pytest.raises(ModelFileError, match="missing array 'coef'"):
        load_hazard(tmp_path / "said")


def test_a_version_1_hazard_file_loads_as_logistic_regression(
    model: BehaviourModel, hazard: FailureHazard, held_out: Trajectories, tmp_path: Path
) -> None:
    folder = save_hazard(hazard, tmp_path / "old")

    def as_version_1(meta: dict[str, Any]) -> None:
        meta["schema_version"] = 1
        for key in ("classifier", "n_trees", "max_leaf_nodes", "learning_rate", "min_samples_leaf"):
            del meta["hyperparameters"][key]

    _edit_json(folder, as_version_1)
    loaded = load_hazard(folder)
    assert loaded.classifier == "logistic"
    assert loaded.trees_ is None
    a, b = hazard.predict(model, held_out), loaded.predict(model, held_out)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    # version 2 must name them
    _edit_json(folder, lambda m: m.update(schema_version=2))
    with pytest.raises(ModelFileError, match="hyperparameters must be exactly"):
        load_hazard(folder)


# ------------------------------------------------------------------ it predicts


def _auc(
    hazard: FailureHazard, model: BehaviourModel, runs: Trajectories
) -> tuple[float, float, int]:
    """AUC of the hazard and of the monitor's own forecast, on the training windows."""
    values = hazard.predict(model, runs)
    targets = hazard.targets(model, runs)
    features = hazard.features(model, runs)
    columns = [
        hazard.feature_names_.index(f"log_p_within[{f},k=10]") for f in hazard.failure_labels_
    ]
    y = np.concatenate([targets[k][0][targets[k][1]] for k in values])
    scores = np.concatenate([values[k][targets[k][1]] for k in values])
    forecast = np.concatenate([features[k][targets[k][1]][:, columns].max(axis=1) for k in values])
    return roc_auc_score(y, scores), roc_auc_score(y, forecast), int(y.sum())


def test_the_hazard_ranks_pre_failure_windows_above_normal_ones(
    model: BehaviourModel, hazard: FailureHazard, train: Trajectories, held_out: Trajectories
) -> None:
    """Windows less than T before a marked failure rank above normal running.

    A random hazard has an AUC of 0.5. On held-out runs the learned hazard's AUC must be
    above 0.5 by more than 3.3 standard errors (Hanley and McNeil's, p < 0.0005 one
    sided) and beat the behaviour model's own forecast P(failure label within 10
    windows), which the hazard is meant to improve on (docs/monitoring.md). The held-out
    set is 8 runs, so its AUC moves with the behaviour model (0.77–0.81 measured).
    """
    auc, _, positives = _auc(hazard, model, train)
    assert positives > 100
    assert auc > 0.9
    auc, forecast_auc, positives = _auc(hazard, model, held_out)
    assert positives > 50
    negatives = _negatives(hazard, model, held_out)
    assert auc - 3.3 * _auc_standard_error(auc, positives, negatives) > 0.5
    assert auc > forecast_auc


def _negatives(hazard: FailureHazard, model: BehaviourModel, runs: Trajectories) -> int:
    targets = hazard.targets(model, runs)
    return int(sum(np.sum(~y[mask].astype(bool)) for y, mask in targets.values()))


def _auc_standard_error(auc: float, n_pos: int, n_neg: int) -> float:
    """Hanley & McNeil (1982), Radiology 143:29, eq. 1."""
    q1, q2 = auc / (2 - auc), 2 * auc * auc / (1 + auc)
    variance = (
        auc * (1 - auc) + (n_pos - 1) * (q1 - auc * auc) + (n_neg - 1) * (q2 - auc * auc)
    ) / (n_pos * n_neg)
    return float(np.sqrt(variance))


# ------------------------------------------------------------------ files


def test_save_load_round_trip(
    model: BehaviourModel, hazard: FailureHazard, held_out: Trajectories, tmp_path: Path
) -> None:
    save_hazard(hazard, tmp_path / "a")
    loaded = load_hazard(tmp_path / "a")
    np.testing.assert_array_equal(loaded.coef_, hazard.coef_)
    np.testing.assert_array_equal(loaded.scale_, hazard.scale_)
    assert loaded.intercept_ == hazard.intercept_
    assert loaded.feature_names_ == hazard.feature_names_
    assert loaded.spec_ == hazard.spec_
    assert loaded.get_params().keys() == hazard.get_params().keys()
    _assert_same_values_and_bytes(hazard, loaded, model, held_out, tmp_path)


def _rewrite_npz(folder: Path, **arrays: np.ndarray) -> None:
    """Replace arrays in hazard.npz and record the new digest, as a consistent forgery."""
    import hashlib

    with np.load(folder / "hazard.npz", allow_pickle=False) as npz:
        data = {k: npz[k] for k in npz.files}
    data.update(arrays)
    buffer = io.BytesIO()
    np.savez(buffer, allow_pickle=True, **data)  # a forgery may hold pickles
    (folder / "hazard.npz").write_bytes(buffer.getvalue())
    meta = json.loads((folder / "hazard.json").read_text())
    meta["npz_sha256"] = hashlib.sha256(buffer.getvalue()).hexdigest()
    (folder / "hazard.json").write_text(json.dumps(meta))


def _edit_json(folder: Path, change: Any) -> None:
    meta = json.loads((folder / "hazard.json").read_text())
    change(meta)
    (folder / "hazard.json").write_text(json.dumps(meta))


CORRUPTIONS = {
    "no folder": (lambda f: shutil.rmtree(f), "not a hazard folder"),
    "no json": (lambda f: (f / "hazard.json").unlink(), "no hazard.json"),
    "no npz": (lambda f: (f / "hazard.npz").unlink(), "no hazard.npz"),
    "json garbage": (lambda f: (f / "hazard.json").write_text("{"), "not valid JSON"),
    "foreign json": (
        lambda f: (f / "hazard.json").write_text('{"format": "something"}'),
        "not an introspect failure-hazard file",
    ),
    "future schema": (
        lambda f: _edit_json(f, lambda m: m.update(schema_version=99)),
        "schema version 99",
    ),
    "truncated npz": (
        lambda f: (f / "hazard.npz").write_bytes((f / "hazard.npz").read_bytes()[:100]),
        "does not match",
    ),
    "npz from another save": (
        lambda f: (f / "hazard.npz").write_bytes((f / "hazard.npz").read_bytes()[::-1]),
        "does not match",
    ),
    "nan weight": (
        lambda f: _rewrite_npz(
            f,
            coef=np.full(
                json.loads((f / "hazard.json").read_text())["feature_names"].__len__(), np.nan
            ),
        ),
        "NaN or infinite",
    ),
    "short weights": (lambda f: _rewrite_npz(f, coef=np.zeros(3)), "shape"),
    "zero scale": (
        lambda f: _rewrite_npz(
            f, scale=np.zeros(len(json.loads((f / "hazard.json").read_text())["feature_names"]))
        ),
        "scale must be positive",
    ),
    "pickled array": (
        lambda f: _rewrite_npz(f, coef=np.array([object()], dtype=object)),
        "unreadable",
    ),
    "feature names changed": (
        lambda f: _edit_json(f, lambda m: m["feature_names"].reverse()),
        "feature names do not follow",
    ),
    "unknown setting": (
        lambda f: _edit_json(f, lambda m: m["hyperparameters"].update(extra=1)),
        "hyperparameters must be exactly",
    ),
    "bad setting": (
        lambda f: _edit_json(f, lambda m: m["hyperparameters"].update(horizon_s=-1)),
        "horizon_s",
    ),
    "bad digest": (
        lambda f: _edit_json(f, lambda m: m.update(model_digest=3)),
        "model_digest",
    ),
    "failure label outside the labels": (
        lambda f: _edit_json(f, lambda m: m.update(failure_labels=["fall"])),
        "failure labels",
    ),
    "bad spec": (
        lambda f: _edit_json(f, lambda m: m["spec"]["fields"][0].update(agg="nope")),
        "unknown aggregation",
    ),
}


@pytest.mark.parametrize("name", list(CORRUPTIONS))
def test_a_bad_hazard_file_is_refused(hazard: FailureHazard, tmp_path: Path, name: str) -> None:
    folder = save_hazard(hazard, tmp_path / "h")
    corrupt, message = CORRUPTIONS[name]
    corrupt(folder)
    with pytest.raises(ModelFileError, match=message):
        load_hazard(folder)


# ------------------------------------------------------------------ command line


class _Ui:
    def __init__(self) -> None:
        self.buffer = io.StringIO()
        self.err = Console(file=self.buffer, highlight=False, soft_wrap=True, width=400)
        self.out_buffer = io.StringIO()
        self.out = Console(file=self.out_buffer)

    verbose = False

    def info(self, message: str) -> None:
        self.out.print(message)

    def detail(self, message: str) -> None:
        if self.verbose:
            self.out.print(message)


def _monitor_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    _cli_monitor.add_parser(parser.add_subparsers(), [])
    return parser.parse_args(["monitor", *argv])


def test_cli_monitor_prints_the_hazard(
    model: BehaviourModel,
    hazard: FailureHazard,
    held_out: Trajectories,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    save_model(model, tmp_path / "model")
    save_hazard(hazard, tmp_path / "hazard")
    run = held_out[0]
    write_logs(held_out.subset([run.id]), tmp_path / "run.parquet")
    write_logs(held_out, tmp_path / "reference.parquet")
    ui = _Ui()
    args = _monitor_args(
        str(tmp_path / "model"),
        "--input",
        str(tmp_path / "run.parquet"),
        "--reference",
        str(tmp_path / "reference.parquet"),
        "--hazard",
        str(tmp_path / "hazard"),
        "--hazard-threshold",
        "0.0",
    )
    assert _cli_monitor.cmd(args, ui) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert len(lines) == len(run)
    c = model.features_.spec_.window
    printed = np.array([line["hazard"] for line in lines[c - 1 :]], dtype=np.float64)
    np.testing.assert_allclose(printed, hazard.predict(model, held_out)[run.id], atol=1e-10)
    assert "failure hazard" in ui.buffer.getvalue()

    (tmp_path / "hazard" / "hazard.npz").write_bytes(b"not a zip")
    ui = _Ui()
    assert _cli_monitor.cmd(args, ui) == 2
    message = ui.buffer.getvalue().strip().splitlines()
    assert len(message) == 1
    assert message[0].startswith("error: ")
    assert "hazard.npz" in message[0]


def test_cli_monitor_takes_a_hazard_per_failure_label_with_its_own_threshold(
    model: BehaviourModel,
    per_label: tuple[FailureHazard, FailureHazard],
    held_out: Trajectories,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    save_model(model, tmp_path / "model")
    for h in per_label:
        save_hazard(h, tmp_path / h.failure_labels_[0])
    run = held_out[0]
    write_logs(held_out.subset([run.id]), tmp_path / "run.parquet")
    batch = [h.predict(model, held_out)[run.id] for h in per_label]
    base = [str(tmp_path / "model"), "--input", str(tmp_path / "run.parquet")]
    base += ["--hazard", str(tmp_path / "collision"), "--hazard", str(tmp_path / "stuck")]
    # the collision hazard's threshold above anything it reaches, the stuck one's below
    high = float(batch[0].max()) + 1e-6
    low = float(batch[1].min()) - 1e-6
    ui = _Ui()
    args = _monitor_args(*base, "--hazard-threshold", str(high), "--hazard-threshold", str(low))
    assert _cli_monitor.cmd(args, ui) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    c = model.features_.spec_.window
    for k, name in enumerate(("collision", "stuck")):
        printed = np.array([line["hazards"][name] for line in lines[c - 1 :]], dtype=np.float64)
        np.testing.assert_allclose(printed, batch[k], atol=1e-10)
    warnings_ = [x for x in ui.buffer.getvalue().splitlines() if "failure hazard" in x]
    assert len(warnings_) == 1
    assert "failure hazard (stuck)" in warnings_[0]
    stuck = np.concatenate([np.zeros(c - 1), batch[1]]) >= low
    assert [line["hazard_warnings"] for line in lines] == [["stuck"] if x else [] for x in stuck]

    ui = _Ui()
    three = _monitor_args(*base, *["--hazard-threshold", "0.5"] * 3)
    assert _cli_monitor.cmd(three, ui) == 2
    assert "one per --hazard (2); got 3" in ui.buffer.getvalue()
    ui = _Ui()
    same = _monitor_args(*base, "--hazard", str(tmp_path / "stuck"))
    assert _cli_monitor.cmd(same, ui) == 2
    assert "same failure labels (stuck)" in ui.buffer.getvalue()


def test_cli_hazard_fits_what_the_api_fits(
    model: BehaviourModel, hazard: FailureHazard, train: Trajectories, tmp_path: Path
) -> None:
    save_model(model, tmp_path / "model")
    write_logs(train, tmp_path / "train.parquet")
    parser = argparse.ArgumentParser()
    _cli_monitor.add_hazard_parser(parser.add_subparsers(), [])
    argv = ["hazard", str(tmp_path / "model"), "--train", str(tmp_path / "train.parquet")]
    argv += ["--out", str(tmp_path / "hazard"), "--C", "0.03", "--seed", "0"]
    ui = _Ui()
    assert _cli_monitor.cmd_hazard(parser.parse_args(argv), ui) == 0
    assert "hazard written to" in ui.out_buffer.getvalue()  # a summary, not a warning
    assert ui.buffer.getvalue() == ""
    loaded = load_hazard(tmp_path / "hazard")
    np.testing.assert_array_equal(loaded.coef_, hazard.coef_)
    assert loaded.model_digest_ == hazard.model_digest_

    ui = _Ui()
    bad = parser.parse_args([*argv[:-4], "--out", str(tmp_path / "h2"), "--failure-labels", "fall"])
    assert _cli_monitor.cmd_hazard(bad, ui) == 2
    message = ui.buffer.getvalue().strip().splitlines()
    assert len(message) == 1
    assert "fall" in message[0]

    # logs without the velocity commands: the navigation spec says how to do without them
    plain = _without_columns(train, "cmd_")
    write_logs(plain, tmp_path / "plain.parquet")
    argv = ["hazard", str(tmp_path / "model"), "--train", str(tmp_path / "plain.parquet")]
    ui = _Ui()
    assert (
        _cli_monitor.cmd_hazard(parser.parse_args([*argv, "--out", str(tmp_path / "h3")]), ui) == 2
    )
    assert "navigation-no-commands" in ui.buffer.getvalue()
    ui = _Ui()
    args = parser.parse_args(
        [*argv, "--out", str(tmp_path / "h4"), "--spec", "navigation-no-commands"]
    )
    assert _cli_monitor.cmd_hazard(args, ui) == 0
    assert "cmd_v" not in load_hazard(tmp_path / "h4").spec_.raw_columns


def test_cli_hazard_fits_the_trees_the_api_fits(
    model: BehaviourModel, train: Trajectories, tmp_path: Path
) -> None:
    save_model(model, tmp_path / "model")
    write_logs(train, tmp_path / "train.parquet")
    parser = argparse.ArgumentParser()
    _cli_monitor.add_hazard_parser(parser.add_subparsers(), [])
    argv = ["hazard", str(tmp_path / "model"), "--train", str(tmp_path / "train.parquet")]
    argv += ["--classifier", "trees", "--trees", "20", "--leaves", "7", "--learning-rate", "0.2"]
    argv += ["--seed", "0"]
    ui = _Ui()
    assert (
        _cli_monitor.cmd_hazard(parser.parse_args([*argv, "--out", str(tmp_path / "h")]), ui) == 0
    )
    loaded = load_hazard(tmp_path / "h")
    summary = " ".join(ui.out_buffer.getvalue().split())
    assert f"20 gradient-boosted trees on {loaded.n_features_in_} features" in summary
    api = FailureHazard(
        spec=navigation_hazard_spec(), classifier="trees", n_trees=20, max_leaf_nodes=7,
        learning_rate=0.2, random_state=0,
    ).fit(model, train)  # fmt: skip
    assert loaded.trees_ is not None
    assert api.trees_ is not None
    for name, a in api.trees_.to_arrays().items():
        np.testing.assert_array_equal(loaded.trees_.to_arrays()[name], a)

    ui = _Ui()
    bad = parser.parse_args([*argv, "--out", str(tmp_path / "bad"), "--leaves", "1"])
    assert _cli_monitor.cmd_hazard(bad, ui) == 2
    message = ui.buffer.getvalue().strip().splitlines()
    assert len(message) == 1
    assert "max_leaf_nodes" in message[0]
    assert not (tmp_path / "bad").exists()
    bad = parser.parse_args([*argv, "--out", str(tmp_path / "bad"), "--learning-rate", "0"])
    ui = _Ui()
    assert _cli_monitor.cmd_hazard(bad, ui) == 2
    assert "learning_rate" in ui.buffer.getvalue()
    assert not (tmp_path / "bad").exists()


# ------------------------------------------------------------------ kernels


def test_stall_timer_against_a_plain_loop() -> None:
    rng = np.random.default_rng(0)
    values = np.cumsum(rng.normal(-0.05, 0.3, 200))
    times = np.arange(200) * 0.2
    got = stall_timer(values, times, 0.3)
    best, since = math.inf, 0.0
    for i in range(200):
        if values[i] < best - 0.3:
            best, since = values[i], times[i]
        assert got[i] == pytest.approx(times[i] - since)
    assert got[0] == 0.0
    assert got.max() > 1.0


def test_label_timers_against_a_plain_loop() -> None:
    rng = np.random.default_rng(1)
    labels = rng.integers(0, 4, 100)
    times = 3.0 + np.arange(100) * 0.2
    got = label_timers(labels, times, 5, start=1.0)
    for i in range(100):
        for j in range(5):
            seen = [times[k] for k in range(i + 1) if labels[k] == j]
            expected = times[i] - (seen[-1] if seen else 1.0)
            assert got[i, j] == pytest.approx(expected)


def test_failure_targets_against_a_plain_loop() -> None:
    times = np.arange(100) * 0.2
    failed = np.zeros(100, dtype=bool)
    failed[[40, 41, 95, 96, 97]] = True
    positive, keep = failure_targets(times, failed, horizon=3.0, lead=1.0)
    for i in range(100):
        gaps = [times[k] - times[i] for k in range(i, 100) if failed[k]]
        assert positive[i] == (bool(gaps) and gaps[0] <= 3.0 + 1e-12)
        assert keep[i] == (not gaps or gaps[0] >= 1.0 - 1e-12)
    # 3 s = 15 samples before each block's first mark, and the block: 25..41 and 80..97
    assert positive.sum() == 17 + 18


def test_hinge_basis_and_slope() -> None:
    x = np.array([[0.0, 5.0], [12.0, 30.0]])
    out = hinge_basis(x, (10.0, 20.0))
    np.testing.assert_array_equal(out, [[0, 0, 0, 5, 0, 0], [12, 2, 0, 30, 20, 10]])
    rng = np.random.default_rng(2)
    a = rng.normal(size=(6, 5))
    slope = HAZARD_AGGREGATIONS["slope"][1](a)
    expected = [np.polyfit(np.arange(5), row, 1)[0] for row in a]
    np.testing.assert_allclose(slope, expected, rtol=1e-12, atol=1e-12)


def test_contact_rates() -> None:
    r = np.array([[2.0, 1.0], [2.0, 0.01]])
    vx = np.array([[0.3, 0.3], [0.0, 0.4]])
    vy = np.array([[0.0, 0.4], [0.0, 0.3]])
    omega = np.array([[0.1, 0.1], [0.0, 0.5]])
    rate = HAZARD_AGGREGATIONS["contact_rate"][1](r, vx, vy)
    np.testing.assert_allclose(rate, [0.5 / 1.0, 0.5 / 0.05])
    steady = HAZARD_AGGREGATIONS["steady_contact_rate"][1](r, vx, vy, omega)
    np.testing.assert_allclose(steady, [0.5, 0.0])  # the second robot is turning


def test_spec_round_trip() -> None:
    spec = navigation_hazard_spec()
    assert HazardSpec.from_mapping(spec.to_mapping()) == spec
    assert "laser_mean" in spec.raw_columns
    assert "goal_dist" in spec.raw_columns
    assert spec.window == 10
    with pytest.raises(ConfigError, match="margin"):
        StallTimer("goal_dist", -1.0)
    with pytest.raises(ConfigError, match="unique"):
        HazardSpec((HazardField("a", "last", ("x",)), HazardField("a", "min", ("x",))))


def test_stall_timer_with_resets_against_a_plain_loop() -> None:
    rng = np.random.default_rng(4)
    values = np.cumsum(rng.normal(-0.05, 0.3, 300))
    times = np.arange(300) * 0.2
    reset = rng.random(300) < 0.03
    got = stall_timer(values, times, 0.3, reset)
    best, since = math.inf, 0.0
    for i in range(300):
        if values[i] < best - 0.3:
            best, since = values[i], times[i]
        assert got[i] == pytest.approx(times[i] - since)
        if reset[i]:
            best = math.inf
    plain = stall_timer(values, times, 0.3)
    assert np.any(got < plain - 1.0)
    # after a reset the next sample is a new best: the timer reads 0 there
    after = np.flatnonzero(reset[:-1]) + 1
    np.testing.assert_array_equal(got[after], 0.0)


def test_command_and_closing_aggregations_against_plain_loops() -> None:
    rng = np.random.default_rng(5)
    n, w = 40, 6
    command = rng.normal(size=(n, w))
    response = rng.normal(size=(n, w))
    response[::3] = 0.2 + rng.normal(0.0, 1e-4, size=(len(range(0, n, 3)), w))  # still
    got = HAZARD_AGGREGATIONS["unfollowed"][1](command, response)
    for i in range(n):
        still = np.std(response[i]) <= 3e-3
        expected = np.mean(np.abs(command[i] - response[i])) if still else 0.0
        assert got[i] == pytest.approx(expected, abs=1e-12)
    assert np.count_nonzero(got) == len(range(0, n, 3))

    cmd_v = rng.uniform(0.0, 0.4, size=(n, w))
    vx, vy = rng.normal(0.0, 0.3, size=(2, n, w))
    got = HAZARD_AGGREGATIONS["overspeed"][1](cmd_v, vx, vy)
    for i in range(n):
        expected = min(math.hypot(vx[i, k], vy[i, k]) - cmd_v[i, k] for k in range(w))
        assert got[i] == pytest.approx(expected, abs=1e-12)

    r = rng.uniform(0.2, 8.0, size=(n, w))
    travelled = rng.uniform(0.0, 0.1, size=(n, w))
    got = HAZARD_AGGREGATIONS["closing_excess"][1](r, travelled)
    for i in range(n):
        expected = min(r[i, k - 1] - r[i, k] - travelled[i, k] for k in range(1, w))
        assert got[i] == pytest.approx(expected, abs=1e-12)
    one = HAZARD_AGGREGATIONS["closing_excess"][1](r[:, :1], travelled[:, :1])
    np.testing.assert_array_equal(one, 0.0)

    speed = rng.uniform(0.0, 0.4, size=(n, w))
    got = HAZARD_AGGREGATIONS["speed_gap"][1](speed, vx, vy)
    for i in range(n):
        gaps = [abs(math.hypot(vx[i, k], vy[i, k]) - speed[i, k]) for k in range(w)]
        assert got[i] == pytest.approx(sum(gaps) / w, abs=1e-12)

    # a sensor that reads more than the odometry at every sample in half the windows
    sliding = np.hypot(vx, vy) + rng.uniform(0.01, 0.3, size=(n, w))
    sliding[::2] = speed[::2]
    r[::3, -1] = 0.01  # below the range floor
    got = HAZARD_AGGREGATIONS["excess_contact"][1](r, sliding, vx, vy)
    for i in range(n):
        rates = [
            max(sliding[i, k] - math.hypot(vx[i, k], vy[i, k]), 0.0) / max(r[i, k], 0.05)
            for k in range(w)
        ]
        assert got[i] == pytest.approx(min(rates), abs=1e-12)
    assert np.any(got > 0.0)
    assert np.any(got == 0.0)

    # a ground-velocity sensor's axes against the odometry turned into the robot frame
    theta = rng.uniform(-math.pi, math.pi, size=(n, w))
    ahead, left = rng.normal(0.0, 0.3, size=(2, n, w))
    forward = HAZARD_AGGREGATIONS["forward_gap"][1](ahead, vx, vy, theta)
    lateral = HAZARD_AGGREGATIONS["lateral_gap"][1](left, vx, vy, theta)
    for i in range(n):
        c, h = np.cos(theta[i]), np.sin(theta[i])
        want_f = [abs(ahead[i, k] - (vx[i, k] * c[k] + vy[i, k] * h[k])) for k in range(w)]
        want_l = [abs(left[i, k] - (vy[i, k] * c[k] - vx[i, k] * h[k])) for k in range(w)]
        assert forward[i] == pytest.approx(sum(want_f) / w, abs=1e-12)
        assert lateral[i] == pytest.approx(sum(want_l) / w, abs=1e-12)
    # a sensor that reads the odometry's own motion sees no gap
    still = HAZARD_AGGREGATIONS["forward_gap"][1](
        vx * np.cos(theta) + vy * np.sin(theta), vx, vy, theta
    )
    np.testing.assert_allclose(still, 0.0, atol=1e-15)


def test_the_field_kernel_equals_the_numpy_aggregations() -> None:
    # every aggregation, every window from 1 to 12 samples, on windows where the steady and
    # still tests go both ways (some rows constant to within the tolerances, some not)
    assert set(_hazard_kernels.OPS) == set(HAZARD_AGGREGATIONS)
    rng = np.random.default_rng(11)
    n, k, depth = 30, 4, 12
    windows = rng.normal(0.0, 1.0, size=(n, k, depth))
    windows[::3, 3] = 0.1 + rng.normal(0.0, 2e-4, size=(len(range(0, n, 3)), depth))
    # std 2e-3: steady for neither window test, still for the response test
    windows[::2, 1] = 0.3 + rng.normal(0.0, 2e-3, size=(len(range(0, n, 2)), depth))
    windows[1::4, 0] = rng.uniform(0.0, 0.01, size=(len(range(1, n, 4)), depth))  # near 0 range
    windows[2::5, 0:2] = 0.5  # no motion: straightness 0
    fields = []
    choices = {
        1: [(0,), (1,), (3,)],
        2: [(0, 1), (2, 3)],
        3: [(0, 1, 2)],
        4: [(0, 1, 2, 3), (0, 2, 3, 1)],
    }
    for agg, (arity, _) in HAZARD_AGGREGATIONS.items():
        for cols in choices[arity]:
            columns = tuple(f"c{j}" for j in cols)
            fields += [
                HazardField(f"{agg}_{cols}_{w}", agg, columns, w) for w in range(1, depth + 1)
            ]
    program = _FieldProgram.of(fields, {f"c{j}": j for j in range(k)})
    got = np.full((n, len(fields)), np.nan)
    program.values(windows, got)
    for j, f in enumerate(fields):
        args = [windows[:, int(c[1]), depth - f.window :] for c in f.columns]
        expected = f.function()(*args)
        np.testing.assert_allclose(got[:, j], expected, rtol=1e-12, atol=1e-12, err_msg=f.name)
    steady = [j for j, f in enumerate(fields) if f.agg == "steady_contact_rate" and f.window > 1]
    unfollowed = [j for j, f in enumerate(fields) if f.agg == "unfollowed" and f.window > 1]
    for cols in (steady, unfollowed):  # both branches of the tolerance were taken
        assert np.any(got[:, cols] == 0.0)
        assert np.any(got[:, cols] != 0.0)


def test_the_ring_kernel_equals_the_numpy_ring_aggregations() -> None:
    # every ring aggregation over windows of 1 to 10 samples, on random walks of the pose
    # and ranges, with a jump low enough that some steps are jumps
    rng = np.random.default_rng(12)
    n, n_sectors, depth = 25, 6, 10
    windows = np.empty((n, 3 + n_sectors, depth))
    windows[:, 0:2] = np.cumsum(rng.normal(0.0, 0.05, size=(n, 2, depth)), axis=2)
    windows[:, 2] = np.cumsum(rng.normal(0.0, 0.4, size=(n, depth)), axis=1)
    windows[:, 3:] = rng.uniform(0.02, 3.0, size=(n, n_sectors, depth))
    bearings = tuple(np.linspace(-3.0, 3.0, n_sectors))
    columns = ("x", "y", "theta", *(f"s{k}" for k in range(n_sectors)))
    fields = [
        HazardField(f"{agg}_{w}", agg, columns, w, bearings, 0.5)
        for agg in RING_AGGREGATIONS
        for w in range(1, depth + 1)
    ]
    assert set(_hazard_kernels.RING_OPS) == set(RING_AGGREGATIONS)
    (group,) = _ring_groups(fields, {c: j for j, c in enumerate(columns)})
    excess = ring_excess(
        windows[:, 0], windows[:, 1], windows[:, 2], windows[:, 3:], np.array(bearings), 0.5
    )
    assert np.any(excess == 0.0)  # some jumps
    got = np.full((n, len(fields)), np.nan)
    group.values(excess, windows, got)
    for j, f in enumerate(fields):
        expected = f.function()(*(windows[:, i, depth - f.window :] for i in range(len(columns))))
        np.testing.assert_allclose(got[:, j], expected, rtol=1e-12, atol=1e-12, err_msg=f.name)


def test_batch_fields_equal_each_fields_definition_on_its_own_window(
    ring_hazard: FailureHazard, held_out: Trajectories
) -> None:
    # the batch path shares one excess per step and one kernel call; each field's numpy
    # definition on its own padded window of each sample is the reference
    run = held_out[0]
    spec, c = ring_hazard.spec_, 10
    where = {name: held_out.column(name) for name in spec.raw_columns}
    got = ring_hazard._batch_fields(run, where, c)
    for j, f in enumerate(spec.fields):
        cols = [run.raw[:, where[name]] for name in f.columns]
        padded = [np.concatenate([np.full(f.window - 1, col[0]), col]) for col in cols]
        wins = [np.lib.stride_tricks.sliding_window_view(p, f.window)[c - 1 :] for p in padded]
        np.testing.assert_allclose(got[:, j], f.function()(*wins), atol=1e-12, err_msg=f.name)


def test_closing_excess_sees_a_moving_obstacle_not_a_still_one() -> None:
    # the robot drives at 0.4 m/s (0.08 m per sample) at a wall 4 m ahead, and at a
    # person walking at it at 0.7 m/s: only the person's range falls beyond the travel
    travelled = np.full((1, 5), 0.08)
    wall = 4.0 - 0.08 * np.arange(5)[None, :]
    person = 4.0 - (0.08 + 0.14) * np.arange(5)[None, :]
    closing = HAZARD_AGGREGATIONS["closing_excess"][1]
    assert closing(wall, travelled)[0] == pytest.approx(0.0, abs=1e-12)
    assert closing(person, travelled)[0] == pytest.approx(0.14)


def test_the_navigation_spec_reads_the_commands_only_when_asked() -> None:
    with_commands = navigation_hazard_spec()
    without = navigation_hazard_spec(commands=False)
    assert {"cmd_v", "cmd_omega"} <= set(with_commands.raw_columns)
    assert not {"cmd_v", "cmd_omega"} & set(without.raw_columns)
    assert set(without.fields) < set(with_commands.fields)
    assert [s.reset_label for s in with_commands.stall] == [None, "search"]


def _runs_read_as_searching(
    hazard: FailureHazard, model: BehaviourModel, runs: Trajectories
) -> Iterator[tuple[Trajectory, np.ndarray, np.ndarray, np.ndarray]]:
    """Each run with its feature rows, whether each sample's window's belief is read as
    search (from ``c - 1``: where the time since the label was last "search" is 0), and
    its goal distance."""
    rows = hazard.features(model, runs)
    c = model.features_.spec_.window
    column = hazard.feature_names_.index("since[search]")
    for run in runs:
        phi = rows[run.id]
        search = np.zeros(len(run), dtype=bool)
        search[c - 1 :] = phi[:, column] == 0.0
        yield run, phi, search, run.raw[:, runs.column("goal_dist")]


def test_the_restarted_stall_timer_follows_the_belief(
    model: BehaviourModel, hazard: FailureHazard, held_out: Trajectories
) -> None:
    names = hazard.feature_names_
    plain = names.index("stall[goal_dist]")
    restarted = names.index("stall[goal_dist,reset=search]")
    c = model.features_.spec_.window
    searched = shorter = False
    for run, phi, reset, goal in _runs_read_as_searching(hazard, model, held_out):
        # it restarts after the windows whose most probable state is a search state
        expected = np.minimum(stall_timer(goal, run.t, 0.3, reset)[c - 1 :], hazard.timer_cap)
        np.testing.assert_allclose(phi[:, restarted], expected, rtol=0, atol=1e-12)
        searched |= bool(reset.any())
        shorter |= bool(np.any(phi[:, restarted] < phi[:, plain] - 1.0))
    assert searched
    assert shorter


def test_the_timer_restarted_after_a_search_runs_on_through_it(
    model: BehaviourModel, after_hazard: FailureHazard, held_out: Trajectories
) -> None:
    names = after_hazard.feature_names_
    during = names.index("stall[goal_dist,reset=search]")
    after = names.index("stall[goal_dist,reset_after=search]")
    settled = names.index("stall[goal_dist,reset_after=search,settle=15]")
    c = model.features_.spec_.window
    longer = held_on = 0
    for run, phi, search, goal in _runs_read_as_searching(after_hazard, model, held_out):
        for column, settle in ((after, 1), (settled, 15)):
            # the navigator's clock, as a plain loop: the best is forgotten at the
            # settle-th window in a row out of search after a search (the first window
            # after it for 1), before that window's distance is weighed
            expected = np.empty(len(run))
            best, t_best, out_of = math.inf, float(run.t[0]), -1
            for i in range(len(run)):
                if i >= c - 1:  # the belief is read from the first full window on
                    out_of = 0 if search[i] else (out_of + 1 if out_of >= 0 else -1)
                if out_of == settle:
                    best = math.inf
                if goal[i] < best - 0.3:
                    best, t_best = float(goal[i]), float(run.t[i])
                expected[i] = run.t[i] - t_best
            capped = np.minimum(expected[c - 1 :], after_hazard.timer_cap)
            np.testing.assert_allclose(phi[:, column], capped, rtol=0, atol=1e-12)
        # through a search (after its first window) it runs on where the other reads 0
        inside = search[c - 1 :] & np.append(False, search[c - 1 : -1])
        assert np.all(phi[inside, during] == 0.0)
        longer += int(np.sum(phi[inside, after] > 1.0))
        # the settled timer runs on through a short gap, where the other restarts
        held_on += int(np.sum(phi[:, settled] > phi[:, after] + 1.0))
    assert longer > 0
    assert held_on > 0


def test_a_hazard_with_a_timer_restarted_after_a_label_saves_and_loads(
    model: BehaviourModel, after_hazard: FailureHazard, held_out: Trajectories, tmp_path: Path
) -> None:
    save_hazard(after_hazard, tmp_path / "a")
    loaded = load_hazard(tmp_path / "a")
    assert loaded.spec_ == after_hazard.spec_
    assert loaded.spec_.stall[-1].reset_after
    _assert_same_values_and_bytes(after_hazard, loaded, model, held_out, tmp_path)


def test_reset_after_marks_each_runs_last_window_and_round_trips() -> None:
    labels = np.array([0, 2, 2, 0, 2, 0, 0, 2])
    during = StallTimer("goal_dist", 0.3, "search")
    after = StallTimer("goal_dist", 0.3, "search", reset_after=True)
    np.testing.assert_array_equal(during.resets(labels, 2), labels == 2)
    np.testing.assert_array_equal(
        after.resets(labels, 2), [False, False, True, False, True, False, False, False]
    )
    assert after.key == "goal_dist,reset_after=search" != during.key
    spec = HazardSpec(stall=(during, after))
    table = json.loads(json.dumps(spec.to_mapping()))
    assert "reset_after" not in table["stall"][0]
    assert HazardSpec.from_mapping(table) == spec
    with pytest.raises(ConfigError, match="reset_after"):
        StallTimer("goal_dist", 0.3, reset_after=True)
    with pytest.raises(ConfigError, match="reset_after"):
        StallTimer("goal_dist", 0.3, "search", reset_after="yes")  # type: ignore[arg-type]
    # settled: the window before the 2nd (3rd) in a row out of the label after a run of it
    labels = np.array([2, 0, 2, 2, 0, 0, 0, 2, 0, 0])
    two = StallTimer("goal_dist", 0.3, "search", reset_after=True, settle=2)
    three = StallTimer("goal_dist", 0.3, "search", reset_after=True, settle=3)
    np.testing.assert_array_equal(np.flatnonzero(two.resets(labels, 2)), [4, 8])
    np.testing.assert_array_equal(np.flatnonzero(three.resets(labels, 2)), [5])
    np.testing.assert_array_equal(np.flatnonzero(after.resets(labels, 2)), [0, 3, 7])
    assert three.key == "goal_dist,reset_after=search,settle=3"
    spec = HazardSpec(stall=(after, three))
    table = json.loads(json.dumps(spec.to_mapping()))
    assert "settle" not in table["stall"][0]
    assert table["stall"][1]["settle"] == 3
    assert HazardSpec.from_mapping(table) == spec
    for bad in (0, 2.0, True):
        with pytest.raises(ConfigError, match="settle"):
            StallTimer("goal_dist", 0.3, "search", reset_after=True, settle=bad)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="settle"):
        StallTimer("goal_dist", 0.3, "search", settle=3)


def test_the_command_fields_see_a_runaway_drive(
    model: BehaviourModel, hazard: FailureHazard, runs: Trajectories
) -> None:
    # a drive that ignores its commands does not follow the commanded turn
    names = hazard.feature_names_
    turn = names.index("field[turn_unfollowed_10]")
    rows = hazard.features(model, runs)
    peak = {r.id: float(rows[r.id][:, turn].max()) for r in runs if r.id in rows}
    assert max(peak.values()) > 0.3
    assert np.median(list(peak.values())) < 0.1


def test_a_reset_label_outside_the_label_set_is_refused(
    model: BehaviourModel, train: Trajectories
) -> None:
    spec = HazardSpec(stall=(StallTimer("goal_dist", 0.3, "nowhere"),))
    with pytest.raises(ConfigError, match="nowhere"):
        FailureHazard(spec=spec, random_state=0).fit(model, train)
    with pytest.raises(ConfigError, match="reset_label"):
        StallTimer("goal_dist", 0.3, "")
    with pytest.raises(ConfigError, match="differ"):
        HazardSpec(stall=(StallTimer("goal_dist", 0.3), StallTimer("goal_dist", 0.1)))
    # specs written before reset labels existed read as timers without one
    old = {"fields": [], "stall": [{"column": "goal_dist", "margin": 0.3}]}
    assert HazardSpec.from_mapping(old).stall == (StallTimer("goal_dist", 0.3),)


# ------------------------------------------------------------------ the range ring, label counts


def _ring_excess_loop(
    x: np.ndarray, y: np.ndarray, theta: np.ndarray, rings: np.ndarray, bearings: np.ndarray
) -> np.ndarray:
    """ring_excess one window, sector and step at a time, with math only."""
    n_win, n_sec, w = rings.shape
    out = np.empty((n_win, n_sec, w - 1))
    for r in range(n_win):
        for k in range(n_sec):
            for i in range(1, w):
                turn = math.remainder(theta[r, i] - theta[r, i - 1], 2 * math.pi)
                direction = theta[r, i - 1] + turn / 2 + bearings[k]
                moved = (x[r, i] - x[r, i - 1]) * math.cos(direction) + (
                    y[r, i] - y[r, i - 1]
                ) * math.sin(direction)
                out[r, k, i - 1] = rings[r, k, i - 1] - rings[r, k, i] - moved
    return out


def test_ring_aggregations_against_plain_loops() -> None:
    rng = np.random.default_rng(11)
    n_win, n_sec, w = 7, 5, 6
    x, y = np.cumsum(rng.normal(0, 0.08, size=(2, n_win, w)), axis=2)
    theta = rng.uniform(-math.pi, math.pi, size=(n_win, w))  # wraps across ±π too
    rings = rng.uniform(0.3, 8.0, size=(n_win, n_sec, w))
    bearings = rng.uniform(-math.pi, math.pi, n_sec)
    loop = _ring_excess_loop(x, y, theta, rings, bearings)
    np.testing.assert_allclose(ring_excess(x, y, theta, rings, bearings), loop, atol=1e-12)
    capped = ring_excess(x, y, theta, rings, bearings, jump=0.5)
    np.testing.assert_allclose(capped, np.where(loop > 0.5, 0.0, loop), atol=1e-12)
    assert np.any(loop > 0.5)
    for r in range(n_win):
        e = np.where(loop[r] > 0.5, 0.0, loop[r])  # (sectors, steps)
        want = {
            "ring_closing": max(min(e[k]) for k in range(n_sec)),
            "ring_closing_median": max(float(np.median(e[k])) for k in range(n_sec)),
            "ring_closing_any": min(max(e[:, i]) for i in range(w - 1)),
            "ring_contact": max(
                max(float(np.median(e[k])), 0.0) / max(rings[r, k, -1], 0.05) for k in range(n_sec)
            ),
            "ring_nearest": min(rings[r, :, -1]),
        }
        assert set(want) == set(RING_AGGREGATIONS)
        for agg, value in want.items():
            got = ring_field(agg, x[r : r + 1], y[r : r + 1], theta[r : r + 1], rings[r : r + 1],
                             bearings, 0.5)  # fmt: skip
            assert got[0] == pytest.approx(value, abs=1e-12), agg
    one = ring_field("ring_closing", x[:, :1], y[:, :1], theta[:, :1], rings[:, :, :1], bearings)
    np.testing.assert_array_equal(one, 0.0)


SLIDE_COLUMNS = ("vx", "vy", "theta", "ahead", "left")


def test_slide_aggregations_against_plain_loops_and_the_kernel() -> None:
    rng = np.random.default_rng(21)
    n_win, n_sec, depth = 9, 6, 7
    windows = np.empty((n_win, 5 + n_sec, depth))
    windows[:, [0, 1, 3, 4]] = rng.normal(0.0, 0.3, size=(n_win, 4, depth))
    windows[:, 2] = rng.uniform(-math.pi, math.pi, size=(n_win, depth))  # wraps across ±π
    windows[:, 5:] = rng.uniform(0.01, 4.0, size=(n_win, n_sec, depth))  # some below the floor
    bearings = rng.uniform(-math.pi, math.pi, n_sec)
    columns = (*SLIDE_COLUMNS, *(f"s{k}" for k in range(n_sec)))
    fields = [
        HazardField(f"{agg}_{w}", agg, columns, w, tuple(bearings))
        for agg in SLIDE_AGGREGATIONS
        for w in range(1, depth + 1)
    ]
    assert set(_hazard_kernels.SLIDE_OPS) == set(SLIDE_AGGREGATIONS) == {
        "slide_contact", "slide_braking"
    }  # fmt: skip
    (group,) = _slide_groups(fields, {c: j for j, c in enumerate(columns)})
    got = np.full((n_win, len(fields)), np.nan)
    group.values(windows, got)

    def oracle(agg: str, part: np.ndarray, w: int) -> float:
        vx, vy, theta, ahead, left = part[:5]
        values = []
        for k in range(n_sec):
            ground = [ahead[i] * math.cos(bearings[k]) + left[i] * math.sin(bearings[k])
                      for i in range(w)]  # fmt: skip
            wheels = [vx[i] * math.cos(theta[i] + bearings[k])
                      + vy[i] * math.sin(theta[i] + bearings[k]) for i in range(w)]  # fmt: skip
            reach = max(part[5 + k, -1], 0.05)
            if agg == "slide_contact":
                excess = [g - h for g, h in zip(ground, wheels, strict=True)]
                values.append(max(float(np.median(excess)), 0.0) / reach)
            else:
                values.append(max(float(np.median(ground)), 0.0) ** 2 / (2.0 * reach))
        return max(values)

    for j, f in enumerate(fields):
        w = f.window
        part = windows[:, :, depth - w :]
        numpy_value = slide_field(f.agg, *part[:, :5].transpose(1, 0, 2), part[:, 5:], bearings)
        np.testing.assert_allclose(got[:, j], numpy_value, rtol=1e-12, atol=1e-12)
        for r in range(n_win):
            assert got[r, j] == pytest.approx(oracle(f.agg, part[r], w), abs=1e-12), f.name
    assert np.all(got >= 0.0)
    assert np.any(got > 0.0)


def test_slide_contact_sees_a_base_sliding_backwards_into_a_wall() -> None:
    # the wheels drive the base ahead at 0.4 m/s along the odometry's x (heading 0), while
    # the ground sensor says it slides backwards at 0.3 m/s: the sector behind, 0.6 m from
    # a wall, closes at 0.7 m/s beyond what the wheels say; ahead, 3 m of free floor
    bearings = np.radians([0.0, 90.0, 180.0, -90.0])
    w = 5
    vx, vy, theta = np.full((1, w), 0.4), np.zeros((1, w)), np.zeros((1, w))
    rings = np.array([[3.0, 2.0, 0.6, 2.0]])[:, :, None].repeat(w, axis=2)
    ahead, left = np.full((1, w), -0.3), np.zeros((1, w))
    excess = slide_excess(vx, vy, theta, ahead, left, bearings)
    np.testing.assert_allclose(excess[0, :, 0], [-0.7, 0.0, 0.7, 0.0], atol=1e-12)
    rate = slide_field("slide_contact", vx, vy, theta, ahead, left, rings, bearings)
    assert rate[0] == pytest.approx(0.7 / 0.6)
    # to stop within the 0.6 m behind from 0.3 m/s takes 0.3² / (2 · 0.6) = 0.075 m/s²,
    # whatever the wheels say
    braking = slide_field("slide_braking", vx, vy, theta, ahead, left, rings, bearings)
    assert braking[0] == pytest.approx(0.075)
    # the same motion with the wheels and the floor agreeing: nothing slides
    agree = slide_field("slide_contact", vx, vy, theta, vx.copy(), left, rings, bearings)
    np.testing.assert_allclose(agree, 0.0, atol=1e-15)
    # which needs 0.4² / (2 · 3) on the free floor ahead
    ahead_only = slide_field("slide_braking", vx, vy, theta, vx.copy(), left, rings, bearings)
    assert ahead_only[0] == pytest.approx(0.16 / 6.0)
    # the odometry's frame turned by 90°: its vy is the robot's ahead
    turned = slide_field("slide_contact", vy, vx, theta + math.pi / 2, ahead, left, rings,
                         bearings)  # fmt: skip
    assert turned[0] == pytest.approx(0.7 / 0.6)


def test_slide_specs_round_trip_and_bad_slide_fields_are_refused() -> None:
    spec = navigation_hazard_spec(ring=True, ring_sectors=8, ground_velocity=True)
    assert HazardSpec.from_mapping(json.loads(json.dumps(spec.to_mapping()))) == spec
    slide = [f for f in spec.fields if f.agg in SLIDE_AGGREGATIONS]
    assert [(f.agg, f.window) for f in slide] == [("slide_contact", 3), ("slide_contact", 5)]
    assert slide[0].columns[:5] == ("vx", "vy", "theta", "ground_forward", "ground_left")
    assert slide[0].columns[5:] == tuple(f"ring_{k}" for k in range(8))
    np.testing.assert_allclose(slide[0].bearings[:3], np.radians([0.0, 45.0, 90.0]))
    # without the ring, only the gaps ahead and to the left
    plain = navigation_hazard_spec(ground_velocity=True)
    assert not any(f.agg in SLIDE_AGGREGATIONS for f in plain.fields)
    assert {"forward_gap_5", "lateral_gap_10"} <= {f.name for f in plain.fields}
    assert "ground_left" in plain.raw_columns
    assert "ground_left" not in navigation_hazard_spec(ring=True).raw_columns
    cols = (*SLIDE_COLUMNS, "s0", "s1")
    with pytest.raises(ConfigError, match="one bearing per sector"):
        HazardField("s", "slide_contact", cols, 3, (0.0,))
    with pytest.raises(ConfigError, match="one bearing per sector"):
        HazardField("s", "slide_contact", ("x", "y", "theta", "s0"), 3, (0.0,))
    with pytest.raises(ConfigError, match="takes no jump"):
        HazardField("s", "slide_contact", cols, 3, (0.0, 1.0), 0.5)


def test_the_no_return_fields_read_the_laser_health_only_when_asked() -> None:
    spec = navigation_hazard_spec(no_return=True)
    assert HazardSpec.from_mapping(json.loads(json.dumps(spec.to_mapping()))) == spec
    health = [f for f in spec.fields if f.columns == ("laser_no_return",)]
    assert [(f.name, f.agg, f.window) for f in health] == [
        ("no_return", "last", 1),
        ("no_return_slope_3", "slope", 3),
        ("no_return_slope_5", "slope", 5),
    ]
    assert "laser_no_return" in spec.raw_columns
    assert "laser_no_return" not in navigation_hazard_spec().raw_columns
    # the same fields as without, plus the three
    plain = navigation_hazard_spec()
    assert spec.fields[: len(plain.fields)] == plain.fields


def test_goal_clearance_reads_the_ring_ahead_beyond_the_goal_only_with_the_ring() -> None:
    spec = navigation_hazard_spec(ring=True, ring_sectors=8, goal_clearance=True)
    assert HazardSpec.from_mapping(json.loads(json.dumps(spec.to_mapping()))) == spec
    clearance = [f for f in spec.fields if f.name == "goal_clearance"]
    assert [(f.agg, f.columns, f.window) for f in clearance] == [
        ("last_difference", ("ring_0", "goal_dist"), 1)
    ]
    # the ring spec's fields, plus the one
    ring = navigation_hazard_spec(ring=True, ring_sectors=8)
    assert [f for f in spec.fields if f.name != "goal_clearance"] == list(ring.fields)
    # 3 m seen ahead with the goal 1 m away: 2 m beyond it; the goal behind a wall at 1 m
    ahead = np.array([[4.0, 3.0], [2.0, 1.0]])
    goal = np.array([[2.0, 1.0], [2.5, 2.5]])
    np.testing.assert_allclose(clearance[0].function()(ahead, goal), [2.0, -1.5])
    with pytest.raises(ConfigError, match="reads the ring"):
        navigation_hazard_spec(goal_clearance=True)


def test_ring_excess_sees_a_person_walking_at_the_robot_not_furniture() -> None:
    # the robot drives at 0.4 m/s (0.08 m per 0.2 s sample) along x while turning at
    # 0.5 rad/s; sectors 0..11 of 30°; a table at (3, 1) and a person starting behind the
    # robot at (-3, 0) walking at its centre at 0.7 m/s (0.14 m per sample)
    steps = 8
    t = np.arange(steps)
    x, y = 0.08 * t, np.zeros(steps)
    theta = 0.1 * t
    bearings = np.radians(30.0 * np.arange(12))
    bearings = np.where(bearings >= math.pi, bearings - 2 * math.pi, bearings)

    def ranges(point: np.ndarray) -> np.ndarray:
        out = np.full((12, steps), 8.0)
        for i in range(steps):
            rel = point[i] - np.array([x[i], y[i]])
            bearing = math.atan2(rel[1], rel[0]) - theta[i]
            k = round(math.remainder(bearing, 2 * math.pi) / math.radians(30.0)) % 12
            out[k, i] = math.hypot(*rel)
        return out

    table = np.tile([3.0, 1.0], (steps, 1))
    person = np.zeros((steps, 2))
    person[0] = [-3.0, 0.0]
    for i in range(1, steps):
        to_robot = np.array([x[i - 1], y[i - 1]]) - person[i - 1]
        person[i] = person[i - 1] + 0.14 * to_robot / np.linalg.norm(to_robot)
    for point, lo, hi in ((table, -0.01, 0.01), (person, 0.13, 0.15)):
        r = ranges(point)
        e = ring_excess(x[None], y[None], theta[None], r[None], bearings)[0]
        # the steps that begin and end with the object in the same sector
        seen = (r[:, :-1] < 8.0) & (r[:, 1:] < 8.0)
        assert seen.sum() >= 4
        assert np.all((e[seen] > lo) & (e[seen] < hi))
        # the sectors without a return fall by nothing: no excess there
        assert np.all(e[~seen & (r[:, 1:] == 8.0) & (r[:, :-1] == 8.0)] <= 0.08 + 1e-12)
    # the person stays behind the robot, where the front laser cannot see it
    rel = person[-1] - np.array([x[-1], y[-1]])
    assert abs(math.remainder(math.atan2(rel[1], rel[0]) - theta[-1], 2 * math.pi)) > math.pi / 2


def test_label_entries_against_run_lengths() -> None:
    rng = np.random.default_rng(12)
    labels = rng.choice(3, size=400, p=[0.5, 0.3, 0.2])
    labels[100:110] = 2
    for hold in (1, 2, 3):
        got = label_entries(labels, 2, hold)
        # brute force: the runs of label 2 at least `hold` long, counted where they reach it
        want = np.zeros(400, dtype=np.int64)
        for i in range(400):
            count = 0
            j = 0
            while j <= i:
                if labels[j] == 2 and (j == 0 or labels[j - 1] != 2):
                    end = j
                    while end + 1 < 400 and labels[end + 1] == 2:
                        end += 1
                    if end - j + 1 >= hold and j + hold - 1 <= i:
                        count += 1
                    j = end + 1
                else:
                    j += 1
            want[i] = count
        np.testing.assert_array_equal(got, want)
    assert label_entries(labels, 2, 1)[-1] > label_entries(labels, 2, 3)[-1] > 0


def test_count_and_deadline_features_hold_what_their_names_say(
    model: BehaviourModel, hazard: FailureHazard, held_out: Trajectories
) -> None:
    names = hazard.feature_names_
    spec = hazard.spec_
    assert spec.counts == (LabelCount("search", hold=3, at_least=(2, 3), during=("hesitation",)),)
    assert spec.deadlines == (100.0, 110.0)
    count = names.index("count[search,hold=3]")
    at_two, at_three = (
        names.index("count[search,hold=3]>=2"),
        names.index("count[search,hold=3]>=3"),
    )
    late = names.index("deadline[elapsed>110s]")
    hesitating = names.index("count[search,hold=3]>=3&belief[hesitation]")
    belief = names.index("belief[hesitation]")
    searching = names.index("since[search]")
    rows = hazard.features(model, held_out)
    c = model.features_.spec_.window
    seen = 0
    for run in held_out:
        phi = rows[run.id]
        # the belief reads "search" where the time since it was last "search" is 0
        labels = np.where(phi[:, searching] == 0.0, 1, 0)
        entries = label_entries(labels, 1, 3)
        np.testing.assert_array_equal(phi[:, count], entries)
        np.testing.assert_array_equal(phi[:, at_two], entries >= 2)
        np.testing.assert_array_equal(phi[:, at_three], entries >= 3)
        np.testing.assert_array_equal(phi[:, hesitating], (entries >= 3) * phi[:, belief])
        elapsed = np.minimum(run.t[c - 1 :] - run.t[0], hazard.timer_cap)
        np.testing.assert_allclose(phi[:, late], np.maximum(elapsed - 110.0, 0.0), atol=1e-12)
        seen += int(entries[-1])
    assert seen > 0


def test_ring_specs_round_trip_and_bad_ones_are_refused() -> None:
    spec = navigation_hazard_spec(ring=True, ring_sectors=8)
    assert HazardSpec.from_mapping(json.loads(json.dumps(spec.to_mapping()))) == spec
    assert {f"ring_{k}" for k in range(8)} <= set(spec.raw_columns)
    assert not any(c.startswith("ring_") for c in navigation_hazard_spec().raw_columns)
    ring = [f for f in spec.fields if f.agg in RING_AGGREGATIONS]
    assert ring
    assert all(len(f.bearings) == 8 for f in ring)
    np.testing.assert_allclose(ring[0].bearings[:3], np.radians([0.0, 45.0, 90.0]))
    cols = ("x", "y", "theta", "ring_0", "ring_1")
    with pytest.raises(ConfigError, match="one bearing per sector"):
        HazardField("r", "ring_closing", cols, 5, (0.0,))
    with pytest.raises(ConfigError, match="bearings and jump belong to ring"):
        HazardField("r", "min", ("laser_min",), 5, (0.0,))
    with pytest.raises(ConfigError, match="jump must be a positive"):
        HazardField("r", "ring_closing", cols, 5, (0.0, 1.0), 0.0)
    with pytest.raises(ConfigError, match="hold"):
        LabelCount("search", hold=0)
    with pytest.raises(ConfigError, match="at_least"):
        LabelCount("search", at_least=(3, 2))
    with pytest.raises(ConfigError, match="during"):
        LabelCount("search", during=("",))
    with pytest.raises(ConfigError, match="deadlines"):
        HazardSpec(deadlines=(110.0, 100.0))
    # specs written before counts and deadlines existed read as specs without them
    old = {"fields": [], "stall": []}
    assert HazardSpec.from_mapping(old) == HazardSpec()


def test_a_count_label_outside_the_label_set_is_refused(
    model: BehaviourModel, train: Trajectories
) -> None:
    spec = HazardSpec(counts=(LabelCount("nowhere"),))
    with pytest.raises(ConfigError, match="nowhere"):
        FailureHazard(spec=spec, random_state=0).fit(model, train)
    spec = HazardSpec(counts=(LabelCount("search", at_least=(1,), during=("elsewhere",)),))
    with pytest.raises(ConfigError, match="elsewhere"):
        FailureHazard(spec=spec, random_state=0).fit(model, train)


def test_the_behaviour_model_does_not_read_the_ring(
    model: BehaviourModel, ring_hazard: FailureHazard
) -> None:
    assert not any(c.startswith("ring_") for c in model.features_.spec_.raw_columns)
    assert "ring_6" in ring_hazard.spec_.raw_columns


@pytest.mark.parametrize(
    ("which", "option", "prefix", "named"),
    [
        ("ring_hazard", "navigation-ring", "ring_", "ring_0"),
        ("ground_hazard", "navigation-ground", "ground_", "ground_speed"),
        ("slide_hazard", "navigation-slide", "ground_left", "ground_left"),
        ("slide_hazard", "navigation-slide", "ring_", "ring_0"),
    ],
)
def test_cli_hazard_reads_the_optional_sensor_its_spec_names(
    model: BehaviourModel,
    train: Trajectories,
    tmp_path: Path,
    request: pytest.FixtureRequest,
    which: str,
    option: str,
    prefix: str,
    named: str,
) -> None:
    fitted = request.getfixturevalue(which)
    save_model(model, tmp_path / "model")
    write_logs(train, tmp_path / "train.parquet")
    parser = argparse.ArgumentParser()
    _cli_monitor.add_hazard_parser(parser.add_subparsers(), [])
    argv = ["hazard", str(tmp_path / "model"), "--C", "0.03", "--seed", "0", "--spec", option]
    args = [*argv, "--train", str(tmp_path / "train.parquet"), "--out", str(tmp_path / "h")]
    assert _cli_monitor.cmd_hazard(parser.parse_args(args), _Ui()) == 0
    loaded = load_hazard(tmp_path / "h")
    assert loaded.spec_ == fitted.spec_
    assert named in loaded.spec_.raw_columns
    np.testing.assert_array_equal(loaded.coef_, fitted.coef_)
    # logs without the sensor: one error line that says what to do, and nothing written
    write_logs(_without_columns(train, prefix), tmp_path / "plain.parquet")
    ui = _Ui()
    args = [*argv, "--train", str(tmp_path / "plain.parquet"), "--out", str(tmp_path / "h2")]
    assert _cli_monitor.cmd_hazard(parser.parse_args(args), ui) == 2
    message = ui.buffer.getvalue().strip().splitlines()
    assert len(message) == 1
    assert named in message[0]
    assert "--spec navigation" in message[0]
    assert not (tmp_path / "h2").exists()


def test_cli_hazard_reads_the_laser_health_when_the_logs_have_it(
    model: BehaviourModel, train: Trajectories, tmp_path: Path
) -> None:
    # a stand-in for the share of lost beams: 1 where the scan saw nothing at all
    blind = [(r.raw[:, train.column("laser_min")] >= 8.0).astype(float) for r in train]
    health = Trajectories(
        tuple(
            Trajectory(r.id, r.t, np.column_stack([r.raw, b]), r.labels, r.truth)
            for r, b in zip(train, blind, strict=True)
        ),
        (*train.columns, "laser_no_return"),
        train.label_set,
        train.rate_hz,
    )
    save_model(model, tmp_path / "model")
    write_logs(health, tmp_path / "health.parquet")
    parser = argparse.ArgumentParser()
    _cli_monitor.add_hazard_parser(parser.add_subparsers(), [])
    for option, expected in (
        ("navigation", navigation_hazard_spec(no_return=True)),
        ("navigation-ring", navigation_hazard_spec(ring=True, no_return=True)),
        ("none", HazardSpec()),
    ):
        out = tmp_path / option
        args = ["hazard", str(tmp_path / "model"), "--C", "0.03", "--spec", option,
                "--train", str(tmp_path / "health.parquet"), "--out", str(out)]  # fmt: skip
        assert _cli_monitor.cmd_hazard(parser.parse_args(args), _Ui()) == 0
        assert load_hazard(out).spec_ == expected


def test_calibrate_picks_the_best_threshold_within_the_budget(
    model: BehaviourModel, hazard: FailureHazard, held_out: Trajectories, tmp_path: Path
) -> None:
    fitted = copy.deepcopy(hazard)
    assert fitted.alarm_threshold_ is None
    choice = fitted.calibrate(model, held_out, max_false_alarms=3.0, holds_s=(0.0,))
    assert fitted.alarm_threshold_ == choice.threshold
    assert fitted.alarm_max_false_alarms_ == 3.0
    assert fitted.alarm_max_warning_share_ == 0.05  # the default cap
    assert choice.score.warning_share <= 0.05 or not choice.within_budget
    # every candidate's score from the runs' own marks and the hazard, written out here
    values = hazard.predict(model, held_out)
    c = model.features_.spec_.window
    failing = {"collision", "stuck"}
    for theta, s in choice.table:
        flagged = failures = false_alarms = 0
        normal = warning = 0.0
        for run in held_out:
            v = np.concatenate([np.zeros(c - 1), values[run.id]])
            marked = np.flatnonzero(np.isin(run.labels, sorted(failing)))
            t_f = float(run.t[marked[0]]) if marked.size else None
            alarm = v >= theta
            times = run.t[alarm]
            starts = [x for k, x in enumerate(times) if k == 0 or x - times[k - 1] > 2.0]
            ends = [x for k, x in enumerate(times) if k == len(times) - 1 or times[k + 1] - x > 2.0]
            if t_f is None:
                normal += float(run.t[-1] - run.t[0]) + 1.0 / 5.0
                warning += alarm.sum() / 5.0
                false_alarms += len(starts)
                continue
            failures += 1
            flagged += bool(np.any(alarm & (run.t >= t_f - 10.0) & (run.t <= t_f - 2.0)))
            false_alarms += sum(e < t_f - 10.0 for e in ends)
            normal += max(0.0, t_f - 10.0 - float(run.t[0]))
            warning += (alarm & (run.t < t_f - 10.0)).sum() / 5.0
        assert (s.flagged, s.failures, s.false_alarms) == (flagged, failures, false_alarms)
        assert s.normal_minutes == pytest.approx(normal / 60.0)
        assert s.warning_minutes == pytest.approx(warning / 60.0)
    ok = [(s.flagged, -s.false_alarms, theta) for theta, s in choice.table
          if s.false_alarms_per_10min < 3.0]  # fmt: skip
    assert choice.within_budget == bool(ok)
    if ok:
        best = max(x[:2] for x in ok)
        tied = sorted(theta for *key, theta in ok if tuple(key) == best)
        assert choice.threshold == tied[(len(tied) - 1) // 2]
    # saved with the hazard, and read back; a threshold outside [0, 1] is refused
    save_hazard(fitted, tmp_path / "h")
    loaded = load_hazard(tmp_path / "h")
    assert loaded.alarm_threshold_ == choice.threshold
    assert loaded.alarm_max_false_alarms_ == 3.0
    assert load_hazard(_saved(hazard, tmp_path / "plain")).alarm_threshold_ is None
    meta = json.loads((tmp_path / "h" / "hazard.json").read_text())
    meta["alarm_threshold"] = 1.5
    (tmp_path / "h" / "hazard.json").write_text(json.dumps(meta))
    with pytest.raises(ModelFileError, match=r"alarm_threshold must be a number in \[0, 1\]"):
        load_hazard(tmp_path / "h")
    meta["alarm_threshold"] = 0.5
    for budget in (10**400, True, "1", -1.0):
        meta["alarm_max_false_alarms"] = budget
        (tmp_path / "h" / "hazard.json").write_text(json.dumps(meta))
        with pytest.raises(ModelFileError, match="alarm_max_false_alarms must be a positive"):
            load_hazard(tmp_path / "h")


def _saved(hazard: FailureHazard, folder: Path) -> Path:
    save_hazard(hazard, folder)
    return folder


def test_cli_hazard_calibrates_and_the_monitor_warns_at_the_calibrated_threshold(
    model: BehaviourModel,
    hazard: FailureHazard,
    train: Trajectories,
    held_out: Trajectories,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    save_model(model, tmp_path / "model")
    write_logs(train, tmp_path / "train.parquet")
    write_logs(held_out, tmp_path / "held_out.parquet")
    parser = argparse.ArgumentParser()
    _cli_monitor.add_hazard_parser(parser.add_subparsers(), [])
    argv = ["hazard", str(tmp_path / "model"), "--train", str(tmp_path / "train.parquet")]
    argv += ["--out", str(tmp_path / "h"), "--C", "0.03", "--seed", "0"]
    argv += ["--calibrate", str(tmp_path / "held_out.parquet"), "--max-false-alarms", "3"]
    ui = _Ui()
    assert _cli_monitor.cmd_hazard(parser.parse_args(argv), ui) == 0
    expected = copy.deepcopy(hazard).calibrate(model, held_out, max_false_alarms=3.0)
    loaded = load_hazard(tmp_path / "h")
    assert (loaded.alarm_threshold_, loaded.alarm_hold_s_) == (expected.threshold, expected.hold_s)
    said = ui.out_buffer.getvalue() + ui.buffer.getvalue()
    assert f"hazard >= {expected.threshold:g}" in said
    minutes = expected.score.normal_minutes
    assert ui.buffer.getvalue().splitlines()[-1] == (
        f"warning: {minutes:.0f} min of normal running on {tmp_path / 'held_out.parquet'} "
        f"allow {0.3 * minutes:.0f} false alarms at 3 per 10 min, so new runs may raise more "
        "than the rate chosen there; calibrate on at least 133 min (docs/monitoring.md)"
    )
    # the monitor warns at the saved threshold unless --hazard-threshold says otherwise
    run = held_out[0]
    write_logs(held_out.subset([run.id]), tmp_path / "run.parquet")
    batch = hazard.predict(model, held_out)[run.id]
    base = [str(tmp_path / "model"), "--input", str(tmp_path / "run.parquet")]
    base += ["--hazard", str(tmp_path / "h")]
    for threshold, warns in ((float(batch.max()) + 1e-6, False), (float(batch.min()), True)):
        loaded.alarm_threshold_ = threshold
        save_hazard(loaded, tmp_path / "h")
        ui = _Ui()
        assert _cli_monitor.cmd(_monitor_args(*base), ui) == 0
        capsys.readouterr()
        assert ("failure hazard" in ui.buffer.getvalue()) == warns
        ui = _Ui()
        override = "0.0" if not warns else "1.0"
        assert _cli_monitor.cmd(_monitor_args(*base, "--hazard-threshold", override), ui) == 0
        capsys.readouterr()
        assert ("failure hazard" in ui.buffer.getvalue()) == (not warns)
    bad = parser.parse_args([*argv[:-2], "--max-false-alarms", "0"])
    ui = _Ui()
    assert _cli_monitor.cmd_hazard(bad, ui) == 2
    assert ui.buffer.getvalue().strip() == (
        "error: --max-false-alarms must be a positive number; got 0"
    )
    # held-out logs without a marked failure: one error line, and no hazard written
    unmarked = [r for r in held_out if not np.isin(r.labels, ["collision", "stuck"]).any()]
    write_logs(held_out.subset([r.id for r in unmarked]), tmp_path / "fine.parquet")
    ui = _Ui()
    none = [*argv[:2], *argv[2:4], "--out", str(tmp_path / "h3"), *argv[6:10]]
    none += ["--calibrate", str(tmp_path / "fine.parquet")]
    assert _cli_monitor.cmd_hazard(parser.parse_args(none), ui) == 2
    message = ui.buffer.getvalue().strip().splitlines()
    assert len(message) == 1
    assert "is marked with a failure label" in message[0]
    assert not (tmp_path / "h3").exists()


def test_hazards_calibrated_together_and_by_the_command_line(
    model: BehaviourModel,
    per_label_one_spec: tuple[FailureHazard, FailureHazard],
    held_out: Trajectories,
    tmp_path: Path,
) -> None:
    pair = [copy.deepcopy(h) for h in per_label_one_spec]
    choice = calibrate_hazards(pair, model, held_out, max_false_alarms=3.0)
    assert tuple(h.alarm_threshold_ for h in pair) == choice.thresholds
    # the OR'd alarms' score, from each hazard's batch values padded by hand
    c = model.features_.spec_.window
    values = [h.predict(model, held_out) for h in pair]
    alarms, times, fail_at = [], [], []
    for run in held_out:
        v = [np.concatenate([np.zeros(c - 1), x[run.id]]) for x in values]
        either = (v[0] >= choice.thresholds[0]) | (v[1] >= choice.thresholds[1])
        alarms.append(hold_alarms(either, run.t, choice.hold_s))
        times.append(run.t)
        marked = np.flatnonzero(np.isin(run.labels, ["collision", "stuck"]))
        fail_at.append(float(run.t[marked[0]]) if marked.size else None)
    assert score_alarms(alarms, times, fail_at) == choice.score
    assert choice.within_budget == (choice.score.false_alarms_per_10min < 3.0)
    # the command line: both folders get their threshold
    save_model(model, tmp_path / "model")
    write_logs(held_out, tmp_path / "held_out.parquet")
    for h in per_label_one_spec:
        save_hazard(h, tmp_path / h.failure_labels_[0])
    parser = argparse.ArgumentParser()
    _cli_monitor.add_calibrate_parser(parser.add_subparsers(), [])
    argv = ["calibrate", str(tmp_path / "model"), "--logs", str(tmp_path / "held_out.parquet")]
    argv += ["--hazard", str(tmp_path / "collision"), "--hazard", str(tmp_path / "stuck")]
    ui = _Ui()
    run = _cli_monitor.cmd_calibrate
    assert run(parser.parse_args([*argv, "--max-false-alarms", "3"]), ui) == 0
    saved = [load_hazard(tmp_path / name).alarm_threshold_ for name in ("collision", "stuck")]
    assert tuple(saved) == choice.thresholds
    warned = ui.buffer.getvalue().splitlines()
    if choice.within_budget:
        assert "calibrated on" in ui.out_buffer.getvalue()
    else:
        assert warned.pop(0).startswith("warning: no combination stays under 3")
    # the held-out running is minutes long: too short for a budget of 3 to carry over
    minutes = choice.score.normal_minutes
    assert 3.0 * minutes / 10 < CALIBRATION_MIN_ALLOWED_FALSE_ALARMS
    assert choice.score.allowed_false_alarms(3.0) == pytest.approx(0.3 * minutes)
    assert " ".join(warned) == (
        f"warning: {minutes:.0f} min of normal running on {tmp_path / 'held_out.parquet'} "
        f"allow {0.3 * minutes:.0f} false alarms at 3 per 10 min, so new runs may raise more "
        "than the rate chosen there; calibrate on at least 133 min (docs/monitoring.md)"
    )
    # a budget that allows 40 false alarms over them warns of nothing
    loose = 401 / minutes
    ui = _Ui()
    assert run(parser.parse_args([*argv, "--max-false-alarms", f"{loose:.6f}"]), ui) == 0
    assert "calibrated on" in ui.out_buffer.getvalue()
    assert ui.buffer.getvalue() == ""
    ui = _Ui()
    assert run(parser.parse_args([*argv, "--max-false-alarms", "-1"]), ui) == 2
    assert ui.buffer.getvalue().startswith("error: --max-false-alarms must be a positive")
    ui = _Ui()
    four = [*argv, *["--hazard", str(tmp_path / "stuck")] * 2]
    assert _cli_monitor.cmd_calibrate(parser.parse_args(four), ui) == 2
    assert "at most 3 --hazard; got 4" in ui.buffer.getvalue()
    ui = _Ui()
    twice = [*argv, "--hazard", str(tmp_path / "stuck")]
    assert run(parser.parse_args(twice), ui) == 2
    assert "two hazards watch the same failure labels (stuck)" in ui.buffer.getvalue()


def _best_of_holds(choices: list[Any]) -> Any:
    """The choice :func:`~introspect.alarms.choose_threshold` should make among holds:
    under the budget, then most flagged, then fewest false alarms, then the shortest."""
    within = [c for c in choices if c.within_budget]
    if within:
        return min(within, key=lambda c: (-c.score.flagged, c.score.false_alarms, c.hold_s))
    return min(choices, key=lambda c: (c.score.false_alarms_per_10min, -c.score.flagged, c.hold_s))


def test_calibrate_chooses_a_hold_with_the_threshold_and_saves_it(
    model: BehaviourModel,
    hazard: FailureHazard,
    per_label_one_spec: tuple[FailureHazard, FailureHazard],
    held_out: Trajectories,
    tmp_path: Path,
) -> None:
    holds = (0.0, 5.0, 10.0)
    fitted = copy.deepcopy(hazard)
    assert fitted.alarm_hold_s_ is None
    choice = fitted.calibrate(model, held_out, max_false_alarms=3.0, holds_s=holds)
    each = [copy.deepcopy(hazard).calibrate(model, held_out, 3.0, holds_s=(h,)) for h in holds]
    # each hold's score, from the batch values padded and held by hand
    c = model.features_.spec_.window
    values = hazard.predict(model, held_out)
    fail_at = []
    for run in held_out:
        marked = np.flatnonzero(np.isin(run.labels, ["collision", "stuck"]))
        fail_at.append(float(run.t[marked[0]]) if marked.size else None)
    for h, one in zip(holds, each, strict=True):
        assert one.hold_s == h
        alarms = [
            hold_alarms(np.concatenate([np.zeros(c - 1), values[r.id]]) >= one.threshold, r.t, h)
            for r in held_out
        ]
        assert score_alarms(alarms, [r.t for r in held_out], fail_at) == one.score
    expected = _best_of_holds(each)
    assert (choice.hold_s, choice.threshold, choice.score) == (
        expected.hold_s,
        expected.threshold,
        expected.score,
    )
    assert fitted.alarm_hold_s_ == choice.hold_s
    # by default calibration chooses among no hold, 5 s and 10 s
    default = copy.deepcopy(hazard).calibrate(model, held_out, 3.0)
    assert (default.hold_s, default.threshold, default.score) == (
        expected.hold_s,
        expected.threshold,
        expected.score,
    )
    # the pair, calibrated together: one hold for the monitor's warning, in both
    pair = [copy.deepcopy(h) for h in per_label_one_spec]
    joint = calibrate_hazards(pair, model, held_out, max_false_alarms=3.0, holds_s=holds)
    alone = [
        calibrate_hazards(
            [copy.deepcopy(h) for h in per_label_one_spec], model, held_out, 3.0, (h,)
        )
        for h in holds
    ]
    assert (joint.hold_s, joint.thresholds) == (
        _best_of_holds(alone).hold_s,
        _best_of_holds(alone).thresholds,
    )
    assert [h.alarm_hold_s_ for h in pair] == [joint.hold_s] * 2
    # saved and read back; a hold that is not a number of seconds >= 0 is refused
    save_hazard(fitted, tmp_path / "h")
    assert load_hazard(tmp_path / "h").alarm_hold_s_ == choice.hold_s
    assert load_hazard(_saved(hazard, tmp_path / "plain")).alarm_hold_s_ is None
    meta = json.loads((tmp_path / "h" / "hazard.json").read_text())

    def refused(key: str, bad: tuple[object, ...], message: str) -> None:
        """Each of ``bad`` as ``key`` in hazard.json is refused; then the saved value again."""
        saved = meta[key]
        for value in bad:
            meta[key] = value
            (tmp_path / "h" / "hazard.json").write_text(json.dumps(meta))
            with pytest.raises(ModelFileError, match=f"{key} must be {message}"):
                load_hazard(tmp_path / "h")
        meta[key] = saved

    refused("alarm_hold_s", (-1.0, "5", True, 10**400), "a number of seconds")
    # the warning-share cap it was chosen under, saved and checked the same way
    assert meta["alarm_max_warning_share"] == 0.05
    refused("alarm_max_warning_share", (0.0, 1.5, "0.05", False), "a share")
    meta["alarm_max_warning_share"] = None  # as hazards calibrated before session 22
    (tmp_path / "h" / "hazard.json").write_text(json.dumps(meta))
    assert load_hazard(tmp_path / "h").alarm_max_warning_share_ is None
    # how sure the budget had to be, the same way; absent (before session 32) is 0.5
    assert meta["alarm_confidence"] == 0.5
    refused("alarm_confidence", (0.4, 1.0, "0.9", True), "a probability")
    del meta["alarm_confidence"]
    (tmp_path / "h" / "hazard.json").write_text(json.dumps(meta))
    assert load_hazard(tmp_path / "h").alarm_confidence_ == 0.5
    assert load_hazard(_saved(hazard, tmp_path / "plain2")).alarm_confidence_ is None


def _rising_edges(on: np.ndarray) -> int:
    return int(np.sum(on[1:] & ~on[:-1]) + bool(on.size and on[0]))


def test_cli_monitor_holds_a_hazard_warning_and_warns_again_only_after_the_hold(
    model: BehaviourModel,
    hazard: FailureHazard,
    held_out: Trajectories,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    c = model.features_.spec_.window
    batch = hazard.predict(model, held_out)
    hold = 5.0
    # a run and a threshold at which the hazard crosses up several times, some of them
    # within 5 s of the last time it was at the threshold
    found = None
    for run in held_out:
        v = np.concatenate([np.zeros(c - 1), batch[run.id]])
        for theta in np.quantile(v, [0.5, 0.7, 0.8, 0.9, 0.95]):
            raw, held = v >= theta, hold_alarms(v >= theta, run.t, hold)
            if _rising_edges(held) < _rising_edges(raw):
                found = (run, float(theta), _rising_edges(raw), _rising_edges(held))
                break
        if found:
            break
    assert found is not None
    run, theta, n_raw, n_held = found
    save_model(model, tmp_path / "model")
    write_logs(held_out.subset([run.id]), tmp_path / "run.parquet")
    fitted = copy.deepcopy(hazard)
    fitted.alarm_threshold_, fitted.alarm_hold_s_ = theta, hold
    save_hazard(fitted, tmp_path / "h")
    base = [str(tmp_path / "model"), "--input", str(tmp_path / "run.parquet")]
    base += ["--hazard", str(tmp_path / "h")]
    # the calibrated hold by default, --hazard-hold otherwise; each JSON line says
    # whether the (held) warning is on
    v = np.concatenate([np.zeros(c - 1), batch[run.id]])
    name = hazard_name(hazard)
    for extra, expected, hold_s in (([], n_held, hold), (["--hazard-hold", "0"], n_raw, 0.0)):
        ui = _Ui()
        assert _cli_monitor.cmd(_monitor_args(*base, *extra), ui) == 0
        lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
        assert ui.buffer.getvalue().count("failure hazard") == expected
        on = hold_alarms(v >= theta, run.t, hold_s)
        assert [line["hazard_warnings"] for line in lines] == [[name] if x else [] for x in on]
    ui = _Ui()
    assert _cli_monitor.cmd(_monitor_args(*base, "--hazard-hold", "-1"), ui) == 2
    assert ui.buffer.getvalue().strip() == (
        "error: --hazard-hold must be a number of seconds >= 0; got -1"
    )


def test_cli_hazard_and_calibrate_choose_a_hold(
    model: BehaviourModel,
    hazard: FailureHazard,
    per_label_one_spec: tuple[FailureHazard, FailureHazard],
    train: Trajectories,
    held_out: Trajectories,
    tmp_path: Path,
) -> None:
    save_model(model, tmp_path / "model")
    write_logs(train, tmp_path / "train.parquet")
    write_logs(held_out, tmp_path / "held_out.parquet")
    parser = argparse.ArgumentParser()
    subparsers = parser.add_subparsers()
    _cli_monitor.add_hazard_parser(subparsers, [])
    _cli_monitor.add_calibrate_parser(subparsers, [])
    argv = ["hazard", str(tmp_path / "model"), "--train", str(tmp_path / "train.parquet")]
    argv += ["--C", "0.03", "--seed", "0", "--calibrate", str(tmp_path / "held_out.parquet")]
    argv += ["--max-false-alarms", "3", "--hold", "0", "--hold", "5"]
    ui = _Ui()
    assert (
        _cli_monitor.cmd_hazard(parser.parse_args([*argv, "--out", str(tmp_path / "h")]), ui) == 0
    )
    expected = copy.deepcopy(hazard).calibrate(model, held_out, 3.0, holds_s=(0.0, 5.0))
    assert load_hazard(tmp_path / "h").alarm_hold_s_ == expected.hold_s
    said = f"held {expected.hold_s:g} s" if expected.hold_s else "no hold"
    printed = " ".join(ui.out_buffer.getvalue().split())  # rich wraps long lines
    assert f"warn at hazard >= {expected.threshold:g}, {said}: it flagged" in printed
    ui = _Ui()
    bad = [*argv, "--hold", "-2", "--out", str(tmp_path / "h2")]
    assert _cli_monitor.cmd_hazard(parser.parse_args(bad), ui) == 2
    assert ui.buffer.getvalue().strip() == "error: --hold must be a number of seconds >= 0; got -2"
    assert not (tmp_path / "h2").exists()
    # introspect calibrate: the hold chosen with both thresholds, saved in both folders
    for h in per_label_one_spec:
        save_hazard(h, tmp_path / h.failure_labels_[0])
    cal = ["calibrate", str(tmp_path / "model"), "--logs", str(tmp_path / "held_out.parquet")]
    cal += ["--hazard", str(tmp_path / "collision"), "--hazard", str(tmp_path / "stuck")]
    cal += ["--max-false-alarms", "3", "--hold", "0", "--hold", "5", "--hold", "10"]
    ui = _Ui()
    assert _cli_monitor.cmd_calibrate(parser.parse_args(cal), ui) == 0
    pair = [copy.deepcopy(h) for h in per_label_one_spec]
    joint = calibrate_hazards(pair, model, held_out, 3.0, holds_s=(0.0, 5.0, 10.0))
    for name in ("collision", "stuck"):
        assert load_hazard(tmp_path / name).alarm_hold_s_ == joint.hold_s
    said = f"held {joint.hold_s:g} s" if joint.hold_s else "no hold"
    printed = " ".join((ui.out_buffer.getvalue() + ui.buffer.getvalue()).split())
    assert f"stuck >= {joint.thresholds[1]:g}, {said}:" in printed
    ui = _Ui()
    assert _cli_monitor.cmd_calibrate(parser.parse_args([*cal, "--hold", "nan"]), ui) == 2
    assert "--hold must be a number of seconds >= 0; got nan" in ui.buffer.getvalue()
    assert f"the warning on {joint.score.warning_share:.1%} of it" in printed

    def saved_as_the_library_chooses(**options: float) -> JointChoice:
        """The pair calibrated by the library with ``options``, checked against what the
        command saved; returns the library's choice."""
        choice = calibrate_hazards(
            [copy.deepcopy(h) for h in per_label_one_spec],
            model,
            held_out,
            3.0,
            holds_s=(0.0, 5.0, 10.0),
            **options,
        )
        for name, threshold in zip(("collision", "stuck"), choice.thresholds, strict=True):
            loaded = load_hazard(tmp_path / name)
            assert (loaded.alarm_threshold_, loaded.alarm_hold_s_) == (threshold, choice.hold_s)
        return choice

    # --max-warning-share: the cap handed to the library and saved; a share out of (0, 1]
    # is one error line for both commands
    ui = _Ui()
    uncapped = [*cal, "--max-warning-share", "1"]
    assert _cli_monitor.cmd_calibrate(parser.parse_args(uncapped), ui) == 0
    saved_as_the_library_chooses(max_warning_share=1.0)
    assert load_hazard(tmp_path / "stuck").alarm_max_warning_share_ == 1.0
    for bad in ("0", "1.5", "nan"):
        ui = _Ui()
        args = parser.parse_args([*cal, "--max-warning-share", bad])
        assert _cli_monitor.cmd_calibrate(args, ui) == 2
        assert ui.buffer.getvalue().strip() == (
            f"error: --max-warning-share must be a share in (0, 1]; got {float(bad):g}"
        )
        ui = _Ui()
        args = parser.parse_args([*argv, "--max-warning-share", bad, "--out", str(tmp_path / "h4")])
        assert _cli_monitor.cmd_hazard(args, ui) == 2
        assert "--max-warning-share must be a share in (0, 1]" in ui.buffer.getvalue()
        assert not (tmp_path / "h4").exists()
    # --confidence: handed to the library and saved; out of [0.5, 1) one error line
    ui = _Ui()
    assert _cli_monitor.cmd_calibrate(parser.parse_args([*cal, "--confidence", "0.9"]), ui) == 0
    sure = saved_as_the_library_chooses(confidence=0.9)
    assert load_hazard(tmp_path / "collision").alarm_confidence_ == 0.9
    assert sure.score.false_alarm_bound(0.9) < 3.0 or not sure.within_budget
    printed = " ".join(ui.out_buffer.getvalue().split())
    assert f"± {sure.score.false_alarm_error:.2f} false alarms per 10 min" in printed
    for bad in ("0.3", "1", "nan"):
        ui = _Ui()
        assert _cli_monitor.cmd_calibrate(parser.parse_args([*cal, "--confidence", bad]), ui) == 2
        assert ui.buffer.getvalue().strip() == (
            f"error: --confidence must be a probability in [0.5, 1); got {float(bad):g}"
        )


def test_cli_hazard_writes_the_same_bytes_on_one_or_two_blas_threads(
    model: BehaviourModel, train: Trajectories, tmp_path: Path
) -> None:
    # the hazard's features hold matrix products and its logistic fit is iterative, so a
    # last-bit difference from BLAS's threads could grow into another hazard and another
    # chosen threshold; the same seed must give the same file on any thread count
    save_model(model, tmp_path / "model")
    write_logs(train, tmp_path / "train.parquet")
    command = [sys.executable, "-m", "introspect.cli", "hazard", str(tmp_path / "model")]
    command += ["--train", str(tmp_path / "train.parquet"), "--C", "0.03", "--seed", "0", "-q"]
    children = {}
    for threads in ("1", "2"):
        env = {**os.environ, "OPENBLAS_NUM_THREADS": threads, "OMP_NUM_THREADS": threads}
        out = tmp_path / f"blas-{threads}"
        children[threads] = subprocess.Popen(
            [*command, "--out", str(out)], env=env, stderr=subprocess.PIPE
        )
    for child in children.values():
        _, stderr = child.communicate(timeout=300)
        assert child.returncode == 0, stderr
    one, two = load_hazard(tmp_path / "blas-1"), load_hazard(tmp_path / "blas-2")
    assert one.coef_ is not None
    assert two.coef_ is not None
    assert one.coef_.tobytes() == two.coef_.tobytes()
    for name in ("hazard.json", "hazard.npz"):
        assert (tmp_path / "blas-1" / name).read_bytes() == (
            tmp_path / "blas-2" / name
        ).read_bytes()
