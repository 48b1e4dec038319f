"""A capture -> a scene directory: the preparation `python -m posejax.prepare`
runs.

Frames -> split (every test_every-th frame is testA) -> SfM on the train
frames -> register testA -> align (true poses by Sim(3), else gravity and
ground height) -> labels, points.ply, real-frame shards, scene.json. The
frames, known poses and testC come from posejax.scene.sources. The
directory appears only when everything succeeded (scene_dir.staging).
"""

from __future__ import annotations

import os
import pathlib
import platform
import time

import numpy as np

from posejax import atomic, geometry, imaging, ply, presets, shards
from posejax.camera import Pinhole
from posejax.scene import align, formats, pairing, sfm, sources, video
from posejax.scene import scene_dir as sd

# SIFT image size and feature budget per preset: demo frames are small
# enough to keep at full resolution, which the label accuracy needs.
SIFT = {"tiny": (640, 2048), "demo": (1024, 4096), "paper": (1600, 8192)}
# Fewer frames than this cannot give a model, a testA and a regressor to
# train: the tiny captures have 24.
MIN_FRAMES = 10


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
  """Writes the scene directory `args.out` from the capture `args` names
  (prepare's parsed command line); returns its scene.json."""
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
      video_path, true, capture_info = sources.procedural_capture(
          args, tmp, timings)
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
      true = sources.true_poses_for(true, frames.names,
                                    args.poses or "poses_gt.csv",
                                    sampled=not args.images)
      if true.camera is not None:
        camera = sources.camera_for_frames(true.camera, frames.width,
                                           frames.height)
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
      queries = sources.query_frames(args, tmp, frames_dir, frames)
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
      rows["testC"], testc = sources.procedural_queries(args, tmp, frames_dir,
                                                        frames)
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
