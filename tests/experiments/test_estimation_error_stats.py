"""``scripts/estimation_error_stats.py``: its statistics on hand-computed sequences, and
its reading of an experiment's time series (estimates at their capture ticks only)."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from endoservo.experiments.rundir import write_timeseries_csv

_PATH = Path(__file__).resolve().parents[2] / "scripts" / "estimation_error_stats.py"
_spec = importlib.util.spec_from_file_location("estimation_error_stats", _PATH)
assert _spec is not None and _spec.loader is not None
stats_mod = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(stats_mod)


def test_alternating_errors_closed_form() -> None:
    e = np.array([1.0, -1.0] * 50)
    s = stats_mod.error_stats(e)
    assert s["frames"] == 100
    assert s["rmse"] == pytest.approx(1.0)
    assert s["robust_sigma"] == pytest.approx(1.4826)  # median 0, |e| = 1 everywhere
    assert s["p99_abs"] == pytest.approx(1.0)
    assert s["over_3deg"] == 0.0
    assert s["lag1"] == pytest.approx(-1.0)


def test_one_burst_moves_the_tail_not_the_robust_spread() -> None:
    rng = np.random.default_rng(0)
    e = rng.normal(0.0, 1.0, 2000)
    calm = stats_mod.error_stats(e)
    e[500:600] += 6.0  # 5 % of the frames, consecutive
    burst = stats_mod.error_stats(e)
    assert calm["robust_sigma"] == pytest.approx(1.0, abs=0.06)
    assert burst["robust_sigma"] < 1.15 * calm["robust_sigma"]
    assert burst["rmse"] > 1.5 * calm["rmse"]
    assert burst["over_3deg"] == pytest.approx(calm["over_3deg"] + 0.05, abs=0.01)
    assert abs(calm["lag1"]) < 0.1 < 0.5 < burst["lag1"]


def test_too_few_frames_is_refused() -> None:
    with pytest.raises(ValueError, match="at least 3"):
        stats_mod.error_stats(np.zeros(2))


def test_reads_estimates_at_their_capture_ticks(tmp_path: Path) -> None:
    t = np.arange(1, 1001) * 1e-3
    true = 10.0 * np.sin(2 * math.pi * t)
    hat = np.full(t.size, np.nan)
    captures = np.arange(0, 1000, 33)
    offsets = np.where(np.arange(captures.size) % 2 == 0, 0.5, -0.5)
    hat[captures] = true[captures] + offsets
    cols = {"t_s": t}
    for j in (1, 2):
        cols.update({f"theta{j}_deg": true, f"theta{j}_hat_deg": hat})
    path = tmp_path / "timeseries_vision-pid_000.csv"
    write_timeseries_csv(path, cols, every=1)
    e = stats_mod.frame_errors(path, 2, skip_s=0.2)
    keep = t[captures] >= 0.2
    # the CSV keeps 5 significant digits: 1e-3 deg at 10 deg, twice (estimate and truth)
    np.testing.assert_allclose(e, offsets[keep], atol=1e-3)
    assert stats_mod.error_stats(e)["lag1"] == pytest.approx(-1.0, abs=1e-3)
