"""``endoservo run``: the main job, from nothing to ``results.json`` and ``report.md``.

The job itself is :func:`endoservo.jobs.run_main_job`; this command checks its inputs
before any work (a refused command leaves no ``--out`` behind) and prints the summary.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from endoservo.errors import check_choice
from endoservo.parallel import jobs_from_env
from endoservo.plant.profiles import DEFAULT_PROFILE, load_profile

from ._common import LoopConfigOpt, console, rows_table


def run(
    preset: Annotated[str, typer.Option(help="quick, default or paper.")] = "default",
    out: Annotated[Path, typer.Option(help="Run directory.")] = Path("runs/default"),
    profile: Annotated[
        str, typer.Option(help="Plant profile name or JSON path.")
    ] = DEFAULT_PROFILE,
    loop_config_path: LoopConfigOpt = None,
) -> None:
    """Run the main job: pose model, Fig. 7, Table II and Fig. 8, into OUT."""
    from endoservo.experiments.closed_loop import checked_loop_config
    from endoservo.experiments.presets import PRESET_NAMES
    from endoservo.experiments.rundir import check_run_out
    from endoservo.jobs import run_main_job

    check_choice("--preset", preset, PRESET_NAMES)
    jobs_from_env()  # a bad $ENDOSERVO_JOBS fails now, not after the model is loaded
    prof = load_profile(profile)
    base = checked_loop_config(
        loop_config_path, prof.plant.n_joints, prof.plant.dt_s, name="--loop-config"
    )
    # after the input checks: a refused command leaves no --out directory behind
    target = check_run_out(out)  # a link's target: the directory that is replaced
    results = run_main_job(preset, prof, base, out, target, console=console)
    _print_summary(results)
    if not results["cached"]:
        console.print(
            f"wrote {out / 'results.json'} and {out / 'report.md'} "
            f"in {results['wall_time_s'] / 60:.1f} min"
        )


def _print_summary(results: dict) -> None:
    rows = sorted(results["table2"], key=lambda r: (r["compensator"], r["sheath_deg"], r["joint"]))
    console.print(
        rows_table(
            "Table II (ours)",
            rows,
            [
                "sheath_deg",
                "compensator",
                "joint",
                "hysteresis_size_deg",
                "rmse_deg",
                "paper_hysteresis_size_deg",
                "paper_rmse_deg",
            ],
        )
    )
    console.print(
        rows_table(
            "pose RMSE (Fig. 7)", results["pose"], ["case", "background", "joint", "rmse_deg"]
        )
    )
