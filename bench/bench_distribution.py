"""Benchmark of the distribution evaluation (SPEC §6) on a T-LESS-sized synthetic workload.

Times :func:`bopdist_eval.evaluate.distribution.instance_curves` (pruned MSD and MPD distance
matrices -> precision/recall curves) over a workload generated on the fly:

- 6,423 target instances (the size of the T-LESS BOP'19 test targets), each of a random object
  among the 30 T-LESS CAD models read from ``../shared/data/bop/tless/models_cad/`` (relative
  to the repository root), with 100 predicted poses each.
- GT pose sets: each object gets a symmetry set chosen to *mimic* T-LESS. The assignment below
  (``SYMMETRY_KIND``) is **synthetic**: the official T-LESS symmetry annotations
  (``models_eval/models_info.json``) are not available here, the ``models_cad`` models_info.json
  only has the diameters. It is a mix of none (1 pose), 2-fold and 4-fold about z, continuous
  about z (315 poses with ``SymmetryParams()``) and continuous + 2-fold flip (630 poses). The
  sets are built with ``symmetry_transforms`` / ``symmetric_copies`` like the real evaluation.
- GT pose per instance: uniformly random rotation, translation as in T-LESS test images
  (x, y in +-150 mm, z in 650..950 mm); T-LESS Primesense camera K, image width 720.
- Predictions: ~80 % are perturbations of random members of the GT set (rotation noise of a
  few degrees up to ~15 deg, translation noise 2..10 mm, depth noise 3x larger), ~20 % are
  outliers (uniform random rotation, translation offset of tens of mm). Everything is drawn
  from ``numpy.random.default_rng([seed, instance])``, so runs are deterministic and the first
  N instances do not depend on ``--instances``.

The workload is generated before timing, and each model's preparation (unique points, convex
hull, probe points, the k-means clusters used by the MPD bounds) is done at load time, as
``BopDataset.geometry`` does once per object; the compiled kernels (numba) are loaded before
timing too, as once per process in any run; ``wall_s`` is the wall time of the
``instance_curves`` calls only (model loading, workload generation, the kernels' loading and the
correctness check are timed and printed separately). ``--workers`` (default: one per core) splits the instances
over forked worker processes in chunks of 64; each process runs numpy single-threaded (its
BLAS / OpenMP pools are limited to one thread: OMP_NUM_THREADS, OPENBLAS_NUM_THREADS and
MKL_NUM_THREADS are set to 1 in ``os.environ`` before numpy is imported), so ``--workers 1``
is the single-core time. ``pairs`` = sum over instances of n_pred * n_gt (one pose pair
counted once although both MSD and MPD are computed for it); ``pairs_per_s = pairs / wall_s``.

Correctness check (``--check N``, default 20): for the first N instances the unpruned exact
distance matrices (``PoseDistance(metric, geometry, K).matrix``: MSD over the hull vertices,
MPD over all points) are computed, the curves are rebuilt with ``precision_recall_curves``
and asserted to be identical to the pruned result (the nearest distances below the cutoff are
also compared; their max difference is printed). The unpruned matrices cost n_pred * n_gt *
points point evaluations (~0.1-0.3 us each): 100 x 630 poses over ~40k points (MPD) would take
minutes per instance. So above ``--check-budget`` point evaluations per metric and instance,
only the first k predictions are checked (k as large as the budget allows); if even k = 1 is
over budget, the first prediction is checked against the ``budget // points`` GT poses with the
smallest probe lower bounds to it (those where pruning decisions are closest). On such subsets
the pruned curves are recomputed on the same subset for the comparison. The check is excluded from ``wall_s``.

Last stdout line: ``BENCH distribution wall_s=.. instances=.. pairs=.. pairs_per_s=.. workers=..
msd_exact=.. mpd_exact=.. mpd_hull=.. msd_hull=..`` (exact: pairs evaluated exactly in float64;
mpd_hull: MPD pairs bounded from the hull sketch or cluster vertices; msd_hull: MSD pairs bounded by the
float32 evaluation on the hull), or ``BENCH distribution skipped=1`` when the T-LESS
models are not available.
"""

from __future__ import annotations

import os

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_name] = "1"

