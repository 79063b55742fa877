"""vision-pid-ff: the vision PID plus a backlash inverse identified online from its own f.

Against a hand-computed step, against the fixed point on an ideal backlash plant, and
under NaN injection and its limits.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from endoservo.control import (
    AdaptiveFeedForwardConfig,
    AdaptiveFeedForwardPID,
    PIDConfig,
    VisionPID,
    make_schedule,
)
from endoservo.errors import EndoservoError
from endoservo.experiments.closed_loop import (
    ClosedLoopConfig,
    build_compensator,
    closed_loop_config_from_dict,
    run_closed_loop,
    sine_evaluation_mask,
)
from endoservo.experiments.trajectories import SineTrajectory
from endoservo.plant.tsm import PlantReading, PlantTrajectory

#: Agreement with a hand-computed value (floating point only).
EXACT = 1e-12
SCHEDULE = make_schedule(1000.0, 30.0, 0.0)


def one_joint_pid(**kw) -> PIDConfig:
    base = {"kp": (0.5,), "ki": (0.0,), "kd": (0.0,), "limit_deg": (20.0,)}
    return PIDConfig(**{**base, **kw})


def test_one_update_matches_the_hand_computed_law() -> None:
    """σ = tanh(θ̇_d/v_s), f = Kp·e, ε̂ = γ·h·f·σ (h = one frame period at the first
    update), and then θ_c = θ_d + f + ε̂·σ."""
    cfg = AdaptiveFeedForwardConfig(adaptation_rate_per_s=2.0, velocity_scale_deg_s=10.0)
    c = AdaptiveFeedForwardPID(one_joint_pid(), SCHEDULE, cfg)
    assert c.command(0, np.array([0.0]))[0] == 0.0  # at rest: σ = 0, f = 0
    out = c.command(1, np.array([0.01]))  # θ̇_d = 10 deg/s = v_s
    sigma = math.tanh(1.0)
    assert out[0] == pytest.approx(0.01, abs=EXACT)
    assert c.update(1, np.array([0.01]), np.array([-3.99]), 1.0)
    f = 0.5 * 4.0
    eps = 2.0 * SCHEDULE.period_s * f * sigma
    assert c.pid_correction_deg[0] == pytest.approx(f, abs=EXACT)
    assert c.half_width_deg[0] == pytest.approx(eps, abs=EXACT)
    out = c.command(2, np.array([0.02]))
    assert out[0] == pytest.approx(0.02 + f + eps * sigma, abs=EXACT)
    assert c.correction_deg[0] == pytest.approx(f + eps * sigma, abs=EXACT)
    # moving the other way, the same ε̂ pushes the other way
    c.command(3, np.array([0.01]))
    assert c.correction_deg[0] == pytest.approx(f - eps * sigma, abs=EXACT)


@pytest.mark.parametrize("between_frames", ["hold", "reevaluate"])
def test_without_adaptation_it_is_the_vision_pid(between_frames: str) -> None:
    """Also when the PID re-evaluates every tick: the feed-forward ticks it as VisionPID's
    own command does."""
    cfg = AdaptiveFeedForwardConfig(adaptation_rate_per_s=0.0)
    pid = PIDConfig(between_frames=between_frames)
    ff, ref = AdaptiveFeedForwardPID(pid, SCHEDULE, cfg), VisionPID(pid, SCHEDULE)
    rng = np.random.default_rng(0)
    for k in range(400):
        d = np.array([20 * math.sin(k / 50), 10 * math.cos(k / 70)])
        if k % 33 == 0:
            m = d + rng.normal(0, 2, 2)
            assert ff.update(k, d, m, 1.0) == ref.update(k, d, m, 1.0)
        assert np.array_equal(ff.command(k, d), ref.command(k, d))
    assert np.array_equal(ff.half_width_deg, [0.0, 0.0])


class BacklashPlant:
    """An ideal backlash (play operator) of half-width ε with an exact encoder."""

    def __init__(self, half_width_deg: float, n_joints: int = 2, dt_s: float = 0.001) -> None:
        self.eps, self._n, self._dt = half_width_deg, n_joints, dt_s
        self.theta_deg = np.zeros(n_joints)

    @property
    def n_joints(self) -> int:
        return self._n

    @property
    def dt_s(self) -> float:
        return self._dt

    def reset(self) -> None:
        self.theta_deg = np.zeros(self._n)

    def step(self, theta_cmd_deg) -> PlantReading:
        c = np.asarray(theta_cmd_deg, dtype=float)
        self.theta_deg = np.clip(self.theta_deg, c - self.eps, c + self.eps)
        th = self.theta_deg.copy()
        return PlantReading(th, th.copy(), np.zeros(self._n), np.zeros((self._n, 2)))

    def simulate(self, theta_cmd_deg) -> PlantTrajectory:
        cmds = np.asarray(theta_cmd_deg, dtype=float)
        th = np.array([self.step(c).theta_deg for c in cmds])
        t = self._dt * np.arange(1, len(cmds) + 1)
        nan = np.full((len(cmds), self._n, 2), np.nan)
        return PlantTrajectory(t, cmds, th, th.copy(), nan, nan)


SINE = SineTrajectory(amplitude_deg=(30.0, 30.0), offset_deg=(0.0, 0.0), phase_deg=(0.0, 90.0),
                      periods=8)  # fmt: skip


def _run(compensator, half_width_deg: float):
    plant = BacklashPlant(half_width_deg)
    cfg = ClosedLoopConfig(compensator="encoder-pid-30hz")
    res = run_closed_loop(plant, SINE, cfg, compensator=compensator)
    late = sine_evaluation_mask(res.t_s, SINE) & (res.t_s > res.t_s[-1] - 2 * SINE.period_s)
    e = res.theta_d_deg[late] - res.theta_deg[late]
    return res, e.max(axis=0) - e.min(axis=0)


@pytest.mark.parametrize("half_width_deg", [3.0, 8.0])
def test_on_an_ideal_backlash_it_identifies_the_half_width(half_width_deg: float) -> None:
    """The fixed point of ε̂ is where the PID's mean correction on each branch is zero.
    With a sharp sign (v_s far below |θ̇_d| except at the reversals) on a play operator
    that is ε̂ = ε, and the feed-forward alone then tracks each branch exactly, where the
    PID alone must wind f across 2ε at every reversal. (The default v_s = 20 deg/s starts
    the swing early, which suits the physics plant's gradual dead zone and its rate-limited
    motors; on an ideal play operator it over-estimates ε.)"""
    cfg = AdaptiveFeedForwardConfig(velocity_scale_deg_s=0.2)
    ff = AdaptiveFeedForwardPID(PIDConfig(), SCHEDULE, cfg)
    res, size_ff = _run(ff, half_width_deg)
    np.testing.assert_allclose(ff.half_width_deg, half_width_deg, rtol=1e-3)
    _, size_pid = _run(VisionPID(PIDConfig(), SCHEDULE), half_width_deg)
    assert (size_pid > 0.9 * half_width_deg).all()  # the PID alone leaves most of it
    assert (size_ff < 0.01 * size_pid).all(), (size_ff, size_pid)
    assert np.abs(res.correction_deg).max() <= cfg.limit_deg


def test_limits_hold_and_nan_never_gets_out() -> None:
    cfg = AdaptiveFeedForwardConfig(adaptation_rate_per_s=50.0, max_half_width_deg=10.0,
                                    limit_deg=12.0)  # fmt: skip
    c = AdaptiveFeedForwardPID(PIDConfig(), SCHEDULE, cfg)
    rng = np.random.default_rng(1)
    d = np.zeros(2)
    top = np.zeros(2)
    for k in range(3000):
        d = d + np.array([0.05, -0.05])  # steady motion: σ ≈ ±1
        if k % 33 == 0:
            m = {0: None, 1: np.array([np.nan, 0.0]), 2: np.array([np.inf, 1.0])}.get(
                k // 33 % 7,
                d - 40.0 * np.array([1.0, -1.0]),  # the joint lags far behind
            )
            c.update(k, d, m, float(rng.choice([1.0, np.nan, 0.2, 1.0])))
        master = d.copy()
        if k % 97 == 0:
            master[k % 2] = np.nan  # a NaN master joint
        out = c.command(k, master)
        assert np.isfinite(out).all() and np.isfinite(c.correction_deg).all()
        assert (np.abs(c.correction_deg) <= cfg.limit_deg + EXACT).all()
        assert (np.abs(c.pid_correction_deg) <= 15.0 + EXACT).all()
        eps = c.half_width_deg
        assert np.isfinite(eps).all() and (eps >= 0).all() and (eps <= 10.0).all()
        top = np.maximum(top, eps)
    assert np.array_equal(top, [10.0, 10.0])  # it pushed ε̂ to its bound
    c.reset()
    assert np.array_equal(c.half_width_deg, [0.0, 0.0])
    assert np.array_equal(c.correction_deg, [0.0, 0.0])


def test_when_vision_is_lost_the_feed_forward_decays_as_f_does() -> None:
    """ε̂ and f are held, decayed by exp(−gap / hold_decay_s) at each rejected update, so a
    long outage returns to the open loop (θ_c = θ_d)."""
    cfg = AdaptiveFeedForwardConfig(initial_half_width_deg=6.0, adaptation_rate_per_s=0.0)
    c = AdaptiveFeedForwardPID(PIDConfig(hold_decay_s=0.5), SCHEDULE, cfg)
    period = SCHEDULE.period_ticks
    c.command(0, np.zeros(2))
    assert c.update(0, np.zeros(2), np.array([-2.0, 2.0]), 1.0)
    f0 = c.pid_correction_deg.copy()
    for n in range(1, 61):  # two seconds without an estimate
        assert not c.update(n * period, np.zeros(2), None, 0.0)
        gap_s = n * period * SCHEDULE.dt_s
        np.testing.assert_allclose(c.half_width_deg, 6.0 * math.exp(-gap_s / 0.5), rtol=1e-12)
        np.testing.assert_allclose(c.pid_correction_deg, f0 * math.exp(-gap_s / 0.5), rtol=1e-12)
    d = np.array([0.01, -0.01])  # moving: the feed-forward would push at full ε̂
    out = c.command(61 * period, d)
    assert np.abs(out - d).max() < 0.1 and np.abs(c.correction_deg).max() < 0.1
    # with hold_decay_s=None both are held unchanged
    c = AdaptiveFeedForwardPID(PIDConfig(hold_decay_s=None), SCHEDULE, cfg)
    c.command(0, np.zeros(2))
    c.update(0, np.zeros(2), np.array([-2.0, 2.0]), 1.0)
    c.update(500, np.zeros(2), None, 0.0)
    assert np.array_equal(c.half_width_deg, [6.0, 6.0])


def test_a_rejected_estimate_adapts_nothing() -> None:
    c = AdaptiveFeedForwardPID(one_joint_pid(), SCHEDULE)
    c.command(0, np.array([0.0]))
    c.command(1, np.array([0.05]))
    for m, conf in ((None, 1.0), (np.array([np.nan]), 1.0), (np.array([-5.0]), 0.1)):
        assert not c.update(1, np.array([0.05]), m, conf)
        assert c.half_width_deg[0] == 0.0 and c.pid_correction_deg[0] == 0.0


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"adaptation_rate_per_s": -1.0}, r"adaptation_rate_per_s=-1.0 /s is out of range"),
        ({"velocity_scale_deg_s": 0.0}, r"velocity_scale_deg_s=0.0 deg/s is out of range"),
        ({"max_half_width_deg": 100.0}, r"max_half_width_deg=100.0 deg is out of range"),
        ({"initial_half_width_deg": 30.0}, r"initial_half_width_deg=30.0 .*max_half_width"),
        ({"limit_deg": float("nan")}, r"limit_deg=nan is not finite"),
    ],
)
def test_bad_config_is_named(kw: dict, match: str) -> None:
    with pytest.raises(EndoservoError, match=match):
        AdaptiveFeedForwardConfig(**kw)


def test_the_loop_config_builds_it_with_its_settings() -> None:
    cfg = closed_loop_config_from_dict(
        {"compensator": "vision-pid-ff", "adaptive_ff": {"velocity_scale_deg_s": 5}}
    )
    comp = build_compensator(cfg, 2)
    assert isinstance(comp, AdaptiveFeedForwardPID)
    assert comp.config == AdaptiveFeedForwardConfig(velocity_scale_deg_s=5.0)
    assert comp.pid.config == cfg.pid  # the PID part is vision-pid's
    with pytest.raises(EndoservoError, match=r"adaptive_ff has unknown keys \['gamma'\]"):
        closed_loop_config_from_dict({"adaptive_ff": {"gamma": 1}})


def test_a_nan_master_joint_gets_no_feed_forward_and_its_last_command() -> None:
    cfg = AdaptiveFeedForwardConfig(initial_half_width_deg=5.0)
    c = AdaptiveFeedForwardPID(PIDConfig(), SCHEDULE, cfg)
    first = c.command(0, np.array([1.0, 1.0])).copy()  # both moving up: σ = tanh(50)
    assert first == pytest.approx([6.0, 6.0], abs=EXACT)
    out = c.command(1, np.array([np.nan, 2.0]))
    assert out[0] == first[0]  # the NaN joint keeps its last command
    assert c.correction_deg[0] == 0.0  # no feed-forward there (f is still 0)
    assert out[1] == pytest.approx(2.0 + 5.0 * math.tanh(50.0), abs=EXACT)
    # the joint comes back: its velocity is taken from its last finite θ_d (1.0)
    out = c.command(2, np.array([1.0, 3.0]))
    assert out[0] == pytest.approx(1.0, abs=EXACT) and c.correction_deg[0] == 0.0


def test_wrong_argument_types_are_named() -> None:
    sched = make_schedule(1000.0, 30.0, 0.0)
    with pytest.raises(EndoservoError, match=r"pid='x' is not a PIDConfig"):
        AdaptiveFeedForwardPID("x", sched)  # type: ignore[arg-type]
    with pytest.raises(EndoservoError, match=r"schedule='x' is not a MultiRateSchedule"):
        AdaptiveFeedForwardPID(PIDConfig(), "x")  # type: ignore[arg-type]
    with pytest.raises(EndoservoError, match=r"schedule='x' is not a MultiRateSchedule"):
        VisionPID(PIDConfig(), "x")  # type: ignore[arg-type]


def test_half_width_never_goes_below_zero_when_the_pid_pushes_back():
    cfg = AdaptiveFeedForwardConfig(adaptation_rate_per_s=2.0, velocity_scale_deg_s=10.0)
    pid = PIDConfig(kp=(0.5,), ki=(0.0,), kd=(0.0,), limit_deg=(20.0,))
    c = AdaptiveFeedForwardPID(pid, SCHEDULE, cfg)
    c.command(0, np.array([0.0]))
    c.command(1, np.array([0.01]))  # moving up: σ = tanh(1) > 0
    assert c.update(1, np.array([0.01]), np.array([4.01]), 1.0)  # joint ahead: f = -2
    assert c.pid_correction_deg[0] == pytest.approx(-2.0)
    assert c.half_width_deg[0] == 0.0  # clipped at 0, not -γ·h·2·tanh(1)


def test_adaptive_nan_master_joint_leaves_the_other_joints_velocity_intact():
    cfg = AdaptiveFeedForwardConfig(initial_half_width_deg=5.0)  # v_s = 20 deg/s
    ff = AdaptiveFeedForwardPID(PIDConfig(), SCHEDULE, cfg)
    ref = AdaptiveFeedForwardPID(PIDConfig(), SCHEDULE, cfg)
    for c in (ff, ref):
        c.command(0, np.array([0.01, 0.01]))
    ff.command(1, np.array([np.nan, 0.02]))
    ref.command(1, np.array([0.01, 0.02]))
    # joint 2 moved 0.01 deg/tick = 10 deg/s in both: σ = tanh(0.5), not tanh(1)
    np.testing.assert_allclose(
        ff.command(2, np.array([0.02, 0.03])),
        ref.command(2, np.array([0.02, 0.03])),
        rtol=0,
        atol=1e-12,
    )
