"""Scoring warnings against marked failures, and choosing a warning threshold.

A warning is useful when it comes early enough to act on and rarely when nothing is
wrong. This module scores per-sample alarms the way docs/monitoring.md's failure
benchmark does, from the runs' own failure marks, and picks a score's threshold on
held-out runs for a false-alarm budget:

* a run *fails* at its first sample marked with a failure label (``t_f``);
* alarms at most ``merge_s`` apart form one *episode*;
* a failure is *flagged* when an alarm fires at some ``t`` with
  ``t_f - warn_s <= t <= t_f - lead_s``; its lead time is ``t_f`` minus the start of that
  alarm's episode, so an episode that began earlier and lasted into the window is the
  warning, with its whole lead, not a false alarm;
* an episode that ends before ``t_f - warn_s`` (or any episode of a run without a
  failure) is a *false alarm*; *normal running* is all time outside the ``warn_s``
  before each failure and after it. Only a run's first failure counts;
* the *warning share* is the share of normal running during which the alarm is on.
  False alarms are counted as episodes, so one long warning counts once: the share is
  what it costs.

A warning may also be *held*: kept on for ``hold_s`` seconds after the score last
reached its threshold (:func:`hold_alarms`), so that a score flickering around its
threshold gives one warning rather than several. The choices below can choose the hold
with the threshold, and can cap the warning share, so that a long hold does not buy its
fewer episodes with a warning that is on much of the time.

Pure functions and frozen values; nothing here knows the task or prints.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np
import numpy.typing as npt

from .errors import ConfigError, InputError
from .trajectories import Trajectories

__all__ = [
    "CALIBRATION_HOLDS_S",
    "CALIBRATION_MAX_WARNING_SHARE",
    "CALIBRATION_MIN_ALLOWED_FALSE_ALARMS",
    "JOINT_THRESHOLDS",
    "AlarmChoice",
    "AlarmScore",
    "JointChoice",
    "alarm_episodes",
    "calibration_minutes_needed",
    "choose_threshold",
    "choose_thresholds",
    "failure_times",
    "hold_alarms",
    "score_alarms",
]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

WARN_S = 10.0
"""Seconds before a failure within which a warning counts (docs/monitoring.md)."""
LEAD_S = 2.0
"""Seconds before a failure by which a warning must have come."""
MERGE_S = 2.0
"""Alarms at most this many seconds apart form one episode."""
HOLD_TOLERANCE_S = 1e-9
"""Slack on a hold's end, so that a hold of a whole number of sampling steps ends on a
sample despite the times' rounding."""
CALIBRATION_HOLDS_S: tuple[float, ...] = (0.0, 5.0, 10.0)
"""The candidate holds, seconds, that a hazard's calibration chooses among by default:
chosen on held-out runs, a hold flagged more failures at about the same false-alarm rate
in the failure benchmark (docs/monitoring.md, "More failing runs, and a warning hold")."""
CALIBRATION_MAX_WARNING_SHARE = 0.05
"""The largest share of normal running a calibrated warning may be on, by default: with
the holds it kept the warning on 4 % of the time instead of 10 % in the failure
benchmark, at fewer false alarms on both test sets (docs/monitoring.md)."""
CALIBRATION_MIN_ALLOWED_FALSE_ALARMS = 40.0
"""The fewest false alarms a budget should allow over the held-out normal running
(:meth:`AlarmScore.allowed_false_alarms`) for the rate chosen there to hold on new runs;
below it the calibration commands warn. In the failure benchmark thresholds chosen on
225 minutes (22 false alarms at the limit) at 0.85 per 10 minutes raised 1.69 and 1.13 on
the two test sets; chosen on 453 minutes (45) at 0.91, they raised 1.13 and 0.72
(docs/monitoring.md, "A larger validation set")."""
JOINT_THRESHOLDS: tuple[float, ...] = (
    0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.98,
)  # fmt: skip
"""Each score's candidates in :func:`choose_thresholds` (the failure benchmark's)."""


