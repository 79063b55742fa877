"""Worker processes for the embarrassingly parallel stages (training the four networks,
the Table II trials).

Workers are *spawned*, never forked: a fork taken after torch's thread pool or an EGL
context has started can deadlock or share GL state. A spawned worker re-imports the
calling script's ``__main__``, so a script that calls a parallel stage must do so under
``if __name__ == "__main__":`` (the ``endoservo`` command and ``python -m endoservo`` do).

Every parallel stage computes each task exactly as the serial loop would (same inputs,
seeds and thread counts, or a thread count that provably gives the same numbers), so the
results do not depend on the number of workers.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from endoservo.errors import EndoservoError

#: Environment variable that fixes the number of worker processes.
JOBS_ENV = "ENDOSERVO_JOBS"


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity), at least 1."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)  # pragma: no cover - macOS, Windows


def worker_count(threads_per_task: int, n_tasks: int) -> int:
    """How many tasks to run at once: ``$ENDOSERVO_JOBS``, else as many as the cores
    hold without oversubscribing them.

    Parameters
    ----------
    threads_per_task
        Threads each task uses; 0 means every core.
    n_tasks
        Number of tasks (the result is at most this).

    Returns
    -------
    int
        ``min(n_tasks, cores // threads_per_task)``, at least 1; or ``$ENDOSERVO_JOBS``
        (capped at ``n_tasks``) when it is set.

    Raises
    ------
    EndoservoError
        If ``$ENDOSERVO_JOBS`` is not an integer >= 1.
    """
    n = max(1, int(n_tasks))
    text = os.environ.get(JOBS_ENV, "").strip()
    if text:
        try:
            jobs = int(text)
        except ValueError:
            jobs = 0
        if jobs < 1:
            raise EndoservoError(f"{JOBS_ENV}={text!r} is not valid; valid: an integer >= 1")
        return min(jobs, n)
    cores = available_cores()
    per_task = threads_per_task if threads_per_task > 0 else cores
    return max(1, min(n, cores // per_task))


def spawn_pool(
    jobs: int, initializer: Callable[..., None] | None = None, initargs: tuple[Any, ...] = ()
) -> ProcessPoolExecutor:
    """A pool of ``jobs`` spawned worker processes, each set up by ``initializer``."""
    return ProcessPoolExecutor(
        jobs, mp_context=mp.get_context("spawn"), initializer=initializer, initargs=initargs
    )
