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

Offline-to-online finetuning: a task may name another task of the protocol it starts from, and give overrides of
its own train runs::

    tasks:
      handle-press: {env: metaworld_handle_press, target: [...], source: [...]}
      soccer:
        env: metaworld_soccer
        pretrained_on: handle-press      # each run starts from the same algorithm and seed's run on handle-press
        train: [online.enabled=true, online.rounds=8, schedule.world_model_updates=0, schedule.policy_updates=0]
        # no target / source: the runs read handle-press's datasets (data.target_dir / data.source_dir)
    scratch: [dreamerv2_scratch]         # optional: algorithms that run on a `pretrained_on` task from scratch

A run on a ``pretrained_on`` task gets ``init.from_run=<run_dir of that algorithm and seed on the pretraining
task>`` and runs only after that run finished (the harness waits for it; a pretraining run that failed, stopped or
was gated skips its dependents), unless its algorithm is listed in ``scratch``: then it starts from scratch and
depends on nothing. Every algorithm that is not ``scratch`` and runs on a ``pretrained_on`` task must run on the
pretraining task too; chains (A -> B -> C) work, cycles are refused. A ``pretrained_on`` task that omits ``target``
(or ``source``) reads the pretraining task's target (source) dataset, and builds none of its own. A task's
``train`` overrides come after ``common`` and before the algorithm's.

:func:`expand` turns a protocol into one :class:`RunSpec` per (seed, task, algorithm), every pretraining task's
runs before those of the tasks pretrained on it, and :func:`datasets` into the dataset builds the runs read; each
reference becomes one more run per (seed, task) under the pseudo-algorithm name of :data:`REFERENCES`
(``zero_action``, ``random_action``): ``veorl reference policy=<name>`` with the protocol's ``common`` overrides
(the same config as the train runs, so the same evaluation episodes).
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
    "data_task",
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

FIELDS = ("name", "algorithms", "tasks", "seeds", "common", "data_root", "eval_seeds_note", "references", "scratch")
REQUIRED = ("name", "algorithms", "tasks", "seeds")
TASK_FIELDS = ("env", "target", "source", "algorithms", "train", "pretrained_on")
# Set by the harness for each train run / dataset build; a protocol must not set them itself.
TRAIN_KEYS = ("seed", "run_dir", "env", "data.target_dir", "data.source_dir", "threads", "init.from_run")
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
    target: list[str] | None = field(default_factory=list)  # None (pretrained_on only): the pretraining task's
    source: list[str] | None = field(default_factory=list)  # None (pretrained_on only): the pretraining task's
    algorithms: list[str] | None = None  # the algorithms run on this task; None: all of the protocol's
    train: list[str] = field(default_factory=list)  # overrides of this task's train runs (after common)
    pretrained_on: str | None = None  # a task of the protocol whose runs this task's runs start from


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
    scratch: list[str] = field(default_factory=list)  # algorithms run from scratch on pretrained_on tasks

    def runs_on(self, algorithm: str, task: str) -> bool:
        """Whether ``algorithm`` runs on ``task`` (the task's ``algorithms``, or all of them)."""
        chosen = self.tasks[task].algorithms
        return algorithm in self.algorithms and (chosen is None or algorithm in chosen)

    def pretraining_task(self, algorithm: str, task: str) -> str | None:
        """The task whose run (same algorithm and seed) a run of ``algorithm`` on ``task`` starts from: the
        task's ``pretrained_on``, or None (no pretraining task, or an algorithm listed in ``scratch``)."""
        if algorithm in self.scratch:
            return None
        return self.tasks[task].pretrained_on

    def task_order(self) -> list[str]:
        """The task names, every pretraining task before the tasks pretrained on it (otherwise as listed)."""
        order: list[str] = []
        visiting: set[str] = set()

        def visit(name: str) -> None:
            if name in order or name in visiting:  # done, or a cycle (refused by from_dict)
                return
            visiting.add(name)
            before = self.tasks[name].pretrained_on
            if before is not None and before in self.tasks:
                visit(before)
            order.append(name)

        for name in self.tasks:
            visit(name)
        return order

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
        scratch = _scratch(data.get("scratch"), algorithms, tasks, where)
        _check_pretraining(tasks, algorithms, scratch, where)
        return cls(name, algorithms, tasks, list(seeds), common, data_root, note, references, scratch)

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
        if self.scratch:  # likewise
            out["scratch"] = list(self.scratch)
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
    pretrained_run: Path | None = None  # the run folder it starts from (init.from_run): that run must finish first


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
    pretrained_on = value.get("pretrained_on")
    if pretrained_on is not None and (not isinstance(pretrained_on, str) or not pretrained_on):
        raise ProtocolError(f"{where}: field '{name}.pretrained_on' must name a task of the protocol; got "
                            f"{pretrained_on!r}.")  # fmt: skip
    # a pretrained_on task without target / source reads the pretraining task's dataset (None)
    inherit = pretrained_on is not None
    target = None if inherit and value.get("target") is None else _overrides(
        value.get("target"), f"{name}.target", where, reserved=DATA_KEYS, owner="the harness")  # fmt: skip
    source = None if inherit and value.get("source") is None else _overrides(
        value.get("source"), f"{name}.source", where, reserved=DATA_KEYS, owner="the harness")  # fmt: skip
    train = _overrides(value.get("train"), f"{name}.train", where, reserved=TRAIN_KEYS, owner="the harness")
    chosen = value.get("algorithms")
    if chosen is not None and (
        not isinstance(chosen, list) or not chosen or any(not isinstance(a, str) for a in chosen)
    ):
        raise ProtocolError(
            f"{where}: field '{name}.algorithms' must be a non-empty list of algorithm names (or absent: all); "
            f"got {chosen!r}."
        )
    return Task(env, target, source, None if chosen is None else list(chosen), train, pretrained_on)


