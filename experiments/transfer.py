"""Transfer between scenes: courtyard from a stadium-trained GoogLePose vs
from scratch, as training steps to reach a given testA error, over seeds.

    python -m posejax.sweep experiments/transfer.py --scene_dir data/stadium \
        --preset demo --workdir_root runs [--set target=data/courtyard] \
        [--set source=runs/table2/googlepose_seed0] [--set seeds=0,1,2]

The target scene (default: a `courtyard` directory beside the stadium one)
is prepared and synthesized here when missing. The source model is the
stadium GoogLePose of experiments/table2.py, seed 0 (trained here first
when its workdir has no finished run); its variables are exported to an npz
that the trainer's `init_from` loads, every layer included (the courtyard
run fine-tunes all of it, as the paper's transfer does). Every courtyard
run logs its testA median per evaluation step in metrics.jsonl. The error
levels are x2, x1.5 and x1.1 the from-scratch runs' final median position
(the median over seeds); per arm, the table gives the first step at which
each seed's testA median position is at or below a level, as the median
over seeds with the min–max.
"""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import numpy as np

from posejax.eval import runner
from posejax.eval import sweeps

NAME = "transfer"
LEVELS = (2.0, 1.5, 1.1)
ARMS = ("from_scratch", "from_stadium")
KEY = "testA/median_position_m"


def _ensure_scene(target: pathlib.Path, preset: str):
  if not (target / "shards" / "manifest.json").exists():
    subprocess.run([sys.executable, "-m", "posejax.prepare", "--scene",
                    "courtyard", "--preset", preset, "--out", str(target)],
                   check=True)
  if not (target / "synth" / preset / "manifest.json").exists():
    subprocess.run([sys.executable, "-m", "posejax.synthesize", "--scene_dir",
                    str(target), "--preset", preset], check=True)


def get_sweep(ctx):
  from posejax.eval import report as table  # pylint: disable=g-import-not-at-top
  stadium = pathlib.Path(ctx.scene_dir)
  target = pathlib.Path(ctx.extra.get("target", stadium.parent / "courtyard"))
  _ensure_scene(target, ctx.preset)
  source = pathlib.Path(ctx.extra.get(
      "source", pathlib.Path(ctx.workdir_root) / "table2" / "googlepose_seed0"))
  if not (source / "sweep.json").exists():
    point = {"name": source.name, "overrides": {}, "eval": ["testA"],
             "config": table.config_spec("googlepose", ctx.preset, stadium)}
    rec = runner.run_point(point, source.parent, "posejax.train",
                           "posejax.evaluate", show_output=True)
    if rec["status"] != "ok":
      raise sweeps.SweepError(f"{source}: training the stadium source model "
                              f"failed ({rec['status']})")
  init = export_init(source, pathlib.Path(ctx.workdir_root) / NAME /
                     "stadium_init.npz")
  spec = table.config_spec("googlepose", ctx.preset, target)
  init_of = {"from_scratch": {}, "from_stadium": {"init_from": str(init)}}
  # Seed by seed, both arms: a sweep stopped early leaves matched pairs.
  return [{"name": f"{arm}_seed{seed}", "config": spec, "eval": ["testA"],
           "overrides": {**init_of[arm], "seed": seed}}
          for seed in sweeps.seeds(ctx) for arm in ARMS]


def export_init(workdir: pathlib.Path, out: pathlib.Path) -> pathlib.Path:
  """A trained run's variables as the npz that the trainer's init_from takes
  (posejax.models.convert_torch.load_into: '/'-joined variable paths)."""
  if out.exists():
    return out
  import jax  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  from posejax.models import convert_torch  # pylint: disable=g-import-not-at-top
  from posejax.training import inference  # pylint: disable=g-import-not-at-top
  variables = inference.load(workdir).variables
  flat = jax.tree_util.tree_flatten_with_path(variables)[0]
  arrays = {"/".join(str(getattr(k, "key", k)) for k in path): np.asarray(x)
            for path, x in flat}
  convert_torch.save_npz(arrays, out)
  return out


def steps_to_reach(log: list[dict], level: float):
  """First step whose logged testA median position is <= level (None:
  never)."""
  return next((r["step"] for r in log if KEY in r and r[KEY] <= level), None)


def _logs(records) -> dict:
  """{run name: its metrics.jsonl rows} for every finished run."""
  out = {}
  for r in records:
    path = pathlib.Path(r["workdir"]) / "metrics.jsonl"
    if r["status"] == "ok" and path.exists():
      out[r["name"]] = [json.loads(l) for l in path.read_text().splitlines()
                        if l.strip()]
  return out


def _final(records, arm) -> list[float]:
  return [r["eval"]["testA"]["median_position_m"] for r in records
          if sweeps.point_of(r["name"]) == arm and r["status"] == "ok"
          and "testA" in r["eval"]]


def levels(records) -> list[tuple[float, float]]:
  """(factor, metres) per level, from the from-scratch final median."""
  finals = _final(records, "from_scratch")
  if not finals:
    return []
  return [(f, f * float(np.median(finals))) for f in LEVELS]


