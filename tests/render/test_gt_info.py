"""bopdist gt-info: masks and scene_gt_info.json against ray casting, on a small synthetic dataset and the slice."""

import json
import warnings

import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy.spatial.transform import Rotation

from bopdist_eval import BopDataset
from bopdist_eval.data.datasets import GTInstance
from bopdist_eval.cli import main
from bopdist_eval.io import DataFileError
from bopdist_eval.render.camera import PixelWindow, pixel_rays
from bopdist_eval.render.gt_info import GtInfoParams, bbox_2d, distance_image, write_gt_info
from tests.conftest import SHARED_DATA, require_shared, write_ascii_ply
from tests.render.raycast import cast_scene

WIDTH, HEIGHT = 160, 120
K = np.array([[200.0, 0.0, 79.3], [0.0, 201.0, 59.6], [0.0, 0.0, 1.0]])
DEPTH_SCALE = 0.1


def mini_meshes():
    box = trimesh.creation.box((60.0, 40.0, 20.0))
    sphere = trimesh.creation.icosphere(subdivisions=1, radius=20.0)
    return {1: (box.vertices, box.faces), 2: (sphere.vertices, sphere.faces)}


def mini_instances():
    """gt 0: a box; gt 1: a sphere in front of it; gt 2: a box half out of the image (left)."""
    return [
        (1, Rotation.from_euler("xyz", [0.21, -0.33, 0.17]).as_matrix(), np.array([3.1, -2.3, 400.0])),
        (2, Rotation.from_euler("z", 0.4).as_matrix(), np.array([21.7, 9.3, 331.0])),
        (1, Rotation.from_euler("xyz", [-0.1, 0.25, 0.6]).as_matrix(), np.array([-151.3, 1.7, 407.0])),
    ]


def ray_cast_image(instances, window=PixelWindow(0, 0, WIDTH, HEIGHT)):
    rays = pixel_rays(K, window).reshape(-1, 3)
    depth, instance, _ = cast_scene(rays, mini_meshes(), instances)
    shape = (window.height, window.width)
    return np.where(np.isfinite(depth), depth, 0.0).reshape(shape), instance.reshape(shape)


def scene_depth_image(instances):
    """A sensor-like depth image (mm): the GT scene, a wall hiding the sphere's right edge, a hole."""
    depth, _ = ray_cast_image(instances)
    depth = np.where(depth > 0, depth + 8.0, 600.0)  # objects measured 8 mm too far: within delta
    depth[:, 100:] = 300.0                          # a wall in front of everything
    depth[55:65, 84:90] = 0.0                       # no measurement where the sphere hides the box
    return depth


@pytest.fixture
def mini_dataset(tmp_path, gl_context_available):
    """A BOP dataset "mini" (160x120 images): image 0 without depth, image 1 with a depth image."""
    root = tmp_path / "bop"
    models = root / "mini" / "models_eval"
    models.mkdir(parents=True)
    for obj_id, (vertices, faces) in mini_meshes().items():
        write_ascii_ply(models / f"obj_{obj_id:06d}.ply", vertices, faces)
    (models / "models_info.json").write_text(json.dumps({"1": {"diameter": 74.8}, "2": {"diameter": 40.0}}))
    scene = root / "mini" / "test" / "000001"
    (scene / "rgb").mkdir(parents=True)
    (scene / "depth").mkdir()
    instances = mini_instances()
    entries = [{"obj_id": obj_id, "cam_R_m2c": R.ravel().tolist(), "cam_t_m2c": t.tolist()}
               for obj_id, R, t in instances]
    (scene / "scene_gt.json").write_text(json.dumps({"0": entries, "1": entries}))
    camera = {"cam_K": K.ravel().tolist(), "depth_scale": DEPTH_SCALE}
    (scene / "scene_camera.json").write_text(json.dumps({"0": camera, "1": camera}))
    for im_id in (0, 1):
        Image.fromarray(np.zeros((HEIGHT, WIDTH, 3), dtype=np.uint8)).save(scene / "rgb" / f"{im_id:06d}.png")
    raw = np.round(scene_depth_image(instances) / DEPTH_SCALE).astype(np.uint16)
    Image.fromarray(raw).save(scene / "depth" / "000001.png")
    return BopDataset(root, "mini", "test")


