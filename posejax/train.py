"""Trains a pose regressor: `python -m posejax.train --config C --workdir W`.

    python -m posejax.train --config configs/googlepose.py:preset=tiny,scene_dir=D \
        --workdir runs/x [--config.optim.base_lr=1e-4 ...]

The command: the config, XLA's flags, jax.distributed, and exit codes. The
run itself (what W holds, resuming, the step) is posejax.training.trainer
and posejax.training.step.
"""

from __future__ import annotations

import argparse
import os
import sys

import jax

from posejax import atomic, configlib, shards
from posejax.training import checkpointing, inference, input_pipeline, logger
from posejax.training.trainer import TrainError, train


def add_xla_flags(flags: str) -> None:
  """Appends `flags` to XLA_FLAGS; XLA reads it once, when jax first runs."""
  current = os.environ.get("XLA_FLAGS", "")
  new = [f for f in flags.split() if f not in current.split()]
  if not new:  # none, or all already there (a second config in one process)
    return
  from jax._src import xla_bridge  # pylint: disable=g-import-not-at-top
  if xla_bridge.backends_are_initialized():
    raise TrainError(f"xla_flags {' '.join(new)!r}: jax has already started, "
                     "so XLA would ignore them; set XLA_FLAGS before running")
  os.environ["XLA_FLAGS"] = " ".join(current.split() + new)


def main(argv=None) -> int:
  argv = list(sys.argv[1:] if argv is None else argv)
  try:
    spec, overrides, rest = configlib.split_argv(argv)
  except configlib.ConfigError as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  parser = argparse.ArgumentParser(
      prog="python -m posejax.train",
      description="Train a pose regressor (see docs/training.md). Config: "
      "--config configs/X.py[:preset=tiny|demo|paper,scene_dir=D] and "
      "--config.a.b=v overrides.")
  parser.add_argument("--workdir", required=True)
  parser.add_argument("--distributed", action="store_true",
                      help="call jax.distributed.initialize() first (one "
                      "process per host; see docs/training.md); on a "
                      "cluster jax finds the rest itself, elsewhere give "
                      "the three flags below")
  parser.add_argument("--coordinator_address",
                      help="host:port of process 0 (with --distributed)")
  parser.add_argument("--num_processes", type=int)
  parser.add_argument("--process_id", type=int)
  parser.add_argument("--config_changed_ok", action="store_true",
                      help="resume a workdir whose config.json differs")
  parser.add_argument("--no_progress", action="store_true")
  args = parser.parse_args(rest)
  if spec is None:
    parser.error("--config is required")
  try:
    config = configlib.load(spec, overrides)
  except configlib.ConfigError as e:
    print(f"error: {spec.partition(':')[0]}: {e}", file=sys.stderr)
    return 2
  add_xla_flags(config.get("xla_flags", ""))
  if args.distributed:
    jax.distributed.initialize(args.coordinator_address, args.num_processes,
                               args.process_id)
  elif args.coordinator_address or args.num_processes or args.process_id:
    parser.error("--coordinator_address, --num_processes and --process_id "
                 "need --distributed")
  try:
    train(config, args.workdir, args.config_changed_ok,
          progress=not args.no_progress)
  except (input_pipeline.DataError, shards.ShardError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  except (configlib.ConfigError, TrainError, FileNotFoundError,
          inference.WorkdirError, checkpointing.CheckpointSaveError,
          logger.MetricsError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 1
  except OSError as e:  # a read-only or full --workdir
    print(f"error: {atomic.describe(e)}", file=sys.stderr)
    return 1
  return 0


if __name__ == "__main__":
  sys.exit(main())
