"""Run a pose-distribution method over a dataset's targets and score it: ``bopdist eval``.

A method is what :mod:`bopdist_eval.api` describes (:class:`~bopdist_eval.api.PoseDistributionMethod`;
built by name with :func:`bopdist_eval.api.build_method`). The harness opens nothing for it: it
builds the GT source the run is scored against (``EvalParams.gt``) and hands the method a
:class:`~bopdist_eval.api.MethodContext` (the dataset, that GT source, the harness's roots) through
``setup(context)``, before ``config()`` and the first crop; then it gives it one crop per target
instance (GT boxes, as the BOP-Distrib protocol does), writes the distribution CSV (SPEC §7, with
``inst_id``, ``weight`` and the per-image time), and scores it with both protocols:

    OUT/predictions.csv   the hypotheses
    OUT/distrib.json      precision/recall (SPEC §6 schema)
    OUT/single.json       BOP'19 scores of the best-scored pose per instance (the ``bopdist score`` schema)
    OUT/config.json       method, its parameters, dataset and harness parameters: what a rerun needs
    OUT/timing.json       seconds per stage (summed over crops) and per crop
    OUT/instances.csv     per-instance records: P/R per threshold, best-pose errors (evaluate/records.py)
    OUT/instances.npz     the GT sets' and hypotheses' rotations of each instance (the SO(3) plots)
    OUT/crops/            image crops of the most ambiguous instances with their GT mask outlines (evaluate/crops.py)

Scores use ``EvalParams.gt``: "auto" (default) the BOP-Distrib GT when every target scene has its
``scene_gt_distrib.json`` file, else BOP's global symmetries; "bop" or "bop-distrib" by name; the
JSONs say which. Resumable: each image's predictions are kept in
``OUT/cache/`` as soon as they are made (written atomically), and a rerun with the same config
continues there; a killed run's rerun writes the same files as an uninterrupted run, but for the
wall times (``time`` in predictions.csv and the cache, timing.json's seconds, the JSONs'
``seconds``). A cache entry that cannot be used (not JSON, a missing or malformed field, another
image's) is predicted again, with a :class:`~bopdist_eval.io.DataFileWarning` naming the file.
A folder holding one of these files but no eval run's config.json (someone else's files) is
refused (:func:`check_run_folder`); a rerun removes only the temporaries of its own files.
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from bopdist_eval.api import CropRequest, MethodContext, PoseDistributionMethod, PosePrediction
from bopdist_eval.data.checks import first_non_rotation
from bopdist_eval.data.datasets import BopDataset
from bopdist_eval.data.results import PoseResults, write_results
from bopdist_eval.data.instance_crops import CROPS_FOLDER
from bopdist_eval.data.instance_records import read_instance_records
from bopdist_eval.evaluate.bop19 import score_bop19
from bopdist_eval.evaluate.crops import CropParams, check_crops_folder, write_instance_crops
from bopdist_eval.evaluate.distribution import DistributionParams, score_distribution
from bopdist_eval.evaluate.records import write_instance_records
from bopdist_eval.evaluate.targets import target_images
from bopdist_eval.gt import GT_CHOICES, gt_source
from bopdist_eval.io import (DataFileError, DataFileWarning, atomic_write_json, read_json,
                             remove_stale_temporaries)

#: The files ``bopdist eval`` writes into its output folder (config.json first), and its cache folder.
EVAL_OUTPUTS = ("predictions.csv", "distrib.json", "single.json", "config.json", "timing.json", "instances.csv",
                "instances.npz")
CACHE_FOLDER = "cache"


@dataclass(frozen=True)
class EvalParams:
    """Harness parameters. box: the scene_gt_info box of the GT crops ("bbox_visib" or "bbox_obj");
    gt: the GT source the run is scored against (and the methods' ``context.gt``), one of
    :data:`bopdist_eval.gt.GT_CHOICES` ("auto": BOP-Distrib GT when every target scene has its
    scene_gt_distrib.json, else the global symmetries); distrib_root: folder of the scene folders holding scene_gt_distrib.json (``bopdist annotate
    --out``) when they are not in the split folder (e.g. a read-only dataset); gt_info_root: folder of
    the scene folders whose scene_gt_info.json gives the GT crop boxes (``bopdist gt-info --out``)
    when the split's own has none (the real T-LESS slice's holds visib_fract only); crops: the image
    crops kept for the report (OUT/crops/, :class:`~bopdist_eval.evaluate.crops.CropParams`)."""

    box: str = "bbox_visib"
    distrib_root: str | None = None
    gt_info_root: str | None = None
    distribution: DistributionParams = DistributionParams()
    gt: str = "auto"
    crops: CropParams = CropParams()

    def __post_init__(self):
        if self.box not in ("bbox_visib", "bbox_obj"):
            raise ValueError(f"box must be 'bbox_visib' or 'bbox_obj', got {self.box!r}")
        if self.gt not in GT_CHOICES:
            raise ValueError(f"gt must be one of {', '.join(GT_CHOICES)}, got {self.gt!r}")


@dataclass
class EvalSummary:
    out_dir: Path
    images: int
    images_cached: int
    hypotheses: int
    gt: str
    distrib: dict
    single: dict


def _gt_boxes(dataset: BopDataset, scene_id: int, key: str, gt_info_root: str | None = None) -> dict[int, list]:
    """Per image, the GT crop box of each GT instance (scene_gt order), from the split's
    scene_gt_info.json or gt_info_root's."""
    if gt_info_root is None:
        path = dataset.scene_path(scene_id) / "scene_gt_info.json"
        hint = (f" (render them: `bopdist gt-info --dataset {dataset.name} --split {dataset.split} --out DIR`, "
                "then pass --gt-info-root DIR)")
    else:
        path = Path(gt_info_root) / f"{scene_id:06d}" / "scene_gt_info.json"
        hint = ""
        if not path.exists():
            raise DataFileError(f"{path}: not found (run `bopdist gt-info --dataset {dataset.name} --split "
                                f"{dataset.split} --out {gt_info_root}`)")
    info = read_json(path)
    scene_gt = dataset.scene_gt(scene_id)
    boxes = {}
    for im, entries in info.items():
        try:
            boxes[int(im)] = [[int(v) for v in entry[key]] for entry in entries]
            if any(len(box) != 4 for box in boxes[int(im)]):
                raise ValueError
        except (KeyError, TypeError, ValueError):
            raise DataFileError(f"{path}: image {im}: every entry needs {key} (4 integers) for GT crops{hint}") from None
        expected = len(scene_gt.get(int(im), []))
        if len(entries) != expected:
            raise DataFileError(f"{path}: image {im} has {len(entries)} entries, scene_gt.json {expected}")
    return boxes


