"""Usage-average restarts and k-means initialisation of the vector quantizer (veorl_torchrl.modules.quantizer)."""

from __future__ import annotations

import pytest
import torch

from veorl_torchrl.modules import VectorQuantizer
from veorl_torchrl.modules.quantizer import kmeans_centres


def clusters(centres: torch.Tensor, per: int = 20, spread: float = 0.01) -> torch.Tensor:
    """``per`` points around each row of ``centres`` ``[k, D]`` -> ``[k * per, D]``."""
    return (centres[:, None] + spread * torch.randn(centres.shape[0], per, centres.shape[1])).reshape(
        -1, centres.shape[1]
    )


def test_default_state_dict_is_unchanged():
    """Checkpoints of the default quantizer hold the same buffers as before the new options."""
    assert set(VectorQuantizer(num_codes=4, code_dim=2).state_dict()) == {"codebook", "unused_steps", "restarts"}
    ema = VectorQuantizer(num_codes=4, code_dim=2, restart="ema", kmeans_init=True)
    assert set(ema.state_dict()) == {"codebook", "unused_steps", "restarts", "usage_ema", "calls", "initialised"}


def test_restart_clock_is_checkpointed():
    """A quantizer restored after 2 of 3 calls restarts on its next call, as the uninterrupted one does."""
    kwargs = dict(num_codes=4, code_dim=2, restart="ema", usage_decay=0.0, restart_interval=3)
    vq = VectorQuantizer(**kwargs)
    inputs = torch.zeros(5, 2)  # all on one code: three are dead after one call (decay 0)
    vq(inputs)
    vq(inputs)
    restored = VectorQuantizer(**kwargs)
    restored.load_state_dict(vq.state_dict())
    restored(inputs)
    assert int(restored.calls) == 3 and int(restored.restarts) == 3


def test_usage_average_by_hand():
    vq = VectorQuantizer(num_codes=4, code_dim=1, restart="ema", usage_decay=0.5, restart_interval=1000)
    vq.codebook.data = torch.tensor([[0.0], [1.0], [2.0], [3.0]])
    torch.testing.assert_close(vq.usage_ema, torch.full((4,), 0.25))
    vq(torch.tensor([[0.1], [0.0], [0.9], [-0.2]]))  # shares: 3/4 code 0, 1/4 code 1
    torch.testing.assert_close(vq.usage_ema, torch.tensor([0.5 * 0.25 + 0.5 * 0.75, 0.25, 0.125, 0.125]))
    vq.eval()
    vq(torch.tensor([[3.0]]))  # eval mode: no tracking
    torch.testing.assert_close(vq.usage_ema, torch.tensor([0.5, 0.25, 0.125, 0.125]))


def test_rare_codes_restart_only_on_the_interval_and_far_from_live_codes():
    torch.manual_seed(0)
    vq = VectorQuantizer(num_codes=4, code_dim=2, restart="ema", usage_decay=0.5, usage_threshold=0.6,
                         restart_interval=3)  # fmt: skip
    vq.codebook.data = torch.tensor([[0.0, 0.0], [10.0, 0.0], [50.0, 50.0], [60.0, 60.0]])
    near = clusters(torch.tensor([[0.0, 0.0], [10.0, 0.0]]))  # only codes 0 and 1 are used
    far = torch.tensor([[-30.0, 20.0], [40.0, -40.0]])
    batch = torch.cat([near, far])
    vq(batch)  # call 1: codes 2, 3 fall to 0.125 < 0.6 / 4, but it is not a restart call
    assert int(vq.restarts) == 0 and vq.dead_codes().tolist() == [False, False, True, True]
    assert int(vq.stats["dead_codes"]) == 2
    vq(batch)
    assert int(vq.restarts) == 0
    vq(batch)  # call 3: restart codes 2 and 3
    assert int(vq.restarts) == 2
    book = vq.codebook.detach()
    torch.testing.assert_close(book[:2], torch.tensor([[0.0, 0.0], [10.0, 0.0]]))  # live codes untouched
    # re-seeded on batch inputs, away from the live codes: the two far points are by far the likeliest
    assert {tuple(r) for r in book[2:].tolist()} == {tuple(r) for r in far.tolist()}
    # a restarted code is reset to the uniform share 1/4, then this call's usage (1 input of 42) is tracked
    torch.testing.assert_close(vq.usage_ema[2:], torch.full((2,), 0.5 * 0.25 + 0.5 / 42))


