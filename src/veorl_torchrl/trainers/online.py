"""The online phase: episodes collected with the current actor between the world-model and behaviour updates.

The schedule gets ``online.rounds`` rounds after the offline phases (:func:`online_phases`): each is a world-model
phase of ``online.model_updates`` updates and a policy phase of ``online.policy_updates``. :class:`OnlineCollection`
runs when a round's first phase starts (the trainer's ``pre_stage``): it rolls ``online.episodes_per_round``
episodes in the run's env with the acting policy (TorchRL's ``env.rollout`` under the exploration the config
picks; in ``online.workers`` processes when there are several, :mod:`~veorl_torchrl.trainers.online_workers`),
writes each to ``<run_dir>/online/episodes/ep_<k>.npz`` (atomically, before any update reads it) and appends it to
the growing target buffer (:class:`~veorl_torchrl.data.online_buffer.GrowingTargetData`).

Exact resume: episode ``k`` is collected from the env seeded with ``seed + ONLINE_SEED_OFFSET + k``, its sampling
drawn from a torch generator seeded with the same number (so it does not depend on the number of workers), and a
resumed run re-appends the episode files it recorded (the count is in the checkpoint's records), so the buffer, the
episodes and the updates equal those of a run that went straight through. A round's collection is never cut by a
checkpoint: checkpoints fall at update boundaries, after it.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torchrl.envs import EnvBase, TransformedEnv
from tqdm.auto import tqdm

from veorl_torchrl.config import online_max_steps
from veorl_torchrl.data.dataset_dir import episode_path
from veorl_torchrl.data.episodes import read_episode, write_episode
from veorl_torchrl.data.online_buffer import GrowingTargetData
from veorl_torchrl.modules.acting_policy import STATE_KEY, VeoRLActingPolicy
from veorl_torchrl.trainers.online_workers import EpisodeWorkers, roll_episode
from veorl_torchrl.trainers.stages import Phase

__all__ = [
    "ONLINE_SEED_OFFSET",
    "OnlineCollection",
    "episode_from_rollout",
    "make_online_env",
    "online_collection",
    "online_phases",
]

ONLINE_SEED_OFFSET = 20_000
"""Online episode ``k`` of a run with seed ``s`` is collected in the env seeded with ``s + ONLINE_SEED_OFFSET + k``."""
RECORD = "online"


def online_phases(rounds: int, model_updates: int, policy_updates: int) -> tuple[list[Phase], list[int]]:
    """``(phases, starts)``: the phases of ``rounds`` online rounds (a phase of 0 updates is left out, but a
    round keeps at least one, so that it collects) and the index of each round's first phase among them."""
    phases, starts = [], []
    for _ in range(rounds):
        starts.append(len(phases))
        round_ = [Phase("world_model", model_updates), Phase("policy", policy_updates)]
        phases += [p for p in round_ if p.updates > 0] or [Phase("policy", 0)]
    return phases, starts


def episode_from_rollout(rollout) -> dict[str, np.ndarray]:
    """One episode of ``env.rollout`` with a :class:`VeoRLActingPolicy` (``[T]`` transitions) in the episode-file
    layout (``[T + 1]`` rows, :mod:`veorl_torchrl.data.episodes`): row 0 is the reset frame with no action or
    reward; row ``t + 1`` holds ``("next", "pixels")[t]``, the action taken at ``t`` (the policy's float, one-hot
    for discrete actions: its recurrent ``prev_action``) and ``("next", "reward")[t]``."""
    steps = rollout.shape[0]
    frames = torch.cat([rollout["pixels"], rollout["next", "pixels"][-1:]])
    actions = rollout["next", STATE_KEY, "prev_action"].float()
    rows = steps + 1
    action = torch.zeros(rows, actions.shape[-1])
    action[1:] = actions
    reward = torch.zeros(rows)
    reward[1:] = rollout["next", "reward"].reshape(steps).float()
    terminated = bool(rollout["next", "terminated"][-1].any())
    flags = np.zeros(rows, dtype=bool)
    is_first, is_last, is_terminal = flags.copy(), flags.copy(), flags.copy()
    is_first[0], is_last[-1], is_terminal[-1] = True, True, terminated
    episode = {
        "image": frames.permute(0, 2, 3, 1).contiguous().numpy(),
        "is_first": is_first,
        "action": action.numpy(),
        "reward": reward.numpy(),
        "discount": 1.0 - is_terminal.astype(np.float32),
        "is_last": is_last,
        "is_terminal": is_terminal,
    }
    if ("next", "success") in rollout.keys(include_nested=True):
        success = np.zeros(rows, dtype=np.float32)
        success[1:] = rollout["next", "success"].reshape(steps).float().numpy()
        episode["success"] = success
    return episode


