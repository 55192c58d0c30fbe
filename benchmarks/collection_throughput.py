"""Online collection throughput: env steps/s of a TorchRL collector driving the VeoRL acting policy.

    MUJOCO_GL=egl python benchmarks/collection_throughput.py                     # Meta-World, 32 and 64 px
    python benchmarks/collection_throughput.py --model debug small --frames 2000  # two model sizes
    python benchmarks/collection_throughput.py --env synthetic/reach --tiny       # seconds (what the test runs)

For each frame size (``--sizes``) it builds ``make_torchrl_env(--env, seed=i, image_size=S)`` under the VeoRL
policy's env transforms (``InitTracker`` + the recurrent-state ``TensorDictPrimer``), a VeoRL world model and
latent actor of each ``--model`` size (``configs/model/<name>.yaml``; untrained weights: throughput does not
depend on them) and ``VeoRLActingPolicy(wm, actor, action_spec=env.action_spec)``, and times, under
``ExplorationType.RANDOM`` (the collector default: the actor's sample):

* ``1 process``: ``torchrl.collectors.Collector(make_env, policy)``, env and policy in this process;
* ``ParallelEnv(N)``: ``Collector(ParallelEnv(N, make_env), policy)``: N env workers, the policy batched here;
* ``ParallelEnv-pipe(N)`` (``--parallel penv-pipe``, not run by default): the same with
  ``ParallelEnv(use_buffers=False)``: the data go through the pipes and the main process blocks in ``select``
  where the default (shared-memory buffers) spin-polls the workers' done flags, which takes a core from them
  when the workers and the main process are more than the cores;
* ``MultiSync(N)``: ``MultiSyncCollector([make_env] * N, policy)``: N collector workers, each with its env and a
  copy of the policy (weights in shared memory);

each with ``policy=None`` (TorchRL's ``RandomPolicy`` of the action spec: the render-bound limit) and with the
VeoRL policy; and the online phase's own path (``--online``, on by default):

* ``Online(N)``: whole episodes of ``--online-steps`` steps rolled by ``trainers/online_workers.roll_episode``
  (each reseeded, as ``online.workers`` does), in this process (N=1) or in N ``EpisodeWorkers`` processes,
  ``--online-episodes`` per round; its ``x random`` is over the one-process random collector (there is no random
  counterpart of this path).
 Every collector is built and warmed up (``--warmup-batches``) first; then ``--repeats`` rounds
take turns (random and VeoRL of one variant back to back, their order swapped every round), each measuring
``--frames / --repeats`` frames per collector. A row's rate is its frames over its time summed over the
rounds; ``x random`` is that over the random-policy rate of the same size and variant (target: >= ``--target``,
0.7), with the per-round ratios beside it.

A short profile (``--profile-steps`` single steps in this process) splits one step into the policy forward, the
TorchRL env step and, for Meta-World, the MuJoCo render alone, and compares their sum with the collector's
time per step. The table goes to ``benchmarks/results/collection_throughput.txt`` (``--out``; ``--tiny`` writes
nothing unless ``--out`` is given) with the command line, the date, the versions and the CPU.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before MuJoCo is imported; the spawned workers inherit it
os.environ.setdefault("LP_NUM_THREADS", "0")  # llvmpipe renders in the calling thread (envs/rendering.py)
os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")  # highway-env (pygame) without a display

import argparse  # noqa: E402
import functools  # noqa: E402
import gc  # noqa: E402
import platform  # noqa: E402
import shlex  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
import warnings  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from datetime import datetime  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import torch  # noqa: E402
import torchrl  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402
from torchrl.collectors import Collector, MultiSyncCollector  # noqa: E402
from torchrl.data import Categorical, OneHot  # noqa: E402
from torchrl.envs import Compose, EnvBase, ParallelEnv, TransformedEnv  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type  # noqa: E402
from tqdm import tqdm  # noqa: E402

from veorl_torchrl.envs.registry import make_torchrl_env  # noqa: E402
from veorl_torchrl.modules.acting_policy import VeoRLActingPolicy  # noqa: E402
from veorl_torchrl.trainers.build_models import ActionSpace, build_models  # noqa: E402
from veorl_torchrl.trainers.online import episode_from_rollout, make_online_env  # noqa: E402
from veorl_torchrl.trainers.online_workers import EpisodeWorkers, roll_episode  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MODEL_DIR = ROOT / "configs" / "model"
RESULTS = ROOT / "benchmarks" / "results" / "collection_throughput.txt"
PARALLEL = ("penv", "penv-pipe", "msync")
RANDOM = "random"


# ---------------------------------------------------------------------------------------------------- env and models
def make_env(name: str, image_size: int, transforms: Compose, seed: int = 0, threads: int | None = None) -> EnvBase:
    """``TransformedEnv(make_torchrl_env(name, ...), transforms)``; module level, so spawned workers can unpickle it."""
    if threads is not None:
        torch.set_num_threads(threads)
    return TransformedEnv(make_torchrl_env(name, seed=seed, image_size=image_size), transforms.clone())


def action_space(spec: Any) -> ActionSpace:
    """The :class:`ActionSpace` of a TorchRL action spec (one-hot / categorical: discrete; else a box)."""
    if isinstance(spec, (OneHot, Categorical)):
        n = spec.shape[-1] if isinstance(spec, OneHot) else int(spec.space.n)
        return ActionSpace(n, True, [0.0] * n, [1.0] * n)
    dim = spec.shape[-1]
    low = spec.space.low.flatten().tolist() if hasattr(spec.space, "low") else [-1.0] * dim
    high = spec.space.high.flatten().tolist() if hasattr(spec.space, "high") else [1.0] * dim
    return ActionSpace(dim, False, low, high)


def model_names() -> list[str]:
    return sorted(p.stem for p in MODEL_DIR.glob("*.yaml"))


def build_policy(model: str, env: EnvBase, image_size: int) -> VeoRLActingPolicy:
    """Untrained VeoRL world model + latent actor of ``configs/model/<model>.yaml`` (``algorithm/veorl.yaml``'s
    behaviour: the latent actor, its default distribution), as the acting policy of ``env``."""
    cfg = OmegaConf.load(MODEL_DIR / f"{model}.yaml")
    behavior = OmegaConf.load(ROOT / "configs" / "algorithm" / "veorl.yaml").get("behavior")
    behavior = OmegaConf.create({"actor_dist": behavior.get("actor_dist"), "use_latent": behavior.get("use_latent")})
    models = build_models(cfg, behavior, action_space(env.action_spec), image_size=image_size, device="cpu")
    models.world_model.eval()
    models.actor.eval()
    return VeoRLActingPolicy(models.world_model, models.actor, action_spec=env.action_spec)


# ---------------------------------------------------------------------------------------------------- measurement
@dataclass
class Cell:
    """One collector (size, variant, policy) and its timings."""

    size: int
    variant: str
    policy: str
    envs: int
    collector: Any = None
    iterator: Any = None
    error: str | None = None
    frames: int = 0
    seconds: float = 0.0
    round_rates: list[float] = field(default_factory=list)

    @property
    def label(self) -> str:
        names = {
            "single": "1 process",
            "penv": "ParallelEnv",
            "penv-pipe": "ParallelEnv-pipe",
            "msync": "MultiSync",
            "online": "Online",
        }
        return names[self.variant] + ("" if self.variant == "single" else f"({self.envs})")

    @property
    def rate(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("nan")

    def measure(self, frames: int, threads: int, bar: tqdm) -> None:
        torch.set_num_threads(threads)  # closing a ParallelEnv / MultiSync resets this process's thread count
        done, start = 0, time.perf_counter()
        while done < frames:
            batch = next(self.iterator)
            done += batch.numel()
            bar.update(batch.numel())
        elapsed = time.perf_counter() - start
        self.frames += done
        self.seconds += elapsed
        self.round_rates.append(done / elapsed)

    def shutdown(self) -> None:
        if self.collector is None:
            return
        try:
            self.collector.shutdown()
        finally:
            # the weight-sync schemes of a multiprocess collector outlive shutdown(); their __del__ at interpreter
            # exit hangs (it starts a queue thread during finalization), so close them while we can
            for scheme in (getattr(self.collector, "_weight_sync_schemes", None) or {}).values():
                try:
                    scheme.shutdown()
                except Exception:  # noqa: BLE001 - best-effort cleanup
                    pass
            self.collector = self.iterator = None
            gc.collect()


def build_cell(cell: Cell, env_fn, policy, *, frames_per_batch: int, threads: int, warmup: int) -> None:
    """Build ``cell``'s collector (``policy=None``: RandomPolicy) and run ``warmup`` batches; an error is kept."""
    kwargs = {"frames_per_batch": frames_per_batch, "total_frames": -1, "exploration_type": ExplorationType.RANDOM}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            if cell.variant == "single":
                cell.collector = Collector(functools.partial(env_fn, seed=0), policy, **kwargs)
            elif cell.variant in ("penv", "penv-pipe"):
                env = ParallelEnv(
                    cell.envs,
                    env_fn,
                    create_env_kwargs=[{"seed": i} for i in range(cell.envs)],
                    num_threads=threads,
                    num_sub_threads=threads,
                    use_buffers=cell.variant == "penv",
                )
                cell.collector = Collector(env, policy, **kwargs)
            else:
                schemes = None
                if policy is not None:
                    from torchrl.weight_update import SharedMemWeightSyncScheme

                    schemes = {"policy": SharedMemWeightSyncScheme(atomic=False)}  # 0.15's default, stated
                cell.collector = MultiSyncCollector(
                    [functools.partial(env_fn, seed=i, threads=threads) for i in range(cell.envs)],
                    policy,
                    num_threads=threads,
                    num_sub_threads=threads,
                    weight_sync_schemes=schemes,
                    **kwargs,
                )
            cell.iterator = iter(cell.collector)
            for _ in range(warmup):
                next(cell.iterator)
    except Exception as err:  # noqa: BLE001 - reported in the table
        cell.error = f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"[:160]
        traceback.print_exc()
        cell.shutdown()


