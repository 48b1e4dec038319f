"""Synthesized photos: planned, rendered, kept by coverage, written as shards.

`run` builds (or reuses) a scene's dense model, samples its train and testB
poses (posejax.synth.sampler), renders each with the square shard camera,
gives it its lighting variant (posejax.synth.shaders) and writes shards to
<scene_dir>/synth/<name>/; `render_poses` renders a labels CSV's rows to
PNGs. They live here, not in the `synthesize` command that parses their
arguments, so that benchmarks, tests and the coverage check call them
without importing a command.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys
import time

import numpy as np

from posejax import atomic, geometry, imaging, shards
from posejax.scene import labels
from posejax.scene import scene_dir as sd
from posejax.synth import dense, dense_model, sampler, shaders
from posejax.synth.scenes import (Scene, SynthError, load_scene, model_scene,
                                  photo_rng, single_sample_renderer)

SHARD_IMAGES = {"tiny": 32, "demo": 500, "gpu": 1000, "paper": 1000}
DEFAULT_VARIANTS = ("plain", "noon", "dusk", "overcast", "clouds", "storm",
                    "jitter")


def render_photo(renderer, gl_scene, cam, label_row, variant, rng, unit):
  r_wc, p = geometry.pose_from_label(np.asarray(label_row, np.float64))
  dense_model.cull(gl_scene, cam, r_wc, p)
  rgb, depth = renderer.render(gl_scene, r_wc, p, flat=True)
  return shaders.shade(variant, rgb, depth, cam, r_wc, rng, unit), depth


def coverage(depth: np.ndarray) -> float:
  """The fraction of a render's pixels that show the model (depth > 0)."""
  return float((np.asarray(depth) > 0).mean())


def enclosed_holes(depth: np.ndarray) -> float:
  """The fraction of a render's pixels that show background through a hole
  in the model: empty regions that do not reach the photo's border.

  Coverage alone missed these: the courtyard's photos had a median coverage
  of 0.75, over the bar, with the sky showing through its plain facades
  (docs/synthesis.md). Sky beyond a roof line reaches the border; a hole
  in a wall does not.
  """
  empty = np.asarray(depth) <= 0
  regions, _, edge = imaging.enclosed_regions(empty)
  return float((empty & ~np.isin(regions, edge)).mean())


def render_covered(renderer, gl_scene, scene: Scene, row, variant, rng,
                   scfg: sampler.SamplerConfig):
  """(image, label row, coverage, redraws, enclosed holes) of one photo.

  A photo covering less than scfg.min_coverage of its pixels is re-drawn at
  the same position (sampler.redraw) up to scfg.redraws times; the try with
  the most coverage is kept. The redraws come from the photo's own rng, so
  whichever process renders it gets the same photo.
  """
  image, depth = render_photo(renderer, gl_scene, scene.cam, row, variant, rng,
                              scene.unit)
  best = (image, np.asarray(row), coverage(depth), 0, depth)
  if best[2] < scfg.min_coverage and scfg.redraws:
    p = np.asarray(row[:3], np.float64)
    base = scene.nearest_view(p)
    for attempt in range(1, scfg.redraws + 1):
      pyr = sampler.redraw(base, attempt, scfg, rng)
      new = geometry.label_from_pose(geometry.matrix_from_euler(pyr), p)
      image, depth = render_photo(renderer, gl_scene, scene.cam, new, variant,
                                  rng, scene.unit)
      if coverage(depth) > best[2]:
        best = (image, new, coverage(depth), attempt, depth)
      if best[2] >= scfg.min_coverage:
        break
  image, row, cover, tries, depth = best
  return image, row, cover, tries, enclosed_holes(depth)


def plan(scene: Scene, preset: str, name: str, variants, seed: int,
         shard_images: int, sampler_overrides: str = ""):
  """The run's config (compared on resume) and its poses per split."""
  model = dense.ensure(scene.root, preset)
  scfg = sampler.override(sampler.PRESETS[preset], sampler_overrides)
  poses = sampler.sample(scene.train_labels, scfg, seed, model.points,
                         metric=scene.metric)
  config = {
      "scene": scene.meta.get("name"), "preset": preset, "name": name,
      "seed": seed, "variants": list(variants), "shard_images": shard_images,
      "sampler": dataclasses.asdict(scfg), "unit": scene.unit,
      "grid_spacing": poses["train"].spacing,
      "nodes": {k: len(v.nodes) for k, v in poses.items()},
      "counts": {k: len(v.names) for k, v in poses.items()},
      "camera": scene.cam.to_dict(),
      "dense": {"faces": model.num_faces, **model.meta["counts"]},
  }
  return config, poses


