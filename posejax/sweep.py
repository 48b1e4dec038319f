"""Runs an experiment file: `python -m posejax.sweep experiments/<name>.py`.

    python -m posejax.sweep experiments/w_ablation.py --workdir_root runs/ \
        [--scene_dir data/stadium] [--preset demo] [--parallel N] [--dry_run]

An experiment file defines `get_sweep(ctx)`, returning run points built with
`product`, `zipit` and `sweep` below (and reads its results over seeds with
`seeds`, `point_of`, `over_seeds` and `unfinished`). A point is a dict:

    {"name": "w_rot=0.3",                       # the run's workdir name
     "config": "configs/googlepose.py:preset=demo,scene_dir=...",
     "overrides": {"loss.w": (1, 1, 1, 0.3, 0.3, 0.3)},  # --config.loss.w=...
     "eval": ["testA", "testB", "testC+refine"]}  # splits to score

Each point trains in its own `python -m posejax.train` subprocess (log in
`<workdir>/train.log`), is then scored by `python -m posejax.evaluate`, and
is skipped when already done (a split named `S+refine` is S scored with
`evaluate --refine`, render and refine: posejax.eval.refine): training counts as done once it has exited 0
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
import concurrent.futures
import dataclasses
import importlib.util
import itertools
import json
import pathlib
import re
import shlex
import subprocess
import sys
import time

from posejax import atomic
from posejax import evaluate
from posejax import shards
from posejax.eval import metrics


class SweepError(ValueError):
  """An experiment file or point that cannot be run."""


# -- building sweeps ----------------------------------------------------------


def sweep(key: str, values) -> list[dict]:
  """One axis: [{key: v} for v in values]."""
  return [{key: v} for v in values]


def product(*axes) -> list[dict]:
  """Every combination of the axes' points (later axes vary fastest)."""
  out = []
  for combo in itertools.product(*axes):
    merged = {}
    for point in combo:
      merged.update(point)
    out.append(merged)
  return out


def zipit(*axes) -> list[dict]:
  """Points taken side by side from equally long axes."""
  lengths = {len(a) for a in axes}
  if len(lengths) > 1:
    raise SweepError(f"zipit needs axes of one length, got {sorted(lengths)}")
  return [dict(itertools.chain.from_iterable(p.items() for p in combo))
          for combo in zip(*axes)]


def point_name(overrides: dict) -> str:
  """A stable, filesystem-safe run name from a point's overrides."""
  if not overrides:
    return "default"
  parts = [f"{k.split('.')[-1]}={v}" for k, v in sorted(overrides.items())]
  return re.sub(r"[^A-Za-z0-9_.=,+-]+", "_", ",".join(parts))


# -- reading results over seeds (for experiment files) -----------------------


def seeds(ctx, default: str = "0,1,2") -> list[int]:
  """`--set seeds=0,1,2` as ints (the default when it is not set)."""
  return [int(s) for s in str(ctx.extra.get("seeds", default)).split(",")]


def point_of(name: str) -> str:
  """A run name less its `_seed<k>`: the point it is one seed of."""
  return name.rsplit("_seed", 1)[0]


def over_seeds(records) -> dict:
  """{point: {split: summary}}, each number the median over the point's
  finished seeds with `_min` / `_max` beside the two medians
  (eval.report.aggregate_seeds); a seed that failed is left out."""
  from posejax.eval import report  # pylint: disable=g-import-not-at-top
  per = {}
  for r in records:
    per.setdefault(point_of(r["name"]), []).append(
        r["eval"] if r["status"] == "ok" else None)
  return report.aggregate_seeds(per)


def unfinished(records) -> list[str]:
  """Markdown lines naming the runs that did not finish ([] if all did)."""
  failed = [f"{r['name']} ({r['status']})" for r in records
            if r["status"] != "ok"]
  return ["", "Not finished: " + ", ".join(failed)] if failed else []


@dataclasses.dataclass
class Context:
  """What an experiment file may depend on (from the sweep command line)."""
  preset: str = "demo"
  scene_dir: str = "data/stadium"
  workdir_root: str = "runs"
  results_dir: str = "experiments/results"
  extra: dict = dataclasses.field(default_factory=dict)


# -- running ------------------------------------------------------------------


def load_experiment(path):
  path = pathlib.Path(path)
  if not path.is_file():
    raise SweepError(f"{path}: experiment file does not exist")
  spec = importlib.util.spec_from_file_location(f"_experiment_{path.stem}", path)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  if not hasattr(module, "get_sweep") and not hasattr(module, "run"):
    raise SweepError(f"{path}: defines neither get_sweep(ctx) nor run(ctx)")
  return module


def normalize(points, path) -> list[dict]:
  out, seen = [], set()
  for i, p in enumerate(points):
    if "config" not in p:
      raise SweepError(f"{path}: point {i} has no 'config' spec")
    p = {"overrides": {}, "eval": ["testA"], **p}
    p.setdefault("name", point_name(p["overrides"]))
    if p["name"] in seen:
      raise SweepError(f"{path}: two points are named {p['name']!r}; give "
                       "them distinct 'name's")
    seen.add(p["name"])
    out.append(p)
  return out


