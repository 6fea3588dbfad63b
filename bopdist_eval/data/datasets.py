"""BOP datasets in the scene-wise layout (SPEC §1): parameters, GT, cameras, targets, models."""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Callable

import numpy as np

from bopdist_eval.data.checks import (
    first_non_rotation, has_bool, id_key, json_dict, json_id, json_list, stacked_ids, stacked_numbers,
)
from bopdist_eval.data.models import list_model_ids, load_mesh, model_path, read_models_info, read_ply_vertices
from bopdist_eval.geometry.model_geometry import ModelGeometry
from bopdist_eval.io import DataFileError, read_json


@dataclass(frozen=True)
class DatasetParams:
    """What the files of a BOP dataset do not say: image size per split, split folder names.

    image_size: nominal (width, height) per split name; MPD/MSPD are normalised by 640/width.
    split_dirs: split name -> folder name (T-LESS test images live in ``test_primesense``).
    """

    name: str
    image_size: dict[str, tuple[int, int]]
    split_dirs: dict[str, str] = field(default_factory=dict)
    default_split: str = "test"

    def split_dir(self, split: str) -> str:
        return self.split_dirs.get(split, split)

    def width(self, split: str) -> int:
        if split in self.image_size:
            return self.image_size[split][0]
        if "*" in self.image_size:
            return self.image_size["*"][0]
        raise KeyError(f"dataset {self.name}: no image size known for split {split!r}")


# Built-in table; another BOP dataset is one more entry here.
DATASETS: dict[str, DatasetParams] = {
    "tless": DatasetParams(
        "tless",
        image_size={"test": (720, 540), "test_primesense": (720, 540), "train_primesense": (400, 400),
                    "train_pbr": (720, 540)},
        split_dirs={"test": "test_primesense", "train": "train_primesense"},
    ),
    "lmo": DatasetParams("lmo", image_size={"*": (640, 480)}),
    "ycbv": DatasetParams("ycbv", image_size={"*": (640, 480)}),
    "tudl": DatasetParams("tudl", image_size={"*": (640, 480)}),
    "icbin": DatasetParams("icbin", image_size={"*": (640, 480)}),
    "hb": DatasetParams("hb", image_size={"*": (640, 480)}, split_dirs={"test": "test_primesense"}),
    "itodd": DatasetParams("itodd", image_size={"*": (1280, 960)}),
    "synth": DatasetParams("synth", image_size={"*": (720, 540)}),
}


def dataset_params(name: str) -> DatasetParams:
    try:
        return DATASETS[name]
    except KeyError:
        known = ", ".join(sorted(DATASETS))
        raise DataFileError(f"unknown dataset {name!r}: known datasets are {known}") from None


def _params_from_folder(path: Path, name: str) -> DatasetParams:
    """DatasetParams of a dataset not in the table: from its ``dataset_params.json`` when present.

    The file (written by ``bopdist synth``) holds ``{"image_size": {split: [width, height]}}``.
    """
    file = path / "dataset_params.json"
    if not file.exists():
        return DatasetParams(name, image_size={})
    content = read_json(file)
    try:
        sizes = {str(split): tuple(size) for split, size in content["image_size"].items()}
    except (KeyError, TypeError, AttributeError):
        raise DataFileError(f"{file}: expected {{\"image_size\": {{split: [width, height], ...}}}}") from None
    for split, size in sizes.items():
        # MPD/MSPD are multiplied by 640 / width: a width <= 0 would make every pose correct.
        if len(size) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in size):
            raise DataFileError(f"{file}: image_size of split {split!r} must be [width, height], two integers > 0, "
                                f"not {list(size)}")
    return DatasetParams(name, image_size=sizes)


def resolve_bop_path(explicit: str | os.PathLike | None = None) -> Path:
    """The BOP datasets root: the explicit path, else $BOP_PATH (the BOP toolkit's convention)."""
    value = explicit if explicit is not None else os.environ.get("BOP_PATH")
    if not value:
        raise DataFileError("no BOP datasets root: pass --bop-path or set BOP_PATH")
    path = Path(value)
    if not path.is_dir():
        raise DataFileError(f"{path}: BOP datasets root not found")
    return path


@dataclass(frozen=True)
class GTInstance:
    """One annotated object instance: gt_id is its index in the image's scene_gt list."""

    scene_id: int
    im_id: int
    gt_id: int
    obj_id: int
    R: np.ndarray  # (3, 3) model to camera
    t: np.ndarray  # (3,) mm
    visib_fract: float


