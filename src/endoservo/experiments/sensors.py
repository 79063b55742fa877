"""Measurement sources of the closed loop: the camera + pose estimator, and the encoder.

The runner (:mod:`endoservo.experiments.closed_loop`) asks a :class:`MeasurementSource`
for θ̂ after the plant step of each capture tick. :class:`VisionSensor` wraps any
:class:`Camera` and :class:`PoseEstimator` (structural protocols, so a USB endoscope and a
trained estimator plug in as test doubles do) and times both. :class:`EncoderSensor` is
the joint encoder, for the bounds only: an encoder cannot be used in surgery.
:class:`SimulatedCamera` is the bench's endoscope: it films the true state of the plant it
is attached to, never angles handed to it by the runner.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from endoservo.errors import EndoservoError, check_int, check_range
from endoservo.plant.tsm import PlantReading

FloatArray = NDArray[np.float64]

#: Joint speed passed to a renderer for motion blur is clipped to this (deg/s).
MAX_BLUR_SPEED_DEG_S = 1000.0

# Frame indices seed each endoscope frame's noise and exposure jitter, so frames that must
# see independent noise get disjoint index ranges: the database's renders from 0, each
# Table II trial a block of its own (see trial_frame_offset), the Fig. 7 evaluation from
# EVAL_FRAME_OFFSET.

#: First frame index of evaluation frames: their per-frame noise differs from the database's.
EVAL_FRAME_OFFSET = 1_000_000
#: Frame indices of trial k start at 2·(k + 1) times this (with the evaluation's block
#: skipped): fresh camera noise per trial, clear of the database's frames.
TRIAL_FRAME_STRIDE = 100_000


def trial_frame_offset(trial: int) -> int:
    """First camera frame index of closed-loop trial ``trial`` (an integer >= 0).

    Each trial owns a block of ``2 * TRIAL_FRAME_STRIDE`` frame indices, starting at
    ``2 * TRIAL_FRAME_STRIDE * (trial + 1)``. The block that holds the Fig. 7 evaluation's
    frames (from :data:`EVAL_FRAME_OFFSET`) is skipped, so no trial repeats the camera
    noise of an evaluation frame: trials 0-3 start at 200 000 to 800 000, trials 4, 5, ...
    at 1 200 000, 1 400 000, ...
    """
    k = check_int("trial", trial, 0)
    block = 2 * TRIAL_FRAME_STRIDE
    offset = block * (k + 1)
    return offset + block if offset >= EVAL_FRAME_OFFSET else offset


@runtime_checkable
class Camera(Protocol):
    """A camera: one image per call (uint8 (H, W, 3)), or ``None`` for a dropped frame."""

    def capture(self, frame_index: int) -> NDArray[np.uint8] | None:
        """Capture frame number ``frame_index`` (0, 1, 2, ...) of the run."""
        ...


@runtime_checkable
class PoseEstimator(Protocol):
    """Image → an object with ``theta1_deg``, ``theta2_deg``, ``confidence`` (and, if it
    has them, ``ms`` and ``distance_ratios``, as
    :class:`~endoservo.estimation.PoseEstimate` does)."""

    def estimate(self, frame: NDArray[np.uint8]) -> Any:
        """Estimate the joint angles (deg) seen in ``frame``."""
        ...


@dataclass(frozen=True)
class Measurement:
    """One measurement θ̂ handed to the compensator.

    Attributes
    ----------
    theta_deg
        (J,), deg, or ``None`` when the frame was lost.
    confidence
        The estimator's confidence (1 for an encoder).
    capture_ms, estimate_ms
        Wall time of the capture and of the estimate, ms (0 for an encoder).
    estimator_ms
        The time the estimator reported itself (its ``ms``), NaN if none.
    distance_ratio
        (J,) each joint's retrieval distance over the estimator's training median
        (:attr:`~endoservo.estimation.PoseEstimate.distance_ratios`), or ``None`` when
        the estimator reports none (and for an encoder).
    """

    theta_deg: FloatArray | None
    confidence: float
    capture_ms: float = 0.0
    estimate_ms: float = 0.0
    estimator_ms: float = float("nan")
    distance_ratio: FloatArray | None = None


class MeasurementSource(Protocol):
    """Where θ̂ comes from. ``reading`` is the plant's latest report; vision ignores it."""

    def measure(self, frame_index: int, reading: PlantReading) -> Measurement:
        """Measure after the plant step of a capture tick."""
        ...