def read_mask(path):
    return np.asarray(Image.open(path)) > 0


def assert_masks_close(actual, expected, tolerance=2):
    """Equal up to ``tolerance`` pixels, for ties where an edge passes through a pixel centre."""
    assert np.count_nonzero(actual != expected) <= tolerance


def test_gt_info_matches_ray_casting(mini_dataset, tmp_path):
    out = tmp_path / "out"
    summary = write_gt_info(mini_dataset, out, progress=False)
    assert summary.scenes_written == [1] and summary.images == 2 and summary.instances == 6
    info = json.loads((out / "000001" / "scene_gt_info.json").read_text())
    assert list(info) == ["0", "1"]
    instances = mini_instances()
    scene_depth, scene_instance = ray_cast_image(instances)
    measured = scene_depth_image(instances)
    for gt_id, instance in enumerate(instances):
        alone_depth, _ = ray_cast_image([instance])
        silhouette = alone_depth > 0
        canvas = PixelWindow(-WIDTH, -HEIGHT, 3 * WIDTH, 3 * HEIGHT)
        canvas_silhouette = ray_cast_image([instance], canvas)[0] > 0
        ys, xs = np.nonzero(canvas_silhouette)
        expected_all = len(xs)
        for im_id, visible in (
                (0, scene_instance == gt_id),  # no depth image: the other GT objects occlude
                (1, ((distance_image(alone_depth, K) - distance_image(measured, K) <= 15.0) | (measured == 0))
                 & silhouette)):
            name = f"000{im_id:03d}_{gt_id:06d}.png"
            assert_masks_close(read_mask(out / "000001" / "mask" / name), silhouette)
            assert_masks_close(read_mask(out / "000001" / "mask_visib" / name), visible)
            entry = info[str(im_id)][gt_id]
            assert entry["px_count_all"] == pytest.approx(expected_all, abs=2)
            assert entry["px_count_visib"] == pytest.approx(visible.sum(), abs=2)
            assert entry["visib_fract"] == pytest.approx(entry["px_count_visib"] / entry["px_count_all"], abs=1e-12)
            assert entry["bbox_obj"] == pytest.approx(bbox_2d(xs - WIDTH, ys - HEIGHT), abs=1)
            visib_ys, visib_xs = np.nonzero(visible)
            assert entry["bbox_visib"] == pytest.approx(bbox_2d(visib_xs, visib_ys), abs=1)
            expected_valid = silhouette.sum() if im_id == 0 else (silhouette & (measured > 0)).sum()
            assert entry["px_count_valid"] == pytest.approx(expected_valid, abs=2)
    # What the scene is meant to test: occlusion by a GT object, truncation, a wall and a hole.
    image_0, image_1 = info["0"], info["1"]
    assert image_0[0]["visib_fract"] < 0.95 and image_0[1]["visib_fract"] == 1.0
    assert image_0[2]["px_count_all"] > image_0[2]["px_count_valid"] and image_0[2]["bbox_obj"][0] < 0
    assert image_1[1]["visib_fract"] < 1.0  # the wall
    assert image_1[0]["px_count_valid"] < image_1[0]["px_count_all"]  # the hole
    assert image_1[0]["visib_fract"] > image_0[0]["visib_fract"]  # "bop19": missing depth counts as visible


