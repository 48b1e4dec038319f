"""The fits a scene's world alignment is made of (posejax.scene.align).

The similarity between two point sets (Umeyama), applying one to poses,
world up as hand-held cameras show it, and the smallest rotation taking one
direction to another. They work on the numpy arrays SfM gives; the pose
conventions they follow, and every rotation conversion, are
posejax.geometry's (docs/conventions.md).
"""

from __future__ import annotations

import numpy as np


def umeyama_sim3(src, dst):
  """Least-squares similarity dst ~= s * R @ src + t (Umeyama 1991).

  src, dst: [N, 3]. Returns (s, R [3, 3], t [3]). Needs >= 3 points that are
  not collinear; raises ValueError otherwise.
  """
  src = np.asarray(src, np.float64)
  dst = np.asarray(dst, np.float64)
  if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
    raise ValueError(f"umeyama_sim3 needs two [N, 3] arrays, got {src.shape} "
                     f"and {dst.shape}")
  if len(src) < 3:
    raise ValueError(f"umeyama_sim3 needs >= 3 points, got {len(src)}")
  mu_s, mu_d = src.mean(0), dst.mean(0)
  xs, xd = src - mu_s, dst - mu_d
  var_s = (xs ** 2).sum() / len(src)
  cov = xd.T @ xs / len(src)
  u, d, vt = np.linalg.svd(cov)
  if var_s < 1e-20 or d[1] < 1e-12 * max(d[0], 1e-300):
    raise ValueError("umeyama_sim3: points are degenerate (coincident or "
                     "collinear); cannot determine a rotation")
  sign = np.eye(3)
  if np.linalg.det(u) * np.linalg.det(vt) < 0:
    sign[2, 2] = -1.0
  rot = u @ sign @ vt
  scale = np.trace(np.diag(d) @ sign) / var_s
  trans = mu_d - scale * rot @ mu_s
  return float(scale), rot, trans


def apply_sim3(s, rot, t, r_wc, p):
  """Moves poses (R_WC, p) by the similarity x -> s R x + t."""
  rot = np.asarray(rot)
  return rot @ np.asarray(r_wc), s * (np.asarray(p) @ rot.T) + np.asarray(t)


def rotation_between(a, b):
  """The smallest rotation R [3, 3] with R @ a along b (a, b: [3], any length)."""
  a = np.asarray(a, np.float64) / np.linalg.norm(a)
  b = np.asarray(b, np.float64) / np.linalg.norm(b)
  axis, cos = np.cross(a, b), float(np.clip(a @ b, -1.0, 1.0))
  if np.linalg.norm(axis) < 1e-12:
    if cos > 0:
      return np.eye(3)
    # Half a turn about any axis orthogonal to a.
    other = np.eye(3)[int(np.argmin(np.abs(a)))]
    axis = np.cross(a, other)
    axis /= np.linalg.norm(axis)
    return 2.0 * np.outer(axis, axis) - np.eye(3)
  k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]],
                [-axis[1], axis[0], 0.0]])
  return np.eye(3) + k + k @ k / (1.0 + cos)


def angle_between_deg(a, b):
  """Angle in degrees between vectors [..., 3]."""
  a, b = np.broadcast_arrays(np.asarray(a, np.float64),
                             np.asarray(b, np.float64))
  # atan2 of |a x b| and a.b: exact near 0 and 180, where arccos is not.
  return np.rad2deg(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1),
                               (a * b).sum(-1)))


def gravity_from_cameras(r_wc, parallel_ratio: float = 0.15):
  """World up as hand-held cameras [N, 3, 3] (R_WC) show it -> (up [3], info).

  A hand-held camera's image-right axis stays close to level (roll is
  small) however far it looks down, so up is the direction most orthogonal
  to all the right axes: the least singular vector of their stack. The mean
  image-up, which NeRF tools use, leans toward the object when the cameras
  look down at it from one side, and shrinks to cos(pitch) of a unit vector
  over a full orbit. When the right axes are nearly parallel (a walk in one
  direction: second singular value under `parallel_ratio` of the first),
  they only fix a plane; the mean image-up's projection into it is used.
  The sign is the one the image-up axes agree with.
  """
  r_wc = np.asarray(r_wc, np.float64).reshape(-1, 3, 3)
  right, image_up = r_wc[:, :, 0], -r_wc[:, :, 1]
  mean_up = image_up.mean(0)
  # Singular values and vectors of the [N, 3] stack from its 3x3 Gram
  # matrix (an SVD of the stack itself would build an N x N U).
  eig, vecs = np.linalg.eigh(right.T @ right)
  sv = np.sqrt(np.clip(eig[::-1], 0.0, None))
  vt = vecs[:, ::-1].T
  parallel = len(r_wc) < 2 or sv[1] < parallel_ratio * sv[0]
  if parallel:
    plane = vt[1:]
    up = plane.T @ (plane @ mean_up)
  else:
    up = vt[2] * np.sign(vt[2] @ mean_up or 1.0)
  norm = np.linalg.norm(up)
  if norm < 1e-9:
    raise ValueError("the cameras give no up direction (image-up axes "
                     "cancel out)")
  up = up / norm
  roll = 90.0 - angle_between_deg(right, up)  # each camera's right-axis tilt
  return up, {"method": ("mean_image_up_in_plane" if parallel
                         else "level_image_right"),
              "singular_values": [float(v) for v in sv],
              "mean_image_up_deg": float(angle_between_deg(mean_up, up)),
              "roll_rms_deg": float(np.sqrt(np.mean(roll ** 2)))}
