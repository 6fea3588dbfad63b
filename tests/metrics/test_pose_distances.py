import numpy as np
import pytest

from bopdist_eval.geometry.model_geometry import ModelGeometry
from bopdist_eval.geometry.rotations import random_rotations, rotation_vector_to_matrix
from bopdist_eval.metrics import kernels
from bopdist_eval.metrics.pose_distances import (NearestBins, Normalise, PairCounts, PoseDistance, PoseSet,
                                                 VertexProjections, max_projective_distance, max_surface_distance,
                                                 pair_minima, projective_distance_bounds, sketch_distance_bounds,
                                                 surface_distance_bounds, threshold_bins)

K = np.array([[1075.0, 0.0, 360.0], [0.0, 1073.0, 270.0], [0.0, 0.0, 1.0]])


def brute_msd(R_a, t_a, R_b, t_b, points):
    return max(np.linalg.norm((R_a @ x + t_a) - (R_b @ x + t_b)) for x in points)


def brute_mpd(R_a, t_a, R_b, t_b, points, K):
    def proj(y):
        h = K @ y
        return h[:2] / h[2]
    return max(np.linalg.norm(proj(R_a @ x + t_a) - proj(R_b @ x + t_b)) for x in points)


@pytest.fixture
def cloud():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(400, 3)) * [30.0, 20.0, 10.0]
    return ModelGeometry.from_points(points, diameter=80.0)


def random_poses(rng, count, spread=0.3, center=(0.0, 0.0, 800.0)):
    R = rotation_vector_to_matrix(rng.normal(size=(count, 3)) * spread)
    t = np.asarray(center) + rng.normal(size=(count, 3)) * 15.0
    return PoseSet(R, t)


def test_msd_and_mpd_match_brute_force(cloud):
    rng = np.random.default_rng(1)
    a, b = random_poses(rng, 5), random_poses(rng, 5)
    msd = max_surface_distance(a.R, a.t, b.R, b.t, cloud.points)
    mpd = max_projective_distance(a.R, a.t, b.R, b.t, cloud.points, K)
    for k in range(5):
        assert msd[k] == pytest.approx(brute_msd(a.R[k], a.t[k], b.R[k], b.t[k], cloud.points), rel=1e-12)
        assert mpd[k] == pytest.approx(brute_mpd(a.R[k], a.t[k], b.R[k], b.t[k], cloud.points, K), rel=1e-12)


def test_msd_on_hull_equals_msd_on_all_points(cloud):
    rng = np.random.default_rng(2)
    a, b = random_poses(rng, 50, spread=2.0), random_poses(rng, 50, spread=2.0)
    on_all = max_surface_distance(a.R, a.t, b.R, b.t, cloud.points)
    on_hull = max_surface_distance(a.R, a.t, b.R, b.t, cloud.hull)
    assert len(cloud.hull) < len(cloud.points)
    np.testing.assert_allclose(on_hull, on_all, rtol=1e-13)


def test_identical_poses_are_at_distance_zero(cloud):
    R = random_rotations(3, np.random.default_rng(3))
    t = np.array([[0.0, 0.0, 700.0]] * 3)
    assert np.all(max_surface_distance(R, t, R, t, cloud.points) == 0.0)
    assert np.all(max_projective_distance(R, t, R, t, cloud.points, K) == 0.0)


def test_lower_bound_never_exceeds_the_distance(cloud):
    rng = np.random.default_rng(4)
    a, b = random_poses(rng, 20, spread=1.0), random_poses(rng, 30, spread=1.0)
    for metric in ("msd", "mpd"):
        distance = PoseDistance(metric, cloud, K)
        assert np.all(distance.lower_bound(a, b) <= distance.matrix(a, b) * (1 + 1e-12))


@pytest.mark.parametrize("metric", ["msd", "mpd"])
def test_pruned_minima_equal_the_unpruned_ones(cloud, metric):
    rng = np.random.default_rng(5)
    a, b = random_poses(rng, 40, spread=0.6), random_poses(rng, 60, spread=0.6)
    distance = PoseDistance(metric, cloud, K)
    full = distance.matrix(a, b)
    cutoff = float(np.quantile(full, 0.3))
    groups = rng.integers(0, 4, size=len(b))
    pruned, _ = PoseDistance(metric, cloud, K).pruned_matrix(a, b, cutoff, column_groups=groups, column_min=True)
    assert np.all(pruned >= full * (1 - 1e-12))
    for g in range(4):
        true_min = full[:, groups == g].min(axis=1)
        got = pruned[:, groups == g].min(axis=1)
        below = true_min < cutoff
        np.testing.assert_array_equal(got[below], true_min[below])
        assert np.all(got[~below] >= cutoff)
    col_true, col_got = full.min(axis=0), pruned.min(axis=0)
    below = col_true < cutoff
    np.testing.assert_array_equal(col_got[below], col_true[below])
    assert np.all(col_got[~below] >= cutoff)


