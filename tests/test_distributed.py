"""Scale-out: the joblib/Dask backend switch and partitioned Baum–Welch against the one-process run.

The reference for every partitioned fit is :func:`introspect.hmm.baum_welch` on the
concatenated histories (itself tested against hmmlearn and brute force). Clusters are
in-process ``LocalCluster`` objects with two single-thread workers: threads for most
tests (fast to start), worker processes where pickling and separate memory matter.
"""

from __future__ import annotations

import functools
import os
import socket
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import dask
import numpy as np
import pytest
from distributed import Client, LocalCluster, get_task_stream
from joblib import Parallel, delayed
from joblib.parallel import get_active_backend

from hmm_helpers import sharp_problem
from introspect.codebook import label_evidence_weights, wrap_histories
from introspect.distributed import (
    SCHEDULER_ENV,
    HistoryPartition,
    LabelEvidence,
    baum_welch_channels_partitioned,
    baum_welch_partitioned,
    load_partition,
    parallel_backend,
    partition_statistics,
    resolve_scheduler,
    save_partition,
    split_histories,
    wrap_labels,
    write_partitions,
)
from introspect.errors import ConfigError, ConvergenceWarning, InputError, ModelError
from introspect.evaluate import evaluate
from introspect.hmm import EMResult, HMMParams, baum_welch
from introspect.hmm.em import baum_welch_channels
from introspect.simulate import simulate
from introspect.trajectories import Trajectories

FloatArray = np.ndarray
TOL = 1e-10  # partitioned vs one-process: only the order of the additions differs


# --------------------------------------------------------------------------- fixtures

# The scheduler serves HTTP (health, metrics) even without a dashboard, on port 8787 when
# dashboard_address is None: a second cluster alive at the same time would then warn
# that the port is taken. A free loopback port avoids that and stays on this machine.
HTTP = "127.0.0.1:0"


@pytest.fixture(scope="module")
def thread_cluster() -> Iterator[LocalCluster]:
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=HTTP
    ) as cluster:
        yield cluster


@pytest.fixture(scope="module")
def process_cluster() -> Iterator[LocalCluster]:
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=HTTP
    ) as cluster:
        yield cluster


@pytest.fixture
def client(thread_cluster: LocalCluster) -> Iterator[Client]:
    with Client(thread_cluster) as c:
        yield c


