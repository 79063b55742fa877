"""Jobs: the experiments composed with their figures and the report.

:mod:`endoservo.experiments` computes and never draws; :mod:`endoservo.plots` and
:mod:`endoservo.report` draw from its results. A job runs both, with Rich progress on the
console it is given, for the command line and for scripts alike:

:func:`load_estimator`
    A saved estimator, or a preset's (trained first if it is not cached).
:func:`run_experiment`
    One closed-loop trial (``endoservo experiment``), with its time series and loop plot.
:func:`run_pose_evaluation`
    Fig. 7 on every background (``endoservo evaluate pose``), with its figures and the
    example strips.
:func:`run_main_job`
    The main job (``endoservo run``): the cached model, Fig. 7, the segmentation IoU,
    Table II and Fig. 8, into a run directory with ``results.json`` and ``report.md``.
:func:`run_plant_loops`
    The open-loop hysteresis loop of each bend (``endoservo plant loop``), optionally
    over a bench recording and the model's simulation of it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from endoservo import __version__
from endoservo.experiments.trajectories import SineTrajectory
from endoservo.io import ensure_output_dir, replace_dir, staging_dir, write_json_atomic

if TYPE_CHECKING:
    from collections.abc import Sequence

    from endoservo.estimation import FourNetworkEstimator
    from endoservo.experiments.closed_loop import ClosedLoopConfig, ClosedLoopResult
    from endoservo.plant.profiles import Profile
    from endoservo.plant.recordings import Recording

#: The example strip's poses (θ1, θ2), deg: both ends of θ2, and θ1 across its range.
STRIP_POSES_DEG = ((0.0, -40.0), (15.0, 20.0), (30.0, -10.0), (45.0, 35.0), (22.0, 0.0))


def load_estimator(
    model: Path | None, preset: str, subgrid: bool = True, *, console: Console | None = None
) -> tuple[FourNetworkEstimator, Path]:
    """The estimator saved in ``model``, or the preset's (trained first if not cached), with
    its sub-grid refinement on or off; and the directory it came from.

    ``$ENDOSERVO_JOBS`` and ``preset`` are checked first, even when ``model`` makes the
    preset unused, so that a bad value fails before a model is loaded or trained.
    """
    from endoservo.estimation import FourNetworkEstimator
    from endoservo.experiments.presets import ensure_model, get_preset
    from endoservo.parallel import jobs_from_env

    console = console or Console()
    jobs_from_env()  # a bad $ENDOSERVO_JOBS fails before the model is loaded or trained
    get_preset(preset)  # a bad --preset is an error even when --model makes it unused
    if model is not None:
        est = FourNetworkEstimator.load(model)
        console.print(f"model: {model}")
        if est.reference_distances is None:
            console.print(
                f"[yellow]{model} records no reference_distances (saved before they "
                "existed): its estimates carry no distance ratios, so vision-observer-pid "
                "weighs vision with a fixed σ; FourNetworkEstimator.calibrate_distances on "
                "its training masks and write_reference_distances add them[/]"
            )
        directory = model
    else:
        est, directory, built = ensure_model(get_preset(preset), jobs=None)
        console.print(f"model: {directory}" + (" (trained now)" if built else " (cached)"))
    est.subgrid = subgrid
    return est, directory


def run_experiment(
    profile: Profile,
    sheath_deg: float,
    compensator: str,
    base: ClosedLoopConfig,
    master: SineTrajectory | tuple[np.ndarray, np.ndarray],
    *,
    seed: int = 0,
    estimator: Any = None,
    background: str | Path = "colon",
    csv_path: Path,
    loop_png: Path,
) -> tuple[ClosedLoopResult, list[dict[str, Any]], Path]:
    """One closed-loop trial: its metrics, its whole time series as CSV and its loop plot.

    Parameters
    ----------
    profile
        The plant profile.
    sheath_deg
        The extra sheath bend (deg).
    compensator
        One of :data:`~endoservo.experiments.closed_loop.COMPENSATORS`; a vision one needs
        ``estimator``.
    base
        The closed-loop settings (checked against the plant), to which ``compensator`` and
        ``seed`` are applied.
    master
        The master trajectory (e.g. from
        :func:`~endoservo.experiments.master.master_trajectory`).
    seed
        The trial's seed: it seeds the camera (the master is already built; seed a
        teleoperation master with the same value).
    estimator, background
        The pose estimator and what the endoscope films.
    csv_path, loop_png
        Where the time series (every tick, motor positions included) and the loop plot go.

    Returns
    -------
    tuple
        The trial's result, the per-joint metrics rows over the evaluated window (the
        lead-in of :func:`~endoservo.experiments.master.discard_s` left out), and the plot's
        path.
    """
    from endoservo.experiments.closed_loop import closed_loop_metrics, evaluation_mask
    from endoservo.experiments.master import discard_s
    from endoservo.experiments.rundir import write_timeseries_csv
    from endoservo.experiments.table2 import run_trial
    from endoservo.parallel import LOOP_TORCH_THREADS, torch_threads
    from endoservo.plots.fig8 import plot_fig8

    cfg = dataclasses.replace(base, compensator=compensator, seed=seed, observe_vision=False)
    with torch_threads(LOOP_TORCH_THREADS):
        res = run_trial(
            profile.plant, sheath_deg, cfg, master, estimator=estimator, background=background,
            trial=seed,
        )  # fmt: skip
    lead_in_s = discard_s(master)
    rows = closed_loop_metrics(res, evaluation_mask(res.t_s, lead_in_s))
    write_timeseries_csv(csv_path, res.columns(motors=True), every=1)
    fig = plot_fig8(  # the loop the metrics evaluated: the same lead-in left out
        {(float(sheath_deg), compensator): res},
        [sheath_deg],
        master if isinstance(master, SineTrajectory) else SineTrajectory(),
        loop_png,
        [compensator],
        discard_s=lead_in_s,
    )
    return res, rows, fig


def _figure_name(kind: str, background: str | Path | None = None) -> str:
    """The name (no suffix) of a Fig. 7 figure: ``fig7_colon``, ``strip_larynx``,
    ``fig7_training`` (no background)."""
    from endoservo.experiments.pose_eval import figure_label

    return f"{kind}_{'training' if background is None else figure_label(background)}"


def pose_figure_paths(out: Path, backgrounds: list[str | Path]) -> list[Path]:
    """Every PNG :func:`run_pose_evaluation` may write in ``out``."""
    names = [_figure_name("fig7")] + [
        _figure_name(k, bg) for bg in backgrounds for k in ("fig7", "strip")
    ]
    return [out / f"{name}.png" for name in names]


def run_pose_evaluation(
    est: Any,
    preset_name: str,
    backgrounds: list[str | Path],
    out: Path | None,
    *,
    console: Console | None = None,
) -> tuple[list[dict[str, Any]], list[Any], dict[str, str]]:
    """Fig. 7 on every background; writes its plots and the example strips when ``out`` is set.

    Parameters
    ----------
    est
        The pose estimator.
    preset_name
        The preset whose evaluation sizes (trajectory duration, training fraction) are used;
        the training images are evaluated when the estimator's input size is the preset's.
    backgrounds
        Built-in background names or image paths (checked by the caller).
    out
        Directory for the figures; ``None``: none are drawn.
    console
        Where the per-case progress bars are shown.

    Returns
    -------
    tuple
        The pose rows (:func:`~endoservo.experiments.pose_eval.pose_rows`), the evaluations
        they come from, and ``{figure name: file name}`` of the figures written.
    """
    from endoservo.experiments.pose_eval import (
        background_label,
        evaluate_training_images,
        pose_rows,
        strip_examples,
        trajectory_task,
    )
    from endoservo.experiments.presets import ensure_database, get_preset
    from endoservo.parallel import run_tasks, worker_count
    from endoservo.plots.pose import plot_fig7, plot_strip

    p = get_preset(preset_name)
    evals = []
    db = ensure_database(p) if est.image_size == p.database.image_size else None
    if db is not None:
        evals.append(evaluate_training_images(est, db, p.eval_training_fraction))
    cases = [(case, bg) for bg in backgrounds for case in ("sine", "teleop")]
    found: list[Any] = [None] * len(cases)
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        console=console,
        transient=True,
    ) as bar:
        tasks = [bar.add_task(f"{c} on {background_label(bg)}", total=None) for c, bg in cases]

        def on_frames(event: tuple[int, int, int]) -> None:
            i, done, total = event
            bar.update(tasks[i], completed=done, total=total)

        # Each case renders and estimates its own frames: in parallel (one torch thread
        # each, which gives the same estimates) when the cores allow.
        run_tasks(
            trajectory_task,
            [(i, c, bg, p.eval_duration_s) for i, (c, bg) in enumerate(cases)],
            context=est,
            jobs=worker_count(1, len(cases)),
            worker_threads=1,
            on_event=on_frames,
            on_done=found.__setitem__,
        )
    evals += found
    rows = pose_rows(evals)
    figures: dict[str, str] = {}
    if out is not None:
        # in the order of the backgrounds (a set's order changed with the hash seed)
        for bg in dict.fromkeys(e.background for e in evals if e.case != "training"):
            sel = [e for e in evals if e.background == bg]
            name = _figure_name("fig7", bg)
            figures[name] = plot_fig7(sel, out / f"{name}.png", f"Fig. 7, {bg}").name
        if db is not None:
            tr = [e for e in evals if e.case == "training"]
            name = _figure_name("fig7")
            figures[name] = plot_fig7(tr, out / f"{name}.png").name
        for bg in backgrounds:
            ex = strip_examples(est, bg, list(STRIP_POSES_DEG))
            caps = [
                f"true ({e.theta_true_deg[0]:.0f}, {e.theta_true_deg[1]:.0f})\n"
                f"est ({e.theta_hat_deg[0]:.0f}, {e.theta_hat_deg[1]:.0f})"
                for e in ex
            ]
            name = _figure_name("strip", bg)
            figures[name] = plot_strip(
                [e.frame for e in ex],
                [e.mask for e in ex],
                [e.render for e in ex],
                caps,
                out / f"{name}.png",
            ).name
    return rows, evals, figures


def run_main_job(
    preset: str,
    profile: Profile,
    base: ClosedLoopConfig,
    out: Path,
    target: Path,
    *,
    console: Console | None = None,
) -> dict[str, Any]:
    """The main job: pose model, Fig. 7, Table II and Fig. 8, into the run directory ``out``.

    1. build or reuse the cached database and the four networks of the preset;
    2. evaluate the segmentation and the pose estimator (Fig. 7);
    3. run Table II: the preset's sheath bends × trials × every compensator
       (:data:`~endoservo.experiments.presets.LOOP`);
    4. write ``results.json``, ``report.md``, the figures, the time series and the exact
       config (``config.json``).

    The run is built in a directory of its own in the cache and, once complete, published
    there and copied onto ``out`` (:mod:`endoservo.experiments.rundir`). An identical run
    (same preset, profile, loop config and endoservo source, and the same numerics) reuses
    the whole cached run directory.

    Parameters
    ----------
    preset
        ``quick``, ``default`` or ``paper``.
    profile
        The plant profile.
    base
        The closed-loop settings every trial starts from (checked against the plant).
    out, target
        ``--out`` as given, and as :func:`~endoservo.experiments.rundir.check_run_out`
        resolved and checked it: the directory that is replaced.
    console
        Where messages and progress go.

    Returns
    -------
    dict
        The run's ``results.json`` (the README documents its schema); ``cached`` tells
        whether it was reused.
    """
    from endoservo.estimation import saved_sha256
    from endoservo.experiments.closed_loop import COMPENSATORS
    from endoservo.experiments.pose_eval import evaluate_segmentation
    from endoservo.experiments.presets import (
        LOOP,
        cache_root,
        get_preset,
        preset_summary,
    )
    from endoservo.experiments.rundir import (
        check_replaceable,
        publish,
        source_hash,
        stage_copy,
        write_timeseries_csv,
    )
    from endoservo.experiments.table2 import rmse_reduction, run_table2, trial_count
    from endoservo.experiments.trajectories import SineTrajectory
    from endoservo.numerics import numerics_fingerprint
    from endoservo.parallel import worker_count
    from endoservo.plant.config import config_to_dict
    from endoservo.plots.fig8 import plot_fig8
    from endoservo.report import write_report
    from endoservo.scene import BUILTIN_BACKGROUNDS

    console = console or Console()
    pose_preset = get_preset(preset)
    start = time.perf_counter()
    loop = LOOP[preset]
    traj = SineTrajectory(periods=loop["periods"])
    config = {
        "version": __version__,
        "source": source_hash(),
        "preset": preset_summary(pose_preset),
        "profile": profile.to_dict(),
        "loop": loop,
        "closed_loop": config_to_dict(base),
        "trajectory": config_to_dict(traj),
        # the kernels decide the last bits of every vision result (endoservo.numerics)
        "numerics": numerics_fingerprint(),
    }
    key = hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()
    cached = cache_root() / "runs" / key[:16]
    if (cached / "results.json").is_file():
        stage = stage_copy(target, cached)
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
        return results

    est, model_path = load_estimator(None, preset, console=console)
    ensure_output_dir(cached.parent, "the run cache directory")
    # a directory of this process's own: two identical runs at once do not share one
    work = staging_dir(cached.parent, f".{cached.name}.")
    try:
        console.print("[bold]Fig. 7: pose estimation[/]")
        pose_rows, _, figures = run_pose_evaluation(
            est, preset, list(BUILTIN_BACKGROUNDS), work, console=console
        )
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
                profile.plant,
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
            write_timeseries_csv(work / f"timeseries_{comp}_{bend:03.0f}.csv", res.columns())
        lat = table.vision_latency_ms
        results = {
            "version": __version__,
            "preset": preset,
            "profile": profile.name,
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
        stage = stage_copy(target, work)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    try:
        publish(work, cached)  # first: the run is kept even if --out cannot be replaced
        check_replaceable(out, target)  # again: the user may have written there meanwhile
        replace_dir(stage, target)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        shutil.rmtree(work, ignore_errors=True)  # gone already once published
        raise
    return results


def loop_plot_name(bend_deg: float) -> str:
    """File name of the loop plot of one bend: ``loop_bend_090.png``, ``loop_bend_090.5.png``
    (:func:`~endoservo.experiments.rundir.bend_label`), so distinct bends never share."""
    from endoservo.experiments.rundir import bend_label

    return f"loop_bend_{bend_label(bend_deg)}.png"


def run_plant_loops(
    profile: Profile,
    bends_deg: Sequence[float],
    out: Path,
    recordings: Sequence[Recording | None] | None = None,
    *,
    console: Console | None = None,
) -> list[Path]:
    """The open-loop hysteresis loop of the reference sine at each bend, one plot each.

    Parameters
    ----------
    profile
        The plant profile.
    bends_deg
        The sheath bends (deg), already checked; their plots go to
        ``out /`` :func:`loop_plot_name` (``bend``).
    out
        The output directory (it must exist).
    recordings
        ``None``, or one entry per bend: a bench recording made at that bend, drawn in an
        extra panel over the model's simulation of its desired signal, or ``None``.
    console
        Where each written plot is announced.

    Returns
    -------
    list of Path
        The plots, in the order of ``bends_deg``.
    """
    from endoservo.errors import EndoservoError
    from endoservo.experiments.plant_sweep import run_open_loop
    from endoservo.plant.fit import evaluate_physics
    from endoservo.plots.loops import plot_open_loop

    recs = list(recordings) if recordings is not None else [None] * len(bends_deg)
    if len(recs) != len(bends_deg):
        raise EndoservoError(
            f"{len(recs)} recording(s) for {len(bends_deg)} bend(s); valid: one per bend"
        )
    console = console or Console()
    paths = []
    for bend, rec in zip(bends_deg, recs, strict=True):
        run = run_open_loop(profile.plant, bend)
        sim_rec = None
        if rec is not None:
            sim_rec = evaluate_physics(profile.plant, [rec], [bend])[0].simulated_deg
        path = plot_open_loop(run, out / loop_plot_name(bend), profile.name, rec, sim_rec)
        console.print(f"wrote {path}")
        paths.append(path)
    return paths
