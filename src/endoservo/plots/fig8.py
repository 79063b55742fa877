"""The paper's Fig. 8: hysteresis loops with and without compensation, per configuration."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from endoservo.experiments.closed_loop import ClosedLoopResult
from endoservo.experiments.trajectories import SineTrajectory
from endoservo.plots.loops import save_figure

#: Colours of the compensators, the paper's for the first two.
COLOURS = {
    "none": "tab:blue",
    "vision-pid": "tab:red",
    "encoder-pid-1khz": "tab:green",
    "encoder-pid-30hz": "tab:olive",
    "model-ff": "tab:purple",
    "vision-pid-ff": "tab:orange",
    "vision-observer-pid": "tab:cyan",
}


def plot_fig8(
    examples: Mapping[tuple[float, str], ClosedLoopResult],
    bends_deg: Sequence[float],
    trajectory: SineTrajectory,
    path: Path,
    compensators: Sequence[str] = ("none", "vision-pid", "vision-pid-ff"),
    *,
    discard_s: float | None = None,
) -> Path:
    """One column per bend, one row per joint: θ against θ_d for each compensator.

    The first ``discard_s`` seconds are left out, as the metrics leave them out (default
    the sine's first period, its blend-in); the ideal line spans the θ_d plotted (the
    sine's range when nothing is).
    """
    skip_s = trajectory.period_s if discard_s is None else discard_s
    fig, axes = plt.subplots(2, len(bends_deg), figsize=(3.6 * len(bends_deg), 7.0), squeeze=False)
    for c, bend in enumerate(bends_deg):
        for j in range(2):
            ax = axes[j, c]
            lo = trajectory.offset_deg[j] - trajectory.amplitude_deg[j]
            hi = trajectory.offset_deg[j] + trajectory.amplitude_deg[j]
            plotted = []
            for comp in compensators:
                res = examples.get((float(bend), comp))
                if res is None:
                    continue
                m = res.t_s > skip_s
                ax.plot(
                    res.theta_d_deg[m, j],
                    res.theta_deg[m, j],
                    color=COLOURS.get(comp),
                    lw=1.0,
                    label=comp,
                )
                plotted.append(res.theta_d_deg[m, j])
            if any(p.size for p in plotted):
                lo = min(float(p.min()) for p in plotted if p.size)
                hi = max(float(p.max()) for p in plotted if p.size)
            ax.plot([lo, hi], [lo, hi], "k:", lw=1.0, label="ideal")
            ax.set_title(f"({'abcd'[c] if c < 4 else c}) {bend:g}°, θ{j + 1}", fontsize=10)
            ax.set_xlabel("desired (deg)")
            ax.set_ylabel("actual (deg)")
            ax.grid(alpha=0.3)
            if c == 0 and j == 0:
                ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    return save_figure(fig, path)
