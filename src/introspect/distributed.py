"""Scale-out: sweeps and folds on a Dask cluster, and Baum–Welch over partitioned histories.

Two things live here, both optional layers over the single-process code:

* :func:`parallel_backend`, a context manager that sends joblib's work (the folds and
  sweep points of :func:`introspect.evaluate.evaluate`) to a Dask cluster when a
  scheduler address is given (argument or the ``INTROSPECT_SCHEDULER`` environment
  variable), and otherwise leaves joblib's default local processes alone;
* :func:`baum_welch_partitioned`, the paper's EM (§3.3) over a fleet's histories kept in
  *partitions*: lazily loadable pieces (npz or Parquet files, zero-argument loaders,
  ``dask.delayed`` objects, or arrays in memory). Each E-step is a map over partitions,
  run by :func:`partition_statistics` with the compiled kernels of
  :mod:`introspect.hmm._kernels`, that returns only the small sufficient statistics
  (log-likelihood, ``Σ ξ`` (N, N), emission counts (N, M)); the reduce adds them in
  partition order, so the result never depends on where or when a partition ran, and
  the M-step is :mod:`introspect.hmm.em`'s own. Without a client the partitions are
  processed one after the other in this process, so memory is bounded by the largest
  partition, not by the data.

:func:`baum_welch_channels_partitioned` does the same for the field levels' EM
(:func:`~introspect.hmm.em.baum_welch_channels`, the model's default): partitions also
hold each step's level codes, and the level counts are summed with the rest.

Label evidence κ (design §6) can travel as per-step labels (:class:`LabelEvidence`)
instead of an (T, N) weight array: the weights are then made on the worker, so they are
never stored or sent.

dask and distributed are imported only when a cluster is used (the ``dask`` extra).
Nothing here prints.
"""

from __future__ import annotations

import itertools
import math
import os
import socket
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar, cast

import numpy as np
import numpy.typing as npt

from ._io import atomic_path
from .errors import ConfigError, InputError, IntrospectError, ModelError
from .hmm import em as hmm_em
from .hmm._kernels import product_frames_into
from .hmm.em import (
    EMResult,
    _channel_tables,
    _channel_targets,
    _expected_counts,
    _phi_from_counts,
    default_threads,
    em_loop,
    plan_estep,
)
from .hmm.inference import Histories, impossible_history_error, prepare
from .hmm.params import HMMParams

if TYPE_CHECKING:
    from distributed import Client

