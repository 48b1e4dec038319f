"""What the synthesized photos are worth as the real walk thins out:
PoseNet* against GoogLePose† trained on every k-th real train frame.

    python -m posejax.sweep experiments/sparse_real.py --scene_dir data/stadium \
        --preset demo --workdir_root runs [--set every=1,12] [--set seeds=0,1,2]

Table 2 scores both methods on testA frames that sit between real train
frames (0.44 m apart on the demo stadium), so PoseNet* on the real frames
alone interpolates along the walk, and so does the retrieval baseline that
copies a neighbour's pose. Here
both methods see only frames 0, k, 2k, ... of the real train split
(config.data.real_every = k, capture order); GoogLePose† keeps the same
synthesized photos and its half-real mix, so what changes between k is how
densely the real frames cover testA. The synthesized photos come from the
same dense model (built from all frames), as for a user who reconstructed
a place from one video and labelled only some of its frames; the retrieval
baseline on the thinned frames says how much of testA is still
interpolation. Pick k against testA's own period: prepare holds out every
9th frame, so the train split repeats every 8 frames, and k = 8 keeps the
frame beside each testA frame (on the demo stadium the retrieval baseline
stays at 0.44 m with 23 frames, against 2.43 m at k = 12 with 15, whose
frames are 5.8 m apart). A row is the median over its seeds with the
min–max beside it; the ratio is PoseNet*'s median error over GoogLePose†'s,
per k, so above 1 is GoogLePose† ahead.
"""

from __future__ import annotations

import functools
import pathlib

from posejax import shards
from posejax.eval import sweeps

NAME = "sparse_real"
MODELS = ("posenet_star", "googlepose_dagger")
DEFAULTS = {"every": "1,12"}
_MEASURES = (("position", "median_position_m"),
             ("rotation", "median_rotation_deg"))


def _every(ctx) -> list[int]:
  ks = [int(k) for k in str(ctx.extra.get("every", DEFAULTS["every"]))
        .split(",")]
  if any(k < 1 for k in ks):
    raise sweeps.SweepError(f"--set every={ks}: each k must be >= 1")
  return ks


def _models(ctx) -> list[str]:
  keys = str(ctx.extra.get("models", ",".join(MODELS))).split(",")
  unknown = [k for k in keys if k not in MODELS]
  if unknown:
    raise sweeps.SweepError(f"--set models: unknown {unknown}; use "
                            f"{list(MODELS)}")
  return keys


def _num_real(ctx, k: int) -> int:
  return len(shards.every_kth(shards.ShardedSplit(
      pathlib.Path(ctx.scene_dir) / "shards", "train"), k))


def get_sweep(ctx):
  from posejax.eval import report as table  # pylint: disable=g-import-not-at-top
  return [{"name": f"{key}_every={k}_seed{seed}", "eval": ["testA", "testB"],
           "config": table.config_spec(key, ctx.preset, ctx.scene_dir),
           "overrides": {"data.real_every": k, "seed": seed}}
          for k in _every(ctx) for key in _models(ctx)
          for seed in sweeps.seeds(ctx)]


@functools.lru_cache(maxsize=None)
def _retrieval(scene_dir: str, preset: str, workdir_root: str,
               every: tuple) -> dict:
  """{k: testA summary} of the retrieval baseline on every k-th real frame,
  and "synth": on the synthesized photos (seconds; once per sweep)."""
  from posejax.eval import evaluation  # pylint: disable=g-import-not-at-top
  from posejax.eval import retrieval  # pylint: disable=g-import-not-at-top
  out = {}
  root = pathlib.Path(workdir_root) / NAME
  for k in every:
    predictor = retrieval.Predictor(scene_dir, "real", preset=preset, every=k)
    work = root / f"retrieval_real_every={k}"
    predictor.write_config(work)
    out[k] = evaluation.evaluate(predictor, work, "testA", progress=False)
  predictor = retrieval.Predictor(scene_dir, "synth", preset=preset)
  work = root / "retrieval_synth"
  predictor.write_config(work)
  out["synth"] = evaluation.evaluate(predictor, work, "testA", progress=False)
  return out


def results(records, ctx) -> dict:
  """{k: {"frames": n, model: {split: summary over seeds}, "retrieval_real":
  testA summary, "ratio": {"position", "rotation"}}}, and "retrieval_synth"."""
  from posejax.eval import report as table  # pylint: disable=g-import-not-at-top
  agg = sweeps.over_seeds(records)
  ret = _retrieval(str(ctx.scene_dir), ctx.preset, str(ctx.workdir_root),
                   tuple(_every(ctx)))
  out = {}
  for k in sorted(_every(ctx)):
    row = {"frames": _num_real(ctx, k), "retrieval_real": ret[k]}
    for key in _models(ctx):
      if f"{key}_every={k}" in agg:
        row[key] = agg[f"{key}_every={k}"]
    a, b = (row.get(m, {}).get("testA") for m in MODELS)
    if a and b:
      row["ratio"] = {m: a[key] / b[key] for m, key in _MEASURES}
      row["ratio"].update({f"{m}_apart": table.ranges_apart(a, b, key)
                           for m, key in _MEASURES})
    out[k] = row
  return {"every": out, "retrieval_synth": ret["synth"]}


