"""Time one world-model optimizer update of VeoRL's two stages against TorchRL's stock Dreamer update.

Each configuration runs one full update (forward + backward + Adam step, gradient-norm clip 100) on a fixed,
seeded batch of 64x64 RGB frames at the paper's sizes (``make_world_model(action_dim=4)`` defaults: conv depth
32, deter 200, hidden 200, 50 Gaussian latents, K = 50 codes):

* ``stage1``: :class:`~veorl_torchrl.objectives.BehaviorAbstractionLoss` on target pixels ``[B, T]`` and source
  pixels ``[B, T / 2]`` (the reference code's source batch length).
* ``stage2``: :class:`~veorl_torchrl.objectives.TwoStreamWorldModelLoss` on target ``[B, T]`` (pixels, action,
  reward, is_init), a target window ``[B, W]`` and source pixels ``[B, T / 2]``.
* ``stage2_cached``: ``stage2`` with the window's and the source clips' BAN labels given in the batch
  (``ban_label``, as :class:`~veorl_torchrl.trainers.label_cache.BanLabelCache` attaches them with
  ``algorithm.world_model.cached_labels=true``), so the update runs no labelling pass.
* ``torchrl``: ``torchrl.objectives.DreamerModelLoss`` on the world model TorchRL's Dreamer example builds
  (``ObsEncoder``, ``RSSMPrior``/``RSSMPosterior`` in an ``RSSMRollout``, ``ObsDecoder``, an MLP reward head,
  wrapped in ``WorldModelWrapper``), state 50, belief 200, hidden 200, same batch. Its frames are stored as
  float in ``[0, 1]`` (TorchRL's ``ToTensorImage`` layout); VeoRL's are uint8 and converted inside the update.

For each: 2 warm-up updates (``--warmup``, at least 1; the first is timed on its own, ``first ms``), then
``--iters`` timed updates. It prints the median (and the minimum) ms/update, the FLOPs of one update (matmuls and
convolutions, forward + backward, counted by ``torch.utils.flop_counter.FlopCounterMode`` on one more update)
divided by the median time, and the peak memory (``peak MB``): on the CPU the peak resident set size of a
subprocess that runs only that configuration, on CUDA ``torch.cuda.max_memory_allocated()`` over the timed updates
(reset after warm-up). ``--bf16`` also runs every configuration with
``torch.autocast(<device>, dtype=torch.bfloat16)`` around the loss forward and prints the speed-up over fp32.
``--rounds N`` repeats all subprocesses N times, interleaved, and pools their timings (use it on a shared
machine: the minimum is the estimate least disturbed by other load).

``--device cuda`` runs everything (modules, batch, Adam state) on the GPU; the weights and the batch are drawn on
the CPU from the same seeds and then moved, so both devices time the same update. Timers read after
``torch.cuda.synchronize()``.

``--compile`` also runs every configuration (and precision) with its hot modules compiled in place by
``nn.Module.compile()`` (rows ``fp32+c`` / ``bf16+c``): for the VeoRL configurations exactly what
``model.compile=true`` compiles, ``veorl_torchrl.trainers.build_models.compile_hot_paths`` on the world model
(the recurrent cell, ``LayerNormGRUCell``, of each RSSM: the trunk net's and the plan net's; there is no actor or
critic here); for ``torchrl`` its one-step recurrent cells, the ``RSSMPrior`` (input projection, ``GRUCell``,
prior head) and the ``RSSMPosterior``. Encoders, decoders and reward heads stay eager on both sides. With
``--compile`` every run, eager ones too, warms up for at least 3 updates (the first calls compile, and a change
of ``requires_grad`` compiles again); ``first ms`` of a compiled row is its first update with the compilation
(inductor's on-disk cache shortens it on a rerun). The FLOPs of a compiled row are counted on an eager run of the
same update (``torch.compiler.set_stance("force_eager")``). Compiled kernels draw their own random numbers, so
the sampled latents (and on noise frames the stage-2 plan lengths, the row's last column) can differ from the
eager row's.

``--json PATH`` writes the result rows and the run's header (device name, torch version, flags) to PATH (via
``PATH.tmp`` and ``os.replace``), for a driver that gathers several runs.

Run from the repository root:

    python benchmarks/world_model_update.py [--bf16] [--compile] [--device cuda] [--iters 5] [--threads 2]
    python benchmarks/world_model_update.py --only stage2      # one configuration, in this process
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import platform
import sys

import torch
from subprocess_runs import (
    add_run_options,
    check_device,
    clock,
    count_flops,
    device_name,
    merge,
    mode_label,
    modes,
    parse_run_args,
    peak_text,
    reset_peak,
    result_record,
    spawn,
    warm_up,
    warmup_count,
    write_json,
)
from tensordict import TensorDict

CONFIGS = ("stage1", "stage2", "stage2_cached", "torchrl")
ACTION_DIM, STOCH, DETER, HIDDEN, EMBED = 4, 50, 200, 200, 1024
TARGET_STAGE1, TARGET_STAGE2, TARGET_MEMORY_GB, TARGET_BF16 = 0.7, 1.3, 2.5, 1.6
HEADER = (
    f"{'config':<13} {'mode':<6} {'ms/update':>10} {'min ms':>8} {'GFLOP':>7} {'GFLOP/s':>8} {'peak MB':>8} "
    f"{'first ms':>9}   all (ms)"
)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iters", type=int, default=5, help="timed updates per configuration (5)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed updates before timing (2)")
    parser.add_argument("--batch", type=int, default=16, help="sequences per batch (16)")
    parser.add_argument("--length", type=int, default=50, help="target sequence length (50)")
    parser.add_argument("--source-length", type=int, default=None, help="source clip length (length // 2)")
    parser.add_argument("--window", type=int, default=200, help="stage-2 target window length (200)")
    add_run_options(parser, CONFIGS)
    args = parse_run_args(parser, argv)
    if args.source_length is None:
        args.source_length = max(args.length // 2, 2)
    return args


def _pixels(gen: torch.Generator, batch: int, steps: int) -> torch.Tensor:
    return torch.randint(0, 256, (batch, steps, 3, 64, 64), dtype=torch.uint8, generator=gen)


def veorl_batch(args, gen: torch.Generator, stage: str) -> TensorDict:
    """Nested VeoRL batch: target sequences, source clips and (stage 2) the long target window."""
    b, t = args.batch, args.length
    is_init = torch.arange(t).expand(b, t) == 0
    action = torch.rand(b, t, ACTION_DIM, generator=gen) * 2 - 1
    action[:, 0] = 0.0  # DreamerV2 layout: no action leads to the first frame
    reward = torch.randn(b, t, generator=gen)
    target = TensorDict(pixels=_pixels(gen, b, t), action=action, reward=reward, is_init=is_init, batch_size=[b, t])
    data = {
        "target": target,
        "source": TensorDict(pixels=_pixels(gen, b, args.source_length), batch_size=[b, args.source_length]),
    }
    if stage == "stage2":
        data["target_window"] = TensorDict(pixels=_pixels(gen, b, args.window), batch_size=[b, args.window])
    return TensorDict(data, batch_size=[])


def build_veorl(args, gen: torch.Generator, stage: str, device: torch.device | str = "cpu", compiled: bool = False):
    """VeoRL's loss for ``stage`` on ``device`` (weights and batch drawn on the CPU); with ``compiled``, what
    ``model.compile=true`` compiles (``compile_hot_paths``: every RSSM's cell; there is no actor or critic here)."""
    from veorl_torchrl.modules import make_world_model
    from veorl_torchrl.objectives import BehaviorAbstractionLoss, TwoStreamWorldModelLoss
    from veorl_torchrl.trainers.build_models import compile_hot_paths

    world_model = make_world_model(action_dim=ACTION_DIM).to(device)
    loss = BehaviorAbstractionLoss(world_model) if stage == "stage1" else TwoStreamWorldModelLoss(world_model)
    data = veorl_batch(args, gen, "stage1" if stage == "stage1" else "stage2").to(device)
    if stage == "stage2_cached":
        _cache_labels(world_model, data)
    names = compile_hot_paths(world_model) if compiled else []
    return loss, list(world_model.parameters()), data, names


def _cache_labels(world_model, data: TensorDict) -> None:
    """Label the window and the source clips once, in the layout of the label cache (-1 at each slice start)."""
    from veorl_torchrl.data import keys
    from veorl_torchrl.objectives.plan_net import label_window

    for member in (keys.TARGET_WINDOW, keys.SOURCE):
        labels = label_window(world_model, data[member, keys.PIXELS])
        data[member, keys.BAN_LABEL] = torch.cat([torch.full_like(labels[:, :1], -1), labels], 1)


def build_torchrl(args, gen: torch.Generator, device: torch.device | str = "cpu", compiled: bool = False):
    """TorchRL's Dreamer world model (as in its Dreamer example) and ``DreamerModelLoss`` on a TED batch, on
    ``device``; with ``compiled``, its one-step recurrent cells ``RSSMPrior`` and ``RSSMPosterior``."""
    from tensordict.nn import TensorDictModule as Module
    from tensordict.nn import TensorDictSequential
    from torchrl.data import Unbounded
    from torchrl.modules import MLP, ObsDecoder, ObsEncoder, RSSMPosterior, RSSMPrior, RSSMRollout, WorldModelWrapper
    from torchrl.objectives import DreamerModelLoss

    sizes = dict(hidden_dim=HIDDEN, rnn_hidden_dim=DETER, state_dim=STOCH)
    prior = RSSMPrior(action_spec=Unbounded(shape=(ACTION_DIM,)), action_dim=ACTION_DIM, **sizes)
    posterior = RSSMPosterior(obs_embed_dim=EMBED, **sizes)
    rollout = RSSMRollout(
        Module(
            prior,
            in_keys=["state", "belief", "action"],
            out_keys=[("next", "prior_mean"), ("next", "prior_std"), "_", ("next", "belief")],
        ),
        Module(
            posterior,
            in_keys=[("next", "belief"), ("next", "encoded_latents")],
            out_keys=[("next", "posterior_mean"), ("next", "posterior_std"), ("next", "state")],
        ),
    )
    latent = [("next", "state"), ("next", "belief")]
    transition = TensorDictSequential(
        Module(
            ObsEncoder(channels=32, in_channels=3), in_keys=[("next", "pixels")], out_keys=[("next", "encoded_latents")]
        ),
        rollout,
        Module(ObsDecoder(channels=32, latent_dim=STOCH + DETER), in_keys=latent, out_keys=[("next", "reco_pixels")]),
    )
    reward_net = MLP(
        in_features=STOCH + DETER, out_features=1, depth=2, num_cells=HIDDEN, activation_class=torch.nn.ELU
    )
    world_model = WorldModelWrapper(transition, Module(reward_net, in_keys=latent, out_keys=[("next", "reward")]))
    world_model.to(device)
    loss = DreamerModelLoss(world_model).to(device)
    b, t = args.batch, args.length
    data = TensorDict(
        {
            "state": torch.zeros(b, t, STOCH),
            "belief": torch.zeros(b, t, DETER),
            "action": torch.rand(b, t, ACTION_DIM, generator=gen) * 2 - 1,
            ("next", "pixels"): _pixels(gen, b, t).float().div_(255.0),
            ("next", "reward"): torch.randn(b, t, 1, generator=gen),
        },
        batch_size=[b, t],
    ).to(device)
    names = []
    if compiled:
        for name, cell in (("rssm_prior", prior), ("rssm_posterior", posterior)):
            cell.compile()
            names.append(name)
    return (lambda td: loss(td)[0]), list(world_model.parameters()), data, names


def make_update(loss_fn, params, data, bf16: bool, device_type: str = "cpu"):
    """One optimizer update: loss forward (optionally under bf16 autocast on ``device_type``), backward, clip 100,
    Adam step."""
    optimizer = torch.optim.Adam(params, lr=3e-4)

    def update() -> TensorDict:
        ctx = torch.autocast(device_type, dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
        with ctx:
            out = loss_fn(data)
            loss = sum(out[k].sum() for k in out.keys() if k.startswith("loss_"))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 100.0)
        optimizer.step()
        return out

    return update


def run_one(args, device: torch.device) -> dict:
    """Build, warm up, count FLOPs and time one configuration in this process, on ``device``."""
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)  # the batch is drawn on the CPU: the same on every device
    if args.only == "torchrl":
        loss_fn, params, data, names = build_torchrl(args, gen, device, args.compile)
    else:
        loss_fn, params, data, names = build_veorl(args, gen, args.only, device, args.compile)
    update = make_update(loss_fn, params, data, args.bf16, device.type)
    warmup = warmup_count(args, args.compile)
    first = warm_up(update, device, warmup)
    flops = count_flops(update, args.compile)
    reset_peak(device)
    times = []
    for _ in range(args.iters):
        start = clock(device)
        out = update()
        times.append((clock(device) - start) * 1e3)
    extras = {k: round(float(out[k]), 2) for k in ("plan_target_length", "plan_source_length") if k in out.keys()}
    return {**result_record(args, device, times, flops, warmup, first, names), "extras": extras}