def is_run_config(content) -> bool:
    """Whether ``content`` (a parsed config.json) is the config.json of a ``bopdist eval`` run."""
    return isinstance(content, dict) and {"method", "method_config", "dataset", "split", "harness"} <= set(content)


def check_run_folder(out_dir: str | os.PathLike) -> None:
    """Refuse an output folder holding files an eval run would replace that no eval run wrote.

    A run writes its config.json before anything else (and never removes it), so a folder is an
    eval run's, killed or finished, with or without a manifest (runs from before it), when its
    config.json is one (:func:`is_run_config`; whether it is *this* run's is decided by
    :func:`run_evaluation`). Elsewhere an existing predictions.csv, distrib.json, single.json,
    timing.json, cache/, crops/ or config.json is someone else's: DataFileError
    ``OUT/NAME: an existing file that bopdist eval did not write (OUT has no eval config.json); not replaced``.
    """
    out_dir = Path(out_dir)
    config_path = out_dir / "config.json"
    if config_path.is_file():
        try:
            content = read_json(config_path)
        except DataFileError:
            content = None
        if is_run_config(content):
            return
        raise DataFileError(f"{config_path}: not the config.json of a bopdist eval run: not replaced; use another "
                            "--out")
    for name in (*EVAL_OUTPUTS, CACHE_FOLDER, CROPS_FOLDER):
        path = out_dir / name
        if path.exists():
            what = "folder" if path.is_dir() else "file"
            raise DataFileError(f"{path}: an existing {what} that bopdist eval did not write ({out_dir} holds no eval "
                                "config.json): not replaced; use another --out")


