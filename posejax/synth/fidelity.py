"""How close synthesized photos are to the real frames.

    python -m posejax.synth.fidelity --scene_dir D [--split testA] [--out DIR]

Renders each model (the sparse SfM cloud, points.ply; the dense model,
dense/) at every label pose of the split with the square shard camera and
compares it with the real frame's shard image:

- coverage: the fraction of the real frame's geometry pixels that the
  render draws, before any sky fill. Geometry pixels are all pixels for a
  real capture; for a procedural scene they are the pixels where the true
  scene (posejax.scene.procedural.render_views at the frame's true pose) has a
  surface, so open sky is not counted against the model.
- PSNR (dB) and SSIM over the covered geometry pixels (the model's own
  colours), and PSNR of the whole photo after the `plain` sky fill.

Writes DIR/fidelity.json, DIR/fidelity.png (real | sparse | dense for a few
frames) and DIR/variants.png (the paper's Fig. 2: synthesized photos per
variant beside the nearest real frame).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import pathlib
import sys

import numpy as np
from PIL import Image, ImageDraw
from scipy import ndimage

from posejax import atomic, geometry, shards
from posejax.scene import labels
from posejax.synth import dense, dense_model, sampler, scenes, shaders

SPLITS = ("testA", "train")


def _grey(img):
  return np.asarray(img, np.float64) @ [0.299, 0.587, 0.114]


def ssim_map(a, b) -> np.ndarray:
  """SSIM (Wang et al. 2004; Gaussian window sigma 1.5) of two RGB images."""
  x, y = _grey(a), _grey(b)
  c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2
  blur = lambda z: ndimage.gaussian_filter(z, 1.5, truncate=3.5)
  mx, my = blur(x), blur(y)
  sxx, syy, sxy = blur(x * x) - mx ** 2, blur(y * y) - my ** 2, blur(
      x * y) - mx * my
  return ((2 * mx * my + c1) * (2 * sxy + c2)) / (
      (mx ** 2 + my ** 2 + c1) * (sxx + syy + c2))


def gradient_ncc(a, b, mask, max_shift: int = 2) -> float:
  """Normalized cross-correlation of the two images' grey gradients (Sobel
  x and y together) over `mask`, the best over integer shifts of b by up
  to max_shift pixels.

  Unlike PSNR it ignores exposure and white balance, which the synthesized
  photos do not try to match, and scores what a localizer sees: edges in
  the right places. The shift forgives the label's sub-pixel error
  (testA labels are registered, not true) so that only structure counts.
  """
  def grad(img):
    g = _grey(img)
    return np.stack([ndimage.sobel(g, 1), ndimage.sobel(g, 0)], -1)
  ga, gb = grad(a), grad(b)
  h, w = mask.shape
  s = max_shift
  inner = np.zeros_like(mask)
  inner[s:h - s, s:w - s] = mask[s:h - s, s:w - s]
  if inner.sum() < 16:
    return float("nan")
  x = ga[inner]
  x = x - x.mean(0)
  best = -1.0
  for dy in range(-s, s + 1):
    for dx in range(-s, s + 1):
      y = np.roll(gb, (dy, dx), (0, 1))[inner]
      y = y - y.mean(0)
      den = np.sqrt((x * x).sum() * (y * y).sum())
      if den > 0:
        best = max(best, float((x * y).sum() / den))
  return best


def psnr(a, b, mask=None) -> float:
  err = (np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2
  if mask is not None:
    if not mask.any():
      return float("nan")
    err = err[mask]
  mse = max(float(err.mean()), 1e-10)
  return float(10 * np.log10(255.0 ** 2 / mse))


def geometry_masks(scene: scenes.Scene, split: str, names, cam):
  """Per frame, the pixels of the real frame that show a surface."""
  source = scene.meta.get("source") or {}
  gt = scene.root / "labels" / f"{split}_gt.csv"
  if not (isinstance(source, dict) and source.get("kind") == "procedural"
          and gt.exists()):
    return {n: np.ones((cam.height, cam.width), bool) for n in names}, "all"
  from posejax.scene import procedural  # pylint: disable=g-import-not-at-top
  gt_names, gt_rows = labels.read(gt)
  index = {n: i for i, n in enumerate(gt_names)}
  masks = {}
  for n in names:
    if n not in index:
      masks[n] = np.ones((cam.height, cam.width), bool)
      continue
    r_wc, p = geometry.pose_from_label(gt_rows[index[n]])
    _, depth = procedural.render_views(source["scene"], source.get("seed", 0),
                                       source.get("lighting", "noon"), cam,
                                       r_wc, p)
    masks[n] = depth[0] > 0
  # pyrender's EGL teardown terminates the display every context shares, so
  # the true-scene renderer is closed before ours come and go.
  from posejax.scene.procedural import capture  # pylint: disable=g-import-not-at-top
  capture.close_renderer()
  return masks, "true scene surface (render_views at the true pose)"


def evaluate(scene_dir, split: str = "testA", preset: str = "demo",
             models=("sparse", "dense"), point_size: float = 2.0,
             progress: bool = True, max_train_frames: int = 12):
  """(summary dict, per-model renders {model: {name: rgb}}, real images)."""
  from tqdm import tqdm  # pylint: disable=g-import-not-at-top
  scene = scenes.load_scene(scene_dir)
  cam = scene.cam
  real = shards.ShardedSplit(scene.root / "shards", split)
  names, rows = labels.read(scene.root / "labels" / f"{split}.csv")
  real_by_name = {real[i]["name"]: i for i in range(len(real))}
  keep = [k for k, n in enumerate(names) if n in real_by_name]
  names, rows = [names[k] for k in keep], rows[keep]
  if not names:
    raise scenes.SynthError(f"{scene.root}: no {split} frame is in both "
                                f"labels/{split}.csv and shards/{split}")
  if split == "train" and len(names) > max_train_frames:
    # Leave-one-out re-textures the model per frame: a spread sample.
    pick = np.linspace(0, len(names) - 1, max_train_frames).round()
    names = [names[int(k)] for k in pick]
    rows = rows[pick.astype(int)]
  masks, mask_kind = geometry_masks(scene, split, names, cam)
  summary = {"scene": scene.meta.get("name"), "split": split,
             "size": cam.width, "frames": len(names),
             "geometry_pixels": mask_kind,
             "leave_one_out": split == "train", "models": {}}
  renders = {}
  for model in models:
    if model == "sparse" and not (scene.root / "points.ply").exists():
      continue
    # At a train pose the frame itself would texture what it sees, so the
    # dense model is scored without it, as a new view would see it.
    leave_out = split == "train" and model == "dense"
    whole = dense.ensure(scene.root, preset) if leave_out else None
    gl_scene = None if leave_out else scenes.model_scene(scene, model, preset)
    renderer = scenes.single_sample_renderer(
        cam, scene.unit, point_size if model == "sparse" else 1.0)
    per, renders[model] = {}, {}
    try:
      for name, row in tqdm(list(zip(names, rows)), desc=f"{model} {split}",
                            disable=not progress, mininterval=2):
        img = real[real_by_name[name]]["image"]
        if leave_out:
          gl_scene = whole.leave_out(name).pyrender_scene()
        r_wc, p = geometry.pose_from_label(row)
        dense_model.cull(gl_scene, cam, r_wc, p)
        rgb, depth = renderer.render(gl_scene, r_wc, p, flat=True)
        geo = masks[name]
        drawn = (depth > 0) & geo
        filled = shaders.shade("plain", rgb, depth, cam, r_wc,
                               np.random.default_rng(0), scene.unit)
        per[name] = {
            "coverage": float(drawn.sum() / max(geo.sum(), 1)),
            "psnr_covered_db": psnr(rgb, img, drawn),
            "ssim_covered": (float(ssim_map(rgb, img)[drawn].mean())
                             if drawn.any() else float("nan")),
            "psnr_filled_db": psnr(filled, img),
            "gradient_ncc": gradient_ncc(filled, img, geo)}
        renders[model][name] = rgb
    finally:
      renderer.close()
    keys = ("coverage", "psnr_covered_db", "ssim_covered", "psnr_filled_db",
            "gradient_ncc")
    summary["models"][model] = {
        **{f"mean_{k}": float(np.nanmean([v[k] for v in per.values()]))
           for k in keys},
        "min_coverage": float(min(v["coverage"] for v in per.values())),
        "per_frame": per}
  reals = {n: real[real_by_name[n]]["image"] for n in names}
  return summary, renders, reals


def _label(img: np.ndarray, text: str) -> np.ndarray:
  pil = Image.fromarray(img)
  draw = ImageDraw.Draw(pil)
  draw.rectangle([0, 0, 6 * len(text) + 4, 11], fill=(0, 0, 0))
  draw.text((2, 0), text, fill=(255, 255, 255))
  return np.asarray(pil)


def comparison_figure(renders, reals, path, max_rows: int = 4) -> None:
  """Rows of real | sparse | dense at the same label pose."""
  names = list(reals)[:: max(1, len(reals) // max_rows)][:max_rows]
  rows = []
  for n in names:
    cells = [_label(reals[n], f"real {n}")]
    for model in ("sparse", "dense"):
      if model in renders:
        cells.append(_label(renders[model][n], model))
    rows.append(np.concatenate(cells, 1))
  _save(np.concatenate(rows, 0), path)


def variants_figure(scene_dir, preset, path, variants=shaders.ALL,
                    num_rows: int = 4, seed: int = 0) -> None:
  """Fig. 2: per row, a real train frame, then synthesized photos per
  variant at the sampled pose nearest to it."""
  scene = scenes.load_scene(scene_dir)
  model = dense.ensure(scene.root, preset)
  poses = sampler.sample(scene.train_labels, sampler.PRESETS[preset], seed,
                         model.points, scene.metric)["train"].labels
  real = shards.ShardedSplit(scene.root / "shards", "train")
  real_rows = real.all_poses().astype(np.float64)
  pick = np.linspace(0, len(real) - 1, num_rows).round().astype(int)
  r_s, p_s = geometry.pose_from_label(poses)
  gl_scene = model.pyrender_scene()
  renderer = scenes.single_sample_renderer(scene.cam, scene.unit)
  rows = []
  try:
    for k in pick:
      r_r, p_r = geometry.pose_from_label(real_rows[k])
      cost = (np.linalg.norm(p_s - p_r, axis=1) / scene.unit
              + geometry.rotation_error_deg(r_s, r_r[None]) / 30.0)
      j = int(np.argmin(cost))
      dense_model.cull(gl_scene, scene.cam, r_s[j], p_s[j])
      rgb, depth = renderer.render(gl_scene, r_s[j], p_s[j], flat=True)
      cells = [_label(real[int(k)]["image"], "nearest real")]
      for v in variants:
        cells.append(_label(shaders.shade(v, rgb, depth, scene.cam, r_s[j],
                                          np.random.default_rng([seed, j]),
                                          scene.unit), v))
      rows.append(np.concatenate(cells, 1))
  finally:
    renderer.close()
  _save(np.concatenate(rows, 0), path)


def _save(img, path) -> None:
  with atomic.writing(path) as f:
    Image.fromarray(img).save(f, format="PNG")


# Below the floor the synthesized photos did not look like the place in any
# capture measured: per-view meshes in fins scored gradient NCC 0.25 (fox)
# and 0.14 (the courtyard orbit recorded --phone) at testA poses, every
# model that looked right 0.60 or more. PSNR is reported, not gated: the
# phone capture's drifting exposure held a right-looking model to 14.5 dB
# (docs/synthesis.md, "Fidelity as the gate").
FLOOR = {"gradient_ncc": 0.4}
GATE_KEYS = ("coverage", "psnr_covered_db", "ssim_covered", "psnr_filled_db",
             "gradient_ncc")
GATE_TRAIN_FRAMES = 6  # leave-one-out re-textures the model per frame


def _dense_stamp(scene_dir) -> str:
  path = dense.dense_dir(scene_dir) / "dense.json"
  return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def gate(scene_dir, preset: str = "demo", progress: bool = True) -> dict:
  """The dense model's fidelity at the testA poses and, leaving each frame
  out, at train poses, against FLOOR; with a real | render grid per split.

  Written to <scene_dir>/fidelity/gate.json (and gate_<split>.png) and
  reused while the dense model it measured is the scene's.
  """
  scene_dir = pathlib.Path(scene_dir)
  out = scene_dir / "fidelity"
  path = out / "gate.json"
  stamp = _dense_stamp(scene_dir)
  if path.exists():
    try:
      cached = json.loads(path.read_text())
      if cached.get("dense") == stamp:
        return cached
    except (OSError, ValueError):
      pass  # torn or unreadable: measured again below
  result = {"dense": stamp, "floor": FLOOR, "splits": {}, "below_floor": []}
  out.mkdir(parents=True, exist_ok=True)
  for split in ("testA", "train"):
    try:
      summary, renders, reals = evaluate(
          scene_dir, split, preset, models=("dense",), progress=progress,
          max_train_frames=GATE_TRAIN_FRAMES)
    except (scenes.SynthError, labels.LabelsError, shards.ShardError) as e:
      result["splits"][split] = {"not_measured": str(e)}
      continue
    m = summary["models"]["dense"]
    result["splits"][split] = {"frames": summary["frames"],
                               "leave_one_out": summary["leave_one_out"],
                               **{k: m[f"mean_{k}"] for k in GATE_KEYS}}
    for key, floor in FLOOR.items():
      if not m[f"mean_{key}"] >= floor:  # NaN is below too
        result["below_floor"].append(
            f"{split}: {key} {m[f'mean_{key}']:.3f} < {floor}")
    comparison_figure(renders, reals, out / f"gate_{split}.png")
  shards.write_json_atomic(path, result)
  return result


def warning_lines(result: dict) -> list[str]:
  """A loud message when the gate failed, else nothing."""
  if not result["below_floor"]:
    return []
  return ["", "!" * 72,
          "WARNING: the synthesized photos do not look like the place.",
          "Rendered at real frames' poses, the dense model is below the "
          "fidelity floor:", *[f"  {b}" for b in result["below_floor"]],
          "A model trained on them learns little of the place; see the real "
          "| render grids in <scene_dir>/fidelity/ and docs/synthesis.md.",
          "!" * 72, ""]


def report_lines(scene_dir) -> list[str]:
  """Markdown: the gate's table (from gate.json), or [] when not measured."""
  path = pathlib.Path(scene_dir) / "fidelity" / "gate.json"
  if not path.exists():
    return []
  result = json.loads(path.read_text())
  lines = ["Fidelity of the dense model at real frames' poses (`python -m "
           f"posejax.synth.fidelity --scene_dir {scene_dir}`; floor: "
           f"gradient NCC {FLOOR['gradient_ncc']}):", "",
           "| poses | frames | coverage | PSNR covered | SSIM covered | "
           "PSNR filled | gradient NCC |", "|---|---|---|---|---|---|---|"]
  for split, m in result["splits"].items():
    name = "train, leave-one-out" if split == "train" else split
    if "not_measured" in m:
      lines.append(f"| {name} | not measured: {m['not_measured']} |||||")
      continue
    lines.append(f"| {name} | {m['frames']} | {m['coverage']:.3f} | "
                 f"{m['psnr_covered_db']:.2f} dB | {m['ssim_covered']:.3f} | "
                 f"{m['psnr_filled_db']:.2f} dB | {m['gradient_ncc']:.3f} |")
  if result["below_floor"]:
    lines = ["**The synthesized photos do not look like the place** (below "
             "the fidelity floor: " + "; ".join(result["below_floor"]) +
             "): the learned rows below learn little of it.", ""] + lines
  return lines


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(prog="python -m posejax.synth.fidelity",
                                   description=__doc__.splitlines()[0])
  parser.add_argument("--scene_dir", required=True)
  parser.add_argument("--split", default="testA", choices=SPLITS)
  parser.add_argument("--preset", default="demo",
                      choices=sorted(dense.PRESETS),
                      help="dense settings, if dense/ must be built")
  parser.add_argument("--out", help="default: <scene_dir>/fidelity")
  parser.add_argument("--point_size", type=float, default=2.0)
  args = parser.parse_args(argv)
  out = pathlib.Path(args.out or pathlib.Path(args.scene_dir) / "fidelity")
  try:
    summary, renders, reals = evaluate(args.scene_dir, args.split,
                                       args.preset,
                                       point_size=args.point_size)
    out.mkdir(parents=True, exist_ok=True)
    shards.write_json_atomic(out / "fidelity.json", summary)
    comparison_figure(renders, reals, out / "fidelity.png")
    variants_figure(args.scene_dir, args.preset, out / "variants.png")
  except (scenes.SynthError, dense.DenseError, labels.LabelsError,
          shards.ShardError, sampler.SamplerError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 1
  for model, m in summary["models"].items():
    print(f"{model:6s} coverage {m['mean_coverage']:.3f} (min "
          f"{m['min_coverage']:.3f})  PSNR covered {m['mean_psnr_covered_db']:.2f}"
          f" dB  SSIM covered {m['mean_ssim_covered']:.3f}  PSNR filled "
          f"{m['mean_psnr_filled_db']:.2f} dB  gradient NCC "
          f"{m['mean_gradient_ncc']:.3f}")
  print(f"wrote {out}/fidelity.json, fidelity.png, variants.png")
  return 0


if __name__ == "__main__":
  sys.exit(main())
