"""Failure prediction by the online monitor, against thresholds on laser range and speed.

Data: simulated runs with injected faults (``FaultConfig(rate=0.5)``: laser failure,
runaway drive, a person walking into the robot, a person blocking the way; see
:mod:`introspect.simulate.faults`) on top of the ordinary runs, which fail by themselves
at about 12 % (the hazards of ``failure_rate`` are off: ``failure_rate = 0.12``), with the
navigator's velocity commands logged (``log_commands=True``: ``cmd_v``, ``cmd_omega``) and
a 12-sector all-round range ring (``ring_sectors=12``: ``ring_0 … ring_11``; the behaviour
model's feature spec reads neither, and the other columns are the same bit for bit with
and without them). Three disjoint sets: ``train`` (120
runs, seed 31; the model and the hazard are fitted on it), ``validation`` (240 runs, seed
32, about 210 minutes of normal running, so that one false alarm there is 0.05 per 10
minutes; every method's thresholds are chosen on it; its first 60 runs are the 60 of the
first measurements) and ``test`` (120 runs, seed 33: the numbers reported).

Protocol (docs/monitoring.md):

* a run *fails* when it ends in ``collision`` or ``stuck``; the failure time ``t_f`` is
  its last sample;
* an alarm is a sample at which the method fires; alarms closer than ``MERGE`` seconds
  form one alarm episode;
* a failure is *flagged* when an alarm fires at some ``t`` with
  ``t_f - WARN <= t <= t_f - LEAD`` (``WARN = 10 s``, ``LEAD = 2 s``); its lead time is
  ``t_f`` minus the start of the episode of the first such alarm;
* an episode is a *false alarm* when it has no sample in ``[t_f - WARN, t_f]`` of a
  failing run; *normal running* is all the time outside those intervals;
* each method's parameters maximise the share of flagged failures on ``validation``
  subject to fewer than ``FA_LIMIT`` false alarms per 10 minutes there; ties go to fewer
  false alarms.

Methods: ``monitor`` fires when P(collision within k_c windows) ≥ θ_c or P(stuck within
k_s windows) ≥ θ_s, held for m samples (k, θ, m chosen); ``monitor+novelty`` also fires
on the novelty alarm; ``baseline`` fires when the laser's minimum range is below r0, or
the speed has stayed below v0 for T s; ``hazard`` fires when the learned failure hazard
(:class:`introspect.hazard.FailureHazard`, fitted on ``train`` with the navigation
hazard spec) is at least θ, held for m samples: its horizon T, lead, regularisation C,
θ and m are chosen on ``validation``, and its test values come from the live monitor
(checked against the batch computation). ``hazard per failure label`` is two such hazards, one
fitted on the ``collision`` marks (T ∈ {5, 8, 10} s) and one on the ``stuck`` marks
(T ∈ {10, 20, 30} s), each C ∈ {0.01, 0.1} and lead 0, firing when either reaches its own
threshold (held m samples; the pair, both thresholds and m chosen on ``validation``
together; test values from one live monitor holding both). ``hazard (monitor only)`` is the same
estimator without raw-signal fields (the chosen T, lead and C; θ and m chosen again);
``hazard (no commands)`` the navigation spec without the command fields
(``navigation_hazard_spec(commands=False)``, the same way), ``hazard (with ring)`` (or
``hazard (no ring)`` with ``--ring on``) the spec with (without) the ring fields, and
``hazard (no ring, no stuck)`` the spec without the ring and without the search counts
and deadlines (the spec before them).
With ``--trees``, ``hazard (trees)`` fits scikit-learn's HistGradientBoostingClassifier
on the same features and targets (θ and m chosen on validation), for comparison. With
``--classifier trees`` (session 23) the hazards per failure label, and their calibrated
row, are ``FailureHazard(classifier="trees")`` with its default trees (400 of 31 leaves)
instead of logistic regressions, so C is not searched: 3 × 3 pairs;
``--tree-settings TREES LEAVES RATE`` sets their number of trees, leaves and learning rate
(session 26).

Options: ``--spec monitoring`` adds closing-speed fields to the feature spec (net change
of the front and minimum ranges over the window, minimum front range);
``--failure-window S`` makes the simulated observer mark the last S seconds before a
failure as the failure (default 1, the simulator's); ``--quick`` uses small sets;
``--trees`` adds the gradient-boosted comparison; ``--hazard-train N`` fits the hazards on
the first N runs of seed 31 (the model still on its own); ``--train-runs N`` fits the
model and the hazards on the first N (default 120); ``--validation-runs N`` chooses the
thresholds on the first N runs of seed 32 (default 240); ``--second-test`` also scores
the chosen hazards on 240 runs of seed 34; ``--ring on`` makes the chosen hazard read the
ring (``navigation_hazard_spec(ring=True)``; off by default: measured no better,
docs/monitoring.md); ``--ground on`` makes the hazards read the ground-speed sensor
(``navigation_hazard_spec(ground=True)``, and adds ``hazard (no ground speed)``);
``--ground velocity`` the two-axis ground-velocity sensor too
(``navigation_hazard_spec(ground=True, ground_velocity=True)``; with ``--ring on`` its
slide contact over the ring's sectors; adds ``hazard (no ground velocity)``);
``--no-return`` makes the chosen hazard read the laser's health, the share of beams
that returned nothing (``navigation_hazard_spec(no_return=True)``; session 31);
``--goal-clearance`` (with ``--ring on``) makes it read how far beyond the goal the ring
sees ahead (``navigation_hazard_spec(goal_clearance=True)``; session 32);
``--fa-confidence P`` chooses the pair and its calibration under the limit with
probability ``P`` by the run-to-run standard error of the false-alarm rate (session 32);
``--stall-after`` adds a stall timer restarted at each search's end (session 30), and
``--stall-settle K`` restarts it only at the K-th window in a row out of the search
(``StallTimer(settle=K)``; session 32);
``--save-values NPZ`` writes the chosen pair's validation values for analyses;
``--faults sessions|issue|all`` picks the fault kinds drawn from (:data:`FAULT_SETS`);
``--warning-holds 0 5 10`` lets every hazard's warning stay on for one of those many
seconds after the hazard last reached its threshold, chosen on validation with the
thresholds (``introspect.alarms.hold_alarms``; default 0, no hold, as measured before
session 21); ``--oracle`` adds oracles that read the simulator's truth: a
collision-course rule and a pursuit rule on every person's true position
(``SimRun.people``), each alone and OR'd with the hazards per failure label, and an alarm
from each fault's onset on (docs/monitoring.md, "Bounds").

The test table's last column, ``warning on``, is the share of normal running during
which the method's warning is on (``AlarmScore.warning_share``; since session 22): the
protocol counts false alarms as episodes, so a held warning's fewer episodes cost time.
``per label, calibrated`` is the pair chosen by ``calibrate_hazards`` with the library's
defaults but the holds, so its warning is on for at most 5 % of validation's normal
running.

Run: ``python benchmarks/failure_prediction.py``; it prints the tables that
docs/monitoring.md quotes.
"""

