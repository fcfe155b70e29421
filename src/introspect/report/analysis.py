"""What the report shows, computed: pure functions of a model, its runs and its evaluation.

Everything here returns numbers, arrays or small frozen values; drawing lives in
:mod:`.figures` and HTML in :mod:`.html`. The pieces:

* the data summary of a set of runs (:func:`summarise_runs`), each run's outcome
  (:func:`run_outcome`) and the runs the report shows in detail (:func:`choose_runs`);
* the map's U-matrix (:func:`u_matrix`);
* the state graph's groups and edges (:func:`state_groups`, :func:`transition_edges`);
* each state's evidence (:func:`state_evidence`);
* a run's path, the explained label of each of its samples and the obstacles its laser
  summaries suggest (:func:`run_path`, :func:`sample_labels`, :func:`obstacle_points`,
  :func:`laser_obstacles`).

Nothing here reads files, prints or imports matplotlib.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..codebook import END, START, SUPPLEMENTARY, StateSpace
from ..errors import InputError
from ..hmm import HMMParams
from ..labels import NOMARK, LabelSet
from ..model import Explanation
from ..trajectories import Trajectories, Trajectory

__all__ = [
    "LASER_DIRECTIONS",
    "NOT_EXPLAINED",
    "SUCCESS",
    "ChosenRun",
    "Edge",
    "RunsSummary",
    "StateEvidence",
    "choose_runs",
    "laser_obstacles",
    "obstacle_points",
    "run_outcome",
    "run_path",
    "sample_labels",
    "state_evidence",
    "state_groups",
    "summarise_runs",
    "transition_edges",
    "u_matrix",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

SUCCESS = "success"
"""The outcome of a run whose truth never reaches an undesired label."""

NOT_EXPLAINED = ""
"""The explained label of a sample before the run's first complete window."""

LASER_DIRECTIONS: dict[str, float] = {
    "laser_front": 0.0,
    "laser_left": math.pi / 4,
    "laser_right": -math.pi / 4,
}
"""Direction (radians in the robot frame, positive to the left) given to each laser summary.

``laser_front`` is the nearest return within ±15° of straight ahead, ``laser_left`` and
``laser_right`` the nearest within 15°–90° to each side (:func:`introspect.scan.summarise_scan`).
The summaries keep no bearing, so the report places each at one direction: 0° and
±45°, near the middle of its sector. A point can therefore be off by up to the
sector's half-width in bearing (15° in front, about 40° at the sides): the obstacle
map is a sketch of what the robot saw, not a reconstruction.
"""


# ------------------------------------------------------------------------------ runs


def run_outcome(run: Trajectory, label_set: LabelSet) -> str | None:
    """The run's outcome: the first undesired truth label it reaches, else ``"success"``.

    Returns None when the run has no truth or the label set declares no undesired
    label (then no outcome can be told).
    """
    if run.truth is None or not label_set.undesired:
        return None
    undesired = np.isin(run.truth, np.array(label_set.undesired))
    if not undesired.any():
        return SUCCESS
    return str(run.truth[int(np.argmax(undesired))])


@dataclass(frozen=True)
class RunsSummary:
    """A set of runs at a glance.

    Attributes
    ----------
    ids : tuple of str
    samples : array of shape (n_runs,) of int
    durations : array of shape (n_runs,)
        Seconds from each run's first to its last sample.
    rate_hz : float
    columns : tuple of str
        The raw columns.
    outcomes : tuple of str, or None
        Per run (:func:`run_outcome`); None without truth or undesired labels.
    coverage : array of shape (n_runs,)
        Share of each run's samples the observer marked.
    observer_shares : dict of str to float
        Share of all samples per observer label (``nomark`` included), label-set order.
    truth_shares : dict of str to float, or None
        Share of all samples per truth label; labels outside the label set come last.
    """

    ids: tuple[str, ...]
    samples: IntArray
    durations: FloatArray
    rate_hz: float
    columns: tuple[str, ...]
    outcomes: tuple[str, ...] | None
    coverage: FloatArray
    observer_shares: dict[str, float]
    truth_shares: dict[str, float] | None

    @property
    def n_runs(self) -> int:
        return len(self.ids)

    @property
    def n_samples(self) -> int:
        return int(self.samples.sum())

    @property
    def label_coverage(self) -> float:
        """Share of all samples the observer marked."""
        total = self.n_samples
        return float(np.dot(self.coverage, self.samples) / total) if total else 0.0

    def outcome_counts(self) -> dict[str, int] | None:
        """Runs per outcome: success first, then the undesired labels that occur."""
        if self.outcomes is None:
            return None
        counts = {SUCCESS: 0}
        for outcome in self.outcomes:
            counts[outcome] = counts.get(outcome, 0) + 1
        return counts


