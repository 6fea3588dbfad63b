"""Pose distances MSD / MPD and their symmetric minima MSSD / MSPD (SPEC §3).

All functions are batched: pose pairs are arrays ``R_a (K, 3, 3), t_a (K, 3)`` against
``R_b, t_b`` of the same shape, model points ``(P, 3)``. Work is chunked so that memory
stays bounded whatever K and P are.

:func:`pruned_distance_matrix` computes an (N, M) matrix between two pose sets that is exact
wherever a minimum (per row and group, per column) can depend on it, using lower bounds from
a few probe points to skip pose pairs proven to be irrelevant. It never changes a result.
The functions that prune return, beside their answer, how many pose pairs each stage looked at
(:class:`PairCounts`, for benchmarks).
"""

from __future__ import annotations

import math
import threading
import weakref
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from bopdist_eval.arrays import nonzero_2d
from bopdist_eval.geometry.model_geometry import ModelGeometry

# Budget of float64 elements per temporary array (2 MB): cache-sized temporaries are reused
# by the allocator; large ones are fresh pages each time and cost more than the arithmetic.
_CHUNK_ELEMENTS = 262144
# Relative safety margin when comparing a lower bound with a cutoff or another bound: both
# are computed in floating point, the margin makes pruning immune to last-bit differences.
_MARGIN = 1e-9
# Largest |coordinate| (mm or pixels) a pose may give for the float32 bounds: their squares and
# sums stay far from float32 overflow (3.4e38), so the rounding allowances hold. A pose beyond it
# (a finite but absurd t in a submission, a point at depth ~0) gets float64 bounds, or none
# ("cannot prune"); such a pose is just a wrong pose and never changes the bounds of the others.
_FLOAT32_LIMIT = 1e15
# Probe coordinates (mm or px) beyond which the float32 bounds centre a pose set on its median rather
# than its mean (a far pose would move the mean, and with it every pair's rounding allowance);
# valid poses stay far below it, so their bounds keep the (cheaper) mean.
_ROBUST_CENTRE_ABOVE = 1e6
# Relative allowance of the float64 bounds for such poses (many times the float64 rounding).
_FLOAT64_ALLOWANCE = 1e-12


def _kernels():
    """:mod:`bopdist_eval.metrics.kernels`, imported on first use: numba takes ~1 s to import,
    which commands that never compute a distance should not wait for."""
    from bopdist_eval.metrics import kernels

    return kernels


