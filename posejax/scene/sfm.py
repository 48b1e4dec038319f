"""Structure-from-Motion with pycolmap: train frames mapped, testA registered.

Everything here runs in a spawned child process (`reconstruct`): a process
that has imported pycolmap crashed in zlib when Pillow wrote a PNG
(docs/decisions.md, "Pitfalls"), so the parent, which writes images, never imports it. The child
returns plain numpy arrays.

Which pairs are matched is `posejax.scene.pairing`'s: every pair for small
captures (<= exhaustive_max train frames), else pose priors, the sequence
(a video, numbered file names) or retrieval by descriptors pooled from the
frames' own SIFT features, with loop closure: O(n) pairs.
"""

from __future__ import annotations

from concurrent import futures
import dataclasses
import multiprocessing
import os
import pathlib
import shutil
import time
from typing import Any

import numpy as np

from posejax import atomic
from posejax.scene import pairing

MIN_2D3D = 12  # fewer correspondences than this cannot give a reliable pose
MAPPERS = ("auto", "incremental", "global")
# auto maps this many train frames or more globally. On the stadium walk
# (docs/scenes.md) incremental mapping took 0.76x global's time at 89 train
# frames and 1.20x at 255; at 889 global mapped in 649 s.
GLOBAL_FROM = 250


class SfMError(RuntimeError):
  """Reconstruction failed; the message says why and what to try."""


@dataclasses.dataclass
class Options:
  max_image_size: int = 1600   # SIFT works on frames downscaled to this
  max_num_features: int = 4096
  overlap: int = 8             # sequential neighbours matched per frame
  loop_every: int = 10         # keyframe stride for loop-closure matching
  exhaustive_max: int = 30     # match all pairs up to this many train frames
  ordered: bool = True         # frames are a sequence (`order` is theirs)
  pairing: str = "auto"        # pairing.METHODS
  neighbours: int = 12         # pairs per image for poses / retrieval
  loop_k: int = 5              # loop closure: similar keyframes per keyframe
  fix_intrinsics: bool = False  # given intrinsics are exact (procedural)
  min_registered: float = 0.5  # fail below this fraction of train frames
  # Global bundle adjustment runs when the model has grown by this factor
  # in frames and in points since the last one (pycolmap's
  # ba_global_{frames,points}_ratio, default 1.1). At 286 frames 1.5 mapped
  # in 0.79x the time with the labels unchanged (docs/scenes.md); the
  # default stays pycolmap's until larger captures are measured.
  ba_global_ratio: float = 1.1
  # "incremental" (pycolmap's incremental_mapping: registers one frame at a
  # time, with global bundle adjustments as the model grows), "global"
  # (GLOMAP, pycolmap.global_mapping: rotation averaging, then all
  # positions at once, then one bundle adjustment) or "auto" (global from
  # GLOBAL_FROM train frames on). MAPPERS.
  mapper: str = "auto"
  num_threads: int = -1
  seed: int = 0


def pairs_for(train: list[str], test: list[str], order: list[str],
              opts: Options, poses: dict | None = None,
              descriptors=None) -> tuple[list[tuple[str, str]], str]:
  """(image pairs to match, the method used): train-train for mapping,
  test-train to register (posejax.scene.pairing)."""
  method = pairing.choose(len(train), opts.pairing, opts.ordered,
                          poses is not None, opts.exhaustive_max)
  return pairing.select(train, test, order, method, opts.overlap,
                        opts.neighbours, opts.loop_every, opts.loop_k,
                        poses, descriptors), method


def choose_mapper(num_train: int, mapper: str = "auto") -> str:
  """The mapper that runs: `mapper` itself unless it is auto."""
  if mapper not in MAPPERS:
    raise ValueError(f"mapper {mapper!r}: use one of {MAPPERS}")
  if mapper != "auto":
    return mapper
  return "global" if num_train >= GLOBAL_FROM else "incremental"


