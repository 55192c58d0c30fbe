"""Tests of the RSSM, its GRU cell and its TensorDictModule wrapper (veorl_torchrl.modules.rssm)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from veorl_torchrl.modules import RSSM, LayerNormGRUCell, RSSMObserver

B, T, A, E, DETER, HIDDEN, STOCH, CLASSES = 2, 5, 3, 10, 12, 8, 4, 6


def _rssm(stoch_type="gaussian", **kwargs):
    return RSSM(
        action_dim=A,
        embed_dim=E,
        deter_dim=DETER,
        hidden_dim=HIDDEN,
        stoch_dim=STOCH,
        stoch_type=stoch_type,
        num_classes=CLASSES,
        **kwargs,
    )


def _inputs(steps=T):
    return torch.randn(B, steps, E), torch.randn(B, steps, A)


# ---------------------------------------------------------------------------------------------------------------
# shapes
# ---------------------------------------------------------------------------------------------------------------


def test_gaussian_observe_and_imagine_shapes():
    rssm = _rssm("gaussian")
    assert rssm.stat_keys == ("loc", "scale")
    assert rssm.feature_dim == STOCH + DETER
    embed, action = _inputs()
    out = rssm.observe(embed, action)
    assert out.batch_size == torch.Size([B, T])
    assert out["stoch"].shape == (B, T, STOCH)
    assert out["deter"].shape == (B, T, DETER)
    for key in ("post_loc", "post_scale", "prior_loc", "prior_scale"):
        assert out[key].shape == (B, T, STOCH), key
    assert rssm.feature(out).shape == (B, T, STOCH + DETER)
    state = (out["stoch"][:, -1], out["deter"][:, -1])
    imagined = rssm.imagine(torch.randn(B, 4, A), state)
    assert imagined.batch_size == torch.Size([B, 4])
    assert imagined["stoch"].shape == (B, 4, STOCH)
    assert imagined["deter"].shape == (B, 4, DETER)
    assert imagined["prior_loc"].shape == imagined["prior_scale"].shape == (B, 4, STOCH)
    assert rssm.feature(state).shape == (B, STOCH + DETER)


def test_categorical_observe_and_imagine_shapes():
    rssm = _rssm("categorical")
    assert rssm.stat_keys == ("logits",)
    assert rssm.stoch_size == STOCH * CLASSES
    assert rssm.feature_dim == STOCH * CLASSES + DETER
    embed, action = _inputs()
    out = rssm.observe(embed, action)
    assert out["stoch"].shape == (B, T, STOCH * CLASSES)
    assert out["deter"].shape == (B, T, DETER)
    assert out["post_logits"].shape == out["prior_logits"].shape == (B, T, STOCH, CLASSES)
    imagined = rssm.imagine(torch.randn(B, 3, A), rssm.initial_state((B,)))
    assert imagined["stoch"].shape == (B, 3, STOCH * CLASSES)
    assert imagined["prior_logits"].shape == (B, 3, STOCH, CLASSES)
    post = RSSM.stats_from(out, "post", rssm.stat_keys)
    assert len(post) == 1 and post[0] is out["post_logits"]


def test_initial_state_is_zero():
    stoch, deter = _rssm().initial_state((B, 3))
    assert stoch.shape == (B, 3, STOCH) and deter.shape == (B, 3, DETER)
    assert not stoch.any() and not deter.any()


def test_bad_stoch_type_raises():
    with pytest.raises(ValueError, match="stoch_type"):
        _rssm("bernoulli")


# ---------------------------------------------------------------------------------------------------------------
# distributions
# ---------------------------------------------------------------------------------------------------------------


def test_gaussian_std_is_in_range():
    rssm = _rssm("gaussian", min_std=0.1)
    embed, action = _inputs()
    out = rssm.observe(100.0 * embed, 100.0 * action)  # large inputs push the std towards its bounds
    for key in ("post_scale", "prior_scale"):
        scale = out[key]
        assert (scale >= 0.1).all() and (scale <= 2.1).all(), key
    # the std is 2 * sigmoid(x / 2) + min_std of the raw head output
    deter = out["deter"]
    raw = rssm.prior_net(deter).chunk(2, -1)[1]
    assert torch.allclose(out["prior_scale"], 2.0 * torch.sigmoid(raw / 2.0) + 0.1, atol=1e-6)


def test_mean_stoch_is_the_gaussian_loc_and_the_categorical_probabilities():
    gaussian = _rssm("gaussian")
    loc, scale = torch.randn(3, 5), torch.rand(3, 5) + 0.1
    assert gaussian.mean_stoch((loc, scale)) is loc
    categorical = RSSM(
        action_dim=A,
        embed_dim=E,
        deter_dim=DETER,
        hidden_dim=HIDDEN,
        stoch_dim=4,
        stoch_type="categorical",
        num_classes=3,
    )
    logits = torch.randn(2, 4, 3, requires_grad=True)
    mean = categorical.mean_stoch((logits,))
    assert mean.shape == (2, 12)
    torch.testing.assert_close(mean.view(2, 4, 3), logits.softmax(-1))
    torch.testing.assert_close(mean.view(2, 4, 3).sum(-1), torch.ones(2, 4))
    assert torch.autograd.grad(mean[:, 0].sum(), logits)[0].abs().sum() > 0  # differentiable, not one-hot


def test_categorical_sample_is_one_hot_with_straight_through_gradient():
    rssm = _rssm("categorical")
    logits = torch.randn(B, STOCH, CLASSES, requires_grad=True)
    for sample in (True, False):
        z = rssm.sample((logits,), sample=sample)
        assert z.shape == (B, STOCH * CLASSES)
        grouped = z.detach().reshape(B, STOCH, CLASSES)
        # one-hot up to the float rounding of ``one_hot + probs - sg(probs)``
        assert torch.allclose(grouped, grouped.round(), atol=1e-6)
        assert torch.equal(grouped.round().sum(-1), torch.ones(B, STOCH))
        assert torch.all((grouped.round() == 0) | (grouped.round() == 1))
        (grad,) = torch.autograd.grad((z * torch.randn_like(z)).sum(), logits)
        assert torch.count_nonzero(grad) > 0
    mode = rssm.sample((logits,), sample=False).detach().reshape(B, STOCH, CLASSES)
    assert torch.equal(mode.argmax(-1), logits.argmax(-1))


def test_categorical_observe_stoch_is_one_hot_and_trains_posterior():
    rssm = _rssm("categorical")
    embed, action = _inputs()
    out = rssm.observe(embed, action)
    grouped = out["stoch"].detach().reshape(B, T, STOCH, CLASSES)
    assert torch.allclose(grouped, grouped.round(), atol=1e-6)
    assert torch.equal(grouped.round().sum(-1), torch.ones(B, T, STOCH))
    out["stoch"].pow(2).mul(torch.randn_like(out["stoch"])).sum().backward()
    assert rssm.post_out.weight.grad is not None and torch.count_nonzero(rssm.post_out.weight.grad) > 0


def test_gaussian_sample_is_reparameterised():
    rssm = _rssm("gaussian")
    loc = torch.randn(B, STOCH, requires_grad=True)
    scale = torch.rand(B, STOCH).add(0.5).requires_grad_()
    z = rssm.sample((loc, scale))
    g_loc, g_scale = torch.autograd.grad(z.sum(), (loc, scale))
    assert torch.allclose(g_loc, torch.ones_like(loc))
    assert torch.count_nonzero(g_scale) > 0
    assert torch.equal(rssm.sample((loc, scale), sample=False), loc)


# ---------------------------------------------------------------------------------------------------------------
# filtering
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("stoch_type", ["gaussian", "categorical"])
def test_observe_without_sampling_is_deterministic(stoch_type):
    rssm = _rssm(stoch_type)
    embed, action = _inputs()
    a = rssm.observe(embed, action, sample=False)
    torch.manual_seed(123)
    b = rssm.observe(embed, action, sample=False)
    for key in a.keys():
        assert torch.equal(a[key], b[key]), key


def test_observe_with_sampling_draws_noise():
    rssm = _rssm("gaussian")
    embed, action = _inputs()
    a = rssm.observe(embed, action)
    b = rssm.observe(embed, action)
    assert not torch.allclose(a["stoch"], b["stoch"])
    assert torch.allclose(a["post_loc"][:, 0], b["post_loc"][:, 0])  # the first step does not depend on noise


@pytest.mark.parametrize("stoch_type", ["gaussian", "categorical"])
@pytest.mark.parametrize("k", [1, 3])
def test_is_init_resets_to_a_fresh_start(stoch_type, k):
    rssm = _rssm(stoch_type)
    embed, action = _inputs()
    is_init = torch.zeros(B, T, dtype=torch.bool)
    is_init[:, 0] = True
    is_init[:, k] = True
    full = rssm.observe(embed, action, is_init, sample=False)
    suffix = rssm.observe(embed[:, k:], action[:, k:], sample=False)
    for key in full.keys():
        assert torch.allclose(full[key][:, k:], suffix[key], atol=1e-6), key
    # without the reset the suffix would differ
    no_reset = rssm.observe(embed, action, sample=False)
    assert not torch.allclose(no_reset["deter"][:, k:], suffix["deter"], atol=1e-4)


def test_is_init_resets_each_row_separately():
    rssm = _rssm()
    embed, action = _inputs()
    is_init = torch.zeros(B, T, 1, dtype=torch.bool)  # the [B, T, 1] layout is accepted too
    is_init[0, 2] = True
    full = rssm.observe(embed, action, is_init, sample=False)
    plain = rssm.observe(embed, action, sample=False)
    assert torch.allclose(full["deter"][1], plain["deter"][1])  # row 1 has no reset
    assert torch.allclose(full["deter"][0, :2], plain["deter"][0, :2])
    suffix = rssm.observe(embed[:1, 2:], action[:1, 2:], sample=False)
    assert torch.allclose(full["deter"][0, 2:], suffix["deter"][0], atol=1e-6)


def test_observe_can_continue_from_a_state():
    rssm = _rssm()
    embed, action = _inputs()
    full = rssm.observe(embed, action, sample=False)
    head = rssm.observe(embed[:, :2], action[:, :2], sample=False)
    state = (head["stoch"][:, -1], head["deter"][:, -1])
    tail = rssm.observe(embed[:, 2:], action[:, 2:], state=state, sample=False)
    assert torch.allclose(full["deter"][:, 2:], tail["deter"], atol=1e-6)
    assert torch.allclose(full["stoch"][:, 2:], tail["stoch"], atol=1e-6)


def test_observe_matches_prior_and_posterior_steps():
    rssm = _rssm()
    embed, action = _inputs()
    out = rssm.observe(embed, action, sample=False)
    state = rssm.initial_state((B,))
    for t in range(T):
        prior, (_, deter) = rssm.prior_step(state, action[:, t], sample=False)
        post, stoch = rssm.posterior_step(deter, embed[:, t], sample=False)
        assert torch.allclose(out["deter"][:, t], deter, atol=1e-6)
        assert torch.allclose(out["post_loc"][:, t], post[0], atol=1e-6)
        assert torch.allclose(out["prior_scale"][:, t], prior[1], atol=1e-6)
        state = (stoch, deter)


def test_imagine_matches_prior_steps():
    rssm = _rssm()
    action = torch.randn(B, 3, A)
    start = (torch.randn(B, STOCH), torch.randn(B, DETER))
    out = rssm.imagine(action, start, sample=False)
    state = start
    for t in range(3):
        stats, state = rssm.prior_step(state, action[:, t], sample=False)
        assert torch.allclose(out["deter"][:, t], state[1], atol=1e-6)
        assert torch.allclose(out["stoch"][:, t], stats[0], atol=1e-6)


def test_wrong_sizes_raise_with_the_expected_size():
    rssm = _rssm()
    embed, action = _inputs()
    with pytest.raises(ValueError, match=f"actions of size {A}"):
        rssm.observe(embed, torch.randn(B, T, A + 1))
    with pytest.raises(ValueError, match=f"actions of size {A}"):
        rssm.imagine(torch.randn(B, 2, A + 2), rssm.initial_state((B,)))
    with pytest.raises(ValueError, match=f"embeddings of size {E}"):
        rssm.observe(torch.randn(B, T, E - 1), action)
    with pytest.raises(ValueError, match=f"embeddings of size {E}"):
        rssm.posterior_step(torch.zeros(B, DETER), torch.zeros(B, E + 3))
    with pytest.raises(ValueError, match="same batch and time"):
        rssm.observe(embed, action[:, :-1])


# ---------------------------------------------------------------------------------------------------------------
# LayerNormGRUCell
# ---------------------------------------------------------------------------------------------------------------


def _hand_gru(x, h, weight, bias, norm):
    """The DreamerV2 GRU update written out: gates from one affine map of [x, h], optional LayerNorm."""
    parts = torch.cat([x, h], -1) @ weight.t()
    if bias is not None:
        parts = parts + bias
    if norm:
        mean = parts.mean(-1, keepdim=True)
        var = parts.var(-1, unbiased=False, keepdim=True)
        parts = (parts - mean) / torch.sqrt(var + 1e-5)
    size = h.shape[-1]
    reset, cand, update = parts[..., :size], parts[..., size : 2 * size], parts[..., 2 * size :]
    cand = torch.tanh(torch.sigmoid(reset) * cand)
    update = torch.sigmoid(update - 1.0)
    return update * cand + (1.0 - update) * h


@pytest.mark.parametrize("norm", [True, False])
def test_layer_norm_gru_cell_matches_hand_computation(norm):
    cell = LayerNormGRUCell(2, 2, norm=norm)
    weight = torch.tensor(
        [
            [0.1, -0.2, 0.3, 0.0],
            [0.0, 0.4, -0.1, 0.2],
            [0.5, 0.1, 0.0, -0.3],
            [-0.2, 0.0, 0.2, 0.1],
            [0.3, 0.3, -0.4, 0.0],
            [0.1, -0.5, 0.0, 0.2],
        ]
    )
    bias = None if norm else torch.tensor([0.1, -0.1, 0.2, 0.0, -0.2, 0.3])
    with torch.no_grad():
        cell.linear.weight.copy_(weight)
        if bias is not None:
            cell.linear.bias.copy_(bias)
    assert (cell.linear.bias is None) == norm
    x = torch.tensor([[1.0, -2.0], [0.5, 0.0]])
    h = torch.tensor([[0.3, 0.7], [-1.0, 0.2]])
    expected = _hand_gru(x, h, weight, bias, norm)
    assert torch.allclose(cell(x, h), expected, atol=1e-6)


def test_layer_norm_gru_cell_update_bias_keeps_state_when_gate_closed():
    cell = LayerNormGRUCell(2, 3, norm=False, update_bias=-1e4)
    h = torch.randn(4, 3)
    assert torch.allclose(cell(torch.randn(4, 2), h), h)


# ---------------------------------------------------------------------------------------------------------------
# RSSMObserver
# ---------------------------------------------------------------------------------------------------------------


def test_rssm_observer_writes_under_prefix_and_keeps_inputs():
    rssm = _rssm()
    observer = RSSMObserver(rssm, embed_key="embed", action_key="latent_behavior", out_prefix="plan")
    embed, action = _inputs()
    is_init = torch.zeros(B, T, dtype=torch.bool)
    is_init[:, 0] = True
    is_init[:, 2] = True
    td = TensorDict(embed=embed, latent_behavior=action, is_init=is_init, batch_size=[B, T])
    before = td.clone()
    out = observer(td)
    assert out is td
    assert set(observer.out_keys) == {
        ("plan", k) for k in ("stoch", "deter", "post_loc", "post_scale", "prior_loc", "prior_scale")
    }
    for key in observer.out_keys:
        assert key in td.keys(include_nested=True)
    for key in ("embed", "latent_behavior", "is_init"):
        assert torch.equal(td[key], before[key]), key
    assert set(td.keys()) == {"embed", "latent_behavior", "is_init", "plan"}
    # observer used is_init: the plan states equal an explicit observe call (sampling aside, deter at t=0..1)
    direct = rssm.observe(embed, action, is_init, sample=False)
    assert torch.allclose(td["plan", "deter"][:, 0], direct["deter"][:, 0], atol=1e-6)
    assert torch.allclose(td["plan", "deter"][:, 2], direct["deter"][:, 2], atol=1e-6)


def test_rssm_observer_nested_prefix_and_no_is_init():
    rssm = _rssm("categorical")
    observer = RSSMObserver(rssm, embed_key=("obs", "embed"), is_init_key=None, out_prefix=("model", "trunk"))
    assert observer.in_keys == [("obs", "embed"), "action"]
    td = TensorDict(
        obs=TensorDict(embed=torch.randn(B, T, E), batch_size=[B, T]),
        action=torch.randn(B, T, A),
        batch_size=[B, T],
    )
    observer(td)
    assert td["model", "trunk", "post_logits"].shape == (B, T, STOCH, CLASSES)
    assert ("model", "trunk", "prior_logits") in observer.out_keys
