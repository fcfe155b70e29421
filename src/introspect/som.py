"""The Kohonen map (paper §3.1): train a dot-product SOM, read its hit landscape, pick peaks.

What lives here:

* :class:`KohonenMap`, the estimator: spread initial cells, online training (numba
  kernels in :mod:`introspect._som_kernels`), winners and hits for all vectors, peak
  selection, quality measures;
* :class:`EvidenceMap`, the frozen result stored in a model: the code book, the hit
  landscape, the peaks and their cell vectors, the characteristic vectors (the evidence
  items ξ); it classifies feature vectors and round-trips through a dict of arrays;
* pure functions on arrays: :func:`auto_min_angle`, :func:`initial_cells`,
  :func:`select_peaks`, :func:`winners`, :func:`quantization_error`,
  :func:`topographic_error`.

Feature vectors come in z-scored and scaled to unit length (:mod:`introspect.features`),
so a dot product is a cosine. Nothing here reads files or prints.

Cells are numbered row-major: cell ``c`` sits at grid row ``c // dim``, column
``c % dim``; ``hits[i, j]`` counts the vectors won by cell ``i * dim + j``.

References
----------
M. Fox, M. Ghallab, G. Infantes, D. Long. Robot introspection through learned hidden
Markov models. Artificial Intelligence 170(2), 59–113, 2006, §3.1.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.special import betaincinv

from . import _som_kernels as _k
from .errors import ConfigError, InputError, ModelFileError, NotFittedError

__all__ = [
    "MAP_FORMAT",
    "MAP_VERSION",
    "NEIGHBOURHOODS",
    "PEAK_METRICS",
    "RATE_COUNTS",
    "EvidenceMap",
    "KohonenMap",
    "auto_min_angle",
    "initial_cells",
    "quantization_error",
    "select_peaks",
    "topographic_error",
    "winners",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

NEIGHBOURHOODS: dict[str, int] = {
    "gaussian": _k.NEIGHBOURHOOD_GAUSSIAN,
    "bubble": _k.NEIGHBOURHOOD_BUBBLE,
}
"""Training neighbourhoods by name: Gaussian exp(-d²/2σ²) cut at 3σ, or bubble (d ≤ σ)."""


RATE_COUNTS: dict[str, int] = {
    "neighbourhood": _k.COUNT_NEIGHBOURHOOD,
    "winner": _k.COUNT_WINNER,
}
"""What n counts in MacQueen's rate 1/(1+n) of a cell.