_FORWARDED = ("iters", "warmup", "batch", "length", "source_length", "window", "threads", "seed", "device")
_POOLED = ("ms_all", "first_ms_all")


def row(r: dict) -> str:
    name = f"{r['config']:<13} {r['mode']:<6}"
    if "error" in r:
        return f"{name} FAILED: {r['error']}"
    extras = " ".join(f"{k}={v}" for k, v in r["extras"].items())
    return (
        f"{name} {r['ms']:>10.1f} {min(r['ms_all']):>8.1f} {r['gflop']:>7.1f} {r['gflops']:>8.1f} {r['peak_mb']:>8.0f}"
        f" {r['first_ms']:>9.0f}   {' '.join(f'{x:.0f}' for x in r['ms_all'])}  {extras}"
    ).rstrip()


def verdict(value: float, target: float, le: bool = True) -> str:
    ok = value <= target if le else value >= target
    return f"{value:.2f}x (target {'<=' if le else '>='} {target}x: {'met' if ok else 'NOT met'})"


def report(args, results: dict) -> None:
    print(HEADER)
    for r in results.values():
        print(row(r))
    print()
    for mode in [mode_label(bf16, compiled) for bf16, compiled in modes(args)]:
        report_ratios(results, mode)
    for r in results.values():
        if "peak_mb" in r:
            gb, kind = r["peak_mb"] / 1024, "RSS" if r["peak_kind"] == "rss" else "CUDA allocated"
            ok = "met" if gb <= TARGET_MEMORY_GB else "NOT met"
            print(f"{r['mode']} {r['config']} peak {kind}: {gb:.2f} GB (target <= {TARGET_MEMORY_GB} GB: {ok})")
    if args.bf16:
        for compiled in [False, True] if args.compile else [False]:
            report_bf16(results, compiled)
    if args.compile:
        for prec in ["fp32", "bf16"] if args.bf16 else ["fp32"]:
            report_compile(results, prec)


