"""Time alignment of the stage-1 (BAN) and stage-2 (trunk + plan net) losses.

Every frame carries its identity in its pixels: frame ``i`` is filled with the value ``4 + 4 i``, so what an
encoder, a decoder target or a loss saw can be read back from the tensors the real code passed. The BAN's labels
are fixed by hand: the BAN encoder is replaced by :class:`FrameIdEncoder` (one-hot of the frame id), and the
codebook of the real BAN (``projection="identity"``, quantizing ``[e_{t-1}, e_t]``) is written so that the
nearest code of the pair ``(o_k, o_{k+1})`` is the label chosen for that transition. Recording wrappers around
the encoders, the RSSMs' ``observe``, the decoders and the heads keep what the real code passes and returns;
they change nothing. The expected losses are computed here from the raw tensors (pixels, rewards, hand labels)
and the recorded head outputs, and compared with the losses' reported terms.
"""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor, nn

from veorl_torchrl.modules.rssm import RSSM
from veorl_torchrl.objectives import BehaviorAbstractionLoss, PlanNetLoss, TrunkLoss, TwoStreamWorldModelLoss
from veorl_torchrl.objectives import plan_net as plan_net_module
from veorl_torchrl.objectives.sequence_terms import plan_sequence_terms
from veorl_torchrl.testing.tiny_models import tiny_world_model

SIZE = 32
ACTION_DIM = 2
NUM_CODES = 5
HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
CODE_VALUE = 0.05  # small enough that a pair's matching code is always the nearest (see hand_codebook)


# --------------------------------------------------------------------------- frames that carry their id


def frames(ids: Tensor) -> Tensor:
    """uint8 frames ``[*ids.shape, 3, S, S]``; frame id ``i`` is filled with the value ``4 + 4 i``."""
    if int(ids.max()) > 62 or int(ids.min()) < 0:
        raise ValueError("frame ids must be in 0..62")
    values = (4 + 4 * ids).to(torch.uint8)
    return values[..., None, None, None].expand(*ids.shape, 3, SIZE, SIZE).contiguous()


def frame_ids(pixels: Tensor) -> Tensor:
    """The ids of frames made by :func:`frames` (read from channel 0, pixel (0, 0))."""
    return (pixels[..., 0, 0, 0].long() - 4) // 4


def retexture(pixels: Tensor, which: Tensor, seed: int) -> Tensor:
    """``pixels`` with new random content in the frames where ``which`` ``[B, T]`` is true; ids are kept."""
    gen = torch.Generator().manual_seed(seed)
    noise = torch.randint(0, 256, pixels.shape, generator=gen, dtype=torch.uint8)
    noise[..., 0, 0, 0] = pixels[..., 0, 0, 0]
    return torch.where(which[..., None, None, None], noise, pixels)


def preprocessed(pixels: Tensor) -> Tensor:
    return pixels.float() / 255.0 - 0.5


class FrameIdEncoder(nn.Module):
    """Test BAN encoder: the one-hot of a frame's id, ``[*, 3, S, S] -> [*, out_features]``."""

    def __init__(self, out_features: int) -> None:
        super().__init__()
        self.out_features = out_features

    def forward(self, pixels: Tensor) -> Tensor:
        return nn.functional.one_hot(frame_ids(pixels), self.out_features).float()


def hand_codebook(embed_dim: int, windows: list[tuple[Tensor, Tensor]]) -> Tensor:
    """Codebook ``[K, 2E]`` under which the identity BAN labels transition ``o_k -> o_{k+1}`` of each window
    ``(ids [B, N + 1], labels [B, N])`` with ``labels[b, k]``.

    Code ``j`` holds ``CODE_VALUE`` at ``E + id(o_{k+1})`` for every transition ``k`` labelled ``j``: the pair
    input ``[onehot(id(o_k)), onehot(id(o_{k+1}))]`` is then nearest to its own label's code (squared distance
    ``2 - 2v + n_j v^2`` against ``2 + n_i v^2`` for any other code). The pair order matters: the swapped pair
    ``[e_{k+1}, e_k]`` would be labelled with the label of transition ``k - 1``.
    """
    book = torch.zeros(NUM_CODES, 2 * embed_dim)
    for ids, labels in windows:
        for b in range(ids.shape[0]):
            for k in range(labels.shape[1]):
                book[labels[b, k], embed_dim + ids[b, k + 1]] = CODE_VALUE
    return book


