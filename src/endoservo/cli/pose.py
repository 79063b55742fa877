"""Pose-estimation commands: ``dataset build``, ``estimate``, ``evaluate`` and ``bench pose``."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated

import typer

from endoservo.io import ensure_output_dir
from endoservo.jobs import load_estimator
from endoservo.scene import BUILTIN_BACKGROUNDS

from ._common import (
    background_inputs,
    check_json_path,
    check_repeats,
    console,
    file_inputs,
    maybe_write_json,
    refuse_overwriting_inputs,
    rows_table,
)

dataset_app = typer.Typer(help="The X^b / X^r database of paper Table I.")
evaluate_app = typer.Typer(help="Evaluate the segmentation (IoU) and the pose estimator (Fig. 7).")

PresetOpt = Annotated[str, typer.Option("--preset", help="quick, default or paper.")]
ModelOpt = Annotated[
    Path | None, typer.Option("--model", help="Estimator directory (default: the preset's).")
]
SubgridOpt = Annotated[
    bool,
    typer.Option(
        "--subgrid/--no-subgrid",
        help="Refine each angle between grid angles (the default); --no-subgrid: the "
        "nearest render's grid angles, as the paper.",
    ),
]
JsonOpt = Annotated[
    Path | None,
    typer.Option("--json", help="Also write the rows to this JSON file.", callback=check_json_path),
]
BackgroundOpt = Annotated[
    list[str] | None,
    typer.Option("--background", help="Background name or image path; repeat. Default: built-ins."),
]


@dataset_app.command("build")
def dataset_build(preset: PresetOpt = "default") -> None:
    """Render, segment and cache the preset's database (reused while its config is unchanged)."""
    from endoservo.experiments.presets import ensure_database, get_preset

    start = time.perf_counter()
    db = ensure_database(get_preset(preset))
    console.print(
        f"database: {db.path}  X^b {db.xb.shape}  X^r {db.xr.shape}  "
        f"({time.perf_counter() - start:.1f} s)"
    )


def estimate(
    images: Annotated[list[Path], typer.Argument(help="Endoscope frames (colour images).")],
    model: ModelOpt = None,
    preset: PresetOpt = "default",
    subgrid: SubgridOpt = True,
    json_path: JsonOpt = None,
) -> None:
    """Estimate θ1, θ2 from each image: prints the angles, the confidence and the time."""
    from endoservo.vision import read_frame

    refuse_overwriting_inputs(file_inputs("image", images), [("--json", json_path)])
    frames = [read_frame(p) for p in images]
    est, _ = load_estimator(model, preset, subgrid, console=console)
    rows = []
    for path, frame in zip(images, frames, strict=True):
        e = est.estimate(frame)
        rows.append(
            {
                "image": str(path),
                "theta1_deg": e.theta1_deg,
                "theta2_deg": e.theta2_deg,
                "confidence": e.confidence,
                "ms": e.ms,
                "distances": list(e.distances) if e.distances is not None else None,
                "distance_ratios": None if e.distance_ratios is None else list(e.distance_ratios),
            }
        )
    console.print(
        rows_table("estimates", rows, ["image", "theta1_deg", "theta2_deg", "confidence", "ms"])
    )
    for row in rows:
        if row["confidence"] == 0.0:  # an empty mask: the nearest render of nothing
            console.print(
                f"[yellow]{row['image']}: no instrument found (empty mask, confidence 0); "
                "its angles mean nothing[/]"
            )
    maybe_write_json(json_path, rows)


@evaluate_app.command("segmentation")
def evaluate_segmentation_cmd(
    preset: PresetOpt = "default",
    background: BackgroundOpt = None,
    json_path: JsonOpt = None,
) -> None:
    """Mean and p10 IoU of the segmentation against ground truth over a grid of poses."""
    from endoservo.experiments.pose_eval import check_backgrounds, evaluate_segmentation
    from endoservo.experiments.presets import get_preset

    p = get_preset(preset)
    bgs = check_backgrounds(background or list(BUILTIN_BACKGROUNDS))
    refuse_overwriting_inputs(background_inputs(bgs), [("--json", json_path)])
    rows = evaluate_segmentation(bgs, p.segmentation_step_deg, p.database.segmentation)
    console.print(
        rows_table(
            f"segmentation IoU ({p.segmentation_step_deg:g}° grid)",
            rows,
            ["background", "iou_mean", "iou_p10", "iou_min", "poses"],
        )
    )
    maybe_write_json(json_path, rows)


@evaluate_app.command("pose")
def evaluate_pose_cmd(
    model: ModelOpt = None,
    preset: PresetOpt = "default",
    background: BackgroundOpt = None,
    out: Annotated[Path, typer.Option("--out", help="Directory for the figures.")] = Path(
        "runs/pose"
    ),
    subgrid: SubgridOpt = True,
    json_path: JsonOpt = None,
) -> None:
    """RMSE of θ̂ on the training images, along a sine and along a teleoperation trajectory."""
    from endoservo.experiments.pose_eval import check_backgrounds
    from endoservo.jobs import pose_figure_paths, run_pose_evaluation

    bgs = check_backgrounds(background or list(BUILTIN_BACKGROUNDS))  # before the model
    written = pose_figure_paths(out, bgs)
    refuse_overwriting_inputs(
        background_inputs(bgs), [("--json", json_path), *(("--out", f) for f in written)]
    )
    ensure_output_dir(out)  # after the input checks: a refused command leaves no directory
    est, _ = load_estimator(model, preset, subgrid, console=console)
    rows, _, figures = run_pose_evaluation(est, preset, bgs, out, console=console)
    console.print(
        rows_table(
            "pose RMSE (Fig. 7)",
            rows,
            ["case", "background", "joint", "rmse_deg", "frames", "ms_p50"],
        )
    )
    for name in figures.values():
        console.print(f"wrote {out / name}")
    maybe_write_json(json_path, rows)


def bench_pose(
    model: ModelOpt = None,
    preset: PresetOpt = "default",
    repeats: Annotated[int, typer.Option(help="Timed frames.")] = 200,
    json_path: JsonOpt = None,
) -> None:
    """Per-stage and end-to-end latency of one 640x480 frame on one CPU thread."""
    from endoservo.estimation.bench import run_pose_benchmark

    check_repeats(repeats)  # before the model is loaded (or trained)
    est, _ = load_estimator(model, preset, console=console)
    figures = run_pose_benchmark(est, repeats=repeats)
    console.print(json.dumps(figures, indent=2))
    maybe_write_json(json_path, figures)
