"""Which behaviour abstraction network (BAN, stage 1) gives codes that carry movement: a tuning run, seed 100.

On the procedural synthetic world (:mod:`veorl_torchrl.testing.synthetic`, 32 px: an orange square on navy moved
by compass-direction behaviours; action-free source clips of a yellow disc on khaki), each variant trains stage 1
alone (:class:`~veorl_torchrl.objectives.BehaviorAbstractionLoss` at its defaults, MMD weight 5) on the small
model and the training loop of ``benchmarks/intrinsic_action_dependence.py`` (its ``MODEL`` sizes, 16 codes, and
its ``train_stage``: Adam lr 3e-4, gradient norm clipped at 100, fresh batches from one seeded stream, the same
stream for every variant). Variants:

* ``a paper``: identity projection, pair input ``[e_{t-1}, e_t]``;
* ``b mlp``: the reference code's MLP projection (``Linear -> ReLU -> Linear`` to 8 dims), pair input;
* ``c mlp+diff``: MLP of ``[e_{t-1}, e_t - e_{t-1}]`` (``model.ban_input=difference``);
* ``d +prior``: (c) with the plan prior's image term (``algorithm.ban.prior_image_weight=1``);
* ``e +ema``: (d) with usage-average restarts and a k-means initial codebook (``model.code_restart=ema``,
  ``model.codebook_kmeans_init=true``) instead of the step-count restarts (``dead_code_steps=20``) of (a)-(d);
* ``f ema only``: (e) without the k-means initialisation (which of the two does what);
* on request (``--only g h``): ``g mlp+ema`` is (b) and ``h diff+ema`` is (c) with the codebook of (e).

Each is measured on held-out target and source batches (the BAN in eval mode, codes by ``ban.label``): perplexity
and codes in use of the held-out codes, the codebook's restarts during training, codes used by both domains,
``embed_var`` (:func:`~veorl_torchrl.objectives.functional.embedding_stats`), and the normalized mutual information
(:func:`~veorl_torchrl.analysis.normalized_mutual_information`) of the codes with

* movement: the object's true displacement over the transition, in 9 classes (still, below 0.5 px, or one of 8
  compass directions by its angle);
* position: the object's centre before the transition on a 4 x 4 grid of the frame.

Codes that are k-means on states score high on position and low on movement; behaviour codes the other way.

Run from the repository root (about 3 minutes per variant on an idle 2-core CPU; ``--jobs 2`` runs two at
once):

    python benchmarks/ban_variants.py --jobs 2                 # writes benchmarks/results/ban_variants.txt
    python benchmarks/ban_variants.py --updates 50 --out /tmp/bv --only a e

One torch thread per variant (see ``intrinsic_action_dependence.py``); ``train s`` is wall time, so it shows how
busy the machine was as much as the variant's cost.
"""

from __future__ import annotations

import argparse
import datetime
import math
import shlex
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

sys.path.insert(0, str(Path(__file__).resolve().parent))
from intrinsic_action_dependence import IMAGE_SIZE, MODEL, train_stage  # noqa: E402  (the shared setup)

