"""Scoring warnings against marked failures (introspect.alarms), on hand-worked cases."""

from __future__ import annotations

import numpy as np
import pytest

from introspect.alarms import (
    JOINT_THRESHOLDS,
    alarm_episodes,
    choose_threshold,
    choose_thresholds,
    failure_times,
    hold_alarms,
    score_alarms,
)
from introspect.errors import ConfigError, InputError
from introspect.labels import NAVIGATION_LABELS, NOMARK
from introspect.trajectories import Trajectories, Trajectory


def _flags(n: int, at: list[int]) -> np.ndarray:
    out = np.zeros(n, dtype=bool)
    out[at] = True
    return out


def test_episodes_join_alarms_at_most_merge_apart() -> None:
    t = np.arange(12, dtype=np.float64)
    alarm = _flags(12, [1, 2, 4, 7, 10, 11])
    assert alarm_episodes(alarm, t, 2.0) == [(1.0, 4.0), (7.0, 7.0), (10.0, 11.0)]
    assert alarm_episodes(alarm, t, 0.5) == [(1.0, 1.0), (2.0, 2.0), (4.0, 4.0), (7.0, 7.0),
                                             (10.0, 10.0), (11.0, 11.0)]  # fmt: skip
    assert alarm_episodes(np.zeros(12, dtype=bool), t) == []


def test_a_hand_worked_score() -> None:
    # run a fails at 20 s: a false alarm at 3 s, then an episode from 9 s into the window
    t_a = np.arange(21, dtype=np.float64)
    a = _flags(21, [3, 9, 10, 11])
    # run b never fails, 10 s long: alarms at 2 and 4 s (one episode) and at 7 s
    t_b = np.arange(10, dtype=np.float64)
    b = _flags(10, [2, 4, 7])
    # run c fails at 5 s: its only alarm is 1 s before, too late, and is no false alarm
    t_c = np.arange(6, dtype=np.float64)
    c = _flags(6, [4])
    s = score_alarms([a, b, c], [t_a, t_b, t_c], [20.0, None, 5.0])
    assert (s.flagged, s.failures) == (1, 2)
    assert s.leads == (11.0,)  # from the start of the episode, 9 s
    assert s.false_alarms == 3
    # normal running: a's first 10 s, all of b's 10 s, none of c's
    assert s.normal_minutes == pytest.approx(20.0 / 60.0)
    assert s.false_alarms_per_10min == pytest.approx(90.0)
    assert s.detection == 0.5
    assert s.median_lead == 11.0
    # the warning is on at a's 3 and 9 s (its 10 and 11 s are in the window) and b's 2, 4
    # and 7 s: one 1 s step each, 5 s of the 20 s of normal running
    assert s.warning_minutes == pytest.approx(5.0 / 60.0)
    assert s.warning_share == pytest.approx(0.25)
    # a warning window of 15 s reaches back to 5 s: a's alarm at 3 s is still false
    wide = score_alarms([a, b, c], [t_a, t_b, t_c], [20.0, None, 5.0], warn_s=15.0)
    assert (wide.flagged, wide.false_alarms) == (1, 3)
    # a lead of 0 s lets c's late alarm count
    late = score_alarms([a, b, c], [t_a, t_b, t_c], [20.0, None, 5.0], lead_s=0.0)
    assert late.flagged == 2


def test_score_refuses_mismatched_runs_and_windows() -> None:
    t = np.arange(5, dtype=np.float64)
    with pytest.raises(InputError, match="one per run"):
        score_alarms([t > 1], [t, t], [None])
    with pytest.raises(InputError, match="differ in shape"):
        score_alarms([np.zeros(4, dtype=bool)], [t], [None])
    with pytest.raises(ConfigError, match="lead_s < warn_s"):
        score_alarms([t > 1], [t], [None], lead_s=10.0, warn_s=5.0)


