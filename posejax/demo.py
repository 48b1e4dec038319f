"""The main job (`make demo`): video to a Table-2-style result in one command.

    python -m posejax.demo --out runs/demo [--preset demo]
    python -m posejax.demo --video my.mp4 --out runs/mine      # your capture
    python -m posejax.demo --images DIR [--poses transforms.json] --out runs/x

prepare the capture (the procedural stadium by default) -> synthesize its
photos -> train PoseNet*
(real train frames only) and GoogLePose† (synthesized photos + real train
frames) -> evaluate both on testsetA (real held-out frames) and testsetB
(synthesized) -> print the table and write `<out>/report.md` with figures,
`<out>/results.json` and `<out>/timings.json` (wall time per stage), and
the command that localizes new photos with the trained GoogLePose†, tried
on held-out frames of the capture. Every stage is a subprocess of the
stage's own CLI and is skipped when its output is already complete, so an
interrupted demo resumes where it stopped. A stage that fails with its own
one-line error (exit 2: a capture that cannot work) ends the demo with that
line and its exit code, before any report is written.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import time

from posejax import atomic
from posejax import shards
from posejax import sweep
from posejax.eval import offpath
from posejax.eval import report
from posejax.scene import labels
from posejax.scene import scene_dir as sd

DEFAULT_MODELS = ("posenet_star", "googlepose_dagger")


class Demo:
  """Runs the stages in order, timing each and recording what was skipped."""

  def __init__(self, out: pathlib.Path):
    self.out = out
    self.t_start = time.time()
    self.timings_path = out / "timings.json"
    old = (json.loads(self.timings_path.read_text())
           if self.timings_path.exists() else {})
    self.timings = old.get("stages", {})

  def banner(self, text: str):
    elapsed = time.time() - self.t_start
    print(f"\n=== [{elapsed / 60:5.1f} min] {text}", flush=True)

  def record(self, stage: str, seconds: float | None, status: str):
    if status == "skipped" and stage in self.timings:
      self.timings[stage]["status"] = "skipped (done in an earlier run)"
    else:
      self.timings[stage] = {"seconds": seconds, "status": status}
    shards.write_json_atomic(self.timings_path, {
        "stages": self.timings, "machine": report.machine_description(),
        "total_s_this_invocation": time.time() - self.t_start})

  def command(self, stage: str, cmd: list[str], done: bool) -> None:
    self.banner(stage)
    if done:
      print(f"{stage}: already complete, skipped", flush=True)
      self.record(stage, None, "skipped")
      return
    print("$ " + " ".join(cmd), flush=True)
    t0 = time.time()
    rc = subprocess.run(cmd, check=False).returncode
    if rc:
      self.record(stage, time.time() - t0, f"failed (exit {rc})")
      if rc == 2:  # the stage's own one-line error said what is wrong
        raise SystemExit(2)
      raise SystemExit(f"error: {stage}: `{' '.join(cmd)}` exited {rc}")
    self.record(stage, time.time() - t0, "ok")


def run(args) -> int:
  out = pathlib.Path(args.out)
  out.mkdir(parents=True, exist_ok=True)
  scene_dir = pathlib.Path(args.scene_dir or out / "scene")
  synth_name = sd.synth_name(args.synth_name, args.preset)
  demo = Demo(out)
  py = sys.executable
  demo.command(
      "prepare", [py, "-m", "posejax.prepare", *prepare_args(args),
                  "--preset", args.preset, "--out", str(scene_dir)],
      done=((scene_dir / "scene.json").exists() and
            (scene_dir / "shards" / "manifest.json").exists()))
  demo.command(
      "synthesize", [py, "-m", "posejax.synthesize", "--scene_dir",
                     str(scene_dir), "--preset", args.preset],
      done=(scene_dir / "synth" / synth_name / "manifest.json").exists())

  results, records = {}, {}
  splits = report.scene_splits(scene_dir)
  splits += report.refined_splits(splits)
  for key in args.models:
    label = report.MODELS[key][0]
    demo.banner(f"train + evaluate {label}")
    point = {"name": key, "overrides": {}, "eval": splits,
             "config": report.config_spec(key, args.preset, scene_dir)}
    t0 = time.time()
    rec = sweep.run_point(point, out, "posejax.train", "posejax.evaluate",
                          show_output=True)
    total = time.time() - t0
    records[key] = rec
    if rec["status"] != "ok":
      demo.record(f"train {key}", total, rec["status"])
      print(f"error: {label}: {rec['status']} (command: "
            f"{rec['train_command']})", file=sys.stderr)
      return 1
    trained = rec["trained_now"]
    demo.record(f"train {key}", rec["train_s"] if trained else None,
                "ok" if trained else "skipped")
    demo.record(f"evaluate {key}", total - (rec["train_s"] if trained else 0),
                "ok")
    results[key] = rec["eval"]

  demo.banner("retrieval baselines")
  t0 = time.time()
  results.update(report.score_retrieval(scene_dir, args.preset, out,
                                        synth_name, splits))
  demo.record("retrieval baselines", time.time() - t0, "ok")

  demo.banner("export the localizer; localize held-out photos with it")
  t0 = time.time()
  takeaway = try_predict(out, scene_dir, args.models)
  demo.record("predict held-out frames", time.time() - t0, "ok")

  demo.banner("figures + report")
  t0 = time.time()
  figs = write_figures(out, scene_dir, args.models, synth_name)
  markdown = write_report(out, scene_dir, results, records, demo, figs, args,
                          takeaway)
  demo.record("figures + report", time.time() - t0, "ok")
  print("\n" + markdown.split("\n## Figures")[0])
  print(f"\nreport: {out / 'report.md'}  "
        f"(total {(time.time() - demo.t_start) / 60:.1f} min this run)")
  return 0


# prepare's options that the demo passes through when given.
PASS_THROUGH = ("poses", "fps", "max_size", "matching", "mapper",
                "camera_height", "scale", "test_every", "path")


def prepare_args(args) -> list[str]:
  """The source and options of `posejax.prepare` for this demo."""
  if args.video:
    src = ["--video", args.video, "--name", pathlib.Path(args.video).stem]
  elif args.images:
    folder = pathlib.Path(args.images).resolve()
    # NeRF-style captures keep their photos in <capture>/images.
    name = folder.parent.name if folder.name in ("images", "frames") else \
        folder.name
    src = ["--images", args.images, "--name", name]
  else:
    src = ["--scene", args.scene]
  for name in PASS_THROUGH:
    value = getattr(args, name)
    if value is not None:
      src += [f"--{name}", str(value)]
  return src


def try_predict(out: pathlib.Path, scene_dir: pathlib.Path, models,
                count: int = 8) -> dict | None:
  """Exports the localizer to one file (OUT/<model>.posejax), runs predict
  with it on held-out testA frames (the raw frame files, as a user would
  pass photos) and scores the poses against their labels."""
  import numpy as np  # pylint: disable=g-import-not-at-top
  from posejax.eval import metrics  # pylint: disable=g-import-not-at-top
  key = "googlepose_dagger" if "googlepose_dagger" in models else models[-1]
  names, rows = labels.read(scene_dir / "labels" / "testA.csv")
  if not names:
    return None
  pick = np.unique(np.linspace(0, len(names) - 1, min(count, len(names)))
                   .astype(int))
  files = [scene_dir / "frames" / f"{names[i]}.jpg" for i in pick]
  files = [f for f in files if f.exists()]
  if not files:
    return None
  model = out / f"{key}.posejax"
  export = [sys.executable, "-m", "posejax.export", "--workdir", str(out / key),
            "--out", str(model)]
  res = subprocess.run(export, capture_output=True, text=True, check=False)
  if res.returncode:
    print(f"warning: posejax.export failed: {res.stderr.strip()[-500:]}",
          file=sys.stderr)
    return {"model": key, "error": res.stderr.strip()[-500:]}
  dest = out / key / "predict_testA_frames.csv"
  cmd = [sys.executable, "-m", "posejax.predict", "--model", str(model),
         *map(str, files), "--out", str(dest)]
  res = subprocess.run(cmd, capture_output=True, text=True, check=False)
  if res.returncode:
    print(f"warning: posejax.predict failed: {res.stderr.strip()[-500:]}",
          file=sys.stderr)
    return {"model": key, "error": res.stderr.strip()[-500:]}
  got_names, got = labels.read(dest)
  true = rows[[names.index(pathlib.Path(n).stem) for n in got_names]]
  pos, rot = metrics.errors(got, true)
  return {"model": key, "count": len(got_names),
          "median_position": float(np.median(pos)),
          "median_rotation_deg": float(np.median(rot)),
          "file": str(model), "file_mb": model.stat().st_size / 2**20,
          "command": (f"python -m posejax.export --workdir {out / key} --out "
                      f"{model}\npython -m posejax.predict --model {model} "
                      "IMAGES... --out poses.csv")}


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
  from posejax import evaluate  # pylint: disable=g-import-not-at-top
  from posejax.eval import figures  # pylint: disable=g-import-not-at-top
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
      f = evaluate.read_frames_csv(out / key / "eval" / f"{split}.csv")
      curves[report.MODELS[key][0]] = (f["position_error_m"],
                                      f["rotation_error_deg"])
      if split == "testA":
        figs[f"map {report.MODELS[key][0]} on testsetA"] = figures.map_figure(
            out / "figures" / f"map_{key}_testA.png", f["true"], f["pred"],
            pts, cols, title=f"{report.MODELS[key][0]} on testsetA")
    for key in report.RETRIEVAL:
      path = out / key / "eval" / f"{split}.csv"
      if path.exists():
        f = evaluate.read_frames_csv(path)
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
      runs[report.MODELS[key][0]] = figures.read_metrics(path)
      figs[f"{report.MODELS[key][0]}: training curves"] = (
          figures.run_curves_figure(out / "figures" / f"curves_{key}.png",
                                    runs[report.MODELS[key][0]],
                                    title=report.MODELS[key][0]))
  if runs:
    try:
      figs["training curves"] = figures.curves_figure(
          out / "figures" / "curves.png", runs)
    except figures.FigureError as e:
      print(f"warning: no training curves: {e}", file=sys.stderr)
  return figs


def off_path_runs(out: pathlib.Path, models) -> dict:
  """{method label: testC per-frame results} of the trained and retrieval
  rows that were scored on testC."""
  from posejax import evaluate  # pylint: disable=g-import-not-at-top
  runs = {}
  for suffix, tag in (("", ""), ("_refined", report.REFINE_LABEL)):
    for key in list(models) + list(report.RETRIEVAL):
      path = out / key / "eval" / f"testC{suffix}.csv"
      if path.exists():
        runs[report.label(key) + tag] = evaluate.read_frames_csv(path)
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


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(prog="python -m posejax.demo",
                                   description=__doc__.split("\n")[0])
  parser.add_argument("--out", default="runs/demo")
  parser.add_argument("--preset", default="demo",
                      choices=("tiny", "demo", "paper"))
  src = parser.add_mutually_exclusive_group()
  src.add_argument("--scene", default="stadium",
                   help="built-in procedural place (default stadium)")
  src.add_argument("--video", help="your capture: a video file")
  src.add_argument("--images", help="your capture: a folder of photos")
  parser.add_argument("--poses", "--transforms", dest="poses", default=None,
                      help="known poses for --video/--images (prepare)")
  for name, kind in (("fps", float), ("max_size", int), ("matching", str),
                     ("mapper", str), ("camera_height", float),
                     ("scale", float), ("test_every", int), ("path", str)):
    parser.add_argument(f"--{name}", type=kind, default=None,
                        help="passed to posejax.prepare")
  parser.add_argument("--scene_dir", default=None,
                      help="use (or make) the scene here (default OUT/scene)")
  parser.add_argument("--synth_name", default="",
                      help="synth/<name> (default: the preset's name)")
  parser.add_argument("--models", default=",".join(DEFAULT_MODELS),
                      help=f"comma list of {', '.join(report.MODELS)}")
  args = parser.parse_args(argv)
  args.command = "python -m posejax.demo " + " ".join(
      sys.argv[1:] if argv is None else argv)
  args.models = [m for m in args.models.split(",") if m]
  unknown = [m for m in args.models if m not in report.MODELS]
  if unknown:
    print(f"error: --models: unknown {unknown}; use {list(report.MODELS)}",
          file=sys.stderr)
    return 2
  return run(args)


if __name__ == "__main__":
  sys.exit(main())
