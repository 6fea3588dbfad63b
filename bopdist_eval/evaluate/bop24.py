"""BOP'24 6D-detection protocol (SPEC §4b): per image matching -> accumulate -> summarise.

The numbers are those of the reference toolkit's ``scripts/eval_bop24_pose.py`` on the same inputs:

1. **Estimates**: each image keeps its 100 highest-scored rows (ties: file order), whatever their
   objects; of those, the rows of a target image (``test_targets_bop24.json``) for an object of
   that image's GT are evaluated, the others are not scored at all (no false positives).
2. **Errors** (:func:`compute_detection_errors`): per (image, object), every kept estimate
   against every GT instance of that object, MSSD (mm) and MSPD (px), min over the GT's symmetric
   copies; normalised per error type: ``mssd`` / diameter, ``mssd_mm`` in mm, ``mspd`` × 640 / width.
3. **Matching** (:func:`score_detections`), per error type and threshold θ: in each (image,
   object), estimates by decreasing score take the unmatched GT with the smallest error < θ. A
   GT instance visible less than ``visib_gt_min`` (0.1) is no target, and an estimate matched to
   one is dropped (neither a true nor a false positive).
4. **AP**: per object, its estimates over the whole dataset ranked by score give precision /
   recall; AP = COCO's 101-point interpolated area. An object's AP is the mean over the 10
   thresholds; the mAP of an error type the mean over the objects that have a target (an object
   without a visible GT instance is left out, its estimates included); ``bop24_mAP`` the mean of
   the MSSD and MSPD mAPs (``bop25_mAP`` = MSSD's, ``bop25_mAP_mm`` = MSSD-in-mm's).
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from bopdist_eval.data.datasets import BopDataset
from bopdist_eval.data.results import PoseResults, plural
from bopdist_eval.evaluate.pose_errors import raw_error_matrices
from bopdist_eval.evaluate.targets import (UNCHECKED, TargetImage, detection_images, detection_targets,
                                           target_rows_problem)
from bopdist_eval.gt import GlobalSymmetryGT, GTSource
from bopdist_eval.metrics.detection import (IGNORED, MSSD_MM_THRESHOLDS, RECALL_LEVELS, TRUE_POSITIVE,
                                            estimate_outcomes, interpolated_precision, match_estimates,
                                            precision_recall, rank_by_score, reference_gt_order, top_per_image)
from bopdist_eval.metrics.matching import MSPD_THRESHOLDS, MSSD_THRESHOLDS

#: The error types, in the reference's order ("mssd_mm": the MSSD errors against thresholds in mm).
ERROR_TYPES = ("mssd", "mssd_mm", "mspd")
#: How each error type's thresholds are read (for tables and figures).
THRESHOLD_UNITS = {"mssd": "× diameter", "mssd_mm": "mm", "mspd": "px × 640 / image width"}
#: The reference's per-image limit on estimates (200 for xyzibd, as its script sets).
DEFAULT_MAX_ESTIMATES = 100
_MAX_ESTIMATES_OF = {"xyzibd": 200}


@dataclass(frozen=True)
class Bop24Params:
    """Parameters of the BOP'24 6D-detection protocol, reference defaults.

    mssd_thresholds: on MSSD / diameter; mssd_mm_thresholds: on MSSD in mm; mspd_thresholds: on
    MSPD × 640 / image width. visib_gt_min: GT instances less visible are ignored.
    max_estimates_per_image: None = the reference's (100; 200 for xyzibd).
    """

    mssd_thresholds: tuple[float, ...] = MSSD_THRESHOLDS
    mssd_mm_thresholds: tuple[float, ...] = MSSD_MM_THRESHOLDS
    mspd_thresholds: tuple[float, ...] = MSPD_THRESHOLDS
    visib_gt_min: float = 0.1
    max_estimates_per_image: int | None = None

    def __post_init__(self):
        for name in ("mssd_thresholds", "mssd_mm_thresholds", "mspd_thresholds"):
            if len(getattr(self, name)) == 0:
                raise ValueError(f"{name} must not be empty")
        if self.max_estimates_per_image is not None and self.max_estimates_per_image < 1:
            raise ValueError(f"max_estimates_per_image must be at least 1, not {self.max_estimates_per_image}")

    def thresholds(self, error_type: str) -> tuple[float, ...]:
        return getattr(self, f"{error_type}_thresholds")

    def estimate_limit(self, dataset_name: str) -> int:
        if self.max_estimates_per_image is not None:
            return self.max_estimates_per_image
        return _MAX_ESTIMATES_OF.get(dataset_name, DEFAULT_MAX_ESTIMATES)


@dataclass(frozen=True, eq=False)
class ImageObjectDetections:
    """The evaluated estimates of one (image, object) and their errors against its GT instances.

    est_rows: (E,) rows of the results, decreasing score (ties: file order); gt_ids: (G,) every GT
    instance of the object in the image; counted: (G,) bool, visible enough to be a target;
    errors: {error type: (E, G)} in the unit of its thresholds (inf: proven above every threshold).
    """

    scene_id: int
    im_id: int
    obj_id: int
    est_rows: np.ndarray
    gt_ids: np.ndarray
    counted: np.ndarray
    errors: dict[str, np.ndarray]


@dataclass(frozen=True)
class DetectionScore:
    """One error type: per object (``obj_ids``, those with a target) and threshold, the AP and the
    counts behind it; ``precision``: (O, T, 101) the interpolated precision at
    :data:`~bopdist_eval.metrics.detection.RECALL_LEVELS` (the curve each AP is the mean of)."""

    error_type: str
    thresholds: list[float]
    obj_ids: list[int]
    targets: list[int]  # (O,) visible GT instances per object
    estimates: list[int]  # (O,) evaluated estimates per object
    ap: np.ndarray  # (O, T)
    precision: np.ndarray  # (O, T, 101)
    true_positives: np.ndarray  # (O, T)
    false_positives: np.ndarray  # (O, T)
    ignored: np.ndarray  # (O, T) estimates matched to an ignored (barely visible) GT instance

    @property
    def object_ap(self) -> np.ndarray:
        """(O,) each object's AP: the mean over the thresholds."""
        return np.array([np.mean(row) for row in self.ap]) if len(self.obj_ids) else np.zeros(0)

    @property
    def mAP(self) -> float:
        """Mean over the objects of their AP (0 when no object has a target)."""
        return float(np.mean(self.object_ap)) if len(self.obj_ids) else 0.0

    def to_dict(self) -> dict:
        objects = {}
        for index, obj_id in enumerate(self.obj_ids):
            objects[str(obj_id)] = {
                "AP": float(self.object_ap[index]), "targets": self.targets[index],
                "estimates": self.estimates[index], "AP_per_threshold": self.ap[index].tolist(),
                "true_positives": self.true_positives[index].tolist(),
                "false_positives": self.false_positives[index].tolist(),
                "ignored": self.ignored[index].tolist(),
                "precision": self.precision[index].tolist(),
            }
        return {"thresholds": self.thresholds, "threshold_unit": THRESHOLD_UNITS[self.error_type], "mAP": self.mAP,
                "obj_APs": {str(o): float(ap) for o, ap in zip(self.obj_ids, self.object_ap)},
                "recall_levels": RECALL_LEVELS.tolist(), "objects": objects}


