"""The ``introspect monitor`` command: replay a log or read JSON lines, print one belief per line.

``introspect monitor MODEL --input run.parquet`` replays a log (CSV or Parquet, the
input contract of design §2) run by run; ``--input -`` reads samples as JSON lines from
stdin, one object per line with the same columns as a log (``trajectory`` optional,
``t``, the raw columns; others ignored). Either way each update becomes one JSON line on
stdout (the :meth:`~introspect.monitor.Belief.to_dict` of the belief plus
``trajectory`` and ``hazard_warnings``), written with ``sys.stdout.write`` and flushed,
never through rich.
Alarms and failure warnings are also reported on stderr when they start; with
``--hazard DIR`` (a :class:`~introspect.hazard.FailureHazard` saved by
:func:`~introspect.hazard.save_hazard`, fitted on the same model; repeat it for hazards
that watch different failure labels) each line also holds the hazards, and a hazard
warning starts when one reaches its ``--hazard-threshold`` and stays on for
``--hazard-hold`` seconds after it last did, so a new one is reported only after
that; ``hazard_warnings`` lists the hazards whose warning is on. A malformed
line gets one error line on stderr (its number and what was wrong) and is skipped; the
stream goes on. Interleaved trajectories are monitored separately.

:func:`add_parser` adds the command to the ``introspect`` parser; :func:`cmd` runs it.

``introspect hazard MODEL --train LOGS --out DIR`` fits the failure hazard the monitor's
``--hazard`` takes (:class:`~introspect.hazard.FailureHazard`) on labelled logs whose
failures the observer marked, and saves it; :func:`add_hazard_parser` and
:func:`cmd_hazard`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, TextIO

from .errors import IntrospectError

if TYPE_CHECKING:
    from .alarms import AlarmChoice, AlarmScore
    from .hazard import FailureHazard

__all__ = [
    "add_calibrate_parser",
    "add_hazard_parser",
    "add_parser",
    "cmd",
    "cmd_calibrate",
    "cmd_hazard",
    "main",
]

EXIT_ERROR = 2


class _Console(Protocol):
    def print(self, *objects: Any, **kwargs: Any) -> None: ...


class _UiLike(Protocol):
    @property
    def err(self) -> _Console: ...

    def info(self, message: str) -> None: ...

    def detail(self, message: str) -> None: ...

    @property
    def verbose(self) -> bool: ...


def add_parser(subparsers: Any, parents: Sequence[argparse.ArgumentParser]) -> None:
    """Add ``monitor`` to the ``introspect`` sub-commands (``subparsers.add_parser``)."""
    p = subparsers.add_parser(
        "monitor",
        parents=list(parents),
        help="monitor runs online: one JSON line per update",
        description=(
            "Filter the belief over the model's states one sample at a time and print one "
            "JSON line per update: state, label, forecast, undesired-state probability, "
            "route to the end, expected time left and novelty. Alarms also go to stderr."
        ),
        epilog=(
            "examples: introspect monitor model --input run.parquet --reference train.parquet"
            " | introspect monitor model --input - < samples.jsonl"
        ),
    )
    p.add_argument("model", type=Path, help="a model folder written by 'introspect learn'")
    p.add_argument(
        "--input",
        required=True,
        help="a log to replay (.parquet or .csv), or - to read JSON lines from stdin",
    )
    p.add_argument(
        "--realtime", action="store_true", help="replay a log at the pace of its time stamps"
    )
    p.add_argument(
        "--horizon", type=int, default=10, help="windows ahead of the forecasts (default 10)"
    )
    p.add_argument(
        "--novelty-window",
        type=int,
        default=25,
        help="windows averaged in the recent log-likelihood (default 25)",
    )
    p.add_argument(
        "--reference",
        type=Path,
        default=None,
        help="training logs (or a novelty reference .json) for the novelty alarm; default: "
        "histories drawn from the model",
    )
    p.add_argument(
        "--alarm-quantile",
        type=float,
        default=0.001,
        help="novelty alarm below this quantile of the reference (default 0.001)",
    )
    p.add_argument(
        "--failure-threshold",
        type=float,
        default=0.5,
        help="warn when P(undesired within horizon) reaches this (default 0.5)",
    )
    p.add_argument(
        "--hazard",
        type=Path,
        action="append",
        default=None,
        help="a failure-hazard folder fitted on this model: each line gains 'hazard', "
        "P(failure within its horizon), and 'hazards', each by name; repeat it for "
        "hazards that watch different failure labels (e.g. collision, stuck)",
    )
    p.add_argument(
        "--hazard-threshold",
        type=float,
        action="append",
        default=None,
        help="warn when a hazard reaches this (default 0.5); one for all hazards, or one "
        "per --hazard, in the same order",
    )
    p.add_argument(
        "--hazard-hold",
        type=float,
        default=None,
        metavar="S",
        help="keep a hazard's warning on for S seconds after the hazard last reached its "
        "threshold, so that a hazard flickering round it warns once (default: the hold "
        "calibrated with the threshold, else 0)",
    )
    p.add_argument("--rate", type=float, default=5.0, help="sampling rate in Hz (default 5)")
    p.set_defaults(run=cmd)


def add_hazard_parser(subparsers: Any, parents: Sequence[argparse.ArgumentParser]) -> None:
    """Add ``hazard`` (fit a failure hazard for ``monitor --hazard``) to the sub-commands."""
    p = subparsers.add_parser(
        "hazard",
        parents=list(parents),
        help="fit a failure hazard on top of a model: P(failure within T seconds)",
        description=(
            "Fit a model of 'a failure within the next T seconds' (logistic regression or "
            "gradient-boosted trees) on labelled logs "
            "(failures marked by the observer), from what the monitor has at each update; "
            "save it for 'introspect monitor --hazard'."
        ),
        epilog="example: introspect hazard out/model --train train.parquet --out out/hazard",
    )
    p.add_argument("model", type=Path, help="a model folder written by 'introspect learn'")
    p.add_argument(
        "--train",
        type=Path,
        required=True,
        help="labelled logs (.parquet, .csv or a folder) with the failures marked",
    )
    p.add_argument("--out", type=Path, required=True, help="output hazard folder")
    p.add_argument("--horizon", type=float, default=8.0, help="T in seconds (default 8)")
    p.add_argument(
        "--lead",
        type=float,
        default=2.0,
        help="seconds before a failure left out of training (default 2)",
    )
    p.add_argument(
        "--C",
        type=float,
        default=0.1,
        help="inverse regularisation of the logistic regression (default 0.1)",
    )
    p.add_argument(
        "--classifier",
        choices=("logistic", "trees"),
        default="logistic",
        help="logistic regression, or gradient-boosted trees, which need many failing runs "
        "(hundreds of marked failures) and then flag more (default logistic)",
    )
    p.add_argument(
        "--trees",
        type=int,
        default=400,
        metavar="N",
        help="boosting iterations of --classifier trees (default 400; 100 with --leaves 63 "
        "--learning-rate 0.2 keeps a fleet of 1,000 robots above 100k updates/s and flags "
        "a few fewer failures, docs/monitoring.md)",
    )
    p.add_argument(
        "--leaves",
        type=int,
        default=31,
        metavar="N",
        help="leaves per tree of --classifier trees (default 31)",
    )
    p.add_argument(
        "--learning-rate",
        type=float,
        default=0.05,
        metavar="R",
        help="shrinkage of each tree of --classifier trees, in (0, 1] (default 0.05)",
    )
    p.add_argument(
        "--spec",
        choices=(
            "navigation",
            "navigation-ring",
            "navigation-ground",
            "navigation-slide",
            "navigation-no-commands",
            "none",
        ),
        default="navigation",
        help="raw-signal fields: the navigation task's (with the velocity-command columns "
        "cmd_v, cmd_omega), the same with an all-round range ring (columns ring_0, ring_1, "
        "...), the same with a ground-speed sensor (column ground_speed), the same with the "
        "ring, the ground speed and a ground-velocity sensor (columns ground_forward, "
        "ground_left), the same without commands, or none (the monitor's own quantities); "
        "each navigation spec also reads the laser's health when the logs have the column "
        "laser_no_return",
    )
    p.add_argument(
        "--failure-labels",
        default=None,
        help="comma-separated failure labels (default: the label set's undesired labels)",
    )
    p.add_argument(
        "--calibrate",
        type=Path,
        default=None,
        help="held-out labelled logs on which to choose the warning threshold that flags "
        "the most marked failures 2-10 s ahead within --max-false-alarms; it is saved with "
        f"the hazard and 'introspect monitor' warns at it; {_minutes_advice()}",
    )
    p.add_argument(
        "--max-false-alarms",
        type=float,
        default=1.0,
        help="the false-alarm budget of --calibrate, per 10 minutes of normal running (default 1)",
    )
    _add_hold_argument(p, "chosen with the threshold by --calibrate")
    _add_share_argument(p)
    p.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    p.add_argument("--rate", type=float, default=5.0, help="sampling rate in Hz (default 5)")
    p.set_defaults(run=cmd_hazard)


def _add_hold_argument(p: argparse.ArgumentParser, chosen: str) -> None:
    """Add ``--hold S`` (repeatable): the candidate holds of the warning, ``chosen`` how."""
    p.add_argument(
        "--hold",
        type=float,
        action="append",
        default=None,
        metavar="S",
        help=f"a candidate hold, seconds a warning stays on after its hazard last reached "
        f"its threshold, {chosen}; repeat it for several (default 0, 5 and 10; --hold 0 "
        "for none)",
    )


def _add_share_argument(p: argparse.ArgumentParser) -> None:
    """Add ``--max-warning-share``, the cap on the time the calibrated warning is on, and
    ``--confidence``, how sure its false-alarm budget must be to hold on new runs."""
    from .alarms import CALIBRATION_MAX_WARNING_SHARE

    p.add_argument(
        "--confidence",
        type=float,
        default=0.5,
        metavar="P",
        help="how sure the false-alarm budget must be to hold on new runs, a probability in "
        "[0.5, 1): a threshold is under it only when its rate plus that many standard "
        "errors (from run to run) is (default 0.5: the rate itself, which the best of many "
        "candidates overstates; docs/monitoring.md)",
    )

    p.add_argument(
        "--max-warning-share",
        type=float,
        default=CALIBRATION_MAX_WARNING_SHARE,
        metavar="F",
        help="the largest share of normal running the warning may be on, as a fraction "
        f"(default {CALIBRATION_MAX_WARNING_SHARE:g}; 1 for no cap): false alarms are "
        "counted as episodes, and a long hold makes few long ones",
    )


def _minutes_advice() -> str:
    """How much held-out running the calibration needs at the default budget, for --help."""
    from .alarms import calibration_minutes_needed

    return (
        f"at least {calibration_minutes_needed(1.0):.0f} minutes of normal running at the "
        "default budget"
    )


def add_calibrate_parser(subparsers: Any, parents: Sequence[argparse.ArgumentParser]) -> None:
    """Add ``calibrate`` (the warning thresholds of hazards monitored together)."""
    p = subparsers.add_parser(
        "calibrate",
        parents=list(parents),
        help="choose the warning thresholds of hazards that one monitor holds, together",
        description=(
            "Choose one warning threshold per hazard, together, on held-out labelled logs: "
            "the monitor warns when any hazard reaches its own, and the combination that "
            "flags the most marked failures 2-10 s ahead within --max-false-alarms is "
            "saved into each hazard folder, where 'introspect monitor' reads it."
        ),
        epilog=(
            "example: introspect calibrate out/model --hazard h-collision --hazard h-stuck "
            "--logs held-out.parquet"
        ),
    )
    p.add_argument("model", type=Path, help="a model folder written by 'introspect learn'")
    p.add_argument(
        "--hazard",
        type=Path,
        action="append",
        required=True,
        help="a hazard folder fitted on this model; repeat it for each hazard the monitor "
        "will hold (up to 3)",
    )
    p.add_argument(
        "--logs",
        type=Path,
        required=True,
        help="held-out labelled logs (.parquet, .csv or a folder) with the failures marked; "
        + _minutes_advice(),
    )
    p.add_argument(
        "--max-false-alarms",
        type=float,
        default=1.0,
        help="the budget, false alarms per 10 minutes of normal running (default 1)",
    )
    _add_hold_argument(p, "chosen with the thresholds")
    _add_share_argument(p)
    p.add_argument("--rate", type=float, default=5.0, help="sampling rate in Hz (default 5)")
    p.set_defaults(run=cmd_calibrate)


MAX_CALIBRATED = 3
"""Hazards ``introspect calibrate`` chooses together (14 ** k combinations for k)."""


def cmd_calibrate(args: argparse.Namespace, ui: _UiLike) -> int:
    """Run ``introspect calibrate``; returns the exit code (2 for bad input)."""
    from .hazard import calibrate_hazards, load_hazard, save_hazard
    from .logs import load_logs
    from .modelfile import load_model
    from .monitor import hazard_name

    budget = args.max_false_alarms
    bad = _budgets_error(args)
    if bad is not None:
        _error(ui, f"error: {bad}")
        return EXIT_ERROR
    if len(args.hazard) > MAX_CALIBRATED:
        _error(ui, f"error: give at most {MAX_CALIBRATED} --hazard; got {len(args.hazard)}")
        return EXIT_ERROR
    holds = _holds(args.hold)
    if isinstance(holds, str):
        _error(ui, f"error: {holds}")
        return EXIT_ERROR
    try:
        model = load_model(args.model)
        hazards = [load_hazard(folder) for folder in args.hazard]
        runs = load_logs(args.logs, label_set=model.label_set_, rate_hz=args.rate)
        choice = calibrate_hazards(
            hazards,
            model,
            runs,
            max_false_alarms=budget,
            holds_s=holds,
            max_warning_share=args.max_warning_share,
            confidence=args.confidence,
        )
        for hazard, folder in zip(hazards, args.hazard, strict=True):
            save_hazard(hazard, folder)
    except IntrospectError as err:
        _error(ui, f"error: {err}")
        return EXIT_ERROR
    s = choice.score
    chosen = ", ".join(
        f"{hazard_name(h)} >= {t:g}" for h, t in zip(hazards, choice.thresholds, strict=True)
    )
    chosen += _hold_text(choice.hold_s, len(holds))
    summary = (
        f"{s.flagged} of {s.failures} marked failures flagged 2-10 s ahead, at "
        f"{s.false_alarms_per_10min:.2f} ± {s.false_alarm_error:.2f} false alarms per 10 min "
        f"({s.false_alarms} in {s.normal_minutes:.0f} min of normal running, the warning on "
        f"{s.warning_share:.1%} of it)"
    )
    if choice.within_budget:
        ui.info(f"calibrated on {args.logs}: warn at {chosen}: {summary}; saved")
    else:
        _error(
            ui,
            f"warning: no combination stays under {budget:g} false alarms per 10 min "
            f"{_share_text(args.max_warning_share)}on {args.logs}; the fewest: {chosen}: "
            f"{summary}; saved",
        )
    _warn_if_short(ui, s, budget, str(args.logs))
    return 0


def _missing_sensor(spec: str, columns: Sequence[str], sectors: int) -> str | None:
    """The error line when the logs lack an optional sensor the hazard spec reads, else None."""
    if spec in ("navigation-ring", "navigation-slide") and sectors == 0:
        return (
            f"error: --spec {spec} reads an all-round range ring, but the logs have no "
            "columns ring_0, ring_1, ...; log one (the simulator logs one with --ring 12), or "
            "pass --spec navigation"
        )
    if spec in ("navigation-ground", "navigation-slide") and "ground_speed" not in columns:
        return (
            f"error: --spec {spec} compares the odometry's speed with a ground-speed "
            "sensor's, but the logs have no column ground_speed; log it (the simulator logs "
            "it with --ground-speed), or pass --spec navigation"
        )
    lacking = [c for c in ("ground_forward", "ground_left") if c not in columns]
    if spec == "navigation-slide" and lacking:
        return (
            f"error: --spec {spec} compares the odometry's velocity with a ground-velocity "
            f"sensor's, but the logs lack the columns {lacking}; log them (the simulator "
            "logs them with --ground-velocity), or pass --spec navigation-ring"
        )
    return None


def cmd_hazard(args: argparse.Namespace, ui: _UiLike) -> int:
    """Run ``introspect hazard``; returns the exit code (2 for a bad model, logs or settings)."""
    from .hazard import FailureHazard, HazardSpec, navigation_hazard_spec, save_hazard
    from .logs import load_logs
    from .modelfile import load_model

    bad = _budgets_error(args) if args.calibrate is not None else None
    if bad is not None:
        _error(ui, f"error: {bad}")
        return EXIT_ERROR
    holds = _holds(args.hold)
    if isinstance(holds, str):
        _error(ui, f"error: {holds}")
        return EXIT_ERROR
    try:
        model = load_model(args.model)
        runs = load_logs(args.train, label_set=model.label_set_, rate_hz=args.rate)
        if args.spec in ("navigation", "navigation-ring", "navigation-ground", "navigation-slide"):
            missing = [c for c in ("cmd_v", "cmd_omega") if c not in runs.columns]
            if missing:
                _error(
                    ui,
                    f"error: --spec {args.spec} compares the velocity commands with the "
                    f"motion, but the logs lack the columns {missing}; log them, or pass "
                    "--spec navigation-no-commands",
                )
                return EXIT_ERROR
        sectors = 0
        while f"ring_{sectors}" in runs.columns:
            sectors += 1
        lacking = _missing_sensor(args.spec, runs.columns, sectors)
        if lacking is not None:
            _error(ui, lacking)
            return EXIT_ERROR
        health = "laser_no_return" in runs.columns
        ring = max(sectors, 1)
        spec = {
            "navigation": navigation_hazard_spec(no_return=health),
            "navigation-ground": navigation_hazard_spec(ground=True, no_return=health),
            "navigation-ring": navigation_hazard_spec(
                ring=True, ring_sectors=ring, no_return=health
            ),
            "navigation-slide": navigation_hazard_spec(
                ring=True,
                ring_sectors=ring,
                ground=True,
                ground_velocity=True,
                no_return=health,
            ),
            "navigation-no-commands": navigation_hazard_spec(commands=False, no_return=health),
        }.get(args.spec, HazardSpec())
        labels = None
        if args.failure_labels is not None:
            labels = [x.strip() for x in args.failure_labels.split(",") if x.strip()]
        hazard = FailureHazard(
            horizon_s=args.horizon,
            lead_s=args.lead,
            failure_labels=labels,
            spec=spec,
            C=args.C,
            classifier=args.classifier,
            n_trees=args.trees,
            max_leaf_nodes=args.leaves,
            learning_rate=args.learning_rate,
            random_state=args.seed,
        ).fit(model, runs)
        if args.calibrate is not None:
            held_out = load_logs(args.calibrate, label_set=model.label_set_, rate_hz=args.rate)
            choice = hazard.calibrate(
                model,
                held_out,
                max_false_alarms=args.max_false_alarms,
                holds_s=holds,
                max_warning_share=args.max_warning_share,
                confidence=args.confidence,
            )
            _report_calibration(ui, choice, args, len(holds))
        save_hazard(hazard, args.out)
    except IntrospectError as err:
        _error(ui, f"error: {err}")
        return EXIT_ERROR
    ui.info(
        f"hazard written to {args.out}: {_classifier_text(hazard)} on "
        f"{hazard.n_features_in_} features, "
        f"{hazard.n_windows_} training windows, {hazard.n_positive_} within "
        f"{hazard.horizon_s:g} s before a marked failure ({', '.join(hazard.failure_labels_)})"
    )
    return 0


def _classifier_text(hazard: Any) -> str:
    """What the hazard's classifier is, as ``introspect hazard`` reports it."""
    if hazard.trees_ is not None:
        return f"{hazard.trees_.n_trees} gradient-boosted trees"
    return "logistic regression"


