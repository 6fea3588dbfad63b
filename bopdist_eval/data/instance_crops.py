"""The image crops of a ``bopdist eval`` run folder: written once by the harness
(:mod:`bopdist_eval.evaluate.crops`), shown by the report beside the SO(3) plots (which never opens
the dataset).

``OUT/crops/`` holds, for the most ambiguous target instances
(:func:`~bopdist_eval.data.instance_records.most_ambiguous`, the rule the report picks its SO(3)
plots by), one PNG each, ``<scene_id:06d>_<im_id:06d>_<gt_id:06d>.png``: the RGB image around the
instance's crop box with its GT mask outlines drawn (the visible mask ``mask_visib`` in yellow, the
full silhouette ``mask`` in cyan; the box in magenta where the dataset has no masks), and
``crops.json``::

    {"rule": "most_ambiguous", "count": N, "size": S, "box": "bbox_visib",
     "crops": [{"scene_id", "im_id", "gt_id", "obj_id", "file", "box": [x, y, w, h],
                "region": [x0, y0, x1, y1], "outlines": ["mask_visib", "mask"] | ["box"]}, ...]}

(``box``: the instance's crop box in image pixels; ``region``: the part of the image the PNG shows,
x1 and y1 exclusive; ``outlines``: what is drawn), plus the folder's manifest. A run folder from
before the crops has no ``crops/``: :func:`read_crops` returns None.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from bopdist_eval.io import DataFileError, read_json

CROPS_FOLDER = "crops"
CROPS_INDEX = "crops.json"
#: What a crop may show: the visible GT mask, the full one, or the crop box (no mask in the dataset).
OUTLINES = ("mask_visib", "mask", "box")


def crop_file_name(scene_id: int, im_id: int, gt_id: int) -> str:
    return f"{scene_id:06d}_{im_id:06d}_{gt_id:06d}.png"


@dataclass(frozen=True)
class InstanceCrop:
    """One crop: its instance, the PNG (``path``), the crop box [x, y, w, h] and the shown image
    region [x0, y0, x1, y1] in image pixels, and the outlines drawn on it (:data:`OUTLINES`)."""

    scene_id: int
    im_id: int
    gt_id: int
    obj_id: int
    path: Path
    box: tuple[int, int, int, int]
    region: tuple[int, int, int, int]
    outlines: tuple[str, ...]

    def to_dict(self) -> dict:
        return {"scene_id": self.scene_id, "im_id": self.im_id, "gt_id": self.gt_id, "obj_id": self.obj_id,
                "file": self.path.name, "box": list(self.box), "region": list(self.region),
                "outlines": list(self.outlines)}


@dataclass(frozen=True)
class InstanceCrops:
    """The crops of one run folder (``folder``: its crops/), by (scene_id, im_id, gt_id)."""

    folder: Path
    crops: dict[tuple[int, int, int], InstanceCrop]

    def get(self, scene_id: int, im_id: int, gt_id: int) -> InstanceCrop | None:
        return self.crops.get((int(scene_id), int(im_id), int(gt_id)))


def _integers(value, count: int) -> bool:
    return (isinstance(value, list) and len(value) == count
            and all(isinstance(v, int) and not isinstance(v, bool) for v in value))


def read_crops(run_dir: str | Path) -> InstanceCrops | None:
    """The crops of the run folder ``run_dir``, None when it has none (a run from before them).
    A crops.json that is not the harness's (not JSON, a malformed entry, a listed PNG missing):
    DataFileError naming the file."""
    folder = Path(run_dir) / CROPS_FOLDER
    path = folder / CROPS_INDEX
    if not path.is_file():
        return None
    content = read_json(path)
    if not isinstance(content, dict) or not isinstance(content.get("crops"), list):
        raise DataFileError(f"{path}: no 'crops' list (not the crops index of a bopdist eval run)")
    crops = {}
    for index, entry in enumerate(content["crops"]):
        ids = [entry.get(key) for key in ("scene_id", "im_id", "gt_id", "obj_id")] if isinstance(entry, dict) else []
        if not (_integers(ids, 4) and isinstance(entry.get("file"), str) and _integers(entry.get("box"), 4)
                and _integers(entry.get("region"), 4) and isinstance(entry.get("outlines"), list)
                and set(entry["outlines"]) <= set(OUTLINES)):
            raise DataFileError(f"{path}: crop {index} malformed (scene_id, im_id, gt_id, obj_id, file, box[4], "
                                f"region[4], outlines of {', '.join(OUTLINES)})")
        file = folder / Path(entry["file"]).name
        if not file.is_file():
            raise DataFileError(f"{path}: crop {index}: {file} not found")
        crops[tuple(ids[:3])] = InstanceCrop(*ids, file, tuple(entry["box"]), tuple(entry["region"]),
                                             tuple(entry["outlines"]))
    return InstanceCrops(folder, crops)
