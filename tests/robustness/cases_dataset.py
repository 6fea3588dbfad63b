"""Dataset files: every value is checked where it is read; a bad one is a one-line error naming the
file and the entry (issue: reliability — silently wrong scores, tracebacks).

Each case copies the kit's small dataset, breaks one thing in one file, and runs what a user would
run on it: ``bopdist score`` with the GT as the submission (it reads models_info, the models,
scene_gt, scene_gt_info, scene_camera and the targets), ``bopdist symmetries`` for the mesh faces,
``bopdist gt-info`` for the cameras.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np

from tests.robustness.kit import Case, box_mesh, make_dataset, ply_text, rot_z, submission_rows, write_submission

AREA = "dataset files"

MODELS = "models_eval"
SCENE = "test/000001"
INFO = f"{MODELS}/models_info.json"
GT = f"{SCENE}/scene_gt.json"
GT_INFO = f"{SCENE}/scene_gt_info.json"
CAMERA = f"{SCENE}/scene_camera.json"
TARGETS = "test_targets_bop19.json"
PLY = f"{MODELS}/obj_000002.ply"


def _score(tmp: Path) -> list[str]:
    write_submission(tmp / "subs" / "gt_lmo-test.csv")
    return ["score", "subs/gt_lmo-test.csv", "--bop-path", "bop", "--quiet"]


def _symmetries(tmp: Path) -> list[str]:
    return ["symmetries", "--dataset", "lmo", "--bop-path", "bop", "--objects", "2", "--out", "cands", "--quiet"]


def _gt_info(tmp: Path) -> list[str]:
    return ["gt-info", "--dataset", "lmo", "--bop-path", "bop", "--out", "gtinfo", "--quiet"]


def json_case(case_id: str, file: str, change: Callable, description: str, pattern: str,
              command: Callable[[Path], list[str]] = _score) -> Case:
    """A case whose dataset has ``change(content)`` applied to one JSON file (in place, or the value
    it returns); written with Python's json, so NaN/Infinity and huge integers go in as written."""
    def build(tmp: Path) -> list[str]:
        dataset = make_dataset(tmp / "bop")
        path = dataset / file
        content = json.loads(path.read_text())
        changed = change(content)
        path.write_text(json.dumps(content if changed is None else changed))
        return command(tmp)
    return Case(f"dataset/{case_id}", AREA, description, build, "error", pattern=pattern)


def text_case(case_id: str, file: str, change: Callable[[str], str], description: str, pattern: str,
              command: Callable[[Path], list[str]] = _score, binary: bool = False) -> Case:
    """A case whose dataset has one file's text (or bytes) replaced by ``change(text)``."""
    def build(tmp: Path) -> list[str]:
        dataset = make_dataset(tmp / "bop")
        path = dataset / file
        if binary:
            path.write_bytes(change(path.read_bytes()))
        else:
            path.write_text(change(path.read_text()))
        return command(tmp)
    return Case(f"dataset/{case_id}", AREA, description, build, "error", pattern=pattern)


def _set(path: list, value):
    """A change setting content[path...] = value."""
    def change(content):
        node = content
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
    return change


def _delete(path: list):
    def change(content):
        node = content
        for key in path[:-1]:
            node = node[key]
        del node[path[-1]]
    return change


def _rename_key(old: str, new: str):
    def change(content):
        return {(new if key == old else key): value for key, value in content.items()}
    return change


def _binary_ply(vertices, faces, nan_vertex: int | None = None) -> bytes:
    """A binary little-endian PLY (float xyz, uchar/int faces)."""
    import numpy as np

    vertices = np.asarray(vertices, dtype="<f4").copy()
    if nan_vertex is not None:
        vertices[nan_vertex, 1] = np.nan
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(vertices)}\nproperty float x\n"
              f"property float y\nproperty float z\nelement face {len(faces)}\n"
              "property list uchar int vertex_indices\nend_header\n").encode()
    body = b"".join(np.uint8(3).tobytes() + np.asarray(face, dtype="<i4").tobytes() for face in faces)
    return header + vertices.tobytes() + body


