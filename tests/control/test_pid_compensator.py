"""VisionPID: Eq. 7-9 holding, the clamp, anti-windup, the derivative, and bad estimates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from endoservo.control import JointLimits, PIDConfig, VisionPID, make_schedule
from endoservo.errors import EndoservoError

SCHED = make_schedule(1000.0, 30.0, 0.0)
H_S = SCHED.period_s  # 0.033 s between updates
P = SCHED.period_ticks


def pid(**kw) -> VisionPID:
    base = {"kp": (0.5, 0.5), "ki": (2.0, 2.0), "kd": (0.0, 0.0), "limit_deg": (20.0, 20.0),
            "hold_decay_s": None}  # fmt: skip
    return VisionPID(PIDConfig(**{**base, **kw}), SCHED)


def test_correction_is_held_between_updates_and_uses_theta_d_at_the_update_tick():
    c = pid()
    theta_d = np.array([10.0, -4.0])
    assert c.update(0, theta_d, np.array([6.0, -5.0]), 1.0)
    e = np.array([4.0, 1.0])
    f = 0.5 * e + 2.0 * H_S * e
    np.testing.assert_allclose(c.correction_deg, f)
    rng = np.random.default_rng(0)
    for tick in range(1, P):
        d = rng.uniform(-40, 40, 2)
        np.testing.assert_allclose(c.command(tick, d), d + f)
    out = np.empty(2)
    assert c.command(P - 1, theta_d, out) is out


def test_reevaluate_runs_the_pi_every_tick_on_the_current_theta_d_hand_computed():
    """Eq. 9's θ_err[j, i−1] = θ_d[j] − θ̂[i−1]: the update itself takes no integrator
    step; each tick then adds Ki·dt·e and re-evaluates Kp·e on the current θ_d."""
    c = pid(between_frames="reevaluate", ki=(10.0, 10.0))
    assert c.update(0, np.array([0.0, 0.0]), np.array([-1.0, 2.0]), 1.0)
    np.testing.assert_allclose(c.correction_deg, [0.5, -1.0])  # Kp·e, z = 0
    np.testing.assert_allclose(c.command(1, np.array([0.3, 0.0])), [0.3 + 0.65 + 0.013, -1.02])
    np.testing.assert_allclose(c.integrator_deg, [0.013, -0.02])
    np.testing.assert_allclose(c.command(2, np.array([0.6, 0.0])), [0.6 + 0.8 + 0.029, -1.04])
    # the next estimate: P on its error, the integrator as the ticks left it
    assert c.update(P, np.array([0.6, 0.0]), np.array([0.6, 0.5]), 1.0, captured_tick=P)
    np.testing.assert_allclose(c.correction_deg, [0.0 + 0.029, 0.5 * -0.5 - 0.04])
    hold = pid(ki=(10.0, 10.0))  # the default: one Ki·h·e step per update, f held
    assert hold.update(0, np.array([0.0, 0.0]), np.array([-1.0, 2.0]), 1.0)
    f = hold.correction_deg.copy()
    np.testing.assert_allclose(f, [0.5 + 10.0 * H_S, -1.0 - 20.0 * H_S])
    np.testing.assert_allclose(hold.command(1, np.array([0.3, 0.0])), np.array([0.3, 0.0]) + f)


def test_reevaluate_keeps_the_clamp_holds_after_a_rejection_and_ignores_nan():
    c = pid(between_frames="reevaluate", ki=(50.0, 50.0), limit_deg=(5.0, 5.0))
    assert c.update(0, np.zeros(2), np.array([-3.0, 3.0]), 1.0)
    for tick in range(1, 2000):  # e = ±3° for 2 s: the integrator alone would reach 300°
        c.command(tick, np.zeros(2))
        assert np.all(np.abs(c.correction_deg) <= 5.0)
    np.testing.assert_allclose(c.correction_deg, [5.0, -5.0])
    np.testing.assert_allclose(c.integrator_deg, [5.0 - 1.5, -5.0 + 1.5])  # onto the limit
    assert not c.update(2000, np.zeros(2), None, 0.0)  # a lost frame: f held from now on
    f = c.correction_deg.copy()
    for tick in range(2001, 2100):
        c.command(tick, np.array([20.0, -20.0]))
    np.testing.assert_array_equal(c.correction_deg, f)
    assert c.update(2100, np.zeros(2), np.array([1.0, 1.0]), 1.0, captured_tick=2100)
    before = c.integrator_deg
    out = c.command(2101, np.array([np.nan, 0.0]))  # a NaN master joint: no step on it
    assert np.isfinite(out).all()
    assert c.integrator_deg[0] == before[0] and c.integrator_deg[1] != before[1]


def test_between_frames_is_checked():
    with pytest.raises(EndoservoError, match=r"between_frames='tick' is unknown; valid: hold, re"):
        PIDConfig(between_frames="tick")


def test_correction_and_command_are_clamped():
    c = pid(joint_limits=JointLimits(low_deg=(-10.0, -90.0), high_deg=(60.0, 90.0)))
    c.update(0, np.array([50.0, -80.0]), np.array([-50.0, 80.0]), 1.0)
    np.testing.assert_allclose(c.correction_deg, [20.0, -20.0])
    np.testing.assert_allclose(c.command(1, np.array([50.0, -80.0])), [60.0, -90.0])


def updates_to_leave_limit(mode: str, n_saturated: int, e_sat: float, e_rev: float) -> int:
    c = VisionPID(PIDConfig(kp=(0.2,), ki=(1.0,), kd=(0.0,), limit_deg=(5.0,), anti_windup=mode,
                            joint_limits=JointLimits(low_deg=(-90.0,), high_deg=(90.0,))),
                  SCHED)  # fmt: skip
    tick = 0
    for _ in range(n_saturated):
        c.update(tick, np.array([e_sat]), np.array([0.0]), 1.0)
        tick += P
    assert c.correction_deg[0] == pytest.approx(5.0)
    for m in range(1, 10_000):
        c.update(tick, np.array([e_rev]), np.array([0.0]), 1.0)
        tick += P
        if c.correction_deg[0] < 5.0:
            return m
    return 10_000


@pytest.mark.parametrize("mode", ["conditional", "back-calculation"])
def test_anti_windup_leaves_the_limit_at_the_first_update_after_reversal(mode):
    # kp·E = 4 < limit = 5: the integrator may hold at most limit − kp·E = 1 deg, so the
    # first update of the reversed error (−kp·2 + z − ki·h·2 < 5) leaves the limit.
    assert updates_to_leave_limit(mode, 60, 20.0, -2.0) == 1


@pytest.mark.parametrize(
    ("mode", "tracking_s"),
    [("conditional", None), ("back-calculation", None), ("back-calculation", H_S),
     ("back-calculation", H_S / 7)],
)  # fmt: skip
def test_saturated_integrator_holds_exactly_what_brings_f_onto_the_limit(mode, tracking_s):
    """Under a constant error E that saturates f, the integrator settles at limit − Kp·E
    (1 deg here), not at its own clamp (5 deg, a plain clamp) nor beyond. A tracking time
    shorter than h must not overshoot the limit and flip f's sign."""
    c = VisionPID(PIDConfig(kp=(0.2,), ki=(1.0,), kd=(0.0,), limit_deg=(5.0,), anti_windup=mode,
                            tracking_time_s=tracking_s, hold_decay_s=None), SCHED)  # fmt: skip
    fs = []
    for n in range(60):
        assert c.update(n * P, np.array([20.0]), np.array([0.0]), 1.0)
        fs.append(float(c.correction_deg[0]))
    assert c.integrator_deg[0] == pytest.approx(5.0 - 0.2 * 20.0, abs=1e-12)
    assert fs[-40:] == pytest.approx([5.0] * 40, abs=1e-12)