def _chunks(pair_count: int, point_count: int):
    step = max(1, _CHUNK_ELEMENTS // max(1, 3 * point_count))
    for start in range(0, pair_count, step):
        yield slice(start, min(start + step, pair_count))


def max_surface_distance(R_a, t_a, R_b, t_b, points) -> np.ndarray:
    """MSD: max_x ||(R_a x + t_a) - (R_b x + t_b)|| (mm).

    R_a, R_b: (K, 3, 3); t_a, t_b: (K, 3); points: (P, 3). Returns (K,).
    For exact results with fewer points pass the convex hull vertices (MSD is convex in x).
    Never NaN: a distance that overflows float64 (|t| ~ 1e300) is inf.
    """
    R_a, t_a, R_b, t_b = (np.asarray(a, dtype=np.float64) for a in (R_a, t_a, R_b, t_b))
    points_T = np.ascontiguousarray(np.asarray(points, dtype=np.float64).T)
    out = np.empty(len(R_a))
    with np.errstate(over="ignore"):  # an absurd t (|t| ~ 1e300): the distance is inf
        for chunk in _chunks(len(R_a), len(points_T[0])):
            # (R_a - R_b) x + (t_a - t_b), laid out (K, 3, P) so that the product runs in BLAS.
            offsets = np.matmul(R_a[chunk] - R_b[chunk], points_T)
            offsets += (t_a[chunk] - t_b[chunk])[:, :, None]
            np.square(offsets, out=offsets)
            out[chunk] = np.sqrt(offsets.sum(axis=1).max(axis=1))
    out[np.isnan(out)] = np.inf  # only from NaN poses (given through the API; files cannot hold them)
    return out


def surface_distance_bounds(R_a, t_a, R_b, t_b, vertices_T32: np.ndarray, scale: float):
    """Bounds of MSD from a float32 evaluation on the hull vertices: (lower (K,), upper (K,)).

    R_a, R_b: (K, 3, 3); t_a, t_b: (K, 3); vertices_T32: (3, V) float32 hull vertices (exact MSD
    is attained there); scale: max |coordinate| of the vertices. Each displacement coordinate
    (R_a - R_b) x + (t_a - t_b) is computed with an error of at most ~5 eps32 (sum_j |A_ij| |x_j|
    + |dt_i|) (8 eps is used), which widens both bounds; the rest is a relative 1e-6. Pairs whose
    displacement may leave float32's safe range (|dt| or |A| x beyond ``_FLOAT32_LIMIT``) get no
    bound: lower 0, upper inf.
    """
    lower, upper = np.empty(len(R_a)), np.empty(len(R_a))
    as64 = [np.ascontiguousarray(x, dtype=np.float64) for x in (R_a, t_a, R_b, t_b)]
    _kernels().surface_bounds(*as64, np.ascontiguousarray(vertices_T32, dtype=np.float32), float(scale),
                              _FLOAT32_LIMIT, lower, upper)
    return lower, upper


def project(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pinhole projection of camera-frame points (..., 3) with K (3, 3) -> (..., 2) pixels."""
    homogeneous = points_cam @ np.asarray(K).T
    return homogeneous[..., :2] / homogeneous[..., 2:3]


def _image_coordinates(R, t, points_T, K):
    """Pixels and depths of points under poses: R (K, 3, 3), t (K, 3), points_T (3, P), K (3, 3)
    or one camera per pose (K, 3, 3).

    K's last row is (0, 0, 1) in BOP, so the third homogeneous coordinate K (R x + t) is the
    depth. Returns (uv (K, 2, P), depth (K, P)).
    """
    homogeneous = np.matmul(np.matmul(K, R), points_T)
    if K.ndim == 2:
        homogeneous += (t @ K.T)[:, :, None]
    else:
        homogeneous += np.matmul(K, t[:, :, None])
    depth = homogeneous[:, 2]
    return homogeneous[:, :2] / depth[:, None, :], depth


def max_projective_distance(R_a, t_a, R_b, t_b, points, K) -> np.ndarray:
    """MPD: max_x ||pi_K(R_a x + t_a) - pi_K(R_b x + t_b)|| (pixels).

    R_a, R_b: (K, 3, 3); t_a, t_b: (K, 3); points: (P, 3) (all model points: MPD is not
    convex in x); K: (3, 3), or one camera per pair (K, 3, 3). Returns (K,). In float64, each
    homogeneous coordinate as (K R) x + K t (:func:`~bopdist_eval.metrics.kernels.projective_distances`).
    A pair whose projections float64 cannot compute (a point at depth 0, an overflow from an
    absurd t: NaN) is infinitely far (inf), never NaN.
    """
    R_a, t_a, R_b, t_b = (np.ascontiguousarray(a, dtype=np.float64) for a in (R_a, t_a, R_b, t_b))
    K = np.asarray(K, dtype=np.float64)
    cameras = np.ascontiguousarray(np.broadcast_to(K, (len(R_a), 3, 3)))
    points_T = np.ascontiguousarray(np.asarray(points, dtype=np.float64).T)
    out = np.empty(len(R_a))
    _kernels().projective_distances(R_a, t_a, R_b, t_b, points_T, cameras, out)
    return out


_EPS32 = float(np.finfo(np.float32).eps)


class _Arena(threading.local):
    """Per-thread float32 buffers by name, grown as needed and kept: see :class:`VertexProjections`.
    A buffer is lent to one object at a time: while its holder lives (re-entry, a second object of
    the same name), the next one gets fresh memory instead of the same rows."""

    def __init__(self):
        self.buffers: dict[tuple[str, str], tuple[np.ndarray, weakref.ref | None]] = {}

    def array(self, name: tuple[str, str], shape: tuple[int, ...], holder: object) -> np.ndarray:
        size = math.prod(shape)
        buffer, lent_to = self.buffers.get(name, (None, None))
        if lent_to is not None and lent_to() not in (None, holder):
            return np.empty(shape, dtype=np.float32)
        if buffer is None or len(buffer) < size:
            buffer = np.empty(size, dtype=np.float32)
        self.buffers[name] = (buffer, weakref.ref(holder))
        return buffer[:size].reshape(shape)


_ARENA = _Arena()


# Homogeneous float32 vertices by the id of the vertex array they were made from (while it lives).
_HOMOGENEOUS: dict[int, tuple[weakref.ref, np.ndarray, float]] = {}
_HOMOGENEOUS_LOCK = threading.Lock()


def _homogeneous(vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """(vertices_T (4, V) float32 with a last row of ones, max |coordinate|) of (V, 3) vertices.

    K (R x + t) is then one float32 product [K R | K t] (x; 1). Made once per vertex array (a
    model's hull, clusters or sketch, used for every instance of the object, never changed in place).
    """
    key = id(vertices)
    entry = _HOMOGENEOUS.get(key)
    if entry is not None and entry[0]() is vertices:
        return entry[1], entry[2]
    array = np.asarray(vertices, dtype=np.float64)
    vertices_T = np.ones((4, len(array)), dtype=np.float32)
    vertices_T[:3] = array.T
    scale = float(np.abs(array).max()) if len(array) else 0.0
    if isinstance(vertices, np.ndarray):
        with _HOMOGENEOUS_LOCK:
            _HOMOGENEOUS[key] = (weakref.ref(vertices, lambda _, key=key: _HOMOGENEOUS.pop(key, None)),
                                 vertices_T, scale)
    return vertices_T, scale


class VertexProjections:
    """Vertex sets projected under each pose of a set, computed on first use (MPD bounds).

    vertices: (V, 3) grouped in clusters starting at ``starts`` (C,) — the hull alone is one
    cluster. For pose k: pixels (2, V) and depths (V,) in float32 (half the memory traffic of
    float64; the bounds account for the rounding), per cluster the bounding box of its pixels
    (C, 2) low and high, and ``pixel_error`` (a bound of the float32 error of every pixel
    coordinate, inf when a vertex is not in front of the camera) and ``depth_error`` (a
    bound of the relative float32 error of every depth). A pose whose K R or K t leaves float32's
    safe range (an absurd t) has ``pixel_error`` inf: its bounds are lower 0, upper inf.
    """

    def __init__(self, poses: "PoseSet", vertices: np.ndarray, starts: np.ndarray, K: np.ndarray,
                 arena: str | None = None):
        self.poses, self.K = poses, np.ascontiguousarray(K, dtype=np.float64)
        self.starts = np.ascontiguousarray(starts, dtype=np.int64)
        # The compiled kernels take C-contiguous float64 (one machine-code version for all callers).
        self._R, self._t = (np.ascontiguousarray(x, dtype=np.float64) for x in (poses.R, poses.t))
        self.vertices_T, self.vertex_scale = _homogeneous(vertices)
        self.size = self.vertices_T.shape[1]
        count = len(poses)
        # Storage for every pose (rows in order of first use: pose k's are slot[k], -1 not yet), so
        # that each block is written in place into contiguous rows. From the thread's arena when a
        # name is given: pages a previous call touched, not fresh ones (first touches cost more than
        # the projections); the arena's rows are then this object's until the next one of that name.
        clusters = len(self.starts)
        layout = {"pixels": (count, 2, self.size), "depths": (count, self.size), "box_low": (count, 2, clusters),
                  "box_high": (count, 2, clusters)}
        for name, shape in layout.items():
            array = np.empty(shape, dtype=np.float32) if arena is None else _ARENA.array((arena, name), shape, self)
            setattr(self, name, array)
        self.pixel_error = np.empty(count)
        self.depth_error = np.empty(count)
        self.slot = np.full(count, -1, dtype=np.int64)
        self.used = 0

    def ensure(self, indices: np.ndarray) -> None:
        """Project the poses ``indices`` (int64, repeats allowed) that are not projected yet.

        IndexError for an index outside [0, pose count): the compiled kernel reads without bounds checks."""
        indices = _pose_indices(indices, "pose indices")
        if len(indices) and (indices.min() < 0 or indices.max() >= len(self.slot)):
            raise IndexError(f"pose indices {indices.min()}..{indices.max()} outside 0..{len(self.slot) - 1}")
        self.used += _kernels().project_poses(self._R, self._t, self.K, indices, self.slot, self.used,
                                              self.vertices_T, self.starts, self.vertex_scale, _FLOAT32_LIMIT,
                                              self.pixels, self.depths, self.box_low, self.box_high,
                                              self.pixel_error, self.depth_error)


def _pose_indices(indices, name: str) -> np.ndarray:
    """``indices`` as a 1-D C-contiguous int64 array; TypeError unless they are integers (a boolean
    mask or floats would be read as other poses). An empty sequence is no poses."""
    array = np.asarray(indices)
    if array.size == 0:
        return np.empty(0, dtype=np.int64)
    if array.ndim != 1:
        raise ValueError(f"{name} must be 1-D, not of shape {array.shape}")
    if array.dtype.kind not in "iu":
        raise TypeError(f"{name} must be integers, not {array.dtype}")
    return np.ascontiguousarray(array, dtype=np.int64)


def _same_geometry(proj_a: VertexProjections, proj_b: VertexProjections) -> bool:
    """Whether two projections are of the same vertices, clusters and camera (the compiled bounds
    pair vertex i of one with vertex i of the other and read the clusters of the first)."""
    if proj_a.size != proj_b.size or len(proj_a.starts) != len(proj_b.starts):
        return False
    vertices = proj_a.vertices_T is proj_b.vertices_T or np.array_equal(proj_a.vertices_T, proj_b.vertices_T)
    return bool(vertices and np.array_equal(proj_a.starts, proj_b.starts) and np.array_equal(proj_a.K, proj_b.K))


def projective_distance_bounds(proj_a: VertexProjections, proj_b: VertexProjections, rows, cols):
    """Bounds of MPD over *all* model points from cluster hull vertices only: (lower (K,), upper (K,)).

    Pairs (a[rows[k]], b[cols[k]]). lower is the MPD over the vertices (a subset of the
    points). upper holds for every point x in the convex hull of a cluster: writing x as a
    convex combination of the cluster's hull vertices v_i, its projection under a pose is the
    convex combination of the projected vertices with weights proportional to their depths,
    which gives ``||pi_a(x) - pi_b(x)|| <= max_i ||pi_a(v_i) - pi_b(v_i)|| + (q_max / q_min - 1) r``
    with q = z_b / z_a over the cluster's vertices and r the radius of its projection under
    either pose (half the diagonal of the bounding box is used); upper is the maximum over
    clusters. It needs all vertices in front of the camera (upper = inf otherwise) and K's
    last row (0, 0, 1). The float32 evaluation is made safe by widening both bounds with the
    rounding error bounds of :class:`VertexProjections`.
    """
    rows, cols = _pose_indices(rows, "rows"), _pose_indices(cols, "cols")
    if rows.shape != cols.shape:  # 1-D both; the compiled bounds read them without bounds checks
        raise ValueError(f"rows {rows.shape} and cols {cols.shape} must be 1-D of one length")
    if not _same_geometry(proj_a, proj_b):
        raise ValueError("the two projections must be of the same vertices, clusters and camera")
    proj_a.ensure(rows)
    proj_b.ensure(cols)
    usable = bool(np.array_equal(proj_a.K[2], [0.0, 0.0, 1.0]))
    starts, count = proj_a.starts, len(rows)
    if count == 0:
        return np.empty(0), np.empty(0)
    lower, upper = np.empty(count), np.empty(count)
    _kernels().projective_bounds(proj_a.pixels, proj_a.depths, proj_a.box_low, proj_a.box_high,
                                 proj_a.pixel_error, proj_a.depth_error, proj_a.slot[rows], rows, proj_b.pixels,
                                 proj_b.depths, proj_b.box_low, proj_b.box_high, proj_b.pixel_error,
                                 proj_b.depth_error, proj_b.slot[cols], cols, starts, usable, lower, upper)
    return lower, upper


def sketch_distance_bounds(inner_a: VertexProjections, inner_b: VertexProjections, outer_a: VertexProjections,
                           outer_b: VertexProjections, rows, cols):
    """Bounds of MPD over all model points from the hull sketch (ModelGeometry.hull_sketch): (lower (K,), upper (K,)).

    The lower bound is the MPD over the inner vertices (model points); the upper bound is
    :func:`projective_distance_bounds`' for the outer polytope's vertices, one cluster that holds
    every model point (its lower bound is not one: those vertices are not model points).
    """
    return (projective_distance_bounds(inner_a, inner_b, rows, cols)[0],
            projective_distance_bounds(outer_a, outer_b, rows, cols)[1])


def _float32_safe(coords: np.ndarray) -> np.ndarray:
    """(N, Q, D) probe coordinates -> (N,) bool: all finite and within ``_FLOAT32_LIMIT``."""
    # One reduction in the usual case (every pose sane; NaN fails the comparison): the per-pose
    # test runs only when some coordinate is out of range.
    if coords.size == 0 or (coords.max() <= _FLOAT32_LIMIT and coords.min() >= -_FLOAT32_LIMIT):
        return np.ones(len(coords), dtype=bool)
    with np.errstate(invalid="ignore"):
        return np.all(np.abs(coords) <= _FLOAT32_LIMIT, axis=(1, 2))


def _float64_bound(coords_a: np.ndarray, coords_b: np.ndarray) -> np.ndarray:
    """Lower bounds (n, m) of MSD from finite camera coordinates of the probe points, in float64.

    coords_a: (n, Q, 3), coords_b: (m, Q, 3). max_q ||a_q - b_q|| from the differences
    themselves (scaled, so that no square overflows), less a relative allowance of
    ``_FLOAT64_ALLOWANCE`` of the coordinates' magnitude for the float64 rounding of the probe
    coordinates and of the exact evaluation. For the few poses with absurd coordinates only:
    memory n * m * Q * 3, in row chunks.
    """
    out = np.empty((len(coords_a), len(coords_b)))
    if out.size == 0:
        return out
    magnitude_b = _FLOAT64_ALLOWANCE * np.abs(coords_b).max(axis=(1, 2))
    step = max(1, _CHUNK_ELEMENTS // max(1, coords_b[0].size * len(coords_b)))
    largest = np.finfo(np.float64).max
    with np.errstate(over="ignore", invalid="ignore"):
        for start in range(0, len(coords_a), step):
            rows = slice(start, start + step)
            diff = coords_a[rows, None] - coords_b[None]  # (k, m, Q, 3); inf where it overflows
            scale = np.abs(diff).max(axis=3)
            norm = scale * np.sqrt(np.square(diff / np.where(scale > 0, scale, 1.0)[..., None]).sum(axis=3))
            distance = np.minimum(np.where(np.isinf(scale), np.inf, norm).max(axis=2), largest)
            magnitude_a = _FLOAT64_ALLOWANCE * np.abs(coords_a[rows]).max(axis=(1, 2))
            out[rows] = distance * (1 - _FLOAT64_ALLOWANCE) - magnitude_a[:, None] - magnitude_b[None]
    return np.fmax(out, 0.0)  # fmax: a NaN (a NaN pose given through the API) is no bound: 0


@dataclass(frozen=True)
class PairCounts:
    """Pose pairs looked at by a pruned evaluation: bounded with the probe points (every pair),
    bounded on the hull (MSD: float32 on the hull vertices; MPD: hull or cluster vertices), and
    evaluated exactly in float64. Counts add up: ``a + b``."""

    bounded: int = 0
    hull: int = 0
    exact: int = 0

    def __add__(self, other: "PairCounts") -> "PairCounts":
        return PairCounts(self.bounded + other.bounded, self.hull + other.hull, self.exact + other.exact)


@dataclass(frozen=True)
class PoseSet:
    """A set of poses: R (N, 3, 3), t (N, 3) in mm."""

    R: np.ndarray
    t: np.ndarray

    def __len__(self) -> int:
        return len(self.R)


class PoseDistance:
    """MSD or MPD between pose sets of one object, with exact lower-bound pruning.

    metric: "msd" (mm, over hull vertices) or "mpd" (pixels, over all points; needs K).
    """

    def __init__(self, metric: str, geometry: ModelGeometry, K: np.ndarray | None = None):
        if metric not in ("msd", "mpd"):
            raise ValueError(f"unknown pose distance {metric!r}: expected 'msd' or 'mpd'")
        if metric == "mpd" and K is None:
            raise ValueError("MPD needs the camera matrix K")
        self.metric = metric
        self.geometry = geometry
        self.K = None if K is None else np.asarray(K, dtype=np.float64).reshape(3, 3)

    def _probe_coordinates(self, poses: PoseSet) -> np.ndarray:
        """Probe points under each pose: (N, Q, 3) camera coordinates or (N, Q, 2) pixels."""
        probe_T = np.ascontiguousarray(self.geometry.probe.T)
        if self.metric == "msd":
            camera = np.matmul(poses.R, probe_T) + poses.t[:, :, None]
            return np.ascontiguousarray(np.swapaxes(camera, 1, 2))
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # depth 0, absurd t
            image, _ = _image_coordinates(poses.R, poses.t, probe_T, self.K)
        return np.ascontiguousarray(np.swapaxes(image, 1, 2))

    def lower_bound(self, a: PoseSet, b: PoseSet) -> np.ndarray:
        """A lower bound of the distance for every pair: (N, M), from the probe points.

        Poses whose probe coordinates stay within ``_FLOAT32_LIMIT`` are bounded together in
        float32 (:meth:`_float32_bound`). A pair with a pose beyond it (a finite but absurd t, a
        probe point at depth ~0) is bounded on its own in float64 (MSD, :func:`_float64_bound`)
        or not at all (MPD: 0), so that such a pose never weakens, or breaks, the other pairs.
        """
        coords_a, coords_b = self._probe_coordinates(a), self._probe_coordinates(b)
        safe_a, safe_b = _float32_safe(coords_a), _float32_safe(coords_b)
        if safe_a.all() and safe_b.all():
            return self._float32_bound(coords_a, coords_b)
        out = np.zeros((len(a), len(b)))
        if safe_a.any() and safe_b.any():
            out[np.ix_(safe_a, safe_b)] = self._float32_bound(coords_a[safe_a], coords_b[safe_b])
        if self.metric == "msd":
            out[~safe_a] = _float64_bound(coords_a[~safe_a], coords_b)
            out[np.ix_(safe_a, ~safe_b)] = _float64_bound(coords_a[safe_a], coords_b[~safe_b])
        return out

    @staticmethod
    def _float32_bound(coords_a: np.ndarray, coords_b: np.ndarray) -> np.ndarray:
        """Lower bounds (N, M) from probe coordinates (N, Q, D), (M, Q, D) within ``_FLOAT32_LIMIT``.

        max_q ||a_q - b_q||^2 from the differences in float32 (:func:`~bopdist_eval.metrics.kernels.probe_bounds`);
        coordinates are centred per probe point first (on their mean, or on their median when some
        are beyond ``_ROBUST_CENTRE_ABOVE``, so that a few far poses do not move the centre away
        from the others), and an allowance for the float32 rounding of each pair, 16 eps
        (max_q |a_q|^2 + max_q |b_q|^2), is subtracted, so the bound never exceeds the true
        distance. (Per pair: a far pose weakens only its own bounds.)
        """
        centre = coords_a.mean(axis=0)
        if np.abs(coords_a).max(initial=0.0) > _ROBUST_CENTRE_ABOVE:  # a far pose would drag the mean along
            centre = np.median(coords_a, axis=0)
        kernels, centre = _kernels(), np.ascontiguousarray(centre)
        centred_a, norms_a = kernels.centred_float32(np.ascontiguousarray(coords_a), centre, False)
        centred_b, norms_b = kernels.centred_float32(np.ascontiguousarray(coords_b), centre, True)
        out = np.empty((len(coords_a), len(coords_b)))
        kernels.probe_bounds(centred_a, centred_b, norms_a, norms_b, out)
        return out

    def exact(self, a: PoseSet, b: PoseSet, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Exact distances of the pairs (a[rows[k]], b[cols[k]]): (K,)."""
        if len(rows) == 0:
            return np.empty(0)
        if self.metric == "msd":
            return max_surface_distance(a.R[rows], a.t[rows], b.R[cols], b.t[cols], self.geometry.hull)
        return max_projective_distance(a.R[rows], a.t[rows], b.R[cols], b.t[cols], self.geometry.points, self.K)

    def matrix(self, a: PoseSet, b: PoseSet) -> np.ndarray:
        """The full exact (N, M) distance matrix, no pruning (reference for tests)."""
        rows, cols = np.meshgrid(np.arange(len(a)), np.arange(len(b)), indexing="ij")
        return self.exact(a, b, rows.ravel(), cols.ravel()).reshape(len(a), len(b))

    def pruned_matrix(
        self,
        a: PoseSet,
        b: PoseSet,
        cutoff: float,
        column_groups: np.ndarray | None = None,
        column_min: bool = False,
    ) -> tuple[np.ndarray, PairCounts]:
        """An (N, M) distance matrix that is exact where any needed minimum depends on it, and the
        pose pairs it bounded and evaluated exactly: (E (N, M), PairCounts).

        Guarantees, for the true distances D and the returned E (E >= D, +inf where skipped):
        - for every row i and column group g: min_{j in g} E[i, j] == min_{j in g} D[i, j]
          whenever that minimum is below ``cutoff`` (otherwise it is >= cutoff);
        - with ``column_min``: for every column j, min_i E[i, j] == min_i D[i, j] likewise.
        column_groups: (M,) group label per column; None means one group (the row minimum).
        """
        E = np.full((len(a), len(b)), np.inf)
        if len(a) == 0 or len(b) == 0:
            return E, PairCounts()
        bound = self.lower_bound(a, b)
        alive = bound < cutoff * (1 + _MARGIN)
        if not alive.any():
            return E, PairCounts(bounded=bound.size)
        groups = np.zeros(len(b), dtype=np.int64) if column_groups is None else np.asarray(column_groups)

        # Round 1: the pair with the smallest lower bound of each needed minimum gives an
        # upper bound of that minimum.
        first = np.zeros_like(alive)
        group_columns = [np.flatnonzero(groups == g) for g in np.unique(groups)]
        for columns in group_columns:
            best = columns[np.argmin(bound[:, columns], axis=1)]
            rows = np.flatnonzero(alive[np.arange(len(a)), best])
            first[rows, best[rows]] = True
        if column_min:
            best_rows = np.argmin(bound, axis=0)
            cols = np.flatnonzero(alive[best_rows, np.arange(len(b))])
            first[best_rows[cols], cols] = True
        rows, cols = nonzero_2d(first)
        E[rows, cols] = self.exact(a, b, rows, cols)
        exact = len(rows)

        # Round 2: every other pair whose lower bound is below a needed minimum's upper bound.
        candidates = np.zeros_like(alive)
        for columns in group_columns:
            upper = E[:, columns].min(axis=1, keepdims=True)
            candidates[:, columns] |= bound[:, columns] < upper * (1 + _MARGIN)
        if column_min:
            candidates |= bound < E.min(axis=0, keepdims=True) * (1 + _MARGIN)
        candidates &= alive & ~first
        rows, cols = nonzero_2d(candidates)
        E[rows, cols] = self.exact(a, b, rows, cols)
        return E, PairCounts(bounded=bound.size, exact=exact + len(rows))


# Pairs per block of the probe bounds of :func:`pair_minima` ((block, 3, Q) float64 temporaries).
_PAIR_BLOCK = 16384


def _probe_points_under(metric: str, probe_T: np.ndarray, poses: PoseSet, K: np.ndarray | None) -> np.ndarray:
    """Probe points under each pose: camera coordinates (N, 3, Q) (msd) or pixels (N, 2, Q) (mpd, K (N, 3, 3))."""
    if metric == "msd":
        return np.matmul(poses.R, probe_T) + poses.t[:, :, None]
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # depth 0, absurd t
        return _image_coordinates(poses.R, poses.t, probe_T, K)[0]


def pair_minima(metric: str, geometry: ModelGeometry, a: PoseSet, b: PoseSet, rows: np.ndarray, cols: np.ndarray,
                segments: np.ndarray, count: int, cutoff: float, K_a: np.ndarray | None = None,
                K_b: np.ndarray | None = None) -> tuple[np.ndarray, PairCounts]:
    """The minimum distance of each segment of a list of pose pairs, exact where it is below ``cutoff``.

    Pairs (a[rows[k]], b[cols[k]]) labelled segments[k] in [0, count). Returns (minima (count,),
    PairCounts): minima[s] is the exact minimum of segment s's distances whenever that minimum is
    below ``cutoff`` (otherwise a value >= cutoff, or inf); inf for a segment without pairs. The
    pruning of :meth:`PoseDistance.pruned_matrix` (probe lower bounds for every pair; each
    segment's smallest-bound pair exactly; then every pair whose bound is below that value), for
    many small pose sets at once, e.g. every (image, object) of a results file in one pass per
    stage instead of one call each. The probe bounds are the distance over the probe points in
    float64, less a relative allowance of ``_FLOAT64_ALLOWANCE`` of the coordinates' magnitude
    (the exact evaluation orders its float64 operations differently). metric "msd" (mm, over the
    hull vertices) or "mpd" (pixels, over all points): K_a (len(a), 3, 3) and K_b (len(b), 3, 3),
    each pose's camera (a pair's two poses must share one; the pair uses K_a's).
    """
    if metric not in ("msd", "mpd"):
        raise ValueError(f"unknown pose distance {metric!r}: expected 'msd' or 'mpd'")
    if metric == "mpd" and (K_a is None or K_b is None):
        raise ValueError("MPD needs the camera matrix of every pose (K_a, K_b)")
    rows, cols = np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)
    if metric == "mpd":
        K_a, K_b = np.asarray(K_a, dtype=np.float64), np.asarray(K_b, dtype=np.float64)
        if K_a.shape != (len(a), 3, 3) or K_b.shape != (len(b), 3, 3):
            raise ValueError(f"K_a {K_a.shape} and K_b {K_b.shape}: expected one (3, 3) camera per pose")
        if not np.array_equal(K_a[rows], K_b[cols]):  # the bounds use each pose's camera, the exact value K_a's
            raise ValueError("a pair's two poses have different cameras")
    segments = np.asarray(segments, dtype=np.int64)
    minima = np.full(count, np.inf)
    if len(rows) == 0:
        return minima, PairCounts()
    probe_T = np.ascontiguousarray(geometry.probe.T)
    coords_a = _probe_points_under(metric, probe_T, a, K_a)
    coords_b = _probe_points_under(metric, probe_T, b, K_b)
    with np.errstate(invalid="ignore"):
        magnitude_a = _FLOAT64_ALLOWANCE * np.abs(coords_a).max(axis=(1, 2), initial=0.0)
        magnitude_b = _FLOAT64_ALLOWANCE * np.abs(coords_b).max(axis=(1, 2), initial=0.0)
    bound = np.empty(len(rows))
    with np.errstate(over="ignore", invalid="ignore"):
        for start in range(0, len(rows), _PAIR_BLOCK):
            block = slice(start, start + _PAIR_BLOCK)
            offsets = coords_a[rows[block]] - coords_b[cols[block]]
            np.square(offsets, out=offsets)
            bound[block] = np.sqrt(offsets.sum(axis=1).max(axis=1))
        bound = bound * (1 - _FLOAT64_ALLOWANCE) - magnitude_a[rows] - magnitude_b[cols]
    bound = np.fmax(bound, 0.0)  # NaN (inf - inf: a point at depth 0) is no bound: 0

    def exact(pairs: np.ndarray) -> np.ndarray:
        r, c = rows[pairs], cols[pairs]
        if metric == "msd":
            return max_surface_distance(a.R[r], a.t[r], b.R[c], b.t[c], geometry.hull)
        return max_projective_distance(a.R[r], a.t[r], b.R[c], b.t[c], geometry.points, K_a[r])

    alive = np.flatnonzero(bound < cutoff * (1 + _MARGIN))
    if len(alive) == 0:
        return minima, PairCounts(bounded=len(rows))
    # Round 1: each segment's alive pair with the smallest bound (the first such pair on ties).
    order = alive[np.lexsort((bound[alive], segments[alive]))]
    first = order[np.concatenate([[True], segments[order][1:] != segments[order][:-1]])]
    minima[segments[first]] = exact(first)
    # Round 2: every other alive pair whose bound is below its segment's value so far.
    evaluated = np.zeros(len(rows), dtype=bool)
    evaluated[first] = True
    second = alive[~evaluated[alive] & (bound[alive] < minima[segments[alive]] * (1 + _MARGIN))]
    if len(second):
        np.minimum.at(minima, segments[second], exact(second))
    return minima, PairCounts(bounded=len(rows), exact=len(first) + len(second))


def threshold_bins(normalised: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """Index of the first threshold a value is strictly below: value < thresholds[k] iff bin <= k.

    normalised: (...,) values; thresholds: (T,) ascending. Returns (...,) ints in 0..T.
    """
    return np.searchsorted(thresholds, normalised, side="right")


class Normalise(NamedTuple):
    """A raw distance normalised in the reference's order of operations: raw / factor (``divide``,
    MSD: the diameter) or factor * raw (MPD: 640 / image width)."""

    factor: float
    divide: bool = False

    def __call__(self, raw):
        return raw / self.factor if self.divide else self.factor * raw


class Bins(NamedTuple):
    """What :class:`NearestBins` finds: per row pose and per column pose the bin of its
    nearest-neighbour distance (T: not below any threshold), and the pose pairs it looked at."""

    rows: np.ndarray  # (N,)
    cols: np.ndarray  # (M,)
    pairs: PairCounts


class NearestBins:
    """Which thresholds the nearest-neighbour distances between two pose sets fall below.

    Distribution precision/recall needs, for each pose of one set, only the bin of its
    distance to the nearest pose of the other set. Each pose pair goes only as deep as the
    minima it may decide need: probe lower bounds (all pairs); for MPD, bounds from the hull
    sketch (:func:`sketch_distance_bounds`: ~200 vertices instead of the hull's hundreds or
    thousands), then from the hulls of compact clusters (:func:`projective_distance_bounds`);
    for MSD, a float32 evaluation on the hull with its rounding bounds
    (:func:`surface_distance_bounds`); finally the exact float64 distance (MSD: on the hull,
    MPD: on all points) where the bounds of a needed minimum still straddle a threshold. The
    bins equal those of the exact minima (tests compare with unpruned evaluation).
    """

    def __init__(self, distance: PoseDistance, thresholds, normalise: Normalise):
        self.distance = distance
        self.thresholds = np.ascontiguousarray(np.sort(np.asarray(thresholds, dtype=np.float64)))
        self.normalise = Normalise(float(normalise.factor), bool(normalise.divide))

    def _bins(self, raw: np.ndarray) -> np.ndarray:
        return threshold_bins(self.normalise(raw), self.thresholds)

    def __call__(self, a: PoseSet, b: PoseSet) -> Bins:
        """Returns (row bins (N,), column bins (M,), pair counts); bin T means "not below any threshold"."""
        T = len(self.thresholds)
        if len(a) == 0 or len(b) == 0:
            return Bins(np.full(len(a), T), np.full(len(b), T), PairCounts())
        distance = self.distance
        lower = distance.lower_bound(a, b)
        upper = np.full_like(lower, np.inf)
        level = np.zeros(lower.shape, dtype=np.int8)  # 0 probe, 1 hull (MPD: sketch, MSD: float32), 2 clusters, 4 exact
        counted = {"hull": 0, "exact": 0}
        if distance.metric == "mpd":
            geometry, K = distance.geometry, distance.K
            single = np.zeros(1, dtype=np.int64)
            inner, outer = geometry.hull_sketch
            sketch = (VertexProjections(a, inner, single, K, arena="inner a"),
                      VertexProjections(b, inner, single, K, arena="inner b"),
                      VertexProjections(a, outer, single, K, arena="outer a"),
                      VertexProjections(b, outer, single, K, arena="outer b"))
            vertices, starts = geometry.clusters
            clusters = (VertexProjections(a, vertices, starts, K, arena="clusters a"),
                        VertexProjections(b, vertices, starts, K, arena="clusters b"))
            stages = (("argmin", 1), ("candidates", 1), ("candidates", 2), ("candidates", 4))
        else:
            hull = np.asarray(distance.geometry.hull, dtype=np.float64)
            hull_T32, scale = np.ascontiguousarray(hull.T.astype(np.float32)), float(np.abs(hull).max())
            stages = (("argmin", 1), ("candidates", 1), ("candidates", 4))

        kernels = _kernels()
        row_up, col_up = np.empty(len(a)), np.empty(len(b))
        open_rows, open_cols = np.empty(len(a), dtype=np.bool_), np.empty(len(b), dtype=np.bool_)
        largest = self.thresholds[-1] * (1 + _MARGIN)
        divide, factor = self.normalise.divide, self.normalise.factor
        for stage, depth in stages:
            # A minimum is settled when its bounds share a bin (with a margin for rounding).
            if not kernels.open_minima(lower, upper, divide, factor, self.thresholds, _MARGIN, row_up, col_up,
                                       open_rows, open_cols):
                break
            # The pairs that may decide an open minimum (pairs proven above the largest threshold never
            # do): "argmin", those with its smallest lower bound; "candidates", every pair whose lower
            # bound is below its upper bound.
            rows, cols = kernels.stage_pairs(lower, level, depth, stage == "argmin", open_rows, open_cols, row_up,
                                             col_up, divide, factor, largest, _MARGIN)
            if len(rows) == 0:
                continue
            if depth == 4:
                low = up = distance.exact(a, b, rows, cols)
                counted["exact"] += len(rows)
            elif distance.metric == "msd":
                low, up = surface_distance_bounds(a.R[rows], a.t[rows], b.R[cols], b.t[cols], hull_T32, scale)
                counted["hull"] += len(rows)
            elif depth == 1:
                low, up = sketch_distance_bounds(*sketch, rows, cols)
                counted["hull"] += len(rows)
            else:
                low, up = projective_distance_bounds(*clusters, rows, cols)
                counted["hull"] += len(rows)
            kernels.apply_bounds(lower, upper, level, rows, cols, low, up, depth, depth == 4)
        return Bins(self._bins(lower.min(axis=1)), self._bins(lower.min(axis=0)),
                    PairCounts(bounded=lower.size, **counted))


def compile_kernels() -> None:
    """Compile the numba kernels (:mod:`bopdist_eval.metrics.kernels`) for the argument types
    their callers pass, or load them from numba's cache: ``make install`` runs it once, so that
    no scoring run waits for the compiler (tens of seconds the first time, ~1 s to load)."""
    rng = np.random.default_rng(0)
    geometry = ModelGeometry.from_points(rng.normal(size=(256, 3)) * [30.0, 20.0, 10.0], diameter=80.0)
    K = np.array([[1000.0, 0.0, 320.0], [0.0, 1000.0, 240.0], [0.0, 0.0, 1.0]])
    R = np.repeat(np.eye(3)[None], 6, axis=0)
    t = np.array([0.0, 0.0, 700.0]) + rng.normal(size=(6, 3))
    a, b = PoseSet(R[:3], t[:3]), PoseSet(R[3:], t[3:])
    for metric in ("msd", "mpd"):
        distance = PoseDistance(metric, geometry, K if metric == "mpd" else None)
        NearestBins(distance, [0.01, 0.1, 10.0], Normalise(1.0, metric == "msd"))(a, b)
        cameras = np.repeat(K[None], 3, axis=0)
        pair_minima(metric, geometry, a, b, np.arange(3), np.arange(3), np.zeros(3, dtype=np.int64), 1, 100.0,
                    cameras, cameras)
    max_projective_distance(a.R, a.t, b.R, b.t, geometry.points, K)
