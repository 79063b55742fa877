"""Paper Eq. 1-6 against closed forms."""

import math

import numpy as np
import pytest

from endoservo.errors import EndoservoError
from endoservo.kinematics import (
    KinematicsConfig,
    delta_wire_lengths_mm,
    joint_from_motors_deg,
    motors_from_joint_deg,
    wire_length_a_mm,
    wire_length_b_mm,
    wire_length_slopes_mm_per_rad,
)

ROUND_TRIP_TOL_DEG = 1e-9
CFG = KinematicsConfig()


def test_lengths_at_zero_equal_two_b():
    assert wire_length_a_mm(0.0, CFG) == pytest.approx(2 * CFG.hole_height_mm, abs=1e-15)
    dla, dlb = delta_wire_lengths_mm(0.0, CFG)
    assert dla == pytest.approx(0.0, abs=1e-15) and dlb == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("theta_deg", [-50.0, -10.0, 30.0, 60.0])
def test_eq1_closed_form(theta_deg):
    r, b, d = 2.5, 1.0, 1.5
    h = math.radians(theta_deg) / 2
    expected = 2 * r - 2 * d * math.sin(h) - 2 * (r - b) * math.cos(h)
    assert wire_length_a_mm(theta_deg, CFG) == pytest.approx(expected, rel=1e-14)


def test_hand_computed_value_at_60_deg():
    # θ = 60°: sin 30° = 1/2, cos 30° = √3/2; L_a = 5 − 1.5 − 3·(√3/2).
    assert wire_length_a_mm(60.0, CFG) == pytest.approx(5 - 1.5 - 1.5 * math.sqrt(3), rel=1e-14)


def test_symmetry_lb_is_la_of_minus_theta():
    th = np.linspace(-80, 80, 33)
    np.testing.assert_allclose(
        wire_length_b_mm(th, CFG), wire_length_a_mm(-th, CFG), rtol=0, atol=0
    )


def test_pair_is_coupled():
    # ΔL_a + ΔL_b = 4(R − B)(1 − cos(θ/2)): not zero away from θ = 0.
    th = np.array([-40.0, 25.0])
    dla, dlb = delta_wire_lengths_mm(th, CFG)
    expected = 4 * (2.5 - 1.0) * (1 - np.cos(np.radians(th) / 2))
    np.testing.assert_allclose(dla + dlb, expected, rtol=1e-12)


def test_motor_positions_eq5_eq6():
    cfg = KinematicsConfig(q_a0_deg=10.0, q_b0_deg=-5.0)
    qa, qb = motors_from_joint_deg(30.0, cfg)
    dla, dlb = delta_wire_lengths_mm(30.0, cfg)
    assert qa == pytest.approx(10.0 - dla * cfg.motor_deg_per_mm)
    assert qb == pytest.approx(-5.0 - dlb * cfg.motor_deg_per_mm)
    assert qa > 10.0 and qb < -5.0  # motor a takes wire in for a positive angle


def test_slopes_match_finite_differences():
    th = np.array([-45.0, 0.0, 35.0])
    sa, sb = wire_length_slopes_mm_per_rad(th, CFG)
    h = 1e-6
    fd_a = (wire_length_a_mm(th + h, CFG) - wire_length_a_mm(th - h, CFG)) / math.radians(2 * h)
    fd_b = (wire_length_b_mm(th + h, CFG) - wire_length_b_mm(th - h, CFG)) / math.radians(2 * h)
    np.testing.assert_allclose(sa, fd_a, rtol=1e-6)
    np.testing.assert_allclose(sb, fd_b, rtol=1e-6)


def test_round_trip():
    cfg = KinematicsConfig(q_a0_deg=3.0, q_b0_deg=7.0)
    th = np.linspace(-89.0, 89.0, 179)
    back = joint_from_motors_deg(*motors_from_joint_deg(th, cfg), cfg)
    assert np.max(np.abs(back - th)) < ROUND_TRIP_TOL_DEG


def test_out_of_range_angle_rejected():
    with pytest.raises(EndoservoError, match=r"theta_deg=120 is out of range; valid: -90 to 90"):
        wire_length_a_mm(120.0, CFG)
    with pytest.raises(EndoservoError, match="non-finite"):
        motors_from_joint_deg(np.nan, CFG)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("rolling_radius_mm", -1.0, "rolling_radius_mm=-1.0 mm is out of range"),
        ("hole_offset_mm", float("nan"), "hole_offset_mm=nan is not finite"),
        ("motor_deg_per_mm", 0.0, "motor_deg_per_mm=0.0 deg/mm is out of range"),
        ("hole_height_mm", 3.0, "must be smaller than rolling_radius_mm"),
        # a typo in a profile: these reached the motors as 1e300 deg commands
        ("q_a0_deg", 1e300, r"q_a0_deg=1e\+300 deg is out of range; valid: -36000 deg to"),
        ("motor_deg_per_mm", 1e300, r"motor_deg_per_mm=1e\+300 deg/mm is out of range"),
        ("hole_offset_mm", 1e-300, r"hole_offset_mm=1e-300 mm is out of range; valid: 0.001"),
    ],
)
def test_bad_geometry_rejected(field, value, match):
    with pytest.raises(EndoservoError, match=match):
        KinematicsConfig(**{field: value})


def test_unreachable_motor_difference_rejected():
    with pytest.raises(EndoservoError, match="exceeds what the joint can produce"):
        joint_from_motors_deg(10_000.0, 0.0, CFG)


def test_errors_name_the_value_given_and_refuse_non_numbers():
    from endoservo.plant.config import PlantConfig
    from endoservo.plant.tsm import TendonSheathPlant

    # L_b(θ) = L_a(−θ) must still name the caller's θ, not −θ
    with pytest.raises(EndoservoError, match=r"theta_deg=120 is out of range"):
        wire_length_b_mm(120.0, CFG)
    with pytest.raises(EndoservoError, match=r"theta_deg='ten' is not a number"):
        motors_from_joint_deg("ten", CFG)
    with pytest.raises(EndoservoError, match=r"theta_cmd_deg=\['1', 'x'\] is not a number"):
        TendonSheathPlant(PlantConfig(), 0.0).step(["1", "x"])


def test_joint_range_ends_are_inclusive_and_beyond_is_refused():
    # ±90° are valid (message: "valid: -90 to 90 deg"); 90.5° is not
    h = np.radians(90.0) / 2
    assert wire_length_a_mm(90.0, CFG) == pytest.approx(
        5 - 3 * np.sin(h) - 3 * np.cos(h), rel=1e-14
    )
    wire_length_a_mm(-90.0, CFG)
    with pytest.raises(EndoservoError, match=r"theta_deg=90\.5 is out of range"):
        wire_length_a_mm(90.5, CFG)


def test_motor_difference_of_exactly_4dK_is_180_deg():
    # |Δq/K| <= 4d is valid (inclusive): 4·1.5·90 = 540 deg of motor difference -> θ = 180°
    assert joint_from_motors_deg(540.0, 0.0, CFG) == pytest.approx(180.0, abs=1e-12)
    assert joint_from_motors_deg(0.0, 540.0, CFG) == pytest.approx(-180.0, abs=1e-12)


def test_hole_height_equal_to_radius_is_refused():
    with pytest.raises(EndoservoError, match="must be smaller than rolling_radius_mm"):
        KinematicsConfig(rolling_radius_mm=2.5, hole_height_mm=2.5)
