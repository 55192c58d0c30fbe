"""Train VeoRL's two-stream world model on a small procedural video world, and look at what it learned.

What it shows:

* the data: target episodes (an orange square moving on a navy background, with 2-D velocity actions and a
  reward for approaching a green goal marker) and action-free source clips of a shifted domain (a yellow disc
  on khaki), from :mod:`veorl_torchrl.testing.synthetic`;
* stage 1 (:class:`~veorl_torchrl.objectives.BehaviorAbstractionLoss`): the behaviour abstraction network learns
  discrete latent behaviours from frame pairs, trained through the one-step plan-net prediction, with MMD
  aligning the two domains' embeddings;
* stage 2 (:class:`~veorl_torchrl.objectives.TwoStreamWorldModelLoss`): the trunk net (driven by real actions)
  and the plan net (driven by latent behaviours on shortcut-refined target windows and source clips) train
  together, with behaviour cloning (F_BC) and MMD.

Run it from the repository root:

    python examples/world_model_demo.py                  # defaults: about 2.5 minutes on an idle 2-core CPU
    python examples/world_model_demo.py --quick          # about 10 seconds: smoke run with tiny sizes
    python examples/world_model_demo.py --help           # all options

On a machine whose cores are busy with other work, pass ``--threads 1``: two torch threads competing with
another process for two cores make each of the many small operations wait, and a run can take several times
longer.

What to expect with the defaults: the image NLLs fall from about 200 nats above their floor to about 5. Stage 1
first learns the background (a plateau near 21 nats for ~150-200 updates) before the square shows up in its
reconstructions; stage 2's trunk then learns within ~100 updates, and its posterior and open-loop (action-driven)
reconstructions follow the square as a slightly blurred blob. All 12 codes are in use on fresh data, only partly
aligned with the eight action directions (purity about 0.3, against 0.16 for a single code). The learning rate
(2e-3) is above the paper's because the model is tiny and the run short; the square covers a quarter of the frame
side so that a few hundred updates suffice.

It writes to ``--out`` (default ``runs/world_model_demo``):

* ``metrics.csv``: one row per update with every ``loss_*`` term and the diagnostics (codebook perplexity and
  codes in use, behaviour-cloning accuracy, unclamped KLs, refined sequence lengths, gradient norm);
* ``losses.png``: one panel per loss family (image NLLs are shown above their constant floor
  ``0.5 * log(2 pi) * C * H * W``, so the part the model can reduce is visible);
* ``reconstructions.png``: ground-truth target frames, trunk reconstructions from the posterior, trunk
  open-loop predictions from the actions, and a shortcut-refined window with its plan-net reconstructions;
* ``codebook_usage.png``: how often each latent behaviour code is used on fresh target and source data, and
  how the target codes line up with the true action directions;
* ``summary.json``: first and last values of every loss, wall times, codebook usage.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from matplotlib.figure import Figure
from tensordict import TensorDict
from tqdm import tqdm

from veorl_torchrl.data import keys
from veorl_torchrl.modules import RSSM, VeoRLWorldModel, make_world_model
from veorl_torchrl.objectives import (
    BehaviorAbstractionLoss,
    TrunkLoss,
    TwoStreamWorldModelLoss,
    build_shortcut_sequence,
)
from veorl_torchrl.testing import source_batch, target_batch, veorl_batch

HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
# run sizes: the defaults, and the --quick overrides (an option given on the command line wins over both)
DEFAULTS = dict(updates_stage1=300, updates_stage2=250, batch=16, length=32, window=64, source_length=32)
QUICK = dict(updates_stage1=5, updates_stage2=5, batch=4, length=12, window=24, source_length=12)
RUN_FIELDS = ("stage", "update", "stage_update", "time_s", "loss", "grad_norm")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates-stage1", type=int, help=f"stage-1 updates ({DEFAULTS['updates_stage1']})")
    parser.add_argument("--updates-stage2", type=int, help=f"stage-2 updates ({DEFAULTS['updates_stage2']})")
    parser.add_argument("--batch", type=int, help=f"sequences per batch ({DEFAULTS['batch']})")
    parser.add_argument("--length", type=int, help=f"target sequence length ({DEFAULTS['length']})")
    parser.add_argument("--window", type=int, help=f"stage-2 target window length ({DEFAULTS['window']})")
    parser.add_argument("--source-length", type=int, help=f"source clip length ({DEFAULTS['source_length']})")
    parser.add_argument("--image-size", type=int, default=32, help="frame side in pixels (32)")
    parser.add_argument("--lr", type=float, default=2e-3, help="Adam learning rate (2e-3)")
    parser.add_argument("--grad-clip", type=float, default=100.0, help="gradient-norm clip (100)")
    parser.add_argument("--out", type=Path, default=Path("runs/world_model_demo"), help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="seed of the model and the data (0)")
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads (2)")
    parser.add_argument("--quick", action="store_true", help=f"tiny smoke run: {QUICK}")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    args = parser.parse_args(argv)
    for name, default in DEFAULTS.items():
        if getattr(args, name) is None:
            setattr(args, name, QUICK[name] if args.quick else default)
    if args.length < 2 or args.source_length < 2 or args.window < 2:
        parser.error("--length, --window and --source-length must be at least 2 (the BAN pairs frames).")
    return args


def build_world_model(image_size: int) -> VeoRLWorldModel:
    """A world model small enough to learn this world in a few CPU minutes.

    ``dead_code_steps=10`` restarts codes left unused for 10 updates: without it the codebook collapses onto a
    single latent behaviour here (the codes start near 0, all projected transitions fall next to the same one),
    and the refined shortcut sequences degenerate to two positions.
    """
    return make_world_model(
        action_dim=2,
        image_size=image_size,
        cnn_depth=16,
        deter_dim=96,
        hidden_dim=96,
        stoch_dim=24,
        num_codes=12,
        ban_projection="mlp",
        code_dim=8,
        ban_hidden=64,
        units=128,
        dead_code_steps=10,
    )


def train_stage(
    stage: str,
    loss_fn: torch.nn.Module,
    params: list[torch.nn.Parameter],
    next_batch: Callable[[], TensorDict],
    *,
    updates: int,
    args: argparse.Namespace,
    rows: list[dict],
    show: Callable[[dict], dict],
) -> None:
    """Run ``updates`` Adam updates of ``loss_fn`` (the sum of its ``loss_*`` terms) on fresh batches."""
    optimizer = torch.optim.Adam(params, lr=args.lr)
    start, first = time.perf_counter(), len(rows)
    bar = tqdm(range(updates), desc=stage, disable=args.no_progress, dynamic_ncols=True)
    for i in bar:
        out = loss_fn(next_batch())
        loss = sum(out[k] for k in out.keys() if k.startswith("loss_"))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(params, args.grad_clip)
        optimizer.step()
        row = dict(stage=stage, update=first + i, stage_update=i, time_s=time.perf_counter() - start)
        row.update(loss=loss.item(), grad_norm=grad_norm.item())
        row.update({k: v.item() for k, v in out.items()})
        rows.append(row)
        bar.set_postfix({k: f"{v:.3g}" for k, v in show(row).items()}, refresh=False)


def write_csv(rows: list[dict], path: Path) -> None:
    fields = list(RUN_FIELDS)
    for row in rows:
        fields += [k for k in row if k not in fields]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


def _ema(values: np.ndarray, span: int) -> np.ndarray:
    alpha, out, acc = 2.0 / (span + 1.0), np.empty_like(values), values[0]
    for i, v in enumerate(values):
        acc = alpha * v + (1.0 - alpha) * acc
        out[i] = acc
    return out


def plot_losses(rows: list[dict], image_floor: float, path: Path) -> None:
    """One panel per loss family over all updates; thin lines are raw values, thick ones moving averages."""
    floor_image = lambda v: v - image_floor  # noqa: E731
    floor_reward = lambda v: v - HALF_LOG_2PI  # noqa: E731
    families = [
        ("image NLL above its floor", ["loss_plan_image", "loss_trunk_image", "loss_plan_target_image",
                                       "loss_plan_source_image"], floor_image, True),
        ("reward NLL above its floor", ["loss_trunk_reward"], floor_reward, True),
        ("KL (loss, free nats 1; dashed: raw)", ["loss_plan_kl", "loss_trunk_kl", "loss_plan_target_kl",
                                                  "loss_plan_source_kl", "plan_kl", "trunk_kl", "plan_target_kl",
                                                  "plan_source_kl"], None, True),
        ("behaviour cloning NLL", ["loss_plan_bc", "loss_plan_target_bc", "loss_plan_source_bc"], None, False),
        ("VQ", ["loss_vq_codebook", "loss_vq_commitment"], None, True),
        ("MMD (weighted)", ["loss_mmd"], None, True),
        ("codebook (stage 1 batches)", ["perplexity", "codes_in_use"], None, False),
        ("behaviour cloning accuracy", ["plan_bc_accuracy", "plan_target_bc_accuracy", "plan_source_bc_accuracy"],
         None, False),
        ("refined sequence length", ["plan_target_length", "plan_source_length"], None, False),
    ]  # fmt: skip
    boundary = next((r["update"] for r in rows if r["stage"] == "stage2"), None)
    fig = Figure(figsize=(15, 11), layout="constrained")
    axes = fig.subplots(3, 3).flatten()
    span = max(3, len(rows) // 25)
    for ax, (title, names, transform, log) in zip(axes, families, strict=True):
        positive, colors = True, {}
        for name in names:
            points = [(r["update"], r[name]) for r in rows if name in r]
            if not points:
                continue
            x, y = np.array(points).T
            y = transform(y) if transform is not None else y
            positive &= bool((y > 0).all())
            # a raw diagnostic (dashed) shares the colour of its loss term: plan_kl <-> loss_plan_kl
            base = name.removeprefix("loss_")
            style = "-" if name.startswith("loss_") or base not in colors else "--"
            (line,) = ax.plot(x, y, style, lw=0.6, alpha=0.35, color=colors.get(base))
            colors.setdefault(base, line.get_color())
            ax.plot(x, _ema(y, span), style, lw=1.6, color=line.get_color(), label=name)
        if boundary is not None:
            ax.axvline(boundary, color="grey", lw=0.8, ls=":")
        if log and positive and ax.lines:
            ax.set_yscale("log")
        ax.set_title(title)
        ax.set_xlabel("update (dotted: stage 1 -> stage 2)")
        if ax.lines:
            ax.legend(fontsize=7)
    fig.suptitle("VeoRL world-model training on the synthetic video world")
    fig.savefig(path, dpi=90)


def _to_image(frames: torch.Tensor) -> np.ndarray:
    """``[N, 3, H, W]`` uint8 or decoder means in ``[-0.5, 0.5]`` -> one ``[H, N * (W + 1), 3]`` strip in ``[0, 1]``."""
    x = frames.float() / 255.0 if frames.dtype == torch.uint8 else (frames.float() + 0.5).clamp(0.0, 1.0)
    x = torch.nn.functional.pad(x, (0, 1), value=1.0)  # white separator column
    return x.permute(2, 0, 3, 1).reshape(x.shape[2], -1, 3).numpy()


@torch.no_grad()
def plot_reconstructions(
    wm: VeoRLWorldModel, args: argparse.Namespace, generator: torch.Generator, path: Path, columns: int = 10
) -> None:
    """Target frames, trunk posterior and open-loop reconstructions, a refined window and its plan-net ones."""
    td = veorl_batch(1, args.length, args.window, args.source_length, image_size=args.image_size, seed=generator)
    target = td[keys.TARGET]
    _, post = TrunkLoss(wm).observe(td)
    trunk_recon = wm.decoder(RSSM.feature(post))[0]
    # open loop: the posterior of the first `context` frames, then the prior driven by the recorded actions
    context = max(1, args.length // 4)
    state = (post["stoch"][:, context - 1], post["deter"][:, context - 1])
    prior = wm.trunk.imagine(target[keys.ACTION][:, context:].float(), state)
    open_loop = torch.cat([trunk_recon[:context], wm.decoder(RSSM.feature(prior))[0]])
    stride = max(1, args.length // columns)
    shown = torch.arange(0, args.length, stride)[:columns]

    seq, refined, _ = build_shortcut_sequence(wm, td[keys.TARGET_WINDOW, keys.PIXELS], max_length=columns)
    is_init = torch.zeros(seq.mask.shape, dtype=torch.bool)
    is_init[:, 0] = True
    plan_post = wm.plan.observe(seq.embed, seq.behavior, is_init)
    plan_recon = wm.plan_decoder(RSSM.feature(plan_post))[0]
    kept = int(refined.length[0])
    frame_index = refined.frame_index[0, :kept].tolist()

    strips = [
        ("target frames", _to_image(target[keys.PIXELS][0, shown]), [f"t={t}" for t in shown.tolist()]),
        ("trunk posterior", _to_image(trunk_recon[shown]), None),
        (f"trunk open loop\n(after {context} frames)", _to_image(open_loop[shown]), None),
        ("refined window frames", _to_image(seq.pixels[0, :kept]), [f"o_{k}" for k in frame_index]),
        ("plan-net posterior", _to_image(plan_recon[:kept]), None),
    ]
    size = args.image_size
    fig = Figure(figsize=(1.3 * columns + 1.5, 1.5 * len(strips) + 0.6), layout="constrained")
    axes = fig.subplots(len(strips), 1)
    for ax, (label, image, ticks) in zip(axes, strips, strict=True):
        ax.imshow(image, interpolation="nearest")
        ax.set_ylabel(label, rotation=0, ha="right", va="center", fontsize=9)
        ax.set_yticks([])
        if ticks is None:
            ax.set_xticks([])
        else:
            ax.set_xticks([(size + 1) * i + size / 2 for i in range(len(ticks))], ticks, fontsize=8)
        ax.set_xlim(-0.5, columns * (size + 1) - 0.5)
    fig.suptitle("reconstructions after training (one fresh target episode)")
    fig.savefig(path, dpi=100)


def _direction_bin(action: torch.Tensor) -> torch.Tensor:
    """Compass direction ``0..7`` of ``[*, 2]`` actions (0 = +x, counter-clockwise in (x, y))."""
    angle = torch.atan2(action[..., 1], action[..., 0])
    return torch.round(angle / (math.pi / 4.0)).long() % 8


@torch.no_grad()
def codebook_usage(wm: VeoRLWorldModel, args: argparse.Namespace, generator: torch.Generator, path: Path) -> dict:
    """Code usage on fresh target and source windows; the target codes against the true action directions."""
    num_codes = wm.ban.num_codes
    batch, length, size = max(args.batch, 8), args.window, args.image_size
    target = target_batch(batch, length, image_size=size, seed=generator)
    source = source_batch(batch, length, image_size=size, seed=generator)
    result: dict = {"num_codes": num_codes, "transitions_per_domain": batch * (length - 1)}
    labels = {}
    for domain, td in (("target", target), ("source", source)):
        index = wm.ban.label(wm.ban_encoder(td[keys.PIXELS]))
        labels[domain] = index
        counts = torch.bincount(index.flatten(), minlength=num_codes)
        usage = wm.ban.quantizer.usage_stats(index)
        result[domain] = dict(
            counts=counts.tolist(),
            codes_in_use=int(usage["codes_in_use"]),
            perplexity=float(usage["perplexity"]),
        )
    # label k is the transition o_k -> o_{k+1}, produced by action[k + 1] (DreamerV2 layout)
    direction = _direction_bin(target[keys.ACTION][:, 1:])
    table = torch.zeros(num_codes, 8, dtype=torch.long)
    table.index_put_((labels["target"].flatten(), direction.flatten()), torch.ones(direction.numel()).long(), True)
    purity = table.max(1).values.sum().item() / max(1, direction.numel())
    result["target_direction_purity"] = purity
    result["direction_purity_chance"] = (
        torch.bincount(direction.flatten(), minlength=8).max() / direction.numel()
    ).item()

    fig = Figure(figsize=(13, 4.2), layout="constrained")
    ax_usage, ax_table = fig.subplots(1, 2, width_ratios=[1.3, 1])
    codes = np.arange(num_codes)
    for offset, domain in ((-0.2, "target"), (0.2, "source")):
        counts = np.array(result[domain]["counts"], dtype=float)
        ax_usage.bar(
            codes + offset,
            counts / counts.sum(),
            width=0.4,
            label=f"{domain} ({result[domain]['codes_in_use']} in use)",
        )
    ax_usage.set_xticks(codes)
    ax_usage.set_xlabel("latent behaviour code")
    ax_usage.set_ylabel("fraction of transitions")
    ax_usage.set_title(f"code usage on fresh data ({result['transitions_per_domain']} transitions per domain)")
    ax_usage.legend()
    shown = table.float() / table.sum(1, keepdim=True).clamp_min(1)
    im = ax_table.imshow(shown.numpy(), aspect="auto", cmap="viridis", vmin=0, vmax=1)
    ax_table.set_xticks(range(8), ["+x", "+x+y", "+y", "-x+y", "-x", "-x-y", "-y", "+x-y"], fontsize=8)
    ax_table.set_yticks(codes)
    ax_table.set_xlabel("true action direction (+y is down in the image)")
    ax_table.set_ylabel("code")
    ax_table.set_title(f"target: P(direction | code); purity {purity:.2f}")
    fig.colorbar(im, ax=ax_table)
    fig.savefig(path, dpi=90)
    return result


def summarize(rows: list[dict], window: int = 10) -> dict:
    """Per stage and ``loss_*`` key: first and last values, and the means of the first and last ``window`` updates."""
    losses: dict = {}
    for stage in dict.fromkeys(r["stage"] for r in rows):
        stage_rows = [r for r in rows if r["stage"] == stage]
        names = [k for k in stage_rows[0] if k.startswith("loss")]
        n = max(1, min(window, len(stage_rows) // 2))  # short runs: the first and the last half
        losses[stage] = {
            name: dict(
                first=stage_rows[0][name],
                last=stage_rows[-1][name],
                first_mean=float(np.mean([r[name] for r in stage_rows[:n]])),
                last_mean=float(np.mean([r[name] for r in stage_rows[-n:]])),
            )
            for name in names
        }
    return losses


def main(argv: list[str] | None = None) -> dict:
    """Run the demo (``argv`` as on the command line); returns the summary also written to ``summary.json``."""
    args = parse_args(argv)
    threads = torch.get_num_threads()
    torch.set_num_threads(args.threads)
    try:
        return run(args)
    finally:
        torch.set_num_threads(threads)


def run(args: argparse.Namespace) -> dict:
    torch.manual_seed(args.seed)
    data_gen = torch.Generator().manual_seed(args.seed + 1)
    eval_gen = torch.Generator().manual_seed(args.seed + 2)
    args.out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()

    wm = build_world_model(args.image_size)
    params = list(wm.parameters())
    image_floor = HALF_LOG_2PI * 3 * args.image_size**2
    rows: list[dict] = []

    def stage1_batch() -> TensorDict:
        target = target_batch(args.batch, args.length, image_size=args.image_size, seed=data_gen)
        source = source_batch(args.batch, args.source_length, image_size=args.image_size, seed=data_gen)
        return TensorDict({keys.TARGET: target, keys.SOURCE: source}, batch_size=[])

    def stage2_batch() -> TensorDict:
        return veorl_batch(
            args.batch, args.length, args.window, args.source_length, image_size=args.image_size, seed=data_gen
        )

    train_stage(
        "stage1",
        BehaviorAbstractionLoss(wm),
        params,
        stage1_batch,
        updates=args.updates_stage1,
        args=args,
        rows=rows,
        show=lambda r: {
            "plan_img": r["loss_plan_image"] - image_floor,
            "vq": r["loss_vq_codebook"] + r["loss_vq_commitment"],
            "codes": r["codes_in_use"],
            "bc_acc": r["plan_bc_accuracy"],
        },
    )
    stage1_time = time.perf_counter() - started
    write_csv(rows, args.out / "metrics.csv")
    train_stage(
        "stage2",
        TwoStreamWorldModelLoss(wm),
        params,
        stage2_batch,
        updates=args.updates_stage2,
        args=args,
        rows=rows,
        show=lambda r: {
            "trunk_img": r["loss_trunk_image"] - image_floor,
            "plan_img": r["loss_plan_target_image"] - image_floor,
            "kl": r["trunk_kl"],
            "bc_acc": r["plan_target_bc_accuracy"],
        },
    )
    train_time = time.perf_counter() - started
    write_csv(rows, args.out / "metrics.csv")

    files = {name: args.out / name for name in ("losses.png", "reconstructions.png", "codebook_usage.png")}
    plot_losses(rows, image_floor, files["losses.png"])
    plot_reconstructions(wm, args, eval_gen, files["reconstructions.png"])
    usage = codebook_usage(wm, args, eval_gen, files["codebook_usage.png"])
    summary = dict(
        config={k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        wall_time_s=time.perf_counter() - started,
        train_time_s=train_time,
        stage1_time_s=stage1_time,
        stage2_time_s=train_time - stage1_time,
        torch_threads=torch.get_num_threads(),
        num_parameters=sum(p.numel() for p in params),
        image_nll_floor=image_floor,
        losses=summarize(rows),
        codebook_usage=usage,
    )
    files["summary.json"] = args.out / "summary.json"
    files["metrics.csv"] = args.out / "metrics.csv"
    summary["files"] = {k: str(v) for k, v in files.items()}
    files["summary.json"].write_text(json.dumps(summary, indent=2))

    print(f"done in {summary['wall_time_s']:.0f} s; outputs in {args.out}/")
    print(f"image NLL above its floor {image_floor:.1f} (mean of the first -> last updates of each stage):")
    for stage, name in (
        ("stage1", "loss_plan_image"),
        ("stage2", "loss_trunk_image"),
        ("stage2", "loss_plan_target_image"),
        ("stage2", "loss_plan_source_image"),
    ):
        s = summary["losses"][stage][name]
        print(f"  {stage} {name}: {s['first_mean'] - image_floor:.1f} -> {s['last_mean'] - image_floor:.1f}")
    print(f"  codes in use: target {usage['target']['codes_in_use']}, source {usage['source']['codes_in_use']}")
    for path in files.values():
        print(f"  {path}")
    return summary


if __name__ == "__main__":
    main()