__all__ = [
    "DEFAULT_TIMEOUT",
    "SCHEDULER_ENV",
    "HistoryPartition",
    "LabelEvidence",
    "PartitionStatistics",
    "baum_welch_channels_partitioned",
    "baum_welch_partitioned",
    "connect_scheduler",
    "load_partition",
    "parallel_backend",
    "partition_statistics",
    "resolve_scheduler",
    "save_partition",
    "split_histories",
    "wrap_labels",
    "write_partitions",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

SCHEDULER_ENV = "INTROSPECT_SCHEDULER"
"""Environment variable holding a Dask scheduler address (``tcp://host:8786``)."""

DEFAULT_TIMEOUT = 5.0
"""Seconds to wait for a Dask scheduler before giving up with a ConfigError."""

_LOCAL = "local"
_INSTALL_HINT = "Install the dask extra: pip install 'introspect[dask]'."


# --------------------------------------------------------------------------- the scheduler


def resolve_scheduler(scheduler: str | None = None) -> str | None:
    """The scheduler address to use, or ``None`` for local processes.

    Parameters
    ----------
    scheduler : str or None
        An address (``tcp://host:8786``, ``host:8786``, ``tls://...``); ``"local"`` or
        ``""`` for local processes whatever the environment says; ``None`` to read
        :data:`SCHEDULER_ENV` (unset or empty: local processes).

    Returns
    -------
    str or None
    """
    value = os.environ.get(SCHEDULER_ENV, "") if scheduler is None else scheduler
    if not isinstance(value, str):
        raise ConfigError(f"the scheduler must be an address string or None; got {value!r}")
    value = value.strip()
    return None if value in ("", _LOCAL) else value


def _check_timeout(timeout: float) -> float:
    if isinstance(timeout, bool) or not isinstance(timeout, int | float) or not timeout > 0:
        raise ConfigError(f"timeout must be a positive number of seconds; got {timeout!r}")
    if not math.isfinite(timeout):
        raise ConfigError(f"timeout must be finite; got {timeout!r}")
    return float(timeout)


def _probe(address: str, timeout: float) -> None:
    """Open and close a TCP connection to a ``tcp``/``tls`` scheduler (fast, no Client)."""
    from distributed.comm.addressing import parse_address, parse_host_port

    scheme, location = parse_address(address)
    if scheme not in ("tcp", "tls"):
        return  # inproc, ucx, ws: left to the Client
    host, port = parse_host_port(location)
    with socket.create_connection((host, port), timeout=timeout):
        pass


def connect_scheduler(
    address: str, *, timeout: float = DEFAULT_TIMEOUT, origin: str | None = None
) -> Client:
    """A ``distributed.Client`` connected to the scheduler at ``address``.

    Parameters
    ----------
    address : str
        ``tcp://host:port`` (the scheme may be left out), ``tls://...``, or an
        in-process ``inproc://`` address.
    timeout : float
        Seconds to wait for the scheduler.
    origin : str, optional
        Where the address came from (``"--scheduler"``, ``"INTROSPECT_SCHEDULER"``), for
        the error message.

    Returns
    -------
    distributed.Client
        The caller closes it (it is a context manager).

    Raises
    ------
    ConfigError
        If dask is not installed, the address is malformed, or no scheduler answers
        within ``timeout`` seconds.
    """
    timeout = _check_timeout(timeout)
    try:
        client_class = _distributed().Client
    except ImportError as err:
        raise ConfigError(
            f"running on the Dask scheduler {address!r} needs dask and distributed. {_INSTALL_HINT}"
        ) from err
    origin = "" if origin is None else f" (from {origin})"
    fix = (
        "Start one with `dask scheduler` and workers with `dask worker ADDRESS`, check "
        f"the address, or unset {SCHEDULER_ENV} / pass --scheduler local to run on local "
        "processes."
    )
    try:
        _probe(address, timeout)
    except ValueError as err:
        raise ConfigError(
            f"{address!r}{origin} is not a Dask scheduler address ({err}); expected "
            "tcp://host:port, e.g. tcp://127.0.0.1:8786"
        ) from err
    except OSError as err:
        raise ConfigError(
            f"cannot reach the Dask scheduler at {address!r}{origin} within {timeout:g} s "
            f"({err}). {fix}"
        ) from err
    try:
        client: Client = client_class(address, timeout=timeout)
        return client
    except ValueError as err:
        raise ConfigError(
            f"{address!r}{origin} is not a Dask scheduler address ({err}); expected "
            "tcp://host:port, e.g. tcp://127.0.0.1:8786"
        ) from err
    except (OSError, TimeoutError) as err:
        raise ConfigError(
            f"no Dask scheduler answered at {address!r}{origin} within {timeout:g} s ({err}). {fix}"
        ) from err


@contextmanager
def parallel_backend(
    scheduler: str | None = None, *, timeout: float = DEFAULT_TIMEOUT
) -> Iterator[Client | None]:
    """Run joblib's work inside the block on a Dask cluster, or on local processes.

    With no address (``scheduler=None`` and :data:`SCHEDULER_ENV` unset, or
    ``"local"``) nothing changes: joblib's default backend, local processes on as many
    cores as ``n_jobs`` asks for. With an address a ``distributed.Client`` connects to
    it and ``joblib.parallel_config(backend="dask")`` sends every ``joblib.Parallel``
    of the block (e.g. the folds and sweep points of
    :func:`~introspect.evaluate.evaluate`) to the cluster's workers, whatever the
    ``n_jobs`` of the call; the client is closed on exit.

    Every task of :func:`~introspect.evaluate.evaluate` is seeded, so its tables are
    the same on a cluster as on local processes. The workers must be able to import
    introspect (the same version) and see any file the tasks read.

    Parameters
    ----------
    scheduler : str or None
        See :func:`resolve_scheduler`.
    timeout : float
        Seconds to wait for the scheduler.

    Yields
    ------
    distributed.Client or None
        The client (for :func:`baum_welch_partitioned`), or ``None`` when local.

    Raises
    ------
    ConfigError
        If the scheduler cannot be reached in ``timeout`` seconds, the address is
        malformed, or dask is not installed.

    Examples
    --------
    >>> with parallel_backend("tcp://scheduler.example:8786"):  # doctest: +SKIP
    ...     result = evaluate(runs, folds=5, seeds=range(20), sizes=(15, 20, 25, 30))
    """
    from joblib import parallel_config

    timeout = _check_timeout(timeout)
    address = resolve_scheduler(scheduler)
    if address is None:
        yield None
        return
    origin = SCHEDULER_ENV if scheduler is None else None
    client = connect_scheduler(address, timeout=timeout, origin=origin)
    with client, parallel_config(backend="dask", client=client):
        yield client


# --------------------------------------------------------------------------- partitions


def _int_array(name: str, value: npt.ArrayLike, where: str) -> IntArray:
    array = np.asarray(value)
    if array.ndim != 1 or not (array.size == 0 or np.issubdtype(array.dtype, np.integer)):
        raise InputError(
            f"{where}: {name} must be a 1-D integer array; got {array.dtype} array of "
            f"shape {array.shape}"
        )
    return _read_only(np.ascontiguousarray(array, dtype=np.int64))


def _read_only(array: npt.NDArray[Any]) -> Any:
    view = array.view()
    view.flags.writeable = False
    return view


@dataclass(frozen=True, eq=False)
class HistoryPartition:
    """Some whole histories, as :func:`~introspect.hmm.baum_welch` takes them.

    Arrays are taken without copying when they already have the right type, and held
    as read-only views.

    Parameters
    ----------
    X : int array of shape (T,)
        Evidence-item index of every step, the partition's histories back to back.
    lengths : int array of shape (K,)
        Length of each history; they sum to T.
    weights : array of shape (T, N), or None
        Label-evidence factors multiplied into the emission likelihoods (as
        ``baum_welch(weights=...)``).
    labels : int array of shape (T,), or None
        Observer label index of every step (``nomark`` where unlabelled, and at the
        supplementary observations); turned into weights by :class:`LabelEvidence`.
    codes : int array of shape (T, C), or None
        Each step's code in each of C further channels, -1 where it has none: the
        field levels (:mod:`introspect.levels`) for
        :func:`baum_welch_channels_partitioned`.

    Raises
    ------
    InputError
        If a shape disagrees (``weights`` and ``labels`` are checked further against
        the model when the statistics are computed).
    """

    X: IntArray
    lengths: IntArray
    weights: FloatArray | None = None
    labels: IntArray | None = None
    codes: IntArray | None = None

    def __post_init__(self) -> None:
        where = "history partition"
        x = _int_array("X", self.X, where)
        lengths = _int_array("lengths", self.lengths, where)
        if lengths.size == 0 or int(lengths.sum()) != x.shape[0] or np.any(lengths < 1):
            raise InputError(
                f"{where}: lengths must be positive and sum to len(X) = {x.shape[0]}; got "
                f"{lengths.size} lengths summing to {int(lengths.sum())}"
            )
        object.__setattr__(self, "X", x)
        object.__setattr__(self, "lengths", lengths)
        if self.weights is not None:
            w = np.asarray(self.weights)
            if w.ndim != 2 or w.shape[0] != x.shape[0]:
                raise InputError(
                    f"{where}: weights must have shape (len(X), n_states) = "
                    f"({x.shape[0]}, N); got {w.shape}"
                )
            object.__setattr__(
                self, "weights", _read_only(np.ascontiguousarray(w, dtype=np.float64))
            )
        if self.labels is not None:
            labels = _int_array("labels", self.labels, where)
            if labels.shape[0] != x.shape[0]:
                raise InputError(
                    f"{where}: labels must have one entry per step ({x.shape[0]}); got "
                    f"{labels.shape[0]}"
                )
            object.__setattr__(self, "labels", labels)
        if self.codes is not None:
            codes = np.asarray(self.codes)
            if codes.ndim != 2 or codes.shape[0] != x.shape[0]:
                raise InputError(
                    f"{where}: codes must have shape (len(X), n_channels) = ({x.shape[0]}, C); "
                    f"got {codes.shape}"
                )
            if not np.issubdtype(codes.dtype, np.integer):
                raise InputError(f"{where}: codes must be integers; got dtype {codes.dtype}")
            object.__setattr__(
                self, "codes", _read_only(np.ascontiguousarray(codes, dtype=np.int64))
            )

    @property
    def n_histories(self) -> int:
        """Number of histories K."""
        return int(self.lengths.shape[0])

    @property
    def n_steps(self) -> int:
        """Number of steps T."""
        return int(self.X.shape[0])


@dataclass(frozen=True, eq=False)
class LabelEvidence:
    """The observer's labels as evidence during EM (design §6), made into weights per step.

    At a step labelled ``l`` (not ``nomark``) every state whose ab is not ``l`` has its
    emission likelihood multiplied by ``kappa``; unlabelled steps get weight 1. For
    wrapped histories whose supplementary observations carry ``nomark``
    (:func:`wrap_labels`), this gives exactly
    :func:`~introspect.codebook.label_evidence_weights`.

    Parameters
    ----------
    ab : int array of shape (N,)
        The label of each state (``-1`` for the supplementary states).
    kappa : float
        In ``[0, 1]``; 1 is the paper's unsupervised EM.
    nomark : int
        The index of the ``nomark`` label.
    """

    ab: IntArray
    kappa: float
    nomark: int

    def __post_init__(self) -> None:
        ab = np.asarray(self.ab)
        if ab.ndim != 1 or ab.size == 0 or not np.issubdtype(ab.dtype, np.integer):
            raise ConfigError(f"ab must be a non-empty 1-D integer array; got shape {ab.shape}")
        if not 0 <= self.kappa <= 1:
            raise ConfigError(f"kappa must be in [0, 1]; got {self.kappa}")
        object.__setattr__(self, "ab", _read_only(np.ascontiguousarray(ab, dtype=np.int64)))
        object.__setattr__(self, "kappa", float(self.kappa))
        object.__setattr__(self, "nomark", int(self.nomark))

    def weights(self, labels: IntArray) -> FloatArray:
        """The weights of steps with these labels.

        Parameters
        ----------
        labels : int array of shape (T,)

        Returns
        -------
        array of shape (T, N)
        """
        agree = (labels[:, None] == self.nomark) | (labels[:, None] == self.ab[None, :])
        return np.where(agree, 1.0, self.kappa)


def wrap_labels(labels: IntArray, lengths: IntArray, nomark: int) -> IntArray:
    """Labels per window → labels per step of the wrapped histories (``nomark`` at e_start, e_end).

    The companion of :func:`~introspect.codebook.wrap_histories`.

    Parameters
    ----------
    labels : int array of shape (sum(lengths),)
    lengths : int array of shape (K,)
        Windows per history, before wrapping.
    nomark : int

    Returns
    -------
    int array of shape (sum(lengths) + 2 K,)
    """
    lengths = np.asarray(lengths, dtype=np.int64)
    out = np.full(labels.shape[0] + 2 * lengths.shape[0], nomark, dtype=np.int64)
    history = np.repeat(np.arange(lengths.shape[0]), lengths)
    out[np.arange(labels.shape[0]) + 2 * history + 1] = labels
    return out


def split_histories(
    X: npt.ArrayLike,
    lengths: npt.ArrayLike,
    *,
    weights: npt.ArrayLike | None = None,
    labels: npt.ArrayLike | None = None,
    codes: npt.ArrayLike | None = None,
    max_steps: int,
) -> list[HistoryPartition]:
    """Cut concatenated histories into partitions of at most ``max_steps`` steps.

    Histories are never cut: a history longer than ``max_steps`` is a partition of its
    own. The partitions hold views of the input arrays (no copy for int64 / float64
    input).

    Parameters
    ----------
    X : int array of shape (T,)
    lengths : int array of shape (K,)
    weights : array of shape (T, N), optional
    labels : int array of shape (T,), optional
    codes : int array of shape (T, C), optional
    max_steps : int
        At least 1.

    Returns
    -------
    list of HistoryPartition
        In order: concatenated, they give the input back.
    """
    if isinstance(max_steps, bool) or not isinstance(max_steps, int | np.integer) or max_steps < 1:
        raise ConfigError(f"max_steps must be an integer >= 1; got {max_steps!r}")
    whole = HistoryPartition(  # checks the shapes
        np.asarray(X),
        np.asarray(lengths),
        None if weights is None else np.asarray(weights),
        None if labels is None else np.asarray(labels),
        None if codes is None else np.asarray(codes),
    )
    offsets = np.concatenate([[0], np.cumsum(whole.lengths)])
    cuts = [0]
    for k in range(1, whole.n_histories):
        if offsets[k + 1] - offsets[cuts[-1]] > max_steps:
            cuts.append(k)
    cuts.append(whole.n_histories)
    out = []
    for a, b in itertools.pairwise(cuts):
        lo, hi = int(offsets[a]), int(offsets[b])
        out.append(
            HistoryPartition(
                whole.X[lo:hi],
                whole.lengths[a:b],
                None if whole.weights is None else whole.weights[lo:hi],
                None if whole.labels is None else whole.labels[lo:hi],
                None if whole.codes is None else whole.codes[lo:hi],
            )
        )
    return out


_NPZ_KEYS = ("X", "lengths", "weights", "labels", "codes")
_SUFFIXES = (".npz", ".parquet", ".pq")


def save_partition(partition: HistoryPartition, path: str | os.PathLike[str]) -> Path:
    """Write a partition to ``path`` (``.npz`` or ``.parquet``), atomically.

    ``.npz`` holds the arrays ``X``, ``lengths`` and, if present, ``weights``,
    ``labels`` and ``codes``. ``.parquet`` holds one row per step: ``history`` (index of
    the step's history in the partition), ``X``, and if present ``label``, ``weight_0``
    .. ``weight_{N-1}`` and ``code_0`` .. ``code_{C-1}``.

    Returns
    -------
    pathlib.Path
    """
    target = Path(path)
    suffix = target.suffix.lower()
    if suffix not in _SUFFIXES:
        raise ConfigError(
            f"{target}: partitions are written as .npz or .parquet files, not {suffix!r}"
        )
    with atomic_path(target) as tmp:
        if suffix == ".npz":
            arrays: dict[str, Any] = {"X": partition.X, "lengths": partition.lengths}
            if partition.weights is not None:
                arrays["weights"] = partition.weights
            if partition.labels is not None:
                arrays["labels"] = partition.labels
            if partition.codes is not None:
                arrays["codes"] = partition.codes
            with open(tmp, "wb") as handle:
                np.savez(handle, **arrays)
        else:
            import pyarrow as pa
            import pyarrow.parquet as pq

            columns: dict[str, npt.NDArray[Any]] = {
                "history": np.repeat(np.arange(partition.n_histories), partition.lengths),
                "X": partition.X,
            }
            if partition.labels is not None:
                columns["label"] = partition.labels
            if partition.weights is not None:
                for s in range(partition.weights.shape[1]):
                    columns[f"weight_{s}"] = partition.weights[:, s]
            if partition.codes is not None:
                for c in range(partition.codes.shape[1]):
                    columns[f"code_{c}"] = partition.codes[:, c]
            pq.write_table(pa.table(columns), tmp)
    return target


def write_partitions(
    directory: str | os.PathLike[str],
    X: npt.ArrayLike,
    lengths: npt.ArrayLike,
    *,
    weights: npt.ArrayLike | None = None,
    labels: npt.ArrayLike | None = None,
    codes: npt.ArrayLike | None = None,
    max_steps: int,
    suffix: str = ".npz",
) -> list[Path]:
    """Cut histories with :func:`split_histories` and write each partition to a file.

    Files are ``part-00000.npz``, ``part-00001.npz``, ... in ``directory`` (created if
    needed); pass the returned paths to :func:`baum_welch_partitioned`.

    Returns
    -------
    list of pathlib.Path
        In partition order.
    """
    if suffix.lower() not in _SUFFIXES:
        raise ConfigError(f"suffix must be one of {list(_SUFFIXES)}; got {suffix!r}")
    folder = Path(directory)
    folder.mkdir(parents=True, exist_ok=True)
    parts = split_histories(
        X, lengths, weights=weights, labels=labels, codes=codes, max_steps=max_steps
    )
    return [save_partition(part, folder / f"part-{i:05d}{suffix}") for i, part in enumerate(parts)]


def _read_npz(path: Path) -> HistoryPartition:
    import zipfile

    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in ("X", "lengths") if k not in data.files]
            if missing:
                raise InputError(
                    f"{path}: a partition file needs the arrays X and lengths (and optionally "
                    f"weights, labels, codes); {missing} missing, found {sorted(data.files)}"
                )
            arrays = {k: data[k] for k in _NPZ_KEYS if k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile) as err:
        raise InputError(f"{path}: cannot read the partition file ({err})") from err
    return HistoryPartition(**arrays)


