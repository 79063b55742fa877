"""Pose-estimation figures: the paper's Fig. 7, and a strip of what the estimator saw."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from endoservo.experiments.pose_eval import TrajectoryEvaluation
from endoservo.plots.loops import save_figure


def plot_fig7(evaluations: Sequence[TrajectoryEvaluation], path: Path, title: str = "") -> Path:
    """Estimated against actual angle over time: one row per evaluation, θ1 left, θ2 right."""
    rows = len(evaluations)
    fig, axes = plt.subplots(rows, 2, figsize=(11, 2.6 * rows), squeeze=False)
    for r, ev in enumerate(evaluations):
        rmse = ev.rmse_deg()
        x = ev.t_s if ev.case != "training" else np.arange(len(ev.t_s))
        for j in range(2):
            ax = axes[r, j]
            ax.plot(x, ev.theta_true_deg[:, j], "k-", lw=1.0, label="actual")
            ax.plot(x, ev.theta_hat_deg[:, j], ".", color="tab:red", ms=2.5, label="estimated")
            ax.set_title(f"{ev.case}, {ev.background}: θ{j + 1}, RMSE {rmse[j]:.2f}°", fontsize=9)
            ax.set_xlabel("time (s)" if ev.case != "training" else "training image")
            ax.set_ylabel("angle (deg)")
            ax.grid(alpha=0.3)
            if r == 0 and j == 0:
                ax.legend(fontsize=8, loc="upper right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_strip(
    frames: Sequence[NDArray[np.uint8]],
    masks: Sequence[NDArray[np.bool_]],
    renders: Sequence[NDArray[np.bool_]],
    captions: Sequence[str],
    path: Path,
) -> Path:
    """Columns of (endoscope frame, segmented mask, retrieved CAD render)."""
    n = len(frames)
    fig, axes = plt.subplots(3, n, figsize=(2.4 * n, 6.0), squeeze=False)
    for i in range(n):
        for r, (img, name) in enumerate(
            ((frames[i], "frame"), (masks[i], "mask"), (renders[i], "retrieved CAD"))
        ):
            ax = axes[r, i]
            ax.imshow(img, cmap=None if img.ndim == 3 else "gray")
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_ylabel(name)
        axes[0, i].set_title(captions[i], fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)
