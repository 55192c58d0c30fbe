"""Data-parallel scaling on this machine: world-model (stage 2) updates/s with 1 process against N gloo ranks under
``torchrun``, and the bytes all-reduced per update, so that a user can estimate multi-GPU scaling.

    python benchmarks/ddp_scaling.py                        # preset=cpu_small, 40 updates, 1 vs 2 ranks
    python benchmarks/ddp_scaling.py --updates 10 --tiny    # preset=debug, seconds (what the test runs)

Each configuration is one ``veorl train`` of ``--updates`` world-model updates (no BAN or policy updates, one
1-step evaluation at the end) on a synthetic dataset written first (``synthetic/reach``, random policy), with the
same global batch (``data.batch_size``): 1 process with 1 thread, 1 process with N threads (the same cores as N
ranks), and N ranks with 1 thread each. The rate is updates over the run's ``train_time_s`` (the update loop only,
no start-up), side by side in one invocation; the bytes come from the run's ``metrics.json`` ``distributed``
record (the gradient all-reduces: one flat buffer per loss step). On 2 cores N = 2 ranks cannot beat 1 process:
the ranks share the cores and add a collective per update; the figure is the overhead, and the bytes per update
divided by a GPU interconnect's bandwidth is the communication time per update there.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _env(threads: int) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_PORT")}
    return {**env, "OMP_NUM_THREADS": str(threads), "MUJOCO_GL": env.get("MUJOCO_GL", "egl")}


def _data(root: Path) -> list[str]:
    target, source = root / "target", root / "source"
    py = [sys.executable, "-m", "veorl_torchrl"]
    collect = ["collect", "env=synthetic/reach", "recipe=random", "episodes=12", f"out_dir={target}"]
    make_source = ["make-source", "benchmark=synthetic", "clips=12", f"out_dir={source}"]
    for folder, command in ((target, collect), (source, make_source)):
        if not folder.is_dir():
            subprocess.run([*py, *command, "image_size=32", "progress=false"], check=True, capture_output=True,
                           env=_env(1))  # fmt: skip
    return [f"data.target_dir={target}", f"data.source_dir={source}"]


def _run(name: str, ranks: int, threads: int, args, data: list[str], root: Path) -> dict:
    run_dir = root / f"r{ranks}t{threads}"
    overrides = ["env=synthetic_reach", f"preset={args.preset}", "env.image_size=32", "schedule.ban_updates=0",
                 f"schedule.world_model_updates={args.updates}", "schedule.policy_updates=0", "eval.episodes=1",
                 "eval.max_steps=1", "eval.record=0", "eval.imagined_video=false", "logger.progress=false",
                 f"threads={threads}", f"run_dir={run_dir}", *data]  # fmt: skip
    launch = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={ranks}"]
    cmd = [*(launch if ranks > 1 else [sys.executable]), "-m", "veorl_torchrl", "train", *overrides]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=_env(threads), check=False)
    if proc.returncode != 0:
        raise SystemExit(f"{name} failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    metrics = json.loads((run_dir / "metrics.json").read_text())
    wm = metrics["stage_updates"]["world_model"]
    record = metrics.get("distributed") or {}
    calls = record.get("allreduce_calls") or 0
    return {
        "name": name,
        "ranks": ranks,
        "threads": threads,
        "updates": wm,
        "rate": wm / metrics["train_time_s"],
        "bytes_per_update": record.get("allreduce_bytes", 0) / wm if calls else 0.0,  # stage 2 alone reduces
    }


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="cpu_small", help="the training preset (its model and batch)")
    parser.add_argument("--updates", type=int, default=40, help="world-model updates per run (40)")
    parser.add_argument("--ranks", type=int, default=2, help="N, the ranks of the data-parallel run (2)")
    parser.add_argument("--tiny", action="store_true", help="preset=debug and a few updates (seconds)")
    parser.add_argument("--out", default=None, help="results file (default benchmarks/results/ddp_scaling.txt)")
    args = parser.parse_args(argv)
    if args.tiny:
        args.preset, args.updates = "debug", min(args.updates, 6)
    n = args.ranks
    with tempfile.TemporaryDirectory(prefix="ddp_scaling_") as tmp:
        root = Path(tmp)
        data = _data(root)
        rows = [_run("1 process, 1 thread", 1, 1, args, data, root),
                _run(f"1 process, {n} threads", 1, n, args, data, root),
                _run(f"{n} ranks x 1 thread", n, 1, args, data, root)]  # fmt: skip
    base = rows[0]["rate"]
    lines = [
        "Data-parallel scaling (benchmarks/ddp_scaling.py)",
        f"command : python benchmarks/ddp_scaling.py {' '.join(argv if argv is not None else sys.argv[1:])}",
        f"settings: preset={args.preset}, {args.updates} world-model updates per run, synthetic/reach 32 px, "
        f"the same global batch; {os.cpu_count()} cores",
        "",
        f"{'configuration':<24} {'updates/s':>10} {'x 1 thread':>10} {'MB all-reduced / update':>24}",
    ]
    for r in rows:
        mb = r["bytes_per_update"] / 1e6
        lines.append(f"{r['name']:<24} {r['rate']:10.3f} {r['rate'] / base:10.2f} {mb:24.2f}")
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(args.out) if args.out else (None if args.tiny else ROOT / "benchmarks" / "results" / "ddp_scaling.txt")
    if out is not None:
        out.write_text(text)
        print(f"wrote {out}")
    return rows


if __name__ == "__main__":
    main()
