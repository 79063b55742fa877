"""The X^b / X^r database of paper §II-C (Table I) and its four pair datasets.

X^r
    Nominal CAD silhouettes (:class:`~endoservo.scene.CadRenderer`) on the angle grid,
    labelled by the nominal angles.
X^b
    Simulated endoscope frames (:class:`~endoservo.scene.EndoscopeRenderer`) on every
    background, segmented with :func:`~endoservo.vision.segment` down to S x S, and
    labelled with the *encoder reading* of the true angle
    (:meth:`~endoservo.plant.config.EncoderConfig.quantise_deg`, 0.9 deg), as on the
    real bench. The bench is servoed on its encoder to the count nearest each grid
    angle, and the joint comes to rest anywhere inside that count, so each frame shows
    a true pose drawn uniformly (seeded) within the count: up to 0.9 deg from its grid
    angle (``DatabaseConfig.pose_scatter="encoder-count"``). Its true angle is kept
    (:attr:`Database.xb_true_deg`) for the metrics, which use the true angle.

Because the encoder reading (a multiple of 0.9 deg) is generally not a grid angle, the
pairing of Table I compares the grid angle *nearest to the encoder reading*
(:attr:`Database.xb_grid_labels`); this is exact whenever half the grid step exceeds
half the encoder resolution, which :class:`DatabaseConfig` enforces (step >= 1 deg).

On-disk layout
--------------
``root/<config-hash>/`` (``<config-hash>`` = :meth:`DatabaseConfig.config_hash`) holds

``xb.safetensors``
    ``masks`` uint8 (N, ceil(S*S/8)): each mask flattened row-major and bit-packed with
    ``numpy.packbits``; ``labels`` float64 (N, 2) encoder readings (theta1, theta2) in
    deg; ``true_deg`` float64 (N, 2) the true angles the frames show, deg;
    ``background`` int64 (N,) index into ``config.backgrounds``.
``xr.safetensors``
    ``masks`` uint8 (M, ceil(S*S/8)) packed likewise; ``labels`` float64 (M, 2) nominal
    angles in deg.
``index.json``
    Format name and version, the config, the grid, the counts, the image size and the
    SHA-256 of both safetensors files.

A build is written into a fresh ``root/.tmp-<hash>-*`` directory and renamed onto
``root/<hash>`` only when complete, so a killed build leaves only a temporary directory
that no later run reads. A cache directory whose ``index.json`` is missing, corrupt or
does not match its files is not trusted: it is rebuilt.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load as st_load
from safetensors.numpy import save as st_save

from endoservo import __version__
from endoservo.errors import EndoservoError, check_finite, check_int, check_range, plain_numbers
from endoservo.io import ensure_output_dir, read_format_record, staging_dir
from endoservo.plant.config import EncoderConfig
from endoservo.scene import BUILTIN_BACKGROUNDS, CadRenderer, EndoscopeRenderer, SceneConfig
from endoservo.vision import SegmentationConfig, segment

__all__ = [
    "DATABASE_FORMAT",
    "PAPER_THETA1_SPLITS",
    "POSE_SCATTERS",
    "Database",
    "DatabaseConfig",
    "PairSet",
    "build_database",
    "grid_values",
    "load_database",
    "paper_datasets",
]

DATABASE_FORMAT = "endoservo.database"
#: Bumped whenever the rendered frames change, so cached databases (and the models
#: trained on them, whose key holds the database's) are rebuilt. 2: shot noise follows
#: the exposed (vignetted) signal. 3: X^b poses scatter within their encoder count, and
#: ``xb.safetensors`` holds their true angles.
_FORMAT_VERSION = 3
_INDEX = "index.json"
_XB = "xb.safetensors"
_XR = "xr.safetensors"
PAPER_THETA1_SPLITS: tuple[tuple[float, float], ...] = ((-5.0, 10.0), (11.0, 30.0), (31.0, 50.0))
_EPS = 1e-9
PoseScatter = Literal["encoder-count", "none"]
#: The valid values of :attr:`DatabaseConfig.pose_scatter`.
POSE_SCATTERS: tuple[str, ...] = get_args(PoseScatter)


def grid_values(low: float, high: float, step: float) -> np.ndarray:
    """Grid angles ``low, low + step, ...`` up to ``high`` (inclusive), deg, float64."""
    n = int(np.floor((high - low) / step + 1e-6)) + 1
    return np.round(low + step * np.arange(n, dtype=np.float64), 9)


def _range2(name: str, value: object) -> tuple[float, float]:
    if isinstance(value, str) or not isinstance(value, tuple | list) or len(value) != 2:
        raise EndoservoError(f"{name}={value!r} is not a (low, high) pair of angles in deg")
    low = check_range(f"{name}[0]", value[0], -90.0, 90.0, " deg")
    high = check_range(f"{name}[1]", value[1], -90.0, 90.0, " deg")
    if high < low:
        raise EndoservoError(f"{name}={value!r} has high < low; valid: low <= high")
    return (low, high)


@dataclass(frozen=True, kw_only=True)
class DatabaseConfig:
    """What goes into the X^b / X^r database.

    Attributes
    ----------
    step_deg
        Grid step for both joints, deg (the paper: 1; valid 1 to 90, so that the
        0.9 deg encoder reading snaps back to its grid angle).
    theta1_range_deg, theta2_range_deg
        Inclusive (low, high) grid limits, deg (the paper: (-5, 50) and (-50, 50)).
    backgrounds
        Endoscope backgrounds for X^b: built-in names or image paths.
    image_size
        Side S of the stored square masks, pixels (the paper: 100).
    seed
        Seed of the endoscope renderer (noise, mismatch, background texture) and of the
        pose scatter.
    pose_scatter
        Where X^b's true poses lie. ``"encoder-count"`` (default), as on the bench: the
        joint rests anywhere, uniformly, inside the encoder count nearest its grid angle,
        so a frame is up to one count (0.9 deg) off its grid label. ``"none"``: exactly
        on the grid (the encoder labels then carry no error after snapping back).
    segmentation
        Segmentation parameters used to turn endoscope frames into X^b masks.
    scene
        The simulated scene (camera, instrument, mismatch, corruptions).
    """

    step_deg: float = 1.0
    theta1_range_deg: tuple[float, float] = (-5.0, 50.0)
    theta2_range_deg: tuple[float, float] = (-50.0, 50.0)
    backgrounds: tuple[str | Path, ...] = ("colon", "stomach", "larynx")
    image_size: int = 100
    seed: int = 0
    pose_scatter: PoseScatter = "encoder-count"
    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)

    def __post_init__(self) -> None:
        check_range("step_deg", self.step_deg, 1.0, 90.0, " deg")
        object.__setattr__(self, "step_deg", float(self.step_deg))
        object.__setattr__(
            self, "theta1_range_deg", _range2("theta1_range_deg", self.theta1_range_deg)
        )
        object.__setattr__(
            self, "theta2_range_deg", _range2("theta2_range_deg", self.theta2_range_deg)
        )
        bgs = self.backgrounds
        if isinstance(bgs, str | Path) or not isinstance(bgs, tuple | list) or not bgs:
            raise EndoservoError(
                f"backgrounds={bgs!r} is not a non-empty tuple; valid: names from "
                f"{', '.join(BUILTIN_BACKGROUNDS)} or image paths"
            )
        for i, b in enumerate(bgs):
            if isinstance(b, str) and b not in BUILTIN_BACKGROUNDS and not Path(b).is_file():
                raise EndoservoError(
                    f"backgrounds[{i}]={b!r} is unknown; valid: "
                    f"{', '.join(BUILTIN_BACKGROUNDS)} or an existing image path"
                )
            if not isinstance(b, str | Path):
                raise EndoservoError(f"backgrounds[{i}]={b!r} is not a name or a path")
        object.__setattr__(self, "backgrounds", tuple(bgs))
        check_int("image_size", self.image_size, 8, 1024)
        check_int("seed", self.seed, 0, 2**31 - 1)
        if self.pose_scatter not in POSE_SCATTERS:
            raise EndoservoError(
                f"pose_scatter={self.pose_scatter!r} is unknown; valid: {', '.join(POSE_SCATTERS)}"
            )
        if not isinstance(self.segmentation, SegmentationConfig):
            raise EndoservoError(f"segmentation={self.segmentation!r} is not a SegmentationConfig")
        if not isinstance(self.scene, SceneConfig):
            raise EndoservoError(f"scene={self.scene!r} is not a SceneConfig")
        plain_numbers(self)

    @property
    def theta1_grid(self) -> np.ndarray:
        """(G1,) theta1 grid angles, deg."""
        return grid_values(*self.theta1_range_deg, self.step_deg)

    @property
    def theta2_grid(self) -> np.ndarray:
        """(G2,) theta2 grid angles, deg."""
        return grid_values(*self.theta2_range_deg, self.step_deg)

    @property
    def grid_deg(self) -> np.ndarray:
        """(G1 * G2, 2) every (theta1, theta2) grid pose, theta2 varying fastest, deg."""
        return np.array([(a, b) for a in self.theta1_grid for b in self.theta2_grid])

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (paths as strings), also the input of the hash."""
        d = asdict(self)
        d["backgrounds"] = [str(b) for b in self.backgrounds]
        return json.loads(json.dumps(d, default=str))

    def config_hash(self) -> str:
        """First 16 hex digits of the SHA-256 of the canonical JSON of this config.

        A background given as an image path enters by the SHA-256 of the file's bytes
        too, so a photo replaced at the same path (or a relative path that now names
        another file) gives another hash and the cached database is not reused.
        """
        record: dict[str, Any] = {
            "format": DATABASE_FORMAT,
            "version": _FORMAT_VERSION,
            "config": self.to_dict(),
        }
        files = {}
        for i, b in enumerate(self.backgrounds):
            if isinstance(b, str) and b in BUILTIN_BACKGROUNDS:
                continue  # procedural (a Path("colon") is a file, as load_background reads it)
            try:
                files[str(b)] = hashlib.sha256(Path(b).read_bytes()).hexdigest()
            except OSError as exc:
                raise EndoservoError(
                    f"backgrounds[{i}]={str(b)!r} cannot be read ({exc.strerror}); "
                    "valid: an existing image file"
                ) from None
        if files:  # (built-in backgrounds are generated from the config alone)
            record["background_sha256"] = files
        text = json.dumps(record, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Database:
    """The X^b and X^r sets (paper Table I).

    Attributes
    ----------
    xb
        (N, S, S) bool segmented endoscope masks.
    xb_labels
        (N, 2) float64 encoder readings (theta1, theta2) of the true angles, deg.
    xb_true_deg
        (N, 2) float64 true angles (theta1, theta2) the X^b frames show, deg.
    xb_background
        (N,) int64 index into ``config.backgrounds``.
    xr
        (M, S, S) bool CAD silhouettes.
    xr_labels
        (M, 2) float64 nominal angles (theta1, theta2), deg.
    config
        The config the database was built with.
    path
        The cache directory it lives in (None if not on disk).
    """

    xb: np.ndarray
    xb_labels: np.ndarray
    xb_true_deg: np.ndarray
    xb_background: np.ndarray
    xr: np.ndarray
    xr_labels: np.ndarray
    config: DatabaseConfig
    path: Path | None = None

    @property
    def image_size(self) -> int:
        """Side S of the masks, pixels."""
        return int(self.xr.shape[1])

    @property
    def xb_grid_labels(self) -> np.ndarray:
        """(N, 2) the grid angles nearest to ``xb_labels``, deg (used for pairing)."""
        out = np.empty_like(self.xb_labels)
        for j, grid in enumerate((self.config.theta1_grid, self.config.theta2_grid)):
            idx = np.abs(self.xb_labels[:, j, None] - grid[None, :]).argmin(axis=1)
            out[:, j] = grid[idx]
        return out


# ------------------------------------------------------------------------------ files


def _pack(masks: np.ndarray) -> np.ndarray:
    return np.packbits(masks.reshape(masks.shape[0], -1), axis=1)


def _unpack(packed: np.ndarray, n: int, size: int) -> np.ndarray:
    flat = np.unpackbits(packed, axis=1, count=size * size)
    return flat.reshape(n, size, size).astype(bool)


def _write_tensors(path: Path, arrays: dict[str, np.ndarray]) -> str:
    data = st_save({k: np.ascontiguousarray(v) for k, v in arrays.items()})
    path.write_bytes(data)
    with open(path, "rb+") as f:
        os.fsync(f.fileno())
    return hashlib.sha256(data).hexdigest()


def _read_tensors(path: Path, sha256: object) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise EndoservoError(f"{path} does not exist")
    data = path.read_bytes()
    if hashlib.sha256(data).hexdigest() != sha256:
        raise EndoservoError(f"{path} is corrupted (SHA-256 does not match {_INDEX})")
    try:
        return st_load(data)
    except (SafetensorError, ValueError, OSError) as exc:
        raise EndoservoError(f"{path} is corrupted: not valid safetensors ({exc})") from None


def load_database(directory: str | Path, config: DatabaseConfig) -> Database:
    """Load a database directory written by :func:`build_database`.

    Parameters
    ----------
    directory
        ``root/<config-hash>``.
    config
        The config it must have been built with.

    Raises
    ------
    EndoservoError
        If the directory or a file is missing or corrupt, or was built for another config.
    """
    directory = Path(directory)
    index_path = directory / _INDEX
    record = read_format_record(
        index_path, DATABASE_FORMAT, _FORMAT_VERSION, "not a built database"
    )
    if record.get("config_hash") != config.config_hash():
        raise EndoservoError(f"{index_path} was built for another config")
    try:
        s = int(record["image_size"])
        n, m = int(record["xb_count"]), int(record["xr_count"])
        xb_t = _read_tensors(directory / _XB, record["xb_sha256"])
        xr_t = _read_tensors(directory / _XR, record["xr_sha256"])
        xb = _unpack(xb_t["masks"], n, s)
        xr = _unpack(xr_t["masks"], m, s)
        xb_labels, xr_labels = xb_t["labels"], xr_t["labels"]
        xb_true, xb_bg = xb_t["true_deg"], xb_t["background"]
    except (KeyError, TypeError, ValueError) as exc:
        raise EndoservoError(f"{directory} is corrupted ({exc!r})") from None
    if (
        xb_labels.shape != (n, 2)
        or xb_true.shape != (n, 2)
        or xr_labels.shape != (m, 2)
        or xb_bg.shape != (n,)
    ):
        raise EndoservoError(f"{directory} is corrupted: label arrays have the wrong shape")
    return Database(xb, xb_labels, xb_true, xb_bg, xr, xr_labels, config, directory)


# ------------------------------------------------------------------------------ build


def _xb_poses(config: DatabaseConfig, encoder: EncoderConfig, background: int) -> np.ndarray:
    """(G1 * G2, 2) the true angles of one background's X^b frames, deg, in grid order.

    With ``pose_scatter="encoder-count"`` each joint rests uniformly inside the encoder
    count nearest its grid angle (seeded by the config's seed and the background's index),
    so its encoder reading snaps back to that grid angle while the frame is up to one
    count off it; with ``"none"`` the poses are the grid angles.
    """
    grid = config.grid_deg
    res = encoder.resolution_deg
    if config.pose_scatter == "none" or res == 0.0:
        return grid
    rng = np.random.default_rng([config.seed, background, 0x5CA7])
    counts = encoder.quantise_deg(grid)
    return counts + rng.uniform(-0.5, 0.5, grid.shape) * res


def _render_all(config: DatabaseConfig, progress: bool) -> dict[str, np.ndarray]:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    s = config.image_size
    xr_labels = config.grid_deg
    m = len(xr_labels)
    nb = len(config.backgrounds)
    encoder = EncoderConfig()
    xr = np.zeros((m, s, s), bool)
    xb = np.zeros((m * nb, s, s), bool)
    xb_labels = np.zeros((m * nb, 2), np.float64)
    xb_true = np.zeros((m * nb, 2), np.float64)
    xb_bg = np.zeros(m * nb, np.int64)
    bar = Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        disable=not progress,
        transient=True,
    )
    with bar:
        task = bar.add_task("database X^r (CAD)", total=m * (1 + nb))
        cad = CadRenderer(config.scene)
        try:
            for i, (t1, t2) in enumerate(xr_labels):
                xr[i] = cad.render(float(t1), float(t2), size=(s, s))
                bar.advance(task)
        finally:
            cad.close()
        for b, background in enumerate(config.backgrounds):
            bar.update(task, description=f"database X^b ({background})")
            endo = EndoscopeRenderer(
                config.scene, background=background, seed=config.seed, background_seed=config.seed
            )
            true_deg = _xb_poses(config, encoder, b)
            try:
                for i, (t1, t2) in enumerate(true_deg):
                    frame = endo.render(float(t1), float(t2), frame_index=i)
                    row = b * m + i
                    xb[row] = segment(frame.image, config.segmentation, output_shape=(s, s))
                    xb_labels[row] = encoder.quantise_deg(true_deg[i])
                    xb_true[row] = true_deg[i]
                    xb_bg[row] = b
                    bar.advance(task)
            finally:
                endo.close()
    return {
        "xb": xb,
        "xb_labels": xb_labels,
        "xb_true": xb_true,
        "xb_bg": xb_bg,
        "xr": xr,
        "xr_labels": xr_labels,
    }


