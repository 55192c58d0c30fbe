"""A benchmark protocol: which algorithms, on which tasks (and their datasets), with which seeds.

A protocol is a yaml file (``configs/protocol/<name>.yaml`` in the package's config folder, or any path)::

    name: cpu_small
    algorithms:                      # name -> overrides of `veorl train` for that algorithm
      veorl: [algorithm=veorl]
    tasks:                           # name -> env option and the overrides that build its datasets
      drawer-open:
        env: metaworld_drawer_open   # an option of the train config's env group (configs/env/<env>.yaml)
        target: [env=metaworld/drawer-open, recipe=medium, episodes=100]   # `veorl collect` overrides
        source: [benchmark=metaworld, clips=300]                           # `veorl make-source` overrides
        algorithms: [veorl]          # optional: run only these algorithms on this task (default: all)
    seeds: [0, 1, 2]
    common: [preset=cpu_small]       # overrides of every train run
    data_root: data/protocol/cpu_small   # optional; default <out_dir>/data
    eval_seeds_note: free text on how evaluation episodes are seeded
    references: [zero, random]       # optional: scripted reference policies (`veorl reference`) on every task x seed

:func:`expand` turns a protocol into one :class:`RunSpec` per (seed, task, algorithm) and :func:`datasets` into
the dataset builds the runs read; each reference becomes one more run per (seed, task) under the pseudo-algorithm
name of :data:`REFERENCES` (``zero_action``, ``random_action``): ``veorl reference policy=<name>`` with the
protocol's ``common`` overrides (the same config as the train runs, so the same evaluation episodes).
Paths are relative to the working directory, as everywhere in ``veorl``.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from veorl_torchrl.config import config_dir

__all__ = [
    "REFERENCES",
    "DatasetSpec",
    "Protocol",
    "ProtocolError",
    "RunSpec",
    "Task",
    "available_protocols",
    "config_dir",
    "data_root",
    "datasets",
    "expand",
    "load_protocol",
    "override_key",
    "protocol_dir",
    "quote",
    "reference_runs",
    "source_dir",
    "target_dir",
]

FIELDS = ("name", "algorithms", "tasks", "seeds", "common", "data_root", "eval_seeds_note", "references")
REQUIRED = ("name", "algorithms", "tasks", "seeds")
TASK_FIELDS = ("env", "target", "source", "algorithms")
# Set by the harness for each train run / dataset build; a protocol must not set them itself.
TRAIN_KEYS = ("seed", "run_dir", "env", "data.target_dir", "data.source_dir", "threads")
DATA_KEYS = ("out_dir",)
REFERENCES = {"zero": "zero_action", "random": "random_action"}
"""The reference policies a protocol may list (``veorl reference policy=<key>``) -> their pseudo-algorithm name."""
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_PLAIN_VALUE = re.compile(r"^[A-Za-z0-9_./@+-]+$")
_LITERAL = re.compile(r"^([-+]?[0-9._]+([eE][-+]?[0-9]+)?|true|false|null|[-+]?inf|nan)$", re.IGNORECASE)


class ProtocolError(ValueError):
    """A protocol file that is missing, malformed or invalid (the message names the field)."""


@dataclass
class Task:
    """One task of a protocol: the train config's env option and the overrides that build its datasets."""

    env: str
    target: list[str] = field(default_factory=list)
    source: list[str] = field(default_factory=list)
    algorithms: list[str] | None = None  # the algorithms run on this task; None: all of the protocol's


