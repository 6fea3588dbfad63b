import struct
import warnings

import numpy as np
import pytest

from bopdist_eval import BopDataset, DataFileError
from bopdist_eval.data.models import read_ply_vertices
from tests.conftest import SHARED_DATA, require_shared


def test_ascii_ply_vertices_are_parsed_as_float64_text(tmp_path):
    path = tmp_path / "m.ply"
    path.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
                    "property float z\nproperty float nx\nend_header\n8.5762 5.6134 20.3489 1\n-1 0.1 2 0\n")
    vertices = read_ply_vertices(path)
    assert vertices.dtype == np.float64 and vertices[0, 0] == float("8.5762") and vertices[1, 1] == 0.1


def test_binary_ply_vertices(tmp_path):
    path = tmp_path / "b.ply"
    header = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\nproperty float y\n" \
             b"property float z\nproperty uchar red\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n"
    body = struct.pack("<fffB", 1.5, 2.25, -3.0, 7) + struct.pack("<fffB", 0.1, 0.2, 0.3, 1)
    path.write_bytes(header + body)
    vertices = read_ply_vertices(path)
    assert vertices[0].tolist() == [1.5, 2.25, -3.0]
    assert vertices[1, 0] == float(np.float32(0.1))


def test_bad_model_files_name_the_file(tmp_path):
    with pytest.raises(DataFileError, match="model file not found"):
        read_ply_vertices(tmp_path / "missing.ply")
    (tmp_path / "x.ply").write_text("solid\n")
    with pytest.raises(DataFileError, match="x.ply:1: not a PLY file"):
        read_ply_vertices(tmp_path / "x.ply")


def test_tiny_dataset_loads(tiny_dataset):
    assert tiny_dataset.model_type == "eval" and tiny_dataset.obj_ids == [1, 2]
    assert tiny_dataset.image_width == 720
    gts = tiny_dataset.scene_gt(1)[0]
    assert [g.obj_id for g in gts] == [1, 1, 2] and gts[1].visib_fract == 0.8
    assert len(tiny_dataset.targets) == 2
    assert tiny_dataset.camera_K(1, 0)[0, 0] == 1075.0


def test_missing_root_and_dataset(tmp_path, monkeypatch):
    monkeypatch.delenv("BOP_PATH", raising=False)
    with pytest.raises(DataFileError, match="pass --bop-path or set BOP_PATH"):
        BopDataset(None, "tless")
    with pytest.raises(DataFileError, match="dataset folder not found"):
        BopDataset(tmp_path, "tless")


def test_bop_path_from_environment(tiny_dataset, monkeypatch):
    monkeypatch.setenv("BOP_PATH", str(tiny_dataset.root))
    assert BopDataset(None, "tless").obj_ids == [1, 2]


def test_slice_falls_back_to_cad_models_with_a_warning():
    require_shared()
    with pytest.warns(UserWarning, match="no models_eval; using models_cad"):
        dataset = BopDataset(SHARED_DATA / "bop", "tless", "test")
    assert dataset.model_type == "cad" and len(dataset.obj_ids) == 30
    assert len(dataset.targets) == 197
    points = dataset.model_points(2)
    assert points.shape == (41063, 3)  # every vertex of the file, as the reference reads them
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert len(dataset.scene_gt(1)) == 50


# Checks where the files are read -------------------------------------------------------------
import json  # noqa: E402

from bopdist_eval.data.checks import ROTATION_TOLERANCE  # noqa: E402
from bopdist_eval.data.models import load_mesh, read_models_info  # noqa: E402


def _edit_json(path, change):
    content = json.loads(path.read_text())
    change(content)
    path.write_text(json.dumps(content))


def test_rotations_stored_with_few_digits_load_and_others_do_not(tiny_dataset):
    gt_path = tiny_dataset.scene_path(1) / "scene_gt.json"
    rounded = np.round(np.array([[0.9553365, -0.2955202, 0.0], [0.2955202, 0.9553365, 0.0], [0, 0, 1]]), 4)
    assert 1e-5 < np.abs(rounded @ rounded.T - np.eye(3)).max() < ROTATION_TOLERANCE  # 4 digits, as old files

    def set_R(R):
        return lambda content: content["0"][0].update(cam_R_m2c=np.asarray(R).ravel().tolist())
    _edit_json(gt_path, set_R(rounded))
    np.testing.assert_array_equal(tiny_dataset.scene_gt(1)[0][0].R, rounded)
    _edit_json(gt_path, set_R(rounded * 1.01))
    with pytest.raises(DataFileError, match=r"scene_gt\.json: image 0, gt_id 0: cam_R_m2c is not a rotation"):
        BopDataset(tiny_dataset.root, "tless").scene_gt(1)


