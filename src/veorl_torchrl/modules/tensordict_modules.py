"""TensorDictModule views of the world-model parts, for composing them into TorchRL pipelines.

The losses call the parts directly for speed; these wrappers give the same parts TensorDict interfaces with
configurable keys, so a user can chain them with ``TensorDictSequential`` or drop one into their own code.

Examples:
    >>> wm = make_world_model(action_dim=4)
    >>> mods = make_world_model_modules(wm)
    >>> pipeline = TensorDictSequential(mods["encoder"], mods["ban"], mods["trunk"], mods["plan"], mods["decoder"])
    >>> out = pipeline(TensorDict(pixels=..., action=..., is_init=..., batch_size=[B, T]))
    >>> out["trunk", "deter"].shape, out["latent_behavior"].shape, out["reco_pixels"].shape
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor, nn

from veorl_torchrl.data import keys
from veorl_torchrl.modules.behavior import BehaviorAbstractionNet
from veorl_torchrl.modules.rssm import RSSMObserver
from veorl_torchrl.modules.world_model import VeoRLWorldModel

__all__ = ["FeatureHead", "LatentBehaviorModule", "make_world_model_modules"]


class LatentBehaviorModule(TensorDictModuleBase):
    """Writes the BAN's latent behaviour of each frame sequence, aligned with the DreamerV2 action layout.

    Row ``t`` gets the behaviour of the transition ``o_{t-1} -> o_t`` (the latent analogue of the action that
    led to ``o_t``); row 0 gets the zero vector and index -1. Reads ``embed_key`` ``[B, T, E]``; writes
    ``out_key`` ``[B, T, D]`` (straight-through vectors) and ``index_key`` ``[B, T]``. Like any forward of the
    BAN, in training mode it updates the quantizer's usage statistics (and restarts dead codes when enabled);
    put the module in ``eval()`` mode to label data without side effects.
    """

    def __init__(
        self,
        ban: BehaviorAbstractionNet,
        *,
        embed_key: NestedKey = "embed",
        out_key: NestedKey = "latent_behavior",
        index_key: NestedKey = "latent_behavior_index",
    ) -> None:
        super().__init__()
        self.ban = ban
        self.in_keys, self.out_keys = [embed_key], [out_key, index_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = self.ban(tensordict.get(self.in_keys[0]))
        vectors, index = out["quantized"], out["index"]
        first = vectors.new_zeros(*vectors.shape[:-2], 1, vectors.shape[-1])
        tensordict.set(self.out_keys[0], torch.cat([first, vectors], -2))
        tensordict.set(self.out_keys[1], torch.cat([torch.full_like(index[..., :1], -1), index], -1))
        return tensordict


class FeatureHead(nn.Module):
    """Applies a head to the model features ``cat(stoch, deter)``: ``forward(stoch, deter)``."""

    def __init__(self, head: nn.Module) -> None:
        super().__init__()
        self.head = head

    def forward(self, stoch: Tensor, deter: Tensor) -> Tensor:
        return self.head(torch.cat([stoch, deter], -1))


def make_world_model_modules(
    world_model: VeoRLWorldModel,
    *,
    pixels_key: NestedKey = keys.PIXELS,
    action_key: NestedKey = keys.ACTION,
    is_init_key: NestedKey = keys.IS_INIT,
) -> dict[str, TensorDictModuleBase]:
    """TensorDictModules over one world model's parts (they share its parameters).

    Returns a dict with ``encoder`` (pixels -> ``embed``), ``ban`` (``embed`` -> ``latent_behavior``),
    ``trunk`` (``embed``, action -> ``("trunk", ...)``), ``plan`` (``embed``, ``latent_behavior`` ->
    ``("plan", ...)``), ``decoder`` (trunk state -> ``reco_pixels``), ``plan_decoder`` (plan state ->
    ``plan_reco_pixels``) and ``reward`` (trunk state -> ``("trunk", "reward")``).
    """
    wm = world_model
    trunk_state = [("trunk", "stoch"), ("trunk", "deter")]
    plan_state = [("plan", "stoch"), ("plan", "deter")]
    return {
        "encoder": TensorDictModule(wm.encoder, in_keys=[pixels_key], out_keys=["embed"]),
        "ban": LatentBehaviorModule(wm.ban),
        "trunk": RSSMObserver(wm.trunk, action_key=action_key, is_init_key=is_init_key, out_prefix="trunk"),
        "plan": RSSMObserver(wm.plan, action_key="latent_behavior", is_init_key=is_init_key, out_prefix="plan"),
        "decoder": TensorDictModule(FeatureHead(wm.decoder), in_keys=trunk_state, out_keys=["reco_pixels"]),
        "plan_decoder": TensorDictModule(
            FeatureHead(wm.plan_decoder), in_keys=plan_state, out_keys=["plan_reco_pixels"]
        ),
        "reward": TensorDictModule(FeatureHead(wm.reward_head), in_keys=trunk_state, out_keys=[("trunk", "reward")]),
    }
