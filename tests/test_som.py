"""The Kohonen map: training against a plain-numpy reference, peaks, quality, the value."""

from __future__ import annotations

import dataclasses
import json
import math
from fractions import Fraction
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.metrics import adjusted_rand_score

from introspect import _som_kernels as kernels
from introspect.errors import ConfigError, InputError, ModelFileError, NotFittedError
from introspect.som import (
    EvidenceMap,
    KohonenMap,
    auto_min_angle,
    initial_cells,
    quantization_error,
    select_peaks,
    topographic_error,
    winners,
)

SEED = 20060201


def unit_rows(a: np.ndarray) -> np.ndarray:
    return a / np.linalg.norm(a, axis=1, keepdims=True)


def clustered(
    n: int, m: int, k: int, spread: float, seed: int, run: int = 20
) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors around k random centres, in runs of ``run`` (like trajectory order)."""
    rng = np.random.default_rng(seed)
    centres = unit_rows(rng.standard_normal((k, m)))
    labels = np.repeat(rng.integers(0, k, size=n // run + 1), run)[:n]
    x = unit_rows(centres[labels] + spread * rng.standard_normal((n, m)))
    return x, labels


@pytest.fixture
def data() -> np.ndarray:
    return clustered(240, 5, 4, 0.3, SEED)[0]


@pytest.fixture
def fitted(data: np.ndarray) -> KohonenMap:
    return KohonenMap(dim=7, n_passes=3, random_state=SEED).fit(data)


# --------------------------------------------------------------------------------------
# the plain-numpy reference of the training rule (slow, written from the definition)


def reference_pass(
    w: np.ndarray,
    counts: np.ndarray,
    x_all: np.ndarray,
    order: np.ndarray,
    step0: int,
    total: int,
    sigma0: float,
    sigma_final: float,
    kind: str,
    dim: int,
    rate_floor: float,
    counts_mode: str,
) -> np.ndarray:
    """One pass, in place: winner by argmax of W x; every cell within reach moves by
    w ← (w + a h x)/‖·‖ with a = max(1/(1+n), floor); then n ← n + h on those cells
    ("neighbourhood") or n ← n + 1 on the winner ("winner"). Returns, per cell, the
    log10 of the product of the norms ‖w + a h x‖ it was divided by."""
    rows, cols = np.divmod(np.arange(dim * dim), dim)
    growth = np.zeros(dim * dim)
    for s, i in enumerate(order):
        x = x_all[i]
        win = int(np.argmax(w @ x))
        t = step0 + s
        sigma = sigma0 * (sigma_final / sigma0) ** (t / max(total - 1, 1))
        d2 = ((rows - rows[win]) ** 2 + (cols - cols[win]) ** 2).astype(float)
        if kind == "gaussian":
            reach = 3.0 * sigma
            h = np.exp(-d2 / (2.0 * sigma * sigma))
        else:
            reach = sigma
            h = np.ones(dim * dim)
        near = d2 <= reach * reach
        rate = np.maximum(1.0 / (1.0 + counts), rate_floor)
        moved = w[near] + (rate * h)[near, None] * x
        norms = np.linalg.norm(moved, axis=1)
        w[near] = moved / norms[:, None]
        growth[near] += np.log10(norms)
        if counts_mode == "neighbourhood":
            counts[near] += h[near]
        else:
            counts[win] += 1
    return growth


def reference_fit(
    x: np.ndarray,
    dim: int,
    n_passes: int,
    min_angle: float,
    sigma0: float,
    sigma_final: float,
    kind: str,
    shuffle_every: int | None,
    rate_floor: float,
    counts_mode: str,
    seed: int,
    n_updates: int | None = None,
) -> np.ndarray:
    """The whole training as documented: one generator; initial cells, then passes in data
    order with a fresh permutation at every ``shuffle_every``-th pass; with ``n_updates``,
    training stops after that many single-vector updates."""
    rng = np.random.default_rng(seed)
    n, m = x.shape
    w = initial_cells(dim, m, min_angle, rng)
    counts = np.zeros(dim * dim)
    order = np.arange(n)
    total = n_passes * n if n_updates is None else n_updates
    for p in range(-(-total // n)):
        if shuffle_every is not None and p > 0 and p % shuffle_every == 0:
            order = rng.permutation(n)
        reference_pass(
            w,
            counts,
            x,
            order[: total - p * n],
            p * n,
            total,
            sigma0,
            sigma_final,
            kind,
            dim,
            rate_floor,
            counts_mode,
        )
    return w


def check_kernel_against_reference(
    kind: str, rate_floor: float, counts_mode: str, m: int, dim: int, radius0: float, split: int
) -> float:
    """Train with the kernel (two calls, split at step ``split``) and with the numpy
    reference from the same cells; assert they agree. Returns the reference's largest
    log10 growth of a stored vector before renormalisation."""
    x = clustered(60, m, 3, 0.4, SEED + 1)[0]
    n = x.shape[0]
    rng = np.random.default_rng(SEED)
    w0 = initial_cells(dim, m, min(20.0, auto_min_angle(dim, m)), rng)
    order = np.concatenate([np.arange(n), rng.permutation(n), np.arange(n), np.arange(n)] * 2)
    total = order.size

    w_ref, c_ref = w0.copy(), np.zeros(dim * dim)
    growth = reference_pass(
        w_ref, c_ref, x, order, 0, total, radius0, 0.77, kind, dim, rate_floor, counts_mode
    )

    ut = np.ascontiguousarray(w0.T)
    sq = np.empty(dim * dim)
    kernels.renormalise_all(ut, sq)
    counts = np.zeros(dim * dim)
    code = kernels.NEIGHBOURHOOD_GAUSSIAN if kind == "gaussian" else kernels.NEIGHBOURHOOD_BUBBLE
    mode = kernels.COUNT_WINNER if counts_mode == "winner" else kernels.COUNT_NEIGHBOURHOOD
    # two calls check that step0 continues the radius schedule
    for lo, hi in ((0, split), (split, total)):
        kernels.train_pass(
            ut, sq, counts, x, order[lo:hi], lo, total, radius0, 0.77, code, dim, rate_floor, mode
        )
    kernels.renormalise_all(ut, sq)

    np.testing.assert_allclose(ut.T, w_ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(counts, c_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sq, 1.0, rtol=0, atol=1e-12)
    return float(growth.max())


@pytest.mark.parametrize(
    ("kind", "rate_floor", "counts_mode"),
    [
        ("gaussian", 0.0, "winner"),
        ("gaussian", 0.0, "neighbourhood"),
        ("gaussian", 0.05, "neighbourhood"),
        ("bubble", 0.02, "winner"),
        ("bubble", 1.0, "neighbourhood"),
    ],
)
def test_kernel_equals_numpy_reference(kind: str, rate_floor: float, counts_mode: str) -> None:
    growth = check_kernel_against_reference(kind, rate_floor, counts_mode, 4, 6, 2.7, 100)
    if rate_floor == 1.0:
        # cells grow past 1e15 before renormalisation: the kernel's rescaling of long
        # stored vectors (‖u‖² > 1e30) is exercised
        assert growth > 15


@pytest.mark.parametrize("m", [2, 3, 5, 8, 9, 13, 16, 17, 24])
def test_kernel_paths_equal_numpy_reference(m: int) -> None:
    # each feature count takes its own mix of the dot-product sweeps (k < 9 in one, or
    # k = 0 alone, then groups of 8, 4, 2, 1 k) and odd counts the spare row of the
    # two-feature update sweeps; on a 13 x 13 map with σ from 6 down, rows hold runs of
    # 12 cells and more (the fused rounding of 2 u·x + γ x·x) and fewer, blocks whose
    # neighbourhoods fill the map (one eight-step sweep) and small ones (step by step);
    # the split at step 101 leaves blocks of 5 and 3 steps
    check_kernel_against_reference("gaussian", 0.01, "neighbourhood", m, 13, 6.0, 101)


def exact_fma(a: float, b: float, c: float) -> float:
    """a * b + c rounded once to the nearest double (exact rationals)."""
    return float(Fraction(a) * Fraction(b) + Fraction(c))


def test_one_step_is_rounded_as_documented() -> None:
    # bit for bit: one bubble step on a 25 x 25 map against the arithmetic the kernel
    # documents, every fused multiply-add rounded once. The new ‖u + γx‖² is
    # γ (2 u·x + γ x·x) + ‖u‖² with γ x·x fused into the inner sum on the first 8⌊L/8⌋
    # cells of a row's run of L >= 12 cells, and 2 u·x fused on the others.
    dim, m, radius = 25, 5, 12.5
    rng = np.random.default_rng(SEED + 9)
    ut = np.ascontiguousarray(unit_rows(rng.standard_normal((dim * dim, m))).T)
    sq = np.empty(dim * dim)
    kernels.renormalise_all(ut, sq)
    centre = (dim // 2) * dim + dim // 2
    x = 0.9 * ut[:, [centre]].T.copy()  # the centre cell wins; x·x far from 1: γ x·x is not γ
    ut0, sq0 = ut.copy(), sq.copy()
    counts = np.zeros(dim * dim)
    kernels.train_pass(
        ut, sq, counts, x, np.array([0]), 0, 1, radius, radius,
        kernels.NEIGHBOURHOOD_BUBBLE, dim, 0.001, kernels.COUNT_NEIGHBOURHOOD,
    )  # fmt: skip

    xv = x[0]
    dots = ut0[0] * xv[0]  # u·x summed in feature order, one rounding per term
    xx = 0.0
    for k in range(m):
        xx = exact_fma(xv[k], xv[k], xx)
        if k > 0:
            dots = np.array([exact_fma(ut0[k, c], xv[k], dots[c]) for c in range(dim * dim)])
    nrm = np.sqrt(sq0)
    assert int(np.argmax(dots * (1.0 / nrm))) == centre
    want_sq, want_ut, want_counts = sq0.copy(), ut0.copy(), np.zeros(dim * dim)
    fused_differs = unfused_differs = 0
    for i in range(dim):
        di2 = (i - dim // 2) ** 2
        hw = max(h for h in range(dim // 2 + 1) if h * h + di2 <= radius * radius)
        lo, hi = i * dim + dim // 2 - hw, i * dim + dim // 2 + hw + 1
        n_fused = (hi - lo) // 8 * 8 if hi - lo >= 12 else 0
        for c in range(lo, hi):
            gamma = nrm[c]  # rate 1 / (1 + 0) and h = 1
            fused = exact_fma(gamma, exact_fma(gamma, xx, 2.0 * dots[c]), sq0[c])
            unfused = exact_fma(gamma, exact_fma(2.0, dots[c], gamma * xx), sq0[c])
            want_sq[c] = fused if c < lo + n_fused else unfused
            fused_differs += c < lo + n_fused and fused != unfused
            unfused_differs += c >= lo + n_fused and fused != unfused
            want_ut[:, c] = [exact_fma(gamma, xv[k], ut0[k, c]) for k in range(m)]
            want_counts[c] = 1.0
    # both roundings occur and matter on this map, so the comparison tells them apart
    assert fused_differs > 0
    assert unfused_differs > 0
    assert sq.tobytes() == want_sq.tobytes()
    assert ut.tobytes() == want_ut.tobytes()
    np.testing.assert_array_equal(counts, want_counts)


def test_fit_equals_reference_training() -> None:
    x = clustered(50, 4, 3, 0.4, SEED + 2)[0]
    km = KohonenMap(
        dim=5,
        n_passes=4,
        min_angle=15.0,
        radius0=2.3,
        radius_final=0.6,
        shuffle_every=2,
        rate_floor=0.01,
        random_state=SEED,
    ).fit(x)
    w_ref = reference_fit(x, 5, 4, 15.0, 2.3, 0.6, "gaussian", 2, 0.01, "neighbourhood", SEED)
    np.testing.assert_allclose(km.weights_, w_ref, rtol=0, atol=1e-10)


@pytest.mark.parametrize("n_updates", [37, 130, 200])
def test_update_budget_equals_reference_training(n_updates: int) -> None:
    # 50 vectors: 37 = part of one pass, 130 = two passes and 30 steps, 200 = 4 passes
    x = clustered(50, 4, 3, 0.4, SEED + 2)[0]
    options = {"dim": 5, "min_angle": 15.0, "radius0": 2.3, "radius_final": 0.6}
    km = KohonenMap(**options, shuffle_every=2, n_updates=n_updates, random_state=SEED).fit(x)
    w_ref = reference_fit(
        x, 5, 1, 15.0, 2.3, 0.6, "gaussian", 2, 0.001, "neighbourhood", SEED,
        n_updates=n_updates,
    )  # fmt: skip
    np.testing.assert_allclose(km.weights_, w_ref, rtol=0, atol=1e-10)
    if n_updates == 200:  # a whole number of passes is the same as n_passes
        by_passes = KohonenMap(**options, shuffle_every=2, n_passes=4, random_state=SEED).fit(x)
        np.testing.assert_array_equal(km.weights_, by_passes.weights_)


# --------------------------------------------------------------------------------------
# training results


def test_winners_equal_brute_force(fitted: KohonenMap, data: np.ndarray) -> None:
    w = fitted.weights_
    brute = np.array([max(range(w.shape[0]), key=lambda c: float(x @ w[c])) for x in data])
    np.testing.assert_array_equal(fitted.winners(data), brute)
    hits = np.bincount(brute, minlength=49).reshape(7, 7)
    np.testing.assert_array_equal(fitted.hits_, hits)
    assert fitted.hits_.sum() == data.shape[0]


def test_cells_unit_length_after_training(fitted: KohonenMap) -> None:
    np.testing.assert_allclose(np.linalg.norm(fitted.weights_, axis=1), 1.0, atol=1e-12)
    assert fitted.weights_.shape == (49, 5)


def test_training_moves_cells_towards_data() -> None:
    # tight clusters (~6° around their centres): the spread initial cells are far from the
    # data, the trained cells close
    x = clustered(400, 5, 4, 0.05, SEED + 5)[0]
    # the same generator draws the initial cells first, so these are the map's start
    start = initial_cells(7, 5, auto_min_angle(7, 5), np.random.default_rng(SEED))
    before = quantization_error(x, start)
    km = KohonenMap(dim=7, n_passes=3, random_state=SEED).fit(x)
    assert km.quantization_error_ < before
    # counting wins only (MacQueen's k-means law) follows the data closely
    km = KohonenMap(dim=7, n_passes=3, rate_counts="winner", random_state=SEED).fit(x)
    assert km.quantization_error_ < 0.5 * before


def test_same_seed_same_map_bit_for_bit(data: np.ndarray) -> None:
    a = KohonenMap(dim=7, n_passes=3, random_state=SEED).fit(data)
    b = KohonenMap(dim=7, n_passes=3, random_state=SEED).fit(data)
    assert a.weights_.tobytes() == b.weights_.tobytes()
    np.testing.assert_array_equal(a.peaks_, b.peaks_)
    c = KohonenMap(dim=7, n_passes=3, random_state=SEED + 1).fit(data)
    assert not np.allclose(a.weights_, c.weights_)


def test_random_state_generator_is_the_only_randomness(data: np.ndarray) -> None:
    a = KohonenMap(dim=6, n_passes=2, random_state=np.random.default_rng(7)).fit(data)
    b = KohonenMap(dim=6, n_passes=2, random_state=7).fit(data)
    assert a.weights_.tobytes() == b.weights_.tobytes()


def test_progress_reports_each_pass(data: np.ndarray) -> None:
    seen: list[tuple[int, int]] = []
    KohonenMap(dim=5, n_passes=3, random_state=SEED).fit(
        data, progress=lambda d, t: seen.append((d, t))
    )
    assert seen == [(1, 3), (2, 3), (3, 3)]


def test_clusters_are_recovered() -> None:
    # six well-separated clusters (~8° around centres ~90° apart) visited in turn, in runs
    # of 40 as in trajectory order: the peaks' classification must reproduce them
    rng = np.random.default_rng(SEED + 3)
    centres = unit_rows(rng.standard_normal((6, 8)))
    labels = np.tile(np.repeat(np.arange(6), 40), 9)[:2000]
    x = unit_rows(centres[labels] + 0.05 * rng.standard_normal((2000, 8)))
    km = KohonenMap(dim=10, n_passes=5, random_state=SEED).fit(x)
    assert adjusted_rand_score(labels, km.classify(x)) > 0.95
    assert 6 <= km.peaks_.size <= 8


def test_half_exponent_keeps_at_least_as_many_peaks_on_a_trained_map() -> None:
    x = clustered(1500, 6, 10, 0.35, SEED + 4)[0]
    km = KohonenMap(dim=12, n_passes=3, random_state=SEED).fit(x)
    assert select_peaks(km.hits_, 0.5).size >= select_peaks(km.hits_, 1.0).size
    np.testing.assert_array_equal(select_peaks(km.hits_, 1.0), km.peaks_)


# --------------------------------------------------------------------------------------
# initial cells


@pytest.mark.parametrize(("dim", "m", "angle"), [(10, 6, None), (8, 3, 12.0), (6, 20, 60.0)])
def test_initial_cells_pairwise_apart(dim: int, m: int, angle: float | None) -> None:
    d = auto_min_angle(dim, m) if angle is None else angle
    cells = initial_cells(dim, m, d, np.random.default_rng(SEED))
    assert cells.shape == (dim * dim, m)
    np.testing.assert_allclose(np.linalg.norm(cells, axis=1), 1.0, atol=1e-12)
    cos = cells @ cells.T
    pairs = np.degrees(np.arccos(np.clip(cos[np.triu_indices(dim * dim, 1)], -1, 1)))
    assert pairs.min() >= d - 1e-9


def test_auto_angle_matches_closed_forms() -> None:
    # m = 3: P(angle < d) = (1 - cos d) / 2, so dim² (1 - cos d) / 2 = 1/2 gives cos d = 1 - 1/dim²
    assert auto_min_angle(30, 3) == pytest.approx(math.degrees(math.acos(1 - 1 / 900)), rel=1e-9)
    # m = 2: P(angle < d) = d / 180°, so d = 90° / dim²
    assert auto_min_angle(30, 2) == pytest.approx(90 / 900, rel=1e-9)
    assert auto_min_angle(30, 1) == 0.0
    # more dimensions, wider default
    assert auto_min_angle(30, 10) < auto_min_angle(30, 20)


def test_auto_angle_is_feasible_for_30x30_in_10_to_20_dimensions() -> None:
    for m in (10, 16, 20):
        cells = initial_cells(30, m, auto_min_angle(30, m), np.random.default_rng(SEED))
        assert cells.shape == (900, m)


def test_infeasible_angle_is_a_clear_error() -> None:
    # at most 14 points fit on the sphere S² pairwise 60° apart, never 25
    with pytest.raises(
        ConfigError,
        match=r"cannot place 25 initial cells \(5x5 map\) of dimension 3 pairwise at least 60 "
        r"degrees apart: only \d+ fitted in \d+ random draws; use a smaller min_angle "
        r"\(e\.g\. 'auto' = 16\.3 degrees here\) or a smaller map",
    ):
        initial_cells(5, 3, 60.0, np.random.default_rng(SEED))
    x = clustered(30, 3, 2, 0.3, SEED)[0]
    with pytest.raises(ConfigError, match="pairwise at least 60 degrees"):
        KohonenMap(dim=5, min_angle=60, random_state=SEED).fit(x)


# --------------------------------------------------------------------------------------
# peaks


def test_peaks_hand_landscape_radius_grows_as_peaks_fall() -> None:
    hits = np.array(
        [
            [0, 0, 0, 0, 0],
            [0, 8, 0, 0, 0],
            [0, 0, 0, 0, 4],
            [0, 0, 0, 0, 0],
            [2, 0, 0, 0, 1],
        ]
    )
    # H = 8 at (1,1) = cell 6, radius ⌈8/8⌉ = 1: its 3×3 square holds no other hits.
    # Then 4 at (2,4) = cell 14, radius ⌈8/4⌉ = 2: rows 0-4, cols 2-4, removes (4,4).
    # Then 2 at (4,0) = cell 20, radius 4: nothing left.
    np.testing.assert_array_equal(select_peaks(hits), [6, 14, 20])
    np.testing.assert_array_equal(select_peaks(hits, metric="euclidean"), [6, 14, 20])


def test_peaks_hand_landscape_metric_decides_the_diagonal() -> None:
    hits = np.array(
        [
            [9, 0, 0, 0],
            [0, 3, 0, 0],
            [0, 0, 0, 0],
            [0, 0, 0, 0],
        ]
    )
    # H = 9 at cell 0, radius 1. The diagonal neighbour (1,1) is at Chebyshev distance 1
    # (removed) but Euclidean distance √2 > 1 (kept, and then a peak of radius 3).
    np.testing.assert_array_equal(select_peaks(hits, metric="chebyshev"), [0])
    np.testing.assert_array_equal(select_peaks(hits, metric="euclidean"), [0, 5])


def test_peaks_hand_landscape_exponent() -> None:
    hits = np.zeros((6, 6), dtype=int)
    hits[0, 0] = 16  # cell 0
    hits[3, 0] = 4  # cell 18
    hits[5, 4] = 1  # cell 34
    # ν = 1: 16 at 0 (radius 1); 4 at (3,0) radius ⌈16/4⌉ = 4 reaches (5,4): max(2,4) = 4.
    np.testing.assert_array_equal(select_peaks(hits, 1.0), [0, 18])
    # ν = 0.5: (3,0) gets radius ⌈√4⌉ = 2, so (5,4) survives and is a peak (radius 4).
    np.testing.assert_array_equal(select_peaks(hits, 0.5), [0, 18, 34])


def test_peaks_ties_go_to_the_lower_cell() -> None:
    hits = np.array([[5, 5, 0], [0, 0, 0], [0, 0, 5]])
    # cells 0 and 1 tie at H = 5: cell 0 first, radius 1 removes cell 1; cell 8 is 2 away
    np.testing.assert_array_equal(select_peaks(hits), [0, 8])


def test_peaks_of_empty_landscape() -> None:
    assert select_peaks(np.zeros((3, 3))).size == 0


def test_peak_arguments_are_checked() -> None:
    with pytest.raises(ConfigError, match="unknown peak metric 'manhattan'; expected one of"):
        select_peaks(np.ones((2, 2)), metric="manhattan")
    with pytest.raises(ConfigError, match="peak exponent must be a finite number >= 0"):
        select_peaks(np.ones((2, 2)), exponent=-1.0)
    with pytest.raises(InputError, match="finite non-negative counts"):
        select_peaks(np.array([[1, -1]]))


def _radius(top: float, count: float, exponent: float) -> int:
    return math.ceil((top / count) ** exponent - 1e-9)


def _within(a: int, b: int, cols: int, r: int, metric: str) -> bool:
    di, dj = abs(a // cols - b // cols), abs(a % cols - b % cols)
    return max(di, dj) <= r if metric == "chebyshev" else di * di + dj * dj <= r * r


@settings(max_examples=200, deadline=None)
@given(
    st.integers(2, 7),
    st.integers(2, 7),
    st.data(),
    st.sampled_from([1.0, 0.5, 0.0, 1.5]),
    st.sampled_from(["chebyshev", "euclidean"]),
)
def test_peaks_follow_the_rule(
    rows: int, cols: int, draw: Any, exponent: float, metric: str
) -> None:
    values = draw.draw(st.lists(st.integers(0, 12), min_size=rows * cols, max_size=rows * cols))
    hits = np.array(values).reshape(rows, cols)
    flat = hits.ravel()
    peaks = [int(p) for p in select_peaks(hits, exponent, metric)]
    assert len(set(peaks)) == len(peaks)
    assert all(flat[p] > 0 for p in peaks)  # zero-hit cells are never peaks
    assert [flat[p] for p in peaks] == sorted((flat[p] for p in peaks), reverse=True)
    if not flat.any():
        assert peaks == []
        return
    top = flat.max()
    assert flat[peaks[0]] == top

    def rank(c: int) -> tuple[int, int]:  # selection order: more hits, then lower index
        return (-int(flat[c]), c)

    # no peak lies within the radius of an earlier peak
    for i, p in enumerate(peaks):
        for q in peaks[:i]:
            assert not _within(q, p, cols, _radius(top, flat[q], exponent), metric)
    # every other cell with hits lies within the radius of a peak selected before it
    for c in np.flatnonzero(flat):
        if c in peaks:
            continue
        assert any(
            rank(p) < rank(int(c))
            and _within(p, int(c), cols, _radius(top, flat[p], exponent), metric)
            for p in peaks
        )


# --------------------------------------------------------------------------------------
# quality measures


def test_quality_measures_against_brute_force(fitted: KohonenMap, data: np.ndarray) -> None:
    w, dim = fitted.weights_, 7
    angles, bad = [], 0
    for x in data:
        dots = [float(x @ w[c]) for c in range(w.shape[0])]
        ranked = sorted(range(len(dots)), key=lambda c: (-dots[c], c))
        angles.append(math.degrees(math.acos(min(1.0, dots[ranked[0]]))))
        a, b = ranked[0], ranked[1]
        if max(abs(a // dim - b // dim), abs(a % dim - b % dim)) > 1:
            bad += 1
    assert fitted.quantization_error_ == pytest.approx(np.mean(angles), rel=1e-10)
    assert fitted.topographic_error_ == pytest.approx(bad / len(data), abs=1e-15)
    assert quantization_error(data, w) == pytest.approx(np.mean(angles), rel=1e-10)
    assert topographic_error(data, w, dim) == pytest.approx(bad / len(data), abs=1e-15)


def test_topographic_error_counts_diagonal_neighbours_as_adjacent() -> None:
    # a 3×3 map whose cells are the basis directions of R^9; x mixes cell 0 with 4
    # (diagonal: adjacent) or with 8 (two apart: an error)
    w = np.eye(9)
    x = unit_rows(np.array([[1.0, 0, 0, 0, 0.9, 0, 0, 0, 0], [1.0, 0, 0, 0, 0, 0, 0, 0, 0.9]]))
    assert topographic_error(x[:1], w, 3) == 0.0
    assert topographic_error(x[1:], w, 3) == 1.0
    assert topographic_error(x, w, 3) == 0.5


# --------------------------------------------------------------------------------------
# classification and the EvidenceMap value


def test_classify_is_nearest_characteristic_vector(fitted: KohonenMap, data: np.ndarray) -> None:
    cv = fitted.characteristic_vectors_
    np.testing.assert_array_equal(cv, fitted.weights_[fitted.peaks_])
    brute = [int(np.argmax([x @ v for v in cv])) for x in data]
    np.testing.assert_array_equal(fitted.classify(data), brute)
    np.testing.assert_array_equal(fitted.classify(cv), np.arange(cv.shape[0]))
    # the answer does not depend on the vectors' length
    np.testing.assert_array_equal(fitted.classify(3.0 * data), brute)


def test_map_round_trips_through_json_and_npz(
    fitted: KohonenMap, data: np.ndarray, tmp_path: Any
) -> None:
    scalars, arrays = fitted.map_.to_arrays()
    text = json.dumps(scalars)
    np.savez(tmp_path / "m.npz", **arrays)
    with np.load(tmp_path / "m.npz") as npz:
        back = EvidenceMap.from_arrays(json.loads(text), {k: npz[k] for k in npz.files})
    assert back.dim == 7
    assert back.n_evidence == fitted.peaks_.size
    assert back.n_features == 5
    assert back.weights.tobytes() == fitted.weights_.tobytes()
    np.testing.assert_array_equal(back.hits, fitted.hits_)
    np.testing.assert_array_equal(back.classify(data), fitted.classify(data))
    np.testing.assert_array_equal(back.winners(data), fitted.winners(data))


def test_map_is_frozen(fitted: KohonenMap) -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        fitted.map_.dim = 3  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        fitted.map_.weights[0, 0] = 1.0


def test_map_file_errors(fitted: KohonenMap) -> None:
    scalars, arrays = fitted.map_.to_arrays()
    with pytest.raises(ModelFileError, match=r"missing entries \['peaks'\]"):
        EvidenceMap.from_arrays(scalars, {k: v for k, v in arrays.items() if k != "peaks"})
    with pytest.raises(
        ModelFileError, match=r"expected format 'introspect\.EvidenceMap' version 1"
    ):
        EvidenceMap.from_arrays({**scalars, "version": 2}, arrays)
    with pytest.raises(ModelFileError, match=r"corrupt evidence map.*unit length"):
        EvidenceMap.from_arrays(scalars, {**arrays, "weights": 2 * arrays["weights"]})
    zero = int(np.flatnonzero(arrays["hits"].ravel() == 0)[0])
    with pytest.raises(ModelFileError, match=r"corrupt evidence map.*cell with hits"):
        EvidenceMap.from_arrays(scalars, {**arrays, "peaks": np.array([zero])})


def test_map_invariants() -> None:
    w = np.eye(4)
    hits = np.array([[3, 0], [1, 0]])
    m = EvidenceMap(dim=2, weights=w, hits=hits, peaks=np.array([0, 2]))
    np.testing.assert_array_equal(m.characteristic_vectors, w[[0, 2]])
    with pytest.raises(InputError, match=r"weights must have shape \(4, n_features\)"):
        EvidenceMap(dim=2, weights=np.eye(3), hits=hits, peaks=np.array([0]))
    with pytest.raises(InputError, match="peaks must not repeat"):
        EvidenceMap(dim=2, weights=w, hits=hits, peaks=np.array([0, 0]))
    with pytest.raises(InputError, match=r"cell indices in \[0, 4\)"):
        EvidenceMap(dim=2, weights=w, hits=hits, peaks=np.array([4]))


# --------------------------------------------------------------------------------------
# validation


def test_bad_vectors_are_input_errors(data: np.ndarray) -> None:
    km = KohonenMap(dim=4, n_passes=1)
    long_row = data.copy()
    long_row[3] *= 2
    with pytest.raises(InputError, match=r"row 3 has norm 2 \(1 rows in all\)"):
        km.fit(long_row)
    nan_row = data.copy()
    nan_row[1, 0] = np.nan
    with pytest.raises(InputError, match="row 1 has NaN or infinite values"):
        km.fit(nan_row)
    with pytest.raises(InputError, match=r"shape \(n_vectors, n_features\)"):
        km.fit(data[0])


def test_wrong_feature_count_in_classify(fitted: KohonenMap, data: np.ndarray) -> None:
    with pytest.raises(InputError, match="X has 4 features but the map was trained on 5"):
        fitted.classify(data[:, :4])


def test_not_fitted() -> None:
    with pytest.raises(NotFittedError, match="not fitted yet"):
        KohonenMap().classify(np.eye(3))


@pytest.mark.parametrize(
    ("params", "message"),
    [
        (
            {"neighbourhood": "mexican"},
            "unknown neighbourhood 'mexican'; expected one of 'gaussian', 'bubble'",
        ),
        (
            {"peak_metric": "l1"},
            "unknown peak metric 'l1'; expected one of 'chebyshev', 'euclidean'",
        ),
        ({"dim": 1}, "dim must be an integer >= 2; got 1"),
        ({"n_passes": 0}, "n_passes must be an integer >= 1; got 0"),
        ({"n_updates": 0}, "n_updates must be an integer >= 1 or None; got 0"),
        ({"shuffle_every": 0}, "shuffle_every must be an integer >= 1 or None; got 0"),
        ({"min_angle": "wide"}, "min_angle must be 'auto' or degrees in \\[0, 180\\); got 'wide'"),
        ({"min_angle": 180}, "min_angle must be 'auto' or degrees"),
        ({"radius0": 0.5}, "radius0 must be a number >= radius_final \\(1\\)"),
        ({"radius0": "wide"}, "radius0 must be a number >= radius_final"),
        ({"radius_final": 0}, "radius_final must be a number > 0; got 0"),
        ({"rate_floor": 2.0}, "rate_floor must be a number in \\[0, 1\\]; got 2.0"),
        ({"peak_exponent": -1}, "peak_exponent must be a finite number >= 0; got -1"),
    ],
)
def test_bad_parameters_are_config_errors(
    params: dict[str, Any], message: str, data: np.ndarray
) -> None:
    with pytest.raises(ConfigError, match=message):
        KohonenMap(**{"dim": 4, "n_passes": 1, **params}).fit(data)


def test_init_only_stores_parameters() -> None:
    km = KohonenMap(dim=-3, neighbourhood="nonsense", min_angle="x")
    assert (km.dim, km.neighbourhood, km.min_angle) == (-3, "nonsense", "x")
    assert not hasattr(km, "map_")


def test_winners_function_uses_numpy_tie_rule() -> None:
    w = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    np.testing.assert_array_equal(winners(np.array([[1.0, 0.0], [0.0, 1.0]]), w), [0, 2])


def _first_best(scores: np.ndarray) -> int:
    """The first cell of largest score (NaN never wins); all -inf or NaN: the first -inf, or 0."""
    finite = np.where(np.isnan(scores), -np.inf, scores)
    top = finite.max()
    if top == -np.inf:
        at = np.flatnonzero(scores == -np.inf)
        return int(at[0]) if at.size else 0
    return int(np.flatnonzero(finite == top)[0])


@pytest.mark.parametrize("n_cells", [3, 16, 33, 225, 2025])
def test_winner_is_the_first_cell_of_largest_score_with_ties_and_nan(n_cells: int) -> None:
    """The vectorised search (16 running maxima) against a plain scan, ties included."""
    rng = np.random.default_rng(n_cells)
    best = np.empty(kernels._LANES)
    where = np.empty(kernels._LANES, dtype=np.int64)
    for trial in range(200):
        dots = rng.integers(-3, 4, size=(8, n_cells)).astype(np.float64)  # many ties
        inv = rng.choice([0.5, 1.0, 2.0], size=n_cells)
        if trial % 4 == 1:
            dots[rng.random(dots.shape) < 0.3] = np.nan
        if trial % 4 == 2:
            dots[:] = -np.inf
            dots[rng.random(dots.shape) < 0.5] = np.nan
        if trial % 4 == 3:
            dots[:] = np.nan
        for b in range(8):
            got = kernels._winner(dots, b, inv, best, where)
            assert got == _first_best(dots[b] * inv), (trial, b)
