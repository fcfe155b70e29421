"""The HTML report of a learned behaviour model, and the evaluation results folder.

:func:`build_report` turns a fitted :class:`~introspect.model.BehaviourModel` (and,
optionally, the runs it explains and its held-out evaluation) into one self-contained
HTML page; :func:`write_report` writes it. :func:`save_results` and
:func:`load_results` store an :class:`~introspect.evaluate.EvaluationResult` in a
results folder. Modules: :mod:`.analysis` (what the report shows, computed),
:mod:`.colours` (one colour per label), :mod:`.figures` (matplotlib, Agg),
:mod:`.html` (the page), :mod:`.results_io` (the results folder).
"""

from __future__ import annotations

from .colours import label_colours
from .html import SECTIONS, build_report, write_report
from .results_io import load_results, save_results

__all__ = [
    "SECTIONS",
    "build_report",
    "label_colours",
    "load_results",
    "save_results",
    "write_report",
]
