"""Stage-1 oracles: Corr2Distrib's stages 2-6 on what a perfect query network would output (a diagnostic).

``bopdist eval --method corr2distrib-oracle --param oracle=frames [--param frame_noise_deg=20]`` is
``corr2distrib`` (same weights, keys, point set, parameters and caches) with some of the query
network's outputs on each crop replaced by ones derived from the evaluated split's GT (its depth
images, visible masks and poses). Let X_x be the GT surface point under crop pixel x (from the depth,
as the training crops' object coordinates) and (R', t') the GT pose in the crop camera:

- ``mask``: the GT visible mask (probability 1 on the pixels with a GT surface point, 0 elsewhere);
- ``frames``: ψ_LF(x) = R' · φ_LF(X_x)^T, so that the hypothesis of a true correspondence (x, X_x)
  is exactly R' (and that of a symmetric copy S X_x is R' S^T, as far as the learned keys' frames
  follow the symmetry). ``frame_noise_deg`` > 0 turns each pixel's frame by an independent random
  rotation (isotropic Gaussian rotation vector) whose median angle is frame_noise_deg: what the
  density filter does with local frames of a given accuracy;
- ``descriptors``: ψ_d(x) = φ_d(X_x), the key of the true point.

Pixels without a GT surface point (outside the GT visible mask) keep the network's outputs. The
oracle is a diagnostic, not a method: it reads GT. It tells which stage-1 output limits the method
(the network's against the oracle's numbers) and which frame accuracy the density filter at level k
needs (a sweep over frame_noise_deg). Parameters besides ``corr2distrib``'s: ``oracle`` (a
comma-separated subset of mask, frames, descriptors) and ``frame_noise_deg``; the GT is that of
the evaluated dataset (the harness's, from ``setup(context)``).
"""

from __future__ import annotations

import numpy as np

from bopdist_eval.api import CropRequest
from bopdist_eval.io import DataFileError
from methods.baselines.common import gt_instance
from methods.corr2distrib.crops import CropCamera, warp
from methods.corr2distrib.inference import Stage1Output
from methods.corr2distrib.method import Corr2Distrib

ORACLE_PARTS = ("mask", "frames", "descriptors")
#: Median of the norm of a standard 3D Gaussian vector (the chi distribution with 3 degrees of freedom).
CHI3_MEDIAN = 1.5381722


def crop_surface_points(dataset, request: CropRequest, camera: CropCamera) -> tuple[np.ndarray, np.ndarray]:
    """The GT surface points under the crop's pixels: (points (S, S, 3) float32 model frame mm,
    valid (S, S) bool), from the image's depth and the instance's visible mask (nearest-neighbour
    warp, so every valid pixel keeps a real surface point)."""
    from bopdist_eval.synth.dataset import object_coordinates

    instance = gt_instance("corr2distrib-oracle", dataset, request)
    scene_camera = dataset.scene_camera(request.scene_id)[request.im_id]
    depth_path = dataset.scene_path(request.scene_id) / "depth" / f"{request.im_id:06d}.png"
    mask_path = dataset.mask_path(request.scene_id, request.im_id, request.inst_id)
    for path in (depth_path, mask_path):
        if not path.exists():
            raise DataFileError(f"corr2distrib-oracle: {path} not found (the oracle needs the split's depth "
                                "images and visible masks)")
    depth = dataset.load_image(depth_path).astype(np.float32) * float(scene_camera.get("depth_scale", 1.0))
    visible = (dataset.load_image(mask_path) > 0) & (depth > 0)
    pixels, xyz = object_coordinates(depth, np.asarray(request.K, np.float64), instance.R, instance.t, visible)
    image_points = np.zeros(visible.shape + (3,), np.float32)
    image_points[pixels[:, 1], pixels[:, 0]] = xyz
    points = warp(image_points, camera, nearest=True)
    valid = warp(visible.astype(np.uint8), camera, nearest=True) > 0
    return points, valid