def _read_parquet(path: Path) -> HistoryPartition:
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except (OSError, ValueError) as err:  # pyarrow's errors derive from these
        raise InputError(f"{path}: cannot read the partition file ({err})") from err
    names = set(table.column_names)
    missing = [c for c in ("history", "X") if c not in names]
    if missing:
        raise InputError(
            f"{path}: a Parquet partition needs the columns history and X (and optionally "
            f"label, weight_0..weight_N-1, code_0..code_C-1); {missing} missing"
        )
    if table.num_rows == 0:
        raise InputError(f"{path}: the partition has no rows")
    history = table.column("history").to_numpy()
    starts = np.concatenate([[0], np.flatnonzero(history[1:] != history[:-1]) + 1])
    if np.unique(history[starts]).shape[0] != starts.shape[0]:
        raise InputError(
            f"{path}: the steps of each history must be contiguous rows; some history id "
            "appears in two separate runs of rows. Sort the rows by history, then step."
        )
    lengths = np.diff(np.concatenate([starts, [history.shape[0]]]))
    weights = _numbered(table, names, "weight", path)
    labels = table.column("label").to_numpy() if "label" in names else None
    codes = _numbered(table, names, "code", path)
    return HistoryPartition(table.column("X").to_numpy(), lengths, weights, labels, codes)


