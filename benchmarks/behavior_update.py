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

For each: 2 warm-up updates, then ``--iters`` timed updates. It prints the median (and the minimum) ms/update,
the split into the actor and the value part, the FLOPs of one update (matmuls, forward + backward, counted by
``torch.utils.flop_counter.FlopCounterMode``, ``addmm_`` included) divided by the median time, and the peak
resident set size of a subprocess that runs only that configuration; then the ratio ``veorl/torchrl`` against the
target (at most 1.0x TorchRL's stock update, the second stream included). For reference, the VeoRL authors' code
took about 1.4 s per update and TorchRL's stock Dreamer about 0.84 s on the machine the target was set on (an
Intel CPU; the host changes between days, so compare ratios). ``--bf16`` also runs every
configuration with ``torch.autocast("cpu", dtype=torch.bfloat16)`` around the loss forwards. ``--rounds N``
repeats all subprocesses N times, interleaved (odd rounds in reverse order), and pools their timings; it also
prints each round's ratio and their median, which a host that drifts between rounds affects least (use it on a
shared machine, and look at the minimum as well as the median).

Run from the repository root:

    python benchmarks/behavior_update.py [--bf16] [--iters 10] [--threads 2]
    python benchmarks/behavior_update.py --only veorl      # one configuration, in this process
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import os
import platform
import resource
import statistics
import sys
import time

import torch
from flop_counting import flop_counter
from subprocess_runs import merge, spawn
from tensordict import TensorDict

CONFIGS = ("veorl", "veorl_persistent", "torchrl")
ACTION_DIM, STOCH, DETER, HIDDEN, UNITS = 4, 50, 200, 200, 400
ACTOR_LAYERS, CRITIC_LAYERS, REWARD_LAYERS = 4, 3, 2
GAMMA, LMBDA, OMEGA, LR, CLIP = 0.99, 0.95, 0.05, 8e-5, 100.0
TARGET_RATIO = 1.0
REFERENCE = "authors' code ~1.4 s/update, TorchRL stock Dreamer ~0.84 s/update where the target was set (given)"
HEADER = "config           prec   ms/update   min ms  actor ms  value ms   GFLOP  GFLOP/s  peak MB   all (ms)"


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
    parser.add_argument("--bf16", action="store_true", help="also run under bf16 autocast (with --only: bf16 only)")
    parser.add_argument("--only", choices=CONFIGS, help="run one configuration in this process")
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads (2)")
    parser.add_argument("--rounds", type=int, default=1, help="repeat all configurations, interleaved (1)")
    parser.add_argument("--seed", type=int, default=0)
    return parser.parse_args(argv)