def _budgets_error(args: argparse.Namespace) -> str | None:
    """What is wrong with ``--max-false-alarms`` or ``--max-warning-share``, if anything."""
    budget, share = args.max_false_alarms, args.max_warning_share
    if not (math.isfinite(budget) and budget > 0):
        return f"--max-false-alarms must be a positive number; got {budget:g}"
    if not (math.isfinite(share) and 0 < share <= 1):
        return f"--max-warning-share must be a share in (0, 1]; got {share:g}"
    if not 0.5 <= args.confidence < 1:
        return f"--confidence must be a probability in [0.5, 1); got {args.confidence:g}"
    return None


def _share_text(share: float) -> str:
    """The warning-share cap as a failed calibration names it: nothing when there is none."""
    return "" if share >= 1 else f"with the warning on at most {share:.0%} of the time "


def _hold_text(hold_s: float, n_candidates: int) -> str:
    """The chosen hold as the calibration commands print it: nothing when none was asked."""
    if hold_s:
        return f", held {hold_s:g} s"
    return ", no hold" if n_candidates > 1 else ""


def _report_calibration(
    ui: _UiLike, choice: AlarmChoice, args: argparse.Namespace, n_holds: int
) -> None:
    """The chosen threshold and every fifth candidate's score (verbose: every one)."""
    budget, source = args.max_false_alarms, str(args.calibrate)
    s = choice.score
    lead = f", median lead {s.median_lead:.1f} s" if s.leads else ""
    held = _hold_text(choice.hold_s, n_holds)
    if choice.within_budget:
        ui.info(
            f"calibrated on {source}: warn at hazard >= {choice.threshold:g}{held}: it flagged "
            f"{s.flagged} of {s.failures} marked failures 2-10 s ahead{lead}, at "
            f"{s.false_alarms_per_10min:.2f} ± {s.false_alarm_error:.2f} false alarms per 10 "
            f"min ({s.false_alarms} in {s.normal_minutes:.0f} min of normal running, the "
            f"warning on {s.warning_share:.1%} of it)"
        )
    else:
        _error(
            ui,
            f"warning: no threshold stays under {budget:g} false alarms per 10 min "
            f"{_share_text(args.max_warning_share)}on {source}; the fewest is "
            f"{s.false_alarms_per_10min:.2f}, at hazard >= {choice.threshold:g}{held} "
            f"({s.flagged} of {s.failures} flagged), which is saved",
        )
    _warn_if_short(ui, s, budget, source)
    say = ui.detail if ui.verbose else ui.info
    for theta, row in choice.table if ui.verbose else choice.table[4::5]:
        say(
            f"  hazard >= {theta:<5g} flagged {row.flagged}/{row.failures}, "
            f"{row.false_alarms_per_10min:.2f} false alarms per 10 min"
        )


