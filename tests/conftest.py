"""Shared fixtures: the real T-LESS slice in ../shared (skipped when absent) and a tiny dataset."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
SLICE_RESULTS = SHARED_DATA / "results" / "tless"
SLICE_REFERENCE = SHARED_DATA / "reference" / "bop19_mssd_mspd_nosym_cad.json"


def require_shared():
    if not (SHARED_DATA / "bop" / "tless").is_dir():
        pytest.skip("../shared/data (the real T-LESS slice) is not present beside the repository")


@pytest.fixture(scope="session")
def slice_dataset():
    require_shared()
    from bopdist_eval import BopDataset

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # models_cad fallback warning, expected on the slice
        return BopDataset(SHARED_DATA / "bop", "tless", "test")


def write_ascii_ply(path: Path, vertices: np.ndarray, faces: np.ndarray | None = None) -> None:
    lines = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}",
             "property float x", "property float y", "property float z"]
    faces = np.zeros((0, 3), dtype=int) if faces is None else faces
    lines += [f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    lines += [" ".join(repr(float(c)) for c in v) for v in vertices]
    lines += ["3 " + " ".join(str(i) for i in f) for f in faces]
    path.write_text("\n".join(lines) + "\n")


def box_points(size=(40.0, 40.0, 20.0), per_axis=5) -> np.ndarray:
    """Points on the surface of an axis-aligned box centred at the origin."""
    axes = [np.linspace(-s / 2, s / 2, per_axis) for s in size]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    on_surface = np.any(np.isclose(np.abs(grid), np.array(size) / 2), axis=1)
    return grid[on_surface]


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.fixture
def tiny_dataset(tmp_path):
    """A BOP dataset "tiny": obj 1 a square box with a 4-fold symmetry about z, obj 2 asymmetric.

    Scene 1, image 0: two instances of obj 1 (gt 0, 1) and one of obj 2 (gt 2).
    """
    return make_tiny_dataset(tmp_path)


def make_tiny_dataset(folder: Path):
    """The dataset of the ``tiny_dataset`` fixture, in ``folder``/bop (for fixtures of a wider scope)."""
    root = folder / "bop"
    dataset = root / "tless"  # reuses T-LESS parameters (720 px wide images)
    models = dataset / "models_eval"
    models.mkdir(parents=True)
    square = box_points((80.0, 80.0, 20.0))
    brick = box_points((60.0, 30.0, 10.0))
    write_ascii_ply(models / "obj_000001.ply", square)
    write_ascii_ply(models / "obj_000002.ply", brick)
    four_fold = [np.vstack([np.hstack([rot_z(k * np.pi / 2), np.zeros((3, 1))]), [0, 0, 0, 1]]).ravel().tolist()
                 for k in (1, 2, 3)]
    info = {
        "1": {"diameter": float(np.linalg.norm([80, 80, 20])), "symmetries_discrete": four_fold},
        "2": {"diameter": float(np.linalg.norm([60, 30, 10]))},
    }
    (models / "models_info.json").write_text(json.dumps(info))
    scene = dataset / "test_primesense" / "000001"
    scene.mkdir(parents=True)
    gts = [
        {"obj_id": 1, "cam_R_m2c": rot_z(0.3).ravel().tolist(), "cam_t_m2c": [-100.0, 0.0, 800.0]},
        {"obj_id": 1, "cam_R_m2c": rot_z(-0.2).ravel().tolist(), "cam_t_m2c": [100.0, 20.0, 750.0]},
        {"obj_id": 2, "cam_R_m2c": np.eye(3).ravel().tolist(), "cam_t_m2c": [0.0, -120.0, 700.0]},
    ]
    (scene / "scene_gt.json").write_text(json.dumps({"0": gts}))
    (scene / "scene_gt_info.json").write_text(
        json.dumps({"0": [{"visib_fract": 0.9}, {"visib_fract": 0.8}, {"visib_fract": 1.0}]}))
    K = [1075.0, 0.0, 360.0, 0.0, 1075.0, 270.0, 0.0, 0.0, 1.0]
    (scene / "scene_camera.json").write_text(json.dumps({"0": {"cam_K": K, "depth_scale": 0.1}}))
    targets = [{"scene_id": 1, "im_id": 0, "obj_id": 1, "inst_count": 2},
               {"scene_id": 1, "im_id": 0, "obj_id": 2, "inst_count": 1}]
    (dataset / "test_targets_bop19.json").write_text(json.dumps(targets))
    from bopdist_eval import BopDataset

    return BopDataset(root, "tless", "test")


def renderer_unavailable() -> str | None:
    """Why headless OpenGL rendering does not work here, or None when it does."""
    try:
        from bopdist_eval.render.renderer import Renderer

        with Renderer(8, 8) as renderer:
            renderer.add_model(1, np.eye(3), np.array([[0, 1, 2]]))
            renderer.render(np.diag([10.0, 10.0, 1.0]), [])
    except Exception as error:  # noqa: BLE001 - any failure means: no headless GL here
        return f"no headless OpenGL renderer: {error}"
    return None


@pytest.fixture(scope="session")
def tiny_synth_root(tmp_path_factory):
    """BOP root holding the ``tiny`` synthetic dataset (both splits), rendered once per session."""
    reason = renderer_unavailable()
    if reason:
        pytest.skip(reason)
    from bopdist_eval.synth.dataset import PRESETS, generate_dataset

    root = tmp_path_factory.mktemp("bop")
    summary = generate_dataset(root, "tiny", workers=2, progress=False)
    assert summary.images == {"test": PRESETS["tiny"].test_images, "train_pbr": PRESETS["tiny"].train_images}
    return root


# A tiny Corr2Distrib run on the tiny synthetic dataset (the method, training and sweep tests).
TINY = dict(crop_size=32, width=0.125, siren_width=16, positives=32, negatives=32, batch_size=2, steps=4,
            checkpoint_every=2, model_points=200, warmup_steps=1)


@pytest.fixture(scope="session")
def train_split(tiny_synth_root):
    from bopdist_eval.data.datasets import BopDataset

    return BopDataset(tiny_synth_root, "synth", "train_pbr")


@pytest.fixture(scope="session")
def trained(train_split, tmp_path_factory):
    from methods.corr2distrib.model import load_checkpoint
    from methods.corr2distrib.train import preset_config, train

    out = tmp_path_factory.mktemp("run")
    config = preset_config("cpu", **TINY)
    train(train_split, out, config, progress=False, max_steps=2)
    assert (out / "last.pt").exists() and not (out / "model.pt").exists()
    assert load_checkpoint(out / "last.pt")["step"] == 2
    model = train(train_split, out, config, progress=False)  # resumes at step 2
    return out, model


def write_gt_results(dataset, path: Path, rotation: np.ndarray | None = None) -> Path:
    """A BOP19 results file at ``path`` (its name METHOD_DATASET-SPLIT.csv) holding every GT pose of
    ``dataset`` (score: the instance's visib_fract, time 1 s; ``rotation`` (3, 3), when given, composed
    on the model side: R_gt @ rotation) — a submission of known scores."""
    from bopdist_eval import PoseResults, write_results

    rows = [g for s in dataset.scene_ids for gts in dataset.scene_gt(s).values() for g in gts]
    R = np.stack([g.R if rotation is None else g.R @ rotation for g in rows])
    results = PoseResults.from_arrays(
        np.array([g.scene_id for g in rows]), np.array([g.im_id for g in rows]), np.array([g.obj_id for g in rows]),
        np.array([g.visib_fract for g in rows]), R, np.stack([g.t for g in rows]), np.full(len(rows), 1.0),
        name=path.stem)
    return write_results(path, results)
