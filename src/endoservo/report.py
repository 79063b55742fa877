"""The run report: ``report.md`` built from a run's results dict (no computation here).

The results dict is what ``results.json`` holds (its schema is in the README): the Table
II rows, the pose rows, the segmentation rows, the latency and the figure file names.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from endoservo.io import write_text_atomic
from endoservo.numerics import KERNEL_VARIABLES

PAPER_POSE = {
    ("sine", 1): 2.11,
    ("sine", 2): 5.09,
    ("teleop", 1): 2.18,
    ("teleop", 2): 6.51,
    ("training", 1): 0.22,
    ("training", 2): 0.06,
}


def _f(x: Any, digits: int = 2) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return [*lines, ""]


def table2_lines(rows: Sequence[dict[str, Any]], reductions: Sequence[dict[str, Any]]) -> list[str]:
    """Table II as markdown: ours beside the paper's, per compensator."""
    bends = sorted({r["sheath_deg"] for r in rows})
    comps = list(dict.fromkeys(r["compensator"] for r in rows))
    cell = {(r["sheath_deg"], r["compensator"], r["joint"]): r for r in rows}
    header = ["metric", "compensator"] + [f"{b:g}° θ{j}" for b in bends for j in (1, 2)]
    out = []
    for metric, key, pkey in (
        ("hysteresis size (°)", "hysteresis_size_deg", "paper_hysteresis_size_deg"),
        ("RMSE (°)", "rmse_deg", "paper_rmse_deg"),
    ):
        for comp in comps:
            vals = [cell.get((b, comp, j)) for b in bends for j in (1, 2)]
            out.append([metric, comp] + [_f(v[key]) if v else "–" for v in vals])
            if any(v and v[pkey] is not None for v in vals):
                out.append(
                    [metric, f"{comp} (paper)"]
                    + [_f(v[pkey], 2) if v and v[pkey] is not None else "–" for v in vals]
                )
    lines = _table(header, out)
    if reductions:
        red = {
            (r["compensator"], r["sheath_deg"], r["joint"]): r["rmse_reduction"] for r in reductions
        }
        lines += _table(
            ["", *[f"{b:g}° θ{j}" for b in bends for j in (1, 2)]],
            [
                [f"RMSE reduction, {comp} vs none"]
                + [
                    f"{100 * red[(comp, b, j)]:.1f} %" if (comp, b, j) in red else "–"
                    for b in bends
                    for j in (1, 2)
                ]
                for comp in dict.fromkeys(c for c, _, _ in red)
            ],
        )
    return lines


