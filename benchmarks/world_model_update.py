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

For each: 2 warm-up updates, then ``--iters`` timed updates. It prints the median (and the minimum) ms/update,
the FLOPs of one update (matmuls and convolutions, forward + backward, counted by
``torch.utils.flop_counter.FlopCounterMode``) divided by the median time, and the peak resident set size of a
subprocess that runs only that configuration. ``--bf16`` also runs every configuration with
``torch.autocast("cpu", dtype=torch.bfloat16)`` around the loss forward and prints the speed-up over fp32.
``--rounds N`` repeats all subprocesses N times, interleaved, and pools their timings (use it on a shared
machine: the minimum is the estimate least disturbed by other load).

Run from the repository root:

    python benchmarks/world_model_update.py [--bf16] [--iters 5] [--threads 2]
    python benchmarks/world_model_update.py --only stage2      # one configuration, in this process
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import platform
import resource
import statistics
import sys
import time

import torch
from flop_counting import flop_counter
from subprocess_runs import merge, spawn
from tensordict import TensorDict

CONFIGS = ("stage1", "stage2", "stage2_cached", "torchrl")
ACTION_DIM, STOCH, DETER, HIDDEN, EMBED = 4, 50, 200, 200, 1024
TARGET_STAGE1, TARGET_STAGE2, TARGET_MEMORY_GB, TARGET_BF16 = 0.7, 1.3, 2.5, 1.6
HEADER = "config   prec   ms/update   min ms   GFLOP  GFLOP/s  peak MB   all (ms)"


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iters", type=int, default=5, help="timed updates per configuration (5)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed updates before timing (2)")
    parser.add_argument("--batch", type=int, default=16, help="sequences per batch (16)")
    parser.add_argument("--length", type=int, default=50, help="target sequence length (50)")
    parser.add_argument("--source-length", type=int, default=None, help="source clip length (length // 2)")
    parser.add_argument("--window", type=int, default=200, help="stage-2 target window length (200)")
    parser.add_argument("--bf16", action="store_true", help="also run under bf16 autocast (with --only: bf16 only)")
    parser.add_argument("--only", choices=CONFIGS, help="run one configuration in this process")
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads (2)")
    parser.add_argument("--rounds", type=int, default=1, help="repeat all configurations, interleaved (1)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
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


def build_veorl(args, gen: torch.Generator, stage: str):
    from veorl_torchrl.modules import make_world_model
    from veorl_torchrl.objectives import BehaviorAbstractionLoss, TwoStreamWorldModelLoss

    world_model = make_world_model(action_dim=ACTION_DIM)
    loss = BehaviorAbstractionLoss(world_model) if stage == "stage1" else TwoStreamWorldModelLoss(world_model)
    data = veorl_batch(args, gen, "stage1" if stage == "stage1" else "stage2")
    if stage == "stage2_cached":
        _cache_labels(world_model, data)
    return loss, list(world_model.parameters()), data


def _cache_labels(world_model, data: TensorDict) -> None:
    """Label the window and the source clips once, in the layout of the label cache (-1 at each slice start)."""
    from veorl_torchrl.data import keys
    from veorl_torchrl.objectives.plan_net import label_window

    for member in (keys.TARGET_WINDOW, keys.SOURCE):
        labels = label_window(world_model, data[member, keys.PIXELS])
        data[member, keys.BAN_LABEL] = torch.cat([torch.full_like(labels[:, :1], -1), labels], 1)


def build_torchrl(args, gen: torch.Generator):
    """TorchRL's Dreamer world model (as in its Dreamer example) and ``DreamerModelLoss`` on a TED batch."""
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
    loss = DreamerModelLoss(world_model)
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
    )
    return (lambda td: loss(td)[0]), list(world_model.parameters()), data


def make_update(loss_fn, params, data, bf16: bool):
    """One optimizer update: loss forward (optionally under bf16 autocast), backward, clip 100, Adam step."""
    optimizer = torch.optim.Adam(params, lr=3e-4)

    def update() -> TensorDict:
        ctx = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
        with ctx:
            out = loss_fn(data)
            loss = sum(out[k].sum() for k in out.keys() if k.startswith("loss_"))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 100.0)
        optimizer.step()
        return out

    return update


def run_one(args) -> dict:
    """Build, warm up, count FLOPs and time one configuration in this process."""
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    if args.only == "torchrl":
        loss_fn, params, data = build_torchrl(args, gen)
    else:
        loss_fn, params, data = build_veorl(args, gen, args.only)
    update = make_update(loss_fn, params, data, args.bf16)
    for _ in range(args.warmup):
        update()
    with flop_counter() as counter:
        update()
    times = []
    for _ in range(args.iters):
        start = time.perf_counter()
        out = update()
        times.append((time.perf_counter() - start) * 1e3)
    median = statistics.median(times)
    flops = counter.get_total_flops()
    extras = {k: round(float(out[k]), 2) for k in ("plan_target_length", "plan_source_length") if k in out.keys()}
    return {
        "config": args.only,
        "precision": "bf16" if args.bf16 else "fp32",
        "ms": median,
        "ms_all": [round(x, 1) for x in times],
        "gflop": flops / 1e9,
        "gflops": flops / 1e9 / (median / 1e3),
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "extras": extras,
    }


