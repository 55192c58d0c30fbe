"""Policy evaluation in a real environment, and videos of what the world model predicts.

:func:`evaluate_policy` runs whole episodes with a TorchRL env and policy and returns per-episode returns,
success flags, lengths and (for the first few episodes) the frames. :func:`imagined_rollout_frames` makes an
open-loop prediction video of the two streams of a :class:`~veorl_torchrl.modules.world_model.VeoRLWorldModel`
next to the real frames.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm.auto import tqdm

from veorl_torchrl.modules.world_model import VeoRLWorldModel
from veorl_torchrl.trainers.video import as_video_array, stack_rows, tile_frames

__all__ = ["EPISODE_LISTS", "PANEL_LABELS", "EvalResult", "evaluate_policy", "imagined_rollout_frames"]

_UNLIMITED_STEPS = 10**6
"""Rollout step cap when ``max_steps`` is None: the env's own time limit is expected to end the episode."""

PANEL_LABELS = ("ground truth", "trunk (actions)", "plan net (latent behaviours)")
"""Labels of the three panels of :func:`imagined_rollout_frames`, left to right."""

EPISODE_LISTS = ("returns", "successes", "lengths", "predicted_returns")
"""The per-episode lists in an :meth:`EvalResult.summary` (the rest are scalars)."""


@dataclass
class EvalResult:
    """Per-episode results of :func:`evaluate_policy`.

    Attributes:
        returns: undiscounted return of each episode.
        successes: whether each episode succeeded at any step, or None when the env reports no ``success``.
        lengths: number of env steps of each episode.
        frames: uint8 ``[T + 1, H, W, 3]`` frames (reset observation, then one per step) of the recorded
            episodes, the first ``record`` ones.
        predicted_returns: the return the policy's world model predicts along each real episode (see
            ``predict_reward`` of :func:`evaluate_policy`), or None.
    """

    returns: list[float]
    successes: list[bool] | None
    lengths: list[int]
    frames: list[np.ndarray] = field(default_factory=list)
    predicted_returns: list[float] | None = None

    def summary(self) -> dict[str, Any]:
        """JSON-serialisable statistics: counts, means, population standard deviations and the per-episode lists.

        Keys: ``episodes``, ``return_mean``, ``return_std``, ``success_rate``, ``success_std`` (both None without
        success information), ``length_mean`` (means are None when there are no episodes), and ``returns``,
        ``successes``, ``lengths``.
        """
        returns = [float(r) for r in self.returns]
        successes = None if self.successes is None else [bool(s) for s in self.successes]
        lengths = [int(n) for n in self.lengths]
        summary = {
            "episodes": len(returns),
            "return_mean": _mean(returns),
            "return_std": _std(returns),
            "success_rate": None if successes is None else _mean(successes),
            "success_std": None if successes is None else _std(successes),
            "length_mean": _mean(lengths),
            "returns": returns,
            "successes": successes,
            "lengths": lengths,
        }
        if self.predicted_returns is not None:
            predicted = [float(r) for r in self.predicted_returns]
            summary.update(predicted_return_mean=_mean(predicted), predicted_returns=predicted)
        return summary


def _mean(values: list[float] | list[bool] | list[int]) -> float | None:
    return float(np.mean(values)) if values else None


def _std(values: list[float] | list[bool] | list[int]) -> float | None:
    return float(np.std(values)) if values else None  # population std (ddof=0)


def _check_int(name: str, value: Any, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name}={value!r}; expected an integer >= {minimum}.")


def _episode_frames(rollout: TensorDictBase) -> np.ndarray:
    """Reset observation plus every next observation of an unbatched rollout, as uint8 ``[T + 1, H, W, 3]``."""
    first, following = rollout.get("pixels", None), rollout.get(("next", "pixels"), None)
    if first is None or following is None:
        raise KeyError(
            "evaluate_policy: record > 0 needs 'pixels' and ('next', 'pixels') in the rollout (got keys "
            f"{sorted(rollout.keys())}); render the env to pixels or pass record=0."
        )
    return as_video_array(torch.cat([first[:1], following]), name="the env's 'pixels'")