@pytest.mark.parametrize("metric", ["msd", "mpd"])
def test_pair_minima_equal_the_exact_minima_per_segment(cloud, metric):
    """Many small (estimates x GT poses) problems at once, each with its own camera: every segment's
    minimum below the cutoff is the exact one (the unpruned distance of its pairs), the others are
    >= cutoff; an absurd pose (t ~ 1e200) is just far, and an empty segment is inf."""
    rng = np.random.default_rng(7)
    a, b = random_poses(rng, 30, spread=0.6), random_poses(rng, 45, spread=0.6)
    a.t[3] = [1e200, 0.0, 1e200]
    cameras = np.stack([K * [[1 + 0.05 * i], [1 - 0.03 * i], [1]] for i in range(5)])  # one per "image"
    image_of_a, image_of_b = rng.integers(0, 5, len(a)), rng.integers(0, 5, len(b))
    rows, cols = np.nonzero(image_of_a[:, None] == image_of_b[None, :])
    groups = rng.integers(0, 3, len(b))
    segments = rows * 3 + groups[cols]
    count = len(a) * 3 + 1  # the last segment has no pair
    K_a, K_b = cameras[image_of_a], cameras[image_of_b]
    exact = (max_surface_distance(a.R[rows], a.t[rows], b.R[cols], b.t[cols], cloud.hull) if metric == "msd"
             else max_projective_distance(a.R[rows], a.t[rows], b.R[cols], b.t[cols], cloud.points, K_a[rows]))
    true_min = np.full(count, np.inf)
    np.minimum.at(true_min, segments, exact)
    cutoff = float(np.quantile(exact, 0.3))
    got, pairs = pair_minima(metric, cloud, a, b, rows, cols, segments, count, cutoff, K_a, K_b)
    below = true_min < cutoff
    assert 10 < below.sum() < count - 10
    np.testing.assert_array_equal(got[below], true_min[below])
    assert np.all(got[~below] >= cutoff) and np.isinf(got[-1])
    assert pairs.bounded == len(rows) and below.sum() <= pairs.exact < len(rows)
    if metric == "mpd":  # MPD without the cameras, or with a pair whose poses' cameras differ, is refused
        with pytest.raises(ValueError, match="camera"):
            pair_minima(metric, cloud, a, b, rows, cols, segments, count, cutoff)
        with pytest.raises(ValueError, match="different cameras"):
            pair_minima(metric, cloud, a, b, rows, cols, segments, count, cutoff, K_a, cameras[(image_of_b + 1) % 5])


def test_pruning_skips_far_pairs(cloud):
    rng = np.random.default_rng(6)
    near = random_poses(rng, 10, spread=0.05)
    far = random_poses(rng, 10, spread=0.05, center=(400.0, 0.0, 800.0))
    distance = PoseDistance("msd", cloud)
    matrix, pairs = distance.pruned_matrix(near, far, cutoff=40.0)
    assert np.all(np.isinf(matrix)) and pairs == PairCounts(bounded=100, hull=0, exact=0)
    # Pairs near each other are evaluated exactly, and counted.
    matrix, pairs = distance.pruned_matrix(near, near, cutoff=40.0)
    assert np.isfinite(matrix.min(axis=1)).all() and pairs.bounded == 100 and 10 <= pairs.exact <= 100


def _projected_pairs(geometry, a, b, vertices, starts, rows, cols):
    proj_a = VertexProjections(a, vertices, starts, K)
    proj_b = VertexProjections(b, vertices, starts, K)
    return projective_distance_bounds(proj_a, proj_b, rows, cols)


