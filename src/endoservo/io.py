"""Atomic file writes, output directories and format-checked JSON reads.

A write goes to a temporary file in the target directory and is then renamed over the
target, so that a killed process never leaves a half-written file that a later run
would trust. A path that cannot be written (under a file, on a read-only or missing
mount) is a user mistake: it raises :class:`~endoservo.errors.EndoservoError` naming the
path, and :func:`ensure_output_dir` lets a command check its output directory before it
starts any long computation.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from endoservo.errors import EndoservoError


def _umask() -> int:
    """The process's umask, read without changing it where Linux reports it (setting it
    to 0 and back would, for that moment, give other threads' new files mode 0666)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0)  # pragma: no cover - macOS, or a Linux before 4.7
    os.umask(mask)
    return mask


def temp_prefix(name: str, tag: str = "") -> str:
    """``.<name>.<tag>`` with ``name`` cut to 64 bytes: a temporary name built on it fits
    wherever ``name`` does (255 bytes; cut by characters, 63 emoji were 252 bytes)."""
    cut = name
    while len(os.fsencode(cut)) > 64:
        cut = cut[:-1]
    return f".{cut}.{tag}"


def atomic_write(path: str | os.PathLike[str], write: Callable[[Path], None]) -> Path:
    """Write a file atomically.

    Parameters
    ----------
    path
        The final destination. Its parent directory is created if needed.
    write
        Called with a temporary path in the same directory; it must write the whole
        file there. The temporary file is flushed to disk (fsync) and renamed onto
        ``path`` only if ``write`` returns normally, so that after a crash or a power
        loss ``path`` holds the old file or the whole new one, never an empty one.

    Returns
    -------
    Path
        The destination path.
    """
    dest = Path(path)
    if dest.is_dir():
        raise EndoservoError(f"cannot write {dest}: it is a directory; valid: a file path")
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(
            prefix=temp_prefix(dest.name), suffix=".tmp", dir=dest.parent
        )
    except FileExistsError:
        raise EndoservoError(
            f"cannot write {dest}: a part of {dest.parent} is a file, not a directory"
        ) from None
    except OSError as exc:
        raise EndoservoError(
            f"cannot write {dest}: {exc.strerror or exc}; valid: a path in a writable directory"
        ) from None
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp creates 0600; give the usual mode
        with open(tmp, "rb+") as fh:  # the data on disk before the rename that exposes it
            os.fsync(fh.fileno())
        os.replace(tmp, dest)
    except IsADirectoryError:  # made a directory since the check above
        tmp.unlink(missing_ok=True)
        raise EndoservoError(
            f"cannot write {dest}: it is a directory; valid: a file path"
        ) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return dest


def staging_dir(parent: str | os.PathLike[str], prefix: str) -> Path:
    """A new empty directory in ``parent`` to build a result in before renaming it into place.

    ``tempfile.mkdtemp`` creates it 0700, and a rename keeps that; this gives it the
    usual mode (0777 less the umask), so a cache shared between users stays readable.
    """
    tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    os.chmod(tmp, 0o777 & ~_umask())
    return tmp


def replace_dir(staging: str | os.PathLike[str], dest: str | os.PathLike[str]) -> Path:
    """Move the finished directory ``staging`` onto ``dest``, replacing what was there.

    ``staging`` must be on the same filesystem as ``dest`` (make it with
    :func:`staging_dir` in ``dest``'s parent). The old ``dest`` is first renamed aside and
    deleted only once the new one is in place, so ``dest`` holds either the old directory
    or the new one, never a mixture, and no file of the old one survives in the new.
    (Between the two renames ``dest`` is briefly absent.) Concurrent calls onto the same
    ``dest`` are serialised by an exclusive lock on its parent directory, so two runs into
    one directory both succeed and the one that finishes last wins.

    Returns
    -------
    Path
        ``dest``.
    """
    src, target = Path(staging), Path(dest)
    with _locked(target.parent):
        old = None
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=temp_prefix(target.name, "old."), dir=target.parent))
            try:
                os.rename(target, old / target.name)  # a rename within the parent: no copy
            except BaseException:
                old.rmdir()
                raise
        try:
            os.rename(src, target)
        except BaseException:
            if old is not None:  # put the old directory back
                os.rename(old / target.name, target)
                shutil.rmtree(old, ignore_errors=True)
            raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return target


@contextlib.contextmanager
def _locked(directory: Path) -> Iterator[None]:
    """Hold an exclusive advisory lock (``flock``) on ``directory`` while the block runs."""
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def ensure_output_dir(path: str | os.PathLike[str], option: str = "--out") -> Path:
    """Create the output directory ``path`` if needed and check that it is writable.

    Commands call this before any long computation, so that a bad ``--out`` fails at once
    with a clear message instead of as a traceback after the work is done.

    Parameters
    ----------
    path
        The directory.
    option
        How the user gave it, for the message (``"--out"``).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    EndoservoError
        If it is an existing file, or cannot be created or written to.
    """
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except FileExistsError:
        raise EndoservoError(
            f"{option}={str(out)!r} is an existing file; valid: a directory"
        ) from None
    except OSError as exc:
        raise EndoservoError(
            f"{option}={str(out)!r} cannot be created or written to ({exc.strerror or exc}); "
            "valid: a writable directory"
        ) from None
    return out


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"))


