"""CAD silhouettes and endoscope frames: shapes, directions, field of view, determinism."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import cv2
import numpy as np
import pytest

from endoservo.errors import EndoservoError
from endoservo.scene import (
    PAPER_THETA1_RANGE_DEG,
    PAPER_THETA2_RANGE_DEG,
    CadRenderer,
    CorruptionConfig,
    EndoscopeRenderer,
    SceneConfig,
)

DISTAL_SITES = ["pitch1_site", "pitch2_site", "pitch3_site", "yaw0_site", "yaw1_site",
                "jaw_l_tip", "jaw_r_tip", "tip"]  # fmt: skip


def _centroid(mask: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    return np.array([xs.mean(), ys.mean()])


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max(1, (a | b).sum()))


# ---------------------------------------------------------------- CAD


def test_cad_shapes_and_dtypes(cad: CadRenderer) -> None:
    sil = cad.render(20.0, -10.0)
    assert sil.shape == (100, 100) and sil.dtype == np.bool_
    assert 0.05 < sil.mean() < 0.4  # a decent part of the frame
    sil = cad.render(20.0, -10.0, size=(64, 48))
    assert sil.shape == (48, 64) and sil.dtype == np.bool_


def test_cad_size_is_full_field_of_view_resized(cad: CadRenderer) -> None:
    full = cad.render(20.0, -10.0, size=(640, 480)).astype(np.uint8) * 255
    small = cv2.resize(full, (100, 100), interpolation=cv2.INTER_AREA) >= 128
    direct = cad.render(20.0, -10.0, size=(100, 100))
    assert _iou(small, direct) > 0.95


@pytest.mark.parametrize(("t1", "t2"), [(95.0, 0.0), (0.0, -90.01), (float("nan"), 0.0)])
def test_cad_rejects_out_of_range_angles(cad: CadRenderer, t1: float, t2: float) -> None:
    with pytest.raises(EndoservoError, match=r"theta[12]_deg=.* (is out of range|is not finite)"):
        cad.render(t1, t2)


def test_cad_accepts_the_api_limits(cad: CadRenderer) -> None:
    for t1, t2 in [(-90, -90), (90, 90), (-90, 90), (90, -90)]:
        assert cad.render(t1, t2).shape == (100, 100)


def test_cad_rejects_bad_sizes(cad: CadRenderer) -> None:
    with pytest.raises(EndoservoError, match=r"size width=0 is out of range"):
        cad.render(0, 0, size=(0, 10))
    with pytest.raises(EndoservoError, match=r"size=100 is not a \(width, height\) pair"):
        cad.render(0, 0, size=100)  # type: ignore[arg-type]


def test_positive_theta1_moves_the_tip_up(cad: CadRenderer) -> None:
    low, high = cad.render(10.0, 0.0), cad.render(30.0, 0.0)
    assert _centroid(high)[1] < _centroid(low)[1] - 1.0  # v decreases: up
    assert np.nonzero(high)[0].min() < np.nonzero(low)[0].min()  # topmost row rises
    tip_low, tip_high = cad.project(10.0, 0.0)[0], cad.project(30.0, 0.0)[0]
    assert tip_high[1] < tip_low[1] - 20


def test_positive_theta2_moves_the_tip_right(cad: CadRenderer) -> None:
    left, right = cad.render(20.0, -20.0), cad.render(20.0, 20.0)
    assert _centroid(right)[0] > _centroid(left)[0] + 1.0  # u increases: right
    tip_left, tip_right = cad.project(20.0, -20.0)[0], cad.project(20.0, 20.0)[0]
    assert tip_right[0] > tip_left[0] + 30


def test_one_degree_changes_move_pixels_at_100x100(cad: CadRenderer, tol) -> None:
    for t1, t2 in [(0.0, 0.0), (20.0, -30.0), (45.0, 40.0)]:
        base = cad.render(t1, t2)
        assert (base ^ cad.render(t1 + 1, t2)).sum() >= tol["min_pixels_per_degree_100"]
        assert (base ^ cad.render(t1, t2 + 1)).sum() >= tol["min_pixels_per_degree_100"]


@pytest.mark.parametrize("size", [(100, 100), (640, 120), (64, 256)])
def test_cad_canvas_samples_every_output_pixel_supersample_times_both_ways(
    cad: CadRenderer, size: tuple[int, int]
) -> None:
    """The canvas holds >= cad_supersample px per output pixel along both axes at the image
    centre, whatever the aspect (a wide output used to get 0.6 px horizontally)."""
    _, lens = cad._target(size)
    s = cad.config.cad_supersample
    cy, cx = (d // 2 for d in lens.map_x.shape)
    step_u = float(lens.map_x[cy, cx + 1] - lens.map_x[cy, cx]) * s  # canvas px per output px
    step_v = float(lens.map_y[cy, cx] - lens.map_y[cy + 1, cx]) * s
    assert min(step_u, step_v) >= 0.99 * s, (step_u, step_v)


def test_a_cad_size_whose_canvas_would_not_fit_is_named(monkeypatch) -> None:
    """Before its lens map is built: at 2048x2048 that took GBs and minutes first."""
    from endoservo.scene import lens

    def never(*args, **kwargs):
        raise AssertionError("the lens map was built before the size was checked")

    monkeypatch.setattr(lens.LensMap, "build", classmethod(never))
    cad = CadRenderer(replace(SceneConfig(), cad_supersample=4))
    try:
        for size in ((2048, 4), (2048, 2048)):
            with pytest.raises(
                EndoservoError, match=re.escape(f"size={size} with cad_supersample=4")
            ):
                cad.render(0.0, 0.0, size=size)
    finally:
        cad.close()


def test_projected_jaw_tips_lie_on_the_rendered_mask(cad: CadRenderer, tol) -> None:
    r = int(np.ceil(tol["projection_px"]))
    for t1, t2 in [(0.0, 0.0), (40.0, -35.0), (-5.0, 50.0)]:
        mask = cad.render(t1, t2, size=(640, 480)).astype(np.uint8)
        grown = cv2.dilate(mask, np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0
        for u, v in cad.project(t1, t2, sites=["jaw_l_tip", "jaw_r_tip", "yaw0_site"]):
            assert grown[round(v), round(u)], (t1, t2, u, v)


def test_projected_jaw_tips_are_registered_with_the_distorted_render(cad: CadRenderer) -> None:
    """Each jaw tip site is the centre of its jaw's end face, so it lies inside the
    silhouette by about half the jaw's width (0.9 mm, projected at the site's depth).
    Requiring half of that catches a projection that disagrees with the render's lens
    (an undistorted one lands 1-5 px from the edge or outside, away from the centre)."""
    from endoservo.scene.render import project_points

    cfg = SceneConfig()
    half_width_mm = 0.36 * cfg.instrument.diameter_mm / 2
    sites = ["jaw_l_tip", "jaw_r_tip"]
    for t1, t2 in [(0.0, 0.0), (40.0, -35.0), (-5.0, 50.0), (45.0, 45.0), (-5.0, -50.0)]:
        mask = cad.render(t1, t2, size=(640, 480)).astype(np.uint8)
        depth_px = cv2.distanceTransform(mask, cv2.DIST_L2, 5)  # distance to the background
        uv = cad.project(t1, t2, sites=sites)
        cad._model.set_pose(t1, t2)
        rot, trans = cad._model.camera_extrinsics()
        z_mm = 1e3 * (cad._model.site_positions(sites) @ np.asarray(rot).T + trans)[:, 2]
        for (u, v), z in zip(uv, z_mm, strict=True):
            needed = 0.5 * half_width_mm * cfg.camera.fx_px / z
            assert depth_px[round(v), round(u)] >= needed, (t1, t2, u, v, needed)
    # the check can fail: the same sites projected without the lens distortion
    plain = cfg.camera.without_distortion()
    cad._model.set_pose(45.0, 45.0)
    rot, trans = cad._model.camera_extrinsics()
    u, v = project_points(plain, cad._model.site_positions(["jaw_r_tip"]), rot, trans, None)[0]
    mask = cad.render(45.0, 45.0, size=(640, 480)).astype(np.uint8)
    assert cv2.distanceTransform(mask, cv2.DIST_L2, 5)[round(v), round(u)] < 2.0


def _assert_distal_in_view(renderer, margin: float) -> None:
    for t1 in np.linspace(*PAPER_THETA1_RANGE_DEG, 5):
        for t2 in np.linspace(*PAPER_THETA2_RANGE_DEG, 5):
            uv = renderer.project(t1, t2, sites=DISTAL_SITES)
            assert uv[:, 0].min() >= margin and uv[:, 0].max() <= 640 - margin, (t1, t2)
            assert uv[:, 1].min() >= margin and uv[:, 1].max() <= 480 - margin, (t1, t2)


def test_instrument_stays_in_view_over_the_paper_range(cad: CadRenderer, tol) -> None:
    _assert_distal_in_view(cad, tol["fov_margin_px"])
    # Rendered: only the shaft may touch a border, and only the bottom or right one.
    for t1 in PAPER_THETA1_RANGE_DEG:
        for t2 in PAPER_THETA2_RANGE_DEG:
            m = cad.render(t1, t2, size=(640, 480))
            assert not m[:10].any() and not m[:, :10].any(), (t1, t2)


def test_instrument_stays_in_view_with_the_default_mismatch(tol) -> None:
    for seed in (0, 1, 2):
        endo = EndoscopeRenderer(SceneConfig(), seed=seed)
        try:
            _assert_distal_in_view(endo, 0.5 * tol["fov_margin_px"])
        finally:
            endo.close()


# ---------------------------------------------------------------- endoscope


def test_endoscope_shapes_and_dtypes(endoscope: EndoscopeRenderer) -> None:
    frame = endoscope.render(20.0, -10.0, 10.0, -5.0, frame_index=3)
    assert frame.image.shape == (480, 640, 3) and frame.image.dtype == np.uint8
    assert frame.mask.shape == (480, 640) and frame.mask.dtype == np.bool_
    assert frame.frame_index == 3 and frame.theta1_deg == 20.0
    assert 0.05 < frame.mask.mean() < 0.4


def test_endoscope_rejects_bad_input(endoscope: EndoscopeRenderer) -> None:
    with pytest.raises(EndoservoError, match=r"theta2_deg=-120 deg is out of range"):
        endoscope.render(0, -120)
    with pytest.raises(EndoservoError, match=r"theta1_vel_deg_s=1000000.0 deg/s is out of range"):
        endoscope.render(0, 0, theta1_vel_deg_s=1e6)
    with pytest.raises(EndoservoError, match=r"frame_index=-1 is out of range"):
        endoscope.render(0, 0, frame_index=-1)
    with pytest.raises(EndoservoError, match=r"seed=-3 is out of range"):
        EndoscopeRenderer(SceneConfig(), seed=-3)


def test_endoscope_rejects_missing_and_corrupt_backgrounds(tmp_path) -> None:
    with pytest.raises(EndoservoError, match=r"background file '.*nope.jpg' does not exist"):
        EndoscopeRenderer(SceneConfig(), background=tmp_path / "nope.jpg")
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"\xff\xd8\xff\xe0 truncated jpeg")
    with pytest.raises(EndoservoError, match=r"bad.jpg' could not be read as an image"):
        EndoscopeRenderer(SceneConfig(), background=str(bad))
    with pytest.raises(EndoservoError, match=r"background='liver' is unknown"):
        EndoscopeRenderer(SceneConfig(), background="liver")


def test_endoscope_uses_an_image_file_background(tmp_path) -> None:
    photo = np.zeros((240, 320, 3), np.uint8)
    photo[:] = (40, 90, 200)  # BGR
    path = tmp_path / "photo.jpg"
    cv2.imwrite(str(path), photo)
    endo = EndoscopeRenderer(SceneConfig.clean(), background=path)
    try:
        frame = endo.render(20.0, 0.0)
    finally:
        endo.close()
    corner = frame.image[:40, :40].reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(corner, (200, 90, 40), atol=3)  # RGB


def test_endoscope_is_deterministic_under_a_seed(endoscope: EndoscopeRenderer) -> None:
    a = endoscope.render(25.0, 15.0, 20.0, -30.0, frame_index=7)
    endoscope.render(5.0, -40.0, frame_index=8)  # state in between must not matter
    b = endoscope.render(25.0, 15.0, 20.0, -30.0, frame_index=7)
    np.testing.assert_array_equal(a.image, b.image)
    np.testing.assert_array_equal(a.mask, b.mask)
    other = EndoscopeRenderer(SceneConfig(), background="colon", seed=0)
    try:
        c = other.render(25.0, 15.0, 20.0, -30.0, frame_index=7)
    finally:
        other.close()
    np.testing.assert_array_equal(a.image, c.image)


def test_different_seeds_and_frames_differ(endoscope: EndoscopeRenderer) -> None:
    a = endoscope.render(25.0, 15.0, frame_index=7)
    later = endoscope.render(25.0, 15.0, frame_index=8)
    assert np.abs(a.image.astype(int) - later.image.astype(int)).mean() > 0.5  # noise
    np.testing.assert_array_equal(a.mask, later.mask)  # same geometry
    other = EndoscopeRenderer(SceneConfig(), background="colon", seed=1)
    try:
        b = other.render(25.0, 15.0, frame_index=7)
    finally:
        other.close()
    assert np.abs(a.image.astype(int) - b.image.astype(int)).mean() > 0.5
    assert (a.mask ^ b.mask).sum() > 100  # a different "physical" instrument


def test_colour_coverage_equals_depth_coverage(endoscope: EndoscopeRenderer) -> None:
    # The renderer takes "drawn" from the colour (grey > 0) instead of reading depth back.
    # That holds because the scene is black and the ambient floor is >= 5 DN; check both.
    canvas, model = endoscope._canvas, endoscope._model
    rng = np.random.default_rng(5)
    poses = [(-90.0, -90.0), (90.0, 90.0), (0.0, 0.0)] + [
        tuple(p) for p in rng.uniform(-90, 90, (60, 2))
    ]
    for t1, t2 in poses:
        model.set_pose(t1, t2)
        canvas.render(model.data, depth=True)
        drawn = canvas.depth < 1.0
        grey = cv2.cvtColor(canvas.rgb, cv2.COLOR_RGB2GRAY) > 0
        assert drawn.any()
        assert np.array_equal(grey, drawn), (t1, t2, int((grey ^ drawn).sum()))
        assert canvas.rgb.max(axis=2)[drawn].min() >= 5
        assert not canvas.rgb[~drawn].any()


def test_mask_is_pixel_aligned_with_the_image(clean_endoscope: EndoscopeRenderer) -> None:
    frame = clean_endoscope.render(30.0, 20.0)
    bg = clean_endoscope._background  # the clean config leaves the background untouched
    differs = np.abs(frame.image.astype(int) - bg.astype(int)).max(axis=2) > 8
    inner = cv2.erode(frame.mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    outer = cv2.dilate(frame.mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    assert differs[inner].mean() > 0.97  # the instrument is where the mask says
    assert differs[~outer].mean() == 0.0  # and nowhere else


@pytest.mark.parametrize("distortion", [True, False])
def test_zero_mismatch_matches_the_cad_geometry(distortion: bool, tol) -> None:
    cfg = SceneConfig.clean(distortion=distortion)
    cad, endo = CadRenderer(cfg), EndoscopeRenderer(cfg, seed=11)
    try:
        for t1, t2 in [(0.0, 0.0), (35.0, -25.0), (50.0, 50.0)]:
            mask = endo.render(t1, t2).mask
            assert _iou(mask, cad.render(t1, t2, size=(640, 480))) >= tol["iou_identical_geometry"]
    finally:
        cad.close()
        endo.close()


def test_nonzero_mismatch_is_measurably_different(cad: CadRenderer, tol) -> None:
    cfg = SceneConfig(corruption=CorruptionConfig.none())
    ious = []
    for seed in (0, 1, 2):
        endo = EndoscopeRenderer(cfg, seed=seed)
        try:
            ious.append(_iou(endo.render(30.0, 10.0).mask, cad.render(30.0, 10.0, (640, 480))))
        finally:
            endo.close()
    assert max(ious) < tol["iou_mismatched_max"]
    assert min(ious) > 0.6  # a small gap, not a different instrument


def test_motion_blur_follows_the_joint_velocity(clean_endoscope: EndoscopeRenderer) -> None:
    cfg = replace(SceneConfig.clean(), corruption=replace(CorruptionConfig.none(), exposure_s=0.02))
    endo = EndoscopeRenderer(cfg, seed=0)
    try:
        still = endo.render(20.0, 0.0)
        up = endo.render(20.0, 0.0, theta1_vel_deg_s=200.0)
        right = endo.render(20.0, 0.0, theta2_vel_deg_s=200.0)
    finally:
        endo.close()
    assert still.motion_blur_px == (0.0, 0.0)
    du, dv = up.motion_blur_px
    assert dv < -3 and abs(dv) > abs(du)  # +theta1 velocity: the tip moves up
    du, dv = right.motion_blur_px
    assert du > 3 and abs(du) > abs(dv)  # +theta2 velocity: the tip moves right
    diff = np.abs(up.image.astype(int) - still.image.astype(int)).max(axis=2)
    assert diff.max() > 30  # the image is blurred...
    far = cv2.dilate(still.mask.astype(np.uint8), np.ones((31, 31), np.uint8)) == 0
    assert diff[far].max() == 0  # ...but only around the instrument
    np.testing.assert_array_equal(still.image, clean_endoscope.render(20.0, 0.0).image)


def test_motion_blur_of_a_fast_joint_at_its_limit_stops_at_the_limit(
    endoscope: EndoscopeRenderer,
) -> None:
    """At 90° and 5000 °/s the exposure's far end was 127.5°, projected past the lens
    polynomial's fold: a blur of (-2089, 8285) px, pointing the wrong way."""
    exposure_s = endoscope.config.corruption.exposure_s
    assert exposure_s == 0.015
    du, dv = endoscope._tip_motion_px(90.0, 0.0, 5000.0, 0.0)
    assert dv < 0 and math.hypot(du, dv) < 800  # upwards, and within the 640x480 frame
    # the same as an exposure from 90 - 2500 * 0.015 / 2 = 52.5° to exactly 90°
    inside = endoscope._tip_motion_px(71.25, 0.0, 37.5 / exposure_s, 0.0)
    assert (du, dv) == pytest.approx(inside, abs=1e-6)


