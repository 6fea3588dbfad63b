"""Area-uniform point samples of a triangle mesh, with face normals."""

from __future__ import annotations

import numpy as np


def sample_surface(vertices: np.ndarray, faces: np.ndarray, count: int,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
    """Area-uniform points on a triangle mesh with their face normals.

    vertices (V, 3), faces (F, 3). Faces are drawn with probability proportional to their area,
    positions uniformly inside the face. Returns (points (count, 3), normals (count, 3) unit,
    total area mm²). The normals follow the face winding (outward for BOP models).
    """
    corners, cross, doubled = _faces(vertices, faces)
    face = rng.choice(len(corners), size=count, p=doubled / doubled.sum())
    points = _inside(corners[face], rng)
    normals = cross[face] / doubled[face, None]
    return points, normals, float(doubled.sum() / 2.0)


class SurfaceSampler:
    """Fresh area-uniform points on one triangle mesh at every call (the face areas computed once).

    For draws repeated many times (a training run's negatives at every step), where a fixed pool of
    points would be a set a network can learn by heart. ``sample(count, rng)`` -> (count, 3) float64.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.corners, _, doubled = _faces(vertices, faces)
        self.cumulative = np.cumsum(doubled)
        # A draw rounded up to the total area lands past the end: it goes to the last face with area.
        self.last = int(np.flatnonzero(doubled > 0)[-1])

    def sample(self, count: int, rng: np.random.Generator) -> np.ndarray:
        drawn = rng.random(count) * self.cumulative[-1]
        face = np.minimum(np.searchsorted(self.cumulative, drawn, side="right"), self.last)
        return _inside(self.corners[face], rng)


def _faces(vertices, faces):
    """(corners (F, 3, 3), cross (F, 3), doubled areas (F,)) of a mesh; ValueError without area."""
    corners = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    doubled = np.linalg.norm(cross, axis=1)
    if not np.any(doubled > 0):
        raise ValueError("the mesh has no face with a positive area")
    return corners, cross, doubled


def _inside(corners: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One uniform point inside each triangle of corners (N, 3, 3)."""
    first, second = rng.random((2, len(corners)))
    root = np.sqrt(first)
    weights = np.stack([1.0 - root, root * (1.0 - second), root * second], axis=1)
    return np.einsum("nk,nki->ni", weights, corners)
