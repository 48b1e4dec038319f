"""labels/*.csv: one pose per image, `name,x,y,z,qw,qx,qy,qz,pitch,yaw,roll`.

World frame, camera centre, R_CW quaternion and the paper's Euler angles
(see posejax/geometry.py). Written to a temporary name and renamed.
"""

from __future__ import annotations

import csv
import hashlib
import math
import pathlib

import numpy as np

from posejax import atomic
from posejax import geometry

HEADER = ("name",) + geometry.LABEL_COLUMNS


class LabelsError(ValueError):
  """A labels file that is missing or malformed."""


def file_for(folder, name: str, suffix: str, source) -> pathlib.Path:
  """folder / (name + suffix), refusing a name that would leave folder
  (atomic.safe_name): image names come from files a user brings."""
  return atomic.inside(folder, name, source, suffix, LabelsError)


def sums_path(path) -> pathlib.Path:
  """The SHA-256 sidecar posejax writes beside each labels CSV."""
  path = pathlib.Path(path)
  return path.with_name(path.name + ".sha256")


def write(path, names, rows: np.ndarray) -> None:
  """Writes names and [N, 10] label rows (geometry.label_from_pose), and
  the file's SHA-256 beside it (sums_path), which read() checks: a label
  edited by hand or a flipped byte is named, not silently used."""
  path = pathlib.Path(path)
  rows = np.asarray(rows, np.float64)
  names = list(names)
  if rows.shape != (len(names), len(geometry.LABEL_COLUMNS)):
    raise LabelsError(f"{path}: {len(names)} names but rows {rows.shape}")
  # The old sum goes first: a kill between the two writes leaves labels
  # without a sum (unchecked), never new labels beside an old sum.
  sums_path(path).unlink(missing_ok=True)
  with atomic.writing(path, "w", newline="") as f:
    writer = csv.writer(f)
    writer.writerow(HEADER)
    for name, row in zip(names, rows):
      writer.writerow([name] + [f"{v:.9g}" for v in row])
  atomic.write_text(sums_path(path), _sha256(path) + "\n")


def _sha256(path) -> str:
  return hashlib.sha256(pathlib.Path(path).read_bytes()).hexdigest()


def _check_sum(path: pathlib.Path) -> None:
  sums = sums_path(path)
  if not sums.exists():  # a file a user brought: nothing to check against
    return
  if sums.read_text().strip() != _sha256(path):
    raise LabelsError(f"{path}: its checksum differs from {sums.name}, "
                      "written with it (edited by hand or corrupt); rerun "
                      "the command that wrote it, or delete the .sha256 "
                      "file to use the edited labels")


def write_poses(path, names, r_wc, p) -> None:
  """Writes poses given as R_WC [N, 3, 3] and camera centres [N, 3]."""
  write(path, names, geometry.label_from_pose(np.asarray(r_wc), np.asarray(p)))


def read(path) -> tuple[list[str], np.ndarray]:
  """Returns (names, [N, 10] float64 rows)."""
  path = pathlib.Path(path)
  if not path.exists():
    raise LabelsError(f"{path} does not exist")
  _check_sum(path)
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
        row = [float(v) for v in record[1:]]
      except ValueError as e:
        raise LabelsError(f"{path}:{lineno}: {e}") from None
      if not all(math.isfinite(v) for v in row):
        raise LabelsError(f"{path}:{lineno}: {record[0]!r} has a NaN or "
                          "infinite value")
      rows.append(row)
      names.append(atomic.safe_name(record[0], f"{path}:{lineno}",
                                    LabelsError))
  return names, np.asarray(rows, np.float64).reshape(-1, len(HEADER) - 1)