@dataclass(frozen=True)
class Bop24Score:
    """Scores of one results file under the BOP'24 6D-detection protocol.

    ``metrics`` maps "mssd", "mssd_mm", "mspd" to :class:`DetectionScore`; ``average_time_per_image``:
    the mean over the file's images of their run time (-1 when some row has none, < 0);
    ``estimates``: how many rows were evaluated, and why the others were not."""

    name: str
    gt: str
    metrics: dict[str, DetectionScore]
    average_time_per_image: float
    estimates: dict[str, int] = field(default_factory=dict)
    skipped_rows: int = 0
    issues: list[str] = field(default_factory=list)
    seconds: float = 0.0
    errors: tuple[ImageObjectDetections, ...] = ()
    params: Bop24Params = Bop24Params()

    @property
    def mAP(self) -> float:
        """``bop24_mAP``: the mean of the MSSD and MSPD mAPs."""
        return float(np.mean([self.metrics["mssd"].mAP, self.metrics["mspd"].mAP]))

    def reference_scores(self) -> dict[str, float]:
        """The keys and values of the reference's ``scores_bop24.json``."""
        out = {f"bop24_mAP_{name}": self.metrics[name].mAP for name in ERROR_TYPES}
        out["bop24_mAP"] = self.mAP
        out["bop25_mAP"] = self.metrics["mssd"].mAP
        out["bop25_mAP_mm"] = self.metrics["mssd_mm"].mAP
        out["bop24_average_time_per_image"] = self.average_time_per_image
        return out

    def to_dict(self) -> dict:
        out: dict = {"protocol": "bop24", **self.reference_scores()}
        out.update({name: metric.to_dict() for name, metric in self.metrics.items()})
        out.update({"gt": self.gt, "visib_gt_min": self.params.visib_gt_min, "estimates": self.estimates,
                    "skipped_rows": self.skipped_rows, "issues": self.issues, "seconds": self.seconds})
        return out

    def summary(self) -> pd.DataFrame:
        """AP per threshold (mean over the objects), one column pair per error type; last row the mAP."""
        columns = {}
        for name, metric in self.metrics.items():
            label = name.upper().replace("_MM", "_mm")
            per_threshold = metric.ap.mean(axis=0) if len(metric.obj_ids) else np.zeros(len(metric.thresholds))
            columns[f"threshold_{label}"] = [f"{th:g}" for th in metric.thresholds] + ["mAP"]
            columns[f"AP_{label}"] = list(per_threshold) + [metric.mAP]
        return pd.DataFrame(columns)

    def per_object(self) -> pd.DataFrame:
        """One row per object: its targets, evaluated estimates and AP under each error type."""
        first = self.metrics["mssd"]
        table = pd.DataFrame({"obj_id": first.obj_ids, "targets": first.targets, "estimates": first.estimates})
        for name, metric in self.metrics.items():
            table[f"AP_{name.upper().replace('_MM', '_mm')}"] = metric.object_ap
        return table

    def per_object_thresholds(self) -> pd.DataFrame:
        """Long table: error type, object, threshold, targets, TP, FP, ignored and AP."""
        rows = []
        for name, metric in self.metrics.items():
            for index, obj_id in enumerate(metric.obj_ids):
                for column, threshold in enumerate(metric.thresholds):
                    rows.append({"metric": name.upper().replace("_MM", "_mm"), "obj_id": obj_id,
                                 "threshold": threshold, "targets": metric.targets[index],
                                 "estimates": metric.estimates[index],
                                 "true_positives": int(metric.true_positives[index, column]),
                                 "false_positives": int(metric.false_positives[index, column]),
                                 "ignored": int(metric.ignored[index, column]),
                                 "AP": float(metric.ap[index, column])})
        return pd.DataFrame(rows, columns=["metric", "obj_id", "threshold", "targets", "estimates", "true_positives",
                                           "false_positives", "ignored", "AP"])


