"""The slow critic as TorchRL target parameters: HardUpdate / SoftUpdate schedules, what the targets read, no
gradient into them, the same numerics as the deprecated SlowCopy, and the checkpointed state."""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives import HardUpdate, SoftUpdate
from torchrl.trainers import TargetNetUpdaterHook

from veorl_torchrl.modules.actor_critic import LatentActor, LatentCritic, SlowCopy
from veorl_torchrl.modules.imagination import TwoStreamImagination
from veorl_torchrl.objectives.actor_critic import ImaginationActorLoss, ImaginationValueLoss, make_target_updater
from veorl_torchrl.testing.tiny_models import tiny_world_model
from veorl_torchrl.trainers.build import SlowCriticState

ACTION_DIM = 3


def _parts(discrete: bool = False):
    torch.manual_seed(0)
    wm = tiny_world_model(ACTION_DIM)
    features, code = wm.trunk.feature_dim, wm.ban.code_dim
    dist = "onehot" if discrete else "truncated_normal"
    actor = LatentActor(features, code, ACTION_DIM, distribution=dist, units=16, layers=2)
    critic = LatentCritic(features, code, units=16, layers=2)
    return wm, actor, critic, TwoStreamImagination(wm, actor, horizon=4)


def _start(wm, seed: int = 3) -> TensorDict:
    gen = torch.Generator().manual_seed(seed)
    return TensorDict(
        stoch=torch.randn(6, wm.trunk.stoch_size, generator=gen),
        deter=torch.randn(6, wm.trunk.deter_dim, generator=gen),
        batch_size=[6],
    )


def _perturb(module, seed: int, scale: float = 0.3) -> None:
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(scale * torch.randn(p.shape, generator=gen))


def _targets(loss) -> list[torch.Tensor]:
    return [t.clone() for t in loss.target_critic_params.values(True, True)]


def _online(critic) -> list[torch.Tensor]:
    return [p.detach().clone() for p in critic.parameters()]


def _equal(a, b) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


def test_target_params_are_a_detached_copy_taken_at_construction():
    wm, actor, critic, imagination = _parts()
    loss = ImaginationActorLoss(imagination, critic)
    assert _equal(_targets(loss), _online(critic))  # update 0
    assert not any(t.requires_grad for t in loss.target_critic_params.values(True, True))
    shared = {p.data_ptr() for p in critic.parameters()}
    assert not shared & {t.data_ptr() for t in loss.target_critic_params.values(True, True)}
    assert {id(p) for p in loss.critic_params.values(True, True)} == {id(p) for p in critic.parameters()}


def test_hard_update_copies_exactly_every_interval_updates_and_not_between():
    wm, actor, critic, imagination = _parts()
    loss = ImaginationActorLoss(imagination, critic)
    updater = make_target_updater(loss, "hard", interval=3)
    assert isinstance(updater, HardUpdate)
    held = _targets(loss)
    for update in range(1, 10):
        _perturb(critic, update)  # the online critic moves after every update
        updater.step()
        if update % 3 == 0:
            assert _equal(_targets(loss), _online(critic)), update
            held = _targets(loss)
        else:
            assert _equal(_targets(loss), held), update
            assert not _equal(_targets(loss), _online(critic)), update


def test_soft_update_moves_the_targets_by_tau():
    wm, actor, critic, imagination = _parts()
    loss = ImaginationActorLoss(imagination, critic)
    updater = make_target_updater(loss, "soft", tau=0.25)
    assert isinstance(updater, SoftUpdate)
    for update in range(1, 4):
        _perturb(critic, update)
        before, online = _targets(loss), _online(critic)
        updater.step()
        for after, old, new in zip(_targets(loss), before, online, strict=True):
            torch.testing.assert_close(after, old + 0.25 * (new - old))
            assert not torch.equal(after, old)


def test_the_trainer_hook_steps_the_updater():
    wm, actor, critic, imagination = _parts()
    loss = ImaginationActorLoss(imagination, critic)
    updater = make_target_updater(loss, "hard", interval=2)
    hook = TargetNetUpdaterHook(updater)
    _perturb(critic, 1)
    hook()
    assert updater.counter == 1 and not _equal(_targets(loss), _online(critic))
    hook()
    assert updater.counter == 0 and _equal(_targets(loss), _online(critic))


