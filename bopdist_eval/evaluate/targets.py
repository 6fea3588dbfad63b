"""Target instances shared by both protocols: which GTs count, per image (SPEC §4, §6)."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from bopdist_eval.data.datasets import BopDataset, GTInstance, Target
from bopdist_eval.data.results import PoseResults, ResultsFileError, plural
from bopdist_eval.io import DataFileError
from bopdist_eval.metrics.matching import select_valid_gts


@dataclass(frozen=True)
class TargetImage:
    """One image with targets: all its GTs, which are valid, and the inst_count per object."""

    scene_id: int
    im_id: int
    gts: tuple[GTInstance, ...]
    valid: np.ndarray  # (G,) bool per gt_id
    inst_counts: dict[int, int]


def _image_gts(dataset: BopDataset, scene_id: int, im_id: int, needed_for: str) -> tuple[tuple, np.ndarray]:
    """(GT instances of a target image, their visib_fract): a target image without GT or a GT without
    visib_fract is the dataset's error (``needed_for`` says why visib_fract matters)."""
    scene = dataset.scene_gt(scene_id)
    if im_id not in scene:
        raise DataFileError(f"{dataset.targets_path}: scene {scene_id}, image {im_id} has no GT in scene_gt.json")
    gts = tuple(scene[im_id])
    visib = np.array([g.visib_fract for g in gts])
    if np.isnan(visib).any():
        raise DataFileError(
            f"{dataset.scene_path(scene_id) / 'scene_gt_info.json'}: visib_fract missing for image {im_id}"
            f" (needed {needed_for}; run `bopdist gt-info` to compute it)"
        )
    return gts, visib


def target_images(dataset: BopDataset, visib_gt_min: float = -1.0) -> list[TargetImage]:
    """The dataset's target images in targets-file order, with valid GTs selected as BOP'19."""
    by_image: dict[tuple[int, int], dict[int, int]] = {}
    for target in dataset.targets:
        by_image.setdefault((target.scene_id, target.im_id), {})[target.obj_id] = target.inst_count
    images = []
    for (scene_id, im_id), inst_counts in by_image.items():
        gts, visib = _image_gts(dataset, scene_id, im_id, "to choose the valid GTs")
        valid = select_valid_gts(visib, np.array([g.obj_id for g in gts]), inst_counts, visib_gt_min)
        images.append(TargetImage(scene_id, im_id, gts, valid, inst_counts))
    return images


def detection_images(dataset: BopDataset, visib_gt_min: float = 0.1) -> list[TargetImage]:
    """The BOP'24 target images (:attr:`BopDataset.image_targets`, in the reference's order) with
    every GT instance: ``valid`` says which count as targets (visib_fract >= visib_gt_min; the
    others can be matched but are ignored) and ``inst_counts`` holds every object of the image's
    GT with its number of instances (visible or not), in the order the GT first names them."""
    images = []
    for scene_id, im_id in dataset.image_targets:
        gts, visib = _image_gts(dataset, scene_id, im_id, "to tell the GT instances to ignore")
        inst_counts: dict[int, int] = {}
        for g in gts:
            inst_counts[g.obj_id] = inst_counts.get(g.obj_id, 0) + 1
        images.append(TargetImage(scene_id, im_id, gts, visib >= visib_gt_min, inst_counts))
    return images


def detection_targets(images: list[TargetImage]) -> list[Target]:
    """The (image, object) pairs a BOP'24 row can score in: every object of each target image's GT."""
    return [Target(image.scene_id, image.im_id, obj_id, count) for image in images
            for obj_id, count in image.inst_counts.items()]


# ----------------------------------------------------------------------------------------------
# Results against the targets: a file that can score nothing, inst_ids that name no GT instance.


def _id_list(values, limit: int = 6) -> str:
    """'1, 2, 3' — the first ``limit`` sorted distinct values, then '... (N in all)'."""
    values = sorted(set(int(v) for v in values))
    text = ", ".join(map(str, values[:limit]))
    return text + (f", ... ({len(values)} in all)" if len(values) > limit else "")


