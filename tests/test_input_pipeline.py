"""The input pipeline: a seeded, resumable stream with the paper's
preprocessing, real/synth mixing and per-process sharding."""

from __future__ import annotations

import sys
import pathlib

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))
import test_train as tt  # pylint: disable=wrong-import-position

from posejax import configlib  # pylint: disable=wrong-import-position
from posejax.training import input_pipeline, preprocessing  # pylint: disable=wrong-import-position


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
  return tt.make_scene(tmp_path_factory.mktemp("scene"), n_train=24)


def _config(scene, **overrides):
  c = configlib.load(f"configs/googlepose.py:preset=tiny,scene_dir={scene}",
                     [(k, str(v)) for k, v in overrides.items()])
  return c


def test_stream_is_a_function_of_seed_and_index(scene):
  c = _config(scene, **{"data.real_fraction": 0.5})
  sources = input_pipeline.train_sources(c)
  ds = input_pipeline.train_dataset(c, sources, [100.0, 110.0, 120.0])
  it = input_pipeline.iterate(ds, 0, 2)
  first = [next(it) for _ in range(6)]
  resumed = input_pipeline.iterate(ds, 3, 1)
  for b in range(3, 6):
    again = next(resumed)
    np.testing.assert_array_equal(again["image"], first[b]["image"])
    np.testing.assert_array_equal(again["pose"], first[b]["pose"])
  assert first[0]["image"].shape == (8, c.data.crop, c.data.crop, 3)
  other = input_pipeline.train_dataset(_config(scene, seed=1, **{
      "data.real_fraction": 0.5}), sources, [100.0, 110.0, 120.0])
  assert not np.array_equal(other[0]["pose"], first[0]["pose"])


def test_every_epoch_visits_each_image_once(scene):
  c = _config(scene, **{"data.real_fraction": 1.0})
  sources = input_pipeline.train_sources(c)
  assert list(sources) == ["real"]
  ds = input_pipeline.train_dataset(c, sources, [0.0, 0.0, 0.0])
  poses = np.concatenate([ds[b]["pose"] for b in range(3)])  # 24 = 3 x 8
  truth = sources["real"].all_poses()
  assert sorted(map(tuple, poses.round(5))) == sorted(map(tuple, truth.round(5)))


def test_real_every_keeps_every_kth_frame_and_its_statistics(scene):
  c = _config(scene, **{"data.real_fraction": 1.0, "data.real_every": 5})
  real = input_pipeline.train_sources(c)["real"]
  full = input_pipeline.train_sources(_config(scene, **{
      "data.real_fraction": 1.0}))["real"]
  assert len(real) == 5  # frames 0, 5, 10, 15, 20 of 24
  np.testing.assert_array_equal(real.all_poses(), full.all_poses()[::5])
  np.testing.assert_array_equal(real[4]["image"], full[20]["image"])
  assert real.all_names() == full.all_names()[::5]
  with pytest.raises(IndexError):
    real[5]  # pylint: disable=pointless-statement
  ds = input_pipeline.train_dataset(c, {"real": real}, [0.0, 0.0, 0.0])
  poses = np.concatenate([ds[b]["pose"] for b in range(5)])  # 5 epochs of 8
  assert {tuple(p) for p in poses.round(5)} == {
      tuple(p) for p in real.all_poses().round(5)}
  with pytest.raises(input_pipeline.DataError, match="data.real_every"):
    input_pipeline.train_sources(_config(scene, **{
        "data.real_fraction": 1.0, "data.real_every": 0}))


def test_mixing_ratio_and_process_shards(scene):
  c = _config(scene, **{"data.real_fraction": 0.25})
  sources = input_pipeline.train_sources(c)
  real = {tuple(r) for r in sources["real"].all_poses().round(5)}
  ds = input_pipeline.train_dataset(c, sources, [0.0, 0.0, 0.0])
  poses = np.concatenate([ds[b]["pose"] for b in range(16)])
  frac = np.mean([tuple(p) in real for p in poses.round(5)])
  assert frac == pytest.approx(0.25, abs=0.05)


