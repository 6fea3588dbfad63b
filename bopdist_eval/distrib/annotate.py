"""Image-wise GT pose distributions (SPEC §5, BOP-Distrib): which candidate symmetries an image cannot tell apart.

For a GT instance k of object o with pose T_gt and a candidate set C_o (model -> model rigid
transforms, index 0 the identity; :mod:`bopdist_eval.geometry.partial_symmetry` finds them), the
GT distribution is ``G_k = {T_gt ∘ S : S ∈ S_k}`` with ``S_k ⊆ C_o`` the candidates that map the
*visible* surface onto the surface:

1. **Point set.** An area-uniform sample of ``point_count`` surface points of the model, each
   with the normal of the face it lies on (seeded per object: every instance of an object uses the
   same points). Not the model vertices: a vertex has no single normal (at a sharp edge the
   averaged normal is 45° off both faces, so eps_n = 30° would fail it even for the identity), and
   CAD vertex density follows the tessellation (T-LESS: long slivers), so a point count ``tau``
   would mean a different surface area on every model. With a fixed sample size, tau = 28 points
   is the same fraction of the surface (28 / point_count) for every object.
2. **Visible points V_k** (:func:`visible_points`): a point is visible when it faces the camera,
   projects inside the image (``image_bounds``), is not behind the instance's own surface (its
   depth is at most the rendered depth of the instance at its pixel + ``depth_tolerance`` ×
   diameter: self-occlusion), and its pixel belongs to the instance's visible mask: BOP
   ``mask_visib`` when the dataset has it (``occlusion="mask_visib"``), else the instance map
   rendered with all GT objects of the image (``occlusion="render"``; "auto" picks per scene).
3. **Test** (:func:`candidate_failures`): for S = (R_s, t_s) and v ∈ V_k, q = S^-1 v = R_s^T (v - t_s)
   with predicted normal R_s^T n_v; ok(v, S) when q lies on the surface: one of the ``neighbours``
   nearest points of a dense surface sample (``index_points``, in a cKDTree) within
   eps_d + ``spacing_allowance`` × its spacing has a tangent plane closer than eps_d (= ``eps_d`` ×
   diameter) and a normal within ``eps_n`` degrees. S is kept when at most ``tau`` points of V_k fail
   (``tau_fraction`` × |V_k| instead, when given). The identity is always kept. Candidates are
   tested on growing chunks of V_k and dropped as soon as more than tau points failed, which is
   exact (the failure count only grows) and makes rejections cheap.

Note: eps_d also bounds how far a pose may move and still count as the same: the continuous
candidates one or two steps (1.14°) from the identity usually pass even when a symmetry-breaking
feature is visible, since they move no point by more than about eps_d.

Files (written atomically, one per scene, deterministic bytes):

- ``<split>/<scene>/scene_gt_distrib.json`` (variant "indexed")::

      {"header": {"format": "bopdist-gt-distrib/1", "variant": "indexed", "params": {...},
                  "point_set": {...}, "occlusion_source": "render", "code_version": "...",
                  "candidates": {obj_id: {"source", "file", "sha256", "transforms_sha256", "count"}},
                  "models": {obj_id: {"file", "sha256"}}, "dataset", "split", "scene_id"},
       "images": {im_id: [{"gt_id", "obj_id", "sym_ids": [0, ...], "visible_points"}, ...]}}

  ``sym_ids`` index the object's candidates file (sorted, 0 first). The header and the data are
  one file (no sidecar to fall out of step); the reader also accepts a bare
  ``{im_id: [...]}`` map (other tools' files, without a header).
- ``<split>/<scene>/scene_gt_distrib_poses.json`` (variant "poses", self-contained): the same
  header with ``"format": "bopdist-gt-distrib-poses/1"`` and per instance ``"poses": [{"R": [9],
  "t": [3]}, ...]``, the model-to-camera poses of G_k (R to 1e-9, t to 1e-6 mm), first the GT
  pose itself (checked against scene_gt on loading); its sym_ids are kept for provenance only.

Both load through :func:`read_gt_distrib` and the GT source :class:`DistribGT`. Statistics per
object (sizes of S_k, agreement with the global models_info set) come from
:func:`annotation_statistics` and :func:`statistics_table`.
"""

from __future__ import annotations

import hashlib
import json
import math
import multiprocessing
import os
import tempfile
import time
import warnings
from collections import Counter
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np
from scipy.spatial import cKDTree

from bopdist_eval.data.checks import rigid_transforms
from bopdist_eval.data.datasets import BopDataset, GTInstance
from bopdist_eval.geometry.surface import sample_surface
from bopdist_eval.geometry.symmetries import SymmetryParams, symmetric_copies, symmetry_transforms
from bopdist_eval.io import (DataFileError, DataFileWarning, atomic_write_json, atomic_write_text, read_json,
                             die_with_parent, remove_stale_temporaries)
from bopdist_eval.metrics.pose_distances import PoseSet
from bopdist_eval.render.camera import PixelWindow  # pure numpy: no GL context at import

FORMAT_INDEXED = "bopdist-gt-distrib/1"
FORMAT_POSES = "bopdist-gt-distrib-poses/1"
FILE_INDEXED = "scene_gt_distrib.json"
FILE_POSES = "scene_gt_distrib_poses.json"
STATS_FILE = "gt_distrib_stats.json"
CANDIDATES_DIR = "distrib_candidates"
OCCLUSION_SOURCES = ("auto", "mask_visib", "render")


# ----------------------------------------------------------------------------------------------
# Parameters


@dataclass(frozen=True)
class AnnotationParams:
    """Parameters of the per-instance test (SPEC §5); lengths as fractions of the object diameter.

    eps_d: surface distance tolerance (SPEC eps_d = 1 % of the diameter).
    eps_n: normal angle tolerance in degrees (SPEC eps_n = 30°).
    tau: a candidate is kept when at most this many visible points fail (SPEC tau = 28).
    tau_fraction: when set, at most ``tau_fraction × |V_k|`` points may fail instead of ``tau``.
    point_count, seed: the point set: ``point_count`` area-uniform surface samples with face
        normals, drawn from ``numpy.random.default_rng([seed, obj_id, 0])`` (see the module
        docstring for why not the model vertices).
    index_points: size of the dense surface sample the KD-tree holds (drawn with
        ``[seed, obj_id, 1]``); its spacing is sqrt(area / index_points).
    neighbours: nearest index points examined for a point the nearest one fails (edges).
    spacing_allowance: an index point counts when within eps_d + this × spacing of q.
    oriented_normals: normals must agree in sign (outward normals); False compares |cos| and
        drops the front-facing test (meshes with inconsistent winding).
    occlusion: "auto" (per scene: "mask_visib" when the scene has a mask_visib folder, else
        "render"), "mask_visib" (BOP masks, required) or "render" (instance map of all GT objects).
    image_bounds: points projecting outside the image are not visible (SPEC). False keeps them
        when they face the camera and pass the self-occlusion test on a render of the instance
        beyond the image; other objects cannot be tested there and never hide them.
    front_facing: a point whose outward normal faces away from the camera is not visible (on a
        closed surface it is hidden by the object itself; the z-buffer tolerance alone would let
        back faces of thin walls and silhouette rims through).
    depth_tolerance: self-occlusion z-buffer tolerance: visible when the point's depth is at most
        the rendered depth at its pixel + this × diameter (the rendered depth is the surface at the
        pixel centre, the point anywhere in the pixel).
    near, far: renderer clipping depths (mm).
    """

    eps_d: float = 0.01
    eps_n: float = 30.0
    tau: int = 28
    tau_fraction: float | None = None
    point_count: int = 10_000
    seed: int = 0
    index_points: int = 100_000
    neighbours: int = 8
    spacing_allowance: float = 2.0
    oriented_normals: bool = True
    occlusion: str = "auto"
    image_bounds: bool = True
    front_facing: bool = True
    depth_tolerance: float = 0.01
    near: float = 10.0
    far: float = 10000.0

    def __post_init__(self):
        problems = []
        if not self.eps_d > 0:
            problems.append(f"eps_d must be > 0, got {self.eps_d}")
        if not 0 < self.eps_n < 180:
            problems.append(f"eps_n must lie in (0, 180) degrees, got {self.eps_n}")
        if int(self.tau) != self.tau or self.tau < 0:
            problems.append(f"tau must be a non-negative integer, got {self.tau}")
        if self.tau_fraction is not None and not 0 <= self.tau_fraction < 1:
            problems.append(f"tau_fraction must lie in [0, 1), got {self.tau_fraction}")
        if self.point_count < 1 or self.index_points < 1 or self.neighbours < 1:
            problems.append("point_count, index_points and neighbours must be >= 1")
        if self.occlusion not in OCCLUSION_SOURCES:
            problems.append(f"occlusion must be one of {', '.join(OCCLUSION_SOURCES)}, got {self.occlusion!r}")
        if self.depth_tolerance < 0:
            problems.append(f"depth_tolerance must be >= 0, got {self.depth_tolerance}")
        if problems:
            raise ValueError("; ".join(problems))

    def max_failures(self, visible_count: int) -> float:
        """How many of ``visible_count`` visible points may fail for a candidate to be kept."""
        return self.tau if self.tau_fraction is None else self.tau_fraction * visible_count

    def to_json(self) -> dict:
        return asdict(self)

    def point_set(self) -> dict:
        """The point-set description recorded in the file header."""
        return {"type": "surface_sample", "sampling": "area-uniform on the faces", "normals": "face",
                "count": self.point_count, "seed": self.seed}