def report_ratios(results: dict, mode: str) -> None:
    """The stages' times over TorchRL's, and the cached-label update's over the labelling one, in one mode."""
    base = results.get(("torchrl", mode), {})
    for stage, target in (("stage1", TARGET_STAGE1), ("stage2", TARGET_STAGE2)):
        ours = results[(stage, mode)]
        if "ms" in ours and "ms" in base:
            by_min = min(ours["ms_all"]) / min(base["ms_all"])
            print(f"{mode} {stage}/torchrl time: {verdict(ours['ms'] / base['ms'], target)}; by min {by_min:.2f}x")
        else:
            print(f"{mode} {stage}/torchrl time: n/a (a run failed)")
    cached, labelled = results.get(("stage2_cached", mode), {}), results.get(("stage2", mode), {})
    if "ms" in cached and "ms" in labelled:
        by_min = min(cached["ms_all"]) / min(labelled["ms_all"])
        print(
            f"{mode} stage2 cached labels / labelling pass: {cached['ms'] / labelled['ms']:.2f}x; by min {by_min:.2f}x"
        )


def report_bf16(results: dict, compiled: bool) -> None:
    """bf16's speed-up over fp32, both eager or (``compiled``) both compiled."""
    fp32_mode, bf16_mode = mode_label(False, compiled), mode_label(True, compiled)
    label = "bf16 speed-up" if not compiled else "bf16+c speed-up over fp32+c"
    for config in CONFIGS:
        fp32, bf16 = results[(config, fp32_mode)], results[(config, bf16_mode)]
        if "ms" not in fp32 or "ms" not in bf16:
            print(f"{label} {config}: n/a ({bf16.get('error', fp32.get('error'))})")
            continue
        speedup, by_min = fp32["ms"] / bf16["ms"], min(fp32["ms_all"]) / min(bf16["ms_all"])
        text = f"{speedup:.2f}x (no target)" if config == "torchrl" else verdict(speedup, TARGET_BF16, le=False)
        print(f"{label} {config}: {text}; by min {by_min:.2f}x")