class EncoderSensor:
    """The joint encoder as a measurement source (the paper's bounds; unusable in surgery)."""

    def measure(self, frame_index: int, reading: PlantReading) -> Measurement:
        """The encoder reading (quantised), confidence 1."""
        return Measurement(reading.encoder_deg, 1.0)


class VisionSensor:
    """Camera + pose estimator as a measurement source; it never looks at ``reading``.

    Parameters
    ----------
    camera, estimator
        See :class:`Camera` and :class:`PoseEstimator`.
    n_joints
        1 uses ``theta1_deg`` only; 2 uses both.
    """

    def __init__(self, camera: Camera, estimator: PoseEstimator, n_joints: int) -> None:
        self.camera = camera
        self.estimator = estimator
        self.n_joints = n_joints

    def measure(self, frame_index: int, reading: PlantReading) -> Measurement:
        """Capture a frame and estimate the pose; a lost frame gives None.

        A non-finite estimate is passed on as it is: the compensator rejects it (counted
        in ``updates_rejected``, not in the lost frames) and holds its last correction.
        """
        clock = time.perf_counter
        t0 = clock()
        image = self.camera.capture(frame_index)
        t1 = clock()
        if image is None:
            return Measurement(None, 0.0, (t1 - t0) * 1e3)
        est = self.estimator.estimate(image)
        t2 = clock()
        angles = np.array([est.theta1_deg, est.theta2_deg][: self.n_joints], dtype=np.float64)
        conf = float(est.confidence)
        own = float(getattr(est, "ms", float("nan")))
        ratios = getattr(est, "distance_ratios", None)
        ratio = None if ratios is None else np.array(ratios[: self.n_joints], dtype=np.float64)
        return Measurement(angles, conf, (t1 - t0) * 1e3, (t2 - t1) * 1e3, own, ratio)


class SimulatedCamera:
    """The endoscope camera of the simulated bench, looking at the plant it is attached to.

    Parameters
    ----------
    renderer
        An object with ``render(theta1_deg, theta2_deg, theta1_vel_deg_s, theta2_vel_deg_s,
        frame_index)`` returning a frame with ``.image`` (e.g.
        :class:`~endoservo.scene.EndoscopeRenderer`).
    plant
        The plant whose true state is filmed; it must expose ``theta_deg`` (J,), deg, as
        :class:`~endoservo.plant.tsm.TendonSheathPlant` does. Or pass ``joint_state``.
    joint_state
        A callable returning the true joint angles (J,), deg, instead of ``plant``.
    frame_period_s
        Time between captures (s), for the motion-blur velocity: the velocity is the
        difference of the angles at consecutive captures over this period (0 at the first).
    """

    def __init__(
        self,
        renderer: Any,
        plant: Any = None,
        *,
        joint_state: Callable[[], FloatArray] | None = None,
        frame_period_s: float = 1.0 / 30.0,
    ) -> None:
        if joint_state is None:
            if plant is None or not hasattr(plant, "theta_deg"):
                raise EndoservoError(
                    "SimulatedCamera needs a plant exposing theta_deg, or joint_state=callable"
                )
            joint_state = lambda: plant.theta_deg  # noqa: E731
        self.renderer = renderer
        self._state = joint_state
        self._period_s = check_range("frame_period_s", frame_period_s, 1e-4, 10.0, " s")
        self._prev: FloatArray | None = None
        self._prev_index = -1

    def capture(self, frame_index: int) -> NDArray[np.uint8]:
        """Render the instrument's current pose (velocity from the previous capture)."""
        theta = np.zeros(2)
        s = np.asarray(self._state(), dtype=np.float64)
        theta[: s.shape[0]] = s
        vel = np.zeros(2)
        if self._prev is not None and frame_index > self._prev_index:
            vel = (theta - self._prev) / ((frame_index - self._prev_index) * self._period_s)
        self._prev, self._prev_index = theta, frame_index
        clipped = np.clip(theta, -90.0, 90.0)
        vel = np.clip(vel, -MAX_BLUR_SPEED_DEG_S, MAX_BLUR_SPEED_DEG_S)
        frame = self.renderer.render(clipped[0], clipped[1], vel[0], vel[1], frame_index)
        return frame.image
