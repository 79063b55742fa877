"""endoservo.parallel: the worker count and the task runner, in-process and spawned."""

from __future__ import annotations

import os

import pytest
import torch

from endoservo import parallel
from endoservo.errors import EndoservoError
from endoservo.parallel import run_tasks, worker_count


def _task(context: int, x: int, *, emit) -> tuple[int, int, int]:
    """context + x, this worker's pid and torch thread count; emits x twice."""
    if x < 0:
        raise EndoservoError(f"x={x} is negative")
    if emit is not None:
        emit(("start", x))
        emit(("end", x))
    return context + x, os.getpid(), torch.get_num_threads()


@pytest.mark.parametrize("jobs", [1, 2])
def test_every_task_runs_once_with_the_context_and_its_events(jobs: int) -> None:
    results: dict[int, tuple[int, int, int]] = {}
    events: list[tuple[str, int]] = []
    run_tasks(_task, [(x,) for x in range(5)], context=100, jobs=jobs, worker_threads=1,
              on_event=events.append, on_done=results.__setitem__)  # fmt: skip
    assert {i: r[0] for i, r in results.items()} == {i: 100 + i for i in range(5)}
    assert sorted(events) == sorted([(k, x) for x in range(5) for k in ("start", "end")])
    pids = {r[1] for r in results.values()}
    if jobs == 1:  # in this process, which keeps its own thread count
        assert pids == {os.getpid()}
    else:  # in spawned workers with one torch thread each
        assert os.getpid() not in pids and 1 <= len(pids) <= 2
        assert {r[2] for r in results.values()} == {1}


def test_a_task_error_reaches_the_caller() -> None:
    with pytest.raises(EndoservoError, match="x=-1 is negative"):
        run_tasks(_task, [(1,), (-1,), (2,)], context=0, jobs=2)


def test_worker_count_fills_the_cores_without_oversubscribing(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv("ENDOSERVO_JOBS", raising=False)
    monkeypatch.setattr(parallel.os, "sched_getaffinity", lambda pid: set(range(8)))
    assert worker_count(1, 4) == 4  # capped at the number of tasks
    assert worker_count(1, 100) == 8
    assert worker_count(3, 100) == 2
    assert worker_count(0, 100) == 1  # each task uses every core
    monkeypatch.setenv("ENDOSERVO_JOBS", "3")
    assert worker_count(1, 100) == 3 and worker_count(1, 2) == 2
    for bad in ("0", "two", "-1"):
        monkeypatch.setenv("ENDOSERVO_JOBS", bad)
        with pytest.raises(EndoservoError, match=f"ENDOSERVO_JOBS='{bad}' is not valid"):
            worker_count(1, 4)


def test_a_bad_jobs_variable_fails_before_any_work(tmp_path, monkeypatch) -> None:
    """`run` checks $ENDOSERVO_JOBS first: here before it would find that the model
    directory it is pointed at has no model."""
    from typer.testing import CliRunner

    from endoservo.cli import app

    monkeypatch.setenv("ENDOSERVO_JOBS", "many")
    for args in (["run", "--preset", "quick", "--out", str(tmp_path / "run")],
                 ["evaluate", "pose", "--model", str(tmp_path / "none")]):  # fmt: skip
        with pytest.raises(EndoservoError, match="ENDOSERVO_JOBS='many' is not valid"):
            CliRunner().invoke(app, args, catch_exceptions=False)
    assert not (tmp_path / "run").exists()


def test_torch_threads_sets_the_count_for_the_block_and_restores_it() -> None:
    before = torch.get_num_threads()
    target = 1 if before != 1 else 2
    with parallel.torch_threads(target):
        assert torch.get_num_threads() == target
    assert torch.get_num_threads() == before
    with pytest.raises(RuntimeError), parallel.torch_threads(target):
        raise RuntimeError("restored on the way out too")
    assert torch.get_num_threads() == before
    with parallel.torch_threads(0):  # 0 leaves torch's setting alone
        assert torch.get_num_threads() == before


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"jobs": "2"}, r"jobs='2' is not an integer"),
    ({"jobs": 0}, r"jobs=0 is out of range"),
    ({"worker_threads": -1}, r"worker_threads=-1 is out of range"),
])  # fmt: skip
def test_run_tasks_names_a_bad_job_count(kwargs, match):
    with pytest.raises(EndoservoError, match=match):
        run_tasks(lambda context, emit=None: None, [()], **kwargs)


# A script that runs two long tasks in spawned workers under the CLI's SIGTERM handler;
# each task writes its worker's pid to DIR before it sleeps.
_LONG_RUN = """
import os, signal, sys, time
from pathlib import Path
from endoservo.cli import _exit_on_sigterm
from endoservo.parallel import run_tasks

def task(directory, k, *, emit):
    Path(directory, f"worker{k}.pid").write_text(str(os.getpid()))
    time.sleep(60)

if __name__ == "__main__":
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    try:
        run_tasks(task, [(0,), (1,)], context=sys.argv[1], jobs=2)
    finally:
        Path(sys.argv[1], "cleanup-ran").write_text("yes")
"""


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie nobody has reaped yet counts as ended)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


def _start_long_run(tmp_path):
    import subprocess
    import sys
    import time

    script = tmp_path / "long_run.py"
    script.write_text(_LONG_RUN)
    proc = subprocess.Popen([sys.executable, str(script), str(tmp_path)])
    pid_files = [tmp_path / f"worker{k}.pid" for k in (0, 1)]
    deadline = time.monotonic() + 60.0
    while not all(p.is_file() and p.read_text() for p in pid_files):
        assert proc.poll() is None and time.monotonic() < deadline, "workers never started"
        time.sleep(0.1)
    return proc, [int(p.read_text()) for p in pid_files]


def _wait_until_ended(pids: list[int], timeout_s: float) -> list[int]:
    import time

    deadline = time.monotonic() + timeout_s
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    return [p for p in pids if _alive(p)]


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="reads /proc")
def test_sigterm_stops_the_workers_and_runs_the_cleanups(tmp_path) -> None:
    """The workers were left waiting forever (re-parented to init), and no cleanup ran."""
    import signal

    proc, workers = _start_long_run(tmp_path)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 128 + signal.SIGTERM  # not after the 60 s tasks
    assert (tmp_path / "cleanup-ran").read_text() == "yes"
    assert _wait_until_ended(workers, 10.0) == []


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="reads /proc")
def test_workers_end_when_their_parent_is_killed(tmp_path) -> None:
    """SIGKILL runs no cleanup at all: each worker notices that its parent is gone."""
    import signal

    proc, workers = _start_long_run(tmp_path)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert _wait_until_ended(workers, 10 * parallel.PARENT_POLL_S + 5.0) == []
