"""vision-observer-pid: the 1 kHz backlash observer on the motor commands and 30 Hz vision.

Against the play operator in closed form, against a known plant that the filter must
identify, and under wild, missing and non-finite estimates.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.signal import lfilter

from endoservo.control import (
    BacklashModel,
    BacklashObserver,
    ObserverConfig,
    ObserverPID,
    PIDConfig,
    make_schedule,
)
from endoservo.errors import EndoservoError
from endoservo.experiments.closed_loop import (
    ClosedLoopConfig,
    build_compensator,
    closed_loop_config_from_dict,
)

#: Agreement with a hand-computed value (floating point only).
EXACT = 1e-12
DT_S = 0.001
SCHEDULE = make_schedule(1000.0, 30.0, 0.010)
#: A model the filter cannot move: no prior uncertainty, no random walk.
FROZEN = ObserverConfig(initial_gain=0.8, initial_gain_std=0.0, initial_half_width_deg=5.0,
                        initial_half_width_std_deg=0.0, initial_bias_std_deg=0.0,
                        bias_walk_deg=0.0, half_width_walk_deg=0.0, motor_speed_deg_s=None,
                        lag_s=0.0)  # fmt: skip


def sine_commands(n_ticks: int, amplitude_deg: float = 30.0) -> np.ndarray:
    t = DT_S * np.arange(n_ticks)
    return np.column_stack([amplitude_deg * np.sin(2 * np.pi * 0.5 * t),
                            0.7 * amplitude_deg * np.cos(2 * np.pi * 0.3 * t)])  # fmt: skip


def predictions_and_play(obs: BacklashObserver, cmds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The observer's predictions on ``cmds`` (T, 2), each from the previous command, and
    FROZEN's play operator (BacklashModel.predict) on the same commands delayed a tick."""
    prev = np.zeros(2)
    got = np.empty_like(cmds)
    for k, c in enumerate(cmds):
        got[k] = obs.predict(k, prev)
        prev = c
    delayed = np.vstack([np.zeros((1, 2)), cmds[:-1]])
    model = BacklashModel(gain=(0.8, 0.8), half_width_deg=(5.0, 5.0), offset_deg=(0.0, 0.0))
    return got, model.predict(delayed)


def test_the_prediction_is_the_play_operator_on_the_previous_command() -> None:
    """With instant motors, θ̃_k = g·play_ε(θ_c[0..k−1]) + b: BacklashModel.predict on the
    commands delayed by one tick."""
    cmds = sine_commands(3000)
    got, want = predictions_and_play(BacklashObserver(FROZEN, 2, DT_S), cmds)
    np.testing.assert_allclose(got, want, atol=EXACT)


def test_with_a_lag_the_prediction_is_the_play_output_low_passed() -> None:
    """y_k = y_{k−1} + α·(g·p_k − y_{k−1}), α = dt / (τ + dt): a first-order filter."""
    tau_s = 0.05
    cmds = sine_commands(3000)
    obs = BacklashObserver(dataclasses.replace(FROZEN, lag_s=tau_s), 2, DT_S)
    got, play = predictions_and_play(obs, cmds)
    alpha = DT_S / (tau_s + DT_S)
    want = lfilter([alpha], [1.0, alpha - 1.0], play, axis=0)
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_measured_motor_positions_replace_the_motor_model() -> None:
    cfg = dataclasses.replace(FROZEN, motor_speed_deg_s=1.0, initial_half_width_deg=0.0)
    obs = BacklashObserver(cfg, 2, DT_S)
    out = obs.predict(0, np.array([50.0, 50.0]), np.array([20.0, np.nan]))
    # joint 1 measured; joint 2 not finite, so both fall back to the model (1 deg/s)
    np.testing.assert_allclose(out, [0.8 * 0.001, 0.8 * 0.001], atol=EXACT)
    out = obs.predict(1, np.array([50.0, 50.0]), np.array([20.0, -10.0]))
    np.testing.assert_allclose(out, [0.8 * 20.0, 0.8 * -10.0], atol=EXACT)