def _warn_if_short(ui: _UiLike, score: AlarmScore, budget: float, source: str) -> None:
    """Warn when the held-out normal running is too short for the rate chosen on it to
    hold on new runs (:data:`~introspect.alarms.CALIBRATION_MIN_ALLOWED_FALSE_ALARMS`)."""
    from .alarms import CALIBRATION_MIN_ALLOWED_FALSE_ALARMS as fewest
    from .alarms import calibration_minutes_needed

    allowed = score.allowed_false_alarms(budget)
    if allowed >= fewest:
        return
    needed = calibration_minutes_needed(budget)
    _error(
        ui,
        f"warning: {score.normal_minutes:.0f} min of normal running on {source} allow "
        f"{allowed:.0f} false alarms at {budget:g} per 10 min, so new runs may raise more "
        f"than the rate chosen there; calibrate on at least {needed:.0f} min "
        "(docs/monitoring.md)",
    )


def _write(record: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(record, allow_nan=False) + "\n")
    sys.stdout.flush()


def _error(ui: _UiLike, message: str) -> None:
    ui.err.print(message, markup=False, highlight=False)


class _Session:
    """One monitor per trajectory id; prints beliefs and the start of alarms."""

    def __init__(
        self,
        make: Callable[[], Any],
        ui: _UiLike,
        hazard_thresholds: dict[str, float] | None = None,
        hazard_holds: dict[str, float] | None = None,
    ) -> None:
        self._make = make
        self._ui = ui
        self._hazard_thresholds = hazard_thresholds or {}
        self._hazard_holds = hazard_holds or {}
        self._monitors: dict[str | None, Any] = {}
        self._alarmed: dict[str | None, tuple[bool, bool, frozenset[str]]] = {}
        self._last_hazardous: dict[str | None, dict[str, float]] = {}

    def monitor(self, trajectory: str | None) -> Any:
        if trajectory not in self._monitors:
            self._monitors[trajectory] = self._make()
            self._alarmed[trajectory] = (False, False, frozenset())
            self._last_hazardous[trajectory] = {}
        return self._monitors[trajectory]

    def _hazard_warnings(self, trajectory: str | None, belief: Any) -> frozenset[str]:
        """The hazards whose warning is on: at their threshold now, or within their hold."""
        from .alarms import HOLD_TOLERANCE_S

        values = belief.hazards or {}
        last = self._last_hazardous[trajectory]
        for h, theta in self._hazard_thresholds.items():
            if values.get(h, 0.0) >= theta:
                last[h] = belief.t
        return frozenset(
            h
            for h, t in last.items()
            if belief.t - t <= self._hazard_holds.get(h, 0.0) + HOLD_TOLERANCE_S
        )

    def emit(self, trajectory: str | None, belief: Any) -> None:
        hazardous = self._hazard_warnings(trajectory, belief)
        record = {"trajectory": trajectory, **belief.to_dict()}
        record["hazard_warnings"] = None if belief.hazards is None else sorted(hazardous)
        _write(record)
        alarm, warning, hazard_warning = self._alarmed[trajectory]
        name = "" if trajectory is None else f"trajectory {trajectory} "
        if belief.alarm and not alarm:
            _error(
                self._ui,
                f"alarm: {name}t={belief.t:g}: behaviour the model has not seen (novelty "
                f"{belief.novelty:.3f}, recent log-likelihood per window "
                f"{belief.recent_log_likelihood:.2f})",
            )
        if belief.failure_warning and not warning:
            _error(
                self._ui,
                f"warning: {name}t={belief.t:g}: P(undesired state within the horizon) = "
                f"{belief.undesired_probability:.2f} (now {belief.interpreted_label})",
            )
        values = belief.hazards or {}
        for h in sorted(hazardous - hazard_warning):
            what = "failure hazard" if len(values) == 1 else f"failure hazard ({h})"
            _error(
                self._ui,
                f"warning: {name}t={belief.t:g}: {what} {values[h]:.2f} (now "
                f"{belief.interpreted_label})",
            )
        self._alarmed[trajectory] = (belief.alarm, belief.failure_warning, hazardous)


