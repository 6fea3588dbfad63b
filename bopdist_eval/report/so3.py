"""SO(3) distribution plots in the Implicit-PDF style (Murphy et al., ICML 2021).

A rotation R is drawn as one point: the direction of one rotated model axis (``R e_x`` by default)
as longitude and latitude on a Mollweide projection, and its tilt (the rotation about that axis) as
the hue of a colour wheel. The default is the x axis because the continuous symmetries of BOP
models are mostly about their z axis: with z, a whole continuous GT set would fall on one point
(all tilts on top of each other); with x it draws a great circle. Predicted hypotheses are filled dots whose area grows with their probability (the
scores normalised to sum 1); GT poses are unfilled circles with the same colour coding.
"""

from __future__ import annotations

import numpy as np

#: Marker areas (points^2): a prediction of probability p gets MIN + (MAX - MIN) sqrt(p) (p = 1: MAX);
#: GT circles get GT_MARKER, shrinking as sqrt(GT_FEW / m) for m > GT_FEW poses (down to GT_MIN).
MARKER_MIN, MARKER_MAX, GT_MARKER, GT_MIN, GT_FEW = 6.0, 260.0, 260.0, 20.0, 8


#: Per canonical axis a: the permutation P (columns) with P e_z = e_a, keeping right-handedness.
_AXIS_FRAMES = {"z": np.eye(3), "x": np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
                "y": np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])}


