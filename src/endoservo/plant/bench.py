"""Benchmark of the plant: wall time per simulated second (both joints, 1 kHz, one core)."""

from __future__ import annotations

import time

import numpy as np

from endoservo.errors import check_int
from endoservo.experiments.trajectories import SineTrajectory
from endoservo.plant.config import PlantConfig
from endoservo.plant.tsm import TendonSheathPlant


def run_plant_benchmark(config: PlantConfig | None = None, repeats: int = 30) -> dict[str, float]:
    """Time each simulated second of the reference sine (10 s from rest), repeated.

    ``simulate`` (the whole-trajectory kernel, which the closed loop runs between
    measurements) is timed second by second over continuous runs from rest, so the
    samples include the reversals, where the friction solver most often needs its
    fallback: median, p99 and the mean (``sustained_ms_per_sim_second``). The per-step API
    (``step``, which the loop uses for one-tick segments, as at 1 kHz) is timed over the
    first second. Everything runs in one process, after a warm-up that compiles the
    kernels.
    """
    check_int("repeats", repeats, 1, 100_000)
    cfg = config or PlantConfig()
    _, cmd = SineTrajectory(periods=2).sample(cfg.dt_s)
    steps = round(1.0 / cfg.dt_s)
    seconds = len(cmd) // steps
    plant = TendonSheathPlant(cfg, 180.0)
    plant.simulate(cmd[:steps])  # warm-up / JIT
    sim_ms = []
    runs = max(1, repeats // seconds)
    for _ in range(runs):
        plant.reset()
        for s in range(seconds):
            t0 = time.perf_counter()
            plant.simulate(cmd[s * steps : (s + 1) * steps])
            sim_ms.append(1e3 * (time.perf_counter() - t0))
    stats = plant.solver_stats  # of the last run from rest
    step_ms = []
    for _ in range(max(3, repeats // 10)):
        plant.reset()
        t0 = time.perf_counter()
        for c in cmd[:steps]:
            plant.step(c)
        step_ms.append(1e3 * (time.perf_counter() - t0))
    med = float(np.median(sim_ms))
    return {
        "sustained_ms_per_sim_second": float(np.mean(sim_ms)),
        "ms_per_sim_second": med,
        "sim_seconds_per_wall_second": 1e3 / med,
        "ms_per_sim_second_p99": float(np.percentile(sim_ms, 99)),
        "step_api_ms_per_sim_second": float(np.median(step_ms)),
        "mean_solver_iterations": stats["mean_iterations"],
        "fallback_fraction": stats["fallbacks"] / max(stats["steps"], 1.0),
    }
