"""The hysteresis metrics against closed forms: an ideal play operator driven by a sine.

Play (backlash) operator of half-width ε: the output y follows the input x only while
|x − y| would exceed ε, i.e. y_k = min(max(y_{k−1}, x_k − ε), x_k + ε). Driven by
x = A sin(ωt) with 0 ≤ ε < A, after the first contact it traces, every period, the
parallelogram (lagging: counter-clockwise in the x–y plane):

* ascending branch (ẋ > 0): y = x − ε, except the flat y = −A + ε for x ∈ [−A, −A + 2ε]
  right after the lower reversal;
* descending branch (ẋ < 0): y = x + ε, except the flat y = A − ε for x ∈ [A − 2ε, A].

Closed forms (metrics take θ_d = x, θ = y, e = θ_d − θ = x − y):

* hysteresis size = max e − min e: e = +ε on the sliding ascending branch and −ε on the
  sliding descending one, |e| ≤ ε elsewhere, so size = 2ε, exactly (no sampling error: on
  the sliding branches y = x ∓ ε holds sample by sample).
* loop width = the (descending − ascending) gap at equal θ_d of largest magnitude
  = (x + ε) − (x − ε) = 2ε wherever both branches slide (|x| < A − 2ε); near the
  reversals the gap is A − |x| < 2ε. The metric interpolates each branch linearly between
  samples, which is exact on the sliding branches (y = x ∓ ε) and, at the flats' corners,
  can only shrink the gap (a chord of the convex ascending corner lies above it, of the
  concave descending one below), so width = 2ε to rounding. Positive for this lagging
  loop (the module's convention).
* loop area per period = ∫ (y_down − y_up) dx over [−A, A]
  = 2·∫_0^{2ε} u du + 2ε·(2A − 4ε) = 4ε² + 4εA − 8ε² = 4ε(A − ε).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from endoservo.errors import EndoservoError
from endoservo.experiments.metrics import (
    check_evaluated_mask,
    hysteresis_size_deg,
    loop_area_deg2,
    loop_width_deg,
    rmse_deg,
)

DT_S = 1e-3  # 1 kHz sampling, as the plant's
PERIODS = 4  # the first is discarded, as by the callers (plant_sweep, closed_loop)
#: 0.5 Hz: the half period is a whole number of samples, so the descending samples mirror
#: the ascending ones; 0.37 Hz: incommensurate, the bins see different x on the branches.
FREQUENCIES_HZ = (0.5, 0.37)
#: (A, ε) in degrees; all leave a sliding band |x| < A − 2ε wider than several θ_d bins.
CASES = ((20.0, 2.0), (30.0, 5.0), (10.0, 4.0))


def play(x: np.ndarray, eps: float, y0: float = 0.0) -> np.ndarray:
    """Ideal play operator of half-width ``eps`` (deg) applied to ``x`` (deg)."""
    y = np.empty_like(x)
    prev = y0
    for k, xk in enumerate(x):
        prev = min(max(prev, xk - eps), xk + eps)
        y[k] = prev
    return y


def sine(amplitude: float, freq_hz: float):
    """x = A sin(ωt) over PERIODS periods at DT_S, the evaluated mask and its period count.

    The mask starts at t = T (inclusive), so the evaluated path is a closed loop when the
    run ends on a whole period.
    """
    period = 1.0 / freq_hz
    t = np.arange(round(PERIODS * period / DT_S) + 1) * DT_S
    x = amplitude * np.sin(2.0 * np.pi * freq_hz * t)
    mask = t >= period - 1e-9
    periods = (t[mask][-1] - t[mask][0]) / period
    return x, mask, periods


def test_play_operator_double_is_a_play_operator() -> None:
    x, _, _ = sine(20.0, 0.5)
    y = play(x, 2.0)
    assert np.all(np.abs(x - y) <= 2.0 + 1e-12)
    moved = np.flatnonzero(np.diff(y) != 0.0) + 1
    # y moves only when dragged: then it sits exactly ε from x
    np.testing.assert_allclose(np.abs(x[moved] - y[moved]), 2.0, rtol=0, atol=1e-12)
    assert moved.size > 0.5 * x.size  # and it does slide most of the time


@pytest.mark.parametrize("freq_hz", FREQUENCIES_HZ)
@pytest.mark.parametrize(("amplitude", "eps"), CASES)
def test_hysteresis_size_of_play_operator_is_two_eps(amplitude, eps, freq_hz) -> None:
    x, m, _ = sine(amplitude, freq_hz)
    # exact up to rounding: e = ±ε sample by sample on the sliding branches
    assert hysteresis_size_deg(x, play(x, eps), m) == pytest.approx(2.0 * eps, abs=1e-9)


@pytest.mark.parametrize("freq_hz", FREQUENCIES_HZ)
@pytest.mark.parametrize(("amplitude", "eps"), CASES)
def test_loop_width_of_play_operator_is_plus_two_eps(amplitude, eps, freq_hz) -> None:
    x, m, _ = sine(amplitude, freq_hz)
    width = loop_width_deg(x, play(x, eps), m)
    # exact up to rounding (module docstring); 1e-9 is ~1e6 ulps of 2ε and far below the
    # bias of comparing bin means of samples at different θ_d (up to a step, ~0.04° here)
    assert width == pytest.approx(2.0 * eps, abs=1e-9)


@pytest.mark.parametrize("freq_hz", FREQUENCIES_HZ)
@pytest.mark.parametrize(("amplitude", "eps"), CASES)
def test_leading_loop_has_width_minus_two_eps_and_the_same_size_and_area(
    amplitude, eps, freq_hz
) -> None:
    # θ = 2x − play(x) mirrors the loop about θ = θ_d: ascending x + ε, descending x − ε,
    # so the (descending − ascending) gap is −2ε wherever both branches slide, and the
    # width keeps the sign of its largest-magnitude gap (the largest signed gap would be
    # the one nearest 0, at the outermost level).
    x, m, periods = sine(amplitude, freq_hz)
    lead = 2.0 * x - play(x, eps)
    assert loop_width_deg(x, lead, m) == pytest.approx(-2.0 * eps, abs=1e-9)
    assert hysteresis_size_deg(x, lead, m) == pytest.approx(2.0 * eps, abs=1e-9)
    area = loop_area_deg2(x, lead, m, periods)
    assert area == pytest.approx(4.0 * eps * (amplitude - eps), rel=1e-3)


@pytest.mark.parametrize("freq_hz", FREQUENCIES_HZ)
@pytest.mark.parametrize(("amplitude", "eps"), CASES)
def test_loop_area_of_play_operator_is_four_eps_times_a_minus_eps(amplitude, eps, freq_hz) -> None:
    x, m, periods = sine(amplitude, freq_hz)
    area = loop_area_deg2(x, play(x, eps), m, periods)
    # The sampled path differs from the parallelogram only at its 4 corners a period (each
    # an O((A·ω·dt)²) sliver) and, at 0.37 Hz, by the sub-sample gap that leaves the loop
    # open: measured ≤ 2.3e-5 relative. rel=1e-3 keeps a factor of 2, a per-period
    # normalisation error (×3) or the ε² term (4εA instead, ≥ 11 % off here) failing.
    assert area == pytest.approx(4.0 * eps * (amplitude - eps), rel=1e-3)
    assert periods == pytest.approx(PERIODS - 1, abs=1e-3)


def test_loop_width_skips_unevaluated_samples_and_holds_of_the_master() -> None:
    # a hold (flat θ_d) and a masked hole cut the branches into more runs; the width at
    # equal θ_d is still 2ε, and the hole's samples, set to garbage, are never read
    x, m, _ = sine(20.0, 0.37)
    x = np.concatenate([x[:3000], np.full(400, x[3000]), x[3000:]])
    y = play(x, 3.0)
    m = np.concatenate([m[:3000], np.ones(400, bool), m[3000:]])
    m[5000:5600] = False
    y[5000:5600] = 1e6
    assert loop_width_deg(x, y, m) == pytest.approx(6.0, abs=1e-9)


def test_zero_backlash_gives_zero_size_width_and_area() -> None:
    x, m, periods = sine(20.0, 0.5)
    y = play(x, 0.0)
    np.testing.assert_array_equal(y, x)
    assert hysteresis_size_deg(x, y, m) == 0.0  # e is identically 0
    # both branches lie on θ = θ_d, so their interpolants agree to rounding at every level
    assert loop_width_deg(x, y, m) == pytest.approx(0.0, abs=1e-12)
    assert loop_area_deg2(x, y, m, periods) == pytest.approx(0.0, abs=1e-9)


def test_metrics_refuse_a_non_finite_evaluated_sample_and_non_positive_periods() -> None:
    x, m, _ = sine(20.0, 0.5)
    y = play(x, 2.0)
    y[~m] = np.nan  # outside the evaluated samples: never read
    assert hysteresis_size_deg(x, y, m) == pytest.approx(4.0, abs=1e-9)
    k = int(np.flatnonzero(m)[10])
    y[k] = np.nan
    for metric in (hysteresis_size_deg, loop_width_deg, loop_area_deg2):
        with pytest.raises(EndoservoError, match=rf"theta_deg\[{k}\]=nan is not finite"):
            metric(x, y, m)
    with pytest.raises(EndoservoError, match="periods=0"):
        loop_area_deg2(x, play(x, 2.0), m, 0.0)


def test_rmse_hand_computed_over_the_masked_samples_only():
    d = np.zeros(4)
    a = np.array([1.0, -1.0, 3.0, 100.0])
    m = np.array([True, True, True, False])
    assert rmse_deg(d, a, m) == pytest.approx(math.sqrt(11.0 / 3.0), rel=1e-15)


def test_an_empty_mask_is_a_named_error():
    x, _, _ = sine(20.0, 0.5)
    none = np.zeros(x.shape, bool)
    for metric in (hysteresis_size_deg, loop_width_deg, rmse_deg):
        with pytest.raises(EndoservoError, match="select at least one sample"):
            metric(x, x, none)
    with pytest.raises(EndoservoError, match="selecting >= 1 tick"):
        check_evaluated_mask(none, np.arange(x.size))


def test_loop_width_averages_the_runs_of_each_branch():
    # evaluated: 1 period with eps=2, then 2 periods with eps=4 -> mean branch offset
    # (2 + 4 + 4)/3 on each side, width 2·10/3
    x, m, _ = sine(20.0, 0.5)
    y_a = play(x[:4001], 2.0)
    y = np.concatenate([y_a, play(x[4001:], 4.0, y0=y_a[-1])])
    assert loop_width_deg(x, y, m) == pytest.approx(20.0 / 3.0, abs=1e-9)


def _triangle(n_cycles=3, amp=20):
    up = np.arange(-amp, amp, 1.0)
    return np.concatenate([np.tile(np.concatenate([up, -up]), n_cycles), [-amp]])


def test_a_step_into_an_unevaluated_sample_is_not_used():
    x = _triangle()  # 1 deg per sample: every step spans at least one θ_d level
    y = play(x, 2.0, y0=-22.0)
    m = np.ones(x.size, bool)
    m[50] = False
    y[50] = 1e6
    assert loop_width_deg(x, y, m) == pytest.approx(4.0, abs=1e-9)


def test_loop_width_on_a_staircase_master_with_one_step_runs():
    up = np.repeat(np.arange(0.0, 21.0), 2)  # 0,0,1,1,...: every run is one step
    x = np.concatenate([up, up[::-1], up, up[::-1]])
    assert loop_width_deg(x, play(x, 2.0)) == pytest.approx(4.0, abs=1e-9)


def test_samples_outside_the_5_95_percentile_band_are_not_compared():
    x, m, _ = sine(20.0, 0.5)
    y = x.copy()
    falling = np.r_[np.diff(x) < 0, False]
    y[falling & (x > 0.97 * 20.0)] += 1.0  # a gap only above the top level (0.963 A)
    assert loop_width_deg(x, y, m) == pytest.approx(0.0, abs=1e-12)
