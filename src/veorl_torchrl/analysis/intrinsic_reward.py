"""How much the intrinsic reward depends on the action: variance across actions against sampling noise.

VeoRL's intrinsic reward (paper Section 3.3) is ``r_bar = -||s' - s_bar'||_2`` between the trunk net's next state
``s' = Trunk(s, a)`` and the plan net's prediction ``s_bar' = Plan(s, a_bar)`` with ``a_bar = quantize(F_BC(s))``
(the rerooted plan stream of :class:`~veorl_torchrl.modules.imagination.TwoStreamImagination`). Only ``s'``
depends on the action. For each start state and each of a fixed set of candidate actions,
:func:`intrinsic_action_dependence` takes that one imagined step and splits the variation of ``r_bar`` into

* the *action signal*: the variance across actions of the per-action mean ``r_bar``;
* the *sampling noise*: the variance across independent draws of the stochastic states at one ``(s, a)``,
  averaged over the actions;

with ``reduce="sample"`` on sampled states (what the rollout does with ``sample=True``) and ``reduce="mean"`` on
the prior means (the Gaussian prior's ``loc``, the categorical prior's probabilities; no noise at all).
:func:`plot_intrinsic_action_dependence` draws the per-action rewards of several such results side by side.

Example (``world_model`` a trained :class:`~veorl_torchrl.modules.world_model.VeoRLWorldModel`, ``post`` the trunk
posteriors of a target batch, e.g. ``world_model.trunk.observe(...)``)::

    starts = post[:, -1].select("stoch", "deter")  # [N] trunk states
    low, high = -1.0, 1.0  # the action bounds
    g = torch.Generator().manual_seed(0)
    actions = low + (high - low) * torch.rand(8, world_model.trunk.action_dim, generator=g)
    results = {
        "sampled": intrinsic_action_dependence(world_model, starts, actions=actions, generator=g),
        "prior means": intrinsic_action_dependence(world_model, starts, actions=actions, reduce="mean"),
    }
    print({name: r.summary() for name, r in results.items()})
    plot_intrinsic_action_dependence(results, "intrinsic_action_dependence.png")

For discrete actions pass all one-hot actions, ``torch.eye(action_dim)``.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from tensordict import TensorDictBase
from torch import Tensor

from veorl_torchrl.modules.imagination import check_plan_steps_from_trunk
from veorl_torchrl.modules.rssm import RSSM
from veorl_torchrl.modules.world_model import VeoRLWorldModel
from veorl_torchrl.objectives.functional import feature_distance

__all__ = ["IntrinsicActionDependence", "intrinsic_action_dependence", "plot_intrinsic_action_dependence"]

Reduce = Literal["sample", "mean"]


@dataclass(frozen=True)
class IntrinsicActionDependence:
    """The result of :func:`intrinsic_action_dependence` for ``N`` start states, ``A`` actions, ``S`` draws.

    Attributes:
        reduce: ``"sample"`` or ``"mean"``.
        samples: draws per ``(s, a)``: ``S`` (1 for ``reduce="mean"``).
        intrinsic: ``r_bar`` per start, action and draw, ``[N, A, S]``.
        task_reward: the reward head's ``r_hat(s')`` on the same trunk states, ``[N, A, S]``.
        action_variance: the action signal per start, ``[N]``: the unbiased variance across actions of the
            per-action mean ``r_bar``. Sampling noise adds ``sample_variance / S`` to it in expectation, so a reward
            that ignores the action gives a ratio near ``1 / S``.
        sample_variance: the sampling noise per start, ``[N]``: the unbiased variance across the ``S`` draws at
            one ``(s, a)``, averaged over the actions (exactly 0 for ``reduce="mean"``).
        signal_to_noise: ``action_variance / sample_variance`` per start, ``[N]`` (``inf`` where there is no
            noise but a signal, ``nan`` where there is neither).
        mean_intrinsic: the mean ``r_bar`` per start, ``[N]``.
        task_action_std: the spread of the task reward across actions per start, ``[N]``: the standard deviation
            (unbiased) of the per-action mean ``r_hat(s')``; compare with ``sqrt(action_variance)``.
    """

    reduce: str
    samples: int
    intrinsic: Tensor
    task_reward: Tensor
    action_variance: Tensor
    sample_variance: Tensor
    signal_to_noise: Tensor
    mean_intrinsic: Tensor
    task_action_std: Tensor

    def summary(self) -> dict[str, float | int | str]:
        """Plain numbers over all start states (JSON-ready but for ``inf``/``nan``): the mean action signal and
        sampling noise, their ratio (of the means), ``action_variance_beyond_noise`` (the action signal less the
        ``sample_variance / S`` that noise alone adds to it: an unbiased estimate of the variance of the true
        per-action means, near 0 or below for a reward that ignores the action), the mean ``r_bar``, the mean
        spreads across actions of ``r_bar`` (``intrinsic_action_std``, the root of the action signal) and of the
        task reward."""
        signal = float(self.action_variance.mean())
        noise = float(self.sample_variance.mean())
        return {
            "reduce": self.reduce,
            "starts": int(self.intrinsic.shape[0]),
            "actions": int(self.intrinsic.shape[1]),
            "samples": self.samples,
            "action_variance": signal,
            "sample_variance": noise,
            "signal_to_noise": _ratio(signal, noise),
            "action_variance_beyond_noise": signal - noise / self.samples,
            "mean_intrinsic": float(self.mean_intrinsic.mean()),
            "intrinsic_action_std": float(self.action_variance.sqrt().mean()),
            "task_action_std": float(self.task_action_std.mean()),
        }


def _ratio(signal: float, noise: float) -> float:
    if noise > 0:
        return signal / noise
    return math.inf if signal > 0 else math.nan


def _check(world_model: VeoRLWorldModel, starts: TensorDictBase, actions: Tensor, samples: int, reduce: str) -> None:
    name = "intrinsic_action_dependence"
    if reduce not in ("sample", "mean"):
        raise ValueError(f"{name}: reduce={reduce!r}; expected 'sample' (sampled states) or 'mean' (prior means).")
    if reduce == "sample" and (not isinstance(samples, int) or samples < 2):
        raise ValueError(
            f"{name}: samples={samples!r}; the sampling noise is a variance across draws, pass samples >= 2."
        )
    check_plan_steps_from_trunk(world_model, name)
    trunk = world_model.trunk
    if not isinstance(starts, TensorDictBase) or not {"stoch", "deter"} <= set(starts.keys()):
        raise ValueError(
            f"{name}: starts={type(starts).__name__}; expected a TensorDict of trunk states with 'stoch' and 'deter' "
            "entries (e.g. the trunk posteriors of a batch, .select('stoch', 'deter'))."
        )
    stoch, deter = starts["stoch"], starts["deter"]
    if stoch.shape[-1] != trunk.stoch_size or deter.shape[-1] != trunk.deter_dim:
        raise ValueError(
            f"{name}: starts has stoch {tuple(stoch.shape)} and deter {tuple(deter.shape)}; expected last dims "
            f"{trunk.stoch_size} and {trunk.deter_dim} (the trunk's state sizes): pass trunk states of this model."
        )
    if starts.batch_size.numel() == 0 or stoch.shape[:-1].numel() == 0:
        raise ValueError(f"{name}: starts has batch size {tuple(starts.batch_size)}; pass at least one start state.")
    if not isinstance(actions, Tensor) or actions.dim() != 2 or actions.shape[-1] != trunk.action_dim:
        shape = tuple(actions.shape) if isinstance(actions, Tensor) else type(actions).__name__
        raise ValueError(
            f"{name}: actions has shape {shape}; expected [A, {trunk.action_dim}] (A candidate actions of the "
            f"trunk's action size {trunk.action_dim}, e.g. random actions in the bounds or torch.eye(action_dim))."
        )
    if actions.shape[0] < 2:
        raise ValueError(
            f"{name}: actions has shape {tuple(actions.shape)}; a variance across actions needs A >= 2: pass more."
        )


def _stoch(rssm: RSSM, stats: tuple[Tensor, ...], sample: bool) -> Tensor:
    """A sample of ``z`` (``RSSM.sample``; independent where ``stats`` are expanded) or the prior mean
    (``RSSM.mean_stoch``: the Gaussian's ``loc``, the categorical's probabilities, flattened)."""
    return rssm.sample(stats) if sample else rssm.mean_stoch(stats)


@contextlib.contextmanager
def _rng(generator: torch.Generator | None, device: torch.device):
    """The global generator, or, with ``generator``, a forked global state seeded from it (restored after)."""
    if generator is None:
        yield
        return
    seed = int(torch.randint(2**62, (1,), generator=generator, device=generator.device))
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(seed)
        yield


def intrinsic_action_dependence(
    world_model: VeoRLWorldModel,
    starts: TensorDictBase,
    *,
    actions: Tensor,
    samples: int = 8,
    reduce: Reduce = "sample",
    generator: torch.Generator | None = None,
) -> IntrinsicActionDependence:
    """The intrinsic reward of one imagined step from each start state under each candidate action.

    For each start ``s`` (trunk state) and action ``a``: ``a_bar = quantize(F_BC(feature(s)))``, the plan step
    ``s_bar' = Plan.prior_step(s, a_bar)``, the trunk step ``s' = Trunk.prior_step(s, a)`` and
    ``r_bar = -||feature(s') - feature(s_bar')||_2``, as one step of the rerooted rollout.

    Args:
        world_model: a :class:`~veorl_torchrl.modules.world_model.VeoRLWorldModel` (left as it is: no grad, no
            parameter or mode changed).
        starts: TensorDict of trunk states with ``stoch`` and ``deter``, any batch shape (flattened to ``[N]``).
        actions: ``[A, action_dim]`` candidate actions, ``A >= 2``.
        samples: with ``reduce="sample"``, independent draws of the trunk and plan states per ``(s, a)`` (>= 2).
        reduce: ``"sample"``: sampled stochastic states, the rollout's form; ``"mean"``: the prior means
            (deterministic, ``samples`` unused).
        generator: seeds the draws (the global generator's state is then left as it was); None draws from the
            global generator.

    Returns:
        An :class:`IntrinsicActionDependence`: per start the action variance (signal), the sampling variance
        (noise), their ratio, the mean ``r_bar`` and the task reward's spread across actions.
    """
    _check(world_model, starts, actions, samples, reduce)
    trunk, plan = world_model.trunk, world_model.plan
    stoch = starts["stoch"].reshape(-1, trunk.stoch_size)
    deter = starts["deter"].reshape(-1, trunk.deter_dim)
    n, a = stoch.shape[0], actions.shape[0]
    with torch.no_grad(), _rng(generator, stoch.device):
        latent, _ = world_model.behavior_head.latent_behavior(trunk.feature((stoch, deter)), world_model.ban.codebook)
        plan_stats, (_, plan_deter) = plan.prior_step((stoch, deter), latent, sample=False)  # [N]
        trunk_stats, (_, trunk_deter) = trunk.prior_step(
            (stoch.repeat_interleave(a, 0), deter.repeat_interleave(a, 0)),
            actions.to(stoch).repeat(n, 1),  # row i * A + j: start i, action j
            sample=False,
        )
        draws = samples if reduce == "sample" else 1
        trunk_stats = tuple(s.unflatten(0, (n, a)).unsqueeze(2) for s in trunk_stats)  # [N, A, 1, ...]
        plan_stats = tuple(s.reshape(n, 1, 1, *s.shape[1:]) for s in plan_stats)  # [N, 1, 1, ...]
        trunk_stats, plan_stats = (
            tuple(s.expand(n, a, draws, *s.shape[3:]) for s in stats) for stats in (trunk_stats, plan_stats)
        )  # [N, A, S, ...]: independent draws per (s, a)
        shape = (n, a, draws, trunk.deter_dim)
        trunk_z, plan_z = _stoch(trunk, trunk_stats, reduce == "sample"), _stoch(plan, plan_stats, reduce == "sample")
        trunk_feature = trunk.feature((trunk_z, trunk_deter.reshape(n, a, 1, -1).expand(shape)))
        plan_feature = plan.feature((plan_z, plan_deter.reshape(n, 1, 1, -1).expand(shape)))
        intrinsic = -feature_distance(trunk_feature, plan_feature)  # [N, A, S]
        task = world_model.reward_head(trunk_feature)
    intrinsic, task = intrinsic.float(), task.float()
    action_variance = intrinsic.mean(2).var(1)
    sample_variance = intrinsic.var(2).mean(1) if draws > 1 else torch.zeros_like(action_variance)
    return IntrinsicActionDependence(
        reduce=reduce,
        samples=draws,
        intrinsic=intrinsic,
        task_reward=task,
        action_variance=action_variance,
        sample_variance=sample_variance,
        signal_to_noise=action_variance / sample_variance,
        mean_intrinsic=intrinsic.mean((1, 2)),
        task_action_std=task.mean(2).std(1),
    )


def _panel(ax, values: np.ndarray, ylabel: str, title: str) -> None:
    """Per start (x) the per-action means of ``values [N, A, S]`` (dots) with their sampling spread (bars)."""
    n, a = values.shape[:2]
    offsets = np.linspace(-0.3, 0.3, a) if a > 1 else np.zeros(1)
    means, spread = values.mean(2), values.std(2, ddof=1) if values.shape[2] > 1 else np.zeros(values.shape[:2])
    for j in range(a):
        ax.errorbar(np.arange(n) + offsets[j], means[:, j], yerr=spread[:, j], fmt="o", ms=3, lw=0.8, capsize=0)
    ax.set_xticks(np.arange(n))
    ax.set_xlabel("start state (dots: actions; bars: +-1 std across draws)")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize="small")


def plot_intrinsic_action_dependence(
    results: dict[str, IntrinsicActionDependence], path: str | Path, *, max_starts: int = 16
) -> Path:
    """One row per named result: ``r_bar`` per start and action with its spread across draws, and the task reward
    ``r_hat(s')`` on the same states for scale; the signal / noise numbers in the titles. Shows the first
    ``max_starts`` start states (the numbers are over all). Saves a PNG to ``path`` and returns it."""
    from matplotlib.figure import Figure

    from veorl_torchrl.trainers.report import save_figure

    if not results:
        raise ValueError("plot_intrinsic_action_dependence: results={}; pass at least one named result.")
    shown = min(max_starts, max(r.intrinsic.shape[0] for r in results.values()))
    fig = Figure(figsize=(max(10, 0.9 * shown + 4), 3.6 * len(results)), layout="constrained")
    axes = fig.subplots(len(results), 2, squeeze=False, width_ratios=[3, 2])
    for (name, result), (left, right) in zip(results.items(), axes, strict=True):
        s = result.summary()
        _panel(
            left,
            result.intrinsic[:shown].numpy(),
            "intrinsic reward r_bar",
            f"{name} ({s['reduce']}, {s['samples']} draws): action var {s['action_variance']:.3g}, "
            f"sample var {s['sample_variance']:.3g}, signal/noise {s['signal_to_noise']:.3g}"
            + (f" (noise alone: ~{1 / s['samples']:.3g})" if s["samples"] > 1 else "")
            + f", beyond noise {s['action_variance_beyond_noise']:.3g}, "
            f"mean r_bar {s['mean_intrinsic']:.3g}",
        )
        _panel(
            right,
            result.task_reward[:shown].numpy(),
            "task reward r_hat(s')",
            f"{name}: std across actions: r_bar {s['intrinsic_action_std']:.3g}, task {s['task_action_std']:.3g}",
        )
    return save_figure(fig, path)
