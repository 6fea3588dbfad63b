"""The ``bopdist`` command: a thin layer over the Python API.

Errors a user can fix (missing files, malformed rows, bad arguments) print one line and exit 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

from bopdist_eval._version import __version__
from bopdist_eval.data.datasets import BopDataset
from bopdist_eval.data.results import ResultsFileError
from bopdist_eval.evaluate.bop19 import Bop19Score
from bopdist_eval.evaluate.gt import GlobalSymmetryGT
from bopdist_eval.evaluate.harness import CACHE_FOLDER, EVAL_OUTPUTS, check_run_folder
from bopdist_eval.evaluate.runner import (ResultName, compare_gt_sources, leaderboard, scan_results_paths,
                                        write_outputs)
from bopdist_eval.cli_common import add_dataset_arguments, open_dataset
from bopdist_eval.io import DataFileError


class CommandError(Exception):
    """An error reported to the user as one line."""


def _dataset_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("results", nargs="+",
                        help="results CSV file(s) or folder(s) of them (a folder's hidden files and the files a "
                             "bopdist score run wrote there, listed in its .bopdist-outputs.json, are skipped with "
                             "a warning); each file is scored against the dataset its name METHOD_DATASET-SPLIT.csv "
                             "names")
    parser.add_argument("--dataset", default=None,
                        help="dataset name (default: from the file name METHOD_DATASET-SPLIT.csv, else tless)")
    parser.add_argument("--split", default=None, help="split (default: from the file name, else test)")
    parser.add_argument("--bop-path", default=None, help="BOP datasets root (default: $BOP_PATH)")
    parser.add_argument("--targets", default="test_targets_bop19.json",
                        help="targets file, relative to the dataset folder or absolute")
    parser.add_argument("--model-type", default=None, help="models_<type> folder (default: eval, else cad)")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--strict", dest="strict", action="store_true", default=True,
                      help="fail on the first malformed row (default)")
    mode.add_argument("--lenient", dest="strict", action="store_false",
                      help="skip malformed rows, report how many")
    parser.add_argument("--out", default=None, type=Path,
                        help="OUT.json for one file (its per-object table goes to OUT.csv beside it); a folder for "
                             "several (<name>.json and <name>.csv each, leaderboard.csv written last, and "
                             ".bopdist-outputs.json listing them, 'complete': false while a run is writing). Never "
                             "written over: a results file being scored, or an existing file that a score command "
                             "did not write; such an --out is refused (exit 2) before anything is scored, and "
                             "so is a file name that is not .json (e.g. res.csv)")
    parser.add_argument("--quiet", action="store_true",
                        help="no progress bar; with several results files, no per-file tables either")


def _distrib_gt_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--distrib-root", default=None, type=Path,
                        help="folder of the scene folders holding scene_gt_distrib.json (default: the split folder)")
    parser.add_argument("--candidates", default=None, type=Path,
                        help="candidates folder (default: the one recorded in the distribution files)")
    parser.add_argument("--found-symmetries", default=None, type=Path, metavar="CANDIDATES_DIR",
                        help="BOP GT from the global symmetries found by `bopdist symmetries` (for models_info "
                             "without symmetry annotations) instead of models_info's")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="bopdist", description="Evaluation of 6D object pose distributions.")
    parser.add_argument("--version", action="version", version=f"bopdist {__version__}")
    commands = parser.add_subparsers(dest="command", required=True)

    score = commands.add_parser("score", help="BOP'19 single-pose scores (MSSD/MSPD recall, AR)",
                                description="Score BOP19 results files under the BOP'19 protocol.")
    _dataset_arguments(score)
    score.add_argument("--protocol", default="bop19", choices=["bop19", "bopdistrib"],
                       help="bop19: GT = the global symmetries from models_info; bopdistrib: GT = the image-wise "
                            "GT distributions of `bopdist annotate` (both are then reported side by side)")
    _distrib_gt_arguments(score)
    score.add_argument("--per-object", action="store_true", help="also print the per-object recalls")

    distrib = commands.add_parser("score-distrib", help="distribution precision/recall (MPD/MSD)",
                                  description="Score distribution results files (SPEC §6).")
    _dataset_arguments(distrib)
    distrib.add_argument("--gt", default="bop", choices=["bop", "bopdistrib"],
                         help="bop: global symmetries; bopdistrib: image-wise GT distributions (both reported)")
    _distrib_gt_arguments(distrib)
    distrib.add_argument("--weighted", action="store_true", help="weight precision by the weight column")
    distrib.add_argument("--per-object", action="store_true", help="also print the per-object means")

    gt_info = commands.add_parser(
        "gt-info", help="render GT masks and scene_gt_info.json from models, GT poses and cameras",
        description="Render mask/, mask_visib/ and scene_gt_info.json as the BOP toolkit defines them "
                    "(visibility from the depth images, or from the other GT objects when there are none). "
                    "Writes to <dataset>/<split>_gtinfo/ unless --out; complete scenes are skipped. It writes "
                    "only scene_gt_info.json, mask/ and mask_visib/, and replaces none of a dataset's own files "
                    "without --overwrite.")
    add_dataset_arguments(gt_info)
    gt_info.add_argument("--out", default=None, type=Path,
                         help="folder of the scene folders (default: <dataset>/<split folder>_gtinfo)")
    gt_info.add_argument("--overwrite", action="store_true",
                         help="recompute complete scenes and allow replacing a dataset's own files")
    gt_info.add_argument("--scenes", nargs="+", type=int, default=None, help="scene ids (default: all)")
    gt_info.add_argument("--images", nargs="+", type=int, default=None, help="image ids in each scene (default: all)")
    gt_info.add_argument("--delta", type=float, default=15.0, help="visibility tolerance in mm (BOP: 15)")
    gt_info.add_argument("--occluders", default="auto", choices=["auto", "depth", "gt_objects"],
                         help="auto: depth images when present, else the other GT objects")
    gt_info.add_argument("--quiet", action="store_true", help="no progress bar")

    from bopdist_eval.cli_annotate import add_annotate_parser
    from bopdist_eval.cli_symmetries import add_symmetries_parser

    from bopdist_eval.cli_tables import add_tables_parser
    from bopdist_eval.cli_train import add_train_parser

    add_symmetries_parser(commands)
    add_annotate_parser(commands)
    add_train_parser(commands)
    add_tables_parser(commands)

    evaluate = commands.add_parser(
        "eval", help="run a registered method over a dataset's targets and score it (both protocols)",
        description="Run METHOD on one GT crop per target instance, write predictions.csv (distribution CSV), "
                    "distrib.json, single.json (best pose), config.json, timing.json and cache/ to --out; "
                    "resumable. An --out where these would write over the --config file or a file a --param "
                    "names, or where one of these already lies and no eval run's config.json does, is refused "
                    "(exit 2).")
    evaluate.add_argument("--method", required=True, help="registered method name (package methods/)")
    add_dataset_arguments(evaluate)
    evaluate.add_argument("--out", default=None, type=Path, help="output folder (default: results/<method>_<dataset>)")
    evaluate.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                          help="a method parameter (VALUE read as JSON, else as text); repeatable")
    evaluate.add_argument("--config", default=None, type=Path, help="JSON file of method parameters")
    evaluate.add_argument("--box", default="bbox_visib", choices=["bbox_visib", "bbox_obj"], help="GT crop box")
    evaluate.add_argument("--distrib-root", default=None, type=Path,
                          help="folder of the scene_gt_distrib.json scene folders (bopdist annotate --out) when "
                               "they are not in the split folder")
    evaluate.add_argument("--gt-info-root", default=None, type=Path,
                          help="folder of scene_gt_info.json scene folders giving the GT crop boxes (bopdist "
                               "gt-info --out) when the split's own has none")
    evaluate.add_argument("--quiet", action="store_true", help="no progress bar")

    sweep = commands.add_parser(
        "sweep", help="run a method over a parameter grid (one `bopdist eval` per configuration)",
        description="The Corr2Distrib paper's ablation grids over k, tau_corr, tau_dens, tau_score: 'paper' "
                    "(one parameter at a time around the defaults, 14 configurations) or 'full' (their "
                    "product, 320). Each configuration is kept in OUT/<name>/; OUT/sweep.csv and sweep.json "
                    "collect the metrics. Resumable; the defaults run first and fill the stage-1 cache. An --out "
                    "where these would write over the --config file or a file a --param names, or over files "
                    "no sweep or eval run wrote, is refused.")
    sweep.add_argument("--method", required=True, help="registered method name (package methods/)")
    add_dataset_arguments(sweep)
    sweep.add_argument("--grid", default="paper", choices=["paper", "full"], help="grid (default: paper)")
    sweep.add_argument("--workers", type=int, default=None, help="parallel configurations (default: one per core)")
    sweep.add_argument("--executor", default="process", choices=["process", "serial", "ray"],
                       help="process pool (default), serial, or Ray tasks (--ray-address joins a cluster)")
    sweep.add_argument("--ray-address", default=None, help="Ray cluster address (default: a local Ray instance)")
    sweep.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                       help="a fixed method parameter (VALUE read as JSON, else as text); repeatable")
    sweep.add_argument("--config", default=None, type=Path, help="JSON file of fixed method parameters")
    sweep.add_argument("--distrib-root", default=None, type=Path,
                       help="folder of the scene_gt_distrib.json scene folders when not in the split folder")
    sweep.add_argument("--gt-info-root", default=None, type=Path,
                       help="folder of scene_gt_info.json scene folders giving the GT crop boxes (bopdist "
                            "gt-info --out) when the split's own has none")
    sweep.add_argument("--out", default=None, type=Path,
                       help="output folder (default: results/sweep_<method>_<dataset>-<split>_<grid>)")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")

    synth = commands.add_parser(
        "synth", help="render the synthetic BOP dataset (or the same splits for any BOP model set)",
        description="Render BOP_ROOT/<name>/ in the BOP layout: test (objects on a table, T-LESS camera) "
                    "and train_pbr (random poses, distractors, backgrounds) splits. Deterministic for a "
                    "seed; rerunning completes an interrupted run.")
    synth.add_argument("--preset", default="default", help="tiny, default or large (default: default)")
    synth.add_argument("--out", required=True, type=Path,
                       help="BOP_ROOT: the dataset goes to BOP_ROOT/<name>/ (which must not hold the --models folder)")
    synth.add_argument("--models", default=None, type=Path,
                       help="a BOP model folder (obj_XXXXXX.ply + models_info.json) instead of the synthetic objects")
    synth.add_argument("--objects", type=int, nargs="+", default=None, metavar="OBJ_ID",
                       help="with --models: render only these objects")
    synth.add_argument("--name", default="synth", help="dataset name (default: synth)")
    synth.add_argument("--splits", nargs="+", default=["test", "train_pbr"], choices=["test", "train_pbr"])
    synth.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    synth.add_argument("--workers", type=int, default=None, help="processes (default: one per core)")
    synth.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def _print_bop19(score: Bop19Score, per_object: bool) -> None:
    print(f"\n{score.name}  (GT: {score.gt}, {score.metrics['mssd'].targets_count if 'mssd' in score.metrics else ''}"
          f" targets, skipped rows: {score.skipped_rows})")
    print(score.summary().to_string(index=False, float_format=lambda v: f"{v:.4f}"))
    if per_object:
        for name, metric in score.metrics.items():
            print(f"\nper object, {name.upper()}:")
            print(metric.per_object.to_string(index=False, float_format=lambda v: f"{v:.3f}"))


def _print_distribution(score, per_object: bool) -> None:
    print(f"\n{score.name}  (GT: {score.gt}, {len(score.instances)} instances, "
          f"ignored hypotheses: {score.ignored_hypotheses}, skipped rows: {score.skipped_rows})")
    table = pd.DataFrame([{"distance": m.upper(), "P": score.P(m), "R": score.R(m)} for m in ("mpd", "msd")])
    print(table.to_string(index=False, float_format=lambda v: f"{v:.4f}"))
    if per_object:
        print(score.per_object().to_string(index=False, float_format=lambda v: f"{v:.3f}"))


def _run_gt_info(args) -> int:
    from bopdist_eval.render.gt_info import GtInfoParams, write_gt_info
    from bopdist_eval.render.renderer import RendererError

    from bopdist_eval.io import check_output_folder
    from bopdist_eval.render.gt_info import default_out_root

    dataset = open_dataset(args.bop_path, args.dataset, args.split, model_type=args.model_type)
    check_output_folder(args.out if args.out is not None else default_out_root(dataset),
                        "--out" if args.out is not None else None)
    try:
        summary = write_gt_info(dataset, args.out, scene_ids=args.scenes, im_ids=args.images, overwrite=args.overwrite,
                                params=GtInfoParams(delta=args.delta, occluders=args.occluders),
                                progress=not args.quiet)
    except RendererError as error:
        raise CommandError(str(error)) from None
    print(f"gt-info: {summary.images} images, {summary.instances} instances in {len(summary.scenes_written)} scenes "
          f"written to {summary.out_root}; {len(summary.scenes_skipped)} complete scenes skipped")
    return 0


def _run_synth(args) -> int:
    from bopdist_eval.render.renderer import RendererError
    from bopdist_eval.synth.dataset import PRESETS, generate_dataset

    if args.preset not in PRESETS:
        raise CommandError(f"--preset {args.preset}: unknown preset; choose from {', '.join(PRESETS)}")
    if args.objects and args.models is None:
        raise CommandError("--objects selects models of a --models folder")
    from bopdist_eval.io import check_output_folder, check_outputs

    check_output_folder(args.out)
    if args.models is not None:  # the models are read: BOP_ROOT/<name>/ must not hold them
        check_outputs(output_folders=[args.out / args.name], inputs=[args.models], given=args.out)
    try:
        summary = generate_dataset(args.out, args.preset, name=args.name, models_dir=args.models, seed=args.seed,
                                   splits=tuple(args.splits), workers=args.workers, progress=not args.quiet,
                                   obj_ids=tuple(args.objects) if args.objects else None)
    except RendererError as error:
        raise CommandError(str(error)) from None
    for split in args.splits:
        print(f"synth: {split}: {summary.images[split]} images in {summary.scenes_written[split]} scenes rendered, "
              f"{summary.scenes_skipped[split]} complete scenes kept")
    print(f"synth: {summary.path} in {summary.seconds:.1f} s")
    return 0


def _method_parameters(args) -> dict:
    from bopdist_eval.cli_common import method_parameters

    try:
        return method_parameters(args.param, args.config)
    except ValueError as error:
        raise CommandError(str(error)) from None


def _harness_roots(args) -> dict:
    """--distrib-root and --gt-info-root as EvalParams takes them (text, or None when not given)."""
    return {name: str(getattr(args, name)) if getattr(args, name) else None for name in ("distrib_root", "gt_info_root")}


def _parameter_files(parameters: dict) -> list[Path]:
    """Files and folders a method's parameters name (e.g. bop-csv's results=FILE): inputs of the run."""
    return [Path(value) for value in parameters.values() if isinstance(value, str) and value and Path(value).exists()]


def _check_run_folder(out: Path, args, parameters: dict, files, folders) -> None:
    """Refuse an eval / sweep --out that cannot be a folder or would write over the --config file or
    a file a method parameter names (``--out X: would write over FILE (an input of this command)``)."""
    from bopdist_eval.io import check_output_folder, check_outputs

    option = "--out" if args.out is not None else None
    check_output_folder(out, option)
    inputs = ([args.config] if args.config is not None else []) + _parameter_files(parameters)
    check_outputs([out / name for name in files], inputs, [out / name for name in folders], option=option or "output",
                  given=out)


def _run_eval(args) -> int:
    from bopdist_eval.evaluate.harness import EvalParams, method_instance, run_evaluation

    dataset = open_dataset(args.bop_path, args.dataset, args.split, model_type=args.model_type)
    parameters = _method_parameters(args)
    out = args.out or Path("results") / f"{args.method}_{args.dataset}-{args.split}"
    _check_run_folder(out, args, parameters, EVAL_OUTPUTS, [CACHE_FOLDER])
    check_run_folder(out)  # no file of another's replaced (run_evaluation checks it again, for API callers)
    try:
        method = method_instance(args.method, parameters)
    except TypeError as error:
        raise CommandError(f"--method {args.method}: {error}") from None
    summary = run_evaluation(method, dataset, out, EvalParams(box=args.box, **_harness_roots(args)),
                             progress=not args.quiet)
    print(f"eval: {summary.images} images ({summary.images_cached} from the cache), {summary.hypotheses} hypotheses, "
          f"GT: {summary.gt}")
    print(f"  P_MPD {summary.distrib['mpd']['P']:.4f}  R_MPD {summary.distrib['mpd']['R']:.4f}  "
          f"P_MSD {summary.distrib['msd']['P']:.4f}  R_MSD {summary.distrib['msd']['R']:.4f}  "
          f"best pose: AR_MSPD {summary.single['mspd']['AR']:.4f}  AR_MSSD {summary.single['mssd']['AR']:.4f}")
    per_object = summary.distrib.get("per_object", {})
    if per_object:
        print(f"  {'obj':>5} {'inst':>5} {'P_MPD':>7} {'R_MPD':>7} {'P_MSD':>7} {'R_MSD':>7} {'MSPD':>7} {'MSSD':>7}"
              "   (MSPD/MSSD: best pose's mean recall)")
        mspd = summary.single["mspd"].get("obj_recalls", {})
        mssd = summary.single["mssd"].get("obj_recalls", {})
        for obj, row in sorted(per_object.items(), key=lambda item: int(item[0])):
            print(f"  {obj:>5} {row['instances']:>5} {row['P_MPD']:7.4f} {row['R_MPD']:7.4f} {row['P_MSD']:7.4f} "
                  f"{row['R_MSD']:7.4f} {mspd.get(obj, float('nan')):7.4f} {mssd.get(obj, float('nan')):7.4f}")
    timing_path = summary.out_dir / "timing.json"
    if timing_path.exists():
        from bopdist_eval.io import read_json

        timing = read_json(timing_path)
        stages = "  ".join(f"{k} {v * 1000:.0f}" for k, v in timing["stages_per_crop"].items())
        print(f"  {timing['seconds_per_crop']:.3f} s per crop over {timing['crops']} crops; ms per crop: {stages}")
    print(f"wrote {summary.out_dir}/predictions.csv, distrib.json, single.json, config.json, timing.json")
    return 0


def _run_sweep(args) -> int:
    import os

    from bopdist_eval.evaluate.harness import EvalParams
    from bopdist_eval.evaluate.sweep import run_sweep

    from bopdist_eval.evaluate.sweep import configuration_name, grid_configurations

    dataset = open_dataset(args.bop_path, args.dataset, args.split, model_type=args.model_type)
    out = args.out or Path("results") / f"sweep_{args.method}_{args.dataset}-{args.split}_{args.grid}"
    parameters = _method_parameters(args)
    names = [configuration_name(config) for config in grid_configurations(args.grid)]
    _check_run_folder(out, args, parameters, ["sweep.json", "sweep.csv"], names)
    from bopdist_eval.evaluate.sweep import check_sweep_outputs

    check_sweep_outputs(out, names)
    harness = EvalParams(**_harness_roots(args))
    rows = run_sweep(args.method, parameters, dataset, out, args.grid,
                     workers=args.workers or os.cpu_count() or 1, executor=args.executor,
                     ray_address=args.ray_address, harness=harness, progress=not args.quiet)
    print(f"sweep: {len(rows)} configurations of {args.method} on {args.dataset}/{args.split} in {out}")
    print(f"{'configuration':<44} {'P_MPD':>7} {'R_MPD':>7} {'P_MSD':>7} {'R_MSD':>7} {'s/crop':>7}")
    for row in rows:
        print(f"{row['name']:<44} {row['P_MPD']:7.4f} {row['R_MPD']:7.4f} {row['P_MSD']:7.4f} {row['R_MSD']:7.4f} "
              f"{row['seconds_per_crop']:7.3f}")
    print(f"wrote {out}/sweep.csv, sweep.json")
    return 0


def run(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "gt-info":
        return _run_gt_info(args)
    if args.command == "synth":
        return _run_synth(args)
    if args.command == "eval":
        return _run_eval(args)
    if args.command == "annotate":
        from bopdist_eval.cli_annotate import run_annotate

        return run_annotate(args)
    if args.command == "sweep":
        return _run_sweep(args)
    if args.command == "tables":
        from bopdist_eval.cli_tables import run_tables

        return run_tables(args)
    if args.command == "train":
        from bopdist_eval.cli_train import run_train

        return run_train(args)
    if args.command == "symmetries":
        from bopdist_eval.cli_symmetries import run_symmetries

        return run_symmetries(args)
    return _run_score(args)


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


#: --out suffixes that name a file, not a folder (score writes OUT.json + OUT.csv, or a folder).
_FILE_SUFFIXES = {".csv", ".tsv", ".txt", ".md", ".html", ".yaml", ".yml", ".toml", ".xlsx", ".xls", ".pdf",
                  ".png", ".jpg", ".npy", ".npz", ".pkl", ".parquet", ".ply", ".zip", ".gz"}
_OUT_HINT = "give OUT.json for one file, or a folder"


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
    planned = output_paths([path.stem for path in paths], out)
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
        check_output_file(planned[1], replaceable=replaceable_output, given=out)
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
        print(f"bopdist: warning: --out {out}: {note.removeprefix(f'{folder}: ')}; its files are replaced",
              file=sys.stderr)


def _gt_sources(args, dataset: BopDataset, distrib_gt: bool) -> dict:
    if args.found_symmetries is not None:
        from bopdist_eval.evaluate.gt import models_info_with_found_symmetries

        if not args.found_symmetries.is_dir():
            raise CommandError(f"--found-symmetries {args.found_symmetries}: folder not found")
        gt_sources = {"bop": GlobalSymmetryGT(dataset, models_info=models_info_with_found_symmetries(
            dataset.models_info, args.found_symmetries))}
    else:
        gt_sources = {"bop": GlobalSymmetryGT(dataset)}
    if distrib_gt:
        from bopdist_eval.distrib.annotate import DistribGT

        gt_sources["bop-distrib"] = DistribGT(dataset, args.distrib_root, args.candidates)
    return gt_sources


def _one_dataset_options(args, distrib_gt: bool) -> list[str]:
    """The given options that name one dataset's files (so cannot serve results files of several)."""
    options = {"--protocol/--gt bopdistrib": distrib_gt, "--found-symmetries": args.found_symmetries,
               "--distrib-root": args.distrib_root, "--candidates": args.candidates,
               "an absolute --targets": Path(args.targets).is_absolute()}
    return [option for option, given in options.items() if given]