@pytest.fixture
def no_env(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(SCHEDULER_ENV, raising=False)


def _stochastic(rng: np.random.Generator, shape: tuple[int, int], zero_frac: float) -> Any:
    values = rng.random(shape) + 0.05
    values[rng.random(shape) < zero_frac] = 0.0
    values[np.arange(shape[0]), rng.integers(0, shape[1], shape[0])] += 0.5  # no zero row
    return values / values.sum(axis=1, keepdims=True)


def _sample(rng: np.random.Generator, params: HMMParams, lengths: Any) -> Any:
    """Histories drawn from the model, so every one has positive probability."""
    out = []
    for length in lengths:
        state = rng.choice(params.n_states, p=params.startprob)
        for _ in range(int(length)):
            out.append(rng.choice(params.n_symbols, p=params.emissionprob[state]))
            state = rng.choice(params.n_states, p=params.transmat[state])
    return np.array(out, dtype=np.int64)


def _problem(seed: int, n_hist: int = 40, n_states: int = 6, n_symbols: int = 9):
    """A random model with structural zeros and histories sampled from it."""
    rng = np.random.default_rng(seed)
    start = rng.random(n_states) + 0.1
    params = HMMParams(
        start / start.sum(),
        _stochastic(rng, (n_states, n_states), 0.3),
        _stochastic(rng, (n_states, n_symbols), 0.3),
    )
    lengths = rng.integers(1, 70, size=n_hist)
    return params, _sample(rng, params, lengths), lengths, rng


def _assert_close(result: EMResult, reference: EMResult) -> None:
    assert result.n_iter == reference.n_iter
    assert result.converged == reference.converged
    assert result.empty_states == reference.empty_states
    np.testing.assert_allclose(result.params.transmat, reference.params.transmat, rtol=0, atol=TOL)
    np.testing.assert_allclose(
        result.params.emissionprob, reference.params.emissionprob, rtol=0, atol=TOL
    )
    np.testing.assert_array_equal(result.params.startprob, reference.params.startprob)
    np.testing.assert_allclose(result.log_likelihoods, reference.log_likelihoods, rtol=TOL, atol=0)
    # structural zeros stay exactly zero, as in baum_welch
    np.testing.assert_array_equal(
        result.params.transmat == 0, reference.params.transmat == 0, strict=True
    )


def _assert_identical(a: EMResult, b: EMResult) -> None:
    assert a.n_iter == b.n_iter
    assert np.array_equal(a.params.transmat, b.params.transmat)
    assert np.array_equal(a.params.emissionprob, b.params.emissionprob)
    assert np.array_equal(a.log_likelihoods, b.log_likelihoods)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# --------------------------------------------------------------------------- parallel_backend


def test_resolve_scheduler(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(SCHEDULER_ENV, raising=False)
    assert resolve_scheduler(None) is None
    assert resolve_scheduler("tcp://h:1") == "tcp://h:1"
    monkeypatch.setenv(SCHEDULER_ENV, " tcp://env:8786 ")
    assert resolve_scheduler(None) == "tcp://env:8786"
    assert resolve_scheduler("tcp://arg:1") == "tcp://arg:1"  # the argument wins
    assert resolve_scheduler("local") is None  # forces local processes
    monkeypatch.setenv(SCHEDULER_ENV, "")
    assert resolve_scheduler(None) is None


def test_without_a_scheduler_joblib_keeps_its_local_processes(no_env: None) -> None:
    before = type(get_active_backend()[0])
    with parallel_backend(None) as client:
        assert client is None
        backend = type(get_active_backend()[0])
    assert backend is before
    assert backend.__name__ == "LokyBackend"


def test_unreachable_scheduler_is_a_config_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(SCHEDULER_ENV, raising=False)
    address = f"tcp://127.0.0.1:{_free_port()}"  # nothing listens there
    with (
        pytest.raises(ConfigError, match=r"cannot reach the Dask scheduler at 'tcp://127\.0\.0\.1"),
        parallel_backend(address, timeout=2),
    ):
        pytest.fail("the block must not run")
    monkeypatch.setenv(SCHEDULER_ENV, address)
    with pytest.raises(ConfigError, match=f"from {SCHEDULER_ENV}.*unset {SCHEDULER_ENV}"):  # noqa: SIM117
        with parallel_backend(None, timeout=2):
            pytest.fail("the block must not run")
    with pytest.raises(ConfigError, match="not a Dask scheduler address"):  # noqa: SIM117
        with parallel_backend("tcp://127.0.0.1:notaport"):
            pytest.fail("the block must not run")
    with pytest.raises(ConfigError, match="timeout must be a positive number"):  # noqa: SIM117
        with parallel_backend(address, timeout=0):
            pytest.fail("the block must not run")


def _where() -> str:
    return threading.current_thread().name


def test_joblib_runs_on_the_cluster_inside_the_block(
    thread_cluster: LocalCluster, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(SCHEDULER_ENV, raising=False)
    with parallel_backend(thread_cluster.scheduler_address) as client:
        assert client is not None
        assert type(get_active_backend()[0]).__name__ == "DaskDistributedBackend"
        names = Parallel(n_jobs=1)(delayed(_where)() for _ in range(4))
    assert all("Dask" in name for name in names)  # the workers' threads, whatever n_jobs
    assert client.status == "closed"
    assert type(get_active_backend()[0]).__name__ == "LokyBackend"
    monkeypatch.setenv(SCHEDULER_ENV, thread_cluster.scheduler_address)
    with parallel_backend() as from_env:
        assert from_env is not None
        assert from_env.scheduler_info()["address"] == thread_cluster.scheduler_address
    with parallel_backend("local") as forced_local:
        assert forced_local is None
        assert type(get_active_backend()[0]).__name__ == "LokyBackend"


@pytest.fixture(scope="module")
def small_runs() -> Trajectories:
    return simulate(n_runs=8, seed=1)


def test_evaluate_on_a_cluster_gives_the_local_tables(
    small_runs: Trajectories, process_cluster: LocalCluster, no_env: None
) -> None:
    settings: dict[str, Any] = {
        "folds": 2,
        "seeds": (0, 1),
        "sizes": (6,),
        "methods": ("introspect", "no_split", "ceiling"),
        "params": {"map_passes": 3},
    }
    local = evaluate(small_runs, n_jobs=1, **settings)
    with parallel_backend(process_cluster.scheduler_address) as client:
        with get_task_stream(client) as stream:
            remote = evaluate(small_runs, n_jobs=-1, **settings)
        assert len(stream.data) > 0  # the folds ran as tasks on the workers
    numeric = local.table.drop(columns=["evidence"])
    assert len(numeric) == 2 * 2 * 3
    import pandas.testing as pdt

    pdt.assert_frame_equal(remote.table.drop(columns=["evidence"]), numeric, check_exact=True)
    for a, b in zip(local.table["evidence"], remote.table["evidence"], strict=True):
        assert (a is None and b is None) or np.array_equal(a, b)
    assert local.confusion.keys() == remote.confusion.keys()
    for method, matrix in local.confusion.items():
        np.testing.assert_array_equal(remote.confusion[method], matrix)


# --------------------------------------------------------------------------- partitions


def test_split_histories_keeps_histories_whole_and_in_order() -> None:
    _, X, lengths, rng = _problem(1, n_hist=30)
    w = rng.random((X.shape[0], 6))
    parts = split_histories(X, lengths, weights=w, max_steps=150)
    assert len(parts) > 3
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    for part in parts:
        assert part.n_steps <= 150 or part.n_histories == 1
    np.testing.assert_array_equal(np.concatenate([p.X for p in parts]), X)
    np.testing.assert_array_equal(np.concatenate([p.lengths for p in parts]), lengths)
    np.testing.assert_array_equal(np.concatenate([p.weights for p in parts]), w)  # type: ignore[misc]
    assert sum(p.n_histories for p in parts) == lengths.shape[0]
    assert parts[0].n_steps == offsets[parts[0].n_histories]
    one = split_histories(X, lengths, max_steps=1)
    assert [p.n_histories for p in one] == [1] * lengths.shape[0]
    with pytest.raises(ConfigError, match="max_steps must be an integer >= 1"):
        split_histories(X, lengths, max_steps=0)


@pytest.mark.parametrize("suffix", [".npz", ".parquet"])
def test_partition_files_round_trip(tmp_path: Path, suffix: str) -> None:
    _, X, lengths, rng = _problem(2, n_hist=12)
    codes = rng.integers(-1, 5, (X.shape[0], 3))
    part = HistoryPartition(
        X, lengths, rng.random((X.shape[0], 6)), rng.integers(0, 4, X.shape[0]), codes
    )
    back = load_partition(save_partition(part, tmp_path / f"p{suffix}"))
    for name in ("X", "lengths", "weights", "labels", "codes"):
        np.testing.assert_array_equal(getattr(back, name), getattr(part, name))
    bare = load_partition(save_partition(HistoryPartition(X, lengths), tmp_path / f"q{suffix}"))
    assert bare.weights is None
    assert bare.labels is None
    assert bare.codes is None
    paths = write_partitions(tmp_path / "many", X, lengths, max_steps=100, suffix=suffix)
    assert [p.name for p in paths][:2] == [f"part-00000{suffix}", f"part-00001{suffix}"]
    np.testing.assert_array_equal(np.concatenate([load_partition(p).X for p in paths]), X)


def test_label_evidence_equals_the_code_books_weights() -> None:
    rng = np.random.default_rng(3)
    n_labels, nomark = 5, 4
    lengths = rng.integers(1, 30, size=7)
    labels = rng.integers(0, n_labels, size=int(lengths.sum()))
    ab = np.array([-1, 0, 0, 1, 2, 3, 3, 4, -1])  # supplementary states first and last
    evidence = rng.integers(0, 10, size=labels.shape[0])
    X, _ = wrap_histories(evidence, lengths, 10)
    wrapped = wrap_labels(labels, lengths, nomark)
    assert wrapped.shape == X.shape
    assert np.all(wrapped[X >= 10] == nomark)  # e_start and e_end carry nomark
    for kappa in (0.0, 0.1, 1.0):
        expected = label_evidence_weights(labels, lengths, ab, kappa, nomark)
        got = LabelEvidence(ab, kappa, nomark).weights(wrapped)
        np.testing.assert_array_equal(got, expected)
    with pytest.raises(ConfigError, match=r"kappa must be in \[0, 1\]"):
        LabelEvidence(ab, 1.5, nomark)


# --------------------------------------------------------------------------- partitioned EM


@pytest.mark.parametrize("kind", ["unweighted", "weights", "labels"])
def test_partitioned_em_in_process_equals_baum_welch(kind: str) -> None:
    params, X, lengths, rng = _problem(4)
    ab = np.array([0, 0, 1, 2, 2, 3])
    labels = rng.integers(0, 5, size=X.shape[0])  # 4 = nomark
    evidence = LabelEvidence(ab, 0.2, 4) if kind == "labels" else None
    w = None
    if kind == "weights":
        w = rng.random((X.shape[0], 6)) + 0.05
    elif kind == "labels":
        w = evidence.weights(labels)  # type: ignore[union-attr]
    reference = baum_welch(params, X, lengths, weights=w, max_iter=500, tol=1e-4)
    parts = split_histories(
        X,
        lengths,
        weights=w if kind == "weights" else None,
        labels=labels if kind == "labels" else None,
        max_steps=200,
    )
    assert len(parts) >= 5
    result = baum_welch_partitioned(params, parts, weights=evidence, max_iter=500, tol=1e-4)
    assert result.converged
    _assert_close(result, reference)
    one_thread = baum_welch_partitioned(
        params, parts, weights=evidence, max_iter=500, tol=1e-4, n_threads=1
    )
    _assert_identical(one_thread, result)  # threads never change the sums


def _channel_problem(seed: int) -> tuple[HMMParams, Any, Any, Any, Any]:
    """A random model, histories, κ labels and 3 channels of 4 codes (-1 at some steps)."""
    params, X, lengths, rng = _problem(seed)
    codes = rng.integers(0, 4, (X.shape[0], 3))
    codes[rng.random(X.shape[0]) < 0.05] = -1
    labels = rng.integers(0, 5, size=X.shape[0])  # 4 = nomark
    return params, X, lengths, codes, labels


CHANNELS = {"weight": 0.4, "item_weight": 0.7, "prior": 0.5, "max_iter": 500, "tol": 1e-5}


def test_partitioned_channel_em_equals_baum_welch_channels() -> None:
    """The field levels' EM over partitions: the one-process EM, with κ, to rounding."""
    params, X, lengths, codes, labels = _channel_problem(7)
    evidence = LabelEvidence(np.array([0, 0, 1, 2, 2, 3]), 0.2, 4)
    reference, phi = baum_welch_channels(
        params, X, lengths, codes, 4, weights=evidence.weights(labels), **CHANNELS
    )
    assert reference.converged
    assert reference.n_iter > 5
    parts = split_histories(X, lengths, labels=labels, codes=codes, max_steps=200)
    assert len(parts) >= 5
    result, got = baum_welch_channels_partitioned(params, parts, 4, weights=evidence, **CHANNELS)
    _assert_close(result, reference)
    np.testing.assert_allclose(got, phi, rtol=0, atol=TOL)
    one_thread, same = baum_welch_channels_partitioned(
        params, parts, 4, weights=evidence, n_threads=1, **CHANNELS
    )
    _assert_identical(one_thread, result)
    np.testing.assert_array_equal(same, got)
    whole = HistoryPartition(X, lengths, evidence.weights(labels), codes=codes)
    single, single_phi = baum_welch_channels_partitioned(params, [whole], 4, **CHANNELS)
    _assert_identical(single, reference)  # one partition: the same sums in the same order
    np.testing.assert_array_equal(single_phi, phi)


def test_partitioned_channel_em_on_a_cluster_is_the_local_run(
    client: Client, tmp_path: Path
) -> None:
    params, X, lengths, codes, labels = _channel_problem(8)
    evidence = LabelEvidence(np.array([0, 0, 1, 2, 2, 3]), 0.2, 4)
    settings = {**CHANNELS, "max_iter": 4, "tol": 0.0}
    parts = split_histories(X, lengths, labels=labels, codes=codes, max_steps=250)
    paths = write_partitions(
        tmp_path / "pq", X, lengths, labels=labels, codes=codes, max_steps=250, suffix=".parquet"
    )
    with pytest.warns(ConvergenceWarning):
        local, phi = baum_welch_channels_partitioned(params, parts, 4, weights=evidence, **settings)
    with pytest.warns(ConvergenceWarning):
        remote, remote_phi = baum_welch_channels_partitioned(
            params, paths, 4, client=client, weights=evidence, **settings
        )
    _assert_identical(remote, local)
    np.testing.assert_array_equal(remote_phi, phi)


def test_partitioned_channel_em_errors_name_what_is_wrong() -> None:
    params, X, lengths, codes, _ = _channel_problem(9)
    without = split_histories(X, lengths, max_steps=300)
    with pytest.raises(InputError, match=r"partition 0 .*has none; save the partitions with codes"):
        baum_welch_channels_partitioned(params, without, 4)
    with pytest.raises(InputError, match=r"codes must be in \[-1, 3\)"):
        baum_welch_channels_partitioned(params, split_histories(
            X, lengths, codes=codes, max_steps=300), 3)  # fmt: skip
    mixed = [
        HistoryPartition(X[:100], np.array([100]), codes=codes[:100]),
        HistoryPartition(X[100:200], np.array([100]), codes=codes[100:200, :2]),
    ]
    with pytest.raises(InputError, match="different numbers of code channels"):
        baum_welch_channels_partitioned(params, mixed, 4)
    with pytest.raises(ConfigError, match="weight must be in"):
        baum_welch_channels_partitioned(params, without, 4, weight=0.0)
    with pytest.raises(InputError, match="codes must have shape"):
        HistoryPartition(X, lengths, codes=codes[:10])


def test_one_partition_is_baum_welch_bit_for_bit() -> None:
    params, X, lengths, _ = _problem(5)
    reference = baum_welch(params, X, lengths, max_iter=500, tol=1e-4)
    result = baum_welch_partitioned(params, [HistoryPartition(X, lengths)], max_iter=500, tol=1e-4)
    _assert_identical(result, reference)


def test_partitioned_em_goes_sparse_as_baum_welch_does() -> None:
    initial, X, lengths = sharp_problem(1)
    with pytest.warns(ConvergenceWarning):
        reference = baum_welch(initial, X, lengths, max_iter=20, tol=0.0)
    with pytest.warns(ConvergenceWarning):
        whole = baum_welch_partitioned(
            initial, [HistoryPartition(X, lengths)], max_iter=20, tol=0.0
        )
    _assert_identical(whole, reference)  # the same E-steps, dense then sparse
    with pytest.warns(ConvergenceWarning):
        parts = baum_welch_partitioned(
            initial, split_histories(X, lengths, max_steps=700), max_iter=20, tol=0.0
        )
    _assert_close(parts, reference)


def _load_npz(path: str) -> HistoryPartition:
    """A user's loader: any function the workers can import."""
    return load_partition(path)


def _four_iterations(params: HMMParams, sources: Any, **kwargs: Any) -> EMResult:
    """Four EM iterations (enough to compare runs bit for bit, cheap on a cluster)."""
    with pytest.warns(ConvergenceWarning, match="stopped at max_iter=4"):
        return baum_welch_partitioned(params, sources, max_iter=4, tol=0.0, **kwargs)


def test_partitioned_em_on_a_cluster_is_the_local_run_bit_for_bit(
    client: Client, tmp_path: Path
) -> None:
    params, X, lengths, rng = _problem(6, n_hist=50)
    w = rng.random((X.shape[0], 6)) + 0.05
    parts = split_histories(X, lengths, weights=w, max_steps=250)
    _assert_close(
        baum_welch_partitioned(params, parts, max_iter=500, tol=1e-4),
        baum_welch(params, X, lengths, weights=w, max_iter=500, tol=1e-4),
    )
    local = _four_iterations(params, parts)
    npz = write_partitions(tmp_path / "npz", X, lengths, weights=w, max_steps=250)
    parquet = write_partitions(
        tmp_path / "pq", X, lengths, weights=w, max_steps=250, suffix=".parquet"
    )
    sources: dict[str, list[Any]] = {
        "npz paths": npz,
        "parquet paths": parquet,
        "in memory": parts,
        "loaders": [functools.partial(_load_npz, str(p)) for p in npz],
        "delayed": [dask.delayed(_load_npz)(str(p)) for p in npz],
    }
    for src in sources.values():
        for persist in (False, True):
            _assert_identical(_four_iterations(params, src, client=client, persist=persist), local)
    # and the local path reads the same sources the same way
    _assert_identical(_four_iterations(params, sources["delayed"]), local)
    _assert_identical(_four_iterations(params, npz, persist=True), local)


def test_partitioned_em_in_worker_processes_with_label_evidence(
    process_cluster: LocalCluster, tmp_path: Path
) -> None:
    """Model-shaped data: wrapped histories, κ from the labels made on the workers."""
    params, evidence, window_lengths, rng = _problem(7, n_hist=30, n_symbols=9)
    # wrap: e_start = 9, e_end = 10; the supplementary states 0 and 7 emit only those
    X, lengths = wrap_histories(evidence, window_lengths, 9)
    n = 8
    trans = np.zeros((n, n))
    trans[0, 1:7] = 1 / 6
    trans[1:7, 1:7] = 0.9 * params.transmat
    trans[1:7, 7] = 0.1
    trans[7, 7] = 1.0
    emit = np.zeros((n, 11))
    emit[0, 9] = emit[7, 10] = 1.0
    emit[1:7, :9] = params.emissionprob
    start = np.zeros(n)
    start[0] = 1.0
    initial = HMMParams(start, trans, emit)
    ab = np.array([-1, 0, 0, 1, 2, 3, 3, -1])
    labels = rng.integers(0, 5, size=evidence.shape[0])
    weights = label_evidence_weights(labels, window_lengths, ab, 0.1, 4)
    reference = baum_welch(initial, X, lengths, weights=weights, max_iter=500, tol=1e-4)
    paths = write_partitions(
        tmp_path, X, lengths, labels=wrap_labels(labels, window_lengths, 4), max_steps=300
    )
    assert len(paths) >= 4
    with Client(process_cluster) as client:
        result = baum_welch_partitioned(
            initial,
            paths,
            client=client,
            weights=LabelEvidence(ab, 0.1, 4),
            max_iter=500,
            tol=1e-4,
        )
        pids = set(client.run(os.getpid).values())
    assert os.getpid() not in pids  # the statistics came from the worker processes
    assert len(pids) == 2
    _assert_close(result, reference)


def test_scheduler_address_as_client(thread_cluster: LocalCluster) -> None:
    params, X, lengths, _ = _problem(8, n_hist=10)
    parts = split_histories(X, lengths, max_steps=100)
    local = _four_iterations(params, parts)
    remote = _four_iterations(params, parts, client=thread_cluster.scheduler_address)
    _assert_identical(remote, local)
    with pytest.raises(ConfigError, match="cannot reach the Dask scheduler"):
        baum_welch_partitioned(params, parts, client=f"127.0.0.1:{_free_port()}", timeout=2)


def test_progress_and_max_iter_warning_match_baum_welch() -> None:
    params, X, lengths, _ = _problem(9)
    seen: list[tuple[int, float]] = []
    expected: list[tuple[int, float]] = []
    with pytest.warns(ConvergenceWarning, match="stopped at max_iter=3"):
        baum_welch(
            params, X, lengths, max_iter=3, tol=0.0, progress=lambda i, v: expected.append((i, v))
        )
    with pytest.warns(ConvergenceWarning, match="stopped at max_iter=3"):
        result = baum_welch_partitioned(
            params,
            split_histories(X, lengths, max_steps=300),
            max_iter=3,
            tol=0.0,
            progress=lambda i, v: seen.append((i, v)),
        )
    assert not result.converged
    assert result.n_iter == 3
    assert [i for i, _ in seen] == [1, 2, 3]
    np.testing.assert_allclose([v for _, v in seen], [v for _, v in expected], rtol=TOL)


def _impossible() -> tuple[HMMParams, list[HistoryPartition]]:
    # state 0 emits only 0, state 1 only 1; state 0 never leaves: "0 then 1" is impossible
    params = HMMParams(
        np.array([1.0, 0.0]),
        np.array([[1.0, 0.0], [0.5, 0.5]]),
        np.array([[1.0, 0.0], [0.0, 1.0]]),
    )
    ok = HistoryPartition(np.array([0, 0, 0, 0, 0, 0]), np.array([2, 2, 2]))
    bad = HistoryPartition(np.array([0, 0, 1, 0]), np.array([1, 2, 1]))
    return params, [ok, bad]


def test_impossible_history_names_its_partition(client: Client) -> None:
    params, parts = _impossible()
    pattern = r"iteration 1, partition 1 .*history 1 has zero probability.*history 4 of all"
    with pytest.raises(ModelError, match=pattern):
        baum_welch_partitioned(params, parts)
    with pytest.raises(ModelError, match=pattern):
        baum_welch_partitioned(params, parts, client=client)


def test_impossible_history_names_its_partition_in_the_channel_em(client: Client) -> None:
    params, parts = _impossible()
    coded = [
        HistoryPartition(p.X, p.lengths, codes=np.zeros((p.n_steps, 1), dtype=np.int64))
        for p in parts
    ]
    pattern = (
        r"the channel EM's start \(λ0 over the items\), partition 1 .*history 1 has zero "
        r"probability.*history 4 of all"
    )
    with pytest.raises(ModelError, match=pattern):
        baum_welch_channels_partitioned(params, coded, 2)
    with pytest.raises(ModelError, match=pattern):
        baum_welch_channels_partitioned(params, coded, 2, client=client)


def test_bad_partitions_are_input_errors(tmp_path: Path, client: Client) -> None:
    params, X, lengths, _ = _problem(10, n_hist=6)
    good = save_partition(HistoryPartition(X, lengths), tmp_path / "good.npz")
    missing_key = tmp_path / "bad.npz"
    np.savez(missing_key, X=X)
    with pytest.raises(
        InputError, match=r"partition 1 \(.*bad\.npz\).*needs the arrays X and lengths"
    ):
        baum_welch_partitioned(params, [good, missing_key])
    with pytest.raises(InputError, match=r"partition 1 .*bad\.npz.*needs the arrays X and lengths"):
        baum_welch_partitioned(params, [good, missing_key], client=client)
    with pytest.raises(InputError, match=r"partition 1 .*bad\.npz.*needs the arrays X and lengths"):
        baum_welch_partitioned(params, [good, missing_key], client=client, persist=True)
    with pytest.raises(InputError, match="no such partition file"):
        load_partition(tmp_path / "absent.npz")
    (tmp_path / "x.csv").write_text("X\n1\n")
    with pytest.raises(InputError, match=r"\.npz or \.parquet, not '\.csv'"):
        load_partition(tmp_path / "x.csv")
    import pandas as pd

    shuffled = tmp_path / "shuffled.parquet"
    pd.DataFrame({"history": [0, 0, 1, 0], "X": [1, 2, 3, 4]}).to_parquet(shuffled)
    with pytest.raises(InputError, match="steps of each history must be contiguous"):
        load_partition(shuffled)
    with pytest.raises(InputError, match=r"partition 0 .*LabelEvidence .* has none"):
        baum_welch_partitioned(params, [good], weights=LabelEvidence(np.zeros(6, int), 0.5, 1))
    out_of_range = HistoryPartition(np.array([0, 99]), np.array([2]))
    with pytest.raises(InputError, match=r"partition 0 .*indices in \[0, 9\)"):
        baum_welch_partitioned(params, [out_of_range])
    with pytest.raises(InputError, match="lengths must be positive and sum to len"):
        HistoryPartition(np.array([0, 1, 2]), np.array([2]))


def test_partition_statistics_sum_to_the_whole() -> None:
    params, X, lengths, _ = _problem(11)
    whole = partition_statistics(params, HistoryPartition(X, lengths))
    parts = [partition_statistics(params, p) for p in split_histories(X, lengths, max_steps=120)]
    np.testing.assert_allclose(sum(p.trans_counts for p in parts), whole.trans_counts, atol=1e-9)
    np.testing.assert_allclose(sum(p.obs_counts for p in parts), whole.obs_counts, atol=1e-9)
    assert sum(p.log_likelihood for p in parts) == pytest.approx(whole.log_likelihood, rel=1e-13)
    assert sum(p.n_steps for p in parts) == X.shape[0]
    # the expected emission counts of a history add up to its length
    assert whole.obs_counts.sum() == pytest.approx(X.shape[0], rel=1e-12)


def test_bad_settings_are_config_errors() -> None:
    params, X, lengths, _ = _problem(12, n_hist=4)
    parts = [HistoryPartition(X, lengths)]
    with pytest.raises(ConfigError, match="max_iter must be an integer >= 1"):
        baum_welch_partitioned(params, parts, max_iter=0)
    with pytest.raises(ConfigError, match="tol must be a finite number"):
        baum_welch_partitioned(params, parts, tol=-1.0)
    with pytest.raises(ConfigError, match="no partitions given"):
        baum_welch_partitioned(params, [])
    with pytest.raises(ConfigError, match="weights must be a LabelEvidence"):
        baum_welch_partitioned(params, parts, weights=np.ones((X.shape[0], 6)))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"LabelEvidence\.ab has 3 entries; the model has 6"):
        baum_welch_partitioned(params, parts, weights=LabelEvidence(np.zeros(3, int), 0.5, 1))
    with pytest.raises(ConfigError, match="n_threads must be an integer >= 1"):
        baum_welch_partitioned(params, parts, n_threads=0)
