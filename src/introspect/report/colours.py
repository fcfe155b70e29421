"""One colour per label, shared by every figure and table of the report.

:func:`label_colours` gives each label of a :class:`~introspect.labels.LabelSet` (and
``nomark`` and the supplementary states) a fixed colour: the navigation labels keep the
colours of the simulator's figures (:data:`introspect.simulate.plot.BEHAVIOUR_COLOURS`),
so a behaviour looks the same in ``docs/figures`` and in a report; other labels take
the next unused colour of a qualitative palette, in label-set order. Nothing here
imports matplotlib.
"""

from __future__ import annotations

from ..labels import NOMARK, LabelSet
from ..simulate.plot import BEHAVIOUR_COLOURS

__all__ = [
    "NOMARK_COLOUR",
    "PALETTE",
    "SUPPLEMENTARY",
    "SUPPLEMENTARY_COLOUR",
    "label_colours",
    "text_colour",
]

SUPPLEMENTARY = "supplementary"
"""The pseudo-label of ``s_start`` and ``s_end`` (ab of the supplementary states)."""

NOMARK_COLOUR = "#b3b3b3"
SUPPLEMENTARY_COLOUR = "#f2f2f2"

PALETTE: tuple[str, ...] = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#17becf",
    "#bcbd22",
    "#7f7f7f",
    "#aec7e8",
    "#ffbb78",
    "#98df8a",
    "#ff9896",
    "#c5b0d5",
    "#c49c94",
    "#f7b6d2",
    "#9edae5",
    "#dbdb8d",
)
"""Colours for labels the simulator does not know (matplotlib's tab10, then tab20's light tones)."""


def label_colours(label_set: LabelSet) -> dict[str, str]:
    """The colour (``#rrggbb``) of every label, ``nomark`` and the supplementary states.

    Parameters
    ----------
    label_set : LabelSet

    Returns
    -------
    dict of str to str
        Keys ``label_set.all`` plus :data:`SUPPLEMENTARY`; the same label set always
        gives the same colours.
    """
    out: dict[str, str] = {}
    used = set()
    for name in label_set.names:
        if name in BEHAVIOUR_COLOURS:
            out[name] = BEHAVIOUR_COLOURS[name]
            used.add(BEHAVIOUR_COLOURS[name].lower())
    free = [c for c in PALETTE if c.lower() not in used]
    k = 0
    for name in label_set.names:
        if name not in out:
            out[name] = free[k % len(free)]
            k += 1
    ordered = {name: out[name] for name in label_set.names}
    ordered[NOMARK] = NOMARK_COLOUR
    ordered[SUPPLEMENTARY] = SUPPLEMENTARY_COLOUR
    return ordered


def text_colour(background: str) -> str:
    """Black or white, whichever reads better on ``background`` (``#rrggbb``)."""
    r, g, b = (int(background[i : i + 2], 16) / 255 for i in (1, 3, 5))
    luminance = 0.2126 * r + 0.7152 * g + 0.0722 * b
    return "#000000" if luminance > 0.45 else "#ffffff"
