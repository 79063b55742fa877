"""The paper's Table II: hysteresis size and RMSE per sheath configuration and compensator.

Every compensator runs in the same process on the same plant, trajectory and camera:
``none`` (kinematic feed-forward only), ``vision-pid`` (the paper's compensator, fed by
the pose estimator), ``encoder-pid-30hz`` and ``encoder-pid-1khz`` (bounds: an encoder
cannot be used in surgery) and ``model-ff`` (a hysteresis model identified at 0° and
inverted: the prior work that breaks when the sheath changes).

Trials differ only in what is random: the camera's per-frame noise, exposure and white
balance. The plant is deterministic, so trials of a compensator that does not use the
camera are identical; they are run once and counted for every trial. As in the paper,
the reported hysteresis size is the maximum over trials and the RMSE the mean.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from endoservo.errors import EndoservoError, check_int
from endoservo.experiments.closed_loop import (
    VISION_COMPENSATORS,
    ClosedLoopConfig,
    ClosedLoopResult,
    closed_loop_metrics,
    evaluated_latency_ms,
    run_closed_loop,
    sine_evaluation_mask,
)
from endoservo.experiments.sensors import SimulatedCamera, trial_frame_offset
from endoservo.experiments.trajectories import SineTrajectory
from endoservo.parallel import LOOP_TORCH_THREADS, run_tasks, torch_threads
from endoservo.plant.config import PlantConfig, check_sheath_bend_deg
from endoservo.plant.tsm import TendonSheathPlant
from endoservo.scene import EndoscopeRenderer, SceneConfig

#: The paper's Table II: (sheath_deg, compensator, joint) -> (hysteresis size, RMSE), deg.
PAPER_TABLE2: dict[tuple[float, str, int], tuple[float, float]] = {
    (0.0, "none", 1): (17.0, 8.03),
    (0.0, "none", 2): (23.0, 7.97),
    (90.0, "none", 1): (18.0, 8.20),
    (90.0, "none", 2): (17.0, 11.64),
    (180.0, "none", 1): (30.0, 9.57),
    (180.0, "none", 2): (28.0, 13.99),
    (270.0, "none", 1): (19.0, 11.18),
    (270.0, "none", 2): (30.0, 12.51),
    (0.0, "vision-pid", 1): (8.0, 2.99),
    (0.0, "vision-pid", 2): (9.0, 3.37),
    (90.0, "vision-pid", 1): (7.0, 2.96),
    (90.0, "vision-pid", 2): (7.0, 4.38),
    (180.0, "vision-pid", 1): (9.0, 3.51),
    (180.0, "vision-pid", 2): (8.0, 3.28),
    (270.0, "vision-pid", 1): (8.0, 5.46),
    (270.0, "vision-pid", 2): (12.0, 4.94),
}

FloatArray = NDArray[np.float64]


class _OffsetRenderer:
    """A renderer whose frame indices start at an offset (one offset per trial)."""

    def __init__(self, renderer: EndoscopeRenderer, offset: int) -> None:
        self._r = renderer
        self._offset = offset

    def render(self, theta1_deg, theta2_deg, theta1_vel_deg_s, theta2_vel_deg_s, frame_index):
        return self._r.render(
            theta1_deg, theta2_deg, theta1_vel_deg_s, theta2_vel_deg_s, self._offset + frame_index
        )


def run_trial(
    plant_config: PlantConfig,
    sheath_deg: float,
    config: ClosedLoopConfig,
    trajectory: SineTrajectory | tuple[np.ndarray, np.ndarray],
    *,
    estimator: Any = None,
    background: str | Path = "colon",
    scene: SceneConfig | None = None,
    trial: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> ClosedLoopResult:
    """One closed-loop trial at one sheath bend, with the simulated endoscope when needed."""
    plant = TendonSheathPlant(plant_config, sheath_deg)
    camera = None
    renderer = None
    if config.compensator in VISION_COMPENSATORS or (config.observe_vision and estimator):
        renderer = EndoscopeRenderer(
            scene or SceneConfig(), background=background, seed=0, background_seed=0
        )
        camera = SimulatedCamera(
            _OffsetRenderer(renderer, trial_frame_offset(trial)),
            plant,
            # the frames come every period_ticks (33 ticks, not 1/30 s): blur from that
            frame_period_s=config.vision_schedule().period_s,
        )
    try:
        return run_closed_loop(
            plant,
            trajectory,
            config,
            camera=camera,
            estimator=estimator if camera else None,
            progress=progress,
        )
    finally:
        if renderer is not None:
            renderer.close()


@dataclass(frozen=True)
class Table2Result:
    """Per-trial rows, the aggregated Table II rows, one example trial per cell, and the
    estimate wall times (ms) of the evaluated frames of every vision trial (all trials of
    every vision compensator, in trial order)."""

    trial_rows: list[dict[str, Any]]
    rows: list[dict[str, Any]]
    examples: dict[tuple[float, str], ClosedLoopResult]
    vision_latency_ms: FloatArray


def aggregate(trial_rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Table II cells: hysteresis size = max over trials, RMSE = mean over trials."""
    cells: dict[tuple[float, str, int], list[dict[str, Any]]] = {}
    for r in trial_rows:
        cells.setdefault((r["sheath_deg"], r["compensator"], r["joint"]), []).append(r)
    out = []
    for (bend, comp, joint), rs in cells.items():
        est = [r["estimation_rmse_deg"] for r in rs if r["estimation_rmse_deg"] is not None]
        paper = PAPER_TABLE2.get((bend, comp, joint))
        out.append(
            {
                "sheath_deg": bend,
                "compensator": comp,
                "joint": joint,
                "hysteresis_size_deg": max(r["hysteresis_size_deg"] for r in rs),
                "rmse_deg": float(np.mean([r["rmse_deg"] for r in rs])),
                "loop_width_deg": float(np.mean([r["loop_width_deg"] for r in rs])),
                "estimation_rmse_deg": float(np.mean(est)) if est else None,
                "max_abs_correction_deg": max(r["max_abs_correction_deg"] for r in rs),
                "trials": len(rs),
                "paper_hysteresis_size_deg": paper[0] if paper else None,
                "paper_rmse_deg": paper[1] if paper else None,
            }
        )
    return out


