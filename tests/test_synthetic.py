"""Tests of the procedural video world (veorl_torchrl.testing.synthetic) and of the world-model demo script."""

from __future__ import annotations

import importlib.util
import json
import math
import time
from pathlib import Path

import pytest
import torch

from veorl_torchrl.data import keys
from veorl_torchrl.testing import (
    SOURCE_STYLE,
    TARGET_STYLE,
    random_actions,
    render_frames,
    rollout,
    smooth_actions,
    source_batch,
    target_batch,
    veorl_batch,
)

DEMO = Path(__file__).resolve().parents[1] / "examples" / "world_model_demo.py"


def _palette(style) -> torch.Tensor:
    return torch.tensor([style.background, style.goal_color, style.object_color], dtype=torch.float32)


def _object_centroid(pixels: torch.Tensor, style=TARGET_STYLE) -> torch.Tensor:
    """``(x, y)`` centroid ``[*, 2]`` of the pixels whose colour is nearest the object's, for ``[*, 3, S, S]``."""
    colors = pixels.float().movedim(-3, -1)  # [*, S, S, 3]
    dist = (colors[..., None, :] - _palette(style)).pow(2).sum(-1)  # [*, S, S, 3]
    mask = (dist.argmin(-1) == 2).float()
    size = pixels.shape[-1]
    grid = torch.arange(size, dtype=torch.float32) + 0.5
    count = mask.sum((-1, -2)).clamp_min(1.0)
    x = (mask * grid).sum((-1, -2)) / count
    y = (mask * grid[:, None]).sum((-1, -2)) / count
    return torch.stack([x, y], -1)


def test_target_batch_shapes_and_dtypes():
    td = target_batch(3, 7, image_size=16, seed=0)
    assert td.batch_size == torch.Size([3, 7])
    assert set(td.keys()) == {keys.PIXELS, keys.ACTION, keys.REWARD, keys.IS_INIT}
    assert td[keys.PIXELS].shape == (3, 7, 3, 16, 16) and td[keys.PIXELS].dtype == torch.uint8
    assert td[keys.ACTION].shape == (3, 7, 2) and td[keys.ACTION].dtype == torch.float32
    assert td[keys.REWARD].shape == (3, 7) and td[keys.REWARD].dtype == torch.float32
    assert td[keys.IS_INIT].shape == (3, 7) and td[keys.IS_INIT].dtype == torch.bool


def test_dreamer_layout():
    td = target_batch(4, 9, image_size=32, seed=1)
    assert (td[keys.ACTION][:, 0] == 0).all()
    assert (td[keys.REWARD][:, 0] == 0).all()
    assert td[keys.IS_INIT][:, 0].all() and not td[keys.IS_INIT][:, 1:].any()
    # reward = -distance to the goal / image size: within [-sqrt(2), 0], and non-zero once the object moved
    reward = td[keys.REWARD][:, 1:]
    assert (reward <= 0).all() and (reward >= -math.sqrt(2.0)).all()
    assert (reward < 0).float().mean() > 0.9


def test_source_batch_has_no_actions_or_rewards():
    td = source_batch(2, 5, image_size=16, seed=0)
    assert set(td.keys()) == {keys.PIXELS, keys.IS_INIT}
    assert td.batch_size == torch.Size([2, 5])
    assert td[keys.PIXELS].shape == (2, 5, 3, 16, 16) and td[keys.PIXELS].dtype == torch.uint8
    assert td[keys.IS_INIT][:, 0].all() and not td[keys.IS_INIT][:, 1:].any()


def test_source_domain_is_shifted():
    target = target_batch(4, 6, image_size=32, seed=0)[keys.PIXELS]
    source = source_batch(4, 6, image_size=32, seed=0)[keys.PIXELS]
    # the most common colour of each frame is its background
    corner = target[:, :, :, 0, 0] == torch.tensor(TARGET_STYLE.background, dtype=torch.uint8)
    assert corner.all(-1).float().mean() > 0.9
    target_mean = target.float().mean((0, 1, 3, 4))
    source_mean = source.float().mean((0, 1, 3, 4))
    assert (target_mean - source_mean).abs().max() > 20
    # the source object is a larger disc: more object-coloured pixels than the target square
    src_area = (_nearest_color(source, SOURCE_STYLE) == 2).float().sum((-1, -2)).mean()
    tgt_area = (_nearest_color(target, TARGET_STYLE) == 2).float().sum((-1, -2)).mean()
    assert src_area > 1.5 * tgt_area


