"""Image corruptions of the simulated USB endoscope.

Pure functions over arrays. The endoscope renderer applies them in this order, after the
lens distortion and the compositing over the background:

1. motion blur of the instrument layer (:func:`motion_blur_kernel`), along the
   image-space motion of the tip during the exposure;
2. exposure and white-balance gains, times the vignetting map (:func:`frame_gains`,
   :func:`vignetting_map`);
3. sensor noise: shot noise plus read noise (:func:`add_sensor_noise`);
4. quantisation to 8 bits and JPEG compression (:func:`jpeg_roundtrip`).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from endoservo.errors import EndoservoError

from .config import CameraCalibration, CorruptionConfig

#: Longest motion-blur streak, pixels.
MAX_BLUR_PX: float = 120.0


def vignetting_map(calib: CameraCalibration, strength: float) -> np.ndarray:
    """Radial illumination fall-off of lens and light, centred on the principal point.

    ``gain = 1 - strength * rho**2 * (0.6 + 0.4 * rho**2)`` with ``rho`` the distance from
    the principal point divided by the distance to the farthest corner.

    Returns
    -------
    ndarray
        float32, shape (height, width, 3) (the same gain on every channel), values in
        ``[1 - strength, 1]``.
    """
    w, h = calib.width_px, calib.height_px
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    dx, dy = xx - calib.cx_px, yy - calib.cy_px
    corner = max(
        math.hypot(x, y)
        for x in (calib.cx_px, w - calib.cx_px)
        for y in (calib.cy_px, h - calib.cy_px)
    )
    rho2 = (dx * dx + dy * dy) / (corner * corner)
    gain = 1.0 - strength * rho2 * (0.6 + 0.4 * rho2)
    return np.repeat(gain[..., None], 3, axis=2).astype(np.float32)


def drift_phases(seed: int) -> np.ndarray:
    """Seeded phases and rates of the slow drifts: shape (2, 4) ``[phase, rate]`` rows.

    Column 0 is the exposure drift, columns 1-3 the red, green and blue white balance.
    """
    rng = np.random.default_rng([int(seed), 0x64726674])  # "drft" stream
    return np.stack([rng.uniform(0.0, 2.0 * np.pi, 4), rng.uniform(0.7, 1.3, 4)])


def frame_gains(
    config: CorruptionConfig, phases: np.ndarray, frame_index: int, rng: np.random.Generator
) -> np.ndarray:
    """Per-channel gains of one frame: exposure drift and jitter times white balance.

    Parameters
    ----------
    config
        Corruption magnitudes.
    phases
        From :func:`drift_phases`.
    frame_index
        Frame number; time is ``frame_index / frame_rate_hz``.
    rng
        The frame's generator (for the jitter).

    Returns
    -------
    ndarray
        float64, shape (3,), RGB gains.
    """
    t = frame_index / config.frame_rate_hz
    omega = 2.0 * np.pi / config.drift_period_s * phases[1]
    wave = np.sin(omega * t + phases[0])
    exposure = 1.0 + config.exposure_drift * wave[0]
    if config.exposure_jitter > 0:
        exposure *= math.exp(config.exposure_jitter * float(rng.standard_normal()))
    wb = 1.0 + config.white_balance_drift * wave[1:]
    wb /= wb.mean()  # white balance moves colour, not brightness
    return exposure * wb


def motion_blur_kernel(displacement_px: tuple[float, float]) -> np.ndarray | None:
    """A normalised line kernel for a motion of ``(du, dv)`` pixels during the exposure.

    The line is centred (the labelled pose is the middle of the exposure) and drawn with
    sub-pixel, bilinear splatting. Returns None for motions under half a pixel; motions
    longer than :data:`MAX_BLUR_PX` are clipped to that length.

    Returns
    -------
    ndarray or None
        float32, shape (k, k) with odd ``k``, summing to 1.
    """
    du, dv = displacement_px
    length = math.hypot(du, dv)
    if not length >= 0.5:
        return None
    if length > MAX_BLUR_PX:  # bound the cost; such a frame is a smear anyway
        du, dv = du * MAX_BLUR_PX / length, dv * MAX_BLUR_PX / length
        length = MAX_BLUR_PX
    half = math.ceil(0.5 * max(abs(du), abs(dv))) + 1
    k = 2 * half + 1
    kernel = np.zeros((k, k), np.float32)
    n = max(2, math.ceil(4 * length) + 1)
    for s in np.linspace(-0.5, 0.5, n):
        x, y = half + s * du, half + s * dv
        x0, y0 = math.floor(x), math.floor(y)
        fx, fy = x - x0, y - y0
        kernel[y0, x0] += (1 - fx) * (1 - fy)
        kernel[y0, x0 + 1] += fx * (1 - fy)
        kernel[y0 + 1, x0] += (1 - fx) * fy
        kernel[y0 + 1, x0 + 1] += fx * fy
    kernel /= kernel.sum()
    return kernel


def noise_bank(seed: int, n: int) -> np.ndarray:
    """A seeded bank of ``n`` standard-normal float32 samples (see :func:`add_sensor_noise`).

    Drawing 0.9 M fresh normals per frame costs ~9 ms with NumPy, a third of the frame
    budget; instead each frame takes a window of this bank at an offset drawn uniformly
    from the frame's own generator, so noise is deterministic in ``(seed, frame_index)``.
    With a bank of twice the frame's size there are about 0.92 M offsets, so two frames of
    one seed share their noise field with probability ~1e-6 per pair (19 of the 18 M
    pairs among frames 0-5999 of seed 0), and frames whose offsets are close share a
    pattern shifted by a few pixels. A database renders each (pose, background) once, so
    such a pair shows two different poses; a new seed gives a new bank.
    """
    rng = np.random.default_rng([int(seed), 0x62616E6B])  # "bank" stream
    return rng.standard_normal(n, dtype=np.float32)


def noise_std_lut(config: CorruptionConfig) -> np.ndarray:
    """Noise std per 8-bit signal level, float32 of shape (256,) (for ``cv2.LUT``).

    ``std = sqrt(read_noise_dn**2 + shot_noise_gain * signal)``.
    """
    signal = np.arange(256, dtype=np.float64)
    return np.sqrt(config.read_noise_dn**2 + config.shot_noise_gain * signal).astype(np.float32)


def add_sensor_noise(
    image: np.ndarray, signal: np.ndarray, std_lut: np.ndarray, noise: np.ndarray
) -> np.ndarray:
    """Add shot and read noise to a float32 image (in DN, 0-255).

    The noise std is looked up from the 8-bit ``signal``, independently per pixel and
    channel. The renderer passes the exposed image itself (after exposure, white balance
    and vignetting, rounded and saturated): shot noise follows the light that reaches the
    sensor, so a vignetted corner is as much quieter as it is darker.

    Parameters
    ----------
    image
        float32, shape (H, W, 3), the exposed image.
    signal
        uint8, shape (H, W, 3), the signal that sets the shot noise (the exposed image).
    std_lut
        From :func:`noise_std_lut`.
    noise
        Standard-normal float32 samples of the image's shape (read only).

    Returns
    -------
    ndarray
        The noisy image, float32 of the same shape.
    """
    std = cv2.LUT(signal, std_lut)
    return cv2.add(image, cv2.multiply(noise, std))


def jpeg_roundtrip(rgb: np.ndarray, quality: int) -> np.ndarray:
    """Compress and decompress an RGB uint8 image with JPEG at ``quality`` (1-100)."""
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV always encodes a valid uint8 image
        raise EndoservoError("JPEG encoding of the endoscope frame failed")
    return cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
