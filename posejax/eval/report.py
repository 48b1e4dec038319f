"""The paper's Table 2 as markdown, and the runs behind it.

`MODELS` is the one place that says how each Table-2 row is trained (the
config file and its args); posejax.demo and experiments/table2.py both use
it, so the main job and the experiment cannot drift apart.
"""

from __future__ import annotations

import os
import pathlib
import platform

def machine_description() -> str:
  """The CPU a number was measured on, e.g. 'Intel(R) Xeon(R) ... (2 cores)'."""
  try:
    with open("/proc/cpuinfo") as f:
      for line in f:
        if line.startswith("model name"):
          return f"{line.split(':', 1)[1].strip()} ({os.cpu_count()} cores)"
  except OSError:
    pass
  return f"{platform.processor() or platform.machine()} ({os.cpu_count()} cores)"


# Row key -> (label, config file, extra config args).
MODELS = {
    "posenet_star": ("PoseNet*", "configs/posenet.py", ""),
    "posenet_star_gn": ("PoseNet* (GroupNorm, cosine)", "configs/posenet.py",
                        "norm=group"),
    "caffepose": ("CaffePose", "configs/caffepose.py", ""),
    "vggpose": ("VGGPose", "configs/vggpose.py", ""),
    "googlepose": ("GoogLePose", "configs/googlepose.py", ""),
    "googlepose_dagger": ("GoogLePose†", "configs/googlepose.py",
                          "real_fraction=0.5"),
    # EfficientNet-Lite0 from its ImageNet weights (the paper fine-tunes
    # pretrained nets), on synthesized and real photos as GoogLePose†.
    "effpose_dagger": ("EffPose† (ImageNet)", "configs/effpose.py",
                       "real_fraction=0.5"),
}

# The baselines that learn nothing (posejax.eval.retrieval): row key -> (label,
# database). Their rows sit under the trained ones in every Table 2.
RETRIEVAL = {
    "retrieval_real": ("Retrieval (real train frames)", "real"),
    "retrieval_synth": ("Retrieval (synthesized photos)", "synth"),
}


def label(key: str) -> str:
  return (MODELS.get(key) or RETRIEVAL[key])[0]


# A split key "testC+refine" is testC scored with render and refine
# (posejax.eval.refine; posejax.sweep runs `evaluate --refine` for it). Table
# 2 shows those under their own row, "<method> + refine".
REFINED = "+refine"
REFINE_LABEL = " + render-and-refine"


def refined_splits(splits) -> list[str]:
  """The +refine keys of the real test sets among `splits` (testB is the
  dense model's own renders: refining against it measures nothing)."""
  return [f"{s}{REFINED}" for s in splits if s in ("testA", "testC")]


def score_retrieval(scene_dir, preset: str, out_root, synth_name: str = "",
                    splits=("testA", "testB")) -> dict:
  """Scores both retrieval baselines; {row key: {split: summary}}.

  Written as `<out_root>/<row key>/eval/<split>.json` like a trained run,
  so maps and CDFs draw them alike. Cheap (seconds): no training; a
  `+refine` split renders and refines each answer (posejax.eval.refine).
  """
  from posejax.eval import evaluation  # pylint: disable=g-import-not-at-top
  from posejax.eval import refine  # pylint: disable=g-import-not-at-top
  from posejax.eval import retrieval  # pylint: disable=g-import-not-at-top
  out = {}
  for key, (_, database) in RETRIEVAL.items():
    predictor = retrieval.Predictor(scene_dir, database, synth_name, preset)
    workdir = pathlib.Path(out_root) / key
    predictor.write_config(workdir)
    out[key] = {split: evaluation.evaluate(predictor, workdir, split,
                                           progress=False)
                for split in splits if not split.endswith(REFINED)}
    refined = [s[:-len(REFINED)] for s in splits if s.endswith(REFINED)]
    if refined:
      refiner = refine.Refiner(predictor)
      try:
        for split in refined:
          out[key][split + REFINED] = evaluation.evaluate(
              refiner, workdir, split, progress=False)
      finally:
        refiner.close()
  return out


