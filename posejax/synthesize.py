"""Synthesize labelled photos of a scene: python -m posejax.synthesize.

    python -m posejax.synthesize --scene_dir D [--preset demo] [--name N]
        [--variants plain,noon,...] [--shard I --num_shards N]
    python -m posejax.synthesize --scene_dir D --render_poses labels/testA.csv
        --out DIR [--variant plain] [--model dense|sparse]

Builds (or reuses) <scene_dir>/dense/, samples train and testB poses
(posejax.synth.sampler), renders each with the scene's square shard camera,
gives it its lighting variant (posejax.synth.shaders) and writes shards to
<scene_dir>/synth/<name>/. Work is cut into shards of --shard_images photos;
`--shard I --num_shards N` takes every N-th of them, complete ones are
skipped, so a killed or split run is finished by rerunning. The manifest is
written by whichever process completes the last shard. The work is
posejax.synth.photos'; this module only parses its arguments.
"""

from __future__ import annotations

import argparse
import json
import sys

from posejax import atomic, shards
from posejax.scene import labels
from posejax.synth import dense, photos, sampler, scenes, shaders


def sampler_args(args) -> str:
  """--sampler, with --yaw_window as its shorthand."""
  items = [args.sampler] if args.sampler else []
  if args.yaw_window is not None:
    items.append(f"yaw_window_deg={args.yaw_window}")
  return ",".join(items)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(prog="python -m posejax.synthesize",
                                   description=__doc__.splitlines()[0])
  parser.add_argument("--scene_dir", required=True)
  parser.add_argument("--preset", choices=sorted(photos.SHARD_IMAGES),
                      help="default: scene.json's preset, else demo")
  parser.add_argument("--name", help="synth/<name>/ (default: the preset)")
  parser.add_argument("--variants", help="comma list from " + ",".join(
      shaders.ALL) + " (default: all, cycled over the photos)")
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--yaw_window", type=float, default=None,
                      help="yaws within +- this many degrees of the nearest "
                      "train camera's (default: the preset's, 180 = all "
                      "round as the paper)")
  parser.add_argument("--sampler", default="",
                      help="field=value,... over the preset's sampler "
                      "(sampler.SamplerConfig), e.g. roll_jitter_deg=5")
  parser.add_argument("--shard", type=int, default=0)
  parser.add_argument("--num_shards", type=int, default=1)
  parser.add_argument("--shard_images", type=int,
                      help="photos per shard file (default by preset)")
  parser.add_argument("--render_poses", help="labels CSV: render its rows")
  parser.add_argument("--out", help="with --render_poses: PNG folder")
  parser.add_argument("--variant", default="plain",
                      help="with --render_poses: a variant, or 'none' (raw)")
  parser.add_argument("--model", default="dense", choices=["dense", "sparse"])
  parser.add_argument("--point_size", type=float, default=2.0,
                      help="pixels per point for --model sparse")
  args = parser.parse_args(argv)
  try:
    preset = args.preset
    if preset is None:
      scene_preset = scenes.load_scene(args.scene_dir).meta.get("preset")
      preset = scene_preset if scene_preset in photos.SHARD_IMAGES else "demo"
    if args.render_poses:
      if not args.out:
        parser.error("--render_poses needs --out DIR")
      summary = photos.render_poses(
          args.scene_dir, args.render_poses, args.out, preset,
          None if args.variant == "none" else args.variant, args.model,
          args.point_size)
      print(f"{len(summary['coverage'])} images in {args.out}; mean coverage "
            f"{summary['mean_coverage']:.3f}")
      return 0
    summary = photos.run(args.scene_dir, preset, args.name,
                         args.variants.split(",") if args.variants else None,
                         args.seed, args.shard, args.num_shards,
                         args.shard_images,
                         sampler_overrides=sampler_args(args))
  except (scenes.SynthError, dense.DenseError, labels.LabelsError,
          shaders.ShaderError, sampler.SamplerError, shards.ShardError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 1
  except OSError as e:  # a read-only or full scene directory
    print(f"error: {atomic.describe(e)}", file=sys.stderr)
    return 1
  print(json.dumps(summary, indent=2))
  return 0


if __name__ == "__main__":
  sys.exit(main())
