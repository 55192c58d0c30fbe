"""Stage-3 losses: the latent-conditioned actor and critic trained in two-stream imagination (paper Sec. 3.3).

``ImaginationActorLoss`` rolls :class:`~veorl_torchrl.modules.imagination.TwoStreamImagination` from detached
trunk posteriors, forms the rewards ``r_t = r_hat(s_{t+1}) + omega * r_bar_{t+1}`` (``reward_alignment="next"``,
our correction of Eq. 6's ``r_hat(s_t) + omega * r_bar_t``, which ``"current"`` gives) with the intrinsic reward
``r_bar = -|| feature(s) - feature(s_bar) ||_2`` pulling trunk rollouts towards the plan net's predictions (on the
sampled states, or on the priors' means with ``TwoStreamImagination(intrinsic_states="mean")``), the
lambda-returns ``V_lambda`` from the slow critic (TorchRL's target parameters of the critic, ``target_critic_params``,
moved by ``HardUpdate`` / ``SoftUpdate``: :func:`make_target_updater`), and the actor loss

    ``L_actor = -mean_t w_t [ (1 - rho) V_t + rho ln pi(a_t) sg(V_t - v(s_t)) + eta H[pi(. | s_t)] ]``

with cumulative discount weights ``w_t``. ``rho = 0`` (continuous control) backpropagates through the dynamics;
``rho = 1`` (discrete) is REINFORCE with the online critic as baseline. The world model's parameters are frozen
for the duration of the loss (its activations still carry gradients). ``ImaginationValueLoss`` regresses the
critic onto ``sg(V_t)``: ``1/2 mean_t w_t (v(s_t) - V_t)^2``. The actor loss returns the detached imagined
trajectory under ``"imagination"`` so that the value loss reuses it. The targets come from
:func:`~veorl_torchrl.objectives.functional.lambda_return` by default, or from TorchRL's TD0 / TD1 / TD(lambda)
estimator after ``ImaginationActorLoss.make_value_estimator(ValueEstimators.TDLambda, gamma=..., lmbda=...)``.

Two options against the actor exploiting the model (ours, off by default): ``return_norm="percentile"`` divides
the returns of the actor's objective by DreamerV3's return scale ``max(1, S)`` (:class:`ReturnScale`), and
``entropy_scale="return_scale"`` multiplies ``eta`` by it instead. The third, the reward ensemble's uncertainty
penalty, is in the rollout (:class:`~veorl_torchrl.modules.imagination.TwoStreamImagination`'s ``pessimism``).

This module gathers the stage-3 losses under their historical import path; each part lives in its own file:
:mod:`~veorl_torchrl.objectives.actor_loss` (:class:`ImaginationActorLoss`, :func:`frozen`),
:mod:`~veorl_torchrl.objectives.value_loss` (:class:`ImaginationValueLoss`, :func:`imagination_latents`),
:mod:`~veorl_torchrl.objectives.target_critic` (the slow critic, :func:`make_target_updater`),
:mod:`~veorl_torchrl.objectives.value_estimators` (``make_value_estimator``),
:mod:`~veorl_torchrl.objectives.start_states` (:func:`start_states`) and
:mod:`~veorl_torchrl.objectives.return_scale` (:class:`ReturnScale`). The codebook-table fast path both losses
use (``TwoStreamImagination(fused=True)``) is :mod:`veorl_torchrl.modules.codebook_tables`.
"""

from veorl_torchrl.objectives.actor_loss import ImaginationActorLoss, frozen
from veorl_torchrl.objectives.return_scale import ReturnScale, percentile_spread
from veorl_torchrl.objectives.start_states import start_states
from veorl_torchrl.objectives.target_critic import make_target_updater
from veorl_torchrl.objectives.value_loss import ImaginationValueLoss, imagination_latents

__all__ = [
    "ImaginationActorLoss",
    "ImaginationValueLoss",
    "ReturnScale",
    "frozen",
    "imagination_latents",
    "make_target_updater",
    "percentile_spread",
    "start_states",
]