from __future__ import annotations

import argparse
import copy
import itertools
import math
import platform
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from datetime import date
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed

from introspect.alarms import _EndToEnd, hold_alarms, score_alarms
from introspect.features import FeatureField, FeatureSpec, navigation_spec
from introspect.hazard import (
    FailureHazard,
    HazardSpec,
    StallTimer,
    calibrate_hazards,
    navigation_hazard_spec,
)
from introspect.model import BehaviourModel
from introspect.monitor import FleetMonitor, novelty_reference
from introspect.simulate import FAULT_KINDS, FaultConfig, SimConfig, SimRun, generate_run
from introspect.simulate.runner import (
    COMMAND_COLUMNS,
    GROUND_COLUMNS,
    GROUND_VELOCITY_COLUMNS,
    NO_RETURN_COLUMNS,
    RAW_COLUMNS,
    ring_columns,
)
from introspect.trajectories import Trajectories

WARN = 10.0
LEAD = 2.0
MERGE = 2.0
FA_LIMIT = 1.0
RATE = 5.0
HORIZONS = (10, 25, 50)
THETAS_C = (0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.01)
THETAS_S = (0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.5, 0.7, 1.01)
HAZARD_HORIZONS_S = (5.0, 8.0, 10.0)
HAZARD_LEADS_S = (0.0, 2.0)
HAZARD_CS = (0.01, 0.1, 1.0)
LABEL_HORIZONS_S = {"collision": (5.0, 8.0, 10.0), "stuck": (10.0, 20.0, 30.0)}
"""Horizons of the hazards per failure label: a blocked robot gives up after 40 s without
progress, so ``stuck`` is foreseeable further ahead than a collision."""
LABEL_CS = (0.01, 0.1)
THETAS_H = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.98)
PERSISTS = (1, 3)
RING_SECTORS = 12
COLUMNS = (
    *RAW_COLUMNS,
    *COMMAND_COLUMNS,
    *ring_columns(RING_SECTORS),
    *GROUND_COLUMNS,
    *GROUND_VELOCITY_COLUMNS,
    *NO_RETURN_COLUMNS,
)
"""The logged columns: the 16 raw variables, the velocity commands (log_commands), the
range ring's 12 sectors (ring_sectors=12), the ground speed (log_ground_speed), the
ground velocity (log_ground_velocity) and the laser's no-return share (log_no_return;
the same runs otherwise, bit for bit)."""


@dataclass
class Run:
    id: str
    t: np.ndarray
    raw: np.ndarray
    outcome: str
    fault: str
    onset: float
    path: np.ndarray
    people: np.ndarray

    @property
    def failed(self) -> bool:
        return self.outcome in ("collision", "stuck")

    @property
    def t_fail(self) -> float:
        return float(self.t[-1])


def _recorded(r: SimRun) -> Run:
    traj = r.trajectory
    return Run(traj.id, traj.t, traj.raw, r.outcome, r.fault, r.fault_onset, r.path, r.people)


def make_set(seed: int, n: int, config: SimConfig) -> tuple[list[Run], Trajectories]:
    results: list[SimRun] = Parallel(n_jobs=2)(
        delayed(generate_run)(i, seed, config) for i in range(n)
    )
    runs = [_recorded(r) for r in results]
    from introspect.labels import NAVIGATION_LABELS

    trajectories = Trajectories(
        tuple(r.trajectory for r in results), config.columns, NAVIGATION_LABELS, RATE
    )
    return runs, trajectories


def monitor_scores(model: BehaviourModel, reference, runs: list[Run], undesired: str):  # type: ignore[no-untyped-def]
    """Per horizon k: P(undesired within k) per sample of each run; the novelty alarms."""
    out: dict[int, list[np.ndarray]] = {k: [] for k in HORIZONS}
    novelty: list[np.ndarray] = []
    for k in HORIZONS:
        fleet = FleetMonitor(
            model, len(runs), horizon=k, reference=reference, undesired=[undesired]
        )
        index = [COLUMNS.index(c) for c in fleet.columns]
        longest = max(len(r.t) for r in runs)
        p = [np.zeros(len(r.t)) for r in runs]
        alarm = [np.zeros(len(r.t), dtype=bool) for r in runs]
        for i in range(longest):
            robots = [j for j, r in enumerate(runs) if i < len(r.t)]
            samples = np.array([runs[j].raw[i, index] for j in robots])
            beliefs = fleet.update(samples, [float(runs[j].t[i]) for j in robots], robots)
            for row, j in enumerate(robots):
                p[j][i] = beliefs.undesired_probability[row]
                alarm[j][i] = beliefs.alarm[row]
        out[k] = p
        novelty = alarm
    return out, novelty


@dataclass
class Score:
    flagged: int
    failures: int
    leads: list[float]
    false_alarms: int
    normal_minutes: float
    false_alarms_clean: int
    clean_minutes: float
    warning_share: float = 0.0

    @property
    def detection(self) -> float:
        return self.flagged / max(self.failures, 1)

    @property
    def fa_per_10min(self) -> float:
        return 10.0 * self.false_alarms / max(self.normal_minutes, 1e-9)

    @property
    def fa_clean_per_10min(self) -> float:
        return 10.0 * self.false_alarms_clean / max(self.clean_minutes, 1e-9)


def score(runs: list[Run], alarms: list[np.ndarray]) -> Score:
    """The protocol's counts (introspect.alarms), and the false alarms of fault-free runs."""
    windows = {"warn_s": WARN, "lead_s": LEAD, "merge_s": MERGE}
    times = [r.t for r in runs]
    s = score_alarms(alarms, times, [r.t_fail if r.failed else None for r in runs], **windows)
    clean = [i for i, r in enumerate(runs) if not r.failed and r.fault == "none"]
    c = score_alarms(
        [alarms[i] for i in clean], [times[i] for i in clean], [None] * len(clean), **windows
    )
    return Score(
        s.flagged,
        s.failures,
        list(s.leads),
        s.false_alarms,
        s.normal_minutes,
        c.false_alarms,
        c.normal_minutes,
        s.warning_share,
    )


def baseline_alarms(runs: list[Run], r0: float, v0: float, hold: float) -> list[np.ndarray]:
    i_min = COLUMNS.index("laser_min")
    i_vx, i_vy = COLUMNS.index("vx"), COLUMNS.index("vy")
    out = []
    for run in runs:
        close = run.raw[:, i_min] < r0
        slow = np.hypot(run.raw[:, i_vx], run.raw[:, i_vy]) < v0
        if hold > 0:
            need = round(hold * RATE)
            run_len = np.zeros(len(slow), dtype=np.int64)
            for i, s in enumerate(slow):
                run_len[i] = run_len[i - 1] + 1 if s and i else int(s)
            slow_for = run_len >= need
        else:
            slow_for = np.zeros_like(slow)
        out.append(close | slow_for)
    return out


