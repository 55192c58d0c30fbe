"""InterpolateResize: TorchRL's Resize contract (shape, spec, resets) without torchvision, with hand values."""

import pytest
import torch
from torchrl.envs import Compose, GymEnv, InitTracker, ToTensorImage, TransformedEnv
from torchrl.envs.utils import check_env_specs

from veorl_torchrl.envs.resize import InterpolateResize


def test_area_mode_is_the_block_mean_and_the_input_is_unchanged():
    frames = torch.arange(2 * 3 * 4 * 4, dtype=torch.float32).reshape(2, 3, 4, 4)
    before = frames.clone()
    out = InterpolateResize(2, interpolation="area")._apply_transform(frames)
    expected = frames.reshape(2, 3, 2, 2, 2, 2).mean(dim=(3, 5))  # [.., 2 rows, 2, 2 cols, 2] -> block means
    torch.testing.assert_close(out, expected)
    assert torch.equal(frames, before)


def test_bilinear_keeps_a_constant_image_and_resizes_width_and_height_apart():
    frames = torch.full((5, 1, 3, 12, 8), 0.25)  # extra leading dims are kept
    out = InterpolateResize(4, 6)._apply_transform(frames)
    assert out.shape == (5, 1, 3, 6, 4)
    torch.testing.assert_close(out, torch.full_like(out, 0.25))


def test_uint8_frames_are_rounded_back_to_uint8():
    frames = torch.tensor([[[[0, 255], [255, 0]]]], dtype=torch.uint8).expand(1, 3, 2, 2)
    out = InterpolateResize(1, interpolation="area")._apply_transform(frames)
    assert out.dtype == torch.uint8 and out.flatten().tolist() == [128, 128, 128]  # 127.5 rounds to 128


def test_bad_arguments_and_frames_name_the_fix():
    with pytest.raises(ValueError, match="interpolation='linear'"):
        InterpolateResize(8, interpolation="linear")
    with pytest.raises(ValueError, match="w=0"):
        InterpolateResize(0)
    with pytest.raises(ValueError, match="ToTensorImage"):
        InterpolateResize(8)._apply_transform(torch.zeros(4, 4))


def test_gym_pixels_to_tensor_image_and_resize_end_to_end():
    env = TransformedEnv(
        GymEnv("Pendulum-v1", from_pixels=True, pixels_only=False),
        Compose(ToTensorImage(), InterpolateResize(32), InitTracker()),
    )
    try:
        assert env.observation_spec["pixels"].shape == (3, 32, 32)
        check_env_specs(env, seed=0)
        rollout = env.rollout(4)
    finally:
        env.close()
    for key in ("pixels", ("next", "pixels")):
        pixels = rollout[key]
        assert pixels.shape == (4, 3, 32, 32) and pixels.dtype == torch.float32
        assert 0.0 <= float(pixels.min()) and float(pixels.max()) <= 1.0


def test_gym_pixels_feed_a_unit_range_world_model_through_the_layout_adapter():
    from tensordict import TensorDict

    from veorl_torchrl.data import from_torchrl_layout
    from veorl_torchrl.modules import make_world_model
    from veorl_torchrl.objectives import TrunkLoss

    env = TransformedEnv(
        GymEnv("Pendulum-v1", from_pixels=True, pixels_only=False),
        Compose(ToTensorImage(), InterpolateResize(32), InitTracker()),
    )
    try:
        torch.manual_seed(0)
        rollout = env.rollout(6)
    finally:
        env.close()
    rows = from_torchrl_layout(rollout.unsqueeze(0))  # one slice of 6 transitions -> 7 rows of float [0, 1] frames
    assert rows["pixels"].shape == (1, 7, 3, 32, 32) and rows["pixels"].dtype == torch.float32
    wm = make_world_model(action_dim=1, image_size=32, cnn_depth=4, deter_dim=8, hidden_dim=8, stoch_dim=4,
                          units=8, num_codes=4, pixel_range="unit")  # fmt: skip
    out = TrunkLoss(wm)(TensorDict({"target": rows}, batch_size=[]))
    total = sum(v for k, v in out.items() if k.startswith("loss_"))
    assert torch.isfinite(total)
    total.backward()
    assert next(wm.encoder.parameters()).grad.abs().sum() > 0