@dataclass
class Protocol:
    """A multi-seed benchmark: every algorithm on every task with every seed (see the module docstring)."""

    name: str
    algorithms: dict[str, list[str]]
    tasks: dict[str, Task]
    seeds: list[int]
    common: list[str] = field(default_factory=list)
    data_root: str | None = None
    eval_seeds_note: str = ""
    references: list[str] = field(default_factory=list)

    @classmethod
    def from_dict(cls, data: Any, *, where: str = "protocol") -> Protocol:
        """Validate a mapping (e.g. a parsed yaml file); ``where`` names it in error messages."""
        if not isinstance(data, dict):
            raise ProtocolError(f"{where}: expected a mapping with the fields {', '.join(FIELDS)}; got "
                                f"{type(data).__name__}.")  # fmt: skip
        unknown = [k for k in data if k not in FIELDS]
        if unknown:
            raise ProtocolError(f"{where}: unknown field(s) {', '.join(map(str, unknown))}; the fields are "
                                f"{', '.join(FIELDS)}.")  # fmt: skip
        missing = [k for k in REQUIRED if data.get(k) is None]
        if missing:
            raise ProtocolError(f"{where}: missing field(s) {', '.join(missing)}.")
        name = data["name"]
        if not isinstance(name, str) or not _NAME.match(name):
            raise ProtocolError(f"{where}: field 'name' must be a name of letters, digits, '_', '.', '-'; "
                                f"got {name!r}.")  # fmt: skip
        algorithms = _mapping(data["algorithms"], "algorithms", where)
        algorithms = {
            k: _overrides(v, f"algorithms.{k}", where, reserved=TRAIN_KEYS, owner="the harness")
            for k, v in algorithms.items()
        }
        tasks = {k: _task(v, f"tasks.{k}", where) for k, v in _mapping(data["tasks"], "tasks", where).items()}
        for task_name, task in tasks.items():
            unknown = [a for a in task.algorithms or () if a not in algorithms]
            if unknown:
                raise ProtocolError(
                    f"{where}: field 'tasks.{task_name}.algorithms' names {unknown}, which are not among the "
                    f"protocol's algorithms ({', '.join(algorithms)})."
                )
        seeds = data["seeds"]
        if (
            not isinstance(seeds, list)
            or not seeds
            or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds)
        ):
            raise ProtocolError(f"{where}: field 'seeds' must be a non-empty list of integers >= 0; got {seeds!r}.")
        if len(set(seeds)) != len(seeds):
            raise ProtocolError(f"{where}: field 'seeds' lists a seed twice: {seeds!r}.")
        common = _overrides(data.get("common") or [], "common", where, reserved=TRAIN_KEYS, owner="the harness")
        data_root = data.get("data_root")
        if data_root is not None and (not isinstance(data_root, str) or not data_root):
            raise ProtocolError(f"{where}: field 'data_root' must be a path (a string) or null; got {data_root!r}.")
        note = data.get("eval_seeds_note") or ""
        if not isinstance(note, str):
            raise ProtocolError(f"{where}: field 'eval_seeds_note' must be text; got {type(note).__name__}.")
        references = _references(data.get("references"), algorithms, where)
        return cls(name, algorithms, tasks, list(seeds), common, data_root, note, references)

    def to_dict(self) -> dict[str, Any]:
        """Plain data (what :meth:`from_dict` reads back), in field order; ``references`` only when there are."""
        out = {
            "name": self.name,
            "algorithms": {k: list(v) for k, v in self.algorithms.items()},
            "tasks": {k: _task_dict(t) for k, t in self.tasks.items()},
            "seeds": list(self.seeds),
            "common": list(self.common),
            "data_root": self.data_root,
            "eval_seeds_note": self.eval_seeds_note,
        }
        if self.references:  # absent otherwise, as in the protocol files saved before references existed
            out["references"] = list(self.references)
        return out

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False, width=1000)


@dataclass(frozen=True)
class RunSpec:
    """One run of a protocol: ``veorl <command> <overrides>``, ``command`` ``train`` or, for a reference policy,
    ``reference``."""

    algorithm: str
    task: str
    seed: int
    run_dir: Path
    overrides: tuple[str, ...]
    command: str = "train"


@dataclass(frozen=True)
class DatasetSpec:
    """One dataset build: ``command`` (``collect`` or ``make-source``) with ``overrides`` (``out_dir`` included),
    needed by the ``tasks`` listed."""

    command: str
    out_dir: Path
    overrides: tuple[str, ...]
    tasks: tuple[str, ...]


def _mapping(value: Any, name: str, where: str) -> dict:
    if not isinstance(value, dict) or not value:
        raise ProtocolError(f"{where}: field '{name}' must be a non-empty mapping of names; got {value!r}.")
    for key in value:
        if not isinstance(key, str) or not _NAME.match(key):
            raise ProtocolError(
                f"{where}: field '{name}' has the key {key!r}; names are letters, digits, '_', '.', '-' (they "
                "become folder names)."
            )
    return value


def override_key(override: str) -> str:
    """The config key an override sets: ``+a.b=1`` -> ``a.b``, ``~a`` -> ``a``."""
    return override.split("=", 1)[0].lstrip("+~")


def _overrides(value: Any, name: str, where: str, *, reserved: tuple[str, ...], owner: str) -> list[str]:
    if value is None:
        return []
    if not isinstance(value, list) or any(not isinstance(v, str) for v in value):
        raise ProtocolError(f"{where}: field '{name}' must be a list of override strings (key=value); got {value!r}.")
    for item in value:
        if "=" not in item and not item.startswith("~"):
            raise ProtocolError(f"{where}: field '{name}': {item!r} is not an override (key=value).")
        if override_key(item) in reserved:
            raise ProtocolError(
                f"{where}: field '{name}' sets {override_key(item)!r}, which {owner} sets for each run "
                f"(reserved: {', '.join(reserved)})."
            )
    return list(value)


