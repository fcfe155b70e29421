"""The ``introspect report`` command: a model (and optionally logs and results) → one HTML page.

:func:`add_parser` adds the sub-command to the CLI's sub-parsers; the command itself is
:func:`cmd_report`. Like every command it prints only through the CLI's ui object and
lets :class:`~introspect.errors.IntrospectError` reach :func:`introspect.cli.main`,
which prints it on one line.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["add_parser", "cmd_report"]


def _ids(text: str) -> list[str]:
    ids = [v.strip() for v in text.split(",") if v.strip()]
    if not ids:
        raise argparse.ArgumentTypeError("expected run ids separated by commas, e.g. run003,run017")
    return ids


def add_parser(
    subparsers: Any, parents: Sequence[argparse.ArgumentParser]
) -> argparse.ArgumentParser:
    """Add ``report`` to ``subparsers`` (from ``add_subparsers()``); returns its parser."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "report",
        parents=list(parents),
        help="write a self-contained HTML report of a model, its runs and its evaluation",
        description=(
            "One HTML file, no network: the model (map, peaks, U-matrix, state graph, "
            "evidence per state), the runs it explains (with --logs) and the held-out "
            "evaluation (with --eval)."
        ),
        epilog="example: introspect report model --logs nav.parquet --eval results "
        "--out report.html",
    )
    p.add_argument("model", type=Path, help="model folder written by learn")
    p.add_argument("--out", type=Path, required=True, help="the HTML file to write")
    p.add_argument("--logs", default=None, help="logs or bags to summarise and explain")
    p.add_argument(
        "--eval", dest="eval_dir", type=Path, default=None, help="results folder from evaluate"
    )
    p.add_argument(
        "--runs",
        type=_ids,
        default=None,
        help="run ids to show in detail, comma-separated (default: a success, a failure, "
        "the longest run)",
    )
    p.add_argument(
        "--edge-threshold",
        type=float,
        default=0.2,
        help="draw i→j when it takes at least this share of i's exits (default 0.2)",
    )
    p.add_argument("--title", default=None, help="the page's heading")
    p.add_argument("--config", type=Path, default=None, help="TOML configuration (bag topics)")
    p.set_defaults(run=cmd_report)
    return p


def cmd_report(args: argparse.Namespace, ui: Any) -> int:
    """Build the report; ``ui`` is the CLI's console object (``info``, ``err``)."""
    from .config import load_config
    from .logs import load_logs
    from .modelfile import load_model
    from .report import load_results, write_report
    from .rosbag import is_bag, read_bag

    model = load_model(args.model)
    sources = {"model": str(args.model)}
    trajectories = None
    if args.logs is not None:
        config = load_config(args.config).with_label_set(model.label_set_)
        logs = Path(args.logs)
        if is_bag(logs):
            trajectories = read_bag(logs, label_set=config.label_set, **config.bag_options())
        else:
            trajectories = load_logs(logs, label_set=config.label_set, rate_hz=config.rate_hz)
        sources["logs"] = str(logs)
    results = None
    if args.eval_dir is not None:
        results = load_results(args.eval_dir)
        sources["evaluation"] = str(args.eval_dir)
    title = args.title if args.title else f"introspect report: {args.model.name or args.model}"
    out = write_report(
        args.out,
        model,
        trajectories=trajectories,
        results=results,
        runs=args.runs,
        edge_threshold=args.edge_threshold,
        title=title,
        sources=sources,
    )
    size = out.stat().st_size / 1e6
    ui.info(f"report written to {out} ({size:.1f} MB)")
    return 0