def world_model(mode: str = "categorical", windows: list[tuple[Tensor, Tensor]] = ()):
    """A tiny world model with a frame-id BAN encoder and a hand-written codebook."""
    wm = tiny_world_model(
        ACTION_DIM,
        num_codes=NUM_CODES,
        ban_projection="identity",
        behavior_head_mode=mode,
        separate_ban_encoder=True,
        separate_plan_decoder=True,
    )
    wm.ban_encoder = FrameIdEncoder(wm.encoder.out_features)
    with torch.no_grad():
        wm.ban.codebook.copy_(hand_codebook(wm.encoder.out_features, list(windows)))
    return wm


# --------------------------------------------------------------------------- recording wrappers


def _snapshot(x):
    if isinstance(x, Tensor | TensorDictBase):
        return x.detach().clone()
    if isinstance(x, tuple | list):
        return type(x)(_snapshot(v) for v in x)
    return x


class Calls(list):
    """The ``(args, kwargs, output)`` of every call of a wrapped method; ``original`` is the unwrapped method."""

    original = None


def record(obj, name: str = "forward") -> Calls:
    """Wrap ``obj.<name>`` (a bound method) so that every call's ``(args, kwargs, output)`` is kept."""
    calls = Calls()
    calls.original = original = getattr(obj, name)

    def wrapper(*args, **kwargs):
        out = original(*args, **kwargs)
        calls.append((_snapshot(args), _snapshot(kwargs), _snapshot(out)))
        return out

    setattr(obj, name, wrapper)
    return calls


def assert_rowwise(calls: Calls, inputs: Tensor, outputs: Tensor, lead: int) -> None:
    """Output row ``i`` of a recorded call is the module applied to input row ``i`` alone (over the first ``lead``
    dims): the module mixes no rows, so the position of an output is the position of its input."""
    inputs, outputs = inputs.flatten(0, lead - 1), outputs.flatten(0, lead - 1)
    with torch.no_grad():
        alone = torch.cat([calls.original(inputs[i : i + 1]) for i in range(inputs.shape[0])])
    torch.testing.assert_close(alone, outputs)


def assert_equal(actual: Tensor, expected: Tensor) -> None:
    torch.testing.assert_close(actual, expected, rtol=0, atol=0)


def gaussian_image_nll(pred: Tensor, pixels: Tensor) -> Tensor:
    """Mean over frames of ``-ln Normal(target | pred, 1)`` summed over pixels, written out by hand."""
    err = 0.5 * (preprocessed(pixels) - pred).pow(2) + HALF_LOG_2PI
    return err.flatten(1).sum(1).mean()


def cross_entropy(logits: Tensor, target: int) -> Tensor:
    return -(logits - logits.exp().sum().log())[target]


# --------------------------------------------------------------------------- stage 1

T1 = 7  # frames per stage-1 sequence
STAGE1_IDS = torch.arange(2 * T1).view(2, T1)  # row b, frame t -> id 7 b + t
STAGE1_LABELS = torch.tensor([[1, 1, 3, 0, 0, 2], [4, 2, 2, 2, 1, 3]])  # label of o_k -> o_{k+1}


def stage1_run(mode: str = "categorical"):
    wm = world_model(mode, [(STAGE1_IDS, STAGE1_LABELS)])
    rec = {
        "ban_encoder": record(wm.ban_encoder),
        "pairs": record(wm.ban, "pair_inputs"),
        "ban": record(wm.ban),
        "observe": record(wm.plan, "observe"),
        "decoder": record(wm.plan_decoder),
        "bc": record(wm.behavior_head),
    }
    pixels = frames(STAGE1_IDS)
    td = TensorDict(target=TensorDict(pixels=pixels, batch_size=[2, T1]), batch_size=[])
    out = BehaviorAbstractionLoss(wm, mmd_weight=0.0, behavior_cloning=True)(td)
    return wm, rec, pixels, out