def _scratch(value: Any, algorithms: dict[str, list[str]], tasks: dict[str, Task], where: str) -> list[str]:
    if value is None:
        return []
    if not isinstance(value, list) or any(not isinstance(v, str) for v in value):
        raise ProtocolError(f"{where}: field 'scratch' must be a list of algorithm names; got {value!r}.")
    unknown = [v for v in value if v not in algorithms]
    if unknown:
        raise ProtocolError(f"{where}: field 'scratch' names {unknown}, which are not among the protocol's "
                            f"algorithms ({', '.join(algorithms)}).")  # fmt: skip
    if len(set(value)) != len(value):
        raise ProtocolError(f"{where}: field 'scratch' lists an algorithm twice: {value!r}.")
    if value and not any(t.pretrained_on is not None for t in tasks.values()):
        raise ProtocolError(f"{where}: field 'scratch' lists {value}, but no task has 'pretrained_on' (scratch "
                            "algorithms run without init.from_run on such tasks; elsewhere all runs do).")  # fmt: skip
    return list(value)


def _check_pretraining(
    tasks: dict[str, Task], algorithms: dict[str, list[str]], scratch: list[str], where: str
) -> None:
    """``pretrained_on`` names another task, there is no cycle, and every algorithm that starts from a pretrained
    run on a task runs on its pretraining task."""
    for name, task in tasks.items():
        if task.pretrained_on is None:
            continue
        if task.pretrained_on not in tasks:
            raise ProtocolError(f"{where}: field 'tasks.{name}.pretrained_on' names {task.pretrained_on!r}, which is "
                                f"not a task of the protocol ({', '.join(tasks)}).")  # fmt: skip
        chain, current = [name], task.pretrained_on
        while current is not None:
            if current in chain:
                cycle = " -> ".join([*chain[chain.index(current) :], current])
                raise ProtocolError(f"{where}: field 'tasks.{name}.pretrained_on': the pretraining tasks form a "
                                    f"cycle ({cycle}); a task cannot start from its own dependents.")  # fmt: skip
            chain.append(current)
            current = tasks[current].pretrained_on if current in tasks else None
    for name, task in tasks.items():
        if task.pretrained_on is None:
            continue
        before = tasks[task.pretrained_on]
        pretrained = [a for a in (task.algorithms or algorithms) if a not in scratch]
        missing = [a for a in pretrained if before.algorithms is not None and a not in before.algorithms]
        if missing:
            raise ProtocolError(
                f"{where}: field 'tasks.{name}.pretrained_on': {missing} run on {name!r} from their run on "
                f"{task.pretrained_on!r}, but do not run on {task.pretrained_on!r} (its algorithms: "
                f"{', '.join(before.algorithms or [])}); add them there, leave them out of tasks.{name}.algorithms, "
                "or list them in 'scratch' (no pretraining)."
            )


def _task_dict(task: Task) -> dict[str, Any]:
    out: dict[str, Any] = {"env": task.env}
    if task.target is not None:  # None: the pretraining task's, as in the file
        out["target"] = list(task.target)
    if task.source is not None:
        out["source"] = list(task.source)
    if task.algorithms is not None:
        out["algorithms"] = list(task.algorithms)
    if task.train:
        out["train"] = list(task.train)
    if task.pretrained_on is not None:
        out["pretrained_on"] = task.pretrained_on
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


