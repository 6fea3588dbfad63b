"""``bopdist score`` (BOP'19 single-pose scores, or BOP'24 6D-detection mAP with ``--protocol bop24``)
and ``bopdist score-distrib`` (distribution precision/recall): each results file against the dataset
its name METHOD_DATASET-SPLIT.csv names, under the GT that ``--gt`` picks, or both GTs side by side
(``--compare``)."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import pandas as pd

from bopdist_eval.cli.common import (WIDTH, CommandError, add_gt_argument, add_location_arguments, add_strict_arguments,
                                     open_dataset, print_lines, table_lines, warn)
from bopdist_eval.evaluate.bop19 import Bop19Params
from bopdist_eval.evaluate.runner import (ResultName, compare_gt_sources, leaderboard, scan_results_paths,
                                          write_outputs)
from bopdist_eval.gt import DistribGT, GlobalSymmetryGT, default_gt_source, models_info_with_found_symmetries
from bopdist_eval.metrics.vsd import vsd_delta

#: The old spellings, still accepted with a warning line: --protocol bopdistrib, --gt bopdistrib.
_LEGACY_COMPARE = "bopdistrib"
#: The protocols of ``bopdist score --protocol`` (the first is the default).
PROTOCOLS = ("bop19", "bop24")
#: The printed leaderboard's short names of the BOP'24 columns.
_BOP24_SHORT = {"bop24_mAP_mssd": "MSSD", "bop24_mAP_mspd": "MSPD", "bop24_mAP_mssd_mm": "MSSD_mm",
                "bop24_average_time_per_image": "time_s", "skipped_rows": "skipped"}
#: The targets file each protocol reads when --targets is not given.
DEFAULT_TARGETS = {"bop19": "test_targets_bop19.json", "bop24": "test_targets_bop24.json",
                   "distribution": "test_targets_bop19.json"}

#: --out suffixes that name a file, not a folder (score writes OUT.json + OUT.csv, or a folder).
_FILE_SUFFIXES = {".csv", ".tsv", ".txt", ".md", ".html", ".yaml", ".yml", ".toml", ".xlsx", ".xls", ".pdf",
                  ".png", ".jpg", ".npy", ".npz", ".pkl", ".parquet", ".ply", ".zip", ".gz"}
_OUT_HINT = "give OUT.json for one file, or a folder"


def add_parser(commands) -> None:
    score = commands.add_parser("score", help="BOP'19 single-pose scores (MSSD/MSPD recall, AR) or BOP'24 "
                                              "6D-detection mAP (--protocol bop24)",
                                description="Score BOP19 results files under the BOP'19 protocol (recall per "
                                            "threshold, AR) or, with --protocol bop24, the BOP'24 6D-detection "
                                            "protocol (AP per object and threshold, bop24_mAP), as the reference "
                                            "BOP toolkit's eval_bop19_pose.py / eval_bop24_pose.py score them.")
    _results_arguments(score)
    score.add_argument("--protocol", default=None, choices=[*PROTOCOLS, _LEGACY_COMPARE],
                       metavar="{" + ",".join(PROTOCOLS) + "}",
                       help="bop19: single-pose recalls and AR per MSSD/MSPD threshold (targets: "
                            "test_targets_bop19.json); bop24: 6D detection, every estimate of a target image "
                            "(at most 100 per image) matched to the GT instances of its object, instances less than "
                            "10%% visible ignored, AP per object with COCO's 101-point interpolation, mAP for MSSD, "
                            "MSSD in mm and MSPD, bop24_mAP (targets: test_targets_bop24.json); with --out, a PNG of "
                            "the per-object precision/recall curves beside each JSON. Given explicitly, the "
                            "protocol's GT is bop unless --gt says otherwise (bop24: bop only) (default: bop19, "
                            "under --gt's GT)")
    score.add_argument("--per-object", action="store_true",
                       help="also print the per-object recalls (bop24: the per-object APs)")
    score.add_argument("--vsd", choices=["auto", "off"], default="auto",
                       help="bop19: auto computes VSD on the target images that have test depth images (it renders "
                            "the models: EGL) and AR = mean(AR_VSD, AR_MSSD, AR_MSPD); off scores MSSD and MSPD only, "
                            "AR = their mean, as `bopdist eval` and the Python API's default (default: %(default)s)")
    score.set_defaults(run=run, protocol_name="bop19")

    distrib = commands.add_parser("score-distrib", help="distribution precision/recall (MPD/MSD)",
                                  description="Score distribution results files (SPEC §6).")
    _results_arguments(distrib)
    distrib.add_argument("--weighted", action="store_true",
                         help="weight precision by the weight column (default: every hypothesis weighs 1)")
    distrib.add_argument("--per-object", action="store_true", help="also print the per-object means")
    distrib.set_defaults(run=run, protocol_name="distribution")


def _results_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("results", nargs="+",
                        help="results CSV file(s) or folder(s) of them (a folder's hidden files and the files a "
                             "bopdist score run wrote there, listed in its .bopdist-outputs.json, are skipped with "
                             "a warning); each file is scored against the dataset its name METHOD_DATASET-SPLIT.csv "
                             "names")
    parser.add_argument("--dataset", default=None,
                        help="dataset name (default: from the file name METHOD_DATASET-SPLIT.csv, else tless)")
    parser.add_argument("--split", default=None, help="split (default: from the file name, else test)")
    add_location_arguments(parser)
    parser.add_argument("--targets", default=None,
                        help="targets file, relative to the dataset folder or absolute (default: "
                             "test_targets_bop19.json; with --protocol bop24: test_targets_bop24.json)")
    add_strict_arguments(parser)
    add_gt_argument(parser, legacy=(_LEGACY_COMPARE,))
    parser.add_argument("--compare", action="store_true",
                        help="score under both GTs, bop and bop-distrib, and print them side by side (ranks and the "
                             "rank change); the written scores are bop-distrib's, each with its bop score as "
                             "\"bop_gt\" (needs the annotated split; --gt auto or bop-distrib)")
    parser.add_argument("--distrib-root", default=None, type=Path,
                        help="folder of the scene folders holding scene_gt_distrib.json (default: the split folder)")
    parser.add_argument("--candidates", default=None, type=Path,
                        help="candidates folder of the bop-distrib GT (default: the one recorded in the distribution "
                             "files)")
    parser.add_argument("--found-symmetries", default=None, type=Path, metavar="CANDIDATES_DIR",
                        help="the bop GT from the global symmetries found by `bopdist symmetries` (for models_info "
                             "without symmetry annotations) instead of models_info's (default: models_info's)")
    parser.add_argument("--out", default=None, type=Path,
                        help="OUT.json for one file (its per-object table goes to OUT.csv beside it, and with "
                             "--protocol bop24 its precision/recall curves to OUT.png); a folder for "
                             "several (<name>.json and <name>.csv (and .png) each, leaderboard.csv written last, then "
                             "report.html: the leaderboard as one self-contained HTML page (sortable columns, the "
                             "recall or precision/recall curves, per-object tables per file; open it in a browser), "
                             "and .bopdist-outputs.json listing them, 'complete': false while a run is writing). Never "
                             "written over: a results file being scored, or an existing file that a score command "
                             "did not write; such an --out is refused (exit 2) before anything is scored, and "
                             "so is a file name that is not .json (e.g. res.csv) (default: nothing written)")
    parser.add_argument("--quiet", action="store_true",
                        help="no progress bar; with several results files, no per-file tables either")


def _legacy_options(args) -> None:
    """--protocol and the old spellings as the new ones (a warning line each old one); fills in the
    protocol's default --targets."""
    if args.gt == _LEGACY_COMPARE:
        warn("--gt bopdistrib is deprecated: use --compare (bop and bop-distrib side by side)")
        args.gt, args.compare = "auto", True
    protocol = getattr(args, "protocol", None)
    if protocol in PROTOCOLS:
        # An explicit protocol is a BOP protocol: its GT is bop unless --gt says otherwise (as
        # `--protocol bop19` always meant).
        args.protocol_name = protocol
        if args.gt == "auto":
            args.gt = "bop"
    elif protocol == _LEGACY_COMPARE:
        warn("--protocol bopdistrib is deprecated: use --compare (bop and bop-distrib side by side)")
        args.compare = True
    if args.protocol_name == "bop24":
        if args.compare:
            raise CommandError("--compare compares GTs under the BOP'19 protocol; --protocol bop24 scores under the "
                               "bop GT only")
        if args.gt != "bop":
            raise CommandError(f"--protocol bop24 scores under the bop GT (global symmetries) only, not --gt {args.gt}")
    if args.compare and args.gt == "bop":
        raise CommandError("--compare reports bop and bop-distrib side by side: give --gt auto or bop-distrib, not bop")
    if args.targets is None:
        args.targets = DEFAULT_TARGETS[args.protocol_name]