_FORWARDED = ("iters", "warmup", "batch", "length", "source_length", "window", "threads", "seed")
_POOLED = ("ms_all",)


def row(r: dict) -> str:
    name = f"{r['config']:<8} {r['precision']:<5}"
    if "error" in r:
        return f"{name} FAILED: {r['error']}"
    extras = " ".join(f"{k}={v}" for k, v in r["extras"].items())
    return (
        f"{name} {r['ms']:>10.1f} {min(r['ms_all']):>8.1f} {r['gflop']:>7.1f} {r['gflops']:>8.1f} {r['peak_mb']:>8.0f}"
        f"   {' '.join(f'{x:.0f}' for x in r['ms_all'])}  {extras}"
    ).rstrip()


def verdict(value: float, target: float, le: bool = True) -> str:
    ok = value <= target if le else value >= target
    return f"{value:.2f}x (target {'<=' if le else '>='} {target}x: {'met' if ok else 'NOT met'})"


def report(args, results: dict) -> None:
    print(HEADER)
    for r in results.values():
        print(row(r))
    print()
    precisions = ["fp32", "bf16"] if args.bf16 else ["fp32"]
    for prec in precisions:
        base = results.get(("torchrl", prec), {})
        for stage, target in (("stage1", TARGET_STAGE1), ("stage2", TARGET_STAGE2)):
            ours = results[(stage, prec)]
            if "ms" in ours and "ms" in base:
                by_min = min(ours["ms_all"]) / min(base["ms_all"])
                print(f"{prec} {stage}/torchrl time: {verdict(ours['ms'] / base['ms'], target)}; by min {by_min:.2f}x")
            else:
                print(f"{prec} {stage}/torchrl time: n/a (a run failed)")
        cached, labelled = results.get(("stage2_cached", prec), {}), results.get(("stage2", prec), {})
        if "ms" in cached and "ms" in labelled:
            by_min = min(cached["ms_all"]) / min(labelled["ms_all"])
            print(
                f"{prec} stage2 cached labels / labelling pass: {cached['ms'] / labelled['ms']:.2f}x; "
                f"by min {by_min:.2f}x"
            )
    for r in results.values():
        if "peak_mb" in r:
            gb = r["peak_mb"] / 1024
            ok = "met" if gb <= TARGET_MEMORY_GB else "NOT met"
            print(f"{r['precision']} {r['config']} peak RSS: {gb:.2f} GB (target <= {TARGET_MEMORY_GB} GB: {ok})")
    if args.bf16:
        for config in CONFIGS:
            fp32, bf16 = results[(config, "fp32")], results[(config, "bf16")]
            if "ms" not in fp32 or "ms" not in bf16:
                print(f"bf16 speed-up {config}: n/a ({bf16.get('error', fp32.get('error'))})")
                continue
            speedup, by_min = fp32["ms"] / bf16["ms"], min(fp32["ms_all"]) / min(bf16["ms_all"])
            text = f"{speedup:.2f}x (no target)" if config == "torchrl" else verdict(speedup, TARGET_BF16, le=False)
            print(f"bf16 speed-up {config}: {text}; by min {by_min:.2f}x")


def main(argv=None) -> None:
    args = parse_args(argv)
    if args.only is not None:
        result = run_one(args)
        print(row(result))
        print("RESULT " + json.dumps(result))
        return
    print(f"# {datetime.datetime.now().isoformat(timespec='seconds')}  python {' '.join(sys.argv)}")
    print(
        f"# torch {torch.__version__}, {platform.processor() or platform.machine()}, threads={args.threads}, "
        f"batch={args.batch}x{args.length}, source={args.batch}x{args.source_length}, "
        f"window={args.batch}x{args.window}, 64x64 RGB, warm-up {args.warmup}, "
        f"median of {args.iters} updates x {args.rounds} round(s)"
    )
    results: dict = {}
    for round_index in range(args.rounds):
        for prec in [False, True] if args.bf16 else [False]:
            for config in CONFIGS:
                r = spawn(__file__, args, config, prec, _FORWARDED)
                print(f"round {round_index}: {row(r)}", file=sys.stderr, flush=True)
                results[(config, r["precision"])] = merge(results.get((config, r["precision"])), r, _POOLED)
    print()
    report(args, results)


if __name__ == "__main__":
    main()
