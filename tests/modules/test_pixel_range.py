"""Float pixels in [0, 1] (TorchRL's ToTensorImage) through ``pixel_range="unit"``: same embeddings and image
likelihood as the uint8 / centred inputs they stand for, and a clear error for the wrong range."""

import pytest
import torch

from veorl_torchrl.modules import ConvEncoder, preprocess_pixels
from veorl_torchrl.modules.world_model import make_world_model
from veorl_torchrl.objectives.sequence_terms import image_nll


def _frames(seed=0, shape=(2, 3, 3, 32, 32)):
    return torch.randint(0, 256, shape, generator=torch.Generator().manual_seed(seed), dtype=torch.uint8)


def test_preprocess_pixels_hand_values_for_each_range():
    unit = torch.tensor([0.0, 0.25, 1.0])
    assert preprocess_pixels(unit, float_range="unit").tolist() == [-0.5, -0.25, 0.5]
    assert preprocess_pixels(unit - 0.5).tolist() == [-0.5, -0.25, 0.5]  # centred: unchanged
    before = unit.clone()
    preprocess_pixels(unit, float_range="unit")
    assert torch.equal(unit, before)  # the input is left as it was


def test_wrong_range_names_the_option_and_the_fix():
    with pytest.raises(ValueError, match=r"\[-0.5, 0.5\] with pixel_range='centered'.*pixel_range='unit'"):
        preprocess_pixels(torch.tensor([0.0, 0.9]))  # ToTensorImage output given to a centred model
    with pytest.raises(ValueError, match=r"\[0, 1\] with pixel_range='unit'.*pixel_range='centered'"):
        preprocess_pixels(torch.tensor([-0.4, 0.2]), float_range="unit")
    with pytest.raises(ValueError, match="float_range='rgb'"):
        preprocess_pixels(torch.zeros(2), float_range="rgb")
    with pytest.raises(ValueError, match="ConvEncoder: pixel_range='x'"):
        ConvEncoder(image_size=32, pixel_range="x")


def test_unit_float_frames_give_the_uint8_embeddings_and_likelihood():
    torch.manual_seed(0)
    centred = make_world_model(action_dim=2, image_size=32, cnn_depth=4, deter_dim=8, hidden_dim=8, stoch_dim=4,
                               units=8, num_codes=4)  # fmt: skip
    unit = make_world_model(action_dim=2, image_size=32, cnn_depth=4, deter_dim=8, hidden_dim=8, stoch_dim=4,
                            units=8, num_codes=4, pixel_range="unit")  # fmt: skip
    unit.load_state_dict(centred.state_dict())
    assert unit.encoder.pixel_range == unit.decoder.pixel_range == "unit"
    frames = _frames()
    as_unit = frames.float() / 255.0  # what ToTensorImage gives
    torch.testing.assert_close(unit.encoder(as_unit), centred.encoder(frames), rtol=1e-5, atol=1e-5)
    features = torch.randn(2, 3, centred.trunk.feature_dim)
    torch.testing.assert_close(
        image_nll(unit.decoder, features, as_unit), image_nll(centred.decoder, features, frames), rtol=1e-5, atol=1e-3
    )
    with pytest.raises(ValueError, match="pixel_range='unit'"):
        centred.encoder(as_unit.clamp_min(0.6))  # unit frames given to a centred model are refused, not shifted
