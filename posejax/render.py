"""Headless rendering with pyrender: one camera model for every stage.

Procedural captures, synthesized photos and fidelity checks all render
through `Renderer`, so a pose in the conventions of docs/conventions.md
(R_WC, camera centre p, OpenCV camera axes) and pinhole intrinsics mean the same pixels
everywhere. EGL is the default platform: Mesa's llvmpipe on a CPU machine,
the NVIDIA driver on a GPU one.
"""

from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np  # pylint: disable=g-import-not-at-top,wrong-import-position

from posejax import geometry  # pylint: disable=wrong-import-position
from posejax.camera import Pinhole  # pylint: disable=wrong-import-position


def gl_camera_pose(r_wc, p) -> np.ndarray:
  """4x4 camera-to-world in OpenGL camera axes, as pyrender wants it."""
  pose = np.eye(4)
  pose[:3, :3] = geometry.opengl_from_opencv(np.asarray(r_wc, np.float64))
  pose[:3, 3] = p
  return pose


_LIVE: set = set()  # open Renderers, see Renderer.close


class Renderer:
  """An offscreen pyrender renderer for one camera size.

  `scene` is a pyrender.Scene the caller built (meshes, point clouds,
  lights); `render` moves one camera through it. Reuse one Renderer for many
  frames: creating the GL context costs far more than a frame.
  """

  def __init__(self, cam: Pinhole, znear: float = 0.05, zfar: float = 1000.0,
               point_size: float = 1.0):
    import pyrender  # pylint: disable=g-import-not-at-top
    self._pyrender = pyrender
    self.cam = cam
    self._camera = pyrender.IntrinsicsCamera(cam.fx, cam.fy, cam.cx, cam.cy,
                                             znear=znear, zfar=zfar)
    self._gl = pyrender.OffscreenRenderer(cam.width, cam.height,
                                          point_size=point_size)
    self._node = None
    self._scene = None
    _LIVE.add(self)

  def render(self, scene, r_wc, p, flat: bool = False,
             bg_color=(0, 0, 0, 0)) -> tuple[np.ndarray, np.ndarray]:
    """Returns (rgb uint8 [H, W, 3], depth float32 [H, W], 0 where empty).

    flat=True renders vertex/texture colours unlit (point clouds, fidelity
    checks); otherwise the scene's lights shade it.
    """
    pyrender = self._pyrender
    if self._scene is not scene:
      if self._scene is not None and self._node is not None:
        self._scene.remove_node(self._node)
      self._node = scene.add(self._camera, pose=gl_camera_pose(r_wc, p))
      self._scene = scene
    else:
      scene.set_pose(self._node, gl_camera_pose(r_wc, p))
    scene.bg_color = bg_color
    flags = pyrender.RenderFlags.FLAT if flat else pyrender.RenderFlags.NONE
    color, depth = self._gl.render(scene, flags=flags)
    return np.ascontiguousarray(color[..., :3]), depth

  def close(self) -> None:
    if self._gl is None:
      return
    if self._scene is not None and self._node is not None:
      self._scene.remove_node(self._node)
    _LIVE.discard(self)
    platform = getattr(self._gl, "_platform", None)
    if _LIVE and hasattr(platform, "_egl_display"):
      # EGL hands every renderer the same display, and pyrender's delete()
      # ends with eglTerminate(display), which kills the contexts of all
      # other live renderers (seen here: EGL_BAD_DISPLAY in the next one).
      # So while others live, free only this renderer's context.
      from OpenGL.EGL import eglDestroyContext  # pylint: disable=g-import-not-at-top
      platform.make_current()
      self._gl._renderer.delete()  # pylint: disable=protected-access
      platform.make_uncurrent()
      eglDestroyContext(platform._egl_display, platform._egl_context)  # pylint: disable=protected-access
      # With both handles gone, pyrender's finalizers have nothing to end.
      platform._egl_context = platform._egl_display = None  # pylint: disable=protected-access
    else:
      self._gl.delete()
    self._gl = None

  def __enter__(self):
    return self

  def __exit__(self, *exc):
    self.close()