def random_rotations(count: int, median_deg: float, rng: np.random.Generator) -> np.ndarray:
    """(count, 3, 3) rotations with isotropic Gaussian rotation vectors, median angle median_deg."""
    from bopdist_eval.geometry.rotations import rotation_vector_to_matrix

    sigma = np.radians(median_deg) / CHI3_MEDIAN
    return rotation_vector_to_matrix(rng.normal(0.0, sigma, (count, 3)))


class Corr2DistribOracle(Corr2Distrib):
    """corr2distrib on GT-derived stage-1 outputs (a diagnostic that reads the GT).

    Parameters: the module docstring."""

    name = "corr2distrib-oracle"
    train = None  # its network is corr2distrib's: bopdist train --method corr2distrib
    train_presets = ()

    @classmethod
    def parameters(cls) -> dict:
        return {"oracle": "frames", "frame_noise_deg": 0.0, **Corr2Distrib.parameters()}

    def __init__(self, oracle: str = "frames", frame_noise_deg: float = 0.0, **parameters):
        parts = tuple(sorted({part.strip() for part in str(oracle).split(",") if part.strip()}))
        unknown = [part for part in parts if part not in ORACLE_PARTS]
        if unknown or not parts:
            raise DataFileError(f"corr2distrib-oracle: oracle must be a comma-separated subset of "
                                f"{', '.join(ORACLE_PARTS)}, got {oracle!r}")
        noise = float(frame_noise_deg)
        if not 0.0 <= noise <= 180.0:
            raise DataFileError(f"corr2distrib-oracle: frame_noise_deg must be in [0, 180], got {frame_noise_deg!r}")
        if noise and "frames" not in parts:
            raise DataFileError("corr2distrib-oracle: frame_noise_deg perturbs the oracle's frames; "
                                "add frames to oracle")
        super().__init__(**parameters)
        self.parts = parts
        self.frame_noise_deg = noise

    def config(self) -> dict:
        return {**super().config(), "oracle": list(self.parts), "frame_noise_deg": self.frame_noise_deg}

    def stage1(self, request: CropRequest, camera) -> tuple[Stage1Output, bool]:
        network, cached = super().stage1(request, camera)
        return self.oracle_outputs(request, camera, network), cached

    def oracle_outputs(self, request: CropRequest, camera: CropCamera, network: Stage1Output) -> Stage1Output:
        """The network's stage-1 outputs on a crop with the oracle's parts replaced."""
        points, valid = crop_surface_points(self.dataset, request, camera)
        v, u = np.nonzero(valid)
        mask, descriptors, frames = network.mask.copy(), network.descriptors.copy(), network.frames.copy()
        if "mask" in self.parts:
            mask = valid.astype(np.float32)
        if len(v) and ("frames" in self.parts or "descriptors" in self.parts):
            keys = self.model.point_keys(request.obj_id, points[v, u])
            if "descriptors" in self.parts:
                descriptors[v, u] = keys.keys
            if "frames" in self.parts:
                R_gt, _ = camera.pose_to_crop(*self._gt_pose(request))
                oracle_frames = R_gt[None] @ np.transpose(keys.frames, (0, 2, 1))
                if self.frame_noise_deg:
                    rng = np.random.default_rng([self.seed, request.scene_id, request.im_id, request.inst_id])
                    oracle_frames = random_rotations(len(v), self.frame_noise_deg, rng) @ oracle_frames
                frames[v, u] = oracle_frames
        return Stage1Output(mask, descriptors, frames, network.K, network.amodal)

    def _gt_pose(self, request: CropRequest) -> tuple[np.ndarray, np.ndarray]:
        instance = gt_instance(self.name, self.dataset, request)
        return np.asarray(instance.R, np.float64), np.asarray(instance.t, np.float64)

    def _matches_key(self, request: CropRequest) -> str:
        # The correspondences depend on the mask and the descriptors, not on the frames.
        key = super()._matches_key(request)
        changed = [part for part in self.parts if part in ("mask", "descriptors")]
        return f"{key}_oracle-{'-'.join(changed)}" if changed else key
