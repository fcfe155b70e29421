"""Sweep benchmark: the paper's Fig. 19 (7 grid sizes × 20 seeds × splitting on/off).

Ours: ``introspect.evaluate.evaluate`` on the default set (``simulate(58, seed=1)``),
5 folds by trajectory, grid sizes 15–45, splitting on and off, the ``introspect`` method
(the CLI's ``introspect evaluate --seeds 20 --sizes 15,...,45 --splitting both
--no-baselines``), on all cores. ``--seeds S`` runs S seeds and also prints the time
extrapolated to 20 (every seed does the same work).

Peer: one point of the sweep (grid 30, seed 0, fold 0, splitting on and off) done the way
a user would wire it by hand: MiniSom (cosine, the same number of updates) for the map
and hmmlearn's ``CategoricalHMM`` (scaling) for EM over the same histories from the same
λ0, the same number of iterations as ours, both splitting settings. Ours on the same point
is ``BehaviourModel.fit`` plus ``refit_states(split=False)`` (one map for both), so the
ratio is per point of the sweep.

Run: ``python benchmarks/bench_sweep.py [--seeds 20] [--jobs -1] [--skip-peer]``
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
import warnings
from datetime import date
from typing import Any

SIZES = (15, 20, 25, 30, 35, 40, 45)
TARGET_S = 15 * 60


def _sweep(runs: Any, n_seeds: int, n_jobs: int) -> tuple[float, Any]:
    from introspect.evaluate import evaluate

    start = time.perf_counter()

    def progress(done: int, total: int) -> None:
        elapsed = time.perf_counter() - start
        print(
            f"\r  {done}/{total} points (seed, fold, grid size), {elapsed:.0f} s",
            end="",
            file=sys.stderr,
        )

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = evaluate(
            runs,
            folds=5,
            seeds=range(n_seeds),
            sizes=SIZES,
            splitting=(True, False),
            methods=("introspect",),
            n_jobs=n_jobs,
            progress=progress,
        )
    print(file=sys.stderr)
    return time.perf_counter() - start, result


def _point(runs: Any, peer: bool) -> dict[str, float]:
    """Ours and (optionally) the peer on grid 30, seed 0, fold 0, splitting on and off."""
    from introspect.codebook import wrap_histories
    from introspect.evaluate import kfold_runs
    from introspect.model import MAP_UPDATES_PER_CELL, BehaviourModel

    train_ids, _ = kfold_runs(list(runs.ids), 5, 0)[0]
    train = runs.subset(train_ids)
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        split = BehaviourModel(map_dim=30, random_state=0).fit(train)
        plain = split.refit_states(train, split=False)
    out = {"ours_s": time.perf_counter() - start}
    if not peer:
        return out

    from minisom import MiniSom

    from bench_learn import peer_em_seconds  # the same peer EM as the learning benchmark

    ladders = split.ladders(train)
    x = ladders.vectors
    start = time.perf_counter()
    som = MiniSom(30, 30, x.shape[1], sigma=15.0, learning_rate=0.5,
                  activation_distance="cosine", random_seed=0)  # fmt: skip
    som.train(x, MAP_UPDATES_PER_CELL * 30 * 30, random_order=True)
    peer_map = time.perf_counter() - start
    evidence = split.evidence_items(ladders)
    X, lengths = wrap_histories(evidence, ladders.lengths, split.map_.n_evidence)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        peer_em = sum(peer_em_seconds(model, X, lengths) for model in (split, plain))
    out.update({"peer_map_s": peer_map, "peer_em_s": peer_em, "peer_s": peer_map + peer_em})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=20, help="seeds 0..S-1 (default 20)")
    parser.add_argument("--jobs", type=int, default=-1, help="worker processes (default all)")
    parser.add_argument("--skip-peer", action="store_true", help="only time our code")
    args = parser.parse_args()

    from introspect.model import BehaviourModel
    from introspect.simulate import simulate

    print(
        f"machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores, python {platform.python_version()}, date {date.today()}"
    )
    runs = simulate(58, seed=1, n_jobs=2)
    with warnings.catch_warnings():  # warm the JIT caches
        warnings.simplefilter("ignore")
        BehaviourModel(map_dim=8, max_iter=2, random_state=0).fit(runs.subset(range(4)))

    point = _point(runs, peer=not args.skip_peer)
    print(f"one point (grid 30, split on + off): ours {point['ours_s']:.2f} s", end="")
    if "peer_s" in point:
        print(
            f", peer {point['peer_s']:.2f} s (MiniSom {point['peer_map_s']:.2f} s + hmmlearn "
            f"{point['peer_em_s']:.2f} s), peer / ours = {point['peer_s'] / point['ours_s']:.1f}"
        )
    else:
        print()

    elapsed, result = _sweep(runs, args.seeds, args.jobs)
    full = elapsed * 20 / args.seeds
    n_fits = len(SIZES) * args.seeds * 5 * 2
    print(f"sweep: {len(SIZES)} sizes × {args.seeds} seeds × 2 × 5 folds = {n_fits} fits")
    print(f"  wall {elapsed:.0f} s; 20 seeds: {full:.0f} s ({full / 60:.1f} min)")
    print(f"  target < {TARGET_S / 60:.0f} min: {'met' if full < TARGET_S else 'not met'}")
    summary = result.summary()
    print(f"{'grid':>5} {'split':>6} {'accuracy':>9} {'sd':>6} {'|xi|':>6} {'|Psi|':>6}")
    for _, row in summary.iterrows():
        print(
            f"{row['map_dim']:>5} {row['split']!s:>6} {row['accuracy_interpreted_mean']:>9.3f} "
            f"{row['accuracy_interpreted_std']:>6.3f} {row['n_evidence_mean']:>6.0f} "
            f"{row['n_states_mean']:>6.0f}"
        )


if __name__ == "__main__":
    main()