@pytest.mark.parametrize("level", ["hull", "clusters"])
@pytest.mark.parametrize("spread, depth", [(0.02, 800.0), (0.3, 800.0), (0.05, 150.0)])
def test_projective_bounds_sandwich_the_mpd_over_all_points(level, spread, depth):
    rng = np.random.default_rng(7)
    points = rng.normal(size=(3000, 3)) * [40.0, 25.0, 15.0]
    geometry = ModelGeometry.from_points(points, diameter=160.0)
    if level == "hull":
        vertices, starts = geometry.hull, np.zeros(1, dtype=np.int64)
    else:
        vertices, starts = geometry.clusters
        assert len(starts) > 1
    base = random_poses(rng, 1, spread=2.0, center=(30.0, -20.0, depth))
    noise = rotation_vector_to_matrix(rng.normal(size=(300, 3)) * spread)
    a = PoseSet(np.repeat(base.R, 300, axis=0), np.repeat(base.t, 300, axis=0))
    b = PoseSet(noise @ a.R, a.t + rng.normal(size=(300, 3)) * 3.0)
    rows = cols = np.arange(300)
    lower, upper = _projected_pairs(geometry, a, b, vertices, starts, rows, cols)
    exact = max_projective_distance(a.R, a.t, b.R, b.t, geometry.points, K)
    assert np.all(lower <= exact) and np.all(exact <= upper)
    # Useful, not just valid (at T-LESS distances): the cluster bounds are within ~10 %.
    assert np.all(lower >= exact * 0.95)
    if depth > 500:
        slack = 1.1 if level == "clusters" else 1.6
        assert np.all(upper <= exact * slack + 0.5)


def test_vertex_projections_refuse_pose_indices_outside_the_set():
    # The compiled projection reads without bounds checks: an index past the set must not reach it.
    rng = np.random.default_rng(9)
    geometry = ModelGeometry.from_points(rng.normal(size=(200, 3)) * 30.0, diameter=150.0)
    poses = random_poses(rng, 4, spread=2.0, center=(0.0, 0.0, 800.0))
    projections = VertexProjections(poses, geometry.hull, np.zeros(1, dtype=np.int64), K)
    for bad in ([4], [0, -1], [2, 7]):
        with pytest.raises(IndexError, match="outside 0..3"):
            projections.ensure(np.array(bad))
    with pytest.raises(TypeError, match="integers"):
        projections.ensure(np.array([True, False, True, False]))  # a mask is not a list of poses
    assert projections.used == 0
    projections.ensure(np.array([3, 0, 3]))
    assert projections.used == 2 and sorted(projections.slot[[0, 3]]) == [0, 1]
    projections.ensure([])  # no poses: nothing to do
    assert projections.used == 2
    with pytest.raises(ValueError, match="1-D"):
        projections.ensure(np.array([[0, 1]]))
    # Pairs of two lengths, masks or fractions as pose indices, or projections of other vertices,
    # clusters or cameras are refused before the compiled bounds.
    with pytest.raises(ValueError, match="one length"):
        projective_distance_bounds(projections, projections, [0, 1], [0])
    with pytest.raises(TypeError, match="rows must be integers"):
        projective_distance_bounds(projections, projections, np.array([True, False]), [0, 1])
    with pytest.raises(TypeError, match="cols must be integers"):
        projective_distance_bounds(projections, projections, [0], [0.9])
    hull = geometry.hull
    split = np.array([0, len(hull) // 2], dtype=np.int64)
    others = {"fewer vertices": VertexProjections(poses, hull[:-1], np.zeros(1, dtype=np.int64), K),
              "the vertices reversed": VertexProjections(poses, hull[::-1].copy(), np.zeros(1, dtype=np.int64), K),
              "other clusters": VertexProjections(poses, hull, split, K),
              "another camera": VertexProjections(poses, hull, np.zeros(1, dtype=np.int64), K * [[1.1], [1.0], [1.0]])}
    for other in others.values():
        with pytest.raises(ValueError, match="same vertices, clusters and camera"):
            projective_distance_bounds(projections, other, [0], [0])
    # An equal copy of the vertices is the same geometry: a pose against itself is 0 px apart (the
    # upper bound only widened by its float32 rounding allowance; the reversed vertices give ~200 px).
    copy = VertexProjections(poses, hull.copy(), np.zeros(1, dtype=np.int64), K)
    lower, upper = projective_distance_bounds(projections, copy, [0, 2], [0, 2])
    assert np.all(lower == 0.0) and np.all(upper < 0.05)


def test_projective_bounds_are_infinite_behind_the_camera():
    rng = np.random.default_rng(8)
    geometry = ModelGeometry.from_points(rng.normal(size=(500, 3)) * 30.0, diameter=150.0)
    # The object straddles the camera plane: some vertices have negative depth.
    a = PoseSet(np.eye(3)[None], np.array([[0.0, 0.0, 20.0]]))
    b = PoseSet(np.eye(3)[None], np.array([[1.0, 0.0, 20.0]]))
    lower, upper = _projected_pairs(geometry, a, b, geometry.hull, np.zeros(1, dtype=np.int64),
                                    np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64))
    assert np.isinf(upper[0]) and lower[0] == 0.0


def test_projective_bounds_of_a_vertex_exactly_at_depth_zero_are_no_bounds():
    # A vertex on the camera plane (depth 0, its pixel 0 / 0 for a vertex on the optical axis): the
    # kernels' reductions never see the NaN, and the pair has no bounds (0, inf), not NaN ones.
    points = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 5.0], [0.0, 10.0, 5.0], [0.0, 0.0, 10.0], [5.0, 5.0, 5.0]])
    geometry = ModelGeometry.from_points(points, diameter=20.0)
    camera = np.array([[1000.0, 0.0, 0.0], [0.0, 1000.0, 0.0], [0.0, 0.0, 1.0]])  # principal point 0: u = 0 / 0
    a = PoseSet(np.eye(3)[None], np.zeros((1, 3)))
    b = PoseSet(np.eye(3)[None], np.array([[1.0, 0.0, 500.0]]))
    zero = np.zeros(1, dtype=np.int64)
    for first, second in ((a, b), (b, a)):
        proj_a = VertexProjections(first, geometry.hull, zero, camera)
        proj_b = VertexProjections(second, geometry.hull, zero, camera)
        lower, upper = projective_distance_bounds(proj_a, proj_b, zero, zero)
        assert lower[0] == 0.0 and upper[0] == np.inf
        assert np.isinf(proj_a.pixel_error[0]) or np.isinf(proj_b.pixel_error[0])