def _numbered(table: Any, names: set[str], stem: str, path: Path) -> npt.NDArray[Any] | None:
    """Columns ``stem_0 .. stem_{C-1}`` of a Parquet table as a (rows, C) array, or None."""
    n = sum(1 for name in names if name.startswith(f"{stem}_"))
    if not n:
        return None
    try:
        return np.column_stack([table.column(f"{stem}_{c}").to_numpy() for c in range(n)])
    except KeyError as err:
        raise InputError(f"{path}: {stem} columns must be {stem}_0..{stem}_{n - 1}; {err}") from err


def load_partition(source: object) -> HistoryPartition:
    """The histories of one partition.

    Parameters
    ----------
    source : HistoryPartition, path, mapping, or zero-argument callable
        A path to an ``.npz`` or ``.parquet`` file (see :func:`save_partition`); a
        mapping with keys ``X``, ``lengths`` and optionally ``weights``, ``labels``,
        ``codes``;
        or a callable returning any of these (a loader run where the partition is
        used).

    Returns
    -------
    HistoryPartition

    Raises
    ------
    InputError
        If the file is missing, unreadable, or lacks ``X`` / ``lengths``.
    """
    if isinstance(source, HistoryPartition):
        return source
    if isinstance(source, str | os.PathLike):
        path = Path(source)
        suffix = path.suffix.lower()
        if not path.is_file():
            raise InputError(f"{path}: no such partition file")
        if suffix == ".npz":
            return _read_npz(path)
        if suffix in (".parquet", ".pq"):
            return _read_parquet(path)
        raise InputError(
            f"{path}: partition files are .npz or .parquet, not {suffix!r} "
            "(see introspect.distributed.save_partition)"
        )
    if isinstance(source, Mapping):
        unknown = sorted(set(source) - set(_NPZ_KEYS))
        if unknown or "X" not in source or "lengths" not in source:
            raise InputError(
                f"a partition mapping needs the keys X and lengths (optionally weights, "
                f"labels, codes); got {sorted(source)}"
            )
        return HistoryPartition(**source)
    if callable(source):
        loaded = source()
        if callable(loaded) and not isinstance(loaded, HistoryPartition):
            raise InputError("a partition loader must return the data, not another callable")
        return load_partition(loaded)
    raise InputError(
        "a partition must be a HistoryPartition, a path to an .npz/.parquet file, a "
        f"mapping of arrays, a zero-argument loader or a dask.delayed; got {type(source)!r}"
    )


# --------------------------------------------------------------------------- E-step map