@dataclass(frozen=True)
class AlarmScore:
    """How a set of alarms did on a set of runs.

    Attributes
    ----------
    flagged : int
        Failures with an alarm ``lead_s`` to ``warn_s`` before them.
    failures : int
    leads : tuple of float
        Each flagged failure's lead time, seconds.
    false_alarms : int
        Alarm episodes outside the ``warn_s`` before a failure.
    normal_minutes : float
        Minutes of normal running, over which the false alarms are counted.
    warning_minutes : float
        Minutes of normal running during which the alarm is on (each sample at which it
        is on counts its run's sampling interval).
    false_alarm_error : float
        The standard error of :attr:`false_alarms_per_10min` from run to run
        (:func:`_rate_error`): false alarms cluster in runs, so this is wider than a
        Poisson count's when a few runs hold many.
    """

    flagged: int
    failures: int
    leads: tuple[float, ...]
    false_alarms: int
    normal_minutes: float
    warning_minutes: float = 0.0
    false_alarm_error: float = 0.0

    @property
    def warning_share(self) -> float:
        """Share of normal running during which the alarm is on (0 without any)."""
        return self.warning_minutes / self.normal_minutes if self.normal_minutes > 0 else 0.0

    @property
    def detection(self) -> float:
        """Share of the failures flagged (0 without failures)."""
        return self.flagged / self.failures if self.failures else 0.0

    @property
    def false_alarms_per_10min(self) -> float:
        """False-alarm episodes per 10 minutes of normal running (``inf`` if there is none
        to count them over)."""
        if self.normal_minutes > 0:
            return 10.0 * self.false_alarms / self.normal_minutes
        return float("inf") if self.false_alarms else 0.0

    def false_alarm_bound(self, confidence: float) -> float:
        """The false-alarm rate per 10 minutes that new runs like these stay under with
        probability ``confidence`` (one-sided, normal approximation): the rate plus
        ``z`` standard errors. At 0.5, the rate itself."""
        _check_confidence(confidence)
        if confidence == 0.5:
            return self.false_alarms_per_10min
        return (
            self.false_alarms_per_10min + NormalDist().inv_cdf(confidence) * self.false_alarm_error
        )

    def allowed_false_alarms(self, max_false_alarms: float) -> float:
        """False-alarm episodes a budget of ``max_false_alarms`` per 10 minutes allows over
        this normal running: the count whose Poisson noise decides how well a rate chosen
        here carries over to new runs."""
        return max_false_alarms * self.normal_minutes / 10.0

    @property
    def median_lead(self) -> float:
        """Median lead time of the flagged failures, seconds (``nan`` if none)."""
        return float(np.median(self.leads)) if self.leads else float("nan")


@dataclass(frozen=True)
class AlarmChoice:
    """A threshold chosen for a false-alarm budget, and what every candidate scored.

    Attributes
    ----------
    threshold : float
        Alarm when the score is at or above it.
    score : AlarmScore
        The chosen threshold's score on the runs it was chosen on.
    within_budget : bool
        Whether any candidate stayed under the budget (and within the warning share); if
        none did, ``threshold`` is the candidate with the fewest false alarms.
    table : tuple of (float, AlarmScore)
        Every candidate threshold with its score at the chosen hold, in increasing order.
    hold_s : float
        The chosen hold, seconds (:func:`hold_alarms`; 0 for none).
    """

    threshold: float
    score: AlarmScore
    within_budget: bool
    table: tuple[tuple[float, AlarmScore], ...]
    hold_s: float = 0.0


@dataclass(frozen=True)
class JointChoice:
    """One threshold per score, chosen together: an alarm when any score reaches its own.

    Attributes
    ----------
    thresholds : tuple of float
        One per score, in the order given.
    score : AlarmScore
        The OR'd alarms' score on the runs they were chosen on.
    within_budget : bool
        Whether any combination stayed under the budget (and within the warning share);
        if none did, ``thresholds`` is the combination with the fewest false alarms.
    hold_s : float
        The chosen hold of the OR'd warning, seconds (:func:`hold_alarms`; 0 for none).
    """

    thresholds: tuple[float, ...]
    score: AlarmScore
    within_budget: bool
    hold_s: float = 0.0


