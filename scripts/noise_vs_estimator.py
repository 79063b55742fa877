"""What the pose estimator costs vision-pid, split into delay, white noise and the rest.

Table II's vision-pid leaves more hysteresis than ``encoder-pid-30hz`` (the same PID on the
joint encoder, 0.9° counts but no estimation error, at the camera's rate). This script
runs vision-pid on the ``paper`` plant with the Table II trajectory, but measured by a
*synthetic* estimator instead of the camera and the networks: the true joint angle plus
seeded white Gaussian noise, at full confidence, with and without the 10 ms delivery
latency. It prints θ1 / θ2's hysteresis size per case, beside encoder-pid-30hz:

* delay alone (noise 0): what the 10 ms latency costs;
* white noise of ``--noise-deg`` (θ1 and θ2; default 0.8° and 1.0°, the estimation
  RMSE of Table II's vision-pid trials; one value sets both), over ``--seeds`` seeds:
  what an estimator with the same RMS error but independent from frame to frame would
  cost.

What Table II's vision-pid leaves beyond the white-noise case comes from the structure of
the real estimator's error, which white noise does not model: its pose-dependent bias
(``scripts/pose_accuracy_map.py`` prints it per region) and the correlation of
consecutive frames' errors.

With ``--tune`` it instead repeats the grid search the default gains came from (K_p ×
K_i, both joints alike, 2 seeds, the worst hysteresis size over the four bends) with
white noise of θ1 0.8° / θ2 1.0° (the estimator's measured RMS) times each
``--noise-scale``, and prints the best pairs and the defaults' row at each scale.

With ``--heldout`` it checks the best pairs of that search against the defaults with the
*real* camera and estimator (the default preset's model) on trajectories no tuning or
table used: the teleoperation master of seeds 1 and 2 (the README quotes seed 0; repeat
``--heldout-seed N`` for others), at 0°, 90° and 180° (270° is the plant's limit for
every pair), printing the worst seed per bend and joint.

    .venv/bin/python scripts/noise_vs_estimator.py                 # about 10 s
    .venv/bin/python scripts/noise_vs_estimator.py --bend-deg 180 --noise-deg 0.9 1.5
    .venv/bin/python scripts/noise_vs_estimator.py --tune          # about 1.5 min
    .venv/bin/python scripts/noise_vs_estimator.py --heldout       # about 6 min
    .venv/bin/python scripts/noise_vs_estimator.py --heldout --heldout-seed 3 --heldout-seed 4
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from endoservo.control import PIDConfig
from endoservo.experiments.closed_loop import (
    ClosedLoopConfig,
    closed_loop_metrics,
    run_closed_loop,
    sine_evaluation_mask,
)
from endoservo.experiments.presets import LOOP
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
    """The plant's true joint angles plus white Gaussian noise (deg, per joint), seeded."""

    def __init__(
        self, plant: TendonSheathPlant, noise_deg: float | tuple[float, float], seed: int
    ) -> None:
        self.plant = plant
        self.noise_deg = np.asarray(noise_deg, float)
        self.rng = np.random.default_rng(seed)

    def estimate(self, frame: np.ndarray) -> _Estimate:
        theta = np.asarray(self.plant.theta_deg, float)
        theta = theta + self.noise_deg * self.rng.standard_normal(theta.shape)
        return _Estimate(float(theta[0]), float(theta[1]))