def test_real_tail_steps_end_the_run_on_real_frames_only(scene):
  """Batches total - N onwards are real frames; those before are the mix,
  unchanged; synthesized-only runs load the real frames for their tail."""
  for frac in (0.25, 0.0):
    c = _config(scene, **{"data.real_fraction": frac,
                          "data.real_tail_steps": 4})
    sources = input_pipeline.train_sources(c)
    assert set(sources) == {"real", "synth"}
    real = {tuple(r) for r in sources["real"].all_poses().round(5)}
    ds = input_pipeline.train_dataset(c, sources, [0.0] * 3, total_steps=10)
    plain = input_pipeline.train_dataset(_config(
        scene, **{"data.real_fraction": frac}), sources, [0.0] * 3)
    head = np.concatenate([ds[b]["pose"] for b in range(6)])
    np.testing.assert_array_equal(
        head, np.concatenate([plain[b]["pose"] for b in range(6)]))
    in_real = [tuple(p) in real for p in head.round(5)]
    assert (not any(in_real)) if frac == 0 else 0 < np.mean(in_real) < 0.6
    tail = np.concatenate([ds[b]["pose"] for b in range(6, 10)])
    assert all(tuple(p) in real for p in tail.round(5))
    # 32 rows from 24 frames: one epoch and a bit, every frame seen
    assert {tuple(p) for p in tail.round(5)} == real
  with pytest.raises(input_pipeline.DataError, match="real_tail_steps=12"):
    input_pipeline.train_dataset(_config(scene, **{
        "data.real_fraction": 0.5, "data.real_tail_steps": 12}), sources,
                                 [0.0] * 3, total_steps=10)
  with pytest.raises(input_pipeline.DataError, match="needs synthesized"):
    c = _config(scene, **{"data.real_fraction": 1.0,
                          "data.real_tail_steps": 4})
    input_pipeline.train_dataset(c, input_pipeline.train_sources(c),
                                 [0.0] * 3, total_steps=10)


def test_process_parts_assemble_the_one_process_batch(scene):
  """Each process reads its contiguous rows of every global batch, with the
  photometric jitter seeded as in one process, so the global batch the
  processes assemble equals the 1-process batch row for row."""
  c = _config(scene, **{"data.real_fraction": 0.25, "data.photometric": 0.3})
  sources = input_pipeline.train_sources(c)
  whole = input_pipeline.train_dataset(c, sources, [0.0] * 3)
  parts = [input_pipeline.train_dataset(c, sources, [0.0] * 3, i, 2)
           for i in (0, 1)]
  for b in (0, 5, 37):
    assert parts[0][b]["image"].shape[0] == c.batch_size // 2
    for key in ("image", "pose"):
      np.testing.assert_array_equal(
          np.concatenate([parts[0][b][key], parts[1][b][key]]), whole[b][key])
  resumed = input_pipeline.iterate(parts[1], 5, 1)
  np.testing.assert_array_equal(next(resumed)["pose"], parts[1][5]["pose"])
  with pytest.raises(input_pipeline.DataError, match="does not split"):
    input_pipeline.train_dataset(c, sources, [0.0] * 3, 0, 3)


def test_center_crop_and_mean_subtraction():
  img = np.arange(6 * 6 * 3, dtype=np.uint8).reshape(6, 6, 3)
  crop = preprocessing.center_crop(img, 4)
  np.testing.assert_array_equal(crop, img[1:5, 1:5])
  x = preprocessing.normalize(crop, [1.0, 2.0, 3.0], (2.0, 2.0, 2.0))
  np.testing.assert_allclose(x[0, 0], (crop[0, 0] - [1, 2, 3]) / 2)
  with pytest.raises(input_pipeline.DataError, match="larger"):
    preprocessing.center_crop(img, 8)


def test_resize_is_pils_antialiased_bilinear():
  from PIL import Image  # pylint: disable=g-import-not-at-top
  rng = np.random.default_rng(0)
  img = rng.uniform(0, 255, (112, 112, 3)).astype(np.float32)
  for side in (84, 56, 150):
    ours = preprocessing.resize_square(img, side)
    pil = np.stack([np.asarray(Image.fromarray(img[..., c], mode="F").resize(
        (side, side), Image.Resampling.BILINEAR)) for c in range(3)], -1)
    np.testing.assert_allclose(ours, pil, atol=1e-3)
  w = preprocessing.resize_weights(112, 84)
  np.testing.assert_allclose(w.sum(axis=1), 1, rtol=1e-6)


def test_input_size_resizes_the_crop_the_net_sees(scene):
  c = _config(scene, **{"data.real_fraction": 1.0, "data.input_size": 40})
  sources = input_pipeline.train_sources(c)
  batch = input_pipeline.train_dataset(c, sources, [0.0, 0.0, 0.0])[0]
  assert batch["image"].shape == (8, 40, 40, 3)
  plain = input_pipeline.train_dataset(_config(scene, **{
      "data.real_fraction": 1.0}), sources, [0.0, 0.0, 0.0])[0]
  np.testing.assert_allclose(
      batch["image"], preprocessing.resize_square(plain["image"], 40),
      atol=1e-4)
  with pytest.raises(input_pipeline.DataError, match="input_size"):
    preprocessing.net_side(_config(scene, **{"data.input_size": -1}))


def test_missing_shards_name_the_file(tmp_path):
  c = _config(tmp_path)
  with pytest.raises(input_pipeline.DataError, match="manifest.json"):
    input_pipeline.train_sources(c)


