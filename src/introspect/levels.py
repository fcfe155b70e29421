"""Field levels: each window observed once per feature field, beside its evidence item.

The paper observes a window through one evidence item, the map cell its feature vector
falls nearest. Tens of items cannot hold what the vector says: even a supervised HMM
over the items stays near 0.71 held-out accuracy on the default set, where a classifier
on the vectors reaches 0.90 (docs/quality.md §1). Here every window is also observed
through its *level* in each field: the quantile bin of the field's z-score among the
training windows (``n_levels`` bins of equal share). Each state has a distribution over
each field's levels, learned by EM with the rest of λ
(:func:`~introspect.hmm.em.baum_welch_channels`), and a window's frame likelihood is
the tempered product ``(θ_s(e)^a · Π_f φ_{f,s}(level_f))^w``. The fields of a window
are far from independent given the state, so ``w < 1`` tempers the product; ``a``
weighs the item against the levels. docs/quality.md §7 measures the settings.

The levels are task-independent: they read only the z-scores the feature extractor
already computes.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from .errors import ConfigError, InputError
from .features import shared_value
from .hmm._kernels import product_frames_into

__all__ = ["FieldLevels", "level_codes", "level_edges", "wrap_codes"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

_FEW_ROWS = 256
"""Up to this many rows, codes are found by one whole-array operation (the monitor's
per-update cost); above it, field by field (memory)."""


def level_edges(zscores: FloatArray, n_levels: int) -> FloatArray:
    """Inner edges of ``n_levels`` equal-share bins of each field, shape (n_fields, L - 1).

    The training windows' quantiles; a field with many equal values (a count) gets
    repeated edges, and the levels between them stay empty.
    """
    if isinstance(n_levels, bool) or not isinstance(n_levels, int) or n_levels < 2:
        raise ConfigError(f"field_levels must be 0 (off) or an integer >= 2; got {n_levels!r}")
    z = np.asarray(zscores, dtype=np.float64)
    if z.ndim != 2 or z.shape[0] == 0:
        raise InputError(f"level edges need a (windows, fields) array; got shape {z.shape}")
    share = np.linspace(0.0, 1.0, n_levels + 1)[1:-1]
    edges: FloatArray = shared_value(
        "level edges", zscores, (n_levels,), lambda: np.quantile(z, share, axis=0).T.copy()
    )
    return edges


def level_codes(zscores: FloatArray, edges: FloatArray) -> IntArray:
    """The level of every window in every field, shape (n_windows, n_fields), in [0, L).

    Within :func:`~introspect.features.shared_windows`, the codes of the same z-score
    array under equal edges are made once (read-only).
    """
    z = np.asarray(zscores, dtype=np.float64)
    if z.shape[0] <= _FEW_ROWS:  # the monitor's few windows per update: one array operation
        few: IntArray = (z[:, :, None] >= edges[None, :, :]).sum(axis=2, dtype=np.int64)
        return few

    def make() -> IntArray:
        codes = np.empty(z.shape, dtype=np.int64)
        for f in range(edges.shape[0]):
            codes[:, f] = np.searchsorted(edges[f], z[:, f], side="right")
        return codes

    key = (edges.shape, edges.tobytes())
    codes: IntArray = shared_value("level codes", zscores, key, make)
    return codes


def wrap_codes(codes: IntArray, lengths: IntArray) -> IntArray:
    """Codes of wrapped histories: a row of -1 for each history's e_start and e_end."""
    n_fields = codes.shape[1]
    out = np.full((codes.shape[0] + 2 * lengths.shape[0], n_fields), -1, dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    for k in range(lengths.shape[0]):
        a, b = int(offsets[k]), int(offsets[k + 1])
        out[a + 2 * k + 1 : b + 2 * k + 1] = codes[a:b]
    return out


@dataclass(frozen=True, eq=False)
class FieldLevels:
    """What a model learned about its windows' field levels.

    Attributes
    ----------
    edges : array of shape (n_fields, L - 1)
        Inner bin edges in z-score units (:func:`level_edges`).
    emissionprob : array of shape (n_fields, N, L)
        ``φ_{f,s}(l)``: each state's distribution over each field's levels.
    weight : float
        ``w``, the exponent of the whole product.
    item_weight : float
        ``a``, the exponent of the evidence item's θ inside it.
    """

    edges: FloatArray
    emissionprob: FloatArray
    weight: float
    item_weight: float

    @property
    def n_levels(self) -> int:
        return int(self.emissionprob.shape[2])

    def codes(self, zscores: FloatArray) -> IntArray:
        """Levels of windows given their z-scores (unwrapped)."""
        return level_codes(zscores, self.edges)

    def item_factors(self, emission_t: FloatArray) -> FloatArray:
        """``θ^(w·a - 1)`` of every item and state, (M, N); 1 where θ is 0.

        The item's share of :meth:`frame_weights` for the table ``emission_t`` (θ
        transposed, (M, N)); a caller that weighs many batches under one θ (the
        monitor) computes it once.
        """
        possible = emission_t > 0
        factors: FloatArray = np.ones(emission_t.shape)
        np.power(emission_t, self.weight * self.item_weight - 1.0, out=factors, where=possible)
        return factors

    def frame_weights(
        self,
        emission_t: FloatArray,
        symbols: IntArray,
        codes: IntArray,
        item_factors: FloatArray | None = None,
    ) -> FloatArray:
        """Factors that turn θ-frames into this model's frames, shape (T, N).

        Row t is for the θ-frame ``emission_t[symbols[t]]`` (``emission_t`` is θ
        transposed, (M, N)) and the levels ``codes[t]`` (-1 rows are e_start/e_end).
        Multiplying the θ-frames by the result gives ``(θ^a Π_f φ_f)^w``
        (:func:`~introspect.hmm.em.channel_log_frames`), so the inference functions,
        which take θ and multiplicative weights, see this model's frames. Where θ is 0
        the factor is 1 (the frame stays 0). A product of table rows, as EM builds its
        frames (:func:`~introspect.hmm._kernels.product_frames_into`).
        """
        symbols = np.asarray(symbols, dtype=np.int64)
        codes = np.asarray(codes, dtype=np.int64)
        if item_factors is None:
            item_factors = self.item_factors(emission_t)
        n_rows = symbols.shape[0]
        out = np.empty((n_rows, emission_t.shape[1]))
        product_frames_into(
            item_factors, symbols, self._powered_levels, codes, np.ones((1, out.shape[1])),
            np.zeros(n_rows, dtype=np.int64), np.arange(n_rows, dtype=np.int64), out,
        )  # fmt: skip
        return out

    @cached_property
    def _powered_levels(self) -> FloatArray:
        """``φ^w`` as (n_fields, L, N): one contiguous row per (field, level)."""
        table: FloatArray = np.ascontiguousarray(
            (self.emissionprob**self.weight).transpose(0, 2, 1)
        )
        return table
