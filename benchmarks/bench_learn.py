"""Whole-job benchmark: learning a model from the default 58-run set, and 10× that data.

Ours: ``BehaviourModel().fit`` (features → map → code book → EM). The peer is the job a
user would otherwise wire by hand: MiniSom (cosine, online, the same passes) for the map
and hmmlearn's ``CategoricalHMM`` (scaling) for EM over the same histories, the same
number of EM iterations. Each size runs in a fresh process so its peak memory (max RSS)
is its own. The 10× set repeats the default runs under new ids: learning time depends
on the amount of data, not on its novelty.

Run: ``python benchmarks/bench_learn.py [--skip-peer]``
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import time
from datetime import date

import numpy as np


def _data(scale: int):  # type: ignore[no-untyped-def]
    from introspect.simulate import simulate
    from introspect.trajectories import Trajectories, Trajectory

    base = simulate(58, seed=1, n_jobs=2)
    if scale == 1:
        return base
    runs = [
        Trajectory(f"{r.id}.{k}", r.t, r.raw, r.labels, r.truth) for k in range(scale) for r in base
    ]
    return Trajectories(tuple(runs), base.columns, base.label_set, base.rate_hz)


def child(scale: int, peer: bool) -> None:
    """Measure one size in this process and print one JSON line."""
    import warnings

    from introspect.model import BehaviourModel

    runs = _data(scale)
    # warm the JIT caches on a small fit so compile time is not counted
    BehaviourModel(map_dim=8, max_iter=2, random_state=0).fit(runs.subset(range(4)))
    base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = BehaviourModel(random_state=1).fit(runs)
    ours = time.perf_counter() - start
    result = {
        "scale": scale,
        "windows": model.n_windows_,
        "ours_s": ours,
        "stages": model.timings_,
        "em_iterations": model.n_iter_,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "rss_growth_mb": (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base_rss) / 1024,
    }
    if peer:
        result.update(_peer(model, runs))
    print(json.dumps(result))


def _peer(model, runs) -> dict[str, float]:  # type: ignore[no-untyped-def]
    from minisom import MiniSom

    from introspect.codebook import wrap_histories

    ladders = model.ladders(runs)
    x = ladders.vectors
    start = time.perf_counter()
    som = MiniSom(
        30,
        30,
        x.shape[1],
        sigma=15.0,
        learning_rate=0.5,
        activation_distance="cosine",
        random_seed=1,
    )
    som.train(x, 10 * x.shape[0], random_order=False)
    som_s = time.perf_counter() - start

    evidence = model.evidence_items(ladders)
    X, lengths = wrap_histories(evidence, ladders.lengths, model.map_.n_evidence)
    em_s = peer_em_seconds(model, X, lengths)
    return {"peer_som_s": som_s, "peer_em_s": em_s, "peer_s": som_s + em_s}


def peer_em_seconds(model, X, lengths) -> float:  # type: ignore[no-untyped-def]
    """Seconds hmmlearn's ``CategoricalHMM`` takes for ``model``'s EM, from its λ0.

    The same histories, the same number of iterations (``model.n_iter_``), only the
    transitions and emissions learned, as ``BehaviourModel.fit`` does.
    """
    import logging

    from hmmlearn.hmm import CategoricalHMM

    # hmmlearn logs a warning per fit for states EM leaves unvisited; the timing is the point
    logging.getLogger("hmmlearn").setLevel(logging.ERROR)
    space = model.state_space_
    hmm = CategoricalHMM(
        n_components=space.n_states,
        implementation="scaling",
        params="te",
        init_params="",
        n_iter=model.n_iter_,
        tol=0.0,
    )
    hmm.startprob_ = space.startprob
    hmm.transmat_ = space.transmat
    hmm.emissionprob_ = space.emissionprob
    start = time.perf_counter()
    hmm.fit(X.reshape(-1, 1), lengths)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--peer", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--skip-peer", action="store_true", help="only time our code")
    args = parser.parse_args()
    if args.child is not None:
        child(args.child, args.peer)
        return

    print(
        f"machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
        f"python {platform.python_version()}, date {date.today()}"
    )
    rows = []
    for scale in (1, 10):
        cmd = [sys.executable, __file__, "--child", str(scale)]
        if scale == 1 and not args.skip_peer:
            cmd.append("--peer")
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        rows.append(json.loads(out.strip().splitlines()[-1]))
    one, ten = rows
    print(
        f"{'data':>6} {'windows':>8} {'ours s':>8} {'map s':>7} {'EM s':>7} {'EM it':>6} "
        f"{'peak MB':>8}"
    )
    for r in rows:
        print(
            f"{r['scale']:>5}× {r['windows']:>8} {r['ours_s']:>8.2f} {r['stages']['map']:>7.2f} "
            f"{r['stages']['em']:>7.2f} {r['em_iterations']:>6} {r['peak_rss_mb']:>8.0f}"
        )
    if "peer_s" in one:
        print(
            f"peer on 1×: MiniSom {one['peer_som_s']:.2f} s + hmmlearn EM "
            f"{one['peer_em_s']:.2f} s = {one['peer_s']:.2f} s; "
            f"ours {one['ours_s']:.2f} s; ratio {one['peer_s'] / one['ours_s']:.1f}×"
        )
    per_window = np.array([r["ours_s"] / r["windows"] for r in rows])
    print(
        f"time ratio 10×/1×: {ten['ours_s'] / one['ours_s']:.2f} (target ≤ 11); "
        f"per-window cost ratio {per_window[1] / per_window[0]:.2f}; "
        f"peak RSS ratio {ten['peak_rss_mb'] / one['peak_rss_mb']:.2f} (data ratio 10)"
    )


if __name__ == "__main__":
    main()
