"""Lens model: from MuJoCo's pinhole render canvas to the calibrated, distorted image.

MuJoCo renders an ideal pinhole image with square pixels, its principal point at the
centre and rows stored bottom-up (OpenGL). The calibrated camera has its own focal
lengths, an off-centre principal point and Brown-Conrady distortion. A :class:`LensMap`
precomputes, for every output pixel, where to sample the render canvas: the output pixel
is undistorted with the calibration (``cv2.undistortPointsIter``), and the resulting
normalised ray is projected into the canvas. One ``cv2.remap`` then yields the distorted
image, with the vertical flip folded in for free.

Output sizes other than the calibration's native size show the *full* calibrated field
of view resized (non-uniformly if the aspect differs) to that size: output pixel
``(u, v)`` of a ``W x H`` image is the native pixel ``((u + 0.5) * W0 / W - 0.5,
(v + 0.5) * H0 / H - 0.5)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from endoservo.errors import EndoservoError

from .config import CameraCalibration

#: Extra border of the render canvas beyond the undistorted image's extent, in native px.
_CANVAS_MARGIN_PX = 3.0
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


def native_grid(calib: CameraCalibration, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Native (calibration) pixel coordinates of the centres of a ``size`` grid.

    Parameters
    ----------
    calib
        The calibration.
    size
        Output ``(width, height)`` in pixels.

    Returns
    -------
    tuple of ndarray
        ``(u, v)``, each float64 of shape (height, width).
    """
    w, h = size
    u = (np.arange(w) + 0.5) * (calib.width_px / w) - 0.5
    v = (np.arange(h) + 0.5) * (calib.height_px / h) - 0.5
    return np.meshgrid(u, v)


