"""The demo's report: `<out>/report.md` with its figures, and `results.json`.

What `python -m posejax.demo` writes once its stages have run: Table 2 and
the claims it must show, the off-path (testC) and render-and-refine lines,
what the capture and the synthesized photos are, the wall time per stage,
the commands that made every row, the localizer a user takes away, and the
figures (photos, coverage map, maps, error CDFs, training curves). It reads
only what the stages left on disk (scene directory, workdirs' eval/ files
and metrics.jsonl), so a report can be redrawn from a finished demo.
"""

from __future__ import annotations

import pathlib
import sys
import time

from posejax import atomic
from posejax import shards
from posejax.eval import offpath
from posejax.eval import report
from posejax.scene import labels
from posejax.scene import scene_dir as sd


def stage_order(item):
  """Pipeline order for the timings table (the JSON keeps keys sorted)."""
  stage = item[0]
  head = stage.split(" ")[0]
  rank = {"prepare": 0, "synthesize": 1, "train": 2, "evaluate": 2,
          "predict": 3.5, "figures": 4}.get(head, 3)
  model = stage.split(" ", 1)[1] if head in ("train", "evaluate") else ""
  keys = list(report.MODELS)
  return (rank, keys.index(model) if model in keys else -1,
          head != "train")


def photo_grid(out: pathlib.Path, scene_dir: pathlib.Path, synth_name: str):
  """Real train and testA frames beside synthesized train and testB photos,
  evenly spaced through each split."""
  import numpy as np  # pylint: disable=g-import-not-at-top
  from posejax.eval import figures  # pylint: disable=g-import-not-at-top
  rows = {}
  for label, root, split in (
      ("real train frames", scene_dir / "shards", "train"),
      ("real testA frames", scene_dir / "shards", "testA"),
      ("synthesized train photos", scene_dir / "synth" / synth_name, "train"),
      ("synthesized testB photos", scene_dir / "synth" / synth_name, "testB")):
    data = shards.ShardedSplit(root, split)
    take = np.linspace(0, len(data) - 1, min(8, len(data))).astype(int)
    rows[label] = np.stack([data[int(i)]["image"] for i in take])
  return figures.photos_figure(out / "figures" / "photos.png", rows)


def write_figures(out: pathlib.Path, scene_dir: pathlib.Path, models,
                  synth_name: str):
  from posejax.eval import evaluation  # pylint: disable=g-import-not-at-top
  from posejax.eval import figures  # pylint: disable=g-import-not-at-top
  from posejax.eval import plotting  # pylint: disable=g-import-not-at-top
  from posejax.eval import training_curves  # pylint: disable=g-import-not-at-top
  figs = {"synthesized photos beside real frames":
          photo_grid(out, scene_dir, synth_name),
          "where the synthesized photos stand and look":
          figures.coverage_map_figure(scene_dir / "synth" / synth_name,
                                      out / "figures" / "coverage_map.png")}
  for split in ("testA", "train"):  # posejax.synth.fidelity.gate's grids
    grid = scene_dir / "fidelity" / f"gate_{split}.png"
    if grid.exists():
      figs[f"real | dense render at {split} poses"
           + (" (frame left out)" if split == "train" else "")] = grid
  ply = scene_dir / "points.ply"
  pts, cols = figures.read_points(ply) if ply.exists() else (None, None)
  splits = report.scene_splits(scene_dir)
  for split in splits:
    curves = {}
    for key in models:
      f = evaluation.read_frames_csv(out / key / "eval" / f"{split}.csv")
      curves[report.MODELS[key][0]] = (f["position_error_m"],
                                      f["rotation_error_deg"])
      if split == "testA":
        figs[f"map {report.MODELS[key][0]} on testsetA"] = figures.map_figure(
            out / "figures" / f"map_{key}_testA.png", f["true"], f["pred"],
            pts, cols, title=f"{report.MODELS[key][0]} on testsetA")
    for key in report.RETRIEVAL:
      path = out / key / "eval" / f"{split}.csv"
      if path.exists():
        f = evaluation.read_frames_csv(path)
        curves[report.label(key)] = (f["position_error_m"],
                                     f["rotation_error_deg"])
    figs[f"error CDF on {split}"] = figures.cdf_figure(
        out / "figures" / f"cdf_{split}.png", curves,
        title=f"error CDF on {split}")
  if "testC" in splits:
    figs["error against offset and turn from the path (testC)"] = (
        offpath.figure(off_path_runs(out, models), train_labels(scene_dir),
                       out / "figures" / "offpath_testC.png"))
  runs = {}
  for key in models:
    path = out / key / "metrics.jsonl"
    if path.exists():
      runs[report.MODELS[key][0]] = training_curves.read_metrics(path)
      figs[f"{report.MODELS[key][0]}: training curves"] = (
          training_curves.run_curves_figure(
              out / "figures" / f"curves_{key}.png",
              runs[report.MODELS[key][0]], title=report.MODELS[key][0]))
  if runs:
    try:
      figs["training curves"] = training_curves.curves_figure(
          out / "figures" / "curves.png", runs)
    except plotting.FigureError as e:
      print(f"warning: no training curves: {e}", file=sys.stderr)
  return figs


