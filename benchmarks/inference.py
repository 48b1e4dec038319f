"""Batch-1 latency and model size per trained model, beside structure-based
localization's time per query: `python -m benchmarks.inference`.

    python -m benchmarks.inference --workdirs runs/table2/* [--runs 50] \
        [--structure experiments/results/structure_based.json] [--json OUT]

Each workdir is loaded through posejax.training.inference.load (the interface
evaluate uses), fed one shard-sized image at a time after a warm-up call
(the compile), and timed end to end per call: preprocessing, the jitted
forward pass and the device-to-host copy of the pose.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

from posejax.eval import report


def measure(workdir, runs: int, size: int | None = None) -> dict:
  import jax  # pylint: disable=g-import-not-at-top
  from posejax.training import inference  # pylint: disable=g-import-not-at-top
  from posejax import predict  # pylint: disable=g-import-not-at-top
  pred = inference.load(workdir)
  if hasattr(pred, "batch_size"):
    pred.batch_size = 1  # it pads every call to its batch size
  s = size or predict.shard_size(pred)
  image = np.random.default_rng(0).integers(0, 256, (1, s, s, 3), np.uint8)
  t0 = time.perf_counter()
  np.asarray(pred(image))
  first = time.perf_counter() - t0
  times = []
  for _ in range(runs):
    t0 = time.perf_counter()
    np.asarray(pred(image))
    times.append(1000 * (time.perf_counter() - t0))
  n = int(getattr(pred, "num_params", 0))
  return {"workdir": str(workdir), "model": str(pred.config.model.name),
          "image_size": s, "p50_ms": float(np.percentile(times, 50)),
          "p99_ms": float(np.percentile(times, 99)),
          "mean_ms": float(np.mean(times)), "first_call_s": first,
          "num_params": n, "model_size_mb": n * 4 / 2**20, "runs": runs,
          "backend": jax.default_backend()}


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(prog="python -m benchmarks.inference",
                                   description=__doc__.split("\n")[0])
  parser.add_argument("--workdirs", nargs="+", required=True)
  parser.add_argument("--runs", type=int, default=50)
  parser.add_argument("--image_size", type=int, default=None,
                      help="override the run's shard size")
  parser.add_argument("--structure",
                      default="experiments/results/structure_based.json")
  parser.add_argument("--json", default=None)
  args = parser.parse_args(argv)
  rows = []
  for w in args.workdirs:
    if not (pathlib.Path(w) / "config.json").exists():
      print(f"error: {w}: no config.json; not a training workdir",
            file=sys.stderr)
      return 2
    rows.append(measure(w, args.runs, args.image_size))
  print(f"machine: {report.machine_description()}")
  print(f"{'model':<12} {'workdir':<36} {'size':>5} {'p50 ms':>8} "
        f"{'p99 ms':>8} {'params':>11} {'MB':>7}")
  for r in rows:
    print(f"{r['model']:<12} {r['workdir'][-36:]:<36} {r['image_size']:>5} "
          f"{r['p50_ms']:8.2f} {r['p99_ms']:8.2f} {r['num_params']:>11,} "
          f"{r['model_size_mb']:7.1f}")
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
  else:
    print(f"\n(no {sp}: run experiments/structure_based.py for the "
          "structure-based column)")
  if args.json:
    pathlib.Path(args.json).write_text(json.dumps(
        {"machine": report.machine_description(), "models": rows,
         "structure_based": structure and structure.get("maps"),
         "structure_sift_ms": structure and structure.get("sift_ms")},
        indent=2))
  return 0


if __name__ == "__main__":
  sys.exit(main())
