"""The one recurrent state-space model (RSSM) of VeoRL; the trunk net and the plan net are two instances.

Why not ``torchrl.modules.RSSMPrior``/``RSSMPosterior``/``RSSMRollout``: VeoRL's RSSM is DreamerV2's, and
TorchRL 0.15's modules differ in every part that matters for parity: they use a plain ``GRUCell`` (DreamerV2
uses a LayerNorm GRU with update bias -1), a softplus std (DreamerV2: ``2 * sigmoid(x / 2) + 0.1``), Gaussian
latents only for V1 and a different MLP/normalisation layout for V3, and their rollouts hard-code the
``state``/``belief`` keys, which the second (plan) branch cannot share. The class here keeps TorchRL's split
into a prior step and a posterior step, and adds a sequence ``observe`` that resets at ``is_init`` and an
``imagine`` rollout. Its :class:`RSSMObserver` wrapper is a TensorDictModule with configurable keys.

Speed: inside ``observe`` only the recurrent part runs in the Python time loop. The action and embedding
halves of the input and posterior layers are applied to the whole sequence at once before the loop, and the
prior head (needed only for the KL) after it.

Reference: Hafner et al., DreamerV2 (arXiv:2010.02193); VeoRL paper Section 3.2, Eq. 2.
"""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor, nn

from veorl_torchrl.modules.gru_gates import gru_gates
from veorl_torchrl.sharding import shard_multinomial, shard_randn_like

__all__ = ["RSSM", "LayerNormGRUCell", "RSSMObserver"]


class LayerNormGRUCell(nn.Module):
    """DreamerV2's GRU cell: one Linear over ``[x, h]``, LayerNorm on the gates, update-gate bias -1.

    ``reset, cand, update = LN(W [x, h])``; ``cand = tanh(sigmoid(reset) * cand)``;
    ``u = sigmoid(update - 1)``; ``h' = u * cand + (1 - u) * h`` (:func:`~veorl_torchrl.modules.gru_gates.gru_gates`).
    """

    def __init__(self, input_size: int, hidden_size: int, *, norm: bool = True, update_bias: float = -1.0) -> None:
        super().__init__()
        self.hidden_size = hidden_size
        self.linear = nn.Linear(input_size + hidden_size, 3 * hidden_size, bias=not norm)
        self.norm = nn.LayerNorm(3 * hidden_size) if norm else nn.Identity()
        self.update_bias = update_bias

    def forward(self, x: Tensor, h: Tensor) -> Tensor:
        parts = self.norm(self.linear(torch.cat([x, h], -1)))
        return gru_gates(parts, h, self.update_bias)  # the gate arithmetic as one autograd node


