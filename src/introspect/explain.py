"""Explanation tables: one row per window, and the segments of constant explained behaviour.

:meth:`BehaviourModel.explain` gives :class:`~introspect.model.Explanation` values; this
module turns them into the tables the ``explain`` command writes and into a one-line
account per run. No printing here.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from .model import Explanation

__all__ = ["run_summary", "segments_table", "windows_table"]


def windows_table(explanations: Sequence[Explanation]) -> pd.DataFrame:
    """One row per window: trajectory, t, state, label, interpreted_label, probabilities."""
    parts = []
    for e in explanations:
        parts.append(
            pd.DataFrame(
                {
                    "trajectory": e.id,
                    "t": e.times,
                    "evidence": e.evidence,
                    "state": np.array(e.state_names)[e.states],
                    "label": e.labels,
                    "interpreted_label": e.interpreted_labels,
                    "filtered_probability": e.filtered_probability,
                    "smoothed_probability": e.smoothed_probability,
                }
            )
        )
    if not parts:
        columns = ["trajectory", "t", "evidence", "state", "label", "interpreted_label"]
        return pd.DataFrame(columns=[*columns, "filtered_probability", "smoothed_probability"])
    return pd.concat(parts, ignore_index=True)


def _runs_of(values: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index pairs of maximal runs of equal values."""
    if values.shape[0] == 0:
        return []
    change = np.flatnonzero(values[1:] != values[:-1]) + 1
    starts = np.concatenate([[0], change])
    stops = np.concatenate([change, [values.shape[0]]])
    return list(zip(starts.tolist(), stops.tolist(), strict=True))


def segments_table(
    explanations: Sequence[Explanation], *, interpreted: bool = True
) -> pd.DataFrame:
    """Maximal segments of one explained label: trajectory, start, end, label, windows.

    ``start`` and ``end`` are the times of the segment's first and last windows.
    """
    rows = []
    for e in explanations:
        labels = e.interpreted_labels if interpreted else e.labels
        for a, b in _runs_of(labels):
            rows.append(
                {
                    "trajectory": e.id,
                    "start": float(e.times[a]),
                    "end": float(e.times[b - 1]),
                    "label": str(labels[a]),
                    "windows": b - a,
                }
            )
    return pd.DataFrame(rows, columns=["trajectory", "start", "end", "label", "windows"])


def run_summary(e: Explanation, *, interpreted: bool = True) -> str:
    """A one-line account of a run: its behaviours in order, with durations."""
    labels = e.interpreted_labels if interpreted else e.labels
    if len(e) == 0:
        return f"{e.id}: no windows"
    step = float(np.median(np.diff(e.times))) if len(e) > 1 else 0.0
    pieces = []
    for a, b in _runs_of(labels):
        pieces.append(f"{labels[a]} {(b - a) * step:.1f}s")
    shown = (
        pieces if len(pieces) <= 8 else [*pieces[:4], f"… {len(pieces) - 6} more …", *pieces[-2:]]
    )
    return (
        f"{e.id} ({e.times[-1] - e.times[0]:.0f} s, log L {e.log_likelihood:.1f}): "
        + " → ".join(shown)
    )
