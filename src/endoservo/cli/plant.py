"""``endoservo plant``: sweep, fit, predict and loop plots of the tendon-sheath plant."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from endoservo.errors import EndoservoError, check_int
from endoservo.experiments.plant_sweep import (
    check_distinct_names,
    fit_profile,
    recording_row,
    sweep,
)
from endoservo.experiments.trajectories import PAPER_BENDS_DEG
from endoservo.io import ensure_output_dir
from endoservo.plant.config import check_sheath_bend_deg
from endoservo.plant.fit import (
    MAX_EVALUATIONS,
    MAX_GLOBAL_SAMPLES,
    MAX_LOCAL_STARTS,
    evaluate_physics,
    tendon_params_summary,
)
from endoservo.plant.profiles import DEFAULT_PROFILE, load_profile, save_profile
from endoservo.plant.recordings import Recording, load_recording

from ._common import (
    check_json_path,
    check_output_file,
    console,
    maybe_write_json,
    profile_inputs,
    refuse_overwriting_inputs,
    rows_table,
)

app = typer.Typer(help="The tendon-sheath plant: sweeps, fitting to recordings, loop plots.")

SWEEP_COLUMNS = ["bend_deg", "joint", "hysteresis_size_deg", "rmse_deg", "loop_width_deg",
                 "output_min_deg", "output_max_deg"]  # fmt: skip
FIT_COLUMNS = ["recording", "bend_deg", "joint", "model", "hysteresis_size_deg",
               "measured_hysteresis_size_deg", "rmse_deg"]  # fmt: skip

ProfileOpt = Annotated[
    str,
    typer.Option("--profile", help="Built-in profile (paper, recorded) or a profile JSON path."),
]
JsonOpt = Annotated[
    Path | None,
    typer.Option("--json", help="Also write the rows to this JSON file.", callback=check_json_path),
]
BendsOpt = Annotated[
    list[float] | None, typer.Option("--bend-deg", help="Sheath bend(s), deg; repeat the option.")
]


def _check_bends(bends: list[float]) -> list[float]:
    """Every ``--bend-deg``, checked before any work: a bad third bend must be refused
    before the first two are simulated (and their plots written)."""
    return [check_sheath_bend_deg(b, "--bend-deg") for b in bends]


def _recording_inputs(recordings: list[Path] | None) -> list[tuple[str, Path]]:
    return [("recording", Path(p)) for p in recordings or []]


@app.command("sweep")
def sweep_cmd(
    profile: ProfileOpt = DEFAULT_PROFILE,
    bend_deg: BendsOpt = None,
    json_path: JsonOpt = None,
) -> None:
    """Hysteresis size and RMSE per joint and bend, open loop, on the reference sine."""
    refuse_overwriting_inputs(profile_inputs(profile), [("--json", json_path)])
    bends = _check_bends(bend_deg or list(PAPER_BENDS_DEG))
    prof = load_profile(profile)
    rows = sweep(prof.plant, bends)
    console.print(rows_table(f"open-loop sweep, profile {prof.name!r}", rows, SWEEP_COLUMNS))
    maybe_write_json(json_path, rows)


def _load_all(
    recordings: list[Path], bends: list[float] | None
) -> tuple[list[Recording], list[float]]:
    if not recordings:
        raise EndoservoError("no recording given; valid: one or more recording CSV paths")
    bends = bends or []
    if len(bends) != len(recordings):
        raise EndoservoError(
            f"{len(recordings)} recording(s) but {len(bends)} --bend-deg value(s); "
            "valid: one --bend-deg per recording, in the same order"
        )
    bends = _check_bends(bends)
    return [load_recording(p) for p in recordings], bends


@app.command("fit")
def fit_cmd(
    recordings: Annotated[list[Path], typer.Argument(help="Recording CSV files.")],
    out: Annotated[Path, typer.Option("--out", help="Where to write the identified profile JSON.")],
    bend_deg: BendsOpt = None,
    profile: ProfileOpt = DEFAULT_PROFILE,
    global_samples: Annotated[int, typer.Option(help="Sobol points of the global search.")] = 32,
    local_starts: Annotated[int, typer.Option(help="Least-squares runs.")] = 2,
    max_evaluations: Annotated[
        int,
        typer.Option(
            help="Evaluations per least-squares run, not counting the finite-difference "
            "Jacobian (each costs 1 + 6 simulations).",
        ),
    ] = 120,
    bouc_wen: Annotated[bool, typer.Option(help="Also fit Bouc-Wen per recording.")] = True,
    json_path: JsonOpt = None,
) -> None:
    """Identify one shared physics parameter set (only the bend differs) from recordings."""
    check_output_file(out, "--out")  # before the fit, not after it
    refuse_overwriting_inputs(
        [*_recording_inputs(recordings), *profile_inputs(profile)],
        [("--out", out), ("--json", json_path)],
    )
    # --out may be the --profile: the base is read before the fitted profile is written
    check_int("--global-samples", global_samples, 0, MAX_GLOBAL_SAMPLES)
    check_int("--local-starts", local_starts, 1, MAX_LOCAL_STARTS)
    check_int("--max-evaluations", max_evaluations, 1, MAX_EVALUATIONS)
    recs, bends = _load_all(recordings, bend_deg)
    check_distinct_names(recs)  # before the base profile, as fit_profile would after it
    base = load_profile(profile)
    with Progress(TextColumn("[bold]fitting[/]"), BarColumn(), TextColumn("{task.completed} sims"),
                  TextColumn("best RMSE {task.fields[best]:.2f}°"), TimeElapsedColumn(),
                  console=console, transient=True) as bar:  # fmt: skip
        task = bar.add_task("fit", total=None, best=float("nan"))
        fitted, rows = fit_profile(
            recs, bends, base.plant, name=out.stem, bouc_wen=bouc_wen,
            global_samples=global_samples, local_starts=local_starts,
            max_evaluations=max_evaluations,
            progress=lambda n, best: bar.update(task, completed=n, best=best),
        )  # fmt: skip
    save_profile(out, fitted)
    console.print(rows_table("fit: RMSE per recording", rows, FIT_COLUMNS))
    for k, v in tendon_params_summary(fitted.plant.tendon).items():
        console.print(f"  {k} = {v:.4g}")
    console.print(f"wrote profile {out}")
    maybe_write_json(json_path, rows)


@app.command("predict")
def predict_cmd(
    recordings: Annotated[list[Path], typer.Argument(help="Recording CSV files.")],
    profile: ProfileOpt = "recorded",
    bend_deg: BendsOpt = None,
    json_path: JsonOpt = None,
) -> None:
    """Simulate each recording's desired signal at its bend and compare with its measurement."""
    refuse_overwriting_inputs(
        [*_recording_inputs(recordings), *profile_inputs(profile)], [("--json", json_path)]
    )
    recs, bends = _load_all(recordings, bend_deg)
    prof = load_profile(profile)
    fits = evaluate_physics(prof.plant, recs, bends)
    rows = [recording_row(r, f.bend_deg, f.simulated_deg, f.rmse_deg, "physics")
            for r, f in zip(recs, fits, strict=True)]  # fmt: skip
    console.print(rows_table(f"prediction, profile {prof.name!r}", rows, FIT_COLUMNS))
    maybe_write_json(json_path, rows)


