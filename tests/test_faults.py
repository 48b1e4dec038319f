"""Faults on purpose (issue 17, docs/reliability.md): every kind of file the
pipeline reads, corrupted, and SIGKILLs at random points of prepare,
synthesize and train, each followed by a rerun. Every case must end in a
bit-exact result or a clear error naming the file, with nothing lost that
was already complete."""

from __future__ import annotations

import json
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from posejax import geometry, shards, synthesize
from posejax.scene import labels
from posejax.synth import photos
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


def _flip_byte(path: pathlib.Path, offset: int) -> None:
  data = bytearray(path.read_bytes())
  data[offset] ^= 0x20
  path.write_bytes(bytes(data))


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
    "a file its record names is gone": (
        "train/00000.names.npy", lambda p: p.unlink(),
        lambda root: shards.ShardedSplit(root, "train"), "missing"),
    "an edited manifest.json": (
        "manifest.json",
        lambda p: p.write_text(p.read_text().replace('"00000.names.npy"',
                                                     '"gone.npy"')),
        lambda root: shards.ShardedSplit(root, "train"),
        "checksum does not match"),
}


@pytest.mark.parametrize("kind", sorted(CORRUPTIONS))
def test_a_corrupt_shard_file_is_named(tmp_path, kind):
  target, damage, read, says = CORRUPTIONS[kind]
  root = _shard_dir(tmp_path / "synth")
  damage(root / target)
  with pytest.raises(shards.ShardError) as e:
    read(root)
  assert target.split("/")[-1] in str(e.value)
  assert says in str(e.value), str(e.value)


def test_a_torn_shard_record_is_redone_not_trusted(tmp_path):
  root = _shard_dir(tmp_path / "synth")
  _truncate(root / "train" / "00000.json", 30)
  assert not shards.shard_done(root, "train", 0)


