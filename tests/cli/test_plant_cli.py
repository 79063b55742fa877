"""The plant commands as a user runs them: output files, fixed JSON keys, clear errors."""

import dataclasses
import itertools
import json
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from endoservo.cli import app
from endoservo.errors import EndoservoError
from endoservo.plant.fit import PHYSICS_BOUNDS
from endoservo.plant.profiles import load_profile, save_profile
from endoservo.plant.tsm import TendonSheathPlant

ROW_KEYS = {"bend_deg", "joint", "hysteresis_size_deg", "rmse_deg"}
# The CSV holds angles to 1e-6 deg: a recording of a profile (stepped tick by tick),
# predicted by the same profile, differs only by that rounding (rmse about 3e-7 deg). One
# tick of misalignment costs 0.03 deg; predicting at 91° instead of 90°, 0.07 deg.
SAME_PROFILE_RMSE_DEG = 1e-5
# A fit started at the truth may only take steps that lower the cost, and at the truth the
# cost is that rounding alone: the fitted parameters moved by at most 1.1e-6 (relative).
FIT_AT_TRUTH_REL_TOL = 1e-4
runner = CliRunner()


def invoke(*args: str):
    result = runner.invoke(app, list(args), catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result


def test_sweep_json_rows(tmp_path):
    out = tmp_path / "sweep.json"
    invoke("plant", "sweep", "--bend-deg", "0", "--bend-deg", "135", "--json", str(out))
    rows = json.loads(out.read_text())
    assert [(r["bend_deg"], r["joint"]) for r in rows] == [(0, 1), (0, 2), (135, 1), (135, 2)]
    assert all(ROW_KEYS <= set(r) for r in rows)
    assert rows[2]["hysteresis_size_deg"] > rows[0]["hysteresis_size_deg"]


SAMPLE_TICKS = 25  # the bench logs every 25 ms; the plant steps every 1 ms


def stepped_measurement(bend: float, desired: np.ndarray, plant=None) -> np.ndarray:
    """What the bench would log: the plant stepped tick by tick from rest.

    Built without the code under test (``resample_command``, ``simulate_recording``,
    ``plant.simulate``): the command between two logged samples is their linear blend,
    written out by hand, and each logged output is the joint after the tick of its time.
    """
    cfg = dataclasses.replace(plant or load_profile("recorded").plant, n_joints=1)
    assert cfg.dt_s * SAMPLE_TICKS == pytest.approx(0.025)
    plant = TendonSheathPlant(cfg, bend)
    measured = [0.0]  # at rest at the first sample
    for prev, nxt in itertools.pairwise(desired):
        for k in range(1, SAMPLE_TICKS + 1):
            w = k / SAMPLE_TICKS
            reading = plant.step(np.array([(1.0 - w) * prev + w * nxt]))
        measured.append(float(reading.theta_deg[0]))
    return np.array(measured)


def bench_csv(tmp_path, bend: float, name: str, samples: int = 120) -> str:
    t = 0.025 * np.arange(1, samples + 1)
    desired = 45.0 * np.sin(2 * np.pi * 0.4 * t)
    measured = stepped_measurement(bend, desired)
    lines = ["t_s,desired_deg,desired_vel_deg_s,measured_deg"]
    for ti, d, m in zip(t, desired, measured, strict=True):
        lines += [f"{ti:.3f},{d:.6f},0,{m:.6f}"] * 3  # the bench logger's repeats
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def test_predict_reproduces_a_recording_of_the_same_profile(tmp_path):
    rec = bench_csv(tmp_path, 90.0, "bend_090.csv")
    out = tmp_path / "pred.json"
    invoke("plant", "predict", rec, "--profile", "recorded", "--bend-deg", "90", "--json", str(out))
    (row,) = json.loads(out.read_text())
    assert ROW_KEYS | {"recording"} <= set(row)
    assert row["recording"] == "bend_090.csv" and row["joint"] == 1
    assert row["rmse_deg"] < SAME_PROFILE_RMSE_DEG


def test_fit_writes_a_loadable_profile(tmp_path):
    recs = [bench_csv(tmp_path, b, f"b{b:.0f}.csv") for b in (0.0, 180.0)]
    prof, rows = tmp_path / "mine.json", tmp_path / "rows.json"
    invoke("plant", "fit", *recs, "--bend-deg", "0", "--bend-deg", "180", "--profile",
           "recorded", "--global-samples", "0", "--local-starts", "1", "--max-evaluations",
           "3", "--no-bouc-wen", "--out", str(prof), "--json", str(rows))  # fmt: skip
    fitted, truth = load_profile(prof).plant, load_profile("recorded").plant
    assert fitted.n_joints == 2
    data = json.loads(rows.read_text())
    assert {r["recording"] for r in data} == {"b0.csv", "b180.csv"}
    assert all(r["rmse_deg"] < SAME_PROFILE_RMSE_DEG for r in data)  # started at the truth
    # It stays at the truth; everything it does not fit is copied from the base profile.
    for name in PHYSICS_BOUNDS:
        assert getattr(fitted.tendon, name) == pytest.approx(
            getattr(truth.tendon, name), rel=FIT_AT_TRUTH_REL_TOL
        ), name
    at_truth = {name: getattr(truth.tendon, name) for name in PHYSICS_BOUNDS}
    unfitted = dataclasses.replace(fitted.tendon, **at_truth)
    assert dataclasses.replace(fitted, tendon=unfitted) == truth


def test_fit_from_a_wrong_start_saves_the_profile_it_fitted(tmp_path):
    # Started away from the truth, the fit must move, and the file it writes must be the
    # fitted profile: predicting with it reproduces the fit's own RMSE, and the base's is
    # worse (saving the base, or a fit of other recordings, fails here).
    recs = [bench_csv(tmp_path, b, f"b{b:.0f}.csv") for b in (0.0, 180.0)]
    truth = load_profile("recorded")
    tendon = dataclasses.replace(
        truth.plant.tendon, friction_coefficient=1.3 * truth.plant.tendon.friction_coefficient
    )
    base_path = save_profile(
        tmp_path / "base.json",
        dataclasses.replace(
            truth, name="base", plant=dataclasses.replace(truth.plant, tendon=tendon)
        ),
    )
    prof, rows = tmp_path / "mine.json", tmp_path / "rows.json"
    invoke("plant", "fit", *recs, "--bend-deg", "0", "--bend-deg", "180", "--profile",
           str(base_path), "--global-samples", "0", "--local-starts", "1",
           "--max-evaluations", "15", "--no-bouc-wen", "--out", str(prof), "--json",
           str(rows))  # fmt: skip
    fitted = {r["recording"]: r["rmse_deg"] for r in json.loads(rows.read_text())}

    def predicted(profile_path) -> dict[str, float]:
        out = tmp_path / "pred.json"
        invoke("plant", "predict", *recs, "--bend-deg", "0", "--bend-deg", "180",
               "--profile", str(profile_path), "--json", str(out))  # fmt: skip
        return {r["recording"]: r["rmse_deg"] for r in json.loads(out.read_text())}

    assert predicted(prof) == pytest.approx(fitted, rel=1e-9)
    at_base = predicted(base_path)
    assert all(fitted[name] < 0.5 * at_base[name] for name in fitted), (fitted, at_base)
    mu = load_profile(prof).plant.tendon.friction_coefficient
    mu_true = truth.plant.tendon.friction_coefficient
    assert abs(mu - mu_true) < 0.5 * abs(tendon.friction_coefficient - mu_true)
    # The rows' hysteresis sizes, computed by hand on a recording of three periods: the
    # model's from the base profile's own response, the measured one from the recording,
    # both without the first 2.5 s period.
    out = tmp_path / "pred.json"
    longer = bench_csv(tmp_path, 180.0, "long.csv", samples=300)
    invoke("plant", "predict", longer, "--bend-deg", "180", "--profile", str(base_path),
           "--json", str(out))  # fmt: skip
    (row,) = json.loads(out.read_text())
    t = 0.025 * np.arange(1, 301)
    desired = 45.0 * np.sin(2 * np.pi * 0.4 * t)
    later = t - t[0] > 2.5

    def size(actual):
        e = (desired - actual)[later]
        return e.max() - e.min()

    base_response = stepped_measurement(180.0, desired, load_profile(base_path).plant)
    assert row["hysteresis_size_deg"] == pytest.approx(size(base_response), abs=1e-4)
    assert row["measured_hysteresis_size_deg"] == pytest.approx(
        size(stepped_measurement(180.0, desired)), abs=1e-4
    )
    assert abs(row["hysteresis_size_deg"] - row["measured_hysteresis_size_deg"]) > 1.0


def test_loop_writes_one_plot_per_bend(tmp_path):
    invoke("plant", "loop", "--bend-deg", "0", "--bend-deg", "270", "--bend-deg", "90.5",
           "--out", str(tmp_path))  # fmt: skip
    assert sorted(p.name for p in tmp_path.glob("*.png")) == [
        "loop_bend_000.png",
        "loop_bend_090.5.png",
        "loop_bend_270.png",
    ]


def test_fit_refuses_an_output_directory_before_fitting(tmp_path):
    rec = bench_csv(tmp_path, 0.0, "b0.csv")
    (tmp_path / "out").mkdir()
    with pytest.raises(EndoservoError, match=r"--out=.*out is a directory; valid: a file path"):
        runner.invoke(app, ["plant", "fit", rec, "--bend-deg", "0", "--out", str(tmp_path / "out"),
                            "--no-bouc-wen"], catch_exceptions=False)  # fmt: skip


def plain_csv(tmp_path, name: str = "rec.csv") -> str:
    """A valid recording, cheap to write (no simulation)."""
    rows = "".join(f"{0.025 * i:.3f},{10.0 * np.sin(i / 5):.4f},0\n" for i in range(40))
    path = tmp_path / name
    path.write_text("t_s,desired_deg,measured_deg\n" + rows)
    return str(path)


def test_fit_refuses_two_recordings_of_one_file_name(tmp_path):
    """a/bend.csv and b/bend.csv overwrote each other's entries in the saved profile."""
    recs = []
    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        recs.append(plain_csv(tmp_path / sub, "bend.csv"))
    with pytest.raises(EndoservoError, match=r"share the file name\(s\) \['bend.csv'\]"):
        runner.invoke(app, ["plant", "fit", *recs, "--bend-deg", "0", "--bend-deg", "90",
                            "--out", str(tmp_path / "p.json")], catch_exceptions=False)  # fmt: skip
    assert not (tmp_path / "p.json").exists()


def test_loop_checks_every_bend_before_the_first_plot(tmp_path):
    with pytest.raises(EndoservoError, match=r"--bend-deg=800\.0 deg is out of range"):
        runner.invoke(app, ["plant", "loop", "--bend-deg", "0", "--bend-deg", "90", "--bend-deg",
                            "800", "--out", str(tmp_path / "plots")],
                      catch_exceptions=False)  # fmt: skip
    assert not list(tmp_path.rglob("*.png"))


def test_loop_loads_every_recording_before_the_first_plot(tmp_path):
    good = plain_csv(tmp_path)
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,desired_deg,measured_deg\n0,1,1\n")
    with pytest.raises(EndoservoError, match=r"'bad\.csv' has 1 distinct samples"):
        runner.invoke(app, ["plant", "loop", "--bend-deg", "0", "--bend-deg", "90", "--recording",
                            good, "--recording", str(bad), "--out", str(tmp_path / "plots")],
                      catch_exceptions=False)  # fmt: skip
    assert not list(tmp_path.rglob("*.png"))


@pytest.mark.parametrize("command", ["sweep", "predict", "fit"])
def test_every_bend_is_checked_under_its_option_name(tmp_path, command):
    recs = [plain_csv(tmp_path, "a.csv"), plain_csv(tmp_path, "b.csv")]
    args = {"sweep": [], "predict": recs, "fit": [*recs, "--out", str(tmp_path / "p.json")]}
    with pytest.raises(EndoservoError, match=r"^--bend-deg=800\.0 deg is out of range"):
        runner.invoke(app, ["plant", command, *args[command], "--bend-deg", "0", "--bend-deg",
                            "800"], catch_exceptions=False)  # fmt: skip
    assert not (tmp_path / "p.json").exists()


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["predict", "{rec}", "--bend-deg", "90", "--json", "{rec}"],
         r"--json='.*rec\.csv' is the recording '.*rec\.csv': writing it would overwrite"),
        (["fit", "{rec}", "--bend-deg", "90", "--out", "{rec}"],
         r"--out='.*rec\.csv' is the recording"),
        (["fit", "{rec}", "--bend-deg", "90", "--out", "{dir}/./rec.csv"],
         r"--out='.*rec\.csv' is the recording"),
        (["fit", "{rec}", "--bend-deg", "90", "--out", "{dir}/p.json", "--json", "{dir}/p.json"],
         r"--json='.*p\.json' is the --out '.*p\.json'"),
        (["predict", "{rec}", "--bend-deg", "90", "--profile", "{dir}/p.json", "--json",
          "{dir}/p.json"], r"--json='.*p\.json' is the --profile"),
        (["sweep", "--profile", "{dir}/p.json", "--json", "{dir}/p.json"],
         r"--json='.*p\.json' is the --profile"),
        (["loop", "--bend-deg", "0", "--recording", "{dir}/loop_bend_000.png", "--out", "{dir}"],
         r"the plot loop_bend_000\.png in --out='.*loop_bend_000\.png' is the recording"),
    ],
)  # fmt: skip
def test_an_output_that_is_an_input_is_refused_before_any_work(tmp_path, args, match):
    rec = plain_csv(tmp_path)
    plain_csv(tmp_path, "loop_bend_000.png")  # a recording with a plot's name
    save_profile(tmp_path / "p.json", load_profile("paper"))
    before = {p: p.read_bytes() for p in tmp_path.iterdir()}
    argv = [a.format(rec=rec, dir=tmp_path) for a in args]
    with pytest.raises(EndoservoError, match=match):
        runner.invoke(app, ["plant", *argv], catch_exceptions=False)
    assert {p: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_fit_sizes_are_checked_under_their_option_names(tmp_path):
    rec = plain_csv(tmp_path)
    with pytest.raises(EndoservoError, match=r"--global-samples=100000000000 is out of range"):
        runner.invoke(app, ["plant", "fit", rec, "--bend-deg", "0", "--global-samples",
                            "100000000000", "--out", str(tmp_path / "p.json")],
                      catch_exceptions=False)  # fmt: skip


def test_bench_plant_json_keys(tmp_path):
    out = tmp_path / "b.json"
    invoke("bench", "plant", "--repeats", "3", "--json", str(out))
    figures = json.loads(out.read_text())
    assert figures["ms_per_sim_second"] > 0
    assert figures["sim_seconds_per_wall_second"] == pytest.approx(
        1e3 / figures["ms_per_sim_second"]
    )
    for prefix in ("", "paper_"):
        assert figures[f"{prefix}ms_per_sim_second_p99"] >= figures[f"{prefix}ms_per_sim_second"]
        assert figures[f"{prefix}sustained_ms_per_sim_second"] > 0
        assert 0.0 <= figures[f"{prefix}fallback_fraction"] < 0.5


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["plant", "sweep", "--profile", "nope"], "profile='nope' is unknown"),
        (["plant", "sweep", "--bend-deg", "-20"], "--bend-deg=-20.0 deg is out of range"),
    ],
)
def test_user_errors_are_one_line_not_tracebacks(args, match):
    proc = subprocess.run(
        [sys.executable, "-m", "endoservo", *args], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert match in proc.stderr.replace("\n", " ")
    assert "Traceback" not in proc.stderr


def test_narrow_tables_fold_long_column_names_instead_of_cutting_them():
    from rich.console import Console

    from endoservo.cli._common import rows_table

    columns = ["joint", "hysteresis_size_deg", "rmse_deg", "estimation_rmse_deg"]
    rows = [{"joint": 1, "hysteresis_size_deg": 26.5412, "rmse_deg": 10.46}]
    console = Console(width=48, record=True)
    console.print(rows_table("t", rows, columns))
    text = console.export_text()
    assert "…" not in text
    assert "26.54" in text and "10.46" in text
    # every header is complete once its folded pieces are joined
    header = [line for line in text.splitlines() if line.startswith("┃")]
    cells = [[c.strip() for c in line.strip("┃").split("┃")] for line in header]
    joined = ["".join(parts) for parts in zip(*cells, strict=True)]
    assert joined == columns


def test_time_series_csv_keeps_every_tick_of_a_long_trial(tmp_path):
    """Angles are written to 5 significant digits, time to the microsecond: past 100 s,
    5 digits would write 100.001 and 100.004 s both as 100."""
    from endoservo.experiments.rundir import write_timeseries_csv

    t = 100.0 + 0.001 * np.arange(1, 6)
    path = tmp_path / "ts.csv"
    write_timeseries_csv(path, {"t_s": t, "theta1_deg": np.full(5, 12.3456789)}, every=1)
    data = np.genfromtxt(path, delimiter=",", names=True)
    np.testing.assert_allclose(data["t_s"], t, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(data["theta1_deg"], 12.346)


@pytest.mark.parametrize(("seconds", "offset_deg"), [(3.0, 0.0), (12.5, 10.0)])
def test_the_first_period_is_found_exactly_even_in_a_short_recording(seconds, offset_deg):
    """The evaluated window starts one period of the desired sine after the first sample.
    Over 1.2 periods the FFT's coarse bins put the period at 3.0 s instead of 2.5 s (and
    the window then held nothing, so every sample was used); the crossings give it."""
    from endoservo.plant.recordings import Recording, desired_period_s, evaluated_mask

    t = 0.025 * np.arange(1, int(seconds / 0.025) + 1)
    desired = offset_deg + 45.0 * np.sin(2 * np.pi * 0.4 * (t - t[0]) + 0.3)
    rec = Recording(name="r.csv", t_s=t, desired_deg=desired, measured_deg=desired)
    assert desired_period_s(rec) == pytest.approx(2.5, abs=1e-3)
    np.testing.assert_array_equal(evaluated_mask(rec), t - t[0] > desired_period_s(rec))
    assert evaluated_mask(rec).sum() < len(t)
