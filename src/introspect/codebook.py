"""Code book, state splitting by maximal cliques, and the initial model λ0 (paper §3.1.2–3.3.3).

The code book counts, for each label s ∈ L ∪ {nomark}, the sequence vectors of each
evidence item: θ_s(e) = |V_e^s| / |V^s|. State splitting replaces each label by
substates: the maximal cliques of a graph over the label's evidence items with an edge
where two characteristic vectors are less than ρ apart. The initial model adds the
supplementary states ``s_start`` and ``s_end`` with their observations ``e_start`` and
``e_end`` and the transition structure of the paper's §3.3.3.

Decisions where the paper is silent or its Fig. 7 reads as a bug (design §5):

* cliques of one node are not substates; an isolated item's association is shared out
  among the label's cliques; a label without a clique of two keeps one unsplit state;
* every item's association with a label is shared among the label's substates in
  proportion to its clipped dot product with each clique's mean vector (Fig. 7 divides
  by that similarity, which would favour the *least* similar substate); rows are then
  normalised;
* a small emission floor keeps every history explainable;
* the supplementary states emit only ``e_start`` / ``e_end`` (structural zeros elsewhere),
  so EM cannot re-purpose them to explain real windows (measured: with the design's ε
  leak on their emissions, s_end became a "stopped at the goal" state).

Nothing here knows the task: labels come from a :class:`~introspect.labels.LabelSet`.
"""

from __future__ import annotations

from dataclasses import dataclass

import networkx as nx
import numpy as np
import numpy.typing as npt

from .errors import ConfigError
from .hmm.inference import RowWeights
from .labels import LabelSet

