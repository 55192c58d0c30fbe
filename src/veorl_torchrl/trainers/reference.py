"""Reference lines: scripted policies evaluated on exactly the episodes a training run's evaluation sees.

``veorl reference policy=zero|random <train overrides>`` composes the same config as ``veorl train``, builds the
run's evaluation env (:func:`~veorl_torchrl.trainers.run.eval_env_factory`: seeded with ``seed +
EVAL_SEED_OFFSET``) and evaluates with the run's own evaluation (:func:`~veorl_torchrl.trainers.run.evaluation_hook`:
``eval.episodes`` episodes of at most ``eval.max_steps`` steps). It reads no dataset and builds no model; the
overrides that only concern the model, the algorithm or the data are accepted and have no effect.

* ``zero``: the zero action of a box action space (for one-hot or categorical actions, the env's no-op action,
  where the env defines one: Crafter's ``noop``);
* ``random``: actions drawn uniformly within the action bounds (a generator seeded with ``seed +
  EVAL_SEED_OFFSET``).

``<run_dir>/metrics.json`` has the layout of a finished training run (status ``finished``, ``final_eval``,
``final_eval_episodes``, one evaluation at 0 policy updates) plus ``reference``, so that the benchmark aggregate
reads a reference run as one more algorithm.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.data import Bounded, Categorical, OneHot
from torchrl.envs import Compose

from veorl_torchrl.config import ConfigError, to_train_config
from veorl_torchrl.envs.registry import benchmark_of, env_config
from veorl_torchrl.trainers.report import write_metrics
from veorl_torchrl.trainers.run import (
    CHECKPOINT,
    EVAL_SEED_OFFSET,
    check_video_support,
    eval_env_factory,
    evaluate_once,
    evaluation_hook,
    evaluation_records,
)

__all__ = ["POLICIES", "ScriptedPolicy", "check_policy", "evaluate_reference", "noop_action"]

POLICIES = ("zero", "random")
"""The scripted reference policies of ``veorl reference policy=...``."""


def check_policy(kind: str | None) -> None:
    """Refuse a policy name that is not one of :data:`POLICIES` (ConfigError naming them)."""
    if kind not in POLICIES:
        raise ConfigError(f"policy={kind!r}; expected one of {', '.join(POLICIES)} (e.g. veorl reference policy=zero).")


def noop_action(env_name: str) -> int | None:
    """The index of the env's no-op action among its discrete actions, or None when it defines none."""
    if benchmark_of(env_name) == "crafter":
        from veorl_torchrl.envs.crafter import CRAFTER_ACTIONS

        return CRAFTER_ACTIONS.index("noop")
    return None


