"""Poses for new photos from a trained run: `python -m posejax.predict`.

    python -m posejax.predict --workdir runs/x IMAGES... --out poses.csv \
        [--format csv|cambridge|colmap] [--frame scene|imported] [--refine]

Images of any size go through posejax.imaging.square_image at the run's
shard size (the resize and crop every training photo went through); the
predictor then applies the training crop and mean itself. --refine renders
the scene's dense model at each answer and corrects it from the two images
(posejax.eval.refine: 0.12-0.2 s a photo on 2 CPU cores in the demo, against
~1-3 ms for the regressor alone). Formats:

- csv: labels/*.csv columns, name,x,y,z,qw,qx,qy,qz,pitch,yaw,roll.
- cambridge: Cambridge Landmarks dataset_*.txt: `name x y z qw qx qy qz`,
  camera centre and world-to-camera quaternion, after three header lines.
- colmap: a COLMAP images.txt (IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME
  and an empty points line), t = -R_CW c; all images use CAMERA_ID 1.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np
import tqdm
from PIL import Image

from posejax import atomic
from posejax import geometry
from posejax import imaging
from posejax.scene import labels
from posejax.scene import scene_dir as sd

FORMATS = ("csv", "cambridge", "colmap")


class PredictError(ValueError):
  """An image or run that cannot be used."""


def shard_size(predictor) -> int:
  """The square size the run's shards had (what the predictor expects)."""
  size = getattr(predictor, "image_size", None)
  if size:
    return int(size)
  try:
    return sd.SceneDir(str(predictor.config.scene_dir)).shard_size
  except sd.SceneError as e:
    raise PredictError(f"{e}; the run's input size is unknown") from None


def read_image(path, size: int) -> np.ndarray:
  path = pathlib.Path(path)
  try:
    with Image.open(path) as im:
      rgb = np.asarray(im.convert("RGB"))
  except (OSError, ValueError) as e:
    raise PredictError(f"{path}: cannot read image: {e}") from None
  return imaging.square_image(rgb, size)


def predict_files(predictor, paths, batch_size: int = 16,
                  progress: bool = True) -> np.ndarray:
  """[N, 10] label rows for image files, in order."""
  size = shard_size(predictor)
  rows = []
  for start in tqdm.tqdm(range(0, len(paths), batch_size), unit="batch",
                         desc="predict", disable=not progress):
    batch = np.stack([read_image(p, size)
                      for p in paths[start:start + batch_size]])
    rows.append(np.asarray(predictor(batch), np.float64))
  return np.concatenate(rows)


def to_imported_frame(rows: np.ndarray, scene_dir) -> np.ndarray:
  """Label rows in the scene's frame -> the imported poses' frame.

  prepare levels an imported frame whose z is not up by a rotation it
  keeps in scene.json (alignment.level.R_scene_from_imported); a scene
  without one was never turned, so its rows are returned as they are.
  """
  try:
    scene = sd.SceneDir(scene_dir)
  except sd.SceneError as e:
    raise PredictError(f"{e}: cannot read the scene's frame") from None
  if not scene.imported_poses:
    raise PredictError(f"{scene.meta_path}: the scene was not prepared with "
                       "--poses, so it has no imported frame; use --frame "
                       "scene")
  rot = scene.rotation_from_imported
  r_wc, p = geometry.pose_from_label(rows)
  return geometry.label_from_pose(rot.T @ r_wc, p @ rot)


def write_poses(path, names, rows: np.ndarray, fmt: str) -> None:
  """Writes label rows in `fmt` to a temporary name, then renames."""
  path = pathlib.Path(path)
  if fmt == "csv":
    labels.write(path, names, rows)
    return
  if fmt not in FORMATS:
    raise PredictError(f"unknown format {fmt!r}; use one of {FORMATS}")
  q = geometry.canonical_quat(rows[:, 3:7])
  lines = []
  if fmt == "cambridge":
    lines += ["Visual Landmark Dataset V1",
              "ImageFile, Camera Position [X Y Z W P Q R]", ""]
    for name, row, qi in zip(names, rows, q):
      lines.append(" ".join([name] + [f"{v:.9g}" for v in (*row[:3], *qi)]))
  else:
    t = geometry.colmap_t_from_center(geometry.matrix_from_quat(q), rows[:, :3])
    lines += ["# Image list with two lines of data per image:",
              "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
              "#   POINTS2D[] as (X, Y, POINT3D_ID)",
              f"# Number of images: {len(names)}, predicted by posejax"]
    for i, (name, qi, ti) in enumerate(zip(names, q, t), start=1):
      values = " ".join(f"{v:.9g}" for v in (*qi, *ti))
      lines += [f"{i} {values} 1 {name}", ""]
  atomic.write_text(path, "\n".join(lines) + "\n")


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(prog="python -m posejax.predict",
                                   description=__doc__.split("\n")[0])
  parser.add_argument("--workdir", required=True)
  parser.add_argument("images", nargs="+", help="image files (any size)")
  parser.add_argument("--out", required=True)
  parser.add_argument("--format", choices=FORMATS, default="csv")
  parser.add_argument("--step", type=int, default=None)
  parser.add_argument("--batch_size", type=int, default=16)
  parser.add_argument("--frame", choices=("scene", "imported"),
                      default="scene", help="poses in the scene's gravity-up "
                      "frame, or in the frame of the poses it was prepared "
                      "with (--poses; undoes prepare's levelling)")
  parser.add_argument("--refine", action="store_true",
                      help="render and refine each pose against the scene's "
                      "dense model (needs the scene directory)")
  args = parser.parse_args(argv)
  workdir = pathlib.Path(args.workdir)
  for p in args.images:
    if not pathlib.Path(p).is_file():
      print(f"error: {p}: no such image file", file=sys.stderr)
      return 2
  from posejax.training import inference  # pylint: disable=g-import-not-at-top
  try:
    predictor = inference.load_workdir(workdir, step=args.step)
    if args.refine:
      from posejax.eval import refine  # pylint: disable=g-import-not-at-top
      predictor = refine.Refiner(predictor)
  except (inference.WorkdirError, ValueError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  try:
    rows = predict_files(predictor, args.images, args.batch_size)
  except PredictError as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  if args.frame == "imported":
    try:
      rows = to_imported_frame(rows, predictor.config.scene_dir)
    except PredictError as e:
      print(f"error: {e}", file=sys.stderr)
      return 2
  names = [pathlib.Path(p).name for p in args.images]
  if len(set(names)) < len(names):  # same file name in two folders
    names = [str(p) for p in args.images]
  write_poses(args.out, names, rows, args.format)
  print(f"wrote {len(rows)} poses to {args.out} ({args.format})")
  return 0


if __name__ == "__main__":
  sys.exit(main())
