"""The closed loop on the `paper` plant with an oracle estimator (true angle + noise).

The oracle is a test double: it reads the plant's true state; the camera returns a blank
image. A short sine keeps the suite fast; the assertions are the paper's claims in
miniature: vision-pid removes most of the error at a large bend, the encoder bounds are
ordered, and a feed-forward identified at 0° is good there and degrades at 270°.
"""

from __future__ import annotations

import numpy as np
import pytest
from closed_loop_doubles import BlankCamera, OracleEstimator

from endoservo.control import PIDConfig
from endoservo.experiments.closed_loop import (
    ClosedLoopConfig,
    build_compensator,
    closed_loop_metrics,
    identify_feedforward,
    motor_joint_angles,
    run_closed_loop,
    sine_evaluation_mask,
)
from endoservo.experiments.trajectories import SineTrajectory
from endoservo.kinematics import joint_from_motors_deg, motors_from_joint_deg
from endoservo.plant.profiles import load_profile
from endoservo.plant.tsm import TendonSheathPlant

#: Short test sine: 3 periods at 0.3 Hz over most of the joint ranges (10 s), with reversals
#: as sharp as the reference sine's (amplitude·ω² of 71 and 107 deg/s²).
TRAJ = SineTrajectory(amplitude_deg=(20.0, 30.0), offset_deg=(22.5, 0.0), frequency_hz=0.3,
                      periods=3)  # fmt: skip
#: Estimate noise (deg) of the oracle, as the real estimator's error on the bench.
NOISE_DEG = 2.0
#: Required RMSE reduction of vision-pid against no compensation.
MIN_REDUCTION = 0.60


@pytest.fixture(scope="module")
def plant_config():
    return load_profile("paper").plant


@pytest.fixture(scope="module")
def feedforward(plant_config):
    return identify_feedforward(plant_config)


@pytest.fixture(scope="module")
def runs(plant_config, feedforward):
    """name -> (result, metrics rows) for the trials the tests compare."""
    out = {}
    trials = [("none", 180.0), ("vision-pid", 180.0), ("encoder-pid-30hz", 180.0),
              ("encoder-pid-1khz", 180.0), ("none", 0.0), ("model-ff", 0.0),
              ("model-ff", 270.0), ("vision-observer-pid", 180.0)]  # fmt: skip
    for name, bend in trials:
        plant = TendonSheathPlant(plant_config, bend)
        cfg = ClosedLoopConfig(compensator=name, seed=3)
        comp = feedforward if name == "model-ff" else None
        res = run_closed_loop(plant, TRAJ, cfg, compensator=comp, camera=BlankCamera(),
                              estimator=OracleEstimator(plant, NOISE_DEG, seed=3))  # fmt: skip
        out[(name, bend)] = (res, closed_loop_metrics(res, sine_evaluation_mask(res.t_s, TRAJ)))
    return out


def rmse(runs, name, bend):
    return np.array([r["rmse_deg"] for r in runs[(name, bend)][1]])


def test_vision_pid_removes_most_of_the_error_at_180(runs):
    assert (
        rmse(runs, "vision-pid", 180.0) <= (1 - MIN_REDUCTION) * rmse(runs, "none", 180.0)
    ).all()


def test_the_observer_pid_removes_most_of_the_error_at_180(runs):
    """The 1 kHz estimate from the motors and vision: at least vision-pid's reduction."""
    assert (
        rmse(runs, "vision-observer-pid", 180.0) <= (1 - MIN_REDUCTION) * rmse(runs, "none", 180.0)
    ).all()


