"""Configs, lens model, corruption functions and backgrounds (no rendering)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from endoservo.errors import EndoservoError
from endoservo.scene import (
    BUILTIN_BACKGROUNDS,
    CameraCalibration,
    CameraMount,
    CorruptionConfig,
    InstrumentGeometry,
    Mismatch,
    MismatchConfig,
    SceneConfig,
    check_angles,
    load_background,
    procedural_background,
)
from endoservo.scene.corruption import (
    drift_phases,
    frame_gains,
    motion_blur_kernel,
    vignetting_map,
)
from endoservo.scene.lens import (
    LensMap,
    canvas_extent,
    distort_normalized,
    native_grid,
    undistort_pixels,
)

# ---------------------------------------------------------------- configs


def test_configs_are_frozen_and_keyword_only() -> None:
    cfg = SceneConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.cad_supersample = 3  # type: ignore[misc]
    with pytest.raises(TypeError):
        CameraCalibration(640)  # type: ignore[misc]


@pytest.mark.parametrize(
    ("factory", "match"),
    [
        (lambda: CameraCalibration(fx_px=-1.0), r"fx_px=-1.0 is out of range"),
        (lambda: CameraCalibration(cx_px=700.0), r"cx_px=700.0 px is out of range"),
        (lambda: CameraCalibration(k1=-0.9), r"folds over"),
        (lambda: CameraCalibration(width_px=8), r"width_px=8 is out of range"),
        (lambda: CameraMount(tilt_deg=60.0), r"tilt_deg=60.0 deg is out of range"),
        (lambda: CameraMount(position_mm=(0.0, 1.0)), r"position_mm=.* is not a 3-vector"),
        (lambda: InstrumentGeometry(pitch_segments=0), r"pitch_segments=0 is out of range"),
        (lambda: InstrumentGeometry(diameter_mm=float("nan")), r"diameter_mm=nan is not finite"),
        (lambda: MismatchConfig(link_length_fraction=0.9), r"link_length_fraction=0.9"),
        (lambda: CorruptionConfig(jpeg_quality=0), r"jpeg_quality=0 is out of range"),
        (lambda: CorruptionConfig(vignetting=1.5), r"vignetting=1.5 is out of range"),
        (lambda: CorruptionConfig(exposure_s=-0.01), r"exposure_s=-0.01 s is out of range"),
        # longer than a frame period (was accepted up to 0.5 s)
        (lambda: CorruptionConfig(exposure_s=0.05), r"exposure_s=0.05 s is out of range; vali"),
        (lambda: CorruptionConfig(frame_rate_hz=100.0), r"exposure_s=0.015 s is out of range"),
        # MuJoCo rendered ~180° blank; with distortion, the fold check took GBs first
        (
            lambda: CameraCalibration(
                fx_px=1e-3, fy_px=1e-3, k1=0.0, k2=0.0, k3=0.0, p1=0.0, p2=0.0
            ),
            r"fx_px=0.001, fy_px=0.001 give a 180.0° field",
        ),
        (lambda: CameraCalibration(fx_px=1e-3, fy_px=1e-3), r"folds over inside the image"),
        (lambda: SceneConfig(cad_supersample=9), r"cad_supersample=9 is out of range"),
        (lambda: SceneConfig(camera="640x480"), r"camera='640x480' is not a CameraCalibration"),
    ],
)
def test_config_errors_name_field_value_and_range(factory, match: str) -> None:
    with pytest.raises(EndoservoError, match=match):
        factory()


def test_check_angles_accepts_limits_and_rejects_beyond() -> None:
    assert check_angles(-90, 90) == (-90.0, 90.0)
    with pytest.raises(EndoservoError, match=r"theta1_deg=90.5 deg is out of range; valid: -90"):
        check_angles(90.5, 0)
    with pytest.raises(EndoservoError, match=r"theta2_deg=-91 deg is out of range"):
        check_angles(0, -91)
    with pytest.raises(EndoservoError, match=r"theta1_deg='a' is not a number"):
        check_angles("a", 0)  # type: ignore[arg-type]


def test_default_calibration_is_documented_values() -> None:
    c = CameraCalibration()
    assert (c.width_px, c.height_px) == (640, 480)
    h, v = c.fov_deg
    assert 58 < h < 65 and 45 < v < 52
    assert c.camera_matrix.shape == (3, 3) and c.dist_coeffs.shape == (5,)
    assert c.has_distortion and not c.without_distortion().has_distortion


# ---------------------------------------------------------------- mismatch


def test_mismatch_is_seeded_bounded_and_zero_when_disabled() -> None:
    cfg = MismatchConfig()
    a, b, c = Mismatch.sample(cfg, 1), Mismatch.sample(cfg, 1), Mismatch.sample(cfg, 2)
    assert a == b and a != c
    assert all(abs(s - 1) <= cfg.link_length_fraction for s in a.length_scale)
    assert max(abs(s - 1) for s in a.length_scale) > 0
    assert all(abs(t) <= cfg.camera_translation_mm for t in a.camera_translation_mm)
    assert all(abs(r) <= cfg.camera_rotation_deg for r in a.camera_rotation_deg)
    assert Mismatch.sample(MismatchConfig.none(), 5) == Mismatch()
    geo, pos, _rot = Mismatch().apply(InstrumentGeometry(), CameraMount())
    assert geo == InstrumentGeometry()
    np.testing.assert_allclose(pos, CameraMount().position_mm)


# ---------------------------------------------------------------- lens


def test_undistort_then_distort_round_trips() -> None:
    calib = CameraCalibration()
    u, v = native_grid(calib, (64, 48))
    xy = undistort_pixels(calib, u, v).reshape(-1, 2)
    back = distort_normalized(calib, xy)
    np.testing.assert_allclose(back[:, 0], u.ravel(), atol=1e-4)
    np.testing.assert_allclose(back[:, 1], v.ravel(), atol=1e-4)
    # cv2.projectPoints agrees with our Brown-Conrady implementation.
    pts = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    proj, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), calib.camera_matrix,
                                calib.dist_coeffs)  # fmt: skip
    np.testing.assert_allclose(proj.reshape(-1, 2), back, atol=1e-6)


def test_barrel_distortion_widens_the_canvas() -> None:
    calib = CameraCalibration()
    tan_x, tan_y = canvas_extent(calib)
    tan_x0, tan_y0 = canvas_extent(calib.without_distortion())
    assert tan_x > tan_x0 * 1.1 and tan_y > tan_y0 * 1.05
    lens = LensMap.build(calib, (640, 480))
    assert lens.map_x.shape == (480, 640)
    cw, ch = lens.canvas_size
    assert 0 <= lens.map_x.min() and lens.map_x.max() <= cw - 1
    assert 0 <= lens.map_y.min() and lens.map_y.max() <= ch - 1
    # Row 0 of the output (top) samples the canvas's last rows (OpenGL is bottom-up).
    assert lens.map_y[0].mean() > lens.map_y[-1].mean()


# ---------------------------------------------------------------- corruption


def test_motion_blur_kernel_is_normalised_and_oriented() -> None:
    assert motion_blur_kernel((0.2, 0.1)) is None
    k = motion_blur_kernel((8.0, 0.0))
    assert k is not None and k.shape[0] % 2 == 1
    assert k.sum() == pytest.approx(1.0, abs=1e-5)
    ys, xs = np.nonzero(k > 1e-4)
    assert np.ptp(xs) >= 7 and np.ptp(ys) <= 1  # horizontal line
    k = motion_blur_kernel((-5.0, 5.0))
    ys, xs = np.nonzero(k > 1e-3)
    assert np.corrcoef(xs, ys)[0, 1] < -0.9  # anti-diagonal for (du, dv) = (-5, 5)


def test_vignetting_is_one_at_centre_and_darkens_corners() -> None:
    calib = CameraCalibration()
    v = vignetting_map(calib, 0.4)
    assert v.shape == (480, 640, 3) and v.dtype == np.float32
    assert v[int(calib.cy_px), int(calib.cx_px), 0] == pytest.approx(1.0, abs=1e-3)
    assert min(v[0, 0, 0], v[-1, -1, 0]) == pytest.approx(0.6, abs=0.02)
    # Closed form gain = 1 - s·rho²·(0.6 + 0.4·rho²) where the shape factor is far from 1:
    # principal point (320, 240) at 640x480 puts the farthest corner, pixel (0, 0), at
    # hypot(320, 240) = 400 px, so column 520 of row 240 is at rho = 0.5 and column 620 at
    # rho = 0.75. float32 map: 1e-6 absolute.
    s = 0.4
    v = vignetting_map(CameraCalibration(cx_px=320.0, cy_px=240.0), s)
    for col, rho in ((520, 0.5), (620, 0.75)):
        rho2 = rho * rho
        expected = 1.0 - s * rho2 * (0.6 + 0.4 * rho2)  # 0.93, 0.814375
        np.testing.assert_allclose(v[240, col], expected, rtol=0, atol=1e-6)
    np.testing.assert_allclose(v[0, 0], 1.0 - s, rtol=0, atol=1e-6)  # rho = 1 exactly
    np.testing.assert_allclose(v[240, 320], 1.0, rtol=0, atol=1e-6)  # rho = 0


def test_frame_gains_drift_smoothly_and_deterministically() -> None:
    cfg = CorruptionConfig(exposure_jitter=0.0)
    ph = drift_phases(3)
    g = [frame_gains(cfg, ph, i, np.random.default_rng(0)) for i in range(60)]
    assert np.all(np.abs(np.diff(np.array(g), axis=0)) < 0.01)
    assert np.ptp(np.array(g)[:, 0]) > 0.005
    again = frame_gains(cfg, drift_phases(3), 7, np.random.default_rng(9))
    np.testing.assert_array_equal(g[7], again)
    off = CorruptionConfig.none()
    np.testing.assert_array_equal(frame_gains(off, ph, 11, np.random.default_rng(0)), 1.0)


def test_white_balance_drift_moves_colour_not_brightness() -> None:
    """With the exposure fixed, the gains are the white balance alone: their mean is 1 in
    every frame, and each channel drifts by about ±white_balance_drift over a period."""
    wb = 0.04
    cfg = CorruptionConfig(exposure_drift=0.0, exposure_jitter=0.0, white_balance_drift=wb)
    frames = int(2 * cfg.drift_period_s * cfg.frame_rate_hz)  # two drift periods
    g = np.array([frame_gains(cfg, drift_phases(5), i, np.random.default_rng(0))
                  for i in range(frames)])  # fmt: skip
    np.testing.assert_allclose(g.mean(axis=1), 1.0, rtol=0, atol=1e-12)
    spread = np.ptp(g, axis=0)
    assert (spread > wb).all() and (spread < 2.6 * wb).all(), spread
    assert not np.allclose(g[:, 0], g[:, 1])  # the channels drift apart
    still = dataclasses.replace(cfg, white_balance_drift=0.0)
    np.testing.assert_array_equal(frame_gains(still, drift_phases(5), 9, None), 1.0)


# ---------------------------------------------------------------- backgrounds


@pytest.mark.parametrize("name", BUILTIN_BACKGROUNDS)
def test_procedural_backgrounds_are_tissue_coloured_and_deterministic(name: str) -> None:
    img = procedural_background(name, (160, 120), seed=0)
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    assert not img.flags.writeable
    mean = img.reshape(-1, 3).mean(axis=0)
    assert mean[0] > mean[1] + 20 and mean[0] > mean[2] + 20  # reddish tissue
    assert img.std() > 10  # textured, not flat
    np.testing.assert_array_equal(img, procedural_background(name, (160, 120), seed=0))
    assert not np.array_equal(img, procedural_background(name, (160, 120), seed=1))


def test_builtin_backgrounds_differ_from_each_other() -> None:
    imgs = [procedural_background(n, (96, 72)).astype(float) for n in BUILTIN_BACKGROUNDS]
    for i in range(len(imgs)):
        for j in range(i + 1, len(imgs)):
            assert np.sqrt(np.mean((imgs[i] - imgs[j]) ** 2)) > 15


def test_image_file_background_is_read_scaled_and_cropped(tmp_path) -> None:
    img = np.zeros((100, 300, 3), np.uint8)
    img[:, :100] = (255, 0, 0)  # BGR blue on the left third
    img[:, 100:200] = (0, 0, 255)  # BGR red in the middle
    path = tmp_path / "photo.png"
    cv2.imwrite(str(path), img)
    bg = load_background(path, (64, 48))
    assert bg.shape == (48, 64, 3)
    np.testing.assert_array_equal(bg[24, 32], (255, 0, 0))  # RGB red at the centre


def test_background_errors_are_clear(tmp_path) -> None:
    with pytest.raises(EndoservoError, match=r"background file '.*missing.png' does not exist"):
        load_background(tmp_path / "missing.png")
    bad = tmp_path / "corrupt.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n this is not really a png")
    with pytest.raises(EndoservoError, match=r"corrupt.png' could not be read as an image"):
        load_background(bad)
    empty = tmp_path / "empty.jpg"
    empty.write_bytes(b"")
    with pytest.raises(EndoservoError, match=r"empty.jpg' could not be read as an image"):
        load_background(empty)
    with pytest.raises(EndoservoError, match=r"is not a file"):
        load_background(tmp_path)
    with pytest.raises(EndoservoError, match=r"background='kidney' is unknown; valid: colon"):
        load_background("kidney")
    with pytest.raises(EndoservoError, match=r"background='Colon' is unknown"):
        procedural_background("Colon")
    thin = tmp_path / "thin.png"  # decodes, but has no second column to scale
    cv2.imwrite(str(thin), np.full((5000, 1, 3), 90, np.uint8))
    with pytest.raises(EndoservoError, match=r"thin.png' is 1x5000 px; valid: at least 2 px"):
        load_background(thin)


def test_an_unreadable_background_file_is_a_clear_error(tmp_path, monkeypatch) -> None:
    """Permission denied came out of numpy as a traceback."""
    path = tmp_path / "locked.png"
    cv2.imwrite(str(path), np.full((8, 8, 3), 90, np.uint8))

    def refuse(self):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(Path, "read_bytes", refuse)
    with pytest.raises(EndoservoError, match=r"locked.png cannot be read \(Permission denied\)"):
        load_background(path)


def test_a_mismatch_that_could_scale_a_link_out_of_range_is_refused_for_every_seed() -> None:
    """pitch_length_mm=1 is valid, and so is a 30 % link mismatch; together some seeds would
    draw a 0.9 mm pitch section and fail, others not. Refused up front, naming both."""
    from endoservo.scene.config import InstrumentGeometry, MismatchConfig

    with pytest.raises(
        EndoservoError,
        match=r"instrument.pitch_length_mm=1 mm with mismatch"
        r".link_length_fraction=0.3 spans 0.7 to 1.3 mm; valid: within 1 to",
    ):
        SceneConfig(instrument=InstrumentGeometry(pitch_length_mm=1.0),
                    mismatch=MismatchConfig(link_length_fraction=0.3))  # fmt: skip
    SceneConfig(instrument=InstrumentGeometry(pitch_length_mm=1.0),
                mismatch=MismatchConfig(link_length_fraction=0.0))  # fmt: skip


def test_a_wide_pinhole_without_distortion_is_a_valid_calibration() -> None:
    """fx = fy = 100 px spans ~143 deg diagonally: its corner lies beyond r = 3, where the
    fold-over check used to stop looking, though an undistorted map cannot fold."""
    from endoservo.scene import CadRenderer
    from endoservo.scene.config import CameraCalibration

    wide = CameraCalibration(fx_px=100.0, fy_px=100.0, k1=0.0, k2=0.0, k3=0.0, p1=0.0, p2=0.0)
    cad = CadRenderer(SceneConfig(camera=wide))
    try:
        assert cad.render(20.0, -10.0).any()
    finally:
        cad.close()
    with pytest.raises(EndoservoError, match="folds over inside the image"):
        CameraCalibration(k1=-1.5)


@pytest.mark.parametrize("field", ["drift_period_s", "frame_rate_hz"])
def test_drift_timing_is_bounded_away_from_zero(field: str) -> None:
    from endoservo.scene.config import CorruptionConfig

    with pytest.raises(EndoservoError, match=rf"{field}=1e-320 .*is out of range"):
        CorruptionConfig(**{field: 1e-320})
