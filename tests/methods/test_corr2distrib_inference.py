"""Corr2Distrib inference stages 2-6 on synthetic crops rendered from a known pose."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from bopdist_eval.geometry.rotations import axis_angle_matrix, random_rotations, rotation_vector_to_matrix
from methods.corr2distrib.inference import (
    InferenceParams,
    PointSet,
    Stage1Output,
    density_filter,
    dense_groups,
    find_correspondences,
    homogeneous_pixels,
    infer,
    log_normaliser,
    rotation_hypotheses,
    score_filter,
    score_poses,
    select_correspondences,
    visible_projections,
)

BOX_HALF_EXTENTS = np.array([30.0, 20.0, 12.5])  # a 60 x 40 x 25 mm box
R_GT = rotation_vector_to_matrix(np.array([[0.6, -0.4, 0.3]]))[0]
T_GT = np.array([4.0, -3.0, 500.0])
FLIP_Z = axis_angle_matrix(np.array([0.0, 0.0, 1.0]), np.array([np.pi]))[0]  # the box's 2-fold symmetry


def box_surface_points(count: int, rng: np.random.Generator) -> np.ndarray:
    """(count, 3) points uniform by area on the box surface."""
    a, b, c = BOX_HALF_EXTENTS
    areas = np.array([b * c, b * c, a * c, a * c, a * b, a * b])
    face = rng.choice(6, size=count, p=areas / areas.sum())
    points = rng.uniform(-1.0, 1.0, size=(count, 3)) * BOX_HALF_EXTENTS
    axis = face // 2
    sign = np.where(face % 2 == 0, 1.0, -1.0)
    points[np.arange(count), axis] = sign * BOX_HALF_EXTENTS[axis]
    return points


def smooth_keys(points: np.ndarray, rng: np.random.Generator, symmetry: np.ndarray | None = None, dim: int = 12,
                length_scale: float = 6.0, key_scale: float = 4.0) -> np.ndarray:
    """(N, dim) keys that vary smoothly over the surface, like a trained key model's: random
    Fourier features g of the points (length scale in mm), unit-normalised and scaled (the logit
    of a point with itself is key_scale^2, so the softmax peaks on the point and its neighbours).
    With a 2-fold ``symmetry`` S (3, 3), the features are g(X) + g(S X), the same for X and S X."""
    frequencies = rng.normal(size=(dim, 3)) / length_scale
    phases = rng.uniform(0.0, 2.0 * np.pi, size=dim)
    keys = np.sin(points @ frequencies.T + phases)
    if symmetry is not None:
        keys += np.sin(points @ symmetry.T @ frequencies.T + phases)
    return key_scale * keys / np.linalg.norm(keys, axis=1, keepdims=True)


def make_point_set(count: int, rng: np.random.Generator, symmetric: bool = False, **key_options) -> PointSet:
    """Smooth keys, random key frames. With ``symmetric``, the second half is FLIP_Z of the first
    with the same keys and frames F S^T, so that a pixel matching S X yields the hypothesis R S^T
    (the symmetric pose) and both poses render the same image."""
    half = count // 2 if symmetric else count
    points = box_surface_points(half, rng)
    frames = random_rotations(half, rng)
    keys = smooth_keys(points, rng, FLIP_Z if symmetric else None, **key_options)
    if symmetric:
        points = np.concatenate([points, points @ FLIP_Z.T])
        keys = np.concatenate([keys, keys])
        frames = np.concatenate([frames, frames @ FLIP_Z.T])
    return PointSet(points=points, keys=keys, frames=frames)


def render_stage1(points: PointSet, R: np.ndarray, t: np.ndarray, size: int = 96, focal: float = 400.0,
                  descriptor_noise: float = 0.0, frame_noise_deg: float = 0.0, outlier_fraction: float = 0.0,
                  seed: int = 0) -> Stage1Output:
    """Stage-1 outputs of a near-perfect network, rendered from the point set: each pixel gets the
    model point projecting nearest to the camera onto it (a point z-buffer, so the pixel <-> point
    error is at most half a pixel) with its key (plus noise), the frame R F^T of that point (times
    a small random rotation) and mask 1; pixels no point falls on have mask 0. Outlier pixels get a
    random point's key and a random frame."""
    rng = np.random.default_rng(seed)
    K = np.array([[focal, 0.0, (size - 1) / 2], [0.0, focal, (size - 1) / 2], [0.0, 0.0, 1.0]])
    camera = points.points @ R.T + t
    uv = camera @ K.T
    column = np.floor(uv[:, 0] / uv[:, 2] + 0.5).astype(int)
    row = np.floor(uv[:, 1] / uv[:, 2] + 0.5).astype(int)
    inside = np.flatnonzero((column >= 0) & (column < size) & (row >= 0) & (row < size))
    pixel_of = row[inside] * size + column[inside]
    order = np.lexsort((camera[inside, 2], pixel_of))  # by pixel, then depth
    first = np.ones(len(order), dtype=bool)
    first[1:] = pixel_of[order][1:] != pixel_of[order][:-1]
    pixels, seen = pixel_of[order][first], inside[order][first]

    dim = points.keys.shape[1]
    descriptors = np.zeros((size * size, dim), dtype=np.float32)
    frames = np.tile(np.eye(3, dtype=np.float32), (size * size, 1, 1))
    mask = np.zeros(size * size, dtype=np.float32)
    pixel_frames = R @ np.swapaxes(points.frames[seen], 1, 2)
    if frame_noise_deg > 0:
        rotvecs = rng.normal(size=(len(pixels), 3)) * np.deg2rad(frame_noise_deg) / np.sqrt(3)
        pixel_frames = rotation_vector_to_matrix(rotvecs) @ pixel_frames
    pixel_descriptors = points.keys[seen] + descriptor_noise * rng.normal(size=(len(pixels), dim))
    outlier = rng.random(len(pixels)) < outlier_fraction
    pixel_descriptors[outlier] = points.keys[rng.integers(0, len(points), outlier.sum())]
    pixel_frames[outlier] = random_rotations(int(outlier.sum()), rng)
    descriptors[pixels] = pixel_descriptors
    frames[pixels] = pixel_frames
    mask[pixels] = 1.0
    return Stage1Output(mask=mask.reshape(size, size), descriptors=descriptors.reshape(size, size, dim),
                        frames=frames.reshape(size, size, 3, 3), K=K)


