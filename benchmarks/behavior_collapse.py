"""Does behaviour learning in imagination collapse, and do the guards against model exploitation stop it?

A tuning measurement (seed 100 only) on the procedural synthetic world (:mod:`veorl_torchrl.testing.synthetic`):
a small two-stream world model with a 5-head reward ensemble is trained briefly (stage 1 then stage 2, with
``intrinsic_action_dependence.train``: the same sizes, optimiser and batches as that benchmark), then the
stage-3 actor and critic are trained from scratch on it, for each algorithm (VeoRL's two-stream rollout and the
offline DreamerV2 trunk-only rollout) and each setting:

* ``baseline``: today's objective (``eta = 1e-4``, no normalisation, the ensemble's mean reward);
* ``percentile``: ``return_norm="percentile"`` (DreamerV3's ``max(1, S)``);
* ``entropy``: ``entropy_scale="return_scale"`` (``eta * max(1, S)``, the returns unscaled; it does not combine
  with ``percentile``, which would count ``S`` twice);
* ``pessimism``: ``baseline`` with ``pessimism = 1`` (reward ``mean - 1 * std`` over the 5 heads);
* ``percentile+pessimism``: both.

Each runs at the world's reward scale (rewards in ``[-1.4, 0]``, the ``[0, 1]``-sized rewards ``eta = 1e-4`` was
set for) and at 10 times it (Meta-World pays up to 10 per step): the reward heads' output layers multiplied by 10,
the world model otherwise the same. Every setting starts from the same world model, the same actor and critic
initialisation and the same stream of start batches. Recorded: the actor's entropy over the updates, the imagined
lambda-return and per-step reward against the data's reward scale, and the model-exploitation gap: the actor's
imagined action sequences from held-out start states (whose true object position and goal are known) are replayed
open-loop in the true dynamics, and the world model's predicted reward (the ensemble mean) is compared with the
true reward of the same actions. The synthetic reward ``-||p - goal|| / size`` is at most 0.

Run from the repository root (about 10 minutes on a 2-core CPU at the defaults):

    python benchmarks/behavior_collapse.py                    # seed 100, writes benchmarks/results/
    python benchmarks/behavior_collapse.py --policy-updates 50 --updates-stage1 20 --updates-stage2 20 --out /tmp/bc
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
from intrinsic_action_dependence import IMAGE_SIZE, MODEL, add_world_model_args, train
from tensordict import TensorDict
from tqdm import tqdm

from veorl_torchrl.data import keys
from veorl_torchrl.modules import LatentActor, LatentCritic, TwoStreamImagination, VeoRLWorldModel
from veorl_torchrl.objectives import ImaginationActorLoss, ImaginationValueLoss, make_target_updater
from veorl_torchrl.objectives.actor_critic import frozen, start_states
from veorl_torchrl.testing import target_batch, tiny_world_model
from veorl_torchrl.testing.synthetic import TARGET_STYLE, render_frames, rollout, smooth_actions
from veorl_torchrl.trainers.optimizers import adam

RESULTS = Path(__file__).resolve().parent / "results"
HEADS = 5
SETTINGS = {
    "baseline": {},
    "percentile": {"return_norm": "percentile"},
    "entropy": {"entropy_scale": "return_scale"},
    "pessimism": {"pessimism": 1.0},
    "percentile+pessimism": {"return_norm": "percentile", "pessimism": 1.0},
}
ALGORITHMS = ("veorl", "dreamerv2")
CURVE_EVERY = 25


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_world_model_args(parser, stage1=250, stage2=400)
    parser.add_argument("--policy-updates", type=int, default=250, help="stage-3 updates per setting (250)")
    parser.add_argument("--policy-batch", type=int, default=8, help="stage-3 start sequences per update (8)")
    parser.add_argument("--policy-length", type=int, default=8, help="stage-3 start sequence length (8)")
    parser.add_argument("--horizon", type=int, default=14, help="imagination horizon H (14)")
    parser.add_argument("--actor-lr", type=float, default=8e-5, help="actor and critic Adam lr (8e-5, the paper's)")
    parser.add_argument("--eta", type=float, default=1e-4, help="entropy_coef (1e-4, DreamerV2's)")
    parser.add_argument("--held-out", type=int, default=64, help="held-out start states of the true replay (64)")
    parser.add_argument("--reward-scales", default="1,10", help="reward scales s: heads' outputs times s (1,10)")
    parser.add_argument("--settings", default=",".join(SETTINGS), help="comma-separated settings to run")
    parser.add_argument("--algorithms", default=",".join(ALGORITHMS), help="veorl,dreamerv2")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (1: see intrinsic_action_dependence)")
    parser.add_argument(
        "--out", type=Path, default=RESULTS, help="folder of behavior_collapse.txt (benchmarks/results)"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    return parser.parse_args(argv)


def held_out_episodes(batch: int, length: int, seed: int) -> tuple[TensorDict, torch.Tensor, torch.Tensor]:
    """Target episodes (as :func:`~veorl_torchrl.testing.target_batch` draws them) with their true object positions
    ``[B, T, 2]`` and goals ``[B, 2]``, so that actions can be replayed in the true dynamics from their last frame."""
    gen = torch.Generator().manual_seed(seed)
    half = TARGET_STYLE.half_extent(IMAGE_SIZE)
    span = IMAGE_SIZE - 2.0 * half
    start = half + span * torch.rand(batch, 2, generator=gen)
    goal = half + span * torch.rand(batch, 2, generator=gen)
    actions = smooth_actions(batch, length, generator=gen)
    positions = rollout(actions, start, image_size=IMAGE_SIZE)
    reward = -(positions - goal[:, None]).norm(dim=-1) / IMAGE_SIZE
    reward[:, 0] = 0.0
    is_init = torch.zeros(batch, length, dtype=torch.bool)
    is_init[:, 0] = True
    episode = TensorDict(
        {
            keys.PIXELS: render_frames(positions, goal, image_size=IMAGE_SIZE),
            keys.ACTION: actions,
            keys.REWARD: reward,
            keys.IS_INIT: is_init,
        },
        batch_size=[batch, length],
    )
    return episode, positions, goal


def true_rewards(actions: torch.Tensor, position: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """The true rewards ``[B, H]`` of arriving at each state when ``actions`` ``[B, H, 2]`` are applied from
    ``position`` ``[B, 2]`` (the synthetic world's dynamics: ``p' = clip(p + speed * size * a)``)."""
    padded = torch.cat([torch.zeros_like(actions[:, :1]), actions], 1)  # rollout does not apply row 0
    path = rollout(padded.clamp(-1.0, 1.0), position, image_size=IMAGE_SIZE)[:, 1:]
    return -(path - goal[:, None]).norm(dim=-1) / IMAGE_SIZE


def scaled_rewards(world_model: VeoRLWorldModel, scale: float) -> VeoRLWorldModel:
    """A copy whose reward heads predict ``scale`` times the reward (every member's output layer scaled)."""
    world_model = copy.deepcopy(world_model)
    with torch.no_grad():
        for head in getattr(world_model.reward_head, "heads", [world_model.reward_head]):
            out = head.net[-1]
            out.weight.mul_(scale)
            out.bias.mul_(scale)
    return world_model


def build_behavior(world_model: VeoRLWorldModel, algorithm: str, setting: dict, args: argparse.Namespace, seed: int):
    """Actor, critic, slow critic and the two stage-3 losses of one (algorithm, setting), seeded alike."""
    torch.manual_seed(seed)
    veorl = algorithm == "veorl"
    feature, code = world_model.trunk.feature_dim, world_model.ban.code_dim
    units = MODEL["units"]
    actor = LatentActor(feature, code, 2, units=units, layers=4, use_latent=veorl)
    critic = LatentCritic(feature, code, units=units, layers=3, use_latent=veorl)
    imagination = TwoStreamImagination(
        world_model,
        actor,
        horizon=args.horizon,
        plan_stream="rerooted" if veorl else "none",
        pessimism=setting.get("pessimism", 0.0),
    )
    actor_loss = ImaginationActorLoss(
        imagination,
        critic,
        omega=0.05 if veorl else 0.0,  # the paper's Meta-World omega
        entropy_coef=args.eta,
        return_norm=setting.get("return_norm", "none"),
        entropy_scale=setting.get("entropy_scale", "none"),
    )
    slow = make_target_updater(actor_loss, "hard", interval=100)  # the slow critic: the loss's target params
    return actor, critic, slow, imagination, actor_loss, ImaginationValueLoss(critic)


def train_behavior(world_model, algorithm, name, setting, args, held_out, scale, bar) -> dict:
    """``policy_updates`` actor and critic updates (clip 100, Adam lr 8e-5, eps 1e-5); the curves and the replay."""
    actor, critic, slow, imagination, actor_loss, value_loss = build_behavior(
        world_model, algorithm, setting, args, args.seed + 10
    )
    actor_opt, value_opt = adam(actor.parameters(), args.actor_lr, 1e-5), adam(critic.parameters(), args.actor_lr, 1e-5)
    data = torch.Generator().manual_seed(args.seed + 11)  # the same start batches for every setting
    curve: list[dict[str, float]] = []
    started = time.perf_counter()
    for update in range(args.policy_updates):
        batch = target_batch(args.policy_batch, args.policy_length, image_size=IMAGE_SIZE, seed=data)
        out = actor_loss(start_states(world_model, batch))
        actor_opt.zero_grad(set_to_none=True)
        out["loss_actor"].backward()
        torch.nn.utils.clip_grad_norm_(actor.parameters(), 100.0)
        actor_opt.step()
        value = value_loss(out)
        value_opt.zero_grad(set_to_none=True)
        value["loss_value"].backward()
        torch.nn.utils.clip_grad_norm_(critic.parameters(), 100.0)
        value_opt.step()
        slow.step()
        row = {k: float(out[k]) for k in ("entropy", "return_mean", "return_spread", "reward_task") if k in out.keys()}
        for k in ("return_scale", "reward_disagreement"):
            if k in out.keys():
                row[k] = float(out[k])
        curve.append(row)
        bar.update(1)
        if update % 10 == 0:
            bar.set_postfix({"run": f"{algorithm}/{name}", "H": f"{row['entropy']:.2f}"}, refresh=False)
    seconds = time.perf_counter() - started
    return {"curve": curve, "seconds": seconds, **replay(world_model, imagination, held_out, scale)}


@torch.no_grad()
def replay(world_model: VeoRLWorldModel, imagination: TwoStreamImagination, held_out, scale) -> dict[str, float]:
    """The actor's imagined actions from the held-out starts, replayed in the true dynamics: the model's predicted
    (ensemble-mean) reward of the imagined states against the true reward of the same actions."""
    episode, positions, goal = held_out
    starts = start_states(world_model, episode).reshape(episode.batch_size)[:, -1]
    generator_state = torch.get_rng_state()
    torch.manual_seed(12345)  # the same draws for every setting
    with frozen(world_model):
        traj = imagination(starts)
    torch.set_rng_state(generator_state)
    predicted = world_model.reward_head(traj["feature"][:, 1:])
    true = scale * true_rewards(traj["action"][:, :-1], positions[:, -1], goal)
    return {
        "imagined_reward": float(predicted.mean()),
        "true_reward": float(true.mean()),
        "gap": float((predicted - true).mean()),
        "positive_share": float((predicted > 0).float().mean()),
    }


def summarise(name: str, algorithm: str, scale: float, result: dict) -> list[str]:
    curve = result["curve"]
    tail = curve[-20:]

    def mean(key: str) -> float:
        values = [row[key] for row in tail if key in row]
        return sum(values) / len(values) if values else math.nan

    marks = [0, min(50, len(curve) - 1), min(100, len(curve) - 1), len(curve) - 1]
    return [
        algorithm,
        f"{scale:g}",
        name,
        *(f"{curve[i]['entropy']:.2f}" for i in marks),
        f"{min(row['entropy'] for row in curve):.2f}",
        f"{mean('return_mean'):.3g}",
        f"{mean('return_spread'):.3g}",
        f"{mean('reward_task'):.3g}",
        f"{result['imagined_reward']:.3g}",
        f"{result['true_reward']:.3g}",
        f"{result['gap']:+.3g}",
        f"{mean('reward_disagreement'):.3g}",
        f"{result['seconds']:.0f}",
    ]


def run(args: argparse.Namespace) -> list[str]:
    started = time.perf_counter()
    when = datetime.datetime.now().isoformat(timespec="seconds")
    command = "python " + " ".join(shlex.quote(a) for a in ["benchmarks/behavior_collapse.py", *sys.argv[1:]])
    settings = {name: SETTINGS[name] for name in args.settings.split(",")}
    algorithms = args.algorithms.split(",")
    torch.manual_seed(args.seed)
    world_model = tiny_world_model(2, image_size=IMAGE_SIZE, reward_ensemble=HEADS, **MODEL)
    summary = train(world_model, args, torch.Generator().manual_seed(args.seed + 1))
    train_s = time.perf_counter() - started
    held_out = held_out_episodes(args.held_out, args.length, args.seed + 2)
    data = target_batch(64, args.length, image_size=IMAGE_SIZE, seed=args.seed + 3)[keys.REWARD][:, 1:]
    data_reward, data_std = float(data.mean()), float(data.std())
    gamma = 0.99
    results = {}
    scales = [float(s) for s in args.reward_scales.split(",")]
    total = len(scales) * len(settings) * len(algorithms) * args.policy_updates
    with tqdm(total=total, desc="stage 3", disable=args.no_progress, dynamic_ncols=True) as bar:
        for scale in scales:
            for algorithm in algorithms:
                for name, setting in settings.items():
                    wm = scaled_rewards(world_model, scale)
                    run = train_behavior(wm, algorithm, name, setting, args, held_out, scale, bar)
                    results[(algorithm, scale, name)] = run

    columns = ["algorithm", "r x", "setting", "H@0", "H@50", "H@100", "H@end", "H min", "V_lambda", "P95-P5", "r imag",
               "r model", "r true", "gap", "disagree", "s"]  # fmt: skip
    rows = [columns] + [summarise(n, a, s, r) for (a, s, n), r in results.items()]
    widths = [max(len(str(row[i])) for row in rows) for i in range(len(columns))]
    table = [
        "  ".join(c.ljust(w) if i < 3 else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths, strict=True)))
        for row in rows
    ]
    curves = []
    for (algorithm, scale, name), result in results.items():
        points = result["curve"][::CURVE_EVERY] + result["curve"][-1:]
        curves.append(f"{algorithm:9s} x{scale:<3g} {name:21s} " + " ".join(f"{p['entropy']:.2f}" for p in points))
    stage2 = summary.get("stage2", {})
    lines = [
        f"# {when}  {command}",
        f"# torch {torch.__version__}, threads={torch.get_num_threads()}, seed {args.seed}, {IMAGE_SIZE} px, model "
        f"{MODEL}, reward ensemble {HEADS} heads; world model: stage 1 x {args.updates_stage1} + stage 2 x "
        f"{args.updates_stage2} updates (loss_trunk_reward {stage2.get('loss_trunk_reward', math.nan):.4g}, "
        f"trunk_kl {stage2.get('trunk_kl', math.nan):.3g})",
        f"# stage 3: {args.policy_updates} updates per run, starts {args.policy_batch} x {args.policy_length}, "
        f"H = {args.horizon}, eta = {args.eta}, actor/critic lr {args.actor_lr}, omega 0.05 (veorl) / 0 (dreamerv2)",
        f"# data (x1): mean true reward per step {data_reward:.3g} (std {data_std:.3g}, max possible 0); the "
        f"discounted return of that mean, r / (1 - gamma) = {data_reward / (1 - gamma):.3g}; times s at r x = s "
        "(the columns' units)",
        "# columns: actor entropy H at updates 0/50/100/end and its minimum (max for 2-d actions in [-1, 1]: "
        f"{2 * math.log(2):.2f}); V_lambda, P95-P5 (the batch's return spread) and r imag (the rollout's task reward, "
        "pessimistic where set): mean of the last 20 updates; held-out replay after training: r model (predicted, "
        "ensemble mean), r true (the same actions in the true dynamics), gap = r model - r true; disagree = mean std "
        "of the 5 heads",
        "",
        *table,
        "",
        f"# entropy every {CURVE_EVERY} updates (and the last):",
        *curves,
        "",
        f"# wall time {time.perf_counter() - started:.0f} s (world model {train_s:.0f} s)",
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "behavior_collapse.txt").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {args.out / 'behavior_collapse.txt'}")
    return lines


def main(argv: list[str] | None = None) -> list[str]:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    return run(args)


if __name__ == "__main__":
    main()
