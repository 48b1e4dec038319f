"""Faults on purpose (issue 17, docs/reliability.md): every kind of file the
pipeline reads, corrupted, and SIGKILLs at random points of prepare,
synthesize and train, each followed by a rerun. Every case must end in a
bit-exact result or a clear error naming the file, with nothing lost that
was already complete."""

from __future__ import annotations

import json
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from posejax import geometry, shards, synthesize
from posejax.scene import labels
from test_dense import room_with_dense  # pylint: disable=g-bad-import-order
from test_train import FAST_XLA, REPO, _params, make_scene, run_train  # pylint: disable=g-bad-import-order

KILL_SEEDS = (0, 1, 2)


def _shard_dir(root: pathlib.Path) -> pathlib.Path:
  rng = np.random.default_rng(0)
  rows = geometry.label_from_pose(
      geometry.random_rotations(6, rng), rng.normal(size=(6, 3)))
  shards.write_shard(root, "train", 0, rng.integers(
      0, 255, (6, 8, 8, 3), dtype=np.uint8), rows, list("abcdef"))
  shards.write_manifest(root, {"train": 1}, {"generator": "posejax.synthesize"})
  return root


def _truncate(path: pathlib.Path, keep: int) -> None:
  with open(path, "r+b") as f:
    f.truncate(keep)


def _flip_last_byte(path: pathlib.Path) -> None:
  data = bytearray(path.read_bytes())
  data[-1] ^= 0xFF
  path.write_bytes(bytes(data))


# Each: (what is damaged, how, how it is read, the text the error must hold).
CORRUPTIONS = {
    "truncated .npy": (
        "train/00000.images.npy", lambda p: _truncate(p, 100),
        lambda root: shards.ShardedSplit(root, "train"), "truncated"),
    "flipped bytes in a .npy": (
        "train/00000.poses.npy", _flip_last_byte,
        lambda root: shards.ShardedSplit(root, "train", verify=True),
        "checksum"),
    "torn manifest.json": (
        "manifest.json", lambda p: _truncate(p, 40),
        lambda root: shards.ShardedSplit(root, "train"), "not valid JSON"),
    "a record naming no file": (
        "manifest.json",
        lambda p: p.write_text(p.read_text().replace('"00000.names.npy"',
                                                     '"gone.npy"')),
        lambda root: shards.ShardedSplit(root, "train"), "missing"),
}


@pytest.mark.parametrize("kind", sorted(CORRUPTIONS))
def test_a_corrupt_shard_file_is_named(tmp_path, kind):
  target, damage, read, says = CORRUPTIONS[kind]
  root = _shard_dir(tmp_path / "synth")
  damage(root / target)
  with pytest.raises(shards.ShardError) as e:
    read(root)
  assert target.split("/")[-1] in str(e.value) or "gone.npy" in str(e.value)
  assert says in str(e.value), str(e.value)


def test_a_torn_shard_record_is_redone_not_trusted(tmp_path):
  root = _shard_dir(tmp_path / "synth")
  _truncate(root / "train" / "00000.json", 30)
  assert not shards.shard_done(root, "train", 0)


def test_a_bad_csv_row_names_file_and_line(tmp_path):
  path = tmp_path / "train.csv"
  labels.write(path, ["a", "b"], np.zeros((2, 10)))
  path.write_text(path.read_text() + "c,1,2,3\n")
  with pytest.raises(labels.LabelsError, match=r"train\.csv:4: 4 fields"):
    labels.read(path)


def test_a_torn_scene_json_is_named(tmp_path, capsys):
  (tmp_path / "scene.json").write_text('{"name": "x", "shard_cam')
  assert synthesize.main(["--scene_dir", str(tmp_path)]) == 1
  err = capsys.readouterr().err
  assert "scene.json: not valid JSON" in err and "prepare" in err


# --- kills at random points ---------------------------------------------------

def _kill_after(cmd, delay_s: float, cwd=None, env=None) -> bool:
  """Starts cmd, SIGKILLs it after delay_s; True if it was still running."""
  proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL)
  try:
    proc.wait(timeout=delay_s)
    return False
  except subprocess.TimeoutExpired:
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return True


