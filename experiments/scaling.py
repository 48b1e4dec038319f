"""Error against the number of synthesized training photos, GoogLePose on
stadium.

    python -m posejax.sweep experiments/scaling.py --scene_dir data/stadium \
        --preset demo --workdir_root runs [--set sizes=500,1000,2000,3000]

Each run trains on a prefix of the preset's synthesized train split, made
without copying: `<scene_dir>/synth/scale_<N>/` holds symlinks to the first
whole shards and a manifest listing only them (so N is rounded down to
whole shards). The sampler cycles its train photos over every grid node
(posejax.synth.sampler), so a prefix of at least one photo per node covers the
whole grid with fewer orientations per node; a denser grid needs a larger
synthesis (the paper preset: 100k photos). All runs take the preset's
number of optimizer steps and are scored on testA and on the full
synthesis's testB. The issue's 1k / 3k / 10k / 30k points beyond what the
synthesis holds are listed as not run.
"""

from __future__ import annotations

import os
import pathlib

from posejax import sweep

NAME = "scaling"
SIZES = (1000, 3000, 10000, 30000, 100000)


def _source(ctx) -> pathlib.Path:
  return pathlib.Path(ctx.scene_dir) / "synth" / ctx.preset


def _sizes(ctx):
  if "sizes" in ctx.extra:
    return tuple(int(s) for s in ctx.extra["sizes"].split(","))
  return SIZES


def make_prefix(src: pathlib.Path, n: int) -> tuple[str, int]:
  """synth/scale_<n> holding the first whole shards of src's train split."""
  from posejax import shards  # pylint: disable=g-import-not-at-top
  manifest = shards.read_manifest(src)
  records, total = [], 0
  for rec in manifest["splits"]["train"]["shards"]:
    if records and total + rec["count"] > n:
      break
    records.append(rec)
    total += rec["count"]
  name = f"scale_{total}"
  out = src.parent / name
  if (out / "manifest.json").exists():
    return name, total
  (out / "train").mkdir(parents=True, exist_ok=True)
  for rec in records:
    stem = f"{rec['index']:05d}"
    for f in list(rec["files"].values()) + [f"{stem}.json"]:
      link = out / "train" / f
      if not link.exists():
        os.symlink((src / "train" / f).resolve(), link)
  meta = {k: v for k, v in manifest.items() if k not in ("splits", "format")}
  meta["prefix_of"] = str(src)
  shards.write_json_atomic(out / "manifest.json", {
      "format": manifest["format"], **meta,
      "splits": {"train": {"count": total, "shards": records}}})
  return name, total


def get_sweep(ctx):
  from posejax.eval import report as table  # pylint: disable=g-import-not-at-top
  from posejax import shards  # pylint: disable=g-import-not-at-top
  src = _source(ctx)
  have = shards.ShardedSplit(src, "train")
  points, seen = [], set()
  for n in _sizes(ctx):
    if n > len(have):
      continue
    name, total = make_prefix(src, n)
    if total in seen:
      continue
    seen.add(total)
    points.append({
        "name": f"n={total}", "eval": ["testA", f"synth/{ctx.preset}:testB"],
        "config": table.config_spec("googlepose", ctx.preset, ctx.scene_dir),
        "overrides": {"synth_name": name}})
  if len(have) not in seen:
    points.append({
        "name": f"n={len(have)}", "eval": ["testA", f"synth/{ctx.preset}:testB"],
        "config": table.config_spec("googlepose", ctx.preset, ctx.scene_dir),
        "overrides": {"synth_name": ctx.preset}})
  return points


def report(records, ctx):
  from posejax import shards  # pylint: disable=g-import-not-at-top
  have = len(shards.ShardedSplit(_source(ctx), "train"))
  skipped = [n for n in _sizes(ctx) if n > have]
  text = sweep.default_report(records, ctx)
  if skipped:
    text += (f"\n\nThe {ctx.preset} synthesis holds {have} train photos; not "
             f"run: {', '.join(map(str, skipped))} (the paper preset "
             "synthesizes 100k).")
  return text
