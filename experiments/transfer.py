"""Transfer between scenes: courtyard from a stadium-trained GoogLePose vs
from scratch, as epochs to reach a given testA error.

    python -m posejax.sweep experiments/transfer.py --scene_dir data/stadium \
        --preset demo --workdir_root runs [--set target=data/courtyard] \
        [--set source=runs/table2/googlepose]

The target scene (default: a `courtyard` directory beside the stadium one)
is prepared and synthesized here when missing. The source model is the
stadium GoogLePose of experiments/table2.py (trained here first when its
workdir has no checkpoint); its variables are exported to an npz that the
trainer's `init_from` loads, every layer included (the courtyard run
fine-tunes all of it, as the paper's transfer does). Both courtyard runs log testA medians per
evaluation step in metrics.jsonl; the table gives, for error levels set by
the from-scratch run's final median (x2, x1.5, x1.1), the first epoch at
which each run's testA median position is at or below it.
"""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

NAME = "transfer"
LEVELS = (2.0, 1.5, 1.1)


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
  from posejax import sweep  # pylint: disable=g-import-not-at-top
  stadium = pathlib.Path(ctx.scene_dir)
  target = pathlib.Path(ctx.extra.get("target", stadium.parent / "courtyard"))
  _ensure_scene(target, ctx.preset)
  source = pathlib.Path(ctx.extra.get(
      "source", pathlib.Path(ctx.workdir_root) / "table2" / "googlepose"))
  if not (source / "sweep.json").exists():
    point = {"name": source.name, "overrides": {}, "eval": ["testA"],
             "config": table.config_spec("googlepose", ctx.preset, stadium)}
    rec = sweep.run_point(point, source.parent, "posejax.train",
                          "posejax.evaluate", show_output=True)
    if rec["status"] != "ok":
      raise sweep.SweepError(f"{source}: training the stadium source model "
                             f"failed ({rec['status']})")
  init = export_init(source, pathlib.Path(ctx.workdir_root) / NAME /
                     "stadium_init.npz")
  spec = table.config_spec("googlepose", ctx.preset, target)
  return [{"name": "from_scratch", "config": spec, "eval": ["testA"]},
          {"name": "from_stadium", "config": spec, "eval": ["testA"],
           "overrides": {"init_from": str(init)}}]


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
  out.parent.mkdir(parents=True, exist_ok=True)
  convert_torch.save_npz(arrays, out)
  return out


def epochs_to_reach(records, level: float, key="testA/median_position_m"):
  """First epoch whose logged testA median is <= level (None: never)."""
  per_step = None  # epochs per step, from any record that logs both
  for r in records:
    if "train/epoch" in r and r.get("step"):
      per_step = r["train/epoch"] / r["step"]
  for r in records:
    if key in r and r[key] <= level:
      epoch = r.get("train/epoch")
      if epoch is None and per_step is not None:
        epoch = r["step"] * per_step
      return round(epoch, 2) if epoch is not None else f"step {r['step']}"
  return None


def _curves(records):
  out = {}
  for r in records:
    path = pathlib.Path(r["workdir"]) / "metrics.jsonl"
    if path.exists():
      out[r["name"]] = [json.loads(l) for l in path.read_text().splitlines()
                        if l.strip()]
  return out


def _levels(records):
  scratch = next((r for r in records if r["name"] == "from_scratch"), None)
  if not scratch or "testA" not in scratch["eval"]:
    return []
  final = scratch["eval"]["testA"]["median_position_m"]
  return [(f, f * final) for f in LEVELS]


def report(records, ctx):
  curves = _curves(records)
  levels = _levels(records)
  lines = ["| run | final testA median m / ° | " +
           " | ".join(f"epochs to ≤ {m:.2f} m (x{f:g})" for f, m in levels) +
           " |", "|---|---|" + "---|" * len(levels)]
  for r in records:
    e = r["eval"].get("testA")
    final = (f"{e['median_position_m']:.2f} / {e['median_rotation_deg']:.2f}"
             if e else f"({r['status']})")
    cells = [str(epochs_to_reach(curves.get(r["name"], []), m) or "not reached")
             for _, m in levels]
    lines.append(f"| {r['name']} | {final} | " + " | ".join(cells) + " |")
  if not any("testA/median_position_m" in x for c in curves.values()
             for x in c):
    lines += ["", "(metrics.jsonl has no testA/median_position_m: the "
              "trainer did not evaluate during training)"]
  return "\n".join(lines)


def summarize(records, ctx):
  curves = _curves(records)
  return {"levels_m": [m for _, m in _levels(records)],
          "epochs_to_reach": {
              name: [epochs_to_reach(c, m) for _, m in _levels(records)]
              for name, c in curves.items()}}
