"""Scores a trained run on a labelled split: `python -m posejax.evaluate`.

    python -m posejax.evaluate --workdir runs/x [--split testA|testB|testC|DIR:SPLIT]
    python -m posejax.evaluate --retrieval real|synth --scene_dir D
        [--synth_name N] --workdir runs/retrieval_real [--split ...]

`testA` is the real held-out frames (`<scene_dir>/shards`), `testC` the
real photos taken off the capture path (same shards; built-in places have
them, posejax.scene.procedural.queries), `testB` the synthesized test photos (`<scene_dir>/synth/<synth_name>`; a run trained
without synthesized photos, like PoseNet*, is scored on the preset's
synthesis), `train` the real train frames, and `DIR:SPLIT` any shard
directory (relative paths are tried against the scene dir too, so
`synth/dusk:testA` works). Writes `W/eval/<name>.json` (summary, timing,
model size) and `W/eval/<name>.csv` (one row per frame); with --step N they
go to `W/eval/step_N/` instead, so the final scores, which sweeps, the
demo report and the figures read from `W/eval/`, stay the final step's.
With --refine each prediction is rendered and refined against the dense
model (posejax.eval.refine) and scored as `eval/<split>_refined`.
With --retrieval the method is the nearest-neighbour baseline
(posejax.eval.retrieval) against the real train frames or the synthesized
train photos; W then only receives its config.json and eval/.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from posejax import atomic
from posejax import shards
from posejax.eval import evaluation


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(
      prog="python -m posejax.evaluate", description=__doc__.split("\n")[0])
  parser.add_argument("--workdir", required=True)
  parser.add_argument("--retrieval", choices=("real", "synth"),
                      help="score the nearest-neighbour baseline against "
                      "this database instead of a trained run")
  parser.add_argument("--scene_dir", help="with --retrieval: the scene")
  parser.add_argument("--synth_name", default="",
                      help="with --retrieval: synth/<name> (default: preset)")
  parser.add_argument("--preset", default="demo",
                      help="with --retrieval: the preset (testB's default)")
  parser.add_argument("--every", type=int, default=1,
                      help="with --retrieval: keep every k-th database image "
                      "(capture order), as config.data.real_every does")
  parser.add_argument("--split", action="append", default=None,
                      help="testA, testB, testC, train or DIR:SPLIT "
                      "(repeatable; "
                      "default testA)")
  parser.add_argument("--refine", action="store_true",
                      help="render and refine each prediction against the "
                      "dense model (posejax.eval.refine); scored as "
                      "eval/<split>_refined")
  parser.add_argument("--step", type=int, default=None,
                      help="checkpoint step (default: the latest); its "
                      "scores go to W/eval/step_N/")
  parser.add_argument("--batch_size", type=int, default=None,
                      help="default: the run's eval batch size")
  parser.add_argument("--latency_runs", type=int, default=0,
                      help="also time this many batch-1 calls (p50, p99)")
  parser.add_argument("--no_verify", action="store_true",
                      help="skip the shard images' checksums (sizes and the "
                      "pose and name arrays' checksums are always checked)")
  args = parser.parse_args(argv)
  workdir = pathlib.Path(args.workdir)
  from posejax.training import inference  # pylint: disable=g-import-not-at-top
  from posejax.eval import retrieval  # pylint: disable=g-import-not-at-top
  try:
    if args.retrieval:
      if not args.scene_dir:
        parser.error("--retrieval needs --scene_dir")
      predictor = retrieval.Predictor(args.scene_dir, args.retrieval,
                                      args.synth_name, args.preset,
                                      every=args.every)
      predictor.write_config(workdir)
    elif args.every != 1:
      parser.error("--every thins a retrieval database; a trained run's "
                   "frames are set by its config.data.real_every")
    else:
      predictor = inference.load_workdir(workdir, step=args.step)
    if args.refine:
      from posejax.eval import refine  # pylint: disable=g-import-not-at-top
      predictor = refine.Refiner(predictor)
  except (inference.WorkdirError, retrieval.RetrievalError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  for spec in args.split or ["testA"]:
    try:
      summary = evaluation.evaluate(
          predictor, workdir, spec, args.batch_size, args.latency_runs,
          verify=not args.no_verify,
          out_dir=evaluation.eval_dir(workdir, args.step))
    except (evaluation.EvalError, shards.ShardError, ValueError) as e:
      print(f"error: {workdir}: split {spec}: {e}", file=sys.stderr)
      return 2
    except OSError as e:  # a read-only or full workdir
      print(f"error: {atomic.describe(e)}", file=sys.stderr)
      return 2
    print(evaluation.format_summary(summary))
  return 0


if __name__ == "__main__":
  sys.exit(main())