def _runs(labelled: dict[str, tuple[int, dict[int, str]]]) -> Trajectories:
    """Runs of ``n`` samples at 1 Hz, unmarked except ``{sample: label}``."""
    out = []
    for run_id, (n, marks) in labelled.items():
        labels = np.full(n, NOMARK, dtype="<U18")
        for i, label in marks.items():
            labels[i] = label
        out.append(Trajectory(run_id, np.arange(n, dtype=np.float64), np.zeros((n, 1)), labels))
    return Trajectories(tuple(out), ("x",), NAVIGATION_LABELS, 1.0)


def test_failure_times_are_the_first_failure_marks() -> None:
    runs = _runs(
        {
            "a": (30, {5: "progress", 20: "collision", 21: "collision"}),
            "b": (30, {3: "progress"}),
            "c": (30, {12: "stuck", 25: "collision"}),
        }
    )
    assert failure_times(runs, ["collision", "stuck"]) == {"a": 20.0, "b": None, "c": 12.0}
    assert failure_times(runs, ["collision"]) == {"a": 20.0, "b": None, "c": 25.0}
    with pytest.raises(ConfigError, match="fall"):
        failure_times(runs, ["fall"])


def test_the_threshold_flags_most_within_the_budget() -> None:
    # f1 fails at 30 s, f2 at 40 s; n never fails. Normal running: 20 + 30 + 60 s.
    runs = _runs({"f1": (31, {30: "collision"}), "f2": (41, {40: "collision"}), "n": (60, {})})
    values = {k: np.zeros(len(r)) for k, r in zip(("f1", "f2", "n"), runs, strict=True)}
    values["f1"][22:26] = 0.9  # in f1's window
    values["f2"][33] = 0.6  # in f2's window
    values["n"][5] = 0.7  # false alarms of n at two levels
    values["n"][40] = 0.5
    # a budget below one false alarm: only the thresholds above 0.7 are within it
    strict = choose_threshold(values, runs, ["collision"], max_false_alarms=1.0)
    assert strict.within_budget
    # 0.72 ... 0.90 all flag f1 without a false alarm: the middle of them, not the edge
    assert strict.threshold == 0.8
    assert (strict.score.flagged, strict.score.false_alarms) == (1, 0)
    # one false alarm in 110 s is 5.45 per 10 min: a budget of 6 takes f2 too, at 0.6
    loose = choose_threshold(values, runs, ["collision"], max_false_alarms=6.0)
    assert loose.threshold == 0.56  # the middle of 0.52 ... 0.60
    assert (loose.score.flagged, loose.score.false_alarms) == (2, 1)
    # the table holds every candidate, in order
    assert [theta for theta, _ in loose.table] == sorted(theta for theta, _ in loose.table)
    assert len(loose.table) == 50
    # over the budget everywhere: the fewest false alarms, said so
    values["n"][50] = 1.0
    over = choose_threshold(values, runs, ["collision"], max_false_alarms=1.0)
    assert not over.within_budget
    assert over.score.false_alarms == 1
    assert over.threshold == 0.8  # of those with one false alarm and f1 flagged, the middle
    with pytest.raises(ConfigError, match="positive"):
        choose_threshold(values, runs, ["collision"], max_false_alarms=0.0)
    with pytest.raises(InputError, match="no values"):
        choose_threshold({"f1": values["f1"]}, runs, ["collision"])
    values["n"][7] = np.nan
    with pytest.raises(InputError, match="run n: the values must be one finite number"):
        choose_threshold(values, runs, ["collision"])
    values["n"][7] = 0.0
    with pytest.raises(InputError, match="none of the 3 runs is marked"):
        choose_threshold(values, runs, ["stuck"])


def test_false_alarms_with_no_normal_running_are_infinitely_many() -> None:
    # a failure 5 s into the run leaves no normal running before its window
    t = np.arange(6, dtype=np.float64)
    s = score_alarms([t == 0.0], [t], [5.0], warn_s=10.0)
    assert (s.false_alarms, s.normal_minutes) == (0, 0.0)
    assert s.false_alarms_per_10min == 0.0
    single = np.array([0.0])
    alone = score_alarms([np.array([True])], [single], [None])
    assert alone.false_alarms == 1
    assert alone.false_alarms_per_10min == float("inf")
    with pytest.raises(InputError, match="run 0: its times must increase"):
        score_alarms([np.zeros(3, dtype=bool)], [np.array([0.0, 2.0, 1.0])], [None])