@dataclass(frozen=True, eq=False)
class PartitionStatistics:
    """The E-step's sufficient statistics of one partition, under the current model.

    Attributes
    ----------
    log_likelihood : float
        Sum of the histories' log-likelihoods (of the weighted evidence); ``-inf`` if one
        is impossible.
    trans_counts : array of shape (N, N)
        Expected transition counts ``Σ_t ξ_t(i, j)``.
    obs_counts : array of shape (N, M)
        Expected emission counts ``Σ_{t: e_t = k} γ_t(j)``.
    n_histories, n_steps : int
    impossible : str or None
        If a history has zero probability: the message naming it (and
        ``first_impossible`` its index in the partition).
    first_impossible : int
    density : float
        Share of the pruned lattice's (step, state) nodes kept (see
        :class:`~introspect.hmm.em.ExpectedCounts`).
    """

    log_likelihood: float
    trans_counts: FloatArray
    obs_counts: FloatArray
    n_histories: int
    n_steps: int
    impossible: str | None = None
    first_impossible: int = -1
    density: float = 1.0


def _partition_weights(
    partition: HistoryPartition, evidence: LabelEvidence | None
) -> FloatArray | None:
    if evidence is None:
        return partition.weights
    if partition.weights is not None:
        raise InputError(
            "the partition holds a weights array and LabelEvidence was given too; store "
            "labels (not weights) in the partitions, or pass weights=None"
        )
    if partition.labels is None:
        raise InputError(
            "LabelEvidence makes the weights from each partition's labels, and this "
            "partition has none; save the partitions with labels=..."
        )
    return evidence.weights(partition.labels)


def _histories(
    params: HMMParams,
    partition: HistoryPartition,
    weights: FloatArray | None,
    validate: bool,
    frames: bool = True,
) -> Histories:
    """The partition's histories, checked (``validate``) or not, with their θ-frames.

    ``frames=False`` (unchecked only) leaves the frames empty, for an E-step that makes
    its own (the field levels').
    """
    if validate:
        return prepare(params, partition.X, partition.lengths, weights)
    offsets = np.zeros(partition.n_histories + 1, dtype=np.int64)
    np.cumsum(partition.lengths, out=offsets[1:])
    if not frames:
        return Histories(partition.X, offsets, np.empty((0, params.n_states)))
    frameprob = np.ascontiguousarray(params.emissionprob.T[partition.X])
    if weights is not None:
        frameprob *= weights
    return Histories(partition.X, offsets, frameprob)


@dataclass(frozen=True, eq=False)
class _ChannelStep:
    """What a partition's E-step needs of the channels (:func:`baum_welch_channels_partitioned`).

    ``tables`` are the frames' item and level tables of the current model
    (:func:`introspect.hmm.em._channel_tables`), or None for the frames of θ alone (the
    start, which only counts the levels).
    """

    n_levels: int
    tables: tuple[FloatArray, FloatArray] | None


def _channel_frames(
    params: HMMParams,
    partition: HistoryPartition,
    data: Histories,
    weights: FloatArray | None,
    rows: IntArray,
    channels: _ChannelStep,
    validate: bool,
) -> tuple[FloatArray, IntArray, int]:
    """The frames (plan order), count targets and number of count rows of a channel E-step."""
    codes = partition.codes
    if codes is None:
        raise InputError(
            "the channel EM needs each partition's level codes, and this partition has "
            "none; save the partitions with codes=..."
        )
    n_levels = channels.n_levels
    if validate and codes.size and (codes.min() < -1 or codes.max() >= n_levels):
        raise InputError(f"codes must be in [-1, {n_levels}); got {codes.min()}..{codes.max()}")
    if channels.tables is None:
        frameprob = data.frameprob[rows]
    else:
        item_table, level_table = channels.tables
        if level_table.shape[0] != codes.shape[1]:
            raise InputError(
                f"the partition has {codes.shape[1]} code channels; the model has "
                f"{level_table.shape[0]}"
            )
        n_steps = int(data.symbols.shape[0])
        frameprob = np.empty((n_steps, params.n_states))
        table, index = (
            (np.ascontiguousarray(weights, dtype=np.float64), np.arange(n_steps, dtype=np.int64))
            if weights is not None
            else (np.ones((1, params.n_states)), np.zeros(n_steps, dtype=np.int64))
        )
        product_frames_into(
            item_table, data.symbols, level_table, codes, table, index, rows, frameprob
        )
    targets = _channel_targets(data.symbols[rows], codes[rows], params.n_symbols, n_levels)
    return frameprob, targets, params.n_symbols + codes.shape[1] * n_levels


def _statistics(
    params: HMMParams,
    partition: HistoryPartition,
    evidence: LabelEvidence | None,
    pool: ThreadPoolExecutor | None,
    validate: bool,
    what: str,
    sparse: bool = False,
    channels: _ChannelStep | None = None,
) -> PartitionStatistics:
    weights = _partition_weights(partition, evidence)
    theta_frames = channels is None or channels.tables is None
    data = _histories(params, partition, weights, validate, frames=theta_frames)
    plan = plan_estep(data.offsets)
    if channels is None:
        frameprob, targets, n_codes = data.frameprob[plan.rows], data.symbols[plan.rows], None
    else:
        frameprob, targets, n_codes = _channel_frames(
            params, partition, data, weights, plan.rows, channels, validate
        )
    counts = _expected_counts(
        params, frameprob, targets, plan, pool, sparse=sparse, n_codes=n_codes
    )
    log_probs, trans_counts, obs_counts = counts.log_probs, counts.trans_counts, counts.obs_counts
    impossible, first = None, -1
    if not np.all(np.isfinite(log_probs)):
        first = int(np.flatnonzero(~np.isfinite(log_probs))[0])
        if data.frameprob.shape[0] != data.symbols.shape[0]:  # the error names a step
            data = _histories(params, partition, weights, False)
        impossible = str(impossible_history_error(params, data, log_probs, what))
    return PartitionStatistics(
        log_likelihood=float(np.sum(log_probs)),
        trans_counts=trans_counts,
        obs_counts=obs_counts,
        n_histories=data.n_histories,
        n_steps=int(data.symbols.shape[0]),
        impossible=impossible,
        first_impossible=first,
        density=counts.density,
    )


