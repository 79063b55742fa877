"""A 1 kHz joint estimate from the motors and the 30 Hz vision, and a PID on it.

Why. The paper's PID (Eq. 7-9) can only act when an estimate arrives: every 33 ms, some
10 ms after its frame. After each reversal the motors must cross the tendon-sheath dead
zone before the joint moves, and a 30 Hz loop learns that the joint is stuck one frame
(plus the latency) at a time. The 1 kHz encoder bound shows what a 1 kHz measurement
would buy, but an encoder cannot be used in surgery. The motors, though, are known at
1 kHz (every servo reports its position; the compensator knows its own commands), and
between two frames the joint follows them through the hysteresis.

The observer (:class:`BacklashObserver`). Per joint, a play operator (backlash) of
half-width ε̂ on the motor-side angle m (the joint angle the motors' positions mean under
ideal transmission), with gain ĝ, a first-order lag τ and a bias b̂::

    p_k = clip(p_{k−1}, m_k − ε̂, m_k + ε̂)                   (play)
    y_k = y_{k−1} + α·(ĝ·p_k − y_{k−1}),  α = dt / (τ + dt)   (the joint's lag)
    θ̃_k = y_k + b̂                                           (1 kHz estimate)

m_k is the motors' measured position after the previous tick when the loop supplies it
(:meth:`ObserverPID.sense`), else a model of the servos: the previous command θ_c[k−1]
followed at their rate limit, m_k = m_{k−1} + clip(θ_c[k−1] − m_{k−1}, ±v_max·dt). So the
observer needs no sensor at the instrument but the camera: it fuses the 1 kHz motors with
the 30 Hz vision (project design notes, §9).

The parameters (b̂, ε̂, ĝ) are identified online by a Kalman filter, each a random walk
(so that it follows what changes slowly: the bend, the model's own errors). When the
estimate θ̂ of a frame captured at tick c arrives, after the latency, the innovation is
measured against the model's output *at c*, kept in a ring buffer with its derivatives
φ_c = ∂(y + b)/∂(b, ε, g) (the lagged (1, −ĝ·s, p), s = +1 after the motors last dragged
the play upward, the ascending branch p = m − ε̂; −1 on the descending one)::

    r = clip(θ̂ − (y_c + b̂), ±r_max)
    P ← P + Q·h,   K = P·φ_c / (σ² + φ_cᵀ·P·φ_c),   x ← x + K·r,   P ← P − K·φ_cᵀ·P

with h the time since the previous correction, Q the walks' intensities and σ the vision
estimate's error. The bias takes what is common to both branches (the instrument's
offset, the model's slow errors), ε̂ what differs between them (the dead zone). ε̂ stays
in [0, ``max_half_width_deg``]: in closed loop the joint's lag after a fast crossing of
the dead zone can read as a wider dead zone, and without the bound ε̂ and b̂ drift
together. When ε̂ or ĝ moves, the state moves to the one the new values would have
given (the play's contact moves with ε̂). Clipping the innovation bounds what one wrong
estimate can do (a Huber-like robust step); a real jump is followed a few degrees per
frame.

Match-weighted noise. σ is the weight of vision against the model, and one fixed σ
cannot suit every tissue: on the larynx, whose pale folds join the instrument's mask,
θ2's estimate errs in correlated bursts of 3-7° (7-8 % of the frames beyond 3°, against
under 0.3 % on colon), which σ = 1° lets through and σ = 2° damps, at a cost on colon
and stomach. Neither the estimator's confidence nor a robust spread of the innovations
can tell the two tissues apart (the spread is set by the bulk, not by the bursts), but
the θ2 retrieval's own feature distance can: its median sits about 1.5 times higher on
the larynx in closed loop. So each joint's σ is σ0·clip(d̄^p, 1, max), with d̄ a
running mean of the estimates' distance ratios, each retrieval distance over the
estimator's median on its training frames (:class:`ObserverConfig`). The running
mean follows the tissue, not single frames: a frame's own ratio tracks its error only
loosely.

The compensator (:class:`ObserverPID`, ``vision-observer-pid``). The PID of
:class:`~endoservo.control.VisionPID` runs every control tick on θ̃ instead of every
frame on θ̂, with its own (1 kHz) gains, clamp and anti-windup, and the observer's ε̂
also feeds a backlash inverse, as vision-pid-ff's online-identified one does::

    θ_c = θ_d + clip(f(θ_d − θ̃) + ε̂·tanh(θ̇_d / v_s), ±limit),   f at 1 kHz, |f| <= its clamp

The smooth sign starts the swing across the dead zone while the master decelerates,
before the reversal, so that the motors need not wait for the error; the PID corrects
what the inverse misses, on an estimate that sees the dead zone as the motors cross it.

Vision loss. A rejected estimate (missing, not finite, below the confidence threshold,
or no newer than the last accepted one) corrects nothing, and the observer coasts on
its model. After ``max_coast_s`` without an accepted estimate the PID stops taking θ̃ and
holds f, decayed towards 0 by its hold decay, as vision-pid does, and the feed-forward
decays with it: a long outage returns to the open loop, not to a model that may have
drifted. The next accepted estimate restores the feed-forward. NaN never reaches the state: a
non-finite command (which :func:`~endoservo.control.compensator.clamp_command`
prevents) is refused, and a non-finite estimate or motor position is not used.

Everything here is pure arithmetic on (J,) arrays; nothing knows where θ̂ comes from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from endoservo.control.adaptive import BacklashFeedForward
from endoservo.control.compensator import (
    HARD_LIMIT_DEG,
    MultiRateSchedule,
    PIDConfig,
    VisionPID,
    check_theta_d,
    make_schedule,
)
from endoservo.errors import EndoservoError, check_range

FloatArray = NDArray[np.float64]

#: Ticks of model output the ring buffer keeps: a frame's estimate may arrive at most one
#: frame period after its capture (:func:`~endoservo.control.make_schedule`), and the
#: slowest camera at 1 kHz has 10 000 ticks per frame; 2^14 covers it.
HISTORY_TICKS = 16384
#: The range ĝ is kept in (-).
MIN_GAIN, MAX_GAIN = 0.1, 10.0


@dataclass(frozen=True, kw_only=True)
class ObserverConfig:
    """The 1 kHz backlash observer of ``vision-observer-pid`` (the same for all joints,
    but for ``distance_noise_exponent``).

    The filter's parameters (b̂, ε̂, ĝ) start at (0, ``initial_half_width_deg``,
    ``initial_gain``) with the standard deviations ``initial_*_std``, and each may drift
    as a random walk of the ``*_walk`` intensity (per √s), so that the filter keeps
    following what changes slowly (the bend, the model's own errors) instead of freezing.

    Attributes
    ----------
    initial_gain, initial_gain_std
        ĝ, the slope of the joint against the motor-side angle on a branch (-), and its
        prior standard deviation. The tendons stretch against the backbone spring, so a
        joint moves less than its motors: on the ``paper`` plant's open loop g fits
        0.83-0.92 at every bend.
    initial_half_width_deg, initial_half_width_std_deg
        ε̂ (deg) and its prior standard deviation.
    initial_bias_std_deg
        Prior standard deviation of b̂ (deg); b̂ starts at 0.
    max_half_width_deg
        Upper bound of ε̂ (deg); ĝ is kept in [0.1, 10]. The default, 25°, is above the
        ``paper`` plant's open-loop dead zone at 270° (a half-width of 12.5° in command
        degrees for θ2) and keeps ε̂ and b̂ from drifting together in closed loop (module
        docstring): with the motors modelled from the commands and no lag, the true angle
        plus white noise in place of vision, and a bound of 40°, one of two noise seeds
        drifted to ε̂ ≈ 34° and θ2 at 270° kept 17.8° of hysteresis; 25° kept 13.3°.
    bias_walk_deg, half_width_walk_deg, gain_walk
        Random-walk intensities of b̂ (deg/√s), ε̂ (deg/√s) and ĝ (1/√s).
    measurement_noise_deg
        σ0, the standard deviation of the vision estimate's error (deg) for a frame
        matched as well as the estimator's training frames: the pose estimator's RMSE is
        0.6-1.1° on colon and stomach (README, Fig. 7).
    distance_noise_exponent
        (θ1, θ2) exponents p_j of the match-weighted noise: joint j's σ at a correction
        is σ0·clip(d̄_j^p_j, 1, ``distance_noise_max_factor``), with d̄_j the running
        mean of its estimates' retrieval-distance ratios (1: matched as well as the
        median training frame; :attr:`~endoservo.estimation.PoseEstimate.
        distance_ratios`). 0 for a joint: a fixed σ0. A joint without a ratio (an
        estimator that reports none) keeps σ0. The default weights θ2 only (module
        docstring, "Match-weighted noise"), with 1.6 chosen so that the larynx's
        closed-loop median ratio of about 1.5 gives σ ≈ 2°, the fixed σ that had lowered
        its θ2 in every trial measured (README, "Other backgrounds"). The running mean
        sits above the median: in one trial at 180° θ2's σ had a median of 2.35° on
        larynx and 1.17° on colon.
    distance_noise_max_factor
        Upper bound of the factor on σ0 (-).
    distance_average_frames
        N of the running mean d̄ ← d̄ + (d − d̄)/N over the delivered estimates (the
        first sets it), accepted or not: one the confidence gate refuses still says that
        vision is poor just now (none was refused in Table II's trials). 60 frames are 2 s
        at 30 Hz.
    max_innovation_deg
        r_max: an innovation is clipped to ±this before it corrects anything (deg).
    lag_s
        Time constant (s) of a first-order lag of the joint behind the play's output: a
        joint with viscous damping, pulled by a tendon that passes little tension
        through a long wrap, follows its motors slowly. 0: no lag.
    measured_motors
        Take m from the motors' measured positions where the loop supplies them
        (:meth:`ObserverPID.sense`; every servo reports its own), and from the modelled
        motors otherwise. ``False``: always from the commands.
    motor_speed_deg_s
        v_max, the fastest the modelled motor-side angle follows the commands, in joint
        degrees per second; ``None``: at once. The default, 120 °/s, is the drive's: an
        XM430 at 270 °/s through K = 90 °/mm and d = 1.5 mm gives 115 °/s at θ = 0 and
        more away from it. A model slower than the drive makes the loop push too hard:
        with ``measured_motors=False`` (and before ε̂ was bounded and the lag added), on
        the ``paper`` plant at 180° with the true angle plus white noise in place of
        vision, 110 °/s left θ2 17.9° of hysteresis where 120-150 °/s left 8.0-8.2°.
    max_coast_s
        How long the observer may run on its model alone (s) before the PID stops
        taking its estimate (module docstring).
    feedforward_velocity_deg_s
        v_s of the compensator's backlash feed-forward ε̂·tanh(θ̇_d / v_s) (deg/s), which
        starts the swing across the dead zone while the master decelerates, before the
        reversal (as vision-pid-ff's does, with the observer's ε̂); ``None``: no
        feed-forward, the PID alone.
    limit_deg
        The clamp on the total correction |f + ε̂·tanh(θ̇_d / v_s)| (deg); the PID's f
        keeps its own clamp too.

    Notes
    -----
    The defaults came from a coarse search on the ``paper`` plant, reference sine, bends
    0/90/180/270, with the true angle plus white noise (θ1 0.8°, θ2 1.0°, two seeds) in
    place of vision, not from Table II. ĝ is fixed by default (``initial_gain_std`` and
    ``gain_walk`` 0): identified from 1.0 with σ = 0.2, it collapsed to 0.2-0.5 in the
    first seconds of the loop, while ε̂ was still small, and made seven of the eight
    cells worse. The feed-forward (v_s = 20 °/s, total within ±40°) took that search's
    worst cell from 13.2-13.3° to 9.0-9.1°, with f clamped to ±15°
    (:data:`~endoservo.experiments.closed_loop.OBSERVER_PID`).
    """

    initial_gain: float = 0.87
    initial_gain_std: float = 0.0
    initial_half_width_deg: float = 0.0
    initial_half_width_std_deg: float = 10.0
    initial_bias_std_deg: float = 2.0
    max_half_width_deg: float = 25.0
    bias_walk_deg: float = 3.0
    half_width_walk_deg: float = 3.0
    gain_walk: float = 0.0
    measurement_noise_deg: float = 1.0
    distance_noise_exponent: tuple[float, float] = (0.0, 1.6)
    distance_noise_max_factor: float = 3.0
    distance_average_frames: float = 60.0
    max_innovation_deg: float = 6.0
    lag_s: float = 0.02
    measured_motors: bool = True
    motor_speed_deg_s: float | None = 120.0
    max_coast_s: float = 0.5
    feedforward_velocity_deg_s: float | None = 20.0
    limit_deg: float = 40.0

    def __post_init__(self) -> None:
        check_range("initial_gain", self.initial_gain, MIN_GAIN, MAX_GAIN)
        check_range("max_half_width_deg", self.max_half_width_deg, 0.0, HARD_LIMIT_DEG, " deg")
        check_range(
            "initial_half_width_deg",
            self.initial_half_width_deg,
            0.0,
            self.max_half_width_deg,
            " deg (at most max_half_width_deg)",
        )
        for name in ("initial_gain_std", "gain_walk"):
            check_range(name, getattr(self, name), 0.0, 10.0)
        for name in ("initial_half_width_std_deg", "initial_bias_std_deg", "bias_walk_deg",
                     "half_width_walk_deg"):  # fmt: skip
            check_range(name, getattr(self, name), 0.0, HARD_LIMIT_DEG, " deg")
        check_range("measurement_noise_deg", self.measurement_noise_deg, 1e-3, 90.0, " deg")
        exps = self.distance_noise_exponent
        if not isinstance(exps, tuple) or len(exps) != 2:
            raise EndoservoError(
                f"distance_noise_exponent={exps!r} is not two exponents (θ1, θ2); valid: "
                "e.g. (0.0, 1.6), each in [0, 10]"
            )
        for j, e in enumerate(exps, start=1):
            check_range(f"distance_noise_exponent[θ{j}]", e, 0.0, 10.0)
        check_range("distance_noise_max_factor", self.distance_noise_max_factor, 1.0, 100.0)
        check_range("distance_average_frames", self.distance_average_frames, 1.0, 1e5)
        check_range("max_innovation_deg", self.max_innovation_deg, 0.0, 2 * HARD_LIMIT_DEG, " deg")
        check_range("lag_s", self.lag_s, 0.0, 10.0, " s")
        if not isinstance(self.measured_motors, bool):
            raise EndoservoError(
                f"measured_motors={self.measured_motors!r} is not a bool; valid: true or false"
            )
        if self.motor_speed_deg_s is not None:
            check_range("motor_speed_deg_s", self.motor_speed_deg_s, 1.0, 1e5, " deg/s")
        check_range("max_coast_s", self.max_coast_s, 0.0, 60.0, " s")
        if self.feedforward_velocity_deg_s is not None:
            check_range(
                "feedforward_velocity_deg_s",
                self.feedforward_velocity_deg_s,
                0.01,
                1000.0,
                " deg/s",
            )
        check_range("limit_deg", self.limit_deg, 0.0, 2 * HARD_LIMIT_DEG, " deg")


class BacklashObserver:
    """The 1 kHz estimate θ̃ of the module docstring, for ``n_joints`` joints.

    Parameters
    ----------
    config
        Model, prior and noise intensities.
    n_joints
        Number of joints J.
    dt_s
        Control period (s).
    """

    def __init__(self, config: ObserverConfig, n_joints: int, dt_s: float) -> None:
        if not isinstance(config, ObserverConfig):
            raise EndoservoError(f"config={config!r} is not an ObserverConfig")
        self.config = config
        self.n_joints = int(n_joints)
        n = self.n_joints
        self._dt_s = float(dt_s)
        step = math.inf if config.motor_speed_deg_s is None else config.motor_speed_deg_s * dt_s
        self._step = step
        self._q_rate = np.array([config.bias_walk_deg, config.half_width_walk_deg,
                                 config.gain_walk]) ** 2  # fmt: skip
        self._r = config.measurement_noise_deg**2
        self._m = np.zeros(n)
        self._p = np.zeros(n)
        self._side = np.zeros(n)
        self._x = np.zeros((n, 3))  # (b̂, ε̂, ĝ) per joint
        self._cov = np.zeros((n, 3, 3))
        self._out = np.zeros(n)
        # the lagged model output g·p and its derivatives with respect to ε and g
        self._y = np.zeros(n)
        self._dy = np.zeros((n, 3))  # (1, ∂y/∂ε, ∂y/∂g): the regressor of a correction
        self._alpha = dt_s / (config.lag_s + dt_s)
        self._hist_y = np.zeros((HISTORY_TICKS, n))
        self._hist_dy = np.zeros((HISTORY_TICKS, n, 3))
        self._hist_tick = np.full(HISTORY_TICKS, -1, dtype=np.int64)
        self.reset()

    def reset(self) -> None:
        """At rest at 0: motors and play 0, the parameters at their prior, no history."""
        cfg = self.config
        for a in (self._m, self._p, self._side, self._out, self._y):
            a[:] = 0.0
        self._dy[:] = (1.0, 0.0, 0.0)
        self._x[:] = (0.0, cfg.initial_half_width_deg, cfg.initial_gain)
        prior = np.array([cfg.initial_bias_std_deg, cfg.initial_half_width_std_deg,
                          cfg.initial_gain_std]) ** 2  # fmt: skip
        self._cov[:] = np.diag(prior)
        self._hist_tick[:] = -1
        self._last_correct_tick: int | None = None

    @property
    def bias_deg(self) -> FloatArray:
        """b̂ (J,), deg (a copy)."""
        return self._x[:, 0].copy()

    @property
    def half_width_deg(self) -> FloatArray:
        """ε̂ (J,), deg (a copy)."""
        return self._x[:, 1].copy()

    @property
    def gain(self) -> FloatArray:
        """ĝ (J,) (a copy)."""
        return self._x[:, 2].copy()

    @property
    def covariance(self) -> FloatArray:
        """Covariance of (b̂, ε̂, ĝ) per joint (J, 3, 3) (a copy)."""
        return self._cov.copy()

    def predict(
        self, tick: int, last_command_deg: FloatArray, motor_joint_deg: FloatArray | None = None
    ) -> FloatArray:
        """Advance the model one control tick and return θ̃_k (J,), deg (a view, valid until
        the next call).

        Parameters
        ----------
        tick
            The control tick k.
        last_command_deg
            The previous command θ_c[k−1] (J,), deg: the modelled motors follow it at
            ``motor_speed_deg_s``.
        motor_joint_deg
            The motors' measured positions after tick k−1 as joint angles under ideal
            transmission (J,), deg (:func:`~endoservo.kinematics.joint_from_motors_deg`);
            when given and finite, they are m_k instead of the model.

        Raises
        ------
        EndoservoError
            If the command is not finite or has the wrong shape (the compensators never
            send one: their commands are clamped and repaired first).
        """
        cmd = np.asarray(last_command_deg, dtype=np.float64)
        if cmd.shape != (self.n_joints,) or not np.isfinite(cmd).all():
            raise EndoservoError(
                f"last_command_deg={cmd!r} must be {self.n_joints} finite angles in deg"
            )
        m, p, side, x = self._m, self._p, self._side, self._x
        if motor_joint_deg is not None and np.isfinite(motor_joint_deg).all():
            m[:] = motor_joint_deg
        else:
            m += np.clip(cmd - m, -self._step, self._step)
        eps = x[:, 1]
        lo, hi = m - eps, m + eps
        up, down = p < lo, p > hi
        p[up], side[up] = lo[up], 1.0
        p[down], side[down] = hi[down], -1.0
        # y ← y + α·(g·p − y), and its derivatives alike (α = 1 without a lag)
        a, y, dy = self._alpha, self._y, self._dy
        y += a * (x[:, 2] * p - y)
        dy[:, 1] += a * (-x[:, 2] * side - dy[:, 1])
        dy[:, 2] += a * (p - dy[:, 2])
        slot = tick % HISTORY_TICKS
        self._hist_y[slot] = y
        self._hist_dy[slot] = dy
        self._hist_tick[slot] = tick
        np.add(y, x[:, 0], out=self._out)
        return self._out

    def correct(
        self,
        captured_tick: int,
        measurement_deg: FloatArray,
        noise_deg: FloatArray | None = None,
    ) -> bool:
        """One Kalman step of (b̂, ε̂, ĝ) on the estimate θ̂ (J,), deg, of the frame
        captured at ``captured_tick``; False (nothing changed) if that tick is no longer
        in the history or the estimate is not finite.

        ``noise_deg`` (J,) is this estimate's σ per joint, deg; ``None``: the
        configured ``measurement_noise_deg``. A non-finite or non-positive σ is refused.
        """
        if noise_deg is None:
            var = self._r
        else:
            sd = np.asarray(noise_deg, dtype=np.float64)
            if sd.shape != (self.n_joints,) or not (np.isfinite(sd).all() and (sd > 0).all()):
                raise EndoservoError(
                    f"noise_deg={sd!r} must be {self.n_joints} finite standard deviations "
                    "> 0 in deg"
                )
            var = sd**2
        slot = captured_tick % HISTORY_TICKS
        meas = np.asarray(measurement_deg, dtype=np.float64)
        if self._hist_tick[slot] != captured_tick or meas.shape != (self.n_joints,):
            return False
        if not np.isfinite(meas).all():
            return False
        cfg = self.config
        x, cov = self._x, self._cov
        last = self._last_correct_tick
        elapsed_s = 0.0 if last is None else max(captured_tick - last, 0) * self._dt_s
        self._last_correct_tick = captured_tick
        cov += np.diag(self._q_rate * elapsed_s)  # the parameters' random walk
        # the output y + b at the capture, and its derivatives with respect to (b, ε, g)
        phi = self._hist_dy[slot]
        r = np.clip(meas - (self._hist_y[slot] + x[:, 0]), -cfg.max_innovation_deg,
                    cfg.max_innovation_deg)  # fmt: skip
        cphi = np.einsum("jab,jb->ja", cov, phi)
        gain = cphi / (var + np.einsum("ja,ja->j", phi, cphi))[:, None]
        cov -= gain[:, :, None] * cphi[:, None, :]
        old = x.copy()
        x += gain * r[:, None]
        np.clip(x[:, 1], 0.0, cfg.max_half_width_deg, out=x[:, 1])
        np.clip(x[:, 2], MIN_GAIN, MAX_GAIN, out=x[:, 2])
        step = x - old
        # the state becomes the one the new parameters would have given: the current
        # contact moves with ε̂ (p = m − ε̂ ascending, m + ε̂ descending) and the play stays
        # within the new dead zone; the output moves by its derivatives
        self._p -= self._side * step[:, 1]
        np.clip(self._p, self._m - x[:, 1], self._m + x[:, 1], out=self._p)
        if self._alpha == 1.0:
            np.multiply(x[:, 2], self._p, out=self._y)
            self._dy[:, 1] = -x[:, 2] * self._side
            self._dy[:, 2] = self._p
        else:
            self._y += self._dy[:, 1] * step[:, 1] + self._dy[:, 2] * step[:, 2]
        return True


class ObserverPID:
    """``vision-observer-pid``: a 1 kHz PID on the observer's estimate (module docstring).

    A :class:`~endoservo.control.compensator.Compensator` fed by the same vision
    estimates (at the same schedule, with the same latency) as vision-pid.

    Parameters
    ----------
    pid
        Gains, clamp and anti-windup of the 1 kHz PID, its confidence threshold for the
        vision estimates, and the joint limits of the command.
    schedule
        The vision schedule (its control rate is the PID's rate).
    config
        The observer; default :class:`ObserverConfig`.
    """

    def __init__(
        self,
        pid: PIDConfig,
        schedule: MultiRateSchedule,
        config: ObserverConfig | None = None,
    ) -> None:
        if not isinstance(pid, PIDConfig):
            raise EndoservoError(f"pid={pid!r} is not a PIDConfig")
        if not isinstance(schedule, MultiRateSchedule):
            raise EndoservoError(
                f"schedule={schedule!r} is not a MultiRateSchedule; make one with make_schedule"
            )
        self.config = config if config is not None else ObserverConfig()
        rate = schedule.control_rate_hz
        self.pid = VisionPID(pid, make_schedule(rate, rate, 0.0))
        self.observer = BacklashObserver(self.config, pid.n_joints, schedule.dt_s)
        self._min_conf = pid.min_confidence
        self._coast_ticks = round(self.config.max_coast_s * rate)
        self._law = BacklashFeedForward(pid, schedule.dt_s,
                                        self.config.feedforward_velocity_deg_s,
                                        self.config.limit_deg)  # fmt: skip
        self._motor = np.zeros(pid.n_joints)
        self._exponent = np.array(self.config.distance_noise_exponent[: pid.n_joints])
        self._average_frames = self.config.distance_average_frames
        self._ratio_mean = np.full(pid.n_joints, np.nan)
        self.reset()

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return self.pid.n_joints

    @property
    def wants_distance_ratios(self) -> bool:
        """Whether the loop should call :meth:`note_distance_ratio` before each update
        (when a joint's ``distance_noise_exponent`` is not 0)."""
        return bool(self._exponent.any())

    def note_distance_ratio(self, ratio: FloatArray | None) -> None:
        """The retrieval-distance ratios (J,) of the estimate the next :meth:`update`
        delivers, for the running mean d̄ (:class:`ObserverConfig`); ``None`` (no ratio
        reported) or a non-finite joint leaves d̄ as it is."""
        if ratio is None or np.shape(ratio) != (self.n_joints,):
            return
        r = np.asarray(ratio, dtype=np.float64)
        ok = np.isfinite(r) & (r >= 0.0)
        first = ok & np.isnan(self._ratio_mean)
        self._ratio_mean[first] = r[first]
        rest = ok & ~first
        self._ratio_mean[rest] += (r[rest] - self._ratio_mean[rest]) / self._average_frames

    @property
    def measurement_noise_deg(self) -> FloatArray:
        """σ per joint (J,), deg, that the next correction uses: σ0·clip(d̄^p, 1, max)
        (σ0 for a joint with no d̄ yet, or p = 0)."""
        cfg = self.config
        mean = np.where(np.isnan(self._ratio_mean), 1.0, self._ratio_mean)
        factor = np.clip(mean**self._exponent, 1.0, cfg.distance_noise_max_factor)
        return cfg.measurement_noise_deg * factor

    @property
    def wants_motor_positions(self) -> bool:
        """Whether the loop should call :meth:`sense` after every plant step."""
        return self.config.measured_motors

    def sense(self, tick: int, motor_joint_deg: FloatArray | None) -> None:
        """The motors' measured positions after ``tick``, as joint angles under ideal
        transmission (J,), deg, for the next command's prediction; ``None`` (or any
        non-finite value): that command models the motors from the commands instead."""
        if motor_joint_deg is None or np.shape(motor_joint_deg) != (self.n_joints,):
            self._has_motor = False
            return
        self._motor[:] = motor_joint_deg
        self._has_motor = bool(np.isfinite(self._motor).all())

    @property
    def correction_deg(self) -> FloatArray:
        """The total correction f + ε̂·σ of the last command (J,), deg (read-only view)."""
        return self._law.correction_deg

    @property
    def pid_correction_deg(self) -> FloatArray:
        """The PID's correction f (J,), deg (read-only view)."""
        return self.pid.correction_deg

    def reset(self) -> None:
        """PID and observer reset, at rest at θ_c = 0, no estimate accepted yet."""
        self.pid.reset()
        self.observer.reset()
        self._law.reset()
        #: What is left of the feed-forward after a long vision outage (1 with vision).
        self._ff_scale = 1.0
        self._has_motor = False
        self._ratio_mean[:] = np.nan
        self._last_capture: int | None = None
        self.accepted = 0
        self.rejected = 0

    def update(
        self,
        tick: int,
        theta_d_deg: FloatArray,
        measurement_deg: FloatArray | None,
        confidence: float,
        *,
        captured_tick: int | None = None,
    ) -> bool:
        """Correct the observer with the vision estimate θ̂ (J,), deg, of the frame captured
        at ``captured_tick`` (default ``tick``), delivered at ``tick``.

        Returns
        -------
        bool
            Whether it was accepted: present, finite, confident enough, newer than the
            last accepted one, and captured within the observer's history.
        """
        check_theta_d(theta_d_deg, self.n_joints)
        sample = tick if captured_tick is None else captured_tick
        ok = (
            measurement_deg is not None
            and confidence >= self._min_conf
            and (self._last_capture is None or sample > self._last_capture)
            and np.shape(measurement_deg) == (self.n_joints,)
            and self.observer.correct(sample, measurement_deg, self.measurement_noise_deg)
        )
        if ok:
            self._last_capture = sample
            self._ff_scale = 1.0
            self.accepted += 1
        else:
            self.rejected += 1
        return bool(ok)

    def command(
        self, tick: int, theta_d_deg: FloatArray, out: FloatArray | None = None
    ) -> FloatArray:
        """θ_c = θ_d + clip(f(θ_d − θ̃) + ε̂·σ(θ̇_d), ±limit), with f updated this tick,
        clamped to the joint limits and never NaN (a non-finite θ_d joint takes σ = 0 and
        its last command, or its joint limit for ±inf, as :meth:`VisionPID.command`)."""
        motor = self._motor if self._has_motor else None
        self._has_motor = False  # a measurement is used once
        estimate = self.observer.predict(tick, self._law.last_command_deg, motor)
        last = self._last_capture
        if last is not None and tick - last <= self._coast_ticks:
            self.pid.update(tick, theta_d_deg, estimate, 1.0)
        else:  # no vision yet, or lost for too long: hold f and let it decay, and ε̂·σ too
            self.pid.update(tick, theta_d_deg, None, 0.0)
            self._ff_scale *= self.pid.last_hold_decay
        d = np.asarray(theta_d_deg, dtype=np.float64)
        if out is None:
            out = np.empty(self.n_joints)
        return self._law.command(d, self.observer.half_width_deg, self.pid.correction_deg, out,
                                 self._ff_scale)  # fmt: skip