def ranges_apart(a: dict, b: dict, key: str) -> bool:
  """Whether two aggregate_seeds summaries' min–max ranges of `key` (a
  median over seeds) do not overlap, either way round."""
  return a[key + "_max"] < b[key + "_min"] or b[key + "_max"] < a[key + "_min"]


def spread(summaries, key: str) -> list[list[float]]:
  """matplotlib's yerr for medians over seeds: [below, above] each median,
  to its seeds' min and max (0 for a summary that is None)."""
  return [[s[key] - s[key + "_min"] if s else 0.0 for s in summaries],
          [s[key + "_max"] - s[key] if s else 0.0 for s in summaries]]


def aggregate_seeds(per_seed: dict) -> dict:
  """{row key: [{split: summary} per seed]} -> {row key: {split: summary}}.

  Each summary number becomes its median over the seeds (the "median
  seed" of each metric); "seeds", and "<key>_min" / "<key>_max" for the
  two medians, give the spread.
  """
  import numpy as np  # pylint: disable=g-import-not-at-top
  out = {}
  for key, runs in per_seed.items():
    runs = [r for r in runs if r]
    if not runs:
      continue
    out[key] = {}
    for split in runs[0]:
      ss = [r[split] for r in runs if split in r]
      agg = {k: float(np.median([x[k] for x in ss])) for k in ss[0]
             if isinstance(ss[0][k], (int, float)) and
             not isinstance(ss[0][k], bool) and all(k in x for x in ss)}
      for k in ("median_position_m", "median_rotation_deg"):
        agg[f"{k}_min"] = float(min(x[k] for x in ss))
        agg[f"{k}_max"] = float(max(x[k] for x in ss))
      agg["seeds"] = len(ss)
      out[key][split] = agg
  return out


# Median errors (m, deg) of the paper's own Table 2 (school
# stadium); only these are known here, so other cells stay empty.
PAPER = {
    ("posenet_star", "testA"): (3.03, 8.15),
    ("googlepose_dagger", "testA"): (1.01, 0.98),
    ("googlepose", "testB"): (0.91, 0.39),
}

SPLITS = (("testA", "testsetA (real frames)"),
          ("testB", "testsetB (synthesized)"),
          ("testC", "testsetC (real, off the path)"))


def scene_splits(scene_dir) -> list[str]:
  """The test sets a scene has: testA and testB, and testC where prepare
  made one (built-in places: posejax.scene.procedural.queries)."""
  import json  # pylint: disable=g-import-not-at-top
  split = pathlib.Path(scene_dir) / "split.json"
  has_c = split.exists() and "testC" in json.loads(split.read_text())
  return ["testA", "testB"] + (["testC"] if has_c else [])


def config_spec(key: str, preset: str, scene_dir) -> str:
  """`configs/<m>.py:preset=..,scene_dir=..[,..]` for a Table-2 row."""
  _, path, extra = MODELS[key]
  args = [f"preset={preset}", f"scene_dir={scene_dir}"]
  if extra:
    args.append(extra)
  return f"{path}:{','.join(args)}"


def cell(summary, key, fmt):
  """summary[key] formatted, with (min–max) when it is a median over seeds."""
  if not summary or key not in summary:
    return "–"
  text = fmt.format(summary[key])
  if summary.get("seeds", 1) > 1 and f"{key}_min" in summary:
    text += (f" ({fmt.format(summary[key + '_min'])}–"
             f"{fmt.format(summary[key + '_max'])})")
  return text


def pose_cell(summary) -> str:
  """"median m / median °" of a summary, each with its (min–max) over
  seeds where it has one; "–" parts where it is missing."""
  return (f"{cell(summary, 'median_position_m', '{:.2f}')} / "
          f"{cell(summary, 'median_rotation_deg', '{:.2f}')}")


