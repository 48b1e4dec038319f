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
    "caffepose": ("CaffePose", "configs/caffepose.py", ""),
    "vggpose": ("VGGPose", "configs/vggpose.py", ""),
    "googlepose": ("GoogLePose", "configs/googlepose.py", ""),
    "googlepose_dagger": ("GoogLePose†", "configs/googlepose.py",
                          "real_fraction=0.5"),
}

# Median errors (m, deg) that DESIGN.md quotes from the paper (school
# stadium); only these are known here, so other cells stay empty.
PAPER = {
    ("posenet_star", "testA"): (3.03, 8.15),
    ("googlepose_dagger", "testA"): (1.01, 0.98),
    ("googlepose", "testB"): (0.91, 0.39),
}

SPLITS = (("testA", "testsetA (real frames)"),
          ("testB", "testsetB (synthesized)"))


def config_spec(key: str, preset: str, scene_dir) -> str:
  """`configs/<m>.py:preset=..,scene_dir=..[,..]` for a Table-2 row."""
  _, path, extra = MODELS[key]
  args = [f"preset={preset}", f"scene_dir={scene_dir}"]
  if extra:
    args.append(extra)
  return f"{path}:{','.join(args)}"


def _cell(summary, key, fmt):
  return fmt.format(summary[key]) if summary and key in summary else "–"


def table2_markdown(results: dict, paper: bool = True) -> str:
  """{row key: {split: evaluate summary}} -> the Table-2 layout.

  Median position (m) / median rotation (deg) per test set, plus the
  recall at 0.5 m / 5 deg; the paper's medians beside where known.
  """
  head = ["method"]
  for _, label in SPLITS:
    head += [f"{label} median m", "median °", "0.5m/5°"]
  if paper:
    head += ["paper A (m, °)", "paper B (m, °)"]
  lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
  for key, (label, _, _) in MODELS.items():
    if key not in results:
      continue
    cells = [label]
    for split, _ in SPLITS:
      s = results[key].get(split)
      cells += [_cell(s, "median_position_m", "{:.2f}"),
                _cell(s, "median_rotation_deg", "{:.2f}"),
                _cell(s, "recall_0.5m_5deg", "{:.0%}")]
    if paper:
      for split, _ in SPLITS:
        p = PAPER.get((key, split))
        cells.append(f"{p[0]:.2f} m, {p[1]:.2f}°" if p else "–")
    lines.append("| " + " | ".join(cells) + " |")
  return "\n".join(lines)


def must_show(results: dict) -> tuple[bool | None, str]:
  """The issue's claim: GoogLePose† beats PoseNet* on testA by 2x / 3x."""
  try:
    a = results["googlepose_dagger"]["testA"]
    b = results["posenet_star"]["testA"]
  except KeyError:
    return None, "GoogLePose† vs PoseNet* on testA: not both evaluated"
  pos = b["median_position_m"] / max(a["median_position_m"], 1e-9)
  rot = b["median_rotation_deg"] / max(a["median_rotation_deg"], 1e-9)
  ok = pos >= 2.0 and rot >= 3.0
  return ok, (f"GoogLePose† vs PoseNet* on testA, PoseNet*'s median error "
              f"over GoogLePose†'s: position {pos:.2f}x (goal >= 2x), "
              f"rotation {rot:.2f}x (goal >= 3x): "
              f"{'met' if ok else 'NOT met'} (the paper: 3.0x and 8.3x)")


def relative(path, start) -> str:
  try:
    return str(pathlib.Path(path).resolve().relative_to(
        pathlib.Path(start).resolve()))
  except ValueError:
    return str(path)