def _textured_room():
  """A sphere of smooth colour bands around the origin, unlit."""
  import pyrender  # pylint: disable=g-import-not-at-top
  import trimesh  # pylint: disable=g-import-not-at-top
  room = trimesh.creation.icosphere(subdivisions=6, radius=20.0)
  room.invert()  # seen from inside: pyrender culls back faces
  d = room.vertices / 20.0
  bands = np.stack([np.sin(9 * d[:, 0] + 3 * d[:, 2]), np.sin(11 * d[:, 1]),
                    np.cos(7 * d[:, 2] - 5 * d[:, 0])], -1)
  room.visual.vertex_colors = np.c_[(127 + 120 * bands).astype(np.uint8),
                                    np.full(len(d), 255, np.uint8)]
  scene = pyrender.Scene(ambient_light=np.ones(3))
  scene.add(pyrender.Mesh.from_trimesh(room, smooth=True))
  return scene


def test_turned_crop_is_what_the_turned_camera_renders():
  from posejax import camera, geometry, render  # pylint: disable=g-import-not-at-top
  cam = camera.Pinhole(128, 128, 134.2, 133.9, 64.5, 64.0)
  r_wc, p = geometry.matrix_from_euler([4.0, 30.0, 1.0]), np.array([1.0, 2, 1])
  turn = geometry.camera_turn(np.array([1.5, -2.5, 2.0]))
  scene = _textured_room()
  with render.Renderer(cam) as renderer:
    seen, _ = renderer.render(scene, r_wc, p, flat=True)
    truth, _ = renderer.render(scene, r_wc @ turn, p, flat=True)
  warped = preprocessing.turned_crop(seen, cam.K, turn, 112)
  target = preprocessing.center_crop(truth, 112).astype(np.float32)
  unturned = preprocessing.center_crop(seen, 112).astype(np.float32)
  err = np.abs(warped - target).mean()
  # Bilinear resampling of a rendered image: a few levels of 255, against
  # tens for the same crop not turned.
  assert err < 1.0, err
  assert np.abs(unturned - target).mean() > 8 * err
  # The identity turn is the plain centre crop.
  np.testing.assert_allclose(
      preprocessing.turned_crop(seen, cam.K, np.eye(3), 112), unturned,
      atol=1e-3)


def test_turned_stream_turns_labels_with_the_photos(scene):
  from posejax import geometry  # pylint: disable=g-import-not-at-top
  c = _config(scene, **{"data.real_fraction": 1.0,
                        "data.rotate_deg": "2,3,4"})
  sources = input_pipeline.train_sources(c)
  ds = input_pipeline.train_dataset(c, sources, [0.0, 0.0, 0.0])
  plain = input_pipeline.train_dataset(
      _config(scene, **{"data.real_fraction": 1.0}), sources, [0.0, 0.0, 0.0])
  turned, base = ds[0]["pose"].astype(np.float64), plain[0]["pose"]
  np.testing.assert_allclose(turned[:, :3], base[:, :3], atol=1e-5)
  r_t, _ = geometry.pose_from_label(turned)
  r_b, _ = geometry.pose_from_label(base)
  # The relative rotation in the camera frame is one turn within the bounds.
  rel = np.swapaxes(r_b, -1, -2) @ r_t
  angle = geometry.rotation_error_deg(r_b, r_t)
  assert 0.1 < angle.max() < np.linalg.norm([2, 3, 4]) + 0.1
  np.testing.assert_allclose(np.swapaxes(rel, -1, -2) @ rel,
                             np.broadcast_to(np.eye(3), rel.shape), atol=1e-5)
  # Euler and quaternion columns agree (both recomputed from the turn).
  np.testing.assert_allclose(geometry.matrix_from_euler(turned[:, 7:10]), r_t,
                             atol=1e-5)
  assert not np.array_equal(ds[0]["image"], plain[0]["image"])
  np.testing.assert_array_equal(ds[0]["image"], ds[0]["image"])  # seeded


def test_turns_need_one_camera(scene, tmp_path):
  import shutil  # pylint: disable=g-import-not-at-top
  import json  # pylint: disable=g-import-not-at-top
  c = _config(scene, **{"data.real_fraction": 0.5})
  sources = input_pipeline.train_sources(c)
  other = tmp_path / "synth"
  shutil.copytree(sources["synth"].root, other)
  manifest = json.loads((other / "manifest.json").read_text())
  manifest["camera"]["fx"] *= 1.1  # another camera, its checksum redone
  from posejax import atomic  # pylint: disable=g-import-not-at-top
  (other / "manifest.json").write_text(json.dumps(
      atomic.with_checksum(manifest)))
  mixed = {"real": sources["real"],
           "synth": input_pipeline.shards.ShardedSplit(other, "train")}
  with pytest.raises(input_pipeline.DataError, match="differs"):
    input_pipeline.shard_intrinsics(mixed)