class OnlineCollection:
    """Collects the online episodes of a run when each round starts, and restores them on resume.

    Args:
        make_env: ``make_env(seed) -> EnvBase`` of the online env (the run's ``env.*``), built once.
        policy: the acting policy (the run's world model and actor, with its exploration noise).
        data: the growing target data the episodes are appended to.
        folder: the folder of the online episodes (``<run_dir>/online``; the files go to its ``episodes/``).
        round_starts: the schedule's phase indices where a round starts (collection runs there).
        episodes_per_round, max_steps: episodes per round and steps per episode (None: the env's limit).
        seed: the run seed (episode ``k``'s env seed is ``seed + ONLINE_SEED_OFFSET + k``).
        exploration: ``"sample"`` (the actor's sample) or ``"noise"`` (its mode, plus the policy's ``noise``).
        evaluate: called before a round's collection when ``eval_interval_steps`` more env steps were collected
            since the last evaluation (the run's evaluation hook), or None.
        progress: None silences the line printed after each episode (printed with or without progress bars).
        workers: processes that roll a round's episodes in parallel (1: in this process; see
            :mod:`~veorl_torchrl.trainers.online_workers`). ``make_env`` must then be picklable. The episodes are
            the same for any number of workers: each depends only on the weights and its seed.
    """

    def __init__(
        self,
        make_env: Callable[[int], EnvBase],
        policy: VeoRLActingPolicy,
        data: GrowingTargetData,
        folder: str | Path,
        *,
        round_starts: list[int],
        episodes_per_round: int = 1,
        max_steps: int | None = None,
        seed: int = 0,
        exploration: str = "sample",
        evaluate: Callable[[], Any] | None = None,
        eval_interval_steps: int = 0,
        progress: bool | None = True,
        workers: int = 1,
    ) -> None:
        if exploration not in ("sample", "noise"):
            raise ValueError(f"OnlineCollection: exploration={exploration!r}; expected 'sample' or 'noise'.")
        self.make_env, self.policy, self.data, self.folder = make_env, policy, data, Path(folder)
        self.round_starts, self.episodes_per_round = set(round_starts), episodes_per_round
        self.max_steps, self.seed, self.exploration = max_steps, seed, exploration
        self.evaluate_fn, self.eval_interval_steps, self.progress = evaluate, eval_interval_steps, progress
        self.workers = workers
        self.trainer: Any = None
        self._env: EnvBase | None = None
        self._workers: EpisodeWorkers | None = None

    def register(self, trainer) -> None:
        self.trainer = trainer
        trainer.register_op("setup", self.restore)
        trainer.register_op("pre_stage", self.before_stage)
        trainer.register_op("shutdown", self.close)

    # ------------------------------------------------------------------ state (in the trainer's records)
    @property
    def state(self) -> dict[str, Any]:
        """``{"episodes", "env_steps", "returns", "successes", "lengths", "evaluated_at"}``, checkpointed."""
        return self.trainer.records.setdefault(
            RECORD, {"episodes": 0, "env_steps": 0, "returns": [], "successes": [], "lengths": [], "evaluated_at": 0}
        )

    def restore(self) -> None:
        """``setup`` op: re-append the episodes a resumed run had collected (in order); nothing on a fresh run."""
        for index in range(self.data.appended, self.state["episodes"]):
            self.data.append(read_episode(episode_path(self.folder, index)))

    # ------------------------------------------------------------------ collection
    def before_stage(self, phase: Phase) -> None:
        """``pre_stage`` op: at a round's first phase, evaluate if due (before the first round, and then every
        ``eval_interval_steps`` env steps), then collect the round's episodes."""
        if self.trainer.phase_index not in self.round_starts:
            return
        state = self.state
        # The round's episodes are those up to (round + 1) x episodes_per_round: a run resumed from a checkpoint
        # written mid-collection (a second Ctrl-C) collects the rest of the round, and does not evaluate again.
        goal = (sorted(self.round_starts).index(self.trainer.phase_index) + 1) * self.episodes_per_round
        started = state["episodes"] > goal - self.episodes_per_round
        # the first round starts with the offline agent's score (the curve's point at 0 env steps)
        since = state["env_steps"] - state["evaluated_at"]
        due = self.eval_interval_steps and (state["episodes"] == 0 or since >= self.eval_interval_steps)
        if due and not started and self.evaluate_fn is not None:
            self.evaluate_fn()
            state["evaluated_at"] = state["env_steps"]
        self.collect(max(0, goal - state["episodes"]))

    def collect_one(self) -> dict[str, Any]:
        """Collect, write and append the next episode; returns its ``{"length", "return", "success"}``."""
        return self.collect(1)[0]

    def collect(self, count: int) -> list[dict[str, Any]]:
        """Collect the next ``count`` episodes (in the workers when there are several), then write and append each
        in order; returns their ``{"length", "return", "success"}``."""
        state = self.state
        if count <= 0:  # nothing left of the round (no workers started for it)
            return []
        jobs = [
            (index, self.seed + ONLINE_SEED_OFFSET + index)
            for index in range(state["episodes"], state["episodes"] + count)
        ]
        if self.workers > 1:
            workers = self._episode_workers()
            try:
                rolled = workers.roll(jobs)
            except BaseException:
                self._workers = None  # the failed roll closed them: a later collection starts new ones
                raise
        else:
            env = self._online_env()
            rolled = []
            for _, env_seed in jobs:
                rollout = roll_episode(
                    env, self.policy, env_seed, exploration=self.exploration, max_steps=self.max_steps
                )
                rolled.append((episode_from_rollout(rollout), int(rollout.shape[0])))
        return [self._keep(index, episode, length) for (index, _), (episode, length) in zip(jobs, rolled, strict=True)]

    def _keep(self, index: int, episode: dict[str, np.ndarray], length: int) -> dict[str, Any]:
        """Write episode ``index`` (on disk before any update samples it), append it and record it."""
        state = self.state
        write_episode(episode_path(self.folder, index), episode)
        self.data.append(episode)
        ret = float(episode["reward"].sum())
        success = bool(episode["success"].max() > 0) if "success" in episode else None
        state["episodes"] = index + 1
        state["env_steps"] += length
        state["lengths"].append(length)
        state["returns"].append(ret)
        state["successes"].append(success)
        pbar = getattr(self.trainer, "_pbar_str", None)
        if pbar is not None:  # the training bar shows the online env steps and the last episode's return
            pbar.update({"env_steps": state["env_steps"], "ep_return": ret})
        if self.progress is not None:  # a line per episode, with or without progress bars (logs of a benchmark)
            tqdm.write(
                f"online episode {index + 1}: {length} steps, return {ret:.3g}"
                + (f", success {success}" if success is not None else "")
                + f" ({state['env_steps']} env steps in all)"
            )
        return {"length": length, "return": ret, "success": success}

    def _episode_workers(self) -> EpisodeWorkers:
        if self._workers is None:
            self._workers = EpisodeWorkers(
                self.workers,
                self.make_env,
                self.policy,
                build_seed=self.seed + ONLINE_SEED_OFFSET,
                exploration=self.exploration,
                max_steps=self.max_steps,
                to_episode=episode_from_rollout,
            )
        return self._workers

    def _online_env(self) -> EnvBase:
        if self._env is None:
            env = self.make_env(self.seed + ONLINE_SEED_OFFSET)
            self._env = TransformedEnv(env, self.policy.env_transforms())
        return self._env

    def close(self) -> None:
        """``shutdown`` op: close the online env and the workers."""
        if self._env is not None:
            self._env.close()
            self._env = None
        if self._workers is not None:
            self._workers.close()
            self._workers = None


