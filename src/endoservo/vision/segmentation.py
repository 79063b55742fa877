"""Classical instrument segmentation: the paper's pipeline (§II-C-a, Fig. 3), with OpenCV.

The stages, all on a small resized copy of the frame (``work_width`` pixels wide):

(a) resize, then grayscale and a light Gaussian blur;
(b) Laplacian: the edges of the instrument;
(c) threshold |Laplacian| into a binary edge image;
(d) distance transform of the non-edge pixels (the distance to the nearest edge), then
    normalise it to [0, 1];
(e) threshold (d): the cores of the smooth, edge-free regions (with the colour cue,
    also the ridge of the distance map, its skeleton), used as sure-foreground
    markers; the sure background is the complement of a dilation (below);
(f) ``cv2.watershed`` on the small colour image from those markers, giving the binary
    mask, which is resized back to the input size (or a requested output size).

Which regions are the instrument?  The paper's setting (a smooth instrument in front of a
textured printed organ photo) makes the instrument the dominant edge-free region, so the
paper's rule keeps every region grown from a core of the globally normalised distance
map.  That rule selects the background when the background is the larger smooth area
(a uniform or out-of-focus background).  Our instrument is metallic (grey, specular)
and the tissue is pink/red, so by default an extra *colour cue* (``use_color_cue``)
classifies the seeds by colour: core pixels that are grey (low HSV saturation, not
dark) seed the instrument; coloured core pixels and all pixels farther than
``bg_margin_px`` from any grey pixel seed the background; and a watershed region is
kept only if it is mostly grey.  With the cue on, distances are normalised per
edge-free region (``distance_normalization="region"``) so that every smooth region,
small or large, gets a core to be classified; the Laplacian is also taken on the
saturation channel (``saturation_edges``), since a grey instrument on pink tissue can
have almost no contrast in plain grayscale; and the watershed floods the saturation
image (``watershed_on_saturation``), so that its lines follow the metal/tissue boundary
and not the bright rings and highlights on the metal.

Finally, the camera sits at the instrument's base, so the shaft always enters the image
from one side: by default only mask parts touching the bottom border are kept
(``entry_border``). ``SegmentationConfig.paper()`` gives the pipeline without any of
these additions.

Known limitation: tissue that is itself pale and unsaturated (the vocal cords of the
``larynx`` background) looks like metal to the colour cue; where it touches the
instrument in the image it is segmented with it.

A degenerate frame (uniform, all black, all white, no instrument, or a "mask" covering
nearly the whole frame) gives an all-False mask; segmentation never raises on content,
only on a malformed array.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from endoservo.errors import (
    EndoservoError,
    check_choice,
    check_int,
    check_positive,
    check_range,
    plain_numbers,
)
from endoservo.io import read_bytes

__all__ = [
    "SegmentationConfig",
    "SegmentationStages",
    "iou",
    "read_frame",
    "segment",
    "segment_stages",
]

_BG_LABEL = 1  # watershed label of the sure background; instrument seeds are >= 2
_NORMALIZATIONS = ("region", "global")
_BORDERS = ("bottom", "top", "left", "right", "any", "none")


@dataclass(frozen=True, kw_only=True)
class SegmentationConfig:
    """Parameters of :func:`segment`. Pixel quantities are in *working* pixels.

    Attributes
    ----------
    work_width
        Width in pixels of the small frame the pipeline runs on (height keeps the
        aspect ratio). Stage (a).
    blur_ksize
        Side of the Gaussian blur kernel applied before the Laplacian; odd, or 0 for
        no blur.
    laplacian_ksize
        Aperture of ``cv2.Laplacian``: 1, 3, 5 or 7. Stage (b).
    edge_threshold
        A pixel is an edge when the |Laplacian| response exceeds this (8-bit input; with
        ``laplacian_ksize=3`` a step of h gray levels responds with up to 4 h).
        Stage (c).
    saturation_edges
        Also take the Laplacian of the HSV saturation channel and keep the stronger
        response (an addition to the paper; helps a grey instrument on pink tissue).
    distance_normalization
        ``"global"``: divide the distance map by its maximum (the paper).
        ``"region"``: divide it by the maximum within each edge-free connected region,
        so that every smooth region gets a core. Stage (d).
    fg_threshold
        Normalised distance (0-1) above which a pixel is a core (sure foreground
        candidate). Stage (e).
    min_core_distance_px
        A core pixel must also lie at least this far from every edge. The default 1.5
        rejects pixels with an edge among their 8 neighbours, such as the one-pixel
        zero-crossing line of the Laplacian in the middle of a blurred step edge, which
        would otherwise seed the boundary itself. Together with the edge bands this
        means the instrument must be about 8 working pixels wide (6 % of the frame
        width at ``work_width=128``); raise ``work_width`` for a thinner instrument.
    bg_margin_px
        Dilation radius added around the foreground reach (paper mode) or around the
        grey pixels (colour-cue mode); everything outside is sure background.
    use_color_cue
        Classify cores and regions by colour (see the module docstring). When False, the
        paper's rule applies: every core seeds the instrument.
    skeleton_markers
        Colour cue: also use the ridge (medial axis, "skeleton") of the distance map as
        candidate markers, so that a region whose normalised distance never reaches
        ``fg_threshold`` (a thin part, or a region leaking into the background through a
        gap in its outline) still gets seeds. Ignored without the colour cue.
    max_saturation
        Colour cue: a pixel is grey when its HSV saturation is at most this (0-1).
    min_value
        Colour cue: ... and its HSV value (brightness) is at least this (0-1).
    min_grey_fraction
        Colour cue: a watershed region grown from a grey seed is kept when at least this
        fraction of its pixels is grey.
    watershed_on_saturation
        Colour cue: run the watershed on the HSV saturation image rather than on the
        colour image, so that intensity edges on the metal do not stop the flooding.
    min_region_fraction
        Connected parts of the mask smaller than this fraction of the frame are dropped.
    max_mask_fraction
        A mask covering more than this fraction of the frame is taken as a failure and
        replaced by an empty mask.
    entry_border
        Keep only the parts of the mask that touch this side of the image, the side the
        shaft enters from (``"bottom"`` for a camera at the instrument's base looking
        along it); ``"any"``: any side; ``"none"``: no such rule.
    fill_holes
        Fill the holes of the mask (regions of background enclosed by the instrument,
        such as specular edges inside it).
    """

    work_width: int = 128
    blur_ksize: int = 3
    laplacian_ksize: int = 3
    edge_threshold: float = 48.0
    saturation_edges: bool = True
    distance_normalization: Literal["region", "global"] = "region"
    fg_threshold: float = 0.5
    min_core_distance_px: float = 1.5
    bg_margin_px: int = 2
    use_color_cue: bool = True
    skeleton_markers: bool = True
    watershed_on_saturation: bool = True
    max_saturation: float = 0.3
    min_value: float = 0.2
    min_grey_fraction: float = 0.5
    min_region_fraction: float = 0.002
    max_mask_fraction: float = 0.9
    entry_border: Literal["bottom", "top", "left", "right", "any", "none"] = "bottom"
    fill_holes: bool = True

    def __post_init__(self) -> None:
        check_int("work_width", self.work_width, 8, 4096)
        check_int("blur_ksize", self.blur_ksize, 0, 31)
        if self.blur_ksize != 0 and self.blur_ksize % 2 == 0:
            raise EndoservoError(
                f"blur_ksize={self.blur_ksize!r} is even; valid: 0 (no blur) or an odd "
                "integer 1 to 31"
            )
        # an int, not 3.0 (== 3 passes `in`, then fails inside cv2.Laplacian)
        if type(self.laplacian_ksize) is not int or self.laplacian_ksize not in (1, 3, 5, 7):
            raise EndoservoError(
                f"laplacian_ksize={self.laplacian_ksize!r} is invalid; valid: 1, 3, 5 or 7"
            )
        check_range("edge_threshold", self.edge_threshold, 0.0, 4096.0)
        check_choice("distance_normalization", self.distance_normalization, _NORMALIZATIONS)
        check_choice("entry_border", self.entry_border, _BORDERS)
        check_range("fg_threshold", self.fg_threshold, 0.0, 1.0)
        check_positive("min_core_distance_px", self.min_core_distance_px, allow_zero=True)
        check_int("bg_margin_px", self.bg_margin_px, 0, 256)
        check_range("max_saturation", self.max_saturation, 0.0, 1.0)
        check_range("min_value", self.min_value, 0.0, 1.0)
        check_range("min_grey_fraction", self.min_grey_fraction, 0.0, 1.0)
        check_range("min_region_fraction", self.min_region_fraction, 0.0, 1.0)
        check_range("max_mask_fraction", self.max_mask_fraction, 0.0, 1.0)
        for name in (
            "saturation_edges",
            "use_color_cue",
            "skeleton_markers",
            "watershed_on_saturation",
            "fill_holes",
        ):
            if not isinstance(getattr(self, name), bool):
                raise EndoservoError(f"{name}={getattr(self, name)!r} is not a bool")
        plain_numbers(self)

    @classmethod
    def paper(cls, **overrides: object) -> SegmentationConfig:
        """The paper's pipeline only: grayscale edges, global normalisation, no colour,
        no entry-border rule; ``overrides`` change any field."""
        base: dict[str, object] = {
            "saturation_edges": False,
            "distance_normalization": "global",
            "use_color_cue": False,
            "entry_border": "none",
        }
        base.update(overrides)
        return cls(**base)  # type: ignore[arg-type]


@dataclass(frozen=True)
class SegmentationStages:
    """The intermediate images of one segmentation (paper Fig. 3), at working size.

    Attributes
    ----------
    small_rgb
        (h, w, 3) uint8: the resized, blurred frame (Fig. 3a).
    edge_strength
        (h, w) float32: |Laplacian| in gray levels (Fig. 3b).
    edges
        (h, w) bool: the thresholded edge image (Fig. 3c).
    distance
        (h, w) float32 in [0, 1]: the normalised distance to the nearest edge (Fig. 3d).
    foreground
        (h, w) bool: the sure-foreground (instrument) markers (Fig. 3e).
    background
        (h, w) bool: the sure-background markers.
    labels
        (h, w) int32: the watershed labels (-1 on watershed lines, 1 background,
        >= 2 instrument seeds), or all zeros when the frame was degenerate.
    mask_small
        (h, w) bool: the final mask at working size (Fig. 3f).
    mask
        (H, W) bool: the final mask at the output size.
    """

    small_rgb: np.ndarray
    edge_strength: np.ndarray
    edges: np.ndarray
    distance: np.ndarray
    foreground: np.ndarray
    background: np.ndarray
    labels: np.ndarray
    mask_small: np.ndarray
    mask: np.ndarray


def _check_frame(frame: object) -> np.ndarray:
    if not isinstance(frame, np.ndarray):
        raise EndoservoError(
            f"frame is a {type(frame).__name__}; expected a numpy array (H, W, 3) of uint8 RGB"
        )
    if frame.dtype != np.uint8:
        raise EndoservoError(f"frame has dtype {frame.dtype}; expected uint8 RGB (H, W, 3)")
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise EndoservoError(
            f"frame has shape {frame.shape}; expected (H, W, 3) with 3 RGB channels"
        )
    if frame.shape[0] == 0 or frame.shape[1] == 0:
        raise EndoservoError(f"frame has shape {frame.shape}; expected H > 0 and W > 0")
    return np.ascontiguousarray(frame)


def _check_output_shape(output_shape: object, default: tuple[int, int]) -> tuple[int, int]:
    if output_shape is None:
        return default
    if (
        not isinstance(output_shape, tuple | list)
        or len(output_shape) != 2
        or not all(
            isinstance(v, int | np.integer) and not isinstance(v, bool) for v in output_shape
        )
        or min(output_shape) < 1
    ):
        raise EndoservoError(
            f"output_shape={output_shape!r} is invalid; expected (height, width), "
            "two positive integers, or None for the input size"
        )
    return int(output_shape[0]), int(output_shape[1])


def _disk(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def _label_fraction(labels: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Mean of boolean ``values`` over each label 0..n-1 (0 where a label is empty)."""
    flat = labels.ravel()
    counts = np.bincount(flat, minlength=n).astype(np.float64)
    hits = np.bincount(flat, weights=values.ravel().astype(np.float64), minlength=n)
    return np.divide(hits, counts, out=np.zeros(n), where=counts > 0)


