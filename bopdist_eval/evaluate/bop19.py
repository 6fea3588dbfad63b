"""BOP'19 single-pose protocol (SPEC §4): per image matching -> accumulate -> summarise.

The GT side is pluggable (:mod:`bopdist_eval.gt`): global symmetries give the BOP numbers
(MSSD/MSPD), per-instance GT distributions give the BOP-Distrib ones. The score keeps the errors
it matched (:attr:`Bop19Score.errors`), so that a run's records take them from it
(:meth:`Bop19Score.instance_errors`) rather than computing them again.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from bopdist_eval.data.datasets import BopDataset
from bopdist_eval.data.results import PoseResults
from bopdist_eval.gt import GlobalSymmetryGT, GTSource
from bopdist_eval.evaluate.pose_errors import raw_error_matrices
from bopdist_eval.evaluate.targets import UNCHECKED, TargetImage, target_images, target_rows_issues
from bopdist_eval.io import DataFileWarning
from bopdist_eval.metrics.matching import MSPD_THRESHOLDS, MSSD_THRESHOLDS, matched_counts, recall
from bopdist_eval.metrics.vsd import VSD_DELTA, VSD_TAUS, VSD_THETAS

@dataclass(frozen=True)
class Bop19Params:
    """Parameters of the BOP'19 protocol, reference defaults.

    visib_gt_min: -1 keeps the ``inst_count`` most visible GTs per target (BOP'19); a value
        >= 0 keeps targeted GTs at least that visible instead.
    vsd: "off" (MSSD and MSPD only, the library default) or "auto": VSD too on the target images
        that have test depth images (``bopdist score --protocol bop19``; renders the models), then
        AR = mean(AR_VSD, AR_MSSD, AR_MSPD) as on the BOP leaderboard. vsd_delta (mm), vsd_taus
        (× diameter), vsd_thetas: VSD's visibility tolerance, misalignment tolerances and
        correctness thresholds (BOP'19: 15 mm, 0.05…0.5, 0.05…0.5).
    """

    mssd_thresholds: tuple[float, ...] = MSSD_THRESHOLDS
    mspd_thresholds: tuple[float, ...] = MSPD_THRESHOLDS
    visib_gt_min: float = -1.0
    metrics: tuple[str, ...] = ("mssd", "mspd")
    vsd: str = "off"
    vsd_delta: float = VSD_DELTA
    vsd_taus: tuple[float, ...] = VSD_TAUS
    vsd_thetas: tuple[float, ...] = VSD_THETAS

    def __post_init__(self):
        if self.vsd not in ("off", "auto"):
            raise ValueError(f"vsd must be 'off' or 'auto', got {self.vsd!r}")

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
    vsd: np.ndarray | None = None  # (T, E, G) e_VSD per τ; None: no VSD (no depth image, or VSD off)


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
class VsdScore(MetricScore):
    """VSD's score: one recall per (τ, θ). ``thresholds``/``recalls``/``tp_counts`` list the pairs
    τ-major ((τ0, θ0), (τ0, θ1), ...); ``grid`` is the (len(taus), len(thetas)) recall table.
    images_with_depth / images: the target images VSD was computed on / all of them."""

    taus: list[float] = field(default_factory=list)
    thetas: list[float] = field(default_factory=list)
    delta: float = VSD_DELTA
    images_with_depth: int = 0
    images: int = 0

    @property
    def grid(self) -> np.ndarray:
        return np.asarray(self.recalls, dtype=np.float64).reshape(len(self.taus), len(self.thetas))

    def theta_recalls(self) -> list[float]:
        """Recall per θ, averaged over τ (the printed summary's column)."""
        return [float(v) for v in self.grid.mean(axis=0)]

    def to_dict(self) -> dict:
        counts = np.asarray(self.tp_counts, dtype=np.int64).reshape(len(self.taus), len(self.thetas))
        return {
            "taus": self.taus, "thetas": self.thetas, "delta": self.delta,
            "recalls": self.grid.tolist(), "AR": self.AR,
            "targets_count": self.targets_count, "gt_count": self.gt_count, "tp_counts": counts.tolist(),
            "images_with_depth": self.images_with_depth, "images": self.images,
            "obj_recalls": {int(r.obj_id): float(r.AR) for r in self.per_object.itertuples()},
            "scene_recalls": {int(r.scene_id): float(r.AR) for r in self.per_scene.itertuples()},
        }


@dataclass(frozen=True)
class Bop19Score:
    """Scores of one results file. ``metrics`` maps "mssd"/"mspd" to :class:`MetricScore` (and
    "vsd" to :class:`VsdScore` where VSD was computed: ``Bop19Params.vsd="auto"`` and depth images);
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
    ar_note: str = ""

    @property
    def AR(self) -> float:
        """Mean of the metrics' AR: with "vsd" (test depth images, ``Bop19Params.vsd="auto"``) BOP's
        mean(AR_VSD, AR_MSSD, AR_MSPD), else the mean of MSSD's and MSPD's (``ar_note`` says why)."""
        return float(np.mean([m.AR for m in self.metrics.values()]))

    def ar_definition(self) -> str:
        """What AR averages, e.g. "mean(AR_MSSD, AR_MSPD, AR_VSD)", and ``ar_note`` when there is one."""
        text = "AR = mean(" + ", ".join(f"AR_{name.upper()}" for name in self.metrics) + ")"
        return f"{text}: {self.ar_note}" if self.ar_note else text

    def to_dict(self) -> dict:
        out = {name: m.to_dict() for name, m in self.metrics.items()}
        out.update({"AR": self.AR, "gt": self.gt, "skipped_rows": self.skipped_rows,
                    "issues": self.issues, "seconds": self.seconds})
        if self.params.vsd != "off":
            out["AR_definition"] = self.ar_definition()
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
            if isinstance(m, VsdScore):  # per θ, averaged over τ (the JSON has the whole grid)
                columns["theta_VSD"] = [f"{th:g}" for th in m.thetas] + ["AR"]
                columns["recall_VSD"] = m.theta_recalls() + [m.AR]
                continue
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


def score_vsd(errors: list[ImageObjectErrors], images: list[TargetImage], params: Bop19Params,
              images_with_depth: int | None = None) -> VsdScore:
    """VSD's recalls: for each τ its (E, G) error matrix, greedy matching per θ (as MSSD's per
    threshold), pooled over the targets of the items that have VSD errors (the images with depth).
    Per-object and per-scene tables: targets and AR (the mean over the (τ, θ) pairs)."""
    taus, thetas = list(params.vsd_taus), list(params.vsd_thetas)
    pairs = len(taus) * len(thetas)
    with_vsd = [item for item in errors if item.vsd is not None]
    depth_images = {(item.scene_id, item.im_id) for item in with_vsd}
    gt_count = sum(len(image.gts) for image in images if (image.scene_id, image.im_id) in depth_images)
    tp = defaultdict(lambda: np.zeros(pairs, dtype=np.int64))
    targets = defaultdict(int)
    scene_tp = defaultdict(lambda: np.zeros(pairs, dtype=np.int64))
    scene_targets = defaultdict(int)
    for item in with_vsd:
        valid_count = int(item.valid.sum())
        targets[item.obj_id] += valid_count
        scene_targets[item.scene_id] += valid_count
        hits = np.zeros(pairs, dtype=np.int64)
        if item.vsd.size:
            counted = {}  # τs with the same error matrix (e.g. all 0 or all 1) are matched once
            for k in range(len(taus)):
                key = item.vsd[k].tobytes()
                if key not in counted:
                    counted[key] = matched_counts(item.vsd[k], item.valid, thetas)
                hits[k * len(thetas):(k + 1) * len(thetas)] = counted[key]
        tp[item.obj_id] += hits
        scene_tp[item.scene_id] += hits
    total_targets = sum(targets.values())
    tp_counts = np.sum([tp[o] for o in targets], axis=0) if targets else np.zeros(pairs, dtype=np.int64)
    recalls = [recall(int(c), total_targets) for c in tp_counts]

    def table(key_name, counts, target_counts):
        rows = [{key_name: key, "targets": target_counts[key],
                 "AR": float(np.mean([recall(int(c), target_counts[key]) for c in counts[key]]))}
                for key in sorted(target_counts)]
        return pd.DataFrame(rows, columns=[key_name, "targets", "AR"])

    return VsdScore(
        "vsd", [[tau, theta] for tau in taus for theta in thetas], recalls, float(np.mean(recalls)), total_targets,
        gt_count, [int(c) for c in tp_counts], table("obj_id", tp, targets), table("scene_id", scene_tp, scene_targets),
        taus=taus, thetas=thetas, delta=params.vsd_delta,
        images_with_depth=len(depth_images) if images_with_depth is None else images_with_depth, images=len(images))


def add_vsd_errors(errors: list[ImageObjectErrors], results: PoseResults, dataset: BopDataset,
                   images: list[TargetImage], params: Bop19Params, renderer_factory=None,
                   cache: dict | None = None) -> tuple[list[ImageObjectErrors], int, str]:
    """The items with their VSD errors (those of images with test depth), the number of target
    images with depth, and the AR note ("" when every target image has depth).

    No depth at all: the items unchanged, 0, and a note that AR is the mean of MSSD's and MSPD's.
    Depth for some scenes only: a :class:`~bopdist_eval.io.DataFileWarning`; VSD is then computed
    on (and AR_VSD pooled over) the targets of the images with depth only.

    cache: a dict kept by the caller between scores of the same results, dataset and parameters under
    several GT sources (VSD uses the GT poses only, not the GT source): filled on the first call,
    read on the next ones."""
    from bopdist_eval.evaluate.vsd_errors import depth_coverage, vsd_error_matrices

    key = (id(results), id(dataset), params,
           tuple((item.scene_id, item.im_id, item.obj_id, item.est_rows.tobytes(), item.valid.tobytes())
                 for item in errors))
    if cache is not None and cache.get("key") == key:
        matrices, depth_count, note = cache["value"]
        return ([dataclasses.replace(item, vsd=matrices[index]) if index in matrices else item
                 for index, item in enumerate(errors)], depth_count, note)

    coverage = depth_coverage(dataset, images)
    if coverage.none:
        if cache is not None:
            cache.update(key=key, value=({}, 0, "no test depth images, so no VSD (AR_VSD absent)"))
        return errors, 0, "no test depth images, so no VSD (AR_VSD absent)"
    note = ""
    if not coverage.complete:
        note = (f"AR_VSD over the {len(coverage.with_depth)} of {coverage.images} target images that have "
                f"depth images only (scenes without a depth folder: "
                f"{', '.join(map(str, coverage.scenes_without))})")
        warnings.warn(f"{dataset.split_path}: {note}; AR_MSSD and AR_MSPD are over all target images",
                      DataFileWarning)
    matrices = vsd_error_matrices(results, dataset, errors, coverage, params.vsd_taus, params.vsd_delta,
                                  renderer_factory)
    if cache is not None:
        cache.update(key=key, value=(matrices, len(coverage.with_depth), note))
    out = [dataclasses.replace(item, vsd=matrices[index]) if index in matrices else item
           for index, item in enumerate(errors)]
    return out, len(coverage.with_depth), note


def score_bop19(results: PoseResults, dataset: BopDataset, gt_source: GTSource | None = None,
                params: Bop19Params = Bop19Params(), target_problem=UNCHECKED, vsd_cache: dict | None = None
                ) -> Bop19Score:
    """Score one results file under the BOP'19 protocol (recalls per threshold, AR).

    target_problem: :func:`~bopdist_eval.evaluate.targets.check_target_rows`'s answer for these
    results when the caller has it (recorded in ``issues``; default: computed here).
    vsd_cache: with ``params.vsd="auto"``, a dict shared by the scores of these results under
    several GT sources, so that VSD is rendered once (:func:`add_vsd_errors`)."""
    start = time.perf_counter()
    gt_source = GlobalSymmetryGT(dataset) if gt_source is None else gt_source
    images = target_images(dataset, params.visib_gt_min)
    errors = compute_errors(results, dataset, gt_source, params, images)
    metrics = score_errors(errors, images, params)
    ar_note = ""
    if params.vsd == "auto":
        errors, depth_count, ar_note = add_vsd_errors(errors, results, dataset, images, params, cache=vsd_cache)
        if depth_count:
            metrics["vsd"] = score_vsd(errors, images, params, depth_count)
    issues = [str(issue) for issue in results.issues] + target_rows_issues(results, dataset, target_problem)
    return Bop19Score(name=results.name, gt=gt_source.name, metrics=metrics, skipped_rows=results.skipped_rows,
                      issues=issues, seconds=time.perf_counter() - start, errors=tuple(errors), params=params,
                      ar_note=ar_note)
