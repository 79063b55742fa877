"""Baselines: no compensation, and the backlash feed-forward (fit and inverse)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from endoservo.control import (
    AdaptiveFeedForwardPID,
    BacklashModel,
    FeedForwardConfig,
    JointLimits,
    ModelFeedForward,
    NoCompensation,
    PIDConfig,
    VisionPID,
    fit_backlash,
    make_schedule,
)
from endoservo.errors import EndoservoError
from endoservo.experiments.trajectories import SineTrajectory

DT_S = 0.001
#: The fit is exact on the branches of a true backlash, up to rounding.
FIT_RTOL = 1e-9
TRUE = BacklashModel(gain=(0.8, 0.9), half_width_deg=(6.0, 9.0), offset_deg=(1.0, -0.5))


def sine(periods: int = 3, freq: float = 0.5):
    return SineTrajectory(frequency_hz=freq, periods=periods).sample(DT_S)


def test_fit_recovers_a_known_backlash_exactly():
    t, cmd = sine()
    out = TRUE.predict(cmd)
    fit = fit_backlash(cmd, out, DT_S, mask=t > 2.0)
    np.testing.assert_allclose(fit.gain, TRUE.gain, rtol=FIT_RTOL)
    np.testing.assert_allclose(fit.half_width_deg, TRUE.half_width_deg, rtol=FIT_RTOL)
    np.testing.assert_allclose(fit.offset_deg, TRUE.offset_deg, atol=FIT_RTOL)


def test_a_velocity_window_keeps_the_fit_exact_on_a_smooth_record():
    """The window's reach is eroded from the branches: no dead-zone sample enters. Eroding
    by one sample only (as without a window) measured a half-width 0.035° short."""
    t, cmd = sine()
    fit = fit_backlash(cmd, TRUE.predict(cmd), DT_S, mask=t > 2.0, velocity_window_s=0.05)
    np.testing.assert_allclose(fit.gain, TRUE.gain, rtol=FIT_RTOL)
    np.testing.assert_allclose(fit.half_width_deg, TRUE.half_width_deg, rtol=FIT_RTOL)
    np.testing.assert_allclose(fit.offset_deg, TRUE.offset_deg, atol=FIT_RTOL)


def test_the_fit_reads_an_encoder_staircase_through_a_velocity_window():
    """A 400-count encoder's reading steps every 0.9°, so its one-sample velocity is 0
    between counts and no sample follows a branch; over a 50 ms window it does, and the
    uniform quantisation error averages out (measured: half-widths within 0.006°, gains
    within 0.11 %, offsets within 0.02°, against a count of 0.9°)."""
    from endoservo.plant.config import EncoderConfig

    t, cmd = sine()
    reading = EncoderConfig().quantise_deg(TRUE.predict(cmd))
    with pytest.raises(EndoservoError, match="only 0 samples follow the ascending branch"):
        fit_backlash(cmd, reading, DT_S, mask=t > 2.0)
    fit = fit_backlash(cmd, reading, DT_S, mask=t > 2.0, velocity_window_s=0.05)
    np.testing.assert_allclose(fit.gain, TRUE.gain, rtol=3e-3)
    np.testing.assert_allclose(fit.half_width_deg, TRUE.half_width_deg, atol=0.02)
    np.testing.assert_allclose(fit.offset_deg, TRUE.offset_deg, atol=0.05)


def test_inverse_feedforward_cancels_the_backlash_it_was_fitted_on():
    t, theta_d = sine(periods=4)
    ff = ModelFeedForward(TRUE, DT_S, FeedForwardConfig(velocity_scale_deg_s=1.0))
    ff.reset()
    cmd = np.array([ff.command(k, theta_d[k]).copy() for k in range(len(t))])
    m = t > 2.0
    open_loop = theta_d - TRUE.predict(theta_d)
    compensated = theta_d - TRUE.predict(cmd)
    rms = lambda e: np.sqrt(np.mean(e[m] ** 2, axis=0))  # noqa: E731
    # measured 4.5e-4 and 1.9e-4 of the open-loop error: an inverse that removed only 90 %
    # of the backlash passed the former 0.1
    assert (rms(compensated) < 2e-3 * rms(open_loop)).all()
    np.testing.assert_allclose(ff.correction_deg, cmd[-1] - theta_d[-1])


def test_feedforward_commands_are_clamped_and_finite():
    ff = ModelFeedForward(TRUE, DT_S, FeedForwardConfig(
        joint_limits=JointLimits(low_deg=(-5.0, -50.0), high_deg=(50.0, 50.0))))  # fmt: skip
    ff.reset()
    for k, d in enumerate([[80.0, 80.0], [np.nan, -80.0], [0.0, 0.0]]):
        out = ff.command(k, np.array(d))
        assert np.isfinite(out).all()
        assert (out >= [-5.0, -50.0]).all() and (out <= [50.0, 50.0]).all()


def test_no_compensation_passes_theta_d_through():
    c = NoCompensation(2)
    c.reset()
    d = np.array([12.5, -33.0])
    np.testing.assert_array_equal(c.command(0, d), d)
    assert not c.update(0, d, d, 1.0)
    np.testing.assert_array_equal(c.correction_deg, 0.0)


def test_fit_rejects_a_record_that_does_not_move_both_ways():
    t = DT_S * np.arange(1, 2001)
    ramp = np.column_stack([10 * t, 10 * t])
    with pytest.raises(EndoservoError, match="descending branch"):
        fit_backlash(ramp, ramp, DT_S)
    with pytest.raises(EndoservoError, match="must both be"):
        fit_backlash(ramp, ramp[:, :1], DT_S)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"gain": (0.0, 1.0)}, "gain"), ({"half_width_deg": (-1.0, 1.0)}, "half_width_deg"),
     ({"offset_deg": (1.0,)}, r"offset_deg=\(1.0,\) has 1 values; valid: as many as gain"),
     # a scalar failed in len() with a raw TypeError
     ({"gain": 1.0}, r"gain=1.0 must be a tuple with one number per joint"),
     ({"half_width_deg": "1"}, r"half_width_deg='1' must be a tuple")],
)  # fmt: skip
def test_invalid_backlash_model_is_rejected(kwargs, match):
    base = {"gain": (1.0, 1.0), "half_width_deg": (1.0, 1.0), "offset_deg": (0.0, 0.0)}
    with pytest.raises(EndoservoError, match=match):
        BacklashModel(**{**base, **kwargs})


def test_invalid_feedforward_config_is_rejected():
    with pytest.raises(EndoservoError, match="identification_bend_deg"):
        FeedForwardConfig(identification_bend_deg=-10.0)
    with pytest.raises(EndoservoError, match="velocity_scale_deg_s"):
        FeedForwardConfig(velocity_scale_deg_s=0.0)


def test_a_nan_master_joint_keeps_its_command_and_spoils_nothing_after():
    """A NaN θ_d joint takes its last command and keeps f; the next finite θ_d is inverted
    as if the NaN tick had not happened (its θ̇_d from the last finite θ_d)."""
    ff = ModelFeedForward(TRUE, DT_S, FeedForwardConfig(velocity_scale_deg_s=1.0))
    ref = ModelFeedForward(TRUE, DT_S, FeedForwardConfig(velocity_scale_deg_s=1.0))
    ff.reset()
    ref.reset()
    first = ff.command(0, np.array([10.0, 5.0])).copy()
    ref.command(0, np.array([10.0, 5.0]))
    f_before = ff.correction_deg.copy()
    held = ff.command(1, np.array([np.nan, 6.0]))
    assert held[0] == first[0] and np.isfinite(ff.correction_deg).all()
    assert ff.correction_deg[0] == f_before[0]
    ref.command(1, np.array([10.0, 6.0]))  # the finite joint moved the same way in both
    after = ff.command(2, np.array([20.0, 7.0]))
    np.testing.assert_allclose(after, ref.command(2, np.array([20.0, 7.0])))


@pytest.mark.parametrize(
    ("build", "match"),
    [(lambda: ModelFeedForward("x", DT_S), r"model='x' is not a BacklashModel"),
     (lambda: ModelFeedForward(TRUE, DT_S, config="x"), r"config='x' is not a FeedForwardConfig"),
     (lambda: NoCompensation(2, "x"), r"joint_limits='x' is not a JointLimits"),
     (lambda: FeedForwardConfig(joint_limits="x"), r"joint_limits='x' is not a JointLimits"),
     (lambda: FeedForwardConfig(velocity_window_s=-0.1),
      r"velocity_window_s=-0.1 s is out of range"),
     (lambda: fit_backlash(sine()[1], sine()[1], DT_S, velocity_window_s=float("nan")),
      r"velocity_window_s=nan is not finite"),
     (lambda: fit_backlash(sine()[1], sine()[1], DT_S, mask=np.ones(5, bool)),
      r"mask has shape \(5,\); expected \(6000,\)")],
)  # fmt: skip
def test_wrong_types_and_shapes_are_named(build, match):
    with pytest.raises(EndoservoError, match=match):
        build()


@pytest.mark.parametrize(
    "build",
    [lambda: NoCompensation(2), lambda: ModelFeedForward(TRUE, DT_S),
     lambda: VisionPID(PIDConfig(), make_schedule(1000.0, 30.0, 0.01)),
     lambda: AdaptiveFeedForwardPID(PIDConfig(), make_schedule(1000.0, 30.0, 0.01))],
)  # fmt: skip
def test_every_compensator_refuses_a_theta_d_of_the_wrong_shape(build):
    # a scalar broadcast silently to both joints; a wrong length failed inside NumPy
    comp = build()
    comp.reset()
    for bad, shape in ((10.0, r"\(\)"), (np.zeros(3), r"\(3,\)"), (np.zeros((1, 2)), r"\(1, 2\)")):
        with pytest.raises(
            EndoservoError, match=rf"theta_d_deg has shape {shape}; expected \(2,\)"
        ):
            comp.command(0, bad)
    assert np.isfinite(comp.command(0, np.array([10.0, -5.0]))).all()


def test_model_feedforward_command_hand_computed():
    ff = ModelFeedForward(TRUE, 0.001, FeedForwardConfig(velocity_scale_deg_s=5.0))
    ff.reset()
    d = np.array([0.005, -0.005])  # ±5 deg/s = ±v_s: σ = ±tanh(1)
    out = ff.command(0, d)
    exp = (d - np.array([1.0, -0.5])) / np.array([0.8, 0.9]) + np.array([6.0, -9.0]) * math.tanh(1)
    np.testing.assert_allclose(out, exp, rtol=0, atol=1e-12)


def test_model_feedforward_nan_tick_with_unsaturated_velocity():
    cfg = FeedForwardConfig(velocity_scale_deg_s=2000.0)  # 1 deg/tick -> tanh(0.5)
    ff, ref = ModelFeedForward(TRUE, 0.001, cfg), ModelFeedForward(TRUE, 0.001, cfg)
    ff.reset()
    ref.reset()
    for c in (ff, ref):
        c.command(0, np.array([10.0, 5.0]))
    ff.command(1, np.array([np.nan, 6.0]))
    ref.command(1, np.array([10.0, 6.0]))
    np.testing.assert_allclose(
        ff.command(2, np.array([20.0, 7.0])),
        ref.command(2, np.array([20.0, 7.0])),
        rtol=0,
        atol=1e-12,
    )


def test_fit_ignores_samples_where_the_output_moves_against_the_command():
    t, cmd = SineTrajectory(frequency_hz=0.5, periods=3).sample(0.001)
    out = TRUE.predict(cmd)
    # append 0.5 s where the output runs backwards (a slipping tendon): 20 deg/s vs -20 deg/s
    ramp_c = np.linspace(0.0, 10.0, 500)[:, None].repeat(2, 1)
    ramp_o = np.linspace(5.0, -5.0, 500)[:, None].repeat(2, 1)
    cmd2, out2 = np.vstack([cmd, ramp_c]), np.vstack([out, ramp_o])
    mask = np.r_[t > 2.0, np.ones(500, bool)]
    mask[len(t) - 3 : len(t) + 3] = False  # not the junction
    fit = fit_backlash(cmd2, out2, 0.001, mask=mask)
    np.testing.assert_allclose(fit.gain, TRUE.gain, rtol=1e-9)
    np.testing.assert_allclose(fit.half_width_deg, TRUE.half_width_deg, rtol=1e-9)
