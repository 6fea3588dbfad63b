"""Training Corr2Distrib's query network and keys: ``bopdist train --method corr2distrib --dataset D``.

Losses (METHOD.md), per batch of crops of the training split (data.py):
- mask: binary cross-entropy of the visible and amodal mask logits over every crop pixel;
- descriptors: InfoNCE. For ``positives`` visible pixels x per crop, the positive is the surface
  point h(x) under x (from the training depth), the negatives are ``negatives`` points drawn
  area-uniformly on the whole model; logits are raw dot products ψ_d(x)·φ_d(X), cross-entropy
  with the positive at index 0;
- local frames: the geodesic angle (radians) between R^gt_{C<-O} and ψ_LF(x)·φ_LF(h(x)),
  averaged over the same pixels (allocentric: poses are in the crop camera, crops.py).
Augmentations: exact in-plane rotations, scale and shift (at crop time, data.py), rotations by
multiples of 90° with the matching camera rotation, and colour (gains, contrast, noise).

Presets (``TrainConfig``): ``cpu`` (what a 2-core machine trains in about an hour, 1 thread)
and ``paper`` (224 px, full-width ResNet18-UNet, SIREN width 256, 50k points). Everything that
decides the weights is in the checkpoint's config. Every batch draws from
``default_rng([seed, step])``, so a resumed run sees the batches an uninterrupted one would.
OUT/last.pt (resumable, with the optimiser, every ``checkpoint_every`` steps), OUT/model.pt
(the weights and config only), OUT/losses.csv and OUT/losses.png.
"""

from __future__ import annotations

import csv
import io
import math
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from bopdist_eval.api import TrainRequest
from bopdist_eval.data.datasets import BopDataset
from bopdist_eval.geometry.surface import SurfaceSampler, sample_surface
from bopdist_eval.io import (DataFileError, atomic_path, atomic_write_text, check_output_file, check_output_folder,
                             check_outputs)
from methods.corr2distrib.data import CropParams, CropSet, check_crops_folder, prepare_crops
from methods.corr2distrib.model import (CHECKPOINT_FORMAT, CHECKPOINT_VERSION, build_networks, file_sha256,
                                        load_checkpoint)
from methods.corr2distrib.networks import frames_from_output, parameter_count