@dataclass(frozen=True)
class Target:
    """A BOP'19 estimation target: find ``inst_count`` instances of ``obj_id`` in the image."""

    scene_id: int
    im_id: int
    obj_id: int
    inst_count: int


def _image_lists(content, path: Path, what: str) -> dict[int, list]:
    """{im_id: list} of a scene file ({"<im_id>": [...]}); keys and values checked."""
    json_dict(content, str(path), f"{{im_id: [{what}]}}")
    images = {}
    for key, value in content.items():
        im_id = id_key(key, str(path), "image id")
        if im_id in images:
            raise DataFileError(f"{path}: image {im_id} is listed twice")
        images[im_id] = json_list(value, f"{path}: image {im_id}", f"a list of {what}")
    return images


def _instance_where(path: Path, images: dict[int, list]) -> Callable[[int], str]:
    """where(i) -> "FILE: image I, gt_id G" of the i-th instance of a scene file (made on demand)."""
    keys = [(im_id, gt_id) for im_id, image in images.items() for gt_id in range(len(image))]
    return lambda index: f"{path}: image {keys[index][0]}, gt_id {keys[index][1]}"


def _columns(entries: list, fields: tuple[str, ...], where: Callable[[int], str], what: str) -> list[list]:
    """The values of ``fields`` in every entry (JSON objects): one list per field.

    The per-entry checks (an object, every field present) run only to name the first bad entry.
    """
    try:
        return [[entry[name] for entry in entries] for name in fields]
    except (TypeError, KeyError, IndexError):
        pass
    for index, entry in enumerate(entries):
        json_dict(entry, where(index), what)
        for name in fields:
            _require(entry, name, where(index))
    raise DataFileError(f"{where(0)}: expected {what}")  # not reached: the loop names the entry


def _visib_fract(info_path: Path, images: dict[int, list]) -> np.ndarray:
    """visib_fract of every GT instance of ``images`` (scene_gt order) from scene_gt_info.json: (N,).

    NaN where an image has no info entry or an entry no visib_fract; a value present must be a
    number in [0, 1] (a NaN written in the file is an error, not "absent").
    """
    infos = _image_lists(read_json(info_path), info_path, "GT info entries")
    visib, present, where_of = [], [], []
    for im_id, image in images.items():
        entries = infos.get(im_id)
        if entries is None:
            visib.append(np.full(len(image), np.nan))
            continue
        if len(entries) != len(image):
            raise DataFileError(
                f"{info_path}: image {im_id} has {len(entries)} entries, scene_gt.json has {len(image)}")
        visib.append(np.full(len(image), np.nan))
        present.append((len(visib) - 1, entries))
        where_of += [(im_id, gt_id) for gt_id in range(len(entries))]

    def where(index: int) -> str:
        return f"{info_path}: image {where_of[index][0]}, gt_id {where_of[index][1]}"

    values = _visib_values([entry for _, entries in present for entry in entries], where)
    offset = 0
    for part, entries in present:
        visib[part] = values[offset:offset + len(entries)]
        offset += len(entries)
    return np.concatenate(visib) if visib else np.empty(0)


def _visib_values(entries: list, where: Callable[[int], str]) -> np.ndarray:
    """visib_fract of info entries (JSON objects), NaN where absent: (N,) float64, checked."""
    try:
        values = np.array([entry["visib_fract"] for entry in entries])
        if values.dtype.kind in "iuf" and values.ndim == 1 and ((values >= 0) & (values <= 1)).all() \
                and not has_bool(entry["visib_fract"] for entry in entries):
            return values.astype(np.float64, copy=False)
    except (TypeError, KeyError, IndexError, ValueError):
        pass
    values = np.full(len(entries), np.nan)
    for index, entry in enumerate(entries):
        json_dict(entry, where(index), "a GT info entry {visib_fract, ...}")
        if "visib_fract" not in entry:
            continue
        value = entry["visib_fract"]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
            raise DataFileError(f"{where(index)}: visib_fract must be a number in [0, 1], not {value!r}")
        values[index] = value
    return values


def _first_bad_intrinsics(K: np.ndarray) -> tuple[int, str] | None:
    """(index, what is wrong) of the first K (N, 3, 3) that is not a camera matrix, else None."""
    last_row = np.abs(K[:, 2] - [0.0, 0.0, 1.0]).max(axis=1) if len(K) else np.zeros(0)
    focal = np.minimum(K[:, 0, 0], K[:, 1, 1])
    bad = np.flatnonzero((last_row > 1e-9) | ~(focal > 0) | ~(np.abs(np.linalg.det(K)) > 0))
    if not len(bad):
        return None
    index = int(bad[0])
    if last_row[index] > 1e-9:
        return index, "must end with the row 0 0 1"
    return index, "is singular (fx and fy must be > 0)"


