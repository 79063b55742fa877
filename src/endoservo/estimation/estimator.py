"""The four-network pose estimator of paper §II-C (strategy of Fig. 6).

``estimate(frame)``: segment the frame -> embed the mask with N_theta1 -> the nearest CAD
render (over X^r at theta2 = 0) gives theta1_hat -> pick N_theta2^k whose theta1 split
holds theta1_hat -> embed with it -> the nearest render among X^r at theta1^r =
theta1_hat gives theta2_hat.

Sub-grid refinement
-------------------
The nearest render is a grid point, so on its own the estimate is quantised to the grid
step s (an RMS error of s/√12 ≈ 0.58° on the default 2° grid, even when every match is
right). With ``subgrid=True`` (the default) each angle is then refined along its grid
line, as sub-pixel matching refines a disparity: the squared feature distances
d_-, d_0, d_+ of the frame to the nearest render and to its two neighbours on the line
(θ1 ± s at θ2 = 0 for θ1; θ2 ± s at θ1 = θ1_hat for θ2) are fitted with a parabola
in the angle, and its vertex is the estimate (:func:`parabola_vertex_deg`). The nearest
render has the smallest distance, so the parabola opens upwards and its vertex lies
within half a step of the grid point; it is clipped there. At the end of a line (no
neighbour on one side) the grid angle is kept.

θ2 is then refined across θ1 as well (:func:`between_lines_deg`). Its line is the one at
the *grid* θ1_hat, while the frame's θ1 lies between grid lines, and the distal link's
silhouette depends on both angles: read on the line at θ1_hat alone, θ2 takes a bias
that grows with the distance of the refined θ1 from that line. So θ2 is read on the
neighbouring line on the refined θ1's side too (its nearest render, refined the same
way), and the two readings are interpolated linearly at the refined θ1, as a bilinear
interpolation in the (θ1, θ2) grid. For an embedding linear in both angles this is
exact where a single line is not (``tests/estimation/test_estimator.py``). At the end
of a split's lines the single reading is kept.

The retrieval and the confidence are unchanged by either step. On the default preset,
over 300 static poses per background uniform over Table I's ranges
(``scripts/pose_accuracy_map.py``), the refinement along the lines takes θ1 / θ2's RMSE
on colon from 0.84 / 1.21° to 0.58 / 1.04°, and the step across θ1 takes θ2's from
1.04 to 1.03° on colon, 1.40 to 1.39° on stomach and 1.61 to 1.55° on larynx (its p99
from 2.74 / 5.05 / 5.16° to 2.48 / 5.05 / 4.59°).

Confidence
----------
With d1, d2 the Euclidean feature distances (feature units) of the two retrievals and m
the contrastive margin the nets were trained with, ``confidence = exp(-max(d1, d2) / m)``
in (0, 1]: 1 for an exact feature match, exp(-1) ~ 0.37 at the margin (where the loss
places false pairs), and 0 when the frame holds no instrument (empty mask).

Match distances
---------------
Every estimate also carries d1 and d2 themselves (:attr:`PoseEstimate.distances`) and,
when the estimator knows its own scale, their ratios to it
(:attr:`PoseEstimate.distance_ratios`): d_j over the median d_j of the training frames
X^b, which :func:`train_estimator` measures (:meth:`FourNetworkEstimator.
calibrate_distances`) and ``estimator.json`` keeps as ``reference_distances``. A ratio
near 1 is a frame matched as well as a typical training frame; a tissue the nets find
harder sits higher (on the default preset the training frames' median d2 is 0.088 on
colon and stomach and 0.124 on larynx, against 0.097 over all three and 0.098 over the
every-third frame the calibration reads). The confidence
folds both retrievals into one number, through max(d1, d2), and tracks θ2's error only
weakly; the ratio of θ2's own retrieval is what vision-observer-pid weights vision by
(:class:`~endoservo.control.ObserverConfig`, ``distance_noise_exponent``).

Saved layout
------------
A directory holding ``theta1/`` and ``theta2_<k>/`` (each a
:func:`~endoservo.embedding.save_model` directory: safetensors + JSON),
``features.safetensors`` (the precomputed CAD features and labels of every net) and
``estimator.json`` (format, version, splits, margin, segmentation config, index backend,
``subgrid``, image size, ``reference_distances`` (absent in records written before it
existed), the SHA-256 of the features file and of each net's weights, and
``provenance``: what the caller says produced it, e.g. the preset's database grid,
architecture and training config, which ``ensure_model`` records).
``save`` removes an existing ``estimator.json`` first and writes it last, so a save
interrupted over an earlier estimator leaves a directory that ``load`` refuses, never a
mix of two saves.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from safetensors import SafetensorError
from safetensors.numpy import load as st_load
from safetensors.numpy import save as st_save

from endoservo import __version__
from endoservo.dataset.database import (
    PAPER_THETA1_SPLITS,
    Database,
    check_splits,
    format_angles,
    in_split,
    paper_datasets,
    uncovered_theta1,
)
from endoservo.embedding import (
    SiameseConfig,
    SiameseNet,
    TrainConfig,
    WeightsMismatchError,
    embed_masks,
    load_model,
    save_model,
    saved_weights_sha256,
    train_siamese,
)
from endoservo.errors import EndoservoError, check_int, check_positive
from endoservo.io import (
    ensure_output_dir,
    read_bytes,
    read_format_record,
    write_bytes_atomic,
    write_json_atomic,
)
from endoservo.parallel import run_tasks, worker_count
from endoservo.retrieval import make_index
from endoservo.vision import SegmentationConfig, segment

__all__ = [
    "ESTIMATOR_FORMAT",
    "FourNetworkEstimator",
    "PoseEstimate",
    "train_estimator",
    "write_reference_distances",
]

ESTIMATOR_FORMAT = "endoservo.four-network-estimator"
_FORMAT_VERSION = 1
_META = "estimator.json"
_FEATURES = "features.safetensors"
_EPS = 1e-6


@dataclass(frozen=True)
class PoseEstimate:
    """One estimate.

    Attributes
    ----------
    theta1_deg, theta2_deg
        Estimated joint angles, deg: the labels of the nearest CAD renders, refined
        between grid angles when the estimator's ``subgrid`` is on.
    confidence
        In [0, 1]; see the module docstring.
    ms
        Wall time of the estimate, milliseconds.
    retrieved_deg
        The grid angles (θ1, θ2) of the CAD render the θ2 network matched: what the
        retrieval found, before any sub-grid refinement (None if not recorded).
    distances
        Feature distances (d1, d2) of the θ1 and θ2 retrievals to their nearest CAD
        renders, feature units (None if not recorded).
    distance_ratios
        ``distances`` over the estimator's ``reference_distances`` (-): 1 for a frame
        matched as well as the median training frame (None when the estimator has no
        reference).
    """

    theta1_deg: float
    theta2_deg: float
    confidence: float
    ms: float
    retrieved_deg: tuple[float, float] | None = None
    distances: tuple[float, float] | None = None
    distance_ratios: tuple[float, float] | None = None


def parabola_vertex_deg(angles_deg: np.ndarray, sq_dist: np.ndarray) -> float:
    """Sub-grid angle from three grid angles and their squared feature distances.

    Parameters
    ----------
    angles_deg
        (3,) increasing grid angles x_-, x_0, x_+ (deg); x_0 is the nearest render's.
    sq_dist
        (3,) squared feature distances at those angles; the middle one is the smallest.

    Returns
    -------
    float
        The vertex of the parabola through the three points, clipped to the half-steps
        around x_0 (deg); x_0 when the points are collinear or the parabola is not convex.
    """
    (a, b, c), (ya, yb, yc) = angles_deg, sq_dist
    num = (b - a) ** 2 * (yb - yc) - (b - c) ** 2 * (yb - ya)
    den = (b - a) * (yb - yc) - (b - c) * (yb - ya)
    # the curvature is ∝ -den: < 0 opens upwards. Non-finite: NaN, or a distance that
    # overflowed float32 (den = -inf passes the sign test and inf / inf is NaN)
    if not (den < 0.0 and math.isfinite(den) and math.isfinite(num)):
        return float(b)
    x = b - 0.5 * num / den
    return float(min(max(x, 0.5 * (a + b)), 0.5 * (b + c)))


@dataclass(frozen=True)
class _GridLine:
    """The CAD features along one grid line, sorted by its angle (for the refinement)."""

    angles_deg: np.ndarray
    features: np.ndarray

    @classmethod
    def of(cls, angles_deg: np.ndarray, features: np.ndarray) -> _GridLine:
        order = np.argsort(angles_deg, kind="stable")
        return cls(np.ascontiguousarray(angles_deg[order]), np.ascontiguousarray(features[order]))

    def refine(self, feature: np.ndarray, angle_deg: float) -> float:
        """``angle_deg`` (the nearest render's) refined with ``feature`` (D,)."""
        i = int(np.searchsorted(self.angles_deg, angle_deg - _EPS))
        n = self.angles_deg.size
        if i <= 0 or i >= n - 1 or abs(self.angles_deg[i] - angle_deg) > _EPS:
            return angle_deg
        diff = self.features[i - 1 : i + 2] - feature
        sq_dist = np.einsum("ij,ij->i", diff, diff)
        return parabola_vertex_deg(self.angles_deg[i - 1 : i + 2], sq_dist)

    def nearest_deg(self, feature: np.ndarray) -> float:
        """The angle of the line's render nearest to ``feature`` (D,), refined."""
        diff = self.features - feature
        i = int(np.argmin(np.einsum("ij,ij->i", diff, diff)))
        return self.refine(feature, float(self.angles_deg[i]))


def between_lines_deg(
    lines: dict[float, _GridLine],
    theta1_keys_deg: np.ndarray,
    key_deg: float,
    theta1_deg: float,
    feature: np.ndarray,
    theta2_deg: float,
) -> float:
    """θ2 interpolated between the two θ1 lines that bracket the refined θ1.

    Parameters
    ----------
    lines
        One split's θ2 grid lines, keyed by their θ1 (deg, rounded to 1e-6).
    theta1_keys_deg
        The sorted keys of ``lines``.
    key_deg
        The θ1 of the line θ2 was read on (the grid θ1_hat), deg.
    theta1_deg
        θ1_hat refined between grid angles, deg.
    feature
        (D,) the frame's θ2 feature.
    theta2_deg
        θ2 read on the line at ``key_deg`` (refined along it), deg.

    Returns
    -------
    float
        ``(1 − w)·theta2_deg + w·θ2_n``, with θ2_n read on the neighbouring line on the
        side of ``theta1_deg`` and ``w`` the fraction of the way to it, deg;
        ``theta2_deg`` when ``theta1_deg`` is on the line, ``key_deg`` is not one of the
        keys, or the line has no neighbour on that side.
    """
    offset = theta1_deg - key_deg
    n = theta1_keys_deg.size
    i = int(np.searchsorted(theta1_keys_deg, key_deg - _EPS))
    j = i + 1 if offset > 0.0 else i - 1
    if abs(offset) < _EPS or i >= n or abs(theta1_keys_deg[i] - key_deg) > _EPS or not 0 <= j < n:
        return theta2_deg
    other = float(theta1_keys_deg[j])
    w = offset / (other - key_deg)
    if not 0.0 < w <= 1.0:  # the refined θ1 is not between the two lines
        return theta2_deg
    return (1.0 - w) * theta2_deg + w * lines[other].nearest_deg(feature)


def _check_reference(value: object) -> tuple[float, float] | None:
    """``reference_distances`` as two finite positive floats, or None."""
    if value is None:
        return None
    if (
        not isinstance(value, tuple | list)
        or len(value) != 2
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        or not all(math.isfinite(v) and v > 0 for v in value)
    ):
        raise EndoservoError(
            f"reference_distances={value!r} is not two finite distances > 0 (d1, d2) or None"
        )
    return (float(value[0]), float(value[1]))


def _reference_from_record(record: dict[str, Any]) -> tuple[float, float] | None:
    """The record's ``reference_distances`` (None when absent: records written before it)."""
    value = record.get("reference_distances")
    return tuple(value) if isinstance(value, list) else value  # type: ignore[return-value]


def _check_frame(frame: object) -> np.ndarray:
    if not isinstance(frame, np.ndarray):
        raise EndoservoError(
            f"frame is a {type(frame).__name__}; expected a numpy uint8 image (H, W, 3)"
        )
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise EndoservoError(
            f"frame has shape {frame.shape}; expected an RGB image (H, W, 3) with 3 channels"
        )
    if frame.shape[0] == 0 or frame.shape[1] == 0:
        raise EndoservoError(f"frame has shape {frame.shape}; the image is empty")
    if frame.dtype != np.uint8:
        raise EndoservoError(f"frame has dtype {frame.dtype}; expected uint8")
    return frame


class FourNetworkEstimator:
    """N_theta1 and N_theta2^1..K with their precomputed CAD feature indexes.

    Parameters
    ----------
    theta1_net
        N_theta1.
    theta2_nets
        N_theta2^k, one per split.
    xr, xr_labels
        (M, S, S) bool CAD renders and their (M, 2) nominal angles, deg. Only their
        features are kept.
    theta1_splits
        Inclusive theta1 range (deg) of each theta2 net.
    margin
        Contrastive margin of training (feature units), for the confidence.
    segmentation
        Segmentation parameters (those the database was built with).
    index
        Retrieval backend (:func:`~endoservo.retrieval.make_index`).
    subgrid
        Refine each angle between grid angles (module docstring); False returns the
        nearest render's grid angles, as the paper does.
    reference_distances
        The median feature distances (d1, d2) of the training frames' retrievals, the
        scale of :attr:`PoseEstimate.distance_ratios` (module docstring); ``None``:
        unknown until :meth:`calibrate_distances` measures it.
    """

    def __init__(
        self,
        theta1_net: SiameseNet,
        theta2_nets: tuple[SiameseNet, ...] | list[SiameseNet],
        xr: np.ndarray | None,
        xr_labels: np.ndarray | None,
        theta1_splits: tuple[tuple[float, float], ...] = PAPER_THETA1_SPLITS,
        margin: float = 1.0,
        segmentation: SegmentationConfig | None = None,
        index: str = "kdtree",
        subgrid: bool = True,
        *,
        reference_distances: tuple[float, float] | None = None,
        _features: dict[str, np.ndarray] | None = None,
    ) -> None:
        if not isinstance(subgrid, bool):
            raise EndoservoError(f"subgrid={subgrid!r} is not a bool; valid: True or False")
        self.subgrid = subgrid
        self.reference_distances = _check_reference(reference_distances)
        self.theta1_splits = check_splits(theta1_splits)
        nets = [theta1_net, *theta2_nets]
        for i, net in enumerate(nets):
            if not isinstance(net, SiameseNet):
                raise EndoservoError(f"network {i} is a {type(net).__name__}; expected SiameseNet")
        if len(theta2_nets) != len(self.theta1_splits):
            raise EndoservoError(
                f"{len(theta2_nets)} theta2 networks for {len(self.theta1_splits)} splits; "
                "valid: one per split"
            )
        sizes = {net.config.input_size for net in nets}
        if len(sizes) != 1:
            raise EndoservoError(f"the networks have different input sizes {sorted(sizes)}")
        self.image_size = sizes.pop()
        self.theta1_net = theta1_net
        self.theta2_nets = tuple(theta2_nets)
        self.margin = check_positive("margin", margin)
        if segmentation is not None and not isinstance(segmentation, SegmentationConfig):
            raise EndoservoError(
                f"segmentation={segmentation!r} is not a SegmentationConfig (or None)"
            )
        self.segmentation = SegmentationConfig() if segmentation is None else segmentation
        self.index_backend = index
        self.features = _features if _features is not None else self._embed(xr, xr_labels)
        self._check_coverage()
        self._build_indexes()
        #: Wall time (ms) of each stage of the last estimate.
        self.last_stage_ms: dict[str, float] = {}

    # ------------------------------------------------------------------ construction

    def _embed(self, xr: np.ndarray | None, xr_labels: np.ndarray | None) -> dict[str, np.ndarray]:
        if not isinstance(xr, np.ndarray) or not isinstance(xr_labels, np.ndarray):
            raise EndoservoError("xr and xr_labels must be numpy arrays (M, S, S) and (M, 2)")
        if xr_labels.shape != (xr.shape[0], 2):
            raise EndoservoError(f"xr_labels has shape {xr_labels.shape}; expected (M, 2)")
        out: dict[str, np.ndarray] = {}
        zero = np.abs(xr_labels[:, 1]) < _EPS
        if not zero.any():
            raise EndoservoError("X^r has no render at theta2 = 0 deg; N_theta1 needs them")
        out["theta1.features"] = embed_masks(self.theta1_net, xr[zero])
        out["theta1.labels"] = xr_labels[zero].astype(np.float64)
        pairs = zip(self.theta2_nets, self.theta1_splits, strict=True)
        for k, (net, split) in enumerate(pairs, start=1):
            rows = in_split(xr_labels[:, 0], split)
            if not rows.any():
                raise EndoservoError(f"theta1 split {split} holds no CAD render")
            out[f"theta2_{k}.features"] = embed_masks(net, xr[rows])
            out[f"theta2_{k}.labels"] = xr_labels[rows].astype(np.float64)
        return out

    def _check_coverage(self) -> None:
        """Every theta1 that N_theta1 can return has its split's theta2 renders.

        theta2 is searched among the renders of split k at theta1 = theta1_hat, so each
        theta1 of the theta1 renders must lie in a split, and that split's theta2 set
        must hold renders at it (and none outside the split). A set that breaks this
        (splits with a gap, or a saved record whose splits do not match its features)
        would answer theta2 from another theta1's renders, silently.
        """
        splits = self.theta1_splits
        t1 = np.unique(np.round(self.features["theta1.labels"][:, 0], 6))
        outside = uncovered_theta1(t1, splits)
        if outside.size:
            raise EndoservoError(
                f"theta1_splits={splits} leave the CAD renders at theta1 = "
                f"{format_angles(outside)} deg outside every split; valid: splits covering "
                f"every theta1 of the database ({t1[0]:g} to {t1[-1]:g} deg)"
            )
        for k, split in enumerate(splits, start=1):
            have = np.unique(np.round(self.features[f"theta2_{k}.labels"][:, 0], 6))
            stray = have[~in_split(have, split)]
            missing = np.setdiff1d(t1[in_split(t1, split)], have)
            if stray.size or missing.size:
                raise EndoservoError(
                    f"the theta2_{k} features do not match theta1 split {split}: renders at "
                    f"theta1 = {format_angles(stray) or 'none'} deg lie outside it and "
                    f"{format_angles(missing) or 'none'} deg inside it have none; the splits and "
                    "the features come from different estimators"
                )

    def _build_indexes(self) -> None:
        f = self.features
        self._theta1_index = make_index(self.index_backend).build(
            f["theta1.features"], f["theta1.labels"]
        )
        self._theta1_line = _GridLine.of(f["theta1.labels"][:, 0], f["theta1.features"])
        self._theta2_index: list[dict[float, Any]] = []
        self._theta2_lines: list[dict[float, _GridLine]] = []
        self._theta2_keys: list[np.ndarray] = []
        for k in range(1, len(self.theta2_nets) + 1):
            feats, labels = f[f"theta2_{k}.features"], f[f"theta2_{k}.labels"]
            per: dict[float, Any] = {}
            lines: dict[float, _GridLine] = {}
            for t1 in np.unique(labels[:, 0]):
                rows = np.abs(labels[:, 0] - t1) < _EPS
                key = round(float(t1), 6)
                per[key] = make_index(self.index_backend).build(feats[rows], labels[rows])
                lines[key] = _GridLine.of(labels[rows, 1], feats[rows])
            self._theta2_index.append(per)
            self._theta2_lines.append(lines)
            self._theta2_keys.append(np.array(sorted(lines)))

    # ------------------------------------------------------------------ inference

    def split_of(self, theta1_deg: float) -> int:
        """0-based index of the theta2 net for ``theta1_deg`` (the split holding it, else
        the nearest split)."""
        dist = [
            0.0
            if lo - _EPS <= theta1_deg <= hi + _EPS
            else min(abs(theta1_deg - lo), abs(theta1_deg - hi))
            for lo, hi in self.theta1_splits
        ]
        return int(np.argmin(dist))

    def estimate(self, frame: np.ndarray) -> PoseEstimate:
        """Estimate the joint angles from one endoscope frame.

        Parameters
        ----------
        frame
            (H, W, 3) uint8 RGB image.

        Returns
        -------
        PoseEstimate
            Angles in deg (the nearest CAD renders' grid labels, refined between grid
            angles when :attr:`subgrid` is on), confidence in [0, 1] and the time taken
            in ms.

        Raises
        ------
        EndoservoError
            If ``frame`` is not a non-empty (H, W, 3) uint8 numpy array.
        """
        t0 = time.perf_counter()
        frame = _check_frame(frame)
        s = self.image_size
        mask = segment(frame, self.segmentation, output_shape=(s, s))
        t_seg = time.perf_counter()
        est = self.estimate_mask(mask)
        self.last_stage_ms = {"segmentation": (t_seg - t0) * 1e3, **self.last_stage_ms}
        return replace(est, ms=(time.perf_counter() - t0) * 1e3)

    def estimate_mask(self, mask: np.ndarray) -> PoseEstimate:
        """Estimate the joint angles from a binary mask already at the nets' input size.

        This is the estimator without its segmentation stage: what the paper's Fig. 7(a)
        evaluates on the training images X^b. The time of each stage of the last call is
        left in :attr:`last_stage_ms` (ms).
        """
        s = self.image_size
        m = np.asarray(mask)
        if m.shape != (s, s) or m.dtype != np.bool_:
            raise EndoservoError(
                f"mask has shape {m.shape} and dtype {m.dtype}; expected bool ({s}, {s})"
            )
        t0 = time.perf_counter()
        f1 = embed_masks(self.theta1_net, m[None])
        t1 = time.perf_counter()
        r1 = self._theta1_index.query(f1, 1)
        theta1 = float(r1.nearest_labels[0, 0])
        k = self.split_of(theta1)
        per = self._theta2_index[k]
        key = round(theta1, 6)
        if key not in per:  # theta1_hat outside split k's renders: nearest available
            key = min(per, key=lambda t: abs(t - theta1))
        t2 = time.perf_counter()
        f2 = embed_masks(self.theta2_nets[k], m[None])
        t3 = time.perf_counter()
        r2 = per[key].query(f2, 1)
        theta2 = float(r2.nearest_labels[0, 1])
        t4 = time.perf_counter()
        if self.subgrid:
            theta2 = self._theta2_lines[k][key].refine(f2[0], theta2)
            grid1, theta1 = theta1, self._theta1_line.refine(f1[0], theta1)
            if key == round(grid1, 6):  # not when the split lacks theta1_hat's line
                theta2 = between_lines_deg(
                    self._theta2_lines[k], self._theta2_keys[k], key, theta1, f2[0], theta2
                )
        t5 = time.perf_counter()
        d1, d2 = float(r1.distances[0, 0]), float(r2.distances[0, 0])
        conf = float(np.exp(-max(d1, d2) / self.margin)) if m.any() else 0.0
        ref = self.reference_distances
        ratios = None if ref is None else (d1 / ref[0], d2 / ref[1])
        self.last_stage_ms = {
            "embed_theta1": (t1 - t0) * 1e3,
            "search_theta1": (t2 - t1) * 1e3,
            f"embed_theta2_{k + 1}": (t3 - t2) * 1e3,
            "search_theta2": (t4 - t3) * 1e3,
            "subgrid": (t5 - t4) * 1e3,
        }
        retrieved = (float(r2.nearest_labels[0, 0]), float(r2.nearest_labels[0, 1]))
        return PoseEstimate(theta1, theta2, conf, (t5 - t0) * 1e3, retrieved, (d1, d2), ratios)

    def calibrate_distances(self, masks: np.ndarray, max_frames: int = 2000) -> tuple[float, float]:
        """Measure :attr:`reference_distances` on training masks and keep it.

        Parameters
        ----------
        masks
            (N, S, S) bool masks the nets were trained on (the database's X^b).
        max_frames
            At most this many masks are estimated: every k-th non-empty one, k the
            smallest stride that keeps to the bound. On the default preset (5985 masks,
            every 3rd, 10 s on 2 cores) the medians are 0.0958 / 0.0982 against 0.0994 /
            0.0969 over all the masks (d1 3.6 % below, d2 1.4 % above; a fixed stride
            samples the pose grid regularly, which is the likely cause).
            vision-observer-pid's weighting was tuned with this reference.

        Returns
        -------
        tuple[float, float]
            The median (d1, d2) over the non-empty masks, feature units.

        Raises
        ------
        EndoservoError
            If ``masks`` is not (N, S, S) bool or holds no non-empty mask.
        """
        s = self.image_size
        m = np.asarray(masks)
        if m.ndim != 3 or m.shape[1:] != (s, s) or m.dtype != np.bool_:
            raise EndoservoError(
                f"masks has shape {m.shape} and dtype {m.dtype}; expected bool (N, {s}, {s})"
            )
        check_int("max_frames", max_frames, 1)
        rows = np.flatnonzero(m.reshape(len(m), -1).any(axis=1))
        if rows.size == 0:
            raise EndoservoError(f"masks holds no non-empty mask among its {len(m)}")
        rows = rows[:: -(-rows.size // max_frames)]
        dist = np.array([self.estimate_mask(m[i]).distances for i in rows])
        ref = (float(np.median(dist[:, 0])), float(np.median(dist[:, 1])))
        self.reference_distances = _check_reference(ref)
        return ref

    # ------------------------------------------------------------------ files

    def _net_dirs(self) -> list[str]:
        return ["theta1"] + [f"theta2_{k}" for k in range(1, len(self.theta2_nets) + 1)]

    def save(self, path_dir: str | Path, provenance: dict[str, Any] | None = None) -> Path:
        """Write the estimator to ``path_dir`` (see the module docstring); returns it.

        ``provenance`` (JSON-serialisable) is stored as the record's ``provenance``, for a
        reader of the directory; :meth:`load` does not need it.
        """
        provenance = {} if provenance is None else provenance
        try:  # before anything is removed or written
            json.dumps(provenance)
        except (TypeError, ValueError) as exc:
            raise EndoservoError(f"provenance is not JSON-serialisable: {exc}") from None
        directory = ensure_output_dir(path_dir, "path_dir")
        # The record is written last and vouches for every file: until then a directory
        # being overwritten holds no record, so an interrupted save is never loaded.
        (directory / _META).unlink(missing_ok=True)
        nets_sha256 = []
        for name, net in zip(self._net_dirs(), (self.theta1_net, *self.theta2_nets), strict=True):
            save_model(directory / name, net, metadata={"estimator_net": name})
            nets_sha256.append(saved_weights_sha256(directory / name))
        data = st_save({k: np.ascontiguousarray(v) for k, v in self.features.items()})
        write_bytes_atomic(directory / _FEATURES, data)
        record = {
            "format": ESTIMATOR_FORMAT,
            "format_version": _FORMAT_VERSION,
            "endoservo_version": __version__,
            "nets": self._net_dirs(),
            "theta1_splits_deg": [list(s) for s in self.theta1_splits],
            "margin": self.margin,
            "image_size": self.image_size,
            "index": self.index_backend,
            "subgrid": self.subgrid,
            "reference_distances": None
            if self.reference_distances is None
            else list(self.reference_distances),
            "segmentation": asdict(self.segmentation),
            "features_sha256": hashlib.sha256(data).hexdigest(),
            "nets_sha256": nets_sha256,
            "provenance": provenance,
        }
        write_json_atomic(directory / _META, record)
        return directory

    @classmethod
    def load(cls, path_dir: str | Path) -> FourNetworkEstimator:
        """Load an estimator written by :meth:`save`.

        Raises
        ------
        EndoservoError
            If the directory or any file is missing or corrupt.
        """
        directory = Path(path_dir)
        if directory.exists() and not directory.is_dir():
            raise EndoservoError(f"estimator directory {directory} is a file; valid: a directory")
        if not directory.is_dir():
            raise EndoservoError(f"estimator directory {directory} does not exist")
        meta = directory / _META
        record = read_format_record(
            meta, ESTIMATOR_FORMAT, _FORMAT_VERSION, "not a saved estimator"
        )
        try:
            names = record["nets"]
            if (
                not isinstance(names, list)
                or not names
                or not all(isinstance(n, str) and n for n in names)
            ):
                raise EndoservoError(
                    f"{meta} is corrupted: nets={names!r}; valid: a list of net directory "
                    "names, θ1's first"
                )
            # Each net's bytes match its own model.json (checked by load_model); the nets
            # must also be the ones this record was written with (records written before
            # nets_sha256 existed have no list, and their directories were never
            # overwritten: the cache saves into a fresh directory).
            wanted = record.get("nets_sha256", [None] * len(names))
            if not isinstance(wanted, list) or len(wanted) != len(names):
                raise EndoservoError(
                    f"{meta} is corrupted: nets_sha256={wanted!r}; valid: one hash per net"
                )
            nets = []
            for name, want in zip(names, wanted, strict=True):
                try:
                    nets.append(load_model(directory / name, expected_weights_sha256=want)[0])
                except WeightsMismatchError:
                    raise EndoservoError(
                        f"{directory / name} is not the net {meta} was saved with "
                        "(SHA-256 mismatch); the directory mixes two saves"
                    ) from None
            feat_path = directory / _FEATURES
            if not feat_path.is_file():
                raise EndoservoError(f"{feat_path} does not exist")
            data = read_bytes(feat_path)
            if hashlib.sha256(data).hexdigest() != record["features_sha256"]:
                raise EndoservoError(f"{feat_path} is corrupted (SHA-256 mismatch)")
            features = st_load(data)
            try:  # a bad value in the record: name the file
                est = cls(
                    nets[0],
                    nets[1:],
                    None,
                    None,
                    theta1_splits=tuple(tuple(s) for s in record["theta1_splits_deg"]),
                    margin=record["margin"],
                    segmentation=SegmentationConfig(**record["segmentation"]),
                    index=record["index"],
                    subgrid=record.get("subgrid", True),  # absent before sub-grid refinement
                    reference_distances=_reference_from_record(record),
                    _features=features,
                )
            except EndoservoError as exc:
                raise EndoservoError(f"{meta} is corrupted: {exc}") from None
            if record["image_size"] != est.image_size:
                raise EndoservoError(
                    f"{meta} is corrupted: image_size={record['image_size']!r}, but its nets "
                    f"take {est.image_size} px masks"
                )
            return est
        except EndoservoError:
            raise
        except (KeyError, TypeError, ValueError, SafetensorError) as exc:
            raise EndoservoError(f"{directory} is corrupted ({exc!r})") from None


def write_reference_distances(path_dir: str | Path, reference: tuple[float, float]) -> None:
    """Add ``reference_distances`` to the record of an estimator saved without it.

    The record is rewritten atomically with every other key unchanged, so the nets and
    features it vouches for stay as they are (:meth:`FourNetworkEstimator.load` checks
    them against it). For caches written before the record had the key.

    Raises
    ------
    EndoservoError
        If ``path_dir`` holds no saved estimator, or ``reference`` is not two finite
        distances > 0.
    """
    meta = Path(path_dir) / _META
    record = read_format_record(meta, ESTIMATOR_FORMAT, _FORMAT_VERSION, "not a saved estimator")
    record["reference_distances"] = list(_check_reference(reference))  # type: ignore[arg-type]
    write_json_atomic(meta, record)


def saved_sha256(path_dir: str | Path) -> dict[str, str]:
    """The SHA-256 of each net's weights and of the CAD features of a saved estimator.

    Read from its ``estimator.json``, which :meth:`FourNetworkEstimator.load` checks the
    files against. Two machines that trained a preset into the same weights give the
    same hashes, so ``results.json`` carries them.

    Returns
    -------
    dict[str, str]
        ``{"theta1": ..., "theta2_1": ..., ..., "features": ...}``, 64 hex digits each.

    Raises
    ------
    EndoservoError
        If ``estimator.json`` is missing, of another format, or has no hash per net.
    """
    meta = Path(path_dir) / _META
    record = read_format_record(meta, ESTIMATOR_FORMAT, _FORMAT_VERSION, "not a saved estimator")
    names, hashes = record.get("nets"), record.get("nets_sha256")
    features = record.get("features_sha256")
    if (
        not isinstance(names, list)
        or not isinstance(hashes, list)
        or len(names) != len(hashes)
        or not all(isinstance(x, str) for x in [*names, *hashes, features])
    ):
        raise EndoservoError(
            f"{meta} has no SHA-256 per net (nets_sha256={hashes!r}); valid: one hash per "
            "net and features_sha256, as save() writes them"
        )
    return {**dict(zip(names, hashes, strict=True)), "features": features}


def training_jobs(train_config: TrainConfig, n_nets: int) -> int:
    """How many of ``n_nets`` networks to train at once (:func:`~endoservo.parallel.
    worker_count` with ``train_config.num_threads`` threads each): 2 on a 2-core machine
    for the single-threaded ``quick`` and ``default`` presets, 1 for the ``paper`` preset,
    whose training uses every core; ``$ENDOSERVO_JOBS`` when it is set."""
    return worker_count(train_config.num_threads, n_nets)


def _train_task(
    masks: tuple[np.ndarray, np.ndarray],
    name: str,
    xb_index: np.ndarray,
    xr_index: np.ndarray,
    labels: np.ndarray,
    model_config: SiameseConfig,
    train_config: TrainConfig,
    checkpoint_dir: Path | None,
    *,
    emit: Callable[[Any], None] | None,
) -> dict[str, np.ndarray]:
    """Train one network (:func:`~endoservo.parallel.run_tasks` task); its weights."""
    xb, xr = masks

    def report(done: int, total: int, text: str) -> None:
        if emit is not None:
            emit((name, done, total, text))

    result = train_siamese(
        xb[xb_index],
        xr[xr_index],
        labels,
        model_config,
        train_config,
        checkpoint_dir,
        progress=False,
        on_batch=report,
    )
    return {k: v.detach().cpu().numpy() for k, v in result.model.state_dict().items()}


def train_estimator(
    db: Database,
    model_config: SiameseConfig | None = None,
    train_config: TrainConfig | None = None,
    out_dir: str | Path | None = None,
    *,
    theta1_splits: tuple[tuple[float, float], ...] = PAPER_THETA1_SPLITS,
    pair_seed: int = 0,
    index: str = "kdtree",
    progress: bool = True,
    jobs: int = 1,
) -> FourNetworkEstimator:
    """Train N_theta1 and N_theta2^k on the Table I datasets of ``db``.

    Parameters
    ----------
    db
        The database; ``db.image_size`` must equal ``model_config.input_size``.
    model_config, train_config
        Passed to :func:`~endoservo.embedding.train_siamese` for every net.
    out_dir
        Checkpoints go to ``out_dir/<net>/`` (``theta1``, ``theta2_1``...); a rerun
        resumes them. None: no checkpoints.
    theta1_splits
        Inclusive theta1 ranges (deg) of the theta2 nets.
    pair_seed
        Seed of the false-pair draw.
    index
        Retrieval backend of the returned estimator.
    progress
        Rich progress bars.
    jobs
        Networks trained at once, each in its own process (:func:`training_jobs` gives a
        default for the machine). Every network is trained exactly as with ``jobs=1``
        (same data, seeds and thread count), so the weights do not depend on ``jobs``.

    Returns
    -------
    FourNetworkEstimator
        Ready to ``estimate``, its ``reference_distances`` measured on ``db.xb``
        (:meth:`FourNetworkEstimator.calibrate_distances`); call ``save`` to keep it.
    """
    if not isinstance(db, Database):
        raise EndoservoError(f"db is a {type(db).__name__}; expected Database")
    model_config = SiameseConfig() if model_config is None else model_config
    train_config = TrainConfig() if train_config is None else train_config
    for name, value, cls in (("model_config", model_config, SiameseConfig),
                             ("train_config", train_config, TrainConfig)):  # fmt: skip
        if not isinstance(value, cls):
            raise EndoservoError(f"{name} is a {type(value).__name__}; expected {cls.__name__}")
    if db.image_size != model_config.input_size:
        raise EndoservoError(
            f"the database masks are {db.image_size} px but model_config.input_size is "
            f"{model_config.input_size}; valid: equal sizes"
        )
    check_int("jobs", jobs, 1)
    make_index(index)  # an unknown backend fails now, not after the four nets are trained
    splits = check_splits(theta1_splits)
    t1 = np.unique(np.round(db.xr_labels[np.abs(db.xr_labels[:, 1]) < _EPS, 0], 6))
    outside = uncovered_theta1(t1, splits)
    if outside.size:
        raise EndoservoError(
            f"theta1_splits={theta1_splits} leave the database's theta1 = {format_angles(outside)} "
            f"deg outside every split; valid: splits covering {t1[0]:g} to {t1[-1]:g} deg"
        )
    sets = paper_datasets(db, theta1_splits, seed=pair_seed)
    names = ["theta1"] + [f"theta2_{k}" for k in range(1, len(theta1_splits) + 1)]
    tasks = [
        (
            n,
            sets[n].xb_index,
            sets[n].xr_index,
            sets[n].labels,
            model_config,
            train_config,
            None if out_dir is None else Path(out_dir) / n,
        )
        for n in names
    ]
    weights: dict[str, dict[str, np.ndarray]] = {}
    columns = (TextColumn("[bold]SCNN[/] {task.description}"), BarColumn(), TimeElapsedColumn())
    with Progress(*columns, disable=not progress) as bar:
        bars = {n: bar.add_task(f"{n}: waiting", total=None) for n in names}

        def on_batch(event: tuple[str, int, int, str]) -> None:
            n, done, total, text = event
            bar.update(bars[n], completed=done, total=total, description=f"{n}: {text}")

        run_tasks(
            _train_task,
            tasks,
            context=(db.xb, db.xr),
            jobs=jobs,
            on_event=on_batch,
            on_done=lambda i, w: weights.__setitem__(names[i], w),
        )
    nets = []
    for n in names:
        net = SiameseNet(model_config)
        net.load_state_dict({k: torch.from_numpy(v) for k, v in weights[n].items()})
        nets.append(net.eval())
    est = FourNetworkEstimator(
        nets[0],
        nets[1:],
        db.xr,
        db.xr_labels,
        theta1_splits=theta1_splits,
        margin=train_config.margin,
        segmentation=db.config.segmentation,
        index=index,
    )
    est.calibrate_distances(db.xb)
    return est
