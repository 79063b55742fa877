"""Compensation: the multi-rate vision PID (paper Eq. 7-9) and the feed-forward baselines.

Pure arithmetic on per-joint arrays; nothing here knows where θ̂ comes from.

Public API
----------
:class:`PIDConfig`, :class:`JointLimits`
    Gains, the clamp on f, anti-windup, derivative filter, confidence gate, hold decay,
    and the command range.
:func:`make_schedule` -> :class:`MultiRateSchedule`
    The one place where the control / vision rates and the latency become ticks.
:class:`Compensator`
    The protocol: ``reset()``, ``update(tick, theta_d_deg, measurement_deg, confidence)``,
    ``command(tick, theta_d_deg, out=None)``, ``correction_deg``.
:class:`VisionPID`
    Eq. 7-9 (used with vision at 30 Hz, and with the encoder at 30 Hz or 1 kHz).
:class:`NoCompensation`, :class:`ModelFeedForward` (+ :func:`fit_backlash`)
    The baselines.
:class:`AdaptiveFeedForwardPID`, :class:`AdaptiveFeedForwardConfig`
    Beyond the paper: the vision PID plus a backlash inverse identified online from the
    PID's own correction (``vision-pid-ff``).
:class:`BacklashObserver`, :class:`ObserverConfig`, :class:`ObserverPID`
    Beyond the paper: a 1 kHz joint estimate from the motors and the 30 Hz
    vision, and a 1 kHz PID on it (``vision-observer-pid``).
"""

from endoservo.control.adaptive import AdaptiveFeedForwardConfig, AdaptiveFeedForwardPID
from endoservo.control.compensator import (
    ANTI_WINDUP,
    HARD_LIMIT_DEG,
    RATE_TOLERANCE,
    Compensator,
    JointLimits,
    MultiRateSchedule,
    PIDConfig,
    VisionPID,
    make_schedule,
)
from endoservo.control.feedforward import (
    BacklashModel,
    FeedForwardConfig,
    ModelFeedForward,
    NoCompensation,
    fit_backlash,
)
from endoservo.control.observer import BacklashObserver, ObserverConfig, ObserverPID

__all__ = [
    "ANTI_WINDUP",
    "HARD_LIMIT_DEG",
    "RATE_TOLERANCE",
    "AdaptiveFeedForwardConfig",
    "AdaptiveFeedForwardPID",
    "BacklashModel",
    "BacklashObserver",
    "Compensator",
    "FeedForwardConfig",
    "JointLimits",
    "ModelFeedForward",
    "MultiRateSchedule",
    "NoCompensation",
    "ObserverConfig",
    "ObserverPID",
    "PIDConfig",
    "VisionPID",
    "fit_backlash",
    "make_schedule",
]
