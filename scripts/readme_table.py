"""Writes README.md's results table from experiments/results/table2.md.

    python scripts/readme_table.py           # rewrites the block in README.md
    python scripts/readme_table.py --check   # exit 1 if the block is stale

The README shows one table, the current Table 2 (testA and testC medians
over the seeds, and the share within 0.5 m / 5 deg), with the command that
made it and the machine it ran on, between the BEGIN and END markers.
tests/test_readme.py fails when the block and table2.md disagree, so the
README cannot quote a result the results folder no longer holds.
"""

from __future__ import annotations

import argparse
import pathlib
import re
import sys

REPO = pathlib.Path(__file__).resolve().parents[1]
README = REPO / "README.md"
TABLE2 = REPO / "experiments" / "results" / "table2.md"
BEGIN = "<!-- table2: written by scripts/readme_table.py from experiments/results/table2.md -->"
END = "<!-- /table2 -->"

# table2.md's columns: method, then (median m, median deg, 0.5m/5deg) for
# testA, testB, testC, then the paper's.
_TEST_A, _TEST_C = 1, 7


def _median(cell: str) -> str:
  """'0.97 (0.84–0.99)' -> '0.97': the median over the seeds."""
  return cell.split(" (")[0].strip()


def table(text: str) -> str:
  """The README block for table2.md's text."""
  made = re.search(r"^Made by `([^`]+)`", text, re.M)
  machine = re.search(r"^Machine: (.+)$", text, re.M)
  seeds = re.search(r"^Seeds \[([\d, ]+)\]", text, re.M)
  if not (made and machine and seeds):
    raise ValueError(f"{TABLE2}: needs its 'Made by `...`', 'Machine: ...' "
                     "and 'Seeds [...]' lines")
  rows = [line for line in text.splitlines() if line.startswith("| ")
          and not line.startswith("| method")]
  n = len(seeds.group(1).split(","))
  out = [BEGIN,
         f"Medians over {n} seeds (their ranges: "
         "[table2.md](experiments/results/table2.md)), on "
         f"{machine.group(1).rstrip('.')}, by",
         f"`{made.group(1)}`:", "",
         "| median m / ° | testA (held-out frames, on the walk) | within "
         "0.5 m / 5° | testC (real photos 0–4 m off it, turned 0–45°) | "
         "within 0.5 m / 5° |",
         "|---|---|---|---|---|"]
  for line in rows:
    cells = [c.strip() for c in line.strip("|").split("|")]
    a, c = cells[_TEST_A:_TEST_A + 3], cells[_TEST_C:_TEST_C + 3]
    out.append(f"| {cells[0]} | {_median(a[0])} / {_median(a[1])} | {a[2]} "
               f"| {_median(c[0])} / {_median(c[1])} | {c[2]} |")
  out.append(END)
  return "\n".join(out)


def rewritten(readme: str, block: str) -> str:
  """readme with its block between the markers replaced by `block`."""
  start, end = readme.find(BEGIN), readme.find(END)
  if start < 0 or end < start:
    raise ValueError(f"{README}: no {BEGIN!r} ... {END!r} block")
  return readme[:start] + block + readme[end + len(END):]


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--check", action="store_true",
                      help="only check that README.md's block is current")
  args = parser.parse_args(argv)
  readme = README.read_text()
  new = rewritten(readme, table(TABLE2.read_text()))
  if args.check:
    if new != readme:
      print(f"error: {README}'s table is not {TABLE2}'s; run python "
            "scripts/readme_table.py", file=sys.stderr)
      return 1
    return 0
  if new != readme:
    README.write_text(new)
  return 0


if __name__ == "__main__":
  sys.exit(main())