@dataclass(frozen=True)
class TrainConfig:
    """One training run. crop_size/padding: crops (px, crop side / box side); width: UNet channel
    multiplier of ResNet18's; E = descriptor_dim; frame_repr "axis_angle" (3 channels) or "6d";
    siren_width/layers: the keys; positives/negatives per crop (InfoNCE); model_points: |P| at
    inference; steps x batch_size crops; the optimiser at lr (keys: lr x key_lr_scale), linear warm-up
    then the schedule; siren_omega0: ω0 of the keys' sine layers (siren_first_omega0: of the first one,
    None: the same); min_channels: the fewest channels of the UNet's decoder levels and
    full-resolution layer (networks.QueryNetwork; 0: the skips' widths); init: a checkpoint
    (model.pt or last.pt) of the same networks that this run starts from instead of a random
    initialisation, with a schedule of its own (a continued run; its sha256 goes in the config);
    frame_smooth_weight / frame_smooth_mm: a smoothness term on the keys' local frames,
    weight x mean geodesic angle between φ_LF(X) and φ_LF(X + δ) over the positives X, δ isotropic
    Gaussian with frame_smooth_mm per axis (0: off, the paper's losses). Why: a hypothesis
    ψ_LF(x)·φ_LF(X) of a match X a few mm from the true point is only near the pose when φ_LF barely
    turns over those mm; the SIREN's sine features (ω0 = 30) give a frame field that turns by
    15-40° over 5 mm (measured on the 14,000-step cpu weights), so the hypotheses of near-miss
    matches scatter over SO(3). frame_smooth_start: the term applies from this fraction of the
    steps on (0: throughout). optimizer "adamw" or "adam"; schedule "cosine" (to 0 at the last
    step) or "constant", after the linear warm-up; clip_grad: gradient-norm clip (0: none), over
    both networks together or, clip_per_network, each on its own. object_heads: per-object output
    channels (networks.QueryNetwork); global_frame: the pooled per-crop frame path;
    decoder_channels: five decoder widths (None: from the skips and min_channels).
    frame_weight_late: the frame loss's weight from frame_weight_start x steps on (None: frame_weight
    throughout). Docs: docs/corr2distrib.md."""

    preset: str = "cpu"
    crop_size: int = 96
    padding: float = 1.25
    width: float = 0.25
    min_channels: int = 32
    descriptor_dim: int = 12
    frame_repr: str = "6d"
    siren_width: int = 128
    siren_layers: int = 3
    siren_omega0: float = 30.0
    siren_first_omega0: float | None = None
    positives: int = 512
    negatives: int = 512
    model_points: int = 3000
    batch_size: int = 16
    steps: int = 5000
    lr: float = 5e-3
    key_lr_scale: float = 0.05
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    frame_weight: float = 1.0
    threads: int = 1
    checkpoint_every: int = 250
    seed: int = 0
    init: str | None = None
    frame_smooth_weight: float = 0.0
    frame_smooth_mm: float = 5.0
    frame_smooth_start: float = 0.0
    object_heads: bool = False
    global_frame: bool = False
    decoder_channels: tuple[int, ...] | None = None
    optimizer: str = "adamw"
    schedule: str = "cosine"
    clip_grad: float = 5.0
    clip_per_network: bool = False
    frame_weight_late: float | None = None
    frame_weight_start: float = 0.8
    # The InfoNCE negatives: 0 draws fresh points on the mesh for every crop of every batch; N > 0
    # draws them from one pool of N surface points fixed for the whole run, which the keys learn by
    # heart (a SIREN can single out 20,000 points: measured, a network trained so scores InfoNCE 1.8
    # against its own pool and 21 against any other, worse than chance). N is what the runs before
    # 2026-12-25 did (20,000), kept so that they reproduce; checkpoints without the field are those.
    negative_pool: int = 20000

    def __post_init__(self):
        if self.optimizer not in ("adam", "adamw"):
            raise ValueError(f"optimizer must be adam or adamw, got {self.optimizer!r}")
        if self.schedule not in ("cosine", "constant"):
            raise ValueError(f"schedule must be cosine or constant, got {self.schedule!r}")
        if not 0.0 <= self.frame_smooth_start <= 1.0 or not 0.0 <= self.frame_weight_start <= 1.0:
            raise ValueError("frame_smooth_start and frame_weight_start are fractions of the run, in [0, 1]")
        if self.negative_pool < 0:
            raise ValueError(f"negative_pool must be 0 (fresh negatives) or a pool size, got {self.negative_pool}")
        if self.crop_size % 32:
            raise ValueError(f"crop_size must be a multiple of 32, got {self.crop_size}")
        if isinstance(self.decoder_channels, str):  # --param decoder_channels=512,256,256,128,64 ("": none)
            text = self.decoder_channels.strip()
            object.__setattr__(self, "decoder_channels", tuple(int(v) for v in text.split(",")) if text else None)
        elif self.decoder_channels is not None:
            object.__setattr__(self, "decoder_channels", tuple(int(v) for v in self.decoder_channels))

    def frame_smoothing_on(self, step: int) -> bool:
        """Whether the keys' frame smoothness term applies at this step (only from frame_smooth_start
        x steps on: key frames stay free while the query network learns)."""
        return bool(self.frame_smooth_weight) and step >= self.frame_smooth_start * self.steps

    def frame_weight_at(self, step: int) -> float:
        """The frame loss's weight at a step: frame_weight, then frame_weight_late from
        frame_weight_start x steps on (None: no change)."""
        if self.frame_weight_late is not None and step >= self.frame_weight_start * self.steps:
            return self.frame_weight_late
        return self.frame_weight