def make_online_env(name: str, image_size: int, kwargs: dict[str, Any], seed: int) -> EnvBase:
    """The run's online env (module level, so that worker processes can unpickle it)."""
    from veorl_torchrl.envs.registry import make_torchrl_env

    return make_torchrl_env(name, seed=seed, image_size=image_size, **kwargs)


def online_collection(cfg, run, action_spec, *, evaluation=None, progress: bool = True) -> OnlineCollection | None:
    """The :class:`OnlineCollection` of a run's config (None unless ``online.enabled``): episodes of ``env.*``
    collected with the run's actor under ``online.exploration``; ``evaluation`` (the run's
    :class:`~veorl_torchrl.trainers.hooks.EvaluationHook`) runs every ``online.eval_interval_steps`` env steps and
    records the env steps in its summaries."""
    online = cfg.online
    if not online.enabled:
        return None
    noise = online.noise if online.exploration == "noise" else 0.0
    policy = VeoRLActingPolicy(run.world_model, run.actor, deterministic=False, action_spec=action_spec, noise=noise)
    collection = OnlineCollection(
        functools.partial(make_online_env, cfg.env.name, cfg.env.image_size, dict(cfg.env.kwargs)),
        policy,
        run.online_data,
        Path(cfg.run_dir) / "online",
        round_starts=run.online_round_starts,
        episodes_per_round=online.episodes_per_round,
        max_steps=online_max_steps(cfg),
        seed=cfg.seed,
        exploration=online.exploration,
        evaluate=evaluation.evaluate if evaluation is not None else None,
        eval_interval_steps=online.eval_interval_steps,
        progress=progress,
        workers=online.workers,
    )
    if evaluation is not None:
        evaluation.annotate = lambda: {"env_steps": collection.state["env_steps"]} if collection.trainer else {}
    return collection
