"""Atomic file output: every file introspect writes goes to a temporary name, then is renamed.

A run killed midway therefore leaves either the previous file or the new one, never a
half-written file.
"""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from .errors import ConfigError, ModelFileError

__all__ = ["atomic_path", "read_npz", "write_table", "write_tables"]


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; rename it onto ``target`` on success.

    The temporary file keeps ``target``'s suffix so writers that dispatch on it (pandas,
    numpy) behave the same. On any exception the temporary file is removed and
    ``target`` is untouched. The file's data is flushed to disk (``fsync``) before the
    rename and the folder's entry after it, so a power cut leaves the old file or the
    new one, not an empty one.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(
        prefix=f".{target.name}.", suffix=f".tmp{target.suffix}", dir=target.parent
    )
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        # mkstemp makes the file private (0600); give it the mode a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        _fsync(tmp)
        os.replace(tmp, target)
        _fsync_folder(target.parent)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def _fsync(path: Path) -> None:
    with open(path, "rb") as handle:
        os.fsync(handle.fileno())


def _fsync_folder(folder: Path) -> None:
    """Flush a rename in ``folder`` to disk, where the system allows opening folders."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # Windows cannot open a folder; its renames need no folder flush
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_table(frame: pd.DataFrame, target: str | os.PathLike[str]) -> Path:
    """Write ``frame`` as CSV or Parquet (by the suffix of ``target``), atomically."""
    return write_tables([(frame, target)])[0]


def write_tables(tables: Sequence[tuple[pd.DataFrame, str | os.PathLike[str]]]) -> list[Path]:
    """Write several tables (CSV or Parquet by suffix) so that all of them appear or none.

    Every table is written to its temporary file first; only when all are written are
    they renamed onto their targets, so a failure (or a kill) while writing any of them
    leaves every target untouched.
    """
    targets = [Path(target) for _, target in tables]
    for target in targets:
        if target.suffix.lower() not in (".csv", ".parquet"):
            raise ConfigError(
                f"{target}: tables are written as .csv or .parquet, not {target.suffix!r}"
            )
    with contextlib.ExitStack() as stack:
        for (frame, _), target in zip(tables, targets, strict=True):
            tmp = stack.enter_context(atomic_path(target))
            if target.suffix.lower() == ".csv":
                frame.to_csv(tmp, index=False)
            else:
                frame.to_parquet(tmp, index=False)
    return targets


def read_npz(
    path: Path, check: Callable[[bytes], object] | None = None
) -> tuple[bytes, dict[str, npt.NDArray[Any]]]:
    """The bytes of an ``.npz`` file (for its digest) and its arrays, never unpickled.

    ``check``, if given, sees the bytes before they are parsed (to refuse a file whose
    digest is not the recorded one before reading anything from it).

    Raises
    ------
    ModelFileError
        If the file is missing, unreadable, truncated or not an npz archive.
    """
    try:
        data = path.read_bytes()
    except FileNotFoundError as err:
        raise ModelFileError(f"{path.parent}: no {path.name}") from err
    except OSError as err:
        raise ModelFileError(f"{path}: unreadable ({err})") from err
    if check is not None:
        check(data)
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    # Damaged zip structures and .npy headers fail in many ways inside zipfile, zlib and
    # numpy (BadZipFile, zlib.error, NotImplementedError for an unknown compression,
    # tokenize.TokenError from a header, MemoryError for an absurd size, ...): these
    # bytes are all the call reads, so any failure means an unreadable file.
    except Exception as err:
        raise ModelFileError(
            f"{path}: unreadable or truncated ({type(err).__name__}: {err})"
        ) from err
    return data, arrays
