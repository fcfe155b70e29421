"""Evidence items by k-means: the baseline that replaces the Kohonen map (design §7 (b)).

:class:`KMeansEvidence` offers the part of :class:`~introspect.som.EvidenceMap` that the
rest of the pipeline uses (``n_evidence``, ``characteristic_vectors``, ``classify``), so
a model can swap the map for k-means with the same number of evidence items.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["KMeansEvidence", "fit_kmeans_evidence"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class KMeansEvidence:
    """k-means centroids, normalised to unit length, as evidence items."""

    characteristic_vectors: FloatArray

    @property
    def n_evidence(self) -> int:
        return int(self.characteristic_vectors.shape[0])

    def classify(self, x: FloatArray) -> IntArray:
        """Evidence item of each vector: the centroid of largest dot product."""
        return np.argmax(np.asarray(x) @ self.characteristic_vectors.T, axis=1).astype(np.int64)


def fit_kmeans_evidence(x: FloatArray, n_evidence: int, seed: int | None) -> KMeansEvidence:
    """Spherical-style k-means: Euclidean k-means on unit vectors, centroids renormalised."""
    from sklearn.cluster import KMeans

    k = max(1, min(n_evidence, x.shape[0]))
    km = KMeans(n_clusters=k, n_init=4, random_state=seed).fit(x)
    centres = km.cluster_centers_
    centres = centres / np.maximum(np.linalg.norm(centres, axis=1, keepdims=True), 1e-12)
    return KMeansEvidence(centres.astype(np.float64))
