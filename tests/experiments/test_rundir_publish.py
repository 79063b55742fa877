"""``publish``: a finished run becomes the cache entry whole, or is discarded."""

from __future__ import annotations

from pathlib import Path

from endoservo.experiments import rundir
from endoservo.experiments.rundir import publish


def _run(path, tag: str):
    path.mkdir()
    (path / "results.json").write_text(f'{{"run": "{tag}"}}')
    (path / "report.md").write_text(tag)
    return path


def test_a_run_is_published_and_an_identical_later_one_discarded(tmp_path):
    cached = tmp_path / "abc"
    publish(_run(tmp_path / ".w1", "first"), cached)
    assert (cached / "report.md").read_text() == "first"
    publish(_run(tmp_path / ".w2", "second"), cached)  # the same results: the first stays
    assert (cached / "report.md").read_text() == "first"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["abc"]


def test_a_leftover_is_replaced_whole_never_deleted_in_place(tmp_path, monkeypatch):
    cached = tmp_path / "abc"
    cached.mkdir()
    (cached / "fig8.png").write_text("half a run")  # killed before its results.json
    deleted = []
    real_rmtree = rundir.shutil.rmtree

    def rmtree(path, *args, **kwargs):
        deleted.append(Path(path))
        real_rmtree(path, *args, **kwargs)

    monkeypatch.setattr(rundir.shutil, "rmtree", rmtree)
    publish(_run(tmp_path / ".w1", "new"), cached)
    assert sorted(p.name for p in cached.iterdir()) == ["report.md", "results.json"]
    # deleted only once moved aside: another process may be publishing onto that very path
    assert cached not in deleted and all(p.parent == tmp_path for p in deleted)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["abc"]  # no aside copy left
