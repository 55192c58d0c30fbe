"""The ``veorl`` command line (also ``python -m veorl_torchrl``): ``veorl <command> [hydra overrides ...]``.

Commands: ``collect``, ``make-source``, ``train``, ``evaluate``, ``reference``, ``demo``, ``benchmark``,
``analyze``. Overrides use hydra's syntax (``key=value``, ``group=option``, ``+new_key=value``) on the command's
config in the package's ``configs/`` folder (or ``--config-dir DIR``). ``--print-config`` prints the composed
config and exits.

Every error of a command ends in one message on stderr, ``veorl <command>: <message>``, and exit status 1 (130 on
Ctrl-C); ``--debug`` (or ``HYDRA_FULL_ERROR=1``) prints the traceback too.
"""

from __future__ import annotations

import difflib
import functools
import os
import re
import sys
import traceback
import warnings
from pathlib import Path

from hydra import compose, initialize_config_dir
from hydra.errors import HydraException, MissingConfigException
from omegaconf import OmegaConf

from veorl_torchrl import commands
from veorl_torchrl.config import ConfigError, config_dir, override_error_message, register_configs
from veorl_torchrl.trainers.checkpoint import CheckpointMismatch
from veorl_torchrl.trainers.divergence import TrainingDiverged
from veorl_torchrl.trainers.run_lock import RunFolderBusy

__all__ = ["describe_error", "main"]

COMMANDS = {
    "collect": ("collect", "collect an offline target dataset with a scripted behaviour policy"),
    "make-source": ("make_source", "build (or import) an action-free source clip set"),
    "train": ("train", "train all three stages, evaluate and write the report folder"),
    "evaluate": ("train", "evaluate a run's checkpoint (same overrides as train; checkpoint=PATH optional)"),
    "reference": ("train", "evaluate policy=zero|random on a run's evaluation episodes (same overrides as train)"),
    "demo": ("demo", "collect a small Meta-World dataset and source set, train with preset=cpu_small, report"),
    "benchmark": ("", "run a protocol's algorithms x tasks x seeds (resumable) and aggregate (--help for options)"),
    "analyze": ("", "latent-behaviour analysis of a run: codebook usage, t-SNE of action chunks, NMI (--help)"),
}
USAGE = (
    "usage: veorl <command> [--config-dir DIR] [--print-config] [--debug] [overrides ...]\n\ncommands:\n"
    + "\n".join(f"  {name:<12} {help_}" for name, (_, help_) in COMMANDS.items())
    + "\n\nAn error ends in one line, 'veorl <command>: <message>', and exit status 1; --debug (any command) or "
    "HYDRA_FULL_ERROR=1 also prints the traceback."
)


OPTIONS = "--debug, --print-config, --config-dir DIR, --help"

# Configs of the data and demo commands live in configs/commands/: a key such as collect's `env` would otherwise be
# read as the `env` group of the training configs.
COMMAND_CONFIGS = ("collect", "make_source", "demo")


def _compose(directory: Path, name: str, overrides: list[str]):
    """Hydra's composed config ``name`` with ``overrides``; an override hydra cannot parse, or an unknown key of a
    command's own config (``collect``, ``make_source``, ``demo``), is a one-line :class:`ConfigError` naming it."""
    root = directory / "commands" if name in COMMAND_CONFIGS else directory
    try:
        with initialize_config_dir(config_dir=str(root), version_base=None):
            return compose(config_name=name, overrides=overrides)
    except HydraException as err:
        message = _syntax_error(overrides)
        if message is None and name in COMMAND_CONFIGS:
            message = override_error_message(err, keys=_key_tree(root / f"{name}.yaml"))
        if message is None:
            raise
        raise ConfigError(message) from err


def _key_tree(path: Path) -> dict:
    """The keys of a command's yaml config (nested mappings; ``hydra`` and ``defaults`` left out)."""
    try:
        tree = OmegaConf.to_container(OmegaConf.load(path), resolve=False)
    except Exception:  # noqa: BLE001 - the message then falls back to hydra's
        return {}
    return {k: v for k, v in tree.items() if k not in ("hydra", "defaults")} if isinstance(tree, dict) else {}