``neighbourhood`` (default, design §4): the accumulated neighbourhood weight Σh. While σ
spans the map every cell collects a count from every input, so the map first contracts
towards the data and only a few cells win most inputs: the peaked landscape the paper's
peak rule is made for. ``winner``: the inputs the cell has won; once the neighbourhood
has shrunk each cell is the running mean of its inputs (MacQueen's k-means law), which
quantises better but spreads the hits (flatter landscape, more peaks). Measurements in
``docs/som.md``.
"""


def _within_chebyshev(di: IntArray, dj: IntArray, radius: int) -> npt.NDArray[np.bool_]:
    return np.maximum(np.abs(di), np.abs(dj)) <= radius


def _within_euclidean(di: IntArray, dj: IntArray, radius: int) -> npt.NDArray[np.bool_]:
    return di * di + dj * dj <= radius * radius


PEAK_METRICS: dict[str, Callable[[IntArray, IntArray, int], npt.NDArray[np.bool_]]] = {
    "chebyshev": _within_chebyshev,
    "euclidean": _within_euclidean,
}
"""Grid distances for peak selection: whether offsets (di, dj) lie within an integer radius.

``chebyshev``: max(|di|, |dj|) ≤ r, a (2r+1)-square (r = 1 is the 8 neighbours, the
same adjacency as the topographic error). ``euclidean``: di² + dj² ≤ r², a disc.
"""

MAP_FORMAT = "introspect.EvidenceMap"
"""The ``format`` scalar of :meth:`EvidenceMap.to_arrays`."""
MAP_VERSION = 1
"""The ``version`` scalar of :meth:`EvidenceMap.to_arrays`."""

_UNIT_TOL = 1e-6  # |‖x‖ - 1| accepted for "unit length" inputs
_AUTO_REJECT = 0.5  # auto angle: union-bound rejection chance of a candidate on a full map
# Rows of X per matrix product: about 4 MB of dot products, written into one buffer. A
# fresh 32 MB block each time was mmapped anew and paid its page faults every block
# (0.28 s of a 0.3 s call on a 30x30 map, against 0.03 s now).
_BLOCK_ELEMENTS = 1 << 19


def _as_float(value: object) -> float:
    # a hyperparameter as a float; NaN (rejected by the caller's range check) if not a number
    if isinstance(value, bool | str):
        return math.nan
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan


def _name_error(what: str, got: object, valid: Mapping[str, object]) -> ConfigError:
    names = ", ".join(repr(n) for n in valid)
    return ConfigError(f"unknown {what} {got!r}; expected one of {names}")


# --------------------------------------------------------------------------------------
# initial cells


def auto_min_angle(dim: int, n_features: int) -> float:
    """The default minimum angle, in degrees, between initial cells of a dim × dim map.

    It is the angle d at which a uniformly random unit vector falls within d of some
    cell of a full map with probability at most one half by the union bound:
    ``dim² · P(angle(u, v) < d) = 1/2`` for independent uniform u, v on the sphere
    S^(m-1). Rejection sampling then needs, in expectation, fewer than
    ``1.4 · dim²`` draws, and the cells are still spread wider than unconstrained
    random vectors (the closest of their ≈ dim⁴/2 pairs sits near ``P ≈ 2/dim⁴``).

    Parameters
    ----------
    dim : int
        Side of the square grid.
    n_features : int
        Dimension m of the feature vectors.

    Returns
    -------
    float
        The angle in degrees (0 for m = 1, where only ±1 exist).

    Notes
    -----
    For d ≤ 90°, P(angle < d) = ½ I_{sin² d}((m-1)/2, ½) with I the regularised
    incomplete beta function. For a 30 × 30 map this gives about 2.7° (m = 3),
    13.4° (m = 5), 32.5° (m = 10), 43.9° (m = 16) and 48.6° (m = 20).
    """
    if n_features <= 1:
        return 0.0
    p = _AUTO_REJECT / (dim * dim)
    s2 = float(betaincinv((n_features - 1) / 2.0, 0.5, 2.0 * p))
    return math.degrees(math.asin(math.sqrt(s2)))


def initial_cells(
    dim: int,
    n_features: int,
    min_angle: float,
    rng: np.random.Generator,
    max_tries: int | None = None,
) -> FloatArray:
    """Random unit vectors, pairwise at least ``min_angle`` degrees apart (the paper's d).

    Sequential rejection sampling: candidates are drawn uniformly on the sphere (normal
    vectors, normalised) in blocks of ``dim²`` and accepted in order when no accepted
    cell is closer than ``min_angle``.

    Parameters
    ----------
    dim : int
        Side of the square grid; ``dim²`` cells are drawn.
    n_features : int
        Dimension m of the vectors.
    min_angle : float
        Minimum pairwise angle in degrees, in [0, 180).
    rng : numpy.random.Generator
        The only source of randomness.
    max_tries : int, optional
        Candidates to draw before giving up; default ``50 · dim² + 1000``.

    Returns
    -------
    array of shape (dim * dim, n_features)
        The cells, row-major over the grid, each of unit length.

    Raises
    ------
    ConfigError
        If fewer than ``dim²`` cells could be placed within ``max_tries`` draws: the
        angle is infeasible (or nearly so) for this size and dimension.
    """
    n_cells = dim * dim
    if max_tries is None:
        max_tries = 50 * n_cells + 1000
    cells = np.empty((n_cells, n_features), dtype=np.float64)
    cos_max = math.cos(math.radians(min_angle)) if min_angle > 0 else math.inf
    placed = 0
    tries = 0
    while placed < n_cells and tries < max_tries:
        block = min(n_cells, max_tries - tries)
        cand = rng.standard_normal((block, n_features))
        norms = np.linalg.norm(cand, axis=1, keepdims=True)
        cand = cand[norms[:, 0] > 0] / norms[norms[:, 0] > 0]
        placed = int(_k.spread_unit_vectors(np.ascontiguousarray(cand), cells, placed, cos_max))
        tries += block
    if placed < n_cells:
        raise ConfigError(
            f"cannot place {n_cells} initial cells ({dim}x{dim} map) of dimension {n_features} "
            f"pairwise at least {min_angle:g} degrees apart: only {placed} fitted in "
            f"{tries} random draws; use a smaller min_angle (e.g. 'auto' = "
            f"{auto_min_angle(dim, n_features):.1f} degrees here) or a smaller map"
        )
    return cells


# --------------------------------------------------------------------------------------
# peaks


def _peak_radius(top: float, count: float, exponent: float) -> int:
    # ceil((H/C)^ν), with a relative slack so that exact ratios (4/2, 9^0.5) are not
    # pushed up by rounding
    v = (top / count) ** exponent
    return max(1, math.ceil(v * (1.0 - 1e-12)))


def select_peaks(hits: npt.ArrayLike, exponent: float = 1.0, metric: str = "chebyshev") -> IntArray:
    """Peaks of a hit landscape by the paper's rule, in selection order.

    Take the cell with the most hits H. Then repeatedly take the remaining cell with the
    most hits C (ties: the lower cell index) as a peak and remove from the remaining
    cells every cell within grid radius ``ceil((H / C) ** exponent)`` of it. Cells with
    no hits are never peaks; selection stops when no cell with hits remains.

    Parameters
    ----------
    hits : array_like of shape (rows, cols)
        Inputs won per cell (non-negative).
    exponent : float, default 1.0
        ν in the radius ⌈(H/C)^ν⌉; 1.0 is the paper's ⌈H/C⌉, smaller keeps more peaks.
    metric : {"chebyshev", "euclidean"}, default "chebyshev"
        Grid distance for "within the radius" (see :data:`PEAK_METRICS`); the boundary
        is included (distance ≤ radius).

    Returns
    -------
    array of shape (n_peaks,) of int
        Flat (row-major) cell indices of the peaks, highest first.

    Raises
    ------
    ConfigError
        For an unknown metric or a negative or non-finite exponent.
    InputError
        If ``hits`` is not a 2-D array of finite non-negative counts.
    """
    within = PEAK_METRICS.get(metric)
    if within is None:
        raise _name_error("peak metric", metric, PEAK_METRICS)
    if not (math.isfinite(exponent) and exponent >= 0):
        raise ConfigError(f"peak exponent must be a finite number >= 0; got {exponent!r}")
    h = np.asarray(hits, dtype=np.float64)
    if h.ndim != 2 or not np.all(np.isfinite(h)) or np.any(h < 0):
        raise InputError(
            f"hits must be a 2-D array of finite non-negative counts; got shape {h.shape}"
        )
    cols = h.shape[1]
    flat = h.ravel()
    idx = np.arange(flat.size, dtype=np.int64)
    rows_of, cols_of = idx // cols, idx % cols
    remaining = flat > 0
    order = np.argsort(-flat, kind="stable")
    peaks: list[int] = []
    if flat.size == 0 or not remaining.any():
        return np.zeros(0, dtype=np.int64)
    top = float(flat[order[0]])
    for c in order:
        if flat[c] <= 0:
            break
        if not remaining[c]:
            continue
        peaks.append(int(c))
        remaining[c] = False
        radius = _peak_radius(top, float(flat[c]), exponent)
        remaining &= ~within(rows_of - rows_of[c], cols_of - cols_of[c], radius)
    return np.asarray(peaks, dtype=np.int64)


# --------------------------------------------------------------------------------------
# winners and quality


def _dot_blocks(x: FloatArray, weights: FloatArray) -> Iterator[tuple[int, FloatArray]]:
    """``(a, x[a : a + step] @ weights.T)`` block by block, in one reused buffer."""
    step = max(1, _BLOCK_ELEMENTS // max(weights.shape[0], 1))
    buffer = np.empty((min(step, x.shape[0]), weights.shape[0]))
    for a in range(0, x.shape[0], step):
        block = x[a : a + step]
        yield a, np.matmul(block, weights.T, out=buffer[: block.shape[0]])


def _best_two(x: FloatArray, weights: FloatArray) -> tuple[IntArray, IntArray, FloatArray]:
    n = x.shape[0]
    first = np.empty(n, dtype=np.int64)
    second = np.empty(n, dtype=np.int64)
    best = np.empty(n, dtype=np.float64)
    rows = np.arange(n)
    for a, s in _dot_blocks(x, weights):
        step = s.shape[0]
        r = rows[:step]
        w = np.argmax(s, axis=1)
        first[a : a + step] = w
        best[a : a + step] = s[r, w]
        s[r, w] = -np.inf
        second[a : a + step] = np.argmax(s, axis=1)
    return first, second, best


def winners(x: FloatArray, weights: FloatArray) -> IntArray:
    """The cell of largest dot product for every vector, by matrix products.

    Parameters
    ----------
    x : array of shape (n_vectors, n_features)
    weights : array of shape (n_cells, n_features)

    Returns
    -------
    array of shape (n_vectors,) of int
        First index of the largest ``x[i] @ weights[c]`` (the same tie rule as
        ``numpy.argmax``). ``X @ W.T`` is formed in row blocks of about 4 MB.
    """
    out = np.empty(x.shape[0], dtype=np.int64)
    for a, s in _dot_blocks(x, weights):
        out[a : a + s.shape[0]] = np.argmax(s, axis=1)
    return out


def _mean_angle(best: FloatArray) -> float:
    return float(np.degrees(np.arccos(np.clip(best, -1.0, 1.0))).mean())


def _share_not_adjacent(first: IntArray, second: IntArray, dim: int) -> float:
    di = np.abs(first // dim - second // dim)
    dj = np.abs(first % dim - second % dim)
    return float(np.mean(np.maximum(di, dj) > 1))


def quantization_error(x: FloatArray, weights: FloatArray) -> float:
    """Mean angle, in degrees, between each vector and its winning cell.

    Parameters
    ----------
    x : array of shape (n_vectors, n_features), unit rows
    weights : array of shape (n_cells, n_features), unit rows

    Returns
    -------
    float
        mean_i arccos(max_c x_i · w_c), in degrees (the cosine clipped to [-1, 1]).
    """
    return _mean_angle(_best_two(x, weights)[2])


def topographic_error(x: FloatArray, weights: FloatArray, dim: int) -> float:
    """Share of vectors whose best and second-best cells are not grid neighbours.

    Neighbours are the 8 cells around a cell (Chebyshev grid distance 1), as in MiniSom's
    rectangular topographic error. Ties go to the lower cell index, as in ``numpy.argmax``.

    Parameters
    ----------
    x : array of shape (n_vectors, n_features)
    weights : array of shape (dim * dim, n_features)
    dim : int
        Side of the square grid.

    Returns
    -------
    float
        In [0, 1].
    """
    first, second, _ = _best_two(x, weights)
    return _share_not_adjacent(first, second, dim)


# --------------------------------------------------------------------------------------
# input checks


def _as_vectors(x: npt.ArrayLike, name: str, n_features: int | None = None) -> FloatArray:
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InputError(f"{name} must be a numeric array of feature vectors: {err}") from err
    if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise InputError(
            f"{name} must have shape (n_vectors, n_features) with both > 0; got {arr.shape}"
        )
    if n_features is not None and arr.shape[1] != n_features:
        raise InputError(
            f"{name} has {arr.shape[1]} features but the map was trained on {n_features}; "
            "use the feature pipeline the map was fitted with"
        )
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"{name} row {row} has NaN or infinite values; feature vectors must be finite"
        )
    return np.ascontiguousarray(arr)


def _as_unit_vectors(x: npt.ArrayLike, name: str) -> FloatArray:
    arr = _as_vectors(x, name)
    norms = np.linalg.norm(arr, axis=1)
    bad = np.abs(norms - 1.0) > _UNIT_TOL
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"{name} rows must have unit length (|norm - 1| <= {_UNIT_TOL:g}); row {row} has "
            f"norm {norms[row]:.6g} ({int(bad.sum())} rows in all); z-score the fields and "
            "scale each row to unit length, e.g. X / np.linalg.norm(X, axis=1, keepdims=True)"
        )
    return arr


# --------------------------------------------------------------------------------------
# the frozen result


def _frozen(a: npt.NDArray[Any]) -> npt.NDArray[Any]:
    out = np.array(a, copy=True)
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class EvidenceMap:
    """A trained Kohonen map and its peaks: the evidence items ξ of a model.

    Parameters
    ----------
    dim : int
        Side of the square grid.
    weights : array of shape (dim * dim, n_features)
        The cell vectors (row-major over the grid), unit length.
    hits : array of shape (dim, dim) of int
        The hit landscape: training vectors won per cell.
    peaks : array of shape (n_evidence,) of int
        Flat cell indices of the peaks, in selection order; evidence item ``e`` is the
        cell ``peaks[e]``.

    Attributes
    ----------
    characteristic_vectors : array of shape (n_evidence, n_features)
        ``weights[peaks]``: the characteristic vector of each evidence item.

    Raises
    ------
    InputError
        If the arrays are inconsistent (shapes, non-unit cells, peaks out of range,
        repeated, or on cells without hits).
    """

    dim: int
    weights: FloatArray
    hits: IntArray
    peaks: IntArray
    characteristic_vectors: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        dim = int(self.dim)
        if dim < 1:
            raise InputError(f"evidence map: dim must be >= 1; got {self.dim}")
        weights = np.asarray(self.weights, dtype=np.float64)
        hits = np.asarray(self.hits)
        peaks = np.asarray(self.peaks)
        if weights.ndim != 2 or weights.shape[0] != dim * dim or weights.shape[1] == 0:
            raise InputError(
                f"evidence map: weights must have shape ({dim * dim}, n_features); "
                f"got {weights.shape}"
            )
        if not np.all(np.isfinite(weights)) or np.any(
            np.abs(np.linalg.norm(weights, axis=1) - 1.0) > _UNIT_TOL
        ):
            raise InputError("evidence map: cell vectors must be finite and of unit length")
        if hits.shape != (dim, dim) or not np.issubdtype(hits.dtype, np.integer):
            raise InputError(
                f"evidence map: hits must be integers of shape ({dim}, {dim}); "
                f"got {hits.dtype} {hits.shape}"
            )
        if np.any(hits < 0):
            raise InputError("evidence map: hits must be non-negative")
        if peaks.ndim != 1 or peaks.size == 0 or not np.issubdtype(peaks.dtype, np.integer):
            raise InputError(
                f"evidence map: peaks must be a non-empty 1-D integer array; "
                f"got {peaks.dtype} {peaks.shape}"
            )
        if np.any(peaks < 0) or np.any(peaks >= dim * dim):
            raise InputError(f"evidence map: peaks must be cell indices in [0, {dim * dim})")
        if np.unique(peaks).size != peaks.size:
            raise InputError("evidence map: peaks must not repeat")
        if np.any(hits.ravel()[peaks] == 0):
            raise InputError("evidence map: every peak must be a cell with hits")
        object.__setattr__(self, "dim", dim)
        object.__setattr__(self, "weights", _frozen(weights))
        object.__setattr__(self, "hits", _frozen(hits.astype(np.int64)))
        object.__setattr__(self, "peaks", _frozen(peaks.astype(np.int64)))
        object.__setattr__(self, "characteristic_vectors", _frozen(weights[peaks]))

    @property
    def n_features(self) -> int:
        """Dimension m of the feature vectors."""
        return int(self.weights.shape[1])

    @property
    def n_evidence(self) -> int:
        """Number of evidence items |ξ| (peaks)."""
        return int(self.peaks.shape[0])

    def winners(self, x: npt.ArrayLike) -> IntArray:
        """Winning cell (largest dot product) of each vector.

        Parameters
        ----------
        x : array_like of shape (n_vectors, n_features)
            Feature vectors; the answer does not depend on their length.

        Returns
        -------
        array of shape (n_vectors,) of int
            Flat cell indices.
        """
        return winners(_as_vectors(x, "X", self.n_features), self.weights)

    def classify(self, x: npt.ArrayLike) -> IntArray:
        """Evidence item of each vector: the characteristic vector of largest dot product.

        Parameters
        ----------
        x : array_like of shape (n_vectors, n_features)
            Feature vectors; the answer does not depend on their length.

        Returns
        -------
        array of shape (n_vectors,) of int
            Indices into :attr:`peaks` / :attr:`characteristic_vectors`, in [0, n_evidence).
        """
        return winners(_as_vectors(x, "X", self.n_features), self.characteristic_vectors)

    def to_arrays(self) -> tuple[dict[str, Any], dict[str, npt.NDArray[Any]]]:
        """The map as JSON-able scalars and numpy arrays, for a model file.

        Returns
        -------
        scalars : dict
            ``{"format": "introspect.EvidenceMap", "version": 1, "dim": int}``.
        arrays : dict
            ``{"weights": (dim², m) float64, "hits": (dim, dim) int64,
            "peaks": (n_evidence,) int64}`` (copies).

        Notes
        -----
        :meth:`from_arrays` inverts it exactly; the characteristic vectors are rebuilt as
        ``weights[peaks]``.
        """
        scalars: dict[str, Any] = {"format": MAP_FORMAT, "version": MAP_VERSION, "dim": self.dim}
        arrays: dict[str, npt.NDArray[Any]] = {
            "weights": np.array(self.weights),
            "hits": np.array(self.hits),
            "peaks": np.array(self.peaks),
        }
        return scalars, arrays

    @classmethod
    def from_arrays(
        cls, scalars: Mapping[str, Any], arrays: Mapping[str, npt.ArrayLike]
    ) -> EvidenceMap:
        """Rebuild a map written by :meth:`to_arrays`.

        Parameters
        ----------
        scalars : mapping
            The first value :meth:`to_arrays` returned (read back from JSON).
        arrays : mapping
            The second value (read back from an ``.npz``).

        Raises
        ------
        ModelFileError
            If entries are missing, the format or version is not ours, or the arrays are
            inconsistent.
        """
        missing = [k for k in ("format", "version", "dim") if k not in scalars]
        missing += [k for k in ("weights", "hits", "peaks") if k not in arrays]
        if missing:
            raise ModelFileError(f"evidence map: missing entries {missing} in the model file")
        if scalars["format"] != MAP_FORMAT or scalars["version"] != MAP_VERSION:
            raise ModelFileError(
                f"evidence map: expected format {MAP_FORMAT!r} version {MAP_VERSION}; got "
                f"{scalars['format']!r} version {scalars['version']!r}"
            )
        try:
            return cls(
                dim=int(scalars["dim"]),
                weights=np.asarray(arrays["weights"]),
                hits=np.asarray(arrays["hits"]),
                peaks=np.asarray(arrays["peaks"]),
            )
        except (InputError, TypeError, ValueError) as err:
            raise ModelFileError(f"corrupt evidence map in the model file: {err}") from err


# --------------------------------------------------------------------------------------
# the estimator


class KohonenMap:
    """Dot-product self-organising map whose hit-landscape peaks are the evidence items.

    Parameters
    ----------
    dim : int, default 30
        Side of the square grid (the paper: 15–45 tried, 25–30 best).
    n_passes : int, default 10
        Passes over the training vectors (ignored when ``n_updates`` is given).
    min_angle : float, "auto" or None, default "auto"
        Minimum pairwise angle, in degrees, between the initial cells (the paper's d);
        "auto" (or None) is :func:`auto_min_angle` (about 32° for 10 features, 49° for
        20 on a 30×30 map).
    radius0 : float, optional
        Neighbourhood radius σ at the start of training, in cells; default ``dim / 2``.
    radius_final : float, default 1.0
        Radius at the end; σ decays as a negative exponential from ``radius0``.
    neighbourhood : {"gaussian", "bubble"}, default "gaussian"
        Training neighbourhood (see :data:`NEIGHBOURHOODS`).
    shuffle_every : int or None, default 5
        Passes run in data (trajectory) order; a new random permutation of the vectors is
        drawn at the start of every ``shuffle_every``-th pass (passes 5, 10, ... by
        default) and kept until the next. ``None`` never shuffles; 1 shuffles every pass
        after the first.
    peak_exponent : float, default 1.0
        ν in the peak radius ⌈(H/C)^ν⌉; 1.0 is the paper's rule.
    peak_metric : {"chebyshev", "euclidean"}, default "chebyshev"
        Grid distance for peak selection (see :data:`PEAK_METRICS`).
    rate_floor : float, default 0.001
        Lower bound of MacQueen's learning rate 1/(1+n): lets cells frozen by the counts
        of the wide-neighbourhood phase still follow their inputs late in training.
    rate_counts : {"neighbourhood", "winner"}, default "neighbourhood"
        What n counts (see :data:`RATE_COUNTS`).
    n_updates : int, optional
        Length of the training in single-vector updates, instead of ``n_passes``
        whole passes: ``ceil(n_updates / n)`` passes, the last one cut short. The
        number of evidence items follows the number of updates, not the amount of
        data (docs/som.md), so a fixed budget gives the same map for the same
        behaviour however long the logs are.
    random_state : int, numpy.random.Generator or None
        Seed of the one generator used for the initial cells and the shuffles.

    Attributes
    ----------
    weights_ : array of shape (dim * dim, n_features)
        Trained cell vectors, unit length, row-major over the grid.
    hits_ : array of shape (dim, dim) of int
        Hit landscape: training vectors won per cell.
    peaks_ : array of shape (n_evidence,) of int
        Flat cell indices of the peaks, in selection order.
    characteristic_vectors_ : array of shape (n_evidence, n_features)
        ``weights_[peaks_]``, the evidence items ξ.
    map_ : EvidenceMap
        The frozen result (what a model file stores).
    quantization_error_ : float
        Mean angle in degrees between training vectors and their winners.
    topographic_error_ : float
        Share of training vectors whose two best cells are not grid neighbours.
    min_angle_ : float
        The minimum initial angle used, in degrees.
    radius0_ : float
        The initial radius used.
    n_features_in_ : int
        Dimension of the training vectors.

    Notes
    -----
    Training presents every vector once per pass. The winner is the cell of largest dot
    product; every cell within the truncated neighbourhood of the winner moves by
    ``w ← (w + a h x) / ‖w + a h x‖`` with ``a = max(1/(1+n), rate_floor)`` and n the
    cell's accumulated neighbourhood weight Σh (MacQueen's averaging law, the initial
    vector counting as one observation), so cells stay on the unit sphere. The radius σ
    of h decays as σ0 (σ_final/σ0)^(t/(T-1)) over the T = n_passes · n_vectors steps
    (or T = n_updates).

    References
    ----------
    Fox et al., AIJ 170(2), 2006, §3.1; T. Kohonen, *Self-Organizing Maps*, Springer.
    """

    def __init__(
        self,
        dim: int = 30,
        n_passes: int = 10,
        min_angle: float | str | None = "auto",
        radius0: float | None = None,
        neighbourhood: str = "gaussian",
        shuffle_every: int | None = 5,
        peak_exponent: float = 1.0,
        random_state: int | np.random.Generator | None = None,
        *,
        radius_final: float = 1.0,
        peak_metric: str = "chebyshev",
        rate_floor: float = 0.001,
        rate_counts: str = "neighbourhood",
        n_updates: int | None = None,
    ) -> None:
        self.dim = dim
        self.n_passes = n_passes
        self.min_angle = min_angle
        self.radius0 = radius0
        self.neighbourhood = neighbourhood
        self.shuffle_every = shuffle_every
        self.peak_exponent = peak_exponent
        self.random_state = random_state
        self.radius_final = radius_final
        self.peak_metric = peak_metric
        self.rate_floor = rate_floor
        self.rate_counts = rate_counts
        self.n_updates = n_updates

    # ---- validation -------------------------------------------------------------------

    def _check_params(self, n_features: int) -> tuple[int, float, float]:
        dim = self.dim
        if isinstance(dim, bool) or not isinstance(dim, int | np.integer) or dim < 2:
            raise ConfigError(f"dim must be an integer >= 2; got {dim!r}")
        dim = int(dim)
        n_passes = self.n_passes
        if isinstance(n_passes, bool) or not isinstance(n_passes, int | np.integer) or n_passes < 1:
            raise ConfigError(f"n_passes must be an integer >= 1; got {n_passes!r}")
        nu = self.n_updates
        if nu is not None and (
            isinstance(nu, bool) or not isinstance(nu, int | np.integer) or nu < 1
        ):
            raise ConfigError(f"n_updates must be an integer >= 1 or None; got {nu!r}")
        if self.neighbourhood not in NEIGHBOURHOODS:
            raise _name_error("neighbourhood", self.neighbourhood, NEIGHBOURHOODS)
        if self.peak_metric not in PEAK_METRICS:
            raise _name_error("peak metric", self.peak_metric, PEAK_METRICS)
        if self.rate_counts not in RATE_COUNTS:
            raise _name_error("rate_counts", self.rate_counts, RATE_COUNTS)
        se = self.shuffle_every
        if se is not None and (
            isinstance(se, bool) or not isinstance(se, int | np.integer) or se < 1
        ):
            raise ConfigError(f"shuffle_every must be an integer >= 1 or None; got {se!r}")
        pe = self.peak_exponent
        if not isinstance(pe, int | float) or not math.isfinite(pe) or pe < 0:
            raise ConfigError(f"peak_exponent must be a finite number >= 0; got {pe!r}")
        rf = self.rate_floor
        if not isinstance(rf, int | float) or not 0.0 <= rf <= 1.0:
            raise ConfigError(f"rate_floor must be a number in [0, 1]; got {rf!r}")
        if self.min_angle is None or isinstance(self.min_angle, str):
            if self.min_angle not in (None, "auto"):
                raise ConfigError(
                    f"min_angle must be 'auto' or degrees in [0, 180); got {self.min_angle!r}"
                )
            angle = auto_min_angle(dim, n_features)
        else:
            angle = _as_float(self.min_angle)
            if not 0.0 <= angle < 180.0:
                raise ConfigError(
                    f"min_angle must be 'auto' or degrees in [0, 180); got {self.min_angle!r}"
                )
        r0 = dim / 2.0 if self.radius0 is None else _as_float(self.radius0)
        r1 = _as_float(self.radius_final)
        if not (math.isfinite(r1) and r1 > 0):
            raise ConfigError(f"radius_final must be a number > 0; got {self.radius_final!r}")
        if not (math.isfinite(r0) and r0 >= r1):
            raise ConfigError(
                f"radius0 must be a number >= radius_final ({r1:g}); got {self.radius0!r}; "
                "the neighbourhood shrinks during training"
            )
        return dim, angle, r0

    # ---- fitting ----------------------------------------------------------------------

    def fit(
        self, X: npt.ArrayLike, progress: Callable[[int, int], object] | None = None
    ) -> KohonenMap:
        """Train the map on unit feature vectors, then build the landscape and its peaks.

        Parameters
        ----------
        X : array_like of shape (n_vectors, n_features)
            Feature vectors in data (trajectory) order, z-scored and of unit length.
        progress : callable, optional
            Called as ``progress(done_passes, n_passes)`` after each pass (the last one
            possibly partial when ``n_updates`` is set).

        Returns
        -------
        KohonenMap
            ``self``, fitted.

        Raises
        ------
        ConfigError
            For a bad hyperparameter or an infeasible ``min_angle``.
        InputError
            If ``X`` is not a finite 2-D array of unit rows.
        """
        x = _as_unit_vectors(X, "X")
        n, m = x.shape
        dim, angle, r0 = self._check_params(m)
        rng = np.random.default_rng(self.random_state)

        cells = initial_cells(dim, m, angle, rng)
        ut = np.ascontiguousarray(cells.T)
        sqnorm = np.empty(dim * dim, dtype=np.float64)
        _k.renormalise_all(ut, sqnorm)
        counts = np.zeros(dim * dim, dtype=np.float64)
        kind = NEIGHBOURHOODS[self.neighbourhood]
        total = int(self.n_passes) * n if self.n_updates is None else int(self.n_updates)
        n_passes = -(-total // n)
        order = np.arange(n, dtype=np.int64)
        se = self.shuffle_every
        for p in range(n_passes):
            if se is not None and p > 0 and p % int(se) == 0:
                order = rng.permutation(n).astype(np.int64)
            _k.train_pass(
                ut,
                sqnorm,
                counts,
                x,
                order[: total - p * n],
                p * n,
                total,
                r0,
                float(self.radius_final),
                kind,
                dim,
                float(self.rate_floor),
                RATE_COUNTS[self.rate_counts],
            )
            _k.renormalise_all(ut, sqnorm)
            if progress is not None:
                progress(p + 1, n_passes)

        weights = np.ascontiguousarray(ut.T)
        first, second, best = _best_two(x, weights)
        hits = np.bincount(first, minlength=dim * dim).astype(np.int64).reshape(dim, dim)
        peaks = select_peaks(hits, float(self.peak_exponent), self.peak_metric)
        self.map_ = EvidenceMap(dim=dim, weights=weights, hits=hits, peaks=peaks)
        self.weights_ = self.map_.weights
        self.hits_ = self.map_.hits
        self.peaks_ = self.map_.peaks
        self.characteristic_vectors_ = self.map_.characteristic_vectors
        self.quantization_error_ = _mean_angle(best)
        self.topographic_error_ = _share_not_adjacent(first, second, dim)
        self.min_angle_ = angle
        self.radius0_ = r0
        self.n_features_in_ = m
        return self

    # ---- use --------------------------------------------------------------------------

    def _fitted(self) -> EvidenceMap:
        try:
            return self.map_
        except AttributeError:
            raise NotFittedError(
                "this KohonenMap is not fitted yet; call fit(X) before winners/classify"
            ) from None

    def winners(self, X: npt.ArrayLike) -> IntArray:
        """Winning cell of each vector; see :meth:`EvidenceMap.winners`."""
        return self._fitted().winners(X)

    def classify(self, X: npt.ArrayLike) -> IntArray:
        """Evidence item of each vector; see :meth:`EvidenceMap.classify`."""
        return self._fitted().classify(X)