def test_the_modelled_motors_are_rate_limited() -> None:
    cfg = dataclasses.replace(FROZEN, motor_speed_deg_s=100.0, initial_half_width_deg=0.0)
    obs = BacklashObserver(cfg, 2, DT_S)
    for k in range(5):
        out = obs.predict(k, np.array([50.0, -50.0]))
    # 0.1 deg per tick for 5 ticks, on a play of zero width: g·0.5 deg
    np.testing.assert_allclose(out, [0.8 * 0.5, -0.8 * 0.5], atol=EXACT)


def _identify(cfg: ObserverConfig, truth: BacklashModel, seconds: float = 20.0):
    """Feed the observer the truth's output at 30 Hz, 10 ms late; return it afterwards."""
    n = int(seconds / DT_S)
    cmds = sine_commands(n)
    delayed = np.vstack([np.zeros((1, 2)), cmds[:-1]])
    theta = truth.predict(delayed)
    obs = BacklashObserver(cfg, 2, DT_S)
    prev = np.zeros(2)
    errors = []
    for k in range(n):
        est = obs.predict(k, prev)
        errors.append(est - theta[k])
        prev = cmds[k]
        capture = k - SCHEDULE.latency_ticks
        if capture >= 0 and capture % SCHEDULE.period_ticks == 0:
            assert obs.correct(capture, theta[capture])
    return obs, np.array(errors)


def test_it_identifies_the_bias_and_the_half_width_of_a_play_plant() -> None:
    """Noise-free estimates of a play of ε = 6° (gain 0.87, offset 1.5° / −2°): the filter
    starts at ε̂ = 0, b̂ = 0 and ends on the truth, and then predicts the joint between frames."""
    truth = BacklashModel(gain=(0.87, 0.87), half_width_deg=(6.0, 6.0), offset_deg=(1.5, -2.0))
    cfg = ObserverConfig(initial_gain=0.87, measurement_noise_deg=0.5, lag_s=0.0)
    obs, err = _identify(cfg, truth)
    np.testing.assert_allclose(obs.half_width_deg, [6.0, 6.0], atol=0.05)
    np.testing.assert_allclose(obs.bias_deg, [1.5, -2.0], atol=0.05)
    late = err[-5000:]
    assert np.abs(late).max() < 0.1, np.abs(late).max(axis=0)
    assert np.abs(err[:1000]).max() > 3.0  # it did start wrong


def test_with_the_gain_free_it_identifies_the_gain_too() -> None:
    truth = BacklashModel(gain=(0.8, 0.9), half_width_deg=(4.0, 5.0), offset_deg=(0.0, 1.0))
    cfg = ObserverConfig(initial_gain=1.0, initial_gain_std=0.2, gain_walk=0.01,
                         measurement_noise_deg=0.5, lag_s=0.0)  # fmt: skip
    obs, _ = _identify(cfg, truth, seconds=60.0)
    np.testing.assert_allclose(obs.gain, [0.8, 0.9], atol=0.01)
    np.testing.assert_allclose(obs.half_width_deg, [4.0, 5.0], atol=0.1)


def test_one_wild_estimate_moves_the_bias_by_at_most_the_innovation_clip() -> None:
    cfg = ObserverConfig(max_innovation_deg=2.0, initial_bias_std_deg=50.0)
    obs = BacklashObserver(cfg, 2, DT_S)
    obs.predict(0, np.zeros(2))
    assert obs.correct(0, np.array([60.0, -60.0]))
    assert (np.abs(obs.bias_deg) <= 2.0 + EXACT).all()
    assert np.abs(obs.bias_deg).min() > 1.9  # with a wide prior it takes nearly all of it


