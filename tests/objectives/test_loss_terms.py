"""scaled_terms: the total's terms and scales must name the same terms."""

import pytest
import torch

from veorl_torchrl.objectives.loss_terms import scaled_terms


def test_each_term_is_multiplied_by_its_scale_and_prefixed():
    terms = {"image": torch.tensor(2.0), "kl": torch.tensor(3.0)}
    out = scaled_terms(terms, {"image": 0.5, "kl": 2.0}, owner="L")
    assert out.keys() == {"loss_image", "loss_kl"}
    assert out["loss_image"].item() == 1.0 and out["loss_kl"].item() == 6.0


def test_a_term_without_a_scale_or_a_scale_without_a_term_is_an_error():
    with pytest.raises(KeyError, match=r"L: terms computed without a scale: \['bc'\]; .* not computed: \[\]"):
        scaled_terms({"image": torch.tensor(1.0), "bc": torch.tensor(1.0)}, {"image": 1.0}, owner="L")
    with pytest.raises(KeyError, match=r"without a scale: \[\]; scales declared for terms not computed: \['kl'\]"):
        scaled_terms({"image": torch.tensor(1.0)}, {"image": 1.0, "kl": 1.0}, owner="L")
    with pytest.raises(KeyError, match="name it 'image'"):
        scaled_terms({"loss_image": torch.tensor(1.0)}, {"loss_image": 1.0}, owner="L")


def _batch():
    from veorl_torchrl.testing.synthetic import veorl_batch

    return veorl_batch(2, 6, 9, 5, image_size=32, seed=0)


def _drop(scales, name):
    return lambda *args: {k: v for k, v in scales(*args).items() if k != name}


@pytest.mark.parametrize(
    "make, term",
    [
        ("trunk", "trunk_kl"),
        ("plan", "plan_target_bc"),
        ("ban", "plan_kl"),
        ("ban_mmd", "mmd"),
    ],
)
def test_every_world_model_loss_refuses_a_term_it_computes_but_does_not_scale(make, term, monkeypatch):
    from veorl_torchrl.objectives import BehaviorAbstractionLoss, PlanNetLoss, TrunkLoss
    from veorl_torchrl.testing.tiny_models import tiny_world_model

    wm = tiny_world_model(2)
    loss = {
        "trunk": lambda: TrunkLoss(wm),
        "plan": lambda: PlanNetLoss(wm),
        "ban": lambda: BehaviorAbstractionLoss(wm, mmd_weight=0.0),
        "ban_mmd": lambda: BehaviorAbstractionLoss(wm, mmd_weight=5.0),
    }[make]()
    batch = _batch()
    assert all(torch.isfinite(v) for k, v in loss(batch).items() if k.startswith("loss_"))  # intact: it runs
    monkeypatch.setattr(loss, "scales", _drop(loss.scales, term))
    with pytest.raises(KeyError, match=rf"terms computed without a scale: \['{term}'\]"):
        loss(batch)
