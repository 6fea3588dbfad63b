"""The Corr2Distrib adapter: registry, parameters, its context, the stage-1 and stage-2 caches, a run through the harness."""

from __future__ import annotations

import numpy as np
import pytest

from bopdist_eval import api
from bopdist_eval.api import CropRequest, MethodContext
from bopdist_eval.data.datasets import BopDataset
from bopdist_eval.evaluate.harness import run_evaluation
from bopdist_eval.gt import gt_source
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


def set_up(method, dataset: BopDataset):
    """What the harness does before the first crop."""
    method.setup(MethodContext(dataset, gt_source(dataset, "auto")))
    return method


def _method(model, cache, dataset: BopDataset | None = None, name: str = "corr2distrib", **params):
    method = api.build_method(name, {"weights": str(model), "cache_dir": str(cache), **params})
    return method if dataset is None else set_up(method, dataset)


def test_registered_by_name_with_checked_parameters(trained, tmp_path):
    from dataclasses import fields

    from methods.corr2distrib.inference import InferenceParams

    _, model = trained
    assert {"corr2distrib", "corr2distrib-single", "corr2distrib-oracle"} <= set(api.method_names())
    method = _method(model, tmp_path, k=3, tau_corr="0.7", refine="false")
    config = method.config()
    assert config["inference"]["k"] == 3 and config["inference"]["tau_corr"] == 0.7
    assert config["inference"]["refine"] is False and len(config["weights_sha256"]) == 64
    with pytest.raises(DataFileError, match="unknown parameter.*tau_cor\\b"):
        _method(model, tmp_path, tau_cor=0.7)
    with pytest.raises(DataFileError, match="weights not found"):
        api.build_method("corr2distrib", {"weights": str(tmp_path / "missing.pt")})
    # Its parameters and their defaults (InferenceParams' the only source of theirs), grid and training.
    parameters = api.method_parameters(api.method_class("corr2distrib"))
    assert list(parameters)[:6] == ["weights", "model_points", "models", "cache_dir", "threads", "seed"]
    assert {key: parameters[key] for key in ("k", "tau_corr", "tau_dens", "tau_score")} == {
        f.name: f.default for f in fields(InferenceParams) if f.name in ("k", "tau_corr", "tau_dens", "tau_score")}
    assert set(parameters) == {"weights", "model_points", "models", "cache_dir", "threads"} | {
        f.name for f in fields(InferenceParams)}
    oracle = api.method_parameters(api.method_class("corr2distrib-oracle"))
    assert list(oracle)[:2] == ["oracle", "frame_noise_deg"] and set(parameters) < set(oracle)
    assert api.sweep_grid(api.method_class("corr2distrib"))["k"] == [2, 3, 4, 5, 6]
    assert api.sweep_grid(api.method_class("corr2distrib-single")) == {}
    assert api.trainable_methods() == ["corr2distrib"]
    assert api.method_class("corr2distrib").train_presets == ("cpu", "cpu-v1", "paper")


def test_point_sets_come_from_the_evaluated_datasets_models(trained, test_split, tmp_path):
    """models: by default the evaluated dataset's folder (not the training models the checkpoint
    names); a folder without a target object's model is refused at setup, naming it and `models`."""
    import shutil

    _, model = trained
    method = _method(model, "", test_split)
    assert method.models_dir == test_split.models_dir
    assert method.config()["models"] == str(test_split.models_dir)
    partial = tmp_path / "models"
    partial.mkdir()
    first = min(t.obj_id for t in test_split.targets)
    shutil.copy(test_split.models_dir / f"obj_{first:06d}.ply", partial)
    with pytest.raises(DataFileError, match=rf"^corr2distrib: {partial}: no obj_XXXXXX.ply of target object\(s\) .*"
                                            rf"--param models={partial}"):
        _method(model, "", test_split, models=str(partial))
    with pytest.raises(DataFileError, match="no models folder"):  # predict before setup
        _method(model, "").point_set(first)
    # Weights without keys for a target object: refused before the first crop, not a KeyError mid-run.
    method.model.config["obj_ids"] = [first]
    with pytest.raises(DataFileError, match=rf"^corr2distrib: .*: trained on object\(s\) {first}, not on target "
                                            r"object\(s\) .* of synth/test \(pass --param weights=PATH\)$"):
        set_up(method, test_split)