def test_a_bad_csv_row_names_file_and_line(tmp_path):
  path = tmp_path / "train.csv"
  labels.write(path, ["a", "b"], np.zeros((2, 10)))
  good = path.read_text()
  # Edited after posejax wrote it: its checksum sidecar says so.
  path.write_text(good.replace("a,0,", "a,4,"))
  with pytest.raises(labels.LabelsError, match="checksum differs"):
    labels.read(path)
  labels.sums_path(path).unlink()  # a file a user brings has no sidecar
  path.write_text(good + "c,1,2,3\n")
  with pytest.raises(labels.LabelsError, match=r"train\.csv:4: 4 fields"):
    labels.read(path)
  for bad, says in (("nan", "NaN or infinite"), ("inf", "NaN or infinite")):
    path.write_text(good.replace("b,0,", f"b,{bad},"))
    with pytest.raises(labels.LabelsError, match=f"train.csv:3: 'b' has a "
                       f"{says}"):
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
  ref = photos.run(room, "tiny", name="ref", progress=False)
  assert ref["manifest"] and ref["rendered"] == 0  # done by the CLI run
  name = f"killed{seed}"
  delay = float(np.random.default_rng(seed).uniform(0.05, 0.95)) * took
  # The reference run's time includes one-off costs (a cold start), so a
  # rerun can finish before a late kill: then a fresh start, killed sooner.
  for _ in range(4):
    if _kill_after(cmd(name), delay):
      break
    shutil.rmtree(room / "synth" / name)
    delay /= 2
  else:
    pytest.fail(f"synthesize finished before every kill (last {delay:.2f} s)")
  again = photos.run(room, "tiny", name=name, progress=False)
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
def test_a_flipped_checkpoint_byte_resumes_from_the_one_before(train_ref,
                                                               tmp_path):
  """One flipped byte mid-file in the last checkpoint's biggest file (orbax
  restores it without a word, and the resumed loss was NaN): its recorded
  checksum names the file, and the run resumes from step 20, ending equal
  to the uninterrupted run."""
  spec, ref, _ = train_ref
  work = tmp_path / "w"
  r = run_train(["--config", spec, "--workdir", str(work), *_TRAIN])
  assert r.returncode == 0
  assert sorted(p.name for p in (work / "checkpoint_sums").iterdir()) == [
      "10.json", "20.json", "30.json"]
  files = [p for p in (work / "checkpoints" / "30").rglob("*") if p.is_file()]
  big = max(files, key=lambda p: p.stat().st_size)
  _flip_byte(big, big.stat().st_size // 2)
  r = run_train(["--config", spec, "--workdir", str(work), *_TRAIN])
  assert r.returncode == 0, r.stderr[-2000:]
  assert "checksum differs" in r.stderr and big.name in r.stderr
  assert "resuming from step 20" in r.stderr
  _same_params(ref, _params(work))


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


def test_a_flipped_checkpoint_byte_is_named_with_the_intact_steps(tmp_path):
  """A checkpoint's recorded sums catch one flipped byte orbax would
  restore silently; inference names the file and the steps still intact,
  and a step saved before the sums existed is only unverified."""
  from posejax.training import checkpointing  # pylint: disable=g-import-not-at-top
  ckpt = checkpointing.Checkpointer(tmp_path / "checkpoints", 1, 3)
  for step in (1, 2):
    ckpt.save(step, {"params": {"w": np.arange(4096.0) * step}},
              [np.zeros((), np.int32)], {"next_batch": step}, force=True)
  ckpt.close()
  sums = sorted(p.name for p in (tmp_path / "checkpoint_sums").iterdir())
  assert sums == ["1.json", "2.json"]
  files = [p for p in (tmp_path / "checkpoints" / "2" / "params").rglob("*")
           if p.is_file()]
  big = max(files, key=lambda p: p.stat().st_size)
  _flip_byte(big, big.stat().st_size // 2)
  reader = checkpointing.Checkpointer(tmp_path / "checkpoints", read_only=True)
  assert reader.verify(1) is True
  with pytest.raises(checkpointing.CorruptCheckpoint, match=big.name):
    reader.restore_variables()
  np.testing.assert_array_equal(reader.restore_variables(1)[0]["params"]["w"],
                                np.arange(4096.0))
  (tmp_path / "checkpoint_sums" / "1.json").unlink()
  assert reader.verify(1) is False  # no sums: orbax's own checks only
  reader.close()


def test_a_second_writer_gets_one_line_naming_the_first(tmp_path):
  """Two trains on one workdir, or two prepares of one scene: the second
  stops at once with the first's pid, writing nothing."""
  import os  # pylint: disable=g-import-not-at-top
  from posejax import atomic  # pylint: disable=g-import-not-at-top
  scene = make_scene(tmp_path / "scene", n_train=16, n_test=8)
  work = tmp_path / "w"
  with atomic.exclusive(work / "train.lock", "test"):
    r = run_train(["--config", f"configs/caffepose.py:preset=tiny,"
                   f"scene_dir={scene}", "--workdir", str(work),
                   "--no_progress"], timeout=300)
  errors = [l for l in r.stderr.splitlines() if l.startswith("error:")]
  assert r.returncode == 1 and len(errors) == 1, r.stderr[-2000:]
  assert f"pid {os.getpid()}" in errors[0] and "Traceback" not in r.stderr
  assert not list(work.iterdir())  # the lock file went with its holder
  out = tmp_path / "stadium"
  with atomic.exclusive(tmp_path / "stadium.partial.lock", "test"):
    r = subprocess.run([sys.executable, "-m", "posejax.prepare", "--scene",
                        "stadium", "--preset", "tiny", "--out", str(out)],
                       cwd=REPO, capture_output=True, text=True, timeout=300)
  errors = [l for l in r.stderr.splitlines() if l.startswith("error:")]
  assert r.returncode == 2 and len(errors) == 1, r.stderr[-2000:]
  assert f"pid {os.getpid()}" in errors[0]
  assert not out.exists() and not list(tmp_path.glob("stadium.partial-*"))


def test_every_bad_config_field_is_listed_before_anything_is_written(
    tmp_path):
  scene = make_scene(tmp_path / "scene", n_train=16, n_test=8)
  work = tmp_path / "w"
  r = run_train(["--config", f"configs/googlepose.py:preset=tiny,"
                 f"scene_dir={scene}", "--workdir", str(work),
                 "--config.loss.w=(1.0,2.0)", "--config.batch_size=0",
                 "--config.log_every_steps=0", "--config.total_steps=10",
                 "--config.optim.warmup_steps=30", "--no_progress"],
                timeout=300)
  errors = [l for l in r.stderr.splitlines() if l.startswith("error:")]
  assert r.returncode == 1 and len(errors) == 1, r.stderr[-2000:]
  for field in ("loss.w=(1.0, 2.0)", "batch_size=0", "log_every_steps=0",
                "optim.warmup_steps=30: must end before total_steps=10"):
    assert field in errors[0], errors[0]
  assert "4 bad fields" in errors[0] and "Traceback" not in r.stderr
  assert not work.exists()


# --- names read from disk never become paths outside their folder ----------

_ESCAPES = ("../../x/victim", "/etc/victim", "a/../../victim", "..")


def _transforms(folder, name):
  path = folder / "transforms.json"
  path.write_text(json.dumps({"frames": [{
      "file_path": name, "transform_matrix": np.eye(4).tolist()}]}))
  return path


def _cambridge(folder, name):
  path = folder / "dataset_train.txt"
  path.write_text("Visual Landmark Dataset V1\nImageFile, Camera Position "
                  f"[X Y Z W P Q R]\n\n{name}.png 1 2 3 1 0 0 0\n")
  return path


def _colmap(folder, name):
  (folder / "cameras.txt").write_text("1 PINHOLE 16 16 10 10 8 8\n")
  (folder / "images.txt").write_text(f"1 1 0 0 0 0 0 0 1 {name}.jpg\n\n")
  (folder / "points3D.txt").write_text("")
  return folder


def _labels_csv(folder, name):
  path = folder / "train.csv"
  path.write_text(",".join(labels.HEADER) + f"\n{name},0,0,0,1,0,0,0,0,0,0\n")
  return path


@pytest.mark.parametrize("reader", [_transforms, _cambridge, _colmap,
                                    _labels_csv])
@pytest.mark.parametrize("name", _ESCAPES)
def test_a_pose_file_naming_a_path_outside_is_refused(tmp_path, reader, name):
  from posejax.scene import formats  # pylint: disable=g-import-not-at-top
  if reader is _transforms and "/" in name.strip("/") and ".." not in \
      name.rsplit("/", 1)[-1]:
    pytest.skip("transforms.json frames are named by the file's stem alone")
  if reader in (_cambridge, _colmap) and name == "..":
    pytest.skip("'...png' names a file, it does not leave the folder")
  path = reader(tmp_path, name)
  with pytest.raises(formats.FormatError, match="not a relative name") as e:
    formats.read_poses(path)
  assert str(path) in str(e.value)


@pytest.mark.parametrize("name", _ESCAPES)
def test_scene_names_naming_a_path_outside_are_refused(tmp_path, name):
  """split.json, labels/*.csv, frame paths and shard records."""
  from posejax.scene import scene_dir as sd  # pylint: disable=g-import-not-at-top
  (tmp_path / "scene.json").write_text("{}")
  (tmp_path / "split.json").write_text(json.dumps({"train": ["ok", name]}))
  scene = sd.SceneDir(tmp_path)
  with pytest.raises(sd.SceneError, match="split.json: image name"):
    scene.split  # pylint: disable=pointless-statement
  with pytest.raises(sd.SceneError, match="not a relative name"):
    scene.frame_path(name)
  with pytest.raises(labels.LabelsError, match=r"train\.csv:2: image name"):
    labels.read(_labels_csv(tmp_path, name))
  root = _shard_dir(tmp_path / "synth")
  manifest = json.loads((root / "manifest.json").read_text())
  manifest["splits"]["train"]["shards"][0]["files"]["images"] = name
  from posejax import atomic  # pylint: disable=g-import-not-at-top
  # A hostile manifest with a checksum that fits it.
  (root / "manifest.json").write_text(json.dumps(
      atomic.with_checksum(manifest)))
  with pytest.raises(shards.ShardError, match="manifest.json: image name"):
    shards.ShardedSplit(root, "train")
  record = root / "train" / "00000.json"
  rec = json.loads(record.read_text())
  rec["files"]["poses"] = name
  record.write_text(json.dumps(rec))
  assert not shards.shard_done(root, "train", 0)  # redone, not followed


def test_a_label_name_that_leaves_the_scene_writes_nothing_outside(
    tmp_path_factory, tmp_path):
  """The audit's case: labels/train.csv names a frame ../../x/victim; the
  dense build (synthesize's first step) read frames/<name>.jpg and wrote
  dense.tmp-*/textures/<name>.jpg over a file outside the scene."""
  from test_dense import make_room_dir  # pylint: disable=g-import-not-at-top
  scene = tmp_path / "deep" / "er" / "scene"
  make_room_dir(scene)
  victim = tmp_path / "deep" / "x" / "victim.jpg"
  victim.parent.mkdir(parents=True)
  victim.write_bytes(b"precious")
  csv_path = scene / "labels" / "train.csv"
  labels.sums_path(csv_path).unlink()  # as a user's own file would be
  text = csv_path.read_text().replace("train_000,", "../../x/victim,", 1)
  csv_path.write_text(text)
  (scene / "frames" / "train_000.jpg").rename(victim.with_name("v.jpg"))
  r = subprocess.run([sys.executable, "-m", "posejax.synthesize",
                      "--scene_dir", str(scene), "--preset", "tiny"],
                     cwd=REPO, capture_output=True, text=True, timeout=600)
  errors = [l for l in r.stderr.splitlines() if l.startswith("error:")]
  assert r.returncode != 0 and len(errors) == 1, r.stderr[-2000:]
  assert "train.csv:2" in errors[0] and "not a relative name" in errors[0]
  assert victim.read_bytes() == b"precious"
  assert not (scene / "dense").exists() and not list(scene.glob("dense.tmp*"))


@pytest.mark.parametrize("where,value", [((0, 3), "NaN"), ((2, 3), "Infinity"),
                                         ((1, 1), "NaN")])
def test_non_finite_imported_poses_are_named(tmp_path, where, value):
  """A NaN or inf in a transforms.json translation (the labels came out all
  NaN, prepare printed "median nan" and exited 0) or rotation (a raw
  LinAlgError)."""
  from posejax.scene import formats  # pylint: disable=g-import-not-at-top
  m = np.eye(4).tolist()
  frames = [{"file_path": f"images/{i:04d}.jpg", "transform_matrix": m}
            for i in range(3)]
  data = {"frames": frames}
  data["frames"][1] = {**frames[1], "transform_matrix": np.eye(4).tolist()}
  data["frames"][1]["transform_matrix"][where[0]][where[1]] = float("nan")
  path = tmp_path / "transforms.json"
  path.write_text(json.dumps(data).replace("NaN", value))
  with pytest.raises(formats.FormatError, match="'0001'.*NaN or infinite"):
    formats.read_poses(path)


def test_non_finite_or_impossible_scene_numbers_are_named(tmp_path):
  from posejax.scene import scene_dir as sd  # pylint: disable=g-import-not-at-top
  cam = {"width": 64, "height": 48, "fx": 50.0, "fy": 50.0, "cx": 32.0,
         "cy": 24.0}
  for field, value in (("fx", float("nan")), ("fy", -1.0),
                       ("width", 0), ("cx", float("inf"))):
    (tmp_path / "scene.json").write_text(json.dumps(
        {"pinhole": {**cam, field: value}}))
    with pytest.raises(sd.SceneError, match="scene.json: 'pinhole'"):
      sd.SceneDir(tmp_path).pinhole  # pylint: disable=expression-not-assigned
  # An edited shard camera disagrees with the pinhole it was made from.
  from posejax import imaging  # pylint: disable=g-import-not-at-top
  from posejax.camera import Pinhole  # pylint: disable=g-import-not-at-top
  shard = imaging.square_camera(Pinhole.from_dict(cam), 32).to_dict()
  meta = {"pinhole": cam, "shard_size": 32, "shard_camera": shard}
  (tmp_path / "scene.json").write_text(json.dumps(meta))
  assert sd.SceneDir(tmp_path).shard_camera.fx == shard["fx"]
  meta["shard_camera"] = {**shard, "fx": shard["fx"] * 1.1}
  (tmp_path / "scene.json").write_text(json.dumps(meta))
  with pytest.raises(sd.SceneError, match="disagrees with pinhole"):
    sd.SceneDir(tmp_path).shard_camera  # pylint: disable=expression-not-assigned


# --- full disks and read-only folders -----------------------------------------

@pytest.fixture
def tmpfs(tmp_path):
  """mount(size, ro) -> a small tmpfs under tmp_path; unmounted after."""
  import os  # pylint: disable=g-import-not-at-top
  mounted = []

  def mount(size: str = "3m", ro: bool = False):
    point = tmp_path / f"fs{len(mounted)}"
    point.mkdir()
    opts = f"size={size}" + (",ro" if ro else "")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs",
                        str(point)], capture_output=True, text=True,
                       check=False)
    if r.returncode:
      pytest.skip(f"cannot mount a tmpfs here ({r.stderr.strip()})")
    mounted.append(point)
    return point

  if os.geteuid() != 0:
    pytest.skip("mounting a small tmpfs needs root")
  yield mount
  for point in mounted:
    subprocess.run(["umount", str(point)], check=False)


