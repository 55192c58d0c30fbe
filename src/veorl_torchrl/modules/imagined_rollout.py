"""The typed record of one imagination rollout: :class:`ImaginedRollout`, what ``TwoStreamImagination.rollout``
returns and the stage-3 losses read."""

from __future__ import annotations

from collections.abc import Mapping

from tensordict import TensorDict, TensorDictBase, tensorclass
from torch import Tensor

__all__ = ["NEXT_KEYS", "ImaginedRollout"]

# the trajectory entries whose rows s_1 .. s_H the rollout may also give as contiguous [N, H, F] stacks
NEXT_KEYS = ("feature", "plan_feature", "feature_mean", "plan_feature_mean")


@tensorclass
class ImaginedRollout:
    """One rollout from ``N`` start states, ``H`` steps: a tensorclass of batch size ``[N]``.

    Fields (``None`` where the rollout did not compute them):

    * ``trajectory`` (``TensorDict [N, H + 1]``): the states ``s_0 .. s_H`` and what was taken and predicted at each,
      the keys of ``TwoStreamImagination.out_keys`` (``stoch``, ``deter``, ``feature``, ``plan_feature``,
      ``latent``, ``latent_index``, ``action``, ``reward``, ``reward_std``, ``feature_mean``,
      ``plan_feature_mean``; see :class:`~veorl_torchrl.modules.imagination.TwoStreamImagination`). This is what
      ``forward`` returns. A fused rollout asked for ``latent_vectors=False`` leaves ``latent`` out:
      ``code_weights`` and ``latent_index`` describe it.
    * ``actor_out`` (``[N, H, P]``): the actor network's outputs at ``s_0 .. s_{H-1}`` (``LatentActor.dist_params``;
      ``P = 2 * action_dim`` or ``action_dim`` logits): ``actor.dist_from_params(actor_out)`` gives the rollout's own
      action distributions, with their graph. Kept by the fused rollout only.
    * ``code_weights`` (``[N, H + 1, K]``): the straight-through one-hot weights of the latent behaviour at every
      state (``latent = code_weights @ codebook``). Only with the codebook tables.
    * ``next_feature``, ``next_plan_feature`` (and ``next_feature_mean``, ``next_plan_feature_mean`` with
      ``intrinsic_states="mean"``), ``[N, H, F]``: the trajectory's rows ``1 .. H`` of that entry stacked on their
      own, the same values (a two-stream rollout gives them; a slice of the whole ``[N, H + 1]`` stack would cost a
      zero-filled gradient of its full size per use in the backward pass). Read them with :meth:`next_of`.
    """

    trajectory: TensorDict
    actor_out: Tensor | None = None
    code_weights: Tensor | None = None
    next_feature: Tensor | None = None
    next_plan_feature: Tensor | None = None
    next_feature_mean: Tensor | None = None
    next_plan_feature_mean: Tensor | None = None

    def next_of(self, key: str) -> Tensor:
        """``trajectory[key][:, 1:]`` (``key`` in :data:`NEXT_KEYS`), from the rollout's own stack if it gave one."""
        if key not in NEXT_KEYS:
            raise KeyError(f"ImaginedRollout.next_of: key={key!r}; expected one of {list(NEXT_KEYS)}.")
        given = getattr(self, f"next_{key}")
        return self.trajectory[key][:, 1:] if given is None else given

    @classmethod
    def of(cls, trajectory: TensorDictBase, fields: Mapping[str, Tensor | None] | None = None) -> ImaginedRollout:
        """The record of a bare trajectory ``[N, H + 1]`` (e.g. what a rollout module other than
        ``TwoStreamImagination`` returns), with the optional ``fields`` given by name (``next_feature``, ...)."""
        fields = dict(fields or {})
        unknown = sorted(set(fields) - {f"next_{k}" for k in NEXT_KEYS} - {"actor_out", "code_weights"})
        if unknown:
            raise KeyError(
                f"ImaginedRollout.of: unknown field(s) {unknown}; expected actor_out, code_weights or "
                f"{', '.join(f'next_{k}' for k in NEXT_KEYS)}."
            )
        return cls(trajectory=trajectory, **fields, batch_size=trajectory.batch_size[:1])
