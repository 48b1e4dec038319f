"""The SfM -> world similarity: z up (gravity), metres where a scale is known.

Two ways to find it, as in the paper's pipeline:
- `from_true_poses` (used) / `from_true_centres` (Umeyama, kept for
  comparison): against known poses (procedural scenes, imported
  transforms.json / COLMAP models) -- the paper's differential-GPS
  analogue; the world frame is then theirs.
- `from_gravity`: up from the cameras (`fitting.gravity_from_cameras`)
  checked against the dominant ground plane (`estimate_up`); the densest
  horizontal layer of points below the cameras is the ground, and the
  cameras' height above it sets the scale from `camera_height`. Yaw is free:
  the first mapped camera looks along +y. The origin is the centroid of the
  mapping cameras (docs/conventions.md).

`level` turns an imported frame whose z is not up (NeRF tools set "up" from
the mean image-up, which fails for cameras looking down at an object) into
a gravity-up one by the smallest rotation; the rotation is kept in
scene.json, so labels and exports can go back to the imported frame.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from posejax import geometry
from posejax.scene import fitting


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
    return fitting.apply_sim3(self.scale, self.R, self.t, r_wc, p)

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
    s, rot, t = fitting.umeyama_sim3(sfm_centres, true_centres)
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
  n = plane_normal(pts)
  tilt = float(np.rad2deg(np.arccos(min(1.0, abs(n @ up)))))
  return float(np.median(h[layer])), int(layer.sum()), tilt


def plane_normal(points) -> np.ndarray:
  """Unit normal of the least-squares plane through [N, 3] points (the
  covariance's least eigenvector: an SVD of the points would build N x N)."""
  centred = points - points.mean(0)
  return np.linalg.eigh(centred.T @ centred)[1][:, 0]


def _spread(points) -> float:
  """The median distance of the points from their median (a length scale)."""
  if len(points) == 0:
    return 1.0
  return float(np.median(np.linalg.norm(points - np.median(points, 0),
                                        axis=1))) or 1.0


def ground_plane(points, up, centres, max_tilt_deg: float = 15.0,
                 iterations: int = 400, seed: int = 0):
  """The dominant plane below the cameras within max_tilt_deg of `up`.

  RANSAC over the points under the lowest camera: a plane's support is its
  points within 1 % of the cloud's spread. Restricted to near-horizontal
  candidates, because walls, stands and the object a capture circles are
  planes too, and on the stadium a free plane chose a sloped stand (17 deg
  off, docs/scenes.md). Returns {"normal" (unit, along up), "offset" (d in
  n.x = d), "support", "fraction" (of the points below)} or None.
  """
  points = np.asarray(points, np.float64).reshape(-1, 3)
  up = np.asarray(up, np.float64) / np.linalg.norm(up)
  low = float(np.min(np.asarray(centres, np.float64) @ up))
  below = points[points @ up < low]
  if len(below) < 30:
    return None
  thr = 0.01 * _spread(points)
  cos_max = np.cos(np.deg2rad(max_tilt_deg))

  def near_horizontal(n, a):
    n = n * (np.sign(n @ up) or 1.0)
    return None if n @ up < cos_max else n

  best, best_count = _ransac_plane(below, thr, np.random.default_rng(seed),
                                   iterations, near_horizontal)
  if best is None or best_count < max(30, 0.05 * len(below)):
    return None
  n, d, support = _refit_plane(below, *best, thr, toward=up)
  return {"normal": n, "offset": d, "support": support,
          "fraction": support / len(below)}


def _ransac_plane(points, thr, rng, iterations, accept):
  """((normal, offset), support) of the plane through three random points
  that holds the most points within thr, among those `accept(n, a)` keeps:
  it returns the unit normal n (through point a) turned as wanted, or None.
  """
  best, best_count = None, 0
  for _ in range(iterations):
    a, b, c = points[rng.choice(len(points), 3, replace=False)]
    n = np.cross(b - a, c - a)
    if np.linalg.norm(n) < 1e-12:
      continue
    n = accept(n / np.linalg.norm(n), a)
    if n is None:
      continue
    count = int((np.abs(points @ n - n @ a) < thr).sum())
    if count > best_count:
      best, best_count = (n, float(n @ a)), count
  return best, best_count


def _refit_plane(points, n, d, thr, toward):
  """(normal, offset, support) refitted to the plane's support, twice (the
  support moves a bit), the normal kept on the side of `toward`."""
  for _ in range(2):
    inliers = points[np.abs(points @ n - d) < thr]
    centre = inliers.mean(0)
    n = plane_normal(inliers)
    n = n * (np.sign(n @ toward) or 1.0)
    d = float(n @ centre)
  return n, d, int((np.abs(points @ n - d) < thr).sum())


# Third singular value of the cameras' right axes over the first above
# which they are taken to roll freely: a level hand-held capture sways a
# few degrees (about sin(roll), under 0.1); the looking-down toy capture
# with rolls of -66 to +72 deg had 2.2 / 8.9.
ROLLING_RATIO = 0.15


def free_ground_plane(points, centres, r_wc, min_fraction: float = 0.2,
                      max_from_image_up_deg: float = 75.0,
                      iterations: int = 600, seed: int = 0):
  """The ground when the cameras cannot say where up is: the plane of the
  cloud with the most support that has every camera on one side and whose
  normal (turned toward the cameras) lies within max_from_image_up_deg of
  the cameras' mean image-up. The last rule keeps a wall from winning: a
  camera looks along a wall it sees, never with image-up through it, while
  the mean image-up of cameras looking down at a floor leans at most their
  pitch from its normal. None without a plane holding min_fraction of the
  points.
  """
  points = np.asarray(points, np.float64).reshape(-1, 3)
  centres = np.asarray(centres, np.float64).reshape(-1, 3)
  if len(points) < 30:
    return None
  mean_up = -np.asarray(r_wc, np.float64).reshape(-1, 3, 3)[:, :, 1].mean(0)
  mean_up /= max(np.linalg.norm(mean_up), 1e-12)
  cos_min = np.cos(np.deg2rad(max_from_image_up_deg))
  thr = 0.01 * _spread(points)

  def under_the_cameras(n, a):
    side = centres @ n - n @ a
    if not ((side > thr).all() or (side < -thr).all()):
      return None
    n = n if side[0] > 0 else -n
    return None if n @ mean_up < cos_min else n

  best, best_count = _ransac_plane(points, thr, np.random.default_rng(seed),
                                   iterations, under_the_cameras)
  if best is None or best_count < max(30, min_fraction * len(points)):
    return None
  n, d, support = _refit_plane(points, *best, thr, toward=best[0])
  return {"normal": n, "offset": d, "support": support,
          "fraction": support / len(points)}


def estimate_up(r_wc, centres, points, agree_deg: float = 3.0,
                seed: int = 0):
  """Gravity, from the cameras and the ground checked against each other.

  The cameras' up (`fitting.gravity_from_cameras`) holds for any hand-held
  capture; the ground plane is the sharper measurement when there is one
  (thousands of points, no hand shake), so it is used when the two agree
  within agree_deg, and the cameras' up otherwise (a sloped street, a
  table top that is not level). When the cameras roll freely their up
  means nothing, and the dominant plane under them decides
  (free_ground_plane). Returns (up [3], info for scene.json).
  """
  try:
    cam_up, info = fitting.gravity_from_cameras(r_wc)
  except ValueError as e:
    raise AlignError(f"cannot find gravity: {e}") from None
  info = {"cameras": info, "camera_up": cam_up.tolist()}
  sv = info["cameras"]["singular_values"]
  if sv[2] > ROLLING_RATIO * sv[0]:
    # The right axes do not share one plane: the camera rolled freely, so
    # their least singular vector is no up at all (a looking-down capture
    # came out 68 deg off its floor). The geometry decides instead.
    plane = free_ground_plane(points, centres, r_wc, seed=seed)
    if plane is not None:
      info["ground"] = {"normal": plane["normal"].tolist(),
                        "support": plane["support"],
                        "fraction": round(plane["fraction"], 4),
                        "angle_to_camera_up_deg": float(
                            fitting.angle_between_deg(plane["normal"],
                                                      cam_up))}
      info["source"] = "ground_plane_rolling_cameras"
      return plane["normal"], info
  plane = ground_plane(points, cam_up, centres, seed=seed)
  up, source = cam_up, "cameras"
  if plane is not None:
    angle = float(fitting.angle_between_deg(plane["normal"], cam_up))
    info["ground"] = {"normal": plane["normal"].tolist(),
                      "support": plane["support"],
                      "fraction_below_cameras": round(plane["fraction"], 4),
                      "angle_to_camera_up_deg": angle}
    if angle <= agree_deg:
      up, source = plane["normal"], "ground_plane"
  info["source"] = source
  return up, info


# An imported frame already within this of gravity is kept as is: the
# estimate's own error is a few tenths of a degree (tests/test_prepare.py),
# and re-levelling a level frame would only add it to every label.
LEVEL_MIN_DEG = 1.0


def level(alignment: Alignment, r_wc, centres, points,
          seed: int = 0) -> Alignment:
  """`alignment` followed by the smallest rotation that puts gravity on +z.

  r_wc, centres, points: the mapping cameras and the sparse cloud in SfM
  coordinates. The world frame `alignment` gives (an imported one) is kept
  when it is within LEVEL_MIN_DEG of gravity; either way info["level"]
  records the estimate and R_scene_from_imported.
  """
  r_w, c_w = alignment.apply(r_wc, centres)
  up, info = estimate_up(r_w, c_w, alignment.points(points), seed=seed)
  tilt = float(fitting.angle_between_deg(up, [0.0, 0.0, 1.0]))
  rot = fitting.rotation_between(up, [0.0, 0.0, 1.0])
  applied = tilt > LEVEL_MIN_DEG
  if not applied:
    rot = np.eye(3)
  info.update({"imported_tilt_deg": tilt, "applied": applied,
               "R_scene_from_imported": rot.tolist()})
  return Alignment(alignment.scale, rot @ alignment.R, rot @ alignment.t,
                   alignment.method + ("+level" if applied else ""),
                   alignment.metric, {**alignment.info, "level": info})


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
  up, up_info = estimate_up(r_wc, centres, points, seed=seed)
  spread = _spread(points)
  camera_level = float(np.median(centres @ up))
  sway = float(np.std(centres @ up))
  ground = _fit_ground(points, up, camera_level, sway, spread)
  info = {"up_sfm": up.tolist(), "up": up_info}
  height = None
  if ground is not None:
    d, count, tilt = ground
    height = camera_level - d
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
