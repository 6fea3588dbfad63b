"""The Corr2Distrib adapter: registry, parameters, the stage-1 cache, and a run through the harness."""

from __future__ import annotations

import numpy as np
import pytest

import methods
from bopdist_eval.data.datasets import BopDataset
from bopdist_eval.evaluate.harness import CropRequest, run_evaluation
from bopdist_eval.io import DataFileError, read_json


@pytest.fixture(scope="module")
def test_split(tiny_synth_root):
    return BopDataset(tiny_synth_root, "synth", "test")


def _requests(dataset: BopDataset, count: int = 2) -> list[CropRequest]:
    scene_id = dataset.scene_ids[0]
    info = read_json(dataset.scene_path(scene_id) / "scene_gt_info.json")
    im_id = min(dataset.scene_gt(scene_id))
    image = dataset.load_image(dataset.rgb_path(scene_id, im_id))
    out = []
    for gt in dataset.scene_gt(scene_id)[im_id][:count]:
        out.append(CropRequest(scene_id, im_id, gt.obj_id, gt.gt_id, tuple(info[str(im_id)][gt.gt_id]["bbox_visib"]),
                               "gt", dataset.camera_K(scene_id, im_id), image))
    return out


def _method(model, cache, **params):
    return methods.get_method("corr2distrib")(weights=str(model), cache_dir=str(cache), **params)


def test_registered_by_name_with_checked_parameters(trained, tmp_path):
    _, model = trained
    assert "corr2distrib" in methods.available_methods()
    method = _method(model, tmp_path, k=3, tau_corr="0.7", refine="false")
    config = method.config()
    assert config["inference"]["k"] == 3 and config["inference"]["tau_corr"] == 0.7
    assert config["inference"]["refine"] is False and len(config["weights_sha256"]) == 64
    with pytest.raises(DataFileError, match="unknown parameter.*tau_cor\\b"):
        _method(model, tmp_path, tau_cor=0.7)
    with pytest.raises(DataFileError, match="weights not found"):
        methods.get_method("corr2distrib")(weights=str(tmp_path / "missing.pt"))


def test_stage1_cache_is_reused_when_only_k_and_tau_change(trained, test_split, tmp_path):
    _, model = trained
    requests = _requests(test_split)
    first = _method(model, tmp_path / "cache")
    fresh = [first.predict(r) for r in requests]
    assert all("network" in p.timing for p in fresh)
    entries = sorted((tmp_path / "cache").rglob("*.npz"))
    assert len(entries) == len(requests)
    again = [_method(model, tmp_path / "cache").predict(r) for r in requests]
    assert all("stage1_cached" in p.timing and "network" not in p.timing for p in again)
    for a, b in zip(fresh, again):  # cached stage 1 gives the very same poses
        np.testing.assert_array_equal(a.R, b.R)
        np.testing.assert_array_equal(a.scores, b.scores)
    uncached = [_method(model, "").predict(r) for r in requests]
    for a, b in zip(fresh, uncached):
        np.testing.assert_array_equal(a.R, b.R)
    swept = _method(model, tmp_path / "cache", k=3, tau_corr=0.8, tau_dens=2, tau_score=0.5)
    assert all("stage1_cached" in swept.predict(r).timing for r in requests)
    moved = CropRequest(**{**requests[0].__dict__, "box": tuple(np.add(requests[0].box, (2, 0, 0, 0)))})
    assert "network" in first.predict(moved).timing  # another crop is never served a stale entry
    assert len(sorted((tmp_path / "cache").rglob("*.npz"))) == len(requests) + 1


def test_runs_through_the_harness(trained, test_split, tmp_path):
    _, model = trained
    summary = run_evaluation(_method(model, tmp_path / "cache", tau_dens=0, max_groups=8), test_split, tmp_path / "run",
                             progress=False)
    for name in ("predictions.csv", "distrib.json", "single.json", "config.json", "timing.json"):
        assert (tmp_path / "run" / name).exists()
    timing = read_json(tmp_path / "run" / "timing.json")
    assert timing["crops"] > 0 and "network" in timing["stages_total"]
    assert set(summary.distrib) >= {"mpd", "msd"}
    assert read_json(tmp_path / "run" / "config.json")["method_config"]["inference"]["tau_dens"] == 0
