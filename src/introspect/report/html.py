"""The HTML report: one self-contained page (inline CSS, images as base64 PNG, no script).

:func:`build_report` assembles the sections from a fitted model and, optionally, the
runs it explains and the evaluation results; :func:`write_report` writes the page
atomically. The page declares a Content-Security-Policy that allows nothing but its own
inline style and ``data:`` images, so it never reaches the network. Every text taken
from the model, the logs or the caller is escaped.

Sections (their ``id`` in the page): ``overview`` (the model at a glance), ``data``
(runs, durations, outcomes, label coverage), ``map`` (hit landscape, peaks, U-matrix),
``states`` (the state graph), ``evidence`` (the per-state code book, the code book and
the characteristic vectors), ``runs`` (chosen runs in detail), ``evaluation``
(held-out tables, confusion matrices, the grid-size sweep). A section whose input is
missing says what to pass.
"""

from __future__ import annotations

import base64
import html
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .. import __version__
from .._io import atomic_path
from ..errors import ConfigError, InputError
from ..evaluate import EvaluationResult
from ..labels import NOMARK
from ..model import BehaviourModel, Explanation
from ..som import EvidenceMap
from ..trajectories import Trajectories
from . import figures
from .analysis import (
    ChosenRun,
    choose_runs,
    laser_obstacles,
    run_path,
    state_evidence,
    summarise_runs,
)
from .colours import label_colours, text_colour

__all__ = ["SECTIONS", "build_report", "write_report"]

SECTIONS: tuple[tuple[str, str], ...] = (
    ("overview", "Model"),
    ("data", "Data"),
    ("map", "Kohonen map"),
    ("states", "State graph"),
    ("evidence", "Evidence per state"),
    ("runs", "Runs explained"),
    ("evaluation", "Evaluation"),
)
"""(id, title) of every section, in page order."""

_CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'"

_STYLE = """
:root { --ink: #1d2430; --muted: #5b6472; --line: #d9dde3; --bg: #f6f7f9; --accent: #1f4e79; }
* { box-sizing: border-box; }
body { margin: 0; font: 14px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans",
       sans-serif; color: var(--ink); background: var(--bg); }
header { background: #14263b; color: #fff; padding: 18px 32px 12px; }
header h1 { margin: 0 0 4px; font-size: 22px; font-weight: 600; }
header p { margin: 0; color: #c8d3e0; font-size: 13px; }
nav { position: sticky; top: 0; z-index: 2; background: #1f3550; padding: 6px 32px;
      display: flex; flex-wrap: wrap; gap: 4px 18px; }
nav a { color: #e6edf5; text-decoration: none; font-size: 13px; }
nav a:hover { text-decoration: underline; }
main { max-width: 1320px; margin: 0 auto; padding: 8px 24px 40px; }
section { background: #fff; border: 1px solid var(--line); border-radius: 8px;
          padding: 14px 20px 18px; margin: 16px 0; }
h2 { margin: 0 0 6px; font-size: 18px; color: var(--accent); }
h3 { margin: 16px 0 4px; font-size: 15px; }
p.lead { margin: 2px 0 10px; color: var(--muted); max-width: 980px; }
p.missing { color: #8a5300; background: #fff7e6; border: 1px solid #f3d9a4; padding: 8px 12px;
            border-radius: 6px; }
figure { margin: 8px 0 12px; }
figure img { max-width: 100%; height: auto; display: block; }
figcaption { color: var(--muted); font-size: 12.5px; margin-top: 2px; max-width: 1100px; }
table { border-collapse: collapse; font-size: 12.5px; margin: 6px 0 10px; }
th, td { border-bottom: 1px solid var(--line); padding: 3px 9px; text-align: left;
         vertical-align: top; }
th { background: #eef1f5; font-weight: 600; }
td.num, th.num { text-align: right; font-variant-numeric: tabular-nums; }
tr:hover td { background: #f9fafb; }
.cards { display: flex; flex-wrap: wrap; gap: 10px; margin: 8px 0 12px; }
.card { border: 1px solid var(--line); border-radius: 6px; padding: 6px 14px; min-width: 120px;
        background: #fbfcfd; }
.card b { display: block; font-size: 20px; color: var(--accent); }
.card span { color: var(--muted); font-size: 12px; }
.legend { display: flex; flex-wrap: wrap; gap: 6px 14px; margin: 6px 0 8px; }
.chip { display: inline-block; padding: 0 7px; border-radius: 9px; font-size: 12px;
        line-height: 18px; white-space: nowrap; border: 1px solid rgba(0,0,0,.15); }
.items { color: var(--muted); }
.items b { color: var(--ink); font-weight: 600; }
.row2 { display: flex; flex-wrap: wrap; gap: 18px; align-items: flex-start; }
details { margin: 6px 0; }
.scroll { max-height: 430px; overflow-y: auto; border-bottom: 1px solid var(--line); }
.scroll th { position: sticky; top: 0; z-index: 1; }
summary { cursor: pointer; color: var(--accent); }
footer { color: var(--muted); font-size: 12px; text-align: center; padding: 10px 0 24px; }
"""