def test_stage1_ban_sees_consecutive_frame_pairs_and_labels_transition_k():
    wm, rec, _, out = stage1_run()
    # the BAN encoder embeds the whole sequence, in time order
    ((args, _, _),) = rec["ban_encoder"]
    assert_equal(frame_ids(args[0]), STAGE1_IDS)
    # pair k is [e_k, e_{k+1}], i.e. (o_{t-1}, o_t) with t = k + 1, for k = 0..T-2
    ((_, _, pairs),) = rec["pairs"]
    embed_dim = wm.encoder.out_features
    assert pairs.shape == (2, T1 - 1, 2 * embed_dim)
    assert_equal(pairs[..., :embed_dim].argmax(-1), STAGE1_IDS[:, :-1])
    assert_equal(pairs[..., embed_dim:].argmax(-1), STAGE1_IDS[:, 1:])
    # label k belongs to the transition o_k -> o_{k+1}
    ((_, _, ban_out),) = rec["ban"]
    assert_equal(ban_out["index"], STAGE1_LABELS)
    assert_equal(ban_out["quantized"], wm.ban.codebook.detach()[STAGE1_LABELS])
    assert out["codes_in_use"] == len(set(STAGE1_LABELS.flatten().tolist()))


def test_stage1_plan_step_driven_by_a_k_observes_and_reconstructs_o_k_plus_1():
    wm, rec, pixels, out = stage1_run()
    ((args, _, post),) = rec["observe"]
    embed, behavior, is_init = args
    # position k: the behaviour a_k of o_k -> o_{k+1} drives the step, the posterior observes e_{k+1}
    assert_equal(frame_ids_of_one_hot(embed), STAGE1_IDS[:, 1:])
    assert_equal(behavior, wm.ban.codebook.detach()[STAGE1_LABELS])
    assert_equal(is_init, torch.arange(T1 - 1).expand(2, -1) == 0)
    # the decoder decodes the posterior of position k and is scored against o_{k+1}
    ((dec_args, _, pred),) = rec["decoder"]
    features = RSSM.feature(post)
    assert_equal(dec_args[0], features.reshape(-1, features.shape[-1]))
    assert_rowwise(rec["decoder"], dec_args[0], pred, lead=1)
    expected = gaussian_image_nll(pred, pixels[:, 1:].reshape(-1, 3, SIZE, SIZE))
    torch.testing.assert_close(out["loss_plan_image"], expected)


def frame_ids_of_one_hot(embed: Tensor) -> Tensor:
    assert_equal(embed.sum(-1), torch.ones(embed.shape[:-1]))
    return embed.argmax(-1)


@pytest.mark.parametrize("mode", ["categorical", "regression"])
def test_stage1_bc_target_is_the_next_behaviour(mode):
    wm, rec, _, out = stage1_run(mode)
    ((_, _, post),) = rec["observe"]
    ((bc_args, _, pred),) = rec["bc"]
    # F_BC reads the posterior of position k (which observed o_{k+1}) ...
    assert_equal(bc_args[0], RSSM.feature(post))
    assert_rowwise(rec["bc"], bc_args[0], pred, lead=2)
    # ... and is trained to predict a_{k+1}, the behaviour driving position k + 1; the last position has none
    codebook = wm.ban.codebook.detach()
    terms = []
    for b in range(2):
        for k in range(T1 - 2):
            target = int(STAGE1_LABELS[b, k + 1])
            if mode == "categorical":
                terms.append(cross_entropy(pred[b, k], target))
            else:
                terms.append((pred[b, k] - codebook[target]).pow(2).mean())
    torch.testing.assert_close(out["loss_plan_bc"], torch.stack(terms).mean())


# --------------------------------------------------------------------------- stage 2

N2 = 9  # transitions per target window (10 frames)
S2 = 6  # transitions per source clip (7 frames)
T2 = 6  # frames per trunk sequence
WINDOW_IDS = torch.arange(2 * (N2 + 1)).view(2, N2 + 1)  # ids 0..19
SOURCE_IDS = 20 + torch.arange(2 * (S2 + 1)).view(2, S2 + 1)  # ids 20..33
TRUNK_IDS = 34 + torch.arange(2 * T2).view(2, T2)  # ids 34..45
WINDOW_LABELS = torch.tensor([[3, 3, 1, 1, 1, 4, 4, 0, 2], [2, 2, 2, 2, 0, 0, 1, 1, 1]])
SOURCE_LABELS = torch.tensor([[0, 0, 0, 3, 3, 3], [1, 2, 2, 2, 4, 4]])

