"""The main job (`make demo`): video to a Table-2-style result in one command.

    python -m posejax.demo --out runs/demo [--preset demo]
    python -m posejax.demo --video my.mp4 --out runs/mine      # your capture
    python -m posejax.demo --images DIR [--poses transforms.json] --out runs/x

prepare the capture (the procedural stadium by default) -> synthesize its
photos -> train PoseNet*
(real train frames only) and GoogLePose† (synthesized photos + real train
frames) -> evaluate both on testsetA (real held-out frames) and testsetB
(synthesized) -> print the table and write `<out>/report.md` with figures
(posejax.eval.demo_report),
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

from posejax import shards
from posejax.eval import demo_report
from posejax.eval import report
from posejax.eval import runner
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
    rec = runner.run_point(point, out, "posejax.train", "posejax.evaluate",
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
  figs = demo_report.write_figures(out, scene_dir, args.models, synth_name)
  markdown = demo_report.write_report(out, scene_dir, results, records, demo,
                                      figs, args, takeaway)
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