def build_database(config: DatabaseConfig, root: str | Path, progress: bool = True) -> Database:
    """Render (or reuse) the database for ``config`` under ``root/<config-hash>/``.

    Parameters
    ----------
    config
        What to render.
    root
        Cache root directory (created if needed).
    progress
        Show a Rich progress bar while rendering.

    Returns
    -------
    Database
        The arrays; N = G1 * G2 * len(backgrounds) endoscope masks, M = G1 * G2 renders.
        A second call with the same config loads the cache and renders nothing.
    """
    if not isinstance(config, DatabaseConfig):
        raise EndoservoError(f"config is a {type(config).__name__}; expected DatabaseConfig")
    root = Path(root)
    key = config.config_hash()
    final = root / key
    if final.exists():
        try:
            return load_database(final, config)
        except EndoservoError:
            pass  # untrusted: rebuild below and replace it
    ensure_output_dir(root, "the database cache directory")
    tmp = staging_dir(root, f".tmp-{key}-")
    try:
        arrays = _render_all(config, progress)
        xb_sha = _write_tensors(
            tmp / _XB,
            {
                "masks": _pack(arrays["xb"]),
                "labels": arrays["xb_labels"],
                "true_deg": arrays["xb_true"],
                "background": arrays["xb_bg"],
            },
        )
        xr_sha = _write_tensors(
            tmp / _XR, {"masks": _pack(arrays["xr"]), "labels": arrays["xr_labels"]}
        )
        record = {
            "format": DATABASE_FORMAT,
            "format_version": _FORMAT_VERSION,
            "endoservo_version": __version__,
            "config_hash": key,
            "config": config.to_dict(),
            "theta1_grid_deg": config.theta1_grid.tolist(),
            "theta2_grid_deg": config.theta2_grid.tolist(),
            "image_size": config.image_size,
            "xb_count": int(arrays["xb"].shape[0]),
            "xr_count": int(arrays["xr"].shape[0]),
            "xb_sha256": xb_sha,
            "xr_sha256": xr_sha,
            "mask_packing": "numpy.packbits of each row-major flattened mask, axis=1",
        }
        (tmp / _INDEX).write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
        if final.exists():
            # another process may have finished the same build while this one rendered:
            # theirs is as good, and a reader may have it open; keep it
            try:
                db = load_database(final, config)
            except EndoservoError:
                db = None
            if db is not None:
                shutil.rmtree(tmp, ignore_errors=True)
                return db
            # an untrusted leftover: move it aside, then drop it
            trash = Path(tempfile.mkdtemp(prefix=f".old-{key}-", dir=root))
            os.replace(final, trash / "old")
            shutil.rmtree(trash, ignore_errors=True)
        try:
            os.replace(tmp, final)
        except OSError:
            if not final.exists():
                raise
            # another process finished the same build first; use theirs
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    with contextlib.suppress(OSError):
        shutil.rmtree(tmp)
    return load_database(final, config)


