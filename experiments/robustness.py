"""Robustness to illumination: trained with and without lighting shaders,
tested on the real testA frames re-lit at noon, overcast and dusk.

    python -m posejax.sweep experiments/robustness.py --scene_dir data/stadium \
        --preset demo --workdir_root runs [--set seeds=0,1,2]

The test sets are the procedural place itself rendered at the testA frames'
true poses under its physical lighting variants (posejax.scene.procedural: the
sun, sky and ambient light change, not an image filter), square-cropped like
every shard and labelled with those true poses, in
`<scene_dir>/robustness/<lighting>/`. The two models are GoogLePose on
the preset's default synthesis (all shader variants: posejax.synth.shaders)
and on a synthesis with the `plain` variant only (`synth/plain`, made here
when missing). The training shaders work in image space, so the test lighting is
not something either model saw. Needs a procedural scene (--scene).

Each arm trains once per seed; a cell is the median over the seeds with the
min–max beside it. The answer compares the two arms under each re-lit
lighting, and a difference counts only where their seed ranges are apart.
"""

from __future__ import annotations

import pathlib
import subprocess
import sys

import numpy as np

from posejax.eval import sweeps

NAME = "robustness"
LIGHTINGS = ("noon", "overcast", "dusk")
ARMS = ("with_shaders", "without_shaders")
SPLITS = ("testA",) + tuple(f"robustness/{l}:testA" for l in LIGHTINGS)
HEADS = ("capture (noon, video)",) + tuple(f"re-lit {l}" for l in LIGHTINGS)


def build_test_sets(scene_dir: pathlib.Path) -> list[str]:
  """Renders testA under each lighting (skipped when already complete)."""
  from posejax import geometry, imaging, shards  # pylint: disable=g-import-not-at-top,g-multiple-import
  from posejax.scene import labels  # pylint: disable=g-import-not-at-top
  from posejax.scene import procedural  # pylint: disable=g-import-not-at-top
  from posejax.scene import scene_dir as sd  # pylint: disable=g-import-not-at-top
  prepared = sd.SceneDir(scene_dir)
  scene = prepared.meta
  source = scene.get("source", {})
  if source.get("kind") != "procedural":
    raise sweeps.SweepError(f"{scene_dir}: robustness needs a procedural scene "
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
  synth = {"with_shaders": ctx.preset, "without_shaders": "plain"}
  return [{"name": f"{arm}_seed{seed}", "config": spec,
           "eval": ["testA"] + specs,
           "overrides": {"synth_name": synth[arm], "seed": seed}}
          for arm in ARMS for seed in sweeps.seeds(ctx)]


def answer(results: dict) -> str:
  """Whether the shaders help under each re-lit lighting, per measure."""
  from posejax.eval import report as table  # pylint: disable=g-import-not-at-top
  if not all(a in results for a in ARMS):
    return "One arm did not finish: no answer."
  out = []
  for lighting in LIGHTINGS[1:]:
    split = f"robustness/{lighting}:testA"
    parts = []
    for key, unit in (("median_position_m", "m"),
                      ("median_rotation_deg", "deg")):
      w, wo = results["with_shaders"][split], results["without_shaders"][split]
      apart = table.ranges_apart(w, wo, key)
      better = "with" if w[key] < wo[key] else "without"
      parts.append(f"{w[key]:.3g} against {wo[key]:.3g} {unit} ("
                   + (f"{better} shaders better, ranges apart"
                      if apart else "ranges overlap") + ")")
    out.append(f"at {lighting} " + " and ".join(parts))
  return "With the shaders against without, " + "; ".join(out) + "."


def figure(results: dict, out: pathlib.Path) -> bool:
  """Error on each test lighting per arm, medians with min–max bars."""
  from posejax.eval import report as table  # pylint: disable=g-import-not-at-top
  from posejax.eval import plotting  # pylint: disable=g-import-not-at-top
  plt = plotting.plt  # headless (Agg), as every posejax figure
  arms = [a for a in ARMS if a in results]
  if not arms:
    return False
  fig, axes = plt.subplots(1, 2, figsize=(10, 4))
  x = np.arange(len(SPLITS))
  for ax, key, label in ((axes[0], "median_position_m", "testA median m"),
                         (axes[1], "median_rotation_deg", "testA median deg")):
    for i, arm in enumerate(arms):
      rows = [results[arm].get(s) for s in SPLITS]
      y = [r[key] if r else np.nan for r in rows]
      ax.errorbar(x + (i - 0.5) * 0.15, y, yerr=table.spread(rows, key), fmt="os"[i % 2],
                  capsize=3, label=arm.replace("_", " "))
    ax.set_xticks(x, [h.replace(" (noon, video)", "") for h in HEADS])
    ax.set_ylabel(label)
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8)
  fig.suptitle("robustness to lighting: median over seeds, min–max bars")
  fig.tight_layout()
  plotting.save(fig, out)
  return True


def report(records, ctx):
  from posejax.eval import report as table  # pylint: disable=g-import-not-at-top
  results = sweeps.over_seeds(records)
  lines = [answer(results), "",
           f"Seeds {','.join(map(str, sweeps.seeds(ctx)))}; median position (m) / "
           "rotation (°) on testA, each the median over the seeds with the "
           "(min–max):", "",
           "| trained on | " + " | ".join(HEADS) + " |",
           "|---|" + "---|" * len(HEADS)]
  for arm, splits in results.items():
    cells = [f"{table.cell(splits.get(s), 'median_position_m', '{:.2f}')} / "
             f"{table.cell(splits.get(s), 'median_rotation_deg', '{:.2f}')}"
             for s in SPLITS]
    lines.append(f"| {arm} | " + " | ".join(cells) + " |")
  lines += sweeps.unfinished(records)
  png = pathlib.Path(ctx.results_dir) / f"{NAME}.png"
  if figure(results, png):
    lines += ["", f"![error per test lighting]({png.name})"]
  return "\n".join(lines)


def summarize(records, ctx):
  del ctx
  results = sweeps.over_seeds(records)
  return {"results": results, "answer": answer(results)}