def rmse_reduction(
    rows: Sequence[dict[str, Any]], compensators: Sequence[str] = VISION_COMPENSATORS
) -> list[dict]:
    """Per compensator, bend and joint: 1 − RMSE(compensator) / RMSE(none), as a fraction."""
    base = {
        (r["sheath_deg"], r["joint"]): r["rmse_deg"] for r in rows if r["compensator"] == "none"
    }
    out = []
    for comp in compensators:
        for r in rows:
            key = (r["sheath_deg"], r["joint"])
            if r["compensator"] == comp and key in base and base[key] > 0:
                out.append(
                    {
                        "compensator": comp,
                        "sheath_deg": key[0],
                        "joint": key[1],
                        "rmse_reduction": 1.0 - r["rmse_deg"] / base[key],
                    }
                )
    return out


def _trial_task(
    estimator: Any,
    plant_config: PlantConfig,
    bend: float,
    cfg: ClosedLoopConfig,
    trajectory: SineTrajectory,
    background: str | Path,
    trial: int,
    *,
    emit: Callable[[Any], None] | None,
) -> ClosedLoopResult:
    """One Table II trial (a :func:`~endoservo.parallel.run_tasks` task)."""
    return run_trial(
        plant_config, bend, cfg, trajectory, estimator=estimator, background=background, trial=trial
    )


def runs_per_bend(compensator: str, trials: int) -> int:
    """How often :func:`run_table2` runs ``compensator`` at each bend: ``trials`` times
    for a vision compensator, once for a deterministic baseline (its rows are repeated)."""
    return trials if compensator in VISION_COMPENSATORS else 1