class ScriptedPolicy:
    """A TensorDict policy (``td -> td`` writing ``action``) that ignores its observations.

    Args:
        kind: ``zero`` or ``random`` (see the module docstring).
        action_spec: the env's action spec: ``Bounded`` (box), ``OneHot`` or ``Categorical``.
        seed: the seed of the ``random`` policy's generator.
        noop: the no-op action's index, for ``zero`` with discrete actions (:func:`noop_action`).
        env_name: named in error messages.

    Raises:
        ConfigError: an unknown ``kind``; ``zero`` with discrete actions and no ``noop``, or with box bounds
            that exclude 0; ``random`` with an unbounded box.
    """

    model_reward = None  # no world model: evaluation records no model return

    def __init__(
        self, kind: str, action_spec, *, seed: int = 0, noop: int | None = None, env_name: str = "the env"
    ) -> None:
        check_policy(kind)
        self.kind, self.spec = kind, action_spec
        self.discrete = isinstance(action_spec, (OneHot, Categorical))
        self.generator = torch.Generator().manual_seed(int(seed))
        self.noop = noop
        if self.discrete and kind == "zero" and noop is None:
            raise ConfigError(
                f"policy=zero: {env_name} has discrete actions and defines no no-op action, so there is no zero "
                "action; use policy=random for its reference line."
            )
        if not self.discrete and not isinstance(action_spec, Bounded) and kind == "random":
            raise ConfigError(
                f"policy=random: {env_name} has unbounded actions ({type(action_spec).__name__}), with no uniform "
                "distribution over them; use policy=zero."
            )
        if not self.discrete and kind == "zero" and isinstance(action_spec, Bounded):
            low, high = action_spec.space.low, action_spec.space.high
            if bool((low > 0).any() or (high < 0).any()):
                raise ConfigError(
                    f"policy=zero: the action bounds of {env_name} ([{low.tolist()}, {high.tolist()}]) exclude the "
                    "zero action; use policy=random."
                )

    def env_transforms(self) -> Compose:
        """No transforms: the policy keeps no state (what :class:`~veorl_torchrl.trainers.hooks.EvaluationHook`
        puts in front of the env)."""
        return Compose()

    def _index(self) -> torch.Tensor:
        if self.kind == "zero":
            return torch.tensor(self.noop)
        return torch.randint(int(self.spec.space.n), (), generator=self.generator)

    def action(self) -> torch.Tensor:
        spec = self.spec
        if isinstance(spec, OneHot):
            return torch.nn.functional.one_hot(self._index(), int(spec.space.n)).to(spec.dtype).reshape(spec.shape)
        if isinstance(spec, Categorical):
            return self._index().to(spec.dtype).reshape(spec.shape)
        if self.kind == "zero":
            return torch.zeros(spec.shape, dtype=spec.dtype, device=spec.device)
        low, high = spec.space.low, spec.space.high
        draw = torch.rand(spec.shape, generator=self.generator, dtype=torch.float64)
        return (low.double() + (high.double() - low.double()) * draw).to(spec.dtype).to(spec.device)

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        td.set("action", self.action())
        return td


def evaluate_reference(cfg: DictConfig | dict, policy: str, *, progress: bool | None = None) -> dict[str, Any]:
    """Evaluate the scripted ``policy`` (``zero`` or ``random``) as a run of ``cfg`` would be evaluated and write
    ``<run_dir>/config.yaml``, ``metrics.json`` (and the first ``eval.record`` episodes' video); returns the metrics.

    Raises:
        ConfigError: an unknown policy, or one the env's actions do not allow (:class:`ScriptedPolicy`).
        FileExistsError: ``run_dir`` holds a training run's checkpoint.
    """
    started = time.perf_counter()
    cfg = to_train_config(cfg)
    check_policy(policy)
    env_config(cfg.env.name, image_size=cfg.env.image_size, **cfg.env.kwargs)  # unknown env or kwargs: fails here
    check_video_support(cfg, imagined=False)
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    make_env = eval_env_factory(cfg)
    env = make_env()
    try:
        action_spec = env.action_spec.clone()
    finally:
        env.close()
    seed = cfg.seed + EVAL_SEED_OFFSET
    scripted = ScriptedPolicy(
        policy, action_spec, seed=seed, noop=noop_action(cfg.env.name), env_name=f"env.name={cfg.env.name!r}"
    )
    run_dir = Path(cfg.run_dir)
    if (run_dir / CHECKPOINT).exists():  # e.g. the default run_dir, runs/<env>/seed<k>, of a training run
        raise FileExistsError(
            f"run_dir={str(run_dir)!r} holds a training run ({CHECKPOINT}); give the reference a run_dir of its own."
        )
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg))
    hook = evaluation_hook(cfg, make_env, scripted, video_dir=run_dir / "videos", progress=progress)
    final = evaluate_once(hook, stage_updates={}, update=0)
    metrics = {
        "status": "finished",
        "reference": policy,
        "env": cfg.env.name,
        "seed": cfg.seed,
        "updates": 0,
        "stage_updates": {},
        **evaluation_records(final, [final]),
        "notes": [f"reference policy {policy!r}: no training; evaluated on the evaluation episodes of seed {cfg.seed}"],
        "train_time_s": 0.0,
        "wall_time_s": time.perf_counter() - started,
        "files": {"config": "config.yaml"},
    }
    write_metrics(run_dir / "metrics.json", metrics)
    return metrics