# ----------------------------------------------------------------------- pair datasets


@dataclass(frozen=True)
class PairSet:
    """A balanced pair dataset: x1 from X^b, x2 from X^r.

    It holds row indices into the database, not copies of the masks: the masks of the
    pairs (:attr:`x1`, :attr:`x2`) are gathered when asked for, so that the four sets of
    Table I do not all sit in memory at once. On the ``paper`` preset the θ1 set's masks
    take about 0.7 GB, and the three θ2 sets' as much again; training gathers one set at
    a time.

    Attributes
    ----------
    xb_index
        (P,) int64 rows of ``Database.xb``.
    xr_index
        (P,) int64 rows of ``Database.xr``.
    labels
        (P,) uint8, 1 for a true pair (equal labels), 0 for a false one; half are 1.
    x1_labels, x2_labels
        (P, 2) float64 grid labels of the two sides, deg.
    """

    xb_index: np.ndarray
    xr_index: np.ndarray
    labels: np.ndarray
    x1_labels: np.ndarray
    x2_labels: np.ndarray
    _xb: np.ndarray = field(repr=False)
    _xr: np.ndarray = field(repr=False)

    @property
    def x1(self) -> np.ndarray:
        """(P, S, S) bool, ``db.xb[xb_index]``: a new array on every access."""
        return self._xb[self.xb_index]

    @property
    def x2(self) -> np.ndarray:
        """(P, S, S) bool, ``db.xr[xr_index]``: a new array on every access."""
        return self._xr[self.xr_index]