def alarm_episodes(
    alarm: npt.ArrayLike, t: npt.ArrayLike, merge_s: float = MERGE_S
) -> list[tuple[float, float]]:
    """The alarm episodes ``(start, end)`` in seconds: alarms ``<= merge_s`` apart join."""
    times = np.asarray(t, dtype=np.float64)[np.asarray(alarm, dtype=bool)]
    out: list[list[float]] = []
    for x in times:
        if out and x - out[-1][1] <= merge_s:
            out[-1][1] = float(x)
        else:
            out.append([float(x), float(x)])
    return [(a, b) for a, b in out]


def hold_alarms(alarm: npt.ArrayLike, t: npt.ArrayLike, hold_s: float) -> BoolArray:
    """The alarms kept on for ``hold_s`` seconds after each: on at ``t`` when one fired
    in ``[t - hold_s, t]``.

    A monitor's warning held this way stays on through the moments its score dips
    below the threshold, and ends ``hold_s`` after the score last reached it.
    """
    a, ts = np.asarray(alarm, dtype=bool), np.asarray(t, dtype=np.float64)
    _check_hold(hold_s)
    if hold_s == 0.0:
        return a.copy()
    last = np.maximum.accumulate(np.where(a, ts, -np.inf))
    return np.asarray(ts - last <= hold_s + HOLD_TOLERANCE_S, dtype=np.bool_)


def score_alarms(
    alarms: Sequence[npt.ArrayLike],
    times: Sequence[npt.ArrayLike],
    fail_at: Sequence[float | None],
    *,
    warn_s: float = WARN_S,
    lead_s: float = LEAD_S,
    merge_s: float = MERGE_S,
) -> AlarmScore:
    """Score per-sample alarms of several runs against their failure times.

    Parameters
    ----------
    alarms : sequence of bool arrays
        One per run, one value per sample.
    times : sequence of float arrays
        The samples' times, seconds, increasing.
    fail_at : sequence of float or None
        Each run's failure time (:func:`failure_times`), ``None`` for a run that does not
        fail.
    warn_s, lead_s, merge_s : float
        The protocol's windows (module docstring).

    Returns
    -------
    AlarmScore
    """
    _check_windows(warn_s, lead_s, merge_s)
    if not len(alarms) == len(times) == len(fail_at):
        raise InputError(
            f"alarms, times and failure times must be one per run; got {len(alarms)}, "
            f"{len(times)} and {len(fail_at)}"
        )
    flagged = failures = false_alarms = 0
    leads: list[float] = []
    normal = warning = 0.0
    run_false_alarms: list[int] = []
    run_normal: list[float] = []
    for k, (alarm, t, t_f) in enumerate(zip(alarms, times, fail_at, strict=True)):
        a, ts = np.asarray(alarm, dtype=bool), np.asarray(t, dtype=np.float64)
        if a.shape != ts.shape or a.ndim != 1:
            raise InputError(f"run {k}: its alarms {a.shape} and times {ts.shape} differ in shape")
        if not np.all(np.diff(ts) > 0):
            raise InputError(f"run {k}: its times must increase")
        if ts.size == 0:
            continue
        episodes = alarm_episodes(a, ts, merge_s)
        step = _step(ts)
        if t_f is None:
            run_normal.append(_duration(ts))
            normal += run_normal[-1]
            warning += step * int(a.sum())
            run_false_alarms.append(len(episodes))
            false_alarms += len(episodes)
            continue
        failures += 1
        lo, hi = t_f - warn_s, t_f - lead_s
        run_normal.append(max(0.0, lo - float(ts[0])))
        normal += run_normal[-1]
        warning += step * int(np.count_nonzero(a & (ts < lo)))
        early = ts[a & (ts >= lo) & (ts <= hi)]
        if early.size:
            flagged += 1
            first = float(early[0])
            start = next(s for s, e in episodes if s <= first <= e)
            leads.append(t_f - start)
        run_false_alarms.append(sum(1 for _, e in episodes if e < lo))
        false_alarms += run_false_alarms[-1]
    error = _rate_error(np.array(run_false_alarms), np.array(run_normal))
    return AlarmScore(
        flagged, failures, tuple(leads), false_alarms, normal / 60.0, warning / 60.0, error
    )