def _print_heading(name: str, about: str) -> None:
    """``NAME  (ABOUT)`` after a blank line; NAME and ABOUT on lines of their own when too wide."""
    line = f"{name}  ({about})"
    print(f"\n{line}" if len(line) <= WIDTH else f"\n{name}\n  ({about})")


def _print_bop19(score, per_object: bool) -> None:
    targets = score.metrics["mssd"].targets_count if "mssd" in score.metrics else ""
    _print_heading(score.name, f"GT: {score.gt}, {targets} targets, skipped rows: {score.skipped_rows}")
    print_lines(table_lines(score.summary(), float_format=lambda v: f"{v:.4f}"))
    if score.params.vsd != "off":
        vsd = score.metrics.get("vsd")
        if vsd is not None:
            print(f"VSD: delta {vsd.delta:g} mm, tau {vsd.taus[0]:g}..{vsd.taus[-1]:g} x diameter (recall per "
                  f"theta: mean over tau),\n     {vsd.targets_count} targets in the {vsd.images_with_depth} of "
                  f"{vsd.images} images with depth")
        print(score.ar_definition())
    if per_object:
        for name, metric in score.metrics.items():
            print(f"\nper object, {name.upper()}:")
            print_lines(table_lines(metric.per_object, float_format=lambda v: f"{v:.3f}"))


