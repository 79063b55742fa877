"""A reusable offscreen MuJoCo render target (headless EGL on the CPU).

This is what ``mujoco.Renderer`` does, written against MuJoCo's public low-level API so
that one render pass can return colour and, when asked, depth (the renderers take the
instrument's coverage from the colour pass, which saves the depth readback; the tests
read depth to check that the two agree), and so that the image stays in OpenGL's
bottom-up row order: the lens remap (:mod:`endoservo.scene.lens`) folds the vertical
flip in at no cost.

Segmentation mode sets ``mjRND_SEGMENT`` and ``mjRND_IDCOLOR``, exactly as
``mujoco.Renderer.enable_segmentation_rendering`` does: every geom is drawn unlit in a
colour that encodes ``segid + 1`` (red channel = low byte) over a black background.
"""

from __future__ import annotations

import os

import mujoco  # MUJOCO_GL was set by endoservo.scene.__init__, which runs first
import numpy as np

# Pick the GL platform from MUJOCO_GL ourselves: if the user imported mujoco before
# endoservo.scene, mujoco.gl_context already chose GLFW (no display here) at that time.
_BACKEND = os.environ.get("MUJOCO_GL", "egl").strip().lower()
if _BACKEND == "egl":
    from mujoco.egl import GLContext
elif _BACKEND == "osmesa":
    from mujoco.osmesa import GLContext
else:
    from mujoco.gl_context import GLContext


class GLCanvas:
    """An offscreen framebuffer bound to one model and one fixed camera.

    Creating a canvas is expensive (a GL context and uploaded assets); reuse it.

    Parameters
    ----------
    model
        The model; its offscreen buffer size is set to ``size`` before the context is
        made (each context allocates its own buffer then, so one model can serve canvases
        of several sizes). A buffer larger than the viewport would cost clearing time.
    camera_id
        The fixed camera to render from.
    size
        ``(width, height)`` in pixels.
    segmentation
        Render segment-id colours instead of lit colours.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        camera_id: int,
        size: tuple[int, int],
        *,
        segmentation: bool = False,
    ) -> None:
        width, height = size
        glob = model.vis.global_
        glob.offwidth, glob.offheight = width, height
        self._model = model
        self._ctx = GLContext(width, height)
        self._ctx.make_current()
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scene = mujoco.MjvScene(model, maxgeom=max(64, 2 * model.ngeom))
        self._option = mujoco.MjvOption()
        self._option.sitegroup[:] = 0  # sites are bookkeeping, never drawn
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = camera_id
        self._rect = mujoco.MjrRect(0, 0, width, height)
        if segmentation:
            if model.ngeom >= 255:
                raise RuntimeError("segmentation masks assume fewer than 255 geoms")
            self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
            self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        self.size = (width, height)
        self.rgb = np.empty((height, width, 3), np.uint8)
        self.depth = np.empty((height, width), np.float32)

    def render(self, data: mujoco.MjData, *, depth: bool = False) -> None:
        """Render ``data``'s pose into :attr:`rgb` (and :attr:`depth` when asked).

        Both buffers are bottom-up (row 0 is the bottom of the image). Depth is OpenGL's
        window depth in [0, 1]; background pixels read 1.0.
        """
        self._ctx.make_current()
        mujoco.mjv_updateScene(
            self._model,
            data,
            self._option,
            None,
            self._camera,
            mujoco.mjtCatBit.mjCAT_ALL,
            self._scene,
        )
        mujoco.mjr_render(self._rect, self._scene, self._con)
        mujoco.mjr_readPixels(self.rgb, self.depth if depth else None, self._rect, self._con)

    def close(self) -> None:
        """Free the GL resources (also done at garbage collection)."""
        if getattr(self, "_con", None) is not None:
            self._ctx.make_current()
            self._con.free()
            self._con = None
        if getattr(self, "_ctx", None) is not None:
            self._ctx.free()
            self._ctx = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass
