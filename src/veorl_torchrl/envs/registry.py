"""Env names, one entry point per benchmark: ``metaworld/<task>``, ``highway``, ``crafter/<task>``,
``synthetic/reach`` (the procedural video world of :mod:`veorl_torchrl.testing.synthetic`, no simulator).

Each benchmark module is imported only when its env is asked for, so a missing optional dependency is an
error naming the extra to install, not an import failure of the whole package.
"""

from __future__ import annotations

import difflib
import importlib
import inspect
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
from torchrl.envs import EnvBase

from veorl_torchrl.config import ConfigError
from veorl_torchrl.envs.behavior import RECIPES, BehaviorPolicy, SourceScene

__all__ = [
    "BENCHMARKS",
    "RECIPES",
    "EnvArgumentError",
    "benchmark_of",
    "check_env_name",
    "env_config",
    "make_behavior_policy",
    "make_gym_env",
    "make_torchrl_env",
    "paper_omega",
    "source_scenes",
]


@dataclass(frozen=True)
class _Benchmark:
    module: str
    extra: str
    gym_factory: str
    torchrl_factory: str
    policy_factory: str
    policy_module: str
    source_factory: str
    source_module: str
    has_task: bool
    # The paper's intrinsic-reward weight omega for this benchmark (Table: "omega in Eq. 6"; the reference code has
    # no omega, i.e. 1): 0.05 Meta-World, 0.1 CARLA (highway stands in), 1e-5 MineDojo (Crafter stands in); the
    # synthetic world pays a dense distance reward of Meta-World's scale per step, so it takes Meta-World's value.
    omega: float
    # the function of ``module`` that checks a task name (a ValueError listing the tasks or close matches)
    task_check: str = ""


BENCHMARKS: dict[str, _Benchmark] = {
    "metaworld": _Benchmark(
        "veorl_torchrl.envs.metaworld",
        "metaworld",
        "make_metaworld_gym",
        "make_metaworld_env",
        "make_metaworld_policy",
        "veorl_torchrl.envs.metaworld_policies",
        "metaworld_source_scenes",
        "veorl_torchrl.envs.metaworld_source",
        True,
        0.05,
        task_check="resolve_task",
    ),
    "highway": _Benchmark(
        "veorl_torchrl.envs.highway",
        "highway",
        "make_highway_gym",
        "make_highway_env",
        "make_highway_policy",
        "veorl_torchrl.envs.highway_policies",
        "highway_source_scenes",
        "veorl_torchrl.envs.highway_source",
        False,
        0.1,
    ),
    "crafter": _Benchmark(
        "veorl_torchrl.envs.crafter",
        "crafter",
        "make_crafter_gym",
        "make_crafter_env",
        "make_crafter_policy",
        "veorl_torchrl.envs.crafter_policies",
        "crafter_source_scenes",
        "veorl_torchrl.envs.crafter_source",
        True,
        1e-5,
        task_check="_check_task",
    ),
    "synthetic": _Benchmark(
        "veorl_torchrl.envs.synthetic",
        "",
        "make_synthetic_gym",
        "make_synthetic_env",
        "make_synthetic_policy",
        "veorl_torchrl.envs.synthetic_policies",
        "synthetic_source_scenes",
        "veorl_torchrl.envs.synthetic_source",
        True,
        0.05,
        task_check="resolve_task",
    ),
}


class EnvArgumentError(ConfigError, TypeError):
    """An env keyword argument the env's factory does not take (a :class:`ConfigError`, and a TypeError as
    before)."""


