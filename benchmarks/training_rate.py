"""Updates per second of each stage of a finished (or stopped) training run, and the projected wall time of a
schedule at those rates (by default the paper's: ``configs/preset/paper.yaml``, 40k BAN + 40k world-model + 50k
policy updates).

    python benchmarks/training_rate.py RUN_DIR                    # rates from RUN_DIR/history.csv
    python benchmarks/training_rate.py RUN_DIR --preset mw_medium # project another preset's schedule

The rate of a stage comes from its logged rows (``history.csv``, one every ``logger.interval`` updates): the stage
updates between two consecutive rows of that stage over the ``train_time_s`` between them (the updates only:
sampling, the losses, backward and the optimizer steps, without the hooks, logging, evaluations and checkpoints). The
first logged interval of each phase is left out: it holds the warm-up (allocations, cuDNN autotuning, the
``torch.compile`` compilations). The projection covers the updates only; evaluation episodes and checkpoint writes
come on top (``benchmarks/protocol_cost.py`` measures them).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
SCHEDULE_KEYS = {"ban": "ban_updates", "world_model": "world_model_updates", "policy": "policy_updates"}


def stage_rates(history: Path) -> dict[str, tuple[int, float]]:
    """``{stage: (updates timed, seconds)}`` over the consecutive same-stage rows of ``history``."""
    with history.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{history}: no logged rows; run longer than logger.interval updates per stage.")
    timed: dict[str, list[float]] = {}
    for before, row in zip(rows, rows[1:], strict=False):
        if row["stage"] != before["stage"]:
            continue
        updates = int(row["stage_update"]) - int(before["stage_update"])
        seconds = float(row["train_time_s"]) - float(before["train_time_s"])
        pair = timed.setdefault(row["stage"], [0, 0.0])
        pair[0], pair[1] = pair[0] + updates, pair[1] + seconds
    return {stage: (int(n), s) for stage, (n, s) in timed.items()}


def paper_schedule(preset: str) -> dict[str, int]:
    path = ROOT / "configs" / "preset" / f"{preset}.yaml"
    if not path.is_file():
        raise FileNotFoundError(
            f"--preset {preset}: no {path}; presets: {sorted(p.stem for p in path.parent.glob('*.yaml'))}"
        )
    schedule = OmegaConf.load(path).get("schedule", {})
    return {stage: int(schedule[key]) for stage, key in SCHEDULE_KEYS.items() if key in schedule}


def report(run_dir: Path, preset: str) -> str:
    rates = stage_rates(run_dir / "history.csv")
    schedule = paper_schedule(preset)
    lines = [f"# training rate of {run_dir} (first logged interval of each phase left out)",
             f"{'stage':<12} {'updates':>8} {'seconds':>9} {'updates/s':>10} {'ms/update':>10}"]  # fmt: skip
    total, missing = 0.0, []
    for stage in SCHEDULE_KEYS:
        if stage not in rates or rates[stage][0] == 0 or rates[stage][1] <= 0:
            lines.append(f"{stage:<12} {'n/a':>8}   (fewer than two logged rows in one phase)")
            missing.append(stage)
            continue
        n, seconds = rates[stage]
        lines.append(f"{stage:<12} {n:>8} {seconds:>9.2f} {n / seconds:>10.2f} {1e3 * seconds / n:>10.1f}")
        total += schedule.get(stage, 0) * seconds / n
    planned = " + ".join(f"{schedule[s]} {s}" for s in SCHEDULE_KEYS if s in schedule)
    if missing:
        lines.append(f"projected updates of preset={preset} ({planned}): n/a, no rate for {', '.join(missing)}")
    else:
        lines.append(f"projected updates of preset={preset} ({planned}): {total / 3600:.2f} h (evaluations excluded)")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--preset", default="paper", help="the preset whose schedule is projected (paper)")
    args = parser.parse_args(argv)
    if not (args.run_dir / "history.csv").is_file():
        print(
            f"training_rate: {args.run_dir}/history.csv not found; pass a run folder of veorl train.", file=sys.stderr
        )
        return 2
    print(report(args.run_dir, args.preset))
    return 0


if __name__ == "__main__":
    sys.exit(main())
