"""Point sets of an object model used by the pose distances: all points, hull, probe points."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.spatial import ConvexHull, QhullError


def farthest_point_subset(points: np.ndarray, count: int) -> np.ndarray:
    """Indices of ``count`` well-spread points (greedy farthest-point sampling, deterministic).

    points: (P, 3). Starts from the point farthest from the centroid. Returns (min(count, P),).
    """
    count = min(count, len(points))
    chosen = [int(np.argmax(np.linalg.norm(points - points.mean(axis=0), axis=1)))]
    distance = np.linalg.norm(points - points[chosen[0]], axis=1)
    for _ in range(count - 1):
        chosen.append(int(np.argmax(distance)))
        distance = np.minimum(distance, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return np.asarray(chosen, dtype=np.int64)


#: Vertices of the hull sketch (ModelGeometry.hull_sketch): spread hull vertices, and support planes
#: of the enclosing polytope (at most 2 * planes - 4 vertices).
SKETCH_INNER = 64
SKETCH_PLANES = 64


def _sphere_directions(count: int) -> np.ndarray:
    """``count`` unit vectors spread evenly over the sphere (Fibonacci lattice): (count, 3)."""
    k = np.arange(count) + 0.5
    z = 1 - 2 * k / count
    angle = np.pi * (3 - np.sqrt(5)) * k
    radius = np.sqrt(1 - z * z)
    return np.stack([radius * np.cos(angle), radius * np.sin(angle), z], axis=1)


def _enclosing_polytope(hull: np.ndarray) -> np.ndarray:
    """Vertices of a polytope of ``SKETCH_PLANES`` faces containing the points ``hull`` (H, 3).

    Raises ValueError when the hull of the vertices found does not contain every point (checked
    against its facets, with no tolerance), QhullError when qhull fails (a flat set).
    """
    from scipy.spatial import HalfspaceIntersection

    centre = hull.mean(axis=0)
    local = hull - centre
    extent = float(np.abs(local).max())
    directions = _sphere_directions(SKETCH_PLANES)
    support = (local @ directions.T).max(axis=0) + 1e-6 * extent
    halfspaces = np.concatenate([directions, -support[:, None]], axis=1)  # d . x - h <= 0
    vertices = HalfspaceIntersection(halfspaces, np.zeros(3)).intersections
    vertices = vertices[ConvexHull(vertices).vertices]
    facets = ConvexHull(vertices).equations  # n . x + c <= 0 inside
    if not np.isfinite(vertices).all() or (local @ facets[:, :3].T + facets[:, 3]).max() > 0:
        raise ValueError("the enclosing polytope does not contain the hull")
    return vertices + centre


@dataclass(frozen=True)
class ModelGeometry:
    """The point sets one object contributes to MSD/MPD computations.

    points: (P, 3) the distinct model points (duplicates removed: they cannot change a maximum).
    hull: (H, 3) vertices of their convex hull. MSD is a maximum of a convex function of x,
        so it is attained at one of these; MPD is not convex and uses ``points``.
    probe: (Q, 3) a few spread hull vertices; the maximum over any subset is a lower bound of
        the maximum over all points, which prunes pose pairs cheaply.
    diameter: object diameter in mm (models_info).
    """

    points: np.ndarray
    hull: np.ndarray
    probe: np.ndarray
    diameter: float
    cluster_count: int = 16
    extra: dict = field(default_factory=dict, compare=False)

    @cached_property
    def clusters(self) -> tuple[np.ndarray, np.ndarray]:
        """The points split into compact clusters, each kept as its convex hull's vertices.

        Returns (vertices (V, 3) grouped by cluster, starts (C,) index of each cluster's first
        vertex). Bounds that grow with an object's extent are much tighter per cluster; every
        point lies in the hull of its cluster. Deterministic (seeded k-means).
        """
        from scipy.cluster.vq import kmeans2

        count = int(min(self.cluster_count, max(1, len(self.points) // 64)))
        if count <= 1:
            return self.hull, np.zeros(1, dtype=np.int64)
        _, labels = kmeans2(self.points, count, seed=0, minit="++", iter=20)
        vertices, starts = [], []
        for label in range(count):
            members = self.points[labels == label]
            if len(members) == 0:
                continue
            try:
                members = members[ConvexHull(members).vertices] if len(members) >= 5 else members
            except QhullError:
                pass  # flat cluster: keep all its points
            starts.append(sum(len(v) for v in vertices))
            vertices.append(members)
        return np.concatenate(vertices), np.asarray(starts, dtype=np.int64)

    @cached_property
    def hull_sketch(self) -> tuple[np.ndarray, np.ndarray]:
        """Two small vertex sets that bound the hull: (inner (S, 3), outer (O, 3)).

        inner: ``SKETCH_INNER`` spread hull vertices (model points: a maximum over them is a lower
        bound of one over all points). outer: the vertices of a polytope that contains every
        point, cut by ``SKETCH_PLANES`` support planes (each moved out by a millionth of the
        extent), kept only when the hull of those vertices is checked to contain every hull vertex.
        MPD's first bounds (:class:`~bopdist_eval.metrics.pose_distances.NearestBins`) use them
        instead of the hull's hundreds or thousands of vertices. Both are the hull itself when
        it has at most SKETCH_INNER + 2 SKETCH_PLANES vertices; outer is the hull when qhull
        cannot build the polytope or it fails its check (a flat model gets a thin slab around it).
        """
        hull = self.hull
        if len(hull) <= SKETCH_INNER + 2 * SKETCH_PLANES:
            return hull, hull
        inner = hull[np.sort(farthest_point_subset(hull, SKETCH_INNER))]
        try:
            outer = _enclosing_polytope(hull)
        except (QhullError, ValueError):
            return inner, hull
        return inner, outer

    @classmethod
    def from_points(cls, points: np.ndarray, diameter: float, probe_count: int = 16) -> "ModelGeometry":
        unique = np.unique(np.asarray(points, dtype=np.float64).reshape(-1, 3), axis=0)
        try:
            hull = unique[ConvexHull(unique).vertices] if len(unique) >= 4 else unique
        except QhullError:
            # Degenerate (flat or collinear) point sets: every point is kept, still exact.
            hull = unique
        probe = hull[farthest_point_subset(hull, probe_count)]
        return cls(points=unique, hull=hull, probe=probe, diameter=float(diameter))
