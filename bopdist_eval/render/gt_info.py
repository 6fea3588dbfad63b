"""GT masks and ``scene_gt_info.json`` rendered from models, GT poses and cameras (``bopdist gt-info``).

The definitions are the BOP toolkit's (scripts/calc_gt_info.py, calc_gt_masks.py):

- ``mask/<im>_<gt>.png``: the object's silhouette rendered alone (occluders ignored), in the image.
- ``mask_visib/<im>_<gt>.png``: its visible part. With a scene depth image (``depth/<im>.png``),
  BOP's test on distances to the camera centre: visible where the rendered object is at most
  ``delta`` (15 mm) behind the measured surface, or where the depth is missing ("bop19" mode).
  Without a depth image (e.g. the T-LESS slice shipped here), the other GT objects are the only
  occluders: visible = pixels where this instance wins the multi-object z-buffer.
- ``px_count_all``: silhouette pixels, also those outside the image (counted on a canvas three
  times the image size, as BOP does; inside the image they are the mask's, so that
  ``px_count_visib <= px_count_all``); ``px_count_valid``: silhouette pixels in the image with a
  depth measurement (without depth images every pixel counts as measured, so it is the in-image
  silhouette); ``px_count_visib``: visible pixels; ``visib_fract = px_count_visib / px_count_all``
  (0 when the silhouette is empty).
- ``bbox_obj`` (whole silhouette, may extend past the image) and ``bbox_visib``:
  ``[x, y, w, h]`` with ``w = x_max - x_min``, ``h = y_max - y_min`` (BOP's ``calc_2d_bbox``,
  no +1); both are ``[-1, -1, -1, -1]`` when nothing is visible (BOP computes ``bbox_obj`` only
  when ``px_count_visib > 0``).

Outputs go to a derived folder, ``<dataset>/<split folder>_gtinfo/<scene>/`` by default; a
dataset's own files are never replaced without ``overwrite``. A scene whose outputs are complete is
skipped, so an interrupted run resumes where it stopped. The files are written by
:mod:`bopdist_eval.data.bop_writer` (masks first, then ``scene_gt_info.json``, atomically, last).
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np

from bopdist_eval.data.bop_writer import sync_file_system, write_mask, write_scene_json
from bopdist_eval.data.datasets import BopDataset, GTInstance
from bopdist_eval.io import DataFileError, DataFileWarning, read_json, remove_stale_temporaries
from bopdist_eval.render.camera import PixelWindow, project_points
from bopdist_eval.render.renderer import Renderer

NO_BBOX = [-1, -1, -1, -1]


@dataclass(frozen=True)
class GtInfoParams:
    """Parameters of the GT info computation (BOP toolkit defaults).

    delta: visibility tolerance in mm (BOP: 15; 5 for ITODD). visib_mode: "bop19" (missing depth
    counts as visible) or "bop18" (as not visible). occluders: "auto" (the scene depth image when
    there is one, else the other GT objects), "depth" (require depth images) or "gt_objects"
    (ignore depth images). canvas_factor: px_count_all and bbox_obj of truncated objects are
    measured on a canvas this many times the image size, centred on it (BOP: 3).
    near, far: clipping depths of the renderer (mm).
    """

    delta: float = 15.0
    visib_mode: str = "bop19"
    occluders: str = "auto"
    canvas_factor: int = 3
    near: float = 10.0
    far: float = 10000.0

    def __post_init__(self):
        if self.visib_mode not in ("bop18", "bop19"):
            raise ValueError(f"visib_mode must be 'bop18' or 'bop19', got {self.visib_mode!r}")
        if self.occluders not in ("auto", "depth", "gt_objects"):
            raise ValueError(f"occluders must be 'auto', 'depth' or 'gt_objects', got {self.occluders!r}")
        if self.canvas_factor < 1 or self.canvas_factor % 2 != 1:
            raise ValueError(f"canvas_factor must be an odd integer >= 1, got {self.canvas_factor}")


@dataclass(frozen=True, eq=False)
class ImageGtInfo:
    """GT info of one image: ``infos[gt_id]`` (scene_gt_info.json entries) and (N, H, W) bool masks."""

    infos: list[dict]
    masks: np.ndarray
    masks_visib: np.ndarray
    occluders: str  # "depth" or "gt_objects": what decided visibility


@dataclass
class GtInfoSummary:
    """What :func:`write_gt_info` did."""

    out_root: Path
    scenes_written: list[int] = field(default_factory=list)
    scenes_skipped: list[int] = field(default_factory=list)
    images: int = 0
    instances: int = 0


# Pure helpers ---------------------------------------------------------------------------------
def bbox_2d(xs: np.ndarray, ys: np.ndarray) -> list[int]:
    """BOP's calc_2d_bbox: [x_min, y_min, x_max - x_min, y_max - y_min] of pixel coordinates."""
    if len(xs) == 0:
        return list(NO_BBOX)
    x_min, y_min = int(xs.min()), int(ys.min())
    return [x_min, y_min, int(xs.max()) - x_min, int(ys.max()) - y_min]