PRESETS = {
    # 64 px, x0.25 UNet with 32-channel thin levels, per-object output channels, 8 SIRENs of width 128:
    # 0.48 s per step of 16 crops on one core in a short measurement, 0.81 s over a 7,000-step run with
    # the other core busy (the review estimated 0.34 s, half a 96 px step). Key frames are free for the first 80 % of the run, then smoothed. (The pooled frame path,
    # global_frame, is off: not better after 1,200 steps, and with 8 separate object heads much worse.)
    "cpu": TrainConfig(crop_size=64, object_heads=True, steps=30000, frame_smooth_weight=1.0,
                       frame_smooth_start=0.8, negative_pool=0),
    # What the bundled synth-cpu.pt was trained with (96 px, one shared head; `make train` gives each stage's
    # overrides: the last three, `make train-synth`, `-s5` and `-s6`, negative_pool=0 and frame_weight=3).
    "cpu-v1": TrainConfig(preset="cpu-v1"),
    # The paper's configuration as far as it is stated (SurfEmb's code, which Corr2Distrib builds on):
    # 224 px crops, a full-width ResNet18-UNet whose decoder has 512/256/256/128/64 channels, per-object
    # outputs, SIREN keys of width 256, 50k model points, Adam at 1e-4 for the CNN and 3e-5 for the keys
    # (key_lr_scale 0.3), 2,000 warm-up steps then constant. Not reproducible here: ImageNet weights for
    # the encoder (none can be downloaded: trained from scratch) and a GPU (threads=0: torch's default).
    "paper": TrainConfig(preset="paper", crop_size=224, width=1.0, min_channels=0,
                         decoder_channels=(512, 256, 256, 128, 64), object_heads=True, frame_repr="axis_angle",
                         siren_width=256, positives=1024, negatives=1024, model_points=50000, steps=100000,
                         optimizer="adam", lr=1e-4, key_lr_scale=0.3, weight_decay=0.0, warmup_steps=2000,
                         schedule="constant", clip_grad=0.0, threads=0, negative_pool=0),
}


def preset_config(name: str, **overrides) -> TrainConfig:
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r} (available: {', '.join(PRESETS)})")
    known = {f.name: f.type for f in fields(TrainConfig)}
    for key in overrides:
        if key not in known:
            raise ValueError(f"unknown training parameter {key!r} (known: {', '.join(known)})")
    return replace(PRESETS[name], **overrides)


# Batches --------------------------------------------------------------------------------------
def _rotation_z(quarter_turns: int) -> np.ndarray:
    c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][quarter_turns % 4]
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


def rotate_quarter(image: np.ndarray, quarter_turns: int) -> np.ndarray:
    """The crop seen by its camera turned by quarter_turns x 90° about its optical axis
    (``R -> Rz R``): pixel offsets from the centre turn by the same angle."""
    return np.rot90(image, -quarter_turns, axes=(0, 1))


@dataclass
class Batch:
    images: torch.Tensor       # (B, 3, S, S) in [0, 1]
    visible: torch.Tensor      # (B, S, S) float
    amodal: torch.Tensor       # (B, S, S) float
    obj_ids: list[int]
    pixels: list[np.ndarray]   # per crop (P, 2) (v, u) of the positives
    points: list[np.ndarray]   # per crop (P, 3) mm: h(x)
    negatives: list[np.ndarray]  # per crop (Nn, 3) mm
    R: torch.Tensor            # (B, 3, 3) R_{C<-O} in the crop camera
    offsets: list[np.ndarray] | None = None  # per crop (P, 3) mm: δ of the frame smoothness term


def make_batch(crops: CropSet, surfaces: dict[int, "np.ndarray | SurfaceSampler"], config: TrainConfig,
               step: int) -> Batch:
    """The batch of a step, from default_rng([seed, step]) alone. surfaces: per object, a fixed pool of
    points (N, 3) the negatives are drawn from, or a SurfaceSampler for fresh ones (negative_sources)."""
    rng = np.random.default_rng([config.seed, step])
    index = rng.integers(0, len(crops), config.batch_size)
    images, visible, amodal, obj_ids, pixels, points, negatives, rotations = [], [], [], [], [], [], [], []
    for i in index:
        turns = int(rng.integers(0, 4))
        rgb = rotate_quarter(crops.rgb[i], turns).astype(np.float32) / 255.0
        # Colour: brightness, per-channel gains, contrast about the mean, sensor noise.
        rgb = rgb * rng.uniform(0.7, 1.3) * rng.uniform(0.85, 1.15, 3)
        mean = rgb.mean()
        rgb = (rgb - mean) * rng.uniform(0.7, 1.3) + mean
        rgb = rgb + rng.normal(0.0, rng.uniform(0.0, 0.04), rgb.shape)
        images.append(np.clip(rgb, 0.0, 1.0).transpose(2, 0, 1))
        masks = rotate_quarter(crops.masks[i], turns)
        visible.append(masks & 1)
        amodal.append((masks >> 1) & 1)
        v, u = np.nonzero(masks & 1)
        pick = rng.integers(0, len(v), config.positives)
        coords = rotate_quarter(crops.coords[i], turns)
        obj_id = int(crops.records["obj_id"][i])
        quantised = coords[v[pick], u[pick]].astype(np.float32)
        points.append(crops.coord_min[obj_id] + (quantised + 0.5) * crops.coord_scale[obj_id])
        pixels.append(np.stack([v[pick], u[pick]], axis=1))
        negatives.append(draw_negatives(surfaces[obj_id], config.negatives, rng))
        obj_ids.append(obj_id)
        rotations.append(_rotation_z(turns) @ crops.records["R"][i])
    offsets = None
    if config.frame_smoothing_on(step):
        # A generator of their own: the batches of a run without the term stay as they were.
        offset_rng = np.random.default_rng([config.seed, step, 1])
        offsets = [offset_rng.normal(0.0, config.frame_smooth_mm, (len(p), 3)) for p in points]
    return Batch(torch.from_numpy(np.stack(images).astype(np.float32)),
                 torch.from_numpy(np.stack(visible).astype(np.float32)),
                 torch.from_numpy(np.stack(amodal).astype(np.float32)), obj_ids, pixels, points, negatives,
                 torch.from_numpy(np.stack(rotations).astype(np.float32)), offsets)


