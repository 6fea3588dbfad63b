"""The Corr2Distrib adapter: ``bopdist eval --method corr2distrib [--param k=5 ...]``.

Per crop request: the virtual crop camera around the GT box (crops.py), stage 1 (network forward
on the warped crop; cached per crop on disk), then stages 2-6 (inference.py) with the model's
point set P (``model_points`` area-uniform surface samples per object and their keys, made once
per object, from the evaluated dataset's models unless ``models`` names another folder), and the
poses taken back to the real camera. Parameters: :class:`Corr2Distrib` (``bopdist methods
corr2distrib`` lists them with their defaults).

Stage-1 cache: ``cache_dir/<weights sha256[:16]>/<crop key>.npz`` holding the visible- and
amodal-mask probabilities, descriptors and local frames as float16. Inference always uses the float16 values
(also when it has just computed them), so a cached and an uncached run give identical poses, and
a sweep over k / τ_corr / τ_dens / τ_score runs the network once per crop. The crop key hashes
the image bytes, K, the box, the crop size and padding (and the object, for an object-conditioned
network): a changed image or box is never served a stale entry.

Stage-2 cache: ``cache_dir/<weights sha256[:16]>/matches/<crop key>_<key>.npz``, the crop's
correspondences (the mask pixels, the (pixel, point) matches after τ_corr and the per-pixel cap,
the softmax normalisers), keyed by everything they depend on besides stage 1: τ_corr, the mask
threshold, the cap and its seed, and the point set (object, model file sha256, |P|, seed). A sweep
over k / τ_dens / τ_score then skips stage 2 too. Entries are exact (integers and the float32
normalisers), so cached and uncached runs give identical poses. ``cache_dir=""`` turns both caches
off.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
import time
import warnings
import zipfile
from dataclasses import asdict, fields
from pathlib import Path

import numpy as np

from bopdist_eval.api import CropRequest, Method, MethodContext, PosePrediction, TrainRequest
from bopdist_eval.geometry.surface import sample_surface
from bopdist_eval.io import DataFileError, DataFileWarning
from methods.corr2distrib.crops import crop_camera, warp
from methods.corr2distrib.inference import (Correspondences, InferenceParams, PointSet, Stage1Output,
                                            find_correspondences, infer, infer_single, single_pose_params)

#: The bundled checkpoint: the ``cpu-v1`` preset trained on the synthetic dataset (``make train``).
DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "weights" / "synth-cpu.pt"
DEFAULT_CACHE = "results/cache/corr2distrib-stage1"
#: What reading a cache entry (.npz) raises when it is cut short, garbled or not one of ours.
UNREADABLE_ENTRY = (OSError, KeyError, ValueError, EOFError, TypeError, zipfile.BadZipFile)


def _unusable_entry(path: Path, stage: str, error: Exception) -> None:
    warnings.warn(f"{path}: unusable {stage} cache entry ({type(error).__name__}: {error}); computed again",
                  DataFileWarning, stacklevel=3)


class Corr2Distrib(Method):
    """Corr2Distrib: correspondences -> SO(3)-grid density -> PnP per mode -> scored pose set.

    Parameters (``--param``): weights (checkpoint path; default: the bundled synth-cpu.pt), k,
    tau_corr, tau_dens, tau_score and the other :class:`InferenceParams` fields (their defaults
    are InferenceParams'), model_points (|P|; default: the checkpoint's), models (folder of the
    obj_XXXXXX.ply models P is sampled from; default: the evaluated dataset's models folder),
    cache_dir (stage-1 and stage-2 caches; "" for none), threads (torch, OpenCV and numpy's BLAS
    threads of this process), seed (of the point set P). ``bopdist sweep`` varies the paper's
    four symbols (Table III); ``bopdist train --method corr2distrib`` trains the networks.
    """

    name = "corr2distrib"
    # The paper's Table III values, and k = 2 (the default here: docs/corr2distrib.md).
    sweep_grid = {"k": [2, 3, 4, 5, 6], "tau_corr": [0.60, 0.65, 0.70, 0.75, 0.80], "tau_dens": [5, 10, 15, 20],
                  "tau_score": [0.80, 0.85, 0.90, 0.95]}
    train_presets = ("cpu", "cpu-v1", "paper")

    @classmethod
    def parameters(cls) -> dict:
        """name -> default: this class's own keyword parameters, then :class:`InferenceParams`'s fields."""
        signature = inspect.signature(Corr2Distrib.__init__)
        own = {name: parameter.default for name, parameter in signature.parameters.items()
               if name != "self" and parameter.kind is parameter.POSITIONAL_OR_KEYWORD}
        return {**own, **{f.name: f.default for f in fields(InferenceParams) if f.name not in own}}

    @classmethod
    def train(cls, request: TrainRequest) -> None:
        """``bopdist train --method corr2distrib``: train (or resume), then optionally install model.pt."""
        from methods.corr2distrib.train import run_request

        run_request(request)

    def __init__(self, weights=None, model_points: int | None = None, models: str | None = None,
                 cache_dir: str = DEFAULT_CACHE, threads: int = 1, seed: int = 0, **inference):
        import torch

        from methods.corr2distrib.model import Corr2DistribModel, file_sha256

        known = {f.name for f in fields(InferenceParams)}
        unknown = sorted(set(inference) - known)
        if unknown:
            raise DataFileError(f"corr2distrib: unknown parameter(s) {', '.join(unknown)} "
                                f"(known: weights, model_points, models, cache_dir, threads, seed, "
                                f"{', '.join(sorted(known))})")
        types = {f.name: type(f.default) for f in fields(InferenceParams)}
        converted = {}
        for key, value in inference.items():
            kind = types[key]
            converted[key] = value if value is None or kind is type(None) or isinstance(value, kind) else (
                (str(value).lower() in ("1", "true", "yes")) if kind is bool else kind(value))
        self.params = InferenceParams(**converted)
        self.weights = Path(weights) if weights else DEFAULT_WEIGHTS
        if not self.weights.exists():
            raise DataFileError(f"{self.weights}: Corr2Distrib weights not found (train them with `make train`, "
                                "or pass --param weights=PATH)")
        self.threads = int(threads)
        torch.set_num_threads(self.threads)
        # numpy's BLAS too (the matching's matmuls). Measured on a crop-sized matching (2000 pixels x
        # 3000 points) on this 2-core machine: 51 vs 51 ms with 2 vs 1 OpenBLAS threads when idle,
        # 106 vs 50 ms while another process ran (a sweep's second worker, a training).
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=self.threads, user_api="blas")
        try:
            import cv2

            cv2.setNumThreads(self.threads)
        except ImportError:
            pass
        self.weights_sha256 = file_sha256(self.weights)
        self.model = Corr2DistribModel.from_file(self.weights)
        self.model_points = int(model_points) if model_points else int(self.model.config["model_points"])
        #: the models P is sampled from: the parameter, else (at setup) the evaluated dataset's.
        self.models = str(models) if models else None
        self.models_dir = Path(models) if models else None
        self.seed = int(seed)
        self.cache_dir = Path(cache_dir) / self.weights_sha256[:16] if cache_dir else None
        self._point_sets: dict[int, PointSet] = {}
        self._model_sha256: dict[int, str] = {}

    def setup(self, context: MethodContext) -> None:
        """Point sets from the ``models`` folder or the evaluated dataset's; every target object
        must have a model there and keys in the checkpoint."""
        from bopdist_eval.data.models import model_path

        super().setup(context)
        self.models_dir = Path(self.models) if self.models else context.dataset.models_dir
        obj_ids = sorted({int(target.obj_id) for target in context.dataset.targets})
        missing = [obj_id for obj_id in obj_ids if not model_path(self.models_dir, obj_id).exists()]
        if missing:
            given = f"--param models={self.models}" if self.models else "the evaluated dataset's models"
            raise DataFileError(f"{self.name}: {self.models_dir}: no obj_XXXXXX.ply of target object(s) "
                                f"{', '.join(map(str, missing))} ({given}; pass --param models=FOLDER)")
        trained = [int(o) for o in self.model.config["obj_ids"]]
        untrained = [obj_id for obj_id in obj_ids if obj_id not in trained]
        if untrained:
            raise DataFileError(f"{self.name}: {self.weights}: trained on object(s) {', '.join(map(str, trained))}, "
                                f"not on target object(s) {', '.join(map(str, untrained))} of "
                                f"{context.dataset.name}/{context.dataset.split} (pass --param weights=PATH)")

    def config(self) -> dict:
        return {"weights": str(self.weights), "weights_sha256": self.weights_sha256,
                "training": {k: v for k, v in self.model.config.items() if k not in ("centres", "radii")},
                "model_points": self.model_points, "models": str(self.models_dir), "seed": self.seed,
                "inference": asdict(self.params)}

    # Point sets ------------------------------------------------------------------------------
    def point_set(self, obj_id: int) -> PointSet:
        if obj_id not in self._point_sets:
            from bopdist_eval.data.models import load_mesh, model_path

            if self.models_dir is None:
                raise DataFileError(f"{self.name}: no models folder: pass models=FOLDER or call setup(context) first")
            path = model_path(self.models_dir, obj_id)
            if not path.exists():
                raise DataFileError(f"{path}: model of object {obj_id} not found")
            mesh = load_mesh(path)
            from methods.corr2distrib.model import file_sha256

            self._model_sha256[obj_id] = file_sha256(path)
            points = sample_surface(mesh.vertices, mesh.faces, self.model_points,
                                    np.random.default_rng([self.seed, obj_id]))[0]
            keys = self.model.point_keys(obj_id, points)
            self._point_sets[obj_id] = PointSet(keys.points, keys.keys, keys.frames)
        return self._point_sets[obj_id]

    # Stage 1 ---------------------------------------------------------------------------------
    def _crop_key(self, request: CropRequest) -> str:
        digest = hashlib.sha256()
        digest.update(np.ascontiguousarray(request.image).tobytes())
        digest.update(np.asarray(request.K, np.float64).tobytes())
        digest.update(np.asarray(request.box, np.float64).tobytes())
        digest.update(f"{self.model.crop_size} {self.model.padding}".encode())
        if self.model.query.objects > 1:  # an object-conditioned network's outputs depend on the object
            digest.update(f" obj {int(request.obj_id)}".encode())
        return f"{request.scene_id:06d}_{request.im_id:06d}_{request.inst_id:04d}_{digest.hexdigest()[:20]}"

    def stage1(self, request: CropRequest, camera) -> tuple[Stage1Output, bool]:
        """(stage-1 outputs in the crop camera, whether they came from the cache)."""
        path = self.cache_dir / f"{self._crop_key(request)}.npz" if self.cache_dir else None
        if path is not None and path.exists():
            try:
                with np.load(path) as stored:
                    mask, descriptors, frames = stored["mask"], stored["descriptors"], stored["frames"]
                    # Entries written before the amodal mask was kept have none: computed again when needed.
                    amodal = stored["amodal"] if "amodal" in stored.files else None
                if not (mask.ndim == 2 and descriptors.shape[:2] == frames.shape[:2] == mask.shape
                        and descriptors.ndim == 3 and frames.shape[2:] == (3, 3)
                        and (amodal is None or amodal.shape == mask.shape)):
                    raise ValueError(f"arrays of shapes {mask.shape}, {descriptors.shape}, {frames.shape}")
                if amodal is not None or self.params.score_mask != "amodal":
                    return Stage1Output(mask, descriptors, frames, camera.K, amodal), True
            except UNREADABLE_ENTRY as error:
                _unusable_entry(path, "stage-1", error)  # recomputed and replaced below
        crop = warp(request.image, camera)
        mask, amodal, descriptors, frames = self.model.forward(crop, request.obj_id)
        mask, amodal, descriptors, frames = (a.astype(np.float16) for a in (mask, amodal, descriptors, frames))
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.npz")
            np.savez(tmp, mask=mask, amodal=amodal, descriptors=descriptors, frames=frames)
            tmp.replace(path)
        return Stage1Output(mask, descriptors, frames, camera.K, amodal), False

    # Stage 2 --------------------------------------------------------------------------------
    def _stage2_params(self) -> InferenceParams:
        return self.params

    def _matches_key(self, request: CropRequest) -> str:
        params = self._stage2_params()
        identity = {"tau_corr": params.tau_corr, "mask_threshold": params.mask_threshold,
                    "max_matches_per_pixel": params.max_matches_per_pixel, "match_seed": params.seed,
                    "obj_id": int(request.obj_id), "model_sha256": self._model_sha256[request.obj_id],
                    "model_points": self.model_points, "points_seed": self.seed}
        digest = hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:16]
        return f"{self._crop_key(request)}_{digest}"

    def stage2(self, request: CropRequest, stage1: Stage1Output, points: PointSet) -> tuple[Correspondences, bool]:
        """(the crop's correspondences, whether they came from the cache)."""
        path = self.cache_dir / "matches" / f"{self._matches_key(request)}.npz" if self.cache_dir else None
        if path is not None and path.exists():
            try:
                with np.load(path) as stored:
                    row, point = stored["row"], stored["point"]
                    mask_pixel, normaliser = stored["mask_pixel"], stored["log_normaliser"]
                if not (len(row) == len(point) and len(mask_pixel) == len(normaliser)
                        and (len(row) == 0 or (row.max() < len(mask_pixel) and point.max() < len(points)))):
                    raise ValueError("indices out of range")
                return Correspondences.from_arrays(row, point, mask_pixel, normaliser, stage1.width), True
            except UNREADABLE_ENTRY as error:
                _unusable_entry(path, "stage-2", error)  # recomputed and replaced below
        matches = find_correspondences(stage1, points, self._stage2_params())
        if path is not None:
            small = np.uint16 if max(len(matches.mask_pixel), len(points)) <= 65536 else np.int32
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.npz")
            np.savez(tmp, row=matches.row.astype(small), point=matches.point.astype(small),
                     mask_pixel=matches.mask_pixel.astype(np.int32), log_normaliser=matches.log_normaliser)
            tmp.replace(path)
        return matches, False

    def _infer(self, stage1: Stage1Output, points: PointSet, matches: Correspondences):
        return infer(stage1, points, self.params, matches=matches)

    def predict(self, request: CropRequest) -> PosePrediction:
        if request.image.ndim == 2:
            request = CropRequest(**{**request.__dict__, "image": np.repeat(request.image[..., None], 3, axis=2)})
        clock = time.perf_counter()
        camera = crop_camera(request.K, request.box, self.model.crop_size, self.model.padding)
        points = self.point_set(request.obj_id)
        stage1, cached = self.stage1(request, camera)
        network = time.perf_counter() - clock
        clock = time.perf_counter()
        matches, matches_cached = self.stage2(request, stage1, points)
        correspondences = time.perf_counter() - clock
        result = self._infer(stage1, points, matches)
        R, t = camera.pose_to_image(result.R, result.t)
        timing = {("stage1_cached" if cached else "network"): network,
                  ("correspondences_cached" if matches_cached else "correspondences"): correspondences,
                  **result.timing}
        return PosePrediction(R=R, t=t, scores=result.scores, weights=None, timing=timing)


class Corr2DistribSingle(Corr2Distrib):
    """The single-pose baseline on Corr2Distrib's network: one PnP-RANSAC over the argmax matches.

    :func:`inference.infer_single`: one PnP-RANSAC over the argmax correspondences of all mask
    pixels. Same parameters and stage-1 caches as ``corr2distrib`` (k, τ_dens and τ_score are
    unused; its stage 2 is τ_corr = 1: nothing to sweep). Its network is corr2distrib's (``bopdist
    train --method corr2distrib``)."""

    name = "corr2distrib-single"
    sweep_grid = {}
    train = None
    train_presets = ()

    def _stage2_params(self) -> InferenceParams:
        return single_pose_params(self.params)

    def _infer(self, stage1: Stage1Output, points: PointSet, matches: Correspondences):
        return infer_single(stage1, points, self.params, matches=matches)
