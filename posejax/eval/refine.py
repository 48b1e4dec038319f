"""Render and refine: a predicted pose corrected against the dense model.

At query time (optional; the regressor alone is O(1)), `Refiner` wraps any
predictor (a trained run, a retrieval baseline): it renders the scene's
dense model at the predicted pose, matches SIFT features between the query
and the render (mutual nearest neighbours passing Lowe's ratio test), lifts
the render's matched features to 3D with the render's own depth, and solves
the query's pose from those 2D-3D matches (LO-RANSAC PnP with refinement,
pycolmap). The render starts from a pose near the truth, so it sees what the
query sees: the regressor only has to land in that basin. It runs
`iterations` times, each from the last answer; a query with too few
inliers keeps the pose it had, so refinement never makes an answer worse
than the regressor's by more than a wrong PnP with MIN_INLIERS inliers can.

Both images are upsampled by `upsample` before SIFT: a 128 px shard has too
few features at SIFT's finest scale. The cost per query (one render and two
SIFT extractions per iteration) is in evaluate's inference_ms_per_image.
"""

from __future__ import annotations

import numpy as np
from PIL import Image

from posejax import camera
from posejax import geometry
from posejax.camera import Pinhole

MIN_INLIERS = 15     # fewer: the query keeps the pose it had
MAX_ERROR_PX = 4.0   # RANSAC threshold at the upsampled resolution
RATIO = 0.8          # Lowe's ratio test


def ratio_matches(a: np.ndarray, b: np.ndarray, ratio: float = RATIO
                  ) -> tuple[np.ndarray, np.ndarray]:
  """Unit descriptors a [N, D], b [M, D] -> indices (ia, ib) of the mutual
  nearest neighbours whose nearest is ratio times nearer than the second."""
  if len(a) < 2 or len(b) < 2:
    return np.zeros(0, int), np.zeros(0, int)
  sim = a @ b.T
  best = np.argmax(sim, 1)
  top2 = -np.sort(-sim, 1)[:, :2]
  d1, d2 = (np.sqrt(np.maximum(2.0 - 2.0 * top2[:, k], 0.0)) for k in (0, 1))
  ok = (d1 < ratio * d2) & (np.argmax(sim, 0)[best] == np.arange(len(a)))
  return np.nonzero(ok)[0], best[ok]


class Refiner:
  """predictor(images) -> label rows, each refined against the dense model.

  Exposes the wrapped predictor's config, step, num_params and batch_size,
  so evaluate scores it as it would the predictor; `stats` holds, per
  query since the last reset, the inliers of its last accepted solve (0:
  kept the prediction).
  """

  eval_suffix = "_refined"  # evaluate writes eval/<split>_refined.json

  def __init__(self, predictor, iterations: int = 2, upsample: int = 2,
               scene_dir=None, preset: str | None = None):
    import pycolmap  # pylint: disable=g-import-not-at-top
    from posejax.synth import scenes  # pylint: disable=g-import-not-at-top
    pycolmap.logging.minloglevel = 2  # no per-call log lines
    self.predictor = predictor
    self.config = predictor.config
    self.step = getattr(predictor, "step", None)
    self.num_params = getattr(predictor, "num_params", 0)
    self.batch_size = getattr(predictor, "batch_size", 32)
    self.image_size = getattr(predictor, "image_size", None)
    self.iterations, self.upsample = iterations, upsample
    scene = scenes.load_scene(scene_dir or str(self.config.scene_dir))
    self._gl = scenes.model_scene(scene, "dense",
                                  preset or str(self.config.preset))
    c, k = scene.cam, upsample
    self.cam = Pinhole(c.width * k, c.height * k, c.fx * k, c.fy * k,
                       c.cx * k, c.cy * k)
    self._renderer = scenes.single_sample_renderer(self.cam, scene.unit)
    self._camera = pycolmap.Camera(
        model="PINHOLE", width=self.cam.width, height=self.cam.height,
        params=[self.cam.fx, self.cam.fy, self.cam.cx, self.cam.cy])
    self._sift = pycolmap.FeatureExtractor.create(
        pycolmap.FeatureExtractionOptions())
    self._pycolmap = pycolmap
    self.stats: list[int] = []

  def close(self) -> None:
    self._renderer.close()

  def _features(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    grey = Image.fromarray(np.asarray(rgb, np.uint8)).convert("L")
    if grey.size != (self.cam.width, self.cam.height):
      grey = grey.resize((self.cam.width, self.cam.height),
                         Image.Resampling.BICUBIC)
    keypoints, desc = self._sift.extract_from_uint8_array(
        np.ascontiguousarray(np.asarray(grey)))
    xy = np.array([[kp.x, kp.y] for kp in keypoints], np.float64).reshape(
        -1, 2)
    d = np.asarray(desc.data, np.float32).reshape(len(xy), 128)  # SIFT's
    return xy, d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-6)

  def _solve(self, query, label) -> tuple[np.ndarray, int]:
    """One render-match-PnP step from `label`: (new label, inliers), or
    (label, 0) where it cannot solve."""
    from posejax.synth import dense_model  # pylint: disable=g-import-not-at-top
    q_xy, q_desc = query
    r_wc, p = geometry.pose_from_label(label)
    dense_model.cull(self._gl, self.cam, r_wc, p)
    rgb, depth = self._renderer.render(self._gl, r_wc, p, flat=True)
    r_xy, r_desc = self._features(rgb)
    qi, ri = ratio_matches(q_desc, r_desc)
    pix = np.clip(r_xy[ri].astype(int), 0, [self.cam.width - 1,
                                            self.cam.height - 1])
    z = depth[pix[:, 1], pix[:, 0]]
    qi, ri, z = qi[z > 0], ri[z > 0], z[z > 0]
    if len(qi) < MIN_INLIERS:
      return label, 0
    points = camera.unproject(self.cam, r_wc, p, r_xy[ri], z)
    options = self._pycolmap.AbsolutePoseEstimationOptions()
    options.ransac.max_error = MAX_ERROR_PX
    res = self._pycolmap.estimate_and_refine_absolute_pose(
        q_xy[qi], points, self._camera, options)
    if res is None or res["num_inliers"] < MIN_INLIERS:
      return label, 0
    m = np.asarray(res["cam_from_world"].matrix())
    return (geometry.label_from_pose(*geometry.pose_from_colmap(
        m[:3, :3], m[:3, 3])), int(res["num_inliers"]))

  def refine(self, image: np.ndarray, label: np.ndarray) -> np.ndarray:
    query = self._features(image)
    inliers = 0
    for _ in range(self.iterations):
      label, got = self._solve(query, label)
      if not got:
        break
      inliers = got
    self.stats.append(inliers)
    return label

  def __call__(self, images) -> np.ndarray:
    images = np.asarray(images)
    start = np.asarray(self.predictor(images), np.float64)
    return np.stack([self.refine(im, row) for im, row in zip(images, start)])

  def summary(self) -> dict:
    s = np.asarray(self.stats)
    return {"iterations": self.iterations, "upsample": self.upsample,
            "refined_fraction": float(np.mean(s > 0)) if len(s) else 0.0,
            "median_inliers": float(np.median(s[s > 0])) if (s > 0).any()
            else 0.0}