def persist(alarm: np.ndarray, m: int) -> np.ndarray:
    """Alarms that have held for the last ``m`` samples (the persistence ``m``)."""
    out = alarm.copy()
    for s in range(1, m):
        out[s:] &= alarm[:-s]
        out[:s] = False
    return out


def monitor_alarms(pc, ps, nov, params, with_novelty):  # type: ignore[no-untyped-def]
    kc, ks, tc, ts, m = params
    return [
        persist((c >= tc) | (s >= ts), m) | (n & with_novelty)
        for c, s, n in zip(pc[kc], ps[ks], nov, strict=True)
    ]


def choose(candidates):  # type: ignore[no-untyped-def]
    """The candidate with the best validation detection under the false-alarm limit."""
    ok = [
        (s.detection, -s.fa_per_10min, params)
        for params, s in candidates
        if s.fa_per_10min < FA_LIMIT
    ]
    if not ok:
        return min(candidates, key=lambda c: c[1].fa_per_10min)[0]
    return max(ok, key=lambda x: (x[0], x[1]))[2]


def per_sample(values: dict[str, np.ndarray], runs: list[Run], window: int) -> list[np.ndarray]:
    """Per-window values (batch) as one value per sample: 0 while the monitor warms up."""
    return [np.concatenate([np.zeros(window - 1), values[r.id]]) for r in runs]


def warn(runs: list[Run], alarms: list[np.ndarray], m: int, hold_s: float) -> list[np.ndarray]:
    """The warnings of raw alarms: persisting ``m`` samples, then held ``hold_s`` seconds."""
    return [hold_alarms(persist(a, m), r.t, hold_s) for a, r in zip(alarms, runs, strict=True)]


def choose_threshold(runs: list[Run], values: list[np.ndarray], holds_s: tuple[float, ...]):  # type: ignore[no-untyped-def]
    """(θ, m, hold) with the best detection under the false-alarm limit, and its score."""
    cands = [
        ((theta, m, e), score(runs, warn(runs, [v >= theta for v in values], m, e)))
        for e, theta, m in itertools.product(holds_s, THETAS_H, PERSISTS)
    ]
    best = choose(cands)
    return best, dict(cands)[best]


def hazard_online_many(model, hazards, reference, runs: list[Run]) -> list[np.ndarray]:  # type: ignore[no-untyped-def]
    """Each hazard per sample of each run, (n, H), from one live monitor holding them all."""
    fleet = FleetMonitor(model, len(runs), reference=reference, hazard=hazards)
    index = [COLUMNS.index(c) for c in fleet.columns]
    out = [np.zeros((len(r.t), len(hazards))) for r in runs]
    for i in range(max(len(r.t) for r in runs)):
        robots = [j for j, r in enumerate(runs) if i < len(r.t)]
        samples = np.array([runs[j].raw[i, index] for j in robots])
        beliefs = fleet.update(samples, [float(runs[j].t[i]) for j in robots], robots)
        assert beliefs.hazards is not None
        for row, j in enumerate(robots):
            out[j][i] = beliefs.hazards[row]
    return out


def hazard_online(model, hazard, reference, runs: list[Run]) -> list[np.ndarray]:  # type: ignore[no-untyped-def]
    """The hazard per sample of each run, from the live monitor (all runs as one fleet)."""
    return [v[:, 0] for v in hazard_online_many(model, [hazard], reference, runs)]


def label_costs(classifier: str) -> tuple[float, ...]:
    """The C searched per horizon: the logistic pair's, or one (unused) for trees."""
    return LABEL_CS if classifier == "logistic" else LABEL_CS[:1]


def per_label_hazards(
    model, train, validation, val_runs, spec, holds_s, settings, check, confidence
):  # type: ignore[no-untyped-def]
    """A hazard per failure label, OR'd: horizons, C (logistic only), thresholds,
    persistence and the warning's hold chosen jointly (``settings``: the classifier and
    its trees' settings; ``check``: and stop unless scoring run by run chooses the same;
    ``confidence``: how sure the limit must be to hold, as :func:`pair_search` reads it)."""
    c = model.features_.spec_.window
    fits: dict[str, list] = {}  # type: ignore[type-arg]
    costs = label_costs(settings["classifier"])
    for label, horizons in LABEL_HORIZONS_S.items():
        fits[label] = []
        for horizon_s, cost in itertools.product(horizons, costs):
            hazard = FailureHazard(
                horizon_s=horizon_s, lead_s=0.0, C=cost, failure_labels=[label], spec=spec,
                random_state=1, **settings,
            ).fit(model, train)  # fmt: skip
            values = per_sample(hazard.predict(model, validation), val_runs, c)
            fits[label].append((hazard, values))
    hc, hs, theta_c, theta_s, m, e = pair_search(val_runs, fits, holds_s, confidence)
    if check and pair_search_by_run(val_runs, fits, holds_s) != (hc, hs, theta_c, theta_s, m, e):
        raise SystemExit("the end-to-end pair search chose otherwise than run by run")
    alarms = warn(val_runs, or_alarms(fits_values(fits, hc, hs), theta_c, theta_s), m, e)
    s = score(val_runs, alarms)
    print(
        f"  per label: collision T={hc.horizon_s:g} s{fit_text(hc)} θ={theta_c}, stuck "
        f"T={hs.horizon_s:g} s{fit_text(hs)} θ={theta_s}, m={m}{held(e)}: validation "
        f"{s.flagged}/{s.failures}, {s.fa_per_10min:.2f} FA/10 min"
    )
    print(f"  {'':<10} {by_cause(val_runs, alarms)}")
    return hc, hs, theta_c, theta_s, m, e


def save_values(path, model, pair, validation, val_runs, chosen):  # type: ignore[no-untyped-def]
    """The chosen pair's per-sample validation values and warning settings, to an npz
    for analyses that should not refit (``--save-values``)."""
    c = model.features_.spec_.window
    collision, stuck = (per_sample(h.predict(model, validation), val_runs, c) for h in pair)
    np.savez(
        path,
        ids=np.array([r.id for r in val_runs]),
        lengths=np.array([len(r.t) for r in val_runs]),
        collision=np.concatenate(collision),
        stuck=np.concatenate(stuck),
        chosen=np.array(chosen, dtype=np.float64),
    )


def fits_values(fits, hc, hs):  # type: ignore[no-untyped-def]
    """The validation values of the two hazards chosen from ``fits``."""
    values = {id(h): v for label in fits for h, v in fits[label]}
    return values[id(hc)], values[id(hs)]


def or_alarms(values, theta_c: float, theta_s: float) -> list[np.ndarray]:  # type: ignore[no-untyped-def]
    """Either hazard at or above its threshold, per sample of each run."""
    return [(a >= theta_c) | (b >= theta_s) for a, b in zip(*values, strict=True)]


