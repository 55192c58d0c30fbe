"""VeoRL's two-stream world model: one container and the factories that build it.

The trunk net and the plan net are two instances of :class:`~veorl_torchrl.modules.rssm.RSSM` made by the
same factory, :func:`make_rssm`; they differ only in their driving input (real actions vs latent-behaviour
vectors). The image encoder is one object shared by both streams (paper Section 3.2: "The trunk net and plan
net share the same model parameters for the image encoder and decoder").

Reference: VeoRL paper Section 3, Eq. 2 and Figure 2.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Literal

from torch import nn

from veorl_torchrl.modules.behavior import BehaviorAbstractionNet
from veorl_torchrl.modules.encoders import ConvDecoder, ConvEncoder, MLPDecoder, MLPEncoder
from veorl_torchrl.modules.heads import BehaviorCloningHead, DiscountHead, RewardEnsemble, RewardHead
from veorl_torchrl.modules.rssm import RSSM

__all__ = ["VeoRLWorldModel", "make_rssm", "make_world_model"]


def make_rssm(
    *,
    action_dim: int,
    embed_dim: int,
    deter_dim: int = 200,
    hidden_dim: int = 200,
    stoch_dim: int = 50,
    stoch_type: Literal["gaussian", "categorical"] = "gaussian",
    num_classes: int = 32,
    min_std: float = 0.1,
) -> RSSM:
    """The one RSSM factory: ``action_dim`` is the env action size (trunk) or the code size (plan net)."""
    return RSSM(
        action_dim=action_dim,
        embed_dim=embed_dim,
        deter_dim=deter_dim,
        hidden_dim=hidden_dim,
        stoch_dim=stoch_dim,
        stoch_type=stoch_type,
        num_classes=num_classes,
        min_std=min_std,
    )


class VeoRLWorldModel(nn.Module):
    """Container of every world-model part; it holds modules, not losses or optimizers.

    Attributes:
        encoder: observation encoder shared by the trunk net and the plan net.
        ban_encoder: encoder whose embeddings the BAN quantizes (``encoder`` itself unless a separate one was
            requested, as in the reference code's ``encoder_lam``).
        ban: :class:`BehaviorAbstractionNet`.
        trunk: the action-driven RSSM.
        plan: the latent-behaviour-driven RSSM (same class as ``trunk``).
        decoder: trunk image decoder; ``plan_decoder`` is the same object unless a separate one was requested.
        reward_head (a :class:`RewardHead`, or a :class:`RewardEnsemble` whose call gives the members' mean),
        discount_head (or None), behavior_head (F_BC).
    """

    def __init__(
        self,
        *,
        encoder: nn.Module,
        ban_encoder: nn.Module,
        ban: BehaviorAbstractionNet,
        trunk: RSSM,
        plan: RSSM,
        decoder: nn.Module,
        plan_decoder: nn.Module,
        reward_head: RewardHead | RewardEnsemble,
        behavior_head: BehaviorCloningHead,
        discount_head: DiscountHead | None = None,
    ) -> None:
        super().__init__()
        if type(trunk) is not type(plan):
            raise TypeError("VeoRLWorldModel: trunk and plan must be instances of the same RSSM class.")
        self.encoder, self.ban_encoder, self.ban = encoder, ban_encoder, ban
        self.trunk, self.plan = trunk, plan
        self.decoder, self.plan_decoder = decoder, plan_decoder
        self.reward_head, self.discount_head, self.behavior_head = reward_head, discount_head, behavior_head

    @property
    def action_dim(self) -> int:
        return self.trunk.action_dim

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """Parameters by part (each parameter appears once, under the first part that holds it)."""
        seen: set[int] = set()
        groups: dict[str, list[nn.Parameter]] = {}
        for name, module in self.named_children():
            params = [p for p in module.parameters() if id(p) not in seen]
            seen.update(id(p) for p in params)
            groups[name] = params
        return groups


def make_world_model(
    *,
    action_dim: int,
    obs_type: Literal["pixels", "vector"] = "pixels",
    image_size: int = 64,
    decoder_kernels: Sequence[int] | None = None,
    in_channels: int = 3,
    obs_dim: int | None = None,
    cnn_depth: int = 32,
    encoder_kernel: int = 4,
    deter_dim: int = 200,
    hidden_dim: int = 200,
    stoch_dim: int = 50,
    stoch_type: Literal["gaussian", "categorical"] = "gaussian",
    num_classes: int = 32,
    num_codes: int = 50,
    ban_projection: Literal["identity", "mlp"] = "identity",
    code_dim: int = 8,
    ban_hidden: int = 128,
    dead_code_steps: int = 0,
    ban_input: Literal["pair", "difference"] = "pair",
    code_restart: Literal["steps", "ema"] = "steps",
    code_usage_decay: float = 0.99,
    code_usage_threshold: float = 0.05,
    code_restart_interval: int = 50,
    codebook_kmeans_init: bool = False,
    behavior_head_mode: Literal["categorical", "regression"] = "categorical",
    units: int = 400,
    reward_layers: int = 2,
    reward_ensemble: int = 1,
    discount_head: bool = False,
    discount_layers: int = 3,
    separate_ban_encoder: bool = False,
    separate_plan_decoder: bool = False,
    channels_last: bool = True,
    pixel_range: Literal["centered", "unit"] = "centered",
) -> VeoRLWorldModel:
    """Build the full two-stream world model with the paper's sizes as defaults.

    Args:
        action_dim: env action size (one-hot size for discrete actions).
        obs_type: ``"pixels"`` (conv encoder/decoder) or ``"vector"`` (MLP encoder/decoder, needs ``obs_dim``).
        image_size, in_channels, cnn_depth: conv encoder/decoder settings (64, 3, 32).
        decoder_kernels: the image decoder's transposed-conv kernels (None: the default stack for
            ``image_size``; see :func:`~veorl_torchrl.modules.encoders.check_image_size`).
        encoder_kernel: the encoder's conv kernel, stride 2: 4 (the reference code's, DreamerV2's) or 3 (one
            reading of the paper's table, "Conv3-32").
        deter_dim, hidden_dim, stoch_dim, stoch_type, num_classes: RSSM settings, shared by both streams.
        num_codes, ban_projection, code_dim, ban_hidden, dead_code_steps: BAN settings (see
            :class:`BehaviorAbstractionNet`).
        ban_input: the BAN's frame-pair input, ``"pair"`` ``[e_{t-1}, e_t]`` (paper) or ``"difference"``
            ``[e_{t-1}, e_t - e_{t-1}]`` (ours).
        code_restart, code_usage_decay, code_usage_threshold, code_restart_interval, codebook_kmeans_init: the
            codebook's restart rule and initialisation (:class:`VectorQuantizer`'s ``restart``,
            ``usage_decay``, ``usage_threshold``, ``restart_interval``, ``kmeans_init``).
        behavior_head_mode: F_BC form, ``"categorical"`` (paper) or ``"regression"`` (reference code).
        units, reward_layers: reward head width and depth (400, 2).
        reward_ensemble: number of reward heads ``N`` (1: one :class:`RewardHead`, the paper's; ``N >= 2``: a
            :class:`RewardEnsemble` of differently initialised heads, for the rollout's uncertainty penalty).
        discount_head, discount_layers: add a discount head (MineDojo) and its depth.
        separate_ban_encoder: give the BAN its own encoder (the reference code's ``encoder_lam``; the trainer
            copies it into ``encoder`` at the stage hand-over). False shares one encoder (paper).
        separate_plan_decoder: give the plan net its own decoder (reference code). False shares it (paper).
        channels_last: channels-last convs.
        pixel_range: the range of floating pixel inputs and targets: ``"centered"`` (``[-0.5, 0.5]``) or
            ``"unit"`` (``[0, 1]``, TorchRL's ``ToTensorImage``); uint8 frames are read as ``[0, 255]`` either way.
    """
    if obs_type == "pixels":
        encoder: nn.Module = ConvEncoder(
            image_size=image_size,
            in_channels=in_channels,
            depth=cnn_depth,
            kernel_size=encoder_kernel,
            channels_last=channels_last,
            pixel_range=pixel_range,
        )
    elif obs_type == "vector":
        if obs_dim is None:
            raise ValueError("make_world_model: obs_type='vector' needs obs_dim (the observation vector size).")
        encoder = MLPEncoder(obs_dim, out_features=units, hidden=units)
    else:
        raise ValueError(f"make_world_model: obs_type={obs_type!r}; expected one of ['pixels', 'vector'].")
    embed_dim = encoder.out_features
    rssm_kwargs = dict(
        embed_dim=embed_dim,
        deter_dim=deter_dim,
        hidden_dim=hidden_dim,
        stoch_dim=stoch_dim,
        stoch_type=stoch_type,
        num_classes=num_classes,
    )
    ban = BehaviorAbstractionNet(
        embed_dim=embed_dim,
        num_codes=num_codes,
        projection=ban_projection,
        code_dim=code_dim,
        hidden_dim=ban_hidden,
        inputs=ban_input,
        dead_code_steps=dead_code_steps,
        restart=code_restart,
        usage_decay=code_usage_decay,
        usage_threshold=code_usage_threshold,
        restart_interval=code_restart_interval,
        kmeans_init=codebook_kmeans_init,
    )
    trunk = make_rssm(action_dim=action_dim, **rssm_kwargs)
    plan = make_rssm(action_dim=ban.code_dim, **rssm_kwargs)
    feature_dim = trunk.feature_dim
    if obs_type == "pixels":
        decoder: nn.Module = ConvDecoder(
            feature_dim,
            image_size=image_size,
            kernel_sizes=decoder_kernels,
            out_channels=in_channels,
            depth=cnn_depth,
            channels_last=channels_last,
            pixel_range=pixel_range,
        )
    else:
        decoder = MLPDecoder(feature_dim, obs_dim, hidden=units)
    return VeoRLWorldModel(
        encoder=encoder,
        ban_encoder=copy.deepcopy(encoder) if separate_ban_encoder else encoder,
        ban=ban,
        trunk=trunk,
        plan=plan,
        decoder=decoder,
        plan_decoder=copy.deepcopy(decoder) if separate_plan_decoder else decoder,
        reward_head=_reward_head(feature_dim, reward_ensemble, hidden=units, num_layers=reward_layers),
        behavior_head=BehaviorCloningHead(
            feature_dim, num_codes=num_codes, code_dim=ban.code_dim, mode=behavior_head_mode
        ),
        discount_head=DiscountHead(feature_dim, hidden=units, num_layers=discount_layers) if discount_head else None,
    )


def _reward_head(in_features: int, heads: int, *, hidden: int, num_layers: int) -> RewardHead | RewardEnsemble:
    """One :class:`RewardHead` (``heads=1``: the state-dict keys of a model without an ensemble) or an ensemble."""
    if isinstance(heads, bool) or not isinstance(heads, int) or heads < 1:
        raise ValueError(f"make_world_model: reward_ensemble={heads!r}; expected an int >= 1 (1: one reward head).")
    if heads == 1:
        return RewardHead(in_features, hidden=hidden, num_layers=num_layers)
    return RewardEnsemble(in_features, num_heads=heads, hidden=hidden, num_layers=num_layers)
