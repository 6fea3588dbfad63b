"""The synthetic dataset: BOP layout, loading, GT scoring AR = 1, determinism, resume, coordinates."""

from __future__ import annotations

import numpy as np
import pytest

from bopdist_eval import PoseResults, score_bop19
from bopdist_eval.data.datasets import BopDataset
from bopdist_eval.io import DataFileError, read_json
from bopdist_eval.synth.dataset import PRESETS, generate_dataset, object_coordinates


from tests.conftest import renderer_unavailable

pytestmark = pytest.mark.skipif(renderer_unavailable() is not None, reason=str(renderer_unavailable()))


@pytest.fixture(scope="module")
def tiny_root(tiny_synth_root):
    return tiny_synth_root


def test_layout_and_loading(tiny_root):
    path = tiny_root / "synth"
    for name in ("models", "models_eval", "test", "train_pbr"):
        assert (path / name).is_dir()
    dataset = BopDataset(tiny_root, "synth", "test")
    assert dataset.model_type == "eval" and dataset.image_width == 720
    scene = dataset.scene_gt(1)
    assert len(scene) == PRESETS["tiny"].test_images_per_scene
    assert all(3 <= len(gts) <= 8 for gts in scene.values())
    targets = dataset.targets
    assert targets and all(t.inst_count >= 1 for t in targets)
    info = read_json(path / "test" / "000001" / "scene_gt_info.json")
    for im_id, gts in scene.items():
        for gt in gts:
            entry = info[str(im_id)][gt.gt_id]
            assert 0.0 <= entry["visib_fract"] <= 1.0
            visib = dataset.load_image(dataset.mask_path(1, im_id, gt.gt_id)) > 0
            full = dataset.load_image(dataset.mask_path(1, im_id, gt.gt_id, visible=False)) > 0
            assert visib.sum() == entry["px_count_visib"] and not np.any(visib & ~full)
    train = BopDataset(tiny_root, "synth", "train_pbr")
    assert train.rgb_path(1, 0).suffix == ".jpg"


def test_ground_truth_as_a_submission_scores_one(tiny_root):
    dataset = BopDataset(tiny_root, "synth", "test")
    rows = [(s, im, g) for s in dataset.scene_ids for im, gts in dataset.scene_gt(s).items() for g in gts]
    results = PoseResults.from_arrays(
        np.array([s for s, _, _ in rows]), np.array([im for _, im, _ in rows]), np.array([g.obj_id for *_, g in rows]),
        # Scores = visibility: BOP keeps the inst_count best-scored estimates per image and object,
        # which must be those of the target (most visible) instances.
        np.array([g.visib_fract for *_, g in rows]), np.stack([g.R for *_, g in rows]), np.stack([g.t for *_, g in rows]),
        np.full(len(rows), 1.0), name="gt")
    score = score_bop19(results, dataset)
    for metric in score.metrics.values():
        assert metric.AR == 1.0 and metric.targets_count == sum(t.inst_count for t in dataset.targets)


def test_deterministic_across_workers_and_resumable(tiny_root, tmp_path):
    generate_dataset(tmp_path, "tiny", splits=("test",), workers=1, progress=False)
    ours, theirs = tmp_path / "synth" / "test", tiny_root / "synth" / "test"
    for relative in ("000001/scene_gt.json", "000002/scene_gt_info.json", "000001/rgb/000000.png",
                     "000002/depth/000002.png", "000001/mask_visib/000001_000000.png"):
        assert (ours / relative).read_bytes() == (theirs / relative).read_bytes(), relative
    # Resume: only the incomplete scene is rendered again, to the same bytes.
    before = (ours / "000002" / "rgb" / "000001.png").read_bytes()
    (ours / "000002" / "scene_gt_info.json").unlink()
    summary = generate_dataset(tmp_path, "tiny", splits=("test",), workers=1, progress=False)
    assert summary.scenes_written == {"test": 1} and summary.scenes_skipped == {"test": 1}
    assert (ours / "000002" / "rgb" / "000001.png").read_bytes() == before
    with pytest.raises(DataFileError, match="other settings.*seed"):
        generate_dataset(tmp_path, "tiny", seed=1, splits=("test",), progress=False)


def test_training_depth_gives_object_coordinates_on_the_surface(tiny_root):
    from scipy.ndimage import binary_erosion
    from scipy.spatial import cKDTree

    dataset = BopDataset(tiny_root, "synth", "train_pbr")
    depth_scale = dataset.scene_camera(1)[0]["depth_scale"]
    depth = dataset.load_image(dataset.scene_path(1) / "depth" / "000000.png").astype(np.float64) * depth_scale
    K = dataset.camera_K(1, 0)
    checked = 0
    for gt in dataset.scene_gt(1)[0]:
        mask = binary_erosion(dataset.load_image(dataset.mask_path(1, 0, gt.gt_id)) > 0, iterations=2)
        if mask.sum() < 50:
            continue
        _, xyz = object_coordinates(depth, K, gt.R, gt.t, mask)
        mesh = dataset.mesh(gt.obj_id)
        surface = cKDTree(mesh.sample(200_000, seed=0) if "seed" in mesh.sample.__code__.co_varnames
                          else mesh.sample(200_000))
        distances, _ = surface.query(xyz)
        # Depth quantised to 0.1 mm and a dense surface sample (~0.3 mm spacing): well under 1 mm.
        assert np.quantile(distances, 0.95) < 0.6, gt
        checked += 1
    assert checked >= 1


def test_procedural_models_killed_midway_are_written_again(tmp_path, monkeypatch):
    """write_models writes models/models_info.json, models_eval/models_info.json, synth_objects.json in
    that order: a run killed after the first must not count the models as written (they were, before)."""
    from bopdist_eval.synth import objects
    from bopdist_eval.synth.dataset import _prepare_models

    one_object = objects.synth_objects()[:1]
    monkeypatch.setattr(objects, "synth_objects", lambda *args, **kwargs: one_object)
    real_write = objects.atomic_write_json

    def killed_after_the_first_models_info(path, content, **options):
        real_write(path, content, **options)
        raise KeyboardInterrupt  # stands for the kill: nothing after this write happens

    monkeypatch.setattr(objects, "atomic_write_json", killed_after_the_first_models_info)
    with pytest.raises(KeyboardInterrupt):
        _prepare_models(tmp_path, None)
    assert (tmp_path / "models" / "models_info.json").exists() and not (tmp_path / "synth_objects.json").exists()
    monkeypatch.setattr(objects, "atomic_write_json", real_write)
    _prepare_models(tmp_path, None)
    for name in ("models/models_info.json", "models_eval/models_info.json", "synth_objects.json"):
        assert (tmp_path / name).exists(), name


def test_an_unreadable_scene_file_is_rendered_again_with_a_warning(tmp_path):
    from bopdist_eval.io import DataFileWarning
    from bopdist_eval.synth.dataset import _scene_complete

    scene = tmp_path / "000001"
    scene.mkdir()
    (scene / "scene_gt_info.json").write_text('{"0": [], "1": []}')
    assert _scene_complete(scene, 2) and not _scene_complete(scene, 3)
    for content in ('{"0": [', "[[], []]", "\xff"):
        (scene / "scene_gt_info.json").write_bytes(content.encode("latin-1"))
        with pytest.warns(DataFileWarning, match=r"000001/scene_gt_info\.json.*rendered again"):
            assert not _scene_complete(scene, 2)
