"""posejax.atomic: names of one's own, sync-then-rename, stale-file sweeps."""

import os
import subprocess
import sys

import pytest

from posejax import atomic


def test_temporary_names_are_per_process_and_keep_the_suffix(tmp_path):
  here = atomic.tmp_path(tmp_path / "manifest.json")
  code = ("import pathlib, sys; from posejax import atomic; "
          "print(atomic.tmp_path(pathlib.Path(sys.argv[1])).name)")
  other = subprocess.run([sys.executable, "-c", code,
                          str(tmp_path / "manifest.json")], check=True,
                         capture_output=True, text=True).stdout.strip()
  assert here.suffix == ".json" and other.endswith(".json")
  assert here.name != other and f"-{os.getpid()}-" in here.name
  assert atomic.tmp_path(tmp_path / "x.npy") != atomic.tmp_path(
      tmp_path / "x.npy")  # two writers in one process differ too


def test_a_failed_write_leaves_neither_file(tmp_path):
  path = tmp_path / "out.txt"
  with pytest.raises(RuntimeError):
    with atomic.writing(path, "w") as f:
      f.write("half")
      raise RuntimeError("killed")
  assert not list(tmp_path.iterdir())
  atomic.write_text(path, "whole")
  assert path.read_text() == "whole" and list(tmp_path.iterdir()) == [path]


def test_sweep_removes_files_of_dead_writers_only(tmp_path):
  dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                        check=True, capture_output=True, text=True)
  pid = int(dead.stdout)
  stale = tmp_path / "sub" / f"00001.images.tmp-{pid}-abcd.npy"
  stale.parent.mkdir()
  stale.write_bytes(b"x")
  mine = atomic.tmp_path(tmp_path / "00002.json")
  mine.write_text("{}")
  done = tmp_path / "00000.json"
  done.write_text("{}")
  assert atomic.sweep(tmp_path) == [stale]
  assert mine.exists() and done.exists() and not stale.exists()