def _rate_error(false_alarms: IntArray, normal_s: FloatArray) -> float:
    """The standard error of the false-alarm rate per 10 minutes, runs as the units.

    The rate is a ratio of sums over runs, ``A / M``; its error is the ratio estimator's,
    ``sqrt(n / (n - 1) * sum((a_i - r m_i)^2)) / M`` with ``r = A / M``, so a rate carried
    by a few runs full of false alarms is read as less certain than the same count spread
    over many (0 with fewer than two runs or no normal running).
    """
    total = float(normal_s.sum())
    n = false_alarms.size
    if n < 2 or total <= 0.0:
        return 0.0
    residual = false_alarms - (float(false_alarms.sum()) / total) * normal_s
    return float(600.0 * np.sqrt(n / (n - 1) * float(np.dot(residual, residual))) / total)


def failure_times(runs: Trajectories, failure_labels: Sequence[str]) -> dict[str, float | None]:
    """Each run's failure time: its first sample marked with a failure label, or ``None``.

    Raises
    ------
    ConfigError
        If a failure label is not in the runs' label set.
    """
    names = runs.label_set.names
    unknown = [label for label in failure_labels if label not in names]
    if unknown or not failure_labels:
        raise ConfigError(
            f"failure labels must be some of the label set's {list(names)}; got "
            f"{list(failure_labels)}"
        )
    out: dict[str, float | None] = {}
    for run in runs:
        marked = np.flatnonzero(np.isin(run.labels, list(failure_labels)))
        out[run.id] = float(run.t[marked[0]]) if marked.size else None
    return out


def choose_threshold(
    values: Mapping[str, npt.ArrayLike],
    runs: Trajectories,
    failure_labels: Sequence[str],
    *,
    max_false_alarms: float = 1.0,
    max_warning_share: float = 1.0,
    thresholds: Sequence[float] | None = None,
    holds_s: Sequence[float] = (0.0,),
    confidence: float = 0.5,
    warn_s: float = WARN_S,
    lead_s: float = LEAD_S,
    merge_s: float = MERGE_S,
) -> AlarmChoice:
    """The threshold that flags the most failures under ``max_false_alarms`` per 10 min.

    Parameters
    ----------
    values : mapping run id -> array
        A score per sample of each run of ``runs`` (e.g. a hazard, padded to the run's
        samples); an alarm fires where it is at or above the threshold.
    runs : Trajectories
        Held-out labelled runs; their failure marks give the failure times.
    failure_labels : sequence of str
    max_false_alarms : float
        The budget, false alarms per 10 minutes of normal running (strictly under it).
    max_warning_share : float
        The largest share of normal running the alarm may be on (at most it; default 1,
        no cap): a candidate within the budget must stay within this too.
    thresholds : sequence of float, optional
        The candidates; default 0.02, 0.04, ..., 0.98 and 0.99.
    holds_s : sequence of float
        The candidate holds, seconds (:func:`hold_alarms`); default none.
    confidence : float
        How sure the budget must be to hold on new runs like these: a candidate is under
        it when :meth:`AlarmScore.false_alarm_bound` at this probability is. The default,
        0.5, compares the rate itself; the best of many candidates on one set of runs is
        the luckiest there, and its rate rises on new runs (docs/monitoring.md, "How far
        a chosen false-alarm rate carries").
    warn_s, lead_s, merge_s : float
        The protocol's windows (module docstring).

    Returns
    -------
    AlarmChoice
        Ties in detection go to fewer false alarms; among thresholds still tied, the
        middle one (the lower of two), away from the edge where detection drops; among
        holds still tied, the shortest.

    Raises
    ------
    InputError
        If no run is marked with a failure label, a run has no values, or its values
        are not one finite number per sample.
    """
    _check_budgets(max_false_alarms, max_warning_share)
    _check_confidence(confidence)
    candidates = sorted(
        {*np.round(np.arange(0.02, 0.99, 0.02), 2).tolist(), 0.99}
        if thresholds is None
        else {float(x) for x in thresholds}
    )
    if not candidates:
        raise ConfigError("choose_threshold needs at least one candidate threshold")
    holds = _holds(holds_s)
    fail_at = _failure_times_of(runs, failure_labels)
    failing = [fail_at[run.id] for run in runs]
    series = _series(values, runs)
    times = [run.t for run in runs]
    best: AlarmChoice | None = None
    for hold in holds:
        table = tuple(
            (
                theta,
                score_alarms(
                    [hold_alarms(v >= theta, t, hold) for v, t in zip(series, times, strict=True)],
                    times,
                    failing,
                    warn_s=warn_s,
                    lead_s=lead_s,
                    merge_s=merge_s,
                ),
            )
            for theta in candidates
        )
        theta, s, within = _pick(table, max_false_alarms, max_warning_share, confidence)
        choice = AlarmChoice(theta, s, within, table, hold)
        if best is None or _better(choice, best):
            best = choice
    assert best is not None
    return best