def _binary_ply_file(nan_vertex: int | None = None, cut: int = 0):
    def change(_: bytes) -> bytes:
        data = _binary_ply(*box_mesh((60.0, 30.0, 10.0)), nan_vertex=nan_vertex)
        return data[:len(data) - cut] if cut else data
    return change


def _ply_lines(change_lines: Callable[[list[str]], list[str]]):
    def change(text: str) -> str:
        return "\n".join(change_lines(text.splitlines())) + "\n"
    return change


def _vertex_line(index: int, text: str):
    """Replace the vertex line ``index`` (0-based; the kit's PLY header has 9 lines)."""
    def change(lines):
        lines[9 + index] = text
        return lines
    return change


def _faces_past_vertices(lines):
    lines[9 + 8 + 4] = "3 4 7 42"   # face 4 of 12 names vertex 42 of 8
    return lines


def _not_rotation_4x4(content):
    matrix = content["1"]["symmetries_discrete"][0]
    matrix[0] = 2.0            # the 3x3 block scaled along x
    return None


def _stray_model_file(tmp: Path) -> list[str]:
    dataset = make_dataset(tmp / "bop")
    (dataset / MODELS / "obj_000003.ply").write_text(ply_text(*box_mesh((5.0, 5.0, 5.0))))
    return _score(tmp)


def _custom_dataset_width(width) -> Callable[[Path], list[str]]:
    """A dataset that is not built in ("mini"): its image size comes from dataset_params.json."""
    def build(tmp: Path) -> list[str]:
        dataset = make_dataset(tmp / "bop")
        dataset = dataset.rename(dataset.parent / "mini")
        (dataset / "dataset_params.json").write_text(json.dumps({"image_size": {"test": [width, 480]}}))
        write_submission(tmp / "subs" / "gt_mini-test.csv")
        return ["score", "subs/gt_mini-test.csv", "--bop-path", "bop", "--quiet"]
    return build


def _score_to(out: str):
    """``bopdist score`` of the GT submission, the per-object table written to ``out``."""
    def command(tmp: Path) -> list[str]:
        return _score(tmp) + ["--out", out]
    return command


def _check_perfect(tmp: Path, outcome) -> None:
    """The GT submission scores AR 1 under both metrics (out/gt.json)."""
    score = json.loads((tmp / "out" / "gt.json").read_text())
    assert score["mssd"]["AR"] == 1.0 and score["mspd"]["AR"] == 1.0, (score["mssd"]["AR"], score["mspd"]["AR"])


def _stray_model_file_scores(tmp: Path) -> list[str]:
    _stray_model_file(tmp)
    return _score_to("out/gt.json")(tmp)


def _row_for_unlisted_object(tmp: Path) -> list[str]:
    """obj 3 has a model file, no models_info entry, a target in image 0, and a submission row."""
    dataset = make_dataset(tmp / "bop")
    (dataset / MODELS / "obj_000003.ply").write_text(ply_text(*box_mesh((5.0, 5.0, 5.0))))
    targets = json.loads((dataset / TARGETS).read_text())
    (dataset / TARGETS).write_text(json.dumps(targets + [{"scene_id": 1, "im_id": 0, "obj_id": 3, "inst_count": 1}]))
    rows = submission_rows()
    rows.append({**rows[0], "obj_id": "3"})
    write_submission(tmp / "subs" / "gt_lmo-test.csv", rows)
    return ["score", "subs/gt_lmo-test.csv", "--bop-path", "bop", "--quiet"]


#: A continuous symmetry of object 2 about z through (30, 0, 0) mm, and the angle of the turn the
#: submission applies: a step of the 315 the symmetry set holds (SPEC §2), so the pose is exact.
#: The turn moves the centre by 50 mm: within the diameter (68 mm: the reference's sphere test
#: passes), beyond 0.5 diameter (the largest MSSD threshold) were the offset ignored.
OFFSET = np.array([30.0, 0.0, 0.0])
TURN = 2.0 * np.pi * 100 / 315


