"""The pose commands on the quick preset, as a user runs them (one model per test session)."""

import json
import pathlib

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from endoservo.cli import app
from endoservo.errors import EndoservoError
from endoservo.experiments.master import DISCARD_S
from endoservo.experiments.trajectories import SineTrajectory
from endoservo.parallel import LOOP_TORCH_THREADS
from endoservo.scene import EndoscopeRenderer, SceneConfig

runner = CliRunner()


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    root = tmp_path_factory.mktemp("cache")
    mp = pytest.MonkeyPatch()
    mp.setenv("ENDOSERVO_CACHE", str(root))
    yield root
    mp.undo()


def invoke(*args: str) -> str:
    """Run the CLI; return its output with Rich's line wrapping undone."""
    result = runner.invoke(app, list(args), catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return " ".join(result.output.split())


def frame_file(tmp_path, name="f.png", theta=(20.0, -10.0)):
    img = EndoscopeRenderer(SceneConfig(), background="colon", seed=3).render(*theta).image
    path = tmp_path / name
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return path


def test_dataset_build_is_cached(cache):
    first = invoke("dataset", "build", "--preset", "quick")
    second = invoke("dataset", "build", "--preset", "quick")
    assert "X^b (66, 32, 32)" in first and "X^r (66, 32, 32)" in first
    assert len(list((cache / "databases").iterdir())) == 1
    assert "X^b (66, 32, 32)" in second


def test_estimate_json_rows(cache, tmp_path):
    img = frame_file(tmp_path)
    out = tmp_path / "est.json"
    result = invoke("estimate", "--preset", "quick", str(img), "--json", str(out))
    assert "model:" in result
    (row,) = json.loads(out.read_text())
    assert set(row) == {"image", "theta1_deg", "theta2_deg", "confidence", "ms", "distances",
                        "distance_ratios"}  # fmt: skip
    assert row["ms"] > 0
    # The PNG is lossless: the command estimates exactly what the estimator gives in
    # process on the rendered frame.
    from endoservo.experiments.presets import ensure_model, get_preset

    est, _, _ = ensure_model(get_preset("quick"), jobs=1)
    rgb = EndoscopeRenderer(SceneConfig(), background="colon", seed=3).render(20.0, -10.0).image
    want = est.estimate(rgb)
    got = (row["theta1_deg"], row["theta2_deg"], row["confidence"])
    assert got == (want.theta1_deg, want.theta2_deg, want.confidence)
    assert want.confidence > 0.0
    assert row["distances"] == list(want.distances)
    assert row["distance_ratios"] == list(want.distance_ratios)  # the model knows its scale


def test_a_model_saved_without_reference_distances_is_named_and_gives_no_ratios(cache, tmp_path):
    import shutil

    from endoservo.experiments.presets import ensure_model, get_preset

    _, directory, _ = ensure_model(get_preset("quick"), jobs=1)
    old = tmp_path / "old-model"
    shutil.copytree(directory, old)
    record = json.loads((old / "estimator.json").read_text())
    del record["reference_distances"]  # as saved before the key existed
    (old / "estimator.json").write_text(json.dumps(record))
    out = tmp_path / "est.json"
    text = invoke("estimate", "--model", str(old), str(frame_file(tmp_path)), "--json", str(out))
    assert "records no reference_distances" in text and "fixed σ" in text
    (row,) = json.loads(out.read_text())
    assert row["distance_ratios"] is None and len(row["distances"]) == 2


def test_estimate_no_subgrid_returns_grid_angles(cache, tmp_path):
    """--no-subgrid gives the nearest render's grid angles; the default refines them by at
    most half a step (the quick grid's step is 10°)."""
    from endoservo.experiments.presets import get_preset

    db = get_preset("quick").database
    grids = {"theta1_deg": db.theta1_grid.tolist(), "theta2_deg": db.theta2_grid.tolist()}
    imgs = [frame_file(tmp_path, f"f{i}.png", theta) for i, theta in
            enumerate([(13.0, -23.0), (27.0, 8.0), (41.0, 34.0)])]  # fmt: skip
    rows = {}
    for flag in ("--subgrid", "--no-subgrid"):
        out = tmp_path / f"{flag}.json"
        invoke("estimate", "--preset", "quick", flag, *map(str, imgs), "--json", str(out))
        rows[flag] = json.loads(out.read_text())
    moved = 0
    for fine, grid in zip(rows["--subgrid"], rows["--no-subgrid"], strict=True):
        for key in ("theta1_deg", "theta2_deg"):
            assert grid[key] in grids[key]
            assert abs(fine[key] - grid[key]) <= db.step_deg / 2
            moved += fine[key] != grid[key]
        assert fine["confidence"] == grid["confidence"]
    assert moved > 0


def test_evaluate_pose_rows_and_figures(cache, tmp_path):
    out = tmp_path / "json.json"
    invoke(
        "evaluate",
        "pose",
        "--preset",
        "quick",
        "--background",
        "colon",
        "--out",
        str(tmp_path),
        "--json",
        str(out),
    )
    rows = json.loads(out.read_text())
    cases = {(r["case"], r["background"], r["joint"]) for r in rows}
    assert {("training", "all", 1), ("sine", "colon", 2), ("teleop", "colon", 1)} <= cases
    assert all(set(r) >= {"case", "background", "joint", "rmse_deg"} for r in rows)
    assert (tmp_path / "fig7_colon.png").is_file() and (tmp_path / "strip_colon.png").is_file()
    # A constant guess at the centre of the sine has an RMSE of amplitude/√2 (19.4° for
    # θ1, 35.4° for θ2). Even the tiny quick model (about 5° and 12° here) is under half
    # of that on both joints.
    sine = SineTrajectory()
    for joint, amplitude in zip((1, 2), sine.amplitude_deg, strict=True):
        row = next(r for r in rows if r["case"] == "sine" and r["joint"] == joint)
        assert row["rmse_deg"] < 0.5 * amplitude / np.sqrt(2)


def test_evaluate_segmentation_user_background(cache, tmp_path):
    bg = tmp_path / "bg.png"
    cv2.imwrite(str(bg), np.full((120, 160, 3), (60, 80, 170), np.uint8))
    out = tmp_path / "seg.json"
    invoke(
        "evaluate",
        "segmentation",
        "--preset",
        "quick",
        "--background",
        "colon",
        "--background",
        str(bg),
        "--json",
        str(out),
    )
    rows = json.loads(out.read_text())
    assert [r["background"] for r in rows] == ["colon", "bg.png"]
    assert all(0.0 <= r["iou_p10"] <= r["iou_mean"] <= 1.0 for r in rows)
    assert rows[0]["iou_mean"] > 0.8


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (b"not an image at all", "is not a readable image file"),
        (None, "has 1 channel"),
        ("dir", "is a directory"),
        ("tiny", r"is 8x6 px; valid: at least 64 px on each side"),  # gave an answer
    ],
)
def test_estimate_bad_images(cache, tmp_path, content, match):
    path = tmp_path / "bad.png"
    if content is None:
        cv2.imwrite(str(path), np.zeros((20, 20), np.uint8))
    elif content == "tiny":
        cv2.imwrite(str(path), np.full((6, 8, 3), 90, np.uint8))
    elif content == "dir":
        path.mkdir()
    else:
        path.write_bytes(content)
    with pytest.raises(EndoservoError, match=match):
        runner.invoke(app, ["estimate", "--preset", "quick", str(path)], catch_exceptions=False)


