"""Time one behaviour (actor + critic) update of VeoRL's stage 3 against TorchRL's stock Dreamer update.

One update is what a stage-3 training step does after its start states are known: the actor loss forward
(the imagination rollout from ``--batch x --length`` start states, ``--horizon`` steps), backward,
gradient-norm clip 100 and an Adam step on the actor; then the value loss forward, backward, clip 100 and an
Adam step on the critic. Both configurations step the same optimizer, the trainer's (fused Adam,
``veorl_torchrl.trainers.optimizers.adam``), or with ``--default-adam`` torch's default Adam. Sizes are the
paper's (``make_world_model(action_dim=4)`` defaults: deter 200,
hidden 200, 50 Gaussian latents, K = 50 codes, reward head 2 x 400; actor 4 x 400, critic 3 x 400,
Meta-World's 4-d actions):

* ``veorl``: :class:`~veorl_torchrl.objectives.ImaginationActorLoss` (two-stream rollout,
  ``plan_stream="rerooted"``, the default: intrinsic reward weight ``omega = 0.05``, ``rho = 0``, lambda-returns
  from the slow critic, differentiable through the imagined states) and
  :class:`~veorl_torchrl.objectives.ImaginationValueLoss` on the trajectory it returns; the slow critic's
  ``step()`` (its ``HardUpdate`` of the loss's target params) is part of the update.
* ``veorl_persistent``: the same with ``plan_stream="persistent"``.
* ``torchrl``: ``torchrl.objectives.DreamerActorLoss`` + ``DreamerValueLoss`` built as TorchRL's Dreamer
  example builds them: ``RSSMPrior`` and an MLP reward (2 x 400) in a ``DreamerEnv`` model-based env
  (``WorldModelWrapper``), ``DreamerActor`` (4 x 400) with a ``TanhNormal``, a value MLP (3 x 400), the TD(lambda)
  estimator from ``make_value_estimator(gamma=0.99, lmbda=0.95)``; same state sizes and start states.

The start states are the same random ``(stoch, deter)`` pairs for every configuration (in a real step they are
the detached posteriors of the world-model batch, which ``start_states`` computes without gradients; that
part is not timed). The world models are untrained and frozen by the losses, as in TorchRL's example.

For each: 2 warm-up updates (``--warmup``, at least 1; the first is timed on its own, ``first ms``), then
``--iters`` timed updates. It prints the median (and the minimum) ms/update, the split into the actor and the value
part, the FLOPs of one update (matmuls, forward + backward, counted by ``torch.utils.flop_counter.FlopCounterMode``
on one more update, ``addmm_`` included) divided by the median time, and the peak memory (``peak MB``): on the CPU
the peak resident set size of a subprocess that runs only that configuration, on CUDA
``torch.cuda.max_memory_allocated()`` over the timed updates (reset after warm-up); then the ratio
``veorl/torchrl`` against the target (at most 1.0x TorchRL's stock update, the second stream included). For
reference, the VeoRL authors' code took about 1.4 s per update and TorchRL's stock Dreamer about 0.84 s on the
machine the target was set on (an Intel CPU; the host changes between days, so compare ratios). ``--bf16`` also
runs every configuration with ``torch.autocast(<device>, dtype=torch.bfloat16)`` around the loss forwards.
``--rounds N`` repeats all subprocesses N times, interleaved (odd rounds in reverse order), and pools their
timings; it also prints each round's ratio and their median, which a host that drifts between rounds affects
least (use it on a shared machine, and look at the minimum as well as the median).

``--device cuda`` runs everything (modules, start states, Adam state, TorchRL's ``DreamerEnv``) on the GPU; the
weights and the start states are drawn on the CPU from the same seeds and then moved (TorchRL's lazy actor layers
are initialised on the CPU first). Timers read after ``torch.cuda.synchronize()``.

``--compile`` also runs every configuration (and precision) with its hot modules compiled in place by
``nn.Module.compile()`` (rows ``fp32+c`` / ``bf16+c``): for the VeoRL configurations exactly what
``model.compile=true`` compiles, ``veorl_torchrl.trainers.build_models.compile_hot_paths`` (the recurrent cell,
``LayerNormGRUCell``, of each RSSM: the trunk net's and the plan net's; the actor's and the critic's MLPs,
``actor.net`` and ``critic.net``); for ``torchrl`` the comparable pieces: the imagination's one-step cell
``RSSMPrior`` (input projection, ``GRUCell``, prior head), the ``DreamerActor`` network and the value MLP. The
reward heads and the distributions stay eager on both sides. With ``--compile`` every run, eager ones too, warms
up for at least 3 updates (the first calls compile, and a change of ``requires_grad`` compiles again); ``first ms``
of a compiled row is its first update with the compilation (inductor's on-disk cache shortens it on a rerun). The
FLOPs of a compiled row are counted on an eager run of the same update
(``torch.compiler.set_stance("force_eager")``).

``--json PATH`` writes the result rows and the run's header (device name, torch version, flags) to PATH (via
``PATH.tmp`` and ``os.replace``), for a driver that gathers several runs.

Run from the repository root:

    python benchmarks/behavior_update.py [--bf16] [--compile] [--device cuda] [--iters 10] [--threads 2]
    python benchmarks/behavior_update.py --only veorl      # one configuration, in this process
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import os
import platform
import statistics
import sys
from collections.abc import Callable
from typing import NamedTuple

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

CONFIGS = ("veorl", "veorl_persistent", "torchrl")
ACTION_DIM, STOCH, DETER, HIDDEN, UNITS = 4, 50, 200, 200, 400
ACTOR_LAYERS, CRITIC_LAYERS, REWARD_LAYERS = 4, 3, 2
GAMMA, LMBDA, OMEGA, LR, CLIP = 0.99, 0.95, 0.05, 8e-5, 100.0
TARGET_RATIO = 1.0
REFERENCE = "authors' code ~1.4 s/update, TorchRL stock Dreamer ~0.84 s/update where the target was set (given)"
HEADER = (
    f"{'config':<16} {'mode':<6} {'ms/update':>10} {'min ms':>8} {'actor ms':>9} {'value ms':>9} {'GFLOP':>7} "
    f"{'GFLOP/s':>8} {'peak MB':>8} {'first ms':>9}   all (ms)"
)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iters", type=int, default=10, help="timed updates per configuration (10)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed updates before timing (2)")
    parser.add_argument("--batch", type=int, default=16, help="sequences per batch (16)")
    parser.add_argument("--length", type=int, default=50, help="sequence length (50): batch x length start states")
    parser.add_argument("--horizon", type=int, default=15, help="imagination horizon (15)")
    parser.add_argument(
        "--ban-projection",
        choices=("identity", "mlp"),
        default="identity",
        help="BAN code form: 'identity' (paper, default: codes of size 2 x 1024) or 'mlp' (reference code, size 8)",
    )
    parser.add_argument(
        "--default-adam",
        action="store_true",
        help="step torch's default (unfused) Adam in both configurations instead of the trainer's fused one",
    )
    add_run_options(parser, CONFIGS)
    return parse_run_args(parser, argv)


class Pieces(NamedTuple):
    """What :func:`make_update` steps: the actor half (loss forward and parameters), the value half, the start
    states, what runs after both (the slow critic's step, or None), and the names of the compiled modules."""

    actor_step: Callable
    actor_params: list
    value_step: Callable
    value_params: list
    data: TensorDict
    after: Callable | None
    compiled: list[str]


def start_tensors(args, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """``batch * length`` start states: Gaussian ``stoch`` and a GRU-like ``deter`` in (-1, 1)."""
    n = args.batch * args.length
    return torch.randn(n, STOCH, generator=gen), torch.tanh(torch.randn(n, DETER, generator=gen))


def build_veorl(
    args, gen: torch.Generator, plan_stream: str, device: torch.device | str = "cpu", compiled: bool = False
):
    """VeoRL's stage-3 losses at the paper's sizes on ``device`` (weights and start states drawn on the CPU); returns
    the update's :class:`Pieces`, the compiled modules' names among them: with ``compiled``, what
    ``model.compile=true`` compiles (``compile_hot_paths``: every RSSM's cell, the actor's and the critic's MLPs)."""
    from veorl_torchrl.modules import LatentActor, LatentCritic, TwoStreamImagination, make_world_model
    from veorl_torchrl.objectives import ImaginationActorLoss, ImaginationValueLoss, make_target_updater
    from veorl_torchrl.trainers.build_models import compile_hot_paths

    world_model = make_world_model(
        action_dim=ACTION_DIM,
        deter_dim=DETER,
        hidden_dim=HIDDEN,
        stoch_dim=STOCH,
        num_codes=50,
        units=UNITS,
        reward_layers=REWARD_LAYERS,
        ban_projection=args.ban_projection,
    )
    feature_dim, code_dim = world_model.trunk.feature_dim, world_model.ban.code_dim
    actor = LatentActor(feature_dim, code_dim, ACTION_DIM, layers=ACTOR_LAYERS, units=UNITS)
    critic = LatentCritic(feature_dim, code_dim, layers=CRITIC_LAYERS, units=UNITS)
    for module in (world_model, actor, critic):  # as build_models: on the device, compiled, then the losses
        module.to(device)
    names = compile_hot_paths(world_model, actor, critic) if compiled else []
    imagination = TwoStreamImagination(world_model, actor, horizon=args.horizon, plan_stream=plan_stream)
    actor_loss = ImaginationActorLoss(imagination, critic, omega=OMEGA, gamma=GAMMA, lmbda=LMBDA)
    if actor_loss.return_scale is not None:  # its buffers, as build_losses moves them
        actor_loss.return_scale.to(device)
    slow_critic = make_target_updater(actor_loss, "hard", interval=100)  # the loss's target params
    value_loss = ImaginationValueLoss(critic)
    stoch, deter = start_tensors(args, gen)
    data = TensorDict(stoch=stoch, deter=deter, batch_size=[stoch.shape[0]]).to(device)

    def actor_step(td):
        out = actor_loss(td)
        return out["loss_actor"], out

    def value_step(out):
        return value_loss(out)["loss_value"]

    return Pieces(
        actor_step, list(actor.parameters()), value_step, list(critic.parameters()), data, slow_critic.step, names
    )


def build_torchrl(args, gen: torch.Generator, device: torch.device | str = "cpu", compiled: bool = False):
    """TorchRL's Dreamer actor and value losses on its model-based env, wired as its Dreamer example does, on
    ``device`` (weights drawn on the CPU); with ``compiled``, its ``RSSMPrior`` (the imagination's one-step cell), the
    ``DreamerActor`` network and the value MLP are compiled. Returns the update's :class:`Pieces`."""
    from tensordict.nn import (
        InteractionType,
        ProbabilisticTensorDictModule,
        ProbabilisticTensorDictSequential,
        TensorDictModule,
    )
    from torchrl.data import Bounded, Composite, Unbounded
    from torchrl.envs.model_based.dreamer import DreamerEnv
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    from torchrl.modules import (
        MLP,
        DreamerActor,
        IndependentNormal,
        RSSMPrior,
        SafeModule,
        SafeProbabilisticModule,
        SafeProbabilisticTensorDictSequential,
        SafeSequential,
        TanhNormal,
        WorldModelWrapper,
    )
    from torchrl.objectives import DreamerActorLoss, DreamerValueLoss

    action_spec = Bounded(-1.0, 1.0, shape=(ACTION_DIM,), device=device)
    prior = RSSMPrior(
        action_spec=action_spec, hidden_dim=HIDDEN, rnn_hidden_dim=DETER, state_dim=STOCH, action_dim=ACTION_DIM
    )
    reward_net = MLP(
        in_features=STOCH + DETER, out_features=1, depth=REWARD_LAYERS, num_cells=UNITS, activation_class=torch.nn.ELU
    )
    transition = SafeSequential(
        SafeModule(prior, in_keys=["state", "belief", "action"], out_keys=["_", "_", "state", "belief"])
    )
    reward_model = SafeProbabilisticTensorDictSequential(
        SafeModule(reward_net, in_keys=["state", "belief"], out_keys=["loc"]),
        SafeProbabilisticModule(
            in_keys=["loc"],
            out_keys=["reward"],
            distribution_class=IndependentNormal,
            distribution_kwargs={"scale": 1.0, "event_dim": 1},
        ),
    )
    env = DreamerEnv(
        world_model=WorldModelWrapper(transition, reward_model),
        prior_shape=torch.Size([STOCH]),
        belief_shape=torch.Size([DETER]),
        device=device,
    )
    # What ``set_specs_from_env`` copies from the real (primed) env in the example.
    latent_spec = Composite(state=Unbounded(shape=(STOCH,)), belief=Unbounded(shape=(DETER,))).to(device)
    env.observation_spec = latent_spec.clone()
    env.action_spec = action_spec
    env.reward_spec = Unbounded(shape=(1,), device=device)
    env.state_spec = latent_spec.clone()

    actor_net = DreamerActor(out_features=ACTION_DIM, depth=ACTOR_LAYERS, num_cells=UNITS)
    actor = SafeProbabilisticTensorDictSequential(
        SafeModule(
            actor_net,
            in_keys=["state", "belief"],
            out_keys=["loc", "scale"],
            spec=Composite(loc=Unbounded(shape=(ACTION_DIM,)), scale=Unbounded(shape=(ACTION_DIM,))).to(device),
        ),
        SafeProbabilisticModule(
            in_keys=["loc", "scale"],
            out_keys=["action"],
            default_interaction_type=InteractionType.RANDOM,
            distribution_class=TanhNormal,
            distribution_kwargs={"tanh_loc": True},
            spec=Composite(action=action_spec),
        ),
    )
    value_net = MLP(
        in_features=STOCH + DETER, out_features=1, depth=CRITIC_LAYERS, num_cells=UNITS, activation_class=torch.nn.ELU
    )
    value_model = ProbabilisticTensorDictSequential(
        TensorDictModule(value_net, in_keys=["state", "belief"], out_keys=["loc"]),
        ProbabilisticTensorDictModule(
            in_keys=["loc"],
            out_keys=["state_value"],
            distribution_class=IndependentNormal,
            distribution_kwargs={"scale": 1.0, "event_dim": 1},
        ),
    )
    stoch, deter = start_tensors(args, gen)
    data = TensorDict(state=stoch, belief=deter, batch_size=[stoch.shape[0]])
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):  # initialise the lazy actor layers (CPU)
        value_model(actor(data[:2].clone()))
    actor.to(device)
    value_model.to(device)
    data = data.to(device)
    names = []
    if compiled:
        for name, module in (("rssm_prior", prior), ("actor_net", actor_net), ("value_net", value_net)):
            module.compile()
            names.append(name)
    actor_loss = DreamerActorLoss(actor, value_model, env, imagination_horizon=args.horizon, discount_loss=True)
    actor_loss.make_value_estimator(gamma=GAMMA, lmbda=LMBDA)
    value_loss = DreamerValueLoss(value_model, discount_loss=True, gamma=GAMMA)

    def actor_step(td):
        losses, fake_data = actor_loss(td)
        return losses["loss_actor"], fake_data

    def value_step(fake_data):
        return value_loss(fake_data)[0]["loss_value"]

    return Pieces(actor_step, list(actor_net.parameters()), value_step, list(value_net.parameters()), data, None, names)


def make_update(pieces: Pieces, bf16: bool, default_adam: bool = False, device: torch.device | None = None):
    """One behaviour update: actor loss, backward, clip 100, Adam; then value loss, backward, clip 100, Adam.

    Both configurations step the trainer's optimizer (:func:`veorl_torchrl.trainers.optimizers.adam`, fused where
    torch has a fused kernel), or torch's default Adam with ``default_adam``. bf16 autocast and the timers are those of
    ``device`` (the CPU by default; on CUDA the timers synchronise first)."""
    from veorl_torchrl.trainers.optimizers import adam

    actor_step, actor_params, value_step, value_params, data, after = pieces[:6]
    if default_adam:
        actor_opt, value_opt = torch.optim.Adam(actor_params, lr=LR), torch.optim.Adam(value_params, lr=LR)
    else:
        actor_opt, value_opt = adam(actor_params, LR), adam(value_params, LR)

    device = device or torch.device("cpu")

    def autocast():
        return torch.autocast(device.type, dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()

    def update() -> tuple[float, float]:
        start = clock(device)
        with autocast():
            loss, out = actor_step(data)
        actor_opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(actor_params, CLIP)
        actor_opt.step()
        middle = clock(device)
        with autocast():
            loss = value_step(out)
        value_opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(value_params, CLIP)
        value_opt.step()
        if after is not None:
            after()
        return (middle - start) * 1e3, (clock(device) - middle) * 1e3

    return update


def run_one(args, device: torch.device) -> dict:
    """Build, warm up, count FLOPs and time one configuration in this process, on ``device``."""
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)  # start states drawn on the CPU: the same on every device
    if args.only == "torchrl":
        pieces = build_torchrl(args, gen, device, args.compile)
    else:
        stream = "persistent" if args.only == "veorl_persistent" else "rerooted"
        pieces = build_veorl(args, gen, stream, device, args.compile)
    update = make_update(pieces, args.bf16, args.default_adam, device)
    warmup = warmup_count(args, args.compile)
    first = warm_up(update, device, warmup)
    flops = count_flops(update, args.compile)
    reset_peak(device)
    parts = [update() for _ in range(args.iters)]
    record = result_record(args, device, [a + v for a, v in parts], flops, warmup, first, pieces.compiled)
    return {
        **record,
        "round_ms": [round(record["ms"], 1)],
        "actor_ms_all": [round(a, 1) for a, _ in parts],
        "value_ms_all": [round(v, 1) for _, v in parts],
    }


_FORWARDED = (
    "iters", "warmup", "batch", "length", "horizon", "ban_projection", "threads", "seed", "default_adam", "device"
)  # fmt: skip
_POOLED = ("ms_all", "actor_ms_all", "value_ms_all", "round_ms", "first_ms_all")


def row(r: dict) -> str:
    name = f"{r['config']:<16} {r['mode']:<6}"
    if "error" in r:
        return f"{name} FAILED: {r['error']}"
    actor, value = statistics.median(r["actor_ms_all"]), statistics.median(r["value_ms_all"])
    return (
        f"{name} {r['ms']:>10.1f} {min(r['ms_all']):>8.1f} {actor:>9.1f} {value:>9.1f} {r['gflop']:>7.1f} "
        f"{r['gflops']:>8.1f} {r['peak_mb']:>8.0f} {r['first_ms']:>9.0f}   {' '.join(f'{x:.0f}' for x in r['ms_all'])}"
    )


def verdict(value: float, target: float) -> str:
    return f"{value:.2f}x (target <= {target}x: {'met' if value <= target else 'NOT met'})"


def report(args, results: dict) -> None:
    print(f"# reference: {REFERENCE}")
    print(HEADER)
    for r in results.values():
        print(row(r))
    print()
    for mode in [mode_label(bf16, compiled) for bf16, compiled in modes(args)]:
        report_ratios(results, mode)
    if args.bf16:
        for compiled in [False, True] if args.compile else [False]:
            report_speedup(results, mode_label(False, compiled), mode_label(True, compiled))
    if args.compile:
        for prec in ["fp32", "bf16"] if args.bf16 else ["fp32"]:
            report_speedup(results, prec, prec + "+c")


def report_ratios(results: dict, mode: str) -> None:
    """VeoRL's update time over TorchRL's in one mode: pooled, by minimum, per round; and the FLOP ratio."""
    base = results.get(("torchrl", mode), {})
    for config in CONFIGS[:2]:
        ours = results[(config, mode)]
        if "ms" not in ours or "ms" not in base:
            print(f"{mode} {config}/torchrl time: n/a (a run failed)")
            continue
        by_min = min(ours["ms_all"]) / min(base["ms_all"])
        flop = ours["gflop"] / base["gflop"]
        print(
            f"{mode} {config}/torchrl time: {verdict(ours['ms'] / base['ms'], TARGET_RATIO)}; "
            f"by min {by_min:.2f}x; FLOP ratio {flop:.2f}x"
        )
        rounds = [a / b for a, b in zip(ours["round_ms"], base["round_ms"], strict=True)]
        if len(rounds) > 1:
            print(
                f"{mode} {config}/torchrl per round: {' '.join(f'{r:.2f}' for r in rounds)}; "
                f"median {statistics.median(rounds):.2f}x"
            )


def report_speedup(results: dict, slow: str, fast: str) -> None:
    """Mode ``fast``'s speed-up over mode ``slow`` (bf16 over fp32, or compiled over eager) per configuration."""
    if fast == "bf16":
        label = "bf16 speed-up"
    elif fast.endswith("+c") and slow == fast[:-2]:
        label = f"compile speed-up {slow}"
    else:
        label = f"{fast} speed-up over {slow}"
    for config in CONFIGS:
        before, after = results[(config, slow)], results[(config, fast)]
        if "ms" not in before or "ms" not in after:
            print(f"{label} {config}: n/a ({after.get('error', before.get('error'))})")
            continue
        speedup, by_min = before["ms"] / after["ms"], min(before["ms_all"]) / min(after["ms_all"])
        first = ""
        if label.startswith("compile"):
            first = f"; first update {after['first_ms'] / 1e3:.1f} s compiled, {before['first_ms'] / 1e3:.1f} s eager"
        print(f"{label} {config}: {speedup:.2f}x (no target); by min {by_min:.2f}x{first}")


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
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    where = platform.processor() or platform.machine() if device.type == "cpu" else f"cuda: {device_name(device)}"
    warmup = f"warm-up {warmup_count(args, False)}"
    print(f"# {datetime.datetime.now().isoformat(timespec='seconds')}  python {' '.join(sys.argv)}")
    print(
        f"# torch {torch.__version__}, {where}, threads={args.threads}, "
        f"{args.batch}x{args.length} = {args.batch * args.length} start states, horizon {args.horizon}, "
        f"ban_projection={args.ban_projection}, {'default' if args.default_adam else 'fused'} Adam, "
        f"{warmup}, median of {args.iters} updates x "
        f"{args.rounds} round(s); load average at start {load}"
    )
    print(f"# {peak_text(device)}; first ms = the first warm-up update (+c: compilation included)")
    results: dict = {}
    for round_index in range(args.rounds):
        for bf16, compiled in modes(args):
            # odd rounds run the configurations in reverse order, so a drifting host favours none of them
            for config in CONFIGS if round_index % 2 == 0 else CONFIGS[::-1]:
                r = spawn(__file__, args, config, bf16, _FORWARDED, compiled)
                print(f"round {round_index}: {row(r)}", file=sys.stderr, flush=True)
                results[(config, r["mode"])] = merge(results.get((config, r["mode"])), r, _POOLED)
    print(f"# load average at end {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print()
    report(args, results)
    if args.json:
        write_json(args.json, __file__, args, device, list(results.values()))


if __name__ == "__main__":
    main()
