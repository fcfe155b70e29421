"""The ``introspect`` command line: the only module that prints or exits.

Every command catches the library's :class:`~introspect.errors.IntrospectError` and
prints it as one line on stderr with exit code 2; warnings are shown as
``warning: ...`` lines. Progress bars go to stderr, summaries to stdout.
"""

from __future__ import annotations

import argparse
import functools
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ._version import __version__
from .errors import IntrospectError, IntrospectWarning

__all__ = ["main"]

EXIT_ERROR = 2
SWEEP_PLOT_NAME = "sweep.png"


class _Ui:
    """Consoles and progress bars, honouring --quiet and --verbose."""

    def __init__(self, quiet: bool, verbose: bool) -> None:
        self.quiet = quiet
        self.verbose = verbose
        self.out = Console(highlight=False, soft_wrap=True)
        self.err = Console(stderr=True, highlight=False, soft_wrap=True)

    def info(self, message: str) -> None:
        if not self.quiet:
            self.out.print(message)

    def detail(self, message: str) -> None:
        if self.verbose:
            self.err.print(f"[dim]{message}[/dim]")

    def table(self, table: Table) -> None:
        if not self.quiet:
            self.out.print(table)

    @contextmanager
    def progress(self) -> Iterator[Callable[[str, int, int, dict[str, Any]], None]]:
        """A ``progress(stage, done, total, info)`` callback drawing one bar per stage.

        When stderr is not a terminal (a log file, a CI job) bars cannot redraw, so the
        callback writes a plain line instead, at each tenth of a stage or every 30 s.
        """
        if not self.err.is_terminal:
            yield self._line_progress()
            return
        bars = Progress(
            TextColumn("{task.description:<10}"),
            BarColumn(),
            TextColumn("{task.completed}/{task.total}"),
            TextColumn("{task.fields[note]}"),
            TimeElapsedColumn(),
            console=self.err,
            disable=self.quiet,
            transient=False,
        )
        tasks: dict[str, Any] = {}

        def update(stage: str, done: int, total: int, info: dict[str, Any]) -> None:
            if stage not in tasks:
                tasks[stage] = bars.add_task(stage, total=total, note="")
            note = ""
            if "log_likelihood" in info:
                note = f"log L = {info['log_likelihood']:.2f}"
            bars.update(tasks[stage], completed=done, total=total, note=note)

        with bars:
            yield update
            for task_id in tasks.values():
                task = bars.tasks[task_id]
                bars.update(task_id, total=task.completed)

    def _line_progress(self) -> Callable[[str, int, int, dict[str, Any]], None]:
        start = time.monotonic()
        last: dict[str, tuple[int, float]] = {}  # stage -> (tenth reported, when)

        def update(stage: str, done: int, total: int, info: dict[str, Any]) -> None:
            if self.quiet or total <= 0:
                return
            now = time.monotonic()
            tenth = min(10, 10 * done // total)
            reported, when = last.get(stage, (-1, start))
            if tenth > reported or now - when >= 30.0:
                last[stage] = (tenth, now)
                self.err.print(f"{stage}: {done}/{total} ({now - start:.0f} s)")

        return update


# ---------------------------------------------------------------------------- commands


def _simulate(args: argparse.Namespace, ui: _Ui) -> Any:
    import dataclasses

    from .simulate import FaultConfig, SimConfig, simulate, summarise

    config = SimConfig()
    if getattr(args, "failure_rate", None) is not None:
        config = dataclasses.replace(config, failure_rate=args.failure_rate)
    if getattr(args, "faults", None) is not None:
        config = dataclasses.replace(config, faults=FaultConfig(rate=args.faults))
    if getattr(args, "commands", False):
        config = dataclasses.replace(config, log_commands=True)
    if getattr(args, "ring", None) is not None:
        config = dataclasses.replace(config, ring_sectors=args.ring)
    if getattr(args, "ground_speed", False):
        config = dataclasses.replace(config, log_ground_speed=True)
    if getattr(args, "ground_velocity", False):
        config = dataclasses.replace(config, log_ground_velocity=True)
    if getattr(args, "no_return", False):
        config = dataclasses.replace(config, log_no_return=True)
    with ui.progress() as progress:
        runs = simulate(
            n_runs=args.runs,
            seed=args.seed,
            config=config,
            progress=lambda done, total: progress("simulate", done, total, {}),
            n_jobs=args.jobs,
        )
    ui.table(_rows_table("simulated data", summarise(runs).rows()))
    return runs


def _cmd_simulate(args: argparse.Namespace, ui: _Ui) -> int:
    from .logs import write_logs

    start = time.perf_counter()
    runs = _simulate(args, ui)
    write_logs(runs, args.out)
    ui.info(f"wrote {len(runs)} runs to {args.out} in {time.perf_counter() - start:.1f} s")
    return 0


def _rows_table(title: str, rows: Sequence[tuple[str, str]]) -> Table:
    table = Table(title=title)
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for key, value in rows:
        table.add_row(key, value)
    return table


def _load_runs(path: Path, config: Any, ui: _Ui, spec: Any = None) -> Any:
    """Logs (CSV, Parquet, folder) or ROS bags, by what ``path`` is.

    With ``spec`` (a feature spec; default the config's), the logs must hold every raw
    column it reads: the error names the file, before any work starts.
    """
    from .errors import InputError
    from .features import FeatureExtractor
    from .logs import load_logs
    from .rosbag import is_bag, read_bag

    if is_bag(path):
        runs = read_bag(path, label_set=config.label_set, **config.bag_options())
    else:
        runs = load_logs(path, label_set=config.label_set, rate_hz=config.rate_hz)
    ui.detail(f"loaded {len(runs)} runs, {runs.n_samples} samples from {path}")
    reads = FeatureExtractor(config.feature_spec if spec is None else spec).spec_.raw_columns
    missing = [c for c in reads if c not in runs.columns]
    if missing:
        raise InputError(
            f"{path}: the feature spec reads raw columns {missing}, which the logs do not "
            f"have; the logs have {list(runs.columns)}"
        )
    return runs


def _learn(logs: Path, config_path: Path | None, seed: int | None, ui: _Ui) -> Any:
    from .config import load_config
    from .model import BehaviourModel

    config = load_config(config_path)
    runs = _load_runs(logs, config, ui)
    params = dict(config.model)
    if seed is not None:
        params["random_state"] = seed
    model = BehaviourModel(feature_spec=config.feature_spec, **params)
    with ui.progress() as progress:
        model.fit(runs, progress=progress)
    return model, runs


def _model_table(model: Any) -> Table:
    space = model.state_space_
    table = Table(title="learned model")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    table.add_row("evidence items |ξ|", str(model.map_.n_evidence))
    table.add_row("states |Ψ| (with s_start, s_end)", str(space.n_states))
    for label in space.label_set.all:
        table.add_row(f"  substates of {label}", str(len(space.substates(label))))
    table.add_row(
        "EM iterations", f"{model.n_iter_} ({'converged' if model.converged_ else 'not converged'})"
    )
    table.add_row("final log-likelihood", f"{model.log_likelihoods_[-1]:.2f}")
    table.add_row("windows", str(model.n_windows_))
    for stage, seconds in model.timings_.items():
        table.add_row(f"time: {stage}", f"{seconds:.2f} s")
    return table


def _cmd_learn(args: argparse.Namespace, ui: _Ui) -> int:
    from .modelfile import save_model

    model, _ = _learn(Path(args.logs), args.config, args.seed, ui)
    save_model(model, args.out)
    ui.table(_model_table(model))
    ui.info(f"model written to {args.out}")
    return 0


def _cmd_explain(args: argparse.Namespace, ui: _Ui) -> int:
    from ._io import write_tables
    from .config import load_config
    from .explain import run_summary, segments_table, windows_table
    from .modelfile import load_model

    model = load_model(args.model)
    config = load_config(args.config)
    config = config.with_label_set(model.label_set_)
    runs = _load_runs(Path(args.logs), config, ui, model.features_.spec_)
    explained = model.explain(runs)
    out = Path(args.out)
    segments = out.with_name(f"{out.stem}.segments{out.suffix}")
    write_tables([(windows_table(explained), out), (segments_table(explained), segments)])
    for e in explained:
        ui.info(run_summary(e))
    ui.info(f"windows: {out}\nsegments: {segments}")
    return 0


def _int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError as err:
        raise argparse.ArgumentTypeError(
            f"expected integers separated by commas; got {text!r}"
        ) from err
    if not values:
        raise argparse.ArgumentTypeError("expected at least one integer")
    return values


def _cmd_evaluate(args: argparse.Namespace, ui: _Ui) -> int:
    from .config import load_config
    from .distributed import parallel_backend
    from .evaluate import METHODS, evaluate, merge_results
    from .report.results_io import save_results

    config = load_config(args.config)
    runs = _load_runs(Path(args.logs), config, ui)
    splitting = {"both": (True, False), "on": (True,), "off": (False,)}[args.splitting]
    seeds = list(range(args.seeds))
    params = {**config.model, "feature_spec": config.feature_spec}
    plan: list[tuple[str, list[int], tuple[bool, ...], tuple[str, ...]]] = []
    if args.baselines:
        size = args.sizes[0] if len(args.sizes) == 1 else args.default_size
        plan.append(("baselines", [size], (True,), METHODS))
    if len(args.sizes) > 1 or splitting != (True,) or not args.baselines:
        plan.append(("sweep", args.sizes, splitting, ("introspect",)))
    results = []
    with parallel_backend(args.scheduler), ui.progress() as progress:
        for stage, sizes, split_settings, methods in plan:
            results.append(
                evaluate(
                    runs,
                    folds=args.folds,
                    seeds=seeds,
                    sizes=sizes,
                    splitting=split_settings,
                    methods=methods,
                    params=params,
                    n_jobs=args.jobs,
                    progress=functools.partial(_stage_progress, progress, stage),
                )
            )
    result = merge_results(results)
    save_results(result, args.out)
    plot = _write_sweep_plot(result.summary(), Path(args.out))
    ui.table(_summary_table(result.summary()))
    ui.info(f"results written to {args.out}")
    if plot is not None:
        ui.info(f"sweep plot: {plot}")
    return 0


def _write_sweep_plot(summary: Any, folder: Path) -> Path | None:
    """The Fig. 19 plot of a sweep over two or more grid sizes as ``folder/sweep.png``.

    A stale plot from an earlier sweep into the same folder is removed when this
    evaluation has fewer than two sizes, so the folder never shows another run's plot.
    """
    from ._io import atomic_path
    from .report.figures import sweep_figure, to_png

    target = folder / SWEEP_PLOT_NAME
    fig = sweep_figure(summary)
    if fig is None:
        target.unlink(missing_ok=True)
        return None
    with atomic_path(target) as tmp:
        tmp.write_bytes(to_png(fig, dpi=120))
    return target


def _stage_progress(
    progress: Callable[[str, int, int, dict[str, Any]], None], stage: str, done: int, total: int
) -> None:
    progress(stage, done, total, {})


def _summary_table(summary: Any) -> Table:
    table = Table(title="held-out evaluation (mean ± sd over seeds)")
    for column in (
        "method",
        "grid",
        "split",
        "accuracy",
        "interpreted",
        "macro-F1 (interp.)",
        "|ξ|",
        "|Ψ|",
    ):
        table.add_column(column, justify="left" if column == "method" else "right")

    def pm(row: Any, name: str) -> str:
        mean, sd = row[f"{name}_mean"], row[f"{name}_std"]
        return f"{mean:.3f}" + ("" if sd != sd else f" ± {sd:.3f}")  # NaN sd: one seed

    for _, row in summary.iterrows():
        table.add_row(
            str(row["method"]),
            str(row["map_dim"]),
            "yes" if row["split"] else "no",
            pm(row, "accuracy"),
            pm(row, "accuracy_interpreted"),
            pm(row, "macro_f1_interpreted"),
            f"{row['n_evidence_mean']:.0f}",
            f"{row['n_states_mean']:.0f}",
        )
    return table


def _cmd_import(args: argparse.Namespace, ui: _Ui) -> int:
    from .config import load_config
    from .logs import write_logs
    from .rosbag import read_bag

    config = load_config(args.config)
    options = config.bag_options()
    for key in ("odom", "scan", "cmd", "label_topic", "goal", "gap_tolerance", "scan_tolerance"):
        value = getattr(args, key)
        if value is not None:
            options[key] = value
    if args.labels is not None:
        options["labels"] = args.labels
    if args.rate is not None:
        options["rate_hz"] = args.rate
    runs = read_bag(args.bag, label_set=config.label_set, **options)
    write_logs(runs, args.out)
    ui.info(
        f"wrote {len(runs)} run(s), {runs.n_samples} samples at {runs.rate_hz:g} Hz to {args.out}"
    )
    return 0


def _cmd_demo(args: argparse.Namespace, ui: _Ui) -> int:
    from ._io import write_table
    from .evaluate import evaluate
    from .explain import run_summary, segments_table, windows_table
    from .logs import write_logs
    from .modelfile import save_model
    from .report import save_results, write_report

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data = out / "nav.parquet"
    started = time.perf_counter()
    runs = _simulate(args, ui)
    write_logs(runs, data)
    model, runs = _learn(data, None, args.seed, ui)
    save_model(model, out / "model")
    ui.table(_model_table(model))

    explained = model.explain(runs)
    write_table(windows_table(explained), out / "explained.parquet")
    write_table(segments_table(explained), out / "segments.parquet")
    for e in explained[:3]:
        ui.info(run_summary(e))

    with ui.progress() as progress:
        result = evaluate(
            runs,
            folds=args.folds,
            seeds=[args.seed],
            methods=("introspect", "paper", "no_split", "ceiling"),
            n_jobs=args.jobs,
            progress=lambda d, t: progress("evaluate", d, t, {}),
        )
    save_results(result, out / "results")
    ui.table(_summary_table(result.summary()))
    report = write_report(
        out / "report.html",
        model,
        trajectories=runs,
        results=result,
        title="introspect demo: simulated navigation",
        sources={"logs": str(data), "model": str(out / "model")},
    )
    ui.info(
        f"done in {time.perf_counter() - started:.0f} s\n"
        f"data: {data}\nmodel: {out / 'model'}\nexplanations: {out / 'explained.parquet'}\n"
        f"evaluation: {out / 'results'}\nreport: {report}"
    )
    return 0


# ---------------------------------------------------------------------------- parser


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="introspect",
        description="Learn behaviour HMMs from raw robot logs; explain and monitor runs.",
        epilog="example: introspect demo --out out/demo",
    )
    parser.add_argument("--version", action="version", version=f"introspect {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    noise = common.add_mutually_exclusive_group()
    noise.add_argument("-q", "--quiet", action="store_true", help="print errors only")
    noise.add_argument("-v", "--verbose", action="store_true", help="print more detail")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    _add_simulate_parser(sub, [common])
    _add_learn_parser(sub, [common])
    _add_explain_parser(sub, [common])
    _add_evaluate_parser(sub, [common])
    _add_import_parser(sub, [common])

    from ._cli_monitor import add_calibrate_parser, add_hazard_parser
    from ._cli_monitor import add_parser as add_monitor_parser
    from ._cli_report import add_parser as add_report_parser

    add_report_parser(sub, [common])
    add_monitor_parser(sub, [common])
    add_hazard_parser(sub, [common])
    add_calibrate_parser(sub, [common])
    _add_demo_parser(sub, [common])
    return parser


def _add_simulate_parser(subparsers: Any, parents: Sequence[argparse.ArgumentParser]) -> None:
    """Add ``simulate`` (navigation runs with ground truth) to the sub-commands."""
    p = subparsers.add_parser(
        "simulate",
        parents=parents,
        help="simulate navigation runs with ground truth",
        description="Simulate runs of the built-in navigation task and write them as logs.",
        epilog="example: introspect simulate --runs 58 --seed 1 --out nav.parquet",
    )
    p.add_argument("--runs", type=int, default=58, help="number of runs (default 58)")
    p.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    p.add_argument("--failure-rate", type=float, default=None, help="share of runs that fail")
    p.add_argument(
        "--faults",
        type=float,
        default=None,
        help="share of runs with an injected fault (laser, runaway, pusher, blocker, slip; "
        "default 0)",
    )
    p.add_argument(
        "--commands",
        action="store_true",
        help="also log the velocity commands cmd_v, cmd_omega (the navigation hazard reads them)",
    )
    p.add_argument(
        "--ring",
        type=int,
        default=None,
        metavar="N",
        help="also log an all-round range ring of N sectors, ring_0..ring_{N-1} (the "
        "navigation-ring hazard spec reads it; 12 is a good choice)",
    )
    p.add_argument(
        "--ground-speed",
        action="store_true",
        help="also log ground_speed, the base's speed over the floor from an optical-flow "
        "sensor (the navigation-ground hazard spec compares it with the odometry)",
    )
    p.add_argument(
        "--ground-velocity",
        action="store_true",
        help="also log ground_forward and ground_left, the base's velocity over the floor in "
        "its own frame from a two-axis optical-flow sensor (the navigation-slide hazard spec "
        "compares it with the odometry over the range ring)",
    )
    p.add_argument(
        "--no-return",
        action="store_true",
        help="also log laser_no_return, the share of the laser's beams that returned nothing "
        "(its health; the navigation hazard specs read it when the logs have it)",
    )
    p.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--out", type=Path, required=True, help="output .parquet or .csv")
    p.set_defaults(run=_cmd_simulate)


def _add_learn_parser(subparsers: Any, parents: Sequence[argparse.ArgumentParser]) -> None:
    """Add ``learn`` (a behaviour model from logs) to the sub-commands."""
    p = subparsers.add_parser(
        "learn",
        parents=parents,
        help="learn a behaviour model from logs",
        description="Learn a behaviour HMM from logs (CSV, Parquet or a folder of them).",
        epilog="example: introspect learn nav.parquet --out model --seed 1",
    )
    p.add_argument("logs", help="a CSV or Parquet file, or a folder of them")
    p.add_argument("--out", type=Path, required=True, help="model folder to write")
    p.add_argument("--config", type=Path, default=None, help="TOML configuration file")
    p.add_argument("--seed", type=int, default=None, help="random seed")
    p.set_defaults(run=_cmd_learn)


def _add_explain_parser(subparsers: Any, parents: Sequence[argparse.ArgumentParser]) -> None:
    """Add ``explain`` (each window's state, label and probabilities) to the sub-commands."""
    p = subparsers.add_parser(
        "explain",
        parents=parents,
        help="explain runs with a learned model (Viterbi)",
        description="Explain each window of each run: its state, label and probabilities.",
        epilog="example: introspect explain model nav.parquet --out explained.parquet",
    )
    p.add_argument("model", type=Path, help="model folder written by learn")
    p.add_argument("logs", help="logs or bags to explain")
    p.add_argument("--out", type=Path, required=True, help="window table (.parquet or .csv)")
    p.add_argument("--config", type=Path, default=None, help="TOML configuration (bag topics)")
    p.set_defaults(run=_cmd_explain)


def _add_evaluate_parser(subparsers: Any, parents: Sequence[argparse.ArgumentParser]) -> None:
    """Add ``evaluate`` (held-out scores, baselines, the grid-size sweep) to the sub-commands."""
    p = subparsers.add_parser(
        "evaluate",
        parents=parents,
        help="held-out evaluation by trajectory folds, with baselines and a grid-size sweep",
        description=(
            "Cross-validate by trajectory: every score is on runs the model did not see. "
            "Needs a 'truth' column. Writes results.csv, summary.csv and, for two or more "
            "grid sizes, sweep.png (accuracy against grid size) into the results folder."
        ),
        epilog="example: introspect evaluate nav.parquet --folds 5 --seeds 20 "
        "--sizes 15,20,25,30,35,40,45 --splitting both --out results",
    )
    p.add_argument("logs", help="logs with a truth column")
    p.add_argument("--out", type=Path, required=True, help="results folder")
    p.add_argument("--folds", type=int, default=5, help="k of the k-fold split (default 5)")
    p.add_argument("--seeds", type=int, default=1, help="number of seeds 0..N-1 (default 1)")
    p.add_argument("--sizes", type=_int_list, default=[30], help="grid sizes, e.g. 15,20,25")
    p.add_argument("--default-size", type=int, default=30, help="grid size of the baselines")
    p.add_argument("--splitting", choices=["both", "on", "off"], default="on")
    p.add_argument(
        "--no-baselines", dest="baselines", action="store_false", help="skip the baselines"
    )
    p.add_argument("--jobs", type=int, default=-1, help="worker processes (default: all cores)")
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run folds and sweeps on the Dask scheduler at ADDRESS (tcp://host:8786); "
        "default: $INTROSPECT_SCHEDULER, else local processes; 'local' forces local",
    )
    p.add_argument("--config", type=Path, default=None, help="TOML configuration file")
    p.set_defaults(run=_cmd_evaluate)


def _add_import_parser(subparsers: Any, parents: Sequence[argparse.ArgumentParser]) -> None:
    """Add ``import`` (bags onto the fixed clock) to the sub-commands."""
    p = subparsers.add_parser(
        "import",
        parents=parents,
        help="turn ROS 1/ROS 2/MCAP bags into a log table",
        description="Read bags (no ROS installation needed) onto the fixed clock.",
        epilog="example: introspect import run.bag --odom /odom --scan /scan --out run.parquet",
    )
    p.add_argument("bag", type=Path, help="a bag file, a ROS 2 bag folder, or a folder of bags")
    p.add_argument("--odom", default=None, help="odometry topic (default /odom)")
    p.add_argument("--scan", default=None, help="laser scan topic (default /scan)")
    p.add_argument("--cmd", default=None, help="velocity command topic (optional)")
    p.add_argument("--labels", type=Path, default=None, help="CSV of t_start,t_end,label")
    p.add_argument("--label-topic", default=None, help="std_msgs/String topic of labels")
    p.add_argument("--rate", type=float, default=None, help="output rate in Hz (default 5)")
    p.add_argument("--goal", default=None, help="goal X,Y in the start frame")
    p.add_argument("--gap-tolerance", type=float, default=None, help="seconds (default 0.5)")
    p.add_argument("--scan-tolerance", type=float, default=None, help="seconds")
    p.add_argument("--config", type=Path, default=None, help="TOML with a [bag] table")
    p.add_argument("--out", type=Path, required=True, help="output .parquet or .csv")
    p.set_defaults(run=_cmd_import)


def _add_demo_parser(subparsers: Any, parents: Sequence[argparse.ArgumentParser]) -> None:
    """Add ``demo`` (the built-in example end to end) to the sub-commands."""
    p = subparsers.add_parser(
        "demo",
        parents=parents,
        help="simulate the default data set and learn a model from it",
        description=(
            "The built-in example end to end: simulate, learn, explain, evaluate on held-out "
            "runs, and write an HTML report."
        ),
        epilog="example: introspect demo --out out/demo",
    )
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    p.add_argument("--runs", type=int, default=58, help="number of runs (default 58)")
    p.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    p.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--folds", type=int, default=3, help="folds of the quick evaluation")
    p.set_defaults(run=_cmd_demo)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    args = _parser().parse_args(argv)
    ui = _Ui(quiet=args.quiet, verbose=args.verbose)

    def show(message: Any, category: Any, *_: Any, **__: Any) -> None:
        if issubclass(category, IntrospectWarning) or ui.verbose:
            ui.err.print(f"warning: {message}", markup=False)

    previous = warnings.showwarning
    warnings.showwarning = show
    previous_term = _terminate_cleanly()
    try:
        code: int = args.run(args, ui)
        return code
    except IntrospectError as err:
        ui.err.print(f"error: {err}", markup=False)
        return EXIT_ERROR
    except _Terminated:
        ui.err.print("terminated", markup=False)
        return 128 + signal.SIGTERM
    except KeyboardInterrupt:
        ui.err.print("interrupted", markup=False)
        return 130
    finally:
        warnings.showwarning = previous
        if previous_term is not None:
            signal.signal(signal.SIGTERM, previous_term)


class _Terminated(Exception):
    """Raised by the SIGTERM handler, so writes in progress clean up as on Ctrl-C."""


def _raise_terminated(signum: int, frame: object) -> None:
    raise _Terminated


def _terminate_cleanly() -> Any:
    """Turn SIGTERM into :class:`_Terminated` (main thread only); returns the old handler.

    Python's default SIGTERM ends the process without unwinding, so a write in progress
    would leave its hidden temporary file behind (docs/reliability.md).
    """
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, _raise_terminated)


if __name__ == "__main__":
    sys.exit(main())
