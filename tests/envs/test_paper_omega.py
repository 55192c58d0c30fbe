"""The paper's intrinsic-reward weights live with the benchmarks (the env registry), not in a loss."""

import pytest

from veorl_torchrl.envs.registry import BENCHMARKS, paper_omega


def test_the_papers_table_values_per_benchmark():
    # Table "omega in Eq. 6": Meta-World 0.05, CARLA 0.1 (highway stands in), MineDojo 1e-5 (Crafter stands in)
    assert {b: paper_omega(b) for b in BENCHMARKS} == {
        "metaworld": 0.05,
        "highway": 0.1,
        "crafter": 1e-5,
        "synthetic": 0.05,
    }


def test_an_unknown_benchmark_names_the_choices():
    with pytest.raises(ValueError, match=r"benchmark='carla'.*'metaworld', 'highway'"):
        paper_omega("carla")
