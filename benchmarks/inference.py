"""Batch-1 latency and size of a localizer in its three forms, side by side:
`python -m benchmarks.inference`.

    python -m benchmarks.inference [--families googlepose posenet ...] \
        [--workdirs runs/demo/*_dagger ...] [--preset demo] [--runs 100] \
        [--structure experiments/results/structure_based.json] [--json OUT]

For each model, in one process and interleaved call by call (so the
machine's load hits all three alike):
- jax: the workdir's predictor (posejax.training.inference.Predictor, what
  evaluate scores), fed one shard-sized uint8 image;
- file: the exported localizer file loaded back (posejax.load) and asked
  `predict(image)`: its preparation (8-bit RGB, square resize) included;
- onnx: the ONNX export run by onnxruntime on the same prepared pixels;
- photo: the loaded file asked for a photo at the capture camera's size
  (640x480 where the model has none): undistortion and resize included.
Each call is timed end to end after a warm-up (the compile); p50 / p99 of
--runs calls. --families measures each family's demo-preset config with
freshly initialized weights (latency and size do not depend on the values;
the statistics are fitted to random poses), --workdirs trained runs.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile
import time
import warnings

import numpy as np

from posejax.eval import report

FAMILIES = ("posenet", "googlepose", "caffepose", "vggpose", "effpose")


def random_localizer(family: str, preset: str):
  """A Localizer of configs/<family>.py at `preset`, freshly initialized."""
  from posejax import configlib, geometry, localizer, models, presets  # pylint: disable=g-import-not-at-top,multiple-imports
  from posejax.models import xla_cpu  # pylint: disable=g-import-not-at-top
  from posejax.training import anchors, losses, preprocessing  # pylint: disable=g-import-not-at-top,multiple-imports
  config = configlib.load(f"configs/{family}.py:preset={preset}")
  kind = losses.target_kind(config.loss)
  rng = np.random.default_rng(0)
  rows = geometry.label_from_pose(
      geometry.random_rotations(256, rng), rng.uniform(-20, 20, (256, 3)))
  targets = geometry.target_from_label(rows, kind)
  stats = {"mean": [120.0, 118.0, 110.0],
           "target_mean": targets.mean(0).tolist(),
           "target_std": targets.std(0).tolist(),
           **anchors.fit_sets(targets, kind, config.model)}
  side = preprocessing.net_side(config)
  variables = xla_cpu.init_variables(models.build(config.model, kind),
                                 (1, side, side, 3), 0)
  size = presets.SHARD_SIZE[preset]
  facts = {"scene": "random", "image_size": size, "camera": None,
           "pinhole": None, "units": "m", "rotation_scene_from_imported": None}
  return localizer.Localizer(config, variables, stats, facts, 0, family)


def measure(name: str, loc, runs: int, tmp: pathlib.Path) -> dict:
  import jax  # pylint: disable=g-import-not-at-top
  import posejax  # pylint: disable=g-import-not-at-top
  from posejax import onnx_export  # pylint: disable=g-import-not-at-top
  file_path, onnx_path = tmp / f"{name}.posejax", tmp / f"{name}.onnx"
  file_bytes = loc.save(file_path)
  t0 = time.perf_counter()
  loaded = posejax.load(file_path)
  load_s = time.perf_counter() - t0
  t0 = time.perf_counter()
  onnx_bytes = onnx_export.export(loaded, onnx_path)
  export_s = time.perf_counter() - t0
  session = onnx_export.OnnxLocalizer(onnx_path)
  jax_pred = loc.predictor
  jax_pred.batch_size = 1  # it pads every call to its batch size
  s = loc.image_size
  rng = np.random.default_rng(0)
  image = rng.integers(0, 256, (1, s, s, 3), np.uint8)
  cam = loc.facts.get("camera") or {"width": 640, "height": 480}
  photo = rng.integers(0, 256, (int(cam["height"]), int(cam["width"]), 3),
                       np.uint8)
  calls = {"jax": lambda: jax_pred(image),
           "file": lambda: loaded.predict(image[0]),
           "onnx": lambda: session(image),
           "photo": lambda: loaded.predict(photo)}
  first = {}
  # A prepared square is not the capture camera's shape: no warning for it.
  warnings.filterwarnings("ignore", message=".*capture camera's shape")
  for key, call in calls.items():
    t0 = time.perf_counter()
    call()
    first[key] = time.perf_counter() - t0
  times = {k: [] for k in calls}
  for _ in range(runs):
    for key, call in calls.items():
      t0 = time.perf_counter()
      call()
      times[key].append(1000 * (time.perf_counter() - t0))
  out = {"model": name, "family": str(loc.config.model.name),
         "image_size": s, "num_params": loc.num_params,
         "file_mb": file_bytes / 2**20, "onnx_mb": onnx_bytes / 2**20,
         "load_s": load_s, "onnx_export_s": export_s, "runs": runs,
         "backend": jax.default_backend()}
  for key, t in times.items():
    out[f"{key}_p50_ms"] = float(np.percentile(t, 50))
    out[f"{key}_p99_ms"] = float(np.percentile(t, 99))
    out[f"{key}_first_call_s"] = first[key]
  return out


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(prog="python -m benchmarks.inference",
                                   description=__doc__.split("\n")[0])
  parser.add_argument("--families", nargs="*", default=None,
                      help=f"configs to measure freshly initialized "
                      f"(default: all of {', '.join(FAMILIES)} when no "
                      "--workdirs are given)")
  parser.add_argument("--workdirs", nargs="*", default=())
  parser.add_argument("--preset", default="demo")
  parser.add_argument("--runs", type=int, default=100)
  parser.add_argument("--structure",
                      default="experiments/results/structure_based.json")
  parser.add_argument("--json", default=None)
  args = parser.parse_args(argv)
  from posejax import localizer  # pylint: disable=g-import-not-at-top
  families = (args.families if args.families is not None
              else ([] if args.workdirs else list(FAMILIES)))
  for f in families:
    if f not in FAMILIES:
      print(f"error: --families {f}: use {', '.join(FAMILIES)}",
            file=sys.stderr)
      return 2
  rows = []
  with tempfile.TemporaryDirectory() as tmp:
    for f in families:
      rows.append(measure(f, random_localizer(f, args.preset), args.runs,
                          pathlib.Path(tmp)))
    for w in args.workdirs:
      try:
        loc = localizer.Localizer.from_workdir(w)
      except localizer.LocalizerError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
      rows.append(measure(pathlib.Path(w).name, loc, args.runs,
                          pathlib.Path(tmp)))
  print(f"machine: {report.machine_description()}")
  print(f"{'model':<18} {'px':>4} {'params':>10} {'file MB':>8} "
        f"{'onnx MB':>8} | p50 / p99 ms: {'jax':>13} {'file':>13} "
        f"{'onnx':>13} {'photo':>13}")
  for r in rows:
    cells = " ".join(f"{r[k + '_p50_ms']:6.2f}/{r[k + '_p99_ms']:6.2f}"
                     for k in ("jax", "file", "onnx", "photo"))
    print(f"{r['model']:<18} {r['image_size']:>4} {r['num_params']:>10,} "
          f"{r['file_mb']:8.2f} {r['onnx_mb']:8.2f} |               {cells}")
  structure = None
  sp = pathlib.Path(args.structure)
  if sp.exists():
    structure = json.loads(sp.read_text())
    print("\nstructure-based (experiments/structure_based.py), per query:")
    sift = structure.get("sift_ms") or 0.0
    for m in structure.get("maps", []):
      total = sift + m["match_ms"] + m["pnp_ms"]
      print(f"  {m['map']:<26} {m['points']:>9,} points {m['map_mb']:7.1f} MB"
            f"  {total:8.1f} ms (SIFT {sift:.0f} + match {m['match_ms']:.1f}"
            f" + PnP {m['pnp_ms']:.1f})")
  if args.json:
    pathlib.Path(args.json).write_text(json.dumps(
        {"machine": report.machine_description(), "models": rows,
         "structure_based": structure and structure.get("maps"),
         "structure_sift_ms": structure and structure.get("sift_ms")},
        indent=2))
  return 0


if __name__ == "__main__":
  sys.exit(main())
