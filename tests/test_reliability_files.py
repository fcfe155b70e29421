"""No lost data and determinism: atomic writes, runs killed midway, byte-identical model files.

* Every writer (logs, tables, model, results folder, report) puts its bytes under a
  temporary name and renames it: a failure inside the write leaves the previous file
  byte for byte and no temporary file.
* ``introspect learn`` killed (SIGKILL, SIGTERM) during its long stage leaves an earlier
  model intact and nothing beside it; killed inside the model write (the process
  signals itself from the npz writer, so the moment is exact, not lucky timing) it
  still leaves the earlier model readable and its files unchanged.
* The same command with the same seed writes byte-identical model files in separate
  processes, whether EM runs on 1 or 2 threads (its default is the CPUs the process
  may use, so the test pins the CPU affinity of the child).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from introspect import _io
from introspect.errors import ConvergenceWarning, InputError
from introspect.evaluate import EvaluationResult
from introspect.labels import NAVIGATION_LABELS
from introspect.logs import load_logs, write_logs
from introspect.model import BehaviourModel
from introspect.modelfile import load_model, save_model
from introspect.report import html, load_results, save_results, write_report
from introspect.simulate import simulate
from introspect.trajectories import Trajectories

PYTHON = sys.executable
CLI = [PYTHON, "-m", "introspect.cli"]
SMALL = "[model]\nmap_dim = 8\nmax_iter = 5\n"
# A map budget no test waits for: learn stays in its long stage until killed.
ENDLESS = "[model]\nmap_dim = 30\nmap_updates = 1000000000\n"


def _snapshot(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` (hidden ones included) and the SHA-256 of its bytes."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _env(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env.pop("INTROSPECT_SCHEDULER", None)
    env.pop("OMP_NUM_THREADS", None)  # set in this process by dask's nanny, if its tests ran
    env.update(extra)
    return env


@pytest.fixture(scope="module")
def runs() -> Trajectories:
    return simulate(n_runs=3, seed=4, n_jobs=1)


@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory, runs: Trajectories) -> Path:
    root = tmp_path_factory.mktemp("files")
    write_logs(runs, root / "nav.parquet")
    (root / "small.toml").write_text(SMALL)
    (root / "endless.toml").write_text(ENDLESS)
    return root


@pytest.fixture(scope="module")
def model(runs: Trajectories) -> BehaviourModel:
    with pytest.warns(ConvergenceWarning):
        return BehaviourModel(map_dim=8, max_iter=3, tol=0.0, random_state=0).fit(runs)


# ------------------------------------------------------------------ atomic_path itself


def test_atomic_path_leaves_the_target_untouched_when_the_write_fails(tmp_path: Path) -> None:
    target = tmp_path / "out.csv"
    target.write_bytes(b"earlier output\n")
    seen: list[Path] = []

    def half_a_write(error: BaseException) -> None:
        with _io.atomic_path(target) as tmp:
            seen.append(tmp)
            tmp.write_bytes(b"half a new fi")
            raise error

    for error in (OSError("disk full"), KeyboardInterrupt()):
        with pytest.raises(type(error)):
            half_a_write(error)
        tmp = seen[-1]
        assert tmp.parent == target.parent  # beside the target: same file system
        assert tmp.name.startswith(".out.csv.")
        assert tmp.suffix == ".csv"
        assert target.read_bytes() == b"earlier output\n"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]


def test_atomic_path_replaces_the_target_only_when_complete(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "out.json"
    with _io.atomic_path(target) as tmp:
        tmp.write_text("new")
        assert not target.exists()  # nothing under the real name until the rename
    assert target.read_text() == "new"
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask
    assert [p.name for p in target.parent.iterdir()] == ["out.json"]


def test_atomic_path_flushes_the_data_before_the_rename_and_the_folder_after(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    events: list[tuple[str, str]] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        real_fsync(fd)

    def replace(src: object, dst: object) -> None:
        events.append(("replace", str(dst)))
        real_replace(src, dst)  # type: ignore[arg-type]

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    target = tmp_path / "out.json"
    with _io.atomic_path(target) as tmp:
        tmp.write_text("new")
    assert [kind for kind, _ in events] == ["fsync", "replace", "fsync"]
    assert Path(events[0][1]).name.startswith(".out.json.")  # the temporary file's data
    assert events[1][1] == str(target)
    assert Path(events[2][1]) == tmp_path  # then the folder's entry


# ------------------------------------------------------------------ every writer


def _full_disk(self: object, path: object, *args: object, **kwargs: object) -> None:
    """A DataFrame writer that writes part of a file to its path, then fails like a full disk."""
    Path(str(path)).write_bytes(b"PAR1 partial bytes")
    raise OSError(28, "No space left on device")


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_write_logs_and_tables_fail_without_touching_the_earlier_file(
    tmp_path: Path, runs: Trajectories, monkeypatch: pytest.MonkeyPatch, suffix: str
) -> None:
    target = tmp_path / f"nav{suffix}"
    write_logs(runs.subset([0]), target)
    before = _snapshot(tmp_path)
    method = "to_csv" if suffix == ".csv" else "to_parquet"
    with monkeypatch.context() as patch:
        patch.setattr(pd.DataFrame, method, _full_disk)
        with pytest.raises(OSError, match="No space left"):
            write_logs(runs, target)
        with pytest.raises(OSError, match="No space left"):
            _io.write_table(pd.DataFrame({"a": [1.0]}), target)
    assert _snapshot(tmp_path) == before
    assert load_logs(target).ids == (runs[0].id,)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_tables_written_together_all_appear_or_none(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, suffix: str
) -> None:
    """``explain``'s windows and segments tables: a failure on the second keeps both old."""
    windows, segments = tmp_path / f"out{suffix}", tmp_path / f"out.segments{suffix}"
    _io.write_tables([(pd.DataFrame({"a": [1.0]}), windows), (pd.DataFrame({"b": [2]}), segments)])
    before = _snapshot(tmp_path)
    method = "to_csv" if suffix == ".csv" else "to_parquet"
    real = getattr(pd.DataFrame, method)
    calls = []

    def second_fails(self: pd.DataFrame, path: object, *args: object, **kwargs: object) -> None:
        calls.append(path)
        if len(calls) == 2:
            _full_disk(self, path)
        real(self, path, *args, **kwargs)

    with monkeypatch.context() as patch:
        patch.setattr(pd.DataFrame, method, second_fails)
        with pytest.raises(OSError, match="No space left"):
            _io.write_tables(
                [(pd.DataFrame({"a": [9.0]}), windows), (pd.DataFrame({"b": [9]}), segments)]
            )
    assert len(calls) == 2  # the first table was written, to its temporary file
    assert _snapshot(tmp_path) == before