def check_splits(splits: object) -> tuple[tuple[float, float], ...]:
    """Validate the θ1 ranges of the θ2 networks: non-empty, each (low, high), disjoint.

    Returns them as a tuple of float pairs (deg); raises :class:`EndoservoError` naming
    ``theta1_splits`` otherwise.
    """
    if isinstance(splits, str) or not isinstance(splits, tuple | list) or not splits:
        raise EndoservoError(f"theta1_splits={splits!r} is not a non-empty tuple of (low, high)")
    out = tuple(_range2(f"theta1_splits[{i}]", s) for i, s in enumerate(splits))
    for i in range(1, len(out)):
        if out[i][0] <= out[i - 1][1]:
            raise EndoservoError(
                f"theta1_splits={splits!r} overlap or are unordered; valid: increasing, disjoint"
            )
    return out


def in_split(theta1: np.ndarray, split: tuple[float, float]) -> np.ndarray:
    """Boolean mask of the θ1 values (deg) inside ``split`` (inclusive, grid tolerance)."""
    return (theta1 >= split[0] - _EPS) & (theta1 <= split[1] + _EPS)


def uncovered_theta1(theta1_deg: np.ndarray, splits: tuple[tuple[float, float], ...]) -> np.ndarray:
    """The values of ``theta1_deg`` (deg) that lie in none of the θ1 ``splits``."""
    inside = np.zeros(np.shape(theta1_deg), dtype=bool)
    for split in splits:
        inside |= in_split(theta1_deg, split)
    return np.asarray(theta1_deg)[~inside]


