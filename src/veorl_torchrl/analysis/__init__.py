"""Analyses of trained VeoRL models: what the behaviour abstraction network's latent behaviours capture."""

from veorl_torchrl.analysis.intrinsic_reward import intrinsic_action_dependence, plot_intrinsic_action_dependence
from veorl_torchrl.analysis.latent_behaviors import (
    LatentLabels,
    analyze,
    analyze_run,
    cluster_actions,
    codebook_usage,
    constant_chunks,
    label_dataset,
    normalized_mutual_information,
    tsne_2d,
)

__all__ = [
    "LatentLabels",
    "analyze",
    "analyze_run",
    "cluster_actions",
    "codebook_usage",
    "constant_chunks",
    "intrinsic_action_dependence",
    "label_dataset",
    "normalized_mutual_information",
    "plot_intrinsic_action_dependence",
    "tsne_2d",
]
