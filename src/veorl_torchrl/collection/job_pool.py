"""Run numbered jobs in worker processes that each build their simulator once, with a progress bar.

``workers=1`` runs in the calling process (easy to debug, no pickling). Otherwise a ``spawn`` process pool
runs ``init(*init_args)`` once per worker (for example, make the env) and ``job(index)`` per job; results are
yielded as they finish. Simulators (MuJoCo's GL context, pygame) are not fork-safe, hence ``spawn``.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from tqdm.auto import tqdm

__all__ = ["run_jobs"]


def run_jobs(
    init: Callable[..., None],
    init_args: tuple[Any, ...],
    job: Callable[[int], Any],
    indices: Sequence[int],
    *,
    workers: int = 1,
    desc: str = "jobs",
    unit: str = "it",
    progress: bool = True,
    postfix: Callable[[Any], dict[str, Any]] | None = None,
) -> Iterator[tuple[int, Any]]:
    """Yield ``(index, job(index))`` for every index, in completion order.

    Args:
        init, init_args: module-level function (picklable) run once per worker before its first job.
        job: module-level function run per index in the worker.
        indices: the jobs.
        workers: number of processes (1: in-process).
        desc, unit, progress: the progress bar.
        postfix: maps a result to the progress bar's postfix (e.g. the running success rate).
    """
    if workers < 1:
        raise ValueError(f"workers={workers}; expected >= 1.")
    bar = tqdm(total=len(indices), desc=desc, unit=unit, disable=not progress, dynamic_ncols=True)
    try:
        if workers == 1 or len(indices) <= 1:
            init(*init_args)
            for index in indices:
                result = job(index)
                bar.update(1)
                if postfix is not None:
                    bar.set_postfix(postfix(result), refresh=False)
                yield index, result
            return
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(
            max_workers=min(workers, len(indices)), mp_context=context, initializer=init, initargs=init_args
        ) as pool:
            pending = {pool.submit(job, index): index for index in indices}
            try:
                while pending:
                    done, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for future in done:
                        index = pending.pop(future)
                        result = future.result()
                        bar.update(1)
                        if postfix is not None:
                            bar.set_postfix(postfix(result), refresh=False)
                        yield index, result
            except BaseException:
                for future in pending:
                    future.cancel()
                raise
    finally:
        bar.close()
