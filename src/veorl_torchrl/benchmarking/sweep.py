"""``veorl train -m``: a sweep over hydra override values (``seed=0,1,2 optim.model_lr=1e-4,3e-4``), every
combination a ``veorl train`` run of its own, through the benchmark harness's runners (local processes, or
submitit jobs: :mod:`~veorl_torchrl.benchmarking.launchers`).

    veorl train -m preset=cpu_small seed=0,1,2 optim.model_lr=1e-4,3e-4 run_dir=runs/lr_sweep --workers 2
    veorl train -m ... --launcher submitit-slurm --launcher-opt slurm_partition=gpu --launcher-opt timeout_min=600

Hydra's sweep syntax is read by hydra's own override parser (``a,b``, ``range(1,4)``, ``choice(...)``, ``+key=...``);
the runs are the cartesian product in the order the keys are given. Run ``k`` goes to ``<run_dir>/<k>/`` (its
output in ``train.log``), and ``<run_dir>/sweep.json`` lists each run's overrides and status. Every run's config is
composed and validated before the first one starts. The same command again skips the finished runs and resumes the
others from their checkpoints; another sweep in the same ``run_dir`` is refused.
"""

from __future__ import annotations

import itertools
import json
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, NamedTuple

from veorl_torchrl.atomic_files import write_text_atomic
from veorl_torchrl.benchmarking.harness import DONE_STATUSES, LOG_FILE, run_status
from veorl_torchrl.benchmarking.launchers import LAUNCHERS, make_runner

__all__ = ["SWEEP_FILE", "SweepOptions", "expand_sweep", "run_sweep", "split_sweep_options"]

SWEEP_FILE = "sweep.json"


class SweepOptions(NamedTuple):
    workers: int = 1
    launcher: str = "local"
    launcher_options: tuple[str, ...] = ()


def split_sweep_options(args: list[str]) -> tuple[SweepOptions, list[str]]:
    """Take ``--workers N``, ``--launcher L`` and ``--launcher-opt K=V`` (repeatable; each also as
    ``--name=value``) out of a ``veorl train -m`` command line: ``(options, the other arguments)``. A missing or bad
    value raises :class:`~veorl_torchrl.config.ConfigError` naming the option."""
    from veorl_torchrl.config import ConfigError

    values = {"--workers": "1", "--launcher": "local"}
    launcher_options: list[str] = []
    kept: list[str] = []
    i = 0
    while i < len(args):
        arg, name = args[i], args[i].split("=", 1)[0]
        if name not in (*values, "--launcher-opt"):
            kept.append(arg)
            i += 1
            continue
        if "=" in arg:
            value, i = arg.split("=", 1)[1], i + 1
        elif i + 1 < len(args):
            value, i = args[i + 1], i + 2
        else:
            raise ConfigError(f"{arg} needs a value")
        if name == "--launcher-opt":
            launcher_options.append(value)
        else:
            values[name] = value
    if not values["--workers"].isdigit() or int(values["--workers"]) < 1:
        raise ConfigError(f"--workers {values['--workers']!r}: expected an integer >= 1.")
    if values["--launcher"] not in LAUNCHERS:
        raise ConfigError(f"--launcher {values['--launcher']!r}: choose one of {', '.join(LAUNCHERS)}.")
    return SweepOptions(int(values["--workers"]), values["--launcher"], tuple(launcher_options)), kept


def expand_sweep(overrides: list[str]) -> list[list[str]]:
    """The override lists of a sweep: one per combination of the sweep overrides' values (cartesian product, the
    first key outermost), the other overrides in every list as given. Raises ``ValueError`` for an override hydra
    cannot parse (naming it)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    parser = OverridesParser.create()
    axes: list[list[str]] = []
    for item in overrides:
        try:
            (override,) = parser.parse_overrides([item])
        except HydraException as err:
            raise ValueError(f"{item!r}: hydra cannot parse this override ({str(err).splitlines()[0]}).") from err
        if override.is_sweep_override():
            key = override.get_key_element()
            axes.append([f"{key}={value}" for value in override.sweep_string_iterator()])
        else:
            axes.append([item])
    return [list(combination) for combination in itertools.product(*axes)]


def _run_dir(overrides: list[str]) -> tuple[str | None, list[str]]:
    """The sweep's ``run_dir=`` (None when absent) and the other overrides."""
    base = [o.split("=", 1)[1] for o in overrides if o.startswith("run_dir=")]
    return (base[-1] if base else None), [o for o in overrides if not o.startswith("run_dir=")]