def distance_image(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W) depth (z, mm) -> (H, W) float64 distance to the camera centre; 0 stays 0."""
    height, width = depth.shape
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    depth = depth.astype(np.float64)
    x = (u - K[0, 2]) * depth / K[0, 0]
    y = (v - K[1, 2]) * depth / K[1, 1]
    return np.sqrt(x * x + y * y + depth * depth)


def visible_mask_from_depth(scene_distance: np.ndarray, model_distance: np.ndarray, delta: float,
                            visib_mode: str = "bop19") -> np.ndarray:
    """BOP's estimate_visib_mask_gt on distance images (H, W): visible surface of the rendered model.

    The difference is taken in float32, as the BOP toolkit does.
    """
    difference = model_distance.astype(np.float32) - scene_distance.astype(np.float32)
    if visib_mode == "bop18":
        return (difference <= delta) & (scene_distance > 0) & (model_distance > 0)
    return ((difference <= delta) | (scene_distance == 0)) & (model_distance > 0)


def _silhouette_extent(vertices: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray, width: int, height: int,
                       params: GtInfoParams) -> tuple[PixelWindow | None, tuple[int, int, int, int]]:
    """(truncation window, in-image box) of a posed model's silhouette.

    Covered pixel centres lie in the convex hull of the projected vertices, so vertices projecting
    inside [0, W-1] x [0, H-1] (all in front of the near plane) mean an untruncated silhouette:
    the window is then None, else the canvas window that holds the silhouette. The box
    ``(x0, y0, x1, y1)`` (exclusive ends) bounds the silhouette's in-image pixels, with a pixel
    of margin (the whole image when a vertex lies behind the near plane).
    """
    margin = (params.canvas_factor - 1) // 2
    canvas = (-margin * width, -margin * height, params.canvas_factor * width, params.canvas_factor * height)
    camera = vertices @ R.T + t
    if np.any(camera[:, 2] <= params.near):
        return PixelWindow(*canvas), (0, 0, width, height)
    uv = project_points(K, camera)
    low, high = uv.min(axis=0), uv.max(axis=0)
    box = (min(max(int(np.floor(low[0])) - 1, 0), width), min(max(int(np.floor(low[1])) - 1, 0), height),
           max(min(int(np.ceil(high[0])) + 2, width), 0), max(min(int(np.ceil(high[1])) + 2, height), 0))
    if low[0] >= 0 and low[1] >= 0 and high[0] <= width - 1 and high[1] <= height - 1:
        return None, box
    x0 = max(int(np.floor(low[0])) - 1, canvas[0])
    y0 = max(int(np.floor(low[1])) - 1, canvas[1])
    x1 = min(int(np.ceil(high[0])) + 1, canvas[0] + canvas[2] - 1)
    y1 = min(int(np.ceil(high[1])) + 1, canvas[1] + canvas[3] - 1)
    if x1 < x0 or y1 < y0:  # entirely off the canvas
        return PixelWindow(canvas[0], canvas[1], 1, 1), box
    return PixelWindow(x0, y0, x1 - x0 + 1, y1 - y0 + 1), box


# One image ------------------------------------------------------------------------------------
def image_gt_info(renderer: Renderer, K: np.ndarray, gts: list[GTInstance], vertices: dict[int, np.ndarray],
                  depth: np.ndarray | None = None, params: GtInfoParams = GtInfoParams()) -> ImageGtInfo:
    """GT info of one image (see the module docstring).

    renderer: holds every model of ``gts``, image-sized; K: (3, 3); gts: the image's GT in gt_id
    order; vertices: obj_id -> (V, 3) model vertices (for the truncation test); depth: (H, W)
    scene depth in mm (0 = missing) or None.

    Per instance, the pixel arithmetic runs in the box of its projected model only (the
    silhouette cannot leave it), with the same per-pixel operations as on the whole image.
    """
    width, height = renderer.width, renderer.height
    K = np.asarray(K, dtype=np.float64)
    instances = [(gt.obj_id, gt.R, gt.t) for gt in gts]
    use_depth = depth is not None and params.occluders != "gt_objects"
    if params.occluders == "depth" and depth is None:
        raise DataFileError("occluders='depth' but the image has no depth image")
    if depth is not None and depth.shape != (height, width):
        raise DataFileError(f"depth image is {depth.shape[1]}x{depth.shape[0]}, the renderer {width}x{height}")
    full_depths = renderer.render_full_depths(K, instances, params.near, params.far)
    extents = [_silhouette_extent(vertices[gt.obj_id], K, gt.R, gt.t, width, height, params) for gt in gts]
    masks = np.zeros((len(gts), height, width), dtype=bool)
    masks_visib = np.zeros_like(masks)
    if not use_depth:
        instance_map = renderer.render(K, instances, params.near, params.far, outputs=("instance",)).instance
    infos = []
    for index, gt in enumerate(gts):
        window, (bx0, by0, bx1, by1) = extents[index]
        box = (slice(by0, by1), slice(bx0, bx1))
        np.greater(full_depths[index][box], 0, out=masks[index][box])
        ys, xs = np.nonzero(masks[index][box])
        ys, xs = ys + by0, xs + bx0
        if use_depth:
            # Only the silhouette's pixels can be visible: distance_image's per-pixel arithmetic
            # on those pixels alone, for the scene and for the model.
            scene_depth = depth[ys, xs].astype(np.float64)
            x = (xs - K[0, 2]) * scene_depth / K[0, 0]
            y = (ys - K[1, 2]) * scene_depth / K[1, 1]
            scene_distance = np.sqrt(x * x + y * y + scene_depth * scene_depth)
            model_depth = full_depths[index][ys, xs].astype(np.float64)
            x = (xs - K[0, 2]) * model_depth / K[0, 0]
            y = (ys - K[1, 2]) * model_depth / K[1, 1]
            model_distance = np.sqrt(x * x + y * y + model_depth * model_depth)
            visible = visible_mask_from_depth(scene_distance, model_distance, params.delta, params.visib_mode)
            px_count_valid = int(np.count_nonzero(scene_depth > 0))
        else:
            px_count_valid = int(len(xs))
        if use_depth:
            masks_visib[index][ys[visible], xs[visible]] = True
            visib_xs, visib_ys = xs[visible], ys[visible]
        else:  # the pixels where this instance wins the multi-object z-buffer
            np.equal(instance_map, index, out=masks_visib[index])
            visib_ys, visib_xs = np.nonzero(masks_visib[index])
        if window is not None:
            # The canvas render gives the silhouette's pixels outside the image; inside it, the image
            # render's (the two rasters may disagree by a pixel along an edge, and the visible pixels
            # are a subset of the image render's: px_count_visib <= px_count_all, visib_fract <= 1).
            large = renderer.render_masks(K, [instances[index]], params.near, params.far, window=window)[0]
            large_ys, large_xs = np.nonzero(large)
            large_xs, large_ys = large_xs + window.x0, large_ys + window.y0
            outside = (large_xs < 0) | (large_xs >= width) | (large_ys < 0) | (large_ys >= height)
            all_xs = np.concatenate([xs, large_xs[outside]])
            all_ys = np.concatenate([ys, large_ys[outside]])
        else:
            all_xs, all_ys = xs, ys
        px_count_all = int(len(all_xs))
        px_count_visib = int(len(visib_xs))
        infos.append({
            "bbox_obj": bbox_2d(all_xs, all_ys) if px_count_visib > 0 else list(NO_BBOX),
            "bbox_visib": bbox_2d(visib_xs, visib_ys),
            "px_count_all": px_count_all,
            "px_count_valid": px_count_valid,
            "px_count_visib": px_count_visib,
            "visib_fract": float(px_count_visib / px_count_all) if px_count_all > 0 else 0.0,
        })
    return ImageGtInfo(infos, masks, masks_visib, "depth" if use_depth else "gt_objects")


# Files ----------------------------------------------------------------------------------------
def _depth_path(scene_path: Path, im_id: int) -> Path | None:
    for ext in (".png", ".tif"):
        candidate = scene_path / "depth" / f"{im_id:06d}{ext}"
        if candidate.exists():
            return candidate
    return None


def load_depth_mm(dataset: BopDataset, scene_id: int, im_id: int) -> np.ndarray | None:
    """The scene depth image in mm (depth_scale applied), (H, W) float64, or None when absent."""
    path = _depth_path(dataset.scene_path(scene_id), im_id)
    if path is None:
        return None
    camera = dataset.scene_camera(scene_id).get(im_id, {})
    raw = dataset.load_image(path)
    if raw.ndim != 2:
        raise DataFileError(f"{path}: a depth image must have one channel, it has shape {raw.shape}")
    return raw.astype(np.float64) * float(camera.get("depth_scale", 1.0))


def image_size(dataset: BopDataset, scene_id: int, im_id: int) -> tuple[int, int]:
    """(width, height) from the dataset definition, else from the image file."""
    sizes = dataset.params.image_size
    for key in (dataset.split, dataset.params.split_dir(dataset.split), "*"):
        if key in sizes:
            return tuple(sizes[key])
    from PIL import Image

    with Image.open(dataset.rgb_path(scene_id, im_id)) as image:
        return image.size


def default_out_root(dataset: BopDataset) -> Path:
    return dataset.path / f"{dataset.params.split_dir(dataset.split)}_gtinfo"


#: What marks a folder as a dataset's scene folder (its inputs): never an output folder of gt-info.
DATASET_SCENE_ENTRIES = ("scene_gt.json", "scene_camera.json", "rgb", "depth", "gray")


def _dataset_scene_entry(folder: Path, names=DATASET_SCENE_ENTRIES) -> Path | None:
    """The first of a dataset scene folder's own entries (``names``) that ``folder`` holds, or None."""
    for name in names:
        if (folder / name).exists():
            return folder / name
    return None


