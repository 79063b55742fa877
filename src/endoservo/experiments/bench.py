"""Benchmarks of the plant and of the closed loop (figures, not tests).

:func:`run_plant_benchmark` times the plant alone: wall time per simulated second, both
joints at 1 kHz, on one core.

:func:`run_loop_benchmark` gives the real-time factor and per-tick overhead of the runner,
and :func:`run_vision_loop_benchmark` runs it as ``endoservo bench loop`` does: the
simulated endoscope and the trained estimator, at 180° on the ``paper`` profile.
The trajectory is run closed loop with the given camera, estimator and compensator, with
every plant call (``step`` or ``simulate``) timed inside the loop. The runner's overhead
per tick (compensator, bookkeeping, scheduling) is what remains of the wall time after the
plant calls and the measured capture and estimate times are taken out. A bare
``plant.step`` loop over θ_d is timed too, for reference: the runner advances the plant a
segment at a time through ``simulate``, which avoids most of that per-step cost.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from endoservo.errors import check_int, check_range
from endoservo.plant.config import PlantConfig
from endoservo.plant.tsm import TendonSheathPlant

from .closed_loop import ClosedLoopConfig, run_closed_loop
from .trajectories import SineTrajectory, reference_sine

#: The plant profile and sheath bend (deg) :func:`run_vision_loop_benchmark` runs at.
LOOP_BENCH_PROFILE = "paper"
LOOP_BENCH_SHEATH_DEG = 180.0
#: Ticks of the untimed warm-up before a loop benchmark.
WARMUP_TICKS = 100
#: Accepted simulated durations of a loop benchmark (s).
DURATION_RANGE_S: tuple[float, float] = (0.01, 3600.0)


class _TimedPlant:
    """Forwards to a plant, accumulating the wall time of its ``step`` and ``simulate`` calls."""

    def __init__(self, plant: Any) -> None:
        self._plant = plant
        self.plant_s = 0.0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._plant, name)

    @property
    def n_joints(self) -> int:
        return self._plant.n_joints

    @property
    def dt_s(self) -> float:
        return self._plant.dt_s

    def reset(self) -> None:
        self._plant.reset()
        self.plant_s = 0.0

    def _timed(self, call: Any, theta_cmd_deg: Any) -> Any:
        t0 = time.perf_counter()
        out = call(theta_cmd_deg)
        self.plant_s += time.perf_counter() - t0
        return out

    def step(self, theta_cmd_deg: Any) -> Any:
        return self._timed(self._plant.step, theta_cmd_deg)

    def simulate(self, theta_cmd_deg: Any) -> Any:
        return self._timed(self._plant.simulate, theta_cmd_deg)


def run_loop_benchmark(
    plant: Any,
    camera: Any = None,
    estimator: Any = None,
    *,
    config: Any = None,
    duration_s: float = 2.0,
    trajectory: SineTrajectory | None = None,
) -> dict[str, float | int | str]:
    """Time one closed-loop trial.

    Parameters
    ----------
    plant
        Any plant of the :class:`~endoservo.plant.tsm.Plant` protocol.
    camera, estimator
        The vision pipeline (e.g. :class:`~endoservo.experiments.sensors.SimulatedCamera`
        and the trained estimator); required when ``config`` uses vision-pid.
    config
        A :class:`~endoservo.experiments.closed_loop.ClosedLoopConfig`; default vision-pid
        when a camera and an estimator are given, else ``none``.
    duration_s
        Simulated time (s): the first ``duration_s`` of the trajectory.
    trajectory
        Default: the reference sine.

    Returns
    -------
    dict
        ``realtime_factor`` (simulated / wall time), ``sim_s``, ``wall_s``, ``ticks``,
        ``frames``, ``plant_step_us`` (the plant's calls inside the loop, per tick),
        ``bare_plant_step_us`` (a bare loop over θ_d), ``loop_overhead_us`` (runner +
        compensator, per tick, without plant and vision), ``capture_ms_p50``, ``estimate_ms_p50``,
        ``estimate_ms_p99``, ``vision_ms_per_sim_s``, ``capture_ms_per_sim_s``,
        ``realtime_factor_without_capture`` and ``compensator``.

    Notes
    -----
    ``realtime_factor_without_capture`` is simulated time over the wall time less the
    captures: what the same loop would run at if frames cost nothing to make, as with a
    physical endoscope, whose frames arrive from its own hardware. It shows how much of
    the cost is the simulated camera rather than the estimator, plant and compensator.
    """
    dur = check_range("duration_s", duration_s, *DURATION_RANGE_S, " s")
    if config is None:
        name = "vision-pid" if camera is not None and estimator is not None else "none"
        config = ClosedLoopConfig(compensator=name)
    traj = trajectory or reference_sine(plant.n_joints)
    t_s, theta_d = traj.sample(plant.dt_s)
    steps = min(len(t_s), max(round(dur / plant.dt_s), 1))
    t_s, theta_d = t_s[:steps], theta_d[:steps]

    # untimed: the first calls of the plant's kernels, of the renderer and of the estimator
    # cost what a running loop does not (a bare step loop 96 µs cold against 61 warm)
    warm = theta_d[: min(steps, WARMUP_TICKS)]
    plant.reset()
    for cmd in warm:
        plant.step(cmd)
    plant.reset()
    plant.simulate(warm)
    renderer = getattr(camera, "renderer", None)  # not the camera itself: it keeps state
    if renderer is not None and estimator is not None:
        estimator.estimate(renderer.render(0.0, 0.0).image)
    plant.reset()
    step = plant.step
    t0 = time.perf_counter()
    for k in range(steps):
        step(theta_d[k])
    bare_s = time.perf_counter() - t0

    timed = _TimedPlant(plant)
    result = run_closed_loop(timed, (t_s, theta_d), config, camera=camera, estimator=estimator)
    capture_s = 1e-3 * float(np.sum(result.capture_ms))
    vision_s = capture_s + 1e-3 * float(np.sum(result.estimate_ms))
    sim_s = steps * plant.dt_s
    frames = int(result.capture_ticks.size)

    kept = ~result.dropped  # a lost frame took no capture or estimate (0 ms): left out

    def pct(values: np.ndarray, q: float) -> float:
        v = values[kept]
        return float(np.percentile(v, q)) if v.size else float("nan")

    return {
        "compensator": config.compensator,
        "realtime_factor": sim_s / result.wall_s,
        "sim_s": sim_s,
        "wall_s": result.wall_s,
        "ticks": steps,
        "frames": frames,
        "plant_step_us": 1e6 * timed.plant_s / steps,
        "bare_plant_step_us": 1e6 * bare_s / steps,
        "loop_overhead_us": 1e6 * (result.wall_s - timed.plant_s - vision_s) / steps,
        "capture_ms_p50": pct(result.capture_ms, 50.0),
        "estimate_ms_p50": pct(result.estimate_ms, 50.0),
        "estimate_ms_p99": pct(result.estimate_ms, 99.0),
        "vision_ms_per_sim_s": 1e3 * vision_s / sim_s,
        "capture_ms_per_sim_s": 1e3 * capture_s / sim_s,
        "realtime_factor_without_capture": sim_s / max(result.wall_s - capture_s, 1e-9),
    }


def run_plant_benchmark(config: PlantConfig | None = None, repeats: int = 200) -> dict[str, float]:
    """Time each simulated second of the reference sine (10 s from rest), repeated.

    ``repeats`` is the number of simulated seconds timed, rounded down to whole runs (at
    least one); ``samples`` in the result says how many were. A p99 needs about 100 of
    them to mean more than the maximum.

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
        "samples": len(sim_ms),
        "step_api_ms_per_sim_second": float(np.median(step_ms)),
        "mean_solver_iterations": stats["mean_iterations"],
        "fallback_fraction": stats["fallbacks"] / max(stats["steps"], 1.0),
    }