def _nearest_color(pixels: torch.Tensor, style) -> torch.Tensor:
    colors = pixels.float().movedim(-3, -1)
    return (colors[..., None, :] - _palette(style)).pow(2).sum(-1).argmin(-1)


def test_veorl_batch_layout():
    td = veorl_batch(3, 8, 20, 6, image_size=16, seed=0)
    assert td.batch_size == torch.Size([])
    assert set(td.keys()) == {keys.TARGET, keys.TARGET_WINDOW, keys.SOURCE}
    assert td[keys.TARGET].batch_size == torch.Size([3, 8])
    assert set(td[keys.TARGET].keys()) == {keys.PIXELS, keys.ACTION, keys.REWARD, keys.IS_INIT}
    assert td[keys.TARGET_WINDOW].batch_size == torch.Size([3, 20])
    assert set(td[keys.TARGET_WINDOW].keys()) == {keys.PIXELS}
    assert td[keys.SOURCE].batch_size == torch.Size([3, 6])
    assert set(td[keys.SOURCE].keys()) == {keys.PIXELS, keys.IS_INIT}
    assert td[keys.TARGET_WINDOW, keys.PIXELS].shape == (3, 20, 3, 16, 16)
    # the target sequences are the first steps of the long target episodes the windows come from
    assert torch.equal(td[keys.TARGET, keys.PIXELS], td[keys.TARGET_WINDOW, keys.PIXELS][:, :8])
    # a target sequence longer than the window: the window is its prefix
    long = veorl_batch(2, 12, 5, 4, image_size=16, seed=0)
    assert torch.equal(long[keys.TARGET_WINDOW, keys.PIXELS], long[keys.TARGET, keys.PIXELS][:, :5])


def test_determinism_and_seeds():
    a = veorl_batch(2, 6, 10, 5, image_size=16, seed=3)
    b = veorl_batch(2, 6, 10, 5, image_size=16, seed=3)
    c = veorl_batch(2, 6, 10, 5, image_size=16, seed=4)
    assert (a == b).all()
    assert not torch.equal(a[keys.TARGET, keys.PIXELS], c[keys.TARGET, keys.PIXELS])
    assert not torch.equal(a[keys.TARGET, keys.ACTION], c[keys.TARGET, keys.ACTION])
    assert not torch.equal(a[keys.SOURCE, keys.PIXELS], c[keys.SOURCE, keys.PIXELS])
    # a generator is drawn from: two calls give two different batches, reproducible from the same seed
    gen = torch.Generator().manual_seed(5)
    first, second = target_batch(2, 4, image_size=16, seed=gen), target_batch(2, 4, image_size=16, seed=gen)
    assert not torch.equal(first[keys.PIXELS], second[keys.PIXELS])
    gen.manual_seed(5)
    assert (target_batch(2, 4, image_size=16, seed=gen) == first).all()
    # the global torch RNG is neither used nor advanced
    state = torch.random.get_rng_state()
    target_batch(2, 4, image_size=16, seed=0)
    assert torch.equal(state, torch.random.get_rng_state())


def test_frames_change_over_time():
    pixels = target_batch(4, 20, image_size=32, seed=0)[keys.PIXELS]
    changed = (pixels[:, 1:] != pixels[:, :-1]).flatten(2).any(-1)  # [B, T-1]
    assert changed.float().mean() > 0.7
    assert changed.any(1).all()
    source = source_batch(4, 20, image_size=32, seed=0)[keys.PIXELS]
    assert (source[:, 1:] != source[:, :-1]).flatten(2).any(-1).float().mean() > 0.7