def _ridge(dist: np.ndarray) -> np.ndarray:
    """Pixels that are a strict local maximum of ``dist`` across some direction.

    A discrete medial axis (skeleton) of the edge-free regions: along a tapering shaft
    the centre line is a maximum across the shaft even where it is not a 2-D maximum.
    """
    pad = np.pad(dist, 1, mode="constant", constant_values=0.0)
    h, w = dist.shape
    centre = pad[1 : h + 1, 1 : w + 1]
    ridge = np.zeros((h, w), bool)
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = pad[1 + dy : h + 1 + dy, 1 + dx : w + 1 + dx]
        b = pad[1 - dy : h + 1 - dy, 1 - dx : w + 1 - dx]
        ridge |= (centre >= a) & (centre >= b) & ((centre > a) | (centre > b))
    return ridge


def _assign_lines(labels: np.ndarray, image: np.ndarray) -> np.ndarray:
    """Give every watershed-line pixel (-1) the label of its closest-coloured neighbour.

    Among the labelled 8-neighbours of a line pixel, the one whose region's mean colour is
    nearest to the pixel's colour wins, so the boundary falls between the two pixels
    whose colours are most alike, at the edge itself rather than half a pixel off it.
    """
    out = labels.copy()
    pix = image.reshape(-1, 3).astype(np.float64)
    offsets = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)]
    for _ in range(4):  # a line pixel next to other line pixels waits for a later pass
        line = out == -1
        if not line.any():
            break
        n = int(out.max()) + 1
        flat = np.where(out < 0, 0, out).ravel()
        counts = np.bincount(flat, minlength=n).astype(np.float64)[:, None]
        sums = np.stack([np.bincount(flat, weights=pix[:, c], minlength=n) for c in range(3)], 1)
        means = sums / np.maximum(counts, 1.0)
        ys, xs = np.nonzero(line)
        colour = image[ys, xs].astype(np.float64)
        best = np.full(ys.size, np.inf)
        choice = np.full(ys.size, -1, np.int64)
        padded = np.pad(out, 1, mode="constant", constant_values=-1)
        for dy, dx in offsets:
            lab = padded[ys + 1 + dy, xs + 1 + dx]
            ok = lab > 0
            d = np.where(ok, ((colour - means[np.where(ok, lab, 0)]) ** 2).sum(1), np.inf)
            better = d < best
            best[better] = d[better]
            choice[better] = lab[better]
        out[ys, xs] = choice
    out[out == -1] = _BG_LABEL
    return out


