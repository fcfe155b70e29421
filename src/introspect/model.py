"""``BehaviourModel``: the friendly layer over every stage, from trajectories to an explained HMM.

``fit`` runs the paper's Fig. 4 end to end: feature vectors → Kohonen map → evidence
items → code book → state splitting → λ0 → Baum–Welch. ``explain`` decodes a run with
Viterbi and returns its states, their abstraction ab and the filtered and smoothed
probabilities; ``score`` gives the held-out log-likelihood. Saving and loading live in
:mod:`introspect.modelfile`; this module does no I/O.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import numpy.typing as npt

from .baselines import KMeansEvidence, fit_kmeans_evidence
from .codebook import (
    SUPPLEMENTARY,
    StateSpace,
    build_state_space,
    code_book_counts,
    label_evidence_rows,
    wrap_histories,
)
from .errors import ConfigError, DataWarning, NotFittedError
from .features import FeatureExtractor, FeatureSpec, Ladders
from .hmm import EMResult, HMMParams, RowWeights, baum_welch, decode, posteriors
from .hmm import score as score_histories
from .hmm.em import baum_welch_channels, check_precision, expected_occupancy
from .labels import NOMARK, LabelSet
from .levels import FieldLevels, level_codes, level_edges, wrap_codes
from .som import EvidenceMap, KohonenMap
from .trajectories import Trajectories

if TYPE_CHECKING:
    from .distributed import HistoryPartition, LabelEvidence

__all__ = [
    "INTERPRETATIONS",
    "MAP_UPDATES_PER_CELL",
    "STATE_PARAMETERS",
    "BehaviourModel",
    "Explanation",
    "Progress",
    "WindowStates",
    "interpret_states",
    "posterior_interpretation",
]

MAP_UPDATES_PER_CELL = 175
"""Default length of the map's training, in updates per cell of the grid."""

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

Progress = Callable[[str, int, int, dict[str, Any]], None]
"""``progress(stage, done, total, info)``: called as a long stage advances (the CLI draws bars)."""


class WindowStates(NamedTuple):
    """The Viterbi substates of some runs' windows (:meth:`BehaviourModel.window_states`)."""

    evidence: IntArray
    """(n_windows,) evidence item of each window, the runs back to back."""
    states: IntArray
    """(n_windows,) Viterbi substate of each window (the supplementary states left out)."""
    log_likelihood: float
    """log P of the runs' wrapped histories, summed over the runs."""


class _Decoded(NamedTuple):
    evidence: IntArray
    X: IntArray
    lengths: IntArray
    weights: FloatArray | None
    paths: list[IntArray]
    log_probs: FloatArray


@dataclass(frozen=True, eq=False)
class Explanation:
    """The model's account of one run, one entry per window.

    Attributes
    ----------
    id : str
        The run.
    times : array of shape (T,)
        Time of each window's last sample.
    evidence : array of shape (T,) of int
        The evidence item of each window.
    states : array of shape (T,) of int
        The Viterbi substate of each window (index into ``state_names``).
    state_names : tuple of str
    labels : array of shape (T,) of str
        ab of each state: the explanation.
    interpreted_labels : array of shape (T,) of str
        ``labels`` with each ``nomark`` substate read as the label it stands for (design §7).
    filtered_probability : array of shape (T,)
        P(state_t | windows up to t) of the Viterbi state, the online belief.
    smoothed_probability : array of shape (T,)
        P(state_t | the whole run) of the Viterbi state.
    log_probability : float
        log P(best path, history) of the wrapped history.
    log_likelihood : float
        log P(history) of the wrapped history.
    """

    id: str
    times: FloatArray
    evidence: IntArray
    states: IntArray
    state_names: tuple[str, ...]
    labels: npt.NDArray[np.str_]
    interpreted_labels: npt.NDArray[np.str_]
    filtered_probability: FloatArray
    smoothed_probability: FloatArray
    log_probability: float
    log_likelihood: float

    def __len__(self) -> int:
        return int(self.states.shape[0])