def test_rendered_object_centroid_matches_position():
    size = 32
    positions = torch.tensor([[[10.0, 12.0], [10.3, 12.7], [20.45, 8.9], [4.0, 27.5]]])
    goal = torch.tensor([[30.0, 1.5]])  # away from the object
    frames = render_frames(positions, goal, image_size=size, style=TARGET_STYLE)
    # anti-aliased coverage: alpha = (R - R_bg) / (R_obj - R_bg) away from the goal marker
    red = frames[0, :, 0].float()
    alpha = (red - TARGET_STYLE.background[0]) / (TARGET_STYLE.object_color[0] - TARGET_STYLE.background[0])
    alpha[:, :4, 28:] = 0.0
    grid = torch.arange(size, dtype=torch.float32) + 0.5
    mass = alpha.sum((-1, -2))
    x = (alpha * grid).sum((-1, -2)) / mass
    y = (alpha * grid[:, None]).sum((-1, -2)) / mass
    torch.testing.assert_close(torch.stack([x, y], -1), positions[0], atol=0.05, rtol=0)
    side = TARGET_STYLE.object_size * size
    torch.testing.assert_close(mass, torch.full_like(mass, side * side), atol=0.3, rtol=0)


def test_rollout_follows_actions_and_clips():
    size, style = 32, TARGET_STYLE
    step = style.speed * size
    half = style.half_extent(size)
    actions = torch.zeros(1, 16, 2)
    actions[0, 1:, 0] = 1.0  # keep moving right
    actions[0, 1:4, 1] = -0.5
    positions = rollout(actions, torch.tensor([[8.0, 16.0]]), image_size=size, style=style)
    assert positions[0, 0].tolist() == [8.0, 16.0]
    torch.testing.assert_close(positions[0, 1:4, 0], 8.0 + step * torch.arange(1.0, 4.0))
    torch.testing.assert_close(positions[0, 3, 1], torch.tensor(16.0 - 3 * 0.5 * step))
    assert positions[0, -1, 0] == size - half  # clipped at the right edge


def test_object_moves_with_the_action():
    size = 64
    td = target_batch(8, 60, image_size=size, seed=0)
    centroid = _object_centroid(td[keys.PIXELS])  # [B, T, 2]
    moved = centroid[:, 1:] - centroid[:, :-1]
    action = td[keys.ACTION][:, 1:]
    # only steps with a clear action, the object away from the edges (not clipped) and from the goal marker
    half = TARGET_STYLE.half_extent(size)
    step = TARGET_STYLE.speed * size
    inside = ((centroid > half + step + 1) & (centroid < size - half - step - 1)).all(-1)
    free = inside[:, 1:] & inside[:, :-1]
    for dim in range(2):
        clear = free & (action[..., dim].abs() > 0.5)
        assert clear.sum() > 50
        agree = torch.sign(moved[..., dim][clear]) == torch.sign(action[..., dim][clear])
        assert agree.float().mean() > 0.95
    torch.testing.assert_close(moved[free], step * action[free], atol=1.0, rtol=0)


def test_actions_in_range_and_persistent():
    gen = torch.Generator().manual_seed(0)
    smooth = smooth_actions(16, 100, generator=gen)
    rand = random_actions(16, 100, generator=gen)
    for actions in (smooth, rand, target_batch(4, 30, image_size=16, seed=0, policy="random")[keys.ACTION]):
        assert actions.dtype == torch.float32
        assert (actions.abs() <= 1).all()
        assert (actions[:, 0] == 0).all()
    # smooth: segments of one compass direction, so consecutive actions mostly point the same way
    direction = torch.atan2(smooth[:, 1:, 1], smooth[:, 1:, 0])
    same = torch.cos(direction[:, 1:] - direction[:, :-1]) > 0.9
    assert same.float().mean() > 0.7
    assert (
        torch.cos(torch.atan2(rand[:, 2:, 1], rand[:, 2:, 0]) - torch.atan2(rand[:, 1:-1, 1], rand[:, 1:-1, 0]))
        .gt(0.9)
        .float()
        .mean()
        < 0.3
    )


