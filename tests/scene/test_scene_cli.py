"""``endoservo render``: files written, channel order, and clear errors."""

from __future__ import annotations

import re
import subprocess
import sys

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from endoservo.cli import app
from endoservo.errors import EndoservoError
from endoservo.scene import EndoscopeRenderer, SceneConfig

runner = CliRunner()


def _run(*args: str):
    return runner.invoke(app, ["render", *args])


def test_render_cad_writes_a_binary_png(tmp_path) -> None:
    out = tmp_path / "cad.png"
    res = _run("--theta1", "20", "--theta2", "-10", "--camera", "cad", "--size", "64x48",
               "--out", str(out))  # fmt: skip
    assert res.exit_code == 0, res.output
    img = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert img.shape == (48, 64)
    assert set(np.unique(img)) == {0, 255}


def test_render_endoscope_writes_rgb_in_the_right_channel_order(tmp_path) -> None:
    out, mask_out = tmp_path / "endo.png", tmp_path / "sub" / "mask.png"
    res = _run("--theta1", "20", "--theta2", "-10", "--background", "stomach", "--seed", "3",
               "--out", str(out), "--mask-out", str(mask_out))  # fmt: skip
    assert res.exit_code == 0, res.output
    written = cv2.cvtColor(cv2.imread(str(out)), cv2.COLOR_BGR2RGB)
    endo = EndoscopeRenderer(SceneConfig(), background="stomach", seed=3)
    try:
        frame = endo.render(20.0, -10.0)
    finally:
        endo.close()
    np.testing.assert_array_equal(written, frame.image)
    mask = cv2.imread(str(mask_out), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(mask > 127, frame.mask)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--theta1", "95", "--theta2", "0"], r"--theta1=95.0 deg is out of range"),
        (["--theta1", "0", "--theta2", "-50", "--camera", "fisheye"],
         r"--camera='fisheye' is unknown; valid: cad, endoscope"),
        (["--theta1", "0", "--theta2", "0", "--background", "kidney"],
         r"background='kidney' is unknown"),
        (["--theta1", "0", "--theta2", "0", "--background", "/no/such/photo.png"],
         r"background file '/no/such/photo.png' does not exist"),
        (["--theta1", "0", "--theta2", "0", "--camera", "cad", "--size", "100"],
         r"--size='100' is not WxH"),
        (["--theta1", "0", "--theta2", "0", "--size", "64x64"], r"applies to --camera cad only"),
    ],
)  # fmt: skip
def test_render_rejects_bad_input_with_a_clear_error(tmp_path, args, match) -> None:
    res = _run(*args, "--out", str(tmp_path / "x.png"))
    assert isinstance(res.exception, EndoservoError), res.output
    assert re.search(match, str(res.exception)), str(res.exception)
    assert not (tmp_path / "x.png").exists()


def test_render_rejects_a_corrupt_background_file(tmp_path) -> None:
    bad = tmp_path / "corrupt.png"
    bad.write_bytes(b"not an image at all")
    res = _run("--theta1", "0", "--theta2", "0", "--background", str(bad),
               "--out", str(tmp_path / "x.png"))  # fmt: skip
    assert isinstance(res.exception, EndoservoError)
    assert "could not be read as an image" in str(res.exception)


def test_console_script_prints_one_line_and_no_traceback(tmp_path) -> None:
    code = (
        "import sys; from endoservo.cli import main; "
        f"sys.argv = ['endoservo', 'render', '--theta1', '0', '--theta2', '-91', "
        f"'--out', {str(tmp_path / 'x.png')!r}]; main()"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert proc.returncode == 2
    assert "--theta2=-91.0 deg is out of range" in proc.stderr.replace("\n", " ")
    assert "Traceback" not in proc.stderr
