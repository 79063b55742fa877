"""Atomic writes and output directories: the file appears whole or not at all, and a bad
path is a clear error naming it."""

import os
import stat
from pathlib import Path

import numpy as np
import pytest

from endoservo.errors import EndoservoError
from endoservo.io import (
    atomic_write,
    ensure_output_dir,
    read_format_record,
    replace_dir,
    staging_dir,
    write_bytes_atomic,
    write_text_atomic,
)


def test_atomic_write_creates_parents_and_leaves_no_temporary(tmp_path):
    dest = tmp_path / "a" / "b" / "x.txt"
    write_text_atomic(dest, "hello")
    assert dest.read_text() == "hello"
    assert [p.name for p in dest.parent.iterdir()] == ["x.txt"]


def test_the_new_file_is_on_disk_before_it_replaces_the_old(tmp_path, monkeypatch):
    """fsync of the whole temporary file, then the rename: a power loss after the rename
    cannot leave an empty file where a good one was."""
    import endoservo.io as io

    events: list[tuple[str, int]] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        events.append(("fsync", os.fstat(fd).st_size))
        real_fsync(fd)

    def replace(src, dst) -> None:
        events.append(("replace", 0))
        real_replace(src, dst)

    monkeypatch.setattr(io.os, "fsync", fsync)
    monkeypatch.setattr(io.os, "replace", replace)
    write_text_atomic(tmp_path / "a.txt", "hello")
    assert events == [("fsync", 5), ("replace", 0)]


def test_a_failed_write_keeps_the_old_file(tmp_path):
    dest = tmp_path / "x.bin"
    write_bytes_atomic(dest, b"old")

    def fail(_path):
        raise RuntimeError("killed mid-write")

    with pytest.raises(RuntimeError):
        atomic_write(dest, fail)
    assert dest.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["x.bin"]


def test_a_path_under_a_file_is_a_clear_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(EndoservoError, match=r"cannot write .*is a file, not a directory"):
        write_text_atomic(blocker / "x.json", "{}")


def test_ensure_output_dir(tmp_path):
    assert ensure_output_dir(tmp_path / "new" / "dir").is_dir()
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(EndoservoError, match=r"--out='.*file' is an existing file"):
        ensure_output_dir(blocker)
    with pytest.raises(EndoservoError, match=r"--json=.* cannot be created or written to"):
        ensure_output_dir(blocker / "sub", "--json")
    assert [p.name for p in ensure_output_dir(tmp_path / "new" / "dir").iterdir()] == []


def test_replace_dir_leaves_nothing_of_the_old_directory(tmp_path):
    dest = tmp_path / "run"
    (dest / "sub").mkdir(parents=True)
    (dest / "stale.csv").write_text("old")
    (dest / "sub" / "stale.png").write_text("old")
    (dest / "results.json").write_text("old")
    new = staging_dir(tmp_path, ".run.")
    (new / "results.json").write_text("new")
    assert replace_dir(new, dest) == dest
    assert sorted(p.name for p in dest.iterdir()) == ["results.json"]
    assert (dest / "results.json").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no staging, no old copy
    fresh = staging_dir(tmp_path, ".other.")
    (fresh / "a.txt").write_text("a")
    replace_dir(fresh, tmp_path / "absent")  # a destination that does not exist yet
    assert (tmp_path / "absent" / "a.txt").read_text() == "a"


def test_replace_dir_that_fails_puts_the_old_directory_back(tmp_path):
    dest = tmp_path / "run"
    dest.mkdir()
    (dest / "results.json").write_text("old")
    with pytest.raises(FileNotFoundError):
        replace_dir(tmp_path / "never-made", dest)
    assert [p.name for p in dest.iterdir()] == ["results.json"]
    assert (dest / "results.json").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_atomic_write_takes_the_longest_file_name_the_filesystem_does(tmp_path):
    dest = tmp_path / ("r" * 250 + ".json")  # 255 characters: the usual limit
    write_text_atomic(dest, "{}")
    assert dest.read_text() == "{}" and [p.name for p in tmp_path.iterdir()] == [dest.name]


def test_replace_dir_that_cannot_move_the_old_one_aside_leaves_nothing(tmp_path, monkeypatch):
    import endoservo.io as iomod

    dest = tmp_path / "run"
    dest.mkdir()
    (dest / "results.json").write_text("old")
    new = staging_dir(tmp_path, ".run.")

    def refuse(src, dst):
        raise PermissionError("busy")

    monkeypatch.setattr(iomod.os, "rename", refuse)
    with pytest.raises(PermissionError):
        replace_dir(new, dest)
    assert (dest / "results.json").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == [new.name, "run"]  # no .run.old.*


def test_concurrent_replace_dir_onto_one_destination_all_succeed(tmp_path):
    """Two runs into the same --out at once: both publish, the last one wins whole."""
    import threading

    dest = tmp_path / "run"
    dest.mkdir()
    (dest / "results.json").write_text("old")
    for _ in range(20):
        n = 6
        stages = []
        for i in range(n):
            stage = staging_dir(tmp_path, ".run.")
            (stage / "results.json").write_text(str(i))
            (stage / f"only_{i}.csv").write_text(str(i))
            stages.append(stage)
        barrier = threading.Barrier(n)
        errors: list[BaseException] = []

        def publish(stage, barrier=barrier, errors=errors):
            barrier.wait()
            try:
                replace_dir(stage, dest)
            except BaseException as exc:  # collected for the assertion
                errors.append(exc)

        threads = [threading.Thread(target=publish, args=(s,)) for s in stages]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert errors == []
        winner = (dest / "results.json").read_text()
        assert sorted(p.name for p in dest.iterdir()) == ["only_" + winner + ".csv", "results.json"]
        assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # nothing left beside it