def _parse_line(line: str, columns: Sequence[str]) -> tuple[str | None, float, list[float]]:
    """One JSON-lines sample as (trajectory, t, raw values in ``columns`` order).

    Raises ValueError, with what was wrong, for a malformed line.
    """
    try:
        obj = json.loads(line)
    except json.JSONDecodeError as err:
        raise ValueError(f"not valid JSON ({err.msg} at column {err.colno})") from err
    except RecursionError:
        raise ValueError("not valid JSON here (nested too deeply)") from None
    if not isinstance(obj, dict):
        raise ValueError(f"expected a JSON object per line; got {type(obj).__name__}")
    traj = obj.get("trajectory")
    trajectory = None if traj is None else str(traj)
    if "t" not in obj:
        raise ValueError("no 't' (the sample time in seconds)")
    t = _finite(obj["t"], "'t'")
    missing = [c for c in columns if c not in obj]
    if missing:
        raise ValueError(f"missing raw columns {missing}; the monitor reads {list(columns)}")
    values = [_finite(obj[c], f"column {c!r}") for c in columns]
    return trajectory, t, values


def _finite(value: Any, what: str) -> float:
    """A JSON number as a finite float; ValueError naming ``what`` otherwise.

    JSON integers have no size limit: one beyond the float range is refused here, not
    left to raise OverflowError later.
    """
    shown = repr(value) if len(repr(value)) <= 40 else repr(value)[:40] + "…"
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{what} must be a finite number; got {shown}")
    try:
        number = float(value)
    except OverflowError:
        raise ValueError(f"{what} must be a finite number; got {shown}, beyond floats") from None
    if not math.isfinite(number):
        raise ValueError(f"{what} must be a finite number; got {shown}")
    return number