# Hand-written refined sequences (refine_shortcuts' docstring), per domain and row: the frame (time index in
# the window) observed at each position, the label of the behaviour driving it (None: no behaviour input) and
# F_BC's target there, the behaviour driving the next position (None: no next position).
# target row 0: change points C = {0, 2, 5, 7, 8}; row 1: C = {0, 4, 6}.
# source row 0: C = {0, 3}; row 1: C = {0, 1, 4}.
EXPECTED = {
    "paper": {
        "target": [
            ([0, 1, 3, 6, 8, 9], [None, 3, 1, 4, 0, 2], [3, 1, 4, 0, 2, None]),
            ([0, 1, 5, 7], [None, 2, 0, 1], [2, 0, 1, None]),
        ],
        "source": [
            ([0, 1, 4], [None, 0, 3], [0, 3, None]),
            ([0, 1, 2, 5], [None, 1, 2, 4], [1, 2, 4, None]),
        ],
    },
    "reference": {
        "target": [
            ([2, 5, 7, 8, 9], [3, 1, 4, 0, 2], [1, 4, 0, 2, None]),
            ([4, 6, 9], [2, 0, 1], [0, 1, None]),
        ],
        "source": [
            ([3, 6], [0, 3], [3, None]),
            ([1, 4, 6], [1, 2, 4], [2, 4, None]),
        ],
    },
}
DOMAIN_IDS = {"target": WINDOW_IDS, "source": SOURCE_IDS}


def stage2_batch() -> TensorDict:
    is_init = torch.arange(T2).expand(2, -1) == 0
    action = torch.linspace(-1.0, 1.0, 2 * T2 * ACTION_DIM).view(2, T2, ACTION_DIM).flip(1).contiguous()
    action[:, 0] = 0.0  # DreamerV2 layout: no action leads to the first frame
    reward = 0.5 * torch.arange(T2).float()[None] + torch.tensor([[0.1], [-0.3]])
    reward[:, 0] = 0.0
    return TensorDict(
        {
            "target": TensorDict(
                pixels=frames(TRUNK_IDS), action=action, reward=reward, is_init=is_init, batch_size=[2, T2]
            ),
            "target_window": TensorDict(pixels=frames(WINDOW_IDS), batch_size=[2, N2 + 1]),
            "source": TensorDict(pixels=frames(SOURCE_IDS), batch_size=[2, S2 + 1]),
        },
        batch_size=[],
    )


def stage2_model(mode: str = "categorical"):
    return world_model(mode, [(WINDOW_IDS, WINDOW_LABELS), (SOURCE_IDS, SOURCE_LABELS)])


def test_stage2_ban_labels_window_transitions_by_hand():
    wm = stage2_model()
    calls = record(wm.ban, "label")
    PlanNetLoss(wm)(stage2_batch())
    (_, _, target_labels), (_, _, source_labels) = calls
    assert_equal(target_labels, WINDOW_LABELS)
    assert_equal(source_labels, SOURCE_LABELS)


