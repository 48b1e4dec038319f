"""What a scene is prepared from: the frames of a video, an image folder or
a built-in place, the poses and intrinsics known for them, and testC.

posejax.scene.pipeline calls these before SfM: a built-in place is filmed
here (posejax.scene.procedural) with its true poses and camera, known
intrinsics are rescaled to the frames' size, known poses are matched to the
frames there are, and testC is either rendered off the path of a built-in
place or taken from a second capture of a real one.
"""

from __future__ import annotations

import json
import pathlib
import shutil
import time
import warnings

from posejax import geometry
from posejax.camera import Pinhole
from posejax.scene import formats, labels, video


def camera_for_frames(cam: dict, width: int, height: int) -> dict:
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


def procedural_capture(args, tmp: pathlib.Path, timings: dict):
  """A built-in place filmed into tmp/capture -> (its video, its true poses
  with the exact camera, what procedural.make_capture made)."""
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


def procedural_queries(args, tmp: pathlib.Path, frames_dir: pathlib.Path,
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


def query_frames(args, tmp: pathlib.Path, frames_dir: pathlib.Path,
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


def true_poses_for(true: formats.Poses, names: list[str], source: str,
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
