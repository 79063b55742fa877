"""``fit_profile``: ``plant fit``'s identification, packaged as a plant profile."""

from __future__ import annotations

import numpy as np
import pytest

from endoservo.errors import EndoservoError
from endoservo.experiments.plant_sweep import fit_profile
from endoservo.plant.profiles import load_profile
from endoservo.plant.recordings import load_recording


def _recording(directory, name: str, gain: float):
    """A short recording (1 s at 40 Hz) whose output lags its desired signal."""
    t = 0.025 * np.arange(40)
    desired = 20.0 * np.sin(2 * np.pi * 0.5 * t)
    measured = gain * 20.0 * np.sin(2 * np.pi * 0.5 * t - 0.3)
    data = np.column_stack([t, desired, measured])
    rows = "".join(f"{a:.3f},{b:.4f},{c:.4f}\n" for a, b, c in data)
    directory.mkdir(exist_ok=True)
    path = directory / name
    path.write_text("t_s,desired_deg,measured_deg\n" + rows)
    return load_recording(path)


def test_the_profile_records_every_fit_under_its_recording(tmp_path):
    recs = [_recording(tmp_path, "bend_000.csv", 0.8), _recording(tmp_path, "bend_090.csv", 0.6)]
    base = load_profile("paper").plant
    calls = []
    profile, rows = fit_profile(
        recs, [0.0, 90.0], base, name="mine", global_samples=0, local_starts=1,
        max_evaluations=2, progress=lambda n, best: calls.append(n),
    )  # fmt: skip
    assert profile.name == "mine" and "bend_000.csv, bend_090.csv" in profile.description
    fit = profile.fit
    assert fit["recordings"] == [{"name": "bend_000.csv", "bend_deg": 0.0},
                                 {"name": "bend_090.csv", "bend_deg": 90.0}]  # fmt: skip
    assert set(fit["rmse_deg"]) == {"bend_000.csv", "bend_090.csv"}
    assert fit["evaluations"] >= 1 and calls
    assert [(r["recording"], r["model"]) for r in rows] == [
        ("bend_000.csv", "physics"), ("bend_090.csv", "physics"),
        ("bend_000.csv", "bouc-wen"), ("bend_090.csv", "bouc-wen"),
    ]  # fmt: skip
    for row in rows[:2]:  # the rows report the profile's own fit
        assert row["rmse_deg"] == fit["rmse_deg"][row["recording"]]
    bw = fit["bouc_wen_per_recording"]
    assert [bw[n]["bend_deg"] for n in ("bend_000.csv", "bend_090.csv")] == [0.0, 90.0]
    assert profile.plant.motor == base.motor  # not identified: kept from the base

    without, rows = fit_profile(
        recs, [0.0, 90.0], base, name="m", bouc_wen=False, global_samples=0, local_starts=1,
        max_evaluations=1,
    )  # fmt: skip
    assert without.fit["bouc_wen_per_recording"] == {}
    assert [r["model"] for r in rows] == ["physics", "physics"]


def test_recordings_that_share_a_file_name_are_refused(tmp_path):
    recs = [_recording(tmp_path / d, "bend.csv", 0.8) for d in ("a", "b")]

    def simulated(n: int, best: float) -> None:
        raise AssertionError("refused only after simulating")

    with pytest.raises(EndoservoError, match=r"share the file name\(s\) \['bend.csv'\]"):
        fit_profile(
            recs, [0.0, 90.0], load_profile("paper").plant, name="x", global_samples=0,
            local_starts=1, max_evaluations=1, progress=simulated,
        )  # fmt: skip
