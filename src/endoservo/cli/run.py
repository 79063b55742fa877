"""``endoservo run``: the main job."""

from __future__ import annotations


def run() -> None:
    """Run the main job (not yet implemented)."""