def run_vision_loop_benchmark(
    estimator: Any,
    config: Any = None,
    *,
    duration_s: float = 10.0,
    background: str = "colon",
) -> dict[str, float | int | str]:
    """:func:`run_loop_benchmark` with vision: the plant of :data:`LOOP_BENCH_PROFILE` at
    :data:`LOOP_BENCH_SHEATH_DEG`, filmed by the simulated endoscope (seed 0), estimated
    by ``estimator`` with the closed loop's torch threads (as in ``experiment`` and
    ``run``).

    Returns
    -------
    dict
        :func:`run_loop_benchmark`'s figures, plus ``torch_threads``.
    """
    import torch

    from endoservo.parallel import LOOP_TORCH_THREADS, torch_threads
    from endoservo.plant.profiles import load_profile
    from endoservo.scene import EndoscopeRenderer, SceneConfig

    from .sensors import SimulatedCamera

    config = config or ClosedLoopConfig(compensator="vision-pid")
    plant = TendonSheathPlant(load_profile(LOOP_BENCH_PROFILE).plant, LOOP_BENCH_SHEATH_DEG)
    renderer = EndoscopeRenderer(SceneConfig(), background=background, seed=0)
    try:
        with torch_threads(LOOP_TORCH_THREADS):
            camera = SimulatedCamera(
                renderer, plant, frame_period_s=config.vision_schedule().period_s
            )
            figures = run_loop_benchmark(
                plant, camera, estimator, config=config, duration_s=duration_s
            )
            figures["torch_threads"] = torch.get_num_threads()
    finally:
        renderer.close()
    return figures