def _check_out_root(dataset: BopDataset, out_root: Path) -> None:
    """Refuse an out root that is a dataset's scene folder or lies inside one (the scenes would be
    nested among that scene's files). Only the scene's JSON files mark a folder above --out as a
    scene (a home folder may well hold a folder named depth)."""
    for folder in (out_root.resolve(), *out_root.resolve().parents):
        entry = _dataset_scene_entry(folder, ("scene_gt.json", "scene_camera.json"))
        if entry is not None:
            raise DataFileError(f"{out_root}: inside the dataset scene folder {folder} (it holds {entry.name}); "
                                f"--out names a folder of scene folders, e.g. the default {default_out_root(dataset)}")


def _written_info(info_path: Path, warn: bool = True) -> dict | None:
    """The scene_gt_info.json an earlier run wrote (a JSON object), or None when there is none; one that
    cannot be read is ignored (the scene is computed again), with a DataFileWarning naming it if ``warn``."""
    if not info_path.exists():
        return None
    try:
        written = read_json(info_path)
    except DataFileError as error:
        problem = str(error)
    else:
        if isinstance(written, dict) and all(isinstance(entries, list) for entries in written.values()):
            return written
        problem = f"{info_path}: expected an object of image id -> list of entries"
    if warn:
        warnings.warn(f"{problem}: not a usable output of an earlier run, the scene is computed again",
                      DataFileWarning)
    return None