def _check_prediction(prediction: PosePrediction, weights: np.ndarray, where: str) -> None:
    """A method's output must be n finite poses (R rotations) with n scores and n weights (>= 0)."""
    n = len(prediction.R)
    arrays = {"R": (np.asarray(prediction.R), (n, 3, 3)), "t": (np.asarray(prediction.t), (n, 3)),
              "scores": (np.asarray(prediction.scores), (n,)), "weights": (np.asarray(weights), (n,))}
    for name, (array, shape) in arrays.items():
        if array.shape != shape:
            raise DataFileError(f"{where}: {name} has shape {array.shape}, expected {shape}")
        if not np.all(np.isfinite(array)):
            raise DataFileError(f"{where}: {name} has non-finite values")
    negative = np.flatnonzero(np.asarray(weights) < 0)
    if len(negative):
        raise DataFileError(f"{where}: weight {negative[0]} is negative ({float(np.asarray(weights)[negative[0]])!r})")
    bad = first_non_rotation(np.asarray(prediction.R, dtype=np.float64))
    if bad is not None:
        raise DataFileError(f"{where}: R {bad[0]} {bad[1]}")


def _predict_image(method: PoseDistributionMethod, dataset: BopDataset, image, boxes) -> dict:
    rgb = dataset.load_image(dataset.rgb_path(image.scene_id, image.im_id))
    if rgb.ndim == 2:
        rgb = np.repeat(rgb[..., None], 3, axis=2)
    K = dataset.camera_K(image.scene_id, image.im_id)
    rows, stages, crops = [], {}, []
    for gt in image.gts:
        if not image.valid[gt.gt_id]:
            continue
        request = CropRequest(image.scene_id, image.im_id, gt.obj_id, gt.gt_id, tuple(boxes[gt.gt_id]), "gt", K,
                              rgb[..., :3])
        start = time.perf_counter()
        prediction = method.predict(request)
        seconds = time.perf_counter() - start
        crops.append(seconds)
        for stage, value in prediction.timing.items():
            stages[stage] = stages.get(stage, 0.0) + float(value)
        n = len(prediction.R)
        weights = prediction.weights if prediction.weights is not None else np.ones(n)
        _check_prediction(prediction, weights, f"{method.name}: scene {image.scene_id}, image {image.im_id}, "
                                               f"instance {gt.gt_id}")
        for k in range(n):
            rows.append({"obj_id": gt.obj_id, "inst_id": gt.gt_id, "score": float(prediction.scores[k]),
                         "weight": float(weights[k]), "R": np.asarray(prediction.R[k], float).ravel().tolist(),
                         "t": np.asarray(prediction.t[k], float).ravel().tolist()})
    return {"scene_id": image.scene_id, "im_id": image.im_id, "rows": rows, "time": float(sum(crops)),
            "crop_seconds": crops, "stages": stages}


def _finite_numbers(value, count: int | None = None) -> bool:
    """A JSON list of finite numbers (of ``count`` of them when given)."""
    return (isinstance(value, list) and (count is None or len(value) == count)
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value))


