"""Online episodes rolled in worker processes, so that a round's episodes are collected in parallel.

Each worker is a spawned process holding its own env (``make_env(seed)`` with the acting policy's transforms) and
its own copy of the acting policy. Before a round the parent sends the policy's current weights; each episode is
then a job ``(index, env_seed)`` rolled by :func:`roll_episode`, the very function the in-process path uses. An
episode depends only on the weights and its seed (the env is reseeded and the torch generator is seeded per
episode), so the episodes, and every update after them, are the same whatever the number of workers.

TorchRL's ``ParallelEnv`` / ``MultiSyncCollector`` step the envs in lock-step batches: they cannot reseed each
worker per episode, and an episode that ends early keeps its worker stepping into the next one. Whole episodes per
job keep both properties: exact seeds, and no steps wasted or cut.
"""

from __future__ import annotations

import multiprocessing as mp
import traceback
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

__all__ = ["EpisodeWorkers", "roll_episode"]

_POLL_S = 1.0


def roll_episode(env: EnvBase, policy, env_seed: int, *, exploration: str, max_steps: int | None) -> Any:
    """One episode's ``env.rollout`` (``[T]`` transitions) with ``policy``: the env reseeded with ``env_seed``, the
    policy's sampling drawn from a torch generator seeded with it too (the caller's random state is left as it
    was), stopped at the episode's end or after ``max_steps`` steps."""
    kind = ExplorationType.RANDOM if exploration == "sample" else ExplorationType.DETERMINISTIC
    steps = max_steps if max_steps is not None else 10**9
    env.set_seed(env_seed)
    with torch.random.fork_rng(devices=[]), torch.no_grad(), set_exploration_type(kind):
        torch.manual_seed(env_seed)
        return env.rollout(steps, policy, break_when_any_done=True, auto_reset=True)


def _worker(conn, make_env, build_seed: int, policy, threads: int, exploration, max_steps, to_episode) -> None:
    """A worker's loop: ``("weights", state_dict)`` loads the policy's weights; ``("roll", index, seed)`` answers
    ``("episode", index, episode, length)``; ``None`` ends it. An exception is answered as
    ``("error", index, text)``."""
    torch.set_num_threads(threads)
    env = None
    index = None
    try:
        while (message := conn.recv()) is not None:
            if message[0] == "weights":
                policy.load_state_dict(message[1])
                continue
            _, index, seed = message
            if env is None:  # built as the in-process env is (the same construction seed), then reseeded per episode
                env = TransformedEnv(make_env(build_seed), policy.env_transforms())
            rollout = roll_episode(env, policy, seed, exploration=exploration, max_steps=max_steps)
            conn.send(("episode", index, to_episode(rollout), int(rollout.shape[0])))
            index = None
    except Exception:  # noqa: BLE001 - reported to the parent, which raises it with the episode's index
        conn.send(("error", index, traceback.format_exc()))
    finally:
        if env is not None:
            env.close()


class EpisodeWorkers:
    """``workers`` spawned processes that roll whole episodes with copies of ``policy``.

    Args:
        workers: the number of processes (each holds one env).
        make_env: ``make_env(seed) -> EnvBase``, picklable (a module-level function or a ``functools.partial``).
        build_seed: the seed each worker's env is built with (each episode reseeds it).
        policy: the acting policy; pickled once into each worker, its weights sent again at each :meth:`roll`.
        exploration, max_steps: as for :func:`roll_episode`.
        to_episode: ``to_episode(rollout) -> dict`` run in the worker (the episode-file layout), picklable.
    """

    def __init__(
        self,
        workers: int,
        make_env: Callable[[int], EnvBase],
        policy: torch.nn.Module,
        *,
        build_seed: int,
        exploration: str,
        max_steps: int | None,
        to_episode: Callable[[Any], dict[str, np.ndarray]],
    ) -> None:
        if workers < 1:
            raise ValueError(f"EpisodeWorkers: workers={workers}; expected >= 1.")
        self.policy = policy
        context = mp.get_context("spawn")  # fork would copy the parent's GL / MuJoCo contexts and threads
        self._conns, self._procs = [], []
        threads = torch.get_num_threads()
        for _ in range(workers):
            parent, child = context.Pipe()
            proc = context.Process(
                target=_worker,
                args=(child, make_env, build_seed, policy, threads, exploration, max_steps, to_episode),
                daemon=True,
            )
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)

    def roll(self, jobs: list[tuple[int, int]]) -> list[tuple[dict[str, np.ndarray], int]]:
        """``(episode, length)`` for each ``(index, env_seed)`` job, in the jobs' order, with the policy's current
        weights. Raises ``RuntimeError`` naming the episode when a worker fails or dies."""
        weights = {k: v.detach().cpu() for k, v in self.policy.state_dict().items()}
        for conn in self._conns:
            conn.send(("weights", weights))
        results: dict[int, tuple[dict[str, np.ndarray], int]] = {}
        pending = list(jobs)
        busy: dict[int, int] = {}  # worker -> episode index
        while pending or busy:
            for w in range(len(self._conns)):
                if w not in busy and pending:
                    index, seed = pending.pop(0)
                    self._conns[w].send(("roll", index, seed))
                    busy[w] = index
            for w, index in list(busy.items()):
                conn, proc = self._conns[w], self._procs[w]
                if conn.poll(_POLL_S if len(busy) == 1 else 0.05):
                    message = conn.recv()
                    if message[0] == "error":
                        self.close()
                        raise RuntimeError(f"online episode {index}: worker {w} failed:\n{message[2]}")
                    results[index] = (message[2], message[3])
                    del busy[w]
                elif not proc.is_alive():
                    self.close()
                    raise RuntimeError(
                        f"online episode {index}: worker {w} died (exit code {proc.exitcode}) before it answered; "
                        "the run resumes from its last checkpoint (this round's episodes are collected again)."
                    )
        return [results[index] for index, _ in jobs]

    def close(self) -> None:
        """End the workers (those that do not stop within 5 s are terminated)."""
        for conn in self._conns:
            try:
                conn.send(None)
            except (BrokenPipeError, OSError):
                pass
        for proc in self._procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=5)
        for conn in self._conns:
            conn.close()
        self._conns, self._procs = [], []
