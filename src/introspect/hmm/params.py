"""The ``HMMParams`` value: the numbers of a discrete HMM λ = (π, δ, θ) over states Ψ.

Only the value and its invariants live here (shapes, finiteness, non-negativity,
stochastic rows, read-only arrays). Building an initial model is the code book's job
(:mod:`introspect.codebook`); learning is :mod:`introspect.hmm.em`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..errors import ModelError

__all__ = ["ROW_SUM_TOL", "HMMParams"]

FloatArray = npt.NDArray[np.float64]

ROW_SUM_TOL = 1e-8
"""How far from 1 a probability row may sum (absolute)."""


def _checked(name: str, value: object, ndim: int) -> FloatArray:
    try:
        array = np.array(value, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as err:
        raise ModelError(f"{name} must be an array of probabilities; got {value!r}") from err
    if array.ndim != ndim:
        raise ModelError(
            f"{name} must be a {ndim}-D array; got shape {array.shape}. "
            "Pass startprob as (N,), transmat as (N, N) and emissionprob as (N, M)."
        )
    if array.size == 0:
        raise ModelError(
            f"{name} is empty (shape {array.shape}); an HMM needs at least one state and "
            "one evidence item"
        )
    if not np.all(np.isfinite(array)):
        raise ModelError(f"{name} must be finite; it holds NaN or inf")
    if np.any(array < 0):
        where = tuple(int(i) for i in np.argwhere(array < 0)[0])
        raise ModelError(f"{name} must be non-negative; got {array[where]!r} at index {where}")
    sums = array.sum(axis=-1)
    bad = np.abs(sums - 1.0) > ROW_SUM_TOL
    if np.any(bad):
        if ndim == 1:
            raise ModelError(f"{name} must sum to 1; it sums to {float(sums)!r}. Normalise it.")
        row = int(np.flatnonzero(bad)[0])
        raise ModelError(
            f"every row of {name} must sum to 1; row {row} sums to {float(sums[row])!r} "
            f"({int(bad.sum())} bad rows). Normalise the rows."
        )
    array.flags.writeable = False
    return array


@dataclass(frozen=True, eq=False)
class HMMParams:
    """The parameters of a discrete hidden Markov model.

    Arrays are copied, checked and made read-only on construction; build a changed
    model with :func:`dataclasses.replace`.

    Parameters
    ----------
    startprob : array of shape (n_states,)
        π: the probability of each state at the first step.
    transmat : array of shape (n_states, n_states)
        δ: ``transmat[i, j] = P(q_{t+1} = j | q_t = i)``; rows sum to 1.
    emissionprob : array of shape (n_states, n_symbols)
        θ: ``emissionprob[s, k] = P(e_t = k | q_t = s)`` for evidence item ``k``;
        rows sum to 1.

    Raises
    ------
    ModelError
        If a shape disagrees, a value is negative or not finite, or a row does not
        sum to 1 within :data:`ROW_SUM_TOL`.
    """

    startprob: FloatArray
    transmat: FloatArray
    emissionprob: FloatArray

    def __post_init__(self) -> None:
        startprob = _checked("startprob", self.startprob, 1)
        transmat = _checked("transmat", self.transmat, 2)
        emissionprob = _checked("emissionprob", self.emissionprob, 2)
        n = startprob.shape[0]
        if transmat.shape != (n, n):
            raise ModelError(
                f"transmat must have shape ({n}, {n}) to match startprob's {n} states; "
                f"got {transmat.shape}"
            )
        if emissionprob.shape[0] != n:
            raise ModelError(
                f"emissionprob must have shape ({n}, n_symbols) to match "
                f"startprob's {n} states; got {emissionprob.shape}"
            )
        object.__setattr__(self, "startprob", startprob)
        object.__setattr__(self, "transmat", transmat)
        object.__setattr__(self, "emissionprob", emissionprob)

    @property
    def n_states(self) -> int:
        """Number of hidden states N (|Ψ|)."""
        return int(self.startprob.shape[0])

    @property
    def n_symbols(self) -> int:
        """Number of evidence items M (|ξ|, supplementary observations included)."""
        return int(self.emissionprob.shape[1])

    def equals(self, other: HMMParams) -> bool:
        """Whether every array of ``other`` is exactly equal to this one's."""
        return (
            np.array_equal(self.startprob, other.startprob)
            and np.array_equal(self.transmat, other.transmat)
            and np.array_equal(self.emissionprob, other.emissionprob)
        )
