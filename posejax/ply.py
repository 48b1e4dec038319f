"""The PLY codec: coloured point clouds on disk (points.ply, dense/points.ply).

posejax writes one layout, binary little-endian x, y, z float32 and red,
green, blue uint8, read back without a dependency. Any other PLY a user
brings (ASCII, float64, a mesh's vertices) is read through trimesh.
"""

from __future__ import annotations

import pathlib

import numpy as np

from posejax import atomic

_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"),
                   ("green", "u1"), ("blue", "u1")])
_HEADER = ("ply\nformat binary_little_endian 1.0\nelement vertex {n}\n"
           "property float x\nproperty float y\nproperty float z\n"
           "property uchar red\nproperty uchar green\nproperty uchar blue\n"
           "end_header\n")
_END = b"end_header\n"


class PlyError(ValueError):
  """A PLY file that is missing or cannot be read; the message names it."""


def write(path, xyz, rgb) -> None:
  """Writes coloured points all or nothing (xyz [N, 3], rgb uint8 [N, 3])."""
  xyz = np.asarray(xyz, np.float32).reshape(-1, 3)
  rgb = np.asarray(rgb, np.uint8).reshape(-1, 3)
  if len(xyz) != len(rgb):
    raise ValueError(f"{path}: {len(xyz)} points but {len(rgb)} colours")
  rec = np.empty(len(xyz), _DTYPE)
  rec["x"], rec["y"], rec["z"] = xyz.T
  rec["red"], rec["green"], rec["blue"] = rgb.T
  with atomic.writing(path) as f:
    f.write(_HEADER.format(n=len(xyz)).encode())
    f.write(rec.tobytes())


def read(path) -> tuple[np.ndarray, np.ndarray]:
  """(xyz float32 [N, 3], rgb uint8 [N, 3]); grey where a file has no
  colours."""
  path = pathlib.Path(path)
  if not path.exists():
    raise PlyError(f"{path}: no such file")
  data = path.read_bytes()
  end = data.find(_END)
  if not data.startswith(b"ply") or end < 0:
    raise PlyError(f"{path}: not a PLY file")
  header = data[:end + len(_END)].decode("ascii", "replace")
  lines = header.splitlines()
  n_line = next((h for h in lines if h.startswith("element vertex")), None)
  if n_line is not None:
    n = int(n_line.split()[2])
    if header == _HEADER.format(n=n):
      body = data[end + len(_END):]
      if len(body) < n * _DTYPE.itemsize:
        raise PlyError(f"{path}: truncated ({len(body)} bytes for {n} points)")
      rec = np.frombuffer(body, _DTYPE, count=n)
      return (np.stack([rec["x"], rec["y"], rec["z"]], -1),
              np.stack([rec["red"], rec["green"], rec["blue"]], -1))
  return _read_any(path)


def read_points(path, max_points: int | None = None, seed: int = 0,
                error=PlyError) -> tuple[np.ndarray, np.ndarray]:
  """A cloud to compute with or draw: (xyz float64 [N, 3], rgb uint8 [N, 3]).

  With max_points, a random subset of at most that many (seeded, so a
  figure redraws the same); a file that cannot be read raises `error`, the
  caller's own error class, naming it.
  """
  try:
    xyz, rgb = read(path)
  except PlyError as e:
    raise error(str(e)) from None
  xyz = xyz.astype(np.float64)
  if max_points is not None and len(xyz) > max_points:
    keep = np.random.default_rng(seed).choice(len(xyz), max_points,
                                              replace=False)
    xyz, rgb = xyz[keep], rgb[keep]
  return xyz, rgb


def _read_any(path: pathlib.Path) -> tuple[np.ndarray, np.ndarray]:
  import trimesh  # pylint: disable=g-import-not-at-top
  try:
    geom = trimesh.load(path, process=False)
  except Exception as e:  # pylint: disable=broad-except  # trimesh raises many
    raise PlyError(f"{path}: not a readable PLY "
                   f"({type(e).__name__}: {e})") from None
  vertices = getattr(geom, "vertices", None)
  if vertices is None:
    raise PlyError(f"{path}: holds no vertices")
  xyz = np.asarray(vertices, np.float32).reshape(-1, 3)
  colors = getattr(geom, "colors", None)
  if colors is None or len(colors) != len(xyz):
    colors = getattr(getattr(geom, "visual", None), "vertex_colors", None)
  if colors is None or len(colors) != len(xyz):
    colors = np.full((len(xyz), 3), 200, np.uint8)
  return xyz, np.asarray(colors)[:, :3].astype(np.uint8)
