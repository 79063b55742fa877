"""Paper Eq. 1-6: joint angle <-> wire lengths <-> motor positions (no time, no friction)."""

from endoservo.kinematics.coupled import (
    KinematicsConfig,
    delta_wire_lengths_mm,
    joint_from_motors_deg,
    motors_from_joint_deg,
    wire_length_a_mm,
    wire_length_b_mm,
    wire_length_slopes_mm_per_rad,
)

__all__ = [
    "KinematicsConfig",
    "delta_wire_lengths_mm",
    "joint_from_motors_deg",
    "motors_from_joint_deg",
    "wire_length_a_mm",
    "wire_length_b_mm",
    "wire_length_slopes_mm_per_rad",
]