# Losses ---------------------------------------------------------------------------------------
def geodesic_angle(R_a: torch.Tensor, R_b: torch.Tensor) -> torch.Tensor:
    """Angles (...,) in radians between rotations (..., 3, 3); clamped for a finite gradient."""
    trace = (R_a * R_b).sum((-2, -1))
    return torch.acos(torch.clamp((trace - 1) / 2, -1 + 1e-6, 1 - 1e-6))


def losses(query, keys, batch: Batch, config: TrainConfig, step: int | None = None) -> dict[str, torch.Tensor]:
    """The loss terms of a batch; step (None: the run's last) decides the scheduled weights."""
    step = config.steps if step is None else step
    index = [keys.index(o) for o in batch.obj_ids] if query.objects > 1 else None
    mask_logits, descriptors, frame_channels = query(batch.images, index)
    smoothing = config.frame_smoothing_on(step) and batch.offsets is not None
    mask_loss = (F.binary_cross_entropy_with_logits(mask_logits[:, 0], batch.visible)
                 + F.binary_cross_entropy_with_logits(mask_logits[:, 1], batch.amodal))
    nce, frame, smooth = [], [], []
    for b, obj_id in enumerate(batch.obj_ids):
        v, u = torch.from_numpy(batch.pixels[b][:, 0]), torch.from_numpy(batch.pixels[b][:, 1])
        query_desc = descriptors[b][:, v, u].T                      # (P, E)
        query_frames = frames_from_output(frame_channels[b][:, v, u].T, config.frame_repr)  # (P, 3, 3)
        surface = torch.from_numpy(np.concatenate([batch.points[b], batch.negatives[b]]).astype(np.float32))
        key_desc, key_frame_channels = keys(obj_id, surface)
        P = len(v)
        positive = (query_desc * key_desc[:P]).sum(-1, keepdim=True)
        negative = query_desc @ key_desc[P:].T
        logits = torch.cat([positive, negative], dim=1)
        nce.append(F.cross_entropy(logits, torch.zeros(P, dtype=torch.long)))
        key_frames = frames_from_output(key_frame_channels[:P], config.frame_repr)
        predicted = query_frames @ key_frames
        frame.append(geodesic_angle(predicted, batch.R[b].expand_as(predicted)).mean())
        if smoothing:
            moved = torch.from_numpy((batch.points[b] + batch.offsets[b]).astype(np.float32))
            moved_frames = frames_from_output(keys(obj_id, moved)[1], config.frame_repr)
            smooth.append(geodesic_angle(key_frames, moved_frames).mean())
    nce_loss = torch.stack(nce).mean()
    frame_loss = torch.stack(frame).mean()
    total = mask_loss + nce_loss + config.frame_weight_at(step) * frame_loss
    out = {"total": total, "mask": mask_loss, "nce": nce_loss, "frame": frame_loss}
    if smooth:
        out["frame_smooth"] = torch.stack(smooth).mean()
        out["total"] = total + config.frame_smooth_weight * out["frame_smooth"]
    return out


# Training -------------------------------------------------------------------------------------
def object_spheres(dataset: BopDataset, obj_ids: list[int]) -> tuple[list, list]:
    """Approximate bounding spheres (box centre, largest distance to it) of the models."""
    centres, radii = [], []
    for obj_id in obj_ids:
        points = dataset.model_points(obj_id)
        centre = 0.5 * (points.min(0) + points.max(0))
        centres.append(centre.tolist())
        radii.append(float(np.linalg.norm(points - centre, axis=1).max()))
    return centres, radii


