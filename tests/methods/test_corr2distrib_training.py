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
    command = ["train", "corr2distrib", "--dataset", "synth", "--bop-path", str(tiny_synth_root), "--quiet",
               "--out", str(tmp_path / "run"), *params, "--install", str(tmp_path / "weights" / "model.pt")]
    assert main(command) == 0
    assert "steps 4/4" in capsys.readouterr().out
    installed = load_checkpoint(tmp_path / "weights" / "model.pt")
    assert installed["step"] == 4 and installed["config"]["width"] == 0.125
    written = (tmp_path / "run" / "model.pt").read_bytes()
    assert main(command) == 0  # finished: nothing left to do, the same model.pt byte for byte
    assert (tmp_path / "run" / "model.pt").read_bytes() == written
    assert main(["train", "corr2distrib", "--dataset", "synth", "--bop-path", str(tiny_synth_root), "--quiet",
                 "--out", str(tmp_path / "run"), "--param", "widht=1"]) == 2
    assert "unknown training parameter 'widht'" in capsys.readouterr().err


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