# ----------------------------------------------------------------------------------------------
# 1. Estimates and run time


def kept_rows(results: PoseResults, limit: int) -> np.ndarray:
    """The rows the protocol keeps: each image's ``limit`` best (see
    :func:`~bopdist_eval.metrics.detection.top_per_image`), grouped by image, decreasing score."""
    if len(results) == 0:
        return np.zeros(0, dtype=np.int64)
    _, image_index = np.unique(np.stack([results.scene_id, results.im_id], axis=1), axis=0, return_inverse=True)
    return top_per_image(image_index.ravel(), results.score, limit)


def average_time_per_image(results: PoseResults, rows: np.ndarray) -> float:
    """Mean run time over the images of ``rows`` (:func:`kept_rows`, each image's best row first):
    the time of each image's best-scored row, -1 when any row's time is negative (unknown), as the
    reference (which also requires one time per image; the results reader warns otherwise)."""
    if len(rows) == 0:
        return -1.0
    if (results.time[rows] < 0).any():
        return -1.0
    keys = list(zip(results.scene_id[rows].tolist(), results.im_id[rows].tolist()))
    times: dict[tuple[int, int], float] = {}
    for key, value in zip(keys, results.time[rows].tolist()):
        times.setdefault(key, value)
    return float(np.mean(list(times.values())))