def _run_score(args) -> int:
    """``score`` and ``score-distrib``: each results file against its own dataset (see _results_groups)."""
    from bopdist_eval.evaluate.distribution import DistributionParams

    paths, notes = scan_results_paths(args.results)
    for note in notes:
        print(f"bopdist: warning: {note}", file=sys.stderr)
    protocol = "bop19" if args.command == "score" else "distribution"
    distrib_gt = (args.protocol if args.command == "score" else args.gt) in ("bopdistrib",)
    groups = _results_groups(args, paths)
    one_dataset = _one_dataset_options(args, distrib_gt)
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
        opened.append((dataset_name, split, group, dataset, _gt_sources(args, dataset, distrib_gt)))
    scores_by_gt, comparison = {}, None
    boards = []
    for dataset_name, split, group, dataset, gt_sources in opened:
        group_scores, comparison = compare_gt_sources(
            group, dataset, gt_sources, protocol, args.strict, progress=not args.quiet,
            distribution_params=DistributionParams(weighted=getattr(args, "weighted", False)))
        for label, found in group_scores.items():
            scores_by_gt.setdefault(label, []).extend(found)
        board = leaderboard(group_scores[list(gt_sources)[-1]])
        if len(groups) > 1 and not board.empty:
            board.insert(1, "dataset", f"{dataset_name}/{split}")
        boards.append(board)
    scores = scores_by_gt[list(scores_by_gt)[-1]]
    board = boards[0] if len(boards) == 1 else pd.concat(boards, ignore_index=True)
    for score in scores if not (args.quiet and len(scores) > 1) else ():  # --quiet: the leaderboard only
        if protocol == "bop19":
            _print_bop19(score, args.per_object)
        else:
            _print_distribution(score, args.per_object)
    if distrib_gt:
        print("\nBOP GT (global symmetries) vs BOP-Distrib GT (image-wise distributions):")
        print(comparison.to_string(index=False, float_format=lambda v: f"{v:.4f}"))
        for score, bop_score in zip(scores, scores_by_gt["bop"]):
            score.extra["bop_gt"] = bop_score.to_dict()
    for score in scores:
        for issue in score.issues:
            print(f"bopdist: warning: {issue}", file=sys.stderr)
    if len(scores) > 1 and not distrib_gt:
        print("\nleaderboard" + (" (ranked within each dataset):" if len(groups) > 1 else ":"))
        print(board.to_string(index=False, float_format=lambda v: f"{v:.4f}"))
    if args.out is not None:
        for path in write_outputs(scores, comparison if distrib_gt else board, args.out, command=args.command):
            print(f"wrote {path}")
    return 0


def main(argv=None) -> int:
    from bopdist_eval.cli_common import file_warnings_as_lines

    try:
        with file_warnings_as_lines():
            return run(argv)
    except (CommandError, DataFileError, ResultsFileError) as error:
        print(f"bopdist: error: {error}", file=sys.stderr)
        return 2
    except OSError as error:  # the file system refused (read-only, no space, not a folder, ...): one line
        where = error.filename2 or error.filename or "bopdist"  # a rename: its target, the file a user knows
        print(f"bopdist: error: {where}: {error.strerror or error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("bopdist: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
