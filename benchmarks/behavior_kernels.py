"""Time the pieces the behaviour update was sped up with, each against what it replaced, side by side.

Each pair runs interleaved in this process (``--reps`` times, median and minimum printed, then the ratio):

* ``mlp``: a 3 x 400 ELU MLP (the critic's shape) forward + backward on 16 x 750 = 12,000 rows (``N x H`` imagined
  states), in one pass vs in row blocks (``veorl_torchrl.modules.row_blocks``), with in-place ELU;
* ``mlp_frozen``: the same with frozen weights and the gradient into the input only (the slow critic and the
  reward head inside the actor loss);
* ``elu``: ELU forward + backward on [800, 400] (one actor layer at one imagined step), out of place (backward
  from the input, torch's ``nn.ELU()``) vs in place (backward from the output);
* ``actor_dist``: the continuous actor's distributions of one update (15 imagined steps of 800 states: build,
  ``rsample``; then one distribution over all steps and its entropy; backward), TorchRL's ``TruncatedNormal``
  vs ``veorl_torchrl.modules.truncated_normal.TruncatedNormal``;
* ``gru_gates``: the LayerNorm-GRU cell's gate arithmetic at one imagined step (``[800, 600]`` gates, ``[800, 200]``
  state) forward + backward into both, autograd on the plain formula vs
  ``veorl_torchrl.modules.gru_gates.gru_gates``.

Run from the repository root: ``python benchmarks/behavior_kernels.py [--reps 15] [--threads 2]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
from torch import nn
from torchrl.modules.distributions import TruncatedNormal as TorchRLTruncatedNormal

from veorl_torchrl.modules import MLP, row_blocks
from veorl_torchrl.modules.gru_gates import gru_gates
from veorl_torchrl.modules.truncated_normal import TruncatedNormal

ROWS, FEATURES, UNITS, STEPS, STATES, ACTIONS, DETER = 12000, 250, 400, 15, 800, 4, 200


def _mlp_pair(frozen: bool) -> tuple[Callable[[], None], Callable[[], None]]:
    torch.manual_seed(0)
    net = MLP(FEATURES, 1, hidden=UNITS, num_layers=3).requires_grad_(not frozen)
    x = torch.randn(ROWS, FEATURES, requires_grad=True)
    default = row_blocks.CPU_ROW_BLOCK

    def run(block: int) -> Callable[[], None]:
        def once() -> None:
            row_blocks.CPU_ROW_BLOCK = block  # MLP.forward reads the module default
            try:
                net.zero_grad(set_to_none=True)
                x.grad = None
                net(x).sum().backward()
            finally:
                row_blocks.CPU_ROW_BLOCK = default

        return once

    return run(ROWS * 10), run(default)


def _elu_pair() -> tuple[Callable[[], None], Callable[[], None]]:
    x0 = torch.randn(STATES, UNITS, requires_grad=True)

    def run(inplace: bool) -> Callable[[], None]:
        def once() -> None:
            x0.grad = None
            nn.functional.elu(x0 * 1.0, inplace=inplace).sum().backward()  # x0 * 1.0: a non-leaf, as a Linear output

        return once

    return run(False), run(True)


def _dist_pair() -> tuple[Callable[[], None], Callable[[], None]]:
    torch.manual_seed(0)
    outs = [torch.randn(STATES, 2 * ACTIONS, requires_grad=True) for _ in range(STEPS)]
    low, high = -torch.ones(ACTIONS), torch.ones(ACTIONS)

    def make(cls, raw):
        mean_raw, std_raw = raw.chunk(2, -1)
        mean, std = torch.tanh(mean_raw), 2 * torch.sigmoid(std_raw / 2) + 0.1
        if cls is TorchRLTruncatedNormal:
            return cls(mean, std, low=low, high=high, tanh_loc=False)
        return cls(mean, std, low, high)

    def run(cls) -> Callable[[], None]:
        def once() -> None:
            actions = [make(cls, raw).rsample() for raw in outs]
            loss = make(cls, torch.stack(outs, 1)).entropy().mean() + torch.stack(actions, 1).sum()
            for raw in outs:
                raw.grad = None
            loss.backward()

        return once

    return run(TorchRLTruncatedNormal), run(TruncatedNormal)


def _gru_pair() -> tuple[Callable[[], None], Callable[[], None]]:
    torch.manual_seed(0)
    parts = (3 * torch.randn(STATES, 3 * DETER)).requires_grad_(True)
    h = torch.tanh(torch.randn(STATES, DETER)).requires_grad_(True)
    grad = torch.randn(STATES, DETER)

    def formula(parts: torch.Tensor, h: torch.Tensor, update_bias: float) -> torch.Tensor:
        reset, cand, update = parts.chunk(3, -1)
        cand = torch.tanh(torch.sigmoid(reset) * cand)
        update = torch.sigmoid(update + update_bias)
        return update * cand + (1.0 - update) * h

    def run(fn) -> Callable[[], None]:
        def once() -> None:
            torch.autograd.grad(fn(parts, h, -1.0), (parts, h), grad)

        return once

    return run(formula), run(gru_gates)


PAIRS = {
    "mlp": (lambda: _mlp_pair(False), "one pass", "row blocks"),
    "mlp_frozen": (lambda: _mlp_pair(True), "one pass", "row blocks"),
    "elu": (_elu_pair, "out of place", "in place"),
    "actor_dist": (_dist_pair, "TorchRL", "VeoRL"),
    "gru_gates": (_gru_pair, "formula", "gru_gates"),
}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=15, help="timed repetitions of each side (15)")
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads (2)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(f"# torch {torch.__version__}, threads={args.threads}, {args.reps} interleaved repetitions, ms")
    print(f"{'piece':<11} {'before':>14} {'median':>8} {'min':>8}   {'after':>12} {'median':>8} {'min':>8}   ratio")
    for name, (make_pair, before_name, after_name) in PAIRS.items():
        before, after = make_pair()
        for fn in (before, after, before, after):  # warm-up
            fn()
        times: dict[str, list[float]] = {"before": [], "after": []}
        for _ in range(args.reps):
            for side, fn in (("before", before), ("after", after)):
                start = time.perf_counter()
                fn()
                times[side].append((time.perf_counter() - start) * 1e3)
        b, a = statistics.median(times["before"]), statistics.median(times["after"])
        print(
            f"{name:<11} {before_name:>14} {b:8.1f} {min(times['before']):8.1f}   {after_name:>12} {a:8.1f} "
            f"{min(times['after']):8.1f}   {a / b:.2f}x"
        )


if __name__ == "__main__":
    main()