def partition_statistics(
    params: HMMParams,
    partition: object,
    *,
    weights: LabelEvidence | None = None,
    n_threads: int = 1,
    validate: bool = True,
    sparse: bool = False,
) -> PartitionStatistics:
    """The E-step of one partition: its log-likelihood, ``Σ ξ`` and emission counts.

    This is what a worker runs; its statistics are those of
    :func:`~introspect.hmm.baum_welch`'s E-step restricted to the partition's
    histories (the same compiled lockstep kernel, the same split into blocks).

    Parameters
    ----------
    params : HMMParams
    partition : HistoryPartition or a source for :func:`load_partition`
    weights : LabelEvidence, optional
        Make the weights from the partition's labels; ``None``: use the partition's
        weights array if it has one, else no weights.
    n_threads : int
        Threads for the E-step blocks (the statistics do not depend on it).
    validate : bool
        Check the histories against the model (off only for data already checked).
    sparse : bool
        Run the E-step on the pruned lattice's support (the same statistics to
        rounding; faster once the model is sharp, see ``SPARSE_BELOW`` in
        :mod:`introspect.hmm.em`).

    Returns
    -------
    PartitionStatistics

    Raises
    ------
    InputError
        If the partition is malformed or does not fit the model.
    """
    if isinstance(n_threads, bool) or not isinstance(n_threads, int) or n_threads < 1:
        raise ConfigError(f"n_threads must be an integer >= 1; got {n_threads!r}")
    part = load_partition(partition)
    pool = ThreadPoolExecutor(n_threads) if n_threads > 1 else None
    try:
        return _statistics(params, part, weights, pool, validate, "E-step", sparse)
    finally:
        if pool is not None:
            pool.shutdown()


def _describe(source: object) -> str:
    if isinstance(source, str | os.PathLike):
        return str(source)
    if isinstance(source, HistoryPartition):
        return f"{source.n_histories} histories in memory"
    key = getattr(source, "key", None)
    if key is not None:
        return f"dask.delayed {key}"
    return getattr(source, "__name__", type(source).__name__)


def _load_task(source: object, index: int, description: str) -> HistoryPartition:
    """Load one partition to keep on a worker (``persist=True``)."""
    try:
        return load_partition(source)
    except IntrospectError as err:
        raise type(err)(f"partition {index} ({description}): {err}") from err


def _step_name(iteration: int) -> str:
    """How an error names the E-step: its EM iteration, or 0 for the channel EM's start."""
    if iteration == 0:
        return "the channel EM's start (λ0 over the items)"
    return f"Baum-Welch iteration {iteration}"


def _partition_task(
    params: HMMParams,
    source: object,
    index: int,
    description: str,
    evidence: LabelEvidence | None,
    n_threads: int,
    validate: bool,
    iteration: int,
    sparse: bool,
    channels: _ChannelStep | None = None,
) -> PartitionStatistics:
    """Load one partition and compute its statistics (on a worker, or in this process)."""
    try:
        part = load_partition(source)
        pool = ThreadPoolExecutor(n_threads) if n_threads > 1 else None
        try:
            return _statistics(
                params,
                part,
                evidence,
                pool,
                validate,
                f"{_step_name(iteration)}, partition {index} ({description})",
                sparse,
                channels,
            )
        finally:
            if pool is not None:
                pool.shutdown()
    except ModelError:
        raise
    except IntrospectError as err:
        raise type(err)(f"partition {index} ({description}): {err}") from err


def _dask() -> Any:
    """The dask module (imported on first use; its API is only partly typed)."""
    import dask

    return dask


def _distributed() -> Any:
    """The distributed module (imported on first use; its API is only partly typed)."""
    import distributed

    return distributed


def _is_delayed(source: object) -> bool:
    try:
        from dask.delayed import Delayed
    except ImportError:
        return False
    return isinstance(source, Delayed)


def _load_here(source: object) -> HistoryPartition:
    if _is_delayed(source):
        (value,) = _dask().compute(source, scheduler="synchronous")
        return load_partition(value)
    return load_partition(source)


class _LocalMap:
    """The E-step map over partitions one after the other in this process."""

    def __init__(self, sources: list[object], n_threads: int, persist: bool) -> None:
        self.sources = sources
        self.descriptions = [_describe(s) for s in sources]
        self.pool = ThreadPoolExecutor(n_threads) if n_threads > 1 else None
        self.cache: list[HistoryPartition] | None = None
        if persist:
            self.cache = [self._load(i) for i in range(len(sources))]

    def _load(self, index: int) -> HistoryPartition:
        try:
            return _load_here(self.sources[index])
        except ModelError:
            raise
        except IntrospectError as err:
            raise type(err)(f"partition {index} ({self.descriptions[index]}): {err}") from err

    def __call__(
        self,
        params: HMMParams,
        evidence: LabelEvidence | None,
        validate: bool,
        iteration: int,
        sparse: bool,
        channels: _ChannelStep | None = None,
    ) -> list[PartitionStatistics]:
        out = []
        for index in range(len(self.sources)):
            part = self.cache[index] if self.cache is not None else self._load(index)
            try:
                stats = _statistics(
                    params,
                    part,
                    evidence,
                    self.pool,
                    validate,
                    f"{_step_name(iteration)}, partition {index} ({self.descriptions[index]})",
                    sparse,
                    channels,
                )
            except ModelError:
                raise
            except IntrospectError as err:
                raise type(err)(f"partition {index} ({self.descriptions[index]}): {err}") from err
            out.append(stats)
            del part  # bounded memory: one partition at a time
        return out

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown()


class _DaskMap:
    """The E-step map over partitions as tasks on a Dask cluster."""

    def __init__(
        self, client: Client, sources: list[object], n_threads: int, persist: bool
    ) -> None:
        dask = _dask()
        self.client: Any = cast(Any, client)  # distributed is partly typed
        self.n_threads = n_threads
        self.descriptions = [_describe(s) for s in sources]
        in_memory = [i for i, s in enumerate(sources) if isinstance(s, HistoryPartition)]
        resolved: list[object] = list(sources)
        if in_memory:  # sent once, kept on the workers
            futures = self.client.scatter([sources[i] for i in in_memory], hash=False)
            for i, future in zip(in_memory, futures, strict=True):
                resolved[i] = future
        if persist:
            load = dask.delayed(_load_task, pure=False)
            loads = [load(s, i, self.descriptions[i]) for i, s in enumerate(resolved)]
            resolved = list(self.client.compute(loads))
        self.sources = resolved

    def __call__(
        self,
        params: HMMParams,
        evidence: LabelEvidence | None,
        validate: bool,
        iteration: int,
        sparse: bool,
        channels: _ChannelStep | None = None,
    ) -> list[PartitionStatistics]:
        dask = _dask()
        params_future = self.client.scatter(params, broadcast=True, hash=False)
        channels_future = (  # φ's tables, sent once per iteration like the model
            None if channels is None else self.client.scatter(channels, broadcast=True, hash=False)
        )
        task = dask.delayed(_partition_task, pure=False)
        graph = [
            task(
                params_future,
                source,
                i,
                desc,
                evidence,
                self.n_threads,
                validate,
                iteration,
                sparse,
                channels_future,
            )
            for i, (source, desc) in enumerate(zip(self.sources, self.descriptions, strict=True))
        ]
        futures = self.client.compute(graph)
        stats: list[PartitionStatistics] = self.client.gather(futures)
        return stats  # the futures go out of scope here: the cluster forgets their data

    def close(self) -> None:
        self.sources = []  # releases scattered or persisted partitions