def test_estimate_reads_an_rgba_png_as_its_colour(cache, tmp_path):
    rgb_path = frame_file(tmp_path)
    bgra = cv2.cvtColor(cv2.imread(str(rgb_path)), cv2.COLOR_BGR2BGRA)
    bgra[..., 3] = np.arange(bgra.shape[1], dtype=np.uint8)[None, :]  # any alpha at all
    rgba_path = tmp_path / "rgba.png"
    cv2.imwrite(str(rgba_path), bgra)
    assert cv2.imread(str(rgba_path), cv2.IMREAD_UNCHANGED).shape[2] == 4
    rows = []
    for path in (rgb_path, rgba_path):
        out = tmp_path / f"{path.stem}.json"
        invoke("estimate", "--preset", "quick", str(path), "--json", str(out))
        (row,) = json.loads(out.read_text())
        rows.append((row["theta1_deg"], row["theta2_deg"], row["confidence"]))
    assert rows[0] == rows[1]


def test_missing_or_corrupt_model_dir(cache, tmp_path):
    img = frame_file(tmp_path)
    with pytest.raises(EndoservoError, match=r"none does not exist"):
        runner.invoke(
            app, ["estimate", "--model", str(tmp_path / "none"), str(img)], catch_exceptions=False
        )
    bad = tmp_path / "corrupt"
    bad.mkdir()
    (bad / "estimator.json").write_text("{broken")
    with pytest.raises(EndoservoError, match=r"estimator\.json is corrupted: .*not valid JSON"):
        runner.invoke(app, ["estimate", "--model", str(bad), str(img)], catch_exceptions=False)