# ----------------------------------------------------------------------------------------------
# Candidate sets


def _sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@dataclass(frozen=True, eq=False)
class CandidateSet:
    """The candidate transforms C_o of one object: R (C, 3, 3), t (C, 3) model -> model, index 0 the identity.

    source: "file" (a distrib_candidates file), "models_info" (the global symmetries, SPEC §2) or
    "memory"; path and file_sha256 for files. ``transforms_sha256`` hashes the transforms
    themselves (rounded to 1e-10): it identifies what the sym_ids of an annotation refer to.
    """

    obj_id: int
    R: np.ndarray
    t: np.ndarray
    source: str = "memory"
    path: Path | None = None
    file_sha256: str | None = None

    def __post_init__(self):
        R = np.asarray(self.R, dtype=np.float64)
        t = np.asarray(self.t, dtype=np.float64)
        if R.ndim != 3 or R.shape[1:] != (3, 3) or t.shape != (len(R), 3) or len(R) == 0:
            raise ValueError(f"obj {self.obj_id}: candidates need R (C, 3, 3) and t (C, 3) with C > 0, "
                             f"got {R.shape} and {t.shape}")
        if not (np.allclose(R[0], np.eye(3), atol=1e-9) and np.allclose(t[0], 0.0, atol=1e-9)):
            raise ValueError(f"obj {self.obj_id}: candidate 0 must be the identity")
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)

    def __len__(self) -> int:
        return len(self.R)

    @cached_property
    def transforms_sha256(self) -> str:
        rounded = np.concatenate([self.R.reshape(-1, 9), self.t], axis=1)
        rounded = np.round(rounded, 10) + 0.0  # + 0.0: no negative zeros
        return hashlib.sha256(np.ascontiguousarray(rounded, dtype="<f8").tobytes()).hexdigest()

    def header_entry(self, base: Path | None = None) -> dict:
        """What a file header records of this set."""
        entry = {"source": self.source, "count": len(self), "transforms_sha256": self.transforms_sha256}
        if self.path is not None:
            path = Path(self.path)
            try:
                entry["file"] = str(path.resolve().relative_to(Path(base).resolve())) if base is not None else str(path)
            except ValueError:
                entry["file"] = str(path.resolve())
            entry["sha256"] = self.file_sha256
        return entry


def load_candidate_set(path: str | os.PathLike, obj_id: int | None = None) -> CandidateSet:
    """A candidates file (``obj_XXXXXX.json``, :func:`bopdist_eval.geometry.partial_symmetry.read_candidates`)."""
    from bopdist_eval.geometry.partial_symmetry import read_candidates

    path = Path(path)
    candidates = read_candidates(path)
    if obj_id is not None and candidates.obj_id != obj_id:
        raise DataFileError(f"{path}: obj_id is {candidates.obj_id}, expected {obj_id}")
    return CandidateSet(int(candidates.obj_id), candidates.R, candidates.t, "file", path, _sha256_file(path))


def candidates_file(candidates_dir: str | os.PathLike, obj_id: int) -> Path:
    return Path(candidates_dir) / f"obj_{obj_id:06d}.json"


def candidate_set_from_models_info(obj_id: int, model_info: dict,
                                   symmetry: SymmetryParams = SymmetryParams()) -> CandidateSet:
    """The global symmetry set of SPEC §2 as a candidate set (no partial symmetries)."""
    R, t = symmetry_transforms(model_info, symmetry)
    if not (np.allclose(R[0], np.eye(3)) and np.allclose(t[0], 0.0)):
        # SymmetryParams(include_identity_step=False) drops the identity from continuous sets.
        R, t = np.concatenate([np.eye(3)[None], R]), np.concatenate([np.zeros((1, 3)), t])
    return CandidateSet(obj_id, R, t, "models_info")


def load_candidate_sets(dataset: BopDataset, obj_ids: Iterable[int],
                        candidates_dir: str | os.PathLike | None = None) -> dict[int, CandidateSet]:
    """Candidate sets of ``obj_ids``: from ``candidates_dir`` (default ``<dataset>/distrib_candidates``),
    or the models_info global sets when ``candidates_dir == "models_info"``."""
    sets = {}
    if candidates_dir is not None and str(candidates_dir) == "models_info":
        for obj_id in obj_ids:
            if obj_id not in dataset.models_info:
                raise DataFileError(f"{dataset.models_dir / 'models_info.json'}: no entry for obj_id {obj_id}")
            sets[obj_id] = candidate_set_from_models_info(obj_id, dataset.models_info[obj_id])
        return sets
    folder = Path(candidates_dir) if candidates_dir is not None else dataset.path / CANDIDATES_DIR
    for obj_id in obj_ids:
        path = candidates_file(folder, obj_id)
        if not path.exists():
            out = "" if candidates_dir is None else f" --out {folder}"
            raise DataFileError(f"{path}: no candidates file for obj_id {obj_id}; find them first with "
                                f"`bopdist symmetries --dataset {dataset.name} --bop-path {dataset.root}{out}`, "
                                "or use the models_info symmetries (--candidates models_info)")
        sets[obj_id] = load_candidate_set(path, obj_id)
    return sets


def global_candidate_ids(candidates: CandidateSet, model_info: dict, tolerance: float = 1e-3,
                         symmetry: SymmetryParams = SymmetryParams()) -> tuple[np.ndarray, int]:
    """Indices of the models_info (global) symmetries in a candidate set, and how many are missing.

    Transforms are the same when they move the bbox corners (models_info min_*, size_*; else a
    cube of the diameter) by less than ``tolerance`` × diameter. Returns (ids (G,) sorted, missing).
    """
    diameter = float(model_info.get("diameter", 1.0))
    if all(f"min_{a}" in model_info and f"size_{a}" in model_info for a in "xyz"):
        low = np.array([model_info[f"min_{a}"] for a in "xyz"], dtype=np.float64)
        high = low + np.array([model_info[f"size_{a}"] for a in "xyz"], dtype=np.float64)
    else:
        low, high = np.full(3, -diameter / 2), np.full(3, diameter / 2)
    corners = np.array([[(low, high)[(k >> i) & 1][i] for i in range(3)] for k in range(8)])
    global_R, global_t = symmetry_transforms(model_info, symmetry)
    moved_global = np.einsum("gij,cj->gci", global_R, corners) + global_t[:, None, :]
    moved_candidates = np.einsum("sij,cj->sci", candidates.R, corners) + candidates.t[:, None, :]
    ids, missing = [], 0
    for moved in moved_global:  # G is small (<= a few thousand); (C, 8) per global transform
        distance = np.linalg.norm(moved_candidates - moved[None], axis=2).max(axis=1)
        best = int(np.argmin(distance))
        if distance[best] < tolerance * diameter:
            ids.append(best)
        else:
            missing += 1
    return np.unique(np.asarray(ids, dtype=np.int64)), missing


# ----------------------------------------------------------------------------------------------
# The surface: the point set and the on-surface test