__all__ = [
    "END",
    "START",
    "StateSpace",
    "build_state_space",
    "code_book_counts",
    "initial_transmat",
    "label_evidence_rows",
    "label_evidence_weights",
    "maximal_cliques",
    "share_association",
    "wrap_histories",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

START = "s_start"
END = "s_end"
SUPPLEMENTARY = -1
"""The ``ab`` value of the supplementary states (they abstract to no label)."""


def code_book_counts(
    evidence: IntArray, labels: IntArray, n_evidence: int, n_labels: int
) -> IntArray:
    """|V_e^s|: sequence vectors per (label, evidence item), shape (n_labels, n_evidence)."""
    flat = labels.astype(np.int64) * n_evidence + evidence.astype(np.int64)
    counts = np.bincount(flat, minlength=n_labels * n_evidence)
    return counts.reshape(n_labels, n_evidence).astype(np.int64)


def maximal_cliques(
    items: IntArray, characteristic_vectors: FloatArray, rho_degrees: float
) -> list[tuple[int, ...]]:
    """Maximal cliques (of two nodes or more) of the angle graph over ``items``.

    An edge joins two items whose characteristic vectors are at most ``rho_degrees``
    apart. Cliques are returned sorted, each as a sorted tuple of item indices, so the
    state order does not depend on networkx's traversal.
    """
    cos_rho = np.cos(np.deg2rad(rho_degrees))
    vectors = characteristic_vectors[items]
    close = vectors @ vectors.T >= cos_rho - 1e-12
    graph = nx.Graph()
    graph.add_nodes_from(int(i) for i in items)
    rows, cols = np.nonzero(np.triu(close, k=1))
    graph.add_edges_from((int(items[r]), int(items[c])) for r, c in zip(rows, cols, strict=True))
    cliques = [tuple(sorted(int(n) for n in c)) for c in nx.find_cliques(graph) if len(c) >= 2]
    return sorted(cliques)


def share_association(
    assoc: FloatArray, cliques: list[tuple[int, ...]], characteristic_vectors: FloatArray
) -> FloatArray:
    """Share one label's association with each item among its substates (design §5).

    Parameters
    ----------
    assoc : array of shape (n_evidence,)
        The label's code-book counts.
    cliques : list of tuple of int
        The label's substates.
    characteristic_vectors : array of shape (n_evidence, n_features)

    Returns
    -------
    array of shape (n_cliques, n_evidence)
        Row-stochastic emission rows. Item e's association is split among the cliques in
        proportion to max(0, c_e · mean_q); an item orthogonal to every clique mean is
        split equally.
    """
    means = np.stack([characteristic_vectors[list(q)].mean(axis=0) for q in cliques])
    means /= np.linalg.norm(means, axis=1, keepdims=True)
    similarity = np.clip(means @ characteristic_vectors.T, 0.0, None)  # (n_cliques, n_evidence)
    total = similarity.sum(axis=0)
    share = np.where(total > 0, similarity / np.where(total > 0, total, 1.0), 1.0 / len(cliques))
    rows = share * assoc[None, :]
    sums = rows.sum(axis=1, keepdims=True)
    # A clique always holds items of the label, so its row has mass; guard anyway.
    return np.where(sums > 0, rows / np.where(sums > 0, sums, 1.0), 1.0 / assoc.shape[0])


def initial_transmat(
    ab: IntArray, start_labels: set[int], end_labels: set[int], epsilon: float
) -> FloatArray:
    """δ0 over [s_start, substates..., s_end] (paper §3.3.3, design §5).

    Nothing enters ``s_start``; ``s_end`` is absorbing; ``s_start`` never goes straight
    to ``s_end`` (a history is never empty). ``s_start`` goes to the substates of the
    start labels with total probability 1 − ε, and substates of the end labels go to
    ``s_end`` with probability 1 − ε; the rest of each row is shared equally. A label
    set with no start (or end) label makes that row uniform.
    """
    n = ab.shape[0]
    real = np.arange(1, n - 1)
    trans = np.zeros((n, n))
    trans[n - 1, n - 1] = 1.0

    starts = np.array([s for s in real if ab[s] in start_labels], dtype=np.int64)
    others = np.setdiff1d(real, starts)
    if starts.size and others.size:
        trans[0, starts] = (1.0 - epsilon) / starts.size
        trans[0, others] = epsilon / others.size
    else:
        trans[0, real] = 1.0 / real.size

    targets = np.concatenate([real, [n - 1]])
    for s in real:
        if ab[s] in end_labels:
            trans[s, n - 1] = 1.0 - epsilon
            trans[s, real] = epsilon / real.size
        else:
            trans[s, targets] = 1.0 / targets.size
    return trans


@dataclass(frozen=True, eq=False)
class StateSpace:
    """The state space Ψ and the initial model λ0.

    States are ordered ``[s_start, substates..., s_end]``; symbols are the evidence
    items ``0 .. M-1`` then ``e_start = M`` and ``e_end = M + 1``.

    Attributes
    ----------
    names : tuple of str
        ``"progress"`` for an unsplit label, ``"progress.2"`` for its third substate.
    ab : array of shape (n_states,) of int
        The abstraction ab: Ψ → L ∪ {nomark}, as an index into ``label_set.all``;
        -1 for the supplementary states.
    ev : tuple of tuple of int
        The evidence items of each state's clique (all the label's items if unsplit;
        empty for the supplementary states).
    counts : array of shape (n_labels, n_evidence) of int
        The code book |V_e^s|.
    startprob, transmat, emissionprob : arrays
        π, δ0 and θ0 of shapes (n_states,), (n_states, n_states), (n_states, M + 2).
    label_set : LabelSet
    """

    names: tuple[str, ...]
    ab: IntArray
    ev: tuple[tuple[int, ...], ...]
    counts: IntArray
    startprob: FloatArray
    transmat: FloatArray
    emissionprob: FloatArray
    label_set: LabelSet

    @property
    def n_states(self) -> int:
        return len(self.names)

    @property
    def n_evidence(self) -> int:
        return int(self.counts.shape[1])

    def substates(self, label: str) -> list[int]:
        """refine(label): the states whose ab is ``label``."""
        i = self.label_set.index(label)
        return [s for s in range(self.n_states) if self.ab[s] == i]


def build_state_space(
    counts: IntArray,
    characteristic_vectors: FloatArray,
    label_set: LabelSet,
    *,
    rho: float = 40.0,
    split: bool = True,
    epsilon: float = 0.01,
    emission_floor: float = 1e-3,
) -> StateSpace:
    """Split the labels into substates and build λ0.

    Parameters
    ----------
    counts : array of shape (n_labels, n_evidence)
        The code book, rows in ``label_set.all`` order.
    characteristic_vectors : array of shape (n_evidence, n_features)
    label_set : LabelSet
    rho : float
        Separation threshold, degrees.
    split : bool
        False keeps one state per label (the paper's "no splitting" baseline).
    epsilon : float
        Leak of the supplementary structure (design §5).
    emission_floor : float
        Share φ of each real state's emission spread uniformly over the evidence items.
    """
    if not 0 < rho < 180:
        raise ConfigError(f"rho must be an angle in (0, 180) degrees; got {rho}")
    if not 0 < epsilon < 1:
        raise ConfigError(f"epsilon must be in (0, 1); got {epsilon}")
    if not 0 <= emission_floor < 1:
        raise ConfigError(f"emission_floor must be in [0, 1); got {emission_floor}")
    n_evidence = counts.shape[1]
    names: list[str] = [START]
    ab: list[int] = [SUPPLEMENTARY]
    ev: list[tuple[int, ...]] = [()]
    rows: list[FloatArray] = []
    for li, label in enumerate(label_set.all):
        assoc = counts[li].astype(np.float64)
        items = np.flatnonzero(assoc)
        if items.size == 0:
            continue
        cliques = maximal_cliques(items, characteristic_vectors, rho) if split else []
        if len(cliques) <= 1:
            names.append(label)
            ab.append(li)
            ev.append(tuple(int(i) for i in items))
            rows.append(assoc / assoc.sum())
            continue
        for k, (clique, row) in enumerate(
            zip(cliques, share_association(assoc, cliques, characteristic_vectors), strict=True)
        ):
            names.append(f"{label}.{k}")
            ab.append(li)
            ev.append(clique)
            rows.append(row)
    if not rows:
        raise ConfigError("the code book is empty: no sequence vector was counted")
    names.append(END)
    ab.append(SUPPLEMENTARY)
    ev.append(())

    n = len(names)
    m = n_evidence
    emission = np.zeros((n, m + 2))
    real = np.stack(rows)
    emission[1:-1, :m] = (1.0 - emission_floor) * real + emission_floor / m
    # The supplementary states emit only their supplementary observations. The design's
    # 1 − ε (with ε spread over the real items) let EM turn the absorbing s_end into a
    # "robot stopped" state that explained the last windows of held-out runs itself.
    emission[0, m] = 1.0
    emission[-1, m + 1] = 1.0

    ab_array = np.array(ab, dtype=np.int64)
    start_labels = {label_set.index(s) for s in label_set.start}
    end_labels = {label_set.index(s) for s in label_set.end}
    startprob = np.zeros(n)
    startprob[0] = 1.0
    return StateSpace(
        names=tuple(names),
        ab=ab_array,
        ev=tuple(ev),
        counts=counts.astype(np.int64),
        startprob=startprob,
        transmat=initial_transmat(ab_array, start_labels, end_labels, epsilon),
        emissionprob=emission,
        label_set=label_set,
    )


def wrap_histories(
    evidence: IntArray, lengths: IntArray, n_evidence: int
) -> tuple[IntArray, IntArray]:
    """⟨e_start, e_1..e_T, e_end⟩ for each history; returns the new symbols and lengths."""
    out = np.empty(evidence.shape[0] + 2 * lengths.shape[0], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    for k in range(lengths.shape[0]):
        a, b = offsets[k], offsets[k + 1]
        o = a + 2 * k
        out[o] = n_evidence
        out[o + 1 : o + 1 + (b - a)] = evidence[a:b]
        out[o + 1 + (b - a)] = n_evidence + 1
    return out, lengths.astype(np.int64) + 2


def label_evidence_weights(
    labels: IntArray, lengths: IntArray, ab: IntArray, kappa: float, nomark: int
) -> FloatArray:
    """The observer's labels as evidence during EM (design §6), for wrapped histories.

    At a window labelled ``l`` (not ``nomark``), every state whose ab is not ``l``
    (the supplementary states included) has its emission multiplied by ``kappa``;
    unlabelled windows and the supplementary observations get weight 1. ``kappa = 1``
    is the paper's unsupervised EM; ``kappa = 0`` forbids disagreeing with a label.

    Returns
    -------
    array of shape (sum(lengths) + 2 * n_histories, n_states)
    """
    return label_evidence_rows(labels, lengths, ab, kappa, nomark).dense()


def label_evidence_rows(
    labels: IntArray, lengths: IntArray, ab: IntArray, kappa: float, nomark: int
) -> RowWeights:
    """:func:`label_evidence_weights` as a table of its distinct rows (what EM takes).

    Row 0 of the table is all ones (unlabelled windows, the supplementary observations);
    row ``1 + l`` has 1 for the states whose ab is ``l`` and ``kappa`` elsewhere.
    """
    if not 0 <= kappa <= 1:
        raise ConfigError(f"kappa must be in [0, 1]; got {kappa}")
    n_labels = max(int(ab.max(initial=-1)), int(labels.max(initial=-1)), nomark) + 1
    table = np.ones((1 + n_labels, ab.shape[0]))
    table[1:] = np.where(ab[None, :] == np.arange(n_labels)[:, None], 1.0, kappa)
    marked = labels != nomark
    index = np.zeros(labels.shape[0] + 2 * lengths.shape[0], dtype=np.int64)
    steps = np.arange(labels.shape[0]) + 2 * np.repeat(np.arange(lengths.shape[0]), lengths) + 1
    index[steps[marked]] = 1 + labels[marked]
    return RowWeights(table, index)
