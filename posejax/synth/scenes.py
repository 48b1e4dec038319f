"""A scene directory as synthesis sees it, and the renderer it draws with.

posejax.synth.photos, .fidelity, .coverage and .oracle all render a
scene's dense model or sparse cloud with the square shard camera; this
module holds what they share, so that none of them imports a command.
"""

from __future__ import annotations

import dataclasses
import functools
import pathlib

import numpy as np

from posejax import ply
from posejax.camera import Pinhole
from posejax.render import Renderer
from posejax.scene import scene_dir as sd
from posejax.synth import dense, sampler


class SynthError(ValueError):
  """A scene directory or request synthesis cannot work with."""


@dataclasses.dataclass
class Scene:
  root: pathlib.Path
  meta: dict
  cam: Pinhole           # square shard camera
  unit: float            # scene units per "metre" (sampler.metre)
  metric: bool
  train_labels: np.ndarray

  @functools.cached_property
  def nearest_view(self) -> sampler.NearestView:
    return sampler.NearestView(self.train_labels)


def load_scene(scene_dir) -> Scene:
  try:
    scene = sd.SceneDir(scene_dir)
    cam = scene.shard_camera
  except sd.SceneError as e:
    raise SynthError(str(e)) from None
  _, rows = scene.labels("train")
  return Scene(scene.path, scene.meta, cam,
               sampler.metre(rows[:, :3], scene.metric), scene.metric, rows)


def single_sample_renderer(cam: Pinhole, unit: float,
                           point_size: float = 1.0) -> Renderer:
  """A Renderer whose framebuffer has no 4x multisampling.

  pyrender hard-codes 4x MSAA; on llvmpipe that made frames 2.5x slower
  (measured, docs/synthesis.md) for edges the shard resize softens anyway.
  The samples argument is forced to 0 only while this renderer creates its
  framebuffer (on its first frame); other renderers are untouched.
  """
  import pyrender  # pylint: disable=g-import-not-at-top
  import pyrender.renderer as pyrender_renderer  # pylint: disable=g-import-not-at-top
  r = Renderer(cam, znear=0.02 * unit, zfar=2000.0 * unit,
               point_size=point_size)
  orig = pyrender_renderer.glRenderbufferStorageMultisample
  pyrender_renderer.glRenderbufferStorageMultisample = (
      lambda target, samples, fmt, w, h: orig(target, 0, fmt, w, h))
  try:
    r.render(pyrender.Scene(), np.eye(3), np.zeros(3), flat=True)
  finally:
    pyrender_renderer.glRenderbufferStorageMultisample = orig
  return r


def sparse_scene(scene_dir):
  """The sparse SfM cloud (points.ply) as a pyrender scene of points."""
  import pyrender  # pylint: disable=g-import-not-at-top
  xyz, rgb = ply.read_points(pathlib.Path(scene_dir) / "points.ply",
                             error=dense.DenseError)
  scene = pyrender.Scene(ambient_light=(1.0, 1.0, 1.0))
  scene.add(pyrender.Mesh.from_points(xyz.astype(np.float32),
                                      colors=rgb.astype(np.float32) / 255.0))
  return scene


def model_scene(scene: Scene, kind: str, preset: str):
  if kind == "dense":
    return dense.ensure(scene.root, preset).pyrender_scene()
  if kind == "sparse":
    return sparse_scene(scene.root)
  raise SynthError(f"unknown model {kind!r} (dense or sparse)")


def photo_rng(seed: int, split: str, index: int) -> np.random.Generator:
  # Per photo, so a photo is the same whichever process renders it.
  return np.random.default_rng([seed, 0 if split == "train" else 1, index])
