"""BAN labels of the whole target dataset and source set, computed once when the world-model stage starts.

Without it the plan-net loss labels every sampled window with the BAN on each update
(:func:`~veorl_torchrl.objectives.plan_net.label_window`): an encoder pass over the window's prefix, and, with the
paper's shared encoder, labels that drift as the encoder keeps training under the frozen codebook (the codes
come to track the state, not the behaviour). :class:`BanLabelCache` labels every transition of the caches once,
with the BAN as the BAN stage left it, and attaches the labels to each sampled slice (``ban_label``, row ``t``
holding the code of the transition ``o_{t-1} -> o_t``, ``-1`` at episode starts), which
:class:`~veorl_torchrl.objectives.plan_net.PlanNetLoss` then reads instead of labelling.

The labels are part of the checkpoint (:meth:`state_dict`), so a resumed run uses the very labels of the
straight run even when the encoder has moved since.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from tensordict import TensorDictBase
from torch import Tensor

from veorl_torchrl.data import keys
from veorl_torchrl.modules.world_model import VeoRLWorldModel

__all__ = ["BanLabelCache", "NO_LABEL", "frame_labels"]

NO_LABEL = -1  # the label of an episode's first frame: no transition arrives at it


def frame_labels(
    world_model: VeoRLWorldModel, data: TensorDictBase, *, progress: bool = True, desc: str = ""
) -> Tensor:
    """Per-frame BAN codes ``[N]`` of a flat dataset: row ``t`` the code of ``o_{t-1} -> o_t``, ``NO_LABEL`` at
    episode starts (see :func:`~veorl_torchrl.analysis.latent_labels.label_dataset`)."""
    # imported here: the analysis package imports the trainers (analyze_run rebuilds a run)
    from veorl_torchrl.analysis.latent_labels import label_dataset

    labels = label_dataset(world_model, data, progress=progress, desc=desc or "labelling transitions")
    out = torch.full((data.batch_size[0],), NO_LABEL, dtype=torch.int64)
    out[labels.next] = labels.index
    return out


class BanLabelCache:
    """The BAN code of every transition of some flat datasets, attached to replay-buffer samples by index.

    Args:
        world_model: uses ``ban_encoder`` and ``ban`` (when :meth:`compute` runs).
        datasets: name -> flat TensorDict ``[N]`` (``pixels``, ``is_init``; e.g. ``load_cache(...).data``).
        members: batch member -> dataset name whose storage its buffer samples (``{"target": "target",
            "target_window": "target", "source": "source"}``); a buffer over a leading subset of a dataset
            (``source_fraction``) indexes it the same way.

    Examples:
        >>> cache = BanLabelCache(wm, {"target": data}, {"target_window": "target"})
        >>> cache.compute(progress=False)  # doctest: +SKIP
        >>> batch = cache.attach("target_window", buffer.sample())  # adds ("ban_label") [B, T]  # doctest: +SKIP
    """

    def __init__(
        self,
        world_model: VeoRLWorldModel,
        datasets: Mapping[str, TensorDictBase],
        members: Mapping[str, str],
    ) -> None:
        unknown = sorted(set(members.values()) - set(datasets))
        if unknown:
            raise ValueError(f"BanLabelCache: members read datasets {unknown} that are not among {sorted(datasets)}.")
        self.world_model, self.datasets, self.members = world_model, dict(datasets), dict(members)
        self.labels: dict[str, Tensor] = {}

    @property
    def ready(self) -> bool:
        return set(self.labels) == set(self.datasets)

    def compute(self, *, progress: bool = True) -> str:
        """Label every dataset with the current BAN; returns a one-line description (for the hand-over log)."""
        self.labels = {
            name: frame_labels(self.world_model, data, progress=progress, desc=f"labelling {name} transitions")
            for name, data in self.datasets.items()
        }
        counts = ", ".join(f"{name} {int((v != NO_LABEL).sum())}" for name, v in self.labels.items())
        used = torch.cat([v[v != NO_LABEL] for v in self.labels.values()]).unique().numel()
        return f"labelled the transitions once with the BAN ({counts}; {used} codes in use)"

    def attach(self, member: str, sample: TensorDictBase) -> TensorDictBase:
        """Set ``ban_label`` ``[B, T]`` on a buffer sample of ``member`` from its ``index`` entry (in place).

        Members the cache does not cover, and every sample before :meth:`compute` (or :meth:`load_state_dict`),
        are returned unchanged: the BAN stage needs no labels, and a loss given none labels the window itself.

        Raises:
            KeyError: the sample has no ``index`` (the buffer's storage indices).
        """
        if member not in self.members or not self.ready:
            return sample
        index = sample.get("index", None)
        if index is None:
            raise KeyError(
                f"BanLabelCache.attach: the {member!r} sample has no 'index' entry; attach the labels before the "
                "replay buffer's bookkeeping entries are dropped."
            )
        index = index[..., 0] if index.dim() == sample.batch_dims + 1 else index
        sample.set(keys.BAN_LABEL, self.labels[self.members[member]][index.cpu()].to(index.device))
        return sample

    def state_dict(self) -> dict[str, Tensor]:
        # int16 on disk: a code index is < 2**15 (codebooks are far smaller)
        return {name: v.to(torch.int16) for name, v in self.labels.items()}

    def load_state_dict(self, state: Mapping[str, Tensor]) -> None:
        if state and set(state) != set(self.datasets):
            raise ValueError(
                f"BanLabelCache: the checkpoint holds labels of {sorted(state)}, this run labels "
                f"{sorted(self.datasets)}; resume with the config that wrote the checkpoint."
            )
        for name, value in state.items():
            if value.shape[0] != self.datasets[name].batch_size[0]:
                raise ValueError(
                    f"BanLabelCache: the checkpoint's {name} labels cover {value.shape[0]} frames, the {name} data "
                    f"has {self.datasets[name].batch_size[0]}; the data changed since the checkpoint was written. "
                    "Resume on the same data or start a new run folder."
                )
        self.labels = {name: v.to(torch.int64) for name, v in state.items()}
