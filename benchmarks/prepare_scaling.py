"""How prepare's time grows with the capture: python -m benchmarks.prepare_scaling.

    python -m benchmarks.prepare_scaling --workdir W [--frames 100,300,1000]
        [--mapper global] [--folder 129 --folder_size 1920x1080] [--json OUT]

Video: the procedural stadium walk of the demo preset (2,000 video frames,
67 s), sampled at the --fps that gives each frame count, so every capture
has true poses. Prepare's time is its own (the capture's rendering, a
user's video here, is left out), split per stage; beside it the pairs
matched, the frames registered and the testA label error against the
truth. The exponent is the least-squares slope of log time on log frames.

Folder: --folder N photos of the same walk rendered at --folder_size, under
names that are no sequence (a hash), with a transforms.json of their
poses, prepared as an image folder three ways: every pair (the old
default), pose priors (auto with --poses) and retrieval (no poses used).
Each run is a separate `python -m posejax.prepare` process.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import pathlib
import platform
import subprocess
import sys
import time

import numpy as np

STAGES = ("frames", "sfm_features", "sfm_pairing", "sfm_matching",
          "sfm_mapping", "sfm_register_testA", "align", "shards")


def _prepare(args: list[str], log: pathlib.Path) -> float:
  t0 = time.perf_counter()
  with open(log, "w") as f:
    r = subprocess.run([sys.executable, "-m", "posejax.prepare", *args],
                       stdout=f, stderr=subprocess.STDOUT)
  if r.returncode:
    raise RuntimeError(f"prepare {' '.join(args)} failed; see {log}")
  return time.perf_counter() - t0


def _row(out: pathlib.Path, wall: float) -> dict:
  meta = json.loads((out / "scene.json").read_text())
  t = meta["timings_s"]
  c = meta["counts"]
  acc = meta["label_accuracy"]["testA"]
  return {
      "frames": c["frames"], "train": c["train"],
      "registered": c["train_registered"] / c["train"],
      "testA_registered": c["testA_registered"] / max(1, c["testA"]),
      "pairs": c["matched_pairs"], "pairing": meta.get("pairing"),
      "mapper": meta.get("mapper", "incremental"),
      "prepare_s": t["total"] - t.get("capture", 0.0), "wall_s": wall,
      "stages_s": {k: t[k] for k in STAGES if k in t},
      "testA_median_position": acc["median_position"],
      "testA_median_rotation_deg": acc["median_rotation_deg"],
  }


def exponent(frames, seconds) -> float:
  """Least-squares slope of log(seconds) on log(frames)."""
  return float(np.polyfit(np.log(frames), np.log(seconds), 1)[0])


def video_scaling(workdir: pathlib.Path, counts: list[int],
                  preset: str = "demo", ba_global_ratio: float = 1.1,
                  mapper: str = "auto") -> dict:
  from posejax.scene.procedural import capture  # pylint: disable=g-import-not-at-top
  seconds = capture.PRESETS[preset]["num_frames"] / capture.FPS
  rows = []
  for n in counts:
    name = f"stadium_{preset}_{n}" + (
        "" if ba_global_ratio == 1.1 else f"_ba{ba_global_ratio:g}") + (
        "" if mapper == "incremental" else f"_{mapper}")
    out = workdir / name
    if not (out / "scene.json").exists():
      wall = _prepare(["--scene", "stadium", "--preset", preset, "--fps",
                       f"{n / seconds:.6g}", "--out", str(out),
                       "--ba_global_ratio", f"{ba_global_ratio:g}",
                       "--mapper", mapper, "--overwrite"],
                      workdir / f"{name}.log")
    else:
      wall = float("nan")  # kept from an earlier run of this benchmark
    rows.append(_row(out, wall))
    print(json.dumps(rows[-1]), flush=True)
  ex = (exponent([r["frames"] for r in rows], [r["prepare_s"] for r in rows])
        if len(rows) > 1 else None)
  return {"rows": rows, "exponent": ex}


def make_folder(workdir: pathlib.Path, n: int, size: tuple[int, int]):
  """n photos of the demo walk at size, hashed names, + transforms.json."""
  from PIL import Image  # pylint: disable=g-import-not-at-top
  from posejax.scene import formats  # pylint: disable=g-import-not-at-top
  from posejax.scene.procedural import capture  # pylint: disable=g-import-not-at-top
  folder = workdir / f"folder_{n}"
  images = folder / "images"
  if (folder / "transforms.json").exists():
    return folder
  images.mkdir(parents=True, exist_ok=True)
  r_wc, p = capture.walk_poses("stadium", "demo")
  take = np.linspace(0, len(p) - 1, n).round().astype(int)
  cam = capture.phone_camera(*size)
  names = [hashlib.sha1(f"photo{i}".encode()).hexdigest()[:10] for i in take]
  for name, i in zip(names, take):
    rgb, _ = capture.render_views("stadium", 0, "noon", cam, r_wc[i], p[i])
    Image.fromarray(rgb[0]).save(images / f"{name}.jpg", quality=92)
  formats.write_transforms(folder / "transforms.json", formats.Poses(
      names, r_wc[take], p[take], {"model": "PINHOLE", "width": cam.width,
                                   "height": cam.height, "params": [
                                       cam.fx, cam.fy, cam.cx, cam.cy]}))
  return folder


def folder_pairing(workdir: pathlib.Path, n: int, size,
                   mapper: str = "auto") -> dict:
  """The folder three ways. The exhaustive arm is the reference, the old
  default (incremental mapping); --mapper applies to the other two."""
  folder = make_folder(workdir, n, size)
  out = {}
  for method in ("exhaustive", "poses", "retrieval"):
    arm = "incremental" if method == "exhaustive" else mapper
    dst = workdir / (f"folder_{n}_{method}" +
                     ("" if arm == "incremental" else f"_{arm}"))
    if not (dst / "scene.json").exists():
      wall = _prepare(["--images", str(folder / "images"), "--poses",
                       str(folder / "transforms.json"), "--matching",
                       method, "--mapper", arm, "--preset", "demo",
                       "--out", str(dst), "--overwrite"],
                      workdir / f"{dst.name}.log")
    else:
      wall = float("nan")
    out[method] = _row(dst, wall)
    print(method, json.dumps(out[method]), flush=True)
  base = out["exhaustive"]["prepare_s"]
  for method in ("poses", "retrieval"):
    out[method]["speedup"] = base / out[method]["prepare_s"]
  return out


def main(argv=None) -> int:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument("--workdir", required=True)
  ap.add_argument("--frames", default="100,300,1000")
  ap.add_argument("--preset", default="demo",
                  help="capture and prepare preset of the video runs")
  ap.add_argument("--ba_global_ratio", type=float, default=1.1,
                  help="prepare's --ba_global_ratio for the video runs")
  ap.add_argument("--mapper", default="auto",
                  help="prepare's --mapper for the video runs and the "
                  "folder's poses and retrieval arms")
  ap.add_argument("--folder", type=int, default=0,
                  help="also the image-folder comparison at this many photos")
  ap.add_argument("--folder_size", default="1920x1080")
  ap.add_argument("--json")
  args = ap.parse_args(argv)
  workdir = pathlib.Path(args.workdir)
  workdir.mkdir(parents=True, exist_ok=True)
  result = {"cpu": platform.processor() or platform.machine(),
            "command": " ".join(sys.argv)}
  if args.frames:
    result["video"] = video_scaling(
        workdir, [int(v) for v in args.frames.split(",")], args.preset,
        args.ba_global_ratio, args.mapper)
  if args.folder:
    w, h = (int(v) for v in args.folder_size.split("x"))
    result["folder"] = folder_pairing(workdir, args.folder, (w, h),
                                      args.mapper)
  text = json.dumps(result, indent=1)
  print(text)
  if args.json:
    tmp = pathlib.Path(args.json + ".tmp")
    tmp.write_text(text)
    tmp.replace(args.json)
  return 0


if __name__ == "__main__":
  sys.exit(main())