def start_tensors(args, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """``batch * length`` start states: Gaussian ``stoch`` and a GRU-like ``deter`` in (-1, 1)."""
    n = args.batch * args.length
    return torch.randn(n, STOCH, generator=gen), torch.tanh(torch.randn(n, DETER, generator=gen))


def build_veorl(args, gen: torch.Generator, plan_stream: str):
    """VeoRL's stage-3 losses at the paper's sizes; returns the two update halves' pieces and the batch."""
    from veorl_torchrl.modules import LatentActor, LatentCritic, TwoStreamImagination, make_world_model
    from veorl_torchrl.objectives import ImaginationActorLoss, ImaginationValueLoss, make_target_updater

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
    imagination = TwoStreamImagination(world_model, actor, horizon=args.horizon, plan_stream=plan_stream)
    actor_loss = ImaginationActorLoss(imagination, critic, omega=OMEGA, gamma=GAMMA, lmbda=LMBDA)
    slow_critic = make_target_updater(actor_loss, "hard", interval=100)  # the loss's target params
    value_loss = ImaginationValueLoss(critic)
    stoch, deter = start_tensors(args, gen)
    data = TensorDict(stoch=stoch, deter=deter, batch_size=[stoch.shape[0]])

    def actor_step(td):
        out = actor_loss(td)
        return out["loss_actor"], out

    def value_step(out):
        return value_loss(out)["loss_value"]

    return actor_step, list(actor.parameters()), value_step, list(critic.parameters()), data, slow_critic.step


def build_torchrl(args, gen: torch.Generator):
    """TorchRL's Dreamer actor and value losses on its model-based env, wired as its Dreamer example does."""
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

    action_spec = Bounded(-1.0, 1.0, shape=(ACTION_DIM,))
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
    )
    # What ``set_specs_from_env`` copies from the real (primed) env in the example.
    latent_spec = Composite(state=Unbounded(shape=(STOCH,)), belief=Unbounded(shape=(DETER,)))
    env.observation_spec = latent_spec.clone()
    env.action_spec = action_spec
    env.reward_spec = Unbounded(shape=(1,))
    env.state_spec = latent_spec.clone()

    actor_net = DreamerActor(out_features=ACTION_DIM, depth=ACTOR_LAYERS, num_cells=UNITS)
    actor = SafeProbabilisticTensorDictSequential(
        SafeModule(
            actor_net,
            in_keys=["state", "belief"],
            out_keys=["loc", "scale"],
            spec=Composite(loc=Unbounded(shape=(ACTION_DIM,)), scale=Unbounded(shape=(ACTION_DIM,))),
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
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):  # initialise the lazy actor layers
        value_model(actor(env.reset(data[:2].clone())))
    actor_loss = DreamerActorLoss(actor, value_model, env, imagination_horizon=args.horizon, discount_loss=True)
    actor_loss.make_value_estimator(gamma=GAMMA, lmbda=LMBDA)
    value_loss = DreamerValueLoss(value_model, discount_loss=True, gamma=GAMMA)

    def actor_step(td):
        losses, fake_data = actor_loss(td)
        return losses["loss_actor"], fake_data

    def value_step(fake_data):
        return value_loss(fake_data)[0]["loss_value"]

    return actor_step, list(actor_net.parameters()), value_step, list(value_net.parameters()), data, None


def make_update(pieces, bf16: bool, default_adam: bool = False):
    """One behaviour update: actor loss, backward, clip 100, Adam; then value loss, backward, clip 100, Adam.

    Both configurations step the trainer's optimizer (:func:`veorl_torchrl.trainers.optimizers.adam`, fused where
    torch has a fused kernel), or torch's default Adam with ``default_adam``."""
    from veorl_torchrl.trainers.optimizers import adam

    actor_step, actor_params, value_step, value_params, data, after = pieces
    if default_adam:
        actor_opt, value_opt = torch.optim.Adam(actor_params, lr=LR), torch.optim.Adam(value_params, lr=LR)
    else:
        actor_opt, value_opt = adam(actor_params, LR), adam(value_params, LR)

    def autocast():
        return torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()

    def update() -> tuple[float, float]:
        start = time.perf_counter()
        with autocast():
            loss, out = actor_step(data)
        actor_opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(actor_params, CLIP)
        actor_opt.step()
        middle = time.perf_counter()
        with autocast():
            loss = value_step(out)
        value_opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(value_params, CLIP)
        value_opt.step()
        if after is not None:
            after()
        return (middle - start) * 1e3, (time.perf_counter() - middle) * 1e3

    return update


def run_one(args) -> dict:
    """Build, warm up, count FLOPs and time one configuration in this process."""
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    if args.only == "torchrl":
        pieces = build_torchrl(args, gen)
    else:
        pieces = build_veorl(args, gen, "persistent" if args.only == "veorl_persistent" else "rerooted")
    update = make_update(pieces, args.bf16, args.default_adam)
    for _ in range(args.warmup):
        update()
    with flop_counter() as counter:
        update()
    parts = [update() for _ in range(args.iters)]
    times = [a + v for a, v in parts]
    median = statistics.median(times)
    flops = counter.get_total_flops()
    return {
        "config": args.only,
        "precision": "bf16" if args.bf16 else "fp32",
        "ms": median,
        "ms_all": [round(x, 1) for x in times],
        "round_ms": [round(median, 1)],
        "actor_ms_all": [round(a, 1) for a, _ in parts],
        "value_ms_all": [round(v, 1) for _, v in parts],
        "gflop": flops / 1e9,
        "gflops": flops / 1e9 / (median / 1e3),
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


_FORWARDED = ("iters", "warmup", "batch", "length", "horizon", "ban_projection", "threads", "seed", "default_adam")
_POOLED = ("ms_all", "actor_ms_all", "value_ms_all", "round_ms")


def row(r: dict) -> str:
    name = f"{r['config']:<16} {r['precision']:<5}"
    if "error" in r:
        return f"{name} FAILED: {r['error']}"
    actor, value = statistics.median(r["actor_ms_all"]), statistics.median(r["value_ms_all"])
    return (
        f"{name} {r['ms']:>10.1f} {min(r['ms_all']):>8.1f} {actor:>9.1f} {value:>9.1f} {r['gflop']:>7.1f} "
        f"{r['gflops']:>8.1f} {r['peak_mb']:>8.0f}   {' '.join(f'{x:.0f}' for x in r['ms_all'])}"
    )


def verdict(value: float, target: float) -> str:
    return f"{value:.2f}x (target <= {target}x: {'met' if value <= target else 'NOT met'})"


def report(args, results: dict) -> None:
    print(f"# reference: {REFERENCE}")
    print(HEADER)
    for r in results.values():
        print(row(r))
    print()
    for prec in ["fp32", "bf16"] if args.bf16 else ["fp32"]:
        base = results.get(("torchrl", prec), {})
        for config in CONFIGS[:2]:
            ours = results[(config, prec)]
            if "ms" in ours and "ms" in base:
                by_min = min(ours["ms_all"]) / min(base["ms_all"])
                flop = ours["gflop"] / base["gflop"]
                print(
                    f"{prec} {config}/torchrl time: {verdict(ours['ms'] / base['ms'], TARGET_RATIO)}; "
                    f"by min {by_min:.2f}x; FLOP ratio {flop:.2f}x"
                )
                rounds = [a / b for a, b in zip(ours["round_ms"], base["round_ms"], strict=True)]
                if len(rounds) > 1:
                    print(
                        f"{prec} {config}/torchrl per round: {' '.join(f'{r:.2f}' for r in rounds)}; "
                        f"median {statistics.median(rounds):.2f}x"
                    )
            else:
                print(f"{prec} {config}/torchrl time: n/a (a run failed)")
    if args.bf16:
        for config in CONFIGS:
            fp32, bf16 = results[(config, "fp32")], results[(config, "bf16")]
            if "ms" not in fp32 or "ms" not in bf16:
                print(f"bf16 speed-up {config}: n/a ({bf16.get('error', fp32.get('error'))})")
                continue
            speedup, by_min = fp32["ms"] / bf16["ms"], min(fp32["ms_all"]) / min(bf16["ms_all"])
            print(f"bf16 speed-up {config}: {speedup:.2f}x (no target); by min {by_min:.2f}x")


def main(argv=None) -> None:
    args = parse_args(argv)
    if args.only is not None:
        result = run_one(args)
        print(row(result))
        print("RESULT " + json.dumps(result))
        return
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"# {datetime.datetime.now().isoformat(timespec='seconds')}  python {' '.join(sys.argv)}")
    print(
        f"# torch {torch.__version__}, {platform.processor() or platform.machine()}, threads={args.threads}, "
        f"{args.batch}x{args.length} = {args.batch * args.length} start states, horizon {args.horizon}, "
        f"ban_projection={args.ban_projection}, {'default' if args.default_adam else 'fused'} Adam, "
        f"warm-up {args.warmup}, median of {args.iters} updates x "
        f"{args.rounds} round(s); load average at start {load}"
    )
    results: dict = {}
    for round_index in range(args.rounds):
        for prec in [False, True] if args.bf16 else [False]:
            # odd rounds run the configurations in reverse order, so a drifting host favours none of them
            for config in CONFIGS if round_index % 2 == 0 else CONFIGS[::-1]:
                r = spawn(__file__, args, config, prec, _FORWARDED)
                print(f"round {round_index}: {row(r)}", file=sys.stderr, flush=True)
                results[(config, r["precision"])] = merge(results.get((config, r["precision"])), r, _POOLED)
    print(f"# load average at end {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print()
    report(args, results)


if __name__ == "__main__":
    main()
