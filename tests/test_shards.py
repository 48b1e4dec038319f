"""Shards, labels and the shared resize/crop: the contracts between stages."""


import numpy as np
import pytest

from posejax import camera, geometry, imaging, render, shards
from posejax.scene import labels


def _rows(n, rng):
  return geometry.label_from_pose(geometry.random_rotations(n, rng),
                                  rng.normal(size=(n, 3)))


def test_shards_round_trip_through_the_manifest(tmp_path):
  rng = np.random.default_rng(0)
  images = rng.integers(0, 255, (7, 8, 8, 3), dtype=np.uint8)
  poses = _rows(7, rng)
  shards.write_shard(tmp_path, "train", 0, images[:4], poses[:4], "abcd")
  shards.write_shard(tmp_path, "train", 1, images[4:], poses[4:], "efg")
  shards.write_manifest(tmp_path, {"train": 2}, {"image_size": [8, 8]})
  split = shards.ShardedSplit(tmp_path, "train", verify=True)
  assert len(split) == 7 and split.image_shape == (8, 8, 3)
  np.testing.assert_array_equal(split[5]["image"], images[5])
  np.testing.assert_allclose(split[5]["pose"], poses[5], rtol=1e-6)
  assert split[5]["name"] == "f" and split.all_names() == list("abcdefg")
  assert isinstance(split.images[0], np.memmap)  # not read into memory


def test_manifest_refuses_a_missing_shard_and_readers_need_it(tmp_path):
  rng = np.random.default_rng(1)
  shards.write_shard(tmp_path, "train", 0, np.zeros((2, 4, 4, 3), np.uint8),
                     _rows(2, rng), ["a", "b"])
  with pytest.raises(shards.ShardError, match="shard 1 of split 'train'"):
    shards.write_manifest(tmp_path, {"train": 2}, {})
  assert not (tmp_path / "manifest.json").exists()
  with pytest.raises(shards.ShardError, match="manifest.json does not exist"):
    shards.ShardedSplit(tmp_path, "train")


def test_a_corrupted_shard_fails_verification(tmp_path):
  rng = np.random.default_rng(2)
  shards.write_shard(tmp_path, "testA", 0, np.zeros((2, 4, 4, 3), np.uint8),
                     _rows(2, rng), ["a", "b"])
  shards.write_manifest(tmp_path, {"testA": 1}, {})
  path = tmp_path / "testA" / "00000.images.npy"
  data = np.load(path)
  data[0, 0, 0, 0] = 9
  np.save(path, data)
  with pytest.raises(shards.ShardError, match="checksum"):
    shards.ShardedSplit(tmp_path, "testA", verify=True)
  with pytest.raises(shards.ShardError, match="no split 'train'"):
    shards.ShardedSplit(tmp_path, "train")


def _one_shard(root, generator="posejax.synthesize"):
  rng = np.random.default_rng(3)
  shards.write_shard(root, "train", 0, rng.integers(0, 255, (6, 8, 8, 3),
                                                    dtype=np.uint8),
                     _rows(6, rng), list("abcdef"))
  shards.write_manifest(root, {"train": 1}, {"generator": generator})
  return root / "train" / "00000.images.npy"


def test_a_truncated_shard_is_named_with_what_to_do(tmp_path):
  """Issue 17.1: a .npy cut to 5,000 bytes is caught at open by its size
  (np.load's own error names no file), without --verify."""
  path = _one_shard(tmp_path)
  with open(path, "r+b") as f:
    f.truncate(500)
  with pytest.raises(shards.ShardError, match=(
      r"00000\.images\.npy: 500 bytes, its record says \d+ .*rerun python "
      r"-m posejax\.synthesize .*redoes shard 0 of train")):
    shards.ShardedSplit(tmp_path, "train")
  assert not shards.shard_done(tmp_path, "train", 0)  # a rerun redoes it


def test_flipped_bytes_fail_when_a_shard_is_trusted_again(tmp_path, capsys):
  """Same size, one byte changed: open without verify cannot see it; a
  rerun's shard_done (the first trust after a resume) and --verify do."""
  path = _one_shard(tmp_path)
  assert shards.shard_done(tmp_path, "train", 0)
  data = bytearray(path.read_bytes())
  data[-1] ^= 0xFF
  path.write_bytes(bytes(data))
  assert not shards.shard_done(tmp_path, "train", 0)
  assert "checksum does not match" in capsys.readouterr().err
  with pytest.raises(shards.ShardError, match="checksum"):
    shards.ShardedSplit(tmp_path, "train", verify=True)
  # A torn shard record is not done either.
  (tmp_path / "train" / "00000.json").write_text('{"index": 0, "cou')
  assert not shards.shard_done(tmp_path, "train", 0)

