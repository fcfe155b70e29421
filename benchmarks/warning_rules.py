"""How the warning's rules change failure prediction: holds, a release level, a margin.

``failure_prediction.py`` chooses, on validation, a pair of hazards (one per failure
label), their thresholds and the warning's hold, and scores the choice on the test sets.
This script keeps its sets, seeds, model, the twelve hazards of its pair search and its
protocol (``introspect.alarms``), and varies two things instead:

* how hazard values become a warning. The hold (``introspect.alarms.hold_alarms``) over a
  wider range of seconds, and a *release* level: once a hazard reaches its threshold θ
  its warning stays on until the hazard falls below ``r·θ`` (hysteresis; ``r = 1`` is
  none). The release is applied per hazard, the warnings OR'd, then held;
* how the choice is made on validation. The benchmark's rule (most failures flagged
  with fewer than 1 false alarm per 10 minutes there), a lower budget, the Poisson upper
  confidence bound of the false-alarm count under the budget, and a *robust* rule whose
  thresholds' neighbours on the grid must stay under the budget too.

It prints, per family of rules and per choice rule, what validation saw and what the
test set and the second test set see, with the share of normal running during which the
warning is on: the protocol counts false-alarm *episodes*, so a long hold turns many
short alarms into one, and the time the warning is on is the price of that.

Every combination is scored at once over all runs of a set (``Concatenated``); the
script first checks that scorer against ``failure_prediction.score`` on random
combinations, count for count, and stops if they differ.

Run: ``python benchmarks/warning_rules.py --faults issue --ground on --hazard-train
1000``; ``--cache FILE.npz`` keeps the hazards' values, so a second run with other rules
skips the simulation and the fits (about 16 minutes at 1,000 training runs on 2 cores),
and refuses a cache made with other options. ``--classifier trees`` makes the hazards
gradient-boosted trees (``FailureHazard(classifier="trees")``, as
``failure_prediction.py --classifier trees``: three horizons per label, no C).
"""

from __future__ import annotations

import argparse
import itertools
import platform
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from datetime import date
from pathlib import Path

import numpy as np
from scipy.stats import chi2

sys.path.insert(0, str(Path(__file__).resolve().parent))
import failure_prediction as fp
from introspect.alarms import _EndToEnd
from introspect.hazard import FailureHazard, navigation_hazard_spec
from introspect.model import BehaviourModel
from introspect.simulate import FaultConfig, SimConfig

HazardKey = tuple[str, float, float]  # (failure label, horizon s, C)
Combo = tuple[HazardKey, HazardKey, float, float, float, float]  # kc, ks, θc, θs, r, hold
SETS = ("validation", "test", "second test")


def simulate_and_fit(faults: str, ground: bool, n_hazard: int, classifier: str):  # type: ignore[no-untyped-def]
    """The benchmark's sets (seeds 31-34) and each pair-search hazard's values per sample
    (``classifier`` as ``failure_prediction.py --classifier``: trees search no C)."""
    config = SimConfig(
        failure_rate=0.12,
        failure_window=1.0,
        faults=FaultConfig(rate=0.5, kinds=fp.FAULT_SETS[faults]),
        log_commands=True,
        ring_sectors=fp.RING_SECTORS,
        log_ground_speed=True,
    )
    spec = navigation_hazard_spec(ground=ground)
    _, train = fp.make_set(31, 120, config)
    hazard_train = fp.make_set(31, n_hazard, config)[1] if n_hazard > 120 else train
    made = [fp.make_set(seed, n, config) for seed, n in ((32, 240), (33, 120), (34, 240))]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = BehaviourModel(random_state=1).fit(train)
    window = model.features_.spec_.window
    values: dict[HazardKey, list[list[np.ndarray]]] = {}
    costs = fp.label_costs(classifier)
    for label, horizons in fp.LABEL_HORIZONS_S.items():
        for horizon, cost in itertools.product(horizons, costs):
            hazard = FailureHazard(
                horizon_s=horizon, lead_s=0.0, C=cost, failure_labels=[label], spec=spec,
                classifier=classifier, random_state=1,
            ).fit(model, hazard_train)  # fmt: skip
            values[label, horizon, cost] = [
                fp.per_sample(hazard.predict(model, trajectories), runs, window)
                for runs, trajectories in made
            ]
    return [runs for runs, _ in made], values