def _lines(stream: TextIO) -> Iterator[str]:
    """The lines of ``stream``; bytes that are not UTF-8 are replaced, never fatal.

    A text stream decoding strictly (stdin under most locales) would raise
    UnicodeDecodeError mid-stream; reading its bytes keeps one bad line one bad line.
    """
    buffer = getattr(stream, "buffer", None)
    if buffer is None:
        yield from stream
        return
    for raw in buffer:
        yield raw.decode("utf-8", errors="replace")


def _stream(session: _Session, columns: Sequence[str], lines: Iterable[str], ui: _UiLike) -> int:
    skipped = 0
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        trajectory = None
        try:
            trajectory, t, values = _parse_line(line, columns)
            belief = session.monitor(trajectory).update(values, t)
        except (ValueError, IntrospectError) as err:
            skipped += 1
            name = "" if trajectory is None else f"trajectory {trajectory}: "
            _error(ui, f"error: line {number}: {name}{err}; line skipped")
            continue
        session.emit(trajectory, belief)
    if skipped:
        _error(ui, f"skipped {skipped} malformed line{'s' if skipped != 1 else ''}")
    return 0


def _replay(
    session: _Session,
    columns: Sequence[str],
    runs: Any,
    realtime: bool,
    ui: _UiLike,
    source: str = "the log",
) -> int:
    missing = [c for c in columns if c not in runs.columns]
    if missing:
        _error(
            ui,
            f"error: {source} lacks raw columns {missing} that the monitor reads; it has "
            f"{list(runs.columns)}",
        )
        return EXIT_ERROR
    index = [runs.column(c) for c in columns]
    for run in runs:
        monitor = session.monitor(run.id)
        start_wall = time.monotonic()
        t0 = float(run.t[0])
        for i in range(len(run)):
            if realtime:
                wait = (float(run.t[i]) - t0) - (time.monotonic() - start_wall)
                if wait > 0:
                    time.sleep(wait)
            session.emit(run.id, monitor.update(run.raw[i, index], float(run.t[i])))
    return 0


