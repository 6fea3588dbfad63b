"""Corr2Distrib's networks: the UNet query network ψ (ResNet18-shaped encoder) and the SIREN keys φ.

Written here (torchvision does not load with this torch build, and no pretrained weights can be
downloaded): the encoder follows ResNet18's shape (7x7/2 stem, 3x3/2 max pool, four stages of two
basic blocks at 64, 128, 256, 512 channels, strides 4 to 32) with every width multiplied by
``width``; the decoder upsamples stage by stage with skip connections back to full resolution.

Heads, per pixel of the crop (METHOD.md):
- mask logits: channel 0 the visible mask ψ_M, channel 1 the amodal mask;
- descriptor ψ_d (E channels, raw dot products with the keys, no normalisation);
- local frame ψ_LF = R_{C<-L_X} in the crop camera (allocentric, see crops.py): 3 channels
  (rotation vector) or 6 (two columns, Gram-Schmidt), ``frame_repr``.

Object conditioning (``objects`` > 1): besides the shared 1x1 output layer, one block of 2 + E + F
output channels per object, added to the shared outputs (zero at initialisation); ``forward(image,
object_index)`` adds each crop's own object's block (SurfEmb's per-object outputs: one network, a
1x1 output layer per object). ``global_frame``: a pooled path
from the stride-32 features (global average pool, one linear layer per object) whose F channels
are added to every pixel's frame channels before they become a rotation: one orientation per crop
that the per-pixel channels refine (aimed at the per-crop bias of the per-pixel frames).

Keys φ, one SIREN per object (sine layers, ω0 = 30; input: the model point normalised by the
object's bounding sphere): φ_d(X) ∈ R^E and φ_LF(X) = R_{L_X<-O} in the same representation.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

FRAME_CHANNELS = {"axis_angle": 3, "6d": 6}


def frames_from_output(output: torch.Tensor, frame_repr: str) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) from a frame head's channels (..., 3) or (..., 6)."""
    if frame_repr == "axis_angle":
        return axis_angle_to_matrix(output)
    if frame_repr == "6d":
        first = F.normalize(output[..., 0:3], dim=-1)
        second = output[..., 3:6] - (first * output[..., 3:6]).sum(-1, keepdim=True) * first
        second = F.normalize(second, dim=-1)
        third = torch.cross(first, second, dim=-1)
        return torch.stack([first, second, third], dim=-1)
    raise ValueError(f"frame_repr must be one of {sorted(FRAME_CHANNELS)}, got {frame_repr!r}")


def axis_angle_to_matrix(rotvec: torch.Tensor) -> torch.Tensor:
    """Rodrigues: rotation vectors (..., 3) -> (..., 3, 3), smooth at zero (Taylor terms)."""
    angle2 = (rotvec * rotvec).sum(-1, keepdim=True)
    angle = torch.sqrt(angle2 + 1e-12)
    small = angle2 < 1e-6
    sin_term = torch.where(small, 1 - angle2 / 6, torch.sin(angle) / angle)
    cos_term = torch.where(small, 0.5 - angle2 / 24, (1 - torch.cos(angle)) / (angle2 + 1e-12))
    x, y, z = rotvec.unbind(-1)
    zero = torch.zeros_like(x)
    skew = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(*rotvec.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device).expand_as(skew)
    return eye + sin_term[..., None] * skew + cos_term[..., None] * (skew @ skew)


class BasicBlock(nn.Module):
    """ResNet's basic block: two 3x3 convolutions with batch norm and a (projected) shortcut."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_channels)
        self.shortcut = None
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(nn.Conv2d(in_channels, out_channels, 1, stride, bias=False),
                                          nn.BatchNorm2d(out_channels))

    def forward(self, x):
        out = F.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return F.relu(out + (x if self.shortcut is None else self.shortcut(x)))


def _conv_bn_relu(in_channels: int, out_channels: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(in_channels, out_channels, 3, 1, 1, bias=False), nn.BatchNorm2d(out_channels),
                         nn.ReLU(inplace=True))


class ResNet18Encoder(nn.Module):
    """ResNet18's layout at ``width`` times its channels; features at strides 2, 4, 8, 16, 32."""

    def __init__(self, width: float = 1.0):
        super().__init__()
        channels = [max(8, int(round(c * width))) for c in (64, 128, 256, 512)]
        self.channels = [channels[0]] + channels
        self.stem = nn.Sequential(nn.Conv2d(3, channels[0], 7, 2, 3, bias=False), nn.BatchNorm2d(channels[0]),
                                  nn.ReLU(inplace=True))
        stages = []
        previous = channels[0]
        for index, out in enumerate(channels):
            stride = 1 if index == 0 else 2
            stages.append(nn.Sequential(BasicBlock(previous, out, stride), BasicBlock(out, out)))
            previous = out
        self.stages = nn.ModuleList(stages)

    def forward(self, x) -> list[torch.Tensor]:
        features = [self.stem(x)]
        out = F.max_pool2d(features[0], 3, 2, 1)
        for stage in self.stages:
            out = stage(out)
            features.append(out)
        return features