def save_cache(path: Path, sets: list[list[fp.Run]], values, what: str) -> None:  # type: ignore[no-untyped-def]
    """The runs' times and outcomes and the hazards' values, as plain arrays; ``what``
    names the options they were made with."""
    arrays: dict[str, np.ndarray] = {"what": np.array(what)}
    for j, runs in enumerate(sets):
        arrays[f"t{j}"] = np.concatenate([r.t for r in runs])
        arrays[f"n{j}"] = np.array([len(r.t) for r in runs])
        arrays[f"outcome{j}"] = np.array([r.outcome for r in runs])
        arrays[f"fault{j}"] = np.array([r.fault for r in runs])
        for (label, horizon, cost), per_set in values.items():
            arrays[f"v{j}|{label}|{horizon:g}|{cost:g}"] = np.concatenate(per_set[j])
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)


def load_cache(path: Path, what: str):  # type: ignore[no-untyped-def]
    """What :func:`save_cache` wrote: the runs (times and outcomes only) and the values;
    refused unless made with the options ``what`` names."""
    with np.load(path) as z:
        made = str(z["what"]) if "what" in z.files else "unrecorded options"
        if made != what:
            raise SystemExit(f"{path}: the cache was made with {made}, not {what}")
        sets = []
        for j in range(len(SETS)):
            pieces = np.split(z[f"t{j}"], np.cumsum(z[f"n{j}"])[:-1])
            empty = np.empty((0,))
            sets.append(
                [
                    fp.Run(str(k), t, empty, str(o), str(f), float("nan"), empty, empty)
                    for k, (t, o, f) in enumerate(
                        zip(pieces, z[f"outcome{j}"], z[f"fault{j}"], strict=True)
                    )
                ]
            )
        values: dict[HazardKey, list[list[np.ndarray]]] = {}
        for name in z.files:
            if name.startswith("v0|"):
                _, label, horizon, cost = name.split("|")
                key = (label, float(horizon), float(cost))
                values[key] = [
                    np.split(z[f"v{j}|{label}|{horizon}|{cost}"], np.cumsum(z[f"n{j}"])[:-1])
                    for j in range(len(SETS))
                ]
    return sets, values


class Concatenated:
    """All runs of a set end to end, so one pass scores a warning: the library's own
    counting for ``choose_thresholds`` (``introspect.alarms._EndToEnd``), which gives
    :func:`introspect.alarms.score_alarms`'s counts and warning share exactly."""

    def __init__(self, runs: list[fp.Run]) -> None:
        fail_at = [r.t_fail if r.failed else None for r in runs]
        self.laid = _EndToEnd([r.t for r in runs], fail_at, fp.WARN, fp.LEAD)
        self.failures, self.normal_minutes = self.laid.failures, self.laid.normal_minutes

    def score(self, warning: np.ndarray) -> tuple[int, int, float]:
        """(flagged failures, false alarms, warning share) of a warning at every sample."""
        c = self.laid.counts(warning, fp.MERGE)
        return c.flagged, c.false_alarms, c.warning_share

    def held(self, alarm: np.ndarray, hold_s: float) -> np.ndarray:
        """``hold_alarms`` over all runs at once."""
        return self.laid.held(alarm, hold_s)

    def rate(self, false_alarms: int) -> float:
        return 10.0 * false_alarms / self.normal_minutes


def released(values: np.ndarray, theta: float, r: float) -> np.ndarray:
    """On from a sample at or above ``theta`` until the first one below ``r * theta``."""
    if r == 1.0:
        return values >= theta
    n = np.arange(values.size)
    last_reached = np.maximum.accumulate(np.where(values >= theta, n, -1))
    last_below = np.maximum.accumulate(np.where(values < r * theta, n, -1))
    return last_reached > last_below


