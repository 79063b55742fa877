"""The closed-loop runner's plumbing: validation, schedule, camera, latency, results."""

from __future__ import annotations

import itertools
from types import SimpleNamespace

import numpy as np
import pytest
from closed_loop_doubles import BlankCamera, OracleEstimator, RecordingRenderer, SlowEstimator

from endoservo.control import PIDConfig
from endoservo.errors import EndoservoError
from endoservo.experiments.closed_loop import (
    ClosedLoopConfig,
    build_compensator,
    check_trajectory,
    closed_loop_metrics,
    evaluation_mask,
    run_closed_loop,
)
from endoservo.experiments.master import teleop_trajectory
from endoservo.experiments.sensors import SimulatedCamera
from endoservo.experiments.trajectories import SineTrajectory
from endoservo.plant.profiles import load_profile
from endoservo.plant.tsm import TendonSheathPlant


@pytest.fixture(scope="module")
def plant():
    return TendonSheathPlant(load_profile("paper").plant, 90.0)


def short(n: int = 400, j: int = 2):
    t = 0.001 * np.arange(1, n + 1)
    return t, np.column_stack([10 * np.sin(2 * np.pi * t)] * j)


def test_camera_only_gets_frame_indices_and_the_estimates_follow_the_schedule(plant):
    cam = BlankCamera()
    res = run_closed_loop(plant, short(), ClosedLoopConfig(), camera=cam,
                          estimator=OracleEstimator(plant))  # fmt: skip
    assert cam.frames == list(range(res.capture_ticks.size))
    # an estimator that reports no match distances: NaN ratios, one row per frame
    assert res.distance_ratio.shape == (res.capture_ticks.size, 2)
    assert np.isnan(res.distance_ratio).all()
    np.testing.assert_array_equal(res.capture_ticks, np.arange(0, 400, 33))
    np.testing.assert_array_equal(res.delivery_ticks, res.capture_ticks + 10)
    # noise-free oracle: θ̂ is the true angle at the capture tick
    np.testing.assert_allclose(
        res.theta_hat_deg[res.capture_ticks], res.theta_deg[res.capture_ticks]
    )
    assert not res.theta_deg.flags.writeable


def test_measured_latency_follows_the_estimator_wall_time(plant):
    cfg = ClosedLoopConfig(latency_s=None)
    res = run_closed_loop(plant, short(300), cfg, camera=BlankCamera(),
                          estimator=SlowEstimator(plant, 0.004))  # fmt: skip
    lag = res.delivery_ticks - res.capture_ticks
    assert (lag >= 4).all() and (lag <= 32).all()
    expected = [res.schedule.latency_ticks_for(ms * 1e-3) for ms in res.estimate_ms]
    np.testing.assert_array_equal(lag, expected)


def test_the_compensator_is_told_when_each_delivered_frame_was_captured(plant):
    """With a measured latency (which can jitter), update() gets each frame's capture tick."""
    cfg = ClosedLoopConfig(latency_s=None)
    comp = build_compensator(cfg, plant.n_joints)
    seen: list[tuple[int, int | None]] = []
    real = comp.update

    def spy(tick, theta_d, measurement, confidence, *, captured_tick=None):
        seen.append((tick, captured_tick))
        return real(tick, theta_d, measurement, confidence, captured_tick=captured_tick)

    comp.update = spy  # type: ignore[method-assign]
    res = run_closed_loop(plant, short(300), cfg, compensator=comp, camera=BlankCamera(),
                          estimator=SlowEstimator(plant, 0.004))  # fmt: skip
    pairs = zip(res.delivery_ticks.tolist(), res.capture_ticks.tolist(), strict=True)
    delivered = [(d, c) for d, c in pairs if d < 300]  # a frame due after the end is not
    assert seen == delivered and len(delivered) >= 8
    assert all(d > c for d, c in delivered)  # delivered after the capture, as measured


