"""Discrete hidden Markov models of behaviour: parameters, compiled kernels, EM, inference.

Parts (design §5-6, the paper's §3.3):

* :mod:`~introspect.hmm.params`: the :class:`HMMParams` value (π, δ, θ);
* :mod:`~introspect.hmm._kernels`: compiled one-sequence kernels (filter step, scaled
  forward/backward, E-step statistics, Viterbi), no validation;
* :mod:`~introspect.hmm.em`: Baum–Welch over many histories (:func:`baum_welch`);
* :mod:`~introspect.hmm.inference`: :func:`score`, :func:`decode`, :func:`posteriors`.

:func:`filter_start` and :func:`filter_step` are re-exported for the online monitor:
the batch forward pass is built from the same compiled steps.
"""

from __future__ import annotations

from ._kernels import filter_start, filter_step
from .em import EMResult, baum_welch
from .inference import Decoding, Posteriors, RowWeights, Score, decode, posteriors, score
from .params import HMMParams

__all__ = [
    "Decoding",
    "EMResult",
    "HMMParams",
    "Posteriors",
    "RowWeights",
    "Score",
    "baum_welch",
    "decode",
    "filter_start",
    "filter_step",
    "posteriors",
    "score",
]
