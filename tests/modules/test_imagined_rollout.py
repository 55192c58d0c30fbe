"""``TwoStreamImagination.rollout``'s typed record, :class:`ImaginedRollout`: its fields, their shapes and values."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from veorl_torchrl.modules import ImaginedRollout, LatentActor, TwoStreamImagination
from veorl_torchrl.modules.imagination import TRUNK_KEYS
from veorl_torchrl.testing.tiny_models import tiny_world_model

H, N, A = 3, 5, 2


def _setup(plan_stream="rerooted", fused=True, **kw):
    torch.manual_seed(0)
    wm = tiny_world_model(A)
    use_latent = plan_stream != "none"
    actor = LatentActor(wm.trunk.feature_dim, wm.ban.code_dim, A, units=16, layers=2, use_latent=use_latent)
    imagination = TwoStreamImagination(wm, actor, horizon=H, plan_stream=plan_stream, fused=fused, **kw)
    gen = torch.Generator().manual_seed(1)
    start = TensorDict(
        stoch=torch.randn(N, wm.trunk.stoch_size, generator=gen),
        deter=torch.randn(N, wm.trunk.deter_dim, generator=gen),
        batch_size=[N],
    )
    return wm, actor, imagination, start


@pytest.mark.parametrize("intrinsic_states", ["sample", "mean"])
def test_two_stream_record_fields_and_shapes(intrinsic_states):
    wm, actor, imagination, start = _setup(intrinsic_states=intrinsic_states)
    torch.manual_seed(2)
    record = imagination.rollout(start)
    assert isinstance(record, ImaginedRollout) and record.batch_size == (N,)
    traj, features, codes = record.trajectory, wm.trunk.feature_dim, wm.ban.codebook.shape[0]
    assert traj.batch_size == (N, H + 1) and set(traj.keys()) == set(imagination.out_keys)
    assert record.actor_out.shape == (N, H, 2 * A)
    assert record.code_weights.shape == (N, H + 1, codes)
    # in value the weights are the one-hot of the code index, and w @ C is the trajectory's latent
    assert torch.equal(record.code_weights.detach(), torch.nn.functional.one_hot(traj["latent_index"], codes).float())
    assert torch.equal(imagination.latent_vectors(record.code_weights, traj["feature"].dtype), traj["latent"])
    mean_keys = ("feature_mean", "plan_feature_mean") if intrinsic_states == "mean" else ()
    for key in ("feature", "plan_feature", *mean_keys):
        given = getattr(record, f"next_{key}")
        assert given.shape == (N, H, features) and torch.equal(given, traj[key][:, 1:]), key
        assert record.next_of(key) is given
    if not mean_keys:
        assert record.next_feature_mean is None and record.next_plan_feature_mean is None
    # the kept outputs rebuild the rollout's own distributions
    dist = actor.dist_from_params(record.actor_out)
    again = actor(traj["feature"][:, :-1], traj["latent"][:, :-1])
    action = traj["action"][:, :-1]
    torch.testing.assert_close(dist.log_prob(action), again.log_prob(action))


def test_without_the_vectors_the_record_still_describes_the_latents():
    _, _, imagination, start = _setup()
    torch.manual_seed(2)
    lean = imagination.rollout(start, latent_vectors=False)
    torch.manual_seed(2)
    whole = imagination.rollout(start)
    assert "latent" not in lean.trajectory.keys() and set(lean.trajectory.keys()) == set(imagination.out_keys) - {
        "latent"
    }
    assert torch.equal(lean.trajectory["latent_index"], whole.trajectory["latent_index"])
    assert torch.equal(imagination.latent_vectors(lean.code_weights, torch.float32), whole.trajectory["latent"])


def test_forward_is_the_records_trajectory():
    _, _, imagination, start = _setup()
    torch.manual_seed(2)
    traj = imagination(start)
    torch.manual_seed(2)
    record = imagination.rollout(start)
    assert set(traj.keys()) == set(record.trajectory.keys())
    for key in traj.keys():
        assert torch.equal(traj[key], record.trajectory[key]), key


def test_trunk_only_record():
    _, _, imagination, start = _setup(plan_stream="none")
    record = imagination.rollout(start)
    assert set(record.trajectory.keys()) == set(TRUNK_KEYS) == set(imagination.out_keys)
    assert record.actor_out.shape == (N, H, 2 * A)
    assert record.code_weights is None and record.next_feature is None and record.next_plan_feature is None
    assert torch.equal(record.next_of("feature"), record.trajectory["feature"][:, 1:])


def test_plain_record_has_no_fast_path_fields():
    _, _, imagination, start = _setup(fused=False)
    record = imagination.rollout(start, latent_vectors=False)
    assert record.actor_out is None and record.code_weights is None
    assert record.trajectory["latent"].shape[:2] == (N, H + 1)
    assert torch.equal(record.next_feature, record.trajectory["feature"][:, 1:])


def test_record_of_a_bare_trajectory_and_its_errors():
    traj = TensorDict(feature=torch.randn(2, H + 1, 4), batch_size=[2, H + 1])
    record = ImaginedRollout.of(traj, {"next_feature": traj["feature"][:, 1:] + 1})
    assert record.batch_size == (2,) and torch.equal(record.next_of("feature"), traj["feature"][:, 1:] + 1)
    assert ImaginedRollout.of(traj).actor_out is None
    with pytest.raises(KeyError, match=r"key='reward'; expected one of \['feature'"):
        record.next_of("reward")
    with pytest.raises(KeyError, match=r"unknown field\(s\) \['weights'\]; expected actor_out, code_weights"):
        ImaginedRollout.of(traj, {"weights": None})