def pair_search(runs: list[Run], fits, holds_s, confidence: float = 0.5):  # type: ignore[no-untyped-def]
    """The (collision hazard, stuck hazard, θc, θs, m, hold) that flags the most failures
    under the false-alarm limit, the first best in the order of the loop, which
    :func:`pair_search_by_run` keeps. With ``confidence`` above 0.5 a combination is under
    the limit when its rate plus that many standard errors is
    (``AlarmScore.false_alarm_bound``), and ties go to the lower bound.

    Every combination is counted over all runs laid end to end
    (``introspect.alarms._EndToEnd``, the library's counting for ``choose_thresholds``),
    whose counts equal :func:`score`'s; the persistence looks back within a run only.
    """
    laid = _EndToEnd(
        [r.t for r in runs], [r.t_fail if r.failed else None for r in runs], WARN, LEAD
    )
    in_run = np.arange(laid.t.size) - laid.starts[laid.run_of]

    def persisted(alarm: np.ndarray, m: int) -> np.ndarray:
        out = alarm.copy()
        for back in range(1, m):
            out[back:] &= alarm[:-back]
        return out & (in_run >= m - 1)

    best = None
    for (hc, vc), (hs, vs) in itertools.product(fits["collision"], fits["stuck"]):
        joined_c, joined_s = np.concatenate(vc), np.concatenate(vs)
        above_c = {theta: joined_c >= theta for theta in THETAS_H}
        above_s = {theta: joined_s >= theta for theta in THETAS_H}
        for e, theta_c, theta_s, m in itertools.product(holds_s, THETAS_H, THETAS_H, PERSISTS):
            n = laid.counts(laid.held(persisted(above_c[theta_c] | above_s[theta_s], m), e), MERGE)
            rate = n.false_alarm_bound(confidence)
            key = (rate < FA_LIMIT, n.flagged / max(n.failures, 1), -rate)
            if best is None or key > best[0]:
                best = (key, hc, hs, theta_c, theta_s, m, e)
    assert best is not None
    return best[1:]


def pair_search_by_run(runs: list[Run], fits, holds_s):  # type: ignore[no-untyped-def]
    """:func:`pair_search` scored run by run with :func:`score` (the benchmark's search
    until session 23, about 20 minutes with three holds; ``--check-search`` compares)."""
    best = None
    for (hc, vc), (hs, vs) in itertools.product(fits["collision"], fits["stuck"]):
        for e, theta_c, theta_s, m in itertools.product(holds_s, THETAS_H, THETAS_H, PERSISTS):
            s = score(runs, warn(runs, or_alarms((vc, vs), theta_c, theta_s), m, e))
            key = (s.fa_per_10min < FA_LIMIT, s.detection, -s.fa_per_10min)
            if best is None or key > best[0]:
                best = (key, hc, hs, theta_c, theta_s, m, e)
    assert best is not None
    return best[1:]


def fit_text(hazard: FailureHazard) -> str:
    """A per-label hazard's fitted setting as the tables print it: C, or the trees."""
    if hazard.classifier == "trees":
        return f" trees={hazard.n_trees}x{hazard.max_leaf_nodes}"
    return f" C={hazard.C:g}"


def held(hold_s: float) -> str:
    """A chosen hold as the tables print it: nothing for none."""
    return f" E={hold_s:g}s" if hold_s else ""


CONTACT = 0.55
"""Robot radius plus a person's radius (SimConfig's defaults), metres."""
WALKING = 0.3
"""Speed (m/s) above which a person counts as walking, for the pursuit rule."""


def _lagged(x: np.ndarray, lag: int) -> np.ndarray:
    """``x`` (n, ...) as it was ``lag`` samples earlier; NaN before the first sample."""
    return np.concatenate([np.full_like(x[:lag], np.nan), x[:-lag]])[: len(x)]


def approach(run: Run, lag: int) -> tuple[np.ndarray, ...]:
    """Per sample and person, from the true positions: miss distance, time to it, gap.

    The relative velocity is the change of the person's position relative to the robot
    over the last ``lag`` samples (causal); the closest approach assumes it stays. The
    miss distance is centre to centre (contact is at CONTACT), the gap between the
    bodies. A person not yet there, or there for fewer than ``lag`` samples, never fires.
    """
    rel = run.people - run.path[:, None, :2]
    velocity = (rel - _lagged(rel, lag)) * (RATE / lag)
    with np.errstate(invalid="ignore", divide="ignore"):
        to_closest = -(rel * velocity).sum(axis=2) / (velocity**2).sum(axis=2)
        closest = rel + velocity * np.clip(to_closest, 0.0, None)[..., None]
    miss = np.hypot(closest[..., 0], closest[..., 1])
    gap = np.hypot(rel[..., 0], rel[..., 1]) - CONTACT
    bad = ~np.isfinite(miss) | ~np.isfinite(to_closest)
    return np.where(bad, np.inf, miss), np.where(bad, -np.inf, to_closest), gap


