"""Tests of the atomic, weights-only training checkpoints (veorl_torchrl.trainers.checkpoint)."""

from __future__ import annotations

import json
import pickle
import random

import numpy as np
import pytest
import torch

from veorl_torchrl.trainers import checkpoint as ckpt
from veorl_torchrl.trainers.checkpoint import (
    FORMAT,
    CheckpointCorrupt,
    CheckpointMismatch,
    load_checkpoint,
    previous_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)

CONFIG = {"seed": 0, "model": {"cnn_depth": 32, "units": 400}, "logger": {"backend": "csv"}, "stop_after": None}


class _NotAllowed:
    """An arbitrary class: a weights-only load must refuse to unpickle it."""

    def __init__(self, value):
        self.value = value


def _state():
    module = torch.nn.Linear(3, 2)
    optimizer = torch.optim.Adam(module.parameters(), lr=1e-3)
    module(torch.randn(5, 3)).sum().backward()
    optimizer.step()
    return {
        "position": {"phase_index": 1, "phase_update": 7, "update": 12},
        "modules": {"net": module.state_dict()},
        "optimizers": {"net": optimizer.state_dict()},
        "history": json.dumps([{"update": 10, "loss": 0.5}]),
        "names": ["a", "b"],
        "train_time_s": 1.25,
        "none": None,
        "big": torch.arange(1000, dtype=torch.float64),
    }


def _assert_same(a, b):
    assert type(a) is type(b) or (isinstance(a, tuple | list) and isinstance(b, tuple | list))
    if isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape
        assert torch.equal(a, b)
    elif isinstance(a, dict):
        assert list(a) == list(b)
        for key in a:
            _assert_same(a[key], b[key])
    elif isinstance(a, list | tuple):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _assert_same(x, y)
    else:
        assert a == b


def _leftovers(folder, keep=("checkpoint.pt",)):
    return sorted(p.name for p in folder.iterdir() if p.name not in keep)


def test_save_then_load_round_trips_every_value(tmp_path):
    state = _state()
    path = tmp_path / "checkpoint.pt"
    assert save_checkpoint(path, state, CONFIG) == path
    loaded = load_checkpoint(path, CONFIG)
    assert loaded["format"] == FORMAT
    assert loaded["config"] == CONFIG  # parsed back from JSON
    for key, value in state.items():
        _assert_same(value, loaded[key])
    assert set(loaded) == set(state) | {"format", "config"}


def test_saved_file_loads_weights_only_and_keeps_config_as_json(tmp_path):
    path = save_checkpoint(tmp_path / "checkpoint.pt", _state(), CONFIG)
    raw = torch.load(path, weights_only=True)
    assert raw["format"] == FORMAT
    assert json.loads(raw["config"]) == CONFIG


def test_load_is_weights_only(tmp_path):
    """A checkpoint that holds an arbitrary object is refused on load (``weights_only=True``)."""
    path = save_checkpoint(tmp_path / "checkpoint.pt", {"obj": _NotAllowed(3)}, CONFIG)
    with pytest.raises(CheckpointCorrupt, match="objects other than tensors") as info:
        load_checkpoint(path)
    assert isinstance(info.value.__cause__, pickle.UnpicklingError)


def test_save_creates_the_folder_and_leaves_no_temp_file(tmp_path):
    path = tmp_path / "run" / "nested" / "checkpoint.pt"
    save_checkpoint(path, _state(), CONFIG)
    save_checkpoint(path, {"position": {"update": 2}}, CONFIG)  # overwrite
    assert _leftovers(path.parent) == []
    assert load_checkpoint(path)["position"] == {"update": 2}


def test_failed_save_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"position": {"update": 1}, "w": torch.ones(3)}, CONFIG)
    before = path.read_bytes()

    def broken_save(obj, f, *args, **kwargs):
        f.write(b"half a checkpoint")
        raise RuntimeError("disk full")

    monkeypatch.setattr(ckpt.torch, "save", broken_save)
    with pytest.raises(RuntimeError, match="disk full"):
        save_checkpoint(path, {"position": {"update": 2}, "w": torch.zeros(3)}, CONFIG)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert _leftovers(tmp_path) == []
    loaded = load_checkpoint(path, CONFIG)
    assert loaded["position"] == {"update": 1}
    assert torch.equal(loaded["w"], torch.ones(3))


def test_failed_first_save_leaves_nothing(tmp_path, monkeypatch):
    def broken_save(obj, f, *args, **kwargs):
        f.write(b"x" * 100)
        raise KeyboardInterrupt

    monkeypatch.setattr(ckpt.torch, "save", broken_save)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(tmp_path / "checkpoint.pt", {"a": 1}, CONFIG)
    assert list(tmp_path.iterdir()) == []


def test_config_mismatch_names_each_field_with_both_values(tmp_path):
    path = save_checkpoint(tmp_path / "checkpoint.pt", _state(), CONFIG)
    current = {
        "seed": 1,
        "model": {"cnn_depth": 16, "units": 400},
        "logger": {"backend": "wandb"},  # resumable: not a mismatch
        "stop_after": 10,  # resumable
        "extra": "new",
    }
    with pytest.raises(CheckpointMismatch) as info:
        load_checkpoint(path, current)
    message = str(info.value)
    assert str(path) in message
    assert "seed: checkpoint 0, now 1" in message
    assert "model.cnn_depth: checkpoint 32, now 16" in message
    assert "extra: checkpoint '<absent>', now 'new'" in message
    assert "units" not in message
    assert "logger" not in message.split("fields differ:")[1].split("Resume")[0]
    assert "stop_after" not in message
    assert isinstance(info.value, ValueError)


