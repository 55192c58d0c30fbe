"""Run a benchmark protocol: build each task's datasets once, then every run as its own `veorl train` process
(and each reference policy the protocol lists as a `veorl reference` process, which reads no dataset).

The output folder holds::

    protocol.yaml                              the protocol used (another protocol is refused in this folder)
    logs/<command>-<dataset>.log               output of each dataset build
    runs/<algorithm>/<task>/seed<k>/           one run folder each (train.log: its output; metrics.json when done)
    results.csv, results.md, ...               the aggregated results (:mod:`veorl_torchrl.benchmarking.aggregate`)

Running the same protocol into the same folder again resumes: finished runs (``metrics.json`` with status
``finished``) are skipped, unfinished ones continue from their checkpoint (the train command resumes by itself),
failed ones are tried again. Dataset builds resume or skip completed work by themselves.

A run on a ``pretrained_on`` task (:mod:`veorl_torchrl.benchmarking.protocol`) starts from its pretraining run
(``init.from_run``, set by :func:`~veorl_torchrl.benchmarking.protocol.expand`): it is launched only once that run
has finished (with ``--workers N``, the other runs go on meanwhile; a free slot takes the first run in
:func:`expand` order whose pretraining run is done), and when the pretraining run failed, stopped or was gated it
is not run at all: its record has status ``skipped`` and the reason. Running the protocol again tries it again.

Command line: ``veorl benchmark <protocol name or path> [--out DIR] [--workers N] [--dry-run] [--aggregate-only]
[--launcher local|submitit-slurm|submitit-local] [--launcher-opt KEY=VALUE ...]``
(:func:`main`).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any

import yaml
from omegaconf import OmegaConf
from tqdm.auto import tqdm

from veorl_torchrl.atomic_files import write_text_atomic
from veorl_torchrl.benchmarking.launchers import LAUNCHERS, make_runner, parse_launcher_options
from veorl_torchrl.benchmarking.protocol import (
    FIELDS,
    DatasetSpec,
    Protocol,
    ProtocolError,
    RunSpec,
    datasets,
    expand,
    load_protocol,
    override_key,
)

__all__ = [
    "DEFAULT_LAUNCHER",
    "ProtocolMismatch",
    "check_out_dir",
    "dataset_command",
    "main",
    "run_protocol",
    "run_status",
    "train_command",
]

DEFAULT_LAUNCHER: tuple[str, ...] = (sys.executable, "-m", "veorl_torchrl")
"""The argv prefix before ``train`` / ``collect`` / ``make-source``: this interpreter's ``veorl`` command line."""
PROTOCOL_FILE = "protocol.yaml"
METRICS_FILE = "metrics.json"
LOG_FILE = "train.log"
DEFAULT_OUT_ROOT = Path("benchmarks") / "results"


class ProtocolMismatch(RuntimeError):
    """The output folder already holds the results of another protocol."""


DONE_STATUSES = ("finished", "gated")
"""Run statuses the harness does not run again: ``finished``, and ``gated`` (stopped by the BAN gate after stage 1,
on purpose; running that run's command by hand goes on past the gate)."""


def run_status(run_dir: str | os.PathLike) -> str | None:
    """The ``status`` in ``<run_dir>/metrics.json`` (``finished``), or None without a readable one."""
    try:
        return json.loads((Path(run_dir) / METRICS_FILE).read_text()).get("status")
    except (OSError, ValueError, AttributeError):
        return None


def check_out_dir(protocol: Protocol, out_dir: str | os.PathLike) -> None:
    """Refuse an output folder whose ``protocol.yaml`` is another protocol (the error names the fields)."""
    path = Path(out_dir) / PROTOCOL_FILE
    if not path.is_file():
        return
    try:
        saved = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ProtocolMismatch(f"{path} is not valid yaml ({err}); use another --out folder.") from err
    saved = saved if isinstance(saved, dict) else {}
    current = protocol.to_dict()
    differing = [k for k in FIELDS if saved.get(k) != current.get(k)]
    differing += [k for k in saved if k not in FIELDS]
    if differing:
        lines = "\n".join(f"  {k}: there {saved.get(k)!r}, now {current.get(k)!r}" for k in differing)
        raise ProtocolMismatch(
            f"{out_dir} holds runs of another protocol ({path}); these fields differ:\n{lines}\n"
            "Use another --out folder for this protocol, or run the protocol saved there."
        )


def _has_key(overrides: Sequence[str], key: str) -> bool:
    return any(override_key(o) == key for o in overrides)


