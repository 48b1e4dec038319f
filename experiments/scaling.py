"""Error against the number of synthesized training photos, GoogLePose on
stadium, at a fixed training budget and at one that grows with the data.

    python -m posejax.sweep experiments/scaling.py --scene_dir data/stadium \
        --preset demo --workdir_root runs [--set sizes=1000,3000,10000,30000] \
        [--set budgets=fixed,grow] [--set seeds=0,1,2]

Each run trains on a prefix of one synthesis, made without copying:
`<scene_dir>/synth/scale_<N>/` holds symlinks to its first whole shards and
a manifest listing only them (N is rounded down to whole shards). The
synthesis is the preset's when it holds the largest size, else
`synth/<preset>_<largest>` (the preset's sampler with num_photos set, made
here when missing). The sampler puts photo i on grid node i mod M with an
orientation that starts at random per node (posejax.synth.sampler), so a
prefix of at least M photos covers the whole grid, each node seen from
fewer orientations; the larger synthesis has the denser grid.

Budgets: `fixed` trains every size for the preset's optimizer steps;
`grow` scales them with the photos, steps x N / the preset's photo count
(the same epochs as the preset). Every run is scored on testA and on the
preset's own testB, so all sizes meet the same test photos. A point is the
median over its seeds with the min–max beside it.
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

import numpy as np

from posejax.eval import sweeps

NAME = "scaling"
DEFAULTS = {"sizes": "1000,3000,10000,30000", "budgets": "fixed,grow",
            "seeds": "0,1,2"}
BUDGETS = ("fixed", "grow")


def _opt(ctx, key) -> list[str]:
  return str(ctx.extra.get(key, DEFAULTS[key])).split(",")


def _sizes(ctx) -> list[int]:
  return [int(s) for s in _opt(ctx, "sizes")]


def _budgets(ctx) -> list[str]:
  chosen = _opt(ctx, "budgets")
  unknown = set(chosen) - set(BUDGETS)
  if unknown:
    raise sweeps.SweepError(f"--set budgets: {sorted(unknown)} not known; use "
                            "fixed, grow")
  return chosen


def _source(ctx) -> pathlib.Path:
  """The synthesis the prefixes come from (made when missing)."""
  from posejax import shards  # pylint: disable=g-import-not-at-top
  scene = pathlib.Path(ctx.scene_dir)
  preset = scene / "synth" / ctx.preset
  largest = max(_sizes(ctx))
  if len(shards.ShardedSplit(preset, "train")) >= largest:
    return preset
  big = scene / "synth" / f"{ctx.preset}_{largest}"
  if not (big / "manifest.json").exists():
    subprocess.run([sys.executable, "-m", "posejax.synthesize", "--scene_dir",
                    str(scene), "--preset", ctx.preset, "--name", big.name,
                    "--sampler", f"num_photos={largest}"], check=True)
  return big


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


def _base_steps(ctx) -> int:
  from posejax import configlib  # pylint: disable=g-import-not-at-top
  from posejax.eval import report as table  # pylint: disable=g-import-not-at-top
  config = configlib.load(table.config_spec("googlepose", ctx.preset,
                                            ctx.scene_dir))
  if not config.total_steps:
    raise sweeps.SweepError(f"preset {ctx.preset}: its config counts epochs, "
                            "not steps; scaling needs a step budget")
  return int(config.total_steps)


def _preset_photos(ctx) -> int:
  from posejax import shards  # pylint: disable=g-import-not-at-top
  return len(shards.ShardedSplit(
      pathlib.Path(ctx.scene_dir) / "synth" / ctx.preset, "train"))


def get_sweep(ctx):
  from posejax.eval import report as table  # pylint: disable=g-import-not-at-top
  budgets = _budgets(ctx)  # a bad --set fails before any synthesis
  src = _source(ctx)
  base, ref = _base_steps(ctx), _preset_photos(ctx)
  spec = table.config_spec("googlepose", ctx.preset, ctx.scene_dir)
  points, seen = [], set()
  for n in _sizes(ctx):
    name, total = make_prefix(src, n)
    for budget in budgets:
      steps = base if budget == "fixed" else max(1, round(base * total / ref))
      for seed in _opt(ctx, "seeds"):
        # fixed and grow meet at the preset's own size: one run serves both.
        key = f"n={total}_steps={steps}_seed{seed}"
        if key in seen:
          continue
        seen.add(key)
        points.append({"name": key, "config": spec,
                       "eval": ["testA", f"synth/{ctx.preset}:testB"],
                       "overrides": {"synth_name": name, "total_steps": steps,
                                     "seed": int(seed)}})
  return points


def _parse(name: str) -> tuple[int, int]:
  n, steps = sweeps.point_of(name).split("_")
  return int(n.split("=")[1]), int(steps.split("=")[1])


def aggregate(records, ctx) -> dict:
  """{budget: {N: {split: summary over seeds}}}."""
  agg = sweeps.over_seeds(records)
  base, ref = _base_steps(ctx), _preset_photos(ctx)
  out = {}
  for key, splits in agg.items():
    n, steps = _parse(key)
    for budget in _budgets(ctx):
      want = base if budget == "fixed" else max(1, round(base * n / ref))
      if steps == want:
        # "synth/<preset>:testB" is the preset's testB for every size.
        named = {k.rsplit(":", 1)[-1]: v for k, v in splits.items()}
        out.setdefault(budget, {})[n] = {"steps": steps, **named}
  return {b: dict(sorted(v.items())) for b, v in out.items()}


def slope(points: dict, key: str = "median_position_m",
          split: str = "testA") -> float | None:
  """Least-squares slope of log error against log N (None: < 2 sizes)."""
  xy = [(n, s[split][key]) for n, s in points.items() if split in s]
  if len(xy) < 2:
    return None
  x, y = np.log([p[0] for p in xy]), np.log([p[1] for p in xy])
  return float(np.polyfit(x, y, 1)[0])


def answer(results: dict) -> str:
  parts = []
  for budget, points in results.items():
    if len(points) < 2:
      continue
    lo, hi = min(points), max(points)
    a, b = points[lo]["testA"], points[hi]["testA"]
    apart = b["median_position_m_max"] < a["median_position_m_min"]
    parts.append(
        f"at the {budget} budget, {lo} to {hi} photos take testA from "
        f"{a['median_position_m']:.2f} m / {a['median_rotation_deg']:.2f} deg "
        f"to {b['median_position_m']:.2f} m / {b['median_rotation_deg']:.2f} "
        f"deg (log-log slope {slope(points):.2f} in position; "
        + ("seed ranges apart)" if apart else "seed ranges overlap)"))
  if not parts:
    return "Fewer than two sizes finished: no answer."
  return "More photos, " + "; ".join(parts) + "."


def figure(results: dict, out: pathlib.Path) -> bool:
  """Error against photos, log-log, position and rotation, per budget."""
  from posejax.eval import report as table  # pylint: disable=g-import-not-at-top
  from posejax.eval import plotting  # pylint: disable=g-import-not-at-top
  plt = plotting.plt  # headless (Agg), as every posejax figure
  if not results:
    return False
  fig, axes = plt.subplots(1, 2, figsize=(10, 4))
  for ax, key, label in ((axes[0], "median_position_m", "median m"),
                         (axes[1], "median_rotation_deg", "median deg")):
    for budget, points in results.items():
      for split, style in (("testA", "o-"), ("testB", "s--")):
        pts = [(n, s[split]) for n, s in points.items()
               if split in s]
        if not pts:
          continue
        y = [p[1][key] for p in pts]
        ax.errorbar([p[0] for p in pts], y,
                    yerr=table.spread([p[1] for p in pts], key), fmt=style, capsize=3,
                    label=f"{split}, {budget} budget")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("synthesized train photos")
    ax.set_ylabel(label)
    ax.legend(fontsize=8)
  fig.suptitle("scaling: median over seeds, min–max bars")
  fig.tight_layout()
  plotting.save(fig, out)
  return True


def report(records, ctx):
  from posejax.eval import report as table  # pylint: disable=g-import-not-at-top
  results = aggregate(records, ctx)
  lines = [answer(results), "",
           f"Seeds {','.join(_opt(ctx, 'seeds'))}; each cell is the median "
           "over the seeds with the (min–max).", "",
           "| budget | photos | steps | testA m | testA ° | testB m | "
           "testB ° |", "|---|---|---|---|---|---|---|"]
  for budget, points in results.items():
    for n, s in points.items():
      cells = []
      for split in ("testA", "testB"):
        e = s.get(split)
        cells += [table.cell(e, "median_position_m", "{:.2f}"),
                  table.cell(e, "median_rotation_deg", "{:.2f}")]
      lines.append(f"| {budget} | {n} | {s['steps']} | " + " | ".join(cells)
                   + " |")
  lines += sweeps.unfinished(records)
  png = pathlib.Path(ctx.results_dir) / f"{NAME}.png"
  if figure(results, png):
    lines += ["", f"![error against photos]({png.name})"]
  from posejax.eval import training_curves  # pylint: disable=g-import-not-at-top
  return "\n".join(lines + training_curves.sweep_curves(
      records, ctx.results_dir, NAME))


def summarize(records, ctx):
  results = aggregate(records, ctx)
  return {"results": {b: {str(n): v for n, v in p.items()}
                      for b, p in results.items()},
          "answer": answer(results)}