def _one_error(r, code):
  errors = [l for l in r.stderr.splitlines() if l.startswith("error:")]
  assert r.returncode == code and len(errors) == 1, (
      r.returncode, r.stderr[-3000:])
  assert "Traceback" not in r.stderr, r.stderr[-3000:]
  return errors[0]


def test_a_full_disk_stops_training_at_its_first_failed_save(tmp_path, tmpfs):
  """Training into a full 3 MB tmpfs wrote thousands of lines of asyncio
  tracebacks and trained on past the failed save."""
  scene = make_scene(tmp_path / "scene", n_train=32, n_test=8)
  work = tmpfs("3m") / "w"
  r = run_train(["--config", f"configs/caffepose.py:preset=tiny,"
                 f"scene_dir={scene}", "--workdir", str(work),
                 "--config.total_steps=30", "--config.checkpoint_every_steps=5",
                 "--no_progress"])
  line = _one_error(r, 1)
  assert str(work / "checkpoints") in line and "MB free" in line, line
  assert len(r.stderr.splitlines()) < 40, r.stderr[-3000:]
  steps = [json.loads(l)["step"] for l in
           (work / "metrics.jsonl").read_text().splitlines()] if (
               work / "metrics.jsonl").exists() else []
  assert all(s <= 5 for s in steps), steps  # stopped at the first save