class SurfaceIndex:
    """A dense surface sample in a KD-tree: whether points (with normals) lie on the surface.

    points, normals (M, 3); area: surface area (mm²); eps_d: mm; eps_n: degrees. A point q with
    normal m is on the surface when one of the ``neighbours`` index points nearest to q, within
    eps_d + spacing_allowance × spacing, has |(q - p) · n_p| < eps_d and an angle between m and n_p
    below eps_n. The nearest index point settles most queries; only points it fails (near edges,
    thin walls) look at more neighbours.
    """

    def __init__(self, points: np.ndarray, normals: np.ndarray, area: float, eps_d: float, eps_n: float,
                 neighbours: int = 8, spacing_allowance: float = 2.0, oriented_normals: bool = True):
        self.points = np.asarray(points, dtype=np.float64)
        self.normals = np.asarray(normals, dtype=np.float64)
        self.tree = cKDTree(self.points)
        self.spacing = math.sqrt(area / len(self.points))
        self.eps_d = float(eps_d)
        self.cos_eps_n = math.cos(math.radians(eps_n))
        self.neighbours = int(neighbours)
        self.radius = self.eps_d + spacing_allowance * self.spacing
        self.oriented_normals = oriented_normals

    def _passing(self, q: np.ndarray, m: np.ndarray, neighbour: np.ndarray) -> np.ndarray:
        """neighbour (N, K) index point ids (M where none) -> (N, K) bool."""
        valid = neighbour < len(self.points)
        safe = np.where(valid, neighbour, 0)
        plane = np.abs(np.einsum("nki,nki->nk", q[:, None, :] - self.points[safe], self.normals[safe]))
        agreement = np.einsum("ni,nki->nk", m, self.normals[safe])
        if not self.oriented_normals:
            agreement = np.abs(agreement)
        return valid & (plane < self.eps_d) & (agreement > self.cos_eps_n)

    def contains(self, q: np.ndarray, m: np.ndarray) -> np.ndarray:
        """q (N, 3) points, m (N, 3) unit normals -> (N,) bool: on the surface with agreeing normal."""
        _, nearest = self.tree.query(q, k=1, distance_upper_bound=self.radius)
        ok = self._passing(q, m, nearest[:, None])[:, 0]
        retry = np.flatnonzero(~ok & (nearest < len(self.points)))
        if len(retry) and self.neighbours > 1:
            _, more = self.tree.query(q[retry], k=self.neighbours, distance_upper_bound=self.radius)
            ok[retry] = self._passing(q[retry], m[retry], more).any(axis=1)
        return ok


@dataclass(frozen=True, eq=False)
class ObjectSurface:
    """One object prepared for annotation: the point set (points, normals (P, 3)), its index, diameter."""

    obj_id: int
    points: np.ndarray
    normals: np.ndarray
    index: SurfaceIndex
    diameter: float
    area: float


def object_surface(obj_id: int, vertices: np.ndarray, faces: np.ndarray, diameter: float,
                   params: AnnotationParams = AnnotationParams()) -> ObjectSurface:
    """The point set and surface index of one object (deterministic for params.seed and obj_id)."""
    points, normals, area = sample_surface(vertices, faces, params.point_count,
                                           np.random.default_rng([params.seed, obj_id, 0]))
    index_points, index_normals, _ = sample_surface(vertices, faces, params.index_points,
                                                    np.random.default_rng([params.seed, obj_id, 1]))
    index = SurfaceIndex(index_points, index_normals, area, params.eps_d * diameter, params.eps_n,
                         params.neighbours, params.spacing_allowance, params.oriented_normals)
    return ObjectSurface(obj_id, points, normals, index, float(diameter), area)


# ----------------------------------------------------------------------------------------------
# Visibility and the candidate test (pure array functions)