@pytest.mark.parametrize("mode", ["categorical", "regression"])
@pytest.mark.parametrize("form", ["paper", "reference"])
def test_stage2_plan_pairs_behaviours_with_frames_and_bc_targets_the_next_behaviour(form, mode):
    wm = stage2_model(mode)
    rec = {
        "encoder": record(wm.encoder),
        "observe": record(wm.plan, "observe"),
        "decoder": record(wm.plan_decoder),
        "bc": record(wm.behavior_head),
    }
    td = stage2_batch()
    out = TwoStreamWorldModelLoss(wm, mmd_weight=5.0, plan_kwargs=dict(form=form))(td)
    codebook = wm.ban.codebook.detach()
    assert len(rec["encoder"]) == 3  # trunk frames, target plan frames, source plan frames
    assert len(rec["observe"]) == len(rec["decoder"]) == len(rec["bc"]) == 2  # target, then source
    for d, domain in enumerate(("target", "source")):
        spec = EXPECTED[form][domain]
        ids = DOMAIN_IDS[domain]
        raw = td["target_window" if domain == "target" else "source", "pixels"]
        kept = [(b, i) for b, (observed, _, _) in enumerate(spec) for i in range(len(observed))]
        # the shared encoder embeds exactly the kept frames, row by row, in position order
        enc_args, _, enc_out = rec["encoder"][1 + d]
        assert frame_ids(enc_args[0]).tolist() == [int(ids[b, spec[b][0][i]]) for b, i in kept]
        assert_rowwise(rec["encoder"], enc_args[0], enc_out, lead=1)
        # the plan RSSM: position i observes that frame's embedding and is driven by the expected behaviour
        obs_args, _, post = rec["observe"][d]
        embed, behavior, is_init = obs_args
        length = max(len(observed) for observed, _, _ in spec)
        assert embed.shape[:2] == (2, length)
        assert_equal(torch.stack([embed[b, i] for b, i in kept]), enc_out)
        for b, i in kept:
            label = spec[b][1][i]
            assert_equal(behavior[b, i], torch.zeros_like(codebook[0]) if label is None else codebook[label])
        assert_equal(is_init, torch.arange(length).expand(2, -1) == 0)
        # the decoder decodes the posteriors of the kept positions and is scored against their frames
        dec_args, _, pred = rec["decoder"][d]
        features = RSSM.feature(post)
        assert_equal(dec_args[0], torch.stack([features[b, i] for b, i in kept]))
        assert_rowwise(rec["decoder"], dec_args[0], pred, lead=1)
        targets = torch.stack([raw[b, spec[b][0][i]] for b, i in kept])
        torch.testing.assert_close(out[f"loss_plan_{domain}_image"], gaussian_image_nll(pred, targets))
        # F_BC at the position that observes a frame predicts the behaviour driving the next position
        bc_args, _, bc_pred = rec["bc"][d]
        assert_equal(bc_args[0], features)
        assert_rowwise(rec["bc"], bc_args[0], bc_pred, lead=2)
        terms = []
        for b, i in kept:
            target = spec[b][2][i]
            if target is None:
                continue
            if mode == "categorical":
                terms.append(cross_entropy(bc_pred[b, i], target))
            else:
                terms.append((bc_pred[b, i] - codebook[target]).pow(2).mean())
        torch.testing.assert_close(out[f"loss_plan_{domain}_bc"], torch.stack(terms).mean())
    # MMD pairs the real source plan frames with the trunk's target frames
    trunk_embed, source_embed = rec["encoder"][0][2], rec["encoder"][2][2]
    expected_mmd = (source_embed.mean(0) - trunk_embed.flatten(0, 1).mean(0)).pow(2).sum()
    torch.testing.assert_close(out["loss_mmd"], 5.0 * expected_mmd)


TRUNK_LOSSES = {
    "trunk": lambda wm: TrunkLoss(wm),
    "two_stream": lambda wm: TwoStreamWorldModelLoss(wm),
}


@pytest.mark.parametrize("name", sorted(TRUNK_LOSSES))
def test_trunk_row_t_pairs_frame_action_and_reward_of_arrival(name):
    wm = stage2_model()
    rec = {
        "encoder": record(wm.encoder),
        "observe": record(wm.trunk, "observe"),
        "recurrent": record(wm.trunk, "_recurrent"),
        "decoder": record(wm.decoder),
        "reward": record(wm.reward_head),
    }
    td = stage2_batch()
    out = TRUNK_LOSSES[name](wm)(td)
    raw = td["target"]
    # the encoder embeds the trunk frames in row order; observe gets them with the action and is_init rows
    enc_args, _, embed = rec["encoder"][0]
    assert_equal(frame_ids(enc_args[0]), TRUNK_IDS)
    assert_rowwise(rec["encoder"], enc_args[0], embed, lead=2)
    ((obs_args, _, post),) = rec["observe"]
    assert_equal(obs_args[0], embed)
    assert_equal(obs_args[1], raw["action"])
    assert_equal(obs_args[2], raw["is_init"])
    # the recurrent step that produces row t is fed action[t] (the action that led to o_t)
    steps = rec["recurrent"]
    assert len(steps) == T2
    with torch.no_grad():
        for t, (step_args, _, deter) in enumerate(steps):
            assert_equal(step_args[2], wm.trunk.input_action(raw["action"][:, t]))
            assert_equal(deter, post["deter"][:, t])
            # and row t's posterior is the one of h_t and e_t (the embedding of o_t)
            stats, _ = wm.trunk.posterior_step(post["deter"][:, t], embed[:, t])
            torch.testing.assert_close(stats[0], post["post_loc"][:, t])
    # the reward head reads row t's posterior features and is regressed onto reward[t]
    ((rew_args, _, pred),) = rec["reward"]
    features = RSSM.feature(post)
    assert_equal(rew_args[0], features)
    assert_rowwise(rec["reward"], rew_args[0], pred, lead=2)
    expected = (0.5 * (raw["reward"] - pred).pow(2) + HALF_LOG_2PI).mean()
    torch.testing.assert_close(out["loss_trunk_reward"], expected)
    # the decoder reconstructs o_t from row t
    dec_args, _, image = rec["decoder"][0]
    assert_equal(dec_args[0], features)
    assert_rowwise(rec["decoder"], dec_args[0], image, lead=2)
    expected_image = gaussian_image_nll(image.flatten(0, 1), raw["pixels"].flatten(0, 1))
    torch.testing.assert_close(out["loss_trunk_image"], expected_image)