def test_surface_bounds_sandwich_the_msd():
    rng = np.random.default_rng(11)
    geometry = ModelGeometry.from_points(rng.normal(size=(3000, 3)) * [40.0, 25.0, 15.0], diameter=160.0)
    hull = geometry.hull
    hull_T32, scale = np.ascontiguousarray(hull.T.astype(np.float32)), float(np.abs(hull).max())
    a = random_poses(rng, 400, spread=1.0)
    noise = rotation_vector_to_matrix(rng.normal(size=(400, 3)) * np.repeat([1e-4, 0.02, 0.5, 3.0], 100)[:, None])
    b = PoseSet(noise @ a.R, a.t + rng.normal(size=(400, 3)) * np.repeat([1e-3, 1.0, 10.0, 100.0], 100)[:, None])
    lower, upper = surface_distance_bounds(a.R, a.t, b.R, b.t, hull_T32, scale)
    exact = max_surface_distance(a.R, a.t, b.R, b.t, hull)
    assert np.all(lower <= exact) and np.all(exact <= upper)
    np.testing.assert_allclose(lower, exact, rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(upper, exact, rtol=1e-5, atol=1e-3)
    # Beyond float32's safe range, a NaN pose, identical poses: (0, inf), (0, inf), (0, tiny).
    t_b = b.t[:3].copy()
    t_b[0], t_b[1] = [0.0, 0.0, 1e300], [np.nan, 0.0, 0.0]
    t_b[2] = a.t[2]
    R_b = b.R[:3].copy()
    R_b[2] = a.R[2]
    lower, upper = surface_distance_bounds(a.R[:3], a.t[:3], R_b, t_b, hull_T32, scale)
    assert list(lower) == [0.0, 0.0, 0.0] and np.isinf(upper[:2]).all() and upper[2] < 1e-6


def test_mpd_with_a_camera_per_pair_and_without_finite_projections():
    rng = np.random.default_rng(12)
    geometry = ModelGeometry.from_points(rng.normal(size=(300, 3)) * 30.0, diameter=150.0)
    a, b = random_poses(rng, 20), random_poses(rng, 20)
    cameras = np.repeat(K[None], 20, axis=0)
    cameras[::2, 0, 0] *= 1.5  # a different focal length for every other pair
    per_pair = max_projective_distance(a.R, a.t, b.R, b.t, geometry.points, cameras)
    for k in range(20):
        one = max_projective_distance(a.R[k:k + 1], a.t[k:k + 1], b.R[k:k + 1], b.t[k:k + 1], geometry.points,
                                      cameras[k])
        assert per_pair[k] == one[0]
        assert per_pair[k] == pytest.approx(brute_mpd(a.R[k], a.t[k], b.R[k], b.t[k], geometry.points, cameras[k]),
                                            rel=1e-12)
    # A point at depth 0, a NaN pose, an overflowing one: infinitely far, never NaN.
    t_a = a.t[:3].copy()
    t_a[0] = [0.0, 0.0, -geometry.points[0] @ a.R[0][2]]  # point 0 exactly on the camera plane
    t_a[1, 0], t_a[2] = np.nan, [1e308, 1e308, 1e308]
    far = max_projective_distance(a.R[:3], t_a, b.R[:3], b.t[:3], geometry.points, K)
    assert not np.isnan(far).any() and far[0] > 1e6 and np.isinf(far[1:]).all()


def test_clusters_cover_every_point():
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(9)
    geometry = ModelGeometry.from_points(rng.normal(size=(4000, 3)) * [40.0, 25.0, 15.0], diameter=160.0)
    vertices, starts = geometry.clusters
    assert 1 < len(starts) <= geometry.cluster_count
    # Every point lies in the hull of some cluster (its own): the union of the hulls covers all.
    bounds = list(starts) + [len(vertices)]
    inside = np.zeros(len(geometry.points), dtype=bool)
    for begin, end in zip(bounds[:-1], bounds[1:]):
        inside |= Delaunay(vertices[begin:end]).find_simplex(geometry.points, tol=1e-9) >= 0
    assert inside.all()
    # Cluster vertices are model points.
    assert len(np.unique(np.concatenate([geometry.points, vertices]), axis=0)) == len(geometry.points)


def _copies_about_z(pose: PoseSet, count: int) -> PoseSet:
    """``count`` copies of one pose turned about the model's z axis (a discretised continuous symmetry)."""
    angles = np.linspace(0, 2 * np.pi, count, endpoint=False)
    sym = rotation_vector_to_matrix(np.stack([np.zeros(count), np.zeros(count), angles], axis=1))
    return PoseSet(pose.R @ sym, np.repeat(pose.t, count, axis=0))


def _bop_thresholds(metric: str, geometry: ModelGeometry):
    """The BOP'19 thresholds of ``metric`` and the normalisation of raw distances (720 px wide images)."""
    if metric == "msd":
        return np.arange(0.05, 0.51, 0.05), Normalise(geometry.diameter, divide=True)
    return np.arange(5, 51, 5) * (640 / 720), Normalise(1.0)


def _model_points(rng, shape: str, count: int) -> np.ndarray:
    """A cloud (a hull of ~100 vertices: the MPD bounds use the hull itself) or the surface of an
    ellipsoid (every point a hull vertex: the MPD bounds use the hull sketch)."""
    points = rng.normal(size=(count, 3))
    if shape == "surface":
        points *= 2 / np.linalg.norm(points, axis=1, keepdims=True)  # about the extent of the cloud
    return points * [40.0, 25.0, 15.0]


@pytest.mark.parametrize("shape", ["cloud", "surface"])
@pytest.mark.parametrize("metric", ["msd", "mpd"])
def test_nearest_bins_equal_the_bins_of_the_exact_minima(metric, shape):
    rng = np.random.default_rng(10)
    geometry = ModelGeometry.from_points(_model_points(rng, shape, 2000), diameter=160.0)
    assert (len(geometry.hull_sketch[1]) < len(geometry.hull)) == (shape == "surface")
    # GT set: copies about z (like a continuous symmetry); predictions: noisy copies + outliers.
    gt_set = _copies_about_z(random_poses(rng, 1, spread=2.0), 60)
    pick = rng.integers(60, size=40)
    pred_R = rotation_vector_to_matrix(rng.normal(size=(40, 3)) * 0.06) @ gt_set.R[pick]
    pred_t = gt_set.t[pick] + rng.normal(size=(40, 3)) * [4.0, 4.0, 12.0]
    pred_R[:8] = random_rotations(8, rng)
    predictions = PoseSet(pred_R, pred_t)
    thresholds, normalise = _bop_thresholds(metric, geometry)
    distance = PoseDistance(metric, geometry, K)
    rows, cols, pairs = NearestBins(distance, thresholds, normalise)(predictions, gt_set)
    full = PoseDistance(metric, geometry, K).matrix(predictions, gt_set)
    np.testing.assert_array_equal(rows, threshold_bins(normalise(full.min(axis=1)), thresholds))
    np.testing.assert_array_equal(cols, threshold_bins(normalise(full.min(axis=0)), thresholds))
    # The answer is spread over several bins, and pruning did skip most exact evaluations.
    assert len(np.unique(rows)) > 3 and pairs.exact < 0.5 * full.size
    assert pairs.bounded == full.size and 0 < pairs.hull <= (3 if metric == "mpd" else 2) * full.size
    # The counts are the call's own: a second call on the same PoseDistance counts the same.
    assert NearestBins(distance, thresholds, normalise)(predictions, gt_set).pairs == pairs


# ---------------------------------------------------------------------------------------------
# Absurd but finite poses (a submission row with |t| ~ 1e20 .. 1e308): the bounds stay valid, so
# pruned evaluation equals unpruned evaluation, and such a pose never changes the other poses' minima.

ABSURD_T = [(1e20, 0.0, 800.0), (0.0, 0.0, 1e20), (1e300, -1e300, 800.0), (0.0, 0.0, 1e306),
            (1.7976931348623157e308, -1.7976931348623157e308, 1.7976931348623157e308), (4e38, 0.0, 800.0),
            (-3e15, 2e15, 700.0)]


def _with_absurd_rows(rng, poses: PoseSet, count: int) -> PoseSet:
    """poses plus ``count`` rows with absurd t (and a rotation at the edge of the reader's 1e-3 tolerance)."""
    picks = rng.integers(len(ABSURD_T), size=count)
    R = random_rotations(count, rng) * (1 + 4e-4)
    t = np.array([ABSURD_T[k] for k in picks])
    order = rng.permutation(len(poses) + count)
    return PoseSet(np.concatenate([poses.R, R])[order], np.concatenate([poses.t, t])[order])


@pytest.mark.parametrize("metric", ["msd", "mpd"])
def test_absurd_translations_keep_pruning_exact(cloud, metric):
    rng = np.random.default_rng(11)
    with np.errstate(over="raise", invalid="raise", divide="raise"):  # no float warning reaches a user either
        for trial in range(4):
            a = _with_absurd_rows(rng, random_poses(rng, 30, spread=0.6), 6)
            b = random_poses(rng, 40, spread=0.6) if trial % 2 else _with_absurd_rows(rng, random_poses(rng, 40), 3)
            full = PoseDistance(metric, cloud, K).matrix(a, b)
            assert not np.isnan(full).any()
            bound = PoseDistance(metric, cloud, K).lower_bound(a, b)
            assert np.all(bound <= full) and not np.isnan(bound).any()
            cutoff = float(np.quantile(full[np.isfinite(full)], 0.3))
            groups = rng.integers(0, 4, size=len(b))
            pruned, _ = PoseDistance(metric, cloud, K).pruned_matrix(a, b, cutoff, column_groups=groups, column_min=True)
            for g in range(4):
                true_min, got = full[:, groups == g].min(axis=1), pruned[:, groups == g].min(axis=1)
                below = true_min < cutoff
                np.testing.assert_array_equal(got[below], true_min[below])
                assert np.all(got[~below] >= cutoff)
            col_true, col_got = full.min(axis=0), pruned.min(axis=0)
            below = col_true < cutoff
            np.testing.assert_array_equal(col_got[below], col_true[below])


@pytest.mark.parametrize("shape", ["cloud", "surface"])
@pytest.mark.parametrize("metric", ["msd", "mpd"])
def test_absurd_predictions_do_not_change_the_nearest_bins_of_the_others(metric, shape):
    rng = np.random.default_rng(12)
    geometry = ModelGeometry.from_points(_model_points(rng, shape, 1500), diameter=160.0)
    gt_set = _copies_about_z(random_poses(rng, 1, spread=2.0), 24)
    pick = rng.integers(24, size=30)
    sane = PoseSet(rotation_vector_to_matrix(rng.normal(size=(30, 3)) * 0.05) @ gt_set.R[pick],
                   gt_set.t[pick] + rng.normal(size=(30, 3)) * [4.0, 4.0, 12.0])
    predictions = _with_absurd_rows(rng, sane, 8)
    thresholds, normalise = _bop_thresholds(metric, geometry)
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        rows, cols, _ = NearestBins(PoseDistance(metric, geometry, K), thresholds, normalise)(predictions, gt_set)
        full = PoseDistance(metric, geometry, K).matrix(predictions, gt_set)
        sane_cols = NearestBins(PoseDistance(metric, geometry, K), thresholds, normalise)(sane, gt_set).cols
    np.testing.assert_array_equal(rows, threshold_bins(normalise(full.min(axis=1)), thresholds))
    np.testing.assert_array_equal(cols, threshold_bins(normalise(full.min(axis=0)), thresholds))
    # The absurd rows are in no bin, and the GT poses' bins are those without them.
    absurd = np.abs(predictions.t).max(axis=1) > 1e10
    assert np.all(rows[absurd] == len(thresholds))
    np.testing.assert_array_equal(cols, sane_cols)
    assert len(np.unique(cols)) > 1


def test_a_far_pose_below_the_float32_limit_weakens_only_its_own_bounds(cloud):
    # |t| = 1e10 mm stays on the float32 path; its rounding allowance is its own (per pair) and the
    # centring is robust to it (median), so the other pairs' bounds are those computed without it.
    rng = np.random.default_rng(13)
    a, b = random_poses(rng, 20, spread=0.6), random_poses(rng, 25, spread=0.6)
    far = PoseSet(np.concatenate([a.R, np.eye(3)[None]]), np.concatenate([a.t, [[1e10, 0.0, 800.0]]]))
    distance = PoseDistance("msd", cloud, K)
    with_far, without = distance.lower_bound(far, b), distance.lower_bound(a, b)
    full = distance.matrix(far, b)
    assert np.all(with_far <= full)
    # The same (median) centre for the 20 sane poses up to its float32 rounding: bounds agree to a few um.
    np.testing.assert_allclose(with_far[:-1], without, atol=0.05)
    assert np.median(without) > 1.0  # and they do prune (not all 0)


def test_two_live_projections_of_one_arena_name_do_not_share_rows():
    rng = np.random.default_rng(13)
    geometry = ModelGeometry.from_points(rng.normal(size=(300, 3)) * 30.0, diameter=150.0)
    zero = np.zeros(1, dtype=np.int64)
    a, b = random_poses(rng, 4), random_poses(rng, 4, center=(50.0, 0.0, 900.0))
    first = VertexProjections(a, geometry.hull, zero, K, arena="test")
    first.ensure(np.arange(4))
    before = first.pixels.copy()
    second = VertexProjections(b, geometry.hull, zero, K, arena="test")  # while the first lives
    second.ensure(np.arange(4))
    assert np.array_equal(first.pixels, before) and not np.shares_memory(first.pixels, second.pixels)
    del first, second
    third = VertexProjections(a, geometry.hull, zero, K, arena="test")  # the buffer is free again
    third.ensure(np.arange(4))
    assert np.array_equal(third.pixels, before)


# ---------------------------------------------------------------------------------------------
# NearestBins' stage loop (compiled) against the numpy expressions it replaces, with inf and NaN.

def _numpy_open(lower, upper, normalise, thresholds, margin):
    bins = lambda raw: threshold_bins(normalise(raw), thresholds)  # noqa: E731
    row_up, col_up = upper.min(axis=1), upper.min(axis=0)
    open_rows = bins(lower.min(axis=1) * (1 - margin)) != bins(row_up * (1 + margin))
    open_cols = bins(lower.min(axis=0) * (1 - margin)) != bins(col_up * (1 + margin))
    return row_up, col_up, open_rows, open_cols


def _numpy_stage(lower, level, depth, argmin, open_rows, open_cols, row_up, col_up, normalise, largest, margin):
    mask = normalise(lower) < largest
    if argmin:
        best = np.zeros(lower.shape, dtype=bool)
        rows = np.flatnonzero(open_rows)
        best[rows, np.argmin(lower[rows], axis=1)] = True
        cols = np.flatnonzero(open_cols)
        best[np.argmin(lower[:, cols], axis=0), cols] = True
        mask &= best
    else:
        mask &= (open_rows[:, None] & (lower < row_up[:, None] * (1 + margin))) | (
            open_cols[None, :] & (lower < col_up[None, :] * (1 + margin)))
    return np.nonzero(mask & (level < depth))


@pytest.mark.parametrize("divide", [False, True])
def test_stage_kernels_follow_the_numpy_expressions(divide):
    rng = np.random.default_rng(21)
    thresholds = np.arange(5, 51, 5) * (0.1 if divide else 1.0)
    normalise = Normalise(7.0 if divide else 0.9, divide)
    margin, largest = 1e-9, thresholds[-1] * (1 + 1e-9)
    with np.errstate(invalid="ignore"):
        for trial in range(60):
            n, m = rng.integers(1, 12, size=2)
            lower = rng.uniform(0, 80, size=(n, m)) * (0.1 * 7 if divide else 1.0)
            lower[rng.random((n, m)) < 0.1] = np.inf
            if trial % 3 == 0:
                lower[rng.random((n, m)) < 0.1] = np.nan
            if trial % 5 == 0:
                lower[:, 0] = lower[0, 0]  # ties: numpy's argmin takes the first
            upper = lower + rng.choice([0.0, 0.5, 3.0, np.inf], size=(n, m))
            level = rng.integers(0, 3, size=(n, m)).astype(np.int8)
            row_up, col_up = np.empty(n), np.empty(m)
            open_rows, open_cols = np.empty(n, dtype=bool), np.empty(m, dtype=bool)
            any_open = kernels.open_minima(lower, upper, divide, normalise.factor, thresholds, margin, row_up, col_up,
                                           open_rows, open_cols)
            expected = _numpy_open(lower, upper, normalise, thresholds, margin)
            for got, want in zip((row_up, col_up, open_rows, open_cols), expected):
                np.testing.assert_array_equal(got, want)
            assert any_open == (expected[2].any() or expected[3].any())
            for argmin in (True, False):
                depth = int(rng.integers(1, 4))
                rows, cols = kernels.stage_pairs(lower, level, depth, argmin, open_rows, open_cols, row_up, col_up,
                                                 divide, normalise.factor, largest, margin)
                want_rows, want_cols = _numpy_stage(lower, level, depth, argmin, open_rows, open_cols, row_up, col_up,
                                                    normalise, largest, margin)
                np.testing.assert_array_equal(rows, want_rows)
                np.testing.assert_array_equal(cols, want_cols)
                low = rng.uniform(0, 80, size=len(rows))
                up = low + rng.choice([0.0, 1.0, np.nan], size=len(rows))
                for exact in (False, True):
                    got = [lower.copy(), upper.copy(), level.copy()]
                    kernels.apply_bounds(*got, rows, cols, low, up, depth, exact)
                    want = [lower.copy(), upper.copy(), level.copy()]
                    if exact:
                        want[0][rows, cols] = want[1][rows, cols] = low
                    else:
                        want[0][rows, cols] = np.maximum(want[0][rows, cols], low)
                        want[1][rows, cols] = np.minimum(want[1][rows, cols], up)
                    want[2][rows, cols] = depth
                    for g, w in zip(got, want):
                        np.testing.assert_array_equal(g, w)


def test_hull_sketch_bounds_every_point():
    rng = np.random.default_rng(22)
    geometry = ModelGeometry.from_points(_model_points(rng, "surface", 3000), diameter=90.0)
    inner, outer = geometry.hull_sketch
    assert len(inner) == 64 and len(outer) <= 2 * 64 - 4 and len(geometry.hull) > 1000
    # inner: hull vertices (model points); outer: a polytope whose hull holds every point.
    assert len(np.unique(np.concatenate([geometry.hull, inner]), axis=0)) == len(geometry.hull)
    from scipy.spatial import ConvexHull

    def contains(vertices, points):
        facets = ConvexHull(vertices).equations
        return (points @ facets[:, :3].T + facets[:, 3]).max() <= 0

    assert contains(outer, geometry.points)
    # A small hull is its own sketch; a flat one's outer polytope is a thin slab around it, or the hull.
    small = ModelGeometry.from_points(_model_points(rng, "cloud", 300), diameter=90.0)
    assert all(part is small.hull for part in small.hull_sketch)
    flat_points = np.concatenate([_model_points(rng, "surface", 500)[:, :2], np.zeros((500, 1))], axis=1)
    flat = ModelGeometry.from_points(flat_points, diameter=90.0)
    inner, outer = flat.hull_sketch
    assert len(inner) == 64 and (outer is flat.hull or contains(outer, flat.points))


def test_sketch_bounds_sandwich_the_mpd_over_all_points():
    rng = np.random.default_rng(23)
    geometry = ModelGeometry.from_points(_model_points(rng, "surface", 3000), diameter=160.0)
    inner, outer = geometry.hull_sketch
    single = np.zeros(1, dtype=np.int64)
    # Pairs from near-identical to far apart (rotation noise 0.3 deg .. 40 deg, translation 0.1 .. 30 mm).
    a = random_poses(rng, 120, spread=1.0)
    scales = np.geomspace(0.005, 0.7, 120)[:, None]
    b = PoseSet(rotation_vector_to_matrix(rng.normal(size=(120, 3)) * scales) @ a.R,
                a.t + rng.normal(size=(120, 3)) * scales * 40)
    rows = cols = np.arange(120)
    lower, upper = sketch_distance_bounds(*(VertexProjections(poses, vertices, single, K)
                                            for vertices in (inner, outer) for poses in (a, b)), rows, cols)
    exact = max_projective_distance(a.R, a.t, b.R, b.t, geometry.points, K)
    assert np.all(lower <= exact) and np.all(exact <= upper)
    # ... and near: medians 1.11 and 0.99 here (the whole hull's bounds: 1.10 and 1.00).
    assert np.median(upper / exact) < 1.25 and np.median(lower / exact) > 0.9
    # The inner vertices alone do not bound from above: the outer polytope is needed.
    inner_a, inner_b = VertexProjections(a, inner, single, K), VertexProjections(b, inner, single, K)
    inner_only = projective_distance_bounds(inner_a, inner_b, rows, cols)[1]
    assert np.any(inner_only < exact)