def test_a_stale_or_reordered_frame_is_rejected_not_integrated():
    """An estimate whose frame is no newer than the last accepted one carries nothing new:
    it is rejected (a zero interval would divide the derivative by zero, a negative one run
    the integrator backwards)."""
    c = pid(kd=(0.1, 0.1))
    d, meas = np.array([10.0, 10.0]), np.array([8.0, 7.0])
    assert c.update(40, d, meas, 1.0, captured_tick=33)
    z, f = c.integrator_deg, c.correction_deg.copy()
    for captured in (33, 0):  # the same frame again, then an older one
        assert not c.update(45, d, meas, 1.0, captured_tick=captured)
        np.testing.assert_array_equal(c.integrator_deg, z)
        np.testing.assert_array_equal(c.correction_deg, f)
    assert not c.update(33, d, meas, 1.0)  # delivered at its capture tick: the same frame
    assert (c.accepted, c.rejected) == (1, 3)
    assert c.update(73, d, meas, 1.0, captured_tick=66)  # the next frame is taken


@pytest.mark.parametrize(
    ("theta_d", "meas", "match"),
    [([10.0], [8.0, 7.0], r"theta_d_deg has shape \(1,\); expected \(2,\)"),
     ([10.0, 10.0], [8.0], r"measurement_deg has shape \(1,\); expected \(2,\)"),
     ([10.0, 10.0], [8.0, 7.0, 6.0], r"measurement_deg has shape \(3,\)")],
)  # fmt: skip
def test_wrong_length_inputs_are_named(theta_d, meas, match):
    with pytest.raises(EndoservoError, match=match):
        pid().update(0, np.array(theta_d), np.array(meas), 1.0)


