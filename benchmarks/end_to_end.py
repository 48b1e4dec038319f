"""The main job's wall time per stage: `python -m benchmarks.end_to_end`.

    python -m benchmarks.end_to_end [--out runs/bench_demo] [--preset demo] \
        [--json OUT]           # runs posejax.demo into a fresh directory
    python -m benchmarks.end_to_end --reuse runs/demo [--json OUT]
                               # reports a finished demo's timings.json

A fresh directory is required for a measurement (a resumed demo skips the
stages already done); --reuse only reads what an earlier run measured.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import time

GOAL_S = 20 * 60  # the issue: the whole demo under 20 minutes on 2 cores


def table(timings: dict) -> str:
  lines = [f"{'stage':<34} {'seconds':>8}  status"]
  total = 0.0
  from posejax.eval import demo_report  # pylint: disable=g-import-not-at-top
  for stage, t in sorted(timings["stages"].items(),
                         key=demo_report.stage_order):
    sec = t.get("seconds")
    total += sec or 0.0
    lines.append(f"{stage:<34} {'' if sec is None else f'{sec:8.1f}':>8}  "
                 f"{t['status']}")
  lines.append(f"{'total (stages measured)':<34} {total:8.1f}  "
               f"goal < {GOAL_S} s: {'met' if total < GOAL_S else 'NOT met'}")
  return "\n".join(lines)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(prog="python -m benchmarks.end_to_end",
                                   description=__doc__.split("\n")[0])
  parser.add_argument("--out", default="runs/bench_demo")
  parser.add_argument("--preset", default="demo")
  parser.add_argument("--reuse", default=None,
                      help="report DIR/timings.json instead of running")
  parser.add_argument("--json", default=None, help="write the result here")
  args = parser.parse_args(argv)
  if args.reuse:
    out = pathlib.Path(args.reuse)
    wall = None
  else:
    out = pathlib.Path(args.out)
    if out.exists() and any(out.iterdir()):
      print(f"error: {out}: not empty; a resumed demo skips finished stages. "
            "Remove it or pass --reuse to report it", file=sys.stderr)
      return 2
    t0 = time.time()
    rc = subprocess.run([sys.executable, "-m", "posejax.demo", "--out",
                         str(out), "--preset", args.preset],
                        check=False).returncode
    wall = time.time() - t0
    if rc:
      print(f"error: posejax.demo exited {rc}", file=sys.stderr)
  path = out / "timings.json"
  if not path.exists():
    print(f"error: {path}: no timings (did the demo start?)", file=sys.stderr)
    return 2
  timings = json.loads(path.read_text())
  print(f"machine: {timings.get('machine')}")
  print(table(timings))
  if wall is not None:
    print(f"wall time of the whole command: {wall:.1f} s")
  result = {"stages": timings["stages"], "machine": timings.get("machine"),
            "wall_s": wall, "preset": args.preset,
            "total_measured_s": sum(t.get("seconds") or 0.0
                                    for t in timings["stages"].values()),
            "goal_s": GOAL_S}
  if args.json:
    pathlib.Path(args.json).write_text(json.dumps(result, indent=2))
  return 0


if __name__ == "__main__":
  sys.exit(main())