def check_scorer(sets: list[list[fp.Run]], values, cat: list[Concatenated]) -> None:  # type: ignore[no-untyped-def]
    """Stop unless the concatenated scorer equals the benchmark's on random combinations."""
    rng = np.random.default_rng(0)
    keys = sorted(values)
    for _ in range(8):
        kc, ks = keys[rng.integers(len(keys))], keys[rng.integers(len(keys))]
        tc, ts = (float(x) for x in rng.choice(fp.THETAS_H, 2))
        hold = float(rng.choice((0.0, 5.0, 20.0)))
        for j in range(len(SETS)):
            pairs = zip(values[kc][j], values[ks][j], strict=True)
            s = fp.score(
                sets[j], fp.warn(sets[j], [(a >= tc) | (b >= ts) for a, b in pairs], 1, hold)
            )
            v = [np.concatenate(values[k][j]) for k in (kc, ks)]
            got = cat[j].score(cat[j].held((v[0] >= tc) | (v[1] >= ts), hold))[:2]
            if got != (s.flagged, s.false_alarms):
                raise SystemExit(f"scorer differs: {got} against {s.flagged, s.false_alarms}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--faults", choices=tuple(fp.FAULT_SETS), default="sessions")
    parser.add_argument("--ground", choices=("on", "off"), default="off")
    parser.add_argument("--hazard-train", type=int, default=120, metavar="N")
    parser.add_argument("--holds", type=float, nargs="+", default=[0, 5, 10, 15, 20, 30, 60])
    parser.add_argument("--releases", type=float, nargs="+", default=[1.0, 0.5])
    parser.add_argument("--classifier", choices=("logistic", "trees"), default="logistic")
    parser.add_argument("--cache", type=Path, default=None, help="an .npz of the values")
    args = parser.parse_args()
    print(f"date {date.today()}, {platform.machine()}, python {platform.python_version()}")
    what = (
        f"faults {args.faults}, ground {args.ground}, hazards on {args.hazard_train} runs, "
        f"{args.classifier}"
    )
    print(what)
    start = time.perf_counter()
    if args.cache is not None and args.cache.exists():
        sets, values = load_cache(args.cache, what)
    else:
        sets, values = simulate_and_fit(
            args.faults, args.ground == "on", args.hazard_train, args.classifier
        )
        if args.cache is not None:
            save_cache(args.cache, sets, values, what)
    cat = [Concatenated(runs) for runs in sets]
    check_scorer(sets, values, cat)
    print(f"sets and hazards {time.perf_counter() - start:.0f} s; scorer checked")
    for name, c in zip(SETS, cat, strict=True):
        print(f"  {name}: {c.failures} failures, {c.normal_minutes:.0f} min of normal running")
    joined = {k: [np.concatenate(v[j]) for j in range(len(SETS))] for k, v in values.items()}
    table = validation_table(joined, cat[0], args.holds, args.releases)
    print(f"{len(table)} combinations scored on validation in {time.perf_counter() - start:.0f} s")
    report(table, joined, cat, args.holds, args.releases)


def validation_table(joined, cat: Concatenated, holds, releases):  # type: ignore[no-untyped-def]
    """Every combination's (flagged, false alarms) on validation."""
    memo: dict[tuple[HazardKey, float, float], np.ndarray] = {}

    def warning(key: HazardKey, theta: float, r: float) -> np.ndarray:
        if (key, theta, r) not in memo:
            memo[key, theta, r] = released(joined[key][0], theta, r)
        return memo[key, theta, r]

    collision = sorted(k for k in joined if k[0] == "collision")
    stuck = sorted(k for k in joined if k[0] == "stuck")
    table: dict[Combo, tuple[int, int, float]] = {}
    for kc, ks in itertools.product(collision, stuck):
        for tc, ts, r in itertools.product(fp.THETAS_H, fp.THETAS_H, releases):
            either = warning(kc, tc, r) | warning(ks, ts, r)
            for hold in holds:
                held = cat.held(either, hold)
                table[kc, ks, tc, ts, r, hold] = cat.score(held)
    return table


