"""How much VeoRL's intrinsic reward depends on the action, on a world model that has been trained.

The intrinsic reward ``r_bar = -||s' - s_bar'||`` (paper Section 3.3) compares the trunk net's next state under the
agent's action with the plan net's next state under the latent behaviour; only the first depends on the action.
This script trains a small two-stream world model on the procedural synthetic world
(:mod:`veorl_torchrl.testing.synthetic`: an orange square on navy driven by 2-D velocity actions, reward for
approaching a goal marker; action-free source clips of a yellow disc on khaki), then runs
:func:`veorl_torchrl.analysis.intrinsic_action_dependence` from trunk posteriors of held-out target sequences
under the eight compass-direction actions (the directions the data's behaviour holds), with

* ``reduce="sample"``: sampled stochastic states, the reward the rollout computes today;
* ``reduce="mean"``: the priors' means, no sampling noise;

on the trained model and on the same model before training (same seed). Training: stage 1
(:class:`~veorl_torchrl.objectives.BehaviorAbstractionLoss`) then stage 2
(:class:`~veorl_torchrl.objectives.TwoStreamWorldModelLoss` with ``mmd_form="none"``, the config default, BAN
parameters frozen as the trainer freezes them), one Adam (lr 3e-4, the paper's) over the world model, gradient
norm clipped at 100, every batch freshly drawn from one seeded stream of synthetic episodes.

Run from the repository root (about 6 minutes on a 2-core CPU at the defaults):

    python benchmarks/intrinsic_action_dependence.py                 # seed 100, writes benchmarks/results/
    python benchmarks/intrinsic_action_dependence.py --seed 0 --out /tmp/iad
    python benchmarks/intrinsic_action_dependence.py --updates-stage1 20 --updates-stage2 20 --out /tmp/iad

One torch thread by default: the model is small and its operations many and tiny, so two threads gain little on
an idle machine, and on one whose two cores run other work they made stage 1 about 20 times slower (3.4 s per
update against 0.16 s with one thread, measured).

Reading the table: ``signal/noise`` is the variance across actions of the per-action mean ``r_bar`` over the
variance across draws at one ``(s, a)``. Noise alone gives about ``1 / draws`` (0.125 at 8 draws), so a value near
it means the reward carries no action signal; ``beyond noise`` subtracts that share (near 0 or below: no signal).
The prior-mean form has no noise, so its signal is its whole action variance; compare its ``r_bar std`` with the
task reward's spread across the same actions.
"""

from __future__ import annotations

import argparse
import copy
import datetime
import math
import shlex
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from tqdm import tqdm

from veorl_torchrl.analysis import intrinsic_action_dependence, plot_intrinsic_action_dependence
from veorl_torchrl.data import keys
from veorl_torchrl.modules import VeoRLWorldModel
from veorl_torchrl.objectives import BehaviorAbstractionLoss, TwoStreamWorldModelLoss
from veorl_torchrl.objectives.actor_critic import start_states
from veorl_torchrl.testing import source_batch, target_batch, tiny_world_model, veorl_batch
from veorl_torchrl.trainers.optimizers import adam

RESULTS = Path(__file__).resolve().parent / "results"
IMAGE_SIZE = 32
# a step up from the tiny test sizes: enough to learn the 32 px world in a few hundred updates on a CPU
MODEL = dict(cnn_depth=8, deter_dim=64, hidden_dim=64, stoch_dim=16, num_codes=16, units=64, dead_code_steps=20)
HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
# scalars shown in the progress bar and summarised after each stage (mean of the last updates)
SHOWN = {
    "stage1": ("loss_plan_image", "loss_vq_commitment", "codes_in_use", "perplexity", "plan_bc_accuracy"),
    "stage2": ("loss_trunk_image", "loss_trunk_reward", "trunk_kl", "plan_target_bc_accuracy", "codes_in_use"),
}
COLUMNS = ("model", "reduce", "draws", "action var", "sample var", "signal/noise", "beyond noise", "mean r_bar",
           "r_bar std(a)", "task std(a)")  # fmt: skip
SUMMARY_KEYS = ("samples", "action_variance", "sample_variance", "signal_to_noise", "action_variance_beyond_noise",
                "mean_intrinsic", "intrinsic_action_std", "task_action_std")  # fmt: skip