@app.command("loop")
def loop_cmd(
    out: Annotated[Path, typer.Option("--out", help="Directory for the loop plots (PNG).")],
    bend_deg: BendsOpt = None,
    profile: ProfileOpt = DEFAULT_PROFILE,
    recording: Annotated[
        list[Path] | None,
        typer.Option("--recording", help="Recording(s) to overlay, one per --bend-deg, in order."),
    ] = None,
) -> None:
    """Save hysteresis-loop plots (desired against actual), one per bend."""
    from endoservo.jobs import loop_plot_name, run_plant_loops

    # every check, and every recording, before the first plot
    bends = _check_bends(bend_deg or list(PAPER_BENDS_DEG))
    names = [loop_plot_name(b) for b in bends]
    if len(set(names)) != len(names):
        raise EndoservoError(
            f"--bend-deg {', '.join(f'{b:g}' for b in bends)} name the same plot twice; "
            "valid: distinct bends"
        )
    if recording and len(recording) != len(bends):
        raise EndoservoError(
            f"{len(recording)} --recording value(s) for {len(bends)} bend(s); valid: one per bend"
        )
    refuse_overwriting_inputs(
        [*_recording_inputs(recording), *profile_inputs(profile)],
        [(f"the plot {name} in --out", out / name) for name in names],
    )
    prof = load_profile(profile)
    recs = [load_recording(p) for p in recording] if recording else None
    ensure_output_dir(out)
    run_plant_loops(prof, bends, out, recs, console=console)