def test_simulated_camera_films_the_plant_state_with_frame_to_frame_velocity(plant):
    renderer = RecordingRenderer()
    cam = SimulatedCamera(renderer, plant, frame_period_s=0.033)
    res = run_closed_loop(plant, short(), ClosedLoopConfig(), camera=cam,
                          estimator=OracleEstimator(plant))  # fmt: skip
    calls = np.array(renderer.calls)
    ticks = res.capture_ticks
    np.testing.assert_allclose(calls[:, :2], res.theta_deg[ticks])
    np.testing.assert_allclose(calls[1:, 2:4], np.diff(res.theta_deg[ticks], axis=0) / 0.033)
    np.testing.assert_array_equal(calls[:, 4], np.arange(len(ticks)))
    with pytest.raises(EndoservoError, match="theta_deg"):
        SimulatedCamera(renderer, object())


def test_teleop_trajectory_runs_closed_loop_and_reports_progress(plant):
    seen = []
    traj = teleop_trajectory(1.5, 0.001, seed=2)
    res = run_closed_loop(plant, traj, ClosedLoopConfig(compensator="encoder-pid-1khz"),
                          progress=lambda d, n: seen.append((d, n)))  # fmt: skip
    assert seen == [(1000, 1500), (1500, 1500)]
    assert res.updates_accepted == 1500 and res.capture_ticks.size == 0
    rows = closed_loop_metrics(res, evaluation_mask(res.t_s, 0.5))
    assert [r["joint"] for r in rows] == [1, 2]
    assert rows[0]["estimation_rmse_deg"] is None
    assert set(res.columns()) >= {"t_s", "theta1_d_deg", "theta2_hat_deg", "f2_deg"}
    motors = res.columns(motors=True)
    assert set(motors) - set(res.columns()) == {f"motor{j}{s}_deg" for j in (1, 2) for s in "ab"}
    np.testing.assert_array_equal(motors["motor2b_deg"], res.motor_deg[:, 1, 1])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"compensator": "pid"}, "compensator"), ({"latency_s": 0.05}, "latency_s"),
     ({"vision_rate_hz": 400.0}, "does not divide"),
     ({"frame_drop_probability": 1.5}, "frame_drop_probability"), ({"seed": -1}, "seed")],
)  # fmt: skip
def test_invalid_config_is_rejected(kwargs, match):
    with pytest.raises(EndoservoError, match=match):
        ClosedLoopConfig(**kwargs)


def test_invalid_runs_are_rejected(plant):
    t, d = short()
    with pytest.raises(EndoservoError, match="needs a camera and an estimator"):
        run_closed_loop(plant, (t, d), ClosedLoopConfig())
    with pytest.raises(EndoservoError, match="not sampled"):
        run_closed_loop(plant, (2 * t, d), ClosedLoopConfig(compensator="none"))
    with pytest.raises(EndoservoError, match=r"\(T, 2\)"):
        run_closed_loop(plant, short(j=1), ClosedLoopConfig(compensator="none"))
    bad = d.copy()
    bad[5, 1] = np.nan
    with pytest.raises(EndoservoError, match="NaN"):
        run_closed_loop(plant, (t, bad), ClosedLoopConfig(compensator="none"))
    with pytest.raises(EndoservoError, match="does not match"):
        run_closed_loop(plant, (t, d), ClosedLoopConfig(compensator="none", control_rate_hz=500))
    with pytest.raises(EndoservoError, match="plant_config"):
        build_compensator(ClosedLoopConfig(compensator="model-ff"), 2)
    res = run_closed_loop(plant, (t, d), ClosedLoopConfig(compensator="none"))
    with pytest.raises(EndoservoError, match="evaluated_mask"):
        closed_loop_metrics(res, np.ones(3, bool))


