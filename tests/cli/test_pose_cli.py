"""The pose commands on the quick preset, as a user runs them (one model per test session)."""

import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from endoservo.cli import app
from endoservo.errors import EndoservoError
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
    assert set(row) == {"image", "theta1_deg", "theta2_deg", "confidence", "ms"}
    assert -5 <= row["theta1_deg"] <= 50 and -50 <= row["theta2_deg"] <= 50
    assert 0.0 <= row["confidence"] <= 1.0 and row["ms"] > 0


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
    # Even the tiny quick model beats a constant guess at the range centre on θ1.
    sine1 = next(r for r in rows if r["case"] == "sine" and r["joint"] == 1)
    assert sine1["rmse_deg"] < 19.0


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
    ],
)
def test_estimate_bad_images(cache, tmp_path, content, match):
    path = tmp_path / "bad.png"
    if content is None:
        cv2.imwrite(str(path), np.zeros((20, 20), np.uint8))
    else:
        path.write_bytes(content)
    with pytest.raises(EndoservoError, match=match):
        runner.invoke(app, ["estimate", "--preset", "quick", str(path)], catch_exceptions=False)


def test_missing_or_corrupt_model_dir(cache, tmp_path):
    img = frame_file(tmp_path)
    with pytest.raises(EndoservoError):
        runner.invoke(
            app, ["estimate", "--model", str(tmp_path / "none"), str(img)], catch_exceptions=False
        )
    bad = tmp_path / "corrupt"
    bad.mkdir()
    (bad / "estimator.json").write_text("{broken")
    with pytest.raises(EndoservoError):
        runner.invoke(app, ["estimate", "--model", str(bad), str(img)], catch_exceptions=False)


def test_run_quick_writes_the_documented_results_and_reuses_them(cache, tmp_path):
    from endoservo.cli.run import source_hash

    out = tmp_path / "run"
    invoke("run", "--preset", "quick", "--out", str(out))
    results = json.loads((out / "results.json").read_text())
    row_keys = {"sheath_deg", "compensator", "joint", "hysteresis_size_deg", "rmse_deg"}
    assert all(row_keys <= set(r) for r in results["table2"])
    cells = {(r["sheath_deg"], r["compensator"], r["joint"]) for r in results["table2"]}
    assert len(cells) == 2 * 5 * 2  # quick: 2 bends × 5 compensators × 2 joints
    assert set(results["latency_ms"]) == {"p50", "p99"} and results["pose"]
    for r in results["table2"]:  # the safety claim, over a whole run
        if r["compensator"] in ("vision-pid", "encoder-pid-30hz"):
            assert r["max_abs_correction_deg"] <= 15.0 + 1e-9
    series = sorted(out.glob("timeseries_*.csv"))
    assert len(series) == 2 * 5
    for path in series:
        data = np.genfromtxt(path, delimiter=",", names=True)
        assert np.isfinite(data["theta1_c_deg"]).all() and np.isfinite(data["theta2_c_deg"]).all()
    assert json.loads((out / "config.json").read_text())["source"] == source_hash()
    assert (out / "report.md").is_file() and (out / "fig8.png").is_file()
    again = invoke("run", "--preset", "quick", "--out", str(tmp_path / "again"))
    assert "identical run found in the cache" in again