class OnlineRoller:
    """The online phase's collection of one cell: ``roll_episode`` in this process (1 env) or ``EpisodeWorkers``."""

    def __init__(self, cell: Cell, env_name: str, policy: VeoRLActingPolicy, *, steps: int) -> None:
        self.cell, self.policy, self.steps, self.next_seed = cell, policy, steps, 0
        make = functools.partial(make_online_env, env_name, cell.size, {})
        if cell.envs == 1:
            self.env, self.workers = TransformedEnv(make(0), policy.env_transforms()), None
        else:
            self.env = None
            self.workers = EpisodeWorkers(
                cell.envs, make, policy, build_seed=0, exploration="sample", max_steps=steps,
                to_episode=episode_from_rollout,
            )  # fmt: skip

    def roll(self, episodes: int) -> int:
        """Roll ``episodes`` episodes (each its own seed); returns the env steps."""
        seeds = range(self.next_seed, self.next_seed + episodes)
        self.next_seed += episodes
        if self.workers is not None:
            return sum(length for _, length in self.workers.roll([(s, s) for s in seeds]))
        return sum(
            int(roll_episode(self.env, self.policy, s, exploration="sample", max_steps=self.steps).shape[0])
            for s in seeds
        )

    def measure(self, episodes: int, threads: int, bar: tqdm) -> None:
        torch.set_num_threads(threads)
        start = time.perf_counter()
        done = self.roll(episodes)
        elapsed = time.perf_counter() - start
        bar.update(done)
        self.cell.frames += done
        self.cell.seconds += elapsed
        self.cell.round_rates.append(done / elapsed)

    def shutdown(self) -> None:
        if self.workers is not None:
            self.workers.close()
        if self.env is not None:
            self.env.close()