def _print_bop24(score, per_object: bool) -> None:
    counts = score.estimates
    _print_heading(score.name, f"BOP'24, GT: {score.gt}, {sum(score.metrics['mssd'].targets)} targets, "
                               f"{counts.get('evaluated', 0)} estimates evaluated, skipped rows: {score.skipped_rows}")
    print_lines(table_lines(score.summary(), float_format=lambda v: f"{v:.4f}"))
    print(f"bop24_mAP {score.mAP:.4f}  (mean of the MSSD and MSPD mAPs); average time per image "
          f"{score.average_time_per_image:.3f} s")
    if per_object:
        print("\nper object, AP (mean over the thresholds):")
        print_lines(table_lines(score.per_object(), float_format=lambda v: f"{v:.3f}"))


def _print_distribution(score, per_object: bool) -> None:
    _print_heading(score.name, f"GT: {score.gt}, {len(score.instances)} instances, ignored hypotheses: "
                               f"{score.ignored_hypotheses}, skipped rows: {score.skipped_rows}")
    table = pd.DataFrame([{"distance": m.upper(), "P": score.P(m), "R": score.R(m)} for m in ("mpd", "msd")])
    print_lines(table_lines(table, float_format=lambda v: f"{v:.4f}"))
    if per_object:
        print_lines(table_lines(score.per_object(), float_format=lambda v: f"{v:.3f}"))


def _results_groups(args, paths: list[Path]) -> dict[tuple[str, str], list[Path]]:
    """The results files by the (dataset, split) that scores them: --dataset / --split, else the file's
    name METHOD_DATASET-SPLIT; a file whose name has none takes the others' when they agree, else tless/test."""
    names = [(path, ResultName.parse(path)) for path in paths]
    named = {(name.dataset, name.split) for _, name in names if name.dataset}
    fallback = next(iter(named)) if len(named) == 1 else ("tless", "test")
    groups: dict[tuple[str, str], list[Path]] = {}
    for path, name in names:
        dataset = args.dataset or name.dataset or fallback[0]
        split = args.split or (name.split if name.dataset else fallback[1])
        groups.setdefault((dataset, split), []).append(path)
    return groups