class RSSM(nn.Module):
    """Recurrent state-space model with a Gaussian or a categorical stochastic state.

    State ``s_t = [z_t, h_t]``: deterministic ``h_t = GRU(h_{t-1}, ELU(W [z_{t-1}, a_{t-1}]))``, prior
    ``p(z_t | h_t)``, posterior ``q(z_t | h_t, e_t)``. The feature vector is ``cat(z_t, h_t)``.

    Args:
        action_dim: size of the driving input (env action for the trunk net, latent-behaviour vector for the
            plan net).
        embed_dim: size of the observation embedding.
        deter_dim: GRU size (200).
        hidden_dim: MLP width of the input, prior and posterior layers (200).
        stoch_dim: Gaussian: number of latent dims (50). Categorical: number of categorical variables (32).
        stoch_type: ``"gaussian"`` (DreamerV2 continuous, the Meta-World/CARLA setting) or ``"categorical"``
            (one-hot with straight-through gradients, the MineDojo setting).
        num_classes: classes per categorical variable (32); unused for Gaussian latents.
        min_std: Gaussian std floor; ``std = 2 * sigmoid(x / 2) + min_std``.
        layer_norm: LayerNorm in the GRU cell (True, as DreamerV2).

    Examples:
        >>> rssm = RSSM(action_dim=4, embed_dim=1024)
        >>> out = rssm.observe(torch.randn(2, 5, 1024), torch.randn(2, 5, 4))
        >>> out["deter"].shape, rssm.feature(out).shape
        (torch.Size([2, 5, 200]), torch.Size([2, 5, 250]))
    """

    def __init__(
        self,
        *,
        action_dim: int,
        embed_dim: int,
        deter_dim: int = 200,
        hidden_dim: int = 200,
        stoch_dim: int = 50,
        stoch_type: Literal["gaussian", "categorical"] = "gaussian",
        num_classes: int = 32,
        min_std: float = 0.1,
        layer_norm: bool = True,
    ) -> None:
        super().__init__()
        if stoch_type not in ("gaussian", "categorical"):
            raise ValueError(f"RSSM: stoch_type={stoch_type!r}; expected one of ['categorical', 'gaussian'].")
        for name, value in (("action_dim", action_dim), ("embed_dim", embed_dim), ("deter_dim", deter_dim)):
            if value < 1:
                raise ValueError(f"RSSM: {name}={value}; expected a positive size.")
        self.action_dim, self.embed_dim = action_dim, embed_dim
        self.deter_dim, self.stoch_type, self.min_std = deter_dim, stoch_type, min_std
        self.num_vars = stoch_dim
        self.num_classes = num_classes if stoch_type == "categorical" else 1
        self.stoch_size = stoch_dim * self.num_classes  # flattened size of z
        stats = 2 * stoch_dim if stoch_type == "gaussian" else stoch_dim * num_classes
        # input layer on [z, a], split so the action half runs on the whole sequence at once
        self.input_stoch = nn.Linear(self.stoch_size, hidden_dim)
        self.input_action = nn.Linear(action_dim, hidden_dim, bias=False)
        self.cell = LayerNormGRUCell(hidden_dim, deter_dim, norm=layer_norm)
        self.prior_net = nn.Sequential(
            nn.Linear(deter_dim, hidden_dim), nn.ELU(inplace=True), nn.Linear(hidden_dim, stats)
        )
        # posterior layer on [h, e], split the same way
        self.post_deter = nn.Linear(deter_dim, hidden_dim)
        self.post_embed = nn.Linear(embed_dim, hidden_dim, bias=False)
        self.post_out = nn.Linear(hidden_dim, stats)

    @property
    def feature_dim(self) -> int:
        return self.stoch_size + self.deter_dim

    @property
    def stat_keys(self) -> tuple[str, ...]:
        return ("loc", "scale") if self.stoch_type == "gaussian" else ("logits",)

    def initial_state(self, batch_shape: tuple[int, ...], *, device=None, dtype=None) -> tuple[Tensor, Tensor]:
        """Zero ``(stoch, deter)`` of shape ``[*batch_shape, stoch_size]`` and ``[*batch_shape, deter_dim]``."""
        stoch = torch.zeros(*batch_shape, self.stoch_size, device=device, dtype=dtype)
        return stoch, torch.zeros(*batch_shape, self.deter_dim, device=device, dtype=dtype)

    @staticmethod
    def feature(state: TensorDictBase | tuple[Tensor, Tensor]) -> Tensor:
        """Model features ``cat(stoch, deter)`` from a TensorDict with those keys or a ``(stoch, deter)`` pair."""
        if isinstance(state, TensorDictBase):
            return torch.cat([state["stoch"], state["deter"]], -1)
        return torch.cat(state, -1)

    def _stats(self, x: Tensor) -> tuple[Tensor, ...]:
        if self.stoch_type == "gaussian":
            loc, raw = x.chunk(2, -1)
            return loc, 2.0 * torch.sigmoid(raw / 2.0) + self.min_std
        return (x.unflatten(-1, (self.num_vars, self.num_classes)),)

    def mean_stoch(self, stats: tuple[Tensor, ...]) -> Tensor:
        """The mean of ``z`` under ``stats``, flattened like a sample: the Gaussian's ``loc``, the categoricals'
        probabilities. Deterministic and differentiable (no straight-through one-hot)."""
        if self.stoch_type == "gaussian":
            return stats[0]
        logits = stats[0]
        return logits.float().softmax(-1).flatten(-2).to(logits.dtype)

    def sample(self, stats: tuple[Tensor, ...], *, sample: bool = True) -> Tensor:
        """Draw (``sample=True``, reparameterised / straight-through) or take the mode of ``z``, flattened."""
        if self.stoch_type == "gaussian":
            loc, scale = stats
            return loc + scale * shard_randn_like(scale) if sample else loc  # sharded: the global batch's draw
        logits = stats[0]
        probs = logits.float().softmax(-1)
        if sample:
            index = shard_multinomial(probs.reshape(-1, self.num_classes)).reshape(probs.shape[:-1])
        else:
            index = probs.argmax(-1)
        one_hot = nn.functional.one_hot(index, self.num_classes).to(probs.dtype)
        return (one_hot + (probs - probs.detach())).to(logits.dtype).flatten(-2)

    def prior_stats(self, deter: Tensor) -> tuple[Tensor, ...]:
        """Prior ``p(z_t | h_t)`` statistics; works on any leading dims."""
        return self._stats(self.prior_net(deter))

    def _check_action(self, action: Tensor) -> None:
        if action.shape[-1] != self.action_dim:
            raise ValueError(
                f"RSSM: expected actions of size {self.action_dim} in the last dim, got shape "
                f"{tuple(action.shape)}; build the RSSM with action_dim={action.shape[-1]} or fix the data."
            )

    def _check_embed(self, embed: Tensor) -> None:
        if embed.shape[-1] != self.embed_dim:
            raise ValueError(
                f"RSSM: expected embeddings of size {self.embed_dim} in the last dim, got shape {tuple(embed.shape)}."
            )

    def recurrent(self, stoch: Tensor, deter: Tensor, action_proj: Tensor) -> Tensor:
        """One deterministic step ``h_t = GRU(h_{t-1}, ELU(W_z z_{t-1} + action_proj))`` from the input layer's
        action half ``action_proj = input_action(a_{t-1})`` (``[*, hidden_dim]``), for a caller that projects the
        actions itself (:meth:`observe` projects a whole sequence at once; the codebook-table rollout,
        :mod:`~veorl_torchrl.modules.codebook_tables`, gathers the projection of a code from a table)."""
        x = nn.functional.elu(self.input_stoch(stoch) + action_proj, inplace=True)
        return self.cell(x, deter)

    def _recurrent(self, stoch: Tensor, deter: Tensor, action_proj: Tensor) -> Tensor:
        """:meth:`recurrent` under its former private name: :meth:`observe` calls it by this name (a test records
        those calls here). Override :meth:`recurrent`, not this."""
        return self.recurrent(stoch, deter, action_proj)

    def prior_step(
        self, state: tuple[Tensor, Tensor], action: Tensor, *, sample: bool = True
    ) -> tuple[tuple[Tensor, ...], tuple[Tensor, Tensor]]:
        """One imagination step ``(z_{t-1}, h_{t-1}), a_{t-1} -> p(z_t | h_t), (z_t, h_t)``."""
        self._check_action(action)
        stoch, deter = state
        deter = self.recurrent(stoch, deter, self.input_action(action))
        stats = self.prior_stats(deter)
        return stats, (self.sample(stats, sample=sample), deter)

    def posterior_step(self, deter: Tensor, embed: Tensor, *, sample: bool = True) -> tuple[tuple[Tensor, ...], Tensor]:
        """Posterior ``q(z_t | h_t, e_t)``: returns its statistics and a sample of ``z_t``."""
        self._check_embed(embed)
        stats = self._stats(
            self.post_out(nn.functional.elu(self.post_deter(deter) + self.post_embed(embed), inplace=True))
        )
        return stats, self.sample(stats, sample=sample)

    def observe(
        self,
        embed: Tensor,
        action: Tensor,
        is_init: Tensor | None = None,
        state: tuple[Tensor, Tensor] | None = None,
        *,
        sample: bool = True,
    ) -> TensorDict:
        """Filter a sequence of observations.

        Row ``t`` holds the embedding ``e_t`` of frame ``o_t`` and the action ``a_{t-1}`` that led to it
        (zero at an episode start), as in the DreamerV2 data layout. Where ``is_init[..., t]`` is true the
        state is reset to zero before step ``t`` (slice and episode starts).

        Args:
            embed: ``[B, T, embed_dim]``.
            action: ``[B, T, action_dim]``.
            is_init: boolean ``[B, T]`` or ``[B, T, 1]``; None resets only at ``t = 0`` (when no ``state``).
            state: optional ``(stoch, deter)`` of shape ``[B, *]`` to start from (else zeros).
            sample: sample the posterior (True) or take its mode.

        Returns:
            TensorDict ``[B, T]`` with ``stoch`` (posterior sample), ``deter``, ``prior_<stat>`` and
            ``post_<stat>`` (``loc``/``scale`` or ``logits``).
        """
        self._check_embed(embed)
        self._check_action(action)
        if embed.shape[:2] != action.shape[:2] or embed.dim() != 3:
            raise ValueError(
                f"RSSM.observe: embed {tuple(embed.shape)} and action {tuple(action.shape)} must be "
                "[batch, time, size] with the same batch and time."
            )
        batch, steps = embed.shape[:2]
        if state is None:
            state = self.initial_state((batch,), device=embed.device, dtype=embed.dtype)
        reset = None
        if is_init is not None:
            reset = is_init.reshape(batch, steps, 1).to(torch.bool)
        stoch, deter = state
        action_proj = self.input_action(action)
        embed_proj = self.post_embed(embed)
        deters, stochs, posts = [], [], []
        for t in range(steps):
            if reset is not None:
                keep = (~reset[:, t]).to(deter.dtype)
                stoch, deter = stoch * keep, deter * keep
            deter = self._recurrent(stoch, deter, action_proj[:, t])
            stats = self._stats(
                self.post_out(nn.functional.elu(self.post_deter(deter) + embed_proj[:, t], inplace=True))
            )
            stoch = self.sample(stats, sample=sample)
            deters.append(deter)
            stochs.append(stoch)
            posts.append(stats)
        deter_seq = torch.stack(deters, 1)
        out = {"deter": deter_seq, "stoch": torch.stack(stochs, 1)}
        for i, name in enumerate(self.stat_keys):
            out[f"post_{name}"] = torch.stack([p[i] for p in posts], 1)
        for name, value in zip(self.stat_keys, self.prior_stats(deter_seq), strict=True):
            out[f"prior_{name}"] = value
        return TensorDict(out, batch_size=[batch, steps])

    def imagine(self, action: Tensor, state: tuple[Tensor, Tensor], *, sample: bool = True) -> TensorDict:
        """Open-loop prior rollout from ``state`` under a given action sequence ``[B, T, action_dim]``.

        Returns a TensorDict ``[B, T]`` with ``stoch``, ``deter`` and ``prior_<stat>``.
        """
        self._check_action(action)
        stochs, deters, priors = [], [], []
        for t in range(action.shape[1]):
            stats, state = self.prior_step(state, action[:, t], sample=sample)
            stochs.append(state[0])
            deters.append(state[1])
            priors.append(stats)
        out = {"stoch": torch.stack(stochs, 1), "deter": torch.stack(deters, 1)}
        for i, name in enumerate(self.stat_keys):
            out[f"prior_{name}"] = torch.stack([p[i] for p in priors], 1)
        return TensorDict(out, batch_size=list(action.shape[:2]))

    @staticmethod
    def stats_from(td: TensorDictBase, which: Literal["prior", "post"], stat_keys: tuple[str, ...]) -> tuple:
        """Read ``(loc, scale)`` or ``(logits,)`` of the prior or posterior back from an ``observe`` output."""
        return tuple(td[f"{which}_{name}"] for name in stat_keys)