def negative_sources(dataset: BopDataset, obj_ids: list[int], config: TrainConfig) -> dict:
    """Per object, what make_batch draws the InfoNCE negatives from: a SurfaceSampler (fresh points,
    ``negative_pool`` 0) or the run's fixed pool of ``negative_pool`` points."""
    if config.negative_pool:
        return surface_samples(dataset, obj_ids, count=config.negative_pool, seed=config.seed)
    meshes = {obj_id: dataset.mesh(obj_id) for obj_id in obj_ids}
    return {obj_id: SurfaceSampler(mesh.vertices, mesh.faces) for obj_id, mesh in meshes.items()}


def draw_negatives(source: "np.ndarray | SurfaceSampler", count: int, rng: np.random.Generator) -> np.ndarray:
    """count negatives (count, 3) from one of negative_sources' values: fresh points or pool rows."""
    if isinstance(source, SurfaceSampler):
        return source.sample(count, rng)
    return source[rng.integers(0, len(source), count)]


def surface_samples(dataset: BopDataset, obj_ids: list[int], count: int = 20000, seed: int = 0) -> dict:
    out = {}
    for obj_id in obj_ids:
        mesh = dataset.mesh(obj_id)
        out[obj_id] = sample_surface(mesh.vertices, mesh.faces, count, np.random.default_rng([seed, obj_id]))[0]
    return out


# What must agree between a run and the checkpoint it starts from (TrainConfig.init).
NETWORK_FIELDS = ("crop_size", "padding", "width", "min_channels", "descriptor_dim", "frame_repr", "siren_width",
                  "siren_layers", "siren_omega0", "siren_first_omega0", "obj_ids", "centres", "radii",
                  "object_heads", "global_frame", "decoder_channels")
#: What a field added since a checkpoint was saved reads as there (the networks it had then).
NETWORK_DEFAULTS = {"object_heads": False, "global_frame": False, "decoder_channels": None, "min_channels": 0}


def _listed(value):
    """Tuples as lists (a config read back from a checkpoint holds lists)."""
    return list(value) if isinstance(value, tuple) else value


def load_init(path, full_config: dict) -> dict:
    """The checkpoint a run starts from (TrainConfig.init), checked against the run's networks."""
    checkpoint = load_checkpoint(path)
    saved = checkpoint["config"]
    changed = [k for k in NETWORK_FIELDS
               if _listed(saved.get(k, NETWORK_DEFAULTS.get(k))) != _listed(full_config.get(k, NETWORK_DEFAULTS.get(k)))]
    if changed:
        raise DataFileError(f"{path}: init checkpoint of other networks ({', '.join(changed)} differ: "
                            + "; ".join(f"{k} {saved.get(k)!r} there, {full_config.get(k)!r} here" for k in changed)
                            + ")")
    return checkpoint


def learning_rate(config: TrainConfig, step: int) -> float:
    """Linear warm-up over warmup_steps, then constant or cosine decay to 0 at the last step."""
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    if config.schedule == "constant":
        return config.lr
    progress = (step - config.warmup_steps) / max(1, config.steps - config.warmup_steps)
    return config.lr * 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))


