"""Query network and keys: shapes, sizes of the presets, rotation parameterisations."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bopdist_eval.geometry.rotations import random_rotations, rotation_vector_to_matrix
from methods.corr2distrib.networks import (KeyModels, QueryNetwork, ResNet18Encoder, axis_angle_to_matrix,
                                           frames_from_output, parameter_count)


def test_encoder_has_resnet18_shape():
    encoder = ResNet18Encoder(1.0)
    features = encoder(torch.zeros(1, 3, 64, 64))
    assert [f.shape[1] for f in features] == [64, 64, 128, 256, 512]
    assert [f.shape[-1] for f in features] == [32, 16, 8, 4, 2]
    # torchvision's resnet18 has 11,176,512 parameters without its fc layer: the same blocks.
    assert parameter_count(encoder) == 11_176_512


@pytest.mark.parametrize("frame_repr, channels", [("axis_angle", 3), ("6d", 6)])
def test_query_network_outputs_per_pixel(frame_repr, channels):
    net = QueryNetwork(0.25, 12, frame_repr).eval()
    with torch.no_grad():
        masks, descriptors, frames = net(torch.rand(2, 3, 96, 96))
    assert masks.shape == (2, 2, 96, 96) and descriptors.shape == (2, 12, 96, 96)
    assert frames.shape == (2, channels, 96, 96)
    assert 0.5e6 < parameter_count(net) < 4e6  # the cpu preset's ~1 M parameters
    with pytest.raises(ValueError, match="multiple of 32"):
        net(torch.rand(1, 3, 90, 90))


def test_min_channels_widens_the_thin_decoder_levels_only():
    thin = QueryNetwork(0.25, 12, "6d")
    wide = QueryNetwork(0.25, 12, "6d", min_channels=32)
    assert [level[1][0].out_channels for level in thin.decoder] == [64, 32, 16, 16]
    assert [level[1][0].out_channels for level in wide.decoder] == [64, 32, 32, 32]
    assert thin.head.in_channels == 8 and wide.head.in_channels == 32
    with torch.no_grad():
        masks, descriptors, frames = wide.eval()(torch.rand(1, 3, 64, 64))
    assert masks.shape == (1, 2, 64, 64) and descriptors.shape == (1, 12, 64, 64) and frames.shape == (1, 6, 64, 64)
    # Full width: every level is already wider than 32, only the full-resolution layer changes.
    assert [level[1][0].out_channels for level in QueryNetwork(1.0, 12, "6d", 32).decoder] == [256, 128, 64, 64]


def test_axis_angle_matches_rodrigues_and_is_smooth_at_zero():
    rng = np.random.default_rng(0)
    rotvecs = np.concatenate([rng.normal(size=(50, 3)) * 1.5, rng.normal(size=(5, 3)) * 1e-5, np.zeros((1, 3))])
    ours = axis_angle_to_matrix(torch.tensor(rotvecs)).numpy()
    np.testing.assert_allclose(ours, rotation_vector_to_matrix(rotvecs), atol=1e-9)
    zero = torch.zeros(1, 3, requires_grad=True)
    axis_angle_to_matrix(zero).sum().backward()
    assert torch.isfinite(zero.grad).all()


def test_6d_frames_are_rotations_and_recover_their_columns():
    R = torch.tensor(random_rotations(20, np.random.default_rng(1)))
    channels = torch.cat([R[..., 0] * 2.0, R[..., 1] + 0.3 * R[..., 0]], dim=-1)
    out = frames_from_output(channels, "6d")
    torch.testing.assert_close(out, R, atol=1e-6, rtol=0)


def test_keys_normalise_points_by_the_bounding_sphere():
    keys = KeyModels([3, 7], torch.tensor([[0.0, 0, 0], [100.0, 0, 0]]), torch.tensor([50.0, 10.0]), 12, "6d", 32)
    descriptors, frames = keys(7, torch.tensor([[100.0, 0, 0], [110.0, 0, 0]]))
    assert descriptors.shape == (2, 12) and frames.shape == (2, 6)
    same = keys.sirens[1](torch.tensor([[0.0, 0, 0], [1.0, 0, 0]]))
    torch.testing.assert_close(torch.cat([descriptors, frames], 1), same)
    with pytest.raises(KeyError, match="no key model for object 5"):
        keys(5, torch.zeros(1, 3))


def test_object_heads_give_each_crop_its_own_objects_outputs():
    torch.manual_seed(0)
    net = QueryNetwork(0.125, 4, "6d", min_channels=16, objects=3).eval()
    assert net.head.out_channels == 2 + 4 + 6 and net.object_head.out_channels == 3 * (2 + 4 + 6)
    image = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        # At initialisation the object blocks are zero: every object gets the shared outputs.
        torch.testing.assert_close(net(image, [0])[1], net(image, [2])[1])
        net.object_head.weight.normal_()
        net.object_head.bias.normal_()
        per_object = [net(image, [i]) for i in range(3)]
        both = net(image.expand(2, -1, -1, -1), [2, 0])
        # The same features, object i's block of the 1x1 output layer.
        assert not torch.allclose(per_object[0][1], per_object[1][1])
    torch.testing.assert_close(both[1][1], per_object[0][1][0])
    torch.testing.assert_close(both[1][0], per_object[2][1][0])
    with pytest.raises(ValueError, match="object index"):
        net(image)
    with pytest.raises(ValueError, match="do not fit"):
        net(image, [3])


def test_global_frame_path_adds_one_pooled_orientation_per_crop():
    torch.manual_seed(0)
    net = QueryNetwork(0.125, 4, "6d", min_channels=16, objects=2, global_frame=True).eval()
    image = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        _, _, with_path = net(image, [0, 1])
        net.global_frame.weight.zero_()
        net.global_frame.bias.zero_()
        _, _, without = net(image, [0, 1])
        net.global_frame.bias[6:].fill_(1.0)  # object 1's channels only
        _, _, shifted = net(image, [0, 1])
    assert not torch.allclose(with_path, without)
    torch.testing.assert_close(shifted[0], without[0])
    torch.testing.assert_close(shifted[1], without[1] + 1.0)


def test_decoder_channels_set_every_decoder_level_and_the_full_resolution_layer():
    net = QueryNetwork(0.25, 12, "6d", decoder_channels=(96, 64, 48, 32, 24))
    assert [level[1][0].out_channels for level in net.decoder] == [96, 64, 48, 32]
    assert net.head.in_channels == 24
    with pytest.raises(ValueError, match="five widths"):
        QueryNetwork(0.25, 12, "6d", decoder_channels=(64, 32))
