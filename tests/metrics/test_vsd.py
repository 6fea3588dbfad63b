"""VSD (metrics/vsd.py) on hand-built distance images: exact known answers."""

import numpy as np
import pytest

from bopdist_eval.metrics.vsd import (VSD_TAUS, VSD_THETAS, depth_to_distance, sphere_projections_overlap,
                                      visible_mask, visible_mask_est, vsd, vsd_delta)

H, W = 20, 30
DIAMETER = 100.0


def patch(value, rows=slice(5, 15), cols=slice(5, 15)):
    image = np.zeros((H, W))
    image[rows, cols] = value
    return image


def wall(value=1000.0):
    return np.full((H, W), value)


def test_thresholds_are_the_references():
    assert VSD_TAUS == tuple(float(x) for x in np.arange(0.05, 0.51, 0.05)) and len(VSD_TAUS) == 10
    assert VSD_THETAS == VSD_TAUS and VSD_TAUS[0] == 0.05 and VSD_TAUS[-1] == pytest.approx(0.5)
    assert vsd_delta("tless") == vsd_delta("synth") == 15.0 and vsd_delta("itodd") == 5.0


def test_estimate_on_the_gt_has_error_zero():
    gt = patch(500.0)
    test = np.maximum(wall(), 0) * (gt == 0) + gt  # the GT's surface is the measured one
    assert vsd(test, gt, gt, DIAMETER).tolist() == [0.0] * 10


def test_estimate_shifted_along_the_viewing_axis_fails_below_the_shift_only():
    gt = patch(500.0)
    test = np.where(gt > 0, gt, 1000.0)
    # 22 mm behind the GT (beyond δ: not visible by the test, but it covers the GT's visible pixels).
    behind = patch(522.0)
    expected = [1.0 if tau <= 0.22 else 0.0 for tau in VSD_TAUS]  # |ΔD| / diameter = 0.22 >= τ
    assert vsd(test, behind, gt, DIAMETER).tolist() == expected
    # 8 mm in front: cost 1 for τ = 0.05 only.
    front = patch(492.0)
    assert vsd(test, front, gt, DIAMETER).tolist() == [1.0] + [0.0] * 9


def test_sideways_shift_counts_the_symmetric_difference():
    gt = patch(500.0)
    test = np.where(gt > 0, gt, 1000.0)
    est = patch(500.0, cols=slice(8, 18))  # 3 of 10 columns off the GT, in front of the wall: visible
    # union 13 x 10 px, intersection 7 x 10 px, zero depth difference on the intersection.
    assert vsd(test, est, gt, DIAMETER) == pytest.approx([6 / 13] * 10, abs=1e-15)


def test_fully_occluded_estimate_has_error_one():
    gt = patch(500.0)
    test = np.where(gt > 0, gt, 1000.0)
    test[:, 20:] = 300.0  # an occluder in front of the right part of the image
    est = patch(500.0, cols=slice(21, 29))  # entirely behind the occluder, off the GT
    assert not visible_mask(test, est, 15.0).any()
    assert vsd(test, est, gt, DIAMETER).tolist() == [1.0] * 10
    # Neither visible (both behind the occluder): the union is empty, e = 1 (the reference's choice).
    both = patch(500.0, cols=slice(21, 29))
    assert vsd(test, both, both, DIAMETER).tolist() == [1.0] * 10


def test_missing_depth_counts_as_visible_and_delta_is_inclusive():
    model = patch(500.0)
    test = wall(485.0)
    test[5, 5] = 0.0  # no measurement: visible ("bop19")
    test[6, 6] = 484.9  # 15.1 mm in front of the model: occluded
    visible = visible_mask(test, model, 15.0)
    assert visible.sum() == 99 and visible[5, 5] and not visible[6, 6]  # 500 - 485 = 15 <= δ: visible


def test_estimate_visibility_adds_its_pixels_on_the_gts_visible_surface():
    gt = patch(500.0)
    test = np.where(gt > 0, gt, 1000.0)
    est = patch(600.0)  # 100 mm behind the measured surface: occluded by the test alone
    gt_visible = visible_mask(test, gt, 15.0)
    assert not visible_mask(test, est, 15.0).any()
    assert np.array_equal(visible_mask_est(test, est, gt_visible, 15.0), gt_visible)
    assert vsd(test, est, gt, DIAMETER).tolist() == [1.0] * 10  # ΔD = 1 diameter >= every τ


def test_depth_to_distance_of_a_window_is_that_window_of_the_image():
    K = np.array([[300.0, 0.0, 14.5], [0.0, 310.0, 9.5], [0.0, 0.0, 1.0]])
    depth = np.random.default_rng(0).uniform(300, 900, (H, W))
    whole = depth_to_distance(depth, K)
    v, u = np.mgrid[0:H, 0:W]
    by_hand = depth * np.sqrt(((u - K[0, 2]) / K[0, 0]) ** 2 + ((v - K[1, 2]) / K[1, 1]) ** 2 + 1)
    assert whole == pytest.approx(by_hand, rel=1e-12)
    assert np.array_equal(depth_to_distance(depth[4:11, 7:20], K, 7, 4), whole[4:11, 7:20])


def test_sphere_projection_test():
    assert sphere_projections_overlap(50.0, [0.0, 0.0, 500.0], [90.0, 0.0, 500.0])  # 0.18 < 0.2
    assert not sphere_projections_overlap(50.0, [0.0, 0.0, 500.0], [110.0, 0.0, 500.0])
    assert not sphere_projections_overlap(50.0, [0.0, 0.0, 0.0], [0.0, 0.0, 500.0])