def _references(value: Any, algorithms: dict[str, list[str]], where: str) -> list[str]:
    if value is None:
        return []
    if not isinstance(value, list) or any(not isinstance(v, str) for v in value):
        raise ProtocolError(f"{where}: field 'references' must be a list of reference policies "
                            f"({', '.join(REFERENCES)}); got {value!r}.")  # fmt: skip
    unknown = [v for v in value if v not in REFERENCES]
    if unknown:
        raise ProtocolError(f"{where}: field 'references' names unknown reference policies {unknown}; known: "
                            f"{', '.join(REFERENCES)} (the zero action, uniform random actions).")  # fmt: skip
    if len(set(value)) != len(value):
        raise ProtocolError(f"{where}: field 'references' lists a policy twice: {value!r}.")
    taken = [REFERENCES[v] for v in value if REFERENCES[v] in algorithms]
    if taken:
        raise ProtocolError(f"{where}: field 'references': the algorithm name(s) {taken} are the names of the "
                            "reference runs; rename those algorithms.")  # fmt: skip
    return list(value)


def _task(value: Any, name: str, where: str) -> Task:
    if not isinstance(value, dict):
        raise ProtocolError(f"{where}: field '{name}' must be a mapping with env, target, source; got {value!r}.")
    unknown = [k for k in value if k not in TASK_FIELDS]
    if unknown:
        raise ProtocolError(f"{where}: field '{name}' has unknown key(s) {', '.join(map(str, unknown))}; "
                            f"expected {', '.join(TASK_FIELDS)}.")  # fmt: skip
    env = value.get("env")
    if not isinstance(env, str) or not env:
        raise ProtocolError(f"{where}: field '{name}.env' must name an env option (configs/env/<env>.yaml); "
                            f"got {env!r}.")  # fmt: skip
    options = config_dir() / "env"
    if options.is_dir() and not (options / f"{env}.yaml").is_file():
        known = ", ".join(sorted(p.stem for p in options.glob("*.yaml")))
        raise ProtocolError(f"{where}: field '{name}.env': no env option {env!r} (known: {known}).")
    target = _overrides(value.get("target"), f"{name}.target", where, reserved=DATA_KEYS, owner="the harness")
    source = _overrides(value.get("source"), f"{name}.source", where, reserved=DATA_KEYS, owner="the harness")
    chosen = value.get("algorithms")
    if chosen is not None and (
        not isinstance(chosen, list) or not chosen or any(not isinstance(a, str) for a in chosen)
    ):
        raise ProtocolError(
            f"{where}: field '{name}.algorithms' must be a non-empty list of algorithm names (or absent: all); "
            f"got {chosen!r}."
        )
    return Task(env, target, source, None if chosen is None else list(chosen))


def _task_dict(task: Task) -> dict[str, Any]:
    out: dict[str, Any] = {"env": task.env, "target": list(task.target), "source": list(task.source)}
    if task.algorithms is not None:
        out["algorithms"] = list(task.algorithms)
    return out


def protocol_dir() -> Path:
    """Where named protocols live: ``configs/protocol/``."""
    return config_dir() / "protocol"


def available_protocols() -> list[str]:
    return sorted(p.stem for p in protocol_dir().glob("*.yaml"))


def load_protocol(path_or_name: str | os.PathLike) -> Protocol:
    """Read and validate a protocol: a path to a yaml file, or a name in ``configs/protocol/``.

    Raises:
        FileNotFoundError: no such file or protocol name.
        ProtocolError: the file does not parse or a field is invalid (the message names it).
    """
    text = str(path_or_name)
    path = Path(text)
    as_path = path.suffix in (".yaml", ".yml") or os.sep in text or "/" in text or path.is_file()
    if not as_path:
        path = protocol_dir() / f"{text}.yaml"
        if not path.is_file():
            raise FileNotFoundError(
                f"no protocol named {text!r} ({path} does not exist); known: {', '.join(available_protocols())}, "
                "or give the path of a yaml file."
            )
    elif not path.is_file():
        raise FileNotFoundError(f"protocol file {path} does not exist.")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ProtocolError(f"protocol {path}: not valid yaml ({err}).") from err
    return Protocol.from_dict(data, where=f"protocol {path}")


def data_root(protocol: Protocol, out_dir: str | os.PathLike) -> Path:
    """The protocol's ``data_root``, or ``<out_dir>/data`` when it has none."""
    return Path(protocol.data_root) if protocol.data_root else Path(out_dir) / "data"


def _source_key(overrides: list[str]) -> str:
    benchmark = next((o.split("=", 1)[1] for o in overrides if override_key(o) == "benchmark"), "source")
    digest = hashlib.sha1(json.dumps(list(overrides)).encode()).hexdigest()[:8]
    return f"{re.sub(r'[^A-Za-z0-9_.-]', '_', benchmark)}-{digest}"