def test_the_sampling_check_does_not_loosen_with_the_length(plant):
    # a tolerance that grew with t[-1] passed a 2 ms (and a 1.5 ms) trajectory for this
    # 1 ms plant once it was over 1000 s long: it would have run two times too fast
    n = 800_000
    zeros = np.zeros((n, 2))
    for dt_s in (0.002, 0.0015, 0.00101):
        with pytest.raises(EndoservoError, match="not sampled"):
            check_trajectory((dt_s * np.arange(1, n + 1), zeros), plant)
    # the plant's own grid passes at that length, and so does a float64 linspace of it
    t, _ = check_trajectory((0.001 * np.arange(1, n + 1), zeros), plant)
    assert t[-1] == pytest.approx(800.0)
    check_trajectory((np.linspace(0.001, 800.0, n), zeros), plant)


@pytest.mark.parametrize(
    ("compensator", "between_frames"),
    [("vision-pid", "hold"), ("encoder-pid-30hz", "hold"), ("model-ff", "hold"),
     ("vision-pid", "reevaluate"), ("encoder-pid-30hz", "reevaluate")],
)  # fmt: skip
def test_segmented_run_equals_the_tick_by_tick_loop(plant, compensator, between_frames):
    """The runner advances the plant a segment at a time; the result must be the loop of
    the module docstring run one tick at a time (to rounding)."""
    t, d = short(700)
    cfg = ClosedLoopConfig(compensator=compensator, observe_vision=False,
                           pid=PIDConfig(between_frames=between_frames))  # fmt: skip
    res = run_closed_loop(plant, (t, d), cfg, camera=BlankCamera(),
                          estimator=OracleEstimator(plant, 1.0, seed=4))  # fmt: skip

    comp = build_compensator(cfg, 2, plant_config=plant.config)
    est = OracleEstimator(plant, 1.0, seed=4)
    sched = cfg.schedule()
    plant.reset()
    comp.reset()
    theta, corr, due = np.zeros_like(d), np.zeros_like(d), None
    for k in range(len(t)):
        reading = plant.step(comp.command(k, d[k]))
        theta[k], corr[k] = reading.theta_deg, comp.correction_deg
        if k % sched.period_ticks == 0 and compensator != "model-ff":
            if compensator == "vision-pid":
                e = est.estimate(BlankCamera().image)
                due = (k + sched.latency_ticks, np.array([e.theta1_deg, e.theta2_deg]))
            else:
                comp.update(k, d[k], reading.encoder_deg, 1.0)
        if due is not None and k == due[0]:
            comp.update(k, d[k], due[1], 1.0)
            due = None
    np.testing.assert_allclose(res.theta_deg, theta, atol=1e-9)
    np.testing.assert_allclose(res.correction_deg, corr, atol=1e-9)
    assert np.abs(corr).max() > 0.5  # the loop did correct something


def test_a_trials_camera_blurs_over_the_period_its_frames_really_come_at(monkeypatch):
    """Frames come every 33 ticks of 1 ms (0.033 s), not every 1/30 s: the camera's
    motion-blur velocity must use the schedule's period."""
    from endoservo.experiments import table2

    class Stop(Exception):
        pass

    seen = {}

    def camera(renderer, plant, *, frame_period_s):
        seen["period_s"] = frame_period_s
        raise Stop

    no_renderer = SimpleNamespace(close=lambda: None)
    monkeypatch.setattr(table2, "EndoscopeRenderer", lambda *a, **k: no_renderer)
    monkeypatch.setattr(table2, "SimulatedCamera", camera)
    config = ClosedLoopConfig(compensator="vision-pid")
    with pytest.raises(Stop):
        table2.run_trial(load_profile("paper").plant, 0.0, config, SineTrajectory(periods=2),
                         estimator=object())  # fmt: skip
    assert seen["period_s"] == config.vision_schedule().period_s == pytest.approx(0.033)


