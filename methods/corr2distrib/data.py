"""Training crops for Corr2Distrib, cut once from a BOP training split and kept on disk.

``prepare_crops(dataset, out_dir, size, ...)`` reads every training image once and writes, per
GT instance with enough visible pixels, a crop of the virtual crop camera (crops.py) with a
random in-plane rotation, scale and centre jitter (exact augmentations, drawn per instance from
``default_rng([seed, scene, image, gt_id])``):

    rgb.npy        (N, S, S, 3) uint8
    coords.npy     (N, S, S, 3) uint8   model-frame coordinates of the visible pixels, quantised
                                        over the object's bounding box (256 levels per axis)
    masks.npy      (N, S, S) uint8      bit 0: visible mask, bit 1: amodal mask
    records.npy    structured (N,): scene_id, im_id, gt_id, obj_id, R (3, 3) and t (3,) in the crop camera
    crops.json     sizes, objects' coordinate boxes, the split and parameters; written last

Object coordinates come from the training depth (exact in BOP PBR-style splits, see
``bopdist_eval.synth.dataset.object_coordinates``): ``x_m = R^T (z K^-1 (u, v, 1) - t)``, warped
into the crop with nearest-neighbour sampling so every crop pixel keeps a real surface point.
Resumable: scenes are written to ``parts/`` as they finish (with ``parts/params.json``, the
parameters they were cut with; parts of other parameters are dropped with a warning) and joined
at the end; each .npy file is renamed into place once whole, and crops.json is written last, so
a killed run leaves nothing a rerun trusts. Only a new, empty folder or one of ours (crops.json
or parts/params.json) is written into; only our files are removed from it.
"""

from __future__ import annotations

import json
import re
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from bopdist_eval.data.datasets import BopDataset
from bopdist_eval.io import (DataFileError, DataFileWarning, atomic_path, atomic_write_json, read_json,
                             remove_stale_temporaries)
from methods.corr2distrib.crops import crop_camera, warp

RECORD_DTYPE = np.dtype([("scene_id", "<i4"), ("im_id", "<i4"), ("gt_id", "<i4"), ("obj_id", "<i4"),
                         ("R", "<f8", (3, 3)), ("t", "<f8", (3,))])
CROPS_VERSION = 1


@dataclass(frozen=True)
class CropParams:
    """size: crop side (px); padding: crop side / box side; min_visible_pixels: skip instances with
    fewer visible pixels in the crop; in-plane rotation uniform in [0, 2π), scale in
    [1/scale_jitter, scale_jitter], centre shift up to shift_jitter box sides."""

    size: int = 96
    padding: float = 1.25
    min_visible_pixels: int = 48
    scale_jitter: float = 1.15
    shift_jitter: float = 0.08
    seed: int = 0


