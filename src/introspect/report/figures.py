"""The report's figures: each function draws one matplotlib ``Figure`` (Agg canvas, never shown).

Figures use the colours of :func:`~.colours.label_colours` throughout, so a label has one
colour in every panel. :func:`to_png` renders a figure to PNG bytes without touching
matplotlib's global state (no pyplot, no backend switch). The figures:

* :func:`overview_figure`: the training log-likelihood per EM iteration;
* :func:`data_figure`: run durations by outcome and the share of each label;
* :func:`landscape_figure`: the hit landscape with the selected peaks (the paper's
  Fig. 6) and the U-matrix;
* :func:`state_graph_figure`: the learned states grouped by label with their
  transitions (the paper's Fig. 1);
* :func:`code_book_figure` and :func:`characteristic_figure`: the code book θ and the
  characteristic vector of each evidence item;
* :func:`run_figure`: one run's truth, observer labels and explanation over time, and
  its path coloured by explained behaviour with the laser-seen obstacles (the paper's
  Fig. 9);
* :func:`confusion_figure` and :func:`sweep_figure`: the held-out evaluation (the
  sweep is the paper's Fig. 19).
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import PowerNorm
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import FancyBboxPatch, Patch

from ..codebook import END, START, StateSpace
from ..labels import NOMARK
from ..model import BehaviourModel, Explanation
from ..som import EvidenceMap
from ..trajectories import Trajectory
from .analysis import (
    NOT_EXPLAINED,
    SUCCESS,
    Edge,
    RunsSummary,
    sample_labels,
    state_groups,
    transition_edges,
    u_matrix,
)
from .colours import SUPPLEMENTARY, text_colour

__all__ = [
    "characteristic_figure",
    "code_book_figure",
    "confusion_figure",
    "data_figure",
    "landscape_figure",
    "overview_figure",
    "run_figure",
    "state_graph_figure",
    "sweep_figure",
    "to_png",
]

FloatArray = npt.NDArray[np.float64]

_SUCCESS_COLOUR = "#4c9a6a"
_EDGE_GREY = "#555555"
_FONT = 8


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def to_png(fig: Figure, dpi: int = 96) -> bytes:
    """The figure as PNG bytes (no date or software metadata, so the bytes are reproducible)."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi, metadata={"Software": None})
    return buffer.getvalue()


def _colour(colours: Mapping[str, str], label: str) -> str:
    return colours.get(label, "#999999")


def _legend_handles(colours: Mapping[str, str], labels: Sequence[str]) -> list[Patch]:
    return [
        Patch(facecolor=_colour(colours, lab), edgecolor="0.3", linewidth=0.5, label=lab)
        for lab in labels
    ]


# ------------------------------------------------------------------------------ overview


def overview_figure(log_likelihoods: Sequence[float]) -> Figure:
    """Training log-likelihood of the wrapped histories after each Baum–Welch iteration."""
    fig = _figure(4.6, 2.4)
    ax = fig.add_subplot()
    values = np.asarray(log_likelihoods, dtype=np.float64)
    ax.plot(np.arange(1, values.size + 1), values, marker="o", ms=3, lw=1.2, c="#1f4e79")
    ax.set_xlabel("EM iteration", fontsize=_FONT)
    ax.set_ylabel("log-likelihood", fontsize=_FONT)
    ax.set_title("Baum–Welch on the training histories", fontsize=_FONT + 1)
    ax.tick_params(labelsize=_FONT - 1)
    ax.grid(alpha=0.3)
    return fig


# ------------------------------------------------------------------------------ data


