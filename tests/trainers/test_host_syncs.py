"""Host reads in an update (a GPU sync each): the trainer reads each loss step's scalars once, and the losses read
only where a shape depends on the data. Counted on the CPU by ``HostReads``; on CUDA (tests marked ``gpu``) the
syncs torch reports are counted too."""

from __future__ import annotations

import collections

import pytest
import torch

from veorl_torchrl.testing.host_syncs import HostReads, cuda_syncs
from veorl_torchrl.trainers.trainer import VeoRLTrainer

# Where the losses read the host, and why: each a data-dependent shape or an input check (see docs/data_parallel.md)
LOSS_READS = {
    "objectives/functional.py mask_index": "the count of the masked positions (image NLL, shortcut encoding)",
    "objectives/functional.py refine_shortcuts": "the padded length of the shortcut sequences",
    "objectives/keyed_loss.py _check_one_episode": "an episode start inside a sampled sequence is refused",
    "objectives/plan_net.py label_window": "labelling stops once every row has its capped shortcut sequence",
}
TRAINER_READS = "trainers/distributed.py read_scalars"  # one per loss step, for the guard and the logged row


def _where(site: str) -> str:
    """``file:line function`` -> ``file function`` (line numbers move with edits)."""
    location, _, function = site.partition(" ")
    return f"{location.split(':')[0]} {function}"


def test_host_reads_counts_value_reads_and_mask_indexing_only():
    x = torch.randn(6, requires_grad=True)
    with HostReads() as reads:
        y = (x * 2).sum().detach()  # arithmetic, long-index indexing, reductions: no read
        x[torch.tensor([0, 2])].sum()
        float(y)
        y.item()
        bool(y > 0)
        x[x > 0]
        x.detach().tolist()
        with reads.paused():
            float(y)
    assert reads.counts == collections.Counter(__float__=1, item=1, __bool__=1, __getitem__=1, tolist=1)
    assert reads.total == 5
    mask, codes = torch.tensor([True, False, True]), torch.tensor([0, 3, 3, 1])
    with HostReads() as shapes:
        torch.where(mask, 1.0, 0.0)  # the three-argument form: elementwise, no read
        torch.where(mask)
        torch.bincount(codes, minlength=5)
        torch.equal(codes, codes)
        torch.zeros(3)[mask] = torch.ones(2)
        torch.zeros(3)[mask] = 1.0  # a scalar: masked_fill, no read
        torch.repeat_interleave(torch.tensor([1, 2]))
    assert shapes.counts == collections.Counter(where=1, bincount=1, equal=1, __setitem__=1, repeat_interleave=1)
    assert "test_host_syncs.py" not in reads.report()  # attributed to the package; outside it shows as such
    assert "<outside the package>" in reads.report()


def test_code_counts_equal_bincount_without_a_host_read():
    from veorl_torchrl.modules.quantizer import code_counts

    codes = torch.randint(0, 7, (4, 9), generator=torch.Generator().manual_seed(0))
    with HostReads() as reads:
        counts = code_counts(codes, 7)
    assert reads.total == 0 and counts.dtype == torch.long
    assert torch.equal(counts, torch.bincount(codes.reshape(-1), minlength=7))
    assert torch.equal(code_counts(torch.zeros(0, dtype=torch.long), 3), torch.zeros(3, dtype=torch.long))


def test_cuda_syncs_refuses_without_cuda():
    if torch.cuda.is_available():
        pytest.skip("CUDA present")
    with pytest.raises(RuntimeError, match="HostReads"):
        with cuda_syncs():
            pass


