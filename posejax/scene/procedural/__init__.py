"""Built-in procedural places and their hand-held video captures.

Two places, `stadium` and `courtyard`, are generated from a seed with no
download; `make_capture` renders a walk through one as an H.264 video with
its true poses, and `render_views` renders the true scene at any poses
(robustness under noon / overcast / dusk, fidelity checks of synthesis).
See docs/procedural.md.
"""

import numpy as np

from posejax.scene.procedural.capture import PRESETS
from posejax.scene.procedural.capture import SCENES
from posejax.scene.procedural.capture import build_place
from posejax.scene.procedural.capture import make_capture
from posejax.scene.procedural.capture import phone_camera
from posejax.scene.procedural.capture import render_views
from posejax.scene.procedural.capture import walk_poses
from posejax.scene.procedural.lighting import LIGHTINGS


def is_free(scene: str, seed, points):
  """[N, 3] world points -> [N] bool: inside the open area and outside every
  building, stand, board, post and tree (the ground-truth free space)."""
  return build_place(scene, seed).is_free(points)


def inside_obstacle(scene: str, seed, points):
  """[N, 3] world points -> [N] bool: inside a building/stand/tree/..."""
  return build_place(scene, seed).obstacles.inside(points)


def ground_height(scene: str, seed, xy):
  """Ground height (metres) at [..., 2] world xy: the plane z = 0 in both
  places (so this needs no build)."""
  del seed
  if scene not in SCENES:
    raise ValueError(f"unknown scene {scene!r}; choose from {sorted(SCENES)}")
  return np.zeros(np.asarray(xy).shape[:-1])


__all__ = ["PRESETS", "SCENES", "LIGHTINGS", "build_place", "make_capture",
           "phone_camera", "render_views", "walk_poses", "is_free",
           "inside_obstacle", "ground_height"]