def test_thresholds_chosen_together_flag_what_each_alone_cannot_within_the_budget() -> None:
    runs = _runs({"f1": (31, {30: "collision"}), "f2": (41, {40: "stuck"}), "n": (60, {})})
    a = {k: np.zeros(len(r)) for k, r in zip(("f1", "f2", "n"), runs, strict=True)}
    b = {k: np.zeros(len(r)) for k, r in zip(("f1", "f2", "n"), runs, strict=True)}
    a["f1"][22:26] = 0.9  # a warns of f1, and falsely in n at 0.7
    a["n"][5] = 0.7
    b["f2"][33] = 0.6  # b warns of f2 and never falsely
    labels = ["collision", "stuck"]
    joint = choose_thresholds([a, b], runs, labels, max_false_alarms=1.0)
    assert joint.within_budget
    assert (joint.score.flagged, joint.score.false_alarms) == (2, 0)
    # the ties: a at 0.8 or 0.9, b at 0.05 ... 0.6 (18 pairs); the middle one
    assert joint.thresholds == (0.8, 0.6)
    # one score alone: the same choice as choose_threshold over the same candidates
    one = choose_thresholds([a], runs, labels, max_false_alarms=1.0)
    alone = choose_threshold(a, runs, labels, max_false_alarms=1.0, thresholds=JOINT_THRESHOLDS)
    assert one.thresholds == (alone.threshold,)
    assert one.score == alone.score
    with pytest.raises(ConfigError, match="at least one score"):
        choose_thresholds([], runs, labels)
    with pytest.raises(InputError, match="none of the 3 runs is marked"):
        choose_thresholds([a, b], runs, ["progress"])


def test_a_held_alarm_is_on_while_one_fired_within_the_hold() -> None:
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.1, 0.5, size=200))
    alarm = rng.random(200) < 0.08
    for hold in (0.0, 0.3, 1.0, 4.0):
        # the definition, sample by sample: some alarm in [t_i - hold, t_i]
        brute = np.array([bool(np.any(alarm & (t <= t_i) & (t >= t_i - hold - 1e-9))) for t_i in t])
        np.testing.assert_array_equal(hold_alarms(alarm, t, hold), brute)
    # a hold of a whole number of 0.2 s steps ends on a sample, whatever the rounding
    steps = np.arange(60) * 0.2
    one = _flags(60, [10])
    assert np.flatnonzero(hold_alarms(one, steps, 1.0)).tolist() == list(range(10, 16))
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="hold must be a number of seconds >= 0"):
            hold_alarms(one, steps, bad)


def _early_warning_runs() -> tuple[Trajectories, dict[str, np.ndarray]]:
    """f fails at 30 s and its score warns at 17-18 s, before its 10 s window; n is
    normal running with a score that flickers at 40 s and 43 s, 3 s apart."""
    runs = _runs({"f": (31, {30: "collision"}), "n": (80, {})})
    values = {"f": np.zeros(31), "n": np.zeros(80)}
    values["f"][17:19] = 0.9
    values["n"][[40, 43]] = 0.6
    return runs, values