def test_ema_restarts_do_not_churn_where_step_restarts_do():
    """16 codes on 16 clusters, each batch from 2 of them: every cluster is used, one batch in eight. Step
    restarts (20 calls) keep moving the codes of clusters that were absent a while onto other clusters; the
    usage average sees every code at its share and restarts none, so each code keeps its cluster."""
    torch.manual_seed(0)
    centres = 10.0 * torch.randn(16, 3)
    calls = 400
    draws = [torch.randperm(16)[:2] for _ in range(calls)]
    counts, kept = {}, {}
    for rule, kwargs in {"steps": dict(dead_code_steps=20), "ema": dict(restart="ema", restart_interval=50)}.items():
        vq = VectorQuantizer(num_codes=16, code_dim=3, **kwargs)
        vq.codebook.data = centres.clone()
        for pick in draws:
            vq(clusters(centres[pick], per=8))
        counts[rule] = int(vq.restarts)
        kept[rule] = int((torch.cdist(centres, vq.codebook.detach()).min(1).values < 0.5).sum())
    assert counts["steps"] >= 50 and kept["steps"] < 16
    assert counts["ema"] == 0 and kept["ema"] == 16


def test_kmeans_init_on_the_first_training_batch_only():
    torch.manual_seed(0)
    true = torch.tensor([[0.0, 0.0], [5.0, 0.0], [0.0, 5.0]])
    vq = VectorQuantizer(num_codes=3, code_dim=2, kmeans_init=True)
    vq.eval()
    vq(clusters(true))
    assert not bool(vq.initialised)  # eval calls do not initialise
    vq.train()
    out = vq(clusters(true))
    assert bool(vq.initialised)
    order = torch.cdist(true, vq.codebook.detach()).argmin(1)
    assert sorted(order.tolist()) == [0, 1, 2]
    torch.testing.assert_close(vq.codebook.detach()[order], true, atol=0.02, rtol=0)
    assert int(vq.stats["codes_in_use"]) == 3 and out.index.unique().numel() == 3
    before = vq.codebook.detach().clone()
    vq(clusters(true) + 100.0)
    torch.testing.assert_close(vq.codebook.detach(), before, rtol=0, atol=0)  # once only
    # the flag is checkpointed: a restored quantizer does not initialise again
    restored = VectorQuantizer(num_codes=3, code_dim=2, kmeans_init=True)
    restored.load_state_dict(vq.state_dict())
    restored(clusters(true) + 100.0)
    torch.testing.assert_close(restored.codebook.detach(), before, rtol=0, atol=0)


def test_kmeans_centres_by_hand():
    points = torch.tensor([[0.0], [1.0], [10.0], [11.0]])
    centres = kmeans_centres(points, 2, generator=torch.Generator().manual_seed(0))
    assert sorted(centres.flatten().tolist()) == [0.5, 10.5]
    # seeds avoid existing centres: a point sitting on one is never chosen while others are not
    seeds = kmeans_centres(points, 2, iterations=0, avoid=torch.tensor([[0.0], [1.0]]))
    assert sorted(seeds.flatten().tolist()) == [10.0, 11.0]
    with pytest.raises(ValueError, match="no points"):
        kmeans_centres(torch.zeros(0, 2), 2)


def test_codebook_gradient_is_unchanged_by_the_options():
    """The codebook stays an nn.Parameter that the codes' gradient reaches (the VQ codebook term moves it)."""
    vq = VectorQuantizer(num_codes=4, code_dim=2, restart="ema", kmeans_init=True)
    out = vq(torch.randn(8, 2, requires_grad=True))
    (grad,) = torch.autograd.grad(out.codes.sum(), vq.codebook)
    assert torch.count_nonzero(grad) > 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(restart="often"), r"restart='often'; expected one of \['steps', 'ema'\]"),
        (dict(usage_decay=1.0), r"usage_decay=1.0; expected a value in \[0, 1\)"),
        (dict(usage_threshold=0.0), r"usage_threshold=0.0; expected a share of the uniform usage in \(0, 1\)"),
        (dict(restart_interval=0), r"restart_interval=0; expected >= 1"),
    ],
)
def test_bad_restart_settings_name_the_field_and_the_fix(kwargs, match):
    with pytest.raises(ValueError, match=match):
        VectorQuantizer(num_codes=4, code_dim=2, **kwargs)
