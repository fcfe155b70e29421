"""The command line end to end on small data: exit codes, files written, one-line errors."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from introspect.cli import main
from introspect.logs import load_logs
from introspect.trajectories import Trajectories


@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("cli")
    assert main(["simulate", "--runs", "6", "--seed", "4", "--jobs", "1", "-q",
                 "--out", str(root / "nav.parquet")]) == 0  # fmt: skip
    (root / "cfg.toml").write_text("[model]\nmap_dim = 12\nmax_iter = 200\n")
    return root


def test_simulate_writes_a_valid_log_and_the_same_bytes_for_the_same_seed(
    workspace: Path, tmp_path: Path
) -> None:
    runs = load_logs(workspace / "nav.parquet")
    assert len(runs) == 6
    assert runs.has_truth
    assert main(["simulate", "--runs", "6", "--seed", "4", "--jobs", "1", "-q",
                 "--out", str(tmp_path / "again.csv")]) == 0  # fmt: skip
    assert main(["simulate", "--runs", "6", "--seed", "4", "--jobs", "2", "-q",
                 "--out", str(tmp_path / "again.parquet")]) == 0  # fmt: skip
    # same seed, same bytes, whatever the number of workers
    assert (tmp_path / "again.parquet").read_bytes() == (workspace / "nav.parquet").read_bytes()
    csv = pd.read_csv(tmp_path / "again.csv", keep_default_na=False)
    parquet = pd.read_parquet(workspace / "nav.parquet")
    pd.testing.assert_frame_equal(
        csv.drop(columns=["trajectory", "label", "truth"]),
        parquet.drop(columns=["trajectory", "label", "truth"]),
        check_dtype=False,
    )


def test_simulate_can_inject_faults_and_log_commands(tmp_path: Path) -> None:
    for name, extra in (("plain", []), ("faulty", ["--faults", "1", "--commands"])):
        assert main(["simulate", "--runs", "8", "--seed", "4", "--jobs", "1", "-q", *extra,
                     "--out", str(tmp_path / f"{name}.parquet")]) == 0  # fmt: skip
    plain, faulty = load_logs(tmp_path / "plain.parquet"), load_logs(tmp_path / "faulty.parquet")
    assert faulty.columns == (*plain.columns, "cmd_v", "cmd_omega")

    def failures(runs: Trajectories) -> int:
        return sum(r.truth is not None and r.truth[-1] in ("collision", "stuck") for r in runs.runs)

    # every run of the second set has a fault, and most faults end in a failure
    assert failures(faulty) >= 4
    assert failures(faulty) > failures(plain)


def test_simulate_can_log_the_ground_velocity(tmp_path: Path) -> None:
    out = tmp_path / "velocity.parquet"
    assert main(["simulate", "--runs", "2", "--seed", "4", "--jobs", "1", "-q",
                 "--ground-velocity", "--out", str(out)]) == 0  # fmt: skip
    logs = load_logs(out)
    assert logs.columns[-2:] == ("ground_forward", "ground_left")
    table = logs.to_frame()
    # without a slip its norm is about the odometry's speed, and its angle off the heading
    # the odometry's own: the wheels and the floor agree
    speed = np.hypot(table["ground_forward"], table["ground_left"])
    assert (speed - np.hypot(table["vx"], table["vy"])).abs().median() < 0.05
    ahead = table["vx"] * np.cos(table["theta"]) + table["vy"] * np.sin(table["theta"])
    assert (table["ground_forward"] - ahead).abs().median() < 0.05


def test_simulate_can_log_the_laser_no_return_share(tmp_path: Path) -> None:
    out = tmp_path / "health.parquet"
    assert main(["simulate", "--runs", "2", "--seed", "6", "--jobs", "1", "-q",
                 "--faults", "1", "--no-return", "--out", str(out)]) == 0  # fmt: skip
    logs = load_logs(out)
    assert logs.columns[-1] == "laser_no_return"
    table = logs.to_frame()
    share = table["laser_no_return"]
    assert share.between(0.0, 1.0).all()
    # a run of seed 6 has a failing laser: a scan with no return reads max_range
    blind = share == 1.0
    assert blind.sum() > 10
    assert (table.loc[blind, "laser_min"] == 8.0).all()
    assert (table.loc[~blind, "laser_min"] < 8.0).all()


def test_simulate_can_log_the_ground_speed(tmp_path: Path) -> None:
    out = tmp_path / "ground.parquet"
    assert main(["simulate", "--runs", "2", "--seed", "4", "--jobs", "1", "-q", "--ground-speed",
                 "--out", str(out)]) == 0  # fmt: skip
    logs = load_logs(out)
    assert logs.columns[-1] == "ground_speed"
    table = logs.to_frame()
    assert (table["ground_speed"] >= 0).all()
    # the sensor reads the base's motion: about the odometry's speed in a run without a slip
    gap = (table["ground_speed"] - np.hypot(table["vx"], table["vy"])).abs()
    assert gap.median() < 0.05


def test_simulate_can_log_a_range_ring(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ring.parquet"
    assert main(["simulate", "--runs", "2", "--seed", "4", "--jobs", "1", "-q", "--ring", "12",
                 "--out", str(out)]) == 0  # fmt: skip
    table = load_logs(out).to_frame()
    ring = [f"ring_{k}" for k in range(12)]
    assert set(ring) <= set(table.columns)
    assert (table[ring].to_numpy() > 0).all()
    capsys.readouterr()
    assert main(["simulate", "--runs", "2", "--ring", "-1", "--out",
                 str(tmp_path / "bad.parquet")]) != 0  # fmt: skip
    assert "ring_sectors must be a whole number >= 0; got -1" in capsys.readouterr().err
    assert not (tmp_path / "bad.parquet").exists()


def test_learn_then_explain(workspace: Path, capsys: pytest.CaptureFixture[str]) -> None:
    model = workspace / "model"
    code = main(["learn", str(workspace / "nav.parquet"), "--out", str(model),
                 "--config", str(workspace / "cfg.toml"), "--seed", "0"])  # fmt: skip
    assert code == 0
    captured = capsys.readouterr()
    out = captured.out
    assert "evidence items |ξ|" in out
    assert "EM iterations" in out
    # stderr is not a terminal here: progress comes as plain lines, each stage to its end
    progress = [line for line in captured.err.splitlines() if re.match(r"\w+: \d+/\d+ \(", line)]
    stages = {line.split(":")[0] for line in progress}
    assert {"map", "em"} <= stages
    assert re.match(r"map: (\d+)/\1 ", [x for x in progress if x.startswith("map")][-1])
    assert len(progress) <= 40  # a tenth of a stage at a time, not one line per update
    assert (model / "model.json").is_file()
    assert (model / "arrays.npz").is_file()

    table = workspace / "explained.csv"
    assert main(["explain", str(model), str(workspace / "nav.parquet"), "--out", str(table)]) == 0
    out = capsys.readouterr().out
    windows = pd.read_csv(table)
    assert list(windows.columns) == [
        "trajectory", "t", "evidence", "state", "label", "interpreted_label",
        "filtered_probability", "smoothed_probability",
    ]  # fmt: skip
    assert windows["trajectory"].nunique() == 6
    segments = pd.read_csv(workspace / "explained.segments.csv")
    assert set(segments["label"]) <= set(windows["interpreted_label"])
    assert out.count("→") >= 6  # one summary line per run

    # logs without a column the model's features read: the error names the file
    short = workspace / "no-front.csv"
    pd.read_parquet(workspace / "nav.parquet").drop(columns=["laser_front"]).to_csv(
        short, index=False
    )
    for argv in (
        ["explain", str(model), str(short), "--out", str(workspace / "never.csv")],
        ["learn", str(short), "--out", str(workspace / "never")],
        ["monitor", str(model), "--input", str(short)],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1
        assert err[0].startswith(f"error: {short}")
        assert "['laser_front']" in err[0]
    assert not (workspace / "never.csv").exists()
    assert not (workspace / "never").exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["learn", "nowhere.csv", "--out", "m"], "error: "),
        (["explain", "no-model", "x.csv", "--out", "y.csv"], "not a model folder"),
        (["learn", "{nav}", "--out", "{tmp}/m", "--config", "{tmp}/missing.toml"],
         "no such configuration file"),
    ],
)  # fmt: skip
def test_errors_are_one_line_with_exit_2(
    workspace: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    argv: list[str],
    message: str,
) -> None:
    argv = [a.format(nav=workspace / "nav.parquet", tmp=tmp_path) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err
    assert "Traceback" not in err
    assert len(err.splitlines()) == 1


def test_help_has_examples(capsys: pytest.CaptureFixture[str]) -> None:
    commands = ("simulate", "learn", "explain", "evaluate", "import", "report", "monitor", "demo")
    for command in commands:
        with pytest.raises(SystemExit) as exit_info:
            main([command, "--help"])
        assert exit_info.value.code == 0
        assert re.search(r"examples?: introspect", capsys.readouterr().out)


def test_evaluate_writes_a_results_folder(workspace: Path, tmp_path: Path) -> None:
    from introspect.report import load_results

    out = tmp_path / "results"
    code = main(["evaluate", str(workspace / "nav.parquet"), "--folds", "2", "--sizes", "8",
                 "--jobs", "1", "-q", "--out", str(out)])  # fmt: skip
    assert code == 0
    result = load_results(out)
    methods = set(result.table["method"])
    assert methods == {
        "introspect",
        "items",
        "paper",
        "no_split",
        "kmeans",
        "gaussian_hmm",
        "ceiling",
    }
    assert len(result.table) == 2 * len(methods)  # one row per method and fold
    assert result.table["accuracy"].between(0, 1).all()
    assert not (out / "sweep.png").exists()  # one grid size: no sweep to draw


def test_evaluate_draws_a_sweep_over_sizes_and_drops_it_when_rerun_at_one(
    workspace: Path, tmp_path: Path
) -> None:
    out = tmp_path / "sweep"
    code = main(["evaluate", str(workspace / "nav.parquet"), "--folds", "2", "--sizes", "6,8",
                 "--splitting", "both", "--no-baselines", "--jobs", "1", "-q",
                 "--out", str(out)])  # fmt: skip
    assert code == 0
    with Image.open(out / "sweep.png") as image:
        assert image.format == "PNG"
        pixels = np.asarray(image.convert("L"))
    assert pixels.shape[1] > 600
    assert pixels.min() < 100  # drawn, not blank
    assert not list(out.glob(".*tmp*"))
    code = main(["evaluate", str(workspace / "nav.parquet"), "--folds", "2", "--sizes", "8",
                 "--no-baselines", "--jobs", "1", "-q", "--out", str(out)])  # fmt: skip
    assert code == 0
    assert not (out / "sweep.png").exists()