import argparse  # noqa: E402
import cProfile  # noqa: E402
import io  # noqa: E402
import multiprocessing  # noqa: E402
import json  # noqa: E402
import pstats  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from bopdist_eval.data.models import read_ply_vertices  # noqa: E402
from bopdist_eval.evaluate.distribution import DistributionParams, instance_curves  # noqa: E402
from bopdist_eval.geometry.model_geometry import ModelGeometry  # noqa: E402
from bopdist_eval.geometry.rotations import random_rotations, rotation_vector_to_matrix  # noqa: E402
from bopdist_eval.geometry.symmetries import SymmetryParams, symmetric_copies, symmetry_transforms  # noqa: E402
from bopdist_eval.metrics.distribution import precision_recall_curves  # noqa: E402
from bopdist_eval.metrics.pose_distances import PoseDistance, PoseSet, compile_kernels  # noqa: E402

DEFAULT_MODELS_DIR = REPO_ROOT.parent / "shared" / "data" / "bop" / "tless" / "models_cad"
TLESS_K = np.array([[1075.65, 0.0, 360.0], [0.0, 1073.90, 270.0], [0.0, 0.0, 1.0]])
TLESS_WIDTH = 720
WIDTH_FACTOR = 640.0 / TLESS_WIDTH
OUTLIER_FRACTION = 0.2

# Synthetic, T-LESS-like symmetry kinds per object id (NOT the official annotations).
SYMMETRY_KIND = {
    **{i: "continuous" for i in (1, 2, 13, 15, 16, 17, 24, 30)},          # 315 poses
    **{i: "continuous_flip" for i in (3, 4, 14)},                          # 630 poses
    **{i: "2fold" for i in (5, 7, 8, 9, 10, 11, 12, 19, 20, 23, 25, 26, 28, 29)},  # 2 poses
    **{i: "4fold" for i in (6, 27)},                                       # 4 poses
    **{i: "none" for i in (18, 21, 22)},                                   # 1 pose
}


def _z_rotation_4x4(angle_deg: float) -> list[float]:
    c, s = np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))
    matrix = np.eye(4)
    matrix[:2, :2] = [[c, -s], [s, c]]
    return [float(v) for v in matrix.ravel()]


_X_FLIP_4x4 = [1.0, 0, 0, 0, 0, -1.0, 0, 0, 0, 0, -1.0, 0, 0, 0, 0, 1.0]
_Z_AXIS = [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]


def synthetic_model_info(kind: str) -> dict:
    """A BOP models_info-style symmetry entry for one synthetic symmetry kind."""
    if kind == "none":
        return {}
    if kind == "2fold":
        return {"symmetries_discrete": [_z_rotation_4x4(180)]}
    if kind == "4fold":
        return {"symmetries_discrete": [_z_rotation_4x4(a) for a in (90, 180, 270)]}
    if kind == "continuous":
        return {"symmetries_continuous": _Z_AXIS}
    if kind == "continuous_flip":
        return {"symmetries_continuous": _Z_AXIS, "symmetries_discrete": [_X_FLIP_4x4]}
    raise ValueError(kind)


def load_objects(models_dir: Path):
    """{obj_id: (geometry, sym_R, sym_t)} for the T-LESS models found in models_dir."""
    info = json.loads((models_dir / "models_info.json").read_text())
    objects = {}
    for obj_id in sorted(SYMMETRY_KIND):
        path = models_dir / f"obj_{obj_id:06d}.ply"
        if not path.exists() or str(obj_id) not in info:
            continue
        geometry = ModelGeometry.from_points(read_ply_vertices(path), info[str(obj_id)]["diameter"])
        geometry.clusters  # noqa: B018 - model preparation (k-means), done once per object, not timed
        geometry.hull_sketch  # noqa: B018 - the polytopes of the first MPD bounds, likewise
        sym_R, sym_t = symmetry_transforms(synthetic_model_info(SYMMETRY_KIND[obj_id]), SymmetryParams())
        objects[obj_id] = (geometry, sym_R, sym_t)
    return objects


