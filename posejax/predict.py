"""Poses for new photos from a trained localizer: `python -m posejax.predict`.

    python -m posejax.predict --model stadium.posejax IMAGES... --out poses.csv
    python -m posejax.predict --workdir runs/x [--step N] IMAGES... --out P \
        [--format csv|cambridge|colmap] [--frame scene|imported] \
        [--refine [--scene_dir D]]

--model is a file from `python -m posejax.export`, --workdir a training
run; neither needs the scene directory. Images of any size and mode go
through the training's own preparation (posejax.localizer: 8-bit RGB,
undistortion for the capture camera, imaging.square_image at the shard
size). --refine renders the scene's dense model at each answer and corrects
it from the two images (posejax.eval.refine; 0.12-0.2 s a photo on 2 CPU
cores in the demo, against ~1-3 ms for the regressor alone): it needs the
scene directory, the run's own or --scene_dir. Formats are posejax.poses'.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from posejax import atomic
from posejax import imaging
from posejax import localizer as localizer_lib
from posejax import poses as poses_lib


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(prog="python -m posejax.predict",
                                   description=__doc__.split("\n")[0])
  source = parser.add_mutually_exclusive_group(required=True)
  source.add_argument("--model", help="a localizer file (posejax.export)")
  source.add_argument("--workdir", help="a training workdir")
  parser.add_argument("images", nargs="+", help="image files (any size)")
  parser.add_argument("--out", required=True)
  parser.add_argument("--format", choices=poses_lib.FORMATS, default="csv")
  parser.add_argument("--step", type=int, default=None,
                      help="with --workdir: a checkpoint other than the last")
  parser.add_argument("--batch_size", type=int, default=16)
  parser.add_argument("--frame", choices=("scene", "imported"),
                      default="scene", help="poses in the scene's gravity-up "
                      "frame, or in the frame of the poses it was prepared "
                      "with (--poses; undoes prepare's levelling)")
  parser.add_argument("--refine", action="store_true",
                      help="render and refine each pose against the scene's "
                      "dense model (needs the scene directory)")
  parser.add_argument("--scene_dir", default=None,
                      help="with --refine: the scene to render (default: "
                      "the run's)")
  args = parser.parse_args(argv)
  out = pathlib.Path(args.out)
  if not out.parent.is_dir():
    print(f"error: {out.parent}: --out's folder does not exist",
          file=sys.stderr)
    return 2
  for p in args.images:
    if not pathlib.Path(p).is_file():
      print(f"error: {p}: no such image file", file=sys.stderr)
      return 2
  if args.step is not None and args.model:
    print("error: --step chooses a workdir's checkpoint; a --model file "
          "holds one step", file=sys.stderr)
    return 2
  try:
    loc = (localizer_lib.Localizer.from_file(args.model) if args.model else
           localizer_lib.Localizer.from_workdir(args.workdir, args.step))
    if args.refine:
      loc.refine_with(args.scene_dir)
    poses = loc.predict(args.images, frame=args.frame,
                        batch_size=args.batch_size, progress=True)
  except (localizer_lib.LocalizerError, imaging.ImageError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  try:
    poses.write(out, args.format)
  except OSError as e:  # a read-only or full --out folder
    print(f"error: {atomic.describe(e)}", file=sys.stderr)
    return 2
  print(f"wrote {len(poses)} poses to {out} ({args.format}, {poses.frame} "
        f"frame, {poses.units})")
  return 0


if __name__ == "__main__":
  sys.exit(main())