def interpret_states(space: StateSpace, characteristic_vectors: FloatArray) -> IntArray:
    """The label each state stands for: ab, except for ``nomark`` substates (design §7).

    A ``nomark`` substate is read as the label one of whose substates has the same
    evidence set (the paper's shared sub-structure); failing that, as the label of the
    labelled substate whose clique mean is closest in angle. Supplementary states keep -1.
    """
    nomark = space.label_set.index(NOMARK)
    out = space.ab.copy()
    labelled = [s for s in range(space.n_states) if space.ab[s] not in (nomark, SUPPLEMENTARY)]
    if not labelled:
        return out

    def mean(s: int) -> FloatArray:
        v = characteristic_vectors[list(space.ev[s])].mean(axis=0)
        return v / max(float(np.linalg.norm(v)), 1e-12)

    means = np.stack([mean(s) for s in labelled])
    for s in range(space.n_states):
        if space.ab[s] != nomark:
            continue
        same = [q for q in labelled if set(space.ev[q]) == set(space.ev[s])]
        if same:
            out[s] = space.ab[same[0]]
        else:
            out[s] = space.ab[labelled[int(np.argmax(means @ mean(s)))]]
    return out


def posterior_interpretation(
    params: HMMParams,
    X: IntArray,
    lengths: IntArray,
    labels: IntArray,
    space: StateSpace,
    fallback: IntArray,
    chunk_steps: int = 200_000,
    weights: FloatArray | None = None,
    levels: FieldLevels | None = None,
    level_codes: IntArray | None = None,
    precision: str = "float64",
) -> IntArray:
    """Read each ``nomark`` substate as the observer label it explains most in training.

    For state s and label l, sum the smoothed posterior P(q_t = s | history) over the
    training windows whose sequence-vector label is l (one E-step's occupancy counts,
    :func:`~introspect.hmm.em.expected_occupancy`). A ``nomark`` substate takes the
    label of the largest sum; one never on a labelled window keeps ``fallback``
    (:func:`interpret_states`). Other states keep ab. Only the observer's labels are
    used, never the truth. Measured (docs/quality.md §4): +0.014 held-out interpreted
    accuracy over the structural reading, for one forward-backward pass.

    Parameters
    ----------
    params : HMMParams
        The learned λ.
    X, lengths : int arrays of shape (sum(lengths),) and (n_histories,)
        The wrapped training histories (:func:`wrap_histories`).
    labels : int array of shape (sum(lengths) - 2 * n_histories,)
        The training windows' sequence-vector labels, histories back to back.
    space : StateSpace
    fallback : int array of shape (n_states,)
    chunk_steps : int
        Histories are decoded in groups of about this many steps, so memory stays
        bounded by a group.
    weights : array of shape (sum(lengths), n_states), optional
        Factors of the frame likelihoods (a model with field levels,
        :meth:`FieldLevels.frame_weights`).
    levels, level_codes : FieldLevels and int array of shape (sum(lengths), C), optional
        The same factors made group by group from the levels and the wrapped histories'
        codes (:func:`~introspect.levels.wrap_codes`), so that no (T, N) array of all
        steps is held; instead of ``weights``.
    precision : {"float64", "float32"}
        The E-step's precision (:data:`~introspect.hmm.em.PRECISIONS`).

    Returns
    -------
    int array of shape (n_states,)
    """
    nomark = space.label_set.index(NOMARK)
    n_labels = len(space.label_set.all)
    mass = np.zeros((space.n_states, n_labels))
    ends = np.cumsum(lengths)
    first = 0
    while first < lengths.shape[0]:
        stop = first + 1
        while (
            stop < lengths.shape[0] and ends[stop] - (ends[first] - lengths[first]) <= chunk_steps
        ):
            stop += 1
        lo, hi = int(ends[first] - lengths[first]), int(ends[stop - 1])
        part = lengths[first:stop]
        inside = np.ones(hi - lo, dtype=bool)
        part_ends = np.cumsum(part)
        inside[part_ends - 1] = False  # e_end
        inside[part_ends - part] = False  # e_start
        w_lo = lo - 2 * first
        codes = np.full(hi - lo, nomark, dtype=np.int64)  # nomark: not counted
        codes[inside] = labels[w_lo : w_lo + int(inside.sum())]
        part_weights = None if weights is None else weights[lo:hi]
        if levels is not None and level_codes is not None:
            part_weights = levels.frame_weights(params.emissionprob.T, X[lo:hi], level_codes[lo:hi])
        mass += expected_occupancy(params, X[lo:hi], part, codes, n_labels, part_weights, precision)
        first = stop
    mass[:, nomark] = 0.0
    out = fallback.copy()
    for s in range(space.n_states):
        if space.ab[s] == nomark and mass[s].sum() > 0:
            out[s] = int(np.argmax(mass[s]))
    return out


