"""The closed-loop benchmark runs with any camera + estimator and reports its figures."""

from __future__ import annotations

import math
import time

import pytest
from closed_loop_doubles import BlankCamera, OracleEstimator

from endoservo.errors import EndoservoError
from endoservo.experiments.bench import run_loop_benchmark
from endoservo.plant.profiles import load_profile
from endoservo.plant.tsm import TendonSheathPlant


def test_loop_benchmark_with_an_oracle_reports_realtime_factor_and_overhead():
    plant = TendonSheathPlant(load_profile("paper").plant, 180.0)
    out = run_loop_benchmark(plant, BlankCamera(), OracleEstimator(plant, 2.0), duration_s=0.5)
    assert out["compensator"] == "vision-pid"
    assert out["ticks"] == 500 and out["frames"] == 16
    assert out["realtime_factor"] > 0 and math.isfinite(out["loop_overhead_us"])
    assert out["plant_step_us"] > 0
    print({k: round(v, 3) if isinstance(v, float) else v for k, v in out.items()})


class SlowCamera(BlankCamera):
    """A blank camera that takes at least ``delay_s`` per frame (a costly renderer)."""

    def __init__(self, delay_s: float) -> None:
        super().__init__()
        self.delay_s = delay_s

    def capture(self, frame_index: int):
        time.sleep(self.delay_s)
        return super().capture(frame_index)


def test_realtime_factor_without_capture_takes_out_exactly_the_capture_time():
    plant = TendonSheathPlant(load_profile("paper").plant, 180.0)
    delay_s = 0.02
    out = run_loop_benchmark(
        plant, SlowCamera(delay_s), OracleEstimator(plant, 2.0), duration_s=0.5
    )
    sim_s, wall_s, frames = out["sim_s"], out["wall_s"], out["frames"]
    capture_s = 1e-3 * out["capture_ms_per_sim_s"] * sim_s
    # Every frame slept, and all of that is counted as capture...
    assert capture_s >= frames * delay_s
    assert out["capture_ms_p50"] >= 1e3 * delay_s
    # ...and taken out of the wall time, and nothing else is.
    assert sim_s / out["realtime_factor_without_capture"] == pytest.approx(wall_s - capture_s)
    assert out["realtime_factor_without_capture"] > out["realtime_factor"]
    assert sim_s / out["realtime_factor"] == pytest.approx(wall_s)


def test_lost_frames_are_not_counted_as_zero_millisecond_captures():
    """Dropped frames took no capture or estimate; with 60 % of them the medians read 0."""
    from endoservo.experiments.closed_loop import ClosedLoopConfig

    plant = TendonSheathPlant(load_profile("paper").plant, 180.0)
    cfg = ClosedLoopConfig(frame_drop_probability=0.6, seed=1)
    out = run_loop_benchmark(
        plant, SlowCamera(0.005), OracleEstimator(plant, 2.0), config=cfg, duration_s=0.5
    )
    assert out["capture_ms_p50"] >= 5.0


def test_the_warm_up_renders_and_estimates_outside_the_timed_loop():
    """The untimed warm-up uses the camera's renderer, never the camera: its frames (and
    their frame-to-frame motion blur) are the timed loop's alone."""
    from closed_loop_doubles import RecordingRenderer

    class RenderingCamera(BlankCamera):
        def __init__(self) -> None:
            super().__init__()
            self.renderer = RecordingRenderer()

    plant = TendonSheathPlant(load_profile("paper").plant, 180.0)
    camera = RenderingCamera()
    out = run_loop_benchmark(plant, camera, OracleEstimator(plant, 2.0), duration_s=0.5)
    assert camera.renderer.calls == [(0.0, 0.0, 0.0, 0.0, 0)]  # the warm-up's one frame
    assert camera.frames == list(range(16)) and out["frames"] == 16  # frames 0-15, no more


def test_plant_benchmark_reports_consistent_figures():
    from endoservo.experiments.bench import run_plant_benchmark

    out = run_plant_benchmark(load_profile("paper").plant, repeats=2)
    assert out["samples"] == 10  # one whole 10 s run, however few seconds were asked for
    assert run_plant_benchmark(load_profile("paper").plant, repeats=25)["samples"] == 20
    assert out["sim_seconds_per_wall_second"] == pytest.approx(1e3 / out["ms_per_sim_second"])
    assert 0.0 < out["ms_per_sim_second"] <= out["ms_per_sim_second_p99"]
    assert out["mean_solver_iterations"] >= 1.0
    assert 0.0 <= out["fallback_fraction"] <= 1.0
    with pytest.raises(EndoservoError, match="repeats"):
        run_plant_benchmark(repeats=0)
