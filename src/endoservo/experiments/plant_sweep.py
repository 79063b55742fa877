"""Open-loop sweeps of a plant over sheath bends: the uncompensated rows of Table II.

Only the kinematic feed-forward acts (the paper's "without compensator"): the reference
sine goes through Eq. 1-6 to the motors, and the true joint angle is compared with it.
:func:`recording_row` compares a model's simulation of a bench recording with the
recording the same way.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from endoservo.experiments.metrics import (
    hysteresis_size_deg,
    loop_area_deg2,
    loop_width_deg,
    rmse_deg,
)
from endoservo.experiments.trajectories import SineTrajectory, reference_sine
from endoservo.plant.config import PlantConfig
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
