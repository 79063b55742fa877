"""The MJCF model of the 2-DOF instrument and its endoscope camera, and its seeded mismatch.

The model is written in metres (MuJoCo's convention); the configs are in millimetres.

Kinematics. The instrument leaves the endoscope at the world origin along +x. A straight
shaft is followed by the pitch section: ``pitch_segments`` hinges about world -y, each
turned by ``theta1 / pitch_segments``, so ``theta1 > 0`` bends the tip up (+z). Then the
yaw section: ``yaw_segments`` hinges about the pitched section's local -z, each turned by
``theta2 / yaw_segments``, so ``theta2 > 0`` bends the tip to the camera's right (-y at
zero pitch). A clevis carries two fixed, open jaws (a grasper) that open in the yaw plane.

Only kinematics is ever computed (``mj_kinematics``); nothing is simulated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import mujoco  # MUJOCO_GL was set by endoservo.scene.__init__, which runs first
import numpy as np
from scipy.spatial.transform import Rotation

from endoservo.errors import EndoservoError

from .config import CameraMount, InstrumentGeometry, MismatchConfig, check_angles

CAMERA_NAME = "endoscope"
TIP_SITE = "tip"
_MM = 1e-3


def mount_rotation(mount: CameraMount) -> np.ndarray:
    """Rotation (3x3, world from mount) of a camera mount: pan about z, then tilt down.

    The mount frame's +x is the optical axis, +y the image's left and +z the image's up.
    """
    return Rotation.from_euler("ZY", [mount.pan_deg, mount.tilt_deg], degrees=True).as_matrix()


@dataclass(frozen=True, kw_only=True)
class Mismatch:
    """One sampled physical-vs-CAD gap.

    Attributes
    ----------
    length_scale
        Multipliers of the shaft, pitch-section, yaw-section and jaw lengths.
    camera_translation_mm
        Camera-centre offset in the world frame.
    camera_rotation_deg
        Rotation vector (world frame, degrees) applied on top of the nominal mount.
    """

    length_scale: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    camera_translation_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    camera_rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @classmethod
    def sample(cls, config: MismatchConfig, seed: int) -> Mismatch:
        """Draw a mismatch from ``config``'s bounds, deterministically from ``seed``."""
        rng = np.random.default_rng([int(seed), 0x6D69736D])  # "mism" stream
        scale = 1.0 + rng.uniform(-1.0, 1.0, 4) * config.link_length_fraction
        trans = rng.uniform(-1.0, 1.0, 3) * config.camera_translation_mm
        rot = rng.uniform(-1.0, 1.0, 3) * config.camera_rotation_deg
        return cls(
            length_scale=tuple(float(v) for v in scale),  # type: ignore[arg-type]
            camera_translation_mm=tuple(float(v) for v in trans),  # type: ignore[arg-type]
            camera_rotation_deg=tuple(float(v) for v in rot),  # type: ignore[arg-type]
        )

    def apply(
        self, geometry: InstrumentGeometry, mount: CameraMount
    ) -> tuple[InstrumentGeometry, np.ndarray, np.ndarray]:
        """Perturbed geometry, camera position (mm, shape (3,)) and rotation (3x3)."""
        s_shaft, s_pitch, s_yaw, s_jaw = self.length_scale
        geo = replace(
            geometry,
            shaft_length_mm=geometry.shaft_length_mm * s_shaft,
            pitch_length_mm=geometry.pitch_length_mm * s_pitch,
            yaw_length_mm=geometry.yaw_length_mm * s_yaw,
            jaw_length_mm=geometry.jaw_length_mm * s_jaw,
        )
        pos = np.asarray(mount.position_mm, float) + np.asarray(self.camera_translation_mm)
        delta = Rotation.from_rotvec(np.asarray(self.camera_rotation_deg), degrees=True)
        rot = delta.as_matrix() @ mount_rotation(mount)
        return geo, pos, rot


def _v(*xs: float) -> str:
    return " ".join(f"{x:.7g}" for x in xs)


def _quat(rot: np.ndarray) -> str:
    x, y, z, w = Rotation.from_matrix(rot).as_quat()
    return _v(w, x, y, z)