def pose_lines(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The pose RMSE table (Fig. 7), with the paper's figures."""
    out = []
    for r in rows:
        paper = PAPER_POSE.get((r["case"], r["joint"]))
        out.append([r["case"], r["background"], f"θ{r['joint']}", _f(r["rmse_deg"]), _f(paper)])
    return _table(["case", "background", "joint", "RMSE (°)", "paper (°)"], out)


def reproducibility_lines(results: dict[str, Any]) -> list[str]:
    """What another machine compares to get this run's numbers: the trained weights'
    SHA-256 (first 12 hex digits) and the CPU kernels torch ran (``endoservo.numerics``).
    Empty for results that hold neither."""
    digests, numerics = results.get("model_sha256"), results.get("numerics")
    if not digests and not numerics:
        return []
    lines = [
        "## Reproducibility",
        "",
        "Another machine should give these numbers when it trains weights with these hashes "
        "and runs these kernels. Other hashes point at training; the same hashes with other "
        'numbers point at the estimates (see "Across machines" in the README).',
        "",
    ]
    if digests:
        rows = [[name, f"`{sha[:12]}`"] for name, sha in digests.items()]
        lines += _table(["file", "SHA-256"], rows)
    if numerics:
        pins = ", ".join(f"`{k}={numerics.get(k)}`" for k in KERNEL_VARIABLES)
        lines += [
            f"CPU `{numerics.get('cpu')}`, torch {numerics.get('torch')} with "
            f"{numerics.get('torch_cpu_capability')} kernels; {pins}.",
            "",
        ]
    return lines


def write_report(
    results: dict[str, Any], out_dir: Path, *, delivery_latency_s: float | None = None
) -> Path:
    """Write ``out_dir/report.md`` from a run's results dict; returns its path.

    ``delivery_latency_s`` is the loop config's ``latency_s``: when set, the trials delivered
    each estimate that long after its frame whatever the measured time, and the report
    says so beside the measured figures (``None``: the measured time was used).
    """
    fig = results.get("figures", {})
    lines = [f"# endoservo run: preset `{results['preset']}`, profile `{results['profile']}`", ""]
    lines += [
        f"endoservo {results['version']}; wall time {results['wall_time_s'] / 60:.1f} min"
        + (" (cached results)" if results.get("cached") else "")
        + ".",
        "",
    ]
    if "table2" in results:
        lines += [
            "## Table II: hysteresis size and RMSE",
            "",
            "Hysteresis size: max e − min e over the evaluated periods (the first period "
            "is discarded), the maximum over trials; RMSE: the mean over trials. "
            f"Trials: {results.get('trials', '?')}.",
            "",
        ]
        if any(r["compensator"] == "vision-pid-ff" for r in results["table2"]):
            lines += [
                "`vision-pid-ff` is beyond the paper: vision-pid plus a backlash inverse "
                "whose half-width is identified online from the PID's own correction "
                "(`endoservo.control.adaptive`).",
                "",
            ]
        if any(r["compensator"] == "vision-observer-pid" for r in results["table2"]):
            lines += [
                "`vision-observer-pid` is beyond the paper: a PID at 1 kHz on a 1 kHz joint "
                "estimate, a backlash model of the motors' positions whose offset and dead "
                "zone a Kalman filter identifies online from the 30 Hz vision, plus that "
                "dead zone's inverse as a feed-forward (`endoservo.control.observer`).",
                "",
            ]
        lines += table2_lines(results["table2"], results.get("rmse_reduction", []))
    if "fig8" in fig:
        lines += ["## Fig. 8: hysteresis loops", "", f"![Fig. 8]({fig['fig8']})", ""]
    if "pose" in results:
        lines += ["## Fig. 7: pose estimation", "", *pose_lines(results["pose"])]
        for name, file in fig.items():
            if name.startswith("fig7_"):
                lines += [f"![{name}]({file})", ""]
    if "segmentation" in results:
        rows = [
            [r["background"], _f(r["iou_mean"]), _f(r["iou_p10"])] for r in results["segmentation"]
        ]
        lines += ["## Segmentation IoU", "", *_table(["background", "mean", "p10"], rows)]
    if "latency_ms" in results:
        lat = results["latency_ms"]
        jobs = results.get("table2_jobs", 1)
        where = f" ({jobs} trials at a time, one torch thread each)" if jobs > 1 else ""
        lines += [
            "## Latency",
            "",
            f"Frame to estimate, in the closed loop{where}: p50 {_f(lat['p50'])} "
            f"ms, p99 {_f(lat['p99'])} ms (paper: within 10 ms on an RTX 2080 Ti).",
            "",
        ]
        if delivery_latency_s is not None:
            lines += [
                f"The trials delivered each estimate a fixed {delivery_latency_s * 1e3:g} ms "
                "after its frame (the loop config's `latency_s`), so that the results do not "
                "depend on this machine's speed; the figures above are the measured times.",
                "",
            ]
    strips = [(n, f) for n, f in fig.items() if n.startswith("strip_")]
    if strips:
        lines += [
            "## What the estimator saw",
            "",
            "Endoscope frame, segmented mask and the retrieved CAD render.",
            "",
        ]
        lines += [f"![{n}]({f})" for n, f in strips] + [""]
    loops = [(n, f) for n, f in fig.items() if n.startswith("loop_")]
    if loops:
        lines += ["## Open-loop plant", ""] + [f"![{n}]({f})" for n, f in loops] + [""]
    lines += reproducibility_lines(results)
    return write_text_atomic(out_dir / "report.md", "\n".join(lines))