def test_without_anti_windup_the_integrator_winds_up_by_the_computed_amount():
    kp, ki, lim, n, e_sat, e_rev = 0.2, 1.0, 5.0, 60, 20.0, -2.0
    z = n * ki * H_S * e_sat
    bound = math.floor((z + kp * e_rev - lim) / (ki * H_S * -e_rev)) + 1
    assert bound > 500
    assert updates_to_leave_limit("none", n, e_sat, e_rev) == bound


def test_derivative_of_a_ramp_and_its_filter():
    c = pid(kp=(0.0, 0.0), ki=(0.0, 0.0), kd=(0.1, 0.1), limit_deg=(90.0, 90.0))
    zero = np.zeros(2)
    for n in range(3):
        c.update(n * P, zero, np.full(2, -1.0 * n), 1.0)  # e = n
        np.testing.assert_allclose(c.correction_deg, 0.0 if n == 0 else 0.1 / H_S)
    c.update(3 * P + 3 * P, zero, np.full(2, -4.0), 1.0)  # a 4-period gap: fresh, D = 0
    np.testing.assert_allclose(c.correction_deg, 0.0)
    # the boundary: a gap of exactly two periods keeps the derivative, three restart it
    for gap, expected in ((2, 0.1 * 1.0 / (2 * H_S)), (3, 0.0)):
        c = pid(kp=(0.0, 0.0), ki=(0.0, 0.0), kd=(0.1, 0.1), limit_deg=(90.0, 90.0))
        c.update(0, zero, zero, 1.0)
        c.update(gap * P, zero, np.full(2, -1.0), 1.0)  # e: 0 -> 1 over gap periods
        np.testing.assert_allclose(c.correction_deg, expected)
    cutoff = 5.0
    c = pid(kp=(0.0, 0.0), ki=(0.0, 0.0), kd=(0.1, 0.1), limit_deg=(90.0, 90.0),
            derivative_cutoff_hz=cutoff)  # fmt: skip
    c.update(0, zero, zero, 1.0)
    c.update(P, zero, np.full(2, -1.0), 1.0)
    tau = 1 / (2 * math.pi * cutoff)
    np.testing.assert_allclose(c.correction_deg, 0.1 * (H_S / (tau + H_S)) / H_S)


@pytest.mark.parametrize(
    ("measurement", "confidence"),
    [([np.nan, 1.0], 1.0), ([np.inf, 1.0], 1.0), ([1.0, -np.inf], 1.0), (None, 1.0),
     ([1.0, 1.0], 0.2), ([1.0, 1.0], float("nan"))],
)  # fmt: skip
def test_rejected_estimates_hold_the_last_good_correction(measurement, confidence):
    c = pid(min_confidence=0.5)
    assert c.update(0, np.array([10.0, 10.0]), np.array([7.0, 12.0]), 0.9)
    good = c.correction_deg.copy()
    m = None if measurement is None else np.array(measurement)
    assert not c.update(P, np.array([10.0, 10.0]), m, confidence)
    np.testing.assert_array_equal(c.correction_deg, good)
    assert np.isfinite(c.command(P + 1, np.array([10.0, 10.0]))).all()
    assert (c.accepted, c.rejected) == (1, 1)