def format_angles(values: np.ndarray, most: int = 6) -> str:
    """``values`` (deg) for a message: at most ``most`` of them, then a count."""
    shown = ", ".join(f"{v:g}" for v in values[:most])
    return shown + (f" and {values.size - most} more" if values.size > most else "")


def _pairs(
    db: Database,
    rng: np.random.Generator,
    xb_rows: np.ndarray,
    candidates: list[np.ndarray],
    true_rows: np.ndarray,
) -> PairSet:
    """One true and one false pair per X^b row; ``candidates[i]`` are the allowed X^r rows."""
    n = xb_rows.size
    false_rows = np.empty(n, np.int64)
    for i in range(n):
        others = candidates[i][candidates[i] != true_rows[i]]
        if others.size == 0:
            raise EndoservoError(
                "a dataset has only one candidate CAD render per frame; no false pair is "
                "possible: use a finer grid"
            )
        false_rows[i] = others[rng.integers(others.size)]
    xb_index = np.concatenate([xb_rows, xb_rows]).astype(np.int64)
    xr_index = np.concatenate([true_rows, false_rows]).astype(np.int64)
    labels = np.concatenate([np.ones(n, np.uint8), np.zeros(n, np.uint8)])
    grid_b = db.xb_grid_labels
    return PairSet(
        xb_index, xr_index, labels, grid_b[xb_index], db.xr_labels[xr_index], db.xb, db.xr
    )


