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
