"""The closed-loop runner: master θ_d → compensator (1 kHz) → plant, with θ̂ at 30 Hz.

Per control tick k (DESIGN.md §1)::

    θ_c[k] = compensator.command(k, θ_d[k])          # Eq. 7, f held between updates (Eq. 9)
    reading = plant.step(θ_c[k])                     # the plant applies Eq. 1-6 to its motors
    if k is a capture tick:  measure (camera.capture → estimator.estimate, or the encoder)
    if an estimate is due at k:  compensator.update(k, θ_d[k], θ̂, confidence)

so an estimate delivered at tick k first acts on the command of tick k + 1. Between two
ticks at which something is measured or delivered nothing depends on the plant, so the
runner computes that segment's commands first and advances the plant through them in one
``plant.simulate`` call (one ``plant.step`` for a one-tick segment, as at 1 kHz): the same
trajectory as tick by tick, without the per-step overhead of the Python API. A compensator
that reads the motors (``wants_motor_positions``, as vision-observer-pid's observer does)
runs tick by tick: after each step it is handed the joint angles the motors' measured
positions mean under ideal transmission (:func:`motor_joint_angles`), for the next
command. A compensator that weighs vision by how well each frame was matched
(``wants_distance_ratios``, as vision-observer-pid does by default) is handed each
estimate's :attr:`~endoservo.experiments.sensors.Measurement.distance_ratio` through
``note_distance_ratio`` just before the ``update`` that delivers it. The schedule
(:func:`~endoservo.control.make_schedule`) fixes the capture ticks
(every 33rd at 1 kHz / 30 Hz) and the delivery ticks (capture + latency). The latency is
either configured or, with ``latency_s=None``, the estimator's measured wall time for each
frame, capped one tick short of the next capture (an "overrun" is counted when the cap
binds).

The runner never passes true angles to the camera: a simulated camera reads the state of the
plant it is attached to (:class:`~endoservo.experiments.sensors.SimulatedCamera`), as a
real camera looks at the real instrument. Measurement sources
(:mod:`endoservo.experiments.sensors`) are structural protocols, so a USB endoscope and a
trained estimator plug in the same way as test doubles. When a camera and an estimator are given to
a run whose compensator does not use them (none, model-ff, encoder PIDs), they still run on
the vision schedule, for the record only (θ̂ and estimation RMSE), unless
``observe_vision=False``.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from endoservo.control import (
    AdaptiveFeedForwardConfig,
    AdaptiveFeedForwardPID,
    Compensator,
    FeedForwardConfig,
    JointLimits,
    ModelFeedForward,
    MultiRateSchedule,
    NoCompensation,
    ObserverConfig,
    ObserverPID,
    PIDConfig,
    VisionPID,
    fit_backlash,
    make_schedule,
)
from endoservo.errors import EndoservoError, check_choice, check_fields, check_int, check_range
from endoservo.experiments.metrics import (
    check_evaluated_mask,
    hysteresis_size_deg,
    loop_width_deg,
    rmse_deg,
)
from endoservo.experiments.sensors import (
    Camera,
    EncoderSensor,
    Measurement,
    MeasurementSource,
    PoseEstimator,
    VisionSensor,
)
from endoservo.experiments.trajectories import SineTrajectory, reference_sine
from endoservo.io import read_json
from endoservo.kinematics import KinematicsConfig, joint_from_motors_deg
from endoservo.plant.config import PlantConfig
from endoservo.plant.tsm import Plant, PlantReading, TendonSheathPlant

FloatArray = NDArray[np.float64]

#: Compensators a run can use (see :func:`build_compensator`), in Table II's row order: the
#: paper's two, the bounds and the classical baseline, then ours beyond the paper.
COMPENSATORS = (
    "none",
    "vision-pid",
    "encoder-pid-30hz",
    "encoder-pid-1khz",
    "model-ff",
    "vision-pid-ff",
    "vision-observer-pid",
)
#: Compensators that measure the vision estimate / the encoder.
VISION_COMPENSATORS = ("vision-pid", "vision-pid-ff", "vision-observer-pid")
ENCODER_COMPENSATORS = ("encoder-pid-30hz", "encoder-pid-1khz")
#: Gains of the encoder-pid-1khz bound: a grid search on the ``paper`` plant (reference
#: sine, bends 0/90/180/270, exact encoder at 1 kHz) over Kp ∈ {3, 10, 20}, Ki ∈ {20, 40,
#: 100}/s and limit ∈ {20, 25}°, minimising the worst hysteresis size. With them the bound
#: leaves 1.4-4.7° everywhere but θ2 at 270° (10.5°), against 3.2-15.4° with the 30 Hz gains.
ENCODER_1KHZ_PID = PIDConfig(kp=(10.0, 10.0), ki=(40.0, 40.0), limit_deg=(25.0, 25.0))
#: Gains of vision-observer-pid's 1 kHz PID: the encoder-pid-1khz bound's, with vision-pid's
#: ±15° clamp on f (its feed-forward adds up to ε̂; the total is clamped to ±40°). With the
#: bound's 20-25° clamp the feed-forward overshoots: θ1 at 270° keeps 13-15° (the true angle
#: plus white noise in place of vision, two seeds), against 6.6-7.6° with 15°.
OBSERVER_PID = PIDConfig(kp=(10.0, 10.0), ki=(40.0, 40.0), limit_deg=(15.0, 15.0))


@dataclass(frozen=True, kw_only=True)
class ClosedLoopConfig:
    """One closed-loop trial (saved with every run).

    Attributes
    ----------
    compensator
        One of :data:`COMPENSATORS`.
    pid
        Gains of vision-pid (and of encoder-pid-30hz when ``encoder_pid`` is None).
    encoder_pid
        Gains of encoder-pid-30hz; ``None``: ``pid`` (it runs at the vision rate, as
        vision-pid does, so the same gains suit it).
    encoder_pid_1khz
        Gains of encoder-pid-1khz; default :data:`ENCODER_1KHZ_PID`. A bound must be tuned
        for its own rate: the 30 Hz gains leave most of what a 1 kHz loop can do unused.
    feedforward
        Identification and smoothing of model-ff.
    adaptive_ff
        The online-identified feed-forward of vision-pid-ff (beyond the paper), which uses
        ``pid`` for its PID part.
    observer, observer_pid
        The 1 kHz backlash observer of vision-observer-pid (beyond the paper) and the
        gains of the PID it feeds at the control rate; default :data:`OBSERVER_PID`.
    control_rate_hz, vision_rate_hz
        Rates (Hz); the control rate must match the plant's dt.
    latency_s
        Capture-to-estimate latency of vision-pid (s); ``None``: the measured wall time of
        each estimate. The encoder PIDs have none.
    observe_vision
        Run a given camera + estimator for the record when the compensator ignores them.
    frame_drop_probability
        Fault injection: each frame is lost with this probability (seeded by ``seed``).
    seed
        Seeds the fault injection.
    progress_every_ticks
        How often ``progress`` is called.
    """

    compensator: str = "vision-pid"
    pid: PIDConfig = field(default_factory=PIDConfig)
    encoder_pid: PIDConfig | None = None
    encoder_pid_1khz: PIDConfig = field(default_factory=lambda: ENCODER_1KHZ_PID)
    feedforward: FeedForwardConfig = field(default_factory=FeedForwardConfig)
    adaptive_ff: AdaptiveFeedForwardConfig = field(default_factory=AdaptiveFeedForwardConfig)
    observer: ObserverConfig = field(default_factory=ObserverConfig)
    observer_pid: PIDConfig = field(default_factory=lambda: OBSERVER_PID)
    control_rate_hz: float = 1000.0
    vision_rate_hz: float = 30.0
    latency_s: float | None = 0.010
    observe_vision: bool = True
    frame_drop_probability: float = 0.0
    seed: int = 0
    progress_every_ticks: int = 1000

    def __post_init__(self) -> None:
        check_choice("compensator", self.compensator, COMPENSATORS)
        if not isinstance(self.pid, PIDConfig):
            raise EndoservoError(f"pid={self.pid!r} is not a PIDConfig")
        if self.encoder_pid is not None and not isinstance(self.encoder_pid, PIDConfig):
            raise EndoservoError(f"encoder_pid={self.encoder_pid!r} is not a PIDConfig")
        if not isinstance(self.encoder_pid_1khz, PIDConfig):
            raise EndoservoError(f"encoder_pid_1khz={self.encoder_pid_1khz!r} is not a PIDConfig")
        if not isinstance(self.feedforward, FeedForwardConfig):
            raise EndoservoError(f"feedforward={self.feedforward!r} is not a FeedForwardConfig")
        if not isinstance(self.adaptive_ff, AdaptiveFeedForwardConfig):
            raise EndoservoError(
                f"adaptive_ff={self.adaptive_ff!r} is not an AdaptiveFeedForwardConfig"
            )
        if not isinstance(self.observer, ObserverConfig):
            raise EndoservoError(f"observer={self.observer!r} is not an ObserverConfig")
        if not isinstance(self.observer_pid, PIDConfig):
            raise EndoservoError(f"observer_pid={self.observer_pid!r} is not a PIDConfig")
        if not isinstance(self.observe_vision, bool):
            raise EndoservoError(
                f"observe_vision={self.observe_vision!r} is not a bool; valid: true or false"
            )
        self.schedule()  # validates the rates and the latency
        self.vision_schedule()  # the camera's, which every trial runs (encoder ones too)
        check_range("frame_drop_probability", self.frame_drop_probability, 0.0, 1.0)
        check_int("seed", self.seed, 0)
        check_int("progress_every_ticks", self.progress_every_ticks, 1)

    def _fixed_latency_s(self) -> float:
        """The configured latency (s), 0 for a measured one. Not ``latency_s or 0.0``,
        which would read ``False`` as 0 before :func:`make_schedule` could refuse it."""
        return 0.0 if self.latency_s is None else self.latency_s

    def schedule(self) -> MultiRateSchedule:
        """The schedule of the compensator's measurements (vision schedule if it has none)."""
        c, v = self.control_rate_hz, self.vision_rate_hz
        if self.compensator == "encoder-pid-1khz":
            return make_schedule(c, c, 0.0)
        if self.compensator == "encoder-pid-30hz":
            return make_schedule(c, v, 0.0)
        return make_schedule(c, v, self._fixed_latency_s())

    def feedback_pid(self) -> PIDConfig | None:
        """The gains (and the limit on f) of the compensator; ``None`` for none / model-ff."""
        name = self.compensator
        if name == "vision-observer-pid":
            return self.observer_pid
        if name in VISION_COMPENSATORS:
            return self.pid
        if name == "encoder-pid-1khz":
            return self.encoder_pid_1khz
        if name == "encoder-pid-30hz":
            return self.encoder_pid or self.pid
        return None

    def vision_schedule(self) -> MultiRateSchedule:
        """The camera's schedule (with the configured latency)."""
        return make_schedule(self.control_rate_hz, self.vision_rate_hz, self._fixed_latency_s())

    def check_control_rate(self, dt_s: float) -> None:
        """Raise unless the control rate is the plant's, ``1 / dt_s``."""
        if abs(dt_s * self.control_rate_hz - 1.0) > 1e-6:
            raise EndoservoError(
                f"control_rate_hz={self.control_rate_hz:g} does not match the plant's "
                f"dt_s={dt_s:g} s; valid: control_rate_hz = 1/dt_s"
            )

    def check_plant(self, n_joints: int, dt_s: float) -> None:
        """:meth:`check_joints` and :meth:`check_control_rate` for a plant, at once."""
        self.check_joints(n_joints)
        self.check_control_rate(dt_s)

    def check_joints(self, n_joints: int) -> None:
        """Raise unless every set of gains and of joint limits is for ``n_joints`` joints.

        A trial checks the gains it uses when it starts; this checks them all at once, so
        that a command can reject a bad loop config before any work.
        """
        counts = {
            name: pid.n_joints
            for name in ("pid", "encoder_pid", "encoder_pid_1khz", "observer_pid")
            if (pid := getattr(self, name)) is not None
        }
        if self.feedforward.joint_limits is not None:
            counts["feedforward.joint_limits"] = self.feedforward.joint_limits.n_joints
        for name, count in counts.items():
            if count != n_joints:
                raise EndoservoError(
                    f"{name} is set for {count} joint(s) but the plant has {n_joints}; "
                    "valid: one value per joint"
                )