def test_trial_frame_blocks_never_meet_the_evaluation_or_the_database():
    """Frame indices seed the camera noise: every trial's block, the Fig. 7 evaluation's
    and the database's must be disjoint, or two of them film with the same noise."""
    from endoservo.dataset.database import grid_values
    from endoservo.experiments.pose_eval import CAMERA_RATE_HZ
    from endoservo.experiments.presets import PRESETS
    from endoservo.experiments.sensors import (
        EVAL_FRAME_OFFSET,
        TRIAL_FRAME_STRIDE,
        trial_frame_offset,
    )

    block = 2 * TRIAL_FRAME_STRIDE
    for p in PRESETS.values():  # the evaluation and the database each fit in one block
        assert p.eval_duration_s * CAMERA_RATE_HZ < block
        db = p.database
        grid = len(grid_values(*db.theta1_range_deg, db.step_deg)) * len(
            grid_values(*db.theta2_range_deg, db.step_deg)
        )
        assert grid < block
    starts = [trial_frame_offset(k) for k in range(1000)]
    assert starts[:4] == [200_000, 400_000, 600_000, 800_000]  # the default preset's trials
    assert all(b - a >= block for a, b in itertools.pairwise(starts))
    for s in starts:
        assert s >= block  # the database's frames are [0, block)
        assert s + block <= EVAL_FRAME_OFFSET or s >= EVAL_FRAME_OFFSET + block
    with pytest.raises(EndoservoError, match="trial"):
        trial_frame_offset(-1)


def test_a_trial_films_from_its_own_frame_offset(monkeypatch):
    from endoservo.experiments import table2
    from endoservo.experiments.sensors import trial_frame_offset

    class Stop(Exception):
        pass

    seen = []

    def camera(renderer, plant, *, frame_period_s):
        renderer.render(0.0, 0.0, 0.0, 0.0, 3)
        raise Stop

    fake = SimpleNamespace(close=lambda: None, render=lambda *a: seen.append(a[-1]))
    monkeypatch.setattr(table2, "EndoscopeRenderer", lambda *a, **k: fake)
    monkeypatch.setattr(table2, "SimulatedCamera", camera)
    config = ClosedLoopConfig(compensator="vision-pid")
    for trial in (0, 4):
        with pytest.raises(Stop):
            table2.run_trial(load_profile("paper").plant, 0.0, config, SineTrajectory(periods=2),
                             estimator=object(), trial=trial)  # fmt: skip
    assert seen == [trial_frame_offset(0) + 3, trial_frame_offset(4) + 3] == [200_003, 1_200_003]


@pytest.mark.parametrize(
    ("bends", "comps", "trials", "match"),
    [((90.0,), ("none",), 0, r"trials=0 is out of range"),  # gave an empty Table II
     ((90.0,), ("none",), 2.0, r"trials=2.0"),  # a raw TypeError from range()
     ((90.0,), ("none",), True, r"trials=True"),  # ran as one trial
     ((90.0, 90.0), ("none",), 1, r"bends_deg=\[90.0, 90.0\] is invalid; valid: at least"),
     ((90.0,), ("none", "none"), 1, r"compensators=\['none', 'none'\] is invalid"),
     ((), ("none",), 1, r"bends_deg=\[\] is invalid"),
     ((-10.0,), ("none",), 1, r"bends_deg=-10"),
     ((90.0,), ("pid",), 1, r"compensator='pid'")],
)  # fmt: skip
def test_table2_refuses_bad_cells_before_running_any(plant, bends, comps, trials, match):
    from endoservo.experiments.table2 import run_table2

    with pytest.raises(EndoservoError, match=match):
        run_table2(plant.config, bends, comps, trials, ClosedLoopConfig(), SineTrajectory())