def test_integral_ids_padded_keys_and_absent_visib_fract_load(tiny_dataset):
    scene = tiny_dataset.scene_path(1)
    _edit_json(scene / "scene_gt.json", lambda content: content["0"][2].update(obj_id=2.0))
    (scene / "scene_gt.json").write_text((scene / "scene_gt.json").read_text().replace('"0":', '"000000":'))
    _edit_json(scene / "scene_gt_info.json", lambda content: content["0"][1].clear())
    gts = tiny_dataset.scene_gt(1)[0]
    assert [g.obj_id for g in gts] == [1, 1, 2] and isinstance(gts[2].obj_id, int)
    assert gts[0].visib_fract == 0.9 and np.isnan(gts[1].visib_fract)  # absent: NaN, as before


def test_strings_that_look_like_numbers_are_not_numbers(tiny_dataset):
    _edit_json(tiny_dataset.scene_path(1) / "scene_gt.json",
               lambda content: content["0"][1].update(cam_t_m2c=["100", "20", "750"]))
    with pytest.raises(DataFileError, match=r"image 0, gt_id 1: cam_t_m2c: '100' is not a number"):
        tiny_dataset.scene_gt(1)


def test_models_info_with_both_kinds_of_symmetry(tmp_path):
    path = tmp_path / "models_info.json"
    half_turn = [-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]
    path.write_text(json.dumps({"000001": {"diameter": 10, "symmetries_discrete": [half_turn],
                                           "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]},
                                "2": {"diameter": 5.5, "symmetries_continuous": [{"axis": [0, 0, 2]}]}}))
    assert sorted(read_models_info(path)) == [1, 2]
    path.write_text(json.dumps({"1": {"diameter": 1}, "01": {"diameter": 2}}))
    with pytest.raises(DataFileError, match="obj_id 1: listed twice"):
        read_models_info(path)


def _mesh_ply(path, faces):
    from tests.robustness.kit import box_mesh, ply_text

    vertices, _ = box_mesh((2.0, 4.0, 6.0))
    path.write_text(ply_text(vertices, np.asarray(faces)))
    return vertices


def test_load_mesh_keeps_the_file_and_checks_its_faces(tmp_path):
    from tests.robustness.kit import box_mesh

    vertices = _mesh_ply(tmp_path / "ok.ply", box_mesh((1, 1, 1))[1])
    mesh = load_mesh(tmp_path / "ok.ply")
    np.testing.assert_array_equal(mesh.vertices, vertices)
    assert len(mesh.faces) == 12
    _mesh_ply(tmp_path / "bad.ply", [[0, 1, 2], [2, 1, -1], [0, 1, 8]])  # face 1 on line 9 + 8 + 2
    with pytest.raises(DataFileError, match=r"bad\.ply:19: face \[2, 1, -1\] names a vertex the file does not have"):
        load_mesh(tmp_path / "bad.ply")


def test_ascii_ply_errors_name_the_line(tmp_path):
    path = tmp_path / "m.ply"
    header = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
              "end_header\n")
    path.write_text(header + "0 0 0\n1 2 3\n1 inf 3\n")
    with pytest.raises(DataFileError, match=r"m\.ply:10: vertex coordinates are not finite"):
        read_ply_vertices(path)
    path.write_text(header + "0 0 0\n1 2 3\n")
    with pytest.raises(DataFileError, match=r"m\.ply:10: expected 3 vertices, file ends after 2 \(the file is truncated"):
        read_ply_vertices(path)
    path.write_text(header.replace("vertex 3", "vertex -3") + "0 0 0\n")
    with pytest.raises(DataFileError, match=r"m\.ply:3: expected 'element NAME COUNT'"):
        read_ply_vertices(path)