def test_labels_csv_round_trip_and_errors(tmp_path):
  rng = np.random.default_rng(3)
  r_wc = geometry.random_rotations(5, rng)
  p = rng.normal(size=(5, 3)) * 10
  path = tmp_path / "labels" / "train.csv"
  labels.write_poses(path, [f"frame_{i:06d}" for i in range(5)], r_wc, p)
  names, rows = labels.read(path)
  assert names[2] == "frame_000002"
  r_back, p_back = geometry.pose_from_label(rows)
  np.testing.assert_allclose(p_back, p, atol=1e-7)
  assert np.all(geometry.rotation_error_deg(r_back, r_wc) < 1e-5)
  labels.sums_path(path).unlink()  # hand-edited on purpose
  path.write_text(path.read_text().replace("frame_000003,", "frame_000003,x"))
  with pytest.raises(labels.LabelsError, match="train.csv:5"):
    labels.read(path)


def test_square_crop_keeps_projection_consistent():
  cam = camera.Pinhole(640, 360, 500.0, 505.0, 321.5, 178.25)
  small = imaging.square_camera(cam, 128)
  assert (small.width, small.height) == (128, 128)
  rng = np.random.default_rng(4)
  pts = np.c_[rng.uniform(-2, 2, (50, 2)), rng.uniform(4, 9, 50)]
  uv_big, _ = camera.project(cam, np.eye(3), np.zeros(3), pts)
  uv_small, _ = camera.project(small, np.eye(3), np.zeros(3), pts)
  scale = 128 / 360
  left = (round(640 * scale) - 128) // 2
  np.testing.assert_allclose(uv_small, uv_big * [228 / 640, scale] - [left, 0],
                             atol=1e-9)
  image = rng.integers(0, 255, (360, 640, 3), dtype=np.uint8)
  assert imaging.square_image(image, 128).shape == (128, 128, 3)


def test_renderer_matches_opencv_projection():
  import pyrender  # pylint: disable=g-import-not-at-top
  import trimesh  # pylint: disable=g-import-not-at-top
  cam = camera.Pinhole(160, 120, 100.0, 110.0, 70.3, 50.7)
  target = np.array([1.0, 8.0, 0.5])
  ball = trimesh.creation.icosphere(radius=0.05)
  ball.apply_translation(target)
  scene = pyrender.Scene(ambient_light=np.ones(3))
  scene.add(pyrender.Mesh.from_trimesh(ball))
  r_wc, p = geometry.matrix_from_euler([5, 10, 3]), np.array([0.2, 0, 0.3])
  with render.Renderer(cam) as renderer:
    _, depth = renderer.render(scene, r_wc, p, flat=True)
  ys, xs = np.nonzero(depth > 0)
  uv, z = camera.project(cam, r_wc, p, target[None])
  # Pixel centres sit at integer + 0.5 in OpenCV's continuous image frame.
  np.testing.assert_allclose([xs.mean() + 0.5, ys.mean() + 0.5], uv[0],
                             atol=0.5)
  np.testing.assert_allclose(depth[depth > 0].min(), z[0] - 0.05, atol=0.02)


def test_closing_one_renderer_leaves_the_others_working():
  import pyrender  # pylint: disable=g-import-not-at-top
  import trimesh  # pylint: disable=g-import-not-at-top
  cam = camera.Pinhole(32, 24, 30.0, 30.0, 16.0, 12.0)
  def scene():
    s = pyrender.Scene(ambient_light=np.ones(3))
    s.add(pyrender.Mesh.from_trimesh(trimesh.creation.box(extents=(4, 4, 4))))
    return s
  first, second = render.Renderer(cam), render.Renderer(cam)
  pose = (np.eye(3), np.array([0.0, 0.0, -5.0]))
  first.render(scene(), *pose)
  first.close()
  _, depth = second.render(scene(), *pose)
  assert (depth > 0).mean() > 0.9
  second.close()
  third = render.Renderer(cam)  # the display comes back after the last close
  _, depth = third.render(scene(), *pose)
  assert (depth > 0).mean() > 0.9
  third.close()
