"""Every VeoRL loss declares in ``out_keys`` exactly the entries its forward returns (TorchRL's LossModule
convention), for the options that change them, and keeps them through ``set_keys``."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from veorl_torchrl.modules.actor_critic import LatentActor, LatentCritic
from veorl_torchrl.modules.imagination import TwoStreamImagination
from veorl_torchrl.objectives import BehaviorAbstractionLoss, PlanNetLoss, TrunkLoss, TwoStreamWorldModelLoss
from veorl_torchrl.objectives.actor_critic import ImaginationActorLoss, ImaginationValueLoss, make_target_updater
from veorl_torchrl.testing.tiny_models import tiny_world_model

ACTION_DIM = 3


def pixels(gen, *shape):
    return torch.randint(0, 256, (*shape, 3, 32, 32), dtype=torch.uint8, generator=gen)


def world_batch(discount: bool = False) -> TensorDict:
    gen = torch.Generator().manual_seed(0)
    is_init = torch.zeros(2, 6, dtype=torch.bool)
    is_init[:, 0] = True
    target = TensorDict(
        pixels=pixels(gen, 2, 6),
        action=torch.rand(2, 6, ACTION_DIM, generator=gen) * 2 - 1,
        reward=torch.randn(2, 6, generator=gen),
        is_init=is_init,
        batch_size=[2, 6],
    )
    if discount:
        target["discount"] = torch.ones(2, 6)
    return TensorDict(
        {
            "target": target,
            "target_window": TensorDict(pixels=pixels(gen, 2, 9), batch_size=[2, 9]),
            "source": TensorDict(pixels=pixels(gen, 2, 5), batch_size=[2, 5]),
        },
        batch_size=[],
    )


WORLD_MODEL_LOSSES = {
    "ban": lambda wm: BehaviorAbstractionLoss(wm),
    "ban_no_mmd_no_bc_prior_image": lambda wm: BehaviorAbstractionLoss(
        wm, mmd_weight=0.0, behavior_cloning=False, prior_image_weight=0.5
    ),
    "trunk": lambda wm: TrunkLoss(wm),
    "plan": lambda wm: PlanNetLoss(wm),
    "plan_no_source": lambda wm: PlanNetLoss(wm, use_source=False),
    "two_stream_shortcut_mmd": lambda wm: TwoStreamWorldModelLoss(wm, mmd_form="shortcut"),
    "two_stream_no_mmd": lambda wm: TwoStreamWorldModelLoss(wm, mmd_form="none"),
    "two_stream_no_source": lambda wm: TwoStreamWorldModelLoss(wm, use_source=False),
}


def _keys(out: TensorDict) -> set:
    return set(out.keys(include_nested=True, leaves_only=True))


@pytest.mark.parametrize("discount", [False, True], ids=["no_discount", "discount_head"])
@pytest.mark.parametrize("name", list(WORLD_MODEL_LOSSES))
def test_world_model_losses_return_their_declared_out_keys(name, discount):
    torch.manual_seed(0)
    wm = tiny_world_model(ACTION_DIM, discount_head=discount)
    loss = WORLD_MODEL_LOSSES[name](wm)
    batch = world_batch(discount)
    if name.startswith("ban_no_mmd"):  # no source in a batch without MMD (the trainer samples none)
        del batch["source"]
    out = loss(batch)
    assert _keys(out) == set(loss.out_keys)
    assert len(loss.out_keys) == len(set(loss.out_keys))


def test_out_keys_survive_set_keys():
    """``set_keys`` rebuilds the in_keys (KeyedLoss); the declared out_keys stay."""
    wm = tiny_world_model(ACTION_DIM, discount_head=True)
    for loss in (TrunkLoss(wm), TwoStreamWorldModelLoss(wm), BehaviorAbstractionLoss(wm), PlanNetLoss(wm)):
        before = list(loss.out_keys)
        field = next(iter(loss.tensor_keys.__dataclass_fields__))
        loss.set_keys(**{field: ("elsewhere", "key")})
        assert ("elsewhere", "key") in loss.in_keys
        assert before and loss.out_keys == before


class _ShiftedCritic(LatentCritic):
    """A critic whose forward is not LatentCritic's: the losses cannot take the codebook-table path."""

    def forward(self, features, latent=None, *, detach_input=True):
        return super().forward(features, latent, detach_input=detach_input) + 1.0