def off_path_runs(out: pathlib.Path, models) -> dict:
  """{method label: testC per-frame results} of the trained and retrieval
  rows that were scored on testC."""
  from posejax.eval import evaluation  # pylint: disable=g-import-not-at-top
  runs = {}
  for suffix, tag in (("", ""), ("_refined", report.REFINE_LABEL)):
    for key in list(models) + list(report.RETRIEVAL):
      path = out / key / "eval" / f"testC{suffix}.csv"
      if path.exists():
        runs[report.label(key) + tag] = evaluation.read_frames_csv(path)
  return runs


def train_labels(scene_dir: pathlib.Path):
  return labels.read(scene_dir / "labels" / "train.csv")[1]


def refine_lines(results) -> list[str]:
  """What render and refine costs per query, and how often it took."""
  rows = []
  for key, splits in results.items():
    for split, summary in splits.items():
      if split.endswith(report.REFINED) and "refine" in summary:
        rows.append(f"{report.label(key)} on {split[:-len(report.REFINED)]}: "
                    f"{summary['refine']['refined_fraction']:.0%} refined, "
                    f"{summary['inference_ms_per_image']:.0f} ms/query")
  if not rows:
    return []
  return ["Render and refine (`evaluate --refine`, posejax.eval.refine): "
          "each answer corrected against the dense model's render at it; "
          "the rest keep the regressor's answer. " + "; ".join(rows) + ".",
          ""]


def off_path_lines(out, scene_dir, models) -> list[str]:
  """testC's medians per offset and per turn bin, under Table 2."""
  runs = off_path_runs(out, models)
  if not runs:
    return []
  rows = train_labels(scene_dir)
  return ["## Off the path (testC)", "",
          "Real photos of the place taken off the capture path (posejax."
          "scene.procedural.queries); offset and turn from the nearest train "
          "camera (`python -m posejax.eval.offpath`), median position / "
          "rotation (°) per bin:", "",
          offpath.table(runs, rows, "offset"), "",
          offpath.table(runs, rows, "turn"), ""]


def coverage_lines(scene_dir: pathlib.Path, synth_name: str) -> str:
  """How much of the place synthesized photos show (posejax.synth.coverage)."""
  from posejax.synth import coverage  # pylint: disable=g-import-not-at-top
  synth = scene_dir / "synth" / synth_name
  try:
    measured = coverage.measure(synth, progress=False)
  except (shards.ShardError, ValueError) as e:
    return f"Coverage of synth/{synth_name}: not measured ({e})."
  return "\n".join(
      [f"Coverage of the synthesized photos (synth/{synth_name}, fraction of "
       "pixels showing the model; `python -m posejax.synth.coverage "
       f"{synth}`):", ""] +
      [f"- {coverage.format_line(split, v)}" for split, v in measured.items()])