def test_slice_files_pass_the_checks():
    require_shared()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dataset = BopDataset(SHARED_DATA / "bop", "tless", "test")
        assert not any("symmetries_discrete" in e or "symmetries_continuous" in e for e in dataset.models_info.values())
        gts = [g for image in dataset.scene_gt(1).values() for g in image]
        cameras = dataset.scene_camera(1)
    assert len(gts) == 200 and all(0 <= g.visib_fract <= 1 for g in gts)
    assert len(cameras) == 50 and cameras[1]["K"][0, 0] == 1075.65091572
    assert dataset.obj_ids == list(range(1, 31))


def test_slice_gt_rotations_pass_the_shared_rotation_check():
    """The one rotation check (1e-3) accepts every real T-LESS GT rotation (defects up to ~1.2e-6, which
    the old 1e-6 of io.rigid_transforms refused 57 of 200 times), in every reader that uses it."""
    require_shared()
    from bopdist_eval.data.checks import non_rotations, rigid_transforms

    scene = SHARED_DATA / "bop" / "tless" / "test_primesense" / "000001"
    content = json.loads((scene / "scene_gt.json").read_text())
    entries = [{"R": gt["cam_R_m2c"], "t": gt["cam_t_m2c"]} for image in content.values() for gt in image]
    R, t = rigid_transforms(entries, "slice", "pose")
    assert R.shape == (200, 3, 3) and t.shape == (200, 3)
    bad, defect, _ = non_rotations(R)
    assert len(bad) == 0 and (defect > 1e-6).sum() > 0  # some real defects are above the old 1e-6
    np.testing.assert_array_equal(R.reshape(-1, 9), [e["R"] for e in entries])


def test_one_rotation_check_for_every_reader():
    from bopdist_eval.data.checks import ROTATION_TOLERANCE, non_rotations, rigid_transforms
    from bopdist_eval.data.results import _rotation_problems

    eye = np.eye(3)
    R = np.stack([eye, eye * (1 + 0.9 * ROTATION_TOLERANCE / 2), eye * 1.01, np.diag([1.0, 1.0, -1.0]),
                  np.full((3, 3), np.nan), eye * 1e200])
    bad, defect, det = non_rotations(R)
    assert bad.tolist() == [2, 3, 4, 5]
    assert [index for index, _ in _rotation_problems(R, ROTATION_TOLERANCE)] == [2, 3, 4, 5]
    assert "a reflection" in dict(_rotation_problems(R, ROTATION_TOLERANCE))[3]
    entries = [{"R": r.ravel().tolist(), "t": [0, 0, 1]} for r in R[:2]]
    assert rigid_transforms(entries, "f.json", "pose")[0].shape == (2, 3, 3)
    for change, message in ((lambda e: e.update(R=(eye * 1.01).ravel().tolist()), r"pose 1: R is not a rotation"),
                            (lambda e: e.update(t=["0", 0, 1]), r"pose 1: t: '0' is not a number"),
                            (lambda e: e.update(t=[True, 0, 1]), r"pose 1: t: True is not a number"),
                            (lambda e: e.update(R=[1] * 8), r"pose 1: R: has 8 values, expected 9")):
        broken = [dict(entry) for entry in entries]
        change(broken[1])
        with pytest.raises(DataFileError, match=message):
            rigid_transforms(broken, "f.json", "pose")


def test_booleans_are_not_numbers_or_ids(tiny_dataset):
    from bopdist_eval.data.checks import stacked_ids, stacked_numbers

    with pytest.raises(DataFileError, match=r"entry 0: True is not a number"):
        stacked_numbers([[True, 0, 800], [1, 2, 3]], 3, lambda i: f"entry {i}")
    with pytest.raises(DataFileError, match=r"entry 1: obj_id must be a non-negative integer, not True"):
        stacked_ids([2, True], lambda i: f"entry {i}", "obj_id")
    np.testing.assert_array_equal(stacked_ids([2, 1], lambda i: "", "obj_id"), [2, 1])
    scene = tiny_dataset.scene_path(1)
    _edit_json(scene / "scene_gt_info.json", lambda content: content["0"][1].update(visib_fract=True))
    with pytest.raises(DataFileError, match=r"image 0, gt_id 1: visib_fract must be a number in \[0, 1\], not True"):
        tiny_dataset.scene_gt(1)


