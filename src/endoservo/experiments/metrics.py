"""Metrics of tracking and hysteresis (DESIGN.md §4), on arrays; no plotting here.

All functions take the desired angle ``theta_d_deg`` and the true angle ``theta_deg`` of
one joint as (T,) arrays in degrees, plus a boolean mask of the evaluated samples (the
first period is discarded by the caller). The error is e = θ_d − θ.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from endoservo.errors import EndoservoError, check_positive

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Number of θ_d levels at which the ascending and descending branches are compared.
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
    for name, x in (("theta_d_deg", d), ("theta_deg", a)):
        bad = np.flatnonzero(m & ~np.isfinite(x))
        if bad.size:
            raise EndoservoError(
                f"metrics: {name}[{bad[0]}]={x[bad[0]]} is not finite; valid: finite angles "
                "at every evaluated sample"
            )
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

    The masked samples are cut into runs of strictly rising or strictly falling θ_d (a
    step counts when both its samples are masked). Each run's θ is interpolated linearly
    at :data:`LOOP_BINS` levels of θ_d evenly spread between the 5th and the 95th
    percentiles of the masked θ_d, and averaged per branch over the runs that span a
    level. The
    (descending − ascending) gap of largest magnitude over the levels that both branches
    reach is returned with its sign: positive for a lagging loop (traversed counter-clockwise
    in the θ_d–θ plane),
    negative for a leading one (an over-compensated joint), 0 without hysteresis.
    Comparing at equal θ_d, rather than bin means of samples that sit at different θ_d on
    the two branches, gives θ = θ_d exactly 0. (DESIGN.md words the width as ascending
    minus descending; the sign here is the other way, so that the usual lagging loop of a
    tendon-sheath joint has a positive width.)
    """
    d, a, m = _checked(theta_d_deg, theta_deg, mask)
    lo, hi = np.percentile(d[m], [5.0, 95.0])
    if hi <= lo:
        return 0.0
    levels = lo + (np.arange(LOOP_BINS) + 0.5) * ((hi - lo) / LOOP_BINS)
    sums = {1: np.zeros(LOOP_BINS), -1: np.zeros(LOOP_BINS)}
    counts = {1: np.zeros(LOOP_BINS), -1: np.zeros(LOOP_BINS)}
    # sign of each step k -> k+1, 0 where θ_d is flat or a sample is not evaluated
    step = np.where(m[:-1] & m[1:], np.sign(np.diff(d)), 0.0)
    cuts = np.flatnonzero(np.diff(step) != 0) + 1
    for first, end in zip(np.r_[0, cuts], np.r_[cuts, step.size], strict=True):
        sign = int(step[first])
        if sign == 0:
            continue
        xs, ys = d[first : end + 1], a[first : end + 1]  # steps first..end-1 join these
        if sign < 0:
            xs, ys = xs[::-1], ys[::-1]
        spans = (levels >= xs[0]) & (levels <= xs[-1])
        sums[sign][spans] += np.interp(levels[spans], xs, ys)
        counts[sign][spans] += 1.0
    both = (counts[1] > 0) & (counts[-1] > 0)
    if not both.any():
        return 0.0
    gaps = sums[-1][both] / counts[-1][both] - sums[1][both] / counts[1][both]
    return float(gaps[np.argmax(np.abs(gaps))])


def loop_area_deg2(
    theta_d_deg: FloatArray,
    theta_deg: FloatArray,
    mask: BoolArray | None = None,
    periods: float = 1.0,
) -> float:
    """Area enclosed by the θ_d–θ loop, per period (deg²): |∮ θ dθ_d| / periods."""
    d, a, m = _checked(theta_d_deg, theta_deg, mask)
    periods = check_positive("periods", periods)
    dd = np.diff(d[m])
    mid = 0.5 * (a[m][1:] + a[m][:-1])
    return float(abs(np.sum(mid * dd)) / periods)
