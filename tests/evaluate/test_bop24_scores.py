"""The BOP'24 6D-detection protocol: hand-computed APs on the tiny dataset, exactness on the real slice."""

import json

import numpy as np
import pytest

from bopdist_eval import BopDataset, PoseResults, read_results
from bopdist_eval.evaluate.bop24 import Bop24Params, score_bop24
from tests.conftest import SHARED_DATA, SLICE_RESULTS, require_shared

SLICE_REFERENCE_BOP24 = SHARED_DATA / "reference" / "bop24_mssd_mspd_nosym_cad.json"
REFERENCE_KEYS = ("bop24_mAP", "bop24_mAP_mssd", "bop24_mAP_mspd", "bop24_mAP_mssd_mm", "bop24_average_time_per_image",
                  "bop25_mAP", "bop25_mAP_mm")


def _detection_dataset(tiny_dataset, visib=(0.9, 0.05, 1.0)):
    """The tiny dataset (scene 1, image 0: gt 0, 1 of obj 1, gt 2 of obj 2) with the given visib_fract
    per gt and a BOP'24 targets file naming image 0."""
    path = tiny_dataset.path
    (path / "test_primesense" / "000001" / "scene_gt_info.json").write_text(
        json.dumps({"0": [{"visib_fract": v} for v in visib]}))
    (path / "test_targets_bop24.json").write_text(json.dumps([{"scene_id": 1, "im_id": 0}]))
    return BopDataset(tiny_dataset.root, "tless", "test", targets_filename="test_targets_bop24.json")


def _results(dataset, extra_image=False):
    """Obj 1: a (0.9) on gt 1, b (0.8) far from both, c (0.7) on gt 0; obj 2: d (0.6) 5 mm off gt 2 along x.
    With extra_image: a row of obj 2 for image 5 (not a target), whose run time is 3 s (the others 1 s)."""
    gts = dataset.scene_gt(1)[0]
    R = [gts[1].R, gts[0].R, gts[0].R, gts[2].R]
    t = [gts[1].t, gts[0].t + [0.0, 0.0, 500.0], gts[0].t, gts[2].t + [5.0, 0.0, 0.0]]
    ids, obj, score, time = [0, 0, 0, 0], [1, 1, 1, 2], [0.9, 0.8, 0.7, 0.6], [1.0] * 4
    if extra_image:
        R, t, ids, obj, score, time = R + [gts[2].R], t + [gts[2].t], ids + [5], obj + [2], score + [0.99], time + [3.0]
    return PoseResults.from_arrays(np.ones(len(ids), int), np.array(ids), np.array(obj), np.array(score),
                                   np.stack(R), np.stack(t), np.array(time), name="hand")


def test_ignored_gt_and_thresholds_by_hand(tiny_dataset):
    dataset = _detection_dataset(tiny_dataset)
    score = score_bop24(_results(dataset, extra_image=True), dataset)
    # Obj 1 (gt 1 visible 5%: ignored): a takes gt 1 and is dropped, b is a false positive, c a hit on
    # gt 0, the one target. Ranked b (FP), c (TP): precision 0, 1/2 at recall 0, 1 -> 1/2 at every level.
    for name in ("mssd", "mssd_mm", "mspd"):
        metric = score.metrics[name]
        assert metric.obj_ids == [1, 2] and metric.targets == [1, 1] and metric.estimates == [3, 1]
        assert metric.ap[0].tolist() == [0.5] * 10
        assert metric.ignored[0].tolist() == [1] * 10 and metric.false_positives[0].tolist() == [1] * 10
    # Obj 2: d is 5 mm off: MSSD 5 / 67.82 (diameter) = 0.074, so a miss at 0.05 only; in mm a miss at 2 and
    # 4; MSPD 5 px * 1075 / 695 (nearest vertex) * 640 / 720 = 6.9 px, a miss at 5 only. One estimate:
    # AP 1 when it hits, 0 when not.
    assert score.metrics["mssd"].ap[1].tolist() == [0.0] + [1.0] * 9
    assert score.metrics["mssd_mm"].ap[1].tolist() == [0.0, 0.0] + [1.0] * 8
    assert score.metrics["mspd"].ap[1].tolist() == [0.0] + [1.0] * 9
    found = score.reference_scores()
    assert found["bop24_mAP_mssd"] == pytest.approx((0.5 + 0.9) / 2, abs=1e-15)
    assert found["bop24_mAP_mssd_mm"] == pytest.approx((0.5 + 0.8) / 2, abs=1e-15)
    assert found["bop24_mAP_mspd"] == pytest.approx((0.5 + 0.9) / 2, abs=1e-15)
    assert found["bop24_mAP"] == pytest.approx(0.7, abs=1e-15)
    assert found["bop25_mAP"] == found["bop24_mAP_mssd"] and found["bop25_mAP_mm"] == found["bop24_mAP_mssd_mm"]
    # Time: the mean over the file's images, the non-target image 5 included (as the reference).
    assert found["bop24_average_time_per_image"] == 2.0
    assert score.estimates == {"rows": 5, "over_limit": 0, "not_for_a_target_object": 1, "evaluated": 4}
    assert score.issues == []


