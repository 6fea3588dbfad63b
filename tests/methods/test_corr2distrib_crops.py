"""Crop cameras: the warp, the allocentric rotation Q and the exact quarter-turn augmentation."""

from __future__ import annotations

import numpy as np
import pytest

from bopdist_eval.geometry.rotations import random_rotations
from methods.corr2distrib.crops import crop_camera, rotation_between, warp
from methods.corr2distrib.train import _rotation_z, rotate_quarter

K = np.array([[1075.65, 0.0, 374.07], [0.0, 1073.90, 255.72], [0.0, 0.0, 1.0]])


def _project(K, X):
    x = X @ K.T
    return x[:, :2] / x[:, 2:]


def test_rotation_between_takes_a_to_b():
    rng = np.random.default_rng(0)
    for a, b in list(rng.normal(size=(20, 2, 3))) + [(np.array([0, 0, 1.0]), np.array([0, 0, -1.0]))]:
        Q = rotation_between(a, b)
        np.testing.assert_allclose(Q @ (a / np.linalg.norm(a)), b / np.linalg.norm(b), atol=1e-12)
        np.testing.assert_allclose(Q @ Q.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(Q) == pytest.approx(1.0)


@pytest.mark.parametrize("box", [(300, 200, 80, 60), (10, 15, 90, 120), (600, 400, 110, 130)])
def test_crop_camera_sees_the_scene_the_image_sees(box):
    camera = crop_camera(K, box, 96, padding=1.25, in_plane=0.7, scale=1.1, shift=(0.05, -0.03))
    rng = np.random.default_rng(1)
    X = rng.uniform(-100, 100, (50, 3)) + [0, 0, 800]
    in_image = _project(K, X)
    in_crop = _project(camera.K, X @ camera.Q)  # X_C' = Q^T X_C
    mapped = np.c_[in_crop, np.ones(len(X))] @ camera.crop_to_image.T
    np.testing.assert_allclose(mapped[:, :2] / mapped[:, 2:], in_image, atol=1e-6)


def test_the_box_centre_is_the_crop_centre_and_the_scale_follows_padding():
    box = (500, 100, 60, 40)
    camera = crop_camera(K, box, 96, padding=1.5)
    centre = np.array([box[0] + (box[2] - 1) / 2, box[1] + (box[3] - 1) / 2, 1.0])
    mapped = camera.crop_to_image @ np.array([47.5, 47.5, 1.0])
    np.testing.assert_allclose(mapped[:2] / mapped[2], centre[:2], atol=1e-9)
    left = camera.crop_to_image @ np.array([0.0, 47.5, 1.0])
    right = camera.crop_to_image @ np.array([95.0, 47.5, 1.0])
    width = np.linalg.norm(left[:2] / left[2] - right[:2] / right[2])
    assert width == pytest.approx(1.5 * 60 * 95 / 96, rel=0.02)


def test_poses_go_to_the_crop_camera_and_back():
    camera = crop_camera(K, (400, 300, 70, 70), 96)
    R = random_rotations(5, np.random.default_rng(2))
    t = np.array([[30.0, -20.0, 700.0]] * 5)
    R_crop, t_crop = camera.pose_to_crop(R, t)
    R_back, t_back = camera.pose_to_image(R_crop, t_crop)
    np.testing.assert_allclose(R_back, R, atol=1e-12)
    np.testing.assert_allclose(t_back, t, atol=1e-9)
    # The object centre is on the crop camera's optical axis when the box is centred on it.
    centre_pixel = _project(K, t[:1])[0]
    centred = crop_camera(K, (centre_pixel[0] - 34.5, centre_pixel[1] - 34.5, 70, 70), 96)
    _, t_axis = centred.pose_to_crop(R[:1], t[:1])
    np.testing.assert_allclose(t_axis[0, :2], 0.0, atol=1e-6)


def test_warp_samples_the_image_through_the_homography():
    image = np.zeros((540, 720), np.uint8)
    image[250:260, 370:380] = 255  # a bright square at the box centre
    camera = crop_camera(K, (345, 225, 60, 60), 96)
    crop = warp(image, camera, nearest=True)
    v, u = np.nonzero(crop)
    assert abs(u.mean() - 47.5) < 2 and abs(v.mean() - 47.5) < 2
    assert crop.shape == (96, 96)


@pytest.mark.parametrize("turns", [0, 1, 2, 3])
def test_quarter_turns_are_camera_rotations(turns):
    """Rotating the crop by quarter turns moves each projected point where Rz R, Rz t projects it."""
    S = 64
    K_crop = np.array([[150.0, 0, (S - 1) / 2], [0, 150.0, (S - 1) / 2], [0, 0, 1]])
    rng = np.random.default_rng(turns)
    flat = rng.choice(S * S, 30, replace=False)  # distinct pixels, points on their rays
    uv = np.stack([flat % S, flat // S], axis=1)
    X = np.linalg.solve(K_crop, np.c_[uv, np.ones(30)].T).T * rng.uniform(500, 700, (30, 1))
    image = np.zeros((S, S), np.int32)
    image[uv[:, 1], uv[:, 0]] = np.arange(1, 31)
    turned = rotate_quarter(image, turns)
    uv_turned = np.round(_project(K_crop, X @ _rotation_z(turns).T)).astype(int)
    np.testing.assert_array_equal(turned[uv_turned[:, 1], uv_turned[:, 0]], np.arange(1, 31))