def evaluate_policy(
    env: EnvBase,
    policy: Callable[[TensorDictBase], TensorDictBase],
    *,
    episodes: int,
    max_steps: int | None = None,
    record: int = 0,
    progress: bool = True,
    desc: str = "eval",
    predict_reward: Callable[[TensorDictBase], Tensor] | None = None,
) -> EvalResult:
    """Run ``episodes`` episodes one after another with the policy's deterministic (mode) actions.

    Each episode is ``env.rollout(max_steps, policy, break_when_any_done=True, auto_reset=True)`` under
    ``set_exploration_type(ExplorationType.DETERMINISTIC)`` and ``torch.no_grad()``. Randomness left in the
    policy (e.g. :class:`~veorl_torchrl.modules.acting_policy.VeoRLActingPolicy` with ``sample_posterior=True``)
    draws from the global torch generator.

    Args:
        env: an unbatched TorchRL env that already holds the transforms the policy needs (for the VeoRL acting
            policy: ``TransformedEnv(env, policy.env_transforms())``). The env is reset at the start of each
            episode; seed it beforehand for reproducible results.
        policy: a TensorDict policy (a TensorDictModule or any callable ``td -> td``).
        episodes: number of episodes (>= 1).
        max_steps: step cap per episode; None runs until the env ends the episode (its time limit).
        record: keep the frames of the first ``record`` episodes (``pixels``; 0 records nothing).
        progress: show a tqdm bar with the running success rate and mean return.
        desc: the progress bar's label.
        predict_reward: ``rollout -> [T]`` model rewards of one episode (e.g.
            :meth:`~veorl_torchrl.modules.acting_policy.VeoRLActingPolicy.model_reward`); their sums are returned
            as ``predicted_returns``, the model's return along the real episodes.

    Returns:
        :class:`EvalResult`: return = sum of ``("next", "reward")``, success = any step with
        ``("next", "success") > 0`` (``successes`` is None when the env has no ``success`` entry), length = steps.

    Raises:
        ValueError: bad ``episodes``, ``max_steps`` or ``record``, or a batched env.
        KeyError: ``record > 0`` with an env that gives no ``pixels``.
    """
    _check_int("episodes", episodes, 1)
    _check_int("record", record, 0)
    if max_steps is not None:
        _check_int("max_steps", max_steps, 1)
    if env.batch_size != torch.Size([]):
        raise ValueError(
            f"evaluate_policy: env has batch size {tuple(env.batch_size)}; expected an unbatched env (batch size ()) "
            "that runs one episode at a time. Evaluate each env of a batched env separately."
        )
    steps = _UNLIMITED_STEPS if max_steps is None else int(max_steps)
    returns: list[float] = []
    successes: list[bool | None] = []
    lengths: list[int] = []
    frames: list[np.ndarray] = []
    predicted: list[float] = []
    with (
        set_exploration_type(ExplorationType.DETERMINISTIC),
        torch.no_grad(),
        tqdm(range(episodes), desc=desc, disable=not progress, unit="episode") as bar,
    ):
        for episode in bar:
            rollout = env.rollout(steps, policy, break_when_any_done=True, auto_reset=True)
            returns.append(float(rollout.get(("next", "reward")).sum()))
            success = rollout.get(("next", "success"), None)
            successes.append(None if success is None else bool((success > 0).any()))
            lengths.append(int(rollout.batch_size[0]))
            if predict_reward is not None:
                predicted.append(float(predict_reward(rollout).sum()))
            if episode < record:
                frames.append(_episode_frames(rollout))
            postfix = {"return": f"{np.mean(returns):.2f}"}
            if successes[-1] is not None:
                postfix["success"] = f"{np.mean([bool(s) for s in successes]):.2f}"
            bar.set_postfix(postfix)
    known = None if any(s is None for s in successes) else [bool(s) for s in successes]
    return EvalResult(
        returns=returns,
        successes=known,
        lengths=lengths,
        frames=frames,
        predicted_returns=predicted if predict_reward is not None else None,
    )


def _to_uint8(mean: Tensor) -> Tensor:
    """Decoder means in the model range ``[-0.5, 0.5]`` back to uint8 pixels (inverse of ``preprocess_pixels``)."""
    return ((mean.float() + 0.5) * 255.0).round().clamp(0, 255).to(torch.uint8)


