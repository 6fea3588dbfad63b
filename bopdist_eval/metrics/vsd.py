"""Visible Surface Discrepancy (VSD, SPEC §4b), as pure functions over distance images.

The definitions follow the BOP toolkit (bop_toolkit_lib/pose_error.py ``vsd`` with the "step"
cost, visibility.py in "bop19" mode, misc.py ``depth_im_to_dist_im_fast`` and
``overlapping_sphere_projections``)::

    V̄ = visible(D̄)                    GT: rendered, at most δ behind the test surface, or no depth there
    V̂ = visible(D̂) ∪ (V̄ ∩ [D̂ > 0])  the estimate: also where it covers the GT's visible surface
    e_VSD(τ) = (#{p ∈ V̂ ∩ V̄ : |D̂(p) - D̄(p)| / diameter >= τ} + #((V̂ ∪ V̄) \\ (V̂ ∩ V̄)))
               / #(V̂ ∪ V̄)

with e = 1 when the union is empty. D̂, D̄, D_test are distance images (distance to the camera
centre, 0 = nothing rendered / no measurement). The visibility difference is taken in float32 and the
pixel distances in float64, as the reference does. Every operation is per pixel, so the functions
take crops (any window of the image that holds both silhouettes) as well as whole images.

The renders themselves come from the caller (the evaluate layer): this module never renders.
"""

from __future__ import annotations

import numpy as np

#: BOP'19: visibility tolerance δ (mm; 5 for ITODD), misalignment tolerances τ (× diameter) and
#: correctness thresholds θ, built as the reference builds them (same floats).
VSD_DELTA = 15.0
VSD_TAUS = tuple(float(x) for x in np.arange(0.05, 0.51, 0.05))
VSD_THETAS = tuple(float(x) for x in np.arange(0.05, 0.51, 0.05))
#: The reference's per-dataset δ where it is not VSD_DELTA (eval_calc_errors.py ``vsd_deltas``).
VSD_DELTAS = {"itodd": 5.0}


def vsd_delta(dataset_name: str) -> float:
    """δ (mm) of a BOP dataset: 5 for ITODD, else 15."""
    return VSD_DELTAS.get(dataset_name, VSD_DELTA)


def depth_to_distance(depth: np.ndarray, K: np.ndarray, x0: int = 0, y0: int = 0) -> np.ndarray:
    """(h, w) depth (z, mm; 0 = none) -> (h, w) float64 distance to the camera centre (0 stays 0).

    The array is the window of the image whose top-left pixel is (x0, y0). Arithmetic as the
    reference's depth_im_to_dist_im_fast: ((u - cx) / fx · d)² + ((v - cy) / fy · d)² + d².
    """
    depth = np.asarray(depth)
    height, width = depth.shape
    K = np.asarray(K, dtype=np.float64)
    xs = (np.arange(x0, x0 + width, dtype=np.float64) - K[0, 2]) / np.float64(K[0, 0])
    ys = (np.arange(y0, y0 + height, dtype=np.float64) - K[1, 2]) / np.float64(K[1, 1])
    d = depth.astype(np.float64)
    return np.sqrt((xs[None, :] * d) ** 2 + (ys[:, None] * d) ** 2 + d ** 2)


def visible_mask(test_distance: np.ndarray, model_distance: np.ndarray, delta: float) -> np.ndarray:
    """BOP'19 visibility of a rendered model (estimate_visib_mask_gt, "bop19"): rendered, and at most
    ``delta`` behind the test surface or where the test depth is missing. Difference in float32."""
    difference = model_distance.astype(np.float32) - test_distance.astype(np.float32)
    return ((difference <= delta) | (test_distance == 0)) & (model_distance > 0)


def visible_mask_est(test_distance: np.ndarray, est_distance: np.ndarray, gt_visible: np.ndarray,
                     delta: float) -> np.ndarray:
    """The estimate's visibility (estimate_visib_mask_est): :func:`visible_mask`, plus its rendered
    pixels that lie in the GT's visible mask."""
    return visible_mask(test_distance, est_distance, delta) | (gt_visible & (est_distance > 0))


def vsd(test_distance: np.ndarray, est_distance: np.ndarray, gt_distance: np.ndarray, diameter: float,
        taus=VSD_TAUS, delta: float = VSD_DELTA) -> np.ndarray:
    """e_VSD for each τ: (T,) float64 in [0, 1] (all 1 when neither model is visible).

    test_distance, est_distance, gt_distance: (h, w) distance images of the same window (mm);
    diameter: the object's (mm), τ is relative to it."""
    gt_visible = visible_mask(test_distance, gt_distance, delta)
    est_visible = visible_mask_est(test_distance, est_distance, gt_visible, delta)
    inter = gt_visible & est_visible
    union_count = int(np.count_nonzero(gt_visible | est_visible))
    taus = np.asarray(taus, dtype=np.float64)
    if union_count == 0:
        return np.ones(len(taus))
    complement_count = union_count - int(np.count_nonzero(inter))
    distances = np.abs(gt_distance[inter].astype(np.float64) - est_distance[inter].astype(np.float64))
    distances /= diameter
    costs = (distances[None, :] >= taus[:, None]).sum(axis=1)
    return (costs + complement_count) / float(union_count)


def sphere_projections_overlap(radius: float, t1: np.ndarray, t2: np.ndarray) -> bool:
    """Whether the image projections of two spheres of ``radius`` centred at t1, t2 (camera frame)
    may overlap (the reference's approximate test, overlapping_sphere_projections): False makes
    the reference set e_VSD = 1 without rendering."""
    t1, t2 = np.asarray(t1, dtype=np.float64).ravel(), np.asarray(t2, dtype=np.float64).ravel()
    if t1[2] == 0 or t2[2] == 0:
        return False
    distance = np.linalg.norm((t1 / t1[2])[:2] - (t2 / t2[2])[:2])
    return bool(distance < radius * (1.0 / t1[2] + 1.0 / t2[2]))
