"""Synthetic mask pairs for siamese tests: bars at several angles and positions."""

from __future__ import annotations

import cv2
import numpy as np


def render_bar(
    size: int, angle_deg: float, offset: float, thickness: int, shift=(0, 0)
) -> np.ndarray:
    """(size, size) bool: a bar from the bottom centre at ``angle_deg``, ending in a disk."""
    img = np.zeros((size, size), np.uint8)
    base = np.array([size * (0.5 + offset), size * 0.95]) + np.asarray(shift, float)
    a = np.deg2rad(angle_deg)
    tip = base + 0.6 * size * np.array([np.sin(a), -np.cos(a)])
    p0 = tuple(round(float(v)) for v in base)
    p1 = tuple(round(float(v)) for v in tip)
    cv2.line(img, p0, p1, 255, thickness)
    cv2.circle(img, p1, thickness, 255, -1)
    return img > 0


def classes(n_angles: int = 12, offsets=(-0.15, 0.0, 0.15)) -> list[tuple[float, float]]:
    """The (angle, offset) of every class."""
    angles = np.linspace(-60, 60, n_angles)
    return [(float(a), float(o)) for a in angles for o in offsets]


def make_pairs(n: int, size: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Balanced pairs: x1 a corrupted view of class c, x2 a clean view of c (y=1) or not."""
    rng = np.random.default_rng(seed)
    cls = classes()
    thick = max(2, size // 10)
    x1 = np.zeros((n, size, size), bool)
    x2 = np.zeros((n, size, size), bool)
    y = np.zeros(n, np.int64)
    for i in range(n):
        c = int(rng.integers(len(cls)))
        same = i % 2 == 0
        c2 = c if same else int((c + rng.integers(1, len(cls))) % len(cls))
        a, o = cls[c]
        shift = rng.integers(-1, 2, size=2)
        view = render_bar(size, a, o, thick + int(rng.integers(-1, 2)), shift)
        view ^= rng.random((size, size)) < 0.02
        x1[i] = view
        x2[i] = render_bar(size, *cls[c2], thick)
        y[i] = int(same)
    return x1, x2, y


def roc_auc(distances: np.ndarray, labels: np.ndarray) -> float:
    """AUC of "true pair" scored by -distance (Mann-Whitney U, ties count half)."""
    pos = distances[labels == 1]
    neg = distances[labels == 0]
    less = (pos[:, None] < neg[None, :]).sum() + 0.5 * (pos[:, None] == neg[None, :]).sum()
    return float(less) / (pos.size * neg.size)