def paper_datasets(
    db: Database,
    theta1_splits: tuple[tuple[float, float], ...] = PAPER_THETA1_SPLITS,
    seed: int = 0,
) -> dict[str, PairSet]:
    """The four pair datasets of Table I.

    Parameters
    ----------
    db
        The database.
    theta1_splits
        Inclusive theta1 ranges (deg) of the three theta2 networks.
    seed
        Seed of the generator that draws the false pairs.

    Returns
    -------
    dict[str, PairSet]
        ``"theta1"``: every x^b against x^r at theta2^r = 0, S = 1 when theta1^b ==
        theta1^r. ``"theta2_k"`` (k = 1..len(splits)): x^b with theta1^b in split k
        against x^r at theta1^r = theta1^b, S = 1 when theta2^b == theta2^r. Each has
        one true and one random false pair per x^b.

    Raises
    ------
    EndoservoError
        If theta2 = 0 is not on the grid, a split holds no grid angle, a grid theta1 lies
        in no split (its frames would be in no theta2 set), or a set has no possible
        false pair.
    """
    if not isinstance(db, Database):
        raise EndoservoError(f"db is a {type(db).__name__}; expected Database")
    splits = check_splits(theta1_splits)
    check_finite("seed", seed)
    rng = np.random.default_rng(check_int("seed", seed, 0))
    gb = db.xb_grid_labels
    outside = np.unique(np.round(uncovered_theta1(gb[:, 0], splits), 6))
    if outside.size:
        raise EndoservoError(
            f"theta1_splits={theta1_splits!r} leave the grid's theta1 = "
            f"{format_angles(outside)} deg in no "
            "split; valid: splits covering every theta1 of the grid"
        )
    r1, r2 = db.xr_labels[:, 0], db.xr_labels[:, 1]
    out: dict[str, PairSet] = {}

    zero = np.flatnonzero(np.abs(r2) < _EPS)
    if zero.size == 0:
        raise EndoservoError("theta2 = 0 deg is not on the grid; D_theta1 needs it")
    by_t1 = {round(float(r1[j]), 6): j for j in zero}
    rows = np.arange(db.xb.shape[0])
    true_rows = np.array([by_t1[round(float(t), 6)] for t in gb[:, 0]], np.int64)
    out["theta1"] = _pairs(db, rng, rows, [zero] * rows.size, true_rows)

    lookup = {(round(float(a), 6), round(float(b), 6)): j for j, (a, b) in enumerate(db.xr_labels)}
    for k, split in enumerate(splits, start=1):
        rows = np.flatnonzero(in_split(gb[:, 0], split))
        if rows.size == 0:
            raise EndoservoError(f"theta1_splits[{k - 1}]={split} holds no grid theta1")
        cands = [np.flatnonzero(np.abs(r1 - gb[i, 0]) < _EPS) for i in rows]
        true_rows = np.array(
            [lookup[(round(float(gb[i, 0]), 6), round(float(gb[i, 1]), 6))] for i in rows],
            np.int64,
        )
        out[f"theta2_{k}"] = _pairs(db, rng, rows, cands, true_rows)
    return out