def raw_render(env: EnvBase):
    """The simulator's own render call under ``env`` (Meta-World: the MuJoCo renderer), or None."""
    gym_env = getattr(getattr(env, "base_env", env), "_env", None)
    inner = getattr(gym_env, "unwrapped", None)
    metaworld = getattr(inner, "unwrapped_metaworld", None)
    return getattr(metaworld, "render", None)


def profile(env_fn, policy: VeoRLActingPolicy, steps: int, threads: int) -> dict[str, float]:
    """Per-step ms of the policy forward, the TorchRL env step (``step_and_maybe_reset``) and the render alone."""
    torch.set_num_threads(threads)
    env = env_fn(seed=100)
    render = raw_render(env)
    policy_s = env_s = render_s = 0.0
    with set_exploration_type(ExplorationType.RANDOM):
        td = env.reset()
        for i in range(steps + 5):  # 5 untimed steps first
            t0 = time.perf_counter()
            td = policy(td)
            t1 = time.perf_counter()
            _, td = env.step_and_maybe_reset(td)
            t2 = time.perf_counter()
            if render is not None:
                render()
            t3 = time.perf_counter()
            if i >= 5:
                policy_s, env_s, render_s = policy_s + t1 - t0, env_s + t2 - t1, render_s + t3 - t2
    env.close()
    out = {"policy_ms": 1e3 * policy_s / steps, "env_ms": 1e3 * env_s / steps}
    out["render_ms"] = 1e3 * render_s / steps if render is not None else float("nan")
    return out