def test_targets_read_the_target_params_not_the_online_critic():
    wm, actor, critic, imagination = _parts()
    loss = ImaginationActorLoss(imagination, critic, omega=0.5)
    make_target_updater(loss)
    start = _start(wm)

    def targets():
        torch.manual_seed(4)
        return loss(start)["imagination", "target"]

    base = targets()
    _perturb(critic, 7)  # rho = 0: the online critic is in no target
    torch.testing.assert_close(targets(), base, rtol=0, atol=0)
    with torch.no_grad():
        loss.target_critic_params["net", "net", "4", "bias"].add_(1.0)  # every slow value + 1
    shifted = targets()
    assert (shifted - base).abs().min() > 0.1


@pytest.mark.parametrize("value_stop_grad", [False, True])
def test_no_gradient_reaches_the_target_params(value_stop_grad):
    wm, actor, critic, imagination = _parts()
    loss = ImaginationActorLoss(imagination, critic, rho=0.5, value_stop_grad=value_stop_grad)
    make_target_updater(loss)
    out = loss(_start(wm))
    out["loss_actor"].backward()
    ImaginationValueLoss(critic)(out)["loss_value"].backward()
    targets = list(loss.target_critic_params.values(True, True))
    assert all(t.grad is None and not t.requires_grad for t in targets)
    assert all(p.grad is not None for p in actor.parameters())  # the actor did get its gradient
    assert all(p.grad is not None for p in critic.parameters())  # and the critic its own, from the value loss


@pytest.mark.parametrize(
    "setting",
    [
        {"rho": 0.0},
        {"rho": 0.0, "reward_alignment": "current", "value_stop_grad": True},
        {"rho": 1.0, "discrete": True},
        {"rho": 0.4, "return_norm": "percentile"},
    ],
    ids=["dynamics", "current_stop_grad", "reinforce", "mixed_percentile"],
)
def test_loss_values_and_gradients_equal_the_slow_copy_path(setting):
    """Same weights, same seed: the TorchRL target path gives the SlowCopy path's numbers exactly."""
    setting = dict(setting)
    wm, actor, critic, imagination = _parts(setting.pop("discrete", False))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        slow = SlowCopy(critic, interval=100)
    new = ImaginationActorLoss(imagination, critic, omega=0.5, entropy_coef=0.3, **setting)
    make_target_updater(new, interval=100)
    _perturb(critic, 2)  # the online critic differs from the slow one (both copied before)
    old = ImaginationActorLoss(imagination, critic, slow, omega=0.5, entropy_coef=0.3, **setting)
    start, results = _start(wm), []
    for loss in (old, new):
        torch.manual_seed(5)
        out = loss(start)
        actor_grads = torch.autograd.grad(out["loss_actor"], list(actor.parameters()))
        value = ImaginationValueLoss(critic)(out)["loss_value"]
        critic_grads = torch.autograd.grad(value, list(critic.parameters()))
        results.append((out, actor_grads, value, critic_grads))
    (a, ga, va, ca), (b, gb, vb, cb) = results
    assert old.out_keys == new.out_keys and set(a.keys(True, True)) == set(b.keys(True, True))  # the same keys
    for key in ("loss_actor", "return_mean", "entropy", ("imagination", "target")):
        torch.testing.assert_close(b[key], a[key], rtol=0, atol=0)
    torch.testing.assert_close(vb, va, rtol=0, atol=0)
    assert _equal(gb, ga) and _equal(cb, ca)


