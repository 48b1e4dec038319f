"""What the loss weight w buys: the paper's Euler loss at each w on the
angles, the learned balance (Kendall 2017), and PoseNet's beta, over seeds.

    python -m posejax.sweep experiments/w_ablation.py --scene_dir data/stadium \
        --preset demo --workdir_root runs [--set seeds=0,1,2] \
        [--set w=0.1,0.3,1,3,10,30] [--set beta=50,150,500,1500,5000,15000] \
        [--set arms=euler,learned,posenet] [--set model=googlepose_dagger]

The units set where the optimum lies, so they are fixed here: the paper's
loss, Caffe's sum of squares over [x, y, z, pitch, yaw, roll] in metres and
degrees (loss.units=raw, loss.rotation=euler), with w = (1, 1, 1, w, w, w).
At w = 1 a degree weighs as much as a metre. "learned" trains the two
groups' log-variances s beside the model (e^-s L + s, same units).
PoseNet's loss is ||x̂ − x|| + beta ||q̂ − q|| in metres and unit
quaternions: a degree of rotation moves q by about 0.0087, so beta = 500
weighs a degree like 4.4 m. Its grid is 500 times w's. Every other setting
is the model's demo recipe (GroupNorm, Adam with warm-up and cosine).

A point is the median over its seeds with the min–max beside it. The
answer compares the best w with the worst; the difference counts only
where their seed ranges do not overlap.
"""

import pathlib

from posejax.eval import sweeps

NAME = "w_ablation"
DEFAULTS = {"seeds": "0,1,2", "w": "0.1,0.3,1,3,10,30",
            "beta": "50,150,500,1500,5000,15000",
            "arms": "euler,learned,posenet", "model": "googlepose_dagger"}
# The paper's loss, which has no unitless rotation part to anchor.
EULER = {"loss.units": "raw", "loss.rotation": "euler",
         "model.rotation_anchors": 0}


def _opt(ctx, key):
  return str(ctx.extra.get(key, DEFAULTS[key]))


def _floats(ctx, key):
  return [float(v) for v in _opt(ctx, key).split(",")]


def arms(ctx) -> list[tuple[str, float | None, dict]]:
  """(arm, its value or None, overrides) per point, seeds apart."""
  out = []
  chosen = _opt(ctx, "arms").split(",")
  unknown = set(chosen) - {"euler", "learned", "posenet"}
  if unknown:
    raise sweeps.SweepError(f"--set arms: {sorted(unknown)} not known; use "
                            "euler, learned, posenet")
  if "euler" in chosen:
    out += [("euler", w, {**EULER, "loss.w": (1.0, 1.0, 1.0, w, w, w)})
            for w in _floats(ctx, "w")]
  if "learned" in chosen:
    out.append(("learned", None, {**EULER, "loss.learn_weights": True}))
  if "posenet" in chosen:
    out += [("posenet", b, {"loss.name": "posenet", "loss.beta": b})
            for b in _floats(ctx, "beta")]
  return out


def _point_key(arm, value):
  return arm if value is None else f"{arm}={value:g}"


def get_sweep(ctx):
  from posejax.eval import report as table  # pylint: disable=g-import-not-at-top
  spec = table.config_spec(_opt(ctx, "model"), ctx.preset, ctx.scene_dir)
  return [{"name": f"{_point_key(arm, v)}_seed{seed}", "config": spec,
           "eval": ["testA", "testB"],
           "overrides": {**overrides, "seed": int(seed)}}
          for arm, v, overrides in arms(ctx)
          for seed in _opt(ctx, "seeds").split(",")]


def _aggregate(records, ctx) -> dict:
  agg = sweeps.over_seeds(records)
  return {_point_key(a, v): agg[_point_key(a, v)] for a, v, _ in arms(ctx)
          if _point_key(a, v) in agg}


