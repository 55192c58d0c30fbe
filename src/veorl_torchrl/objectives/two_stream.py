"""Stage-2 loss: trunk net + plan net on shortcut-refined target and source sequences + F_BC + MMD.

Algorithm 1, lines 8-12 of the paper, as one TorchRL loss whose ``loss_*`` terms sum to the update's loss.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from veorl_torchrl.data import keys
from veorl_torchrl.modules.world_model import VeoRLWorldModel
from veorl_torchrl.objectives.functional import embedding_stats
from veorl_torchrl.objectives.keyed_loss import KeyedLoss
from veorl_torchrl.objectives.loss_terms import scaled_terms
from veorl_torchrl.objectives.mmd import _KINDS, MMDKind, mmd
from veorl_torchrl.objectives.plan_net import PlanNetLoss
from veorl_torchrl.objectives.trunk import TrunkLoss

__all__ = ["TwoStreamWorldModelLoss"]

_MMD_FORMS = ("shortcut", "none")


class TwoStreamWorldModelLoss(KeyedLoss):
    """:class:`TrunkLoss` on target sequences + :class:`PlanNetLoss` on refined windows + MMD.

    The MMD term (``mmd_form="shortcut"``, this class's default) compares the encoder's embeddings of the real
    (unpadded) source shortcut frames with those of the target trunk frames. The paper's Algorithm 1 has MMD
    only in the BAN stage (``mmd_form="none"``, the training config's default); the reference code has it here
    too, over the zero-padded shortcut frames of both domains (padding biases the means, so that form is not
    offered). It needs source data; it is skipped when ``mmd_weight`` is 0, ``mmd_form`` is ``"none"`` or
    ``use_source`` is False.

    Args:
        world_model: the :class:`~veorl_torchrl.modules.world_model.VeoRLWorldModel`.
        mmd_weight: 5.0 (the reference code's); mmd_kind: ``"linear"``, ``"kernel"``, ``"linear_normalized"`` or
            ``"kernel_normalized"`` (see :func:`~veorl_torchrl.objectives.mmd.mmd`).
        mmd_form: ``"shortcut"`` (MMD in this stage, as above) or ``"none"`` (no MMD in this stage: the paper).
        use_source: train the plan net on source clips (True).
        trunk_kwargs: keyword arguments of :class:`TrunkLoss` (KL settings, weights).
        plan_kwargs: keyword arguments of :class:`PlanNetLoss` (form, length caps, KL settings, flags).

    Returns the two losses' outputs (with the trunk's encoder-health ``embed_var`` and ``embed_norm``), plus
    ``source_embed_var`` and ``source_embed_norm`` of the kept source shortcut frames when the plan net reads
    source clips, and ``loss_mmd`` / ``mmd`` with the stage-2 MMD; ``out_keys`` lists them.

    Keys: the union of :class:`TrunkLoss`'s fields (``pixels``, ``action``, ``reward``, ``is_init``,
    ``discount``) and :class:`PlanNetLoss`'s (``target_pixels``, ``source_pixels``, the optional cached
    ``target_labels`` / ``source_labels``); ``set_keys`` forwards each
    to the loss that reads it.
    """

    @dataclass
    class _AcceptedKeys:
        pixels: NestedKey = (keys.TARGET, keys.PIXELS)
        action: NestedKey = (keys.TARGET, keys.ACTION)
        reward: NestedKey = (keys.TARGET, keys.REWARD)
        is_init: NestedKey = (keys.TARGET, keys.IS_INIT)
        discount: NestedKey = (keys.TARGET, keys.DISCOUNT)
        target_pixels: NestedKey = (keys.TARGET_WINDOW, keys.PIXELS)
        source_pixels: NestedKey = (keys.SOURCE, keys.PIXELS)
        target_is_init: NestedKey = (keys.TARGET_WINDOW, keys.IS_INIT)
        source_is_init: NestedKey = (keys.SOURCE, keys.IS_INIT)
        target_labels: NestedKey = (keys.TARGET_WINDOW, keys.BAN_LABEL)
        source_labels: NestedKey = (keys.SOURCE, keys.BAN_LABEL)

    default_keys = _AcceptedKeys

    def __init__(
        self,
        world_model: VeoRLWorldModel,
        *,
        mmd_weight: float = 5.0,
        mmd_kind: MMDKind = "linear",
        mmd_form: Literal["shortcut", "none"] = "shortcut",
        use_source: bool = True,
        trunk_kwargs: dict | None = None,
        plan_kwargs: dict | None = None,
    ) -> None:
        if mmd_kind not in _KINDS:
            raise ValueError(f"TwoStreamWorldModelLoss: mmd_kind={mmd_kind!r}; expected one of {sorted(_KINDS)}.")
        if mmd_form not in _MMD_FORMS:
            raise ValueError(
                f"TwoStreamWorldModelLoss: mmd_form={mmd_form!r}; expected one of {list(_MMD_FORMS)} ('none': MMD "
                "in the BAN stage only, as the paper's Algorithm 1)."
            )
        super().__init__()
        self.world_model = world_model
        self.trunk_loss = TrunkLoss(world_model, **(trunk_kwargs or {}))
        self.plan_loss = PlanNetLoss(world_model, use_source=use_source, **(plan_kwargs or {}))
        self.mmd_weight, self.mmd_kind, self.mmd_form, self.use_source = mmd_weight, mmd_kind, mmd_form, use_source
        self._set_in_keys()

    def _set_in_keys(self) -> None:
        if getattr(self, "trunk_loss", None) is None:
            return super()._set_in_keys()
        self.in_keys = list(dict.fromkeys(self.trunk_loss.in_keys + self.plan_loss.in_keys))
        self.out_keys = self._declared_out_keys()

    def _declared_out_keys(self) -> list[str]:
        """What :meth:`forward` returns: the trunk's and the plan net's entries, the source embeddings' health, MMD."""
        out = list(self.trunk_loss.out_keys) + list(self.plan_loss.out_keys)
        if self.use_source:  # the plan net reads source clips (whose kept frames MMD compares)
            out += ["source_embed_var", "source_embed_norm"]
            out += ["loss_mmd", "mmd"] if self.mmd_form != "none" and self.mmd_weight > 0 else []
        return out

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        if getattr(self, "trunk_loss", None) is None:
            return
        for loss in (self.trunk_loss, self.plan_loss):
            fields = {f.name for f in dataclasses.fields(loss.tensor_keys)}
            mine = {k: getattr(self.tensor_keys, k) for k in kwargs if k in fields}
            if mine:
                loss.set_keys(**mine)
        self._set_in_keys()

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        out, target_embed, _ = self.trunk_loss.terms(tensordict)
        plan_out, source_embed = self.plan_loss.terms(tensordict)
        out.update(plan_out)
        if source_embed is not None:  # the trunk's target embed_var / embed_norm are in out already
            out["source_embed_var"], out["source_embed_norm"] = embedding_stats(source_embed)
        if self.mmd_form != "none" and self.mmd_weight > 0 and source_embed is not None:
            value = mmd(source_embed, target_embed, self.mmd_kind)
            out.update(scaled_terms({"mmd": value}, {"mmd": self.mmd_weight}, owner=type(self).__name__))
            out["mmd"] = value.detach()
        return out