def test_gt_info_resumes_and_protects_dataset_files(mini_dataset, tmp_path, capsys):
    out = tmp_path / "out"
    assert write_gt_info(mini_dataset, out, progress=False).scenes_written == [1]
    again = write_gt_info(mini_dataset, out, progress=False)
    assert again.scenes_skipped == [1] and again.images == 0  # complete: skipped
    (out / "000001" / "mask_visib" / "000001_000002.png").unlink()
    assert write_gt_info(mini_dataset, out, progress=False).scenes_written == [1]  # incomplete: redone
    # Images in several runs: the scene file keeps both.
    partial = tmp_path / "partial"
    write_gt_info(mini_dataset, partial, im_ids=[1], progress=False)
    write_gt_info(mini_dataset, partial, im_ids=[0], progress=False)
    assert list(json.loads((partial / "000001" / "scene_gt_info.json").read_text())) == ["0", "1"]
    # Default output: a derived folder beside the split; in place needs --overwrite once files exist.
    assert write_gt_info(mini_dataset, progress=False).out_root == mini_dataset.path / "test_gtinfo"
    own = mini_dataset.split_path / "000001" / "scene_gt_info.json"
    shipped = json.dumps({im: [{"visib_fract": 0.5}] * 3 for im in ("0", "1")})  # as in the T-LESS slice
    own.write_text(shipped)
    with pytest.raises(DataFileError, match="dataset's own file; pass --overwrite"):
        write_gt_info(mini_dataset, mini_dataset.split_path, progress=False)
    assert own.read_text() == shipped
    assert main(["gt-info", "--bop-path", str(mini_dataset.root), "--dataset", "mini", "--quiet",
                 "--out", str(mini_dataset.split_path)]) == 2
    assert "pass --overwrite" in capsys.readouterr().err
    assert main(["gt-info", "--bop-path", str(mini_dataset.root), "--dataset", "mini", "--quiet",
                 "--out", str(mini_dataset.split_path), "--overwrite"]) == 0
    assert "2 images, 6 instances in 1 scenes" in capsys.readouterr().out
    assert len(json.loads(own.read_text())["1"]) == 3


def test_gt_info_parameters_are_checked():
    with pytest.raises(ValueError, match="occluders"):
        GtInfoParams(occluders="everything")
    with pytest.raises(ValueError, match="canvas_factor"):
        GtInfoParams(canvas_factor=2)


def test_gt_info_on_real_slice_images(tmp_path, gl_context_available):
    require_shared()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # models_cad fallback
        dataset = BopDataset(SHARED_DATA / "bop", "tless", "test")
    summary = write_gt_info(dataset, tmp_path, scene_ids=[1], im_ids=[1, 17], progress=False)
    assert summary.images == 2 and summary.instances == 8
    info = json.loads((tmp_path / "000001" / "scene_gt_info.json").read_text())
    scene_gt = dataset.scene_gt(1)
    rng = np.random.default_rng(0)
    for im_id in (1, 17):
        for gt_id, entry in enumerate(info[str(im_id)]):
            gt = scene_gt[im_id][gt_id]
            # The slice has no depth images: visibility from the other GT objects; the dataset's own
            # visib_fract came from real depth (sensor noise, holes), a little lower.
            assert 0.9 <= gt.visib_fract <= entry["visib_fract"] + 1e-9 <= 1.0 + 1e-9
            assert entry["px_count_all"] > 2000
            x, y, w, h = entry["bbox_obj"]
            assert 0 <= x and 0 <= y and x + w < 720 and y + h < 540
            mask = read_mask(tmp_path / "000001" / "mask" / f"{im_id:06d}_{gt_id:06d}.png")
            assert mask.sum() == entry["px_count_all"]
            if gt.obj_id not in (25, 29):  # ray casting the 80k-face models is slow; check the small ones
                continue
            mesh = dataset.mesh(gt.obj_id)
            ys, xs = np.meshgrid(np.arange(y - 2, y + h + 3), np.arange(x - 2, x + w + 3), indexing="ij")
            pick = rng.choice(ys.size, 200, replace=False)
            pixels = np.c_[ys.ravel()[pick], xs.ravel()[pick]]
            rays = pixel_rays(dataset.camera_K(1, im_id), PixelWindow(0, 0, 720, 540))[pixels[:, 0], pixels[:, 1]]
            _, hit, _ = cast_scene(rays, {gt.obj_id: (mesh.vertices, mesh.faces)}, [(gt.obj_id, gt.R, gt.t)])
            assert np.mean(mask[pixels[:, 0], pixels[:, 1]] == (hit == 0)) >= 0.99


