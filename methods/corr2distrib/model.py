"""A trained Corr2Distrib model: query network + keys + the configuration they were trained with.

Checkpoints are plain data: ``torch.save`` of a dict holding state dicts (tensors), numbers,
strings and lists, and are read back with ``torch.load(weights_only=True)`` (never code).

    {"format": "corr2distrib", "version": 1, "config": {...}, "query": state_dict,
     "keys": state_dict, "step": int, "history": [[step, total, mask, nce, frame], ...],
     "optimizer": state_dict (resumable checkpoints only)}
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from bopdist_eval.io import DataFileError
from methods.corr2distrib.networks import KeyModels, QueryNetwork, frames_from_output

CHECKPOINT_FORMAT = "corr2distrib"
CHECKPOINT_VERSION = 1


def build_networks(config: dict) -> tuple[QueryNetwork, KeyModels]:
    """The networks described by a training config (see train.TrainConfig)."""
    decoder = config.get("decoder_channels")
    query = QueryNetwork(config["width"], config["descriptor_dim"], config["frame_repr"],
                         config.get("min_channels", 0), tuple(decoder) if decoder else None,
                         len(config["obj_ids"]) if config.get("object_heads", False) else 1,
                         bool(config.get("global_frame", False)))
    keys = KeyModels(config["obj_ids"], torch.tensor(config["centres"]), torch.tensor(config["radii"]),
                     config["descriptor_dim"], config["frame_repr"], config["siren_width"], config["siren_layers"],
                     config.get("siren_omega0", 30.0), config.get("siren_first_omega0"))
    return query, keys


def load_checkpoint(path) -> dict:
    path = Path(path)
    if not path.exists():
        raise DataFileError(f"{path}: checkpoint not found")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # a truncated file or one holding code
        raise DataFileError(f"{path}: not a readable weights-only checkpoint ({error})") from None
    if not isinstance(checkpoint, dict) or checkpoint.get("format") != CHECKPOINT_FORMAT:
        raise DataFileError(f"{path}: not a Corr2Distrib checkpoint")
    if checkpoint.get("version") != CHECKPOINT_VERSION:
        raise DataFileError(f"{path}: checkpoint version {checkpoint.get('version')}, "
                            f"this code reads {CHECKPOINT_VERSION}")
    return checkpoint


def file_sha256(path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@dataclass
class PointKeys:
    """The discretised model P: points (N, 3) mm, keys (N, E) float32, frames (N, 3, 3) R_{L<-O}."""

    points: np.ndarray
    keys: np.ndarray
    frames: np.ndarray


class Corr2DistribModel:
    """Inference wrapper: stage 1 (network forward) and the per-object point sets with keys."""

    def __init__(self, checkpoint: dict):
        self.config = checkpoint["config"]
        self.query, self.keys = build_networks(self.config)
        self.query.load_state_dict(checkpoint["query"])
        self.keys.load_state_dict(checkpoint["keys"])
        self.query.eval()
        self.keys.eval()
        self.step = int(checkpoint.get("step", 0))

    @classmethod
    def from_file(cls, path) -> "Corr2DistribModel":
        return cls(load_checkpoint(path))

    @property
    def crop_size(self) -> int:
        return int(self.config["crop_size"])

    @property
    def padding(self) -> float:
        return float(self.config["padding"])

    def object_index(self, obj_id: int) -> int:
        """The index of obj_id's output block (and key model); KeyError when not trained on it."""
        return self.keys.index(obj_id)

    @torch.no_grad()
    def forward(self, crop: np.ndarray, obj_id: int | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Stage 1 on a crop (S, S, 3) uint8 of object obj_id (needed by object-conditioned
        networks): (visible mask probability (S, S), amodal probability (S, S), descriptors
        (S, S, E), local frames R_{C<-L} (S, S, 3, 3)), float32."""
        image = torch.from_numpy(np.ascontiguousarray(crop)).permute(2, 0, 1)[None].float() / 255.0
        index = None if obj_id is None or self.query.objects == 1 else [self.object_index(obj_id)]
        mask_logits, descriptors, frame_channels = self.query(image, index)
        masks = torch.sigmoid(mask_logits[0])
        frames = frames_from_output(frame_channels[0].permute(1, 2, 0), self.config["frame_repr"])
        return (masks[0].numpy(), masks[1].numpy(), descriptors[0].permute(1, 2, 0).contiguous().numpy(),
                frames.contiguous().numpy())

    @torch.no_grad()
    def point_keys(self, obj_id: int, points: np.ndarray) -> PointKeys:
        """Keys φ_d and frames φ_LF of model points (N, 3) mm of object obj_id."""
        tensor = torch.from_numpy(np.asarray(points, np.float32))
        keys, frame_channels = self.keys(obj_id, tensor)
        frames = frames_from_output(frame_channels, self.config["frame_repr"])
        return PointKeys(np.asarray(points, np.float64), keys.numpy(), frames.numpy())