def choose_thresholds(
    values: Sequence[Mapping[str, npt.ArrayLike]],
    runs: Trajectories,
    failure_labels: Sequence[str],
    *,
    max_false_alarms: float = 1.0,
    max_warning_share: float = 1.0,
    thresholds: Sequence[float] = JOINT_THRESHOLDS,
    holds_s: Sequence[float] = (0.0,),
    confidence: float = 0.5,
    warn_s: float = WARN_S,
    lead_s: float = LEAD_S,
    merge_s: float = MERGE_S,
) -> JointChoice:
    """One threshold per score, chosen together for a false-alarm budget.

    The alarm fires when any score reaches its own threshold. Every combination of the
    candidates is scored as :func:`choose_threshold` scores one (len(thresholds) ** k
    combinations for k scores), and the one that flags the most failures under the
    budget is chosen. Ties go to fewer false alarms, then to the middle of the tied
    combinations in lexicographic order.

    Parameters
    ----------
    values : sequence of mappings run id -> array
        One mapping per score (e.g. per hazard), each a value per sample of every run.
    runs, failure_labels, max_false_alarms, max_warning_share, confidence, warn_s, lead_s, merge_s
        As :func:`choose_threshold`; ``failure_labels`` are all the scores' labels
        together.
    thresholds : sequence of float
        Each score's candidates (default :data:`JOINT_THRESHOLDS`).
    holds_s : sequence of float
        The candidate holds of the OR'd warning, seconds (:func:`hold_alarms`); default
        none. Among holds tied in flagged failures and false alarms, the shortest.

    Returns
    -------
    JointChoice
    """
    _check_budgets(max_false_alarms, max_warning_share)
    _check_confidence(confidence)
    candidates = sorted({float(x) for x in thresholds})
    if not values or not candidates:
        raise ConfigError("choose_thresholds needs at least one score and one candidate")
    holds = _holds(holds_s)
    _check_windows(warn_s, lead_s, merge_s)
    fail_at = _failure_times_of(runs, failure_labels)
    failing = [fail_at[run.id] for run in runs]
    times = [run.t for run in runs]
    laid = _EndToEnd(times, failing, warn_s, lead_s)
    above = [
        {theta: np.concatenate(_series(one, runs)) >= theta for theta in candidates}
        for one in values
    ]

    def warning(combination: tuple[float, ...], hold: float) -> BoolArray:
        """The OR'd, held alarms of every run, end to end."""
        return laid.held(
            np.logical_or.reduce([above[k][th] for k, th in enumerate(combination)]), hold
        )

    best: JointChoice | None = None
    for hold in holds:
        scored = [
            (combination, laid.counts(warning(combination, hold), merge_s))
            for combination in itertools.product(candidates, repeat=len(values))
        ]
        combination, _, within = _pick(scored, max_false_alarms, max_warning_share, confidence)
        alarms = np.split(warning(combination, hold), laid.starts[1:])
        s = score_alarms(alarms, times, failing, warn_s=warn_s, lead_s=lead_s, merge_s=merge_s)
        choice = JointChoice(combination, s, within, hold)
        if best is None or _better(choice, best):
            best = choice
    assert best is not None
    return best