def so3_projection(R: np.ndarray, axis: str = "z") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(longitude, latitude, tilt) in radians of rotations R (N, 3, 3); each (N,).

    axis: the model axis drawn ("x", "y" or "z"); for "x"/"y" the axes are permuted cyclically
    (R P with P e_z = e_axis) and the formulas below apply to R P. For axis "z":
    z = R e_z; longitude = atan2(z_y, z_x) in (-pi, pi], latitude = asin(z_z) in [-pi/2, pi/2].
    tilt: the angle t in (-pi, pi] with R = R_dir Rz(t), where R_dir = Rz(longitude) Ry(pi/2 -
    latitude) is the rotation that takes e_z to z along the meridian (so Rz(a) has tilt a, and
    Rz(b) Ry(pi/2) Rz(c) has longitude b, latitude 0, tilt c).
    """
    if axis not in _AXIS_FRAMES:
        raise ValueError(f"axis must be 'x', 'y' or 'z', got {axis!r}")
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3) @ _AXIS_FRAMES[axis]
    z = R[:, :, 2]
    longitude = np.arctan2(z[:, 1], z[:, 0])
    latitude = np.arcsin(np.clip(z[:, 2], -1.0, 1.0))
    cos_lon, sin_lon = np.cos(longitude), np.sin(longitude)
    polar = np.pi / 2 - latitude
    cos_p, sin_p = np.cos(polar), np.sin(polar)
    # The first column of R_dir = Rz(lon) Ry(polar): the image of e_x; tilt is measured from it.
    x_ref = np.stack([cos_lon * cos_p, sin_lon * cos_p, -sin_p], axis=1)
    y_ref = np.cross(z, x_ref)
    x_rot = R[:, :, 0]
    tilt = np.arctan2(np.einsum("ni,ni->n", x_rot, y_ref), np.einsum("ni,ni->n", x_rot, x_ref))
    return longitude, latitude, tilt


def tilt_colours(tilt: np.ndarray, cmap: str = "hsv") -> np.ndarray:
    """(N, 4) RGBA colours of tilt angles (N,) in radians on a cyclic colour map."""
    from matplotlib import colormaps

    return colormaps[cmap](np.mod(np.asarray(tilt, dtype=float) + np.pi, 2 * np.pi) / (2 * np.pi))


def marker_sizes(probabilities: np.ndarray) -> np.ndarray:
    """Marker areas (N,) for probabilities (N,) summing to 1: a certain pose (p = 1) gets MARKER_MAX;
    a spread distribution gets small dots (sqrt keeps them visible)."""
    probabilities = np.clip(np.asarray(probabilities, dtype=float), 0.0, 1.0)
    return MARKER_MIN + (MARKER_MAX - MARKER_MIN) * np.sqrt(probabilities)


def gt_marker_size(count: int) -> float:
    """The GT circle area for a GT set of ``count`` poses (large sets: smaller circles)."""
    return float(np.clip(GT_MARKER * np.sqrt(GT_FEW / max(count, 1)), GT_MIN, GT_MARKER))


def plot_rotations(ax, R_pred: np.ndarray | None, probabilities: np.ndarray | None, R_gt: np.ndarray | None,
                   title: str = "", axis: str = "x") -> None:
    """Draw predictions (filled, area by probability) and GT (circles) on a Mollweide axes."""
    if R_pred is not None and len(R_pred):
        longitude, latitude, tilt = so3_projection(R_pred, axis)
        weights = np.ones(len(R_pred)) if probabilities is None else np.asarray(probabilities, dtype=float)
        total = weights.sum()
        weights = weights / total if total > 0 else np.full(len(weights), 1 / len(weights))
        order = np.argsort(-weights, kind="stable")  # small dots on top of large ones
        ax.scatter(longitude[order], latitude[order], s=marker_sizes(weights)[order],
                   c=tilt_colours(tilt)[order], linewidths=0, alpha=0.85, zorder=3)
    if R_gt is not None and len(R_gt):
        longitude, latitude, tilt = so3_projection(R_gt, axis)
        # Under the predictions, so a prediction inside a dense GT set stays visible.
        ax.scatter(longitude, latitude, s=gt_marker_size(len(R_gt)), facecolors="none",
                   edgecolors=tilt_colours(tilt), linewidths=1.6 if len(R_gt) <= GT_FEW else 0.8, zorder=2)
    ax.grid(True, alpha=0.4)
    ax.set_xticklabels([])
    ax.tick_params(axis="y", labelsize=7)
    ax.set_title(title, fontsize=10, pad=8)


def colour_wheel(ax, cmap: str = "hsv") -> None:
    """The tilt legend: a ring coloured by tilt angle on a polar axes."""
    from matplotlib import colormaps

    theta = np.linspace(-np.pi, np.pi, 361)
    radius = np.linspace(0.6, 1.0, 2)
    grid_theta, grid_radius = np.meshgrid(theta, radius)
    ax.pcolormesh(grid_theta, grid_radius, grid_theta, cmap=colormaps[cmap], vmin=-np.pi, vmax=np.pi,
                  shading="auto")
    ax.set_yticks([])
    ax.set_xticks(np.deg2rad([0, 90, 180, 270]))
    ax.set_xticklabels(["0°", "90°", "±180°", "-90°"], fontsize=7)
    ax.set_ylim(0, 1)
    ax.spines["polar"].set_visible(False)
    ax.set_title("tilt", fontsize=8)


def so3_figure(panels: list[tuple[str, np.ndarray | None, np.ndarray | None]], R_gt: np.ndarray, title: str = "",
               axis: str = "x", gt_panel: bool = True):
    """A figure: GT alone (unless ``gt_panel`` is False: the method panels show the GT circles too),
    then one Mollweide panel per method (predictions + GT circles), and the colour wheel.
    panels: [(method, R (n, 3, 3), probabilities (n,) or None)]. Returns the Figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = 1 if gt_panel else 0
    columns = first + len(panels)
    figure = plt.figure(figsize=(4.2 * columns + 1.2, 3.2))
    grid = figure.add_gridspec(1, columns + 1, width_ratios=[1] * columns + [0.28])
    if gt_panel:
        axes = figure.add_subplot(grid[0, 0], projection="mollweide")
        plot_rotations(axes, None, None, R_gt, f"GT ({len(R_gt)} poses)", axis)
    for column, (name, R_pred, probabilities) in enumerate(panels, start=first):
        axes = figure.add_subplot(grid[0, column], projection="mollweide")
        count = 0 if R_pred is None else len(R_pred)
        plot_rotations(axes, R_pred, probabilities, R_gt, f"{name} ({count} hyp.)", axis)
    wheel = figure.add_subplot(grid[0, columns], projection="polar")
    colour_wheel(wheel)
    figure.suptitle(f"{title}\npoint: direction of the rotated model {axis} axis; colour: tilt about it; "
                    "dot area: probability; circles: GT", fontsize=10)
    figure.tight_layout()
    return figure
