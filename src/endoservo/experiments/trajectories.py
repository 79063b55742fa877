"""Master trajectories θ_d(t) for the joints.

The reference sine of the paper's Table II moves both joints at once over their full
ranges, θ1 ∈ [−5°, 50°] and θ2 ∈ [−50°, 50°], at :data:`REFERENCE_FREQUENCY_HZ` for 7
periods. The plant starts at rest at 0°, so the sine is blended in from 0 over the
first period with a raised-cosine window; metrics discard that first period anyway.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from endoservo.errors import EndoservoError, check_finite, check_int, check_positive, check_range

FloatArray = NDArray[np.float64]

#: Frequency of the reference sine (Hz), as in the bench recordings (≈0.2 Hz).
REFERENCE_FREQUENCY_HZ = 0.2
#: Joint ranges of the paper's database and experiments (deg).
THETA1_RANGE_DEG = (-5.0, 50.0)
THETA2_RANGE_DEG = (-50.0, 50.0)
#: The extra sheath bends of the paper's four configurations (Fig. 6(b), Table II), deg.
PAPER_BENDS_DEG = (0.0, 90.0, 180.0, 270.0)


@dataclass(frozen=True, kw_only=True)
class SineTrajectory:
    """A sine per joint: θ_j(t) = offset_j + amplitude_j·sin(2πft + phase_j).

    Attributes
    ----------
    amplitude_deg, offset_deg, phase_deg
        Per joint (deg). The defaults span the paper's ranges.
    frequency_hz
        Common frequency (Hz).
    periods
        Number of periods (the first is the blend-in, discarded by the metrics).
    """

    amplitude_deg: tuple[float, ...] = (27.5, 50.0)
    offset_deg: tuple[float, ...] = (22.5, 0.0)
    phase_deg: tuple[float, ...] = (0.0, 0.0)
    frequency_hz: float = REFERENCE_FREQUENCY_HZ
    periods: int = 7

    def __post_init__(self) -> None:
        for name in ("amplitude_deg", "offset_deg", "phase_deg"):
            value = getattr(self, name)
            if not isinstance(value, tuple | list):
                raise EndoservoError(
                    f"{name}={value!r} is not a sequence; valid: one value per joint, "
                    "e.g. (27.5, 50.0)"
                )
        n = len(self.amplitude_deg)
        if n == 0 or len(self.offset_deg) != n or len(self.phase_deg) != n:
            raise EndoservoError(
                "amplitude_deg, offset_deg and phase_deg must have one value per joint "
                f"(got {len(self.amplitude_deg)}, {len(self.offset_deg)}, {len(self.phase_deg)})"
            )
        for a, o in zip(self.amplitude_deg, self.offset_deg, strict=True):
            check_positive("amplitude_deg", a, allow_zero=True)
            check_range("offset_deg", o, -90.0, 90.0)
            if abs(o) + a > 90.0:
                raise EndoservoError(
                    f"offset_deg={o:g} with amplitude_deg={a:g} reaches {abs(o) + a:g}; "
                    "valid: |offset| + amplitude <= 90 deg"
                )
        for ph in self.phase_deg:
            check_finite("phase_deg", ph)
        check_range("frequency_hz", self.frequency_hz, 1e-3, 10.0)
        check_int("periods", self.periods, 2)

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return len(self.amplitude_deg)

    @property
    def period_s(self) -> float:
        """One period (s)."""
        return 1.0 / self.frequency_hz

    @property
    def duration_s(self) -> float:
        """Whole trajectory (s)."""
        return self.periods * self.period_s

    def sample(self, dt_s: float) -> tuple[FloatArray, FloatArray]:
        """Times (T,), s, and desired angles (T, J), deg, at the end of each step of ``dt_s``."""
        dt_s = check_range("dt_s", dt_s, 1e-5, 1.0, " s")
        steps = round(self.duration_s / dt_s)
        t = dt_s * np.arange(1, steps + 1)
        w = np.where(t < self.period_s, 0.5 * (1.0 - np.cos(np.pi * t / self.period_s)), 1.0)
        amp = np.asarray(self.amplitude_deg)
        off = np.asarray(self.offset_deg)
        ph = np.deg2rad(self.phase_deg)
        theta = off + amp * np.sin(2.0 * np.pi * self.frequency_hz * t[:, None] + ph)
        return t, w[:, None] * theta


def reference_sine(n_joints: int = 2, periods: int = 7) -> SineTrajectory:
    """The paper's reference sine for 2 joints, or a ±θ2-range sine for a 1-DOF plant."""
    if check_int("n_joints", n_joints, 1, 2) == 2:
        return SineTrajectory(periods=periods)
    return SineTrajectory(amplitude_deg=(50.0,), offset_deg=(0.0,), phase_deg=(0.0,),
                          periods=periods)  # fmt: skip
