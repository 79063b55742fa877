"""The CAD renderer (the paper's X^r) and the simulated endoscope camera.

Image conventions (both renderers). Images are indexed ``[row, column]`` = ``[v, u]``;
``u`` grows to the right and ``v`` downwards. With the default mount:

* ``theta1 > 0`` (pitch) moves the tip **up** in the image (``v`` decreases);
* ``theta2 > 0`` (yaw, applied after pitch) moves the tip to the **right** (``u``
  increases).

Both cameras use the same calibration (:class:`~endoservo.scene.config.CameraCalibration`),
lens distortion included. A CAD silhouette of any ``size`` shows the full calibrated
640x480 field of view resized to ``size`` (so a 100x100 silhouette squeezes the 4:3 view
horizontally, exactly as ``cv2.resize`` of an endoscope frame to 100x100 would).

Compositing. The endoscope renders the metallic instrument under the endoscope's own
lights over an empty (black) scene, in one colour pass. The non-black pixels are the
instrument's coverage (every drawn pixel is lit at least by the headlight's ambient, so
this equals depth < 1 without reading depth back). The coverage goes through the same
lens remap as the colour (so the returned mask is pixel-aligned with the image) and is
then used as alpha to composite the instrument over the background image. The
background is a flat photo-like backdrop in image space (a user's photo from a real
endoscope already carries its lens distortion, so it is not distorted again). Polished
steel also mirrors its surroundings: a blurred copy of the background, weighted by
coverage (``ENVIRONMENT_REFLECTANCE``), is added on the instrument.

Motion blur. The tip's image-space displacement over the exposure (``exposure_s`` times
the joint velocities, centred on the pose) sets a line kernel; the blurred instrument
layer is blended in along the image axis from the pitch section (weight 0, the shaft does
not move) to the tip (weight 1). The mask is the blurred coverage >= 50 %.

Processes and threads. Each renderer owns an EGL context and is not thread-safe. For
parallel dataset rendering, create renderers inside each worker process.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from endoservo.errors import EndoservoError, check_int, check_range

from .backgrounds import load_background
from .config import ANGLE_LIMIT_DEG, SceneConfig, check_angles
from .corruption import (
    add_sensor_noise,
    drift_phases,
    frame_gains,
    jpeg_roundtrip,
    motion_blur_kernel,
    noise_bank,
    noise_std_lut,
    vignetting_map,
)
from .gl import GLCanvas
from .lens import LensMap, fovy_deg, project_points
from .mjcf import TIP_SITE, InstrumentModel, Mismatch, mount_rotation

#: Largest accepted joint speed, deg/s.
MAX_JOINT_SPEED_DEG_S: float = 5000.0
#: Largest accepted CAD silhouette side, pixels.
MAX_CAD_SIDE_PX: int = 2048
_MAX_CACHED_SIZES = 8
#: Largest GL canvas side a CAD silhouette may need (px); llvmpipe allows 16384.
MAX_CANVAS_PX = 8192
_BLUR_BASE_SITE = "pitch0_site"
#: Fraction of the (blurred) surroundings that the steel mirrors.
ENVIRONMENT_REFLECTANCE: float = 0.25


def _check_size(size: tuple[int, int]) -> tuple[int, int]:
    if not isinstance(size, tuple | list) or len(size) != 2:
        raise EndoservoError(f"size={size!r} is not a (width, height) pair of integers")
    w = check_int("size width", size[0], 4, MAX_CAD_SIDE_PX)
    h = check_int("size height", size[1], 4, MAX_CAD_SIDE_PX)
    return w, h


class _InstrumentView:
    """Shared part of both renderers: one compiled model and its fixed camera."""

    config: SceneConfig
    _model: InstrumentModel

    def project(
        self,
        theta1_deg: float,
        theta2_deg: float,
        size: tuple[int, int] | None = None,
        sites: list[str] | None = None,
    ) -> np.ndarray:
        """Image coordinates of instrument sites (default: the tip between the jaws).

        Parameters
        ----------
        theta1_deg, theta2_deg
            Joint angles, degrees.
        size
            Output ``(width, height)``; default the calibration's 640x480.
        sites
            Site names; see the MJCF model (``tip``, ``jaw_l_tip``, ``jaw_r_tip``,
            ``pitch0_site``...).

        Returns
        -------
        ndarray
            Shape (N, 2), float64 ``(u, v)`` pixels, lens distortion included.
        """
        if size is not None:
            size = _check_size(size)
        self._model.set_pose(theta1_deg, theta2_deg)
        pts = self._model.site_positions(sites or [TIP_SITE])
        rot, trans = self._model.camera_extrinsics()
        return project_points(self.config.camera, pts, rot, trans, size)


class CadRenderer(_InstrumentView):
    """Clean binary silhouettes of the nominal (CAD) instrument: the paper's X^r.

    Uses MuJoCo segmentation rendering (headless EGL), then the calibrated lens remap
    (bilinear, as a coverage estimate) at ``cad_supersample`` times the requested
    resolution, area-averaged down: a pixel is instrument when at least half of it is
    covered. One GL canvas is kept per requested size (up to 8 sizes).

    Parameters
    ----------
    config
        Scene configuration; only ``camera``, ``mount``, ``instrument`` and
        ``cad_supersample`` are used (the CAD model has no mismatch and no corruption).
    """

    def __init__(self, config: SceneConfig | None = None) -> None:
        self.config = config if config is not None else SceneConfig()
        if not isinstance(self.config, SceneConfig):
            raise EndoservoError(f"config={config!r} is not a SceneConfig")
        calib = self.config.camera
        self._model = InstrumentModel(
            self.config.instrument,
            np.asarray(self.config.mount.position_mm, float),
            mount_rotation(self.config.mount),
            fovy_deg=fovy_deg(calib),
            msaa_samples=0,
        )
        self._targets: OrderedDict[tuple[int, int], tuple[GLCanvas, LensMap]] = OrderedDict()

    def _target(self, size: tuple[int, int]) -> tuple[GLCanvas, LensMap]:
        target = self._targets.get(size)
        if target is None:
            s = self.config.cad_supersample
            calib = self.config.camera
            out = (size[0] * s, size[1] * s)
            # LensMap's density is vertical; an output wider than the calibration's aspect
            # has finer pixels horizontally, and needs the canvas denser by as much
            pitch_v = calib.height_px / out[1] / calib.fy_px  # tan per output px
            pitch_u = calib.width_px / out[0] / calib.fx_px
            density = max(1.0, pitch_v / pitch_u)
            canvas_size = LensMap.canvas_size_for(calib, out, density)
            if max(canvas_size) > MAX_CANVAS_PX:  # before the maps, which take GBs then
                raise EndoservoError(
                    f"size={size} with cad_supersample={s} needs a {canvas_size[0]}x"
                    f"{canvas_size[1]} GL canvas; valid: a size (or supersample) whose "
                    f"canvas fits {MAX_CANVAS_PX} px a side"
                )
            lens = LensMap.build(calib, out, density=density)
            canvas = GLCanvas(
                self._model.model, self._model.camera_id, lens.canvas_size, segmentation=True
            )
            target = (canvas, lens)
            self._targets[size] = target
            if len(self._targets) > _MAX_CACHED_SIZES:
                _, (old, _) = self._targets.popitem(last=False)
                old.close()
        else:
            self._targets.move_to_end(size)
        return target

    def render(
        self, theta1_deg: float, theta2_deg: float, size: tuple[int, int] = (100, 100)
    ) -> np.ndarray:
        """Render the nominal instrument's silhouette.

        Parameters
        ----------
        theta1_deg
            Pitch angle, degrees, in [-90, 90].
        theta2_deg
            Yaw angle (after pitch), degrees, in [-90, 90].
        size
            Output ``(width, height)`` in pixels; the full 640x480 field of view is
            resized to it.

        Returns
        -------
        ndarray
            bool, shape (height, width); True on the instrument.
        """
        w, h = _check_size(size)
        self._model.set_pose(theta1_deg, theta2_deg)
        canvas, lens = self._target((w, h))
        canvas.render(self._model.data)
        ids = cv2.extractChannel(canvas.rgb, 0)  # segid + 1 (low byte); 0 = background
        cv2.threshold(ids, 0, 255, cv2.THRESH_BINARY, dst=ids)
        # Bilinear sampling of the binary canvas estimates coverage without the ties
        # that nearest sampling plus an even box filter would produce.
        cover = cv2.remap(ids, lens.map1, lens.map2, cv2.INTER_LINEAR)
        if self.config.cad_supersample > 1:
            cover = cv2.resize(cover, (w, h), interpolation=cv2.INTER_AREA)
        return cover >= 128

    def close(self) -> None:
        """Free the GL canvases."""
        for canvas, _ in self._targets.values():
            canvas.close()
        self._targets.clear()


@dataclass(frozen=True)
class EndoscopeFrame:
    """One simulated endoscope frame.

    Attributes
    ----------
    image
        uint8 RGB, shape (480, 640, 3) for the default calibration.
    mask
        bool, shape (480, 640): ground-truth instrument pixels, after the same lens
        distortion (and motion blur: coverage >= 50 %) as the image.
    theta1_deg, theta2_deg
        The joint angles rendered (the middle of the exposure).
    frame_index
        The frame number that seeded the per-frame randomness.
    motion_blur_px
        Image-space tip motion ``(du, dv)`` during the exposure, pixels.
    """

    image: np.ndarray
    mask: np.ndarray
    theta1_deg: float
    theta2_deg: float
    frame_index: int
    motion_blur_px: tuple[float, float]


class EndoscopeRenderer(_InstrumentView):
    """What the physical USB endoscope sees: the "physical" instrument on a background.

    The instrument is the CAD model perturbed by a seeded :class:`~endoservo.scene.mjcf.
    Mismatch` (link lengths and camera pose, magnitudes from ``config.mismatch``). Frames
    are deterministic: the same ``(config, background, seed, pose, velocities,
    frame_index)`` always gives the same image. Per-frame randomness (noise, exposure
    jitter) comes from a generator seeded by ``(seed, frame_index)``; the slow exposure and
    white-balance drifts are smooth functions of ``frame_index / frame_rate_hz`` with
    seeded phases.

    Parameters
    ----------
    config
        Scene configuration.
    background
        ``"colon"``, ``"stomach"``, ``"larynx"`` or the path of an image file.
    seed
        Seeds the mismatch, the drifts and the per-frame noise (an integer >= 0).
    background_seed
        Seed of a procedural background texture (the "printed photo"); fixed by default,
        so every run sees the same colon.
    """

    def __init__(
        self,
        config: SceneConfig | None = None,
        background: str | Path = "colon",
        seed: int = 0,
        *,
        background_seed: int = 0,
    ) -> None:
        self.config = config if config is not None else SceneConfig()
        if not isinstance(self.config, SceneConfig):
            raise EndoservoError(f"config={config!r} is not a SceneConfig")
        self.seed = check_int("seed", seed, 0)
        calib = self.config.camera
        self.size = (calib.width_px, calib.height_px)
        w, h = self.size
        bg = load_background(
            background, self.size, check_int("background_seed", background_seed, 0)
        )
        self.mismatch = Mismatch.sample(self.config.mismatch, self.seed)
        geometry, cam_pos, cam_rot = self.mismatch.apply(self.config.instrument, self.config.mount)
        self._model = InstrumentModel(
            geometry, cam_pos, cam_rot, fovy_deg=fovy_deg(calib), msaa_samples=0
        )
        self._blur_model = InstrumentModel(
            geometry, cam_pos, cam_rot, fovy_deg=fovy_deg(calib), msaa_samples=0
        )
        self._lens = LensMap.build(calib, self.size)
        self._canvas = GLCanvas(self._model.model, self._model.camera_id, self._lens.canvas_size)
        self._closed = False
        cw, ch = self._lens.canvas_size
        self._layer_src = np.empty((ch, cw, 4), np.uint8)
        self._background = np.ascontiguousarray(bg)
        blurred = cv2.GaussianBlur(bg, (0, 0), 0.04 * w)
        self._environment = cv2.convertScaleAbs(blurred, alpha=ENVIRONMENT_REFLECTANCE)
        self._noise_lut = noise_std_lut(self.config.corruption)
        corr = self.config.corruption
        self._vignette = vignetting_map(calib, corr.vignetting) if corr.vignetting > 0 else None
        self._noise_bank = (
            noise_bank(self.seed, 2 * w * h * 3)
            if corr.read_noise_dn > 0 or corr.shot_noise_gain > 0
            else None
        )
        self._phases = drift_phases(self.seed)
        #: Wall time of the stages of the last :meth:`render`, milliseconds.
        self.last_timings_ms: dict[str, float] = {}

    def _tip_motion_px(
        self, theta1_deg: float, theta2_deg: float, v1_deg_s: float, v2_deg_s: float
    ) -> tuple[float, float]:
        """Image-space tip displacement over the exposure (centred on the pose)."""
        exposure = self.config.corruption.exposure_s
        if exposure == 0 or (v1_deg_s == 0 and v2_deg_s == 0):
            return 0.0, 0.0
        m = self._blur_model
        pts = []
        lim = ANGLE_LIMIT_DEG  # a fast joint near the limit: the tip stops there
        for sign in (-0.5, 0.5):
            m.set_pose_unchecked(
                min(max(theta1_deg + sign * v1_deg_s * exposure, -lim), lim),
                min(max(theta2_deg + sign * v2_deg_s * exposure, -lim), lim),
            )
            pts.append(m.site_positions([TIP_SITE])[0])
        rot, trans = self._model.camera_extrinsics()
        uv = project_points(self.config.camera, np.array(pts), rot, trans)
        du, dv = uv[1] - uv[0]
        return float(du), float(dv)

    def _blur_weight(self, roi: tuple[int, int, int, int]) -> np.ndarray:
        """Motion-blur weight over ``roi`` (x, y, w, h): 0 at the pitch section, 1 at the tip.

        Uses the current pose of the model; float32, shape (h, w).
        """
        x, y, rw, rh = roi
        rot, trans = self._model.camera_extrinsics()
        pts = self._model.site_positions([_BLUR_BASE_SITE, TIP_SITE])
        (bu, bv), (tu, tv) = project_points(self.config.camera, pts, rot, trans)
        du, dv = tu - bu, tv - bv
        norm = max(du * du + dv * dv, 1.0)
        us = (np.arange(x, x + rw, dtype=np.float32) - np.float32(bu)) * np.float32(du / norm)
        vs = (np.arange(y, y + rh, dtype=np.float32) - np.float32(bv)) * np.float32(dv / norm)
        weight = us[None, :] + vs[:, None]
        return np.clip(weight, 0.0, 1.0, out=weight)

    def render(
        self,
        theta1_deg: float,
        theta2_deg: float,
        theta1_vel_deg_s: float = 0.0,
        theta2_vel_deg_s: float = 0.0,
        frame_index: int = 0,
    ) -> EndoscopeFrame:
        """Render one endoscope frame.

        Parameters
        ----------
        theta1_deg, theta2_deg
            Joint angles (pitch, then yaw), degrees, each in [-90, 90]: the pose at the
            middle of the exposure.
        theta1_vel_deg_s, theta2_vel_deg_s
            Joint velocities, deg/s, for the motion blur.
        frame_index
            Frame number (>= 0): seeds the per-frame noise and sets the drift time.

        Returns
        -------
        EndoscopeFrame
            The image (uint8 RGB, (480, 640, 3)) and its ground-truth mask.
        """
        if self._closed:
            raise EndoservoError("this EndoscopeRenderer is closed; create a new one to render")
        t1, t2 = check_angles(theta1_deg, theta2_deg)
        lim = MAX_JOINT_SPEED_DEG_S
        v1 = check_range("theta1_vel_deg_s", theta1_vel_deg_s, -lim, lim, " deg/s")
        v2 = check_range("theta2_vel_deg_s", theta2_vel_deg_s, -lim, lim, " deg/s")
        index = check_int("frame_index", frame_index, 0)
        corr = self.config.corruption
        w, h = self.size
        clock = time.perf_counter
        t0 = clock()

        # 1. Render colour on the pinhole canvas (bottom-up rows), and pack it with the
        #    coverage as RGBA. The scene behind the instrument is black, and every drawn
        #    pixel carries at least the headlight's ambient (13-14 DN in its largest
        #    channel; OpenCV's grey is > 0 from 5 DN in any channel). So grey > 0 is
        #    exactly "drawn" (depth < 1), which saves the depth readback.
        self._model.set_pose(t1, t2)
        canvas = self._canvas
        canvas.render(self._model.data)
        src = self._layer_src
        cv2.cvtColor(canvas.rgb, cv2.COLOR_RGB2RGBA, dst=src)
        cover = cv2.compare(cv2.cvtColor(canvas.rgb, cv2.COLOR_RGB2GRAY), 0, cv2.CMP_GT)
        cv2.insertChannel(cover, src, 3)
        t_render = clock()

        # 2. Lens distortion (and the vertical flip) in one remap of colour + coverage.
        #    The scene behind the instrument is black, so the colour is premultiplied.
        layer = cv2.remap(src, self._lens.map1, self._lens.map2, cv2.INTER_LINEAR)
        t_lens = clock()

        # 3. Motion blur of the instrument layer along the tip's image-space motion.
        alpha = cv2.extractChannel(layer, 3)
        x, y, bw, bh = cv2.boundingRect(alpha)
        blur = self._tip_motion_px(t1, t2, v1, v2)
        kernel = motion_blur_kernel(blur)
        if kernel is not None and bw > 0:
            half = kernel.shape[0] // 2
            x0, y0 = max(0, x - half), max(0, y - half)
            x1, y1 = min(w, x + bw + half), min(h, y + bh + half)
            sub = np.ascontiguousarray(layer[y0:y1, x0:x1])
            blurred = cv2.filter2D(sub, -1, kernel, borderType=cv2.BORDER_CONSTANT)
            # The shaft does not move and the blur grows towards the tip: blend the
            # blurred layer in along the image axis from the pitch section to the tip.
            weight = self._blur_weight((x0, y0, x1 - x0, y1 - y0))
            layer[y0:y1, x0:x1] = cv2.blendLinear(blurred, sub, weight, 1.0 - weight)
            alpha = cv2.extractChannel(layer, 3)
        mask = alpha >= 128
        t_blur = clock()

        # 4. Composite the premultiplied instrument over the background (8-bit).
        #    Polished steel also mirrors the surrounding tissue: a blurred copy of the
        #    background, weighted by coverage, stands in for that environment reflection.
        inv = cv2.cvtColor(cv2.bitwise_not(alpha), cv2.COLOR_GRAY2RGB)
        comp = cv2.multiply(self._background, inv, scale=1.0 / 255.0)
        comp = cv2.add(comp, cv2.cvtColor(layer, cv2.COLOR_RGBA2RGB))
        env = cv2.multiply(
            self._environment, cv2.cvtColor(alpha, cv2.COLOR_GRAY2RGB), scale=1 / 255
        )
        comp = cv2.add(comp, env)
        t_comp = clock()

        # 5. Exposure / white balance / vignetting, then sensor noise, then 8 bits.
        rng = np.random.default_rng([self.seed, index, 0x6E6F6973])  # "nois" stream
        g = frame_gains(corr, self._phases, index, rng)
        gains = (float(g[0]), float(g[1]), float(g[2]), 0.0)
        if self._vignette is not None:
            img = cv2.multiply(comp, cv2.multiply(self._vignette, gains), dtype=cv2.CV_32F)
        else:
            img = cv2.multiply(comp.astype(np.float32), gains)
        if self._noise_bank is not None:
            offset = int(rng.integers(0, self._noise_bank.size - img.size + 1))
            noise = self._noise_bank[offset : offset + img.size].reshape(img.shape)
            # the std follows the exposed signal: gains and vignetting come first
            img = add_sensor_noise(img, cv2.convertScaleAbs(img), self._noise_lut, noise)
        rgb = cv2.convertScaleAbs(cv2.max(img, (0.0, 0.0, 0.0, 0.0)))  # round, saturate
        t_photo = clock()

        # 6. The camera's JPEG compression.
        if corr.jpeg_quality is not None:
            rgb = jpeg_roundtrip(rgb, corr.jpeg_quality)
        t_end = clock()

        self.last_timings_ms = {
            "render": 1e3 * (t_render - t0),
            "lens": 1e3 * (t_lens - t_render),
            "blur": 1e3 * (t_blur - t_lens),
            "composite": 1e3 * (t_comp - t_blur),
            "photometric": 1e3 * (t_photo - t_comp),
            "jpeg": 1e3 * (t_end - t_photo),
        }
        return EndoscopeFrame(
            image=rgb,
            mask=mask,
            theta1_deg=t1,
            theta2_deg=t2,
            frame_index=index,
            motion_blur_px=blur,
        )

    def close(self) -> None:
        """Free the GL canvas; :meth:`render` refuses to run afterwards."""
        self._canvas.close()
        self._closed = True