def make_instance(index: int, seed: int, obj_ids: list[int], objects: dict, n_pred: int):
    """(obj_id, predictions PoseSet, GT set PoseSet) of one synthetic instance."""
    rng = np.random.default_rng([seed, index])
    obj_id = obj_ids[int(rng.integers(len(obj_ids)))]
    _, sym_R, sym_t = objects[obj_id]
    R = random_rotations(1, rng)[0]
    t = np.array([rng.uniform(-150, 150), rng.uniform(-150, 150), rng.uniform(650, 950)])
    gt_R, gt_t = symmetric_copies(R[None], t[None], sym_R, sym_t)
    gt_R, gt_t = gt_R[0], gt_t[0]

    outlier = rng.random(n_pred) < OUTLIER_FRACTION
    member = rng.integers(len(gt_R), size=n_pred)
    # Rotation noise: per-instance sigma of 1.5..8 deg per axis component (angles ~2..15 deg).
    sigma_rot = np.radians(rng.uniform(1.5, 8.0))
    noise_R = rotation_vector_to_matrix(rng.normal(scale=sigma_rot, size=(n_pred, 3)))
    sigma_xy = rng.uniform(2.0, 10.0, size=(n_pred, 1))
    noise_t = rng.normal(size=(n_pred, 3)) * sigma_xy * np.array([1.0, 1.0, 3.0])
    pred_R = np.matmul(noise_R, gt_R[member])
    pred_t = gt_t[member] + noise_t
    # Outliers: uniform rotation, translation offset of tens of mm.
    n_out = int(outlier.sum())
    pred_R[outlier] = random_rotations(n_out, rng)
    pred_t[outlier] = t + rng.normal(scale=30.0, size=(n_out, 3)) * np.array([1.0, 1.0, 2.0])
    return obj_id, PoseSet(pred_R, pred_t), PoseSet(np.ascontiguousarray(gt_R), np.ascontiguousarray(gt_t))


