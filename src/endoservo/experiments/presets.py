"""Named presets (``quick``, ``default``, ``paper``) and the cached pose model they build.

A preset fixes the database grid, the networks and their training, and the size of the
evaluations. ``paper`` is the paper's setup exactly (1° grid over Table I's ranges, 100×100 input,
the authors' 32-64-128-256-256 net, Adam at 1e-5 decayed ×0.96 per epoch, batch 200).
``default`` is sized to finish the whole pose pipeline on a 2-core laptop CPU in under
20 minutes: a 2° training grid, 64×64 masks, a 16-32-64-64-128 net and a larger learning
rate (1e-5 does not converge in a few epochs). Its database also reaches 6–7° beyond
Table I's ranges (θ1 ∈ [−12°, 56°], θ2 ∈ [−56°, 56°]): under compensation the joint
overshoots the desired range at the reversals, and an estimator whose database stops at
the range's edge reports the edge there, so the compensator cannot see the overshoot.
``quick`` is for tests and CI. Each preset also fixes the closed loop of its Table II
(:data:`LOOP`).

Models are cached under ``$ENDOSERVO_CACHE`` (default ``./.cache/endoservo``) in a
directory named by a hash of everything that determines them, so an identical second run
reuses them, and a changed config trains a new one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from endoservo.dataset import PAPER_THETA1_SPLITS, Database, DatabaseConfig, build_database
from endoservo.embedding import SiameseConfig, TrainConfig
from endoservo.errors import EndoservoError, check_choice, check_positive, check_range
from endoservo.estimation import (
    FourNetworkEstimator,
    train_estimator,
    write_reference_distances,
)
from endoservo.estimation.estimator import training_jobs
from endoservo.experiments.pose_eval import (
    MAX_DURATION_S,
    MAX_SEGMENTATION_STEP_DEG,
    MIN_DURATION_S,
)
from endoservo.experiments.trajectories import PAPER_BENDS_DEG
from endoservo.io import ensure_output_dir, replace_dir, staging_dir

PRESET_NAMES = ("quick", "default", "paper")

#: Table II per preset: sheath bends (deg), trials per vision cell, reference-sine periods,
#: and the background the endoscope films.
LOOP: dict[str, dict[str, Any]] = {
    "quick": {"bends": (0.0, 180.0), "trials": 1, "periods": 2, "background": "colon"},
    "default": {"bends": PAPER_BENDS_DEG, "trials": 2, "periods": 7, "background": "colon"},
    "paper": {"bends": PAPER_BENDS_DEG, "trials": 7, "periods": 7, "background": "colon"},
}


@dataclass(frozen=True, kw_only=True)
class PosePreset:
    """Everything that defines a pose model and its evaluation.

    Attributes
    ----------
    name
        The preset's name.
    database
        The X^b / X^r grid, backgrounds and image size.
    model
        The SCNN architecture.
    train
        Its training.
    eval_duration_s
        Length of each evaluated trajectory (sine, teleoperation), s.
    eval_training_fraction
        Fraction of the training images X^b re-estimated for Fig. 7(a) (1 = all).
    segmentation_step_deg
        Grid step of the segmentation IoU evaluation, deg.
    theta1_splits
        The θ1 ranges (deg, inclusive) of the three θ2 networks (Table I).
    """

    name: str
    database: DatabaseConfig
    model: SiameseConfig
    train: TrainConfig
    eval_duration_s: float
    eval_training_fraction: float = 1.0
    segmentation_step_deg: float = 10.0
    theta1_splits: tuple[tuple[float, float], ...] = PAPER_THETA1_SPLITS

    def __post_init__(self) -> None:
        check_range("eval_duration_s", self.eval_duration_s, MIN_DURATION_S, MAX_DURATION_S, " s")
        check_positive("eval_training_fraction", self.eval_training_fraction, high=1.0)
        check_positive(
            "segmentation_step_deg", self.segmentation_step_deg, high=MAX_SEGMENTATION_STEP_DEG
        )
        if self.database.image_size != self.model.input_size:
            raise EndoservoError(
                f"database image_size={self.database.image_size} differs from the model's "
                f"input_size={self.model.input_size}; valid: equal sizes"
            )

    def model_hash(self) -> str:
        """Hash of the database, the architecture and the training: names the model."""
        blob = json.dumps(
            {
                "database": self.database.config_hash(),
                "model": dataclasses.asdict(self.model),
                "train": dataclasses.asdict(self.train),
                "theta1_splits": self.theta1_splits,
            },
            sort_keys=True,
            default=str,
        )
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _presets() -> dict[str, PosePreset]:
    quick = PosePreset(
        name="quick",
        database=DatabaseConfig(step_deg=10.0, backgrounds=("colon",), image_size=32),
        model=SiameseConfig(
            input_size=32, filters=(4, 8, 8, 16, 16), fc_sizes=(32,), feature_dim=16
        ),
        train=TrainConfig(lr=3e-3, epochs=3, l2_alpha=1e-3, num_threads=1),
        eval_duration_s=3.0,
        segmentation_step_deg=25.0,
    )
    default = PosePreset(
        name="default",
        database=DatabaseConfig(
            step_deg=2.0,
            image_size=64,
            theta1_range_deg=(-12.0, 56.0),
            theta2_range_deg=(-56.0, 56.0),
        ),
        theta1_splits=((-12.0, 10.0), (11.0, 30.0), (31.0, 56.0)),
        model=SiameseConfig(
            input_size=64, filters=(16, 32, 64, 64, 128), fc_sizes=(128,), feature_dim=64
        ),
        train=TrainConfig(lr=1e-3, epochs=5, l2_alpha=1e-4, num_threads=1),
        eval_duration_s=20.0,
    )
    paper = PosePreset(
        name="paper",
        database=DatabaseConfig(step_deg=1.0, image_size=100),
        model=SiameseConfig(),
        train=TrainConfig(epochs=20),
        eval_duration_s=35.0,
        segmentation_step_deg=5.0,
    )
    return {p.name: p for p in (quick, default, paper)}


PRESETS: dict[str, PosePreset] = _presets()


def get_preset(name: str) -> PosePreset:
    """The preset called ``name`` (quick, default or paper)."""
    return PRESETS[check_choice("preset", name, PRESET_NAMES)]


def cache_root() -> Path:
    """Where databases, checkpoints and models are cached."""
    return Path(os.environ.get("ENDOSERVO_CACHE", ".cache/endoservo"))


def model_dir(preset: PosePreset, root: Path | None = None) -> Path:
    """The cache directory of the preset's trained estimator."""
    return (root or cache_root()) / "models" / f"{preset.name}-{preset.model_hash()}"


