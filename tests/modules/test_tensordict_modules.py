"""TensorDictModule views of the world model compose into a TorchRL pipeline."""

from __future__ import annotations

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential

from veorl_torchrl.modules import make_world_model, make_world_model_modules


def test_pipeline_writes_every_stream_with_consistent_shapes():
    wm = make_world_model(action_dim=2, image_size=32, cnn_depth=4, deter_dim=8, hidden_dim=8, stoch_dim=3, units=8)
    mods = make_world_model_modules(wm)
    pipeline = TensorDictSequential(*(mods[k] for k in ("encoder", "ban", "trunk", "plan", "decoder", "reward")))
    b, t = 2, 5
    is_init = torch.zeros(b, t, dtype=torch.bool)
    is_init[:, 0] = True
    td = TensorDict(
        pixels=torch.randint(0, 256, (b, t, 3, 32, 32), dtype=torch.uint8),
        action=torch.randn(b, t, 2),
        is_init=is_init,
        batch_size=[b, t],
    )
    out = pipeline(td)
    assert out["trunk", "deter"].shape == (b, t, 8)
    assert out["plan", "stoch"].shape == (b, t, 3)
    assert out["reco_pixels"].shape == (b, t, 3, 32, 32)
    assert out["trunk", "reward"].shape == (b, t)
    # row t holds the behaviour of o_{t-1} -> o_t; row 0 has none
    assert (out["latent_behavior"][:, 0] == 0).all()
    assert (out["latent_behavior_index"][:, 0] == -1).all()
    expected = wm.ban(out["embed"])["index"]
    assert torch.equal(out["latent_behavior_index"][:, 1:], expected)
    # the modules share the world model's parameters
    assert mods["encoder"].module is wm.encoder
    assert mods["trunk"].rssm is wm.trunk and mods["plan"].rssm is wm.plan