def record_problem(record, image) -> str | None:
    """Why a cache record cannot stand for ``image``'s predictions (None: it can).

    A record (what :func:`_predict_image` returns, as JSON) holds scene_id and im_id (the image's),
    rows (obj_id and inst_id of a valid GT of the image, finite score, weight >= 0, R of 9 finite
    numbers that make a rotation and t of 3 finite numbers), time, crop_seconds (one per valid GT)
    and stages (stage -> seconds).
    """
    if not isinstance(record, dict):
        return f"expected a JSON object, found {type(record).__name__}"
    missing = [key for key in ("scene_id", "im_id", "rows", "time", "crop_seconds", "stages") if key not in record]
    if missing:
        return f"no {', '.join(missing)}"
    if (record["scene_id"], record["im_id"]) != (image.scene_id, image.im_id):
        return f"holds scene {record['scene_id']!r}, image {record['im_id']!r}"
    if not _finite_numbers([record["time"]]) or not _finite_numbers(record["crop_seconds"], int(image.valid.sum())):
        return "time or crop_seconds malformed (one time per target instance)"
    if not isinstance(record["stages"], dict) or not _finite_numbers(list(record["stages"].values())):
        return "stages malformed"
    instances = {(gt.gt_id, gt.obj_id) for gt in image.gts if image.valid[gt.gt_id]}
    if not isinstance(record["rows"], list):
        return "rows malformed"
    for index, row in enumerate(record["rows"]):
        if not isinstance(row, dict) or not (
                (row.get("inst_id"), row.get("obj_id")) in instances
                and _finite_numbers([row.get("score"), row.get("weight")])
                and _finite_numbers(row.get("R"), 9) and _finite_numbers(row.get("t"), 3)):
            return f"row {index} malformed (obj_id and inst_id of a target instance, finite score, weight, R[9], t[3])"
        if row["weight"] < 0:
            return f"row {index}: negative weight {row['weight']!r}"
    if record["rows"]:
        bad = first_non_rotation(np.array([row["R"] for row in record["rows"]], dtype=np.float64).reshape(-1, 3, 3))
        if bad is not None:
            return f"row {bad[0]}: R {bad[1]}"
    return None


def cached_record(path: Path, image) -> dict | None:
    """The cache record of ``image`` at ``path``, or None (with a DataFileWarning) when it cannot be used."""
    try:
        record = read_json(path)
    except DataFileError as error:  # names the file (and line)
        problem = str(error)
    except OSError as error:
        problem = f"{path}: {error.strerror}"
    else:
        problem = record_problem(record, image)
        if problem is None:
            return record
        problem = f"{path}: {problem}"
    warnings.warn(f"{problem}: unusable cache entry, the image is predicted again", DataFileWarning, stacklevel=2)
    return None


def _results(records: list[dict], name: str) -> PoseResults:
    rows = [(r["scene_id"], r["im_id"], r["time"], row) for r in records for row in r["rows"]]
    if not rows:
        empty = np.zeros(0)
        return PoseResults.from_arrays(empty.astype(int), empty.astype(int), empty.astype(int), empty,
                                       np.zeros((0, 3, 3)), np.zeros((0, 3)), empty, inst_id=empty.astype(int),
                                       weight=empty, name=name)
    return PoseResults.from_arrays(
        np.array([s for s, _, _, _ in rows]), np.array([i for _, i, _, _ in rows]),
        np.array([row["obj_id"] for *_, row in rows]), np.array([row["score"] for *_, row in rows]),
        np.array([row["R"] for *_, row in rows]).reshape(-1, 3, 3), np.array([row["t"] for *_, row in rows]),
        np.array([t for _, _, t, _ in rows]), inst_id=np.array([row["inst_id"] for *_, row in rows]),
        weight=np.array([row["weight"] for *_, row in rows]), name=name)


