"""Code book, clique splitting, sharing rule and the initial model λ0."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from introspect.codebook import (
    END,
    START,
    build_state_space,
    code_book_counts,
    initial_transmat,
    label_evidence_rows,
    label_evidence_weights,
    maximal_cliques,
    share_association,
    wrap_histories,
)
from introspect.errors import ConfigError
from introspect.labels import LabelSet

LABELS = LabelSet(("go", "turn", "stop"), start=("go",), end=("stop",))


def unit(angles_deg: list[float]) -> np.ndarray:
    a = np.deg2rad(angles_deg)
    return np.column_stack([np.cos(a), np.sin(a)])


def test_code_book_counts_match_loop() -> None:
    rng = np.random.default_rng(0)
    ev = rng.integers(0, 5, 200)
    lab = rng.integers(0, 4, 200)
    counts = code_book_counts(ev, lab, 5, 4)
    expected = np.zeros((4, 5), dtype=int)
    for e, s in zip(ev, lab, strict=True):
        expected[s, e] += 1
    np.testing.assert_array_equal(counts, expected)


def brute_maximal_cliques(
    items: list[int], vectors: np.ndarray, rho: float
) -> set[tuple[int, ...]]:
    def close(i: int, j: int) -> bool:
        return bool(np.degrees(np.arccos(np.clip(vectors[i] @ vectors[j], -1, 1))) <= rho + 1e-9)

    cliques = [
        set(c)
        for r in range(1, len(items) + 1)
        for c in itertools.combinations(items, r)
        if all(close(i, j) for i, j in itertools.combinations(c, 2))
    ]
    maximal = {tuple(sorted(c)) for c in cliques if not any(c < d for d in cliques)}
    return {c for c in maximal if len(c) >= 2}


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0, 360), min_size=2, max_size=8, unique=True), st.floats(10, 80))
def test_maximal_cliques_match_brute_force(angles: list[float], rho: float) -> None:
    vectors = unit(angles)
    items = np.arange(len(angles))
    got = set(maximal_cliques(items, vectors, rho))
    assert got == brute_maximal_cliques(list(range(len(angles))), vectors, rho)


def test_two_groups_split_into_two_substates_and_isolated_item_is_shared() -> None:
    # items 0,1 near 0°, items 2,3 near 90°, item 4 at 50° (isolated at rho = 30°); the
    # layout is symmetric about 50°, so both substates have the same row mass
    vectors = unit([0, 10, 90, 100, 50])
    counts = np.zeros((4, 5), dtype=np.int64)
    counts[0] = [10, 10, 10, 10, 4]  # "go" uses all five
    counts[1] = [0, 0, 5, 0, 0]  # "turn" has a single item: unsplit
    counts[3] = [1, 1, 1, 1, 1]  # nomark
    space = build_state_space(counts, vectors, LABELS, rho=30.0)
    go = space.substates("go")
    assert len(go) == 2
    assert [space.ev[s] for s in go] == [(0, 1), (2, 3)]
    assert space.names[go[0]] == "go.0"
    assert space.names[0] == START
    assert space.names[-1] == END
    assert space.substates("turn") == [space.names.index("turn")]
    assert space.substates("stop") == []  # never observed: no state
    # item 4 is equally similar to both clique means, so it is shared equally
    raw = share_association(counts[0].astype(float), [(0, 1), (2, 3)], vectors)
    assert raw[0, 4] == pytest.approx(raw[1, 4])
    # item 0 goes mostly to its own clique (cos 5° vs clip(cos 95°) = 0)
    assert raw[1, 0] == pytest.approx(0.0)
    np.testing.assert_allclose(raw.sum(axis=1), 1.0)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 12), st.floats(15, 70), st.booleans())
def test_state_space_is_stochastic_and_keeps_evidence(
    seed: int, m: int, rho: float, split: bool
) -> None:
    rng = np.random.default_rng(seed)
    vectors = rng.normal(size=(m, 3))
    vectors /= np.linalg.norm(vectors, axis=1, keepdims=True)
    counts = rng.integers(0, 4, size=(4, m)) * (rng.random((4, m)) < 0.6)
    counts[3, 0] += 1  # at least one count
    space = build_state_space(counts, vectors, LABELS, rho=rho, split=split)
    assert space.n_evidence == m
    assert space.emissionprob.shape == (space.n_states, m + 2)
    np.testing.assert_allclose(space.emissionprob.sum(axis=1), 1.0)
    np.testing.assert_allclose(space.transmat.sum(axis=1), 1.0)
    assert space.transmat[:, 0].sum() == 0.0  # nothing enters s_start
    assert space.transmat[-1, -1] == 1.0
    assert space.startprob[0] == 1.0
    # real states never emit the supplementary observations
    assert np.all(space.emissionprob[1:-1, m:] == 0.0)
    # every observed label has at least one substate; splitting only refines labels
    for li, label in enumerate(LABELS.all):
        assert (len(space.substates(label)) > 0) == bool(counts[li].sum())
    if not split:
        assert space.n_states == 2 + int((counts.sum(axis=1) > 0).sum())


def test_initial_transmat_structure() -> None:
    # [s_start, go, go, turn, stop, s_end] with go = 0, stop = 2
    ab = np.array([-1, 0, 0, 1, 2, -1])
    t = initial_transmat(ab, {0}, {2}, epsilon=0.01)
    np.testing.assert_allclose(t[0], [0, 0.495, 0.495, 0.005, 0.005, 0])
    np.testing.assert_allclose(t[4], [0, 0.0025, 0.0025, 0.0025, 0.0025, 0.99])
    np.testing.assert_allclose(t[3], [0, 0.2, 0.2, 0.2, 0.2, 0.2])
    np.testing.assert_allclose(t[5], [0, 0, 0, 0, 0, 1])


def test_wrap_and_label_weights() -> None:
    ev = np.array([3, 1, 2, 0, 0])
    lengths = np.array([3, 2])
    wrapped, wl = wrap_histories(ev, lengths, n_evidence=4)
    assert wrapped.tolist() == [4, 3, 1, 2, 5, 4, 0, 0, 5]
    assert wl.tolist() == [5, 4]
    ab = np.array([-1, 0, 1, -1])
    labels = np.array([0, 2, 1, 2, 2])  # nomark = 2
    w = label_evidence_weights(labels, lengths, ab, kappa=0.1, nomark=2)
    assert w.shape == (9, 4)
    np.testing.assert_allclose(w[1], [0.1, 1.0, 0.1, 0.1])  # labelled 0
    np.testing.assert_allclose(w[2], 1.0)  # nomark
    np.testing.assert_allclose(w[3], [0.1, 0.1, 1.0, 0.1])  # labelled 1
    np.testing.assert_allclose(w[[0, 4, 5, 8]], 1.0)  # e_start / e_end


@pytest.mark.parametrize("seed", range(4))
def test_label_evidence_rows_are_the_weights_step_by_step(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n_labels, nomark = 5, 4
    lengths = rng.integers(1, 12, size=6)
    labels = rng.integers(0, n_labels, size=int(lengths.sum()))
    ab = np.concatenate([[-1], rng.integers(0, n_labels - 1, size=9), [-1]])
    kappa = float(rng.choice([0.0, 0.1, 1.0]))
    rows = label_evidence_rows(labels, lengths, ab, kappa, nomark)
    expected = []  # brute force: the wrapped steps one by one
    at = 0
    for n in lengths:
        expected.append(np.ones(ab.shape[0]))  # e_start
        for label in labels[at : at + n]:
            if label == nomark:
                expected.append(np.ones(ab.shape[0]))
            else:
                expected.append(np.where(ab == label, 1.0, kappa))
        expected.append(np.ones(ab.shape[0]))  # e_end
        at += n
    np.testing.assert_array_equal(rows.dense(), np.array(expected))
    np.testing.assert_array_equal(
        label_evidence_weights(labels, lengths, ab, kappa, nomark), expected
    )
    assert rows.table.shape == (1 + n_labels, ab.shape[0])  # a row per label, not per step


def test_bad_parameters() -> None:
    counts = np.ones((4, 2), dtype=np.int64)
    vectors = unit([0, 90])
    with pytest.raises(ConfigError, match="rho must be an angle"):
        build_state_space(counts, vectors, LABELS, rho=0)
    with pytest.raises(ConfigError, match="epsilon must be in"):
        build_state_space(counts, vectors, LABELS, epsilon=1.0)
    with pytest.raises(ConfigError, match="kappa must be in"):
        label_evidence_weights(np.zeros(2, int), np.array([2]), np.array([-1, 0, -1]), 2.0, 1)