def train_command(spec: RunSpec, threads: int, launcher: Sequence[str] = DEFAULT_LAUNCHER) -> list[str]:
    """``<launcher> train <overrides> threads=<t>`` (``reference`` for a reference run), plus
    ``logger.progress=false`` unless the overrides set it (both may change on resume)."""
    extra = [f"threads={threads}"]
    if not _has_key(spec.overrides, "logger.progress"):
        extra.append("logger.progress=false")
    return [*launcher, spec.command, *spec.overrides, *extra]


def dataset_command(spec: DatasetSpec, launcher: Sequence[str] = DEFAULT_LAUNCHER) -> list[str]:
    """``<launcher> collect|make-source <overrides>``, plus ``progress=false`` unless the overrides set it."""
    extra = [] if _has_key(spec.overrides, "progress") else ["progress=false"]
    return [*launcher, spec.command, *spec.overrides, *extra]


def _default_threads(workers: int) -> int:
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, cpus // workers)


def _record(spec: RunSpec, status: str, **extra: Any) -> dict[str, Any]:
    return {
        "algorithm": spec.algorithm,
        "task": spec.task,
        "seed": spec.seed,
        "run_dir": str(spec.run_dir),
        "log": str(spec.run_dir / LOG_FILE),
        "status": status,
        "skipped": False,
        "returncode": None,
        "wall_s": None,
        "reason": None,
        **extra,
    }


def _summary(protocol: Protocol, records: list[dict[str, Any]]) -> str:
    statuses = ("finished", "gated", "stopped", "failed", "planned", "skipped")
    count = {s: sum(r["status"] == s for r in records) for s in statuses}
    skipped = sum(r["skipped"] and r["status"] != "skipped" for r in records)
    text = (
        f"benchmark {protocol.name}: {len(records)} runs: {count['finished']} finished, {count['gated']} stopped "
        f"at the BAN gate ({skipped} of them skipped: done before), {count['stopped']} stopped, "
        f"{count['failed']} failed"
    )
    if count["skipped"]:
        text += f", {count['skipped']} not run (their pretraining run did not finish)"
    if count["planned"]:
        text += f", {count['planned']} to run"
    lines = [text + "."]
    lines += [f"  {r['status']}: {r['algorithm']}/{r['task']}/seed{r['seed']}: {r['reason']}" for r in records
              if r["status"] in ("failed", "skipped")]  # fmt: skip
    if count["stopped"] or count["failed"] or count["skipped"]:
        lines.append("Run the same command again to resume (finished runs are kept).")
    return "\n".join(lines)


def check_configs(builds: Sequence[DatasetSpec], specs: Sequence[RunSpec]) -> None:
    """Compose and validate the config of every dataset build and run (nothing is built or trained): a bad
    override of the protocol is a :class:`ProtocolError` naming the run and the key, before any long work."""
    from veorl_torchrl.cli import _compose, describe_error
    from veorl_torchrl.collection.collect import CollectConfig
    from veorl_torchrl.config import config_dir, register_configs, to_train_config

    register_configs()
    directory, checked = config_dir(), set()
    for build in builds:
        name = {"collect": "collect", "make-source": "make_source"}[build.command]
        try:
            cfg = _compose(directory, name, list(build.overrides))
            if name == "collect":
                options = OmegaConf.to_container(cfg, resolve=True)
                options.pop("progress", None)
                CollectConfig(**options).validate()
        except Exception as err:
            raise ProtocolError(f"the {build.command} of {build.out_dir} (tasks {', '.join(build.tasks)}): "
                                f"{describe_error(err)}") from err  # fmt: skip
    for spec in specs:
        if spec.command != "train":
            continue
        key = tuple(o for o in spec.overrides if not o.startswith(("seed=", "run_dir=", "threads=")))
        if key in checked:  # the seeds of a task and algorithm share everything else
            continue
        checked.add(key)
        try:
            to_train_config(_compose(directory, "train", list(spec.overrides)))
        except Exception as err:
            raise ProtocolError(
                f"run {spec.algorithm}/{spec.task}/seed{spec.seed}: {describe_error(err)} (fix the protocol's "
                "algorithms / tasks / common overrides)"
            ) from err


