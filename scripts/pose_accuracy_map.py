"""How accurate the pose estimator is over the whole joint space, with and without the
sub-grid refinement (the analysis behind the README's note on it).

Fig. 7's trajectories (the reference sine and the teleoperation trajectory) visit only
part of the (θ1, θ2) plane: the sine moves both joints in phase, along one diagonal. This
script renders N static frames (no motion blur) at poses drawn uniformly over Table I's
ranges, θ1 ∈ [−5°, 50°] and θ2 ∈ [−50°, 50°], on each background, estimates each one with
the refinement off (the paper's grid angles) and on, and prints

* the RMSE, the p99 and the largest |error| per joint;
* a map of the mean error (the bias) of the refined estimate over a coarse grid of
  (θ1, θ2) cells, per joint, so that the poses where the embedding itself is off show up.

    .venv/bin/python scripts/pose_accuracy_map.py                  # default preset's model
    .venv/bin/python scripts/pose_accuracy_map.py --poses 600 --model DIR

On the default preset, with 300 poses per background (seed 0), the refinement (along
the grid lines, then θ2 across θ1) lowers the RMSE θ1 / θ2 from 0.98 / 1.21° to
0.72 / 1.03° on colon, from 0.90 / 1.43° to 0.67 / 1.29° on stomach and from
1.20 / 1.69° to 1.07 / 1.47° on larynx, and θ2's p99 on all three (3.54 / 4.88 / 5.05°
→ 3.42 / 4.28 / 4.24°). It need not lower the largest error (with earlier networks, θ2
on colon went from 5.7 to 6.2°): where the nearest render is already wrong, the vertex
can move the estimate further. About 45 s on 2 cores.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from endoservo.estimation import FourNetworkEstimator
from endoservo.experiments.presets import ensure_model, get_preset
from endoservo.experiments.trajectories import THETA1_RANGE_DEG, THETA2_RANGE_DEG
from endoservo.scene import EndoscopeRenderer, SceneConfig

#: Frame indices of the renders, far from the database's and the evaluations' (new noise).
FRAME_OFFSET = 60_000
#: Cells of the bias map: edges in θ1 and in θ2, deg.
MAP_THETA1_EDGES_DEG = (-5.0, 10.0, 30.0, 50.0)
MAP_THETA2_EDGES_DEG = (-50.0, -25.0, 0.0, 25.0, 50.0)


def errors(
    estimator: FourNetworkEstimator, background: str, poses_deg: np.ndarray
) -> dict[bool, np.ndarray]:
    """Estimate − truth (N, 2), deg, per setting of the refinement (False: grid angles)."""
    renderer = EndoscopeRenderer(SceneConfig(), background=background, seed=0, background_seed=0)
    out: dict[bool, list[tuple[float, float]]] = {False: [], True: []}
    try:
        for i, (t1, t2) in enumerate(poses_deg):
            image = renderer.render(t1, t2, 0.0, 0.0, frame_index=FRAME_OFFSET + i).image
            for subgrid in (False, True):
                estimator.subgrid = subgrid
                e = estimator.estimate(image)
                out[subgrid].append((e.theta1_deg - t1, e.theta2_deg - t2))
    finally:
        renderer.close()
    return {k: np.array(v) for k, v in out.items()}


def bias_map(poses_deg: np.ndarray, err_deg: np.ndarray, joint: int) -> list[str]:
    """Rows of the mean error of ``joint`` (0 or 1) per (θ1, θ2) cell, formatted."""
    e1, e2 = MAP_THETA1_EDGES_DEG, MAP_THETA2_EDGES_DEG
    head = "θ1 \\ θ2    " + " ".join(f"{e2[i]:>5.0f}…{e2[i + 1]:<5.0f}" for i in range(len(e2) - 1))
    rows = [head]
    for a in range(len(e1) - 1):
        cells = []
        in1 = (poses_deg[:, 0] >= e1[a]) & (poses_deg[:, 0] <= e1[a + 1])
        for b in range(len(e2) - 1):
            m = in1 & (poses_deg[:, 1] >= e2[b]) & (poses_deg[:, 1] <= e2[b + 1])
            cells.append(f"{err_deg[m, joint].mean():+11.2f}" if m.sum() >= 3 else f"{'-':>11}")
        rows.append(f"{e1[a]:>3.0f}…{e1[a + 1]:<3.0f}    " + " ".join(cells))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--poses", type=int, default=300, help="poses per background")
    parser.add_argument("--model", type=Path, default=None, help="estimator directory")
    parser.add_argument("--preset", default="default", help="preset whose model is used")
    parser.add_argument("--background", action="append", help="repeat; default: all three")
    parser.add_argument("--seed", type=int, default=0, help="seeds the poses")
    args = parser.parse_args()
    if args.poses < 1:
        parser.error(f"--poses={args.poses} must be >= 1")
    if args.model is not None:
        estimator = FourNetworkEstimator.load(args.model)
    else:
        estimator = ensure_model(get_preset(args.preset))[0]
    rng = np.random.default_rng(args.seed)
    for background in args.background or ["colon", "stomach", "larynx"]:
        poses = np.column_stack(
            [rng.uniform(*THETA1_RANGE_DEG, args.poses), rng.uniform(*THETA2_RANGE_DEG, args.poses)]
        )
        err = errors(estimator, background, poses)
        print(f"\n{background}: {args.poses} static poses, uniform over Table I's ranges")
        for subgrid in (False, True):
            e = err[subgrid]
            rmse = np.sqrt((e**2).mean(axis=0))
            p99 = np.percentile(np.abs(e), 99, axis=0)
            worst = np.abs(e).max(axis=0)
            label = "sub-grid" if subgrid else "grid    "
            print(
                f"  {label}  RMSE θ1 / θ2 {rmse[0]:.2f} / {rmse[1]:.2f}°   "
                f"p99 {p99[0]:.2f} / {p99[1]:.2f}°   max {worst[0]:.1f} / {worst[1]:.1f}°"
            )
        for joint in (0, 1):
            print(f"  mean error of θ̂{joint + 1} (sub-grid), deg:")
            for row in bias_map(poses, err[True], joint):
                print("    " + row)


if __name__ == "__main__":
    main()
