"""Training: crops from a BOP training split, resumable runs, weights-only checkpoints, the stage-1 cache."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bopdist_eval.data.datasets import BopDataset
from bopdist_eval.io import DataFileError
from methods.corr2distrib.data import CropParams, prepare_crops
from methods.corr2distrib.model import load_checkpoint
from methods.corr2distrib.train import preset_config, train

from tests.conftest import TINY


def test_crops_hold_object_coordinates_on_the_visible_pixels(train_split, tmp_path):
    crops = prepare_crops(train_split, tmp_path / "crops", CropParams(size=32, min_visible_pixels=10), progress=False)
    assert len(crops) > 5
    assert crops.rgb.shape == (len(crops), 32, 32, 3)
    visible = (crops.masks & 1).astype(bool)
    amodal = ((crops.masks >> 1) & 1).astype(bool)
    assert visible.sum() > 0 and not np.any(visible & ~amodal)  # visible pixels are inside the amodal mask
    i = int(np.argmax(visible.sum((1, 2))))
    v, u = np.nonzero(visible[i])
    points = crops.object_coordinates(np.full(len(v), i), v, u)
    model = train_split.model_points(int(crops.records["obj_id"][i]))
    assert np.all(points.min(0) >= model.min(0) - 2) and np.all(points.max(0) <= model.max(0) + 2)
    # Same parameters: the prepared folder is reused; other parameters: refused.
    assert len(prepare_crops(train_split, tmp_path / "crops", CropParams(size=32, min_visible_pixels=10),
                             progress=False)) == len(crops)
    with pytest.raises(DataFileError, match="other parameters"):
        prepare_crops(train_split, tmp_path / "crops", CropParams(size=64), progress=False)


def test_resumed_run_equals_an_uninterrupted_one(trained, train_split, tmp_path):
    out, model = trained
    straight = train(train_split, tmp_path / "straight", preset_config("cpu", **TINY), progress=False,
                     crops_dir=out / "crops")
    resumed, uninterrupted = load_checkpoint(model), load_checkpoint(straight)
    assert resumed["step"] == uninterrupted["step"] == 4
    assert "optimizer" not in resumed
    for part in ("query", "keys"):
        for name, tensor in resumed[part].items():
            assert torch.equal(tensor, uninterrupted[part][name]), name
    np.testing.assert_array_equal(resumed["history"], uninterrupted["history"])


def test_checkpoint_is_weights_only_data_with_its_config(trained):
    out, model = trained
    checkpoint = torch.load(model, weights_only=True)
    assert checkpoint["config"]["crop_size"] == 32 and checkpoint["config"]["preset"] == "cpu"
    assert checkpoint["config"]["obj_ids"] and len(checkpoint["history"]) == 4
    assert all(np.isfinite(row).all() for row in checkpoint["history"])
    assert (out / "losses.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "losses.csv").read_text().splitlines()[0] == "step,total,mask,nce,frame_rad"


class _NotData:
    pass


def test_code_in_a_checkpoint_is_refused(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"format": "corr2distrib", "version": 1, "payload": _NotData()}, path)
    with pytest.raises(DataFileError, match="weights-only"):
        load_checkpoint(path)


def test_resuming_with_another_configuration_is_refused(trained, train_split):
    out, _ = trained
    with pytest.raises(DataFileError, match="another configuration.*lr"):
        train(train_split, out, preset_config("cpu", **{**TINY, "lr": 0.5}), progress=False)


def test_unknown_training_parameter_is_named():
    with pytest.raises(ValueError, match="unknown training parameter 'widht'"):
        preset_config("cpu", widht=2)


def test_train_command_trains_resumes_and_installs(tiny_synth_root, tmp_path, capsys):
    from bopdist_eval.cli import main

    params = [f"--param={key}={value}" for key, value in TINY.items()]
    command = ["train", "--method", "corr2distrib", "--dataset", "synth", "--bop-path", str(tiny_synth_root),
               "--quiet", "--out", str(tmp_path / "run"), *params, "--install", str(tmp_path / "weights" / "model.pt")]
    assert main(command) == 0
    assert "steps 4/4" in capsys.readouterr().out
    installed = load_checkpoint(tmp_path / "weights" / "model.pt")
    assert installed["step"] == 4 and installed["config"]["width"] == 0.125
    written = (tmp_path / "run" / "model.pt").read_bytes()
    assert main(command) == 0  # finished: nothing left to do, the same model.pt byte for byte
    assert (tmp_path / "run" / "model.pt").read_bytes() == written
    assert main(["train", "--method", "corr2distrib", "--dataset", "synth", "--bop-path", str(tiny_synth_root),
                 "--quiet", "--out", str(tmp_path / "run"), "--param", "widht=1"]) == 2
    assert "unknown training parameter 'widht'" in capsys.readouterr().err


def test_training_through_the_method_api_into_its_default_folder(trained, train_split, tmp_path, monkeypatch, capsys):
    """api.trainer("corr2distrib")(TrainRequest): the preset and overrides of the request, the default
    run folder results/train/corr2distrib_<dataset>_<preset> (of the working directory)."""
    from bopdist_eval import api

    out, _ = trained
    monkeypatch.chdir(tmp_path)
    train_method = api.trainer("corr2distrib")
    request = api.TrainRequest(train_split, "cpu", dict(TINY), crops=out / "crops", progress=False)
    assert train_method(request) is None
    run = tmp_path / "results" / "train" / "corr2distrib_synth_cpu"
    assert load_checkpoint(run / "model.pt")["step"] == TINY["steps"]
    assert "steps 4/4" in capsys.readouterr().out
    with pytest.raises(DataFileError, match="^corr2distrib: unknown training parameter 'widht'"):
        train_method(api.TrainRequest(train_split, "cpu", {"widht": 1}, progress=False))
    with pytest.raises(DataFileError, match="unknown preset 'gpu'"):
        train_method(api.TrainRequest(train_split, "gpu", {}, progress=False))
    with pytest.raises(api.MethodError, match="has no training.*methods that train: corr2distrib"):
        api.trainer("corr2distrib-single")


def test_a_run_can_start_from_a_checkpoint_of_the_same_networks(trained, train_split, tmp_path):
    out, model = trained
    start = load_checkpoint(model)
    config = preset_config("cpu", **{**TINY, "steps": 2, "seed": 1, "init": str(model)})
    # With no step taken the weights are the init checkpoint's, and the run records which file it was.
    first = load_checkpoint(train(train_split, tmp_path / "continued", config, progress=False,
                                  max_steps=0).parent / "last.pt")
    for part in ("query", "keys"):
        for name, tensor in start[part].items():
            assert torch.equal(tensor, first[part][name]), name
    assert first["config"]["init"] == str(model) and len(first["config"]["init_sha256"]) == 64
    finished = load_checkpoint(train(train_split, tmp_path / "continued", config, progress=False))
    assert finished["step"] == 2 and finished["config"]["init_sha256"] == first["config"]["init_sha256"]
    assert any(not torch.equal(tensor, finished["query"][name]) for name, tensor in start["query"].items())


def test_a_run_resumes_without_its_init_checkpoint(trained, train_split, tmp_path):
    out, model = trained
    init = tmp_path / "init.pt"
    init.write_bytes(model.read_bytes())
    config = preset_config("cpu", **{**TINY, "steps": 2, "init": str(init)})
    train(train_split, tmp_path / "run", config, progress=False, max_steps=1, crops_dir=out / "crops")
    recorded = load_checkpoint(tmp_path / "run" / "last.pt")["config"]["init_sha256"]
    init.unlink()
    finished = load_checkpoint(train(train_split, tmp_path / "run", config, progress=False, crops_dir=out / "crops"))
    assert finished["step"] == 2 and finished["config"]["init_sha256"] == recorded
    # A fresh run needs it, and says so.
    with pytest.raises(DataFileError, match="init.pt: checkpoint not found"):
        train(train_split, tmp_path / "fresh", config, progress=False, crops_dir=out / "crops")


def test_an_init_checkpoint_of_other_networks_is_refused(trained, train_split, tmp_path):
    out, model = trained
    config = preset_config("cpu", **{**TINY, "width": 0.25, "init": str(model)})
    with pytest.raises(DataFileError, match=r"init checkpoint of other networks \(width differ: width 0.125 there"):
        train(train_split, tmp_path / "run", config, progress=False, crops_dir=out / "crops")


def test_frame_smoothness_term_is_the_key_frames_turn_and_leaves_other_runs_alone(trained, train_split):
    from methods.corr2distrib.data import load_crops
    from methods.corr2distrib.model import build_networks
    from methods.corr2distrib.networks import frames_from_output
    from methods.corr2distrib.train import geodesic_angle, losses, make_batch, surface_samples

    out, model = trained
    checkpoint = load_checkpoint(model)
    query, keys = build_networks(checkpoint["config"])
    query.load_state_dict(checkpoint["query"])
    keys.load_state_dict(checkpoint["keys"])
    crops = load_crops(out / "crops")
    obj_ids = checkpoint["config"]["obj_ids"]
    surfaces = surface_samples(train_split, obj_ids, count=500)
    plain = preset_config("cpu", **{**TINY, "frame_smooth_weight": 0.0})
    smooth = preset_config("cpu", **{**TINY, "frame_smooth_weight": 0.5, "frame_smooth_mm": 3.0,
                                     "frame_smooth_start": 0.0})
    a, b = make_batch(crops, surfaces, plain, 7), make_batch(crops, surfaces, smooth, 7)
    # The term draws from a generator of its own: the batch is the plain run's, plus the offsets.
    assert a.offsets is None and torch.equal(a.images, b.images)
    assert all(np.array_equal(p, q) for p, q in zip(a.points, b.points))
    offsets = np.concatenate(b.offsets)
    assert offsets.shape == (sum(len(p) for p in b.points), 3) and 2.5 < offsets.std() < 3.5
    assert all(np.array_equal(p, q) for p, q in zip(b.offsets, make_batch(crops, surfaces, smooth, 7).offsets))
    with torch.no_grad():
        terms_a, terms_b = losses(query, keys, a, plain), losses(query, keys, b, smooth)
        assert "frame_smooth" not in terms_a
        expected = []
        for points, moved, obj_id in zip(b.points, b.offsets, b.obj_ids):
            frames = [frames_from_output(keys(obj_id, torch.from_numpy(x.astype(np.float32)))[1], plain.frame_repr)
                      for x in (points, points + moved)]
            expected.append(geodesic_angle(*frames).mean())
    torch.testing.assert_close(terms_b["frame_smooth"], torch.stack(expected).mean())
    torch.testing.assert_close(terms_b["total"], terms_a["total"] + 0.5 * terms_b["frame_smooth"])


def test_a_run_saved_before_a_field_existed_resumes_with_its_default(trained, train_split, tmp_path):
    out, model = trained
    run = tmp_path / "old"
    config = preset_config("cpu", **{**TINY, "steps": 3, "frame_smooth_weight": 0.0})
    train(train_split, run, config, progress=False, max_steps=1, crops_dir=out / "crops")
    checkpoint = load_checkpoint(run / "last.pt")
    for name in ("frame_smooth_weight", "frame_smooth_mm"):  # as a checkpoint written before these fields
        del checkpoint["config"][name]
    torch.save(checkpoint, run / "last.pt")
    assert load_checkpoint(train(train_split, run, config, progress=False, crops_dir=out / "crops"))["step"] == 3
    with pytest.raises(DataFileError, match="frame_smooth_weight differ"):
        train(train_split, run, preset_config("cpu", **{**TINY, "steps": 3, "frame_smooth_weight": 0.5}),
              progress=False, crops_dir=out / "crops")


def _train_command(root, out, *extra):
    return ["train", "--method", "corr2distrib", "--dataset", "synth", "--bop-path", str(root), "--quiet",
            "--out", str(out), *[f"--param={key}={value}" for key, value in TINY.items()], *extra]


def test_a_crops_folder_that_holds_no_crops_of_ours_is_refused(tiny_synth_root, tmp_path, capsys):
    from bopdist_eval.cli import main

    user = tmp_path / "userdir"
    (user / "parts").mkdir(parents=True)
    (user / "parts" / "mine.txt").write_text("precious\n")
    (user / "rgb.npy").write_text("keep\n")
    assert main(_train_command(tiny_synth_root, tmp_path / "run", "--crops", str(user))) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("bopdist: error: --crops ") and "holds no prepared crops" in err and "\n" not in err
    assert (user / "parts" / "mine.txt").read_text() == "precious\n" and (user / "rgb.npy").read_text() == "keep\n"
    assert not (tmp_path / "run" / "last.pt").exists()
    # The dataset folder itself (non-empty, no crops.json) is refused the same way, by the library too.
    dataset_folder = tiny_synth_root / "synth"
    before = sorted(p.name for p in dataset_folder.iterdir())
    with pytest.raises(DataFileError, match="holds no prepared crops"):
        prepare_crops(BopDataset(tiny_synth_root, "synth", "train_pbr"), dataset_folder, CropParams(size=32),
                      progress=False)
    assert sorted(p.name for p in dataset_folder.iterdir()) == before


def test_install_over_a_file_that_is_not_a_checkpoint_is_refused_before_training(tiny_synth_root, tmp_path, capsys):
    from bopdist_eval.cli import main

    target = tmp_path / "notes.pt"
    target.write_text("my notes\n")
    assert main(_train_command(tiny_synth_root, tmp_path / "run", "--install", str(target))) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"bopdist: error: --install {target}: ") and "did not write" in err and "\n" not in err
    assert target.read_text() == "my notes\n"
    assert not (tmp_path / "run" / "last.pt").exists() and not (tmp_path / "run" / "crops").exists()


def _killed_before_crops_json(dataset, folder, params, monkeypatch):
    """prepare_crops killed after the scenes were cut and joined, before crops.json (parts/ is left)."""
    import methods.corr2distrib.data as data

    real = data.atomic_write_json

    def write(path, content, *args, **kwargs):
        if path.name == "crops.json":
            raise KeyboardInterrupt
        return real(path, content, *args, **kwargs)

    monkeypatch.setattr(data, "atomic_write_json", write)
    with pytest.raises(KeyboardInterrupt):
        prepare_crops(dataset, folder, params, progress=False)
    monkeypatch.setattr(data, "atomic_write_json", real)
    assert list((folder / "parts").glob("*.npz")) and not (folder / "crops.json").exists()


@pytest.mark.parametrize("other", [dict(size=48), dict(size=32, seed=5)], ids=["crop_size", "seed"])
def test_crop_parts_of_other_parameters_are_cut_again_with_a_warning(train_split, tmp_path, monkeypatch, other):
    from bopdist_eval.io import DataFileWarning

    folder = tmp_path / "crops"
    _killed_before_crops_json(train_split, folder, CropParams(size=32), monkeypatch)
    (folder / "parts" / "mine.txt").write_text("precious\n")
    with pytest.warns(DataFileWarning, match="params.json: the .* prepared scene.*other parameters"):
        crops = prepare_crops(train_split, folder, CropParams(**other), progress=False)
    fresh = prepare_crops(train_split, tmp_path / "fresh", CropParams(**other), progress=False)
    assert crops.meta["params"] == fresh.meta["params"]
    np.testing.assert_array_equal(crops.rgb, fresh.rgb)
    np.testing.assert_array_equal(crops.records, fresh.records)
    # Only our parts were removed: the user's file (and so parts/) stays.
    assert sorted(p.name for p in (folder / "parts").iterdir()) == ["mine.txt"]
    assert not (tmp_path / "fresh" / "parts").exists()


def test_a_killed_crop_preparation_resumes_to_the_same_crops(train_split, tmp_path, monkeypatch):
    folder = tmp_path / "crops"
    _killed_before_crops_json(train_split, folder, CropParams(size=32), monkeypatch)
    (folder / "rgb.npy").write_bytes(b"half a file")  # a kill mid-join leaves no trusted .npy file
    crops = prepare_crops(train_split, folder, CropParams(size=32), progress=False)
    fresh = prepare_crops(train_split, tmp_path / "fresh", CropParams(size=32), progress=False)
    np.testing.assert_array_equal(crops.rgb, fresh.rgb)
    assert not [p for p in folder.iterdir() if p.name.startswith(".")]


def test_paper_preset_is_surfembs_optimiser_and_decoder():
    from methods.corr2distrib.train import learning_rate

    paper = preset_config("paper")
    assert (paper.crop_size, paper.width, paper.decoder_channels, paper.object_heads) == (
        224, 1.0, (512, 256, 256, 128, 64), True)
    assert paper.optimizer == "adam" and paper.schedule == "constant" and paper.warmup_steps == 2000
    assert learning_rate(paper, 0) == pytest.approx(1e-4 / 2000)
    assert learning_rate(paper, 1999) == pytest.approx(1e-4)
    assert learning_rate(paper, 90_000) == pytest.approx(1e-4)
    assert paper.lr * paper.key_lr_scale == pytest.approx(3e-5)
    cosine = preset_config("cpu", steps=1000, warmup_steps=100, lr=1.0)
    assert learning_rate(cosine, 100) == pytest.approx(1.0) and learning_rate(cosine, 999) < 1e-4
    with pytest.raises(ValueError, match="optimizer"):
        preset_config("cpu", optimizer="sgd")
    # --param decoder_channels=512,256,256,128,64 (text) or a JSON list: the same tuple.
    assert preset_config("cpu", decoder_channels="8,8,8,8,8").decoder_channels == (8,) * 5
    assert preset_config("cpu", decoder_channels=[8, 8, 8, 8, 8]).decoder_channels == (8,) * 5


def test_scheduled_terms_switch_on_at_their_fraction_of_the_run():
    config = preset_config("cpu", steps=100, frame_smooth_weight=1.0, frame_smooth_start=0.8,
                           frame_weight=1.0, frame_weight_late=3.0, frame_weight_start=0.5)
    assert [config.frame_smoothing_on(s) for s in (0, 79, 80, 99)] == [False, False, True, True]
    assert [config.frame_weight_at(s) for s in (0, 49, 50)] == [1.0, 1.0, 3.0]
    assert not preset_config("cpu", frame_smooth_weight=0.0).frame_smoothing_on(10**6)


def test_a_checkpoint_without_the_object_fields_has_one_shared_head(trained):
    from methods.corr2distrib.model import build_networks

    _, model = trained
    config = dict(load_checkpoint(model)["config"])
    assert config["object_heads"] is True  # the cpu preset's
    query, _ = build_networks(config)
    assert query.objects == len(config["obj_ids"]) > 1 and query.object_head is not None
    for name in ("object_heads", "global_frame", "decoder_channels"):  # as a checkpoint written before them
        del config[name]
    query, _ = build_networks(config)
    assert query.objects == 1 and query.object_head is None and query.global_frame is None
    # The bundled weights (cpu-v1: one shared head) load strictly into the networks their config rebuilds.
    from methods.corr2distrib.method import DEFAULT_WEIGHTS

    bundled = load_checkpoint(DEFAULT_WEIGHTS)
    query, keys = build_networks(bundled["config"])
    assert query.objects == 1
    query.load_state_dict(bundled["query"], strict=True)
    keys.load_state_dict(bundled["keys"], strict=True)


def test_negatives_are_fresh_surface_points_in_the_presets_and_a_fixed_pool_only_on_request(trained, train_split):
    # A fixed pool of negatives is a set the keys learn by heart (InfoNCE 1.8 against the run's own pool,
    # 21 against any other, measured on the T-LESS run): the cpu and paper presets draw fresh ones.
    from methods.corr2distrib.data import load_crops
    from methods.corr2distrib.train import TrainConfig, make_batch, negative_sources, surface_samples
    from bopdist_eval.geometry.surface import SurfaceSampler

    out, _ = trained
    crops = load_crops(out / "crops")
    obj_ids = sorted(int(o) for o in np.unique(crops.records["obj_id"]))
    assert preset_config("cpu").negative_pool == preset_config("paper").negative_pool == 0
    assert preset_config("cpu-v1").negative_pool == TrainConfig().negative_pool == 20000  # as the old runs did
    with pytest.raises(ValueError, match="negative_pool"):
        TrainConfig(negative_pool=-1)
    fresh = preset_config("cpu", **TINY)
    sources = negative_sources(train_split, obj_ids, fresh)
    assert all(isinstance(sources[o], SurfaceSampler) for o in obj_ids)
    a, b = make_batch(crops, sources, fresh, 3), make_batch(crops, sources, fresh, 4)
    assert all(n.shape == (fresh.negatives, 3) for n in a.negatives)
    drawn = np.concatenate(a.negatives + b.negatives)
    assert len(np.unique(drawn, axis=0)) == len(drawn)  # no point drawn twice, across steps
    # The same step draws the same points (a resumed run sees an uninterrupted one's batches).
    again = make_batch(crops, negative_sources(train_split, obj_ids, fresh), fresh, 3)
    assert all(np.array_equal(p, q) for p, q in zip(a.negatives, again.negatives))
    # Within the object's mesh (tests/geometry/test_surface.py tests the sampler's geometry itself).
    for negatives, obj_id in zip(a.negatives, a.obj_ids):
        mesh = train_split.mesh(obj_id)
        corners = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]
        lo, hi = corners.min((0, 1)), corners.max((0, 1))
        assert np.all(negatives >= lo - 1e-9) and np.all(negatives <= hi + 1e-9)
    pooled = preset_config("cpu", **{**TINY, "negative_pool": 300})
    pool = negative_sources(train_split, obj_ids, pooled)
    assert all(pool[o].shape == (300, 3) for o in obj_ids)
    expected = surface_samples(train_split, obj_ids, count=300, seed=pooled.seed)  # the pool the old runs drew
    assert all(np.array_equal(pool[o], expected[o]) for o in obj_ids)
    batch = make_batch(crops, pool, pooled, 3)
    for negatives, obj_id in zip(batch.negatives, batch.obj_ids):
        assert np.all(np.any(np.all(negatives[:, None] == pool[obj_id][None], axis=2), axis=1))


def test_a_run_saved_before_negative_pool_existed_resumes_only_as_the_pool_it_used(trained, train_split, tmp_path):
    import shutil

    out, _ = trained
    old = tmp_path / "old"
    shutil.copytree(out, old)
    checkpoint = torch.load(old / "last.pt", weights_only=False)
    del checkpoint["config"]["negative_pool"]      # as every checkpoint written before the field
    torch.save(checkpoint, old / "last.pt")
    with pytest.raises(DataFileError, match="negative_pool differ"):
        train(train_split, old, preset_config("cpu", **TINY), progress=False, crops_dir=out / "crops")
    resumed = train(train_split, old, preset_config("cpu", **{**TINY, "negative_pool": 20000}), progress=False,
                    crops_dir=out / "crops")
    assert load_checkpoint(resumed)["step"] == 4