def hysteresis_sizes(
    bend_deg: float, compensator: str, pid: PIDConfig | None = None, **kw: object
) -> list[float]:
    """θ1 / θ2 hysteresis size (deg) of one trial on the Table II trajectory."""
    profile = load_profile("paper")
    trajectory = SineTrajectory(periods=LOOP["default"]["periods"])
    plant = TendonSheathPlant(profile.plant, bend_deg)
    config = dataclasses.replace(
        ClosedLoopConfig(),
        compensator=compensator,
        latency_s=kw.get("latency_s", 0.01),
        pid=pid or PIDConfig(),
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


#: The estimator's measured RMS error in the Table II trials (θ1, θ2), deg: θ1 0.75–0.81°,
#: θ2 0.95–1.01° over the vision-pid trials. (The default gains were searched with the
#: 0.55 / 0.9° of the networks trained before the X^b poses scattered in their count.)
ESTIMATOR_RMS_DEG = (0.8, 1.0)
BENDS_DEG = (0.0, 90.0, 180.0, 270.0)


def _gain_trial(args: tuple[float, float, float, int, float]) -> tuple[tuple, list[float]]:
    kp, ki, bend, seed, scale = args
    pid = dataclasses.replace(PIDConfig(), kp=(kp, kp), ki=(ki, ki))
    noise = tuple(scale * n for n in ESTIMATOR_RMS_DEG)
    return args, hysteresis_sizes(bend, "vision-pid", pid, noise_deg=noise, seed=seed)


def tune(scales: list[float]) -> None:
    """The default gains' grid search, at the estimator's noise times each scale."""
    kps, kis = (0.1, 0.3, 0.5, 0.8), (10.0, 16.0, 22.0, 30.0, 40.0)
    default = PIDConfig()
    for scale in scales:
        grid = list(itertools.product(kps, kis, BENDS_DEG, (0, 1), (scale,)))
        with ProcessPoolExecutor(2) as pool:
            sizes = dict(pool.map(_gain_trial, grid, chunksize=4))
        rows = []
        for kp, ki in itertools.product(kps, kis):
            per_bend = {
                b: np.max([sizes[(kp, ki, b, s, scale)] for s in (0, 1)], axis=0) for b in BENDS_DEG
            }
            worst = max(float(v.max()) for v in per_bend.values())
            below_270 = max(float(per_bend[b].max()) for b in BENDS_DEG[:3])
            rows.append((worst, below_270, kp, ki))
        noise = " / ".join(f"{scale * n:g}" for n in ESTIMATOR_RMS_DEG)
        print(f"noise θ1 / θ2 {noise}°: worst hysteresis size over the bends (and below 270°)")
        for worst, below, kp, ki in sorted(rows)[:5]:
            print(f"  Kp {kp:<4g} Ki {ki:<4g} /s   {worst:5.2f}  ({below:5.2f})")
        for worst, below, kp, ki in rows:
            if (kp, ki) == (default.kp[0], default.ki[0]):
                print(f"  defaults         {worst:5.2f}  ({below:5.2f})")


#: Gains the held-out check compares: the defaults, then the search's best at 1x noise.
HELDOUT_GAINS = ((0.3, 22.0), (0.8, 30.0), (0.5, 30.0), (0.3, 30.0))
_ESTIMATOR = None


def _load_estimator() -> None:
    global _ESTIMATOR
    from endoservo.jobs import load_estimator

    _ESTIMATOR, _ = load_estimator(None, "default")


def _heldout_trial(args: tuple[float, float, float, int]) -> tuple[tuple, list[float]]:
    from endoservo.experiments.closed_loop import evaluation_mask
    from endoservo.experiments.master import teleop_trajectory
    from endoservo.experiments.table2 import run_trial
    from endoservo.parallel import torch_threads

    kp, ki, bend, seed = args
    profile = load_profile("paper")
    trajectory = teleop_trajectory(35.0, profile.plant.dt_s, seed)
    pid = dataclasses.replace(PIDConfig(), kp=(kp, kp), ki=(ki, ki))
    config = dataclasses.replace(ClosedLoopConfig(), compensator="vision-pid", pid=pid, seed=seed)
    with torch_threads(1):
        # trial 10 + seed: camera noise that no Table II trial uses
        res = run_trial(
            profile.plant, bend, config, trajectory, estimator=_ESTIMATOR, trial=10 + seed
        )
    rows = closed_loop_metrics(res, evaluation_mask(res.t_s, min(5.0, 0.2 * res.t_s[-1])))
    return args, [r["hysteresis_size_deg"] for r in rows]


def heldout(seeds: tuple[int, ...] = (1, 2)) -> None:
    """The candidate gains with the real estimator on teleop masters no tuning used."""
    bends = BENDS_DEG[:3]
    grid = [(kp, ki, b, s) for kp, ki in HELDOUT_GAINS for b in bends for s in seeds]
    with ProcessPoolExecutor(2, initializer=_load_estimator) as pool:
        sizes = dict(pool.map(_heldout_trial, grid))
    names = ", ".join(str(s) for s in seeds)
    print(f"real estimator, teleop seeds {names}: hysteresis size θ1 / θ2 (worst seed), deg")
    for kp, ki in HELDOUT_GAINS:
        cells = [np.max([sizes[(kp, ki, b, s)] for s in seeds], axis=0) for b in bends]
        pairs = zip(bends, cells, strict=True)
        text = "   ".join(f"{b:g}°: {c[0]:5.2f} / {c[1]:5.2f}" for b, c in pairs)
        worst = max(float(c.max()) for c in cells)
        print(f"  Kp {kp:<4g} Ki {ki:<4g} /s  worst {worst:5.2f}   {text}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bend-deg", type=float, action="append", default=None)
    parser.add_argument("--noise-deg", type=float, nargs="+", default=list(ESTIMATOR_RMS_DEG))
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--tune", action="store_true", help="the gains' grid search")
    parser.add_argument("--noise-scale", type=float, action="append", default=None)
    parser.add_argument("--heldout", action="store_true", help="real estimator, teleop")
    parser.add_argument(
        "--heldout-seed", type=int, action="append", default=None,
        help="teleop master seed of --heldout (repeat; default 1 and 2; 0 is the README's)",
    )  # fmt: skip
    args = parser.parse_args()
    if len(args.noise_deg) > 2 or min(args.noise_deg) < 0:
        parser.error(f"--noise-deg {args.noise_deg}: valid: one or two values (θ1, θ2) >= 0")
    noise = tuple(args.noise_deg * 2)[:2]
    if args.heldout:
        seeds = tuple(args.heldout_seed or (1, 2))
        if any(s < 1 for s in seeds):
            parser.error(f"--heldout-seed={min(seeds)}: valid: seeds >= 1 (0 is the README's)")
        heldout(seeds)
        return
    if args.tune:
        tune(args.noise_scale or [1.0, 2.0])
        return

    def show(label: str, sizes: list[float]) -> None:
        print(f"  {label:<44} {sizes[0]:5.2f} / {sizes[1]:5.2f}")

    for bend in args.bend_deg or [0.0, 180.0]:
        print(f"bend {bend:g}°: hysteresis size θ1 / θ2, deg")
        show("encoder-pid-30hz (encoder, no delay)", hysteresis_sizes(bend, "encoder-pid-30hz"))
        for latency_s in (0.0, 0.01):
            tag = f"{latency_s * 1e3:g} ms"
            show(f"vision-pid, noise 0, {tag}", hysteresis_sizes(
                bend, "vision-pid", noise_deg=0.0, seed=0, latency_s=latency_s))  # fmt: skip
            for seed in range(args.seeds):
                show(f"vision-pid, noise {noise[0]:g}/{noise[1]:g}°, {tag}, seed {seed}",
                     hysteresis_sizes(bend, "vision-pid", noise_deg=noise,
                                      seed=seed, latency_s=latency_s))  # fmt: skip


if __name__ == "__main__":
    main()