def test_trunk_observe_rows_depend_on_the_right_inputs():
    """Black-box: action[t] first affects row t's deterministic state, frame t first affects row t's posterior
    (not h_t), and is_init[t] cuts everything before row t."""
    wm = stage2_model()
    loss = TrunkLoss(wm)
    td = stage2_batch()

    def observe(batch):
        torch.manual_seed(11)
        with torch.no_grad():
            return loss.observe(batch)[1]

    base = observe(td)
    moved = td.clone()
    moved["target", "action"][:, 3] = torch.tensor([0.9, -0.7])
    post = observe(moved)
    assert_equal(post["deter"][:, :3], base["deter"][:, :3])
    assert not torch.allclose(post["deter"][:, 3], base["deter"][:, 3])

    changed = td.clone()
    which = torch.zeros(2, T2, dtype=torch.bool)
    which[:, 3] = True
    changed["target", "pixels"] = retexture(td["target", "pixels"], which, seed=1)
    post = observe(changed)
    assert_equal(post["deter"][:, :4], base["deter"][:, :4])
    assert_equal(post["post_loc"][:, :3], base["post_loc"][:, :3])
    assert not torch.allclose(post["post_loc"][:, 3], base["post_loc"][:, 3])

    reset = td.clone()
    reset["target", "is_init"][:, 3] = True
    base = observe(reset)
    before = reset.clone()
    before["target", "action"][:, 1:3] = -before["target", "action"][:, 1:3] + 0.3
    which = torch.zeros(2, T2, dtype=torch.bool)
    which[:, :3] = True
    before["target", "pixels"] = retexture(reset["target", "pixels"], which, seed=2)
    post = observe(before)
    assert not torch.allclose(post["deter"][:, 1:3], base["deter"][:, 1:3])
    for key in ("deter", "stoch", "post_loc", "prior_loc"):
        torch.testing.assert_close(post[key][:, 3:], base[key][:, 3:])


# --------------------------------------------------------------------------- padding


def _kept_mask(form: str, domain: str) -> Tensor:
    steps = DOMAIN_IDS[domain].shape[1]
    mask = torch.zeros(2, steps, dtype=torch.bool)
    for b, (observed, _, _) in enumerate(EXPECTED[form][domain]):
        mask[b, observed] = True
    return mask


PLAN_TERMS = ("image", "kl", "bc")


def _plan_terms(loss, td, seed=5):
    torch.manual_seed(seed)
    out = loss(td)
    return {f"{d}_{n}": out[f"loss_plan_{d}_{n}"] for d in ("target", "source") for n in PLAN_TERMS}


@pytest.mark.parametrize("form", ["paper", "reference"])
def test_plan_loss_ignores_frames_outside_the_refined_sequence(form):
    """Frames that no real position observes (between change points; the reference form's first frame, which
    the padding gathers) do not change the plan loss; a frame a real position observes does."""
    wm = stage2_model()
    loss = PlanNetLoss(wm, form=form, free_nats=0.0)  # no free-nats floor: the KL shows every change
    td = stage2_batch()
    base = _plan_terms(loss, td)
    other = td.clone()
    for domain, key in (("target", "target_window"), ("source", "source")):
        unused = ~_kept_mask(form, domain)
        assert unused[:, 0].all() == (form == "reference")
        other[key, "pixels"] = retexture(td[key, "pixels"], unused, seed=3)
    for name, value in _plan_terms(loss, other).items():
        torch.testing.assert_close(value, base[name], msg=name)
    used = td.clone()
    which = torch.zeros(2, N2 + 1, dtype=torch.bool)
    which[1, EXPECTED[form]["target"][1][0][-1]] = True  # the last real frame of the shorter row
    used["target_window", "pixels"] = retexture(td["target_window", "pixels"], which, seed=4)
    changed = _plan_terms(loss, used)
    assert not torch.allclose(changed["target_image"], base["target_image"])
    torch.testing.assert_close(changed["source_image"], base["source_image"])


