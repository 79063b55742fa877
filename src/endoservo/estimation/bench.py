"""Latency benchmark of the pose estimator: per stage, end to end, k-d tree vs brute force.

Frames are rendered first (rendering is not the estimator's cost), then each is
estimated on one CPU thread. The k-d tree and the brute-force backend are run on the
same frames in the same process: their estimates must agree, and their search times
are compared as a ratio.
"""

from __future__ import annotations

import time

import numpy as np

from endoservo.errors import check_int
from endoservo.estimation.estimator import FourNetworkEstimator
from endoservo.parallel import torch_threads
from endoservo.scene import EndoscopeRenderer, SceneConfig

#: Poses of the benchmark frames are drawn uniformly over the paper's ranges.
_SEED = 7


def _with_backend(est: FourNetworkEstimator, backend: str) -> FourNetworkEstimator:
    return FourNetworkEstimator(
        est.theta1_net,
        est.theta2_nets,
        None,
        None,
        est.theta1_splits,
        est.margin,
        est.segmentation,
        backend,
        subgrid=est.subgrid,
        _features=est.features,
    )


def run_pose_benchmark(
    est: FourNetworkEstimator, repeats: int = 200, frames: int = 20, background: str = "colon"
) -> dict[str, object]:
    """Time ``repeats`` estimates of 640x480 frames; medians and p99 in ms."""
    check_int("repeats", repeats, 1, 100_000)
    check_int("frames", frames, 1, 10_000)
    with torch_threads(1):
        rng = np.random.default_rng(_SEED)
        renderer = EndoscopeRenderer(SceneConfig(), background=background, seed=_SEED)
        try:
            images = [
                renderer.render(rng.uniform(-5, 50), rng.uniform(-50, 50), frame_index=i).image
                for i in range(frames)
            ]
        finally:
            renderer.close()
        results: dict[str, dict[str, list[float]]] = {}
        answers: dict[str, list[tuple[float, float]]] = {}
        for backend in ("kdtree", "brute"):
            e = _with_backend(est, backend)
            for img in images[:3]:
                e.estimate(img)  # warm-up
            stages: dict[str, list[float]] = {"end_to_end": []}
            answers[backend] = []
            for r in range(repeats):
                t0 = time.perf_counter()
                out = e.estimate(images[r % frames])
                stages["end_to_end"].append((time.perf_counter() - t0) * 1e3)
                answers[backend].append((out.theta1_deg, out.theta2_deg))
                for k, v in e.last_stage_ms.items():
                    key = "embed_theta2" if k.startswith("embed_theta2") else k
                    stages.setdefault(key, []).append(v)
            results[backend] = stages
    kd, bf = results["kdtree"], results["brute"]
    search = lambda s: np.median(s["search_theta1"]) + np.median(s["search_theta2"])  # noqa: E731
    return {
        "end_to_end_ms_p50": float(np.median(kd["end_to_end"])),
        "end_to_end_ms_p99": float(np.percentile(kd["end_to_end"], 99)),
        "stages_ms_p50": {k: float(np.median(v)) for k, v in kd.items() if k != "end_to_end"},
        "brute_force_end_to_end_ms_p50": float(np.median(bf["end_to_end"])),
        "search_ms_p50_kdtree": float(search(kd)),
        "search_ms_p50_brute_force": float(search(bf)),
        "search_ratio_brute_over_kdtree": float(search(bf) / search(kd)),
        "backends_agree": answers["kdtree"] == answers["brute"],
        "repeats": repeats,
    }