def test_a_hold_chosen_with_the_threshold_carries_an_early_warning_into_the_window() -> None:
    runs, values = _early_warning_runs()
    # no hold: f's warning ends 12 s before the failure, a false alarm, so the best
    # within the budget is never to warn
    none = choose_threshold(values, runs, ["collision"])
    assert none.hold_s == 0.0
    assert (none.score.flagged, none.score.false_alarms) == (0, 0)
    table = dict(none.table)
    assert (table[0.8].flagged, table[0.8].false_alarms) == (0, 1)
    # n's flicker is two false alarms (more than the 2 s that merge apart)
    assert table[0.6].false_alarms == 3
    # held 5 s, f's warning lasts to 23 s, into the window, with its lead of 13 s
    held = choose_threshold(values, runs, ["collision"], holds_s=(0, 5))
    assert held.hold_s == 5.0
    assert held.threshold > 0.6
    assert (held.score.flagged, held.score.false_alarms, held.score.leads) == (1, 0, (13.0,))
    times = [run.t for run in runs]
    by_hand = score_alarms(
        [hold_alarms(values[r.id] >= held.threshold, r.t, 5.0) for r in runs], times, [30.0, None]
    )
    assert held.score == by_hand
    # the table is the chosen hold's; held, n's flicker is one warning
    assert held.table == choose_threshold(values, runs, ["collision"], holds_s=(5,)).table
    assert dict(held.table)[0.6].false_alarms == 1
    # 5 s and 10 s flag as much with as few false alarms: the shorter
    tied = choose_threshold(values, runs, ["collision"], holds_s=(10, 0, 5))
    assert tied.hold_s == 5.0
    with pytest.raises(ConfigError, match="at least one candidate hold"):
        choose_threshold(values, runs, ["collision"], holds_s=())
    with pytest.raises(ConfigError, match="hold must be a number of seconds >= 0"):
        choose_threshold(values, runs, ["collision"], holds_s=(0, -2))


def test_thresholds_chosen_together_with_a_hold() -> None:
    runs, values = _early_warning_runs()
    other = {"f": np.zeros(31), "n": np.zeros(80)}
    joint = choose_thresholds([values, other], runs, ["collision"], holds_s=(0, 5, 10))
    assert joint.hold_s == 5.0
    assert joint.score.flagged == 1
    # each hold alone, then the best of them by the same order, is the joint choice
    each = [choose_thresholds([values, other], runs, ["collision"], holds_s=(h,)) for h in (0, 5)]
    assert each[0].score.flagged == 0
    assert (joint.thresholds, joint.score) == (each[1].thresholds, each[1].score)
    assert choose_thresholds([values, other], runs, ["collision"]).hold_s == 0.0


def test_the_warning_share_caps_how_long_a_held_warning_may_be_on() -> None:
    runs, values = _early_warning_runs()
    # held 5 s, f's warning is on at 17, 18 and 19 s before its window opens at 20 s:
    # 3 s of the 100 s of normal running (f's first 20 s and n's 80 s)
    held = choose_threshold(values, runs, ["collision"], holds_s=(0, 5))
    assert held.hold_s == 5.0
    assert held.score.warning_share == pytest.approx(0.03)
    times = [run.t for run in runs]
    on = [hold_alarms(values[r.id] >= held.threshold, r.t, 5.0) for r in runs]
    normal = [r.t < 20.0 if r.id == "f" else np.ones(len(r), dtype=bool) for r in runs]
    share = sum(int((a & m).sum()) for a, m in zip(on, normal, strict=True)) / 100.0
    assert score_alarms(on, times, [30.0, None]).warning_share == pytest.approx(share)
    # a cap just above it keeps that choice; just below, nothing within the budget warns
    # longer than 2 s, so the best is never to warn, and with no hold (the shortest)
    kept = choose_threshold(values, runs, ["collision"], holds_s=(0, 5), max_warning_share=0.031)
    assert (kept.hold_s, kept.threshold, kept.score) == (held.hold_s, held.threshold, held.score)
    capped = choose_threshold(values, runs, ["collision"], holds_s=(0, 5), max_warning_share=0.029)
    assert capped.within_budget
    assert (capped.hold_s, capped.score.flagged, capped.score.false_alarms) == (0.0, 0, 0)
    # the same cap where the thresholds are chosen together
    other = {"f": np.zeros(31), "n": np.zeros(80)}
    both = [values, other]
    joint = choose_thresholds(both, runs, ["collision"], holds_s=(0, 5), max_warning_share=0.029)
    assert (joint.hold_s, joint.score.flagged) == (0.0, 0)
    free = choose_thresholds(both, runs, ["collision"], holds_s=(0, 5), max_warning_share=0.031)
    assert (free.hold_s, free.score.flagged) == (5.0, 1)
    for bad in (0.0, -0.1, 1.5, float("nan")):
        with pytest.raises(ConfigError, match="max_warning_share must be a share in"):
            choose_threshold(values, runs, ["collision"], max_warning_share=bad)
        with pytest.raises(ConfigError, match="max_warning_share must be a share in"):
            choose_thresholds(both, runs, ["collision"], max_warning_share=bad)