def instrument_mjcf(
    geometry: InstrumentGeometry,
    camera_position_mm: np.ndarray,
    camera_rotation: np.ndarray,
    *,
    fovy_deg: float,
    offscreen_px: tuple[int, int] = (1024, 1024),
    msaa_samples: int = 0,
) -> str:
    """Return the MJCF text of the instrument, its camera and the endoscope's light.

    Parameters
    ----------
    geometry
        Link lengths and sizes (millimetres).
    camera_position_mm
        Camera centre in the world frame, shape (3,), millimetres.
    camera_rotation
        World-from-mount rotation, shape (3, 3); mount +x is the optical axis.
    fovy_deg
        Vertical field of view of the (undistorted) render canvas, degrees.
    offscreen_px
        Offscreen framebuffer size (width, height) in pixels.
    msaa_samples
        Multisampling of the offscreen buffer (0 for segmentation renders).
    """
    g = geometry
    r = 0.5 * g.diameter_mm * _MM
    shaft = g.shaft_length_mm * _MM
    lp = g.pitch_length_mm * _MM / g.pitch_segments
    ly = g.yaw_length_mm * _MM / g.yaw_segments
    lc = g.clevis_length_mm * _MM
    lj = g.jaw_length_mm * _MM
    half_open = math.radians(0.5 * g.jaw_opening_deg)
    cam_pos = np.asarray(camera_position_mm, float) * _MM

    def vertebra(name: str, length: float, axis: str) -> str:
        return (
            f'<body name="{name}" pos="{{pos}}">'
            f'<joint name="{name}" type="hinge" axis="{axis}"/>'
            f'<geom name="{name}_link" type="capsule" fromto="{_v(0, 0, 0, length, 0, 0)}" '
            f'size="{r:.7g}" material="steel"/>'
            f'<geom name="{name}_ring" type="cylinder" pos="{_v(0.5 * length, 0, 0)}" '
            f'euler="0 1.5707963 0" size="{_v(1.07 * r, 0.06 * length + 0.0002)}" '
            f'material="ring"/>'
            f'<site name="{name}_site" pos="0 0 0" size="{r:.7g}"/>'
        )

    chain: list[str] = []
    closers = 0
    pos = shaft
    for i in range(g.pitch_segments):
        chain.append(vertebra(f"pitch{i}", lp, "0 -1 0").format(pos=_v(pos, 0, 0)))
        pos = lp
        closers += 1
    for i in range(g.yaw_segments):
        chain.append(vertebra(f"yaw{i}", ly, "0 0 -1").format(pos=_v(pos, 0, 0)))
        pos = ly
        closers += 1
    # Clevis and two open jaws, opening in the yaw plane (about local z).
    jaw_w, jaw_h = 0.36 * r * 2, 0.42 * r * 2
    jaws = []
    for sign in (1, -1):
        a = sign * half_open
        cx, cy = lc + 0.5 * lj * math.cos(a), sign * 0.2 * r + 0.5 * lj * math.sin(a)
        tx, ty = lc + lj * math.cos(a), sign * 0.2 * r + lj * math.sin(a)
        jaws.append(
            f'<geom name="jaw_{"l" if sign > 0 else "r"}" type="box" pos="{_v(cx, cy, 0)}" '
            f'euler="0 0 {a:.7g}" size="{_v(0.5 * lj, 0.5 * jaw_w, 0.5 * jaw_h)}" '
            f'material="jaw"/>'
            f'<site name="jaw_{"l" if sign > 0 else "r"}_tip" pos="{_v(tx, ty, 0)}" '
            f'size="{0.3 * r:.7g}"/>'
        )
    tip_x = lc + lj * math.cos(half_open)
    chain.append(
        f'<body name="clevis" pos="{_v(pos, 0, 0)}">'
        f'<geom name="clevis" type="cylinder" fromto="{_v(0, 0, 0, lc, 0, 0)}" '
        f'size="{0.92 * r:.7g}" material="jaw"/>'
        + "".join(jaws)
        + f'<site name="{TIP_SITE}" pos="{_v(tip_x, 0, 0)}" size="{0.3 * r:.7g}"/>'
        + "</body>"
    )
    body = "".join(chain) + "</body>" * closers

    w, h = offscreen_px
    return f"""<mujoco model="endoservo_instrument">
  <compiler angle="radian"/>
  <statistic extent="0.1" center="0.03 0 0"/>
  <visual>
    <global offwidth="{w}" offheight="{h}" fovy="{fovy_deg:.7g}"/>
    <quality offsamples="{msaa_samples}" shadowsize="0"/>
    <headlight active="1" ambient="0.12 0.12 0.12" diffuse="0 0 0" specular="0 0 0"/>
    <map znear="0.004" zfar="4"/>
  </visual>
  <asset>
    <material name="steel" rgba="0.50 0.51 0.54 1" specular="1" shininess="0.45"/>
    <material name="ring" rgba="0.62 0.62 0.63 1" specular="1" shininess="0.6"/>
    <material name="jaw" rgba="0.42 0.43 0.45 1" specular="1" shininess="0.4"/>
  </asset>
  <worldbody>
    <body name="camera_mount" pos="{_v(*cam_pos)}" quat="{_quat(camera_rotation)}">
      <camera name="{CAMERA_NAME}" pos="0 0 0" xyaxes="0 -1 0 0 0 1" fovy="{fovy_deg:.7g}"/>
      <light name="led_left" pos="0 0.0016 -0.0012" dir="1 0 0" directional="false"
        castshadow="false" cutoff="75" exponent="1" attenuation="1 0 250"
        diffuse="0.75 0.74 0.70" specular="1 1 1" ambient="0 0 0"/>
      <light name="led_right" pos="0 -0.0016 -0.0012" dir="1 0 0" directional="false"
        castshadow="false" cutoff="75" exponent="1" attenuation="1 0 250"
        diffuse="0.75 0.74 0.70" specular="1 1 1" ambient="0 0 0"/>
    </body>
    <!-- Light the endoscope's LEDs bounce off the tissue wall ahead: a dim, warm fill. -->
    <light name="tissue_bounce" pos="0.06 0 0.03" dir="-0.8 0 -0.6" directional="true"
      castshadow="false" diffuse="0.22 0.15 0.14" specular="0.55 0.45 0.43" ambient="0 0 0"/>
    <body name="shaft">
      <geom name="shaft" type="cylinder" fromto="{_v(-0.03, 0, 0, shaft, 0, 0)}"
        size="{r:.7g}" material="steel"/>
      {body}
    </body>
  </worldbody>
</mujoco>
"""


