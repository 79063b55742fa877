"""The ``endoservo`` command line (Typer + Rich).

The CLI holds no logic: each command parses its options, calls one library function and
prints or writes what it returns. A user mistake (an :class:`~endoservo.errors.EndoservoError`)
is printed as one red line and exits with status 2, never as a traceback.
"""

from __future__ import annotations

import signal
import sys

import typer
from rich.console import Console

from endoservo.errors import EndoservoError

from . import bench, experiment, plant, pose, render, run

app = typer.Typer(
    name="endoservo",
    help="Markerless, vision-based hysteresis compensation for tendon-sheath robots.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.add_typer(plant.app, name="plant")
app.add_typer(bench.app, name="bench")
app.add_typer(pose.dataset_app, name="dataset")
app.add_typer(pose.evaluate_app, name="evaluate")
app.command("estimate")(pose.estimate)
app.command("render")(render.render)
app.command("run")(run.run)
app.command("experiment")(experiment.experiment)

err_console = Console(stderr=True)


def _exit_on_sigterm(signum: int, frame: object) -> None:
    """SIGTERM (``timeout``, a CI cancel, ``kill``) as ``SystemExit(143)``, so that the
    cleanups run as on Ctrl-C: temporary files and staging directories are removed and
    the worker processes are stopped."""
    sys.exit(128 + signal.SIGTERM)


def main() -> None:
    """Entry point of the console script."""
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    try:
        app()
    except EndoservoError as exc:
        err_console.print(f"[bold red]error:[/] {exc}", highlight=False)
        sys.exit(2)
