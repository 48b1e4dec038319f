"""Images/s the training input pipeline delivers: `python -m benchmarks.loader`.

    python -m benchmarks.loader [--shard_size 256 --crop 224] [--batch 90] \
        [--threads 1,2,8] [--train_step_json OUT_OF_benchmarks.train_step] \
        [--json OUT]

Writes a throwaway shard directory (random uint8 photos at the paper's
shard size, real and synthesized splits) once under --data, then times
posejax.training.input_pipeline's train dataset exactly as posejax.train
builds it (shuffle, real/synth mix, centre crop, mean subtraction, batching,
grain's threaded prefetch) for each thread count, synth-only and mixed. The
issue's goal: >= 10x what the train step consumes here, and >= 3,000
images/s for a GPU. --train_step_json takes benchmarks.train_step's JSON to
form the ratio.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

from posejax.eval import report


def make_data(root: pathlib.Path, size: int, n_synth: int, n_real: int):
  """Random shards in the scene layout (reused when already complete)."""
  from posejax import shards  # pylint: disable=g-import-not-at-top
  rng = np.random.default_rng(0)
  per = 500
  for sub, split, n in (("synth/bench", "train", n_synth),
                        ("shards", "train", n_real)):
    out = root / sub
    if (out / "manifest.json").exists():
      m = shards.read_manifest(out)
      if (m.get("image_size") == size and m["splits"][split]["count"] == n):
        continue
    k = -(-n // per)
    for i in range(k):
      m = min(per, n - i * per)
      shards.write_shard(out, split, i,
                         rng.integers(0, 256, (m, size, size, 3), np.uint8),
                         np.tile(np.array([0, 0, 0, 1, 0, 0, 0, 0, 0, 0],
                                          np.float32), (m, 1)),
                         [f"{split}_{i}_{j}" for j in range(m)])
    shards.write_manifest(out, {split: k}, {"image_size": size})


def measure(config, sources, batches: int, threads: int) -> float:
  from posejax.training import input_pipeline  # pylint: disable=g-import-not-at-top
  with config.unlocked():
    config.data.num_threads = threads
  mean = [120.0, 120.0, 120.0]
  ds = input_pipeline.train_dataset(config, sources, mean)
  it = input_pipeline.iterate(ds, 0, threads)
  for _ in range(3):  # thread start-up and first page-ins
    next(it)
  t0 = time.perf_counter()
  for _ in range(batches):
    b = next(it)
  dt = time.perf_counter() - t0
  assert b["image"].shape[1] == config.data.crop
  return batches * config.batch_size / dt


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(prog="python -m benchmarks.loader",
                                   description=__doc__.split("\n")[0])
  parser.add_argument("--data", default="runs/bench_loader_data")
  parser.add_argument("--shard_size", type=int, default=256)
  parser.add_argument("--crop", type=int, default=224)
  parser.add_argument("--batch", type=int, default=90)
  parser.add_argument("--batches", type=int, default=20)
  parser.add_argument("--threads", default="1,2,8")
  parser.add_argument("--num_synth", type=int, default=3000)
  parser.add_argument("--num_real", type=int, default=500)
  parser.add_argument("--train_step_json", default=None)
  parser.add_argument("--json", default=None)
  args = parser.parse_args(argv)
  from configs import common  # pylint: disable=g-import-not-at-top
  from posejax.training import input_pipeline  # pylint: disable=g-import-not-at-top
  root = pathlib.Path(args.data)
  make_data(root, args.shard_size, args.num_synth, args.num_real)
  step_rate = None
  if args.train_step_json:
    step_rate = json.loads(pathlib.Path(args.train_step_json).read_text()
                           ).get("posejax_img_per_s")
  rows = []
  for mix, frac in (("synth only", 0.0), ("real 0.5 + synth", 0.5)):
    config = common.base_config("paper", str(root), "bench", "googlenet")
    with config.unlocked():
      config.data.crop = args.crop
      config.batch_size = args.batch
      config.data.real_fraction = frac
    sources = input_pipeline.train_sources(config)
    for threads in (int(t) for t in args.threads.split(",")):
      rate = measure(config, sources, args.batches, threads)
      rows.append({"data": mix, "threads": threads, "img_per_s": rate,
                   "ratio_to_train_step": rate / step_rate if step_rate
                   else None})
  print(f"machine: {report.machine_description()}; shards {args.shard_size}px, crop "
        f"{args.crop}, batch {args.batch}")
  print(f"{'data':<18} {'threads':>7} {'img/s':>9} {'x train step':>13}")
  for r in rows:
    ratio = f"{r['ratio_to_train_step']:.1f}" if r["ratio_to_train_step"] \
        else "-"
    print(f"{r['data']:<18} {r['threads']:>7} {r['img_per_s']:9.0f} "
          f"{ratio:>13}")
  if step_rate:
    print(f"train step consumes {step_rate:.1f} img/s "
          f"({args.train_step_json}); goal: loader >= 10x")
  if args.json:
    pathlib.Path(args.json).write_text(json.dumps(
        {"machine": report.machine_description(), "shard_size": args.shard_size,
         "crop": args.crop, "batch": args.batch,
         "train_step_img_per_s": step_rate, "rows": rows}, indent=2))
  return 0


if __name__ == "__main__":
  sys.exit(main())
