"""The camera model every stage shares: pinhole intrinsics and projection.

Pixels are OpenCV/COLMAP's (principal point from the top-left corner, pixel
centres at integer + 0.5), the camera frame is geometry's (x right, y down,
z forward; docs/conventions.md). Beside the intrinsics and the projection
both ways: the pixel map a turn of the camera makes (training's turned
crops) and the rotation of a camera aimed at a point. Poses themselves, and
every rotation conversion, stay in posejax.geometry.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Pinhole:
  """Pinhole intrinsics in pixels, principal point from the top-left corner
  (OpenCV/COLMAP: pixel centres at integer + 0.5 of the continuous frame)."""
  width: int
  height: int
  fx: float
  fy: float
  cx: float
  cy: float

  @property
  def K(self) -> np.ndarray:  # pylint: disable=invalid-name
    return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]])

  def scaled(self, factor: float) -> "Pinhole":
    """The same camera imaging at `factor` times the resolution."""
    return Pinhole(round(self.width * factor), round(self.height * factor),
                   self.fx * factor, self.fy * factor, self.cx * factor,
                   self.cy * factor)

  def cropped(self, left: int, top: int, width: int, height: int) -> "Pinhole":
    return Pinhole(width, height, self.fx, self.fy, self.cx - left,
                   self.cy - top)

  def to_dict(self) -> dict:
    return dataclasses.asdict(self)

  @classmethod
  def from_dict(cls, d: dict) -> "Pinhole":
    return cls(int(d["width"]), int(d["height"]), float(d["fx"]),
               float(d["fy"]), float(d["cx"]), float(d["cy"]))


def project(cam: Pinhole, r_wc, p, points_w) -> np.ndarray:
  """World points [N, 3] -> pixel coordinates [N, 2] and depth [N]."""
  x_c = (np.asarray(points_w) - p) @ np.asarray(r_wc)  # = R_CW (X - p)
  uv = x_c[:, :2] / x_c[:, 2:3] * [cam.fx, cam.fy] + [cam.cx, cam.cy]
  return uv, x_c[:, 2]


def unproject(cam: Pinhole, r_wc, p, uv, depth) -> np.ndarray:
  """Pixel coordinates [N, 2] at camera-z depths [N] -> world points [N, 3]
  (project's inverse)."""
  uv, depth = np.asarray(uv, np.float64), np.asarray(depth, np.float64)
  x_c = np.stack([(uv[:, 0] - cam.cx) / cam.fx * depth,
                  (uv[:, 1] - cam.cy) / cam.fy * depth, depth], -1)
  return x_c @ np.asarray(r_wc).T + p


def turn_homography(k, turn):
  """[3, 3] intrinsics K, [..., 3, 3] turn -> [..., 3, 3] pixel map H.

  A camera turned about its centre sees a homography of what it saw: the
  turned image's pixel u shows the original's pixel H u (homogeneous, in
  the intrinsics' own pixel frame), H = K turn K^-1. Exact for every point
  the original saw, whatever its depth.
  """
  k = np.asarray(k, np.float64)
  return k @ np.asarray(turn) @ np.linalg.inv(k)


def look_at(eye, target, up=(0.0, 0.0, 1.0)):
  """R_WC of a camera at eye looking at target with image-up along `up`."""
  eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
  fwd = target - eye
  fwd = fwd / np.linalg.norm(fwd, axis=-1, keepdims=True)
  right = np.cross(fwd, up)
  right = right / np.linalg.norm(right, axis=-1, keepdims=True)
  down = np.cross(fwd, right)
  return np.stack([right, down, fwd], axis=-1)
