"""The scene stage: the MJCF instrument, CAD silhouettes and the simulated endoscope.

``MUJOCO_GL`` is set to ``egl`` (headless rendering on the CPU through Mesa) here, before
any module of this package imports MuJoCo; an explicit user setting is respected.

Example
-------
>>> from endoservo.scene import SceneConfig, CadRenderer, EndoscopeRenderer
>>> cad = CadRenderer(SceneConfig())
>>> sil = cad.render(20.0, -10.0, size=(100, 100))      # bool (100, 100)
>>> endo = EndoscopeRenderer(SceneConfig(), background="colon", seed=0)
>>> frame = endo.render(20.0, -10.0, theta1_vel_deg_s=30.0, frame_index=0)
>>> frame.image.shape, frame.mask.shape
((480, 640, 3), (480, 640))
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from .backgrounds import (
    BUILTIN_BACKGROUNDS,
    load_background,
    procedural_background,
)
from .config import (
    ANGLE_LIMIT_DEG,
    PAPER_THETA1_RANGE_DEG,
    PAPER_THETA2_RANGE_DEG,
    CameraCalibration,
    CameraMount,
    CorruptionConfig,
    InstrumentGeometry,
    MismatchConfig,
    SceneConfig,
    check_angles,
)
from .mjcf import Mismatch, instrument_mjcf
from .render import CadRenderer, EndoscopeFrame, EndoscopeRenderer

__all__ = [
    "ANGLE_LIMIT_DEG",
    "BUILTIN_BACKGROUNDS",
    "PAPER_THETA1_RANGE_DEG",
    "PAPER_THETA2_RANGE_DEG",
    "CadRenderer",
    "CameraCalibration",
    "CameraMount",
    "CorruptionConfig",
    "EndoscopeFrame",
    "EndoscopeRenderer",
    "InstrumentGeometry",
    "Mismatch",
    "MismatchConfig",
    "SceneConfig",
    "check_angles",
    "instrument_mjcf",
    "load_background",
    "procedural_background",
]
