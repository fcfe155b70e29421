"""Choosing the thresholds of hazards monitored together: all runs at once vs run by run.

``introspect calibrate`` (``calibrate_hazards`` → ``introspect.alarms.choose_thresholds``)
scores every combination of 14 candidate thresholds per hazard, at each candidate hold
(0, 5 and 10 s by default): 588 warnings for two hazards, 8,232 for three. Before
session 22 each was scored run by run with ``score_alarms``; now the runs are laid end to
end and counted in one pass (``_EndToEnd``), and only the chosen warning is scored in
full. There is no peer library for this choice, so the reference is that run-by-run
scoring, in the same process; the script checks that both choose the same warning.

Data: 240 synthetic runs at 5 Hz, 30–90 s long (about the failure benchmark's
validation set), a third ending in a marked failure, each hazard a smoothed random
series that rises before its runs' failures.

Run: ``python benchmarks/bench_calibrate.py [--repeats R]``.
"""

from __future__ import annotations

import argparse
import itertools
import platform
import statistics
import time
from datetime import date

import numpy as np

from introspect.alarms import (
    CALIBRATION_HOLDS_S,
    JOINT_THRESHOLDS,
    JointChoice,
    _better,
    _pick,
    choose_thresholds,
    failure_times,
    hold_alarms,
    score_alarms,
)
from introspect.labels import NAVIGATION_LABELS, NOMARK
from introspect.trajectories import Trajectories, Trajectory

RATE = 5.0
LABELS = ("collision", "stuck")


def synthetic(rng: np.random.Generator, n_runs: int, n_scores: int):  # type: ignore[no-untyped-def]
    """Runs with failure marks, and per score a value per sample that rises before them."""
    runs, values = [], [{} for _ in range(n_scores)]
    for k in range(n_runs):
        n = int(rng.integers(30, 90) * RATE)
        t = np.arange(n) / RATE
        labels = np.full(n, NOMARK, dtype="<U18")
        fails = rng.random() < 1 / 3
        label = LABELS[k % 2]
        if fails:
            labels[-3:] = label
        for j in range(n_scores):
            noise = np.convolve(rng.normal(size=n + 24), np.ones(25) / 25, mode="valid")
            rise = np.clip((t - t[-1] + 12.0) / 12.0, 0, 1) if fails and j % 2 == k % 2 else 0
            values[j][str(k)] = 1 / (1 + np.exp(-(6 * noise + 4 * rise - 2.5)))
        runs.append(Trajectory(str(k), t, np.zeros((n, 1)), labels))
    return Trajectories(tuple(runs), ("x",), NAVIGATION_LABELS, RATE), values


def run_by_run(values, runs: Trajectories) -> JointChoice:  # type: ignore[no-untyped-def]
    """The choice as it was made before session 22: every warning scored run by run."""
    fail_at = [failure_times(runs, LABELS)[r.id] for r in runs]
    times = [r.t for r in runs]
    best = None
    for hold in CALIBRATION_HOLDS_S:
        table = []
        for combo in itertools.product(JOINT_THRESHOLDS, repeat=len(values)):
            alarms = [
                hold_alarms(
                    np.logical_or.reduce(
                        [v[r.id] >= th for v, th in zip(values, combo, strict=True)]
                    ),
                    r.t,
                    hold,
                )
                for r in runs
            ]
            table.append((combo, score_alarms(alarms, times, fail_at)))
        combo, s, within = _pick(table, 1.0, 0.05, 0.5)
        choice = JointChoice(combo, s, within, hold)
        if best is None or _better(choice, best):
            best = choice
    assert best is not None
    return best


def at_once(values, runs: Trajectories) -> JointChoice:  # type: ignore[no-untyped-def]
    return choose_thresholds(
        values, runs, LABELS, max_warning_share=0.05, holds_s=CALIBRATION_HOLDS_S
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(f"date {date.today()}, {platform.machine()}, python {platform.python_version()}")
    rng = np.random.default_rng(0)
    runs, values = synthetic(rng, 240, 3)
    minutes = sum(float(r.t[-1]) for r in runs) / 60
    print(f"{len(runs)} runs, {minutes:.0f} min; holds {CALIBRATION_HOLDS_S}")
    two = values[:2]
    ours, theirs = [], []
    for _ in range(args.repeats):
        start = time.perf_counter()
        fast = at_once(two, runs)
        ours.append(time.perf_counter() - start)
        start = time.perf_counter()
        slow = run_by_run(two, runs)
        theirs.append(time.perf_counter() - start)
        if fast != slow:
            raise SystemExit(f"the choices differ: {fast} against {slow}")
    a, b = statistics.median(ours), statistics.median(theirs)
    print(
        f"two hazards, {len(JOINT_THRESHOLDS) ** 2 * len(CALIBRATION_HOLDS_S)} warnings: "
        f"all runs at once {a:.2f} s, run by run {b:.2f} s, ratio {b / a:.1f}x "
        f"(same choice: {fast.thresholds}, hold {fast.hold_s:g} s, "
        f"{fast.score.flagged}/{fast.score.failures} at {fast.score.false_alarms_per_10min:.2f})"
    )
    start = time.perf_counter()
    three = at_once(values, runs)
    n = len(JOINT_THRESHOLDS) ** 3 * len(CALIBRATION_HOLDS_S)
    estimate = b * len(JOINT_THRESHOLDS)  # 14 times the warnings of two
    print(
        f"three hazards, {n} warnings: all runs at once {time.perf_counter() - start:.1f} s "
        f"(run by run about {estimate:.0f} s, from the two hazards' time); chose "
        f"{three.thresholds}, hold {three.hold_s:g} s"
    )


if __name__ == "__main__":
    main()