def test_resumable_fields_may_differ(tmp_path):
    path = save_checkpoint(tmp_path / "checkpoint.pt", _state(), CONFIG)
    current = {**CONFIG, "logger": {"backend": "none", "interval": 1}, "stop_after": 3}
    assert load_checkpoint(path, current)["position"]["update"] == 12


def test_no_config_skips_the_check(tmp_path):
    path = save_checkpoint(tmp_path / "checkpoint.pt", _state(), CONFIG)
    assert load_checkpoint(path)["config"] == CONFIG


def test_other_format_is_refused(tmp_path):
    path = tmp_path / "checkpoint.pt"
    torch.save({"format": FORMAT + 1, "config": json.dumps(CONFIG)}, path)
    with pytest.raises(CheckpointMismatch, match=rf"has format {FORMAT + 1}; this version reads {FORMAT}"):
        load_checkpoint(path, CONFIG)
    torch.save({"config": json.dumps(CONFIG)}, path)
    with pytest.raises(CheckpointMismatch, match="has format None"):
        load_checkpoint(path)


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.pt", CONFIG)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path)  # a folder is not a checkpoint


def _draws():
    return (
        torch.rand(5).tolist(),
        torch.randn(3).tolist(),
        np.random.rand(5).tolist(),
        np.random.randn(3).tolist(),  # also exercises numpy's cached Gaussian
        [random.random() for _ in range(5)],
        random.gauss(0.0, 1.0),  # and Python's
    )


def test_rng_state_round_trip():
    np.random.randn()  # leave a cached numpy Gaussian in the state
    random.gauss(0.0, 1.0)
    state = rng_state()
    first = _draws()
    _draws()  # move every generator on
    set_rng_state(state)
    assert _draws() == first


def test_rng_state_survives_a_checkpoint(tmp_path):
    torch.manual_seed(3)
    np.random.seed(3)
    random.seed(3)
    path = save_checkpoint(tmp_path / "checkpoint.pt", {"rng": rng_state()}, CONFIG)
    first = _draws()
    torch.manual_seed(99)
    np.random.seed(99)
    random.seed(99)
    set_rng_state(load_checkpoint(path, CONFIG)["rng"])
    assert _draws() == first


def test_rng_state_holds_only_weights_only_types():
    state = rng_state()
    assert isinstance(state["torch"], torch.Tensor)
    assert isinstance(state["numpy"]["keys"], torch.Tensor) and state["numpy"]["keys"].dtype == torch.int64
    assert state["numpy"]["keys"].min() >= 0  # uint32 values kept exactly
    assert isinstance(state["python"]["internal"], list)


# ---------------------------------------------------------------- the previous checkpoint and damaged files
def test_keep_previous_keeps_the_replaced_checkpoint(tmp_path):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"position": {"update": 1}}, CONFIG, keep_previous=True)
    assert not previous_checkpoint(path).exists()  # nothing was replaced yet
    save_checkpoint(path, {"position": {"update": 2}}, CONFIG, keep_previous=True)
    save_checkpoint(path, {"position": {"update": 3}}, CONFIG, keep_previous=True)
    assert previous_checkpoint(path).name == "checkpoint.prev.pt"
    assert load_checkpoint(path)["position"] == {"update": 3}
    assert load_checkpoint(previous_checkpoint(path))["position"] == {"update": 2}
    assert _leftovers(tmp_path, keep=("checkpoint.pt", "checkpoint.prev.pt")) == []


def test_a_failed_save_with_keep_previous_touches_neither_file(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"position": {"update": 1}}, CONFIG, keep_previous=True)
    save_checkpoint(path, {"position": {"update": 2}}, CONFIG, keep_previous=True)
    before = path.read_bytes(), previous_checkpoint(path).read_bytes()

    def broken_save(obj, f, *args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(ckpt.torch, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, {"position": {"update": 3}}, CONFIG, keep_previous=True)
    assert (path.read_bytes(), previous_checkpoint(path).read_bytes()) == before


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty"])
def test_a_damaged_checkpoint_is_refused_naming_the_file_and_the_choices(tmp_path, damage):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, _state(), CONFIG)
    data = path.read_bytes()
    path.write_bytes({"truncate": data[: len(data) // 2], "garbage": b"not a checkpoint" * 10, "empty": b""}[damage])
    with pytest.raises(CheckpointCorrupt) as info:
        load_checkpoint(path, CONFIG)
    message = str(info.value)
    assert str(path) in message and "truncated or corrupt" in message
    assert f"start over: delete {path}" in message
    assert "previous checkpoint" not in message  # none was kept
    assert "\n" not in message


def test_a_damaged_checkpoint_names_the_kept_previous_one(tmp_path):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"position": {"update": 1}}, CONFIG, keep_previous=True)
    save_checkpoint(path, {"position": {"update": 2}}, CONFIG, keep_previous=True)
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(CheckpointCorrupt, match="resume from the previous checkpoint: mv .*checkpoint.prev.pt"):
        load_checkpoint(path, CONFIG)
    assert load_checkpoint(previous_checkpoint(path), CONFIG)["position"] == {"update": 1}  # the fallback works
