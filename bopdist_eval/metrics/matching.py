"""BOP'19 matching and recall (SPEC §4), as pure functions over arrays."""

from __future__ import annotations

import numpy as np

# BOP 2019 thresholds, built as the reference toolkit builds them (same floats).
MSSD_THRESHOLDS = tuple(float(x) for x in np.arange(0.05, 0.51, 0.05))
MSPD_THRESHOLDS = tuple(float(x) for x in np.arange(5, 51, 5))


def select_valid_gts(visib_fract: np.ndarray, obj_ids: np.ndarray, inst_counts: dict[int, int],
                     visib_gt_min: float = -1.0) -> np.ndarray:
    """Which GTs of one image are valid targets: (G,) bool.

    visib_fract, obj_ids: (G,) per gt_id; inst_counts: {obj_id: inst_count} of the image's
    targets. With visib_gt_min >= 0 a GT is valid when its object is targeted and it is
    visible enough; with -1 (BOP'19) the ``inst_count`` most visible GTs of each targeted
    object are valid (ties keep gt_id order, like the reference's stable sort).
    """
    visib_fract = np.asarray(visib_fract, dtype=np.float64)
    obj_ids = np.asarray(obj_ids)
    targeted = np.isin(obj_ids, list(inst_counts))
    if visib_gt_min >= 0:
        return targeted & (visib_fract >= visib_gt_min)
    valid = np.zeros(len(obj_ids), dtype=bool)
    remaining = dict(inst_counts)
    for gt_id in sorted(range(len(obj_ids)), key=lambda i: visib_fract[i], reverse=True):
        obj = int(obj_ids[gt_id])
        if remaining.get(obj, 0) > 0:
            valid[gt_id] = True
            remaining[obj] -= 1
    return valid


def greedy_match(errors: np.ndarray, valid: np.ndarray, threshold: float) -> np.ndarray:
    """Greedy BOP matching of estimates (rows, in decreasing score order) to GTs (columns).

    errors: (E, G) normalised errors; valid: (G,) bool. Each estimate takes the unmatched
    valid GT with the smallest error strictly below ``threshold`` (the first such GT on
    ties). Returns (G,) the matched estimate row per GT, -1 if none. Only the rows with some
    valid error below the threshold are visited (a row without one takes nothing), and with one
    valid GT the first such row takes it.
    """
    errors = np.asarray(errors)
    valid = np.asarray(valid, dtype=bool)
    matched = np.full(errors.shape[1], -1, dtype=np.int64)
    if errors.size == 0:
        return matched
    below = (errors < threshold) & valid
    columns = np.flatnonzero(valid)
    if len(columns) == 1:
        rows = np.flatnonzero(below[:, columns[0]])
        if len(rows):
            matched[columns[0]] = rows[0]
        return matched
    available = valid.copy()
    for row in np.flatnonzero(below.any(axis=1)).tolist():
        candidates = np.where(available & below[row], errors[row], np.inf)
        best = int(np.argmin(candidates))
        if np.isfinite(candidates[best]):
            matched[best] = row
            available[best] = False
            if not available.any():
                break
    return matched


def matched_counts(errors: np.ndarray, valid: np.ndarray, thresholds) -> np.ndarray:
    """How many valid GTs :func:`greedy_match` matches at each threshold: (T,) int64.

    errors (E, G), valid (G,) bool, thresholds (T,). With one estimate or one valid GT the greedy
    matching is a comparison (the estimate takes its nearest valid GT below θ; the GT is matched if
    any estimate is below θ), done for all thresholds at once; otherwise :func:`greedy_match` per
    threshold."""
    thresholds = np.asarray(thresholds, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    columns = np.flatnonzero(valid)
    if errors.shape[0] == 0 or len(columns) == 0:
        return np.zeros(len(thresholds), dtype=np.int64)
    if errors.shape[0] == 1 or len(columns) == 1:
        chosen = errors[:, columns]
        nearest = np.where(np.isnan(chosen), np.inf, chosen).min()  # NaN is never below θ (as greedy_match)
        return (nearest < thresholds).astype(np.int64)
    return np.array([int(((greedy_match(errors, valid, threshold) >= 0) & valid).sum()) for threshold in thresholds],
                    dtype=np.int64)


def recall(true_positives: int, targets: int) -> float:
    """Recall with the reference's convention 0 for no targets."""
    return 0.0 if targets == 0 else true_positives / float(targets)