def _behavior_losses(setting: dict):
    setting = dict(setting)
    wm_kwargs = setting.pop("wm", {})
    discrete = setting.pop("discrete", False)
    plan_stream = setting.pop("plan_stream", "rerooted")
    critic_cls = setting.pop("critic_cls", LatentCritic)
    torch.manual_seed(0)
    wm = tiny_world_model(ACTION_DIM, **wm_kwargs)
    features, code = wm.trunk.feature_dim, wm.ban.code_dim
    use_latent = plan_stream != "none"
    dist = "onehot" if discrete else "truncated_normal"
    actor = LatentActor(features, code, ACTION_DIM, distribution=dist, units=16, layers=2, use_latent=use_latent)
    critic = critic_cls(features, code, units=16, layers=2, use_latent=use_latent)
    imagination = TwoStreamImagination(
        wm, actor, horizon=3, plan_stream=plan_stream, pessimism=setting.pop("pessimism", 0.0)
    )
    if plan_stream == "none":
        setting.setdefault("omega", 0.0)
    actor_loss = ImaginationActorLoss(imagination, critic, **setting)
    make_target_updater(actor_loss)
    return wm, actor_loss, ImaginationValueLoss(critic)


BEHAVIOR_SETTINGS = {
    "default_fused": {},
    "reinforce_discrete": {"rho": 1.0, "discrete": True},
    "mixed_rho_discount_head": {"rho": 0.5, "use_discount_head": True, "wm": {"discount_head": True}},
    "trunk_only": {"plan_stream": "none"},
    "intrinsic_norm_task": {"intrinsic_norm": "task"},
    "entropy_scale": {"entropy_scale": "return_scale"},
    "return_norm": {"return_norm": "percentile", "rho": 0.3},
    "reward_ensemble": {"pessimism": 0.5, "wm": {"reward_ensemble": 2}},
    "regression_head_not_fused": {"wm": {"behavior_head_mode": "regression"}},
    "critic_without_table_path": {"critic_cls": _ShiftedCritic, "rho": 0.5},
}


@pytest.mark.parametrize("name", list(BEHAVIOR_SETTINGS))
def test_behavior_losses_return_their_declared_out_keys(name):
    wm, actor_loss, value_loss = _behavior_losses(BEHAVIOR_SETTINGS[name])
    gen = torch.Generator().manual_seed(1)
    start = TensorDict(
        stoch=torch.randn(4, wm.trunk.stoch_size, generator=gen),
        deter=torch.randn(4, wm.trunk.deter_dim, generator=gen),
        batch_size=[4],
    )
    out = actor_loss(start)
    assert _keys(out) == set(actor_loss.out_keys)
    # the value loss reads what the actor loss declares: the latents as vectors or as codebook rows
    declared = set(actor_loss.out_keys)
    assert set(value_loss.in_keys) - {("imagination", "latent")} <= declared
    latent_given = ("imagination", "latent") in declared or "latent_codebook" in declared
    assert latent_given == value_loss.critic.use_latent
    assert _keys(value_loss(out)) == set(value_loss.out_keys) == {"loss_value", "value_mean"}


def test_behavior_out_keys_follow_the_latent_form():
    """A fused rollout hands the value loss codebook indices, an unfused one the latent vectors."""
    _, fused, _ = _behavior_losses({})
    _, unfused, _ = _behavior_losses({"wm": {"behavior_head_mode": "regression"}})
    _, trunk, _ = _behavior_losses({"plan_stream": "none"})
    assert {"latent_codebook", ("imagination", "latent_index")} <= set(fused.out_keys)
    assert ("imagination", "latent") not in fused.out_keys
    assert {("imagination", "latent"), ("imagination", "latent_index")} <= set(unfused.out_keys)
    assert "latent_codebook" not in unfused.out_keys
    assert not {k for k in trunk.out_keys if "latent" in str(k)}
    fused.set_keys(stoch="s")
    assert "latent_codebook" in fused.out_keys and fused.in_keys == ["s", "deter"]
