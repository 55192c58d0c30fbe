"""Shared test set-up: few CPU threads, and a fixed, per-test torch seed."""

from __future__ import annotations

import pytest
import torch

torch.set_num_threads(2)


@pytest.fixture(autouse=True)
def _seed_torch():
    """Seed torch with 0 for each test and restore the global RNG state afterwards."""
    state = torch.random.get_rng_state()
    torch.manual_seed(0)
    yield
    torch.random.set_rng_state(state)
