"""python -m posejax.prepare: a video, image folder or built-in place -> scene dir.

  python -m posejax.prepare --scene stadium --preset demo --out data/stadium
  python -m posejax.prepare --video my.mp4 --out data/mine [--fps 3] [--camera_height 1.6]
  python -m posejax.prepare --images DIR [--transforms transforms.json] --out data/x
  python -m posejax.prepare --video my.mp4 --query_images MORE --out data/mine

Frames -> split (every --test_every-th frame is testA) -> SfM on the train
frames -> register testA -> align (true poses by Sim(3), else gravity and
ground height) -> labels, points.ply, real-frame shards, scene.json. A
built-in place also gets testC: photos of the true place taken off the
capture path (posejax.scene.procedural.queries); for a real capture, testC is
a second capture of the place (--query_video / --query_images, same camera)
registered into the model as testA is. The directory appears only when
everything succeeded (scene_dir.staging).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import shutil
import sys
import time
import warnings

import numpy as np

from posejax import atomic, geometry, imaging, ply, presets, shards
from posejax.geometry import Pinhole
from posejax.scene import align, formats, labels, pairing, sfm, video
from posejax.scene import scene_dir as sd

# SIFT image size and feature budget per preset: demo frames are small
# enough to keep at full resolution, which the label accuracy needs.
SIFT = {"tiny": (640, 2048), "demo": (1024, 4096), "paper": (1600, 8192)}
# Fewer frames than this cannot give a model, a testA and a regressor to
# train: the tiny captures have 24.
MIN_FRAMES = 10


def parse_args(argv=None):
  p = argparse.ArgumentParser(prog="python -m posejax.prepare",
                              description=__doc__.split("\n")[0])
  src = p.add_mutually_exclusive_group(required=True)
  src.add_argument("--scene", help="built-in procedural place (stadium, "
                   "courtyard)")
  src.add_argument("--video", help="a video file (mp4, mov, ...)")
  src.add_argument("--images", help="a folder of images (one camera)")
  query = p.add_mutually_exclusive_group()
  query.add_argument("--query_video", help="testC: a second video of the "
                     "place, off the first one's path, same camera")
  query.add_argument("--query_images", help="testC: a folder of photos of "
                     "the place taken off the capture's path, same camera")
  p.add_argument("--out", required=True, help="scene directory to write")
  p.add_argument("--name", default=None, help="the scene's name in reports "
                 "(default: --scene, else the --out folder's name)")
  p.add_argument("--preset", default="demo", choices=presets.PREPARE)
  p.add_argument("--fps", type=float, default=3.0,
                 help="sampling rate for --video/--scene (default 3)")
  p.add_argument("--max_size", type=int, default=None,
                 help="downscale frames so the long side is at most this")
  p.add_argument("--test_every", type=int, default=9,
                 help="every k-th frame becomes testA (default 9; 0: none)")
  p.add_argument("--poses", "--transforms", dest="poses", default=None,
                 help="known poses: transforms.json, COLMAP model folder, "
                 "Cambridge dataset_*.txt or 7-Scenes folder")
  p.add_argument("--level", default="auto", choices=["auto", "off"],
                 help="with --poses: turn an imported frame whose z is not "
                 "up to gravity-up (auto, the default) or keep it (off)")
  p.add_argument("--path", default="walk",
                 choices=["walk", "orbit", "orbit_rolling"],
                 help="--scene capture: a walk round the place, an orbit "
                 "looking down 30-60 deg at its centrepiece, or that orbit "
                 "rolled freely by +-60 deg")
  p.add_argument("--phone", action="store_true",
                 help="--scene capture recorded as a phone does: motion "
                 "blur, sensor noise, drifting exposure")
  p.add_argument("--camera_height", type=float, default=None,
                 help="metres of the camera above the ground (sets scale)")
  p.add_argument("--scale", type=float, default=None,
                 help="metres per SfM unit (sets scale)")
  p.add_argument("--shard_size", type=int, default=None,
                 help="square shard image size (default by preset)")
  p.add_argument("--matching", default="auto", choices=pairing.METHODS,
                 help="image pairs SfM matches (posejax.scene.pairing); auto: "
                 "all for <= 30 train frames, else the sequence for a "
                 "video or numbered images, the poses with --poses, "
                 "retrieval otherwise")
  p.add_argument("--max_features", type=int, default=None,
                 help="SIFT features per frame (default by preset)")
  p.add_argument("--sift_size", type=int, default=None,
                 help="SIFT runs on frames downscaled to this long side "
                 "(default by preset)")
  p.add_argument("--overlap", type=int, default=8,
                 help="sequential neighbours matched per frame (video)")
  p.add_argument("--ba_global_ratio", type=float, default=1.1,
                 help="SfM: a global bundle adjustment each time the model "
                 "grows by this factor (pycolmap's default 1.1; larger is "
                 "faster on long captures, docs/scenes.md)")
  p.add_argument("--mapper", default="auto", choices=sfm.MAPPERS,
                 help="SfM mapping: incremental (pycolmap's, one frame at a "
                 "time), global (GLOMAP: every pose at once) or auto: "
                 f"global from {sfm.GLOBAL_FROM} train frames on, where it "
                 "is the faster (docs/scenes.md)")
  p.add_argument("--lighting", default="noon", help="--scene lighting")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--overwrite", action="store_true")
  args = p.parse_args(argv)
  if args.scene and (args.query_video or args.query_images):
    p.error("--query_video/--query_images: a built-in --scene makes its own "
            "testC (off-path renders of the true place)")
  if not args.ba_global_ratio > 1.0:
    p.error(f"--ba_global_ratio {args.ba_global_ratio:g}: must be above 1 "
            "(the factor the model grows by between global adjustments)")
  return args


def _camera_for_frames(cam: dict, width: int, height: int) -> dict:
  """Intrinsics given for another resolution, rescaled to the frames'.

  Only focal lengths and principal point are in pixels; the distortion
  coefficients of COLMAP's models act on normalized coordinates.
  """
  sx, sy = width / cam["width"], height / cam["height"]
  if abs(sx - sy) > 1e-2:
    raise formats.FormatError(
        f"intrinsics are for {cam['width']}x{cam['height']} but the frames "
        f"are {width}x{height} (a different aspect ratio)")
  params = list(cam["params"])
  npix = {"SIMPLE_PINHOLE": 3, "SIMPLE_RADIAL": 3, "RADIAL": 3,
          "SIMPLE_RADIAL_FISHEYE": 3, "RADIAL_FISHEYE": 3}.get(cam["model"], 4)
  if npix == 3:
    params[0] *= sx
    params[1] *= sx
    params[2] *= sy
  else:
    params[0] *= sx
    params[1] *= sy
    params[2] *= sx
    params[3] *= sy
  return {"model": cam["model"], "params": params, "width": width,
          "height": height}


def _procedural(args, tmp: pathlib.Path, timings: dict):
  try:
    from posejax.scene import procedural  # pylint: disable=g-import-not-at-top
  except ImportError as e:
    raise video.InputError(f"--scene {args.scene}: the procedural places "
                           f"are not available ({e})") from None
  t0 = time.perf_counter()
  try:
    info = procedural.make_capture(args.scene, args.preset, tmp / "capture",
                                   seed=args.seed, lighting=args.lighting,
                                   path=args.path, phone=args.phone)
  except ValueError as e:  # unknown scene or lighting
    raise video.InputError(f"--scene {args.scene}: {e}") from None
  timings["capture"] = time.perf_counter() - t0
  cap = tmp / "capture"
  names, rows = labels.read(cap / "poses_gt.csv")
  r_wc, p = geometry.pose_from_label(rows)
  cam = json.loads((cap / "camera.json").read_text())
  pin = Pinhole.from_dict(cam)
  true = formats.Poses(names, r_wc, p, {
      "model": "PINHOLE", "params": [pin.fx, pin.fy, pin.cx, pin.cy],
      "width": pin.width, "height": pin.height})
  return cap / "video.mp4", true, info


def _procedural_queries(args, tmp: pathlib.Path, frames_dir: pathlib.Path,
                        frames) -> tuple[dict, dict]:
  """testC of a built-in place -> ({name: label}, what was made).

  Rendered at the video's camera and size and saved as JPEG frames like
  the video's, so they take the same path into the shards. The scene frame
  of a built-in place is its true frame (aligned by its true poses), so
  the true poses are the labels.
  """
  from posejax.scene.procedural import queries  # pylint: disable=g-import-not-at-top
  cam = Pinhole.from_dict(json.loads((tmp / "capture" / "camera.json")
                                     .read_text()))
  r_wc, p, images, info = queries.query_poses(
      args.scene, args.preset, args.seed, args.path, args.lighting, cam)
  rows = {}
  for i, (r, c, image) in enumerate(zip(r_wc, p, images)):
    name = f"query_{i:04d}"
    image = video.resized(image, args.max_size)
    if image.shape[:2] != (frames.height, frames.width):
      raise video.InputError(f"testC renders are {image.shape[1]}x"
                             f"{image.shape[0]}, the frames {frames.width}x"
                             f"{frames.height}")
    video.write_jpeg(image, frames_dir / f"{name}.jpg")
    rows[name] = geometry.label_from_pose(r, c)
  return rows, {"kind": "procedural off-path renders", "count": len(rows),
                "offsets_m": list(queries.OFFSETS_M),
                "turns_deg": list(queries.TURNS_DEG),
                "skipped": info["skipped"],
                "nominal": {n: {"offset_m": o, "turn_deg": t} for n, o, t in
                            zip(rows, info["offset_m"], info["turn_deg"])}}


QUERY_PREFIX = "query_"


def _query_frames(args, tmp: pathlib.Path, frames_dir: pathlib.Path,
                  frames) -> list[str]:
  """A second capture's frames into frames_dir as query_<name>.jpg.

  They are registered with the first capture's camera (one camera for
  all, as SfM models it), so they must have its aspect ratio; another size
  is resized to the frames' own.
  """
  src = args.query_video or args.query_images
  out = tmp / "query_frames"
  if args.query_video:
    got = video.extract_video(src, out, args.fps, args.max_size, min_frames=1)
  else:
    got = video.extract_folder(src, out, args.max_size, min_frames=1)
  if abs(got.width / got.height - frames.width / frames.height) > 1e-2:
    raise video.InputError(
        f"{src}: its frames are {got.width}x{got.height}, the capture's "
        f"{frames.width}x{frames.height}; testC must come from the same "
        "camera (the same aspect ratio)")
  names = []
  for name in got.names:
    image = video.load_frame(out, name)
    if image.shape[:2] != (frames.height, frames.width):
      image = video.resized_to(image, frames.width, frames.height)
    video.write_jpeg(image, frames_dir / f"{QUERY_PREFIX}{name}.jpg")
    names.append(QUERY_PREFIX + name)
  shutil.rmtree(out)
  return names


def _true_poses_for(true: formats.Poses, names: list[str], source: str,
                    sampled: bool):
  """The known poses of the frames we have; warns about the rest.

  sampled: the poses cover every video frame and only some were sampled, so
  poses without a frame are expected.
  """
  have = set(true.names)
  missing_frames = [n for n in true.names if n not in set(names)]
  if missing_frames and not sampled:
    warnings.warn(f"{source}: {len(missing_frames)} of {len(true.names)} "
                  "listed frames have no image and are skipped (e.g. "
                  f"{missing_frames[0]!r})")
  unposed = [n for n in names if n not in have]
  if unposed:
    warnings.warn(f"{source}: {len(unposed)} frames have no known pose "
                  f"(e.g. {unposed[0]!r})")
  return true.subset([n for n in names if n in have])


def _label_rows(sfm_poses: dict, alignment: align.Alignment) -> dict:
  """{name: (R_CW, t, ...)} in SfM coordinates -> {name: [10] world label}."""
  out = {}
  for name, pose in sfm_poses.items():
    r_cw, t = pose[0], pose[1]
    r_wc = r_cw.T
    c = geometry.center_from_colmap(r_cw, t)
    r_w, p_w = alignment.apply(r_wc, c)
    out[name] = geometry.label_from_pose(r_w, p_w)
  return out


def _accuracy(rows: dict, true: dict, extent: float) -> dict:
  names = [n for n in rows if n in true]
  if not names:
    return {}
  r1, p1 = geometry.pose_from_label(np.array([rows[n] for n in names]))
  r2 = np.array([true[n][0] for n in names])
  p2 = np.array([true[n][1] for n in names])
  dp = geometry.position_error_m(p1, p2)
  dr = geometry.rotation_error_deg(r1, r2)
  return {"count": len(names), "median_position": float(np.median(dp)),
          "max_position": float(np.max(dp)),
          "median_rotation_deg": float(np.median(dr)),
          "max_rotation_deg": float(np.max(dr)),
          "median_position_over_extent": float(np.median(dp) / extent)}


def _versions(sfm_out: dict) -> dict:
  import av  # pylint: disable=g-import-not-at-top
  import PIL  # pylint: disable=g-import-not-at-top
  return {"python": platform.python_version(), "numpy": np.__version__,
          "pycolmap": sfm_out["pycolmap"], "colmap": sfm_out["colmap"],
          "av": av.__version__, "pillow": PIL.__version__}


def prepare(args) -> dict:
  t_start = time.perf_counter()
  timings = {}
  out = pathlib.Path(args.out)
  if args.camera_height is not None and args.scale is not None:
    raise align.AlignError("give --camera_height or --scale, not both")
  # Read a pose file before the long steps, so a bad one fails at once.
  imported = formats.read_poses(args.poses) if args.poses else None
  with sd.staging(out, args.overwrite) as tmp:
    frames_dir = tmp / "frames"
    true, capture_info, source = None, None, None
    t0 = time.perf_counter()
    if args.scene:
      video_path, true, capture_info = _procedural(args, tmp, timings)
      source = {"kind": "procedural", "scene": args.scene,
                "path": args.path,
                "lighting": args.lighting, "seed": args.seed,
                "video": "capture/video.mp4"}
      t0 = time.perf_counter()
      # min_frames=1: prepare's own MIN_FRAMES check below says what the
      # pipeline needs (10), not the decoder's floor.
      frames = video.extract_video(video_path, frames_dir, args.fps,
                                   args.max_size, min_frames=1)
    elif args.video:
      source = {"kind": "video",
                "path": str(pathlib.Path(args.video).resolve())}
      frames = video.extract_video(args.video, frames_dir, args.fps,
                                   args.max_size, min_frames=1)
    else:
      source = {"kind": "images",
                "path": str(pathlib.Path(args.images).resolve())}
      frames = video.extract_folder(args.images, frames_dir, args.max_size,
                                    min_frames=1)
    timings["frames"] = time.perf_counter() - t0
    if imported is not None:
      true = imported
      source["poses"] = str(pathlib.Path(args.poses).resolve())
    camera, fixed = None, False
    if true is not None:
      true = _true_poses_for(true, frames.names, args.poses or "poses_gt.csv",
                             sampled=not args.images)
      if true.camera is not None:
        camera = _camera_for_frames(true.camera, frames.width, frames.height)
        # Procedural intrinsics are exact; imported ones are estimates.
        fixed = bool(args.scene)

    if len(frames.names) < MIN_FRAMES:
      what = (f"{len(frames.names)} frames at --fps {args.fps}"
              if not args.images else f"{len(frames.names)} images")
      raise video.InputError(
          f"{args.video or args.images or args.scene}: only {what}; "
          f"posejax needs at least {MIN_FRAMES} (record a longer video, "
          "20 s or more of slow walking, or raise --fps)")
    split = video.split_names(frames.names, args.test_every)
    queries = []
    if args.query_video or args.query_images:
      t0 = time.perf_counter()
      queries = _query_frames(args, tmp, frames_dir, frames)
      timings["query_frames"] = time.perf_counter() - t0
    sift_size, sift_features = SIFT[args.preset]
    # auto (posejax.scene.pairing): a video is a sequence; an image folder
    # is one when its names are numbered, and is matched by its poses when
    # they come with it, else by retrieval.
    order, priors = frames.names, None
    if args.images:
      order = pairing.sequence_order(frames.names)
      if true is not None and set(true.names) >= set(frames.names):
        priors = true.as_dict()
    opts = sfm.Options(
        max_image_size=args.sift_size or sift_size,
        max_num_features=args.max_features or sift_features,
        overlap=args.overlap, pairing=args.matching,
        ordered=not args.images or pairing.is_sequence(frames.names),
        fix_intrinsics=fixed, ba_global_ratio=args.ba_global_ratio,
        mapper=args.mapper, seed=args.seed)
    t0 = time.perf_counter()
    try:
      res = sfm.reconstruct(frames_dir, tmp / "sfm", split["train"],
                            split["testA"] + queries, camera, opts, order,
                            priors)
    except sfm.SfMError as e:
      where = args.video or args.images or f"--scene {args.scene}"
      raise sfm.SfMError(f"{where}: {e}") from None
    timings["sfm"] = time.perf_counter() - t0
    # The queries were registered as testA is; they are testC.
    res["testC"] = {n: res["testA"].pop(n) for n in queries
                    if n in res["testA"]}
    res["testC_dropped"] = {n: res["testA_dropped"].pop(n) for n in queries
                            if n in res["testA_dropped"]}
    timings.update({f"sfm_{k}": v for k, v in res["timings_s"].items()})

    t0 = time.perf_counter()
    train_c, train_r = {}, {}
    for name, (r_cw, t) in res["train"].items():
      train_c[name] = geometry.center_from_colmap(r_cw, t)
      train_r[name] = r_cw.T
    true_d = true.as_dict() if true is not None else {}
    common = [n for n in res["train"] if n in true_d]
    if len(common) >= 3:
      alignment = align.from_true_poses(
          [train_r[n] for n in common], [train_c[n] for n in common],
          [true_d[n][0] for n in common], [true_d[n][1] for n in common],
          metric=bool(args.scene))
      if not args.scene:
        alignment.method = "sim3_imported_poses"
        if args.level == "auto":
          # An imported frame may not be z-up; the scene's frame is, and
          # the true poses follow it (R_scene_from_imported in scene.json).
          names = list(res["train"])
          alignment = align.level(
              alignment, [train_r[n] for n in names],
              [train_c[n] for n in names], res["points_xyz"], args.seed)
          lv = np.asarray(alignment.info["level"]["R_scene_from_imported"])
          true_d = {n: (lv @ r, p @ lv.T) for n, (r, p) in true_d.items()}
    else:
      names = list(res["train"])
      alignment = align.from_gravity(
          [train_r[n] for n in names], [train_c[n] for n in names],
          res["points_xyz"], args.camera_height, args.scale, args.seed)
    timings["align"] = time.perf_counter() - t0

    rows = {"train": _label_rows(res["train"], alignment),
            "testA": _label_rows(res["testA"], alignment)}
    testc = None
    if queries:
      rows["testC"] = _label_rows(res["testC"], alignment)
      split["testC"] = [n for n in queries if n in rows["testC"]]
      testc = {"kind": "second capture",
               "source": str(pathlib.Path(args.query_video or
                                          args.query_images).resolve()),
               "count": len(queries), "registered": len(rows["testC"]),
               "dropped": res["testC_dropped"]}
      if not rows["testC"]:
        raise sfm.SfMError(
            f"{args.query_video or args.query_images}: none of its "
            f"{len(queries)} frames registered into the model, so there is "
            "no testC (is it the same place, with the same camera?)")
    elif args.scene and args.test_every:
      t0 = time.perf_counter()
      rows["testC"], testc = _procedural_queries(args, tmp, frames_dir, frames)
      split["testC"] = list(rows["testC"])
      timings["testC"] = time.perf_counter() - t0
    # Once testC is known: nothing reads it before the scene is complete.
    sd.write_json(tmp / "split.json", split)
    for split_name in ("train", "testA"):
      names, arr = sd.names_rows(rows[split_name], split[split_name])
      sd.write_labels(tmp, split_name, names, arr)
      if true is not None:
        gt = {n: geometry.label_from_pose(*true_d[n]) for n in split[split_name]
              if n in true_d}
        sd.write_labels(tmp, f"{split_name}_gt", *sd.names_rows(
            gt, split[split_name]))
    if testc is not None:
      sd.write_labels(tmp, "testC", *sd.names_rows(rows["testC"],
                                                    split["testC"]))
      if args.scene:  # true poses: the labels are their own _gt
        sd.write_labels(tmp, "testC_gt", *sd.names_rows(rows["testC"],
                                                         split["testC"]))
    xyz_w = alignment.points(res["points_xyz"])
    ply.write(tmp / "points.ply", xyz_w, res["points_rgb"])

    pinhole = Pinhole.from_dict(res["pinhole"])
    size = args.shard_size or presets.SHARD_SIZE[args.preset]
    shard_cam = imaging.square_camera(pinhole, size)
    t0 = time.perf_counter()
    umap = res["undistort_map"]
    sd.write_frame_shards(
        tmp / "shards",
        {s: sd.names_rows(rows[s], split[s]) for s in rows},
        lambda n: imaging.undistort(video.load_frame(frames_dir, n), umap),
        size, shard_cam, {"scene": args.name or args.scene or out.name,
                          "preset": args.preset})
    timings["shards"] = time.perf_counter() - t0

    centres = np.array([rows["train"][n][:3] for n in rows["train"]])
    accuracy = {}
    if true is not None:
      tc = np.array([p for _, p in true_d.values()])
      extent = float(np.linalg.norm(tc.max(0) - tc.min(0)))
      accuracy = {"path_extent": extent, **{
          s: _accuracy(rows[s], true_d, extent) for s in ("train", "testA")}}
    timings["total"] = time.perf_counter() - t_start
    meta = {
        "name": args.name or args.scene or out.name, "source": source,
        "preset": args.preset,
        "camera": res["camera"], "camera_fixed": fixed,
        "pinhole": pinhole.to_dict(),
        "undistorted": umap is not None,
        "shard_size": size, "shard_camera": shard_cam.to_dict(),
        "alignment": alignment.to_dict(),
        "units": "m" if alignment.metric else "sfm units (scale unknown)",
        "bounds": {"min": centres.min(0).tolist(),
                   "max": centres.max(0).tolist()},
        "counts": {
            "frames": len(frames.names), "train": len(split["train"]),
            "train_registered": len(res["train"]),
            "testA": len(split["testA"]), "testA_registered": len(res["testA"]),
            "testC": len(rows.get("testC", ())),
            "points": int(len(xyz_w)), "sfm_models": res["num_models"],
            "matched_pairs": res["num_pairs"]},
        "pairing": res["pairing"],
        "mapper": res["mapper"],
        "train_unregistered": res["unregistered"],
        "testA_dropped": res["testA_dropped"],
        "testC": testc,
        "testA_inliers": {n: {"inliers": v[2], "matches": v[3]}
                          for n, v in res["testA"].items()},
        "sfm": {"mean_reprojection_error_px":
                res["mean_reprojection_error_px"],
                "mean_track_length": res["mean_track_length"],
                "options": vars(opts)},
        "frames": {"fps": args.fps, "source_fps": frames.source_fps,
                   "step": frames.step, "width": frames.width,
                   "height": frames.height, "test_every": args.test_every},
        "label_accuracy": accuracy,
        "capture": capture_info,
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
        "versions": _versions(res),
    }
    sd.write_frame_sums(tmp)
    # The small files every stage reads, checked by SceneDir where read;
    # scene.json itself carries its own checksum (atomic.with_checksum).
    meta["files_sha256"] = {f: shards.file_sha256(tmp / f)
                            for f in ("split.json", "points.ply")}
    # Paths into the staging folder name nothing once it is renamed: they
    # are kept relative to the scene directory.
    sd.write_json(tmp / "scene.json",
                  atomic.with_checksum(_relative_to(meta, tmp)))
  return meta


def _relative_to(value, folder: pathlib.Path):
  """`value` (JSON) with every path string inside `folder` made relative."""
  if isinstance(value, dict):
    return {k: _relative_to(v, folder) for k, v in value.items()}
  if isinstance(value, list):
    return [_relative_to(v, folder) for v in value]
  if isinstance(value, str):
    for prefix in {str(folder), str(folder.resolve())}:
      if value.startswith(prefix + os.sep):
        return value[len(prefix) + 1:]
  return value


def main(argv=None) -> int:
  args = parse_args(argv)
  # Warnings are for the user here: one line each, no source location.
  warnings.formatwarning = lambda msg, *_, **__: f"warning: {msg}\n"
  try:
    meta = prepare(args)
  except (video.InputError, sfm.SfMError, formats.FormatError,
          align.AlignError, sd.SceneError, labels.LabelsError) as e:
    sd.fail(str(e))
  except OSError as e:  # a read-only or full --out
    sd.fail(atomic.describe(e))
  c = meta["counts"]
  print(f"{args.out}: {c['train_registered']}/{c['train']} train and "
        f"{c['testA_registered']}/{c['testA']} testA frames registered, "
        f"{c['points']} points, units {meta['units']}, "
        + (f"{c['testC']} testC photos off the path, " if c["testC"] else "")
        + f"{meta['timings_s']['total']:.0f} s")
  for s, acc in meta["label_accuracy"].items():
    if isinstance(acc, dict) and acc:
      print(f"  {s} labels vs true poses: median {acc['median_position']:.4g}"
            f" ({acc['median_position_over_extent']:.2%} of the path extent),"
            f" {acc['median_rotation_deg']:.3g} deg")
  return 0


if __name__ == "__main__":
  sys.exit(main())