# ---------------------------------------------------------------------------------------------------- report
def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def table(cells: list[Cell], target: float) -> list[str]:
    base = {(c.size, c.variant): c.rate for c in cells if c.policy == RANDOM and c.error is None}
    single = {c.size: c.rate for c in cells if c.policy == RANDOM and c.variant == "single" and c.error is None}
    base.update({(size, "online"): rate for size, rate in single.items()})  # the online path has no random rows
    head = (
        f"{'size':>4}  {'variant':<19} {'policy':<14} {'steps/s':>8} {'ms/step':>8} {'x random':>8}  "
        f"{'per round':<24} {f'>= {target:g}x':<8} {'x 1-proc random':>15}"
    )
    lines = [head, "-" * len(head)]
    for c in cells:
        if c.error is not None:
            lines.append(f"{c.size:>4}  {c.label:<19} {c.policy:<14} failed: {c.error}")
            continue
        ref = base.get((c.size, c.variant))
        ratio = c.rate / ref if ref else float("nan")
        rounds = [r / ref for r in c.round_rates] if ref and c.policy != RANDOM else []
        rounds_s = " ".join(f"{r:.2f}" for r in rounds) if rounds else ""
        verdict = "" if c.policy == RANDOM else ("yes" if ratio >= target else "NO")
        vs_single = c.rate / single[c.size] if single.get(c.size) else float("nan")
        lines.append(
            f"{c.size:>4}  {c.label:<19} {c.policy:<14} {c.rate:8.1f} {1e3 / c.rate:8.2f} {ratio:8.2f}  "
            f"{rounds_s:<24} {verdict:<8} {vs_single:15.2f}"
        )
    return lines


def profile_table(profiles: list[tuple[int, str, dict[str, float]]], cells: list[Cell]) -> list[str]:
    rates = {(c.size, c.variant, c.policy): c.rate for c in cells if c.error is None}
    head = (
        f"{'size':>4}  {'policy':<14} {'policy fwd':>10} {'env step':>9} {'(render)':>9} {'sum':>7} "
        f"{'collector':>9} {'coll. rand':>10} {'predicted':>9}"
    )
    lines = [head, "-" * len(head)]
    for size, name, p in profiles:
        total = p["policy_ms"] + p["env_ms"]
        coll = 1e3 / rates.get((size, "single", name), float("nan"))
        coll_rand = 1e3 / rates.get((size, "single", RANDOM), float("nan"))
        lines.append(
            f"{size:>4}  {name:<14} {p['policy_ms']:10.2f} {p['env_ms']:9.2f} {p['render_ms']:9.2f} {total:7.2f} "
            f"{coll:9.2f} {coll_rand:10.2f} {p['env_ms'] / total:9.2f}"
        )
    return lines


