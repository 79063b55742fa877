"""Metrics of tracking and hysteresis (DESIGN.md §4), on arrays; no plotting here.

All functions take the desired angle ``theta_d_deg`` and the true angle ``theta_deg`` of
one joint as (T,) arrays in degrees, plus a boolean mask of the evaluated samples (the
first period is discarded by the caller). The error is e = θ_d − θ.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from endoservo.errors import EndoservoError

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Number of θ_d bins used to compare the ascending and descending branches.
LOOP_BINS = 40


def _checked(theta_d_deg: FloatArray, theta_deg: FloatArray, mask: BoolArray | None):
    d = np.asarray(theta_d_deg, dtype=np.float64)
    a = np.asarray(theta_deg, dtype=np.float64)
    if d.shape != a.shape or d.ndim != 1:
        raise EndoservoError(
            f"metrics need two (T,) arrays of equal shape, got {d.shape}, {a.shape}"
        )
    m = np.ones(d.shape, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if m.shape != d.shape or not m.any():
        raise EndoservoError("metrics mask must match the signals and select at least one sample")
    return d, a, m


def check_evaluated_mask(evaluated_mask: object, t_s: FloatArray) -> BoolArray:
    """The mask of a trial's evaluated ticks as a bool array, checked against its times.

    Raises :class:`EndoservoError` unless it has the shape of ``t_s`` (T,) and selects at
    least one tick.
    """
    m = np.asarray(evaluated_mask, dtype=bool)
    if m.shape != np.shape(t_s) or not m.any():
        raise EndoservoError(
            f"evaluated_mask has shape {m.shape}; expected {np.shape(t_s)} selecting >= 1 tick"
        )
    return m


def hysteresis_size_deg(
    theta_d_deg: FloatArray, theta_deg: FloatArray, mask: BoolArray | None = None
) -> float:
    """Peak-to-peak error max(e) − min(e) over the masked samples (the paper's definition)."""
    d, a, m = _checked(theta_d_deg, theta_deg, mask)
    e = d[m] - a[m]
    return float(e.max() - e.min())


def rmse_deg(
    theta_d_deg: FloatArray, theta_deg: FloatArray, mask: BoolArray | None = None
) -> float:
    """RMS of e = θ_d − θ over the masked samples."""
    d, a, m = _checked(theta_d_deg, theta_deg, mask)
    return float(np.sqrt(np.mean((d[m] - a[m]) ** 2)))


def loop_width_deg(
    theta_d_deg: FloatArray, theta_deg: FloatArray, mask: BoolArray | None = None
) -> float:
    """Largest gap between the descending and the ascending branch at equal θ_d (deg).

    The masked samples are split by the sign of dθ_d; each branch's output is averaged in
    :data:`LOOP_BINS` bins of θ_d over the central 90 % of its range, and the largest
    (descending − ascending) difference over bins that both branches visit is returned.
    Positive for a lagging (clockwise in θ_d–θ) loop; 0 without hysteresis.
    """
    d, a, m = _checked(theta_d_deg, theta_deg, mask)
    rate = np.gradient(d)
    lo, hi = np.percentile(d[m], [5.0, 95.0])
    if hi <= lo:
        return 0.0
    edges = np.linspace(lo, hi, LOOP_BINS + 1)
    idx = np.clip(np.digitize(d, edges) - 1, 0, LOOP_BINS - 1)
    inside = m & (d >= lo) & (d <= hi)
    widths = []
    for b in range(LOOP_BINS):
        up = inside & (idx == b) & (rate > 0)
        down = inside & (idx == b) & (rate < 0)
        if up.any() and down.any():
            widths.append(a[down].mean() - a[up].mean())
    return float(max(widths)) if widths else 0.0


def loop_area_deg2(
    theta_d_deg: FloatArray,
    theta_deg: FloatArray,
    mask: BoolArray | None = None,
    periods: float = 1.0,
) -> float:
    """Area enclosed by the θ_d–θ loop, per period (deg²): |∮ θ dθ_d| / periods."""
    d, a, m = _checked(theta_d_deg, theta_deg, mask)
    dd = np.diff(d[m])
    mid = 0.5 * (a[m][1:] + a[m][:-1])
    return float(abs(np.sum(mid * dd)) / periods)