def answer(res: dict) -> str:
  rows = {k: r for k, r in res["every"].items() if "ratio" in r}
  if not rows:
    return "PoseNet* and GoogLePose† did not both finish at any k: no answer."
  parts = []
  for k, r in rows.items():
    q = r["ratio"]
    apart = [m for m in ("position", "rotation") if q[f"{m}_apart"]]
    parts.append(
        f"with {r['frames']} real frames (every {k}) PoseNet*'s median "
        f"error is {q['position']:.2f}x GoogLePose†'s in position and "
        f"{q['rotation']:.2f}x in rotation ("
        + (f"seed ranges apart in {' and '.join(apart)})" if apart
           else "seed ranges overlap)"))
  return ("On testA, " + "; ".join(parts)
          + ". Above 1, GoogLePose† is ahead; the paper's claim is 2x / 3x.")


def figure(res: dict, out: pathlib.Path) -> bool:
  """testA error against the real frames kept, log x, per method."""
  from posejax.eval import plotting  # pylint: disable=g-import-not-at-top
  from posejax.eval import report as table  # pylint: disable=g-import-not-at-top
  plt = plotting.plt
  rows = res["every"]
  if not any(m in r for r in rows.values() for m in MODELS):
    return False
  fig, axes = plt.subplots(1, 2, figsize=(10, 4))
  for ax, key, label in ((axes[0], "median_position_m", "testA median m"),
                         (axes[1], "median_rotation_deg", "testA median deg")):
    for m, style in zip(MODELS, ("o-", "s-")):
      pts = sorted((r["frames"], r[m]["testA"]) for r in rows.values()
                   if "testA" in r.get(m, {}))
      if not pts:
        continue
      y = [s[key] for _, s in pts]
      ax.errorbar([n for n, _ in pts], y,
                  yerr=table.spread([s for _, s in pts], key), fmt=style, capsize=3,
                  label=table.label(m))
    ret = sorted((r["frames"], r["retrieval_real"][key])
                 for r in rows.values())
    ax.plot([n for n, _ in ret], [v for _, v in ret], "k:",
            label="retrieval, real frames kept")
    ax.axhline(res["retrieval_synth"][key], color="grey", ls="--",
               label="retrieval, synthesized photos")
    ax.set_xscale("log")
    ax.set_xlabel("real train frames kept")
    ax.set_ylabel(label)
    ax.legend(fontsize=8)
  fig.suptitle("sparse real frames: median over seeds, min–max bars")
  fig.tight_layout()
  plotting.save(fig, out)
  return True


def report(records, ctx):
  from posejax.eval import report as table  # pylint: disable=g-import-not-at-top
  res = results(records, ctx)
  lines = [answer(res), "",
           f"Seeds {','.join(map(str, sweeps.seeds(ctx)))}; each cell is the "
           "median over the seeds with the (min–max); retrieval has no "
           "seeds. Ratio: PoseNet*'s median over GoogLePose†'s.", "",
           "| real frames (every k) | method | testA m | testA ° | testB m | "
           "testB ° |", "|---|---|---|---|---|---|"]
  for k, r in res["every"].items():
    head = f"{r['frames']} (every {k})"
    for m in _models(ctx):
      cells = []
      for split in ("testA", "testB"):
        e = r.get(m, {}).get(split)
        cells += [table.cell(e, "median_position_m", "{:.2f}"),
                  table.cell(e, "median_rotation_deg", "{:.2f}")]
      lines.append(f"| {head} | {table.label(m)} | " + " | ".join(cells)
                   + " |")
    ret = r["retrieval_real"]
    lines.append(f"| {head} | Retrieval, real frames kept | "
                 f"{ret['median_position_m']:.2f} | "
                 f"{ret['median_rotation_deg']:.2f} | – | – |")
    if "ratio" in r:
      lines.append(f"| {head} | **ratio** | **{r['ratio']['position']:.2f}x**"
                   f" | **{r['ratio']['rotation']:.2f}x** | | |")
  syn = res["retrieval_synth"]
  lines.append(f"| – | Retrieval, synthesized photos | "
               f"{syn['median_position_m']:.2f} | "
               f"{syn['median_rotation_deg']:.2f} | – | – |")
  lines += sweeps.unfinished(records)
  png = pathlib.Path(ctx.results_dir) / f"{NAME}.png"
  if figure(res, png):
    lines += ["", f"![testA error against real frames kept]({png.name})"]
  from posejax.eval import training_curves  # pylint: disable=g-import-not-at-top
  return "\n".join(lines + training_curves.sweep_curves(
      records, ctx.results_dir, NAME))


def summarize(records, ctx):
  res = results(records, ctx)
  return {"results": {"every": {str(k): v for k, v in res["every"].items()},
                      "retrieval_synth": res["retrieval_synth"]},
          "answer": answer(res)}