def undistort_pixels(calib: CameraCalibration, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Normalised undistorted ray coordinates ``(x, y)`` of native pixels ``(u, v)``.

    Returns
    -------
    ndarray
        Shape ``u.shape + (2,)``, float64; ``x`` right and ``y`` down (OpenCV).
    """
    pts = np.stack([u.ravel(), v.ravel()], axis=-1).reshape(-1, 1, 2).astype(np.float64)
    if calib.has_distortion:
        k, d = calib.camera_matrix, calib.dist_coeffs
        if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4.x
            und = cv2.undistortPointsIter(pts, k, d, None, None, _UNDISTORT_CRITERIA)
        else:  # OpenCV 5.x folded the criteria into undistortPoints
            und = cv2.undistortPoints(pts, k, d, R=None, P=None, criteria=_UNDISTORT_CRITERIA)
        err = np.abs(distort_normalized(calib, und.reshape(-1, 2)) - pts.reshape(-1, 2)).max()
        if not err < 1e-3:
            raise EndoservoError(
                f"the lens (k1={calib.k1}, k2={calib.k2}, k3={calib.k3}, p1={calib.p1}, "
                f"p2={calib.p2}) cannot be inverted over the image: OpenCV's undistortion "
                f"leaves {err:.3g} px; valid: a distortion that OpenCV can undistort to "
                "1e-3 px out to the image border"
            )
    else:
        und = np.empty_like(pts)
        und[..., 0] = (pts[..., 0] - calib.cx_px) / calib.fx_px
        und[..., 1] = (pts[..., 1] - calib.cy_px) / calib.fy_px
    return und.reshape(*u.shape, 2)


def distort_normalized(calib: CameraCalibration, xy: np.ndarray) -> np.ndarray:
    """Pixel coordinates of normalised undistorted rays ``xy`` (shape (N, 2)).

    The Brown-Conrady model in OpenCV's convention; returns shape (N, 2), float64.
    """
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (calib.k1 + r2 * (calib.k2 + r2 * calib.k3))
    xd = x * radial + 2 * calib.p1 * x * y + calib.p2 * (r2 + 2 * x * x)
    yd = y * radial + calib.p1 * (r2 + 2 * y * y) + 2 * calib.p2 * x * y
    return np.stack([calib.fx_px * xd + calib.cx_px, calib.fy_px * yd + calib.cy_px], axis=-1)


@lru_cache(maxsize=8)
def canvas_extent(calib: CameraCalibration) -> tuple[float, float]:
    """Half extents ``(tan_x, tan_y)`` of the undistorted rays the image needs.

    These bound the render canvas: MuJoCo renders with ``fovy = 2 * atan(tan_y)``.
    """
    m = _CANVAS_MARGIN_PX
    us = np.linspace(-m, calib.width_px - 1 + m, 513)
    vs = np.linspace(-m, calib.height_px - 1 + m, 385)
    border_u = np.concatenate([us, us, np.full_like(vs, us[0]), np.full_like(vs, us[-1])])
    border_v = np.concatenate([np.full_like(us, vs[0]), np.full_like(us, vs[-1]), vs, vs])
    xy = undistort_pixels(calib, border_u, border_v)
    return float(np.abs(xy[:, 0]).max()), float(np.abs(xy[:, 1]).max())


def fovy_deg(calib: CameraCalibration) -> float:
    """Vertical field of view (degrees) of the MuJoCo render canvas for ``calib``."""
    return math.degrees(2.0 * math.atan(canvas_extent(calib)[1]))


@dataclass(frozen=True)
class LensMap:
    """Precomputed remap from a MuJoCo render canvas to a calibrated output image.

    Attributes
    ----------
    out_size
        Output ``(width, height)``.
    canvas_size
        Render canvas ``(width, height)`` that the maps sample.
    map1, map2
        Fixed-point maps for ``cv2.remap`` (``CV_16SC2`` and ``CV_16UC1``).
    map_x, map_y
        The same maps in float32 (for nearest-neighbour remaps), shape (H, W).
    """

    out_size: tuple[int, int]
    canvas_size: tuple[int, int]
    map1: np.ndarray
    map2: np.ndarray
    map_x: np.ndarray
    map_y: np.ndarray

    @staticmethod
    def canvas_size_for(
        calib: CameraCalibration, out_size: tuple[int, int], density: float = 1.0
    ) -> tuple[int, int]:
        """The GL canvas (width, height) that :meth:`build` makes for these arguments,
        without building the maps (so that a size too large is refused first)."""
        tan_x, tan_y = canvas_extent(calib)
        scale_v = calib.height_px / out_size[1]  # native px per output px, vertically
        ch = max(8, math.ceil(2.0 * tan_y * calib.fy_px / scale_v * density))
        cw = max(8, math.ceil(ch * tan_x / tan_y))
        return cw, ch

    @classmethod
    def build(
        cls, calib: CameraCalibration, out_size: tuple[int, int], density: float = 1.0
    ) -> LensMap:
        """Build the maps for an output of ``out_size`` (width, height).

        Parameters
        ----------
        calib
            The camera calibration (its distortion is applied).
        out_size
            Output image size in pixels.
        density
            Canvas pixels per output pixel, vertically, at the image centre.
        """
        w, h = out_size
        _, tan_y = canvas_extent(calib)
        cw, ch = cls.canvas_size_for(calib, out_size, density)
        tan_x_canvas = tan_y * cw / ch  # >= tan_x: square canvas pixels
        u, v = native_grid(calib, out_size)
        xy = undistort_pixels(calib, u, v)
        map_x = ((xy[..., 0] / tan_x_canvas + 1.0) * 0.5 * cw - 0.5).astype(np.float32)
        map_y = ((1.0 - xy[..., 1] / tan_y) * 0.5 * ch - 0.5).astype(np.float32)
        map1, map2 = cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)
        return cls((w, h), (cw, ch), map1, map2, map_x, map_y)


def project_points(
    calib: CameraCalibration,
    points_world: np.ndarray,
    rotation: np.ndarray,
    translation: np.ndarray,
    out_size: tuple[int, int] | None = None,
) -> np.ndarray:
    """Project world points (metres) to calibrated, distorted pixel coordinates.

    Parameters
    ----------
    calib
        The calibration.
    points_world
        Shape (N, 3).
    rotation, translation
        OpenCV extrinsics, ``x_cam = rotation @ x_world + translation``.
    out_size
        If given, coordinates are rescaled to an output of this ``(width, height)``
        (full field of view resized, see module docstring).

    Returns
    -------
    ndarray
        Shape (N, 2), float64, ``(u, v)`` pixels (u right, v down).
    """
    rvec, _ = cv2.Rodrigues(np.asarray(rotation, np.float64))
    pts, _ = cv2.projectPoints(
        np.asarray(points_world, np.float64).reshape(-1, 1, 3),
        rvec,
        np.asarray(translation, np.float64),
        calib.camera_matrix,
        calib.dist_coeffs,
    )
    uv = pts.reshape(-1, 2)
    if out_size is not None:
        w, h = out_size
        uv = (uv + 0.5) * np.array([w / calib.width_px, h / calib.height_px]) - 0.5
    return uv