#: The nested configs of :class:`ClosedLoopConfig` a loop-config file may set in part.
_NESTED_CONFIGS: dict[str, type] = {
    "pid": PIDConfig,
    "encoder_pid": PIDConfig,
    "encoder_pid_1khz": PIDConfig,
    "feedforward": FeedForwardConfig,
    "adaptive_ff": AdaptiveFeedForwardConfig,
    "observer": ObserverConfig,
    "observer_pid": PIDConfig,
}


def _config_from_dict(cls: type, data: object, key_path: str, base: Any) -> Any:
    """``base`` with the keys of the JSON object ``data`` replaced (lists become tuples).

    ``key_path`` is where ``data`` sits in the file (``"pid.joint_limits"``; ``""`` at the
    top), for the messages.
    """
    values: dict[str, Any] = {}
    for key, value in check_fields(key_path or "the loop config", data, cls).items():
        sub = f"{key_path}.{key}" if key_path else key
        if value is not None and key == "joint_limits":
            value = _config_from_dict(JointLimits, value, sub, JointLimits())
        elif value is not None and cls is ClosedLoopConfig and key in _NESTED_CONFIGS:
            nested = _NESTED_CONFIGS[key]
            value = _config_from_dict(nested, value, sub, getattr(base, key) or nested())
        elif isinstance(value, list):
            value = tuple(value)
        values[key] = value
    try:
        return dataclasses.replace(base, **values)
    except EndoservoError as exc:
        if not key_path:
            raise
        raise EndoservoError(f"{key_path}: {exc}") from None