def test_the_observer_pid_reads_the_motors_every_tick(plant_config):
    """On the tendon-sheath plant the runner hands the observer, after every step, the
    joint angles that the motors' measured positions mean (Eq. 5-6 inverted)."""
    plant = TendonSheathPlant(plant_config, 90.0)
    cfg = ClosedLoopConfig(compensator="vision-observer-pid")
    comp = build_compensator(cfg, 2)
    seen: list[tuple[int, np.ndarray | None]] = []
    sense = comp.sense
    comp.sense = lambda k, m: (seen.append((k, m)), sense(k, m))[1]
    short = SineTrajectory(amplitude_deg=(20.0, 30.0), offset_deg=(22.5, 0.0), frequency_hz=1.0,
                           periods=2)  # fmt: skip
    res = run_closed_loop(plant, short, cfg, compensator=comp, camera=BlankCamera(),
                          estimator=OracleEstimator(plant, NOISE_DEG, seed=0))  # fmt: skip
    assert [k for k, _ in seen] == list(range(len(res.t_s)))
    kin = plant_config.kinematics
    for k in (0, 500, len(seen) - 1):
        want = joint_from_motors_deg(res.motor_deg[k, :, 0], res.motor_deg[k, :, 1], kin)
        np.testing.assert_allclose(seen[k][1], want, atol=1e-12)


def test_motor_joint_angles_inverts_the_kinematics_and_refuses_what_it_cannot(plant_config):
    kin = plant_config.kinematics
    theta = np.array([30.0, -45.0])
    qa, qb = motors_from_joint_deg(theta, kin)
    np.testing.assert_allclose(motor_joint_angles(np.column_stack([qa, qb]), kin), theta,
                               atol=1e-9)  # fmt: skip
    assert motor_joint_angles(np.full((2, 2), np.nan), kin) is None  # a plant without motors
    assert motor_joint_angles(np.column_stack([qa, qb]), None) is None  # no kinematics
    assert motor_joint_angles(np.array([[1e6, 0.0], [0.0, 0.0]]), kin) is None  # no such angle


def test_encoder_pid_at_1khz_is_at_least_as_good_as_at_30hz(runs):
    assert (rmse(runs, "encoder-pid-1khz", 180.0) <= rmse(runs, "encoder-pid-30hz", 180.0)).all()


def test_feedforward_identified_at_0_is_good_there_and_degrades_at_270(runs):
    assert (rmse(runs, "model-ff", 0.0) < rmse(runs, "none", 0.0)).all()
    assert (rmse(runs, "model-ff", 270.0) > rmse(runs, "model-ff", 0.0)).all()


def test_every_run_stays_finite_and_within_the_correction_limit(runs):
    for (name, _), (res, _rows) in runs.items():
        assert np.isfinite(res.theta_c_deg).all(), name
        assert np.isfinite(res.motor_deg).all(), name
        assert (np.abs(res.theta_c_deg) <= 90.0).all(), name
        pid = res.config.feedback_pid()
        if name == "vision-observer-pid":  # f + the feed-forward, within the total limit
            limit = res.config.observer.limit_deg
            assert (np.abs(res.correction_deg) <= limit + 1e-12).all(), name
        elif pid is not None:
            assert (np.abs(res.correction_deg) <= np.array(pid.limit_deg) + 1e-12).all(), name
        elif name == "none":
            assert (res.correction_deg == 0.0).all()


def test_vision_run_records_the_schedule_and_the_estimates(runs):
    res, rows = runs[("vision-pid", 180.0)]
    sched = res.schedule
    n = len(res.t_s)
    np.testing.assert_array_equal(res.capture_ticks, sched.capture_ticks(n))
    np.testing.assert_array_equal(res.delivery_ticks, res.capture_ticks + sched.latency_ticks)
    assert sched.period_ticks == 33 and sched.latency_ticks == 10
    hat = np.isfinite(res.theta_hat_deg[:, 0])
    np.testing.assert_array_equal(np.flatnonzero(hat), res.capture_ticks)
    # f changes only at delivery ticks (held in between, Eq. 9); it acts from the next tick
    changes = np.flatnonzero(np.any(np.diff(res.correction_deg, axis=0) != 0, axis=1)) + 1
    assert set(changes - 1) <= set(res.delivery_ticks.tolist())
    for r in rows:
        assert r["estimation_rmse_deg"] == pytest.approx(NOISE_DEG, rel=0.25)
        assert r["latency_ms_p50"] is not None and r["latency_ms_p99"] >= r["latency_ms_p50"]
    delivered = res.delivery_ticks < n  # the last frame may be due after the run ends
    assert res.measurement == "vision" and not res.dropped.any()
    np.testing.assert_array_equal(res.applied, delivered)