# ----------------------------------------------------------------------------------------------
# 2. Errors


def compute_detection_errors(results: PoseResults, rows: np.ndarray, dataset: BopDataset, gt_source: GTSource,
                             params: Bop24Params = Bop24Params(), images: list[TargetImage] | None = None
                             ) -> list[ImageObjectDetections]:
    """Errors of the kept ``rows`` of every target image's objects against all their GT instances,
    in target-image order (objects in the order the image's GT names them)."""
    images = detection_images(dataset, params.visib_gt_min) if images is None else images
    by_key: dict[tuple[int, int, int], list[int]] = defaultdict(list)
    for row, key in zip(rows.tolist(), zip(results.scene_id[rows].tolist(), results.im_id[rows].tolist(),
                                           results.obj_id[rows].tolist())):
        by_key[key].append(row)  # rows come best first per image, so per (image, object) too
    width_factor = 640.0 / dataset.image_width
    largest_mssd, largest_mssd_mm = max(params.mssd_thresholds), max(params.mssd_mm_thresholds)
    cutoff_mspd = max(params.mspd_thresholds) / width_factor

    def cutoff(metric: str, diameter: float) -> float:  # raw errors: one MSSD pass serves both MSSD types
        return max(largest_mssd * diameter, largest_mssd_mm) if metric == "mssd" else cutoff_mspd

    targets, owners = [], []
    for image in images:
        for obj_id in image.inst_counts:
            est_rows = np.asarray(by_key.get((image.scene_id, image.im_id, obj_id), []), dtype=np.int64)
            targets.append((image.scene_id, image.im_id, est_rows, [g for g in image.gts if g.obj_id == obj_id]))
            owners.append((image, obj_id))
    out = []
    for (image, obj_id), (_, _, est_rows, gts), raw in zip(
            owners, targets, raw_error_matrices(results, dataset, gt_source, targets, ("mssd", "mspd"), cutoff)):
        gt_ids = np.array([g.gt_id for g in gts], dtype=np.int64)
        diameter = dataset.geometry(obj_id).diameter if len(est_rows) else 1.0
        errors = {"mssd": raw["mssd"] / diameter, "mssd_mm": raw["mssd"], "mspd": width_factor * raw["mspd"]}
        out.append(ImageObjectDetections(image.scene_id, image.im_id, obj_id, est_rows, gt_ids,
                                         image.valid[gt_ids], errors))
    return out


# ----------------------------------------------------------------------------------------------
# 3.-4. Matching, precision/recall, AP


def score_detections(items: list[ImageObjectDetections], scores: np.ndarray,
                     params: Bop24Params = Bop24Params()) -> dict[str, DetectionScore]:
    """{error type: DetectionScore}: matching per (image, object) and threshold, then per object AP.

    scores: (N,) the results' score column (``items`` name rows of it)."""
    by_object: dict[int, list[ImageObjectDetections]] = defaultdict(list)
    for item in items:
        by_object[item.obj_id].append(item)
    obj_ids = sorted(o for o, group in by_object.items() if sum(int(i.counted.sum()) for i in group) > 0)
    gt_orders = [reference_gt_order(item.gt_ids) for item in items]
    out = {}
    for name in ERROR_TYPES:
        thresholds = [float(th) for th in params.thresholds(name)]
        # Per item: (T, E) the outcome of each estimate at each threshold.
        outcomes = [np.stack([estimate_outcomes(match_estimates(item.errors[name], th, order), item.counted)
                              for th in thresholds]) if len(item.est_rows) else np.zeros((len(thresholds), 0), np.int8)
                    for item, order in zip(items, gt_orders)]
        outcome_of = {id(item): outcome for item, outcome in zip(items, outcomes)}
        shape = (len(obj_ids), len(thresholds))
        ap, tp, fp, ignored = np.zeros(shape), *(np.zeros(shape, dtype=np.int64) for _ in range(3))
        precision = np.zeros((*shape, len(RECALL_LEVELS)))
        targets, estimates = [], []
        for o, obj_id in enumerate(obj_ids):
            group = by_object[obj_id]
            rows = np.concatenate([item.est_rows for item in group])
            outcome = np.concatenate([outcome_of[id(item)] for item in group], axis=1)  # (T, N), items' order
            ranked = outcome[:, rank_by_score(scores[rows])]
            count = sum(int(item.counted.sum()) for item in group)
            targets.append(count)
            estimates.append(len(rows))
            for t in range(len(thresholds)):
                kept = ranked[t][ranked[t] != IGNORED]
                curve_p, curve_r = precision_recall(kept == TRUE_POSITIVE, count)
                precision[o, t] = interpolated_precision(curve_p, curve_r)
                ap[o, t] = np.mean(precision[o, t])
                tp[o, t] = int((kept == TRUE_POSITIVE).sum())
                fp[o, t] = len(kept) - tp[o, t]
                ignored[o, t] = len(ranked[t]) - len(kept)
        out[name] = DetectionScore(name, thresholds, obj_ids, targets, estimates, ap, precision, tp, fp, ignored)
    return out