def _no_leftovers(root: pathlib.Path) -> list[str]:
  return [str(p) for p in root.rglob("*")
          if ".tmp" in p.name or ".partial-" in p.name]


@pytest.fixture(scope="module")
def room(tmp_path_factory):
  return room_with_dense(tmp_path_factory)


@pytest.mark.slow
@pytest.mark.parametrize("seed", KILL_SEEDS)
def test_synthesize_killed_anywhere_ends_bit_exact(room, seed):
  """SIGKILL at a random moment (before, inside or after a shard write),
  then rerun: every shard byte-equal to an uninterrupted run's, the
  manifest complete, no temporary file left."""
  def cmd(name):
    return [sys.executable, "-m", "posejax.synthesize", "--scene_dir",
            str(room), "--preset", "tiny", "--name", name]
  t0 = time.perf_counter()
  subprocess.run(cmd("ref"), check=True, capture_output=True)
  took = time.perf_counter() - t0  # start-up included: kills land anywhere
  ref = synthesize.run(room, "tiny", name="ref", progress=False)
  assert ref["manifest"] and ref["rendered"] == 0  # done by the CLI run
  name = f"killed{seed}"
  delay = float(np.random.default_rng(seed).uniform(0.05, 0.95)) * took
  assert _kill_after(cmd(name), delay), "finished before the kill"
  again = synthesize.run(room, "tiny", name=name, progress=False)
  assert again["manifest"]
  a = shards.read_manifest(room / "synth" / "ref")
  b = shards.read_manifest(room / "synth" / name)
  for split in ("train", "testB"):
    assert [r["sha256"] for r in a["splits"][split]["shards"]] == \
        [r["sha256"] for r in b["splits"][split]["shards"]]
  assert not _no_leftovers(room / "synth" / name)


@pytest.fixture(scope="module")
def train_scene(tmp_path_factory):
  return make_scene(tmp_path_factory.mktemp("fault_scene"))


_TRAIN = ["--config.total_steps=30", "--config.checkpoint_every_steps=10",
          "--no_progress"]


@pytest.fixture(scope="module")
def train_ref(train_scene, tmp_path_factory):
  work = tmp_path_factory.mktemp("ref") / "w"
  spec = f"configs/caffepose.py:preset=tiny,scene_dir={train_scene}"
  t0 = time.perf_counter()
  r = run_train(["--config", spec, "--workdir", str(work), *_TRAIN])
  assert r.returncode == 0, r.stderr[-2000:]
  return spec, _params(work), time.perf_counter() - t0


def _same_params(a, b):
  import jax  # pylint: disable=g-import-not-at-top
  assert a[1] == b[1]
  for x, y in zip(jax.tree.leaves(a[0]), jax.tree.leaves(b[0])):
    np.testing.assert_array_equal(x, y)


@pytest.mark.slow
@pytest.mark.parametrize("seed", KILL_SEEDS[:2])
def test_train_killed_anywhere_resumes_bit_exact(train_ref, tmp_path, seed):
  spec, ref, took = train_ref
  work = tmp_path / "w"
  delay = float(np.random.default_rng(seed).uniform(0.05, 0.95)) * took
  import os  # pylint: disable=g-import-not-at-top
  env = dict(os.environ, XLA_FLAGS=FAST_XLA)
  assert _kill_after([sys.executable, "-m", "posejax.train", "--config", spec,
                      "--workdir", str(work), *_TRAIN], delay, cwd=REPO,
                     env=env), "finished before the kill: tests nothing"
  r = run_train(["--config", spec, "--workdir", str(work), *_TRAIN])
  assert r.returncode == 0, r.stderr[-2000:]
  _same_params(ref, _params(work))
  steps = [json.loads(l)["step"] for l in
           (work / "metrics.jsonl").read_text().splitlines()]
  assert steps == sorted(set(steps))


