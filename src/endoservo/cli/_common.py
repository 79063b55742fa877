"""Helpers shared by the CLI commands: JSON output and tables."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from endoservo.io import write_json_atomic

console = Console()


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
