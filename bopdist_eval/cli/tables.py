"""``bopdist tables``: the paper's tables (CSV, Markdown, LaTeX) and figures of evaluated runs."""

from __future__ import annotations

import sys
from pathlib import Path

from bopdist_eval.cli.common import CommandError
from bopdist_eval.io import check_output_folder, check_outputs
from bopdist_eval.report.build import ReportParams, write_report
from bopdist_eval.report.html import PAGE_NAME
from bopdist_eval.report.runs import load_runs, load_sweep


def add_parser(commands) -> None:
    defaults = ReportParams()
    parser = commands.add_parser(
        "tables", help="tables (CSV, Markdown, LaTeX), figures and an HTML report of evaluated runs",
        description="Distribution P/R with rank, best pose MSPD/MSSD/AVG, ablation, per-object and per-visibility "
                    "tables as OUT/tables/*.{csv,md,tex} (and a standalone OUT/tables/tables.tex), precision/recall "
                    "curves, ablation plots and SO(3) plots as OUT/figures/*.png, and OUT/report.html: all of it "
                    "on one self-contained page to open in a browser (the leaderboard of each protocol present: "
                    "distributions, both GT sources with the rank changes, BOP'19, BOP'24; sortable columns, best "
                    "values in bold, published rows marked 'reported'; one section per method with its tables, "
                    "curves, ablation and the SO(3) plots of its most ambiguous instances beside the image crops "
                    "`bopdist eval` kept). RUN: a `bopdist eval --out` folder or a `bopdist score`/`score-distrib` "
                    "JSON (those of one method merge). It writes only OUT/report.html and under OUT/tables and "
                    "OUT/figures (each folder with a .bopdist-outputs.json manifest of its files), refuses an OUT "
                    "whose tables/ or figures/ holds a RUN or the --sweep folder, and replaces no file there that "
                    "a tables run did not write.")
    parser.add_argument("runs", nargs="+", type=Path, metavar="RUN", help="run folder(s) or score JSON file(s)")
    parser.add_argument("--sweep", default=None, type=Path,
                        help="a `bopdist sweep --out` folder (ablation table) (default: none)")
    parser.add_argument("--reported", action="store_true",
                        help="add the published numbers (SPEC §9, T-LESS) as rows marked 'reported'")
    parser.add_argument("--out", default=Path("results"), type=Path,
                        help="output root: OUT/tables, OUT/figures and OUT/report.html (default: %(default)s)")
    parser.add_argument("--label", action="append", default=[], metavar="RUN=NAME",
                        help="display name of a run; repeatable (default: config.json's method)")
    parser.add_argument("--bootstrap", type=int, default=defaults.bootstrap,
                        help="bootstrap resamples of the instances for the confidence intervals, 0: none "
                             "(default: %(default)s)")
    parser.add_argument("--level", type=float, default=defaults.level,
                        help="confidence level of the intervals (default: %(default)g)")
    parser.add_argument("--seed", type=int, default=defaults.seed, help="bootstrap seed (default: %(default)s)")
    parser.add_argument("--so3-instances", type=int, default=defaults.so3_instances,
                        help="instances drawn as SO(3) plots, the most ambiguous GT sets (default: %(default)s)")
    parser.add_argument("--so3-axis", default=defaults.so3_axis, choices=["x", "y", "z"],
                        help="model axis whose direction the SO(3) plots show (default: %(default)s)")
    parser.add_argument("--quiet", action="store_true", help="print only the output folder")
    parser.set_defaults(run=run)


def run(args) -> int:
    labels = {}
    for item in args.label:
        path, sep, name = item.rpartition("=")
        if not sep or not path or not name:
            raise CommandError(f"--label {item}: expected RUN=NAME")
        labels[path] = name
    if args.bootstrap < 0 or not 0 < args.level < 1 or args.so3_instances < 0:
        raise CommandError("--bootstrap and --so3-instances must be >= 0 and --level in (0, 1)")
    check_output_folder(args.out)
    check_outputs(outputs=[args.out / PAGE_NAME],
                  inputs=[*args.runs, *([args.sweep] if args.sweep is not None else [])],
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
    print(f"tables: {len(runs)} runs -> {args.out / 'tables'}, {args.out / 'figures'}, {args.out / PAGE_NAME}")
    return 0