def results(records) -> dict:
  """{arm: {final testA position/rotation over seeds, steps per level}}."""
  logs = _logs(records)
  out = {}
  for arm in ARMS:
    runs = [r for r in records if sweeps.point_of(r["name"]) == arm
            and r["status"] == "ok" and "testA" in r["eval"]]
    if not runs:
      continue
    row = {"seeds": len(runs)}
    for key in ("median_position_m", "median_rotation_deg"):
      v = [r["eval"]["testA"][key] for r in runs]
      row[key] = [float(np.median(v)), float(min(v)), float(max(v))]
    row["steps_to"] = {}
    for f, m in levels(records):
      steps = [steps_to_reach(logs.get(r["name"], []), m) for r in runs]
      reached = [s for s in steps if s is not None]
      row["steps_to"][f"x{f:g}"] = {
          "metres": m, "per_seed": steps,
          # A seed that never reached it counts as beyond every step, so
          # the median is taken only when most seeds reached the level.
          "median": (float(np.median(steps)) if len(reached) == len(steps)
                     else None),
          "min": min(reached) if reached else None,
          "max": max(reached) if len(reached) == len(steps) else None}
    out[arm] = row
  return out


def _steps_cell(s) -> str:
  if s["min"] is None:
    return "not reached"
  if s["median"] is None:
    got = sum(x is not None for x in s["per_seed"])
    return f"{got} of {len(s['per_seed'])} seeds (first at {s['min']})"
  return f"{s['median']:g} ({s['min']}–{s['max']})"


def answer(res: dict) -> str:
  if not all(a in res for a in ARMS):
    return "One arm did not finish: no answer."
  parts = []
  for level, s in res["from_stadium"]["steps_to"].items():
    t = res["from_scratch"]["steps_to"][level]
    parts.append(f"{level[1:]}x in {_steps_cell(s)} steps against "
                 f"{_steps_cell(t)} from scratch")
  return ("Started from the stadium model, the courtyard reaches the "
          "from-scratch final testA position error times " + ", ".join(parts)
          + " (median over seeds, min–max steps).")


def figure(records, out: pathlib.Path) -> bool:
  """testA median position against steps, one line per run."""
  from posejax.eval import plotting  # pylint: disable=g-import-not-at-top
  plt = plotting.plt  # headless (Agg), as every posejax figure
  logs = _logs(records)
  if not logs:
    return False
  fig, ax = plt.subplots(figsize=(7, 4.5))
  colours = {"from_scratch": "tab:blue", "from_stadium": "tab:orange"}
  for name, log in sorted(logs.items()):
    pts = [(r["step"], r[KEY]) for r in log if KEY in r]
    if pts:
      arm = sweeps.point_of(name)
      ax.plot(*zip(*pts), "o-", ms=3, color=colours.get(arm, "gray"),
              label=arm.replace("_", " ") if name.endswith("seed0") else None)
  for f, m in levels(records):
    ax.axhline(m, color="gray", ls=":", lw=1)
    ax.text(ax.get_xlim()[1], m, f" x{f:g}", va="center", fontsize=8)
  ax.set_yscale("log")
  ax.set_xlabel("training step")
  ax.set_ylabel("courtyard testA median position (m)")
  ax.legend(fontsize=8)
  ax.set_title("transfer: every seed, levels from the from-scratch final")
  fig.tight_layout()
  plotting.save(fig, out)
  return True


def report(records, ctx):
  res = results(records)
  lv = levels(records)
  lines = [answer(res), "",
           f"Seeds {','.join(map(str, sweeps.seeds(ctx)))}; final testA median "
           "over seeds (min–max); steps to reach each level, median over "
           "seeds (min–max).", "",
           "| run | final testA m | final testA ° | " +
           " | ".join(f"steps to ≤ {m:.2f} m (x{f:g})" for f, m in lv) +
           " |", "|---|---|---|" + "---|" * len(lv)]
  for arm, row in res.items():
    pos, rot = row["median_position_m"], row["median_rotation_deg"]
    cells = [f"{pos[0]:.2f} ({pos[1]:.2f}–{pos[2]:.2f})",
             f"{rot[0]:.2f} ({rot[1]:.2f}–{rot[2]:.2f})"]
    cells += [_steps_cell(row["steps_to"][f"x{f:g}"]) for f, _ in lv]
    lines.append(f"| {arm} | " + " | ".join(cells) + " |")
  lines += sweeps.unfinished(records)
  if not any(KEY in x for log in _logs(records).values() for x in log):
    lines += ["", "(metrics.jsonl has no testA/median_position_m: the "
              "trainer did not evaluate during training)"]
  png = pathlib.Path(ctx.results_dir) / f"{NAME}.png"
  if figure(records, png):
    lines += ["", f"![testA error against steps]({png.name})"]
  return "\n".join(lines)


def summarize(records, ctx):
  del ctx
  res = results(records)
  return {"levels_m": [m for _, m in levels(records)], "results": res,
          "answer": answer(res)}
