"""Kinematics of the coupled tendon-sheath rolling joint (paper §II-A-b, Eq. 1-6).

Each joint is a rolling joint driven by an antagonistic wire pair a (pulling side for
positive angles) and b (releasing side). With R the radius of the rolling surface, B the
height of the wire hole above the contact and d the lateral distance of the hole from the
joint centre, the straight wire length between the two holes across the joint is

.. math::

    L_a(\\theta) = 2R - 2d\\sin(\\theta/2) - 2(R - B)\\cos(\\theta/2)        \\quad (1)

    L_b(\\theta) = L_a(-\\theta)                                           \\quad (2)

(the paper's Eq. 2 reads ``L_h(θ) = L_q(−θ)``; the typesetting is broken, ``L_b = L_a(−θ)``
is meant). At θ = 0 both equal 2B, so the wire variations are

.. math::

    \\Delta L_a = L_a(\\theta) - 2B,  \\qquad  \\Delta L_b = L_b(\\theta) - 2B   \\quad (3, 4)

and the motors, connected to the wires through a ball screw of ratio K (motor degrees per
millimetre of wire), are commanded to

.. math::

    q_a = q_{a0} - K\\,\\Delta L_a(\\theta), \\quad
    q_b = q_{b0} - K\\,\\Delta L_b(\\theta) \\quad (5, 6)

A positive motor displacement therefore *takes in* wire. Note that ΔL_a + ΔL_b =
4(R − B)(1 − cos(θ/2)) ≠ 0: the pair is coupled, which is why both motors are needed.

The inverse (motor → joint under ideal, inextensible, frictionless transmission) uses
ΔL_b − ΔL_a = 4 d sin(θ/2), which is independent of R and B:
θ = 2 asin((q_a − q_b − (q_a0 − q_b0)) / (4 d K)).

Units: lengths in millimetres, joint angles in degrees at the API (radians inside),
motor positions in degrees of motor-shaft rotation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from endoservo.errors import (
    EndoservoError,
    as_float_array,
    check_range,
)

#: Joint dimensions accepted (mm): 1 µm to 1 m (a 1 m rolling joint is no surgical tool).
LENGTH_RANGE_MM = (1e-3, 1000.0)
#: Transmission ratios accepted (deg of motor per mm of wire).
MOTOR_DEG_PER_MM_RANGE = (1e-3, 1e5)
#: Largest initial motor position accepted (deg): 100 turns.
MAX_MOTOR_OFFSET_DEG = 36000.0

FloatArray = NDArray[np.float64]

#: Joint angles beyond this magnitude are not physical for a rolling joint (deg).
MAX_JOINT_DEG = 90.0


@dataclass(frozen=True, kw_only=True)
class KinematicsConfig:
    """Geometry of one rolling joint and its drive (paper Fig. 2(a)).

    The defaults fit an instrument 5 mm in diameter: the wire holes sit 1.5 mm off the
    axis, the rolling surfaces have a 2.5 mm radius, and a 4 mm-lead ball screw maps one
    millimetre of wire to 90° of motor rotation (so the paper's ±50° at 0.2 Hz needs
    up to 160 °/s of a Dynamixel XM430, whose no-load speed is about 270 °/s).

    Attributes
    ----------
    rolling_radius_mm
        R, radius of the rolling surface (mm).
    hole_height_mm
        B, height of the wire hole above the rolling contact (mm); 2B is the wire length
        across the joint at θ = 0. Must satisfy B < R.
    hole_offset_mm
        d, lateral distance from the joint centre to the wire hole (mm).
    motor_deg_per_mm
        K, motor rotation per millimetre of wire (deg/mm).
    q_a0_deg, q_b0_deg
        Initial motor positions q_a0 and q_b0 (deg).
    """

    rolling_radius_mm: float = 2.5
    hole_height_mm: float = 1.0
    hole_offset_mm: float = 1.5
    motor_deg_per_mm: float = 90.0
    q_a0_deg: float = 0.0
    q_b0_deg: float = 0.0

    def __post_init__(self) -> None:
        # Upper bounds: plausible for any instrument, so that a typo in a profile (1e300)
        # is refused here instead of reaching the motors as a command.
        for name in ("rolling_radius_mm", "hole_height_mm", "hole_offset_mm"):
            check_range(name, getattr(self, name), *LENGTH_RANGE_MM, " mm")
        check_range("motor_deg_per_mm", self.motor_deg_per_mm, *MOTOR_DEG_PER_MM_RANGE, " deg/mm")
        for name in ("q_a0_deg", "q_b0_deg"):
            lim = MAX_MOTOR_OFFSET_DEG
            check_range(name, getattr(self, name), -lim, lim, " deg")
        if self.hole_height_mm >= self.rolling_radius_mm:
            raise EndoservoError(
                f"hole_height_mm={self.hole_height_mm!r} must be smaller than "
                f"rolling_radius_mm={self.rolling_radius_mm!r} (B < R)"
            )


def _angles_rad(theta_deg: ArrayLike, name: str = "theta_deg") -> FloatArray:
    theta = as_float_array(name, theta_deg, "degrees")
    if not np.all(np.isfinite(theta)):
        raise EndoservoError(f"{name} contains non-finite values; expected finite angles in deg")
    if np.any(np.abs(theta) > MAX_JOINT_DEG):
        worst = float(theta.flat[np.argmax(np.abs(theta))])
        raise EndoservoError(
            f"{name}={worst:g} is out of range; valid: -{MAX_JOINT_DEG:g} to {MAX_JOINT_DEG:g} deg"
        )
    return np.deg2rad(theta)


def wire_length_a_mm(theta_deg: ArrayLike, config: KinematicsConfig) -> FloatArray:
    """Eq. 1: wire length L_a across the joint (mm) at joint angle ``theta_deg`` (deg)."""
    th = _angles_rad(theta_deg)
    r, b, d = config.rolling_radius_mm, config.hole_height_mm, config.hole_offset_mm
    return 2.0 * r - 2.0 * d * np.sin(th / 2.0) - 2.0 * (r - b) * np.cos(th / 2.0)


def wire_length_b_mm(theta_deg: ArrayLike, config: KinematicsConfig) -> FloatArray:
    """Eq. 2: wire length L_b(θ) = L_a(−θ) (mm)."""
    th = _angles_rad(theta_deg)  # checked with the caller's sign, so errors name its value
    r, b, d = config.rolling_radius_mm, config.hole_height_mm, config.hole_offset_mm
    return 2.0 * r + 2.0 * d * np.sin(th / 2.0) - 2.0 * (r - b) * np.cos(th / 2.0)


def delta_wire_lengths_mm(
    theta_deg: ArrayLike, config: KinematicsConfig
) -> tuple[FloatArray, FloatArray]:
    """Eq. 3-4: wire variations (ΔL_a, ΔL_b) = (L_a − 2B, L_b − 2B) in mm.

    Both come from one sine and one cosine: L_b(θ) = L_a(−θ) only flips the sine term.
    This runs at every 1 kHz control tick.
    """
    half = 0.5 * _angles_rad(theta_deg)
    r, b, d = config.rolling_radius_mm, config.hole_height_mm, config.hole_offset_mm
    common = 2.0 * r - 2.0 * (r - b) * np.cos(half) - 2.0 * b
    arm = 2.0 * d * np.sin(half)
    return common - arm, common + arm


def wire_length_slopes_mm_per_rad(
    theta_deg: ArrayLike, config: KinematicsConfig
) -> tuple[FloatArray, FloatArray]:
    """Derivatives (dL_a/dθ, dL_b/dθ) in mm/rad: the wires' signed moment arms."""
    th = _angles_rad(theta_deg)
    r, b, d = config.rolling_radius_mm, config.hole_height_mm, config.hole_offset_mm
    slope_a = -d * np.cos(th / 2.0) + (r - b) * np.sin(th / 2.0)
    slope_b = d * np.cos(th / 2.0) + (r - b) * np.sin(th / 2.0)
    return slope_a, slope_b


