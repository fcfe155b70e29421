"""Scale benchmark: Baum–Welch on 1×, 10× and 100× the default data set's histories.

The histories are those ``BehaviourModel(random_state=1).fit`` learns from on the
default set (``simulate(58, seed=1)``): its wrapped evidence histories, its observer
labels and its initial model λ0. Larger sets *tile* them (the 58 histories repeated
10 or 100 times): EM's cost depends on the number of steps, not on their novelty, so
tiling measures cost honestly, though not what a bigger fleet would learn.

Each row runs in a fresh process; its peak memory is Linux's VmHWM, reset just before
EM (``/proc/self/clear_refs``), so it is the peak while learning, imports aside. Every
run does the same fixed number of EM iterations (``tol=0``) after a JIT warm-up:

``local``        ``baum_welch`` on the concatenated histories in one process (2 threads),
                 with the (T, N) label-evidence weights in memory, as ``BehaviourModel.fit``
``sequential``   ``baum_welch_partitioned`` without a client: partition files read one
                 after the other in one process (2 threads), κ made from the labels
``dask``         ``baum_welch_partitioned`` on a ``LocalCluster`` of 2 worker processes
                 × 1 thread; memory and CPU time are measured in each worker
                 (``client.run``)

A partition holds ``P`` copies of the 58 histories (P = 1 or 10). The final models of
every partitioned run are compared with the ``local`` one of the same size.

With ``--levels`` every row runs the field levels' EM instead (the model's default):
``baum_welch_channels`` locally, ``baum_welch_channels_partitioned`` over partitions
that also hold each step's level codes; |Δλ| then covers φ too.

Run: ``python benchmarks/bench_scale.py [--scales 1,10,100] [--iterations 10] [--levels]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from datetime import date
from pathlib import Path
from typing import Any

import numpy as np

BASE = "base.npz"
MODEL = "model.npz"


def _status_mb(field: str) -> float:
    """A memory line of /proc/self/status (VmRSS, VmHWM), MiB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024  # reported in kB
    raise RuntimeError(f"no {field} in /proc/self/status")


def _usage(reset: bool = False) -> dict[str, float]:
    """This process: CPU seconds used, peak resident memory and resident memory now (MiB).

    With ``reset`` the peak (VmHWM) is first set back to the current resident memory
    (Linux's ``clear_refs``), so a later call reports the peak of what ran in between,
    not of the imports before. CPU seconds are the robust cost measure on a shared
    machine (wall time also counts other jobs' load).
    """
    if reset:
        Path("/proc/self/clear_refs").write_text("5")
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return {
        "cpu": usage.ru_utime + usage.ru_stime,
        "peak": _status_mb("VmHWM"),
        "now": _status_mb("VmRSS"),
    }