def target_rows_problem(results: PoseResults, targets: list[Target], dataset_label: str) -> str | None:
    """Why ``results`` can score nothing against ``targets``, or None when a row is for a target.

    results: the rows read from one file; targets: the dataset's targets (scene_id, im_id,
    obj_id); dataset_label: e.g. ``"lmo/test"``, for the message. Returns ``"FILE: problem"``
    when the file has no row at all (0 bytes, a header only, every row skipped in lenient mode)
    or none of its rows is for a target (image, object) — 0-based scene ids, another dataset's
    images, shifted obj_ids. A file with some rows for targets is fine, however many others it
    has: submissions for a whole test set scored on a subset of its images (a slice, the BOP'19
    targets of a BOP'24 run) and rows for objects that are not targets are normal.
    """
    name = results.path or results.name or "results"
    n = len(results)
    if n == 0:
        if results.skipped_rows:
            return (f"{name}: none of its {results.skipped_rows} rows could be read (each was skipped, see "
                    "the issues): nothing to score, every target counts as missed")
        empty = bool(results.path) and os.path.isfile(results.path) and os.path.getsize(results.path) == 0
        what = "the file is empty (0 bytes)" if empty else "the file holds no rows (a header only)"
        return f"{name}: {what}: nothing to score, every target counts as missed"
    target_images = {(t.scene_id, t.im_id) for t in targets}
    target_objects = {(t.scene_id, t.im_id, t.obj_id) for t in targets}
    keys, inverse = np.unique(np.stack([results.scene_id, results.im_id, results.obj_id], axis=1),
                              axis=0, return_inverse=True)
    triples = [tuple(map(int, key)) for key in keys]
    if any(key in target_objects for key in triples):
        return None
    counts = np.bincount(inverse.ravel(), minlength=len(keys))
    on_images = sum(int(c) for key, c in zip(triples, counts) if key[:2] in target_images)
    rows = plural(n, "row")
    if on_images == 0:
        row_scenes = {key[0] for key in triples}
        target_scenes = {t.scene_id for t in targets}
        if row_scenes & target_scenes:
            scenes = sorted(row_scenes & target_scenes)
            where = (f"rows in scenes {_id_list(scenes)} are for images "
                     f"{_id_list(k[1] for k in triples if k[0] in row_scenes & target_scenes)}; target images there "
                     f"are {_id_list(t.im_id for t in targets if t.scene_id in row_scenes)}")
        else:
            where = f"rows are for scenes {_id_list(row_scenes)}; targets are in scenes {_id_list(target_scenes)}"
        return f"{name}: none of its {rows} is for a target image of {dataset_label} ({where})"
    return (f"{name}: none of its {rows} is for a target object of its image of {dataset_label} ({on_images} "
            f"{'is' if on_images == 1 else 'are'} for target images, with objects "
            f"{_id_list(k[2] for k in triples if k[:2] in target_images)}; the targets there are objects "
            f"{_id_list(t.obj_id for t in targets if (t.scene_id, t.im_id) in {k[:2] for k in triples})})")


def check_target_rows(results: PoseResults, dataset: BopDataset, strict: bool = True,
                      targets: list[Target] | None = None) -> str | None:
    """:func:`target_rows_problem` against the dataset's targets (or ``targets``, e.g. the BOP'24
    :func:`detection_targets`): raises it as a :class:`ResultsFileError` in strict mode, returns
    it (or None) otherwise."""
    targets = dataset.targets if targets is None else targets
    problem = target_rows_problem(results, targets, f"{dataset.name}/{dataset.split}")
    if problem is not None and strict:
        raise ResultsFileError(problem)
    return problem


#: The scorers' ``target_problem`` when the caller has not checked the rows against the targets
#: (:func:`check_target_rows` returns what to pass instead, so that it runs once per file).
UNCHECKED = object()


def target_rows_issues(results: PoseResults, dataset: BopDataset, target_problem=UNCHECKED) -> list[str]:
    """The issue a score records for rows that can score nothing: ``[problem]`` or ``[]``.

    target_problem: what :func:`check_target_rows` returned for these results (None: no problem),
    or :data:`UNCHECKED` to compute it here."""
    if target_problem is UNCHECKED:
        target_problem = target_rows_problem(results, dataset.targets, f"{dataset.name}/{dataset.split}")
    return [] if target_problem is None else [target_problem]


def inst_id_problems(results: PoseResults, images: list[TargetImage], limit: int = 20) -> list[str]:
    """Rows of target images whose ``inst_id`` is not a GT instance of that object in the image.

    results: rows with an ``inst_id`` column (none are checked otherwise); images: the target
    images (with all their GTs). Such rows are ignored by the scoring (they are tied to no target
    instance); each message names the file, the rows' lines and the problem, e.g.
    ``"FILE:4,9: inst_id 7 is not a GT instance of scene 1 image 0 (3 instances)"``. At most
    ``limit`` messages, then one counting the rest.
    """
    if not results.has_inst_id or len(results) == 0:
        return []
    name = results.path or results.name or "results"
    by_image = {(image.scene_id, image.im_id): image for image in images}
    problems: dict[str, list[int]] = {}
    rows_of_image: dict[tuple[int, int], list[int]] = {}
    for row, key in enumerate(zip(results.scene_id.tolist(), results.im_id.tolist())):
        if key in by_image:
            rows_of_image.setdefault(key, []).append(row)
    for key, rows in rows_of_image.items():
        gts = by_image[key].gts
        for row in rows:
            inst_id, obj_id = int(results.inst_id[row]), int(results.obj_id[row])
            if inst_id >= len(gts):
                problem = (f"inst_id {inst_id} is not a GT instance of scene {key[0]} image {key[1]} "
                           f"({plural(len(gts), 'instance')})")
            elif gts[inst_id].obj_id != obj_id:
                problem = (f"inst_id {inst_id} of scene {key[0]} image {key[1]} is a GT of object "
                           f"{gts[inst_id].obj_id}, not of object {obj_id}")
            else:
                continue
            problems.setdefault(problem, []).append(int(results.line[row]))
    out = []
    for problem, lines in problems.items():
        shown = ",".join(map(str, lines[:10])) + (f",... ({len(lines)} rows)" if len(lines) > 10 else "")
        out.append(f"{name}:{shown}: {problem} (ignored)" if results.path else
                   f"{name}: {plural(len(lines), 'row')}: {problem} (ignored)")
    if len(out) > limit:
        out = out[:limit] + [f"{name}: {len(out) - limit} more inst_id problems like these"]
    return out