class QueryNetwork(nn.Module):
    """ψ: crop (B, 3, S, S) in [0, 1] -> mask logits (B, 2, S, S), descriptors (B, E, S, S),
    frame channels (B, 3 or 6, S, S). S must be a multiple of 32. min_channels: the fewest
    channels of a decoder level and of the full-resolution layer (at width 0.25 the encoder's
    16-channel stride-2/4 skips would otherwise leave the 2 + E + 6 outputs of the head a
    16- and then 8-channel bottleneck, fewer than the outputs themselves); 0: the skips' widths.
    decoder_channels: the widths of the four decoder levels (strides 16, 8, 4, 2) and of the
    full-resolution layer, five numbers (SurfEmb's decoder: 512, 256, 256, 128, 64); None: from the
    skips and min_channels. objects: output blocks (one per object, selected by ``object_index`` in
    forward; 1: one shared head). global_frame: the pooled per-crop frame path (module docstring)."""

    def __init__(self, width: float = 0.25, descriptor_dim: int = 12, frame_repr: str = "axis_angle",
                 min_channels: int = 0, decoder_channels: tuple[int, ...] | None = None, objects: int = 1,
                 global_frame: bool = False):
        super().__init__()
        if frame_repr not in FRAME_CHANNELS:
            raise ValueError(f"frame_repr must be one of {sorted(FRAME_CHANNELS)}, got {frame_repr!r}")
        if decoder_channels is not None and len(decoder_channels) != 5:
            raise ValueError(f"decoder_channels must be five widths (strides 16, 8, 4, 2, 1), got {decoder_channels}")
        if objects < 1:
            raise ValueError(f"objects must be >= 1, got {objects}")
        self.descriptor_dim = descriptor_dim
        self.frame_repr = frame_repr
        self.objects = int(objects)
        self.outputs = 2 + descriptor_dim + FRAME_CHANNELS[frame_repr]
        self.encoder = ResNet18Encoder(width)
        skips = self.encoder.channels  # strides 2, 4, 8, 16, 32
        decoder = []
        previous = skips[-1]
        for level, skip in enumerate(reversed(skips[:-1])):  # up to strides 16, 8, 4, 2
            out = decoder_channels[level] if decoder_channels is not None else max(skip, min_channels)
            decoder.append(nn.Sequential(_conv_bn_relu(previous + skip, out), _conv_bn_relu(out, out)))
            previous = out
        self.decoder = nn.ModuleList(decoder)
        full = max(8, skips[0] // 2)
        self.image_skip = _conv_bn_relu(3, full)
        full_out = decoder_channels[4] if decoder_channels is not None else max(full, min_channels)
        if decoder_channels is not None or min_channels:
            # The full-resolution layer: 1x1 (a 3x3 at S x S would cost more than the rest of the network).
            self.full_resolution = nn.Sequential(nn.Conv2d(previous + full, full_out, 1, bias=False),
                                                 nn.BatchNorm2d(full_out), nn.ReLU(inplace=True))
            full = full_out
        else:
            self.full_resolution = _conv_bn_relu(previous + full, full)
        self.head = nn.Conv2d(full, self.outputs, 1)
        self.object_head = None
        if self.objects > 1:
            # Per-object output channels on top of the shared ones, zero at the start: early on every
            # object trains the shared head (measured: 8 separate heads from the start learned the
            # frames slower, 57-92° against 50° after 1,200 steps), then each object's own block grows.
            self.object_head = nn.Conv2d(full, self.outputs * self.objects, 1)
            with torch.no_grad():
                self.object_head.weight.zero_()
                self.object_head.bias.zero_()
        self.global_frame = None
        if global_frame:
            self.global_frame = nn.Linear(skips[-1], FRAME_CHANNELS[frame_repr] * self.objects)
            with torch.no_grad():  # starts as no change to the per-pixel frames
                self.global_frame.weight.mul_(0.1)
                self.global_frame.bias.zero_()
        self.register_buffer("mean", torch.tensor([0.5, 0.5, 0.5]).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor([0.25, 0.25, 0.25]).view(1, 3, 1, 1))

    def _select(self, out: torch.Tensor, object_index, channels: int) -> torch.Tensor:
        """Each crop's own object's block of channels: (B, objects * channels, ...) -> (B, channels, ...)."""
        if self.objects == 1:
            return out
        if object_index is None:
            raise ValueError(f"this network has {self.objects} object heads: forward needs each crop's object index")
        index = torch.as_tensor(object_index, dtype=torch.long, device=out.device).reshape(-1)
        if len(index) != out.shape[0] or bool(((index < 0) | (index >= self.objects)).any()):
            raise ValueError(f"object indices {index.tolist()} do not fit {out.shape[0]} crops and "
                             f"{self.objects} heads")
        blocks = out.reshape(out.shape[0], self.objects, channels, *out.shape[2:])
        return blocks[torch.arange(out.shape[0], device=out.device), index]

    def forward(self, image: torch.Tensor, object_index=None):
        if image.shape[-1] % 32 or image.shape[-2] % 32:
            raise ValueError(f"crop size must be a multiple of 32, got {tuple(image.shape[-2:])}")
        x = (image - self.mean) / self.std
        features = self.encoder(x)
        out = features[-1]
        for block, skip in zip(self.decoder, reversed(features[:-1])):
            out = F.interpolate(out, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            out = block(torch.cat([out, skip], dim=1))
        out = F.interpolate(out, size=image.shape[-2:], mode="bilinear", align_corners=False)
        out = self.full_resolution(torch.cat([out, self.image_skip(x)], dim=1))
        features_full = out
        out = self.head(features_full)
        if self.object_head is not None:
            out = out + self._select(self.object_head(features_full), object_index, self.outputs)
        E = self.descriptor_dim
        frames = out[:, 2 + E:]
        if self.global_frame is not None:
            pooled = self.global_frame(features[-1].mean(dim=(2, 3)))
            frames = frames + self._select(pooled, object_index, frames.shape[1])[:, :, None, None]
        return out[:, :2], out[:, 2:2 + E], frames


class SineLayer(nn.Module):
    """sin(ω0 (W x + b)) with SIREN's initialisation (first layer U(-1/n, 1/n), others
    U(-sqrt(6/n)/ω0, sqrt(6/n)/ω0))."""

    def __init__(self, in_features: int, out_features: int, omega0: float = 30.0, first: bool = False):
        super().__init__()
        self.omega0 = omega0
        self.linear = nn.Linear(in_features, out_features)
        bound = 1 / in_features if first else math.sqrt(6 / in_features) / omega0
        with torch.no_grad():
            self.linear.weight.uniform_(-bound, bound)

    def forward(self, x):
        return torch.sin(self.omega0 * self.linear(x))


class Siren(nn.Module):
    """(N, 3) normalised points -> (N, out_features)."""

    def __init__(self, out_features: int, width: int = 128, layers: int = 3, omega0: float = 30.0,
                 first_omega0: float | None = None):
        super().__init__()
        blocks = [SineLayer(3, width, omega0 if first_omega0 is None else first_omega0, first=True)]
        blocks += [SineLayer(width, width, omega0) for _ in range(layers - 1)]
        self.body = nn.Sequential(*blocks)
        # Output layer: unit-scale outputs (SIREN's hidden-layer bound divided by ω0 would make the keys
        # ~0.01 and the InfoNCE logits ~1e-4, a saddle that short CPU runs do not leave).
        self.out = nn.Linear(width, out_features)
        bound = math.sqrt(6 / width)
        with torch.no_grad():
            self.out.weight.uniform_(-bound, bound)
            self.out.bias.zero_()

    def forward(self, x):
        return self.out(self.body(x))


class KeyModels(nn.Module):
    """φ for a set of objects: one SIREN each. ``forward(obj_id, points (N, 3) mm)`` ->
    (keys (N, E), frame channels (N, 3 or 6)). centres/radii: the bounding spheres (approximate:
    the box centre and the largest distance to it)."""

    def __init__(self, obj_ids: list[int], centres: torch.Tensor, radii: torch.Tensor, descriptor_dim: int = 12,
                 frame_repr: str = "axis_angle", width: int = 128, layers: int = 3, omega0: float = 30.0,
                 first_omega0: float | None = None):
        super().__init__()
        self.obj_ids = [int(o) for o in obj_ids]
        self.descriptor_dim = descriptor_dim
        self.frame_repr = frame_repr
        self.register_buffer("centres", torch.as_tensor(centres, dtype=torch.float32).reshape(-1, 3))
        self.register_buffer("radii", torch.as_tensor(radii, dtype=torch.float32).reshape(-1))
        self.sirens = nn.ModuleList(
            Siren(descriptor_dim + FRAME_CHANNELS[frame_repr], width, layers, omega0, first_omega0)
            for _ in self.obj_ids)

    def index(self, obj_id: int) -> int:
        try:
            return self.obj_ids.index(int(obj_id))
        except ValueError:
            raise KeyError(f"no key model for object {obj_id} (trained on {self.obj_ids})") from None

    def forward(self, obj_id: int, points: torch.Tensor):
        i = self.index(obj_id)
        normalised = (points - self.centres[i]) / self.radii[i]
        out = self.sirens[i](normalised)
        return out[..., :self.descriptor_dim], out[..., self.descriptor_dim:]


def parameter_count(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