def test_identify_feedforward_fits_the_encoder_of_the_open_loop_run_without_its_first_period():
    """model-ff is identified from what a bench measures, the encoder's reading; from the
    true angle the same fit differs by a little (it would be cleaner data)."""
    from endoservo.control import FeedForwardConfig, fit_backlash
    from endoservo.experiments.closed_loop import identify_feedforward
    from endoservo.experiments.trajectories import reference_sine

    pc = load_profile("paper").plant
    traj = reference_sine(pc.n_joints, 3)
    t, d = traj.sample(pc.dt_s)
    run = TendonSheathPlant(pc, 0.0).simulate(d)
    window = FeedForwardConfig().velocity_window_s
    fit = lambda out: fit_backlash(d, out, pc.dt_s, mask=t > traj.period_s,  # noqa: E731
                                   velocity_window_s=window)  # fmt: skip
    model = identify_feedforward(pc).model
    assert model == fit(run.encoder_deg)
    from_truth = fit(run.theta_deg)
    assert model != from_truth
    # the plant is no ideal backlash, so which samples count as following a branch moves
    # the fit; with the reading's velocity over 200 ms it stays within half a count
    # (measured: half-widths +0.12 / -0.34 deg, gains +1.5 / -1.8 %)
    np.testing.assert_allclose(model.half_width_deg, from_truth.half_width_deg, atol=0.45)
    np.testing.assert_allclose(model.gain, from_truth.gain, rtol=0.025)


class RatioEstimator(OracleEstimator):
    """The oracle, reporting distance ratios (n, 10 + n) for its n-th estimate (1-based)."""

    def estimate(self, frame: np.ndarray) -> SimpleNamespace:
        est = super().estimate(frame)
        ratios = (float(self.calls), 10.0 + self.calls)
        return SimpleNamespace(**vars(est), distance_ratios=ratios)


@pytest.mark.parametrize("latency_s", [0.0, 0.010])
def test_each_delivered_estimates_distance_ratio_is_noted_just_before_its_update(plant, latency_s):
    cfg = ClosedLoopConfig(compensator="vision-observer-pid", latency_s=latency_s)
    comp = build_compensator(cfg, plant.n_joints)
    assert comp.wants_distance_ratios  # θ2 is weighted by default
    events: list[tuple] = []
    real_note, real_update = comp.note_distance_ratio, comp.update

    def note(ratio):
        events.append(("note", tuple(ratio)))
        real_note(ratio)

    def update(tick, theta_d, measurement, confidence, *, captured_tick=None):
        events.append(("update", tick))
        return real_update(tick, theta_d, measurement, confidence, captured_tick=captured_tick)

    comp.note_distance_ratio, comp.update = note, update  # type: ignore[method-assign]
    res = run_closed_loop(plant, short(300), cfg, compensator=comp, camera=BlankCamera(),
                          estimator=RatioEstimator(plant))  # fmt: skip
    delivered = [int(d) for d in res.delivery_ticks if d < 300]
    expected: list[tuple] = []
    for n, tick in enumerate(delivered, start=1):
        expected += [("note", (float(n), 10.0 + n)), ("update", tick)]
    assert events == expected and len(delivered) >= 8
    # the result records every frame's ratios, delivered before the end or not
    n = res.capture_ticks.size
    want = np.column_stack([np.arange(1.0, n + 1), 10.0 + np.arange(1.0, n + 1)])
    np.testing.assert_array_equal(res.distance_ratio, want)
    # the mean d̄ the noise follows is the mean of what was noted
    assert comp.measurement_noise_deg[1] > comp.config.measurement_noise_deg


def test_a_lost_frame_records_no_distance_ratio(plant):
    cfg = ClosedLoopConfig(compensator="vision-observer-pid", frame_drop_probability=0.5)
    res = run_closed_loop(plant, short(600), cfg, camera=BlankCamera(),
                          estimator=RatioEstimator(plant))  # fmt: skip
    lost = res.dropped
    assert 0 < lost.sum() < lost.size
    assert np.isnan(res.distance_ratio[lost]).all()
    kept = res.distance_ratio[~lost]  # the n-th estimate made reports (n, 10 + n)
    np.testing.assert_array_equal(kept[:, 0], np.arange(1.0, len(kept) + 1))
    np.testing.assert_array_equal(kept[:, 1], 10.0 + kept[:, 0])
