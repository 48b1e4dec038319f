"""Error against how far off the capture path a photo was taken (testC).

    python -m posejax.eval.offpath runs/a runs/b [--split testC] --out off.png

A photo's offset is the horizontal distance from its true centre to the
nearest train camera (the real frames the place was reconstructed and
trained from); its turn is the rotation angle between its true rotation and
that camera's. Medians per bin of offset and of turn show where a method
stops generalizing from the walk; the inputs are the runs' per-frame
`eval/<split>.csv` and the scene's labels/train.csv.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

from posejax import geometry
from posejax.scene import labels

# Bin edges and their labels: the procedural testC's nominal steps
# (posejax.scene.procedural.queries) each fall in the middle of a bin.
OFFSET_EDGES = (0.0, 0.5, 1.5, 2.5, 3.5, np.inf)
OFFSET_LABELS = ("<0.5 m", "1 m", "2 m", "3 m", ">3.5 m")
TURN_EDGES = (0.0, 5.0, 15.0, 25.0, 37.5, np.inf)
TURN_LABELS = ("<5°", "10°", "20°", "30°", ">37.5°")


def off_path(train_rows: np.ndarray, query_rows: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
  """[M, 10] train labels, [N, 10] query labels -> (offset [N], turn [N])."""
  r_t, p_t = geometry.pose_from_label(np.asarray(train_rows))
  r_q, p_q = geometry.pose_from_label(np.asarray(query_rows))
  d = np.linalg.norm(p_q[:, None, :2] - p_t[None, :, :2], axis=-1)
  nearest = d.argmin(1)
  return d.min(1), geometry.rotation_error_deg(r_q, r_t[nearest])


def binned(values, errors, edges) -> list[tuple[int, float]]:
  """(count, median error) per bin of `values` (nan where empty)."""
  idx = np.digitize(values, edges[1:-1])
  out = []
  for b in range(len(edges) - 1):
    e = np.asarray(errors)[idx == b]
    out.append((len(e), float(np.median(e)) if len(e) else float("nan")))
  return out


def table(runs: dict[str, dict], train_rows, by: str = "offset") -> str:
  """Markdown: one row per method, one column per bin, "m / °" medians.

  runs: {method label: evaluation.read_frames_csv dict}.
  """
  edges, names = ((OFFSET_EDGES, OFFSET_LABELS) if by == "offset"
                  else (TURN_EDGES, TURN_LABELS))
  first = next(iter(runs.values()))
  offset, turn = off_path(train_rows, first["true"])
  values = offset if by == "offset" else turn
  counts = [n for n, _ in binned(values, values, edges)]
  head = ["method"] + [f"{l} (n={n})" for l, n in zip(names, counts)]
  lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
  for label, f in runs.items():
    o, t = off_path(train_rows, f["true"])
    v = o if by == "offset" else t
    pos = binned(v, f["position_error_m"], edges)
    rot = binned(v, f["rotation_error_deg"], edges)
    cells = [("–" if n == 0 else f"{mp:.2f} / {mr:.1f}")
             for (n, mp), (_, mr) in zip(pos, rot)]
    lines.append("| " + " | ".join([label] + cells) + " |")
  return "\n".join(lines)


def figure(runs: dict[str, dict], train_rows, out, split: str = "testC",
           units: str = "m") -> pathlib.Path:
  """Median position and rotation error per bin of offset and of turn."""
  from posejax.eval import plotting  # pylint: disable=g-import-not-at-top
  plt = plotting.plt
  fig, axes = plt.subplots(2, 2, figsize=(10, 7))
  for col, (by, edges, names) in enumerate((
      ("offset", OFFSET_EDGES, OFFSET_LABELS),
      ("turn", TURN_EDGES, TURN_LABELS))):
    for label, f in runs.items():
      o, t = off_path(train_rows, f["true"])
      v = o if by == "offset" else t
      for row, key in enumerate(("position_error_m", "rotation_error_deg")):
        med = [m for _, m in binned(v, f[key], edges)]
        axes[row, col].plot(range(len(names)), med, "o-", label=label)
    for row, what in enumerate((f"median position error ({units})",
                                "median rotation error (°)")):
      ax = axes[row, col]
      ax.set_xticks(range(len(names)), names)
      ax.set_xlabel(f"{by} from the nearest train camera")
      ax.set_ylabel(what)
      ax.set_ylim(bottom=0)
      ax.grid(alpha=0.3)
  axes[0, 0].legend(fontsize=8)
  fig.suptitle(f"{split}: error against the photo's offset and turn from "
               "the capture path")
  fig.tight_layout()
  return plotting.save(fig, out)


def _runs(workdirs, split: str) -> tuple[dict, pathlib.Path]:
  from posejax.eval import evaluation  # pylint: disable=g-import-not-at-top
  runs, scene = {}, None
  for w in map(pathlib.Path, workdirs):
    config = json.loads((w / "config.json").read_text())
    scene = scene or pathlib.Path(config["scene_dir"])
    runs[w.name] = evaluation.read_frames_csv(w / "eval" / f"{split}.csv")
  return runs, scene


def main(argv=None) -> int:
  p = argparse.ArgumentParser(prog="python -m posejax.eval.offpath",
                              description=__doc__.split("\n")[0])
  p.add_argument("workdirs", nargs="+")
  p.add_argument("--split", default="testC")
  p.add_argument("--scene_dir", default=None,
                 help="default: the first run's config.scene_dir")
  p.add_argument("--out", required=True)
  args = p.parse_args(argv)
  try:
    runs, scene = _runs(args.workdirs, args.split)
    _, train_rows = labels.read(pathlib.Path(args.scene_dir or scene)
                                / "labels" / "train.csv")
  except (OSError, ValueError, KeyError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  print(table(runs, train_rows, "offset"))
  print()
  print(table(runs, train_rows, "turn"))
  print(figure(runs, train_rows, args.out, args.split))
  return 0


if __name__ == "__main__":
  sys.exit(main())