def test_jpeg_is_the_last_stage_and_its_error_falls_with_quality() -> None:
    from endoservo.scene.corruption import jpeg_roundtrip

    clean = SceneConfig.clean()
    plain = EndoscopeRenderer(clean, seed=0)
    lossy = EndoscopeRenderer(
        replace(clean, corruption=replace(clean.corruption, jpeg_quality=50)), seed=0
    )
    try:
        raw = plain.render(20.0, 10.0).image
        coded = lossy.render(20.0, 10.0).image
    finally:
        plain.close()
        lossy.close()
    np.testing.assert_array_equal(coded, jpeg_roundtrip(raw, 50))
    errors = [np.abs(jpeg_roundtrip(raw, q).astype(int) - raw).mean() for q in (20, 50, 95)]
    assert errors[0] > errors[1] > errors[2] > 0.0, errors


def test_sensor_noise_std_follows_the_exposed_signal_in_a_vignetted_corner(tmp_path) -> None:
    """std = sqrt(read² + gain·signal) of the signal that reaches the sensor, in the bright
    centre and in a corner darkened by vignetting alike. The difference of two frames of
    one pose, with every drift and the JPEG off, is noise alone (times sqrt 2)."""
    grey = tmp_path / "grey.png"
    cv2.imwrite(str(grey), np.full((480, 640, 3), 150, np.uint8))
    corr = replace(CorruptionConfig(), exposure_drift=0.0, white_balance_drift=0.0,
                   exposure_jitter=0.0, jpeg_quality=None)  # fmt: skip
    cam = EndoscopeRenderer(SceneConfig(corruption=corr), background=str(grey), seed=0)
    try:
        a, b = (cam.render(20.0, -10.0, frame_index=i) for i in (1, 2))
    finally:
        cam.close()
    diff = (a.image.astype(float) - b.image.astype(float)) / np.sqrt(2.0)
    patches = {"corner": np.s_[0:40, 0:40], "side": np.s_[100:140, 460:500]}
    signals = []
    for name, patch in patches.items():
        assert not (a.mask[patch].any() or b.mask[patch].any()), name  # tissue only
        signal = 0.5 * (a.image[patch].mean() + b.image[patch].mean())
        model = np.sqrt(corr.read_noise_dn**2 + corr.shot_noise_gain * signal)
        # 4800 samples: the std is measured to ~1 %; the old pre-vignetting std was 27 % off
        assert diff[patch].std() == pytest.approx(model, rel=0.05), (name, signal)
        signals.append(signal)
    assert signals[0] < 0.8 * signals[1]  # the corner is darker: the case that matters