def motors_from_joint_deg(
    theta_deg: ArrayLike, config: KinematicsConfig
) -> tuple[FloatArray, FloatArray]:
    """Eq. 5-6: motor positions (q_a, q_b) in deg for joint angle ``theta_deg`` (deg)."""
    dla, dlb = delta_wire_lengths_mm(theta_deg, config)
    k = config.motor_deg_per_mm
    return config.q_a0_deg - dla * k, config.q_b0_deg - dlb * k


def joint_from_motors_deg(
    q_a_deg: ArrayLike, q_b_deg: ArrayLike, config: KinematicsConfig
) -> FloatArray:
    """Inverse of Eq. 5-6 under ideal transmission: joint angle (deg) from motor positions.

    Uses ΔL_b − ΔL_a = 4 d sin(θ/2), so only the motor difference matters. The result
    lies in [−180°, 180°]: the motors (e.g. a plant's, mid-transient) may stand where no
    joint within the forward map's ±90° would put them, and the angle they would mean
    is returned rather than refused.

    Raises
    ------
    EndoservoError
        If the motor positions are not finite, or their difference corresponds to no
        joint angle (|sin(θ/2)| > 1).
    """
    qa = np.asarray(q_a_deg, dtype=np.float64)
    qb = np.asarray(q_b_deg, dtype=np.float64)
    if not (np.all(np.isfinite(qa)) and np.all(np.isfinite(qb))):
        raise EndoservoError("q_a_deg/q_b_deg contain non-finite values; expected finite degrees")
    diff_mm = ((qa - config.q_a0_deg) - (qb - config.q_b0_deg)) / config.motor_deg_per_mm
    s = diff_mm / (4.0 * config.hole_offset_mm)
    if np.any(np.abs(s) > 1.0):
        raise EndoservoError(
            f"motor difference {float(np.max(np.abs(diff_mm))):.3f} mm exceeds what the joint "
            f"can produce; valid: |Δq/K| <= 4d = {4 * config.hole_offset_mm:g} mm"
        )
    return np.rad2deg(2.0 * np.arcsin(s))
