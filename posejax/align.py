"""The SfM -> world similarity: z up (gravity), metres where a scale is known.

Two ways to find it, as in the paper's pipeline:
- `from_true_poses` (used) / `from_true_centres` (Umeyama, kept for
  comparison): against known poses (procedural scenes, imported
  transforms.json / COLMAP models) -- the paper's differential-GPS
  analogue; the world frame is then theirs.
- `from_gravity`: a hand-held camera's image-up axes average to world up
  over a walk; the densest horizontal layer of points below the cameras is
  the ground, and the cameras' height above it sets the scale from
  `camera_height`. Yaw is free: the first mapped camera looks along +y.
  The origin is the centroid of the mapping cameras (DESIGN.md).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from posejax import geometry


class AlignError(ValueError):
  """No usable alignment could be found; the message says what to pass."""


@dataclasses.dataclass
class Alignment:
  """x_world = scale * R @ x_sfm + t."""
  scale: float
  R: np.ndarray  # pylint: disable=invalid-name
  t: np.ndarray
  method: str
  metric: bool
  info: dict = dataclasses.field(default_factory=dict)

  def apply(self, r_wc, p):
    """Poses (R_WC, centre) in SfM coordinates -> world."""
    return geometry.apply_sim3(self.scale, self.R, self.t, r_wc, p)

  def points(self, xyz):
    return self.scale * np.asarray(xyz) @ self.R.T + self.t

  def to_dict(self) -> dict:
    return {"scale": float(self.scale), "R": self.R.tolist(),
            "t": self.t.tolist(), "method": self.method,
            "metric": bool(self.metric), **self.info}


def from_true_centres(sfm_centres, true_centres, metric: bool = True,
                      method: str = "umeyama_true_poses") -> Alignment:
  """Sim(3) taking SfM camera centres onto the known ones."""
  sfm_centres = np.asarray(sfm_centres, np.float64)
  true_centres = np.asarray(true_centres, np.float64)
  try:
    s, rot, t = geometry.umeyama_sim3(sfm_centres, true_centres)
  except ValueError as e:
    raise AlignError(f"cannot align to the true poses: {e}") from None
  resid = geometry.position_error_m(s * sfm_centres @ rot.T + t, true_centres)
  return Alignment(s, rot, t, method, metric, {
      "num_correspondences": int(len(sfm_centres)),
      "residual_median": float(np.median(resid)),
      "residual_max": float(np.max(resid))})


def from_true_poses(sfm_r_wc, sfm_centres, true_r_wc, true_centres,
                    metric: bool = True,
                    method: str = "sim3_true_poses") -> Alignment:
  """Sim(3) from known full poses: rotation from the orientations, scale and
  translation from the centres.

  Umeyama on centres alone leaves the rotation about the path poorly
  determined when the path is short or nearly straight (measured on the
  tiny stadium walk: a constant 0.85 deg rotation error in every label);
  each camera's R_true R_sfm^T is a direct measurement of it.
  """
  sfm_r_wc = np.asarray(sfm_r_wc, np.float64)
  true_r_wc = np.asarray(true_r_wc, np.float64)
  x = np.asarray(sfm_centres, np.float64)
  y = np.asarray(true_centres, np.float64)
  if len(x) < 2:
    raise AlignError(f"cannot align to the true poses: {len(x)} common "
                     "cameras, need >= 2")
  # Chordal mean of the per-camera rotations: nearest rotation to their sum.
  u, _, vt = np.linalg.svd((true_r_wc @ np.swapaxes(sfm_r_wc, -1, -2)).sum(0))
  rot = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
  xc, yc = x - x.mean(0), y - y.mean(0)
  denom = (xc ** 2).sum()
  if denom < 1e-20:
    raise AlignError("cannot align to the true poses: the SfM camera "
                     "centres coincide")
  s = float(((xc @ rot.T) * yc).sum() / denom)
  t = y.mean(0) - s * rot @ x.mean(0)
  resid = geometry.position_error_m(s * x @ rot.T + t, y)
  rot_resid = geometry.rotation_error_deg(rot @ sfm_r_wc, true_r_wc)
  info = {"num_correspondences": int(len(x)),
          "residual_median": float(np.median(resid)),
          "residual_max": float(np.max(resid)),
          "rotation_residual_median_deg": float(np.median(rot_resid))}
  try:
    umeyama = from_true_centres(x, y)
    info["umeyama_centres_residual_median"] = umeyama.info["residual_median"]
  except AlignError:
    pass
  return Alignment(s, rot, t, method, metric, info)


def _fit_ground(points, up, camera_level, camera_sway, scale_hint):
  """The ground: the densest horizontal layer of points below the cameras.

  Gravity comes from the cameras (`up`); the ground only gives the height.
  A free RANSAC plane was tried first: on the stadium the field has few
  SIFT points and a sloped stand won (17 deg off with a 25 deg window, 10
  deg with 10), while the cameras' mean up was 0.4 deg from the truth
  (measured, docs/scenes.md). Walls spread over all heights and make no
  peak; the ground is the largest flat surface.

  Returns (offset d with up.x = d, number of points in the layer, tilt in
  degrees of a plane refitted to that layer, for the record) or None.
  """
  h = points @ up
  below = h[h < camera_level - 3 * camera_sway - 1e-3 * scale_hint]
  if len(below) < 30:
    return None
  width = 0.01 * scale_hint
  bins = np.arange(below.min(), below.max() + 2 * width, width)
  counts, edges = np.histogram(below, bins)
  counts = np.convolve(counts, [1, 1, 1], "same")  # a layer may straddle bins
  k = int(np.argmax(counts))
  centre = 0.5 * (edges[k] + edges[k + 1])
  layer = np.abs(h - centre) < 1.5 * width
  if layer.sum() < max(20, 0.03 * len(below)):
    return None
  pts = points[layer]
  n = np.linalg.svd(pts - pts.mean(0))[2][-1]
  tilt = float(np.rad2deg(np.arccos(min(1.0, abs(n @ up)))))
  return float(np.median(h[layer])), int(layer.sum()), tilt


def _rotation_to_z(up, forward):
  """Rotation taking `up` to +z and `forward`'s horizontal part to +y."""
  z = up / np.linalg.norm(up)
  f = forward - (forward @ z) * z
  if np.linalg.norm(f) < 1e-9:  # looking straight up or down
    f = np.cross(z, [1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.cross(
        z, [0.0, 1.0, 0.0])
  y = f / np.linalg.norm(f)
  x = np.cross(y, z)
  return np.stack([x, y, z])  # rows: world axes in SfM coordinates


def from_gravity(r_wc, centres, points, camera_height: float | None = None,
                 scale: float | None = None, seed: int = 0) -> Alignment:
  """Gravity-up alignment of an SfM model without known poses.

  r_wc [N, 3, 3] and centres [N, 3]: the mapping cameras in SfM coordinates;
  points [M, 3]: the sparse cloud. camera_height (metres above the fitted
  ground) or scale (metres per SfM unit) makes the result metric.
  """
  if camera_height is not None and scale is not None:
    raise AlignError("give --camera_height or --scale, not both")
  r_wc = np.asarray(r_wc, np.float64)
  centres = np.asarray(centres, np.float64)
  points = np.asarray(points, np.float64).reshape(-1, 3)
  ups = -r_wc[:, :, 1]  # image-up = minus the camera's y axis
  cam_up = ups.mean(0)
  if np.linalg.norm(cam_up) < 0.5:
    raise AlignError("the cameras' up vectors do not agree (not a hand-held "
                     "upright capture?); cannot find gravity")
  cam_up /= np.linalg.norm(cam_up)
  spread = np.median(np.linalg.norm(points - np.median(points, 0), axis=1)) \
      if len(points) else 1.0
  level = float(np.median(centres @ cam_up))
  sway = float(np.std(centres @ cam_up))
  ground = _fit_ground(points, cam_up, level, sway, spread)
  info = {"camera_up_sfm": cam_up.tolist()}
  up = cam_up
  height = None
  if ground is not None:
    d, count, tilt = ground
    height = level - d
    info.update({"ground_points": count, "ground_layer_tilt_deg": tilt,
                 "camera_height_sfm": height})
  rot = _rotation_to_z(up, r_wc[0][:, 2])
  if scale is not None:
    s, metric, how = float(scale), True, "scale given (--scale)"
  elif camera_height is not None:
    if height is None or height <= 0:
      raise AlignError("no ground layer found under the cameras, so "
                       "--camera_height cannot set the scale; pass --scale")
    s, metric = camera_height / height, True
    how = f"camera height {camera_height} m above the fitted ground"
  else:
    s, metric, how = 1.0, False, "none: SfM units (no --camera_height/--scale)"
  t = -s * rot @ centres.mean(0)
  info["scale_from"] = how
  if height is not None:
    info["ground_z"] = float(s * (d - up @ centres.mean(0)))
  method = "gravity_camera_up" + ("+ground" if ground is not None else "")
  return Alignment(s, rot, t, method, metric, info)
