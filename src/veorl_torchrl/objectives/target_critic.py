"""The slow critic of the stage-3 actor loss: TorchRL target parameters of the critic, and their updater.

The actor loss values the imagined states with a slow copy of the critic (the paper's and the reference code's:
a hard copy every 100 updates). It is kept as TorchRL keeps target networks: ``convert_to_functional(critic,
"critic", create_target_params=True)`` gives ``critic_params`` (the critic's own parameters) and
``target_critic_params`` (detached copies), and ``HardUpdate`` / ``SoftUpdate`` (:func:`make_target_updater`)
move the latter. The deprecated form, a :class:`~veorl_torchrl.modules.actor_critic.SlowCopy` (or any module called
as the critic) given to the loss, is still accepted for one release.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Literal

from tensordict import TensorDictParams
from torch import nn
from torchrl.objectives import HardUpdate, LossModule, SoftUpdate
from torchrl.objectives.utils import TargetNetUpdater

from veorl_torchrl.modules.actor_critic import SlowCopy

__all__ = ["TARGET_UPDATES", "TargetCritic", "make_target_updater"]

TARGET_UPDATES = ("hard", "soft")


class _ModuleLikeParams(TensorDictParams):
    """``TensorDictParams`` that equals itself, as a module does. torch's ``ModuleTracker`` (which
    ``FlopCounterMode`` runs) keys the modules it meets in a ``WeakKeyDictionary``, whose lookups compare a module
    with itself by ``==``; a TensorDict answers that elementwise and then refuses ``bool()`` (tensordict issue
    1487), so counting the FLOPs of a loss that holds TorchRL's functional parameters failed."""

    def __eq__(self, other):
        return True if other is self else super().__eq__(other)

    def __ne__(self, other):
        return False if other is self else super().__ne__(other)

    __hash__ = TensorDictParams.__hash__


class TargetCritic:
    """Mixin of a ``LossModule`` with a slow critic: ``critic`` (the online critic), ``target_critic_params`` (its
    TorchRL target parameters) or the deprecated ``slow_critic`` module."""

    critic: nn.Module
    slow_critic: nn.Module | None

    def _init_critics(self, critic: nn.Module, slow_critic: nn.Module | None) -> None:
        """Register the online critic and the slow one: TorchRL target parameters of ``critic`` (taken now), or
        the deprecated ``slow_critic`` module as it is."""
        if slow_critic is None:  # TorchRL's target parameters; the critic itself is not registered twice
            self.convert_to_functional(critic, "critic", create_target_params=True)
            for name in ("critic_params", "target_critic_params"):  # the same objects, FLOP-countable
                self._modules[name].__class__ = _ModuleLikeParams
            self.slow_critic = None
        else:  # the deprecated SlowCopy path
            self.critic, self.slow_critic = critic, slow_critic

    def _slow_module(self) -> nn.Module:
        """The module that values the imagined states (the online critic's module, whose parameters
        :meth:`_slow_critic` swaps for the target ones; a :class:`SlowCopy`'s copy; or the deprecated module)."""
        slow = self.slow_critic
        if slow is None:
            return self.critic
        return slow.copy if isinstance(slow, SlowCopy) else slow

    @contextlib.contextmanager
    def _slow_critic(self) -> Iterator[nn.Module]:
        """The slow critic inside the block: the online critic's module with ``target_critic_params`` in place of
        its parameters (TorchRL's ``to_module``), or the deprecated slow-critic module (a :class:`SlowCopy`'s copy)."""
        if self.slow_critic is not None:
            yield self._slow_module()
            return
        with self.target_critic_params.to_module(self.critic, preserve_module_state=False):
            yield self.critic


def make_target_updater(
    loss: LossModule, update: Literal["hard", "soft"] = "hard", *, interval: int = 100, tau: float = 0.005
) -> TargetNetUpdater:
    """TorchRL's updater of ``loss``'s slow critic (its ``target_critic_params``); step it after every update.

    ``"hard"``: ``HardUpdate(loss, value_network_update_interval=interval)``, the paper's and the reference code's
    slow critic (``interval=100``): a copy of the online critic now (update 0) and after every ``interval``-th
    ``step()``, nothing in between. ``"soft"``: ``SoftUpdate(loss, tau=tau)``, ``target += tau * (online -
    target)`` at every step (ours, an option).
    """
    if update not in TARGET_UPDATES:
        raise ValueError(f"make_target_updater: update={update!r}; expected one of {list(TARGET_UPDATES)}.")
    if "target_critic_params" not in dict(loss.named_children()):
        raise ValueError(
            f"make_target_updater: {type(loss).__name__} holds no target_critic_params (it was built with a "
            "deprecated slow_critic module, which updates itself); build it without slow_critic."
        )
    if update == "hard":
        if interval < 1:
            raise ValueError(f"make_target_updater: interval={interval}; expected >= 1 (updates between copies).")
        return HardUpdate(loss, value_network_update_interval=interval)
    if not 0.0 < tau <= 1.0:
        raise ValueError(f"make_target_updater: tau={tau}; expected 0 < tau <= 1 (the share of the online weights).")
    return SoftUpdate(loss, tau=tau)