def data_figure(summary: RunsSummary, colours: Mapping[str, str]) -> Figure:
    """Run durations coloured by outcome, and the share of samples per label.

    Left: one bar per run, in log order. Right: the share of all samples per label in
    the truth (solid, when present) and among the observer's marks (hatched; ``nomark``
    left out, its share is the label coverage's complement).
    """
    fig = _figure(11.0, 3.2)
    left, right = fig.subplots(1, 2, width_ratios=[1.5, 1.0])
    outcomes = summary.outcomes
    bar_colours = [
        _SUCCESS_COLOUR
        if outcomes is None or outcomes[k] == SUCCESS
        else _colour(colours, outcomes[k])
        for k in range(summary.n_runs)
    ]
    left.bar(np.arange(summary.n_runs), summary.durations, color=bar_colours, width=0.8)
    left.set_xlabel("run (log order)", fontsize=_FONT)
    left.set_ylabel("duration (s)", fontsize=_FONT)
    left.set_xlim(-0.6, summary.n_runs - 0.4)
    if summary.n_runs <= 30:
        left.set_xticks(np.arange(summary.n_runs), summary.ids, rotation=90, fontsize=_FONT - 2)
    left.tick_params(labelsize=_FONT - 1)
    counts = summary.outcome_counts()
    if counts is not None:
        handles = [
            Patch(
                facecolor=_SUCCESS_COLOUR if name == SUCCESS else _colour(colours, name),
                label=f"{name} ({n})",
            )
            for name, n in counts.items()
        ]
        left.legend(
            handles=handles, fontsize=_FONT - 1, frameon=False, loc="upper left", ncols=len(handles)
        )
        left.set_ylim(0, 1.2 * float(summary.durations.max()))
    left.set_title("run durations by outcome", fontsize=_FONT + 1)

    names = [n for n in summary.observer_shares if n != NOMARK]
    if summary.truth_shares is not None:
        names += [n for n in summary.truth_shares if n not in names and n != NOMARK]
    y = np.arange(len(names))
    height = 0.38 if summary.truth_shares is not None else 0.7
    observer = [summary.observer_shares.get(n, 0.0) for n in names]
    face = [_colour(colours, n) for n in names]
    if summary.truth_shares is not None:
        truth = [summary.truth_shares.get(n, 0.0) for n in names]
        right.barh(y - height / 2, truth, height, color=face, label="truth")
        right.barh(
            y + height / 2,
            observer,
            height,
            color=face,
            alpha=0.45,
            hatch="///",
            edgecolor="0.3",
            linewidth=0.3,
            label="observer marks",
        )
        right.legend(fontsize=_FONT - 1, frameon=False, loc="lower right")
    else:
        right.barh(y, observer, height, color=face, label="observer marks")
    right.set_yticks(y, names, fontsize=_FONT - 1)
    right.invert_yaxis()
    right.set_xlabel("share of all samples", fontsize=_FONT)
    right.tick_params(labelsize=_FONT - 1)
    right.set_title(
        f"labels (observer marked {summary.label_coverage:.1%} of the samples)", fontsize=_FONT + 1
    )
    return fig


# ------------------------------------------------------------------------------ the map