def test_action_tensor_policy():
    actions = torch.zeros(2, 5, 2)
    actions[:, :, 0] = 3.0  # out of range: clipped; row 0 replaced by 0
    td = target_batch(2, 5, image_size=16, seed=0, policy=actions)
    expected = torch.ones(2, 5, 2) * torch.tensor([1.0, 0.0])
    expected[:, 0] = 0
    assert torch.equal(td[keys.ACTION], expected)
    assert actions[0, 0, 0] == 3.0  # the caller's tensor is not modified


@pytest.mark.parametrize(
    "call",
    [
        lambda: target_batch(2, 0, image_size=16),
        lambda: target_batch(0, 4, image_size=16),
        lambda: target_batch(2, 4, image_size=7),
        lambda: source_batch(2, 0, image_size=16),
        lambda: source_batch(2, 4, image_size=4),
        lambda: veorl_batch(2, 4, 1, 4, image_size=16),
        lambda: veorl_batch(2, 4, 8, 1, image_size=16),
        lambda: target_batch(2, 4, image_size=16, policy="greedy"),
        lambda: target_batch(2, 4, image_size=16, policy=torch.zeros(2, 3, 2)),
    ],
)
def test_bad_arguments_raise(call):
    with pytest.raises(ValueError):
        call()


def test_generation_is_fast():
    target_batch(2, 4, image_size=64, seed=0)  # warm-up
    start = time.perf_counter()
    td = target_batch(16, 200, image_size=64, seed=0)
    elapsed = time.perf_counter() - start
    assert td[keys.PIXELS].shape == (16, 200, 3, 64, 64)
    assert elapsed < 3.0, f"target_batch(16, 200) took {elapsed:.2f} s"


def _finite_numbers(value) -> list[float]:
    if isinstance(value, dict):
        return [x for v in value.values() for x in _finite_numbers(v)]
    if isinstance(value, list):
        return [x for v in value for x in _finite_numbers(v)]
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return [float(value)]
    return []


def test_world_model_demo_quick(tmp_path):
    spec = importlib.util.spec_from_file_location("world_model_demo", DEMO)
    demo = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(demo)
    threads = torch.get_num_threads()
    # one thread: two threads slow down badly when other processes share the cores
    summary = demo.main(["--quick", "--out", str(tmp_path), "--no-progress", "--threads", "1"])
    assert torch.get_num_threads() == threads  # restored

    for name in ("metrics.csv", "losses.png", "reconstructions.png", "codebook_usage.png", "summary.json"):
        path = tmp_path / name
        assert path.is_file() and path.stat().st_size > 0, name
    for name in ("losses.png", "reconstructions.png", "codebook_usage.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["losses"] == summary["losses"]
    assert {"config", "wall_time_s", "stage1_time_s", "stage2_time_s", "losses", "codebook_usage", "files"} <= set(
        on_disk
    )
    losses = on_disk["losses"]
    assert {"loss_vq_codebook", "loss_vq_commitment", "loss_plan_image", "loss_plan_bc", "loss_mmd"} <= set(
        losses["stage1"]
    )
    assert {"loss_trunk_image", "loss_trunk_reward", "loss_trunk_kl", "loss_plan_target_image"} <= set(losses["stage2"])
    for stage in losses.values():
        for values in stage.values():
            assert set(values) == {"first", "last", "first_mean", "last_mean"}
    numbers = _finite_numbers(on_disk)
    assert numbers and all(math.isfinite(x) for x in numbers)
    usage = on_disk["codebook_usage"]
    for domain in ("target", "source"):
        assert len(usage[domain]["counts"]) == usage["num_codes"]
        assert sum(usage[domain]["counts"]) == usage["transitions_per_domain"]
        assert 1 <= usage[domain]["codes_in_use"] <= usage["num_codes"]
    rows = (tmp_path / "metrics.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 5 + 5  # header + the --quick updates of both stages
    assert rows[0].startswith("stage,update,")
