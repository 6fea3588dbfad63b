"""VSD error matrices of the BOP'19 protocol: the evaluate layer renders, :mod:`bopdist_eval.metrics.vsd`
computes.

Which pairs get VSD (as the reference's eval_calc_errors.py): the top ``inst_count`` estimates of
each target against the GTs of their object in the image; a pair whose bounding-sphere projections
do not overlap (the reference's approximate test) gets e = 1 without rendering. Pairs with a GT that
is not a valid target are never matched, so they are not rendered either (e = 1 is stored).

Per image: the test depth is read once, each GT needed and each estimate needed is rendered once
(each alone, :meth:`~bopdist_eval.render.renderer.Renderer.render_full_depths`, batched), and each
pair's pixel arithmetic runs in the box holding both silhouettes only.

Depth images: a scene has depth when its folder holds ``depth/``; in such a scene every target image
must have its depth file (a missing or unreadable one is a :class:`~bopdist_eval.io.DataFileError`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bopdist_eval.data.datasets import BopDataset
from bopdist_eval.data.results import PoseResults
from bopdist_eval.io import DataFileError
from bopdist_eval.metrics.vsd import depth_to_distance, sphere_projections_overlap, vsd
from bopdist_eval.render.camera import PixelWindow, project_points
from bopdist_eval.render.gt_info import image_size


@dataclass(frozen=True)
class DepthCoverage:
    """Which target images have a test depth image (by scene: the scene folder holds ``depth/``)."""

    with_depth: frozenset  # {(scene_id, im_id)}
    images: int  # target images in all
    scenes_without: tuple[int, ...]

    @property
    def complete(self) -> bool:
        return len(self.with_depth) == self.images

    @property
    def none(self) -> bool:
        return not self.with_depth


def depth_coverage(dataset: BopDataset, images) -> DepthCoverage:
    """The target images (``images``: :class:`~bopdist_eval.evaluate.targets.TargetImage`) whose
    scene has a ``depth/`` folder."""
    has_depth = {}
    with_depth = set()
    for image in images:
        if image.scene_id not in has_depth:
            has_depth[image.scene_id] = (dataset.scene_path(image.scene_id) / "depth").is_dir()
        if has_depth[image.scene_id]:
            with_depth.add((image.scene_id, image.im_id))
    scenes_without = tuple(sorted(s for s, present in has_depth.items() if not present))
    return DepthCoverage(frozenset(with_depth), len(images), scenes_without)


def load_test_depth(dataset: BopDataset, scene_id: int, im_id: int, size: tuple[int, int]) -> np.ndarray:
    """The test depth image in mm ((H, W) float32, depth_scale applied), or DataFileError
    ``FILE: problem`` (missing, unreadable, not one channel, not the image size)."""
    from PIL import Image, UnidentifiedImageError

    folder = dataset.scene_path(scene_id) / "depth"
    candidates = [folder / f"{im_id:06d}{ext}" for ext in (".png", ".tif")]
    path = next((c for c in candidates if c.exists()), None)
    if path is None:
        raise DataFileError(f"{candidates[0]}: depth image not found (the scene has a depth folder, so every "
                            "target image needs its depth image for VSD)")
    try:
        with Image.open(path) as image:
            raw = np.asarray(image)
    except (OSError, ValueError, SyntaxError, UnidentifiedImageError) as error:
        raise DataFileError(f"{path}: cannot read the depth image ({error})") from None
    if raw.ndim != 2:
        raise DataFileError(f"{path}: a depth image must have one channel, it has shape {raw.shape}")
    if (raw.shape[1], raw.shape[0]) != tuple(size):
        raise DataFileError(f"{path}: depth image is {raw.shape[1]}x{raw.shape[0]}, the images "
                            f"{size[0]}x{size[1]}")
    camera = dataset.scene_camera(scene_id).get(im_id, {})
    if "depth_scale" not in camera:
        # BOP depth PNGs are in units of depth_scale mm (T-LESS: 0.1): guessing 1 would be a silent wrong VSD.
        raise DataFileError(f"{dataset.scene_path(scene_id) / 'scene_camera.json'}: image {im_id} has no "
                            "depth_scale (needed to read its depth image in mm)")
    # In float32, as the reference (inout.load_depth, then depth_im *= depth_scale).
    return raw.astype(np.float32) * np.float32(camera["depth_scale"])


NEAR, FAR = 10.0, 10000.0  # the renderer's clipping depths (mm)


def _projected_window(vertices: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray,
                      width: int, height: int) -> PixelWindow | None:
    """The image pixels that can hold the posed model's silhouette (covered pixel centres lie in the
    convex hull of the projected vertices; one pixel of margin), None when none can. The whole image
    when a vertex lies at or behind the near plane."""
    with np.errstate(over="ignore", invalid="ignore"):  # an absurd t (~1e305) is just far
        camera = vertices @ np.asarray(R).T + np.asarray(t)
        if not np.isfinite(camera).all() or np.all(camera[:, 2] >= FAR):
            return None  # beyond the far plane (or not a number): nothing renders
        if np.any(camera[:, 2] <= NEAR):
            return PixelWindow(0, 0, width, height)
        uv = project_points(K, camera)
    if not np.isfinite(uv).all():
        return None
    x0, y0 = max(int(np.floor(uv[:, 0].min())) - 1, 0), max(int(np.floor(uv[:, 1].min())) - 1, 0)
    x1, y1 = min(int(np.ceil(uv[:, 0].max())) + 2, width), min(int(np.ceil(uv[:, 1].max())) + 2, height)
    if x1 <= x0 or y1 <= y0:
        return None
    return PixelWindow(x0, y0, x1 - x0, y1 - y0)


class _Render:
    """One model rendered alone in its window: ``depth`` (h, w) float32 and the box of its rendered
    pixels in image coordinates (x0, y0, x1, y1), exclusive ends; box None when nothing shows."""

    def __init__(self, renderer, K, instance, vertices):
        obj_id, R, t = instance
        window = _projected_window(vertices, K, R, t, renderer.width, renderer.height)
        self.box = None
        if window is None:
            return
        depth = renderer.render_full_depths(K, [instance], NEAR, FAR, window=window)[0]
        rows = np.flatnonzero(depth.any(axis=1))
        if not len(rows):
            return
        cols = np.flatnonzero(depth.any(axis=0))
        self.x0, self.y0, self.depth = window.x0, window.y0, depth
        self.box = (window.x0 + int(cols[0]), window.y0 + int(rows[0]),
                    window.x0 + int(cols[-1]) + 1, window.y0 + int(rows[-1]) + 1)

    def crop(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """The depth in the image window [x0, x1) x [y0, y1), 0 outside the render."""
        out = np.zeros((y1 - y0, x1 - x0), dtype=np.float32)
        if self.box is None:
            return out
        h, w = self.depth.shape
        ax0, ay0 = max(x0, self.x0), max(y0, self.y0)
        ax1, ay1 = min(x1, self.x0 + w), min(y1, self.y0 + h)
        if ax1 > ax0 and ay1 > ay0:
            out[ay0 - y0:ay1 - y0, ax0 - x0:ax1 - x0] = self.depth[ay0 - self.y0:ay1 - self.y0,
                                                                   ax0 - self.x0:ax1 - self.x0]
        return out


def vsd_error_matrices(results: PoseResults, dataset: BopDataset, items, coverage: DepthCoverage,
                       taus, delta: float, renderer_factory=None) -> dict[int, np.ndarray]:
    """{index in ``items``: (T, E, G) e_VSD} for the items (ImageObjectErrors) of images with depth.

    renderer_factory(width, height): a :class:`~bopdist_eval.render.renderer.Renderer` (default: the
    moderngl one); models are added as needed."""
    from bopdist_eval.render.renderer import Renderer

    factory = renderer_factory or (lambda w, h: Renderer(w, h))
    by_image: dict[tuple[int, int], list[int]] = {}
    for index, item in enumerate(items):
        if (item.scene_id, item.im_id) in coverage.with_depth and len(item.est_rows) and len(item.gt_ids):
            by_image.setdefault((item.scene_id, item.im_id), []).append(index)
    out = {index: np.ones((len(taus), len(item.est_rows), len(item.gt_ids)))
           for index, item in enumerate(items) if (item.scene_id, item.im_id) in coverage.with_depth}
    renderers: dict[tuple[int, int], object] = {}
    vertices: dict[int, np.ndarray] = {}
    try:
        for (scene_id, im_id), indices in by_image.items():
            size = image_size(dataset, scene_id, im_id)
            if size not in renderers:
                renderers[size] = factory(*size)
            renderer = renderers[size]
            depth = load_test_depth(dataset, scene_id, im_id, size)
            K = dataset.camera_K(scene_id, im_id)
            gts = {g.gt_id: g for g in dataset.scene_gt(scene_id)[im_id]}
            # The pairs that need rendering, and the renders they need (each once).
            pairs, gt_needed, est_needed = [], {}, {}
            for index in indices:
                item = items[index]
                radius = 0.5 * dataset.geometry(item.obj_id).diameter
                for e, row in enumerate(item.est_rows.tolist()):
                    for g, gt_id in enumerate(item.gt_ids.tolist()):
                        if not item.valid[g] or not sphere_projections_overlap(radius, results.t[row], gts[gt_id].t):
                            continue
                        pairs.append((index, e, g, row, gt_id))
                        gt_needed.setdefault(gt_id, len(gt_needed))
                        est_needed.setdefault(row, len(est_needed))
            if not pairs:
                continue
            for obj_id in {items[i].obj_id for i in indices} - renderer.model_ids:
                mesh = dataset.mesh(obj_id)
                renderer.add_mesh(obj_id, mesh)
                vertices[obj_id] = np.asarray(mesh.vertices, dtype=np.float64)
            # Each model alone, in the window its projected vertices bound (a small read-back).
            gt_renders = {g: _Render(renderer, K, (gts[g].obj_id, gts[g].R, gts[g].t), vertices[gts[g].obj_id])
                          for g in gt_needed}
            est_renders = {r: _Render(renderer, K, (int(results.obj_id[r]), results.R[r], results.t[r]),
                                      vertices[int(results.obj_id[r])]) for r in est_needed}
            for index, e, g, row, gt_id in pairs:
                item = items[index]
                gt_render, est_render = gt_renders[gt_id], est_renders[row]
                boxes = [b for b in (gt_render.box, est_render.box) if b is not None]
                if not boxes:  # neither model in the image: the union is empty, e = 1
                    continue
                x0, y0 = min(b[0] for b in boxes), min(b[1] for b in boxes)
                x1, y1 = max(b[2] for b in boxes), max(b[3] for b in boxes)
                out[index][:, e, g] = vsd(depth_to_distance(depth[y0:y1, x0:x1], K, x0, y0),
                                          depth_to_distance(est_render.crop(x0, y0, x1, y1), K, x0, y0),
                                          depth_to_distance(gt_render.crop(x0, y0, x1, y1), K, x0, y0),
                                          dataset.geometry(item.obj_id).diameter, taus, delta)
    finally:
        for renderer in renderers.values():
            renderer.release()
    return out