def test_held_correction_decays_towards_zero_when_configured():
    c = pid(hold_decay_s=0.1)
    c.update(0, np.array([10.0, 10.0]), np.array([7.0, 12.0]), 1.0)
    good = c.correction_deg.copy()
    c.update(P, np.array([10.0, 10.0]), None, 0.0)
    np.testing.assert_allclose(c.correction_deg, good * math.exp(-H_S / 0.1))
    for k in range(2, 200):
        c.update(k * P, np.array([10.0, 10.0]), np.array([np.nan, np.nan]), 1.0)
    assert np.abs(c.correction_deg).max() < 1e-6


def test_garbage_estimates_never_produce_nan_or_exceed_the_limits():
    rng = np.random.default_rng(1)
    lim = JointLimits(low_deg=(-5.0, -50.0), high_deg=(50.0, 50.0))
    for mode in ("conditional", "back-calculation", "none"):
        c = pid(kp=(3.0, 3.0), ki=(50.0, 50.0), kd=(0.5, 0.5), anti_windup=mode,
                derivative_cutoff_hz=10.0, min_confidence=0.3, hold_decay_s=0.5,
                joint_limits=lim)  # fmt: skip
        pool = np.array([np.nan, np.inf, -np.inf, 1e300, -1e300, 0.0])
        for k in range(3000):
            d = rng.uniform(-60, 60, 2)
            if rng.random() < 0.05:
                d[rng.integers(2)] = np.nan
            theta_c = c.command(k, d)
            assert np.isfinite(theta_c).all()
            assert (theta_c >= lim.low_deg).all() and (theta_c <= lim.high_deg).all()
            if k % 7 == 0:
                meas = rng.normal(0, 100, 2)
                meas[rng.random(2) < 0.3] = rng.choice(pool)
                conf = rng.choice([np.nan, 0.0, 0.2, 0.9, 1.0])
                c.update(k, np.nan_to_num(d), None if rng.random() < 0.1 else meas, conf)
                assert np.isfinite(c.correction_deg).all()
                assert (np.abs(c.correction_deg) <= 20.0).all()


GATE = {"max_joint_speed_deg_s": 100.0, "gate_margin_deg": 2.0}
#: The gate's bound one frame after the reference: 2 + 100 deg/s · 0.033 s.
BOUND_1_DEG = 2.0 + 100.0 * H_S


def test_rate_gate_rejects_an_implausible_jump_and_keeps_the_reference():
    c = pid(**GATE)
    d = np.array([0.0, 0.0])
    assert c.update(0, d, np.array([1.0, 1.0]), 1.0)
    f_before = c.correction_deg.copy()
    jump = np.array([1.0, 1.0 + BOUND_1_DEG + 0.01])  # one joint just past the bound
    assert not c.update(P, d, jump, 1.0)
    np.testing.assert_array_equal(c.correction_deg, f_before)
    assert c.gated == 1 and c.rejected == 1
    # the reference is still the frame at tick 0: two frames later the bound has grown
    assert c.update(3 * P, d, np.array([1.0, 1.0 + 2.0 + 100.0 * 3 * H_S - 0.01]), 1.0)


def test_rate_gate_accepts_a_jump_the_next_estimate_confirms():
    c = pid(**GATE)
    d = np.array([0.0, 0.0])
    assert c.update(0, d, np.array([0.0, 0.0]), 1.0)
    assert not c.update(P, d, np.array([30.0, 0.0]), 1.0)
    assert c.update(2 * P, d, np.array([30.0 + BOUND_1_DEG - 0.01, 0.0]), 1.0)  # confirmed
    assert c.update(3 * P, d, np.array([31.0, 0.0]), 1.0)  # the new reference
    assert c.gated == 1