def test_encoder_runs_also_record_vision_when_a_camera_is_given(runs):
    res, rows = runs[("encoder-pid-30hz", 180.0)]
    assert res.measurement == "encoder"
    assert res.capture_ticks.size > 0 and not res.applied.any()
    # The oracle's error is N(0, NOISE_DEG²) per joint and frame, independent of the loop,
    # so over the n evaluated frames the RMS estimates NOISE_DEG with a relative standard
    # error of 1/sqrt(2n) (var of s² is 2σ⁴/n): n = 203 gives 5.0 %; 4.5 of them is 22 %.
    # Measured: 1.977 and 1.907 deg (-1.2 %, -4.7 %).
    m = sine_evaluation_mask(res.t_s, TRAJ)
    n = int(m[res.capture_ticks].sum())
    assert n > 150  # ~2/3 of 10 s at 30 Hz; keeps the tolerance below ~25 %
    rel = 4.5 / np.sqrt(2 * n)
    for r in rows:
        assert r["estimation_rmse_deg"] == pytest.approx(NOISE_DEG, rel=rel)


def test_lost_and_dropped_frames_hold_the_correction_and_stay_safe(plant_config):
    plant = TendonSheathPlant(plant_config, 180.0)
    none = run_closed_loop(plant, TRAJ, ClosedLoopConfig(compensator="none"))
    cfg = ClosedLoopConfig(compensator="vision-pid", frame_drop_probability=0.2, seed=5)
    est = OracleEstimator(plant, NOISE_DEG, seed=1, lost_every=4)
    res = run_closed_loop(plant, TRAJ, cfg, camera=BlankCamera(), estimator=est)
    assert np.isfinite(res.theta_c_deg).all()
    assert (np.abs(res.correction_deg) <= np.array(cfg.pid.limit_deg)).all()
    n = res.capture_ticks.size
    assert 0.1 * n < res.dropped.sum() < 0.3 * n
    delivered = res.delivery_ticks < len(res.t_s)
    lost = ~res.dropped & (res.confidence == 0.0)  # the oracle's NaN estimates
    assert est.calls // 4 - 1 <= lost.sum() <= est.calls // 4
    np.testing.assert_array_equal(res.applied, delivered & ~res.dropped & ~lost)
    assert res.updates_rejected == (delivered & (res.dropped | lost)).sum()
    assert res.updates_accepted == res.applied.sum()
    m = sine_evaluation_mask(res.t_s, TRAJ)
    for a, b in zip(closed_loop_metrics(res, m), closed_loop_metrics(none, m), strict=True):
        assert a["rmse_deg"] < b["rmse_deg"]
        assert b["estimation_rmse_deg"] is None and b["latency_ms_p50"] is None


def test_rate_gate_keeps_wild_estimates_from_driving_the_loop(plant_config):
    """10 % of the estimates are wild (uniform ±60°) at full confidence: without the rate
    gate the loop chases them and ends several degrees worse than with clean estimates;
    with it, it stays within a little of the clean loop, and inside the open loop."""
    m = sine_evaluation_mask(TRAJ.sample(plant_config.dt_s)[0], TRAJ)

    def hysteresis(pid: PIDConfig | None, outliers: float, name: str = "vision-pid"):
        plant = TendonSheathPlant(plant_config, 90.0)
        cfg = ClosedLoopConfig(compensator=name, pid=pid or PIDConfig())
        est = OracleEstimator(plant, NOISE_DEG, seed=2, outlier_fraction=outliers)
        res = run_closed_loop(plant, TRAJ, cfg, camera=BlankCamera(), estimator=est)
        return np.array([r["hysteresis_size_deg"] for r in closed_loop_metrics(res, m)])

    open_loop = hysteresis(None, 0.0, "none")
    clean = hysteresis(None, 0.0)
    gated = hysteresis(None, 0.1)
    ungated = hysteresis(PIDConfig(max_joint_speed_deg_s=None), 0.1)
    # measured: open loop 19.6/21.8°, clean 9.2/10.8°, gated 9.9/11.5°, ungated 13.5/16.9°
    assert (gated <= clean + 1.5).all()
    assert (gated < open_loop).all()
    assert (ungated > gated + 3.0).all()