def test_run_quick_writes_the_documented_results_and_reuses_them(cache, tmp_path):
    from endoservo.experiments.closed_loop import ClosedLoopConfig, load_loop_config
    from endoservo.experiments.rundir import source_hash

    out = tmp_path / "run"
    invoke("run", "--preset", "quick", "--out", str(out))
    results = json.loads((out / "results.json").read_text())
    row_keys = {"sheath_deg", "compensator", "joint", "hysteresis_size_deg", "rmse_deg"}
    assert all(row_keys <= set(r) for r in results["table2"])
    cells = {(r["sheath_deg"], r["compensator"], r["joint"]) for r in results["table2"]}
    assert len(cells) == 2 * 7 * 2  # quick: 2 bends × 7 compensators × 2 joints
    assert set(results["latency_ms"]) == {"p50", "p99"} and results["pose"]
    assert results["cached"] is False
    limits = {"vision-pid": 15.0, "encoder-pid-30hz": 15.0, "encoder-pid-1khz": 25.0,
              "vision-pid-ff": 40.0, "vision-observer-pid": 40.0}  # fmt: skip
    for r in results["table2"]:  # the safety claim, over a whole run
        if r["compensator"] in limits:
            assert r["max_abs_correction_deg"] <= limits[r["compensator"]] + 1e-9
    red = results["rmse_reduction"]
    reductions = {(r["compensator"], r["sheath_deg"], r["joint"]) for r in red}
    vision = ("vision-pid", "vision-pid-ff", "vision-observer-pid")
    assert reductions == {(c, b, j) for c in vision for b in (0.0, 180.0) for j in (1, 2)}
    series = sorted(out.glob("timeseries_*.csv"))
    assert len(series) == 2 * 7
    for path in series:
        data = np.genfromtxt(path, delimiter=",", names=True)
        assert np.isfinite(data["theta1_c_deg"]).all() and np.isfinite(data["theta2_c_deg"]).all()
    assert json.loads((out / "config.json").read_text())["source"] == source_hash()
    # what a second machine compares: the trained weights, and the kernels that ran
    record = json.loads((pathlib.Path(results["model"]) / "estimator.json").read_text())
    assert results["model_sha256"] == {
        **dict(zip(record["nets"], record["nets_sha256"], strict=True)),
        "features": record["features_sha256"],
    }
    import torch

    numerics = results["numerics"]
    assert numerics["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert numerics["torch"] == torch.__version__
    # the saved config is a loop config: feeding it back gives the loop that ran
    assert load_loop_config(out / "config.json") == ClosedLoopConfig()
    assert (out / "report.md").is_file() and (out / "fig8.png").is_file()
    # an earlier run in --out (of a version whose config had no "source"), with a time
    # series this run does not write: the run replaces it all, through a symbolic link
    earlier = tmp_path / "again"
    earlier.mkdir()
    (earlier / "config.json").write_text(json.dumps({"version": "0", "preset": {}, "loop": {}}))
    (earlier / "timeseries_none_270.csv").write_text("stale")
    link = tmp_path / "latest"
    link.symlink_to(earlier, target_is_directory=True)
    again = invoke("run", "--preset", "quick", "--out", str(link))
    assert "identical run found in the cache" in again
    assert link.is_symlink() and link.resolve() == earlier.resolve()  # the link is kept
    assert sorted(p.name for p in earlier.iterdir()) == sorted(p.name for p in out.iterdir())
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left
    runs = sorted(p.name for p in (cache / "runs").iterdir())
    assert len(runs) == 1 and not runs[0].startswith(".")  # the one published run, no work dir
    reused = json.loads((tmp_path / "again" / "results.json").read_text())
    assert reused["cached"] and reused["table2"] == results["table2"]
    report = (tmp_path / "again" / "report.md").read_text()
    assert f"wall time {reused['wall_time_s'] / 60:.1f} min (cached results)." in report
    # the quick loop delivers each estimate a fixed latency_s after its frame: said so
    assert "delivered each estimate a fixed 10 ms after its frame" in " ".join(report.split())
    # a file the user puts in --out while a run works is kept: the run is refused instead
    import endoservo.report

    real_write_report = endoservo.report.write_report

    def write_report_and_a_note(*args, **kwargs):
        (earlier / "my_notes.txt").write_text("mine")
        return real_write_report(*args, **kwargs)

    mp = pytest.MonkeyPatch()
    mp.setattr(endoservo.report, "write_report", write_report_and_a_note)
    try:
        with pytest.raises(EndoservoError, match=r"holds files a run does not write \(my_not"):
            runner.invoke(app, ["run", "--preset", "quick", "--out", str(earlier)],
                          catch_exceptions=False)  # fmt: skip
    finally:
        mp.undo()
    assert (earlier / "my_notes.txt").read_text() == "mine"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left


@pytest.mark.parametrize("where", ["foreign", "run_and_notes", "run_and_folder", "cwd", "cache"])
def test_run_refuses_an_out_it_would_destroy(tmp_path, monkeypatch, where):
    """A run replaces its --out: a directory of other files, the current directory or one
    holding the cache is refused before any work, and left as it was."""
    monkeypatch.setenv("ENDOSERVO_CACHE", str(tmp_path / "cache"))
    home = tmp_path / "home"
    home.mkdir()
    (home / "notes.txt").write_text("mine")
    if where == "cwd":
        (home / "notes.txt").unlink()  # even an empty current directory
        monkeypatch.chdir(home)
        out, match = ".", "is \\(or contains\\) the current directory"
    elif where == "cache":
        (home / "notes.txt").unlink()
        monkeypatch.setenv("ENDOSERVO_CACHE", str(home / "cache"))
        out, match = str(home), "is \\(or contains\\) the cache"
    elif where == "foreign":
        out, match = str(home), r"holds files a run does not write \(notes\.txt\)"
    else:  # an earlier run, with the user's own notes or analysis added: kept, refused
        (home / "config.json").write_text(json.dumps({"version": "0", "preset": {}, "loop": {}}))
        if where == "run_and_folder":
            (home / "notes.txt").unlink()
            (home / "analysis").mkdir()
        out, match = str(home), r"holds files a run does not write \((notes\.txt|analysis)\)"
    with pytest.raises(EndoservoError, match=match):
        runner.invoke(app, ["run", "--preset", "quick", "--out", out], catch_exceptions=False)
    # left as it was, and refused before the database or the model (no cache made)
    kept = {"foreign": ["notes.txt"], "run_and_notes": ["config.json", "notes.txt"],
            "run_and_folder": ["analysis", "config.json"]}.get(where, [])  # fmt: skip
    assert sorted(p.name for p in home.iterdir()) == kept
    assert not (tmp_path / "cache").exists()


def test_table2_trials_in_parallel_equal_the_serial_ones(cache):
    """Two worker processes give Table II's rows bit for bit (but for the measured
    latency), and the same examples."""
    from endoservo.experiments.closed_loop import ClosedLoopConfig, sine_evaluation_mask
    from endoservo.experiments.table2 import run_table2, trial_count
    from endoservo.experiments.trajectories import SineTrajectory
    from endoservo.jobs import load_estimator
    from endoservo.plant.profiles import load_profile

    est, _ = load_estimator(None, "quick")
    args = (load_profile("paper").plant, (90.0,), ("none", "vision-pid"), 2, ClosedLoopConfig(),
            SineTrajectory(periods=2))  # fmt: skip
    labels = []
    serial = run_table2(*args, estimator=est, jobs=1)
    parallel = run_table2(*args, estimator=est, jobs=2, on_trial=labels.append)
    assert len(labels) == trial_count(1, args[2], 2) == 1 + 2  # none once, vision-pid twice

    def timeless(rows):  # the latency is wall time: it differs between any two runs
        return [{k: v for k, v in r.items() if not k.startswith("latency")} for r in rows]

    assert timeless(parallel.trial_rows) == timeless(serial.trial_rows)
    assert timeless(parallel.rows) == timeless(serial.rows)
    cells = [(90.0, "none"), (90.0, "vision-pid")]
    assert list(parallel.examples) == list(serial.examples) == cells
    a, b = parallel.examples[(90.0, "vision-pid")], serial.examples[(90.0, "vision-pid")]
    assert np.array_equal(a.theta_deg, b.theta_deg)
    assert np.array_equal(a.theta_hat_deg, b.theta_hat_deg, equal_nan=True)
    assert sorted(labels) == sorted(["none at 90°, trial 1/1", "vision-pid at 90°, trial 1/2",
                                     "vision-pid at 90°, trial 2/2"])  # fmt: skip
    # The latency pool holds every evaluated frame of both vision trials (same schedule,
    # no frame lost), and nothing of the open-loop trial.
    evaluated = sine_evaluation_mask(a.t_s, SineTrajectory(periods=2))[a.capture_ticks]
    assert 0 < evaluated.sum() < a.capture_ticks.size
    for table in (serial, parallel):
        assert table.vision_latency_ms.size == 2 * evaluated.sum()
        assert (table.vision_latency_ms > 0).all()


def test_pose_evaluation_in_parallel_equals_the_serial_one(cache, monkeypatch):
    from endoservo.jobs import load_estimator, run_pose_evaluation

    est, _ = load_estimator(None, "quick")
    runs = {}
    for jobs in ("1", "2"):
        monkeypatch.setenv("ENDOSERVO_JOBS", jobs)
        runs[jobs] = run_pose_evaluation(est, "quick", ["colon", "larynx"], None)[1]
    serial, parallel = runs["1"], runs["2"]
    assert [(e.case, e.background) for e in parallel] == [(e.case, e.background) for e in serial]
    assert len(serial) == 5  # the training images, then sine and teleop on each background
    for a, b in zip(serial, parallel, strict=True):
        assert np.array_equal(a.theta_hat_deg, b.theta_hat_deg)
        assert np.array_equal(a.confidence, b.confidence)


def master_csv(tmp_path, duration_s: float = 3.0):
    """A short master trajectory (CSV) within the joint ranges, so a vision trial is fast."""
    t = np.arange(0.0, duration_s, 0.01)
    lines = ["t_s,theta1_deg,theta2_deg"] + [
        f"{s:.3f},{20 + 15 * np.sin(2 * np.pi * s):.4f},{30 * np.sin(2 * np.pi * s):.4f}" for s in t
    ]
    path = tmp_path / "master.csv"
    path.write_text("\n".join(lines) + "\n")
    return path


def user_background(tmp_path):
    path = tmp_path / "bg.png"
    cv2.imwrite(str(path), np.full((60, 80, 3), (40, 60, 150), np.uint8))
    return path


def test_experiment_writes_the_documented_json_and_files(cache, tmp_path):
    out, js = tmp_path / "exp", tmp_path / "exp.json"
    invoke("experiment", "--sheath-deg", "135", "--compensator", "vision-pid",
           "--trajectory", str(master_csv(tmp_path)), "--preset", "quick",
           "--background", str(user_background(tmp_path)), "--out", str(out),
           "--json", str(js))  # fmt: skip
    result = json.loads(js.read_text())
    assert set(result) == {"sheath_deg", "compensator", "joints"}
    assert (result["sheath_deg"], result["compensator"]) == (135.0, "vision-pid")
    assert [j["joint"] for j in result["joints"]] == [1, 2]
    data = np.genfromtxt(out / "timeseries_vision-pid_135.csv", delimiter=",", names=True)
    # The figures are those of the written time series (every tick, 5 significant digits)
    # over the evaluated ticks: all but the first 20 % of this short master.
    from endoservo.experiments.closed_loop import evaluation_mask

    t_s = data["t_s"]
    mask = evaluation_mask(t_s, min(DISCARD_S, 0.2 * t_s[-1]))
    for j in result["joints"]:
        assert set(j) == {"joint", "hysteresis_size_deg", "rmse_deg", "estimation_rmse_deg"}
        n = j["joint"]
        err = (data[f"theta{n}_d_deg"] - data[f"theta{n}_deg"])[mask]
        assert j["hysteresis_size_deg"] == pytest.approx(np.ptp(err), abs=5e-3)
        assert j["rmse_deg"] == pytest.approx(np.sqrt(np.mean(err**2)), abs=5e-3)
        hat = data[f"theta{n}_hat_deg"]
        seen = mask & np.isfinite(hat)
        est_rmse = np.sqrt(np.mean((hat[seen] - data[f"theta{n}_deg"][seen]) ** 2))
        assert j["estimation_rmse_deg"] == pytest.approx(est_rmse, abs=5e-3)
    for col in ("theta1_c_deg", "theta2_c_deg", "motor1a_deg", "motor2b_deg"):
        assert np.isfinite(data[col]).all()
    assert np.isfinite(data["theta1_hat_deg"]).any()  # the estimates are recorded
    assert (out / "loop_vision-pid_135.png").is_file()


def test_experiment_without_vision_has_no_estimation_rmse(tmp_path):
    js = tmp_path / "none.json"
    invoke("experiment", "--sheath-deg", "0", "--compensator", "none", "--trajectory",
           str(master_csv(tmp_path)), "--out", str(tmp_path), "--json", str(js))  # fmt: skip
    assert all(j["estimation_rmse_deg"] is None for j in json.loads(js.read_text())["joints"])


def test_experiment_refuses_a_master_csv_too_short_to_evaluate(tmp_path, monkeypatch):
    """0.5 s holds 15 camera frames: refused, and before a model is looked for."""
    monkeypatch.setenv("ENDOSERVO_CACHE", str(tmp_path / "no-cache"))
    short = master_csv(tmp_path, duration_s=0.51)  # rows to t = 0.5 s
    with pytest.raises(EndoservoError, match=r"spans 0.5 s; valid: a master CSV of at least 1 s"):
        runner.invoke(app, ["experiment", "--sheath-deg", "0", "--compensator", "vision-pid",
                            "--trajectory", str(short), "--out", str(tmp_path / "o")],
                      catch_exceptions=False)  # fmt: skip
    assert not (tmp_path / "no-cache").exists() and not (tmp_path / "o").exists()


def test_an_experiment_writing_over_its_master_csv_is_refused(tmp_path, monkeypatch):
    """The time-series CSV under --out would replace the master CSV it replays."""
    monkeypatch.setenv("ENDOSERVO_CACHE", str(tmp_path / "no-cache"))
    master = master_csv(tmp_path)
    victim = master.rename(tmp_path / "timeseries_none_090.csv")
    with pytest.raises(EndoservoError, match=r"--out='.*timeseries_none_090.csv' is the --traj"):
        runner.invoke(app, ["experiment", "--sheath-deg", "90", "--compensator", "none",
                            "--trajectory", str(victim), "--out", str(tmp_path)],
                      catch_exceptions=False)  # fmt: skip
    assert victim.read_text().startswith("t_s,theta1_deg,theta2_deg\n")


@pytest.mark.parametrize(
    "args",
    [["run", "--preset", "quick", "--profile", "nosuch"],
     ["run", "--preset", "quick", "--loop-config", "nosuch.json"],
     ["evaluate", "pose", "--background", "nosuch"]],
)  # fmt: skip
def test_a_refused_command_leaves_no_out_directory(tmp_path, monkeypatch, args):
    monkeypatch.setenv("ENDOSERVO_CACHE", str(tmp_path / "no-cache"))
    out = tmp_path / "o"
    with pytest.raises(EndoservoError, match="nosuch"):
        runner.invoke(app, [*args, "--out", str(out)], catch_exceptions=False)
    assert not out.exists() and not (tmp_path / "no-cache").exists()


def test_experiment_loop_config_sets_the_gains_and_limits(tmp_path):
    """With its correction limited to 0° the encoder PID commands θ_d, exactly as `none`
    does; with the default limit (no file) it does not."""
    master = str(master_csv(tmp_path))
    zero = tmp_path / "zero.json"
    zero.write_text(json.dumps({"pid": {"limit_deg": [0, 0]}}))

    def joints(compensator, *extra):
        js = tmp_path / f"{compensator}{len(extra)}.json"
        invoke("experiment", "--sheath-deg", "90", "--compensator", compensator, "--trajectory",
               master, "--out", str(tmp_path), "--json", str(js), *extra)  # fmt: skip
        return json.loads(js.read_text())["joints"]

    none = joints("none")
    assert joints("encoder-pid-30hz", "--loop-config", str(zero)) == none
    assert joints("encoder-pid-30hz") != none


def test_bench_loop_uses_the_loop_config(cache, tmp_path):
    """0.4 s of loop (400 ticks): 13 frames at the default 30 Hz (every 33rd tick: 0, 33,
    ..., 396), 6 at 15 Hz (every 67th: 0, 67, ..., 335)."""
    slow = tmp_path / "slow.json"
    slow.write_text(json.dumps({"vision_rate_hz": 15}))
    frames = []
    for extra in ([], ["--loop-config", str(slow)]):
        js = tmp_path / f"bench{len(extra)}.json"
        invoke("bench", "loop", "--preset", "quick", "--duration-s", "0.4", "--json", str(js),
               *extra)  # fmt: skip
        figures = json.loads(js.read_text())
        assert figures["compensator"] == "vision-pid" and figures["realtime_factor"] > 0
        assert figures["torch_threads"] == LOOP_TORCH_THREADS == 1
        frames.append(figures["frames"])
    assert frames == [13, 6]


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (["--duration-s", "0"], r"--duration-s=0.0 s is out of range; valid: 0.01 s to 3600 s"),
        (["--duration-s", "nan"], r"--duration-s=nan is not finite"),
        (["--loop-config", "FILE"], "is corrupted: the loop config is not valid JSON"),
        (["--loop-config", "RATE"], r"control_rate_hz=500 does not match the plant's dt_s"),
    ],
)
def test_bench_loop_bad_input_fails_before_the_model_is_loaded(tmp_path, extra, match):
    (tmp_path / "FILE").write_text("not JSON")
    (tmp_path / "RATE").write_text(json.dumps({"control_rate_hz": 500}))
    args = [a.replace("FILE", str(tmp_path / "FILE")).replace("RATE", str(tmp_path / "RATE"))
            for a in extra]  # fmt: skip
    with pytest.raises(EndoservoError, match=match):
        runner.invoke(
            app, ["bench", "loop", "--model", str(tmp_path / "no-model"), *args],
            catch_exceptions=False,
        )  # fmt: skip