class _EndToEnd:
    """Runs laid end to end, so that one pass over all their samples gives a warning's
    counts: flagged failures, false alarms and warning minutes as :func:`score_alarms`
    gives them, without leads.

    Nothing crosses from one run to the next: an episode breaks where the run changes,
    and a hold looks back only to its own run's alarms. Every comparison is made on the
    runs' own times, as :func:`alarm_episodes` and :func:`hold_alarms` make it, so the
    counts are equal, not close (tests).
    """

    def __init__(
        self,
        times: Sequence[FloatArray],
        fail_at: Sequence[float | None],
        warn_s: float,
        lead_s: float,
    ) -> None:
        lengths = np.array([len(t) for t in times])
        self.starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        self.t = np.concatenate(times)
        self.run_of = np.repeat(np.arange(len(times)), lengths)
        self.steps = [_step(np.asarray(t, dtype=np.float64)) for t in times]
        window, early, normal_s = [], [], []
        for t, t_f in zip(times, fail_at, strict=True):
            if t_f is None:
                window.append(np.zeros(len(t), dtype=bool))
                early.append(np.ones(len(t), dtype=bool))
            else:
                window.append((t >= t_f - warn_s) & (t <= t_f - lead_s))
                early.append(t < t_f - warn_s)
            if len(t):  # as score_alarms counts each run's normal running
                ts = np.asarray(t, dtype=np.float64)
                normal_s.append(_duration(ts) if t_f is None else max(0.0, t_f - warn_s - ts[0]))
        self.window, self.early = np.concatenate(window), np.concatenate(early)
        self.counted = lengths > 0
        self.normal_s = np.array(normal_s, dtype=np.float64)
        none = score_alarms(
            [np.zeros(len(t), dtype=bool) for t in times], times, fail_at,
            warn_s=warn_s, lead_s=lead_s,
        )  # fmt: skip
        self.failures, self.normal_minutes = none.failures, none.normal_minutes

    def held(self, alarm: BoolArray, hold_s: float) -> BoolArray:
        """:func:`hold_alarms` of every run at once."""
        if hold_s == 0.0:
            return alarm
        index = np.arange(alarm.size)
        last = np.maximum.accumulate(np.where(alarm, index, -1))
        own = last >= self.starts[self.run_of]
        since = self.t - self.t[np.maximum(last, 0)]
        return np.asarray(own & (since <= hold_s + HOLD_TOLERANCE_S))

    def counts(self, alarm: BoolArray, merge_s: float) -> AlarmScore:
        """The warning's :class:`AlarmScore`, its leads left out."""
        at = np.flatnonzero(alarm)
        by_run = np.zeros(len(self.steps), dtype=np.int64)
        if at.size:
            next_run = np.diff(self.run_of[at]) != 0
            ends = at[np.append(next_run | (np.diff(self.t[at]) > merge_s), True)]
            by_run = np.bincount(self.run_of[ends[self.early[ends]]], minlength=len(self.steps))
            false_alarms = int(by_run.sum())
            flagged = int(np.unique(self.run_of[alarm & self.window]).size)
        else:
            false_alarms = flagged = 0
        on = np.bincount(self.run_of[alarm & self.early], minlength=len(self.steps))
        warning = 0.0
        for step, n in zip(self.steps, on.tolist(), strict=True):
            warning += step * n  # in score_alarms' order, so the sums are the same
        error = _rate_error(by_run[self.counted], self.normal_s)
        return AlarmScore(
            flagged, self.failures, (), false_alarms, self.normal_minutes, warning / 60.0, error
        )


