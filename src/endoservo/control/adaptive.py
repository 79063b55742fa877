"""The vision PID plus a feed-forward from an online-identified backlash (beyond the paper).

Why. The paper's PID (Eq. 7-9) learns the dead zone of each branch through its
integrator. After every reversal of θ_d the error must build up before f swings across
the dead zone, and at large bends the dead zone's half-width exceeds the clamp on f: for
θ2 at 270° on the ``paper`` plant this compensator identifies a half-width of about 18°,
and vision-pid's f sits on its ±15° limit for three quarters of the trial. That is
what leaves vision-pid's θ2 hysteresis at 270° near 17°.

What. This compensator (``vision-pid-ff``) adds the inverse of a backlash of half-width
ε̂ per joint to the paper's law::

    θ_c = θ_d + clip(f + ε̂·σ(θ̇_d), −limit, +limit),   σ(v) = tanh(v / v_s),

where f is the unchanged multi-rate PID of :class:`~endoservo.control.VisionPID` (its
gains, its clamp, its schedule) and θ̇_d is the backward difference of θ_d at the control
rate. ε̂ is identified online from the PID's own correction: at each accepted estimate

    ε̂ ← clip(ε̂ + γ·h·f·σ, 0, ε_max)

with h the time since the last accepted estimate (at most one frame period). While a joint
moves, σ ≈ ±1: ε̂ grows while the PID still has to push in the direction of motion
(f·σ > 0) and shrinks while it pushes back, so it settles where the PID's mean
correction on each branch is zero, that is where the feed-forward carries the branch
offset. There is no identification run and no model of the bend: the vision estimate that
drives the PID identifies the feed-forward too, at whatever bend the sheath has. This is
the "feed-forward from an online-identified hysteresis model" of the project's design
notes, and the opposite of ``model-ff``, which is identified once at 0°.

The smooth sign begins the swing across the dead zone while the master decelerates
(|θ̇_d| < v_s), before the reversal, so the motors start crossing it early instead of
waiting for the error; the PID corrects whatever the backlash model misses.

Safety. f keeps its own clamp; the total correction is clamped to ±``limit_deg``;
ε̂ stays in [0, ``max_half_width_deg``]. A non-finite θ_d joint takes σ = 0 (no
feed-forward, no adaptation), and its command is its last one (NaN) or its joint limit
(±inf), as :meth:`VisionPID.command` does; so no NaN reaches ε̂ or the motors. A
rejected estimate adapts nothing, and when vision is lost ε̂ decays with the PID's own
hold decay (:attr:`PIDConfig.hold_decay_s`, from the previous update), as f
does: a long outage degrades to the open loop, not to a feed-forward learnt at a bend the
sheath may no longer have.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from endoservo.control.compensator import (
    HARD_LIMIT_DEG,
    MultiRateSchedule,
    PIDConfig,
    VisionPID,
    check_theta_d,
    clamp_command,
)
from endoservo.errors import EndoservoError, check_range

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class AdaptiveFeedForwardConfig:
    """The online-identified backlash feed-forward of ``vision-pid-ff`` (same for all joints).

    Attributes
    ----------
    adaptation_rate_per_s
        γ (1/s): how fast ε̂ follows the PID's mean correction; 0 freezes ε̂ at its
        initial value.
    velocity_scale_deg_s
        v_s of the smooth sign tanh(θ̇_d / v_s), deg/s: the feed-forward switches while
        |θ̇_d| < v_s, around each reversal.
    max_half_width_deg
        Upper bound of ε̂ (deg).
    initial_half_width_deg
        ε̂ after a reset (deg); 0 learns it from scratch.
    limit_deg
        The clamp on the total correction |f + ε̂·σ| (deg); f keeps its own clamp too.

    Notes
    -----
    The defaults (γ = 1/s, v_s = 20°/s) came from a coarse search with the 30 Hz encoder
    in place of vision on the ``paper`` plant, reference sine, bends 0/90/180/270: 11
    pairs drawn from γ ∈ {0.25, 0.5, 1, 2} and v_s ∈ {2, 5, 10, 20, 30, 40} (not the full
    grid), with the vision PID's gains unchanged: a small v_s switches too abruptly at
    the reversal and overshoots at small bends; a large one under-compensates mid-stroke.
    """

    adaptation_rate_per_s: float = 1.0
    velocity_scale_deg_s: float = 20.0
    max_half_width_deg: float = 25.0
    initial_half_width_deg: float = 0.0
    limit_deg: float = 40.0

    def __post_init__(self) -> None:
        check_range("adaptation_rate_per_s", self.adaptation_rate_per_s, 0.0, 100.0, " /s")
        check_range("velocity_scale_deg_s", self.velocity_scale_deg_s, 0.01, 1000.0, " deg/s")
        check_range("max_half_width_deg", self.max_half_width_deg, 0.0, HARD_LIMIT_DEG, " deg")
        check_range(
            "initial_half_width_deg",
            self.initial_half_width_deg,
            0.0,
            self.max_half_width_deg,
            " deg (at most max_half_width_deg)",
        )
        check_range("limit_deg", self.limit_deg, 0.0, 2 * HARD_LIMIT_DEG, " deg")


def smooth_direction(
    theta_d_deg: FloatArray, prev_deg: FloatArray, inv_vs_dt: float, out: FloatArray
) -> FloatArray:
    """σ = tanh(θ̇_d / v_s) per joint (J,), written into ``out``, with θ̇_d the backward
    difference of θ_d (deg) from ``prev_deg`` and ``inv_vs_dt`` = 1 / (v_s·dt); updates
    ``prev_deg`` to θ_d. A non-finite θ_d joint takes σ = 0 and keeps its last θ_d."""
    finite = np.isfinite(theta_d_deg)
    if finite.all():
        np.subtract(theta_d_deg, prev_deg, out=out)
        out *= inv_vs_dt
        np.tanh(out, out=out)
        prev_deg[:] = theta_d_deg
    else:  # a NaN master joint: σ = 0 there (no feed-forward), its last θ_d kept
        v = np.where(finite, theta_d_deg, prev_deg) - prev_deg
        np.tanh(v * inv_vs_dt, out=out)
        prev_deg[finite] = theta_d_deg[finite]
    return out


class BacklashFeedForward:
    """The command law that vision-pid-ff and vision-observer-pid share, per joint::

        θ_c = θ_d + clip(f + s·ε̂·σ(θ̇_d), ±limit),   σ = tanh(θ̇_d / v_s)

    clamped to the joint limits and never NaN (:func:`smooth_direction` gives a
    non-finite θ_d joint σ = 0, and :func:`~endoservo.control.compensator.clamp_command`
    its last command, or its joint limit for ±inf). f is the caller's PID correction, ε̂
    its backlash half-width and s a scale in [0, 1] (1 but while vision is lost).

    Parameters
    ----------
    pid
        The PID's config: its joint limits clamp the command.
    dt_s
        Control period (s).
    velocity_scale_deg_s
        v_s (deg/s); ``None``: σ = 0, no feed-forward.
    limit_deg
        The clamp on the total correction (deg).
    """

    def __init__(
        self, pid: PIDConfig, dt_s: float, velocity_scale_deg_s: float | None, limit_deg: float
    ) -> None:
        n = pid.n_joints
        limits = pid.command_limits()
        self._lo, self._hi = np.array(limits.low_deg), np.array(limits.high_deg)
        vs = velocity_scale_deg_s
        self._inv_vs_dt = 0.0 if vs is None else 1.0 / (vs * dt_s)
        self._limit = limit_deg
        #: σ of the last command (J,).
        self.sigma = np.zeros(n)
        #: The last command θ_c (J,), deg (what a NaN θ_d joint falls back to).
        self.last_command_deg = np.zeros(n)
        self._prev = np.zeros(n)
        self._total = np.zeros(n)
        #: The total correction of the last command (J,), deg (a read-only view).
        self.correction_deg = self._total.view()
        self.correction_deg.flags.writeable = False
        self.reset()

    def reset(self) -> None:
        """The master at rest at θ_d = 0, θ_c = 0 (within the joint limits)."""
        self.sigma[:] = 0.0
        self._prev[:] = 0.0
        self._total[:] = 0.0
        self.last_command_deg[:] = np.clip(0.0, self._lo, self._hi)

    def command(
        self,
        theta_d_deg: FloatArray,
        half_width_deg: FloatArray,
        pid_correction_deg: FloatArray,
        out: FloatArray,
        scale: float = 1.0,
    ) -> FloatArray:
        """θ_c (J,), deg, written into ``out``, for θ_d, ε̂ and f (each (J,), deg)."""
        sigma = smooth_direction(theta_d_deg, self._prev, self._inv_vs_dt, self.sigma)
        total = self._total
        np.multiply(half_width_deg, sigma, out=total)
        if scale != 1.0:
            total *= scale
        total += pid_correction_deg
        np.clip(total, -self._limit, self._limit, out=total)
        np.add(theta_d_deg, total, out=out)
        return clamp_command(out, self._lo, self._hi, self.last_command_deg)


class AdaptiveFeedForwardPID:
    """``vision-pid-ff``: the paper's multi-rate PID plus an adaptive backlash inverse.

    See the module docstring for the law. It is a
    :class:`~endoservo.control.compensator.Compensator`, fed by the same measurements
    (and at the same schedule) as :class:`~endoservo.control.VisionPID`.

    Parameters
    ----------
    pid
        Gains and clamps of the PID part (and the joint limits of the command).
    schedule
        The multi-rate schedule.
    config
        The feed-forward; default :class:`AdaptiveFeedForwardConfig`.
    """

    def __init__(
        self,
        pid: PIDConfig,
        schedule: MultiRateSchedule,
        config: AdaptiveFeedForwardConfig | None = None,
    ) -> None:
        if not isinstance(pid, PIDConfig):
            raise EndoservoError(f"pid={pid!r} is not a PIDConfig")
        self.config = config if config is not None else AdaptiveFeedForwardConfig()
        if not isinstance(self.config, AdaptiveFeedForwardConfig):
            raise EndoservoError(f"config={config!r} is not an AdaptiveFeedForwardConfig")
        self.pid = VisionPID(pid, schedule)
        cfg = self.config
        self._gamma = cfg.adaptation_rate_per_s
        self._eps_max = cfg.max_half_width_deg
        self._eps = np.zeros(pid.n_joints)
        self._law = BacklashFeedForward(pid, schedule.dt_s, cfg.velocity_scale_deg_s,
                                        cfg.limit_deg)  # fmt: skip
        self.reset()

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return self.pid.n_joints

    @property
    def correction_deg(self) -> FloatArray:
        """The total correction f + ε̂·σ of the last command (J,), deg (read-only view)."""
        return self._law.correction_deg

    @property
    def pid_correction_deg(self) -> FloatArray:
        """The PID's held correction f (J,), deg (read-only view)."""
        return self.pid.correction_deg

    @property
    def half_width_deg(self) -> FloatArray:
        """The identified backlash half-width ε̂ (J,), deg (a copy)."""
        return self._eps.copy()

    def reset(self) -> None:
        """PID reset, ε̂ back to its initial value, master at rest at θ_d = 0."""
        self.pid.reset()
        self._eps[:] = self.config.initial_half_width_deg
        self._law.reset()

    def update(
        self,
        tick: int,
        theta_d_deg: FloatArray,
        measurement_deg: FloatArray | None,
        confidence: float,
        *,
        captured_tick: int | None = None,
    ) -> bool:
        """Update the PID (:meth:`VisionPID.update`), then ε̂ from its new f.

        Returns
        -------
        bool
            Whether the estimate was accepted. A rejected one adapts nothing; f and ε̂
            are held, decayed by the hold decay since the previous update.
        """
        pid = self.pid
        if not pid.update(tick, theta_d_deg, measurement_deg, confidence,
                          captured_tick=captured_tick):  # fmt: skip
            self._eps *= pid.last_hold_decay  # the decay the PID gave f
            return False
        step = self._gamma * pid.last_interval_s * pid.correction_deg * self._law.sigma
        np.clip(self._eps + step, 0.0, self._eps_max, out=self._eps)
        return True

    def command(
        self, tick: int, theta_d_deg: FloatArray, out: FloatArray | None = None
    ) -> FloatArray:
        """θ_c = θ_d + clip(f + ε̂·σ(θ̇_d)), clamped to the joint limits (never NaN)."""
        check_theta_d(theta_d_deg, self.n_joints)
        if out is None:
            out = np.empty(self.n_joints)
        d = np.asarray(theta_d_deg, dtype=np.float64)
        self.pid.advance(d)  # the PID's tick (between_frames="reevaluate"; else nothing)
        return self._law.command(d, self._eps, self.pid.correction_deg, out)