def reconstruct(frames_dir, sfm_dir, train: list[str], test: list[str],
                camera: dict | None, opts: Options,
                order: list[str] | None = None,
                poses: dict | None = None) -> dict[str, Any]:
  """Runs `_reconstruct` in a spawned child; raises SfMError on failure.

  poses: {name: (R_WC, centre)} priors for the "poses" pairing (any frame,
  any scale: only who is near whom is used).
  """
  ctx = multiprocessing.get_context("spawn")
  # An executor lets the child exit normally (a Pool terminates it, and
  # pycolmap's signal handler then prints a stack trace).
  # The child dies with this process: a killed prepare must not leave SfM
  # running, orphaned and blocked on the pipe back (issue 17.3).
  try:
    with futures.ProcessPoolExecutor(
        1, mp_context=ctx, initializer=atomic.die_with_parent,
        initargs=(os.getpid(),)) as pool:
      return pool.submit(_reconstruct, str(frames_dir), str(sfm_dir), train,
                         test, camera, opts, order or train + test,
                         poses).result()
  except futures.process.BrokenProcessPool:
    # COLMAP aborts the child (a C++ terminate) on a full disk: its SQLite
    # error is the line above; the cause is said here in one line.
    where = pathlib.Path(sfm_dir)
    while not where.exists() and where != where.parent:
      where = where.parent
    free = shutil.disk_usage(where).free
    if free < 64 * 2**20:
      raise SfMError(f"{sfm_dir}: SfM stopped: the disk is full "
                     f"({free / 2**20:.1f} MB free); free some space and "
                     "rerun") from None
    raise SfMError(f"{sfm_dir}: the SfM process died (COLMAP's own message, "
                   "if any, is above)") from None


def _descriptors(pycolmap, db_path, seed: int):
  """A callable {name: VLAD descriptor} over the database's SIFT features
  (pairing.vlad), for the names asked, one vocabulary for all of them."""
  def table(names):
    db = pycolmap.Database.open(db_path)
    try:
      ids = {im.name[:-4]: im.image_id for im in db.read_all_images()}
      desc = [np.asarray(db.read_descriptors(ids[n]).data) for n in names]
    finally:
      db.close()
    return dict(zip(names, pairing.vlad(desc, seed=seed)))
  return table


