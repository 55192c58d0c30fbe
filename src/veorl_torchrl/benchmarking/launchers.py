"""Where ``veorl benchmark`` runs its commands: local processes (the default), or jobs of a cluster scheduler.

A runner has two methods: ``run(command, log) -> exit code`` (blocking; the harness calls it from one thread per
run slot, ``--workers`` of them) and ``stop_all()`` (Ctrl-C: stop what is running; a train run writes a checkpoint
and stops on SIGTERM, and the same command again resumes it).

* :class:`LocalProcesses` (``--launcher local``): ``subprocess.Popen`` on this machine.
* :class:`SubmititJobs` (``--launcher submitit-slurm``, ``submitit-local``): each command is a job of
  `submitit <https://github.com/facebookincubator/submitit>`_ (SLURM, or local processes for a test), with
  ``--launcher-opt key=value`` passed to ``executor.update_parameters`` (``slurm_partition=gpu``,
  ``timeout_min=600``, ``gpus_per_node=1``, ``cpus_per_task=8``, ``mem_gb=32``, ...). The job runs the same
  command with its output in the same log file, so the run folder and the shared filesystem are the interface:
  ``--workers`` is the number of jobs in flight. submitit is what hydra's ``hydra-submitit-launcher`` is built
  on; the harness uses it directly because its runs are commands, not hydra job functions.
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["LAUNCHERS", "LocalProcesses", "SubmititJobs", "make_runner", "parse_launcher_options"]

LAUNCHERS = ("local", "submitit-slurm", "submitit-local")


def _run_logged(command: list[str], log: Path, env: dict[str, str], running: Any = None) -> int:
    """Run ``command`` with its output appended to ``log`` (after a header line); its exit code. ``running``
    (a set and a lock) tracks the process so that it can be stopped."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as out:
        out.write(f"\n=== {time.strftime('%Y-%m-%d %H:%M:%S')} {shlex.join(command)}\n")
        out.flush()
        proc = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env)
        if running is not None:
            with running[1]:
                running[0].add(proc)
        try:
            return proc.wait()
        except BaseException:  # e.g. Ctrl-C while waiting in the main thread, or the job cancelled: stop it too
            proc.terminate()
            proc.wait()
            raise
        finally:
            if running is not None:
                with running[1]:
                    running[0].discard(proc)


def _env(threads: int) -> dict[str, str]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.setdefault("OMP_NUM_THREADS", str(threads))
    return env


class LocalProcesses:
    """Starts commands on this machine with their output in a log file, and can stop all that are running."""

    def __init__(self, threads: int):
        self._running: set[subprocess.Popen] = set()
        self._lock = threading.Lock()
        self._env = _env(threads)

    def run(self, command: list[str], log: Path) -> int:
        return _run_logged(command, log, self._env, (self._running, self._lock))

    def stop_all(self) -> None:
        """SIGTERM to every running command (a train run writes a checkpoint and stops), then wait for them."""
        with self._lock:
            running = list(self._running)
        for proc in running:
            proc.terminate()
        for proc in running:
            proc.wait()


@dataclass
class _Job:
    """What a submitit job runs: the command, logged as a local run is (picklable)."""

    command: list[str]
    log: str
    env: dict[str, str]

    def __call__(self) -> int:
        return _run_logged(self.command, Path(self.log), self.env)


class SubmititJobs:
    """Runs each command as a submitit job (``cluster``: ``slurm`` or ``local``) and waits for its exit code.

    Args:
        folder: submitit's own folder (job scripts, its stdout/stderr, pickles), e.g. ``<out>/submitit``.
        cluster: ``slurm`` or ``local``.
        options: ``executor.update_parameters`` keyword arguments.
        threads: ``OMP_NUM_THREADS`` of the commands (unless set in the environment).
    """

    def __init__(self, folder: str | os.PathLike, cluster: str, options: dict[str, Any], threads: int):
        try:
            import submitit
        except ImportError as err:  # an optional dependency
            raise ValueError(
                f"--launcher submitit-{cluster} needs the submitit package: pip install 'veorl-torchrl[cluster]' "
                "(or pip install submitit)."
            ) from err
        self._executor = submitit.AutoExecutor(folder=str(folder), cluster=cluster)
        try:
            self._executor.update_parameters(**options)
        except (NameError, TypeError, ValueError) as err:  # submitit: NameError for an unknown parameter
            raise ValueError(f"--launcher-opt {options}: {err}") from err
        self._env = _env(threads)
        self._jobs: set[Any] = set()
        self._lock = threading.Lock()

    def run(self, command: list[str], log: Path) -> int:
        job = self._executor.submit(_Job(list(command), str(log), self._env))
        with self._lock:
            self._jobs.add(job)
        try:
            return int(job.result())
        except Exception as err:  # noqa: BLE001 - a job that failed or was cancelled counts as a failed run
            with open(log, "a") as out:
                out.write(f"\n=== submitit job {job.job_id} failed: {str(err).splitlines()[0] if str(err) else err}\n")
            return 1
        finally:
            with self._lock:
                self._jobs.discard(job)

    def stop_all(self) -> None:
        """Cancel every job in flight (SLURM sends SIGTERM first: a train run writes a checkpoint)."""
        with self._lock:
            jobs = list(self._jobs)
        for job in jobs:
            job.cancel(check=False)


def parse_launcher_options(items: list[str] | None) -> dict[str, Any]:
    """``["slurm_partition=gpu", "timeout_min=600"]`` -> ``{"slurm_partition": "gpu", "timeout_min": 600}`` (ints
    and floats converted, ``true``/``false`` as booleans); a malformed item raises ``ValueError`` naming it."""
    options: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--launcher-opt {item!r}: expected key=value, e.g. --launcher-opt slurm_partition=gpu.")
        options[key.strip()] = _value(value.strip())
    return options


def _value(text: str) -> Any:
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def make_runner(launcher: str, *, threads: int, out_dir: Path, options: dict[str, Any] | None = None):
    """The runner of ``--launcher``: :class:`LocalProcesses` or :class:`SubmititJobs` (its folder
    ``<out_dir>/submitit``)."""
    if launcher not in LAUNCHERS:
        raise ValueError(f"--launcher {launcher!r}; choose one of {', '.join(LAUNCHERS)}.")
    if launcher == "local":
        if options:
            raise ValueError(f"--launcher-opt {options} is for a submitit launcher; --launcher local takes none.")
        return LocalProcesses(threads)
    existed = out_dir.exists()
    try:
        return SubmititJobs(out_dir / "submitit", launcher.removeprefix("submitit-"), options or {}, threads)
    except ValueError:
        if not existed:  # the executor made its folder before it read the options: a refusal leaves nothing
            shutil.rmtree(out_dir, ignore_errors=True)
        raise
