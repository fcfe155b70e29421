"""Online monitoring of running robots with a learned behaviour model (paper §7, design §8).

What lives here:

* pure kernels on the model's arrays (no validation): :func:`absorbing_transmat`,
  :func:`expected_steps_to_absorption`, :func:`expected_occupancy`,
  :func:`most_probable_paths`, :func:`recent_means`, :func:`sample_histories`;
* the values :class:`Belief` (one robot, one update), :class:`FleetBeliefs` (many
  robots, one update, as arrays) and :class:`NoveltyReference` (what the recent
  likelihood looked like on the training runs);
* the orchestrators :class:`FleetMonitor` (many robots updated together, the
  ``(R, N)`` filter step) and :class:`Monitor` (one robot, one sample at a time).

One update takes one raw sample per robot. Once ``c`` samples have arrived (the
feature spec's window), the last ``c`` samples make a window; its feature vector comes
from the very aggregations :func:`~introspect.features.window_features` applies
(:data:`~introspect.features.AGGREGATIONS`), is normalised by the model's fitted
z-score and unit scaling, classified to an evidence item by the model's map, and folded
into the belief by :func:`introspect.hmm.filter_step`, the step the batch forward pass
is built from. A run starts, as a wrapped history does, in ``s_start`` having seen
``e_start``; the first window is a filter step from there. The belief after window
``t`` is therefore the batch filtered probability ``P(q_t | e_start, e_1..e_t)`` of
:meth:`~introspect.model.BehaviourModel.explain` and :func:`introspect.hmm.posteriors`.

Nothing here reads files or prints; the CLI (:mod:`introspect._cli_monitor`) does.

References
----------
M. Fox, M. Ghallab, G. Infantes, D. Long. Robot introspection through learned hidden
Markov models. Artificial Intelligence 170(2), 59–113, 2006, §7 (monitoring).
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from .codebook import END, START, wrap_histories
from .errors import ConfigError, InputError
from .features import AGGREGATIONS, window_features
from .hmm import _kernels, filter_start, filter_step
from .model import BehaviourModel
from .trajectories import Trajectories

if TYPE_CHECKING:
    from .hazard import FailureHazard, HazardTracker
    from .levels import FieldLevels

__all__ = [
    "DEFAULT_Z_MAX",
    "ENDED",
    "IMPOSSIBLE_LOG_LIKELIHOOD",
    "MAX_RAW_VALUE",
    "UNDERFLOW_GUARD",
    "Belief",
    "FleetBeliefs",
    "FleetMonitor",
    "Monitor",
    "NoveltyReference",
    "absorbing_transmat",
    "expected_occupancy",
    "expected_steps_to_absorption",
    "hazard_name",
    "model_novelty_reference",
    "most_probable_paths",
    "novelty_reference",
    "recent_means",
    "sample_histories",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

ENDED = END
"""Key of the forecast entry "the run has ended" (the supplementary end state)."""

IMPOSSIBLE_LOG_LIKELIHOOD = float(np.log(_kernels.TINY))
"""Log-likelihood (about -708.4) counted for a window the model finds impossible."""

UNDERFLOW_GUARD = _kernels.UNDERFLOW_GUARD
"""Transition probabilities below this are taken as 0 by the filter, as belief entries are.