def _count_reads(monkeypatch, compose, synthetic, tmp_path, *extra: str, device: str = "cpu"):
    """Train the debug preset with every update counted: ``{stage: [(reads, loss steps, syncs or None)]}``."""
    from veorl_torchrl.trainers.run import train

    counts: dict = collections.defaultdict(list)
    sites: dict = collections.defaultdict(collections.Counter)
    update, sample = VeoRLTrainer._update, VeoRLTrainer._sample

    def counted_update(self, stage):
        syncs = cuda_syncs() if device == "cuda" else None
        with HostReads() as reads:
            self._reads = reads
            if syncs is None:
                out = update(self, stage)
            else:
                with syncs as found:
                    out = update(self, stage)
        counts[stage.name].append((reads.total, len(stage.steps), None if syncs is None else list(found)))
        sites[stage.name].update(reads.sites)
        return out

    def host_side_sample(self, stage):  # the replay buffers live on the host: their sampling is not a device sync
        with self._reads.paused():
            return sample(self, stage)

    monkeypatch.setattr(VeoRLTrainer, "_update", counted_update)
    monkeypatch.setattr(VeoRLTrainer, "_sample", host_side_sample)
    cfg = compose("env=synthetic_reach", "preset=debug", "env.image_size=32", f"data.target_dir={synthetic['target']}",
                  f"data.source_dir={synthetic['source']}", f"run_dir={tmp_path}", "eval.record=0",
                  "eval.imagined_video=false", f"device={device}", *extra)  # fmt: skip
    assert train(cfg, progress=False)["status"] == "finished"
    return counts, sites


def test_an_update_reads_the_host_once_per_loss_step_plus_the_data_dependent_shapes(
    monkeypatch, compose, synthetic, tmp_path
):
    counts, sites = _count_reads(monkeypatch, compose, synthetic, tmp_path)
    assert set(counts) == {"ban", "world_model", "policy"}
    for stage, stage_sites in sites.items():
        report = "\n".join(f"{n:>4} {s}" for s, n in stage_sites.most_common())
        updates, steps = len(counts[stage]), counts[stage][0][1]
        trainer = sum(n for s, n in stage_sites.items() if _where(s) == TRAINER_READS)
        assert trainer == updates * steps, f"{stage}: the trainer's reads per loss step are not 1:\n{report}"
        others = {_where(s) for s in stage_sites} - {TRAINER_READS}
        assert others <= set(LOSS_READS), f"{stage}: host reads outside the known sites:\n{report}"
    # stage 3 (imagination, actor and critic) reads nothing but its two loss steps' scalars
    assert [reads for reads, _, _ in counts["policy"]] == [2] * len(counts["policy"])
    # per update: stage 1 one mask + one input check; stage 2 at most a dozen (masks, checks, shortcut lengths)
    assert all(reads == 3 for reads, _, _ in counts["ban"]), counts["ban"]
    assert all(reads <= 12 for reads, _, _ in counts["world_model"]), counts["world_model"]


def test_the_logged_losses_are_the_values_read_once(monkeypatch, compose, synthetic, tmp_path):
    """The one read per step feeds the row: the logged stage-3 losses equal a recomputation from the outputs."""
    from veorl_torchrl.trainers import trainer as trainer_module

    seen = []
    real = trainer_module.read_scalars

    def spy(averaged, local=()):
        out = real(averaged, local)
        seen.append(([float(t.detach()) for t in averaged], [float(t.detach()) for t in local], out))
        return out

    monkeypatch.setattr(trainer_module, "read_scalars", spy)
    _count_reads(monkeypatch, compose, synthetic, tmp_path)
    assert seen
    for averaged, local, (values, local_values) in seen:
        assert values == averaged and local_values == local  # float64 of the float32 values: exact


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_on_cuda_the_synchronizations_are_the_counted_host_reads(monkeypatch, compose, synthetic, tmp_path):
    counts, sites = _count_reads(monkeypatch, compose, synthetic, tmp_path, device="cuda")
    for stage, rows in counts.items():
        for reads, _, syncs in rows[1:]:  # the first update of a stage also allocates and warms up
            assert len(syncs) <= reads, f"{stage}: {len(syncs)} CUDA syncs, {reads} host reads counted:\n" + "\n".join(
                syncs
            )


def test_read_scalars_reads_every_value_once_exactly_and_in_order():
    from veorl_torchrl.trainers.distributed import read_scalars

    loss = torch.tensor(1.2345678, requires_grad=True) * 3
    averaged = [loss, torch.tensor([0.1])]
    local = [torch.tensor(7, dtype=torch.int64), torch.tensor(True), torch.tensor(2.5, dtype=torch.bfloat16)]
    with HostReads() as reads:
        values, local_values = read_scalars(averaged, local)
    assert reads.total == 1
    assert values == [float(loss.detach()), float(torch.tensor(0.1))]  # float32 values, exactly
    assert local_values == [7.0, 1.0, 2.5]
    assert read_scalars([], []) == ([], [])
