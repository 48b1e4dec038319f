"""python -m posejax.prepare: a video, image folder or built-in place -> scene dir.

  python -m posejax.prepare --scene stadium --preset demo --out data/stadium
  python -m posejax.prepare --video my.mp4 --out data/mine [--fps 3] [--camera_height 1.6]
  python -m posejax.prepare --images DIR [--transforms transforms.json] --out data/x
  python -m posejax.prepare --video my.mp4 --query_images MORE --out data/mine

Frames -> split (every --test_every-th frame is testA) -> SfM on the train
frames -> register testA -> align (true poses by Sim(3), else gravity and
ground height) -> labels, points.ply, real-frame shards, scene.json
(posejax.scene.pipeline, from posejax.scene.sources' frames and poses). A
built-in place also gets testC: photos of the true place taken off the
capture path (posejax.scene.procedural.queries); for a real capture, testC is
a second capture of the place (--query_video / --query_images, same camera)
registered into the model as testA is. The directory appears only when
everything succeeded (scene_dir.staging).
"""

from __future__ import annotations

import argparse
import sys
import warnings

from posejax import atomic, presets
from posejax.scene import align, formats, labels, pairing, pipeline, sfm, video
from posejax.scene import scene_dir as sd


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


def main(argv=None) -> int:
  args = parse_args(argv)
  # Warnings are for the user here: one line each, no source location.
  warnings.formatwarning = lambda msg, *_, **__: f"warning: {msg}\n"
  try:
    meta = pipeline.prepare(args)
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