Products of two such numbers fall into the subnormal range, where arithmetic is many
times slower (measured: the ``(1000, 50)`` filter step 4.4 times slower on a fitted
model, whose δ holds hundreds of entries below 1e-150). Dropping them changes the
belief by less than 1e-140, far below the 1e-10 agreement with batch filtering. The
filter kernels flush belief entries below the same value themselves.
"""

MAX_RAW_VALUE = 1e150
"""Raw values beyond ± this are refused before they enter a window: squared by the window
features, larger ones overflow a double and would poison the next ``c - 1`` windows."""

DEFAULT_Z_MAX = 5.0
"""The envelope ``|z|`` assumed per field when the novelty reference has none."""

_SUPPLEMENTARY_LABEL = "supplementary"
_N_QUANTILES = 2001


# --------------------------------------------------------------------------- kernels


def absorbing_transmat(transmat: FloatArray, states: Sequence[int] | IntArray) -> FloatArray:
    """A copy of ``transmat`` in which ``states`` are absorbing (their rows are identity rows).

    Parameters
    ----------
    transmat : array of shape (N, N)
    states : sequence of int

    Returns
    -------
    array of shape (N, N)
        Under it, being in one of ``states`` after ``k`` steps means having entered one
        of them within ``k`` steps.
    """
    out = np.array(transmat, dtype=np.float64, copy=True)
    idx = np.asarray(states, dtype=np.int64)
    out[idx] = 0.0
    out[idx, idx] = 1.0
    return out


def _reaches(transmat: FloatArray, target: int) -> BoolArray:
    """States with a path of positive-probability transitions to ``target`` (itself included)."""
    n = transmat.shape[0]
    seen = np.zeros(n, dtype=bool)
    seen[target] = True
    frontier = [target]
    positive = transmat > 0.0
    while frontier:
        j = frontier.pop()
        for i in np.flatnonzero(positive[:, j] & ~seen):
            seen[i] = True
            frontier.append(int(i))
    return seen


def _surely_absorbed(transmat: FloatArray, target: int) -> BoolArray:
    """States from which ``target`` (absorbing) is reached with probability 1.

    A state is surely absorbed unless it can reach a state that cannot reach ``target``.
    """
    can = _reaches(transmat, target)
    doomed = ~can  # these never reach the target
    n = transmat.shape[0]
    risky = doomed.copy()
    frontier = [int(i) for i in np.flatnonzero(doomed)]
    positive = transmat > 0.0
    while frontier:
        j = frontier.pop()
        for i in np.flatnonzero(positive[:, j] & ~risky):
            risky[i] = True
            frontier.append(int(i))
    out: BoolArray = ~risky
    out[target] = True
    assert out.shape == (n,)
    return out


def expected_steps_to_absorption(transmat: FloatArray, target: int) -> FloatArray:
    """Expected number of transitions until the absorbing ``target`` is reached.

    Parameters
    ----------
    transmat : array of shape (N, N)
        ``target`` must be absorbing (``transmat[target, target] == 1``).
    target : int

    Returns
    -------
    array of shape (N,)
        ``τ_i = 1 + Σ_j Q_ij τ_j`` over the transient states (``Q`` = ``transmat``
        without ``target``), i.e. ``τ = (I - Q)^{-1} 1``; 0 at ``target``; ``inf``
        where absorption is not certain.
    """
    n = transmat.shape[0]
    sure = _surely_absorbed(transmat, target)
    out = np.full(n, np.inf)
    out[target] = 0.0
    idx = np.flatnonzero(sure & (np.arange(n) != target))
    if idx.size:
        q = transmat[np.ix_(idx, idx)]
        out[idx] = np.linalg.solve(np.eye(idx.size) - q, np.ones(idx.size))
    return out


def expected_occupancy(transmat: FloatArray, start: int, target: int) -> FloatArray:
    """Expected visits to each state of a run from ``start`` until absorption in ``target``.

    Parameters
    ----------
    transmat : array of shape (N, N)
    start, target : int

    Returns
    -------
    array of shape (N,)
        Row ``start`` of the fundamental matrix ``(I - Q)^{-1}`` over the states from
        which absorption is certain; 0 elsewhere and at ``target``. All zeros if
        absorption from ``start`` is not certain.
    """
    n = transmat.shape[0]
    sure = _surely_absorbed(transmat, target)
    out = np.zeros(n)
    if not sure[start]:
        return out
    idx = np.flatnonzero(sure & (np.arange(n) != target))
    q = transmat[np.ix_(idx, idx)]
    unit = (idx == start).astype(np.float64)
    out[idx] = np.linalg.solve((np.eye(idx.size) - q).T, unit)
    return out


def most_probable_paths(transmat: FloatArray, target: int) -> tuple[FloatArray, IntArray]:
    """The most probable state path from every state to ``target``, transitions only.

    Dijkstra on the reversed graph with edge cost ``-log transmat[i, j]``. Self-loops
    only lower a path's probability, so a best path visits each state once: it is the
    most probable *route* to ``target``, not the most probable timing.

    Parameters
    ----------
    transmat : array of shape (N, N)
    target : int

    Returns
    -------
    log_prob : array of shape (N,)
        Log-probability of the best path from each state (``-inf`` if ``target`` is
        unreachable, 0 at ``target``).
    successor : int array of shape (N,)
        The next state on the best path (``-1`` at ``target`` and where unreachable).
        Ties go to the lower state index.
    """
    n = transmat.shape[0]
    with np.errstate(divide="ignore"):
        cost = -np.log(transmat)
    dist = np.full(n, np.inf)
    successor = np.full(n, -1, dtype=np.int64)
    dist[target] = 0.0
    done = np.zeros(n, dtype=bool)
    heap: list[tuple[float, int]] = [(0.0, target)]
    while heap:
        d, j = heapq.heappop(heap)
        if done[j]:
            continue
        done[j] = True
        for i in range(n):
            if i == j or done[i] or not np.isfinite(cost[i, j]):
                continue
            nd = d + float(cost[i, j])
            if nd < dist[i] or (nd == dist[i] and j < successor[i]):
                dist[i] = nd
                successor[i] = j
                heapq.heappush(heap, (nd, i))
    return -dist, successor


def recent_means(values: FloatArray, offsets: IntArray, window: int) -> FloatArray:
    """Mean of the last ``window`` values at every step of each sequence (fewer at the start).

    Parameters
    ----------
    values : array of shape (T,)
        Sequences back to back.
    offsets : int array of shape (K + 1,)
        Sequence ``k`` is ``values[offsets[k]:offsets[k + 1]]``.
    window : int

    Returns
    -------
    array of shape (T,)
        At step ``i`` of a sequence, the mean of its steps ``max(0, i - window + 1) .. i``.
    """
    out = np.empty(values.shape[0])
    for a, b in itertools.pairwise(offsets):
        seq = values[a:b]
        csum = np.concatenate([[0.0], np.cumsum(seq)])
        i = np.arange(seq.shape[0])
        lo = np.maximum(i - window + 1, 0)
        out[a:b] = (csum[i + 1] - csum[lo]) / (i + 1 - lo)
    return out


def sample_histories(
    startprob: FloatArray,
    transmat: FloatArray,
    emissionprob: FloatArray,
    n_histories: int,
    rng: np.random.Generator,
    *,
    end_state: int,
    max_length: int = 5000,
) -> tuple[IntArray, IntArray]:
    """Draw histories from an HMM until ``end_state`` is entered (or ``max_length`` steps).

    Returns
    -------
    symbols : int array of shape (sum(lengths),)
        The evidence items, histories back to back (the end state's step included).
    lengths : int array of shape (n_histories,)
    """
    _, symbols, lengths = _sample_paths(
        startprob, transmat, emissionprob, n_histories, rng, end_state, max_length
    )
    return symbols, lengths


def _sample_paths(
    startprob: FloatArray,
    transmat: FloatArray,
    emissionprob: FloatArray,
    n_histories: int,
    rng: np.random.Generator,
    end_state: int,
    max_length: int,
) -> tuple[IntArray, IntArray, IntArray]:
    """:func:`sample_histories` with the state of every step: ``(states, symbols, lengths)``."""
    cum_trans = np.cumsum(transmat, axis=1)
    cum_emit = np.cumsum(emissionprob, axis=1)
    symbols: list[int] = []
    states: list[int] = []
    lengths = np.zeros(n_histories, dtype=np.int64)
    n = transmat.shape[0]
    m = emissionprob.shape[1]
    for k in range(n_histories):
        state = min(int(np.searchsorted(np.cumsum(startprob), rng.random(), side="right")), n - 1)
        steps = 0
        while True:
            symbols.append(min(int(np.searchsorted(cum_emit[state], rng.random(), "right")), m - 1))
            states.append(state)
            steps += 1
            if state == end_state or steps >= max_length:
                break
            state = min(int(np.searchsorted(cum_trans[state], rng.random(), "right")), n - 1)
        lengths[k] = steps
    return np.array(states, dtype=np.int64), np.array(symbols, dtype=np.int64), lengths


def _sample_level_codes(
    levels: FieldLevels, states: IntArray, real: BoolArray, rng: np.random.Generator
) -> IntArray:
    """A level per field for each step in a real state (drawn from φ), -1 elsewhere."""
    n_fields = levels.emissionprob.shape[0]
    codes = np.full((states.shape[0], n_fields), -1, dtype=np.int64)
    cum = np.cumsum(levels.emissionprob, axis=2)  # (F, N, L)
    u = rng.random((states.shape[0], n_fields))
    for f in range(n_fields):
        rows = cum[f][states[real]]
        drawn = (rows < u[real, f][:, None]).sum(axis=1)
        codes[real, f] = np.minimum(drawn, levels.n_levels - 1)
    return codes


# --------------------------------------------------------------------------- novelty reference


@dataclass(frozen=True, eq=False)
class NoveltyReference:
    """The distribution of the recent log-likelihood per window on reference runs.

    Parameters
    ----------
    window : int
        Windows averaged in the recent log-likelihood.
    quantiles : array of shape (Q,)
        Its quantiles at probabilities ``linspace(0, 1, Q)`` (non-decreasing).
    n_windows : int
        Windows the quantiles were computed from.
    source : str
        ``"trajectories"`` (real runs, e.g. the training set) or ``"model"``
        (histories drawn from the model itself).
    z_max : array of shape (n_fields,), optional
        The largest ``|z|`` of each feature field over the reference windows (z-scores
        with the model's statistics): the envelope of the windows seen. None for a
        reference drawn from the model, which has no feature vectors; the monitor then
        assumes :data:`DEFAULT_Z_MAX`.
    """

    window: int
    quantiles: FloatArray
    n_windows: int
    source: str
    z_max: FloatArray | None = None

    def __post_init__(self) -> None:
        if self.z_max is not None:
            z = np.array(self.z_max, dtype=np.float64, copy=True)
            if z.ndim != 1 or not np.all(np.isfinite(z)) or np.any(z < 0):
                raise ConfigError("z_max must be a 1-D array of finite, non-negative numbers")
            z.flags.writeable = False
            object.__setattr__(self, "z_max", z)
        q = np.array(self.quantiles, dtype=np.float64, copy=True)
        if q.ndim != 1 or q.shape[0] < 2 or not np.all(np.isfinite(q)):
            raise ConfigError("a novelty reference needs at least two finite quantiles")
        if np.any(np.diff(q) < 0):
            raise ConfigError("novelty reference quantiles must be non-decreasing")
        if int(self.window) < 1:
            raise ConfigError(f"the novelty window must be at least 1; got {self.window}")
        q.flags.writeable = False
        object.__setattr__(self, "quantiles", q)
        object.__setattr__(self, "window", int(self.window))

    @classmethod
    def from_values(
        cls, values: FloatArray, window: int, source: str, z_max: FloatArray | None = None
    ) -> NoveltyReference:
        """Summarise raw recent log-likelihoods by :data:`_N_QUANTILES` quantiles."""
        finite = values[np.isfinite(values)]
        if finite.size == 0:
            raise ConfigError("no finite reference log-likelihood: the reference runs are empty")
        q = np.quantile(finite, np.linspace(0.0, 1.0, _N_QUANTILES))
        return cls(window, np.maximum.accumulate(q), int(finite.size), source, z_max)

    @property
    def probabilities(self) -> FloatArray:
        """The probability of each quantile, shape (Q,)."""
        return np.linspace(0.0, 1.0, self.quantiles.shape[0])

    def cdf(self, x: FloatArray) -> FloatArray:
        """Share of reference windows with a recent log-likelihood at most ``x`` (interpolated)."""
        return np.interp(x, self.quantiles, self.probabilities, left=0.0, right=1.0)

    def threshold(self, quantile: float) -> float:
        """The recent log-likelihood below which a window is in the lowest ``quantile``."""
        return float(np.interp(quantile, self.probabilities, self.quantiles))

    def to_mapping(self) -> dict[str, Any]:
        """JSON-ready form (see :meth:`from_mapping`)."""
        return {
            "window": self.window,
            "quantiles": [float(v) for v in self.quantiles],
            "n_windows": self.n_windows,
            "source": self.source,
            "z_max": None if self.z_max is None else [float(v) for v in self.z_max],
        }

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any]) -> NoveltyReference:
        """Build from :meth:`to_mapping`'s output."""
        try:
            z_max = table.get("z_max")
            return cls(
                int(table["window"]),
                np.asarray(table["quantiles"], dtype=np.float64),
                int(table["n_windows"]),
                str(table["source"]),
                None if z_max is None else np.asarray(z_max, dtype=np.float64),
            )
        except (KeyError, TypeError, ValueError) as err:
            raise ConfigError(
                f"not a novelty reference (expected window, quantiles, n_windows, source): {err}"
            ) from err


def _step_log_likelihoods(
    model: BehaviourModel,
    symbols: IntArray,
    lengths: IntArray,
    weights: FloatArray | None = None,
) -> tuple[FloatArray, IntArray]:
    """log P(e_t | e_<t) of every real window of wrapped histories; returns values, offsets.

    ``weights`` are the field levels' frame factors (:meth:`BehaviourModel.frame_weights`).
    """
    p = model.params_
    frame = np.ascontiguousarray(p.emissionprob.T[symbols])
    if weights is not None:
        frame *= weights
    out: list[FloatArray] = []
    sizes: list[int] = []
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    for a, b in itertools.pairwise(offsets):
        _, _, scaling = _kernels.forward(p.startprob, p.transmat, frame[a:b])
        with np.errstate(divide="ignore"):
            steps = -np.log(scaling[1:-1])  # the real windows: drop e_start and e_end
        steps = np.where(np.isfinite(steps), steps, IMPOSSIBLE_LOG_LIKELIHOOD)
        out.append(steps)
        sizes.append(steps.shape[0])
    values = np.concatenate(out) if out else np.empty(0)
    return values, np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)


def novelty_reference(
    model: BehaviourModel, trajectories: Trajectories, window: int = 25
) -> NoveltyReference:
    """The recent log-likelihood's distribution on ``trajectories`` (e.g. the training runs).

    Parameters
    ----------
    model : BehaviourModel
        Fitted.
    trajectories : Trajectories
        Runs with the model's raw columns.
    window : int
        Windows averaged, as the monitor's ``novelty_window``.

    Returns
    -------
    NoveltyReference
    """
    ladders = model.ladders(trajectories)
    if ladders.lengths.shape[0] == 0:
        raise InputError("no reference run is as long as the model's window")
    evidence = model.evidence_items(ladders)
    symbols, lengths = wrap_histories(evidence, ladders.lengths, model.map_.n_evidence)
    weights = model.frame_weights(ladders, symbols)
    values, offsets = _step_log_likelihoods(model, symbols, lengths, weights)
    spec = model.features_.spec_
    index = [trajectories.column(c) for c in spec.raw_columns]
    features = np.concatenate([window_features(run.raw, index, spec) for run in trajectories])
    z = (features - model.features_.mean_) / model.features_.scale_
    return NoveltyReference.from_values(
        recent_means(values, offsets, window), window, "trajectories", np.abs(z).max(axis=0)
    )


def model_novelty_reference(
    model: BehaviourModel, window: int = 25, n_histories: int = 200, seed: int = 0
) -> NoveltyReference:
    """The recent log-likelihood's distribution on histories drawn from the model itself.

    The fallback when no reference runs are at hand: it measures how surprising a
    window is *to the model*; real runs fit the model less well than its own samples, so
    prefer :func:`novelty_reference` on the training runs.
    """
    p = model.params_
    rng = np.random.default_rng(seed)
    n = p.n_states
    states, symbols, lengths = _sample_paths(
        p.startprob, p.transmat, p.emissionprob, n_histories, rng, n - 1, 5000
    )
    keep = lengths >= 3  # e_start, at least one window, e_end
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    rows = np.concatenate(
        [np.arange(offsets[k], offsets[k + 1]) for k in np.flatnonzero(keep)]
        or [np.empty(0, dtype=np.int64)]
    )
    if rows.size == 0:
        raise ConfigError("the model's sampled histories hold no window; pass reference runs")
    kept_symbols = symbols[rows]
    weights = None
    levels = model.levels_
    if levels is not None:
        real = (states[rows] > 0) & (states[rows] < n - 1)
        codes = _sample_level_codes(levels, states[rows], real, rng)
        weights = levels.frame_weights(p.emissionprob.T, kept_symbols, codes)
    values, voffsets = _step_log_likelihoods(model, kept_symbols, lengths[keep], weights)
    return NoveltyReference.from_values(recent_means(values, voffsets, window), window, "model")


# --------------------------------------------------------------------------- values


def hazard_name(hazard: FailureHazard) -> str:
    """A fitted hazard's name in a belief: the failure labels it watches, joined by ``+``."""
    return "+".join(hazard.failure_labels_)


def _hazards(
    hazard: FailureHazard | Sequence[FailureHazard] | None,
) -> tuple[tuple[FailureHazard, ...], tuple[str, ...]]:
    """The monitor's hazards and their names; two may not watch the same failure labels."""
    if hazard is None:
        hazards: tuple[FailureHazard, ...] = ()
    elif isinstance(hazard, Sequence):
        hazards = tuple(hazard)
    else:
        hazards = (hazard,)
    from .hazard import FailureHazard

    for h in hazards:
        if not isinstance(h, FailureHazard):
            raise ConfigError(f"hazard must be a FailureHazard or a list of them; got {h!r}")
        h._check_fitted()
    names = tuple(hazard_name(h) for h in hazards)
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ConfigError(
            f"two hazards watch the same failure labels ({', '.join(twice)}); a monitor's "
            "hazards must watch different ones"
        )
    return hazards, names


def _frozen(a: npt.NDArray[Any]) -> npt.NDArray[Any]:
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class Belief:
    """What the monitor believes about one robot after one sample.

    Attributes
    ----------
    t : float
        Time of the sample (the last sample of the window).
    warming_up : bool
        Fewer than ``c`` samples so far: no window yet. The belief is then the start of
        a wrapped history (``s_start`` with probability 1) and the forecasts are a whole
        run's; ``window`` and ``evidence`` are -1 and the novelty is 0.
    window : int
        Index of the current window in the run (0 = the first), -1 while warming up.
    evidence : int
        The window's evidence item, -1 while warming up.
    state : str
        The most probable state.
    label, interpreted_label : str
        Its ab, and the label it stands for (``"supplementary"`` for ``s_start``).
    probability : float
        Its filtered probability ``P(q_t | e_start, e_1..e_t)``.
    state_names : tuple of str
        All states, supplementary ones included.
    probabilities : array of shape (N,)
        The filtered distribution over ``state_names`` (the supplementary states have
        probability 0 after a real window).
    forecast : dict of str to float
        Distribution of the label (ab) ``horizon`` windows ahead, over the label set and
        :data:`ENDED` (the run has ended).
    forecast_interpreted : dict of str to float
        The same over interpreted labels.
    undesired_probability : float
        Probability of being in an undesired state at some window among the current one
        and the next ``horizon`` (undesired states made absorbing).
    path, path_labels : tuple of str
        The most probable route from ``state`` to ``s_end`` (transitions only), as state
        names and their ab; both start with ``state`` and end with ``s_end``.
    path_probability : float
        Product of the route's transition probabilities.
    expected_windows_left : float
        Expected number of windows still to come after this one before the run ends
        (the chain is absorbed in ``s_end``, by success or failure); ``inf`` if the
        model does not surely end from the belief.
    expected_seconds_left : float
        The same in seconds, at the monitor's ``rate_hz``.
    log_likelihood_step : float
        ``log P(e_t | e_start, e_1..e_{t-1})`` (:data:`IMPOSSIBLE_LOG_LIKELIHOOD` for an
        impossible window).
    log_likelihood : float
        The sum of the steps so far (the log-likelihood of the history so far).
    recent_log_likelihood : float
        Mean step log-likelihood over the last ``novelty_window`` windows.
    novelty : float
        Share of reference windows with a higher recent log-likelihood: near 0 for
        ordinary behaviour, 1 for behaviour less likely than anything in the reference.
    alarm : bool
        Novelty alarm: the recent log-likelihood is below the ``alarm_quantile``
        quantile of the reference.
    failure_warning : bool
        ``undesired_probability`` at or above the monitor's ``failure_threshold``.
    impossible : bool
        The window had zero probability given the past; the belief was reset to the
        model's expected occupancy of the real states, conditioned on the window.
    unseen : bool
        The window lies outside the envelope of the reference windows: some field's
        ``|z|`` exceeds ``unseen_factor`` times the largest seen. The belief is updated
        as usual (the window still has a nearest evidence item), but for the novelty
        score the window counts :data:`IMPOSSIBLE_LOG_LIKELIHOOD`: a map classifies
        unit vectors, so without this a window of absurd magnitude could look ordinary.
    hazard : float or None
        The failure hazard's probability of a failure within its horizon (seconds), if
        the monitor has a :class:`~introspect.hazard.FailureHazard`; 0 while warming up.
        With several hazards, the largest of ``hazards``. None without a hazard.
    hazards : dict of str to float, or None
        Each hazard's probability, by its name (:func:`hazard_name`: the failure labels
        it watches, e.g. ``{"collision": 0.1, "stuck": 0.7}``). None without a hazard.
    """

    t: float
    warming_up: bool
    window: int
    evidence: int
    state: str
    label: str
    interpreted_label: str
    probability: float
    state_names: tuple[str, ...]
    probabilities: FloatArray
    forecast: dict[str, float]
    forecast_interpreted: dict[str, float]
    undesired_probability: float
    path: tuple[str, ...]
    path_labels: tuple[str, ...]
    path_probability: float
    expected_windows_left: float
    expected_seconds_left: float
    log_likelihood_step: float
    log_likelihood: float
    recent_log_likelihood: float
    novelty: float
    alarm: bool
    failure_warning: bool
    impossible: bool
    unseen: bool
    hazard: float | None = None
    hazards: dict[str, float] | None = None

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (``inf`` becomes ``None``)."""

        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {
            "t": float(self.t),
            "warming_up": self.warming_up,
            "window": self.window,
            "evidence": self.evidence,
            "state": self.state,
            "label": self.label,
            "interpreted_label": self.interpreted_label,
            "probability": float(self.probability),
            "states": {
                n: float(p) for n, p in zip(self.state_names, self.probabilities, strict=True)
            },
            "forecast": self.forecast,
            "forecast_interpreted": self.forecast_interpreted,
            "undesired_probability": float(self.undesired_probability),
            "path": list(self.path),
            "path_labels": list(self.path_labels),
            "path_probability": float(self.path_probability),
            "expected_windows_left": num(self.expected_windows_left),
            "expected_seconds_left": num(self.expected_seconds_left),
            "log_likelihood_step": float(self.log_likelihood_step),
            "log_likelihood": float(self.log_likelihood),
            "recent_log_likelihood": float(self.recent_log_likelihood),
            "novelty": float(self.novelty),
            "alarm": self.alarm,
            "failure_warning": self.failure_warning,
            "impossible": self.impossible,
            "unseen": self.unseen,
            "hazard": None if self.hazard is None else float(self.hazard),
            "hazards": None if self.hazards is None else dict(self.hazards),
        }


@dataclass(frozen=True, eq=False)
class FleetBeliefs:
    """One update of many robots, as arrays (row ``i`` is robot ``robots[i]``).

    Attributes
    ----------
    robots : int array of shape (R,)
    t : array of shape (R,)
    warming_up, alarm, failure_warning, impossible, unseen : bool arrays of shape (R,)
    window, evidence, state : int arrays of shape (R,)
        ``window`` and ``evidence`` are -1 while warming up; ``state`` indexes the
        monitor's ``state_names``.
    probability : array of shape (R,)
        Filtered probability of ``state``.
    probabilities : array of shape (R, N)
    forecast, forecast_interpreted : arrays of shape (R, L + 1)
        Over the monitor's ``forecast_keys`` (the label set, then :data:`ENDED`).
    undesired_probability, expected_windows_left : arrays of shape (R,)
    log_likelihood_step, log_likelihood, recent_log_likelihood, novelty : arrays of shape (R,)
    hazard : array of shape (R,), or None
        The failure hazard, if the monitor has one; with several, the largest.
    hazards : array of shape (R, H), or None
        Each of the monitor's ``H`` hazards, in the order of its ``hazard_names``.

    See :class:`Belief` for the meaning of each quantity.
    """

    robots: IntArray
    t: FloatArray
    warming_up: BoolArray
    window: IntArray
    evidence: IntArray
    state: IntArray
    probability: FloatArray
    probabilities: FloatArray
    forecast: FloatArray
    forecast_interpreted: FloatArray
    undesired_probability: FloatArray
    expected_windows_left: FloatArray
    log_likelihood_step: FloatArray
    log_likelihood: FloatArray
    recent_log_likelihood: FloatArray
    novelty: FloatArray
    alarm: BoolArray
    failure_warning: BoolArray
    impossible: BoolArray
    unseen: BoolArray
    hazard: FloatArray | None = None
    hazards: FloatArray | None = None

    def __len__(self) -> int:
        return int(self.robots.shape[0])


# --------------------------------------------------------------------------- orchestrators


def _check_monitor_settings(
    n_robots: int,
    horizon: int,
    novelty_window: int,
    alarm_quantile: float,
    failure_threshold: float,
    unseen_factor: float,
    rate_hz: float,
) -> None:
    """ConfigError for the first of :class:`FleetMonitor`'s settings out of range."""
    if not unseen_factor > 0:
        raise ConfigError(f"unseen_factor must be positive; got {unseen_factor}")
    if int(n_robots) < 1:
        raise ConfigError(f"n_robots must be at least 1; got {n_robots}")
    if int(horizon) < 1:
        raise ConfigError(f"horizon must be at least 1 window; got {horizon}")
    if int(novelty_window) < 1:
        raise ConfigError(f"novelty_window must be at least 1 window; got {novelty_window}")
    if not 0.0 < alarm_quantile < 1.0:
        raise ConfigError(f"alarm_quantile must be in (0, 1); got {alarm_quantile}")
    if not 0.0 <= failure_threshold <= 1.0:
        raise ConfigError(f"failure_threshold must be in [0, 1]; got {failure_threshold}")
    if not rate_hz > 0:
        raise ConfigError(f"rate_hz must be positive; got {rate_hz}")


def _trackers(
    model: BehaviourModel, hazards: Sequence[FailureHazard], n_robots: int, columns: Sequence[str]
) -> list[HazardTracker]:
    """One tracker per hazard; a hazard whose state an earlier one keeps follows it.

    Trackers update in list order, so each lead updates before its followers.
    """
    trackers: list[HazardTracker] = []
    for hazard in hazards:
        tracker = hazard.tracker(model, n_robots, columns)
        lead = next((t for t in trackers if t.lead is None and tracker.shares_state_with(t)), None)
        if lead is not None:
            tracker.follow(lead)
        trackers.append(tracker)
    return trackers


class FleetMonitor:
    """Monitor ``n_robots`` runs at once with one fitted behaviour model.

    Parameters
    ----------
    model : BehaviourModel
        Fitted (or loaded with :func:`~introspect.modelfile.load_model`).
    n_robots : int
    horizon : int
        ``k``: windows ahead of the label forecast and of the undesired-state
        probability (default 10 = 2 s at 5 Hz).
    undesired : sequence of str, optional
        Labels whose substates count as undesired; default the label set's
        ``undesired`` labels. States are chosen by their ab.
    novelty_window : int
        Windows averaged in the recent log-likelihood (default 25 = 5 s at 5 Hz).
    reference : Trajectories or NoveltyReference, optional
        Where the novelty reference comes from: runs (computed here; runs held out
        from training calibrate the alarm best, since the training runs' likelihood is
        in-sample), a stored :class:`NoveltyReference`, or, if None, 200 histories
        drawn from the model (see :func:`model_novelty_reference`).
    alarm_quantile : float
        The novelty alarm fires below this quantile of the reference (default 0.001).
    failure_threshold : float
        ``failure_warning`` fires when ``undesired_probability`` reaches this.
    unseen_factor : float
        A window is unseen when some field's ``|z|`` exceeds this many times the largest
        in the reference (:attr:`NoveltyReference.z_max`, else :data:`DEFAULT_Z_MAX`).
    rate_hz : float
        Sampling rate, only to express ``expected_windows_left`` in seconds.
    hazard : FailureHazard or sequence of FailureHazard, optional
        A failure hazard fitted on ``model`` (:mod:`introspect.hazard`); each update then
        reports its probability of a failure within its horizon (``hazard``). Several
        hazards watch different failure labels, each with its own horizon (e.g. one for
        ``collision``, one for ``stuck``; docs/monitoring.md compares this with one
        hazard for both): each update reports each (``hazards``, by
        :func:`hazard_name`) and the largest (``hazard``).

    Attributes
    ----------
    columns : tuple of str
        The raw columns a sample must give, in the order of an array sample: the model's
        feature spec's ``raw_columns``, then those only the hazards read.
    hazards : tuple of FailureHazard
        The hazards given (empty without one).
    hazard_names : tuple of str
        Their names (:func:`hazard_name`), in that order.
    state_names : tuple of str
    forecast_keys : tuple of str
        The label set's labels, then :data:`ENDED`.
    undesired_states : int array
    reference : NoveltyReference
    window : int
        ``c``: samples per window.

    Notes
    -----
    The filter works over all ``N`` states of the model, the supplementary ones
    included, with ``frame = emissionprob[:, e]`` (:func:`introspect.hmm.filter_step`),
    so it is the batch filter step for step, except that transition probabilities and
    belief entries below :data:`UNDERFLOW_GUARD` count as 0 (a speed guard that moves
    the belief by less than 1e-140). A window whose predictive probability is
    zero (possible only where the model has structural zeros) resets the belief to the
    model's expected occupancy of the real states (:func:`expected_occupancy` from
    ``s_start``, normalised) conditioned on the window; the step counts
    :data:`IMPOSSIBLE_LOG_LIKELIHOOD`, which drives the novelty alarm.
    """

    def __init__(
        self,
        model: BehaviourModel,
        n_robots: int,
        *,
        horizon: int = 10,
        undesired: Sequence[str] | None = None,
        novelty_window: int = 25,
        reference: Trajectories | NoveltyReference | None = None,
        alarm_quantile: float = 0.001,
        failure_threshold: float = 0.5,
        unseen_factor: float = 2.0,
        rate_hz: float = 5.0,
        hazard: FailureHazard | Sequence[FailureHazard] | None = None,
    ) -> None:
        model._check_fitted()
        _check_monitor_settings(
            n_robots, horizon, novelty_window, alarm_quantile, failure_threshold,
            unseen_factor, rate_hz,
        )  # fmt: skip
        self.model = model
        self.n_robots = int(n_robots)
        self.horizon = int(horizon)
        self.novelty_window = int(novelty_window)
        self.alarm_quantile = float(alarm_quantile)
        self.failure_threshold = float(failure_threshold)
        self.rate_hz = float(rate_hz)
        self.unseen_factor = float(unseen_factor)
        self.hazard = hazard
        self.hazards, self.hazard_names = _hazards(hazard)
        a = self._set_up_filter(model)
        self._set_up_columns(model, self.hazards)
        self._set_up_forecasts(model, a)
        self._set_up_undesired(model, a, undesired)
        self._set_up_paths(a)
        self._set_up_novelty(model, reference)
        self._trackers = _trackers(model, self.hazards, self.n_robots, self.columns)
        self._set_up_buffers()

    def _set_up_filter(self, model: BehaviourModel) -> FloatArray:
        """δ (guarded), the frames, the level factors and the start belief; returns δ."""
        params = model.params_
        names = model.state_space_.names
        if names[0] != START or names[-1] != END:
            raise ConfigError(
                f"the model's states must run from {START} to {END}; got {names[0]}..{names[-1]}"
            )
        a = np.ascontiguousarray(params.transmat)
        if np.any(a[:, 0] != 0.0) or a[-1, -1] != 1.0:
            raise ConfigError(
                "the monitor needs the wrapped-history structure (design §5): nothing may "
                f"enter {START} and {END} must be absorbing"
            )
        self._transmat = np.ascontiguousarray(np.where(a < UNDERFLOW_GUARD, 0.0, a))
        m = model.map_.n_evidence
        self._frames = np.ascontiguousarray(params.emissionprob.T)  # (M + 2, N)
        self._levels = model.levels_
        self._level_factors = (
            None if self._levels is None else self._levels.item_factors(self._frames)
        )
        self._e_start, self._e_end = m, m + 1
        start_belief, start_ll = filter_start(params.startprob, self._frames[self._e_start])
        if not np.isfinite(start_ll):
            raise ConfigError(f"the model's start state cannot emit e_start; is {START} first?")
        self._start_belief = start_belief
        self._start_ll = float(start_ll)
        self.state_names = names
        return a

    def _set_up_columns(self, model: BehaviourModel, hazards: Sequence[FailureHazard]) -> None:
        """The raw columns a sample gives: the model's, then those only the hazards read."""
        self._spec = model.features_.spec_
        self.window = self._spec.window
        model_columns = self._spec.raw_columns
        self._n_model_columns = len(model_columns)
        extra = [c for h in hazards for c in h.spec_.raw_columns]
        self.columns = tuple(dict.fromkeys((*model_columns, *extra)))
        self._col = {name: i for i, name in enumerate(self.columns)}

    def _set_up_forecasts(self, model: BehaviourModel, a: FloatArray) -> None:
        """State names per label and δ^k grouped by label (ab and interpreted)."""
        space = model.state_space_
        all_labels = model.label_set_.all
        n = a.shape[0]
        self._label_names = tuple(
            all_labels[x] if x >= 0 else _SUPPLEMENTARY_LABEL for x in space.ab
        )
        self._interp_names = tuple(
            all_labels[x] if x >= 0 else _SUPPLEMENTARY_LABEL for x in model.interpretation_
        )
        self.forecast_keys = (*all_labels, ENDED)
        g = len(self.forecast_keys)

        def grouping(ab: IntArray) -> FloatArray:
            onehot = np.zeros((n, g))
            for s in range(1, n - 1):
                onehot[s, ab[s]] = 1.0
            onehot[n - 1, g - 1] = 1.0  # s_end: the run has ended (nothing enters s_start)
            return onehot

        power = np.linalg.matrix_power(a, self.horizon)
        self._forecast = np.ascontiguousarray(power @ grouping(space.ab))
        self._forecast_interp = np.ascontiguousarray(
            power @ grouping(np.asarray(model.interpretation_))
        )

    def _set_up_undesired(
        self, model: BehaviourModel, a: FloatArray, undesired: Sequence[str] | None
    ) -> None:
        """The undesired states and each state's P(entering one within k windows)."""
        label_set = model.label_set_
        n = a.shape[0]
        wanted = label_set.undesired if undesired is None else tuple(undesired)
        unknown = [u for u in wanted if u not in label_set.all]
        if unknown:
            raise ConfigError(
                f"undesired labels {unknown} are not in the model's label set {list(label_set.all)}"
            )
        codes = {label_set.index(u) for u in wanted}
        self.undesired = wanted
        self.undesired_states = np.array(
            [s for s in range(1, n - 1) if int(model.state_space_.ab[s]) in codes],
            dtype=np.int64,
        )
        absorbing = absorbing_transmat(a, self.undesired_states)
        hit = np.zeros(n)
        hit[self.undesired_states] = 1.0
        self._undesired = np.linalg.matrix_power(absorbing, self.horizon) @ hit  # (N,)

    def _set_up_paths(self, a: FloatArray) -> None:
        """Expected windows to the end, the reset prior and each state's likeliest route."""
        n = a.shape[0]
        tau = expected_steps_to_absorption(a, n - 1)
        self._tau_infinite = ~np.isfinite(tau)
        self._tau = np.where(self._tau_infinite, 0.0, tau)

        occupancy = expected_occupancy(a, 0, n - 1)
        occupancy[[0, n - 1]] = 0.0
        if occupancy.sum() <= 0.0:
            occupancy[1 : n - 1] = 1.0
        self._reset_prior = occupancy / occupancy.sum()

        log_path, successor = most_probable_paths(a, n - 1)
        self._paths: list[tuple[tuple[str, ...], tuple[str, ...], float]] = []
        for s in range(n):
            route = [s]
            while successor[route[-1]] >= 0:
                route.append(int(successor[route[-1]]))
            if route[-1] != n - 1:
                route = [s]
            self._paths.append(
                (
                    tuple(self.state_names[i] for i in route),
                    tuple(self._label_names[i] for i in route),
                    float(np.exp(log_path[s])),
                )
            )

    def _set_up_novelty(
        self, model: BehaviourModel, reference: Trajectories | NoveltyReference | None
    ) -> None:
        """The novelty reference, the alarm threshold and the unseen-window limits."""
        if isinstance(reference, NoveltyReference):
            if reference.window != self.novelty_window:
                raise ConfigError(
                    f"the novelty reference averages {reference.window} windows but "
                    f"novelty_window is {self.novelty_window}; make them equal"
                )
            self.reference = reference
        elif isinstance(reference, Trajectories):
            self.reference = novelty_reference(model, reference, self.novelty_window)
        elif reference is None:
            self.reference = model_novelty_reference(model, self.novelty_window)
        else:
            raise ConfigError(
                "reference must be Trajectories, a NoveltyReference or None; got "
                f"{type(reference).__name__}"
            )
        self.alarm_threshold = self.reference.threshold(self.alarm_quantile)
        self._ref_q = self.reference.quantiles
        self._ref_p = self.reference.probabilities
        n_fields = len(self._spec.fields)
        z_max = self.reference.z_max
        if z_max is None:
            z_max = np.full(n_fields, DEFAULT_Z_MAX)
        elif z_max.shape != (n_fields,):
            raise ConfigError(
                f"the novelty reference's z_max has {z_max.shape[0]} fields; the model's "
                f"feature spec has {n_fields}"
            )
        self._z_limit = self.unseen_factor * np.maximum(z_max, 1e-12)

    def _set_up_buffers(self) -> None:
        """Every robot's window buffer, belief and novelty ring, at the start of a run."""
        n = self._transmat.shape[0]
        self._no_rows = np.empty((0, n))
        self._no_fields = np.empty((0, len(self._spec.fields)))
        self._no_steps = np.empty(0)

        r, c, k = self.n_robots, self.window, self._n_model_columns
        self._buffer = np.zeros((k, r, c))  # per column, so each (R, c) block is contiguous
        self._count = np.zeros(r, dtype=np.int64)
        self._last_t = np.full(r, -np.inf)
        self._beliefs = np.tile(self._start_belief, (r, 1))
        self._log_likelihood = np.full(r, self._start_ll)
        self._ring = np.zeros((r, self.novelty_window))
        self._windows = np.zeros(r, dtype=np.int64)
        self._all = np.arange(r, dtype=np.int64)

    # ------------------------------------------------------------------ state

    def reset(self, robots: Sequence[int] | IntArray | None = None) -> None:
        """Start new runs for ``robots`` (default all): empty windows, belief in ``s_start``."""
        idx = self._robots(robots)
        self._count[idx] = 0
        self._last_t[idx] = -np.inf
        self._beliefs[idx] = self._start_belief
        self._log_likelihood[idx] = self._start_ll
        self._ring[idx] = 0.0
        self._windows[idx] = 0
        for tracker in self._trackers:
            tracker.reset(idx)

    def finish(self, robots: Sequence[int] | IntArray | None = None) -> FloatArray:
        """End the runs of ``robots``: fold in ``e_end``; return their log-likelihoods; reset.

        Returns
        -------
        array of shape (len(robots),)
            ``log P(e_start, e_1..e_T, e_end)``, the wrapped history's log-likelihood
            (as :meth:`BehaviourModel.explain` reports it), impossible windows counted as
            :data:`IMPOSSIBLE_LOG_LIKELIHOOD`; ``-inf`` for a run with no window.
        """
        idx = self._robots(robots)
        frames = np.tile(self._frames[self._e_end], (idx.shape[0], 1))
        _, log_norm = filter_step(self._beliefs[idx], self._transmat, frames)
        out = np.where(self._windows[idx] > 0, self._log_likelihood[idx] + log_norm, -np.inf)
        self.reset(idx)
        return np.asarray(out, dtype=np.float64)

    def _robots(self, robots: Sequence[int] | IntArray | None) -> IntArray:
        if robots is None:
            return self._all
        idx = np.asarray(robots, dtype=np.int64).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= self.n_robots):
            raise InputError(f"robot indices must be in [0, {self.n_robots}); got {idx.tolist()}")
        if np.unique(idx).size != idx.size:
            raise InputError("each robot may appear once per update")
        return idx

    # ------------------------------------------------------------------ input

    def _samples(self, samples: Any, n: int) -> FloatArray:
        k = len(self.columns)
        if isinstance(samples, Mapping):
            missing = [c for c in self.columns if c not in samples]
            if missing:
                raise InputError(
                    f"samples lack raw columns {missing}; the monitor reads {list(self.columns)}"
                )
            try:
                cols = [np.asarray(samples[c], dtype=np.float64).reshape(-1) for c in self.columns]
            except (TypeError, ValueError, OverflowError) as err:
                raise InputError(f"raw values must be numbers: {err}") from err
            lens = {col.shape[0] for col in cols}
            if lens != {n}:
                raise InputError(f"each column must give {n} values (one per robot); got {lens}")
            x = np.column_stack(cols)
        else:
            try:
                x = np.asarray(samples, dtype=np.float64)
            except (TypeError, ValueError, OverflowError) as err:
                raise InputError(f"raw values must be numbers: {err}") from err
            if x.shape != (n, k):
                raise InputError(
                    f"samples must have shape (n_robots, n_columns) = ({n}, {k}), columns "
                    f"{list(self.columns)}; got {x.shape}"
                )
        with np.errstate(invalid="ignore"):
            bad = ~(np.abs(x) <= MAX_RAW_VALUE)  # also NaN and inf
        if bad.any():
            i, j = (int(v) for v in np.argwhere(bad)[0])
            raise InputError(
                f"raw column {self.columns[j]!r} of robot row {i} is {float(x[i, j])!r}; raw "
                f"values must be finite numbers within ±{MAX_RAW_VALUE:g}"
            )
        return x

    # ------------------------------------------------------------------ update

    def update(
        self,
        samples: Any,
        t: float | npt.ArrayLike,
        robots: Sequence[int] | IntArray | None = None,
    ) -> FleetBeliefs:
        """Fold one raw sample per robot into the beliefs.

        Parameters
        ----------
        samples : array-like of shape (R, len(columns)), or mapping of column to (R,)
            One sample per updated robot; an array holds :attr:`columns` in order, a
            mapping may hold more columns (ignored).
        t : float or array-like of shape (R,)
            Sample times; strictly increasing per robot.
        robots : sequence of int, optional
            The robots updated (default all, in order).

        Returns
        -------
        FleetBeliefs
            For the updated robots, in the order given.

        Raises
        ------
        InputError
            A sample with missing, non-numeric or non-finite values, a wrong shape, or a
            time not after the robot's previous one. Nothing is changed then.
        """
        idx = self._robots(robots)
        n = idx.shape[0]
        x = self._samples(samples, n)
        try:
            times = np.asarray(t, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError, OverflowError) as err:
            raise InputError(f"t must be a number or one number per robot: {err}") from err
        if times.shape[0] == 1 and n != 1:
            times = np.full(n, times[0])
        if times.shape != (n,):
            raise InputError(
                f"t must be one number or {n} numbers (one per robot); got {times.shape}"
            )
        if not np.all(np.isfinite(times)):
            raise InputError("sample times must be finite numbers")
        late = times <= self._last_t[idx]
        if late.any():
            i = int(np.flatnonzero(late)[0])
            who = f"robot {int(idx[i])}: " if self.n_robots > 1 else ""
            raise InputError(
                f"{who}t = {float(times[i])!r} is not after its previous sample "
                f"(t = {float(self._last_t[idx[i]])!r}); times must increase within a run"
            )

        # shift the window buffers and append the new samples
        buf = self._buffer
        xm = x[:, : self._n_model_columns]
        if n == self.n_robots and np.array_equal(idx, self._all):
            buf[:, :, :-1] = buf[:, :, 1:]
            buf[:, :, -1] = xm.T
        else:
            buf[:, idx, :-1] = buf[:, idx, 1:]
            buf[:, idx, -1] = xm.T
        self._count[idx] += 1
        self._last_t[idx] = times

        ready_mask = self._count[idx] >= self.window
        ready = idx[ready_mask]
        impossible = np.zeros(n, dtype=bool)
        unseen = np.zeros(n, dtype=bool)
        evidence = np.full(n, -1, dtype=np.int64)
        step_ll = np.zeros(n)
        new: FloatArray = self._no_rows
        z: FloatArray = self._no_fields
        log_norm: FloatArray = self._no_steps
        if ready.size:
            e, out, z = self._evidence(buf if ready.size == self.n_robots else buf[:, ready])
            frames = self._frames[e]
            if self._levels is not None:
                frames = frames * self._levels.frame_weights(
                    self._frames, e, self._levels.codes(z), self._level_factors
                )
            new, log_norm = filter_step(self._beliefs[ready], self._transmat, frames)
            bad = ~np.isfinite(log_norm)
            if bad.any():
                new[bad], log_norm[bad] = self._reset_rows(frames[bad])
            self._beliefs[ready] = new
            self._log_likelihood[ready] += log_norm
            slot = self._windows[ready] % self.novelty_window
            self._ring[ready, slot] = np.where(out, IMPOSSIBLE_LOG_LIKELIHOOD, log_norm)
            self._windows[ready] += 1
            evidence[ready_mask] = e
            impossible[ready_mask] = bad
            unseen[ready_mask] = out
            step_ll[ready_mask] = log_norm
        hazards = None
        if self._trackers:
            hazards = np.column_stack(
                [h.update(idx, times, x, ready_mask, new, z, log_norm) for h in self._trackers]
            )
        return self._report(idx, times, evidence, step_ll, impossible, unseen, hazards)

    def _evidence(self, windows: FloatArray) -> tuple[IntArray, BoolArray, FloatArray]:
        """Evidence items of raw windows (k, R, c), whether each is unseen, and the z-scores.

        The spec's aggregations, then the model's normalisation and map.

        Each field is ``AGGREGATIONS[agg]`` applied to ``(R, c)`` blocks, the very
        function :func:`~introspect.features.window_features` applies to a run's sliding
        windows (calling ``window_features`` on a stacked buffer would compute ``c``
        times as many windows).
        """
        fields = self._spec.fields
        features = np.empty((windows.shape[1], len(fields)))
        for j, f in enumerate(fields):
            func = AGGREGATIONS[f.agg][1]
            a = windows[self._col[f.columns[0]]]
            b = windows[self._col[f.columns[1]]] if len(f.columns) > 1 else None
            features[:, j] = func(a, b)
        extractor = self.model.features_
        vectors = extractor.normalise(features)
        z = (features - extractor.mean_) / extractor.scale_
        unseen = np.asarray((np.abs(z) > self._z_limit).any(axis=1), dtype=np.bool_)
        return np.asarray(self.model.map_.classify(vectors), dtype=np.int64), unseen, z

    def _reset_rows(self, frames: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Beliefs after impossible windows: the reset prior conditioned on each frame."""
        rows = self._reset_prior[None, :] * frames
        norm = rows.sum(axis=1, keepdims=True)
        rows = np.where(norm > 0.0, rows / np.where(norm > 0.0, norm, 1.0), self._reset_prior)
        rows[rows < UNDERFLOW_GUARD] = 0.0
        return rows, np.full(frames.shape[0], IMPOSSIBLE_LOG_LIKELIHOOD)

    def _report(
        self,
        idx: IntArray,
        times: FloatArray,
        evidence: IntArray,
        step_ll: FloatArray,
        impossible: BoolArray,
        unseen: BoolArray,
        hazards: FloatArray | None = None,
    ) -> FleetBeliefs:
        beliefs = self._beliefs[idx]
        windows = self._windows[idx]
        warming = windows == 0
        state = np.argmax(beliefs, axis=1).astype(np.int64)
        probability = beliefs[np.arange(idx.shape[0]), state]
        expected = beliefs @ self._tau
        infinite = (beliefs[:, self._tau_infinite] > 0.0).any(axis=1)
        expected = np.where(infinite, np.inf, expected - 1.0)
        used = np.minimum(windows, self.novelty_window)
        recent = np.where(used > 0, self._ring[idx].sum(axis=1) / np.maximum(used, 1), 0.0)
        cdf = np.interp(recent, self._ref_q, self._ref_p, left=0.0, right=1.0)
        novelty = np.where(warming, 0.0, 1.0 - cdf)
        alarm = ~warming & (recent < self.alarm_threshold)
        undesired = np.clip(beliefs @ self._undesired, 0.0, 1.0)
        return FleetBeliefs(
            robots=_frozen(idx.copy()),
            t=_frozen(times),
            warming_up=_frozen(warming),
            window=_frozen(np.where(warming, -1, windows - 1)),
            evidence=_frozen(evidence),
            state=_frozen(state),
            probability=_frozen(probability),
            probabilities=_frozen(beliefs),
            forecast=_frozen(beliefs @ self._forecast),
            forecast_interpreted=_frozen(beliefs @ self._forecast_interp),
            undesired_probability=_frozen(undesired),
            expected_windows_left=_frozen(expected),
            log_likelihood_step=_frozen(step_ll),
            log_likelihood=_frozen(self._log_likelihood[idx].copy()),
            recent_log_likelihood=_frozen(recent),
            novelty=_frozen(novelty),
            alarm=_frozen(alarm),
            failure_warning=_frozen(undesired >= self.failure_threshold),
            impossible=_frozen(impossible),
            unseen=_frozen(unseen),
            hazard=None if hazards is None else _frozen(hazards.max(axis=1)),
            hazards=None if hazards is None else _frozen(hazards),
        )

    def belief(self, beliefs: FleetBeliefs, i: int) -> Belief:
        """Row ``i`` of ``beliefs`` as a :class:`Belief` (names, paths and dicts filled in)."""
        s = int(beliefs.state[i])
        path, path_labels, path_probability = self._paths[s]
        expected = float(beliefs.expected_windows_left[i])
        return Belief(
            t=float(beliefs.t[i]),
            warming_up=bool(beliefs.warming_up[i]),
            window=int(beliefs.window[i]),
            evidence=int(beliefs.evidence[i]),
            state=self.state_names[s],
            label=self._label_names[s],
            interpreted_label=self._interp_names[s],
            probability=float(beliefs.probability[i]),
            state_names=self.state_names,
            probabilities=beliefs.probabilities[i],
            forecast=dict(zip(self.forecast_keys, beliefs.forecast[i].tolist(), strict=True)),
            forecast_interpreted=dict(
                zip(self.forecast_keys, beliefs.forecast_interpreted[i].tolist(), strict=True)
            ),
            undesired_probability=float(beliefs.undesired_probability[i]),
            path=path,
            path_labels=path_labels,
            path_probability=path_probability,
            expected_windows_left=expected,
            expected_seconds_left=expected / self.rate_hz,
            log_likelihood_step=float(beliefs.log_likelihood_step[i]),
            log_likelihood=float(beliefs.log_likelihood[i]),
            recent_log_likelihood=float(beliefs.recent_log_likelihood[i]),
            novelty=float(beliefs.novelty[i]),
            alarm=bool(beliefs.alarm[i]),
            failure_warning=bool(beliefs.failure_warning[i]),
            impossible=bool(beliefs.impossible[i]),
            unseen=bool(beliefs.unseen[i]),
            hazard=None if beliefs.hazard is None else float(beliefs.hazard[i]),
            hazards=None
            if beliefs.hazards is None
            else dict(zip(self.hazard_names, beliefs.hazards[i].tolist(), strict=True)),
        )


class Monitor:
    """Monitor one robot, one raw sample at a time.

    Parameters
    ----------
    model : BehaviourModel
    horizon, undesired, novelty_window, reference, alarm_quantile, failure_threshold
        As in :class:`FleetMonitor`.
    unseen_factor, rate_hz, hazard
        As in :class:`FleetMonitor`.

    Examples
    --------
    >>> monitor = Monitor(model, reference=training_runs)          # doctest: +SKIP
    >>> for t, sample in stream:                                    # doctest: +SKIP
    ...     belief = monitor.update(sample, t)
    ...     if belief.alarm or belief.failure_warning:
    ...         print(belief.t, belief.interpreted_label, belief.undesired_probability)
    """

    def __init__(
        self,
        model: BehaviourModel,
        *,
        horizon: int = 10,
        undesired: Sequence[str] | None = None,
        novelty_window: int = 25,
        reference: Trajectories | NoveltyReference | None = None,
        alarm_quantile: float = 0.001,
        failure_threshold: float = 0.5,
        unseen_factor: float = 2.0,
        rate_hz: float = 5.0,
        hazard: FailureHazard | Sequence[FailureHazard] | None = None,
    ) -> None:
        self.fleet = FleetMonitor(
            model,
            1,
            horizon=horizon,
            undesired=undesired,
            novelty_window=novelty_window,
            reference=reference,
            alarm_quantile=alarm_quantile,
            failure_threshold=failure_threshold,
            unseen_factor=unseen_factor,
            rate_hz=rate_hz,
            hazard=hazard,
        )
        self._k = len(self.fleet.columns)

    @property
    def columns(self) -> tuple[str, ...]:
        """The raw columns of a sample, in array order."""
        return self.fleet.columns

    @property
    def reference(self) -> NoveltyReference:
        return self.fleet.reference

    def update(self, sample: Mapping[str, Any] | npt.ArrayLike, t: float) -> Belief:
        """Fold one raw sample (a mapping column → value, or values in :attr:`columns` order).

        Raises
        ------
        InputError
            Missing, non-numeric or non-finite values, or ``t`` not after the previous
            sample; the monitor is unchanged.
        """
        if isinstance(sample, Mapping):
            missing = [c for c in self.columns if c not in sample]
            if missing:
                raise InputError(
                    f"the sample lacks raw columns {missing}; the monitor reads "
                    f"{list(self.columns)}"
                )
            try:
                row = [float(sample[c]) for c in self.columns]
            except (TypeError, ValueError, OverflowError) as err:
                raise InputError(f"raw values must be numbers: {err}") from err
            x: Any = [row]
        else:
            try:
                x = np.asarray(sample, dtype=np.float64).reshape(1, -1)
            except (TypeError, ValueError, OverflowError) as err:
                raise InputError(f"raw values must be numbers: {err}") from err
        beliefs = self.fleet.update(x, [t])
        return self.fleet.belief(beliefs, 0)

    def finish(self) -> float:
        """End the run (fold in ``e_end``); return its wrapped log-likelihood; reset."""
        return float(self.fleet.finish()[0])

    def reset(self) -> None:
        """Start a new run."""
        self.fleet.reset()