def _require(entry: dict, key: str, where: str):
    if key not in entry:
        raise DataFileError(f"{where}: missing field {key!r}")
    return entry[key]


class BopDataset:
    """A BOP dataset split on disk; everything is read on first use and cached.

    root: the BOP datasets root ($BOP_PATH); name: dataset folder (e.g. "tless");
    split: split name ("test"); model_type: "eval", "cad", ... or None for eval with a
    fallback to cad (with a warning) when models_eval is absent.
    """

    def __init__(self, root, name: str = "tless", split: str = "test", model_type: str | None = None,
                 targets_filename: str | os.PathLike = "test_targets_bop19.json"):
        self.root = resolve_bop_path(root)
        self.name = name
        self.split = split
        self.path = self.root / name
        if not self.path.is_dir():
            raise DataFileError(f"{self.path}: dataset folder not found")
        self.params = dataset_params(name) if name in DATASETS else _params_from_folder(self.path, name)
        self.split_path = self.path / self.params.split_dir(split)
        self.model_type = self._choose_model_type(model_type)
        self.models_dir = self.path / ("models" if self.model_type == "" else f"models_{self.model_type}")
        targets_path = Path(targets_filename)
        self.targets_path = targets_path if targets_path.is_absolute() else self.path / targets_path
        self._geometry: dict[int, ModelGeometry] = {}
        self._scene_gt: dict[tuple[int, bool], dict[int, list[GTInstance]]] = {}  # (scene_id, with_info)
        self._scene_poses_read: dict[int, tuple] = {}
        self._scene_camera: dict[int, dict[int, dict]] = {}

    def _choose_model_type(self, requested: str | None) -> str:
        if requested is not None:
            folder = self.path / ("models" if requested == "" else f"models_{requested}")
            if not folder.is_dir():
                raise DataFileError(f"{folder}: model folder not found")
            return requested
        for candidate, warn in (("eval", False), ("cad", True), ("", True)):
            if (self.path / ("models" if candidate == "" else f"models_{candidate}")).is_dir():
                if warn:
                    warnings.warn(
                        f"{self.path}: no models_eval; using {'models' if candidate == '' else 'models_' + candidate}"
                        " as evaluation models (numbers are comparable only with runs on the same models)",
                        stacklevel=3,
                    )
                return candidate
        raise DataFileError(f"{self.path}: no models_eval, models_cad or models folder")

    # Images --------------------------------------------------------------------------------
    @property
    def image_width(self) -> int:
        return self.params.width(self.split)

    # Models --------------------------------------------------------------------------------
    @property
    def models_info_path(self) -> Path:
        return self.models_dir / "models_info.json"

    @cached_property
    def models_info(self) -> dict[int, dict]:
        """{obj_id: entry}, checked once (see :func:`~bopdist_eval.data.models.read_models_info`)."""
        return read_models_info(self.models_info_path)

    @cached_property
    def obj_ids(self) -> list[int]:
        """The objects of models_info plus those with a model file: the ids a results row may name.

        An object without a models_info entry is an error naming models_info.json where it is used
        (a GT instance, a target, :meth:`geometry`), not here: a stray model file harms no command
        that does not use it, and a row naming it is the dataset's fault, not the submission's.
        """
        return sorted(set(self.models_info) | set(list_model_ids(self.models_dir)))

    def _require_model_info(self, obj_id: int, what: str) -> None:
        if obj_id not in self.models_info:
            model = model_path(self.models_dir, obj_id)
            has_model = f"; its model {model.name} is in {self.models_dir.name}" if model.exists() else ""
            raise DataFileError(f"{self.models_info_path}: no entry for obj_id {obj_id} ({what}{has_model})")

    def model_points(self, obj_id: int) -> np.ndarray:
        """All vertices of the evaluation model: (P, 3) float64, exactly as in the file."""
        return read_ply_vertices(model_path(self.models_dir, obj_id))

    def geometry(self, obj_id: int) -> ModelGeometry:
        if obj_id not in self._geometry:
            self._require_model_info(obj_id, "needed for its geometry")
            diameter = float(self.models_info[obj_id]["diameter"])
            self._geometry[obj_id] = ModelGeometry.from_points(self.model_points(obj_id), diameter)
        return self._geometry[obj_id]

    def mesh(self, obj_id: int):
        return load_mesh(model_path(self.models_dir, obj_id))

    # Scenes --------------------------------------------------------------------------------
    @cached_property
    def scene_ids(self) -> list[int]:
        if not self.split_path.is_dir():
            raise DataFileError(f"{self.split_path}: split folder not found")
        return sorted(int(p.name) for p in self.split_path.iterdir() if p.is_dir() and p.name.isdigit())

    def scene_path(self, scene_id: int) -> Path:
        return self.split_path / f"{scene_id:06d}"

    def scene_gt(self, scene_id: int, with_info: bool = True) -> dict[int, list[GTInstance]]:
        """{im_id: [GTInstance, ...]} in gt_id order, with visib_fract from scene_gt_info (NaN if absent).

        Checked once per scene: ids, 9 + 3 finite numbers per pose, R a rotation, every object
        in models_info, and scene_gt_info entries matching (visib_fract in [0, 1]).
        with_info False: scene_gt.json alone, visib_fract NaN, scene_gt_info.json not read (for
        ``bopdist gt-info``, which rewrites that file and must not need the old one); cached apart.
        """
        if (scene_id, with_info) not in self._scene_gt:
            images, obj_ids, R, t = self._scene_poses(scene_id)
            info_path = self.scene_path(scene_id) / "scene_gt_info.json"
            visib = _visib_fract(info_path, images) if with_info and info_path.exists() else np.full(len(R), np.nan)
            scene: dict[int, list[GTInstance]] = {}
            index = 0
            for im_id, image in images.items():
                scene[im_id] = [GTInstance(scene_id, im_id, gt_id, obj_ids[index + gt_id], R[index + gt_id],
                                           t[index + gt_id], float(visib[index + gt_id]))
                                for gt_id in range(len(image))]
                index += len(image)
            self._scene_gt[(scene_id, with_info)] = scene
        return self._scene_gt[(scene_id, with_info)]

    def _scene_poses(self, scene_id: int):
        """scene_gt.json of a scene, checked (once): ({im_id: entries}, obj_ids [N], R (N, 3, 3), t (N, 3))."""
        if scene_id in self._scene_poses_read:
            return self._scene_poses_read[scene_id]
        gt_path = self.scene_path(scene_id) / "scene_gt.json"
        images = _image_lists(read_json(gt_path), gt_path, "GT instances")
        where = _instance_where(gt_path, images)
        entries = [entry for image in images.values() for entry in image]
        obj_ids, R, t = _columns(entries, ("obj_id", "cam_R_m2c", "cam_t_m2c"), where,
                                 "a GT instance {obj_id, cam_R_m2c, cam_t_m2c}")
        obj_ids = stacked_ids(obj_ids, where, "obj_id").tolist()
        R = stacked_numbers(R, 9, lambda i: f"{where(i)}: cam_R_m2c").reshape(-1, 3, 3)
        t = stacked_numbers(t, 3, lambda i: f"{where(i)}: cam_t_m2c")
        bad = first_non_rotation(R)
        if bad is not None:
            raise DataFileError(f"{where(bad[0])}: cam_R_m2c {bad[1]}")
        for index, obj_id in enumerate(obj_ids):
            if obj_id not in self.models_info:
                self._require_model_info(obj_id, f"annotated in {where(index)}")
        self._scene_poses_read[scene_id] = images, obj_ids, R, t
        return images, obj_ids, R, t

    def scene_camera(self, scene_id: int) -> dict[int, dict]:
        """{im_id: {"K": (3, 3), "depth_scale": float, ...raw fields}}, checked once per scene:
        cam_K 9 finite numbers forming an intrinsic matrix (fx, fy > 0, last row 0 0 1),
        depth_scale (when present) a finite number > 0."""
        if scene_id not in self._scene_camera:
            path = self.scene_path(scene_id) / "scene_camera.json"
            content = json_dict(read_json(path), str(path), "{im_id: {cam_K, depth_scale, ...}}")
            keys = [id_key(key, str(path), "image id") for key in content]
            entries = [json_dict(entry, f"{path}: image {im_id}", "a camera {cam_K, ...}")
                       for im_id, entry in zip(keys, content.values())]
            K = stacked_numbers([_require(entry, "cam_K", f"{path}: image {im_id}")
                                 for im_id, entry in zip(keys, entries)],
                                9, lambda i: f"{path}: image {keys[i]}: cam_K").reshape(-1, 3, 3)
            bad = _first_bad_intrinsics(K)
            if bad is not None:
                raise DataFileError(f"{path}: image {keys[bad[0]]}: cam_K {bad[1]} ({K[bad[0]].ravel().tolist()})")
            for im_id, entry in zip(keys, entries):
                scale = entry.get("depth_scale", 1.0)
                if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not np.isfinite(scale) \
                        or scale <= 0:
                    raise DataFileError(f"{path}: image {im_id}: depth_scale must be a finite number > 0, "
                                        f"not {scale!r}")
            self._scene_camera[scene_id] = {im_id: {**entry, "K": K[index]}
                                            for index, (im_id, entry) in enumerate(zip(keys, entries))}
        return self._scene_camera[scene_id]

    def camera_K(self, scene_id: int, im_id: int) -> np.ndarray:
        cameras = self.scene_camera(scene_id)
        if im_id not in cameras:
            raise DataFileError(f"{self.scene_path(scene_id) / 'scene_camera.json'}: no camera for image {im_id}")
        return cameras[im_id]["K"]

    # Targets -------------------------------------------------------------------------------
    @cached_property
    def targets(self) -> list[Target]:
        """The targets file, checked once: a non-empty list of {scene_id, im_id, obj_id, inst_count}
        with integer ids, inst_count >= 1 and every object in models_info."""
        raw = read_json(self.targets_path)
        if not isinstance(raw, list):
            raise DataFileError(f"{self.targets_path}: expected a list of targets, found {type(raw).__name__}")
        if not raw:
            raise DataFileError(f"{self.targets_path}: the list of targets is empty (nothing to evaluate)")
        targets = []
        for index, entry in enumerate(raw):
            where = f"{self.targets_path}: target {index}"
            json_dict(entry, where, "a target {scene_id, im_id, obj_id, inst_count}")
            count = _require(entry, "inst_count", where)
            if isinstance(count, (int, float)) and not isinstance(count, bool) and count < 1:
                raise DataFileError(f"{where}: inst_count must be at least 1, not {count}")
            ids = [json_id(_require(entry, key, where), where, key)
                   for key in ("scene_id", "im_id", "obj_id", "inst_count")]
            if ids[2] not in self.models_info:
                self._require_model_info(ids[2], f"a target in {where}")
            targets.append(Target(*ids))
        return targets

    @cached_property
    def image_targets(self) -> list[tuple[int, int]]:
        """The targets file as BOP'24 image targets: [(scene_id, im_id)], each image once, grouped by
        scene in the order scenes first appear and images in the order they first appear (the
        reference's order). Reads ``[{"scene_id", "im_id"}]`` (test_targets_bop24.json); a BOP'19
        file's entries name their images too (their obj_id / inst_count are not used)."""
        raw = read_json(self.targets_path)
        if not isinstance(raw, list):
            raise DataFileError(f"{self.targets_path}: expected a list of image targets "
                                f"[{{scene_id, im_id}}], found {type(raw).__name__}")
        if not raw:
            raise DataFileError(f"{self.targets_path}: the list of targets is empty (nothing to evaluate)")
        by_scene: dict[int, dict[int, None]] = {}
        for index, entry in enumerate(raw):
            where = f"{self.targets_path}: target {index}"
            json_dict(entry, where, "an image target {scene_id, im_id}")
            scene_id, im_id = (json_id(_require(entry, key, where), where, key) for key in ("scene_id", "im_id"))
            by_scene.setdefault(scene_id, {})[im_id] = None
        return [(scene_id, im_id) for scene_id, images in by_scene.items() for im_id in images]

    # Images and masks (lazy) ---------------------------------------------------------------
    def rgb_path(self, scene_id: int, im_id: int) -> Path:
        folder = self.scene_path(scene_id)
        for name, ext in (("rgb", ".png"), ("rgb", ".jpg"), ("gray", ".tif")):
            candidate = folder / name / f"{im_id:06d}{ext}"
            if candidate.exists():
                return candidate
        raise DataFileError(f"{folder / 'rgb'}: no image {im_id:06d}")

    def mask_path(self, scene_id: int, im_id: int, gt_id: int, visible: bool = True) -> Path:
        return self.scene_path(scene_id) / ("mask_visib" if visible else "mask") / f"{im_id:06d}_{gt_id:06d}.png"

    def load_image(self, path: Path) -> np.ndarray:
        from PIL import Image

        if not path.exists():
            raise DataFileError(f"{path}: image not found")
        with Image.open(path) as image:
            return np.asarray(image)
