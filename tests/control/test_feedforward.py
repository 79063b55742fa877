"""Baselines: no compensation, and the backlash feed-forward (fit and inverse)."""

from __future__ import annotations

import numpy as np
import pytest

from endoservo.control import (
    BacklashModel,
    FeedForwardConfig,
    JointLimits,
    ModelFeedForward,
    NoCompensation,
    fit_backlash,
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


def test_inverse_feedforward_cancels_the_backlash_it_was_fitted_on():
    t, theta_d = sine(periods=4)
    ff = ModelFeedForward(TRUE, DT_S, FeedForwardConfig(velocity_scale_deg_s=1.0))
    ff.reset()
    cmd = np.array([ff.command(k, theta_d[k]).copy() for k in range(len(t))])
    m = t > 2.0
    open_loop = theta_d - TRUE.predict(theta_d)
    compensated = theta_d - TRUE.predict(cmd)
    rms = lambda e: np.sqrt(np.mean(e[m] ** 2, axis=0))  # noqa: E731
    assert (rms(compensated) < 0.1 * rms(open_loop)).all()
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
     ({"offset_deg": (1.0,)}, "one value per joint")],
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
