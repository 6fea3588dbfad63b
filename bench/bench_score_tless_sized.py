"""Benchmark: BOP scoring of T-LESS-sized submissions (seconds and pose pairs per second).

The 50-image slice is 1/20 of T-LESS's test set; this benchmark scores a workload of T-LESS's size,
generated on the fly (the real test GT is not available here):

- a BOP dataset ``tless`` in a temporary folder: the 30 T-LESS CAD models of ``../shared`` (linked,
  not copied), 1,000 test images in 20 scenes, each with 3 to 10 GT instances of random objects
  (about 6,400 in all, T-LESS has 6,423 BOP'19 targets), random rotations, translations as in the
  T-LESS test images (x, y within +-150 mm, z 650..950 mm), the Primesense camera with a small
  variation per image, visib_fract uniform in [0, 1] (so ~10 % below BOP'24's 0.1), BOP'19 targets
  (per image and object, inst_count = its GT count) and BOP'24 image targets;
- submissions: ``one``: one estimate per GT instance (BOP'19's usual case), 80 % the GT perturbed
  by 1-15 degrees and 2-10 mm, 20 % outliers; ``hundred``: 100 estimates per image (BOP'24's
  limit), the one above plus 100 - n others: perturbed copies of the image's GTs (duplicates) and
  outliers of random objects. Deterministic (``--seed``).

Each submission is scored with ``score_files`` under each protocol, after the dataset's model
geometry is prepared once (hull, probe points: timed separately, as ``load_s``). Printed: wall
seconds, estimate x GT pairs (the estimates of each (image, object) against the GTs of that object
in the image) and pairs per second. Goals (issue 17): BOP'19 <= 10 s, BOP'24 <= 30 s per
submission on 2 cores. Last line: ``BENCH score_tless_sized ...``. Without ../shared: skipped.
"""

from __future__ import annotations

import os

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
SHARED = REPO.parent / "shared" / "data"

from bopdist_eval.geometry.rotations import random_rotations, rotation_vector_to_matrix  # noqa: E402

K_TLESS = np.array([[1075.65, 0.0, 374.07], [0.0, 1073.90, 255.72], [0.0, 0.0, 1.0]])


def _perturbed(rng, R, t, degrees=(1.0, 15.0), mm=(2.0, 10.0)):
    axis = rng.normal(size=3)
    angle = np.deg2rad(rng.uniform(*degrees))
    R = rotation_vector_to_matrix((axis / np.linalg.norm(axis) * angle)[None])[0] @ R
    offset = rng.normal(size=3)
    return R, t + offset / np.linalg.norm(offset) * rng.uniform(*mm)


def _outlier(rng, t):
    return random_rotations(1, rng)[0], t + rng.normal(size=3) * 40.0


def make_workload(root: Path, seed: int, scenes: int, images_per_scene: int) -> dict[str, int]:
    """Write ROOT/tless (dataset) and ROOT/<name>_tless-test.csv (submissions); returns their sizes."""
    dataset = root / "tless"
    dataset.mkdir()
    (dataset / "models_cad").symlink_to((SHARED / "bop" / "tless" / "models_cad").resolve())
    obj_ids = sorted(int(k) for k in json.loads((SHARED / "bop" / "tless" / "models_cad" / "models_info.json")
                                                .read_text()))
    rng = np.random.default_rng(seed)
    targets19, targets24 = [], []
    rows = {"one": [], "hundred": []}
    gt_count = 0
    for scene_id in range(1, scenes + 1):
        scene_gt, scene_info, scene_camera = {}, {}, {}
        for im_id in range(images_per_scene):
            count = int(rng.integers(3, 11))
            objects = rng.choice(obj_ids, size=count)
            R = random_rotations(count, rng)
            t = np.column_stack([rng.uniform(-150, 150, count), rng.uniform(-150, 150, count),
                                 rng.uniform(650, 950, count)])
            K = K_TLESS * np.array([[rng.uniform(0.995, 1.005)], [rng.uniform(0.995, 1.005)], [1.0]])
            scene_gt[str(im_id)] = [{"cam_R_m2c": R[k].ravel().tolist(), "cam_t_m2c": t[k].tolist(),
                                     "obj_id": int(objects[k])} for k in range(count)]
            scene_info[str(im_id)] = [{"visib_fract": float(v)} for v in rng.uniform(0, 1, count)]
            scene_camera[str(im_id)] = {"cam_K": K.ravel().tolist(), "depth_scale": 0.1}
            targets19 += [{"scene_id": scene_id, "im_id": im_id, "obj_id": int(o), "inst_count": int(c)}
                          for o, c in sorted(Counter(objects.tolist()).items())]
            targets24.append({"scene_id": scene_id, "im_id": im_id})
            gt_count += count
            one = []
            for k in range(count):
                pose = _perturbed(rng, R[k], t[k]) if rng.random() < 0.8 else _outlier(rng, t[k])
                one.append((int(objects[k]), float(rng.uniform(0.3, 1.0)), *pose))
            extra = []
            for _ in range(100 - count):
                k = int(rng.integers(count))
                if rng.random() < 0.5:
                    extra.append((int(objects[k]), float(rng.uniform(0.0, 0.6)), *_perturbed(rng, R[k], t[k])))
                else:
                    extra.append((int(rng.choice(obj_ids)), float(rng.uniform(0.0, 0.6)), *_outlier(rng, t[k])))
            for name, estimates in (("one", one), ("hundred", one + extra)):
                rows[name] += [f"{scene_id},{im_id},{o},{s!r},{' '.join(repr(float(v)) for v in r.ravel())},"
                               f"{' '.join(repr(float(v)) for v in tt)},-1" for o, s, r, tt in estimates]
        folder = dataset / "test_primesense" / f"{scene_id:06d}"
        folder.mkdir(parents=True)
        for name, content in (("scene_gt", scene_gt), ("scene_gt_info", scene_info), ("scene_camera", scene_camera)):
            (folder / f"{name}.json").write_text(json.dumps(content))
    (dataset / "test_targets_bop19.json").write_text(json.dumps(targets19))
    (dataset / "test_targets_bop24.json").write_text(json.dumps(targets24))
    for name, lines in rows.items():
        (root / f"{name}_tless-test.csv").write_text("scene_id,im_id,obj_id,score,R,t,time\n" + "\n".join(lines) + "\n")
    return {"images": scenes * images_per_scene, "gt": gt_count, "rows_one": len(rows["one"]),
            "rows_hundred": len(rows["hundred"])}


