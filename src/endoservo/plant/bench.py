"""Benchmark of the plant: wall time per simulated second (both joints, 1 kHz, one core)."""

from __future__ import annotations

import time

import numpy as np

from endoservo.experiments.trajectories import SineTrajectory
from endoservo.plant.config import PlantConfig
from endoservo.plant.tsm import TendonSheathPlant


def run_plant_benchmark(config: PlantConfig | None = None, repeats: int = 30) -> dict[str, float]:
    """Time one simulated second of the reference sine, repeated; medians and p99.

    Both the whole-trajectory kernel (``simulate``, which the closed loop runs between
    measurements) and the per-step API (``step``, which it uses for one-tick segments, as
    at 1 kHz) are timed, in the same process, after a warm-up that
    compiles the kernels. ``sustained_ms_per_sim_second`` is the mean over the whole
    trajectory (10 s, from rest), which includes the reversals where the solver most
    often needs its fallback; the medians of one-second chunks can hide them.
    """
    cfg = config or PlantConfig()
    _, cmd = SineTrajectory(periods=2).sample(cfg.dt_s)
    steps = round(1.0 / cfg.dt_s)
    plant = TendonSheathPlant(cfg, 180.0)
    plant.simulate(cmd[:steps])  # warm-up / JIT
    sim_ms = []
    for r in range(repeats):
        chunk = cmd[(r % 4) * steps // 4 :][:steps]
        if len(chunk) < steps:
            chunk = cmd[:steps]
        t0 = time.perf_counter()
        plant.simulate(chunk)
        sim_ms.append(1e3 * (time.perf_counter() - t0))
    step_ms = []
    for _ in range(max(3, repeats // 10)):
        t0 = time.perf_counter()
        for c in cmd[:steps]:
            plant.step(c)
        step_ms.append(1e3 * (time.perf_counter() - t0))
    plant.reset()
    t0 = time.perf_counter()
    plant.simulate(cmd)
    sustained_ms = 1e3 * (time.perf_counter() - t0) / (len(cmd) * cfg.dt_s)
    med = float(np.median(sim_ms))
    return {
        "sustained_ms_per_sim_second": sustained_ms,
        "ms_per_sim_second": med,
        "sim_seconds_per_wall_second": 1e3 / med,
        "ms_per_sim_second_p99": float(np.percentile(sim_ms, 99)),
        "step_api_ms_per_sim_second": float(np.median(step_ms)),
        "mean_solver_iterations": plant.solver_stats["mean_iterations"],
        "fallback_fraction": plant.solver_stats["fallbacks"]
        / max(plant.solver_stats["steps"], 1.0),
    }
