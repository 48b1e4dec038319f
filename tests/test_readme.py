"""The README's commands are true: every `python -m` module it shows
exists, and every flag it gives that command is one the command takes
(its --help lists it)."""

from __future__ import annotations

import functools
import pathlib
import re
import subprocess
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
README = REPO / "README.md"


def readme_commands() -> list[tuple[str, list[str]]]:
  """(module, flags) for each `python -m <module> ...` line in README.md's
  code blocks; `--config.a.b=v` overrides and placeholders are left out."""
  out, in_code = [], False
  for line in README.read_text().splitlines():
    if line.startswith("```"):
      in_code = not in_code
      continue
    m = re.search(r"python -m ([A-Za-z_][\w.]*)(.*)", line) if in_code else None
    if not m or m.group(1).endswith("."):
      continue
    rest = m.group(2).split("#")[0]
    flags = sorted({f for f in re.findall(r"(?<![\w.])(--[a-z][\w-]*)", rest)
                    if not f.startswith("--config.")})
    words = rest.split()
    out.append((m.group(1), (words[0] if words else ""), flags))
  return out


@functools.lru_cache(maxsize=None)
def help_text(module: str, first_arg: str = "") -> str:
  """--help of the command, or of its subcommand when the README's first
  argument is one (python -m posejax.eval.figures run_curves ...)."""
  def run(*args):
    r = subprocess.run([sys.executable, "-m", module, *args, "--help"],
                       cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, f"python -m {module} {args} --help: " \
                              f"{r.stderr[-1500:]}"
    return r.stdout + r.stderr
  text = run()
  subcommands = re.search(r"\{([\w,]+)\}", text)
  if subcommands and first_arg in subcommands.group(1).split(","):
    return run(first_arg)
  return text


def test_the_readme_shows_commands():
  modules = {m for m, _, _ in readme_commands()}
  assert {"posejax.prepare", "posejax.train", "posejax.predict",
          "posejax.export"} <= modules, modules


@pytest.mark.parametrize("module", sorted({m for m, _, _ in readme_commands()}))
def test_every_readme_flag_exists(module):
  missing = []
  for m, first, flags in readme_commands():
    if m != module:
      continue
    text = help_text(module, first)
    missing += [f for f in flags if not re.search(rf"{re.escape(f)}\b", text)]
  assert not missing, f"README gives python -m {module} {sorted(set(missing))}"\
                      ", which its --help does not list"


# A commit hash: 7-40 hex digits, letters and digits both (a decimal number
# or a word is not one).
COMMIT = re.compile(r"\b(?=[0-9a-f]*[a-f])(?=[0-9a-f]*[0-9])[0-9a-f]{7,40}\b")


def test_the_readme_is_a_guide():
  """At most 160 lines, no commit hash, every method named in its table
  defined, and its table the current experiments/results/table2.md
  (scripts/readme_table.py writes it)."""
  text = README.read_text()
  assert len(text.splitlines()) <= 160
  assert not COMMIT.findall(text), COMMIT.findall(text)
  for name in ("**PoseNet\\***", "**GoogLePose**", "**GoogLePose†**",
               "**Retrieval**", "**+ render-and-refine**"):
    assert name in text, f"README does not define {name}"
  r = subprocess.run([sys.executable, "scripts/readme_table.py", "--check"],
                     cwd=REPO, capture_output=True, text=True)
  assert r.returncode == 0, r.stderr
  assert "| GoogLePose† |" in text


def test_the_docs_are_reference_pages():
  """docs/*.md (the studies aside) and configs/ hold no commit hash, and no
  reference page is over 300 lines: history goes to docs/studies/."""
  pages = sorted((REPO / "docs").glob("*.md"))
  assert len(pages) >= 9
  for f in pages + sorted((REPO / "configs").glob("*.py")):
    text = f.read_text()
    assert not COMMIT.findall(text), (f.name, COMMIT.findall(text))
    if f.suffix == ".md":
      assert len(text.splitlines()) <= 300, f"{f.name} is over 300 lines"


def test_the_hash_check_sees_a_hash():
  assert COMMIT.findall("at c8d128c's demo (17f6ca3)") == ["c8d128c",
                                                          "17f6ca3"]
  assert not COMMIT.findall("180.00000000000003, 2026-12-24, 1234567, "
                            "deadbeef, accepted")
