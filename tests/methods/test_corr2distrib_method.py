"""The Corr2Distrib adapter: registry, parameters, the stage-1 and stage-2 caches, and a run through the harness."""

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


def _entries(cache, stage: str) -> list:
    """The cache's files of one stage: stage 1 under <weights>/, stage 2 under <weights>/matches/."""
    return sorted(cache.glob("*/*.npz") if stage == "stage1" else cache.glob("*/matches/*.npz"))


def test_stage1_cache_is_reused_when_only_k_and_tau_change(trained, test_split, tmp_path):
    _, model = trained
    requests = _requests(test_split)
    first = _method(model, tmp_path / "cache")
    fresh = [first.predict(r) for r in requests]
    assert all("network" in p.timing and "correspondences" in p.timing for p in fresh)
    assert len(_entries(tmp_path / "cache", "stage1")) == len(requests)
    again = [_method(model, tmp_path / "cache").predict(r) for r in requests]
    assert all("stage1_cached" in p.timing and "network" not in p.timing for p in again)
    for a, b in zip(fresh, again):  # cached stage 1 gives the very same poses
        np.testing.assert_array_equal(a.R, b.R)
        np.testing.assert_array_equal(a.scores, b.scores)
    uncached = [_method(model, "").predict(r) for r in requests]
    for a, b in zip(fresh, uncached):
        np.testing.assert_array_equal(a.R, b.R)
        np.testing.assert_array_equal(a.scores, b.scores)
    swept = _method(model, tmp_path / "cache", k=3, tau_corr=0.8, tau_dens=2, tau_score=0.5)
    assert all("stage1_cached" in swept.predict(r).timing for r in requests)
    moved = CropRequest(**{**requests[0].__dict__, "box": tuple(np.add(requests[0].box, (2, 0, 0, 0)))})
    assert "network" in first.predict(moved).timing  # another crop is never served a stale entry
    assert len(_entries(tmp_path / "cache", "stage1")) == len(requests) + 1
    assert not (tmp_path / "empty").exists() and not list(tmp_path.glob("*.npz"))


def test_stage2_cache_is_reused_when_only_k_tau_dens_and_tau_score_change(trained, test_split, tmp_path):
    _, model = trained
    requests = _requests(test_split)
    cache = tmp_path / "cache"
    params = dict(tau_dens=0, max_groups=8)
    fresh = [_method(model, cache, **params).predict(r) for r in requests]
    assert all("correspondences" in p.timing and "correspondences_cached" not in p.timing for p in fresh)
    own = _entries(cache, "matches")
    assert len(own) == len(requests)
    again = [_method(model, cache, **params).predict(r) for r in requests]
    assert all("correspondences_cached" in p.timing and "correspondences" not in p.timing for p in again)
    uncached = [_method(model, "", **params).predict(r) for r in requests]
    assert any(len(p.scores) for p in fresh)
    for a, b, c in zip(fresh, again, uncached):  # the very same poses and scores, cached or not
        for other in (b, c):
            np.testing.assert_array_equal(a.R, other.R)
            np.testing.assert_array_equal(a.t, other.t)
            np.testing.assert_array_equal(a.scores, other.scores)
    # k, τ_dens and τ_score read the entries; τ_corr, the point set and the single-pose stage 2 do not.
    swept = _method(model, cache, k=3, tau_dens=1, tau_score=0.5, max_groups=8)
    assert all("correspondences_cached" in swept.predict(r).timing for r in requests)
    for other in (dict(tau_corr=0.8), dict(model_points=150), dict(seed=1)):
        assert all("correspondences" in _method(model, cache, **params, **other).predict(r).timing for r in requests)
    single = methods.get_method("corr2distrib-single")(weights=str(model), cache_dir=str(cache))
    assert all("correspondences" in single.predict(r).timing for r in requests)
    assert all("correspondences_cached" in single.predict(r).timing for r in requests)
    assert len(_entries(cache, "matches")) == 5 * len(requests)
    # A damaged entry is recomputed and replaced (and named in a warning).
    from bopdist_eval.io import DataFileWarning

    entry = own[0]
    entry.write_bytes(b"not an npz")
    with pytest.warns(DataFileWarning, match=rf"{entry.name}: unusable stage-2 cache entry"):
        for request in requests:
            _method(model, cache, **params).predict(request)
    with np.load(entry) as stored:
        assert set(stored.files) == {"row", "point", "mask_pixel", "log_normaliser"}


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


def test_unusable_cache_entries_are_computed_again_with_a_warning(trained, test_split, tmp_path):
    """A stage-1 or stage-2 entry cut short, emptied or garbled (a traceback before for a cut-short .npz:
    zipfile.BadZipFile) is computed again, replaced, and named in a warning; the poses are the same."""
    from bopdist_eval.io import DataFileWarning

    _, model = trained
    request = _requests(test_split, count=1)[0]
    cache = tmp_path / "cache"
    fresh = _method(model, cache).predict(request)
    for stage, damage in (("stage1", lambda data: data[: len(data) // 2]), ("matches", lambda data: b"")):
        entry, = _entries(cache, stage)
        good = entry.read_bytes()
        entry.write_bytes(damage(good))
        with pytest.warns(DataFileWarning, match=rf"{entry.name}: unusable stage-[12] cache entry.*computed again"):
            again = _method(model, cache).predict(request)
        assert entry.read_bytes() == good
        np.testing.assert_array_equal(again.R, fresh.R)
        np.testing.assert_array_equal(again.scores, fresh.scores)
