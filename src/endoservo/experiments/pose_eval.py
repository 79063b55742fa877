"""Evaluation of the pose estimator, as the paper's Fig. 7, and of the segmentation.

Three cases, each reported as the RMSE of θ̂ − θ per joint:

``training``
    The estimator re-run on its own training masks X^b (Fig. 7(a)-(b)), against the
    true angles the frames show. Those lie up to one encoder count off the grid labels
    the estimator was trained on (:attr:`~endoservo.dataset.Database.xb_true_deg`).
``sine``
    The camera observes the true joint angle at 30 Hz along the reference sine (both
    joints at once, full ranges), rendered through the endoscope camera with motion blur
    from the joint velocity (Fig. 7(c)-(d)). Every frame from the start counts, the
    sine's first period included: it blends in from rest at 0° (5 s of the default
    preset's 20 s; all 3 s of the quick preset's), and since the estimator has no state,
    those frames are estimates of real poses like any other, only nearer the centre.
``teleop``
    The same along a non-periodic, teleoperation-like trajectory (Fig. 7(e)-(f)).

The evaluated frames come from the same "physical" instrument and backdrop as the
database (the same renderer seed, hence the same mismatch with CAD: it is one bench), but
at frame indices far from the database's, so their noise, exposure and white-balance
drift are new, and their poses are off the training grid.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from endoservo.dataset import Database
from endoservo.errors import EndoservoError, check_choice, check_positive, check_range
from endoservo.estimation import FourNetworkEstimator
from endoservo.experiments.master import teleop_trajectory
from endoservo.experiments.sensors import EVAL_FRAME_OFFSET
from endoservo.experiments.trajectories import THETA1_RANGE_DEG, THETA2_RANGE_DEG, SineTrajectory
from endoservo.scene import EndoscopeRenderer, SceneConfig
from endoservo.scene.backgrounds import BUILTIN_BACKGROUNDS, load_background
from endoservo.vision import SegmentationConfig, iou, segment

FloatArray = NDArray[np.float64]

#: Camera rate of the evaluation (Hz), as the paper's endoscope.
CAMERA_RATE_HZ = 30.0
#: The trajectory cases of Fig. 7 (besides ``training``).
CASES = ("sine", "teleop")
#: Shortest and longest evaluated trajectory (s): two frames (for the velocity), 1 h.
MIN_DURATION_S = 2.0 / CAMERA_RATE_HZ
MAX_DURATION_S = 3600.0
#: Coarsest grid of the segmentation evaluation (deg): one pose per joint range.
MAX_SEGMENTATION_STEP_DEG = 100.0
#: How often (frames) a parallel evaluation reports its progress.
PROGRESS_EVERY_FRAMES = 10


@dataclass(frozen=True)
class TrajectoryEvaluation:
    """Estimates along one trajectory on one background (F frames).

    Attributes
    ----------
    case, background
        ``sine`` or ``teleop``; the background's name or path.
    t_s
        Frame times (F,), s.
    theta_true_deg, theta_hat_deg
        True and estimated angles (F, 2), deg.
    confidence
        Estimator confidence (F,).
    ms
        Wall time of each estimate (F,), ms.
    """

    case: str
    background: str
    t_s: FloatArray
    theta_true_deg: FloatArray
    theta_hat_deg: FloatArray
    confidence: FloatArray
    ms: FloatArray

    def rmse_deg(self) -> FloatArray:
        """RMSE of θ̂ − θ per joint (2,), deg."""
        return np.sqrt(np.mean((self.theta_hat_deg - self.theta_true_deg) ** 2, axis=0))


def case_trajectory(case: str, duration_s: float, seed: int = 0) -> tuple[FloatArray, FloatArray]:
    """Frame times (F,) and true angles (F, 2) of an evaluation case at 30 Hz."""
    check_choice("case", case, CASES)  # a misspelled case ran the teleop trajectory
    check_range("duration_s", duration_s, MIN_DURATION_S, MAX_DURATION_S, " s")
    dt = 1.0 / CAMERA_RATE_HZ
    if case == "sine":
        periods = max(2, int(np.ceil(duration_s * 0.2)))
        t, theta = SineTrajectory(periods=periods).sample(dt)
        keep = t <= duration_s
        return t[keep], theta[keep]
    t, theta = teleop_trajectory(duration_s, dt, seed, (THETA1_RANGE_DEG, THETA2_RANGE_DEG))
    return t, theta


def evaluate_trajectory(
    estimator: FourNetworkEstimator,
    case: str,
    background: str,
    duration_s: float,
    scene: SceneConfig | None = None,
    seed: int = 0,
    on_frame: Callable[[int, int], None] | None = None,
) -> TrajectoryEvaluation:
    """Render the case's trajectory through the endoscope camera and estimate every frame."""
    t, theta = case_trajectory(case, duration_s, seed=7)
    vel = np.gradient(theta, t, axis=0)
    renderer = EndoscopeRenderer(
        scene or SceneConfig(), background=background, seed=seed, background_seed=seed
    )
    hat = np.empty_like(theta)
    conf = np.empty(len(t))
    ms = np.empty(len(t))
    for i in range(len(t)):
        frame = renderer.render(
            theta[i, 0], theta[i, 1], vel[i, 0], vel[i, 1], frame_index=EVAL_FRAME_OFFSET + i
        )
        est = estimator.estimate(frame.image)
        hat[i] = (est.theta1_deg, est.theta2_deg)
        conf[i], ms[i] = est.confidence, est.ms
        if on_frame is not None:
            on_frame(i + 1, len(t))
    renderer.close()
    return TrajectoryEvaluation(case, background_label(background), t, theta, hat, conf, ms)


