"""SO(3) plots: the projection of known rotations, colours and sizes, and a PNG figure."""

from __future__ import annotations

import numpy as np
import pytest

from bopdist_eval.geometry.rotations import axis_angle_matrix
from bopdist_eval.report.so3 import (GT_MARKER, GT_MIN, MARKER_MAX, MARKER_MIN, gt_marker_size, marker_sizes,
                                    so3_figure, so3_projection, tilt_colours)


def rot(axis, angle):
    return axis_angle_matrix(np.array(axis, float), np.array([angle]))[0]


def test_projection_of_known_rotations_z_axis():
    ry = rot([0, 1, 0], np.pi / 2)
    R = np.stack([np.eye(3), rot([0, 0, 1], 0.7), ry, rot([0, 0, 1], 1.1) @ ry @ rot([0, 0, 1], -2.0),
                  rot([0, 0, 1], -0.4) @ rot([0, 1, 0], np.pi / 2 - 0.3) @ rot([0, 0, 1], 0.5)])
    longitude, latitude, tilt = so3_projection(R, "z")
    assert latitude == pytest.approx([np.pi / 2, np.pi / 2, 0.0, 0.0, 0.3], abs=1e-9)
    assert longitude[2:] == pytest.approx([0.0, 1.1, -0.4], abs=1e-9)
    assert tilt == pytest.approx([0.0, 0.7, 0.0, -2.0, 0.5], abs=1e-9)


def test_projection_other_axes_and_tilt_about_the_axis():
    # The model x axis maps to the camera y axis under Rz(90°): longitude 90°, latitude 0.
    longitude, latitude, _ = so3_projection(rot([0, 0, 1], np.pi / 2)[None], "x")
    assert longitude[0] == pytest.approx(np.pi / 2) and latitude[0] == pytest.approx(0.0, abs=1e-12)
    # A rotation about the drawn model axis moves the tilt only: a continuous set about z stays
    # one point for axis "z" and becomes a great circle for axis "x".
    base = rot([1, 2, 3], 0.8)
    angles = np.linspace(-3, 3, 7)
    ring = base @ axis_angle_matrix(np.array([0.0, 0.0, 1.0]), angles)
    lon_z, lat_z, tilt_z = so3_projection(ring, "z")
    assert np.ptp(lon_z) == pytest.approx(0, abs=1e-9) and np.ptp(lat_z) == pytest.approx(0, abs=1e-9)
    assert np.diff(np.unwrap(tilt_z)) == pytest.approx(np.diff(angles))
    lon_x, lat_x, _ = so3_projection(ring, "x")
    directions = np.stack([np.cos(lat_x) * np.cos(lon_x), np.cos(lat_x) * np.sin(lon_x), np.sin(lat_x)], axis=1)
    assert directions @ (base @ [0, 0, 1]) == pytest.approx(np.zeros(7), abs=1e-9)  # ⊥ to the symmetry axis
    about_x = base @ axis_angle_matrix(np.array([1.0, 0.0, 0.0]), angles)
    _, _, tilt_x = so3_projection(about_x, "x")
    assert np.diff(np.unwrap(tilt_x)) == pytest.approx(np.diff(angles))
    with pytest.raises(ValueError, match="axis"):
        so3_projection(base[None], "w")


def test_colours_and_sizes():
    colours = tilt_colours(np.array([-np.pi, 0.0, np.pi]))
    assert colours.shape == (3, 4) and colours[0] == pytest.approx(colours[2])  # cyclic
    assert marker_sizes(np.array([0.0, 0.25, 1.0])) == pytest.approx([MARKER_MIN, (MARKER_MIN + MARKER_MAX) / 2,
                                                                      MARKER_MAX])
    assert gt_marker_size(1) == GT_MARKER and gt_marker_size(32) == GT_MARKER / 2 and gt_marker_size(10**6) == GT_MIN


def test_so3_figure_png(tmp_path):
    rng = np.random.default_rng(0)
    gt = axis_angle_matrix(np.array([0.0, 0.0, 1.0]), np.linspace(0, 2 * np.pi, 20, endpoint=False))
    noisy = gt @ axis_angle_matrix(rng.normal(size=3), np.array([0.1]))[0]
    figure = so3_figure([("method", noisy, rng.uniform(size=20)), ("empty", np.zeros((0, 3, 3)), None)], gt, "test")
    figure.savefig(tmp_path / "so3.png")
    assert (tmp_path / "so3.png").stat().st_size > 10_000