def _check_score_outputs(args, paths: list[Path]) -> None:
    """Refuse an --out that would replace a results file it scores, or any file it did not write
    (before anything is scored): see the --out help. A folder whose manifest says its last run did
    not finish gets a warning line (its outputs are replaced)."""
    from bopdist_eval.evaluate.runner import eval_run_config, is_json_out, output_paths, replaceable_output
    from bopdist_eval.io import (MANIFEST_NAME, check_output_file, check_output_folder, check_outputs,
                                 incomplete_run_note)

    out = args.out
    if out is None:
        return
    if len(paths) > 1 and is_json_out(out):
        raise CommandError(f"--out {out}: several results files need a folder, not a .json file")
    planned = output_paths([path.stem for path in paths], out, figures=args.protocol_name == "bop24", page=True)
    for output in planned:
        if output.name == MANIFEST_NAME:  # the folder's manifest: written over by the run itself
            if len(paths) == 1 and is_json_out(out):
                raise CommandError(f"--out {out}: {MANIFEST_NAME} is the name of the manifest bopdist keeps in its "
                                   "output folders; give another name")
            source = next(path for path in paths if path.stem == Path(MANIFEST_NAME).stem)
            raise CommandError(f"{source}: its name gives the output {output}, the name of the manifest bopdist keeps "
                               "in its output folders; rename the results file")
    run_config = eval_run_config(planned[0].parent)
    existing = [path for path in planned if path.exists()]
    if run_config is not None and existing:
        raise CommandError(f"--out {out}: would replace {existing[0]}, an output of the bopdist eval run of "
                           f"{run_config} (not replaced); give another --out")
    check_outputs(planned, inputs=paths, given=out)
    if len(paths) == 1 and is_json_out(out):
        check_output_file(out, replaceable=replaceable_output)
        for beside in planned[1:]:
            check_output_file(beside, replaceable=replaceable_output, given=out)
    else:
        if out.exists() and not out.is_dir():
            raise CommandError(f"--out {out}: an existing file, not a folder ({_OUT_HINT})")
        if out.suffix.lower() in _FILE_SUFFIXES and not out.is_dir():
            raise CommandError(f"--out {out}: a {out.suffix} file name, not a folder: score writes JSON and CSV files; "
                               f"{_OUT_HINT}")
        check_output_folder(out)
        for path in planned:
            check_output_file(path, replaceable=replaceable_output, given=out)
    folder = planned[0].parent
    note = incomplete_run_note(folder)
    if note:
        warn(f"--out {out}: {note.removeprefix(f'{folder}: ')}; its files are replaced")


def _gt_sources(args, dataset) -> dict:
    """label -> GT source: the one --gt picks ("auto": the harness's rule), or bop then bop-distrib
    with --compare (the last one is the run's GT)."""
    if args.protocol_name == "bop24":  # checked by _legacy_options: the bop GT only
        labels = ["bop"]
    elif args.compare:
        labels = ["bop", "bop-distrib"]
    elif args.gt == "auto":
        labels = [default_gt_source(dataset, args.distrib_root).name]
    else:
        labels = [args.gt]
    sources = {}
    if "bop" in labels:
        if args.found_symmetries is None:
            sources["bop"] = GlobalSymmetryGT(dataset)
        else:
            if not args.found_symmetries.is_dir():
                raise CommandError(f"--found-symmetries {args.found_symmetries}: folder not found")
            found = models_info_with_found_symmetries(dataset.models_info, args.found_symmetries)
            sources["bop"] = GlobalSymmetryGT(dataset, models_info=found)
    elif args.found_symmetries is not None:
        raise CommandError(f"--found-symmetries sets the bop GT, and this run scores {dataset.name}/{dataset.split} "
                           f"against bop-distrib only (--gt {args.gt}); add --gt bop or --compare")
    if "bop-distrib" in labels:
        sources["bop-distrib"] = DistribGT(dataset, args.distrib_root, args.candidates)
        sources["bop-distrib"].check_scenes()  # every target scene's file, before anything is scored
    return sources


def _one_dataset_options(args) -> list[str]:
    """The given options that name one dataset's files (so cannot serve results files of several)."""
    options = {"--compare": args.compare, "--found-symmetries": args.found_symmetries,
               "--distrib-root": args.distrib_root, "--candidates": args.candidates,
               "an absolute --targets": Path(args.targets).is_absolute()}
    return [option for option, given in options.items() if given]


