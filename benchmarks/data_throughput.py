"""Data-layer throughput: Meta-World collection steps/s and replay-buffer sampling frames/s.

    python benchmarks/data_throughput.py                  # both parts
    python benchmarks/data_throughput.py --skip-collect   # sampling only

1. Collection: the ``medium`` recipe on ``metaworld/<task>`` at 64x64 in one process (one core): env step +
   render + scripted policy + recording + compressed write, timed over whole episodes after the env is
   built, with and without fast rendering side by side. Target: >= 100 steps/s with fast rendering.
2. Sampling: a 200-episode x 500-step target dataset (501 frames each, 64x64, about 1.2 GB of pixels) is
   written in the episode format, cached as a memory map, and sampled by the target buffer ([16, 50] and
   the reference code's [50, 50]), the stage-2 window buffer ([16, 200]) and the full nested VeoRL batch.
   Target: >= 20,000 frames/s for [16, 50].
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import torch

from veorl_torchrl.collection.rollout import episode_seeds, run_episode
from veorl_torchrl.data.cache import load_cache
from veorl_torchrl.data.dataset_dir import episode_path
from veorl_torchrl.data.episodes import write_episode
from veorl_torchrl.data.replay import VeoRLBatchSampler, make_sequence_buffer
from veorl_torchrl.envs.registry import make_behavior_policy, make_gym_env


def collection_speed(task: str, episodes: int, fast_render: bool, out_dir: Path) -> tuple[float, int, float]:
    """Steps/s of whole episodes (reset, step, render, policy, recording, compressed write), env built first."""
    start = time.perf_counter()
    env = make_gym_env(f"metaworld/{task}", seed=0, image_size=64, fast_render=fast_render)
    policy = make_behavior_policy(f"metaworld/{task}", "medium")
    built = time.perf_counter() - start
    steps = 0
    start = time.perf_counter()
    for index in range(episodes):
        env_seed, rng = episode_seeds(0, index)
        episode, _ = run_episode(env, policy, env_seed=env_seed, rng=rng)
        write_episode(episode_path(out_dir, index), episode)
        steps += episode["image"].shape[0] - 1
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed, steps, built


def write_synthetic_dataset(root: Path, episodes: int, steps: int, *, source: bool = False) -> None:
    """Episodes with cheap-to-compress frames (a moving bar) in the real file format."""
    rng = np.random.default_rng(0)
    rows = steps + 1
    base = np.zeros((rows, 64, 64, 3), dtype=np.uint8)
    base[np.arange(rows), :, np.arange(rows) % 64, 0] = 255
    for i in range(episodes):
        image = base.copy()
        image[:, 0, 0, 1] = i % 256
        if source:
            write_episode(episode_path(root, i), {"image": image, "is_first": np.arange(rows) == 0}, source=True)
            continue
        action = rng.uniform(-1, 1, (rows, 4)).astype(np.float32)
        action[0] = 0
        reward = rng.uniform(0, 10, rows).astype(np.float32)
        reward[0] = 0
        write_episode(episode_path(root, i), {"image": image, "action": action, "reward": reward})


def sampling_speed(sample, frames_per_batch: int, seconds: float) -> tuple[float, float]:
    sample()  # warm-up (builds the sampler's trajectory cache)
    count = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        sample()
        count += 1
    elapsed = time.perf_counter() - start
    return count * frames_per_batch / elapsed, 1e3 * elapsed / count


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="button-press")
    parser.add_argument("--episodes", type=int, default=2, help="collection episodes per setting")
    parser.add_argument("--dataset-episodes", type=int, default=200)
    parser.add_argument("--dataset-steps", type=int, default=500)
    parser.add_argument("--seconds", type=float, default=5.0, help="sampling time per measurement")
    parser.add_argument("--skip-collect", action="store_true")
    parser.add_argument("--skip-sampling", action="store_true")
    parser.add_argument("--workdir", default=None, help="where the synthetic dataset goes (default: a temp dir)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    workdir = Path(args.workdir or tempfile.mkdtemp(prefix="veorl_throughput_"))
    print(f"torch {torch.__version__}, 1 thread, cpu count {os.cpu_count()}")

    if not args.skip_collect:
        print(f"\n== collection: metaworld/{args.task}, medium recipe, 64x64, one process ==")
        fast, steps, built = collection_speed(args.task, args.episodes, True, workdir / "fast")
        slow, _, _ = collection_speed(args.task, 1, False, workdir / "default")
        print(f"MUJOCO_GL={os.environ.get('MUJOCO_GL')}, LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS', '(unset)')}")
        print(f"env construction : {built:7.2f} s (once per worker)")
        print(f"fast rendering   : {fast:7.1f} steps/s over {steps} steps, npz writes included (target >= 100)")
        print(f"default rendering: {slow:7.1f} steps/s (fast is {fast / slow:.1f}x)")

    root = workdir / "target"
    if args.skip_sampling:
        shutil.rmtree(workdir, ignore_errors=True) if args.workdir is None else None
        return
    try:
        print(f"\n== sampling: {args.dataset_episodes} episodes x {args.dataset_steps} steps, 64x64 ==")
        start = time.perf_counter()
        write_synthetic_dataset(root, args.dataset_episodes, args.dataset_steps)
        written = time.perf_counter() - start
        start = time.perf_counter()
        cache = load_cache(root, min_length=50)
        built = time.perf_counter() - start
        pixels_gb = cache.data["pixels"].numel() / 1e9
        print(f"wrote npz in {written:.1f} s, built memmap cache ({pixels_gb:.2f} GB pixels) in {built:.1f} s")
        generator = torch.Generator().manual_seed(0)
        for num_slices, slice_len, label in (
            (16, 50, "target [16, 50]"),
            (50, 50, "target [50, 50]"),
            (16, 200, "window [16, 200]"),
        ):
            buffer = make_sequence_buffer(cache, num_slices=num_slices, slice_len=slice_len, generator=generator)
            rate, ms = sampling_speed(buffer.sample, num_slices * slice_len, args.seconds)
            goal = " (target >= 20,000)" if (num_slices, slice_len) == (16, 50) else ""
            print(f"{label:18s}: {rate:9,.0f} frames/s, {ms:6.1f} ms/batch{goal}")
        write_synthetic_dataset(workdir / "source", 100, 99, source=True)
        sampler = VeoRLBatchSampler.from_directories(
            root, workdir / "source", num_slices=16, slice_len=50, source_slice_len=25, window_len=200, seed=0
        )
        frames = 16 * 50 + 16 * 25 + 16 * 200
        rate, ms = sampling_speed(sampler.sample, frames, args.seconds)
        print(f"{'nested VeoRL batch':18s}: {rate:9,.0f} frames/s, {ms:6.1f} ms/batch (target+source+window)")
    finally:
        if args.workdir is None:
            shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    main()
