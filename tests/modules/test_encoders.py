"""Tests of the conv and MLP encoders/decoders in veorl_torchrl.modules.encoders."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from veorl_torchrl.modules import MLP, ConvDecoder, ConvEncoder, MLPDecoder, MLPEncoder, preprocess_pixels
from veorl_torchrl.modules.encoders import (
    check_image_size,
    decoder_image_sizes,
    decoder_kernel_sizes,
    decoder_output_size,
    suggest_decoder_kernels,
)


def _images(*lead, size=32, channels=3):
    return torch.randint(0, 256, (*lead, channels, size, size), dtype=torch.uint8)


# ---------------------------------------------------------------------------------------------------------------
# ConvEncoder
# ---------------------------------------------------------------------------------------------------------------


def test_conv_encoder_64px_gives_1024_features_for_both_layouts():
    enc = ConvEncoder(image_size=64)
    assert enc.out_features == 1024
    assert enc(_images(2, size=64)).shape == (2, 1024)
    assert enc(_images(2, 3, size=64)).shape == (2, 3, 1024)


def test_conv_encoder_sequence_equals_flattened_batch():
    enc = ConvEncoder(image_size=32, depth=4)
    images = _images(2, 3)
    seq = enc(images)
    flat = enc(images.reshape(6, 3, 32, 32))
    assert seq.shape == (2, 3, enc.out_features)
    assert torch.allclose(seq.reshape(6, -1), flat, atol=1e-6)


def test_conv_encoder_default_layers_fit_the_image():
    def convs(enc):
        return [m for m in enc.net if isinstance(m, nn.Conv2d)]

    assert len(convs(ConvEncoder(image_size=64, depth=4))) == 4  # the paper's 4 convs
    small = ConvEncoder(image_size=32, depth=4)  # 4 convs do not fit 32 px: 32 -> 15 -> 6 -> 2
    assert len(convs(small)) == 3
    assert small.out_features == 16 * 2 * 2
    assert small(_images(2, 3)).shape == (2, 3, 16 * 2 * 2)


def test_conv_encoder_small_images_and_explicit_layers():
    enc = ConvEncoder(image_size=32, depth=4, num_layers=3)  # 32 -> 15 -> 6 -> 2
    assert enc.out_features == 16 * 2 * 2
    assert enc(_images(2)).shape == (2, 16 * 2 * 2)
    rect = ConvEncoder(image_size=(32, 48), depth=4, num_layers=3)  # 48 -> 23 -> 10 -> 4
    assert rect(torch.zeros(2, 3, 32, 48, dtype=torch.uint8)).shape == (2, 16 * 2 * 4)


def test_conv_encoder_uint8_and_float_agree():
    enc = ConvEncoder(image_size=32, depth=4)
    images = _images(2, 3)
    as_float = images.float() / 255.0 - 0.5
    assert torch.allclose(enc(images), enc(as_float), atol=1e-6)
    assert torch.allclose(preprocess_pixels(images), as_float)


def test_conv_encoder_does_not_modify_its_input():
    enc = ConvEncoder(image_size=32, depth=4)
    images = _images(2, 3)
    before = images.clone()
    enc(images)
    assert torch.equal(images, before)
    floats = torch.rand(2, 3, 32, 32) - 0.5
    before = floats.clone()
    enc(floats)
    assert torch.equal(floats, before)


def test_conv_encoder_wrong_image_size_names_expected_shape():
    enc = ConvEncoder(image_size=64, depth=4)
    with pytest.raises(ValueError, match=r"\[\*, 3, 64, 64\]"):
        enc(_images(2, size=32))
    with pytest.raises(ValueError, match=r"\[\*, 3, 64, 64\]"):
        enc(torch.zeros(2, 64, 64, 3, dtype=torch.uint8))  # channels last


def test_conv_encoder_too_small_image_raises():
    with pytest.raises(ValueError, match="too small"):
        ConvEncoder(image_size=3, depth=4)
    with pytest.raises(ValueError, match="too small"):
        ConvEncoder(image_size=32, depth=4, num_layers=4)


def test_preprocess_pixels_rejects_integer_non_uint8():
    with pytest.raises(TypeError, match="uint8"):
        preprocess_pixels(torch.zeros(3, 4, 4, dtype=torch.int32))


# ---------------------------------------------------------------------------------------------------------------
# ConvDecoder
# ---------------------------------------------------------------------------------------------------------------


def test_decoder_kernel_sizes():
    assert decoder_kernel_sizes(64) == (5, 5, 6, 6)
    for size in (32, 64, 128):
        kernels = decoder_kernel_sizes(size)
        out = 1
        for k in kernels:
            out = (out - 1) * 2 + k
        assert out == size
        assert list(kernels) == sorted(kernels)
    with pytest.raises(ValueError, match="kernel_sizes"):
        decoder_kernel_sizes(7)


def test_conv_decoder_64px_shapes():
    dec = ConvDecoder(12, image_size=64, depth=4)
    assert dec.first.in_features == 32 * 4
    assert dec.first.out_features == 4 * 4 * 5 * 5
    assert [m.kernel_size for m in dec.net if isinstance(m, nn.ConvTranspose2d)] == [(5, 5), (6, 6), (6, 6)]
    assert dec(torch.randn(2, 12)).shape == (2, 3, 64, 64)
    assert dec(torch.randn(2, 3, 12)).shape == (2, 3, 3, 64, 64)


def test_conv_decoder_32px():
    dec = ConvDecoder(10, image_size=32, depth=4)
    out = dec(torch.randn(2, 3, 10))
    assert out.shape == (2, 3, 3, 32, 32)
    assert torch.isfinite(out).all()


def test_conv_decoder_first_linear_equals_conv_transpose():
    depth, features = 4, 12
    dec = ConvDecoder(features, image_size=64, depth=depth)
    conv = nn.ConvTranspose2d(32 * depth, 4 * depth, 5, stride=2)
    with torch.no_grad():
        # ConvTranspose weight [in, out, k, k]; Linear weight [out * k * k, in] so that view(-1, out, k, k) works
        dec.first.weight.copy_(conv.weight.reshape(32 * depth, -1).t())
        dec.first_bias.copy_(conv.bias)
    f = torch.randn(3, features)
    hidden = dec.linear(f)
    ref_first = conv(hidden[:, :, None, None])
    assert ref_first.shape == (3, 4 * depth, 5, 5)
    got_first = dec.first(hidden).view(-1, 4 * depth, 5, 5) + dec.first_bias[:, None, None]
    assert torch.allclose(got_first, ref_first, atol=1e-5)
    # and the whole decoder equals the conv-transpose stack
    assert torch.allclose(dec(f), dec.net(ref_first), atol=1e-5)


def test_conv_decoder_bad_kernel_sizes_raise():
    with pytest.raises(ValueError, match="kernel_sizes"):
        ConvDecoder(8, image_size=64, depth=4, kernel_sizes=(5, 5))
    with pytest.raises(ValueError):
        ConvDecoder(8, image_size=7, depth=4)


@pytest.mark.parametrize("kernels", [(5, 5, 6, 6), (5, 6, 6), (4, 4, 4, 6), (3, 5, 7)])
def test_decoder_output_size_is_the_built_decoders(kernels):
    size = decoder_output_size(kernels)
    dec = ConvDecoder(6, image_size=size, depth=2, kernel_sizes=kernels)
    assert dec(torch.randn(2, 6)).shape == (2, 3, size, size)


def test_the_default_kernels_make_exactly_the_listed_sizes():
    sizes = decoder_image_sizes()
    assert {32, 64, 128} <= set(sizes) and 48 not in sizes and sizes == sorted(sizes)
    for size in range(16, 257):
        if size in sizes:
            assert decoder_output_size(check_image_size(size)) == size
        else:
            with pytest.raises(ValueError, match=f"cannot make {size}x{size}"):
                check_image_size(size)
    assert check_image_size(64) == decoder_kernel_sizes(64) == (5, 5, 6, 6)
    assert check_image_size(32) == (5, 6, 6)


def test_an_unmakeable_size_names_the_sizes_and_kernels_that_make_it():
    with pytest.raises(ValueError) as info:
        check_image_size(48)
    message = str(info.value)
    assert "29, 30, 32, 36, 61, 62, 64" in message and "kernel_sizes=[4, 4, 4, 6] make 48" in message
    with pytest.raises(ValueError, match=r"kernel_sizes \[5, 5, 6, 6\] make 64 pixels"):
        check_image_size(48, [5, 5, 6, 6])
    assert check_image_size(48, [4, 4, 4, 6]) == (4, 4, 4, 6)


def test_suggested_kernels_make_the_size_and_stay_near_the_default_depth():
    for size in range(16, 129):
        kernels = suggest_decoder_kernels(size)
        if kernels is not None:
            assert decoder_output_size(kernels) == size and list(kernels) == sorted(kernels)
            assert all(3 <= k <= 9 for k in kernels)
    assert suggest_decoder_kernels(48) == (4, 4, 4, 6)  # 4 layers: the widths of the 64 px decoder
    assert len(suggest_decoder_kernels(24)) == 3  # 3 layers near 32 px


def test_world_model_decoder_kernels_reach_the_decoder():
    from veorl_torchrl.modules import make_world_model

    wm = make_world_model(
        action_dim=2,
        image_size=48,
        decoder_kernels=(4, 4, 4, 6),
        cnn_depth=2,
        deter_dim=8,
        hidden_dim=8,
        stoch_dim=4,
        units=8,
        num_codes=4,
        code_dim=2,
        ban_hidden=8,
    )
    assert wm.decoder(torch.randn(1, wm.trunk.feature_dim)).shape == (1, 3, 48, 48)
    assert [m.kernel_size[0] for m in wm.decoder.net if isinstance(m, nn.ConvTranspose2d)] == [4, 4, 6]
    with pytest.raises(ValueError, match="kernel"):
        make_world_model(action_dim=2, image_size=48, cnn_depth=2)  # the default kernels make no 48 px


# ---------------------------------------------------------------------------------------------------------------
# MLPs
# ---------------------------------------------------------------------------------------------------------------


def test_mlp_encoder_decoder_shapes_and_size_check():
    enc = MLPEncoder(5, out_features=8, hidden=16)
    dec = MLPDecoder(8, 5, hidden=16)
    x = torch.randn(2, 3, 5)
    assert enc(x).shape == (2, 3, 8)
    assert dec(enc(x)).shape == (2, 3, 5)
    with pytest.raises(ValueError, match="size 5"):
        enc(torch.randn(2, 4))
    linear = MLP(4, 2, num_layers=0)
    assert len([m for m in linear.modules() if isinstance(m, nn.Linear)]) == 1


def test_mlp_on_sequences_equals_flat_rows_and_clones_nothing_in_the_backward():
    from veorl_torchrl.testing.autograd_graph import graph_node_names

    torch.manual_seed(0)
    mlp = MLP(6, 3, hidden=8, num_layers=2)
    x = torch.randn(4, 5, 6)
    out = mlp(x)
    assert out.shape == (4, 5, 3)
    torch.testing.assert_close(out, mlp(x.reshape(20, 6)).reshape(4, 5, 3))
    # a Linear returns a view for a [B, T, F] input; an in-place ELU on it would record CopySlices (a clone)
    assert "CopySlices" not in graph_node_names(out)
    assert mlp(torch.randn(0, 5, 6)).shape == (0, 5, 3)