def project_to_pixels(K: np.ndarray, camera_points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel (column, row) of camera points (P, 3): (P,) int64 each; round(u), round(v) (SPEC §1).

    Points at z <= 0 get column = row = -1 (never inside an image).
    """
    z = camera_points[:, 2]
    safe = np.where(z > 0, z, 1.0)
    u = (K[0, 0] * camera_points[:, 0] + K[0, 1] * camera_points[:, 1]) / safe + K[0, 2]
    v = K[1, 1] * camera_points[:, 1] / safe + K[1, 2]
    column = np.where(z > 0, np.rint(u), -1).astype(np.int64)
    row = np.where(z > 0, np.rint(v), -1).astype(np.int64)
    return column, row


def visible_points(points: np.ndarray, normals: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray,
                   depth: np.ndarray, visible_mask: np.ndarray, depth_tolerance: float,
                   front_facing: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Which model points of an instance the image shows (SPEC §5, V_k).

    points, normals (P, 3) model frame; R (3, 3), t (3,) the GT pose; K (3, 3); depth (H, W) the
    instance's rendered depth (mm, 0 = background; only pixels of ``visible_mask`` are read, so
    the depth of all objects rendered together serves too); visible_mask (H, W) bool: the
    instance's visible pixels (mask_visib or the rendered instance map); depth_tolerance: mm.
    Returns (visible (P,) bool, outside (P,) bool: front-facing points projecting outside the image).
    """
    camera = points @ R.T + t
    height, width = depth.shape
    column, row = project_to_pixels(K, camera)
    facing = np.ones(len(points), dtype=bool)
    if front_facing:
        facing = np.einsum("pi,pi->p", normals @ R.T, camera) < 0  # normal against the viewing ray
    inside = (column >= 0) & (column < width) & (row >= 0) & (row < height) & (camera[:, 2] > 0)
    visible = facing & inside
    candidates = np.flatnonzero(visible)
    pixel_depth = depth[row[candidates], column[candidates]]
    visible[candidates] = (visible_mask[row[candidates], column[candidates]] & (pixel_depth > 0)
                           & (camera[candidates, 2] <= pixel_depth + depth_tolerance))
    return visible, facing & ~inside & (camera[:, 2] > 0)


def candidate_ok(index: SurfaceIndex, points: np.ndarray, normals: np.ndarray, R: np.ndarray, t: np.ndarray,
                 block: int = 262_144) -> np.ndarray:
    """ok(v, S) of SPEC §5 for every candidate and point: (C, P) bool.

    index: the object's surface; points, normals (P, 3) model frame; R (C, 3, 3), t (C, 3)
    candidates S (model -> model). q = R_s^T (v - t_s) with normal R_s^T n must lie on the surface.
    block: at most this many (candidate, point) pairs per KD-tree query.
    """
    ok = np.empty((len(R), len(points)), dtype=bool)
    if len(points) == 0:
        return ok
    per_block = max(1, block // len(points))
    for first in range(0, len(R), per_block):
        R_block, t_block = R[first: first + per_block], t[first: first + per_block]
        q = np.einsum("aji,apj->api", R_block, points[None] - t_block[:, None, :])  # (A, P, 3)
        m = np.einsum("aji,pj->api", R_block, normals)
        ok[first: first + per_block] = index.contains(q.reshape(-1, 3), m.reshape(-1, 3)).reshape(len(R_block), -1)
    return ok


def candidate_failures(index: SurfaceIndex, points: np.ndarray, normals: np.ndarray, R: np.ndarray, t: np.ndarray,
                       max_failures: float, first_chunk: int = 256, block: int = 262_144) -> np.ndarray:
    """Failing points per candidate: how many of V_k the test ok(v, S) rejects (SPEC §5).

    points, normals (V, 3) the visible points (model frame, in random order: the chunks are
    random subsets); R (C, 3, 3), t (C, 3) the candidates. Points are tested in chunks of growing
    size (first_chunk, ×4 each); a candidate stops being tested once more than ``max_failures``
    points failed, so for those the count is a lower bound (exact for every kept candidate).
    Returns (C,) int64.
    """
    failures = np.zeros(len(R), dtype=np.int64)
    start, size = 0, first_chunk
    while start < len(points):
        active = np.flatnonzero(failures <= max_failures)
        if len(active) == 0:
            break
        ok = candidate_ok(index, points[start: start + size], normals[start: start + size], R[active], t[active], block)
        failures[active] += (~ok).sum(axis=1)
        start += size
        size *= 4
    return failures


def packed_ok(surface: ObjectSurface, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """ok(v, S) for candidates R (C, 3, 3), t (C, 3) and the whole point set: (C, ceil(P / 8)) uint8 packed bits."""
    return np.packbits(candidate_ok(surface.index, surface.points, surface.normals, R, t), axis=1)


@dataclass(frozen=True, eq=False)
class OkTable:
    """ok(v, S) of one object for every candidate and every point of its point set, bit-packed.

    The test does not depend on the image, so an object with many instances is tested once:
    per instance the failures are a column selection (exactly the counts of
    :func:`candidate_failures`, without its early stop). packed: (C, ceil(P / 8)) uint8
    (``numpy.packbits`` along the points); points: P.
    """

    obj_id: int
    packed: np.ndarray
    points: int

    @classmethod
    def compute(cls, surface: ObjectSurface, candidates: CandidateSet) -> "OkTable":
        return cls(surface.obj_id, packed_ok(surface, candidates.R, candidates.t), len(surface.points))

    def failures(self, point_ids: np.ndarray) -> np.ndarray:
        """(C,) int64: failing points among ``point_ids`` (indices into the point set) per candidate."""
        ok = np.unpackbits(self.packed, axis=1, count=self.points).astype(bool)
        return len(point_ids) - ok[:, point_ids].sum(axis=1).astype(np.int64)


def kept_candidates(failures: np.ndarray, max_failures: float) -> np.ndarray:
    """S_k as sorted candidate ids: those with at most max_failures failures, and always 0 (identity)."""
    keep = failures <= max_failures
    keep[0] = True
    return np.flatnonzero(keep)


# ----------------------------------------------------------------------------------------------
# One image


@dataclass(frozen=True)
class InstanceAnnotation:
    """The result for one GT instance: S_k (sorted ids, 0 first) and |V_k|."""

    gt_id: int
    obj_id: int
    sym_ids: tuple[int, ...]
    visible_points: int

    def to_json(self) -> dict:
        return {"gt_id": self.gt_id, "obj_id": self.obj_id, "sym_ids": list(self.sym_ids),
                "visible_points": self.visible_points}


class ImageAnnotator:
    """Annotates the images of one dataset split; holds the per-object surfaces and one renderer.

    The renderer's GL context is created on the first image: build an annotator inside the
    process that uses it (worker processes of :func:`annotate_dataset` each build their own).
    candidate_sets: obj_id -> CandidateSet of every object that appears; ok_tables: obj_id ->
    OkTable for objects tested once for all their instances (same results, see :class:`OkTable`).
    """

    def __init__(self, dataset: BopDataset, candidate_sets: Mapping[int, CandidateSet],
                 params: AnnotationParams = AnnotationParams(), backend: str = "moderngl",
                 ok_tables: Mapping[int, OkTable] | None = None):
        self.dataset = dataset
        self.candidate_sets = dict(candidate_sets)
        self.params = params
        self.backend = backend
        self.ok_tables: dict[int, OkTable] = dict(ok_tables or {})
        self._surfaces: dict[int, ObjectSurface] = {}
        self._meshes: dict[int, object] = {}
        self._renderer = None

    def mesh(self, obj_id: int):
        if obj_id not in self._meshes:
            self._meshes[obj_id] = self.dataset.mesh(obj_id)
        return self._meshes[obj_id]

    def surface(self, obj_id: int) -> ObjectSurface:
        if obj_id not in self._surfaces:
            info = self.dataset.models_info.get(obj_id)
            if info is None or "diameter" not in info:
                raise DataFileError(f"{self.dataset.models_dir / 'models_info.json'}: no diameter for obj_id {obj_id}")
            mesh = self.mesh(obj_id)
            try:
                self._surfaces[obj_id] = object_surface(obj_id, np.asarray(mesh.vertices), np.asarray(mesh.faces),
                                                        float(info["diameter"]), self.params)
            except ValueError as error:
                raise DataFileError(f"{self.dataset.models_dir / f'obj_{obj_id:06d}.ply'}: {error}") from None
        return self._surfaces[obj_id]

    def renderer(self, width: int, height: int):
        from bopdist_eval.render.renderer import Renderer

        if self._renderer is None or (self._renderer.width, self._renderer.height) != (width, height):
            self.release()
            self._renderer = Renderer(width, height, backend=self.backend)
        return self._renderer

    def release(self) -> None:
        if self._renderer is not None:
            self._renderer.release()
            self._renderer = None

    def annotate(self, scene_id: int, im_id: int, occlusion_source: str) -> list[InstanceAnnotation]:
        """S_k of every GT instance of one image; occlusion_source: "mask_visib" or "render"."""
        from bopdist_eval.render.gt_info import image_size

        dataset, params = self.dataset, self.params
        gts = dataset.scene_gt(scene_id).get(im_id)
        if gts is None:
            raise DataFileError(f"{dataset.scene_path(scene_id) / 'scene_gt.json'}: no image {im_id}")
        if not gts:
            return []
        for gt in gts:
            if gt.obj_id not in self.candidate_sets:
                raise DataFileError(f"scene {scene_id}, image {im_id}, gt_id {gt.gt_id}: no candidate set "
                                    f"for obj_id {gt.obj_id}")
        K = dataset.camera_K(scene_id, im_id)
        width, height = image_size(dataset, scene_id, im_id)
        renderer = self.renderer(width, height)
        for gt in gts:
            if gt.obj_id not in renderer.model_ids:
                renderer.add_mesh(gt.obj_id, self.mesh(gt.obj_id))
        instances = [(gt.obj_id, gt.R, gt.t) for gt in gts]
        if occlusion_source == "render":
            rendered = renderer.render(K, instances, params.near, params.far, outputs=("depth", "instance"))
            depths = [rendered.depth] * len(gts)
            masks = [rendered.instance == index for index in range(len(gts))]
        elif occlusion_source == "mask_visib":
            depths = list(renderer.render_full_depths(K, instances, params.near, params.far))
            masks = [self._mask(scene_id, im_id, gt.gt_id, (height, width)) for gt in gts]
        else:
            raise ValueError(f"occlusion source must be 'mask_visib' or 'render', got {occlusion_source!r}")

        results = []
        for index, gt in enumerate(gts):
            surface = self.surface(gt.obj_id)
            candidates = self.candidate_sets[gt.obj_id]
            visible, outside = visible_points(surface.points, surface.normals, gt.R, gt.t, K, depths[index],
                                              masks[index], params.depth_tolerance * surface.diameter,
                                              params.front_facing and params.oriented_normals)
            if not params.image_bounds and outside.any():
                visible |= self._outside_visible(renderer, K, instances[index], surface, outside)
            ids = np.flatnonzero(visible)
            max_failures = params.max_failures(len(ids))
            if gt.obj_id in self.ok_tables:
                failures = self.ok_tables[gt.obj_id].failures(ids)
            else:
                failures = candidate_failures(surface.index, surface.points[ids], surface.normals[ids],
                                              candidates.R, candidates.t, max_failures)
            sym_ids = kept_candidates(failures, max_failures)
            results.append(InstanceAnnotation(gt.gt_id, gt.obj_id, tuple(int(i) for i in sym_ids), int(len(ids))))
        return results

    def _mask(self, scene_id: int, im_id: int, gt_id: int, shape: tuple[int, int]) -> np.ndarray:
        path = self.dataset.mask_path(scene_id, im_id, gt_id, visible=True)
        mask = self.dataset.load_image(path)
        if mask.ndim == 3:
            mask = mask[..., 0]
        if mask.shape != shape:
            raise DataFileError(f"{path}: mask is {mask.shape[1]}x{mask.shape[0]}, the image {shape[1]}x{shape[0]}")
        return mask > 0

    def _outside_visible(self, renderer, K, instance, surface: ObjectSurface, outside: np.ndarray) -> np.ndarray:
        """image_bounds=False: self-occlusion of the points outside the image, on a render beyond it.

        Only points within one image size of the image (a canvas three times as large, as BOP
        measures truncated silhouettes) are considered; points further out stay hidden.
        """
        _, R, t = instance
        width, height = renderer.width, renderer.height
        camera = surface.points @ R.T + t
        column, row = project_to_pixels(K, camera)
        near = outside & (column >= -width) & (column < 2 * width) & (row >= -height) & (row < 2 * height)
        result = np.zeros(len(outside), dtype=bool)
        if not near.any():
            return result
        column, row, z = column[near], row[near], camera[near, 2]
        window = PixelWindow(int(column.min()), int(row.min()), int(column.max() - column.min()) + 1,
                              int(row.max() - row.min()) + 1)
        depth = renderer.render_full_depths(K, [instance], self.params.near, self.params.far, window=window)[0]
        pixel_depth = depth[row - window.y0, column - window.x0]
        result[near] = (pixel_depth > 0) & (z <= pixel_depth + self.params.depth_tolerance * surface.diameter)
        return result


# ----------------------------------------------------------------------------------------------
# Files: writing


def _numbers_text(values: Iterable[float], decimals: int) -> list[float]:
    return [round(float(v), decimals) + 0.0 for v in values]


def _distrib_text(header: dict, images: Mapping[int, list[dict]]) -> str:
    """The file text: the header indented, one line per instance (reviewable, diff-friendly)."""
    blocks = []
    for im_id in sorted(images):
        entries = images[im_id]
        if entries:
            body = ",\n".join("      " + json.dumps(entry) for entry in entries)
            blocks.append(f'    "{im_id}": [\n{body}\n    ]')
        else:
            blocks.append(f'    "{im_id}": []')
    header_text = json.dumps(header, indent=2).replace("\n", "\n  ")
    images_text = "{\n" + ",\n".join(blocks) + "\n  }" if blocks else "{}"
    return "{\n" + f'  "header": {header_text},\n' + f'  "images": {images_text}\n' + "}\n"


def poses_entry(instance: GTInstance, annotation: InstanceAnnotation, candidates: CandidateSet) -> dict:
    """The explicit-pose entry of one instance: G_k = {T_gt ∘ S} as model-to-camera poses."""
    ids = np.asarray(annotation.sym_ids, dtype=np.int64)
    R, t = symmetric_copies(instance.R[None], instance.t[None], candidates.R[ids], candidates.t[ids])
    return {"gt_id": annotation.gt_id, "obj_id": annotation.obj_id, "sym_ids": list(annotation.sym_ids),
            "visible_points": annotation.visible_points,
            "poses": [{"R": _numbers_text(r.ravel(), 9), "t": _numbers_text(tt, 6)} for r, tt in zip(R[0], t[0])]}


def write_scene_distrib(path: str | os.PathLike, header: dict, images: Mapping[int, list[dict]]) -> Path:
    """Write one scene file (either variant; the entries decide) atomically."""
    return atomic_write_text(path, _distrib_text(header, images))


# ----------------------------------------------------------------------------------------------
# Files: reading


@dataclass(frozen=True, eq=False)
class InstanceDistribution:
    """One instance of a distribution file: sym_ids (indexed) or poses R (m, 3, 3), t (m, 3) (explicit)."""

    im_id: int
    gt_id: int
    obj_id: int
    sym_ids: np.ndarray | None = None
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    visible_points: int | None = None


def _int_field(entry: dict, key: str, where: str, minimum: int | None = None) -> int:
    value = entry.get(key)
    if not isinstance(value, int) or isinstance(value, bool):
        raise DataFileError(f"{where}: {key} must be an integer, got {value!r}")
    if minimum is not None and value < minimum:
        raise DataFileError(f"{where}: {key} must be >= {minimum}, got {value}")
    return value


def _parse_instance(entry, im_id: int, variant: str, where: str) -> InstanceDistribution:
    if not isinstance(entry, dict):
        raise DataFileError(f"{where}: expected an object with gt_id, obj_id and "
                            f"{'sym_ids' if variant == 'indexed' else 'poses'}")
    gt_id = _int_field(entry, "gt_id", where, 0)
    where = f"{where} (gt_id {gt_id})"
    obj_id = _int_field(entry, "obj_id", where)
    visible = entry.get("visible_points")
    if variant == "indexed":
        ids = entry.get("sym_ids")
        if not isinstance(ids, list) or not ids:
            raise DataFileError(f"{where}: sym_ids must be a non-empty list of candidate indices")
        if not all(isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in ids):
            raise DataFileError(f"{where}: sym_ids must hold non-negative integers")
        if len(set(ids)) != len(ids):
            raise DataFileError(f"{where}: sym_ids has repeated indices")
        return InstanceDistribution(im_id, gt_id, obj_id, sym_ids=np.asarray(ids, dtype=np.int64),
                                    visible_points=visible)
    R, t = rigid_transforms(entry.get("poses"), where, "pose")
    return InstanceDistribution(im_id, gt_id, obj_id, R=R, t=t, visible_points=visible)


@dataclass(frozen=True, eq=False)
class GTDistribution:
    """A distribution file read back (:func:`read_gt_distrib`).

    variant: "indexed" or "poses"; header: as written (None for a bare map); instances:
    (im_id, gt_id) -> InstanceDistribution; candidates: obj_id -> CandidateSet (indexed files,
    when given to the reader or resolved later by :class:`DistribGT`).
    """

    path: Path
    variant: str
    header: dict | None
    instances: dict[tuple[int, int], InstanceDistribution]
    candidates: dict[int, CandidateSet] = field(default_factory=dict)

    def entry(self, im_id: int, gt_id: int) -> InstanceDistribution:
        try:
            return self.instances[(im_id, gt_id)]
        except KeyError:
            raise DataFileError(f"{self.path}: no distribution for image {im_id}, gt_id {gt_id}") from None

    def transforms(self, im_id: int, gt_id: int) -> tuple[np.ndarray, np.ndarray]:
        """S_k of an indexed file as transforms: R_s (m, 3, 3), t_s (m, 3) model -> model."""
        entry = self.entry(im_id, gt_id)
        if entry.sym_ids is None:
            raise DataFileError(f"{self.path}: explicit-pose file: image {im_id}, gt_id {gt_id} has poses, "
                                "not candidate indices")
        candidates = self.candidates.get(entry.obj_id)
        if candidates is None:
            raise DataFileError(f"{self.path}: no candidate set given for obj_id {entry.obj_id} "
                                f"(image {im_id}, gt_id {gt_id})")
        return candidates.R[entry.sym_ids], candidates.t[entry.sym_ids]

    def poses(self, instance: GTInstance) -> PoseSet:
        """G_k of a GT instance: (R R_s, R t_s + t) for indexed files, the stored poses for explicit ones."""
        entry = self.entry(instance.im_id, instance.gt_id)
        where = f"{self.path}: image {instance.im_id}, gt_id {instance.gt_id}"
        if entry.obj_id != instance.obj_id:
            raise DataFileError(f"{where}: obj_id {entry.obj_id} in the file, {instance.obj_id} in scene_gt")
        if entry.sym_ids is None:
            # poses[0] is T_gt itself: a file written for another scene_gt is refused, not mis-scored.
            if not (np.allclose(entry.R[0], instance.R, atol=1e-5) and np.allclose(entry.t[0], instance.t, atol=1e-3)):
                raise DataFileError(f"{where}: the first pose is not the GT pose of scene_gt.json "
                                    "(the file belongs to other GT annotations)")
            return PoseSet(entry.R, entry.t)
        R_s, t_s = self.transforms(instance.im_id, instance.gt_id)
        R, t = symmetric_copies(instance.R[None], instance.t[None], R_s, t_s)
        return PoseSet(R[0], t[0])


def _check_candidates(path: Path, header: dict | None, obj_id: int, candidates: CandidateSet) -> None:
    """The header's record of obj_id's candidates must match the given set (same transforms)."""
    if header is None:
        return
    recorded = (header.get("candidates") or {}).get(str(obj_id))
    if recorded is None:
        return
    expected = recorded.get("transforms_sha256")
    if expected is not None and expected != candidates.transforms_sha256:
        source = candidates.path or candidates.source
        raise DataFileError(f"{path}: the candidates of obj_id {obj_id} ({source}) are not the ones this file was "
                            f"annotated with (transforms hash {candidates.transforms_sha256[:12]}, file records "
                            f"{str(expected)[:12]}); annotate again")


def _as_candidate_sets(candidates, obj_ids: Iterable[int]) -> dict[int, CandidateSet]:
    if candidates is None:
        return {}
    if isinstance(candidates, Mapping):
        return dict(candidates)
    folder = Path(candidates)
    return {obj_id: load_candidate_set(candidates_file(folder, obj_id), obj_id) for obj_id in obj_ids
            if candidates_file(folder, obj_id).exists()}


def read_gt_distrib(path: str | os.PathLike, candidates: Mapping[int, CandidateSet] | str | os.PathLike | None = None,
                    check_candidates: bool = True) -> GTDistribution:
    """Read a scene distribution file, either variant; a malformed file raises DataFileError (file + problem).

    candidates: for indexed files, obj_id -> CandidateSet or a candidates folder
    (``obj_XXXXXX.json``); sym_ids are checked against the set sizes, and (check_candidates) the
    sets against the header's transforms hashes. Explicit-pose files need none.
    """
    path = Path(path)
    content = read_json(path)
    if not isinstance(content, dict):
        raise DataFileError(f"{path}: expected a JSON object {{\"header\": ..., \"images\": ...}}")
    if "header" in content or "images" in content:
        header, images = content.get("header"), content.get("images")
        if not isinstance(header, dict):
            raise DataFileError(f"{path}: header must be an object")
        if not isinstance(images, dict):
            raise DataFileError(f"{path}: images must be an object {{im_id: [...]}}")
        fmt = header.get("format")
        variants = {FORMAT_INDEXED: "indexed", FORMAT_POSES: "poses"}
        if fmt not in variants:
            raise DataFileError(f"{path}: header format {fmt!r} is not supported (this code reads "
                                f"{FORMAT_INDEXED} and {FORMAT_POSES})")
        variant = variants[fmt]
    else:  # a bare {im_id: [...]} map, e.g. converted from another tool; the entries tell the variant
        header, images = None, content
        first = next((e for entries in images.values() if isinstance(entries, list) for e in entries), None)
        variant = "poses" if isinstance(first, dict) and "poses" in first else "indexed"
    instances = {}
    for im_key, entries in images.items():
        try:
            im_id = int(im_key)
        except (TypeError, ValueError):
            raise DataFileError(f"{path}: image key {im_key!r} is not an image id") from None
        if not isinstance(entries, list):
            raise DataFileError(f"{path}: image {im_id}: expected a list of instances")
        for position, entry in enumerate(entries):
            instance = _parse_instance(entry, im_id, variant, f"{path}: image {im_id}, entry {position}")
            if (im_id, instance.gt_id) in instances:
                raise DataFileError(f"{path}: image {im_id}: gt_id {instance.gt_id} appears twice")
            instances[(im_id, instance.gt_id)] = instance
    sets = {}
    if variant == "indexed":
        obj_ids = sorted({i.obj_id for i in instances.values()})
        sets = _as_candidate_sets(candidates, obj_ids)
        for instance in instances.values():
            candidate_set = sets.get(instance.obj_id)
            if candidate_set is None:
                continue
            largest = int(instance.sym_ids.max())
            if largest >= len(candidate_set):
                raise DataFileError(f"{path}: image {instance.im_id}, gt_id {instance.gt_id}: sym_id {largest} out "
                                    f"of range (obj_id {instance.obj_id} has {len(candidate_set)} candidates)")
        if check_candidates:
            for obj_id, candidate_set in sets.items():
                _check_candidates(path, header, obj_id, candidate_set)
    return GTDistribution(path, variant, header, instances, sets)


# ----------------------------------------------------------------------------------------------
# The GT source


def resolve_candidate_set(dataset: BopDataset, distribution: GTDistribution, obj_id: int,
                          candidates_dir: str | os.PathLike | None = None) -> CandidateSet:
    """The candidate set an indexed file's sym_ids of ``obj_id`` refer to.

    From ``candidates_dir`` when given; else where the file header says (a file relative to the
    dataset folder, or the models_info symmetries); else ``<dataset>/distrib_candidates``.
    """
    if candidates_dir is not None:
        return load_candidate_set(candidates_file(candidates_dir, obj_id), obj_id)
    recorded = ((distribution.header or {}).get("candidates") or {}).get(str(obj_id))
    if recorded is None:
        return load_candidate_set(candidates_file(dataset.path / CANDIDATES_DIR, obj_id), obj_id)
    if recorded.get("source") == "models_info":
        if obj_id not in dataset.models_info:
            raise DataFileError(f"{dataset.models_dir / 'models_info.json'}: no entry for obj_id {obj_id}")
        return candidate_set_from_models_info(obj_id, dataset.models_info[obj_id])
    if "file" in recorded:
        file = Path(recorded["file"])
        return load_candidate_set(file if file.is_absolute() else dataset.path / file, obj_id)
    raise DataFileError(f"{distribution.path}: obj_id {obj_id} was annotated with in-memory candidates; "
                        "pass them to DistribGT(candidates=...)")


class DistribGT:
    """BOP-Distrib GT (SPEC §4, §5): G_k = {T_gt ∘ S : S ∈ S_k} from the scene distribution files.

    dataset: the BopDataset whose GT the files annotate; root: folder of the scene folders
    (default: the split folder); candidates: obj_id -> CandidateSet, a candidates folder, or None
    (each file header says where its candidates came from: a file relative to the dataset folder,
    or the models_info symmetries); variant: "indexed" (scene_gt_distrib.json), "poses"
    (scene_gt_distrib_poses.json) or "auto" (indexed when present, else poses).
    check_candidates: refuse candidate sets whose transforms differ from the annotated ones.
    """

    name = "bop-distrib"

    def __init__(self, dataset: BopDataset, root: str | os.PathLike | None = None,
                 candidates: Mapping[int, CandidateSet] | str | os.PathLike | None = None,
                 variant: str = "auto", check_candidates: bool = True):
        if variant not in ("auto", "indexed", "poses"):
            raise ValueError(f"variant must be 'auto', 'indexed' or 'poses', got {variant!r}")
        self.dataset = dataset
        self.root = Path(root) if root is not None else dataset.split_path
        self.candidates = candidates
        self.variant = variant
        self.check_candidates = check_candidates
        self._files: dict[int, GTDistribution] = {}
        self._sets: dict[int, CandidateSet] = dict(candidates) if isinstance(candidates, Mapping) else {}

    def scene_file(self, scene_id: int) -> Path:
        folder = self.root / f"{scene_id:06d}"
        indexed, poses = folder / FILE_INDEXED, folder / FILE_POSES
        if self.variant == "indexed" or (self.variant == "auto" and (indexed.exists() or not poses.exists())):
            if not indexed.exists():
                raise DataFileError(f"{indexed}: file not found (write it with `bopdist annotate`)")
            return indexed
        if not poses.exists():
            raise DataFileError(f"{poses}: file not found (write it with `bopdist annotate --poses`)")
        return poses

    def file(self, scene_id: int) -> GTDistribution:
        if scene_id not in self._files:
            distribution = read_gt_distrib(self.scene_file(scene_id), check_candidates=False)
            if distribution.variant == "indexed":
                obj_ids = sorted({i.obj_id for i in distribution.instances.values()})
                sets = {obj_id: self._candidate_set(distribution, obj_id) for obj_id in obj_ids}
                distribution = read_gt_distrib(distribution.path, sets, self.check_candidates)
            self._files[scene_id] = distribution
        return self._files[scene_id]

    def _candidate_set(self, distribution: GTDistribution, obj_id: int) -> CandidateSet:
        if obj_id not in self._sets:
            folder = None if self.candidates is None or isinstance(self.candidates, Mapping) else self.candidates
            self._sets[obj_id] = resolve_candidate_set(self.dataset, distribution, obj_id, folder)
        return self._sets[obj_id]

    def poses(self, instance: GTInstance) -> PoseSet:
        return self.file(instance.scene_id).poses(instance)


# ----------------------------------------------------------------------------------------------
# Datasets


@dataclass
class AnnotationSummary:
    """What :func:`annotate_dataset` did; stats as :func:`annotation_statistics` returns them."""

    out_root: Path
    scenes_written: list[int] = field(default_factory=list)
    scenes_skipped: list[int] = field(default_factory=list)
    images: int = 0
    instances: int = 0
    seconds: float = 0.0
    stats: dict = field(default_factory=dict)
    stats_path: Path | None = None


_WORKER: dict = {}


def _init_worker(state: dict) -> None:
    if "parent_pid" in state:  # a killed run leaves no worker behind to race its rerun
        die_with_parent(state["parent_pid"])
    _WORKER.clear()
    _WORKER.update(state)


def _worker_annotator() -> ImageAnnotator:
    """This process's annotator (built on first use, after the spawn); loads ok tables once written."""
    if "annotator" not in _WORKER:
        import warnings

        root, name, split, model_type = _WORKER["dataset"]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the models_cad fallback was reported by the parent
            dataset = BopDataset(root, name, split, model_type=model_type)
        _WORKER["annotator"] = ImageAnnotator(dataset, _WORKER["candidates"], _WORKER["params"], _WORKER["backend"])
    return _WORKER["annotator"]


def _table_block(annotator: ImageAnnotator, task: tuple[int, int, int]) -> tuple[int, int, np.ndarray]:
    """One block of an ok table: (obj_id, first candidate, packed rows of candidates first..last-1)."""
    obj_id, first, last = task
    candidates = annotator.candidate_sets[obj_id]
    return obj_id, first, packed_ok(annotator.surface(obj_id), candidates.R[first:last], candidates.t[first:last])


def _table_task(task: tuple[int, int, int]) -> tuple[int, int, np.ndarray]:
    return _table_block(_worker_annotator(), task)


def _annotate_task(task: tuple[int, int, str]) -> tuple[int, int, list[InstanceAnnotation]]:
    scene_id, im_id, source = task
    annotator = _worker_annotator()
    if not _WORKER.get("tables_loaded"):  # written by the parent before the first image task
        for path in sorted(Path(_WORKER["table_dir"]).glob("obj_*.npz")):
            with np.load(path) as content:
                table = OkTable(int(content["obj_id"]), content["packed"], int(content["points"]))
            annotator.ok_tables[table.obj_id] = table
        _WORKER["tables_loaded"] = True
    return scene_id, im_id, annotator.annotate(scene_id, im_id, source)


def _table_blocks(obj_ids: Iterable[int], candidate_sets: Mapping[int, CandidateSet], points: int,
                  pairs_per_task: int = 2_000_000) -> list[tuple[int, int, int]]:
    """Ok-table work split in tasks of about ``pairs_per_task`` (candidate, point) pairs."""
    tasks = []
    for obj_id in obj_ids:
        count = len(candidate_sets[obj_id])
        step = max(1, pairs_per_task // max(points, 1))
        tasks += [(obj_id, first, min(first + step, count)) for first in range(0, count, step)]
    return tasks


def _relative(path: Path, base: Path) -> str:
    try:
        return str(path.resolve().relative_to(base.resolve()))
    except ValueError:
        return str(path.resolve())


def scene_header(dataset: BopDataset, scene_id: int, obj_ids: Iterable[int], candidate_sets: Mapping[int, CandidateSet],
                 params: AnnotationParams, occlusion_source: str, variant: str = "indexed",
                 model_hashes: Mapping[int, str] | None = None) -> dict:
    """The header of a scene file: parameters, point set, occlusion source, code version, inputs' hashes."""
    from bopdist_eval._version import __version__

    obj_ids = sorted(obj_ids)
    models = {}
    for obj_id in obj_ids:
        file = dataset.models_dir / f"obj_{obj_id:06d}.ply"
        digest = (model_hashes or {}).get(obj_id) or _sha256_file(file)
        models[str(obj_id)] = {"file": _relative(file, dataset.path), "sha256": digest}
    return {
        "format": FORMAT_INDEXED if variant == "indexed" else FORMAT_POSES,
        "variant": variant,
        "dataset": dataset.name,
        "split": dataset.split,
        "scene_id": scene_id,
        "code_version": __version__,
        "params": params.to_json(),
        "point_set": {**params.point_set(), "models": dataset.models_dir.name},
        "occlusion_source": occlusion_source,
        "candidates": {str(obj_id): candidate_sets[obj_id].header_entry(dataset.path) for obj_id in obj_ids},
        "models": models,
    }


def resolve_occlusion_source(dataset: BopDataset, scene_id: int, occlusion: str) -> str:
    """"auto" -> "mask_visib" when the scene has a mask_visib folder, else "render"."""
    folder = dataset.scene_path(scene_id) / "mask_visib"
    if occlusion == "auto":
        return "mask_visib" if folder.is_dir() else "render"
    if occlusion == "mask_visib" and not folder.is_dir():
        raise DataFileError(f"{folder}: no mask_visib folder (use occlusion 'render' or 'auto')")
    return occlusion


def _scene_complete(path: Path, header: dict, scene_gt: Mapping[int, list[GTInstance]]) -> bool:
    """Whether ``path`` holds the scene annotated with ``header`` (parameters, inputs) for every image.
    A file that cannot be read (not JSON, no header or images) is annotated again with a
    DataFileWarning naming it; one with another header (other parameters or inputs), silently."""
    if not path.exists():
        return False
    try:
        content = read_json(path)
    except DataFileError as error:
        warnings.warn(f"{error}: not a usable scene file, the scene is annotated again", DataFileWarning)
        return False
    if not isinstance(content, dict) or not isinstance(content.get("header"), dict) \
            or not isinstance(content.get("images"), dict):
        warnings.warn(f"{path}: not a scene file (an object with header and images), the scene is annotated again",
                      DataFileWarning)
        return False
    if content["header"] != json.loads(json.dumps(header)):
        return False
    images = content["images"]
    for im_id, gts in scene_gt.items():
        entries = images.get(str(im_id))
        gt_ids = [e.get("gt_id") for e in entries if isinstance(e, dict)] if isinstance(entries, list) else [None]
        if not all(type(gt_id) is int for gt_id in gt_ids) or sorted(gt_ids) != [gt.gt_id for gt in gts]:
            return False
    return True


def annotate_dataset(dataset: BopDataset, split: str | None = None, candidates_dir: str | os.PathLike | None = None,
                     params: AnnotationParams = AnnotationParams(), workers: int = 1,
                     scenes: Iterable[int] | None = None, resume: bool = True, progress: bool = True,
                     out_root: str | os.PathLike | None = None, explicit_poses: bool = False,
                     candidate_sets: Mapping[int, CandidateSet] | None = None, backend: str = "moderngl",
                     table_min_instances: int | None = 4, write_stats: bool = True) -> AnnotationSummary:
    """Annotate the GT distributions of a split's scenes (all by default) and write the scene files.

    dataset: a BopDataset (split: another split of the same dataset, default its own);
    candidates_dir: folder of the candidates files (default ``<dataset>/distrib_candidates``) or
    "models_info" (the global symmetries only); candidate_sets: obj_id -> CandidateSet instead;
    workers: processes (spawned: each creates its own GL context; 1 runs here); resume: skip
    scenes whose file exists with the same header and every image; out_root: folder of the scene
    folders (default the split folder); explicit_poses: also write scene_gt_distrib_poses.json.
    table_min_instances: objects with at least this many instances to annotate are tested once
    for all candidates and points (:class:`OkTable`), the others per instance; None: never.
    Results do not depend on it, on workers or on resuming. Statistics over every annotated
    scene (also skipped ones) go to ``<out_root>/gt_distrib_stats.json``.
    """
    from tqdm import tqdm

    start = time.perf_counter()
    if split is not None and split != dataset.split:
        dataset = BopDataset(dataset.root, dataset.name, split, model_type=dataset.model_type)
    out_root = Path(out_root) if out_root is not None else dataset.split_path
    scene_ids = sorted(scenes) if scenes is not None else dataset.scene_ids
    for scene_id in scene_ids:
        if not dataset.scene_path(scene_id).is_dir():
            raise DataFileError(f"{dataset.scene_path(scene_id)}: scene folder not found")
    scene_objects = {s: sorted({gt.obj_id for gts in dataset.scene_gt(s).values() for gt in gts}) for s in scene_ids}
    all_objects = sorted({o for objects in scene_objects.values() for o in objects})
    if candidate_sets is None:
        candidate_sets = load_candidate_sets(dataset, all_objects, candidates_dir)
    else:
        missing = [o for o in all_objects if o not in candidate_sets]
        if missing:
            raise DataFileError(f"no candidate set given for obj_id {', '.join(map(str, missing))}")
        candidate_sets = {o: candidate_sets[o] for o in all_objects}
    model_hashes = {o: _sha256_file(dataset.models_dir / f"obj_{o:06d}.ply") for o in all_objects}

    summary = AnnotationSummary(out_root)
    variants = ("indexed", "poses") if explicit_poses else ("indexed",)
    plan = {}  # scene_id -> (occlusion source, headers, paths)
    for scene_id in scene_ids:
        source = resolve_occlusion_source(dataset, scene_id, params.occlusion)
        headers = {v: scene_header(dataset, scene_id, scene_objects[scene_id], candidate_sets, params, source, v,
                                   model_hashes) for v in variants}
        folder = out_root / f"{scene_id:06d}"
        paths = {"indexed": folder / FILE_INDEXED, "poses": folder / FILE_POSES}
        for path in paths.values():  # what a killed run left mid-write
            remove_stale_temporaries(path)
        if resume and all(_scene_complete(paths[v], headers[v], dataset.scene_gt(scene_id)) for v in variants):
            summary.scenes_skipped.append(scene_id)
        else:
            plan[scene_id] = (source, headers, paths)

    tasks = [(s, im_id, plan[s][0]) for s in plan for im_id in sorted(dataset.scene_gt(s))]
    counts = Counter(gt.obj_id for s in plan for gts in dataset.scene_gt(s).values() for gt in gts)
    table_objects = sorted(o for o, n in counts.items() if table_min_instances is not None
                           and n >= table_min_instances and len(candidate_sets[o]) > 1)
    table_tasks = _table_blocks(table_objects, candidate_sets, params.point_count)
    workers = max(1, min(int(workers or 1), max(len(tasks), len(table_tasks), 1)))
    annotator, pool = None, None
    table_dir = tempfile.TemporaryDirectory(prefix="bopdist-oktables-")
    pending = {s: len(dataset.scene_gt(s)) for s in plan}
    collected: dict[int, dict[int, list[InstanceAnnotation]]] = {s: {} for s in plan}
    try:
        if workers == 1:
            annotator = ImageAnnotator(dataset, candidate_sets, params, backend)
            table_results = (_table_block(annotator, task) for task in table_tasks)
        else:
            # spawn, not fork: a GL context of the caller (if any) is never inherited.
            state = {"dataset": (str(dataset.root), dataset.name, dataset.split, dataset.model_type),
                     "candidates": candidate_sets, "params": params, "backend": backend, "table_dir": table_dir.name,
                     "parent_pid": os.getpid()}
            pool = multiprocessing.get_context("spawn").Pool(workers, initializer=_init_worker, initargs=(state,))
            table_results = pool.imap_unordered(_table_task, table_tasks)
        blocks: dict[int, dict[int, np.ndarray]] = {o: {} for o in table_objects}
        with tqdm(total=len(table_tasks), desc="ok tables", unit="block",
                  disable=not progress or not table_tasks) as bar:
            for obj_id, first, packed in table_results:
                blocks[obj_id][first] = packed
                bar.update(1)
        tables = {o: OkTable(o, np.concatenate([blocks[o][k] for k in sorted(blocks[o])]), params.point_count)
                  for o in table_objects}
        if workers == 1:
            annotator.ok_tables = tables
            results = ((s, im, annotator.annotate(s, im, source)) for s, im, source in tasks)
        else:
            # Workers read the tables once, from files (not pickled with every image task).
            for obj_id, table in tables.items():
                np.savez(Path(table_dir.name) / f"obj_{obj_id:06d}.npz", obj_id=obj_id, packed=table.packed,
                         points=table.points)
            results = pool.imap(_annotate_task, tasks, chunksize=1)
        with tqdm(total=len(tasks), desc="annotate", unit="image", disable=not progress) as bar:
            for scene_id in [s for s, count in pending.items() if count == 0]:
                _write_scene(dataset, scene_id, {}, *plan[scene_id][1:], candidate_sets)
                summary.scenes_written.append(scene_id)
            for scene_id, im_id, annotations in results:
                collected[scene_id][im_id] = annotations
                summary.images += 1
                summary.instances += len(annotations)
                bar.update(1)
                pending[scene_id] -= 1
                if pending[scene_id] == 0:
                    _write_scene(dataset, scene_id, collected.pop(scene_id), *plan[scene_id][1:], candidate_sets)
                    summary.scenes_written.append(scene_id)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
        if annotator is not None:
            annotator.release()
        table_dir.cleanup()
    if write_stats:
        remove_stale_temporaries(out_root / STATS_FILE)
        summary.stats = annotation_statistics(dataset, out_root, candidate_sets, scene_ids)
        summary.stats_path = atomic_write_json(out_root / STATS_FILE, summary.stats)
    summary.seconds = time.perf_counter() - start
    return summary


def _write_scene(dataset: BopDataset, scene_id: int, annotations: Mapping[int, list[InstanceAnnotation]],
                 headers: dict, paths: dict, candidate_sets: Mapping[int, CandidateSet]) -> None:
    scene_gt = dataset.scene_gt(scene_id)
    images = {im_id: [a.to_json() for a in annotations.get(im_id, [])] for im_id in scene_gt}
    if "poses" in headers:
        poses = {im_id: [poses_entry(scene_gt[im_id][a.gt_id], a, candidate_sets[a.obj_id])
                         for a in annotations.get(im_id, [])] for im_id in scene_gt}
        write_scene_distrib(paths["poses"], headers["poses"], poses)
    write_scene_distrib(paths["indexed"], headers["indexed"], images)


# ----------------------------------------------------------------------------------------------
# Statistics


def annotation_statistics(dataset: BopDataset, root: str | os.PathLike | None = None,
                          candidate_sets: Mapping[int, CandidateSet] | None = None,
                          scenes: Iterable[int] | None = None) -> dict:
    """Per-object statistics of the indexed files of ``scenes`` (default: every scene that has one).

    For each object: instances; candidates (|C_o|); global (models_info symmetries found in C_o,
    and how many are missing there); histogram of |S_k| ({size: instances}); share of instances
    with ``more_than_global`` (S_k holds a candidate outside the global set: a partial symmetry
    kept), ``fewer_than_global`` (a global symmetry rejected: the view breaks it), ``equal_global``;
    ``no_visible_points`` instances and the mean |V_k|. "total" pools every object.
    """
    root = Path(root) if root is not None else dataset.split_path
    scene_ids = sorted(scenes) if scenes is not None else [
        s for s in dataset.scene_ids if (root / f"{s:06d}" / FILE_INDEXED).exists()]
    per_object: dict[int, dict] = {}
    global_ids: dict[int, tuple[set[int], int, int]] = {}  # obj_id -> (global ids in C_o, missing, |C_o|)
    for scene_id in scene_ids:
        path = root / f"{scene_id:06d}" / FILE_INDEXED
        if not path.exists():
            continue
        distribution = read_gt_distrib(path, check_candidates=False)
        for instance in distribution.instances.values():
            obj_id = instance.obj_id
            if obj_id not in global_ids:
                candidates = (candidate_sets or {}).get(obj_id)
                if candidates is None:
                    candidates = resolve_candidate_set(dataset, distribution, obj_id)
                ids, missing = global_candidate_ids(candidates, dataset.models_info.get(obj_id, {}))
                global_ids[obj_id] = (set(int(i) for i in ids), missing, len(candidates))
            record = per_object.setdefault(obj_id, {"sizes": Counter(), "more": 0, "fewer": 0, "equal": 0,
                                                    "instances": 0, "no_visible": 0, "visible_sum": 0})
            kept = set(int(i) for i in instance.sym_ids)
            global_set = global_ids[obj_id][0]
            record["instances"] += 1
            record["sizes"][len(kept)] += 1
            record["more"] += bool(kept - global_set)
            record["fewer"] += bool(global_set - kept)
            record["equal"] += kept == global_set
            visible = instance.visible_points or 0
            record["no_visible"] += visible == 0
            record["visible_sum"] += visible

    def summarise(record: dict) -> dict:
        count = max(record["instances"], 1)
        return {"instances": record["instances"],
                "size_histogram": {str(size): n for size, n in sorted(record["sizes"].items())},
                "more_than_global": record["more"] / count, "fewer_than_global": record["fewer"] / count,
                "equal_global": record["equal"] / count, "no_visible_points": record["no_visible"],
                "mean_visible_points": record["visible_sum"] / count}

    objects = {}
    for obj_id in sorted(per_object):
        ids, missing, count = global_ids[obj_id]
        objects[str(obj_id)] = {"candidates": count, "global": len(ids), "global_missing": missing,
                                **summarise(per_object[obj_id])}
    total = {"sizes": Counter(), "more": 0, "fewer": 0, "equal": 0, "instances": 0, "no_visible": 0, "visible_sum": 0}
    for record in per_object.values():
        for key in total:
            total[key] = total[key] + record[key]
    return {"scenes": scene_ids, "objects": objects, "total": summarise(total)}


def statistics_table(stats: dict, max_sizes: int = 6) -> str:
    """A plain-text table of :func:`annotation_statistics`: one row per object and a total."""
    header = ("obj", "inst", "|C|", "global", "|S_k| min/med/max", "> global", "< global", "= global", "mean |V|",
              "most common |S_k| (size:count)")
    rows = [header]

    def row(name: str, entry: dict, candidates: str, global_count: str) -> tuple:
        histogram = {int(k): v for k, v in entry["size_histogram"].items()}
        sizes = np.repeat(list(histogram), list(histogram.values())) if histogram else np.zeros(1)
        common = sorted(histogram.items(), key=lambda kv: (-kv[1], kv[0]))[:max_sizes]
        return (name, str(entry["instances"]), candidates, global_count,
                f"{int(sizes.min())}/{float(np.median(sizes)):g}/{int(sizes.max())}",
                f"{100 * entry['more_than_global']:.1f}%", f"{100 * entry['fewer_than_global']:.1f}%",
                f"{100 * entry['equal_global']:.1f}%", f"{entry['mean_visible_points']:.0f}",
                " ".join(f"{size}:{count}" for size, count in common))

    for obj_id, entry in stats["objects"].items():
        missing = f" ({entry['global_missing']} missing)" if entry["global_missing"] else ""
        global_count = str(entry["global"]) + missing
        rows.append(row(obj_id, entry, str(entry["candidates"]), global_count))
    if stats["objects"]:
        rows.append(row("all", stats["total"], "", ""))
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    return "\n".join("  ".join(cell.ljust(width) for cell, width in zip(r, widths)).rstrip() for r in rows)