from veorl_torchrl.analysis import normalized_mutual_information  # noqa: E402
from veorl_torchrl.data import keys  # noqa: E402
from veorl_torchrl.objectives import BehaviorAbstractionLoss  # noqa: E402
from veorl_torchrl.objectives.functional import embedding_stats  # noqa: E402
from veorl_torchrl.testing import source_batch, target_batch, tiny_world_model  # noqa: E402
from veorl_torchrl.testing.synthetic import POSITION  # noqa: E402
from veorl_torchrl.trainers.optimizers import adam  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
STILL_PX = 0.5  # displacements shorter than this are "still" (a full step is speed * size = 2 px)
GRID = 4  # position classes: GRID x GRID cells of the frame
# name -> (make_world_model overrides on top of MODEL, BehaviorAbstractionLoss overrides)
VARIANTS: dict[str, tuple[dict, dict]] = {
    "a paper": ({"ban_projection": "identity", "ban_input": "pair"}, {}),
    "b mlp": ({"ban_projection": "mlp", "ban_input": "pair"}, {}),
    "c mlp+diff": ({"ban_projection": "mlp", "ban_input": "difference"}, {}),
    "d +prior": ({"ban_projection": "mlp", "ban_input": "difference"}, {"prior_image_weight": 1.0}),
    "e +ema": (
        {"ban_projection": "mlp", "ban_input": "difference", "code_restart": "ema", "codebook_kmeans_init": True},
        {"prior_image_weight": 1.0},
    ),
    "f ema only": (
        {"ban_projection": "mlp", "ban_input": "difference", "code_restart": "ema"},
        {"prior_image_weight": 1.0},
    ),
}
# run only when named in --only: the non-churning codebook without the other two changes, to tell them apart
EXTRA: dict[str, tuple[dict, dict]] = {
    "g mlp+ema": ({"ban_projection": "mlp", "code_restart": "ema", "codebook_kmeans_init": True}, {}),
    "h diff+ema": (
        {"ban_projection": "mlp", "ban_input": "difference", "code_restart": "ema", "codebook_kmeans_init": True},
        {},
    ),  # fmt: skip
}
COLUMNS = ("variant", "domain", "perplexity", "codes", "restarts", "shared", "embed_var", "NMI move", "NMI pos",
           "train image", "train s")  # fmt: skip


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=100, help="seed of the models and the data (100, the tuning seed)")
    parser.add_argument("--updates", type=int, default=600, help="stage-1 updates per variant (600)")
    parser.add_argument("--batch", type=int, default=16, help="sequences per batch (16)")
    parser.add_argument("--length", type=int, default=32, help="target sequence length (32)")
    parser.add_argument("--source-length", type=int, default=32, help="source clip length (32)")
    parser.add_argument("--lr", type=float, default=3e-4, help="Adam learning rate (3e-4, the paper's)")
    parser.add_argument("--held-out", type=int, default=32, help="held-out sequences per domain (32)")
    parser.add_argument("--only", nargs="+", default=None, help="variant letters to run (all)")
    parser.add_argument("--jobs", type=int, default=1, help="variants trained at once, one thread each (1)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="folder of ban_variants.txt (benchmarks/results)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    return parser.parse_args(argv)


def movement_classes(position: torch.Tensor) -> np.ndarray:
    """``[B, T, 2]`` centres -> ``[B, T-1]`` classes of each transition's displacement: 0 still, 1..8 compass."""
    step = position[:, 1:] - position[:, :-1]
    sector = torch.round(torch.atan2(step[..., 1], step[..., 0]) / (math.pi / 4.0)).long() % 8
    return torch.where(step.norm(dim=-1) < STILL_PX, 0, 1 + sector).numpy()


def position_classes(position: torch.Tensor, image_size: int) -> np.ndarray:
    """``[B, T, 2]`` centres -> ``[B, T-1]`` grid cell of the centre before each transition."""
    cell = (position[:, :-1] / image_size * GRID).long().clamp(0, GRID - 1)
    return (cell[..., 1] * GRID + cell[..., 0]).numpy()


@torch.no_grad()
def held_out_codes(world_model, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Codes ``[B, T-1]`` of held-out frames and their embeddings' variance (``embed_var``)."""
    embed = world_model.ban_encoder(pixels)
    return world_model.ban.label(embed), embedding_stats(embed)[0]


def run_variant(name: str, args: argparse.Namespace) -> dict:
    """Train stage 1 of one variant; return its held-out measurements per domain."""
    torch.set_num_threads(1)
    model_kw, loss_kw = {**VARIANTS, **EXTRA}[name]
    torch.manual_seed(args.seed)
    world_model = tiny_world_model(2, image_size=IMAGE_SIZE, **{**MODEL, **model_kw})
    loss = BehaviorAbstractionLoss(world_model, **loss_kw)
    data = torch.Generator().manual_seed(args.seed + 1)
    size = dict(image_size=IMAGE_SIZE, seed=data)

    def batches() -> TensorDict:
        target = target_batch(args.batch, args.length, **size)
        return TensorDict({keys.TARGET: target, keys.SOURCE: source_batch(args.batch, args.source_length, **size)})

    started = time.perf_counter()
    tail = train_stage("stage1", loss, adam(world_model.parameters(), args.lr), batches, args.updates,
                       not args.no_progress)  # fmt: skip
    seconds = time.perf_counter() - started
    world_model.eval()
    held = {
        "target": target_batch(args.held_out, args.length, image_size=IMAGE_SIZE, seed=args.seed + 2,
                               return_positions=True),
        "source": source_batch(args.held_out, args.source_length, image_size=IMAGE_SIZE, seed=args.seed + 4,
                               return_positions=True),
    }  # fmt: skip
    codes = {domain: held_out_codes(world_model, td[keys.PIXELS]) for domain, td in held.items()}
    used = {d: set(c.unique().tolist()) for d, (c, _) in codes.items()}
    quantizer = world_model.ban.quantizer
    floor = 0.5 * math.log(2.0 * math.pi) * 3 * IMAGE_SIZE**2
    rows = {}
    for domain, td in held.items():
        index, embed_var = codes[domain]
        usage = quantizer.usage_stats(index)
        rows[domain] = {
            "perplexity": float(usage["perplexity"]),
            "codes": int(usage["codes_in_use"]),
            "restarts": int(quantizer.restarts),
            "shared": len(used["target"] & used["source"]),
            "embed_var": float(embed_var),
            "NMI move": normalized_mutual_information(index.numpy(), movement_classes(td[POSITION])),
            "NMI pos": normalized_mutual_information(index.numpy(), position_classes(td[POSITION], IMAGE_SIZE)),
            "train image": tail.get("loss_plan_image", float("nan")) - floor,
            "train s": seconds,
        }
    return rows


def table(results: dict[str, dict]) -> list[str]:
    widths = [max(len(c), 10) for c in COLUMNS]
    lines = [list(COLUMNS)]
    for name, by_domain in results.items():
        for domain, row in by_domain.items():
            cells = [f"{row[k]:.3g}" if isinstance(row[k], float) else str(row[k]) for k in COLUMNS[2:]]
            lines.append([name, domain, *cells])
    align = [str.ljust, str.ljust] + [str.rjust] * (len(COLUMNS) - 2)
    return ["  ".join(f(c, w) for f, c, w in zip(align, row, widths, strict=True)) for row in lines]


def main(argv: list[str] | None = None) -> list[str]:
    args = parse_args(argv)
    if args.seed != 100:
        print(f"note: seed {args.seed}; the tuning seed is 100 (other seeds are for checking a choice, not making it)")
    every = {**VARIANTS, **EXTRA}
    names = [n for n in every if (n in VARIANTS and args.only is None) or (args.only and n.split()[0] in args.only)]
    if not names:
        raise SystemExit(f"--only {args.only}: no such variant; choose from {[n.split()[0] for n in every]}.")
    when = datetime.datetime.now().isoformat(timespec="seconds")
    command = "python " + " ".join(shlex.quote(a) for a in ["benchmarks/ban_variants.py", *sys.argv[1:]])
    started = time.perf_counter()
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            futures = {n: pool.submit(run_variant, n, args) for n in names}
            results = {n: f.result() for n, f in futures.items()}
    else:
        results = {n: run_variant(n, args) for n in names}
    lines = [
        f"# {when}  {command}",
        f"# torch {torch.__version__}, seed {args.seed}, {IMAGE_SIZE} px, model {MODEL} + each variant's overrides, "
        f"stage 1 only x {args.updates} updates (batch {args.batch} x {args.length}, source {args.source_length}, "
        f"Adam lr {args.lr}); held out: {args.held_out} target and {args.held_out} source sequences",
        "# variants: " + "; ".join(f"{n}: {m} {lk}" for n, (m, lk) in every.items() if n in names),
        f"# NMI move: 9 classes (still < {STILL_PX} px, 8 compass sectors of the displacement); NMI pos: "
        f"{GRID}x{GRID} grid of the centre before the transition; shared: codes used on both held-out domains; "
        "train image: plan image NLL above its floor, mean of the last 20 updates; train s: stage-1 seconds",
        "",
        *table(results),
        "",
        f"# wall time {time.perf_counter() - started:.0f} s",
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ban_variants.txt").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {args.out / 'ban_variants.txt'}")
    return lines


if __name__ == "__main__":
    main()
