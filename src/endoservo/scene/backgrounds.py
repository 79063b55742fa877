"""Backgrounds behind the instrument: procedural tissue textures or a user's image file.

The paper put printed photos of colon, stomach and larynx behind its instrument. The
built-in backgrounds of the same names are generated procedurally (NumPy + OpenCV noise
and shapes), deterministically from a seed, and cached:

``colon``
    A pink tubular lumen: a dark, off-centre lumen with semilunar haustral folds around
    it, a fine vascular network and wet specular glints.
``stomach``
    Orange-pink mucosa with thick, tortuous rugae (domain-warped folds) receding into a
    darker distance, with mucus glints.
``larynx``
    A laryngoscopic view: the dark glottis between two pale, pearly vocal folds that meet
    at the anterior commissure, flanked by the ventricular folds, with the arytenoids
    below and the epiglottis above.

Any other name is read as an image file path (anything ``cv2.imread`` can decode); it is
scaled to cover the frame and centre-cropped (aspect ratio preserved).
"""

from __future__ import annotations

import zlib
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from endoservo.errors import EndoservoError, check_int
from endoservo.io import read_bytes

#: Smallest side (px) of a background image file; it is scaled to the frame.
MIN_BACKGROUND_PX = 2

#: Names of the built-in procedural backgrounds.
BUILTIN_BACKGROUNDS: tuple[str, ...] = ("colon", "stomach", "larynx")


def _fbm(
    rng: np.random.Generator, size: tuple[int, int], base_cells: int, octaves: int
) -> np.ndarray:
    """Fractal value noise, float32 of shape (h, w), zero mean and unit std."""
    w, h = size
    out = np.zeros((h, w), np.float32)
    amp = 1.0
    for o in range(octaves):
        cells = base_cells * 2**o
        gw = max(2, cells + 1)
        gh = max(2, round(cells * h / w) + 1)
        grid = rng.standard_normal((gh, gw)).astype(np.float32)
        out += amp * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        amp *= 0.55
    out -= out.mean()
    out /= out.std() + 1e-6
    return out


