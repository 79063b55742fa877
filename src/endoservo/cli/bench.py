"""``endoservo bench``: benchmarks that print figures (never timed unit tests)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from . import pose
from ._common import (
    LoopConfigOpt,
    check_json_path,
    check_repeats,
    console,
    maybe_write_json,
)

app = typer.Typer(help="Benchmarks: they print medians and ratios measured in one process.")

JsonOpt = Annotated[
    Path | None,
    typer.Option("--json", help="Also write the figures as JSON.", callback=check_json_path),
]


def _print(title: str, figures: dict[str, float]) -> None:
    table = Table(title=title)
    table.add_column("figure")
    table.add_column("value", justify="right")
    for k, v in figures.items():
        table.add_row(k, f"{v:.3f}" if isinstance(v, float) else str(v))
    console.print(table)


@app.command("plant")
def bench_plant(
    repeats: Annotated[
        int, typer.Option(help="Timed simulated seconds (whole 10 s runs from rest).")
    ] = 200,
    json_path: JsonOpt = None,
) -> None:
    """Wall time of one simulated second, both joints at 1 kHz (target: <= 50 ms)."""
    from endoservo.experiments.bench import run_plant_benchmark
    from endoservo.plant.profiles import load_profile

    check_repeats(repeats)
    figures = run_plant_benchmark(repeats=repeats)
    # The closed loop runs the `paper` profile, whose stiffer, more frictional tendons need
    # the solver's fallback far more often than the default config: time it too.
    paper = run_plant_benchmark(load_profile("paper").plant, repeats=repeats)
    figures.update({f"paper_{k}": v for k, v in paper.items()})
    _print("plant: one simulated second at 180°, 2 joints, 1 kHz, one core", figures)
    maybe_write_json(json_path, figures)


@app.command("render")
def bench_render(
    repeats: Annotated[int, typer.Option(help="Timed repetitions.")] = 200,
    json_path: JsonOpt = None,
) -> None:
    """Endoscope frame at 640x480 (target <= 30 ms) and CAD silhouette at 100x100 (<= 3 ms)."""
    from endoservo.scene.bench import run_render_benchmark

    check_repeats(repeats)
    figures = run_render_benchmark(repeats=repeats)
    _print("render: p50 / p99 per frame", figures)
    maybe_write_json(json_path, figures)


app.command("pose")(pose.bench_pose)


@app.command("loop")
def bench_loop(
    preset: Annotated[str, typer.Option(help="Preset whose model is used.")] = "default",
    model: Annotated[Path | None, typer.Option(help="Estimator directory.")] = None,
    duration_s: Annotated[
        float, typer.Option(help="Simulated seconds of the reference sine.")
    ] = 10.0,
    loop_config_path: LoopConfigOpt = None,
    json_path: JsonOpt = None,
) -> None:
    """Real-time factor of a vision-pid trial, rendering and estimation included (target >= 5)."""
    from endoservo.errors import check_range
    from endoservo.experiments.bench import (
        DURATION_RANGE_S,
        LOOP_BENCH_PROFILE,
        run_vision_loop_benchmark,
    )
    from endoservo.experiments.closed_loop import checked_loop_config
    from endoservo.jobs import load_estimator
    from endoservo.plant.profiles import load_profile

    # Bad input fails before the model is loaded (or trained).
    check_range("--duration-s", duration_s, *DURATION_RANGE_S, " s")
    plant = load_profile(LOOP_BENCH_PROFILE).plant
    config = checked_loop_config(loop_config_path, plant.n_joints, plant.dt_s, name="--loop-config")
    est, _ = load_estimator(model, preset, console=console)
    figures = run_vision_loop_benchmark(est, config, duration_s=duration_s)
    _print("closed loop with vision (render + estimate + plant + compensator)", figures)
    maybe_write_json(json_path, figures)