@pytest.mark.slow
def test_a_truncated_checkpoint_resumes_from_the_one_before(train_ref,
                                                            tmp_path):
  """The last checkpoint's biggest file cut to a third: the rerun says
  which checkpoint it set aside and ends equal to the uninterrupted run."""
  spec, ref, _ = train_ref
  work = tmp_path / "w"
  r = run_train(["--config", spec, "--workdir", str(work), *_TRAIN])
  assert r.returncode == 0
  files = [p for p in (work / "checkpoints" / "30").rglob("*") if p.is_file()]
  big = max(files, key=lambda p: p.stat().st_size)
  _truncate(big, big.stat().st_size // 3)
  r = run_train(["--config", spec, "--workdir", str(work), *_TRAIN])
  assert r.returncode == 0, r.stderr[-2000:]
  assert "checkpoints/30 cannot be read" in r.stderr
  assert "resuming" in r.stderr and "at step 20" in r.stderr
  assert (work / "corrupt_checkpoints" / "30").is_dir()
  _same_params(ref, _params(work))


def _prepare_cmd(out):
  return [sys.executable, "-m", "posejax.prepare", "--scene", "stadium",
          "--preset", "tiny", "--out", str(out)]


@pytest.fixture(scope="module")
def prepare_ref(tmp_path_factory):
  pytest.importorskip("posejax.scene.procedural")
  out = tmp_path_factory.mktemp("prepare_ref") / "stadium"
  t0 = time.perf_counter()
  subprocess.run(_prepare_cmd(out), check=True, capture_output=True)
  return out, time.perf_counter() - t0


@pytest.mark.slow
@pytest.mark.parametrize("seed", KILL_SEEDS[:2])
def test_prepare_killed_anywhere_reruns_clean(prepare_ref, tmp_path, seed):
  """Killed at a random moment (capture, SIFT, matching, mapping, shards),
  then rerun: the scene is complete, its labels equal an uninterrupted
  run's, and nothing stale is left beside it."""
  ref, took = prepare_ref
  out = tmp_path / "stadium"
  delay = float(np.random.default_rng(seed).uniform(0.05, 0.95)) * took
  assert _kill_after(_prepare_cmd(out), delay), "finished before the kill"
  time.sleep(1.0)  # the SfM child's death signal
  r = subprocess.run(_prepare_cmd(out), capture_output=True, text=True)
  assert r.returncode == 0, r.stderr[-2000:]
  assert [p.name for p in tmp_path.iterdir()] == ["stadium"]
  ref_acc = json.loads((ref / "scene.json").read_text())["label_accuracy"]
  acc = json.loads((out / "scene.json").read_text())["label_accuracy"]
  for split in ("train", "testA"):
    names, _ = labels.read(out / "labels" / f"{split}.csv")
    assert names == labels.read(ref / "labels" / f"{split}.csv")[0]
    # SfM (multi-threaded matching and bundle adjustment) is not bit-
    # reproducible: two clean runs each land ~1 cm from the truth, and
    # apart from each other by up to the sum of their errors (5 cm seen
    # in CI). So the rerun is held to the truth, as a clean run is, and
    # not to the reference run's labels.
    assert acc[split]["count"] == ref_acc[split]["count"]
    assert acc[split]["median_position"] < 0.05, acc[split]
    assert acc[split]["median_rotation_deg"] < 0.5, acc[split]


@pytest.mark.slow
def test_checkpoints_of_another_model_are_refused_not_moved(train_ref,
                                                            train_scene,
                                                            tmp_path):
  """Every checkpoint failing alike is a config that does not fit them,
  not damage: the run stops with one message and moves nothing."""
  spec, _, _ = train_ref
  work = tmp_path / "w"
  r = run_train(["--config", spec, "--workdir", str(work), *_TRAIN])
  assert r.returncode == 0
  before = sorted(p.name for p in (work / "checkpoints").iterdir())
  other = f"configs/posenet.py:preset=tiny,scene_dir={train_scene}"
  r = run_train(["--config", other, "--workdir", str(work), *_TRAIN,
                 "--config_changed_ok"])
  assert r.returncode == 1, r.stderr[-2000:]
  assert "no checkpoint of this workdir fits this config" in r.stderr
  assert sorted(p.name for p in (work / "checkpoints").iterdir()) == before
  assert not (work / "corrupt_checkpoints").exists()
