"""Predicted camera poses as a small typed object, and the files they go to.

    poses = localizer.predict(["a.jpg", "b.jpg"])
    poses.positions        # [N, 3] camera centres, in poses.units
    poses.quaternions      # [N, 4] world-to-camera (qw, qx, qy, qz), qw >= 0
    poses.euler_deg        # [N, 3] the paper's (pitch, yaw, roll), degrees
    poses.to_csv("poses.csv")      # or .write(path, "cambridge" | "colmap")

Formats:
- csv: labels/*.csv columns, name,x,y,z,qw,qx,qy,qz,pitch,yaw,roll.
- cambridge: Cambridge Landmarks dataset_*.txt: `name x y z qw qx qy qz`,
  camera centre and world-to-camera quaternion, after three header lines.
- colmap: a COLMAP images.txt (IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME
  and an empty points line), t = -R_CW c; all images use CAMERA_ID 1.
  pycolmap writes it (posejax.scene.colmap_model).
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

from posejax import atomic
from posejax import geometry
from posejax.scene import colmap_model, labels

FORMATS = ("csv", "cambridge", "colmap")


@dataclasses.dataclass(frozen=True)
class Poses:
  """One pose per image: rows are geometry.LABEL_COLUMNS.

  frame: "scene" (prepare's gravity-up frame, z up) or "imported" (the
  frame of the poses the scene was prepared from). units: "m" when the
  scene is metric, else SfM's arbitrary unit.
  """
  names: list[str]
  rows: np.ndarray
  units: str = "m"
  frame: str = "scene"

  def __post_init__(self):
    rows = np.asarray(self.rows, np.float64)
    if rows.ndim != 2 or rows.shape[1] != len(geometry.LABEL_COLUMNS):
      raise ValueError(f"rows must be [N, {len(geometry.LABEL_COLUMNS)}], "
                       f"got {rows.shape}")
    if len(self.names) != len(rows):
      raise ValueError(f"{len(self.names)} names for {len(rows)} rows")
    object.__setattr__(self, "rows", rows)
    object.__setattr__(self, "names", list(self.names))

  def __len__(self) -> int:
    return len(self.rows)

  @property
  def positions(self) -> np.ndarray:
    return self.rows[:, :3]

  @property
  def quaternions(self) -> np.ndarray:
    return self.rows[:, 3:7]

  @property
  def euler_deg(self) -> np.ndarray:
    return self.rows[:, 7:10]

  @property
  def rotations(self) -> np.ndarray:
    """[N, 3, 3] R_WC (camera axes in the world: x right, y down, z ahead)."""
    return geometry.pose_from_label(self.rows)[0]

  def to_csv(self, path) -> None:
    self.write(path, "csv")

  def write(self, path, fmt: str = "csv") -> None:
    """Writes the poses in `fmt` to a temporary name, then renames."""
    write_rows(path, self.names, self.rows, fmt)


def write_rows(path, names, rows: np.ndarray, fmt: str) -> None:
  """Label rows in `fmt` (FORMATS) to `path`, atomically."""
  path = pathlib.Path(path)
  if fmt == "csv":
    labels.write(path, names, rows)
    return
  if fmt not in FORMATS:
    raise ValueError(f"unknown format {fmt!r}; use one of {FORMATS}")
  q = geometry.canonical_quat(rows[:, 3:7])
  if fmt == "colmap":
    t = geometry.colmap_t_from_center(geometry.matrix_from_quat(q), rows[:, :3])
    colmap_model.write_images_text(path, names, q, t)
    return
  lines = ["Visual Landmark Dataset V1",
           "ImageFile, Camera Position [X Y Z W P Q R]", ""]
  for name, row, qi in zip(names, rows, q):
    lines.append(" ".join([name] + [f"{v:.9g}" for v in (*row[:3], *qi)]))
  atomic.write_text(path, "\n".join(lines) + "\n")


def to_imported_frame(rows: np.ndarray, rot_scene_from_imported) -> np.ndarray:
  """Label rows in the scene's frame -> the imported poses' frame.

  prepare levels an imported frame whose z is not up by a rotation R with
  x_scene = R x_imported (scene.json alignment.level); this undoes it.
  """
  rot = np.asarray(rot_scene_from_imported, np.float64)
  r_wc, p = geometry.pose_from_label(rows)
  return geometry.label_from_pose(rot.T @ r_wc, p @ rot)
