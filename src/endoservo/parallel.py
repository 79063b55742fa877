"""Worker processes for the embarrassingly parallel stages (training the four networks,
the Fig. 7 evaluations, the Table II trials).

:func:`run_tasks` runs ``fn(context, *task, emit=...)`` for every task, in this process
(``jobs=1``) or in ``jobs`` spawned workers that receive ``context`` once; ``emit`` sends
progress events back to the caller either way.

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
import queue
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import ExitStack, contextmanager
from typing import Any

from endoservo.errors import EndoservoError, check_int

#: Environment variable that fixes the number of worker processes.
JOBS_ENV = "ENDOSERVO_JOBS"


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity), at least 1."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)  # pragma: no cover - macOS, Windows


def jobs_from_env() -> int | None:
    """``$ENDOSERVO_JOBS`` as an integer, None when it is unset or empty.

    Commands call it first, so that a bad value fails before any work.

    Raises
    ------
    EndoservoError
        If it is set to anything but an integer >= 1.
    """
    text = os.environ.get(JOBS_ENV, "").strip()
    if not text:
        return None
    try:
        jobs = int(text)
    except ValueError:
        jobs = 0
    if jobs < 1:
        raise EndoservoError(f"{JOBS_ENV}={text!r} is not valid; valid: an integer >= 1")
    return jobs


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
    jobs = jobs_from_env()
    if jobs is not None:
        return min(jobs, n)
    cores = available_cores()
    per_task = threads_per_task if threads_per_task > 0 else cores
    return max(1, min(n, cores // per_task))


#: torch threads of the pose estimator inside a closed loop. On the 2-core target two
#: threads give a lower median estimate but stall: the first forward pass after a capture
#: sometimes takes 10-20 ms (likely an OpenMP barrier waiting for the second core, which
#: the renderer's and OpenCV's threads share). The estimate p99 is 16-19 ms on two
#: threads against 9-10 ms on one, the p50 5.3-5.6 against 6.0-6.4 ms (``bench loop``,
#: alternated in one process). One thread costs 3-7 % of the loop's real-time factor for
#: half the latency tail, and it is what the Table II workers use, so ``experiment`` and
#: ``bench loop`` run the loop that ``run`` does. The default preset's features are
#: bit-identical on one thread or two; the paper preset's larger net differs by about
#: 6e-8 (torch sums its larger layers in another order on more threads).
LOOP_TORCH_THREADS: int = 1


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block with torch on ``n`` CPU threads, and restore the setting after it.

    ``n = 0`` leaves torch's setting alone. torch is imported only when it is changed.
    """
    if n <= 0:
        yield
        return
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def spawn_pool(
    jobs: int, initializer: Callable[..., None] | None = None, initargs: tuple[Any, ...] = ()
) -> ProcessPoolExecutor:
    """A pool of ``jobs`` spawned worker processes, each set up by ``initializer``."""
    return ProcessPoolExecutor(
        jobs, mp_context=mp.get_context("spawn"), initializer=initializer, initargs=initargs
    )


#: What :func:`run_tasks` gave a worker process (set once per worker by :func:`_init`).
_WORKER_STATE: dict[str, Any] = {}


#: How often a worker checks that the process that started it is still alive (s).
PARENT_POLL_S = 0.5


def _exit_with_parent(parent_pid: int) -> None:
    """End this worker once its parent is gone (killed, or ended without shutting the
    pool down): it would otherwise wait forever on its call queue, holding the context."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="endoservo-parent-watch", daemon=True).start()


def _init(context: Any, threads: int, parent_pid: int) -> None:
    _exit_with_parent(parent_pid)
    if threads > 0:
        import torch

        torch.set_num_threads(threads)
    _WORKER_STATE["context"] = context


def _call(fn: Callable[..., Any], task: tuple[Any, ...], events: Any) -> Any:
    emit = None if events is None else events.put
    return fn(_WORKER_STATE["context"], *task, emit=emit)


def _drain(events: Any, on_event: Callable[[Any], None] | None) -> None:
    if events is None or on_event is None:
        return
    while True:
        try:
            on_event(events.get_nowait())
        except queue.Empty:
            return


def run_tasks(
    fn: Callable[..., Any],
    tasks: Sequence[tuple[Any, ...]],
    *,
    context: Any = None,
    jobs: int = 1,
    worker_threads: int = 0,
    on_event: Callable[[Any], None] | None = None,
    on_done: Callable[[int, Any], None] | None = None,
) -> None:
    """Run ``fn(context, *task, emit=emit)`` for every task.

    Parameters
    ----------
    fn
        A module-level function (workers import it by name). ``emit`` is a callable that
        sends one progress event to ``on_event`` (None when there is no ``on_event``).
    tasks
        The arguments of each call, after ``context``.
    context
        What every call shares (the database, the estimator); sent to each worker once.
    jobs
        1: every call runs here, in order (so does a single task). More: in that many
        spawned workers (at most one per task), in any order.
    worker_threads
        torch threads of each worker (0: torch's default); this process keeps its own.
    on_event
        Called here with each event a task emitted.
    on_done
        Called here with ``(task index, result)`` as each task finishes, so that the
        caller keeps only what it needs of each result.

    Raises
    ------
    Exception
        The first error of a task, after the tasks already running have finished (the
        ones not started are cancelled).
    """
    check_int("jobs", jobs, 1)
    check_int("worker_threads", worker_threads, 0)
    done_cb = on_done or (lambda i, result: None)
    if jobs <= 1 or len(tasks) <= 1:
        for i, task in enumerate(tasks):
            done_cb(i, fn(context, *task, emit=on_event))
        return
    with ExitStack() as stack:
        events = None
        if on_event is not None:
            events = stack.enter_context(mp.get_context("spawn").Manager()).Queue()
        pool = stack.enter_context(
            spawn_pool(min(jobs, len(tasks)), _init, (context, worker_threads, os.getpid()))
        )
        futures = {pool.submit(_call, fn, task, events): i for i, task in enumerate(tasks)}
        pending = set(futures)
        try:
            while pending:
                finished, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                _drain(events, on_event)
                for future in finished:
                    done_cb(futures[future], future.result())
        except BaseException as exc:
            if not isinstance(exc, Exception):
                # Ctrl-C or SIGTERM (SystemExit, endoservo.cli): stop the running tasks
                # too, instead of waiting minutes for them (the pool keeps its workers in
                # a private attribute; without it they end with this process)
                workers = getattr(pool, "_processes", None) or {}
                for proc in list(workers.values()):
                    proc.terminate()
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        _drain(events, on_event)
