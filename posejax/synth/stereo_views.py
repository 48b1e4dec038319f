"""The train frames as dense stereo sees them: `Views`, and how they load.

Each frame is undistorted onto the scene's pinhole camera, shrunk to the
depth-map resolution and kept in grey (for matching) and colour (for the
fused cloud), with its pose; `relative` gives the pose between two of them.
Stereo (posejax.synth.stereo), fusion and meshing all work on Views.
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
from PIL import Image

from posejax import atomic, geometry, imaging
from posejax.camera import Pinhole
from posejax.scene import labels
from posejax.scene import scene_dir as sd
from posejax.synth.dense_config import DenseError


@dataclasses.dataclass
class Views:
  """The train frames at the depth-map resolution, with their poses."""
  names: list[str]
  cam: Pinhole          # working camera (depth-map size)
  grey: np.ndarray      # [N, H, W] float32 in [0, 1]
  rgb: np.ndarray       # [N, H, W, 3] uint8 (point colours)
  r_wc: np.ndarray      # [N, 3, 3]
  p: np.ndarray         # [N, 3]
  frame_paths: list[pathlib.Path]
  remap: np.ndarray | None  # stored frame -> scene pinhole (read_frame)


def read_frame(path: pathlib.Path, remap: np.ndarray | None) -> np.ndarray:
  """A stored frame resampled onto the scene's pinhole camera (bilinear)."""
  return imaging.undistort(np.asarray(Image.open(path).convert("RGB")), remap)


def frame_camera(scene_dir) -> tuple[Pinhole, np.ndarray | None]:
  """The scene's pinhole and the map that undistorts its stored frames onto
  it (None when they are already pinhole)."""
  try:
    scene = sd.SceneDir(scene_dir)
    cam, camera = scene.pinhole, scene.frame_camera
  except sd.SceneError as e:
    raise DenseError(str(e)) from None
  if camera is None:
    return cam, None
  try:
    return cam, imaging.undistort_map(camera, cam)
  except imaging.ImageError as e:
    raise DenseError(f"{scene_dir}/scene.json: {e}") from None


def load_views(scene_dir, long_side: int) -> Views:
  scene_dir = pathlib.Path(scene_dir)
  cam, remap = frame_camera(scene_dir)
  names, rows = labels.read(scene_dir / "labels" / "train.csv")
  if len(names) < 2:
    raise DenseError(f"{scene_dir}/labels/train.csv: {len(names)} frames; "
                     "dense stereo needs at least 2")
  r_wc, p = geometry.pose_from_label(rows)
  work = cam.scaled(long_side / max(cam.width, cam.height))
  scene = sd.SceneDir(scene_dir)  # frame_camera above: it exists
  grey, rgb, paths = [], [], []
  for name in names:
    path = atomic.inside(scene_dir / "frames", name,
                         scene_dir / "labels" / "train.csv", ".jpg", DenseError)
    if not path.exists():
      raise DenseError(f"{path}: frame listed in labels/train.csv is missing")
    try:
      scene.check_frame(path)
    except sd.SceneError as e:
      raise DenseError(str(e)) from None
    arr = read_frame(path, remap)
    if arr.shape[:2] != (cam.height, cam.width):
      raise DenseError(f"{path}: {arr.shape[1]}x{arr.shape[0]}, but "
                       f"scene.json's pinhole is {cam.width}x{cam.height} "
                       "and its camera entry does not map one to the other")
    small = np.asarray(Image.fromarray(arr).resize((work.width, work.height),
                                                   Image.Resampling.BOX))
    rgb.append(small)
    grey.append(small.astype(np.float32) @ [0.299, 0.587, 0.114] / 255.0)
    paths.append(path)
  return Views(names, work, np.stack(grey).astype(np.float32), np.stack(rgb),
               r_wc, p, paths, remap)


def relative(r_wc, p, i, j):
  """(R, t) with X_j = R X_i + t for camera coordinates of views i and j."""
  rot = r_wc[j].T @ r_wc[i]
  return rot, r_wc[j].T @ (p[i] - p[j])
