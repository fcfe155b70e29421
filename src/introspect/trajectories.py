"""The ``Trajectories`` value: validated, immutable per-run arrays of time, raw features and labels.

This module holds only the value objects; reading and validating files lives in
:mod:`introspect.logs`. A trajectory is one execution of the task (the paper's
Definition 5): samples at a steady rate, each with the raw feature values, the
observer's label (``nomark`` where unlabelled) and, optionally, the ground truth used
only by evaluation.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import pandas as pd

from .labels import NOMARK, LabelSet

__all__ = ["Trajectories", "Trajectory"]

FloatArray = npt.NDArray[np.float64]
StrArray = npt.NDArray[np.str_]


def _frozen(array: npt.NDArray[np.generic]) -> npt.NDArray[np.generic]:
    out = np.array(array, copy=True)
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class Trajectory:
    """One run: ``n`` samples of ``k`` raw features.

    Attributes
    ----------
    id : str
        The run's id (the ``trajectory`` column).
    t : array of shape (n,)
        Sample times in seconds, strictly increasing.
    raw : array of shape (n, k)
        Raw feature values, finite.
    labels : array of shape (n,) of str
        The observer's label per sample; ``"nomark"`` where unlabelled.
    truth : array of shape (n,) of str, or None
        Ground-truth behaviour per sample, if the log has it.
    """

    id: str
    t: FloatArray
    raw: FloatArray
    labels: StrArray
    truth: StrArray | None = None

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=np.float64)
        raw = np.asarray(self.raw, dtype=np.float64)
        labels = np.asarray(self.labels, dtype=np.str_)
        if raw.ndim != 2 or t.ndim != 1 or raw.shape[0] != t.shape[0]:
            raise ValueError(
                f"trajectory {self.id!r}: t must be (n,) and raw (n, k); got {t.shape}, {raw.shape}"
            )
        if labels.shape != t.shape:
            raise ValueError(f"trajectory {self.id!r}: labels must be (n,); got {labels.shape}")
        object.__setattr__(self, "t", _frozen(t))
        object.__setattr__(self, "raw", _frozen(raw))
        object.__setattr__(self, "labels", _frozen(labels))
        if self.truth is not None:
            truth = np.asarray(self.truth, dtype=np.str_)
            if truth.shape != t.shape:
                raise ValueError(f"trajectory {self.id!r}: truth must be (n,); got {truth.shape}")
            object.__setattr__(self, "truth", _frozen(truth))

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first to the last sample."""
        return float(self.t[-1] - self.t[0]) if len(self) else 0.0


@dataclass(frozen=True, eq=False)
class Trajectories:
    """An immutable, ordered set of runs sharing the same raw columns and label set.

    Attributes
    ----------
    runs : tuple of Trajectory
    columns : tuple of str
        Names of the raw feature columns, in the order of ``Trajectory.raw``.
    label_set : LabelSet
    rate_hz : float
        The steady sampling rate of every run.
    """

    runs: tuple[Trajectory, ...]
    columns: tuple[str, ...]
    label_set: LabelSet
    rate_hz: float = 5.0
    _by_id: dict[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "runs", tuple(self.runs))
        object.__setattr__(self, "columns", tuple(self.columns))
        ids = [r.id for r in self.runs]
        if len(set(ids)) != len(ids):
            raise ValueError("trajectory ids must be unique")
        for run in self.runs:
            if run.raw.shape[1] != len(self.columns):
                raise ValueError(
                    f"trajectory {run.id!r} has {run.raw.shape[1]} raw columns, "
                    f"expected {len(self.columns)}"
                )
        object.__setattr__(self, "_by_id", {r.id: i for i, r in enumerate(self.runs)})

    def __len__(self) -> int:
        return len(self.runs)

    def __iter__(self) -> Iterator[Trajectory]:
        return iter(self.runs)

    def __getitem__(self, key: int | str) -> Trajectory:
        if isinstance(key, str):
            return self.runs[self._by_id[key]]
        return self.runs[key]

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(r.id for r in self.runs)

    @property
    def n_samples(self) -> int:
        return sum(len(r) for r in self.runs)

    @property
    def has_truth(self) -> bool:
        return bool(self.runs) and all(r.truth is not None for r in self.runs)

    def subset(self, ids: Sequence[str] | Sequence[int]) -> Trajectories:
        """The runs named (by id or position), in the order given."""
        return Trajectories(tuple(self[i] for i in ids), self.columns, self.label_set, self.rate_hz)

    def column(self, name: str) -> int:
        """Index of raw column ``name`` in ``Trajectory.raw``."""
        return self.columns.index(name)

    def to_frame(self) -> pd.DataFrame:
        """The long-format table of the input contract (design §2)."""
        parts = []
        for run in self.runs:
            part = pd.DataFrame(run.raw, columns=list(self.columns))
            part.insert(0, "t", run.t)
            part.insert(0, "trajectory", run.id)
            part["label"] = np.where(run.labels == NOMARK, "", run.labels)
            if run.truth is not None:
                part["truth"] = run.truth
            parts.append(part)
        if not parts:
            return pd.DataFrame(columns=["trajectory", "t", *self.columns, "label"])
        return pd.concat(parts, ignore_index=True)