def run(scene_dir, preset: str, name: str | None = None, variants=None,
        seed: int = 0, shard: int = 0, num_shards: int = 1,
        shard_images: int | None = None, progress: bool = True,
        sampler_overrides: str = "") -> dict:
  """Synthesizes this process's shards; returns a summary.

  sampler_overrides: "field=value,..." over the preset's SamplerConfig.
  """
  from tqdm import tqdm  # pylint: disable=g-import-not-at-top
  scene = load_scene(scene_dir)
  name = sd.synth_name(name, preset)
  variants = shaders.check(variants or DEFAULT_VARIANTS)
  if not 0 <= shard < num_shards:
    raise SynthError(f"--shard {shard} is not in [0, --num_shards "
                     f"{num_shards})")
  shard_images = shard_images or SHARD_IMAGES[preset]
  out = scene.root / "synth" / name
  config, poses = plan(scene, preset, name, variants, seed, shard_images,
                       sampler_overrides)
  fidelity = None
  if shard == 0:  # one process of a split run measures the model's look
    from posejax.synth import fidelity as fid  # pylint: disable=g-import-not-at-top
    fidelity = fid.gate(scene.root, preset, progress)
    for line in fid.warning_lines(fidelity):
      print(line, file=sys.stderr)
  scfg = sampler.SamplerConfig(**{
      k: tuple(v) if isinstance(v, list) else v
      for k, v in config["sampler"].items()})
  cfg_path = out / "config.json"
  if cfg_path.exists():
    old = json.loads(cfg_path.read_text())
    if json.loads(json.dumps(config, default=str)) != old:
      raise SynthError(f"{cfg_path}: these shards were made with another "
                       "config (preset, seed, variants or scene changed); "
                       "use another --name or delete the folder")
  else:
    out.mkdir(parents=True, exist_ok=True)
    shards.write_json_atomic(cfg_path, config)
  atomic.sweep(out)  # half-written files of killed runs

  units = [(split, i) for split in ("train", "testB")
           for i in range(-(-len(poses[split].names) // shard_images))]
  mine = [u for k, u in enumerate(units) if k % num_shards == shard]
  todo = [u for u in mine if not shards.shard_done(out, *u)]
  total = sum(min(shard_images, len(poses[s].names) - i * shard_images)
              for s, i in todo)
  t0 = time.perf_counter()
  if todo:
    gl_scene = model_scene(scene, "dense", preset)
    renderer = single_sample_renderer(scene.cam, scene.unit)
    bar = tqdm(total=total, unit="img", desc=f"synth/{name}", mininterval=2,
               disable=not progress)
    try:
      for split, index in todo:
        ps = poses[split]
        lo, hi = index * shard_images, min((index + 1) * shard_images,
                                           len(ps.names))
        images = np.zeros((hi - lo,) + (scene.cam.height, scene.cam.width, 3),
                          np.uint8)
        rows = ps.labels[lo:hi].copy()
        cover, tries = np.zeros(hi - lo), np.zeros(hi - lo, int)
        holes = np.zeros(hi - lo)
        for k, i in enumerate(range(lo, hi)):
          images[k], rows[k], cover[k], tries[k], holes[k] = render_covered(
              renderer, gl_scene, scene, rows[k], variants[i % len(variants)],
              photo_rng(seed, split, i), scfg)
          bar.update(1)
        shards.write_shard(out, split, index, images, rows, ps.names[lo:hi],
                           extra={"coverage": np.round(cover, 4).tolist(),
                                  "holes": np.round(holes, 4).tolist(),
                                  "redraws": tries.tolist()})
    finally:
      bar.close()
      renderer.close()
  elapsed = time.perf_counter() - t0
  counts = {s: -(-len(poses[s].names) // shard_images) for s in poses}
  # This process's shards are checked already (skipped) or just written;
  # only the other processes' are read and hashed.
  missing = [u for u in units if u not in mine
             and not shards.shard_done(out, *u)]
  manifest = None
  if not missing:
    manifest = shards.write_manifest(out, counts, {
        "image_size": scene.cam.width, "camera": scene.cam.to_dict(),
        "config": config, "seed": seed, "generator": "posejax.synthesize",
        "variants": {s: [variants[i % len(variants)] for i in
                         range(len(poses[s].names))] for s in poses}})
  return {"out": str(out), "rendered": total, "seconds": elapsed,
          "images_per_s": total / elapsed if total and elapsed else None,
          "skipped_shards": len(mine) - len(todo),
          "shards_left": len(missing), "manifest": manifest is not None,
          "fidelity": fidelity}


def render_poses(scene_dir, csv_path, out_dir, preset: str,
                 variant: str | None = "plain", model: str = "dense",
                 point_size: float = 1.0, progress: bool = True) -> dict:
  """Renders one PNG per labels row, named by the row; returns coverages.

  variant None writes the raw flat render (black where nothing was drawn).
  """
  from PIL import Image  # pylint: disable=g-import-not-at-top
  from tqdm import tqdm  # pylint: disable=g-import-not-at-top
  scene = load_scene(scene_dir)
  csv_path = pathlib.Path(csv_path)
  if not csv_path.is_absolute() and not csv_path.exists():
    csv_path = scene.root / csv_path
  names, rows = labels.read(csv_path)
  files = [labels.file_for(out_dir, n, ".png", csv_path) for n in names]
  if variant is not None:
    shaders.check([variant])
  out_dir = pathlib.Path(out_dir)
  out_dir.mkdir(parents=True, exist_ok=True)
  gl_scene = model_scene(scene, model, preset)
  renderer = single_sample_renderer(scene.cam, scene.unit, point_size)
  coverage = {}
  try:
    for i, (name, row) in enumerate(tqdm(list(zip(names, rows)), unit="img",
                                         disable=not progress)):
      r_wc, p = geometry.pose_from_label(row)
      dense_model.cull(gl_scene, scene.cam, r_wc, p)
      rgb, depth = renderer.render(gl_scene, r_wc, p, flat=True)
      coverage[name] = float((depth > 0).mean())
      if variant is not None:
        rgb = shaders.shade(variant, rgb, depth, scene.cam, r_wc,
                            np.random.default_rng([0, i]), scene.unit)
      with atomic.writing(files[i]) as f:
        Image.fromarray(rgb).save(f, format="PNG")
  finally:
    renderer.close()
  summary = {"labels": str(csv_path), "model": model, "variant": variant,
             "size": scene.cam.width, "coverage": coverage,
             "mean_coverage": float(np.mean(list(coverage.values())))}
  shards.write_json_atomic(out_dir / "render_poses.json", summary)
  return summary