def _parse(name: str, key: str = "env") -> tuple[str, _Benchmark, str | None]:
    """``(benchmark, its spec, task or None)`` of an env name; a :class:`ConfigError` naming ``key`` for an
    unknown benchmark or task (the task is checked when the benchmark's module can be imported)."""
    if not isinstance(name, str):
        raise ConfigError(f"{key}={name!r}: an env name is a string, e.g. 'metaworld/button-press'.")
    benchmark, _, task = name.partition("/")
    if benchmark not in BENCHMARKS:
        choices = [b + ("/<task>" if BENCHMARKS[b].has_task else "") for b in BENCHMARKS]
        close = difflib.get_close_matches(benchmark, list(BENCHMARKS), n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        raise ConfigError(
            f"{key}={name!r}: unknown benchmark {benchmark!r}; {hint}expected one of {choices}, e.g. "
            "'metaworld/button-press'."
        )
    spec = BENCHMARKS[benchmark]
    if spec.has_task and not task:
        raise ConfigError(f"{key}={name!r}: {benchmark} needs a task, e.g. '{benchmark}/<task>'.")
    if not spec.has_task and task:
        raise ConfigError(f"{key}={name!r}: {benchmark} takes no task; use {key}='{benchmark}' and scenario arguments.")
    if task:
        _check_task_name(name, spec, task, key)
    return benchmark, spec, task or None


def _check_task_name(name: str, spec: _Benchmark, task: str, key: str) -> None:
    """The benchmark's own task check (its message lists the tasks or close matches), as a :class:`ConfigError`;
    skipped when the benchmark's module cannot be imported here (a missing optional dependency, a simulator
    library that does not load): building the env then reports that, naming the extra to install."""
    if not spec.task_check:
        return
    try:
        check = getattr(importlib.import_module(spec.module), spec.task_check)
    except (ImportError, OSError) as err:
        if isinstance(err, ModuleNotFoundError) and err.name and err.name.startswith("veorl_torchrl"):
            raise
        return
    try:
        check(task)
    except ValueError as err:
        raise ConfigError(f"{key}={name!r}: {err}") from None


def check_env_name(name: str, *, key: str = "env") -> str:
    """Check an env name (``metaworld/<task>``, ``highway``, ``crafter/<task>``, ``synthetic/<task>``) without
    building anything, and return its benchmark.

    Raises:
        ConfigError: an unknown benchmark or task, naming ``key`` (the config key the name came from) and the
            choices or close matches.
    """
    return _parse(name, key)[0]


def paper_omega(benchmark: str) -> float:
    """The paper's intrinsic-reward weight omega for ``benchmark`` (``"metaworld"``, ``"highway"``, ...)."""
    if benchmark not in BENCHMARKS:
        raise ValueError(f"benchmark={benchmark!r}: unknown; expected one of {list(BENCHMARKS)}.")
    return BENCHMARKS[benchmark].omega


def benchmark_of(name: str) -> str:
    """``"metaworld"`` for ``"metaworld/button-press"`` (validates the name)."""
    return _parse(name)[0]


def _load(module: str, attr: str, extra: str) -> Any:
    try:
        return getattr(importlib.import_module(module), attr)
    except ModuleNotFoundError as err:
        if err.name and err.name.startswith("veorl_torchrl"):
            raise
        install = f"pip install 'veorl-torchrl[{extra}]'" if extra else "reinstall veorl-torchrl (pip install -e .)"
        raise ModuleNotFoundError(f"{module} needs the dependency {err.name!r}: {install}.") from err


def make_gym_env(name: str, *, seed: int, image_size: int = 64, **kwargs: Any) -> gym.Env:
    """The gymnasium pixel env of ``name`` (observation ``{"pixels": uint8 (3, H, W), ...}``)."""
    _, spec, task = _parse(name)
    factory = _load(spec.module, spec.gym_factory, spec.extra)
    args = (task,) if task else ()
    return factory(*args, seed=seed, image_size=image_size, **kwargs)


def env_config(name: str, *, image_size: int = 64, **kwargs: Any) -> dict[str, Any]:
    """The full keyword configuration ``make_gym_env(name, ...)`` uses: the factory's defaults with ``kwargs``.

    Raises:
        EnvArgumentError: (a TypeError and a ConfigError) a keyword the factory does not take (naming it and the
            accepted ones).
    """
    _, spec, _ = _parse(name)
    factory = _load(spec.module, spec.gym_factory, spec.extra)
    parameters = inspect.signature(factory).parameters
    accepted = [k for k, p in parameters.items() if p.kind is inspect.Parameter.KEYWORD_ONLY]
    unknown = sorted(set(kwargs) - set(accepted))
    if unknown:
        raise EnvArgumentError(f"env_kwargs {unknown} are not arguments of {spec.gym_factory}; it accepts {accepted}.")
    config = {k: parameters[k].default for k in accepted if parameters[k].default is not inspect.Parameter.empty}
    config.update(image_size=image_size, **kwargs)
    config.pop("seed", None)
    return config


def make_torchrl_env(name: str, *, seed: int, image_size: int = 64, **kwargs: Any) -> EnvBase:
    """The TorchRL env of ``name`` (``pixels`` uint8 ``[3, H, W]``, plus ``success``/``crashed``)."""
    _, spec, task = _parse(name)
    factory = _load(spec.module, spec.torchrl_factory, spec.extra)
    args = (task,) if task else ()
    return factory(*args, seed=seed, image_size=image_size, **kwargs)


def make_behavior_policy(name: str, recipe: str, **kwargs: Any) -> BehaviorPolicy:
    """The scripted behaviour policy of ``recipe`` (``expert``, ``medium``, ``random``) for env ``name``."""
    if recipe not in RECIPES:
        raise ValueError(f"recipe={recipe!r}; expected one of {list(RECIPES)}.")
    _, spec, task = _parse(name)
    factory = _load(spec.policy_module, spec.policy_factory, spec.extra)
    args = (task,) if task else ()
    return factory(*args, recipe, **kwargs)


def source_scenes(benchmark: str, *, image_size: int = 64, **kwargs: Any) -> list[SourceScene]:
    """The out-of-domain, action-free source scenes of a benchmark (``metaworld``, ``highway``, ``crafter``,
    ``synthetic``); a scene's ``info["scene_set"]`` (default ``"default"``) groups opt-in sets such as controls."""
    if benchmark not in BENCHMARKS:
        raise ValueError(f"benchmark={benchmark!r}; expected one of {list(BENCHMARKS)}.")
    spec = BENCHMARKS[benchmark]
    return _load(spec.source_module, spec.source_factory, spec.extra)(image_size=image_size, **kwargs)
