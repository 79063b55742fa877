"""The model cache of ``ensure_model``: shared-cache modes, a lost race, a corrupt entry."""

from __future__ import annotations

import json
import os
import shutil
import stat
from pathlib import Path

import pytest
import torch

import endoservo.experiments.presets as presets
from endoservo.errors import EndoservoError
from endoservo.experiments.presets import ensure_model, get_preset, model_dir

torch.set_num_threads(1)

QUICK = get_preset("quick")


@pytest.fixture(scope="module")
def raced(tmp_path_factory: pytest.TempPathFactory):
    """Train the quick model while "another process" puts the same model in place first.

    The rename into place fails as it does when the target exists (ENOTEMPTY); the
    other process's copy is what ``ensure_model`` must return.
    """
    root = tmp_path_factory.mktemp("cache")
    old_umask = os.umask(0o022)
    real_replace = os.replace
    staged: list[Path] = []

    target = model_dir(QUICK, root)

    def lose_the_race(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> None:
        if Path(dst) != target:  # every other rename (atomic file writes) as usual
            return real_replace(src, dst)
        staged.append(Path(src))
        shutil.copytree(src, dst)  # the other process's identical model lands first
        raise OSError(39, "Directory not empty")

    mp = pytest.MonkeyPatch()
    mp.setattr(presets.os, "replace", lose_the_race)
    try:
        est, target, built = ensure_model(QUICK, root, progress=False, jobs=1)
    finally:
        mp.undo()
        os.umask(old_umask)
    assert os.replace is real_replace and staged
    return root, est, target, built, staged


def test_a_lost_race_returns_the_model_already_in_place(raced) -> None:
    root, est, target, built, staged = raced
    assert built and target == model_dir(QUICK, root)
    assert len(staged) == 1 and not staged[0].exists()  # its own copy is cleaned up
    again, _, built_again = ensure_model(QUICK, root, progress=False)
    assert not built_again
    for a, b in zip(again.theta1_net.state_dict().values(),
                    est.theta1_net.state_dict().values(), strict=True):  # fmt: skip
        assert torch.equal(a, b)


def test_a_cached_model_records_the_preset_that_produced_it(raced) -> None:
    """A user given only --model DIR can read its grid, architecture and training."""
    _, _, target, _, _ = raced
    record = json.loads((target / "estimator.json").read_text())
    assert record["provenance"] == json.loads(json.dumps({"preset": presets.preset_summary(QUICK)}))
    assert record["provenance"]["preset"]["database"]["step_deg"] == 10.0


def test_cache_directories_follow_the_umask_not_mkdtemp(raced) -> None:
    root, _, target, _, _ = raced
    databases = [p for p in (root / "databases").iterdir() if p.is_dir()]
    assert databases
    for directory in (target, *databases):
        assert stat.S_IMODE(directory.stat().st_mode) == 0o755, directory


def test_a_corrupt_cached_model_names_the_directory_to_delete(raced, tmp_path: Path) -> None:
    _, _, target, _, _ = raced
    copy = model_dir(QUICK, tmp_path)
    shutil.copytree(target, copy)
    blob = bytearray((copy / "features.safetensors").read_bytes())
    blob[len(blob) // 2] ^= 0x01
    (copy / "features.safetensors").write_bytes(bytes(blob))
    with pytest.raises(EndoservoError, match=rf"cannot be loaded: .*; delete {copy}"):
        ensure_model(QUICK, tmp_path, progress=False)


def test_a_model_directory_without_its_record_is_replaced(raced, tmp_path: Path, monkeypatch):
    """An interrupted save leaves the directory without ``estimator.json``: the rename
    onto it failed (ENOTEMPTY) on every later run, which retrained and failed again."""
    root, est, target, _, _ = raced
    shutil.copytree(root / "databases", tmp_path / "databases")  # no database rebuild
    broken = model_dir(QUICK, tmp_path)
    shutil.copytree(target, broken)
    (broken / "estimator.json").unlink()
    (broken / "stale.txt").write_text("left by the interrupted save")
    monkeypatch.setattr(presets, "train_estimator", lambda *a, **k: est)  # no training
    _, where, built = ensure_model(QUICK, tmp_path, progress=False)
    assert built and where == broken and (broken / "estimator.json").is_file()
    assert not (broken / "stale.txt").exists()  # the whole directory was replaced
    assert [p.name for p in tmp_path.joinpath("models").iterdir()] == [broken.name]
    reloaded, _, built_again = ensure_model(QUICK, tmp_path, progress=False)
    assert not built_again
    for a, b in zip(reloaded.theta1_net.state_dict().values(),
                    est.theta1_net.state_dict().values(), strict=True):  # fmt: skip
        assert torch.equal(a, b)


def test_an_unwritable_model_cache_is_refused_before_the_database_and_training(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """It was checked only after the nets had been trained."""

    def never(*args: object, **kwargs: object) -> None:
        raise AssertionError("work started before the model cache was checked")

    monkeypatch.setattr(presets, "ensure_database", never)
    monkeypatch.setattr(presets, "train_estimator", never)
    (tmp_path / "models").write_text("a file where the models directory should be")
    with pytest.raises(EndoservoError, match=r"model cache directory=.*models.* is an existing"):
        ensure_model(get_preset("quick"), tmp_path)


def test_a_cached_model_saved_without_its_reference_distances_gets_them_once(raced) -> None:
    """A cache written before the record kept them: measured on the database, written back."""
    root, est, target, _, _ = raced
    meta = target / "estimator.json"
    record = json.loads(meta.read_text())
    assert record["reference_distances"] == list(est.reference_distances)
    del record["reference_distances"]
    meta.write_text(json.dumps(record))
    again, _, built = ensure_model(QUICK, root, progress=False)
    assert not built
    assert again.reference_distances == pytest.approx(est.reference_distances, rel=1e-9)
    rewritten = json.loads(meta.read_text())
    assert rewritten.pop("reference_distances") == list(again.reference_distances)
    assert rewritten == record  # nothing else in the record changed
