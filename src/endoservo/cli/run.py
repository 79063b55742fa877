"""``endoservo run``: the main job, from nothing to ``results.json`` and ``report.md``.

1. build or reuse the cached database and the four networks of the preset;
2. evaluate the segmentation and the pose estimator (Fig. 7);
3. run Table II: the four sheath configurations × trials × every compensator;
4. write ``DIR/results.json``, ``DIR/report.md``, the figures, the time series and the
   exact config.

The run is built in a directory of its own in the cache and, once complete, copied beside
``DIR`` and renamed onto it: ``DIR`` holds a whole run or its earlier content, never a
mixture. An identical second run (same preset, profile, options and endoservo source)
reuses the whole cached run directory.
"""

from __future__ import annotations

import fnmatch
import hashlib
import json
import os
import shutil
import time
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from endoservo import __version__
from endoservo.errors import EndoservoError, check_choice
from endoservo.io import (
    ensure_output_dir,
    replace_dir,
    staging_dir,
    temp_prefix,
    write_json_atomic,
    write_text_atomic,
)
from endoservo.parallel import jobs_from_env, worker_count
from endoservo.plant.profiles import DEFAULT_PROFILE, load_profile

from ._common import LoopConfigOpt, console, loop_config, rows_table

PRESETS = ("quick", "default", "paper")
#: Per preset: sheath bends, trials per vision cell, reference-sine periods, backgrounds.
LOOP = {
    "quick": {"bends": (0.0, 180.0), "trials": 1, "periods": 2, "background": "colon"},
    "default": {
        "bends": (0.0, 90.0, 180.0, 270.0),
        "trials": 2,
        "periods": 7,
        "background": "colon",
    },
    "paper": {"bends": (0.0, 90.0, 180.0, 270.0), "trials": 7, "periods": 7, "background": "colon"},
}


def source_hash() -> str:
    """First 16 hex digits of the SHA-256 of the package's Python sources.

    Part of the run's cache key (and of ``config.json``): a cached run is reused only by
    the code that produced it. The trained models are keyed by their config alone, so a
    code change does not retrain them.
    """
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _write_csv(path: Path, columns: dict[str, np.ndarray], every: int = 10) -> None:
    """Every ``every``-th row; angles to 5 significant digits, ``t_s`` to the microsecond
    (5 digits would merge the ticks of a trial longer than 100 s)."""
    names = list(columns)
    data = np.column_stack([columns[n] for n in names])[::every]
    formats = ["{:.6f}" if n == "t_s" else "{:.5g}" for n in names]
    lines = [",".join(names)] + [
        ",".join(f.format(v) for f, v in zip(formats, row, strict=True)) for row in data
    ]
    write_text_atomic(path, "\n".join(lines) + "\n")


#: What a run writes into its directory (the last two: what early versions wrote too): a
#: directory holding anything else is not one.
RUN_FILES = ("config.json", "results.json", "report.md", "fig*.png", "strip_*.png",
             "timeseries_*.csv", "loop_bend_*.png", "sample_*.png")  # fmt: skip


def check_run_out(out: Path) -> Path:
    """Check that ``--out`` may be replaced by a run; create it if it is new.

    A run replaces the whole directory, so that no file of an earlier run (a bend or a
    background that this one does not have) is left beside the new results. Only a new
    or empty directory, or an earlier run's (a run ``config.json``, and nothing but the
    files a run writes, :data:`RUN_FILES`), may be replaced; anything else is refused
    before any work, so that no file of the user's is ever deleted.

    Returns
    -------
    Path
        ``out`` resolved (a symbolic link's target): the directory that is replaced.

    Raises
    ------
    EndoservoError
        If ``out`` is a file, is not writable, is a mount point or its parent is not
        writable (it could not be renamed), is or contains the current directory or the
        cache, or holds anything that is not a run's.
    """
    from endoservo.experiments.presets import cache_root

    ensure_output_dir(out)
    target = out.resolve()
    for kept, what in ((Path.cwd(), "the current directory"), (cache_root(), "the cache")):
        if kept.resolve().is_relative_to(target):
            raise EndoservoError(
                f"--out={str(out)!r} is (or contains) {what}, and a run replaces its --out; "
                "valid: a directory of its own, such as runs/default"
            )
    if os.path.ismount(target):
        raise EndoservoError(
            f"--out={str(out)!r} is a mount point, which a run cannot replace; valid: a "
            "directory inside it, such as its runs/default"
        )
    try:  # the new run is renamed in beside the old one
        shutil.rmtree(staging_dir(target.parent, temp_prefix(target.name)))
    except OSError as exc:
        raise EndoservoError(
            f"--out={str(out)!r}: its parent {target.parent} is not writable "
            f"({exc.strerror or exc}), and a run replaces --out there; valid: a directory "
            "in a writable one"
        ) from None
    check_replaceable(out, target)
    return target