def rotation_error_deg(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Geodesic angles (N,) between R_a (N, 3, 3) and R_b (3, 3)."""
    cos = (np.einsum("nij,ij->n", R_a, R_b) - 1.0) / 2.0
    return np.rad2deg(np.arccos(np.clip(cos, -1.0, 1.0)))


@pytest.fixture(scope="module")
def asymmetric_crop():
    points = make_point_set(1000, np.random.default_rng(1))
    stage1 = render_stage1(points, R_GT, T_GT, descriptor_noise=0.3, frame_noise_deg=2.0,
                           outlier_fraction=0.1, seed=2)
    return points, stage1


def test_recovers_the_ground_truth_pose_as_the_top_pose(asymmetric_crop):
    points, stage1 = asymmetric_crop
    result = infer(stage1, points, InferenceParams())
    assert len(result) >= 1
    assert result.counts["groups"] > 1  # the frame noise spreads the hypotheses over several cells
    assert rotation_error_deg(result.R[:1], R_GT)[0] < 2.0
    assert np.linalg.norm(result.t[0] - T_GT) < 2.0
    assert np.all(np.diff(result.scores) <= 0)
    np.testing.assert_allclose(result.scores, result.gamma_desc + result.gamma_mask)
    assert 1.0 < result.scores[0] <= 2.0
    assert set(result.timing) == {"correspondences", "hypotheses", "density", "pnp", "scoring", "refinement"}
    assert result.counts["poses_after_score"] == len(result) <= result.counts["poses_before_score"]


def test_inference_is_deterministic(asymmetric_crop):
    points, stage1 = asymmetric_crop
    first, second = infer(stage1, points), infer(stage1, points)
    np.testing.assert_array_equal(first.R, second.R)
    np.testing.assert_array_equal(first.t, second.t)
    np.testing.assert_array_equal(first.scores, second.scores)


def test_two_fold_symmetric_object_gives_both_poses():
    points = make_point_set(1000, np.random.default_rng(3), symmetric=True)
    stage1 = render_stage1(points, R_GT, T_GT, descriptor_noise=0.1, frame_noise_deg=1.0, seed=4)
    result = infer(stage1, points, InferenceParams())
    for R_mode in (R_GT, R_GT @ FLIP_Z.T):
        close = (rotation_error_deg(result.R, R_mode) < 2.0) & (np.linalg.norm(result.t - T_GT, axis=1) < 2.0)
        assert close.any()
    # the two modes are far apart, and score alike (the model's image is the same under both)
    near_gt = rotation_error_deg(result.R, R_GT) < 2.0
    assert np.abs(result.scores[near_gt].max() - result.scores[~near_gt].max()) < 0.05


def test_tau_corr_selection_matches_brute_force():
    rng = np.random.default_rng(5)
    query = (rng.normal(size=(40, 4)) * 1.5).astype(np.float32)
    keys = (rng.normal(size=(60, 4)) * 1.5).astype(np.float32)
    for tau_corr in (0.3, 0.65, 0.9):
        row, point, normaliser = select_correspondences(query, keys, tau_corr, chunk_pixels=7)
        expected = set()
        for i in range(len(query)):
            logits = keys.astype(np.float64) @ query[i].astype(np.float64)
            probability = np.exp(logits - logits.max())
            probability /= probability.sum()
            expected |= {(i, j) for j in np.flatnonzero(probability >= tau_corr * probability.max())}
        assert set(zip(row.tolist(), point.tolist())) == expected
        assert len(expected) > len(query) or tau_corr == 0.9  # more than the argmax at low τ_corr
    logits = query.astype(np.float64) @ keys.T.astype(np.float64)
    best = logits.max(1)
    np.testing.assert_allclose(normaliser, best + np.log(np.exp(logits - best[:, None]).sum(1)), atol=1e-4)


def test_hypotheses_compose_pixel_and_point_frames(asymmetric_crop):
    points, stage1 = asymmetric_crop
    F = points.frames[:5]
    pixel_frames = R_GT @ np.swapaxes(F, 1, 2)
    np.testing.assert_allclose(rotation_hypotheses(pixel_frames, F), np.broadcast_to(R_GT, (5, 3, 3)), atol=1e-6)


def test_larger_tau_dens_keeps_a_subset_of_the_groups(asymmetric_crop):
    points, stage1 = asymmetric_crop
    flat_frames = stage1.frames.reshape(-1, 3, 3)
    mask_pixels = np.flatnonzero(stage1.mask.ravel() >= 0.5)
    row, point, _ = select_correspondences(stage1.descriptors.reshape(-1, 12)[mask_pixels], points.keys, 0.65)
    hypotheses = rotation_hypotheses(flat_frames[mask_pixels[row]], points.frames[point])
    _, counts, cell_of = density_filter(hypotheses, 4, 0)
    previous_kept, previous_groups = None, None
    for tau_dens in (0, 5, 10, 20, 40):
        kept = int(counts[counts > tau_dens].sum())
        groups = {tuple(g) for g in dense_groups(counts, cell_of, tau_dens, max_groups=10**6)}
        assert all(len(g) > tau_dens for g in groups)
        if previous_groups is not None:
            assert kept <= previous_kept and groups <= previous_groups
        previous_kept, previous_groups = kept, groups
    assert 0 < len(previous_groups) < len({tuple(g) for g in dense_groups(counts, cell_of, 0, 10**6)})
    counts_by_tau = [infer(stage1, points, InferenceParams(tau_dens=tau)).counts for tau in (5, 10, 20)]
    assert [c["hypotheses_kept"] for c in counts_by_tau] == sorted([c["hypotheses_kept"] for c in counts_by_tau])[::-1]


def test_relative_tau_dens_scales_the_threshold_with_the_hypothesis_count(asymmetric_crop):
    from methods.corr2distrib.inference import density_threshold

    assert density_threshold(InferenceParams(tau_dens=10), 12345) == 10
    assert density_threshold(InferenceParams(tau_dens=10, dens_reference=1000), 500) == 5
    points, stage1 = asymmetric_crop
    absolute = infer(stage1, points, InferenceParams(tau_dens=10))
    hypotheses = absolute.counts["correspondences"]
    # A reference of exactly this crop's hypothesis count: the same threshold, the same poses.
    relative = infer(stage1, points, InferenceParams(tau_dens=10, dens_reference=hypotheses))
    assert relative.counts["density_threshold"] == pytest.approx(10)
    np.testing.assert_array_equal(relative.R, absolute.R)
    # Twice the reference: half the threshold, a superset of the dense cells.
    looser = infer(stage1, points, InferenceParams(tau_dens=10, dens_reference=2 * hypotheses))
    assert looser.counts["density_threshold"] == pytest.approx(5)
    assert looser.counts["dense_cells"] >= absolute.counts["dense_cells"]
    with pytest.raises(ValueError, match="dens_reference"):
        InferenceParams(dens_reference=0)


def test_larger_tau_score_keeps_a_subset_of_the_poses(asymmetric_crop):
    points, stage1 = asymmetric_crop
    previous = None
    sizes = []
    for tau_score in (0.0, 0.8, 0.9, 0.95, 1.0):
        result = infer(stage1, points, InferenceParams(tau_score=tau_score))
        poses = {tuple(np.round(np.concatenate([R.ravel(), t]), 9)) for R, t in zip(result.R, result.t)}
        if previous is not None:
            assert poses <= previous
        previous = poses
        sizes.append(len(result))
        assert np.all(result.scores >= tau_score * result.scores.max() - 1e-12)
    assert sizes[-1] >= 1 and sizes[0] > sizes[-1]


def test_score_filter_keeps_the_best_even_when_scores_are_negative():
    np.testing.assert_array_equal(score_filter(np.array([1.0, 0.95, 0.5, -np.inf]), 0.9), [True, True, False, False])
    np.testing.assert_array_equal(score_filter(np.array([-1.0, -1.05, -2.0]), 0.9), [True, True, False])
    assert not score_filter(np.array([-np.inf]), 0.9).any()


def test_empty_inputs_give_an_empty_result(asymmetric_crop):
    points, stage1 = asymmetric_crop
    no_mask = Stage1Output(mask=np.zeros_like(stage1.mask), descriptors=stage1.descriptors,
                           frames=stage1.frames, K=stage1.K)
    cases = [
        (no_mask, InferenceParams()),
        (stage1, InferenceParams(tau_dens=10**9)),  # no cell over τ_dens
        (stage1, InferenceParams(min_inliers=10**6, pnp_fallback=None)),  # every PnP "fails"
    ]
    for crop, params in cases:
        result = infer(crop, points, params)
        assert len(result) == 0
        assert result.R.shape == (0, 3, 3) and result.t.shape == (0, 3) and result.scores.shape == (0,)
    assert infer(no_mask, points).counts["mask_pixels"] == 0


def test_zbuffer_keeps_only_the_nearest_point_per_pixel():
    K = np.array([[10.0, 0.0, 2.0], [0.0, 10.0, 2.0], [0.0, 0.0, 1.0]])
    model_points = np.array([
        [0.0, 0.0, 10.0],   # pixel (2, 2), depth 10
        [0.0, 0.0, 20.0],   # same pixel, depth 20: hidden under the identity pose
        [2.0, 0.0, 10.0],   # pixel (4, 2)
        [0.0, 0.0, -5.0],   # behind the camera (in front under the flip, hidden behind point 1)
        [10.0, 0.0, 10.0],  # u = 12: outside the 5 x 5 crop (u = -3 under the flip)
    ])
    flip = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), np.array([np.pi]))[0]  # then point 1 is nearer
    R = np.stack([np.eye(3), flip])
    t = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 30.0]])
    pose, point, pixel = visible_projections(model_points, R, t, K, 5, 5)
    assert list(zip(pose.tolist(), point.tolist())) == [(0, 0), (0, 2), (1, 1), (1, 2)]
    assert pixel.tolist() == [2 * 5 + 2, 2 * 5 + 4, 2 * 5 + 2, 2 * 5 + 1]
    # points 0 and 1 are 10 mm apart: a 10 mm tolerance lets both count
    pose, point, _ = visible_projections(model_points, R[:1], t[:1], K, 5, 5, depth_tolerance=10.0)
    assert point.tolist() == [0, 1, 2]


def test_splatted_zbuffer_hides_points_behind_a_neighbouring_front_point():
    K = np.array([[10.0, 0.0, 2.0], [0.0, 10.0, 2.0], [0.0, 0.0, 1.0]])
    model_points = np.array([
        [0.0, 0.0, 10.0],   # pixel (2, 2), depth 10
        [2.0, 0.0, 20.0],   # pixel (3, 2), depth 20: seen through the gap by a plain z-buffer
        [4.0, 0.0, 20.0],   # pixel (4, 2): two pixels from the front point
        [1.0, 0.0, 10.5],   # u = 2 + 10 / 10.5 = 2.95: pixel (3, 2), depth 10.5
    ])
    plain = visible_projections(model_points[:3], np.eye(3)[None], np.zeros((1, 3)), K, 5, 5)[1]
    assert plain.tolist() == [0, 1, 2]
    splat = visible_projections(model_points, np.eye(3)[None], np.zeros((1, 3)), K, 5, 5,
                                depth_tolerance=1.0, splat_radius=1)[1]
    # point 1 is hidden by point 0 next to it; point 3 (same surface, 0.5 mm behind) stays visible
    assert splat.tolist() == [0, 3]
    splat = visible_projections(model_points[:3], np.eye(3)[None], np.zeros((1, 3)), K, 5, 5,
                                depth_tolerance=1.0, splat_radius=1)[1]
    assert splat.tolist() == [0, 2]


@pytest.mark.parametrize("radius", [0, 1, 2, 3])
def test_zbuffer_of_several_poses_at_once_is_each_poses_own(radius):
    """All poses share one stacked z-buffer (and one erosion for the splat): a pose's points never
    occlude another's, so the result is each pose's single-pose result, concatenated."""
    rng = np.random.default_rng(radius)
    K = np.array([[60.0, 0.0, 15.5], [0.0, 60.0, 15.5], [0.0, 0.0, 1.0]])
    model_points = rng.normal(size=(400, 3)) * [20.0, 15.0, 10.0]
    R = random_rotations(5, rng)
    t = np.column_stack([rng.normal(0, 8, 5), rng.normal(0, 8, 5), rng.uniform(150, 260, 5)])
    tolerance = rng.uniform(0.5, 3.0, 5)
    together = visible_projections(model_points, R, t, K, 32, 32, tolerance, radius)
    alone = [visible_projections(model_points, R[k:k + 1], t[k:k + 1], K, 32, 32, tolerance[k:k + 1], radius)
             for k in range(5)]
    expected = [np.concatenate([a[0] + k for k, a in enumerate(alone)]), np.concatenate([a[1] for a in alone]),
                np.concatenate([a[2] for a in alone])]
    assert 0 < len(together[0]) < 5 * len(model_points)
    for got, want in zip(together, expected):
        np.testing.assert_array_equal(got, want)


def test_scores_are_the_mean_log_likelihood_and_mask_over_visible_points():
    K = np.array([[10.0, 0.0, 2.0], [0.0, 10.0, 2.0], [0.0, 0.0, 1.0]])
    model_points = np.array([[0.0, 0.0, 10.0], [0.0, 0.0, 20.0], [1.0, 0.0, 10.0]])
    keys = np.array([[3.0, 0.0], [0.0, 3.0], [-3.0, 0.0]], dtype=np.float32)
    points = PointSet(points=model_points, keys=keys, frames=np.tile(np.eye(3), (3, 1, 1)))
    descriptors = np.zeros((5, 5, 2), dtype=np.float32)
    descriptors[2, 2] = keys[0]
    descriptors[2, 3] = keys[1]  # the wrong key for the point seen there
    mask = np.zeros((5, 5), dtype=np.float32)
    mask[2, 2], mask[2, 3] = 1.0, 0.5
    stage1 = Stage1Output(mask=mask, descriptors=descriptors, frames=np.zeros((5, 5, 3, 3)), K=K)
    params = InferenceParams(zbuffer_splat_radius=0, zbuffer_tolerance_px=0.0, score_descriptors_outside_mask=False)
    gamma_desc, gamma_mask = score_poses(np.eye(3)[None], np.zeros((1, 3)), stage1, points, params)

    def log_p(descriptor, index):
        logits = keys.astype(np.float64) @ descriptor
        return logits[index] - np.log(np.exp(logits).sum())

    expected = (log_p(keys[0], 0) + log_p(keys[1], 2)) / 2 / np.log(3) + 1
    np.testing.assert_allclose(gamma_desc, [expected], rtol=1e-5)
    np.testing.assert_allclose(gamma_mask, [0.75])

    # pixel (2, 3) below the mask threshold: uniform there (a zero term) unless asked for
    mask[2, 3] = 0.4
    stage1 = Stage1Output(mask=mask, descriptors=descriptors, frames=stage1.frames, K=K)
    gamma_desc, gamma_mask = score_poses(np.eye(3)[None], np.zeros((1, 3)), stage1, points, params)
    np.testing.assert_allclose(gamma_desc, [(log_p(keys[0], 0) / np.log(3) + 1) / 2], rtol=1e-5)
    np.testing.assert_allclose(gamma_mask, [0.7], rtol=1e-6)
    params = InferenceParams(zbuffer_splat_radius=0, zbuffer_tolerance_px=0.0, score_descriptors_outside_mask=True)
    gamma_desc, _ = score_poses(np.eye(3)[None], np.zeros((1, 3)), stage1, points, params)
    np.testing.assert_allclose(gamma_desc, [expected], rtol=1e-5)

    # γ_mask from the amodal channel when asked (the z-buffer alone hides only the object's own points)
    amodal = np.zeros((5, 5), dtype=np.float32)
    amodal[2, 2], amodal[2, 3] = 1.0, 0.9
    params = InferenceParams(zbuffer_splat_radius=0, zbuffer_tolerance_px=0.0, score_mask="amodal")
    with pytest.raises(ValueError, match="amodal"):
        score_poses(np.eye(3)[None], np.zeros((1, 3)), stage1, points, params)
    stage1 = Stage1Output(mask=mask, descriptors=descriptors, frames=stage1.frames, K=K, amodal=amodal)
    _, gamma_mask = score_poses(np.eye(3)[None], np.zeros((1, 3)), stage1, points, params)
    np.testing.assert_allclose(gamma_mask, [0.95], rtol=1e-6)


def test_params_reject_bad_values():
    with pytest.raises(ValueError, match="tau_corr"):
        InferenceParams(tau_corr=0.0)
    with pytest.raises(ValueError, match="pnp_method"):
        InferenceParams(pnp_method="dlt")
    with pytest.raises(ValueError, match="descriptors"):
        Stage1Output(mask=np.zeros((4, 4)), descriptors=np.zeros((4, 5, 12)), frames=np.zeros((4, 4, 3, 3)),
                     K=np.eye(3))


def test_single_pose_baseline_finds_the_pose_in_one_pnp(asymmetric_crop):
    from methods.corr2distrib.inference import infer_single

    points, stage1 = asymmetric_crop
    result = infer_single(stage1, points, InferenceParams())
    assert len(result) == 1 and result.counts["pnp_poses"] == 1
    assert result.counts["correspondences"] == result.counts["mask_pixels"]  # one point per pixel (argmax)
    assert rotation_error_deg(result.R, R_GT)[0] < 2.0
    assert np.linalg.norm(result.t[0] - T_GT) < 2.0


def test_matches_per_pixel_are_limited_uniformly():
    from methods.corr2distrib.inference import limit_matches_per_row

    row = np.repeat([0, 1, 2], [3, 10000, 10])
    point = np.concatenate([np.arange(3), np.arange(10000), np.arange(10)])
    kept_row, kept_point = limit_matches_per_row(row, point, 100, seed=0)
    counts = np.bincount(kept_row)
    assert counts[0] == 3 and counts[2] == 10 and 70 < counts[1] < 130  # ~Binomial(10000, 0.01)
    assert np.all(np.diff(kept_row) >= 0)
    ring = kept_point[kept_row == 1]
    assert ring.min() < 1000 and ring.max() > 9000  # spread over the row's matches, not its first (or best) ones
    again = limit_matches_per_row(row, point, 100, seed=0)
    np.testing.assert_array_equal(again[1], kept_point)
    same = limit_matches_per_row(row, point, 10000, seed=0)
    np.testing.assert_array_equal(same[1], point)


def test_refinement_refits_a_pose_on_the_matches_it_explains_and_leaves_unsupported_ones():
    from methods.corr2distrib.inference import refine_on_matches

    rng = np.random.default_rng(3)
    K = np.array([[200.0, 0.0, 48.0], [0.0, 200.0, 48.0], [0.0, 0.0, 1.0]])
    X = rng.uniform(-30, 30, (400, 3))
    R_true, t_true = rotation_vector_to_matrix(np.array([[0.4, -0.2, 0.3]]))[0], np.array([5.0, -3.0, 500.0])
    camera = X @ R_true.T + t_true
    uv = (camera @ K.T)[:, :2] / camera[:, 2:3]
    uv[:100] = rng.uniform(0, 96, (100, 2))  # a quarter of the matches are outliers
    near = rotation_vector_to_matrix((np.array([0.4, -0.2, 0.3]) + np.radians([0.5, -0.4, 0.3]))[None])[0]
    far = rotation_vector_to_matrix(np.array([[2.0, 1.0, -1.0]]))[0]
    R, t = refine_on_matches(np.stack([near, far]), np.array([t_true + [0.5, -0.5, 3.0], [400.0, 0.0, 500.0]]), uv, X, K,
                             InferenceParams(ransac_reprojection_error=4.0))
    angle = np.degrees(np.arccos(np.clip((np.trace(R[0].T @ R_true) - 1) / 2, -1, 1)))
    assert angle < 0.1 and np.abs(t[0] - t_true).max() < 0.5  # from 0.75° and 3 mm off
    np.testing.assert_array_equal(R[1], far)  # explains too few matches: as it was
    # Per pixel only the best-reprojected match counts: a pixel's second, wrong match does not pull.
    wrong = X + rng.normal(0.0, 4.0, X.shape)  # each pixel also matched to a point ~7 mm off
    both_uv, both_X = np.concatenate([uv, uv]), np.concatenate([X, wrong])
    pixel = np.concatenate([np.arange(len(X)), np.arange(len(X))])
    params = InferenceParams(ransac_reprojection_error=4.0)
    start = (near[None], (t_true + [0.5, -0.5, 3.0])[None])
    R_one, t_one = refine_on_matches(*start, both_uv, both_X, K, params, pixel=pixel)
    R_all, t_all = refine_on_matches(*start, both_uv, both_X, K, params)
    error_one = np.abs(t_one[0] - t_true).max()
    assert error_one < 0.5 and error_one < np.abs(t_all[0] - t_true).max()


def test_the_refits_compiled_inlier_pass_picks_what_whole_array_numpy_picks():
    # The reference: the projection and the error as whole-array numpy operations, each pixel's best
    # inlier by a stable lexsort (the first of equal errors). Same inliers, index for index, on data
    # with exact ties among a pixel's inliers and points behind the camera.
    from methods.corr2distrib.inference import _explained_matches

    rng = np.random.default_rng(5)
    K = np.array([[200.0, 0.0, 48.0], [0.0, 200.0, 48.0], [0.0, 0.0, 1.0]])
    KR = K @ rotation_vector_to_matrix(np.array([[0.3, 0.1, -0.2]]))[0]
    Kt = K @ np.array([2.0, -1.0, 300.0])
    count = 5000
    X_rows = rng.uniform(-30, 30, (3, count))
    X_rows[:, :50] *= 40.0  # some points behind the camera
    pixel = np.sort(rng.integers(0, 900, count))
    clean = KR @ X_rows + Kt[:, None]
    u, v = (clean[:2] / clean[2] + rng.normal(0.0, 3.0, (2, count))).copy()
    # Pixel 90's matches 90..109: its best inlier (90, reprojected exactly) copied to 100..109, so
    # eleven matches of one pixel tie on the least error.
    pixel[90:110] = pixel[90]
    u[90], v[90] = clean[0, 90] / clean[2, 90], clean[1, 90] / clean[2, 90]
    X_rows[:, 100:110], u[100:110], v[100:110] = X_rows[:, 90:91], u[90], v[90]
    limit = 16.0
    homogeneous = KR @ X_rows + Kt[:, None]
    depth = homogeneous[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inverse_depth = 1.0 / depth
        error = (homogeneous[0] * inverse_depth - u) ** 2 + (homogeneous[1] * inverse_depth - v) ** 2
    inliers = np.flatnonzero((depth > 0) & (error < limit))
    assert 0 < len(inliers) < count and np.any(depth <= 0)
    tied = inliers[pixel[inliers] == pixel[90]]
    assert np.sum(error[tied] == error[tied].min()) == 11  # the ties the kernel must break as lexsort does
    order = inliers[np.lexsort((error[inliers], pixel[inliers]))]
    expected = np.sort(order[np.concatenate([[True], pixel[order][1:] != pixel[order][:-1]])])
    assert 90 in expected and not np.isin(np.arange(100, 110), expected).any()
    best_error, best_index = np.empty(900), np.full(900, -1, dtype=np.int64)
    got = _explained_matches(KR, Kt, X_rows, u, v, pixel, limit, best_error, best_index)
    np.testing.assert_array_equal(got, expected)
    assert np.all(best_index == -1)  # the scratch is clean for the next pose
    np.testing.assert_array_equal(_explained_matches(KR, Kt, X_rows, u, v, np.empty(0, dtype=np.int64), limit,
                                                     best_error, best_index), inliers)


# The z-buffer as whole-array numpy operations (one stacked buffer, np.minimum.at, a cv2 erosion for
# the splat): the compiled kernel of visible_projections must give the same points, bit for bit.

def _numpy_visible_projections(model_points: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray,
                               height: int, width: int, depth_tolerance: float | np.ndarray = 0.0,
                               splat_radius: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The z-buffer as numpy computed it before the compiled kernel (same arguments and result)."""
    homogeneous = homogeneous_pixels(model_points, R, t, K)
    poses, count = len(homogeneous), len(model_points)
    depth = homogeneous[:, 2]                                      # (P, N)
    with np.errstate(divide="ignore", invalid="ignore"):
        inverse_depth = np.float32(1) / depth
        u = homogeneous[:, 0] * inverse_depth
        v = homogeneous[:, 1] * inverse_depth
        # The nearest pixel centre round(u) is inside iff -0.5 <= u < width - 0.5 (NaN fails).
        inside = (depth > 0) & (u >= -0.5) & (u < width - 0.5) & (v >= -0.5) & (v < height - 0.5)
    # The inside entries as flat indices into (P, N): one 1-D gather each, poses and points only
    # for the visible ones at the end.
    flat = np.flatnonzero(inside)
    if len(flat) == 0:
        return flat, flat, np.zeros(0, np.int64)
    # u + 0.5 >= 0 inside, so truncation is the floor; int32 halves the index traffic.
    column = (u.reshape(-1)[flat] + np.float32(0.5)).astype(np.int32)
    row = (v.reshape(-1)[flat] + np.float32(0.5)).astype(np.int32)
    depth = depth.reshape(-1)[flat]
    pose = (flat // count).astype(np.int32)
    # Z-buffer over (pose, pixel) slots, restricted to the box the projections cover, each pose's box
    # with r rows of +inf above and below so that one 2-D erosion over all poses stacked cannot mix them.
    r = int(splat_radius)
    top, left = int(row.min()), int(column.min())
    box_height, box_width = int(row.max()) - top + 1 + 2 * r, int(column.max()) - left + 1
    index_type = np.int32 if poses * box_height * box_width < 2 ** 31 else np.int64
    slot = pose.astype(index_type) * (box_height * box_width)
    slot += (row - (top - r)) * box_width
    slot += column - left
    nearest = np.full(poses * box_height * box_width, np.inf, dtype=np.float32)
    np.minimum.at(nearest, slot, depth)
    if r > 0:  # the minimum over each pixel's (2r + 1)^2 window (outside the box: +inf)
        nearest = cv2.erode(nearest.reshape(poses * box_height, box_width), np.ones((2 * r + 1, 2 * r + 1), np.uint8),
                            borderType=cv2.BORDER_CONSTANT, borderValue=np.inf).reshape(-1)
    if np.ndim(depth_tolerance) == 0:
        visible = depth <= nearest[slot] + np.float32(depth_tolerance)
    else:
        visible = depth <= nearest[slot] + np.asarray(depth_tolerance, dtype=np.float32)[pose]
    flat = flat[visible]
    pose = flat // count
    pixel = row[visible].astype(np.int64) * width + column[visible]
    return pose, flat - pose * count, pixel



def test_zbuffer_kernel_equals_the_numpy_zbuffer():
    rng = np.random.default_rng(7)
    K = np.array([[120.0, 0.0, 47.3], [0.0, 121.0, 48.1], [0.0, 0.0, 1.0]])
    for trial in range(24):
        model_points = rng.normal(size=(1500, 3)) * [30.0, 20.0, 10.0]
        poses = int(rng.integers(1, 40))
        R = random_rotations(poses, rng)
        t = np.array([0.0, 0.0, 300.0]) + rng.normal(size=(poses, 3)) * [20.0, 20.0, 100.0]
        if trial % 4 == 0:
            t[:, 2] = rng.uniform(-20.0, 60.0, poses)  # points behind, at and just in front of the camera
        tolerance = rng.uniform(0.0, 3.0, poses) if trial % 2 else float(rng.uniform(0.0, 2.0))
        height, width = (96, 96) if trial % 3 else (64, 80)
        radius = trial % 4
        with np.errstate(all="ignore"):
            want = _numpy_visible_projections(model_points, R, t, K, height, width, tolerance, radius)
        got = visible_projections(model_points, R, t, K, height, width, tolerance, radius)
        assert len(want[0]) > 0 or trial % 4 == 0
        for g, w in zip(got, want):
            assert g.dtype == w.dtype
            np.testing.assert_array_equal(g, w)


def test_zbuffer_drops_what_float32_rounding_puts_outside_a_one_pixel_crop():
    """v = 0.49999997 passes v < height - 0.5 on a 1-pixel-high crop, but v + 0.5 rounds to row 1."""
    point = np.array([[0.0, 0.49999997, 1.0], [0.2, 0.1, 1.0]])
    pose, index, pixel = visible_projections(point, np.eye(3)[None], np.zeros((1, 3)), np.eye(3), 1, 3)
    assert list(index) == [1] and list(pixel) == [0]


def _numpy_scores(R, t, stage1, points, params):
    """score_poses as whole arrays (what the compiled sums replaced): z-buffer, gathers, einsum, bincount."""
    height, width = stage1.height, stage1.width
    count = len(points)
    matches = find_correspondences(stage1, points, params)
    descriptors = stage1.descriptors.reshape(height * width, -1).astype(np.float32)
    normaliser = np.full(height * width, -np.log(count), dtype=np.float32)  # a uniform term: log p = -log N
    uniform = np.ones(height * width, dtype=bool)
    if params.score_descriptors_outside_mask:
        normaliser[:] = log_normaliser(descriptors, points.keys)
        uniform[:] = False
    normaliser[matches.mask_pixel] = matches.log_normaliser
    uniform[matches.mask_pixel] = False
    mask = (stage1.amodal if params.score_mask == "amodal" else stage1.mask).reshape(-1)
    focal = 0.5 * (stage1.K[0, 0] + stage1.K[1, 1])
    tolerance = params.zbuffer_tolerance_px * t[:, 2] / focal
    pose, point, pixel = visible_projections(points.points, R, t, stage1.K, height, width, tolerance,
                                             params.zbuffer_splat_radius)
    logit = np.einsum("ve,ve->v", descriptors[pixel], points.keys[point])
    log_likelihood = np.where(uniform[pixel], -np.log(count), logit - normaliser[pixel]).astype(np.float32)
    visible = np.bincount(pose, minlength=len(R))
    with np.errstate(invalid="ignore", divide="ignore"):
        gamma_desc = np.bincount(pose, weights=log_likelihood, minlength=len(R)) / visible / np.log(count) + 1.0
        gamma_mask = np.bincount(pose, weights=mask[pixel], minlength=len(R)) / visible
    return np.where(visible > 0, gamma_desc, -np.inf), np.where(visible > 0, gamma_mask, -np.inf)


@pytest.mark.parametrize("outside", [True, False])
def test_compiled_scores_equal_the_whole_array_scores(asymmetric_crop, outside):
    """Poses near the truth and far from it (many points outside the mask, some poses seeing nothing), in
    chunks of a few poses, the outside normalisers kept between calls: the same γ_desc and γ_mask as the
    whole-array computation, to float32 rounding (the logit's 12 terms may be summed in another order)."""
    points, stage1 = asymmetric_crop
    rng = np.random.default_rng(11)
    # Descriptors outside the mask that are not zero (a zero descriptor's log p is the uniform value, so it
    # could not tell the outside pixels' terms from the uniform ones): random keys plus noise.
    descriptors = stage1.descriptors.reshape(-1, stage1.descriptors.shape[-1]).copy()
    background = np.flatnonzero(stage1.mask.reshape(-1) == 0)
    descriptors[background] = (points.keys[rng.integers(0, len(points), len(background))]
                               + 0.3 * rng.normal(size=(len(background), descriptors.shape[1])))
    near = rotation_vector_to_matrix(rng.normal(size=(20, 3)) * 0.2) @ R_GT
    R = np.concatenate([near, random_rotations(20, rng)])
    t = T_GT + rng.normal(size=(40, 3)) * [15.0, 15.0, 40.0]
    t[-3:, 2] = -50.0  # behind the camera: nothing visible
    amodal = np.clip(stage1.mask + 0.25 * rng.random(stage1.mask.shape).astype(np.float32), 0.0, 1.0)
    stage1 = Stage1Output(stage1.mask, descriptors.reshape(stage1.descriptors.shape), stage1.frames, stage1.K, amodal)
    for score_mask in ("visible", "amodal"):
        params = InferenceParams(score_descriptors_outside_mask=outside, score_mask=score_mask,
                                 chunk_elements=7 * len(points))
        want = _numpy_scores(R, t, stage1, points, params)
        matches = find_correspondences(stage1, points, params)
        cache = np.full(stage1.height * stage1.width, np.nan, dtype=np.float32)
        first = score_poses(R[:25], t[:25], stage1, points, params, matches, cache)
        second = score_poses(R[25:], t[25:], stage1, points, params, matches, cache)  # reuses the cache
        for got, expected in zip((np.concatenate([first[0], second[0]]), np.concatenate([first[1], second[1]])),
                                 want):
            assert np.array_equal(np.isinf(got), np.isinf(expected)) and np.isinf(got[-3:]).all()
            finite = np.isfinite(expected)
            np.testing.assert_allclose(got[finite], expected[finite], rtol=1e-6, atol=1e-7)
        if outside:
            known = np.flatnonzero(np.isfinite(cache))
            assert len(known) > 0
            assert np.isin(known, background).all()
            # Filled in batches of the pixels each chunk reaches: another matrix-product blocking than one
            # call over them all, so equal to float32 rounding.
            np.testing.assert_allclose(cache[known], log_normaliser(descriptors[known], points.keys), rtol=1e-6)
        else:
            assert np.isnan(cache).all()
    for bad in (np.full(1, np.nan, np.float32), np.full(stage1.height * stage1.width, np.nan)):  # size, float64
        with pytest.raises(ValueError, match="outside_normaliser"):
            score_poses(R[:2], t[:2], stage1, points, params, matches, bad)
    # The compiled sums read descriptors, keys and normalisers without bounds checks: sizes that do not
    # fit are refused before them.
    short_keys = dataclasses.replace(points, keys=points.keys[:, :-1])
    with pytest.raises(ValueError, match="does not match the key size"):
        score_poses(R[:2], t[:2], stage1, short_keys, params, matches)
    fewer = dataclasses.replace(matches, log_normaliser=matches.log_normaliser[:-1])
    with pytest.raises(ValueError, match="normalisers for"):
        score_poses(R[:2], t[:2], stage1, points, params, fewer)
