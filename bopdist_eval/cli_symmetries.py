"""``bopdist symmetries``: candidate symmetries (global and partial) of a dataset's objects.

Writes ``<dataset>/distrib_candidates/obj_XXXXXX.json`` (or ``--out DIR``) and a report
``symmetries_report.md`` beside them (SPEC §5, "Candidates C_o"; see
:mod:`bopdist_eval.geometry.partial_symmetry`). Objects whose file exists are skipped unless
``--overwrite``, so an interrupted run resumes; a file made with other search parameters, or one
that cannot be read, is computed again with a ``bopdist: warning:`` line.

Wired into :mod:`bopdist_eval.cli` (``add_symmetries_parser``, ``run_symmetries``). Errors a
user can fix raise :class:`DataFileError` (one line; ``bopdist`` prints it, exit 2).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from bopdist_eval.geometry.partial_symmetry import SymmetrySearchParams, write_dataset_candidates
from bopdist_eval.cli_common import add_dataset_arguments, open_dataset
from bopdist_eval.io import DataFileError, check_output_folder


def add_symmetries_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``symmetries`` subcommand to an argparse subparsers object; returns its parser."""
    parser = subparsers.add_parser(
        "symmetries", help="candidate symmetries (global + partial) of each object, for GT distributions",
        description="Search every object model for rigid transforms that map most of its surface onto "
                    "itself (global and partial symmetries) and write the candidate set C_o per object "
                    "(models_info's symmetries always included). Existing files made with the same search "
                    "parameters are skipped unless --overwrite (others, and unreadable ones, are computed "
                    "again, with a warning). It writes only obj_XXXXXX.json and symmetries_report.md, never a model "
                    "(.ply) or models_info.json.")
    add_dataset_arguments(parser, split=False)
    parser.add_argument("--objects", nargs="+", type=int, default=None, metavar="OBJ_ID",
                        help="object ids (default: all in models_info)")
    parser.add_argument("--out", default=None, type=Path,
                        help="output folder (default: <dataset>/distrib_candidates)")
    parser.add_argument("--overwrite", action="store_true", help="recompute objects whose file exists (with the same search parameters)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar and no report table")
    search = parser.add_argument_group("search parameters (defaults: SymmetrySearchParams)")
    search.add_argument("--eps-d", type=float, default=None,
                        help="distance tolerance eps_d, fraction of the diameter (default 0.01)")
    search.add_argument("--eps-n", type=float, default=None, help="normal tolerance eps_n in degrees (default 30)")
    search.add_argument("--min-coverage", type=float, default=None,
                        help="surface fraction of a partial symmetry (default 0.85)")
    search.add_argument("--global-coverage", type=float, default=None,
                        help="surface fraction of a global symmetry (default 0.995)")
    search.add_argument("--max-order", type=int, default=None, help="highest discrete order tried (default 12)")
    search.add_argument("--sample-points", type=int, default=None,
                        help="surface samples whose coverage is measured (default 20000)")
    search.add_argument("--seed", type=int, default=None, help="sampling seed (default 0)")
    parser.set_defaults(handler=run_symmetries)
    return parser


def search_params(args: argparse.Namespace):
    """SymmetrySearchParams from the command line (unset flags keep the defaults)."""
    changes = {name: getattr(args, name, None)
               for name in ("eps_d", "eps_n", "min_coverage", "global_coverage", "max_order", "sample_points", "seed")}
    changes = {name: value for name, value in changes.items() if value is not None}
    try:
        return dataclasses.replace(SymmetrySearchParams(), **changes)
    except ValueError as error:
        raise DataFileError(f"invalid search parameters: {error}") from None


def run_symmetries(args: argparse.Namespace) -> int:
    """Handler of ``bopdist symmetries``: writes the files, prints a summary (and the report)."""
    params = search_params(args)
    dataset = open_dataset(args.bop_path, args.dataset, model_type=args.model_type)
    check_output_folder(args.out if args.out is not None else Path(dataset.path) / "distrib_candidates",
                        "--out" if args.out is not None else None)
    try:
        run = write_dataset_candidates(dataset, args.out, args.objects, params, overwrite=args.overwrite,
                                       progress=not args.quiet)
    except OSError as error:  # e.g. --out (or the dataset folder) is read-only
        where = error.filename or args.out or dataset.path
        raise DataFileError(f"{where}: cannot write ({error.strerror or error})") from None
    if not args.quiet:
        print(run.report_path.read_text(encoding="utf-8"))
    seconds = sum(run.seconds.values())
    print(f"symmetries: {len(run.written)} objects written to {run.out_dir} in {seconds:.1f} s, "
          f"{len(run.skipped)} existing skipped (--overwrite recomputes them); report: {run.report_path}")
    return 0
