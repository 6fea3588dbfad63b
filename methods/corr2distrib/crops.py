"""Crops as virtual cameras: the allocentric frame of Corr2Distrib, exact for any crop position.

A crop is rendered by a virtual pinhole camera C' that shares the real camera's centre and looks
along the ray r through the box centre: ``X_C = Q X_C'`` with Q the minimal rotation taking the
optical axis e_z to r (METHOD.md, "Allocentric frames"). Its image is the perspective warp
``p_image ~ K Q K_crop^-1 p_crop`` of the real image, so a pose in C' is a real pose of the scene,
the network sees every object as if it were centred (training on ``Q^T R_ego``), and a pose found
in C' goes back with ``R = Q R', t = Q t'``. An in-plane rotation of the crop about its centre is
a rotation of C' about its own optical axis (square pixels, principal point at the centre), so it
is an exact augmentation: ``Q -> Q Rz(angle)^T``.

Pixel convention: (u, v) = (column, row), pixel centres at integer coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class CropCamera:
    """Q (3, 3): real camera <- crop camera; K (3, 3): crop intrinsics; size: crop side in pixels;
    K_image (3, 3): the real camera's intrinsics."""

    Q: np.ndarray
    K: np.ndarray
    size: int
    K_image: np.ndarray

    @property
    def crop_to_image(self) -> np.ndarray:
        """(3, 3) homography from crop pixels to image pixels."""
        return self.K_image @ self.Q @ np.linalg.inv(self.K)

    def pose_to_image(self, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Poses in the crop camera (R (..., 3, 3), t (..., 3)) -> the real camera's frame."""
        return self.Q @ R, t @ self.Q.T

    def pose_to_crop(self, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Poses in the real camera -> the crop camera's frame (``Q^T R``, ``Q^T t``)."""
        return self.Q.T @ R, t @ self.Q


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) minimal rotation taking unit vector a (3,) to unit vector b (3,)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    sin_angle = np.linalg.norm(axis)
    cos_angle = float(a @ b)
    if sin_angle < 1e-12:
        if cos_angle > 0:
            return np.eye(3)
        # Opposite vectors: a half turn about any axis orthogonal to a.
        helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        axis = np.cross(a, helper)
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    k = axis / sin_angle
    skew = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + sin_angle * skew + (1.0 - cos_angle) * skew @ skew


def rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def crop_camera(K: np.ndarray, box, size: int, padding: float = 1.25, in_plane: float = 0.0,
                scale: float = 1.0, shift: tuple[float, float] = (0.0, 0.0)) -> CropCamera:
    """The virtual camera of a square crop around box (x, y, w, h) (BOP's bbox convention).

    The crop covers ``padding * max(w, h)`` image pixels (at the box centre) with ``size`` pixels.
    Augmentations (training): in_plane (radians) rotates the crop about its centre, scale > 1
    zooms in, shift moves the centre by a fraction of the box side.
    """
    K = np.asarray(K, dtype=np.float64)
    x, y, w, h = (float(value) for value in box)
    side = max(w, h, 1.0)
    centre = np.array([x + (w - 1) / 2 + shift[0] * side, y + (h - 1) / 2 + shift[1] * side, 1.0])
    ray = np.linalg.solve(K, centre)
    Q = rotation_between(np.array([0.0, 0.0, 1.0]), ray)
    if in_plane:
        Q = Q @ rotation_z(in_plane).T
    focal = 0.5 * (K[0, 0] + K[1, 1])
    # The box's angular size on the ray, so off-centre crops keep their scale.
    cos_ray = ray[2] / np.linalg.norm(ray)
    crop_focal = focal * size / (padding * side) * scale / cos_ray
    c = (size - 1) / 2
    K_crop = np.array([[crop_focal, 0.0, c], [0.0, crop_focal, c], [0.0, 0.0, 1.0]])
    return CropCamera(Q, K_crop, int(size), K)


def warp(image: np.ndarray, camera: CropCamera, nearest: bool = False, border_value=0) -> np.ndarray:
    """The crop (size, size, ...) of an image (H, W, ...) seen by the crop camera."""
    import cv2

    flags = (cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR) | cv2.WARP_INVERSE_MAP
    return cv2.warpPerspective(image, camera.crop_to_image, (camera.size, camera.size), flags=flags,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=border_value)
