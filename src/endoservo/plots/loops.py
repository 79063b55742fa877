"""Hysteresis-loop figures (desired against actual), built from result objects."""

from __future__ import annotations

import io
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from endoservo.io import write_bytes_atomic

if TYPE_CHECKING:  # annotations only: plant_sweep imports the fits (scipy.optimize)
    from endoservo.experiments.plant_sweep import OpenLoopRun
    from endoservo.plant.recordings import Recording


def save_figure(fig: plt.Figure, path: Path, dpi: int = 110) -> Path:
    """Save a figure as PNG atomically and close it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return write_bytes_atomic(path, buf.getvalue())


def plot_open_loop(
    run: OpenLoopRun,
    path: Path,
    profile_name: str,
    recording: Recording | None = None,
    simulated_recording_deg: NDArray[np.float64] | None = None,
) -> Path:
    """Loops of each joint on the reference sine; with a recording, a panel overlaying it.

    The recording panel shows the measured loop (black dots) and the model's simulation
    of the same desired signal (red), with the ideal line θ = θ_d dotted.
    """
    joints = run.theta_d_deg.shape[1]
    panels = joints + (1 if recording is not None else 0)
    fig, axes = plt.subplots(1, panels, figsize=(4.2 * panels, 4.0), squeeze=False)
    m = run.evaluated
    for j in range(joints):
        ax = axes[0, j]
        d = run.theta_d_deg[m, j]
        ax.plot(d, run.theta_deg[m, j], color="tab:blue", lw=1.2, label="plant (no compensation)")
        lim = [d.min(), d.max()]
        ax.plot(lim, lim, "k:", lw=1, label="ideal")
        ax.set_title(f"θ{j + 1}, bend {run.bend_deg:g}°, profile {profile_name}")
        ax.set_xlabel("desired θ_d (deg)")
        ax.set_ylabel("actual θ (deg)")
        ax.legend(loc="upper left", fontsize=8)
        ax.grid(alpha=0.3)
    if recording is not None:
        ax = axes[0, joints]
        ax.plot(
            recording.desired_deg,
            recording.measured_deg,
            "k.",
            ms=2.5,
            label=f"measured ({recording.name})",
        )
        if simulated_recording_deg is not None:
            ax.plot(recording.desired_deg, simulated_recording_deg, color="tab:red", lw=1.2,
                    label=f"model ({profile_name})")  # fmt: skip
        lim = [recording.desired_deg.min(), recording.desired_deg.max()]
        ax.plot(lim, lim, "k:", lw=1, label="ideal")
        ax.set_title(f"real bench, bend {run.bend_deg:g}°")
        ax.set_xlabel("desired θ_d (deg)")
        ax.set_ylabel("measured θ (deg)")
        ax.legend(loc="upper left", fontsize=8)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, path)
