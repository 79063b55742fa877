"""Shared fixtures and the tolerances of the scene tests (named in one place)."""

from __future__ import annotations

import pytest

from endoservo.scene import CadRenderer, EndoscopeRenderer, SceneConfig

#: Every numeric tolerance of tests/scene, by what it bounds.
TOLERANCES: dict[str, float] = {
    # RMS error of a CAD golden silhouette (0/1 pixels) at 48x48: 0.03 RMS = 2 of 2304
    # pixels differ (0 here; θ1 + 1° gives 0.047, so a 1° error fails).
    "golden_cad_rms": 0.03,
    # RMS error of a downsampled endoscope golden frame, 8-bit digital numbers (0.48 DN
    # here; θ2 + 1° gives 2.3 DN and another frame's noise 2.9 DN, which both fail).
    "golden_endoscope_rms_dn": 1.5,
    # IoU of the endoscope mask and the CAD silhouette when the geometry is identical.
    "iou_identical_geometry": 0.98,
    # The default mismatch must lower that IoU below this.
    "iou_mismatched_max": 0.97,
    # Pixels of a 100x100 silhouette that a 1-degree step must change, at least.
    "min_pixels_per_degree_100": 4.0,
    # Margin (px at 640x480) of the distal instrument from the top/left/right borders.
    "fov_margin_px": 10.0,
    # Largest distance (px) of a projected jaw tip from the rendered mask.
    "projection_px": 2.0,
}


@pytest.fixture(scope="session")
def tol() -> dict[str, float]:
    return TOLERANCES


@pytest.fixture(scope="session")
def cad() -> CadRenderer:
    r = CadRenderer(SceneConfig())
    yield r
    r.close()


@pytest.fixture(scope="session")
def clean_cad() -> CadRenderer:
    r = CadRenderer(SceneConfig.clean())
    yield r
    r.close()


@pytest.fixture(scope="session")
def endoscope() -> EndoscopeRenderer:
    r = EndoscopeRenderer(SceneConfig(), background="colon", seed=0)
    yield r
    r.close()


@pytest.fixture(scope="session")
def clean_endoscope() -> EndoscopeRenderer:
    r = EndoscopeRenderer(SceneConfig.clean(), background="colon", seed=0)
    yield r
    r.close()