def closed_loop_config_from_dict(data: dict[str, Any]) -> ClosedLoopConfig:
    """A :class:`ClosedLoopConfig` from a JSON object, over the defaults.

    The object has the shape :func:`dataclasses.asdict` gives (what ``endoservo run``
    saves as ``closed_loop`` in its ``config.json``), but every key is optional: an absent
    key keeps its default, and a nested object (``pid``, ``encoder_pid``,
    ``encoder_pid_1khz``, ``feedforward``, ``joint_limits``) sets only the keys it holds,
    over that field's default (over :class:`~endoservo.control.PIDConfig`'s defaults for
    ``encoder_pid``, whose default is None). So ``{"pid": {"limit_deg": [15, 25]}}`` is
    the default loop with θ2's correction limited to ±25°.

    Raises
    ------
    EndoservoError
        For an unknown key (naming it, where it is and the valid keys) or an invalid
        value (the validators' message, prefixed with where it is).
    """
    return _config_from_dict(ClosedLoopConfig, data, "", ClosedLoopConfig())


def load_loop_config(path: str | Path) -> ClosedLoopConfig:
    """Read a loop-config JSON file (:func:`closed_loop_config_from_dict`).

    ``path`` may also be a run's ``config.json``: its ``closed_loop`` section is used.

    Raises
    ------
    EndoservoError
        If the file is missing or not a JSON object, or for any error of
        :func:`closed_loop_config_from_dict`, prefixed with the path.
    """
    data = read_json(path, "loop config", "expected a loop-config JSON file")
    try:
        if "closed_loop" in data:
            return _config_from_dict(
                ClosedLoopConfig, data["closed_loop"], "closed_loop", ClosedLoopConfig()
            )
        return closed_loop_config_from_dict(data)
    except EndoservoError as exc:
        raise EndoservoError(f"{path}: {exc}") from None