def _offset_symmetry_turned_rows(index: int, row: dict) -> dict:
    """Object 2's rows turned by TURN about the symmetry axis: T_gt ∘ S, S = (R_z, o - R_z o). With
    the offset ignored (an axis through the origin) they would be 50 mm off: wrong under MSSD."""
    if row["obj_id"] != "2":
        return row
    R_gt = np.array([float(v) for v in row["R"].split()]).reshape(3, 3)
    t_gt = np.array([float(v) for v in row["t"].split()])
    R_s = rot_z(TURN)
    R, t = R_gt @ R_s, R_gt @ (OFFSET - R_s @ OFFSET) + t_gt
    return {**row, "R": " ".join(repr(float(v)) for v in R.ravel()), "t": " ".join(repr(float(v)) for v in t)}


def _offset_symmetry(tmp: Path) -> list[str]:
    dataset = make_dataset(tmp / "bop")
    info = json.loads((dataset / INFO).read_text())
    info["2"]["symmetries_continuous"] = [{"axis": [0.0, 0.0, 1.0], "offset": OFFSET.tolist()}]
    (dataset / INFO).write_text(json.dumps(info))
    write_submission(tmp / "subs" / "turned_lmo-test.csv", submission_rows(_offset_symmetry_turned_rows))
    return ["score", "subs/turned_lmo-test.csv", "--bop-path", "bop", "--quiet", "--out", "out/gt.json"]


def _huge_count_binary_ply(_: bytes) -> bytes:
    header = (b"ply\nformat binary_little_endian 1.0\nelement vertex 999999999999\nproperty float x\n"
              b"property float y\nproperty float z\nend_header\n")
    return header + np.asarray(box_mesh((60.0, 30.0, 10.0))[0][:2], dtype="<f4").tobytes()


