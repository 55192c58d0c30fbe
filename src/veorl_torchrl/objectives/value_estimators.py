"""How the stage-3 actor loss computes its targets ``V_t``: its own lambda-returns, or TorchRL's TD estimators.

:class:`ImaginationValueEstimators` is the ``make_value_estimator`` of
:class:`~veorl_torchrl.objectives.actor_loss.ImaginationActorLoss`: ``None`` keeps
:func:`~veorl_torchrl.objectives.functional.lambda_return` (the default), ``ValueEstimators.TDLambda`` / ``TD1`` /
``TD0`` (or an instance of their estimators) runs TorchRL's estimator on the imagined trajectory.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torch import Tensor
from torchrl.objectives import LossModule
from torchrl.objectives.utils import ValueEstimators, dispatch_value_estimator
from torchrl.objectives.value import TD0Estimator, TD1Estimator, TDLambdaEstimator

__all__ = ["ImaginationValueEstimators", "no_hyperparams"]


def no_hyperparams(loss: LossModule, hyperparams: dict) -> None:
    """Raise if ``make_value_estimator(None, **hyperparams)`` got more than TorchRL's own ``device``."""
    if set(hyperparams) - {"device"}:
        raise ValueError(
            f"{type(loss).__name__}.make_value_estimator(None, ...): the default targets take no hyperparameters "
            f"(got {sorted(hyperparams)}); they use the actor loss's gamma and lmbda. Pass "
            "value_type=ValueEstimators.TDLambda to set gamma and lmbda."
        )


class ImaginationValueEstimators:
    """Mixin of the actor loss (a ``LossModule`` with ``gamma``, ``lmbda``, ``use_discount_head`` and
    ``reverse_lambda_bug``): the choice of its value estimator and the targets TorchRL's estimator gives."""

    SUPPORTED_VALUE_ESTIMATORS = (ValueEstimators.TD0, ValueEstimators.TD1, ValueEstimators.TDLambda)
    gamma: float
    lmbda: float
    use_discount_head: bool
    reverse_lambda_bug: bool

    def make_value_estimator(self, value_type: ValueEstimators | str | None = None, **hyperparams):
        """Choose how the targets ``V_t`` are computed; returns the loss.

        ``None`` (the default, also without a call): :func:`~veorl_torchrl.objectives.functional.lambda_return` with
        the loss's ``gamma_t`` and ``lmbda``; it takes no hyperparameters. ``ValueEstimators.TDLambda`` (or
        ``"tdlambda"``), ``TD1`` (lambda 1) and ``TD0`` (lambda 0): TorchRL's estimator of that kind
        (``torchrl.objectives.value``) on the imagined trajectory, with ``gamma`` (and, for TD(lambda), ``lmbda``)
        defaulting to the loss's own and the other keyword arguments passed to the estimator (``vectorized``, ...);
        an instance of one of those three estimators is taken as it is. The estimator's ``gamma`` then also gives
        the weights ``w_t``. With ``gamma`` and ``lmbda`` equal to the loss's, the targets are those of the default
        (to float rounding).

        Refused (``ValueError``): ``use_discount_head=True`` (TorchRL's estimators take one scalar gamma, and a
        continuation probability is no exact done flag), ``reverse_lambda_bug=True`` (a reproduction of the
        reference code's own lambda-returns) and a ``value_network`` (the slow critic values the imagined states).
        GAE, MAGAE, VTrace and other estimators raise ``NotImplementedError``: they are advantage estimators for
        on-policy data and have no meaning as imagination targets.
        """
        if value_type is None:
            no_hyperparams(self, hyperparams)
            self._value_estimator, self.value_type = None, None
            return self
        self._check_estimator_options()
        if "value_network" in hyperparams:
            raise ValueError(
                f"{type(self).__name__}.make_value_estimator: no value_network; the loss values the imagined states "
                "with its slow critic and hands those values to the estimator."
            )
        estimators = (TD0Estimator, TD1Estimator, TDLambdaEstimator)
        if isinstance(value_type, estimators):
            if hyperparams:
                raise ValueError(
                    f"{type(self).__name__}.make_value_estimator: an estimator instance takes no hyperparameters "
                    f"(got {sorted(hyperparams)}); set them on the instance."
                )
            return LossModule.make_value_estimator(self, value_type)
        if isinstance(value_type, str):
            value_type = next((v for v in ValueEstimators if v.name.lower() == value_type.lower()), value_type)
        if value_type not in self.SUPPORTED_VALUE_ESTIMATORS:
            raise NotImplementedError(
                f"{type(self).__name__}.make_value_estimator: {value_type!r} is not supported; supported are None "
                "(the default lambda_return), ValueEstimators.TDLambda, TD1 and TD0, or an instance of TorchRL's "
                "TDLambdaEstimator, TD1Estimator or TD0Estimator."
            )
        if value_type is ValueEstimators.TDLambda:
            hyperparams.setdefault("lmbda", self.lmbda)
        elif "lmbda" in hyperparams:
            raise ValueError(
                f"{type(self).__name__}.make_value_estimator: lmbda is for ValueEstimators.TDLambda; {value_type.name} "
                "has a fixed lambda (TD0: 0, TD1: 1)."
            )
        hyperparams.setdefault("gamma", self.gamma)
        device = self._default_device
        if device is not None:
            hyperparams.setdefault("device", device)
        supported = self.SUPPORTED_VALUE_ESTIMATORS
        dispatch_value_estimator(self, value_type, supported=supported, value_network=None, **hyperparams)
        return self

    def _check_estimator_options(self) -> None:
        """Raise for the options that TorchRL's value estimators cannot reproduce."""
        if self.use_discount_head:
            raise ValueError(
                f"{type(self).__name__}: use_discount_head=True does not work with a TorchRL value estimator: it "
                "takes one scalar gamma, while the discount head gives gamma times a continuation probability per "
                "step, which is no exact done flag. Use the default lambda_return (make_value_estimator(None))."
            )
        if self.reverse_lambda_bug:
            raise ValueError(
                f"{type(self).__name__}: reverse_lambda_bug=True reproduces the reference code's time-reversed "
                "lambda-returns and has no TorchRL value estimator; use the default lambda_return "
                "(make_value_estimator(None))."
            )

    def _estimated_targets(self, reward: Tensor, value: Tensor) -> tuple[Tensor, Tensor]:
        """``(targets [N, H], discount [N, H])`` from the TorchRL estimator of :meth:`make_value_estimator`: the
        rewards of ``s_t -> s_{t+1}`` and the slow critic's ``v(s_{t+1})`` in TorchRL's ``("next", ...)`` layout,
        never done (imagination has no episode end), and its ``gamma`` at every step."""
        self._check_estimator_options()
        estimator = self._value_estimator
        names = estimator.tensor_keys
        next_value = value[:, 1:].unsqueeze(-1)
        never = torch.zeros(next_value.shape, dtype=torch.bool, device=next_value.device)
        data = TensorDict(
            {
                ("next", names.reward): reward.unsqueeze(-1),
                ("next", names.value): next_value,
                ("next", names.done): never,
                ("next", names.terminated): never,
            },
            batch_size=reward.shape,
        )
        targets = estimator.value_estimate(data, next_value=next_value).squeeze(-1)
        dtype = torch.promote_types(reward.dtype, torch.float32)  # as _discounts: no bf16 gamma
        return targets, estimator.gamma.to(reward.device, dtype).expand(reward.shape)