def check_subset(predictions: PoseSet, gt_set: PoseSet, distance: PoseDistance, points: int, budget: float):
    """(predictions, GT set) to check with at most ~budget point evaluations (see the module docstring)."""
    n, m = len(predictions), len(gt_set)
    if n * m * points <= budget:
        return predictions, gt_set
    k = int(budget // (m * points))
    if k >= 1:
        return PoseSet(predictions.R[:k], predictions.t[:k]), gt_set
    # Even one prediction against the whole GT set is over budget: keep the first prediction and
    # the GT poses with the smallest lower bounds to it (where pruning decisions are closest).
    first = PoseSet(predictions.R[:1], predictions.t[:1])
    keep = max(1, int(budget // points))
    bound = PoseDistance(distance.metric, distance.geometry, distance.K).lower_bound(first, gt_set)[0]
    chosen = np.sort(np.argsort(bound, kind="stable")[:keep])
    return first, PoseSet(gt_set.R[chosen], gt_set.t[chosen])


def check_instance(predictions: PoseSet, gt_set: PoseSet, geometry: ModelGeometry, params: DistributionParams,
                   pruned_curves: dict, budget: float) -> tuple[int, float]:
    """Asserts pruned == unpruned curves for one instance; returns (metrics checked on a subset, max |dnearest|)."""
    subsets, worst = 0, 0.0
    for metric, thresholds in (("msd", params.msd_thresholds), ("mpd", params.mpd_thresholds)):
        distance = PoseDistance(metric, geometry, TLESS_K if metric == "mpd" else None)
        points = len(geometry.hull if metric == "msd" else geometry.points)
        preds, gts = check_subset(predictions, gt_set, distance, points, budget)
        whole = len(preds) == len(predictions) and len(gts) == len(gt_set)
        subsets += not whole
        reference = pruned_curves[metric] if whole else instance_curves(
            preds, gts, geometry, TLESS_K, WIDTH_FACTOR, params)[0][metric]
        full = distance.matrix(preds, gts)
        nearest_gt, nearest_pred = full.min(axis=1), full.min(axis=0)
        if metric == "msd":
            nearest_gt, nearest_pred = nearest_gt / geometry.diameter, nearest_pred / geometry.diameter
        else:
            nearest_gt, nearest_pred = WIDTH_FACTOR * nearest_gt, WIDTH_FACTOR * nearest_pred
        precision, recall = precision_recall_curves(nearest_gt, nearest_pred, thresholds)
        if not (np.array_equal(precision, reference[0]) and np.array_equal(recall, reference[1])):
            raise AssertionError(
                f"{metric}: pruned curves differ from unpruned ({len(preds)} predictions, {len(gts)} GT poses):\n"
                f"  P pruned {reference[0]}\n  P full   {precision}\n"
                f"  R pruned {reference[1]}\n  R full   {recall}")
        # Also the minima themselves, where they are below the cutoff (pruned ones are exact there).
        cutoff = max(thresholds) * geometry.diameter if metric == "msd" else max(thresholds) / WIDTH_FACTOR
        pruned, _ = PoseDistance(metric, geometry, distance.K).pruned_matrix(preds, gts, cutoff, column_min=True)
        for p_min, f_min in ((pruned.min(axis=1), full.min(axis=1)), (pruned.min(axis=0), full.min(axis=0))):
            below = f_min < cutoff
            if below.any():
                worst = max(worst, float(np.abs(p_min[below] - f_min[below]).max()))
    return subsets, worst


_STATE: dict = {}
CHUNK = 64  # instances per task sent to a worker


def _run_chunk(indices: range):
    """Curves of a range of workload instances, and the pose-pair counts (runs in a worker)."""
    objects, workload, params = _STATE["objects"], _STATE["workload"], _STATE["params"]
    pairs: dict[str, int] = {}
    curves = []
    for index in indices:
        obj_id, predictions, gt_set = workload[index]
        instance, counts = instance_curves(predictions, gt_set, objects[obj_id][0], TLESS_K, WIDTH_FACTOR, params)
        curves.append(instance)
        for metric, count in counts.items():
            for kind in ("bounded", "hull", "exact"):
                pairs[f"{metric}_{kind}"] = pairs.get(f"{metric}_{kind}", 0) + getattr(count, kind)
    return curves, pairs


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--instances", type=int, default=6423, help="target instances (default: T-LESS 6423)")
    parser.add_argument("--predictions", type=int, default=100, help="predicted poses per instance")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--models-dir", type=Path, default=DEFAULT_MODELS_DIR)
    parser.add_argument("--profile", action="store_true", help="cProfile the timed loop, top 25 to stderr")
    parser.add_argument("--check", type=int, default=20, metavar="N",
                        help="check the first N instances against the unpruned matrices (0: off)")
    parser.add_argument("--check-budget", type=float, default=2e6,
                        help="max n_pred * n_gt * points per metric and instance in the check; "
                             "predictions (then GT poses) are subsampled above it")
    parser.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="worker processes (default: one per core; --profile forces 1)")
    return parser.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    models_dir = Path(args.models_dir)
    if not (models_dir / "models_info.json").exists() or not list(models_dir.glob("obj_*.ply")):
        print(f"T-LESS models not found at {models_dir} (expected obj_000001.ply ... obj_000030.ply and "
              f"models_info.json): benchmark skipped.")
        print("BENCH distribution skipped=1")
        return 0
    from tqdm import tqdm

    start = time.perf_counter()
    objects = load_objects(models_dir)
    load_s = time.perf_counter() - start
    obj_ids = sorted(objects)
    print(f"models: {len(objects)} loaded from {models_dir} in {load_s:.2f} s "
          f"(points {min(len(g.points) for g, _, _ in objects.values())}.."
          f"{max(len(g.points) for g, _, _ in objects.values())}, hull "
          f"{min(len(g.hull) for g, _, _ in objects.values())}.."
          f"{max(len(g.hull) for g, _, _ in objects.values())} vertices)")

    start = time.perf_counter()
    workload = [make_instance(i, args.seed, obj_ids, objects, args.predictions) for i in range(args.instances)]
    gen_s = time.perf_counter() - start
    sizes = np.array([len(g) for _, _, g in workload], dtype=np.int64)
    pairs_total = int(sum(len(p) * len(g) for _, p, g in workload))
    size_counts = {int(s): int(c) for s, c in zip(*np.unique(sizes, return_counts=True))}
    print(f"workload: {args.instances} instances x {args.predictions} predictions, GT set sizes "
          f"{size_counts}, {pairs_total} pose pairs, generated in {gen_s:.2f} s (seed {args.seed})")

    start = time.perf_counter()
    compile_kernels()  # numba's machine code, loaded once here (compiled the first time) and inherited by the workers
    print(f"kernels: loaded in {time.perf_counter() - start:.2f} s")

    params = DistributionParams()
    workers = 1 if args.profile else max(1, args.workers)
    profiler = cProfile.Profile() if args.profile else None
    _STATE.update(objects=objects, workload=workload, params=params)
    chunks = [range(i, min(i + CHUNK, len(workload))) for i in range(0, len(workload), CHUNK)]
    results, pairs = [], {}
    progress = tqdm(total=len(workload), desc=f"instance_curves ({workers} workers)", unit="inst",
                    file=sys.stderr, disable=args.no_progress, mininterval=1.0)
    start = time.perf_counter()
    if profiler is not None:
        profiler.enable()
    if workers == 1:
        outputs = map(_run_chunk, chunks)
    else:
        # fork: the workers inherit the models and the workload; each runs single-threaded numpy.
        pool = multiprocessing.get_context("fork").Pool(workers)
        outputs = pool.imap(_run_chunk, chunks)
    for curves, chunk_pairs in outputs:
        results.extend(curves)
        for key, value in chunk_pairs.items():
            pairs[key] = pairs.get(key, 0) + value
        progress.update(len(curves))
    if workers > 1:
        pool.close()
        pool.join()
    if profiler is not None:
        profiler.disable()
    wall_s = time.perf_counter() - start
    progress.close()

    if profiler is not None:
        for sort in ("tottime", "cumulative"):
            buffer = io.StringIO()
            pstats.Stats(profiler, stream=buffer).sort_stats(sort).print_stats(25)
            print(f"--- cProfile top 25 by {sort} (profiler overhead included in wall_s) ---", file=sys.stderr)
            print(buffer.getvalue(), file=sys.stderr)

    pooled = {m: (np.mean([r[m][0].mean() for r in results]) if results else 0.0,
                  np.mean([r[m][1].mean() for r in results]) if results else 0.0) for m in ("mpd", "msd")}
    print(f"pooled: P_MPD={pooled['mpd'][0]:.4f} R_MPD={pooled['mpd'][1]:.4f} "
          f"P_MSD={pooled['msd'][0]:.4f} R_MSD={pooled['msd'][1]:.4f}")
    for metric in ("msd", "mpd"):
        bounded, hull, exact = (pairs.get(f"{metric}_{k}", 0) for k in ("bounded", "hull", "exact"))
        print(f"{metric}: probe-bounded pairs {bounded}, hull/cluster-bounded {hull}, exact {exact} "
              f"({100.0 * exact / max(1, bounded):.2f} % of all pairs)")
    print(f"time: {wall_s:.2f} s for {len(workload)} instances with {workers} worker(s), "
          f"{pairs_total / max(wall_s, 1e-12):.3g} pairs/s, "
          f"{1000.0 * wall_s * workers / max(1, len(workload)):.2f} ms/instance per worker")

    n_check = min(args.check, len(workload))
    if n_check > 0:
        start = time.perf_counter()
        subsampled, worst = 0, 0.0
        for (obj_id, predictions, gt_set), curves in zip(workload[:n_check], results[:n_check]):
            subsets, diff = check_instance(predictions, gt_set, objects[obj_id][0], params, curves,
                                           args.check_budget)
            subsampled += subsets
            worst = max(worst, diff)
        print(f"check: {n_check} instances identical to unpruned ({subsampled} of {2 * n_check} metric checks "
              f"on subsampled pose sets, budget {args.check_budget:.3g}; max |pruned - unpruned| nearest "
              f"distance below cutoff {worst:.3g}; "
              f"{time.perf_counter() - start:.1f} s)")

    print(f"BENCH distribution wall_s={wall_s:.3f} instances={len(workload)} pairs={pairs_total} "
          f"pairs_per_s={pairs_total / max(wall_s, 1e-12):.1f} workers={workers} "
          f"msd_exact={pairs.get('msd_exact', 0)} mpd_exact={pairs.get('mpd_exact', 0)} "
          f"mpd_hull={pairs.get('mpd_hull', 0)} msd_hull={pairs.get('msd_hull', 0)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
