"""``endoservo experiment``: one closed-loop trial, with its time series and loop plot."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from endoservo.errors import check_choice, check_int
from endoservo.io import ensure_output_dir
from endoservo.plant.profiles import DEFAULT_PROFILE, load_profile

from ._common import (
    LoopConfigOpt,
    background_inputs,
    check_json_path,
    console,
    file_inputs,
    maybe_write_json,
    profile_inputs,
    refuse_overwriting_inputs,
    rows_table,
)
from .pose import SubgridOpt


def experiment(
    sheath_deg: Annotated[float, typer.Option("--sheath-deg", help="Extra sheath bend, deg.")],
    compensator: Annotated[
        str,
        typer.Option(
            help="none, vision-pid, encoder-pid-30hz, encoder-pid-1khz, model-ff, or "
            "vision-pid-ff or vision-observer-pid (beyond the paper)."
        ),
    ],
    trajectory: Annotated[
        str, typer.Option(help="sine, teleop, or a CSV t_s,theta1_deg,theta2_deg.")
    ] = "sine",
    background: Annotated[str, typer.Option(help="Background name or image path.")] = "colon",
    profile: Annotated[
        str, typer.Option(help="Plant profile name or JSON path.")
    ] = DEFAULT_PROFILE,
    seed: Annotated[
        int, typer.Option(help="Seeds the teleoperation trajectory and the camera.")
    ] = 0,
    model: Annotated[Path | None, typer.Option(help="Estimator directory.")] = None,
    preset: Annotated[
        str, typer.Option(help="Preset whose model is used without --model.")
    ] = "default",
    out: Annotated[Path, typer.Option(help="Output directory.")] = Path("runs/experiment"),
    subgrid: SubgridOpt = True,
    loop_config_path: LoopConfigOpt = None,
    json_path: Annotated[
        Path | None,
        typer.Option("--json", help="Also write JSON here.", callback=check_json_path),
    ] = None,
) -> None:
    """Run one closed-loop trial and report hysteresis size, RMSE and estimation quality."""
    from endoservo.experiments.closed_loop import (
        COMPENSATORS,
        VISION_COMPENSATORS,
        checked_loop_config,
    )
    from endoservo.experiments.master import NAMED_MASTERS, check_master_spec, master_trajectory
    from endoservo.experiments.pose_eval import check_backgrounds
    from endoservo.experiments.rundir import bend_label
    from endoservo.jobs import load_estimator, run_experiment
    from endoservo.plant.config import check_sheath_bend_deg

    check_choice("--compensator", compensator, COMPENSATORS)
    check_master_spec(trajectory, "--trajectory")
    check_sheath_bend_deg(sheath_deg, "--sheath-deg")
    check_int("--seed", seed, 0)
    csv = out / f"timeseries_{compensator}_{bend_label(sheath_deg)}.csv"
    loop_png = out / f"loop_{compensator}_{bend_label(sheath_deg)}.png"
    inputs = [
        *file_inputs("--trajectory", [trajectory], NAMED_MASTERS),
        *profile_inputs(profile),
        *file_inputs("--loop-config", [loop_config_path]),
        *background_inputs([background]),
    ]
    refuse_overwriting_inputs(inputs, [("--out", csv), ("--out", loop_png), ("--json", json_path)])
    prof = load_profile(profile)
    base = checked_loop_config(
        loop_config_path, prof.plant.n_joints, prof.plant.dt_s, name="--loop-config"
    )
    check_backgrounds([background])  # a bad name or file fails now, not after the model
    master = master_trajectory(trajectory, prof.plant.dt_s, seed, name="--trajectory")
    ensure_output_dir(out)  # after every input check: a refused command leaves no directory
    estimator = None
    if compensator in VISION_COMPENSATORS:
        estimator, _ = load_estimator(model, preset, subgrid, console=console)
    res, rows, fig = run_experiment(
        prof, sheath_deg, compensator, base, master, seed=seed, estimator=estimator,
        background=background, csv_path=csv, loop_png=loop_png,
    )  # fmt: skip
    console.print(
        rows_table(
            f"{compensator} at {sheath_deg:g}°, {trajectory}, {res.realtime_factor:.1f}× real time",
            rows,
            [
                "joint",
                "hysteresis_size_deg",
                "rmse_deg",
                "estimation_rmse_deg",
                "latency_ms_p50",
                "latency_ms_p99",
            ],
        )
    )
    console.print(f"wrote {csv} and {fig}")
    maybe_write_json(
        json_path,
        {
            "sheath_deg": float(sheath_deg),
            "compensator": compensator,
            "joints": [
                {
                    k: r[k]
                    for k in ("joint", "hysteresis_size_deg", "rmse_deg", "estimation_rmse_deg")
                }
                for r in rows
            ],
        },
    )