def _format_value(v) -> str:
  if isinstance(v, bool):
    return "true" if v else "false"
  return str(v)


def train_command(point: dict, workdir: pathlib.Path,
                  module: str = "posejax.train") -> list[str]:
  return ([sys.executable, "-m", module, "--config", point["config"],
           "--workdir", str(workdir)] +
          [f"--config.{k}={_format_value(v)}"
           for k, v in point["overrides"].items()])


REFINED = "+refine"  # "testC+refine": testC, with evaluate --refine


def eval_command(workdir: pathlib.Path, splits,
                 module: str = "posejax.evaluate") -> list[str]:
  """One process for the plain splits (loading and compiling the model
  costs more than scoring a test set); the `+refine` ones follow in a
  second, under --refine."""
  plain = [s for s in splits if not s.endswith(REFINED)]
  refined = [s[:-len(REFINED)] for s in splits if s.endswith(REFINED)]
  cmd = [sys.executable, "-m", module, "--workdir", str(workdir)]
  out = cmd + [a for s in plain for a in ("--split", s)] if plain else []
  if refined:
    out = out + ([";"] if out else []) + cmd + ["--refine"] + [
        a for s in refined for a in ("--split", s)]
  return out


def _commands(cmd: list[str]) -> list[list[str]]:
  """eval_command's list, split at its ";" into the processes it runs."""
  out = [[]]
  for a in cmd:
    if a == ";":
      out.append([])
    else:
      out[-1].append(a)
  return [c for c in out if c]


def _shell(cmd) -> str:
  """The command as a user would type it (`python`, not the venv's path)."""
  cmd = ["python" if c == sys.executable else c for c in cmd]
  return " ".join(shlex.quote(c) for c in cmd)


def _run_logged(cmd, log: pathlib.Path | None, env=None) -> int:
  """Runs cmd with its output appended to `log`, or shown when log is None."""
  if log is None:
    print(f"$ {_shell(cmd)}", flush=True)
    return subprocess.run(cmd, env=env, check=False).returncode
  with open(log, "a") as f:
    f.write(f"\n$ {_shell(cmd)}\n")
    f.flush()
    return subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT,
                          env=env, check=False).returncode


def run_point(point: dict, root: pathlib.Path, train_module: str,
              eval_module: str, dry_run: bool = False,
              show_output: bool = False) -> dict:
  """Trains (unless done) and evaluates one point; returns its record."""
  workdir = root / point["name"]
  record = {"name": point["name"], "config": point["config"],
            "overrides": point["overrides"], "workdir": str(workdir),
            "train_command": _shell(train_command(point, workdir,
                                                  train_module)),
            "eval_commands": [_shell(c) for c in _commands(
                eval_command(workdir, point["eval"], eval_module))],
            "status": "ok", "eval": {}}
  if dry_run:
    record["status"] = "dry_run"
    return record
  workdir.mkdir(parents=True, exist_ok=True)
  marker = workdir / "sweep.json"
  log = None if show_output else workdir / "train.log"
  done = json.loads(marker.read_text()) if marker.exists() else None
  record["trained_now"] = False
  if done is None or done.get("train_command") != record["train_command"]:
    t0 = time.time()
    rc = _run_logged(train_command(point, workdir, train_module), log)
    if rc:
      record.update(status="train_failed", returncode=rc,
                    log=str(log or "(shown)"))
      return record
    done = {"train_command": record["train_command"],
            "train_s": time.time() - t0, "finished": time.time()}
    shards.write_json_atomic(marker, done)
    record["trained_now"] = True
  record["train_s"] = done.get("train_s")
  def out(split):
    if split.endswith(REFINED):
      return workdir / "eval" / (
          f"{evaluate.eval_name(split[:-len(REFINED)])}_refined.json")
    return workdir / "eval" / f"{evaluate.eval_name(split)}.json"
  pending = [s for s in point["eval"] if not out(s).exists() or
             out(s).stat().st_mtime < done["finished"]]
  for cmd in _commands(eval_command(workdir, pending, eval_module)):
    rc = _run_logged(cmd, log)
    if rc:
      record.update(status="eval_failed", returncode=rc,
                    log=str(log or "(shown)"))
      break
  for split in point["eval"]:
    if out(split).exists() and out(split).stat().st_mtime >= done["finished"]:
      record["eval"][split] = json.loads(out(split).read_text())
    elif record["status"] == "ok":
      record["status"] = "eval_failed"
  return record