def _garbage(seq, where: Tensor, seed: int):
    """``seq`` with random embeddings, behaviours and frames at the positions where ``where`` ``[B, L]`` is true,
    and random F_BC targets where it has no next behaviour (``next_mask`` false)."""
    gen = torch.Generator().manual_seed(seed)

    def fill(x, pick, noise):
        return torch.where(pick.view(*pick.shape, *([1] * (x.dim() - 2))), noise.to(x.dtype), x)

    no_next = ~seq.next_mask
    return seq._replace(
        embed=fill(seq.embed, where, torch.randn(seq.embed.shape, generator=gen)),
        behavior=fill(seq.behavior, where, torch.randn(seq.behavior.shape, generator=gen)),
        pixels=fill(seq.pixels, where, torch.randint(0, 256, seq.pixels.shape, generator=gen)),
        next_index=fill(seq.next_index, no_next, torch.randint(0, NUM_CODES, seq.next_index.shape, generator=gen)),
        next_codes=fill(seq.next_codes, no_next, torch.randn(seq.next_codes.shape, generator=gen)),
    )


def _edit_plan_sequences(monkeypatch, edit):
    """Route every plan sequence through ``edit(seq, domain)`` before the real plan terms see it (replaces any
    earlier edit)."""
    seen = []

    def wrapper(plan, decoder, head, seq, codebook, **kwargs):
        domain = ("target", "source")[len(seen) % 2]
        seen.append(seq)
        return plan_sequence_terms(plan, decoder, head, edit(seq, domain), codebook, **kwargs)

    monkeypatch.setattr(plan_net_module, "plan_sequence_terms", wrapper)
    return seen


@pytest.mark.parametrize("mode", ["categorical", "regression"])
@pytest.mark.parametrize("form", ["paper", "reference"])
def test_padded_positions_contribute_nothing_real_positions_do(monkeypatch, form, mode):
    """Garbage at the padded positions of the refined sequences (and in the F_BC targets of positions without a
    next behaviour) leaves every plan term unchanged; garbage at a real position changes them."""
    wm = stage2_model(mode)
    loss = PlanNetLoss(wm, form=form, free_nats=0.0)  # no free-nats floor: the KL shows every change
    td = stage2_batch()
    base = _plan_terms(loss, td)

    seen = _edit_plan_sequences(monkeypatch, lambda seq, domain: _garbage(seq, ~seq.mask, seed=7))
    got = _plan_terms(loss, td)
    assert len(seen) == 2 and all(not seq.mask.all() for seq in seen)  # both domains have padding
    for name, value in got.items():
        torch.testing.assert_close(value, base[name], msg=name)
    # the garbage does reach the plan terms: the reference code's unmasked KL (mask_kl=False) sees it
    unmasked = PlanNetLoss(wm, form=form, free_nats=0.0, mask_kl=False)
    garbled = _plan_terms(unmasked, td)
    monkeypatch.undo()
    clean = _plan_terms(unmasked, td)
    assert not torch.allclose(garbled["target_kl"], clean["target_kl"])
    torch.testing.assert_close(garbled["target_image"], clean["target_image"])

    # the last real position of the shorter target row: its frame, embedding and behaviour count
    def last_real(seq, domain):
        if domain != "target":
            return seq
        where = torch.zeros_like(seq.mask)
        where[1, len(EXPECTED[form]["target"][1][0]) - 1] = True
        assert seq.mask[where].all() and not seq.mask[1, -1]
        return _garbage(seq, where, seed=8)

    _edit_plan_sequences(monkeypatch, last_real)
    changed = _plan_terms(loss, td)
    assert not torch.allclose(changed["target_image"], base["target_image"])
    assert not torch.allclose(changed["target_kl"], base["target_kl"])
    for name in ("source_image", "source_kl", "source_bc"):
        torch.testing.assert_close(changed[name], base[name], msg=name)

    # a real F_BC target: position 0 of row 0 has a next behaviour
    def first_target(seq, domain):
        if domain != "target":
            return seq
        assert seq.next_mask[0, 0]
        index = seq.next_index.clone()
        index[0, 0] = (index[0, 0] + 1) % NUM_CODES
        return seq._replace(next_index=index, next_codes=wm.ban.codebook.detach()[index])

    _edit_plan_sequences(monkeypatch, first_target)
    changed = _plan_terms(loss, td)
    assert not torch.allclose(changed["target_bc"], base["target_bc"])
    torch.testing.assert_close(changed["target_image"], base["target_image"])
