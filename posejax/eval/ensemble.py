"""Scores the frame-by-frame average of several evaluated runs.

    python -m posejax.eval.ensemble --out runs/ens [--split testA]... W1 W2 W3

Reads each member's `W/eval/<split>.csv` (the per-frame predictions
`posejax.evaluate` wrote; a member may also be an eval folder such as
`W/eval/step_800`, what `evaluate --step 800` writes), averages them
frame by frame (positions by their mean, rotations by their chordal mean,
`geometry.mean_rotation`) and scores the result as `evaluate` scores one
run: `out/eval/<split>.json` (the summary and the members) and
`out/eval/<split>.csv`. Members must have scored the same frames against
the same labels. Seeds of one recipe make a seed ensemble, which tells how
much of an error is one run's noise: where it beats every seed, the seeds
disagree frame by frame, and that part of their error is noise, not bias.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

from posejax import geometry
from posejax import shards
from posejax.eval import evaluation
from posejax.eval import metrics


def read_member(member, spec: str) -> dict:
  """A member's per-frame predictions on `spec`: a workdir's `eval/`, or an
  eval folder itself (`W/eval/step_N/`, `evaluate --step N`)."""
  member = pathlib.Path(member)
  name = f"{evaluation.eval_name(spec)}.csv"
  for path in (member / "eval" / name, member / name):
    if path.is_file():
      return {"path": path, **evaluation.read_frames_csv(path)}
  raise evaluation.EvalError(
      f"{member / 'eval' / name}: no per-frame predictions; run python -m "
      f"posejax.evaluate --workdir {member} --split {spec} first")


def average(members: list[dict]) -> tuple[np.ndarray, np.ndarray]:
  """(predicted label rows [N, 10], true rows [N, 10]) of the members' mean.

  Every member must hold the same frames, in the same order, with the same
  true rows; the first one that does not is named.
  """
  first = members[0]
  for m in members[1:]:
    if m["names"] != first["names"]:
      raise evaluation.EvalError(
          f"{m['path']}: its frames are not those of {first['path']} "
          f"({len(m['names'])} against {len(first['names'])} rows, or "
          "another order)")
    if not np.allclose(m["true"], first["true"], atol=1e-6):
      raise evaluation.EvalError(
          f"{m['path']}: its true poses differ from {first['path']}'s: "
          "scored against other labels")
  r, p = geometry.pose_from_label(np.stack([m["pred"] for m in members]))
  mean = geometry.label_from_pose(geometry.mean_rotation(r, axis=0),
                                  np.mean(p, axis=0))
  return mean, first["true"]


def score(workdirs, out, spec: str = "testA") -> dict:
  """Averages the members' predictions on `spec`; writes and returns the
  summary."""
  if len(workdirs) < 2:
    raise evaluation.EvalError("an ensemble needs at least two members")
  members = [read_member(w, spec) for w in workdirs]
  pred, true = average(members)
  pos_err, rot_err = metrics.errors(pred, true)
  summary = {**metrics.summarize(pos_err, rot_err),
             **metrics.summarize_angles(pred, true), "split": spec,
             "members": [str(m["path"]) for m in members],
             "member_median_position_m": [
                 float(np.median(m["position_error_m"])) for m in members],
             "member_median_rotation_deg": [
                 float(np.median(m["rotation_error_deg"])) for m in members]}
  out_dir = evaluation.eval_dir(out)
  out_dir.mkdir(parents=True, exist_ok=True)
  name = evaluation.eval_name(spec)
  evaluation.write_frames_csv(out_dir / f"{name}.csv", members[0]["names"],
                              pred, true, pos_err, rot_err)
  shards.write_json_atomic(out_dir / f"{name}.json", summary)
  return summary


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(
      prog="python -m posejax.eval.ensemble",
      description=__doc__.split("\n")[0])
  parser.add_argument("workdirs", nargs="+",
                      help="the members: workdirs, or eval folders")
  parser.add_argument("--out", required=True,
                      help="the ensemble's directory (out/eval/ is written)")
  parser.add_argument("--split", action="append", default=None,
                      help="a split the members were evaluated on "
                      "(repeatable; default testA)")
  args = parser.parse_args(argv)
  for spec in args.split or ["testA"]:
    try:
      s = score(args.workdirs, args.out, spec)
    except (evaluation.EvalError, ValueError) as e:
      print(f"error: {e}", file=sys.stderr)
      return 2
    members = ", ".join(
        f"{p:.3f} m / {r:.2f} deg" for p, r in zip(
            s["member_median_position_m"], s["member_median_rotation_deg"]))
    print(f"{spec} ({s['count']} frames, {len(args.workdirs)} members): "
          f"median {s['median_position_m']:.3f} m / "
          f"{s['median_rotation_deg']:.2f} deg (members: {members}); median "
          f"|error| pitch {s['median_abs_pitch_deg']:.2f}, yaw "
          f"{s['median_abs_yaw_deg']:.2f}, roll {s['median_abs_roll_deg']:.2f}"
          " deg")
  return 0


if __name__ == "__main__":
  sys.exit(main())
