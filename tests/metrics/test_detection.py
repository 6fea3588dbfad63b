"""BOP'24 detection maths: the per-image limit, greedy matching, outcomes and COCO's 101-point AP."""

import numpy as np
import pytest

from bopdist_eval.metrics.detection import (FALSE_POSITIVE, IGNORED, MSSD_MM_THRESHOLDS, RECALL_LEVELS,
                                            TRUE_POSITIVE, average_precision, estimate_outcomes,
                                            interpolated_precision, match_estimates, precision_recall,
                                            rank_by_score, reference_gt_order, top_per_image)


def test_thresholds_and_recall_levels_are_the_reference_floats():
    assert MSSD_MM_THRESHOLDS == (2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0, 16.0, 18.0, 20.0)
    assert len(RECALL_LEVELS) == 101 and RECALL_LEVELS[0] == 0.0 and RECALL_LEVELS[50] == 0.5
    assert RECALL_LEVELS[-1] == 1.0 and RECALL_LEVELS[7] == np.linspace(0.0, 1.0, 101)[7]


def test_each_image_keeps_its_best_rows_over_all_its_objects_ties_in_file_order():
    # Rows of image 7 (objects mixed), then image 3, then image 7 again.
    image = np.array([7, 7, 3, 7, 3, 7])
    score = np.array([0.5, 0.9, 0.1, 0.5, 0.2, 0.1])
    # Image 7 first (it appears first): 0.9 (row 1), then the tie 0.5 in file order (rows 0, 3).
    assert top_per_image(image, score, 3).tolist() == [1, 0, 3, 4, 2]
    assert top_per_image(image, score, 1).tolist() == [1, 4]
    assert top_per_image(image, score, 100).tolist() == [1, 0, 3, 5, 4, 2]
    assert top_per_image(np.zeros(0, int), np.zeros(0), 5).tolist() == []


def test_gt_instances_are_visited_in_the_order_of_their_ids():
    assert reference_gt_order(np.array([2, 10, 1])).tolist() == [2, 0, 1]  # 1 < 2 < 10, as json.dumps sorts ints


def test_greedy_matching_takes_the_best_unmatched_gt_strictly_below_the_threshold():
    errors = np.array([[0.3, 0.1, 0.2],   # takes gt 1
                       [0.3, 0.1, 0.2],   # gt 1 taken: takes gt 2
                       [0.3, 0.1, 0.2]])  # gt 0 only left, 0.3 is not below 0.3
    assert match_estimates(errors, 0.3).tolist() == [1, 2, -1]
    assert match_estimates(errors, 0.31).tolist() == [1, 2, 0]
    assert match_estimates(errors, 0.1).tolist() == [-1, -1, -1]  # strictly below
    # Equal errors: the first GT in the given order.
    tie = np.array([[0.05, 0.05]])
    assert match_estimates(tie, 0.5).tolist() == [0]
    assert match_estimates(tie, 0.5, np.array([1, 0])).tolist() == [1]
    assert match_estimates(np.empty((0, 2)), 0.5).tolist() == []
    assert match_estimates(np.empty((2, 0)), 0.5).tolist() == [-1, -1]


def test_an_estimate_matched_to_an_ignored_gt_is_neither_hit_nor_false_positive():
    taken = np.array([1, -1, 0])
    counted = np.array([True, False])  # gt 1 barely visible
    assert estimate_outcomes(taken, counted).tolist() == [IGNORED, FALSE_POSITIVE, TRUE_POSITIVE]


def test_ranking_is_by_decreasing_score_ties_in_given_order():
    assert rank_by_score(np.array([0.2, 0.9, 0.2, -1.0, 0.9])).tolist() == [1, 4, 0, 2, 3]


def _reference_ap(true_positive, targets):
    """The reference's formula, literally: max(mpre[mrec >= r]) with (0, 0) and (1, 0) added."""
    tp = np.cumsum(true_positive)
    fp = np.cumsum(~np.asarray(true_positive))
    rec, pre = tp / float(targets), tp / (tp + fp)
    mrec = np.concatenate(([0], rec, [1]))
    mpre = np.concatenate(([0], pre, [0]))
    return np.mean([np.max(mpre[mrec >= r]) if np.any(mrec >= r) else 0.0 for r in np.linspace(0, 1, 101)])


def test_ap_by_hand_two_targets_hit_miss_hit():
    precision, recall = precision_recall(np.array([True, False, True]), 2)
    assert precision.tolist() == [1.0, 0.5, 2 / 3] and recall.tolist() == [0.5, 0.5, 1.0]
    curve = interpolated_precision(precision, recall)
    # Recall levels 0 ... 0.50 (51 of them) reach precision 1, the 50 above it 2/3.
    assert curve[:51].tolist() == [1.0] * 51 and curve[51:] == pytest.approx([2 / 3] * 50, abs=1e-15)
    assert average_precision(precision, recall) == pytest.approx(253 / 303, abs=1e-15)  # (51 + 50 * 2/3) / 101


def test_ap_by_hand_levels_beyond_the_largest_recall_count_zero():
    # One target of three found, by the second estimate: precision 1/2 up to recall 1/3.
    precision, recall = precision_recall(np.array([False, True, False]), 3)
    curve = interpolated_precision(precision, recall)
    reached = int(np.sum(RECALL_LEVELS <= 1 / 3))  # 0, 0.01, ..., 0.33
    assert reached == 34 and curve[:34].tolist() == [0.5] * 34 and curve[34:].tolist() == [0.0] * 67
    assert average_precision(precision, recall) == pytest.approx(17 / 101, abs=1e-15)
    assert average_precision(*precision_recall(np.zeros(0, bool), 4)) == 0.0  # no estimate
    assert average_precision(*precision_recall(np.ones(4, bool), 4)) == 1.0


def test_ap_equals_the_reference_formula_on_random_curves():
    rng = np.random.default_rng(0)
    for _ in range(200):
        n = int(rng.integers(1, 40))
        hits = rng.random(n) < rng.random()
        targets = int(hits.sum() + rng.integers(0 if hits.any() else 1, 5))
        assert average_precision(*precision_recall(hits, targets)) == _reference_ap(hits, targets)