def _scene_complete(scene_out: Path, scene_gt: dict[int, list[GTInstance]], im_ids: Iterable[int]) -> bool:
    written = _written_info(scene_out / "scene_gt_info.json")
    if written is None:
        return False
    for im_id in im_ids:
        entries = written.get(str(im_id))
        if entries is None or len(entries) != len(scene_gt[im_id]):
            return False
        for gt_id in range(len(entries)):
            name = f"{im_id:06d}_{gt_id:06d}.png"
            if not (scene_out / "mask" / name).exists() or not (scene_out / "mask_visib" / name).exists():
                return False
    return True


def write_gt_info(dataset: BopDataset, out_root: str | os.PathLike | None = None,
                  scene_ids: Iterable[int] | None = None, im_ids: Iterable[int] | None = None,
                  overwrite: bool = False, params: GtInfoParams = GtInfoParams(), progress: bool = True,
                  backend: str = "moderngl") -> GtInfoSummary:
    """Render masks and scene_gt_info.json for the scenes of ``dataset`` (all by default).

    out_root: folder of the scene folders (default :func:`default_out_root`; the split folder
    itself writes in place, which needs ``overwrite`` where the dataset has files; a scene folder
    of another split or dataset there (scene_gt.json, rgb/, ...) needs ``overwrite``; an out root
    inside a scene folder is refused).
    im_ids: restrict each scene to these images (its scene_gt_info.json then keeps the entries
    of other images already written there). A scene whose outputs are complete is skipped unless
    ``overwrite``.
    """
    from tqdm import tqdm

    out_root = Path(out_root) if out_root is not None else default_out_root(dataset)
    in_place = out_root.resolve() == dataset.split_path.resolve()
    _check_out_root(dataset, out_root)
    scene_ids = sorted(scene_ids) if scene_ids is not None else dataset.scene_ids
    wanted_images = set(im_ids) if im_ids is not None else None
    summary = GtInfoSummary(out_root)
    plan = []
    for scene_id in scene_ids:
        if not dataset.scene_path(scene_id).is_dir():
            raise DataFileError(f"{dataset.scene_path(scene_id)}: scene folder not found")
        scene_gt = dataset.scene_gt(scene_id, with_info=False)  # the old scene_gt_info.json is what this rewrites
        dataset.scene_camera(scene_id)  # read (and checked) now: a bad camera stops the run before it renders
        images = sorted(im for im in scene_gt if wanted_images is None or im in wanted_images)
        scene_out = out_root / f"{scene_id:06d}"
        foreign = None if in_place else _dataset_scene_entry(scene_out)
        if foreign is not None and not overwrite:  # e.g. --out another split's folder: its scenes are data
            raise DataFileError(f"{scene_out}: a dataset's scene folder (it holds {foreign.name}), not this "
                                f"split's; pass --overwrite to write its scene_gt_info.json and masks anyway, or "
                                f"write to a derived folder (the default {default_out_root(dataset)})")
        if not overwrite and _scene_complete(scene_out, scene_gt, images):
            summary.scenes_skipped.append(scene_id)
            continue
        if in_place and not overwrite:
            existing = [scene_out / name for name in ("scene_gt_info.json", "mask", "mask_visib")
                        if (scene_out / name).exists()]
            if existing:
                raise DataFileError(f"{existing[0]}: the dataset's own file; pass --overwrite to replace it, "
                                    "or write to a derived folder (the default)")
        plan.append((scene_id, scene_gt, images))

    renderer, vertices = None, {}
    try:
        with tqdm(total=sum(len(images) for _, _, images in plan), desc="gt-info", unit="image",
                  disable=not progress) as bar:
            for scene_id, scene_gt, images in plan:
                scene_out = out_root / f"{scene_id:06d}"
                for folder in ("mask", "mask_visib"):
                    (scene_out / folder).mkdir(parents=True, exist_ok=True)
                    remove_stale_temporaries(scene_out / folder, every_file=True)  # a killed run's
                remove_stale_temporaries(scene_out / "scene_gt_info.json")
                scene_info = {}
                for im_id in images:
                    size = image_size(dataset, scene_id, im_id)
                    if renderer is None or (renderer.width, renderer.height) != size:
                        if renderer is not None:
                            renderer.release()
                        renderer = Renderer(*size, backend=backend)
                    for gt in scene_gt[im_id]:
                        if gt.obj_id not in renderer.model_ids:
                            mesh = dataset.mesh(gt.obj_id)
                            renderer.add_mesh(gt.obj_id, mesh)
                            vertices[gt.obj_id] = np.asarray(mesh.vertices, dtype=np.float64)
                    result = image_gt_info(renderer, dataset.camera_K(scene_id, im_id), scene_gt[im_id], vertices,
                                           load_depth_mm(dataset, scene_id, im_id), params)
                    for gt_id in range(len(scene_gt[im_id])):
                        name = f"{im_id:06d}_{gt_id:06d}.png"
                        write_mask(scene_out / "mask" / name, result.masks[gt_id])
                        write_mask(scene_out / "mask_visib" / name, result.masks_visib[gt_id])
                    scene_info[im_id] = result.infos
                    summary.images += 1
                    summary.instances += len(result.infos)
                    bar.update(1)
                info_path = scene_out / "scene_gt_info.json"
                if wanted_images is not None:  # keep the other images' entries (of a readable file)
                    previous = _written_info(info_path, warn=overwrite) or {}  # else: warned above
                    try:
                        scene_info = {**{int(key): value for key, value in previous.items()}, **scene_info}
                    except ValueError:
                        warnings.warn(f"{info_path}: a key is not an image id; its entries are not kept",
                                      DataFileWarning)
                sync_file_system()  # the masks are on disk before the JSON file says the scene is complete
                write_scene_json(info_path, scene_info, sort_keys=True)  # last: marks the scene done
                summary.scenes_written.append(scene_id)
    finally:
        if renderer is not None:
            renderer.release()
    return summary
