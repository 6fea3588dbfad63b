"""What a Corr2Distrib checkpoint's stage 1 has learned, per object, on prepared training crops.

For ``--batches`` batches of crops drawn as the training draws them (same augmentations, seeds
outside any training run's), with the network in eval mode:

- mask IoU: the visible mask (logit > 0) against the crop's visible mask;
- match error: each sampled visible pixel's argmax match over ``--points`` surface samples of its
  object, its distance to the true surface point under the pixel, the smallest over the object's
  global symmetries (models_info, or ``--found-symmetries``; a match on a symmetric copy is
  correct) — in mm and as a fraction of the diameter, median and share within 10 % of the diameter;
- frame error: the geodesic angle between the pixel's rotation ψ_LF(x)·φ_LF(h(x)) and the GT
  rotation (what the training's frame loss measures), median and share within 20°;
- frame scatter: the geodesic angle between the pixel's rotation and the crop's mean rotation (the
  chordal mean of its pixels' rotations), median. The density filter bins these rotations, so the
  scatter is what spreads a mode over cells; the rest of the error (a bias shared by the crop's
  pixels) only moves the mode, and the PnP of its group does not use the frames;
- key frame turn: the median geodesic angle between the keys' frames φ_LF(X), φ_LF(Y) at surface
  points 4-6 mm apart: how far the hypothesis of a match a few mm off the true point turns, even
  with perfect query frames;
- InfoNCE against fresh negatives (area-uniform points drawn anew for every crop) and, for a network
  trained with a fixed pool of negatives (``negative_pool`` > 0, every run before 2026-12-25), against
  that pool: a network that learnt its pool by heart scores far lower against it than against fresh
  points (chance is ln(1 + negatives)). The pool is the one of the checkpoint's own seed: for a run of
  several stages, its last stage's.

``--prepare-from DATASET`` first cuts ``--crops`` from DATASET's train_pbr split (unless they are
cut already), so that a checkpoint is measured on renders it never saw: the held-out set of
docs/corr2distrib.md from 2026-12-25 on is ``bopdist synth --name synth-heldout --seed 7 --splits
train_pbr --out data/bop`` (5,000 renders) with ``--prepare-from synth-heldout --batches 16``.

These are the numbers behind "the masks are learned, the descriptors are not" and tell recipes
apart long before a full evaluation would. Last line: ``BENCH stage1 iou=.. match_median_mm=..
match_within_10pct=.. frame_median_deg=.. frame_scatter_deg=.. key_turn_5mm_deg=.. nce_fresh=..
nce_own_pool=..`` (nan without a pool).
"""

from __future__ import annotations

import os

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
from dataclasses import fields, replace  # noqa: E402
import math  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import torch  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bopdist_eval.data.datasets import BopDataset  # noqa: E402
from bopdist_eval.gt import models_info_with_found_symmetries  # noqa: E402
from bopdist_eval.geometry.symmetries import symmetry_transforms  # noqa: E402
from methods.corr2distrib.data import CropParams, load_crops, prepare_crops  # noqa: E402
from methods.corr2distrib.model import build_networks, load_checkpoint  # noqa: E402
from methods.corr2distrib.networks import frames_from_output  # noqa: E402
from methods.corr2distrib.train import (TrainConfig, draw_negatives, geodesic_angle, losses,  # noqa: E402
                                        make_batch, negative_sources, surface_samples)


def chordal_mean(rotations: np.ndarray) -> np.ndarray:
    """The rotation nearest (Frobenius) to the mean of rotations (n, 3, 3)."""
    u, _, vt = np.linalg.svd(rotations.mean(0))
    return u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt


def key_frame_turn(keys, obj_id: int, surface: np.ndarray, frame_repr: str, low: float = 4.0,
                   high: float = 6.0) -> float:
    """Median angle (deg) between the key frames of surface points (n, 3) mm low..high mm apart."""
    from scipy.spatial import cKDTree

    pairs = cKDTree(surface).query_pairs(high, output_type="ndarray")
    distance = np.linalg.norm(surface[pairs[:, 0]] - surface[pairs[:, 1]], axis=1)
    pairs = pairs[distance >= low]
    if len(pairs) == 0:
        return float("nan")
    _, channels = keys(obj_id, torch.from_numpy(surface.astype(np.float32)))
    frames = frames_from_output(channels, frame_repr)
    angle = geodesic_angle(frames[pairs[:, 0]], frames[pairs[:, 1]])
    return float(np.degrees(np.median(angle.numpy())))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("weights", help="a checkpoint (model.pt or last.pt)")
    parser.add_argument("--crops", required=True, help="prepared crops (the training's --crops or OUT/crops)")
    parser.add_argument("--prepare-from", default=None, metavar="DATASET",
                        help="first prepare --crops from DATASET's train_pbr split (in --bop-path) at the checkpoint's "
                             "crop size and padding, crop seed --prepare-seed, unless they are prepared already: "
                             "crops of held-out renders, e.g. `bopdist synth --name synth-heldout --seed 7 "
                             "--splits train_pbr --out data/bop`")
    parser.add_argument("--prepare-seed", type=int, default=7)
    parser.add_argument("--bop-path", default=str(REPO / "data" / "bop"))
    parser.add_argument("--dataset", default=None, help="default: the checkpoint's")
    parser.add_argument("--found-symmetries", default=None,
                        help="a `bopdist symmetries --out` folder: its global symmetries replace models_info's "
                             "(for models_info without symmetry annotations, e.g. the T-LESS CAD models)")
    parser.add_argument("--batches", type=int, default=8)
    parser.add_argument("--points", type=int, default=3000)
    args = parser.parse_args()
    torch.set_num_threads(1)

    checkpoint = load_checkpoint(args.weights)
    full = checkpoint["config"]
    query, keys = build_networks(full)
    query.load_state_dict(checkpoint["query"])
    keys.load_state_dict(checkpoint["keys"])
    query.eval()
    keys.eval()
    # Seed 0 whatever the checkpoint's: every checkpoint is measured on the same batches (steps 10^9 + b,
    # past any training run's).
    config = replace(TrainConfig(**{f.name: full[f.name] for f in fields(TrainConfig) if f.name in full}), seed=0)
    dataset = BopDataset(args.bop_path, args.dataset or full["dataset"], "train_pbr")
    info = dataset.models_info
    if args.found_symmetries:
        info = models_info_with_found_symmetries(info, args.found_symmetries)
    if args.prepare_from:  # cuts them, or loads them when they are cut already
        crops = prepare_crops(BopDataset(args.bop_path, args.prepare_from, "train_pbr"), args.crops,
                              CropParams(size=config.crop_size, padding=config.padding, seed=args.prepare_seed))
    else:
        crops = load_crops(args.crops)
    surfaces = surface_samples(dataset, full["obj_ids"], count=args.points, seed=12345)
    symmetries = {o: symmetry_transforms(info[o]) for o in full["obj_ids"]}

    # The negatives the run drew from (its pool: the seed and count of its config; an older checkpoint has
    # none of the field: 20,000, what the code did then) and fresh ones.
    pool_size = int(full.get("negative_pool", 20000))
    fresh = negative_sources(dataset, full["obj_ids"], replace(config, negative_pool=0))
    own_pool = (surface_samples(dataset, full["obj_ids"], count=pool_size, seed=int(full["seed"]))
                if pool_size else None)
    rows, nce_fresh, nce_pool = [], [], []
    with torch.no_grad():
        for b in range(args.batches):
            batch = make_batch(crops, surfaces, config, 10**9 + b)
            draw = np.random.default_rng([b, 2])
            for sources, out in ((fresh, nce_fresh), (own_pool, nce_pool)):
                if sources is not None:
                    negatives = [draw_negatives(sources[o], config.negatives, draw) for o in batch.obj_ids]
                    out.append(float(losses(query, keys, replace(batch, negatives=negatives), config)["nce"]))
            index = [keys.index(o) for o in batch.obj_ids] if query.objects > 1 else None
            mask_logits, descriptors, frame_channels = query(batch.images, index)
            for i, obj_id in enumerate(batch.obj_ids):
                predicted_mask = (mask_logits[i, 0] > 0).numpy()
                true_mask = batch.visible[i].numpy() > 0.5
                iou = (predicted_mask & true_mask).sum() / max(1, (predicted_mask | true_mask).sum())
                v, u = torch.from_numpy(batch.pixels[i][:, 0]), torch.from_numpy(batch.pixels[i][:, 1])
                query_desc = descriptors[i][:, v, u].T
                surface = surfaces[obj_id]
                key_desc, _ = keys(obj_id, torch.from_numpy(surface.astype(np.float32)))
                matched = surface[(query_desc @ key_desc.T).argmax(1).numpy()]
                sym_R, sym_t = symmetries[obj_id]
                copies = np.einsum("sij,pj->psi", sym_R, batch.points[i]) + sym_t[None]   # (P, S, 3)
                error = np.linalg.norm(copies - matched[:, None], axis=2).min(1)
                _, key_frames = keys(obj_id, torch.from_numpy(batch.points[i].astype(np.float32)))
                rotations = (frames_from_output(frame_channels[i][:, v, u].T, config.frame_repr)
                             @ frames_from_output(key_frames, config.frame_repr))
                angle = np.degrees(geodesic_angle(rotations, batch.R[i].expand_as(rotations)).numpy())
                mean = torch.from_numpy(chordal_mean(rotations.numpy().astype(np.float64))).float()
                scatter = np.degrees(geodesic_angle(rotations, mean.expand_as(rotations)).numpy())
                diameter = float(info[obj_id]["diameter"])
                rows.append({"obj": obj_id, "iou": iou, "match_mm": np.median(error),
                             "within_10pct": np.mean(error < 0.1 * diameter), "match_rel": np.median(error) / diameter,
                             "frame_deg": np.median(angle), "frame_within_20": np.mean(angle < 20),
                             "scatter_deg": np.median(scatter)})
    table = pd.DataFrame(rows)
    turns = {}
    with torch.no_grad():
        for obj_id in full["obj_ids"]:
            turns[obj_id] = key_frame_turn(keys, obj_id, surfaces[obj_id], config.frame_repr)
    per_object = table.groupby("obj").agg(crops=("iou", "size"), iou=("iou", "mean"), match_mm=("match_mm", "median"),
                                          match_rel=("match_rel", "median"), within_10pct=("within_10pct", "mean"),
                                          frame_deg=("frame_deg", "median"),
                                          frame_within_20=("frame_within_20", "mean"),
                                          scatter_deg=("scatter_deg", "median"))
    per_object["key_turn_5mm"] = pd.Series(turns)
    print(f"{args.weights}: step {checkpoint.get('step')}, {len(table)} crops of {args.crops}")
    print("per object (match error: smallest over the global symmetries; medians per crop):")
    print(per_object.to_string(float_format=lambda value: f"{value:.3f}"))
    print(f"BENCH stage1 iou={table['iou'].mean():.3f} match_median_mm={table['match_mm'].median():.1f} "
          f"match_within_10pct={table['within_10pct'].mean():.3f} frame_median_deg={table['frame_deg'].median():.1f} "
          f"frame_scatter_deg={table['scatter_deg'].median():.1f} "
          f"key_turn_5mm_deg={np.median(list(turns.values())):.1f} nce_fresh={np.mean(nce_fresh):.3f} "
          f"nce_own_pool={np.mean(nce_pool) if nce_pool else math.nan:.3f} (chance {math.log(1 + config.negatives):.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