def test_all_runs_counted_at_once_equal_the_scores_run_by_run() -> None:
    from introspect.alarms import _EndToEnd

    rng = np.random.default_rng(11)
    for trial in range(30):
        n_runs = int(rng.integers(1, 7))
        times, alarms, fail_at = [], [], []
        for _ in range(n_runs):
            n = int(rng.integers(1, 120))
            # odd trials on a 0.2 s grid, where alarms exactly merge_s or a hold apart abound
            grid = 3.0 + 0.2 * np.arange(n)
            t = grid if trial % 2 else np.cumsum(rng.uniform(0.05, 1.5, size=n))
            times.append(t)
            alarms.append(rng.random(n) < rng.uniform(0.02, 0.5))
            fail_at.append(float(t[int(rng.integers(n))]) if rng.random() < 0.6 else None)
        laid = _EndToEnd(times, fail_at, 10.0, 2.0)
        for hold in (0.0, 0.4, 2.0, 5.0):
            held = [hold_alarms(a, t, hold) for a, t in zip(alarms, times, strict=True)]
            at_once = laid.held(np.concatenate(alarms), hold)
            np.testing.assert_array_equal(at_once, np.concatenate(held))
            for merge_s in (0.0, 0.4, 2.0):
                s = score_alarms(held, times, fail_at, merge_s=merge_s)
                c = laid.counts(at_once, merge_s)
                assert (c.flagged, c.failures, c.false_alarms) == (
                    s.flagged,
                    s.failures,
                    s.false_alarms,
                )
                # equal, not close: a cap on the share, or a bound, must decide the same way
                assert (c.normal_minutes, c.warning_minutes, c.false_alarm_error) == (
                    s.normal_minutes,
                    s.warning_minutes,
                    s.false_alarm_error,
                )


def _idle_runs(false_alarms: list[int], seconds: list[int]) -> tuple[list, list, list]:
    """Runs that never fail, at 1 Hz, with ``false_alarms[i]`` one-sample alarms 3 s apart."""
    times, alarms = [], []
    for k, n in zip(false_alarms, seconds, strict=True):
        times.append(np.arange(n, dtype=np.float64))
        alarms.append(_flags(n, [3 * j for j in range(k)]))
    return alarms, times, [None] * len(times)


def test_the_false_alarm_error_is_the_standard_error_of_runs_of_equal_length() -> None:
    import statistics

    # runs of equal length: the rate is a mean over runs, its error the mean's
    counts = [0, 3, 0, 1, 0, 0, 5, 0]
    s = score_alarms(*_idle_runs(counts, [300] * len(counts)))
    assert s.false_alarms_per_10min == pytest.approx(10.0 * 9 / (8 * 5.0))
    per_run = [10.0 * k / 5.0 for k in counts]  # each run's own rate per 10 min
    want = statistics.stdev(per_run) / len(counts) ** 0.5
    assert s.false_alarm_error == pytest.approx(want, rel=1e-12)
    # the same count spread evenly over the runs is more certain
    even = score_alarms(*_idle_runs([1, 1, 1, 1, 1, 1, 1, 2], [300] * 8))
    assert even.false_alarms == s.false_alarms
    assert even.false_alarm_error < s.false_alarm_error / 3
    # one run: no spread to measure
    assert score_alarms(*_idle_runs([4], [300])).false_alarm_error == 0.0