def test_gt_info_resume_after_a_kill_and_over_an_unreadable_scene_file(mini_dataset, tmp_path):
    """A scene killed while its masks were written (temporaries beside them, no scene_gt_info.json) is
    redone to the same bytes, temporaries removed; an unreadable scene_gt_info.json (a traceback before
    for a list or a non-list entry) is computed again with a warning naming it."""
    from bopdist_eval.io import DataFileWarning

    out = tmp_path / "out"
    write_gt_info(mini_dataset, out, progress=False)
    expected = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    info = out / "000001" / "scene_gt_info.json"
    info.unlink()
    stale = [out / "000001" / "mask" / ".000000_000000.png.k9x8c7v6.tmp.png",
             out / "000001" / ".scene_gt_info.json.a1b2c3d4.tmp.json"]
    for path in stale:
        path.write_bytes(b"\x89PNG")
    assert write_gt_info(mini_dataset, out, progress=False).scenes_written == [1]
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == expected
    for content in ('{"0": [', "[]", '{"0": 3, "1": 3}'):
        info.write_text(content)
        with pytest.warns(DataFileWarning, match=r"scene_gt_info\.json.*computed again"):
            assert write_gt_info(mini_dataset, out, progress=False).scenes_written == [1]
        assert info.read_bytes() == expected[info]
    info.write_text("[]")  # --images keeps the other images' entries of a readable file only
    with pytest.warns(DataFileWarning, match=r"scene_gt_info\.json.*computed again"):
        write_gt_info(mini_dataset, out, im_ids=[0], progress=False)
    assert list(json.loads(info.read_text())) == ["0"]


def test_gt_info_does_not_need_the_scene_gt_info_it_rewrites(mini_dataset, capsys):
    """A dataset whose own scene_gt_info.json holds visib_fract 1.5: reading GT with it fails, but
    ``bopdist gt-info`` (default output folder) reads scene_gt.json alone and writes valid values."""
    own = mini_dataset.split_path / "000001" / "scene_gt_info.json"
    own.write_text(json.dumps({im: [{"visib_fract": 1.5}] * 3 for im in ("0", "1")}))
    with pytest.raises(DataFileError, match=r"scene_gt_info\.json: image 0, gt_id 0: visib_fract must be"):
        BopDataset(mini_dataset.root, "mini", "test").scene_gt(1)
    assert main(["gt-info", "--bop-path", str(mini_dataset.root), "--dataset", "mini", "--quiet"]) == 0, \
        capsys.readouterr().err
    written = json.loads((mini_dataset.path / "test_gtinfo" / "000001" / "scene_gt_info.json").read_text())
    assert [len(written[im]) for im in ("0", "1")] == [3, 3]
    assert all(0.0 <= entry["visib_fract"] <= 1.0 for entries in written.values() for entry in entries)
    assert written["0"][1]["visib_fract"] == 1.0 and written["0"][0]["visib_fract"] < 0.95  # as rendered