def ensure_database(
    preset: PosePreset, root: Path | None = None, progress: bool = True
) -> Database:
    """Build (or load from the cache) the preset's database."""
    return build_database(preset.database, (root or cache_root()) / "databases", progress=progress)


def ensure_model(
    preset: PosePreset, root: Path | None = None, progress: bool = True, jobs: int | None = 1
) -> tuple[FourNetworkEstimator, Path, bool]:
    """Load the preset's estimator from the cache, or build the database and train it.

    Training checkpoints each network after every epoch, so an interrupted run resumes.
    The finished estimator is written to a temporary directory and renamed into place.
    ``jobs`` networks are trained at once (``None``:
    :func:`~endoservo.estimation.estimator.training_jobs`); the weights do not depend on
    it. With ``jobs > 1`` the workers are spawned processes, which re-import the calling
    script's ``__main__``: call it under ``if __name__ == "__main__":``, as the
    ``endoservo`` command does. A cached model whose record predates
    ``reference_distances`` has them measured on the preset's (cached) database and
    added to its record, once.

    Returns
    -------
    estimator, directory, built
        The estimator, its directory, and whether it was trained in this call.
    """
    root = root or cache_root()
    target = model_dir(preset, root)
    if (target / "estimator.json").is_file():
        try:
            est = FourNetworkEstimator.load(target)
        except EndoservoError as exc:
            raise EndoservoError(
                f"the cached model cannot be loaded: {exc}; delete {target} to train it again"
            ) from None
        if est.reference_distances is None:  # cached before the record kept it
            est.calibrate_distances(ensure_database(preset, root, progress).xb)
            write_reference_distances(target, est.reference_distances)  # type: ignore[arg-type]
        return est, target, False
    # the cache must take the model before the database is built and the nets trained
    ensure_output_dir(target.parent, "the model cache directory")
    db = ensure_database(preset, root, progress)
    ckpt = root / "checkpoints" / target.name
    est = train_estimator(
        db,
        preset.model,
        preset.train,
        ckpt,
        theta1_splits=preset.theta1_splits,
        progress=progress,
        jobs=training_jobs(preset.train, len(preset.theta1_splits) + 1) if jobs is None else jobs,
    )
    tmp = staging_dir(target.parent, f".{target.name}.")
    try:
        est.save(tmp, provenance={"preset": preset_summary(preset)})
        try:
            os.replace(tmp, target)
        except OSError:
            if (target / "estimator.json").is_file():
                # another process trained the same model first (the same weights): use theirs
                shutil.rmtree(tmp, ignore_errors=True)
                est = FourNetworkEstimator.load(target)
            else:  # a directory without a record (an interrupted save): replace it
                replace_dir(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    shutil.rmtree(ckpt, ignore_errors=True)
    return est, target, True


def preset_summary(preset: PosePreset) -> dict[str, Any]:
    """A JSON-ready description of the preset, for run directories."""
    return {
        "name": preset.name,
        "database": preset.database.to_dict(),
        "model": dataclasses.asdict(preset.model),
        "train": dataclasses.asdict(preset.train),
        "eval_duration_s": preset.eval_duration_s,
        "model_hash": preset.model_hash(),
    }
