"""What an experiment file is written with, and what its results become.

An experiment file (experiments/<name>.py, run by `python -m posejax.sweep`)
defines `get_sweep(ctx)`, returning run points built with `product`,
`zipit` and `sweep`, and reads its results over seeds with `seeds`,
`point_of`, `over_seeds` and `unfinished`; `ctx` is a `Context`. Here too:
loading such a file and checking its points, and the default results table
and the results files (`experiments/results/<name>.md` and `.json`). The
points are run by posejax.eval.runner.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import itertools
import os
import pathlib
import platform
import re
import time

from posejax import atomic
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


# -- loading an experiment file -----------------------------------------------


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


def machine() -> str:
  """'<CPU model>, N cores': what the results' timings and numbers ran on."""
  model = platform.processor() or platform.machine()
  try:
    for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
      if line.startswith("model name"):
        model = line.split(":", 1)[1].strip()
        break
  except OSError:
    pass
  return f"{model}, {os.cpu_count()} cores"


def by_role(command: str, ctx: Context) -> str:
  """A command with the scene directory and the workdir root named by their
  role (SCENE, RUNS), not by this machine's paths, so a result reads the
  same wherever it was made and its commands run once the two are set."""
  roles = {}
  for path, role in ((ctx.scene_dir, "SCENE"), (ctx.workdir_root, "RUNS")):
    # A root like "/" or "." would match every path: those stay as given.
    given = str(path).rstrip("/")
    if given in ("", ".", "SCENE", "RUNS"):
      continue
    roles[given] = role
    resolved = str(pathlib.Path(path).resolve())
    if resolved != "/":
      roles[resolved] = role
  for path in sorted(roles, key=len, reverse=True):  # a longer path first
    # Whole arguments only: the path itself, or a path under it.
    command = re.sub(rf"(?<![^\s=,'\"]){re.escape(path)}(?=$|[/\s,'\"])",
                     roles[path], command)
  return command


def _run_by_role(run: dict, ctx: Context) -> dict:
  """A run record with its commands by_role."""
  run = dict(run)
  if run.get("train_command"):
    run["train_command"] = by_role(run["train_command"], ctx)
  if run.get("eval_commands"):
    run["eval_commands"] = [by_role(c, ctx) for c in run["eval_commands"]]
  return run


def write_results(name: str, markdown: str, data: dict, ctx: Context,
                  command: str) -> tuple[pathlib.Path, pathlib.Path]:
  out = pathlib.Path(ctx.results_dir)
  out.mkdir(parents=True, exist_ok=True)
  md = out / f"{name}.md"
  js = out / f"{name}.json"
  stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
  command = by_role(command, ctx)
  text = (f"# {name}\n\nMade by `{command}` ({stamp}; preset {ctx.preset}; "
          "SCENE: the scene directory, RUNS: the workdir root).\n\n"
          f"Machine: {machine()}.\n\n{markdown}\n")
  if data.get("runs"):
    data = dict(data, runs=[_run_by_role(r, ctx) for r in data["runs"]])
  cmds = [c for r in data.get("runs", [])
          for c in [r.get("train_command")] + r.get("eval_commands", []) if c]
  if cmds:
    text += "\nCommands per run:\n\n```\n" + "\n".join(cmds) + "\n```\n"
  atomic.write_text(md, text)
  context = dict(dataclasses.asdict(ctx), scene_dir="SCENE",
                 workdir_root="RUNS")
  shards.write_json_atomic(js, {"experiment": name, "command": command,
                                "made": stamp, "machine": machine(),
                                "context": context, **data})
  return md, js
