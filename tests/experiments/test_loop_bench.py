"""The closed-loop benchmark runs with any camera + estimator and reports its figures."""

from __future__ import annotations

import math

from closed_loop_doubles import BlankCamera, OracleEstimator

from endoservo.control.bench import run_loop_benchmark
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
