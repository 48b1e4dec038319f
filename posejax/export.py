"""A trained run as one file: `python -m posejax.export`.

    python -m posejax.export --workdir runs/x --out stadium.posejax [--step N]
    python -m posejax.export --workdir runs/x --format onnx --out stadium.onnx
    python -m posejax.export --model stadium.posejax --format onnx --out S.onnx
    python -m posejax.export --info stadium.posejax

posejax (the default): the localizer file posejax.load and `predict
--model` read (posejax.localizer: parameters, config, normalization, camera,
frame; checksummed). onnx: the same query as an ONNX graph from uint8
pixels at the shard size to the 10 label columns (posejax.onnx_export;
--batch photos a call). --info prints a localizer file's description.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

from posejax import atomic
from posejax import localizer as localizer_lib
from posejax import onnx_export


def _describe(path) -> str:
  meta, _ = localizer_lib.read_file(path)
  scene = meta.get("scene", {})
  lines = [f"{path}: posejax localizer, format {meta.get('format_version')}, "
           f"posejax {meta.get('posejax_version')}",
           f"  model {meta.get('model')} ({meta.get('num_params', 0):,} "
           f"parameters), step {meta.get('step')}, from {meta.get('source')}",
           f"  scene {scene.get('scene')!r}: {scene.get('image_size')} px "
           f"square input, units {scene.get('units')}, imported frame "
           f"{'yes' if scene.get('rotation_scene_from_imported') else 'no'}"]
  cam = scene.get("camera")
  if cam:
    lines.append(f"  camera {cam['model']} {cam['width']}x{cam['height']} "
                 f"{json.dumps(cam['params'])}")
  return "\n".join(lines)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(prog="python -m posejax.export",
                                   description=__doc__.split("\n")[0])
  source = parser.add_mutually_exclusive_group(required=True)
  source.add_argument("--workdir", help="a training workdir")
  source.add_argument("--model", help="a localizer file (for --format onnx)")
  source.add_argument("--info", help="describe a localizer file and exit")
  parser.add_argument("--out", help="the file to write")
  parser.add_argument("--format", choices=("posejax", "onnx"),
                      default="posejax")
  parser.add_argument("--step", type=int, default=None,
                      help="with --workdir: a checkpoint other than the last")
  parser.add_argument("--batch", type=int, default=1,
                      help="with --format onnx: photos per call")
  args = parser.parse_args(argv)
  try:
    if args.info:
      print(_describe(args.info))
      return 0
    if not args.out:
      parser.error("--out is required")
    out = pathlib.Path(args.out)
    if not out.parent.is_dir():
      print(f"error: {out.parent}: --out's folder does not exist",
            file=sys.stderr)
      return 2
    if args.model and args.step is not None:
      print("error: --step chooses a workdir's checkpoint; a --model file "
            "holds one step", file=sys.stderr)
      return 2
    if args.batch < 1:
      print(f"error: --batch {args.batch}: use 1 or more", file=sys.stderr)
      return 2
    loc = (localizer_lib.Localizer.from_workdir(args.workdir, args.step)
           if args.workdir else localizer_lib.Localizer.from_file(args.model))
    if args.format == "posejax":
      size = loc.save(out)
    else:
      size = onnx_export.export(loc, out, batch=args.batch)
  except (localizer_lib.LocalizerError, onnx_export.OnnxError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  except OSError as e:  # a read-only or full --out folder
    print(f"error: {atomic.describe(e)}", file=sys.stderr)
    return 2
  print(f"wrote {out} ({args.format}, {size / 2**20:.1f} MB): "
        f"{loc.config.model.name} at step {loc.step}, scene {loc.scene!r}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
