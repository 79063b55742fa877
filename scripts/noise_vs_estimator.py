"""What the pose estimator costs vision-pid, split into delay, white noise and the rest.

Table II's vision-pid leaves more hysteresis than ``encoder-pid-30hz`` (the same PID on the
exact joint angle at the camera's rate). This script runs vision-pid on the ``paper``
plant with the Table II trajectory, but measured by a *synthetic* estimator instead of
the camera and the networks: the true joint angle plus seeded white Gaussian noise, at
full confidence, with and without the 10 ms delivery latency. It prints θ1 / θ2's
hysteresis size per case, beside encoder-pid-30hz:

* delay alone (noise 0): what the 10 ms latency costs;
* white noise of ``--noise-deg`` (default 0.9°, the θ2 estimation RMSE of Table II's
  vision-pid trials), over ``--seeds`` seeds: what an estimator with the same RMS error
  but independent from frame to frame would cost.

What Table II's vision-pid leaves beyond the white-noise case comes from the structure of
the real estimator's error, which white noise does not model: its pose-dependent bias
(``scripts/pose_accuracy_map.py`` prints it per region) and the correlation of
consecutive frames' errors.

    .venv/bin/python scripts/noise_vs_estimator.py                 # about 10 s
    .venv/bin/python scripts/noise_vs_estimator.py --bend-deg 180 --noise-deg 1.5
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass

import numpy as np

from endoservo.cli.run import LOOP
from endoservo.experiments.closed_loop import (
    ClosedLoopConfig,
    closed_loop_metrics,
    run_closed_loop,
    sine_evaluation_mask,
)
from endoservo.experiments.trajectories import SineTrajectory
from endoservo.plant.profiles import load_profile
from endoservo.plant.tsm import TendonSheathPlant


class _NoImage:
    """A camera whose frames nobody looks at: the synthetic estimator reads the plant."""

    image = np.zeros((1, 1, 3), np.uint8)

    def capture(self, frame_index: int) -> np.ndarray:
        return self.image


@dataclass(frozen=True)
class _Estimate:
    theta1_deg: float
    theta2_deg: float
    confidence: float = 1.0
    ms: float = 0.0


class NoisyTruth:
    """The plant's true joint angles plus white Gaussian noise (deg), seeded."""

    def __init__(self, plant: TendonSheathPlant, noise_deg: float, seed: int) -> None:
        self.plant = plant
        self.noise_deg = noise_deg
        self.rng = np.random.default_rng(seed)

    def estimate(self, frame: np.ndarray) -> _Estimate:
        theta = np.asarray(self.plant.theta_deg, float)
        theta = theta + self.noise_deg * self.rng.standard_normal(theta.shape)
        return _Estimate(float(theta[0]), float(theta[1]))


def hysteresis_sizes(bend_deg: float, compensator: str, **kw: float) -> list[float]:
    """θ1 / θ2 hysteresis size (deg) of one trial on the Table II trajectory."""
    profile = load_profile("paper")
    trajectory = SineTrajectory(periods=LOOP["default"]["periods"])
    plant = TendonSheathPlant(profile.plant, bend_deg)
    config = dataclasses.replace(
        ClosedLoopConfig(), compensator=compensator, latency_s=kw.get("latency_s", 0.01)
    )
    vision = {}
    if compensator == "vision-pid":
        vision = {
            "camera": _NoImage(),
            "estimator": NoisyTruth(plant, kw["noise_deg"], int(kw["seed"])),
        }
    res = run_closed_loop(plant, trajectory, config, **vision)
    rows = closed_loop_metrics(res, sine_evaluation_mask(res.t_s, trajectory))
    return [r["hysteresis_size_deg"] for r in rows]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bend-deg", type=float, action="append", default=None)
    parser.add_argument("--noise-deg", type=float, default=0.9)
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args()

    def show(label: str, sizes: list[float]) -> None:
        print(f"  {label:<38} {sizes[0]:5.2f} / {sizes[1]:5.2f}")

    for bend in args.bend_deg or [0.0, 180.0]:
        print(f"bend {bend:g}°: hysteresis size θ1 / θ2, deg")
        show("encoder-pid-30hz (exact, no delay)", hysteresis_sizes(bend, "encoder-pid-30hz"))
        for latency_s in (0.0, 0.01):
            tag = f"{latency_s * 1e3:g} ms"
            show(f"vision-pid, noise 0, {tag}", hysteresis_sizes(
                bend, "vision-pid", noise_deg=0.0, seed=0, latency_s=latency_s))  # fmt: skip
            for seed in range(args.seeds):
                show(f"vision-pid, noise {args.noise_deg:g}°, {tag}, seed {seed}",
                     hysteresis_sizes(bend, "vision-pid", noise_deg=args.noise_deg,
                                      seed=seed, latency_s=latency_s))  # fmt: skip


if __name__ == "__main__":
    main()