def trajectory_task(
    estimator: FourNetworkEstimator,
    index: int,
    case: str,
    background: str,
    duration_s: float,
    *,
    emit: Callable[[Any], None] | None,
) -> TrajectoryEvaluation:
    """:func:`evaluate_trajectory` as a :func:`~endoservo.parallel.run_tasks` task: emits
    ``(index, frames done, frames)`` every :data:`PROGRESS_EVERY_FRAMES` frames."""

    def report(done: int, total: int) -> None:
        if emit is not None and (done % PROGRESS_EVERY_FRAMES == 0 or done == total):
            emit((index, done, total))

    return evaluate_trajectory(estimator, case, background, duration_s, on_frame=report)


def evaluate_training_images(
    estimator: FourNetworkEstimator, db: Database, fraction: float = 1.0, seed: int = 0
) -> TrajectoryEvaluation:
    """Fig. 7(a)-(b): re-estimate the training masks X^b (a seeded subset if fraction < 1)."""
    n = len(db.xb)
    idx = np.arange(n)
    if fraction < 1.0:
        idx = np.sort(
            np.random.default_rng(seed).choice(n, max(1, int(fraction * n)), replace=False)
        )
    hat = np.empty((len(idx), 2))
    conf = np.empty(len(idx))
    ms = np.empty(len(idx))
    for row, i in enumerate(idx):
        est = estimator.estimate_mask(db.xb[i])
        hat[row] = (est.theta1_deg, est.theta2_deg)
        conf[row], ms[row] = est.confidence, est.ms
    truth = db.xb_true_deg[idx].astype(np.float64)
    return TrajectoryEvaluation("training", "all", idx.astype(np.float64), truth, hat, conf, ms)


def pose_rows(evaluations: Sequence[TrajectoryEvaluation]) -> list[dict[str, object]]:
    """The ``evaluate pose`` rows: case, background, joint, rmse_deg (+ frames, ms p50)."""
    rows: list[dict[str, object]] = []
    for ev in evaluations:
        for j, r in enumerate(ev.rmse_deg()):
            rows.append(
                {
                    "case": ev.case,
                    "background": ev.background,
                    "joint": j + 1,
                    "rmse_deg": float(r),
                    "frames": len(ev.t_s),
                    "ms_p50": float(np.median(ev.ms)),
                }
            )
    return rows


def background_label(background: str | Path) -> str:
    """A short label: the built-in name, or the file name of a user image."""
    text = str(background)
    return text if text in BUILTIN_BACKGROUNDS else Path(text).name


def figure_label(background: str | Path) -> str:
    """:func:`background_label` made safe for a file name (``tissue.png`` → ``tissue_png``)."""
    return re.sub(r"[^A-Za-z0-9_-]", "_", background_label(background))


