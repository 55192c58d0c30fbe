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

import atexit
import multiprocessing as mp
import signal
import time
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
    policy's sampling drawn from torch generators seeded with it too (the CPU one, and the CUDA ones when CUDA is in
    use; the caller's random state is left as it was), stopped at the episode's end or after ``max_steps`` steps."""
    kind = ExplorationType.RANDOM if exploration == "sample" else ExplorationType.DETERMINISTIC
    steps = max_steps if max_steps is not None else 10**9
    env.set_seed(env_seed)
    # The CUDA generators are forked (and seeded) too: a policy on the GPU samples from them, and leaving them
    # reseeded in the training process (one worker) but not with several would make the updates depend on the count.
    cuda = list(range(torch.cuda.device_count())) if torch.cuda.is_initialized() else []
    with torch.random.fork_rng(devices=cuda), torch.no_grad(), set_exploration_type(kind):
        torch.random.default_generator.manual_seed(env_seed)
        if cuda:
            torch.cuda.manual_seed_all(env_seed)
        return env.rollout(steps, policy, break_when_any_done=True, auto_reset=True)


def _worker(conn, make_env, build_seed: int, policy, threads: int, exploration, max_steps, to_episode) -> None:
    """A worker's loop: ``("weights", state_dict)`` loads the policy's weights; ``("roll", index, seed)`` answers
    ``("episode", index, episode, length)``; ``None`` (or the parent gone) ends it. An exception is answered as
    ``("error", index, text)``.

    Signals are the parent's to act on: Ctrl-C reaches the whole process group, so SIGINT is ignored (the parent
    stops the run at its next update boundary, then ends the workers); a SIGTERM to the group is ignored while an
    episode is rolled (the parent stops after the round; :meth:`EpisodeWorkers.close` kills a worker that does not
    end)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(threads)
    env = None
    index = None
    try:
        while True:
            try:
                message = conn.recv()
            except (EOFError, OSError):  # the parent is gone
                return
            if message is None:
                return
            if message[0] == "weights":
                policy.load_state_dict(message[1])
                continue
            _, index, seed = message
            term = signal.signal(signal.SIGTERM, signal.SIG_IGN)
            try:
                if env is None:  # built as the in-process env is (the same construction seed), reseeded per episode
                    env = TransformedEnv(make_env(build_seed), policy.env_transforms())
                rollout = roll_episode(env, policy, seed, exploration=exploration, max_steps=max_steps)
                episode = to_episode(rollout)
            finally:
                signal.signal(signal.SIGTERM, term)
            conn.send(("episode", index, episode, int(rollout.shape[0])))
            index = None
    except Exception:  # noqa: BLE001 - reported to the parent, which raises it with the episode's index
        try:
            conn.send(("error", index, traceback.format_exc()))
        except OSError:  # the parent is gone
            pass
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
        # closed at exit if no one did (before multiprocessing's own exit hook, whose SIGTERM a worker mid-episode
        # ignores, and whose join would then wait on it)
        atexit.register(self.close)

    def roll(self, jobs: list[tuple[int, int]]) -> list[tuple[dict[str, np.ndarray], int]]:
        """``(episode, length)`` for each ``(index, env_seed)`` job, in the jobs' order, with the policy's current
        weights. Raises ``RuntimeError`` naming the episode when a worker fails or dies; on any error (a
        ``KeyboardInterrupt`` too) the workers are closed first, so that none is left mid-episode."""
        if not self._procs:
            raise RuntimeError("EpisodeWorkers.roll: the workers are closed (a failure or close() ended them).")
        try:
            return self._roll(jobs)
        except BaseException:
            self.close()
            raise

    def _roll(self, jobs: list[tuple[int, int]]) -> list[tuple[dict[str, np.ndarray], int]]:
        weights = {k: v.detach().cpu() for k, v in self.policy.state_dict().items()}
        for w in range(len(self._conns)):
            self._send(w, ("weights", weights), None)
        results: dict[int, tuple[dict[str, np.ndarray], int]] = {}
        pending = list(jobs)
        busy: dict[int, int] = {}  # worker -> episode index
        while pending or busy:
            for w in range(len(self._conns)):
                if w not in busy and pending:
                    index, seed = pending.pop(0)
                    self._send(w, ("roll", index, seed), index)
                    busy[w] = index
            for w, index in list(busy.items()):
                conn, proc = self._conns[w], self._procs[w]
                if conn.poll(_POLL_S if len(busy) == 1 else 0.05):
                    try:
                        message = conn.recv()
                    except (EOFError, OSError):  # it died while answering
                        raise self._failure(w, index) from None
                    if message[0] == "error":
                        raise RuntimeError(f"online episode {index}: worker {w} failed:\n{message[2]}")
                    results[index] = (message[2], message[3])
                    del busy[w]
                elif not proc.is_alive():
                    raise self._failure(w, index)
        return [results[index] for index, _ in jobs]

    def _send(self, w: int, message: tuple, index: int | None) -> None:
        try:
            self._conns[w].send(message)
        except OSError as err:  # BrokenPipeError, ConnectionResetError: the worker is gone
            raise self._failure(w, index) from err

    def _failure(self, w: int, index: int | None) -> RuntimeError:
        """The error of worker ``w``, gone while on episode ``index`` (None: between episodes): its own report
        when it sent one, else its exit code."""
        what = f"online episode {index}" if index is not None else "online episodes"
        conn, proc = self._conns[w], self._procs[w]
        try:
            if conn.poll(0):
                message = conn.recv()
                if message[0] == "error":
                    return RuntimeError(f"{what}: worker {w} failed:\n{message[2]}")
        except (EOFError, OSError):
            pass
        proc.join(timeout=1)
        return RuntimeError(
            f"{what}: worker {w} died (exit code {proc.exitcode}) before it answered; the run resumes from its last "
            "checkpoint (this round's episodes are collected again)."
        )

    def close(self) -> None:
        """End the workers: each is asked to stop; one that has not within 5 s (e.g. mid-episode) is killed."""
        for conn in self._conns:
            try:
                conn.send(None)
            except OSError:  # BrokenPipeError, ConnectionResetError: already gone
                pass
        deadline = time.monotonic() + 5
        for proc in self._procs:
            proc.join(timeout=max(0.0, deadline - time.monotonic()))
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=5)
        for conn in self._conns:
            conn.close()
        self._conns, self._procs = [], []
        atexit.unregister(self.close)