def identify_feedforward(
    plant_config: PlantConfig,
    config: FeedForwardConfig | None = None,
    trajectory: SineTrajectory | None = None,
) -> ModelFeedForward:
    """Identify model-ff's backlash open loop on the physics plant and return its inverse.

    The classical approach: a fresh :class:`~endoservo.plant.tsm.TendonSheathPlant` at
    ``config.identification_bend_deg`` (0° by default) runs the identification sine open
    loop, and :func:`~endoservo.control.fit_backlash` fits its commands and the joint
    encoder's readings (what a bench measures; not the true angle), without the first
    period, with the output velocity over ``config.velocity_window_s``.

    Parameters
    ----------
    plant_config
        The instrument.
    config
        Identification settings; default :class:`~endoservo.control.FeedForwardConfig`.
    trajectory
        Identification trajectory; default the reference sine with
        ``config.identification_periods`` periods.
    """
    cfg = config or FeedForwardConfig()
    traj = trajectory or reference_sine(plant_config.n_joints, cfg.identification_periods)
    t, theta_d = traj.sample(plant_config.dt_s)
    plant = TendonSheathPlant(plant_config, cfg.identification_bend_deg)
    run = plant.simulate(theta_d)
    model = fit_backlash(
        theta_d,
        run.encoder_deg,
        plant_config.dt_s,
        mask=t > traj.period_s,
        moving_threshold_deg_s=cfg.moving_threshold_deg_s,
        velocity_window_s=cfg.velocity_window_s,
    )
    return ModelFeedForward(model, plant_config.dt_s, cfg)


#: Joints of every closed loop the commands and jobs run (θ1, θ2).
LOOP_JOINTS = 2


def checked_loop_config(
    path: str | Path | None, n_joints: int, dt_s: float, *, name: str = "loop_config"
) -> ClosedLoopConfig:
    """The closed-loop settings of the file ``path`` (the defaults without one), checked
    against the plant's ``n_joints`` and time step ``dt_s`` (s) before any work. An error
    names the file as the parameter ``name`` (the commands pass ``--loop-config``).

    The command, not the file, chooses the compensator, the seed and ``observe_vision``:
    they are reset to their defaults here, so a file copied from a run's ``config.json``
    does not change what the command runs (nor the run's cache key).
    """
    if n_joints != LOOP_JOINTS:
        raise EndoservoError(
            f"the plant profile has n_joints={n_joints}; valid: {LOOP_JOINTS} (the closed "
            "loop's masters, estimator and Eq. 5-6 are for θ1 and θ2)"
        )
    default = ClosedLoopConfig()
    if path is None:
        config = default
    else:
        config = dataclasses.replace(
            load_loop_config(path),
            compensator=default.compensator,
            seed=default.seed,
            observe_vision=default.observe_vision,
        )
    try:
        config.check_plant(n_joints, dt_s)
    except EndoservoError as exc:
        where = f"{name}={path}" if path is not None else "the default loop config"
        raise EndoservoError(f"{where}: {exc}") from None
    return config


def motor_joint_angles(
    motor_deg: FloatArray, kinematics: KinematicsConfig | None
) -> FloatArray | None:
    """The joint angles (J,), deg, that motor positions (J, 2), deg, mean under ideal
    transmission (Eq. 5-6 inverted); ``None`` without kinematics, for non-finite
    positions (a plant without motors reports NaN) or where no joint angle matches."""
    if kinematics is None or not np.isfinite(motor_deg).all():
        return None
    try:
        return joint_from_motors_deg(motor_deg[:, 0], motor_deg[:, 1], kinematics)
    except EndoservoError:
        return None