class _Markup(str):
    """Text that is already HTML (built here from escaped parts); never escaped again."""


def _e(value: object) -> str:
    if isinstance(value, _Markup):
        return str(value)
    return html.escape(str(value), quote=True)


def _img(png: bytes, alt: str) -> _Markup:
    data = base64.b64encode(png).decode("ascii")
    return _Markup(f'<img src="data:image/png;base64,{data}" alt="{_e(alt)}">')


def _figure(fig: Any, alt: str, caption: str, dpi: int) -> _Markup:
    png = figures.to_png(fig, dpi=dpi)
    return _Markup(f"<figure>{_img(png, alt)}<figcaption>{_e(caption)}</figcaption></figure>")


def _chip(label: str, colours: Mapping[str, str]) -> _Markup:
    face = colours.get(label, "#999999")
    return _Markup(
        f'<span class="chip" style="background:{face};color:{text_colour(face)}">{_e(label)}</span>'
    )


def _table(
    header: Sequence[str], rows: Iterable[Sequence[object]], numeric: Sequence[bool] | None = None
) -> _Markup:
    numeric = list(numeric) if numeric is not None else [False] * len(header)
    cls = [' class="num"' if n else "" for n in numeric]
    head = "".join(f"<th{c}>{_e(h)}</th>" for h, c in zip(header, cls, strict=True))
    body = "".join(
        "<tr>" + "".join(f"<td{c}>{_e(v)}</td>" for v, c in zip(row, cls, strict=True)) + "</tr>"
        for row in rows
    )
    return _Markup(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")


def _cards(items: Sequence[tuple[str, str]]) -> _Markup:
    return _Markup(
        '<div class="cards">'
        + "".join(f'<div class="card"><b>{_e(v)}</b><span>{_e(k)}</span></div>' for k, v in items)
        + "</div>"
    )


def _section(section_id: str, title: str, lead: str, body: Sequence[str]) -> str:
    return (
        f'<section id="{_e(section_id)}"><h2>{_e(title)}</h2><p class="lead">{_e(lead)}</p>'
        + "".join(_e(b) for b in body)
        + "</section>"
    )


def _missing(text: str) -> _Markup:
    return _Markup(f'<p class="missing">{_e(text)}</p>')


def _pct(value: float) -> str:
    return "–" if not np.isfinite(value) else f"{value:.1%}"


def _pm(mean: float, sd: float, digits: int = 3) -> str:
    if not np.isfinite(mean):
        return "–"
    return f"{mean:.{digits}f}" + ("" if not np.isfinite(sd) else f" ± {sd:.{digits}f}")


# ------------------------------------------------------------------------------ sections


@dataclass(frozen=True)
class _Context:
    model: BehaviourModel
    colours: dict[str, str]
    dpi: int


def _overview(ctx: _Context) -> str:
    model = ctx.model
    space = model.state_space_
    real = space.n_states - 2
    labels_with = [lab for lab in space.label_set.all if space.substates(lab)]
    split = sum(1 for lab in labels_with if len(space.substates(lab)) > 1)
    ll = model.log_likelihoods_[-1] if model.log_likelihoods_ else float("nan")
    evidence_kind = "Kohonen map" if isinstance(model.map_, EvidenceMap) else "k-means"
    cards = _cards(
        [
            ("evidence items |ξ|", str(model.map_.n_evidence)),
            ("states |Ψ| (without s_start, s_end)", str(real)),
            ("labels split into substates", f"{split} of {len(labels_with)}"),
            ("training windows", f"{model.n_windows_:,}"),
            (
                "EM iterations",
                f"{model.n_iter_} ({'converged' if model.converged_ else 'not converged'})",
            ),
            ("training log-likelihood / window", f"{ll / max(model.n_windows_, 1):.3f}"),
        ]
    )
    legend = _Markup(
        '<div class="legend">'
        + "".join(_chip(lab, ctx.colours) for lab in space.label_set.all)
        + "</div>"
    )
    params = model.get_params()
    rows = [
        (k, "navigation default" if k == "feature_spec" and v is None else v)
        for k, v in params.items()
        if k != "feature_spec" or v is None
    ]
    rows.append(("feature fields", ", ".join(model.features_.spec_.names)))
    rows.append(("window (samples)", model.features_.spec_.window))
    rows.append(("evidence found by", evidence_kind))
    for key, value in getattr(model, "map_quality_", {}).items():
        rows.append((key.replace("_", " "), f"{value:.4f}"))
    for stage, seconds in model.timings_.items():
        rows.append((f"time: {stage}", f"{seconds:.2f} s"))
    settings = _Markup(
        "<details><summary>settings, map quality and timings</summary>"
        + _table(["parameter", "value"], rows)
        + "</details>"
    )
    body: list[str] = [cards, _Markup("<h3>Label colours, used in every figure</h3>"), legend]
    if model.log_likelihoods_:
        body.append(
            _figure(
                figures.overview_figure(model.log_likelihoods_),
                "training log-likelihood per EM iteration",
                "Log-likelihood of the wrapped training histories after each Baum–Welch "
                "iteration; it never decreases.",
                ctx.dpi,
            )
        )
    body.append(settings)
    return _section(
        "overview",
        "Model",
        "The learned behaviour model λ = (Ψ, ξ, π, δ, θ) at a glance.",
        body,
    )


def _data(ctx: _Context, runs: Trajectories | None, per_run: pd.DataFrame | None) -> str:
    lead = (
        "The runs the report explains: how long they are, how they ended, how much the "
        "observer labelled."
    )
    if runs is None:
        return _section(
            "data",
            "Data",
            lead,
            [_missing("No logs given: pass --logs LOGS to summarise and explain runs.")],
        )
    summary = summarise_runs(runs)
    durations = summary.durations
    cards = [
        ("runs", str(summary.n_runs)),
        ("samples", f"{summary.n_samples:,}"),
        ("rate", f"{summary.rate_hz:g} Hz"),
        (
            "duration min / median / max",
            f"{durations.min():.0f} / {np.median(durations):.0f} / {durations.max():.0f} s",
        ),
        ("total time", f"{durations.sum() / 60:.1f} min"),
        ("observer label coverage", _pct(summary.label_coverage)),
    ]
    counts = summary.outcome_counts()
    if counts is not None:
        cards.append(("outcomes", ", ".join(f"{n} {k}" for k, n in counts.items())))
    body: list[str] = [_cards(cards)]
    if counts is None:
        body.append(
            _Markup(
                '<p class="lead">No outcomes: the logs have no truth column'
                if not runs.has_truth
                else '<p class="lead">No outcomes: the label set declares no undesired label'
            )
            + _Markup("</p>")
        )
    body.append(
        _figure(
            figures.data_figure(summary, ctx.colours),
            "run durations and label shares",
            "Left: duration of each run, coloured by outcome (a run fails when its truth "
            "reaches an undesired label). Right: share of all samples per label, in the "
            "truth and among the observer's marks.",
            ctx.dpi,
        )
    )
    names = list(summary.observer_shares)
    share_rows = [
        (
            _chip(n, ctx.colours),
            _pct(summary.observer_shares.get(n, 0.0)),
            _pct(summary.truth_shares.get(n, 0.0)) if summary.truth_shares is not None else "–",
        )
        for n in names
    ]
    body.append(_Markup('<div class="row2"><div>'))
    body.append(_Markup("<h3>Label shares</h3>"))
    body.append(_table(["label", "observer", "truth"], share_rows, [False, True, True]))
    body.append(_Markup("</div><div>"))
    if per_run is not None:
        table = _table(
            [
                "run",
                "duration (s)",
                "samples",
                "outcome",
                "labelled",
                "windows",
                "accuracy vs truth",
                "agreement with observer",
                "log L / window",
            ],
            per_run.itertuples(index=False, name=None),
            [False, True, True, False, True, True, True, True, True],
        )
        body.append(_Markup("<h3>Per run</h3>"))
        body.append(_Markup(f'<div class="scroll">{table}</div>'))
    body.append(_Markup("</div></div>"))
    return _section("data", "Data", lead, body)


def _per_run_table(runs: Trajectories, explained: dict[str, Explanation]) -> pd.DataFrame:
    rows = []
    summary = summarise_runs(runs)
    for k, run in enumerate(runs):
        e = explained.get(run.id)
        accuracy = agreement = loglik = float("nan")
        windows = 0
        if e is not None and len(e):
            windows = len(e)
            at = np.searchsorted(run.t, e.times)
            if run.truth is not None:
                accuracy = float(np.mean(e.interpreted_labels == np.asarray(run.truth)[at]))
            marks = run.labels[at]
            marked = marks != NOMARK
            if marked.any():
                agreement = float(np.mean(e.interpreted_labels[marked] == marks[marked]))
            loglik = e.log_likelihood / windows
        rows.append(
            (
                run.id,
                f"{run.duration:.1f}",
                len(run),
                "–" if summary.outcomes is None else summary.outcomes[k],
                _pct(float(summary.coverage[k])),
                windows,
                _pct(accuracy),
                _pct(agreement),
                "–" if not np.isfinite(loglik) else f"{loglik:.3f}",
            )
        )
    return pd.DataFrame(rows)


def _map(ctx: _Context) -> str:
    lead = (
        "The Kohonen map's hit landscape (inputs won per cell, the paper's Fig. 6), the peaks "
        "selected as evidence items, and the U-matrix: light valleys are regions of similar "
        "cells, dark ridges separate clusters."
    )
    evidence_map = ctx.model.map_
    if not isinstance(evidence_map, EvidenceMap):
        return _section(
            "map",
            "Kohonen map",
            lead,
            [
                _missing(
                    "This model's evidence items were found by k-means: there is no map to show."
                )
            ],
        )
    hits = np.asarray(evidence_map.hits)
    peak_hits = hits.ravel()[evidence_map.peaks]
    cards = _cards(
        [
            ("grid", f"{evidence_map.dim} × {evidence_map.dim}"),
            ("peaks = evidence items", str(evidence_map.n_evidence)),
            ("cells with hits", f"{int(np.count_nonzero(hits))} of {hits.size}"),
            ("hits on the highest peak H", f"{int(peak_hits.max())}"),
            ("hits on the lowest peak", f"{int(peak_hits.min())}"),
        ]
    )
    fig = _figure(
        figures.landscape_figure(evidence_map),
        "hit landscape with peaks and U-matrix",
        "Peaks are numbered by evidence item (selection order: ξ0 is the highest). The "
        "U-matrix is the mean angle between each cell vector and its 8 grid neighbours.",
        ctx.dpi,
    )
    return _section("map", "Kohonen map", lead, [cards, fig])


def _states(ctx: _Context, threshold: float) -> str:
    lead = (
        "The learned state graph (the paper's Fig. 1): each label's substates, from the "
        "maximal cliques of its evidence items, in a box of the label's colour; s_start and "
        "s_end are the supplementary states that open and close every history."
    )
    fig = _figure(
        figures.state_graph_figure(ctx.model, ctx.colours, threshold),
        "learned state graph",
        f"An arrow i → j is drawn when j receives at least {threshold:.0%} of the "
        "probability of leaving i, δ(i, j) / (1 − δ(i, i)); its label is δ(i, j) and its "
        "width grows with that share. At 5 Hz most probability stays in each state (↺).",
        ctx.dpi,
    )
    return _section("states", "State graph", lead, [fig])


def _evidence(ctx: _Context, top: int) -> str:
    model = ctx.model
    space = model.state_space_
    rows_data = state_evidence(space, model.params_, model.interpretation_, top)
    rows = []
    for r in rows_data:
        items = _Markup(
            '<span class="items">'
            + ", ".join(f"<b>ξ{e}</b> {p:.2f} <small>(n={n})</small>" for e, p, n in r.top)
            + "</span>"
        )
        rows.append(
            (
                r.name,
                _chip(r.label, ctx.colours),
                _chip(r.interpreted, ctx.colours) if r.interpreted != r.label else "",
                f"{r.stay:.3f}",
                items,
                " ".join(f"ξ{e}" for e in r.ev),
                f"{r.vectors:,}",
            )
        )
    table = _table(
        [
            "state",
            "label ab(s)",
            "stands for",
            "δ(s, s)",
            f"top evidence items (θ_s(e) ≥ 0.01, at most {top}): θ_s(e) (code-book count)",
            "ev(s): clique items",
            "|V^label|",
        ],
        rows,
        [False, False, False, True, False, False, True],
    )
    body: list[str] = [_Markup(f'<div class="scroll">{table}</div>'), _Markup('<div class="row2">')]
    body.append(
        _figure(
            figures.code_book_figure(model, ctx.colours),
            "code book",
            "The code book counted on the training windows, before EM: each row is one "
            "label's sequence vectors shared over the evidence items.",
            ctx.dpi,
        )
    )
    body.append(
        _figure(
            figures.characteristic_figure(model),
            "characteristic vectors",
            "What each evidence item means: its characteristic vector over the feature fields "
            "(normalised space: z-scored on the training windows, unit length).",
            ctx.dpi,
        )
    )
    body.append(_Markup("</div>"))
    return _section(
        "evidence",
        "Evidence per state",
        "Each state's label, its most probable evidence items after EM (θ), the clique "
        "that made it (ev) and the code-book counts of its label. A nomark substate "
        "'stands for' the label whose substate shares its evidence (design §7).",
        body,
    )


def _runs(
    ctx: _Context,
    runs: Trajectories | None,
    explained: dict[str, Explanation],
    chosen: Sequence[ChosenRun],
    obstacle_range: float,
) -> str:
    lead = (
        "Chosen runs in detail: the truth, the observer's marks and the model's "
        "explanation (ab of the Viterbi path) over time, and the path coloured by the "
        "explained behaviour over the obstacles the laser saw (the paper's Fig. 9)."
    )
    if runs is None:
        return _section(
            "runs",
            "Runs explained",
            lead,
            [_missing("No logs given: pass --logs LOGS to explain runs.")],
        )
    columns = runs.columns
    body: list[str] = []
    has_path = "x" in columns and "y" in columns
    if not has_path:
        body.append(_missing("The logs have no x and y columns: paths are not drawn."))
    elif laser_obstacles(runs[0], columns, obstacle_range) is None:
        body.append(
            _missing(
                "The logs lack theta or the laser_front / laser_left / laser_right columns: "
                "obstacles are not drawn."
            )
        )
    for choice in chosen:
        run = runs[choice.id]
        e = explained.get(choice.id)
        if e is None or not len(e):
            body.append(_missing(f"{choice.id}: shorter than one window, nothing to explain."))
            continue
        summary = summarise_runs(runs.subset([choice.id]))
        outcome = "" if summary.outcomes is None else f", {summary.outcomes[0]}"
        accuracy = ""
        if run.truth is not None:
            at = np.searchsorted(run.t, e.times)
            agree = float(np.mean(e.interpreted_labels == np.asarray(run.truth)[at]))
            accuracy = f", accuracy vs truth {agree:.1%}"
        title = f"{run.id}: {choice.reason}{outcome}, {run.duration:.0f} s{accuracy}"
        path = run_path(run, columns)
        obstacles = laser_obstacles(run, columns, obstacle_range) if path is not None else None
        fig = figures.run_figure(run, e, ctx.colours, path=path, obstacles=obstacles)
        steps = _segments_text(e)
        body.append(_Markup(f"<h3>{_e(title)}</h3>"))
        body.append(
            _figure(
                fig,
                f"timeline and path of run {run.id}",
                f"Explained sequence: {steps}",
                ctx.dpi,
            )
        )
    if has_path:
        body.append(
            _Markup(
                '<p class="lead">Obstacle points are approximate: the logs keep only the '
                "nearest return in the front (±15°), left and right (15°–90°) sectors, so each "
                "is drawn at 0°, +45° or −45° from the heading, and only when nearer than "
                f"{obstacle_range:g} m.</p>"
            )
        )
    return _section("runs", "Runs explained", lead, body)


def _segments_text(e: Explanation, limit: int = 14) -> str:
    labels = e.interpreted_labels
    if not len(e):
        return "no windows"
    change = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    starts = np.concatenate([[0], change])
    stops = np.concatenate([change, [len(e)]])
    step = float(np.median(np.diff(e.times))) if len(e) > 1 else 0.0
    pieces = [f"{labels[a]} {(b - a) * step:.1f} s" for a, b in zip(starts, stops, strict=True)]
    if len(pieces) > limit:
        pieces = [*pieces[: limit - 3], f"… {len(pieces) - limit + 1} more …", *pieces[-2:]]
    return " → ".join(pieces)


def _evaluation(ctx: _Context, results: EvaluationResult | None) -> str:
    lead = (
        "Held-out scores by trajectory folds: every number is on runs the model did not "
        "see. Accuracy compares ab of the Viterbi path with the truth per window; "
        "'interpreted' reads nomark substates as the label they stand for."
    )
    if results is None:
        return _section(
            "evaluation",
            "Evaluation",
            lead,
            [
                _missing(
                    "No evaluation given: run 'introspect evaluate LOGS --out DIR' and pass "
                    "--eval DIR."
                )
            ],
        )
    summary = results.summary()
    table = results.table
    n_seeds = table["seed"].nunique()
    n_folds = table["fold"].nunique()
    rows = []
    for _, row in summary.iterrows():
        rows.append(
            (
                row["method"],
                int(row["map_dim"]),
                "yes" if bool(row["split"]) else "no",
                _pm(row["accuracy_mean"], row["accuracy_std"]),
                _pm(row["accuracy_interpreted_mean"], row["accuracy_interpreted_std"]),
                _pm(row["macro_f1_interpreted_mean"], row["macro_f1_interpreted_std"]),
                _pm(row["observer_agreement_mean"], row["observer_agreement_std"]),
                _pm(row["log_likelihood_mean"], row["log_likelihood_std"]),
                f"{row['n_evidence_mean']:.0f}" if np.isfinite(row["n_evidence_mean"]) else "–",
                f"{row['n_states_mean']:.0f}",
            )
        )
    body: list[str] = [
        _cards(
            [
                ("methods", str(table["method"].nunique())),
                ("grid sizes", ", ".join(str(v) for v in sorted(table["map_dim"].unique()))),
                ("seeds", str(n_seeds)),
                ("folds", str(n_folds)),
                ("rows (fits scored)", str(len(table))),
            ]
        ),
        _Markup("<h3>Summary (mean ± sd over seeds of the fold means)</h3>"),
        _table(
            [
                "method",
                "grid",
                "split",
                "accuracy",
                "accuracy (interp.)",
                "macro-F1 (interp.)",
                "observer agreement",
                "held-out log L / window",
                "|ξ|",
                "|Ψ|",
            ],
            rows,
            [False, True, False, True, True, True, True, True, True, True],
        ),
    ]
    sweep = figures.sweep_figure(summary)
    if sweep is not None:
        body.append(_Markup("<h3>Grid-size sweep (the paper's Fig. 19)</h3>"))
        body.append(
            _figure(
                sweep,
                "accuracy against grid size",
                "Held-out accuracy of the introspect method against the map's side, with and "
                "without state splitting; bands are ± one sd over seeds.",
                ctx.dpi,
            )
        )
    if results.confusion:
        order = [m for m in dict.fromkeys(table["method"]) if m in results.confusion]
        body.append(_Markup("<h3>Confusion matrices (all seeds and folds)</h3>"))
        body.append(
            _figure(
                figures.confusion_figure(results.confusion, results.labels, order),
                "confusion matrices",
                "Rows: truth; columns: the interpreted explanation; colour: share of the truth "
                "row; numbers: windows.",
                ctx.dpi,
            )
        )
    columns = [c for c in table.columns if c != "evidence"]
    fold_rows = [
        tuple(f"{v:.4f}" if isinstance(v, float) else v for v in row)
        for row in table[columns].itertuples(index=False, name=None)
    ]
    body.append(
        _Markup(
            f"<details><summary>every fold ({len(table)} rows)</summary>"
            + _table(
                columns,
                fold_rows,
                [
                    pd.api.types.is_numeric_dtype(table[c]) and table[c].dtype != bool
                    for c in columns
                ],
            )
            + "</details>"
        )
    )
    return _section("evaluation", "Evaluation", lead, body)


# ------------------------------------------------------------------------------ the page


def build_report(
    model: BehaviourModel,
    *,
    trajectories: Trajectories | None = None,
    results: EvaluationResult | None = None,
    runs: Sequence[str] | None = None,
    n_runs: int = 3,
    edge_threshold: float = 0.2,
    top_items: int = 5,
    obstacle_range: float = 3.0,
    title: str = "introspect report",
    sources: Mapping[str, str] | None = None,
    dpi: int = 96,
) -> str:
    """The report of a fitted model as one self-contained HTML page.

    Parameters
    ----------
    model : BehaviourModel
        A fitted model (e.g. from :func:`introspect.load_model`).
    trajectories : Trajectories, optional
        Runs to summarise and explain (the data and runs sections); their label set
        must be the model's.
    results : EvaluationResult, optional
        Held-out evaluation (e.g. from :func:`~.results_io.load_results`).
    runs : sequence of str, optional
        Ids of the runs to show in detail; default: :func:`~.analysis.choose_runs`.
    n_runs : int
        How many runs to choose when ``runs`` is not given.
    edge_threshold : float
        Smallest exit share δ(i, j) / (1 − δ(i, i)) of an edge on the state graph, in (0, 1].
    top_items : int
        Evidence items listed per state.
    obstacle_range : float
        Laser summaries nearer than this (metres) are drawn as obstacle points.
    title : str
        The page's heading.
    sources : mapping of str to str, optional
        What the report was made from (e.g. ``{"model": "out/model"}``), shown under the title.
    dpi : int
        Resolution of the figures.

    Returns
    -------
    str
        The HTML page.

    Raises
    ------
    NotFittedError
        If ``model`` is not fitted.
    InputError
        If the runs' label set is not the model's, or ``runs`` names unknown runs.
    ConfigError
        If a parameter is out of range.
    """
    model._check_fitted()
    if not 0 < edge_threshold <= 1:
        raise ConfigError(f"edge_threshold must be in (0, 1]; got {edge_threshold}")
    if n_runs < 0 or top_items < 1:
        raise ConfigError(f"n_runs must be >= 0 and top_items >= 1; got {n_runs}, {top_items}")
    if not obstacle_range > 0:
        raise ConfigError(
            f"obstacle_range must be a positive distance in metres; got {obstacle_range}"
        )
    colours = label_colours(model.label_set_)
    if results is not None:
        for lab in results.labels:
            colours.setdefault(lab, "#999999")
    ctx = _Context(model=model, colours=colours, dpi=dpi)

    explained: dict[str, Explanation] = {}
    chosen: list[ChosenRun] = []
    per_run = None
    if trajectories is not None:
        if trajectories.label_set.all != model.label_set_.all:
            raise InputError(
                f"the logs' labels {list(trajectories.label_set.all)} are not the model's "
                f"{list(model.label_set_.all)}; load the logs with the model's label set"
            )
        explained = {e.id: e for e in model.explain(trajectories)}
        chosen = choose_runs(summarise_runs(trajectories), n_runs, runs)
        per_run = _per_run_table(trajectories, explained)

    subtitle = [f"introspect {__version__}"]
    for key, value in (sources or {}).items():
        subtitle.append(f"{key}: {value}")
    nav = "".join(f'<a href="#{_e(i)}">{_e(t)}</a>' for i, t in SECTIONS)
    sections = [
        _overview(ctx),
        _data(ctx, trajectories, per_run),
        _map(ctx),
        _states(ctx, edge_threshold),
        _evidence(ctx, top_items),
        _runs(ctx, trajectories, explained, chosen, obstacle_range),
        _evaluation(ctx, results),
    ]
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en"><head><meta charset="utf-8">\n'
        f'<meta http-equiv="Content-Security-Policy" content="{_CSP}">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f"<title>{_e(title)}</title>\n<style>{_STYLE}</style></head>\n<body>\n"
        f"<header><h1>{_e(title)}</h1><p>{_e(' · '.join(subtitle))}</p></header>\n"
        f"<nav>{nav}</nav>\n<main>\n"
        + "\n".join(sections)
        + "\n</main>\n<footer>Fox, Ghallab, Infantes, Long: Robot introspection through "
        "learned hidden Markov models, Artificial Intelligence 170(2), 2006.</footer>\n"
        "</body></html>\n"
    )


def write_report(path: str | os.PathLike[str], model: BehaviourModel, **options: Any) -> Path:
    """Build the report (see :func:`build_report` for ``options``) and write it atomically.

    Returns
    -------
    Path
        ``path``.
    """
    page = build_report(model, **options)
    target = Path(path)
    with atomic_path(target) as tmp:
        tmp.write_text(page, encoding="utf-8")
    return target