def check_replaceable(out: Path, target: Path) -> None:
    """Raise unless ``target`` (``--out`` resolved) is absent, empty or an earlier run's.

    :func:`check_run_out` calls it before the work, and ``run`` again just before it
    replaces the directory: a file the user put there during the run is kept, not deleted.
    """
    try:
        entries = sorted(p.name for p in target.iterdir())
    except FileNotFoundError:  # removed during the run: nothing to lose
        return
    if not entries:
        return
    try:
        previous = json.loads((target / "config.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        previous = None
    is_run = isinstance(previous, dict) and {"version", "preset", "loop"} <= set(previous)
    foreign = [
        e
        for e in entries
        if (target / e).is_dir() or not any(fnmatch.fnmatchcase(e, f) for f in RUN_FILES)
    ]
    if not is_run or foreign:
        named = ", ".join(foreign[:5]) + (" ..." if len(foreign) > 5 else "")
        raise EndoservoError(
            f"--out={str(out)!r} holds "
            + (f"files a run does not write ({named})" if foreign else "no run config.json")
            + ", and a run replaces the whole directory; valid: a new or empty directory, "
            "or an earlier run's"
        )


def _stage_out(target: Path, source: Path) -> Path:
    """A copy of the run directory ``source`` beside ``target``, for :func:`replace_dir`."""
    stage = staging_dir(target.parent, temp_prefix(target.name))
    try:
        shutil.copytree(source, stage, dirs_exist_ok=True)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return stage


def _publish(work: Path, cached: Path) -> None:
    """Rename the finished run ``work`` to its cache directory ``cached``.

    An identical run that finished first has already published the same results; then
    ``work`` is discarded. A leftover without ``results.json`` is replaced.
    """
    if cached.exists() and not (cached / "results.json").is_file():
        shutil.rmtree(cached, ignore_errors=True)
    try:
        os.rename(work, cached)
    except OSError:
        if not (cached / "results.json").is_file():
            raise
        shutil.rmtree(work, ignore_errors=True)


def run(
    preset: Annotated[str, typer.Option(help="quick, default or paper.")] = "default",
    out: Annotated[Path, typer.Option(help="Run directory.")] = Path("runs/default"),
    profile: Annotated[
        str, typer.Option(help="Plant profile name or JSON path.")
    ] = DEFAULT_PROFILE,
    loop_config_path: LoopConfigOpt = None,
) -> None:
    """Run the main job: pose model, Fig. 7, Table II and Fig. 8, into OUT."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from endoservo.estimation import saved_sha256
    from endoservo.experiments.closed_loop import COMPENSATORS
    from endoservo.experiments.pose_eval import evaluate_segmentation
    from endoservo.experiments.presets import cache_root, ensure_model, get_preset, preset_summary
    from endoservo.experiments.table2 import rmse_reduction, run_table2, trial_count
    from endoservo.experiments.trajectories import SineTrajectory
    from endoservo.numerics import numerics_fingerprint
    from endoservo.plant.config import config_to_dict
    from endoservo.plots.fig8 import plot_fig8
    from endoservo.report import write_report
    from endoservo.scene import BUILTIN_BACKGROUNDS

    from .pose import run_pose_evaluation

    check_choice("--preset", preset, PRESETS)
    jobs_from_env()  # a bad $ENDOSERVO_JOBS fails now, not after the model is loaded
    pose_preset = get_preset(preset)
    prof = load_profile(profile)
    base = loop_config(loop_config_path, prof.plant.n_joints, prof.plant.dt_s)
    # after the input checks: a refused command leaves no --out directory behind
    target = check_run_out(out)  # a link's target: the directory that is replaced
    start = time.perf_counter()
    loop = LOOP[preset]
    traj = SineTrajectory(periods=loop["periods"])
    config = {
        "version": __version__,
        "source": source_hash(),
        "preset": preset_summary(pose_preset),
        "profile": prof.to_dict(),
        "loop": loop,
        "closed_loop": config_to_dict(base),
        "trajectory": config_to_dict(traj),
        # the kernels decide the last bits of every vision result (endoservo.numerics)
        "numerics": numerics_fingerprint(),
    }
    key = hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()
    cached = cache_root() / "runs" / key[:16]
    if (cached / "results.json").is_file():
        stage = _stage_out(target, cached)
        try:
            results = json.loads((stage / "results.json").read_text())
            results["cached"] = True
            results["wall_time_s"] = time.perf_counter() - start
            write_json_atomic(stage / "results.json", results)
            # the report says "cached", with this call's wall time
            write_report(results, stage, delivery_latency_s=base.latency_s)
            check_replaceable(out, target)
            replace_dir(stage, target)
        except BaseException:
            shutil.rmtree(stage, ignore_errors=True)
            raise
        console.print(f"identical run found in the cache ({cached}); copied to {out}")
        _print_summary(results)
        return

    est, model_path = ensure_model(pose_preset, jobs=None)[:2]
    console.print(f"model: {model_path}")
    ensure_output_dir(cached.parent, "the run cache directory")
    # a directory of this process's own: two identical runs at once do not share one
    work = staging_dir(cached.parent, f".{cached.name}.")
    try:
        console.print("[bold]Fig. 7: pose estimation[/]")
        pose_rows, _, figures = run_pose_evaluation(est, preset, list(BUILTIN_BACKGROUNDS), work)
        seg_rows = evaluate_segmentation(
            BUILTIN_BACKGROUNDS,
            pose_preset.segmentation_step_deg,
            pose_preset.database.segmentation,
        )
        console.print("[bold]Table II: closed loop[/]")
        with Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            TimeElapsedColumn(),
            console=console,
            transient=True,
        ) as bar:
            task = bar.add_task("trials", total=None)
            n_trials = trial_count(len(loop["bends"]), COMPENSATORS, loop["trials"])
            jobs = worker_count(1, n_trials)
            table = run_table2(
                prof.plant,
                loop["bends"],
                COMPENSATORS,
                loop["trials"],
                base,
                traj,
                estimator=est,
                background=loop["background"],
                on_trial=lambda label: bar.update(task, description=label, advance=1),
                jobs=jobs,
            )
        figures["fig8"] = plot_fig8(table.examples, loop["bends"], traj, work / "fig8.png").name
        for (bend, comp), res in table.examples.items():
            _write_csv(work / f"timeseries_{comp}_{bend:03.0f}.csv", res.columns())
        lat = table.vision_latency_ms
        results = {
            "version": __version__,
            "preset": preset,
            "profile": prof.name,
            "model": str(model_path),
            "model_sha256": saved_sha256(model_path),
            "numerics": config["numerics"],
            "trials": loop["trials"],
            "table2": table.rows,
            "table2_trials": table.trial_rows,
            "rmse_reduction": rmse_reduction(table.rows),
            "pose": pose_rows,
            "segmentation": seg_rows,
            "latency_ms": {
                "p50": float(np.percentile(lat, 50)) if lat.size else None,
                "p99": float(np.percentile(lat, 99)) if lat.size else None,
            },
            "table2_jobs": jobs,
            "figures": figures,
            "wall_time_s": time.perf_counter() - start,
            "cached": False,
        }
        write_json_atomic(work / "config.json", config)
        write_json_atomic(work / "results.json", results)
        write_report(results, work, delivery_latency_s=base.latency_s)
        stage = _stage_out(target, work)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    try:
        _publish(work, cached)  # first: the run is kept even if --out cannot be replaced
        check_replaceable(out, target)  # again: the user may have written there meanwhile
        replace_dir(stage, target)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        shutil.rmtree(work, ignore_errors=True)  # gone already once published
        raise
    _print_summary(results)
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
