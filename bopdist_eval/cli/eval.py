"""``bopdist eval``: run a registered method over a dataset's targets (one GT crop per target
instance) and score it with both protocols (harness.run_evaluation)."""

from __future__ import annotations

from pathlib import Path

from bopdist_eval.api import build_method
from bopdist_eval.cli.common import (CommandError, add_dataset_arguments, add_gt_argument, add_harness_root_arguments,
                                     add_method_parameter_arguments, add_quiet_argument, check_run_outputs,
                                     harness_roots, method_help, open_dataset, parameters_of)
from bopdist_eval.data.instance_crops import CROPS_FOLDER
from bopdist_eval.evaluate.crops import CropParams
from bopdist_eval.evaluate.harness import CACHE_FOLDER, EVAL_OUTPUTS, EvalParams, check_run_folder, run_evaluation
from bopdist_eval.io import read_json


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "eval", help="run a registered method over a dataset's targets and score it (both protocols)",
        description="Run METHOD on one GT crop per target instance, write predictions.csv (distribution CSV), "
                    "distrib.json, single.json (best pose), instances.csv and instances.npz (per-instance "
                    "records, what bopdist tables reads), crops/ (image crops of the most ambiguous instances "
                    "with their GT mask outlines, shown beside the report's SO(3) plots), config.json, "
                    "timing.json and cache/ to --out; "
                    "resumable. An --out where these would write over the --config file or a file a --param "
                    "names, or where one of these already lies and no eval run's config.json does, is refused "
                    "(exit 2).")
    parser.add_argument("--method", required=True, help=method_help())
    add_dataset_arguments(parser)
    parser.add_argument("--out", default=None, type=Path,
                        help="output folder (default: results/<method>_<dataset>-<split>)")
    add_method_parameter_arguments(parser)
    add_gt_argument(parser)
    parser.add_argument("--box", default="bbox_visib", choices=["bbox_visib", "bbox_obj"],
                        help="the scene_gt_info box the GT crops are cut at (default: %(default)s)")
    parser.add_argument("--crops", type=int, default=CropParams().count, metavar="N",
                        help="image crops kept in crops/ for the report: the N most ambiguous instances (largest GT "
                             "sets, one per object first), with the GT mask outline (mask_visib and mask of the "
                             "split or of --gt-info-root; the crop box where there are none); 0: none "
                             "(default: %(default)s)")
    add_harness_root_arguments(parser)
    add_quiet_argument(parser)
    parser.set_defaults(run=run)


def run(args) -> int:
    dataset = open_dataset(args.bop_path, args.dataset, args.split, model_type=args.model_type)
    parameters = parameters_of(args)
    out = args.out or Path("results") / f"{args.method}_{args.dataset}-{args.split}"
    if args.crops < 0:
        raise CommandError(f"--crops {args.crops}: must be >= 0")
    check_run_outputs(out, args, parameters, EVAL_OUTPUTS, [CACHE_FOLDER, CROPS_FOLDER])
    check_run_folder(out)  # no file of another's replaced (run_evaluation checks it again, for API callers)
    method = build_method(args.method, parameters)
    params = EvalParams(gt=args.gt, box=args.box, crops=CropParams(count=args.crops), **harness_roots(args))
    summary = run_evaluation(method, dataset, out, params, progress=not args.quiet)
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
        timing = read_json(timing_path)
        stages = "  ".join(f"{k} {v * 1000:.0f}" for k, v in timing["stages_per_crop"].items())
        print(f"  {timing['seconds_per_crop']:.3f} s per crop over {timing['crops']} crops"
              + (f"; ms per crop: {stages}" if stages else ""))
    import textwrap

    written = ", ".join([*EVAL_OUTPUTS, f"{CROPS_FOLDER}/"])
    print(textwrap.fill(f"wrote {summary.out_dir}/: {written}", 100, subsequent_indent="  ",
                        break_on_hyphens=False, break_long_words=False))
    return 0