def answer(results: dict, arm: str = "euler") -> str:
  """One sentence per measure: best and worst w on testA, and whether the
  difference is larger than the seeds' spread."""
  rows = {k: v["testA"] for k, v in results.items()
          if k.startswith(arm + "=") and "testA" in v}
  if len(rows) < 2:
    return f"Fewer than two {arm} points finished: no answer."
  out = []
  for key, what, unit in (("median_position_m", "position", "m"),
                          ("median_rotation_deg", "rotation", "deg")):
    best = min(rows, key=lambda k: rows[k][key])
    worst = max(rows, key=lambda k: rows[k][key])
    b, w = rows[best], rows[worst]
    beyond = b[key + "_max"] < w[key + "_min"]
    out.append(
        f"In {what} the best is {best} ({b[key]:.3g} {unit}), the worst "
        f"{worst} ({w[key]:.3g} {unit}), {w[key] / b[key]:.2f}x; "
        + ("their seed ranges do not overlap, so w matters here."
           if beyond else "their seed ranges overlap, so the difference "
           "is within the seeds' spread."))
  return " ".join(out)


def figure(results: dict, out: pathlib.Path) -> bool:
  """Error against w (log x), position and rotation on two axes, the
  PoseNet arm at beta / 500 and the learned balance as lines."""
  from posejax.eval import report as table  # pylint: disable=g-import-not-at-top
  from posejax.eval import plotting  # pylint: disable=g-import-not-at-top
  plt = plotting.plt  # headless (Agg), as every posejax figure
  fig, axes = plt.subplots(1, 2, figsize=(10, 4))
  drawn = False
  for ax, key, label in ((axes[0], "median_position_m", "testA median m"),
                         (axes[1], "median_rotation_deg",
                          "testA median deg")):
    for arm, scale, style in (("euler", 1.0, "o-"), ("posenet", 500.0, "s--")):
      pts = sorted((float(k.split("=", 1)[1]) / scale, v["testA"])
                   for k, v in results.items()
                   if k.startswith(arm + "=") and "testA" in v)
      if not pts:
        continue
      x = [p[0] for p in pts]
      y = [p[1][key] for p in pts]
      ax.errorbar(x, y, yerr=table.spread([p[1] for p in pts], key), fmt=style, capsize=3,
                  label="Euler loss, w" if arm == "euler"
                  else "PoseNet loss, beta / 500")
      drawn = True
    if "learned" in results and "testA" in results["learned"]:
      ax.axhline(results["learned"]["testA"][key], color="gray", ls=":",
                 label="learned balance")
    ax.set_xscale("log")
    ax.set_xlabel("w on the angles (metres and degrees)")
    ax.set_ylabel(label)
    ax.legend(fontsize=8)
  if drawn:
    fig.suptitle("w ablation: median over seeds, min–max bars")
    fig.tight_layout()
    plotting.save(fig, out)
  else:
    plt.close(fig)
  return drawn


def report(records, ctx):
  from posejax.eval import report as table  # pylint: disable=g-import-not-at-top
  results = _aggregate(records, ctx)
  lines = [answer(results), "",
           f"Seeds {_opt(ctx, 'seeds')}; each cell is the median over the "
           "seeds with the (min–max). Units: metres and degrees "
           "(loss.units=raw, Euler angles); PoseNet in metres and unit "
           "quaternions.", "",
           "| point | testA m | testA deg | testB m | testB deg |",
           "|---|---|---|---|---|"]
  for key, splits in results.items():
    cells = []
    for split in ("testA", "testB"):
      s = splits.get(split)
      cells += [table.cell(s, "median_position_m", "{:.3f}"),
                table.cell(s, "median_rotation_deg", "{:.2f}")]
    lines.append(f"| {key} | " + " | ".join(cells) + " |")
  lines += sweeps.unfinished(records)
  png = pathlib.Path(ctx.results_dir) / f"{NAME}.png"
  if figure(results, png):
    lines += ["", f"![error against w]({png.name})"]
  return "\n".join(lines)


def summarize(records, ctx):
  results = _aggregate(records, ctx)
  return {"results": results, "answer": answer(results)}