def _syntax_error(overrides: list[str]) -> str | None:
    """One line for the first override hydra's grammar cannot parse (its key, its value and the fix), or None."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    for item in overrides:
        try:
            parser.parse_override(item)
        except HydraException as err:
            return _syntax_message(item, str(err).strip().splitlines()[0] if str(err).strip() else "")
    return None


def _syntax_message(item: str, reason: str) -> str:
    key, sep, value = item.partition("=")
    if not sep:
        return (
            f"{item!r} is not an override (hydra: {reason}); write key=value (e.g. seed=1), or see the keys with "
            "--print-config."
        )
    if value.startswith("~"):
        rest = value[1:].lstrip("/")
        return (
            f"{key}={value!r}: hydra's override grammar cannot read a '~' here, and veorl does not expand it; pass an "
            f"absolute path or {key}=$HOME/{rest} (unquoted: the shell expands $HOME)."
        )
    quoted = f"\"{key}='{value}'\"" if "'" not in value else f"'{key}=\"{value}\"'"
    return (
        f"{key}={value!r}: hydra cannot parse this value ({reason}); quote it: {quoted} (the outer quotes keep the "
        "shell from removing the inner ones)."
    )


def _split_options(args: list[str]) -> tuple[Path, bool, bool, list[str]]:
    directory, show, wants_help, rest = config_dir(), False, False, []
    i = 0
    while i < len(args):
        arg = args[i]
        if arg == "--config-dir":
            if i + 1 >= len(args):
                raise ConfigError("--config-dir needs a folder")
            directory = Path(args[i + 1]).resolve()
            i += 2
            continue
        if arg.startswith("--config-dir="):
            directory = Path(arg.split("=", 1)[1]).resolve()
        elif arg == "--print-config":
            show = True
        elif arg in ("-h", "--help"):
            wants_help = True
        elif arg.startswith("-"):
            raise ConfigError(
                f"{arg}: unknown option; the options are {OPTIONS}; everything else is an override key=value."
            )
        elif arg.lstrip("+~").startswith("="):
            raise ConfigError(f"{arg!r}: the override has no key; write key=value, e.g. seed{arg.lstrip('+~')}.")
        else:
            rest.append(arg)
        i += 1
    if not (directory / "train.yaml").is_file():
        raise ConfigError(f"--config-dir {directory}: no train.yaml there; copy the package's configs/ folder first.")
    return directory, show, wants_help, rest


def command_help(command: str, directory: Path) -> str:
    """``veorl <command> --help``: what the command does, its options, and the config groups it can override."""
    name = COMMANDS[command][0]
    root = directory / "commands" if name in COMMAND_CONFIGS else directory
    lines = [
        f"usage: veorl {command} [--config-dir DIR] [--print-config] [--debug] [overrides ...]",
        "",
        COMMANDS[command][1] + ".",
        "",
        "options:",
        "  -h, --help        this help",
        "  --print-config    print the composed config (with the overrides) and exit",
        "  --debug           on an error, print the traceback too (also: HYDRA_FULL_ERROR=1)",
        f"  --config-dir DIR  read the configs from DIR (default: {directory})",
        "",
        f"overrides: hydra syntax on {root / (name + '.yaml')}: key=value, group=option, +new_key=value.",
    ]
    groups = (
        sorted(p for p in root.iterdir() if p.is_dir() and p.name not in ("commands", "protocol"))
        if name == "train"
        else []
    )
    if groups:
        lines += ["", "config groups (group=option):"]
        lines += [f"  {g.name:<10} {', '.join(sorted(f.stem for f in g.glob('*.yaml')))}" for g in groups]
    extra = {"evaluate": "checkpoint=PATH out=PATH", "reference": "policy=zero|random"}.get(command)
    if extra:
        lines += ["", f"this command also takes: {extra}"]
    if command == "train":
        lines += [
            "",
            "sweeps: veorl train -m key=a,b other=1,2 run_dir=DIR [--workers N] [--launcher local|submitit-slurm|"
            "submitit-local] [--launcher-opt K=V ...]: every combination a run in DIR/<k> (DIR/sweep.json lists them)",
        ]
    lines += ["", f"e.g. veorl {command} --print-config   (every key and its value)"]
    return "\n".join(lines)


def _pop(overrides: list[str], key: str) -> tuple[str | None, list[str]]:
    value, rest = None, []
    for item in overrides:
        if item.startswith(f"{key}="):
            value = item.split("=", 1)[1]
        else:
            rest.append(item)
    return value, rest


# The last part of a dotted word that makes it a file name, not a key (checkpoint.pt, eval.json, online.yaml).
_FILE_SUFFIXES = frozenset({"pt", "json", "yaml", "yml", "npz", "npy", "csv", "txt", "log", "png", "gif", "mp4", "tmp"})


def _train_prefixed(message: str) -> str:
    """``message`` with the training config's keys spelled as demo takes them (``train.schedule.ban_updates``);
    values (what follows ``=``) and file names (``checkpoint.pt``) are left as they are."""
    import dataclasses
    import re

    from veorl_torchrl.config import TrainConfig

    names = [f.name for f in dataclasses.fields(TrainConfig)]
    top = "|".join(sorted(names, key=len, reverse=True))
    key = re.compile(rf"(?<![\w./-])(?<!=)(?<!=['\"])((?:{top})(?:\.\w+)+|(?:{top})(?=[=:]))(?![\w/-])")

    def prefixed(match: re.Match) -> str:
        if match.group(1).rpartition(".")[2] in _FILE_SUFFIXES:
            return match.group(0)
        return f"train.{match.group(1)}"

    message = key.sub(prefixed, message)
    # an unknown top-level key: "seedz: no such key; did you mean seed?"
    unknown = re.match(r"(\w+): no such key; (?:did you mean ([\w, ]+)\?)?", message)
    if unknown:
        close = unknown.group(2)
        head = f"train.{unknown.group(1)}: no such key; "
        if close:
            head += "did you mean " + ", ".join(f"train.{c}" if c in names else c for c in close.split(", ")) + "?"
        message = head + message[unknown.end() :]
    return message


def _demo_configs(directory: Path, overrides: list[str]):
    """The demo's own config and its training config (``train.<key>=...`` overrides); an error in the latter names
    its keys with the ``train.`` prefix, before anything is collected."""
    from veorl_torchrl.config import to_train_config

    # train.<key>=..., and +train.<key>=... (a key added, e.g. to env.kwargs), ++train., ~train.: the training config's
    train_key = re.compile(r"^([+~]*)train\.")
    train_overrides = [train_key.sub(r"\1", o, count=1) for o in overrides if train_key.match(o)]
    demo_cfg = _compose(directory, "demo", [o for o in overrides if not train_key.match(o)])
    OmegaConf.resolve(demo_cfg)
    try:
        train_cfg = _demo_train_config(directory, demo_cfg, train_overrides)
        to_train_config(train_cfg)  # the schema's checks now, not after the datasets are built
    except (ConfigError, HydraException) as err:
        raise ConfigError(_train_prefixed(describe_error(err))) from err
    return demo_cfg, train_cfg


def _demo_train_config(directory: Path, demo_cfg, train_overrides: list[str]):
    task = demo_cfg.task
    return _compose(
        directory,
        "train",
        [
            "preset=cpu_small",
            f"env=metaworld_{task.replace('-', '_')}",
            f"seed={demo_cfg.seed}",
            f"data.target_dir={demo_cfg.collect.out_dir}",
            f"data.source_dir={demo_cfg.source.out_dir}",
            f"run_dir={demo_cfg.root}/run",
            *train_overrides,
        ],
    )


def _one_line_errors(parser):
    """``parser`` (an argparse parser) with its errors as one line, ``<prog>: <message>; see <prog> --help``
    (exit status 2, argparse's convention), without the usage block."""

    def error(message: str):
        parser.exit(2, f"{parser.prog}: {message}; see {parser.prog} --help\n")

    parser.error = error
    return parser


def _folder_option(option: str, value: str | None) -> None:
    """Refuse an output folder option (``--out``) that is a file, or lies under one, before any work."""
    if value is None:
        return
    for path in (Path(value), *Path(value).parents):
        if path.exists():
            if not path.is_dir():
                where = "is a file" if path == Path(value) else f"lies under the file {path}"
                raise ConfigError(f"{option} {value!r} {where}; {option} must be a folder (created if missing).")
            return


def _analyze(args: list[str]) -> int:
    import argparse

    parser = _one_line_errors(argparse.ArgumentParser(prog="veorl analyze", description=COMMANDS["analyze"][1]))
    parser.add_argument("run_dir", help="a run folder (with checkpoint.pt)")
    parser.add_argument("--out", help="output folder (default: the run folder)")
    parser.add_argument("--target-dir", help="the target dataset, if it moved since training")
    parser.add_argument("--source-dir", help="the source clips, if they moved since training")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--chunk-length", type=int, default=4, help="actions per chunk of constant latent behaviour")
    options = parser.parse_args(args)
    if options.chunk_length < 1:
        raise ConfigError(f"--chunk-length {options.chunk_length}: expected an int >= 1 (the paper uses 4).")
    _folder_option("--out", options.out)
    from veorl_torchrl.analysis.latent_behaviors import analyze_run

    summary = analyze_run(  # an error: one line from main
        options.run_dir,
        out_dir=options.out,
        seed=options.seed,
        target_dir=options.target_dir,
        source_dir=options.source_dir,
        chunk_length=options.chunk_length,
    )
    target = summary["target"]
    print(
        f"target: {target['codes_in_use']} codes in use, perplexity {target['perplexity']:.2f}; "
        f"{summary['num_chunks']} constant-code chunks, NMI with k={summary['k']} action clusters {summary['nmi']:.3f}"
    )
    for line in instrument_lines(summary):
        print(line)
    print("files: " + ", ".join(f"{name} {path}" for name, path in summary["files"].items()))
    return 0


def _g(value) -> str:
    return "none" if value is None else f"{value:.3g}"


def instrument_lines(summary: dict) -> list[str]:
    """One line each for the intrinsic reward's action dependence and the training instruments of a summary."""
    intrinsic = summary.get("intrinsic", {})
    if "skipped" in intrinsic:
        lines = [f"intrinsic reward: skipped ({intrinsic['skipped']})"]
    else:
        forms = [
            f"{r}: signal/noise {_g(intrinsic[r]['signal_to_noise'])}, r_bar std across actions "
            f"{_g(intrinsic[r]['intrinsic_action_std'])} (task reward {_g(intrinsic[r]['task_action_std'])})"
            for r in ("sample", "mean")
        ]
        head = f"intrinsic reward ({intrinsic['starts']} starts, {intrinsic['actions']} actions)"
        lines = [f"{head}: " + "; ".join(forms)]
    instruments = summary.get("instruments", {})
    if "missing" in instruments:
        return [*lines, f"instruments: no {instruments['missing']} in the run folder"]
    kl = instruments["trunk_kl_over_free_nats"]
    if kl is not None:
        lines.append(f"trunk KL / free nats ({kl['free_nats']:g}): first {_g(kl['first'])}, last {_g(kl['last'])}")
    for stage, columns in instruments["stages"].items():
        values = [f"{name.split('/', 1)[1]} {_g(v['first'])} -> {_g(v['last'])}" for name, v in columns.items()]
        lines.append(f"{stage}: " + ", ".join(values))
    real = instruments["imagined_vs_real"]
    if "missing" not in real:
        lines.append(
            f"last evaluation: predicted return {_g(real['predicted_return_mean'][-1])}, "
            f"real {_g(real['return_mean'][-1])}"
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    """``veorl <command> [options] [overrides ...]``; returns the exit status (0, 1 on an error, 2 for an unknown
    command, 130 on Ctrl-C; a bad option of ``analyze`` or ``benchmark`` exits with 2 after one line, argparse's
    convention). An error is one line on stderr (:func:`describe_error`), with the traceback only for
    ``--debug`` or ``HYDRA_FULL_ERROR=1``."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0
    command, rest = args[0], args[1:]
    if command not in COMMANDS:
        print(f"veorl: unknown command {command!r}.\n{USAGE}", file=sys.stderr)
        return 2
    debug = "--debug" in rest or os.environ.get("HYDRA_FULL_ERROR") == "1"
    rest = [arg for arg in rest if arg != "--debug"]
    shown = warnings.formatwarning
    if not debug:  # a warning is its message, not the source line that raised it (--debug keeps Python's form)
        warnings.formatwarning = functools.partial(_warning_line, command)
    try:
        return _run(command, rest)
    except KeyboardInterrupt:
        print(f"veorl {command}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:
        if debug:
            traceback.print_exception(err, file=sys.stderr)
        print(f"veorl {command}: {describe_error(err)}", file=sys.stderr)
        return 1
    finally:
        warnings.formatwarning = shown


def _warning_line(command: str, message, category, filename, lineno, line=None) -> str:
    """``veorl <command>: warning: <message>`` (the category named unless it is a plain UserWarning)."""
    kind = "warning" if category is UserWarning else category.__name__
    return f"veorl {command}: {kind}: {message}\n"


def _sweep(rest: list[str]) -> int:
    """``veorl train -m <overrides with a,b values> run_dir=<folder> [--workers N] [--launcher L]
    [--launcher-opt K=V ...]``: every combination a run (:mod:`veorl_torchrl.benchmarking.sweep`); exit status 1
    when a run failed."""
    from veorl_torchrl.benchmarking.launchers import parse_launcher_options
    from veorl_torchrl.benchmarking.sweep import run_sweep, split_sweep_options
    from veorl_torchrl.config import to_train_config

    options, kept = split_sweep_options(rest)
    directory, _, _, overrides = _split_options(kept)
    register_configs()

    def validate(job: list[str]) -> None:
        to_train_config(_compose(directory, "train", job))

    records = run_sweep(
        overrides,
        workers=options.workers,
        launcher=options.launcher,
        launcher_options=parse_launcher_options(options.launcher_options),
        validate=validate,
        extra=() if directory == config_dir() else ("--config-dir", str(directory)),
    )
    return 1 if any(r["status"] == "failed" for r in records) else 0


def _run(command: str, rest: list[str]) -> int:
    """Run ``command`` with its arguments (``--debug`` removed); errors propagate to :func:`main`."""
    if command == "benchmark":  # its own options (not hydra overrides)
        from veorl_torchrl.benchmarking import harness

        make_parser = getattr(harness, "_parser", None)
        if make_parser is not None:  # a bad option: one line, then exit status 2 (argparse's convention)
            _one_line_errors(make_parser()).parse_args(rest)
        return harness.main(rest)
    if command == "analyze":
        return _analyze(rest)
    if command == "train" and ("-m" in rest or "--multirun" in rest):
        return _sweep([arg for arg in rest if arg not in ("-m", "--multirun")])
    directory, show, wants_help, overrides = _split_options(rest)
    if wants_help:
        print(command_help(command, directory))
        return 0
    register_configs()
    if command == "demo":
        demo_cfg, train_cfg = _demo_configs(directory, overrides)
        if show:
            print(OmegaConf.to_yaml(demo_cfg) + "---\n" + OmegaConf.to_yaml(train_cfg))
            return 0
        commands.demo(demo_cfg.collect, demo_cfg.source, train_cfg)
        return 0
    checkpoint = out = policy = None
    if command == "evaluate":
        checkpoint, overrides = _pop(overrides, "checkpoint")
        out, overrides = _pop(overrides, "out")
    if command == "reference":
        policy, overrides = _pop(overrides, "policy")
    cfg = _compose(directory, COMMANDS[command][0], overrides)
    if show:
        print(OmegaConf.to_yaml(cfg))
        return 0
    if command == "collect":
        commands.collect(cfg)
    elif command == "make-source":
        commands.make_source(cfg)
    elif command == "train":
        commands.train_run(cfg)
    elif command == "reference":
        commands.reference_run(cfg, policy)
    else:
        commands.evaluate_run(cfg, checkpoint=checkpoint, out=out)
    return 0


# Errors that are the user's to fix (a config, a path, a missing package): their message alone is the line.
USER_ERRORS = (
    ConfigError,
    CheckpointMismatch,
    ValueError,
    OSError,
    HydraException,
    RunFolderBusy,
    ModuleNotFoundError,
    TrainingDiverged,  # the guard's message names the step, the term, the update and the fix
)
# What a permission error suggests (the run folder and the cache are the folders a run writes).
PERMISSION_HINT = "check the folder's permissions, or choose another run_dir / data.cache_dir"


def describe_error(err: BaseException) -> str:
    """The message of ``veorl <command>: <message>`` for an error: the message of a user error
    (:data:`USER_ERRORS`: a :class:`ConfigError`, a :class:`CheckpointMismatch`, an OSError naming its path ...),
    whole even when it lists several lines; a wrong-type override names the key, the value and the expected type;
    any other error is prefixed with its type and points to ``--debug``."""
    if isinstance(err, MissingConfigException):
        return _missing_option(err)
    if isinstance(err, HydraException):
        return override_error_message(err) or _hydra_message(err)
    if isinstance(err, OSError) and err.filename is not None:
        return _os_message(err)
    message = str(err).strip()
    if isinstance(err, USER_ERRORS):
        return message or type(err).__name__
    kind = f"{type(err).__name__}: {message}" if message else type(err).__name__
    return f"{kind} (run with --debug for the traceback)"


def _missing_option(err: MissingConfigException) -> str:
    """``env=nope``: the group's options (and close matches) instead of hydra's search-path listing."""
    message = str(err).split("\nConfig search path:")[0]
    found = re.search(r"Could not find '(?:(.+)/)?([^'/]+)'", message)
    options = re.findall(r"^\t(\S+)$", message, flags=re.MULTILINE)
    if not found or not found.group(1) or not options:
        return message.strip().replace("\n\t", ", ").replace("\n\n", "; ")
    group, option = found.groups()
    close = difflib.get_close_matches(option, options, n=3)
    hint = f"did you mean {', '.join(close)}? " if close else ""
    return f"{group}={option}: no such option in the config group {group!r}; {hint}choose one of {', '.join(options)}."


def _hydra_message(err: HydraException) -> str:
    """Hydra's message, with the first line of the OmegaConf error behind it when that says more."""
    message = str(err).strip()
    cause = err.__cause__
    detail = str(getattr(cause, "msg", "") or "").strip().splitlines()
    if detail and detail[0] not in message:
        message = f"{message}: {detail[0]}"
    return message


def _os_message(err: OSError) -> str:
    """``permission denied: /path (...)``: an OSError's reason and path, without the ``[Errno N]`` prefix; a
    message of the project's own that names the path is kept as it is."""
    reason = err.strerror or str(err)
    paths = " -> ".join(str(p) for p in (err.filename, err.filename2) if p is not None)
    standard = err.errno is not None and reason == os.strerror(err.errno)
    if standard:
        reason = reason[:1].lower() + reason[1:]
    message = reason if str(err.filename) in reason else f"{reason}: {paths}"
    if standard and isinstance(err, PermissionError):
        message += f" ({PERMISSION_HINT})"
    return message


if __name__ == "__main__":
    raise SystemExit(main())
