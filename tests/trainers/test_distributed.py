"""Data-parallel primitives on 2 gloo ranks (CPU processes spawned by the test): averaged gradients equal the
full batch's, a parameter that only some ranks reach is averaged as the full-batch mean would be, and a
batch-coupled statistic over :func:`gather_batch` gives the full batch's gradient after averaging."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from veorl_torchrl.trainers.distributed import (
    DistContext,
    GradientAverager,
    RanksOutOfSync,
    any_rank,
    check_in_sync,
    gather_batch,
    gather_objects,
    global_sum,
    read_scalars,
)

WORLD = 2


def _models() -> tuple[torch.nn.Linear, torch.nn.Linear, torch.nn.Linear]:
    torch.manual_seed(0)
    return torch.nn.Linear(3, 2), torch.nn.Linear(2, 1), torch.nn.Linear(2, 2)


def _inputs() -> torch.Tensor:
    return torch.randn(8, 3, generator=torch.Generator().manual_seed(1))


def _loss(net, head, x: torch.Tensor, *, coupled, use_head: bool) -> torch.Tensor:
    z = net(x)
    loss = (z**2).mean()  # per-sample: the mean of the shards' means
    zz = coupled(z)
    loss = loss + (zz @ zz.T).mean()  # coupled: every pair of the whole batch
    if use_head:
        loss = loss + head(z).mean()
    return loss


def _rank_main(rank: int, store: str, out: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{store}", rank=rank, world_size=WORLD)
    try:
        net, head, unused = _models()
        x = _inputs().chunk(WORLD)[rank]
        averager = GradientAverager()
        # the head only on rank 0: its full-batch mean gradient is rank 0's share over the world size
        loss = _loss(net, head, x, coupled=gather_batch, use_head=rank == 0)
        loss.backward()
        params = [*net.parameters(), *head.parameters(), *unused.parameters()]
        averager(params)
        grads = [None if p.grad is None else p.grad.clone() for p in params]
        counts = global_sum(torch.tensor([float(x.shape[0])]))
        check_in_sync({"net": net, "head": head}, where="same")  # the same start: no error
        drifted = torch.nn.Linear(2, 2)
        with torch.no_grad():
            drifted.weight.fill_(float(rank))
        try:
            check_in_sync({"net": net, "drifted": drifted}, where="test")
            out_of_sync = None
        except RanksOutOfSync as err:
            out_of_sync = str(err)
        scalars = [torch.tensor(float(rank)), torch.tensor(2.0)]
        torch.save(
            {"grads": grads, "bytes": averager.bytes_reduced, "calls": averager.calls, "count": counts,
             "out_of_sync": out_of_sync, "mean": read_scalars(scalars, scalars[:1]), "any": any_rank(rank == 1),
             "none": any_rank(False), "objects": gather_objects({"rank": rank})},
            f"{out}.{rank}",
        )  # fmt: skip
    finally:
        dist.destroy_process_group()


@pytest.fixture(scope="module")
def two_ranks(tmp_path_factory) -> list[dict]:
    root = tmp_path_factory.mktemp("dist")
    os.environ.pop("WORLD_SIZE", None)
    mp.spawn(_rank_main, args=(str(root / "store"), str(root / "out")), nprocs=WORLD, join=True)
    return [torch.load(Path(f"{root / 'out'}.{r}"), weights_only=True) for r in range(WORLD)]


def test_averaged_gradients_equal_the_full_batch_ones_and_match_across_ranks(two_ranks):
    net, head, unused = _models()
    x = _inputs()
    # the full batch in one process: the head's term is the mean over rank 0's rows, as the shard runs had it
    z = net(x)
    loss = (z**2).mean() + (z @ z.T).mean() + head(z[: len(x) // WORLD]).mean() / WORLD
    loss.backward()
    expected = [p.grad for p in [*net.parameters(), *head.parameters()]] + [None, None]
    for rank in range(WORLD):
        got = two_ranks[rank]["grads"]
        for g, e in zip(got, expected, strict=True):
            if e is None:
                assert g is None  # reached by no rank: left alone, as in one process
            else:
                torch.testing.assert_close(g, e, rtol=1e-5, atol=1e-6)
    assert two_ranks[0]["calls"] == 1 and two_ranks[0]["bytes"] > 0
    assert two_ranks[0]["count"].item() == len(x)  # global_sum: the ranks' counts added
    for rank in range(WORLD):  # the small collectives agree on every rank
        got = two_ranks[rank]
        assert got["mean"] == ([0.5, 2.0], [float(rank)]) and got["any"] and not got["none"]
        assert got["objects"] == [{"rank": 0}, {"rank": 1}]
    for rank in range(WORLD):  # parameters that differ between ranks are named, on every rank
        message = two_ranks[rank]["out_of_sync"]
        assert message is not None and message.startswith("test: the parameters of drifted differ between the 2 ranks")


def test_one_process_runs_no_collective():
    net, head, unused = _models()
    loss = _loss(net, head, _inputs(), coupled=gather_batch, use_head=True)
    loss.backward()
    before = [p.grad.clone() for p in net.parameters()]
    averager = GradientAverager()
    averager(list(net.parameters()))
    assert averager.calls == 0 and all(torch.equal(a, p.grad) for a, p in zip(before, net.parameters(), strict=True))
    x = torch.ones(3)
    assert global_sum(x) is x and gather_batch(x) is x
    assert DistContext().is_main and not DistContext().enabled and DistContext(rank=1, world_size=2).enabled


# --- batch-coupled statistics inside a sharded update: the global batch's values and gradients ---------------


def _coupled_loss(net, x, mask, src):
    from veorl_torchrl.objectives.functional import masked_mean, mmd_kernel, mmd_linear

    z = net(x)
    kl_like = masked_mean((z**2).sum(-1), mask).clamp_min(0.3)  # a clamp of a mean over an uneven mask
    plain = masked_mean(z.sum(-1)).clamp_min(-10.0)  # no mask: the mean over every position
    s = net(src)
    return kl_like + plain + mmd_linear(s, z) + mmd_kernel(s, z, bandwidths=(1.0,))


def _coupled_inputs():
    g = torch.Generator().manual_seed(5)
    x, src = torch.randn(8, 3, generator=g), torch.randn(8, 3, generator=g) + 0.5
    mask = torch.tensor([True, True, True, False, True, False, False, False])  # 3 kept in one half, 1 in the other
    return x, mask, src


def _draw_logits() -> torch.Tensor:
    return torch.randn(6, 4, generator=torch.Generator().manual_seed(9))


def _draws(logits: torch.Tensor) -> dict[str, torch.Tensor]:
    """Every sharded draw site once, from the same random state on every rank."""
    from veorl_torchrl.modules.actor_critic import _ShardedOneHotCategorical
    from veorl_torchrl.sharding import shard_multinomial, shard_randn_like, shard_uniform

    torch.manual_seed(3)
    actor = _ShardedOneHotCategorical(logits=logits)
    return {
        "randn": shard_randn_like(logits),
        "uniform": shard_uniform(logits, logits.shape, 0.0, 1.0),
        "multinomial": shard_multinomial(logits.softmax(-1)),
        "one_hot": actor.sample(),
    }


def _rewards() -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(12)
    return torch.randn(6, 5, generator=g).exp(), torch.randn(6, 5, generator=g) * torch.arange(1.0, 7.0)[:, None]


def _returns() -> torch.Tensor:
    return torch.randn(6, 5, generator=torch.Generator().manual_seed(11)) ** 3  # skewed: the shares' spreads differ


def _sharded_main(rank: int, store: str, out: str) -> None:
    from veorl_torchrl.objectives.actor_loss import _task_scaled
    from veorl_torchrl.objectives.return_scale import percentile_spread
    from veorl_torchrl.sharding import sharded

    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{store}", rank=rank, world_size=WORLD)
    try:
        net = _models()[0]
        x, mask, src = (t.chunk(WORLD)[rank] for t in _coupled_inputs())
        with sharded(rank, WORLD):
            loss = _coupled_loss(net, x, mask, src)
            loss.backward()
            draws = _draws(_draw_logits().chunk(WORLD)[rank])
            spread = percentile_spread(_returns().chunk(WORLD)[rank])
            intrinsic, task = (t.chunk(WORLD)[rank] for t in _rewards())
            scaled, scale = _task_scaled(intrinsic, task)
        GradientAverager()(list(net.parameters()))
        values, _ = read_scalars([loss])
        draws = {k: torch.cat(gather_objects(v)) for k, v in draws.items()}
        torch.save({"grads": [p.grad.clone() for p in net.parameters()], "loss": values[0], "draws": draws,
                    "spread": spread, "scaled": scaled, "scale": scale}, f"{out}.{rank}")  # fmt: skip
    finally:
        dist.destroy_process_group()


def test_coupled_statistics_in_a_sharded_update_equal_the_full_batch(tmp_path):
    os.environ.pop("WORLD_SIZE", None)
    mp.spawn(_sharded_main, args=(str(tmp_path / "store"), str(tmp_path / "out")), nprocs=WORLD, join=True)
    net = _models()[0]
    loss = _coupled_loss(net, *_coupled_inputs())
    loss.backward()
    whole = _draws(_draw_logits())  # one process, the whole batch: each rank's rows are these rows
    from veorl_torchrl.objectives.actor_loss import _task_scaled
    from veorl_torchrl.objectives.return_scale import percentile_spread

    for rank in range(WORLD):
        got = torch.load(Path(f"{tmp_path / 'out'}.{rank}"), weights_only=True)
        assert got["draws"].keys() == whole.keys()
        assert all(torch.equal(got["draws"][k], whole[k]) for k in whole), {k: got["draws"][k] for k in whole}
        assert got["loss"] == pytest.approx(float(loss), rel=1e-5)
        # the return scale's P95 - P5 (return_norm=percentile, entropy_scale=return_scale): the whole batch's
        assert torch.equal(got["spread"], percentile_spread(_returns()))
        assert not torch.equal(percentile_spread(_returns().chunk(WORLD)[rank]), percentile_spread(_returns()))
        # intrinsic_norm=task: the intrinsic reward moved to the task reward's spread with the whole batch's statistics
        scaled, scale = _task_scaled(*_rewards())
        torch.testing.assert_close(got["scale"], scale)
        torch.testing.assert_close(got["scaled"], scaled.chunk(WORLD)[rank])
        assert not torch.allclose(_task_scaled(*(t.chunk(WORLD)[rank] for t in _rewards()))[1], scale)
        for g, p in zip(got["grads"], net.parameters(), strict=True):
            torch.testing.assert_close(g, p.grad, rtol=1e-4, atol=1e-6)