def build_compensator(
    config: ClosedLoopConfig, n_joints: int, *, plant_config: Any = None
) -> Compensator:
    """The compensator that ``config.compensator`` names.

    Parameters
    ----------
    config
        The trial's configuration.
    n_joints
        Number of joints of the plant.
    plant_config
        The :class:`~endoservo.plant.config.PlantConfig` model-ff is identified on (at
        ``config.feedforward.identification_bend_deg``); required for model-ff only.
    """
    name = config.compensator
    if name == "none":
        lim = config.pid.command_limits() if config.pid.n_joints == n_joints else None
        return NoCompensation(n_joints, lim)
    if name == "model-ff":
        if plant_config is None:
            raise EndoservoError("compensator='model-ff' needs plant_config to identify its model")
        return identify_feedforward(plant_config, config.feedforward)
    pid = config.feedback_pid()
    if pid is None:  # pragma: no cover - COMPENSATORS and feedback_pid() disagree
        raise EndoservoError(f"compensator={name!r} has no gains")
    if pid.n_joints != n_joints:
        raise EndoservoError(
            f"the PID gains have {pid.n_joints} joints but the plant has {n_joints}; "
            "valid: one gain per joint"
        )
    if name == "vision-pid-ff":
        return AdaptiveFeedForwardPID(pid, config.schedule(), config.adaptive_ff)
    if name == "vision-observer-pid":
        return ObserverPID(pid, config.schedule(), config.observer)
    return VisionPID(pid, config.schedule())


@dataclass(frozen=True)
class ClosedLoopResult:
    """A closed-loop trial: time series (T ticks, J joints) and per-frame records (F frames).

    Attributes
    ----------
    config, schedule
        The trial's configuration and the compensator's measurement schedule.
    measurement
        ``"vision"``, ``"encoder"`` or ``"none"``: what fed the compensator.
    t_s
        Tick times (T,), s.
    theta_d_deg, theta_c_deg, theta_deg
        Desired, commanded and true joint angles (T, J), deg.
    correction_deg
        The correction f applied at each tick (T, J), deg: the compensator's own f for
        the feedback ones (the PIDs, and f + ε̂·σ for ``vision-pid-ff``), before the joint
        clamp; θ_c − θ_d after the joint clamp for ``none`` and ``model-ff``.
    motor_deg
        Motor positions (T, J, 2), deg.
    theta_hat_deg
        Vision estimates at their capture ticks (T, J), deg; NaN elsewhere and when lost.
    capture_ticks, delivery_ticks
        Per vision frame (F,): when it was captured and when its estimate was delivered.
    confidence, applied, dropped
        Per vision frame (F,): confidence (NaN if lost), whether the compensator accepted
        it, whether the frame was lost.
    capture_ms, estimate_ms, estimator_ms
        Per vision frame (F,): wall times of capture and estimate measured by the runner,
        and the estimator's own report (NaN if none), ms.
    distance_ratio
        Per vision frame (F, J): each joint's match-distance ratio
        (:attr:`~endoservo.experiments.sensors.Measurement.distance_ratio`); NaN when the
        frame was lost or the estimator reports none.
    updates_accepted, updates_rejected
        Measurements the compensator accepted / rejected (all sources).
    overruns
        Frames whose measured latency had to be capped (``latency_s=None`` only).
    wall_s
        Wall time of the loop, s.
    """

    config: ClosedLoopConfig
    schedule: MultiRateSchedule
    measurement: str
    t_s: FloatArray
    theta_d_deg: FloatArray
    theta_c_deg: FloatArray
    theta_deg: FloatArray
    correction_deg: FloatArray
    motor_deg: FloatArray
    theta_hat_deg: FloatArray
    capture_ticks: NDArray[np.int64]
    delivery_ticks: NDArray[np.int64]
    confidence: FloatArray
    applied: NDArray[np.bool_]
    dropped: NDArray[np.bool_]
    capture_ms: FloatArray
    estimate_ms: FloatArray
    estimator_ms: FloatArray
    distance_ratio: FloatArray
    updates_accepted: int
    updates_rejected: int
    overruns: int
    wall_s: float

    @property
    def realtime_factor(self) -> float:
        """Simulated time per wall time (> 1: faster than real time)."""
        return float(len(self.t_s) * self.schedule.dt_s / max(self.wall_s, 1e-12))

    def columns(self, motors: bool = False) -> dict[str, FloatArray]:
        """The time series as named 1-D columns (for a CSV), one per joint and quantity;
        with ``motors``, also both motors' positions of each joint (``motor1a_deg``, ...)."""
        out: dict[str, FloatArray] = {"t_s": self.t_s}
        for j in range(self.theta_d_deg.shape[1]):
            n = j + 1
            out[f"theta{n}_d_deg"] = self.theta_d_deg[:, j]
            out[f"theta{n}_c_deg"] = self.theta_c_deg[:, j]
            out[f"theta{n}_deg"] = self.theta_deg[:, j]
            out[f"theta{n}_hat_deg"] = self.theta_hat_deg[:, j]
            out[f"f{n}_deg"] = self.correction_deg[:, j]
        if motors:
            for j in range(self.motor_deg.shape[1]):
                out[f"motor{j + 1}a_deg"] = self.motor_deg[:, j, 0]
                out[f"motor{j + 1}b_deg"] = self.motor_deg[:, j, 1]
        return out