def pursuit(run: Run, lag: int) -> tuple[np.ndarray, ...]:
    """Per sample and person: how squarely the person walks at the robot, and the gap.

    The cosine of the angle between the person's own velocity (world frame, over the last
    ``lag`` samples) and the line from the person to the robot's centre, -1 unless the
    person walks faster than WALKING; and the gap between the bodies.
    """
    velocity = (run.people - _lagged(run.people, lag)) * (RATE / lag)
    to_robot = run.path[:, None, :2] - run.people
    speed = np.hypot(velocity[..., 0], velocity[..., 1])
    dist = np.hypot(to_robot[..., 0], to_robot[..., 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        cosine = (velocity * to_robot).sum(axis=2) / (speed * dist)
    walking = np.isfinite(cosine) & (speed > WALKING)
    return np.where(walking, cosine, -1.0), dist - CONTACT


@dataclass(frozen=True)
class OracleRule:
    """A rule on the people's true tracks: its grid (lag and hold last), tracks and test."""

    name: str
    grid: dict[str, tuple[float, ...]]
    tracks: Callable[[Run, int], tuple[np.ndarray, ...]]
    fires: Callable[[tuple[np.ndarray, ...], tuple[float, ...]], np.ndarray]

    def alarms(self, tracks, params) -> list[np.ndarray]:  # type: ignore[no-untyped-def]
        """Per sample of each run: someone fires, held the last ``hold`` samples."""
        *rest, lag, hold = params
        return [persist(self.fires(t, tuple(rest)).any(axis=1), int(hold)) for t in tracks[lag]]

    def tracks_of(self, runs: list[Run]):  # type: ignore[no-untyped-def]
        return {lag: [self.tracks(r, int(lag)) for r in runs] for lag in self.grid["lag"]}

    def describe(self, params: tuple[float, ...]) -> str:
        return ", ".join(f"{k} {v:g}" for k, v in zip(self.grid, params, strict=True))


COLLISION_COURSE = OracleRule(
    "collision course",
    {
        "miss <": (0.2, 0.3, 0.45, 0.6, 0.8),
        "closest in s <": (2.0, 3.0, 5.0, 8.0),
        "gap <": (1.5, 2.0, 3.0, 5.0),
        "lag": (1, 5),
        "hold": (1, 3, 5, 10),
    },
    approach,
    lambda t, p: (t[0] < p[0]) & (t[1] > 0) & (t[1] < p[1]) & (t[2] < p[2]),
)
"""Someone whose predicted closest approach is near (centre to centre, m), soon (s) and
who is within a gap (m) of the robot."""
PURSUIT = OracleRule(
    "pursuit",
    {
        "cosine >": (0.99, 0.995, 0.999),
        "gap <": (3.0, 4.0, 5.5),
        "lag": (1, 5),
        "hold": (3, 5, 10),
    },
    pursuit,
    lambda t, p: (t[0] > p[0]) & (t[1] < p[1]),
)
"""Someone walking squarely at the robot's centre (the cosine of the angle), within a gap
(m): how the simulator's pusher walks, and a lane walker only by chance."""


def onset_alarms(runs: list[Run]) -> list[np.ndarray]:
    """The fault oracle: an alarm at every sample from the injected fault's onset on."""
    return [r.t >= r.onset for r in runs]


def people_oracle(rule: OracleRule, val_runs, test_sets, base_val, base_tests):  # type: ignore[no-untyped-def]
    """The rule alone, and OR'd with another method's alarms, each chosen on validation."""
    grid = list(itertools.product(*rule.grid.values()))
    val_tracks = rule.tracks_of(val_runs)
    val_alarms = {params: rule.alarms(val_tracks, params) for params in grid}
    joint_val = {
        p: [x | y for x, y in zip(a, base_val, strict=True)] for p, a in val_alarms.items()
    }
    alone = choose([(p, score(val_runs, a)) for p, a in val_alarms.items()])
    joint = choose([(p, score(val_runs, a)) for p, a in joint_val.items()])
    for tag, params, alarms in (("alone", alone, val_alarms), ("joint", joint, joint_val)):
        s = score(val_runs, alarms[params])
        print(
            f"  {rule.name} oracle ({tag}): {rule.describe(params)}: validation "
            f"{s.flagged}/{s.failures}, {s.fa_per_10min:.2f} FA/10 min"
        )
    rows = []
    for (name, runs), base in zip(test_sets, base_tests, strict=True):
        tracks = rule.tracks_of(runs)
        a = rule.alarms(tracks, alone)
        j = [x | y for x, y in zip(rule.alarms(tracks, joint), base, strict=True)]
        rows.append((name, runs, a, j))
    return rows


def describe(name: str, params: str, s: Score) -> str:
    lead = f"{np.median(s.leads):5.1f}" if s.leads else "   - "
    return (
        f"{name:<26} {params:<34} {s.flagged:>3}/{s.failures:<3} {s.detection:6.1%}  "
        f"{lead} s   {s.fa_per_10min:5.2f}   {s.fa_clean_per_10min:5.2f}     "
        f"{s.warning_share:5.1%}"
    )


FAULT_SETS: dict[str, tuple[str, ...]] = {
    "sessions": ("laser", "runaway", "pusher", "blocker"),
    "issue": ("laser", "slip", "blocker"),
    "all": FAULT_KINDS,
}
"""The fault kinds a run's fault is drawn from, by ``--faults``: ``sessions``, the four
measured since session 9 (the default, so the numbers stay comparable); ``issue``, the
three the issue names (laser dropout, wheel slip, a person blocking the way); ``all``."""


def by_cause(runs: list[Run], alarms: list[np.ndarray]) -> dict[str, str]:
    """Flagged of failed, per fault; with how many of the missed the warning reached only
    within ``LEAD`` of the failure (too late), when any."""
    out = {}
    for cause in (*FAULT_KINDS, "none"):
        pick = [i for i, r in enumerate(runs) if r.failed and r.fault == cause]
        if not pick:
            continue
        s = score([runs[i] for i in pick], [alarms[i] for i in pick])
        late = sum(_late(runs[i], alarms[i]) for i in pick)
        out[cause] = f"{s.flagged}/{s.failures}" + (f" ({late} late)" if late else "")
    return out


def _late(run: Run, alarm: np.ndarray) -> bool:
    """Whether a failed run's warning came only after ``t_f - LEAD``: not in time."""
    in_time = alarm & (run.t >= run.t_fail - WARN) & (run.t <= run.t_fail - LEAD)
    return bool(not in_time.any() and (alarm & (run.t > run.t_fail - LEAD)).any())


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="small sets, to try the script")
    parser.add_argument("--spec", choices=("default", "monitoring"), default="default")
    parser.add_argument("--failure-window", type=float, default=1.0)
    parser.add_argument("--trees", action="store_true", help="add gradient-boosted trees")
    parser.add_argument(
        "--train-runs",
        type=int,
        default=None,
        metavar="N",
        help="fit the model and the hazards on the first N runs of seed 31 (default 120)",
    )
    parser.add_argument(
        "--hazard-train",
        type=int,
        default=None,
        metavar="N",
        help="fit the hazards on the first N runs of the training seed (N >= the model's "
        "training runs, which stay as they are): how much more failing runs help",
    )
    parser.add_argument(
        "--validation-runs",
        type=int,
        default=None,
        metavar="N",
        help="choose every method's thresholds on the first N runs of seed 32 (default "
        "240): whether a larger validation set carries its false-alarm rate over better",
    )
    parser.add_argument(
        "--second-test",
        action="store_true",
        help="also score the chosen hazards on a second test set (240 runs, seed 34)",
    )
    parser.add_argument(
        "--ring",
        choices=("on", "off"),
        default="off",
        help="whether the chosen hazard reads the range ring (default off: measured no "
        "better, docs/monitoring.md)",
    )
    parser.add_argument(
        "--ground",
        choices=("on", "off", "velocity"),
        default="off",
        help="whether the hazards read the ground-speed sensor (navigation_hazard_spec("
        "ground=True): its gap to the odometry's speed, which a wheel slip opens); "
        "velocity: and the two-axis ground-velocity sensor (ground_velocity=True)",
    )
    parser.add_argument(
        "--stall-after",
        action="store_true",
        help="add to the chosen hazard's spec a stall timer restarted only once the "
        "belief leaves search (StallTimer(reset_after=True)), as the navigator's progress "
        "clock runs on through a search and restarts at its end (session 30: no gain)",
    )
    parser.add_argument(
        "--stall-settle",
        type=int,
        default=1,
        metavar="K",
        help="with --stall-after, restart that timer only at the K-th window in a row out of "
        "search (default 1: at the first), so that a belief that breaks a long search into "
        "pieces does not restart it at every gap",
    )
    parser.add_argument(
        "--no-return",
        action="store_true",
        help="the chosen hazard also reads the laser's no-return share "
        "(navigation_hazard_spec(no_return=True)), which a failing laser raises from its "
        "first lost beams",
    )
    parser.add_argument(
        "--goal-clearance",
        action="store_true",
        help="with --ring on, the chosen hazard also reads how far beyond the goal the "
        "ring sees ahead (navigation_hazard_spec(goal_clearance=True)), which tells a blind "
        "navigator that will reach its goal from one that will not",
    )
    parser.add_argument(
        "--fa-confidence",
        type=float,
        default=0.5,
        metavar="P",
        help="how sure the hazard pair's and its calibration's false-alarm limit must be "
        "to hold on new runs (AlarmScore.false_alarm_bound; default 0.5, the validation "
        "rate itself)",
    )
    parser.add_argument(
        "--save-values",
        type=Path,
        default=None,
        metavar="NPZ",
        help="write the chosen hazard pair's per-sample validation values, with its "
        "thresholds, persistence and hold, to NPZ (for analyses of the misses)",
    )
    parser.add_argument(
        "--faults",
        choices=tuple(FAULT_SETS),
        default="sessions",
        help="the fault kinds drawn from: sessions (laser, runaway, pusher, blocker; the "
        "default), issue (laser, slip, blocker: the issue's three), all",
    )
    parser.add_argument(
        "--warning-holds",
        type=float,
        nargs="+",
        default=[0.0],
        metavar="S",
        help="candidate holds, seconds a hazard's warning stays on after the hazard last "
        "reached its threshold, chosen on validation with the thresholds (default 0: none)",
    )
    parser.add_argument(
        "--oracle",
        action="store_true",
        help="also score oracles on the simulator's truth: two rules on every person's "
        "true position (what no sensor here logs; a collision course, and walking "
        "squarely at the robot), alone and OR'd with the hazards per failure label, and "
        "an alarm from each fault's onset on",
    )
    parser.add_argument(
        "--classifier",
        choices=("logistic", "trees"),
        default="logistic",
        help="what the hazards per failure label are (default logistic; trees since session 23)",
    )
    parser.add_argument(
        "--tree-settings",
        nargs=3,
        type=float,
        default=None,
        metavar=("TREES", "LEAVES", "RATE"),
        help="with --classifier trees: the number of trees, their leaves and the learning "
        "rate (default the library's, 400 31 0.05)",
    )
    parser.add_argument(
        "--check-search",
        action="store_true",
        help="also search the pairs run by run (the search until session 23, slow) and "
        "stop unless it chooses the same",
    )
    args = parser.parse_args()
    holds_s = tuple(sorted(set(args.warning_holds)))
    if not 0.5 <= args.fa_confidence < 1:
        parser.error("--fa-confidence must be a probability in [0.5, 1)")
    if args.check_search and args.fa_confidence != 0.5:
        parser.error("--check-search scores the rate itself: leave --fa-confidence at 0.5")
    settings: dict[str, object] = {"classifier": args.classifier}
    if args.tree_settings is not None:
        n_trees, leaves, rate = args.tree_settings
        if args.classifier != "trees":
            parser.error("--tree-settings needs --classifier trees")
        if n_trees != int(n_trees) or leaves != int(leaves) or not 0 < rate <= 1:
            parser.error("--tree-settings: whole numbers of trees and leaves, a rate in (0, 1]")
        settings |= {"n_trees": int(n_trees), "max_leaf_nodes": int(leaves), "learning_rate": rate}
    if any(not (math.isfinite(h) and h >= 0) for h in holds_s):
        parser.error("--warning-holds must be numbers of seconds >= 0")
    n_train, n_val, n_test = (30, 20, 20) if args.quick else (120, 240, 120)
    if args.train_runs is not None:
        if args.train_runs < 10:
            parser.error("--train-runs must be at least 10")
        n_train = args.train_runs
    if args.validation_runs is not None:
        if args.validation_runs < 10:
            parser.error("--validation-runs must be at least 10")
        n_val = args.validation_runs
    config = SimConfig(
        failure_rate=0.12,
        failure_window=args.failure_window,
        faults=FaultConfig(rate=0.5, kinds=FAULT_SETS[args.faults]),
        log_commands=True,
        ring_sectors=RING_SECTORS,
        log_ground_speed=True,
        log_ground_velocity=True,
        log_no_return=True,
    )
    ring, ground, velocity = args.ring == "on", args.ground != "off", args.ground == "velocity"
    if args.goal_clearance and not ring:
        parser.error("--goal-clearance reads the ring: give --ring on")
    chosen_spec = navigation_hazard_spec(
        ring=ring,
        ring_sectors=RING_SECTORS,
        ground=ground,
        ground_velocity=velocity,
        no_return=args.no_return,
        goal_clearance=args.goal_clearance,
    )
    if args.stall_settle != 1 and not args.stall_after:
        parser.error("--stall-settle needs --stall-after")
    if args.stall_settle < 1:
        parser.error("--stall-settle must be a whole number of windows >= 1")
    if args.stall_after:
        after = StallTimer("goal_dist", 0.3, "search", reset_after=True, settle=args.stall_settle)
        chosen_spec = HazardSpec(
            chosen_spec.fields, (*chosen_spec.stall, after), chosen_spec.counts,
            chosen_spec.deadlines,
        )  # fmt: skip
    spec = None
    if args.spec == "monitoring":
        base = navigation_spec()
        extra = (
            FeatureField("front_change", "net_change", ("laser_front",)),
            FeatureField("min_change", "net_change", ("laser_min",)),
            FeatureField("front_min", "min", ("laser_front",)),
        )
        spec = FeatureSpec(base.fields + extra, base.window)
    print(
        f"feature spec {args.spec}, failure window {args.failure_window:g} s, "
        f"faults {args.faults} {list(config.faults.kinds)}, warning holds {list(holds_s)} s"
    )
    start = time.perf_counter()
    print(f"date {date.today()}, {platform.machine()}, python {platform.python_version()}")
    train_runs, train = make_set(31, n_train, config)
    val_runs, validation = make_set(32, n_val, config)
    test_runs, test = make_set(33, n_test, config)
    for name, rs in (("train", train_runs), ("validation", val_runs), ("test", test_runs)):
        failed = [r for r in rs if r.failed]
        minutes = sum(float(r.t[-1]) for r in rs) / 60
        kinds = {c: sum(r.fault == c for r in failed) for c in (*config.faults.kinds, "none")}
        print(f"{name}: {len(rs)} runs, {minutes:.0f} min, {len(failed)} failures by cause {kinds}")
    lags = {
        c: np.median([r.t_fail - r.onset for r in test_runs if r.failed and r.fault == c])
        for c in config.faults.kinds
        if any(r.failed and r.fault == c for r in test_runs)
    }
    print(
        "test: median seconds from fault onset to failure",
        {c: round(float(v), 1) for c, v in lags.items()},
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = BehaviourModel(random_state=1, feature_spec=spec).fit(train)
    print(f"model: |Ψ| = {model.params_.n_states}, |ξ| = {model.map_.n_evidence}")
    if args.hazard_train is not None and args.hazard_train < n_train:
        parser.error(f"--hazard-train must be at least {n_train}")
    hazard_train = train
    if args.hazard_train is not None:
        more_runs, hazard_train = make_set(31, args.hazard_train, config)
        failed = sum(r.failed for r in more_runs)
        print(f"hazards fitted on {len(more_runs)} runs of seed 31 ({failed} failures)")
    # the novelty reference from held-out runs: the training runs' likelihood is in-sample
    # and so optimistic (measured: 2.65 novelty alarms per 10 min of fault-free test
    # running with the training runs as reference, 0.38 with held-out ones)
    reference = novelty_reference(model, validation)

    val_c, val_nov = monitor_scores(model, reference, val_runs, "collision")
    val_s, _ = monitor_scores(model, reference, val_runs, "stuck")
    test_c, test_nov = monitor_scores(model, reference, test_runs, "collision")
    test_s, _ = monitor_scores(model, reference, test_runs, "stuck")

    results = {}
    grid = list(itertools.product(HORIZONS, HORIZONS, THETAS_C, THETAS_S, (1, 3)))
    for name, with_novelty in (("monitor", False), ("monitor+novelty", True)):
        cands = [
            (params, score(val_runs, monitor_alarms(val_c, val_s, val_nov, params, with_novelty)))
            for params in grid
        ]
        params = choose(cands)
        alarms = monitor_alarms(test_c, test_s, test_nov, params, with_novelty)
        kc, ks, tc, ts, m = params
        label = f"c:k={kc},θ={tc} s:k={ks},θ={ts} m={m}"
        results[name] = (label, score(test_runs, alarms), alarms)
    cands = []
    for r0, v0, hold in itertools.product(
        (0.32, 0.35, 0.38, 0.4, 0.45, 0.5, 0.6, 0.7),
        (0.02, 0.05, 0.1),
        (0.0, 5.0, 10.0, 20.0, 30.0),
    ):
        cands.append(((r0, v0, hold), score(val_runs, baseline_alarms(val_runs, r0, v0, hold))))
    r0, v0, hold = choose(cands)
    alarms = baseline_alarms(test_runs, r0, v0, hold)
    speed = f", v0={v0}, T={hold:g}s" if hold else ""
    results["baseline"] = (f"r0={r0}{speed}", score(test_runs, alarms), alarms)

    # the learned failure hazard: fitted on train, everything else chosen on validation
    c = model.features_.spec_.window
    hazard_start = time.perf_counter()
    best = None
    for horizon_s, lead_s, cost in itertools.product(HAZARD_HORIZONS_S, HAZARD_LEADS_S, HAZARD_CS):
        hazard = FailureHazard(
            horizon_s=horizon_s,
            lead_s=lead_s,
            C=cost,
            spec=chosen_spec,
            random_state=1,
        ).fit(model, hazard_train)
        values = per_sample(hazard.predict(model, validation), val_runs, c)
        (theta, m, e), s = choose_threshold(val_runs, values, holds_s)
        key = (s.fa_per_10min < FA_LIMIT, s.detection, -s.fa_per_10min)
        print(
            f"  hazard T={horizon_s:g} s lead={lead_s:g} s C={cost:g}: θ={theta} m={m}"
            f"{held(e)}, validation {s.flagged}/{s.failures}, {s.fa_per_10min:.2f} FA/10 min"
        )
        if best is None or key > best[0]:
            best = (key, hazard, theta, m, e)
    assert best is not None
    _, hazard, theta, m, e_single = best
    live = hazard_online(model, hazard, reference, test_runs)
    batch = per_sample(hazard.predict(model, test), test_runs, c)
    gap = max(float(np.abs(a - b).max()) for a, b in zip(live, batch, strict=True))
    print(
        f"hazard: {len(HAZARD_HORIZONS_S) * len(HAZARD_LEADS_S) * len(HAZARD_CS)} fits and the "
        f"test pass in {time.perf_counter() - hazard_start:.0f} s; live vs batch on the test "
        f"set: max |difference| {gap:.1e}"
    )
    label = (
        f"T={hazard.horizon_s:g}s lead={hazard.lead_s:g}s C={hazard.C:g} θ={theta} m={m}"
        f"{held(e_single)}"
    )
    alarms = warn(test_runs, [v >= theta for v in live], m, e_single)
    results["hazard"] = (label, score(test_runs, alarms), alarms)
    hazard_live = live

    def variant(spec: HazardSpec) -> tuple[str, Score, list[np.ndarray]]:
        """The chosen hazard's T, lead and C on another spec; θ and m chosen again."""
        other = FailureHazard(
            horizon_s=hazard.horizon_s, lead_s=hazard.lead_s, C=hazard.C, spec=spec, random_state=1
        ).fit(model, hazard_train)
        (theta_v, m_v, e_v), _ = choose_threshold(
            val_runs, per_sample(other.predict(model, validation), val_runs, c), holds_s
        )
        live_v = per_sample(other.predict(model, test), test_runs, c)
        alarms_v = warn(test_runs, [v >= theta_v for v in live_v], m_v, e_v)
        return f"θ={theta_v} m={m_v}{held(e_v)}", score(test_runs, alarms_v), alarms_v

    labelled_start = time.perf_counter()
    hc, hs, theta_c, theta_s, m_l, e_l = per_label_hazards(
        model, hazard_train, validation, val_runs, chosen_spec, holds_s, settings,
        args.check_search, args.fa_confidence,
    )  # fmt: skip
    if args.save_values is not None:
        save_values(
            args.save_values, model, (hc, hs), validation, val_runs, (theta_c, theta_s, m_l, e_l)
        )
    n_costs = len(label_costs(args.classifier))
    n_pairs = math.prod(len(h) * n_costs for h in LABEL_HORIZONS_S.values())
    live_l = hazard_online_many(model, [hc, hs], reference, test_runs)
    batch_l = [per_sample(h.predict(model, test), test_runs, c) for h in (hc, hs)]
    gap_l = max(
        float(np.abs(v[:, k] - batch_l[k][j]).max()) for j, v in enumerate(live_l) for k in range(2)
    )
    print(
        f"per-label hazards: {n_pairs} pairs and the test pass in "
        f"{time.perf_counter() - labelled_start:.0f} s; live vs batch: max |difference| "
        f"{gap_l:.1e}"
    )
    label = (
        f"c: T={hc.horizon_s:g}s{fit_text(hc)} θ={theta_c}; s: T={hs.horizon_s:g}s{fit_text(hs)} "
        f"θ={theta_s}; m={m_l}{held(e_l)}"
    )
    alarms = warn(
        test_runs, [(v[:, 0] >= theta_c) | (v[:, 1] >= theta_s) for v in live_l], m_l, e_l
    )
    results["hazard per failure label"] = (label, score(test_runs, alarms), alarms)

    # the same pair calibrated as a user would (introspect calibrate): thresholds chosen
    # together on validation by the library among --warning-holds, failures from the marks
    copies = [copy.deepcopy(h) for h in (hc, hs)]
    joint = calibrate_hazards(
        copies, model, validation, max_false_alarms=FA_LIMIT, holds_s=holds_s,
        confidence=args.fa_confidence,
    )  # fmt: skip
    print(
        f"  calibrate_hazards on validation: collision >= {joint.thresholds[0]:g}, stuck >= "
        f"{joint.thresholds[1]:g}{held(joint.hold_s)}: {joint.score.flagged}/"
        f"{joint.score.failures} marked, {joint.score.false_alarms_per_10min:.2f} FA/10 min"
    )
    raw = [(v[:, 0] >= joint.thresholds[0]) | (v[:, 1] >= joint.thresholds[1]) for v in live_l]
    alarms = warn(test_runs, raw, 1, joint.hold_s)
    label = f"c: θ={joint.thresholds[0]:g}; s: θ={joint.thresholds[1]:g}; m=1{held(joint.hold_s)}"
    results["per label, calibrated"] = (label, score(test_runs, alarms), alarms)

    results["hazard (monitor only)"] = variant(HazardSpec())
    if ring:
        results["hazard (no ring)"] = variant(navigation_hazard_spec())
    else:
        results["hazard (with ring)"] = variant(navigation_hazard_spec(ring=True))
    results["hazard (no ring, no stuck)"] = variant(navigation_hazard_spec(stuck=False))
    results["hazard (no commands)"] = variant(
        navigation_hazard_spec(
            commands=False,
            ring=ring,
            ring_sectors=RING_SECTORS,
            ground=ground,
            ground_velocity=velocity,
        )
    )
    if velocity:
        results["hazard (no ground velocity)"] = variant(
            navigation_hazard_spec(ring=ring, ring_sectors=RING_SECTORS, ground=True)
        )
    if ground:
        results["hazard (no ground speed)"] = variant(
            navigation_hazard_spec(ring=ring, ring_sectors=RING_SECTORS)
        )

    if args.trees:
        from sklearn.ensemble import HistGradientBoostingClassifier

        rows = hazard.features(model, hazard_train)
        targets = hazard.targets(model, hazard_train)
        x = np.concatenate([rows[k][targets[k][1]] for k in rows])
        y = np.concatenate([targets[k][0][targets[k][1]] for k in rows])
        trees = HistGradientBoostingClassifier(
            max_iter=100, max_leaf_nodes=15, early_stopping=False, random_state=1
        ).fit(x, y)

        def tree_values(trajectories: Trajectories, runs: list[Run]) -> list[np.ndarray]:
            feats = hazard.features(model, trajectories)
            return per_sample({k: trees.predict_proba(v)[:, 1] for k, v in feats.items()}, runs, c)

        (theta_t, m_t, e_t), _ = choose_threshold(
            val_runs, tree_values(validation, val_runs), holds_s
        )
        alarms = warn(test_runs, [v >= theta_t for v in tree_values(test, test_runs)], m_t, e_t)
        results["hazard (trees)"] = (
            f"θ={theta_t} m={m_t}{held(e_t)}",
            score(test_runs, alarms),
            alarms,
        )

    runs2: list[Run] = []
    pair_alarms2: list[np.ndarray] = []
    if args.second_test:
        runs2, set2 = make_set(34, 40 if args.quick else 240, config)
        single = per_sample(hazard.predict(model, set2), runs2, c)
        pair = [per_sample(h.predict(model, set2), runs2, c) for h in (hc, hs)]
        ors = [
            [(a >= tc) | (b >= ts) for a, b in zip(*pair, strict=True)]
            for tc, ts in ((theta_c, theta_s), joint.thresholds)
        ]
        rows2 = {
            "hazard": warn(runs2, [v >= theta for v in single], m, e_single),
            "hazard per failure label": warn(runs2, ors[0], m_l, e_l),
            "per label, calibrated": warn(runs2, ors[1], 1, joint.hold_s),
        }
        pair_alarms2 = rows2["hazard per failure label"]
        failed = sum(r.failed for r in runs2)
        print(f"\nsecond test set (seed 34): {len(runs2)} runs, {failed} failures, batch values")
        for name, alarms in rows2.items():
            print(f"  {describe(name, '(as chosen above)', score(runs2, alarms))}")
            print(f"  {'':<26} {by_cause(runs2, alarms)}")

    if args.oracle:
        pair_val = warn(
            val_runs,
            [
                (a >= theta_c) | (b >= theta_s)
                for a, b in zip(
                    *(per_sample(h.predict(model, validation), val_runs, c) for h in (hc, hs)),
                    strict=True,
                )
            ],
            m_l,
            e_l,
        )
        sets = [("test", test_runs)] + ([("second test set", runs2)] if runs2 else [])
        bases = [results["hazard per failure label"][2]] + ([pair_alarms2] if runs2 else [])
        per_set: dict[str, dict[str, tuple[str, list[np.ndarray]]]] = {}
        for name, runs in sets:
            per_set[name] = {"fault-onset oracle": ("(from the onset on)", onset_alarms(runs))}
        for rule in (COLLISION_COURSE, PURSUIT):
            for name, _, alone_alarms, joint_alarms in people_oracle(
                rule, val_runs, sets, pair_val, bases
            ):
                per_set[name][f"{rule.name} oracle"] = ("(chosen on validation)", alone_alarms)
                per_set[name][f"per label + {rule.name}"] = ("(chosen on validation)", joint_alarms)
        for name, runs in sets:
            if name == "test":
                for key, (params, alarms) in per_set[name].items():
                    results[key] = (params, score(runs, alarms), alarms)
                continue
            print(f"\noracles on the {name}")
            for key, (params, alarms) in per_set[name].items():
                print(f"  {describe(key, params, score(runs, alarms))}")
                print(f"  {'':<26} {by_cause(runs, alarms)}")

    print(f"\nheld-out test set: flagged >= {LEAD:g} s ahead within the last {WARN:g} s")
    print(
        f"{'method':<26} {'parameters':<34} flagged  rate    lead     FA/10min  (fault-free)"
        "  warning on"
    )
    for name, (params, s, _) in results.items():
        print(describe(name, params, s))
    print("\nflagged failures by cause (test)")
    for name, (_, _, alarms) in results.items():
        print(f"  {name:<26} {by_cause(test_runs, alarms)}")
    print("\ntrade-off on the test set (descriptive, not chosen on it): flagged / FA per 10 min")
    for theta in (0.05, 0.1, 0.2, 0.3, 0.5):
        alarms = monitor_alarms(test_c, test_s, test_nov, (10, 10, theta, theta, 1), False)
        s = score(test_runs, alarms)
        print(
            f"  monitor  P(undesired, k=10) >= {theta:<5} {s.detection:6.1%}  {s.fa_per_10min:6.2f}"
        )
    for r0 in (0.35, 0.4, 0.5, 0.6, 0.8):
        s = score(test_runs, baseline_alarms(test_runs, r0, 0.05, 0.0))
        print(f"  baseline laser_min < {r0:<12} {s.detection:6.1%}  {s.fa_per_10min:6.2f}")
    for theta in (0.3, 0.5, 0.7, 0.9):
        s = score(test_runs, [persist(v >= theta, 1) for v in hazard_live])
        print(f"  hazard >= {theta:<23} {s.detection:6.1%}  {s.fa_per_10min:6.2f}")
    print(f"\n{time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
