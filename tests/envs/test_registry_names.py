"""The env registry's public names: the paper's omega per benchmark (it lives with the benchmarks, not in a loss),
and the one spelling "behavior" (the old British-spelled names kept for one release)."""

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


def test_the_old_behaviour_names_still_work_with_a_deprecation_warning():
    import veorl_torchrl.envs as envs
    from veorl_torchrl.envs.behavior import BehaviorPolicy

    with pytest.warns(DeprecationWarning, match="BehaviorPolicy"):
        assert envs.BehaviourPolicy is BehaviorPolicy
    with pytest.warns(DeprecationWarning, match="make_behavior_policy"):
        assert envs.make_behaviour_policy is envs.make_behavior_policy
    with pytest.raises(AttributeError, match="no_such_name"):
        envs.no_such_name  # noqa: B018
