"""summarise_scan against hand-computed values on small hand-made scans."""

from __future__ import annotations

import math

import numpy as np
import pytest

from introspect.errors import InputError
from introspect.scan import SCAN_VARIABLES, no_return_share, summarise_scan

DEG = np.radians


def test_names_and_order() -> None:
    out = summarise_scan([1.0, 2.0, 3.0], DEG([-30.0, 0.0, 30.0]), max_range=8.0)
    assert tuple(out) == SCAN_VARIABLES
    assert SCAN_VARIABLES == (
        "laser_min",
        "laser_front",
        "laser_left",
        "laser_right",
        "laser_mean",
        "obstacles_near",
        "gaps",
    )


def test_five_beam_scan_by_hand() -> None:
    # beams at -60, -20, 0, 20, 60 degrees; the second has no return (inf -> 8 m)
    angles = DEG([-60.0, -20.0, 0.0, 20.0, 60.0])
    out = summarise_scan([3.0, np.inf, 0.5, 4.0, 2.5], angles, max_range=8.0)
    assert out["laser_min"] == 0.5
    assert out["laser_front"] == 0.5  # only the 0° beam is within ±15°
    assert out["laser_left"] == 2.5  # 20° and 60°: min(4, 2.5)
    assert out["laser_right"] == 3.0  # -60° and -20°: min(3, 8)
    assert out["laser_mean"] == pytest.approx((3 + 8 + 0.5 + 4 + 2.5) / 5)
    assert out["obstacles_near"] == 1  # only 0.5 < 1
    # free (>= 2 m): beams 0,1 and 3,4; median spacing 30°, each run 40° + 30° wide
    assert out["gaps"] == 2
    assert out["laser_min"].shape == ()


def test_no_return_counts_as_max_range() -> None:
    angles = DEG([-45.0, -10.0, 10.0, 45.0])
    out = summarise_scan([np.nan, 9.0, -1.0, 8.0], angles, max_range=8.0)
    for key in ("laser_min", "laser_front", "laser_left", "laser_right", "laser_mean"):
        assert out[key] == 8.0, key
    assert out["obstacles_near"] == 0
    assert out["gaps"] == 1  # everything free: one gap


def test_the_no_return_share_counts_the_beams_the_summaries_read_as_max_range() -> None:
    # inf, NaN, negative, at and beyond max_range, below min_range: no return
    scan = [np.inf, np.nan, -1.0, 8.0, 9.0, 0.01, 0.5, 3.0]
    assert float(no_return_share(scan, max_range=8.0, min_range=0.05)) == 6 / 8
    assert float(no_return_share(scan, max_range=8.0)) == 5 / 8  # 0.01 is a return now
    # a batch equals a loop over the scans, each counted by hand
    rng = np.random.default_rng(0)
    scans = np.where(rng.random((50, 30)) < 0.3, np.inf, rng.uniform(0.0, 10.0, (50, 30)))
    expected = [sum(not (math.isfinite(r) and 0.05 <= r < 8.0) for r in row) / 30 for row in scans]
    np.testing.assert_array_equal(no_return_share(scans, max_range=8.0, min_range=0.05), expected)
    # the beams it counts are those the summaries read as max_range
    angles = np.linspace(-math.pi / 2, math.pi / 2, 30)
    mean = summarise_scan(scans, angles, max_range=8.0, min_range=0.05)["laser_mean"]
    share = no_return_share(scans, max_range=8.0, min_range=0.05)
    assert np.all(mean >= share * 8.0 - 1e-12)
    with pytest.raises(InputError, match="max_range"):
        no_return_share(scan, max_range=0.0)
    with pytest.raises(InputError, match="at least one beam"):
        no_return_share(np.zeros((3, 0)), max_range=8.0)


def test_min_range_marks_too_short_returns_as_no_return() -> None:
    angles = DEG([-10.0, 0.0, 10.0])
    out = summarise_scan([0.01, 1.5, 1.5], angles, max_range=5.0, min_range=0.05)
    assert out["laser_min"] == 1.5
    assert out["laser_right"] == 5.0  # the -10° beam is in no side sector; front holds it
    assert out["laser_front"] == 1.5


