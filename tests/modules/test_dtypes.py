"""Every VeoRL module and loss after ``.to(torch.float64)`` or ``.to(torch.bfloat16)``.

Each float64 run is compared with the float32 run of the same weights (built in float32, then cast) on the same
batch and the same random draws: :class:`_Float32Draws` draws the noise of a float64 or bf16 tensor in float32 and
casts it, since torch's float64 sampler consumes the generator differently. The bf16 runs are checked for
finiteness, dtypes and gradients only.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torch.utils._python_dispatch import TorchDispatchMode
from torchrl.data import Bounded

from veorl_torchrl.modules.acting_policy import VeoRLActingPolicy
from veorl_torchrl.modules.actor_critic import LatentActor, LatentCritic
from veorl_torchrl.modules.encoders import preprocess_pixels
from veorl_torchrl.modules.imagination import TwoStreamImagination
from veorl_torchrl.modules.tensordict_modules import make_world_model_modules
from veorl_torchrl.modules.truncated_normal import TruncatedNormal
from veorl_torchrl.objectives import BehaviorAbstractionLoss, PlanNetLoss, TrunkLoss, TwoStreamWorldModelLoss
from veorl_torchrl.objectives.actor_critic import (
    ImaginationActorLoss,
    ImaginationValueLoss,
    make_target_updater,
    start_states,
)
from veorl_torchrl.testing.synthetic import target_batch, veorl_batch
from veorl_torchrl.testing.tiny_models import tiny_world_model

SIZE = 32
DTYPES = [torch.float64, torch.bfloat16]
_ATEN = torch.ops.aten


class _Float32Draws(TorchDispatchMode):
    """Random draws for float64 / bf16 tensors made in float32 and cast, so all dtypes see the same noise."""

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        low_or_high = args and isinstance(args[0], torch.Tensor) and args[0].dtype in (torch.float64, torch.bfloat16)
        if func is _ATEN.randn_like.default and low_or_high:
            return func(torch.empty_like(args[0], dtype=torch.float32), **kwargs).to(args[0].dtype)
        if func in (_ATEN.uniform_.default, _ATEN.normal_.default) and low_or_high:
            draw = torch.empty_like(args[0], dtype=torch.float32)
            func(draw, *args[1:], **kwargs)
            return args[0].copy_(draw)
        return func(*args, **kwargs)


def _world_model_stage(name: str):
    wm = tiny_world_model(2)  # veorl_batch's actions are 2-d
    if name == "stage1":
        losses = [BehaviorAbstractionLoss(wm)]
    elif name == "stage2":
        losses = [TwoStreamWorldModelLoss(wm)]
    else:  # the two halves of stage 2 on their own
        losses = [TrunkLoss(wm), PlanNetLoss(wm)]
    return [wm], losses, lambda: veorl_batch(2, 6, 9, 5, image_size=SIZE, seed=0, policy="random")


def _behavior_stage(distribution: str):
    wm = tiny_world_model(2)
    features, code = wm.trunk.feature_dim, wm.ban.code_dim
    actor = LatentActor(features, code, 2, distribution=distribution, units=16, layers=2)
    critic = LatentCritic(features, code, units=16, layers=2)
    loss = ImaginationActorLoss(TwoStreamImagination(wm, actor, horizon=4), critic, rho=0.5)
    make_target_updater(loss)  # the slow critic: the loss's target params
    # a plain batch read by the cast world model (start_states runs its encoder and trunk)
    return [wm, actor, critic, loss], [loss, ImaginationValueLoss(critic)], None


STAGES = {
    "stage1": lambda: _world_model_stage("stage1"),
    "stage2": lambda: _world_model_stage("stage2"),
    "trunk+plan": lambda: _world_model_stage("trunk+plan"),
    "stage3": lambda: _behavior_stage("truncated_normal"),
    "stage3-onehot": lambda: _behavior_stage("onehot"),
}


def _run(stage: str, dtype: torch.dtype):
    """Build ``stage`` in float32 (seed 0), cast it to ``dtype``, run its losses forward and backward."""
    torch.manual_seed(0)
    modules, losses, make_batch = STAGES[stage]()
    for module in modules + losses:
        module.to(dtype)
    torch.manual_seed(1)
    with _Float32Draws():
        if make_batch is None:  # stage 3: start states from the trunk posterior of a target batch
            td = start_states(modules[0], target_batch(2, 3, image_size=SIZE, seed=0))
            actor_out = losses[0](td)
            outs = [actor_out, losses[1](actor_out)]
        else:
            td = make_batch()
            outs = [loss(td) for loss in losses]
    values = {k: v for out in outs for k, v in out.items() if isinstance(k, str) and k.startswith("loss_")}
    sum(values.values()).backward()
    params = {f"{i}.{n}": p for i, m in enumerate(modules[:1] + modules[1:3]) for n, p in m.named_parameters()}
    return values, params


@pytest.mark.parametrize("dtype", DTYPES, ids=str)
@pytest.mark.parametrize("stage", sorted(STAGES))
def test_losses_run_forward_and_backward_in_the_modules_dtype(stage, dtype):
    values, params = _run(stage, dtype)
    ref_values, ref_params = _run(stage, torch.float32)
    assert values.keys() == ref_values.keys()
    for key, value in values.items():
        assert value.shape == () and bool(torch.isfinite(value)), key
        # never a bf16 loss: the likelihood / KL / MMD terms are float32, and stage 3's targets are float32 or wider
        assert value.dtype in (torch.float32, torch.float64), (key, value.dtype)
        if stage.startswith("stage3"):
            assert value.dtype == torch.promote_types(dtype, torch.float32), (key, value.dtype)
    for name, param in params.items():
        assert param.dtype == dtype, name
        # gradients reach the same parameters as in float32, in the parameters' dtype
        assert (param.grad is None) == (ref_params[name].grad is None), name
        if param.grad is not None:
            assert param.grad.dtype == dtype and bool(torch.isfinite(param.grad).all()), name
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in params.values())
    if dtype == torch.float64:  # the same weights in float32 and float64 give the same losses and gradients
        for key, value in values.items():
            torch.testing.assert_close(value.double(), ref_values[key].double(), rtol=1e-3, atol=1e-6, msg=key)
        for name, param in params.items():
            if param.grad is not None:
                ref = ref_params[name].grad.double()
                tol = 1e-3 * float(ref.abs().max()) + 1e-8
                torch.testing.assert_close(param.grad, ref, rtol=1e-3, atol=tol, msg=name)


@pytest.mark.parametrize("dtype", [torch.float32, *DTYPES], ids=str)
def test_preprocess_pixels_casts_to_the_requested_dtype(dtype):
    images = torch.randint(0, 256, (2, 3, 4, 4), dtype=torch.uint8)
    out = preprocess_pixels(images, dtype)
    assert out.dtype == dtype
    atol = 4e-3 if dtype == torch.bfloat16 else 1e-7
    torch.testing.assert_close(out.double(), images.double() / 255 - 0.5, rtol=0, atol=atol)
    assert torch.equal(preprocess_pixels(images), images.float().div(255.0).sub(0.5))  # the float32 default
    assert preprocess_pixels(out).dtype == dtype  # float images keep their dtype without one
    assert preprocess_pixels(out, torch.float32).dtype == torch.float32


@pytest.mark.parametrize("dtype", DTYPES, ids=str)
def test_acting_policy_on_one_observation(dtype):
    def act(dtype):
        torch.manual_seed(0)
        wm = tiny_world_model(2)
        actor = LatentActor(wm.trunk.feature_dim, wm.ban.code_dim, 2, units=16, layers=2)
        wm.to(dtype), actor.to(dtype)
        policy = VeoRLActingPolicy(wm, actor, action_spec=Bounded(-1.0, 1.0, (2,)), sample_posterior=False)
        pixels = torch.randint(0, 256, (3, SIZE, SIZE), dtype=torch.uint8, generator=torch.Generator().manual_seed(1))
        td = TensorDict(pixels=pixels, is_init=torch.ones(1, dtype=torch.bool)).update(policy.initial_state())
        with torch.no_grad():
            return policy(td)

    out, ref = act(dtype), act(torch.float32)
    assert out["action"].dtype == torch.float32  # the spec's dtype
    assert out["next", "veorl_state", "deter"].dtype == dtype
    assert bool(torch.isfinite(out["action"]).all())
    tol = {"rtol": 1e-3, "atol": 1e-5} if dtype == torch.float64 else {"rtol": 0.05, "atol": 0.05}
    torch.testing.assert_close(out["action"], ref["action"], **tol)


def test_tensordict_pipeline_in_float64_matches_float32():
    def run(dtype):
        torch.manual_seed(0)
        mods = make_world_model_modules(tiny_world_model(2).to(dtype))
        pipe = TensorDictSequential(mods["encoder"], mods["ban"], mods["trunk"], mods["plan"], mods["decoder"])
        batch = target_batch(2, 4, image_size=SIZE, seed=0)  # float32 actions
        torch.manual_seed(1)
        with _Float32Draws():
            return pipe(batch.exclude("reward"))

    out, ref = run(torch.float64), run(torch.float32)
    assert out["reco_pixels"].dtype == out["trunk", "deter"].dtype == torch.float64
    torch.testing.assert_close(out["reco_pixels"].float(), ref["reco_pixels"], rtol=1e-3, atol=1e-4)


def test_truncated_normal_in_float64_and_refused_in_bfloat16():
    loc = torch.tensor([[0.99, -0.3], [0.0, 0.5]])
    scale = torch.tensor([[0.01, 2.0], [0.5, 0.1]])
    torch.manual_seed(0)
    ref = TruncatedNormal(loc, scale, -1.0, 1.0)
    ref_sample = ref.rsample((64,))
    torch.manual_seed(0)
    with _Float32Draws():
        dist = TruncatedNormal(loc.double(), scale.double(), -1.0, 1.0)
        sample = dist.rsample((64,))
    assert sample.dtype == torch.float64 and bool((sample.abs() <= 1).all())
    torch.testing.assert_close(sample.float(), ref_sample, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(dist.log_prob(sample).float(), ref.log_prob(ref_sample), rtol=1e-3, atol=1e-3)
    torch.testing.assert_close(dist.entropy().float(), ref.entropy(), rtol=1e-4, atol=1e-5)
    with pytest.raises(TypeError, match="float32 or float64"):
        TruncatedNormal(loc.bfloat16(), scale.bfloat16(), -1.0, 1.0)


@pytest.mark.parametrize("distribution", ["truncated_normal", "normal", "onehot"])
def test_a_bfloat16_actor_builds_float32_distributions(distribution):
    actor = LatentActor(6, 2, 3, distribution=distribution, units=8, layers=1).to(torch.bfloat16)
    dist = actor(torch.randn(5, 6, dtype=torch.bfloat16), torch.randn(5, 2, dtype=torch.bfloat16))
    action = dist.rsample()
    assert action.dtype == torch.float32 and bool(torch.isfinite(action).all())
    assert bool(torch.isfinite(dist.log_prob(action)).all())
    double = LatentActor(6, 2, 3, distribution=distribution, units=8, layers=1).to(torch.float64)
    dist = double(torch.randn(5, 6, dtype=torch.float64), torch.randn(5, 2, dtype=torch.float64))
    assert dist.rsample().dtype == torch.float64  # a float64 actor keeps float64 distributions