def trial_count(n_bends: int, compensators: Sequence[str], trials: int) -> int:
    """How many closed-loop trials :func:`run_table2` runs (:func:`runs_per_bend`)."""
    return n_bends * sum(runs_per_bend(c, trials) for c in compensators)


def run_table2(
    plant_config: PlantConfig,
    bends_deg: Sequence[float],
    compensators: Sequence[str],
    trials: int,
    base: ClosedLoopConfig,
    trajectory: SineTrajectory,
    *,
    estimator: Any = None,
    background: str | Path = "colon",
    on_trial: Callable[[str], None] | None = None,
    jobs: int = 1,
) -> Table2Result:
    """Run every (bend, compensator, trial) cell; see the module docstring.

    ``on_trial`` is called with each trial's label as it finishes. With ``jobs > 1`` the
    trials run in that many spawned processes (:func:`~endoservo.parallel.run_tasks`).
    Every trial's estimator runs on :data:`~endoservo.parallel.LOOP_TORCH_THREADS` torch
    threads, here or in a worker (a one-frame forward pass gives the same features on
    any number of threads). Each trial is self-contained (its own plant, renderer and camera
    noise, seeded by its index), so the rows do not depend on ``jobs``; only the measured
    latency does.
    """
    check_int("jobs", jobs, 1)
    check_int("trials", trials, 1)
    bends = [check_sheath_bend_deg(b, "bends_deg") for b in bends_deg]
    for name, values in (("bends_deg", bends), ("compensators", list(compensators))):
        if not values or len(set(values)) != len(values):
            # a repeat would count its cell's trials twice and overwrite its example
            raise EndoservoError(
                f"{name}={values!r} is invalid; valid: at least one value, none repeated"
            )
    cells: list[tuple[float, str, int, ClosedLoopConfig]] = []
    for bend in bends:
        for comp in compensators:
            cfg = dataclasses.replace(base, compensator=comp, observe_vision=False)
            runs = runs_per_bend(comp, trials)
            cells += [(float(bend), comp, k, dataclasses.replace(cfg, seed=k)) for k in range(runs)]
    # Only the metrics of a trial are kept, and its time series when it is its cell's
    # first trial (the example the figures draw).
    cell_rows: list[list[dict[str, Any]]] = [[] for _ in cells]
    cell_latency: list[FloatArray] = [np.zeros(0) for _ in cells]
    examples: dict[tuple[float, str], ClosedLoopResult] = {}

    def record(i: int, res: ClosedLoopResult) -> None:
        bend, comp, k, _ = cells[i]
        mask = sine_evaluation_mask(res.t_s, trajectory)
        cell_rows[i] = closed_loop_metrics(res, mask)
        if comp in VISION_COMPENSATORS:
            cell_latency[i] = evaluated_latency_ms(res, mask)
        if k == 0:
            examples[(bend, comp)] = res
        if on_trial is not None:
            runs = runs_per_bend(comp, trials)
            on_trial(f"{comp} at {bend:g}°, trial {k + 1}/{runs}")

    with torch_threads(LOOP_TORCH_THREADS):  # for the trials that run in this process
        run_tasks(
            _trial_task,
            [(plant_config, bend, cfg, trajectory, background, k) for bend, _, k, cfg in cells],
            context=estimator,
            jobs=jobs,
            worker_threads=LOOP_TORCH_THREADS,
            on_done=record,
        )
    trial_rows: list[dict[str, Any]] = []
    for (bend, comp, k, _), rows in zip(cells, cell_rows, strict=True):
        needs_camera = comp in VISION_COMPENSATORS
        for copy in range(1 if needs_camera else trials):
            for r in rows:
                trial_rows.append({"sheath_deg": bend, "trial": k if needs_camera else copy, **r})
    ordered = {key: examples[key] for key in dict.fromkeys((b, c) for b, c, _, _ in cells)}
    return Table2Result(trial_rows, aggregate(trial_rows), ordered, np.concatenate(cell_latency))
