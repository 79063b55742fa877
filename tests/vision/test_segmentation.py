"""Tests of the classical segmentation pipeline (paper §II-C-a, Fig. 3)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from seg_synth import GREY, PINK, compose, instrument_mask, tissue_background

from endoservo.errors import EndoservoError
from endoservo.vision import SegmentationConfig, iou, segment, segment_stages

# Tolerances, in one place.
GRID_RECT_IOU = 0.99  # noise-free rectangle aligned to the working grid, flat background
POLYGON_IOU = 0.97  # noise-free slanted polygon (outline quantised to working pixels)
TEXTURED_IOU = 0.90  # instrument on a textured, noisy pink background
PAPER_IOU = 0.85  # the paper's rule alone, on a strongly textured background
RESIZED_IOU = 0.95  # mask requested at another output size
RINGED_IOU = 0.97  # ringed shaft: the saturation watershed gives 0.99, an RGB one 0.93
H, W = 480, 640
FLOATING = SegmentationConfig(entry_border="none")  # for shapes that do not enter from below


def _flat(colour: tuple[int, int, int], h: int = H, w: int = W) -> np.ndarray:
    img = np.empty((h, w, 3), np.uint8)
    img[:] = colour
    return img


def _paint(background: np.ndarray, mask: np.ndarray, colour: tuple[int, int, int]) -> np.ndarray:
    out = background.copy()
    out[mask] = colour
    return out


def _noisy(img: np.ndarray, sigma: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.clip(img + rng.normal(0, sigma, img.shape), 0, 255).astype(np.uint8)


def _rect_mask(y0: int, y1: int, x0: int, x1: int) -> np.ndarray:
    mask = np.zeros((H, W), bool)
    mask[y0:y1, x0:x1] = True
    return mask


# --------------------------------------------------------------------------- exact shapes


def test_grey_rectangle_on_flat_pink_is_near_exact() -> None:
    gt = _rect_mask(100, 400, 200, 350)
    mask = segment(_paint(_flat(PINK), gt, GREY), FLOATING)
    assert mask.dtype == np.bool_ and mask.shape == (H, W)
    assert iou(mask, gt) > GRID_RECT_IOU


def test_rotated_polygon_on_flat_pink_is_near_exact() -> None:
    gt8 = np.zeros((H, W), np.uint8)
    poly = np.array([[300, 479], [420, 479], [470, 150], [380, 120]], np.int32)
    cv2.fillPoly(gt8, [poly], 255)
    gt = gt8 > 0
    assert iou(segment(_paint(_flat(PINK), gt, GREY)), gt) > POLYGON_IOU


def test_shift_of_the_instrument_shifts_the_mask_exactly() -> None:
    # A shift by a whole number of working pixels (640 / 128 = 5 input px each) commutes
    # with every stage away from the image border.
    shift = 40
    gt = _rect_mask(100, 300, 150, 300)
    gt_shifted = np.roll(gt, shift, axis=1)
    bg = _flat(PINK)
    a = segment(_paint(bg, gt, GREY), FLOATING)
    b = segment(_paint(bg, gt_shifted, GREY), FLOATING)
    assert a.any()
    np.testing.assert_array_equal(np.roll(a, shift, axis=1)[:, 100:500], b[:, 100:500])


# ------------------------------------------------------------------- realistic synthetics


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("bend", [-0.8, 0.0, 0.6])
def test_metallic_instrument_on_textured_tissue(seed: int, bend: float) -> None:
    gt = instrument_mask(H, W, bend=bend, thickness=0.15)
    frame = _noisy(compose(tissue_background(H, W, seed, texture=1.0), gt, seed), 4.0, seed)
    assert iou(segment(frame), gt) > TEXTURED_IOU


def test_only_parts_entering_from_the_bottom_are_kept() -> None:
    shaft = _rect_mask(240, 480, 280, 360)
    blob = _rect_mask(40, 140, 450, 560)  # a grey object that does not touch the border
    frame = _paint(_flat(PINK), shaft | blob, GREY)
    assert iou(segment(frame), shaft) > GRID_RECT_IOU
    assert iou(segment(frame, SegmentationConfig(entry_border="any")), shaft) > GRID_RECT_IOU
    assert iou(segment(frame, FLOATING), shaft | blob) > GRID_RECT_IOU
    top = SegmentationConfig(entry_border="top")
    assert not segment(frame, top).any()


def test_ringed_shaft_is_one_region() -> None:
    # bright rings across a grey shaft: strong intensity edges inside the instrument,
    # which the saturation watershed must flood across
    gt = _rect_mask(160, 480, 280, 360)
    frame = _paint(tissue_background(H, W, 6, texture=1.0), gt, GREY)
    for row in range(180, 480, 40):
        frame[row : row + 8, 280:360] = (245, 245, 245)
    assert iou(segment(frame), gt) > RINGED_IOU


def test_holes_inside_the_instrument_are_filled_only_when_asked() -> None:
    shaft = _rect_mask(160, 480, 240, 400)
    spot = _rect_mask(280, 330, 295, 345)  # a pink patch enclosed by the metal
    frame = _paint(_flat(PINK), shaft, GREY)
    frame[spot] = PINK
    filled = segment(frame)
    assert filled[spot].all() and iou(filled, shaft) > GRID_RECT_IOU
    holed = segment(frame, SegmentationConfig(fill_holes=False))
    assert holed[spot].mean() < 0.05 and iou(holed, shaft & ~spot) > GRID_RECT_IOU


def test_small_parts_are_dropped_by_the_minimum_region_fraction() -> None:
    shaft = _rect_mask(200, 480, 100, 220)
    blob = _rect_mask(430, 480, 450, 495)  # 0.73 % of the frame, also from the bottom
    frame = _paint(_flat(PINK), shaft | blob, GREY)
    kept = segment(frame, SegmentationConfig(min_region_fraction=0.005))
    assert kept[blob].mean() > 0.9 and kept[shaft].mean() > 0.99
    dropped = segment(frame, SegmentationConfig(min_region_fraction=0.01))
    assert not dropped[blob].any() and dropped[shaft].mean() > 0.99


def test_a_mostly_non_grey_region_grown_from_a_grey_seed_is_dropped() -> None:
    """``min_grey_fraction``: a grey disc inside a dark patch stippled with grey pixels.

    Built on the working grid (128 x 96, then each pixel a 5 x 5 block), so the working
    image is exact. Every dark pixel lies within ``bg_margin_px`` of a grey dot, so none
    is sure background; the stipple is all edges, so it has no core; and dark metal-free
    pixels have a low saturation, so the saturation watershed floods the whole patch from
    the disc's seed. The region is then about 17 % grey (after the blur): dropped by the
    default 0.5, kept with 0.
    """
    h_s, w_s = H // 5, W // 5
    yy, xx = np.mgrid[:h_s, :w_s]
    shaft = np.zeros((h_s, w_s), bool)
    shaft[40:, 15:40] = True
    patch = np.zeros((h_s, w_s), bool)
    patch[30:, 70:120] = True
    small = _flat(PINK, h_s, w_s)
    small[shaft] = GREY
    small[patch] = (25, 22, 24)
    small[patch & (yy % 3 == 0) & (xx % 3 == 0)] = GREY
    small[(yy - 70) ** 2 + (xx - 95) ** 2 <= 7**2] = GREY
    frame = np.kron(small, np.ones((5, 5, 1), np.uint8))

    def block(m: np.ndarray) -> np.ndarray:
        return np.kron(m, np.ones((5, 5), bool)).astype(bool)

    big_shaft, big_patch = block(shaft), block(patch)
    dropped = segment(frame)
    assert iou(dropped, big_shaft) > GRID_RECT_IOU and not dropped[big_patch].any()
    kept = segment(frame, SegmentationConfig(min_grey_fraction=0.0))
    assert kept[big_patch].mean() > 0.9 and kept[big_shaft].mean() > 0.99


def test_skeleton_markers_rescue_rendered_frames_the_cores_miss() -> None:
    """On rendered colon frames some poses give no core at all (the mask would be empty);
    the ridge of the distance map still seeds them."""
    from endoservo.scene import EndoscopeRenderer, SceneConfig

    rng = np.random.default_rng(0)
    renderer = EndoscopeRenderer(SceneConfig(), background="colon", seed=1)
    with_ridge, without = [], []
    try:
        for i in range(15):
            frame = renderer.render(rng.uniform(-5, 50), rng.uniform(-50, 50), frame_index=i)
            with_ridge.append(iou(segment(frame.image), frame.mask))
            off = SegmentationConfig(skeleton_markers=False)
            without.append(iou(segment(frame.image, off), frame.mask))
    finally:
        renderer.close()
    assert min(with_ridge) > 0.9, with_ridge
    assert min(without) < 0.5, without


def test_tinted_frame_still_segments() -> None:
    # white-balance drift: the metal is no longer neutral grey
    gt = instrument_mask(H, W, bend=0.3, thickness=0.15)
    frame = compose(tissue_background(H, W, 3, texture=1.0), gt, 3).astype(np.float64)
    frame = np.clip(frame * [1.1, 0.95, 0.9], 0, 255).astype(np.uint8)
    assert iou(segment(frame), gt) > TEXTURED_IOU


def test_paper_rule_on_strongly_textured_background() -> None:
    gt = _rect_mask(120, 480, 260, 380)
    frame = _paint(tissue_background(H, W, 4, texture=2.0), gt, GREY)
    assert iou(segment(frame, SegmentationConfig.paper()), gt) > PAPER_IOU


def test_thin_instrument_needs_a_larger_working_width() -> None:
    gt = instrument_mask(H, W, bend=0.5, thickness=0.05)
    frame = compose(tissue_background(H, W, 1, texture=1.0), gt, 1)
    assert iou(segment(frame, SegmentationConfig(work_width=256)), gt) > TEXTURED_IOU


def test_output_shape_is_honoured() -> None:
    gt = instrument_mask(H, W, bend=0.0, thickness=0.2)
    frame = compose(tissue_background(H, W, 0, texture=1.0), gt, 0)
    mask = segment(frame, output_shape=(100, 100))
    assert mask.shape == (100, 100) and mask.dtype == np.bool_
    gt_small = cv2.resize(gt.astype(np.float32), (100, 100), interpolation=cv2.INTER_AREA) >= 0.5
    assert iou(mask, gt_small) > RESIZED_IOU


def test_stages_are_consistent_with_segment() -> None:
    gt = instrument_mask(H, W, bend=0.2, thickness=0.15)
    frame = compose(tissue_background(H, W, 2, texture=1.0), gt, 2)
    st = segment_stages(frame)
    np.testing.assert_array_equal(st.mask, segment(frame))
    h_s = round(H * 128 / W)
    assert st.small_rgb.shape == (h_s, 128, 3)
    for name in ("edges", "foreground", "background", "mask_small"):
        arr = getattr(st, name)
        assert arr.shape == (h_s, 128) and arr.dtype == np.bool_, name
    assert 0.0 <= float(st.distance.min()) and float(st.distance.max()) <= 1.0
    assert not np.any(st.foreground & st.background)
    assert st.foreground.any() and st.background.any()


def test_segmentation_is_deterministic() -> None:
    gt = instrument_mask(H, W, bend=0.4, thickness=0.15)
    frame = compose(tissue_background(H, W, 5, texture=1.0), gt, 5)
    np.testing.assert_array_equal(segment(frame), segment(frame.copy()))


# -------------------------------------------------------------------------- degenerate


def _highlights(img: np.ndarray, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = img.copy()
    for _ in range(n):
        x, y = rng.uniform(0, [img.shape[1], img.shape[0]]).astype(int)
        cv2.circle(out, (int(x), int(y)), int(rng.integers(2, 8)), (250, 250, 250), -1)
    return out


@pytest.mark.parametrize(
    "frame",
    [
        _flat((0, 0, 0)),
        _flat((255, 255, 255)),
        _flat((128, 128, 128)),
        _flat(PINK),
        tissue_background(H, W, 7, texture=1.0),
        _highlights(tissue_background(H, W, 8, texture=0.5), 60, 8),
        np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8),
    ],
    ids=["black", "white", "grey", "pink", "tissue", "tissue+highlights", "noise"],
)
def test_degenerate_frames_give_an_empty_mask(frame: np.ndarray) -> None:
    for config in (SegmentationConfig(), SegmentationConfig.paper()):
        if config.use_color_cue is False and frame.std() > 20:
            continue  # the paper's rule has no notion of "no instrument" on texture
        mask = segment(frame, config)
        assert mask.shape == frame.shape[:2] and mask.dtype == np.bool_
        assert not mask.any()


@pytest.mark.parametrize("shape", [(1, 1, 3), (2, 3, 3), (3, 500, 3), (500, 3, 3)])
def test_tiny_frames_do_not_crash(shape: tuple[int, int, int]) -> None:
    frame = np.random.default_rng(1).integers(0, 256, shape, dtype=np.uint8)
    mask = segment(frame)
    assert mask.shape == shape[:2] and mask.dtype == np.bool_


# ----------------------------------------------------------------------- input checks


@pytest.mark.parametrize(
    ("frame", "match"),
    [
        ([[[0, 0, 0]]], "expected a numpy array"),
        (np.zeros((10, 10, 3), np.float32), "dtype float32; expected uint8"),
        (np.zeros((10, 10), np.uint8), r"shape \(10, 10\); expected \(H, W, 3\)"),
        (np.zeros((10, 10, 4), np.uint8), r"shape \(10, 10, 4\); expected \(H, W, 3\)"),
        (np.zeros((0, 10, 3), np.uint8), "expected H > 0 and W > 0"),
    ],
)
def test_bad_frames_are_refused(frame: object, match: str) -> None:
    with pytest.raises(EndoservoError, match=match):
        segment(frame)  # type: ignore[arg-type]


@pytest.mark.parametrize("output_shape", [(0, 10), (10,), (10.5, 10), "100x100"])
def test_bad_output_shape_is_refused(output_shape: object) -> None:
    with pytest.raises(EndoservoError, match="output_shape="):
        segment(_flat(PINK, 10, 10), output_shape=output_shape)  # type: ignore[arg-type]


def test_bad_config_type_is_refused() -> None:
    with pytest.raises(EndoservoError, match="expected SegmentationConfig"):
        segment(_flat(PINK, 10, 10), {"work_width": 64})  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"work_width": 4}, r"work_width=4 is out of range; valid: an integer 8 to 4096"),
        ({"blur_ksize": 4}, r"blur_ksize=4 is even"),
        ({"laplacian_ksize": 4}, r"laplacian_ksize=4 is invalid; valid: 1, 3, 5 or 7"),
        # 3.0 == 3 passed the membership test and failed inside cv2.Laplacian
        ({"laplacian_ksize": 3.0}, r"laplacian_ksize=3.0 is invalid; valid: 1, 3, 5 or 7"),
        ({"distance_normalization": "local"}, r"distance_normalization='local' is unknown"),
        ({"fg_threshold": 1.5}, r"fg_threshold=1.5 is out of range; valid: 0 to 1"),
        ({"edge_threshold": float("nan")}, r"edge_threshold=nan is not finite"),
        ({"max_saturation": -0.1}, r"max_saturation=-0.1 is out of range"),
        ({"use_color_cue": "yes"}, r"use_color_cue='yes' is not a bool"),
        ({"entry_border": "below"}, r"entry_border='below' is unknown; valid: bottom, top"),
    ],
)
def test_bad_config_is_refused(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(EndoservoError, match=match):
        SegmentationConfig(**kwargs)  # type: ignore[arg-type]


def test_paper_config_switches_off_the_additions() -> None:
    cfg = SegmentationConfig.paper(work_width=96)
    assert cfg.work_width == 96
    assert not cfg.use_color_cue and not cfg.saturation_edges
    assert cfg.distance_normalization == "global" and cfg.entry_border == "none"


# ------------------------------------------------------------------------------- IoU


def test_iou_of_overlapping_squares() -> None:
    a = np.zeros((10, 10), bool)
    b = np.zeros((10, 10), bool)
    a[0:5, 0:5] = True  # 25 px
    b[2:7, 2:7] = True  # 25 px, overlap 3 x 3 = 9 px, union 25 + 25 - 9 = 41 px
    assert iou(a, b) == pytest.approx(9 / 41, abs=0.0)
    assert iou(a, a) == 1.0


def test_iou_of_empty_masks() -> None:
    empty = np.zeros((4, 4), bool)
    full = np.ones((4, 4), bool)
    assert iou(empty, empty) == 1.0
    assert iou(empty, full) == 0.0


def test_iou_input_checks() -> None:
    with pytest.raises(EndoservoError, match=r"mask_a has shape \(4, 4\) but mask_b has \(4, 5\)"):
        iou(np.zeros((4, 4), bool), np.zeros((4, 5), bool))
    with pytest.raises(EndoservoError, match="mask_b is uint8; expected a numpy bool array"):
        iou(np.zeros((4, 4), bool), np.zeros((4, 4), np.uint8))


def _frame(mask: np.ndarray, colour: tuple[int, int, int]) -> np.ndarray:
    """A flat pink frame with ``mask`` painted in ``colour``."""
    img = np.empty((H, W, 3), np.uint8)
    img[:] = PINK
    img[mask] = colour
    return img


def test_holes_are_only_background_that_touches_no_border():
    bar = np.zeros((H, W), bool)
    bar[200:280, :] = True  # crosses the frame from the left
    mask = segment(_frame(bar, GREY), SegmentationConfig(entry_border="left"))
    assert iou(mask, bar) > 0.99  # the tissue above it touches top/left/right: not a hole


def test_a_dark_object_is_not_metal():
    shaft = np.zeros((H, W), bool)
    shaft[240:, 280:360] = True
    assert not segment(_frame(shaft, (10, 10, 10))).any()  # value < min_value