def report_compile(results: dict, prec: str) -> None:
    """The compiled update's speed-up over the eager one in precision ``prec``, and its first (compiling) update."""
    for config in CONFIGS:
        eager, comp = results[(config, prec)], results[(config, prec + "+c")]
        if "ms" not in eager or "ms" not in comp:
            print(f"compile speed-up {prec} {config}: n/a ({comp.get('error', eager.get('error'))})")
            continue
        speedup, by_min = eager["ms"] / comp["ms"], min(eager["ms_all"]) / min(comp["ms_all"])
        print(
            f"compile speed-up {prec} {config}: {speedup:.2f}x (no target); by min {by_min:.2f}x; first update "
            f"{comp['first_ms'] / 1e3:.1f} s compiled, {eager['first_ms'] / 1e3:.1f} s eager"
        )


def main(argv=None) -> None:
    args = parse_args(argv)
    device = check_device(args.device)
    if args.only is not None:
        result = run_one(args, device)
        print(row(result))
        print("RESULT " + json.dumps(result))
        if args.json:
            write_json(args.json, __file__, args, device, [result])
        return
    where = platform.processor() or platform.machine() if device.type == "cpu" else f"cuda: {device_name(device)}"
    warmup = f"warm-up {warmup_count(args, False)}"
    print(f"# {datetime.datetime.now().isoformat(timespec='seconds')}  python {' '.join(sys.argv)}")
    print(
        f"# torch {torch.__version__}, {where}, threads={args.threads}, "
        f"batch={args.batch}x{args.length}, source={args.batch}x{args.source_length}, "
        f"window={args.batch}x{args.window}, 64x64 RGB, {warmup}, "
        f"median of {args.iters} updates x {args.rounds} round(s)"
    )
    print(f"# {peak_text(device)}; first ms = the first warm-up update (+c: compilation included)")
    results: dict = {}
    for round_index in range(args.rounds):
        for bf16, compiled in modes(args):
            for config in CONFIGS:
                r = spawn(__file__, args, config, bf16, _FORWARDED, compiled)
                print(f"round {round_index}: {row(r)}", file=sys.stderr, flush=True)
                results[(config, r["mode"])] = merge(results.get((config, r["mode"])), r, _POOLED)
    print()
    report(args, results)
    if args.json:
        write_json(args.json, __file__, args, device, list(results.values()))


if __name__ == "__main__":
    main()
