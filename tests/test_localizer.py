"""A trained localizer as one file: export, load, predict, ONNX.

The workdirs here are what posejax.train writes at its start (config.json,
mean.json from the scene's shards, localizer.json) plus one real orbax
checkpoint of freshly initialized weights: what is tested is the file, the
query preparation and the runtimes agreeing, for which trained weights add
nothing but minutes (tests/test_evaluate.py's tiny demo exports a trained
one)."""

from __future__ import annotations

import json
import pathlib
import shutil
import struct
import subprocess
import sys

import jax
import numpy as np
import pytest
from PIL import Image

import posejax
from posejax import configlib, geometry, imaging, localizer, poses, shards
from posejax.camera import Pinhole
from posejax.models import xla_cpu
from posejax.scene import fitting
from posejax.training import inference, input_pipeline, losses, preprocessing
from posejax.training.checkpointing import Checkpointer
from posejax import models
import test_train as tt

REPO = pathlib.Path(__file__).resolve().parents[1]
SIZE = 64  # shard size of test_train.make_scene


def make_workdir(root: pathlib.Path, scene: pathlib.Path, name="googlepose",
                 overrides=()) -> pathlib.Path:
  """A workdir as train writes it, with one checkpoint (step 1)."""
  work = root / "work"
  config = configlib.load(f"configs/{name}.py:preset=tiny", [
      ("scene_dir", str(scene)), ("data.crop", "56"), *overrides])
  kind = losses.target_kind(config.loss)
  work.mkdir(parents=True)
  (work / "config.json").write_text(configlib.to_json(config))
  stats = input_pipeline.load_or_compute_stats(
      work, input_pipeline.train_sources(config), kind, config.model,
      config.data.get("mean", ()))
  inference.write_facts(work, scene)
  model = models.build(config.model, kind)
  side = preprocessing.net_side(config)
  variables = xla_cpu.init_variables(model, (1, side, side, 3), 0)
  ckpt = Checkpointer(work / "checkpoints", 1, 2)
  ckpt.save(1, variables, [np.zeros((), np.int32)], {"next_batch": 1},
            force=True)
  ckpt.wait()
  ckpt.close()
  assert stats["mean"]
  return work


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
  """(scene, workdir, exported file) with GoogLePose-dagger's tiny recipe
  (anchors and target normalization included)."""
  root = tmp_path_factory.mktemp("loc")
  scene = tt.make_scene(root / "scene")
  work = make_workdir(root, scene)
  path = root / "stadium.posejax"
  localizer.Localizer.from_workdir(work).save(path)
  return scene, work, path


def _frames(scene, n=8):
  split = shards.ShardedSplit(scene / "shards", "testA")
  return np.stack([split[i]["image"] for i in range(n)])


def test_the_file_predicts_what_the_workdir_does(trained, tmp_path):
  scene, work, path = trained
  from_work = localizer.Localizer.from_workdir(work)
  loc = posejax.load(path)
  images = _frames(scene)
  want = from_work.predictor(images)
  got = loc.predict(list(images))
  np.testing.assert_array_equal(got.rows, want)
  assert got.names == [f"image_{i:06d}" for i in range(8)]
  assert got.positions.shape == (8, 3) and got.euler_deg.shape == (8, 3)
  np.testing.assert_allclose(np.linalg.norm(got.quaternions, axis=1), 1,
                             atol=1e-9)
  assert loc.step == 1 and loc.image_size == SIZE
  assert loc.config.model.name == "googlenet" and loc.num_params > 0
  # Files on disk through the same preparation as the shards' images.
  files = []
  for i, im in enumerate(images):
    files.append(tmp_path / f"q{i}.png")
    Image.fromarray(im).save(files[-1])
  np.testing.assert_array_equal(loc.predict(files).rows, want)
  loc.predict(files).to_csv(tmp_path / "p.csv")
  from posejax.scene import labels  # pylint: disable=g-import-not-at-top
  names, rows = labels.read(tmp_path / "p.csv")
  assert names == [f.name for f in files]
  np.testing.assert_allclose(rows, want, atol=1e-6)


