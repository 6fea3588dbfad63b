"""``bopdist tables``: the paper's tables (CSV, Markdown, LaTeX) and figures of evaluated runs.

Wired into :mod:`bopdist_eval.cli` with :func:`add_tables_parser` and :func:`run_tables`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_tables_parser(subparsers) -> argparse.ArgumentParser:
    """The ``tables`` sub-command on an ``add_subparsers()`` object; returns its parser."""
    from bopdist_eval.report.build import ReportParams

    defaults = ReportParams()
    parser = subparsers.add_parser(
        "tables", help="tables (CSV, Markdown, LaTeX) and figures of evaluated runs",
        description="Distribution P/R with rank, best pose MSPD/MSSD/AVG, ablation, per-object and per-visibility "
                    "tables as OUT/tables/*.{csv,md,tex} (and a standalone OUT/tables/tables.tex), precision/recall "
                    "curves, ablation plots and SO(3) plots as OUT/figures/*.png. RUN: a `bopdist eval --out` folder "
                    "or a `bopdist score`/`score-distrib` JSON (those of one method merge). It writes only "
                    "under OUT/tables and OUT/figures (each with a .bopdist-outputs.json manifest of its files), "
                    "refuses an OUT whose tables/ or figures/ holds a RUN or the --sweep folder, and replaces no "
                    "file there that a tables run did not write.")
    parser.add_argument("runs", nargs="+", type=Path, metavar="RUN", help="run folder(s) or score JSON file(s)")
    parser.add_argument("--sweep", default=None, type=Path, help="a `bopdist sweep --out` folder (ablation table)")
    parser.add_argument("--reported", action="store_true",
                        help="add the published numbers (SPEC §9, T-LESS) as rows marked 'reported'")
    parser.add_argument("--out", default=Path("results"), type=Path,
                        help="output root: OUT/tables and OUT/figures (default: results)")
    parser.add_argument("--label", action="append", default=[], metavar="RUN=NAME",
                        help="display name of a run (default: config.json's method); repeatable")
    parser.add_argument("--bootstrap", type=int, default=defaults.bootstrap,
                        help=f"bootstrap resamples of the instances for the confidence intervals, 0: none "
                             f"(default: {defaults.bootstrap})")
    parser.add_argument("--level", type=float, default=defaults.level,
                        help=f"confidence level of the intervals (default: {defaults.level:g})")
    parser.add_argument("--seed", type=int, default=defaults.seed, help=f"bootstrap seed (default: {defaults.seed})")
    parser.add_argument("--so3-instances", type=int, default=defaults.so3_instances,
                        help=f"instances drawn as SO(3) plots, the most ambiguous GT sets (default: "
                             f"{defaults.so3_instances})")
    parser.add_argument("--so3-axis", default=defaults.so3_axis, choices=["x", "y", "z"],
                        help=f"model axis whose direction the SO(3) plots show (default: {defaults.so3_axis})")
    parser.add_argument("--quiet", action="store_true", help="print only the output folder")
    return parser


def run_tables(args) -> int:
    """Run ``bopdist tables``; DataFileError propagates (``bopdist`` prints it and exits 2)."""
    from bopdist_eval.report.build import ReportParams, write_report
    from bopdist_eval.report.runs import load_runs, load_sweep

    labels = {}
    for item in args.label:
        path, sep, name = item.rpartition("=")
        if not sep or not path or not name:
            print(f"bopdist: error: --label {item}: expected RUN=NAME", file=sys.stderr)
            return 2
        labels[path] = name
    if args.bootstrap < 0 or not 0 < args.level < 1 or args.so3_instances < 0:
        print("bopdist: error: --bootstrap and --so3-instances must be >= 0 and --level in (0, 1)", file=sys.stderr)
        return 2
    from bopdist_eval.io import check_output_folder, check_outputs

    check_output_folder(args.out)
    check_outputs(inputs=[*args.runs, *([args.sweep] if args.sweep is not None else [])],
                  output_folders=[args.out / "tables", args.out / "figures"], given=args.out)
    runs = load_runs(args.runs, labels)
    sweep = load_sweep(args.sweep) if args.sweep is not None else None
    params = ReportParams(bootstrap=args.bootstrap, level=args.level, seed=args.seed, reported=args.reported,
                          so3_instances=args.so3_instances, so3_axis=args.so3_axis)
    summary = write_report(runs, args.out, sweep, params)
    for note in summary.notes:
        print(f"bopdist: note: {note}", file=sys.stderr)
    if not args.quiet:
        for path in summary.written:
            if "cache" not in path.parts:
                print(f"wrote {path}")
    print(f"tables: {len(runs)} runs -> {args.out / 'tables'}, {args.out / 'figures'}")
    return 0