def check_trajectory(trajectory: Any, plant: Plant) -> tuple[FloatArray, FloatArray]:
    """Validate a trajectory for ``plant``: ``(t_s (T,), theta_d_deg (T, J))``, finite,
    within ±90° and sampled at the plant's dt (a :class:`SineTrajectory` is sampled)."""
    if isinstance(trajectory, SineTrajectory):
        trajectory = trajectory.sample(plant.dt_s)
    try:
        t_s, theta_d = trajectory
    except (TypeError, ValueError):
        raise EndoservoError(
            "trajectory must be a SineTrajectory or a pair (t_s (T,), theta_d_deg (T, J))"
        ) from None
    t = np.asarray(t_s, dtype=np.float64)
    d = np.ascontiguousarray(theta_d, dtype=np.float64)
    n = plant.n_joints
    if d.ndim != 2 or d.shape[1] != n or t.shape != (d.shape[0],) or d.shape[0] == 0:
        raise EndoservoError(
            f"trajectory has t_s {t.shape} and theta_d_deg {d.shape}; expected (T,) and "
            f"(T, {n}) with T > 0"
        )
    if not (np.isfinite(d).all() and np.isfinite(t).all()):
        raise EndoservoError("trajectory contains NaN or infinity; valid: finite values")
    if np.abs(d).max() > 90.0:
        raise EndoservoError(f"theta_d_deg reaches {np.abs(d).max():g}; valid: -90 to 90 deg")
    # every step within 0.1 % of a tick: a tolerance that grew with t[-1] instead let a
    # trajectory sampled at 2 ms pass for a 1 ms plant once it was over 1000 s long
    if len(t) > 1 and np.max(np.abs(np.diff(t) - plant.dt_s)) > 1e-3 * plant.dt_s:
        raise EndoservoError(
            f"trajectory t_s is not sampled at the plant's dt_s={plant.dt_s:g} s; resample it"
        )
    return t, d