def test_rendering_works_when_mujoco_was_imported_first() -> None:
    """MUJOCO_GL is chosen by endoservo.scene even if mujoco was imported before it."""
    import os
    import subprocess
    import sys

    code = (
        "import mujoco\n"
        "from endoservo.scene import CadRenderer\n"
        "print(int(CadRenderer().render(20.0, -10.0).sum()))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    assert int(proc.stdout.strip().splitlines()[-1]) > 100


def test_bad_sites_sizes_calibrations_and_a_closed_renderer_are_named(cad: CadRenderer) -> None:
    from endoservo.scene.config import CameraCalibration

    # an unknown site id is -1, which would index the last site (the tip) silently
    with pytest.raises(EndoservoError, match=r"unknown site\(s\) \['tipp'\]; valid: .*tip"):
        cad.project(20.0, -10.0, sites=["tipp"])
    with pytest.raises(EndoservoError, match=r"sites=\['tip', 5\] is not a list of site names"):
        cad.project(20.0, -10.0, sites=["tip", 5])  # type: ignore[list-item]
    # one name as a string is that site, not its characters
    np.testing.assert_array_equal(
        cad.project(20.0, -10.0, sites="tip"),  # type: ignore[arg-type]
        cad.project(20.0, -10.0, sites=["tip"]),
    )
    for size in ((0, 0), "640x480"):
        with pytest.raises(EndoservoError, match="size"):
            cad.project(20.0, -10.0, size=size)  # type: ignore[arg-type]
    # monotonic radially, but OpenCV's undistortion does not converge at the border
    with pytest.raises(EndoservoError, match=r"the lens \(k1=-0.6.*cannot be inverted"):
        CameraCalibration(k1=-0.6, k2=0.0, k3=2.0)
    endo = EndoscopeRenderer(SceneConfig(), background="colon", seed=0)
    endo.close()
    with pytest.raises(EndoservoError, match="closed; create a new one"):
        endo.render(0.0, 0.0)