def data_task(protocol: Protocol, task: str, kind: str) -> str:
    """The task whose ``kind`` (``target`` or ``source``) dataset ``task`` reads: itself, or for a
    ``pretrained_on`` task without that field, its pretraining task's (following the chain)."""
    seen = {task}
    while getattr(protocol.tasks[task], kind) is None and protocol.tasks[task].pretrained_on is not None:
        task = protocol.tasks[task].pretrained_on
        if task in seen:  # a cycle (refused by from_dict)
            raise ProtocolError(f"tasks.{task}.pretrained_on: the pretraining tasks form a cycle.")
        seen.add(task)
    return task


def target_dir(protocol: Protocol, task: str, out_dir: str | os.PathLike) -> Path:
    """The target dataset of ``task``: ``<data_root>/target/<task>`` (of the task it reads it from,
    :func:`data_task`)."""
    return data_root(protocol, out_dir) / "target" / data_task(protocol, task, "target")


def source_dir(protocol: Protocol, task: str, out_dir: str | os.PathLike) -> Path:
    """The source clip set of ``task``: ``<data_root>/source/<benchmark>-<hash of its overrides>`` (tasks with
    the same source overrides share one set; a task without ``source`` reads its pretraining task's)."""
    owner = protocol.tasks[data_task(protocol, task, "source")]
    return data_root(protocol, out_dir) / "source" / _source_key(owner.source or [])


def quote(value: str) -> str:
    """A value as hydra's override grammar reads it back unchanged (quoted unless plainly safe)."""
    if _PLAIN_VALUE.match(value) and not _LITERAL.match(value):
        return value
    return "'" + value.replace("\\", "\\\\").replace("'", "\\'") + "'"


def datasets(protocol: Protocol, out_dir: str | os.PathLike) -> list[DatasetSpec]:
    """The dataset builds of a protocol, in task order: each task's target set, then each distinct source set; a
    task that reads its pretraining task's set (:func:`data_task`) is among the ``tasks`` of that build."""
    builds: dict[str, dict[Path, DatasetSpec]] = {"target": {}, "source": {}}
    for name in protocol.tasks:
        for kind, command in (("target", "collect"), ("source", "make-source")):
            folder = (target_dir if kind == "target" else source_dir)(protocol, name, out_dir)
            spec = builds[kind].get(folder)
            if spec is not None:
                builds[kind][folder] = DatasetSpec(spec.command, folder, spec.overrides, (*spec.tasks, name))
            else:
                overrides = getattr(protocol.tasks[data_task(protocol, name, kind)], kind) or []
                builds[kind][folder] = DatasetSpec(command, folder, (*overrides, f"out_dir={quote(str(folder))}"),
                                                   (name,))  # fmt: skip
    return [*builds["target"].values(), *builds["source"].values()]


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
            for task in protocol.task_order() for policy in policies]  # fmt: skip


def expand(protocol: Protocol, out_dir: str | os.PathLike) -> list[RunSpec]:
    """Every run of the protocol, seed by seed (then task, every pretraining task before the tasks pretrained on it
    (:meth:`Protocol.task_order`), then algorithm, then reference policy), so that an interrupted benchmark has
    comparable results early. ``run_dir`` is ``<out_dir>/runs/<algorithm>/<task>/seed<k>``; the overrides are
    ``common``, the task's ``train``, the algorithm's, then ``env``, ``seed``, ``data.target_dir``,
    ``data.source_dir``, ``init.from_run`` (a run on a ``pretrained_on`` task, unless its algorithm is ``scratch``:
    the ``run_dir`` of the same algorithm and seed on the pretraining task, also its ``pretrained_run``) and
    ``run_dir`` (for a reference run see :func:`reference_runs`).
    """
    runs = []
    for seed in protocol.seeds:
        for task_name in protocol.task_order():
            task = protocol.tasks[task_name]
            target = quote(str(target_dir(protocol, task_name, out_dir)))
            source = quote(str(source_dir(protocol, task_name, out_dir)))
            for algorithm, algorithm_overrides in protocol.algorithms.items():
                if not protocol.runs_on(algorithm, task_name):
                    continue
                run_dir = _run_dir(out_dir, algorithm, task_name, seed)
                before = protocol.pretraining_task(algorithm, task_name)
                pretrained = None if before is None else _run_dir(out_dir, algorithm, before, seed)
                overrides = (
                    *protocol.common,
                    *task.train,
                    *algorithm_overrides,
                    f"env={task.env}",
                    f"seed={seed}",
                    f"data.target_dir={target}",
                    f"data.source_dir={source}",
                    *([] if pretrained is None else [f"init.from_run={quote(str(pretrained))}"]),
                    f"run_dir={quote(str(run_dir))}",
                )
                runs.append(RunSpec(algorithm, task_name, seed, run_dir, overrides, pretrained_run=pretrained))
            runs += [_reference_spec(protocol, out_dir, task_name, seed, policy) for policy in protocol.references]
    return runs