@dataclass
class CropSet:
    """The prepared crops (memory-mapped)."""

    root: Path
    rgb: np.ndarray
    coords: np.ndarray
    masks: np.ndarray
    records: np.ndarray
    coord_min: dict[int, np.ndarray]
    coord_scale: dict[int, np.ndarray]
    meta: dict

    def __len__(self) -> int:
        return len(self.records)

    def object_coordinates(self, index: np.ndarray, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Model coordinates (n, 3) mm at pixels (v, u) of crops ``index`` (all (n,))."""
        quantised = self.coords[index, v, u].astype(np.float32)
        obj_ids = self.records["obj_id"][index]
        lows = np.stack([self.coord_min[int(o)] for o in obj_ids])
        scales = np.stack([self.coord_scale[int(o)] for o in obj_ids])
        return lows + (quantised + 0.5) * scales


def _coordinate_boxes(dataset: BopDataset) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray]]:
    low, scale = {}, {}
    for obj_id in dataset.obj_ids:
        points = dataset.model_points(obj_id)
        lo, hi = points.min(0), points.max(0)
        margin = 0.01 * (hi - lo) + 1e-3
        low[obj_id] = (lo - margin).astype(np.float32)
        scale[obj_id] = ((hi - lo + 2 * margin) / 256).astype(np.float32)
    return low, scale


def _image_crops(dataset: BopDataset, scene_id: int, im_id: int, instances, boxes, params: CropParams,
                 low, scale):
    """The crops of one training image: (rgb, coords, masks, records) lists."""
    from bopdist_eval.synth.dataset import object_coordinates

    folder = dataset.scene_path(scene_id)
    camera = dataset.scene_camera(scene_id)[im_id]
    K = camera["K"]
    rgb = dataset.load_image(dataset.rgb_path(scene_id, im_id))
    if rgb.ndim == 2:
        rgb = np.repeat(rgb[..., None], 3, axis=2)
    depth_path = folder / "depth" / f"{im_id:06d}.png"
    depth = dataset.load_image(depth_path).astype(np.float32) * float(camera.get("depth_scale", 1.0))
    out = ([], [], [], [])
    for instance, box in zip(instances, boxes):
        if instance.obj_id not in low or box[2] <= 0 or box[3] <= 0:
            continue
        visible = dataset.load_image(dataset.mask_path(scene_id, im_id, instance.gt_id)) > 0
        if visible.sum() < params.min_visible_pixels:
            continue
        amodal_path = dataset.mask_path(scene_id, im_id, instance.gt_id, visible=False)
        amodal = dataset.load_image(amodal_path) > 0 if amodal_path.exists() else visible
        rng = np.random.default_rng([params.seed, scene_id, im_id, instance.gt_id])
        cam = crop_camera(K, box, params.size, params.padding, in_plane=rng.uniform(0, 2 * np.pi),
                          scale=float(np.exp(rng.uniform(-1, 1) * np.log(params.scale_jitter))),
                          shift=tuple(rng.uniform(-params.shift_jitter, params.shift_jitter, 2)))
        pixels, xyz = object_coordinates(depth, K, instance.R, instance.t, visible & (depth > 0))
        coord_image = np.zeros(visible.shape + (3,), np.uint8)
        q = np.clip(np.floor((xyz - low[instance.obj_id]) / scale[instance.obj_id]), 0, 255).astype(np.uint8)
        coord_image[pixels[:, 1], pixels[:, 0]] = q
        valid = np.zeros(visible.shape, np.uint8)
        valid[pixels[:, 1], pixels[:, 0]] = 1
        mask_bits = (valid | (amodal.astype(np.uint8) << 1)).astype(np.uint8)
        crop_masks = warp(mask_bits, cam, nearest=True)
        if int((crop_masks & 1).sum()) < params.min_visible_pixels:
            continue
        out[0].append(warp(rgb, cam))
        out[1].append(warp(coord_image, cam, nearest=True))
        out[2].append(crop_masks)
        R, t = cam.pose_to_crop(instance.R, instance.t)
        out[3].append((scene_id, im_id, instance.gt_id, instance.obj_id, R, t))
    return out


def prepare_crops(dataset: BopDataset, out_dir, params: CropParams = CropParams(), progress: bool = True) -> CropSet:
    """Cut the training crops of ``dataset`` (a BopDataset of its training split) into out_dir."""
    from tqdm import tqdm

    out_dir = Path(out_dir)
    meta = {"version": CROPS_VERSION, "dataset": str(dataset.split_path), "params": asdict(params)}
    check_crops_folder(out_dir)
    if (out_dir / "crops.json").exists():
        existing = read_json(out_dir / "crops.json")
        if {k: existing.get(k) for k in meta} == meta:
            return load_crops(out_dir)
        raise DataFileError(f"{out_dir / 'crops.json'}: prepared with other parameters "
                            f"({existing.get('params')}); remove the folder or pick another one")
    parts = out_dir / "parts"
    parts.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(parts, every_file=True)
    if (parts / "params.json").exists():
        try:
            previous = read_json(parts / "params.json")
        except DataFileError:
            previous = None
        if previous != meta:
            stale = _part_files(parts)
            if stale:
                was = previous.get("params") if isinstance(previous, dict) else "unreadable"
                warnings.warn(f"{parts / 'params.json'}: the {len(stale)} prepared scene(s) there were cut with other "
                              f"parameters ({was}), not {asdict(params)}; cut again", DataFileWarning, stacklevel=2)
            for path in stale:
                path.unlink()
    atomic_write_json(parts / "params.json", meta)
    low, scale = _coordinate_boxes(dataset)
    scenes = dataset.scene_ids
    for scene_id in tqdm(scenes, desc="training crops (scenes)", disable=not progress):
        part = parts / f"{scene_id:06d}.npz"
        if part.exists() and _part_is_whole(part, params.size):
            continue
        info = read_json(dataset.scene_path(scene_id) / "scene_gt_info.json")
        rgbs, coords, masks, records = [], [], [], []
        for im_id, instances in sorted(dataset.scene_gt(scene_id).items()):
            boxes = [entry["bbox_visib"] for entry in info[str(im_id)]]
            image_out = _image_crops(dataset, scene_id, im_id, instances, boxes, params, low, scale)
            for target, items in zip((rgbs, coords, masks, records), image_out):
                target.extend(items)
        record_array = np.array(records, dtype=RECORD_DTYPE) if records else np.zeros(0, RECORD_DTYPE)
        S = params.size
        with atomic_path(part) as tmp:
            np.savez(tmp, rgb=np.array(rgbs, np.uint8).reshape(-1, S, S, 3),
                     coords=np.array(coords, np.uint8).reshape(-1, S, S, 3),
                     masks=np.array(masks, np.uint8).reshape(-1, S, S), records=record_array)
    # Join the scenes into memory-mappable arrays.
    files = [np.load(parts / f"{scene_id:06d}.npz") for scene_id in scenes]
    total = sum(len(f["records"]) for f in files)
    if total == 0:
        raise DataFileError(f"{dataset.split_path}: no training instance with >= {params.min_visible_pixels} "
                            "visible pixels")
    S = params.size
    arrays = {"rgb": ((total, S, S, 3), np.uint8), "coords": ((total, S, S, 3), np.uint8),
              "masks": ((total, S, S), np.uint8)}
    for name, (shape, dtype) in arrays.items():
        remove_stale_temporaries(out_dir / f"{name}.npy")
        with atomic_path(out_dir / f"{name}.npy") as tmp:
            target = np.lib.format.open_memmap(tmp, mode="w+", dtype=dtype, shape=shape)
            offset = 0
            for f in files:
                block = f[name]
                target[offset:offset + len(block)] = block
                offset += len(block)
            target.flush()
            del target
    remove_stale_temporaries(out_dir / "records.npy")
    with atomic_path(out_dir / "records.npy") as tmp:
        np.save(tmp, np.concatenate([f["records"] for f in files]))
    meta["crops"] = int(total)
    meta["coord_min"] = {str(k): v.tolist() for k, v in low.items()}
    meta["coord_scale"] = {str(k): v.tolist() for k, v in scale.items()}
    atomic_write_json(out_dir / "crops.json", meta)
    for f in files:
        f.close()
    for path in _part_files(parts) + [parts / "params.json"]:
        path.unlink(missing_ok=True)
    try:
        parts.rmdir()  # only when nothing else is in it
    except OSError:
        pass
    return load_crops(out_dir)


_PART_NAME = re.compile(r"^[0-9]{6}(\.tmp)?\.npz$")  # (.tmp: left by earlier versions)


def _part_files(parts: Path) -> list[Path]:
    """The scene parts we write in ``parts`` (NNNNNN.npz), sorted."""
    if not parts.is_dir():
        return []
    return sorted(path for path in parts.iterdir() if _PART_NAME.match(path.name) and path.is_file())


def _part_is_whole(part: Path, size: int) -> bool:
    """Whether a scene part can be joined (else a warning: it is cut again)."""
    try:
        with np.load(part) as f:
            n = len(f["records"])
            ok = (f["records"].dtype == RECORD_DTYPE and f["rgb"].shape == (n, size, size, 3)
                  and f["coords"].shape == (n, size, size, 3) and f["masks"].shape == (n, size, size))
    except Exception:  # noqa: BLE001 - a truncated or foreign file: cut the scene again
        ok = False
    if not ok:
        warnings.warn(f"{part}: not a readable part of {size} px crops; cut again", DataFileWarning, stacklevel=3)
    return ok


def _is_our_crops_json(path: Path) -> bool:
    try:
        content = read_json(path)
    except (DataFileError, OSError):
        return False
    return isinstance(content, dict) and "version" in content and isinstance(content.get("params"), dict)


def check_crops_folder(out_dir, option: str | None = None) -> None:
    """Refuse a crops folder that is neither new, empty, nor one of ours (it holds crops.json or
    parts/params.json written by :func:`prepare_crops`): a dataset's or a user's folder would get
    rgb.npy, coords.npy, ... written into it. Raises :class:`DataFileError`."""
    out_dir = Path(out_dir)
    where = f"{option} {out_dir}" if option else str(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise DataFileError(f"{where}: is a file, not a folder")
    if not out_dir.is_dir():
        return
    if _is_our_crops_json(out_dir / "crops.json") or _is_our_crops_json(out_dir / "parts" / "params.json"):
        return
    entries = [entry for entry in out_dir.iterdir()
               if not (entry.name == "parts" and entry.is_dir() and not any(entry.iterdir()))]
    if entries:
        raise DataFileError(f"{where}: not empty and holds no prepared crops (no crops.json or parts/params.json); "
                            "give a new or empty folder for the training crops")


def load_crops(out_dir) -> CropSet:
    out_dir = Path(out_dir)
    meta = read_json(out_dir / "crops.json")
    return CropSet(out_dir, np.load(out_dir / "rgb.npy", mmap_mode="r"), np.load(out_dir / "coords.npy", mmap_mode="r"),
                   np.load(out_dir / "masks.npy", mmap_mode="r"), np.load(out_dir / "records.npy"),
                   {int(k): np.asarray(v, np.float32) for k, v in meta["coord_min"].items()},
                   {int(k): np.asarray(v, np.float32) for k, v in meta["coord_scale"].items()}, meta)
