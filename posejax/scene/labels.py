"""labels/*.csv: one pose per image, `name,x,y,z,qw,qx,qy,qz,pitch,yaw,roll`.

World frame, camera centre, R_CW quaternion and the paper's Euler angles
(see posejax/geometry.py). Written to a temporary name and renamed.
"""

from __future__ import annotations

import csv
import pathlib

import numpy as np

from posejax import atomic
from posejax import geometry

HEADER = ("name",) + geometry.LABEL_COLUMNS


class LabelsError(ValueError):
  """A labels file that is missing or malformed."""


def file_for(folder, name: str, suffix: str, source) -> pathlib.Path:
  """folder / (name + suffix), refusing a name that would leave folder.

  Image names come from files a user brings (a labels CSV, a pose file);
  "../x" or "/etc/x" must not become a path outside the output folder.
  Sub-folders inside it are fine (7-Scenes names are "seq-01/frame-000000").
  """
  parts = pathlib.PurePosixPath(name).parts
  if (not name or "\\" in name or "\0" in name or name.startswith("/")
      or any(part in ("..", ".") for part in parts)):
    raise LabelsError(f"{source}: image name {name!r} is not a relative "
                      "name inside the output folder (no '..', no leading "
                      "'/'); rename it")
  return pathlib.Path(folder) / f"{name}{suffix}"


def write(path, names, rows: np.ndarray) -> None:
  """Writes names and [N, 10] label rows (geometry.label_from_pose)."""
  path = pathlib.Path(path)
  rows = np.asarray(rows, np.float64)
  names = list(names)
  if rows.shape != (len(names), len(geometry.LABEL_COLUMNS)):
    raise LabelsError(f"{path}: {len(names)} names but rows {rows.shape}")
  with atomic.writing(path, "w", newline="") as f:
    writer = csv.writer(f)
    writer.writerow(HEADER)
    for name, row in zip(names, rows):
      writer.writerow([name] + [f"{v:.9g}" for v in row])


def write_poses(path, names, r_wc, p) -> None:
  """Writes poses given as R_WC [N, 3, 3] and camera centres [N, 3]."""
  write(path, names, geometry.label_from_pose(np.asarray(r_wc), np.asarray(p)))


def read(path) -> tuple[list[str], np.ndarray]:
  """Returns (names, [N, 10] float64 rows)."""
  path = pathlib.Path(path)
  if not path.exists():
    raise LabelsError(f"{path} does not exist")
  with open(path, newline="") as f:
    reader = csv.reader(f)
    header = tuple(next(reader, ()))
    if header != HEADER:
      raise LabelsError(f"{path}: header {','.join(header)!r}, expected "
                        f"{','.join(HEADER)!r}")
    names, rows = [], []
    for lineno, record in enumerate(reader, start=2):
      if len(record) != len(HEADER):
        raise LabelsError(f"{path}:{lineno}: {len(record)} fields, expected "
                          f"{len(HEADER)}")
      try:
        rows.append([float(v) for v in record[1:]])
      except ValueError as e:
        raise LabelsError(f"{path}:{lineno}: {e}") from None
      names.append(record[0])
  return names, np.asarray(rows, np.float64).reshape(-1, len(HEADER) - 1)
