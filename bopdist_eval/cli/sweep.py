"""``bopdist sweep``: a method over a parameter grid, one ``bopdist eval`` run per configuration
(evaluate.sweep: ``parse_grid`` turns the --grid values into the configurations, ``run_sweep`` runs
them)."""

from __future__ import annotations

import os
from pathlib import Path

from bopdist_eval.cli.common import (WIDTH, CommandError, add_dataset_arguments, add_gt_argument,
                                     add_harness_root_arguments, add_method_parameter_arguments, add_quiet_argument,
                                     check_run_outputs, harness_roots, method_help, open_dataset, parameters_of)
from bopdist_eval.evaluate.harness import EvalParams
from bopdist_eval.evaluate.sweep import EXECUTORS, check_sweep_outputs, parse_grid, run_sweep

#: The metrics printed per configuration (sweep.csv has them all).
_PRINTED = ("P_MPD", "R_MPD", "P_MSD", "R_MSD", "seconds_per_crop")


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "sweep", help="run a method over a parameter grid (one `bopdist eval` per configuration)",
        description="Grids over the parameters a method declares (`bopdist methods NAME` shows its sweep grid): "
                    "'paper' (one parameter at a time around the defaults; for corr2distrib the paper's ablation "
                    "over k, tau_corr, tau_dens, tau_score, 15 configurations), 'full' (their product, 400 for "
                    "corr2distrib), or explicit values KEY=V1,V2,... (several keys: their product). Each "
                    "configuration is kept in OUT/<name>/; OUT/sweep.csv and sweep.json collect the metrics. "
                    "Resumable; the first configuration (the defaults) runs first and fills the method's cache. "
                    "An --out where these would write over the --config file or a file a --param names, or over "
                    "files no sweep or eval run wrote, is refused.")
    parser.add_argument("--method", required=True, help=method_help())
    add_dataset_arguments(parser)
    parser.add_argument("--grid", nargs="+", action="extend", default=None, metavar="GRID",
                        help="paper, full, or KEY=V1,V2,... (values read as JSON, else as text, e.g. "
                             "top=1,5,10,all); repeatable (default: paper)")
    parser.add_argument("--workers", type=int, default=None,
                        help="configurations run in parallel (default: one per core)")
    parser.add_argument("--executor", default="process", choices=EXECUTORS,
                        help="process pool, serial, or Ray tasks (--ray-address joins a cluster) (default: "
                             "%(default)s)")
    parser.add_argument("--ray-address", default=None,
                        help="Ray cluster address (default: a local Ray instance)")
    add_method_parameter_arguments(parser, fixed=True)
    add_gt_argument(parser)
    add_harness_root_arguments(parser)
    parser.add_argument("--out", default=None, type=Path,
                        help="output folder (default: results/sweep_<method>_<dataset>-<split>_<grid>)")
    add_quiet_argument(parser)
    parser.set_defaults(run=run)


def run(args) -> int:
    if args.workers is not None and args.workers < 1:
        raise CommandError(f"--workers must be >= 1, got {args.workers}")
    dataset = open_dataset(args.bop_path, args.dataset, args.split, model_type=args.model_type)
    parameters = parameters_of(args)
    grid = parse_grid(args.method, args.grid or ["paper"])
    out = args.out or Path("results") / f"sweep_{args.method}_{args.dataset}-{args.split}_{grid.label}"
    check_run_outputs(out, args, parameters, ["sweep.json", "sweep.csv"], grid.names())
    check_sweep_outputs(out, grid.names())
    harness = EvalParams(gt=args.gt, **harness_roots(args))
    rows = run_sweep(args.method, parameters, dataset, out, grid, workers=args.workers or os.cpu_count() or 1,
                     executor=args.executor, ray_address=args.ray_address, harness=harness, progress=not args.quiet)
    print(f"sweep: {len(rows)} configurations of {args.method} on {args.dataset}/{args.split} in {out}")
    numbers = " ".join(f"{'s/crop' if key == 'seconds_per_crop' else key:>7}" for key in _PRINTED)
    width = min(max([len("configuration"), *(len(row["name"]) for row in rows)]), WIDTH - len(numbers) - 1)
    print(f"{'configuration':<{width}} {numbers}")
    for row in rows:
        name = row["name"] if len(row["name"]) <= width else row["name"][:width - 3] + "..."
        values = " ".join(f"{row[key]:7.3f}" if key == "seconds_per_crop" else f"{row[key]:7.4f}" for key in _PRINTED)
        print(f"{name:<{width}} {values}")
    print(f"wrote {out}/sweep.csv, sweep.json")
    return 0