def test_gap_width_threshold() -> None:
    angles = DEG(np.arange(-90.0, 91.0, 10.0))  # 19 beams, 10° apart
    ranges = np.full(angles.shape, 0.5)
    ranges[9] = 5.0  # one free beam ahead: a run 10° wide
    assert summarise_scan(ranges, angles, max_range=8.0)["gaps"] == 1
    narrow = summarise_scan(ranges, angles, max_range=8.0, min_gap_width=DEG(15.0))
    assert narrow["gaps"] == 0
    ranges[10] = 5.0  # now 20° wide
    wide = summarise_scan(ranges, angles, max_range=8.0, min_gap_width=DEG(15.0))
    assert wide["gaps"] == 1
    assert summarise_scan(ranges, angles, max_range=8.0)["obstacles_near"] == 17


def test_full_circle_joins_the_gap_through_the_back() -> None:
    angles = np.linspace(-math.pi, math.pi, 8, endpoint=False)  # -180°, -135°, ..., 135°
    ranges = np.full(8, 0.5)
    ranges[[0, 7]] = 6.0  # -180° and 135°: neighbours across the back
    assert summarise_scan(ranges, angles, max_range=8.0)["gaps"] == 1
    # the same beams on a half circle are two separate runs
    half = np.linspace(-math.pi / 2, math.pi / 2, 8)
    assert summarise_scan(ranges, half, max_range=8.0)["gaps"] == 2


def test_beams_behind_count_only_for_global_summaries() -> None:
    angles = DEG([-150.0, -60.0, 0.0, 60.0, 150.0])
    out = summarise_scan([0.2, 3.0, 4.0, 5.0, 0.3], angles, max_range=8.0)
    assert out["laser_min"] == 0.2
    assert out["laser_right"] == 3.0
    assert out["laser_left"] == 5.0
    assert out["obstacles_near"] == 2


def test_empty_sector_reads_max_range() -> None:
    out = summarise_scan([1.0, 2.0, 3.0], DEG([-10.0, 0.0, 10.0]), max_range=6.0)
    assert out["laser_left"] == 6.0
    assert out["laser_right"] == 6.0
    assert out["laser_front"] == 1.0


def test_batch_equals_one_scan_at_a_time() -> None:
    rng = np.random.default_rng(0)
    angles = np.linspace(-math.pi / 2, math.pi / 2, 181)
    scans = rng.uniform(0.1, 9.0, size=(6, 181))
    scans[rng.random(scans.shape) < 0.05] = np.inf
    batch = summarise_scan(scans, angles, max_range=8.0)
    for i, row in enumerate(scans):
        single = summarise_scan(row, angles, max_range=8.0)
        for key in SCAN_VARIABLES:
            assert batch[key].shape == (6,)
            assert batch[key][i] == single[key]
    # brute-force reference for the simple ones
    clean = np.where(np.isfinite(scans) & (scans < 8.0), scans, 8.0)
    np.testing.assert_allclose(batch["laser_min"], clean.min(axis=1))
    np.testing.assert_allclose(batch["laser_mean"], clean.mean(axis=1))
    np.testing.assert_array_equal(batch["obstacles_near"], (clean < 1.0).sum(axis=1))


def test_bad_input_is_an_input_error() -> None:
    with pytest.raises(InputError, match="angles must have shape"):
        summarise_scan([1.0, 2.0], [0.0], max_range=8.0)
    with pytest.raises(InputError, match="strictly increasing"):
        summarise_scan([1.0, 2.0], [0.1, 0.0], max_range=8.0)
    with pytest.raises(InputError, match="max_range"):
        summarise_scan([1.0], [0.0], max_range=0.0)
    with pytest.raises(InputError, match="ranges must have shape"):
        summarise_scan(np.ones((2, 2, 2)), [0.0, 0.1], max_range=8.0)