def run_evaluation(method: PoseDistributionMethod, dataset: BopDataset, out_dir: str | os.PathLike,
                   params: EvalParams = EvalParams(), progress: bool = True) -> EvalSummary:
    """Predict every target instance, write the outputs of the module docstring, score both protocols."""
    from tqdm import tqdm

    out_dir = Path(out_dir)
    harness = json.loads(json.dumps(asdict(params)))
    if harness["gt_info_root"] is None:  # absent when unused: runs from before the option still resume
        del harness["gt_info_root"]
    if harness["gt"] == "auto":  # the same: runs from before the option still resume
        del harness["gt"]
    if params.crops == CropParams():  # the same
        del harness["crops"]
    gt = gt_source(dataset, params.gt, params.distrib_root)
    setup = getattr(method, "setup", None)
    if callable(setup):  # a method with nothing to set up may leave it out
        setup(MethodContext(dataset, gt, None if params.distrib_root is None else Path(params.distrib_root),
                            None if params.gt_info_root is None else Path(params.gt_info_root), params.box))
    config = {"method": method.name, "method_config": method.config(), "dataset": dataset.name,
              "split": dataset.split, "bop_path": str(dataset.root), "model_type": dataset.model_type,
              "harness": harness}
    config_path = out_dir / "config.json"
    check_run_folder(out_dir)
    check_crops_folder(out_dir)
    if config_path.exists() and read_json(config_path) != config:
        raise DataFileError(f"{config_path}: this folder holds a run with another configuration; "
                            "use another --out or delete it")
    images = target_images(dataset, params.distribution.visib_gt_min)
    # The boxes first: a run refused for its input leaves no config.json behind to block the fixed rerun.
    boxes = {s: _gt_boxes(dataset, s, params.box, params.gt_info_root) for s in sorted({i.scene_id for i in images})}
    for name in EVAL_OUTPUTS:  # what a killed run left mid-write (only the temporaries of its own files)
        remove_stale_temporaries(out_dir / name)
    atomic_write_json(config_path, config)
    cache = out_dir / CACHE_FOLDER
    remove_stale_temporaries(cache, every_file=True)
    records, cached = [], 0
    for image in tqdm(images, desc=f"eval {method.name}", unit="img", disable=not progress):
        path = cache / f"{image.scene_id:06d}_{image.im_id:06d}.json"
        record = cached_record(path, image) if path.exists() else None
        if record is not None:
            records.append(record)
            cached += 1
            continue
        record = _predict_image(method, dataset, image, boxes[image.scene_id][image.im_id])
        atomic_write_json(path, record, indent=None)
        records.append(record)

    name = f"{method.name}_{dataset.name}-{dataset.split}"
    results = _results(records, name)
    write_results(out_dir / "predictions.csv", results, distribution=True)
    crop_seconds = [s for r in records for s in r["crop_seconds"]]
    stages: dict[str, float] = {}
    for record in records:
        for stage, value in record["stages"].items():
            stages[stage] = stages.get(stage, 0.0) + value
    atomic_write_json(out_dir / "timing.json", {
        "crops": len(crop_seconds), "seconds_total": float(sum(crop_seconds)),
        "seconds_per_crop": float(np.mean(crop_seconds)) if crop_seconds else 0.0, "stages_total": stages,
        "stages_per_crop": {k: v / max(1, len(crop_seconds)) for k, v in stages.items()}})

    distrib_score = score_distribution(results, dataset, gt, params.distribution, images)
    distrib = distrib_score.to_dict()
    atomic_write_json(out_dir / "distrib.json", distrib)
    single_score = score_bop19(results.select(_best_mask(results)), dataset, gt)
    single = single_score.to_dict()
    atomic_write_json(out_dir / "single.json", single)
    write_instance_records(out_dir, distrib_score, results, dataset, gt, single_score)
    # The crops of the instances the report draws, picked from the records just written.
    write_instance_crops(out_dir, dataset, read_instance_records(out_dir).table, boxes, params.crops,
                         params.gt_info_root, params.box)
    return EvalSummary(out_dir, len(images), cached, len(results.R), gt.name, distrib, single)


def _best_mask(results: PoseResults) -> np.ndarray:
    """(N,) bool: the best-scored hypothesis of each (scene, image, instance) (ties: the first row)."""
    keys = np.stack([results.scene_id, results.im_id, results.inst_id], axis=1)
    order = np.lexsort((np.arange(len(keys)), -results.score, keys[:, 2], keys[:, 1], keys[:, 0]))
    first = np.ones(len(order), dtype=bool)
    first[1:] = np.any(keys[order][1:] != keys[order][:-1], axis=1)
    mask = np.zeros(len(keys), dtype=bool)
    mask[order[first]] = True
    return mask
