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