def prepare(workdir: Path, scales: list[int], parts: list[int]) -> dict[str, Any]:
    """Simulate and fit the default set once; write its histories and λ0; write partitions."""
    from introspect.codebook import wrap_histories
    from introspect.distributed import HistoryPartition, save_partition, wrap_labels
    from introspect.labels import NOMARK
    from introspect.levels import wrap_codes
    from introspect.model import BehaviourModel
    from introspect.simulate import simulate

    runs = simulate(58, seed=1, n_jobs=2)
    model = BehaviourModel(random_state=1).fit(runs)
    ladders = model.ladders(runs)
    evidence = model.evidence_items(ladders)
    X, lengths = wrap_histories(evidence, ladders.lengths, model.map_.n_evidence)
    nomark = model.label_set_.index(NOMARK)
    space = model.state_space_
    assert model.levels_ is not None  # the default model has field levels
    codes = wrap_codes(model.levels_.codes(ladders.zscores), ladders.lengths)
    np.savez(
        workdir / MODEL,
        startprob=space.startprob,
        transmat=space.transmat,
        emissionprob=space.emissionprob,
        ab=space.ab,
        kappa=model.kappa,
        nomark=nomark,
        window_labels=ladders.labels,
        window_lengths=ladders.lengths,
        n_levels=model.field_levels,
        level_weight=model.level_weight,
        item_weight=model.item_weight,
        level_prior=model.level_prior,
    )
    base = HistoryPartition(
        X, lengths, labels=wrap_labels(ladders.labels, ladders.lengths, nomark), codes=codes
    )
    save_partition(base, workdir / BASE)
    for p in parts:
        folder = workdir / f"p{p}"
        folder.mkdir()
        tiled = HistoryPartition(
            np.tile(base.X, p),
            np.tile(base.lengths, p),
            labels=np.tile(base.labels, p),
            codes=np.tile(base.codes, (p, 1)),
        )
        first = save_partition(tiled, folder / "part-00000.npz")
        for i in range(1, max(scales) // p):
            shutil.copyfile(first, folder / f"part-{i:05d}.npz")  # distinct files, same data
    return {
        "steps": int(X.shape[0]),
        "histories": int(lengths.shape[0]),
        "n_states": int(space.n_states),
        "n_symbols": int(space.emissionprob.shape[1]),
    }


def _load_model(workdir: Path) -> tuple[Any, Any, dict[str, Any]]:
    from introspect.distributed import LabelEvidence
    from introspect.hmm import HMMParams

    with np.load(workdir / MODEL) as f:
        params = HMMParams(f["startprob"], f["transmat"], f["emissionprob"])
        evidence = LabelEvidence(f["ab"], float(f["kappa"]), int(f["nomark"]))
        levels = {
            "n_levels": int(f["n_levels"]),
            "weight": float(f["level_weight"]),
            "item_weight": float(f["item_weight"]),
            "prior": float(f["level_prior"]),
        }
    return params, evidence, levels


def _warm_worker(base: str) -> float:
    """Load the compiled kernels in a worker (JIT cache) before anything is timed."""
    from introspect.distributed import HistoryPartition, load_partition, partition_statistics
    from introspect.hmm import HMMParams

    part = load_partition(base)
    small = HistoryPartition(part.X[: part.lengths[0]], part.lengths[:1])
    n_symbols = int(part.X.max()) + 1
    n = 3
    params = HMMParams(
        np.full(n, 1 / n), np.full((n, n), 1 / n), np.full((n, n_symbols), 1 / n_symbols)
    )
    return partition_statistics(params, small).log_likelihood


def _em_usage(out: dict[str, Any], before: dict[str, float], after: dict[str, float]) -> None:
    out["cpu_seconds"] = after["cpu"] - before["cpu"]
    out["peak_mb"] = after["peak"]
    out["growth_mb"] = after["peak"] - before["now"]  # peak during EM over the memory before


def child(
    mode: str, scale: int, part: int, iterations: int, workdir: Path, with_levels: bool
) -> dict[str, Any]:
    """Run one row in this (fresh) process; return its measurements."""
    from introspect.codebook import label_evidence_rows
    from introspect.distributed import baum_welch_channels_partitioned, baum_welch_partitioned
    from introspect.errors import ConvergenceWarning
    from introspect.hmm import baum_welch
    from introspect.hmm.em import baum_welch_channels

    params, evidence, levels = _load_model(workdir)
    phi = None

    def partitioned(paths: Any, **kwargs: Any) -> Any:
        if not with_levels:
            return baum_welch_partitioned(params, paths, **kwargs), None
        n_levels = levels["n_levels"]
        settings = {k: v for k, v in levels.items() if k != "n_levels"}
        return baum_welch_channels_partitioned(params, paths, n_levels, **settings, **kwargs)

    warnings.simplefilter("ignore", ConvergenceWarning)  # a fixed number of iterations
    _warm_worker(str(workdir / BASE))
    baum_welch(params, *_tiny(workdir), max_iter=2, tol=0.0)
    out: dict[str, Any] = {"mode": mode, "scale": scale, "part": part}
    if mode == "local":
        before = _usage(reset=True)
        with np.load(workdir / BASE) as f:
            X, lengths = np.tile(f["X"], scale), np.tile(f["lengths"], scale)
            codes = np.tile(f["codes"], (scale, 1))
        with np.load(workdir / MODEL) as f:
            window_labels = np.tile(f["window_labels"], scale)
            window_lengths = np.tile(f["window_lengths"], scale)
        start = time.perf_counter()
        weights = label_evidence_rows(
            window_labels, window_lengths, evidence.ab, evidence.kappa, evidence.nomark
        )
        out["weights_seconds"] = time.perf_counter() - start
        start = time.perf_counter()
        if with_levels:
            n_levels = levels["n_levels"]
            settings = {k: v for k, v in levels.items() if k != "n_levels"}
            result, phi = baum_welch_channels(
                params, X, lengths, codes, n_levels, weights=weights, max_iter=iterations,
                tol=0.0, **settings,
            )  # fmt: skip
        else:
            result = baum_welch(params, X, lengths, weights=weights, max_iter=iterations, tol=0.0)
        out["seconds"] = time.perf_counter() - start
        _em_usage(out, before, _usage())
    else:
        paths = sorted((workdir / f"p{part}").glob("part-*.npz"))[: scale // part]
        out["partitions"] = len(paths)
        if mode == "sequential":
            before = _usage(reset=True)
            start = time.perf_counter()
            result, phi = partitioned(paths, weights=evidence, max_iter=iterations, tol=0.0)
            out["seconds"] = time.perf_counter() - start
            _em_usage(out, before, _usage())
        else:
            from distributed import Client, LocalCluster

            with (
                LocalCluster(
                    n_workers=2,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address="127.0.0.1:0",
                ) as cluster,
                Client(cluster) as client,
            ):
                client.run(_warm_worker, str(workdir / BASE))
                workers_before = client.run(_usage, reset=True)
                before = _usage(reset=True)
                start = time.perf_counter()
                result, phi = partitioned(
                    paths, client=client, weights=evidence, max_iter=iterations, tol=0.0
                )
                out["seconds"] = time.perf_counter() - start
                after = _usage()
                workers_after = client.run(_usage)
            workers = []
            for address, usage in workers_after.items():
                row: dict[str, Any] = {}
                _em_usage(row, workers_before[address], usage)
                workers.append(row)
            out["workers"] = workers
            out["cpu_seconds"] = sum(w["cpu_seconds"] for w in workers)
            out["peak_mb"] = max(w["peak_mb"] for w in workers)
            out["growth_mb"] = max(w["growth_mb"] for w in workers)
            client_row: dict[str, Any] = {}
            _em_usage(client_row, before, after)
            out["client"] = client_row  # the client, the scheduler and the M-step
    out["iterations"] = int(result.n_iter)
    out["log_likelihood"] = float(result.log_likelihoods[-1])
    np.savez(
        workdir / f"result-{mode}-{scale}-{part}.npz",
        transmat=result.params.transmat,
        emissionprob=result.params.emissionprob,
        channel_prob=np.zeros(0) if phi is None else phi,
    )
    return out


def _tiny(workdir: Path) -> tuple[Any, Any]:
    with np.load(workdir / BASE) as f:
        length = int(f["lengths"][0])
        return f["X"][:length], f["lengths"][:1]


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return (
        f"{platform.platform()}, {cpu}, {os.cpu_count()} CPUs, {memory:.0f} GiB, "
        f"python {platform.python_version()}, date {date.today()}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scales", default="1,10,100", help="data sizes, in default sets")
    parser.add_argument("--iterations", type=int, default=10, help="EM iterations per run")
    parser.add_argument(
        "--levels", action="store_true", help="the field levels' EM (the model's default)"
    )
    parser.add_argument("--child", nargs=4, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        mode, scale, part, workdir = args.child
        row = child(mode, int(scale), int(part), args.iterations, Path(workdir), args.levels)
        print(json.dumps(row))
        return

    import dask
    import distributed
    import numba

    scales = [int(s) for s in args.scales.split(",")]
    parts = [p for p in (1, 10) if p <= max(scales)]
    print(f"machine: {_machine()}")
    print(f"load average at the start: {', '.join(f'{x:.1f}' for x in os.getloadavg())}")
    print(
        f"numpy {np.__version__}, numba {numba.__version__}, dask {dask.__version__}, "
        f"distributed {distributed.__version__}; {args.iterations} EM iterations per run"
        + ("; the field levels' EM" if args.levels else "; the items-only EM")
    )
    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp)
        start = time.perf_counter()
        info = prepare(workdir, scales, parts)
        print(
            f"default set: {info['histories']} histories, {info['steps']} steps (wrapped), "
            f"N = {info['n_states']} states, M = {info['n_symbols']} evidence items "
            f"(prepared in {time.perf_counter() - start:.0f} s)"
        )
        plan = [("local", s, 0) for s in scales]
        plan += [("sequential", s, 1) for s in scales]
        plan += [("dask", s, p) for p in parts for s in scales if s >= p]
        rows = []
        for mode, scale, part in plan:
            cmd = [sys.executable, __file__, "--iterations", str(args.iterations), "--child",
                   mode, str(scale), str(part), str(workdir)]  # fmt: skip
            if args.levels:
                cmd.append("--levels")
            done = subprocess.run(cmd, check=True, capture_output=True, text=True)
            rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
        _report(rows, info, workdir)


def _report(rows: list[dict[str, Any]], info: dict[str, Any], workdir: Path) -> None:
    local = {r["scale"]: r for r in rows if r["mode"] == "local"}
    print(
        f"{'mode':<11} {'data':>5} {'part.':>5} {'steps':>9} {'wall s/it':>9} {'CPU s/it':>8} "
        f"{'CPU/1×':>7} {'peak MiB':>8} {'EM +MiB':>7} {'max |Δλ|':>9}"
    )
    for r in rows:
        steps = info["steps"] * r["scale"]
        wall = r["seconds"] / r["iterations"]
        cpu = r["cpu_seconds"] / r["iterations"]
        delta = "—"
        if r["mode"] != "local" and r["scale"] in local:
            with (
                np.load(workdir / f"result-{r['mode']}-{r['scale']}-{r['part']}.npz") as a,
                np.load(workdir / f"result-local-{r['scale']}-0.npz") as b,
            ):
                diff = max(
                    np.abs(a[k] - b[k]).max(initial=0.0)
                    for k in ("transmat", "emissionprob", "channel_prob")
                )
            delta = f"{diff:.1e}"
        part = "—" if r["mode"] == "local" else f"{r['part']}×"
        print(
            f"{r['mode']:<11} {r['scale']:>4}× {part:>5} {steps:>9} {wall:>9.3f} {cpu:>8.3f} "
            f"{cpu / r['scale']:>7.4f} {r['peak_mb']:>8.0f} {r['growth_mb']:>7.0f} {delta:>9}"
        )
        if r["mode"] == "dask":
            w = ", ".join(f"{x['peak_mb']:.0f} (+{x['growth_mb']:.0f})" for x in r["workers"])
            c = r["client"]
            print(
                f"{'':<11} workers' peak MiB {w}; client+scheduler peak {c['peak_mb']:.0f} MiB "
                f"(+{c['growth_mb']:.0f}), CPU {c['cpu_seconds'] / r['iterations']:.3f} s/it"
            )
        if r["mode"] == "local":
            print(f"{'':<11} κ weights built in {r['weights_seconds']:.2f} s (not in s/it)")
    print(
        "wall/CPU s/it: per EM iteration (dask CPU: both workers); CPU/1×: CPU s/it per "
        "default set of data; peak MiB: max RSS of the process doing the E-step (dask: the "
        "larger worker); EM +MiB: that peak over its resident memory before EM; max |Δλ|: "
        "largest difference of δ, θ from the local run of the same size"
    )
    print(f"load average at the end: {', '.join(f'{x:.1f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
