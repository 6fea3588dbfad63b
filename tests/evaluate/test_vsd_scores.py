"""VSD in the BOP'19 protocol: a box scene with a ray-cast test depth (known answers, a brute-force
VSD on ray-cast depths for random poses), depth problems, and the GT as a submission (AR_VSD = 1)."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy.spatial.transform import Rotation

from bopdist_eval import Bop19Params, PoseResults, score_bop19
from bopdist_eval.io import DataFileError, DataFileWarning
from bopdist_eval.metrics.vsd import VSD_TAUS
from tests.conftest import renderer_unavailable, write_ascii_ply
from tests.render.raycast import cast_scene

W, H = 160, 120
K = np.array([[300.0, 0.0, 79.5], [0.0, 300.0, 59.5], [0.0, 0.0, 1.0]])
AUTO = Bop19Params(vsd="auto")
BOX = trimesh.creation.box((40.0, 40.0, 40.0))
PLATE = trimesh.creation.box((80.0, 80.0, 4.0))
WALL = (np.array([[-2000.0, -2000.0, 800.0], [2000.0, -2000.0, 800.0], [2000.0, 2000.0, 800.0],
                  [-2000.0, 2000.0, 800.0]]), np.array([[0, 1, 2], [0, 2, 3]]))
MESHES = {1: (BOX.vertices, BOX.faces), 2: (PLATE.vertices, PLATE.faces), 0: WALL}
# GT 0: the box, turned, in the middle; GT 1: the plate, nearer, on the right (an occluder).
GT_POSES = [(1, Rotation.from_euler("xyz", [20, 30, 10], degrees=True).as_matrix(), np.array([0.0, 0.0, 400.0])),
            (2, np.eye(3), np.array([50.0, 0.0, 250.0]))]


def rays() -> np.ndarray:
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    return (np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T).reshape(-1, 3)


def ray_depth(instances) -> np.ndarray:
    """(H, W) z depth of the nearest surface of ``instances`` by ray casting, 0 where none."""
    depth = cast_scene(rays(), MESHES, instances)[0].reshape(H, W)
    return np.where(np.isfinite(depth), depth, 0.0)


def write_box_dataset(root, scenes=(1,), depth_scenes=(1,), poses=GT_POSES):
    """BOP root with dataset "vsdbox" (160 x 120 images), one image per scene (GTs: ``poses``); the
    test depth of the scenes in ``depth_scenes`` ray cast (the GT objects before a wall at 800 mm)."""
    dataset = root / "vsdbox"
    models = dataset / "models_eval"
    models.mkdir(parents=True)
    for obj_id, mesh in ((1, BOX), (2, PLATE)):
        write_ascii_ply(models / f"obj_{obj_id:06d}.ply", mesh.vertices, mesh.faces)
    info = {str(o): {"diameter": float(np.linalg.norm(m.extents))} for o, m in ((1, BOX), (2, PLATE))}
    (models / "models_info.json").write_text(json.dumps(info))
    (dataset / "dataset_params.json").write_text(json.dumps({"image_size": {"test": [W, H]}}))
    depth = ray_depth([*poses, (0, np.eye(3), np.zeros(3))])
    targets = []
    for scene_id in scenes:
        scene = dataset / "test" / f"{scene_id:06d}"
        scene.mkdir(parents=True)
        gts = [{"obj_id": o, "cam_R_m2c": R.ravel().tolist(), "cam_t_m2c": t.tolist()} for o, R, t in poses]
        (scene / "scene_gt.json").write_text(json.dumps({"0": gts}))
        (scene / "scene_gt_info.json").write_text(json.dumps({"0": [{"visib_fract": 0.9}, {"visib_fract": 1.0}]}))
        (scene / "scene_camera.json").write_text(json.dumps({"0": {"cam_K": K.ravel().tolist(), "depth_scale": 0.1}}))
        if scene_id in depth_scenes:
            (scene / "depth").mkdir()
            Image.fromarray(np.round(depth * 10).astype(np.uint16)).save(scene / "depth" / "000000.png")
        targets += [{"scene_id": scene_id, "im_id": 0, "obj_id": o, "inst_count": 1} for o in (1, 2)]
    (dataset / "test_targets_bop19.json").write_text(json.dumps(targets))
    from bopdist_eval import BopDataset

    return BopDataset(root, "vsdbox", "test")


@pytest.fixture
def box_dataset(tmp_path):
    reason = renderer_unavailable()
    if reason:
        pytest.skip(reason)
    return write_box_dataset(tmp_path / "bop")


def box_results(poses, scene_id=1):
    """One estimate per (obj_id, R, t) of ``poses`` in image (scene_id, 0), scores decreasing."""
    n = len(poses)
    return PoseResults.from_arrays(np.full(n, scene_id), np.zeros(n, int), np.array([p[0] for p in poses]),
                                   np.linspace(1.0, 0.5, n), np.stack([p[1] for p in poses]),
                                   np.stack([p[2] for p in poses]), np.ones(n), name="box")


def box_vsd(score) -> np.ndarray:
    """(T,) e_VSD of the box's estimate against the box's GT."""
    item = next(i for i in score.errors if i.obj_id == 1)
    return item.vsd[:, 0, list(item.gt_ids).index(0)]


def brute_force_vsd(depth_test, depth_est, depth_gt, diameter, taus, delta=15.0):
    """The reference formula pixel by pixel, in plain Python (no numpy masks)."""
    counts = [0] * len(taus)
    union = 0
    for v in range(H):
        for u in range(W):
            x, y = (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]
            scale = math.sqrt(x * x + y * y + 1.0)  # distance per unit of z along this pixel's ray
            test, est, gt = (float(d) * scale for d in (depth_test[v, u], depth_est[v, u], depth_gt[v, u]))
            gt_visible = gt > 0 and (test == 0 or gt - test <= delta)
            est_visible = est > 0 and (test == 0 or est - test <= delta or gt_visible)
            if not (gt_visible or est_visible):
                continue
            union += 1
            for k, tau in enumerate(taus):
                if not (gt_visible and est_visible) or abs(est - gt) / diameter >= tau:
                    counts[k] += 1
    return np.ones(len(taus)) if union == 0 else np.array(counts) / union


def test_gt_poses_score_vsd_one(box_dataset):
    gt = box_results(GT_POSES)
    score = score_bop19(gt, box_dataset, params=AUTO)
    assert set(score.metrics) == {"mssd", "mspd", "vsd"}
    vsd = score.metrics["vsd"]
    assert vsd.AR == 1.0 and vsd.grid.shape == (10, 10) and vsd.targets_count == 2
    assert box_vsd(score).tolist() == [0.0] * 10
    assert score.AR == pytest.approx(np.mean([score.metrics[m].AR for m in ("vsd", "mssd", "mspd")]))
    out = score.to_dict()["vsd"]
    assert out["taus"] == list(VSD_TAUS) and np.array(out["recalls"]).shape == (10, 10) and out["AR"] == 1.0
    assert score.ar_definition() == "AR = mean(AR_MSSD, AR_MSPD, AR_VSD)"
    # Under another GT source with a shared cache (bopdist score --compare): VSD is not rendered again.
    from bopdist_eval import IdentityGT
    from bopdist_eval.evaluate import vsd_errors

    cache = {}
    first = score_bop19(gt, box_dataset, params=AUTO, vsd_cache=cache)
    rendered = vsd_errors.vsd_error_matrices
    try:
        vsd_errors.vsd_error_matrices = None  # a second render would fail
        again = score_bop19(gt, box_dataset, IdentityGT(), params=AUTO, vsd_cache=cache)
    finally:
        vsd_errors.vsd_error_matrices = rendered
    assert again.metrics["vsd"].recalls == first.metrics["vsd"].recalls == vsd.recalls
    # The library default leaves VSD out: the same MSSD/MSPD numbers.
    plain = score_bop19(gt, box_dataset)
    assert set(plain.metrics) == {"mssd", "mspd"} and plain.metrics["mssd"].recalls == score.metrics["mssd"].recalls


def test_shift_along_the_viewing_axis_and_occluded_estimate(tmp_path):
    if renderer_unavailable():
        pytest.skip(renderer_unavailable())
    # The box face-on, centred: only its front face (z = 380 mm) shows, u, v in 64..95; the plate (front
    # face at 248 mm, u >= 91.6) hides columns 92..95: the GT's visible surface is 28 x 32 pixels.
    face_on = [(1, np.eye(3), np.array([0.0, 0.0, 400.0])), GT_POSES[1]]
    dataset = write_box_dataset(tmp_path / "bop", poses=face_on)
    (_, R, t), plate = face_on
    diameter = dataset.geometry(1).diameter
    # 0.32 diameters (22.2 mm) farther: its front face covers u, v in 65..94, inside the GT's; visible
    # where it lies on the GT's visible surface (27 x 30 pixels), hidden behind the plate elsewhere. On
    # the common pixels the distance differs by 0.32 d times 1 to 1.003: e = 1 for τ <= 0.3, and for
    # τ >= 0.35 only the GT's visible pixels it leaves count: (28·32 - 27·30) / (28·32).
    shifted = box_results([(1, R, t + [0.0, 0.0, 0.32 * diameter]), plate])
    score = score_bop19(shifted, dataset, params=AUTO)
    left = (28 * 32 - 27 * 30) / (28 * 32)
    assert box_vsd(score).tolist() == [1.0] * 6 + [left] * 4
    # Recall: 0 for τ <= 0.3; for τ >= 0.35 e = 0.096 is below θ from θ = 0.1 on; the plate always right.
    box_hits = np.zeros((10, 10))
    box_hits[6:, 1:] = 1
    assert np.array_equal(score.metrics["vsd"].grid, (box_hits + 1) / 2)
    assert score.metrics["vsd"].AR == pytest.approx((36 / 100 + 1) / 2)
    # Behind the plate, off the GT's silhouette (but near enough for the sphere test): e = 1 at every τ.
    hidden = box_results([(1, np.eye(3), np.array([55.0, 0.0, 400.0])), plate])
    score = score_bop19(hidden, dataset, params=AUTO)
    assert box_vsd(score).tolist() == [1.0] * 10
    assert score.metrics["vsd"].AR == 0.5  # the plate's estimate (its GT pose) is right everywhere


@pytest.mark.parametrize("seed", [0, 1, *(pytest.param(s, marks=pytest.mark.slow) for s in range(2, 12))])
def test_vsd_matches_a_brute_force_on_ray_cast_depth(box_dataset, seed):
    """Two random poses near the GT per seed (seeds 0, 1 by default; 2..11 with -m slow)."""
    rng = np.random.default_rng(seed)
    obj, R, t = GT_POSES[0]
    depth_test = box_dataset.load_image(box_dataset.scene_path(1) / "depth" / "000000.png") * 0.1
    depth_gt = ray_depth([GT_POSES[0]])
    diameter = box_dataset.geometry(1).diameter
    for _ in range(2):
        R_est = Rotation.from_rotvec(rng.normal(0, 0.15, 3)).as_matrix() @ R
        t_est = t + rng.uniform(-12, 12, 3)
        score = score_bop19(box_results([(1, R_est, t_est), GT_POSES[1]]), box_dataset, params=AUTO)
        expected = brute_force_vsd(depth_test, ray_depth([(1, R_est, t_est)]), depth_gt, diameter, VSD_TAUS)
        # Rasterised vs ray-cast silhouettes may differ on edge pixels only.
        assert np.max(np.abs(box_vsd(score) - expected)) <= 0.01, (box_vsd(score), expected)
        assert 0.0 < expected[-1] < 1.0  # a partial overlap: neither trivial answer


def test_an_absurd_estimate_on_the_gts_viewing_ray_is_just_wrong(box_dataset):
    """t ~ 1e305 along the GT's ray passes the sphere-projection test (same projected centre) but lies
    beyond the far plane and overflows a projection: nothing renders, e = 1 (no crash, no warning)."""
    obj, R, t = GT_POSES[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        score = score_bop19(box_results([(1, R, t * 1e305), GT_POSES[1]]), box_dataset, params=AUTO)
    assert box_vsd(score).tolist() == [1.0] * 10


def test_depth_for_some_scenes_only_is_a_warning_and_vsd_covers_those(tmp_path):
    if renderer_unavailable():
        pytest.skip(renderer_unavailable())
    dataset = write_box_dataset(tmp_path / "bop", scenes=(1, 2), depth_scenes=(1,))
    results = PoseResults.from_arrays(np.array([1, 1, 2, 2]), np.zeros(4, int), np.array([1, 2, 1, 2]),
                                      np.ones(4), np.stack([p[1] for p in GT_POSES] * 2),
                                      np.stack([p[2] for p in GT_POSES] * 2), np.ones(4))
    with pytest.warns(DataFileWarning, match="AR_VSD over the 1 of 2 target images"):
        score = score_bop19(results, dataset, params=AUTO)
    vsd = score.metrics["vsd"]
    assert (vsd.images_with_depth, vsd.images, vsd.targets_count, vsd.AR) == (1, 2, 2, 1.0)
    assert score.metrics["mssd"].targets_count == 4
    assert "scenes without a depth folder: 2" in score.ar_definition()


def test_missing_and_corrupt_depth_files_are_data_file_errors(box_dataset, capsys):
    gt = box_results(GT_POSES)
    path = box_dataset.scene_path(1) / "depth" / "000000.png"
    path.write_bytes(b"not a png")
    with pytest.raises(DataFileError, match="000000.png: cannot read the depth image"):
        score_bop19(gt, box_dataset, params=AUTO)
    path.unlink()
    with pytest.raises(DataFileError, match="000000.png: depth image not found"):
        score_bop19(gt, box_dataset, params=AUTO)
    from bopdist_eval.cli import main
    from tests.conftest import write_gt_results

    submission = write_gt_results(box_dataset, box_dataset.path.parent.parent / "gt_vsdbox-test.csv")
    assert main(["score", str(submission), "--bop-path", str(box_dataset.path.parent), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("bopdist: error: ") and err[-1].endswith(
        "000000.png: depth image not found (the scene has a depth folder, so every target image needs its "
        "depth image for VSD)")


def test_without_depth_vsd_is_absent_and_said(tiny_dataset):
    from tests.evaluate.test_bop19_scores import gt_as_results

    score = score_bop19(gt_as_results(tiny_dataset), tiny_dataset, params=AUTO)
    assert set(score.metrics) == {"mssd", "mspd"}
    assert score.ar_definition() == "AR = mean(AR_MSSD, AR_MSPD): no test depth images, so no VSD (AR_VSD absent)"
    assert score.to_dict()["AR_definition"] == score.ar_definition()


def test_gt_submission_on_the_tiny_synthetic_split_has_ar_vsd_one(tiny_synth_root):
    from bopdist_eval import BopDataset
    from tests.conftest import write_gt_results

    dataset = BopDataset(tiny_synth_root, "synth", "test")
    from bopdist_eval import read_results

    submission = write_gt_results(dataset, tiny_synth_root.parent / "vsd_gt" / "gt_synth-test.csv")
    with warnings.catch_warnings():
        warnings.simplefilter("error", DataFileWarning)  # every image has depth: no warning
        score = score_bop19(read_results(submission), dataset, params=AUTO)
    vsd = score.metrics["vsd"]
    assert vsd.AR == 1.0 and vsd.images_with_depth == vsd.images == 6 and vsd.targets_count > 0
    assert score.AR == 1.0
    assert all(float(item.vsd.max(initial=0.0)) <= 1.0 for item in score.errors)
