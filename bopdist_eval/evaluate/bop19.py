"""BOP'19 single-pose protocol (SPEC §4): per image matching -> accumulate -> summarise.

The GT side is pluggable (:mod:`bopdist_eval.gt`): global symmetries give the BOP numbers
(MSSD/MSPD), per-instance GT distributions give the BOP-Distrib ones. The score keeps the errors
it matched (:attr:`Bop19Score.errors`), so that a run's records take them from it
(:meth:`Bop19Score.instance_errors`) rather than computing them again.
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from bopdist_eval.data.datasets import BopDataset
from bopdist_eval.data.results import PoseResults
from bopdist_eval.gt import GlobalSymmetryGT, GTSource
from bopdist_eval.evaluate.pose_errors import raw_error_matrices
from bopdist_eval.evaluate.targets import UNCHECKED, TargetImage, target_images, target_rows_issues
from bopdist_eval.metrics.matching import MSPD_THRESHOLDS, MSSD_THRESHOLDS, matched_counts, recall

@dataclass(frozen=True)
class Bop19Params:
    """Parameters of the BOP'19 protocol, reference defaults.

    visib_gt_min: -1 keeps the ``inst_count`` most visible GTs per target (BOP'19); a value
        >= 0 keeps targeted GTs at least that visible instead.
    """

    mssd_thresholds: tuple[float, ...] = MSSD_THRESHOLDS
    mspd_thresholds: tuple[float, ...] = MSPD_THRESHOLDS
    visib_gt_min: float = -1.0
    metrics: tuple[str, ...] = ("mssd", "mspd")

    def thresholds(self, metric: str) -> tuple[float, ...]:
        return self.mssd_thresholds if metric == "mssd" else self.mspd_thresholds


@dataclass(frozen=True, eq=False)
class ImageObjectErrors:
    """Errors of the selected estimates of one (image, object) against its GTs of that object.

    est_inst_ids: (E,) the GT instance each estimate was made for (its ``inst_id``; -1 when the
    results have none)."""

    scene_id: int
    im_id: int
    obj_id: int
    est_rows: np.ndarray  # (E,) rows of the results, decreasing score
    gt_ids: np.ndarray  # (G,) gt_ids of this object in the image
    valid: np.ndarray  # (G,) bool
    errors: dict[str, np.ndarray]  # metric -> (E, G) normalised errors (inf: proven above every threshold)
    est_inst_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


@dataclass(frozen=True)
class MetricScore:
    metric: str
    thresholds: list[float]
    recalls: list[float]
    AR: float
    targets_count: int
    gt_count: int
    tp_counts: list[int]
    per_object: pd.DataFrame
    per_scene: pd.DataFrame

    def to_dict(self) -> dict:
        return {
            "thresholds": self.thresholds, "recalls": self.recalls, "AR": self.AR,
            "targets_count": self.targets_count, "gt_count": self.gt_count, "tp_counts": self.tp_counts,
            "obj_recalls": {int(r.obj_id): float(r.AR) for r in self.per_object.itertuples()},
            "scene_recalls": {int(r.scene_id): float(r.AR) for r in self.per_scene.itertuples()},
        }


@dataclass(frozen=True)
class Bop19Score:
    """Scores of one results file. ``metrics`` maps "mssd"/"mspd" to :class:`MetricScore`;
    ``errors``: the matched errors of every (image, object) (:func:`compute_errors`); ``extra``:
    more output keys, e.g. "bop_gt": the score under BOP GT (frozen: a score with more keys is a
    new one, ``dataclasses.replace(score, extra={...})``)."""

    name: str
    gt: str
    metrics: dict[str, MetricScore]
    skipped_rows: int = 0
    issues: list[str] = field(default_factory=list)
    seconds: float = 0.0
    extra: dict = field(default_factory=dict)
    errors: tuple[ImageObjectErrors, ...] = ()
    params: Bop19Params = Bop19Params()

    @property
    def AR(self) -> float:
        """Mean of the metrics' AR (BOP's AR for T-LESS also averages VSD, not computed here)."""
        return float(np.mean([m.AR for m in self.metrics.values()]))

    def to_dict(self) -> dict:
        out = {name: m.to_dict() for name, m in self.metrics.items()}
        out.update({"AR": self.AR, "gt": self.gt, "skipped_rows": self.skipped_rows,
                    "issues": self.issues, "seconds": self.seconds})
        out.update(self.extra)
        return out

    def instance_errors(self) -> dict[tuple[int, int, int], dict[str, float]]:
        """{(scene_id, im_id, gt_id): {metric: error}}: the error of the best-scored estimate made
        for each GT instance (its ``inst_id``) against that instance, as the matching saw it; a value
        that is not below the metric's largest threshold is only a bound and is given as inf. Only
        instances with such an estimate (among the ``inst_count`` best of its object) appear."""
        out: dict[tuple[int, int, int], dict[str, float]] = {}
        for item in self.errors:
            column = {int(gt_id): index for index, gt_id in enumerate(item.gt_ids)}
            for row, inst_id in enumerate(item.est_inst_ids.tolist()):
                key = (item.scene_id, item.im_id, inst_id)
                if inst_id not in column or key in out:  # est_rows: best score first
                    continue
                values = {}
                for metric, errors in item.errors.items():
                    value = float(errors[row, column[inst_id]])
                    values[metric] = value if value < max(self.params.thresholds(metric)) else float("inf")
                out[key] = values
        return out

    def summary(self) -> pd.DataFrame:
        """Recall per threshold, one column pair per metric, and a last row with the AR."""
        columns = {}
        for name, m in self.metrics.items():
            columns[f"threshold_{name.upper()}"] = [f"{th:g}" for th in m.thresholds] + ["AR"]
            columns[f"recall_{name.upper()}"] = list(m.recalls) + [m.AR]
        return pd.DataFrame(columns)


def _group_rows(results: PoseResults) -> dict[tuple[int, int, int], np.ndarray]:
    """Rows per (scene, image, object), each in decreasing score order (file order on ties)."""
    groups: dict[tuple[int, int, int], list[int]] = defaultdict(list)
    for row, key in enumerate(zip(results.scene_id.tolist(), results.im_id.tolist(), results.obj_id.tolist())):
        groups[key].append(row)
    ordered = {}
    for key, rows in groups.items():
        rows = np.asarray(rows)
        ordered[key] = rows[np.argsort(-results.score[rows], kind="stable")]
    return ordered


def compute_errors(results: PoseResults, dataset: BopDataset, gt_source: GTSource,
                   params: Bop19Params = Bop19Params(), images: list[TargetImage] | None = None
                   ) -> list[ImageObjectErrors]:
    """Errors of the top ``inst_count`` estimates of every target against the GTs of its object
    (all targets of one object in one batched pass: :func:`~bopdist_eval.evaluate.pose_errors.raw_error_matrices`)."""
    images = target_images(dataset, params.visib_gt_min) if images is None else images
    rows_by_key = _group_rows(results)
    width_factor = 640.0 / dataset.image_width
    targets = []  # (scene_id, im_id, estimate rows, GTs) in target order, and each one's image
    owners = []
    for image in images:
        for obj_id, inst_count in image.inst_counts.items():
            rows = rows_by_key.get((image.scene_id, image.im_id, obj_id), np.empty(0, dtype=np.int64))[:inst_count]
            targets.append((image.scene_id, image.im_id, rows, [g for g in image.gts if g.obj_id == obj_id]))
            owners.append((image, obj_id))

    def cutoff(metric: str, diameter: float) -> float:
        largest = max(params.thresholds(metric))
        return largest * diameter if metric == "mssd" else largest / width_factor

    raw = raw_error_matrices(results, dataset, gt_source, targets, tuple(params.metrics), cutoff)
    out = []
    for (image, obj_id), (_, _, rows, gts), values in zip(owners, targets, raw):
        diameter = dataset.geometry(obj_id).diameter if len(rows) and len(gts) else 1.0
        errors = {m: values[m] / diameter if m == "mssd" else width_factor * values[m] for m in params.metrics}
        gt_ids = np.array([g.gt_id for g in gts], dtype=np.int64)
        valid = image.valid[gt_ids] if len(gt_ids) else np.zeros(0, dtype=bool)
        inst_ids = results.inst_id[rows] if results.has_inst_id else np.full(len(rows), -1, dtype=np.int64)
        out.append(ImageObjectErrors(image.scene_id, image.im_id, obj_id, rows, gt_ids, valid, errors, inst_ids))
    return out


def score_errors(errors: list[ImageObjectErrors], images: list[TargetImage],
                 params: Bop19Params) -> dict[str, MetricScore]:
    """Greedy matching per threshold, then pooled, per-object and per-scene recalls: {metric: MetricScore}."""
    gt_count = sum(len(image.gts) for image in images)
    metrics = {}
    for metric in params.metrics:
        thresholds = list(params.thresholds(metric))
        tp = defaultdict(lambda: np.zeros(len(thresholds), dtype=np.int64))
        targets = defaultdict(int)
        scene_tp = defaultdict(lambda: np.zeros(len(thresholds), dtype=np.int64))
        scene_targets = defaultdict(int)
        for item in errors:
            valid_count = int(item.valid.sum())
            targets[item.obj_id] += valid_count
            scene_targets[item.scene_id] += valid_count
            hits = matched_counts(item.errors[metric], item.valid, thresholds)
            tp[item.obj_id] += hits
            scene_tp[item.scene_id] += hits
        total_targets = sum(targets.values())
        tp_counts = np.sum([tp[o] for o in targets], axis=0) if targets else np.zeros(len(thresholds), dtype=np.int64)
        recalls = [recall(int(c), total_targets) for c in tp_counts]

        def table(key_name, counts, target_counts):
            rows = []
            for key in sorted(target_counts):
                r = [recall(int(c), target_counts[key]) for c in counts[key]]
                rows.append({key_name: key, "targets": target_counts[key], "AR": float(np.mean(r)),
                             **{f"{th:g}": v for th, v in zip(thresholds, r)}})
            return pd.DataFrame(rows, columns=[key_name, "targets", "AR"] + [f"{th:g}" for th in thresholds])

        metrics[metric] = MetricScore(
            metric, thresholds, recalls, float(np.mean(recalls)), total_targets, gt_count,
            [int(c) for c in tp_counts], table("obj_id", tp, targets), table("scene_id", scene_tp, scene_targets))
    return metrics


def score_bop19(results: PoseResults, dataset: BopDataset, gt_source: GTSource | None = None,
                params: Bop19Params = Bop19Params(), target_problem=UNCHECKED) -> Bop19Score:
    """Score one results file under the BOP'19 protocol (recalls per threshold, AR).

    target_problem: :func:`~bopdist_eval.evaluate.targets.check_target_rows`'s answer for these
    results when the caller has it (recorded in ``issues``; default: computed here)."""
    start = time.perf_counter()
    gt_source = GlobalSymmetryGT(dataset) if gt_source is None else gt_source
    images = target_images(dataset, params.visib_gt_min)
    errors = compute_errors(results, dataset, gt_source, params, images)
    metrics = score_errors(errors, images, params)
    issues = [str(issue) for issue in results.issues] + target_rows_issues(results, dataset, target_problem)
    return Bop19Score(name=results.name, gt=gt_source.name, metrics=metrics, skipped_rows=results.skipped_rows,
                      issues=issues, seconds=time.perf_counter() - start, errors=tuple(errors), params=params)
