import numpy as np

from bopdist_eval.metrics.matching import MSPD_THRESHOLDS, MSSD_THRESHOLDS, greedy_match, matched_counts, select_valid_gts


def test_thresholds_are_the_reference_floats():
    assert MSSD_THRESHOLDS[2] == 0.15000000000000002 and MSSD_THRESHOLDS[-1] == 0.5
    assert MSPD_THRESHOLDS == (5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0)


def test_greedy_match_takes_best_unmatched_valid_gt_strictly_below():
    errors = np.array([[0.2, 0.1, 0.05], [0.1, 0.3, 0.3], [0.1, 0.1, 0.3]])
    valid = np.array([True, True, False])
    # Row 0 takes gt 1 (0.05 is invalid), row 1 takes gt 0, row 2 finds nothing left.
    assert greedy_match(errors, valid, 0.5).tolist() == [1, 0, -1]
    # Strict inequality: an error equal to the threshold does not match.
    assert greedy_match(np.array([[0.1]]), np.array([True]), 0.1).tolist() == [-1]
    # Ties go to the first GT.
    assert greedy_match(np.array([[0.1, 0.1]]), np.array([True, True]), 0.5).tolist() == [0, -1]


def test_valid_gts_are_the_most_visible_per_target():
    visib = np.array([0.2, 0.9, 0.5, 0.9, 0.1])
    objs = np.array([1, 1, 1, 2, 3])
    valid = select_valid_gts(visib, objs, {1: 2, 2: 1})
    assert valid.tolist() == [False, True, True, True, False]
    assert select_valid_gts(visib, objs, {1: 3}, visib_gt_min=0.3).tolist() == [False, True, True, False, False]


def test_matched_counts_equal_greedy_matching_per_threshold():
    rng = np.random.default_rng(3)
    thresholds = np.array(MSSD_THRESHOLDS)
    for shape in [(1, 1), (1, 4), (5, 1), (3, 3), (6, 4), (0, 3), (2, 0)]:
        for _ in range(20):
            errors = rng.random(shape) * 0.6
            errors[rng.random(shape) < 0.2] = np.inf
            valid = rng.random(shape[1]) < 0.7
            expected = [int(((greedy_match(errors, valid, th) >= 0) & valid).sum()) if shape[1] else 0
                        for th in thresholds]
            np.testing.assert_array_equal(matched_counts(errors, valid, thresholds), expected)


def _greedy_by_rows(errors, valid, threshold):
    """The matching as SPEC §4 states it, one estimate after the other (reference for the tests)."""
    matched, available = np.full(errors.shape[1], -1), valid.copy()
    for row in range(errors.shape[0]):
        below = [g for g in range(errors.shape[1]) if available[g] and errors[row, g] < threshold]
        if below:
            best = min(below, key=lambda g: (errors[row, g], g))
            matched[best], available[best] = row, False
    return matched


def test_greedy_match_equals_the_row_by_row_definition_with_ties():
    rng = np.random.default_rng(4)
    for shape in [(1, 1), (1, 5), (6, 1), (4, 4), (9, 3), (3, 9)]:
        for _ in range(50):
            errors = np.round(rng.random(shape) * 0.5, 1)  # many equal errors
            errors[rng.random(shape) < 0.2] = np.inf
            valid = rng.random(shape[1]) < 0.8
            for threshold in (0.05, 0.2, 0.35, 0.6):
                np.testing.assert_array_equal(greedy_match(errors, valid, threshold),
                                              _greedy_by_rows(errors, valid, threshold))