def _finite_or_null(obj: Any) -> Any:
    """``obj`` with every non-finite float (NaN, ±inf) replaced by None (JSON null)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite_or_null(v) for v in obj]
    return obj


def write_json_atomic(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` as indented JSON to ``path`` atomically.

    A non-finite float (NaN, ±inf) is written as null: JSON has no such numbers, and
    Python's ``NaN`` / ``Infinity`` tokens are not valid JSON for other readers.
    """
    text = json.dumps(_finite_or_null(obj), indent=2, sort_keys=False, allow_nan=False)
    return write_text_atomic(path, text + "\n")


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    return atomic_write(path, lambda p: p.write_bytes(data))


#: Image file types :func:`write_image_atomic` writes (OpenCV encodes by the suffix).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def check_image_suffix(path: str | os.PathLike[str], name: str) -> str:
    """The lower-case suffix of the image path ``path`` (the parameter ``name``), checked
    against :data:`IMAGE_SUFFIXES`."""
    suffix = Path(path).suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        raise EndoservoError(
            f"{name}={str(path)!r} has an unsupported image type {suffix or '(none)'!r}; "
            f"valid: {', '.join(IMAGE_SUFFIXES)}"
        )
    return suffix


def write_image_atomic(path: str | os.PathLike[str], image: Any) -> Path:
    """Encode ``image`` (uint8; RGB (H, W, 3), or grey (H, W)) in the type the suffix of
    ``path`` names and write it atomically. Colour is stored the way image files store
    it, so that any viewer shows RGB."""
    import cv2

    suffix = check_image_suffix(path, "path")
    data = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
    ok, buf = cv2.imencode(suffix, data)
    if not ok:
        raise EndoservoError(f"could not encode the image as {suffix} for {str(path)!r}")
    return write_bytes_atomic(path, buf.tobytes())


def read_bytes(path: str | os.PathLike[str]) -> bytes:
    """The bytes of the file ``path``; an unreadable file is a clear error, not a traceback.

    Raises
    ------
    EndoservoError
        If the file cannot be read (permissions, I/O error).
    """
    from endoservo.errors import EndoservoError

    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise EndoservoError(f"{path} cannot be read ({exc.strerror or exc})") from None


def read_json(
    path: str | os.PathLike[str], what: str | None = None, missing: str | None = None
) -> dict[str, Any]:
    """Read a JSON object from ``path``, with clear errors.

    Parameters
    ----------
    path
        The JSON file.
    what
        Names the file in the messages ("the {what} is not valid JSON").
    missing
        What the file's absence means, for the "does not exist" message (default:
        "expected the {what}").

    Raises
    ------
    EndoservoError
        If the file is missing, is not valid JSON, or holds no JSON object.
    """
    from endoservo.errors import EndoservoError

    p = Path(path)
    expected = missing or f"expected the {what}"
    if p.is_dir():
        raise EndoservoError(f"{p} is a directory; {expected}")
    if not p.is_file():
        raise EndoservoError(f"{p} does not exist; {expected}")
    subject = f"the {what} is " if what else ""
    data = read_bytes(p)
    try:
        obj = json.loads(data.decode("utf-8-sig"), object_pairs_hook=_unique_keys)
    except (ValueError, RecursionError) as exc:  # decoding, a repeated key, deep nesting
        raise EndoservoError(f"{p} is corrupted: {subject}not valid JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise EndoservoError(f"{p} is corrupted: {subject}not a JSON object")
    return obj


class _DuplicateKeyError(ValueError):
    """A JSON object names one key twice (Python's json keeps the last one silently)."""


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """``object_pairs_hook`` of :func:`read_json`: a dict, refusing a repeated key."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKeyError(f"key {key!r} appears twice in one object")
        out[key] = value
    return out


def read_format_record(path: str | os.PathLike[str], fmt: str, version: int, missing: str) -> dict:
    """Read a JSON metadata file of a known ``format`` and ``format_version``.

    Raises
    ------
    EndoservoError
        If the file is missing, is not valid JSON, or has another format or version.
    """
    from endoservo.errors import EndoservoError

    p = Path(path)
    record = read_json(p, missing=missing)
    if record.get("format") != fmt:
        raise EndoservoError(f"{p} is corrupted: not an {fmt} file")
    if record.get("format_version") != version:
        raise EndoservoError(
            f"{p} has format_version {record.get('format_version')!r}; this endoservo reads "
            f"{version}"
        )
    return record