def test_read_json_accepts_a_bom_and_refuses_repeated_keys_and_directories(tmp_path):
    from endoservo.io import read_json

    bom = tmp_path / "bom.json"
    bom.write_bytes(b'\xef\xbb\xbf{"pid": {"kp": 0.3}}')
    assert read_json(bom, "loop config") == {"pid": {"kp": 0.3}}
    dup = tmp_path / "dup.json"
    dup.write_text('{"pid": {"kp": 0.3, "kp": 3.0}}')
    with pytest.raises(EndoservoError, match=r"dup\.json is corrupted.*'kp' appears twice"):
        read_json(dup, "loop config")
    with pytest.raises(EndoservoError, match="is a directory; expected the loop config"):
        read_json(tmp_path, "loop config")


def test_read_json_that_cannot_be_read_names_the_file(tmp_path, monkeypatch):
    from endoservo.io import read_json

    path = tmp_path / "meta.json"
    path.write_text("{}")

    def refuse(self):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(Path, "read_bytes", refuse)
    with pytest.raises(EndoservoError, match=r"meta.json cannot be read \(Permission denied\)"):
        read_json(path, "model metadata")


def test_json_writes_non_finite_numbers_as_null(tmp_path):
    import json

    from endoservo.io import write_json_atomic

    path = write_json_atomic(
        tmp_path / "r.json",
        {"rmse_deg": float("inf"), "rows": [1.5, float("nan"), (np.float64("-inf"), 2)]},
    )
    assert json.loads(path.read_text()) == {"rmse_deg": None, "rows": [1.5, None, [None, 2]]}
    assert "Infinity" not in path.read_text() and "NaN" not in path.read_text()


def test_written_files_and_staging_dirs_get_the_usual_mode(tmp_path):
    old = os.umask(0o022)
    try:
        f = write_text_atomic(tmp_path / "x.json", "{}")
        d = staging_dir(tmp_path, ".s.")
    finally:
        os.umask(old)
    assert stat.S_IMODE(f.stat().st_mode) == 0o644
    assert stat.S_IMODE(d.stat().st_mode) == 0o755


def test_read_format_record_refuses_another_format_or_version(tmp_path):
    p = tmp_path / "meta.json"
    p.write_text('{"format": "endoservo-index", "format_version": 2}')
    assert read_format_record(p, "endoservo-index", 2, "build it")["format_version"] == 2
    with pytest.raises(EndoservoError, match="is corrupted: not an endoservo-database file"):
        read_format_record(p, "endoservo-database", 2, "build it")
    with pytest.raises(EndoservoError, match="has format_version 2; this endoservo reads 3"):
        read_format_record(p, "endoservo-index", 3, "build it")


def test_a_long_multibyte_name_is_written_atomically(tmp_path) -> None:
    """The temporary name was cut to 64 characters, not bytes: 63 emoji (252 bytes, a
    valid name) gave a 270-byte temporary one, "File name too long"."""
    from endoservo.io import temp_prefix

    name = "\N{GRINNING FACE}" * 63
    assert len(os.fsencode(name)) == 252
    assert len(os.fsencode(temp_prefix(name, "old."))) <= 64 + 6
    write_text_atomic(tmp_path / name, "x")
    assert [p.name for p in tmp_path.iterdir()] == [name]


@pytest.mark.skipif(not os.path.isfile("/proc/self/status"), reason="Linux /proc")
def test_the_umask_is_read_without_being_set(monkeypatch) -> None:
    """Setting it to 0 and back gave other threads' new files mode 0666 for a moment."""
    from endoservo import io

    old = os.umask(0o027)
    try:
        monkeypatch.setattr(io.os, "umask", lambda mask: pytest.fail("umask was set"))
        assert io._umask() == 0o027
    finally:
        monkeypatch.undo()
        os.umask(old)


def test_write_image_atomic_stores_rgb_as_image_files_do(tmp_path) -> None:
    import cv2

    from endoservo.io import write_image_atomic

    rgb = np.zeros((8, 12, 3), np.uint8)
    rgb[..., 0] = 200  # pure red
    path = write_image_atomic(tmp_path / "red.PNG", rgb)  # the suffix in any case
    assert path == tmp_path / "red.PNG"
    stored = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)  # OpenCV reads BGR
    assert (
        stored.shape == (8, 12, 3) and (stored[..., 2] == 200).all() and not stored[..., :2].any()
    )
    grey = np.arange(96, dtype=np.uint8).reshape(8, 12)
    assert np.array_equal(cv2.imread(str(write_image_atomic(tmp_path / "g.png", grey)), 0), grey)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.png", "red.PNG"]  # no temporaries


def test_image_suffixes_are_checked_by_name() -> None:
    from endoservo.io import IMAGE_SUFFIXES, check_image_suffix, write_image_atomic

    assert check_image_suffix("a/b.JPeg", "--out") == ".jpeg" and ".jpeg" in IMAGE_SUFFIXES
    with pytest.raises(
        EndoservoError,
        match=r"^--out='x.gif' has an unsupported image type '.gif'; valid: .png, .jpg",
    ):
        check_image_suffix("x.gif", "--out")
    with pytest.raises(EndoservoError, match=r"^path='x' has an unsupported image type '\(none\)'"):
        write_image_atomic("x", np.zeros((4, 4), np.uint8))