def summarise_runs(trajectories: Trajectories) -> RunsSummary:
    """Durations, outcomes, label coverage and label shares of ``trajectories``.

    Raises
    ------
    InputError
        If there are no runs.
    """
    if len(trajectories) == 0:
        raise InputError("the report needs at least one run in the logs; the set is empty")
    label_set = trajectories.label_set
    labels = np.concatenate([r.labels for r in trajectories])
    observer = {name: float(np.mean(labels == name)) for name in label_set.all}
    truth_shares = None
    if trajectories.has_truth:
        truth = np.concatenate([np.asarray(r.truth) for r in trajectories])
        extra = sorted(set(truth.tolist()) - set(label_set.all))
        truth_shares = {n: float(np.mean(truth == n)) for n in [*label_set.all, *extra]}
    outcomes = [run_outcome(r, label_set) for r in trajectories]
    return RunsSummary(
        ids=trajectories.ids,
        samples=np.array([len(r) for r in trajectories], dtype=np.int64),
        durations=np.array([r.duration for r in trajectories], dtype=np.float64),
        rate_hz=float(trajectories.rate_hz),
        columns=trajectories.columns,
        outcomes=None if any(o is None for o in outcomes) else tuple(str(o) for o in outcomes),
        coverage=np.array(
            [float(np.mean(r.labels != NOMARK)) if len(r) else 0.0 for r in trajectories]
        ),
        observer_shares=observer,
        truth_shares=truth_shares,
    )


@dataclass(frozen=True)
class ChosenRun:
    """A run the report shows in detail, and why it was chosen."""

    id: str
    reason: str