def test_a_workdir_and_its_file_need_no_scene_directory(trained, tmp_path):
  scene, work, path = trained
  moved = tmp_path / "elsewhere"
  shutil.copytree(work, tmp_path / "work")
  img = tmp_path / "q.png"
  Image.fromarray(_frames(scene, 1)[0]).save(img)
  want = localizer.Localizer.from_workdir(work).predict([img]).rows
  shutil.move(str(scene), str(moved))
  try:
    for source in (["--workdir", str(tmp_path / "work")],
                   ["--model", str(path)]):
      out = tmp_path / "p.csv"
      res = subprocess.run([sys.executable, "-m", "posejax.predict", *source,
                            str(img), "--out", str(out)], cwd=REPO,
                           capture_output=True, text=True, check=False)
      assert res.returncode == 0, res.stderr[-2000:]
      from posejax.scene import labels  # pylint: disable=g-import-not-at-top
      np.testing.assert_allclose(labels.read(out)[1], want, atol=1e-6)
  finally:
    shutil.move(str(moved), str(scene))


def _cli(module, *args):
  return subprocess.run([sys.executable, "-m", module, *map(str, args)],
                        cwd=REPO, capture_output=True, text=True, check=False)


def _one_line_error(res, *says):
  assert res.returncode == 2, res.stdout + res.stderr
  errors = [l for l in res.stderr.splitlines() if l.startswith("error:")]
  assert len(errors) == 1, res.stderr[-2000:]
  assert "Traceback" not in res.stderr, res.stderr[-2000:]
  for s in says:
    assert s in errors[0], errors[0]


