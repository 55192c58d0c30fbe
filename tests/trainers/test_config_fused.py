"""``algorithm.behavior.fused``: the codebook-table fast path's switch, from the config to the built rollout."""

from __future__ import annotations


def test_fused_default_and_override(compose):
    assert compose().algorithm.behavior.fused is True  # the fast path by default
    assert compose("algorithm.behavior.fused=false").algorithm.behavior.fused is False


def test_fused_reaches_the_built_rollout_and_loss(compose, data):
    from veorl_torchrl.trainers.build import build_run, check_inputs

    def loss(*overrides: str):
        cfg = compose(
            "preset=debug", *overrides, f"data.target_dir={data['target']}", f"data.source_dir={data['source']}"
        )
        return build_run(cfg, check_inputs(cfg, progress=False)).stages["policy"].steps[0].loss

    fast, plain = loss(), loss("algorithm.behavior.fused=false")
    assert fast.imagination.fused and fast.fused and fast.imagination.fast_path.code_tables
    assert not plain.imagination.fused and not plain.fused and not plain.imagination.fast_path.code_tables