def _pairs(results, dataset, per_image_limit: int | None) -> int:
    """Estimate x GT pairs of one submission: per (image, object), its estimates (BOP'19: the
    inst_count best; BOP'24: all of the image's best ``per_image_limit``) times its GTs."""
    gt = Counter()
    for scene_id in {s for s, _ in dataset.image_targets}:
        for im_id, gts in dataset.scene_gt(scene_id).items():
            for g in gts:
                gt[(scene_id, im_id, g.obj_id)] += 1
    estimates = Counter()
    if per_image_limit is None:
        for key in zip(results.scene_id.tolist(), results.im_id.tolist(), results.obj_id.tolist()):
            estimates[key] += 1
        return sum(min(n, gt[k]) * gt[k] for k, n in estimates.items())
    order = np.lexsort((-results.score, results.im_id, results.scene_id))
    kept = Counter()
    for row in order.tolist():
        image = (int(results.scene_id[row]), int(results.im_id[row]))
        if kept[image] < per_image_limit:
            kept[image] += 1
            estimates[image + (int(results.obj_id[row]),)] += 1
    return sum(n * gt[k] for k, n in estimates.items())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenes", type=int, default=20)
    parser.add_argument("--images-per-scene", type=int, default=50)
    parser.add_argument("--protocols", nargs="+", default=["bop19", "bop24"])
    args = parser.parse_args()
    if not (SHARED / "bop" / "tless" / "models_cad").is_dir():
        print("../shared/data not present: nothing to benchmark")
        print("BENCH score_tless_sized skipped=1")
        return 0
    from bopdist_eval import BopDataset, score_files
    from bopdist_eval.data.results import read_results

    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        start = time.perf_counter()
        sizes = make_workload(root, args.seed, args.scenes, args.images_per_scene)
        print(f"workload: {sizes['images']} images, {sizes['gt']} GT instances, submissions of "
              f"{sizes['rows_one']} and {sizes['rows_hundred']} rows ({time.perf_counter() - start:.1f} s to write)")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            start = time.perf_counter()
            datasets = {protocol: BopDataset(root, "tless", "test", targets_filename=(
                "test_targets_bop24.json" if protocol == "bop24" else "test_targets_bop19.json"))
                for protocol in args.protocols}
            for dataset in datasets.values():
                for obj_id in dataset.obj_ids:
                    dataset.geometry(obj_id)
            load = time.perf_counter() - start
            print(f"model geometry of {len(dataset.obj_ids)} objects: {load:.1f} s")
            line = [f"load_s={load:.2f}"]
            for protocol in args.protocols:
                dataset = datasets[protocol]
                for name in ("one", "hundred"):
                    path = root / f"{name}_tless-test.csv"
                    start = time.perf_counter()
                    scores, _ = score_files([path], dataset, protocol, strict=False, progress=False)
                    wall = time.perf_counter() - start
                    pairs = _pairs(read_results(path, strict=False), dataset, 100 if protocol == "bop24" else None)
                    headline = scores[0].to_dict()
                    value = headline.get("bop24_mAP", headline.get("AR"))
                    print(f"{protocol} {name:>7}: {wall:6.2f} s, {pairs:,} estimate x GT pairs, "
                          f"{pairs / wall:,.0f} pairs/s (score {value:.4f})")
                    line += [f"{protocol}_{name}_s={wall:.2f}", f"{protocol}_{name}_pairs={pairs}"]
    print("BENCH score_tless_sized " + " ".join(line))
    return 0


if __name__ == "__main__":
    sys.exit(main())
