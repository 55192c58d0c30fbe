"""``ImaginationActorLoss.make_value_estimator``: TorchRL's TD(lambda) / TD1 / TD0 estimators in imagination."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives.utils import ValueEstimators
from torchrl.objectives.value import TD0Estimator, TD1Estimator, TDLambdaEstimator

from veorl_torchrl.modules.actor_critic import LatentActor, LatentCritic
from veorl_torchrl.modules.imagination import TwoStreamImagination
from veorl_torchrl.objectives.actor_critic import (
    ImaginationActorLoss,
    ImaginationValueLoss,
    make_target_updater,
    start_states,
)
from veorl_torchrl.objectives.functional import lambda_return
from veorl_torchrl.testing.synthetic import target_batch
from veorl_torchrl.testing.tiny_models import tiny_world_model

HORIZON = 5


def build(discount_head=False, **loss_kw):
    """``(actor, loss, start states)`` of a tiny world model (the loss's defaults: gamma 0.99, lambda 0.95)."""
    torch.manual_seed(0)
    wm = tiny_world_model(2, discount_head=discount_head)
    features, code = wm.trunk.feature_dim, wm.ban.code_dim
    actor = LatentActor(features, code, 2, units=16, layers=2)
    critic = LatentCritic(features, code, units=16, layers=2)
    imagination = TwoStreamImagination(wm, actor, horizon=HORIZON)
    loss = ImaginationActorLoss(imagination, critic, **loss_kw)
    make_target_updater(loss, "hard", interval=100)
    return actor, loss, start_states(wm, target_batch(2, 3, image_size=32, seed=0))


def run(loss, start, actor, seed=4):
    """The loss's output and the gradient of ``loss_actor`` into the actor, under a fixed rollout seed."""
    torch.manual_seed(seed)
    out = loss(start)
    return out, torch.autograd.grad(out["loss_actor"], list(actor.parameters()))


def close(a, b):
    torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize(
    ("value_type", "lmbda"),
    [(ValueEstimators.TDLambda, 0.95), ("tdlambda", 0.95), (ValueEstimators.TD1, 1.0), (ValueEstimators.TD0, 0.0)],
)
def test_torchrl_estimator_gives_the_targets_and_loss_of_lambda_return(value_type, lmbda):
    actor, loss, start = build(rho=0.4, lmbda=lmbda)  # rho = 0.4: dynamics and REINFORCE gradients
    default, default_grads = run(loss, start, actor)
    assert loss.make_value_estimator(value_type) is loss
    assert loss.value_type in (ValueEstimators.TDLambda, ValueEstimators.TD1, ValueEstimators.TD0)
    estimated, estimated_grads = run(loss, start, actor)
    for key in (("imagination", "target"), ("imagination", "weight"), "loss_actor", "return_mean"):
        close(estimated[key], default[key])
    for a, b in zip(estimated_grads, default_grads, strict=True):
        close(a, b)


def test_estimator_hyperparameters_change_the_targets_and_weights():
    actor, loss, start = build()
    default, _ = run(loss, start, actor)
    loss.make_value_estimator(ValueEstimators.TDLambda, lmbda=0.5)
    assert float(loss.value_estimator.lmbda) == 0.5 and float(loss.value_estimator.gamma) == pytest.approx(0.99)
    other_lmbda, _ = run(loss, start, actor)
    assert (other_lmbda["imagination", "target"] - default["imagination", "target"]).abs().max() > 1e-4
    close(other_lmbda["imagination", "weight"], default["imagination", "weight"])
    # the estimator's gamma discounts the weights too (as DreamerActorLoss does)
    loss.make_value_estimator(ValueEstimators.TDLambda, gamma=0.5)
    other_gamma, _ = run(loss, start, actor)
    assert (other_gamma["imagination", "target"] - default["imagination", "target"]).abs().max() > 1e-4
    close(other_gamma["imagination", "weight"][:, 1], torch.full((6,), 0.5))


@pytest.mark.parametrize(
    ("kind", "lmbda", "vectorized"),
    [
        ("tdlambda", 0.95, True),
        ("tdlambda", 0.95, False),
        ("tdlambda", 0.3, True),
        ("td1", 1.0, None),
        ("td0", 0.0, None),
    ],
)
def test_lambda_return_equals_torchrl_estimators_with_a_constant_discount(kind, lmbda, vectorized):
    gen = torch.Generator().manual_seed(0)
    reward, value = torch.randn(6, 9, generator=gen), torch.randn(6, 10, generator=gen)
    gamma = 0.97
    if kind == "tdlambda":
        estimator = TDLambdaEstimator(gamma=gamma, lmbda=lmbda, value_network=None, vectorized=vectorized)
    elif kind == "td1":
        estimator = TD1Estimator(gamma=gamma, value_network=None)
    else:
        estimator = TD0Estimator(gamma=gamma, value_network=None)
    never = torch.zeros(6, 9, 1, dtype=torch.bool)
    next_value = value[:, 1:].unsqueeze(-1)
    data = TensorDict(
        {
            ("next", "reward"): reward.unsqueeze(-1),
            ("next", "state_value"): next_value,
            ("next", "done"): never,
            ("next", "terminated"): never,
        },
        batch_size=[6, 9],
    )
    theirs = estimator.value_estimate(data).squeeze(-1)  # reads ("next", "state_value")
    close(theirs, lambda_return(reward, value, torch.full((6, 9), gamma), lmbda))


def test_refusals_name_the_option():
    _, loss, _ = build(discount_head=True, use_discount_head=True)
    with pytest.raises(ValueError, match="use_discount_head=True"):
        loss.make_value_estimator(ValueEstimators.TDLambda)
    assert loss._value_estimator is None
    _, loss, start = build(reverse_lambda_bug=True)
    with pytest.raises(ValueError, match="reverse_lambda_bug=True"):
        loss.make_value_estimator(ValueEstimators.TDLambda)
    loss.reverse_lambda_bug = False
    loss.make_value_estimator(ValueEstimators.TDLambda)
    loss.reverse_lambda_bug = True  # switched on afterwards: forward refuses it too
    with pytest.raises(ValueError, match="reverse_lambda_bug=True"):
        loss(start)
    _, loss, _ = build()
    for value_type in (ValueEstimators.GAE, ValueEstimators.VTrace, "gae", "nonsense"):
        with pytest.raises(NotImplementedError, match="supported are None .*TDLambda, TD1 and TD0"):
            loss.make_value_estimator(value_type)
    with pytest.raises(ValueError, match="lmbda is for ValueEstimators.TDLambda; TD0"):
        loss.make_value_estimator(ValueEstimators.TD0, lmbda=0.5)
    with pytest.raises(ValueError, match="no value_network"):
        loss.make_value_estimator(ValueEstimators.TDLambda, value_network=loss.critic)
    with pytest.raises(ValueError, match=r"make_value_estimator\(None, ...\).*\['gamma'\]"):
        loss.make_value_estimator(None, gamma=0.9)
    with pytest.raises(NotImplementedError, match="call make_value_estimator on the ImaginationActorLoss"):
        ImaginationValueLoss(loss.critic).make_value_estimator(ValueEstimators.TDLambda)
    assert ImaginationValueLoss(loss.critic).make_value_estimator(None)._value_estimator is None


def test_an_estimator_instance_is_used_as_given():
    actor, loss, start = build(lmbda=0.0)
    default, _ = run(loss, start, actor)
    estimator = TD0Estimator(gamma=0.99, value_network=None)
    loss.make_value_estimator(estimator)
    assert loss._value_estimator is estimator  # the instance itself, not a default-path fallback
    close(run(loss, start, actor)[0]["imagination", "target"], default["imagination", "target"])


def test_the_default_is_bit_identical_and_builds_no_estimator():
    actor, loss, start = build(rho=0.4)
    assert loss.value_estimator is None  # LossModule's lazy default: lambda_return, no TorchRL estimator
    untouched, untouched_grads = run(loss, start, actor)
    loss.make_value_estimator(ValueEstimators.TDLambda)
    loss.make_value_estimator(None)  # back to the default
    assert loss._value_estimator is None and "_value_estimator.gamma" not in loss.state_dict()
    reset, reset_grads = run(loss, start, actor)
    for key in (("imagination", "target"), ("imagination", "weight"), "loss_actor"):
        assert torch.equal(reset[key], untouched[key])
    assert all(torch.equal(a, b) for a, b in zip(reset_grads, untouched_grads, strict=True))