def test_scene_gt_without_info_skips_the_info_file(tiny_dataset):
    _edit_json(tiny_dataset.scene_path(1) / "scene_gt_info.json",
               lambda content: content["0"][0].update(visib_fract=1.5))
    without = tiny_dataset.scene_gt(1, with_info=False)
    assert [g.obj_id for g in without[0]] == [1, 1, 2] and all(np.isnan(g.visib_fract) for g in without[0])
    with pytest.raises(DataFileError, match=r"scene_gt_info\.json: image 0, gt_id 0: visib_fract must be"):
        tiny_dataset.scene_gt(1)
    assert tiny_dataset.scene_gt(1, with_info=False) is without  # cached apart from the checked-info read


def test_obj_ids_are_models_info_and_model_files(tiny_dataset):
    from tests.conftest import write_ascii_ply

    write_ascii_ply(tiny_dataset.models_dir / "obj_000003.ply", np.eye(3))
    dataset = BopDataset(tiny_dataset.root, "tless")
    assert dataset.obj_ids == [1, 2, 3]
    assert dataset.geometry(2).diameter > 0 and len(dataset.scene_gt(1)[0]) == 3  # unused obj 3 harms nothing
    with pytest.raises(DataFileError, match=r"models_info\.json: no entry for obj_id 3 \(needed for its geometry; "
                                            r"its model obj_000003\.ply is in models_eval\)"):
        dataset.geometry(3)
    (tiny_dataset.models_dir / "models_info.json").write_text("{}")
    empty = BopDataset(tiny_dataset.root, "tless")
    assert empty.obj_ids == [1, 2, 3]  # an empty models_info: the model files, as before
    with pytest.raises(DataFileError, match=r"models_info\.json: no entry for obj_id 1 \(annotated in"):
        empty.scene_gt(1)


def test_ply_counts_beyond_the_file_are_errors_not_hangs(tmp_path):
    from tests.robustness.kit import box_mesh, ply_text

    text = ply_text(*box_mesh((2.0, 4.0, 6.0)))
    path = tmp_path / "m.ply"
    lines = text.replace("element vertex 8", "element vertex 999999999999").splitlines()
    path.write_text("\n".join(lines[:11]) + "\n")  # the header and 2 vertex lines
    with pytest.raises(DataFileError, match=r"m\.ply:12: expected 999999999999 vertices, file ends after 2 "):
        read_ply_vertices(path)
    path.write_text(text.replace("element face 12", "element face 999999999999"))
    with pytest.raises(DataFileError, match=r"m\.ply: the header declares 999999999999 face entries, the \d+ bytes"):
        load_mesh(path)
    header = b"ply\nformat binary_little_endian 1.0\nelement vertex 999999999999\nproperty float x\n" \
             b"property float y\nproperty float z\nend_header\n"
    path.write_bytes(header + np.zeros((2, 3), dtype="<f4").tobytes())
    with pytest.raises(DataFileError, match=r"m\.ply: expected 999999999999 vertices, file ends after 2 "):
        read_ply_vertices(path)


def test_deeply_nested_json_is_a_data_file_error(tmp_path):
    from bopdist_eval.io import read_json

    path = tmp_path / "deep.json"
    path.write_text("[" * 100000 + "]" * 100000)
    with pytest.raises(DataFileError, match=r"deep\.json: JSON nested too deeply"):
        read_json(path)


def test_continuous_symmetry_offsets(tmp_path):
    path = tmp_path / "models_info.json"
    for offset, message in ((None, r"offset: expected a list of 3 numbers, found null"),
                            ([0, 0], r"offset: has 2 values, expected 3"), ("0 0 0", r"offset: expected a list")):
        symmetry = {"axis": [0, 0, 1], "offset": offset}
        path.write_text(json.dumps({"1": {"diameter": 10, "symmetries_continuous": [symmetry]}}))
        with pytest.raises(DataFileError, match=r"obj_id 1: symmetries_continuous\[0\]: " + message):
            read_models_info(path)
    path.write_text(json.dumps({"1": {"diameter": 10, "symmetries_continuous": [{"axis": [0, 0, 1]}]}}))
    assert read_models_info(path)[1]["symmetries_continuous"] == [{"axis": [0, 0, 1]}]  # no key: the origin
