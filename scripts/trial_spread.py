"""How much a Table II vision cell moves from trial to trial: run more trials than the
Table and print the spread of the hysteresis size per cell.

Table II reports, per cell, the largest hysteresis size over the default preset's two
trials. That size is a peak-to-peak error over six periods, so one bad stretch of
estimates sets it. Two trials differ in their seeds (the camera noise and the frames'
drift). This script runs trials 0 to N-1 of ``vision-pid`` (or another compensator) at
each bend, in the same way ``endoservo run`` does: the default preset's model, the
``paper`` profile, the default loop config and the 7-period sine. Trials 0 and 1 are
therefore the Table's own.

For each cell and joint it prints:

* the size of every trial;
* their median and range;
* the Table's statistic (the larger of trials 0 and 1);
* how many trials reach 10 deg (the issue's target);
* the share of trial pairs whose larger size is under 10 deg, which is how often a
  two-trial Table would meet the target.

Usage (from the repository root, after ``make run`` has built the model)::

    .venv/bin/python scripts/trial_spread.py                      # 8 trials, ~10 min, 2 cores
    .venv/bin/python scripts/trial_spread.py --trials 4 --bend 180 --compensator vision-pid-ff

It writes the per-trial rows to ``runs/trial_spread/<compensator>/rows.json``.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np

OUT = Path("runs/trial_spread")
TARGET_DEG = 10.0


def main() -> None:
    from endoservo.experiments.closed_loop import VISION_COMPENSATORS, checked_loop_config
    from endoservo.experiments.presets import ensure_model, get_preset
    from endoservo.experiments.table2 import run_table2
    from endoservo.experiments.trajectories import SineTrajectory
    from endoservo.io import write_json_atomic
    from endoservo.parallel import worker_count
    from endoservo.plant.profiles import load_profile

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=8, help="trials per cell (>= 2)")
    parser.add_argument("--bend", type=float, action="append", help="sheath bend, deg (repeatable)")
    parser.add_argument("--compensator", default="vision-pid", choices=VISION_COMPENSATORS)
    args = parser.parse_args()
    if args.trials < 2:
        parser.error(f"--trials={args.trials} is too few; valid: an integer >= 2")
    bends = args.bend or [0.0, 90.0, 180.0, 270.0]

    est, model_path, _ = ensure_model(get_preset("default"), jobs=None)
    prof = load_profile("paper")
    base = checked_loop_config(None, prof.plant.n_joints, prof.plant.dt_s)
    jobs = worker_count(1, len(bends) * args.trials)
    print(f"model {model_path}; {args.trials} trials x {len(bends)} bends, {jobs} at a time")
    table = run_table2(
        prof.plant,
        bends,
        [args.compensator],
        args.trials,
        base,
        SineTrajectory(periods=7),
        estimator=est,
        background="colon",
        jobs=jobs,
    )
    rows = table.trial_rows
    write_json_atomic(OUT / args.compensator / "rows.json", rows)
    for bend, joint in itertools.product(bends, (1, 2)):
        cell = sorted(
            (r for r in rows if r["sheath_deg"] == bend and r["joint"] == joint),
            key=lambda r: r["trial"],
        )
        sizes = np.array([r["hysteresis_size_deg"] for r in cell])
        pairs = [max(a, b) for a, b in itertools.combinations(sizes, 2)]
        under = np.mean(np.array(pairs) < TARGET_DEG)
        print(
            f"{bend:5.0f}° θ{joint}: sizes "
            + " ".join(f"{s:5.2f}" for s in sizes)
            + f" | median {np.median(sizes):5.2f}, {sizes.min():5.2f}–{sizes.max():5.2f}"
            + f" | Table (max of trials 0, 1) {max(sizes[0], sizes[1]):5.2f}"
            + f" | >= {TARGET_DEG:g}°: {int((sizes >= TARGET_DEG).sum())}/{sizes.size}"
            + f" | pairs under {TARGET_DEG:g}°: {100 * under:3.0f} %",
            flush=True,
        )


if __name__ == "__main__":
    main()
