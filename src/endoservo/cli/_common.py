"""Helpers shared by the CLI commands: JSON output, tables and the loop-config option."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from endoservo.errors import EndoservoError, check_int
from endoservo.io import ensure_output_dir, write_json_atomic

console = Console()

LoopConfigOpt = Annotated[
    Path | None,
    typer.Option(
        "--loop-config",
        help="JSON of closed-loop settings over the defaults (gains, limits, rates, "
        'latency), e.g. {"pid": {"limit_deg": [15, 25]}}; a run\'s config.json works too.',
    ),
]


def same_file(a: Path, b: Path) -> bool:
    """Whether two paths name one file: the same resolved path, or one file by two links."""
    try:
        return a.resolve() == b.resolve() or (a.is_file() and b.is_file() and a.samefile(b))
    except OSError:
        return False


def refuse_overwriting_inputs(
    inputs: Sequence[tuple[str, Path]], outputs: Sequence[tuple[str, Path | None]]
) -> None:
    """Refuse, before any work, an output path that is an input or another output.

    Parameters
    ----------
    inputs
        ``(what, path)`` of every input file: ``("recording", path)``, ``("--profile", path)``.
    outputs
        ``(option, path)`` of every output file the command writes (``None``: not written).
    """
    given = [(option, path) for option, path in outputs if path is not None]
    for i, (option, path) in enumerate(given):
        for what, other in [*inputs, *given[:i]]:
            if same_file(path, other):
                raise EndoservoError(
                    f"{option}={str(path)!r} is the {what} {str(other)!r}: writing it would "
                    "overwrite that file; valid: another path"
                )


def file_inputs(
    what: str, values: Sequence[str | Path | None], builtins: Sequence[str] = ()
) -> list[tuple[str, Path]]:
    """``(what, path)`` of each value that names a file: not ``None`` and not a built-in."""
    return [(what, Path(v)) for v in values if v is not None and str(v) not in builtins]


def profile_inputs(profile: str) -> list[tuple[str, Path]]:
    """``--profile`` as an input file, when it names a file rather than a built-in."""
    from endoservo.plant.profiles import BUILTIN_PROFILES

    return file_inputs("--profile", [profile], BUILTIN_PROFILES)


def background_inputs(backgrounds: Sequence[str | Path]) -> list[tuple[str, Path]]:
    """Background image files (``--background``), leaving out the built-in names."""
    from endoservo.scene.backgrounds import BUILTIN_BACKGROUNDS

    return file_inputs("--background", backgrounds, BUILTIN_BACKGROUNDS)


#: The most timed repetitions a ``bench`` command takes.
MAX_REPEATS = 100_000


def check_repeats(repeats: int) -> int:
    """Validate a ``bench`` command's ``--repeats`` before anything is loaded or built."""
    return check_int("--repeats", repeats, 1, MAX_REPEATS)


def check_json_path(path: Path | None) -> Path | None:
    """Typer callback of every ``--json FILE`` option: its directory must be writable.

    It runs while the command line is parsed, so that a bad path fails before the work
    whose result it would hold, not after it.
    """
    if path is not None:
        check_output_file(path, "--json")
    return path


def check_output_file(path: Path, option: str) -> Path:
    """An output file's path must not be a directory, and its directory must be writable.

    Nothing is created: the nearest directory that exists is checked, and the missing
    ones are made when the file is written, so a command that fails before then leaves
    no empty directory behind.
    """
    if path.is_dir():
        raise EndoservoError(f"{option}={path} is a directory; valid: a file path")
    existing = path.parent
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if existing != path.parent and not existing.is_dir():
        raise EndoservoError(
            f"the directory of {option}={str(path.parent)!r} is under {str(existing)!r}, an "
            "existing file; valid: a path under a directory"
        )
    ensure_output_dir(existing, f"the directory of {option}")  # exists: only checked
    return path


def maybe_write_json(path: Path | None, obj: Any) -> None:
    """Write ``obj`` to ``path`` as JSON (atomically) when a path was given."""
    if path is not None:
        write_json_atomic(path, obj)
        console.print(f"wrote {path}")


def rows_table(title: str, rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> Table:
    """Build a Rich table from dict rows; floats are shown with 2 decimals."""
    table = Table(title=title)
    for col in columns:
        table.add_column(col, justify="right", overflow="fold")
    for row in rows:
        cells = []
        for col in columns:
            v = row.get(col, "")
            cells.append(f"{v:.2f}" if isinstance(v, float) else str(v))
        table.add_row(*cells)
    return table