class RSSMObserver(TensorDictModuleBase):
    """TensorDictModule that runs :meth:`RSSM.observe` with configurable keys.

    Reads ``embed_key`` ``[B, T, E]``, ``action_key`` ``[B, T, A]`` and (optionally) ``is_init_key``, and
    writes the ``observe`` outputs under ``out_prefix`` (a sub-TensorDict, e.g. ``"trunk"`` or ``"plan"``),
    so the trunk net and the plan net can write into the same TensorDict without clashing. The actions are cast to
    the RSSM's parameter dtype (float32 data drives a float64 or bf16 model).

    Examples:
        >>> obs = RSSMObserver(RSSM(action_dim=2, embed_dim=8), action_key="latent_behavior", out_prefix="plan")
        >>> td = TensorDict(embed=torch.randn(3, 4, 8), latent_behavior=torch.randn(3, 4, 2), batch_size=[3, 4])
        >>> obs(td)["plan", "deter"].shape
        torch.Size([3, 4, 200])
    """

    def __init__(
        self,
        rssm: RSSM,
        *,
        embed_key: NestedKey = "embed",
        action_key: NestedKey = "action",
        is_init_key: NestedKey | None = "is_init",
        out_prefix: NestedKey = "rssm",
    ) -> None:
        super().__init__()
        self.rssm = rssm
        self.embed_key, self.action_key, self.is_init_key = embed_key, action_key, is_init_key
        self.out_prefix = out_prefix
        self.in_keys = [embed_key, action_key] + ([is_init_key] if is_init_key is not None else [])
        prefix = out_prefix if isinstance(out_prefix, tuple) else (out_prefix,)
        names = ["stoch", "deter"] + [f"{w}_{s}" for w in ("post", "prior") for s in rssm.stat_keys]
        self.out_keys = [(*prefix, n) for n in names]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        is_init = tensordict.get(self.is_init_key, None) if self.is_init_key is not None else None
        action = tensordict.get(self.action_key).to(self.rssm.input_action.weight.dtype)  # float32 data, any model
        out = self.rssm.observe(tensordict.get(self.embed_key), action, is_init)
        tensordict.set(self.out_prefix, out)
        return tensordict