def choose_runs(
    summary: RunsSummary, n: int = 3, ids: Sequence[str] | None = None
) -> list[ChosenRun]:
    """The runs shown in detail: by default a success, a failure and a long run.

    Without ``ids``: the success of median duration, the failure of median duration
    (when outcomes are known and a run failed), the longest run not yet chosen, then
    the shortest and the rest in order until ``n`` runs are chosen. Without outcomes
    the first pick is the run of median duration.

    Parameters
    ----------
    summary : RunsSummary
    n : int
        How many runs to choose by default (fewer if the set is smaller).
    ids : sequence of str, optional
        Run ids to show instead, in this order.

    Raises
    ------
    InputError
        If ``ids`` names a run that is not in the set.
    """
    if ids is not None:
        unknown = [i for i in ids if i not in summary.ids]
        if unknown:
            shown = ", ".join(summary.ids[:10]) + (" ..." if len(summary.ids) > 10 else "")
            raise InputError(
                f"runs {unknown} are not in the logs; the logs hold {summary.n_runs} runs: {shown}"
            )
        return [ChosenRun(i, "chosen") for i in dict.fromkeys(ids)]

    order = list(range(summary.n_runs))
    chosen: list[ChosenRun] = []

    def median_of(candidates: list[int]) -> int:
        ranked = sorted(candidates, key=lambda k: (summary.durations[k], k))
        return ranked[(len(ranked) - 1) // 2]

    def take(k: int, reason: str) -> None:
        if len(chosen) < n and summary.ids[k] not in {c.id for c in chosen}:
            chosen.append(ChosenRun(summary.ids[k], reason))

    outcomes = summary.outcomes
    if outcomes is not None:
        successes = [k for k in order if outcomes[k] == SUCCESS]
        failures = [k for k in order if outcomes[k] != SUCCESS]
        if successes:
            take(median_of(successes), "success of median duration")
        if failures:
            k = median_of(failures)
            take(k, f"failure ({outcomes[k]})")
    elif order:
        take(median_of(order), "median duration")
    rest = [k for k in order if summary.ids[k] not in {c.id for c in chosen}]
    if rest:
        take(max(rest, key=lambda k: (summary.durations[k], -k)), "longest run")
        rest = [k for k in order if summary.ids[k] not in {c.id for c in chosen}]
    if rest:
        take(min(rest, key=lambda k: (summary.durations[k], k)), "shortest run")
    for k in order:
        take(k, "next run")
    return chosen


def sample_labels(
    run: Trajectory, explanation: Explanation, interpreted: bool = True
) -> npt.NDArray[np.str_]:
    """The explained label of each sample of ``run``.

    Window ``i`` is emitted at the time of its last sample (design §3), so sample ``j``
    takes the label of the window ending at it; samples before the first complete
    window get :data:`NOT_EXPLAINED`.

    Returns
    -------
    array of shape (n_samples,) of str
    """
    labels = explanation.interpreted_labels if interpreted else explanation.labels
    out = np.full(len(run), NOT_EXPLAINED, dtype=object)
    if len(explanation):
        at = np.searchsorted(run.t, explanation.times)
        if np.any(at >= len(run)) or not np.allclose(
            run.t[np.minimum(at, len(run) - 1)], explanation.times
        ):
            raise InputError(
                f"run {run.id!r}: the explanation's window times do not match the run's "
                "sample times; explain the same logs the report shows"
            )
        out[at] = labels
    return out.astype(np.str_)


def run_path(run: Trajectory, columns: Sequence[str]) -> FloatArray | None:
    """The run's (x, y) positions, shape (n_samples, 2); None without ``x`` and ``y`` columns."""
    if "x" not in columns or "y" not in columns:
        return None
    return np.stack(
        [run.raw[:, list(columns).index("x")], run.raw[:, list(columns).index("y")]], axis=1
    )


def obstacle_points(
    x: FloatArray,
    y: FloatArray,
    theta: FloatArray,
    ranges: FloatArray,
    bearings: FloatArray,
    max_range: float,
) -> FloatArray:
    """World points at ``ranges`` along ``bearings`` from each pose; returns shape (p, 2).

    Parameters
    ----------
    x, y, theta : arrays of shape (n,)
        Poses: position and heading (radians).
    ranges : array of shape (n, k)
        Range of each of ``k`` laser directions at each pose, metres.
    bearings : array of shape (k,)
        The directions in the robot frame, radians, positive to the left.
    max_range : float
        Ranges at or beyond this (no return, or too far to place) are left out, as are
        non-finite ones.

    Notes
    -----
    Point = (x + r cos(θ + b), y + r sin(θ + b)) for each pose, direction b and range r.
    """
    angle = theta[:, None] + bearings[None, :]
    keep = np.isfinite(ranges) & (ranges < max_range) & (ranges >= 0)
    px = x[:, None] + ranges * np.cos(angle)
    py = y[:, None] + ranges * np.sin(angle)
    return np.stack([px[keep], py[keep]], axis=1)


def laser_obstacles(
    run: Trajectory, columns: Sequence[str], max_range: float = 3.0
) -> FloatArray | None:
    """Approximate obstacle points seen by the laser along a run (see :data:`LASER_DIRECTIONS`).

    Needs the columns ``x``, ``y``, ``theta`` and at least one of ``laser_front``,
    ``laser_left``, ``laser_right``; returns None otherwise. Only ranges below
    ``max_range`` metres are placed: a sector's nearest return far away says little about
    where the obstacle is.

    Returns
    -------
    array of shape (p, 2), or None
    """
    cols = list(columns)
    lasers = [c for c in LASER_DIRECTIONS if c in cols]
    if not lasers or any(c not in cols for c in ("x", "y", "theta")):
        return None
    raw = run.raw
    return obstacle_points(
        raw[:, cols.index("x")],
        raw[:, cols.index("y")],
        raw[:, cols.index("theta")],
        raw[:, [cols.index(c) for c in lasers]],
        np.array([LASER_DIRECTIONS[c] for c in lasers]),
        max_range,
    )


# ------------------------------------------------------------------------------ the map


def u_matrix(weights: FloatArray, dim: int) -> FloatArray:
    """Mean angle, in degrees, from each cell vector to its grid neighbours.

    Parameters
    ----------
    weights : array of shape (dim * dim, n_features)
        Unit-length cell vectors, row-major over the grid (cell ``i * dim + j`` at row
        ``i``, column ``j``).
    dim : int

    Returns
    -------
    array of shape (dim, dim)
        For each cell, the mean of arccos(w_c · w_n) over its (up to 8) neighbours n at
        Chebyshev distance 1, the adjacency of the topographic error and of peak
        selection. High ridges separate clusters. A 1 × 1 map gives 0.
    """
    grid = np.asarray(weights, dtype=np.float64).reshape(dim, dim, -1)
    total = np.zeros((dim, dim))
    count = np.zeros((dim, dim))
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di == 0 and dj == 0:
                continue
            # cells (i, j) with a neighbour (i + di, j + dj) inside the grid
            rows = slice(max(0, -di), dim - max(0, di))
            cols = slice(max(0, -dj), dim - max(0, dj))
            nrows = slice(max(0, di), dim + min(0, di))
            ncols = slice(max(0, dj), dim + min(0, dj))
            dots = np.einsum("ijk,ijk->ij", grid[rows, cols], grid[nrows, ncols])
            total[rows, cols] += np.degrees(np.arccos(np.clip(dots, -1.0, 1.0)))
            count[rows, cols] += 1
    return np.where(count > 0, total / np.maximum(count, 1), 0.0)


# ------------------------------------------------------------------------------ states


def state_groups(space: StateSpace) -> list[tuple[str, list[int]]]:
    """The states grouped by label, in the order the state graph lays them out left to right.

    ``s_start``; the start labels; the other labels in label-set order (undesired and
    end labels excepted); ``nomark``; the undesired labels; the end labels; ``s_end``.
    Labels without a state are left out.
    """
    label_set = space.label_set
    names = [
        *label_set.start,
        *(
            n
            for n in label_set.names
            if n not in label_set.start and n not in label_set.end and n not in label_set.undesired
        ),
        NOMARK,
        *(n for n in label_set.undesired if n not in label_set.start and n not in label_set.end),
        *(n for n in label_set.end if n not in label_set.start),
    ]
    groups: list[tuple[str, list[int]]] = [(START, [space.names.index(START)])]
    for name in names:
        states = space.substates(name)
        if states:
            groups.append((name, states))
    groups.append((END, [space.names.index(END)]))
    return groups


@dataclass(frozen=True)
class Edge:
    """A transition of the state graph.

    Attributes
    ----------
    source, target : int
        State indices.
    probability : float
        δ(source, target).
    share : float
        δ(source, target) / (1 − δ(source, source)): where the state goes when it leaves.
    """

    source: int
    target: int
    probability: float
    share: float


def transition_edges(transmat: FloatArray, threshold: float = 0.2) -> list[Edge]:
    """The transitions drawn on the state graph: those taking ``threshold`` of a state's exits.

    At 5 Hz nearly every state mostly stays where it is, so every δ(i, j), i ≠ j, is small;
    thresholding the exit share δ(i, j) / (1 − δ(i, i)) instead keeps, for each state,
    the places it goes to. Self-transitions are not edges (the graph writes them on the
    node); a state that never leaves has no edges.

    Parameters
    ----------
    transmat : array of shape (n_states, n_states)
    threshold : float
        Smallest exit share drawn, in (0, 1].

    Returns
    -------
    list of Edge
        Sorted by (source, target).
    """
    trans = np.asarray(transmat, dtype=np.float64)
    out = []
    for i in range(trans.shape[0]):
        leave = 1.0 - trans[i, i]
        if leave <= 1e-12:
            continue
        for j in range(trans.shape[1]):
            if i == j or trans[i, j] <= 0:
                continue
            share = trans[i, j] / leave
            if share >= threshold:
                out.append(Edge(i, j, float(trans[i, j]), float(share)))
    return out


@dataclass(frozen=True)
class StateEvidence:
    """One row of the per-state evidence table.

    Attributes
    ----------
    state : int
    name : str
    label : str
        ab of the state (:data:`~.colours.SUPPLEMENTARY` for s_start and s_end).
    interpreted : str
        The label the state stands for (a ``nomark`` substate's interpretation).
    stay : float
        δ(s, s).
    vectors : int
        |V^label|: the sequence vectors of the state's label in the code book.
    top : tuple of (int, float, int)
        The state's most probable evidence items: (item, θ_s(item), |V_item^label|).
    ev : tuple of int
        ev(s): the items of the state's clique.
    """

    state: int
    name: str
    label: str
    interpreted: str
    stay: float
    vectors: int
    top: tuple[tuple[int, float, int], ...]
    ev: tuple[int, ...]


def state_evidence(
    space: StateSpace,
    params: HMMParams,
    interpretation: IntArray,
    top: int = 5,
    min_probability: float = 0.01,
) -> list[StateEvidence]:
    """The evidence table of the real states (supplementary states left out).

    Parameters
    ----------
    space : StateSpace
        Ψ, ab, ev and the code book counts.
    params : HMMParams
        The learned λ; θ rows are over ``[items..., e_start, e_end]``.
    interpretation : array of shape (n_states,) of int
        The label index each state stands for (-1 for the supplementary states).
    top : int
        At most this many items per state, most probable first.
    min_probability : float
        Items below this θ_s(e) are left out (the emission floor gives every item a
        little); the most probable item is always kept.
    """
    labels = space.label_set.all
    m = space.n_evidence
    rows = []
    for s in range(space.n_states):
        if space.ab[s] == SUPPLEMENTARY:
            continue
        li = int(space.ab[s])
        emission = np.asarray(params.emissionprob[s, :m])
        best = np.argsort(-emission, kind="stable")[:top]
        best = best[(emission[best] >= min_probability) | (np.arange(best.size) == 0)]
        rows.append(
            StateEvidence(
                state=s,
                name=space.names[s],
                label=labels[li],
                interpreted=labels[int(interpretation[s])]
                if interpretation[s] >= 0
                else labels[li],
                stay=float(params.transmat[s, s]),
                vectors=int(space.counts[li].sum()),
                top=tuple((int(e), float(emission[e]), int(space.counts[li, e])) for e in best),
                ev=tuple(int(e) for e in space.ev[s]),
            )
        )
    return rows