def cmd(args: argparse.Namespace, ui: _UiLike, *, stdin: TextIO | None = None) -> int:
    """Run ``introspect monitor``; returns the exit code (2 for a bad model, reference or log).

    ``stdin`` replaces ``sys.stdin`` for ``--input -`` (tests).
    """
    from .hazard import load_hazard
    from .logs import load_logs
    from .modelfile import load_model
    from .monitor import Monitor, NoveltyReference, model_novelty_reference, novelty_reference
    from .rosbag import is_bag, read_bag

    try:
        model = load_model(args.model)
        window = int(args.novelty_window)
        reference: NoveltyReference
        if args.reference is None:
            reference = model_novelty_reference(model, window)
        elif Path(args.reference).suffix.lower() == ".json":
            try:
                table = json.loads(Path(args.reference).read_text(encoding="utf-8"))
            except (OSError, json.JSONDecodeError, UnicodeDecodeError) as err:
                _error(ui, f"error: {args.reference}: cannot read the novelty reference: {err}")
                return EXIT_ERROR
            reference = NoveltyReference.from_mapping(table)
        else:
            train = load_logs(args.reference, label_set=model.label_set_, rate_hz=args.rate)
            reference = novelty_reference(model, train, window)
        hazards: list[FailureHazard] = [load_hazard(folder) for folder in args.hazard or []]
        thresholds = _hazard_thresholds(args.hazard_threshold, hazards)
        if isinstance(thresholds, str):
            _error(ui, f"error: {thresholds}")
            return EXIT_ERROR
        holds = _hazard_holds(args.hazard_hold, hazards)
        if isinstance(holds, str):
            _error(ui, f"error: {holds}")
            return EXIT_ERROR

        def make() -> Monitor:
            return Monitor(
                model,
                horizon=args.horizon,
                novelty_window=window,
                reference=reference,
                alarm_quantile=args.alarm_quantile,
                failure_threshold=args.failure_threshold,
                rate_hz=args.rate,
                hazard=hazards,
            )

        columns = make().columns
        session = _Session(make, ui, thresholds, holds)
        if args.input == "-":
            return _stream(session, columns, _lines(stdin or sys.stdin), ui)
        if is_bag(Path(args.input)):
            runs = read_bag(args.input, label_set=model.label_set_, rate_hz=args.rate)
        else:
            runs = load_logs(args.input, label_set=model.label_set_, rate_hz=args.rate)
        return _replay(session, columns, runs, args.realtime, ui, str(args.input))
    except IntrospectError as err:
        _error(ui, f"error: {err}")
        return EXIT_ERROR