def test_make_target_updater_refuses_bad_options():
    wm, actor, critic, imagination = _parts()
    loss = ImaginationActorLoss(imagination, critic)
    with pytest.raises(ValueError, match=r"update='polyak'.*'hard', 'soft'"):
        make_target_updater(loss, "polyak")
    with pytest.raises(ValueError, match=r"tau=0.0; expected 0 < tau <= 1"):
        make_target_updater(loss, "soft", tau=0.0)
    with pytest.raises(ValueError, match=r"interval=0; expected >= 1"):
        make_target_updater(loss, "hard", interval=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        legacy = ImaginationActorLoss(imagination, critic, SlowCopy(critic))
    with pytest.raises(ValueError, match="no target_critic_params.*without slow_critic"):
        make_target_updater(legacy)


def test_slow_copy_is_deprecated_but_still_importable():
    critic = LatentCritic(5, 3, units=8, layers=2)
    with pytest.warns(DeprecationWarning, match="HardUpdate"):
        SlowCopy(critic)


@pytest.mark.parametrize("update", ["hard", "soft"])
def test_checkpointed_state_resumes_the_same_schedule(update):
    """A state saved between two copies and loaded into a fresh loss gives the same target params afterwards."""
    wm, actor, critic, imagination = _parts()
    loss = ImaginationActorLoss(imagination, critic)
    state = SlowCriticState(loss, make_target_updater(loss, update, interval=3, tau=0.1))
    for step in range(1, 5):  # past one copy, one step into the next period
        _perturb(critic, step)
        state.updater.step()
    buffer = io.BytesIO()
    torch.save(state.state_dict(), buffer)  # as the trainer's checkpoint: flat tensors, weights-only loadable
    buffer.seek(0)
    saved = torch.load(buffer, weights_only=True)
    assert all(isinstance(v, torch.Tensor) for v in saved.values())
    if update == "hard":
        assert int(saved["updater.counter"]) == 1
    fresh_loss = ImaginationActorLoss(imagination, critic)  # its targets: today's online weights
    fresh = SlowCriticState(fresh_loss, make_target_updater(fresh_loss, update, interval=3, tau=0.1))
    assert not _equal(_targets(fresh_loss), _targets(loss))
    fresh.load_state_dict(saved)
    assert _equal(_targets(fresh_loss), _targets(loss))
    for step in range(5, 8):
        _perturb(critic, step)
        state.updater.step()
        fresh.updater.step()
        assert _equal(_targets(fresh_loss), _targets(loss)), step
    with pytest.raises(KeyError, match="SlowCopy of an older version"):
        fresh.load_state_dict({"copy.net.net.0.weight": torch.zeros(1), "updates": torch.tensor(3)})


def test_flops_of_the_target_path_are_countable_and_equal_the_slow_copy_path():
    """torch's FlopCounterMode walks the loss's modules (TorchRL's functional params included) and counts the
    same work as the SlowCopy path: the target params cost nothing extra."""
    from torch.utils.flop_counter import FlopCounterMode

    wm, actor, critic, imagination = _parts()
    new = ImaginationActorLoss(imagination, critic)
    make_target_updater(new)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        old = ImaginationActorLoss(imagination, critic, SlowCopy(critic))
    counts = []
    for loss in (old, new):
        torch.manual_seed(5)
        with FlopCounterMode(display=False) as counter:
            loss(_start(wm))["loss_actor"].backward()
        counts.append(counter.get_total_flops())
    assert counts[0] == counts[1] > 0
    assert new.target_critic_params == new.target_critic_params  # a module equals itself
    assert not (new.target_critic_params != new.target_critic_params)


def _compose(*overrides: str):
    import hydra

    from veorl_torchrl.config import register_configs, to_train_config

    config_dir = str(Path(__file__).resolve().parents[2] / "configs")
    register_configs()
    with hydra.initialize_config_dir(config_dir=config_dir, version_base=None):
        return to_train_config(hydra.compose("train", overrides=list(overrides)))


def test_config_declares_and_validates_the_target_update():
    from veorl_torchrl.config import ConfigError

    behavior = _compose().algorithm.behavior
    assert (behavior.target_update, behavior.slow_interval, behavior.target_tau) == ("hard", 100, 0.02)
    assert _compose("algorithm.behavior.target_update=soft").algorithm.behavior.target_update == "soft"
    with pytest.raises(ConfigError, match=r"algorithm.behavior.target_update='ema' is not allowed"):
        _compose("algorithm.behavior.target_update=ema")
    with pytest.raises(ConfigError, match=r"algorithm.behavior.target_tau=0.0 must be in \(0, 1\]"):
        _compose("algorithm.behavior.target_tau=0.0")