def capture_lines(scene: dict, scene_dir, out) -> list[str]:
  """What the capture is: name, source, frames, scale and units."""
  src = scene.get("source", {})
  where = src.get("path") or f"procedural {src.get('scene', '?')}"
  if src.get("poses"):
    where += f", poses from {src['poses']}"
  c = scene.get("counts", {})
  align = scene.get("alignment", {})
  level = align.get("level", {})
  lines = [
      f"- Capture **{scene.get('name', '?')}**: {src.get('kind', '?')} "
      f"({where}).",
      f"- Frames: {c.get('frames', '?')} sampled; train "
      f"{c.get('train_registered', '?')}/{c.get('train', '?')} and testA "
      f"{c.get('testA_registered', '?')}/{c.get('testA', '?')} registered by "
      f"SfM; {c.get('points', '?')} points.",
      f"- Scale: {'metric' if align.get('metric') else 'unknown'}; units "
      f"**{scene.get('units', '?')}** ({align.get('method', '?')}"
      + (f", imported frame turned {level['imported_tilt_deg']:.1f}° to "
         "gravity-up" if level.get("applied") else "") + ").",
      f"- Scene directory {report.relative(scene_dir, out)}, shard size "
      f"{scene.get('shard_size', '?')}."]
  return lines


def write_report(out, scene_dir, results, records, demo, figs, args,
                 takeaway=None) -> str:
  ok, claim = report.must_show(results)
  scene, metric = {}, True  # a report without its scene still says metres
  if (scene_dir / "scene.json").exists():
    prepared = sd.SceneDir(scene_dir)
    scene, metric = prepared.meta, prepared.metric
  units = "m" if metric else "SfM units"
  from posejax.synth import fidelity  # pylint: disable=g-import-not-at-top
  looks = fidelity.report_lines(scene_dir)
  splits = report.scene_splits(scene_dir) + ["testA+refine", "testC+refine"]
  # Photos that do not look like the place void every learned row: first.
  first = looks if looks[:1] and looks[0].startswith("**") else []
  lines = [
      f"# posejax demo: {scene.get('name', args.scene)}, preset {args.preset}",
      "",
      f"Command: `{args.command}` on {report.machine_description()}, "
      f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.", "",
      *first, *([""] if first else []), f"## Table 2 (median errors, positions in {units})", "",
      report.table2_markdown(results, units=units), "", claim, "",
      *[line for split in splits if split not in ("testA", "testB")
        and split in results.get("googlepose_dagger", {})
        for line in (report.must_show(results, split)[1], "")],
      *[line for split in splits if split != "testB"
        and any(split in r for r in results.values())
        for line in (report.beats_retrieval(results, split), "")],
      *refine_lines(results),
      *off_path_lines(out, scene_dir, [k for k in results
                                       if k in report.MODELS]),
      "## Data", "", *capture_lines(scene, scene_dir, out), "",
      coverage_lines(scene_dir, sd.synth_name(args.synth_name, args.preset)),
      "", *([] if first else looks), "",
      "## Wall time per stage", "", "| stage | seconds | status |",
      "|---|---|---|"]
  for stage, t in sorted(demo.timings.items(), key=stage_order):
    sec = "" if t["seconds"] is None else f"{t['seconds']:.0f}"
    lines.append(f"| {stage} | {sec} | {t['status']} |")
  lines += ["", "## Commands", "", "```"]
  for key, rec in records.items():
    lines += [rec["train_command"]] + rec["eval_commands"]
  lines += ["```", ""]
  if takeaway and "command" in takeaway:
    lines += [
        "## Localize new photos", "",
        f"The localizer is one file, `{report.relative(takeaway['file'], out)}`"
        f" ({takeaway['file_mb']:.1f} MB; from Python: "
        "`posejax.load(path).predict(images)`):", "",
        "```", takeaway["command"], "```", "",
        f"Tried on {takeaway['count']} held-out testA frames of this capture "
        "(the frame files themselves, any size): median "
        f"{takeaway['median_position']:.2f} {units} / "
        f"{takeaway['median_rotation_deg']:.2f}° against their labels "
        f"({takeaway['model']}).", ""]
  lines += ["## Figures", ""]
  for title, path in figs.items():
    lines += [f"### {title}", "", f"![{title}]({report.relative(path, out)})",
              ""]
  markdown = "\n".join(lines)
  atomic.write_text(out / "report.md", markdown)
  shards.write_json_atomic(out / "results.json", {
      "results": results, "must_show": {"met": ok, "text": claim},
      "timings": demo.timings})
  return markdown