@pytest.mark.parametrize(
    "capture, value",
    [(0, [np.nan, 0.0]), (0, [np.inf, 0.0]), (5, [1.0, 1.0]), (-3, [1.0, 1.0])],
)
def test_a_measurement_it_cannot_use_changes_nothing(capture: int, value: list[float]) -> None:
    """Not finite, or of a tick not in the history (never predicted, or overwritten)."""
    obs = BacklashObserver(ObserverConfig(), 2, DT_S)
    obs.predict(0, np.array([3.0, -3.0]))
    before = (obs.bias_deg, obs.half_width_deg, obs.gain, obs.covariance)
    assert not obs.correct(capture, np.array(value))
    after = (obs.bias_deg, obs.half_width_deg, obs.gain, obs.covariance)
    for a, b in zip(before, after, strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_non_finite_command_is_refused_by_name() -> None:
    obs = BacklashObserver(ObserverConfig(), 2, DT_S)
    with pytest.raises(EndoservoError, match=r"last_command_deg=.* finite"):
        obs.predict(0, np.array([np.nan, 0.0]))


def test_a_corrections_noise_is_the_r_of_its_kalman_gain() -> None:
    """Only b̂ uncertain (P_b = 4) and φ_b = 1, so b̂ = P_b / (σ² + P_b) · r per joint."""
    cfg = ObserverConfig(initial_bias_std_deg=2.0, initial_half_width_std_deg=0.0,
                         max_innovation_deg=100.0, lag_s=0.0)  # fmt: skip
    obs = BacklashObserver(cfg, 2, DT_S)
    obs.predict(0, np.zeros(2))
    assert obs.correct(0, np.array([3.0, 3.0]), np.array([1.0, 2.0]))
    np.testing.assert_allclose(obs.bias_deg, [4 / 5 * 3.0, 4 / 8 * 3.0], rtol=EXACT)
    fixed = BacklashObserver(dataclasses.replace(cfg, measurement_noise_deg=2.0), 2, DT_S)
    fixed.predict(0, np.zeros(2))
    assert fixed.correct(0, np.array([3.0, 3.0]))  # None: the configured σ on both
    np.testing.assert_allclose(fixed.bias_deg, [4 / 8 * 3.0] * 2, rtol=EXACT)
    for bad in ([1.0, 0.0], [1.0, np.nan], [1.0]):
        with pytest.raises(EndoservoError, match=r"noise_deg=.* finite standard deviations"):
            obs.correct(0, np.array([3.0, 3.0]), np.array(bad))


def test_the_noise_follows_the_running_mean_of_the_match_distance_ratios() -> None:
    """σ_j = σ0·clip(d̄_j^p_j, 1, max), d̄ ← d̄ + (d − d̄)/N, the first ratio setting d̄."""
    cfg = ObserverConfig(measurement_noise_deg=0.5, distance_noise_exponent=(0.0, 2.0),
                         distance_noise_max_factor=3.0, distance_average_frames=4.0)  # fmt: skip
    c = ObserverPID(_pid(), SCHEDULE, cfg)
    assert c.wants_distance_ratios
    np.testing.assert_array_equal(c.measurement_noise_deg, [0.5, 0.5])  # no ratio yet
    c.note_distance_ratio(np.array([5.0, 1.2]))
    np.testing.assert_allclose(c.measurement_noise_deg, [0.5, 0.5 * 1.2**2], rtol=EXACT)
    c.note_distance_ratio(np.array([5.0, 2.0]))  # d̄2 = 1.2 + 0.8 / 4 = 1.4
    np.testing.assert_allclose(c.measurement_noise_deg, [0.5, 0.5 * 1.4**2], rtol=EXACT)
    for nothing in (None, np.array([np.nan, np.inf]), np.array([1.0])):
        c.note_distance_ratio(nothing)  # no ratio, or an unusable one: d̄ stays
    np.testing.assert_allclose(c.measurement_noise_deg, [0.5, 0.5 * 1.4**2], rtol=EXACT)
    c.note_distance_ratio(np.array([1.0, 10.0]))  # d̄2 = 3.55: 12.6 clipped to 3
    np.testing.assert_allclose(c.measurement_noise_deg, [0.5, 1.5], rtol=EXACT)
    for _ in range(40):
        c.note_distance_ratio(np.array([1.0, 0.2]))  # better than training: not below σ0
    np.testing.assert_allclose(c.measurement_noise_deg, [0.5, 0.5], rtol=EXACT)
    c.note_distance_ratio(np.array([1.0, 5.0]))
    c.reset()
    np.testing.assert_array_equal(c.measurement_noise_deg, [0.5, 0.5])
    off = ObserverConfig(distance_noise_exponent=(0.0, 0.0))
    assert not ObserverPID(_pid(), SCHEDULE, off).wants_distance_ratios


def test_an_update_corrects_with_the_match_weighted_noise() -> None:
    """θ2's σ from a ratio of 2 with p = 1 is 2σ0: that joint moves as with a fixed 2σ0,
    the other as with σ0."""
    base = dataclasses.replace(FROZEN, initial_bias_std_deg=2.0, initial_half_width_deg=0.0)

    def bias_after_one_estimate(**kw: object) -> np.ndarray:
        c = ObserverPID(_pid(), SCHEDULE, dataclasses.replace(base, **kw))
        for k in range(3):
            c.command(k, np.zeros(2))
        if c.wants_distance_ratios:
            c.note_distance_ratio(np.array([2.0, 2.0]))
        assert c.update(2, np.zeros(2), np.array([3.0, 3.0]), 1.0, captured_tick=1)
        return c.observer.bias_deg

    weighted = bias_after_one_estimate(distance_noise_exponent=(0.0, 1.0))
    one = bias_after_one_estimate(distance_noise_exponent=(0.0, 0.0))
    two = bias_after_one_estimate(distance_noise_exponent=(0.0, 0.0), measurement_noise_deg=2.0)
    assert weighted[0] == one[0] and weighted[1] == two[1] and two[1] < one[1]


def _pid(limit_deg: float = 10.0) -> PIDConfig:
    return PIDConfig(kp=(10.0, 10.0), ki=(40.0, 40.0), limit_deg=(limit_deg, limit_deg))


def test_the_pid_acts_every_tick_on_the_estimate() -> None:
    """Before any vision the PID holds f = 0; after one accepted estimate it runs every
    tick on θ_d − θ̃, its f is Kp·e + Ki·Σ(dt·e) as for a 1 kHz VisionPID."""
    cfg = dataclasses.replace(FROZEN, initial_half_width_deg=0.0)
    c = ObserverPID(PIDConfig(kp=(2.0,), ki=(0.0,), kd=(0.0,), limit_deg=(20.0,)), SCHEDULE, cfg)
    assert c.command(0, np.array([1.0]))[0] == 1.0  # no vision yet: open loop
    assert c.update(1, np.array([1.0]), np.array([0.0]), 1.0, captured_tick=0)
    out = c.command(2, np.array([1.0]))
    # θ̃ at tick 2 is g·θ_c[1] = 0.8 (instant motors, no dead zone); b̂ frozen at 0
    assert out[0] == pytest.approx(1.0 + 2.0 * (1.0 - 0.8), abs=EXACT)


def test_the_feed_forward_is_the_observers_half_width_times_a_smooth_sign() -> None:
    """No vision, so f = 0, and no hold decay: θ_c = θ_d + ε̂·tanh(θ̇_d / v_s), clipped to
    ±limit_deg."""
    cfg = dataclasses.replace(FROZEN, feedforward_velocity_deg_s=10.0)
    pid = dataclasses.replace(_pid(), hold_decay_s=None)
    c = ObserverPID(pid, SCHEDULE, cfg)
    sigma = np.tanh(1.0)  # θ̇_d = 0.01 deg per 1 ms tick = 10 deg/s = v_s
    for k in range(1, 4):
        d = np.array([0.01 * k, -0.01 * k])
        out = c.command(k, d)
        np.testing.assert_allclose(out, d + np.array([5.0 * sigma, -5.0 * sigma]), atol=EXACT)
        np.testing.assert_allclose(c.correction_deg, out - d, atol=EXACT)
    assert (c.pid_correction_deg == 0.0).all()
    clipped = ObserverPID(pid, SCHEDULE, dataclasses.replace(cfg, limit_deg=2.0))
    clipped.command(0, np.zeros(2))
    np.testing.assert_allclose(clipped.command(1, np.array([0.01, 0.0])), [2.01, 0.0], atol=EXACT)
    off = ObserverPID(pid, SCHEDULE, dataclasses.replace(cfg, feedforward_velocity_deg_s=None))
    off.command(0, np.zeros(2))
    np.testing.assert_allclose(off.command(1, np.array([0.01, 0.0])), [0.01, 0.0], atol=EXACT)


def test_estimates_it_must_reject() -> None:
    c = ObserverPID(_pid(), SCHEDULE)
    d = np.zeros(2)
    for k in range(40):
        c.command(k, d)
    assert not c.update(12, d, None, 0.0, captured_tick=2)  # lost frame
    assert not c.update(12, d, np.array([0.0, 0.0]), 0.1, captured_tick=2)  # low confidence
    assert not c.update(12, d, np.array([np.nan, 0.0]), 1.0, captured_tick=2)
    assert c.update(13, d, np.array([0.5, 0.5]), 1.0, captured_tick=3)
    assert not c.update(14, d, np.array([0.5, 0.5]), 1.0, captured_tick=3)  # stale
    assert (c.accepted, c.rejected) == (1, 4)


def test_limits_hold_and_nan_never_gets_out() -> None:
    """Wild, missing and NaN estimates and a NaN master: every command is finite,
    |θ_c − θ_d| stays within the total limit wherever θ_d is finite, and |f| within its
    own clamp."""
    rng = np.random.default_rng(0)
    cfg = ObserverConfig(limit_deg=12.0)
    c = ObserverPID(_pid(limit_deg=10.0), SCHEDULE, cfg)
    cmds = sine_commands(6000, 40.0)
    for k, d in enumerate(cmds):
        d = d.copy()
        if k % 977 == 0:
            d[1] = np.nan
        out = c.command(k, d)
        assert np.isfinite(out).all()
        ok = np.isfinite(d)
        assert (np.abs(out[ok] - d[ok]) <= 12.0 + 1e-9).all()
        assert (np.abs(c.pid_correction_deg) <= 10.0).all()
        if k % 33 == 10:
            m = [None, np.array([np.nan, 1.0]), rng.normal(0, 60, 2)][k % 3]
            c.update(k, np.nan_to_num(d), m, 1.0, captured_tick=k - 10)
    assert np.isfinite(c.observer.bias_deg).all() and np.isfinite(c.observer.half_width_deg).all()


def test_without_vision_the_correction_decays_to_the_open_loop() -> None:
    """After max_coast_s without an accepted estimate, f decays with the PID's hold decay."""
    cfg = ObserverConfig(max_coast_s=0.1)
    pid = dataclasses.replace(_pid(limit_deg=20.0), hold_decay_s=0.2)
    c = ObserverPID(pid, SCHEDULE, cfg)
    d = np.array([10.0, -10.0])
    for k in range(200):
        c.command(k, d)
        if k % 33 == 10:
            c.update(k, d, np.zeros(2), 1.0, captured_tick=k - 10)  # the joint seems stuck
    f_then = np.abs(c.correction_deg).min()
    assert f_then > 5.0
    for k in range(200, 200 + 100 + 1000):  # 0.1 s of coasting, then 5 decay times
        c.command(k, d)
    assert np.abs(c.correction_deg).max() < f_then * np.exp(-4.5)


def test_a_long_outage_decays_the_feed_forward_too() -> None:
    """The feed-forward ε̂·σ decays with f once the observer has coasted max_coast_s, so
    that a moving master returns to the open loop; the next estimate restores it."""
    cfg = dataclasses.replace(FROZEN, feedforward_velocity_deg_s=10.0, max_coast_s=0.1)
    pid = dataclasses.replace(_pid(), hold_decay_s=0.2)
    c = ObserverPID(pid, SCHEDULE, cfg)
    ramp = np.array([0.01, -0.01])  # 10 deg/s per tick of 1 ms: σ = ±tanh(1)
    c.command(0, np.zeros(2))
    c.update(0, np.zeros(2), np.zeros(2), 1.0, captured_tick=0)
    for k in range(1, 1400):  # 0.1 s of coasting, then 6.5 decay times
        c.command(k, k * ramp)
    ff = np.abs(c.correction_deg - c.pid_correction_deg)
    assert (ff < 5.0 * np.tanh(1.0) * np.exp(-6.0)).all(), ff
    assert c.update(1400, 1400 * ramp, np.zeros(2), 1.0, captured_tick=1399)
    c.command(1400, 1400 * ramp)
    ff = c.correction_deg - c.pid_correction_deg
    np.testing.assert_allclose(np.abs(ff), 5.0 * np.tanh(1.0), rtol=1e-9)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"initial_gain": 0.0}, r"initial_gain=0.0 is out of range"),
        (
            {"initial_half_width_deg": 50.0},
            r"initial_half_width_deg=50.0 deg \(at most max_half_width_deg\) is out of range",
        ),
        ({"measurement_noise_deg": 0.0}, r"measurement_noise_deg=0.0 deg is out of range"),
        ({"bias_walk_deg": -1.0}, r"bias_walk_deg=-1.0 deg is out of range"),
        ({"motor_speed_deg_s": 0.0}, r"motor_speed_deg_s=0.0 deg/s is out of range"),
        ({"max_coast_s": float("nan")}, r"max_coast_s=nan"),
        ({"feedforward_velocity_deg_s": 0.0}, r"feedforward_velocity_deg_s=0.0 deg/s is out"),
        ({"limit_deg": -1.0}, r"limit_deg=-1.0 deg is out of range"),
        ({"distance_noise_exponent": (1.0,)}, r"distance_noise_exponent=\(1.0,\) is not two"),
        ({"distance_noise_exponent": (0.0, -1.0)}, r"distance_noise_exponent\[θ2\]=-1.0 is"),
        ({"distance_noise_max_factor": 0.5}, r"distance_noise_max_factor=0.5 is out of range"),
        ({"distance_average_frames": 0.0}, r"distance_average_frames=0.0 is out of range"),
    ],
)
def test_bad_config_is_named(kw: dict, match: str) -> None:
    with pytest.raises(EndoservoError, match=match):
        ObserverConfig(**kw)


def test_the_loop_config_builds_it_and_a_file_can_set_it() -> None:
    cfg = closed_loop_config_from_dict(
        {
            "compensator": "vision-observer-pid",
            "observer": {"bias_walk_deg": 2.0},
            "observer_pid": {"limit_deg": [20, 20]},
        }
    )
    comp = build_compensator(cfg, 2)
    assert isinstance(comp, ObserverPID)
    assert comp.config.bias_walk_deg == 2.0
    assert cfg.feedback_pid() is cfg.observer_pid
    assert cfg.observer_pid.limit_deg == (20.0, 20.0)
    with pytest.raises(EndoservoError, match=r"observer: half_width_walk_deg=-2"):
        closed_loop_config_from_dict({"observer": {"half_width_walk_deg": -2}})
    with pytest.raises(EndoservoError, match="observer_pid is set for 1 joint"):
        ClosedLoopConfig(observer_pid=PIDConfig(kp=(1.0,), ki=(1.0,), kd=(0.0,),
                                                limit_deg=(5.0,))).check_joints(2)  # fmt: skip