def report(table, joined, cat: list[Concatenated], holds, releases) -> None:  # type: ignore[no-untyped-def]
    """Each family's choice by each rule, and what the test sets see."""
    minutes = cat[0].normal_minutes

    def ucb(count: int, confidence: float) -> float:
        return 10.0 * chi2.ppf(confidence, 2 * count + 2) / 2.0 / minutes

    rules: dict[str, Callable[[int, float], bool]] = {
        "< 1 (the benchmark's)": lambda a, on: cat[0].rate(a) < 1.0,
        "< 0.8": lambda a, on: cat[0].rate(a) < 0.8,
        "upper 75 % bound < 1": lambda a, on: ucb(a, 0.75) < 1.0,
        "upper 90 % bound < 1": lambda a, on: ucb(a, 0.9) < 1.0,
        "< 1, on < 5 %": lambda a, on: cat[0].rate(a) < 1.0 and on < 0.05,
        "< 1, on < 2 %": lambda a, on: cat[0].rate(a) < 1.0 and on < 0.02,
    }
    short = [h for h in holds if h <= 10]
    families: dict[str, Callable[[Combo], bool]] = {
        "no hold": lambda c: c[4] == 1.0 and c[5] == 0,
        f"holds {_seconds(short)}": lambda c: c[4] == 1.0 and c[5] <= 10,
        f"holds {_seconds(holds)}": lambda c: c[4] == 1.0,
        f"release {_fractions(releases)}, no hold": lambda c: c[5] == 0,
        f"release {_fractions(releases)}, holds {_seconds(short)}": lambda c: c[5] <= 10,
    }
    for family, keep in families.items():
        print(f"\n{family}")
        for rule, ok in rules.items():
            within = [(c, x) for c, x in table.items() if keep(c) and ok(x[1], x[2])]
            if within:
                combo, (f, a, on) = max(within, key=lambda x: (x[1][0], -x[1][1], -x[0][5]))
                print(f"  {rule:22s} {_row(combo, f, a, on, cat[0], joined, cat)}")
        robust = _robust(table, keep, cat[0])
        if robust is not None:
            combo, (f, a, on) = robust
            print(f"  {'robust < 1':22s} {_row(combo, f, a, on, cat[0], joined, cat)}")


def _robust(table, keep, val: Concatenated):  # type: ignore[no-untyped-def]
    """Most flagged on average over the combination's threshold neighbours, each of which
    stays under the budget too."""
    best = None
    for combo, (f, a, on) in table.items():
        if not keep(combo) or val.rate(a) >= 1.0:
            continue
        around = [table[n] for n in _neighbours(combo)]
        if max(val.rate(x[1]) for x in around) >= 1.0:
            continue
        key = (float(np.mean([x[0] for x in around])), -a)
        if best is None or key > best[0]:
            best = (key, combo, (f, a, on))
    return None if best is None else best[1:]


def _neighbours(combo: Combo) -> Iterator[Combo]:
    kc, ks, tc, ts, r, hold = combo
    i, j = fp.THETAS_H.index(tc), fp.THETAS_H.index(ts)
    n = len(fp.THETAS_H)
    for di, dj in itertools.product((-1, 0, 1), repeat=2):
        if 0 <= i + di < n and 0 <= j + dj < n:
            yield kc, ks, fp.THETAS_H[i + di], fp.THETAS_H[j + dj], r, hold


def _row(combo: Combo, f: int, a: int, on: float, val: Concatenated, joined, cat) -> str:  # type: ignore[no-untyped-def]
    kc, ks, tc, ts, r, hold = combo
    out = [f"validation {f}/{val.failures} at {val.rate(a):.2f} (on {on:.1%})"]
    for j in (1, 2):
        warning = cat[j].held(released(joined[kc][j], tc, r) | released(joined[ks][j], ts, r), hold)
        flagged, false_alarms, on = cat[j].score(warning)
        rate = cat[j].rate(false_alarms)
        out.append(f"{SETS[j]} {flagged}/{cat[j].failures} at {rate:.2f} (on {on:.1%})")
    out.append(
        f"c: T={kc[1]:g} C={kc[2]:g} θ={tc:g}; s: T={ks[1]:g} C={ks[2]:g} θ={ts:g}; "
        f"r={r:g}, hold {hold:g} s"
    )
    return " | ".join(out)


def _seconds(holds) -> str:  # type: ignore[no-untyped-def]
    return ", ".join(f"{h:g}" for h in holds) + " s"


def _fractions(releases) -> str:  # type: ignore[no-untyped-def]
    return "r = " + ", ".join(f"{r:g}" for r in releases)


if __name__ == "__main__":
    main()