def _reduce(
    stats: list[PartitionStatistics], iteration: int
) -> tuple[float, FloatArray, FloatArray]:
    """Sum the partitions' statistics in partition order; raise for an impossible history."""
    first_history = 0
    for s in stats:
        if s.impossible is not None:
            raise ModelError(
                f"{s.impossible} (It is history {first_history + s.first_impossible} of all "
                "partitions taken in order.)"
            )
        first_history += s.n_histories
    trans_counts = np.array(stats[0].trans_counts, dtype=np.float64, copy=True)
    obs_counts = np.array(stats[0].obs_counts, dtype=np.float64, copy=True)
    log_likelihood = stats[0].log_likelihood
    for s in stats[1:]:  # fixed order: the same sums wherever and whenever partitions ran
        trans_counts += s.trans_counts
        obs_counts += s.obs_counts
        log_likelihood += s.log_likelihood
    return log_likelihood, trans_counts, obs_counts


def _check_limits(max_iter: int, tol: float) -> None:
    if isinstance(max_iter, bool) or not isinstance(max_iter, int | np.integer) or max_iter < 1:
        raise ConfigError(f"max_iter must be an integer >= 1; got {max_iter!r}")
    if not np.isfinite(tol) or tol < 0:
        raise ConfigError(f"tol must be a finite number >= 0; got {tol!r}")


def baum_welch_partitioned(
    params: HMMParams,
    partitions: Iterable[object],
    *,
    client: Client | str | None = None,
    weights: LabelEvidence | None = None,
    max_iter: int = 100,
    tol: float = 1e-4,
    progress: Callable[[int, float], object] | None = None,
    n_threads: int | None = None,
    persist: bool = False,
    timeout: float = DEFAULT_TIMEOUT,
) -> EMResult:
    """Baum–Welch over histories kept in partitions, as a map-reduce of E-step statistics.

    Each iteration maps :func:`partition_statistics` over the partitions under the
    current model (on the cluster's workers with a ``client``, else one partition after
    the other in this process), adds the statistics in partition order and does the
    M-step of :func:`~introspect.hmm.baum_welch` on the sums. The result equals
    ``baum_welch`` on the concatenated histories up to the order of the floating-point
    additions (a few ulps; tested to 1e-10), and is the same bit for bit whatever the
    client, the number of workers or threads, or the order tasks finish in.

    Parameters
    ----------
    params : HMMParams
        The initial model λ0; π is kept.
    partitions : iterable of partition sources
        Each a path to an ``.npz``/``.parquet`` file (:func:`save_partition`), a
        :class:`HistoryPartition`, a mapping of arrays, a zero-argument loader, or a
        ``dask.delayed`` object computing one of these. Files and loaders are read
        where the partition is processed (on a worker: it must see the path).
    client : distributed.Client, str or None
        A Dask client, or a scheduler address to connect to for this call (closed
        after); ``None`` processes the partitions in this process.
    weights : LabelEvidence, optional
        Make each partition's label-evidence weights from its ``labels`` (design §6).
        ``None``: partitions with a ``weights`` array use it; others are unweighted.
    max_iter, tol, progress
        As :func:`~introspect.hmm.baum_welch`.
    n_threads : int, optional
        Threads per partition's E-step; default every CPU in this process without a
        client, 1 per task on a cluster (its workers run tasks side by side).
    persist : bool
        Keep the loaded partitions in memory between iterations (in this process, or
        spread over the workers) instead of loading each partition again in every
        iteration: faster, but then the data must fit in the memory of all the
        processes together. Off: memory is bounded by the partitions being processed.
    timeout : float
        Seconds to wait for the scheduler when ``client`` is an address.

    Returns
    -------
    EMResult

    Raises
    ------
    ModelError
        If a history has zero probability (the message names the partition, the
        history in it and its index among all histories).
    InputError
        If a partition cannot be loaded or does not fit the model (the message names
        the partition).
    ConfigError
        For bad settings, no partitions, or a scheduler that cannot be reached.

    Warns
    -----
    ConvergenceWarning
        If ``max_iter`` iterations did not reach ``tol``.

    Notes
    -----
    The E-step statistics of a set of histories are sums over its histories, so the
    statistics of all histories are the sums of those of the partitions:
    ``Σ ξ = Σ_p Σ ξ^(p)``, ``Σ_{t: e_t = k} γ_t = Σ_p (...)^(p)``,
    ``log P = Σ_p log P^(p)``. Only these (N² + N·M + a few numbers per partition)
    come back to the client; the M-step is the same normalisation of the summed counts
    as in :func:`~introspect.hmm.baum_welch`.

    References
    ----------
    Fox, Ghallab, Infantes, Long (2006), *Robot introspection through learned hidden
    Markov models*, Artificial Intelligence 170(2), §3.3.
    """
    _check_limits(max_iter, tol)

    def loop(estep: _EStepMap) -> EMResult:
        return _em_loop(params, estep, weights, int(max_iter), float(tol), progress)

    return _on_partitions(params, partitions, client, weights, n_threads, persist, timeout, loop)


_EStepMap = Callable[..., list[PartitionStatistics]]
_R = TypeVar("_R")


