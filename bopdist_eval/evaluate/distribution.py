"""Distribution evaluation (SPEC §6): precision and recall of predicted pose sets under MSD and MPD.

Per target instance k with GT set G_k and predicted set P_k:
``Precision_k(θ) = mean_j [min_i d(P_j, G_i) < θ]``, ``Recall_k(θ) = mean_i [min_j d(P_j, G_i) < θ]``,
averaged over the thresholds, then over all target instances (pooled) and per object.

:func:`score_distribution` returns the per-instance records with the pooled numbers
(:class:`InstanceScore`: the curves, visibility, the rows of the hypotheses): ``bopdist eval``
writes them beside distrib.json (:mod:`bopdist_eval.evaluate.records`), so nothing downstream
scores a run again.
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
from bopdist_eval.evaluate.targets import (UNCHECKED, TargetImage, inst_id_problems, target_images,
                                           target_rows_issues)
from bopdist_eval.metrics.distribution import curves_from_bins, rank_score
from bopdist_eval.metrics.matching import MSPD_THRESHOLDS, MSSD_THRESHOLDS
from bopdist_eval.metrics.pose_distances import NearestBins, Normalise, PairCounts, PoseDistance, PoseSet

#: The distances of the protocol, in the order they are computed (and pose_pairs lists them).
METRICS = ("msd", "mpd")


@dataclass(frozen=True)
class DistributionParams:
    """msd_thresholds: on MSD / diameter; mpd_thresholds: on MPD * 640 / image width.

    weighted: weight each hypothesis's contribution to precision by its ``weight`` column.
    visib_gt_min: target-instance selection, as in the BOP'19 protocol (-1: inst_count most visible).
    rank_rule: the named rule ranking methods, "mean4" = mean of P_MPD, R_MPD, P_MSD, R_MSD.
    """

    msd_thresholds: tuple[float, ...] = MSSD_THRESHOLDS
    mpd_thresholds: tuple[float, ...] = MSPD_THRESHOLDS
    weighted: bool = False
    visib_gt_min: float = -1.0
    rank_rule: str = "mean4"

    def __post_init__(self):
        for name in ("msd_thresholds", "mpd_thresholds"):
            values = getattr(self, name)
            if len(values) == 0 or any(b <= a for a, b in zip(values, values[1:])):
                raise ValueError(f"{name} must be a non-empty increasing sequence, got {values}")


@dataclass(frozen=True, eq=False)
class InstanceScore:
    """One target instance: ids, |P_k| (predictions) and |G_k| (gt_poses), the precision and
    recall per threshold of each distance, the GT's visib_fract and the rows of the results
    holding its hypotheses (``rows`` (predictions,), in file order)."""

    scene_id: int
    im_id: int
    gt_id: int
    obj_id: int
    predictions: int
    gt_poses: int
    curves: dict[str, tuple[np.ndarray, np.ndarray]]  # metric -> (precision (T,), recall (T,))
    visib_fract: float = float("nan")
    rows: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


@dataclass(frozen=True)
class DistributionScore:
    """The distribution scores of one results file. pairs: metric -> pose pairs looked at (all
    instances); extra: more output keys, e.g. "bop_gt": the score under BOP GT (frozen: a
    score with more keys is a new one, ``dataclasses.replace(score, extra={...})``)."""

    name: str
    gt: str
    params: DistributionParams
    instances: list[InstanceScore]
    ignored_hypotheses: int = 0
    skipped_rows: int = 0
    issues: list[str] = field(default_factory=list)
    seconds: float = 0.0
    pairs: dict[str, PairCounts] = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    def thresholds(self, metric: str) -> tuple[float, ...]:
        return self.params.msd_thresholds if metric == "msd" else self.params.mpd_thresholds

    def curve(self, metric: str) -> tuple[np.ndarray, np.ndarray]:
        """Pooled precision and recall per threshold: means over instances, (T,) each."""
        if not self.instances:
            zeros = np.zeros(len(self.thresholds(metric)))
            return zeros, zeros.copy()
        precision = np.mean([i.curves[metric][0] for i in self.instances], axis=0)
        recall = np.mean([i.curves[metric][1] for i in self.instances], axis=0)
        return precision, recall

    def P(self, metric: str) -> float:
        return float(self.curve(metric)[0].mean())

    def R(self, metric: str) -> float:
        return float(self.curve(metric)[1].mean())

    @property
    def rank_score(self) -> float:
        """The value methods are ranked by (SPEC §6, the rule ``params.rank_rule``)."""
        return rank_score(self.P("mpd"), self.R("mpd"), self.P("msd"), self.R("msd"), self.params.rank_rule)

    def per_object(self) -> pd.DataFrame:
        """Mean P and R per object for both distances."""
        by_object = defaultdict(list)
        for instance in self.instances:
            by_object[instance.obj_id].append(instance)
        rows = []
        for obj_id in sorted(by_object):
            items = by_object[obj_id]
            row = {"obj_id": obj_id, "instances": len(items)}
            for metric in ("mpd", "msd"):
                row[f"P_{metric.upper()}"] = float(np.mean([i.curves[metric][0].mean() for i in items]))
                row[f"R_{metric.upper()}"] = float(np.mean([i.curves[metric][1].mean() for i in items]))
            rows.append(row)
        return pd.DataFrame(rows, columns=["obj_id", "instances", "P_MPD", "R_MPD", "P_MSD", "R_MSD"])

    def per_instance(self) -> pd.DataFrame:
        rows = []
        for i in self.instances:
            rows.append({"scene_id": i.scene_id, "im_id": i.im_id, "gt_id": i.gt_id, "obj_id": i.obj_id,
                         "predictions": i.predictions, "gt_poses": i.gt_poses,
                         **{f"{k}_{m.upper()}": float(v.mean()) for m, (p, r) in i.curves.items()
                            for k, v in (("P", p), ("R", r))}})
        return pd.DataFrame(rows)

    def to_dict(self) -> dict:
        out = {}
        for metric in ("mpd", "msd"):
            precision, recall = self.curve(metric)
            out[metric] = {"thresholds": list(self.thresholds(metric)), "precision": precision.tolist(),
                           "recall": recall.tolist(), "P": float(precision.mean()), "R": float(recall.mean())}
        out.update({
            "instances": len(self.instances), "rank_score": self.rank_score, "rank_rule": self.params.rank_rule,
            "gt": self.gt, "weighted": self.params.weighted, "ignored_hypotheses": self.ignored_hypotheses,
            "skipped_rows": self.skipped_rows, "issues": self.issues, "seconds": self.seconds,
            "pose_pairs": {f"{metric}_{kind}": getattr(counts, kind) for metric, counts in self.pairs.items()
                           for kind in ("bounded", "hull", "exact")},
            "per_object": {int(r.obj_id): {"instances": int(r.instances), "P_MPD": r.P_MPD, "R_MPD": r.R_MPD,
                                           "P_MSD": r.P_MSD, "R_MSD": r.R_MSD}
                           for r in self.per_object().itertuples()},
        })
        out.update(self.extra)
        return out


def instance_curves(predictions: PoseSet, gt_set: PoseSet, geometry, K: np.ndarray, width_factor: float,
                    params: DistributionParams = DistributionParams(), weights: np.ndarray | None = None
                    ) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], dict[str, PairCounts]]:
    """Precision and recall curves of one instance under MSD and MPD, and the pose pairs each
    distance looked at: ({metric: (P (T,), R (T,))}, {metric: PairCounts}).

    predictions: (n poses), gt_set: (m poses) of one object with ``geometry``; K: (3, 3);
    width_factor: 640 / image width.
    """
    curves, pairs = {}, {}
    for metric in METRICS:
        thresholds = params.msd_thresholds if metric == "msd" else params.mpd_thresholds
        distance = PoseDistance(metric, geometry, K if metric == "mpd" else None)
        normalise = Normalise(geometry.diameter, divide=True) if metric == "msd" else Normalise(width_factor)
        prediction_bins, gt_bins, pairs[metric] = NearestBins(distance, thresholds, normalise)(predictions, gt_set)
        curves[metric] = curves_from_bins(prediction_bins, gt_bins, len(thresholds), weights)
    return curves, pairs


def _assign_to_instances(results: PoseResults, rows: np.ndarray, gts, gt_sets, geometry) -> np.ndarray:
    """gt_id per hypothesis: its ``inst_id`` when given, else the instance whose G_k is nearest (MSD)."""
    if results.has_inst_id:
        return results.inst_id[rows]
    if len(gts) == 1:
        return np.full(len(rows), gts[0].gt_id)
    gt_all = PoseSet(np.concatenate([s.R for s in gt_sets]), np.concatenate([s.t for s in gt_sets]))
    groups = np.repeat(np.arange(len(gts)), [len(s) for s in gt_sets])
    matrix, _ = PoseDistance("msd", geometry).pruned_matrix(
        PoseSet(results.R[rows], results.t[rows]), gt_all, np.inf, column_groups=groups)
    nearest = np.stack([matrix[:, groups == g].min(axis=1) for g in range(len(gts))], axis=1)
    return np.array([g.gt_id for g in gts])[np.argmin(nearest, axis=1)]


def score_distribution(results: PoseResults, dataset: BopDataset, gt_source: GTSource | None = None,
                       params: DistributionParams = DistributionParams(),
                       images: list[TargetImage] | None = None, target_problem=UNCHECKED) -> DistributionScore:
    """Precision/recall under MSD and MPD of a distribution results file (SPEC §6), with the
    records of every target instance (:class:`InstanceScore`).

    target_problem: :func:`~bopdist_eval.evaluate.targets.check_target_rows`'s answer for these
    results when the caller has it (recorded in ``issues``; default: computed here)."""
    start = time.perf_counter()
    gt_source = GlobalSymmetryGT(dataset) if gt_source is None else gt_source
    images = target_images(dataset, params.visib_gt_min) if images is None else images
    by_image_object = defaultdict(list)
    for row, key in enumerate(zip(results.scene_id.tolist(), results.im_id.tolist(), results.obj_id.tolist())):
        by_image_object[key].append(row)
    width_factor = 640.0 / dataset.image_width
    instances, ignored, pairs, weightless = [], 0, {}, []
    for image in images:
        K = dataset.camera_K(image.scene_id, image.im_id)
        for obj_id in image.inst_counts:
            gts = [g for g in image.gts if g.obj_id == obj_id]
            rows = np.asarray(by_image_object.get((image.scene_id, image.im_id, obj_id), []), dtype=np.int64)
            geometry = dataset.geometry(obj_id)
            gt_sets = [gt_source.poses(g) for g in gts]
            owner = _assign_to_instances(results, rows, gts, gt_sets, geometry) if len(rows) else rows
            valid_ids = {g.gt_id for g in gts if image.valid[g.gt_id]}
            ignored += int(np.sum(~np.isin(owner, list(valid_ids))))
            for gt, gt_set in zip(gts, gt_sets):
                if not image.valid[gt.gt_id]:
                    continue
                mine = rows[owner == gt.gt_id]
                predictions = PoseSet(results.R[mine], results.t[mine])
                weights = results.weight[mine] if params.weighted else None
                if weights is not None and len(mine) and not weights.any():
                    weightless.append(f"scene {image.scene_id} image {image.im_id} gt {gt.gt_id}")
                curves, counts = instance_curves(predictions, gt_set, geometry, K, width_factor, params, weights)
                for metric, count in counts.items():
                    pairs[metric] = pairs.get(metric, PairCounts()) + count
                instances.append(InstanceScore(image.scene_id, image.im_id, gt.gt_id, obj_id, len(mine),
                                               len(gt_set), curves, float(gt.visib_fract), mine))
    issues = [str(i) for i in results.issues]
    issues += target_rows_issues(results, dataset, target_problem) + inst_id_problems(results, images)
    if weightless:
        shown = ", ".join(weightless[:5]) + (f", ... ({len(weightless)} in all)" if len(weightless) > 5 else "")
        issues.append(f"{results.path or results.name}: weighted precision: the hypotheses of "
                      f"{len(weightless)} target instance(s) all have weight 0, their precision counts as 0 "
                      f"({shown})")
    return DistributionScore(name=results.name, gt=gt_source.name, params=params, instances=instances,
                             ignored_hypotheses=ignored, skipped_rows=results.skipped_rows,
                             issues=issues, seconds=time.perf_counter() - start, pairs=pairs)
