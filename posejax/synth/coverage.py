"""How much of the place each synthesized photo shows.

    python -m posejax.synth.coverage <scene_dir>/synth/<name> [--json out.json]

Coverage is the fraction of a photo's pixels where the dense model was drawn
(depth > 0): the rest is sky box or background. A photo of sky teaches no
position, and a testB made of them measures nothing. Holes are the part of
the background that does not reach the photo's border: sky seen through a
wall the dense model left open, which coverage alone lets pass
(synth.photos.enclosed_holes). Synthesis records both per photo in its shard
record (manifest.json); for a synth dir made before that, the photos' depth
is rendered again at their labels (the scene dir is the synth dir's
grandparent). Prints the distributions per split. `python -m
posejax.eval.figures coverage` draws where the photos stand and look.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

from posejax import shards

THRESHOLDS = (0.02, 0.1, 0.3, 0.6)
HOLE_THRESHOLD = 0.05  # a photo with more of its pixels in holes is counted


def recorded(manifest: dict, split: str,
             key: str = "coverage") -> np.ndarray | None:
  """Per-photo coverage (or "holes") from the shard records, or None if
  not recorded."""
  records = manifest["splits"].get(split, {}).get("shards", [])
  if not records or any(key not in r for r in records):
    return None
  return np.concatenate([np.asarray(r[key], np.float64) for r in records])


def rendered(synth_dir: pathlib.Path, split: str,
             progress: bool = True) -> tuple[np.ndarray, np.ndarray]:
  """Per-photo (coverage, holes), rendering each photo's depth at its
  label."""
  from tqdm import tqdm  # pylint: disable=g-import-not-at-top
  from posejax import geometry  # pylint: disable=g-import-not-at-top
  from posejax.synth import dense_model, photos, scenes  # pylint: disable=g-import-not-at-top
  scene = scenes.load_scene(synth_dir.parent.parent)
  manifest = shards.read_manifest(synth_dir)
  preset = manifest.get("config", {}).get("preset", "demo")
  gl_scene = scenes.model_scene(scene, "dense", preset)
  renderer = scenes.single_sample_renderer(scene.cam, scene.unit)
  rows = shards.ShardedSplit(synth_dir, split).all_poses().astype(np.float64)
  out, holes = np.zeros(len(rows)), np.zeros(len(rows))
  try:
    for i, row in enumerate(tqdm(rows, desc=f"coverage {split}", unit="img",
                                 disable=not progress)):
      r_wc, p = geometry.pose_from_label(row)
      dense_model.cull(gl_scene, scene.cam, r_wc, p)
      _, depth = renderer.render(gl_scene, r_wc, p, flat=True)
      out[i] = photos.coverage(depth)
      holes[i] = photos.enclosed_holes(depth)
  finally:
    renderer.close()
  return out, holes


def summarize(cov: np.ndarray, holes: np.ndarray | None = None) -> dict:
  cov = np.asarray(cov, np.float64)
  out = {"count": int(len(cov)), "median": float(np.median(cov)),
         "mean": float(cov.mean()), "p5": float(np.percentile(cov, 5)),
         "p25": float(np.percentile(cov, 25))}
  for t in THRESHOLDS:
    out[f"below_{t:g}"] = float((cov < t).mean())
  if holes is not None:
    holes = np.asarray(holes, np.float64)
    out["holes"] = {"median": float(np.median(holes)),
                    "p90": float(np.percentile(holes, 90)),
                    f"over_{HOLE_THRESHOLD:g}":
                        float((holes > HOLE_THRESHOLD).mean())}
  return out


def measure(synth_dir, progress: bool = True) -> dict:
  """{split: summary plus "source" (recorded or rendered)}."""
  synth_dir = pathlib.Path(synth_dir)
  manifest = shards.read_manifest(synth_dir)
  out = {}
  for split in manifest["splits"]:
    cov, holes = recorded(manifest, split), recorded(manifest, split, "holes")
    source = "recorded"
    if cov is None or holes is None:
      (cov, holes), source = rendered(synth_dir, split, progress), "rendered"
    out[split] = {**summarize(cov, holes), "source": source}
  return out


def format_line(split: str, s: dict) -> str:
  below = ", ".join(f"<{t:g}: {100 * s[f'below_{t:g}']:.1f}%"
                    for t in THRESHOLDS)
  line = (f"{split}: {s['count']} photos, coverage median {s['median']:.3f}, "
          f"p5 {s['p5']:.3f}, mean {s['mean']:.3f}; {below}")
  if "holes" in s:
    h = s["holes"]
    line += (f"; holes median {h['median']:.3f}, p90 {h['p90']:.3f}, "
             f"{100 * h[f'over_{HOLE_THRESHOLD:g}']:.1f}% over "
             f"{HOLE_THRESHOLD:g}")
  return f"{line} ({s['source']})"


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(prog="python -m posejax.synth.coverage",
                                   description=__doc__.split("\n")[0])
  parser.add_argument("synth_dir")
  parser.add_argument("--json", help="also write the summary here")
  parser.add_argument("--no_progress", action="store_true")
  args = parser.parse_args(argv)
  try:
    result = measure(args.synth_dir, progress=not args.no_progress)
  except (shards.ShardError, ValueError, FileNotFoundError) as e:
    print(f"error: {args.synth_dir}: {e}", file=sys.stderr)
    return 2
  for split, s in result.items():
    print(format_line(split, s))

  if args.json:
    shards.write_json_atomic(args.json, {"synth_dir": str(args.synth_dir),
                                         "splits": result})
  return 0


if __name__ == "__main__":
  sys.exit(main())