def test_the_same_estimates_when_every_gt_is_visible(tiny_dataset):
    dataset = _detection_dataset(tiny_dataset, visib=(0.9, 0.8, 1.0))
    metric = score_bop24(_results(dataset), dataset).metrics["mssd"]
    # Obj 1, two targets: a (TP), b (FP), c (TP): precision 1, 1/2, 2/3 at recall 1/2, 1/2, 1; the envelope
    # is 1 up to recall 0.50 (51 levels) and 2/3 above (50 levels): AP = (51 + 50 * 2/3) / 101 = 253/303.
    assert metric.targets == [2, 1]
    assert metric.ap[0] == pytest.approx([253 / 303] * 10, abs=1e-15)
    assert metric.ignored.sum() == 0


def test_at_most_the_limit_per_image_over_all_its_objects(tiny_dataset):
    dataset = _detection_dataset(tiny_dataset)
    score = score_bop24(_results(dataset), dataset, params=Bop24Params(max_estimates_per_image=2))
    # Only a (0.9, ignored) and b (0.8, FP) are kept: obj 1 finds nothing, obj 2 has no estimate.
    assert score.estimates["over_limit"] == 2 and score.metrics["mssd"].estimates == [2, 0]
    assert score.mAP == 0.0
    assert any("2 rows beyond the 2 best-scored of their image not evaluated" in issue for issue in score.issues)


def test_estimates_that_match_nothing_get_a_warning(tiny_dataset):
    dataset = _detection_dataset(tiny_dataset)
    gts = dataset.scene_gt(1)[0]
    far = PoseResults.from_arrays(np.ones(2, int), np.zeros(2, int), np.array([1, 2]), np.array([0.5, 0.4]),
                                  np.stack([gts[0].R, gts[2].R]), np.stack([gts[0].t, gts[2].t]) * 0.001,
                                  np.full(2, -1.0), name="metres")
    score = score_bop24(far, dataset)
    assert score.mAP == 0.0 and score.average_time_per_image == -1.0  # a time of -1: unknown, as the reference
    assert any("none of its 2 evaluated estimates matches a GT instance" in issue and "units" in issue
               for issue in score.issues)


def test_score_dict_has_the_reference_keys_and_the_curves(tiny_dataset):
    dataset = _detection_dataset(tiny_dataset)
    out = score_bop24(_results(dataset), dataset).to_dict()
    assert set(REFERENCE_KEYS) <= set(out) and out["protocol"] == "bop24"
    mssd = out["mssd"]
    assert mssd["obj_APs"] == {"1": 0.5, "2": 0.9} and len(mssd["recall_levels"]) == 101
    assert np.array(mssd["objects"]["1"]["precision"]).shape == (10, 101)
    json.dumps(out, allow_nan=False)  # plain JSON


#: Scored by the default test (the 14 files take about 12 s on 2 busy cores: all of them run behind
#: ``slow``): many tied scores, whose rank order changes the APs by up to 0.05 (sundermeyer, zteppf),
#: a row the reference drops and negative scores (modalocclusionrgbd), 17 estimates in an image (gpose2023).
DEFAULT_FILES = ("sundermeyerijcv19icp_tless-test", "zteppf_tless-test", "modalocclusionrgbd_tless-test",
                 "gpose2023_tless-test")


def _check_against_reference(names):
    require_shared()
    reference = json.loads(SLICE_REFERENCE_BOP24.read_text())
    assert len(reference) == 14 and set(names) <= set(reference)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # models_cad as evaluation models, expected on the slice
        dataset = BopDataset(SHARED_DATA / "bop", "tless", "test", targets_filename="test_targets_bop24.json")
    for name in names:
        expected = reference[name]
        results = read_results(SLICE_RESULTS / f"{name}.csv", strict=False)
        assert results.skipped_rows == expected["dropped_rows"], name
        found = score_bop24(results, dataset).reference_scores()
        for key in REFERENCE_KEYS:
            assert abs(found[key] - expected[key]) <= 1e-9, (name, key, found[key], expected[key])


def test_reproduces_the_reference_toolkit_on_the_real_slice():
    _check_against_reference(DEFAULT_FILES)


@pytest.mark.slow
def test_reproduces_the_reference_toolkit_on_all_14_slice_files():
    require_shared()
    _check_against_reference(sorted(json.loads(SLICE_REFERENCE_BOP24.read_text())))