def _border_pixels(labels: np.ndarray, side: str) -> np.ndarray:
    """The labels found on one side of the image ("any": all four sides)."""
    sides = {
        "bottom": labels[-1],
        "top": labels[0],
        "left": labels[:, 0],
        "right": labels[:, -1],
    }
    if side == "any":
        return np.concatenate(list(sides.values()))
    return sides[side]


def _clean_mask(mask: np.ndarray, min_area: float, entry_border: str, fill: bool) -> np.ndarray:
    """Drop small parts and parts not touching ``entry_border``; optionally fill holes."""
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_area
    if entry_border != "none":
        touching = np.zeros(n, bool)
        touching[_border_pixels(lab, entry_border)] = True
        keep &= touching
    out = keep[lab]
    if fill and out.any():
        n_bg, lab_bg = cv2.connectedComponents((~out).astype(np.uint8), connectivity=4)
        hole = np.ones(n_bg, bool)
        hole[0] = False  # label 0 is the mask itself
        hole[_border_pixels(lab_bg, "any")] = False
        out = out | hole[lab_bg]
    return out


def segment_stages(
    frame: np.ndarray,
    config: SegmentationConfig = SegmentationConfig(),
    *,
    output_shape: tuple[int, int] | None = None,
) -> SegmentationStages:
    """Segment the instrument and return every intermediate stage (paper Fig. 3).

    Parameters and behaviour are those of :func:`segment`.
    """
    frame = _check_frame(frame)
    if not isinstance(config, SegmentationConfig):
        raise EndoservoError(f"config is a {type(config).__name__}; expected SegmentationConfig")
    height, width = frame.shape[:2]
    out_h, out_w = _check_output_shape(output_shape, (height, width))

    # (a) small frame, grayscale, light blur
    w_s = config.work_width
    h_s = max(1, round(height * w_s / width))
    interp = cv2.INTER_AREA if w_s < width else cv2.INTER_LINEAR
    small = cv2.resize(frame, (w_s, h_s), interpolation=interp)
    if config.blur_ksize > 1:
        small = cv2.GaussianBlur(small, (config.blur_ksize, config.blur_ksize), 0)
    gray = cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)
    hsv = cv2.cvtColor(small, cv2.COLOR_RGB2HSV)

    # (b) Laplacian edge strength, (c) binary edge image
    strength = np.abs(
        cv2.Laplacian(gray.astype(np.float32), cv2.CV_32F, ksize=config.laplacian_ksize)
    )
    if config.saturation_edges:
        sat_lap = cv2.Laplacian(
            hsv[..., 1].astype(np.float32), cv2.CV_32F, ksize=config.laplacian_ksize
        )
        strength = np.maximum(strength, np.abs(sat_lap))
    edges = strength > config.edge_threshold

    zeros_b = np.zeros((h_s, w_s), bool)
    empty = SegmentationStages(
        small_rgb=small,
        edge_strength=strength,
        edges=edges,
        distance=np.zeros((h_s, w_s), np.float32),
        foreground=zeros_b,
        background=zeros_b,
        labels=np.zeros((h_s, w_s), np.int32),
        mask_small=zeros_b,
        mask=np.zeros((out_h, out_w), bool),
    )
    if not edges.any() or edges.all():
        return empty  # a uniform (black, white, flat) frame: nothing to segment

    # (d) distance to the nearest edge, normalised
    non_edge = (~edges).astype(np.uint8)
    dist = cv2.distanceTransform(non_edge, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    if config.distance_normalization == "global":
        dist_norm = dist / float(dist.max())
    else:
        n_reg, regions = cv2.connectedComponents(non_edge, connectivity=4)
        reg_max = np.zeros(n_reg, np.float32)
        np.maximum.at(reg_max, regions.ravel(), dist.ravel())
        scale = reg_max[regions]
        dist_norm = np.divide(dist, scale, out=np.zeros_like(dist), where=scale > 0)

    # (e) cores of the smooth regions: sure-foreground candidates
    cores = (dist_norm >= config.fg_threshold) & (dist >= config.min_core_distance_px) & ~edges

    markers = np.zeros((h_s, w_s), np.int32)
    if config.use_color_cue:
        grey = (hsv[..., 1] <= config.max_saturation * 255.0) & (
            hsv[..., 2] >= config.min_value * 255.0
        )
        if config.skeleton_markers:
            cores |= _ridge(dist) & (dist >= config.min_core_distance_px) & ~edges
        # classify every core pixel by its colour: grey cores seed the instrument;
        # coloured cores and everything outside the (dilated) grey zone are background
        fg = cores & grey
        reach = cv2.dilate(grey.astype(np.uint8), _disk(config.bg_margin_px)) > 0
        bg = (cores & ~grey) | ~reach
    else:
        grey = np.ones((h_s, w_s), bool)
        fg = cores
        # sure background: the complement of the cores dilated by their reach; a core
        # at normalised distance t has its outline within (1 - t) * d_max of it
        fg_dist = dist[fg]
        reach_px = 0 if fg_dist.size == 0 else (1.0 - config.fg_threshold) * float(fg_dist.max())
        radius = int(np.ceil(reach_px)) + config.bg_margin_px
        reach = cv2.dilate(fg.astype(np.uint8), _disk(radius)) > 0
        bg = ~reach
    bg &= ~fg
    if not fg.any():
        return SegmentationStages(
            **{**empty.__dict__, "distance": dist_norm, "foreground": fg, "background": bg}
        )
    # each connected foreground seed gets its own label (>= 2) so regions can be judged alone
    _, seed_lab = cv2.connectedComponents(fg.astype(np.uint8), connectivity=8)
    markers[bg] = _BG_LABEL
    markers[fg] = seed_lab[fg] + _BG_LABEL

    # (f) watershed on the small colour image
    if config.use_color_cue and config.watershed_on_saturation:
        relief = cv2.merge([hsv[..., 1]] * 3)
    else:
        relief = small
    labels = markers.copy()
    cv2.watershed(relief, labels)
    regions = _assign_lines(labels, relief)
    n_lab = int(regions.max()) + 1
    seeds = np.arange(_BG_LABEL + 1, n_lab)
    if config.use_color_cue and seeds.size:
        region_grey = _label_fraction(regions, grey, n_lab)
        seeds = seeds[region_grey[seeds] >= config.min_grey_fraction]
    min_area = config.min_region_fraction * h_s * w_s
    mask_small = _clean_mask(
        np.isin(regions, seeds), min_area, config.entry_border, config.fill_holes
    )
    if mask_small.mean() > config.max_mask_fraction:
        mask_small[:] = False
    if mask_small.any():
        # bilinear upsampling of the 0/1 mask puts the outline half-way between the
        # centres of the last instrument pixel and the first background pixel
        up = cv2.resize(
            mask_small.astype(np.float32), (out_w, out_h), interpolation=cv2.INTER_LINEAR
        )
        mask = up >= 0.5
    else:
        mask = np.zeros((out_h, out_w), bool)
    return SegmentationStages(
        small_rgb=small,
        edge_strength=strength,
        edges=edges,
        distance=dist_norm.astype(np.float32),
        foreground=fg,
        background=bg,
        labels=labels,
        mask_small=mask_small,
        mask=mask,
    )


def segment(
    frame: np.ndarray,
    config: SegmentationConfig = SegmentationConfig(),
    *,
    output_shape: tuple[int, int] | None = None,
) -> np.ndarray:
    """Segment the instrument in an endoscope frame.

    Parameters
    ----------
    frame
        (H, W, 3) uint8 RGB image.
    config
        The pipeline's parameters; the default uses the colour cue, and
        ``SegmentationConfig.paper()`` is the paper's pipeline alone.
    output_shape
        (height, width) of the returned mask; the input's (H, W) by default.

    Returns
    -------
    numpy.ndarray
        (H, W) bool mask (or ``output_shape``), True on the instrument. All False for a
        degenerate frame (uniform, black, white, no instrument).

    Raises
    ------
    EndoservoError
        If ``frame`` is not a non-empty (H, W, 3) uint8 array, or ``output_shape`` is
        not two positive integers.
    """
    return segment_stages(frame, config, output_shape=output_shape).mask


def iou(mask_a: np.ndarray, mask_b: np.ndarray) -> float:
    """Intersection over union of two boolean masks of the same shape.

    Two empty masks are identical, so their IoU is defined as 1.0; one empty and one
    non-empty mask give 0.0.

    Parameters
    ----------
    mask_a, mask_b
        Boolean arrays of the same shape.

    Returns
    -------
    float
        |a ∧ b| / |a ∨ b|, in [0, 1].
    """
    for name, m in (("mask_a", mask_a), ("mask_b", mask_b)):
        if not isinstance(m, np.ndarray) or m.dtype != np.bool_:
            got = m.dtype if isinstance(m, np.ndarray) else type(m).__name__
            raise EndoservoError(f"{name} is {got}; expected a numpy bool array")
    if mask_a.shape != mask_b.shape:
        raise EndoservoError(
            f"mask_a has shape {mask_a.shape} but mask_b has {mask_b.shape}; "
            "expected the same shape"
        )
    union = int(np.count_nonzero(mask_a | mask_b))
    if union == 0:
        return 1.0
    return int(np.count_nonzero(mask_a & mask_b)) / union


#: Smallest side (px) of a frame :func:`read_frame` accepts: the segmentation's filters
#: are sized for a whole endoscope frame, and a 1x1 image gave an answer.
MIN_FRAME_PX = 64


def read_frame(path: str | Path) -> np.ndarray:
    """Read an endoscope frame from an image file, as :func:`segment` (and the
    estimator) takes it: uint8 RGB (H, W, 3).

    Parameters
    ----------
    path
        A colour image file OpenCV can decode (PNG, JPEG, ...): 3 channels, or 4 (the
        alpha channel is dropped), 8-bit, at least :data:`MIN_FRAME_PX` on each side.

    Raises
    ------
    EndoservoError
        Naming the file and what is valid, for anything else.
    """
    path = Path(path)
    if path.is_dir():
        raise EndoservoError(f"image {str(path)!r} is a directory; expected an image file")
    if not path.is_file():
        raise EndoservoError(f"image {str(path)!r} does not exist")
    data = np.frombuffer(read_bytes(path), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise EndoservoError(f"image {str(path)!r} is not a readable image file")
    if img.size == 0:
        raise EndoservoError(f"image {str(path)!r} is empty")
    channels = 1 if img.ndim == 2 else img.shape[2]
    if channels not in (3, 4):
        raise EndoservoError(
            f"image {str(path)!r} has {channels} channel(s); valid: a colour image with 3 "
            "channels, or 4 (the alpha channel is ignored). The segmentation's colour cue "
            "needs colour, so a grey image cannot be estimated"
        )
    if img.dtype != np.uint8:
        raise EndoservoError(f"image {str(path)!r} has dtype {img.dtype}; valid: 8-bit")
    if min(img.shape[:2]) < MIN_FRAME_PX:
        raise EndoservoError(
            f"image {str(path)!r} is {img.shape[1]}x{img.shape[0]} px; valid: at least "
            f"{MIN_FRAME_PX} px on each side (a whole endoscope frame, e.g. 640x480)"
        )
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB if channels == 3 else cv2.COLOR_BGRA2RGB)
