"""Oracle photos: a synthesized set re-rendered from the true procedural place.

    python -m posejax.synth.oracle --scene_dir D [--name demo] [--out_name N]

A diagnostic for scenes made by posejax.scene.procedural, which keep the
place their capture was rendered from. synth/<N>/ (default <name>_oracle)
gets the same photo names, labels, splits and lighting variants as
synth/<name>/, but each photo is what the capture's own camera sees at that
label pose in the true place (procedural.render_views), resized and cropped
by imaging.square_image as the real frames are, then given its variant by
synth.shaders as the dense model's renders are. Training on it instead of
synth/<name>/ measures how much of the gap to real frames a perfect dense
model would close (docs/training.md, "Oracle photos").

Scenes that are not procedural, or whose labels are not in the true
frame, are refused: there is nothing true to render.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from posejax import atomic, geometry, imaging, shards
from posejax.scene import labels
from posejax.scene import scene_dir as sd
from posejax.synth import scenes, shaders

# Train labels further than this from their true poses (median) mean the
# scene frame is not the true one, and a true render would not match.
MAX_LABEL_OFFSET = 0.05  # scene units


class OracleError(ValueError):
  """A scene or synth set oracle photos cannot be made for."""


def _true_source(scene: sd.SceneDir) -> dict:
  source = scene.meta.get("source")
  if not (isinstance(source, dict) and source.get("kind") == "procedural"):
    raise OracleError(f"{scene.path}/scene.json: source is not a procedural "
                      "capture, so there is no true place to render")
  gt = scene.path / "labels" / "train_gt.csv"
  if not gt.exists():
    raise OracleError(f"{gt} is missing: the true poses are needed to check "
                      "that the labels are in the true frame")
  names, rows = scene.labels("train")
  gt_names, gt_rows = labels.read(gt)
  index = {n: i for i, n in enumerate(gt_names)}
  both = [i for i, n in enumerate(names) if n in index]
  if not both:
    raise OracleError(f"{gt}: no train frame has a true pose")
  offset = float(np.median(np.linalg.norm(
      rows[both, :3] - gt_rows[[index[names[i]] for i in both], :3], axis=1)))
  if offset > MAX_LABEL_OFFSET:
    raise OracleError(f"{scene.path}: train labels are {offset:.3f} from "
                      f"their true poses (median; at most {MAX_LABEL_OFFSET}): "
                      "the scene frame is not the true frame")
  return source


def run(scene_dir, name: str = "demo", out_name: str | None = None,
        progress: bool = True) -> dict:
  """Writes synth/<out_name>/ and returns a summary."""
  from posejax.scene import procedural  # pylint: disable=g-import-not-at-top
  from posejax.scene.procedural import capture  # pylint: disable=g-import-not-at-top
  from tqdm import tqdm  # pylint: disable=g-import-not-at-top
  try:
    scene = sd.SceneDir(scene_dir)
    shard_cam = scene.shard_camera
    cam = scene.pinhole  # the real frames' own camera
  except sd.SceneError as e:
    raise OracleError(str(e)) from None
  try:
    source = _true_source(scene)
  except (sd.SceneError, labels.LabelsError) as e:
    raise OracleError(str(e)) from None
  src = scene.path / "synth" / name
  try:
    manifest = shards.read_manifest(src)
  except shards.ShardError as e:
    raise OracleError(str(e)) from None
  out_name = out_name or f"{name}_oracle"
  out = scene.path / "synth" / out_name
  if out.resolve() == src.resolve():
    raise OracleError(f"--out_name {out_name!r} is the source set itself")
  size = shard_cam.width
  squared = imaging.square_camera(cam, size)
  if (squared.width, squared.height) != (size, shard_cam.height) or not (
      np.allclose(squared.K, shard_cam.K, atol=1e-6)):
    raise OracleError(f"{scene.path}/scene.json: the capture camera squared "
                      f"to {size} px is not the shard camera")
  unit = float(manifest.get("config", {}).get("unit", 1.0))
  variants = manifest.get("variants") or {}
  # Complete shards are skipped on a rerun, so they must come from these
  # very source shards: a source synthesized anew would otherwise be mixed.
  source_id = {"source": name, "shards": {
      s: [r["sha256"]["poses"] for r in info["shards"]]
      for s, info in manifest["splits"].items()}}
  stamp = out / "oracle.json"
  if stamp.exists() and json.loads(stamp.read_text()) != source_id:
    raise OracleError(f"{stamp}: made from another synth/{name} (its poses "
                      "changed since); delete the folder or pick --out_name")
  out.mkdir(parents=True, exist_ok=True)
  shards.write_json_atomic(stamp, source_id)
  atomic.sweep(out)
  seed = manifest.get("seed") or 0
  counts, total, t0 = {}, 0, time.perf_counter()
  try:
    for split, info in manifest["splits"].items():
      counts[split] = len(info["shards"])
      names_all = variants.get(split)
      start = 0
      for record in info["shards"]:
        index, n = record["index"], record["count"]
        lo, start = start, start + n
        if shards.shard_done(out, split, index):
          continue
        stem = shards.shard_stem(src, split, index)
        rows = np.load(f"{stem}.poses.npy")
        names = np.load(f"{stem}.names.npy")
        images = np.zeros((n, size, size, 3), np.uint8)
        cover = np.zeros(n)
        for k in tqdm(range(n), desc=f"oracle/{split}/{index}", unit="img",
                      mininterval=2, disable=not progress):
          r_wc, p = geometry.pose_from_label(rows[k].astype(np.float64))
          rgb, depth = procedural.render_views(
              source["scene"], source.get("seed", 0),
              source.get("lighting", "noon"), cam, r_wc, p)
          small = imaging.square_image(rgb[0], size)
          small_depth = imaging.square_depth(depth[0], size)
          variant = names_all[lo + k] if names_all else "plain"
          images[k] = shaders.shade(
              variant, small, small_depth, shard_cam, r_wc,
              scenes.photo_rng(seed, split, lo + k), unit)
          cover[k] = float((small_depth > 0).mean())
        shards.write_shard(out, split, index, images, rows, names,
                           extra={"coverage": np.round(cover, 4).tolist()})
        total += n
  finally:
    capture.close_renderer()
  elapsed = time.perf_counter() - t0
  written = shards.write_manifest(out, counts, {
      "image_size": size, "camera": shard_cam.to_dict(),
      "config": {**manifest.get("config", {}), "name": out_name,
                 "oracle_of": name},
      "seed": manifest.get("seed"), "generator": "posejax.synth.oracle",
      "variants": variants})
  return {"out": str(out), "rendered": total, "seconds": round(elapsed, 1),
          "median_coverage": {
              s: float(np.median([c for r in info["shards"]
                                  for c in r["coverage"]]))
              for s, info in written["splits"].items()}}


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(prog="python -m posejax.synth.oracle",
                                   description=__doc__.splitlines()[0])
  parser.add_argument("--scene_dir", required=True)
  parser.add_argument("--name", default="demo",
                      help="the synthesized set whose poses are re-rendered")
  parser.add_argument("--out_name", help="default: <name>_oracle")
  args = parser.parse_args(argv)
  try:
    summary = run(args.scene_dir, args.name, args.out_name)
  except (OracleError, shaders.ShaderError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 1
  print(json.dumps(summary, indent=2))
  return 0


if __name__ == "__main__":
  sys.exit(main())
