"""Open-loop sweeps of a plant over sheath bends: the uncompensated rows of Table II.

Only the kinematic feed-forward acts (the paper's "without compensator"): the reference
sine goes through Eq. 1-6 to the motors, and the true joint angle is compared with it.
:func:`recording_row` compares a model's simulation of a bench recording with the
recording the same way, and :func:`fit_profile` identifies a plant profile from
recordings (``endoservo plant fit``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from endoservo.errors import EndoservoError
from endoservo.experiments.metrics import (
    hysteresis_size_deg,
    loop_area_deg2,
    loop_width_deg,
    rmse_deg,
)
from endoservo.experiments.trajectories import SineTrajectory, reference_sine
from endoservo.plant.config import PlantConfig
from endoservo.plant.fit import fit_bouc_wen, fit_physics
from endoservo.plant.profiles import Profile
from endoservo.plant.recordings import Recording, evaluated_mask
from endoservo.plant.tsm import TendonSheathPlant

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class OpenLoopRun:
    """One open-loop run at one bend: the arrays the metrics and plots are built from."""

    bend_deg: float
    t_s: FloatArray
    theta_d_deg: FloatArray
    theta_deg: FloatArray
    evaluated: NDArray[np.bool_]
    trajectory: SineTrajectory


def run_open_loop(
    config: PlantConfig, bend_deg: float, trajectory: SineTrajectory | None = None
) -> OpenLoopRun:
    """Run the trajectory open loop at one bend; the first period is marked not evaluated."""
    traj = trajectory or reference_sine(config.n_joints)
    t, theta_d = traj.sample(config.dt_s)
    plant = TendonSheathPlant(config, bend_deg)
    out = plant.simulate(theta_d)
    return OpenLoopRun(float(bend_deg), t, theta_d, out.theta_deg, t > traj.period_s, traj)


def metrics_rows(run: OpenLoopRun) -> list[dict[str, float | int]]:
    """One row per joint: bend, joint (1-based), hysteresis size, RMSE, loop width and area."""
    rows: list[dict[str, float | int]] = []
    periods = run.trajectory.periods - 1
    for j in range(run.theta_d_deg.shape[1]):
        d, a, m = run.theta_d_deg[:, j], run.theta_deg[:, j], run.evaluated
        rows.append({
            "bend_deg": run.bend_deg,
            "joint": j + 1,
            "hysteresis_size_deg": hysteresis_size_deg(d, a, m),
            "rmse_deg": rmse_deg(d, a, m),
            "loop_width_deg": loop_width_deg(d, a, m),
            "loop_area_deg2": loop_area_deg2(d, a, m, periods),
            "output_min_deg": float(a[m].min()),
            "output_max_deg": float(a[m].max()),
        })  # fmt: skip
    return rows


def sweep(
    config: PlantConfig, bends_deg: Sequence[float], trajectory: SineTrajectory | None = None
) -> list[dict[str, float | int]]:
    """:func:`metrics_rows` for each bend, in order."""
    rows: list[dict[str, float | int]] = []
    for b in bends_deg:
        rows.extend(metrics_rows(run_open_loop(config, b, trajectory)))
    return rows


def recording_row(
    rec: Recording, bend_deg: float, simulated_deg: FloatArray, fit_rmse_deg: float, model: str
) -> dict[str, Any]:
    """One row of ``plant fit`` / ``plant predict``: a model's simulation of a recording
    against the recording, both over its evaluated samples (after the first period of its
    desired signal, :func:`~endoservo.plant.recordings.evaluated_mask`)."""
    m = evaluated_mask(rec)
    return {
        "recording": rec.name,
        "bend_deg": float(bend_deg),
        "joint": 1,
        "model": model,
        "hysteresis_size_deg": hysteresis_size_deg(rec.desired_deg, simulated_deg, m),
        "measured_hysteresis_size_deg": hysteresis_size_deg(rec.desired_deg, rec.measured_deg, m),
        "rmse_deg": fit_rmse_deg,
    }


def check_distinct_names(recordings: Sequence[Recording]) -> None:
    """Refuse recordings that share a file name: the names key a fitted profile's
    per-recording entries (:func:`fit_profile`)."""
    names = [r.name for r in recordings]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise EndoservoError(
            f"recordings share the file name(s) {twice}, which key the fitted profile's "
            "per-recording entries; valid: recordings with distinct file names"
        )


def fit_profile(
    recordings: Sequence[Recording],
    bends_deg: Sequence[float],
    base: PlantConfig,
    *,
    name: str,
    bouc_wen: bool = True,
    global_samples: int = 32,
    local_starts: int = 2,
    max_evaluations: int = 120,
    progress: Callable[[int, float], None] | None = None,
) -> tuple[Profile, list[dict[str, Any]]]:
    """Identify one shared physics parameter set from recordings (only the bend differs)
    and package it as a plant profile, with one :func:`recording_row` per fit.

    Parameters
    ----------
    recordings, bends_deg
        The bench recordings and the sheath bend (deg) of each, in the same order. Their
        file names must differ: they key the profile's per-recording entries.
    base
        The plant the search starts from; its parameters outside the fit are kept.
    name
        The new profile's name.
    bouc_wen
        Also fit the Bouc–Wen model to each recording (one parameter set per bend, kept
        in the profile's ``fit`` record for comparison).
    global_samples, local_starts, max_evaluations, progress
        Passed to :func:`~endoservo.plant.fit.fit_physics`.

    Returns
    -------
    tuple
        The profile, and the rows: the physics model's per recording, then (with
        ``bouc_wen``) Bouc–Wen's.
    """
    check_distinct_names(recordings)
    names = [r.name for r in recordings]
    result = fit_physics(
        recordings, bends_deg, base, global_samples=global_samples, local_starts=local_starts,
        max_evaluations=max_evaluations, progress=progress,
    )  # fmt: skip
    rows = [recording_row(r, f.bend_deg, f.simulated_deg, f.rmse_deg, "physics")
            for r, f in zip(recordings, result.fits, strict=True)]  # fmt: skip
    bw_params: dict[str, dict[str, float]] = {}
    if bouc_wen:
        for rec, bend in zip(recordings, bends_deg, strict=True):
            bw = fit_bouc_wen(rec, bend)
            rows.append(recording_row(rec, bend, bw.fit.simulated_deg, bw.fit.rmse_deg, "bouc-wen"))
            bw_params[rec.name] = {"bend_deg": bend, **vars(bw.params)}
    profile = Profile(
        name=name,
        description="identified by `endoservo plant fit` from " + ", ".join(names),
        plant=result.config,
        fit={
            "recordings": [
                {"name": r.name, "bend_deg": b} for r, b in zip(recordings, bends_deg, strict=True)
            ],
            "rmse_deg": {f.recording: f.rmse_deg for f in result.fits},
            "evaluations": result.evaluations,
            "bouc_wen_per_recording": bw_params,
        },
    )
    return profile, rows
