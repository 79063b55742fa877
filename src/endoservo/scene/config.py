"""Frozen, keyword-only configuration of the scene stage.

Units are in the field names: ``_mm`` millimetres, ``_deg`` degrees, ``_px`` pixels,
``_s`` seconds, ``_hz`` hertz. Every config validates itself in ``__post_init__`` and
raises :class:`~endoservo.errors.EndoservoError` naming the field, the bad value and the
valid range.

World frame (MuJoCo, metres inside the model): the instrument leaves the endoscope tip at
the origin and points along +x; +z is "up" and +y is the instrument's left. The endoscope
camera sits behind and above the instrument channel and looks along +x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from endoservo.errors import (
    EndoservoError,
    check_finite,
    check_int,
    check_positive,
    check_range,
)

#: Joint angles accepted by every renderer, in degrees (inclusive).
ANGLE_LIMIT_DEG: float = 90.0
#: Widest field of view a calibration may give the rendering camera (deg, corner to axis
#: and back, along the wider of the two image axes).
MAX_FOV_DEG: float = 170.0
#: The paper's working range (Section II-C), in degrees: theta1 (pitch) and theta2 (yaw).
PAPER_THETA1_RANGE_DEG: tuple[float, float] = (-5.0, 50.0)
PAPER_THETA2_RANGE_DEG: tuple[float, float] = (-50.0, 50.0)


def _check_vec3(name: str, value: tuple[float, float, float]) -> tuple[float, float, float]:
    if not isinstance(value, tuple | list) or len(value) != 3:
        raise EndoservoError(f"{name}={value!r} is not a 3-vector; expected (x, y, z)")
    return tuple(check_finite(f"{name}[{i}]", v) for i, v in enumerate(value))  # type: ignore[return-value]


@dataclass(frozen=True, kw_only=True)
class CameraCalibration:
    """Intrinsic calibration of the endoscope camera (OpenCV pinhole + Brown-Conrady).

    The defaults are the documented calibration of the simulated 640x480 USB endoscope
    (a MISUMI MD-V20904L-class micro camera): fx = 541.2 px, fy = 539.6 px, principal
    point (322.5, 236.8) px, with moderate barrel distortion (k1 = -0.28, k2 = 0.09,
    p1 = 0.0006, p2 = -0.0004, k3 = -0.012: the ray imaged at a corner is pulled in by
    ~17 % from where a pinhole would put it), as is typical of such wide-angle lenses.
    The pinhole alone (``fov_deg``) spans about 61 deg horizontally, 48 deg vertically
    and 73 deg diagonally; through the lens the frame sees about 67, 51 and 84 deg. The
    CAD camera and the endoscope camera share this calibration (the paper's "virtual
    camera with the same interior calibration parameters").

    Pixel convention: OpenCV's, i.e. ``u`` (column) grows to the right, ``v`` (row) grows
    downwards, and the centre of the top-left pixel is (0, 0).

    Attributes
    ----------
    width_px, height_px
        Image size of the calibration (the endoscope's native frame).
    fx_px, fy_px
        Focal lengths in pixels.
    cx_px, cy_px
        Principal point in pixels.
    k1, k2, k3
        Radial distortion coefficients (OpenCV order ``k1, k2, p1, p2, k3``).
    p1, p2
        Tangential distortion coefficients.
    """

    width_px: int = 640
    height_px: int = 480
    fx_px: float = 541.2
    fy_px: float = 539.6
    cx_px: float = 322.5
    cy_px: float = 236.8
    k1: float = -0.28
    k2: float = 0.09
    p1: float = 0.0006
    p2: float = -0.0004
    k3: float = -0.012

    def __post_init__(self) -> None:
        check_int("width_px", self.width_px, 16, 4096)
        check_int("height_px", self.height_px, 16, 4096)
        check_positive("fx_px", self.fx_px)
        check_positive("fy_px", self.fy_px)
        check_range("cx_px", self.cx_px, 0.0, float(self.width_px), " px")
        check_range("cy_px", self.cy_px, 0.0, float(self.height_px), " px")
        for name in ("k1", "k2", "k3"):
            check_range(name, getattr(self, name), -2.0, 2.0)
        for name in ("p1", "p2"):
            check_range(name, getattr(self, name), -0.05, 0.05)
        # The radial model must be monotonic out to the image corners, or the lens map
        # folds over itself and cannot be inverted. (Without radial terms it is the
        # identity, monotonic however wide the field of view.)
        corners_x = np.array([-self.cx_px, self.width_px - self.cx_px]) / self.fx_px
        corners_y = np.array([-self.cy_px, self.height_px - self.cy_px]) / self.fy_px
        r_corner = float(np.hypot(np.abs(corners_x).max(), np.abs(corners_y).max()))
        r_d_max = np.inf
        if any(getattr(self, name) != 0.0 for name in ("k1", "k2", "k3")):
            r_top = max(3.0, 3.0 * r_corner)  # far enough out for the corner of a wide lens
            # 1000 samples per unit radius out to 30, then geometric: the count grew as
            # 1 / f (GBs of samples at f = 1e-3 px)
            r_u = np.linspace(0.0, min(r_top, 30.0), int(1000 * min(r_top, 30.0)) + 1)
            if r_top > 30.0:
                r_u = np.concatenate([r_u, np.geomspace(30.0, r_top, 5000)[1:]])
            r_d = r_u * (1 + self.k1 * r_u**2 + self.k2 * r_u**4 + self.k3 * r_u**6)
            falling = np.nonzero(np.diff(r_d) <= 0)[0]
            r_d_max = float(r_d[falling[0]]) if falling.size else float(r_d[-1])
        if r_d_max < 1.02 * r_corner:
            raise EndoservoError(
                f"distortion (k1={self.k1}, k2={self.k2}, k3={self.k3}) folds over inside the "
                f"image (the radial map stops growing at r={r_d_max:.3f} < corner r="
                f"{r_corner:.3f}); valid: coefficients whose radial map is monotonic to the "
                "image corners"
            )
        tan_x, tan_y = np.abs(corners_x).max(), np.abs(corners_y).max()
        if self.has_distortion:
            # OpenCV's iterative undistortion must also converge out to the border, or the
            # renderers would fail to build their lens maps
            from endoservo.scene.lens import canvas_extent

            tan_x, tan_y = canvas_extent(self)
        fov_deg = 2.0 * math.degrees(math.atan(max(tan_x, tan_y)))
        if fov_deg > MAX_FOV_DEG:  # MuJoCo renders such a field of view (~180°) blank
            raise EndoservoError(
                f"fx_px={self.fx_px:g}, fy_px={self.fy_px:g} give a {fov_deg:.1f}° field of "
                f"view; valid: focal lengths for at most {MAX_FOV_DEG:g}° across"
            )

    @property
    def camera_matrix(self) -> np.ndarray:
        """The 3x3 intrinsic matrix K (float64)."""
        return np.array(
            [[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]]
        )

    @property
    def dist_coeffs(self) -> np.ndarray:
        """Distortion coefficients in OpenCV order ``(k1, k2, p1, p2, k3)`` (float64)."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3])

    @property
    def has_distortion(self) -> bool:
        """True when any distortion coefficient is non-zero."""
        return bool(np.any(self.dist_coeffs != 0))

    def without_distortion(self) -> CameraCalibration:
        """The same intrinsics with all distortion coefficients set to zero (a pinhole)."""
        return replace(self, k1=0.0, k2=0.0, p1=0.0, p2=0.0, k3=0.0)

    @property
    def fov_deg(self) -> tuple[float, float]:
        """Horizontal and vertical field of view of the undistorted pinhole, in degrees."""
        h = math.degrees(2 * math.atan(0.5 * self.width_px / self.fx_px))
        v = math.degrees(2 * math.atan(0.5 * self.height_px / self.fy_px))
        return h, v


@dataclass(frozen=True, kw_only=True)
class CameraMount:
    """Extrinsic pose of the endoscope camera relative to the instrument's exit point.

    The default mount puts the lens 6 mm behind the instrument's exit point, 5 mm to its
    left and 12 mm above it (the instrument channel sits below-right of the lens, as on a
    flexible endoscope), looking 7 deg down and 8 deg to the right. Over the paper's
    working range the whole bending section and the jaws stay inside the 640x480 frame
    (the centres of their sites keep at least ~27 px from the edges, the rendered jaws
    ~17 px, at full pitch); only the shaft enters from the bottom edge. The view
    from above keeps the distal links from foreshortening at small pitch, so that a 1 deg
    step of either joint changes pixels of a 100x100 silhouette everywhere in the range.

    Attributes
    ----------
    position_mm
        Camera centre in the world frame (x forward along the instrument, y left, z up).
    tilt_deg
        Downward pitch of the optical axis (positive looks down towards the instrument).
    pan_deg
        Rotation of the optical axis about world z (positive looks left).
    """

    position_mm: tuple[float, float, float] = (-6.0, 5.0, 12.0)
    tilt_deg: float = 7.0
    pan_deg: float = -8.0

    def __post_init__(self) -> None:
        _check_vec3("position_mm", self.position_mm)
        check_range("tilt_deg", self.tilt_deg, -45.0, 45.0, " deg")
        check_range("pan_deg", self.pan_deg, -45.0, 45.0, " deg")


#: Valid range (mm) of each link length that the mismatch scales.
SCALED_LENGTHS_MM: dict[str, tuple[float, float]] = {
    "shaft_length_mm": (1.0, 200.0),
    "pitch_length_mm": (1.0, 100.0),
    "yaw_length_mm": (1.0, 100.0),
    "jaw_length_mm": (1.0, 50.0),
}


@dataclass(frozen=True, kw_only=True)
class InstrumentGeometry:
    """Nominal geometry of the 2-DOF instrument (a 5 mm flexible grasper).

    The instrument is a straight shaft, a pitch bending section (``theta1`` spread evenly
    over ``pitch_segments`` vertebrae), a yaw bending section (``theta2`` spread over
    ``yaw_segments`` vertebrae, about an axis carried by the pitched section, i.e. yaw
    after pitch), a clevis and two open jaws.

    Attributes
    ----------
    diameter_mm
        Outer diameter of the shaft and the bending sections.
    shaft_length_mm
        Straight shaft from the endoscope tip to the pitch section.
    pitch_length_mm, yaw_length_mm
        Arc lengths of the two bending sections.
    pitch_segments, yaw_segments
        Number of vertebrae (hinges) each section is made of.
    clevis_length_mm
        Length of the clevis that carries the jaws.
    jaw_length_mm
        Length of each jaw.
    jaw_opening_deg
        Full opening angle between the two jaws (fixed; the jaws are not actuated).
    """

    diameter_mm: float = 5.0
    shaft_length_mm: float = 12.0
    pitch_length_mm: float = 14.0
    yaw_length_mm: float = 9.0
    pitch_segments: int = 4
    yaw_segments: int = 2
    clevis_length_mm: float = 3.0
    jaw_length_mm: float = 10.0
    jaw_opening_deg: float = 28.0

    def __post_init__(self) -> None:
        check_range("diameter_mm", self.diameter_mm, 1.0, 20.0, " mm")
        for name, (low, high) in SCALED_LENGTHS_MM.items():
            check_range(name, getattr(self, name), low, high, " mm")
        check_int("pitch_segments", self.pitch_segments, 1, 16)
        check_int("yaw_segments", self.yaw_segments, 1, 16)
        check_range("clevis_length_mm", self.clevis_length_mm, 0.5, 50.0, " mm")
        check_range("jaw_opening_deg", self.jaw_opening_deg, 0.0, 90.0, " deg")


@dataclass(frozen=True, kw_only=True)
class MismatchConfig:
    """Magnitude of the seeded gap between the "physical" instrument and the CAD model.

    Each link length is scaled by ``1 + u`` with ``u ~ U(-link_length_fraction,
    +link_length_fraction)``; the camera centre moves by ``U(-camera_translation_mm,
    +camera_translation_mm)`` along each axis and the camera rotates by a rotation vector
    whose components are ``U(-camera_rotation_deg, +camera_rotation_deg)``. All zero gives
    geometry identical to the CAD model.

    Attributes
    ----------
    link_length_fraction
        Bound of the relative error of each link length (shaft, pitch, yaw, jaws).
    camera_translation_mm
        Bound of the camera translation error per axis.
    camera_rotation_deg
        Bound of the camera rotation error per axis.
    """

    link_length_fraction: float = 0.03
    camera_translation_mm: float = 1.0
    camera_rotation_deg: float = 1.0

    def __post_init__(self) -> None:
        check_range("link_length_fraction", self.link_length_fraction, 0.0, 0.5)
        check_range("camera_translation_mm", self.camera_translation_mm, 0.0, 20.0, " mm")
        check_range("camera_rotation_deg", self.camera_rotation_deg, 0.0, 20.0, " deg")

    @classmethod
    def none(cls) -> MismatchConfig:
        """No mismatch: the "physical" instrument is exactly the CAD model."""
        return cls(link_length_fraction=0.0, camera_translation_mm=0.0, camera_rotation_deg=0.0)


@dataclass(frozen=True, kw_only=True)
class CorruptionConfig:
    """Image corruptions of the simulated endoscope (applied after lens distortion).

    Every effect is off when its magnitude is zero (``jpeg_quality=None`` disables JPEG).

    Attributes
    ----------
    vignetting
        Relative darkening at the image corners, in [0, 1).
    read_noise_dn
        Standard deviation of additive sensor read noise, in 8-bit digital numbers.
    shot_noise_gain
        Shot-noise variance per unit of signal (DN); the noise std is
        ``sqrt(read_noise_dn**2 + shot_noise_gain * signal)``.
    exposure_drift
        Amplitude of the slow, seeded exposure drift (relative gain).
    exposure_jitter
        Standard deviation of the per-frame exposure jitter (relative gain).
    white_balance_drift
        Amplitude of the slow per-channel white-balance drift (relative gain).
    drift_period_s
        Nominal period of the exposure and white-balance drifts. Each of the four
        channels (exposure, R, G, B) runs at a seeded rate of 0.7-1.3 times the nominal
        one, so the actual periods lie within ``drift_period_s / 1.3`` to ``/ 0.7``.
    frame_rate_hz
        Frame rate used to turn a frame index into time for the drifts.
    exposure_s
        Exposure time; with the joint velocity it sets the motion-blur length. 0 disables
        motion blur.
    jpeg_quality
        JPEG quality (1-100) of the USB camera's compression; None disables it.
    """

    vignetting: float = 0.45
    read_noise_dn: float = 2.0
    shot_noise_gain: float = 0.35
    exposure_drift: float = 0.08
    exposure_jitter: float = 0.01
    white_balance_drift: float = 0.04
    drift_period_s: float = 7.0
    frame_rate_hz: float = 30.0
    exposure_s: float = 0.015
    jpeg_quality: int | None = 80

    def __post_init__(self) -> None:
        check_range("vignetting", self.vignetting, 0.0, 0.95)
        check_range("read_noise_dn", self.read_noise_dn, 0.0, 50.0, " DN")
        check_range("shot_noise_gain", self.shot_noise_gain, 0.0, 10.0)
        check_range("exposure_drift", self.exposure_drift, 0.0, 0.9)
        check_range("exposure_jitter", self.exposure_jitter, 0.0, 0.5)
        check_range("white_balance_drift", self.white_balance_drift, 0.0, 0.5)
        # bounded below: a period of 1e-320 s would turn the drift phase into NaN
        check_range("drift_period_s", self.drift_period_s, 0.01, 1e6, " s")
        check_range("frame_rate_hz", self.frame_rate_hz, 0.1, 10_000.0, " Hz")
        # a frame cannot be exposed for longer than the frame period
        check_range("exposure_s", self.exposure_s, 0.0, 1.0 / self.frame_rate_hz, " s")
        if self.jpeg_quality is not None:
            check_int("jpeg_quality", self.jpeg_quality, 1, 100)

    @classmethod
    def none(cls) -> CorruptionConfig:
        """All corruptions off: a clean, noiseless, unblurred, uncompressed image."""
        return cls(
            vignetting=0.0,
            read_noise_dn=0.0,
            shot_noise_gain=0.0,
            exposure_drift=0.0,
            exposure_jitter=0.0,
            white_balance_drift=0.0,
            exposure_s=0.0,
            jpeg_quality=None,
        )


@dataclass(frozen=True, kw_only=True)
class SceneConfig:
    """Everything the scene stage needs: camera, instrument, mismatch and corruptions.

    Attributes
    ----------
    camera
        Intrinsic calibration shared by the CAD and the endoscope cameras.
    mount
        Nominal camera pose.
    instrument
        Nominal instrument geometry (the CAD model).
    mismatch
        Magnitude of the seeded physical-vs-CAD gap (endoscope only).
    corruption
        Endoscope image corruptions.
    cad_supersample
        The CAD silhouette is rendered at this many times the requested resolution and
        area-averaged down (a pixel is "instrument" when at least half of it is covered).
    """

    camera: CameraCalibration = field(default_factory=CameraCalibration)
    mount: CameraMount = field(default_factory=CameraMount)
    instrument: InstrumentGeometry = field(default_factory=InstrumentGeometry)
    mismatch: MismatchConfig = field(default_factory=MismatchConfig)
    corruption: CorruptionConfig = field(default_factory=CorruptionConfig)
    cad_supersample: int = 2

    def __post_init__(self) -> None:
        for name, cls in (
            ("camera", CameraCalibration),
            ("mount", CameraMount),
            ("instrument", InstrumentGeometry),
            ("mismatch", MismatchConfig),
            ("corruption", CorruptionConfig),
        ):
            value = getattr(self, name)
            if not isinstance(value, cls):
                raise EndoservoError(f"{name}={value!r} is not a {cls.__name__}")
        check_int("cad_supersample", self.cad_supersample, 1, 4)
        # The mismatch scales each link by up to 1 ± link_length_fraction: every seed's
        # "physical" instrument must be a valid one, or some seeds would fail and others not.
        frac = self.mismatch.link_length_fraction
        for name, (low, high) in SCALED_LENGTHS_MM.items():
            length = getattr(self.instrument, name)
            if length * (1.0 - frac) < low or length * (1.0 + frac) > high:
                raise EndoservoError(
                    f"instrument.{name}={length:g} mm with mismatch.link_length_fraction="
                    f"{frac:g} spans {length * (1 - frac):g} to {length * (1 + frac):g} mm; "
                    f"valid: within {low:g} to {high:g} mm"
                )

    @classmethod
    def clean(cls, *, distortion: bool = True) -> SceneConfig:
        """No mismatch and no corruption (optionally no lens distortion): for tests."""
        camera = CameraCalibration() if distortion else CameraCalibration().without_distortion()
        return cls(
            camera=camera, mismatch=MismatchConfig.none(), corruption=CorruptionConfig.none()
        )


def check_angles(
    theta1_deg: float,
    theta2_deg: float,
    names: tuple[str, str] = ("theta1_deg", "theta2_deg"),
) -> tuple[float, float]:
    """Validate joint angles (degrees) against the accepted range [-90, 90].

    ``names`` are the parameters the messages name (a command passes its options').

    Returns
    -------
    tuple of float
        ``(theta1_deg, theta2_deg)`` as floats.
    """
    lim = ANGLE_LIMIT_DEG
    return (
        check_range(names[0], theta1_deg, -lim, lim, " deg"),
        check_range(names[1], theta2_deg, -lim, lim, " deg"),
    )