def landscape_figure(evidence_map: EvidenceMap) -> Figure:
    """The hit landscape in 3-D and from above with the peaks, and the U-matrix.

    Peaks are numbered by their evidence item (ξ index = selection order).
    """
    dim = evidence_map.dim
    hits = np.asarray(evidence_map.hits, dtype=np.float64)
    peaks = np.asarray(evidence_map.peaks)
    rows, cols = peaks // dim, peaks % dim
    umat = u_matrix(evidence_map.weights, dim)

    fig = _figure(14.0, 4.4)
    grid = fig.add_gridspec(1, 3, width_ratios=[1.15, 1.0, 1.0])
    ax3 = fig.add_subplot(grid[0], projection="3d")
    jj, ii = np.meshgrid(np.arange(dim), np.arange(dim))
    ax3.plot_surface(jj, ii, hits, cmap="viridis", linewidth=0, antialiased=True, alpha=0.9)
    ax3.scatter(cols, rows, hits[rows, cols], c="#d62728", s=14, depthshade=False)
    ax3.set_xlabel("column", fontsize=_FONT - 1)
    ax3.set_ylabel("row", fontsize=_FONT - 1)
    ax3.set_zlabel("hits", fontsize=_FONT - 1)
    ax3.tick_params(labelsize=_FONT - 2)
    ax3.view_init(elev=38, azim=-60)
    ax3.set_title(f"hit landscape, {dim}×{dim} map", fontsize=_FONT + 1)

    def marks(ax: Any) -> None:
        ax.scatter(cols, rows, s=70, facecolors="none", edgecolors="white", linewidths=1.6)
        ax.scatter(cols, rows, s=70, facecolors="none", edgecolors="#d62728", linewidths=0.8)
        fontsize = _FONT - 1 if dim <= 30 else _FONT - 2
        for e, (r, c) in enumerate(zip(rows, cols, strict=True)):
            ax.annotate(
                str(e),
                (c, r),
                xytext=(4, 4),
                textcoords="offset points",
                fontsize=fontsize,
                color="white",
                fontweight="bold",
                path_effects=_outline(),
            )
        ax.set_xlabel("column", fontsize=_FONT)
        ax.set_ylabel("row", fontsize=_FONT)
        ax.tick_params(labelsize=_FONT - 1)

    ax = fig.add_subplot(grid[1])
    image = ax.imshow(
        hits, cmap="viridis", origin="upper", interpolation="nearest", norm=PowerNorm(0.5)
    )
    bar = fig.colorbar(image, ax=ax, shrink=0.85)
    bar.ax.tick_params(labelsize=_FONT - 1)
    bar.set_label("hits (square-root scale)", fontsize=_FONT - 1)
    marks(ax)
    ax.set_title(f"hits per cell and the {peaks.size} peaks (evidence items ξ)", fontsize=_FONT + 1)

    ax = fig.add_subplot(grid[2])
    image = ax.imshow(umat, cmap="bone_r", origin="upper", interpolation="nearest")
    bar = fig.colorbar(image, ax=ax, shrink=0.85)
    bar.ax.tick_params(labelsize=_FONT - 1)
    bar.set_label("degrees", fontsize=_FONT - 1)
    marks(ax)
    ax.set_title("U-matrix: mean angle to the neighbouring cells", fontsize=_FONT + 1)
    return fig


def _outline() -> list[Any]:
    from matplotlib import patheffects

    return [patheffects.withStroke(linewidth=1.8, foreground="black")]


# ------------------------------------------------------------------------------ states


def state_graph_figure(
    model: BehaviourModel, colours: Mapping[str, str], threshold: float = 0.2
) -> Figure:
    """The learned states, grouped and coloured by label, with their main transitions.

    Layout: :func:`networkx.multipartite_layout` with one layer per label group
    (:func:`~.analysis.state_groups`, s_start on the left, s_end on the right). Each node
    shows its substate number inside and δ(s, s) below; an edge i → j is drawn when it
    takes at least ``threshold`` of i's exits (:func:`~.analysis.transition_edges`),
    labelled with δ(i, j) and drawn wider the larger its exit share.
    """
    space = model.state_space_
    transmat = np.asarray(model.params_.transmat)
    groups = state_groups(space)
    edges = transition_edges(transmat, threshold)
    graph = _StateGraph(space, groups, edges, colours)
    widest = max(len(states) for _, states in groups)
    fig = _figure(max(7.0, 1.1 * len(groups) + 1.0), max(3.6, 0.7 * widest + 1.6))
    ax = fig.add_subplot()
    ax.set_axis_off()
    graph.draw_groups(ax)
    graph.draw_states(ax, transmat)
    graph.draw_transitions(ax)
    xs, ys = graph.xs, graph.ys
    ax.set_xlim(xs.min() - 0.6 * graph.column, xs.max() + 0.6 * graph.column)
    ax.set_ylim(ys.min() - 0.9 * graph.row, ys.max() + 0.9 * graph.row)
    ax.set_title(
        f"{space.n_states - 2} states (+ s_start, s_end); edges taking ≥ {threshold:.0%} "
        "of a state's exits, labelled δ(i, j); ↺ = δ(s, s)",
        fontsize=_FONT + 3,
    )
    return fig


