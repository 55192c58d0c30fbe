"""model.compile: the RSSM cells and the actor's / critic's MLPs are compiled in place (the checkpoint keys stay),
and a compiled debug run ends with the parameters of a plain one (the real run is slow: ~40 s of compiling)."""

from __future__ import annotations

import os

import pytest
import torch

from veorl_torchrl.trainers.build_models import ActionSpace, build_models


def _models(compile_: bool):
    from omegaconf import OmegaConf

    model = OmegaConf.create({"cnn_depth": 4, "deter_dim": 8, "hidden_dim": 8, "stoch_dim": 4, "units": 8,
                              "actor_layers": 2, "critic_layers": 2, "compile": compile_})  # fmt: skip
    behavior = OmegaConf.create({"actor_dist": None, "use_latent": True})
    torch.manual_seed(0)
    return build_models(model, behavior, ActionSpace(2, False, [-1.0, -1.0], [1.0, 1.0]), image_size=32, device="cpu")


def test_compiling_keeps_the_state_dict_keys_and_wraps_the_hot_paths():
    plain, compiled = _models(False), _models(True)
    for a, b in ((plain.world_model, compiled.world_model), (plain.actor, compiled.actor),
                 (plain.critic, compiled.critic)):  # fmt: skip
        assert list(a.state_dict()) == list(b.state_dict())  # nn.Module.compile: no "_orig_mod." prefix
        assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values(), strict=True))
    world_model = compiled.world_model
    assert world_model.trunk.cell._compiled_call_impl is not None and compiled.actor.net._compiled_call_impl is not None
    assert plain.world_model.trunk.cell._compiled_call_impl is None


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("VEORL_BENCH_TESTS"), reason="compiling takes ~40 s; VEORL_BENCH_TESTS=1")
def test_a_compiled_debug_run_ends_with_the_parameters_of_a_plain_one(compose, synthetic, tmp_path):
    from veorl_torchrl.trainers.run import train

    common = ("env=synthetic_reach", "preset=debug", "env.image_size=32", f"data.target_dir={synthetic['target']}",
              f"data.source_dir={synthetic['source']}", "eval.record=0", "eval.imagined_video=false")  # fmt: skip
    for name, flag in (("plain", "false"), ("compiled", "true")):
        assert train(compose(*common, f"run_dir={tmp_path / name}", f"model.compile={flag}"))["status"] == "finished"
    a, b = (torch.load(tmp_path / n / "checkpoint.pt", weights_only=True)["modules"] for n in ("plain", "compiled"))
    for name in a:
        for key, value in a[name].items():
            if value.is_floating_point():
                torch.testing.assert_close(b[name][key], value, rtol=1e-5, atol=1e-6)


def test_compile_mode_reaches_every_compiled_module_and_a_bad_mode_is_refused_by_key(monkeypatch, compose, tmp_path):
    from veorl_torchrl.config import ConfigError
    from veorl_torchrl.trainers.build_models import compile_hot_paths

    seen = []
    monkeypatch.setattr(torch.nn.Module, "compile", lambda self, **kw: seen.append((type(self).__name__, kw)))
    plain = _models(False)
    names = compile_hot_paths(plain.world_model, plain.actor, plain.critic, mode="reduce-overhead")
    assert len(seen) == len(names) >= 4 and all(kw == {"mode": "reduce-overhead"} for _, kw in seen)
    seen.clear()
    compile_hot_paths(plain.world_model, mode="default")  # default: torch.compile's own defaults, no mode passed
    assert seen and all(kw == {} for _, kw in seen)
    with pytest.raises(ConfigError, match=r"model\.compile_mode"):
        compose("preset=debug", "model.compile_mode=fast", f"run_dir={tmp_path}")


@pytest.mark.parametrize("mode", ["reduce-overhead", "max-autotune"])  # both record CUDA graphs on a GPU
def test_a_cuda_graph_mode_marks_each_update_as_a_new_graph_step(monkeypatch, compose, synthetic, tmp_path, mode):
    from veorl_torchrl.trainers.run import train

    steps = []
    monkeypatch.setattr(torch.nn.Module, "compile", lambda self, **kw: None)  # the mode's wiring, not compiling
    monkeypatch.setattr(torch.compiler, "cudagraph_mark_step_begin", lambda: steps.append(1))
    common = ("env=synthetic_reach", "preset=debug", "env.image_size=32", f"data.target_dir={synthetic['target']}",
              f"data.source_dir={synthetic['source']}", "eval.record=0", "eval.imagined_video=false",
              "model.compile=true")  # fmt: skip
    metrics = train(compose(*common, f"model.compile_mode={mode}", f"run_dir={tmp_path / 'graphs'}"))
    assert metrics["status"] == "finished" and len(steps) == metrics["updates"] == 12
    steps.clear()
    assert train(compose(*common, f"run_dir={tmp_path / 'plain'}"))["status"] == "finished" and not steps