def _reconstruct(frames_dir, sfm_dir, train, test, camera, opts, order,
                 poses=None):
  import pycolmap  # pylint: disable=g-import-not-at-top
  from tqdm import tqdm  # pylint: disable=g-import-not-at-top
  # Fatal only: a failure is explained by SfMError's one line, and COLMAP's
  # own "Failed to create any sparse model" beside it only confused.
  pycolmap.logging.minloglevel = 3
  pycolmap.set_random_seed(opts.seed)
  sfm_dir = pathlib.Path(sfm_dir)
  sfm_dir.mkdir(parents=True, exist_ok=True)
  db_path = sfm_dir / "database.db"
  timings = {}
  names = train + test
  files = [f"{n}.jpg" for n in names]

  t0 = time.perf_counter()
  reader = pycolmap.ImageReaderOptions()
  if camera is not None:
    reader.camera_model = camera["model"]
    reader.camera_params = ",".join(f"{v:.12g}" for v in camera["params"])
  else:
    reader.camera_model = "SIMPLE_RADIAL"
  extraction = pycolmap.FeatureExtractionOptions()
  extraction.max_image_size = opts.max_image_size
  extraction.sift.max_num_features = opts.max_num_features
  extraction.num_threads = opts.num_threads
  # In chunks so that the progress bar moves; later chunks reuse the first
  # chunk's camera, so the capture keeps one camera.
  chunk = max(10, len(files) // 20)
  with tqdm(total=len(files), desc="sfm: SIFT", unit="frame",
            leave=False) as bar:
    for i in range(0, len(files), chunk):
      pycolmap.extract_features(db_path, frames_dir,
                                image_names=files[i:i + chunk],
                                camera_mode=pycolmap.CameraMode.SINGLE,
                                reader_options=reader,
                                extraction_options=extraction,
                                device=pycolmap.Device.cpu)
      if i == 0:
        db = pycolmap.Database.open(db_path)
        reader.existing_camera_id = db.read_all_cameras()[0].camera_id
        db.close()
      bar.update(len(files[i:i + chunk]))
  timings["features"] = time.perf_counter() - t0

  t0 = time.perf_counter()
  try:
    pairs, method = pairs_for(train, test, order, opts, poses,
                              _descriptors(pycolmap, db_path, opts.seed))
  except pairing.PairingError as e:
    raise SfMError(str(e)) from None
  timings["pairing"] = time.perf_counter() - t0
  t0 = time.perf_counter()
  (sfm_dir / "pairs.txt").write_text(
      "".join(f"{a}.jpg {b}.jpg\n" for a, b in pairs))
  matching = pycolmap.FeatureMatchingOptions()
  matching.num_threads = opts.num_threads
  # Matched in chunks only so that the progress bar moves.
  chunk = max(50, len(pairs) // 20)
  pair_path = sfm_dir / "pairs.chunk.txt"
  with tqdm(total=len(pairs), desc="sfm: matching", unit="pair",
            leave=False) as bar:
    for i in range(0, len(pairs), chunk):
      part = pairs[i:i + chunk]
      pair_path.write_text("".join(f"{a}.jpg {b}.jpg\n" for a, b in part))
      pycolmap.match_image_pairs(
          db_path, matching_options=matching,
          pairing_options=pycolmap.ImportedPairingOptions(
              match_list_path=str(pair_path)),
          device=pycolmap.Device.cpu)
      bar.update(len(part))
  pair_path.unlink()
  timings["matching"] = time.perf_counter() - t0

  t0 = time.perf_counter()
  models_dir = sfm_dir / "models"
  mapper = choose_mapper(len(train), opts.mapper)
  if mapper == "global":
    # GLOMAP has no per-frame callback: one bar step when it is done.
    with tqdm(total=1, desc="sfm: mapping (global)", leave=False) as bar:
      models = pycolmap.global_mapping(
          db_path, frames_dir, models_dir,
          global_mapping_options(pycolmap, train, opts))
      bar.update()
  else:
    with tqdm(total=len(train), desc="sfm: mapping", unit="frame",
              leave=False) as bar:
      models = pycolmap.incremental_mapping(
          db_path, frames_dir, models_dir,
          options=mapping_options(pycolmap, train, opts),
          next_image_callback=lambda: bar.update())
  timings["mapping"] = time.perf_counter() - t0
  if not models:
    raise SfMError(
        f"SfM found no initial pair among {len(train)} train "
        "frames (too few matches: identical, textureless or unrelated "
        "frames?); record the place moving slowly, so that each view "
        "overlaps the next by more than half, past textured surfaces")
  rec = max(models.values(), key=lambda r: r.num_reg_images())
  reg = {rec.image(i).name[:-4]: rec.image(i) for i in rec.reg_image_ids()}
  reg = {n: im for n, im in reg.items() if n in set(train)}
  if len(reg) < opts.min_registered * len(train):
    raise SfMError(
        f"SfM registered only {len(reg)} of {len(train)} train "
        f"frames (< {opts.min_registered:.0%}); the capture needs more "
        "overlap or texture")
  model_dir = sfm_dir / "0"
  model_dir.mkdir(exist_ok=True)
  rec.write(model_dir)

  t0 = time.perf_counter()
  test_poses, dropped = _register(pycolmap, db_path, rec, reg, test, tqdm)
  timings["register_testA"] = time.perf_counter() - t0

  cam = rec.camera(next(iter(reg.values())).camera_id)
  point_ids = list(rec.point3D_ids())
  xyz = np.array([rec.point3D(i).xyz for i in point_ids]).reshape(-1, 3)
  rgb = np.array([rec.point3D(i).color for i in point_ids],
                 np.uint8).reshape(-1, 3)
  err = np.array([rec.point3D(i).error for i in point_ids])
  out = {
      "train": {n: _pose(im.cam_from_world()) for n, im in reg.items()},
      "testA": test_poses,
      "testA_dropped": dropped,
      "unregistered": [n for n in train if n not in reg],
      "points_xyz": xyz, "points_rgb": rgb, "points_error": err,
      "camera": {"model": cam.model_name,
                 "params": [float(v) for v in cam.params],
                 "width": cam.width, "height": cam.height},
      "num_models": len(models),
      "num_pairs": len(pairs),
      "pairing": method,
      "mapper": mapper,
      "mean_reprojection_error_px":
          float(rec.compute_mean_reprojection_error()),
      "mean_track_length": float(rec.compute_mean_track_length()),
      "timings_s": timings,
      "pycolmap": pycolmap.__version__,
      "colmap": pycolmap.COLMAP_version,
  }
  out["pinhole"], out["undistort_map"] = _undistortion(pycolmap, cam)
  return out


def mapping_options(pycolmap, train: list[str], opts: Options):
  """pycolmap's incremental mapping options for these train frames."""
  pipeline = pycolmap.IncrementalPipelineOptions()
  pipeline.image_names = [f"{n}.jpg" for n in train]
  pipeline.num_threads = opts.num_threads
  pipeline.random_seed = opts.seed
  pipeline.extract_colors = True
  pipeline.ba_global_frames_ratio = opts.ba_global_ratio
  pipeline.ba_global_points_ratio = opts.ba_global_ratio
  if opts.fix_intrinsics:
    pipeline.ba_refine_focal_length = False
    pipeline.ba_refine_principal_point = False
    pipeline.ba_refine_extra_params = False
  return pipeline


def global_mapping_options(pycolmap, train: list[str], opts: Options):
  """pycolmap's global (GLOMAP) mapping options for these train frames."""
  pipeline = pycolmap.GlobalPipelineOptions()
  pipeline.image_names = [f"{n}.jpg" for n in train]
  pipeline.num_threads = opts.num_threads
  pipeline.random_seed = opts.seed
  if opts.fix_intrinsics:
    ba = pipeline.mapper.bundle_adjustment
    ba.refine_focal_length = False
    ba.refine_principal_point = False
    ba.refine_extra_params = False
  return pipeline


def _pose(cam_from_world) -> tuple[np.ndarray, np.ndarray]:
  """pycolmap Rigid3d -> (R_CW, t) as numpy: no quaternion order to mix up."""
  m = np.asarray(cam_from_world.matrix())
  return m[:3, :3].copy(), m[:3, 3].copy()


def _register(pycolmap, db_path, rec, reg, test, tqdm):
  """Absolute pose of each held-out frame from 2D-3D matches via tracks."""
  db = pycolmap.Database.open(db_path)
  poses, dropped = {}, {}
  try:
    ids = {n: db.read_image_with_name(f"{n}.jpg").image_id
           for n in list(reg) + test}
    cam = rec.camera(next(iter(reg.values())).camera_id)
    for name in tqdm(test, desc="sfm: register testA", unit="frame",
                     leave=False):
      kps = db.read_keypoints(ids[name])[:, :2]
      corr = set()
      for train_name, image in reg.items():
        a, b = ids[name], ids[train_name]
        if not db.exists_two_view_geometry(a, b):
          continue
        matches = db.read_two_view_geometry(a, b).inlier_matches
        for i, j in np.asarray(matches).reshape(-1, 2):
          p2d = image.point2D(int(j))
          if p2d.has_point3D():
            corr.add((int(i), int(p2d.point3D_id)))
      if len(corr) < MIN_2D3D:
        dropped[name] = f"only {len(corr)} 2D-3D matches (< {MIN_2D3D})"
        continue
      corr = sorted(corr)
      p2 = np.array([kps[i] for i, _ in corr], np.float64)
      p3 = np.array([rec.point3D(k).xyz for _, k in corr], np.float64)
      est = pycolmap.AbsolutePoseEstimationOptions()
      est.ransac.max_error = 8.0
      result = pycolmap.estimate_and_refine_absolute_pose(p2, p3, cam, est)
      if result is None:
        dropped[name] = (f"absolute pose RANSAC failed on {len(corr)} 2D-3D "
                         "matches")
        continue
      if result["num_inliers"] < MIN_2D3D:
        dropped[name] = (f"only {result['num_inliers']} of {len(corr)} 2D-3D "
                         f"matches are inliers (< {MIN_2D3D})")
        continue
      r_cw, t = _pose(result["cam_from_world"])
      poses[name] = (r_cw, t, int(result["num_inliers"]), len(corr))
  finally:
    db.close()
  return poses, dropped


def _undistortion(pycolmap, cam):
  """The pinhole camera of the undistorted frames, and where to sample.

  Returns (pinhole dict, None) when the model has no distortion, else
  (pinhole dict, float32 [H', W', 2] source pixel (x, y) per target pixel,
  pixel centres at +0.5 as in COLMAP).
  """
  model = cam.model_name
  p = list(cam.params)
  if model == "SIMPLE_PINHOLE":
    return _pin(cam.width, cam.height, p[0], p[0], p[1], p[2]), None
  if model == "PINHOLE":
    return _pin(cam.width, cam.height, *p), None
  und = pycolmap.undistort_camera(pycolmap.UndistortCameraOptions(), cam)
  u, v = np.meshgrid(np.arange(und.width) + 0.5, np.arange(und.height) + 0.5)
  uv = np.stack([u.ravel(), v.ravel()], -1)
  rays = und.cam_from_img(uv)
  src = cam.img_from_cam(np.concatenate([rays, np.ones((len(rays), 1))], 1),
                         check_cheirality=False)
  pin = _pin(und.width, und.height, und.focal_length_x, und.focal_length_y,
             und.principal_point_x, und.principal_point_y)
  return pin, src.reshape(und.height, und.width, 2).astype(np.float32)


def _pin(w, h, fx, fy, cx, cy) -> dict:
  return {"width": int(w), "height": int(h), "fx": float(fx), "fy": float(fy),
          "cx": float(cx), "cy": float(cy)}
