"""Tests of the BAN label cache (trainers/label_cache.py) and its use by the plan-net loss and the trainer."""

from __future__ import annotations

import json

import pytest
import torch
from tensordict import TensorDict

from veorl_torchrl.analysis.latent_labels import label_dataset
from veorl_torchrl.data import keys
from veorl_torchrl.data.replay import make_sequence_buffer
from veorl_torchrl.objectives.plan_net import PlanNetLoss, label_window
from veorl_torchrl.testing import target_batch, tiny_world_model
from veorl_torchrl.trainers.label_cache import NO_LABEL, BanLabelCache, frame_labels


def _flat_data(episodes: int = 3, length: int = 12, seed: int = 0) -> TensorDict:
    """A flat [N] dataset of synthetic episodes (pixels, is_init, episode), as a cache holds it."""
    td = target_batch(episodes, length, image_size=32, seed=seed)
    flat = td.reshape(-1)
    flat.set("episode", torch.arange(episodes).repeat_interleave(length))
    return flat


def test_frame_labels_are_the_ban_codes_of_each_transition_and_minus_one_at_starts():
    torch.manual_seed(0)
    wm = tiny_world_model(2)
    data = _flat_data()
    labels = frame_labels(wm, data, progress=False)
    assert labels.shape == (36,) and labels.dtype == torch.int64
    starts = data[keys.IS_INIT].nonzero().flatten()
    assert starts.tolist() == [0, 12, 24] and (labels[starts] == NO_LABEL).all()
    for episode in range(3):  # each episode labelled on its own, as one window
        rows = slice(12 * episode, 12 * (episode + 1))
        expected = label_window(wm, data[keys.PIXELS][rows][None])[0]
        assert torch.equal(labels[rows][1:], expected)
    assert torch.equal(labels[labels != NO_LABEL], label_dataset(wm, data, progress=False).index)


def test_attach_reads_the_sampled_rows_and_the_state_dict_round_trips():
    torch.manual_seed(0)
    wm = tiny_world_model(2)
    data = _flat_data()
    cache = BanLabelCache(wm, {"target": data}, {"target_window": "target"})
    buffer = make_sequence_buffer(data, num_slices=4, slice_len=6, generator=torch.Generator().manual_seed(0))
    assert "ban_label" not in cache.attach("target_window", buffer.sample()).keys()  # nothing before compute()
    line = cache.compute(progress=False)
    assert "target 33" in line  # 36 frames, 3 episode starts
    sample = cache.attach("target_window", buffer.sample())
    index = sample["index"][..., 0]
    assert torch.equal(sample[keys.BAN_LABEL], cache.labels["target"][index])
    assert "ban_label" not in cache.attach("source", buffer.sample()).keys()  # a member it does not cover
    with pytest.raises(KeyError, match="no 'index' entry"):
        cache.attach("target_window", buffer.sample().exclude("index"))

    state = cache.state_dict()
    assert state["target"].dtype == torch.int16
    other = BanLabelCache(wm, {"target": data}, {"target_window": "target"})
    other.load_state_dict(state)
    assert other.ready and torch.equal(other.labels["target"], cache.labels["target"])
    with pytest.raises(ValueError, match="cover 36 frames, the target data has 24"):
        BanLabelCache(wm, {"target": data[:24]}, {"target_window": "target"}).load_state_dict(state)
    with pytest.raises(ValueError, match="not among"):
        BanLabelCache(wm, {"target": data}, {"source": "source"})


@pytest.mark.parametrize("form", ["paper", "reference"])
def test_plan_loss_on_cached_labels_equals_the_labelling_pass(form):
    """With the BAN unchanged, the cached labels give the very loss the per-update labelling gives."""
    torch.manual_seed(0)
    wm = tiny_world_model(2)
    data = _flat_data(episodes=2, length=20, seed=1)
    cache = BanLabelCache(wm, {"target": data, "source": data}, {"target_window": "target", "source": "source"})
    cache.compute(progress=False)
    window = make_sequence_buffer(data, num_slices=3, slice_len=15, generator=torch.Generator().manual_seed(1))
    batch = TensorDict(
        {
            keys.TARGET_WINDOW: cache.attach("target_window", window.sample()).exclude("index", "collector"),
            keys.SOURCE: cache.attach("source", window.sample()).exclude("index", "collector"),
        },
        batch_size=[],
    )
    loss = PlanNetLoss(wm, form=form, target_max_length=6)
    torch.manual_seed(2)
    cached = loss(batch)
    torch.manual_seed(2)
    labelled = loss(batch.exclude((keys.TARGET_WINDOW, keys.BAN_LABEL), (keys.SOURCE, keys.BAN_LABEL)))
    assert cached.keys() == labelled.keys()
    for key in cached.keys():
        torch.testing.assert_close(cached[key], labelled[key], msg=key)

    # the labels are what the loss uses: other codes, another loss
    shifted = batch.clone()
    shifted[keys.TARGET_WINDOW, keys.BAN_LABEL] = (shifted[keys.TARGET_WINDOW, keys.BAN_LABEL] + 1) % wm.ban.num_codes
    torch.manual_seed(2)
    moved = loss(shifted)
    assert (moved["loss_plan_target_bc"] - cached["loss_plan_target_bc"]).abs() > 1e-3  # F_BC's targets moved
    assert moved["loss_plan_target_image"] != cached["loss_plan_target_image"]  # and the plan net's input
    shifted[keys.TARGET_WINDOW, keys.BAN_LABEL][0, 3] = NO_LABEL
    with pytest.raises(ValueError, match="1 missing labels"):
        loss(shifted)


CACHED = "algorithm.world_model.cached_labels=true"


def test_training_with_cached_labels_labels_once_and_resumes_exactly(train_debug, tmp_path):
    straight = tmp_path / "straight"
    assert train_debug(straight, CACHED) == 0
    metrics = json.loads((straight / "metrics.json").read_text())
    assert metrics["status"] == "finished"
    assert sum("cache_labels" in line for line in metrics["handovers"]) == 1
    state = torch.load(straight / "checkpoint.pt", weights_only=True)
    labels = state["modules"]["ban_labels"]
    assert set(labels) == {"target", "source"}
    assert all(int((v != NO_LABEL).sum()) > 0 for v in labels.values())

    resumed = tmp_path / "resumed"
    assert train_debug(resumed, CACHED, "stop_after=6") == 0  # mid world-model stage, after the labelling
    assert train_debug(resumed, CACHED) == 0
    again = torch.load(resumed / "checkpoint.pt", weights_only=True)
    assert all(torch.equal(again["modules"]["ban_labels"][k], labels[k]) for k in labels)
    for name in ("world_model", "actor", "critic"):
        for key, value in state["modules"][name].items():
            torch.testing.assert_close(again["modules"][name][key], value, atol=1e-6, rtol=0, msg=f"{name}.{key}")
