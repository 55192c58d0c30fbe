"""Stage 1's plan-prior image term (``prior_image_weight``) and codebook-health outputs of BehaviorAbstractionLoss."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from veorl_torchrl.objectives import BehaviorAbstractionLoss
from veorl_torchrl.objectives.sequence_terms import PlanSequence, image_nll, plan_sequence_terms
from veorl_torchrl.testing.tiny_models import tiny_world_model

SIZE = 32


def pixels(*shape):
    return torch.randint(0, 256, (*shape, 3, SIZE, SIZE), dtype=torch.uint8)


def batch(b=2, t=6, source=5, with_source=True):
    parts = {"target": TensorDict(pixels=pixels(b, t), batch_size=[b, t])}
    if with_source:
        parts["source"] = TensorDict(pixels=pixels(b, source), batch_size=[b, source])
    return TensorDict(parts, batch_size=[])


def sequence(wm, b=2, length=5):
    """A one-step plan sequence of random embeddings, behaviours and frames (all positions real)."""
    codes = wm.ban.code_dim
    mask = torch.ones(b, length, dtype=torch.bool)
    return PlanSequence(
        embed=torch.randn(b, length, wm.plan.embed_dim, requires_grad=True),
        behavior=torch.randn(b, length, codes, requires_grad=True),
        pixels=pixels(b, length),
        mask=mask,
        next_index=torch.zeros(b, length, dtype=torch.long),
        next_codes=torch.zeros(b, length, codes),
        next_mask=mask,
    )


def terms(wm, seq, seed=0, **kwargs):
    torch.manual_seed(seed)
    return plan_sequence_terms(
        wm.plan, wm.plan_decoder, wm.behavior_head, seq, wm.ban.codebook, kl_balance=0.8, free_nats=1.0, **kwargs
    )


@pytest.fixture
def wm():
    return tiny_world_model(3, ban_projection="mlp", code_dim=3)


def test_prior_image_by_hand(wm):
    """The prior features are cat(sample of p(z_i | h_i), h_i), decoded against frame i at positions 1.. only."""
    seq = sequence(wm)
    got = terms(wm, seq, prior_image=True)
    torch.manual_seed(0)
    is_init = torch.zeros(2, 5, dtype=torch.bool)
    is_init[:, 0] = True
    post = wm.plan.observe(seq.embed, seq.behavior, is_init)
    loc, scale = wm.plan.prior_stats(post["deter"])  # recomputed from h, not read back from the output
    stoch = loc + scale * torch.randn_like(scale)
    features = torch.cat([stoch, post["deter"]], -1)
    expected = image_nll(wm.plan_decoder, features[:, 1:], seq.pixels[:, 1:])
    torch.testing.assert_close(got.prior_image, expected)
    # asking for it changes none of the other terms (same draws before it)
    plain = terms(wm, seq)
    assert plain.prior_image is None
    for name in ("image", "kl_loss", "kl", "bc", "bc_accuracy"):
        torch.testing.assert_close(getattr(got, name), getattr(plain, name), msg=name)


def test_prior_image_skips_the_first_and_the_padded_positions(wm):
    seq = sequence(wm)
    base = terms(wm, seq, prior_image=True)
    first = seq.pixels.clone()
    first[:, 0] = 255 - first[:, 0]
    changed = terms(wm, seq._replace(pixels=first), prior_image=True)
    torch.testing.assert_close(changed.prior_image, base.prior_image)  # frame 0 is no prior target
    assert not torch.allclose(changed.image, base.image)  # ... but a posterior one
    mask = seq.mask.clone()
    mask[:, -1] = False
    last = seq.pixels.clone()
    last[:, -1] = 255 - last[:, -1]
    padded = terms(wm, seq._replace(mask=mask), prior_image=True)
    padded_changed = terms(wm, seq._replace(mask=mask, pixels=last), prior_image=True)
    torch.testing.assert_close(padded_changed.prior_image, padded.prior_image)


def test_prior_image_does_not_see_the_frame_it_decodes(wm):
    """The prior at the last position is reached before its embedding is read: no gradient to that embedding
    (the posterior image term has one), but one to the behaviour that leads there."""
    seq = sequence(wm)
    got = terms(wm, seq, prior_image=True)
    embed_grad, behavior_grad = torch.autograd.grad(got.prior_image, [seq.embed, seq.behavior])
    assert torch.count_nonzero(embed_grad[:, -1]) == 0
    assert torch.count_nonzero(embed_grad[:, :-1]) > 0
    assert torch.count_nonzero(behavior_grad[:, -1]) > 0
    (post_grad,) = torch.autograd.grad(terms(wm, seq).image, seq.embed)
    assert torch.count_nonzero(post_grad[:, -1]) > 0


def test_loss_key_weight_and_gradient_routing(wm):
    td = batch()
    torch.manual_seed(1)
    plain = BehaviorAbstractionLoss(wm, mmd_weight=0.0)(td)
    assert "loss_plan_prior_image" not in plain.keys()
    outs = {}
    for alpha, weight in ((1.0, 1.0), (0.5, 2.0)):
        torch.manual_seed(1)
        outs[alpha, weight] = BehaviorAbstractionLoss(wm, mmd_weight=0.0, alpha=alpha, prior_image_weight=weight)(td)
    one, other = outs[1.0, 1.0], outs[0.5, 2.0]
    torch.testing.assert_close(other["loss_plan_prior_image"], one["loss_plan_prior_image"])  # 0.5 * 2 = 1
    torch.testing.assert_close(one["loss_plan_image"], plain["loss_plan_image"])
    assert float(one["loss_plan_prior_image"].detach()) > 0
    term = one["loss_plan_prior_image"]
    params = {
        "ban projection": list(wm.ban.project.parameters()),
        "encoder": list(wm.ban_encoder.parameters()),
        "plan prior": list(wm.plan.prior_net.parameters()),
        "decoder": list(wm.plan_decoder.parameters()),
        "codebook": [wm.ban.codebook],
    }
    grads = {name: torch.autograd.grad(term, ps, retain_graph=True, allow_unused=True) for name, ps in params.items()}
    for name in ("ban projection", "encoder", "plan prior", "decoder"):
        assert any(g is not None and torch.count_nonzero(g) > 0 for g in grads[name]), name
    # the codebook sits behind the straight-through estimator
    assert all(g is None or torch.count_nonzero(g) == 0 for g in grads["codebook"])


def test_negative_prior_image_weight_is_refused(wm):
    with pytest.raises(ValueError, match=r"prior_image_weight=-1.0; expected >= 0 \(0 is the paper's plan loss\)"):
        BehaviorAbstractionLoss(wm, prior_image_weight=-1.0)


def test_codebook_health_outputs(wm):
    wm.ban.quantizer.restarts.fill_(7)
    td = batch()
    for mmd_weight in (5.0, 0.0):  # with MMD the source is read anyway; without, its mere presence suffices
        out = BehaviorAbstractionLoss(wm, mmd_weight=mmd_weight)(td)
        assert float(out["restarts"]) == 7.0
        with torch.no_grad():
            target = set(wm.ban.label(wm.ban_encoder(td["target", "pixels"])).flatten().tolist())
            source = set(wm.ban.label(wm.ban_encoder(td["source", "pixels"])).flatten().tolist())
        assert float(out["source_codes_in_use"]) == len(source)
        assert float(out["codes_shared"]) == len(target & source)
        assert float(out["codes_in_use"]) == len(target)
        for key in ("restarts", "source_codes_in_use", "codes_shared"):
            assert out[key].shape == () and not out[key].requires_grad, key
    out = BehaviorAbstractionLoss(wm, mmd_weight=0.0)(batch(with_source=False))
    assert "restarts" in out.keys()
    assert "source_codes_in_use" not in out.keys() and "codes_shared" not in out.keys()


def test_shared_codes_by_hand():
    """Code 0 = the pair of a still clip of frame A, code 1 = that of frame B, every other code far away: a
    target clip of A and a source clip of B share no code; two clips of A share one."""
    wm = tiny_world_model(3)  # identity projection, pair input: the codes are [e_{t-1}, e_t]
    clip = {name: pixels(1, 1).expand(2, 4, 3, SIZE, SIZE).clone() for name in ("A", "B")}
    with torch.no_grad():
        embed = {name: wm.ban_encoder(frames[:1, :1])[0, 0] for name, frames in clip.items()}
    book = torch.full_like(wm.ban.codebook, 1e3)
    book[0], book[1] = embed["A"].repeat(2), embed["B"].repeat(2)
    wm.ban.quantizer.codebook.data.copy_(book)
    loss = BehaviorAbstractionLoss(wm, mmd_weight=0.0)

    def run(target, source):
        parts = {"target": target, "source": source}
        return loss(TensorDict({k: TensorDict(pixels=v, batch_size=[2, 4]) for k, v in parts.items()}, batch_size=[]))

    apart = run(clip["A"], clip["B"])
    assert (float(apart["codes_in_use"]), float(apart["source_codes_in_use"]), float(apart["codes_shared"])) == (
        1.0,
        1.0,
        0.0,
    )
    same = run(clip["A"], clip["A"].clone())
    assert float(same["codes_shared"]) == 1.0