# ----------------------------------------------------------------------------------------------
CASES = [
    Case("dataset/models-info/stray-model-file", AREA, "a model file obj_000003.ply without a models_info entry, "
         "used by nothing: the GT still scores AR 1", _stray_model_file_scores, "ok", check=_check_perfect),
    Case("dataset/models-info/row-for-unlisted-object", AREA,
         "a target and a submission row for obj 3, which has a model file but no models_info entry: the error "
         "names models_info.json, not the submission (\"unknown obj_id\" before)", _row_for_unlisted_object, "error",
         pattern=r"models_info\.json: no entry for obj_id 3 \(a target in .*test_targets_bop19\.json: target 4; "
                 r"its model obj_000003\.ply is in models_eval\)"),
    Case("dataset/models-info/continuous-offset", AREA,
         "a continuous symmetry whose axis does not pass through the origin (offset [30, 0, 0]); object 2's rows "
         "turned about it are correct: AR 1", _offset_symmetry, "ok", check=_check_perfect),
    json_case("models-info/continuous-offset-null", INFO,
              _set(["2", "symmetries_continuous"], [{"axis": [0, 0, 1], "offset": None}]),
              "a continuous symmetry with offset null (a traceback in scoring before)",
              r"models_info\.json: obj_id 2: symmetries_continuous\[0\]: offset: expected a list of 3 numbers, "
              r"found null"),
    json_case("models-info/continuous-offset-string", INFO,
              _set(["2", "symmetries_continuous"], [{"axis": [0, 0, 1], "offset": "0 0 0"}]),
              "a continuous symmetry offset that is a string",
              r"obj_id 2: symmetries_continuous\[0\]: offset: expected a list of 3 numbers, found a string"),
    json_case("models-info/discrete-bool", INFO, _set(["1", "symmetries_discrete", 0, 0], True),
              "true inside a discrete symmetry (scored as 1 before)",
              r"obj_id 1: symmetries_discrete\[0\]: True is not a number"),
    text_case("models-info/deeply-nested", INFO, lambda text: "[" * 100000 + "]" * 100000,
              "models_info.json nested 100000 lists deep (RecursionError before)",
              r"models_info\.json: JSON nested too deeply"),
    Case("dataset/dataset-params/zero-width", AREA, "dataset_params.json gives the test images a width of 0 "
         "(MSPD is multiplied by 640 / width)", _custom_dataset_width(0), "error",
         pattern=r"dataset_params\.json: image_size of split 'test' must be \[width, height\]"),
    Case("dataset/dataset-params/negative-width", AREA, "a width of -640 makes every MSPD negative: every pose "
         "correct", _custom_dataset_width(-640), "error", pattern=r"dataset_params\.json: image_size of split 'test'"),
    Case("dataset/dataset-params/string-width", AREA, "a width that is a string", _custom_dataset_width("640"),
         "error", pattern=r"dataset_params\.json: image_size of split 'test'"),
    # models_info.json ---------------------------------------------------------------------------
    json_case("models-info/negative-diameter", INFO, _set(["2", "diameter"], -5.0),
              "a negative diameter makes every pose correct under MSD", r"models_info\.json: obj_id 2: diameter"),
    json_case("models-info/zero-diameter", INFO, _set(["2", "diameter"], 0.0),
              "a zero diameter divides MSD by zero", r"models_info\.json: obj_id 2: diameter"),
    json_case("models-info/nan-diameter", INFO, _set(["2", "diameter"], float("nan")),
              "a NaN diameter makes every error NaN", r"models_info\.json: obj_id 2: diameter"),
    json_case("models-info/string-diameter", INFO, _set(["2", "diameter"], "big"),
              "a diameter that is a string", r"models_info\.json: obj_id 2: diameter"),
    json_case("models-info/missing-diameter", INFO, _delete(["2", "diameter"]),
              "an entry without a diameter", r"models_info\.json: obj_id 2: missing field 'diameter'"),
    json_case("models-info/zero-axis", INFO,
              _set(["2", "symmetries_continuous"], [{"axis": [0, 0, 0], "offset": [0, 0, 0]}]),
              "a continuous symmetry about the axis [0, 0, 0] (NaN rotations)",
              r"models_info\.json: obj_id 2: symmetries_continuous\[0\]: axis is \[0, 0, 0\]"),
    json_case("models-info/axis-two-values", INFO, _set(["2", "symmetries_continuous"], [{"axis": [0, 1]}]),
              "a continuous symmetry axis with 2 values", r"obj_id 2: symmetries_continuous\[0\]: axis: has 2 values"),
    json_case("models-info/discrete-15-values", INFO, _set(["1", "symmetries_discrete", 1], [1.0] * 15),
              "a discrete symmetry of 15 numbers, not 16",
              r"models_info\.json: obj_id 1: symmetries_discrete\[1\]: has 15 values, expected 16"),
    json_case("models-info/discrete-strings", INFO, _set(["1", "symmetries_discrete", 0], ["a"] * 16),
              "a discrete symmetry of strings", r"obj_id 1: symmetries_discrete\[0\]: 'a' is not a number"),
    json_case("models-info/discrete-not-rotation", INFO, _not_rotation_4x4,
              "a discrete symmetry whose 3x3 block is not a rotation (scaled)",
              r"obj_id 1: symmetries_discrete\[0\]: the 3x3 block is not a rotation"),
    json_case("models-info/discrete-reflection", INFO,
              _set(["1", "symmetries_discrete", 2], [-1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]),
              "a discrete symmetry that is a mirror (det -1)",
              r"obj_id 1: symmetries_discrete\[2\]: the 3x3 block is a reflection"),
    json_case("models-info/discrete-last-row", INFO,
              _set(["1", "symmetries_discrete", 0], [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 5, 1]),
              "a discrete symmetry whose last row is not 0 0 0 1 (not a rigid transform)",
              r"obj_id 1: symmetries_discrete\[0\]: last row is .*expected \[0, 0, 0, 1\]"),
    json_case("models-info/discrete-not-list", INFO, _set(["1", "symmetries_discrete"], 5),
              "symmetries_discrete is a number", r"obj_id 1: symmetries_discrete: expected a list"),
    json_case("models-info/object-missing", INFO, _delete(["2"]),
              "object 2 (in scene_gt, the targets and a model file) has no models_info entry: the error names "
              "models_info.json, not the submission", r"models_info\.json: no entry for obj_id 2"),
    json_case("models-info/entry-not-object", INFO, _set(["2"], [1, 2, 3]),
              "an entry that is a list, not an object", r"models_info\.json: obj_id 2: expected an entry"),
    json_case("models-info/not-object", INFO, lambda content: list(content.values()),
              "models_info.json holds a list", r"models_info\.json: expected \{obj_id"),
    json_case("models-info/key-not-id", INFO, _rename_key("2", "two"),
              "a models_info key that is not an id", r"models_info\.json: key 'two' is not an object id"),
    json_case("models-info/key-beyond-int64", INFO, _rename_key("2", "99999999999999999999"),
              "an object id beyond int64 as a key",
              r"models_info\.json: object id 99999999999999999999 is out of range"),
    # scene_camera.json --------------------------------------------------------------------------
    json_case("scene-camera/nan-K", CAMERA, _set(["0", "cam_K", 0], float("nan")),
              "a NaN focal length", r"scene_camera\.json: image 0: cam_K: holds a non-finite value"),
    json_case("scene-camera/inf-K", CAMERA, _set(["1", "cam_K", 2], float("inf")),
              "an infinite principal point", r"scene_camera\.json: image 1: cam_K: holds a non-finite value"),
    json_case("scene-camera/singular-K", CAMERA, _set(["0", "cam_K"], [0.0] * 8 + [1.0]),
              "a singular K (fx = fy = 0)", r"scene_camera\.json: image 0: cam_K is singular"),
    json_case("scene-camera/K-last-row", CAMERA, _set(["0", "cam_K", 8], 0.0),
              "a K whose last row is 0 0 0", r"scene_camera\.json: image 0: cam_K must end with the row 0 0 1"),
    json_case("scene-camera/K-8-values", CAMERA, _set(["1", "cam_K"], [600.0, 0, 320, 0, 600, 240, 0, 0]),
              "a K of 8 values (a traceback before)", r"scene_camera\.json: image 1: cam_K: has 8 values, expected 9"),
    json_case("scene-camera/K-strings", CAMERA, _set(["0", "cam_K"], ["600"] * 9),
              "a K of strings (scored as numbers before)",
              r"scene_camera\.json: image 0: cam_K: '600' is not a number"),
    json_case("scene-camera/K-missing", CAMERA, _delete(["1", "cam_K"]),
              "an image without cam_K", r"scene_camera\.json: image 1: missing field 'cam_K'"),
    json_case("scene-camera/entry-not-object", CAMERA, _set(["1"], [600.0]),
              "a camera entry that is a list", r"scene_camera\.json: image 1: expected a camera"),
    json_case("scene-camera/negative-depth-scale", CAMERA, _set(["0", "depth_scale"], -1.0),
              "a negative depth_scale", r"scene_camera\.json: image 0: depth_scale must be a finite number > 0"),
    json_case("scene-camera/gt-info-nan-K", CAMERA, _set(["0", "cam_K", 4], float("nan")),
              "gt-info with a NaN K (a traceback before)",
              r"scene_camera\.json: image 0: cam_K: holds a non-finite value",
              command=_gt_info),
    # scene_gt.json -----------------------------------------------------------------------------
    json_case("scene-gt/R-not-rotation", GT, _set(["0", 1, "cam_R_m2c"], [2.0, 0, 0, 0, 1, 0, 0, 0, 1]),
              "a cam_R_m2c scaled by 2 along x",
              r"scene_gt\.json: image 0, gt_id 1: cam_R_m2c is not a rotation"),
    json_case("scene-gt/R-reflection", GT, _set(["1", 0, "cam_R_m2c"], [1.0, 0, 0, 0, 1, 0, 0, 0, -1]),
              "a cam_R_m2c that is a mirror", r"scene_gt\.json: image 1, gt_id 0: cam_R_m2c is a reflection"),
    json_case("scene-gt/R-nan", GT, _set(["0", 2, "cam_R_m2c", 4], float("nan")),
              "a NaN in cam_R_m2c", r"scene_gt\.json: image 0, gt_id 2: cam_R_m2c: holds a non-finite value"),
    json_case("scene-gt/t-nan", GT, _set(["1", 1, "cam_t_m2c", 2], float("nan")),
              "a NaN in cam_t_m2c", r"scene_gt\.json: image 1, gt_id 1: cam_t_m2c: holds a non-finite value"),
    json_case("scene-gt/t-strings", GT, _set(["0", 0, "cam_t_m2c"], ["a", "b", "c"]),
              "strings in cam_t_m2c (a traceback before)",
              r"scene_gt\.json: image 0, gt_id 0: cam_t_m2c: 'a' is not a number"),
    json_case("scene-gt/t-two-values", GT, _set(["0", 0, "cam_t_m2c"], [1.0, 2.0]),
              "a cam_t_m2c of 2 values", r"scene_gt\.json: image 0, gt_id 0: cam_t_m2c: has 2 values, expected 3"),
    json_case("scene-gt/image-not-list", GT, _set(["1"], {"obj_id": 2}),
              "an image entry that is an object, not a list", r"scene_gt\.json: image 1: expected a list"),
    json_case("scene-gt/instance-not-object", GT, _set(["1", 0], 7),
              "a GT instance that is a number", r"scene_gt\.json: image 1, gt_id 0: expected a GT instance"),
    json_case("scene-gt/obj-id-missing", GT, _delete(["0", 2, "obj_id"]),
              "a GT instance without obj_id", r"scene_gt\.json: image 0, gt_id 2: missing field 'obj_id'"),
    json_case("scene-gt/obj-id-float", GT, _set(["0", 2, "obj_id"], 2.5),
              "a non-integer obj_id", r"scene_gt\.json: image 0, gt_id 2: obj_id must be a non-negative integer"),
    json_case("scene-gt/obj-id-beyond-int64", GT, _set(["0", 2, "obj_id"], 99999999999999999999),
              "an obj_id beyond int64",
              r"scene_gt\.json: image 0, gt_id 2: obj_id 99999999999999999999 is out of range"),
    json_case("scene-gt/obj-not-in-models-info", GT, _set(["1", 1, "obj_id"], 7),
              "an object in scene_gt without a model or models_info entry",
              r"models_info\.json: no entry for obj_id 7 \(annotated in .*scene_gt\.json: image 1, gt_id 1\)"),
    json_case("scene-gt/t-bool", GT, _set(["0", 1, "cam_t_m2c"], [True, 0, 800]),
              "true in cam_t_m2c (scored as 1 mm before)",
              r"scene_gt\.json: image 0, gt_id 1: cam_t_m2c: True is not a number"),
    json_case("scene-gt/obj-id-bool", GT, _set(["0", 0, "obj_id"], True),
              "obj_id true (scored as object 1 before)",
              r"scene_gt\.json: image 0, gt_id 0: obj_id must be a non-negative integer, not True"),
    json_case("scene-gt/key-not-id", GT, _rename_key("1", "1.5"),
              "an image key that is not an id", r"scene_gt\.json: key '1\.5' is not an image id"),
    json_case("scene-gt/key-beyond-int64", GT, _rename_key("1", "18446744073709551616"),
              "an image id beyond int64", r"scene_gt\.json: image id 18446744073709551616 is out of range"),
    # scene_gt_info.json ------------------------------------------------------------------------
    json_case("scene-gt-info/visib-nan", GT_INFO, _set(["0", 1, "visib_fract"], float("nan")),
              "a NaN visib_fract", r"scene_gt_info\.json: image 0, gt_id 1: visib_fract must be a number in \[0, 1\]"),
    json_case("scene-gt-info/visib-above-one", GT_INFO, _set(["1", 0, "visib_fract"], 1.5),
              "a visib_fract of 1.5",
              r"scene_gt_info\.json: image 1, gt_id 0: visib_fract must be a number in \[0, 1\]"),
    json_case("scene-gt-info/visib-negative", GT_INFO, _set(["0", 0, "visib_fract"], -0.2),
              "a negative visib_fract", r"scene_gt_info\.json: image 0, gt_id 0: visib_fract must be"),
    json_case("scene-gt-info/visib-string", GT_INFO, _set(["0", 2, "visib_fract"], "0.5"),
              "a visib_fract that is a string", r"scene_gt_info\.json: image 0, gt_id 2: visib_fract must be"),
    json_case("scene-gt-info/visib-bool", GT_INFO, _set(["1", 1, "visib_fract"], True),
              "a visib_fract that is true", r"scene_gt_info\.json: image 1, gt_id 1: visib_fract must be"),
    json_case("scene-gt-info/entry-count", GT_INFO, _delete(["0", 2]),
              "image 0 has 2 info entries for 3 GT instances",
              r"scene_gt_info\.json: image 0 has 2 entries, scene_gt\.json has 3"),
    json_case("scene-gt-info/entry-not-object", GT_INFO, _set(["1", 1], 0.5),
              "an info entry that is a number", r"scene_gt_info\.json: image 1, gt_id 1: expected a GT info entry"),
    # test_targets_bop19.json -------------------------------------------------------------------
    json_case("targets/inst-count-zero", TARGETS, _set([1, "inst_count"], 0),
              "a target with inst_count 0", r"test_targets_bop19\.json: target 1: inst_count must be at least 1"),
    json_case("targets/inst-count-negative", TARGETS, _set([3, "inst_count"], -2),
              "a target with inst_count -2", r"test_targets_bop19\.json: target 3: inst_count must be"),
    json_case("targets/list-of-ints", TARGETS, lambda content: [1, 0, 1, 2],
              "a list of ints, not of targets (a traceback before)",
              r"test_targets_bop19\.json: target 0: expected a target"),
    json_case("targets/empty", TARGETS, lambda content: [],
              "an empty list of targets (AR 0 before)", r"test_targets_bop19\.json: the list of targets is empty"),
    json_case("targets/not-list", TARGETS, lambda content: {"0": content[0]},
              "an object, not a list", r"test_targets_bop19\.json: expected a list of targets"),
    json_case("targets/image-not-in-scene-gt", TARGETS, _set([2, "im_id"], 5),
              "a target whose image has no GT", r"test_targets_bop19\.json: scene 1, image 5 has no GT"),
    json_case("targets/id-float", TARGETS, _set([0, "obj_id"], 1.5),
              "a non-integer obj_id", r"test_targets_bop19\.json: target 0: obj_id must be a non-negative integer"),
    json_case("targets/id-string", TARGETS, _set([0, "im_id"], "0"),
              "an im_id that is a string", r"test_targets_bop19\.json: target 0: im_id must be a non-negative integer"),
    json_case("targets/id-beyond-int64", TARGETS, _set([1, "obj_id"], 99999999999999999999),
              "an obj_id beyond int64 (scored before)",
              r"test_targets_bop19\.json: target 1: obj_id 99999999999999999999 is out of range"),
    json_case("targets/scene-beyond-int64", TARGETS, _set([1, "scene_id"], 2**64),
              "a scene_id beyond int64", r"test_targets_bop19\.json: target 1: scene_id \d+ is out of range"),
    json_case("targets/missing-field", TARGETS, _delete([2, "inst_count"]),
              "a target without inst_count", r"test_targets_bop19\.json: target 2: missing field 'inst_count'"),
    # PLY model files ---------------------------------------------------------------------------
    text_case("ply/ascii-truncated-vertices", PLY, lambda text: text[:text.index("\n3 ") - 25],
              "an ASCII PLY cut inside its vertex list", r"obj_000002\.ply:\d+: .*"),
    text_case("ply/ascii-truncated-after-vertices", PLY, lambda text: text[:text.index("\n3 ") + 1],
              "an ASCII PLY cut after its vertices (the faces missing)",
              r"obj_000002\.ply: the file ends after the vertices"),
    text_case("ply/ascii-truncated-faces", PLY, lambda text: text[:text.index("\n3 ") + 40],
              "an ASCII PLY cut inside its face list (symmetries)",
              r"obj_000002\.ply: 5 faces read, the header declares 12 \(the file is truncated\)$",
              command=_symmetries),
    text_case("ply/binary-truncated", PLY, _binary_ply_file(cut=170),
              "a binary PLY cut inside its vertex list", r"obj_000002\.ply: expected 8 vertices, file ends after 6",
              binary=True),
    text_case("ply/binary-nan-vertex", PLY, _binary_ply_file(nan_vertex=5),
              "a binary PLY with a NaN vertex", r"obj_000002\.ply: vertex 5: vertex coordinates are not finite",
              binary=True),
    text_case("ply/non-numeric-vertex", PLY, _ply_lines(_vertex_line(3, "-30.0 abc 5.0")),
              "a vertex coordinate that is not a number",
              r"obj_000002\.ply:13: vertex coordinate 'abc' is not a number"),
    text_case("ply/nan-vertex", PLY, _ply_lines(_vertex_line(6, "nan 15.0 -5.0")),
              "a NaN vertex (ASCII)", r"obj_000002\.ply:16: vertex coordinates are not finite"),
    text_case("ply/short-vertex-line", PLY, _ply_lines(_vertex_line(0, "-30.0 -15.0")),
              "a vertex line with 2 values", r"obj_000002\.ply:10: vertex line has 2 values"),
    text_case("ply/element-vertex-many", PLY, lambda text: text.replace("element vertex 8", "element vertex many"),
              "the header line `element vertex many`", r"obj_000002\.ply:3: expected 'element NAME COUNT'"),
    text_case("ply/ascii-vertex-count-beyond-file", PLY,
              lambda text: "\n".join(text.replace("element vertex 8", "element vertex 999999999999")
                                     .splitlines()[:11]) + "\n",
              "`element vertex 999999999999` and 2 vertex lines (hung before)",
              r"obj_000002\.ply:12: expected 999999999999 vertices, file ends after 2 \(the file is truncated\)$"),
    text_case("ply/binary-vertex-count-beyond-file", PLY, _huge_count_binary_ply,
              "a binary PLY declaring 999999999999 vertices, holding 2 (MemoryError before)",
              r"obj_000002\.ply: expected 999999999999 vertices, file ends after 2 \(the file is truncated\)$",
              binary=True),
    text_case("ply/face-count-beyond-file", PLY,
              lambda text: text.replace("element face 12", "element face 999999999999"),
              "`element face 999999999999` with 12 face lines (symmetries)",
              r"obj_000002\.ply: the header declares 999999999999 face entries, the 96 bytes after the vertices "
              r"hold at most 48 \(the file is truncated\)$", command=_symmetries),
    text_case("ply/unknown-property-type", PLY, lambda text: text.replace("property float y", "property flt y"),
              "a property of unknown type", r"obj_000002\.ply:5: expected 'property TYPE NAME'"),
    text_case("ply/empty-vertex-list", PLY,
              lambda text: ply_text(box_mesh((1, 1, 1))[0][:0], box_mesh((1, 1, 1))[1][:0]),
              "a PLY with no vertices", r"obj_000002\.ply: the PLY file has no vertices"),
    text_case("ply/faces-past-vertices", PLY, _ply_lines(_faces_past_vertices),
              "a face naming vertex 42 of 8 (`bopdist symmetries`: IndexError before)",
              r"obj_000002\.ply:22: face \[4, 7, 42\] names a vertex the file does not have "
              r"\(8 vertices: indices 0 to 7\)$", command=_symmetries),
    text_case("ply/binary-faces-past-vertices", PLY,
              lambda _: _binary_ply(box_mesh((60.0, 30.0, 10.0))[0], [[0, 1, 3], [0, 3, 99]]),
              "a binary PLY face naming vertex 99 of 8 (symmetries)",
              r"obj_000002\.ply: face 1: face \[0, 3, 99\] names a vertex the file does not have",
              command=_symmetries, binary=True),
    text_case("ply/not-ply", PLY, lambda text: "solid box\nendsolid\n",
              "a model that is not a PLY file", r"obj_000002\.ply:1: not a PLY file"),
]
