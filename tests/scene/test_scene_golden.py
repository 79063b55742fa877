"""Small golden images, compared by RMS error (regenerate: ENDOSERVO_REGEN_GOLDEN=1).

Each golden is named by what produced it: renderer, size, background, seed, frame and
pose. Tolerances live in ``conftest.TOLERANCES``.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from endoservo.io import write_bytes_atomic
from endoservo.scene import CadRenderer, EndoscopeRenderer

#: Set ENDOSERVO_REGEN_GOLDEN=1 to rewrite tests/scene/golden/ from the current code.
REGEN_GOLDEN = os.environ.get("ENDOSERVO_REGEN_GOLDEN", "") == "1"
GOLDEN_DIR = Path(__file__).parent / "golden"
CAD_POSES = [(20.0, -10.0), (45.0, 30.0), (0.0, -45.0)]
ENDO_POSE = (20.0, -10.0)
ENDO_SIZE = (64, 48)


def _name(t1: float, t2: float) -> str:
    return f"theta1_{t1:g}_theta2_{t2:g}"


def _check(path: Path, actual: np.ndarray, tolerance: float, scale: float = 1.0) -> None:
    """Compare ``actual`` (uint8) with the golden at ``path`` by RMS error / ``scale``.

    With ENDOSERVO_REGEN_GOLDEN=1 the golden is rewritten instead (the caller skips).
    """
    if REGEN_GOLDEN:
        ok, buf = cv2.imencode(".png", actual[..., ::-1] if actual.ndim == 3 else actual)
        assert ok
        write_bytes_atomic(path, buf.tobytes())
        return
    assert path.exists(), f"missing golden {path.name}; run with ENDOSERVO_REGEN_GOLDEN=1"
    golden = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if golden.ndim == 3:
        golden = golden[..., ::-1]
    assert golden.shape == actual.shape
    rms = float(np.sqrt(np.mean((golden.astype(float) - actual.astype(float)) ** 2))) / scale
    assert rms <= tolerance, f"{path.name}: RMS {rms:.4f} > {tolerance}"


@pytest.mark.parametrize(("t1", "t2"), CAD_POSES)
def test_cad_golden_48x48(cad: CadRenderer, tol, t1: float, t2: float) -> None:
    sil = cad.render(t1, t2, size=(48, 48)).astype(np.uint8) * 255
    _check(GOLDEN_DIR / f"cad_48x48_{_name(t1, t2)}.png", sil, tol["golden_cad_rms"], 255.0)
    if REGEN_GOLDEN:
        pytest.skip("regenerated")


def test_endoscope_golden_64x48(endoscope: EndoscopeRenderer, tol) -> None:
    frame = endoscope.render(*ENDO_POSE, frame_index=0)
    small = cv2.resize(frame.image, ENDO_SIZE, interpolation=cv2.INTER_AREA)
    name = f"endoscope_colon_seed0_frame0_{_name(*ENDO_POSE)}_64x48.png"
    _check(GOLDEN_DIR / name, small, tol["golden_endoscope_rms_dn"])
    mask = cv2.resize(frame.mask.astype(np.uint8) * 255, ENDO_SIZE, interpolation=cv2.INTER_AREA)
    name = f"endoscope_mask_colon_seed0_frame0_{_name(*ENDO_POSE)}_64x48.png"
    _check(GOLDEN_DIR / name, mask, tol["golden_endoscope_rms_dn"])
    if REGEN_GOLDEN:
        pytest.skip("regenerated")


def test_golden_comparison_can_fail(cad: CadRenderer, tol) -> None:
    """The CAD golden of one pose does not pass for a pose 1° away."""
    if REGEN_GOLDEN:
        pytest.skip("regenerating")
    golden = cv2.imread(str(GOLDEN_DIR / f"cad_48x48_{_name(*CAD_POSES[0])}.png"), 0)
    other = cad.render(CAD_POSES[0][0] + 1.0, CAD_POSES[0][1], size=(48, 48)) * 255.0
    rms = float(np.sqrt(np.mean((golden.astype(float) - other) ** 2))) / 255.0
    assert rms > tol["golden_cad_rms"]
