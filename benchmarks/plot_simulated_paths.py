"""Draw docs/figures/simulated_paths.png: six runs of the default set, coloured by truth.

Picks, from the default set (seed 1), a sparse run, two cluttered runs with hesitation,
two trap runs with a search, and one failure, and draws their true paths over the
obstacles with :func:`introspect.simulate.plot.plot_paths`.

Run: ``python benchmarks/plot_simulated_paths.py [output.png]``
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from introspect.simulate import SimRun, generate_run
from introspect.simulate.plot import plot_paths

OUT = Path(__file__).resolve().parents[1] / "docs" / "figures" / "simulated_paths.png"


def main() -> None:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else OUT
    runs = [generate_run(i, seed=1) for i in range(58)]

    def has(run: SimRun, name: str) -> bool:
        return bool(np.any(np.asarray(run.trajectory.truth) == name))

    picks: list[int] = []

    def take(pred: Callable[[SimRun], bool], count: int) -> None:
        for i, run in enumerate(runs):
            if count == 0 or len(picks) >= 6:
                return
            if i not in picks and pred(run):
                picks.append(i)
                count -= 1

    take(lambda r: r.outcome == "success" and r.world.clutter < 0.3 and not r.world.trap, 1)
    take(
        lambda r: (
            r.outcome == "success"
            and r.world.clutter > 0.6
            and has(r, "hesitation")
            and not r.world.trap
        ),
        2,
    )
    take(lambda r: r.outcome == "success" and r.world.trap and has(r, "search"), 2)
    take(lambda r: r.outcome != "success" and r.world.hazard != "none", 1)
    out.parent.mkdir(parents=True, exist_ok=True)
    plot_paths([runs[i] for i in sorted(picks)], out, dpi=80)
    print(f"wrote {out} with runs {sorted(picks)}")


if __name__ == "__main__":
    main()
