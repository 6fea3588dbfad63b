"""BOP'24 6D detection maths (SPEC §4b), as pure functions over arrays: the estimates kept per
image, greedy matching of an (image, object)'s estimates to its GT instances, and COCO's
101-point interpolated average precision.

The semantics are those of the reference toolkit's ``scripts/eval_bop24_pose.py`` (with
``bop_toolkit_lib.inout.load_bop_results``, ``pose_matching`` and ``score.calc_pose_detection_scores``):

- at most ``limit`` estimates per image, the highest-scored ones (ties: file order), over all the
  objects of the image;
- per (image, object), estimates in decreasing score order each take the unmatched GT instance
  with the smallest error strictly below the threshold (every GT instance can be matched; on equal
  errors the first in the reference's GT order wins, see :func:`reference_gt_order`);
- an estimate matched to a GT instance visible less than ``visib_gt_min`` is dropped (neither a
  true nor a false positive), and such instances are not counted as targets;
- per object: precision/recall over all its estimates ranked by decreasing score, and the mean of
  the precision envelope at the 101 recall levels 0, 0.01, ..., 1 (0 beyond the largest recall).
"""

from __future__ import annotations

import numpy as np

from bopdist_eval.metrics.matching import greedy_match

#: MSSD thresholds in mm (BOP'24 ``mssd`` with ``threshold_unit`` mm): 2, 4, ..., 20.
MSSD_MM_THRESHOLDS = tuple(float(x) for x in range(2, 21, 2))
#: COCO's recall levels (``np.linspace(0, 1, 101)``, the same floats as the reference's).
RECALL_LEVELS = np.linspace(0.0, 1.0, 101, endpoint=True)

#: Outcomes of an estimate at one threshold.
FALSE_POSITIVE, TRUE_POSITIVE, IGNORED = 0, 1, 2


def top_per_image(image_index: np.ndarray, scores: np.ndarray, limit: int) -> np.ndarray:
    """Rows kept when each image keeps its ``limit`` highest-scored estimates.

    image_index: (N,) an integer per row naming its image; scores: (N,). Returns the kept rows,
    grouped by image in the order each image first appears, each group in decreasing score
    order, ties in row order (the reference's stable sort of the file's rows).
    """
    image_index = np.asarray(image_index)
    scores = np.asarray(scores, dtype=np.float64)
    if len(scores) == 0:
        return np.zeros(0, dtype=np.int64)
    _, first, groups = np.unique(image_index, return_index=True, return_inverse=True)
    group_rank = np.argsort(np.argsort(first, kind="stable"), kind="stable")[groups.ravel()]
    order = np.lexsort((np.arange(len(scores)), -scores, group_rank))
    ranked_groups = group_rank[order]
    starts = np.flatnonzero(np.r_[True, ranked_groups[1:] != ranked_groups[:-1]])
    position = np.arange(len(order)) - np.repeat(starts, np.diff(np.r_[starts, len(order)]))
    return order[position < limit].astype(np.int64)


def reference_gt_order(gt_ids: np.ndarray) -> np.ndarray:
    """The order in which the reference's matching visits an image's GT instances of one object: by
    gt_id (its error files hold each estimate's errors as a JSON object keyed by the integer gt_id,
    written by ``json.dumps(..., sort_keys=True)``, which sorts integer keys numerically, and read back
    in file order). Only equal errors below the threshold make this order matter. Returns indices
    into gt_ids."""
    return np.argsort(np.asarray(gt_ids), kind="stable").astype(np.int64)


def match_estimates(errors: np.ndarray, threshold: float, gt_order: np.ndarray | None = None) -> np.ndarray:
    """Greedy matching of one (image, object): (E,) the GT column each estimate took, -1 if none.

    errors: (E, G) errors of the estimates (rows, decreasing score) against the GT instances
    (columns), in the threshold's unit; every GT can be matched. Each estimate takes the unmatched
    GT with the smallest error strictly below ``threshold``; on equal errors the first in
    ``gt_order`` (default: column order).
    """
    errors = np.asarray(errors, dtype=np.float64)
    taken = np.full(errors.shape[0], -1, dtype=np.int64)
    if errors.size == 0:
        return taken
    order = np.arange(errors.shape[1]) if gt_order is None else np.asarray(gt_order)
    matched = greedy_match(errors[:, order], np.ones(errors.shape[1], dtype=bool), threshold)
    hit = matched >= 0
    taken[matched[hit]] = order[hit]
    return taken


def estimate_outcomes(taken: np.ndarray, gt_counted: np.ndarray) -> np.ndarray:
    """(E,) :data:`TRUE_POSITIVE`, :data:`FALSE_POSITIVE` or :data:`IGNORED` per estimate.

    taken: (E,) the GT column each estimate took (-1: none, :func:`match_estimates`);
    gt_counted: (G,) bool, whether each GT instance is a target (visible enough)."""
    taken = np.asarray(taken)
    outcome = np.full(len(taken), FALSE_POSITIVE, dtype=np.int8)
    hit = taken >= 0
    counted = np.zeros(len(taken), dtype=bool)
    counted[hit] = np.asarray(gt_counted, dtype=bool)[taken[hit]]
    outcome[hit & counted] = TRUE_POSITIVE
    outcome[hit & ~counted] = IGNORED
    return outcome


def rank_by_score(scores: np.ndarray) -> np.ndarray:
    """Indices ordering ``scores`` (N,) by decreasing value, ties in the given order."""
    return np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")


def precision_recall(true_positive: np.ndarray, targets: int) -> tuple[np.ndarray, np.ndarray]:
    """Precision and recall after each ranked estimate: ((N,), (N,)).

    true_positive: (N,) bool, the estimates (ignored ones removed) in decreasing score order;
    targets: the number of GT instances (> 0). As the reference: ``cumsum(tp) / float(targets)``
    and ``cumsum(tp) / (cumsum(tp) + cumsum(fp))``."""
    true_positive = np.asarray(true_positive, dtype=bool)
    tp = np.cumsum(true_positive)
    fp = np.cumsum(~true_positive)
    recall = tp / float(targets)
    with np.errstate(invalid="ignore", divide="ignore"):
        precision = tp / (tp + fp)
    precision[~np.isfinite(precision)] = 0.0
    return precision, recall


def interpolated_precision(precision: np.ndarray, recall: np.ndarray) -> np.ndarray:
    """COCO's interpolated precision at :data:`RECALL_LEVELS`: (101,).

    precision, recall: (N,) a ranked list's curve, recall non-decreasing. At each level r: the
    largest precision among the points with recall >= r (the precision envelope), 0 when no point
    reaches r. (The reference takes ``max(mpre[mrec >= r])`` over the curve with (0, 0) and (1, 0)
    added; those points never raise a maximum.)"""
    precision = np.asarray(precision, dtype=np.float64)
    recall = np.asarray(recall, dtype=np.float64)
    if len(precision) == 0:
        return np.zeros(len(RECALL_LEVELS))
    envelope = np.maximum.accumulate(precision[::-1])[::-1]
    first = np.searchsorted(recall, RECALL_LEVELS, side="left")
    reached = first < len(recall)
    return np.where(reached, envelope[np.minimum(first, len(recall) - 1)], 0.0)


def average_precision(precision: np.ndarray, recall: np.ndarray) -> float:
    """COCO's 101-point interpolated AP: the mean of :func:`interpolated_precision`."""
    return float(np.mean(interpolated_precision(precision, recall)))