INTERPRETATIONS = ("posterior", "structure")
"""How ``nomark`` substates are read: :func:`posterior_interpretation`, :func:`interpret_states`."""


STATE_PARAMETERS: tuple[str, ...] = (
    "rho",
    "split",
    "epsilon",
    "emission_floor",
    "kappa",
    "interpret",
    "max_iter",
    "tol",
    "em_partition_steps",
    "em_precision",
    "field_levels",
    "level_weight",
    "item_weight",
    "level_prior",
)
"""The parameters :meth:`BehaviourModel.refit_states` may change: none of them touches the map."""


class _Stopwatch:
    """Seconds per stage of a fit, lap by lap."""

    def __init__(self) -> None:
        self.timings: dict[str, float] = {}
        self._clock = time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.timings[stage] = now - self._clock
        self._clock = now


class BehaviourModel:
    """Learn a behaviour HMM from partially labelled trajectories (Fox et al. 2006).

    Parameters
    ----------
    feature_spec : FeatureSpec, optional
        Fields and window length; default the navigation spec.
    map_dim : int
        The Kohonen map is ``map_dim × map_dim`` (paper: 25–30 best).
    map_passes : int or None
        Train the map for this many whole passes over the training vectors (the
        paper's way), instead of a number of updates.
    map_updates : int or None
        Train the map for this many single-vector updates. When neither this nor
        ``map_passes`` is given: :data:`MAP_UPDATES_PER_CELL` per cell (157,500 on a
        30×30 map, about 10 passes over the default set). A budget, unlike passes,
        does not grow with the logs: the number of evidence items follows the number
        of updates, so 10 passes over 10 copies of the same runs found 71 items
        instead of 40 and made learning 33 times slower (docs/decisions.md).
    min_angle : float or None
        Minimum pairwise angle (degrees) of the initial cells; None lets the map choose.
    shuffle_every : int
        Reshuffle the training order once every this many passes.
    peak_exponent : float
        ν in the peak radius ⌈(H/C)^ν⌉ (1 = the paper; 0.5 by default, measured in
        docs/decisions.md).
    rate_counts : {"neighbourhood", "winner"}
        What n counts in the map's learning rate 1/(1+n) (see
        :data:`introspect.som.RATE_COUNTS`). "winner" gives more and purer evidence
        items (+0.018 held-out accuracy) but about 2.8 times the learning time, so it
        is not the default (docs/decisions.md).
    rho : float
        State-splitting angle threshold, degrees.
    split : bool
        Split labels into substates (the paper's method) or keep one state per label.
    epsilon : float
        Leak of the supplementary start/end structure.
    emission_floor : float
        Share of each state's emission spread over all evidence items, before and after
        EM, so no history is impossible.
    kappa : float
        Weight of a state whose label disagrees with an observer label during EM
        (1 = the paper's unsupervised EM; design §6).
    interpret : {"posterior", "structure"}
        How a ``nomark`` substate is read (design §7): by the observer's labels of the
        training windows it explains after EM (:func:`posterior_interpretation`, the
        default, measured better in docs/quality.md §4), or by shared evidence sets and
        the nearest labelled substate alone (:func:`interpret_states`).
    max_iter, tol : int, float
        Baum–Welch limits: stop once the relative log-likelihood gain of an iteration
        falls to ``tol``. 1e-3 (not 1e-4) by default: it halves the iterations (28 vs 84
        on a 40×40 map) at the same held-out accuracy and a better held-out
        log-likelihood (docs/decisions.md).
    evidence : {"map", "kmeans"}
        How evidence items are found: the paper's Kohonen map, or k-means with
        ``n_evidence`` clusters (the evaluation's baseline (b)).
    n_evidence : int or None
        Number of k-means clusters; only with ``evidence="kmeans"``.
    field_levels : int
        Observe every window also through its level in each feature field, one of this
        many equal-share bins of the field's z-score, beside its evidence item
        (:mod:`introspect.levels`); each state learns a distribution over each field's
        levels in EM. 0 is the paper's model, the item alone. 16 by default: with
        the other level settings, +0.15 held-out interpreted accuracy on the default
        set, 0.70 → 0.85 (docs/results.md, docs/quality.md §7).
    level_weight : float
        ``w`` in (0, 1]: the exponent of a window's whole product of item and level
        likelihoods, which tempers the fields' dependence.
    item_weight : float
        ``a`` in [0, 1]: the exponent of the item's θ inside that product (0 keeps only
        its structural zeros).
    level_prior : float
        Pseudo-count added to every (field, state, level) in EM's M-step of the level
        distributions: it pulls a rarely visited state's levels towards uniform, so they
        say less. 10 by default: +0.03 held-out accuracy over 0.01, and a model fitted
        on few runs no longer finds new runs of the same task novel (docs/quality.md §7).
    em_partition_steps : int or None
        Run EM (and the posterior interpretation after it) over partitions of at most
        this many steps, one at a time, so their memory is bounded by a partition, not
        the data (:mod:`introspect.distributed`); the result equals the one-piece EM to
        rounding. None: one piece.
    em_precision : {"float32", "float64"}
        Precision of the E-step's lattices and matrix products in the one-piece EM
        and the posterior interpretation after it (the partitioned EM runs in float64).
        float32 by default: EM 1.4–1.6× faster at grids 30–45 with the same held-out
        accuracy and iterations (docs/decisions.md); the counts and the log-likelihood
        are summed in float64 (the emission counts' γ first in float32 over 16 steps).
    random_state : int or None
        Seed of every random choice.

    Attributes
    ----------
    features_ : FeatureExtractor
    map_ : EvidenceMap
    state_space_ : StateSpace
        Ψ, ab, ev, the code book and λ0.
    params_ : HMMParams
        The learned λ.
    levels_ : FieldLevels or None
        The field levels' bins and each state's distributions over them (None with
        ``field_levels=0``).
    interpretation_ : array of shape (n_states,) of int
        The label each state stands for (see :func:`interpret_states`).
    log_likelihoods_ : tuple of float
        Training log-likelihood per EM iteration.
    n_iter_ : int
    converged_ : bool
    timings_ : dict of str to float
        Seconds per stage.
    label_set_ : LabelSet
    """

    def __init__(
        self,
        *,
        feature_spec: FeatureSpec | None = None,
        map_dim: int = 30,
        map_passes: int | None = None,
        map_updates: int | None = None,
        min_angle: float | None = None,
        shuffle_every: int = 5,
        peak_exponent: float = 0.5,
        rate_counts: str = "neighbourhood",
        rho: float = 40.0,
        split: bool = True,
        epsilon: float = 0.01,
        emission_floor: float = 1e-3,
        kappa: float = 0.1,
        interpret: str = "posterior",
        max_iter: int = 100,
        tol: float = 1e-3,
        evidence: str = "map",
        n_evidence: int | None = None,
        field_levels: int = 16,
        level_weight: float = 0.2,
        item_weight: float = 1.0,
        level_prior: float = 10.0,
        em_partition_steps: int | None = None,
        em_precision: str = "float32",
        random_state: int | None = None,
    ) -> None:
        self.feature_spec = feature_spec
        self.map_dim = map_dim
        self.map_passes = map_passes
        self.map_updates = map_updates
        self.min_angle = min_angle
        self.shuffle_every = shuffle_every
        self.peak_exponent = peak_exponent
        self.rate_counts = rate_counts
        self.rho = rho
        self.split = split
        self.epsilon = epsilon
        self.emission_floor = emission_floor
        self.kappa = kappa
        self.interpret = interpret
        self.max_iter = max_iter
        self.tol = tol
        self.evidence = evidence
        self.n_evidence = n_evidence
        self.field_levels = field_levels
        self.level_weight = level_weight
        self.item_weight = item_weight
        self.level_prior = level_prior
        self.em_partition_steps = em_partition_steps
        self.em_precision = em_precision
        self.random_state = random_state

    def get_params(self) -> dict[str, Any]:
        """The hyperparameters, as passed to ``__init__``."""
        return {
            "feature_spec": self.feature_spec,
            "map_dim": self.map_dim,
            "map_passes": self.map_passes,
            "map_updates": self.map_updates,
            "min_angle": self.min_angle,
            "shuffle_every": self.shuffle_every,
            "peak_exponent": self.peak_exponent,
            "rate_counts": self.rate_counts,
            "rho": self.rho,
            "split": self.split,
            "epsilon": self.epsilon,
            "emission_floor": self.emission_floor,
            "kappa": self.kappa,
            "interpret": self.interpret,
            "max_iter": self.max_iter,
            "tol": self.tol,
            "evidence": self.evidence,
            "n_evidence": self.n_evidence,
            "field_levels": self.field_levels,
            "level_weight": self.level_weight,
            "item_weight": self.item_weight,
            "level_prior": self.level_prior,
            "em_partition_steps": self.em_partition_steps,
            "em_precision": self.em_precision,
            "random_state": self.random_state,
        }

    # ------------------------------------------------------------------ fit

    def fit(self, trajectories: Trajectories, progress: Progress | None = None) -> BehaviourModel:
        """Learn λ from ``trajectories`` (their labels are the observer's partial labels)."""
        self._check_state_settings()
        clock = _Stopwatch()
        self.label_set_ = trajectories.label_set
        self.features_ = FeatureExtractor(self.feature_spec).fit(trajectories)
        ladders = self.features_.transform(trajectories)
        clock.lap("features")

        self.map_: EvidenceMap | KMeansEvidence
        self.map_quality_: dict[str, float] = {}
        if self.evidence == "kmeans":
            if self.n_evidence is None or self.n_evidence < 1:
                raise ConfigError("evidence='kmeans' needs n_evidence, a positive integer")
            self.map_ = fit_kmeans_evidence(ladders.vectors, self.n_evidence, self.random_state)
        elif self.evidence == "map":
            self.map_ = self._fit_map(ladders.vectors, progress)
        else:
            raise ConfigError(f"unknown evidence {self.evidence!r}; valid names are map, kmeans")
        evidence = self.map_.classify(ladders.vectors)
        clock.lap("map")
        self._fit_states(ladders, evidence, progress, clock)
        return self

    def refit_states(
        self, trajectories: Trajectories, progress: Progress | None = None, **changes: Any
    ) -> BehaviourModel:
        """A new model on this one's evidence items, with code book, Ψ and λ learned again.

        The feature normalisation and the evidence map (the costly, seeded part of
        ``fit``) are shared, not copied; the code book, the state splitting, λ0,
        Baum–Welch and the interpretation are redone on ``trajectories`` under
        ``changes``, any of :data:`STATE_PARAMETERS`. Refitting on the runs this model
        was fitted on gives exactly the model a fresh ``fit`` with those parameters
        gives, so a sweep over splitting on/off trains each map once.
        """
        self._check_fitted()
        unknown = sorted(set(changes) - set(STATE_PARAMETERS))
        if unknown:
            raise ConfigError(
                f"refit_states can change only {', '.join(STATE_PARAMETERS)}; got {unknown}"
            )
        if trajectories.label_set != self.label_set_:
            raise ConfigError(
                "refit_states needs runs with the label set this model was fitted on; got "
                f"{list(trajectories.label_set.all)}, expected {list(self.label_set_.all)}"
            )
        other = type(self)(**{**self.get_params(), **changes})
        other._check_state_settings()
        clock = _Stopwatch()
        other.label_set_ = self.label_set_
        other.features_ = self.features_
        other.map_ = self.map_
        other.map_quality_ = dict(self.map_quality_)
        ladders = other.features_.transform(trajectories)
        evidence = other.map_.classify(ladders.vectors)
        clock.lap("map")
        other._fit_states(ladders, evidence, progress, clock)
        return other

    def _check_state_settings(self) -> None:
        levels = self.field_levels
        if isinstance(levels, bool) or not isinstance(levels, int) or levels < 0 or levels == 1:
            raise ConfigError(f"field_levels must be 0 (off) or an integer >= 2; got {levels!r}")
        if not 0 < self.level_weight <= 1:
            raise ConfigError(f"level_weight must be in (0, 1]; got {self.level_weight!r}")
        if not 0 <= self.item_weight <= 1:
            raise ConfigError(f"item_weight must be in [0, 1]; got {self.item_weight!r}")
        if not (np.isfinite(self.level_prior) and self.level_prior > 0):
            raise ConfigError(f"level_prior must be a positive number; got {self.level_prior!r}")
        if not 0 <= self.kappa <= 1:
            raise ConfigError(f"kappa must be in [0, 1]; got {self.kappa}")
        check_precision(self.em_precision)
        if self.interpret not in INTERPRETATIONS:
            raise ConfigError(
                f"unknown interpret {self.interpret!r}; valid names are "
                + ", ".join(INTERPRETATIONS)
            )

    def _fit_states(
        self,
        ladders: Ladders,
        evidence: IntArray,
        progress: Progress | None,
        clock: _Stopwatch,
    ) -> None:
        """Code book, state splitting, λ0, Baum–Welch and interpretation (Fig. 4 after the map)."""
        if np.all(ladders.labels == self.label_set_.index(NOMARK)):
            warnings.warn(
                f"no training window carries an observer label (all {ladders.labels.shape[0]} "
                "are nomark): every state is a nomark substate, so explanations will name "
                "no behaviour; mark some windows in the logs' label column "
                "(docs/input-format.md)",
                DataWarning,
                stacklevel=3,
            )
        counts = self._code_book_counts(evidence, ladders.labels)
        self.state_space_ = build_state_space(
            counts,
            self.map_.characteristic_vectors,
            self.label_set_,
            rho=self.rho,
            split=self.split,
            epsilon=self.epsilon,
            emission_floor=self.emission_floor,
        )
        self.interpretation_ = interpret_states(self.state_space_, self.map_.characteristic_vectors)
        clock.lap("code book")

        X, lengths = wrap_histories(evidence, ladders.lengths, self.map_.n_evidence)
        initial = HMMParams(
            self.state_space_.startprob, self.state_space_.transmat, self.state_space_.emissionprob
        )
        em_progress = None
        if progress is not None:
            report = progress

            def em_progress(iteration: int, log_likelihood: float) -> None:
                report("em", iteration, self.max_iter, {"log_likelihood": log_likelihood})

        nomark = self.label_set_.index(NOMARK)
        self.levels_: FieldLevels | None = None
        weights: RowWeights | None = None
        if self.kappa < 1:
            weights = label_evidence_rows(
                ladders.labels, ladders.lengths, self.state_space_.ab, self.kappa, nomark
            )
        if self.field_levels:
            edges = level_edges(ladders.zscores, self.field_levels)
            codes = wrap_codes(level_codes(ladders.zscores, edges), ladders.lengths)
            if self.em_partition_steps is None:
                result, phi = baum_welch_channels(
                    initial, X, lengths, codes, self.field_levels, weight=self.level_weight,
                    item_weight=self.item_weight, prior=self.level_prior, weights=weights,
                    max_iter=self.max_iter, tol=self.tol, progress=em_progress,
                    precision=self.em_precision,
                )  # fmt: skip
            else:
                result, phi = self._partitioned_channel_em(
                    initial, X, lengths, codes, ladders, nomark, em_progress
                )
            self.levels_ = FieldLevels(
                edges, phi, float(self.level_weight), float(self.item_weight)
            )
        elif self.em_partition_steps is None:
            result = baum_welch(
                initial,
                X,
                lengths,
                weights=weights,
                max_iter=self.max_iter,
                tol=self.tol,
                progress=em_progress,
                precision=self.em_precision,
            )
        else:
            result = self._partitioned_em(initial, X, lengths, ladders, nomark, em_progress)
        self.params_ = self._floored(result.params)
        self.log_likelihoods_ = tuple(float(v) for v in result.log_likelihoods)
        self.n_iter_ = int(result.n_iter)
        self.converged_ = bool(result.converged)
        self.empty_states_ = tuple(int(s) for s in result.empty_states)
        self.n_windows_ = int(ladders.vectors.shape[0])
        clock.lap("em")
        if self.interpret == "posterior":
            self.interpretation_ = posterior_interpretation(
                self.params_,
                X,
                lengths,
                ladders.labels,
                self.state_space_,
                self.interpretation_,
                chunk_steps=self.em_partition_steps or 200_000,
                levels=self.levels_,
                level_codes=self._wrapped_codes(ladders),
                # as EM's: the partitioned EM (bounded memory) runs in float64
                precision=self.em_precision if self.em_partition_steps is None else "float64",
            )
            clock.lap("interpretation")
        self.timings_ = clock.timings

    def _code_book_counts(self, evidence: IntArray, labels: IntArray) -> IntArray:
        """Windows per (label, evidence item): the code book's counts (design §4)."""
        n_labels = len(self.label_set_.all)
        return code_book_counts(evidence, labels, self.map_.n_evidence, n_labels)

    def _partitions(
        self, X: IntArray, lengths: IntArray, ladders: Ladders, nomark: int, codes: IntArray | None
    ) -> tuple[list[HistoryPartition], LabelEvidence | None]:
        """The wrapped histories cut into partitions of ``em_partition_steps``, and κ."""
        from .distributed import LabelEvidence, split_histories, wrap_labels

        if self.em_partition_steps is None or self.em_partition_steps < 1:
            raise ConfigError("em_partition_steps must be a positive number of steps")
        evidence = None
        labels = None
        if self.kappa < 1:
            evidence = LabelEvidence(self.state_space_.ab, self.kappa, nomark)
            labels = wrap_labels(ladders.labels, ladders.lengths, nomark)
        parts = split_histories(
            X, lengths, labels=labels, codes=codes, max_steps=self.em_partition_steps
        )
        return parts, evidence

    def _partitioned_em(
        self,
        initial: HMMParams,
        X: IntArray,
        lengths: IntArray,
        ladders: Ladders,
        nomark: int,
        progress: Callable[[int, float], None] | None,
    ) -> EMResult:
        from .distributed import baum_welch_partitioned

        parts, evidence = self._partitions(X, lengths, ladders, nomark, None)
        return baum_welch_partitioned(
            initial, parts, weights=evidence, max_iter=self.max_iter, tol=self.tol,
            progress=progress,
        )  # fmt: skip

    def _partitioned_channel_em(
        self,
        initial: HMMParams,
        X: IntArray,
        lengths: IntArray,
        codes: IntArray,
        ladders: Ladders,
        nomark: int,
        progress: Callable[[int, float], None] | None,
    ) -> tuple[EMResult, FloatArray]:
        from .distributed import baum_welch_channels_partitioned

        parts, evidence = self._partitions(X, lengths, ladders, nomark, codes)
        return baum_welch_channels_partitioned(
            initial, parts, self.field_levels, weight=self.level_weight,
            item_weight=self.item_weight, prior=self.level_prior, weights=evidence,
            max_iter=self.max_iter, tol=self.tol, progress=progress,
        )  # fmt: skip

    def _map_schedule(self) -> tuple[int, int | None]:
        """``(n_passes, n_updates)`` for :class:`KohonenMap` from the two options."""
        if self.map_passes is not None and self.map_updates is not None:
            raise ConfigError("give map_passes or map_updates, not both")
        if self.map_passes is not None:
            return self.map_passes, None
        if self.map_updates is not None:
            return 1, self.map_updates
        dim = self.map_dim
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 2:
            raise ConfigError(f"map_dim must be an integer >= 2; got {dim!r}")
        return 1, MAP_UPDATES_PER_CELL * dim * dim

    def _fit_map(self, vectors: FloatArray, progress: Progress | None) -> EvidenceMap:
        n_passes, n_updates = self._map_schedule()
        som = KohonenMap(
            dim=self.map_dim,
            n_passes=n_passes,
            n_updates=n_updates,
            min_angle="auto" if self.min_angle is None else self.min_angle,
            shuffle_every=self.shuffle_every,
            peak_exponent=self.peak_exponent,
            rate_counts=self.rate_counts,
            random_state=self.random_state,
        )
        map_progress = None
        if progress is not None:
            report = progress

            def map_progress(done: int, total: int) -> None:
                report("map", done, total, {})

        som.fit(vectors, progress=map_progress)
        self.map_quality_ = {
            "quantization_error": float(som.quantization_error_),
            "topographic_error": float(som.topographic_error_),
        }
        return som.map_

    def _floored(self, params: HMMParams) -> HMMParams:
        """Mix the emission floor back into the real states after EM (design §5)."""
        m = self.map_.n_evidence
        emission = np.array(params.emissionprob, copy=True)
        phi = self.emission_floor
        emission[1:-1, :m] = (1.0 - phi) * emission[1:-1, :m] + phi / m
        emission[1:-1, m:] = 0.0
        emission[1:-1] /= emission[1:-1].sum(axis=1, keepdims=True)
        return HMMParams(params.startprob, params.transmat, emission)

    # ------------------------------------------------------------------ use

    def _check_fitted(self) -> None:
        if not hasattr(self, "params_"):
            raise NotFittedError("this BehaviourModel is not fitted; call fit or load a model")

    @property
    def state_names_(self) -> tuple[str, ...]:
        self._check_fitted()
        return self.state_space_.names

    def ladders(self, trajectories: Trajectories) -> Ladders:
        """The sequence vectors of ``trajectories`` under the fitted normalisation."""
        self._check_fitted()
        return self.features_.transform(trajectories)

    def evidence_items(self, ladders: Ladders) -> IntArray:
        """The evidence item of every window."""
        return self.map_.classify(ladders.vectors)

    def frame_weights(self, ladders: Ladders, X: IntArray) -> FloatArray | None:
        """Factors of the wrapped histories' θ-frames for the field levels (None: none).

        ``X`` holds the wrapped histories of ``ladders`` (:func:`wrap_histories`); the
        inference functions multiply θ by these to get the model's frames.
        """
        codes = self._wrapped_codes(ladders)
        if self.levels_ is None or codes is None:
            return None
        return self.levels_.frame_weights(self.params_.emissionprob.T, X, codes)

    def _wrapped_codes(self, ladders: Ladders) -> IntArray | None:
        """The field levels of the wrapped histories of ``ladders`` (None: no levels)."""
        if self.levels_ is None:
            return None
        return wrap_codes(self.levels_.codes(ladders.zscores), ladders.lengths)

    def _decoded(self, ladders: Ladders) -> _Decoded:
        """Evidence items, wrapped histories, frame factors and Viterbi paths of ``ladders``."""
        evidence = self.evidence_items(ladders)
        X, lengths = wrap_histories(evidence, ladders.lengths, self.map_.n_evidence)
        weights = self.frame_weights(ladders, X)
        decoded = decode(self.params_, X, lengths, weights=weights)
        return _Decoded(evidence, X, lengths, weights, decoded.paths(), decoded.log_probs)

    def window_states(self, trajectories: Trajectories) -> WindowStates:
        """The Viterbi substate of every window, and the runs' log-likelihood.

        What :meth:`explain` decodes, without the filtered and smoothed probabilities
        (a backward pass): all that scoring an explanation against the truth needs. The
        log-likelihood is the sum of :meth:`explain`'s, bit for bit.
        """
        self._check_fitted()
        ladders = self.ladders(trajectories)
        if not ladders.ids:
            return WindowStates(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), 0.0)
        d = self._decoded(ladders)
        _, per_run = score_histories(self.params_, d.X, d.lengths, weights=d.weights)
        states = np.concatenate([path[1:-1] for path in d.paths])  # drop e_start, e_end
        # summed run by run, as the sum of the explanations' log-likelihoods would be
        total = sum(float(v) for v in per_run)
        return WindowStates(d.evidence, states, total)

    def explain(self, trajectories: Trajectories) -> list[Explanation]:
        """Viterbi explanation of every run (runs shorter than the window are left out)."""
        self._check_fitted()
        ladders = self.ladders(trajectories)
        if not ladders.ids:
            return []
        d = self._decoded(ladders)
        evidence, X, lengths, weights = d.evidence, d.X, d.lengths, d.weights
        label_names = np.array(self.label_set_.all)
        out = []
        offsets = np.concatenate([[0], np.cumsum(lengths)])
        post = posteriors(self.params_, X, lengths, weights=weights)
        for k, run_id in enumerate(ladders.ids):
            sl = slice(int(offsets[k]) + 1, int(offsets[k + 1]) - 1)  # drop e_start, e_end
            states = d.paths[k][1:-1]
            rows = np.arange(states.shape[0])
            filtered = post.filtered[sl][rows, states]
            smoothed = post.smoothed[sl][rows, states]
            ab = self.state_space_.ab[states]
            interp = self.interpretation_[states]
            out.append(
                Explanation(
                    id=run_id,
                    times=ladders.times[ladders.run_slice(k)],
                    evidence=evidence[ladders.run_slice(k)],
                    states=states.astype(np.int64),
                    state_names=self.state_space_.names,
                    labels=np.where(ab >= 0, label_names[np.maximum(ab, 0)], "supplementary"),
                    interpreted_labels=np.where(
                        interp >= 0, label_names[np.maximum(interp, 0)], "supplementary"
                    ),
                    filtered_probability=filtered,
                    smoothed_probability=smoothed,
                    log_probability=float(d.log_probs[k]),
                    log_likelihood=float(post.log_likelihoods[k]),
                )
            )
        return out

    def score(self, trajectories: Trajectories) -> float:
        """Log-likelihood per window of ``trajectories`` (wrapped histories), for held-out runs."""
        self._check_fitted()
        ladders = self.ladders(trajectories)
        X, lengths = wrap_histories(
            self.evidence_items(ladders), ladders.lengths, self.map_.n_evidence
        )
        total, _ = score_histories(self.params_, X, lengths, weights=self.frame_weights(ladders, X))
        return float(total) / max(int(ladders.lengths.sum()), 1)

    @property
    def label_set(self) -> LabelSet:
        self._check_fitted()
        return self.label_set_

    @property
    def evidence_map(self) -> EvidenceMap | KMeansEvidence:
        self._check_fitted()
        return self.map_
