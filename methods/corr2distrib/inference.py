"""Corr2Distrib inference on one crop, stages 2-6 (METHOD.md, "Inference (online)").

Stage 1 (the networks) is done elsewhere; this module takes its outputs on one crop
(:class:`Stage1Output`) and the object's discretised model (:class:`PointSet`) and returns the pose
distribution: a set of poses ``(R, t)`` in the crop camera with their scores γ.

2. correspondences  S(I, x): mask pixels x and every model point X with
   p(X|x) >= τ_corr · max_Y p(Y|x)  (``tau_corr``; softmax over the model points)
3. hypotheses       R = ψ_LF(I, x) · P_f(X)  (R_{C<-L} · R_{L<-O} = R_{C<-O})
4. density filter   keep hypotheses whose SO(3) grid cell G_k (level ``k``) holds > τ_dens of them
5. grouping + PnP   one PnP-RANSAC per kept cell (the densest ``max_groups`` cells)
6. scoring          γ = γ_desc + γ_mask over the z-buffered projected model points; keep the poses
                    with γ >= τ_score · max γ  (``tau_score``)

Everything is numpy + OpenCV on arrays: pure functions, batched over pixels, hypotheses and
poses × points (chunked to bound memory); the only Python loops are over pixel chunks, PnP groups
and pose chunks. The pixel convention is OpenCV's: pixel (u, v) = (column, row) with pixel centres
at integer coordinates. OpenCV's thread count is the caller's choice (``cv2.setNumThreads``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import cv2
import numba
import numpy as np
import torch

from bopdist_eval.arrays import nonzero_2d
from bopdist_eval.geometry.rotations import rotation_vector_to_matrix
from bopdist_eval.geometry.so3_grid import rotation_to_cell

_PNP_FLAGS = {
    "ap3p": cv2.SOLVEPNP_AP3P,
    "p3p": cv2.SOLVEPNP_P3P,
    "epnp": cv2.SOLVEPNP_EPNP,
    "sqpnp": cv2.SOLVEPNP_SQPNP,
    "iterative": cv2.SOLVEPNP_ITERATIVE,
}


# --------------------------------------------------------------------------------------------
# Records
# --------------------------------------------------------------------------------------------


#: The number of rotation hypotheses of a crop in the paper's setting, the anchor of a relative τ_dens
#: (InferenceParams.dens_reference): median 3,632 mask pixels at 96 px and 5.6 matches per pixel at
#: 3,000 points (τ_corr 0.65; the bundled weights on the synthetic test split), scaled to the paper's
#: 224 px crops ((224 / 96)^2) and 50,000 points (x 16.7). An estimate: docs/corr2distrib.md.
PAPER_HYPOTHESES = 1_860_000

#: PnP poses farther than this (mm) are dropped as degenerate.
MAX_TRANSLATION_MM = 1e5


@dataclass(frozen=True, eq=False)
class Stage1Output:
    """Network outputs on one crop, all in the crop's (virtual) camera frame.

    mask: (H, W) float32 visible-mask probability; amodal: (H, W) float32 amodal-mask probability
    (the whole object, occluded parts included; None when not given); descriptors: (H, W, E) float32 query
    descriptors ψ_d; frames: (H, W, 3, 3) float32 local frames ψ_LF = R_{C<-L} (crop camera <-
    local frame, already converted from allocentric to the crop camera); K: (3, 3) crop camera
    intrinsics (pixel (u, v) = column, row; pixel centres at integer coordinates).
    """

    mask: np.ndarray
    descriptors: np.ndarray
    frames: np.ndarray
    K: np.ndarray
    amodal: np.ndarray | None = None

    def __post_init__(self):
        mask = np.asarray(self.mask, dtype=np.float32)
        if self.amodal is not None:
            amodal = np.asarray(self.amodal, dtype=np.float32)
            if amodal.shape != mask.shape:
                raise ValueError(f"stage-1 amodal mask has shape {amodal.shape}, expected {mask.shape} like the mask")
            object.__setattr__(self, "amodal", amodal)
        if mask.ndim != 2:
            raise ValueError(f"stage-1 mask has shape {mask.shape}, expected (H, W)")
        height, width = mask.shape
        descriptors = np.asarray(self.descriptors, dtype=np.float32)
        if descriptors.ndim != 3 or descriptors.shape[:2] != (height, width):
            raise ValueError(f"stage-1 descriptors have shape {descriptors.shape}, "
                             f"expected ({height}, {width}, E) like the mask")
        frames = np.asarray(self.frames, dtype=np.float32)
        if frames.shape != (height, width, 3, 3):
            raise ValueError(f"stage-1 frames have shape {frames.shape}, expected ({height}, {width}, 3, 3)")
        K = np.asarray(self.K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"crop intrinsics K have shape {K.shape}, expected (3, 3)")
        for name, value in (("mask", mask), ("descriptors", descriptors), ("frames", frames), ("K", K)):
            object.__setattr__(self, name, value)

    @property
    def height(self) -> int:
        return self.mask.shape[0]

    @property
    def width(self) -> int:
        return self.mask.shape[1]


@dataclass(frozen=True, eq=False)
class PointSet:
    """The discretised model P: points (N, 3) float mm in the model frame, keys (N, E) float32 key
    descriptors φ_d(X), frames (N, 3, 3) float32 key local frames R_{L<-O} = φ_LF(X)."""

    points: np.ndarray
    keys: np.ndarray
    frames: np.ndarray

    def __post_init__(self):
        points = np.asarray(self.points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"point set points have shape {points.shape}, expected (N, 3)")
        count = len(points)
        keys = np.asarray(self.keys, dtype=np.float32)
        if keys.ndim != 2 or len(keys) != count:
            raise ValueError(f"point set keys have shape {keys.shape}, expected ({count}, E)")
        frames = np.asarray(self.frames, dtype=np.float32)
        if frames.shape != (count, 3, 3):
            raise ValueError(f"point set frames have shape {frames.shape}, expected ({count}, 3, 3)")
        for name, value in (("points", points), ("keys", keys), ("frames", frames)):
            object.__setattr__(self, name, value)

    def __len__(self) -> int:
        return len(self.points)


@dataclass(frozen=True)
class InferenceParams:
    """Parameters of stages 2-6. The paper's four swept symbols keep their names.

    k (k): HEALPix SO(3) grid level, 72 * 8^k cells (k = 4: 294,912 cells, at most 5.0° from a
        rotation to its cell centre; k = 2: 4,608 cells). Default 2, not the paper's 4: a cell must be
        about as wide as the local frames' scatter for a mode to gather in it, and the bundled
        network's frames scatter by ~14° per pixel (~24° for the 18,000-step network it was first
        chosen with); k = 2 was the best level on the validation split for the 18,000- and the
        26,000-step networks (docs/corr2distrib.md). A network with frames good to a few degrees wants k = 4.
    tau_corr (τ_corr): keep X with p(X|x) >= tau_corr * max_Y p(Y|x).
    tau_dens (τ_dens): keep hypotheses whose cell holds MORE than tau_dens hypotheses.
    tau_score (τ_score): keep poses with γ >= tau_score * max γ.
    dens_reference: what τ_dens counts against. None: τ_dens is an absolute number of hypotheses
        per cell (the paper's literal reading). A number H_ref: the threshold is τ_dens · H / H_ref
        for a crop with H hypotheses, so that τ_dens keeps its meaning across crop resolutions and
        point counts (a mode's cell collects a share of the hypotheses, not a number): τ_dens = 10
        means what 10 meant in a crop with H_ref hypotheses. :data:`PAPER_HYPOTHESES` is the anchor
        (the paper's setting, estimated there). Default None: the relative reading changed nothing
        at k <= 3 in our crops (max_groups selects first; docs/corr2distrib.md).
    score_mask: the mask γ_mask reads: "visible" (the paper's ψ_M) or "amodal" (the amodal channel:
        a correct pose whose points are hidden by another object is not penalised there; the
        z-buffer only removes the object's own hidden points).
    mask_threshold: pixels with mask probability >= this are queried for correspondences.
    max_matches_per_pixel: at most this many of a pixel's τ_corr matches make hypotheses, drawn
        uniformly (:func:`limit_matches_per_row`). τ_corr alone keeps a whole ring of points on a
        continuous symmetry (~80 of 3,000 points) and most of P where a descriptor is flat; 64
        keeps the ring's spread and bounds the hypotheses at about 64 per pixel.
    max_groups: PnP on at most this many cells, densest first (ties: lower cell index). 128 because
        a well-localised mode spreads over a handful of neighbouring cells (one pose each), and a
        continuous symmetry spreads its hypotheses along a ring of ~2π / 4.5° ≈ 80 cells at k = 4:
        128 covers that ring, or ~10-20 discrete modes, at ~0.2-0.4 ms per group (measured 7 ms
        for 40 groups of up to 256 points, 1 thread).
        Cells beyond the 128 densest have little support and would mostly be cut by τ_score.
    max_group_points: a group with more correspondences is thinned to this many, evenly spaced in
        pixel order (so spatially spread); RANSAC cost grows with the group, accuracy hardly does.
    pnp_method / pnp_fallback: OpenCV solver for the RANSAC minimal sets ("ap3p", "p3p", "epnp",
        "sqpnp", "iterative"); the fallback is tried when the first finds no pose (None: none).
    ransac_reprojection_error: inlier threshold in crop pixels. 4 px ≈ the model point spacing in
        96-128 px crops (2k-5k points) plus the descriptor's neighbour ambiguity.
    ransac_iterations / ransac_confidence: RANSAC budget; OpenCV stops early once the confidence
        is reached.
    min_inliers: poses with fewer RANSAC inliers are dropped (a 4-point minimal set is always
        self-consistent, so 4 inliers prove nothing).
    refine: Levenberg-Marquardt refinement of each pose on its inliers (cv2.solvePnPRefineLM).
        Off: OpenCV already refits each pose on its inliers (EPnP after AP3P), and LM doubled
        the PnP time without changing the top pose's error on the synthetic crops.
    refine_matches / refine_points: refit each pose that τ_score keeps on every correspondence of the crop
        that it explains (reprojection error under ransac_reprojection_error, at most refine_points
        of them, evenly spaced; Levenberg-Marquardt from the group's pose), twice: the group (one
        SO(3) cell) only proposes the pose, the crop's other matches of the same mode pin it down
        (the paper spends most of its time in a refinement stage; this is a cheap stand-in); the
        refit poses are scored again and τ_score applied again among them.
    zbuffer_splat_radius / zbuffer_tolerance_px: the scoring z-buffer. A projected point is
        visible if its depth is within the tolerance of the nearest point projecting onto its pixel
        or, with splat radius r, onto any pixel within r (Chebyshev) of it. The tolerance is in
        pixel footprints at the object, tolerance_px * t_z / f mm per pose (scale-free across
        crops). (0, 0) is the plain point z-buffer: only the nearest point per pixel (and exact
        ties). The default (1, 3) is there because the model points are sparse (2k-5k points, about
        one front point per mask pixel): in a plain z-buffer back-face points show through the gaps
        between front points; on the test box a third of the "visible" points were back-face ones,
        and r = 1 cuts that to ~3% (γ_desc of the true pose 0.14 -> 0.73). The 3-footprint
        tolerance keeps slanted front surfaces (depth changing by up to ~2 footprints per pixel at
        60 deg) from hiding themselves; surfaces behind by more than ~3 footprints (5 mm at
        t_z / f = 1.7 mm) are hidden.
    score_descriptors_outside_mask: γ_desc at pixels outside the predicted mask. True (default,
        the paper's γ_desc: the mean over all visible projected points): log p from the softmax over
        the points there too. False: log p there is taken as uniform, -log N, a zero term (the
        descriptors were only trained on object pixels, and each extra pixel costs N exps); measured
        on the validation split, the paper's version is slightly better on P and R and costs ~40 ms
        more per crop (docs/corr2distrib.md).
    chunk_pixels: mask pixels per matching chunk ((chunk_pixels, N) float32 exp buffer; 128 keeps
        it in cache, measured ~1.5x faster than 512 at N = 4000).
    chunk_elements: poses × points per scoring chunk (200k: ~25% faster than 1M at N = 4000,
        the (P, N) temporaries stay nearer the cache).
    seed: cv2.setRNGSeed before every RANSAC call, so each group's result is deterministic and
        independent of the others.
    """

    k: int = 2
    tau_corr: float = 0.65
    tau_dens: float = 10
    tau_score: float = 0.9
    dens_reference: float | None = None
    score_mask: str = "visible"
    mask_threshold: float = 0.5
    max_matches_per_pixel: int = 64
    max_groups: int = 128
    max_group_points: int = 256
    pnp_method: str = "ap3p"
    pnp_fallback: str | None = "epnp"
    ransac_reprojection_error: float = 4.0
    ransac_iterations: int = 150
    ransac_confidence: float = 0.99
    min_inliers: int = 6
    refine: bool = False
    refine_matches: bool = True
    refine_points: int = 256
    zbuffer_splat_radius: int = 1
    zbuffer_tolerance_px: float = 3.0
    score_descriptors_outside_mask: bool = True
    chunk_pixels: int = 128
    chunk_elements: int = 200_000
    seed: int = 0

    def __post_init__(self):
        if int(self.k) != self.k or not 0 <= self.k <= 9:
            raise ValueError(f"k (grid level) must be an integer in 0..9, got {self.k}")
        if not 0.0 < self.tau_corr <= 1.0:
            raise ValueError(f"tau_corr must be in (0, 1], got {self.tau_corr}")
        if self.tau_dens < 0:
            raise ValueError(f"tau_dens must be >= 0, got {self.tau_dens}")
        if self.dens_reference is not None and not self.dens_reference > 0:
            raise ValueError(f"dens_reference must be > 0 hypotheses (or None), got {self.dens_reference}")
        if self.score_mask not in ("visible", "amodal"):
            raise ValueError(f"score_mask must be visible or amodal, got {self.score_mask!r}")
        if not 0.0 <= self.tau_score <= 1.0:
            raise ValueError(f"tau_score must be in [0, 1], got {self.tau_score}")
        for name in ("pnp_method", "pnp_fallback"):
            value = getattr(self, name)
            if value is not None and value not in _PNP_FLAGS:
                raise ValueError(f"{name} {value!r} is not one of {', '.join(_PNP_FLAGS)}")
        for name in ("max_groups", "max_matches_per_pixel", "max_group_points", "ransac_iterations", "chunk_pixels",
                     "chunk_elements"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.zbuffer_splat_radius < 0 or self.zbuffer_tolerance_px < 0:
            raise ValueError("zbuffer_splat_radius and zbuffer_tolerance_px must be >= 0, got "
                             f"{self.zbuffer_splat_radius} and {self.zbuffer_tolerance_px}")
        if self.max_group_points < 4:
            raise ValueError(f"max_group_points must be >= 4 (PnP needs 4 points), got {self.max_group_points}")


@dataclass(frozen=True, eq=False)
class Correspondences:
    """Stage 2 output. pixel (C,) int64 flat pixel index (row * W + column); uv (C, 2) float64
    pixel coordinates (column, row); point (C,) int64 model point index. The correspondences are
    ordered by pixel (row-major), then by point index. mask_pixel (M,) int64 flat indices of the
    mask pixels, row (C,) int64 each correspondence's index into them; log_normaliser (M,) float32 logsumexp over the model points of the logits at each
    mask pixel, so log p(X|x) = ψ_d(x)·φ_d(X) - log_normaliser (scoring recomputes the few logits
    it needs instead of keeping the (M, N) matrix: 40 MB at 2000 pixels x 5000 points)."""

    pixel: np.ndarray
    uv: np.ndarray
    point: np.ndarray
    mask_pixel: np.ndarray
    row: np.ndarray
    log_normaliser: np.ndarray

    @classmethod
    def from_arrays(cls, row: np.ndarray, point: np.ndarray, mask_pixel: np.ndarray, log_normaliser: np.ndarray,
                    width: int) -> "Correspondences":
        """From the matches as (row into mask_pixel, point) pairs (what the method's cache stores)."""
        mask_pixel = np.asarray(mask_pixel, dtype=np.int64)
        row = np.asarray(row, dtype=np.int64)
        pixel = mask_pixel[row]
        uv = np.stack([pixel % width, pixel // width], axis=1).astype(np.float64)
        return cls(pixel=pixel, uv=uv, point=np.asarray(point, dtype=np.int64), mask_pixel=mask_pixel, row=row,
                   log_normaliser=np.asarray(log_normaliser, dtype=np.float32))


@dataclass(frozen=True, eq=False)
class InferenceResult:
    """The pose distribution of one crop, sorted by score descending.

    R (n, 3, 3) R_{C<-O}, t (n, 3) mm, in the crop camera; scores (n,) γ = gamma_desc + gamma_mask
    (each (n,)); timing: seconds per stage ("correspondences", "hypotheses", "density", "pnp",
    "scoring"); counts: diagnostics ("mask_pixels", "correspondences", "hypotheses_kept",
    "dense_cells", "groups", "pnp_poses", "poses_before_score", "poses_after_score").
    """

    R: np.ndarray
    t: np.ndarray
    scores: np.ndarray
    gamma_desc: np.ndarray
    gamma_mask: np.ndarray
    timing: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.scores)


# --------------------------------------------------------------------------------------------
# Stage 2: correspondences
# --------------------------------------------------------------------------------------------


def _log_sum_exp(logits: np.ndarray, best: np.ndarray) -> np.ndarray:
    """logsumexp per row of logits (c, N) given their maxima best (c, 1); overwrites logits.

    The exponentials are torch's (in place on the same memory): its vectorised float32 exp takes
    1.1 ns per element on one core here, numpy's 2.6 ns, and stages 2 and 6 spend most of their
    time in them (bench/bench_corr2distrib.py)."""
    logits -= best
    torch.exp(torch.from_numpy(logits), out=torch.from_numpy(logits))
    return best[:, 0] + np.log(logits.sum(axis=1))


def select_correspondences(query: np.ndarray, keys: np.ndarray, tau_corr: float,
                           chunk_pixels: int = 128) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All (pixel, point) pairs with p(X|x) >= τ_corr · max_Y p(Y|x), p = softmax over the points.

    query (M, E) float32 pixel descriptors, keys (N, E) float32. The ratio test is
    logit(X) >= max_Y logit(Y) + log τ_corr (the softmax normaliser cancels). Returns
    (row (C,) int64 index into query, point (C,) int64, log_normaliser (M,) float32, the
    logsumexp of the logits per row). Chunked over pixels (the chunk's buffer stays in cache).
    """
    query = np.asarray(query, dtype=np.float32)
    keys_t = np.ascontiguousarray(np.asarray(keys, dtype=np.float32).T)
    log_ratio = np.float32(np.log(tau_corr))
    normaliser = np.empty(len(query), dtype=np.float32)
    logits_buffer = np.empty((min(chunk_pixels, len(query)), keys_t.shape[1]), dtype=np.float32)
    rows, points = [], []
    for start in range(0, len(query), chunk_pixels):
        block = query[start:start + chunk_pixels]
        logits = logits_buffer[:len(block)]
        np.matmul(block, keys_t, out=logits)  # (c, N)
        best = logits.max(axis=1, keepdims=True)
        row, point = nonzero_2d(logits >= best + log_ratio)
        rows.append(row + start)
        points.append(point)
        normaliser[start:start + len(block)] = _log_sum_exp(logits, best)
    if not rows:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), normaliser
    return np.concatenate(rows).astype(np.int64), np.concatenate(points).astype(np.int64), normaliser


def log_normaliser(query: np.ndarray, keys: np.ndarray, chunk_pixels: int = 128) -> np.ndarray:
    """logsumexp_Y (query @ keys.T) per row: (M,) float32 for query (M, E), keys (N, E); the same
    numbers as :func:`select_correspondences`' normalisers, without selecting matches."""
    query = np.asarray(query, dtype=np.float32)
    keys_t = np.ascontiguousarray(np.asarray(keys, dtype=np.float32).T)
    normaliser = np.empty(len(query), dtype=np.float32)
    logits_buffer = np.empty((min(chunk_pixels, len(query)), keys_t.shape[1]), dtype=np.float32)
    for start in range(0, len(query), chunk_pixels):
        block = query[start:start + chunk_pixels]
        logits = logits_buffer[:len(block)]
        np.matmul(block, keys_t, out=logits)
        normaliser[start:start + len(block)] = _log_sum_exp(logits, logits.max(axis=1, keepdims=True))
    return normaliser


def limit_matches_per_row(row: np.ndarray, point: np.ndarray, limit: int, seed: int = 0
                          ) -> tuple[np.ndarray, np.ndarray]:
    """About ``limit`` matches per row (C,) ordered by row: each match of a row with n > limit
    matches is kept with probability limit / n (deterministic for a seed; order kept).

    Uniform thinning, not the top ``limit`` logits: on a continuous symmetry a pixel's matches are
    a ring of equally likely points, and the top logits would favour whichever part of the ring
    the keys happen to score highest, for every pixel alike. Bernoulli thinning costs one random
    number per match of the crowded rows (no sort).
    """
    if len(row) == 0:
        return row, point
    counts = np.bincount(row)
    if counts.max() <= limit:
        return row, point
    crowded = np.flatnonzero(counts[row] > limit)
    keep = np.ones(len(row), dtype=bool)
    draw = np.random.default_rng(seed).random(len(crowded))
    keep[crowded] = draw * counts[row[crowded]] < limit
    return row[keep], point[keep]


def find_correspondences(stage1: Stage1Output, points: PointSet, params: InferenceParams) -> Correspondences:
    """Stage 2 on a crop: query the pixels with mask >= params.mask_threshold (see
    :func:`select_correspondences`), at most params.max_matches_per_pixel matches per pixel."""
    mask_pixel = np.flatnonzero(stage1.mask.ravel() >= params.mask_threshold).astype(np.int64)
    query = stage1.descriptors.reshape(-1, stage1.descriptors.shape[-1])[mask_pixel]
    row, point, normaliser = select_correspondences(query, points.keys, params.tau_corr, params.chunk_pixels)
    row, point = limit_matches_per_row(row, point, params.max_matches_per_pixel, params.seed)
    return Correspondences.from_arrays(row, point, mask_pixel, normaliser, stage1.width)


# --------------------------------------------------------------------------------------------
# Stages 3-4: rotation hypotheses and the density filter
# --------------------------------------------------------------------------------------------


def rotation_hypotheses(pixel_frames: np.ndarray, point_frames: np.ndarray) -> np.ndarray:
    """R_{C<-O} = ψ_LF(x) · P_f(X): (C, 3, 3) from pixel frames R_{C<-L} (C, 3, 3) and point frames
    R_{L<-O} (C, 3, 3), one pair per correspondence."""
    return np.matmul(pixel_frames, point_frames)


def density_filter(R: np.ndarray, k: int, tau_dens: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bin hypotheses R (C, 3, 3) in the SO(3) grid G_k; a hypothesis is kept if its cell holds
    more than τ_dens hypotheses.

    Returns (cells (U,) int64 distinct occupied cells ascending, counts (U,) hypotheses per cell,
    cell_of (C,) int64 index into ``cells`` of each hypothesis). Kept: ``counts[cell_of] > tau_dens``.
    """
    if len(R) == 0:
        empty = np.zeros(0, np.int64)
        return empty, empty, empty
    cell = rotation_to_cell(R, k)
    cells, cell_of, counts = np.unique(cell, return_inverse=True, return_counts=True)
    return cells, counts, cell_of.reshape(-1)


def density_threshold(params: InferenceParams, hypotheses: int) -> float:
    """The count a cell must exceed to be kept: τ_dens, or τ_dens · H / H_ref (params.dens_reference)."""
    if params.dens_reference is None:
        return float(params.tau_dens)
    return float(params.tau_dens) * hypotheses / float(params.dens_reference)


def dense_groups(counts: np.ndarray, cell_of: np.ndarray, tau_dens: float, max_groups: int) -> list[np.ndarray]:
    """Hypothesis indices per dense cell (count > τ_dens): at most ``max_groups`` groups, densest
    first (ties: lower cell), each group's indices ascending. counts (U,), cell_of (C,)."""
    dense = np.flatnonzero(counts > tau_dens)
    dense = dense[np.argsort(-counts[dense], kind="stable")][:max_groups]
    order = np.argsort(cell_of, kind="stable")  # hypotheses grouped by cell, ascending within
    starts = np.concatenate([[0], np.cumsum(counts)])
    return [order[starts[u]:starts[u + 1]] for u in dense]


# --------------------------------------------------------------------------------------------
# Stage 5: PnP per group
# --------------------------------------------------------------------------------------------


def _solve_pnp_ransac(object_points: np.ndarray, image_points: np.ndarray, K: np.ndarray,
                      method: str, params: InferenceParams):
    """(rvec (3,), tvec (3,), inliers (m,)) or None."""
    cv2.setRNGSeed(params.seed)
    try:
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            object_points, image_points, K, None,
            iterationsCount=params.ransac_iterations,
            reprojectionError=params.ransac_reprojection_error,
            confidence=params.ransac_confidence, flags=_PNP_FLAGS[method])
    except cv2.error:  # degenerate configurations (collinear, repeated points)
        return None
    if not ok or inliers is None or len(inliers) < params.min_inliers:
        return None
    return rvec.reshape(3), tvec.reshape(3), inliers.reshape(-1)


def solve_group_poses(uv: np.ndarray, model_points: np.ndarray, K: np.ndarray, groups: list[np.ndarray],
                      params: InferenceParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PnP-RANSAC per group of correspondences.

    uv (C, 2) pixel coordinates, model_points (C, 3) mm (the correspondences' 3D points), K (3, 3),
    groups: index arrays into the correspondences. Groups under 4 points are skipped; poses with
    t_z <= 0, non-finite values or |t| >= MAX_TRANSLATION_MM are dropped. Returns (R (G, 3, 3), t (G, 3) mm, group (G,) int64
    index into ``groups`` of each pose), in group order.
    """
    K = np.asarray(K, dtype=np.float64)
    rvecs, tvecs, solved = [], [], []
    methods = [params.pnp_method]
    if params.pnp_fallback not in (None, params.pnp_method):
        methods.append(params.pnp_fallback)
    for index, members in enumerate(groups):
        if len(members) < 4:
            continue
        if len(members) > params.max_group_points:
            members = members[np.linspace(0, len(members) - 1, params.max_group_points).round().astype(np.int64)]
        object_points = np.ascontiguousarray(model_points[members], dtype=np.float64)
        image_points = np.ascontiguousarray(uv[members], dtype=np.float64)
        for method in methods:
            found = _solve_pnp_ransac(object_points, image_points, K, method, params)
            if found is not None:
                break
        if found is None:
            continue
        rvec, tvec, inliers = found
        if params.refine and len(inliers) >= 4:
            rvec, tvec = cv2.solvePnPRefineLM(object_points[inliers], image_points[inliers], K, None,
                                              rvec.reshape(3, 1).copy(), tvec.reshape(3, 1).copy())
        rvecs.append(np.reshape(rvec, 3))
        tvecs.append(np.reshape(tvec, 3))
        solved.append(index)
    if not solved:
        return np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0, np.int64)
    R = rotation_vector_to_matrix(np.asarray(rvecs))
    t = np.asarray(tvecs)
    # A degenerate group can put the object kilometres away: not a pose of anything in the crop.
    good = (np.isfinite(R).all(axis=(1, 2)) & np.isfinite(t).all(axis=1) & (t[:, 2] > 0)
            & (np.abs(t).max(axis=1, initial=0.0) < MAX_TRANSLATION_MM))
    return R[good], t[good], np.asarray(solved, dtype=np.int64)[good]


def refine_on_matches(R: np.ndarray, t: np.ndarray, uv: np.ndarray, model_points: np.ndarray, K: np.ndarray,
                      params: InferenceParams, rounds: int = 2, pixel: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Each pose (R (P, 3, 3), t (P, 3)) refit on the correspondences (uv (C, 2), model_points (C, 3))
    it explains (:attr:`InferenceParams.refine_matches`): of each pixel's matches (pixel (C,), the
    correspondences' pixel ids; None: every correspondence its own), the one the pose reprojects
    best, if within ransac_reprojection_error (a pixel's several near-miss matches would otherwise
    all pull on the pose). A pose with fewer than min_inliers of them, or whose refit is not finite
    or puts the object behind the camera, is kept as it was."""
    K = np.asarray(K, dtype=np.float64)
    R_out, t_out = np.array(R, dtype=np.float64), np.array(t, dtype=np.float64)
    X = np.ascontiguousarray(model_points, dtype=np.float64)
    uv = np.ascontiguousarray(uv, dtype=np.float64)
    # Coordinates as rows (3, C), projected and tested in one compiled pass (a matrix product, 8 numpy
    # passes and a lexsort before: 3x slower at the ~80,000 matches of a crop).
    X_rows, u_observed, v_observed = np.ascontiguousarray(X.T), uv[:, 0].copy(), uv[:, 1].copy()
    limit = params.ransac_reprojection_error ** 2
    pixel = np.empty(0, dtype=np.int64) if pixel is None else np.ascontiguousarray(pixel, dtype=np.int64)
    if len(pixel) and (len(pixel) != len(uv) or pixel.min() < 0):
        raise ValueError(f"pixel: one id >= 0 per correspondence expected, got {len(pixel)} for {len(uv)}")
    slots = int(pixel.max()) + 1 if len(pixel) else 0
    best_error, best_index = np.empty(slots), np.full(slots, -1, dtype=np.int64)  # the kernel's scratch
    for i in range(len(R_out)):
        rvec, tvec = cv2.Rodrigues(R_out[i])[0], t_out[i].reshape(3, 1).copy()
        refit = False
        for _ in range(rounds):
            inliers = _explained_matches(K @ cv2.Rodrigues(rvec)[0], (K @ tvec).reshape(3), X_rows, u_observed,
                                         v_observed, pixel, limit, best_error, best_index)
            if len(inliers) < params.min_inliers:
                break
            if len(inliers) > params.refine_points:
                inliers = inliers[np.linspace(0, len(inliers) - 1, params.refine_points).round().astype(np.int64)]
            new_rvec, new_tvec = cv2.solvePnPRefineLM(X[inliers], uv[inliers], K, None, rvec.copy(), tvec.copy())
            if not (np.isfinite(new_rvec).all() and np.isfinite(new_tvec).all() and new_tvec[2, 0] > 0):
                break
            rvec, tvec, refit = new_rvec, new_tvec, True
        if refit:
            R_out[i], t_out[i] = cv2.Rodrigues(rvec)[0], tvec.reshape(3)
    return R_out, t_out


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def _explained_matches(KR, Kt, X_rows, u_observed, v_observed, pixel, limit, best_error, best_index):
    """The correspondences a pose explains, for :func:`refine_on_matches`, compiled: those in front of the
    camera whose squared reprojection error (K R (3, 3) @ X_rows (3, C) + K t (3,), float64) is under limit;
    with pixel ids (C,) (>= 0; empty: every correspondence its own pixel), of each pixel's the one with the
    least error (the first of equal ones). Returns their indices, ascending. best_error / best_index
    (max pixel id + 1,) are scratch; best_index must be -1 everywhere, and is again on return.

    The projection is rounded per operation; numpy's matrix product (BLAS) may fuse multiply-adds, so
    an error within a few ulp of the limit, or two matches of a pixel within a few ulp of each other,
    could be decided otherwise than by the whole-array version this replaced (on the test split all
    35,627 poses came out the same)."""
    count = X_rows.shape[1]
    errors = np.empty(count)  # first a branch-free pass over every correspondence (SIMD), then the selection
    for c in range(count):
        x, y, z = X_rows[0, c], X_rows[1, c], X_rows[2, c]
        depth = KR[2, 0] * x + KR[2, 1] * y + KR[2, 2] * z + Kt[2]
        inverse_depth = 1.0 / depth
        du = (KR[0, 0] * x + KR[0, 1] * y + KR[0, 2] * z + Kt[0]) * inverse_depth - u_observed[c]
        dv = (KR[1, 0] * x + KR[1, 1] * y + KR[1, 2] * z + Kt[1]) * inverse_depth - v_observed[c]
        error = du * du + dv * dv
        errors[c] = error if depth > 0 else np.inf
    chosen = np.empty(count, dtype=np.int64)
    found = 0
    per_pixel = pixel.shape[0] > 0
    for c in range(count):
        error = errors[c]
        if not error < limit:
            continue
        if not per_pixel:
            chosen[found] = c
            found += 1
            continue
        p = pixel[c]
        if best_index[p] < 0:
            chosen[found] = p  # the pixels with an inlier, in order of first inlier
            found += 1
            best_index[p], best_error[p] = c, error
        elif error < best_error[p]:
            best_index[p], best_error[p] = c, error
    if per_pixel:
        for i in range(found):
            p = chosen[i]
            chosen[i] = best_index[p]
            best_index[p] = -1
        chosen[:found].sort()
    return chosen[:found].copy()


# --------------------------------------------------------------------------------------------
# Stage 6: scoring
# --------------------------------------------------------------------------------------------


def homogeneous_pixels(model_points: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Homogeneous pixels K (R X + t) of model points (N, 3) under poses R (P, 3, 3), t (P, 3): (P, 3, N)
    float32, one matrix product; K's last row is (0, 0, 1), so the third coordinate is the depth."""
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    t = np.asarray(t, dtype=np.float64).reshape(-1, 3)
    K = np.asarray(K, dtype=np.float64)
    poses, count = len(R), len(model_points)
    projection = (K @ R).astype(np.float32).reshape(poses * 3, 3)
    offset = (t @ K.T).astype(np.float32)
    homogeneous = (projection @ np.asarray(model_points, dtype=np.float32).T).reshape(poses, 3, count)
    homogeneous += offset[:, :, None]
    return homogeneous


def visible_projections(model_points: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray,
                        height: int, width: int, depth_tolerance: float | np.ndarray = 0.0,
                        splat_radius: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Z-buffered projections of all model points under every pose.

    model_points (N, 3) mm, R (P, 3, 3), t (P, 3) mm, K (3, 3). A point counts if it lies in front
    of the camera (z > 0), projects inside the crop (nearest pixel centre = round(u), round(v)) and
    its depth is within ``depth_tolerance`` mm (scalar or (P,) per pose) of the nearest point
    projecting onto the same pixel under the same pose (0: only the nearest, and exact ties).
    With ``splat_radius`` r > 0 a point also occludes the (2r + 1)^2 pixels around its own (a
    point stands for a surface patch, so sparse front points no longer let back-face points show
    through their gaps; then use a tolerance of a few pixel footprints, so that slanted front
    surfaces do not hide themselves). Returns (pose (V,), point (V,), pixel (V,)) int64,
    pixel = row * width + column, ordered by pose then point.
    """
    homogeneous = homogeneous_pixels(model_points, R, t, K)
    tolerance = np.broadcast_to(np.asarray(depth_tolerance, dtype=np.float32), (len(homogeneous),))
    return _zbuffer_visible(homogeneous, int(height), int(width), np.ascontiguousarray(tolerance),
                            int(splat_radius))


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def _zbuffer_visible(homogeneous, height, width, tolerance, radius):
    """The z-buffer of :func:`visible_projections`, one pose at a time, in its float32 arithmetic.

    homogeneous (P, 3, N) float32 K (R X + t); tolerance (P,) float32. Per pose: each point's pixel
    and depth when it is inside (depth > 0, -0.5 <= u < width - 0.5, likewise v), the nearest
    depth per pixel, then the points whose depth is <= the nearest over their pixel's (2r + 1)^2
    window (outside the crop: +inf) plus the tolerance. Returns (pose, point, pixel) int64.
    """
    poses, _, count = homogeneous.shape
    nearest = np.empty(height * width, dtype=np.float32)
    where = np.empty(count, dtype=np.int64)
    depth_of = np.empty(count, dtype=np.float32)
    pose_out = np.empty(poses * count, dtype=np.int64)
    point_out = np.empty(poses * count, dtype=np.int64)
    pixel_out = np.empty(poses * count, dtype=np.int64)
    total = 0
    inf, half = np.float32(np.inf), np.float32(0.5)
    for p in range(poses):
        nearest[:] = inf
        for n in range(count):
            depth = homogeneous[p, 2, n]
            inverse = np.float32(1) / depth
            u = homogeneous[p, 0, n] * inverse
            v = homogeneous[p, 1, n] * inverse
            # The nearest pixel centre round(u) is inside iff -0.5 <= u < width - 0.5 (NaN fails);
            # u + 0.5 >= 0 there, so truncation is the floor. (In float32, 0.49999997 + 0.5 rounds to
            # 1: on a crop 1 pixel high or wide such a point would land outside; it is dropped.)
            row, column = -1, -1
            if depth > 0 and u >= -0.5 and u < width - 0.5 and v >= -0.5 and v < height - 0.5:
                row, column = np.int32(v + half), np.int32(u + half)
            if 0 <= row < height and 0 <= column < width:
                pixel = np.int64(row) * width + column
                where[n], depth_of[n] = pixel, depth
                if depth < nearest[pixel]:
                    nearest[pixel] = depth
            else:
                where[n] = -1
        slack = tolerance[p]
        for n in range(count):
            pixel = where[n]
            if pixel < 0:
                continue
            front = nearest[pixel]
            if radius > 0:
                row, column = pixel // width, pixel % width
                for r in range(max(0, row - radius), min(height, row + radius + 1)):
                    for c in range(max(0, column - radius), min(width, column + radius + 1)):
                        front = min(front, nearest[r * width + c])
            if depth_of[n] <= front + slack:
                pose_out[total], point_out[total], pixel_out[total] = p, n, pixel
                total += 1
    return pose_out[:total], point_out[:total], pixel_out[:total]


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the z-buffer, refit and scoring kernels: ``make install`` runs it once."""
    visible_projections(np.zeros((1, 3)), np.eye(3)[None], np.array([[0.0, 0.0, 100.0]]), np.eye(3), 2, 2, 0.0, 1)
    _explained_matches(np.eye(3), np.ones(3), np.ones((3, 1)), np.ones(1), np.ones(1), np.zeros(1, dtype=np.int64),
                       1.0, np.empty(1), np.full(1, -1, dtype=np.int64))
    one = np.zeros(1, dtype=np.int64)
    _score_sums(one, one, one, 1, np.ones((1, 2), np.float32), np.ones((1, 2), np.float32), one,
                np.zeros(1, np.float32), np.zeros(1, np.float32), True, np.float32(0.0), np.ones(1, np.float32))


def score_poses(R: np.ndarray, t: np.ndarray, stage1: Stage1Output, points: PointSet,
                params: InferenceParams, matches: Correspondences | None = None,
                outside_normaliser: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """γ_desc and γ_mask (each (P,)) of poses R (P, 3, 3), t (P, 3) mm.

    Over the visible projected model points (:func:`visible_projections`, tolerance
    params.zbuffer_tolerance_px * t_z / f): γ_desc = mean log p(X | pixel) / log N + 1 (1 for a
    certain match, 0 for a uniform softmax), γ_mask = mean mask probability at the pixels. Poses
    with no visible point get -inf for both. log p at the mask pixels is the logit less stage 2's
    normaliser (``matches``; recomputed when None). At other pixels it is taken as uniform, -log N (a zero
    term), unless params.score_descriptors_outside_mask. Chunked over poses
    (params.chunk_elements poses × points at once). outside_normaliser: an (H * W,) float32 array,
    NaN where not yet known, that keeps the softmax normalisers of the pixels outside the mask
    between calls on the same crop (filled here as needed; None: a new one).
    """
    height, width = stage1.height, stage1.width
    if matches is None:
        matches = find_correspondences(stage1, points, params)
    count = len(points)
    row_of_pixel = np.full(height * width, -1, dtype=np.int64)
    row_of_pixel[matches.mask_pixel] = np.arange(len(matches.mask_pixel))
    descriptors = stage1.descriptors.reshape(height * width, -1).astype(np.float32)  # float16 in the cache
    keys = np.ascontiguousarray(points.keys, dtype=np.float32)
    if descriptors.shape[1] != keys.shape[1]:  # the compiled sums read both without bounds checks
        raise ValueError(f"descriptor size {descriptors.shape[1]} does not match the key size {keys.shape[1]}")
    if len(matches.log_normaliser) != len(matches.mask_pixel):
        raise ValueError(f"{len(matches.log_normaliser)} normalisers for {len(matches.mask_pixel)} mask pixels")
    match_normaliser = np.ascontiguousarray(matches.log_normaliser, dtype=np.float32)
    if params.score_mask == "amodal" and stage1.amodal is None:
        raise ValueError("score_mask='amodal' needs the stage-1 amodal mask")
    mask = np.ascontiguousarray((stage1.amodal if params.score_mask == "amodal" else stage1.mask).reshape(-1),
                                dtype=np.float32)
    if outside_normaliser is None:
        outside_normaliser = np.full(height * width, np.nan, dtype=np.float32)  # filled on demand
    elif (not isinstance(outside_normaliser, np.ndarray) or outside_normaliser.shape != (height * width,)
          or outside_normaliser.dtype != np.float32):  # the compiled sums read it without bounds checks
        raise ValueError(f"outside_normaliser must be a ({height * width},) float32 array, not "
                         f"{getattr(outside_normaliser, 'shape', '?')} {getattr(outside_normaliser, 'dtype', '?')}")
    outside = bool(params.score_descriptors_outside_mask)
    needed = np.zeros(height * width, dtype=bool) if outside else None
    focal = 0.5 * (stage1.K[0, 0] + stage1.K[1, 1])
    poses = len(R)
    gamma_desc = np.full(poses, -np.inf)
    gamma_mask = np.full(poses, -np.inf)
    chunk = max(1, params.chunk_elements // max(1, count))
    for start in range(0, poses, chunk):
        stop = min(poses, start + chunk)
        tolerance = params.zbuffer_tolerance_px * t[start:stop, 2] / focal
        pose, point, pixel = visible_projections(points.points, R[start:stop], t[start:stop], stage1.K,
                                                 height, width, tolerance, params.zbuffer_splat_radius)
        if outside:  # the softmax normalisers of the outside pixels seen here and not known yet
            needed[:] = False
            needed[pixel] = True
            needed &= row_of_pixel < 0
            needed &= np.isnan(outside_normaliser)
            missing = np.flatnonzero(needed)
            if len(missing):
                outside_normaliser[missing] = log_normaliser(descriptors[missing], keys, params.chunk_pixels)
        visible, desc_sum, mask_sum = _score_sums(pose, point, pixel, stop - start, descriptors, keys, row_of_pixel,
                                                  match_normaliser, outside_normaliser, outside,
                                                  np.float32(-np.log(count)), mask)
        seen = visible > 0
        gamma_desc[start:stop][seen] = desc_sum[seen] / visible[seen] / np.log(count) + 1.0
        gamma_mask[start:stop][seen] = mask_sum[seen] / visible[seen]
    return gamma_desc, gamma_mask


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def _score_sums(pose, point, pixel, poses, descriptors, keys, row_of_pixel, match_normaliser, outside_normaliser,
                outside, uniform, mask):
    """Per pose of :func:`score_poses`' chunk, compiled: the number of visible points, the sum of their
    log p(X | pixel) (float64 sums of float32 terms, in the order of the points) and of the mask at their
    pixels. pose, point, pixel (V,): :func:`visible_projections`; descriptors (H * W, E) and keys (N, E)
    float32; row_of_pixel (H * W,): the pixel's row in match_normaliser (stage 2's normalisers), -1
    outside the mask; there log p uses outside_normaliser (H * W,) when ``outside``, else it is
    ``uniform`` (-log N). The logit is summed in float32 in the order of the descriptor's entries
    (numpy's einsum, which this replaced, may pair them otherwise: a few ulp)."""
    visible = np.zeros(poses, dtype=np.int64)
    desc_sum = np.zeros(poses)
    mask_sum = np.zeros(poses)
    size = descriptors.shape[1]
    for v in range(pixel.shape[0]):
        p, n, x = pose[v], point[v], pixel[v]
        row = row_of_pixel[x]
        if row >= 0 or outside:
            logit = np.float32(0.0)
            for e in range(size):
                logit += descriptors[x, e] * keys[n, e]
            term = logit - (match_normaliser[row] if row >= 0 else outside_normaliser[x])
        else:
            term = uniform
        visible[p] += 1
        desc_sum[p] += np.float64(term)
        mask_sum[p] += np.float64(mask[x])
    return visible, desc_sum, mask_sum


def score_filter(scores: np.ndarray, tau_score: float) -> np.ndarray:
    """Keep mask (P,) bool: finite scores >= τ_score · max score.

    Written as max - (1 - τ_score) · |max| so that a best score <= 0 (possible: γ_desc < 0 when
    the descriptors favour other points over uniform) still keeps the best pose.
    """
    scores = np.asarray(scores, dtype=np.float64)
    finite = np.isfinite(scores)
    if not finite.any():
        return np.zeros(len(scores), dtype=bool)
    best = scores[finite].max()
    return finite & (scores >= best - (1.0 - tau_score) * abs(best))


# --------------------------------------------------------------------------------------------
# Top level
# --------------------------------------------------------------------------------------------


def _empty_result(timing: dict, counts: dict) -> InferenceResult:
    return InferenceResult(R=np.zeros((0, 3, 3)), t=np.zeros((0, 3)), scores=np.zeros(0),
                           gamma_desc=np.zeros(0), gamma_mask=np.zeros(0), timing=timing, counts=counts)


def infer(stage1: Stage1Output, points: PointSet, params: InferenceParams = InferenceParams(),
          matches: Correspondences | None = None) -> InferenceResult:
    """Stages 2-6 on one crop: the pose distribution (poses in the crop camera, sorted by score).

    matches: stage 2's output for these params (e.g. from a cache; its time is then the caller's to
    report, and timing has no "correspondences"). Empty cases (no mask pixel, no cell over τ_dens,
    every PnP failing) give an empty result.
    """
    if stage1.descriptors.shape[-1] != points.keys.shape[-1]:
        raise ValueError(f"descriptor size {stage1.descriptors.shape[-1]} does not match the key size "
                         f"{points.keys.shape[-1]}")
    timing = dict.fromkeys(("correspondences", "hypotheses", "density", "pnp", "scoring"), 0.0)
    counts = dict.fromkeys(("mask_pixels", "correspondences", "hypotheses_kept", "dense_cells", "groups",
                            "pnp_poses", "poses_before_score", "poses_after_score"), 0)

    if matches is None:
        clock = time.perf_counter()
        matches = find_correspondences(stage1, points, params)
        timing["correspondences"] = time.perf_counter() - clock
    else:
        del timing["correspondences"]
    counts["mask_pixels"] = len(matches.mask_pixel)
    counts["correspondences"] = len(matches.point)
    if len(matches.point) == 0:
        return _empty_result(timing, counts)

    clock = time.perf_counter()
    R_hyp = rotation_hypotheses(stage1.frames.reshape(-1, 3, 3)[matches.pixel], points.frames[matches.point])
    timing["hypotheses"] = time.perf_counter() - clock

    clock = time.perf_counter()
    threshold = density_threshold(params, len(R_hyp))
    _, cell_counts, cell_of = density_filter(R_hyp, params.k, threshold)
    groups = dense_groups(cell_counts, cell_of, threshold, params.max_groups)
    timing["density"] = time.perf_counter() - clock
    counts["density_threshold"] = threshold
    dense = cell_counts > threshold
    counts["dense_cells"] = int(dense.sum())
    counts["hypotheses_kept"] = int(cell_counts[dense].sum())
    counts["groups"] = len(groups)
    if not groups:
        return _empty_result(timing, counts)

    clock = time.perf_counter()
    R, t, _ = solve_group_poses(matches.uv, points.points[matches.point], stage1.K, groups, params)
    timing["pnp"] = time.perf_counter() - clock
    counts["pnp_poses"] = len(R)
    if len(R) == 0:
        return _empty_result(timing, counts)

    clock = time.perf_counter()
    outside = np.full(stage1.height * stage1.width, np.nan, dtype=np.float32)
    gamma_desc, gamma_mask = score_poses(R, t, stage1, points, params, matches, outside)
    scores = gamma_desc + gamma_mask
    keep = score_filter(scores, params.tau_score)
    refinement = 0.0
    if params.refine_matches and keep.any():
        # The poses τ_score keeps, refit on the crop's matches, scored again and filtered again (R, t and
        # the scores are this call's own arrays).
        kept = np.flatnonzero(keep)
        start = time.perf_counter()
        R[kept], t[kept] = refine_on_matches(R[kept], t[kept], matches.uv, points.points[matches.point], stage1.K,
                                             params, pixel=matches.pixel)
        refinement = timing["refinement"] = time.perf_counter() - start
        gamma_desc[kept], gamma_mask[kept] = score_poses(R[kept], t[kept], stage1, points, params, matches,
                                                         outside)
        scores = gamma_desc + gamma_mask
        keep = keep & score_filter(np.where(keep, scores, -np.inf), params.tau_score)
    counts["poses_before_score"] = int(np.isfinite(scores).sum())
    counts["poses_after_score"] = int(keep.sum())
    kept = np.flatnonzero(keep)
    kept = kept[np.argsort(-scores[kept], kind="stable")]
    timing["scoring"] = time.perf_counter() - clock - refinement  # both scoring passes
    return InferenceResult(R=R[kept], t=t[kept], scores=scores[kept], gamma_desc=gamma_desc[kept],
                           gamma_mask=gamma_mask[kept], timing=timing, counts=counts)


def single_pose_params(params: InferenceParams) -> InferenceParams:
    """Stage 2's parameters in the single-pose baseline: the argmax match of each pixel."""
    return replace(params, tau_corr=1.0)


def infer_single(stage1: Stage1Output, points: PointSet, params: InferenceParams = InferenceParams(),
                 max_points: int = 1024, matches: Correspondences | None = None) -> InferenceResult:
    """The single-pose baseline on the same network: one PnP-RANSAC over every mask pixel matched
    to its most likely point (τ_corr = 1, no rotation hypotheses, no density filter; SurfEmb's
    initial pose without its refinement), scored like the distribution's poses. At most one pose.
    matches: stage 2's output for :func:`single_pose_params` (as in :func:`infer`).
    """
    timing = dict.fromkeys(("correspondences", "pnp", "scoring"), 0.0)
    counts = {"mask_pixels": 0, "correspondences": 0, "pnp_poses": 0}
    if matches is None:
        clock = time.perf_counter()
        matches = find_correspondences(stage1, points, single_pose_params(params))
        timing["correspondences"] = time.perf_counter() - clock
    else:
        del timing["correspondences"]
    counts["mask_pixels"] = len(matches.mask_pixel)
    counts["correspondences"] = len(matches.point)
    if len(matches.point) < 4:
        return _empty_result(timing, counts)
    clock = time.perf_counter()
    group = [np.arange(len(matches.point))]
    R, t, _ = solve_group_poses(matches.uv, points.points[matches.point], stage1.K, group,
                                replace(params, max_group_points=max(4, max_points)))
    timing["pnp"] = time.perf_counter() - clock
    counts["pnp_poses"] = len(R)
    if len(R) == 0:
        return _empty_result(timing, counts)
    clock = time.perf_counter()
    gamma_desc, gamma_mask = score_poses(R, t, stage1, points, params, matches)
    timing["scoring"] = time.perf_counter() - clock
    seen = np.isfinite(gamma_desc + gamma_mask)  # a pose that shows no model point inside the crop is none
    R, t, gamma_desc, gamma_mask = R[seen], t[seen], gamma_desc[seen], gamma_mask[seen]
    return InferenceResult(R=R, t=t, scores=gamma_desc + gamma_mask, gamma_desc=gamma_desc, gamma_mask=gamma_mask,
                           timing=timing, counts=counts)