def run_points(points, root, parallel: int = 1, train_module="posejax.train",
               eval_module="posejax.evaluate", dry_run=False) -> list[dict]:
  root = pathlib.Path(root)
  records = [None] * len(points)
  t0 = time.time()
  worked = 0  # points that trained now (skipped ones cost nothing)
  with concurrent.futures.ThreadPoolExecutor(max(1, parallel)) as pool:
    futures = {pool.submit(run_point, p, root, train_module, eval_module,
                           dry_run): i for i, p in enumerate(points)}
    for k, fut in enumerate(concurrent.futures.as_completed(futures), 1):
      i = futures[fut]
      records[i] = fut.result()
      r = records[i]
      worked += bool(r.get("trained_now"))
      print(f"[{k}/{len(points)}] {r['name']}: {r['status']}"
            + "".join(f"; {s} {e['median_position_m']:.3f} m "
                      f"{e['median_rotation_deg']:.2f} deg"
                      for s, e in r["eval"].items())
            + progress(k, len(points), worked, time.time() - t0, parallel),
            flush=True)
  return records


def progress(done: int, total: int, trained: int, elapsed_s: float,
             parallel: int = 1) -> str:
  """"; 3 done, 5 left, ETA 12 min": the points left at the mean time of
  those that trained in this invocation (a resumed sweep skips the rest)."""
  left = total - done
  text = f" | {done} done, {left} left"
  if left and trained:
    eta = elapsed_s / trained * left / max(1, min(parallel, left))
    text += f", ETA {eta / 60:.0f} min"
  return text


# -- results ------------------------------------------------------------------

COLUMNS = (("median_position_m", "median m", "{:.3f}"),
           ("median_rotation_deg", "median deg", "{:.2f}"),
           ("mean_position_m", "mean m", "{:.3f}"),
           ("mean_rotation_deg", "mean deg", "{:.2f}"),
           (metrics.recall_key(0.5, 5.0), "0.5m/5deg", "{:.0%}"),
           (metrics.recall_key(5.0, 10.0), "5m/10deg", "{:.0%}"),
           ("inference_ms_per_image", "ms/img", "{:.2f}"))


def default_report(records, ctx: Context) -> str:
  """A markdown table: one row per (run, split)."""
  head = ["run", "split"] + [c[1] for c in COLUMNS]
  lines = ["| " + " | ".join(head) + " |",
           "|" + "---|" * len(head)]
  for r in records:
    if not r["eval"]:
      lines.append(f"| {r['name']} | ({r['status']}) |" + " |" * len(COLUMNS))
    for split, s in r["eval"].items():
      cells = [fmt.format(s[k]) if k in s else "" for k, _, fmt in COLUMNS]
      lines.append(f"| {r['name']} | {split} | " + " | ".join(cells) + " |")
  return "\n".join(lines)


def write_results(name: str, markdown: str, data: dict, ctx: Context,
                  command: str) -> tuple[pathlib.Path, pathlib.Path]:
  out = pathlib.Path(ctx.results_dir)
  out.mkdir(parents=True, exist_ok=True)
  md = out / f"{name}.md"
  js = out / f"{name}.json"
  stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
  text = (f"# {name}\n\nMade by `{command}` ({stamp}; preset {ctx.preset}, "
          f"scene {ctx.scene_dir}).\n\n{markdown}\n")
  runs = data.get("runs", [])
  cmds = [c for r in runs for c in [r.get("train_command")] +
          r.get("eval_commands", []) if c]
  if cmds:
    text += "\nCommands per run:\n\n```\n" + "\n".join(cmds) + "\n```\n"
  atomic.write_text(md, text)
  shards.write_json_atomic(js, {"experiment": name, "command": command,
                                "made": stamp,
                                "context": dataclasses.asdict(ctx), **data})
  return md, js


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
  ctx = Context(args.preset, args.scene_dir, args.workdir_root,
                args.results_dir, extra)
  command = "python -m posejax.sweep " + _shell(
      argv if argv is not None else sys.argv[1:])
  try:
    module = load_experiment(args.experiment)
    name = getattr(module, "NAME", pathlib.Path(args.experiment).stem)
    if hasattr(module, "get_sweep"):
      points = normalize(module.get_sweep(ctx), args.experiment)
      root = pathlib.Path(args.workdir_root) / name
      records = run_points(points, root, args.parallel, args.train_module,
                           args.eval_module, args.dry_run)
      if args.dry_run:
        for r in records:
          print(r["train_command"])
          print("\n".join(r["eval_commands"]))
        return 0
      report = getattr(module, "report", default_report)
      markdown = report(records, ctx)
      data = {"runs": records}
      if hasattr(module, "summarize"):  # experiment-specific top-level keys
        data.update(module.summarize(records, ctx))
      failed = [r["name"] for r in records if r["status"] != "ok"]
    else:
      markdown, data = module.run(ctx)
      failed = data.get("failed", [])
  except SweepError as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  md, js = write_results(name, markdown, data, ctx, command)
  print(markdown)
  print(f"wrote {md} and {js}")
  if failed:
    print(f"error: {args.experiment}: {len(failed)} run(s) failed: "
          f"{', '.join(failed)} (see their train.log)", file=sys.stderr)
    return 1
  return 0


if __name__ == "__main__":
  sys.exit(main())
