"""The multi-rate schedule: capture and delivery ticks, and the rates it rejects."""

from __future__ import annotations

import numpy as np
import pytest

from endoservo.control import RATE_TOLERANCE, make_schedule
from endoservo.errors import EndoservoError


def test_paper_rates_capture_every_33rd_tick_without_latency():
    s = make_schedule(1000.0, 30.0, 0.0)
    assert s.period_ticks == 33
    assert s.latency_ticks == 0
    np.testing.assert_array_equal(s.capture_ticks(100), [0, 33, 66, 99])
    np.testing.assert_array_equal(s.delivery_ticks(100), [0, 33, 66, 99])
    assert s.dt_s == pytest.approx(1e-3)
    assert s.period_s == pytest.approx(0.033)
    assert s.effective_vision_rate_hz == pytest.approx(1000.0 / 33.0)


@pytest.mark.parametrize(
    ("latency_s", "ticks"), [(0.010, 10), (0.0101, 11), (0.0005, 1), (0.032, 32)]
)
def test_latency_delays_delivery_by_whole_ticks(latency_s, ticks):
    s = make_schedule(1000.0, 30.0, latency_s)
    assert s.latency_ticks == ticks
    np.testing.assert_array_equal(s.delivery_ticks(70), [ticks, 33 + ticks, 66 + ticks])


def test_encoder_rate_schedule_is_every_tick():
    s = make_schedule(1000.0, 1000.0, 0.0)
    assert s.period_ticks == 1
    np.testing.assert_array_equal(s.capture_ticks(4), [0, 1, 2, 3])


def test_near_integer_ratio_is_accepted_and_rounded():
    # 1000/45 = 22.2 ticks: within the tolerance of 22.
    assert abs(1000 / 45 - 22) / (1000 / 45) < RATE_TOLERANCE
    assert make_schedule(1000.0, 45.0).period_ticks == 22
    assert make_schedule(500.0, 25.0).period_ticks == 20


def test_measured_latency_is_capped_before_the_next_capture():
    s = make_schedule(1000.0, 30.0, 0.0)
    assert s.latency_ticks_for(0.0042) == 5
    assert s.latency_ticks_for(0.5) == 32


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"vision_rate_hz": 400.0}, "does not divide"),
        ({"vision_rate_hz": 0.0}, "vision_rate_hz"),
        ({"vision_rate_hz": -30.0}, "vision_rate_hz"),
        ({"vision_rate_hz": float("nan")}, "vision_rate_hz"),
        ({"vision_rate_hz": 2000.0}, "exceeds control_rate_hz"),
        # a frame every 1000 s (or 1e300): the trial would silently be open loop
        ({"vision_rate_hz": 0.001}, r"vision_rate_hz=0.001 is out of range; valid: 0.1 Hz"),
        ({"vision_rate_hz": 1e-300}, "vision_rate_hz=1e-300 is out of range"),
        ({"control_rate_hz": 0.0}, "control_rate_hz"),
        ({"control_rate_hz": -1000.0}, "control_rate_hz"),
        ({"latency_s": 0.033}, "latency_s"),
        ({"latency_s": 0.1}, "one short of a frame period"),
        # the message's bound is the one applied: 0.0321 s rounds up to 33 ticks
        ({"latency_s": 0.0321}, r"valid: 0 <= latency_s <= 0\.032 s \(32 control ticks"),
        ({"latency_s": True}, "latency_s=True is not a number"),
        ({"latency_s": -0.001}, "latency_s"),
        ({"latency_s": float("inf")}, "latency_s"),
    ],
)
def test_invalid_rates_and_latencies_are_rejected(kwargs, match):
    args = {"control_rate_hz": 1000.0, "vision_rate_hz": 30.0, "latency_s": 0.0, **kwargs}
    with pytest.raises(EndoservoError, match=match):
        make_schedule(**args)