class _StateGraph:
    """The state graph's layout, and the steps that draw its groups, states and edges."""

    NODE_SIZE = 480
    EDGE_STYLE = "arc3,rad=0.18"

    def __init__(
        self,
        space: StateSpace,
        groups: list[tuple[str, list[int]]],
        edges: list[Edge],
        colours: Mapping[str, str],
    ) -> None:
        import networkx as nx

        self.space, self.groups, self.edges, self.colours = space, groups, edges, colours
        self.graph = nx.DiGraph()
        for layer, (_, states) in enumerate(groups):
            for s in states:
                self.graph.add_node(s, layer=layer)
        for edge in edges:
            self.graph.add_edge(edge.source, edge.target)
        self.pos = nx.multipartite_layout(self.graph, subset_key="layer", align="vertical")
        self.xs = np.array([p[0] for p in self.pos.values()])
        self.ys = np.array([p[1] for p in self.pos.values()])
        # the spacing of the layers (column) and of the states in a layer (row)
        self.column = (float(np.ptp(self.xs)) or 1.0) / max(len(groups) - 1, 1)
        widest = max(len(states) for _, states in groups)
        self.row = float(np.ptp(self.ys)) / max(widest - 1, 1) if widest > 1 else self.column

    def colour_of(self, s: int) -> str:
        ab = int(self.space.ab[s])
        return _colour(self.colours, SUPPLEMENTARY if ab < 0 else self.space.label_set.all[ab])

    def draw_groups(self, ax: Any) -> None:
        """A rounded box in the label's colour around each label's states, named above."""
        pad_x, pad_y = 0.32 * self.column, 0.42 * self.row
        for name, states in self.groups:
            gx = [self.pos[s][0] for s in states]
            gy = [self.pos[s][1] for s in states]
            face = _colour(self.colours, SUPPLEMENTARY if name in (START, END) else name)
            ax.add_patch(
                FancyBboxPatch(
                    (min(gx) - pad_x, min(gy) - pad_y),
                    max(gx) - min(gx) + 2 * pad_x,
                    max(gy) - min(gy) + 2 * pad_y,
                    boxstyle=f"round,pad=0,rounding_size={0.15 * self.column}",
                    facecolor=face,
                    alpha=0.18,
                    edgecolor=face if name not in (START, END) else "0.6",
                    linewidth=1.0,
                    zorder=0,
                )
            )
            ax.text(
                float(np.mean(gx)),
                max(gy) + pad_y + 0.05 * self.row,
                name,
                ha="center",
                va="bottom",
                fontsize=_FONT + 2,
                fontweight="bold",
                color="0.15",
            )

    def draw_states(self, ax: Any, transmat: FloatArray) -> None:
        """The nodes, each with its substate number inside and δ(s, s) below."""
        import networkx as nx

        nodelist = list(self.graph.nodes)
        nx.draw_networkx_nodes(
            self.graph,
            self.pos,
            nodelist=nodelist,
            node_color=[self.colour_of(s) for s in nodelist],
            edgecolors="0.15",
            linewidths=0.8,
            node_size=self.NODE_SIZE,
            ax=ax,
        )
        first, last = 0, self.space.n_states - 1
        for s in nodelist:
            x, y = self.pos[s]
            name = self.space.names[s]
            if s in (first, last):
                inside = "start" if s == first else "end"
            else:
                inside = name.rpartition(".")[2] if "." in name else ""  # substate number
            ax.text(
                x,
                y,
                inside,
                ha="center",
                va="center",
                fontsize=_FONT,
                color=text_colour(self.colour_of(s)),
                zorder=5,
            )
            if s not in (first, last):
                ax.text(
                    x,
                    y - 0.3 * self.row,
                    f"↺{transmat[s, s]:.2f}",
                    ha="center",
                    va="top",
                    fontsize=_FONT - 1,
                    color="0.25",
                    zorder=5,
                )

    def draw_transitions(self, ax: Any) -> None:
        """The edges, wider the larger their exit share, each labelled with δ(i, j)."""
        import networkx as nx

        edges = self.edges
        if not edges:
            return
        nx.draw_networkx_edges(
            self.graph,
            self.pos,
            edgelist=[(e.source, e.target) for e in edges],
            width=[0.6 + 2.4 * e.share for e in edges],
            edge_color=[
                _EDGE_GREY if self.space.ab[e.source] < 0 else self.colour_of(e.source)
                for e in edges
            ],
            alpha=0.75,
            arrows=True,
            arrowstyle="-|>",
            arrowsize=10,
            node_size=self.NODE_SIZE,
            connectionstyle=self.EDGE_STYLE,
            ax=ax,
        )
        nx.draw_networkx_edge_labels(
            self.graph,
            self.pos,
            edge_labels={(e.source, e.target): f"{e.probability:.2f}" for e in edges},
            font_size=_FONT - 1,
            label_pos=0.45,
            connectionstyle=self.EDGE_STYLE,
            node_size=self.NODE_SIZE,
            bbox={"boxstyle": "round,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.8},
            ax=ax,
        )


def code_book_figure(model: BehaviourModel, colours: Mapping[str, str]) -> Figure:
    """The code book: θ_s(e) = |V_e^s| / |V^s| per label (rows) and evidence item (columns).

    Cells are annotated with the counts |V_e^s| when there are at most 40 items.
    """
    space = model.state_space_
    counts = np.asarray(space.counts, dtype=np.float64)
    labels = space.label_set.all
    keep = [k for k in range(len(labels)) if counts[k].sum() > 0]
    counts = counts[keep]
    names = [labels[k] for k in keep]
    theta = counts / counts.sum(axis=1, keepdims=True)
    m = counts.shape[1]
    fig = _figure(max(6.5, 0.34 * m + 2.8), 0.42 * len(names) + 1.5)
    ax = fig.add_subplot()
    image = ax.imshow(theta, cmap="Blues", aspect="auto", vmin=0.0, interpolation="nearest")
    bar = fig.colorbar(image, ax=ax, pad=0.01)
    bar.set_label("θ_s(e)", fontsize=_FONT - 1)
    bar.ax.tick_params(labelsize=_FONT - 1)
    if m <= 40:
        for i in range(len(names)):
            for e in range(m):
                if counts[i, e]:
                    ax.text(
                        e,
                        i,
                        f"{counts[i, e]:.0f}",
                        ha="center",
                        va="center",
                        fontsize=_FONT - 3,
                        color="white" if theta[i, e] > 0.55 * theta.max() else "0.15",
                    )
    ax.set_yticks(np.arange(len(names)), names, fontsize=_FONT - 1)
    for tick, name in zip(ax.get_yticklabels(), names, strict=True):
        tick.set_bbox(
            {"facecolor": _colour(colours, name), "alpha": 0.35, "pad": 1.5, "ec": "none"}
        )
    ax.set_xticks(np.arange(m), [str(e) for e in range(m)], fontsize=_FONT - 2)
    ax.set_xlabel("evidence item ξ", fontsize=_FONT)
    ax.set_title(
        "code book: share of each label's sequence vectors per evidence item (counts in cells)",
        fontsize=_FONT + 1,
    )
    return fig


def characteristic_figure(model: BehaviourModel) -> Figure:
    """The characteristic vector of each evidence item over the feature fields.

    The vectors live in the normalised feature space (each field z-scored on the
    training windows, then each vector scaled to unit length), so a cell reads "this
    item's windows are high / low in that field", relative to the training data.
    """
    vectors = np.asarray(model.map_.characteristic_vectors)
    fields = model.features_.spec_.names
    m = vectors.shape[0]
    fig = _figure(max(6.5, 0.34 * m + 2.8), 0.3 * len(fields) + 1.5)
    ax = fig.add_subplot()
    limit = float(np.abs(vectors).max()) or 1.0
    image = ax.imshow(
        vectors.T, cmap="RdBu_r", vmin=-limit, vmax=limit, aspect="auto", interpolation="nearest"
    )
    bar = fig.colorbar(image, ax=ax, pad=0.01)
    bar.set_label("component (unit vector)", fontsize=_FONT - 1)
    bar.ax.tick_params(labelsize=_FONT - 1)
    ax.set_yticks(np.arange(len(fields)), list(fields), fontsize=_FONT - 1)
    ax.set_xticks(np.arange(m), [str(e) for e in range(m)], fontsize=_FONT - 2)
    ax.set_xlabel("evidence item ξ", fontsize=_FONT)
    ax.set_title(
        "characteristic vectors: red = above the training mean, blue = below", fontsize=_FONT + 1
    )
    return fig


# ------------------------------------------------------------------------------ runs


def _segments(values: npt.NDArray[np.str_]) -> list[tuple[int, int, str]]:
    if values.shape[0] == 0:
        return []
    change = np.flatnonzero(values[1:] != values[:-1]) + 1
    starts = np.concatenate([[0], change])
    stops = np.concatenate([change, [values.shape[0]]])
    return [(int(a), int(b), str(values[a])) for a, b in zip(starts, stops, strict=True)]


def _bands(
    ax: Any,
    t: FloatArray,
    rows: Sequence[tuple[str, npt.NDArray[np.str_]]],
    colours: Mapping[str, str],
) -> None:
    """One row of coloured spans per label sequence, top to bottom; ``nomark`` left blank."""
    step = float(np.median(np.diff(t))) if t.shape[0] > 1 else 1.0
    n = len(rows)
    for k, (_, values) in enumerate(rows):
        y = n - 1 - k
        ax.axhspan(y + 0.08, y + 0.92, color="#f3f4f6", lw=0, zorder=0)
        spans: list[tuple[float, float]] = []
        faces: list[str] = []
        for a, b, label in _segments(values):
            if label in (NOMARK, NOT_EXPLAINED):
                continue
            end = t[b] if b < t.shape[0] else t[-1] + step
            spans.append((float(t[a]), float(end - t[a])))
            faces.append(_colour(colours, label))
        if spans:
            ax.broken_barh(spans, (y + 0.08, 0.84), facecolors=faces, linewidth=0, zorder=1)
    ax.set_yticks(np.arange(n) + 0.5, [name for name, _ in reversed(rows)], fontsize=_FONT)
    ax.set_ylim(0, n)
    ax.tick_params(axis="y", length=0)
    for side in ("top", "right", "left"):
        ax.spines[side].set_visible(False)


def run_figure(
    run: Trajectory,
    explanation: Explanation,
    colours: Mapping[str, str],
    *,
    path: FloatArray | None = None,
    obstacles: FloatArray | None = None,
) -> Figure:
    """One run: label bands over time, the Viterbi state's probability, and its path.

    Bands: the truth (if present), the observer's marks, the explanation ab(Viterbi) and,
    when it differs, its interpretation (``nomark`` substates read as the label they
    stand for). Below: P(state_t | windows so far) (filtered, what the online monitor
    believes) and P(state_t | the whole run) (smoothed). Right, when ``path`` is given:
    the (x, y) path coloured by the interpreted explanation, over the ``obstacles``.
    """
    strict = sample_labels(run, explanation, interpreted=False)
    interpreted = sample_labels(run, explanation, interpreted=True)
    rows: list[tuple[str, npt.NDArray[np.str_]]] = []
    if run.truth is not None:
        rows.append(("truth", np.asarray(run.truth)))
    rows.append(("observer", np.asarray(run.labels)))
    rows.append(("explained", strict))
    if not np.array_equal(strict, interpreted):
        rows.append(("interpreted", interpreted))

    fig = _figure(13.0, 3.6)
    left: Any
    if path is not None:
        outer = fig.add_gridspec(1, 2, width_ratios=[2.3, 1.0])
        left = outer[0].subgridspec(2, 1, height_ratios=[0.5 * len(rows), 1.5])
    else:
        left = fig.add_gridspec(2, 1, height_ratios=[0.5 * len(rows), 1.5])
    t = run.t
    band = fig.add_subplot(left[0])
    _bands(band, t, rows, colours)
    band.tick_params(axis="x", labelbottom=False)
    ax = fig.add_subplot(left[1], sharex=band)
    ax.plot(
        explanation.times, explanation.filtered_probability, lw=0.9, c="#1f4e79", label="filtered"
    )
    ax.plot(
        explanation.times, explanation.smoothed_probability, lw=0.9, c="#c55a11", label="smoothed"
    )
    ax.set_ylim(-0.03, 1.03)
    ax.set_ylabel("P(Viterbi state)", fontsize=_FONT)
    ax.set_xlabel("time (s)", fontsize=_FONT)
    ax.tick_params(labelsize=_FONT - 1)
    ax.legend(fontsize=_FONT - 1, frameon=False, ncols=2, loc="lower left")
    ax.set_xlim(t[0], t[-1])
    ax.grid(alpha=0.3)

    present = [lab for lab in colours if lab != NOMARK and any(lab in v for _, v in rows)]
    handles: list[Any] = _legend_handles(colours, present)
    if path is not None:
        pax = fig.add_subplot(outer[1])
        seen = obstacles is not None and obstacles.shape[0] > 0
        if obstacles is not None and seen:
            pax.scatter(obstacles[:, 0], obstacles[:, 1], s=2, c="0.45", alpha=0.35, linewidths=0)
            handles.append(
                Line2D([], [], marker="o", ls="none", c="0.45", ms=3, label="laser-seen (approx.)")
            )
        seg = np.stack((path[:-1], path[1:]), axis=1)
        seg_colours = [
            "0.75" if lab == NOT_EXPLAINED else _colour(colours, lab) for lab in interpreted[1:]
        ]
        pax.add_collection(LineCollection(list(seg), colors=seg_colours, linewidths=2.2))
        pax.plot(*path[0], marker="o", c="k", ms=5, ls="none")
        pax.plot(*path[-1], marker="*", c="k", ms=9, ls="none")
        extent = np.concatenate([path, obstacles]) if obstacles is not None and seen else path
        lo, hi = extent.min(axis=0), extent.max(axis=0)
        margin = 0.05 * float(max(hi - lo)) + 0.1
        pax.set_xlim(lo[0] - margin, hi[0] + margin)
        pax.set_ylim(lo[1] - margin, hi[1] + margin)
        pax.set_aspect("equal", adjustable="box")
        pax.tick_params(labelsize=_FONT - 1)
        pax.set_xlabel("x (m)", fontsize=_FONT)
        pax.set_ylabel("y (m)", fontsize=_FONT)
        pax.set_title("path by explained behaviour (● start, ★ end)", fontsize=_FONT + 1)
        pax.grid(alpha=0.2)
    fig.legend(
        handles=handles,
        loc="outside lower center",
        ncols=max(1, min(len(handles), 9)),
        fontsize=_FONT - 1,
        frameon=False,
    )
    return fig


# ------------------------------------------------------------------------------ evaluation


def confusion_figure(
    confusion: Mapping[str, npt.NDArray[np.int64]],
    labels: Sequence[str],
    methods: Sequence[str] | None = None,
) -> Figure:
    """One confusion matrix per method: rows truth, columns the interpreted explanation.

    Colour is the row share (recall per truth label); cells hold the window counts. Only
    labels that occur in some matrix are shown.
    """
    methods = list(methods) if methods is not None else list(confusion)
    total = np.sum(np.stack([np.asarray(confusion[m]) for m in methods]), axis=0)
    keep = [k for k in range(len(labels)) if total[k].sum() + total[:, k].sum() > 0]
    names = [labels[k] for k in keep]
    n = len(methods)
    columns = min(n, 3)
    grid_rows = -(-n // columns)
    size = 0.3 * len(names) + 1.5
    fig = _figure(columns * (size + 0.6), grid_rows * size + 0.4)
    axes = np.atleast_1d(fig.subplots(grid_rows, columns, squeeze=False)).ravel()
    for ax, method in zip(axes, methods, strict=False):
        matrix = np.asarray(confusion[method])[np.ix_(keep, keep)].astype(np.float64)
        share = matrix / np.maximum(matrix.sum(axis=1, keepdims=True), 1)
        ax.imshow(share, cmap="Greens", vmin=0, vmax=1, interpolation="nearest")
        for i in range(len(names)):
            for j in range(len(names)):
                if matrix[i, j]:
                    ax.text(
                        j,
                        i,
                        f"{matrix[i, j]:.0f}",
                        ha="center",
                        va="center",
                        fontsize=_FONT - 1 if len(names) <= 8 else _FONT - 2,
                        color="white" if share[i, j] > 0.6 else "0.1",
                    )
        ax.set_xticks(np.arange(len(names)), names, rotation=60, ha="right", fontsize=_FONT - 1)
        ax.set_yticks(np.arange(len(names)), names, fontsize=_FONT - 1)
        accuracy = np.trace(matrix) / max(matrix.sum(), 1)
        ax.set_title(f"{method} (accuracy {accuracy:.3f})", fontsize=_FONT + 1)
        ax.set_xlabel("explained (interpreted)", fontsize=_FONT)
        ax.set_ylabel("truth", fontsize=_FONT)
    for ax in axes[n:]:
        ax.set_axis_off()
    return fig


def sweep_figure(summary: pd.DataFrame, method: str = "introspect") -> Figure | None:
    """Held-out accuracy against grid size, with and without splitting (the paper's Fig. 19).

    Parameters
    ----------
    summary : DataFrame
        :meth:`~introspect.evaluate.EvaluationResult.summary`.
    method : str
        The method whose sweep is drawn.

    Returns
    -------
    Figure, or None
        None when ``method`` was run at fewer than two grid sizes.
    """
    rows = summary[summary["method"] == method]
    if rows["map_dim"].nunique() < 2:
        return None
    fig = _figure(10.0, 3.4)
    axes = fig.subplots(1, 2, sharey=True)
    styles = {True: ("#1f4e79", "with state splitting"), False: ("#c55a11", "without splitting")}
    for ax, metric, name in zip(
        axes,
        ("accuracy", "accuracy_interpreted"),
        ("accuracy (ab of the Viterbi path)", "accuracy, nomark substates interpreted"),
        strict=True,
    ):
        for split, (colour, label) in styles.items():
            part = rows[rows["split"] == split].sort_values("map_dim")
            if part.empty:
                continue
            x = part["map_dim"].to_numpy(dtype=np.float64)
            mean = part[f"{metric}_mean"].to_numpy(dtype=np.float64)
            sd = part[f"{metric}_std"].to_numpy(dtype=np.float64)
            ax.plot(x, mean, marker="o", ms=4, c=colour, label=label)
            if np.isfinite(sd).any():
                sd = np.nan_to_num(sd)
                ax.fill_between(x, mean - sd, mean + sd, color=colour, alpha=0.18, linewidth=0)
        ax.set_xticks(sorted(rows["map_dim"].unique()))
        ax.set_xlabel("grid size (cells per side)", fontsize=_FONT)
        ax.set_title(name, fontsize=_FONT + 1)
        ax.tick_params(labelsize=_FONT - 1)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("held-out accuracy (mean ± sd over seeds)", fontsize=_FONT)
    axes[0].legend(fontsize=_FONT - 1, frameon=False)
    return fig
