"""TorchRL's ("next", ...) transitions from a real Collector, turned into VeoRL rows and fed to every loss."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer, SliceSampler, TensorDictReplayBuffer
from torchrl.envs import InitTracker, TransformedEnv

from veorl_torchrl.data import FromTorchRLLayout, from_torchrl_layout, keys, to_torchrl_layout
from veorl_torchrl.envs.synthetic import make_synthetic_env
from veorl_torchrl.modules.actor_critic import LatentActor, LatentCritic
from veorl_torchrl.modules.imagination import TwoStreamImagination
from veorl_torchrl.objectives import (
    BehaviorAbstractionLoss,
    ImaginationActorLoss,
    ImaginationValueLoss,
    PlanNetLoss,
    TrunkLoss,
    TwoStreamWorldModelLoss,
    make_target_updater,
    start_states,
)
from veorl_torchrl.objectives.mmd import MMDLoss
from veorl_torchrl.objectives.vq import VQLoss
from veorl_torchrl.testing.tiny_models import tiny_world_model

SIZE = 32
EPISODE = 7  # steps per episode (the synthetic env truncates)
FRAMES = 20  # frames per collector batch: each raw batch crosses episode ends
SLICE = 5  # steps per sampled slice
SLICES = 3
TRAJ = ("collector", "traj_ids")


def make_env(style="target"):
    env = make_synthetic_env("reach", seed=3, image_size=SIZE, max_episode_steps=EPISODE, style=style)
    return TransformedEnv(env, InitTracker())


def collect(style="target", batches=3):
    torch.manual_seed(0)
    collector = Collector(lambda: make_env(style), policy=None, frames_per_batch=FRAMES, total_frames=FRAMES * batches)
    out = [batch.clone() for batch in collector]
    collector.shutdown()
    return out


@pytest.fixture(scope="module")
def raw():
    return collect()


@pytest.fixture(scope="module")
def buffer(raw):
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(FRAMES * len(raw)),
        sampler=SliceSampler(slice_len=SLICE, traj_key=TRAJ, output_layout="batch_time", strict_length=True),
        batch_size=SLICES * SLICE,
    )
    for batch in raw:
        rb.extend(batch)
    return rb


@pytest.fixture(scope="module")
def sample(buffer):
    torch.manual_seed(1)
    return buffer.sample()


def test_collector_slices_are_transitions(sample):
    # the layout this adapter is for: T steps, o_{t+1} under "next", is_init at the slice start
    assert sample.batch_size == (SLICES, SLICE)
    assert sample["is_init"][:, 0].all() and not sample["is_init"][:, 1:].any()
    torch.testing.assert_close(sample["pixels"][:, 1:], sample["next", "pixels"][:, :-1], rtol=0, atol=0)
    assert (sample[TRAJ] == sample[TRAJ][:, :1]).all()


def test_no_frame_dropped_and_rows_aligned(sample):
    before = sample.clone()
    rows = from_torchrl_layout(sample)
    assert rows.batch_size == (SLICES, SLICE + 1)
    for b in range(SLICES):
        # the slice's T + 1 distinct frames, in order: o_0 .. o_{T-1} at the root, then o_T under "next"
        frames = torch.cat([sample["pixels"][b], sample["next", "pixels"][b, -1:]])
        torch.testing.assert_close(rows[keys.PIXELS][b], frames, rtol=0, atol=0)
        assert torch.equal(rows[keys.ACTION][b, 0], torch.zeros(2))
        torch.testing.assert_close(rows[keys.ACTION][b, 1:], sample["action"][b], rtol=0, atol=0)
        assert rows[keys.REWARD][b, 0] == 0
        torch.testing.assert_close(rows[keys.REWARD][b, 1:], sample["next", "reward"][b, :, 0], rtol=0, atol=0)
    expected_init = torch.zeros(SLICES, SLICE + 1, dtype=torch.bool)
    expected_init[:, 0] = True
    assert torch.equal(rows[keys.IS_INIT], expected_init)
    terminated = sample["next", "terminated"][..., 0].float()
    torch.testing.assert_close(rows[keys.DISCOUNT][:, 1:], 1 - terminated)
    assert (rows[keys.DISCOUNT][:, 0] == 1).all()
    assert (rows[TRAJ] == sample[TRAJ][:, :1]).all()
    assert rows[keys.ACTION].dtype == torch.float32 and rows[keys.PIXELS].dtype == torch.uint8
    # the input is left as it was, and the rows do not alias it
    assert set(sample.keys(True, True)) == set(before.keys(True, True))
    for key in before.keys(True, True):
        torch.testing.assert_close(sample[key], before[key], rtol=0, atol=0)
    rows[keys.PIXELS].zero_()
    assert sample["pixels"].any()


def test_terminations_become_zero_discounts(sample):
    td = sample.clone()  # slice 1 ends in a termination (inside a slice, an end would be an episode boundary)
    td["next", "terminated"][1, -1] = td["next", "done"][1, -1] = True
    td["next", "truncated"][1, -1] = False
    rows = from_torchrl_layout(td)
    expected = torch.ones(SLICES, SLICE + 1)
    expected[1, SLICE] = 0.0  # o_T of slice 1 is the frame that terminated
    torch.testing.assert_close(rows[keys.DISCOUNT], expected)
    # without terminated, done & ~truncated says the same; with neither, no discount is claimed
    torch.testing.assert_close(from_torchrl_layout(td.exclude(("next", "terminated")))[keys.DISCOUNT], expected)
    flagless = td.exclude(("next", "terminated"), ("next", "truncated"))
    assert keys.DISCOUNT not in from_torchrl_layout(flagless).keys()


def test_a_raw_collector_batch_spanning_episodes_is_refused_with_the_step(raw):
    batch = raw[0]
    assert batch["next", "done"][EPISODE - 1].all()  # an episode ends inside the batch
    expected = rf"slice 0 spans two episodes: a new one starts at root step {EPISODE} "
    with pytest.raises(ValueError, match=expected) as err:
        from_torchrl_layout(batch)
    assert "boundaries='restart'" in str(err.value) and "traj_ids" in str(err.value)


def test_restart_lays_out_each_episode_and_cuts_the_tail(raw):
    batch = raw[0]  # 20 steps: episodes end after steps 6 and 13, so root steps 7 and 14 are new o_0
    before = batch.clone()
    rows = from_torchrl_layout(batch, boundaries="restart")
    root, nxt = batch["pixels"], batch["next", "pixels"]
    # rows of each episode in order; each new o_0 takes a row, so the last two frames (next of 18, 19) are cut
    frames = torch.cat([root[:1], nxt[0:7], root[7:8], nxt[7:14], root[14:15], nxt[14:18]])
    assert rows.batch_size == (FRAMES + 1,)
    torch.testing.assert_close(rows[keys.PIXELS], frames, rtol=0, atol=0)
    assert rows[keys.IS_INIT].nonzero().flatten().tolist() == [0, 8, 16]
    for start in (0, 8, 16):
        assert not rows[keys.ACTION][start].any() and rows[keys.REWARD][start] == 0
    torch.testing.assert_close(rows[keys.ACTION][9:16], batch["action"][7:14], rtol=0, atol=0)
    torch.testing.assert_close(rows[keys.REWARD][17:], batch["next", "reward"][14:18, 0], rtol=0, atol=0)
    assert rows[TRAJ].tolist() == [int(batch[TRAJ][0])] * 8 + [int(batch[TRAJ][7])] * 8 + [int(batch[TRAJ][14])] * 5
    for key in before.keys(True, True):
        torch.testing.assert_close(batch[key], before[key], rtol=0, atol=0)


def test_restart_converts_each_slice_on_its_own(raw):
    batch = raw[1].reshape(2, FRAMES // 2)
    rows = from_torchrl_layout(batch, boundaries="restart")
    assert rows.batch_size == (2, FRAMES // 2 + 1)
    for b in range(2):
        alone = from_torchrl_layout(batch[b], boundaries="restart")
        for key in alone.keys(True, True):
            torch.testing.assert_close(rows[b][key], alone[key], rtol=0, atol=0)


def test_boundary_signals_each_restart_the_rows(sample):
    # a mid-slice episode start seen through one signal at a time: done before it, is_init, a new trajectory id
    base = sample[:1].exclude(("next", "done"), ("next", "terminated"), ("next", "truncated"), TRAJ)
    marks = {
        "('next', 'done') of the step before": lambda td: td.set(("next", "done"), _flag_at(td, 1)),
        "'is_init'": lambda td: td.set("is_init", _flag_at(td, 2) | _flag_at(td, 0)),
        "a new ('collector', 'traj_ids')": lambda td: td.set(TRAJ, torch.tensor([[0, 0, 1, 1, 1]])),
    }
    for signal, mark in marks.items():
        td = mark(base.clone())
        with pytest.raises(ValueError, match="spans two episodes: a new one starts at root step 2") as err:
            from_torchrl_layout(td, check_continuity=False)
        assert f"({signal} says so)" in str(err.value)
        rows = from_torchrl_layout(td, boundaries="restart", check_continuity=False)
        assert rows[keys.IS_INIT][0].nonzero().flatten().tolist() == [0, 3], signal
        torch.testing.assert_close(rows[keys.PIXELS][0, 3], td["pixels"][0, 2], rtol=0, atol=0)


def _flag_at(td, t):
    flag = torch.zeros(*td.batch_size, 1, dtype=torch.bool)
    flag[:, t] = True
    return flag


def test_rows_round_trip_through_the_transition_layout(sample):
    rows = from_torchrl_layout(sample)
    steps = to_torchrl_layout(rows)
    assert steps.batch_size == sample.batch_size
    for key in ("pixels", "action", "is_init", ("next", "pixels"), ("next", "reward"), ("next", "terminated")):
        torch.testing.assert_close(steps[key], sample[key], rtol=0, atol=0)
    again = from_torchrl_layout(steps)
    for key in rows.exclude(TRAJ).keys(True, True):
        torch.testing.assert_close(again[key], rows[key], rtol=0, atol=0)
    with pytest.raises(ValueError, match="episode start after row 0"):
        to_torchrl_layout(from_torchrl_layout(sample.reshape(-1), boundaries="restart", check_continuity=False))


def test_as_a_replay_buffer_transform(raw):
    rb = ReplayBuffer(
        storage=LazyTensorStorage(FRAMES * len(raw)),
        sampler=SliceSampler(slice_len=SLICE, traj_key=TRAJ, output_layout="batch_time"),
        batch_size=SLICES * SLICE,
    )
    rb.append_transform(FromTorchRLLayout())
    for batch in raw:
        rb.extend(batch)
    rows, info = rb.sample(return_info=True)
    assert rows.batch_size == (SLICES, SLICE + 1)
    stored = rb.storage[info["index"]]  # the transitions that were sampled, as stored
    torch.testing.assert_close(rows[keys.PIXELS][:, :-1], stored["pixels"], rtol=0, atol=0)
    torch.testing.assert_close(rows[keys.PIXELS][:, -1], stored["next", "pixels"][:, -1], rtol=0, atol=0)
    torch.testing.assert_close(rows[keys.ACTION][:, 1:], stored["action"], rtol=0, atol=0)
    assert rows[keys.IS_INIT][:, 0].all() and not rows[keys.IS_INIT][:, 1:].any()
    with pytest.raises(TypeError, match="unknown argument.*'pixel_key'"):
        FromTorchRLLayout(pixel_key="obs")


def test_errors_name_the_key_and_the_fix(sample):
    with pytest.raises(KeyError) as err:
        from_torchrl_layout(sample.exclude(("next", "pixels")))
    message = err.value.args[0]
    assert "has no ('next', 'pixels')" in message and "pixels_key=" in message
    assert "Keys present:" in message and "'action'" in message and "('next', 'reward')" in message
    with pytest.raises(KeyError) as err:
        from_torchrl_layout(sample, pixels_key="obs")
    assert "has no 'obs'" in err.value.args[0]
    renamed = sample.clone().rename_key_("pixels", "obs").rename_key_(("next", "pixels"), ("next", "obs"))
    torch.testing.assert_close(
        from_torchrl_layout(renamed, pixels_key="obs")[keys.PIXELS], from_torchrl_layout(sample)[keys.PIXELS]
    )
    flat = sample.reshape(-1).exclude(TRAJ, "is_init", ("next", "done"), ("next", "truncated"))
    with pytest.raises(ValueError, match=r"slice 0, step 5: .*not consecutive.*batch_time"):
        from_torchrl_layout(flat)
    padded = sample.clone().set(("collector", "mask"), torch.ones(SLICES, SLICE, dtype=torch.bool))
    padded["collector", "mask"][0, -1] = False
    with pytest.raises(ValueError, match=r"marks 1 padded steps.*strict_length=True"):
        from_torchrl_layout(padded)
    index_actions = sample.clone().set("action", torch.zeros(SLICES, SLICE, dtype=torch.long))
    with pytest.raises(ValueError, match="one-hot"):
        from_torchrl_layout(index_actions)
    with pytest.raises(ValueError, match="boundaries='split'; expected one of"):
        from_torchrl_layout(sample, boundaries="split")


# ------------------------------------------------------------------------------------------ the losses
@pytest.fixture(scope="module")
def loss_batch(buffer):
    """The nested world-model batch, every member converted from collector slices (source: the shifted look)."""
    torch.manual_seed(2)
    target = from_torchrl_layout(buffer.sample())
    window = from_torchrl_layout(buffer.sample())
    source_rb = ReplayBuffer(
        storage=LazyTensorStorage(FRAMES * 2),
        sampler=SliceSampler(slice_len=SLICE, traj_key=TRAJ, output_layout="batch_time"),
        batch_size=2 * SLICE,
        transform=FromTorchRLLayout(),
    )
    for batch in collect("source", batches=2):
        source_rb.extend(batch)
    source = source_rb.sample().select(keys.PIXELS, keys.IS_INIT)  # action-free clips
    return TensorDict({keys.TARGET: target, keys.TARGET_WINDOW: window, keys.SOURCE: source}, batch_size=[])


def _finite_with_gradients(out, params):
    total = sum(v for k, v in out.items() if k.startswith("loss_"))
    assert all(torch.isfinite(v).all() for v in out.values() if isinstance(v, torch.Tensor))
    grads = torch.autograd.grad(total, [p for p in params if p.requires_grad], allow_unused=True)
    got = [g for g in grads if g is not None]
    assert got and all(torch.isfinite(g).all() for g in got) and any(g.abs().sum() > 0 for g in got)


LOSSES = {
    "trunk": lambda wm: TrunkLoss(wm),
    "two_stream": lambda wm: TwoStreamWorldModelLoss(wm),
    "plan_net": lambda wm: PlanNetLoss(wm),
    "ban": lambda wm: BehaviorAbstractionLoss(wm),
    "vq": lambda wm: VQLoss(wm.ban_encoder, wm.ban),
    "mmd": lambda wm: MMDLoss(wm.encoder),
}


@pytest.mark.parametrize("name", sorted(LOSSES))
def test_converted_batches_train_every_world_model_loss(loss_batch, name):
    torch.manual_seed(0)
    wm = tiny_world_model(2, image_size=SIZE)
    _finite_with_gradients(LOSSES[name](wm)(loss_batch), wm.parameters())


def test_converted_batches_start_the_imagination_losses(loss_batch):
    torch.manual_seed(0)
    wm = tiny_world_model(2, image_size=SIZE)
    features, code = wm.trunk.feature_dim, wm.ban.code_dim
    actor = LatentActor(features, code, 2, units=16, layers=2)
    critic = LatentCritic(features, code, units=16, layers=2)
    actor_loss = ImaginationActorLoss(TwoStreamImagination(wm, actor, horizon=3), critic)
    make_target_updater(actor_loss)  # the slow critic: the loss's target params
    trunk = TrunkLoss(wm)
    starts = start_states(wm, loss_batch, in_keys=trunk.tensor_keys)
    assert starts.batch_size == (SLICES * (SLICE + 1),)  # one start per row: o_0 included
    out = actor_loss(starts)
    _finite_with_gradients(out, actor.parameters())
    _finite_with_gradients(ImaginationValueLoss(critic)(out), critic.parameters())


# ------------------------------------------------------------------------------------------ start_states keys
def test_start_states_honours_renamed_keys(loss_batch):
    wm = tiny_world_model(2, image_size=SIZE)
    target = loss_batch[keys.TARGET].clone()
    target[keys.IS_INIT][:, 3] = True  # a mid-sequence reset, so reading is_init or not changes the result
    renamed = TensorDict(
        {"obs": {"frames": target[keys.PIXELS]}, "act": target[keys.ACTION], "first": target[keys.IS_INIT]},
        batch_size=target.batch_size,
    )
    trunk = TrunkLoss(wm)
    trunk.set_keys(pixels=("obs", "frames"), action="act", is_init="first")

    def run(td, **kw):
        torch.manual_seed(5)
        return start_states(wm, td, **kw)

    default = run(target)
    for in_keys in (trunk.tensor_keys, {"pixels": ("obs", "frames"), "action": "act", "is_init": "first"}):
        got = run(renamed, in_keys=in_keys)
        for key in ("stoch", "deter"):
            torch.testing.assert_close(got[key], default[key], rtol=0, atol=0)
    nested = run(TensorDict({keys.TARGET: target}, batch_size=[]), in_keys=TrunkLoss(wm).tensor_keys)
    torch.testing.assert_close(nested["deter"], default["deter"], rtol=0, atol=0)
    ignored = run(renamed, in_keys={"pixels": ("obs", "frames"), "action": "act"})  # no is_init found: t = 0 only
    assert not torch.allclose(ignored["deter"], default["deter"])


def test_start_states_key_errors(loss_batch):
    wm = tiny_world_model(2, image_size=SIZE)
    with pytest.raises(KeyError) as err:
        start_states(wm, loss_batch[keys.TARGET], in_keys={"pixels": "frames"})
    message = err.value.args[0]
    assert "no 'frames' (the 'pixels' input)" in message and "Keys present:" in message and "'action'" in message
    with pytest.raises(ValueError, match=r"unknown field\(s\) \['reward'\]"):
        start_states(wm, loss_batch[keys.TARGET], in_keys={"reward": "r"})
    with pytest.raises(TypeError, match=r"no field\(s\) \['pixels', 'action', 'is_init'\]"):
        start_states(wm, loss_batch[keys.TARGET], in_keys=object())