def test_gt_info_out_into_another_splits_scenes_needs_overwrite(mini_dataset, tmp_path):
    """--out another split's folder replaced its scene_gt_info.json and added masks beside its
    files (exit 0 before); --out inside a scene folder nested a scene there. A folder above --out
    that merely holds a folder named depth is no scene."""
    import shutil

    train = mini_dataset.path / "train"
    shutil.copytree(mini_dataset.scene_path(1), train / "000001")
    with pytest.raises(DataFileError, match=r"train/000001: a dataset's scene folder \(it holds scene_gt\.json\)"):
        write_gt_info(mini_dataset, train, progress=False)
    assert sorted(p.name for p in (train / "000001").iterdir()) == ["depth", "rgb", "scene_camera.json",
                                                                    "scene_gt.json"]
    assert write_gt_info(mini_dataset, train, overwrite=True, progress=False).scenes_written == [1]
    assert (train / "000001" / "mask_visib" / "000001_000002.png").exists()
    with pytest.raises(DataFileError, match=r"inside the dataset scene folder .*test/000001 \(it holds scene_gt"):
        write_gt_info(mini_dataset, mini_dataset.scene_path(1), progress=False)
    assert not (mini_dataset.scene_path(1) / "000001").exists()
    home = tmp_path / "home"
    (home / "depth").mkdir(parents=True)
    assert write_gt_info(mini_dataset, home / "gtinfo", progress=False).scenes_written == [1]


def test_truncated_silhouettes_count_the_image_masks_pixels(make_renderer):
    """A silhouette cut by the image border: its pixels inside the image are the mask's, whatever the
    canvas render rasterises along the border, so px_count_visib <= px_count_all (a synthetic render
    had 7,777 visible pixels of 7,776, visib_fract 1.0001, which the dataset reader refuses)."""
    from bopdist_eval.render.gt_info import image_gt_info

    renderer = make_renderer(WIDTH, HEIGHT)
    meshes = mini_meshes()
    for obj_id, (vertices, faces) in meshes.items():
        renderer.add_model(obj_id, np.asarray(vertices, np.float64), np.asarray(faces))
    rng = np.random.default_rng(3)
    truncated = rasters_differ = 0
    for index in range(200):
        obj_id = 1 + index % 2
        # Centres near an image border (a quarter of the object or more outside), random orientations.
        depth = rng.uniform(250.0, 450.0)
        border = rng.integers(4)
        u = [rng.uniform(-15, 15), WIDTH + rng.uniform(-15, 15), rng.uniform(0, WIDTH), rng.uniform(0, WIDTH)][border]
        v = [rng.uniform(0, HEIGHT), rng.uniform(0, HEIGHT), rng.uniform(-15, 15), HEIGHT + rng.uniform(-15, 15)][border]
        t = np.linalg.solve(K, [u * depth, v * depth, depth])
        gt = GTInstance(1, index, 0, obj_id, Rotation.random(random_state=index).as_matrix(), t, float("nan"))
        result = image_gt_info(renderer, K, [gt], {obj_id: np.asarray(meshes[obj_id][0])})
        entry, mask = result.infos[0], result.masks[0]
        x, y, w, h = entry["bbox_obj"]
        if entry["px_count_visib"] == 0:
            continue
        truncated += x < 0 or y < 0 or x + w >= WIDTH or y + h >= HEIGHT
        assert entry["px_count_visib"] <= entry["px_count_all"] and 0.0 < entry["visib_fract"] <= 1.0
        # Alone in the image and no depth image: every in-image silhouette pixel is visible.
        assert entry["px_count_visib"] == mask.sum() == result.masks_visib[0].sum()
        # px_count_all: the mask's pixels and the canvas render's outside the image.
        canvas = PixelWindow(-WIDTH, -HEIGHT, 3 * WIDTH, 3 * HEIGHT)
        large = renderer.render_masks(K, [(obj_id, gt.R, gt.t)], window=canvas)[0]
        inside = large[HEIGHT:2 * HEIGHT, WIDTH:2 * WIDTH]
        rasters_differ += int(inside.sum() != mask.sum())
        assert entry["px_count_all"] == mask.sum() + large.sum() - inside.sum()
    assert truncated >= 150
    assert rasters_differ > 0  # what the test is about: the two renders disagree along the border