class InstrumentModel:
    """A compiled instrument model with a pose setter.

    Parameters
    ----------
    geometry
        Link lengths and sizes.
    camera_position_mm, camera_rotation
        Camera pose, see :func:`instrument_mjcf`.
    fovy_deg, offscreen_px, msaa_samples
        Render settings, see :func:`instrument_mjcf`.
    """

    def __init__(
        self,
        geometry: InstrumentGeometry,
        camera_position_mm: np.ndarray,
        camera_rotation: np.ndarray,
        *,
        fovy_deg: float,
        offscreen_px: tuple[int, int] = (1024, 1024),
        msaa_samples: int = 0,
    ) -> None:
        self.geometry = geometry
        xml = instrument_mjcf(
            geometry,
            camera_position_mm,
            camera_rotation,
            fovy_deg=fovy_deg,
            offscreen_px=offscreen_px,
            msaa_samples=msaa_samples,
        )
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self.camera_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
        self._n_pitch = geometry.pitch_segments
        self._n_yaw = geometry.yaw_segments
        self.set_pose(0.0, 0.0)

    def set_pose(self, theta1_deg: float, theta2_deg: float) -> None:
        """Set the joint angles (degrees, validated to [-90, 90]) and update kinematics."""
        t1, t2 = check_angles(theta1_deg, theta2_deg)
        self.set_pose_unchecked(t1, t2)

    def set_pose_unchecked(self, theta1_deg: float, theta2_deg: float) -> None:
        """:meth:`set_pose` without the range check (for internal kinematic queries)."""
        q = self.data.qpos
        q[: self._n_pitch] = math.radians(theta1_deg) / self._n_pitch
        q[self._n_pitch :] = math.radians(theta2_deg) / self._n_yaw
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    def camera_extrinsics(self) -> tuple[np.ndarray, np.ndarray]:
        """OpenCV extrinsics of the camera: ``(R, t)`` with ``x_cam = R @ x_world + t``.

        ``R`` is 3x3 and ``t`` has shape (3,), in metres; the camera frame is OpenCV's
        (x right, y down, z forward).
        """
        pos = self.data.cam_xpos[self.camera_id]
        mat = self.data.cam_xmat[self.camera_id].reshape(3, 3)
        r_cv = np.diag([1.0, -1.0, -1.0]) @ mat.T
        return r_cv, -r_cv @ pos

    def site_positions(self, names: list[str] | str | None = None) -> np.ndarray:
        """World positions (metres) of the named sites (all sites if None), shape (N, 3).

        A single name may be given as a string.
        """
        if names is None:
            return self.data.site_xpos.copy()
        if isinstance(names, str):
            names = [names]  # not its characters
        if not isinstance(names, list | tuple) or not all(isinstance(n, str) for n in names):
            raise EndoservoError(
                f"sites={names!r} is not a list of site names; valid: e.g. ['tip']"
            )
        ids = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, n) for n in names]
        if min(ids, default=0) < 0:  # -1 would silently index the last site
            unknown = [n for n, i in zip(names, ids, strict=True) if i < 0]
            valid = [self.model.site(i).name for i in range(self.model.nsite)]
            raise EndoservoError(f"unknown site(s) {unknown}; valid: {', '.join(valid)}")
        return self.data.site_xpos[ids].copy()
