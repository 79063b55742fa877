"""The vision-based hysteresis compensator of paper §II-B (Eq. 7-9), multi-rate and limited.

.. math::

    \\theta_c = \\theta_d + f(\\theta_{err}, \\dot\\theta_{err}), \\qquad
    f = K_p\\theta_{err} + K_d\\dot\\theta_{err} + K_i\\int\\theta_{err}\\,dt,
    \\qquad \\theta_{err} = \\theta_d - \\hat\\theta                     \\quad (7, 8)

The control loop runs at the control rate (1 kHz); θ̂ arrives at the vision rate (30 Hz),
some latency after its frame was captured. By default (``between_frames="hold"``) f is
recomputed only when an estimate arrives and is held in between; the error of an update
uses θ_d at the update tick (the tick at which the estimate is delivered).

Eq. 9 can also be read more literally: between frames it writes
``θ_c[j] = θ_d[j] + f(θ_err[j, i−1])`` with ``θ_err[j, i−1] = θ_d[j] − θ̂[i−1]``, the
error of the *current* θ_d and the last estimate. ``between_frames="reevaluate"`` does
that: after an accepted estimate, every control tick re-evaluates the proportional term
on ``θ_d[j] − θ̂`` and steps the integrator by ``Ki·dt·(θ_d[j] − θ̂)`` (with the same
anti-windup, at h = dt), instead of one ``Ki·h·e_n`` step per frame; the derivative term
is the one of the last update (Kd is 0 by default). After a rejected estimate f is held
and decays as in ``"hold"`` until the next accepted one: a stale θ̂ is not integrated.

Discretisation (per update n, interval h_n since the last accepted estimate, in s):

* integrator (kept in output units, deg): ``z_n = z_{n-1} + Ki·h·e_n`` (backward Euler;
  h is capped at the nominal frame period so that a long vision outage cannot kick it);
* derivative: ``(e_n − e_{n−1}) / h_n``, optionally low-passed (first order, cut-off
  :attr:`PIDConfig.derivative_cutoff_hz`); it restarts at 0 on the first update and after
  a gap of more than two frame periods (no derivative kick);
* ``f_n = clip(Kp·e_n + z_n + D_n, −limit, +limit)``.

Anti-windup (:attr:`PIDConfig.anti_windup`):

``"conditional"`` (default)
    Conditional integration (clamping): when the unclamped output would pass the limit
    *and* the error pushes it further out, the integrator takes only the part of its step
    that brings the output onto the limit (none if it is already there).
``"back-calculation"``
    The integrator takes the step and is then pulled back by
    ``min(h/T_t, 1)·(f_sat − f_raw)``, with the tracking time ``T_t`` =
    :attr:`PIDConfig.tracking_time_s`; ``T_t ≤ h`` resets it exactly onto the limit (a
    larger pull would overshoot it and flip the sign of f).
``"none"``
    No anti-windup (to show what windup does; not for use).

With either anti-windup mode the integrator state is also clamped to ±limit.

Vision loss: an update whose measurement is missing, not finite, or whose confidence is
below :attr:`PIDConfig.min_confidence` is rejected, as is a stale one (its frame captured
no later than the last accepted estimate's: a repeated or reordered frame). The last good
correction is held, decayed towards 0 with time constant :attr:`PIDConfig.hold_decay_s`
(measured from the previous update; ``None`` holds it unchanged), so that a long outage
degrades to the open loop rather than to a stale correction. NaN or infinity never
reaches f or θ_c.

Rate gate (optional, :attr:`PIDConfig.max_joint_speed_deg_s`): a joint cannot move faster
than its drive allows, so an estimate θ̂_n that differs from the last accepted one θ̂_a by
more than ``gate_margin_deg + v_max·(t_n − t_a)`` on any joint is implausible, and is
rejected (as a lost frame is). It is kept as a candidate: if the next estimate lies within
the same bound of the candidate, the jump was real (the estimator had lost track, or the
joint was released), and that estimate is accepted and becomes the new reference. A
genuine jump therefore costs one frame; scattered wrong estimates (a background the
segmentation cannot separate) rarely confirm each other, and the loop falls back towards
the open loop through the hold decay instead of chasing them.

Everything here is pure arithmetic on (J,) arrays: the compensator does not know where
θ̂ comes from (camera + estimator, an encoder, a test double).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from endoservo.errors import (
    NOT_NUMBERS,
    EndoservoError,
    check_choice,
    check_finite,
    check_positive,
    check_range,
)

FloatArray = NDArray[np.float64]

#: Hard limit of any joint command (deg): the plants reject commands beyond it.
HARD_LIMIT_DEG = 90.0
#: The ratio control/vision rate must be within this relative distance of an integer.
RATE_TOLERANCE = 0.02
#: Slowest camera (Hz): one frame every 10 s.
MIN_VISION_RATE_HZ = 0.1
#: Anti-windup schemes of :class:`PIDConfig`.
ANTI_WINDUP = ("conditional", "back-calculation", "none")
#: What :class:`VisionPID` does between two estimates (module docstring).
BETWEEN_FRAMES = ("hold", "reevaluate")


def per_joint(
    name: str, values: tuple[float, ...], n: int | None = None, like: str | None = None
) -> tuple[float, ...]:
    """``values`` as floats, one per joint; ``n`` values when given (those of field ``like``)."""
    if isinstance(values, str | bytes):
        raise EndoservoError(f"{name}={values!r} must be a tuple with one number per joint")
    try:
        if any(isinstance(v, NOT_NUMBERS) for v in values):
            raise TypeError("a string or boolean is not a number")  # float() would take it
        vals = tuple(float(v) for v in values)
    except OverflowError:  # an int too large for a float (10**400 from a JSON file)
        raise EndoservoError(
            f"{name}={values!r} holds a number too large for a float; valid: finite numbers"
        ) from None
    except (TypeError, ValueError):
        raise EndoservoError(
            f"{name}={values!r} must be a tuple with one number per joint"
        ) from None
    if len(vals) == 0 or (n is not None and len(vals) != n):
        if n is None:
            want = "at least one value"
        elif like is None:
            want = f"{n} value(s), one per joint"
        else:  # the odd one out may be either field: name both
            want = f"as many as {like}, which has {n} (one per joint)"
        raise EndoservoError(f"{name}={values!r} has {len(vals)} values; valid: {want}")
    return vals


@dataclass(frozen=True, kw_only=True)
class JointLimits:
    """The range each joint command θ_c is clamped to (deg), inside the ±90° hard limit.

    Attributes
    ----------
    low_deg, high_deg
        Per joint (deg), ``-90 <= low < high <= 90``.
    """

    low_deg: tuple[float, ...] = (-HARD_LIMIT_DEG, -HARD_LIMIT_DEG)
    high_deg: tuple[float, ...] = (HARD_LIMIT_DEG, HARD_LIMIT_DEG)

    def __post_init__(self) -> None:
        lo = per_joint("low_deg", self.low_deg)
        hi = per_joint("high_deg", self.high_deg, len(lo), "low_deg")
        for a, b in zip(lo, hi, strict=True):
            check_range("low_deg", a, -HARD_LIMIT_DEG, HARD_LIMIT_DEG, " deg")
            check_range("high_deg", b, -HARD_LIMIT_DEG, HARD_LIMIT_DEG, " deg")
            if not a < b:
                raise EndoservoError(f"low_deg={a:g} >= high_deg={b:g}; valid: low < high")
        object.__setattr__(self, "low_deg", lo)
        object.__setattr__(self, "high_deg", hi)

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return len(self.low_deg)

    @classmethod
    def hard(cls, n_joints: int) -> JointLimits:
        """±90° (the hard limit) for each of ``n_joints`` joints."""
        return cls(low_deg=(-HARD_LIMIT_DEG,) * n_joints, high_deg=(HARD_LIMIT_DEG,) * n_joints)


@dataclass(frozen=True, kw_only=True)
class PIDConfig:
    """Gains and limits of the compensator's PID, per joint (J = number of joints).

    Attributes
    ----------
    kp
        Proportional gains (-).
    ki
        Integral gains (1/s).
    kd
        Derivative gains (s).
    limit_deg
        The clamp on the correction f, ±limit per joint (deg).
    anti_windup
        ``"conditional"``, ``"back-calculation"`` or ``"none"`` (module docstring).
    tracking_time_s
        Back-calculation tracking time T_t (s); ``None`` uses the update interval.
    derivative_cutoff_hz
        Cut-off of the first-order low-pass on the derivative (Hz); ``None``: unfiltered.
    min_confidence
        Estimates with a lower confidence are rejected. The default, 0.5, keeps the pose
        estimator's in-distribution frames (their confidence has p10 ≈ 0.75 on the built-in
        backgrounds) and rejects "no instrument found" (0) and the far-from-every-render
        features of a frame it cannot read (an unseen background: median ≈ 0.004), so
        that the loop falls back towards open loop instead of chasing wrong estimates.
        0 accepts every finite estimate.
    hold_decay_s
        Time constant (s) of the decay of the held correction while estimates are rejected;
        ``None`` holds it unchanged.
    max_joint_speed_deg_s
        The rate gate (module docstring): an estimate that moved further from the last
        accepted one than the joint can have moved (this speed × the time between them,
        plus ``gate_margin_deg``) is rejected unless the next estimate confirms it.
        ``None``: no gate, the paper's compensator exactly. The default, 150 °/s, is
        above what the drive allows: an XM430 at 270 °/s through K = 90 °/mm and
        d = 1.5 mm moves a joint at most about 115-125 °/s. On the default Table II it
        rarely fires (no estimate with the current estimator, one with an earlier one);
        with 10 % wild estimates at full
        confidence it keeps the hysteresis within 1° of the clean loop's, where without
        it the hysteresis grows by 4-6° (``tests/experiments/test_closed_loop_oracle.py``).
    gate_margin_deg
        The estimator's own frame-to-frame scatter the gate allows for (deg).
    joint_limits
        The range θ_c is clamped to; ``None``: ±90° for every joint.
    between_frames
        ``"hold"``: f is held between estimates (the default, as the defaults were
        tuned); ``"reevaluate"``: the PI part is re-evaluated every control tick on the
        current θ_d and the last estimate, Eq. 9's ``θ_err[j, i−1]`` (module docstring).

    Notes
    -----
    The defaults (Kp 0.3, Ki 22/s, Kd 0, limit 15° on both joints) were tuned by grid
    search on the ``paper`` plant, reference sine (0.2 Hz, 7 periods), with an oracle
    estimate of 2° Gaussian noise at 30 Hz and 10 ms latency, minimising the worst
    hysteresis size over the bends 0/90/180/270. With them: hysteresis size ≈ 10-12° on
    θ1 at every bend, 8-10° on θ2 up to 180° and ≈ 18° at 270°; RMSE reduction 63-85%.
    The estimate noise sets the floor of θ1 (an Ki·h·σ random walk in f). At 270° the
    joint's viscous lag behind the sheath's friction sets that of θ2, not the servos'
    speed: in ``scripts/bounds_at_270.py`` the encoder bounds fall from 15.7°/10.5° (30 Hz/
    1 kHz) to 9.1°/3.5° without the joint damping, and stay at 15.5°/10.5° with the rate
    limit doubled. A larger limit winds the tendons further and makes 270° worse. Kd
    barely matters at 30 Hz.
    """

    kp: tuple[float, ...] = (0.3, 0.3)
    ki: tuple[float, ...] = (22.0, 22.0)
    kd: tuple[float, ...] = (0.0, 0.0)
    limit_deg: tuple[float, ...] = (15.0, 15.0)
    anti_windup: str = "conditional"
    tracking_time_s: float | None = None
    derivative_cutoff_hz: float | None = None
    min_confidence: float = 0.5
    hold_decay_s: float | None = 1.0
    max_joint_speed_deg_s: float | None = 150.0
    gate_margin_deg: float = 6.0
    joint_limits: JointLimits | None = None
    between_frames: str = "hold"

    def __post_init__(self) -> None:
        check_choice("between_frames", self.between_frames, BETWEEN_FRAMES)
        kp = per_joint("kp", self.kp)
        n = len(kp)
        ki = per_joint("ki", self.ki, n, "kp")
        kd = per_joint("kd", self.kd, n, "kp")
        lim = per_joint("limit_deg", self.limit_deg, n, "kp")
        for name, vals in (("kp", kp), ("ki", ki), ("kd", kd)):
            for v in vals:
                check_range(name, v, 0.0, 1e4)
        for v in lim:
            check_range("limit_deg", v, 0.0, 2 * HARD_LIMIT_DEG, " deg")
        for name, vals in (("kp", kp), ("ki", ki), ("kd", kd), ("limit_deg", lim)):
            object.__setattr__(self, name, vals)
        check_choice("anti_windup", self.anti_windup, ANTI_WINDUP)
        if self.tracking_time_s is not None:
            check_positive("tracking_time_s", self.tracking_time_s)
        if self.derivative_cutoff_hz is not None:
            check_positive("derivative_cutoff_hz", self.derivative_cutoff_hz)
        check_range("min_confidence", self.min_confidence, 0.0, 1.0)
        if self.hold_decay_s is not None:
            check_positive("hold_decay_s", self.hold_decay_s)
        if self.max_joint_speed_deg_s is not None:
            check_range("max_joint_speed_deg_s", self.max_joint_speed_deg_s, 1.0, 1e4, " deg/s")
        check_range("gate_margin_deg", self.gate_margin_deg, 0.0, 90.0, " deg")
        if self.joint_limits is None:
            return
        if not isinstance(self.joint_limits, JointLimits):
            raise EndoservoError(f"joint_limits={self.joint_limits!r} is not a JointLimits")
        if self.joint_limits.n_joints != n:
            raise EndoservoError(
                f"joint_limits has {self.joint_limits.n_joints} joints but the gains have {n}; "
                "valid: one value per joint everywhere"
            )

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return len(self.kp)

    def command_limits(self) -> JointLimits:
        """``joint_limits``, or ±90° for every joint when it is None."""
        return self.joint_limits or JointLimits.hard(self.n_joints)


@dataclass(frozen=True)
class MultiRateSchedule:
    """When frames are captured and when their estimates are delivered, in control ticks.

    Build it with :func:`make_schedule`, which validates it. Tick k is the k-th control
    period (0-based); a frame is captured after the plant step of every tick with
    ``k % period_ticks == 0`` and its estimate is delivered (applied to the compensator)
    after the plant step of tick ``k + latency_ticks``, so it first affects the command
    of the tick after that.

    Attributes
    ----------
    control_rate_hz, vision_rate_hz, latency_s
        As requested.
    period_ticks
        Control ticks per frame (the paper's 33).
    latency_ticks
        Ticks from capture to delivery: ``ceil(latency_s · control_rate_hz)``.
    """

    control_rate_hz: float
    vision_rate_hz: float
    latency_s: float
    period_ticks: int
    latency_ticks: int

    @property
    def dt_s(self) -> float:
        """Control period (s)."""
        return 1.0 / self.control_rate_hz

    @property
    def period_s(self) -> float:
        """Frame period actually used (s): ``period_ticks · dt_s``."""
        return self.period_ticks / self.control_rate_hz

    @property
    def effective_vision_rate_hz(self) -> float:
        """Frame rate actually used (Hz); within :data:`RATE_TOLERANCE` of the request."""
        return self.control_rate_hz / self.period_ticks

    def capture_ticks(self, n_ticks: int) -> NDArray[np.int64]:
        """Capture ticks within ``n_ticks`` control ticks: 0, P, 2P, ..."""
        return np.arange(0, n_ticks, self.period_ticks, dtype=np.int64)

    def delivery_ticks(self, n_ticks: int) -> NDArray[np.int64]:
        """Delivery tick of each capture tick of :meth:`capture_ticks` (may be >= n_ticks)."""
        return self.capture_ticks(n_ticks) + self.latency_ticks

    def latency_ticks_for(self, latency_s: float) -> int:
        """Ticks of a measured latency (s), capped one tick short of the next capture."""
        ticks = math.ceil(latency_s * self.control_rate_hz - 1e-9)
        return min(max(ticks, 0), self.period_ticks - 1)


def make_schedule(
    control_rate_hz: float = 1000.0, vision_rate_hz: float = 30.0, latency_s: float = 0.0
) -> MultiRateSchedule:
    """Compute and validate the multi-rate schedule (Eq. 9).

    Parameters
    ----------
    control_rate_hz
        Control (and plant) rate, Hz, in (0, 100000].
    vision_rate_hz
        Camera / estimator rate, Hz, in [0.1, control_rate_hz]. The ratio must be within
        :data:`RATE_TOLERANCE` of an integer: 1000/30 gives a frame every 33rd tick
        (30.3 Hz), 1000/400 (2.5 ticks) is rejected.
    latency_s
        Capture-to-estimate latency, s, in [0, one frame period).

    Returns
    -------
    MultiRateSchedule

    Raises
    ------
    EndoservoError
        For a non-positive or non-finite rate, a vision rate above the control rate or
        that does not divide it sensibly, or a latency that is negative or not shorter
        than one frame period.
    """
    control = check_range("control_rate_hz", control_rate_hz, 0.0, 1e5, " Hz")
    if control <= 0.0:
        raise EndoservoError(f"control_rate_hz={control_rate_hz!r} must be > 0 Hz")
    vision = check_positive("vision_rate_hz", vision_rate_hz)
    if vision < MIN_VISION_RATE_HZ:  # a frame every 10 s at most: slower is open loop
        raise EndoservoError(
            f"vision_rate_hz={vision_rate_hz!r} is out of range; valid: "
            f"{MIN_VISION_RATE_HZ:g} Hz <= vision_rate_hz <= control_rate_hz"
        )
    if vision > control:
        raise EndoservoError(
            f"vision_rate_hz={vision_rate_hz!r} exceeds control_rate_hz={control:g}; "
            "valid: 0 < vision_rate_hz <= control_rate_hz"
        )
    ratio = control / vision
    period = round(ratio)
    if period < 1 or abs(ratio - period) / ratio > RATE_TOLERANCE:
        raise EndoservoError(
            f"vision_rate_hz={vision_rate_hz!r} does not divide control_rate_hz={control:g} "
            f"sensibly ({ratio:.3g} control ticks per frame); valid: a ratio within "
            f"{100 * RATE_TOLERANCE:g}% of an integer, e.g. 1000/30 (every 33rd tick)"
        )
    lat = check_finite("latency_s", latency_s)
    ticks = math.ceil(lat * control - 1e-9)
    if lat < 0.0 or ticks >= period:
        raise EndoservoError(
            f"latency_s={latency_s!r} is out of range; valid: 0 <= latency_s <= "
            f"{(period - 1) / control:.4g} s ({period - 1} control ticks, one short of a "
            f"frame period of {period})"
        )
    return MultiRateSchedule(
        control_rate_hz=control,
        vision_rate_hz=vision,
        latency_s=lat,
        period_ticks=period,
        latency_ticks=max(ticks, 0),
    )


@runtime_checkable
class Compensator(Protocol):
    """What the closed loop asks of a compensator; it never sees where θ̂ comes from."""

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        ...

    @property
    def correction_deg(self) -> FloatArray:
        """The correction f currently applied (J,), deg (read-only view)."""
        ...

    def reset(self) -> None:
        """Forget all state (f = 0)."""
        ...

    def update(
        self,
        tick: int,
        theta_d_deg: FloatArray,
        measurement_deg: FloatArray | None,
        confidence: float,
        *,
        captured_tick: int | None = None,
    ) -> bool:
        """Take a measurement θ̂ (J,), deg, delivered at ``tick`` of a frame captured at
        ``captured_tick`` (default ``tick``); True if it was accepted."""
        ...

    def command(
        self, tick: int, theta_d_deg: FloatArray, out: FloatArray | None = None
    ) -> FloatArray:
        """The command θ_c (J,), deg, for tick ``tick`` (written into ``out`` if given)."""
        ...


class VisionPID:
    """The multi-rate PID compensator of Eq. 7-9 (module docstring).

    Parameters
    ----------
    config
        Gains and limits.
    schedule
        The multi-rate schedule: its control period and frame period set the time steps.
    """

    def __init__(self, config: PIDConfig, schedule: MultiRateSchedule) -> None:
        if not isinstance(config, PIDConfig):
            raise EndoservoError(f"config={config!r} is not a PIDConfig")
        if not isinstance(schedule, MultiRateSchedule):
            raise EndoservoError(
                f"schedule={schedule!r} is not a MultiRateSchedule; make one with make_schedule"
            )
        self.config = config
        self.schedule = schedule
        n = config.n_joints
        limits = config.command_limits()
        self._lo = np.array(limits.low_deg)
        self._hi = np.array(limits.high_deg)
        self._dt_s = schedule.dt_s
        self._period_s = schedule.period_s
        # per-joint scalars: the update runs once per frame (or per tick for the 1 kHz
        # encoder baseline), where Python floats beat numpy on (2,) arrays
        self._n = n
        self._kps, self._kis, self._kds = list(config.kp), list(config.ki), list(config.kd)
        self._limits = list(config.limit_deg)
        self._min_conf = config.min_confidence
        self._gate_speed = config.max_joint_speed_deg_s or 0.0  # 0: no rate gate
        self._gate_margin = config.gate_margin_deg
        self._mode = config.anti_windup
        self._tracking_s = config.tracking_time_s
        cutoff = config.derivative_cutoff_hz
        self._tau_d = None if cutoff is None else 1.0 / (2.0 * math.pi * cutoff)
        self._fresh_gap_s = 2.0 * self._period_s + 0.5 * self._dt_s
        self._reevaluate = config.between_frames == "reevaluate"
        self._f = np.zeros(n)
        self._f_view = self._f.view()
        self._f_view.flags.writeable = False
        self._last_cmd = np.zeros(n)
        self.reset()

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return self.config.n_joints

    @property
    def correction_deg(self) -> FloatArray:
        """The held correction f (J,), deg; a read-only view that follows the updates."""
        return self._f_view

    @property
    def integrator_deg(self) -> FloatArray:
        """The integrator state z = Ki·∫e (J,), deg (a copy)."""
        return np.array(self._zs)

    def reset(self) -> None:
        """f = 0, integrator and derivative cleared, no previous estimate."""
        self._f[:] = 0.0
        self._zs = [0.0] * self._n
        self._e_prev = [0.0] * self._n
        self._des = [0.0] * self._n
        #: The last accepted estimate, while "reevaluate" re-evaluates f on it (else None).
        self._held_theta: list[float] | None = None
        self._last_cmd[:] = np.clip(0.0, self._lo, self._hi)
        self._last_good_sample: int | None = None  # capture tick of the last accepted
        self._last_update_tick: int | None = None
        self._gate_ref: tuple[int, list[float]] | None = None
        self._gate_candidate: tuple[int, list[float]] | None = None
        self.accepted = 0
        self.rejected = 0
        #: Estimates the rate gate rejected (counted in ``rejected`` too).
        self.gated = 0
        #: The time step h (s) of the last accepted update (None before the first).
        self.last_interval_s: float | None = None
        #: The hold decay applied by the last rejected update (1 without decay).
        self.last_hold_decay = 1.0

    def _reject(self, tick: int) -> bool:
        cfg = self.config
        decay = 1.0
        if cfg.hold_decay_s is not None and self._last_update_tick is not None:
            gap_s = (tick - self._last_update_tick) * self._dt_s
            decay = math.exp(-max(gap_s, 0.0) / cfg.hold_decay_s)
            self._f *= decay
            self._zs = [z * decay for z in self._zs]
        self.last_hold_decay = decay
        self._last_update_tick = tick
        self._held_theta = None  # hold (and decay) f until the next accepted estimate
        self.rejected += 1
        return False

    def _within(self, ref: tuple[int, list[float]], tick: int, theta: list[float]) -> bool:
        """Whether ``theta`` at ``tick`` is reachable from ``ref`` under the rate gate."""
        bound = self._gate_margin + self._gate_speed * max(tick - ref[0], 0) * self._dt_s
        return all(abs(a - b) <= bound for a, b in zip(theta, ref[1], strict=True))

    def _plausible(self, tick: int, theta: list[float]) -> bool:
        """The rate gate: accept, or reject and remember ``theta`` as the candidate."""
        ref, cand = self._gate_ref, self._gate_candidate
        if ref is None or self._within(ref, tick, theta):
            return True
        if cand is not None and self._within(cand, tick, theta):
            return True
        self._gate_candidate = (tick, theta)
        self.gated += 1
        return False

    def update(
        self,
        tick: int,
        theta_d_deg: FloatArray,
        measurement_deg: FloatArray | None,
        confidence: float,
        *,
        captured_tick: int | None = None,
    ) -> bool:
        """Recompute f from θ_err = θ_d − θ̂ (Eq. 8); hold it if θ̂ is rejected.

        Parameters
        ----------
        tick
            The control tick at which the estimate is delivered.
        theta_d_deg
            Desired angles at that tick (J,), deg.
        measurement_deg
            The estimate θ̂ (J,), deg, or ``None`` for a lost frame.
        confidence
            The estimate's confidence; below ``min_confidence`` (or NaN) it is rejected.
        captured_tick
            The tick at which its frame was captured (default ``tick``). The estimate
            samples the joint then, so the integrator step h, the derivative's interval
            and the rate gate's time bound are measured between capture ticks: with a
            latency that varies from frame to frame the delivery gaps jitter, the capture
            gaps do not. The hold decay runs from the delivery of the previous update.

        Returns
        -------
        bool
            Whether the estimate was accepted.
        """
        n = self._n
        check_theta_d(theta_d_deg, n)
        if measurement_deg is None or not confidence >= self._min_conf:
            return self._reject(tick)
        if np.shape(measurement_deg) != (n,):
            raise EndoservoError(
                f"measurement_deg has shape {np.shape(measurement_deg)}; expected ({n},), "
                "one per joint (or None for a lost frame)"
            )
        theta = [float(measurement_deg[j]) for j in range(n)]
        e = [float(theta_d_deg[j]) - theta[j] for j in range(n)]
        if not all(math.isfinite(x) for x in e):
            return self._reject(tick)
        sample = tick if captured_tick is None else captured_tick
        last = self._last_good_sample
        if last is not None and sample <= last:  # stale: no newer than the last accepted
            return self._reject(tick)
        if self._gate_speed > 0.0 and not self._plausible(sample, theta):
            return self._reject(tick)
        gap = 0.0 if last is None else (sample - last) * self._dt_s
        fresh = last is None or gap > self._fresh_gap_s
        h = self._period_s if fresh else min(gap, self._period_s)
        a = 0.0 if self._tau_d is None or fresh else self._tau_d / (self._tau_d + gap)
        zs, des = self._zs[:], self._des[:]
        fs = [0.0] * n
        h_step = 0.0 if self._reevaluate else h  # "reevaluate" integrates in advance()
        for j in range(n):
            ej, lim = e[j], self._limits[j]
            de = 0.0 if fresh else a * des[j] + (1.0 - a) * (ej - self._e_prev[j]) / gap
            pd = self._kps[j] * ej + self._kds[j] * de
            zc = self._integrate(j, ej, pd, h_step)
            zs[j], des[j] = zc, de
            fs[j] = min(max(pd + zc, -lim), lim)
        if not all(math.isfinite(x) for x in (*zs, *fs, *des)):  # overflow: never let it out
            return self._reject(tick)
        self._zs, self._des, self._e_prev = zs, des, e
        self._f[:] = fs
        if self._reevaluate:
            self._held_theta = theta
        self._gate_ref, self._gate_candidate = (sample, theta), None
        self._last_good_sample = sample
        self._last_update_tick = tick
        self.last_interval_s = h
        self.accepted += 1
        return True

    def command(
        self, tick: int, theta_d_deg: FloatArray, out: FloatArray | None = None
    ) -> FloatArray:
        """θ_c = θ_d + f (Eq. 7; f as :meth:`advance` leaves it), clamped to the joint limits.

        A NaN θ_d joint takes its last command (0 at first) and an infinite one its joint
        limit, so that the output is always finite (a trial's master trajectory is
        checked finite before it starts).
        """
        check_theta_d(theta_d_deg, self._n)
        self.advance(theta_d_deg)
        if out is None:
            out = np.empty(self.n_joints)
        np.add(theta_d_deg, self._f, out=out)
        return clamp_command(out, self._lo, self._hi, self._last_cmd)

    def advance(self, theta_d_deg: FloatArray) -> None:
        """One control tick of ``between_frames="reevaluate"``: the PI part on
        ``θ_d − θ̂`` with the last accepted θ̂ (nothing in ``"hold"``, or while f is held
        after a rejected estimate). A non-finite θ_d joint leaves its f and integrator
        as they are."""
        theta = self._held_theta
        if theta is None:
            return
        for j in range(self._n):
            ej = float(theta_d_deg[j]) - theta[j]
            if not math.isfinite(ej):
                continue
            lim = self._limits[j]
            pd = self._kps[j] * ej + self._kds[j] * self._des[j]
            zc = self._integrate(j, ej, pd, self._dt_s)
            self._zs[j] = zc
            self._f[j] = min(max(pd + zc, -lim), lim)

    def _integrate(self, j: int, ej: float, pd: float, h: float) -> float:
        """Joint ``j``'s integrator after a step ``Ki·h·e_j`` beside the P and D terms
        ``pd``, with the anti-windup of the config (module docstring)."""
        lim, z = self._limits[j], self._zs[j]
        zc = z + self._kis[j] * h * ej
        raw = pd + zc
        if self._mode == "conditional":
            if raw > lim and ej > 0.0:
                zc = max(z, lim - pd)
            elif raw < -lim and ej < 0.0:
                zc = min(z, -lim - pd)
            zc = min(max(zc, -lim), lim)
        elif self._mode == "back-calculation":
            pull = 1.0 if self._tracking_s is None else min(h / self._tracking_s, 1.0)
            zc += pull * (min(max(raw, -lim), lim) - raw)
            zc = min(max(zc, -lim), lim)
        return zc


def check_theta_d(theta_d_deg: FloatArray, n_joints: int) -> None:
    """Raise unless θ_d has shape ``(n_joints,)``: a scalar would broadcast to every
    joint, and a wrong length fail inside NumPy. Cheap enough for every tick."""
    if np.shape(theta_d_deg) != (n_joints,):
        raise EndoservoError(
            f"theta_d_deg has shape {np.shape(theta_d_deg)}; expected ({n_joints},), one per joint"
        )


def clamp_command(out: FloatArray, lo: FloatArray, hi: FloatArray, last: FloatArray) -> FloatArray:
    """Clamp a command (J,) in place to ``[lo, hi]``; a NaN joint takes its ``last`` value.

    ``last`` (J,) holds the previous command and is updated to the new one. Cheap enough
    for every tick: a few ufuncs on (J,) arrays, plus a repair only when NaN is present.
    """
    np.minimum(out, hi, out=out)
    np.maximum(out, lo, out=out)
    if np.isnan(out).any():
        bad = np.isnan(out)
        out[bad] = last[bad]
    last[:] = out
    return out