def test_save_model_fails_without_touching_the_earlier_model(
    tmp_path: Path, model: BehaviourModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = save_model(model, tmp_path / "model")
    before = _snapshot(tmp_path)
    other = BehaviourModel(map_dim=8, max_iter=1, random_state=1)
    with pytest.warns(ConvergenceWarning):
        other.fit(simulate(n_runs=2, seed=9, n_jobs=1))

    def broken_text(self: Path, data: str, *args: object, **kwargs: object) -> int:
        self.write_bytes(data[:20].encode())
        raise OSError(28, "No space left on device")

    # the npz is complete under its temporary name when the JSON write fails: neither
    # file may change (both or none)
    with monkeypatch.context() as patch:
        patch.setattr(Path, "write_text", broken_text)
        with pytest.raises(OSError, match="No space left"):
            save_model(other, folder)
    assert _snapshot(tmp_path) == before

    def broken_savez(file: object, *args: object, **kwargs: object) -> None:
        file.write(b"PK\x03\x04 partial")  # type: ignore[attr-defined]
        raise OSError(28, "No space left on device")

    with monkeypatch.context() as patch:
        patch.setattr(np, "savez", broken_savez)
        with pytest.raises(OSError, match="No space left"):
            save_model(other, folder)
    assert _snapshot(tmp_path) == before
    np.testing.assert_array_equal(load_model(folder).params_.transmat, model.params_.transmat)


def _result(seed: int) -> EvaluationResult:
    rng = np.random.default_rng(seed)
    rows = []
    for method in ("introspect", "ceiling"):
        for fold in range(2):
            rows.append(
                {
                    "method": method,
                    "map_dim": 8,
                    "split": True,
                    "seed": seed,
                    "fold": fold,
                    **{
                        name: float(rng.random())
                        for name in (
                            "accuracy",
                            "macro_f1",
                            "accuracy_interpreted",
                            "macro_f1_interpreted",
                            "observer_agreement",
                            "log_likelihood",
                        )
                    },
                    "n_evidence": 5,
                    "n_states": 7,
                    "n_windows": 40,
                    "evidence": rng.integers(0, 5, 40),
                }
            )
    n = len(NAVIGATION_LABELS.all)
    confusion = {m: rng.integers(0, 9, (n, n)) for m in ("ceiling", "introspect")}
    return EvaluationResult(pd.DataFrame(rows), confusion, NAVIGATION_LABELS.all)


def test_save_results_fails_without_touching_the_earlier_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = save_results(_result(0), tmp_path / "results")
    before = _snapshot(tmp_path)
    calls = {"n": 0}
    real = pd.DataFrame.to_csv

    def second_csv_fails(self: pd.DataFrame, path: object, *args: object, **kw: object) -> object:
        calls["n"] += 1
        if calls["n"] == 2:  # results.csv went through; summary.csv fails
            Path(str(path)).write_bytes(b"method,map")
            raise OSError(28, "No space left on device")
        return real(self, path, *args, **kw)  # type: ignore[call-overload]

    with monkeypatch.context() as patch:
        patch.setattr(pd.DataFrame, "to_csv", second_csv_fails)
        with pytest.raises(OSError, match="No space left"):
            save_results(_result(1), folder)
    assert _snapshot(tmp_path) == before
    loaded = load_results(folder)
    assert set(loaded.table["seed"]) == {0}


def test_results_folder_mixing_two_saves_is_refused(tmp_path: Path) -> None:
    """A kill between the renames could leave a new table beside the old manifest."""
    old = save_results(_result(0), tmp_path / "old")
    new = save_results(_result(1), tmp_path / "new")
    (old / "results.csv").write_bytes((new / "results.csv").read_bytes())  # same row count
    with pytest.raises(InputError, match=r"results\.csv: not the file evaluation\.json was"):
        load_results(old)
    save_results(_result(0), old)
    (old / "evidence.npz").write_bytes((new / "evidence.npz").read_bytes())
    with pytest.raises(InputError, match=r"evidence\.npz: not the file evaluation\.json was"):
        load_results(old)


def test_write_report_fails_without_touching_the_earlier_report(
    tmp_path: Path, model: BehaviourModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The page itself is not under test here, only how it reaches the disk.
    monkeypatch.setattr(html, "build_report", lambda model, title: f"<html>{title}</html>")
    target = write_report(tmp_path / "report.html", model, title="first")
    before = _snapshot(tmp_path)

    def broken_text(self: Path, data: str, *args: object, **kwargs: object) -> int:
        self.write_bytes(data[:100].encode())
        raise OSError(28, "No space left on device")

    with monkeypatch.context() as patch:
        patch.setattr(Path, "write_text", broken_text)
        with pytest.raises(OSError, match="No space left"):
            write_report(target, model, title="second")
    assert _snapshot(tmp_path) == before
    assert "first" in target.read_text()


# ------------------------------------------------------------------ killed processes


def _learn(workspace: Path, out: Path, config: str, *extra: str, seed: int = 0) -> list[str]:
    """``introspect learn`` of the workspace's log into ``out``, as a command line."""
    return [*CLI, "learn", str(workspace / "nav.parquet"), "--out", str(out),
            "--config", str(workspace / config), "--seed", str(seed), *extra]  # fmt: skip


@pytest.fixture(scope="module")
def first_model(workspace: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A model folder written by a completed ``introspect learn`` (seed 0, all CPUs)."""
    out = tmp_path_factory.mktemp("first") / "model"
    done = subprocess.run(
        _learn(workspace, out, "small.toml", "-q"), env=_env(), capture_output=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    return out


@pytest.fixture
def earlier(first_model: Path, tmp_path: Path) -> Path:
    """A copy of ``first_model``: the earlier output a new run must not damage."""
    return Path(shutil.copytree(first_model, tmp_path / "model"))


def _wait_for(process: subprocess.Popen[bytes], text: bytes, timeout: float = 60.0) -> None:
    """Read the child's stderr until ``text`` appears (the child is then past that point)."""
    assert process.stderr is not None
    seen = b""
    deadline = time.monotonic() + timeout
    while text not in seen:
        assert time.monotonic() < deadline, seen
        line = process.stderr.readline()
        assert line, f"the child ended early: {seen!r}"
        seen += line


posix_only = pytest.mark.skipif(os.name != "posix", reason="POSIX signals")


@posix_only
@pytest.mark.parametrize("name", ["SIGKILL", "SIGTERM"])
def test_learn_killed_in_its_long_stage_leaves_the_earlier_model(
    workspace: Path, earlier: Path, name: str
) -> None:
    sig = getattr(signal, name)
    before = _snapshot(earlier.parent)
    process = subprocess.Popen(
        _learn(workspace, earlier, "endless.toml", "-v"),
        env=_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        _wait_for(process, b"loaded 3 runs")  # logs read: the map training has begun
        time.sleep(0.5)
        assert process.poll() is None  # still learning: the kill lands in the long stage
        process.send_signal(sig)
        # SIGTERM: the CLI's handler unwinds and exits 128 + 15, like a shell would show
        assert process.wait(timeout=30) == (-sig if name == "SIGKILL" else 128 + sig)
    finally:
        if process.poll() is None:
            process.kill()
        process.wait()
        assert process.stderr is not None
        process.stderr.close()
    assert _snapshot(earlier.parent) == before
    load_model(earlier)


# The real ``introspect learn``, with the npz writer patched to deliver a signal to its
# own process once the new npz is complete under its temporary name: the signal lands
# inside save_model, between writing and renaming, every time.
_SIGNAL_IN_WRITE = textwrap.dedent(
    """
    import os, signal, sys, time
    import numpy as np
    from introspect.cli import main

    # a shell that starts jobs in the background hands them SIGINT ignored; Python then
    # keeps it ignored, and Ctrl-C is what this case is about
    signal.signal(signal.SIGINT, signal.default_int_handler)

    real = np.savez

    def savez(file, *args, **kwargs):
        real(file, *args, **kwargs)
        file.flush()
        os.kill(os.getpid(), getattr(signal, sys.argv[1]))
        for _ in range(1000):  # SIGKILL, SIGTERM end the process; SIGINT raises in here
            time.sleep(0.01)
        os._exit(99)  # the signal never came

    np.savez = savez
    sys.exit(main(sys.argv[2:]))
    """
)


@posix_only
@pytest.mark.parametrize("name", ["SIGKILL", "SIGTERM", "SIGINT"])
def test_learn_killed_inside_the_model_write_leaves_the_earlier_model(
    workspace: Path, earlier: Path, name: str
) -> None:
    before = _snapshot(earlier.parent)
    argv = _learn(workspace, earlier, "small.toml", "-q")[3:]
    done = subprocess.run(
        [PYTHON, "-c", _SIGNAL_IN_WRITE, name, *argv],
        env=_env(),
        capture_output=True,
        timeout=120,
    )
    sig = getattr(signal, name)
    if name == "SIGINT":  # Python turns it into KeyboardInterrupt: the CLI's exit code
        assert done.returncode == 130, done.stderr
        assert b"interrupted" in done.stderr
    elif name == "SIGTERM":  # the CLI's handler unwinds like an interrupt
        assert done.returncode == 128 + sig, done.stderr
        assert b"terminated" in done.stderr
    else:
        assert done.returncode == -sig, done.stderr
    after = _snapshot(earlier.parent)
    # the model's own files are the earlier ones, byte for byte, and load
    assert {k: v for k, v in after.items() if not Path(k).name.startswith(".")} == before
    load_model(earlier)
    leftovers = [Path(k).name for k in after if k not in before]
    if name in ("SIGINT", "SIGTERM"):
        assert leftovers == []  # the interrupt ran the clean-up
    else:
        # No process can clean up after SIGKILL: at most the hidden temporary file is
        # left, never under a name anything reads.
        assert len(leftovers) <= 1
        assert all(n.startswith(".arrays.npz.") and ".tmp" in n for n in leftovers)


# ------------------------------------------------------------------ determinism


def _affinity(cpus: set[int]) -> Callable[[], None]:
    def pin() -> None:
        os.sched_setaffinity(0, cpus)

    return pin


needs_two_cpus = pytest.mark.skipif(
    not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
    reason="pinning 1 and 2 CPUs needs Linux and two CPUs",
)


@needs_two_cpus
def test_learn_writes_byte_identical_models_in_separate_processes_on_1_or_2_threads(
    workspace: Path, first_model: Path, tmp_path: Path
) -> None:
    cpus = sorted(os.sched_getaffinity(0))
    one, two = set(cpus[:1]), set(cpus[:2])
    logs = workspace / "nav.parquet"
    threads = "from introspect.hmm.em import default_threads; print(default_threads())"
    children = {
        name: subprocess.Popen(
            command,
            env=_env(NUMBA_NUM_THREADS=str(len(pinned))),
            preexec_fn=_affinity(pinned),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        for name, command, pinned in (
            ("1-thread", _learn(workspace, tmp_path / "1-thread", "small.toml", "-q"), one),
            ("2-threads", _learn(workspace, tmp_path / "2-threads", "small.toml", "-q"), two),
            ("threads-1", [PYTHON, "-c", threads], one),
            ("threads-2", [PYTHON, "-c", threads], two),
        )
    }
    out = {}
    for name, child in children.items():
        stdout, stderr = child.communicate(timeout=180)
        assert child.returncode == 0, (name, stderr)
        out[name] = stdout
    # EM's default thread count really was 1 and 2 in the pinned children
    assert (int(out["threads-1"]), int(out["threads-2"])) == (1, 2)
    # first_model: another process, all CPUs, same command and seed
    for name in ("1-thread", "2-threads"):
        for file in ("model.json", "arrays.npz"):
            assert (tmp_path / name / file).read_bytes() == (first_model / file).read_bytes(), (
                name,
                file,
            )
    # the comparison can fail: another seed gives other bytes
    with pytest.warns(ConvergenceWarning):
        other = BehaviourModel(map_dim=8, max_iter=5, random_state=1).fit(load_logs(logs))
    other_folder = save_model(other, tmp_path / "seed-1")
    assert (other_folder / "arrays.npz").read_bytes() != (first_model / "arrays.npz").read_bytes()