def table2_markdown(results: dict, paper: bool = True, units: str = "m"
                    ) -> str:
  """{row key: {split: evaluate summary}} -> the Table-2 layout.

  Median position (m) / median rotation (deg) per test set, plus the
  recall at 0.5 m / 5 deg; the paper's medians beside where known. Rows
  aggregated over seeds (aggregate_seeds) show the median and, in
  brackets, the min–max over the seeds.
  """
  splits = [(k, l) for k, l in SPLITS if k != "testC" or any(
      "testC" in r for r in results.values())]
  head = ["method"]
  for _, split_label in splits:
    head += [f"{split_label} median {units}", "median °",
             "0.5m/5°" if units == "m" else "0.5/5°"]
  if paper:
    head += ["paper A (m, °)", "paper B (m, °)"]
  lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
  rows = [(k, "") for k in list(MODELS) + list(RETRIEVAL) if k in results]
  rows += [(k, REFINED) for k, _ in rows
           if any(s.endswith(REFINED) for s in results[k])]
  for key, suffix in rows:
    cells = [label(key) + (REFINE_LABEL if suffix else "")]
    for split, _ in splits:
      s = results[key].get(split + suffix)
      cells += [cell(s, "median_position_m", "{:.2f}"),
                cell(s, "median_rotation_deg", "{:.2f}"),
                cell(s, "recall_0.5m_5deg", "{:.0%}")]
    if paper:
      for split in ("testA", "testB"):
        p = None if suffix else PAPER.get((key, split))
        cells.append(f"{p[0]:.2f} m, {p[1]:.2f}°" if p else "–")
    lines.append("| " + " | ".join(cells) + " |")
  return "\n".join(lines)


BASELINES = ("posenet_star", "posenet_star_gn")


def must_show(results: dict, split: str = "testA"
              ) -> tuple[bool | None, str]:
  """The paper's claim: GoogLePose† beats PoseNet* by 2x / 3x (on testA;
  the paper measured 3.0x / 8.3x), against the stronger of the PoseNet*
  rows present in each measure."""
  base = [results[k][split] for k in BASELINES
          if split in results.get(k, {})]
  if split not in results.get("googlepose_dagger", {}) or not base:
    return None, f"GoogLePose† vs PoseNet* on {split}: not both evaluated"
  a = results["googlepose_dagger"][split]
  split = split.replace(REFINED, REFINE_LABEL.replace(" + ", ", with "))
  pos = (min(b["median_position_m"] for b in base) /
         max(a["median_position_m"], 1e-9))
  rot = (min(b["median_rotation_deg"] for b in base) /
         max(a["median_rotation_deg"], 1e-9))
  ok = pos >= 2.0 and rot >= 3.0
  return ok, (f"GoogLePose† vs PoseNet* on {split}, the best PoseNet*'s "
              f"median error over GoogLePose†'s: position {pos:.2f}x (goal "
              f">= 2x), rotation {rot:.2f}x (goal >= 3x): "
              f"{'met' if ok else 'NOT met'} (the paper, on its testA: 3.0x "
              "and 8.3x)")


def beats_retrieval(results: dict, split: str) -> str:
  """Which learned rows beat both retrieval rows on `split` in median
  position and rotation: a model that does not has not learned the place.
  A "+refine" split compares refined rows with refined retrieval."""
  floor = [results[k][split] for k in RETRIEVAL if split in results.get(k, {})]
  name = split.replace(REFINED, ", each answer refined,")
  if not floor:
    return f"Retrieval on {name}: not evaluated."
  best_p = min(f["median_position_m"] for f in floor)
  best_r = min(f["median_rotation_deg"] for f in floor)
  rows = [label(k) for k in MODELS if split in results.get(k, {})
          and results[k][split]["median_position_m"] < best_p
          and results[k][split]["median_rotation_deg"] < best_r]
  return (f"On {name} beating both retrieval rows (best {best_p:.2f} / "
          f"{best_r:.2f}°) in position and rotation: "
          + (", ".join(rows) if rows else "no learned model") + ".")


def relative(path, start) -> str:
  try:
    return str(pathlib.Path(path).resolve().relative_to(
        pathlib.Path(start).resolve()))
  except ValueError:
    return str(path)
