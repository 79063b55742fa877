"""``endoservo run``: the main job.

Until the pose estimator and the closed loop land, the main job is the open-loop plant
sweep on the chosen profile (the uncompensated half of Table II) with loop plots, plus a
rendered CAD/endoscope sample, written to a run directory with ``results.json``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from endoservo import __version__
from endoservo.errors import check_choice
from endoservo.io import write_json_atomic
from endoservo.plant.config import config_to_dict
from endoservo.plant.profiles import DEFAULT_PROFILE, load_profile

from ._common import console, rows_table

PRESETS = ("quick", "default", "paper")
#: Periods of the reference sine per preset (the paper uses 7).
PERIODS = {"quick": 3, "default": 7, "paper": 7}
BENDS_DEG = (0.0, 90.0, 180.0, 270.0)


def run(
    preset: Annotated[str, typer.Option(help="quick, default or paper.")] = "default",
    out: Annotated[Path, typer.Option(help="Run directory.")] = Path("runs/default"),
    profile: Annotated[
        str, typer.Option(help="Plant profile name or JSON path.")
    ] = DEFAULT_PROFILE,
) -> None:
    """Run the main job: open-loop sweep, loop plots and a rendered sample, into OUT."""
    import cv2

    from endoservo.experiments.plant_sweep import metrics_rows, run_open_loop
    from endoservo.experiments.trajectories import reference_sine
    from endoservo.io import write_bytes_atomic
    from endoservo.plots.loops import plot_open_loop
    from endoservo.scene import CadRenderer, EndoscopeRenderer, SceneConfig

    check_choice("preset", preset, PRESETS)
    prof = load_profile(profile)
    start = time.perf_counter()
    traj = reference_sine(prof.plant.n_joints, periods=PERIODS[preset])
    rows = []
    figures = {}
    for bend in BENDS_DEG:
        r = run_open_loop(prof.plant, bend, traj)
        rows.extend(metrics_rows(r))
        figures[f"loop_bend_{bend:03.0f}"] = plot_open_loop(
            r, out / f"loop_bend_{bend:03.0f}.png", prof.name
        ).name
    console.print(rows_table(f"open loop (no compensation), profile {prof.name!r}", rows,
                             ["bend_deg", "joint", "hysteresis_size_deg", "rmse_deg"]))  # fmt: skip
    scene = SceneConfig()
    cad = CadRenderer(scene).render(20.0, -10.0, size=(100, 100))
    frame = EndoscopeRenderer(scene, background="colon", seed=0).render(20.0, -10.0)
    for name, img in (
        ("sample_cad.png", cad.astype("uint8") * 255),
        ("sample_endoscope.png", cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR)),
    ):
        _, buf = cv2.imencode(".png", img)
        write_bytes_atomic(out / name, buf.tobytes())
        figures[name.removesuffix(".png")] = name
    results = {
        "version": __version__,
        "preset": preset,
        "profile": prof.name,
        "open_loop": rows,
        "figures": figures,
        "wall_time_s": time.perf_counter() - start,
    }
    write_json_atomic(out / "config.json", {"preset": preset, "profile": prof.to_dict(),
                                            "trajectory": config_to_dict(traj)})  # fmt: skip
    write_json_atomic(out / "results.json", results)
    console.print(f"wrote {out / 'results.json'} in {results['wall_time_s']:.1f} s")
