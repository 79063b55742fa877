"""Rendering benchmark: wall time of CAD silhouettes and endoscope frames (not a test).

Targets on a 2-core laptop CPU (Mesa llvmpipe through EGL): a 100x100 CAD silhouette in
<= 3 ms and a 640x480 endoscope frame in <= 30 ms, at the median.
"""

from __future__ import annotations

import time

import numpy as np

from endoservo.errors import check_int

from .config import PAPER_THETA1_RANGE_DEG, PAPER_THETA2_RANGE_DEG, SceneConfig
from .render import CadRenderer, EndoscopeRenderer

_WARMUP = 5


def _poses(n: int) -> np.ndarray:
    """``n`` deterministic poses and velocities sweeping the paper's range, shape (n, 4)."""
    k = np.arange(n)
    lo1, hi1 = PAPER_THETA1_RANGE_DEG
    lo2, hi2 = PAPER_THETA2_RANGE_DEG
    t1 = lo1 + (hi1 - lo1) * (0.5 + 0.5 * np.sin(0.37 * k))
    t2 = lo2 + (hi2 - lo2) * (0.5 + 0.5 * np.sin(0.23 * k + 1.0))
    v1 = 60.0 * np.cos(0.37 * k)
    v2 = 60.0 * np.cos(0.23 * k + 1.0)
    return np.stack([t1, t2, v1, v2], axis=1)


def _stats(samples_ms: list[float]) -> tuple[float, float, float]:
    a = np.asarray(samples_ms)
    return float(np.percentile(a, 50)), float(np.percentile(a, 99)), float(a.mean())


def run_render_benchmark(
    repeats: int = 200, *, background: str = "colon", cad_size: tuple[int, int] = (100, 100)
) -> dict[str, float | int | str]:
    """Time ``repeats`` CAD silhouettes and ``repeats`` endoscope frames.

    Renderers are built (and warmed up) before timing; each render is timed alone with
    ``time.perf_counter``. Poses sweep the paper's working range with joint speeds up to
    60 deg/s, so motion blur is exercised.

    Parameters
    ----------
    repeats
        Number of timed renders of each kind (>= 1).
    background
        Endoscope background.
    cad_size
        ``(width, height)`` of the CAD silhouettes.

    Returns
    -------
    dict
        ``cad_ms_p50``, ``cad_ms_p99``, ``cad_ms_mean``, ``endoscope_ms_p50``,
        ``endoscope_ms_p99``, ``endoscope_ms_mean``, the endoscope stage medians
        ``endoscope_<stage>_ms_p50`` (render, lens, blur, composite, photometric, jpeg),
        plus ``repeats``, ``cad_size`` and the ``setup_s`` of both renderers.
    """
    n = check_int("repeats", repeats, 1, 100_000)
    poses = _poses(n + _WARMUP)
    config = SceneConfig()
    t0 = time.perf_counter()
    cad = CadRenderer(config)
    cad.render(0.0, 0.0, size=cad_size)
    t1 = time.perf_counter()
    endo = EndoscopeRenderer(config, background=background, seed=0)
    endo.render(0.0, 0.0)
    t2 = time.perf_counter()
    try:
        cad_ms: list[float] = []
        for i, (a, b, _, _) in enumerate(poses):
            s = time.perf_counter()
            cad.render(float(a), float(b), size=cad_size)
            if i >= _WARMUP:
                cad_ms.append(1e3 * (time.perf_counter() - s))
        endo_ms: list[float] = []
        stages: dict[str, list[float]] = {}
        for i, (a, b, va, vb) in enumerate(poses):
            s = time.perf_counter()
            endo.render(float(a), float(b), float(va), float(vb), frame_index=i)
            if i >= _WARMUP:
                endo_ms.append(1e3 * (time.perf_counter() - s))
                for k, v in endo.last_timings_ms.items():
                    stages.setdefault(k, []).append(v)
    finally:
        cad.close()
        endo.close()
    c50, c99, cmean = _stats(cad_ms)
    e50, e99, emean = _stats(endo_ms)
    out: dict[str, float | int | str] = {
        "repeats": n,
        "cad_size": f"{cad_size[0]}x{cad_size[1]}",
        "cad_ms_p50": c50,
        "cad_ms_p99": c99,
        "cad_ms_mean": cmean,
        "endoscope_ms_p50": e50,
        "endoscope_ms_p99": e99,
        "endoscope_ms_mean": emean,
    }
    for k, v in stages.items():
        out[f"endoscope_{k}_ms_p50"] = float(np.median(v))
    out["cad_setup_s"] = t1 - t0
    out["endoscope_setup_s"] = t2 - t1
    return out