def run_closed_loop(
    plant: Plant,
    trajectory: Any,
    config: ClosedLoopConfig,
    *,
    compensator: Compensator | None = None,
    camera: Camera | None = None,
    estimator: PoseEstimator | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> ClosedLoopResult:
    """Run one closed-loop trial from rest (the plant and the compensator are reset).

    Parameters
    ----------
    plant
        Any :class:`~endoservo.plant.tsm.Plant`; its ``dt_s`` must be 1/control rate.
    trajectory
        A :class:`SineTrajectory`, or ``(t_s (T,), theta_d_deg (T, J))`` at the plant's dt.
    config
        The trial: which compensator, its gains, the rates and the latency.
    compensator
        Use this compensator instead of building the one ``config`` names (e.g. a model-ff
        identified once for several bends).
    camera, estimator
        The vision pipeline; required for vision-pid, optional (observe only) otherwise.
    progress
        Called as ``progress(ticks_done, ticks_total)`` about every
        ``progress_every_ticks`` (at the end of the segment that passes each multiple) and
        at the end.

    Returns
    -------
    ClosedLoopResult
    """
    t_s, theta_d = check_trajectory(trajectory, plant)
    n_ticks, n_j = theta_d.shape
    schedule = config.schedule()
    config.check_control_rate(plant.dt_s)
    has_vision = camera is not None and estimator is not None
    name = config.compensator
    if name in VISION_COMPENSATORS and not has_vision:
        raise EndoservoError(f"compensator={name!r} needs a camera and an estimator")
    comp = compensator or build_compensator(
        config, n_j, plant_config=getattr(plant, "config", None)
    )
    if comp.n_joints != n_j:
        raise EndoservoError(f"compensator has {comp.n_joints} joints; the plant has {n_j}")
    sense = comp.sense if getattr(comp, "wants_motor_positions", False) else None  # type: ignore[attr-defined]
    note = (
        comp.note_distance_ratio  # type: ignore[attr-defined]
        if getattr(comp, "wants_distance_ratios", False)
        else None
    )
    kinematics = getattr(getattr(plant, "config", None), "kinematics", None)
    vision = VisionSensor(camera, estimator, n_j) if has_vision else None  # type: ignore[arg-type]
    ctrl: MeasurementSource | None = None
    measurement = "none"
    if name in VISION_COMPENSATORS:
        ctrl, measurement = vision, "vision"
    elif name in ENCODER_COMPENSATORS:
        ctrl, measurement = EncoderSensor(), "encoder"
    recorder = (
        vision if (vision is not None and ctrl is not vision and config.observe_vision) else None
    )
    vis_sched = schedule if ctrl is vision else config.vision_schedule()
    measured_latency = config.latency_s is None

    theta_c = np.zeros((n_ticks, n_j))
    theta = np.zeros((n_ticks, n_j))
    corr = np.zeros((n_ticks, n_j))
    motor = np.zeros((n_ticks, n_j, 2))
    theta_hat = np.full((n_ticks, n_j), np.nan)
    frames: list[tuple[int, int, float, bool, bool, float, float, float]] = []
    ratios: list[FloatArray] = []  # per frame, beside ``frames``
    no_ratio = np.full(n_j, np.nan)
    n_vis = len(vis_sched.capture_ticks(n_ticks)) if vision is not None else 0
    rng = np.random.default_rng(config.seed)
    drops = rng.random(n_vis) < config.frame_drop_probability

    plant.reset()
    comp.reset()
    step, simulate = plant.step, plant.simulate
    dt_s = plant.dt_s
    command = comp.command
    update = comp.update
    f_view = comp.correction_deg
    ctrl_period = schedule.period_ticks
    next_ctrl = 0 if ctrl is not None else n_ticks
    vis_period = vis_sched.period_ticks
    next_obs = 0 if recorder is not None else n_ticks
    frame_index = 0
    pending_tick, pending, pending_capture = -1, None, -1
    accepted = rejected = overruns = 0
    every = config.progress_every_ticks
    t_start = time.perf_counter()

    def vision_frame(k: int, reading: PlantReading) -> tuple[Measurement, int]:
        nonlocal frame_index, overruns
        if drops[frame_index]:
            m = Measurement(None, 0.0)
        else:
            m = vision.measure(frame_index, reading)  # type: ignore[union-attr]
        lat = vis_sched.latency_ticks
        if measured_latency:
            lat = vis_sched.latency_ticks_for(m.estimate_ms * 1e-3)
            if m.estimate_ms * 1e-3 * vis_sched.control_rate_hz > vis_sched.period_ticks - 1:
                overruns += 1
        if m.theta_deg is not None:
            theta_hat[k] = m.theta_deg
        conf = m.confidence if m.theta_deg is not None else float("nan")
        frames.append((k, k + lat, conf, False, m.theta_deg is None, m.capture_ms,
                       m.estimate_ms, m.estimator_ms))  # fmt: skip
        ratios.append(no_ratio if m.distance_ratio is None else m.distance_ratio)
        frame_index += 1
        return m, lat

    k = 0
    while k < n_ticks:
        # The segment runs to the next tick at which something is measured or delivered.
        # Until then f is held, so the commands do not depend on the plant: they are all
        # computed first and the plant runs them in one call (Plant.simulate continues
        # from the current state), which saves the per-step overhead of the Python API.
        end = min(next_ctrl, next_obs, pending_tick if pending_tick >= 0 else n_ticks,
                  n_ticks - 1)  # fmt: skip
        if sense is not None:  # the next command reads this step's motor positions
            end = k
        for i in range(k, end + 1):
            command(i, theta_d[i], theta_c[i])
            corr[i] = f_view
        if end == k:
            reading = step(theta_c[k])
            theta[k] = reading.theta_deg
            motor[k] = reading.motor_deg
        else:
            run = simulate(theta_c[k : end + 1])
            theta[k : end + 1] = run.theta_deg
            motor[k : end + 1] = run.motor_deg
            reading = PlantReading(
                theta_deg=run.theta_deg[-1],
                encoder_deg=run.encoder_deg[-1],
                theta_vel_deg_s=(run.theta_deg[-1] - run.theta_deg[-2]) / dt_s,
                motor_deg=run.motor_deg[-1],
            )
        start, k = k, end
        if sense is not None:
            sense(k, motor_joint_angles(reading.motor_deg, kinematics))
        if k == next_ctrl:
            next_ctrl += ctrl_period
            if ctrl is vision:
                m, lat = vision_frame(k, reading)
            else:
                m, lat = ctrl.measure(k, reading), 0  # type: ignore[union-attr]
            if lat == 0:
                if note is not None:
                    note(m.distance_ratio)
                ok = update(k, theta_d[k], m.theta_deg, m.confidence)
                accepted += ok
                rejected += not ok
                if ctrl is vision and ok:
                    frames[-1] = (*frames[-1][:3], True, *frames[-1][4:])
            else:
                pending_tick, pending, pending_capture = k + lat, m, k
        if k == pending_tick:
            if note is not None:
                note(pending.distance_ratio)  # type: ignore[union-attr]
            ok = update(k, theta_d[k], pending.theta_deg, pending.confidence,  # type: ignore[union-attr]
                        captured_tick=pending_capture)  # fmt: skip
            accepted += ok
            rejected += not ok
            if ok:
                frames[-1] = (*frames[-1][:3], True, *frames[-1][4:])
            pending_tick, pending, pending_capture = -1, None, -1
        if k == next_obs:
            next_obs += vis_period
            vision_frame(k, reading)
        k += 1
        if progress is not None and (k // every > start // every or k == n_ticks):
            progress(k, n_ticks)
    wall = time.perf_counter() - t_start

    rec = list(zip(*frames, strict=True)) if frames else [()] * 8
    arrays = {
        "capture_ticks": np.array(rec[0], dtype=np.int64),
        "delivery_ticks": np.array(rec[1], dtype=np.int64),
        "confidence": np.array(rec[2], dtype=np.float64),
        "applied": np.array(rec[3], dtype=bool),
        "dropped": np.array(rec[4], dtype=bool),
        "capture_ms": np.array(rec[5], dtype=np.float64),
        "estimate_ms": np.array(rec[6], dtype=np.float64),
        "estimator_ms": np.array(rec[7], dtype=np.float64),
        "distance_ratio": np.array(ratios, dtype=np.float64).reshape(len(ratios), n_j),
    }
    series = {"t_s": t_s, "theta_d_deg": theta_d, "theta_c_deg": theta_c, "theta_deg": theta,
              "correction_deg": corr, "motor_deg": motor, "theta_hat_deg": theta_hat}  # fmt: skip
    for a in (*series.values(), *arrays.values()):
        a.flags.writeable = False
    return ClosedLoopResult(
        config=config,
        schedule=schedule,
        measurement=measurement,
        **series,
        **arrays,
        updates_accepted=int(accepted),
        updates_rejected=int(rejected),
        overruns=int(overruns),
        wall_s=float(wall),
    )


def evaluation_mask(t_s: FloatArray, discard_s: float) -> NDArray[np.bool_]:
    """Samples after the first ``discard_s`` seconds (T,)."""
    return np.asarray(t_s) > check_range("discard_s", discard_s, 0.0, 1e6, " s")


def sine_evaluation_mask(t_s: FloatArray, trajectory: SineTrajectory) -> NDArray[np.bool_]:
    """Samples after the sine's first period (the blend-in), which the metrics discard."""
    return evaluation_mask(t_s, trajectory.period_s)


def _percentile(values: FloatArray, q: float) -> float | None:
    v = values[np.isfinite(values)]
    return float(np.percentile(v, q)) if v.size else None


def evaluated_latency_ms(result: ClosedLoopResult, evaluated_mask: NDArray[np.bool_]) -> FloatArray:
    """The estimate wall times (ms) of the frames captured at evaluated ticks, lost ones out."""
    m = check_evaluated_mask(evaluated_mask, result.t_s)
    ticks = result.capture_ticks
    if not ticks.size:
        return np.zeros(0)
    return result.estimate_ms[m[ticks] & ~result.dropped]


def closed_loop_metrics(
    result: ClosedLoopResult, evaluated_mask: NDArray[np.bool_]
) -> list[dict[str, Any]]:
    """One row per joint: the Table II metrics and more.

    Over the evaluated ticks: ``hysteresis_size_deg`` (max e − min e), ``rmse_deg``,
    ``loop_width_deg``, ``estimation_rmse_deg`` (RMS of θ̂ − θ at the evaluated camera
    instants; None without vision), ``latency_ms_p50`` / ``latency_ms_p99`` (estimate wall
    time of the evaluated frames; None without vision). Over the whole trial, the
    discarded lead-in included: ``max_abs_correction_deg`` (the safety figure: |f| must
    stay within its limit at every tick), ``frames``, ``frames_lost`` and
    ``updates_rejected``. Also ``compensator`` and ``joint`` (1-based).
    """
    m = check_evaluated_mask(evaluated_mask, result.t_s)
    ticks = result.capture_ticks
    in_eval = m[ticks] if ticks.size else np.zeros(0, bool)
    lat = evaluated_latency_ms(result, m)
    rows: list[dict[str, Any]] = []
    for j in range(result.theta_d_deg.shape[1]):
        d, a = result.theta_d_deg[:, j], result.theta_deg[:, j]
        hat = result.theta_hat_deg[ticks, j] if ticks.size else np.zeros(0)
        ok = in_eval & np.isfinite(hat)
        est_rmse = (
            float(np.sqrt(np.mean((hat[ok] - result.theta_deg[ticks[ok], j]) ** 2)))
            if ok.any()
            else None
        )
        rows.append({
            "compensator": result.config.compensator,
            "joint": j + 1,
            "hysteresis_size_deg": hysteresis_size_deg(d, a, m),
            "rmse_deg": rmse_deg(d, a, m),
            "loop_width_deg": loop_width_deg(d, a, m),
            "estimation_rmse_deg": est_rmse,
            "latency_ms_p50": _percentile(lat, 50.0),
            "latency_ms_p99": _percentile(lat, 99.0),
            "max_abs_correction_deg": float(np.abs(result.correction_deg[:, j]).max()),
            "frames": int(ticks.size),
            "frames_lost": int(result.dropped.sum()),
            "updates_rejected": result.updates_rejected,
        })  # fmt: skip
    return rows