def score_bop24(results: PoseResults, dataset: BopDataset, gt_source: GTSource | None = None,
                params: Bop24Params = Bop24Params(), target_problem=UNCHECKED) -> Bop24Score:
    """Score one results file under the BOP'24 6D-detection protocol (``bop24_mAP`` and the rest).

    target_problem: :func:`~bopdist_eval.evaluate.targets.check_target_rows`'s answer for these
    results against :func:`~bopdist_eval.evaluate.targets.detection_targets` when the caller has it
    (recorded in ``issues``; default: computed here)."""
    start = time.perf_counter()
    gt_source = GlobalSymmetryGT(dataset) if gt_source is None else gt_source
    images = detection_images(dataset, params.visib_gt_min)
    limit = params.estimate_limit(dataset.name)
    rows = kept_rows(results, limit)
    items = compute_detection_errors(results, rows, dataset, gt_source, params, images)
    metrics = score_detections(items, results.score, params)
    evaluated = sum(len(item.est_rows) for item in items)
    estimates = {"rows": len(results), "over_limit": len(results) - len(rows),
                 "not_for_a_target_object": len(rows) - evaluated, "evaluated": evaluated}
    issues = [str(issue) for issue in results.issues]
    if target_problem is UNCHECKED:
        target_problem = target_rows_problem(results, detection_targets(images), f"{dataset.name}/{dataset.split}")
    if target_problem is not None:
        issues.append(target_problem)
    issues += _suspicious(results, metrics, estimates, limit, params.visib_gt_min)
    return Bop24Score(name=results.name, gt=gt_source.name, metrics=metrics,
                      average_time_per_image=average_time_per_image(results, rows), estimates=estimates,
                      skipped_rows=results.skipped_rows, issues=issues, seconds=time.perf_counter() - start,
                      errors=tuple(items), params=params)


def _suspicious(results: PoseResults, metrics: dict[str, DetectionScore], estimates: dict[str, int],
                limit: int, visib_gt_min: float) -> list[str]:
    """Warnings for numbers that are probably not what the submitter meant."""
    name = results.path or results.name or "results"
    out = []
    if estimates["over_limit"]:
        out.append(f"{name}: {plural(estimates['over_limit'], 'row')} beyond the {limit} best-scored of their image "
                   "not evaluated (BOP'24 keeps at most that many estimates per image)")
    matched = any(int(m.true_positives.sum() + m.ignored.sum()) for m in metrics.values())
    if estimates["evaluated"] and not matched:
        out.append(f"{name}: none of its {plural(estimates['evaluated'], 'evaluated estimate')} matches a GT "
                   "instance at any threshold (mAP 0): check the units (t in mm), the pose convention (model to "
                   "camera) and the object ids")
    if not metrics["mssd"].obj_ids:
        out.append(f"{name}: no target image has a GT instance with visib_fract >= {visib_gt_min:g}: "
                   "nothing to detect, every mAP is 0")
    return out