def run_sweep(
    overrides: list[str],
    *,
    workers: int = 1,
    launcher: str = "local",
    launcher_options: dict[str, Any] | None = None,
    validate=None,
    command: tuple[str, ...] = (sys.executable, "-m", "veorl_torchrl"),
    extra: tuple[str, ...] = (),
) -> list[dict[str, Any]]:
    """Run every combination of the sweep ``overrides`` (:func:`expand_sweep`); returns one record per run:
    ``index``, ``run_dir``, ``overrides``, ``status`` (``finished``/``gated``, ``stopped``, ``failed``), ``skipped``
    (finished before this call), ``returncode``, ``wall_s``.

    Args:
        workers: runs at a time (jobs in flight with a submitit launcher).
        launcher, launcher_options: where the runs go (:func:`~veorl_torchrl.benchmarking.launchers.make_runner`).
        validate: ``validate(overrides)`` composes and checks one run's config (raising on a bad one); every run
            is validated before the first starts. None: no check.
        command: the argv prefix of a run (``python -m veorl_torchrl``; tests put a fake here).
        extra: arguments of every run's ``train`` command before its overrides (``--config-dir DIR``).
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"--workers {workers!r}; expected an integer >= 1.")
    base, rest = _run_dir(overrides)
    if base is None:
        raise ValueError("veorl train -m needs run_dir=<folder>: run k of the sweep goes to <folder>/<k>.")
    jobs = expand_sweep(rest)
    root = Path(base)
    listing = [{"index": k, "run_dir": str(root / str(k)), "overrides": job} for k, job in enumerate(jobs)]
    saved = root / SWEEP_FILE
    if saved.is_file():
        before = json.loads(saved.read_text())
        if [r["overrides"] for r in before.get("runs", [])] != jobs:
            raise ValueError(
                f"{root} holds another sweep ({saved}); use another run_dir, or run the sweep saved there."
            )
    for job in jobs:
        if validate is not None:
            validate([*job, f"run_dir={root / '0'}"])
    runner = make_runner(launcher, threads=1, out_dir=root, options=launcher_options)
    root.mkdir(parents=True, exist_ok=True)
    write_text_atomic(saved, json.dumps({"overrides": overrides, "runs": listing}, indent=2) + "\n")

    def launch(entry: dict[str, Any]) -> dict[str, Any]:
        run_dir = Path(entry["run_dir"])
        before = run_status(run_dir)
        if before in DONE_STATUSES:
            return {**entry, "status": before, "skipped": True, "returncode": None, "wall_s": None}
        started = time.perf_counter()
        argv = [*command, "train", *extra, *entry["overrides"], f"run_dir={run_dir}"]
        code = runner.run(argv, run_dir / LOG_FILE)
        status = run_status(run_dir)
        status = "failed" if code != 0 else status if status in DONE_STATUSES else "stopped"
        return {**entry, "status": status, "skipped": False, "returncode": code,
                "wall_s": time.perf_counter() - started}  # fmt: skip

    print(f"[sweep] {len(jobs)} runs into {root} ({workers} at a time, launcher {launcher})", flush=True)
    try:
        with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="veorl-sweep") as pool:
            records = list(pool.map(launch, listing))
    except BaseException:
        runner.stop_all()
        raise
    write_text_atomic(saved, json.dumps({"overrides": overrides, "runs": records}, indent=2) + "\n")
    for r in records:
        note = " (done before)" if r["skipped"] else ""
        print(f"[sweep] {r['index']}: {r['status']}{note}  {' '.join(r['overrides'])}", flush=True)
    return records
