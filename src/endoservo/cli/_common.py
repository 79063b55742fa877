"""Helpers shared by the CLI commands: JSON output and tables."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from endoservo.io import ensure_output_dir, write_json_atomic

console = Console()


def check_json_path(path: Path | None) -> Path | None:
    """Typer callback of every ``--json FILE`` option: its directory must be writable.

    It runs while the command line is parsed, so that a bad path fails before the work
    whose result it would hold, not after it.
    """
    if path is not None:
        ensure_output_dir(path.parent, "the directory of --json")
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
        table.add_column(col, justify="right")
    for row in rows:
        cells = []
        for col in columns:
            v = row.get(col, "")
            cells.append(f"{v:.2f}" if isinstance(v, float) else str(v))
        table.add_row(*cells)
    return table
