"""What the pose estimator's error looks like inside a closed loop: its size, its tails
and its memory, per joint, from the time series of ``endoservo experiment``.

The estimation RMSE that ``experiment`` prints says how large the error is, not how it
comes. A filter (vision-observer-pid's) or a PID copes with small independent errors
and with rare isolated outliers; it is pulled by errors that come in bursts of
consecutive wrong frames. For each time series this prints, per joint, over the frames
captured from ``--skip-s`` on:

* ``rmse``: the RMS of e = θ̂ − θ (θ the true angle at the frame's capture);
* ``robust_sigma``: 1.4826 × the median absolute deviation of e, the standard deviation
  a Gaussian error with the same bulk would have (a heavy tail makes it < ``rmse``);
* ``p99_abs``: the 99th percentile of |e|, and ``over_3deg``: the share of frames with
  |e| > 3°;
* ``lag1``: the correlation of consecutive frames' errors (0: independent).

The series holds each frame's estimate at its capture tick (empty elsewhere, and where
the estimator found no instrument), so e is taken there, against the true angle at the
same tick.

    .venv/bin/endoservo experiment --sheath-deg 180 --compensator vision-observer-pid \\
        --background larynx --out runs/larynx_180
    .venv/bin/python scripts/estimation_error_stats.py runs/larynx_180

On the default preset's model, vision-observer-pid's trials (seed 5, the default loop
config, the four bends) gave for θ2: on larynx rmse 1.78-1.83°, robust_sigma
1.02-1.11°, p99_abs 6.7-7.0°, over_3deg 7.4-8.4 %, lag1 0.73-0.74; on colon rmse
0.87-0.97°, robust_sigma 0.79-0.86°, p99_abs 2.2-2.6°, over_3deg 0.1-0.3 %, lag1
0.45-0.48. A few seconds per series.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from endoservo.io import write_json_atomic

FloatArray = NDArray[np.float64]


def error_stats(error_deg: FloatArray) -> dict[str, float]:
    """The statistics of the module docstring for one joint's per-frame errors (deg)."""
    e = np.asarray(error_deg, dtype=np.float64)
    if e.size < 3:
        raise ValueError(f"error_deg has {e.size} frames; need at least 3")
    med = np.median(e)
    return {
        "frames": float(e.size),
        "rmse": float(np.sqrt(np.mean(e**2))),
        "robust_sigma": float(1.4826 * np.median(np.abs(e - med))),
        "p99_abs": float(np.percentile(np.abs(e), 99.0)),
        "over_3deg": float(np.mean(np.abs(e) > 3.0)),
        "lag1": float(np.corrcoef(e[:-1], e[1:])[0, 1]),
    }


def frame_errors(csv_path: Path, joint: int, skip_s: float) -> FloatArray:
    """Per-frame errors θ̂ − θ (deg) of one joint, at the capture ticks, from an
    experiment's CSV."""
    d = np.genfromtxt(csv_path, delimiter=",", names=True)
    t, est, true = d["t_s"], d[f"theta{joint}_hat_deg"], d[f"theta{joint}_deg"]
    k = np.isfinite(est) & (t >= skip_s)
    return est[k] - true[k]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path,
                        help="experiment --out directories or their timeseries CSVs")  # fmt: skip
    parser.add_argument("--skip-s", type=float, default=5.0,
                        help="ignore frames before this time, s")  # fmt: skip
    parser.add_argument("--json", type=Path, help="also write the rows here")
    args = parser.parse_args()
    if not args.skip_s >= 0.0:
        parser.error(f"--skip-s={args.skip_s} is out of range; valid: >= 0")
    rows = []
    for run in args.runs:
        csvs = sorted(run.glob("timeseries_*.csv")) if run.is_dir() else [run]
        if not csvs or not all(c.is_file() and c.suffix == ".csv" for c in csvs):
            parser.error(f"runs={str(run)!r} holds no experiment time series (timeseries_*.csv)")
        for csv_path in csvs:
            for joint in (1, 2):
                try:
                    errors = frame_errors(csv_path, joint, args.skip_s)
                    stats = error_stats(errors)
                except (ValueError, KeyError) as exc:
                    parser.error(f"{csv_path}: {exc}")
                rows.append({"series": str(csv_path), "joint": joint, **stats})
                print(f"{csv_path.parent.name}/{csv_path.name} θ{joint}: "
                      + ", ".join(f"{k} {v:.3g}" for k, v in stats.items()))  # fmt: skip
    if args.json:
        write_json_atomic(args.json, rows)


if __name__ == "__main__":
    main()