def _entries(cache, stage: str) -> list:
    """The cache's files of one stage: stage 1 under <weights>/, stage 2 under <weights>/matches/."""
    return sorted(cache.glob("*/*.npz") if stage == "stage1" else cache.glob("*/matches/*.npz"))


def test_stage1_cache_is_reused_when_only_k_and_tau_change(trained, test_split, tmp_path):
    _, model = trained
    requests = _requests(test_split)
    first = _method(model, tmp_path / "cache", test_split)
    fresh = [first.predict(r) for r in requests]
    assert all("network" in p.timing and "correspondences" in p.timing for p in fresh)
    assert len(_entries(tmp_path / "cache", "stage1")) == len(requests)
    again = [_method(model, tmp_path / "cache", test_split).predict(r) for r in requests]
    assert all("stage1_cached" in p.timing and "network" not in p.timing for p in again)
    for a, b in zip(fresh, again):  # cached stage 1 gives the very same poses
        np.testing.assert_array_equal(a.R, b.R)
        np.testing.assert_array_equal(a.scores, b.scores)
    uncached = [_method(model, "", test_split).predict(r) for r in requests]
    for a, b in zip(fresh, uncached):
        np.testing.assert_array_equal(a.R, b.R)
        np.testing.assert_array_equal(a.scores, b.scores)
    swept = _method(model, tmp_path / "cache", test_split, k=3, tau_corr=0.8, tau_dens=2, tau_score=0.5)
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
    fresh = [_method(model, cache, test_split, **params).predict(r) for r in requests]
    assert all("correspondences" in p.timing and "correspondences_cached" not in p.timing for p in fresh)
    own = _entries(cache, "matches")
    assert len(own) == len(requests)
    again = [_method(model, cache, test_split, **params).predict(r) for r in requests]
    assert all("correspondences_cached" in p.timing and "correspondences" not in p.timing for p in again)
    uncached = [_method(model, "", test_split, **params).predict(r) for r in requests]
    assert any(len(p.scores) for p in fresh)
    for a, b, c in zip(fresh, again, uncached):  # the very same poses and scores, cached or not
        for other in (b, c):
            np.testing.assert_array_equal(a.R, other.R)
            np.testing.assert_array_equal(a.t, other.t)
            np.testing.assert_array_equal(a.scores, other.scores)
    # k, τ_dens and τ_score read the entries; τ_corr, the point set and the single-pose stage 2 do not.
    swept = _method(model, cache, test_split, k=3, tau_dens=1, tau_score=0.5, max_groups=8)
    assert all("correspondences_cached" in swept.predict(r).timing for r in requests)
    for other in (dict(tau_corr=0.8), dict(model_points=150), dict(seed=1)):
        method = _method(model, cache, test_split, **params, **other)
        assert all("correspondences" in method.predict(r).timing for r in requests)
    single = _method(model, cache, test_split, name="corr2distrib-single")
    assert all("correspondences" in single.predict(r).timing for r in requests)
    assert all("correspondences_cached" in single.predict(r).timing for r in requests)
    assert len(_entries(cache, "matches")) == 5 * len(requests)
    # A damaged entry is recomputed and replaced (and named in a warning).
    from bopdist_eval.io import DataFileWarning

    entry = own[0]
    entry.write_bytes(b"not an npz")
    with pytest.warns(DataFileWarning, match=rf"{entry.name}: unusable stage-2 cache entry"):
        for request in requests:
            _method(model, cache, test_split, **params).predict(request)
    with np.load(entry) as stored:
        assert set(stored.files) == {"row", "point", "mask_pixel", "log_normaliser"}


def test_runs_through_the_harness(trained, test_split, tmp_path):
    _, model = trained
    summary = run_evaluation(_method(model, tmp_path / "cache", tau_dens=0, max_groups=8), test_split,
                             tmp_path / "run", progress=False)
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
    fresh = _method(model, cache, test_split).predict(request)
    for stage, damage in (("stage1", lambda data: data[: len(data) // 2]), ("matches", lambda data: b"")):
        entry, = _entries(cache, stage)
        good = entry.read_bytes()
        entry.write_bytes(damage(good))
        with pytest.warns(DataFileWarning, match=rf"{entry.name}: unusable stage-[12] cache entry.*computed again"):
            again = _method(model, cache, test_split).predict(request)
        assert entry.read_bytes() == good
        np.testing.assert_array_equal(again.R, fresh.R)
        np.testing.assert_array_equal(again.scores, fresh.scores)