def run(args) -> int:
    """``score`` and ``score-distrib``: each results file against its own dataset (see _results_groups)."""
    from bopdist_eval.evaluate.distribution import DistributionParams

    _legacy_options(args)
    paths, notes = scan_results_paths(args.results)
    for note in notes:
        warn(note)
    protocol = args.protocol_name
    groups = _results_groups(args, paths)
    one_dataset = _one_dataset_options(args)
    if len(groups) > 1 and one_dataset:
        (first, *_), (second, *_) = list(groups.values())[:2]
        described = ", ".join(f"{dataset}/{split}" for dataset, split in groups)
        raise CommandError(f"{first}, {second}: results files of several datasets ({described}); "
                           f"{', '.join(one_dataset)} belong to one: score each dataset on its own")
    _check_score_outputs(args, paths)
    # Every group's dataset (and GT) first: a missing second dataset fails before anything is scored.
    opened = []
    for (dataset_name, split), group in groups.items():
        dataset = open_dataset(args.bop_path, dataset_name, split, model_type=args.model_type,
                               targets_filename=args.targets)
        opened.append((dataset_name, split, group, dataset, _gt_sources(args, dataset)))
    scores_by_gt: dict[str, list] = {}
    scores, comparison, boards = [], None, []
    for dataset_name, split, group, dataset, gt_sources in opened:
        group_scores, comparison = compare_gt_sources(
            group, dataset, gt_sources, protocol, args.strict, progress=not args.quiet,
            bop19_params=Bop19Params(vsd=getattr(args, "vsd", "off"), vsd_delta=vsd_delta(dataset_name)),
            distribution_params=DistributionParams(weighted=getattr(args, "weighted", False)))
        for label, found in group_scores.items():
            scores_by_gt.setdefault(label, []).extend(found)
        scores += group_scores[list(gt_sources)[-1]]  # the run's GT (with --compare: bop-distrib)
        board = leaderboard(group_scores[list(gt_sources)[-1]])
        if len(groups) > 1 and not board.empty:
            board.insert(1, "dataset", f"{dataset_name}/{split}")
        boards.append(board)
    board = boards[0] if len(boards) == 1 else pd.concat(boards, ignore_index=True)
    if args.compare:  # each bop-distrib score carries its bop score (one dataset: the order of the files)
        scores = [dataclasses.replace(score, extra={**score.extra, "bop_gt": bop_score.to_dict()})
                  for score, bop_score in zip(scores, scores_by_gt["bop"])]
    for score in scores if not (args.quiet and len(scores) > 1) else ():  # --quiet: the leaderboard only
        if protocol == "bop24":
            _print_bop24(score, args.per_object)
        elif protocol == "bop19":
            _print_bop19(score, args.per_object)
        else:
            _print_distribution(score, args.per_object)
    if args.compare:
        print("\nBOP GT (global symmetries) vs BOP-Distrib GT (image-wise distributions):")
        print_lines(table_lines(comparison, float_format=lambda v: f"{v:.4f}"))
    for score in scores:
        for issue in score.issues:
            warn(issue)
    if len(scores) > 1 and not args.compare:
        print("\nleaderboard" + (" (ranked within each dataset):" if len(groups) > 1 else ":"))
        shown = board
        if protocol == "bop24":  # short headers; the bop25_* aliases (= the MSSD columns) are written only
            shown = board.drop(columns=[c for c in board.columns if c.startswith("bop25_")]).rename(
                columns=_BOP24_SHORT)
            print("(MSSD, MSPD, MSSD_mm: bop24_mAP_<error>; time_s: bop24_average_time_per_image)")
        print_lines(table_lines(shown, float_format=lambda v: f"{v:.4f}", keys=3 if len(groups) > 1 else 2))
    if args.out is not None:
        figure = _detection_figure if protocol == "bop24" else None
        datasets = ", ".join(f"{dataset}/{split}" for dataset, split in groups)
        page = _page_writer(f"{_PROTOCOL_TITLES[protocol]}: {datasets}", args.command)
        for path in write_outputs(scores, comparison if args.compare else board, args.out, command=args.command,
                                  figure=figure, page=page):
            print(f"wrote {path}")
    return 0


#: The heading of each protocol's page.
_PROTOCOL_TITLES = {"bop19": "BOP'19 leaderboard", "bop24": "BOP'24 6D-detection leaderboard",
                    "distribution": "Distribution leaderboard"}


def _page_writer(title: str, command: str):
    """The ``page`` of write_outputs: the leaderboard's HTML page (report layer), written atomically."""
    def page(board, entries, path: Path) -> Path:
        from bopdist_eval.io import atomic_write_text
        from bopdist_eval.report.html import score_page

        return atomic_write_text(path, score_page(board, entries, title, command))

    return page


def _detection_figure(score, path: Path) -> Path:
    """The per-object precision/recall curves of a BOP'24 score, as a PNG at ``path``."""
    from bopdist_eval.report.figures import detection_pr_figure

    return detection_pr_figure(score.to_dict(), path, title=score.name)
