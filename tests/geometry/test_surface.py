"""Area-uniform surface samples: the fixed sample of sample_surface and the fresh draws of SurfaceSampler."""

from __future__ import annotations

import numpy as np
import pytest

from bopdist_eval.geometry.surface import SurfaceSampler, sample_surface

# Two triangles in the plane z = 0: areas 0.5 (x + y <= 1) and 1.5 (the one beside it, x from 2 to 5).
VERTICES = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [5, 0, 0], [2, 1, 0]], dtype=np.float64)
FACES = np.array([[0, 1, 2], [3, 4, 5]])


def _inside_triangles(points):
    first = (points[:, 0] >= -1e-12) & (points[:, 1] >= -1e-12) & (points[:, 0] + points[:, 1] <= 1 + 1e-12)
    x = points[:, 0] - 2.0
    second = (x >= -1e-12) & (points[:, 1] >= -1e-12) & (x / 3.0 + points[:, 1] <= 1 + 1e-12)
    return first, second


def test_sampler_draws_area_uniform_points_on_the_faces_and_new_ones_each_call():
    sampler = SurfaceSampler(VERTICES, FACES)
    rng = np.random.default_rng(3)
    points = sampler.sample(40000, rng)
    assert points.shape == (40000, 3) and np.all(points[:, 2] == 0)
    first, second = _inside_triangles(points)
    assert np.all(first ^ second)
    # Faces in proportion to their area (0.5 : 1.5), 5 sigma ~ 0.011; uniform inside a face (mean = centroid).
    assert abs(first.mean() - 0.25) < 0.011
    np.testing.assert_allclose(points[first, :2].mean(0), [1 / 3, 1 / 3], atol=0.01)
    np.testing.assert_allclose(points[second, :2].mean(0), [3.0, 1 / 3], atol=0.02)
    again = sampler.sample(40000, rng)
    assert not np.any(np.all(again[:100, None] == points[None], axis=2))  # fresh points, not a pool
    # Deterministic for a generator's state.
    np.testing.assert_array_equal(SurfaceSampler(VERTICES, FACES).sample(40000, np.random.default_rng(3)), points)


def test_fixed_sample_is_unchanged_and_degenerate_meshes_are_refused():
    # The values sample_surface gave before SurfaceSampler shared its code (every earlier run's points).
    np.testing.assert_allclose(sample_surface(VERTICES, FACES, 3, np.random.default_rng(0))[0],
                               [[2.15171254, 0.07798901, 0.0], [2.73183215, 0.65787092, 0.0],
                                [0.43601266, 0.51936976, 0.0]], rtol=0, atol=1e-8)
    points, normals, area = sample_surface(VERTICES, FACES, 1000, np.random.default_rng(0))
    assert area == pytest.approx(2.0)
    np.testing.assert_allclose(np.abs(normals[:, 2]), 1.0)
    assert np.all(np.logical_or(*_inside_triangles(points)))
    flat = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], dtype=np.float64)
    for call in (lambda: sample_surface(flat, [[0, 1, 2]], 5, np.random.default_rng(0)),
                 lambda: SurfaceSampler(flat, [[0, 1, 2]])):
        with pytest.raises(ValueError, match="no face with a positive area"):
            call()


def test_sampler_never_draws_a_face_without_area():
    # Zero-area faces first, between the two triangles and last (a draw at the very end of the cumulative
    # areas must not land on the last, empty face).
    vertices = np.vstack([VERTICES, [[9, 9, 9]]])
    faces = np.array([[6, 6, 6], [0, 1, 2], [0, 0, 1], [3, 4, 5], [6, 6, 6]])
    sampler = SurfaceSampler(vertices, faces)
    points = sampler.sample(20000, np.random.default_rng(1))
    assert np.all(np.logical_or(*_inside_triangles(points)))
    assert np.all(points[:, 2] == 0)
