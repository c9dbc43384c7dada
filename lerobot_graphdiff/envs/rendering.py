"""Offscreen frames of a MuJoCo camera for eval videos, set up for fast software (llvmpipe) rendering.

robosuite's own offscreen renderer is not used: it has no switch for the expensive render options, and it is
rebuilt (~2.5 s) at every hard reset, even when no frame is ever rendered.
"""

from __future__ import annotations

import atexit
import weakref

import numpy as np

_open_renderers: weakref.WeakSet = weakref.WeakSet()


def _close_open_renderers() -> None:
    for renderer in list(_open_renderers):
        renderer.close()


def _track(renderer) -> None:
    """Close ``renderer`` at exit if nobody did. Registered after MuJoCo's EGL module has registered its own
    exit hook (which terminates the display), so it runs first; a renderer left to garbage collection at exit
    fails with EGL_NOT_INITIALIZED."""
    if not _open_renderers:
        atexit.unregister(_close_open_renderers)
        atexit.register(_close_open_renderers)
    _open_renderers.add(renderer)


class CameraRenderer:
    """Upright uint8 (height, width, 3) frames of a named camera; the GL context is made on the first frame.

    The underlying ``mujoco.Renderer`` is rebuilt whenever it is handed a different model (robosuite makes a
    new one at every hard reset). Reflections, skybox and antialiasing are off unless asked for: together they
    make llvmpipe rendering ~3-4x slower for little visible change. Collision geoms are hidden, as robosuite
    does.
    """

    def __init__(
        self, width: int, height: int, reflection: bool = False, skybox: bool = False, antialiasing: bool = False
    ):
        self.width, self.height = width, height
        self.reflection, self.skybox, self.antialiasing = reflection, skybox, antialiasing
        self._renderer = None
        self._scene_option = None

    def _renderer_for(self, model):
        import mujoco

        if self._renderer is not None and self._renderer.model is model:
            return self._renderer
        self.close()
        # Rendering-only model settings: the offscreen buffer size and MSAA samples, read when the context is made.
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        if not self.antialiasing:
            model.vis.quality.offsamples = 0
        self._renderer = mujoco.Renderer(model, height=self.height, width=self.width)
        _track(self._renderer)
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = int(self.reflection)
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = int(self.skybox)
        self._scene_option = mujoco.MjvOption()
        self._scene_option.geomgroup[0] = 0
        return self._renderer

    def render(self, model, data, camera: str) -> np.ndarray:
        """A frame of ``camera`` (a ``mujoco.MjModel`` and ``MjData``); row 0 is the top of the image."""
        renderer = self._renderer_for(model)
        renderer.update_scene(data, camera=camera, scene_option=self._scene_option)
        return renderer.render()  # mujoco.Renderer already flips OpenGL's bottom-up rows

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            _open_renderers.discard(self._renderer)
            self._renderer = None