def write_one_joint_profile(path):
    """The `paper` profile with one joint: a plant no closed-loop command can drive."""
    from dataclasses import replace

    from endoservo.plant.profiles import load_profile, save_profile

    paper = load_profile("paper")
    return save_profile(path, replace(paper, plant=replace(paper.plant, n_joints=1)))


def test_run_refuses_a_one_joint_profile_before_any_work(tmp_path, monkeypatch):
    """It failed only after training and Fig. 7, inside the first closed-loop trial."""
    monkeypatch.setenv("ENDOSERVO_CACHE", str(tmp_path / "cache"))
    profile = write_one_joint_profile(tmp_path / "nj1.json")
    with pytest.raises(EndoservoError, match=r"the plant profile has n_joints=1; valid: 2"):
        runner.invoke(app, ["run", "--preset", "quick", "--out", str(tmp_path / "out"),
                            "--profile", str(profile)], catch_exceptions=False)  # fmt: skip
    assert not (tmp_path / "cache").exists()  # no database, model or run was started
    assert not (tmp_path / "out").exists()  # nor the --out directory made


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (["--loop-config", "FILE"], "is corrupted: the loop config is not valid JSON"),
        (["--loop-config", "LOOP3"], "pid is set for 3 joint.* but the plant has 2"),
        (["--background", "BAD"], "could not be read as an image"),
        (["--out", "FILE/sub"], "--out=.* cannot be created or written to"),
        (["--json", "FILE/x.json"], "the directory of --json=.* is an existing file"),
        (["--profile", "NJ1"], r"the plant profile has n_joints=1; valid: 2"),
        (["--trajectory", "teleop2"], r"--trajectory='teleop2' is neither sine, teleop nor"),
        (["--loop-config", "SLOW"], r"vision_rate_hz=0.001 is out of range; valid: 0.1 Hz"),
    ],
)
def test_experiment_bad_input_fails_before_any_work(tmp_path, extra, match):
    """A bad background or output path is reported at once, before the model is loaded
    (here a model directory that does not exist, whose error would come first otherwise)."""
    (tmp_path / "FILE").write_text("a file, not a directory")
    (tmp_path / "BAD").write_bytes(b"not an image")
    three = {k: [1.0] * 3 for k in ("kp", "ki", "kd", "limit_deg")}
    (tmp_path / "LOOP3").write_text(json.dumps({"pid": three}))
    (tmp_path / "SLOW").write_text(json.dumps({"vision_rate_hz": 0.001}))
    write_one_joint_profile(tmp_path / "NJ1")
    args = [a.replace("BAD", str(tmp_path / "BAD")).replace("FILE", str(tmp_path / "FILE"))
            .replace("LOOP3", str(tmp_path / "LOOP3")).replace("SLOW", str(tmp_path / "SLOW"))
            .replace("NJ1", str(tmp_path / "NJ1")) for a in extra]  # fmt: skip
    with pytest.raises(EndoservoError, match=match):
        runner.invoke(
            app,
            ["experiment", "--sheath-deg", "90", "--compensator", "vision-pid",
             "--model", str(tmp_path / "no-model"), "--out", str(tmp_path / "o"), *args],
            catch_exceptions=False,
        )  # fmt: skip


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["evaluate", "pose", "--background", "nope"], "background='nope' is unknown"),
        (["evaluate", "pose", "--background", "A/t.png", "--background", "B/t.png"],
         r"would share a label"),
        (["evaluate", "segmentation", "--background", "colon", "--background", "colon"],
         r"would share a label"),
        (["bench", "pose", "--repeats", "0"], r"--repeats=0 is out of range"),
        (["bench", "plant", "--repeats", "-3"], r"--repeats=-3 is out of range"),
        (["bench", "render", "--repeats", "0"], r"--repeats=0 is out of range"),
        (["render", "--theta1", "120", "--theta2", "0", "--out", "X.png"],
         r"--theta1=120.0 deg is out of range; valid: -90 deg to 90 deg"),
        (["render", "--theta1", "0", "--theta2", "0", "--theta2-vel", "inf", "--out", "X.png"],
         r"--theta2-vel=inf is not finite"),
        (["render", "--theta1", "0", "--theta2", "0", "--frame-index", "-1", "--out", "X.png"],
         r"--frame-index=-1 is out of range"),
        (["experiment", "--sheath-deg", "0", "--compensator", "none", "--seed", "-1"],
         r"--seed=-1 is out of range"),
        (["experiment", "--sheath-deg", "-5", "--compensator", "none"],
         r"--sheath-deg=-5.0 deg is out of range"),
        (["experiment", "--sheath-deg", "0", "--compensator", "pid"],
         r"--compensator='pid' is unknown"),
        (["estimate", "IMG", "--json", "DIR"], r"--json=.*DIR is a directory; valid: a file"),
        (["render", "--theta1", "10", "--theta2", "0", "--camera", "cad", "--out", "DIR"],
         r"--out=.*DIR is a directory"),
        (["render", "--theta1", "10", "--theta2", "0", "--out", "X.png", "--mask-out", "X.png"],
         r"--mask-out='.*X.png' is the --out '.*X.png': writing it would overwrite that file"),
        # an output onto an input file (each was written over the input, exit 0)
        (["render", "--theta1", "10", "--theta2", "0", "--background", "A/t.png", "--out",
          "A/t.png"], r"--out='.*t.png' is the --background '.*t.png': writing it would"),
        (["render", "--theta1", "10", "--theta2", "0", "--background", "A/t.png", "--out",
          "X.png", "--mask-out", "A/t.png"], r"--mask-out='.*t.png' is the --background"),
        (["estimate", "A/t.png", "--json", "A/t.png"], r"--json='.*t.png' is the image '.*t.png'"),
        (["evaluate", "pose", "--background", "A/t.png", "--json", "A/t.png"],
         r"--json='.*t.png' is the --background"),
        (["evaluate", "segmentation", "--background", "A/t.png", "--json", "A/t.png"],
         r"--json='.*t.png' is the --background"),
        (["experiment", "--sheath-deg", "0", "--compensator", "none", "--trajectory", "A/t.png",
          "--json", "A/t.png"], r"--json='.*t.png' is the --trajectory"),
        (["experiment", "--sheath-deg", "0", "--compensator", "none", "--profile", "A/t.png",
          "--json", "A/t.png"], r"--json='.*t.png' is the --profile"),
        (["experiment", "--sheath-deg", "0", "--compensator", "none", "--loop-config", "A/t.png",
          "--json", "A/t.png"], r"--json='.*t.png' is the --loop-config"),
        (["experiment", "--sheath-deg", "0", "--compensator", "none", "--background", "A/t.png",
          "--json", "A/t.png"], r"--json='.*t.png' is the --background"),
        # '²' is a digit to str.isdigit, which int() refused with a ValueError
        (["render", "--theta1", "0", "--theta2", "0", "--camera", "cad", "--size", "²x²",
          "--out", "X.png"], r"--size='²x²' is not WxH"),
        (["bench", "pose", "--preset", "foo"], r"preset='foo' is unknown"),  # with --model
    ],
)  # fmt: skip
def test_other_commands_refuse_bad_input_before_any_work(tmp_path, args, match):
    """Each would otherwise load (or train) a model, or time a benchmark, before failing;
    the model directory given does not exist, so its error would come first."""
    for sub in ("A", "B"):
        (tmp_path / sub).mkdir()
        cv2.imwrite(str(tmp_path / sub / "t.png"), np.full((48, 64, 3), 120, np.uint8))
    (tmp_path / "DIR").mkdir()
    args = [str(tmp_path / a) if a in ("A/t.png", "B/t.png", "DIR", "IMG", "X.png") else a
            for a in args]  # fmt: skip
    if args[0] in ("evaluate", "estimate") or args[:2] == ["bench", "pose"]:
        if "segmentation" not in args:
            args += ["--model", str(tmp_path / "no-model")]
    with pytest.raises(EndoservoError, match=match):
        runner.invoke(app, args, catch_exceptions=False)


def test_run_refuses_an_out_it_could_not_rename(tmp_path, monkeypatch):
    """A mount point, or a directory whose parent is read-only, cannot be swapped for the
    new run: refused before the work, not after it."""
    import endoservo.experiments.rundir as runmod

    monkeypatch.setenv("ENDOSERVO_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "runs" / "mine"
    monkeypatch.setattr(runmod.os.path, "ismount", lambda p: str(p) == str(out))
    with pytest.raises(EndoservoError, match=r"is a mount point"):
        runmod.check_run_out(out)
    monkeypatch.setattr(runmod.os.path, "ismount", lambda p: False)

    def read_only(parent, prefix):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(runmod, "staging_dir", read_only)
    with pytest.raises(EndoservoError, match=r"its parent .*runs is not writable"):
        runmod.check_run_out(out)


def test_bend_labels_in_file_names_keep_distinct_bends_apart():
    """experiment --sheath-deg 0.4 wrote timeseries_none_000.csv, over --sheath-deg 0's."""
    from endoservo.experiments.rundir import bend_label

    assert [bend_label(b) for b in (0.0, 90.0, 360.0)] == ["000", "090", "360"]
    labels = {bend_label(b) for b in (0.0, 0.4, 359.6, 360.0, 90.25)}
    assert len(labels) == 5 and bend_label(90.5) == "090.5"


def test_estimate_says_when_it_finds_no_instrument(cache, tmp_path):
    """An empty mask still retrieves a nearest render (confidence 0): say so."""
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((96, 128, 3), 120, np.uint8))
    out = invoke("estimate", "--preset", "quick", str(blank), str(frame_file(tmp_path)))
    assert out.count("no instrument found") == 1 and "blank.png: no instrument found" in out


def test_a_command_that_fails_leaves_no_directory_for_its_json(tmp_path):
    """--json is checked when the command line is parsed; its missing directories are made
    only when the file is written, not left behind by a command that then fails."""
    json_path = tmp_path / "new" / "sub" / "x.json"
    with pytest.raises(EndoservoError, match=r"--duration-s=nan is not finite"):
        runner.invoke(app, ["bench", "loop", "--duration-s", "nan", "--json", str(json_path)],
                      catch_exceptions=False)  # fmt: skip
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "F").write_text("a file")
    with pytest.raises(EndoservoError, match=r"is under '.*F', an existing file"):
        runner.invoke(app, ["bench", "loop", "--json", str(tmp_path / "F" / "sub" / "x.json")],
                      catch_exceptions=False)  # fmt: skip