# ---------------------------------------------------------------------------------------------------- main
def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="metaworld/button-press", help="env name of veorl_torchrl.envs.registry")
    parser.add_argument("--sizes", type=int, nargs="+", default=[32, 64], help="frame sizes (px)")
    parser.add_argument("--model", nargs="+", default=["small"], choices=model_names(), help="configs/model sizes")
    parser.add_argument("--parallel", nargs="*", default=["penv", "msync"], choices=PARALLEL, help="parallel variants")
    parser.add_argument("--workers", type=int, default=2, help="envs of the parallel variants")
    parser.add_argument("--frames", type=int, default=None, help="measured frames per collector (1000; tiny 40)")
    parser.add_argument("--frames-per-batch", type=int, default=None, help="collector batch, all envs (50; tiny 20)")
    parser.add_argument("--repeats", type=int, default=None, help="interleaved rounds sharing --frames (4; tiny 2)")
    parser.add_argument("--warmup-batches", type=int, default=1, help="untimed batches per collector")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per process")
    parser.add_argument("--profile-steps", type=int, default=None, help="single steps profiled per size (200)")
    parser.add_argument("--online", action=argparse.BooleanOptionalAction, default=True, help="the Online(N) rows")
    parser.add_argument("--online-episodes", type=int, default=None, help="online episodes per round (4; tiny 2)")
    parser.add_argument("--online-steps", type=int, default=None, help="steps per online episode (150; tiny 10)")
    parser.add_argument("--target", type=float, default=0.7, help="VeoRL / random rate target")
    parser.add_argument("--tiny", action="store_true", help="a few dozen frames (seconds)")
    parser.add_argument("--out", default=None, help=f"results file ({RESULTS.relative_to(ROOT)}; tiny: none)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = parser.parse_args(argv)
    args.frames = args.frames or (40 if args.tiny else 1000)
    args.frames_per_batch = args.frames_per_batch or (20 if args.tiny else 50)
    args.repeats = args.repeats or (2 if args.tiny else 4)
    if args.profile_steps is None:
        args.profile_steps = 10 if args.tiny else 200
    args.online_episodes = args.online_episodes or (2 if args.tiny else 4)
    args.online_steps = args.online_steps or (10 if args.tiny else 150)
    if args.online and args.online_episodes % args.workers:
        parser.error(f"--online-episodes {args.online_episodes} is not a multiple of --workers {args.workers}")
    if args.out is None and not args.tiny:
        args.out = str(RESULTS)
    if args.frames_per_batch % args.workers:
        parser.error(f"--frames-per-batch {args.frames_per_batch} is not a multiple of --workers {args.workers}")
    return args


def run_size(args: argparse.Namespace, size: int) -> tuple[list[Cell], list]:
    """Build, warm up and time every collector of one frame size; then the profile."""
    torch.manual_seed(0)
    probe = make_torchrl_env(args.env, seed=0, image_size=size)
    policies = {name: build_policy(name, probe, size) for name in args.model}
    probe.close()
    names = [RANDOM, *(f"veorl-{m}" for m in args.model)]
    # every policy writes the same state keys (sizes differ per model): one env factory per policy
    env_fns = {
        f"veorl-{m}": functools.partial(make_env, args.env, size, p.env_transforms()) for m, p in policies.items()
    }
    env_fns[RANDOM] = env_fns[names[1]]  # the random collector runs on the same transformed env
    cells = []
    for variant in ("single", *args.parallel):
        for name in names:
            cells.append(Cell(size, variant, name, 1 if variant == "single" else args.workers))
    print(f"\n== {args.env} at {size} px: building {len(cells)} collectors ==", flush=True)
    for cell in tqdm(cells, desc=f"{size}px build+warm-up", disable=args.no_progress, leave=False):
        policy = None if cell.policy == RANDOM else policies[cell.policy.removeprefix("veorl-")]
        build_cell(
            cell,
            env_fns[cell.policy],
            policy,
            frames_per_batch=args.frames_per_batch,
            threads=args.threads,
            warmup=args.warmup_batches,
        )
    live = [c for c in cells if c.error is None]
    per_round = max(args.frames_per_batch, args.frames // args.repeats)
    total = per_round * len(live) * args.repeats
    bar = tqdm(total=total, desc=f"{size}px frames", unit="f", disable=args.no_progress, mininterval=2.0)
    try:
        for r in range(args.repeats):
            for variant in ("single", *args.parallel):
                group = [c for c in live if c.variant == variant]
                for cell in group if r % 2 == 0 else group[::-1]:
                    bar.set_postfix_str(f"round {r + 1}/{args.repeats} {cell.label} {cell.policy}")
                    cell.measure(per_round, args.threads, bar)
    finally:
        bar.close()
        for cell in cells:
            cell.shutdown()
    cells += run_online(args, size, policies)
    profiles = []
    if args.profile_steps > 0:
        for model, policy in policies.items():
            profiles.append((size, f"veorl-{model}", profile(env_fns[f"veorl-{model}"], policy, args.profile_steps,
                                                             args.threads)))  # fmt: skip
    return cells, profiles


def run_online(args: argparse.Namespace, size: int, policies: dict[str, VeoRLActingPolicy]) -> list[Cell]:
    """Time the online phase's path, in this process and in ``--workers`` worker processes, rounds interleaved."""
    if not args.online:
        return []
    cells = [Cell(size, "online", f"veorl-{m}", n) for m in policies for n in sorted({1, args.workers})]
    rollers = []
    try:
        for cell in tqdm(cells, desc=f"{size}px online start+warm-up", disable=args.no_progress, leave=False):
            roller = OnlineRoller(cell, args.env, policies[cell.policy.removeprefix("veorl-")], steps=args.online_steps)
            rollers.append(roller)
            roller.roll(cell.envs)  # warm-up: one episode per worker (the workers' imports and env builds)
        total = args.repeats * args.online_episodes * args.online_steps * len(cells)
        bar = tqdm(total=total, desc=f"{size}px online steps", unit="f", disable=args.no_progress, mininterval=2.0)
        for r in range(args.repeats):
            for roller in rollers if r % 2 == 0 else rollers[::-1]:
                roller.measure(args.online_episodes, args.threads, bar)
        bar.close()
    finally:
        for roller in rollers:
            roller.shutdown()
    return cells


def main(argv: list[str] | None = None) -> list[Cell]:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    given = sys.argv[1:] if argv is None else argv
    command = " ".join(shlex.quote(a) for a in ["python", "benchmarks/collection_throughput.py", *given])
    header = [
        "Online collection throughput (benchmarks/collection_throughput.py)",
        f"command : MUJOCO_GL={os.environ.get('MUJOCO_GL')} {command}",
        f"date    : {datetime.now().isoformat(timespec='seconds')}",
        f"versions: torch {torch.__version__}, torchrl {torchrl.__version__}, python {platform.python_version()}",
        f"cpu     : {cpu_model()}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start",
        f"settings: env {args.env}, models {' '.join(args.model)}, {args.frames} frames per collector in "
        f"{args.repeats} interleaved rounds, batches of {args.frames_per_batch}, {args.warmup_batches} warm-up "
        f"batch(es), {args.threads} torch thread(s) per process, LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS')}, "
        "exploration RANDOM (actor samples)"
        + (
            f"; Online(N): {args.online_episodes} episodes of {args.online_steps} steps per round"
            if args.online
            else ""
        ),
    ]
    print("\n".join(header), flush=True)
    start = time.perf_counter()
    cells, profiles = [], []
    for size in args.sizes:
        c, p = run_size(args, size)
        cells += c
        profiles += p
    elapsed = time.perf_counter() - start
    lines = [
        *header,
        "",
        "steps/s: frames / seconds over the rounds; x random: over the random-policy rate of the same size and",
        "variant; per round: that ratio per round; x 1-proc random: over the one-process random collector.",
        "Online(N): the online phase's episodes (online.workers=N); its x random is over the one-process random.",
        "",
        *table(cells, args.target),
    ]
    if profiles:
        lines += [
            "",
            f"profile: ms per step over {args.profile_steps} single steps in one process (policy forward, TorchRL",
            "env step = physics + render + wrappers, render = the MuJoCo render alone, Meta-World only); collector /",
            "coll. rand: ms per step of the one-process collectors above; predicted: env / (policy + env), the",
            "ratio to random if the collector added nothing.",
            "",
            *profile_table(profiles, cells),
        ]
    lines += ["", f"total time {elapsed:.0f} s"]
    print("\n" + "\n".join(lines[len(header) :]), flush=True)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text("\n".join(lines) + "\n")
        print(f"wrote {out}")
    return cells


if __name__ == "__main__":
    main()