def run_protocol(
    protocol: Protocol,
    out_dir: str | os.PathLike,
    *,
    workers: int = 1,
    threads_per_run: int | None = None,
    dry_run: bool = False,
    progress: bool = True,
    launcher: Sequence[str] = DEFAULT_LAUNCHER,
    runner: str = "local",
    runner_options: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Build the protocol's datasets, then run every run of :func:`expand`, at most ``workers`` at a time.

    Args:
        threads_per_run: the ``threads=`` of each run (default ``max(1, cpus // workers)``).
        dry_run: print the commands (and which runs are already finished) and change nothing.
        progress: a progress bar over the runs.
        launcher: the argv prefix of the commands (default: ``python -m veorl_torchrl``); tests put a fake here.
        runner, runner_options: where the commands run (:mod:`~veorl_torchrl.benchmarking.launchers`: ``local``
            processes, or ``submitit-slurm`` / ``submitit-local`` jobs with ``executor.update_parameters`` options).

    Returns one record per run, in :func:`expand` order: ``algorithm``, ``task``, ``seed``, ``run_dir``, ``log``,
    ``status`` (``finished``; ``gated``: stopped by the BAN gate after stage 1; ``stopped``: ended without
    finishing, e.g. ``stop_after``; ``failed``: nonzero exit or a missing dataset; ``planned``: dry run;
    ``skipped``: not run, because its pretraining run (``init.from_run``) did not finish), ``skipped`` (not
    launched by this call: finished or gated before it, or status ``skipped``), ``returncode``, ``wall_s``,
    ``reason``. A failed run does not stop the others (but skips the runs pretrained on it). A run on a
    ``pretrained_on`` task starts only after its pretraining run finished.

    Raises:
        ProtocolMismatch: ``out_dir`` holds another protocol's runs.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers={workers!r}; expected an integer >= 1.")
    threads = _default_threads(workers) if threads_per_run is None else threads_per_run
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads_per_run={threads_per_run!r}; expected an integer >= 1 or None.")
    out_dir = Path(out_dir)
    check_out_dir(protocol, out_dir)
    builds, specs = datasets(protocol, out_dir), expand(protocol, out_dir)
    check_configs(builds, specs)  # a bad override fails now, not after the datasets are built
    before = {spec: run_status(spec.run_dir) for spec in specs}  # read once: finished / gated runs are skipped
    done = {spec: before[spec] in DONE_STATUSES for spec in specs}
    by_dir = {spec.run_dir: spec for spec in specs}
    pretraining = {spec: by_dir[spec.pretrained_run] for spec in specs if spec.pretrained_run in by_dir}

    if dry_run:
        print(f"# benchmark {protocol.name} into {out_dir} ({len(specs)} runs, {threads} threads each)")
        for build in builds:
            print(shlex.join(dataset_command(build, launcher)))
        records = []
        for spec in specs:
            if done[spec]:
                print(f"# {before[spec]}, skipped: {spec.run_dir}")
                records.append(_record(spec, before[spec], skipped=True))
            else:
                first = pretraining.get(spec)
                if first is not None and not done[first]:
                    print(f"# after {first.run_dir} has finished (init.from_run):")
                print(shlex.join(train_command(spec, threads, launcher)))
                records.append(_record(spec, "planned"))
        print(_summary(protocol, records))
        return records

    processes = make_runner(runner, threads=threads, out_dir=out_dir, options=runner_options)  # bad options: now
    out_dir.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out_dir / PROTOCOL_FILE, protocol.to_yaml())
    records_by_spec: dict[RunSpec, dict[str, Any]] = {}
    pending = [spec for spec in specs if not done[spec]]
    for spec in specs:
        if done[spec]:
            records_by_spec[spec] = _record(spec, before[spec], skipped=True)

    broken: dict[str, tuple[str, Path]] = {}  # task -> why its data is missing, the build's log
    needed = {spec.task for spec in pending if spec.command == "train"}  # reference runs read no dataset
    for build in builds:
        if not needed.intersection(build.tasks):
            continue
        log = out_dir / "logs" / f"{build.command}-{build.out_dir.name}.log"
        print(f"[benchmark] {build.command} {build.out_dir} (tasks {', '.join(build.tasks)}; log {log})", flush=True)
        code = processes.run(dataset_command(build, launcher), log)
        if code != 0:
            print(f"[benchmark] {build.command} failed (exit code {code}); see {log}", file=sys.stderr, flush=True)
            for task in build.tasks:
                broken.setdefault(task, (f"{build.command} of its dataset failed (exit code {code}); see {log}", log))

    runnable = []
    for spec in pending:
        if spec.task in broken and spec.command == "train":
            reason, log = broken[spec.task]
            records_by_spec[spec] = _record(spec, "failed", reason=reason, log=str(log))
        else:
            runnable.append(spec)

    def launch(spec: RunSpec) -> dict[str, Any]:
        started = time.perf_counter()
        code = processes.run(train_command(spec, threads, launcher), spec.run_dir / LOG_FILE)
        wall = time.perf_counter() - started
        if code != 0:
            reason = f"exit code {code}; see {spec.run_dir / LOG_FILE}"
            return _record(spec, "failed", returncode=code, wall_s=wall, reason=reason)
        status = run_status(spec.run_dir)
        if status in DONE_STATUSES:
            return _record(spec, status, returncode=code, wall_s=wall)
        return _record(spec, "stopped", returncode=code, wall_s=wall, reason="ended without a finished metrics.json")

    bar = tqdm(total=len(specs), initial=len(specs) - len(pending), desc=f"benchmark {protocol.name}", unit="run",
               disable=not progress, dynamic_ncols=True)  # fmt: skip
    failed = len(pending) - len(runnable)
    bar.update(failed)

    def startable(spec: RunSpec) -> bool | None:
        """True: its pretraining run (if any) finished; None: that run is still to come; False: it will not."""
        first = pretraining.get(spec)
        if first is None:
            return True
        record = records_by_spec.get(first)
        return None if record is None else record["status"] == "finished"

    def skip(spec: RunSpec) -> None:
        first = pretraining[spec]
        status, reason = records_by_spec[first]["status"], records_by_spec[first]["reason"]
        why = {"gated": "was stopped at the BAN gate", "stopped": "ended without finishing", "skipped": "was not run"}
        why = why.get(status, status)
        records_by_spec[spec] = _record(
            spec, "skipped", skipped=True,
            reason=f"not run: its pretraining run {first.run_dir} {why}" + (f" ({reason})" if reason else ""),
        )  # fmt: skip
        bar.update(1)

    waiting = list(runnable)  # in expand order: a free slot takes the first whose pretraining run is done
    running: dict[Future, RunSpec] = {}
    try:
        with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="veorl-run") as pool:
            try:
                while waiting or running:
                    left = []
                    for spec in waiting:  # pretraining runs come first in expand order: one pass settles chains
                        ready = startable(spec)
                        if ready is False:
                            skip(spec)
                        elif ready and len(running) < workers:
                            running[pool.submit(launch, spec)] = spec
                        else:
                            left.append(spec)
                    waiting = left
                    if not running:  # nothing to wait for: what is left can never start
                        for spec in waiting:
                            reason = "not run: its pretraining run was not run"
                            records_by_spec[spec] = _record(spec, "skipped", skipped=True, reason=reason)
                            bar.update(1)
                        break
                    finished, _ = wait(running, return_when=FIRST_COMPLETED)
                    for future in finished:
                        record = future.result()
                        records_by_spec[running.pop(future)] = record
                        failed += record["status"] == "failed"
                        bar.set_postfix(failed=failed, refresh=False)
                        bar.update(1)
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                processes.stop_all()
                raise
    finally:
        bar.close()
    records = [records_by_spec[spec] for spec in specs]
    print(_summary(protocol, records), flush=True)
    return records


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="veorl benchmark",
        description="Run every algorithm of a protocol on every task with every seed (resumable), then aggregate.",
    )
    parser.add_argument("protocol", help="a protocol name (configs/protocol/<name>.yaml) or the path of a yaml file")
    parser.add_argument("--out", default=None, help=f"output folder (default {DEFAULT_OUT_ROOT}/<protocol name>)")
    parser.add_argument("--workers", type=int, default=1, help="runs at the same time (default 1)")
    parser.add_argument("--threads", type=int, default=None, help="threads per run (default cpus // workers)")
    parser.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    parser.add_argument("--aggregate-only", action="store_true", help="only aggregate the finished runs")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--launcher",
        default="local",
        choices=LAUNCHERS,
        help="where the runs go: local processes (default) or submitit jobs (SLURM, or local)",
    )
    parser.add_argument(
        "--launcher-opt",
        action="append",
        default=None,
        metavar="KEY=VALUE",
        help="a submitit executor parameter, e.g. slurm_partition=gpu, timeout_min=600 (repeat it)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``veorl benchmark``; returns the exit status (1 when a run failed or the inputs are wrong)."""
    from veorl_torchrl.benchmarking.aggregate import write_results

    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        protocol = load_protocol(args.protocol)
        out_dir = Path(args.out) if args.out else DEFAULT_OUT_ROOT / protocol.name
        if args.aggregate_only:
            check_out_dir(protocol, out_dir)
        else:
            records = run_protocol(
                protocol,
                out_dir,
                workers=args.workers,
                threads_per_run=args.threads,
                dry_run=args.dry_run,
                progress=not args.no_progress,
                runner=args.launcher,
                runner_options=parse_launcher_options(args.launcher_opt),
            )
            if args.dry_run:
                return 0
            if not any(r["status"] == "finished" for r in records):
                return 1
        paths = write_results(out_dir, out_dir)
    except KeyboardInterrupt:
        print("veorl benchmark: interrupted; run the same command again to resume.", file=sys.stderr)
        return 130
    except (ProtocolError, ProtocolMismatch, FileNotFoundError, ValueError) as err:
        print(f"veorl benchmark: {err}", file=sys.stderr)
        return 1
    print("results: " + ", ".join(str(p) for p in paths.values()))
    return 1 if not args.aggregate_only and any(r["status"] == "failed" for r in records) else 0