def test_rate_gate_rejects_scattered_estimates_and_falls_back_to_open_loop():
    c = pid(**GATE, hold_decay_s=0.1)
    d = np.array([10.0, 10.0])
    assert c.update(0, d, np.array([0.0, 0.0]), 1.0)
    assert np.abs(c.correction_deg).min() > 0.0
    scatter = [40.0, -40.0, 30.0, -30.0, 20.0, -45.0]
    for i, v in enumerate(scatter, start=1):
        assert not c.update(i * P, d, np.array([v, -v]), 1.0)
    assert c.gated == len(scatter)
    # each rejection decays f by exp(-0.033/0.1): after six, about 14 % is left
    np.testing.assert_allclose(
        c.correction_deg, (0.5 + 2.0 * H_S) * 10.0 * math.exp(-6 * H_S / 0.1), rtol=1e-9
    )


def test_without_the_rate_gate_any_finite_jump_is_accepted():
    c = pid(max_joint_speed_deg_s=None)
    assert c.update(0, np.zeros(2), np.zeros(2), 1.0)
    assert c.update(P, np.zeros(2), np.array([80.0, -80.0]), 1.0)
    assert c.gated == 0


def test_reset_forgets_everything():
    c = pid()
    c.update(0, np.array([10.0, 10.0]), np.array([0.0, 0.0]), 1.0)
    c.reset()
    np.testing.assert_array_equal(c.correction_deg, 0.0)
    np.testing.assert_array_equal(c.integrator_deg, 0.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"kp": (0.5,)}, r"ki=\(22.0, 22.0\) has 2 values; valid: as many as kp, which has 1"),
        ({"ki": (1.0,)}, "ki="),
        ({"kp": (-0.1, 0.1)}, "kp="),
        ({"kd": (float("nan"), 0.0)}, "kd="),
        ({"limit_deg": (-1.0, 5.0)}, "limit_deg"),
        ({"anti_windup": "clamp"}, "anti_windup"),
        ({"tracking_time_s": 0.0}, "tracking_time_s"),
        ({"derivative_cutoff_hz": -1.0}, "derivative_cutoff_hz"),
        ({"min_confidence": 2.0}, "min_confidence"),
        ({"hold_decay_s": 0.0}, "hold_decay_s"),
        ({"max_joint_speed_deg_s": 0.0}, "max_joint_speed_deg_s"),
        ({"gate_margin_deg": -1.0}, "gate_margin_deg"),
        ({"joint_limits": JointLimits(low_deg=(-90.0,), high_deg=(90.0,))}, "joint_limits"),
    ],
)
def test_invalid_pid_config_is_rejected(kwargs, match):
    with pytest.raises(EndoservoError, match=match):
        PIDConfig(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"low_deg": (-95.0, -90.0)}, "low_deg"),
        ({"high_deg": (90.0, 91.0)}, "high_deg"),
        ({"low_deg": (10.0, -90.0), "high_deg": (10.0, 90.0)}, "low < high"),
        ({"high_deg": (90.0,)}, "high_deg"),
    ],
)
def test_invalid_joint_limits_are_rejected(kwargs, match):
    with pytest.raises(EndoservoError, match=match):
        JointLimits(**kwargs)


def test_a_jittering_latency_does_not_change_the_integral():
    """Frames captured every period but delivered 6-20 ticks later: each one is still one
    period of the integral, Ki·h·e with h the capture interval (closed form N·Ki·P·dt·e)."""
    c = pid(kp=(0.0, 0.0), ki=(1.0, 1.0), limit_deg=(90.0, 90.0))
    rng = np.random.default_rng(4)
    frames = 300
    for n in range(frames):
        capture = n * P
        delivery = capture + int(rng.integers(6, 21))
        assert c.update(delivery, np.array([1.0, 1.0]), np.zeros(2), 1.0, captured_tick=capture)
    np.testing.assert_allclose(c.integrator_deg, frames * H_S * 1.0, rtol=1e-12)
    # Timed by delivery instead, the short gaps shrink h and the long ones are capped.
    d = pid(kp=(0.0, 0.0), ki=(1.0, 1.0), limit_deg=(90.0, 90.0))
    rng = np.random.default_rng(4)
    for n in range(frames):
        d.update(n * P + int(rng.integers(6, 21)), np.array([1.0, 1.0]), np.zeros(2), 1.0)
    assert d.integrator_deg[0] < 0.95 * frames * H_S