def _save(path: Path, payload: dict) -> None:
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def write_loss_plot(history: list[list[float]], path: Path) -> None:
    """losses.png: the total and each loss vs step (moving average over ~2 % of the run)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    array = np.asarray(history, dtype=np.float64)
    if len(array) == 0:
        return
    window = max(1, len(array) // 50)
    kernel = np.ones(window) / window
    figure, axis = plt.subplots(figsize=(7, 4), dpi=120)
    for column, name in enumerate(["total", "mask", "InfoNCE", "frame (rad)"], start=1):
        values = array[:, column]
        smooth = np.convolve(values, kernel, mode="valid") if len(values) >= window else values
        axis.plot(array[window - 1:, 0] if len(values) >= window else array[:, 0], smooth, label=name)
    axis.set_xlabel("step")
    axis.set_ylabel("loss")
    axis.set_yscale("log")
    axis.grid(True, alpha=0.3)
    axis.legend()
    axis.set_title("Corr2Distrib training losses")
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    plt.close(figure)
    from bopdist_eval.io import atomic_write_bytes

    atomic_write_bytes(path, buffer.getvalue())


def train(dataset: BopDataset, out_dir, config: TrainConfig, crops_dir=None, progress: bool = True,
          max_steps: int | None = None) -> Path:
    """Train (or resume) into out_dir; returns OUT/model.pt. max_steps: stop early after this
    many steps in this call (for tests; the run stays resumable)."""
    from tqdm import tqdm

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if config.threads:
        torch.set_num_threads(config.threads)
    crops_dir = Path(crops_dir) if crops_dir else out_dir / "crops"
    crops = prepare_crops(dataset, crops_dir, CropParams(size=config.crop_size, padding=config.padding,
                                                         seed=config.seed), progress=progress)
    obj_ids = sorted(int(o) for o in np.unique(crops.records["obj_id"]))
    centres, radii = object_spheres(dataset, obj_ids)
    full_config = {**asdict(config), "obj_ids": obj_ids, "centres": centres, "radii": radii,
                   "dataset": dataset.name, "split": dataset.split, "models": str(dataset.models_dir),
                   "crops": int(len(crops))}
    if config.init is not None:
        full_config["init_sha256"] = file_sha256(config.init) if Path(config.init).exists() else None
    torch.manual_seed(config.seed)
    query, keys = build_networks(full_config)
    parameters = list(query.parameters()) + list(keys.parameters())
    # The keys learn at key_lr_scale x lr: a SIREN's sine arguments move ω0 = 30 times faster than its
    # weights, and at the query network's rate the keys (and with them InfoNCE) collapse.
    groups = [{"params": list(query.parameters()), "scale": 1.0},
              {"params": list(keys.parameters()), "scale": config.key_lr_scale}]
    optimizer_class = torch.optim.AdamW if config.optimizer == "adamw" else torch.optim.Adam
    optimizer = optimizer_class(groups, lr=config.lr, weight_decay=config.weight_decay)
    history: list[list[float]] = []
    step = 0
    last = out_dir / "last.pt"
    if last.exists():
        checkpoint = load_checkpoint(last)
        # A resumed run no longer needs its init checkpoint (None: that file is gone; the saved hash stands).
        # The preset's name is not compared, its fields are (runs saved as "cpu" before cpu-v1 existed resume).
        ignored = ("crops", "models", "preset") + (("init_sha256",) if full_config.get("init_sha256", "") is None
                                                   else ())
        saved = {k: v for k, v in checkpoint["config"].items() if k not in ignored}
        wanted = {k: v for k, v in full_config.items() if k not in ignored}
        # A field added since the run was saved reads as its default there.
        defaults = {f.name: f.default for f in fields(TrainConfig)}
        changed = sorted(k for k in set(saved) | set(wanted)
                         if saved.get(k, defaults.get(k)) != wanted.get(k, defaults.get(k)))
        if changed:
            raise DataFileError(f"{last}: a run with another configuration ({', '.join(changed)} differ); "
                                "use another --out or remove it")
        if "init_sha256" in ignored:
            full_config["init_sha256"] = checkpoint["config"].get("init_sha256")
        query.load_state_dict(checkpoint["query"])
        keys.load_state_dict(checkpoint["keys"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        step = int(checkpoint["step"])
        history = [list(row) for row in checkpoint["history"]]
    elif config.init is not None:
        start = load_init(config.init, full_config)
        query.load_state_dict(start["query"])
        keys.load_state_dict(start["keys"])
    surfaces = negative_sources(dataset, obj_ids, config)
    query.train()
    keys.train()

    def payload(with_optimizer: bool) -> dict:
        out = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "config": full_config,
               "query": query.state_dict(), "keys": keys.state_dict(), "step": step, "history": history}
        if with_optimizer:
            out["optimizer"] = optimizer.state_dict()
        return out

    def save_all():
        _save(last, payload(True))
        write_loss_csv(history, out_dir / "losses.csv")
        write_loss_plot(history, out_dir / "losses.png")

    first_step = step
    end = config.steps if max_steps is None else min(config.steps, step + max_steps)
    bar = tqdm(total=config.steps, initial=step, desc="training corr2distrib", disable=not progress)
    started = time.perf_counter()
    while step < end:
        for group in optimizer.param_groups:
            group["lr"] = learning_rate(config, step) * group["scale"]
        batch = make_batch(crops, surfaces, config, step)
        terms = losses(query, keys, batch, config, step)
        optimizer.zero_grad(set_to_none=True)
        terms["total"].backward()
        if config.clip_grad and config.clip_per_network:
            # The keys' gradients (norm 7-20) would otherwise set the clip of the CNN's (~2) too.
            for group in optimizer.param_groups:
                torch.nn.utils.clip_grad_norm_(group["params"], config.clip_grad)
        elif config.clip_grad:
            torch.nn.utils.clip_grad_norm_(parameters, config.clip_grad)
        optimizer.step()
        history.append([step] + [float(terms[name].detach()) for name in ("total", "mask", "nce", "frame")])
        step += 1
        bar.update(1)
        if step % 10 == 0:
            extra = ({"key_turn": f"{math.degrees(float(terms['frame_smooth'].detach())):.1f}°"}
                     if "frame_smooth" in terms else {})
            bar.set_postfix(loss=f"{history[-1][1]:.3f}", nce=f"{history[-1][3]:.3f}",
                            frame=f"{math.degrees(history[-1][4]):.1f}°", **extra)
        if step % config.checkpoint_every == 0 or step == end:
            save_all()
    bar.close()
    if step == 0:  # the loop saves at its last step; a run with no step yet writes its files here
        save_all()
    query.eval()
    keys.eval()
    model_path = out_dir / "model.pt"
    # A finished run's model.pt is left as it is (a run started from it records its sha256).
    if step >= config.steps and (step > first_step or not model_path.exists()):
        _save(model_path, payload(False))
    elapsed = time.perf_counter() - started
    summary = (f"steps {step}/{config.steps}, {elapsed:.0f} s this call, query {parameter_count(query):,} + keys "
               f"{parameter_count(keys):,} parameters")
    atomic_write_text(out_dir / "train_summary.txt", summary + "\n")
    return model_path


def write_loss_csv(history: list[list[float]], path: Path) -> None:
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(["step", "total", "mask", "nce", "frame_rad"])
    writer.writerows([int(row[0])] + [f"{value:.6g}" for value in row[1:]] for row in history)
    atomic_write_text(path, buffer.getvalue())


def _is_our_checkpoint(path) -> bool:
    """Whether ``path`` is a Corr2Distrib checkpoint (any version): an earlier ``--install`` may be replaced."""
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # noqa: BLE001 - not a weights-only checkpoint: someone else's file
        return False
    return isinstance(checkpoint, dict) and checkpoint.get("format") == CHECKPOINT_FORMAT


def run_request(request: TrainRequest) -> None:
    """``bopdist train --method corr2distrib`` (:meth:`Corr2Distrib.train`): train (or resume) on the
    request's dataset with its preset and parameter overrides, then optionally install model.pt.
    Every output is checked before training starts: no input (an ``init`` checkpoint) written over,
    an ``--install`` target replaced only when it is a checkpoint of ours."""
    import shutil

    try:
        config = preset_config(request.preset, **request.params)
    except ValueError as error:
        raise DataFileError(f"corr2distrib: {error}") from None
    dataset = request.dataset
    out = Path(request.out) if request.out is not None else (
        Path("results") / "train" / f"corr2distrib_{dataset.name}_{request.preset}")
    crops = Path(request.crops) if request.crops is not None else None
    install = Path(request.install) if request.install is not None else None
    # A run continued from a checkpoint (init) never writes over it, nor installs over it.
    inputs = [config.init] if config.init else []
    outputs = [out / name for name in ("last.pt", "model.pt", "losses.csv", "losses.png", "train_summary.txt")]
    check_output_folder(out, "--out" if request.out is not None else None)
    check_outputs(outputs, inputs=inputs, given=out)
    if crops is not None:
        check_output_folder(crops, "--crops")
        check_crops_folder(crops, "--crops")
        check_outputs([crops / name for name in ("rgb.npy", "coords.npy", "masks.npy", "records.npy", "crops.json")]
                      + outputs, inputs=inputs, given=crops, option="--crops")
    if install is not None:
        check_outputs([install], inputs=inputs + outputs, option="--install")
        # Replaced only when it is a checkpoint of ours (an earlier install), checked before training.
        check_output_file(install, "--install", replaceable=_is_our_checkpoint)
    model = train(dataset, out, config, crops_dir=crops, progress=request.progress)
    print((out / "train_summary.txt").read_text().strip())
    print(f"wrote {out}/last.pt, model.pt, losses.csv, losses.png")
    if install is not None:
        install.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(install) as tmp:
            shutil.copyfile(model, tmp)
        print(f"installed {model} as {install}")
