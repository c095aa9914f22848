"""Offscreen MuJoCo rendering of one camera, upright, headless (EGL) where there is no display.

``MUJOCO_GL`` is set to ``"egl"`` when unset, before MuJoCo is imported. When something imported
``mujoco`` earlier with ``MUJOCO_GL`` unset (so MuJoCo picked GLFW) and there is no display, the first
render switches MuJoCo to EGL contexts instead of failing. Open render contexts are freed at exit,
before MuJoCo's own EGL clean-up.
"""

from __future__ import annotations

import atexit
import os
import sys
import weakref

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import gl_context  # noqa: E402

from ads_wrappers.envs import _EXPORTS  # noqa: E402

__all__ = [name for name, module in _EXPORTS.items() if module == "mujoco_render"]  # from the one list


UPSIDE_DOWN_CAMERAS: frozenset[str] = frozenset({"corner", "corner2", "corner3", "corner4"})
#: every camera of Meta-World's Sawyer scene (the same on every task; ``--camera`` takes one of them)
METAWORLD_CAMERAS: tuple[str, ...] = (
    "topview",
    "corner",
    "corner2",
    "corner3",
    "corner4",
    "behindGripper",
    "gripperPOV",
)
"""Meta-World cameras whose image "up" axis points downwards in the world (their renders come out
rolled by 180 degrees); their images are rotated by 180 degrees (not mirrored)."""


def _ensure_headless_gl() -> None:
    """Use EGL when MuJoCo fell back to GLFW only because it was imported before ``MUJOCO_GL`` was set.

    MuJoCo reads ``MUJOCO_GL`` once, at import. If it was unset then (e.g. ``metaworld`` imported before
    this module) on Linux without ``DISPLAY``, GLFW cannot open a context; EGL can.
    """
    unset_at_import = getattr(gl_context, "_MUJOCO_GL", None) == ""
    has_display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if not unset_at_import or has_display or sys.platform != "linux":
        return
    if getattr(gl_context.GLContext, "__module__", "") == "mujoco.egl":
        return
    try:  # here, not at the top: it binds PyOpenGL to EGL, wanted only in this case
        from mujoco.egl import GLContext as EGLContext
    except ImportError:  # e.g. PyOpenGL already bound to another platform
        return
    gl_context.GLContext = EGLContext


def apply_fast_render(model: mujoco.MjModel) -> None:
    """Turn off multisample anti-aliasing in ``model`` (read when a render context is created)."""
    model.vis.quality.offsamples = 0


_LIVE_RENDERERS: weakref.WeakSet[CameraRenderer] = weakref.WeakSet()
_CLEANUP_REGISTERED = False


def _close_live_renderers() -> None:
    """Free the open render contexts (EGL raises if they are freed after its display is gone)."""
    for renderer in list(_LIVE_RENDERERS):
        renderer.close()


def _track_renderer(renderer: CameraRenderer) -> None:
    """Remember an open renderer, to be closed at exit.

    The exit handler is registered after the first render context exists, hence after MuJoCo's
    own EGL handler, so that it runs before it (``atexit`` runs handlers last-in first-out).
    """
    global _CLEANUP_REGISTERED
    _LIVE_RENDERERS.add(renderer)
    if not _CLEANUP_REGISTERED:
        atexit.register(_close_live_renderers)
        _CLEANUP_REGISTERED = True


class CameraRenderer:
    """Offscreen renderer of one camera at one square size, returning upright uint8 RGB images.

    The OpenGL context is created on the first :meth:`render` call, so an environment that never
    renders needs none.

    :param model: the MuJoCo model
    :param camera: camera name
    :param size: image height and width in pixels
    :param fast: turn off shadows and reflections (multisampling is a model setting, see
        :func:`~ads_wrappers.envs.metaworld.make_metaworld_env`)
    """

    def __init__(self, model: mujoco.MjModel, camera: str, size: int, fast: bool = False) -> None:
        self.model = model
        self.camera = camera
        self.size = int(size)
        self.fast = fast
        self.upside_down = camera in UPSIDE_DOWN_CAMERAS
        self._renderer: mujoco.Renderer | None = None

    def _make_renderer(self) -> mujoco.Renderer:
        _ensure_headless_gl()
        renderer = mujoco.Renderer(self.model, self.size, self.size)
        if self.fast:
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        return renderer

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """Render the current state of ``data``.

        :param data: the MuJoCo data to render
        :return: ``(size, size, 3)`` uint8 image, right way up
        """
        if self._renderer is None:
            self._renderer = self._make_renderer()
            _track_renderer(self)
        self._renderer.update_scene(data, camera=self.camera)
        image = self._renderer.render()
        if self.upside_down:
            image = image[::-1, ::-1]
        return np.ascontiguousarray(image)

    def close(self) -> None:
        """Free the OpenGL context (if one was created)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        _LIVE_RENDERERS.discard(self)


def check_camera(model: mujoco.MjModel, camera: str | None) -> None:
    """Raise a ``ValueError`` when ``camera`` is not a camera of ``model``."""
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
    if camera not in names:
        raise ValueError(f"Unknown camera {camera!r}; this model has {names}.")
