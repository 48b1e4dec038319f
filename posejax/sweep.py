"""Runs an experiment file: `python -m posejax.sweep experiments/<name>.py`.

    python -m posejax.sweep experiments/w_ablation.py --workdir_root runs/ \
        [--scene_dir data/stadium] [--preset demo] [--parallel N] [--dry_run]

An experiment file defines `get_sweep(ctx)`, returning run points built with
`product`, `zipit` and `sweep` of posejax.eval.sweeps (and reads its results
over seeds with `seeds`, `point_of`, `over_seeds` and `unfinished`, there
too). A point is a dict:

    {"name": "w_rot=0.3",                       # the run's workdir name
     "config": "configs/googlepose.py:preset=demo,scene_dir=...",
     "overrides": {"loss.w": (1, 1, 1, 0.3, 0.3, 0.3)},  # --config.loss.w=...
     "eval": ["testA", "testB", "testC+refine"]}  # splits to score

Each point (posejax.eval.runner) trains in its own `python -m posejax.train`
subprocess (log in `<workdir>/train.log`), is then scored by `python -m
posejax.evaluate`, and is skipped when already done (a split named
`S+refine` is S scored with `evaluate --refine`, render and refine:
posejax.eval.refine): training counts as done once it has exited 0
(`<workdir>/sweep.json` records it), an evaluation once its
`eval/<split>.json` is newer than that. A failed point is reported and the
others still run. The file may define `report(results, ctx) -> markdown` for
its own table layout, `summarize(results, ctx) -> dict` for top-level keys
of the JSON, and `run(ctx) -> (markdown, data)` instead of
`get_sweep` when it is not a training sweep (e.g. structure-based
localization). Results go to `experiments/results/<name>.md` and `.json`,
with the commands that made them.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from posejax.eval import runner
from posejax.eval import sweeps


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(prog="python -m posejax.sweep",
                                   description=__doc__.split("\n")[0])
  parser.add_argument("experiment", help="experiments/<name>.py")
  parser.add_argument("--workdir_root", default="runs")
  parser.add_argument("--scene_dir", default="data/stadium")
  parser.add_argument("--preset", default="demo",
                      choices=("tiny", "demo", "paper"))
  parser.add_argument("--parallel", type=int, default=1)
  parser.add_argument("--results_dir", default="experiments/results")
  parser.add_argument("--set", action="append", default=[], metavar="K=V",
                      help="experiment-specific option (ctx.extra)")
  parser.add_argument("--dry_run", action="store_true",
                      help="print the commands only")
  parser.add_argument("--train_module", default="posejax.train",
                      help=argparse.SUPPRESS)
  parser.add_argument("--eval_module", default="posejax.evaluate",
                      help=argparse.SUPPRESS)
  args = parser.parse_args(argv)
  extra = {}
  for item in args.set:
    k, sep, v = item.partition("=")
    if not sep:
      print(f"error: --set {item!r}: use K=V", file=sys.stderr)
      return 2
    extra[k] = v
  ctx = sweeps.Context(args.preset, args.scene_dir, args.workdir_root,
                       args.results_dir, extra)
  command = "python -m posejax.sweep " + runner.shell(
      argv if argv is not None else sys.argv[1:])
  try:
    module = sweeps.load_experiment(args.experiment)
    name = getattr(module, "NAME", pathlib.Path(args.experiment).stem)
    if hasattr(module, "get_sweep"):
      points = sweeps.normalize(module.get_sweep(ctx), args.experiment)
      root = pathlib.Path(args.workdir_root) / name
      records = runner.run_points(points, root, args.parallel,
                                  args.train_module, args.eval_module,
                                  args.dry_run)
      if args.dry_run:
        for r in records:
          print(r["train_command"])
          print("\n".join(r["eval_commands"]))
        return 0
      report = getattr(module, "report", sweeps.default_report)
      markdown = report(records, ctx)
      data = {"runs": records}
      if hasattr(module, "summarize"):  # experiment-specific top-level keys
        data.update(module.summarize(records, ctx))
      failed = [r["name"] for r in records if r["status"] != "ok"]
    else:
      markdown, data = module.run(ctx)
      failed = data.get("failed", [])
  except sweeps.SweepError as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  md, js = sweeps.write_results(name, markdown, data, ctx, command)
  print(markdown)
  print(f"wrote {md} and {js}")
  if failed:
    print(f"error: {args.experiment}: {len(failed)} run(s) failed: "
          f"{', '.join(failed)} (see their train.log)", file=sys.stderr)
    return 1
  return 0


if __name__ == "__main__":
  sys.exit(main())