def test_the_false_alarm_error_agrees_with_a_jackknife_over_runs_of_any_length() -> None:
    rng = np.random.default_rng(5)
    seconds = rng.integers(60, 400, size=300).tolist()
    counts = [int(rng.poisson(n / 200 * rng.gamma(0.5, 2.0))) for n in seconds]
    counts = [min(k, (n - 1) // 3 + 1) for k, n in zip(counts, seconds, strict=True)]
    s = score_alarms(*_idle_runs(counts, seconds))
    a, m = np.array(counts, dtype=float), np.array(seconds, dtype=float)
    assert s.false_alarms == int(a.sum())
    # the jackknife: the rate without each run in turn, an estimator independent of ours
    leave_one = np.array([(a.sum() - a[i]) / (m.sum() - m[i]) * 600.0 for i in range(a.size)])
    n = a.size
    jackknife = np.sqrt((n - 1) / n * np.sum((leave_one - leave_one.mean()) ** 2))
    assert s.false_alarm_error == pytest.approx(jackknife, rel=0.02)


def test_a_confident_budget_refuses_a_rate_carried_by_a_few_runs() -> None:
    # f fails at 30 s (flagged at 0.9 in its window); ten idle runs of 120 s. At 0.5 the
    # idle runs raise 2 false alarms, both in one run: 20 minutes of normal running
    # (with f's 20 s) put that at 0.98 per 10 min, under a budget of 1
    runs = _runs({"f": (31, {30: "collision"}), **{f"n{k}": (120, {}) for k in range(10)}})
    values = {r.id: np.zeros(len(r)) for r in runs}
    values["f"][25] = 0.5
    values["n0"][[10, 60]] = 0.5
    rate = choose_threshold(values, runs, ["collision"], thresholds=[0.5, 0.9])
    assert (rate.threshold, rate.score.flagged, rate.score.false_alarms) == (0.5, 1, 2)
    assert rate.score.false_alarms_per_10min < 1.0
    bound = rate.score.false_alarm_bound(0.8)
    assert bound > 1.0
    assert rate.score.false_alarm_bound(0.5) == rate.score.false_alarms_per_10min
    # sure to 80 %, the budget refuses 0.5: nothing under it flags f, so none is
    # chosen that raises an alarm (0.9 raises none and flags nothing)
    sure = choose_threshold(values, runs, ["collision"], thresholds=[0.5, 0.9], confidence=0.8)
    assert (sure.threshold, sure.score.flagged, sure.score.false_alarms) == (0.9, 0, 0)
    joint = choose_thresholds([values], runs, ["collision"], thresholds=[0.5, 0.9], confidence=0.8)
    assert joint.thresholds == (0.9,)
    for bad in (0.4, 1.0, float("nan")):
        with pytest.raises(ConfigError, match="confidence"):
            choose_threshold(values, runs, ["collision"], confidence=bad)


def test_thresholds_chosen_together_equal_the_choice_from_every_score_run_by_run() -> None:
    from introspect.alarms import JointChoice, _better, _pick

    rng = np.random.default_rng(5)
    marks = {k: (int(rng.integers(60, 200)), {}) for k in ("n1", "n2", "n3")}
    for k, label in (("f1", "collision"), ("f2", "stuck"), ("f3", "collision")):
        n = int(rng.integers(60, 200))
        marks[k] = (n, {n - 1: label})
    runs = _runs(marks)
    scores = [{r.id: rng.random(len(r)) ** 6 for r in runs} for _ in range(2)]
    candidates = (0.2, 0.5, 0.8, 0.95)
    labels = ["collision", "stuck"]
    fail_at = [failure_times(runs, labels)[r.id] for r in runs]
    times = [r.t for r in runs]
    chosen = []
    for budget, share in ((60.0, 1.0), (30.0, 0.05), (15.0, 0.2)):
        # the choice made the slow way: every combination scored run by run
        best = None
        for hold in (0.0, 3.0):
            table = []
            for combo in [(a, b) for a in candidates for b in candidates]:
                alarms = [
                    hold_alarms(
                        (scores[0][r.id] >= combo[0]) | (scores[1][r.id] >= combo[1]), r.t, hold
                    )
                    for r in runs
                ]
                table.append((combo, score_alarms(alarms, times, fail_at)))
            combo, s, within = _pick(table, budget, share, 0.5)
            choice = JointChoice(combo, s, within, hold)
            if best is None or _better(choice, best):
                best = choice
        got = choose_thresholds(
            scores,
            runs,
            labels,
            max_false_alarms=budget,
            max_warning_share=share,
            thresholds=candidates,
            holds_s=(0.0, 3.0),
        )
        assert got == best
        chosen.append((got.thresholds, got.hold_s))
    assert len(set(chosen)) == 3  # the three budgets choose three different warnings