def add_world_model_args(parser: argparse.ArgumentParser, *, stage1: int, stage2: int) -> None:
    """The options of the synthetic-world world-model training shared by the benchmarks that import it."""
    parser.add_argument("--seed", type=int, default=100, help="seed of the model, the data and the draws (100)")
    parser.add_argument("--updates-stage1", type=int, default=stage1, help=f"BAN-stage updates ({stage1})")
    parser.add_argument("--updates-stage2", type=int, default=stage2, help=f"world-model-stage updates ({stage2})")
    parser.add_argument("--batch", type=int, default=16, help="world-model sequences per batch (16)")
    parser.add_argument("--length", type=int, default=32, help="target sequence length (32)")
    parser.add_argument("--window", type=int, default=64, help="stage-2 target window length (64)")
    parser.add_argument("--source-length", type=int, default=32, help="source clip length (32)")
    parser.add_argument("--lr", type=float, default=3e-4, help="world-model Adam learning rate (3e-4, the paper's)")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_world_model_args(parser, stage1=600, stage2=1000)
    parser.add_argument("--starts", type=int, default=32, help="held-out target sequences, one start each (32)")
    parser.add_argument("--draws", type=int, default=8, help="draws per (start, action) for reduce=sample (8)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (1: see the module docstring)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="folder of the .txt and .png (benchmarks/results)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    return parser.parse_args(argv)


def compass_actions() -> torch.Tensor:
    """The eight unit compass directions ``[8, 2]``: the actions the synthetic behaviour holds (0 = +x, then
    counter-clockwise in (x, y))."""
    angle = torch.arange(8, dtype=torch.float32) * (math.pi / 4.0)
    return torch.stack([angle.cos(), angle.sin()], -1)


def train_stage(
    name: str, loss_fn: torch.nn.Module, optimizer: torch.optim.Optimizer, batches, updates: int, progress: bool
) -> dict[str, float]:
    """``updates`` steps of ``sum(loss_*)``: backward, clip 100, Adam; returns the last 20 updates' mean scalars."""
    params = [p for group in optimizer.param_groups for p in group["params"] if p.requires_grad]
    tail: list[dict[str, float]] = []
    bar = tqdm(range(updates), desc=name, disable=not progress, dynamic_ncols=True)
    for _ in bar:
        out = loss_fn(batches())
        loss = sum(out[k] for k in out.keys() if k.startswith("loss_"))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 100.0)
        optimizer.step()
        tail = [*tail[-19:], {k: out[k].item() for k in SHOWN[name] if k in out.keys()}]
        bar.set_postfix({k.removeprefix("loss_"): f"{v:.3g}" for k, v in tail[-1].items()}, refresh=False)
    return {k: sum(row[k] for row in tail) / len(tail) for k in tail[0]} if tail else {}


def train(world_model: VeoRLWorldModel, args: argparse.Namespace, data: torch.Generator) -> dict[str, dict]:
    """Stage 1 then stage 2 on fresh synthetic batches; the BAN is frozen in stage 2 (as the trainer does)."""
    optimizer = adam(world_model.parameters(), args.lr)
    size = dict(image_size=IMAGE_SIZE, seed=data)

    def stage1_batch() -> TensorDict:
        target = target_batch(args.batch, args.length, **size)
        return TensorDict({keys.TARGET: target, keys.SOURCE: source_batch(args.batch, args.source_length, **size)})

    def stage2_batch() -> TensorDict:
        return veorl_batch(args.batch, args.length, args.window, args.source_length, **size)

    progress = not args.no_progress
    summary = {"stage1": train_stage("stage1", BehaviorAbstractionLoss(world_model), optimizer, stage1_batch,
                                     args.updates_stage1, progress)}  # fmt: skip
    frozen = [p for name in ("ban", "ban_encoder") for p in world_model.parameter_groups().get(name, [])]
    for p in frozen:
        p.requires_grad_(False)
    try:
        stage2 = TwoStreamWorldModelLoss(world_model, mmd_form="none")
        summary["stage2"] = train_stage("stage2", stage2, optimizer, stage2_batch, args.updates_stage2, progress)
    finally:
        for p in frozen:
            p.requires_grad_(True)
    return summary


@torch.no_grad()
def held_out_check(world_model: VeoRLWorldModel, held_out: TensorDict) -> dict[str, float]:
    """On held-out sequences: the reward head's RMSE on the trunk posteriors against the rewards' own std."""
    starts = start_states(world_model, held_out)
    predicted = world_model.reward_head(world_model.trunk.feature((starts["stoch"], starts["deter"])))
    reward = held_out[keys.REWARD][:, 1:].reshape(-1)
    predicted = predicted.reshape(held_out.batch_size)[:, 1:].reshape(-1).float()
    return {"reward_rmse": float((predicted - reward).pow(2).mean().sqrt()), "reward_std": float(reward.std())}