def test_every_bad_file_is_one_line_naming_it(trained, tmp_path):
  _, _, path = trained
  data = path.read_bytes()
  head = len(localizer.MAGIC)
  version = struct.unpack("<I", data[head:head + 4])[0]
  cases = {
      "truncated_header.posejax": (data[:head + 10], "truncated"),
      "truncated.posejax": (data[:len(data) // 2], "truncated"),
      "newer.posejax": (data[:head] + struct.pack("<I", version + 1)
                        + data[head + 4:], "format version 2"),
      "flipped.posejax": (data[:-100] + bytes([data[-100] ^ 0x10])
                          + data[-99:], "checksum mismatch"),
      "flipped_sum.posejax": (data[:head + 20] + bytes([data[head + 20] ^ 1])
                              + data[head + 21:], "checksum mismatch"),
      "joined.posejax": (data + b"x", "past the end"),
      "photo.jpg": (b"\xff\xd8\xff\xe0" + b"\0" * 64, "not a posejax localizer"),
      "empty.posejax": (b"", "not a posejax localizer"),
  }
  img = tmp_path / "q.png"
  Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(img)
  for name, (content, says) in cases.items():
    bad = tmp_path / name
    bad.write_bytes(content)
    with pytest.raises(localizer.LocalizerError, match=says) as e:
      posejax.load(bad)
    assert str(bad) in str(e.value)
  # The CLIs: one line, exit 2, nothing written.
  for name in ("truncated.posejax", "flipped.posejax", "photo.jpg"):
    bad = tmp_path / name
    out = tmp_path / "p.csv"
    _one_line_error(_cli("posejax.predict", "--model", bad, img, "--out", out),
                    str(bad), cases[name][1])
    assert not out.exists()
    _one_line_error(_cli("posejax.export", "--info", bad), str(bad))
    _one_line_error(_cli("posejax.export", "--model", bad, "--format", "onnx",
                         "--out", tmp_path / "m.onnx"), str(bad))
    assert not (tmp_path / "m.onnx").exists()
  _one_line_error(_cli("posejax.predict", "--model", tmp_path / "none.posejax",
                       img, "--out", out), "no such file")


def test_nan_weights_are_refused_by_name(trained, tmp_path):
  _, work, _ = trained
  loc = localizer.Localizer.from_workdir(work)
  leaves, tree = jax.tree.flatten(loc.variables)
  leaves[0] = np.full_like(leaves[0], np.nan)
  bad = localizer.Localizer(loc.config, jax.tree.unflatten(tree, leaves),
                            loc.stats, loc.facts, 1, "bad")
  bad.save(tmp_path / "nan.posejax")
  with pytest.raises(localizer.LocalizerError, match="NaN or inf"):
    posejax.load(tmp_path / "nan.posejax")


def test_any_mode_and_size_is_prepared_like_the_shards(trained, tmp_path):
  _, _, path = trained
  loc = posejax.load(path)
  rng = np.random.default_rng(0)
  rgb = rng.integers(0, 256, (48, 80, 3), np.uint8)
  want = imaging.square_image(rgb, SIZE)
  np.testing.assert_array_equal(loc.prepare(rgb), want)
  rgba = np.concatenate([rgb, np.full((48, 80, 1), 7, np.uint8)], -1)
  Image.fromarray(rgba).save(tmp_path / "a.png")
  np.testing.assert_array_equal(loc.prepare(tmp_path / "a.png"), want)
  np.testing.assert_array_equal(loc.prepare(Image.fromarray(rgba)), want)
  # 16-bit grey: scaled to 8 bits, not clipped to white.
  grey16 = (rng.integers(0, 256, (48, 80)) * 257).astype(np.uint16)
  Image.fromarray(grey16).save(tmp_path / "g16.png")
  assert Image.open(tmp_path / "g16.png").mode.startswith("I;16")
  grey8 = (grey16 // 257).astype(np.uint8)
  want_grey = imaging.square_image(np.repeat(grey8[..., None], 3, -1), SIZE)
  np.testing.assert_array_equal(loc.prepare(tmp_path / "g16.png"), want_grey)
  np.testing.assert_array_equal(loc.prepare(grey16), want_grey)
  np.testing.assert_array_equal(loc.prepare(grey8 / 255.0), want_grey)
  Image.fromarray(grey8).convert("P").save(tmp_path / "p.png")
  np.testing.assert_array_equal(loc.prepare(tmp_path / "p.png"), want_grey)
  for bad, says in ((np.zeros((4, 4, 2), np.uint8), "not an image"),
                    (np.full((4, 4), np.nan), "NaN")):
    with pytest.raises(imaging.ImageError, match=says):
      loc.prepare(bad)
  (tmp_path / "bad.jpg").write_text("not an image")
  with pytest.raises(imaging.ImageError, match="bad.jpg: cannot read"):
    loc.prepare(tmp_path / "bad.jpg")


def test_a_distorted_camera_is_undistorted_first(trained, tmp_path):
  """A SIMPLE_RADIAL capture camera: a raw frame goes through prepare's own
  undistortion map (imaging.undistort_map) before the square resize, at its
  size or any size of the same shape; another shape is only squared."""
  _, work, _ = trained
  base = localizer.Localizer.from_workdir(work)
  camera = {"model": "SIMPLE_RADIAL", "width": 160, "height": 120,
            "params": [150.0, 80.0, 60.0, -0.08]}
  pin = Pinhole(156, 116, 150.0, 150.0, 78.0, 58.0)
  loc = localizer.Localizer(base.config, base.variables, base.stats,
                            {**base.facts, "camera": camera,
                             "pinhole": pin.to_dict()}, 1, "test")
  yy, xx = np.mgrid[0:120, 0:160]
  raw = np.stack([(xx * 1.6) % 256, (yy * 2.1) % 256, (xx + yy) % 256],
                 -1).astype(np.uint8)
  umap = imaging.undistort_map(camera, pin)
  want = imaging.square_image(imaging.undistort(raw, umap), SIZE)
  np.testing.assert_array_equal(loc.prepare(raw), want)
  assert np.abs(imaging.square_image(raw, SIZE).astype(int) - want).mean() > 1
  half = np.asarray(Image.fromarray(raw).resize((80, 60), Image.BILINEAR))
  assert np.abs(loc.prepare(half).astype(int) - want).mean() < 8
  with pytest.warns(UserWarning, match="not the 160x120 capture camera"):
    np.testing.assert_array_equal(loc.prepare(raw[:, :120]),
                                  imaging.square_image(raw[:, :120], SIZE))


def test_poses_in_the_imported_frame(trained):
  """Rows in a levelled scene's frame -> the imported poses' frame by the
  rotation prepare kept; a scene without imported poses says so."""
  _, work, _ = trained
  base = localizer.Localizer.from_workdir(work)
  rng = np.random.default_rng(0)
  turn = fitting.rotation_between([0, 0, 1], [0, -1, 0])  # imported: y up
  r_imp = geometry.random_rotations(4, rng)
  p_imp = rng.normal(size=(4, 3))
  rows = geometry.label_from_pose(turn.T @ r_imp, p_imp @ turn)
  loc = localizer.Localizer(base.config, base.variables, base.stats,
                            {**base.facts, "rotation_scene_from_imported":
                             turn.T.tolist()}, 1, "test")
  got = loc.in_frame(poses.Poses(list("abcd"), rows), "imported")
  assert got.frame == "imported"
  r_got, p_got = geometry.pose_from_label(got.rows)
  np.testing.assert_allclose(p_got, p_imp, atol=1e-9)
  assert geometry.rotation_error_deg(r_got, r_imp).max() < 1e-6
  with pytest.raises(localizer.LocalizerError, match="not prepared with"):
    base.in_frame(poses.Poses(list("abcd"), rows), "imported")


def test_onnx_agrees_with_jax(trained, tmp_path):
  """Within 1e-4 m and 1e-2 deg. Freshly initialized, the heads' float32
  rounding (1e-5 of a unit, ONNX Runtime's conv summing in another order
  than XLA's) is scaled by the targets' spread, here a whole turn of yaw
  (std ~100 deg), to 1e-3 deg; the tiny demo test's trained model meets
  1e-4 deg."""
  pytest.importorskip("jax2onnx")
  from posejax import onnx_export  # pylint: disable=g-import-not-at-top
  scene, _, path = trained
  out = tmp_path / "m.onnx"
  res = _cli("posejax.export", "--model", path, "--format", "onnx", "--out",
             out, "--batch", 4)
  assert res.returncode == 0, res.stderr[-3000:]
  images = _frames(scene)
  want = posejax.load(path).predictor(images)
  session = onnx_export.OnnxLocalizer(out)
  assert session.batch == 4 and session.meta["scene"]["image_size"] == SIZE
  got = session(images[:7])  # a last call padded to the batch
  np.testing.assert_allclose(got[:, :3], want[:7, :3], atol=1e-4)
  r_got, _ = geometry.pose_from_label(got.astype(np.float64))
  r_want, _ = geometry.pose_from_label(want[:7])
  assert geometry.rotation_error_deg(r_got, r_want).max() < 1e-2


def test_a_corrupt_checkpoint_is_one_line_naming_its_file(trained, tmp_path):
  """One flipped byte in the workdir's only checkpoint: predict and export
  name the file (the sums recorded at save time), and write nothing."""
  _, work, _ = trained
  bad = tmp_path / "work"
  shutil.copytree(work, bad)
  files = [p for p in (bad / "checkpoints" / "1" / "params").rglob("*")
           if p.is_file()]
  big = max(files, key=lambda p: p.stat().st_size)
  data = bytearray(big.read_bytes())
  data[len(data) // 2] ^= 0x20
  big.write_bytes(bytes(data))
  img = tmp_path / "q.png"
  Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(img)
  out = tmp_path / "p.csv"
  _one_line_error(_cli("posejax.predict", "--workdir", bad, img, "--out", out),
                  big.name, "no intact checkpoint")
  assert not out.exists()
  _one_line_error(_cli("posejax.export", "--workdir", bad, "--out",
                       tmp_path / "x.posejax"), big.name)
  assert not (tmp_path / "x.posejax").exists()