def check_backgrounds(backgrounds: Sequence[str | Path]) -> list[str | Path]:
    """Check every background before any work: each loads, and no two share a label.

    Raises
    ------
    EndoservoError
        For an unknown name or an unreadable file (from
        :func:`~endoservo.scene.backgrounds.load_background`), or two backgrounds whose
        labels (rows, figure names) would be the same.
    """
    labels = [figure_label(b) for b in backgrounds]
    twice = sorted({str(b) for b, lab in zip(backgrounds, labels, strict=True)
                    if labels.count(lab) > 1})  # fmt: skip
    if twice:
        raise EndoservoError(
            f"backgrounds {twice} would share a label in the rows and figure names; valid: "
            "distinct built-in names and image files with distinct file names"
        )
    for bg in backgrounds:
        load_background(bg, (64, 48))
    return list(backgrounds)


def evaluate_segmentation(
    backgrounds: Sequence[str | Path],
    step_deg: float,
    config: SegmentationConfig | None = None,
    scene: SceneConfig | None = None,
    seed: int = 0,
) -> list[dict[str, object]]:
    """Mean and p10 IoU of the segmentation against the ground-truth masks, per background.

    The poses are a grid of ``step_deg`` over the paper's ranges; IoU is computed at the
    endoscope's full 640×480 resolution.
    """
    check_positive("step_deg", step_deg, high=MAX_SEGMENTATION_STEP_DEG)
    cfg = config or SegmentationConfig()
    t1 = np.arange(THETA1_RANGE_DEG[0], THETA1_RANGE_DEG[1] + 1e-9, step_deg)
    t2 = np.arange(THETA2_RANGE_DEG[0], THETA2_RANGE_DEG[1] + 1e-9, step_deg)
    rows: list[dict[str, object]] = []
    for bg in backgrounds:
        renderer = EndoscopeRenderer(
            scene or SceneConfig(), background=bg, seed=seed, background_seed=seed
        )
        scores = []
        for k, (a, b) in enumerate((a, b) for a in t1 for b in t2):
            frame = renderer.render(float(a), float(b), frame_index=EVAL_FRAME_OFFSET + k)
            scores.append(iou(segment(frame.image, cfg), frame.mask))
        renderer.close()
        s = np.asarray(scores)
        rows.append(
            {
                "background": background_label(bg),
                "iou_mean": float(s.mean()),
                "iou_p10": float(np.percentile(s, 10)),
                "iou_min": float(s.min()),
                "poses": len(s),
            }
        )
    return rows


@dataclass(frozen=True)
class StripExample:
    """One column of the example strip: what the estimator saw and what it retrieved."""

    frame: NDArray[np.uint8]
    mask: NDArray[np.bool_]
    render: NDArray[np.bool_]
    theta_true_deg: tuple[float, float]
    theta_hat_deg: tuple[float, float]


def strip_examples(
    estimator: FourNetworkEstimator,
    background: str | Path,
    poses_deg: Sequence[tuple[float, float]],
    scene: SceneConfig | None = None,
    seed: int = 0,
) -> list[StripExample]:
    """(endoscope frame, segmented mask, retrieved CAD render) at a few poses."""
    from endoservo.scene import CadRenderer

    cfg = scene or SceneConfig()
    renderer = EndoscopeRenderer(cfg, background=background, seed=seed, background_seed=seed)
    cad = CadRenderer(cfg)
    s = estimator.image_size
    out = []
    for k, (a, b) in enumerate(poses_deg):
        frame = renderer.render(a, b, frame_index=EVAL_FRAME_OFFSET + k)
        mask = segment(frame.image, estimator.segmentation, output_shape=(s, s))
        est = estimator.estimate_mask(mask)
        # the render the retrieval matched (a grid pose of X^r), not one at the refined angles
        matched = est.retrieved_deg or (est.theta1_deg, est.theta2_deg)
        render = cad.render(*matched, size=(s, s))
        out.append(
            StripExample(frame.image, mask, render, (a, b), (est.theta1_deg, est.theta2_deg))
        )
    renderer.close()
    cad.close()
    return out
