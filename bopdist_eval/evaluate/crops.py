"""The image crops of a run folder (``OUT/crops/``, format: :mod:`bopdist_eval.data.instance_crops`):
the harness keeps, for the instances the report draws as SO(3) plots, the image around each with its
GT mask outline, so that the report shows why a GT set has its shape without opening the dataset.

The instances are the most ambiguous ones of the run's records
(:func:`~bopdist_eval.data.instance_records.most_ambiguous`, the report's rule). The masks are the
dataset's own (``<scene>/mask_visib/``, ``<scene>/mask/``), else those of ``bopdist gt-info --out``
(the harness's ``gt_info_root``); with none, the crop box is drawn instead and the index says so.
Nothing is rendered: a crop costs one image and two mask reads.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from bopdist_eval.data.datasets import BopDataset
from bopdist_eval.data.instance_crops import CROPS_FOLDER, CROPS_INDEX, InstanceCrop, crop_file_name
from bopdist_eval.data.instance_records import most_ambiguous
from bopdist_eval.io import (DataFileError, atomic_write_bytes, atomic_write_json, read_manifest,
                             remove_stale_temporaries, write_manifest)

#: Outline colours (RGB) and line widths (px of the written crop).
VISIBLE_COLOUR, FULL_COLOUR, BOX_COLOUR = (255, 215, 0), (0, 200, 255), (255, 0, 200)
VISIBLE_WIDTH, FULL_WIDTH = 2, 1


@dataclass(frozen=True)
class CropParams:
    """count: instances kept (the most ambiguous first; the report's ``--so3-instances`` finds a
    crop for each of its first ``count``; 0: none); size: the longest side of a crop (px); margin:
    the crop box is enlarged by this fraction of its longer side on every side (context around the
    object), as a square where the image allows."""

    count: int = 6
    size: int = 256
    margin: float = 0.25

    def __post_init__(self):
        if self.count < 0 or self.size < 16 or self.margin < 0:
            raise ValueError(f"crops need count >= 0, size >= 16 and margin >= 0, got {self}")


def check_crops_folder(out_dir: str | os.PathLike) -> None:
    """Refuse a run folder whose crops/ holds files the harness did not write (no manifest of
    ``bopdist eval`` there): DataFileError, before anything is predicted."""
    folder = Path(out_dir) / CROPS_FOLDER
    if not folder.exists():
        return
    if not folder.is_dir():
        raise DataFileError(f"{folder}: an existing file where bopdist eval keeps its image crops: not replaced; "
                            "move it away or use another --out")
    manifest = read_manifest(folder)
    if any(folder.iterdir()) and (manifest is None or manifest.get("written_by") != "bopdist eval"):
        raise DataFileError(f"{folder}: a folder that bopdist eval did not write (no manifest of its crops): not "
                            "replaced; move it away or use another --out")


def _region(box, width: int, height: int, margin: float) -> tuple[int, int, int, int]:
    """[x0, y0, x1, y1): a square around ``box`` [x, y, w, h], its side the longer box side plus
    ``margin`` of it on each side, shifted (then clipped) to stay inside the image."""
    x, y, w, h = (float(v) for v in box)
    side = min(max(w, h, 8.0) * (1 + 2 * margin), float(width), float(height))
    cx, cy = x + w / 2, y + h / 2
    x0 = int(round(min(max(cx - side / 2, 0.0), max(width - side, 0.0))))
    y0 = int(round(min(max(cy - side / 2, 0.0), max(height - side, 0.0))))
    return x0, y0, min(width, x0 + int(round(side))), min(height, y0 + int(round(side)))


def _as_rgb(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 of an RGB, RGBA or gray image (16-bit gray scaled to its maximum)."""
    if image.dtype != np.uint8:
        image = image.astype(np.float64)
        image = (255 * image / max(float(image.max()), 1.0)).astype(np.uint8)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    return np.ascontiguousarray(image[..., :3])


def _mask(dataset: BopDataset, scene_id: int, im_id: int, gt_id: int, visible: bool,
          gt_info_root: str | None) -> np.ndarray | None:
    """The GT mask (H, W) bool from the split's scene folder, else gt_info_root's; None when neither has it."""
    candidates = [dataset.mask_path(scene_id, im_id, gt_id, visible)]
    if gt_info_root is not None:
        candidates.append(Path(gt_info_root) / f"{scene_id:06d}" / ("mask_visib" if visible else "mask")
                          / f"{im_id:06d}_{gt_id:06d}.png")
    for path in candidates:
        if path.is_file():
            mask = dataset.load_image(path)
            return (mask[..., 0] if mask.ndim == 3 else mask) > 0
    return None


