"""Figures of simulated runs: the true paths coloured by behaviour, over the layout.

What lives here: :func:`plot_paths`, which draws a few :class:`~.runner.SimRun` on a
matplotlib figure (Agg backend, never shown) and optionally saves it. Nothing else
imports matplotlib.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from .runner import SimRun

__all__ = ["BEHAVIOUR_COLOURS", "plot_paths"]

BEHAVIOUR_COLOURS: dict[str, str] = {
    "starting": "#1b9e77",
    "progress": "#1f78b4",
    "obstacle_avoidance": "#ff7f00",
    "hesitation": "#e7298a",
    "search": "#6a3d9a",
    "finishing": "#33a02c",
    "collision": "#e31a1c",
    "stuck": "#000000",
}
"""Colour of each truth label in the figures."""


def plot_paths(
    runs: Sequence[SimRun],
    path: str | os.PathLike[str] | None = None,
    *,
    columns: int = 3,
    dpi: int = 90,
) -> Any:
    """Draw each run's true path, coloured by truth, over its obstacles and people lanes.

    Parameters
    ----------
    runs : sequence of SimRun
    path : path-like, optional
        Where to save the figure (PNG); the figure is returned either way.
    columns : int
        Panels per row.
    dpi : int
        Resolution of the saved file.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Polygon

    rows = max(1, math.ceil(len(runs) / columns))
    fig = Figure(figsize=(4.2 * columns, 3.6 * rows + 0.6), layout="constrained")
    axes = fig.subplots(rows, columns, squeeze=False)
    for k, ax in enumerate(axes.flat):
        if k >= len(runs):
            ax.set_axis_off()
            continue
        run = runs[k]
        world = run.world
        x_lo, y_lo, x_hi, y_hi = world.bounds
        ax.add_patch(
            Polygon(
                [[x_lo, y_lo], [x_hi, y_lo], [x_hi, y_hi], [x_lo, y_hi]],
                closed=True,
                fill=False,
                lw=2,
                ec="0.3",
            )
        )
        for lane in world.lanes:
            ax.plot(lane[[0, 2]], lane[[1, 3]], ls=":", lw=0.8, c="0.6")
        for cx, cy, r in world.discs:
            ax.add_patch(Circle((cx, cy), r, fc="0.55", ec="0.2", lw=0.5))
        for corners in world.boxes:
            ax.add_patch(Polygon(corners, closed=True, fc="0.55", ec="0.2", lw=0.5))
        truth = np.asarray(run.trajectory.truth)
        xy = run.path[:, :2]
        seg = np.stack((xy[:-1], xy[1:]), axis=1)
        colours = [BEHAVIOUR_COLOURS.get(str(lab), "0.5") for lab in truth[1:]]
        ax.add_collection(LineCollection(list(seg), colors=colours, linewidths=2.2))
        ax.plot(*world.start, marker="o", c="k", ms=5)
        ax.plot(*world.goal, marker="*", c="k", ms=11)
        if run.outcome != "success":
            ax.plot(*xy[-1], marker="X", c=BEHAVIOUR_COLOURS[run.outcome], ms=10)
        ax.set_xlim(x_lo - 0.2, x_hi + 0.2)
        ax.set_ylim(y_lo - 0.2, y_hi + 0.2)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
        hazard = "" if world.hazard == "none" else f", hazard {world.hazard}"
        ax.set_title(
            f"{run.trajectory.id}: clutter {world.clutter:.2f}{', trap' if world.trap else ''}"
            f"{hazard}\n{run.outcome}, {run.trajectory.duration:.0f} s",
            fontsize=8,
        )
    handles = [Line2D([], [], c=c, lw=3, label=name) for name, c in BEHAVIOUR_COLOURS.items()]
    fig.legend(handles=handles, loc="outside lower center", ncols=8, fontsize=8, frameon=False)
    if path is not None:
        fig.savefig(path, dpi=dpi)
    return fig