def _holds(given: list[float] | None) -> list[float] | str:
    """The candidate holds of ``--hold`` (default the library's), or what is wrong."""
    from .alarms import CALIBRATION_HOLDS_S

    holds = given if given else list(CALIBRATION_HOLDS_S)
    bad = [h for h in holds if not (math.isfinite(h) and h >= 0)]
    if bad:
        return f"--hold must be a number of seconds >= 0; got {bad[0]:g}"
    return holds


def _hazard_holds(given: float | None, hazards: Sequence[FailureHazard]) -> dict[str, float] | str:
    """Each hazard's warning hold by name: ``--hazard-hold``, else the calibrated one, else 0."""
    from .monitor import hazard_name

    if given is not None and not (math.isfinite(given) and given >= 0):
        return f"--hazard-hold must be a number of seconds >= 0; got {given:g}"
    return {
        hazard_name(h): given if given is not None else (h.alarm_hold_s_ or 0.0) for h in hazards
    }


def _hazard_thresholds(
    given: list[float] | None, hazards: Sequence[FailureHazard]
) -> dict[str, float] | str:
    """Each hazard's warning threshold by name, from ``--hazard-threshold``; or what is wrong."""
    from .monitor import hazard_name

    if not given:
        return {
            hazard_name(h): 0.5 if h.alarm_threshold_ is None else h.alarm_threshold_
            for h in hazards
        }
    values = given
    if len(values) not in (1, len(hazards)) and hazards:
        return (
            f"give one --hazard-threshold, or one per --hazard ({len(hazards)}); got {len(values)}"
        )
    bad = [v for v in values if not 0.0 <= v <= 1.0]
    if bad:
        return f"--hazard-threshold must be in [0, 1]; got {bad[0]}"
    if len(values) == 1:
        values = values * len(hazards)
    return {hazard_name(h): v for h, v in zip(hazards, values, strict=True)}


class _PlainUi:
    """A minimal ui for :func:`main`: rich consoles on stdout and stderr."""

    def __init__(self) -> None:
        from rich.console import Console

        self.quiet = False
        self.verbose = False
        self.out = Console(highlight=False, soft_wrap=True)
        self.err = Console(stderr=True, highlight=False, soft_wrap=True)

    def info(self, message: str) -> None:
        self.err.print(message, markup=False, highlight=False)

    def detail(self, message: str) -> None:
        if self.verbose:
            self.info(message)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m introspect._cli_monitor MODEL --input ...`` until the command is wired in."""
    parser = argparse.ArgumentParser(prog="introspect")
    sub = parser.add_subparsers(dest="command", required=True)
    add_parser(sub, [])
    args = parser.parse_args(["monitor", *(sys.argv[1:] if argv is None else argv)])
    try:
        code: int = args.run(args, _PlainUi())
    except KeyboardInterrupt:
        return 130
    return code


if __name__ == "__main__":
    sys.exit(main())
