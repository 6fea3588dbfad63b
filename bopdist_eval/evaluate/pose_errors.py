"""MSSD / MSPD errors of estimates against GT instances, for many (image, object) targets at once.

Shared by the BOP'19 (:mod:`bopdist_eval.evaluate.bop19`) and BOP'24 (:mod:`bopdist_eval.evaluate.bop24`)
protocols. All targets of one object are evaluated together: their estimate × GT-pose pairs form one
list, pruned and evaluated by :func:`~bopdist_eval.metrics.pose_distances.pair_minima` in one pass per
object and metric (each pose with its image's camera), instead of one distance call per (image, object).
"""

from __future__ import annotations

from collections import defaultdict
from typing import Callable

import numpy as np

from bopdist_eval.data.datasets import BopDataset, GTInstance
from bopdist_eval.data.results import PoseResults
from bopdist_eval.gt import GTSource
from bopdist_eval.metrics.pose_distances import PoseSet, pair_minima

#: The pose distance behind each error: MSSD = min over the GT's pose set of MSD, MSPD of MPD.
METRIC_DISTANCE = {"mssd": "msd", "mspd": "mpd"}


def raw_error_matrices(results: PoseResults, dataset: BopDataset, gt_source: GTSource,
                       targets: list[tuple[int, int, np.ndarray, list[GTInstance]]], metrics: tuple[str, ...],
                       cutoff: Callable[[str, float], float]) -> list[dict[str, np.ndarray]]:
    """{metric: (E, G) raw errors} per target (scene_id, im_id, estimate rows of ``results``, its GTs:
    all of one object in that image), in the order given.

    Each error is the minimum over the GT instance's pose set (``gt_source``: e.g. its symmetric
    copies), exact wherever it is below ``cutoff(metric, diameter)`` (mm for "mssd", px for "mspd")
    and otherwise only known to be >= it (+inf where not computed). MSSD is in mm and, as in the
    reference, +inf where the bounding spheres of the two poses do not overlap (centre distance >=
    diameter); MSPD in px of the image (not yet × 640 / width). A target without estimates or GTs
    gets empty matrices.
    """
    out: list[dict[str, np.ndarray]] = [{m: np.empty((len(rows), len(gts))) for m in metrics}
                                        for _, _, rows, gts in targets]
    by_object = defaultdict(list)
    for index, (_, _, rows, gts) in enumerate(targets):
        if len(rows) and len(gts):
            by_object[gts[0].obj_id].append(index)
    for obj_id, indices in by_object.items():
        chosen = [targets[i] for i in indices]
        for index, values in zip(indices, _object_errors(results, dataset, gt_source, obj_id, chosen, metrics,
                                                         cutoff)):
            out[index] = values
    return out


def _object_errors(results: PoseResults, dataset: BopDataset, gt_source: GTSource, obj_id: int, targets: list,
                   metrics: tuple[str, ...], cutoff: Callable[[str, float], float]) -> list[dict[str, np.ndarray]]:
    """:func:`raw_error_matrices` for targets of one object: one pair list, one pass per metric."""
    geometry = dataset.geometry(obj_id)
    est_rows, est_K, gt_R, gt_t, gt_K = [], [], [], [], []
    pair_rows, pair_cols, pair_segments, shapes = [], [], [], []
    estimates = copies = segments = 0
    for scene_id, im_id, rows, gts in targets:
        K = dataset.camera_K(scene_id, im_id)
        gt_sets = [gt_source.poses(g) for g in gts]
        sizes = np.array([len(s) for s in gt_sets], dtype=np.int64)
        group = np.repeat(np.arange(len(gts)), sizes)
        count, total = len(rows), int(sizes.sum())
        est_rows.append(rows)
        est_K.append(np.broadcast_to(K, (count, 3, 3)))
        gt_R.extend(s.R for s in gt_sets)
        gt_t.extend(s.t for s in gt_sets)
        gt_K.append(np.broadcast_to(K, (total, 3, 3)))
        # Segment of a pair = (its estimate, its GT instance): the minimum over that GT's pose set.
        estimate = np.repeat(np.arange(count), total)
        pair_rows.append(estimates + estimate)
        pair_cols.append(copies + np.tile(np.arange(total), count))
        pair_segments.append(segments + estimate * len(gts) + np.tile(group, count))
        shapes.append((segments, count, len(gts)))
        estimates, copies, segments = estimates + count, copies + total, segments + count * len(gts)
    rows = np.concatenate(est_rows)
    a = PoseSet(results.R[rows], results.t[rows])
    b = PoseSet(np.concatenate(gt_R), np.concatenate(gt_t))
    K_a, K_b = np.concatenate(est_K), np.concatenate(gt_K)
    pairs = np.concatenate(pair_rows), np.concatenate(pair_cols), np.concatenate(pair_segments)
    out = [{} for _ in targets]
    for metric in metrics:
        if metric not in METRIC_DISTANCE:
            raise ValueError(f"unknown metric {metric!r} (expected mssd or mspd)")
        minima, _ = pair_minima(METRIC_DISTANCE[metric], geometry, a, b, *pairs, segments,
                                cutoff(metric, geometry.diameter), K_a, K_b)
        for values, (_, _, target_rows, gts), (first, count, gt_count) in zip(out, targets, shapes):
            raw = minima[first:first + count * gt_count].reshape(count, gt_count)
            if metric == "mssd":
                # As the reference: infinite error when the bounding spheres do not overlap.
                with np.errstate(over="ignore"):  # an absurd t is just far: inf
                    centre = np.linalg.norm(results.t[target_rows][:, None, :] - np.stack([g.t for g in gts])[None],
                                            axis=2)
                raw = np.where(centre < geometry.diameter, raw, np.inf)
            values[metric] = raw
    return out
