"""What the BAN gate would have said about the runs of a benchmark folder that ran without it.

For every run under ``<folder>/runs/<algorithm>/<task>/seed<k>/`` whose checkpoint holds the stage-1 labels
(``algorithm.world_model.cached_labels=true`` keeps them as ``modules.ban_labels``), this computes the gate's
measures exactly as the gate does (:func:`~veorl_torchrl.analysis.ban_gate.ban_health` on the target data's
labels, k-means of the actions with the run's seed and ``algorithm.ban_gate.clusters``) and its verdict with the
bounds of today's config (or ``--min-perplexity`` / ``--min-action-nmi``). Runs without stored labels (the
labels are computed only with the label cache) are listed as such.

Run from the repository root (a few seconds per run; the datasets must be where the runs read them):

    python benchmarks/gate_verdicts.py benchmarks/results/mechanism_small_aligned
"""

from __future__ import annotations

import argparse
from pathlib import Path

from veorl_torchrl.analysis.ban_gate import ban_health, gate_verdict
from veorl_torchrl.config import BanGateConfig, to_train_config
from veorl_torchrl.data import keys
from veorl_torchrl.trainers.build import check_inputs
from veorl_torchrl.trainers.checkpoint import load_checkpoint


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="a benchmark results folder (with runs/)")
    parser.add_argument("--min-perplexity", type=float, default=BanGateConfig.min_perplexity)
    parser.add_argument("--min-action-nmi", type=float, default=BanGateConfig.min_action_nmi)
    args = parser.parse_args()
    print(f"# BAN gate bounds: perplexity >= {args.min_perplexity}, NMI with the action clusters >= "
          f"{args.min_action_nmi}")  # fmt: skip
    for checkpoint in sorted(args.folder.glob("runs/*/*/seed*/checkpoint.pt")):
        run = checkpoint.parent.relative_to(args.folder / "runs")
        state = load_checkpoint(checkpoint)
        labels = state["modules"].get("ban_labels")
        if labels is None or "target" not in labels:
            print(f"{run}: no stored stage-1 labels (a run without the label cache, or a baseline)")
            continue
        cfg = to_train_config(dict(state["config"]))
        target = check_inputs(cfg, progress=False)["target"].data
        health = ban_health(
            labels["target"].long(),
            int(cfg.model.num_codes),
            target[keys.ACTION],
            clusters=int(cfg.algorithm.ban_gate.clusters),
            seed=int(cfg.seed),
        )
        _, line = gate_verdict(health, min_perplexity=args.min_perplexity, min_action_nmi=args.min_action_nmi)
        print(f"{run}: {line}")


if __name__ == "__main__":
    main()