def test_read_only_outputs_are_one_line_naming_the_path(tmp_path, tmpfs):
  ro = tmpfs("1m", ro=True)
  scene = make_scene(tmp_path / "scene", n_train=16, n_test=8)
  r = run_train(["--config", f"configs/caffepose.py:preset=tiny,"
                 f"scene_dir={scene}", "--workdir", str(ro / "w"),
                 "--no_progress"], timeout=300)
  assert "Read-only file system" in _one_error(r, 1)
  r = subprocess.run([sys.executable, "-m", "posejax.prepare", "--scene",
                      "stadium", "--preset", "tiny", "--out", str(ro / "s")],
                     cwd=REPO, capture_output=True, text=True, timeout=300)
  line = _one_error(r, 2)
  assert str(ro) in line and "Read-only file system" in line, line


def test_a_flipped_byte_in_a_frame_is_named_by_the_dense_build(tmp_path):
  """A JPEG has no checksum of its own and decodes a flipped byte into a
  silently wrong picture; prepare's frames.sha256.json catches it where
  synthesize first reads the frames."""
  from posejax.scene import scene_dir as sd  # pylint: disable=g-import-not-at-top
  from posejax.synth import dense_config, stereo_views  # pylint: disable=g-import-not-at-top
  from test_dense import make_room_dir  # pylint: disable=g-import-not-at-top
  scene = make_room_dir(tmp_path / "room")
  sd.write_frame_sums(scene)
  assert len(stereo_views.load_views(scene, 64).names) == 16
  frame = scene / "frames" / "train_003.jpg"
  _flip_byte(frame, frame.stat().st_size // 2)
  with pytest.raises(dense_config.DenseError,
                     match="train_003.jpg: its checksum"):
    stereo_views.load_views(scene, 64)


def test_too_short_a_video_says_how_many_frames_posejax_needs(tmp_path):
  from posejax.scene import video  # pylint: disable=g-import-not-at-top
  import av  # pylint: disable=g-import-not-at-top
  path = tmp_path / "short.mp4"
  with av.open(str(path), "w") as c:
    s = c.add_stream("mpeg4", rate=3)
    s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
    for i in range(2):  # under the decoder's own floor of 3
      frame = av.VideoFrame.from_ndarray(
          np.full((48, 64, 3), 40 * i, np.uint8), format="rgb24")
      for packet in s.encode(frame):
        c.mux(packet)
    for packet in s.encode():
      c.mux(packet)
  r = subprocess.run([sys.executable, "-m", "posejax.prepare", "--video",
                      str(path), "--fps", "3", "--preset", "tiny", "--out",
                      str(tmp_path / "s")], cwd=REPO, capture_output=True,
                     text=True, timeout=300)
  line = _one_error(r, 2)
  assert "posejax needs at least 10" in line and "only 2 frames" in line, line


# --- the corruption matrix -------------------------------------------------------
#
# One flipped byte (XOR 0x01 at a third and, separately, at half of the file)
# in each kind of file the pipeline writes, then the stage that reads it
# next. Each run must end in an error naming the file or in the result an
# intact run gives; a run that exits 0 with another result is a silent
# wrong result, the one outcome not allowed. docs/reliability.md holds the
# table this prints.

def _largest(folder: pathlib.Path) -> pathlib.Path:
  return max((p for p in folder.rglob("*") if p.is_file()),
             key=lambda p: p.stat().st_size)


# (kind, file in the tiny demo's folder, the stage run next)
_MATRIX = [
    ("scene.json", lambda d: d / "scene/scene.json", "synthesize"),
    ("split.json", lambda d: d / "scene/split.json", "synthesize"),
    ("labels CSV", lambda d: d / "scene/labels/train.csv", "synthesize"),
    ("points.ply", lambda d: d / "scene/points.ply", "synthesize"),
    ("frame JPEG", lambda d: d / "scene/frames/frame_000000.jpg",
     "synthesize, dense model rebuilt"),
    ("frames.sha256.json", lambda d: d / "scene/frames.sha256.json",
     "synthesize, dense model rebuilt"),
    ("dense model.npz", lambda d: d / "scene/dense/model.npz", "synthesize"),
    ("dense.json", lambda d: d / "scene/dense/dense.json", "synthesize"),
    ("shard images", lambda d: d / "scene/shards/testA/00000.images.npy",
     "evaluate"),
    ("shard poses", lambda d: d / "scene/shards/testA/00000.poses.npy",
     "evaluate"),
    ("shard names", lambda d: d / "scene/shards/testA/00000.names.npy",
     "evaluate"),
    ("shard manifest", lambda d: d / "scene/shards/manifest.json", "evaluate"),
    ("synth shard record", lambda d: d / "scene/synth/tiny/train/00000.json",
     "synthesize, resumed"),
    ("synth manifest", lambda d: d / "scene/synth/tiny/manifest.json",
     "evaluate testB"),
    ("config.json", lambda d: d / "googlepose_dagger/config.json", "evaluate"),
    ("mean.json", lambda d: d / "googlepose_dagger/mean.json", "evaluate"),
    ("localizer.json", lambda d: d / "googlepose_dagger/localizer.json",
     "predict --workdir"),
    ("checkpoint data", lambda d: _largest(
        d / "googlepose_dagger/checkpoints/30/params/d"), "evaluate"),
    ("checkpoint metadata", lambda d: d /
     "googlepose_dagger/checkpoints/30/params/_METADATA", "evaluate"),
    ("checkpoint step metadata", lambda d: d /
     "googlepose_dagger/checkpoints/30/_CHECKPOINT_METADATA", "evaluate"),
    ("checkpoint sums", lambda d: d / "googlepose_dagger/checkpoint_sums/30.json",
     "evaluate"),
    ("metrics.jsonl", lambda d: d / "googlepose_dagger/metrics.jsonl",
     "train, resumed"),
    ("exported localizer", lambda d: d / "googlepose_dagger.posejax",
     "predict --model"),
]


def _synth_sums(synth: pathlib.Path):
  """Per shard: the poses' and names' checksums, and the images. Rendering
  differs between processes in a few pixels by a few levels (Mesa llvmpipe,
  also with LP_NUM_THREADS=0), so images are compared within that."""
  m = json.loads((synth / "manifest.json").read_text())
  return {s: [(r["sha256"]["poses"], r["sha256"]["names"],
               np.load(synth / s / r["files"]["images"]))
              for r in v["shards"]] for s, v in m["splits"].items()}


def _same(a, b) -> bool:
  if isinstance(a, dict) and isinstance(b, dict):
    if a.keys() != b.keys():
      return False
    for split in a:
      if len(a[split]) != len(b[split]):
        return False
      for (pa, na, ia), (pb, nb, ib) in zip(a[split], b[split]):
        if pa != pb or na != nb or ia.shape != ib.shape:
          return False
        # Between intact runs: 0.01-0.02 % of the pixel values, by up to 7.
        if (ia != ib).mean() > 2e-3:
          return False
    return True
  return a == b


class _Stages:
  """Runs a stage on the demo and reduces what it gave to a comparable
  value; `reference` is that value on intact files."""

  def __init__(self, demo: pathlib.Path, tmp: pathlib.Path):
    self.demo, self.tmp, self.n = demo, tmp, 0
    self.queries = tmp / "queries"
    self.queries.mkdir()
    for name in sorted(p.name for p in (demo / "scene/frames").glob("*.jpg"))[:4]:
      shutil.copy(demo / "scene/frames" / name, self.queries / name)
    self.reference = {}

  def _cli(self, *args):
    return subprocess.run([sys.executable, "-m", *map(str, args)], cwd=REPO,
                          capture_output=True, text=True, timeout=900)

  def run(self, stage: str):
    """(completed process, value or None)."""
    self.n += 1
    w = self.demo / "googlepose_dagger"
    if stage.startswith("synthesize"):
      scene = self.demo / "scene"
      name = f"matrix{self.n}"
      if "rebuilt" in stage:  # a copy without its dense model
        scene = self.tmp / f"scene{self.n}"
        shutil.copytree(self.demo / "scene", scene, ignore=shutil.ignore_patterns(
            "dense", "dense.lock", "synth", "fidelity"))
      if "resumed" in stage:
        name = "tiny"
      r = self._cli("posejax.synthesize", "--scene_dir", scene, "--preset",
                    "tiny", "--name", name)
      value = _synth_sums(scene / "synth" / name) if not r.returncode else None
      if scene != self.demo / "scene":
        shutil.rmtree(scene)
      elif name != "tiny":
        shutil.rmtree(scene / "synth" / name, ignore_errors=True)
      return r, value
    if stage.startswith("evaluate"):
      split = "testB" if "testB" in stage else "testA"
      out = w / "eval" / f"{split}.csv"
      out.unlink(missing_ok=True)
      r = self._cli("posejax.evaluate", "--workdir", w, "--split", split)
      return r, (out.read_text() if not r.returncode else None)
    if stage.startswith("predict"):
      src = (["--workdir", w] if "workdir" in stage
             else ["--model", self.demo / "googlepose_dagger.posejax"])
      out = self.tmp / f"p{self.n}.csv"
      r = self._cli("posejax.predict", *src, *sorted(self.queries.iterdir()),
                    "--out", out)
      return r, (out.read_text() if not r.returncode else None)
    if stage.startswith("train"):
      config = json.loads((w / "config.json").read_text())
      spec = (f"configs/googlepose.py:preset=tiny,scene_dir={config['scene_dir']}"
              ",real_fraction=0.5")
      r = run_train(["--config", spec, "--workdir", str(w), "--no_progress"])
      value = None
      if not r.returncode:
        params, step = _params(w)
        import jax  # pylint: disable=g-import-not-at-top
        value = (step, [np.asarray(x).tobytes() for x in
                        jax.tree.leaves(params)])
      return r, value
    raise ValueError(stage)


def _names(r, path: pathlib.Path) -> bool:
  errors = [l for l in r.stderr.splitlines() if l.startswith("error:")]
  return (len(errors) == 1 and path.name in errors[0]
          and "Traceback" not in r.stderr)


@pytest.fixture(scope="module")
def tiny_demo(tmp_path_factory):
  out = tmp_path_factory.mktemp("matrix") / "demo"
  r = subprocess.run([sys.executable, "-m", "posejax.demo", "--out", str(out),
                      "--preset", "tiny"], cwd=REPO, capture_output=True,
                     text=True, timeout=1200)
  assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
  return out


@pytest.mark.slow
def test_one_flipped_byte_in_any_file_is_an_error_or_the_right_answer(
    tiny_demo, tmp_path, capsys):
  stages = _Stages(tiny_demo, tmp_path)
  reference = {}
  for stage in sorted({s for _, _, s in _MATRIX}):
    r, value = stages.run(stage)
    assert r.returncode == 0 and value is not None, (stage, r.stderr[-2000:])
    reference[stage] = value
  rows, silent = [], []
  for kind, where, stage in _MATRIX:
    path = where(tiny_demo)
    original = path.read_bytes()
    outcomes = []
    for at in (len(original) // 3, len(original) // 2):
      damaged = bytearray(original)
      damaged[at] ^= 0x01
      path.write_bytes(bytes(damaged))
      try:
        r, value = stages.run(stage)
      finally:
        path.write_bytes(original)
      if r.returncode and _names(r, path):
        line = [l for l in r.stderr.splitlines() if l.startswith("error:")][0]
        said = line.split(path.name, 1)[-1].lstrip(":; ").replace("|", "/")
        outcomes.append(f"error naming it: {said[:90]}")
      elif not r.returncode and _same(value, reference[stage]):
        outcomes.append("same result as intact")
      else:
        outcomes.append(f"SILENT WRONG (rc {r.returncode}): "
                        f"{r.stderr.strip()[-200:]}")
        silent.append((kind, at))
    rows.append(f"| {kind} | `{path.relative_to(tiny_demo)}` | {stage} | "
                + " | ".join(outcomes) + " |")
  table = "\n".join(["| file | path (tiny demo) | next stage | byte at 1/3 | "
                     "byte at 1/2 |", "|---|---|---|---|---|", *rows])
  (tmp_path.parent / "corruption_matrix.md").write_text(table + "\n")
  with capsys.disabled():
    print("\n" + table)
  assert not silent, table


def test_prepare_refuses_non_finite_imported_poses_in_one_line(tmp_path):
  from PIL import Image  # pylint: disable=g-import-not-at-top
  images = tmp_path / "images"
  images.mkdir()
  frames = []
  for i in range(12):
    Image.fromarray(np.full((48, 64, 3), 10 * i, np.uint8)).save(
        images / f"{i:04d}.jpg")
    m = np.eye(4)
    m[0, 3] = 0.3 * i
    frames.append({"file_path": f"images/{i:04d}.jpg",
                   "transform_matrix": m.tolist()})
  frames[5]["transform_matrix"][1][3] = float("nan")
  (tmp_path / "transforms.json").write_text(json.dumps(
      {"fl_x": 60, "w": 64, "h": 48, "frames": frames}))
  out = tmp_path / "scene"
  r = subprocess.run([sys.executable, "-m", "posejax.prepare", "--images",
                      str(images), "--poses", str(tmp_path / "transforms.json"),
                      "--preset", "tiny", "--out", str(out)], cwd=REPO,
                     capture_output=True, text=True, timeout=300)
  line = _one_error(r, 2)
  assert "transforms.json" in line and "'0005'" in line and "NaN" in line
  assert not out.exists() and not list(tmp_path.glob("scene.partial*"))


def test_evaluate_names_a_flipped_pose_shard_and_a_torn_mean(tmp_path):
  """A flipped byte in a testA pose shard changed evaluate's score (1.060
  -> 0.837 m) with rc 0; a torn mean.json was reported without its path."""
  from test_localizer import make_workdir  # pylint: disable=g-import-not-at-top
  scene = make_scene(tmp_path / "scene", n_train=16, n_test=8)
  work = make_workdir(tmp_path, scene)
  r = subprocess.run([sys.executable, "-m", "posejax.evaluate", "--workdir",
                      str(work)], cwd=REPO, capture_output=True, text=True)
  assert r.returncode == 0, r.stderr[-2000:]
  poses = scene / "shards" / "testA" / "00000.poses.npy"
  _flip_byte(poses, poses.stat().st_size - 10)
  (work / "eval" / "testA.json").unlink()
  r = subprocess.run([sys.executable, "-m", "posejax.evaluate", "--workdir",
                      str(work)], cwd=REPO, capture_output=True, text=True)
  line = _one_error(r, 2)
  assert "00000.poses.npy" in line and "checksum" in line, line
  assert not (work / "eval" / "testA.json").exists()
  _flip_byte(poses, poses.stat().st_size - 10)  # repaired
  mean = work / "mean.json"
  mean.write_text(mean.read_text()[:40])
  from posejax.training import input_pipeline  # pylint: disable=g-import-not-at-top
  with pytest.raises(input_pipeline.DataError, match="mean.json: unreadable"):
    input_pipeline.load_or_compute_stats(work, {}, "pose7sc")


def test_a_full_disk_under_sfm_is_said_in_the_last_line(tmp_path, tmpfs):
  """COLMAP aborts its process on a full disk (SQLite "database or disk is
  full"); prepare ended in a BrokenProcessPool traceback."""
  out = tmpfs("2m") / "s"
  r = subprocess.run([sys.executable, "-m", "posejax.prepare", "--scene",
                      "stadium", "--preset", "tiny", "--out", str(out)],
                     cwd=REPO, capture_output=True, text=True, timeout=300)
  line = _one_error(r, 2)
  assert "the disk is full" in line, line
  assert not out.exists() and not list(out.parent.glob("s.partial-*"))
