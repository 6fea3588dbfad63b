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
# Vertex-pair budget per block of the float32 MPD bounds (per buffer: 2 * 4 bytes per element).
_PAIR_ELEMENTS = 65536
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
    A = R_a - R_b
    shift = t_a - t_b
    lower, upper = np.empty(len(A)), np.empty(len(A))
    with np.errstate(invalid="ignore"):
        safe = (np.abs(shift).max(axis=1, initial=0.0) + np.abs(A).sum(axis=2).max(axis=1, initial=0.0) * scale
                <= _FLOAT32_LIMIT)
    if not safe.all():
        lower[~safe], upper[~safe] = 0.0, np.inf
        if safe.any():
            lower[safe], upper[safe] = surface_distance_bounds(R_a[safe], t_a[safe], R_b[safe], t_b[safe],
                                                               vertices_T32, scale)
        return lower, upper
    for chunk in _chunks(len(A), vertices_T32.shape[1]):
        offsets = np.matmul(A[chunk].astype(np.float32), vertices_T32)
        offsets += shift[chunk].astype(np.float32)[:, :, None]
        np.square(offsets, out=offsets)
        value = np.sqrt((offsets[:, 0] + offsets[:, 1] + offsets[:, 2]).max(axis=1)).astype(np.float64)
        error = 8 * _EPS32 * (np.abs(A[chunk]).sum(axis=2) * scale + np.abs(shift[chunk]))  # (k, 3)
        error = np.sqrt(np.square(error).sum(axis=1))
        lower[chunk] = np.maximum(value * (1 - 1e-6) - error, 0.0)
        upper[chunk] = value * (1 + 1e-6) + error + 1e-12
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
    convex in x); K: (3, 3), or one camera per pair (K, 3, 3). Returns (K,). A pair whose projections float64 cannot compute (a
    point at depth 0, an overflow from an absurd t: NaN) is infinitely far (inf), never NaN.
    """
    R_a, t_a, R_b, t_b = (np.asarray(a, dtype=np.float64) for a in (R_a, t_a, R_b, t_b))
    K = np.asarray(K, dtype=np.float64)
    points_T = np.ascontiguousarray(np.asarray(points, dtype=np.float64).T)
    out = np.empty(len(R_a))
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for chunk in _chunks(len(R_a), 2 * len(points_T[0])):
            camera = K if K.ndim == 2 else K[chunk]
            image_a, _ = _image_coordinates(R_a[chunk], t_a[chunk], points_T, camera)
            image_b, _ = _image_coordinates(R_b[chunk], t_b[chunk], points_T, camera)
            image_a -= image_b
            np.square(image_a, out=image_a)
            out[chunk] = np.sqrt(image_a.sum(axis=1).max(axis=1))
    out[np.isnan(out)] = np.inf
    return out


_EPS32 = float(np.finfo(np.float32).eps)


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

    def __init__(self, poses: "PoseSet", vertices: np.ndarray, starts: np.ndarray, K: np.ndarray):
        self.poses, self.K, self.starts = poses, K, np.asarray(starts, dtype=np.int64)
        vertices = np.asarray(vertices, dtype=np.float64)
        # Homogeneous vertices (4, V): K (R x + t) is one float32 product [K R | K t] (x; 1).
        self.vertices_T = np.ones((4, len(vertices)), dtype=np.float32)
        self.vertices_T[:3] = vertices.T
        self.size = len(vertices)
        self.vertex_scale = float(np.abs(vertices).max()) if len(vertices) else 0.0
        count = len(poses)
        self._allocate(0)
        self.pixel_error = np.empty(count)
        self.depth_error = np.empty(count)
        # Projections are stored in order of first use: pose k's rows are slot[k] (-1: not yet),
        # so that each block is written in place into contiguous rows; storage grows as needed.
        self.slot = np.full(count, -1, dtype=np.int64)
        self.used = 0

    def _allocate(self, capacity: int) -> None:
        size, clusters = self.size, len(self.starts)
        grown = {"pixels": ((2, size), np.float32), "depths": ((size,), np.float32),
                 "box_low": ((2, clusters), np.float32), "box_high": ((2, clusters), np.float32)}
        for name, (shape, dtype) in grown.items():
            array = np.empty((capacity,) + shape, dtype=dtype)
            if hasattr(self, name):
                array[: self.used] = getattr(self, name)[: self.used]
            setattr(self, name, array)

    def ensure(self, indices: np.ndarray) -> None:
        todo = indices[self.slot[indices] < 0]
        if len(todo) == 0:
            return
        todo = np.unique(todo)
        if self.used + len(todo) > len(self.pixels):
            self._allocate(min(len(self.poses), max(2 * len(self.pixels), self.used + len(todo))))
        first = self.used
        self.slot[todo] = np.arange(first, first + len(todo))
        self.used += len(todo)
        size, single = self.size, len(self.starts) == 1
        KR = np.matmul(self.K, self.poses.R[todo])  # (n, 3, 3)
        with np.errstate(over="ignore", invalid="ignore"):
            Kt = self.poses.t[todo] @ self.K.T  # (n, 3)
            safe = (np.abs(Kt).max(axis=1) + np.abs(KR).sum(axis=2).max(axis=1) * self.vertex_scale
                    <= _FLOAT32_LIMIT)
        affine = np.empty((len(todo), 3, 4), dtype=np.float32)
        affine[:, :, :3] = KR
        # Unsafe poses get a placeholder K t (the object 1 m ahead); their bounds are never used.
        Kt = np.where(safe[:, None], Kt, 1000.0 * self.K[:, 2])
        affine[:, :, 3] = Kt
        depth_min = np.empty(len(todo), dtype=np.float32)
        step = max(1, _PAIR_ELEMENTS // max(1, size))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # a vertex at depth 0: inf
            for start in range(0, len(todo), step):
                stop = min(start + step, len(todo))
                rows, count = slice(first + start, first + stop), stop - start
                homogeneous = np.matmul(affine[start:stop].reshape(3 * count, 4), self.vertices_T)
                homogeneous = homogeneous.reshape(count, 3, size)
                depths = self.depths[rows]
                depths[...] = homogeneous[:, 2]
                pixels = self.pixels[rows]
                np.divide(homogeneous[:, :2], depths[:, None, :], out=pixels)
                if single:
                    np.min(pixels, axis=2, keepdims=True, out=self.box_low[rows])
                    np.max(pixels, axis=2, keepdims=True, out=self.box_high[rows])
                else:
                    np.minimum.reduceat(pixels, self.starts, axis=2, out=self.box_low[rows])
                    np.maximum.reduceat(pixels, self.starts, axis=2, out=self.box_high[rows])
                np.min(depths, axis=1, out=depth_min[start:stop])
        box_low, box_high = self.box_low[first: self.used], self.box_high[first: self.used]
        # Rounding of K R, K t, the vertices and the 4-term products: each homogeneous
        # coordinate is off by at most ~5 eps (sum_j |KR_ij| |x_j| + |Kt_i|); 8 eps is used.
        delta = 8 * _EPS32 * (np.abs(KR).sum(axis=2) * self.vertex_scale + np.abs(Kt))  # (n, 3)
        depth_min = depth_min.astype(np.float64) - delta[:, 2]
        largest = np.maximum(-box_low.min(axis=(1, 2)), box_high.max(axis=(1, 2)))
        largest = largest.astype(np.float64) * (1 + 4 * _EPS32)  # max |pixel coordinate|
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            error = (delta[:, :2].max(axis=1) + largest * delta[:, 2]) / depth_min + 2 * _EPS32 * largest
            self.depth_error[todo] = np.where(safe, delta[:, 2] / depth_min + 2 * _EPS32, np.inf)
        self.pixel_error[todo] = np.where((depth_min > 0) & safe, error, np.inf)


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
    proj_a.ensure(rows)
    proj_b.ensure(cols)
    usable = bool(np.array_equal(proj_a.K[2], [0.0, 0.0, 1.0]))
    starts, size, count = proj_a.starts, proj_a.size, len(rows)
    if count == 0:
        return np.empty(0), np.empty(0)
    slots_a, slots_b = proj_a.slot[rows], proj_b.slot[cols]
    # Per pair and cluster: the max pixel offset and the depth-ratio spread (k, C), float32.
    per_cluster = np.empty((count, len(starts)), dtype=np.float32)
    spread = np.empty_like(per_cluster)
    step = max(1, _PAIR_ELEMENTS // max(1, size))
    pixels_a = np.empty((min(step, count), 2, size), dtype=np.float32)
    pixels_b, depths_a, depths_b = np.empty_like(pixels_a), np.empty_like(pixels_a[:, 0]), np.empty_like(pixels_a[:, 0])
    single = len(starts) == 1
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for start in range(0, count, step):
            stop = min(start + step, count)
            slot_a, slot_b = slots_a[start:stop], slots_b[start:stop]
            k = stop - start
            # Gathers into reused buffers ("clip": the slots are valid; it avoids take's buffering).
            offsets, other = pixels_a[:k], pixels_b[:k]
            np.take(proj_a.pixels, slot_a, axis=0, out=offsets, mode="clip")
            np.take(proj_b.pixels, slot_b, axis=0, out=other, mode="clip")
            np.subtract(offsets, other, out=offsets)
            np.square(offsets, out=offsets)
            squared = other[:, 0]
            np.add(offsets[:, 0], offsets[:, 1], out=squared)
            ratio, depth_a = depths_b[:k], depths_a[:k]
            np.take(proj_a.depths, slot_a, axis=0, out=depth_a, mode="clip")
            np.take(proj_b.depths, slot_b, axis=0, out=ratio, mode="clip")
            np.divide(ratio, depth_a, out=ratio)
            if single:
                np.max(squared, axis=1, out=per_cluster[start:stop, 0])
                np.max(ratio, axis=1, out=spread[start:stop, 0])
                np.min(ratio, axis=1, out=depth_a[:, 0])
                np.divide(spread[start:stop, 0], depth_a[:, 0], out=spread[start:stop, 0])
            else:
                np.maximum.reduceat(squared, starts, axis=1, out=per_cluster[start:stop])
                np.maximum.reduceat(ratio, starts, axis=1, out=spread[start:stop])
                low = np.minimum.reduceat(ratio, starts, axis=1)
                np.divide(spread[start:stop], low, out=spread[start:stop])
        np.sqrt(per_cluster, out=per_cluster)
        spread -= 1
        box_a = proj_a.box_high[slots_a] - proj_a.box_low[slots_a]
        box_b = proj_b.box_high[slots_b] - proj_b.box_low[slots_b]
        diagonal_a = np.sqrt(np.square(box_a).sum(axis=1))
        diagonal_b = np.sqrt(np.square(box_b).sum(axis=1))
        radius = 0.5 * np.minimum(diagonal_a, diagonal_b)
        bound = (per_cluster + spread * radius).max(axis=1).astype(np.float64)
        largest = per_cluster.max(axis=1).astype(np.float64)
        # Rounding allowances (float32 evaluation, real-arithmetic inequalities): the pixel
        # offsets are off by at most 1.5 (e_a + e_b) (2-D, sqrt(2) < 1.5), the depth ratios
        # relatively by d_a + d_b + eps, the remaining float32 operations relatively by ~1e-6.
        pixel = 1.5 * (proj_a.pixel_error[rows] + proj_b.pixel_error[cols])
        ratio_error = proj_a.depth_error[rows] + proj_b.depth_error[cols] + 4 * _EPS32
        worst_spread = spread.max(axis=1).astype(np.float64)
        worst_radius = radius.max(axis=1).astype(np.float64)
        allowance = pixel * (1 + worst_spread) + 3 * ratio_error * (1 + worst_spread) * worst_radius
        lower = np.maximum(largest * (1 - 1e-6) - pixel, 0.0)
        upper = bound * (1 + 1e-6) + allowance + 1e-9
    finite = np.isfinite(upper) & np.isfinite(lower)
    lower = np.where(finite, lower, 0.0)
    upper = np.where(finite & usable, upper, np.inf)
    return lower, upper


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

        max_q ||a_q - b_q||^2 expanded as |a_q|^2 + |b_q|^2 - 2 a_q . b_q so that the cross
        terms run as matrix products, in float32; coordinates are centred per probe point
        first (on their mean, or on their median when some are beyond ``_ROBUST_CENTRE_ABOVE``,
        so that a few far poses do not move the centre away from the others), and an allowance for the float32 rounding of each pair,
        16 eps (max_q |a_q|^2 + max_q |b_q|^2), is subtracted, so the bound never exceeds the
        true distance. (Per pair: a far pose weakens only its own bounds.)
        """
        centre = coords_a.mean(axis=0, keepdims=True)
        if np.abs(coords_a).max(initial=0.0) > _ROBUST_CENTRE_ABOVE:  # a far pose would drag the mean along
            centre = np.median(coords_a, axis=0, keepdims=True)
        coords_a, coords_b = coords_a - centre, coords_b - centre
        norms_a = np.square(coords_a).sum(axis=2)  # (N, Q)
        norms_b = np.square(coords_b).sum(axis=2)  # (M, Q)
        coords_a, coords_b = coords_a.astype(np.float32), coords_b.astype(np.float32)
        norms_a32, norms_b32 = norms_a.astype(np.float32), norms_b.astype(np.float32)
        squared = np.full((len(coords_a), len(coords_b)), -np.inf, dtype=np.float32)
        for q in range(coords_a.shape[1]):
            term = coords_a[:, q] @ coords_b[:, q].T
            term *= -2.0
            term += norms_a32[:, q, None]
            term += norms_b32[None, :, q]
            np.maximum(squared, term, out=squared)
        allowance = 16 * _EPS32 * (norms_a.max(axis=1)[:, None] + norms_b.max(axis=1)[None, :])
        return np.sqrt(np.maximum(squared.astype(np.float64) - allowance, 0.0))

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
    vertices, then from the hulls of compact clusters (:func:`projective_distance_bounds`);
    for MSD, a float32 evaluation on the hull with its rounding bounds
    (:func:`surface_distance_bounds`); finally the exact float64 distance (MSD: on the hull,
    MPD: on all points) where the bounds of a needed minimum still straddle a threshold. The bins equal those of the exact minima
    (tests compare with unpruned evaluation).
    """

    def __init__(self, distance: PoseDistance, thresholds, normalise):
        self.distance = distance
        self.thresholds = np.sort(np.asarray(thresholds, dtype=np.float64))
        self.normalise = normalise  # raw distance -> normalised (the reference's order of operations)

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
        level = np.zeros(lower.shape, dtype=np.int8)  # 0 probe, 1 hull (MSD: float32), 2 clusters, 4 exact
        counted = {"hull": 0, "exact": 0}
        if distance.metric == "mpd":
            geometry, K = distance.geometry, distance.K
            single = np.zeros(1, dtype=np.int64)
            projections = {1: (VertexProjections(a, geometry.hull, single, K),
                               VertexProjections(b, geometry.hull, single, K))}
            vertices, starts = geometry.clusters
            projections[2] = (VertexProjections(a, vertices, starts, K), VertexProjections(b, vertices, starts, K))
            stages = (("argmin", 1), ("candidates", 1), ("candidates", 2), ("candidates", 4))
        else:
            hull = np.asarray(distance.geometry.hull, dtype=np.float64)
            hull_T32, scale = np.ascontiguousarray(hull.T.astype(np.float32)), float(np.abs(hull).max())
            stages = (("argmin", 1), ("candidates", 1), ("candidates", 4))

        def evaluate(mask: np.ndarray, depth: int) -> None:
            rows, cols = nonzero_2d(mask & (level < depth))
            if len(rows) == 0:
                return
            if depth == 4:
                values = distance.exact(a, b, rows, cols)
                counted["exact"] += len(rows)
                lower[rows, cols] = upper[rows, cols] = values
            elif distance.metric == "msd":
                low, up = surface_distance_bounds(a.R[rows], a.t[rows], b.R[cols], b.t[cols], hull_T32, scale)
                counted["hull"] += len(rows)
                lower[rows, cols] = np.maximum(lower[rows, cols], low)
                upper[rows, cols] = np.minimum(upper[rows, cols], up)
            else:
                low, up = projective_distance_bounds(*projections[depth], rows, cols)
                counted["hull"] += len(rows)
                lower[rows, cols] = np.maximum(lower[rows, cols], low)
                upper[rows, cols] = np.minimum(upper[rows, cols], up)
            level[rows, cols] = depth

        largest = self.thresholds[-1] * (1 + _MARGIN)
        for stage, depth in stages + (("final", 0),):
            row_low, row_up = lower.min(axis=1), upper.min(axis=1)
            col_low, col_up = lower.min(axis=0), upper.min(axis=0)
            # A minimum is settled when its bounds share a bin (with a margin for rounding).
            open_rows = self._bins(row_low * (1 - _MARGIN)) != self._bins(row_up * (1 + _MARGIN))
            open_cols = self._bins(col_low * (1 - _MARGIN)) != self._bins(col_up * (1 + _MARGIN))
            if stage == "final" or not (open_rows.any() or open_cols.any()):
                break
            # Pairs proven above the largest threshold never decide a bin.
            mask = self.normalise(lower) < largest
            if stage == "argmin":
                best = np.zeros(lower.shape, dtype=bool)
                rows = np.flatnonzero(open_rows)
                best[rows, np.argmin(lower[rows], axis=1)] = True
                cols = np.flatnonzero(open_cols)
                best[np.argmin(lower[:, cols], axis=0), cols] = True
                mask &= best
            else:
                # Pairs that may still hold an open minimum: lower bound below its upper bound.
                mask &= (open_rows[:, None] & (lower < row_up[:, None] * (1 + _MARGIN))) | (
                    open_cols[None, :] & (lower < col_up[None, :] * (1 + _MARGIN)))
            evaluate(mask, depth)
        return Bins(self._bins(lower.min(axis=1)), self._bins(lower.min(axis=0)),
                    PairCounts(bounded=lower.size, **counted))
