"""How well a controller that knew the plant could track under a correction limit.

Table II's encoder bounds show what the paper's PID reaches with a perfect measurement.
This module asks a stronger question: what would a controller reach that knows the
plant exactly (its model, its full internal state, the sheath's bend) and sees the master
trajectory ``horizon_ticks`` ahead, but whose command must stay within
``lead_limit_deg`` of θ_d, as every compensator here is limited (|θ_c − θ_d| = |f|)?

At every control tick the inversion chooses the correction f that, held for the next
``horizon_ticks`` as the compensators hold theirs (θ_c = θ_d + f along the desired path),
brings the joint to θ_d at the end of the horizon. It finds f by a damped fixed-point
iteration on look-ahead simulations of the plant itself
(:meth:`~endoservo.plant.tsm.TendonSheathPlant.snapshot` and ``restore``), applies
θ_d + f for one tick, and repeats (receding horizon). f is clamped to
``±lead_limit_deg`` and the command to the joint range.

This is an oracle for analysis, not a compensator: no real controller has the plant's
state. It is greedy, so it bounds nothing rigorously; it shows how much of a miss is due
to the limit rather than to the controller. Without a limit the iteration can run away
(f grows until the command saturates at the joint range), so keep one.
``scripts/bounds_at_270.py`` uses it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from endoservo.control.compensator import HARD_LIMIT_DEG
from endoservo.errors import EndoservoError, check_int, check_positive, check_range
from endoservo.experiments.closed_loop import check_trajectory
from endoservo.experiments.metrics import check_evaluated_mask, hysteresis_size_deg, rmse_deg
from endoservo.plant.tsm import TendonSheathPlant

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class InversionResult:
    """One preview-inversion trial (T ticks, J joints).

    Attributes
    ----------
    t_s
        Times (T,), s.
    theta_d_deg
        Desired angles (T, J), deg.
    theta_deg
        True joint angles after each tick (T, J), deg.
    theta_cmd_deg
        The commands applied (T, J), deg; ``|θ_cmd − θ_d| <= lead_limit_deg``.
    lead_limit_deg
        The limit the commands kept (``None``: the joint range only).
    horizon_ticks
        The preview horizon.
    """

    t_s: FloatArray
    theta_d_deg: FloatArray
    theta_deg: FloatArray
    theta_cmd_deg: FloatArray
    lead_limit_deg: float | None
    horizon_ticks: int

    def metrics(self, evaluated_mask: NDArray[np.bool_]) -> list[dict[str, Any]]:
        """Per joint: ``joint`` (1-based), ``hysteresis_size_deg``, ``rmse_deg`` and
        ``max_abs_lead_deg`` (max |θ_cmd − θ_d|) over the masked ticks."""
        m = check_evaluated_mask(evaluated_mask, self.t_s)
        rows = []
        for j in range(self.theta_deg.shape[1]):
            d, a = self.theta_d_deg[:, j], self.theta_deg[:, j]
            lead = np.abs(self.theta_cmd_deg[m, j] - d[m])
            rows.append({
                "joint": j + 1,
                "hysteresis_size_deg": hysteresis_size_deg(d, a, m),
                "rmse_deg": rmse_deg(d, a, m),
                "max_abs_lead_deg": float(lead.max()),
            })  # fmt: skip
        return rows


def preview_inversion(
    plant: TendonSheathPlant,
    trajectory: Any,
    *,
    horizon_ticks: int = 100,
    lead_limit_deg: float | None = 15.0,
    gain: float = 0.5,
    max_iterations: int = 6,
    tolerance_deg: float = 0.02,
    progress: Callable[[int, int], None] | None = None,
) -> InversionResult:
    """Track ``trajectory`` by receding-horizon inversion of the plant itself (module doc).

    Parameters
    ----------
    plant
        The plant; it is reset first and simulated ahead at every tick (its state is
        restored after each look-ahead, so it ends as if only the applied commands ran).
    trajectory
        A :class:`~endoservo.experiments.trajectories.SineTrajectory`, or
        ``(t_s (T,), theta_d_deg (T, J))`` at the plant's dt.
    horizon_ticks
        Preview: f held for this many ticks must bring θ to θ_d at their end (>= 1).
    lead_limit_deg
        Largest |f| = |θ_c − θ_d|, deg (> 0), or ``None`` for the joint range alone.
    gain
        Step of the fixed-point iteration on the look-ahead error, in (0, 2].
    max_iterations
        Look-aheads per tick (>= 1).
    tolerance_deg
        Stop iterating when every joint's look-ahead error is below this, deg (> 0).
    progress
        Called as ``progress(ticks_done, ticks_total)`` every 1000 ticks and at the end.

    Returns
    -------
    InversionResult
    """
    if not isinstance(plant, TendonSheathPlant):
        raise EndoservoError(f"plant={plant!r} is not a TendonSheathPlant (needs snapshot)")
    horizon = check_int("horizon_ticks", horizon_ticks, 1, 100_000)
    if lead_limit_deg is not None:
        check_positive("lead_limit_deg", lead_limit_deg)
    step_gain = check_range("gain", gain, 1e-6, 2.0)
    iterations = check_int("max_iterations", max_iterations, 1, 1000)
    tol = check_positive("tolerance_deg", tolerance_deg)
    t_s, theta_d = check_trajectory(trajectory, plant)
    n_ticks, n_j = theta_d.shape
    lead = np.inf if lead_limit_deg is None else float(lead_limit_deg)
    # The desired path over every horizon, holding the last sample past the end.
    ahead = np.vstack([theta_d, np.repeat(theta_d[-1:], horizon - 1, axis=0)])

    plant.reset()
    theta = np.empty((n_ticks, n_j))
    cmd_log = np.empty((n_ticks, n_j))
    f = np.zeros(n_j)
    for k in range(n_ticks):
        path = ahead[k : k + horizon]  # θ_d at the ticks the look-ahead commands
        target = path[-1]  # θ_d at the last of them, whose step gives the reached angle
        state = plant.snapshot()
        for _ in range(iterations):
            cmd = np.clip(path + f, -HARD_LIMIT_DEG, HARD_LIMIT_DEG)
            reached = plant.simulate(cmd).theta_deg[-1]
            plant.restore(state)
            err = target - reached
            if np.abs(err).max() < tol:
                break
            f_next = np.clip(f + step_gain * err, -lead, lead)
            if np.array_equal(f_next, f):  # held at the limit: nothing left to try
                break
            f = f_next
        cmd_log[k] = np.clip(theta_d[k] + f, -HARD_LIMIT_DEG, HARD_LIMIT_DEG)
        theta[k] = plant.step(cmd_log[k]).theta_deg
        if progress is not None and ((k + 1) % 1000 == 0 or k + 1 == n_ticks):
            progress(k + 1, n_ticks)
    return InversionResult(
        t_s=t_s,
        theta_d_deg=theta_d,
        theta_deg=theta,
        theta_cmd_deg=cmd_log,
        lead_limit_deg=lead_limit_deg,
        horizon_ticks=horizon,
    )