def target_dir(protocol: Protocol, task: str, out_dir: str | os.PathLike) -> Path:
    """The target dataset of ``task``: ``<data_root>/target/<task>``."""
    return data_root(protocol, out_dir) / "target" / task


def source_dir(protocol: Protocol, task: str, out_dir: str | os.PathLike) -> Path:
    """The source clip set of ``task``: ``<data_root>/source/<benchmark>-<hash of its overrides>`` (tasks with
    the same source overrides share one set)."""
    return data_root(protocol, out_dir) / "source" / _source_key(protocol.tasks[task].source)


def quote(value: str) -> str:
    """A value as hydra's override grammar reads it back unchanged (quoted unless plainly safe)."""
    if _PLAIN_VALUE.match(value) and not _LITERAL.match(value):
        return value
    return "'" + value.replace("\\", "\\\\").replace("'", "\\'") + "'"


def datasets(protocol: Protocol, out_dir: str | os.PathLike) -> list[DatasetSpec]:
    """The dataset builds of a protocol, in task order: each task's target set, then each distinct source set."""
    targets, sources = [], {}
    for name, task in protocol.tasks.items():
        folder = target_dir(protocol, name, out_dir)
        targets.append(DatasetSpec("collect", folder, (*task.target, f"out_dir={quote(str(folder))}"), (name,)))
        folder = source_dir(protocol, name, out_dir)
        if folder in sources:
            spec = sources[folder]
            sources[folder] = DatasetSpec(spec.command, folder, spec.overrides, (*spec.tasks, name))
        else:
            overrides = (*task.source, f"out_dir={quote(str(folder))}")
            sources[folder] = DatasetSpec("make-source", folder, overrides, (name,))
    return [*targets, *sources.values()]


def _run_dir(out_dir: str | os.PathLike, algorithm: str, task: str, seed: int) -> Path:
    return Path(out_dir) / "runs" / algorithm / task / f"seed{seed}"


def _reference_spec(protocol: Protocol, out_dir: str | os.PathLike, task: str, seed: int, policy: str) -> RunSpec:
    run_dir = _run_dir(out_dir, REFERENCES[policy], task, seed)
    overrides = (*protocol.common, f"env={protocol.tasks[task].env}", f"seed={seed}",
                 f"run_dir={quote(str(run_dir))}", f"policy={policy}")  # fmt: skip
    return RunSpec(REFERENCES[policy], task, seed, run_dir, overrides, command="reference")


def reference_runs(protocol: Protocol, out_dir: str | os.PathLike, policies: list[str] | None = None) -> list[RunSpec]:
    """The reference runs of ``policies`` (default the protocol's ``references``) for every seed and task, in
    :func:`expand` order: ``veorl reference`` with ``common``, ``env``, ``seed``, ``run_dir`` and ``policy``."""
    policies = protocol.references if policies is None else policies
    unknown = [p for p in policies if p not in REFERENCES]
    if unknown:
        raise ProtocolError(f"unknown reference policies {unknown}; known: {', '.join(REFERENCES)}.")
    return [_reference_spec(protocol, out_dir, task, seed, policy) for seed in protocol.seeds
            for task in protocol.tasks for policy in policies]  # fmt: skip


def expand(protocol: Protocol, out_dir: str | os.PathLike) -> list[RunSpec]:
    """Every run of the protocol, seed by seed (then task, then algorithm, then reference policy), so that an
    interrupted benchmark has comparable results early. ``run_dir`` is ``<out_dir>/runs/<algorithm>/<task>/seed<k>``;
    the overrides are ``common``, the algorithm's, then ``env``, ``seed``, ``data.target_dir``, ``data.source_dir``
    and ``run_dir`` (for a reference run see :func:`reference_runs`).
    """
    runs = []
    for seed in protocol.seeds:
        for task_name, task in protocol.tasks.items():
            target = quote(str(target_dir(protocol, task_name, out_dir)))
            source = quote(str(source_dir(protocol, task_name, out_dir)))
            for algorithm, algorithm_overrides in protocol.algorithms.items():
                if task.algorithms is not None and algorithm not in task.algorithms:
                    continue
                run_dir = _run_dir(out_dir, algorithm, task_name, seed)
                overrides = (
                    *protocol.common,
                    *algorithm_overrides,
                    f"env={task.env}",
                    f"seed={seed}",
                    f"data.target_dir={target}",
                    f"data.source_dir={source}",
                    f"run_dir={quote(str(run_dir))}",
                )
                runs.append(RunSpec(algorithm, task_name, seed, run_dir, overrides))
            runs += [_reference_spec(protocol, out_dir, task_name, seed, policy) for policy in protocol.references]
    return runs