def _check_target(world_model: VeoRLWorldModel, target: TensorDictBase, context: int, num_sequences: int) -> None:
    _check_int("context", context, 1)
    _check_int("num_sequences", num_sequences, 1)
    if target.batch_dims != 2:
        raise ValueError(
            f"imagined_rollout_frames: target has batch size {tuple(target.batch_size)}; expected a [B, T] batch of "
            "sequences (keys pixels, action, is_init)."
        )
    missing = [key for key in ("pixels", "action") if key not in target.keys()]
    if missing:
        raise KeyError(f"imagined_rollout_frames: target lacks {missing} (keys: {sorted(target.keys())}).")
    image_shape = getattr(world_model.encoder, "image_shape", None)
    if image_shape is None:
        raise ValueError("imagined_rollout_frames: the world model has no image encoder (vector observations).")
    pixels = target.get("pixels")
    if pixels.dtype != torch.uint8 or tuple(pixels.shape[2:]) != tuple(image_shape):
        raise ValueError(
            f"imagined_rollout_frames: target['pixels'] is {pixels.dtype} of shape {tuple(pixels.shape)}; expected "
            f"uint8 [B, T, {', '.join(map(str, image_shape))}] as the world model's encoder was built."
        )
    steps = target.batch_size[1]
    if steps <= context:
        raise ValueError(
            f"imagined_rollout_frames: sequences have T={steps} frames, not more than context={context}; pass "
            f"longer sequences or context < {steps}."
        )
    trunk, plan = world_model.trunk, world_model.plan
    if (trunk.stoch_size, trunk.deter_dim) != (plan.stoch_size, plan.deter_dim):
        raise ValueError(
            "imagined_rollout_frames: the plan net starts from a trunk state, so both RSSMs need the same state "
            f"sizes; got trunk (stoch {trunk.stoch_size}, deter {trunk.deter_dim}) and plan "
            f"(stoch {plan.stoch_size}, deter {plan.deter_dim})."
        )


def imagined_rollout_frames(
    world_model: VeoRLWorldModel,
    target: TensorDictBase,
    *,
    context: int = 5,
    num_sequences: int = 4,
    plan_stream: bool = True,
) -> np.ndarray:
    """Open-loop prediction video of both streams of the world model next to the real frames.

    For each of the first ``num_sequences`` sequences of ``target``, the trunk posterior filters the first
    ``context`` frames; from its last state

    * the trunk net is rolled open-loop under the recorded actions ``action[:, context:]`` and decoded with
      ``world_model.decoder``;
    * the plan net is rolled for as many steps, each step driven by the latent behaviour
      ``F_BC(feature(s_bar_t))`` of its own current state (closed loop), and decoded with
      ``world_model.plan_decoder``.

    The RSSM states are means/modes (no sampling), so the video is reproducible. The first ``context`` frames of
    both model panels are the posterior reconstructions. The open-loop part ignores later ``is_init`` flags.

    Args:
        world_model: a world model with a conv encoder/decoder.
        target: TensorDict ``[B, T]`` with ``pixels`` (uint8 ``[B, T, 3, H, W]``), ``action`` (``[B, T, A]``,
            row ``t`` the action that led to frame ``t``) and optionally ``is_init`` (``[B, T]`` or ``[B, T, 1]``).
        context: frames seen by the posterior (>= 1, < T).
        num_sequences: sequences shown (at most ``B``), one row each.
        plan_stream: show the plan-net panel (False for the trunk-only DreamerV2 baseline, whose plan net is
            untrained): rows of two panels then.

    Returns:
        uint8 ``[T, H', W', 3]``: rows of three labelled panels (:data:`PANEL_LABELS`), built by
        :func:`~veorl_torchrl.trainers.video.tile_frames` and :func:`~veorl_torchrl.trainers.video.stack_rows`.
    """
    _check_target(world_model, target, context, num_sequences)
    param = next(world_model.parameters())
    device, dtype = param.device, param.dtype
    count = min(int(num_sequences), target.batch_size[0])
    pixels = target.get("pixels")[:count].to(device)
    action = target.get("action")[:count].to(device=device, dtype=dtype)
    is_init = target.get("is_init", None)
    is_init = None if is_init is None else is_init[:count, :context].to(device)
    steps = pixels.shape[1]
    trunk, plan = world_model.trunk, world_model.plan
    head, codebook = world_model.behavior_head, world_model.ban.codebook
    with torch.no_grad():
        embed = world_model.encoder(pixels[:, :context]).to(dtype)
        post = trunk.observe(embed, action[:, :context], is_init, sample=False)
        post_feature = trunk.feature(post)
        start = (post["stoch"][:, -1], post["deter"][:, -1])
        trunk_future = trunk.feature(trunk.imagine(action[:, context:], start, sample=False))
        trunk_video = _to_uint8(world_model.decoder(torch.cat([post_feature, trunk_future], 1)))
        videos = [pixels, trunk_video]
        if plan_stream:
            state, plan_future = start, []
            for _ in range(steps - context):
                latent, _ = head.latent_behavior(plan.feature(state), codebook)
                _, state = plan.prior_step(state, latent.to(dtype), sample=False)
                plan_future.append(plan.feature(state))
            features = torch.cat([post_feature, torch.stack(plan_future, 1)], 1)
            videos.append(_to_uint8(world_model.plan_decoder(features)))
    labels = PANEL_LABELS[: len(videos)]
    rows = [tile_frames([v[i].cpu() for v in videos], labels=labels) for i in range(count)]
    return stack_rows(rows)
