"""Synthesis throughput and where the time goes: python -m benchmarks.synthesis.

    python -m benchmarks.synthesis --scene_dir data/stadium [--size 224]
        [--images 300] [--json OUT]

Renders the scene's dense model (built with the demo settings if absent) at
the demo sampler's poses with a square camera of --size pixels, the way
posejax.synthesize does, and splits each photo's time into:

  gl        waiting for the rasterizer and reading the framebuffer back
            (pyrender's _read_main_framebuffer: GL calls are asynchronous,
            so this is where the draw itself is paid for)
  pyrender  the rest of Renderer.render (scene traversal, uniforms, Python)
  shade     posejax.synth.shaders (relighting, sky box)
  io        writing the photos as a shard (posejax.shards.write_shard)

It also times pyrender's default 4x-multisampled framebuffer against the
single-sample one synthesize uses, and the sparse cloud (points.ply) when
there is one. Prints a table and writes JSON; the extrapolation to the
paper preset uses the measured images/s.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import platform
import sys
import tempfile
import time

import numpy as np

from posejax import geometry, imaging, shards
from posejax.camera import Pinhole
from posejax.render import Renderer
from posejax.synth import dense, dense_model, photos, sampler, scenes, shaders

PAPER_PHOTOS = 100_000 + 18_000  # train + testB at the paper preset's scale
GOAL_IMG_S = 40.0


def _timed_readback(renderer, acc):
  inner = renderer._gl._renderer  # pylint: disable=protected-access
  orig = inner._read_main_framebuffer  # pylint: disable=protected-access

  def timed(*args, **kwargs):
    t = time.perf_counter()
    out = orig(*args, **kwargs)
    acc["gl"] += time.perf_counter() - t
    return out

  inner._read_main_framebuffer = timed  # pylint: disable=protected-access


def measure(renderer, gl_scene, cam, rows, unit, variants, warmup=5):
  acc = {"gl": 0.0, "render": 0.0, "shade": 0.0, "io": 0.0}
  _timed_readback(renderer, acc)
  poses = [geometry.pose_from_label(r) for r in rows]
  for r_wc, p in poses[:warmup]:
    renderer.render(gl_scene, r_wc, p, flat=True)
  acc.update(gl=0.0)
  images = np.zeros((len(poses), cam.height, cam.width, 3), np.uint8)
  coverage = []
  t0, cpu0 = time.perf_counter(), time.process_time()
  for i, (r_wc, p) in enumerate(poses):
    t = time.perf_counter()
    dense_model.cull(gl_scene, cam, r_wc, p)
    rgb, depth = renderer.render(gl_scene, r_wc, p, flat=True)
    t1 = time.perf_counter()
    images[i] = shaders.shade(variants[i % len(variants)], rgb, depth, cam,
                              r_wc, np.random.default_rng(i), unit)
    acc["render"] += t1 - t
    acc["shade"] += time.perf_counter() - t1
    coverage.append(float((depth > 0).mean()))
  with tempfile.TemporaryDirectory() as tmp:
    t = time.perf_counter()
    shards.write_shard(tmp, "train", 0, images, rows.astype(np.float32),
                       [f"p{i}" for i in range(len(rows))])
    acc["io"] = time.perf_counter() - t
  total = time.perf_counter() - t0
  # CPU seconds of all this process's threads (llvmpipe's too): less
  # sensitive than wall time to other jobs sharing the cores.
  cpu = time.process_time() - cpu0
  n = len(poses)
  return {"images": n, "seconds": total, "images_per_s": n / total,
          "ms_per_image": {"gl": 1e3 * acc["gl"] / n,
                           "pyrender": 1e3 * (acc["render"] - acc["gl"]) / n,
                           "shade": 1e3 * acc["shade"] / n,
                           "io": 1e3 * acc["io"] / n,
                           "total": 1e3 * total / n,
                           "cpu": 1e3 * cpu / n},
          "mean_coverage": float(np.mean(coverage))}


def table(results: dict) -> str:
  head = (f"{'model':<22} {'img/s':>7} {'gl':>6} {'pyrndr':>6} {'shade':>6} "
          f"{'io':>6} {'total':>6} {'cpu':>6}  ms/img; coverage")
  lines = [head]
  for name, r in results["runs"].items():
    m = r["ms_per_image"]
    lines.append(f"{name:<22} {r['images_per_s']:7.1f} {m['gl']:6.1f} "
                 f"{m['pyrender']:6.1f} {m['shade']:6.1f} {m['io']:6.1f} "
                 f"{m['total']:6.1f} {m['cpu']:6.1f}  {r['mean_coverage']:.3f}")
  x = results["paper_extrapolation"]
  lines.append(f"paper preset ({x['photos']} photos) at "
               f"{x['images_per_s']:.1f} img/s: {x['minutes']:.1f} min "
               f"(goal >= {GOAL_IMG_S:.0f} img/s: "
               f"{'met' if x['images_per_s'] >= GOAL_IMG_S else 'NOT met'})")
  return "\n".join(lines)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(prog="python -m benchmarks.synthesis",
                                   description=__doc__.splitlines()[0])
  parser.add_argument("--scene_dir", required=True)
  parser.add_argument("--size", type=int, default=224)
  parser.add_argument("--images", type=int, default=300)
  parser.add_argument("--json", help="write the results here")
  parser.add_argument("--no_msaa_compare", action="store_true")
  args = parser.parse_args(argv)
  try:
    scene = scenes.load_scene(args.scene_dir)
    model = dense.ensure(scene.root, "demo")
    pinhole = Pinhole.from_dict(scene.meta["pinhole"])
    poses = sampler.sample(scene.train_labels, sampler.PRESETS["demo"], 0,
                           model.points, scene.metric)["train"].labels
  except (scenes.SynthError, dense.DenseError, sampler.SamplerError,
          KeyError) as e:
    print(f"error: {args.scene_dir}: {e}", file=sys.stderr)
    return 1
  cam = imaging.square_camera(pinhole, args.size)
  rows = poses[np.linspace(0, len(poses) - 1, args.images).astype(int)]
  variants = list(photos.DEFAULT_VARIANTS)
  gl_scene = model.pyrender_scene()
  runs = {}
  r = scenes.single_sample_renderer(cam, scene.unit)
  runs["dense"] = measure(r, gl_scene, cam, rows, scene.unit, variants)
  r.close()
  if not args.no_msaa_compare:
    r = Renderer(cam, znear=0.02 * scene.unit, zfar=2000.0 * scene.unit)
    runs["dense, 4x MSAA"] = measure(r, gl_scene, cam, rows[:100],
                                     scene.unit, variants)
    r.close()
  if (scene.root / "points.ply").exists():
    sparse = scenes.sparse_scene(scene.root)
    r = scenes.single_sample_renderer(cam, scene.unit, point_size=2.0)
    runs["sparse cloud"] = measure(r, sparse, cam, rows[:100], scene.unit,
                                   variants)
    r.close()
  rate = runs["dense"]["images_per_s"]
  results = {
      "scene_dir": str(scene.root), "size": args.size,
      "dense": {"faces": model.num_faces, "views": len(model.names),
                "atlas_pages": len(model.atlas()[0])},
      "runs": runs,
      "paper_extrapolation": {"photos": PAPER_PHOTOS, "images_per_s": rate,
                              "minutes": PAPER_PHOTOS / rate / 60.0},
      "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                  "load_avg_1m": os.getloadavg()[0],
                  "gl": os.environ.get("PYOPENGL_PLATFORM", "")},
  }
  print(table(results))
  if args.json:
    path = pathlib.Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    shards.write_json_atomic(path, results)
  return 0


if __name__ == "__main__":
  sys.exit(main())
