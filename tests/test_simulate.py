"""The navigation simulator: acceptance on the default set, kernels, observer, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from introspect.errors import ConfigError, InputError
from introspect.labels import NAVIGATION_LABELS, NOMARK
from introspect.simulate import (
    BEHAVIOURS,
    RAW_COLUMNS,
    ObserverConfig,
    SimConfig,
    SimRun,
    WorldConfig,
    generate_run,
    simulate,
    summarise,
)
from introspect.simulate.controller import find_valleys, free_distance, path_clear
from introspect.simulate.observer import episodes, observe
from introspect.simulate.world import cast_rays, clearance
from introspect.trajectories import Trajectories, Trajectory

EXPECTED_COLUMNS = [
    *("x", "y", "theta", "vx", "vy", "omega", "dist", "goal_dist", "goal_bearing"),
    *("laser_min", "laser_front", "laser_left", "laser_right", "laser_mean"),
    *("obstacles_near", "gaps"),
]


# ------------------------------------------------------------------ acceptance


def test_columns_and_label_set(default_set: Trajectories) -> None:
    assert list(default_set.columns) == EXPECTED_COLUMNS
    assert tuple(EXPECTED_COLUMNS) == RAW_COLUMNS
    assert default_set.label_set == NAVIGATION_LABELS
    assert default_set.rate_hz == 5.0
    assert len(default_set) == 58
    allowed = set(NAVIGATION_LABELS.all)
    for run in default_set:
        assert run.truth is not None
        assert set(run.labels.tolist()) <= allowed
        assert set(run.truth.tolist()) <= set(NAVIGATION_LABELS.names)
        assert np.all(np.isfinite(run.raw))
        np.testing.assert_allclose(np.diff(run.t), 0.2)


def test_every_behaviour_has_a_share(default_set: Trajectories) -> None:
    truth = np.concatenate([np.asarray(r.truth) for r in default_set])
    for name in BEHAVIOURS:
        share = float(np.mean(truth == name))
        assert 0.03 <= share <= 0.60, (name, share)


def test_durations_mostly_30_to_90_seconds(default_set: Trajectories) -> None:
    durations = np.array([r.duration for r in default_set])
    assert np.mean((durations >= 30) & (durations <= 90)) >= 0.80


def test_observer_coverage(default_set: Trajectories) -> None:
    labels = np.concatenate([r.labels for r in default_set])
    coverage = float(np.mean(labels != NOMARK))
    assert 0.05 <= coverage <= 0.30


def test_raw_variables_are_consistent(default_set: Trajectories) -> None:
    c = default_set.column
    for run in default_set.runs[:10]:
        raw = run.raw
        step = np.hypot(np.diff(raw[:, c("x")]), np.diff(raw[:, c("y")]))
        np.testing.assert_allclose(raw[1:, c("dist")], step, atol=1e-12)
        assert raw[0, c("dist")] == 0.0
        np.testing.assert_allclose(raw[0, [c("x"), c("y"), c("theta")]], 0.0)
        assert np.all(np.abs(raw[:, c("theta")]) <= math.pi + 1e-12)
        assert np.all(np.abs(raw[:, c("goal_bearing")]) <= math.pi + 1e-12)
        assert np.all(raw[:, c("laser_min")] <= raw[:, c("laser_front")])
        assert np.all(raw[:, c("laser_min")] <= raw[:, c("laser_mean")])
        assert np.all((raw[:, c("obstacles_near")] >= 0) & (raw[:, c("obstacles_near")] <= 181))
        speed = np.hypot(raw[:, c("vx")], raw[:, c("vy")])
        assert speed.max() < 0.5  # top speed 0.4 m/s plus odometry noise
        assert run.truth is not None
        if run.truth[-1] not in ("collision", "stuck"):
            assert raw[-1, c("goal_dist")] < 0.2  # reached the goal (odometry)
            assert run.truth[-1] == "finishing"
        assert run.truth[0] == "starting"


def test_summary(default_set: Trajectories) -> None:
    summary = summarise(default_set)
    assert summary.runs == 58
    assert summary.samples == default_set.n_samples
    assert sum(n for _, n in summary.outcomes) == 58
    assert [name for name, _ in summary.outcomes] == ["success", "collision", "stuck"]
    assert sum(s for _, s in summary.truth_shares) == pytest.approx(1.0)
    frame = summary.to_frame()
    assert list(frame.columns) == ["quantity", "value"]
    assert frame.shape[0] == len(summary.rows())


# ------------------------------------------------------------------ determinism


def test_same_seed_same_arrays() -> None:
    a = simulate(n_runs=2, seed=7)
    b = simulate(n_runs=2, seed=7)
    for ra, rb in zip(a, b, strict=True):
        np.testing.assert_array_equal(ra.raw, rb.raw)
        np.testing.assert_array_equal(ra.labels, rb.labels)
        np.testing.assert_array_equal(np.asarray(ra.truth), np.asarray(rb.truth))
    c = simulate(n_runs=2, seed=8)
    assert not np.array_equal(a[0].raw[:20], c[0].raw[:20])


def test_a_run_does_not_depend_on_the_set_size_or_workers() -> None:
    small = simulate(n_runs=2, seed=4)
    large = simulate(n_runs=3, seed=4, n_jobs=2)
    np.testing.assert_array_equal(small[1].raw, large[1].raw)
    np.testing.assert_array_equal(small[1].labels, large[1].labels)
    one = generate_run(1, seed=4)
    np.testing.assert_array_equal(one.trajectory.raw, small[1].raw)


def test_progress_is_called_per_run() -> None:
    calls: list[tuple[int, int]] = []
    simulate(n_runs=2, seed=2, progress=lambda done, total: calls.append((done, total)))
    assert calls == [(1, 2), (2, 2)]


# ------------------------------------------------------------------ failures and decisions


def test_failures_follow_the_configured_rate() -> None:
    # hazards make (nearly) every run fail; without them only the natural failures remain
    every = SimConfig(failure_rate=1.0)
    assert every.hazard_probability == 1.0
    outcomes = [generate_run(i, seed=3, config=every).outcome for i in range(16)]
    assert np.mean([o != "success" for o in outcomes]) >= 0.9
    assert {"collision", "stuck"} <= set(outcomes)
    none = SimConfig(failure_rate=0.0)
    assert none.hazard_probability == 0.0
    assert {generate_run(i, seed=3, config=none).world.hazard for i in range(8)} == {"none"}
    # the overall failure share tracks the target: 0.5 over 32 runs (binomial sd 0.09)
    half = simulate(n_runs=32, seed=12, config=SimConfig(failure_rate=0.5), n_jobs=2)
    failed = np.mean([r.truth is not None and r.truth[-1] in ("collision", "stuck") for r in half])
    assert abs(failed - 0.5) < 0.25
    # the per-run hazard draw follows hazard_probability exactly over many draws
    cfg = SimConfig()
    draws = [
        np.random.default_rng(np.random.SeedSequence(5, spawn_key=(i, 0))).random()
        < cfg.hazard_probability
        for i in range(4000)
    ]
    assert abs(np.mean(draws) - cfg.hazard_probability) < 0.015


def test_failure_truth_marks_the_last_samples() -> None:
    cfg = SimConfig(failure_rate=1.0, collision_share=1.0)
    run = next(
        r
        for r in (generate_run(i, seed=3, config=cfg) for i in range(6))
        if r.outcome == "collision"
    )
    assert run.trajectory.truth is not None
    assert list(run.trajectory.truth[-5:]) == ["collision"] * 5
    assert "collision" not in run.trajectory.truth[:-5]
    assert run.trajectory.labels[-1] == "collision"  # failures are always marked


def test_search_comes_from_dead_ends_not_a_script() -> None:
    quiet = {"n_obstacles": (0, 0), "people": (0, 0)}
    traps = SimConfig(failure_rate=0.0, world=WorldConfig(trap_probability=1.0, **quiet))
    open_floor = SimConfig(failure_rate=0.0, world=WorldConfig(trap_probability=0.0, **quiet))
    with_trap = [generate_run(i, seed=9, config=traps) for i in range(3)]
    without = [generate_run(i, seed=9, config=open_floor) for i in range(3)]
    for run in with_trap:
        assert run.trajectory.truth is not None
        assert "search" in run.trajectory.truth.tolist()
        assert run.memory.shape[0] >= 1  # the controller marked a dead end
    for run in without:
        truth = run.trajectory.truth
        assert truth is not None
        assert "search" not in truth.tolist()
        assert "hesitation" not in truth.tolist()
        assert run.outcome == "success"
        assert float(np.mean(truth == "progress")) > 0.4
        assert run.trajectory.duration < 45


# ------------------------------------------------------------------ geometry kernels


def test_ray_caster_against_a_wall() -> None:
    wall = np.array([[3.0, -10.0, 3.0, 10.0]])
    angles = np.radians([-60.0, -30.0, 0.0, 45.0, 80.0, 180.0])
    d = cast_rays(np.zeros(2), angles, np.zeros((0, 3)), wall, max_range=20.0)
    expected = 3.0 / np.cos(angles[:4])
    np.testing.assert_allclose(d[:4], expected, rtol=1e-12)
    assert d[4] == np.inf  # 3 / cos 80° = 17.3, but the wall ends at y = 10 (tan 80° * 3 = 17)
    assert d[5] == np.inf  # pointing away
    short = cast_rays(np.zeros(2), angles[:1], np.zeros((0, 3)), wall, max_range=5.0)
    assert short[0] == np.inf  # 6 m > max range: no return


def test_ray_caster_against_a_disc() -> None:
    disc = np.array([[5.0, 0.0, 1.0]])
    phi = np.radians([0.0, 5.0, 11.0, 12.0, 90.0])
    d = cast_rays(np.zeros(2), phi, disc, np.zeros((0, 4)), max_range=20.0)
    # |t u - c|² = r²  ->  t = 5 cos φ - sqrt(1 - 25 sin² φ), tangent at sin φ = 0.2
    hit = np.sin(phi) < 0.2
    expected = 5 * np.cos(phi[hit]) - np.sqrt(1 - 25 * np.sin(phi[hit]) ** 2)
    np.testing.assert_allclose(d[hit], expected, rtol=1e-12)
    assert d[0] == pytest.approx(4.0)
    assert np.all(d[~hit] == np.inf)
    # from inside the disc, the ray meets the boundary on the way out
    inside = cast_rays(np.array([5.0, 0.0]), np.array([0.0]), disc, np.zeros((0, 4)), 20.0)
    assert inside[0] == pytest.approx(1.0)


def test_clearance() -> None:
    discs = np.array([[2.0, 0.0, 0.5]])
    segs = np.array([[0.0, 3.0, 4.0, 3.0]])
    assert clearance(np.zeros(2), discs, segs) == pytest.approx(1.5)
    assert clearance(np.array([2.0, 2.8]), discs, segs) == pytest.approx(0.2)
    assert clearance(np.array([6.0, 3.0]), np.zeros((0, 3)), segs) == pytest.approx(2.0)


def test_valleys_corridor_and_free_distance() -> None:
    angles = np.radians(np.arange(-90.0, 91.0, 1.0))
    ranges = np.full(angles.shape, 1.0)
    ranges[80:101] = 6.0  # a free valley from -10° to +10°, walls at 1 m either side
    lo, hi, width, r_lo, r_hi = find_valleys(ranges, angles, 2.0)
    assert lo.shape == (1,)
    assert np.degrees(lo[0]) == pytest.approx(-10.0)
    assert np.degrees(hi[0]) == pytest.approx(10.0)
    # bounded by the 1 m points at -11° and +11°
    assert width[0] == pytest.approx(2 * math.sin(math.radians(11.0)))
    assert r_lo[0] == r_hi[0] == 1.0
    assert path_clear(ranges, angles, 0.0, 3.0, 0.1)
    assert not path_clear(ranges, angles, 0.0, 3.0, 0.3)
    assert not path_clear(ranges, angles, math.radians(120.0), 1.0, 0.1)  # outside the view
    # a single point 1 m ahead: a disc of radius 0.3 moves 0.7 m; offset 0.2 m laterally
    one = np.array([1.0, np.hypot(1.0, 0.2)])
    ang = np.array([0.0, math.atan2(0.2, 1.0)])
    free = free_distance(one[:1], ang[:1], np.array([0.0, math.pi / 2]), 0.3)
    assert free[0] == pytest.approx(0.7)
    assert free[1] == np.inf
    side = free_distance(one[1:], ang[1:], np.array([0.0]), 0.3)
    assert side[0] == pytest.approx(1.0 - math.sqrt(0.3**2 - 0.2**2))


# ------------------------------------------------------------------ observer


def _truth(*parts: tuple[str, int]) -> np.ndarray:
    return np.array([name for name, n in parts for _ in range(n)])


def test_observer_delay_and_bursts() -> None:
    cfg = ObserverConfig(
        delay=(0.8, 0.8),
        marks=(3, 3),
        remark_period=2.0,
        miss_visible=0.0,
        miss_subjective=0.0,
        confuse_hesitation=0.0,
        confuse_search=0.0,
    )
    truth = _truth(("starting", 10), ("progress", 30), ("finishing", 10))
    labels = observe(truth, np.random.default_rng(0), cfg, 5.0)
    marked = np.flatnonzero(labels != NOMARK)
    # delay 0.8 s = 4 samples; bursts of 3 every 2 s = 10 samples, within start+4 .. end+4
    expected = [4, 5, 6, 14, 15, 16, 24, 25, 26, 34, 35, 36, 44, 45, 46]
    assert marked.tolist() == expected
    assert labels[4] == "starting"
    assert labels[14] == "progress"
    assert labels[44] == "finishing"
    assert labels[34] == "progress"  # the observer still sees progress 4 samples late


def test_observer_confusion_and_misses() -> None:
    base = {"delay": (0.4, 0.4), "marks": (2, 2), "remark_period": 10.0, "miss_visible": 0.0}
    truth = _truth(("starting", 5), ("hesitation", 20), ("search", 20), ("finishing", 5))
    rng = np.random.default_rng
    swap = ObserverConfig(**base, miss_subjective=0.0, confuse_hesitation=1.0, confuse_search=1.0)
    labels = observe(truth, rng(1), swap, 5.0)
    assert set(labels[5:25].tolist()) == {NOMARK, "search"}
    assert set(labels[25:45].tolist()) == {NOMARK, "hesitation"}
    honest = ObserverConfig(**base, miss_subjective=0.0, confuse_hesitation=0.0, confuse_search=0.0)
    labels = observe(truth, rng(1), honest, 5.0)
    assert set(labels[7:25].tolist()) == {NOMARK, "hesitation"}
    blind = ObserverConfig(**base, miss_subjective=1.0, confuse_hesitation=0.0, confuse_search=0.0)
    labels = observe(truth, rng(1), blind, 5.0)
    assert set(labels.tolist()) == {NOMARK, "starting", "finishing"}
    # over many episodes the confusion rate is the configured one
    many = _truth(*[("hesitation", 10), ("progress", 10)] * 400)
    some = ObserverConfig(**base, miss_subjective=0.0, confuse_hesitation=0.3, confuse_search=0.0)
    labels = observe(many, rng(2), some, 5.0)
    said = [labels[a + 2] for a, _, name in episodes(many) if name == "hesitation"]
    assert abs(np.mean(np.array(said) == "search") - 0.3) < 0.06


def test_observer_marks_a_failure_at_the_very_end() -> None:
    cfg = ObserverConfig(delay=(1.2, 1.2), miss_subjective=1.0, miss_visible=1.0)
    truth = _truth(("progress", 20), ("collision", 3))
    labels = observe(truth, np.random.default_rng(0), cfg, 5.0)
    assert labels[-1] == "collision"
    assert set(labels[:20].tolist()) == {NOMARK}


def test_observer_is_deterministic() -> None:
    truth = _truth(("starting", 10), ("progress", 50), ("hesitation", 12), ("finishing", 9))
    cfg = ObserverConfig()
    a = observe(truth, np.random.default_rng(5), cfg, 5.0)
    b = observe(truth, np.random.default_rng(5), cfg, 5.0)
    np.testing.assert_array_equal(a, b)


# ------------------------------------------------------------------ values and errors


def test_config_errors() -> None:
    with pytest.raises(ConfigError, match="failure_rate"):
        SimConfig(failure_rate=1.5)
    with pytest.raises(ConfigError, match="whole number"):
        SimConfig(dt=0.15)
    with pytest.raises(ConfigError, match="delay"):
        ObserverConfig(delay=(1.0, 0.5))
    with pytest.raises(ConfigError, match="n_runs"):
        simulate(n_runs=0)


def test_summarise_by_hand() -> None:
    t = np.arange(4) * 0.2
    raw = np.zeros((4, len(RAW_COLUMNS)))
    a = Trajectory(
        "a",
        t,
        raw,
        np.array(["starting", NOMARK, NOMARK, NOMARK]),
        np.array(["starting", "progress", "progress", "finishing"]),
    )
    b = Trajectory(
        "b", t[:2], raw[:2], np.array([NOMARK, "collision"]), np.array(["progress", "collision"])
    )
    summary = summarise(Trajectories((a, b), RAW_COLUMNS, NAVIGATION_LABELS))
    assert summary.runs == 2
    assert summary.samples == 6
    assert dict(summary.outcomes) == {"success": 1, "collision": 1, "stuck": 0}
    shares = dict(summary.truth_shares)
    assert shares["progress"] == pytest.approx(3 / 6)
    assert shares["collision"] == pytest.approx(1 / 6)
    assert summary.label_coverage == pytest.approx(2 / 6)
    assert summary.duration_min == pytest.approx(0.2)
    assert summary.duration_max == pytest.approx(0.6)
    no_truth = Trajectory("c", t, raw, np.array([NOMARK] * 4))
    with pytest.raises(InputError, match="truth"):
        summarise(Trajectories((no_truth,), RAW_COLUMNS, NAVIGATION_LABELS))


# ------------------------------------------------------------------ velocity commands


DEFAULT_SET_SHA256 = "8547515f247e102ac1505a5bb86415b34831b9ef3579fb7ee5594f396ca62611"
"""SHA-256 of the default set (raw, t, labels, truth of every run), recorded before the
command columns were added."""


def _set_digest(runs: Trajectories) -> str:
    import hashlib

    h = hashlib.sha256()
    for r in runs:
        assert r.truth is not None
        h.update(np.ascontiguousarray(r.raw).tobytes())
        h.update(np.ascontiguousarray(r.t).tobytes())
        h.update("|".join(r.labels.tolist()).encode())
        h.update("|".join(np.asarray(r.truth).tolist()).encode())
    return h.hexdigest()


def test_logging_commands_changes_no_existing_column(default_set: Trajectories) -> None:
    from introspect.simulate.runner import COMMAND_COLUMNS

    assert _set_digest(default_set) == DEFAULT_SET_SHA256
    assert SimConfig().columns == RAW_COLUMNS
    with_commands = simulate(n_runs=4, seed=1, config=SimConfig(log_commands=True))
    assert with_commands.columns == (*RAW_COLUMNS, *COMMAND_COLUMNS)
    for run in with_commands:
        plain = default_set[run.id]
        np.testing.assert_array_equal(run.raw[:, : len(RAW_COLUMNS)], plain.raw)
        np.testing.assert_array_equal(run.labels, plain.labels)
        assert run.truth is not None
        assert plain.truth is not None
        np.testing.assert_array_equal(run.truth, plain.truth)


def test_the_base_follows_the_logged_commands_unless_the_drive_runs_away() -> None:
    from introspect.simulate import FaultConfig

    config = SimConfig(log_commands=True, faults=FaultConfig(rate=1.0, kinds=("runaway",)))
    runs = [generate_run(i, seed=2, config=config) for i in range(6)]
    cols = config.columns
    iv, iw = cols.index("cmd_v"), cols.index("cmd_omega")
    ix, iy, io = cols.index("vx"), cols.index("vy"), cols.index("omega")
    checked = 0
    for run in runs:
        raw, t = run.trajectory.raw, run.trajectory.t
        assert np.all((raw[:, iv] >= 0) & (raw[:, iv] <= 0.4 + 1e-12))
        assert np.all(np.abs(raw[:, iw]) <= 1.2 + 1e-12)
        assert raw[-1, iv] == 0.0
        assert raw[-1, iw] == 0.0
        before = (t > 3.0) & (t < run.fault_onset - 1.0)
        after = t > run.fault_onset + 2.0
        if before.sum() < 20 or after.sum() < 10:
            continue
        checked += 1
        # before the onset the measured turn rate tracks the command one sample later
        lag = np.abs(raw[1:, io] - raw[:-1, iw])[before[1:]]
        assert np.median(lag) < 0.05
        # after it the base keeps its heading at 0.4 m/s whatever the navigator commands
        speed = np.hypot(raw[:, ix], raw[:, iy])[after]
        assert np.all(np.abs(raw[after, io]) < 0.01)
        assert np.median(np.abs(speed - 0.4)) < 0.02
    assert checked >= 2


def test_slide_moves_the_base_towards_its_wheels_no_faster_than_friction_allows() -> None:
    from introspect.simulate import FaultConfig
    from introspect.simulate.faults import slide

    config = FaultConfig(slip_accel=0.05)
    base = np.array([0.4, 0.0, 0.0])
    wheels = np.array([0.0, 0.3, 0.7])
    after = slide(base, wheels, config, 0.1)
    # 0.005 m/s along the straight line to the wheels' velocity; the turn rate is theirs
    step = after[:2] - base[:2]
    assert np.hypot(*step) == pytest.approx(0.005)
    np.testing.assert_allclose(step / np.hypot(*step), np.array([-0.8, 0.6]))
    assert after[2] == 0.7
    # a base this close to its wheels reaches them
    near = wheels + np.array([0.002, -0.001, 0.3])
    np.testing.assert_array_equal(slide(near, wheels, config, 0.1), wheels)


def test_a_slip_leaves_the_odometry_counting_the_wheels_while_the_base_slides() -> None:
    from introspect.simulate import FaultConfig

    fcfg = FaultConfig(rate=1.0, kinds=("slip",), onset=(8.0, 12.0))
    config = SimConfig(log_commands=True, faults=fcfg)
    cols = config.columns
    ix, iy, iv = cols.index("vx"), cols.index("vy"), cols.index("cmd_v")
    outcomes = set()
    for i in range(6):
        run = generate_run(i, seed=2, config=config)
        plain = generate_run(i, seed=2, config=SimConfig(log_commands=True))
        assert run.fault == "slip"
        outcomes.add(run.outcome)
        n = int(run.fault_onset * 5.0)
        np.testing.assert_array_equal(run.trajectory.raw[:n], plain.trajectory.raw[:n])
        # the true base: its speed changes by at most slip_accel per second after the onset
        # (mean velocities over the sample intervals; the last one holds the stop at the end)
        true_v = np.diff(run.path[:, :2], axis=0) * 5.0
        dv = np.hypot(*np.diff(true_v, axis=0).T)[:-1]
        after = run.trajectory.t[:-3] > run.fault_onset + 0.2
        assert after.sum() > 10
        assert np.all(dv[after] <= fcfg.slip_accel * 0.2 + 1e-9)
        # the odometry follows the commands within the base's own limit (0.3 m/s²) ...
        raw = run.trajectory.raw
        odo_speed = np.hypot(raw[:, ix], raw[:, iy])
        late = run.trajectory.t > run.fault_onset + 2.0
        assert np.median(np.abs(odo_speed[1:] - raw[:-1, iv])[late[1:]]) < 0.05
        # ... while the base does not: somewhere the two disagree by 0.1 m/s or more
        gap = np.abs(odo_speed[1:] - np.hypot(*true_v.T))
        assert np.max(gap[late[1:]]) > 0.1
    # friction-limited, a base that cannot brake in time hits something
    assert "collision" in outcomes


def _adds_columns_only(index: int, config: SimConfig, plain: SimConfig) -> SimRun:
    """Run ``index`` of seed 2 with ``config``, checked to equal ``plain``'s but for the
    columns ``config`` adds last."""
    run, without = generate_run(index, seed=2, config=config), generate_run(index, 2, plain)
    n = len(plain.columns)
    np.testing.assert_array_equal(run.trajectory.raw[:, :n], without.trajectory.raw)
    np.testing.assert_array_equal(run.path, without.path)
    return run


def test_the_ground_speed_sensor_reads_the_base_and_leaves_the_other_columns_alone() -> None:
    from introspect.simulate import GROUND_COLUMNS, FaultConfig
    from introspect.simulate.runner import GROUND_SPEED_NOISE

    fcfg = FaultConfig(rate=1.0, kinds=("slip",), onset=(8.0, 12.0))
    plain = SimConfig(log_commands=True, faults=fcfg)
    config = SimConfig(log_commands=True, faults=fcfg, log_ground_speed=True)
    assert config.columns == (*plain.columns, *GROUND_COLUMNS)
    ig = config.columns.index("ground_speed")
    ix, iy = config.columns.index("vx"), config.columns.index("vy")
    parted = 0
    for i in range(3):
        run = _adds_columns_only(i, config, plain)
        raw = run.trajectory.raw
        assert np.all(raw[:, ig] >= 0.0)
        # the base's own speed over the step before each sample (2 steps of 0.1 s a sample)
        true_v = np.hypot(*np.diff(run.path[:, :2], axis=0).T) * 5.0
        moving = true_v > 0.1
        error = (raw[1:, ig] - true_v)[moving]
        assert abs(np.mean(error)) < 0.01
        assert np.std(error) < 2 * GROUND_SPEED_NOISE
        # after the slip the odometry parts from it
        odo = np.hypot(raw[:, ix], raw[:, iy])
        late = run.trajectory.t > run.fault_onset + 2.0
        parted += bool(np.max(np.abs(odo - raw[:, ig])[late]) > 0.15)
    assert parted >= 2


def test_the_ground_velocity_sensor_reads_the_base_in_its_own_frame() -> None:
    from introspect.simulate import GROUND_VELOCITY_COLUMNS, FaultConfig
    from introspect.simulate.runner import GROUND_SPEED_NOISE

    fcfg = FaultConfig(rate=1.0, kinds=("slip",), onset=(8.0, 12.0))
    plain = SimConfig(log_commands=True, faults=fcfg, log_ground_speed=True)
    config = SimConfig(log_commands=True, faults=fcfg, log_ground_speed=True,
                       log_ground_velocity=True)  # fmt: skip
    assert config.columns == (*plain.columns, *GROUND_VELOCITY_COLUMNS)
    i_f = config.columns.index("ground_forward")
    sideways = 0
    for i in range(3):
        run = _adds_columns_only(i, config, plain)
        raw = run.trajectory.raw
        # the base's displacement over the sample before, turned into the frame it ends in
        step = np.diff(run.path[:, :2], axis=0) * 5.0
        heading = run.path[1:, 2]
        ahead = np.cos(heading) * step[:, 0] + np.sin(heading) * step[:, 1]
        left = -np.sin(heading) * step[:, 0] + np.cos(heading) * step[:, 1]
        turning = np.abs(np.diff(run.path[:, 2])) > 0.02  # the frame turns within the sample
        for measured, truth in ((raw[1:, i_f], ahead), (raw[1:, i_f + 1], left)):
            error = (measured - truth)[~turning]
            assert abs(np.mean(error)) < 0.01
            assert np.std(error) < 2 * GROUND_SPEED_NOISE
        # its norm is the speed over the floor
        speed = np.hypot(raw[1:, i_f], raw[1:, i_f + 1])
        assert abs(np.mean(speed - np.hypot(*step.T))) < 0.02
        # a slipping base slides sideways faster than the navigator ever steers it
        before = run.trajectory.t[1:] < run.fault_onset
        late = run.trajectory.t[1:] > run.fault_onset + 2.0
        assert np.max(np.abs(raw[1:, i_f + 1][before])) < 0.2
        sideways += bool(np.max(np.abs(raw[1:, i_f + 1][late])) > 0.25)
    assert sideways >= 2


def test_the_no_return_share_is_the_laser_health_a_failing_laser_raises() -> None:
    from introspect.simulate import NO_RETURN_COLUMNS, FaultConfig

    fcfg = FaultConfig(rate=1.0, kinds=("laser",), onset=(8.0, 12.0), laser_ramp=2.0)
    plain = SimConfig(faults=fcfg, ring_sectors=4)
    config = SimConfig(faults=fcfg, ring_sectors=4, log_no_return=True)
    assert config.columns == (*plain.columns, *NO_RETURN_COLUMNS)
    k = config.columns.index("laser_no_return")
    i_min, i_mean = config.columns.index("laser_min"), config.columns.index("laser_mean")
    max_range = config.robot.max_range
    for i in range(3):
        run = _adds_columns_only(i, config, plain)
        raw, t = run.trajectory.raw, run.trajectory.t
        share = raw[:, k]
        assert np.all((share >= 0.0) & (share <= 1.0))
        # a lost beam counts as max_range in the mean: the mean is at least their share of it
        assert np.all(raw[:, i_mean] >= share * max_range - 1e-9)
        # before the fault only beams into open space beyond range, and rare dropouts
        assert np.max(share[t < run.fault_onset]) < 0.5
        # the dropout ramps to all beams over 2 s: from then on nothing returns
        blind = t >= run.fault_onset + 2.0
        if blind.any():
            assert np.all(share[blind] == 1.0)
            assert np.all(raw[blind, i_min] == max_range)
        # half-way up the ramp, about half the beams are lost while the minimum still sees
        ramp = (t >= run.fault_onset + 0.8) & (t <= run.fault_onset + 1.2)
        if ramp.any():
            assert 0.3 < float(np.mean(share[ramp])) < 0.85
            assert np.all(raw[ramp, i_min] < max_range)


def test_a_fault_person_appears_only_in_the_open_and_in_sight() -> None:
    from introspect.simulate.faults import in_the_open

    robot = np.array([0.0, 0.0])
    person = np.array([5.0, 0.0])
    nothing, no_walls = np.zeros((0, 3)), np.zeros((0, 4))
    assert in_the_open(robot, person, 0.25, nothing, no_walls)
    table = np.array([[2.5, 0.0, 0.4]])  # between the two
    assert not in_the_open(robot, person, 0.25, table, no_walls)
    aside = np.array([[2.5, 1.0, 0.4]])  # beside the line of sight
    assert in_the_open(robot, person, 0.25, aside, no_walls)
    under = np.array([[5.1, 0.0, 0.3]])  # the person would stand in it
    assert not in_the_open(robot, person, 0.25, under, no_walls)
    wall = np.array([[3.0, -2.0, 3.0, 2.0]])
    assert not in_the_open(robot, person, 0.25, nothing, wall)
    behind = np.array([[6.0, -2.0, 6.0, 2.0]])  # beyond the person
    assert in_the_open(robot, person, 0.25, nothing, behind)


def test_a_fault_person_never_walks_into_furniture() -> None:
    from introspect.simulate import FaultConfig
    from introspect.simulate.faults import move_person

    config = FaultConfig(rate=1.0)
    robot, goal = np.array([0.0, 0.0]), np.array([-5.0, 0.0])
    table = np.array([[2.5, 0.0, 0.4]])
    no_walls = np.zeros((0, 4))
    person = np.array([5.0, 0.0])
    track = [person]
    for _ in range(200):
        person = move_person("pusher", person, robot, goal, 0.05, config, 0.25, table, no_walls)
        track.append(person)
    gaps = [clearance(p, table, no_walls) for p in track]
    assert min(gaps) >= 0.25
    # it walked up to the table (0.7 m/s, no further than the table's far side) and waited
    assert track[-1][0] == pytest.approx(track[-2][0])
    assert 2.5 + 0.4 + 0.25 <= track[-1][0] < 2.5 + 0.4 + 0.25 + 0.7 * 0.05
    # without the table it reaches the robot
    free = np.array([5.0, 0.0])
    for _ in range(200):
        free = move_person(
            "pusher", free, robot, goal, 0.05, config, 0.25, np.zeros((0, 3)), no_walls
        )
    np.testing.assert_allclose(free, robot)


def test_a_blocker_behind_the_robot_walks_round_it_to_stand_in_front() -> None:
    from introspect.simulate import FaultConfig
    from introspect.simulate.faults import move_person, round_the_robot

    config = FaultConfig(rate=1.0)
    gap = config.blocker_gap
    robot, goal = np.array([0.0, 0.0]), np.array([5.0, 0.0])
    nothing, no_walls = np.zeros((0, 3)), np.zeros((0, 4))
    # 3 m behind the robot, slightly off its line to the goal: the straight way to its
    # point in front, (gap, 0), runs through the robot
    person = np.array([-3.0, 0.1])
    track = [person]
    for _ in range(400):
        person = move_person("blocker", person, robot, goal, 0.05, config, 0.25, nothing, no_walls)
        track.append(person)
    distances = np.hypot(*np.array(track).T)
    assert distances.min() >= gap - 1e-12
    np.testing.assert_allclose(track[-1], [gap, 0.0], atol=1e-9)
    # it went round by the side it stood on
    assert min(p[1] for p in track) >= 0.0
    # without the circle, the straight way passes within 0.1 m of the robot's centre
    straight = np.array([-3.0, 0.1]) + np.linspace(0.0, 1.0, 50)[:, None] * np.array([3.95, -0.1])
    assert np.hypot(*straight.T).min() < 0.1
    # a step that stays outside is the step; one that ends inside is pushed onto the circle
    far, out = np.array([3.0, 0.0]), np.array([2.9, 0.0])
    np.testing.assert_array_equal(round_the_robot(far, out, robot, gap), out)
    pushed = round_the_robot(np.array([1.0, 0.0]), np.array([0.5, 0.5]), robot, gap)
    np.testing.assert_allclose(pushed, gap * np.array([1.0, 1.0]) / math.sqrt(2.0))
    # a robot that came nearer than the gap: the circle shrinks to where the person stands
    near = np.array([0.6, 0.0])
    np.testing.assert_allclose(np.hypot(*round_the_robot(near, np.array([0.3, 0.1]), robot, gap)),
                               0.6)  # fmt: skip
    # straight through the centre has no side: the person waits
    np.testing.assert_array_equal(round_the_robot(near, robot.copy(), robot, gap), near)


# ------------------------------------------------------------------ the range ring


def test_the_ring_sees_a_person_behind_the_robot_and_the_laser_does_not() -> None:
    from introspect.scan import summarise_scan
    from introspect.simulate import RobotConfig
    from introspect.simulate.robot import (
        beam_angles,
        measure_scan,
        ring_angles,
        ring_sector_centres,
        ring_sector_minima,
    )

    config = RobotConfig()
    rng = np.random.default_rng(0)
    pose = np.array([1.0, 2.0, 0.7])  # heading 0.7 rad
    behind = pose[:2] - 2.0 * np.array([math.cos(0.7), math.sin(0.7)])
    person = np.array([[behind[0], behind[1], 0.25]])
    no_walls = np.zeros((0, 4))
    laser = measure_scan(rng, config, pose, beam_angles(config), person, no_walls)
    assert not np.any(np.isfinite(laser))  # the front laser has no return at all
    summary = summarise_scan(laser, beam_angles(config), max_range=config.max_range)
    assert float(summary["laser_min"]) == config.max_range
    angles = ring_angles(360)
    ring = ring_sector_minima(
        measure_scan(rng, config, pose, angles, person, no_walls), angles, 12, config.max_range
    )
    centres = ring_sector_centres(12)
    back = int(np.argmin(np.abs(np.abs(centres) - math.pi)))
    assert back == 6
    # the surface 1.75 m away, within the laser's noise (0.01 m at 1 m, growing with range)
    assert ring[back] == pytest.approx(1.75, abs=0.05)
    others = np.delete(ring, back)
    np.testing.assert_array_equal(others, config.max_range)


def test_ring_sectors_are_equal_and_centred_on_their_bearings() -> None:
    from introspect.simulate.robot import ring_angles, ring_sector_centres, ring_sector_minima

    angles = ring_angles(360)
    assert angles.shape == (360,)
    np.testing.assert_allclose(np.diff(angles), 2 * math.pi / 360)
    centres = ring_sector_centres(12)
    np.testing.assert_allclose(centres[:4], np.radians([0.0, 30.0, 60.0, 90.0]))
    assert centres[6] == pytest.approx(-math.pi)
    # a brute-force binning: a beam belongs to the sector whose centre is nearest
    ranges = np.random.default_rng(3).uniform(0.5, 9.0, size=360)
    ranges[::17] = np.inf
    got = ring_sector_minima(ranges, angles, 12, 8.0)
    gap = np.abs((angles[:, None] - centres[None, :] + math.pi) % (2 * math.pi) - math.pi)
    nearest = np.argmin(gap, axis=1)
    clipped = np.minimum(np.where(np.isfinite(ranges), ranges, 8.0), 8.0)
    want = np.array([clipped[nearest == k].min() for k in range(12)])
    np.testing.assert_array_equal(got, want)
    assert np.all(np.bincount(nearest, minlength=12) == 30)


def test_logging_the_ring_changes_no_other_column() -> None:
    from introspect.simulate.runner import COMMAND_COLUMNS, ring_columns

    plain = SimConfig(log_commands=True)
    ringed = SimConfig(log_commands=True, ring_sectors=12)
    assert ringed.columns == (*RAW_COLUMNS, *COMMAND_COLUMNS, *ring_columns(12))
    assert ring_columns(3) == ("ring_0", "ring_1", "ring_2")
    assert SimConfig(ring_sectors=4).columns == (*RAW_COLUMNS, *ring_columns(4))
    a = simulate(n_runs=3, seed=5, config=plain)
    b = simulate(n_runs=3, seed=5, config=ringed)
    i_front = ringed.columns.index("laser_front")
    for run in b:
        np.testing.assert_array_equal(run.raw[:, : len(plain.columns)], a[run.id].raw)
        np.testing.assert_array_equal(run.labels, a[run.id].labels)
        ring = run.raw[:, len(plain.columns) :]
        assert ring.shape[1] == 12
        assert np.all((ring > 0) & (ring <= 8.0))
        # ring_0 covers the laser's front sector (±15°) with its own beams and noise
        assert np.median(np.abs(ring[:, 0] - run.raw[:, i_front])) < 0.05


def test_ring_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match="multiple of ring_sectors"):
        SimConfig(ring_sectors=7, ring_beams=360)
    with pytest.raises(ConfigError, match="ring_sectors must be a whole number"):
        SimConfig(ring_sectors=-1)


def test_the_true_people_are_where_the_ring_sees_them_and_the_pusher_reaches_the_robot() -> None:
    from introspect.simulate import FaultConfig, SimConfig, generate_run
    from introspect.simulate.runner import ring_columns

    config = SimConfig(
        failure_rate=0.12, faults=FaultConfig(rate=1.0, kinds=("pusher",)), ring_sectors=12
    )
    people_radius, robot_radius = config.world.people_radius, config.robot.radius
    collisions = 0
    for index in range(4):
        run = generate_run(index, 31, config)
        people, path, raw = run.people, run.path, run.trajectory.raw
        assert people.shape == (raw.shape[0], len(run.world.lanes) + 1, 2)
        fault_person = people[:, -1]
        present = np.flatnonzero(np.isfinite(fault_person[:, 0]))
        assert present.size
        assert np.all(np.diff(present) == 1)  # there from its spawn on
        first = present[0]
        # spawned person_distance ahead, at most one control step before the sample
        gap = float(np.hypot(*(fault_person[first] - path[first, :2])))
        assert abs(gap - config.faults.person_distance) < 0.2
        # no person within 3 m stands nearer than the ring's nearest return (noise aside)
        ring = raw[:, [config.columns.index(c) for c in ring_columns(12)]].min(axis=1)
        surface = np.hypot(*(people - path[:, None, :2]).transpose(2, 0, 1)) - people_radius
        near = np.isfinite(surface) & (surface < 3.0)
        assert near.sum() > 5
        assert np.all(np.broadcast_to(ring[:, None], surface.shape)[near] <= surface[near] + 0.1)
        if run.outcome == "collision":
            collisions += 1
            last = float(np.hypot(*(fault_person[-1] - path[-1, :2])))
            assert last < people_radius + robot_radius + 0.05
    assert collisions >= 2


def test_the_people_array_puts_the_hurried_walker_before_the_fault_person() -> None:
    from introspect.simulate.runner import _people_array

    lanes = np.array([[0.0, 1.0], [2.0, 3.0]])
    walker, person = np.array([5.0, 5.0]), np.array([7.0, 8.0])
    seen = [(lanes, None, None), (lanes + 1, walker, None), (lanes + 2, walker + 1, person)]
    out = _people_array(seen)
    assert out.shape == (3, 4, 2)
    np.testing.assert_array_equal(out[:, :2], [lanes, lanes + 1, lanes + 2])
    np.testing.assert_array_equal(out[1:, 2], [walker, walker + 1])
    np.testing.assert_array_equal(out[2, 3], person)
    assert np.isnan(out[0, 2:]).all()
    assert np.isnan(out[1, 3]).all()
    # no walker and no fault person: lane walkers only
    assert _people_array([(lanes, None, None)]).shape == (1, 2, 2)