def measure(world_model: VeoRLWorldModel, held_out: TensorDict, args: argparse.Namespace) -> dict:
    """Both forms of the instrument from the last trunk posterior of every held-out sequence."""
    with torch.no_grad():
        starts = start_states(world_model, held_out).reshape(held_out.batch_size)[:, -1]
    actions = compass_actions()
    generator = torch.Generator().manual_seed(args.seed + 3)
    return {
        reduce: intrinsic_action_dependence(
            world_model, starts, actions=actions, samples=args.draws, reduce=reduce, generator=generator
        )
        for reduce in ("sample", "mean")
    }


def table(results: dict[str, dict]) -> list[str]:
    """One row per model and form; the columns of :data:`COLUMNS`."""
    widths = [max(len(name), 9) for name in COLUMNS]
    rows = [list(COLUMNS)]
    for model, by_reduce in results.items():
        for reduce, result in by_reduce.items():
            s = result.summary()
            rows.append([model, reduce, *(f"{s[k]:.4g}" for k in SUMMARY_KEYS)])
    align = [str.ljust, str.ljust] + [str.rjust] * (len(COLUMNS) - 2)
    return ["  ".join(f(c, w) for f, c, w in zip(align, row, widths, strict=True)) for row in rows]


def run(args: argparse.Namespace) -> list[str]:
    started = time.perf_counter()
    when = datetime.datetime.now().isoformat(timespec="seconds")
    command = "python " + " ".join(shlex.quote(a) for a in ["benchmarks/intrinsic_action_dependence.py", *sys.argv[1:]])
    torch.manual_seed(args.seed)
    world_model = tiny_world_model(2, image_size=IMAGE_SIZE, **MODEL)
    untrained = copy.deepcopy(world_model)
    held_out = target_batch(args.starts, args.length, image_size=IMAGE_SIZE, seed=args.seed + 2)
    summary = train(world_model, args, torch.Generator().manual_seed(args.seed + 1))
    train_s = time.perf_counter() - started
    for module in (untrained, world_model):
        module.eval()
    results = {"untrained": measure(untrained, held_out, args), "trained": measure(world_model, held_out, args)}
    checks = {name: held_out_check(m, held_out) for name, m in (("untrained", untrained), ("trained", world_model))}

    floor = HALF_LOG_2PI * 3 * IMAGE_SIZE**2
    lines = [
        f"# {when}  {command}",
        f"# torch {torch.__version__}, threads={torch.get_num_threads()}, seed {args.seed}, {IMAGE_SIZE} px, "
        f"model {MODEL}, stage 1 x {args.updates_stage1} + stage 2 x {args.updates_stage2} updates "
        f"(batch {args.batch} x {args.length}, window {args.window}, source {args.source_length}, Adam lr {args.lr})",
        f"# {args.starts} starts (last trunk posterior of held-out target sequences), 8 compass-direction actions, "
        f"{args.draws} draws for reduce=sample (noise alone: signal/noise ~ {1 / args.draws:.3g})",
        "# training, mean of the last 20 updates (image NLL above its floor "
        f"{floor:.1f}): "
        + "; ".join(
            f"{stage}: " + ", ".join(f"{k} {v - floor if k.endswith('image') else v:.3g}" for k, v in values.items())
            for stage, values in summary.items()
        ),
        "# held-out reward head on trunk posteriors: "
        + "; ".join(f"{k} RMSE {v['reward_rmse']:.3g} (reward std {v['reward_std']:.3g})" for k, v in checks.items()),
        "",
        *table(results),
        "",
        f"# wall time {time.perf_counter() - started:.0f} s (training {train_s:.0f} s)",
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    figure = plot_intrinsic_action_dependence(
        {"trained, sampled states": results["trained"]["sample"], "trained, prior means": results["trained"]["mean"]},
        args.out / "intrinsic_action_dependence.png",
    )
    (args.out / "intrinsic_action_dependence.txt").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {args.out / 'intrinsic_action_dependence.txt'} and {figure}")
    return lines


def main(argv: list[str] | None = None) -> list[str]:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    return run(args)


if __name__ == "__main__":
    main()