def _pick(
    scored: Sequence[tuple[Any, AlarmScore]], budget: float, share: float, confidence: float
) -> tuple[Any, AlarmScore, bool]:
    """The candidate that flags the most under the budget (its false-alarm bound at
    ``confidence``) and within the warning share, or failing that the fewest false
    alarms; among candidates still tied, the middle one of their given order."""
    ok = [
        (c, s)
        for c, s in scored
        if s.false_alarm_bound(confidence) < budget and s.warning_share <= share
    ]
    if ok:
        best = max((s.flagged, -s.false_alarms) for _, s in ok)
        tied = [(c, s) for c, s in ok if (s.flagged, -s.false_alarms) == best]
    else:
        fewest = min((s.false_alarms_per_10min, -s.flagged) for _, s in scored)
        tied = [(c, s) for c, s in scored if (s.false_alarms_per_10min, -s.flagged) == fewest]
    candidate, s = tied[(len(tied) - 1) // 2]
    return candidate, s, bool(ok)


def _better(a: AlarmChoice | JointChoice, b: AlarmChoice | JointChoice) -> bool:
    """Whether choice ``a`` (at a longer hold) beats ``b``: under the budget when ``b`` is
    not, more flagged, or as many with fewer false alarms (:func:`_pick`'s order)."""
    if a.within_budget != b.within_budget:
        return a.within_budget
    if not a.within_budget:
        return (a.score.false_alarms_per_10min, -a.score.flagged) < (
            b.score.false_alarms_per_10min,
            -b.score.flagged,
        )
    return (a.score.flagged, -a.score.false_alarms) > (b.score.flagged, -b.score.false_alarms)


def _check_confidence(confidence: float) -> None:
    if not (isinstance(confidence, int | float) and 0.5 <= confidence < 1.0):
        raise ConfigError(f"confidence must be a probability in [0.5, 1); got {confidence!r}")


def _check_budgets(max_false_alarms: float, max_warning_share: float) -> None:
    if not (np.isfinite(max_false_alarms) and max_false_alarms > 0):
        raise ConfigError(f"max_false_alarms must be a positive number; got {max_false_alarms}")
    if not (np.isfinite(max_warning_share) and 0 < max_warning_share <= 1):
        raise ConfigError(f"max_warning_share must be a share in (0, 1]; got {max_warning_share}")


def _holds(holds_s: Sequence[float]) -> list[float]:
    """The candidate holds, checked, shortest first."""
    holds = sorted({float(h) for h in holds_s})
    if not holds:
        raise ConfigError("give at least one candidate hold (0 for none)")
    for h in holds:
        _check_hold(h)
    return holds


def _check_hold(hold_s: float) -> None:
    if not (np.isfinite(hold_s) and hold_s >= 0):
        raise ConfigError(f"a warning's hold must be a number of seconds >= 0; got {hold_s}")


def _failure_times_of(runs: Trajectories, failure_labels: Sequence[str]) -> dict[str, float | None]:
    """:func:`failure_times`, refusing runs of which none is marked with a failure label."""
    fail_at = failure_times(runs, failure_labels)
    if all(t is None for t in fail_at.values()):
        raise InputError(
            f"none of the {len(runs)} runs is marked with a failure label "
            f"({', '.join(failure_labels)}); calibrate on runs that mark some failures"
        )
    return fail_at


def _series(values: Mapping[str, npt.ArrayLike], runs: Trajectories) -> list[FloatArray]:
    """Each run's values, checked: one finite number per sample."""
    missing = [run.id for run in runs if run.id not in values]
    if missing:
        raise InputError(f"no values for the runs {missing[:5]}")
    out = []
    for run in runs:
        v = np.asarray(values[run.id], dtype=np.float64)
        if v.shape != (len(run),) or not np.all(np.isfinite(v)):
            raise InputError(
                f"run {run.id}: the values must be one finite number per sample "
                f"({len(run)}); got shape {v.shape}"
            )
        out.append(v)
    return out


def _duration(t: FloatArray) -> float:
    """A run's length in seconds: its span plus one sampling interval."""
    return float(t[-1] - t[0]) + _step(t)


def _step(t: FloatArray) -> float:
    """A run's sampling interval, seconds: the median of its steps (0 for one sample)."""
    return float(np.median(np.diff(t))) if t.size > 1 else 0.0


def _check_windows(warn_s: float, lead_s: float, merge_s: float) -> None:
    if not (0.0 <= lead_s < warn_s and np.isfinite(warn_s)):
        raise ConfigError(f"need 0 <= lead_s < warn_s; got lead_s={lead_s}, warn_s={warn_s}")
    if not (np.isfinite(merge_s) and merge_s >= 0):
        raise ConfigError(f"merge_s must be a number >= 0; got {merge_s}")


def calibration_minutes_needed(max_false_alarms: float) -> float:
    """Minutes of held-out normal running a budget of ``max_false_alarms`` per 10 minutes
    needs to allow :data:`CALIBRATION_MIN_ALLOWED_FALSE_ALARMS` false alarms there."""
    return 10.0 * CALIBRATION_MIN_ALLOWED_FALSE_ALARMS / max_false_alarms
