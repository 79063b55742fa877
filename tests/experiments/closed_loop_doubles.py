"""Test doubles of the vision pipeline: a blank camera and an oracle estimator.

The oracle reads the true joint state of the plant it is given, adds seeded Gaussian noise
and reports full confidence. It exists in tests only: the real estimator sees images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class BlankCamera:
    """A camera returning the same small black image every time (cheap)."""

    def __init__(self) -> None:
        self.image = np.zeros((8, 8, 3), np.uint8)
        self.frames: list[int] = []

    def capture(self, frame_index: int) -> np.ndarray:
        self.frames.append(frame_index)
        return self.image


@dataclass(frozen=True)
class OracleEstimate:
    theta1_deg: float
    theta2_deg: float
    confidence: float
    ms: float


class OracleEstimator:
    """True angle of ``plant`` (+ N(0, noise_deg²), seeded); NaN/low confidence on request.

    Parameters
    ----------
    plant
        Anything with ``theta_deg`` (J,), deg.
    noise_deg
        Standard deviation of the added noise, deg.
    seed
        Seeds the noise.
    lost_every
        Every ``lost_every``-th estimate (1-based) is NaN with confidence 0; 0 never.
    outlier_fraction
        Each estimate is, with this probability, replaced by a wild one: uniform in
        [−60°, 60°] per joint, at full confidence (a frame the estimator misreads).
    """

    def __init__(self, plant, noise_deg: float = 0.0, seed: int = 0, lost_every: int = 0,
                 outlier_fraction: float = 0.0):  # fmt: skip
        self.plant = plant
        self.noise_deg = noise_deg
        self.rng = np.random.default_rng(seed)
        self.outlier_rng = np.random.default_rng([seed, 1])
        self.lost_every = lost_every
        self.outlier_fraction = outlier_fraction
        self.calls = 0
        self.outliers = 0

    def estimate(self, frame: np.ndarray) -> OracleEstimate:
        self.calls += 1
        if self.lost_every and self.calls % self.lost_every == 0:
            return OracleEstimate(float("nan"), float("nan"), 0.0, 0.1)
        theta = np.zeros(2)
        t = np.asarray(self.plant.theta_deg)
        theta[: t.shape[0]] = t
        theta = theta + self.noise_deg * self.rng.standard_normal(2)
        if self.outlier_rng.random() < self.outlier_fraction:
            self.outliers += 1
            theta = self.outlier_rng.uniform(-60.0, 60.0, 2)
        return OracleEstimate(float(theta[0]), float(theta[1]), 1.0, 0.1)


class SlowEstimator(OracleEstimator):
    """The oracle, taking ``delay_s`` of wall time per estimate (for measured latency)."""

    def __init__(self, plant, delay_s: float) -> None:
        super().__init__(plant)
        self.delay_s = delay_s

    def estimate(self, frame: np.ndarray) -> OracleEstimate:
        import time

        t0 = time.perf_counter()
        while time.perf_counter() - t0 < self.delay_s:
            pass
        return super().estimate(frame)


class RecordingRenderer:
    """A renderer double: records the pose it is asked to draw, returns a blank frame."""

    @dataclass(frozen=True)
    class Frame:
        image: np.ndarray

    def __init__(self) -> None:
        self.calls: list[tuple[float, float, float, float, int]] = []

    def render(self, t1, t2, v1=0.0, v2=0.0, frame_index=0):
        self.calls.append((t1, t2, v1, v2, frame_index))
        return self.Frame(np.zeros((4, 4, 3), np.uint8))
