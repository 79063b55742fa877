"""What bench-like labels cost the pose estimator: the default preset trained with and
without the X^b pose scatter, on given training seeds, and scored as Fig. 7.

``DatabaseConfig.pose_scatter="encoder-count"`` (the default) renders each training frame
at a true pose drawn inside the encoder count nearest its grid angle, as a bench servoed on
its encoder would leave it; ``"none"`` renders it exactly at the grid angle. One retraining
cannot tell the labels' effect from another draw of the trained weights, so this script
trains both on each ``--seed`` (``TrainConfig.seed``: the initial weights and the shuffles)
and prints the sine and teleoperation RMSE per background for each, with the paired
difference. The database keeps the preset's seed: that seed also sets the simulated
bench's instrument mismatch, and the evaluation films the same bench (a database of
another seed is another instrument, and its networks read this one's θ1 about 5° off).

Usage (from the repository root)::

    .venv/bin/python scripts/label_noise_study.py                 # training seed 1
    .venv/bin/python scripts/label_noise_study.py --seed 0 --seed 2

Each model it has not cached takes about 8 min to train on 2 cores (seed 0 with the
scatter is the default preset's own, ``make run``'s), and each evaluation about 1.5 min.
The models are cached under ``$ENDOSERVO_CACHE`` like any other.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from endoservo.experiments.pose_eval import CASES, evaluate_trajectory
from endoservo.experiments.presets import ensure_model, get_preset

BACKGROUNDS = ("colon", "stomach", "larynx")


def rmse_table(scatter: str, seed: int) -> dict[tuple[str, str], np.ndarray]:
    """(case, background) -> RMSE (θ1, θ2), deg, of the default preset trained so."""
    base = get_preset("default")
    preset = dataclasses.replace(
        base,
        database=dataclasses.replace(base.database, pose_scatter=scatter),
        train=dataclasses.replace(base.train, seed=seed),
    )
    estimator, directory, built = ensure_model(preset, jobs=None)
    print(f"{scatter:13s} seed {seed}: {directory} ({'trained now' if built else 'cached'})")
    return {
        (case, bg): evaluate_trajectory(estimator, case, bg, base.eval_duration_s).rmse_deg()
        for case in CASES
        for bg in BACKGROUNDS
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, action="append", help="training seed (repeat)")
    seeds = parser.parse_args().seed or [1]
    for seed in seeds:
        exact = rmse_table("none", seed)
        noisy = rmse_table("encoder-count", seed)
        print(f"\nseed {seed}: RMSE θ1 / θ2 (deg), on the grid -> scattered (difference)")
        for key in exact:
            a, b = exact[key], noisy[key]
            print(
                f"  {key[0]:7s} {key[1]:8s} {a[0]:.2f} / {a[1]:.2f} -> {b[0]:.2f} / {b[1]:.2f}"
                f"  ({b[0] - a[0]:+.2f} / {b[1] - a[1]:+.2f})"
            )


if __name__ == "__main__":
    main()
