"""Synthetic endoscope-like frames with exact ground-truth masks, for segmentation tests."""

from __future__ import annotations

import cv2
import numpy as np

PINK = (215, 110, 120)
GREY = (170, 170, 172)


def tissue_background(height: int, width: int, seed: int, texture: float = 1.0) -> np.ndarray:
    """(H, W, 3) uint8 pink/red tissue-like texture: smooth blotches, vessels and grain."""
    rng = np.random.default_rng(seed)
    base = np.empty((height, width, 3), np.float32)
    base[:] = PINK
    if texture > 0:
        blotch = cv2.GaussianBlur(rng.normal(0, 1, (height, width)).astype(np.float32), (0, 0), 9)
        blotch /= blotch.std() + 1e-6
        grain = cv2.GaussianBlur(rng.normal(0, 1, (height, width)).astype(np.float32), (0, 0), 1.5)
        grain /= grain.std() + 1e-6
        shade = 1.0 + texture * (0.12 * blotch + 0.08 * grain)
        base *= shade[..., None]
        vessels = np.zeros((height, width), np.uint8)
        for _ in range(int(12 * texture)):
            pts = np.cumsum(rng.normal(0, width / 25, (8, 2)), axis=0) + rng.uniform(
                0, [width, height]
            )
            cv2.polylines(vessels, [pts.astype(np.int32)], False, 255, int(rng.integers(1, 4)))
        v = cv2.GaussianBlur(vessels, (0, 0), 1.0).astype(np.float32)[..., None] / 255.0
        base = base * (1 - 0.35 * texture * v) + texture * v * np.array([150, 30, 50]) * 0.35
    return np.clip(base, 0, 255).astype(np.uint8)


def instrument_mask(
    height: int, width: int, bend: float = 0.4, thickness: float = 0.12
) -> np.ndarray:
    """(H, W) bool: a thick bent shaft entering from the bottom edge, with a round tip."""
    mask = np.zeros((height, width), np.uint8)
    t = np.linspace(0, 1, 40)
    x = width * (0.5 + bend * 0.35 * t**2)
    y = height * (1.05 - 0.7 * t)
    pts = np.stack([x, y], axis=1).astype(np.int32)
    th = max(1, int(thickness * width))
    cv2.polylines(mask, [pts], False, 255, th)
    cv2.circle(mask, tuple(int(v) for v in pts[-1]), int(th * 0.7), 255, -1)
    return mask > 0


def metallic(mask: np.ndarray, seed: int, noise: float = 3.0) -> np.ndarray:
    """(H, W, 3) float32 grey metal shading with a specular stripe, over ``mask``."""
    rng = np.random.default_rng(seed)
    h, w = mask.shape
    dist = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 5)
    rel = dist / (dist.max() + 1e-6)
    shade = 120 + 90 * rel + 40 * np.clip(rel - 0.75, 0, None) / 0.25
    img = np.repeat(shade[..., None], 3, axis=2).astype(np.float32)
    img += rng.normal(0, noise, (h, w, 1)).astype(np.float32)
    return img


def compose(background: np.ndarray, mask: np.ndarray, seed: int) -> np.ndarray:
    """Paint a metallic instrument over ``background`` where ``mask`` is True."""
    fg = metallic(mask, seed)
    out = background.astype(np.float32).copy()
    out[mask] = fg[mask]
    return np.clip(out, 0, 255).astype(np.uint8)