def _mix(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Per-pixel blend of colours ``a`` -> ``b`` by ``t`` in [0, 1] (shape (h, w))."""
    t = np.clip(t, 0.0, 1.0)[..., None]
    return a * (1.0 - t) + b * t


def _glints(
    rng: np.random.Generator, size: tuple[int, int], where: np.ndarray, n: int
) -> np.ndarray:
    """Small blurred specular highlights, float32 (h, w) in [0, 1], placed where ``where``."""
    w, h = size
    out = np.zeros((h, w), np.float32)
    ys, xs = np.nonzero(where)
    if xs.size == 0:
        return out
    pick = rng.choice(xs.size, size=min(n, xs.size), replace=False)
    for i in pick:
        ax = int(rng.uniform(2, 6))
        ay = max(1, int(ax * rng.uniform(0.3, 0.8)))
        ang = float(rng.uniform(0, 180))
        cv2.ellipse(out, (int(xs[i]), int(ys[i])), (ax, ay), ang, 0, 360, 1.0, -1)
    return cv2.GaussianBlur(out, (0, 0), 1.6)


def _vessels(rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
    """A thin, branching vessel network in [0, 1], float32 (h, w)."""
    a = np.abs(_fbm(rng, size, 5, 4))
    b = np.abs(_fbm(rng, size, 9, 3))
    big = np.clip(1.0 - a / 0.035, 0, 1)
    small = np.clip(1.0 - b / 0.03, 0, 1) * 0.6
    return cv2.GaussianBlur(np.maximum(big, small), (0, 0), 0.7)


def _colon(rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
    w, h = size
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    cx = w * rng.uniform(0.40, 0.62)
    cy = h * rng.uniform(0.32, 0.50)
    warp = _fbm(rng, size, 3, 3)
    dx, dy = (xx - cx) / w, (yy - cy) / w * 1.15
    r = np.maximum(np.sqrt(dx * dx + dy * dy) + 0.012 * warp, 1e-3)
    ang = np.arctan2(dy, dx)
    s = np.log(r + 0.03)
    # Semilunar folds: ridges in log-radius, each covering only part of the circumference.
    phase = 2 * np.pi * 1.7 * s + 1.1 * warp
    ridge = 0.5 + 0.5 * np.sin(phase)
    ridge = ridge**2
    partial = 0.55 + 0.45 * np.cos(2 * ang + 1.3 * warp + rng.uniform(0, 2 * np.pi))
    fold_light = np.clip(np.cos(phase - 0.9), 0, 1) * partial  # lit flank of the fold
    depth_light = np.clip((r / 0.45) ** 0.8, 0.0, 1.0)  # nearer wall is brighter
    lumen = np.exp(-((r / 0.09) ** 2))
    base = np.array([0.80, 0.42, 0.38], np.float32)
    crest = np.array([0.96, 0.66, 0.60], np.float32)
    groove = np.array([0.45, 0.14, 0.14], np.float32)
    img = _mix(base, crest, 0.8 * fold_light)
    img = _mix(img, groove, 0.55 * (1 - ridge) * partial)
    img *= (0.35 + 0.75 * depth_light)[..., None]
    img = _mix(img, np.array([0.05, 0.01, 0.01], np.float32), 0.95 * lumen)
    # Vessels: thin dark-red lines along the zero crossings of a noise field.
    vessel = _vessels(rng, size) * depth_light
    img = _mix(
        img, np.array([0.58, 0.12, 0.15], np.float32) * depth_light[..., None], 0.45 * vessel
    )
    mottle = _fbm(rng, size, 24, 2)
    img *= (1.0 + 0.05 * mottle)[..., None]
    glint = _glints(rng, size, (fold_light > 0.9) & (depth_light > 0.45), 22)
    return img + glint[..., None] * 0.9


def _stomach(rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
    w, h = size
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    warp1 = _fbm(rng, size, 2, 3)
    warp2 = _fbm(rng, size, 4, 3)
    a = rng.uniform(-0.5, 0.5) + np.pi / 2
    u = (xx * np.cos(a) + yy * np.sin(a)) / w
    # Rugae converge towards a vanishing point high in the frame: their spacing grows
    # with distance from it, mimicking perspective.
    vy = h * rng.uniform(-0.3, 0.0)
    dist = np.sqrt(((xx - w * 0.5) / w) ** 2 + ((yy - vy) / w) ** 2)
    phase = 2 * np.pi * (7.0 * u / (0.35 + dist)) + 1.8 * warp1 + 0.6 * warp2
    ridge = 0.5 + 0.5 * np.sin(phase)
    crest_t = ridge**2.5
    lit = np.clip(np.cos(phase - 1.0), 0, 1) * crest_t
    light = np.clip(0.25 + 0.9 * dist, 0.0, 1.0)
    base = np.array([0.86, 0.50, 0.40], np.float32)
    crest = np.array([0.97, 0.70, 0.56], np.float32)
    groove = np.array([0.50, 0.22, 0.18], np.float32)
    img = _mix(base, groove, 0.7 * (1 - ridge) ** 2)
    img = _mix(img, crest, 0.75 * lit)
    img *= light[..., None]
    mottle = _fbm(rng, size, 30, 2)
    img *= (1.0 + 0.06 * mottle)[..., None]
    # Pits of the gastric areas: a fine cellular pattern.
    cells = _fbm(rng, size, 40, 1)
    img *= (1.0 - 0.05 * np.clip(cells, 0, 2))[..., None]
    glint = _glints(rng, size, (lit > 0.6) & (light > 0.5), 28)
    return img + glint[..., None] * 0.85


def _larynx(rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
    w, h = size
    s = w / 640.0
    cx = w * rng.uniform(0.44, 0.56)
    top = h * rng.uniform(0.20, 0.28)  # anterior commissure
    bottom = h * rng.uniform(0.70, 0.78)  # posterior end (arytenoids)
    gap = w * rng.uniform(0.045, 0.075)  # half-width of the open glottis at the back
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    warp = _fbm(rng, size, 3, 3)
    mottle = _fbm(rng, size, 20, 3)
    # Background mucosa, darker far from the centre.
    dd = np.sqrt(((xx - cx) / w) ** 2 + ((yy - 0.5 * h) / w) ** 2)
    img = np.empty((h, w, 3), np.float32)
    img[:] = np.array([0.82, 0.46, 0.44], np.float32)
    img *= np.clip(1.15 - 1.4 * dd, 0.25, 1.0)[..., None]
    img *= (1.0 + 0.07 * mottle)[..., None]

    def poly(points: list[tuple[float, float]]) -> np.ndarray:
        return np.round(np.array(points) * 16).astype(np.int32)  # 4 fractional bits

    def soft_fill(points: list[tuple[float, float]], blur: float) -> np.ndarray:
        m = np.zeros((h, w), np.float32)
        cv2.fillPoly(m, [poly(points)], 1.0, cv2.LINE_AA, 4)
        return cv2.GaussianBlur(m, (0, 0), blur * s)

    # Ventricular (false) folds: broad pink ridges lateral to the vocal folds.
    for side in (-1, 1):
        pts = [
            (cx + side * 0.02 * w, top - 0.02 * h),
            (cx + side * (gap + 0.20 * w), bottom - 0.05 * h),
            (cx + side * (gap + 0.13 * w), bottom + 0.02 * h),
            (cx + side * (gap + 0.05 * w), bottom - 0.02 * h),
        ]
        m = soft_fill(pts, 9)
        img = _mix(img, np.array([0.90, 0.55, 0.52], np.float32), 0.8 * m)
    # The glottis: a dark triangle with the trachea's rings deep inside.
    glottis = [(cx, top), (cx + gap, bottom), (cx - gap, bottom)]
    g = soft_fill(glottis, 3.0)
    rings = 0.5 + 0.5 * np.sin(2 * np.pi * (yy / h) * 14 + 2 * warp)
    dark = np.array([0.10, 0.03, 0.03], np.float32)
    inner = np.stack([0.18 + 0.08 * rings, 0.06 + 0.03 * rings, 0.06 + 0.03 * rings], axis=-1)
    img = _mix(img, _mix(dark, inner, 0.5 * np.ones((h, w), np.float32)), g)
    # Vocal folds: pale, glossy bands along each edge of the glottis.
    for side in (-1, 1):
        pts = [
            (cx + side * 0.004 * w, top + 0.004 * h),
            (cx + side * (gap + 0.004 * w), bottom),
            (cx + side * (gap + 0.075 * w), bottom - 0.015 * h),
            (cx + side * 0.045 * w, top + 0.03 * h),
        ]
        m = soft_fill(pts, 4.0)
        # Rounded shading: bright along the free (medial) edge, darker laterally.
        across = np.clip(np.abs(xx - cx) / (gap + 0.07 * w), 0.0, 1.0)
        shade = 1.0 - 0.35 * across**1.5 + 0.04 * mottle
        fold_col = np.array([0.93, 0.85, 0.80], np.float32) * shade[..., None]
        img = _mix(img, fold_col, 0.9 * m)
    # Arytenoids: two rounded bumps at the back, and the interarytenoid notch.
    for side in (-1, 1):
        m = np.zeros((h, w), np.float32)
        cv2.ellipse(
            m,
            (int(cx + side * (gap + 0.05 * w)), int(bottom + 0.06 * h)),
            (int(0.085 * w), int(0.07 * h)),
            side * 20.0,
            0,
            360,
            1.0,
            -1,
        )
        m = cv2.GaussianBlur(m, (0, 0), 8 * s)
        img = _mix(img, np.array([0.88, 0.52, 0.50], np.float32), 0.85 * m)
    # Epiglottis: a curved, lighter rim above the commissure.
    m = np.zeros((h, w), np.float32)
    center = (int(cx), int(top - 0.05 * h))
    cv2.ellipse(m, center, (int(0.24 * w), int(0.12 * h)), 0, 180, 360, 1.0, int(0.06 * h))
    m = cv2.GaussianBlur(m, (0, 0), 7 * s)
    shadow = np.zeros((h, w), np.float32)
    cv2.ellipse(shadow, center, (int(0.22 * w), int(0.05 * h)), 0, 0, 180, 1.0, -1)
    shadow = cv2.GaussianBlur(shadow, (0, 0), 10 * s)
    img *= (1.0 - 0.35 * shadow)[..., None]
    img = _mix(img, np.array([0.94, 0.64, 0.58], np.float32), 0.85 * m)
    # Capillaries on the mucosa.
    vessel = _vessels(rng, size) * (1 - g)
    img = _mix(img, np.array([0.60, 0.16, 0.18], np.float32), 0.35 * vessel)
    glint = _glints(rng, size, (img.mean(axis=2) > 0.62) & (g < 0.1), 12)
    return img + glint[..., None] * 0.7


_GENERATORS = {"colon": _colon, "stomach": _stomach, "larynx": _larynx}


@lru_cache(maxsize=16)
def _procedural_cached(name: str, size: tuple[int, int], seed: int) -> np.ndarray:
    rng = np.random.default_rng([seed, zlib.crc32(name.encode())])
    img = _GENERATORS[name](rng, size)
    out = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    out.setflags(write=False)
    return out


def procedural_background(
    name: str, size: tuple[int, int] = (640, 480), seed: int = 0
) -> np.ndarray:
    """A built-in procedural tissue texture.

    Parameters
    ----------
    name
        One of :data:`BUILTIN_BACKGROUNDS`.
    size
        ``(width, height)`` in pixels.
    seed
        Texture seed; the same ``(name, size, seed)`` always gives the same image.

    Returns
    -------
    ndarray
        uint8 RGB, shape (height, width, 3), read-only (cached).
    """
    if name not in _GENERATORS:
        raise EndoservoError(
            f"background={name!r} is unknown; valid: {', '.join(BUILTIN_BACKGROUNDS)} "
            "or an image file path"
        )
    w, h = _check_size(size)
    check_int("seed", seed, 0)
    return _procedural_cached(name, (w, h), int(seed))


def _check_size(size: tuple[int, int]) -> tuple[int, int]:
    if not isinstance(size, tuple | list) or len(size) != 2:
        raise EndoservoError(f"size={size!r} is not (width, height)")
    return check_int("size[0] (width)", size[0], 8, 4096), check_int(
        "size[1] (height)", size[1], 8, 4096
    )


def load_image_background(path: str | Path, size: tuple[int, int] = (640, 480)) -> np.ndarray:
    """Read an image file as a background, scaled to cover ``size`` and centre-cropped.

    Parameters
    ----------
    path
        Any image file ``cv2.imread`` can decode (PNG, JPEG, BMP, TIFF, ...).
    size
        ``(width, height)`` in pixels.

    Returns
    -------
    ndarray
        uint8 RGB, shape (height, width, 3).

    Raises
    ------
    EndoservoError
        If the file is missing, is a directory, or cannot be decoded as an image.
    """
    w, h = _check_size(size)
    p = Path(path)
    if not p.exists():
        raise EndoservoError(
            f"background file {str(p)!r} does not exist; valid: "
            f"{', '.join(BUILTIN_BACKGROUNDS)} or the path of an image file"
        )
    if not p.is_file():
        raise EndoservoError(f"background file {str(p)!r} is not a file; expected an image file")
    data = np.frombuffer(read_bytes(p), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if img is None or img.ndim != 3:
        raise EndoservoError(
            f"background file {str(p)!r} could not be read as an image (corrupt, empty or "
            "not an image format OpenCV can decode, e.g. PNG or JPEG)"
        )
    if min(img.shape[:2]) < MIN_BACKGROUND_PX:
        raise EndoservoError(
            f"background file {str(p)!r} is {img.shape[1]}x{img.shape[0]} px; valid: at "
            f"least {MIN_BACKGROUND_PX} px on each side"
        )
    ih, iw = img.shape[:2]
    scale = max(w / iw, h / ih)
    nw, nh = max(w, round(iw * scale)), max(h, round(ih * scale))
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_CUBIC
    img = cv2.resize(img, (nw, nh), interpolation=interp)
    x0, y0 = (nw - w) // 2, (nh - h) // 2
    return cv2.cvtColor(img[y0 : y0 + h, x0 : x0 + w], cv2.COLOR_BGR2RGB)


def load_background(
    spec: str | Path, size: tuple[int, int] = (640, 480), seed: int = 0
) -> np.ndarray:
    """A background by name (built-in) or path (image file).

    Parameters
    ----------
    spec
        ``"colon"``, ``"stomach"``, ``"larynx"``, or a path to an image file.
    size
        ``(width, height)`` in pixels.
    seed
        Seed of a procedural texture (ignored for files).

    Returns
    -------
    ndarray
        uint8 RGB, shape (height, width, 3).
    """
    if isinstance(spec, str) and spec in _GENERATORS:
        return procedural_background(spec, size, seed)
    if isinstance(spec, str) and not spec.strip():
        raise EndoservoError(
            f"background={spec!r} is empty; valid: {', '.join(BUILTIN_BACKGROUNDS)} or an "
            "image file path"
        )
    if isinstance(spec, str) and "/" not in spec and "." not in spec and not Path(spec).exists():
        raise EndoservoError(
            f"background={spec!r} is unknown; valid: {', '.join(BUILTIN_BACKGROUNDS)} or an "
            "image file path"
        )
    if not isinstance(spec, str | Path):
        raise EndoservoError(f"background={spec!r} is not a name or a path")
    return load_image_background(spec, size)
