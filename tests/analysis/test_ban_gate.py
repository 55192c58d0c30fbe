"""Tests of the BAN gate (analysis/ban_gate.py) on hand-made labels (its stop in a run: tests/trainers)."""

from __future__ import annotations

import math

import pytest
import torch

from veorl_torchrl.analysis.ban_gate import ban_health, gate_verdict


def _actions(directions: list[int]) -> torch.Tensor:
    """One 2-D action per frame: compass direction d -> (cos, sin) of d * 90 degrees; row 0 (a start) zero."""
    angles = torch.tensor(directions, dtype=torch.float32) * math.pi / 2
    return torch.stack([angles.cos(), angles.sin()], -1)


def test_codes_that_follow_the_actions_have_nmi_one_and_constant_codes_perplexity_one():
    directions = [0, 0, 1, 2, 3, 1, 2, 3, 0, 1, 2, 3, 3]
    actions = _actions(directions)
    labels = torch.tensor([-1] + [d + 10 for d in directions[1:]])  # a code per direction, row 0 an episode start
    health = ban_health(labels, 16, actions, clusters=4)
    assert health.transitions == 12 and health.codes_in_use == 4 and health.action_clusters == 4
    counts = torch.bincount(labels[1:] - 10).double()
    p = counts / counts.sum()
    assert health.perplexity == pytest.approx(float(torch.exp(-(p * p.log()).sum())))  # exp(entropy)
    assert health.action_nmi == pytest.approx(1.0)

    constant = ban_health(torch.tensor([-1] + [5] * 12), 16, actions, clusters=4)
    assert constant.perplexity == pytest.approx(1.0) and constant.codes_in_use == 1
    assert constant.action_nmi == pytest.approx(0.0)
    passed, line = gate_verdict(constant, min_perplexity=4.0, min_action_nmi=0.05)
    assert not passed
    assert "perplexity 1.00 < min_perplexity 4" in line and "action NMI 0.000 < min_action_nmi 0.05" in line
    passed, line = gate_verdict(health, min_perplexity=3.0, min_action_nmi=0.5)
    assert passed and line.startswith("BAN gate passed")


def test_discrete_actions_are_their_own_clusters_and_bad_input_is_named():
    one_hot = torch.nn.functional.one_hot(torch.tensor([0, 1, 2, 1, 0, 2]), 3).float()
    labels = torch.tensor([-1, 4, 7, 4, 3, 7])  # transitions 1..5: actions 1,2,1,0,2 -> codes 4,7,4,3,7
    health = ban_health(labels, 8, one_hot)
    assert health.action_clusters == 3 and health.action_nmi == pytest.approx(1.0)
    assert ban_health(labels, 8).action_nmi is None
    with pytest.raises(ValueError, match="every label is -1"):
        ban_health(torch.full((4,), -1), 8)
    with pytest.raises(ValueError, match="actions has 5 rows, labels 6"):
        ban_health(labels, 8, one_hot[:5])
