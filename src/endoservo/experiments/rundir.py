"""The run directory: what a run writes, where it is built and cached, and how it
replaces ``--out``.

A run is built in a directory of its own in the cache (:func:`staging_dir`), published to
its cache entry (:func:`publish`), and copied beside ``--out`` (:func:`stage_copy`) to be
renamed onto it (:func:`~endoservo.io.replace_dir`): ``--out`` holds a whole run or its
earlier content, never a mixture. Only a new or empty directory, or an earlier run's, is
ever replaced (:func:`check_run_out`, :func:`check_replaceable`), so that no file of the
user's is deleted.
"""

from __future__ import annotations

import fnmatch
import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np

from endoservo.errors import EndoservoError
from endoservo.io import (
    ensure_output_dir,
    replace_dir,
    staging_dir,
    temp_prefix,
    write_text_atomic,
)


def source_hash() -> str:
    """First 16 hex digits of the SHA-256 of the package's Python sources.

    Part of the run's cache key (and of ``config.json``): a cached run is reused only by
    the code that produced it. The trained models are keyed by their config alone, so a
    code change does not retrain them.
    """
    root = Path(__file__).resolve().parents[1]  # the endoservo package
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def write_timeseries_csv(path: Path, columns: dict[str, np.ndarray], every: int = 10) -> None:
    """Write ``columns`` (name -> (T,) array) as a CSV, atomically: every ``every``-th row,
    angles to 5 significant digits, ``t_s`` to the microsecond (5 digits would merge the
    ticks of a trial longer than 100 s)."""
    names = list(columns)
    data = np.column_stack([columns[n] for n in names])[::every]
    formats = ["{:.6f}" if n == "t_s" else "{:.5g}" for n in names]
    lines = [",".join(names)] + [
        ",".join(f.format(v) for f, v in zip(formats, row, strict=True)) for row in data
    ]
    write_text_atomic(path, "\n".join(lines) + "\n")


def bend_label(bend_deg: float) -> str:
    """A bend in file names: whole degrees as ``090``, others with their decimals
    (``090.5``), so that distinct bends never share a file."""
    if float(bend_deg).is_integer():
        return f"{bend_deg:03.0f}"
    return f"{bend_deg:05.6g}"


#: What a run writes into its directory (the last two: what early versions wrote too): a
#: directory holding anything else is not one.
RUN_FILES = ("config.json", "results.json", "report.md", "fig*.png", "strip_*.png",
             "timeseries_*.csv", "loop_bend_*.png", "sample_*.png")  # fmt: skip


def check_run_out(out: Path) -> Path:
    """Check that ``--out`` may be replaced by a run; create it if it is new.

    A run replaces the whole directory, so that no file of an earlier run (a bend or a
    background that this one does not have) is left beside the new results. Only a new
    or empty directory, or an earlier run's (a run ``config.json``, and nothing but the
    files a run writes, :data:`RUN_FILES`), may be replaced; anything else is refused
    before any work, so that no file of the user's is ever deleted.

    Returns
    -------
    Path
        ``out`` resolved (a symbolic link's target): the directory that is replaced.

    Raises
    ------
    EndoservoError
        If ``out`` is a file, is not writable, is a mount point or its parent is not
        writable (it could not be renamed), is or contains the current directory or the
        cache, or holds anything that is not a run's.
    """
    from .presets import cache_root  # lazily: the presets import torch

    ensure_output_dir(out)
    target = out.resolve()
    for kept, what in ((Path.cwd(), "the current directory"), (cache_root(), "the cache")):
        if kept.resolve().is_relative_to(target):
            raise EndoservoError(
                f"--out={str(out)!r} is (or contains) {what}, and a run replaces its --out; "
                "valid: a directory of its own, such as runs/default"
            )
    if os.path.ismount(target):
        raise EndoservoError(
            f"--out={str(out)!r} is a mount point, which a run cannot replace; valid: a "
            "directory inside it, such as its runs/default"
        )
    try:  # the new run is renamed in beside the old one
        shutil.rmtree(staging_dir(target.parent, temp_prefix(target.name)))
    except OSError as exc:
        raise EndoservoError(
            f"--out={str(out)!r}: its parent {target.parent} is not writable "
            f"({exc.strerror or exc}), and a run replaces --out there; valid: a directory "
            "in a writable one"
        ) from None
    check_replaceable(out, target)
    return target


def check_replaceable(out: Path, target: Path) -> None:
    """Raise unless ``target`` (``--out`` resolved) is absent, empty or an earlier run's.

    :func:`check_run_out` calls it before the work, and
    :func:`~endoservo.jobs.run_main_job` again just before it replaces the directory: a
    file the user put there during the run is kept, not deleted.
    """
    try:
        entries = sorted(p.name for p in target.iterdir())
    except FileNotFoundError:  # removed during the run: nothing to lose
        return
    if not entries:
        return
    try:
        previous = json.loads((target / "config.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        previous = None
    is_run = isinstance(previous, dict) and {"version", "preset", "loop"} <= set(previous)
    foreign = [
        e
        for e in entries
        if (target / e).is_dir() or not any(fnmatch.fnmatchcase(e, f) for f in RUN_FILES)
    ]
    if not is_run or foreign:
        named = ", ".join(foreign[:5]) + (" ..." if len(foreign) > 5 else "")
        raise EndoservoError(
            f"--out={str(out)!r} holds "
            + (f"files a run does not write ({named})" if foreign else "no run config.json")
            + ", and a run replaces the whole directory; valid: a new or empty directory, "
            "or an earlier run's"
        )


def stage_copy(target: Path, source: Path) -> Path:
    """A copy of the run directory ``source`` beside ``target``, for :func:`replace_dir`."""
    stage = staging_dir(target.parent, temp_prefix(target.name))
    try:
        shutil.copytree(source, stage, dirs_exist_ok=True)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return stage


def publish(work: Path, cached: Path) -> None:
    """Rename the finished run ``work`` to its cache directory ``cached``.

    An identical run that finished first has already published the same results; then
    ``work`` is discarded. A leftover without ``results.json`` (a run killed while it
    published) is replaced whole by :func:`~endoservo.io.replace_dir`, under its lock:
    it used to be deleted in place, so that a second identical run that had seen the same
    leftover could delete the first one's run file by file, just after it was published.
    """
    if cached.exists() and not (cached / "results.json").is_file():
        replace_dir(work, cached)
        return
    try:
        os.rename(work, cached)
    except OSError:
        if not (cached / "results.json").is_file():
            raise
        shutil.rmtree(work, ignore_errors=True)