def _on_partitions(
    params: HMMParams,
    partitions: Iterable[object],
    client: Client | str | None,
    weights: LabelEvidence | None,
    n_threads: int | None,
    persist: bool,
    timeout: float,
    loop: Callable[[_EStepMap], _R],
) -> _R:
    """Check the settings, set up the E-step map (here or on a cluster) and run ``loop``."""
    sources = list(partitions)
    if not sources:
        raise ConfigError("no partitions given; pass at least one partition of histories")
    if weights is not None:
        if not isinstance(weights, LabelEvidence):
            raise ConfigError(
                "weights must be a LabelEvidence (per-step weight arrays go inside the "
                f"partitions); got {type(weights).__name__}"
            )
        if weights.ab.shape[0] != params.n_states:
            raise ConfigError(
                f"LabelEvidence.ab has {weights.ab.shape[0]} entries; the model has "
                f"{params.n_states} states"
            )
    owned: Client | None = None
    if isinstance(client, str):
        owned = connect_scheduler(client, timeout=timeout)
        client = owned
    if client is None:
        threads = default_threads() if n_threads is None else n_threads
    else:
        threads = 1 if n_threads is None else n_threads
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ConfigError(f"n_threads must be an integer >= 1 or None; got {n_threads!r}")
    try:
        if client is None:
            estep: _LocalMap | _DaskMap = _LocalMap(sources, threads, persist)
        else:
            estep = _DaskMap(client, sources, threads, persist)
        try:
            return loop(estep)
        finally:
            estep.close()
    finally:
        if owned is not None:
            owned.close()  # type: ignore[no-untyped-call]  # distributed is partly typed


def _em_loop(
    params: HMMParams,
    estep: Callable[[HMMParams, LabelEvidence | None, bool, int, bool], list[PartitionStatistics]],
    evidence: LabelEvidence | None,
    max_iter: int,
    tol: float,
    progress: Callable[[int, float], object] | None,
) -> EMResult:
    """The loop of :func:`~introspect.hmm.baum_welch` with a partitioned E-step.

    As there, the first E-step runs dense and the next ones sparse once the last
    lattice (all partitions together) kept fewer than ``SPARSE_BELOW`` of its nodes.
    """
    density = [1.0]

    def reduced(current: HMMParams, iteration: int) -> tuple[float, FloatArray, FloatArray]:
        sparse = density[0] < hmm_em.SPARSE_BELOW
        stats = estep(current, evidence, iteration == 1, iteration, sparse)
        steps = sum(s.n_steps for s in stats)
        density[0] = sum(s.density * s.n_steps for s in stats) / max(steps, 1)
        return _reduce(stats, iteration)

    return em_loop(params, reduced, max_iter, tol, progress, stacklevel=6)


def baum_welch_channels_partitioned(
    params: HMMParams,
    partitions: Iterable[object],
    n_levels: int,
    *,
    weight: float = 1.0,
    item_weight: float = 1.0,
    prior: float = 1e-2,
    client: Client | str | None = None,
    weights: LabelEvidence | None = None,
    max_iter: int = 100,
    tol: float = 1e-4,
    progress: Callable[[int, float], object] | None = None,
    n_threads: int | None = None,
    persist: bool = False,
    timeout: float = DEFAULT_TIMEOUT,
) -> tuple[EMResult, FloatArray]:
    """:func:`~introspect.hmm.em.baum_welch_channels` over histories kept in partitions.

    The channel EM of the field levels (the model's default) as the map-reduce of
    :func:`baum_welch_partitioned`: every partition holds its steps' level ``codes``
    (:class:`HistoryPartition`), its E-step returns the emission counts of the items
    and of every channel's codes (N × (M + C·L) numbers), and the client re-estimates
    θ, δ and φ from their sums. φ starts, as there, from one E-step of λ0 over the items
    alone. The result equals ``baum_welch_channels`` on the concatenated histories up
    to the order of the floating-point additions (tested to 1e-10), whatever the client.

    Parameters
    ----------
    params, partitions, client, weights, max_iter, tol, progress, n_threads, persist, timeout
        As :func:`baum_welch_partitioned`.
    n_levels, weight, item_weight, prior
        As :func:`~introspect.hmm.em.baum_welch_channels`.

    Returns
    -------
    (EMResult, array of shape (C, N, L))
        As :func:`~introspect.hmm.em.baum_welch_channels`.

    Raises
    ------
    ModelError, InputError, ConfigError
        As :func:`baum_welch_partitioned`; InputError also for a partition without
        codes, or with codes outside ``[-1, n_levels)`` or another number of channels.
    """
    _check_limits(max_iter, tol)
    hmm_em.check_channel_settings(weight, item_weight, prior, n_levels)

    def loop(estep: _EStepMap) -> tuple[EMResult, FloatArray]:
        return _channel_em_loop(
            params, estep, weights, n_levels, (weight, item_weight, prior),
            (int(max_iter), float(tol)), progress,
        )  # fmt: skip

    return _on_partitions(params, partitions, client, weights, n_threads, persist, timeout, loop)


def _channel_em_loop(
    params: HMMParams,
    estep: _EStepMap,
    evidence: LabelEvidence | None,
    n_levels: int,
    settings: tuple[float, float, float],
    limits: tuple[int, float],
    progress: Callable[[int, float], object] | None,
) -> tuple[EMResult, FloatArray]:
    """:func:`_em_loop` with the channels' φ re-estimated from the summed level counts."""
    weight, item_weight, prior = settings
    n_items = params.n_symbols
    start = estep(params, evidence, True, 0, False, _ChannelStep(n_levels, None))
    widths = {s.obs_counts.shape[1] for s in start}
    if len(widths) > 1:
        raise InputError(
            "the partitions hold different numbers of code channels "
            f"({sorted((w - n_items) // n_levels for w in widths)})"
        )
    _, _, obs = _reduce(start, 0)
    last = {"obs": obs}

    def phi() -> FloatArray:
        return _phi_from_counts(last["obs"], n_items, n_levels, prior)

    state = {"phi": phi()}
    density = [1.0]

    def reduced(current: HMMParams, iteration: int) -> tuple[float, FloatArray, FloatArray]:
        if iteration > 1:
            state["phi"] = phi()
        tables = _channel_tables(current.emissionprob, state["phi"], weight, item_weight)
        sparse = density[0] < hmm_em.SPARSE_BELOW
        stats = estep(current, evidence, False, iteration, sparse, _ChannelStep(n_levels, tables))
        steps = sum(s.n_steps for s in stats)
        density[0] = sum(s.density * s.n_steps for s in stats) / max(steps, 1)
        log_likelihood, trans_counts, obs_counts = _reduce(stats, iteration)
        last["obs"] = obs_counts
        return log_likelihood, trans_counts, np.ascontiguousarray(obs_counts[:, :n_items])

    max_iter, tol = limits
    result = em_loop(params, reduced, max_iter, tol, progress, stacklevel=6)
    return result, phi()
