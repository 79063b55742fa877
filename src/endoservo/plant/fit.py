"""Identification of plant parameters from open-loop recordings.

The physics model is fitted with **one shared parameter set** to any number of recordings,
each at its own (known) sheath bend: only the bend differs between them. That is what
lets it predict bends it never saw. The Bouc–Wen model has no bend input, so it is
fitted per recording, the classical per-configuration approach.

Method: a Sobol global search over log-scaled bounds, then trust-region least squares
(``scipy.optimize.least_squares``) from the best starting points, on the residual
measured − simulated at the recordings' sample times. The pretension is not identifiable
from angles alone (scaling every force leaves the kinematics unchanged), so it is held
at the base config's value, as are the geometry and the motors.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.stats import qmc

from endoservo.errors import EndoservoError, check_int, check_range
from endoservo.plant.boucwen import BoucWenParams, bouc_wen_response
from endoservo.plant.config import PlantConfig, TendonSheathParams, check_sheath_bend_deg
from endoservo.plant.recordings import Recording, resample_command
from endoservo.plant.tsm import TendonSheathPlant

FloatArray = NDArray[np.float64]

#: Fitted physics parameters and their (low, high) search bounds; all are searched in log.
PHYSICS_BOUNDS: dict[str, tuple[float, float]] = {
    "friction_coefficient": (0.01, 1.5),
    "routing_bend_deg": (10.0, 720.0),
    "tendon_ea_n": (50.0, 20000.0),
    "backbone_stiffness_nmm_per_rad": (0.01, 200.0),
    "joint_damping_nmms_per_rad": (1e-4, 10.0),
    "sheath_damping_ns_per_mm": (1e-3, 100.0),
}

#: Upper bounds of the search's sizes: each global sample and each least-squares
#: evaluation simulates every recording (seconds each), so larger values only make a
#: run that never ends, and a huge ``global_samples`` would make SciPy allocate the whole
#: Sobol sequence at once.
MAX_GLOBAL_SAMPLES = 4096
MAX_LOCAL_STARTS = 64
MAX_EVALUATIONS = 10000


@dataclass(frozen=True)
class RecordingFit:
    """How a model reproduces one recording.

    Attributes
    ----------
    recording
        The recording's file name.
    bend_deg
        The sheath bend it was recorded (and simulated) at, deg.
    simulated_deg
        The model's output at the recording's sample times (T,), deg.
    rmse_deg
        RMS of measured − simulated, deg.
    """

    recording: str
    bend_deg: float
    simulated_deg: FloatArray
    rmse_deg: float


@dataclass(frozen=True)
class PhysicsFit:
    """Result of :func:`fit_physics`: the identified config and the per-recording fits."""

    config: PlantConfig
    fits: tuple[RecordingFit, ...]
    evaluations: int


@dataclass(frozen=True)
class BoucWenFit:
    """Result of :func:`fit_bouc_wen` for one recording."""

    params: BoucWenParams
    fit: RecordingFit


def simulate_recording(config: PlantConfig, recording: Recording, bend_deg: float) -> FloatArray:
    """The physics plant's (1-DOF) output at the recording's sample times, deg.

    The recording's desired signal is resampled at the plant's rate and applied open
    loop from rest; the output is read back at the recording's times.
    """
    cfg = config if config.n_joints == 1 else dataclasses.replace(config, n_joints=1)
    t, cmd = resample_command(recording, cfg.dt_s)
    plant = TendonSheathPlant(cfg, bend_deg)
    traj = plant.simulate(cmd[:, None])
    return np.interp(recording.t_s, t, traj.theta_deg[:, 0], left=0.0)


def _rmse(a: FloatArray, b: FloatArray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))


def evaluate_physics(
    config: PlantConfig, recordings: Sequence[Recording], bends_deg: Sequence[float]
) -> tuple[RecordingFit, ...]:
    """Simulate each recording at its bend and compare with its measurement."""
    _check_inputs(recordings, bends_deg)
    out = []
    for rec, bend in zip(recordings, bends_deg, strict=True):
        sim = simulate_recording(config, rec, bend)
        out.append(RecordingFit(rec.name, float(bend), sim, _rmse(sim, rec.measured_deg)))
    return tuple(out)


def _check_inputs(recordings: Sequence[Recording], bends_deg: Sequence[float]) -> None:
    if len(recordings) == 0:
        raise EndoservoError("no recordings given; valid: at least one recording CSV")
    if len(recordings) != len(bends_deg):
        raise EndoservoError(
            f"{len(recordings)} recording(s) but {len(bends_deg)} --bend-deg value(s); "
            "valid: one bend per recording"
        )
    for b in bends_deg:
        check_sheath_bend_deg(b, "bend_deg")


def fit_physics(
    recordings: Sequence[Recording],
    bends_deg: Sequence[float],
    base: PlantConfig | None = None,
    *,
    parameters: Sequence[str] = tuple(PHYSICS_BOUNDS),
    global_samples: int = 32,
    local_starts: int = 2,
    max_evaluations: int = 120,
    seed: int = 0,
    progress: Callable[[int, float], None] | None = None,
) -> PhysicsFit:
    """Identify one shared tendon-sheath parameter set from recordings at known bends.

    Parameters
    ----------
    recordings, bends_deg
        The recordings and the bend (deg) each was recorded at.
    base
        Config whose other fields (pretension, geometry, motors, dt) are kept; its values
        of the fitted parameters are one of the starting points. Default: the ``paper``
        profile's, as for ``endoservo plant fit`` (from ``PlantConfig()``'s soft tendons
        the default search stops far from a known truth).
    parameters
        Which :class:`TendonSheathParams` fields to fit (keys of :data:`PHYSICS_BOUNDS`).
    global_samples
        Sobol points of the global search, 0 (to skip it) to :data:`MAX_GLOBAL_SAMPLES`.
        A power of 2 keeps the Sobol sequence's balance properties; any other count is
        taken too, as the sequence's first points.
    local_starts
        Least-squares runs, from the best global points (the base is always one), 1 to
        :data:`MAX_LOCAL_STARTS`.
    max_evaluations
        Evaluations per least-squares run (SciPy's ``max_nfev``), 1 to
        :data:`MAX_EVALUATIONS`: these do not count the finite-difference Jacobian, so a
        run may simulate up to (1 + len(parameters)) times as often.
    seed
        Seed of the Sobol sequence.
    progress
        Called as ``progress(evaluations, best_rmse_deg)`` after each evaluation.
    """
    _check_inputs(recordings, bends_deg)
    if base is None:
        from endoservo.plant.profiles import load_profile

        base = load_profile("paper").plant
    unknown = [p for p in parameters if p not in PHYSICS_BOUNDS]
    if unknown or not parameters:
        raise EndoservoError(
            f"parameters={list(parameters)!r} invalid; valid: a non-empty subset of "
            f"{list(PHYSICS_BOUNDS)}"
        )
    check_int("global_samples", global_samples, 0, MAX_GLOBAL_SAMPLES)
    check_int("local_starts", local_starts, 1, MAX_LOCAL_STARTS)
    check_int("max_evaluations", max_evaluations, 1, MAX_EVALUATIONS)
    check_int("seed", seed, 0)
    names = list(parameters)
    lo = np.log([PHYSICS_BOUNDS[p][0] for p in names])
    hi = np.log([PHYSICS_BOUNDS[p][1] for p in names])
    base_cfg = dataclasses.replace(base, n_joints=1)
    measured = np.concatenate([r.measured_deg for r in recordings])
    count = [0]
    best = [np.inf]

    def config_of(x: FloatArray) -> PlantConfig:
        values = dict(zip(names, np.exp(x).tolist(), strict=True))
        return dataclasses.replace(base_cfg, tendon=dataclasses.replace(base_cfg.tendon, **values))

    def residual(x: FloatArray) -> FloatArray:
        cfg = config_of(np.clip(x, lo, hi))
        sims = [simulate_recording(cfg, r, b) for r, b in zip(recordings, bends_deg, strict=True)]
        res = np.concatenate(sims) - measured
        count[0] += 1
        best[0] = min(best[0], float(np.sqrt(np.mean(res**2))))
        if progress is not None:
            progress(count[0], best[0])
        return res

    # a base value outside the bounds (e.g. no sheath damping, 0) starts at the bound
    values = np.maximum([getattr(base.tendon, p) for p in names], np.finfo(float).tiny)
    x_base = np.clip(np.log(values), lo, hi)
    starts = [x_base]
    if global_samples > 0:
        with warnings.catch_warnings():  # a count that is not a power of 2 is documented
            warnings.filterwarnings("ignore", "The balance properties of Sobol", UserWarning)
            unit = qmc.Sobol(len(names), seed=seed).random(global_samples)
        pts = lo + unit * (hi - lo)
        costs = [float(np.sum(residual(x) ** 2)) for x in pts]
        starts += [pts[i] for i in np.argsort(costs)[: max(local_starts - 1, 0)]]
    best_x, best_cost = x_base, np.inf
    for x0 in starts[:local_starts]:
        sol = least_squares(residual, x0, bounds=(lo, hi), diff_step=1e-3, max_nfev=max_evaluations)
        if sol.cost < best_cost:
            best_x, best_cost = sol.x, sol.cost
    fitted = dataclasses.replace(config_of(best_x), n_joints=base.n_joints)
    return PhysicsFit(
        config=fitted, fits=evaluate_physics(fitted, recordings, bends_deg), evaluations=count[0]
    )


def fit_bouc_wen(
    recording: Recording,
    bend_deg: float,
    initial: BoucWenParams | None = None,
    *,
    max_evaluations: int = 400,
    dt_s: float = 0.001,
) -> BoucWenFit:
    """Fit the Bouc–Wen model to one recording (it has no bend input: one fit per bend).

    Starts from ``initial`` (default: the authors' parameters) and from a backlash-like
    guess, and keeps the better least-squares solution.

    Parameters
    ----------
    recording
        The recording to fit.
    bend_deg
        The sheath bend it was recorded at, deg (kept in the result only).
    initial
        The first starting point.
    max_evaluations
        Evaluations per least-squares run (SciPy's ``max_nfev``), 1 to
        :data:`MAX_EVALUATIONS`.
    dt_s
        Time step the command is resampled at, s.
    """
    check_sheath_bend_deg(bend_deg, "bend_deg")
    check_int("max_evaluations", max_evaluations, 1, MAX_EVALUATIONS)
    check_range("dt_s", dt_s, 1e-5, 0.1, " s")
    t, cmd = resample_command(recording, dt_s)
    lo = np.array([1e-4, -10.0, -10.0, 1.0, 0.0, 0.0])
    hi = np.array([10.0, 10.0, 10.0, 20.0, 3.0, 200.0])

    def simulate(x: FloatArray) -> FloatArray:
        p = BoucWenParams(a=x[0], beta=x[1], gamma=x[2], n=x[3], alpha=x[4], beta_s=x[5])
        out, _ = bouc_wen_response(cmd, p)
        return np.interp(recording.t_s, t, out, left=0.0)

    def residual(x: FloatArray) -> FloatArray:
        r = simulate(x) - recording.measured_deg
        return np.where(np.isfinite(r), r, 1e3)

    guesses = [(initial or BoucWenParams()).as_array(), np.array([0.1, 0.5, 0.5, 2.0, 1.0, 50.0])]
    best = None
    for g in guesses:
        sol = least_squares(residual, np.clip(g, lo, hi), bounds=(lo, hi), max_nfev=max_evaluations)
        if best is None or sol.cost < best.cost:
            best = sol
    assert best is not None
    x = best.x
    params = BoucWenParams(a=x[0], beta=x[1], gamma=x[2], n=x[3], alpha=x[4], beta_s=x[5])
    sim = simulate(x)
    return BoucWenFit(params, RecordingFit(recording.name, float(bend_deg), sim,
                                           _rmse(sim, recording.measured_deg)))  # fmt: skip


def tendon_params_summary(params: TendonSheathParams) -> dict[str, float]:
    """The fitted fields of a parameter set, for printing."""
    return {p: float(getattr(params, p)) for p in PHYSICS_BOUNDS}