def crop_image(image: np.ndarray, box, masks: dict[str, np.ndarray], params: CropParams = CropParams()):
    """The crop of ``image`` (H, W[, C]) around ``box`` [x, y, w, h] with the outlines of ``masks``
    ({"mask_visib": (H, W) bool, "mask": ...}; empty: the box is drawn): ((h, w, 3) uint8, region,
    outlines drawn)."""
    import cv2

    rgb = _as_rgb(image)
    height, width = rgb.shape[:2]
    x0, y0, x1, y1 = _region(box, width, height, params.margin)
    scale = params.size / max(x1 - x0, y1 - y0)
    size = (max(1, int(round((x1 - x0) * scale))), max(1, int(round((y1 - y0) * scale))))
    crop = cv2.resize(rgb[y0:y1, x0:x1], size, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    crop = np.ascontiguousarray(crop)
    outlines = []
    for name, colour, line in (("mask", FULL_COLOUR, FULL_WIDTH), ("mask_visib", VISIBLE_COLOUR, VISIBLE_WIDTH)):
        if name not in masks:
            continue
        part = cv2.resize(masks[name][y0:y1, x0:x1].astype(np.uint8), size, interpolation=cv2.INTER_NEAREST)
        contours, _ = cv2.findContours(part, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(crop, contours, -1, colour, line, lineType=cv2.LINE_AA)
        outlines.append(name)
    if not outlines:
        x, y, w, h = (float(v) for v in box)
        corner = (int(round((x - x0) * scale)), int(round((y - y0) * scale)))
        far = (int(round((x + w - x0) * scale)), int(round((y + h - y0) * scale)))
        cv2.rectangle(crop, corner, far, BOX_COLOUR, VISIBLE_WIDTH, lineType=cv2.LINE_AA)
        outlines.append("box")
    return crop, (x0, y0, x1, y1), outlines


def _png(image: np.ndarray) -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG", optimize=True)
    return buffer.getvalue()


def write_instance_crops(out_dir: str | os.PathLike, dataset: BopDataset, instances: pd.DataFrame,
                         boxes: dict[int, dict[int, list]], params: CropParams = CropParams(),
                         gt_info_root: str | None = None, box_name: str = "bbox_visib") -> list[Path]:
    """Write OUT/crops/ (the module docstring) for the run's records ``instances`` (instances.csv's
    rows); boxes: scene -> image -> the crop box [x, y, w, h] of each GT (the harness's GT crops).
    Returns the written paths (the PNGs, then crops.json). Deterministic bytes."""
    folder = Path(out_dir) / CROPS_FOLDER
    picks = most_ambiguous(instances, params.count)
    names = [crop_file_name(int(r.scene_id), int(r.im_id), int(r.gt_id)) for r in picks.itertuples()]
    folder.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(folder, every_file=True)
    write_manifest(folder, "eval", [*names, CROPS_INDEX], complete=False)
    written, entries, images = [], [], {}
    for item, name in zip(picks.itertuples(), names):
        scene_id, im_id, gt_id = int(item.scene_id), int(item.im_id), int(item.gt_id)
        if (scene_id, im_id) not in images:
            images = {(scene_id, im_id): dataset.load_image(dataset.rgb_path(scene_id, im_id))}  # one image at a time
        box = [int(v) for v in boxes[scene_id][im_id][gt_id]]
        masks = {}
        for key, visible in (("mask_visib", True), ("mask", False)):
            mask = _mask(dataset, scene_id, im_id, gt_id, visible, gt_info_root)
            if mask is not None and mask.shape == images[(scene_id, im_id)].shape[:2]:
                masks[key] = mask
        crop, region, outlines = crop_image(images[(scene_id, im_id)], box, masks, params)
        written.append(atomic_write_bytes(folder / name, _png(crop)))
        entries.append(InstanceCrop(scene_id, im_id, gt_id, int(item.obj_id), folder / name, tuple(box),
                                    tuple(int(v) for v in region), tuple(outlines)).to_dict())
    written.append(atomic_write_json(folder / CROPS_INDEX, {
        "rule": "most_ambiguous", "count": params.count, "size": params.size, "margin": params.margin,
        "box": box_name, "crops": entries}))
    write_manifest(folder, "eval", [*names, CROPS_INDEX], complete=True)
    return written
