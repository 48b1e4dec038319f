"""Robustness to illumination: trained with and without lighting shaders,
tested on the real testA frames re-lit at noon, overcast and dusk.

    python -m posejax.sweep experiments/robustness.py --scene_dir data/stadium \
        --preset demo --workdir_root runs

The test sets are the procedural place itself rendered at the testA frames'
true poses under its physical lighting variants (posejax.scene.procedural: the
sun, sky and ambient light change, not an image filter), square-cropped like
every shard and labelled with those true poses, in
`<scene_dir>/robustness/<lighting>/`. The two models are GoogLePose on
the preset's default synthesis (all shader variants: posejax.synth.shaders)
and on a synthesis with the `plain` variant only (`synth/plain`, made here
when missing). The training shaders work in image space, so the test lighting is
not something either model saw. Needs a procedural scene (--scene).
"""

from __future__ import annotations

import pathlib
import subprocess
import sys

import numpy as np

NAME = "robustness"
LIGHTINGS = ("noon", "overcast", "dusk")


def build_test_sets(scene_dir: pathlib.Path) -> list[str]:
  """Renders testA under each lighting (skipped when already complete)."""
  from posejax import geometry, imaging, shards  # pylint: disable=g-import-not-at-top,g-multiple-import
  from posejax import sweep  # pylint: disable=g-import-not-at-top
  from posejax.scene import labels  # pylint: disable=g-import-not-at-top
  from posejax.scene import procedural  # pylint: disable=g-import-not-at-top
  from posejax.scene import scene_dir as sd  # pylint: disable=g-import-not-at-top
  prepared = sd.SceneDir(scene_dir)
  scene = prepared.meta
  source = scene.get("source", {})
  if source.get("kind") != "procedural":
    raise sweep.SweepError(f"{scene_dir}: robustness needs a procedural scene "
                           "(prepare --scene ...) to re-light its testA frames")
  names, rows = labels.read(scene_dir / "labels" / "testA_gt.csv")
  r_wc, p = geometry.pose_from_label(rows)
  cam = prepared.pinhole
  size = prepared.shard_size
  specs = []
  for lighting in LIGHTINGS:
    out = scene_dir / "robustness" / lighting
    specs.append(f"robustness/{lighting}:testA")
    if (out / "manifest.json").exists():
      continue
    rgb, _ = procedural.render_views(source["scene"], source["seed"], lighting,
                                     cam, r_wc, p, progress=True)
    images = np.stack([imaging.square_image(im, size) for im in rgb])
    shards.write_shard(out, "testA", 0, images, rows, names)
    shards.write_manifest(out, {"testA": 1}, {
        "image_size": size, "camera": scene["shard_camera"],
        "generator": "experiments/robustness.py", "lighting": lighting,
        "labels": "labels/testA_gt.csv (true poses)"})
  return specs


def get_sweep(ctx):
  from posejax.eval import report as table  # pylint: disable=g-import-not-at-top
  scene_dir = pathlib.Path(ctx.scene_dir)
  specs = build_test_sets(scene_dir)
  if not (scene_dir / "synth" / "plain" / "manifest.json").exists():
    subprocess.run([sys.executable, "-m", "posejax.synthesize", "--scene_dir",
                    str(scene_dir), "--preset", ctx.preset, "--name", "plain",
                    "--variants", "plain"], check=True)
  spec = table.config_spec("googlepose", ctx.preset, scene_dir)
  evals = ["testA"] + specs
  return [{"name": "with_shaders", "config": spec, "eval": evals,
           "overrides": {"synth_name": ctx.preset}},
          {"name": "without_shaders", "config": spec, "eval": evals,
           "overrides": {"synth_name": "plain"}}]


def report(records, ctx):
  splits = ["testA"] + [f"robustness/{l}:testA" for l in LIGHTINGS]
  heads = ["capture (noon, video)"] + [f"re-lit {l}" for l in LIGHTINGS]
  lines = ["Median position (m) / rotation (°) on testA:", "",
           "| trained on | " + " | ".join(heads) + " |",
           "|---|" + "---|" * len(heads)]
  for r in records:
    cells = []
    for s in splits:
      e = r["eval"].get(s)
      cells.append(f"{e['median_position_m']:.2f} / "
                   f"{e['median_rotation_deg']:.2f}" if e else "–")
    lines.append(f"| {r['name']} | " + " | ".join(cells) + " |")
  return "\n".join(lines)
