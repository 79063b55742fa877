"""Inputs of the Fig. 7 and segmentation evaluations, and of the presets that set them."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from endoservo.errors import EndoservoError
from endoservo.experiments.pose_eval import (
    CAMERA_RATE_HZ,
    case_trajectory,
    evaluate_segmentation,
)
from endoservo.experiments.presets import get_preset
from endoservo.experiments.trajectories import SineTrajectory


@pytest.mark.parametrize(
    ("call", "match"),
    [
        # a misspelled case ran the teleop trajectory under its name
        (lambda: case_trajectory("bogus", 3.0), r"case='bogus' is unknown; valid: sine, teleop"),
        # 0 or 1 frames failed in np.gradient with an IndexError
        (lambda: case_trajectory("sine", 0.02), r"duration_s=0.02 s is out of range; valid"),
        # a zero step divided by zero, NaN failed in np.arange, a negative one in percentile
        (lambda: evaluate_segmentation(["colon"], 0.0), r"step_deg=0.0 is out of range"),
        (lambda: evaluate_segmentation(["colon"], float("nan")), r"step_deg=nan is not finite"),
        (lambda: evaluate_segmentation(["colon"], -5.0), r"step_deg=-5.0 is out of range"),
    ],
)
def test_bad_evaluation_inputs_are_named(call, match) -> None:
    with pytest.raises(EndoservoError, match=match):
        call()


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("eval_duration_s", 0.02, r"eval_duration_s=0.02 s is out of range"),
        ("eval_training_fraction", 7.0, r"eval_training_fraction=7.0 is out of range"),
        ("segmentation_step_deg", 0.0, r"segmentation_step_deg=0.0 is out of range"),
    ],
)
def test_a_preset_refuses_evaluations_that_cannot_run(field, value, match) -> None:
    with pytest.raises(EndoservoError, match=match):
        dataclasses.replace(get_preset("quick"), **{field: value})


def test_the_shortest_cases_have_two_frames_at_the_camera_rate() -> None:
    for case in ("sine", "teleop"):
        t, theta = case_trajectory(case, 2.0 / CAMERA_RATE_HZ)
        assert t.shape == (2,) and theta.shape == (2, 2)
        np.testing.assert_allclose(np.diff(t), 1.0 / CAMERA_RATE_HZ)


def test_the_sine_case_is_the_reference_sine_from_rest() -> None:
    """Every frame from t = 1/30 s counts, the blend-in period included (documented)."""
    t, theta = case_trajectory("sine", 20.0)
    ref_t, ref = SineTrajectory(periods=4).sample(1.0 / CAMERA_RATE_HZ)
    assert len(t) == 600 and t[0] == pytest.approx(1.0 / CAMERA_RATE_HZ)
    np.testing.assert_array_equal(theta, ref[: len(t)])
    np.testing.assert_array_equal(t, ref_t[: len(t)])


def test_the_training_case_is_scored_against_the_frames_true_angles() -> None:
    """Fig. 7's training case compares the estimate with the true angle each X^b frame
    shows, not its grid label: an estimator that returns the grid label exactly still
    errs by the pose scatter, in closed form."""
    from types import SimpleNamespace

    from endoservo.dataset import Database, DatabaseConfig
    from endoservo.experiments.pose_eval import evaluate_training_images

    cfg = DatabaseConfig(step_deg=25.0, theta1_range_deg=(0, 25), theta2_range_deg=(-25, 25),
                         backgrounds=("colon",), image_size=8)  # fmt: skip
    grid = np.array([(a, b) for a in cfg.theta1_grid for b in cfg.theta2_grid])
    offset = np.array([[0.3, -0.6], [-0.2, 0.8], [0.45, 0.0], [0.0, -0.3], [-0.4, 0.1],
                       [0.6, 0.5]])  # fmt: skip
    masks = np.zeros((len(grid), 8, 8), bool)
    for i in range(len(grid)):
        masks[i, 0, i] = True  # each row says which grid pose it is
    labels = grid + offset / 2  # (pairing snaps these back to the grid)
    db = Database(masks, labels, grid + offset, np.zeros(len(grid), np.int64), masks.copy(),
                  grid, cfg)  # fmt: skip

    class OnTheGrid:
        def estimate_mask(self, mask: np.ndarray) -> SimpleNamespace:
            t1, t2 = grid[int(np.flatnonzero(mask[0])[0])]
            return SimpleNamespace(theta1_deg=t1, theta2_deg=t2, confidence=1.0, ms=0.1)

    ev = evaluate_training_images(OnTheGrid(), db)  # type: ignore[arg-type]
    np.testing.assert_array_equal(ev.theta_true_deg, grid + offset)
    np.testing.assert_allclose(ev.rmse_deg(), np.sqrt(np.mean(offset**2, axis=0)))
