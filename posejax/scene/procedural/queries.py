"""testC of a built-in place: photos of the true place taken off the path.

A user's photos are taken anywhere in the place, not on the walk the video
followed. `query_poses` steps off the capture path: from a random frame of
the capture it moves off the path (across the walking direction to either
side, up to 30 deg off the perpendicular) by one of OFFSETS_M, up or
down by up to HEIGHT_M, and turns the heading by one of TURNS_DEG (either
way) with a few degrees of extra pitch and roll. The offsets and turns are
stratified (every combination equally often) so the error can be read
against each. A pose is kept only when the camera stands in free space
(the place's own obstacles, with a margin) and the view holds the place:
at least MIN_SCENE_FRACTION of the pixels are not sky and their median
depth is at least MIN_MEDIAN_DEPTH_M (not a close-up of a wall).
"""

from __future__ import annotations

import numpy as np

from posejax import camera
from posejax import geometry
from posejax.scene.procedural import capture

OFFSETS_M = (0.0, 1.0, 2.0, 3.0, 4.0)
TURNS_DEG = (0.0, 10.0, 20.0, 30.0, 45.0)
HEIGHT_M = 0.4        # up or down from the path's height
EXTRA_PITCH_DEG = 8.0  # beyond the path frame's own
EXTRA_ROLL_DEG = 3.0
MIN_SCENE_FRACTION = 0.4
MIN_MEDIAN_DEPTH_M = 2.0
FREE_MARGIN_M = 0.3   # the camera keeps this far from every obstacle
# Queries per (offset, turn) combination, by preset.
PER_CELL = {"tiny": 1, "demo": 2, "paper": 6}
MAX_TRIES = 200       # per query, before the combination is given up


def _free(scene: str, seed: int, centre: np.ndarray) -> bool:
  ring = np.array([[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0],
                   [0, 0, 1], [0, 0, -1]], np.float64) * FREE_MARGIN_M
  return bool(np.all(capture.build_place(scene, seed).is_free(centre + ring)))


def _candidate(rng, path_r, path_p, offset, turn):
  i = int(rng.integers(len(path_p)))
  pyr = geometry.euler_from_matrix(path_r[i])
  # Across the path, not across the view: a walker looks sideways at the
  # structures, so a step across the view would stay on the walk.
  along = path_p[(i + 1) % len(path_p), :2] - path_p[i - 1, :2]
  side = np.arctan2(along[1], along[0]) + rng.choice([-1.0, 1.0]) * np.deg2rad(
      90.0 + rng.uniform(-30.0, 30.0))
  step = offset * np.array([np.cos(side), np.sin(side), 0.0])
  centre = path_p[i] + step + [0.0, 0.0, rng.uniform(-HEIGHT_M, HEIGHT_M)]
  pyr = pyr + [rng.uniform(-EXTRA_PITCH_DEG, EXTRA_PITCH_DEG),
               rng.choice([-1.0, 1.0]) * turn,
               rng.uniform(-EXTRA_ROLL_DEG, EXTRA_ROLL_DEG)]
  pyr[1] = geometry.wrap_deg(pyr[1])
  return geometry.matrix_from_euler(pyr), centre


def _shows_the_place(depth: np.ndarray) -> bool:
  seen = depth > 0
  return (seen.mean() >= MIN_SCENE_FRACTION
          and float(np.median(depth[seen])) >= MIN_MEDIAN_DEPTH_M)


def query_poses(scene: str, preset: str, seed: int, path: str,
                lighting: str, cam: camera.Pinhole):
  """Off-path poses and their renders of the true place.

  Returns (R_WC [N, 3, 3], p [N, 3], rgb uint8 [N, H, W, 3], info) with
  info {"offset_m": [N], "turn_deg": [N]} the nominal steps. Deterministic
  in (scene, preset, seed, path).
  """
  path_r, path_p = capture.walk_poses(scene, preset, seed, path)
  rng = np.random.default_rng([seed, 4711])
  rs, ps, images, offsets, turns, skipped = [], [], [], [], [], 0
  for _ in range(PER_CELL[preset]):
    for offset in OFFSETS_M:
      for turn in TURNS_DEG:
        for _ in range(MAX_TRIES):
          r, p = _candidate(rng, path_r, path_p, offset, turn)
          if p[2] < 0.3 or not _free(scene, seed, p):
            continue
          rgb, depth = capture.render_views(scene, seed, lighting, cam, r, p)
          if _shows_the_place(depth[0]):
            break
        else:
          skipped += 1
          continue
        rs.append(r)
        ps.append(p)
        images.append(rgb[0])
        offsets.append(offset)
        turns.append(turn)
  if not ps:
    raise ValueError(f"{scene}: no off-path pose in free space shows the "
                     "place")
  return (np.stack(rs), np.stack(ps), np.stack(images),
          {"offset_m": offsets, "turn_deg": turns, "skipped": skipped})
