"""``veorl train`` under ``torchrun`` with 2 gloo ranks on CPU: it finishes, rank 0 alone writes (the run folder
holds what a one-process run's holds), a stopped run resumes to the very parameters of a straight one, a resume
with another number of ranks is refused naming both, and what several ranks cannot do yet is refused by key."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from veorl_torchrl.config import ConfigError
from veorl_torchrl.trainers.distributed import DistContext, shard_rows
from veorl_torchrl.trainers.run import check_distributed

pytestmark = pytest.mark.skipif(not torch.distributed.is_available(), reason="torch.distributed is not built")

# dead_code_steps=1: codes restart from each rank's own rows at every update, so the ranks stay equal only because
# rank 0's batch-dependent state is broadcast after each update (without it: RanksOutOfSync at the first checkpoint)
ARGS = ("env=synthetic_reach", "preset=debug", "env.image_size=32", "eval.record=0", "eval.imagined_video=false",
        "logger.progress=false", "model.dead_code_steps=1")  # fmt: skip


@pytest.fixture(scope="module")
def data(synthetic) -> list[str]:
    return [f"data.target_dir={synthetic['target']}", f"data.source_dir={synthetic['source']}"]


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_PORT")}
    return {**env, "OMP_NUM_THREADS": "1", "MUJOCO_GL": env.get("MUJOCO_GL", "egl")}


def _train(data, run_dir: Path, *extra: str, ranks: int = 2) -> subprocess.CompletedProcess:
    launch = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={ranks}"]
    cmd = [*(launch if ranks > 1 else [sys.executable]), "-m", "veorl_torchrl", "train", *ARGS, *data,
           f"run_dir={run_dir}", *extra]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=_env(), check=False)


def _modules(run_dir: Path) -> dict:
    return torch.load(run_dir / "checkpoint.pt", weights_only=True)["modules"]


def test_two_ranks_train_write_once_and_resume_exactly(data, tmp_path):
    straight = _train(data, tmp_path / "straight")
    assert straight.returncode == 0, straight.stdout[-2000:] + straight.stderr[-3000:]
    assert straight.stdout.count("done: 12 updates") == 1  # rank 0 alone prints the summary
    one = _train(data, tmp_path / "one", ranks=1)
    assert one.returncode == 0, one.stderr[-3000:]
    names = {p.relative_to(tmp_path / "one") for p in (tmp_path / "one").rglob("*") if "logs" not in p.parts}
    assert names == {p.relative_to(tmp_path / "straight") for p in (tmp_path / "straight").rglob("*")
                     if "logs" not in p.parts}  # fmt: skip
    record = json.loads((tmp_path / "straight" / "metrics.json").read_text())["distributed"]
    assert record["world_size"] == 2 and record["backend"] == "gloo" and record["allreduce_calls"] >= 12
    assert record["allreduce_bytes"] == pytest.approx(record["allreduce_calls"] * record["bytes_per_call"])
    state = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=True)
    assert state["world_size"] == 2 and len(state["rank_rng"]) == 2

    resumed = tmp_path / "resumed"
    stopped = _train(data, resumed, "stop_after=6")  # inside the world-model stage
    assert stopped.returncode == 0, stopped.stderr[-3000:]
    copy = tmp_path / "copy"
    shutil.copytree(resumed, copy)
    again = _train(data, resumed)
    assert again.returncode == 0, again.stderr[-3000:]
    a, b = _modules(tmp_path / "straight"), _modules(resumed)
    for name in a:
        for key in a[name]:
            assert torch.equal(a[name][key], b[name][key]), (name, key)

    refused = _train(data, copy, ranks=1)  # 2 ranks' random states cannot continue in 1 process
    assert refused.returncode == 1
    assert "written by 2 rank(s) and this run has 1" in refused.stderr and "--nproc_per_node=2" in refused.stderr


_SLOW = pytest.mark.skipif(not os.environ.get("VEORL_BENCH_TESTS"), reason="two more runs (~20 s); VEORL_BENCH_TESTS=1")


@pytest.mark.parametrize(
    ("algorithm", "latents"),
    [("veorl", "gaussian"), pytest.param("dreamerv2", "categorical", marks=[pytest.mark.slow, _SLOW])],
)  # the categorical (multinomial) draws are also unit-tested on 2 ranks in test_distributed.py
def test_two_ranks_with_half_batches_give_the_parameters_of_one_process(data, tmp_path, algorithm, latents):
    """One update of each stage: 2 ranks x batch B/2 and 1 process x batch B end with the same parameters to fp32
    tolerance (the noise and the batch statistics are the global batch's; without the sharded noise the largest
    difference is about 1e-3, with it about 5e-8). Gaussian latents with VeoRL, categorical ones (multinomial
    draws) with DreamerV2; the one-hot actor's draw is tested in test_distributed.py."""
    stages = ("schedule.ban_updates=1", "schedule.world_model_updates=1", "schedule.policy_updates=1")
    one_update = (*stages, "model.dead_code_steps=0", "eval.episodes=1", "eval.max_steps=2", f"algorithm={algorithm}",
                  f"model.stoch_type={latents}")  # fmt: skip
    runs = {n: _train(data, tmp_path / f"r{n}", *one_update, ranks=n) for n in (1, 2)}
    for n, proc in runs.items():
        assert proc.returncode == 0, (n, proc.stderr[-3000:])
    a, b = _modules(tmp_path / "r1"), _modules(tmp_path / "r2")
    assert a.keys() == b.keys()
    for name in a:
        for key, value in a[name].items():
            if value.is_floating_point():
                torch.testing.assert_close(b[name][key], value, rtol=1e-5, atol=1e-6, msg=f"{name}.{key}")
            else:
                assert torch.equal(b[name][key], value), (name, key)


def test_what_several_ranks_cannot_do_is_refused_by_key(compose, tmp_path):
    cfg = compose("preset=debug", f"run_dir={tmp_path}")
    check_distributed(cfg, DistContext())  # one process: anything goes
    with pytest.raises(ConfigError, match=r"data\.batch_size=4 cannot be split over 3 ranks"):
        check_distributed(compose("preset=debug", "data.batch_size=4", f"run_dir={tmp_path}"), DistContext(0, 3))
    with pytest.raises(ConfigError, match=r"online\.enabled=true with 2 ranks"):
        check_distributed(
            compose("preset=debug", "online.enabled=true", "eval.max_steps=20", f"run_dir={tmp_path}"),
            DistContext(0, 2),
        )


def test_each_rank_keeps_its_block_of_rows():
    batch = torch.arange(12).reshape(6, 2)
    assert torch.equal(shard_rows(batch, DistContext(1, 3)), batch[2:4])
    assert shard_rows(batch, DistContext()) is batch
    with pytest.raises(ValueError, match="6 rows cannot be split over 4 ranks"):
        shard_rows(batch, DistContext(0, 4))
